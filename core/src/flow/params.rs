//! Parameters of the flow and its error type: the speed/quality presets
//! after OpenCV's DIS ([`Preset`]), every knob of the method documented in
//! [`FlowParams`], and the range checks run before any work, so that a bad
//! parameter is a typed [`FlowError`] instead of a panic or a silent clamp
//! deep inside the pyramid.

use thiserror::Error;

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

/// Parameters of [`dis_flow`](super::dis_flow) and
/// [`flow_with_confidence`](super::flow_with_confidence).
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
    /// [`flow_with_confidence`](super::flow_with_confidence) gives
    /// confidence exp(-1/2) ≈ 0.61 (an error of 2·`fb_sigma` gives
    /// exp(-2) ≈ 0.14). Must be positive.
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

    pub(super) fn validate(&self) -> Result<(), FlowError> {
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

/// Deepest pyramid level accepted; 2^24 texels is far beyond any texture.
pub(super) const MAX_SCALE: u32 = 24;
/// Largest `patch_size` (sizes the per-row scratch buffer of the patch search).
pub(super) const MAX_PATCH: usize = 64;

#[cfg(test)]
mod tests {
    use super::*;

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
}
