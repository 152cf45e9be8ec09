//! The paper's frequency-domain low-pass (its §4.2), for comparison: the
//! whole image at once, materials mixed, times a Gaussian transfer
//! function.
//!
//! The transfer function is the continuous spectrum `exp(−2π²σ²|f|²)` of a
//! Gaussian of σ texels, sampled at the DFT's frequencies. The image is
//! extended past its right and bottom borders to a length with only the
//! factors 2, 3 and 5 and at least ⌈4σ⌉ texels of padding on each side of
//! the period: the half next to each border mirrors that border, so the
//! circular convolution neither wraps the opposite border in (the seam in
//! the middle of the padding is ≥ 4σ away, < 3·10⁻⁵ of the kernel's mass)
//! nor sees a dark frame, and a constant stays constant. Inside the image
//! every texel counts, labelled or not: what lies outside the charts (zero,
//! or a gutter fill) mixes into the charts' edges, as in the paper. Red and
//! green travel as one complex signal (the kernel is real and even, so they
//! do not mix), blue as another.

use std::sync::Arc;

use glam::Vec3;
use rayon::prelude::*;
use rustfft::num_complex::Complex32;
use rustfft::{Fft, FftPlanner};

/// The smallest length ≥ `n` whose only prime factors are 2, 3 and 5.
pub(super) fn fast_len(n: usize) -> usize {
    let mut m = n.max(1);
    loop {
        let mut r = m;
        for p in [2, 3, 5] {
            while r.is_multiple_of(p) {
                r /= p;
            }
        }
        if r == 1 {
            return m;
        }
        m += 1;
    }
}

/// `exp(−2π²σ²f²)` at the `len` frequencies of a DFT (f = k/len, with the
/// upper half negative).
fn transfer(len: usize, sigma: f32) -> Vec<f32> {
    let s2 = 2.0 * std::f64::consts::PI.powi(2) * f64::from(sigma).powi(2);
    (0..len)
        .map(|k| {
            let k = if k <= len / 2 {
                k as f64
            } else {
                k as f64 - len as f64
            };
            let f = k / len as f64;
            (-s2 * f * f).exp() as f32
        })
        .collect()
}

/// For each of `len` positions of the extended signal, the position of the
/// `n` real ones it copies: itself, then the mirror image of the last
/// border for the first half of the padding and of the first border for
/// the second half.
fn mirror(n: usize, len: usize) -> Vec<usize> {
    let pad = len - n;
    (0..len)
        .map(|p| {
            if p < n {
                p
            } else if p - n < pad.div_ceil(2) {
                n.saturating_sub(p - n + 1)
            } else {
                (len - 1 - p).min(n - 1)
            }
        })
        .collect()
}

/// Transforms each of the first `rows` rows of `buf` (rows of `len`).
fn fft_rows(buf: &mut [Complex32], len: usize, rows: usize, fft: &Arc<dyn Fft<f32>>) {
    let scratch = fft.get_inplace_scratch_len();
    buf[..rows * len].par_chunks_mut(len).for_each_init(
        || vec![Complex32::default(); scratch],
        |s, row| fft.process_with_scratch(row, s),
    );
}

/// The transpose of the first `rows` rows of `src` (rows of `cols`) into
/// `dst` (rows of `rows`), in 32-row tiles so reads stay in cache.
fn transpose(src: &[Complex32], cols: usize, rows: usize, dst: &mut [Complex32]) {
    dst[..cols * rows]
        .par_chunks_mut(rows * 8)
        .enumerate()
        .for_each(|(b, out)| {
            let c0 = b * 8;
            let nc = out.len() / rows;
            for r0 in (0..rows).step_by(32) {
                for r in r0..(r0 + 32).min(rows) {
                    let line = &src[r * cols + c0..r * cols + c0 + nc];
                    for (c, &v) in line.iter().enumerate() {
                        out[c * rows + r] = v;
                    }
                }
            }
        });
}

/// The Gaussian low-pass of `image` over the whole map, kept at labelled
/// texels (zero elsewhere).
pub(super) fn gaussian_lowpass(
    image: &[Vec3],
    labels: &[u8],
    w: usize,
    h: usize,
    sigma: f32,
) -> Vec<Vec3> {
    if w == 0 || h == 0 {
        return Vec::new();
    }
    let pad = |n: usize| ((4.0 * sigma).ceil() as usize).clamp(1, n);
    let (lx, ly) = (fast_len(w + 2 * pad(w)), fast_len(h + 2 * pad(h)));
    let (mx, my) = (mirror(w, lx), mirror(h, ly));
    let mut planner = FftPlanner::<f32>::new();
    let (fx, ix) = (planner.plan_fft_forward(lx), planner.plan_fft_inverse(lx));
    let (fy, iy) = (planner.plan_fft_forward(ly), planner.plan_fft_inverse(ly));
    let (hx, hy) = (transfer(lx, sigma), transfer(ly, sigma));
    let scale = 1.0 / (lx * ly) as f32;
    let mut out = vec![Vec3::ZERO; w * h];
    let mut a = vec![Complex32::default(); lx * ly];
    let mut t = vec![Complex32::default(); lx * ly];
    // Pass 0 carries red + i·green, pass 1 blue.
    for pass in 0..2 {
        a.par_chunks_mut(lx).enumerate().for_each(|(y, row)| {
            let src = &image[my[y] * w..(my[y] + 1) * w];
            for (d, &x) in row.iter_mut().zip(&mx) {
                let c = src[x];
                *d = if pass == 0 {
                    Complex32::new(c.x, c.y)
                } else {
                    Complex32::new(c.z, 0.0)
                };
            }
        });
        fft_rows(&mut a, lx, ly, &fx);
        transpose(&a, lx, ly, &mut t);
        fft_rows(&mut t, ly, lx, &fy);
        t.par_chunks_mut(ly).enumerate().for_each(|(kx, col)| {
            for (v, &g) in col.iter_mut().zip(&hy) {
                *v *= g * hx[kx] * scale;
            }
        });
        fft_rows(&mut t, ly, lx, &iy);
        transpose(&t, ly, lx, &mut a);
        fft_rows(&mut a, lx, h, &ix);
        out.par_chunks_mut(w.max(1))
            .zip(a.par_chunks(lx))
            .for_each(|(dst, src)| {
                for (d, c) in dst.iter_mut().zip(src) {
                    if pass == 0 {
                        d.x = c.re;
                        d.y = c.im;
                    } else {
                        d.z = c.re;
                    }
                }
            });
    }
    for (o, &l) in out.iter_mut().zip(labels) {
        if l == 0 {
            *o = Vec3::ZERO;
        }
    }
    out
}
