//! Embedded player for exported free-viewpoint video packages: the GPU
//! passes it draws with, on wgpu, at sizes and limits a phone can hold
//! (`wgpu::Limits::downlevel_webgl2_defaults()`).
//!
//! - [`relight`]: Eq. 2 in texture space (`shaders/relight.wgsl`), the GPU
//!   twin of `fvv_core::relight::relight_texels`: a [`RelightPass`] keeps
//!   the surface, labels, detail map, materials, lights and shadow maps on
//!   the GPU and draws the relit UV texture a renderer samples.
//!
//! - [`layered`]: the layered view per fragment (`shaders/layered.wgsl`),
//!   the GPU twin of `fvv_core::render::render_view`: a [`LayeredPass`]
//!   draws the proxy into a viewer, blending capture cameras from the λ
//!   layers and their camera maps by Eq. 1, unstructured-lumigraph or
//!   natural-neighbour weights (`fvv_core::blend::BlendRule`).
//!
//! - [`player`]: a [`Player`] plays a layered package: a [`stream`]
//!   loading frames ahead on a thread into a small ring, uploaded in the
//!   colour format the device samples ([`formats`]: the package's own
//!   block-compressed format, or RGBA8 decoded in software), drawn by the
//!   [`LayeredPass`] for any camera pose. A [`RelitPlayer`] plays a relit
//!   package: the loader prepares each frame's surface and shadow maps, the
//!   [`RelightPass`] relights the atlas and the layered pass textures the
//!   mesh with it.
//!
//! Rule: the player depends on `fvv-core` (its data types and CPU
//! references), the package reader (`fvv-package`) and the shaders, never
//! on the editor (`fvv-app`), the exporter (`fvv-export`) or egui.

pub mod backdrop;
pub mod formats;
mod half;
pub mod layered;
pub mod player;
pub mod relight;
pub mod relit_player;
pub mod stream;

pub use layered::{IndexedMesh, LAYERED_TARGET_FORMAT, LayerData, LayeredPass, LayeredPassError};
pub use player::{Player, PlayerError, ShowStats};
pub use relight::{RelightPass, RelightPassError, RelitTarget};
pub use relit_player::RelitPlayer;
pub use stream::{FrameStream, StreamError, StreamParams};
