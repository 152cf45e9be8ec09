//! Numerical stability across the stages: outputs finite and in range for
//! any finite input, checked against the same computation in f64 with a
//! stated bound, and the edges each stage must survive (1×1 and
//! 16384-wide images, all-black and saturated input, coincident cameras,
//! a light exactly tangent to the surface, a zero normal, degenerate
//! quantisation boxes).

use fvv_core::blend::{natural_weights, normalise_weights, ulr_weights};
use fvv_core::detail::{DetailFilter, DetailParams, split_detail};
use fvv_core::flow::{FlowParams, Gray, dis_flow};
use fvv_core::relight::{Light, Lighting, MAX_LIGHTS, MaterialParams, shade};
use fvv_package::codec::positions::QuantBounds;
use glam::{DVec3, Vec3};
use proptest::prelude::*;

/// Eq. 2 in f64, written from the paper: (k_d + ρ·k_D)·(i_a + Σ s·i_d·
/// max(L·N, 0)·sh) + i_s·Σ s·max(R·V, 0)²·sh, with the albedo clamped at
/// zero and zero vectors left unnormalised.
fn shade_f64(
    m: &MaterialParams,
    detail: Vec3,
    n: Vec3,
    p: Vec3,
    eye: Vec3,
    l: &Lighting,
    lit: &[f32],
) -> DVec3 {
    let unit = |v: DVec3| {
        if v.length() > 0.0 {
            v / v.length()
        } else {
            DVec3::ZERO
        }
    };
    let n = unit(n.as_dvec3());
    let v = unit((eye - p).as_dvec3());
    let albedo = (m.kd.as_dvec3() + f64::from(m.rho) * detail.as_dvec3()).max(DVec3::ZERO);
    let (mut diffuse, mut specular) = (f64::from(l.ambient.max(0.0)), 0.0);
    for (j, light) in l.lights.iter().take(MAX_LIGHTS).enumerate() {
        let d = unit(light.direction.as_dvec3());
        let s = f64::from(light.strength.max(0.0));
        let sh = f64::from(lit.get(j).copied().unwrap_or(1.0).clamp(0.0, 1.0));
        let ndl = n.dot(d);
        if ndl <= 0.0 {
            continue;
        }
        diffuse += s * f64::from(l.diffuse.max(0.0)) * ndl * sh;
        let r = 2.0 * ndl * n - d;
        let rdv = r.dot(v).clamp(0.0, 1.0);
        specular += s * rdv * rdv * sh;
    }
    albedo * diffuse + DVec3::splat(f64::from(m.is.max(0.0)) * specular)
}

fn vec3(r: std::ops::Range<f32>) -> impl Strategy<Value = Vec3> {
    (r.clone(), r.clone(), r).prop_map(|(x, y, z)| Vec3::new(x, y, z))
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(2000))]

    /// Bound: 1e-5 relative to the size of the terms (f32 rounding of a
    /// few dot products and sums).
    #[test]
    fn relighting_matches_f64(
        kd in vec3(0.0..1.0), is in 0.0f32..2.0, rho in 0.0f32..2.0,
        detail in vec3(-1.0..1.0), n in vec3(-1.0..1.0), p in vec3(-1.0..1.0),
        eye in vec3(-10.0..10.0), ambient in 0.0f32..1.0, diffuse in 0.0f32..2.0,
        dirs in proptest::collection::vec((vec3(-1.0..1.0), 0.0f32..4.0), 0..6),
        lit in proptest::collection::vec(0.0f32..1.0, 0..6),
    ) {
        let m = MaterialParams { kd, is, rho };
        let l = Lighting {
            ambient,
            diffuse,
            lights: dirs.iter().map(|&(direction, strength)| Light { direction, strength }).collect(),
        };
        let got = shade(&m, detail, n, p, eye, &l, &lit);
        let want = shade_f64(&m, detail, n, p, eye, &l, &lit);
        prop_assert!(got.is_finite());
        prop_assert!(got.min_element() >= 0.0);
        let scale = 1.0 + want.abs().max_element();
        prop_assert!((got.as_dvec3() - want).abs().max_element() <= 1e-5 * scale, "{got} vs {want}");
    }

    /// Any finite input, however large: finite, non-negative output.
    #[test]
    fn relighting_is_finite_for_any_finite_input(
        kd in vec3(-1e30..1e30), is in -1e30f32..1e30, rho in -1e30f32..1e30,
        detail in vec3(-1e30..1e30), n in vec3(-1e30..1e30), eye in vec3(-1e30..1e30),
        strength in -1e30f32..1e30, dir in vec3(-1e30..1e30),
    ) {
        let m = MaterialParams { kd, is, rho };
        let l = Lighting { ambient: 0.1, diffuse: 1.0, lights: vec![Light { direction: dir, strength }] };
        let got = shade(&m, detail, n, Vec3::ZERO, eye, &l, &[]);
        prop_assert!(!got.is_nan() && got.min_element() >= 0.0, "{got}");
    }

    /// Weights of every rule: finite, non-negative, summing to one, for
    /// random rigs with coincident cameras among them.
    #[test]
    fn blend_weights_stay_normalised(
        dirs in proptest::collection::vec(vec3(-1.0..1.0), 1..12),
        dup in 0usize..12, view in vec3(-1.0..1.0), k in 1usize..5,
    ) {
        let mut dirs: Vec<Vec3> = dirs.into_iter().map(|d| (d + Vec3::new(0.0, 0.0, 1e-3)).normalize()).collect();
        let copy = dirs[dup % dirs.len()];
        dirs.push(copy); // a coincident camera
        let view = (view + Vec3::new(1e-3, 0.0, 0.0)).normalize();

        let w = natural_weights(view, &dirs);
        let sum: f32 = w.iter().map(|x| x.1).sum();
        prop_assert!(w.iter().all(|x| x.1.is_finite() && x.1 >= 0.0 && x.0 < dirs.len()));
        prop_assert!((sum - 1.0).abs() < 1e-4, "natural weights sum to {sum}");

        let theta: Vec<f32> = dirs.iter().map(|d| d.dot(view).clamp(-1.0, 1.0).acos()).collect();
        let mut u = vec![0.0; theta.len()];
        prop_assert!(ulr_weights(&theta, k, &mut u));
        let sum: f32 = u.iter().sum();
        prop_assert!(u.iter().all(|x| x.is_finite() && *x >= 0.0));
        prop_assert!((sum - 1.0).abs() < 1e-4, "ULR weights sum to {sum}");

        // Eq. 1 over the k nearest, normalised, against f64.
        let gamma = 0.7f32;
        let mut eq1: Vec<f32> = theta.iter().map(|a| (-(a * a) / (gamma * gamma)).exp()).collect();
        prop_assert!(normalise_weights(&mut eq1));
        let raw: Vec<f64> = theta.iter().map(|&a| (-(f64::from(a).powi(2)) / f64::from(gamma).powi(2)).exp()).collect();
        let total: f64 = raw.iter().sum();
        for (a, b) in eq1.iter().zip(&raw) {
            prop_assert!((f64::from(*a) - b / total).abs() < 1e-6);
        }
    }

    /// Quantised positions come back within the stated bound (checked in
    /// f64), on boxes of any shape, flat ones included.
    #[test]
    fn quantisation_stays_within_its_bound(
        min in vec3(-100.0..100.0), size in vec3(0.0..50.0), t in vec3(0.0..1.0), flat in 0usize..4,
    ) {
        let mut size = size;
        if flat < 3 {
            size[flat] = 0.0; // a box flat along one axis
        }
        let b = QuantBounds::new(min, min + size).expect("a valid box");
        let p = (min + size * t).min(min + size);
        let back = b.dequantise(b.quantise(p));
        let bound = b.max_error().as_dvec3() + DVec3::splat(1e-5 * (1.0 + f64::from(min.abs().max_element() + size.max_element())));
        let err = (back.as_dvec3() - p.as_dvec3()).abs();
        prop_assert!(err.cmple(bound).all(), "error {err} over bound {bound}");
    }
}

/// The mask-normalised Gaussian low-pass in f64, by brute force over the
/// 2D window: the direct filter's definition (kernel cut at ⌈3σ⌉, no
/// wider than the map), from which detail = image − base per material.
fn detail_f64(image: &[Vec3], labels: &[u8], w: usize, h: usize, sigma: f32) -> Vec<DVec3> {
    let r = ((3.0 * sigma).ceil() as i64).min(w.max(h) as i64);
    let g = |d: i64| (-((d * d) as f64) / (2.0 * f64::from(sigma).powi(2))).exp();
    (0..w * h)
        .map(|i| {
            if labels[i] == 0 {
                return DVec3::ZERO;
            }
            let (x, y) = ((i % w) as i64, (i / w) as i64);
            let (mut num, mut den) = (DVec3::ZERO, 0.0);
            for dy in -r..=r {
                for dx in -r..=r {
                    let (xx, yy) = (x + dx, y + dy);
                    if xx < 0 || yy < 0 || xx >= w as i64 || yy >= h as i64 {
                        continue;
                    }
                    let j = yy as usize * w + xx as usize;
                    if labels[j] == labels[i] {
                        let k = g(dx) * g(dy);
                        num += image[j].as_dvec3() * k;
                        den += k;
                    }
                }
            }
            image[i].as_dvec3() - num / den
        })
        .collect()
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(200))]

    /// The direct filter against its f64 definition: within 1e-4 on
    /// images in [0, 1] (f32 sums of at most a few hundred terms).
    #[test]
    fn direct_filter_matches_f64(
        w in 1usize..20, h in 1usize..20, sigma in 0.5f32..6.0, seed in 0u64..1000,
    ) {
        let mut rng = fvv_core::rng::Rng::new(seed);
        let image: Vec<Vec3> = (0..w * h)
            .map(|_| Vec3::new(rng.next_f32(), rng.next_f32(), rng.next_f32()))
            .collect();
        // Three materials in vertical bands, with holes (label 0).
        let labels: Vec<u8> = (0..w * h)
            .map(|i| if rng.below(8) == 0 { 0 } else { 1 + ((i % w) * 3 / w) as u8 })
            .collect();
        let got = split(&image, &labels, w as u32, h as u32, DetailFilter::MaskedGaussianDirect, sigma);
        let want = detail_f64(&image, &labels, w, h, sigma);
        for (a, b) in got.iter().zip(&want) {
            prop_assert!((a.as_dvec3() - *b).abs().max_element() < 1e-4, "{a} vs {b}");
        }
    }
}

#[test]
fn relighting_edges() {
    let m = MaterialParams {
        kd: Vec3::ONE,
        is: 1.0,
        rho: 1.0,
    };
    let up = Vec3::Y;
    let lighting = |dir: Vec3| Lighting {
        ambient: 0.2,
        diffuse: 1.0,
        lights: vec![Light {
            direction: dir,
            strength: 1.0,
        }],
    };
    // A light exactly tangent to the surface: ambient only, no highlight.
    let c = shade(
        &m,
        Vec3::ZERO,
        up,
        Vec3::ZERO,
        Vec3::new(0.0, 1.0, 1.0),
        &lighting(Vec3::X),
        &[],
    );
    assert_eq!(c, Vec3::splat(0.2));
    // A zero normal: ambient only.
    let c = shade(
        &m,
        Vec3::ZERO,
        Vec3::ZERO,
        Vec3::ZERO,
        Vec3::Y,
        &lighting(Vec3::Y),
        &[],
    );
    assert_eq!(c, Vec3::splat(0.2));
    // The eye on the surface point, a zero light direction: defined.
    let c = shade(
        &m,
        Vec3::ZERO,
        up,
        Vec3::ZERO,
        Vec3::ZERO,
        &lighting(Vec3::ZERO),
        &[],
    );
    assert!(c.is_finite());
    // Black albedo and detail: the highlight alone; saturated: finite.
    let black = MaterialParams {
        kd: Vec3::ZERO,
        is: 1.0,
        rho: 0.0,
    };
    let c = shade(
        &black,
        Vec3::ZERO,
        up,
        Vec3::ZERO,
        Vec3::Y,
        &lighting(Vec3::Y),
        &[],
    );
    assert!((c - Vec3::ONE).abs().max_element() < 1e-6, "{c}");
    let hot = MaterialParams {
        kd: Vec3::splat(1.0),
        is: 1e6,
        rho: 1e6,
    };
    assert!(
        shade(
            &hot,
            Vec3::ONE,
            up,
            Vec3::ZERO,
            Vec3::Y,
            &lighting(Vec3::Y),
            &[]
        )
        .is_finite()
    );
    // More lights than the shader holds: the extra ones are ignored.
    let many = Lighting {
        ambient: 0.0,
        diffuse: 1.0,
        lights: vec![
            Light {
                direction: up,
                strength: 1.0
            };
            MAX_LIGHTS + 3
        ],
    };
    let c = shade(&black, Vec3::ZERO, up, Vec3::ZERO, Vec3::Y, &many, &[]);
    assert!((c.x - MAX_LIGHTS as f32).abs() < 1e-4, "{c}");
}

fn split(
    image: &[Vec3],
    labels: &[u8],
    w: u32,
    h: u32,
    filter: DetailFilter,
    sigma: f32,
) -> Vec<Vec3> {
    split_detail(image, labels, w, h, &DetailParams { filter, sigma })
        .expect("valid input")
        .detail
}

#[test]
fn filters_at_the_edges() {
    let filters = [
        DetailFilter::MaskedGaussian,
        DetailFilter::MaskedGaussianDirect,
        DetailFilter::Fft,
    ];
    // 1×1, a 16384-wide row and a 16384-tall column.
    for (w, h) in [(1u32, 1u32), (16384, 1), (1, 16384)] {
        let n = (w * h) as usize;
        let labels = vec![1u8; n];
        for filter in filters {
            for (what, value) in [("black", 0.0f32), ("saturated", 1.0)] {
                let d = split(&vec![Vec3::splat(value); n], &labels, w, h, filter, 8.0);
                let worst = d.iter().map(|v| v.abs().max_element()).fold(0.0, f32::max);
                assert!(worst < 1e-5, "{filter:?} {w}×{h} {what}: detail {worst}");
            }
        }
        // A ramp on the long strip: the recursive filter against the
        // direct convolution (its reference), within 1e-3.
        let ramp: Vec<Vec3> = (0..n)
            .map(|i| Vec3::splat((i % 97) as f32 / 97.0))
            .collect();
        let fast = split(&ramp, &labels, w, h, DetailFilter::MaskedGaussian, 4.0);
        let direct = split(
            &ramp,
            &labels,
            w,
            h,
            DetailFilter::MaskedGaussianDirect,
            4.0,
        );
        let worst = fast
            .iter()
            .zip(&direct)
            .map(|(a, b)| (*a - *b).abs().max_element())
            .fold(0.0, f32::max);
        assert!(fast.iter().all(|v| v.is_finite()));
        assert!(
            worst < 1e-3,
            "{w}×{h}: recursive and direct differ by {worst}"
        );
    }
}

#[test]
fn flow_at_the_edges() {
    let p = FlowParams::default();
    for (w, h) in [(1u32, 1u32), (16384, 2), (2, 4096), (3, 3)] {
        let n = (w * h) as usize;
        for (what, value) in [("black", 0.0f32), ("saturated", 1.0)] {
            let g = Gray {
                width: w,
                height: h,
                data: vec![value; n],
            };
            let f = dis_flow(&g, &vec![true; n], &g, &vec![true; n], &p).expect("valid input");
            let worst =
                f.uv.iter()
                    .map(|d| d[0].abs().max(d[1].abs()))
                    .fold(0.0, f32::max);
            assert!(
                worst < 1e-3,
                "{w}×{h} {what}: flow {worst} on identical images"
            );
            assert!(f.confidence.iter().all(|c| (0.0..=1.0).contains(c)));
        }
        // Black against saturated: no structure to match, finite anyway.
        let a = Gray {
            width: w,
            height: h,
            data: vec![0.0; n],
        };
        let b = Gray {
            width: w,
            height: h,
            data: vec![1.0; n],
        };
        let f = dis_flow(&a, &vec![true; n], &b, &vec![true; n], &p).expect("valid input");
        assert!(f.uv.iter().flatten().all(|v| v.is_finite()), "{w}×{h}");
    }
}
