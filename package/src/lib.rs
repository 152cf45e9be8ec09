//! The fvv package: one file that holds an exported free-viewpoint video
//! sequence for the player — mesh, per-frame geometry, textures (KTX2) and
//! a JSON manifest — with the writer the exporter uses and the reader the
//! player uses.
//!
//! Rule: this crate depends only on small crates (serde, serde_json,
//! thiserror, glam, crc32fast) and never on `fvv-core`, egui, wgpu or image,
//! so the player can read packages without the editor's dependencies.
//!
//! - [`container`]: the file layout, [`PackageWriter`] / [`PackageFile`]
//!   (atomic: `<path>.partial`, renamed when complete) and [`Package`], the
//!   reader that validates header, footer and manifest before reading any
//!   chunk and checks each chunk's CRC-32 as it reads it.
//! - [`manifest`]: what the package holds, field by field, and its checks.
//! - [`codec`]: mesh, quantised and predicted positions, normals, camera
//!   maps.
//! - [`ktx2`] and [`format`]: KTX 2.0 textures and the GPU formats they hold.
//!
//! The format is described byte by byte in `docs/PACKAGE.md`.

pub mod codec;
pub mod container;
mod error;
pub mod format;
pub mod ktx2;
pub mod manifest;

pub use container::{Package, PackageFile, PackageWriter, Texture, VerifyReport, crc32};
pub use error::PackageError;
pub use format::TextureFormat;
pub use manifest::{ChunkEntry, ChunkKind, Manifest};

/// The package format version this crate writes and the newest it reads.
pub const FORMAT_VERSION: u32 = 2;

/// Largest texture side a package may hold: the 2D texture limit of
/// GLES 3.0 / WebGL 2 devices (`wgpu::Limits::downlevel_webgl2_defaults()`).
pub const MAX_TEXTURE_SIZE: u32 = 2048;
