//! Lossless camera maps: which capture camera each texel of a layer came
//! from, one byte per texel (`0` = no camera, `i + 1` = `cameras[i]`),
//! deflated.
//!
//! Block compression of an index channel can change an index, and a texel
//! that names the wrong camera blends the wrong view; so camera maps do not
//! go through a texture codec. They are piecewise constant (one value per
//! visibility region), which deflate shrinks to a few percent.
//!
//! Layout (little-endian), [`HEADER_BYTES`] then the deflate stream:
//!
//! | bytes | type | value |
//! |---|---|---|
//! | 0..4 | `[u8; 4]` | magic `FVCM` |
//! | 4 | u8 | codec version, `1` |
//! | 5 | u8 | row filter: `0` none, `1` XOR with the row above |
//! | 6..8 | u16 | reserved, `0` |
//! | 8..12 | u32 | width, `1..=MAX_TEXTURE_SIZE` |
//! | 12..16 | u32 | height, `1..=MAX_TEXTURE_SIZE` |
//! | 16.. | | raw deflate (RFC 1951) of the filtered `width × height` bytes, rows top to bottom |
//!
//! The decoder never inflates more than `width × height` bytes, so a hostile
//! stream cannot make it allocate more than the texture it claims to be
//! (at most 4 MiB).

use miniz_oxide::deflate::compress_to_vec;
use miniz_oxide::inflate::decompress_to_vec_with_limit;

use crate::{MAX_TEXTURE_SIZE, PackageError};

/// The first four bytes of a camera map chunk.
pub const MAGIC: [u8; 4] = *b"FVCM";
/// The codec version this crate writes and reads.
pub const VERSION: u8 = 1;
/// Bytes before the deflate stream.
pub const HEADER_BYTES: usize = 16;
/// Deflate level the encoder uses (miniz's 0..=10; 9 is zlib's best).
const LEVEL: u8 = 9;

/// How rows are transformed before deflate.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum RowFilter {
    /// Bytes as they are.
    None = 0,
    /// Each byte XOR the byte above it (the first row as it is): regions
    /// that continue downwards become runs of zeros.
    XorUp = 1,
}

/// A decoded index map: one byte per texel, rows top to bottom.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct IndexMap {
    /// Width in texels.
    pub width: u32,
    /// Height in texels.
    pub height: u32,
    /// `width × height` values.
    pub values: Vec<u8>,
}

fn bad(reason: impl Into<String>) -> PackageError {
    PackageError::CameraMap(reason.into())
}

fn check_size(width: u32, height: u32) -> Result<usize, PackageError> {
    if width == 0 || height == 0 || width > MAX_TEXTURE_SIZE || height > MAX_TEXTURE_SIZE {
        return Err(bad(format!(
            "size {width}x{height} is outside 1..={MAX_TEXTURE_SIZE} per side"
        )));
    }
    Ok(width as usize * height as usize)
}

fn xor_up(values: &[u8], width: usize) -> Vec<u8> {
    let mut out = values.to_vec();
    for i in (width..out.len()).rev() {
        out[i] ^= values[i - width];
    }
    out
}

fn unxor_up(values: &mut [u8], width: usize) {
    for i in width..values.len() {
        values[i] ^= values[i - width];
    }
}

/// Encodes a camera map with the given row filter. `values` holds
/// `width × height` bytes; each must be at most `max_index` (the camera
/// count: `0` is "no camera").
pub fn encode_camera_map_with(
    values: &[u8],
    width: u32,
    height: u32,
    max_index: u8,
    filter: RowFilter,
) -> Result<Vec<u8>, PackageError> {
    let n = check_size(width, height)?;
    if values.len() != n {
        return Err(bad(format!(
            "{} values for a {width}x{height} map ({n} expected)",
            values.len()
        )));
    }
    if let Some((i, &v)) = values.iter().enumerate().find(|&(_, &v)| v > max_index) {
        return Err(bad(format!(
            "texel {i} names camera {v}, above the camera count {max_index}"
        )));
    }
    let filtered;
    let body = match filter {
        RowFilter::None => values,
        RowFilter::XorUp => {
            filtered = xor_up(values, width as usize);
            &filtered
        }
    };
    let stream = compress_to_vec(body, LEVEL);
    let mut out = Vec::with_capacity(HEADER_BYTES + stream.len());
    out.extend_from_slice(&MAGIC);
    out.push(VERSION);
    out.push(filter as u8);
    out.extend_from_slice(&[0, 0]);
    out.extend_from_slice(&width.to_le_bytes());
    out.extend_from_slice(&height.to_le_bytes());
    out.extend_from_slice(&stream);
    Ok(out)
}

/// Encodes a camera map with whichever row filter gives fewer bytes.
pub fn encode_camera_map(
    values: &[u8],
    width: u32,
    height: u32,
    max_index: u8,
) -> Result<Vec<u8>, PackageError> {
    let plain = encode_camera_map_with(values, width, height, max_index, RowFilter::None)?;
    let xor = encode_camera_map_with(values, width, height, max_index, RowFilter::XorUp)?;
    Ok(if xor.len() < plain.len() { xor } else { plain })
}

fn u32_at(bytes: &[u8], at: usize) -> u32 {
    let mut b = [0u8; 4];
    b.copy_from_slice(&bytes[at..at + 4]);
    u32::from_le_bytes(b)
}

/// Decodes a camera map chunk, rejecting with [`PackageError::CameraMap`]:
/// a short header, a wrong magic, version, filter or reserved field, a size
/// outside the texture limits, a deflate stream that is damaged or inflates
/// to anything but `width × height` bytes, and any value above `max_index`.
pub fn decode_camera_map(bytes: &[u8], max_index: u8) -> Result<IndexMap, PackageError> {
    if bytes.len() < HEADER_BYTES {
        return Err(bad(format!(
            "{} bytes, shorter than the {HEADER_BYTES}-byte header",
            bytes.len()
        )));
    }
    if bytes[..4] != MAGIC {
        return Err(bad(format!("magic {:02x?} is not FVCM", &bytes[..4])));
    }
    if bytes[4] != VERSION {
        return Err(bad(format!("codec version {} is not {VERSION}", bytes[4])));
    }
    let filter = match bytes[5] {
        0 => RowFilter::None,
        1 => RowFilter::XorUp,
        f => return Err(bad(format!("row filter {f} is not 0 or 1"))),
    };
    if bytes[6..8] != [0, 0] {
        return Err(bad("reserved bytes 6..8 are not zero"));
    }
    let (width, height) = (u32_at(bytes, 8), u32_at(bytes, 12));
    let n = check_size(width, height)?;
    let mut values = decompress_to_vec_with_limit(&bytes[HEADER_BYTES..], n)
        .map_err(|e| bad(format!("deflate stream: {e}")))?;
    if values.len() != n {
        return Err(bad(format!(
            "deflate stream holds {} bytes, {n} expected for {width}x{height}",
            values.len()
        )));
    }
    if filter == RowFilter::XorUp {
        unxor_up(&mut values, width as usize);
    }
    if let Some((i, &v)) = values.iter().enumerate().find(|&(_, &v)| v > max_index) {
        return Err(bad(format!(
            "texel {i} names camera {v}, above the camera count {max_index}"
        )));
    }
    Ok(IndexMap {
        width,
        height,
        values,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// A map of axis-aligned rectangles of constant value over a background.
    fn blocks(width: u32, height: u32, rects: &[(u32, u32, u32, u32, u8)]) -> Vec<u8> {
        let mut v = vec![0u8; (width * height) as usize];
        for &(x0, y0, w, h, c) in rects {
            for y in y0..(y0 + h).min(height) {
                for x in x0..(x0 + w).min(width) {
                    v[(y * width + x) as usize] = c;
                }
            }
        }
        v
    }

    #[test]
    fn round_trip_is_exact_for_both_filters() {
        let v = blocks(
            37,
            21,
            &[(0, 0, 10, 21, 3), (8, 4, 20, 9, 7), (30, 0, 7, 5, 1)],
        );
        for filter in [RowFilter::None, RowFilter::XorUp] {
            let bytes = encode_camera_map_with(&v, 37, 21, 8, filter).expect("encodes");
            assert_eq!(bytes[5], filter as u8);
            let map = decode_camera_map(&bytes, 8).expect("decodes");
            assert_eq!((map.width, map.height), (37, 21));
            assert_eq!(map.values, v);
        }
    }

    #[test]
    fn piecewise_constant_maps_shrink() {
        let v = blocks(256, 256, &[(0, 0, 100, 256, 2), (60, 40, 150, 90, 5)]);
        let bytes = encode_camera_map(&v, 256, 256, 8).expect("encodes");
        // 64 KiB of texels in a few hundred bytes.
        assert!(bytes.len() < 1024, "{} bytes", bytes.len());
    }

    #[test]
    fn encoder_refuses_bad_input() {
        assert!(encode_camera_map(&[0; 5], 2, 2, 8).is_err());
        assert!(encode_camera_map(&[0, 9, 0, 0], 2, 2, 8).is_err());
        assert!(encode_camera_map(&[], 0, 0, 8).is_err());
        assert!(encode_camera_map(&[0; 4], 4097, 1, 8).is_err());
    }

    #[test]
    fn truncated_and_damaged_input_is_an_error() {
        let v = blocks(64, 48, &[(5, 5, 30, 30, 4), (20, 0, 44, 10, 2)]);
        let bytes = encode_camera_map(&v, 64, 48, 4).expect("encodes");
        for cut in 0..bytes.len() {
            assert!(
                decode_camera_map(&bytes[..cut], 4).is_err(),
                "a {cut}-byte prefix decoded"
            );
        }
        let mut wrong = bytes.clone();
        wrong[0] = b'X';
        assert!(decode_camera_map(&wrong, 4).is_err());
        let mut wrong = bytes.clone();
        wrong[4] = 2;
        assert!(decode_camera_map(&wrong, 4).is_err());
        let mut wrong = bytes.clone();
        wrong[5] = 7;
        assert!(decode_camera_map(&wrong, 4).is_err());
        // A size that does not match the stream.
        let mut wrong = bytes.clone();
        wrong[8..12].copy_from_slice(&63u32.to_le_bytes());
        assert!(decode_camera_map(&wrong, 4).is_err());
        // A size beyond the limits is refused before inflating.
        let mut wrong = bytes.clone();
        wrong[8..12].copy_from_slice(&u32::MAX.to_le_bytes());
        assert!(decode_camera_map(&wrong, 4).is_err());
        // Values above the camera count.
        assert!(decode_camera_map(&bytes, 3).is_err());
        // Garbage after a valid header.
        let mut garbage = bytes[..HEADER_BYTES].to_vec();
        garbage.extend((0..200u32).map(|i| (i * 97 % 251) as u8));
        assert!(decode_camera_map(&garbage, 4).is_err());
    }

    #[test]
    fn a_stream_inflating_past_the_size_is_refused() {
        // 1x1 header over the stream of a 64x64 map: the limit stops the inflater.
        let v = vec![1u8; 64 * 64];
        let mut bytes = encode_camera_map_with(&v, 64, 64, 1, RowFilter::None).expect("encodes");
        bytes[8..12].copy_from_slice(&1u32.to_le_bytes());
        bytes[12..16].copy_from_slice(&1u32.to_le_bytes());
        assert!(decode_camera_map(&bytes, 1).is_err());
    }

    proptest! {
        #[test]
        fn random_piecewise_constant_maps_round_trip(
            width in 1u32..80,
            height in 1u32..80,
            rects in prop::collection::vec((0u32..80, 0u32..80, 1u32..40, 1u32..40, 0u8..=16), 0..12),
            max_extra in 0u8..3,
        ) {
            let v = blocks(width, height, &rects);
            let max = 16 + max_extra;
            let bytes = encode_camera_map(&v, width, height, max).expect("encodes");
            let map = decode_camera_map(&bytes, max).expect("decodes");
            prop_assert_eq!(map.values, v);
        }

        #[test]
        fn random_bytes_never_panic(bytes in prop::collection::vec(any::<u8>(), 0..200)) {
            let _ = decode_camera_map(&bytes, 255);
        }
    }
}
