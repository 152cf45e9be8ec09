//! Detail maps: the high-pass part `k_D` of a material's colour, per texel.
//!
//! Each material is low-passed on its own texels only (mask-normalised:
//! `base = G*(I·M) / G*(M)`), so no material's colour bleeds into its
//! neighbour's and nothing rings at boundaries; `detail = I − base`.

use glam::Vec3;
use thiserror::Error;

/// Which low-pass filter splits base from detail.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
pub enum DetailFilter {
    /// Mask-normalised Gaussian per material by direct convolution,
    /// truncated at 3σ: the reference the fast filters are checked against.
    #[default]
    MaskedGaussianDirect,
}

/// Parameters of [`split_detail`].
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct DetailParams {
    /// The filter.
    pub filter: DetailFilter,
    /// Standard deviation σ of the low-pass, in texels of the filtered map:
    /// structure finer than about 2σ is detail.
    pub sigma: f32,
}

impl Default for DetailParams {
    fn default() -> Self {
        Self {
            filter: DetailFilter::default(),
            sigma: 8.0,
        }
    }
}

/// A map split into its low-pass base and its detail (`image = base + detail`
/// on labelled texels; zero elsewhere).
#[derive(Debug, Clone, PartialEq)]
pub struct DetailSplit {
    /// Low-pass colour per texel.
    pub base: Vec<Vec3>,
    /// `image − base` per texel.
    pub detail: Vec<Vec3>,
}

/// Why a detail map could not be computed.
#[derive(Debug, Error, PartialEq)]
pub enum DetailError {
    /// Image and labels differ from `width × height`.
    #[error("{what} has {got} texels, the map {want}")]
    Size {
        /// Which input.
        what: &'static str,
        /// Its length.
        got: usize,
        /// width × height.
        want: usize,
    },
    /// σ must be finite and positive.
    #[error("cutoff σ {0} must be finite and positive")]
    BadSigma(f32),
}

/// Splits `image` (linear RGB, row-major `width × height`) into base and
/// detail per material: texels with the same non-zero label are filtered
/// together; label 0 is left zero.
pub fn split_detail(
    image: &[Vec3],
    labels: &[u8],
    width: u32,
    height: u32,
    params: &DetailParams,
) -> Result<DetailSplit, DetailError> {
    let want = width as usize * height as usize;
    for (what, got) in [("image", image.len()), ("label map", labels.len())] {
        if got != want {
            return Err(DetailError::Size { what, got, want });
        }
    }
    if !(params.sigma.is_finite() && params.sigma > 0.0) {
        return Err(DetailError::BadSigma(params.sigma));
    }
    let base = masked_gaussian_direct(image, labels, width as usize, height as usize, params.sigma);
    let detail = image
        .iter()
        .zip(&base)
        .zip(labels)
        .map(|((&i, &b), &l)| if l == 0 { Vec3::ZERO } else { i - b })
        .collect();
    Ok(DetailSplit { base, detail })
}

/// Mask-normalised Gaussian of each material by direct separable
/// convolution (radius ⌈3σ⌉).
fn masked_gaussian_direct(
    image: &[Vec3],
    labels: &[u8],
    w: usize,
    h: usize,
    sigma: f32,
) -> Vec<Vec3> {
    use rayon::prelude::*;
    let r = (3.0 * sigma).ceil() as i64;
    let kernel: Vec<f32> = (-r..=r)
        .map(|d| (-(d * d) as f32 / (2.0 * sigma * sigma)).exp())
        .collect();
    let mut present = [false; 256];
    for &l in labels {
        present[l as usize] = true;
    }
    let mut base = vec![Vec3::ZERO; w * h];
    for m in (1..256).filter(|&m| present[m]) {
        let m = m as u8;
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
        let col: Vec<Vec3> = (0..w * h)
            .into_par_iter()
            .map(|i| {
                if labels[i] != m {
                    return Vec3::ZERO;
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
                if acc.1 > 0.0 { acc.0 / acc.1 } else { image[i] }
            })
            .collect();
        for (i, c) in col.into_iter().enumerate() {
            if labels[i] == m {
                base[i] = c;
            }
        }
    }
    base
}
