//! Material label maps: one byte per texel, the material id (0 = none).
//!
//! On disk they are 8-bit PNGs whose value is the id: indexed colour (the
//! palette index is the id, the palette only a preview) or greyscale. The
//! reader takes the raw index, never the palette colour.

use std::path::Path;

use thiserror::Error;

/// Why a label map could not be read or written.
#[derive(Debug, Error)]
pub enum LabelError {
    /// The file could not be opened or written.
    #[error("{path}: {cause}")]
    Io {
        /// The file.
        path: String,
        /// The cause.
        cause: std::io::Error,
    },
    /// The PNG is broken.
    #[error("{path}: not a readable PNG: {message}")]
    Decode {
        /// The file.
        path: String,
        /// The decoder's message.
        message: String,
    },
    /// The PNG's header claims a size no label map has; refused before
    /// anything that size is allocated.
    #[error("{path}: a {width}×{height} label map is larger than {MAX_LABEL_SIDE} texels a side")]
    TooLarge {
        /// The file.
        path: String,
        /// Width its header claims.
        width: u32,
        /// Height its header claims.
        height: u32,
    },
    /// The PNG is not an 8-bit indexed or greyscale image.
    #[error("{path}: label maps must be 8-bit indexed or greyscale PNGs, found {found}")]
    Kind {
        /// The file.
        path: String,
        /// The colour type and depth found.
        found: String,
    },
}

/// The largest side of a label map the reader accepts: UV atlases are at
/// most 16384² (a 268 MB map), larger headers are damage or hostile.
pub const MAX_LABEL_SIDE: u32 = 16384;

/// A label map: material id per texel, row-major, top row first.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LabelMap {
    /// Width in texels.
    pub width: u32,
    /// Height in texels.
    pub height: u32,
    /// Material id per texel (0 = none).
    pub ids: Vec<u8>,
}

impl LabelMap {
    /// A map with every texel 0.
    #[must_use]
    pub fn new(width: u32, height: u32) -> Self {
        Self {
            width,
            height,
            ids: vec![0; width as usize * height as usize],
        }
    }

    /// The map at another size, nearest texel (ids stay intact).
    #[must_use]
    pub fn resampled_nearest(&self, width: u32, height: u32) -> LabelMap {
        if self.width == width && self.height == height {
            return self.clone();
        }
        let mut out = LabelMap::new(width, height);
        if self.width == 0 || self.height == 0 || self.ids.is_empty() {
            return out;
        }
        for y in 0..height {
            let sy = (u64::from(y) * u64::from(self.height) / u64::from(height)) as usize;
            for x in 0..width {
                let sx = (u64::from(x) * u64::from(self.width) / u64::from(width)) as usize;
                out.ids[(y * width + x) as usize] = self.ids[sy * self.width as usize + sx];
            }
        }
        out
    }
}

/// Preview colour of material `id` in written palettes: a fixed, distinct
/// colour per id so that files from different runs look alike.
#[must_use]
pub fn palette_colour(id: u8) -> [u8; 3] {
    const BASE: [[u8; 3]; 8] = [
        [0, 0, 0],
        [255, 170, 120],
        [40, 90, 255],
        [230, 40, 40],
        [40, 200, 60],
        [240, 220, 40],
        [170, 60, 220],
        [40, 210, 220],
    ];
    if let Some(c) = BASE.get(id as usize) {
        return *c;
    }
    // Golden-ratio hue walk for ids beyond the base palette.
    let h = (id as f32 * 0.618_034).fract() * 6.0;
    let x = (1.0 - ((h % 2.0) - 1.0).abs()) * 200.0 + 40.0;
    let (r, g, b) = match h as u32 {
        0 => (240.0, x, 40.0),
        1 => (x, 240.0, 40.0),
        2 => (40.0, 240.0, x),
        3 => (40.0, x, 240.0),
        4 => (x, 40.0, 240.0),
        _ => (240.0, 40.0, x),
    };
    [r as u8, g as u8, b as u8]
}

/// Appends the `w` samples of one PNG row of `bits` bits each (1, 2, 4
/// or 8; packed most significant bits first, as PNG stores them).
fn unpack_row(row: &[u8], bits: u32, w: usize, out: &mut Vec<u8>) {
    if bits == 8 {
        out.extend_from_slice(&row[..w.min(row.len())]);
        return;
    }
    let per_byte = (8 / bits) as usize;
    let mask = (1u8 << bits) - 1;
    for x in 0..w {
        let Some(&byte) = row.get(x / per_byte) else {
            out.push(0);
            continue;
        };
        let shift = 8 - bits as usize * (x % per_byte + 1);
        out.push((byte >> shift) & mask);
    }
}

/// Reads a label map (indexed or greyscale 8-bit PNG).
pub fn read_label_png(path: &Path) -> Result<LabelMap, LabelError> {
    let p = path.display().to_string();
    let file = std::fs::File::open(path).map_err(|cause| LabelError::Io {
        path: p.clone(),
        cause,
    })?;
    decode_label_png(std::io::BufReader::new(file), &p)
}

/// Decodes a label map from PNG bytes; `name` names it in errors.
pub fn decode_label_png(
    bytes: impl std::io::BufRead + std::io::Seek,
    name: &str,
) -> Result<LabelMap, LabelError> {
    let p = name.to_string();
    let mut dec = png::Decoder::new(bytes);
    // Identity: keep palette indices instead of expanding them to colours.
    dec.set_transformations(png::Transformations::IDENTITY);
    let decode = |e: png::DecodingError| LabelError::Decode {
        path: p.clone(),
        message: e.to_string(),
    };
    let mut reader = dec.read_info().map_err(decode)?;
    let info = reader.info();
    let (ct, depth) = (info.color_type, info.bit_depth);
    if info.width > MAX_LABEL_SIDE || info.height > MAX_LABEL_SIDE {
        return Err(LabelError::TooLarge {
            path: p,
            width: info.width,
            height: info.height,
        });
    }
    // Palette indices (or grey values) are material ids. Tools write small
    // palettes at 1, 2 or 4 bits per pixel; 16-bit samples cannot be ids.
    let bits = match depth {
        png::BitDepth::One => 1,
        png::BitDepth::Two => 2,
        png::BitDepth::Four => 4,
        png::BitDepth::Eight => 8,
        png::BitDepth::Sixteen => 16,
    };
    if !matches!(ct, png::ColorType::Indexed | png::ColorType::Grayscale) || bits == 16 {
        return Err(LabelError::Kind {
            path: p,
            found: format!("{ct:?} at {depth:?} bits"),
        });
    }
    let size = reader
        .output_buffer_size()
        .ok_or_else(|| LabelError::Decode {
            path: p.clone(),
            message: "image too large".into(),
        })?;
    let mut buf = vec![0; size];
    let out = reader.next_frame(&mut buf).map_err(decode)?;
    let (w, h) = (out.width, out.height);
    let mut ids = Vec::with_capacity(w as usize * h as usize);
    for row in buf.chunks(out.line_size).take(h as usize) {
        unpack_row(row, bits, w as usize, &mut ids);
    }
    Ok(LabelMap {
        width: w,
        height: h,
        ids,
    })
}

/// Writes a label map as an indexed PNG with the preview palette.
pub fn write_label_png(path: &Path, map: &LabelMap) -> Result<(), LabelError> {
    let p = path.display().to_string();
    let io = |cause| LabelError::Io {
        path: p.clone(),
        cause,
    };
    let file = std::fs::File::create(path).map_err(io)?;
    let mut enc = png::Encoder::new(std::io::BufWriter::new(file), map.width, map.height);
    enc.set_color(png::ColorType::Indexed);
    enc.set_depth(png::BitDepth::Eight);
    let max = map.ids.iter().copied().max().unwrap_or(0);
    let palette: Vec<u8> = (0..=max).flat_map(palette_colour).collect();
    enc.set_palette(palette);
    let enc_err = |e: png::EncodingError| LabelError::Decode {
        path: p.clone(),
        message: e.to_string(),
    };
    let mut w = enc.write_header().map_err(enc_err)?;
    w.write_image_data(&map.ids).map_err(enc_err)?;
    w.finish().map_err(enc_err)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Writes `ids` (w × h) as an indexed PNG packed at `bits` per pixel.
    fn write_packed(path: &Path, w: u32, h: u32, ids: &[u8], bits: u8) {
        let depth = match bits {
            1 => png::BitDepth::One,
            2 => png::BitDepth::Two,
            4 => png::BitDepth::Four,
            _ => png::BitDepth::Eight,
        };
        let per_byte = 8 / bits as usize;
        let stride = (w as usize).div_ceil(per_byte);
        let mut data = vec![0u8; stride * h as usize];
        for y in 0..h as usize {
            for x in 0..w as usize {
                let shift = 8 - bits as usize * (x % per_byte + 1);
                data[y * stride + x / per_byte] |= ids[y * w as usize + x] << shift;
            }
        }
        let file = std::fs::File::create(path).expect("create");
        let mut enc = png::Encoder::new(std::io::BufWriter::new(file), w, h);
        enc.set_color(png::ColorType::Indexed);
        enc.set_depth(depth);
        enc.set_palette(
            (0..1u16 << bits)
                .flat_map(|i| palette_colour(i as u8))
                .collect::<Vec<u8>>(),
        );
        let mut wr = enc.write_header().expect("header");
        wr.write_image_data(&data).expect("data");
        wr.finish().expect("finish");
    }

    #[test]
    fn low_bit_depth_indexed_maps_are_read() {
        let dir = tempfile::tempdir().expect("tempdir");
        // An odd width, so rows end inside a byte.
        let (w, h) = (7u32, 3u32);
        for bits in [1u8, 2, 4] {
            let ids: Vec<u8> = (0..w * h).map(|i| (i * 5 % (1 << bits)) as u8).collect();
            let path = dir.path().join(format!("l{bits}.png"));
            write_packed(&path, w, h, &ids, bits);
            let m = read_label_png(&path).expect("readable");
            assert_eq!((m.width, m.height), (w, h), "{bits} bits");
            assert_eq!(m.ids, ids, "{bits} bits");
        }
    }

    #[test]
    fn nearest_resampling_keeps_ids() {
        let m = LabelMap {
            width: 2,
            height: 2,
            ids: vec![1, 2, 3, 4],
        };
        let big = m.resampled_nearest(4, 4);
        assert_eq!(
            big.ids,
            vec![1, 1, 2, 2, 1, 1, 2, 2, 3, 3, 4, 4, 3, 3, 4, 4]
        );
        assert_eq!(big.resampled_nearest(2, 2), m);
        assert_eq!(LabelMap::new(0, 0).resampled_nearest(2, 1).ids, vec![0, 0]);
    }

    #[test]
    fn indexed_round_trip_keeps_ids() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("l.png");
        let mut map = LabelMap::new(5, 3);
        for (i, v) in map.ids.iter_mut().enumerate() {
            *v = (i % 7) as u8;
        }
        write_label_png(&path, &map).expect("write");
        assert_eq!(read_label_png(&path).expect("read"), map);
    }

    #[test]
    fn greyscale_is_read_as_ids_and_rgb_is_rejected() {
        let dir = tempfile::tempdir().expect("tempdir");
        let g = dir.path().join("g.png");
        image::GrayImage::from_raw(2, 1, vec![3, 0])
            .expect("size")
            .save(&g)
            .expect("save");
        assert_eq!(read_label_png(&g).expect("read").ids, vec![3, 0]);
        let c = dir.path().join("c.png");
        image::RgbImage::new(2, 2).save(&c).expect("save");
        let e = read_label_png(&c).expect_err("rgb");
        assert!(e.to_string().contains("c.png"), "{e}");
        let missing = read_label_png(&dir.path().join("none.png")).expect_err("missing");
        assert!(matches!(missing, LabelError::Io { .. }));
    }

    #[test]
    fn palette_colours_are_distinct() {
        let cols: Vec<_> = (0..=40u8).map(palette_colour).collect();
        for i in 0..cols.len() {
            for j in 0..i {
                assert_ne!(cols[i], cols[j], "{i} {j}");
            }
        }
    }
}
