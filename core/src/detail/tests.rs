use proptest::prelude::*;

use super::*;
use crate::rng::Rng;

const FILTERS: [DetailFilter; 3] = [
    DetailFilter::MaskedGaussian,
    DetailFilter::MaskedGaussianDirect,
    DetailFilter::Fft,
];

fn params(filter: DetailFilter, sigma: f32) -> DetailParams {
    DetailParams { filter, sigma }
}

/// A label map of `materials` blobs with wavy edges on a background of 0:
/// each texel takes the nearest of a few random centres, by a distance
/// warped with a sinusoid, and nothing beyond a random radius.
pub(super) fn blobby_labels(rng: &mut Rng, w: usize, h: usize, materials: u8) -> Vec<u8> {
    let centres: Vec<(f32, f32, u8, f32)> = (0..2 * materials as usize + 2)
        .map(|k| {
            (
                rng.range_f32(0.0, w as f32),
                rng.range_f32(0.0, h as f32),
                (k % materials as usize) as u8 + 1,
                rng.range_f32(0.25, 0.6) * w.max(h) as f32,
            )
        })
        .collect();
    let phase = rng.range_f32(0.0, 6.0);
    (0..w * h)
        .map(|i| {
            let (x, y) = ((i % w) as f32, (i / w) as f32);
            let mut best = (f32::INFINITY, 0u8);
            for &(cx, cy, l, r) in &centres {
                let (dx, dy) = (x - cx, y - cy);
                let a = dy.atan2(dx);
                let d = (dx * dx + dy * dy).sqrt() * (1.0 + 0.2 * (3.0 * a + phase).sin());
                if d < r && d < best.0 {
                    best = (d, l);
                }
            }
            best.1
        })
        .collect()
}

fn random_image(rng: &mut Rng, n: usize) -> Vec<Vec3> {
    (0..n)
        .map(|_| Vec3::new(rng.next_f32(), rng.next_f32(), rng.next_f32()))
        .collect()
}

#[test]
fn two_constant_materials_split_without_halo_except_fft() {
    // Left half 0.2 (material 1), right half 0.8 (material 2).
    let (w, h) = (24u32, 6u32);
    let labels: Vec<u8> = (0..w * h).map(|i| if i % w < 12 { 1 } else { 2 }).collect();
    let image: Vec<Vec3> = labels
        .iter()
        .map(|&l| Vec3::splat(if l == 1 { 0.2 } else { 0.8 }))
        .collect();
    for filter in FILTERS {
        let s = split_detail(&image, &labels, w, h, &params(filter, 2.0)).expect("split");
        let max = s
            .detail
            .iter()
            .map(|d| d.abs().max_element())
            .fold(0.0, f32::max);
        if filter == DetailFilter::Fft {
            // The texels next to the boundary see the other material:
            // 0.2 − (about half of each) is strongly negative detail.
            let at = s.detail[11].x;
            assert!(at > 0.1 - 0.5 && at < -0.1, "{filter:?}: {at}");
            assert!(max > 0.2, "{filter:?}: {max}");
        } else {
            assert!(max < 1e-5, "{filter:?}: {max}");
            assert!((s.base[11].x - 0.2).abs() < 1e-5 && (s.base[12].x - 0.8).abs() < 1e-5);
        }
    }
}

#[test]
fn bad_inputs_are_refused() {
    let img = vec![Vec3::ONE; 6];
    assert_eq!(
        split_detail(&img, &[1; 5], 3, 2, &DetailParams::default()),
        Err(DetailError::Size {
            what: "label map",
            got: 5,
            want: 6
        })
    );
    for sigma in [0.0, -1.0, f32::NAN, f32::INFINITY] {
        assert!(matches!(
            split_detail(
                &img,
                &[1; 6],
                3,
                2,
                &params(DetailFilter::MaskedGaussian, sigma)
            ),
            Err(DetailError::BadSigma(_))
        ));
    }
    let empty = split_detail(&[], &[], 0, 0, &DetailParams::default()).expect("empty");
    assert!(empty.base.is_empty());
}

#[test]
fn the_default_is_the_fast_masked_filter() {
    assert_eq!(DetailParams::default().filter, DetailFilter::MaskedGaussian);
}

/// L1 distance between two kernels, each normalised to unit sum.
fn l1_normalised(a: &[f32], b: &[f32]) -> f32 {
    let (sa, sb) = (a.iter().sum::<f32>(), b.iter().sum::<f32>());
    a.iter().zip(b).map(|(x, y)| (x / sa - y / sb).abs()).sum()
}

fn gaussian(sigma: f32, len: usize, centre: usize, radius: f32) -> Vec<f32> {
    let r = (radius * sigma).ceil();
    (0..len)
        .map(|n| {
            let d = n as f32 - centre as f32;
            if d.abs() > r {
                0.0
            } else {
                (-d * d / (2.0 * sigma * sigma)).exp()
            }
        })
        .collect()
}

#[test]
fn recursive_kernel_is_the_gaussian_at_every_sigma() {
    for sigma in [0.5f32, 1.0, 2.0, 4.0, 8.0, 32.0] {
        let len = (24.0 * sigma) as usize + 20;
        let c = len / 2;
        let k = recursive::impulse_response(sigma, len, c);
        let e = l1_normalised(&k, &gaussian(sigma, len, c, 12.0));
        // Deriche's fit is 5–9·10⁻⁴ away in L1 at these σ (computed
        // independently in f64); f32 recursion adds far less.
        assert!(e < 1e-3, "σ {sigma}: L1 {e}");
        // Symmetric: the two halves are the same recursion.
        for d in 1..(4.0 * sigma) as usize {
            assert!(
                (k[c - d] - k[c + d]).abs() < 1e-5 * k[c],
                "σ {sigma} at ±{d}"
            );
        }
    }
}

/// The fast filter against the direct one on random images and blobby
/// labels, within a bound derived from their kernels:
///
/// Both bases are weighted means of the material's texels in the window,
/// `b = Σ aⱼ Iⱼ` with weights `a = K·M / Σ K·M`. For two kernels `K`, `G`
/// (each of unit sum), `|b_K − b_G| = |Σ (aⱼ − gⱼ)(Iⱼ − c)| ≤ ‖a − g‖₁ ·
/// range/2` (c mid-range), and `‖a − g‖₁ ≤ 2 ‖K − G‖₁ / φ` where φ = Σ G·M
/// is the share of the kernel on the texel's material. The 2-D kernels are
/// products, so `‖K − G‖₁ ≤ 2 ε` with ε their 1-D L1 distance. Hence
/// `|Δ| ≤ 2 ε · range / φ` per channel, plus f32 rounding (10⁻⁴). Against
/// the 3σ direct filter ε ≈ 6·10⁻⁴ (Deriche's fit) + twice the mass the
/// truncation drops (up to 2 × 2.6·10⁻³), so ε < 6·10⁻³ and on texels with
/// φ ≥ ½ the two agree within 2.4% of the range; the test checks the bound
/// on every texel, and an RMS below 2·10⁻³ of the range.
#[test]
fn fast_matches_direct_within_the_kernel_bound() {
    let mut rng = Rng::new(7);
    for (k, sigma) in [1.5f32, 3.0, 6.0].into_iter().enumerate() {
        let (w, h) = (97 + 13 * k, 80 - 7 * k);
        let labels = blobby_labels(&mut rng, w, h, 4);
        let image = random_image(&mut rng, w * h);
        let fast = split_detail(
            &image,
            &labels,
            w as u32,
            h as u32,
            &params(DetailFilter::MaskedGaussian, sigma),
        )
        .expect("fast");
        let (direct, share) =
            direct::masked_gaussian_direct(&image, &labels, w, h, sigma, direct::TRUNCATION);
        let len = (24.0 * sigma) as usize + 20;
        let c = len / 2;
        let eps = l1_normalised(
            &recursive::impulse_response(sigma, len, c),
            &gaussian(sigma, len, c, direct::TRUNCATION),
        );
        assert!(eps < 6e-3, "σ {sigma}: ε {eps}");
        let range = 1.0; // the image is in [0, 1)
        let (mut sq, mut n) = (0.0f64, 0usize);
        for i in 0..w * h {
            if labels[i] == 0 {
                assert_eq!(fast.base[i], Vec3::ZERO);
                continue;
            }
            let d = (fast.base[i] - direct[i]).abs().max_element();
            let bound = 2.0 * eps * range / share[i] + 1e-4;
            assert!(
                d <= bound,
                "σ {sigma} texel {i}: {d} > {bound} (φ {})",
                share[i]
            );
            sq += f64::from(d * d);
            n += 1;
        }
        let rms = (sq / n.max(1) as f64).sqrt();
        assert!(rms < 2e-3, "σ {sigma}: RMS {rms}");
    }
}

#[test]
fn fast_matches_an_untruncated_direct_closely() {
    // With the direct kernel cut at 6σ only Deriche's fit differs.
    let mut rng = Rng::new(11);
    let (w, h, sigma) = (70usize, 64usize, 4.0f32);
    let labels = blobby_labels(&mut rng, w, h, 3);
    let image = random_image(&mut rng, w * h);
    let fast = recursive::masked_gaussian(&image, &labels, w, h, sigma);
    let (direct, share) = direct::masked_gaussian_direct(&image, &labels, w, h, sigma, 6.0);
    for i in (0..w * h).filter(|&i| labels[i] != 0) {
        let d = (fast[i] - direct[i]).abs().max_element();
        assert!(d <= 2.0 * 1e-3 / share[i] + 1e-4, "texel {i}: {d}");
    }
}

#[test]
fn fft_lowpass_of_a_ramp_is_the_ramp_inside() {
    // A Gaussian keeps a linear function; the mirrored borders keep it near
    // the edges too, up to the fold (a kink) within ~4σ of the border.
    let (w, h, sigma) = (64u32, 40u32, 3.0f32);
    let image: Vec<Vec3> = (0..w * h)
        .map(|i| Vec3::splat((i % w) as f32 * 0.01 + (i / w) as f32 * 0.02))
        .collect();
    let labels = vec![1u8; image.len()];
    let s = split_detail(&image, &labels, w, h, &params(DetailFilter::Fft, sigma)).expect("fft");
    for y in 12..h - 12 {
        for x in 12..w - 12 {
            let i = (y * w + x) as usize;
            assert!(
                s.detail[i].abs().max_element() < 1e-4,
                "({x}, {y}): {}",
                s.detail[i]
            );
        }
    }
}

#[test]
fn fast_len_has_small_factors_only() {
    assert_eq!(fft::fast_len(1), 1);
    assert_eq!(fft::fast_len(7), 8);
    assert_eq!(fft::fast_len(1031), 1080);
    assert_eq!(fft::fast_len(1024), 1024);
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(24))]

    #[test]
    fn detail_of_a_constant_is_zero(
        c in prop::array::uniform3(-4.0f32..4.0),
        sigma in 0.3f32..12.0,
        seed in any::<u64>(),
        w in 1usize..40,
        h in 1usize..40,
    ) {
        let mut rng = Rng::new(seed);
        let labels = blobby_labels(&mut rng, w, h, 3);
        let c = Vec3::from_array(c);
        for filter in FILTERS {
            // The masked filters see labelled texels only: the rest may be
            // anything. The FFT filter sees everything, so it gets c everywhere.
            let image: Vec<Vec3> = labels
                .iter()
                .map(|&l| if l == 0 && filter != DetailFilter::Fft { Vec3::splat(99.0) } else { c })
                .collect();
            let s = split_detail(&image, &labels, w as u32, h as u32, &params(filter, sigma))
                .expect("split");
            for d in &s.detail {
                prop_assert!(d.abs().max_element() < 1e-4 * (1.0 + c.abs().max_element()),
                    "{filter:?}: {d}");
            }
        }
    }

    #[test]
    fn finite_in_finite_out_and_base_plus_detail_is_the_image(
        seed in any::<u64>(),
        scale in prop::sample::select(vec![1e-3f32, 1.0, 1e4]),
        sigma in 0.2f32..20.0,
        w in 1usize..36,
        h in 1usize..36,
    ) {
        let mut rng = Rng::new(seed);
        let labels = blobby_labels(&mut rng, w, h, 4);
        let image: Vec<Vec3> = (0..w * h)
            .map(|_| Vec3::new(rng.gauss(), rng.gauss(), rng.gauss()) * scale)
            .collect();
        for filter in FILTERS {
            let s = split_detail(&image, &labels, w as u32, h as u32, &params(filter, sigma))
                .expect("split");
            for i in 0..w * h {
                prop_assert!(s.base[i].is_finite() && s.detail[i].is_finite());
                if labels[i] == 0 {
                    prop_assert_eq!(s.base[i], Vec3::ZERO);
                    prop_assert_eq!(s.detail[i], Vec3::ZERO);
                } else {
                    let e = (s.base[i] + s.detail[i] - image[i]).abs().max_element();
                    prop_assert!(e <= 1e-6 * scale.max(image[i].abs().max_element()) * 4.0,
                        "{filter:?} texel {i}: {e}");
                }
            }
            if filter != DetailFilter::Fft {
                // A weighted mean of the material's texels: within their range.
                let (lo, hi) = image.iter().zip(&labels).filter(|(_, l)| **l != 0)
                    .fold((Vec3::INFINITY, Vec3::NEG_INFINITY), |(a, b), (&v, _)| (a.min(v), b.max(v)));
                for i in (0..w * h).filter(|&i| labels[i] != 0) {
                    // Deriche's kernel dips below zero by 1.4·10⁻⁴ of its peak far out.
                    let slack = (hi - lo) * 0.01 + Vec3::splat(1e-6 * scale);
                    prop_assert!(s.base[i].cmpge(lo - slack).all() && s.base[i].cmple(hi + slack).all(),
                        "{filter:?} texel {i}: {} outside {lo}..{hi}", s.base[i]);
                }
            }
        }
    }

    #[test]
    fn huge_and_tiny_sigma_stay_finite(sigma in prop::sample::select(vec![1e-6f32, 0.01, 1e3, 1e8])) {
        let mut rng = Rng::new(3);
        let (w, h) = (17usize, 9usize);
        let labels = blobby_labels(&mut rng, w, h, 2);
        let image = random_image(&mut rng, w * h);
        for filter in FILTERS {
            let s = split_detail(&image, &labels, w as u32, h as u32, &params(filter, sigma))
                .expect("split");
            prop_assert!(s.base.iter().chain(&s.detail).all(|v| v.is_finite()), "{filter:?}");
        }
    }
}
