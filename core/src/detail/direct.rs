//! The reference low-pass: a mask-normalised Gaussian per material by direct
//! separable convolution. Slow (its cost grows with σ) but obviously right;
//! the fast filters are tested against it.

use glam::Vec3;
use rayon::prelude::*;

/// Kernel radius of [`crate::detail::DetailFilter::MaskedGaussianDirect`],
/// in σ: the Gaussian is cut at ⌈3σ⌉, leaving out up to 0.27% of its mass
/// per axis.
pub(super) const TRUNCATION: f32 = 3.0;

/// Mask-normalised Gaussian of each material (radius ⌈`truncation`·σ⌉):
/// per texel the base colour and the share of the (truncated) kernel's
/// mass that fell on the texel's own material (`G*M / ΣG`, 0 off the
/// surface), which bounds how far another filter's weights can move it.
pub(super) fn masked_gaussian_direct(
    image: &[Vec3],
    labels: &[u8],
    w: usize,
    h: usize,
    sigma: f32,
    truncation: f32,
) -> (Vec<Vec3>, Vec<f32>) {
    // Beyond the map's size a wider kernel changes nothing but its cost.
    let r = ((truncation * sigma).ceil() as i64).min(w.max(h) as i64);
    let kernel: Vec<f32> = (-r..=r)
        .map(|d| (-(d * d) as f32 / (2.0 * sigma * sigma)).exp())
        .collect();
    let mass: f32 = kernel.iter().sum::<f32>().powi(2);
    let mut base = vec![Vec3::ZERO; w * h];
    let mut share = vec![0.0f32; w * h];
    for (m, _) in super::label_boxes(labels, w) {
        // Horizontal pass: (Σ w·I·M, Σ w·M) per texel.
        let mut tmp = vec![(Vec3::ZERO, 0.0f32); w * h];
        tmp.par_chunks_mut(w).enumerate().for_each(|(y, row)| {
            for (x, out) in row.iter_mut().enumerate() {
                let mut acc = (Vec3::ZERO, 0.0);
                for (k, &kw) in kernel.iter().enumerate() {
                    let xx = x as i64 + k as i64 - r;
                    if xx < 0 || xx >= w as i64 {
                        continue;
                    }
                    let i = y * w + xx as usize;
                    if labels[i] == m {
                        acc.0 += image[i] * kw;
                        acc.1 += kw;
                    }
                }
                *out = acc;
            }
        });
        let col: Vec<(Vec3, f32)> = (0..w * h)
            .into_par_iter()
            .map(|i| {
                if labels[i] != m {
                    return (Vec3::ZERO, 0.0);
                }
                let (x, y) = (i % w, i / w);
                let mut acc = (Vec3::ZERO, 0.0);
                for (k, &kw) in kernel.iter().enumerate() {
                    let yy = y as i64 + k as i64 - r;
                    if yy < 0 || yy >= h as i64 {
                        continue;
                    }
                    let t = tmp[yy as usize * w + x];
                    acc.0 += t.0 * kw;
                    acc.1 += t.1 * kw;
                }
                let b = if acc.1 > 0.0 { acc.0 / acc.1 } else { image[i] };
                (b, acc.1 / mass)
            })
            .collect();
        for (i, (b, s)) in col.into_iter().enumerate() {
            if labels[i] == m {
                base[i] = b;
                share[i] = s;
            }
        }
    }
    (base, share)
}
