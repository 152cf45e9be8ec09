//! Embedded player for exported free-viewpoint video packages: the GPU
//! passes it draws with, on wgpu, at sizes and limits a phone can hold
//! (`wgpu::Limits::downlevel_webgl2_defaults()`).
//!
//! - [`relight`]: Eq. 2 in texture space (`shaders/relight.wgsl`), the GPU
//!   twin of `fvv_core::relight::relight_texels`: a [`RelightPass`] keeps
//!   the surface, labels, detail map, materials, lights and shadow maps on
//!   the GPU and draws the relit UV texture a renderer samples.
//!
//! - [`layered`]: Eq. 1 per fragment (`shaders/layered.wgsl`), the GPU
//!   twin of `fvv_core::render::render_view`: a [`LayeredPass`] draws the
//!   proxy into a viewer, blending the k nearest capture cameras from the
//!   λ layers with the camera map read from their alpha.
//!
//! Rule: the player depends on `fvv-core` (its data types and CPU
//! references), the package format and the shaders, never on the editor
//! (`fvv-app`) or on egui. Playback lands with the package export.

mod half;
pub mod layered;
pub mod relight;

pub use layered::{LAYERED_TARGET_FORMAT, LayeredPass, LayeredPassError};
pub use relight::{RelightPass, RelightPassError, RelitTarget};
