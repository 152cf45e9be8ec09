//! Dense optical flow between two texture images: DIS (Dense Inverse Search,
//! Kroeger et al., ECCV 2016) with a forward-backward confidence.
//!
//! Issue 4 carries material labels from one frame's top texture layer to the
//! next in UV space. Baked lighting differs between the frames, and texels
//! with alpha 0 lie outside every UV chart, so the flow here
//!
//! - works on a single-channel [`Gray`] image plus a validity mask; invalid
//!   texels never enter a matching cost and get confidence 0;
//! - removes each patch's mean and contrast before comparing it
//!   ([`FlowParams::normalize`]), so a gain and offset change between the
//!   frames does not move the match;
//! - reports a per-texel confidence; [`flow_with_confidence`] derives it from
//!   forward-backward consistency.
//!
//! The method, coarse to fine over a 2× box pyramid, at each scale:
//! 1. patches of `patch_size`² on a grid with `patch_stride` start from the
//!    upsampled coarser flow and are refined by inverse-compositional
//!    Gauss-Newton: the template's gradients and Hessian are summed once per
//!    patch, each iteration only samples the second image. Half the
//!    iterations run, then each patch may adopt a neighbour's displacement
//!    if that matches better (DIS's spatial propagation, done Jacobi-style so
//!    all patches run in parallel), then the other half run;
//! 2. densification: each texel takes the average of the displacements of
//!    the patches covering it, weighted by 1/max(1, |residual|) (residual in
//!    8-bit code values, as in the paper);
//! 3. optional variational refinement of the dense field (OpenCV's
//!    `VariationalRefinement`: brightness and gradient constancy with
//!    Charbonnier penalties and smoothness, fixed-point iterations of
//!    red-black SOR; here each fixed-point iteration re-warps).
//!
//! This module depends on `image`, `rayon` and `thiserror` only; it knows
//! nothing of layers or labels.

use std::borrow::Cow;

use rayon::prelude::*;
use thiserror::Error;

/// A single-channel f32 image, row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct Gray {
    /// Width in texels.
    pub width: u32,
    /// Height in texels.
    pub height: u32,
    /// `width * height` values, row by row.
    pub data: Vec<f32>,
}

/// Dense flow: per texel (dx, dy) in texels mapping a texel of `from` to its
/// position in `to`, plus confidence in [0,1].
#[derive(Debug, Clone, PartialEq)]
pub struct Flow {
    /// Width in texels (that of `from`).
    pub width: u32,
    /// Height in texels.
    pub height: u32,
    /// Displacement of each texel, row by row: texel (x, y) of `from` is at
    /// (x + dx, y + dy) in `to`.
    pub uv: Vec<[f32; 2]>,
    /// How far to trust each displacement, in [0, 1]; 0 where there is no data.
    pub confidence: Vec<f32>,
}

/// Speed/quality trade-offs, after OpenCV's DIS presets.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Preset {
    /// OpenCV's ULTRAFAST: quarter resolution, no variational refinement.
    UltraFast,
    /// OpenCV's FAST: quarter resolution, 8² patches, refinement on.
    Fast,
    /// OpenCV's MEDIUM: half resolution, 12² patches, denser grid.
    Medium,
    /// Full resolution, 12² patches, more iterations (no OpenCV twin).
    Accurate,
}

/// Parameters of [`dis_flow`] and [`flow_with_confidence`].
#[derive(Debug, Clone, PartialEq)]
pub struct FlowParams {
    /// Pyramid level the patch search stops at (0 = full resolution); the
    /// flow found there is upsampled bilinearly. Lowered to the coarsest
    /// level on images too small for it.
    pub finest_scale: u32,
    /// Pyramid level the search starts at; `None` picks it from the image
    /// size and patch size as OpenCV does (so that the coarsest level is
    /// about four patches across).
    pub coarsest_scale: Option<u32>,
    /// Side of the square patches in texels (2..=64), at every level.
    pub patch_size: u32,
    /// Distance between patch origins (1..=`patch_size`); smaller is
    /// denser, slower and smoother.
    pub patch_stride: u32,
    /// Gauss-Newton iterations per patch and level (split in two halves
    /// around the spatial propagation). A patch stops early once its step is
    /// below 0.01 texel.
    pub gd_iterations: u32,
    /// Fixed-point iterations of the variational refinement per level, as
    /// in OpenCV's `setVariationalRefinementIterations`: each warps `b` by
    /// the current flow, linearises and runs 5 red-black SOR sweeps. 0 turns
    /// the refinement off.
    pub variational_iterations: u32,
    /// Smoothness weight of the variational refinement (OpenCV's `alpha`).
    pub alpha: f32,
    /// Gradient-constancy weight of the refinement (OpenCV's `gamma`).
    pub gamma: f32,
    /// Brightness-constancy weight of the refinement (OpenCV's `delta`).
    pub delta: f32,
    /// Normalise intensities locally before comparing: each patch is
    /// compared after removing its mean and scaling to the template's
    /// standard deviation, and the refinement sees locally zero-mean,
    /// unit-variance images. Makes the flow robust to lighting changes.
    pub normalize: bool,
    /// Forward-backward error, in full-resolution texels, at which
    /// [`flow_with_confidence`] gives confidence exp(-1/2) ≈ 0.61 (an error
    /// of 2·`fb_sigma` gives exp(-2) ≈ 0.14). Must be positive.
    pub fb_sigma: f32,
}

impl Default for FlowParams {
    /// [`Preset::Medium`].
    fn default() -> Self {
        Self::preset(Preset::Medium)
    }
}

impl FlowParams {
    /// Parameters of a preset.
    #[must_use]
    pub fn preset(p: Preset) -> FlowParams {
        // Shared by all presets: OpenCV's refinement weights, normalisation
        // on (the lighting changes between frames), one-texel FB scale.
        // OpenCV's FAST and MEDIUM run 5 refinement iterations without
        // re-warping; ours re-warp each time, and 2 resp. 3 of them already
        // match or beat OpenCV's 5 on the synthetic warps in the tests (more
        // cost time and barely help at 1024²).
        let base = FlowParams {
            finest_scale: 2,
            coarsest_scale: None,
            patch_size: 8,
            patch_stride: 4,
            gd_iterations: 16,
            variational_iterations: 2,
            alpha: 20.0,
            gamma: 10.0,
            delta: 5.0,
            normalize: true,
            fb_sigma: 1.0,
        };
        match p {
            Preset::UltraFast => FlowParams {
                gd_iterations: 12,
                variational_iterations: 0,
                ..base
            },
            Preset::Fast => base,
            Preset::Medium => FlowParams {
                finest_scale: 1,
                patch_size: 12,
                patch_stride: 3,
                gd_iterations: 25,
                variational_iterations: 3,
                ..base
            },
            Preset::Accurate => FlowParams {
                finest_scale: 0,
                patch_size: 12,
                patch_stride: 3,
                gd_iterations: 32,
                variational_iterations: 5,
                ..base
            },
        }
    }

    fn validate(&self) -> Result<(), FlowError> {
        let bad = |s: String| Err(FlowError::BadParams(s));
        if !(2..=MAX_PATCH as u32).contains(&self.patch_size) {
            return bad(format!(
                "patch_size {} not in 2..={MAX_PATCH}",
                self.patch_size
            ));
        }
        if self.patch_stride == 0 || self.patch_stride > self.patch_size {
            return bad(format!(
                "patch_stride {} not in 1..=patch_size ({})",
                self.patch_stride, self.patch_size
            ));
        }
        if self.finest_scale > MAX_SCALE {
            return bad(format!(
                "finest_scale {} above {MAX_SCALE}",
                self.finest_scale
            ));
        }
        if let Some(c) = self.coarsest_scale
            && (c < self.finest_scale || c > MAX_SCALE)
        {
            return bad(format!(
                "coarsest_scale {c} not in finest_scale ({})..={MAX_SCALE}",
                self.finest_scale
            ));
        }
        for (name, v) in [
            ("alpha", self.alpha),
            ("gamma", self.gamma),
            ("delta", self.delta),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return bad(format!("{name} {v} must be finite and >= 0"));
            }
        }
        if !(self.fb_sigma.is_finite() && self.fb_sigma > 0.0) {
            return bad(format!("fb_sigma {} must be finite and > 0", self.fb_sigma));
        }
        Ok(())
    }
}

/// Why a flow could not be computed or compared.
#[derive(Debug, Error, PartialEq)]
pub enum FlowError {
    /// Two inputs that must agree in size do not (or a buffer's length does
    /// not match its stated size).
    #[error("size mismatch in {what}: expected {expected}, got {actual}")]
    SizeMismatch {
        /// Which quantity disagrees.
        what: &'static str,
        /// The size it should have.
        expected: usize,
        /// The size it has.
        actual: usize,
    },
    /// An image has no texels, or a mask selects none.
    #[error("empty input")]
    Empty,
    /// A parameter is out of range.
    #[error("bad flow parameters: {0}")]
    BadParams(String),
}

/// Luma of an RGBA8 image in [0,1] and a validity mask from alpha.
///
/// Luma is taken on the sRGB code values (Rec. 709 weights on the encoded
/// channels, /255), not on linear light: code values are closer to
/// perceptually uniform, so dark and bright texture get similar weight in
/// the matching cost. A texel is valid when its alpha is above 0.
#[must_use]
pub fn gray_from_rgba(img: &image::RgbaImage) -> (Gray, Vec<bool>) {
    let (width, height) = img.dimensions();
    let (data, valid) = img
        .pixels()
        .map(|p| {
            let [r, g, b, a] = p.0;
            let y = (0.2126 * f32::from(r) + 0.7152 * f32::from(g) + 0.0722 * f32::from(b)) / 255.0;
            (y, a > 0)
        })
        .unzip();
    (
        Gray {
            width,
            height,
            data,
        },
        valid,
    )
}

/// DIS flow from `a` to `b` (with validity masks; invalid texels do not
/// contribute to patch costs and get confidence 0).
///
/// Texels whose value is not finite count as invalid. The confidence here
/// is 1 where `a` is valid and the flow lands inside `b` on a valid texel,
/// else 0; [`flow_with_confidence`] grades it further.
pub fn dis_flow(
    a: &Gray,
    a_valid: &[bool],
    b: &Gray,
    b_valid: &[bool],
    params: &FlowParams,
) -> Result<Flow, FlowError> {
    let (w, h) = check_pair(a, a_valid, b, b_valid)?;
    params.validate()?;
    Ok(compute_flow(
        &a.data, a_valid, &b.data, b_valid, w, h, params,
    ))
}

/// Forward flow plus confidence from forward-backward consistency: computes
/// flow a->b and b->a and sets confidence = exp(-|fwd(p) + bwd(p + fwd(p))|²
/// / (2 fb_sigma²)) (bilinear lookup of bwd), 0 where invalid.
///
/// "Invalid" is as in [`dis_flow`]: `a` invalid at p, or p + fwd(p) outside
/// `b` or on an invalid texel of `b`.
pub fn flow_with_confidence(
    a: &Gray,
    a_valid: &[bool],
    b: &Gray,
    b_valid: &[bool],
    params: &FlowParams,
) -> Result<Flow, FlowError> {
    let (w, h) = check_pair(a, a_valid, b, b_valid)?;
    params.validate()?;
    let (mut fwd, bwd) = rayon::join(
        || compute_flow(&a.data, a_valid, &b.data, b_valid, w, h, params),
        || compute_flow(&b.data, b_valid, &a.data, a_valid, w, h, params),
    );
    let inv = 1.0 / (2.0 * params.fb_sigma * params.fb_sigma);
    fwd.confidence
        .par_chunks_mut(w)
        .zip(fwd.uv.par_chunks(w))
        .enumerate()
        .with_min_len(min_rows(w))
        .for_each(|(y, (conf, uv))| {
            for (x, (c, d)) in conf.iter_mut().zip(uv).enumerate() {
                if *c <= 0.0 {
                    continue;
                }
                let qx = x as f32 + d[0];
                let qy = y as f32 + d[1];
                let back = sample_flow(&bwd.uv, w, h, qx, qy);
                let ex = d[0] + back[0];
                let ey = d[1] + back[1];
                let fb = (-(ex * ex + ey * ey) * inv).exp();
                *c *= if fb.is_finite() { fb } else { 0.0 };
            }
        });
    Ok(fwd)
}

/// Warps an image by a flow (backward: out(p) = src(p + flow(p)), bilinear,
/// border-clamped) — helper for tests and callers.
pub fn warp(src: &Gray, flow: &Flow) -> Result<Gray, FlowError> {
    let (w, h) = gray_dims(src, "src.data")?;
    check_flow(flow, "flow.uv")?;
    if flow.width as usize != w {
        return Err(mismatch("flow width", w, flow.width as usize));
    }
    if flow.height as usize != h {
        return Err(mismatch("flow height", h, flow.height as usize));
    }
    if w == 0 || h == 0 {
        return Err(FlowError::Empty);
    }
    let mut data = vec![0.0; w * h];
    data.par_chunks_mut(w)
        .zip(flow.uv.par_chunks(w))
        .enumerate()
        .with_min_len(min_rows(w))
        .for_each(|(y, (row, uv))| {
            for (x, (o, d)) in row.iter_mut().zip(uv).enumerate() {
                *o = sample_clamped(&src.data, w, h, x as f32 + d[0], y as f32 + d[1]);
            }
        });
    Ok(Gray {
        width: src.width,
        height: src.height,
        data,
    })
}

/// Mean endpoint error |a(p) − b(p)| in texels over the texels where `mask`
/// is true (all texels when `None`). `Empty` when nothing is selected.
pub fn endpoint_error(a: &Flow, b: &Flow, mask: Option<&[bool]>) -> Result<f64, FlowError> {
    let n = check_flow(a, "a.uv")?;
    check_flow(b, "b.uv")?;
    if b.width != a.width {
        return Err(mismatch("flow width", a.width as usize, b.width as usize));
    }
    if b.height != a.height {
        return Err(mismatch(
            "flow height",
            a.height as usize,
            b.height as usize,
        ));
    }
    if let Some(m) = mask
        && m.len() != n
    {
        return Err(mismatch("mask", n, m.len()));
    }
    let mut sum = 0.0f64;
    let mut count = 0usize;
    for (i, (p, q)) in a.uv.iter().zip(&b.uv).enumerate() {
        if mask.is_some_and(|m| !m.get(i).copied().unwrap_or(false)) {
            continue;
        }
        let dx = f64::from(p[0]) - f64::from(q[0]);
        let dy = f64::from(p[1]) - f64::from(q[1]);
        sum += (dx * dx + dy * dy).sqrt();
        count += 1;
    }
    if count == 0 {
        return Err(FlowError::Empty);
    }
    Ok(sum / count as f64)
}

// ---------------------------------------------------------------------------
// Checks

/// Deepest pyramid level accepted; 2^24 texels is far beyond any texture.
const MAX_SCALE: u32 = 24;
/// Largest `patch_size` (sizes the per-row scratch buffer of the patch search).
const MAX_PATCH: usize = 64;

fn mismatch(what: &'static str, expected: usize, actual: usize) -> FlowError {
    FlowError::SizeMismatch {
        what,
        expected,
        actual,
    }
}

fn gray_dims(g: &Gray, what: &'static str) -> Result<(usize, usize), FlowError> {
    let (w, h) = (g.width as usize, g.height as usize);
    if g.data.len() != w * h {
        return Err(mismatch(what, w * h, g.data.len()));
    }
    Ok((w, h))
}

fn check_flow(f: &Flow, what: &'static str) -> Result<usize, FlowError> {
    let n = f.width as usize * f.height as usize;
    if f.uv.len() != n {
        return Err(mismatch(what, n, f.uv.len()));
    }
    Ok(n)
}

fn check_pair(
    a: &Gray,
    a_valid: &[bool],
    b: &Gray,
    b_valid: &[bool],
) -> Result<(usize, usize), FlowError> {
    let (w, h) = gray_dims(a, "a.data")?;
    gray_dims(b, "b.data")?;
    if b.width != a.width {
        return Err(mismatch("image width", w, b.width as usize));
    }
    if b.height != a.height {
        return Err(mismatch("image height", h, b.height as usize));
    }
    if w == 0 || h == 0 {
        return Err(FlowError::Empty);
    }
    if a_valid.len() != w * h {
        return Err(mismatch("a_valid", w * h, a_valid.len()));
    }
    if b_valid.len() != w * h {
        return Err(mismatch("b_valid", w * h, b_valid.len()));
    }
    Ok((w, h))
}

// ---------------------------------------------------------------------------
// The pipeline

/// Lower bound of the densification residual, in [0,1] intensity units: the
/// paper's max(1, |d|) on 8-bit code values.
const R_MIN: f32 = 1.0 / 255.0;
/// Added (squared) to both variances in the patch gain so that flat patches
/// get gain 1 instead of amplifying noise. Small against real texture
/// contrast (0.025 of an 8-bit code value): a larger floor biases the gain of
/// low-contrast patches, and a wrong gain shifts the match.
const SIGMA_EPS: f32 = 1e-4;
/// A patch whose Gauss-Newton step is shorter than this (texels) has converged.
const CONVERGED: f32 = 1e-2;

/// Pyramid level at which the patch search starts, as OpenCV picks it: the
/// coarsest level is about four patches across (and at least one patch fits).
fn auto_coarsest(w: usize, h: usize, patch: u32) -> u32 {
    let p = f64::from(patch);
    let big = w.max(h) as f64;
    let small = w.min(h) as f64;
    let by_motion = ((big / (4.0 * p)).log2() + 0.5).floor();
    let by_fit = (small / p).log2().floor();
    let s = by_motion.min(by_fit);
    if s.is_finite() && s > 0.0 {
        (s as u32).min(MAX_SCALE)
    } else {
        0
    }
}

fn compute_flow(
    a: &[f32],
    a_valid: &[bool],
    b: &[f32],
    b_valid: &[bool],
    w: usize,
    h: usize,
    params: &FlowParams,
) -> Flow {
    // Non-finite values are treated as missing data.
    let usable = |m: &[bool], v: &[f32]| -> Vec<bool> {
        m.par_iter()
            .zip(v)
            .map(|(&ok, x)| ok && x.is_finite())
            .collect()
    };
    let (av0, bv0) = rayon::join(|| usable(a_valid, a), || usable(b_valid, b));
    let coarsest = params
        .coarsest_scale
        .unwrap_or_else(|| auto_coarsest(w, h, params.patch_size));
    let finest = params.finest_scale.min(coarsest);

    // Invalid texels get smooth values diffused from valid ones so that
    // gradients and bilinear taps next to a chart edge stay sensible.
    let mut pyr_a = vec![Plane {
        w,
        h,
        v: fill_invalid(a, &av0, w, h),
        m: Cow::Borrowed(&av0),
    }];
    let mut pyr_b = vec![Plane {
        w,
        h,
        v: fill_invalid(b, &bv0, w, h),
        m: Cow::Borrowed(&bv0),
    }];
    for _ in 0..coarsest {
        if let (Some(pa), Some(pb)) = (pyr_a.last(), pyr_b.last()) {
            let (na, nb) = (pa.downsample(), pb.downsample());
            pyr_a.push(na);
            pyr_b.push(nb);
        }
    }

    let mut flow: Vec<[f32; 2]> = Vec::new();
    let mut flow_dims = (0, 0);
    for l in (finest as usize..pyr_a.len()).rev() {
        let (Some(pa), Some(pb)) = (pyr_a.get(l), pyr_b.get(l)) else {
            continue;
        };
        let lv = Level::new(pa, pb);
        let init = if flow.is_empty() {
            vec![[0.0; 2]; lv.w * lv.h]
        } else {
            resample_flow(&flow, flow_dims.0, flow_dims.1, lv.w, lv.h, 2.0)
        };
        let grid = PatchGrid::new(
            lv.w,
            lv.h,
            params.patch_size as usize,
            params.patch_stride as usize,
        );
        let fits = patch_search(&lv, &grid, &init, params);
        let mut dense = densify(&lv, &grid, &fits);
        if params.variational_iterations > 0 {
            variational_refine(&lv, &mut dense, params);
        }
        flow = dense;
        flow_dims = (lv.w, lv.h);
    }
    let uv = if flow_dims == (w, h) {
        flow
    } else {
        resample_flow(
            &flow,
            flow_dims.0,
            flow_dims.1,
            w,
            h,
            (1u64 << finest) as f32,
        )
    };
    let confidence = landing_confidence(&uv, &av0, &bv0, w, h);
    Flow {
        width: w as u32,
        height: h as u32,
        uv,
        confidence,
    }
}

/// 1 where `a` is valid and the displaced texel lands inside the image on a
/// valid texel of `b` (nearest), else 0.
fn landing_confidence(uv: &[[f32; 2]], av: &[bool], bv: &[bool], w: usize, h: usize) -> Vec<f32> {
    let b_clear = bv.par_iter().all(|&v| v);
    let (xmax, ymax) = ((w - 1) as f32, (h - 1) as f32);
    let mut conf = vec![0.0; w * h];
    conf.par_chunks_mut(w)
        .zip(uv.par_chunks(w).zip(av.par_chunks(w)))
        .enumerate()
        .with_min_len(min_rows(w))
        .for_each(|(y, (row, (uvr, avr)))| {
            let yf = y as f32;
            for (x, ((c, d), &ok)) in row.iter_mut().zip(uvr).zip(avr).enumerate() {
                let (qx, qy) = (x as f32 + d[0], yf + d[1]);
                let inside = ok && qx >= 0.0 && qy >= 0.0 && qx <= xmax && qy <= ymax;
                // With all of b valid the test is branch-free.
                let lands =
                    inside && (b_clear || bv[(qy + 0.5) as usize * w + (qx + 0.5) as usize]);
                *c = if lands { 1.0 } else { 0.0 };
            }
        });
    conf
}

/// One pyramid level of one image: values (invalid texels filled) and mask.
/// Level 0 borrows the caller's data when nothing needs filling.
struct Plane<'a> {
    w: usize,
    h: usize,
    v: Cow<'a, [f32]>,
    m: Cow<'a, [bool]>,
}

impl Plane<'_> {
    /// 2× box downsampling; odd sizes round up and average the texels that
    /// exist. A coarse texel is valid when at least half its children are.
    fn downsample(&self) -> Plane<'static> {
        let (w, h) = (self.w, self.h);
        let (w2, h2) = (w.div_ceil(2), h.div_ceil(2));
        let mut v = vec![0.0; w2 * h2];
        let mut m = vec![false; w2 * h2];
        let (sv, sm) = (&*self.v, &*self.m);
        v.par_chunks_mut(w2)
            .zip(m.par_chunks_mut(w2))
            .enumerate()
            .with_min_len(min_rows(w2))
            .for_each(|(y2, (vr, mr))| {
                // An odd last row is paired with itself, which averages right.
                let (ya, yb) = (2 * y2, (2 * y2 + 1).min(h - 1));
                let (Some(v0), Some(v1), Some(m0), Some(m1)) = (
                    sv.get(ya * w..ya * w + w),
                    sv.get(yb * w..yb * w + w),
                    sm.get(ya * w..ya * w + w),
                    sm.get(yb * w..yb * w + w),
                ) else {
                    return;
                };
                // Full column pairs first (the hot loop), then an odd last column.
                let pairs = w / 2;
                let cols = v0.chunks_exact(2).zip(v1.chunks_exact(2));
                let masks = m0.chunks_exact(2).zip(m1.chunks_exact(2));
                for ((o, om), ((a, b), (ma, mb))) in
                    vr.iter_mut().zip(mr.iter_mut()).zip(cols.zip(masks))
                {
                    *o = 0.25 * (a[0] + a[1] + b[0] + b[1]);
                    let nv =
                        u32::from(ma[0]) + u32::from(ma[1]) + u32::from(mb[0]) + u32::from(mb[1]);
                    *om = nv >= 2;
                }
                if w % 2 == 1
                    && let (Some(o), Some(om)) = (vr.get_mut(pairs), mr.get_mut(pairs))
                {
                    let x = w - 1;
                    *o = 0.5 * (v0[x] + v1[x]);
                    let nv = u32::from(m0[x]) + u32::from(m1[x]);
                    *om = nv >= 1;
                }
            });
        Plane {
            w: w2,
            h: h2,
            v: Cow::Owned(v),
            m: Cow::Owned(m),
        }
    }
}

/// Push-pull fill: invalid texels get the bilinear upsampling of a masked
/// average pyramid, so they continue valid data smoothly. All-invalid
/// images become 0. Valid texels are returned unchanged (borrowed when
/// there is nothing to fill).
fn fill_invalid<'a>(v: &'a [f32], m: &[bool], w: usize, h: usize) -> Cow<'a, [f32]> {
    if m.iter().all(|&x| x) {
        return Cow::Borrowed(v);
    }
    Cow::Owned(fill_invalid_owned(v, m, w, h))
}

fn fill_invalid_owned(v: &[f32], m: &[bool], w: usize, h: usize) -> Vec<f32> {
    if w <= 1 && h <= 1 {
        return v
            .iter()
            .zip(m)
            .map(|(&x, &ok)| if ok { x } else { 0.0 })
            .collect();
    }
    let (w2, h2) = (w.div_ceil(2), h.div_ceil(2));
    let mut cv = vec![0.0; w2 * h2];
    let mut cm = vec![false; w2 * h2];
    // Pull: masked 2×2 means. An odd last row or column is paired with
    // itself, which leaves a mean unchanged.
    let pick = |ok: bool, x: f32| if ok { x } else { 0.0 };
    cv.par_chunks_mut(w2)
        .zip(cm.par_chunks_mut(w2))
        .enumerate()
        .with_min_len(min_rows(w2))
        .for_each(|(y2, (cr, mr))| {
            let (ya, yb) = (2 * y2, (2 * y2 + 1).min(h - 1));
            let (Some(v0), Some(v1), Some(m0), Some(m1)) = (
                row_of(v, w, ya),
                row_of(v, w, yb),
                row_of(m, w, ya),
                row_of(m, w, yb),
            ) else {
                return;
            };
            for (x2, (o, om)) in cr.iter_mut().zip(mr.iter_mut()).enumerate() {
                let (xa, xb) = (2 * x2, (2 * x2 + 1).min(w - 1));
                let s = pick(m0[xa], v0[xa])
                    + pick(m0[xb], v0[xb])
                    + pick(m1[xa], v1[xa])
                    + pick(m1[xb], v1[xb]);
                let n =
                    u32::from(m0[xa]) + u32::from(m0[xb]) + u32::from(m1[xa]) + u32::from(m1[xb]);
                if n > 0 {
                    *o = s / n as f32;
                    *om = true;
                }
            }
        });
    let coarse = fill_invalid_owned(&cv, &cm, w2, h2);
    // Push: bilinear upsampling of the filled coarse level, with the taps
    // tabulated per column as in `resample_flow`.
    let taps = |n: usize, nc: usize| -> Vec<(usize, usize, f32)> {
        (0..n)
            .map(|i| {
                let c = ((i as f32 + 0.5) * 0.5 - 0.5).clamp(0.0, (nc - 1) as f32);
                let i0 = c as usize;
                (i0, (i0 + 1).min(nc - 1), c - i0 as f32)
            })
            .collect()
    };
    let (tx, ty) = (taps(w, w2), taps(h, h2));
    let mut out = vec![0.0; w * h];
    out.par_chunks_mut(w)
        .zip(ty.par_iter())
        .enumerate()
        .with_min_len(min_rows(w))
        .for_each(|(y, (row, &(y0, y1, fy)))| {
            let (Some(r0), Some(r1), Some(vr), Some(mr)) = (
                row_of(&coarse, w2, y0),
                row_of(&coarse, w2, y1),
                row_of(v, w, y),
                row_of(m, w, y),
            ) else {
                return;
            };
            for (((o, &(x0, x1, fx)), &val), &ok) in row.iter_mut().zip(&tx).zip(vr).zip(mr) {
                let top = r0[x0] + fx * (r0[x1] - r0[x0]);
                let bot = r1[x0] + fx * (r1[x1] - r1[x0]);
                *o = if ok { val } else { top + fy * (bot - top) };
            }
        });
    out
}

/// Summed-area table of invalid texels, (w+1)×(h+1).
fn invalid_sat(m: &[bool], w: usize, h: usize) -> Vec<u32> {
    let mut s = vec![0u32; (w + 1) * (h + 1)];
    for y in 0..h {
        let mut run = 0u32;
        for x in 0..w {
            run += u32::from(!m.get(y * w + x).copied().unwrap_or(false));
            let above = s.get(y * (w + 1) + x + 1).copied().unwrap_or(0);
            if let Some(o) = s.get_mut((y + 1) * (w + 1) + x + 1) {
                *o = above + run;
            }
        }
    }
    s
}

/// Whether all four bilinear taps based at each texel are valid (clamped at
/// the border, as the samplers clamp).
fn cell_valid(m: &[bool], w: usize, h: usize) -> Vec<bool> {
    let mut out = vec![false; w * h];
    out.par_chunks_mut(w)
        .enumerate()
        .with_min_len(min_rows(w))
        .for_each(|(y, row)| {
            let (Some(r0), Some(r1)) = (row_of(m, w, y), row_of(m, w, (y + 1).min(h - 1))) else {
                return;
            };
            for (x, o) in row.iter_mut().enumerate() {
                let x1 = (x + 1).min(w - 1);
                *o = r0[x] && r0[x1] && r1[x] && r1[x1];
            }
        });
    out
}

/// Whether the inclusive rectangle [x0, x1] × [y0, y1] has no invalid texel.
fn rect_clear(sat: &[u32], w: usize, x0: usize, y0: usize, x1: usize, y1: usize) -> bool {
    let at = |x: usize, y: usize| u64::from(sat.get(y * (w + 1) + x).copied().unwrap_or(u32::MAX));
    at(x1 + 1, y1 + 1) + at(x0, y0) == at(x0, y1 + 1) + at(x1 + 1, y0)
}

/// Central differences (half the difference of the neighbours; one-sided at
/// the border by replication).
fn grad_x(v: &[f32], w: usize) -> Vec<f32> {
    let mut g = vec![0.0; v.len()];
    grad_x_into(v, w, &mut g);
    g
}

fn grad_x_into(v: &[f32], w: usize, g: &mut [f32]) {
    g.par_chunks_mut(w)
        .zip(v.par_chunks(w))
        .with_min_len(min_rows(w))
        .for_each(|(gr, vr)| {
            if w < 2 || vr.len() < w || gr.len() < w {
                gr.fill(0.0);
                return;
            }
            // Interior by shifted slices (vectorisable), then the two ends.
            for ((o, l), r) in gr[1..w - 1].iter_mut().zip(&vr[..w - 2]).zip(&vr[2..]) {
                *o = 0.5 * (r - l);
            }
            gr[0] = 0.5 * (vr[1] - vr[0]);
            gr[w - 1] = 0.5 * (vr[w - 1] - vr[w - 2]);
        });
}

fn grad_y(v: &[f32], w: usize, h: usize) -> Vec<f32> {
    let mut g = vec![0.0; v.len()];
    grad_y_into(v, w, h, &mut g);
    g
}

fn grad_y_into(v: &[f32], w: usize, h: usize, g: &mut [f32]) {
    g.par_chunks_mut(w)
        .enumerate()
        .with_min_len(min_rows(w))
        .for_each(|(y, gr)| {
            let (Some(up), Some(dn)) = (
                row_of(v, w, y.saturating_sub(1)),
                row_of(v, w, (y + 1).min(h - 1)),
            ) else {
                return;
            };
            for ((o, u), d) in gr.iter_mut().zip(up).zip(dn) {
                *o = 0.5 * (d - u);
            }
        });
}

/// Rows per rayon task so that each task has some thousands of texels:
/// coarse levels are tiny, and one task per row would cost more in
/// scheduling than in work.
fn min_rows(w: usize) -> usize {
    (4096 / w.max(1)).max(1)
}

/// Patches per rayon task, for the same reason.
const MIN_PATCHES: usize = 16;

/// Row `y` of a row-major buffer of width `w`, or nothing past the end.
fn row_or_empty(v: &[f32], w: usize, y: usize) -> &[f32] {
    row_of(v, w, y).unwrap_or(&[])
}

/// Row `y` of a row-major buffer of width `w`.
fn row_of<T>(v: &[T], w: usize, y: usize) -> Option<&[T]> {
    v.get(y * w..y * w + w)
}

/// The four taps and the fractions of a border-clamped bilinear sample at
/// (x, y); a non-finite coordinate reads column or row 0.
fn clamped_taps(w: usize, h: usize, x: f32, y: f32) -> (usize, usize, usize, usize, f32, f32) {
    let fin = |c: f32, n: usize| {
        if c.is_finite() {
            c.clamp(0.0, (n - 1) as f32)
        } else {
            0.0
        }
    };
    let (x, y) = (fin(x, w), fin(y, h));
    let (x0, y0) = (x as usize, y as usize);
    let (x1, y1) = ((x0 + 1).min(w - 1), (y0 + 1).min(h - 1));
    (x0, y0, x1, y1, x - x0 as f32, y - y0 as f32)
}

/// Bilinear sample, border-clamped (non-finite coordinates read texel 0).
fn sample_clamped(v: &[f32], w: usize, h: usize, x: f32, y: f32) -> f32 {
    let (x0, y0, x1, y1, fx, fy) = clamped_taps(w, h, x, y);
    let at = |xx: usize, yy: usize| v.get(yy * w + xx).copied().unwrap_or(0.0);
    let top = at(x0, y0) + fx * (at(x1, y0) - at(x0, y0));
    let bot = at(x0, y1) + fx * (at(x1, y1) - at(x0, y1));
    top + fy * (bot - top)
}

/// Bilinear sample that refuses positions outside the image or touching an
/// invalid texel.
fn sample_checked(v: &[f32], m: &[bool], w: usize, h: usize, x: f32, y: f32) -> Option<f32> {
    if !(x >= 0.0 && y >= 0.0 && x <= (w - 1) as f32 && y <= (h - 1) as f32) {
        return None;
    }
    let (x0, y0) = (x as usize, y as usize);
    let (x1, y1) = ((x0 + 1).min(w - 1), (y0 + 1).min(h - 1));
    let (fx, fy) = (x - x0 as f32, y - y0 as f32);
    let (p00, p10, p01, p11) = (y0 * w + x0, y0 * w + x1, y1 * w + x0, y1 * w + x1);
    let ok = |p: usize| m.get(p).copied().unwrap_or(false);
    if !(ok(p00) && ok(p10) && ok(p01) && ok(p11)) {
        return None;
    }
    let at = |p: usize| v.get(p).copied().unwrap_or(0.0);
    let top = at(p00) + fx * (at(p10) - at(p00));
    let bot = at(p01) + fx * (at(p11) - at(p01));
    Some(top + fy * (bot - top))
}

/// Bilinear sample of a flow field, border-clamped.
fn sample_flow(f: &[[f32; 2]], w: usize, h: usize, x: f32, y: f32) -> [f32; 2] {
    let (x0, y0, x1, y1, fx, fy) = clamped_taps(w, h, x, y);
    let at = |xx: usize, yy: usize| f.get(yy * w + xx).copied().unwrap_or([0.0; 2]);
    let (a, b, c, d) = (at(x0, y0), at(x1, y0), at(x0, y1), at(x1, y1));
    let lerp = |k: usize| {
        let top = a[k] + fx * (b[k] - a[k]);
        let bot = c[k] + fx * (d[k] - c[k]);
        top + fy * (bot - top)
    };
    [lerp(0), lerp(1)]
}

/// Resamples a flow from a level of size wc×hc to one of size wf×hf that is
/// `factor` times finer (texel centres aligned as in the box pyramid),
/// scaling the displacements by `factor`.
fn resample_flow(
    f: &[[f32; 2]],
    wc: usize,
    hc: usize,
    wf: usize,
    hf: usize,
    factor: f32,
) -> Vec<[f32; 2]> {
    let mut out = vec![[0.0; 2]; wf * hf];
    if wc == 0 || hc == 0 {
        return out;
    }
    // Bilinear taps are separable: one table per axis instead of per texel.
    let taps = |n: usize, nc: usize| -> Vec<(usize, usize, f32)> {
        (0..n)
            .map(|i| {
                let c = ((i as f32 + 0.5) / factor - 0.5).clamp(0.0, (nc - 1) as f32);
                let i0 = c as usize;
                (i0, (i0 + 1).min(nc - 1), c - i0 as f32)
            })
            .collect()
    };
    let (tx, ty) = (taps(wf, wc), taps(hf, hc));
    out.par_chunks_mut(wf)
        .zip(ty.par_iter())
        .with_min_len(min_rows(wf))
        .for_each(|(row, &(y0, y1, fy))| {
            let (Some(r0), Some(r1)) = (f.get(y0 * wc..y0 * wc + wc), f.get(y1 * wc..y1 * wc + wc))
            else {
                return;
            };
            for (o, &(x0, x1, fx)) in row.iter_mut().zip(&tx) {
                let (a, b, c, d) = (r0[x0], r0[x1], r1[x0], r1[x1]);
                for k in 0..2 {
                    let top = a[k] + fx * (b[k] - a[k]);
                    let bot = c[k] + fx * (d[k] - c[k]);
                    o[k] = factor * (top + fy * (bot - top));
                }
            }
        });
    out
}

/// Everything the patch search and refinement read at one level.
struct Level<'a> {
    w: usize,
    h: usize,
    a: &'a [f32],
    ax: Vec<f32>,
    ay: Vec<f32>,
    av: &'a [bool],
    b: &'a [f32],
    bv: &'a [bool],
    a_bad: Vec<u32>,
    b_bad: Vec<u32>,
    /// No texel of `b` is invalid, so samples need no validity check.
    b_clear: bool,
    /// Texels whose bilinear cell (the texel, its right, lower and
    /// lower-right neighbours) is valid in `b`: a sample based there may be
    /// used. Empty when `b_clear`.
    b_cell: Vec<bool>,
}

impl<'a> Level<'a> {
    fn new(pa: &'a Plane<'_>, pb: &'a Plane<'_>) -> Level<'a> {
        let (w, h) = (pa.w, pa.h);
        let b_bad = invalid_sat(&pb.m, w, h);
        Level {
            w,
            h,
            ax: grad_x(&pa.v, w),
            ay: grad_y(&pa.v, w, h),
            a: &pa.v,
            av: &pa.m,
            b: &pb.v,
            bv: &pb.m,
            a_bad: invalid_sat(&pa.m, w, h),
            b_clear: b_bad.last() == Some(&0),
            b_cell: if b_bad.last() == Some(&0) {
                Vec::new()
            } else {
                cell_valid(&pb.m, w, h)
            },
            b_bad,
        }
    }
}

/// Patch origins along one axis: every `stride`, plus one flush with the
/// end so the whole axis is covered; a single clipped patch when the axis
/// is shorter than a patch.
fn grid_starts(len: usize, patch: usize, stride: usize) -> Vec<usize> {
    if len <= patch {
        return vec![0];
    }
    let last = len - patch;
    let mut s: Vec<usize> = (0..=last).step_by(stride.max(1)).collect();
    if s.last() != Some(&last) {
        s.push(last);
    }
    s
}

/// The patch layout of one level, and for each texel row the range of patch
/// rows covering it.
struct PatchGrid {
    xs: Vec<usize>,
    ys: Vec<usize>,
    pw: usize,
    ph: usize,
    cover_y: Vec<(usize, usize)>,
}

impl PatchGrid {
    fn new(w: usize, h: usize, patch: usize, stride: usize) -> PatchGrid {
        let (pw, ph) = (patch.min(w), patch.min(h));
        let xs = grid_starts(w, patch, stride);
        let ys = grid_starts(h, patch, stride);
        PatchGrid {
            cover_y: cover_ranges(&ys, ph, h),
            xs,
            ys,
            pw,
            ph,
        }
    }
}

fn cover_ranges(starts: &[usize], p: usize, len: usize) -> Vec<(usize, usize)> {
    (0..len)
        .map(|x| {
            let lo = starts.partition_point(|&s| s + p <= x);
            let hi = starts.partition_point(|&s| s <= x);
            (lo, hi.max(lo))
        })
        .collect()
}

/// Raw sums over the active texels of a patch. Intensities are centred on
/// the template mean (`c` in [`PatchCtx`]) so the variance formulas below
/// do not cancel catastrophically in f32.
#[derive(Debug, Default, Clone, Copy, PartialEq)]
struct Sums {
    n: f32,
    gx: f32,
    gy: f32,
    gxx: f32,
    gxy: f32,
    gyy: f32,
    t: f32,
    tt: f32,
    gxt: f32,
    gyt: f32,
    i: f32,
    ii: f32,
    it: f32,
    gxi: f32,
    gyi: f32,
}

impl Sums {
    fn add_template(&mut self, t: f32, gx: f32, gy: f32) {
        self.n += 1.0;
        self.gx += gx;
        self.gy += gy;
        self.gxx += gx * gx;
        self.gxy += gx * gy;
        self.gyy += gy * gy;
        self.t += t;
        self.tt += t * t;
        self.gxt += gx * t;
        self.gyt += gy * t;
    }

    fn add_sample(&mut self, i: f32, t: f32, gx: f32, gy: f32) {
        self.i += i;
        self.ii += i * i;
        self.it += i * t;
        self.gxi += gx * i;
        self.gyi += gy * i;
    }
}

/// Result of evaluating one patch at one displacement.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Solved {
    /// Mean squared (normalised) residual.
    cost: f32,
    /// Gauss-Newton step to subtract from the displacement; `None` when the
    /// template has no usable gradient.
    step: Option<[f32; 2]>,
    /// Gain applied to the sampled intensities.
    k: f32,
    /// Mean of the sampled intensities (uncentred).
    mi: f32,
    /// Mean of the template (uncentred).
    mt: f32,
}

/// A patch's final displacement and the photometric model used to weigh
/// it in densification: residual r = k (b(x + u) − mi) − (a(x) − mt).
#[derive(Debug, Clone, Copy, PartialEq)]
struct PatchFit {
    u: [f32; 2],
    k: f32,
    mi: f32,
    mt: f32,
}

impl PatchFit {
    fn identity(u: [f32; 2]) -> PatchFit {
        PatchFit {
            u,
            k: 1.0,
            mi: 0.0,
            mt: 0.0,
        }
    }
}

/// Turns sums into cost, step and photometric model.
fn solve(s: &Sums, normalize: bool, c: f32) -> Solved {
    let n = s.n.max(1.0);
    let (k, mi, mt, hxx, hxy, hyy, bx, by, sse);
    if normalize {
        mi = s.i / n;
        mt = s.t / n;
        let (mgx, mgy) = (s.gx / n, s.gy / n);
        let vi = (s.ii / n - mi * mi).max(0.0);
        let vt = (s.tt / n - mt * mt).max(0.0);
        let e2 = SIGMA_EPS * SIGMA_EPS;
        k = ((vt + e2) / (vi + e2)).sqrt();
        hxx = s.gxx - n * mgx * mgx;
        hxy = s.gxy - n * mgx * mgy;
        hyy = s.gyy - n * mgy * mgy;
        bx = k * (s.gxi - n * mgx * mi) - (s.gxt - n * mgx * mt);
        by = k * (s.gyi - n * mgy * mi) - (s.gyt - n * mgy * mt);
        sse = k * k * (s.ii - n * mi * mi) - 2.0 * k * (s.it - n * mi * mt) + (s.tt - n * mt * mt);
    } else {
        (k, mi, mt) = (1.0, 0.0, 0.0);
        (hxx, hxy, hyy) = (s.gxx, s.gxy, s.gyy);
        bx = s.gxi - s.gxt;
        by = s.gyi - s.gyt;
        sse = s.ii - 2.0 * s.it + s.tt;
    }
    let cost = (sse / n).max(0.0);
    // A flat patch has no gradient: keep its displacement. A small
    // Tikhonov term lets an edge patch (aperture problem, rank-1 Hessian)
    // still move across the edge without blowing up along it.
    let tr = hxx + hyy;
    let step = if tr > n * 1e-10 {
        let lam = 1e-3 * tr;
        let (a, d) = (hxx + lam, hyy + lam);
        let det = a * d - hxy * hxy;
        let sx = (d * bx - hxy * by) / det;
        let sy = (a * by - hxy * bx) / det;
        (det > 0.0 && sx.is_finite() && sy.is_finite()).then_some([sx, sy])
    } else {
        None
    };
    let (mi, mt) = if normalize {
        (mi + c, mt + c)
    } else {
        (0.0, 0.0)
    };
    Solved {
        cost: if cost.is_finite() {
            cost
        } else {
            f32::INFINITY
        },
        step,
        k: if k.is_finite() { k } else { 1.0 },
        mi,
        mt,
    }
}

/// One patch at one level: its template sums, computed once (the point of
/// the inverse-compositional formulation), and evaluation at any
/// displacement.
struct PatchCtx<'a> {
    lv: &'a Level<'a>,
    px: usize,
    py: usize,
    pw: usize,
    ph: usize,
    /// Template mean, subtracted from all intensities.
    c: f32,
    /// Template-only sums over the valid template texels.
    tmpl: Sums,
    /// Every template texel is valid.
    full: bool,
    /// Fewest active texels a cost may be computed from.
    min_n: f32,
    normalize: bool,
    /// Largest move from the starting displacement before a patch is
    /// considered diverged.
    max_move: f32,
}

impl<'a> PatchCtx<'a> {
    fn new(
        lv: &'a Level<'a>,
        grid: &PatchGrid,
        px: usize,
        py: usize,
        normalize: bool,
    ) -> PatchCtx<'a> {
        let (pw, ph) = (grid.pw, grid.ph);
        let w = lv.w;
        // Any value near the patch mean serves as the centre; the middle
        // texel saves a pass.
        let c =
            lv.a.get((py + ph / 2) * w + px + pw / 2)
                .copied()
                .unwrap_or(0.0);
        let mut tmpl = Sums::default();
        for y in py..py + ph {
            let row = y * w + px..y * w + px + pw;
            for (((t, gx), gy), &ok) in lv.a[row.clone()]
                .iter()
                .zip(&lv.ax[row.clone()])
                .zip(&lv.ay[row.clone()])
                .zip(&lv.av[row])
            {
                if ok {
                    tmpl.add_template(t - c, *gx, *gy);
                }
            }
        }
        PatchCtx {
            lv,
            px,
            py,
            pw,
            ph,
            c,
            tmpl,
            full: rect_clear(&lv.a_bad, w, px, py, px + pw - 1, py + ph - 1),
            min_n: ((pw * ph) as f32 * 0.5).max(4.0),
            normalize,
            max_move: grid.pw.max(grid.ph) as f32,
        }
    }

    /// Sums at displacement `u`, by the fast path when the template is fully
    /// valid and the displaced patch (with its bilinear taps) lies inside
    /// valid data, else by the reference path.
    fn sums(&self, u: [f32; 2]) -> Sums {
        let (fx, fy) = (u[0].floor(), u[1].floor());
        let lv = self.lv;
        let ix = self.px as f32 + fx;
        let iy = self.py as f32 + fy;
        let inside = ix >= 0.0
            && iy >= 0.0
            && ix + self.pw as f32 <= (lv.w - 1) as f32
            && iy + self.ph as f32 <= (lv.h - 1) as f32;
        if inside {
            let (ix, iy) = (ix as usize, iy as usize);
            let (ax, ay) = (u[0] - fx, u[1] - fy);
            let fast = if rect_clear(&lv.b_bad, lv.w, ix, iy, ix + self.pw, iy + self.ph) {
                if self.full {
                    self.sums_fast::<false>(ix, iy, ax, ay)
                } else {
                    self.sums_fast::<true>(ix, iy, ax, ay)
                }
            } else {
                self.sums_masked(ix, iy, ax, ay)
            };
            if let Some(s) = fast {
                return s;
            }
        }
        self.sums_reference(u)
    }

    /// Inside the image but near invalid `b` (a chart edge): the active set
    /// changes with the displacement, so the template sums are taken along
    /// with the sample sums, over texels valid in `a` whose bilinear cell in
    /// `b` is valid. Same bilinear weights for all texels, as in the fast
    /// path.
    fn sums_masked(&self, ix: usize, iy: usize, ax: f32, ay: f32) -> Option<Sums> {
        let lv = self.lv;
        let (w, pw, c) = (lv.w, self.pw, self.c);
        let wts = [
            (1.0 - ax) * (1.0 - ay),
            ax * (1.0 - ay),
            (1.0 - ax) * ay,
            ax * ay,
        ];
        let mut s = Sums::default();
        for y in 0..self.ph {
            let t0 = (self.py + y) * w + self.px;
            let b0 = (iy + y) * w + ix;
            let t = lv.a.get(t0..t0 + pw)?;
            let gx = lv.ax.get(t0..t0 + pw)?;
            let gy = lv.ay.get(t0..t0 + pw)?;
            let ok = lv.av.get(t0..t0 + pw)?;
            let cell = lv.b_cell.get(b0..b0 + pw)?;
            let r0 = lv.b.get(b0..b0 + pw + 1)?;
            let r1 = lv.b.get(b0 + w..b0 + w + pw + 1)?;
            for x in 0..pw {
                if !(ok[x] && cell[x]) {
                    continue;
                }
                let i =
                    wts[0] * r0[x] + wts[1] * r0[x + 1] + wts[2] * r1[x] + wts[3] * r1[x + 1] - c;
                let tc = t[x] - c;
                s.add_template(tc, gx[x], gy[x]);
                s.add_sample(i, tc, gx[x], gy[x]);
            }
        }
        Some(s)
    }

    /// All taps inside valid data of `b`: the bilinear weights are the same
    /// for every texel of a translated patch, and no texel needs a check.
    /// With `MASKED`, template texels invalid in `a` get a zero sample, which
    /// removes them from every sample sum (the template sums already leave
    /// them out).
    fn sums_fast<const MASKED: bool>(
        &self,
        ix: usize,
        iy: usize,
        ax: f32,
        ay: f32,
    ) -> Option<Sums> {
        let lv = self.lv;
        let (w, pw, c) = (lv.w, self.pw, self.c);
        let (w00, w10, w01, w11) = (
            (1.0 - ax) * (1.0 - ay),
            ax * (1.0 - ay),
            (1.0 - ax) * ay,
            ax * ay,
        );
        let mut s = self.tmpl;
        // Four independent lanes (one SSE register) let the compiler
        // vectorise the reductions, which strict f32 ordering forbids for a
        // single accumulator.
        const L: usize = 4;
        let (mut si, mut sii, mut sit, mut sgx, mut sgy) = (
            [0.0f32; L],
            [0.0f32; L],
            [0.0f32; L],
            [0.0f32; L],
            [0.0f32; L],
        );
        let mut buf = [0.0f32; MAX_PATCH];
        for y in 0..self.ph {
            let t0 = (self.py + y) * w + self.px;
            let b0 = (iy + y) * w + ix;
            let t = lv.a.get(t0..t0 + pw)?;
            let gx = lv.ax.get(t0..t0 + pw)?;
            let gy = lv.ay.get(t0..t0 + pw)?;
            let r0 = lv.b.get(b0..b0 + pw + 1)?;
            let r1 = lv.b.get(b0 + w..b0 + w + pw + 1)?;
            let row = buf.get_mut(..pw)?;
            for ((o, (p, q)), (r, u)) in row
                .iter_mut()
                .zip(r0.iter().zip(&r0[1..]))
                .zip(r1.iter().zip(&r1[1..]))
            {
                *o = w00 * p + w10 * q + w01 * r + w11 * u - c;
            }
            if MASKED {
                for (o, &ok) in row.iter_mut().zip(lv.av.get(t0..t0 + pw)?) {
                    *o = if ok { *o } else { 0.0 };
                }
            }
            let quads = row
                .chunks_exact(L)
                .zip(t.chunks_exact(L))
                .zip(gx.chunks_exact(L).zip(gy.chunks_exact(L)));
            for ((i4, t4), (gx4, gy4)) in quads {
                for l in 0..L {
                    let i = i4[l];
                    si[l] += i;
                    sii[l] += i * i;
                    sit[l] += i * (t4[l] - c);
                    sgx[l] += gx4[l] * i;
                    sgy[l] += gy4[l] * i;
                }
            }
            let done = pw - pw % L;
            for x in done..pw {
                let i = row[x];
                si[0] += i;
                sii[0] += i * i;
                sit[0] += i * (t[x] - c);
                sgx[0] += gx[x] * i;
                sgy[0] += gy[x] * i;
            }
        }
        let sum = |a: [f32; L]| a.iter().sum::<f32>();
        s.i = sum(si);
        s.ii = sum(sii);
        s.it = sum(sit);
        s.gxi = sum(sgx);
        s.gyi = sum(sgy);
        Some(s)
    }

    /// Per-texel checks: texels invalid in `a`, or whose sample leaves the
    /// image or touches invalid `b`, are left out of every sum.
    fn sums_reference(&self, u: [f32; 2]) -> Sums {
        let lv = self.lv;
        let mut s = Sums::default();
        for y in self.py..self.py + self.ph {
            for x in self.px..self.px + self.pw {
                let p = y * lv.w + x;
                if !lv.av.get(p).copied().unwrap_or(false) {
                    continue;
                }
                let Some(i) =
                    sample_checked(lv.b, lv.bv, lv.w, lv.h, x as f32 + u[0], y as f32 + u[1])
                else {
                    continue;
                };
                let at = |v: &[f32]| v.get(p).copied().unwrap_or(0.0);
                let (t, gx, gy) = (at(lv.a) - self.c, at(&lv.ax), at(&lv.ay));
                s.add_template(t, gx, gy);
                s.add_sample(i - self.c, t, gx, gy);
            }
        }
        s
    }

    fn eval(&self, u: [f32; 2]) -> Option<Solved> {
        if !(u[0].is_finite() && u[1].is_finite()) || self.tmpl.n < self.min_n {
            return None;
        }
        let s = self.sums(u);
        (s.n >= self.min_n).then(|| solve(&s, self.normalize, self.c))
    }

    /// Up to `iters` Gauss-Newton steps from `u0`; returns the best
    /// displacement seen. Patches without enough valid texels or gradient
    /// keep `u0`.
    fn refine(&self, u0: [f32; 2], iters: u32) -> (PatchFit, f32) {
        let mut u = u0;
        let mut best: Option<(PatchFit, f32)> = None;
        for it in 0..=iters {
            let Some(s) = self.eval(u) else { break };
            if best.is_none_or(|(_, c)| s.cost < c) {
                let fit = PatchFit {
                    u,
                    k: s.k,
                    mi: s.mi,
                    mt: s.mt,
                };
                best = Some((fit, s.cost));
            }
            if it == iters {
                break;
            }
            let Some(d) = s.step else { break };
            let next = [u[0] - d[0], u[1] - d[1]];
            if (next[0] - u0[0]).hypot(next[1] - u0[1]) > self.max_move {
                break;
            }
            u = next;
            if d[0].hypot(d[1]) < CONVERGED {
                break;
            }
        }
        best.unwrap_or((PatchFit::identity(u0), f32::INFINITY))
    }
}

/// Inverse search for every patch of the level, in two halves with a
/// propagation step between them.
fn patch_search(
    lv: &Level,
    grid: &PatchGrid,
    init: &[[f32; 2]],
    params: &FlowParams,
) -> Vec<PatchFit> {
    let (nx, ny) = (grid.xs.len(), grid.ys.len());
    let first = params.gd_iterations / 2;
    let second = params.gd_iterations - first;
    let origin = |idx: usize| (grid.xs[idx % nx], grid.ys[idx / nx]);
    // The template sums are kept for the second half: computed once per
    // patch and level.
    let phase1: Vec<(PatchCtx, PatchFit, f32)> = (0..nx * ny)
        .into_par_iter()
        .with_min_len(MIN_PATCHES)
        .map(|idx| {
            let (px, py) = origin(idx);
            let ctx = PatchCtx::new(lv, grid, px, py, params.normalize);
            let cx = px as f32 + (grid.pw as f32 - 1.0) * 0.5;
            let cy = py as f32 + (grid.ph as f32 - 1.0) * 0.5;
            let (fit, cost) = ctx.refine(sample_flow(init, lv.w, lv.h, cx, cy), first);
            (ctx, fit, cost)
        })
        .collect();
    phase1
        .par_iter()
        .enumerate()
        .with_min_len(MIN_PATCHES)
        .map(|(idx, (ctx, fit, cost))| {
            let own = fit.u;
            let (i, j) = (idx % nx, idx / nx);
            let mut start = own;
            let mut best = *cost;
            let neighbours = [
                (i > 0).then(|| idx - 1),
                (i + 1 < nx).then_some(idx + 1),
                (j > 0).then(|| idx - nx),
                (j + 1 < ny).then_some(idx + nx),
            ];
            for q in neighbours.into_iter().flatten() {
                let Some((_, other, _)) = phase1.get(q) else {
                    continue;
                };
                let cand = other.u;
                // Nearly equal displacements cannot win by much; skip the cost.
                if (cand[0] - own[0]).hypot(cand[1] - own[1]) < 0.25 {
                    continue;
                }
                if let Some(s) = ctx.eval(cand)
                    && s.cost < best
                {
                    best = s.cost;
                    start = cand;
                }
            }
            ctx.refine(start, second).0
        })
        .collect()
}

/// Dense flow from overlapping patches: weighted average with weights
/// 1/max(R_MIN, |r|) of each patch's photometric residual at the texel.
/// Texels invalid in `a` average their patches uniformly; a sample outside
/// valid `b` counts as the largest residual (weight 1).
fn densify(lv: &Level, grid: &PatchGrid, fits: &[PatchFit]) -> Vec<[f32; 2]> {
    let (w, h) = (lv.w, lv.h);
    let (nx, pw) = (grid.xs.len(), grid.pw);
    let mut out = vec![[0.0; 2]; w * h];
    // Patch by patch along each texel row: within one patch the offset and
    // bilinear weights are constant, so the inner loop is branch-free.
    out.par_chunks_mut(w)
        .enumerate()
        .with_min_len(min_rows(w))
        .for_each_init(
            || vec![[0.0f32; 3]; w],
            |acc, (y, row)| {
                acc.fill([0.0; 3]);
                let (j0, j1) = grid.cover_y.get(y).copied().unwrap_or((0, 0));
                for j in j0..j1 {
                    for (i, &x0) in grid.xs.iter().enumerate() {
                        if let Some(f) = fits.get(j * nx + i) {
                            densify_patch_row(lv, f, x0, y, pw, acc);
                        }
                    }
                }
                for (o, a) in row.iter_mut().zip(acc.iter()) {
                    if a[2] > 0.0 {
                        *o = [a[0] / a[2], a[1] / a[2]];
                    }
                }
            },
        );
    out
}

/// Adds one patch's weighted displacement to the texels [x0, x0+pw) of row y.
fn densify_patch_row(
    lv: &Level,
    f: &PatchFit,
    x0: usize,
    y: usize,
    pw: usize,
    acc: &mut [[f32; 3]],
) {
    let w = lv.w;
    let (Some(acc), Some(t), Some(ok)) = (
        acc.get_mut(x0..x0 + pw),
        lv.a.get(y * w + x0..y * w + x0 + pw),
        lv.av.get(y * w + x0..y * w + x0 + pw),
    ) else {
        return;
    };
    let (fx, fy) = (f.u[0].floor(), f.u[1].floor());
    let (ax, ay) = (f.u[0] - fx, f.u[1] - fy);
    let (w00, w10, w01, w11) = (
        (1.0 - ax) * (1.0 - ay),
        ax * (1.0 - ay),
        (1.0 - ax) * ay,
        ax * ay,
    );
    let (sx, sy) = (x0 as f32 + fx, y as f32 + fy);
    let inside =
        sx >= 0.0 && sy >= 0.0 && sx + pw as f32 <= (w - 1) as f32 && sy + 1.0 <= (lv.h - 1) as f32;
    let weight = |s: f32, t: f32| 1.0 / (f.k * (s - f.mi) - (t - f.mt)).abs().max(R_MIN);
    if inside {
        let (sx, sy) = (sx as usize, sy as usize);
        let b0 = sy * w + sx;
        if let (Some(r0), Some(r1)) = (lv.b.get(b0..b0 + pw + 1), lv.b.get(b0 + w..b0 + w + pw + 1))
        {
            let taps = r0.iter().zip(&r0[1..]).zip(r1.iter().zip(&r1[1..]));
            let rows = acc.iter_mut().zip(t.iter().zip(ok)).zip(taps);
            if lv.b_clear {
                for ((a, (&t, &ok)), ((p, q), (r, u))) in rows {
                    let s = w00 * p + w10 * q + w01 * r + w11 * u;
                    let wgt = if ok { weight(s, t) } else { 1.0 };
                    a[0] += wgt * f.u[0];
                    a[1] += wgt * f.u[1];
                    a[2] += wgt;
                }
                return;
            }
            if let Some(cell) = lv.b_cell.get(b0..b0 + pw) {
                for (((a, (&t, &ok)), ((p, q), (r, u))), &cell) in rows.zip(cell) {
                    let s = w00 * p + w10 * q + w01 * r + w11 * u;
                    let wgt = if ok && cell { weight(s, t) } else { 1.0 };
                    a[0] += wgt * f.u[0];
                    a[1] += wgt * f.u[1];
                    a[2] += wgt;
                }
                return;
            }
        }
    }
    for (dx, (a, (&t, &ok))) in acc.iter_mut().zip(t.iter().zip(ok)).enumerate() {
        let s = sample_checked(
            lv.b,
            lv.bv,
            w,
            lv.h,
            (x0 + dx) as f32 + f.u[0],
            y as f32 + f.u[1],
        );
        let wgt = match s {
            Some(s) if ok => weight(s, t),
            _ => 1.0,
        };
        let wgt = if wgt.is_finite() { wgt } else { 1.0 };
        a[0] += wgt * f.u[0];
        a[1] += wgt * f.u[1];
        a[2] += wgt;
    }
}

// ---------------------------------------------------------------------------
// Variational refinement

/// OpenCV's `VariationalRefinement` constants: data-term normaliser ζ and
/// Charbonnier ε (both in 8-bit code values), SOR relaxation.
const VR_ZETA: f32 = 0.1;
const VR_EPS: f32 = 1e-3;
const VR_OMEGA: f32 = 1.6;
/// SOR sweeps per fixed-point iteration (OpenCV's DIS fixes it at 5 too).
const VR_SOR: u32 = 5;
/// Locally normalised images are scaled to this standard deviation (in code
/// values, a moderately textured 8-bit image) so ζ and ε keep the meaning
/// they have for OpenCV's 8-bit input.
const NORM_SCALE: f32 = 32.0;
/// Added to the local standard deviation before dividing (a quarter of an
/// 8-bit code value) so quantisation noise in flat areas is not blown up to
/// full contrast.
const NORM_EPS: f32 = 1e-3;

/// Zero-mean, unit-variance over a (2r+1)² window of valid texels, times
/// `NORM_SCALE`. Separable running box sums: along rows in f64 (so they do
/// not drift), then down columns in bands of rows, each band restarting its
/// sums so the bands run in parallel.
fn local_normalize(v: &[f32], m: &[bool], w: usize, h: usize, r: usize) -> Vec<f32> {
    // Count, Σv and Σv² of the valid texels in each texel's row window.
    let mut hn = vec![0.0f32; w * h];
    let mut h1 = vec![0.0f32; w * h];
    let mut h2 = vec![0.0f32; w * h];
    hn.par_chunks_mut(w)
        .zip(h1.par_chunks_mut(w).zip(h2.par_chunks_mut(w)))
        .enumerate()
        .with_min_len(min_rows(w))
        .for_each(|(y, (on, (o1, o2)))| {
            let (Some(vr), Some(mr)) = (row_of(v, w, y), row_of(m, w, y)) else {
                return;
            };
            let term = |x: usize| {
                let t = if mr[x] { f64::from(vr[x]) } else { 0.0 };
                (f64::from(u8::from(mr[x])), t, t * t)
            };
            let (mut rn, mut r1, mut r2) = (0.0f64, 0.0f64, 0.0f64);
            for x in 0..r.min(w) {
                let (a, b, c) = term(x);
                (rn, r1, r2) = (rn + a, r1 + b, r2 + c);
            }
            for x in 0..w {
                if x + r < w {
                    let (a, b, c) = term(x + r);
                    (rn, r1, r2) = (rn + a, r1 + b, r2 + c);
                }
                if x > r {
                    let (a, b, c) = term(x - r - 1);
                    (rn, r1, r2) = (rn - a, r1 - b, r2 - c);
                }
                (on[x], o1[x], o2[x]) = (rn as f32, r1 as f32, r2 as f32);
            }
        });
    const BAND: usize = 32;
    let mut out = vec![0.0; w * h];
    out.par_chunks_mut(w * BAND)
        .enumerate()
        .for_each(|(band, rows)| {
            let y0 = band * BAND;
            let mut acc = [vec![0.0f32; w], vec![0.0f32; w], vec![0.0f32; w]];
            let add = |acc: &mut [Vec<f32>; 3], yy: usize, sign: f32| {
                for (a, src) in acc.iter_mut().zip([&hn, &h1, &h2]) {
                    let Some(s) = row_of(src, w, yy) else {
                        continue;
                    };
                    for (a, s) in a.iter_mut().zip(s) {
                        *a += sign * s;
                    }
                }
            };
            for yy in y0.saturating_sub(r)..(y0 + r).min(h) {
                add(&mut acc, yy, 1.0);
            }
            for (dy, orow) in rows.chunks_mut(w).enumerate() {
                let y = y0 + dy;
                if y + r < h {
                    add(&mut acc, y + r, 1.0);
                }
                // The band's first row starts from a fresh sum.
                if dy > 0 && y > r {
                    add(&mut acc, y - r - 1, -1.0);
                }
                let Some(vr) = row_of(v, w, y) else { continue };
                let [an, a1, a2] = &acc;
                for ((((o, &val), &n), &s1), &s2) in orow.iter_mut().zip(vr).zip(an).zip(a1).zip(a2)
                {
                    // n is a small integer; below one half means no valid texel.
                    let inv = if n > 0.5 { 1.0 / n } else { 0.0 };
                    let mean = s1 * inv;
                    let var = (s2 * inv - mean * mean).max(0.0);
                    *o = if n > 0.5 {
                        (val - mean) / (var.sqrt() + NORM_EPS) * NORM_SCALE
                    } else {
                        0.0
                    };
                }
            }
        });
    out
}

/// Linear system of one texel: A = [a11 a12; a12 a22], right side (b1, b2)
/// (the per-texel form the tests build systems from).
#[cfg(test)]
#[derive(Debug, Clone, Copy, Default, PartialEq)]
struct Coef {
    a11: f32,
    a12: f32,
    a22: f32,
    b1: f32,
    b2: f32,
}

/// Values per texel of the split SOR system (see [`SplitSystem`]): 1/a11,
/// a12, 1/a22, b1, b2 and the weights to the left, right, upper and lower
/// neighbours.
const KINDS: usize = 9;

/// The linear system of one fixed-point iteration, split by colour
/// ((x + y) mod 2) for red-black SOR. Colour c, row y holds the texels
/// x = 2k + (x mod 2) at index k, as nine runs of `hw` values per row
/// (structure of arrays, so a sweep loads contiguous slices). Invalid texels
/// have a12 = b = weights = 0 and unit diagonal, which keeps their increment
/// at 0.
struct SplitSystem {
    w: usize,
    h: usize,
    hw: usize,
    colours: [Vec<f32>; 2],
}

impl SplitSystem {
    fn new(w: usize, h: usize) -> SplitSystem {
        let hw = w.div_ceil(2);
        SplitSystem {
            w,
            h,
            hw,
            colours: [vec![0.0; KINDS * hw * h], vec![0.0; KINDS * hw * h]],
        }
    }

    /// Fills every texel from `f(x, y)`: its system (a11 and a22 not yet
    /// inverted) and its four neighbour weights, or `None` for a fixed texel.
    /// The per-texel form of the row builder in [`fixed_point_step`], for
    /// tests.
    #[cfg(test)]
    fn fill(&mut self, f: impl Fn(usize, usize) -> Option<(Coef, [f32; 4])> + Sync) {
        let (w, hw) = (self.w, self.hw);
        let [c0, c1] = &mut self.colours;
        c0.par_chunks_mut(KINDS * hw)
            .zip(c1.par_chunks_mut(KINDS * hw))
            .enumerate()
            .with_min_len(min_rows(w))
            .for_each(|(y, (b0, b1))| {
                for x in 0..w {
                    let block = if (x + y) % 2 == 0 { &mut *b0 } else { &mut *b1 };
                    let vals = match f(x, y) {
                        Some((c, nb)) => [
                            1.0 / c.a11,
                            c.a12,
                            1.0 / c.a22,
                            c.b1,
                            c.b2,
                            nb[0],
                            nb[1],
                            nb[2],
                            nb[3],
                        ],
                        None => [1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
                    };
                    for (kind, v) in vals.into_iter().enumerate() {
                        if let Some(o) = block.get_mut(kind * hw + x / 2) {
                            *o = v;
                        }
                    }
                }
            });
    }
}

/// Scratch buffers of the variational refinement, reused across its
/// fixed-point iterations. The flow is held as two planes (`fu`, `fv`) so
/// that the per-row loops run over plain `f32` slices.
struct VarWork {
    fu: Vec<f32>,
    fv: Vec<f32>,
    i1w: Vec<f32>,
    data_ok: Vec<bool>,
    iz: Vec<f32>,
    ix: Vec<f32>,
    iy: Vec<f32>,
    wr: Vec<f32>,
    wd: Vec<f32>,
    sys: SplitSystem,
    /// Increments per colour, with a frame of zeros (see [`sor_sweeps`]).
    du: [Vec<f32>; 2],
    dv: [Vec<f32>; 2],
}

impl VarWork {
    fn new(w: usize, h: usize, flow: &[[f32; 2]]) -> VarWork {
        let n = w * h;
        let framed = (w.div_ceil(2) + 2) * (h + 2);
        VarWork {
            fu: flow.iter().map(|d| d[0]).collect(),
            fv: flow.iter().map(|d| d[1]).collect(),
            i1w: vec![0.0; n],
            data_ok: vec![false; n],
            iz: vec![0.0; n],
            ix: vec![0.0; n],
            iy: vec![0.0; n],
            wr: vec![0.0; n],
            wd: vec![0.0; n],
            sys: SplitSystem::new(w, h),
            du: [vec![0.0; framed], vec![0.0; framed]],
            dv: [vec![0.0; framed], vec![0.0; framed]],
        }
    }
}

/// OpenCV's variational refinement as DIS uses it: `variational_iterations`
/// fixed-point iterations of [`VR_SOR`] red-black SOR sweeps each. Unlike
/// OpenCV, each fixed-point iteration warps `b` again by the current flow
/// (the classic warping scheme) instead of only re-weighting around the
/// first linearisation; that costs one warp per iteration and converges
/// further under large deformations. Texels invalid in `a` keep their flow;
/// texels whose target is outside valid `b` get no data term (the
/// smoothness term fills them in).
fn variational_refine(lv: &Level, flow: &mut [[f32; 2]], params: &FlowParams) {
    let (w, h) = (lv.w, lv.h);
    // The compared images do not depend on the flow: prepare them once.
    let (i0, i1) = if params.normalize {
        let r = (params.patch_size / 2) as usize;
        rayon::join(
            || local_normalize(lv.a, lv.av, w, h, r),
            || local_normalize(lv.b, lv.bv, w, h, r),
        )
    } else {
        (
            lv.a.iter().map(|x| x * 255.0).collect(),
            lv.b.iter().map(|x| x * 255.0).collect(),
        )
    };
    let mut work = VarWork::new(w, h, flow);
    for _ in 0..params.variational_iterations {
        fixed_point_step(lv, &i0, &i1, params, &mut work);
    }
    for ((f, &u), &v) in flow.iter_mut().zip(&work.fu).zip(&work.fv) {
        *f = [u, v];
    }
}

/// A row copied with one replicated texel at each end, so that the left and
/// right neighbours of texel x are at x and x + 2 for every x.
fn padded(row: &[f32], out: &mut Vec<f32>) {
    out.clear();
    out.push(row.first().copied().unwrap_or(0.0));
    out.extend_from_slice(row);
    out.push(row.last().copied().unwrap_or(0.0));
}

/// One linearisation of the energy around the current flow (after warping
/// `i1` by it), solved for the increment by [`VR_SOR`] red-black SOR sweeps.
fn fixed_point_step(lv: &Level, i0: &[f32], i1: &[f32], params: &FlowParams, work: &mut VarWork) {
    let (w, h) = (lv.w, lv.h);
    let mr = min_rows(w);
    let av = lv.av;
    // Warp the second image and linearise around the current flow.
    let (fu, fv) = (&work.fu, &work.fv);
    work.i1w
        .par_chunks_mut(w)
        .zip(work.data_ok.par_chunks_mut(w))
        .zip(work.iz.par_chunks_mut(w))
        .enumerate()
        .with_min_len(mr)
        .for_each(|(y, ((row, ok), iz))| {
            for (x, ((o, k), z)) in row
                .iter_mut()
                .zip(ok.iter_mut())
                .zip(iz.iter_mut())
                .enumerate()
            {
                let p = y * w + x;
                let s = if av.get(p).copied().unwrap_or(false) {
                    sample_checked(i1, lv.bv, w, h, x as f32 + fu[p], y as f32 + fv[p])
                } else {
                    None
                };
                let base = i0.get(p).copied().unwrap_or(0.0);
                *k = s.is_some();
                // Where there is no sample, the average below is i0 and the
                // temporal difference 0.
                *o = s.unwrap_or(base);
                *z = *o - base;
            }
        });
    // Spatial derivatives of the average of the two images.
    let i1w = &work.i1w;
    let avg = |y: usize, x: usize| 0.5 * (i0[y * w + x] + i1w[y * w + x]);
    work.ix
        .par_chunks_mut(w)
        .zip(work.iy.par_chunks_mut(w))
        .enumerate()
        .with_min_len(mr)
        .for_each(|(y, (gx, gy))| {
            let (yu, yd) = (y.saturating_sub(1), (y + 1).min(h - 1));
            for (x, (gx, gy)) in gx.iter_mut().zip(gy.iter_mut()).enumerate() {
                // Central differences, replicated at the border (as `grad_x`).
                let (xl, xr) = (x.saturating_sub(1), (x + 1).min(w - 1));
                *gx = 0.5 * (avg(y, xr) - avg(y, xl));
                *gy = 0.5 * (avg(yd, x) - avg(yu, x));
            }
        });

    // Charbonnier weight of the smoothness term from forward differences,
    // on the edges to the right and down; none into or out of an invalid
    // texel.
    let alpha2 = params.alpha * 0.5;
    let eps2 = VR_EPS * VR_EPS;
    work.wr
        .par_chunks_mut(w)
        .zip(work.wd.par_chunks_mut(w))
        .enumerate()
        .with_min_len(mr)
        .for_each_init(
            || (Vec::with_capacity(w + 2), Vec::with_capacity(w + 2)),
            |(pu, pv), (y, (er, ed))| {
                let yd = (y + 1).min(h - 1);
                let (Some(u), Some(v), Some(ud), Some(vd), Some(ok), Some(okd)) = (
                    row_of(fu, w, y),
                    row_of(fv, w, y),
                    row_of(fu, w, yd),
                    row_of(fv, w, yd),
                    row_of(av, w, y),
                    row_of(av, w, yd),
                ) else {
                    return;
                };
                padded(u, pu);
                padded(v, pv);
                let down = y + 1 < h;
                for x in 0..w {
                    let (ux, vx) = (pu[x + 2] - u[x], pv[x + 2] - v[x]);
                    let (uy, vy) = (ud[x] - u[x], vd[x] - v[x]);
                    let ws = alpha2 / (ux * ux + uy * uy + vx * vx + vy * vy + eps2).sqrt();
                    let right_ok = x + 1 < w && ok[x] && ok[(x + 1).min(w - 1)];
                    er[x] = if right_ok { ws } else { 0.0 };
                    ed[x] = if down && ok[x] && okd[x] { ws } else { 0.0 };
                }
            },
        );

    // The system per texel, row by row over plain slices: data terms
    // (second derivatives are central differences of the first ones) and
    // the smoothness pull towards the neighbours' current flow.
    let zeta2 = VR_ZETA * VR_ZETA;
    let (delta2, gamma2) = (params.delta * 0.5, params.gamma * 0.5);
    let (ix, iy, iz, dok) = (&work.ix, &work.iy, &work.iz, &work.data_ok);
    let (wr, wd) = (&work.wr, &work.wd);
    let hw = w.div_ceil(2);
    let [c0, c1] = &mut work.sys.colours;
    c0.par_chunks_mut(KINDS * hw)
        .zip(c1.par_chunks_mut(KINDS * hw))
        .enumerate()
        .with_min_len(mr)
        .for_each_init(
            || {
                let rows: [Vec<f32>; KINDS] = std::array::from_fn(|_| vec![0.0; w]);
                let pads: [Vec<f32>; 5] = std::array::from_fn(|_| Vec::with_capacity(w + 2));
                (rows, pads, vec![0.0f32; w])
            },
            |(out, pads, zeros), (y, (b0, b1))| {
                let (yu, yd) = (y.saturating_sub(1), (y + 1).min(h - 1));
                let r = |v, yy| row_or_empty(v, w, yy);
                let (gx, gy, gz) = (r(ix, y), r(iy, y), r(iz, y));
                let (gx_u, gx_d, gy_u, gy_d, gz_u, gz_d) = (
                    r(ix, yu),
                    r(ix, yd),
                    r(iy, yu),
                    r(iy, yd),
                    r(iz, yu),
                    r(iz, yd),
                );
                let (u, v, u_u, u_d, v_u, v_d) = (
                    r(fu, y),
                    r(fv, y),
                    r(fu, yu),
                    r(fu, yd),
                    r(fv, yu),
                    r(fv, yd),
                );
                let (er, ed) = (r(wr, y), r(wd, y));
                // The upper edge of texel x is the lower edge of the texel above.
                let eu: &[f32] = if y > 0 { r(wd, y - 1) } else { zeros };
                let (Some(ok), Some(valid)) = (row_of(dok, w, y), row_of(av, w, y)) else {
                    return;
                };
                let [pgx, pgz, pu, pv, pwr] = pads;
                padded(gx, pgx);
                padded(gz, pgz);
                padded(u, pu);
                padded(v, pv);
                // The left edge of texel x is the right edge of x − 1.
                pwr.clear();
                pwr.push(0.0);
                pwr.extend_from_slice(er);
                let rows = [
                    gx, gy, gz, gx_u, gx_d, gy_u, gy_d, gz_u, gz_d, u, v, u_u, u_d, v_u, v_d, er,
                    ed, eu,
                ];
                if rows.iter().any(|r| r.len() < w) || ok.len() < w || valid.len() < w {
                    return;
                }
                // Exact lengths let the compiler drop the bounds checks and
                // vectorise the loop (square roots and divisions included).
                let (pgx, pgz, pu, pv, pwr) = (
                    &pgx[..w + 2],
                    &pgz[..w + 2],
                    &pu[..w + 2],
                    &pv[..w + 2],
                    &pwr[..w + 1],
                );
                let [o0, o1, o2, o3, o4, o5, o6, o7, o8] = out;
                let (o0, o1, o2, o3, o4) = (
                    &mut o0[..w],
                    &mut o1[..w],
                    &mut o2[..w],
                    &mut o3[..w],
                    &mut o4[..w],
                );
                let (o5, o6, o7, o8) = (&mut o5[..w], &mut o6[..w], &mut o7[..w], &mut o8[..w]);
                for x in 0..w {
                    let m = if ok[x] { 1.0 } else { 0.0 };
                    // Brightness constancy, normalised by the gradient magnitude.
                    let (ax, ay, az) = (gx[x], gy[x], gz[x]);
                    let dn = 1.0 / (ax * ax + ay * ay + zeta2);
                    let wb = m * delta2 / (az * az * dn + eps2).sqrt() * dn;
                    // Gradient constancy.
                    let xx = 0.5 * (pgx[x + 2] - pgx[x]);
                    let xy = 0.5 * (gx_d[x] - gx_u[x]);
                    let yy = 0.5 * (gy_d[x] - gy_u[x]);
                    let xz = 0.5 * (pgz[x + 2] - pgz[x]);
                    let yz = 0.5 * (gz_d[x] - gz_u[x]);
                    let dn1 = 1.0 / (xx * xx + xy * xy + zeta2);
                    let dn2 = 1.0 / (yy * yy + xy * xy + zeta2);
                    let wg = m * gamma2 / (xz * xz * dn1 + yz * yz * dn2 + eps2).sqrt();
                    // Smoothness: weights of the four edges.
                    let (kl, kr, kd) = (pwr[x], er[x], ed[x]);
                    let ku = eu[x];
                    let ks = kl + kr + ku + kd;
                    let (su, sv) = (
                        kl * (pu[x] - u[x])
                            + kr * (pu[x + 2] - u[x])
                            + ku * (u_u[x] - u[x])
                            + kd * (u_d[x] - u[x]),
                        kl * (pv[x] - v[x])
                            + kr * (pv[x + 2] - v[x])
                            + ku * (v_u[x] - v[x])
                            + kd * (v_d[x] - v[x]),
                    );
                    let a11 = zeta2 + wb * ax * ax + wg * (xx * xx * dn1 + xy * xy * dn2) + ks;
                    let a12 = wb * ax * ay + wg * (xx * xy * dn1 + xy * yy * dn2);
                    let a22 = zeta2 + wb * ay * ay + wg * (xy * xy * dn1 + yy * yy * dn2) + ks;
                    let b1 = su - wb * az * ax - wg * (xx * xz * dn1 + xy * yz * dn2);
                    let b2 = sv - wb * az * ay - wg * (xy * xz * dn1 + yy * yz * dn2);
                    // A fixed texel keeps a zero increment (unit diagonal, no
                    // coupling); its edge weights are already 0. So does a
                    // valid texel with no valid neighbour: without the
                    // smoothness term its data term alone, which on flat
                    // texture is rounding noise, would move it anywhere;
                    // it keeps the densified flow.
                    let free = valid[x] && ks > 0.0;
                    let keep = if free { 1.0 } else { 0.0 };
                    o0[x] = if free { 1.0 / a11 } else { 1.0 };
                    o1[x] = keep * a12;
                    o2[x] = if free { 1.0 / a22 } else { 1.0 };
                    o3[x] = keep * b1;
                    o4[x] = keep * b2;
                    (o5[x], o6[x], o7[x], o8[x]) = (keep * kl, keep * kr, keep * ku, keep * kd);
                }
                scatter_row(y, w, out, b0, b1);
            },
        );

    for d in work.du.iter_mut().chain(work.dv.iter_mut()) {
        d.fill(0.0);
    }
    sor_sweeps(&work.sys, &mut work.du, &mut work.dv, VR_SOR);
    let (du, dv) = (&work.du, &work.dv);
    work.fu
        .par_chunks_mut(w)
        .zip(work.fv.par_chunks_mut(w))
        .enumerate()
        .with_min_len(mr)
        .for_each(|(y, (ru, rv))| {
            for (x, (u, v)) in ru.iter_mut().zip(rv.iter_mut()).enumerate() {
                let colour = (x + y) % 2;
                let q = (y + 1) * (hw + 2) + x / 2 + 1;
                let (a, b) = (du[colour][q], dv[colour][q]);
                if a.is_finite() && b.is_finite() {
                    *u += a;
                    *v += b;
                }
            }
        });
}

/// Moves one row of the system, held as `KINDS` full rows, into the two
/// colour blocks of a [`SplitSystem`] row.
fn scatter_row(y: usize, w: usize, rows: &[Vec<f32>; KINDS], b0: &mut [f32], b1: &mut [f32]) {
    let hw = w.div_ceil(2);
    for (kind, src) in rows.iter().enumerate() {
        for (colour, block) in [&mut *b0, &mut *b1].into_iter().enumerate() {
            let off = (y + colour) % 2;
            let Some(dst) = block.get_mut(kind * hw..(kind + 1) * hw) else {
                continue;
            };
            for (d, s) in dst.iter_mut().zip(src.iter().skip(off).step_by(2)) {
                *d = *s;
            }
        }
    }
}

/// Red-black SOR sweeps on a [`SplitSystem`], updating the increments `du`,
/// `dv` in place. Per colour they are stored like the system but with a
/// frame of zeros, (h + 2) rows of hw + 2 values, texel (y, k) at
/// (y + 1)(hw + 2) + k + 1. A texel's four neighbours are then the other
/// colour at indices k - 1 + (x mod 2), k + (x mod 2) (left, right) and k
/// in the rows above and below: contiguous slices, so a half-sweep is a
/// plain vectorisable loop over rows that run in parallel.
fn sor_sweeps(sys: &SplitSystem, du: &mut [Vec<f32>; 2], dv: &mut [Vec<f32>; 2], sweeps: u32) {
    let (w, h, hw) = (sys.w, sys.h, sys.hw);
    let stride = hw + 2;
    for _ in 0..sweeps {
        for colour in 0..2 {
            let [u0, u1] = &mut *du;
            let [v0, v1] = &mut *dv;
            let ((own_u, oth_u), (own_v, oth_v)) = if colour == 0 {
                ((u0, &*u1), (v0, &*v1))
            } else {
                ((u1, &*u0), (v1, &*v0))
            };
            let cs = &sys.colours[colour];
            own_u
                .par_chunks_mut(stride)
                .zip(own_v.par_chunks_mut(stride))
                .enumerate()
                .skip(1)
                .take(h)
                .with_min_len(min_rows(hw))
                .for_each(|(yy, (ru, rv))| {
                    let y = yy - 1;
                    let off = (y + colour) % 2;
                    let n = (w - off).div_ceil(2);
                    let base = yy * stride + 1;
                    let (Some(block), Some(ru), Some(rv)) = (
                        cs.get(y * KINDS * hw..(y + 1) * KINDS * hw),
                        ru.get_mut(1..1 + n),
                        rv.get_mut(1..1 + n),
                    ) else {
                        return;
                    };
                    let kind = |i: usize| block.get(i * hw..i * hw + n);
                    let (Some(ia11), Some(a12), Some(ia22), Some(b1), Some(b2)) =
                        (kind(0), kind(1), kind(2), kind(3), kind(4))
                    else {
                        return;
                    };
                    let (Some(wl), Some(wr), Some(wu), Some(wd)) =
                        (kind(5), kind(6), kind(7), kind(8))
                    else {
                        return;
                    };
                    let su_at = |from: usize| oth_u.get(from..from + n);
                    let sv_at = |from: usize| oth_v.get(from..from + n);
                    let (Some(ul), Some(ur), Some(uu), Some(ud)) = (
                        su_at(base + off - 1),
                        su_at(base + off),
                        su_at(base - stride),
                        su_at(base + stride),
                    ) else {
                        return;
                    };
                    let (Some(vl), Some(vr), Some(vu), Some(vd)) = (
                        sv_at(base + off - 1),
                        sv_at(base + off),
                        sv_at(base - stride),
                        sv_at(base + stride),
                    ) else {
                        return;
                    };
                    for k in 0..n {
                        let su = wl[k] * ul[k] + wr[k] * ur[k] + wu[k] * uu[k] + wd[k] * ud[k];
                        let sv = wl[k] * vl[k] + wr[k] * vr[k] + wu[k] * vu[k] + wd[k] * vd[k];
                        let (d0, d1) = (ru[k], rv[k]);
                        let u = d0 + VR_OMEGA * ((su + b1[k] - d1 * a12[k]) * ia11[k] - d0);
                        let v = d1 + VR_OMEGA * ((sv + b2[k] - u * a12[k]) * ia22[k] - d1);
                        ru[k] = u;
                        rv[k] = v;
                    }
                });
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;
    use proptest::prelude::*;

    /// A smooth random texture: sinusoids with wavelengths 6..64 texels and
    /// a 1/f spectrum, in about [0.1, 0.9], defined everywhere so it can be
    /// sampled at sub-texel offsets exactly.
    struct Texture(Vec<[f32; 4]>);
    impl Texture {
        fn new(seed: u64) -> Texture {
            let mut r = Rng::new(seed);
            let mut waves: Vec<[f32; 4]> = (0..24)
                .map(|_| {
                    let lambda = 6.0 * (64.0f32 / 6.0).powf(r.next_f32());
                    let th = r.range_f32(0.0, std::f32::consts::TAU);
                    let k = std::f32::consts::TAU / lambda;
                    [
                        k * th.cos(),
                        k * th.sin(),
                        r.range_f32(0.0, std::f32::consts::TAU),
                        lambda,
                    ]
                })
                .collect();
            let total: f32 = waves.iter().map(|w| w[3]).sum();
            for w in &mut waves {
                w[3] *= 0.8 / total;
            }
            Texture(waves)
        }
        fn at(&self, x: f32, y: f32) -> f32 {
            0.5 + self
                .0
                .iter()
                .map(|w| w[3] * (w[0] * x + w[1] * y + w[2]).sin())
                .sum::<f32>()
        }
    }

    fn render(w: u32, h: u32, mut f: impl FnMut(f32, f32) -> f32) -> Gray {
        let data = (0..w * h)
            .map(|i| f((i % w) as f32, (i / w) as f32))
            .collect();
        Gray {
            width: w,
            height: h,
            data,
        }
    }

    fn all(n: u32) -> Vec<bool> {
        vec![true; n as usize]
    }

    fn truth(w: u32, h: u32, f: impl Fn(f32, f32) -> [f32; 2]) -> Flow {
        Flow {
            width: w,
            height: h,
            uv: (0..w * h)
                .map(|i| f((i % w) as f32, (i / w) as f32))
                .collect(),
            confidence: vec![1.0; (w * h) as usize],
        }
    }

    /// Texels at least `m` from the border whose true target is also.
    fn interior(t: &Flow, m: f32) -> Vec<bool> {
        let (w, h) = (t.width as f32, t.height as f32);
        t.uv.iter()
            .enumerate()
            .map(|(i, d)| {
                let (x, y) = ((i as u32 % t.width) as f32, (i as u32 / t.width) as f32);
                let inside =
                    |x: f32, y: f32| x >= m && y >= m && x <= w - 1.0 - m && y <= h - 1.0 - m;
                inside(x, y) && inside(x + d[0], y + d[1])
            })
            .collect()
    }

    fn translated(n: u32, d: [f32; 2], gain: f32, offset: f32) -> (Gray, Gray, Flow) {
        let tex = Texture::new(7);
        let a = render(n, n, |x, y| tex.at(x, y));
        let b = render(n, n, |x, y| gain * tex.at(x - d[0], y - d[1]) + offset);
        (a, b, truth(n, n, |_, _| d))
    }

    fn epe(f: &Flow, t: &Flow, margin: f32) -> f64 {
        let m = interior(t, margin);
        endpoint_error(f, t, Some(&m)).expect("valid test input")
    }

    #[test]
    fn translation_medium_subpixel() {
        let (a, b, t) = translated(128, [2.3, -1.7], 1.0, 0.0);
        let n = 128 * 128;
        let f =
            dis_flow(&a, &all(n), &b, &all(n), &FlowParams::default()).expect("valid test input");
        let e_in = epe(&f, &t, 4.0);
        let e_all = endpoint_error(&f, &t, None).expect("valid test input");
        println!("translation 128² Medium: EPE interior {e_in:.4}, all {e_all:.4}");
        assert!(e_in < 0.1, "EPE {e_in}");
        assert!(f.uv.iter().all(|d| d[0].is_finite() && d[1].is_finite()));
    }

    /// b(y) = f(y − v(y)); the forward flow at x solves y = x + v(y).
    fn sinusoid_case(n: u32) -> (Gray, Gray, Flow) {
        let tex = Texture::new(11);
        let s = n as f32;
        let v = move |x: f32, y: f32| {
            [
                6.0 * (std::f32::consts::TAU * y / (0.5 * s) + 0.3).sin(),
                6.0 * (std::f32::consts::TAU * x / (0.625 * s) + 1.1).cos(),
            ]
        };
        let a = render(n, n, |x, y| tex.at(x, y));
        let b = render(n, n, |x, y| {
            let d = v(x, y);
            tex.at(x - d[0], y - d[1])
        });
        let t = truth(n, n, |x, y| {
            let mut q = [x, y];
            for _ in 0..50 {
                let d = v(q[0], q[1]);
                q = [x + d[0], y + d[1]];
            }
            [q[0] - x, q[1] - y]
        });
        (a, b, t)
    }

    #[test]
    fn sinusoidal_warp_presets() {
        let (a, b, t) = sinusoid_case(256);
        let n = 256 * 256;
        let mut e = Vec::new();
        for p in [
            Preset::UltraFast,
            Preset::Fast,
            Preset::Medium,
            Preset::Accurate,
        ] {
            let f = dis_flow(&a, &all(n), &b, &all(n), &FlowParams::preset(p))
                .expect("valid test input");
            let ep = epe(&f, &t, 8.0);
            println!("sinusoid 256² {p:?}: EPE {ep:.4}");
            e.push(ep);
        }
        assert!(e[2] < 0.5, "Medium EPE {}", e[2]);
        assert!(e[3] < 0.8 * e[0], "Accurate {} vs UltraFast {}", e[3], e[0]);
    }

    #[test]
    fn brightness_change_with_normalisation() {
        let (a, b, t) = translated(128, [2.3, -1.7], 0.7, 0.1);
        let n = 128 * 128;
        let f =
            dis_flow(&a, &all(n), &b, &all(n), &FlowParams::default()).expect("valid test input");
        let e = epe(&f, &t, 4.0);
        let raw = FlowParams {
            normalize: false,
            ..FlowParams::default()
        };
        let fr = dis_flow(&a, &all(n), &b, &all(n), &raw).expect("valid test input");
        let er = epe(&fr, &t, 4.0);
        println!("brightness 0.7a+0.1: EPE normalised {e:.4}, raw {er:.4}");
        assert!(e < 0.3, "EPE {e}");
    }

    /// A square of `b` replaced by other content: texels of `a` that land
    /// deep inside it have no true match, and the forward-backward check
    /// should grade them down. It can only do so where the two flows
    /// disagree; when both directions settle on the same false match (the
    /// pasted texture resembling `a` somewhere nearby, after the patch
    /// normalisation), the square keeps a high confidence. Over 24 random
    /// pasted textures that happened about 1 time in 8 (mean confidence
    /// 0.4 to 0.95 there, flows 2 to 4 texels off), with the old test
    /// generator as with [`Rng`], so the test pastes 8 textures and checks
    /// the mean.
    #[test]
    fn forward_backward_flags_pasted_square() {
        let d = [2.3, -1.7];
        let (a, b0, t) = translated(128, d, 1.0, 0.0);
        let n = 128 * 128;
        let inside = interior(&t, 4.0);
        let (s0, s1) = (48usize, 80usize);
        let mut pasted = Vec::new();
        for seed in 0..8 {
            let other = Texture::new(100 + seed);
            let mut b = b0.clone();
            for y in s0..s1 {
                for x in s0..s1 {
                    b.data[y * 128 + x] = other.at(x as f32 * 1.3, y as f32 * 0.9);
                }
            }
            let f = flow_with_confidence(&a, &all(n), &b, &all(n), &FlowParams::default())
                .expect("valid test input");
            let (mut good, mut ng, mut bad, mut nb) = (0.0, 0, 0.0, 0);
            for (i, c) in f.confidence.iter().enumerate() {
                let (x, y) = ((i % 128) as f32 + d[0], (i / 128) as f32 + d[1]);
                let dist = (s0 as f32 - x)
                    .max(x - s1 as f32)
                    .max(s0 as f32 - y)
                    .max(y - s1 as f32);
                if inside[i] && dist > 8.0 {
                    good += c;
                    ng += 1;
                } else if dist < -6.0 {
                    bad += c;
                    nb += 1;
                }
            }
            let (good, bad) = (good / ng as f32, bad / nb as f32);
            println!(
                "FB confidence, pasted texture {seed}: consistent {good:.3}, pasted square {bad:.3}"
            );
            assert!(good > 0.8, "texture {seed}: consistent {good}");
            assert!(f.confidence.iter().all(|c| (0.0..=1.0).contains(c)));
            pasted.push(bad);
        }
        let mean = pasted.iter().sum::<f32>() / pasted.len() as f32;
        assert!(
            mean < 0.4,
            "pasted squares: mean confidence {mean} ({pasted:?})"
        );
    }

    #[test]
    fn masks_give_zero_confidence_and_no_nan() {
        let (mut a, mut b, t) = translated(128, [2.3, -1.7], 1.0, 0.0);
        let n = 128 * 128;
        let mut av = all(n);
        let mut bv = all(n);
        for y in 20..60 {
            for x in 30..70 {
                av[y * 128 + x] = false;
                a.data[y * 128 + x] = f32::NAN;
            }
        }
        for y in 80..110 {
            for x in 10..40 {
                bv[y * 128 + x] = false;
                b.data[y * 128 + x] = if x % 2 == 0 { f32::INFINITY } else { 5.0 };
            }
        }
        for f in [
            dis_flow(&a, &av, &b, &bv, &FlowParams::default()).expect("valid test input"),
            flow_with_confidence(&a, &av, &b, &bv, &FlowParams::default())
                .expect("valid test input"),
        ] {
            assert!(f.uv.iter().all(|d| d[0].is_finite() && d[1].is_finite()));
            for (i, c) in f.confidence.iter().enumerate() {
                assert!(c.is_finite() && (0.0..=1.0).contains(c));
                if !av[i] {
                    assert_eq!(*c, 0.0);
                }
            }
            // Texels landing in b's hole have nothing to match.
            let (x, y) = (20usize, 95usize);
            let p = (y as f32 + 1.7) as usize * 128 + (x as f32 - 2.3) as usize;
            assert_eq!(f.confidence[p], 0.0);
            // Away from both holes the flow is still right.
            let mut m = interior(&t, 4.0);
            for (i, v) in m.iter_mut().enumerate() {
                let (x, y) = (i % 128, i / 128);
                let near_a = (22..78).contains(&x) && (12..68).contains(&y);
                let near_b = (2..48).contains(&x) && (72..118).contains(&y);
                *v &= !near_a && !near_b;
            }
            let e = endpoint_error(&f, &t, Some(&m)).expect("valid test input");
            println!("masked: EPE away from holes {e:.4}");
            assert!(e < 0.3, "EPE {e}");
        }
    }

    #[test]
    fn warp_tiny_literal() {
        let src = Gray {
            width: 3,
            height: 2,
            data: vec![0.0, 1.0, 2.0, 10.0, 11.0, 12.0],
        };
        let flow = Flow {
            width: 3,
            height: 2,
            uv: vec![
                [1.0, 0.0],
                [0.5, 0.5],
                [1.0, 0.0],
                [0.0, -1.0],
                [-5.0, 0.0],
                [0.0, 0.25],
            ],
            confidence: vec![1.0; 6],
        };
        let out = warp(&src, &flow).expect("valid test input");
        // (0,0)+1 → 1; (1,0)+(.5,.5) → mean of 1,2,11,12 = 6.5; (2,0)+1 clamps to 2;
        // (0,1) up → 0; (1,1) far left clamps to 10; (2,1) down clamps to 12.
        let want = [1.0, 6.5, 2.0, 0.0, 10.0, 12.0];
        for (o, w) in out.data.iter().zip(want) {
            assert!((o - w).abs() < 1e-6, "{:?}", out.data);
        }
        let zero = Flow {
            uv: vec![[0.0; 2]; 6],
            ..flow.clone()
        };
        assert_eq!(warp(&src, &zero).expect("valid test input"), src);
    }

    #[test]
    fn endpoint_error_tiny_literal() {
        let f = |uv: Vec<[f32; 2]>| Flow {
            width: 2,
            height: 1,
            confidence: vec![1.0; uv.len()],
            uv,
        };
        let a = f(vec![[0.0, 0.0], [3.0, 4.0]]);
        let b = f(vec![[0.0, 0.0], [0.0, 0.0]]);
        assert_eq!(endpoint_error(&a, &b, None), Ok(2.5));
        assert_eq!(endpoint_error(&a, &b, Some(&[false, true])), Ok(5.0));
        assert_eq!(endpoint_error(&a, &a, None), Ok(0.0));
        assert_eq!(
            endpoint_error(&a, &b, Some(&[false, false])),
            Err(FlowError::Empty)
        );
        assert!(matches!(
            endpoint_error(&a, &b, Some(&[true])),
            Err(FlowError::SizeMismatch { what: "mask", .. })
        ));
    }

    #[test]
    fn errors_on_bad_input() {
        let g = |w: u32, h: u32| Gray {
            width: w,
            height: h,
            data: vec![0.5; (w * h) as usize],
        };
        let p = FlowParams::default();
        let (a, b) = (g(8, 8), g(8, 9));
        assert!(matches!(
            dis_flow(&a, &all(64), &b, &all(72), &p),
            Err(FlowError::SizeMismatch {
                what: "image height",
                ..
            })
        ));
        assert!(matches!(
            flow_with_confidence(&a, &all(63), &a, &all(64), &p),
            Err(FlowError::SizeMismatch {
                what: "a_valid",
                ..
            })
        ));
        let short = Gray {
            data: vec![0.0; 3],
            ..a.clone()
        };
        assert!(matches!(
            dis_flow(&short, &all(64), &a, &all(64), &p),
            Err(FlowError::SizeMismatch { what: "a.data", .. })
        ));
        assert_eq!(
            dis_flow(&g(0, 5), &[], &g(0, 5), &[], &p),
            Err(FlowError::Empty)
        );
        for bad in [
            FlowParams {
                patch_size: 1,
                ..p.clone()
            },
            FlowParams {
                patch_stride: 0,
                ..p.clone()
            },
            FlowParams {
                patch_stride: 13,
                ..p.clone()
            },
            FlowParams {
                coarsest_scale: Some(0),
                ..p.clone()
            },
            FlowParams {
                alpha: f32::NAN,
                ..p.clone()
            },
            FlowParams {
                delta: -1.0,
                ..p.clone()
            },
            FlowParams {
                fb_sigma: 0.0,
                ..p.clone()
            },
        ] {
            assert!(matches!(
                flow_with_confidence(&a, &all(64), &a, &all(64), &bad),
                Err(FlowError::BadParams(_))
            ));
        }
        let flow = Flow {
            width: 8,
            height: 9,
            uv: vec![[0.0; 2]; 72],
            confidence: vec![0.0; 72],
        };
        assert!(matches!(
            warp(&a, &flow),
            Err(FlowError::SizeMismatch { .. })
        ));
    }

    #[test]
    fn gray_from_rgba_luma_and_alpha() {
        let img =
            image::RgbaImage::from_raw(3, 1, vec![255, 255, 255, 255, 255, 0, 0, 1, 0, 0, 0, 0])
                .expect("valid test input");
        let (g, v) = gray_from_rgba(&img);
        assert_eq!((g.width, g.height), (3, 1));
        assert!((g.data[0] - 1.0).abs() < 1e-6);
        assert!((g.data[1] - 0.2126).abs() < 1e-6);
        assert_eq!(g.data[2], 0.0);
        assert_eq!(v, vec![true, true, false]);
    }

    #[test]
    fn presets_differ_and_default_is_medium() {
        assert_eq!(FlowParams::default(), FlowParams::preset(Preset::Medium));
        let f = FlowParams::preset(Preset::Fast);
        assert_eq!(
            (
                f.patch_size,
                f.patch_stride,
                f.gd_iterations,
                f.variational_iterations
            ),
            (8, 4, 16, 2)
        );
        assert_eq!(
            FlowParams::preset(Preset::UltraFast).variational_iterations,
            0
        );
        assert_eq!(FlowParams::preset(Preset::Accurate).finest_scale, 0);
        for p in [
            Preset::UltraFast,
            Preset::Fast,
            Preset::Medium,
            Preset::Accurate,
        ] {
            assert_eq!(FlowParams::preset(p).validate(), Ok(()));
        }
    }

    #[test]
    fn grid_covers_every_texel() {
        assert_eq!(grid_starts(20, 8, 4), vec![0, 4, 8, 12]);
        assert_eq!(grid_starts(21, 8, 4), vec![0, 4, 8, 12, 13]);
        assert_eq!(grid_starts(5, 8, 4), vec![0]);
        let g = PatchGrid::new(5, 21, 8, 4);
        assert_eq!((g.pw, g.ph), (5, 8));
        assert_eq!(g.xs, vec![0]);
        for (y, &(lo, hi)) in g.cover_y.iter().enumerate() {
            assert!(lo < hi, "row {y} uncovered");
            for j in lo..hi {
                assert!(g.ys[j] <= y && y < g.ys[j] + g.ph);
            }
            // Exactly the covering rows: none outside the range covers y.
            let count = g.ys.iter().filter(|&&s| s <= y && y < s + g.ph).count();
            assert_eq!(count, hi - lo);
        }
        assert_eq!(g.cover_y[0], (0, 1));
        assert_eq!(g.cover_y[13], (2, 5));
    }

    #[test]
    fn auto_coarsest_matches_opencv_rule() {
        assert_eq!(auto_coarsest(1024, 1024, 8), 5);
        assert_eq!(auto_coarsest(1024, 1024, 12), 4);
        assert_eq!(auto_coarsest(256, 256, 12), 2);
        assert_eq!(auto_coarsest(8, 8, 12), 0);
    }

    #[test]
    fn fill_invalid_keeps_valid_and_interpolates() {
        let v = [1.0, f32::NAN, 3.0, f32::NAN];
        let m = [true, false, true, false];
        let out = fill_invalid(&v, &m, 4, 1);
        assert_eq!(out[0], 1.0);
        assert_eq!(out[2], 3.0);
        assert!(
            out.iter().all(|x| x.is_finite() && (1.0..=3.0).contains(x)),
            "{out:?}"
        );
        assert_eq!(
            fill_invalid(&v, &[false; 4], 2, 2).into_owned(),
            vec![0.0; 4]
        );
        assert!(matches!(
            fill_invalid(&v, &[true; 4], 2, 2),
            Cow::Borrowed(_)
        ));
    }

    #[test]
    fn resample_doubles_constant_flow() {
        let f = vec![[1.0, -0.5]; 6];
        let up = resample_flow(&f, 3, 2, 6, 4, 2.0);
        assert_eq!(up.len(), 24);
        assert!(up.iter().all(|d| *d == [2.0, -1.0]));
        // A linear ramp stays linear (texel centres aligned).
        let ramp: Vec<[f32; 2]> = (0..4).map(|x| [x as f32, 0.0]).collect();
        let up = resample_flow(&ramp, 4, 1, 8, 1, 2.0);
        assert!((up[3][0] - 2.0 * 1.25).abs() < 1e-6, "{up:?}");
    }

    fn planes(
        a: &Gray,
        b: &Gray,
        av: Vec<bool>,
        bv: Vec<bool>,
    ) -> (Plane<'static>, Plane<'static>) {
        let (w, h) = (a.width as usize, a.height as usize);
        let plane = |g: &Gray, m: Vec<bool>| Plane {
            w,
            h,
            v: Cow::Owned(g.data.clone()),
            m: Cow::Owned(m),
        };
        (plane(a, av), plane(b, bv))
    }

    #[test]
    fn fast_patch_sums_match_reference() {
        let tex = Texture::new(3);
        let a = render(40, 40, |x, y| tex.at(x, y));
        let b = render(40, 40, |x, y| tex.at(x * 0.9 + 1.0, y + 0.5));
        let mut r = Rng::new(5);
        let holes =
            |r: &mut Rng, p: f32| -> Vec<bool> { (0..1600).map(|_| r.next_f32() > p).collect() };
        let masks = [
            (all(1600), all(1600)),
            (holes(&mut r, 0.2), all(1600)),
            (all(1600), holes(&mut r, 0.002)),
            (holes(&mut r, 0.2), holes(&mut r, 0.01)),
        ];
        let close = |x: f32, y: f32| (x - y).abs() <= 1e-4 * (1.0 + x.abs().max(y.abs()));
        let fields = |s: &Sums| {
            [
                s.n, s.gx, s.gy, s.gxx, s.gxy, s.gyy, s.t, s.tt, s.gxt, s.gyt, s.i, s.ii, s.it,
                s.gxi, s.gyi,
            ]
        };
        let grid = PatchGrid::new(40, 40, 12, 3);
        let mut masked_total = 0;
        for (am, bm) in masks {
            let (pa, pb) = planes(&a, &b, am, bm);
            let lv = Level::new(&pa, &pb);
            let (mut fast_used, mut masked_used) = (0, 0);
            for _ in 0..200 {
                let (px, py) = (r.below(28), r.below(28));
                let ctx = PatchCtx::new(&lv, &grid, px, py, true);
                let u = [r.range_f32(-5.0, 5.0), r.range_f32(-5.0, 5.0)];
                let reference = ctx.sums_reference(u);
                let s = ctx.sums(u);
                let (fx, fy) = (u[0].floor(), u[1].floor());
                let (ix, iy) = (px as f32 + fx, py as f32 + fy);
                if ix >= 0.0 && iy >= 0.0 && ix + 12.0 <= 39.0 && iy + 12.0 <= 39.0 {
                    let (ix, iy) = (ix as usize, iy as usize);
                    // The masked fast path is exact for any template mask.
                    let masked = ctx
                        .sums_fast::<true>(ix, iy, u[0] - fx, u[1] - fy)
                        .expect("valid test input");
                    if ctx.full {
                        let plain = ctx
                            .sums_fast::<false>(ix, iy, u[0] - fx, u[1] - fy)
                            .expect("valid test input");
                        assert_eq!(plain, masked);
                    }
                    if rect_clear(&lv.b_bad, 40, ix, iy, ix + 12, iy + 12) {
                        fast_used += 1;
                        assert_eq!(masked, s);
                    } else {
                        // Near invalid b: the per-texel masked path.
                        masked_used += 1;
                        let m = ctx
                            .sums_masked(ix, iy, u[0] - fx, u[1] - fy)
                            .expect("valid test input");
                        assert_eq!(m, s);
                    }
                }
                for (x, y) in fields(&s).into_iter().zip(fields(&reference)) {
                    assert!(close(x, y), "{s:?} vs {reference:?}");
                }
            }
            assert!(fast_used > 20, "fast path exercised only {fast_used} times");
            masked_total += masked_used;
        }
        assert!(
            masked_total > 20,
            "masked path exercised only {masked_total} times"
        );
    }

    #[test]
    fn flat_patch_keeps_initial_displacement() {
        let a = render(16, 16, |_, _| 0.4);
        let (pa, pb) = planes(&a, &a, all(256), all(256));
        let lv = Level::new(&pa, &pb);
        let grid = PatchGrid::new(16, 16, 8, 4);
        let ctx = PatchCtx::new(&lv, &grid, 4, 4, true);
        let s = ctx.eval([0.0, 0.0]).expect("valid test input");
        assert_eq!(s.step, None);
        assert!(s.cost.is_finite() && s.k.is_finite());
        let (fit, _) = ctx.refine([1.5, -2.0], 10);
        assert_eq!(fit.u, [1.5, -2.0]);
    }

    #[test]
    fn patch_refine_recovers_shift_under_gain() {
        let tex = Texture::new(21);
        // Wavelengths of 12+ texels, to keep the bilinear sampling bias small.
        let a = render(48, 48, |x, y| tex.at(0.5 * x, 0.5 * y));
        let b = render(48, 48, |x, y| {
            0.5 * tex.at(0.5 * (x - 0.7), 0.5 * (y + 0.4)) + 0.2
        });
        let (pa, pb) = planes(&a, &b, all(2304), all(2304));
        let lv = Level::new(&pa, &pb);
        let grid = PatchGrid::new(48, 48, 12, 3);
        let ctx = PatchCtx::new(&lv, &grid, 18, 18, true);
        let (fit, cost) = ctx.refine([0.0, 0.0], 20);
        // One normalised patch on smooth content is weakly conditioned: a
        // shift along a nearly linear ramp is nearly an offset, which the
        // normalisation removes, and the Tikhonov term with the 0.01-texel
        // early stop leaves the estimate there. Over 100 random textures of
        // this test the larger axis error had median 0.023, 90th percentile
        // 0.06 and worst 0.19 texel (the densification averages many
        // patches); 0.05 is this texture's bound with some margin.
        assert!(
            (fit.u[0] - 0.7).abs() < 0.05 && (fit.u[1] + 0.4).abs() < 0.05,
            "{fit:?}"
        );
        assert!(cost < 1e-5, "{cost}");
        assert!((fit.k - 2.0).abs() < 0.05, "{fit:?}");
    }

    /// Plain red-black SOR on the full grid, in place: the reference the
    /// split-layout solver must reproduce. `wr`/`wd` are the weights of the
    /// edges to the right and down neighbours.
    fn sor_reference(
        (w, h): (usize, usize),
        coef: &[Coef],
        (wr, wd): (&[f32], &[f32]),
        valid: &[bool],
        sweeps: u32,
    ) -> Vec<[f32; 2]> {
        let mut d = vec![[0.0f32; 2]; w * h];
        for _ in 0..sweeps {
            for colour in 0..2 {
                for y in 0..h {
                    for x in 0..w {
                        let p = y * w + x;
                        if (x + y) % 2 != colour || !valid[p] {
                            continue;
                        }
                        let mut nb = vec![];
                        if x > 0 {
                            nb.push((wr[p - 1], d[p - 1]));
                        }
                        if x + 1 < w {
                            nb.push((wr[p], d[p + 1]));
                        }
                        if y > 0 {
                            nb.push((wd[p - w], d[p - w]));
                        }
                        if y + 1 < h {
                            nb.push((wd[p], d[p + w]));
                        }
                        let su: f32 = nb.iter().map(|(k, q)| k * q[0]).sum();
                        let sv: f32 = nb.iter().map(|(k, q)| k * q[1]).sum();
                        let c = coef[p];
                        let u =
                            d[p][0] + VR_OMEGA * ((su + c.b1 - d[p][1] * c.a12) / c.a11 - d[p][0]);
                        let v = d[p][1] + VR_OMEGA * ((sv + c.b2 - u * c.a12) / c.a22 - d[p][1]);
                        d[p] = [u, v];
                    }
                }
            }
        }
        d
    }

    #[test]
    fn split_sor_matches_reference() {
        for (w, h) in [(1usize, 1usize), (1, 5), (6, 1), (7, 5), (16, 9), (33, 20)] {
            let mut r = Rng::new((w * 31 + h) as u64);
            let n = w * h;
            let valid: Vec<bool> = (0..n).map(|_| r.next_f32() > 0.15).collect();
            // A diagonally dominant system, as the refinement builds.
            let mut edge = |ok: bool| if ok { r.range_f32(0.0, 3.0) } else { 0.0 };
            let wr: Vec<f32> = (0..n).map(|i| edge(i % w + 1 < w)).collect();
            let wd: Vec<f32> = (0..n).map(|i| edge(i / w + 1 < h)).collect();
            let coef: Vec<Coef> = (0..n)
                .map(|_| Coef {
                    a11: r.range_f32(13.0, 14.0),
                    a12: r.range_f32(-0.5, 0.5),
                    a22: r.range_f32(13.0, 14.0),
                    b1: r.range_f32(-2.0, 2.0),
                    b2: r.range_f32(-2.0, 2.0),
                })
                .collect();
            let mut sys = SplitSystem::new(w, h);
            sys.fill(|x, y| {
                let p = y * w + x;
                let nb = [
                    if x > 0 { wr[p - 1] } else { 0.0 },
                    wr[p],
                    if y > 0 { wd[p - w] } else { 0.0 },
                    wd[p],
                ];
                valid[p].then_some((coef[p], nb))
            });
            let framed = (w.div_ceil(2) + 2) * (h + 2);
            let mut du = [vec![0.0; framed], vec![0.0; framed]];
            let mut dv = [vec![0.0; framed], vec![0.0; framed]];
            sor_sweeps(&sys, &mut du, &mut dv, 4);
            let slow = sor_reference((w, h), &coef, (&wr, &wd), &valid, 4);
            for (p, b) in slow.iter().enumerate() {
                let (x, y) = (p % w, p / w);
                let q = (y + 1) * (w.div_ceil(2) + 2) + x / 2 + 1;
                let a = [du[(x + y) % 2][q], dv[(x + y) % 2][q]];
                let close = |s: f32, t: f32| (s - t).abs() < 1e-5;
                assert!(
                    close(a[0], b[0]) && close(a[1], b[1]),
                    "{w}x{h} texel {p}: {a:?} vs {b:?}"
                );
                if !valid[p] {
                    assert_eq!(a, [0.0, 0.0]);
                }
            }
            // The frame stays zero: neighbours outside the image read 0.
            let stride = w.div_ceil(2) + 2;
            for d in &du {
                assert!(d[..stride].iter().all(|&v| v == 0.0));
                assert!(d[framed - stride..].iter().all(|&v| v == 0.0));
            }
            assert!(valid.iter().all(|v| !v) || slow.iter().any(|d| d[0] != 0.0));
        }
    }

    #[test]
    fn variational_keeps_exact_flow() {
        // With the exact flow as input, the refinement must not move it.
        let (a, b, t) = translated(64, [1.25, -0.5], 1.0, 0.0);
        let (pa, pb) = planes(&a, &b, all(4096), all(4096));
        let lv = Level::new(&pa, &pb);
        let mut f = t.uv.clone();
        variational_refine(&lv, &mut f, &FlowParams::default());
        let fl = Flow { uv: f, ..t.clone() };
        let e = epe(&fl, &t, 6.0);
        assert!(e < 0.02, "{e}");
    }

    #[test]
    fn variational_improves_a_perturbed_flow() {
        let (a, b, t) = translated(64, [1.25, -0.5], 1.0, 0.0);
        let (pa, pb) = planes(&a, &b, all(4096), all(4096));
        let lv = Level::new(&pa, &pb);
        // Texel-wise noise: smoothness and data terms together remove it (a
        // constant offset would barely move, the smoothness weight of a flat
        // field being α/2ε).
        let mut r = Rng::new(9);
        let start: Vec<[f32; 2]> =
            t.uv.iter()
                .map(|d| [d[0] + r.range_f32(-0.3, 0.3), d[1] + r.range_f32(-0.3, 0.3)])
                .collect();
        let mut f = start.clone();
        let p = FlowParams {
            variational_iterations: 30,
            ..FlowParams::default()
        };
        variational_refine(&lv, &mut f, &p);
        let before = epe(
            &Flow {
                uv: start,
                ..t.clone()
            },
            &t,
            6.0,
        );
        let after = epe(&Flow { uv: f, ..t.clone() }, &t, 6.0);
        assert!(after < 0.5 * before, "{before} -> {after}");
    }

    fn image_of(kind: u8, w: u32, h: u32, seed: u64) -> Gray {
        let mut r = Rng::new(seed);
        render(w, h, |_, _| match kind {
            0 => 0.37,
            1 => 0.0,
            2 => 1.0,
            _ => r.next_f32(),
        })
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(24))]
        #[test]
        fn flow_is_finite_with_confidence_in_range(
            w in 8u32..64, h in 8u32..64, ka in 0u8..4, kb in 0u8..4, seed in 1u64..1000, preset in 0usize..4,
        ) {
            let a = image_of(ka, w, h, seed);
            let b = image_of(kb, w, h, seed.wrapping_add(17));
            let n = w * h;
            let mut r = Rng::new(seed);
            let av: Vec<bool> = (0..n).map(|_| r.next_f32() > 0.1).collect();
            let p = FlowParams::preset([Preset::UltraFast, Preset::Fast, Preset::Medium, Preset::Accurate][preset]);
            for (mask, f) in [
                (all(n), flow_with_confidence(&a, &all(n), &b, &all(n), &p).expect("valid test input")),
                (av.clone(), flow_with_confidence(&a, &av, &b, &all(n), &p).expect("valid test input")),
            ] {
                prop_assert_eq!(f.uv.len(), n as usize);
                prop_assert!(f.uv.iter().all(|d| d[0].is_finite() && d[1].is_finite()));
                for (c, &m) in f.confidence.iter().zip(&mask) {
                    prop_assert!((0.0..=1.0).contains(c));
                    if !m {
                        prop_assert_eq!(*c, 0.0);
                    }
                }
            }
        }

        #[test]
        fn identical_images_give_zero_flow(w in 16u32..48, h in 16u32..48, seed in 1u64..1000) {
            let tex = Texture::new(seed);
            let a = render(w, h, |x, y| tex.at(x, y));
            let n = w * h;
            let f = flow_with_confidence(&a, &all(n), &a, &all(n), &FlowParams::default()).expect("valid test input");
            let zero = Flow { uv: vec![[0.0; 2]; n as usize], ..f.clone() };
            let e = endpoint_error(&f, &zero, None).expect("valid test input");
            prop_assert!(e < 0.05, "EPE {}", e);
            let mean_conf = f.confidence.iter().sum::<f32>() / n as f32;
            prop_assert!(mean_conf > 0.95, "confidence {}", mean_conf);
        }
    }
}
