//! Stress tests of `fvv_core::flow` through its public API only: degenerate
//! images (flat, black, saturated, noise, NaN and inf), empty and partial
//! masks, tiny and very thin images, at every preset. Each result must be a
//! finite flow with confidence in [0, 1] that is 0 wherever `a` has no data,
//! or a typed error; never a panic. A property test checks that a constant
//! translation of a smooth texture is recovered.

use std::panic::{AssertUnwindSafe, catch_unwind};

use fvv_core::flow::{
    Flow, FlowError, FlowParams, Gray, Preset, dis_flow, endpoint_error, flow_with_confidence, warp,
};
use fvv_core::rng::Rng;
use proptest::prelude::*;

const PRESETS: [Preset; 4] = [
    Preset::UltraFast,
    Preset::Fast,
    Preset::Medium,
    Preset::Accurate,
];

#[derive(Debug, Clone, Copy, PartialEq)]
enum Kind {
    Constant,
    Black,
    Saturated,
    Noise,
    /// Noise with a tenth of the texels NaN.
    NanSprinkled,
    /// Noise with a tenth of the texels +inf or -inf.
    InfSprinkled,
    /// Every texel NaN.
    AllNan,
}

impl Kind {
    fn flat(self) -> bool {
        matches!(self, Kind::Constant | Kind::Black | Kind::Saturated)
    }
}

fn image(kind: Kind, w: u32, h: u32, seed: u64) -> Gray {
    let mut r = Rng::new(seed);
    let data = (0..w * h)
        .map(|_| {
            let v = r.next_f32();
            let hole = r.next_f32() < 0.1;
            match kind {
                Kind::Constant => 0.37,
                Kind::Black => 0.0,
                Kind::Saturated => 1.0,
                Kind::Noise => v,
                Kind::NanSprinkled if hole => f32::NAN,
                Kind::InfSprinkled if hole => {
                    if v < 0.5 {
                        f32::INFINITY
                    } else {
                        f32::NEG_INFINITY
                    }
                }
                Kind::NanSprinkled | Kind::InfSprinkled => v,
                Kind::AllNan => f32::NAN,
            }
        })
        .collect();
    Gray {
        width: w,
        height: h,
        data,
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Mask {
    All,
    None,
    /// About 70% valid, at random.
    Random,
}

fn mask(m: Mask, n: usize, seed: u64) -> Vec<bool> {
    let mut r = Rng::new(seed);
    (0..n)
        .map(|_| match m {
            Mask::All => true,
            Mask::None => false,
            Mask::Random => r.next_f32() < 0.7,
        })
        .collect()
}

/// Texels of `a` that carry data: valid in the mask and finite.
fn usable(g: &Gray, valid: &[bool]) -> Vec<bool> {
    valid
        .iter()
        .zip(&g.data)
        .map(|(&ok, v)| ok && v.is_finite())
        .collect()
}

/// `dis_flow`'s documented confidence: 1 where `a` has data and the flow
/// lands inside the image on a texel (nearest) where `b` has data, else 0.
fn landing(f: &Flow, a_ok: &[bool], b_ok: &[bool]) -> Vec<f32> {
    let (w, h) = (f.width as usize, f.height as usize);
    f.uv.iter()
        .enumerate()
        .map(|(i, d)| {
            let (qx, qy) = ((i % w) as f32 + d[0], (i / w) as f32 + d[1]);
            let inside = qx >= 0.0 && qy >= 0.0 && qx <= (w - 1) as f32 && qy <= (h - 1) as f32;
            let lands = a_ok[i] && inside && b_ok[(qy + 0.5) as usize * w + (qx + 0.5) as usize];
            if lands { 1.0 } else { 0.0 }
        })
        .collect()
}

/// Checks the shape and values of one result (`case` names it): finite
/// flow, confidence in [0, 1] and 0 where `a` has no data. With `flat_pair`
/// the flow must stay at its zero start everywhere.
fn check(case: &str, f: &Flow, a: &Gray, a_ok: &[bool], flat_pair: bool) {
    let (w, h) = (a.width as usize, a.height as usize);
    let n = w * h;
    assert_eq!((f.width, f.height), (a.width, a.height), "{case}: size");
    assert_eq!(f.uv.len(), n, "{case}: uv length");
    assert_eq!(f.confidence.len(), n, "{case}: confidence length");
    // A displacement longer than the image diagonal cannot be a match.
    let diag = ((w * w + h * h) as f32).sqrt();
    for (i, d) in f.uv.iter().enumerate() {
        assert!(
            d[0].is_finite() && d[1].is_finite(),
            "{case}: texel {i} flow {d:?}"
        );
        assert!(
            d[0].hypot(d[1]) <= diag + 1.0,
            "{case}: texel {i} flow {d:?} longer than the image diagonal {diag}"
        );
        if flat_pair {
            // Nothing to lock onto: the flow must stay at its zero start.
            assert!(
                d[0].abs() < 0.01 && d[1].abs() < 0.01,
                "{case}: flat images moved texel {i} by {d:?}"
            );
        }
    }
    for (i, (&c, &u)) in f.confidence.iter().zip(a_ok).enumerate() {
        assert!((0.0..=1.0).contains(&c), "{case}: texel {i} confidence {c}");
        if !u {
            assert_eq!(c, 0.0, "{case}: texel {i} has no data but confidence {c}");
        }
    }
}

/// Runs `dis_flow` and `flow_with_confidence` on every preset and checks
/// both; a panic fails the test with the case's name.
fn stress(name: &str, a: &Gray, av: &[bool], b: &Gray, bv: &[bool], flat_pair: bool) {
    let (a_ok, b_ok) = (usable(a, av), usable(b, bv));
    for p in PRESETS {
        let params = FlowParams::preset(p);
        let case = format!("{name} {p:?}");
        let run = |fb: bool| {
            catch_unwind(AssertUnwindSafe(|| {
                if fb {
                    flow_with_confidence(a, av, b, bv, &params)
                } else {
                    dis_flow(a, av, b, bv, &params)
                }
            }))
            .unwrap_or_else(|_| panic!("{case} (confidence: {fb}): panicked"))
        };
        let (plain, graded) = match (run(false), run(true)) {
            (Ok(p), Ok(g)) => (p, g),
            // The one acceptable refusal of well-sized input: nothing to match.
            (Err(FlowError::Empty), Err(FlowError::Empty)) if !a_ok.iter().any(|&u| u) => {
                continue;
            }
            (p, g) => panic!("{case}: unexpected results {:?} / {:?}", p.err(), g.err()),
        };
        check(&format!("{case} dis_flow"), &plain, a, &a_ok, flat_pair);
        check(
            &format!("{case} flow_with_confidence"),
            &graded,
            a,
            &a_ok,
            flat_pair,
        );
        assert_eq!(
            plain.confidence,
            landing(&plain, &a_ok, &b_ok),
            "{case}: dis_flow confidence is not the landing test"
        );
        // The forward-backward check only lowers the landing confidence.
        assert_eq!(plain.uv, graded.uv, "{case}: forward flows differ");
        for (i, (&g, &l)) in graded.confidence.iter().zip(&plain.confidence).enumerate() {
            assert!(g <= l, "{case}: texel {i} confidence {g} above landing {l}");
        }
    }
}

const SIZES: [(u32, u32); 8] = [
    (1, 1),
    (2, 2),
    (1, 200),
    (200, 1),
    (2, 37),
    (3, 5),
    (17, 9),
    (40, 40),
];

const KINDS: [Kind; 7] = [
    Kind::Constant,
    Kind::Black,
    Kind::Saturated,
    Kind::Noise,
    Kind::NanSprinkled,
    Kind::InfSprinkled,
    Kind::AllNan,
];

#[test]
fn degenerate_images_give_finite_flow_or_typed_error() {
    // Each kind against itself (another seed) and a few mixed pairs.
    let mut pairs: Vec<(Kind, Kind)> = KINDS.iter().map(|&k| (k, k)).collect();
    pairs.extend([
        (Kind::Black, Kind::Saturated),
        (Kind::Constant, Kind::Noise),
        (Kind::Noise, Kind::NanSprinkled),
        (Kind::AllNan, Kind::Noise),
        (Kind::Noise, Kind::AllNan),
    ]);
    let mut cases = 0;
    for (w, h) in SIZES {
        let n = (w * h) as usize;
        for (s, &(ka, kb)) in pairs.iter().enumerate() {
            let a = image(ka, w, h, s as u64 + 1);
            let b = image(kb, w, h, s as u64 + 101);
            for (ma, mb) in [
                (Mask::All, Mask::All),
                (Mask::None, Mask::None),
                (Mask::Random, Mask::All),
                (Mask::All, Mask::None),
                (Mask::Random, Mask::Random),
            ] {
                let av = mask(ma, n, s as u64 + 7);
                let bv = mask(mb, n, s as u64 + 13);
                let name = format!("{w}x{h} {ka:?}/{kb:?} masks {ma:?}/{mb:?}");
                stress(&name, &a, &av, &b, &bv, ka.flat() && kb.flat());
                cases += 1;
            }
        }
    }
    assert_eq!(cases, SIZES.len() * (KINDS.len() + 5) * 5);
}

#[test]
fn all_invalid_mask_gives_zero_confidence_everywhere() {
    // Textured, finite images: only the mask says there is nothing to match.
    let a = image(Kind::Noise, 24, 24, 3);
    let b = image(Kind::Noise, 24, 24, 4);
    let none = vec![false; 24 * 24];
    let all = vec![true; 24 * 24];
    for p in PRESETS {
        let params = FlowParams::preset(p);
        for (av, bv) in [(&none, &all), (&all, &none), (&none, &none)] {
            match flow_with_confidence(&a, av, &b, bv, &params) {
                Ok(f) => assert!(
                    f.confidence.iter().all(|&c| c == 0.0),
                    "{p:?}: confidence where a or b has no valid texel"
                ),
                Err(e) => assert_eq!(e, FlowError::Empty, "{p:?}"),
            }
        }
    }
}

#[test]
fn malformed_input_is_a_typed_error() {
    let params = FlowParams::default();
    let g = |w: u32, h: u32, len: usize| Gray {
        width: w,
        height: h,
        data: vec![0.5; len],
    };
    let a = g(8, 8, 64);
    let m = vec![true; 64];
    // Empty images.
    let e = g(0, 0, 0);
    assert_eq!(dis_flow(&e, &[], &e, &[], &params), Err(FlowError::Empty));
    let e = g(0, 5, 0);
    assert_eq!(
        flow_with_confidence(&e, &[], &e, &[], &params),
        Err(FlowError::Empty)
    );
    // Sizes that disagree.
    for (b, bm) in [
        (g(8, 7, 56), vec![true; 56]),
        (g(7, 8, 56), vec![true; 56]),
        (g(8, 8, 63), vec![true; 64]),
        (g(8, 8, 64), vec![true; 63]),
    ] {
        assert!(
            matches!(
                dis_flow(&a, &m, &b, &bm, &params),
                Err(FlowError::SizeMismatch { .. })
            ),
            "{}x{} with {} values, mask {}",
            b.width,
            b.height,
            b.data.len(),
            bm.len()
        );
    }
    assert!(matches!(
        dis_flow(&a, &m[..10], &a, &m, &params),
        Err(FlowError::SizeMismatch { .. })
    ));
    // Parameters out of range.
    for bad in [
        FlowParams {
            patch_size: 1,
            ..params.clone()
        },
        FlowParams {
            patch_stride: 0,
            ..params.clone()
        },
        FlowParams {
            patch_stride: params.patch_size + 1,
            ..params.clone()
        },
        FlowParams {
            fb_sigma: f32::NAN,
            ..params.clone()
        },
        FlowParams {
            fb_sigma: 0.0,
            ..params.clone()
        },
        FlowParams {
            alpha: f32::INFINITY,
            ..params.clone()
        },
        FlowParams {
            finest_scale: 3,
            coarsest_scale: Some(2),
            ..params.clone()
        },
    ] {
        assert!(
            matches!(
                flow_with_confidence(&a, &m, &a, &m, &bad),
                Err(FlowError::BadParams(_))
            ),
            "{bad:?} accepted"
        );
    }
    // Comparing flows: nothing selected, or sizes that disagree.
    let f = dis_flow(&a, &m, &a, &m, &params).expect("8x8 flat pair");
    assert_eq!(
        endpoint_error(&f, &f, Some(&[false; 64])),
        Err(FlowError::Empty)
    );
    assert!(matches!(
        endpoint_error(&f, &f, Some(&[true; 3])),
        Err(FlowError::SizeMismatch { .. })
    ));
    assert!(matches!(
        warp(&g(4, 4, 16), &f),
        Err(FlowError::SizeMismatch { .. })
    ));
}

#[test]
fn warp_by_non_finite_flow_stays_finite() {
    let src = image(Kind::Noise, 9, 6, 5);
    let n = 54;
    let bad = [f32::NAN, f32::INFINITY, f32::NEG_INFINITY, 1e30, -1e30];
    let uv = (0..n).map(|i| [bad[i % 5], bad[(i / 5) % 5]]).collect();
    let flow = Flow {
        width: 9,
        height: 6,
        uv,
        confidence: vec![1.0; n],
    };
    let out = warp(&src, &flow).expect("sizes agree");
    let (lo, hi) = src
        .data
        .iter()
        .fold((f32::MAX, f32::MIN), |(l, h), &v| (l.min(v), h.max(v)));
    for (i, v) in out.data.iter().enumerate() {
        assert!(
            v.is_finite() && (lo..=hi).contains(v),
            "texel {i}: {v} outside the source range [{lo}, {hi}]"
        );
    }
}

/// A valid texel of `a` whose four neighbours are all invalid gets no
/// smoothness term in the variational refinement; on a flat image its data
/// term is rounding noise, so the refinement must leave it at the
/// densified flow instead of moving it (it once moved such texels by up to
/// five texels).
#[test]
fn isolated_texels_on_flat_images_stay_put() {
    let (w, h) = (40u32, 40u32);
    let n = (w * h) as usize;
    let a = image(Kind::Saturated, w, h, 1);
    let all = vec![true; n];
    let mut worst = 0.0f32;
    for seed in 1..20 {
        let av = mask(Mask::Random, n, seed);
        for p in PRESETS {
            let f = dis_flow(&a, &av, &a, &all, &FlowParams::preset(p)).expect("valid input");
            worst =
                f.uv.iter()
                    .fold(worst, |m, d| m.max(d[0].abs()).max(d[1].abs()));
        }
    }
    assert!(worst < 0.01, "a flat image moved a texel by {worst}");
}

/// A smooth texture: sines of wavelengths 10 to 30 texels in five spread
/// directions with random phases, values in about [0.1, 0.9].
struct Texture([(f32, f32, f32, f32); 5]);

impl Texture {
    fn new(seed: u64) -> Texture {
        let mut r = Rng::new(seed);
        let base = r.range_f32(0.0, std::f32::consts::PI);
        Texture(std::array::from_fn(|i| {
            // Directions spread over the half circle (a near-1-D texture
            // would pose the aperture problem, not test the flow).
            let angle = base + (i as f32 + r.range_f32(0.0, 0.5)) * std::f32::consts::PI / 5.0;
            let k = std::f32::consts::TAU / r.range_f32(10.0, 30.0);
            (
                k * angle.cos(),
                k * angle.sin(),
                r.range_f32(0.0, std::f32::consts::TAU),
                r.range_f32(0.3, 1.0),
            )
        }))
    }

    fn at(&self, x: f32, y: f32) -> f32 {
        let total: f32 = self.0.iter().map(|t| t.3).sum();
        let s: f32 = self
            .0
            .iter()
            .map(|t| t.3 * (t.0 * x + t.1 * y + t.2).sin())
            .sum();
        0.5 + 0.4 * s / total
    }
}

proptest! {
    // Integration tests have no lib.rs for proptest to store regressions beside.
    #![proptest_config(ProptestConfig {
        cases: 24,
        failure_persistence: None,
        ..ProptestConfig::default()
    })]

    /// `b` is `a` moved by (dx, dy) under a gain and offset: every preset
    /// finds the shift away from the border.
    #[test]
    fn constant_translation_is_recovered(
        dx in -3.0f32..3.0,
        dy in -3.0f32..3.0,
        gain in 0.7f32..1.3,
        offset in -0.1f32..0.1,
        seed in 1u64..10_000,
        preset in 0usize..4,
    ) {
        let (w, h) = (64u32, 64u32);
        let tex = Texture::new(seed);
        let render = |f: &dyn Fn(f32, f32) -> f32| Gray {
            width: w,
            height: h,
            data: (0..w * h).map(|i| f((i % w) as f32, (i / w) as f32)).collect(),
        };
        let a = render(&|x, y| tex.at(x, y));
        let b = render(&|x, y| gain * tex.at(x - dx, y - dy) + offset);
        let all = vec![true; (w * h) as usize];
        let params = FlowParams::preset(PRESETS[preset]);
        let f = dis_flow(&a, &all, &b, &all, &params).expect("valid input");
        // Texels whose match lies inside `b` with a margin of 6.
        let inside: Vec<bool> = (0..w * h)
            .map(|i| {
                let (x, y) = ((i % w) as f32 + dx, (i / w) as f32 + dy);
                (6.0..=(w as f32 - 7.0)).contains(&x) && (6.0..=(h as f32 - 7.0)).contains(&y)
            })
            .collect();
        let truth = Flow { uv: vec![[dx, dy]; (w * h) as usize], ..f.clone() };
        let e = endpoint_error(&f, &truth, Some(&inside)).expect("texels inside");
        // Quarter-resolution presets lose the finest wavelengths (10 texels
        // is below their Nyquist limit of 8 texels × 2); over 300 random
        // cases the worst mean EPE was 0.05 at quarter and 0.016 at half
        // resolution or finer.
        let tol = if params.finest_scale >= 2 { 0.15 } else { 0.05 };
        prop_assert!(e < tol, "{:?}: EPE {} for shift ({}, {})", PRESETS[preset], e, dx, dy);
        // And most texels individually within half a texel.
        let close = f.uv.iter().zip(&inside).filter(|&(d, &m)| {
            m && (d[0] - dx).hypot(d[1] - dy) < 0.5
        }).count();
        let total = inside.iter().filter(|&&m| m).count();
        prop_assert!(close as f64 >= 0.98 * total as f64, "{} of {} within 0.5", close, total);
    }
}
