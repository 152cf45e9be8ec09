//! Detail maps: the high-pass part `k_D` of a material's colour, per texel
//! (the paper's §4.1 "detail mapping": the top layer high-pass filtered per
//! channel, added to the relit materials).
//!
//! The default filters each material on its own texels only
//! (mask-normalised: `base = G*(I·M) / G*(M)` with `M` the material's mask),
//! so no material's colour bleeds into its neighbour's and nothing halos at
//! material boundaries; `detail = I − base`. Three filters share the one
//! entry point [`split_detail`]:
//!
//! - [`DetailFilter::MaskedGaussian`] (default, `recursive.rs`): Deriche's
//!   recursive Gaussian, whose cost does not depend on σ;
//! - [`DetailFilter::MaskedGaussianDirect`] (`direct.rs`): direct separable
//!   convolution truncated at 3σ, the reference the fast one is tested
//!   against;
//! - [`DetailFilter::Fft`] (`fft.rs`): the paper's frequency-domain
//!   high-pass over the whole image, materials mixed, kept to show the
//!   halos the masked filters avoid.
//!
//! Around the UV charts, [`SeamFill`] (`seam.rs`) continues the surface
//! across seams into the gutter before the split, so a chart edge that is a
//! seam is not a boundary for the filter; [`detail_mips`] (`mips.rs`) builds
//! the coverage-weighted mip chain the player samples the detail map with.
//!
//! Rule: this module depends on `glam`, `rayon`, `rustfft` and the crate's
//! `mesh` and `raster` only.

use glam::Vec3;
use thiserror::Error;

mod direct;
mod fft;
mod mips;
mod recursive;
mod seam;

pub use mips::{MipLevel, detail_mips};
pub use seam::{SeamFill, SeamFillParams};

/// Which low-pass filter splits base from detail.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
pub enum DetailFilter {
    /// Mask-normalised Gaussian per material by Deriche's fourth-order
    /// recursive filter (causal plus anti-causal, in parallel form). Chosen
    /// over Young–van Vliet and box cascades because its kernel is within
    /// 6·10⁻⁴ (L1, normalised) of the sampled Gaussian at every σ from 0.5
    /// to 32, so it matches σ exactly and is as accurate as the 3σ direct
    /// convolution; and because its parallel form starts each half from
    /// rest at the material's bounding box, which is exact for the zero
    /// extension the mask normalisation implies (no margin, no boundary
    /// initialisation). Cost per texel does not grow with σ.
    #[default]
    MaskedGaussian,
    /// Mask-normalised Gaussian per material by direct convolution,
    /// truncated at 3σ: the reference the fast filters are checked against.
    /// Its cost grows linearly with σ.
    MaskedGaussianDirect,
    /// The paper's frequency-domain high-pass over the whole image, not per
    /// material: the image (zero outside it) times the Gaussian transfer
    /// function `exp(−2π²σ²|f|²)` (f in cycles per texel), the continuous
    /// spectrum of the same σ as the masked filters. Materials and whatever
    /// lies outside the charts mix near every boundary, which is the point
    /// of keeping it: it shows the halos the masked filters do not have.
    /// Callers that want the paper's version fill the gutter first
    /// ([`SeamFill`]).
    Fft,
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
    /// An input differs from `width × height`.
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

/// Checks that every `(what, len)` is `width × height` texels.
fn check_sizes(
    width: u32,
    height: u32,
    inputs: &[(&'static str, usize)],
) -> Result<(), DetailError> {
    let want = width as usize * height as usize;
    for &(what, got) in inputs {
        if got != want {
            return Err(DetailError::Size { what, got, want });
        }
    }
    Ok(())
}

/// Splits `image` (linear RGB, row-major `width × height`) into base and
/// detail: texels with the same non-zero label are one material; label 0
/// (no surface) is left zero in both. The masked filters low-pass each
/// material on its own texels; [`DetailFilter::Fft`] low-passes the whole
/// image at once.
pub fn split_detail(
    image: &[Vec3],
    labels: &[u8],
    width: u32,
    height: u32,
    params: &DetailParams,
) -> Result<DetailSplit, DetailError> {
    check_sizes(
        width,
        height,
        &[("image", image.len()), ("label map", labels.len())],
    )?;
    if !(params.sigma.is_finite() && params.sigma > 0.0) {
        return Err(DetailError::BadSigma(params.sigma));
    }
    let (w, h) = (width as usize, height as usize);
    let base = match params.filter {
        DetailFilter::MaskedGaussian => {
            recursive::masked_gaussian(image, labels, w, h, params.sigma)
        }
        DetailFilter::MaskedGaussianDirect => {
            direct::masked_gaussian_direct(image, labels, w, h, params.sigma, direct::TRUNCATION).0
        }
        DetailFilter::Fft => fft::gaussian_lowpass(image, labels, w, h, params.sigma),
    };
    let detail = image
        .iter()
        .zip(&base)
        .zip(labels)
        .map(|((&i, &b), &l)| if l == 0 { Vec3::ZERO } else { i - b })
        .collect();
    Ok(DetailSplit { base, detail })
}

/// Per label, the bounding box of its texels as `[x0, y0, x1, y1)`.
fn label_boxes(labels: &[u8], w: usize) -> Vec<(u8, [usize; 4])> {
    let mut boxes = [[usize::MAX, usize::MAX, 0, 0]; 256];
    for (y, row) in labels.chunks(w.max(1)).enumerate() {
        for (x, &l) in row.iter().enumerate() {
            let b = &mut boxes[l as usize];
            b[0] = b[0].min(x);
            b[1] = b[1].min(y);
            b[2] = b[2].max(x + 1);
            b[3] = b[3].max(y + 1);
        }
    }
    (1..=255u8)
        .filter(|&m| boxes[m as usize][0] != usize::MAX)
        .map(|m| (m, boxes[m as usize]))
        .collect()
}

#[cfg(test)]
mod tests;
