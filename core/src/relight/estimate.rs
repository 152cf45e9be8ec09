//! Estimating each material's k_d, i_s and ρ, and the capture light's
//! strengths, from a frame's texture layers.
//!
//! The top layer holds, per texel, what the best camera saw under the
//! capture light: `c = A·(i_a + i_d·s) + i_s·g(V_top)`, with `s = max(N·L, 0)
//! ·lit` the capture light's diffuse factor and `g(V) = max(R·V, 0)^γ·lit`
//! its specular factor for a viewer V (γ = 2, white highlight).
//!
//! 1. **i_s** comes from the view dependence alone. A texel that two layers
//!    hold was seen by two cameras a and b under the same light, so the
//!    diffuse term cancels in the difference of their colours:
//!    `c_a − c_b = i_s·(g(V_a) − g(V_b))`. Per material, a least-squares
//!    fit through the origin of the grey colour differences against the
//!    specular-factor differences over every such texel pair gives `i_s`;
//!    residuals beyond 3 robust standard deviations (misregistered detail,
//!    occlusion edges) are dropped and the fit repeated. Saturated samples
//!    are left out.
//! 2. **Strengths.** When the scene names them, `i_a` and `i_d` are used as
//!    given. Otherwise their ratio is what the images determine (albedo and
//!    light strength trade off exactly): per material, the specular-free
//!    grey top colour is fitted as `β0 + β1·s`; `β0/(β0 + β1)` is the
//!    ambient share. The materials' shares are pooled, weighted by sample
//!    count times the variance of `s` (how well each pins the slope), and
//!    normalised so that `i_a + i_d = 1`.
//! 3. **Albedo.** `A = (c − i_s·g(V_top)) / (i_a + i_d·s)` per texel: the
//!    capture shading divided out. Without normals or a capture light
//!    (`deshade = false`), `A = c`, the method's own detail source.
//! 4. **k_d** is the per-channel median of the detail filter's low-pass
//!    base of A over the material's texels (pooled over the frames given),
//!    and ρ starts at 1: `k_d + ρ·k_D` then gives back A up to `k_d − base`,
//!    which this choice keeps smallest for most texels.

use glam::Vec3;
use rayon::prelude::*;
use serde::Serialize;
use thiserror::Error;

use super::{EXPONENT, KIND_EMPTY, Light, Lighting, MaterialParams, SurfaceTexels, facing_normal};
use crate::color;
use crate::detail::{DetailError, DetailParams, DetailSplit, SeamFill, split_detail};
use crate::layers::LayerStack;
use crate::shading::ShadowMap;

/// Parameters of [`estimate_materials`] and [`albedo_map`].
#[derive(Debug, Clone, PartialEq)]
pub struct EstimateParams {
    /// Low-pass that separates a material's base colour from its detail.
    pub detail: DetailParams,
    /// Divide the capture light's shading out of the top layer before
    /// filtering (needs the capture light's direction).
    pub deshade: bool,
    /// Most texel samples per material and fit (spread evenly over texels).
    pub max_samples: usize,
    /// Smallest ambient share the strength fit may return.
    pub min_ambient: f32,
    /// ρ every material starts with.
    pub rho: f32,
    /// Take each texel's diffuse colour as the median over the layers that
    /// hold it, each with its own specular term removed, instead of the top
    /// layer alone: highlights sharper than the model's lobe, seen by one
    /// camera only, are voted out.
    pub layer_median: bool,
    /// 8-bit value at or above which a colour channel counts as saturated.
    pub saturated: u8,
    /// Apply the frame's seam fill ([`FrameInput::seams`]) before the
    /// detail filter.
    pub seam_fill: bool,
}

impl Default for EstimateParams {
    fn default() -> Self {
        Self {
            // The cutoff of a 1024² map; callers with another size use
            // `super::default_sigma(size)`.
            detail: DetailParams {
                sigma: super::default_sigma(1024),
                ..DetailParams::default()
            },
            deshade: true,
            max_samples: 200_000,
            min_ambient: 0.02,
            rho: 1.0,
            layer_median: true,
            saturated: 250,
            seam_fill: true,
        }
    }
}

/// Why materials could not be estimated.
#[derive(Debug, Error, PartialEq)]
pub enum EstimateError {
    /// Layers, labels and surface disagree in size, or cameras in count.
    #[error("{what}: {got}, expected {want}")]
    Size {
        /// What disagrees.
        what: &'static str,
        /// Its size.
        got: usize,
        /// The expected size.
        want: usize,
    },
    /// No frame was given.
    #[error("no frames to estimate materials from")]
    NoFrames,
    /// The detail filter failed.
    #[error(transparent)]
    Detail(#[from] DetailError),
}

/// The capture light as far as the scene knows it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CaptureLight {
    /// Unit direction towards the light.
    pub direction: Vec3,
    /// `(i_a, i_d)` when the scene gives them.
    pub strengths: Option<(f32, f32)>,
}

/// One frame as the estimate reads it.
#[derive(Debug, Clone, Copy)]
pub struct FrameInput<'a> {
    /// The frame's layers (camera map in alpha, 1-based).
    pub stack: &'a LayerStack,
    /// The surface on the same texel grid.
    pub surface: &'a SurfaceTexels,
    /// Material label per texel on the same grid.
    pub labels: &'a [u8],
    /// Centres of the capture cameras, in camera-map order.
    pub cameras: &'a [Vec3],
    /// Shadow map of the frame's mesh under the capture light.
    pub shadow: &'a ShadowMap,
    /// The atlas's seam-aware gutter fill, applied to the albedo and the
    /// labels before the detail filter so a material continues across UV
    /// seams instead of stopping at its chart's edge (None: the gutter as
    /// the layers filled it, nearest chart texel).
    pub seams: Option<&'a SeamFill>,
}

/// What was estimated for one material.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MaterialStats {
    /// Label id.
    pub id: u8,
    /// Labelled texels over the frames used.
    pub texels: usize,
    /// Texel pairs (two cameras) the i_s fit used, after trimming.
    pub specular_pairs: usize,
    /// The parameters.
    pub params: MaterialParams,
}

/// Materials and the capture light's strengths.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MaterialEstimate {
    /// Parameters per label value (index = id; 0 and unused ids hold the
    /// default).
    pub materials: Vec<MaterialParams>,
    /// One entry per material present in the labels.
    pub stats: Vec<MaterialStats>,
    /// The capture light with the strengths used.
    pub capture: Lighting,
    /// True when the strengths were estimated rather than given.
    pub strengths_estimated: bool,
}

fn check(frame: &FrameInput<'_>) -> Result<(), EstimateError> {
    let want = frame.surface.len();
    let n = frame.stack.size as usize * frame.stack.size as usize;
    for (what, got) in [("layer texels", n), ("label texels", frame.labels.len())] {
        if got != want {
            return Err(EstimateError::Size { what, got, want });
        }
    }
    if frame.stack.cameras != frame.cameras.len() {
        return Err(EstimateError::Size {
            what: "capture cameras",
            got: frame.cameras.len(),
            want: frame.stack.cameras,
        });
    }
    Ok(())
}

/// Per texel of a frame: the capture light's diffuse factor `s` and its
/// shadow term.
struct Shading {
    s: Vec<f32>,
    lit: Vec<f32>,
}

/// Capture shading `s = max(N·L, 0)·lit` per texel (the normal of open
/// sheets turned towards the top layer's camera); 0 on empty texels.
#[must_use]
pub fn capture_shading(frame: &FrameInput<'_>, light: Vec3) -> Vec<f32> {
    shading(frame, light).s
}

fn top_camera(frame: &FrameInput<'_>, i: usize) -> Option<Vec3> {
    let a = frame.stack.layers.first()?.as_raw()[4 * i + 3];
    (a != 0)
        .then(|| frame.cameras.get(a as usize - 1).copied())
        .flatten()
}

fn shading(frame: &FrameInput<'_>, light: Vec3) -> Shading {
    let (s, lit) = (0..frame.surface.len())
        .into_par_iter()
        .map(|i| {
            if frame.surface.kind[i] == KIND_EMPTY {
                return (0.0, 0.0);
            }
            let p = frame.surface.position[i];
            let eye = top_camera(frame, i).unwrap_or(p + frame.surface.normal[i]);
            let n = facing_normal(frame.surface.kind[i], frame.surface.normal[i], p, eye);
            let ndl = n.dot(light);
            if ndl <= 0.0 {
                (0.0, 0.0)
            } else {
                let lit = frame.shadow.lit(p, n);
                (ndl * lit, lit)
            }
        })
        .unzip();
    Shading { s, lit }
}

/// Specular factor `max(R·V, 0)^γ·lit` of the capture light at texel `i`
/// for a viewer at `eye`.
fn specular_factor(surface: &SurfaceTexels, i: usize, eye: Vec3, light: Vec3, lit: f32) -> f32 {
    let p = surface.position[i];
    let n = facing_normal(surface.kind[i], surface.normal[i], p, eye);
    let ndl = n.dot(light);
    if ndl <= 0.0 {
        return 0.0;
    }
    let r = 2.0 * ndl * n - light;
    let v = (eye - p).normalize_or_zero();
    r.dot(v).clamp(0.0, 1.0).powf(EXPONENT) * lit
}

fn texel_rgb(stack: &LayerStack, layer: usize, i: usize) -> Option<([u8; 3], u8)> {
    let raw = stack.layers.get(layer)?.as_raw();
    let px = &raw[4 * i..4 * i + 4];
    (px[3] != 0).then_some(([px[0], px[1], px[2]], px[3]))
}

fn decode(rgb: [u8; 3]) -> Vec3 {
    let t = color::decode_table();
    Vec3::new(t[rgb[0] as usize], t[rgb[1] as usize], t[rgb[2] as usize])
}

fn grey(v: Vec3) -> f32 {
    v.element_sum() / 3.0
}

/// Least squares through the origin with two rounds of trimming at three
/// robust standard deviations. Returns the slope and the samples kept.
fn robust_slope(samples: &[(f32, f32)]) -> (f32, usize) {
    let mut keep: Vec<(f32, f32)> = samples.to_vec();
    let mut slope = 0.0;
    for round in 0..3 {
        let (sxy, sxx) = keep.iter().fold((0.0f64, 0.0f64), |(a, b), &(x, y)| {
            (
                a + f64::from(x) * f64::from(y),
                b + f64::from(x) * f64::from(x),
            )
        });
        if sxx <= 1e-12 {
            return (0.0, 0);
        }
        slope = (sxy / sxx) as f32;
        if round == 2 {
            break;
        }
        let mut res: Vec<f32> = keep.iter().map(|&(x, y)| (y - slope * x).abs()).collect();
        let mid = res.len() / 2;
        let mad = *res.select_nth_unstable_by(mid, f32::total_cmp).1;
        let limit = 3.0 * 1.4826 * mad.max(1e-6);
        keep.retain(|&(x, y)| (y - slope * x).abs() <= limit);
    }
    (slope, keep.len())
}

/// Least squares `y = b0·u + b1·x` with the same trimming (u = 1 makes b0
/// the intercept); `None` when the two regressors cannot be told apart.
/// Also returns how well the fit pins the slope: the variance of x about
/// its projection on u.
fn robust_two(samples: &[(f32, f32, f32)]) -> Option<(f32, f32, f64)> {
    let mut keep: Vec<(f32, f32, f32)> = samples.to_vec();
    let mut fit = None;
    for round in 0..3 {
        let n = keep.len() as f64;
        if n < 8.0 {
            return None;
        }
        let (mut uu, mut ux, mut xx, mut uy, mut xy) = (0.0f64, 0.0, 0.0, 0.0, 0.0);
        for &(u, x, y) in &keep {
            let (u, x, y) = (f64::from(u), f64::from(x), f64::from(y));
            uu += u * u;
            ux += u * x;
            xx += x * x;
            uy += u * y;
            xy += x * y;
        }
        let det = uu * xx - ux * ux;
        if det <= 1e-9 * uu * xx || uu <= 0.0 {
            return None;
        }
        let b0 = (xx * uy - ux * xy) / det;
        let b1 = (uu * xy - ux * uy) / det;
        fit = Some((b0 as f32, b1 as f32, det / uu / n));
        if round == 2 {
            break;
        }
        let resid = |&(u, x, y): &(f32, f32, f32)| {
            (f64::from(y) - b0 * f64::from(u) - b1 * f64::from(x)).abs() as f32
        };
        let mut res: Vec<f32> = keep.iter().map(resid).collect();
        let mid = res.len() / 2;
        let mad = *res.select_nth_unstable_by(mid, f32::total_cmp).1;
        let limit = 3.0 * 1.4826 * mad.max(1e-6);
        keep.retain(|s| resid(s) <= limit);
    }
    fit
}

fn median(v: &mut [f32]) -> f32 {
    if v.is_empty() {
        return 0.0;
    }
    let mid = v.len() / 2;
    *v.select_nth_unstable_by(mid, f32::total_cmp).1
}

/// Evenly thinned indices: at most `max` of `n`.
fn stride(n: usize, max: usize) -> usize {
    n.div_ceil(max.max(1)).max(1)
}

/// The specular-free, de-shaded albedo `A` per texel of one frame (zero on
/// texels no layer holds), given the materials' i_s and the capture
/// strengths in `est`.
pub fn albedo_map(
    frame: &FrameInput<'_>,
    est: &MaterialEstimate,
    light: Vec3,
    params: &EstimateParams,
) -> Result<Vec<Vec3>, EstimateError> {
    check(frame)?;
    let sh = shading(frame, light);
    let (ia, id) = (est.capture.ambient, est.capture.diffuse);
    Ok((0..frame.surface.len())
        .into_par_iter()
        .map(|i| {
            let Some((rgb, cam)) = texel_rgb(frame.stack, 0, i) else {
                return Vec3::ZERO;
            };
            if !params.deshade {
                return decode(rgb);
            }
            let m = super::material_of(&est.materials, frame.labels[i]);
            // Each layer's view with its own specular term taken out.
            let diffuse = |rgb: [u8; 3], cam: u8| {
                let g = frame.cameras.get(cam as usize - 1).map_or(0.0, |&e| {
                    specular_factor(frame.surface, i, e, light, sh.lit[i])
                });
                (decode(rgb) - Vec3::splat(m.is * g)).max(Vec3::ZERO)
            };
            let c = if params.layer_median {
                let mut views = [Vec3::ZERO; crate::layers::MAX_LAYERS];
                let mut n = 0;
                for layer in 0..frame.stack.layers.len().min(views.len()) {
                    if let Some((rgb, cam)) = texel_rgb(frame.stack, layer, i) {
                        views[n] = diffuse(rgb, cam);
                        n += 1;
                    }
                }
                median_rgb(&mut views[..n])
            } else {
                diffuse(rgb, cam)
            };
            let shade = (ia + id * sh.s[i]).max(1e-3);
            (c / shade).min(Vec3::splat(4.0))
        })
        .collect())
}

/// Per-channel median of a few colours (the mean of the middle two for an
/// even count).
fn median_rgb(v: &mut [Vec3]) -> Vec3 {
    let n = v.len();
    if n == 0 {
        return Vec3::ZERO;
    }
    let mut out = Vec3::ZERO;
    for k in 0..3 {
        let mut ch: [f32; crate::layers::MAX_LAYERS] = [0.0; crate::layers::MAX_LAYERS];
        for (c, x) in ch.iter_mut().zip(v.iter()) {
            *c = x[k];
        }
        let ch = &mut ch[..n];
        ch.sort_unstable_by(f32::total_cmp);
        out[k] = if n % 2 == 1 {
            ch[n / 2]
        } else {
            0.5 * (ch[n / 2 - 1] + ch[n / 2])
        };
    }
    out
}

/// The detail split of one frame's albedo map (see [`albedo_map`]):
/// `k_D = A − base`, after the frame's seam fill when it has one and
/// [`EstimateParams::seam_fill`] asks for it.
pub fn frame_detail(
    frame: &FrameInput<'_>,
    est: &MaterialEstimate,
    light: Vec3,
    params: &EstimateParams,
) -> Result<DetailSplit, EstimateError> {
    let albedo = albedo_map(frame, est, light, params)?;
    let size = frame.stack.size;
    let Some(seams) = frame.seams.filter(|_| params.seam_fill) else {
        return Ok(split_detail(
            &albedo,
            frame.labels,
            size,
            size,
            &params.detail,
        )?);
    };
    // The filter sees each material continue across the seams; the gutter
    // keeps the colour the layers gave it (what a render's bilinear taps
    // at a chart edge read), less the seam-aware base.
    let (mut filled, mut labels) = (albedo.clone(), frame.labels.to_vec());
    seams.apply(&mut filled, &mut labels)?;
    let mut split = split_detail(&filled, &labels, size, size, &params.detail)?;
    for (i, &l) in frame.labels.iter().enumerate() {
        split.detail[i] = if l == 0 {
            Vec3::ZERO
        } else {
            albedo[i] - split.base[i]
        };
        if l == 0 {
            split.base[i] = Vec3::ZERO;
        }
    }
    Ok(split)
}

/// Estimates materials and capture strengths from one or more frames.
pub fn estimate_materials(
    frames: &[FrameInput<'_>],
    light: CaptureLight,
    params: &EstimateParams,
) -> Result<MaterialEstimate, EstimateError> {
    if frames.is_empty() {
        return Err(EstimateError::NoFrames);
    }
    for f in frames {
        check(f)?;
    }
    let l = light.direction.normalize_or_zero();
    let shadings: Vec<Shading> = frames.iter().map(|f| shading(f, l)).collect();
    let mut count = [0usize; 256];
    for f in frames {
        for &id in f.labels {
            count[id as usize] += 1;
        }
    }
    let ids: Vec<u8> = (1..=255u8).filter(|&m| count[m as usize] > 0).collect();
    let total: usize = ids.iter().map(|&m| count[m as usize]).sum();
    let step = stride(total, params.max_samples * ids.len().max(1));
    let sat = params.saturated;
    let unsaturated = |rgb: [u8; 3]| rgb.iter().all(|&c| c < sat);

    // 1. i_s from pairs of layers.
    let mut pairs: Vec<Vec<(f32, f32)>> = vec![Vec::new(); 256];
    for (f, sh) in frames.iter().zip(&shadings) {
        for i in (0..f.surface.len()).step_by(step) {
            let id = f.labels[i];
            if id == 0 || sh.s[i] <= 0.0 {
                continue;
            }
            let Some((rgb0, cam0)) = texel_rgb(f.stack, 0, i) else {
                continue;
            };
            if !unsaturated(rgb0) {
                continue;
            }
            let lit = sh.lit[i];
            let Some(&eye0) = f.cameras.get(cam0 as usize - 1) else {
                continue;
            };
            let g0 = specular_factor(f.surface, i, eye0, l, lit);
            let c0 = grey(decode(rgb0));
            for layer in 1..f.stack.layers.len() {
                let Some((rgb, cam)) = texel_rgb(f.stack, layer, i) else {
                    continue;
                };
                if cam == cam0 || !unsaturated(rgb) {
                    continue;
                }
                let Some(&eye) = f.cameras.get(cam as usize - 1) else {
                    continue;
                };
                let g = specular_factor(f.surface, i, eye, l, lit);
                pairs[id as usize].push((g0 - g, c0 - grey(decode(rgb))));
            }
        }
    }
    let mut materials = vec![MaterialParams::default(); 256];
    let mut used_pairs = [0usize; 256];
    for &m in &ids {
        let (slope, kept) = robust_slope(&pairs[m as usize]);
        materials[m as usize].is = slope.max(0.0);
        used_pairs[m as usize] = kept;
    }

    // 2. Strengths.
    let (capture, estimated) = match light.strengths {
        Some((ia, id)) => ((ia, id), false),
        None => {
            let mut weighted = 0.0f64;
            let mut weight = 0.0f64;
            for &m in &ids {
                let mut samples = Vec::new();
                for (f, sh) in frames.iter().zip(&shadings) {
                    for i in (0..f.surface.len()).step_by(step) {
                        if f.labels[i] != m {
                            continue;
                        }
                        let Some((rgb, cam)) = texel_rgb(f.stack, 0, i) else {
                            continue;
                        };
                        let Some(&eye) = f.cameras.get(cam as usize - 1) else {
                            continue;
                        };
                        if !unsaturated(rgb) {
                            continue;
                        }
                        let g = specular_factor(f.surface, i, eye, l, sh.lit[i]);
                        let y = grey(decode(rgb)) - materials[m as usize].is * g;
                        samples.push((1.0, sh.s[i], y));
                    }
                }
                if let Some((b0, b1, var)) = robust_two(&samples)
                    && b0 > 0.0
                    && b1 > 0.0
                {
                    let w = samples.len() as f64 * var;
                    weighted += w * f64::from(b0 / (b0 + b1));
                    weight += w;
                }
            }
            let a = if weight > 0.0 {
                (weighted / weight) as f32
            } else {
                Lighting::default().ambient
            };
            let a = a.clamp(params.min_ambient, 1.0);
            ((a, 1.0 - a), true)
        }
    };
    let mut est = MaterialEstimate {
        materials,
        stats: Vec::new(),
        capture: Lighting {
            ambient: capture.0,
            diffuse: capture.1,
            lights: vec![Light {
                direction: l,
                strength: 1.0,
            }],
        },
        strengths_estimated: estimated,
    };

    // 3–4. k_d from the low-pass base of the albedo.
    let mut samples: Vec<[Vec<f32>; 3]> = (0..256).map(|_| Default::default()).collect();
    for f in frames {
        let split = frame_detail(f, &est, l, params)?;
        for i in (0..f.surface.len()).step_by(step) {
            let id = f.labels[i] as usize;
            if id == 0 || texel_rgb(f.stack, 0, i).is_none() {
                continue;
            }
            for (k, s) in samples[id].iter_mut().enumerate() {
                s.push(split.base[i][k]);
            }
        }
    }
    for &m in &ids {
        let s = &mut samples[m as usize];
        let kd = Vec3::new(median(&mut s[0]), median(&mut s[1]), median(&mut s[2]));
        let p = &mut est.materials[m as usize];
        p.kd = kd;
        p.rho = params.rho;
        est.stats.push(MaterialStats {
            id: m,
            texels: count[m as usize],
            specular_pairs: used_pairs[m as usize],
            params: *p,
        });
    }
    Ok(est)
}
