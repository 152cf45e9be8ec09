//! The writer side of package export: block-compression encoders for the
//! layer textures (BC7, ETC2, ASTC 4x4/6x6/8x8 through `ctt`), their
//! decoders so the export can measure what it ships, mip chains in linear
//! light, and the two ways of carrying a layer's camera map.
//!
//! Rule: this crate depends on `fvv-core` (the sequence it exports),
//! `fvv-package` (formats, KTX2, the camera-map codec) and the encoder
//! crates, never on `fvv-app`, egui or wgpu, and the player never depends
//! on it.
//!
//! - [`encode`]: [`encode_rgba`] turns RGBA8 texels into the level payloads
//!   the package's KTX2 writer takes ([`EncodedTexture::to_ktx2`]).
//! - [`decode`]: [`decode_level`] turns a level back into RGBA8.
//! - [`mips`]: box-filtered mip chains in linear light, optionally weighted
//!   by coverage so the gutter does not bleed into chart texels.
//! - [`camera`]: the camera map as spaced alpha levels (decoded to the
//!   nearest) beside the lossless map of `fvv_package::codec::camera_map`,
//!   and the rate of texels that name the wrong camera.
//! - [`metrics`]: PSNR over a mask.
//! - [`layered`]: [`export_layered`] writes a sequence as a layered package.
//! - [`both`]: [`export_both`] writes one package of both modes.
//! - [`relit`]: [`export_relit`] writes a sequence as a relit package
//!   (material and detail maps, the estimated materials).
//! - [`readback`]: [`LayeredReadback`] reads one back onto its capture as
//!   the CPU renderer's layer stacks (what `fvv eval --package` scores).

pub mod both;
pub mod camera;
pub mod decode;
pub mod encode;
mod error;
pub mod layered;
pub mod metrics;
pub mod mips;
pub mod readback;
pub mod relit;

pub use both::export_both;
pub use decode::decode_level;
pub use encode::{Effort, EncodeParams, EncodedTexture, encode_level, encode_rgba};
pub use error::ExportError;
pub use layered::{ExportReport, LayeredParams, export_layered};
pub use readback::LayeredReadback;
pub use relit::{RelitParams, export_relit};
