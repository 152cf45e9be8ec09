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
//! Each stage has its own file: `pyramid` (levels, filling, upsampling),
//! `patch` (the inverse search), `densify`, `variational` with its `sor`
//! solver, `confidence` (landing test and forward-backward check) and
//! `warp` (applying and scoring a flow); `params` holds the presets and the
//! parameter checks, `sample` the bilinear samplers they share.
//!
//! This module depends on `image`, `rayon` and `thiserror` only; it knows
//! nothing of layers or labels.

use std::borrow::Cow;

use rayon::prelude::*;

mod confidence;
mod densify;
mod params;
mod patch;
mod pyramid;
mod sample;
mod sor;
#[cfg(test)]
mod test_support;
mod variational;
mod warp;

pub use confidence::flow_with_confidence;
pub use params::{FlowError, FlowParams, Preset};
pub use warp::{endpoint_error, warp};

use confidence::landing_confidence;
use densify::densify;
use patch::{PatchGrid, patch_search};
use pyramid::{Level, Plane, auto_coarsest, fill_invalid, resample_flow};
use variational::variational_refine;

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
/// position in `to`, plus confidence in [0, 1].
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

/// Luma of an RGBA8 image in [0, 1] and a validity mask from alpha.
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

/// The whole method for one direction, on checked input: the pyramids of
/// both images, then from the coarsest level to the finest the patch
/// search, densification and refinement, and last the upsampling to full
/// resolution and the landing confidence.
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

#[cfg(test)]
mod tests {
    use super::test_support::{Texture, all, epe, interior, render, translated, truth};
    use super::*;
    use crate::rng::Rng;
    use proptest::prelude::*;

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
