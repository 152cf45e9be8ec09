//! Chunk codecs: pure functions between plain values and chunk bytes.
//!
//! Every chunk is little-endian. Geometry chunks carry no header of their
//! own (predicted positions: a predictor byte): their counts come from the
//! manifest ([`crate::manifest::Geometry`]), and each decoder checks the
//! byte length against them before reading.
//! Camera maps carry their size in a 16-byte header.
//!
//! - [`mesh`]: topology and UVs, shared by every frame; and (format
//!   version 2) each vertex's welded source vertex.
//! - [`positions`]: the quantisation, u16 per axis in the sequence's box
//!   (at most half a step of error per axis), and version 1's per-frame
//!   positions chunk.
//! - [`predicted`]: version 2's per-frame positions of the welded mesh,
//!   predicted from earlier frames and deflated; lossless on the
//!   quantised values.
//! - [`normals`]: version 1's per-frame normals, octahedral in 2 × i16 (at
//!   most [`normals::MAX_ANGLE_ERROR_DEG`] of error), and the area-weighted
//!   normals version 2's reader derives.
//! - [`camera_map`]: a layer's camera index per texel, deflated, lossless.

pub mod camera_map;
pub mod mesh;
pub mod normals;
pub mod positions;
pub mod predicted;

use crate::PackageError;

/// Checks `bytes.len()` against `expected` for the named codec.
fn check_len(what: &'static str, bytes: &[u8], expected: u64) -> Result<(), PackageError> {
    if bytes.len() as u64 == expected {
        Ok(())
    } else {
        Err(PackageError::CodecLength {
            what,
            len: bytes.len(),
            expected,
        })
    }
}

/// Converts a slice length to the format's u32 counts.
fn count_u32(what: &'static str, n: usize) -> Result<u32, PackageError> {
    u32::try_from(n).map_err(|_| PackageError::TooMany {
        what,
        count: n as u64,
        max: u64::from(u32::MAX),
    })
}
