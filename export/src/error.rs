//! The crate's error type.

use fvv_package::{PackageError, TextureFormat};
use thiserror::Error;

/// Why an image could not be encoded, decoded or measured.
#[derive(Debug, Error)]
pub enum ExportError {
    /// No encoder (or decoder) of this crate handles the format.
    #[error("{0:?} is not a colour format this exporter encodes")]
    UnsupportedFormat(TextureFormat),
    /// A texture side is 0 or above the package limit.
    #[error("texture size {width}x{height} is outside 1..={max} per side")]
    Size {
        /// Width asked for.
        width: u32,
        /// Height asked for.
        height: u32,
        /// [`fvv_package::MAX_TEXTURE_SIZE`].
        max: u32,
    },
    /// A buffer does not have the length its size and format need.
    #[error("{what} is {len} bytes, {expected} expected")]
    Length {
        /// Which buffer.
        what: &'static str,
        /// Bytes given.
        len: usize,
        /// Bytes expected.
        expected: u64,
    },
    /// The encoder library failed.
    #[error("encoder failed: {0}")]
    Encoder(String),
    /// The decoder library failed.
    #[error("decoder failed: {0}")]
    Decoder(String),
    /// A camera index does not fit the camera count.
    #[error("camera index {index} at texel {texel} is above the camera count {cameras}")]
    CameraIndex {
        /// Texel, row-major.
        texel: usize,
        /// The index found.
        index: u8,
        /// Cameras (indices run 0 = none ..= cameras).
        cameras: u8,
    },
    /// The capture to export cannot be read or does not fit a package.
    #[error("{0}")]
    Input(String),
    /// The package crate refused something (KTX2 writing, camera maps).
    #[error(transparent)]
    Package(#[from] PackageError),
}

/// Checks a texture size against the package's limits.
pub(crate) fn check_size(width: u32, height: u32) -> Result<(), ExportError> {
    let max = fvv_package::MAX_TEXTURE_SIZE;
    if width == 0 || height == 0 || width > max || height > max {
        return Err(ExportError::Size { width, height, max });
    }
    Ok(())
}

/// Checks that `len` bytes are `expected`.
pub(crate) fn check_len(what: &'static str, len: usize, expected: u64) -> Result<(), ExportError> {
    if len as u64 == expected {
        Ok(())
    } else {
        Err(ExportError::Length {
            what,
            len,
            expected,
        })
    }
}
