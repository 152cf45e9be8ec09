//! Which texture format the player uploads a package's layers in, picked at
//! run time from what the device can sample: the package's own
//! block-compressed format where the device has its feature (the GPU
//! decodes it, and a frame costs a quarter to an eighth of the bytes),
//! else RGBA8 decoded on the loading thread (pure Rust, no GPU feature).

use fvv_package::TextureFormat;

/// The wgpu format of a package colour format, where wgpu has one.
#[must_use]
pub fn wgpu_format(format: TextureFormat) -> Option<wgpu::TextureFormat> {
    use wgpu::{AstcBlock as B, AstcChannel as C, TextureFormat as W};
    let astc = |block, srgb: bool| W::Astc {
        block,
        channel: if srgb { C::UnormSrgb } else { C::Unorm },
    };
    Some(match format {
        TextureFormat::Rgba8Srgb => W::Rgba8UnormSrgb,
        TextureFormat::Rgba8Unorm => W::Rgba8Unorm,
        TextureFormat::R8Unorm => W::R8Unorm,
        TextureFormat::R8Uint => W::R8Uint,
        TextureFormat::Rgba16Float => W::Rgba16Float,
        TextureFormat::Bc7Srgb => W::Bc7RgbaUnormSrgb,
        TextureFormat::Bc7Unorm => W::Bc7RgbaUnorm,
        TextureFormat::Etc2Rgb8Srgb => W::Etc2Rgb8UnormSrgb,
        TextureFormat::Etc2Rgb8Unorm => W::Etc2Rgb8Unorm,
        TextureFormat::Etc2Rgba8Srgb => W::Etc2Rgba8UnormSrgb,
        TextureFormat::Etc2Rgba8Unorm => W::Etc2Rgba8Unorm,
        TextureFormat::Astc4x4Srgb => astc(B::B4x4, true),
        TextureFormat::Astc4x4Unorm => astc(B::B4x4, false),
        TextureFormat::Astc6x6Srgb => astc(B::B6x6, true),
        TextureFormat::Astc6x6Unorm => astc(B::B6x6, false),
        TextureFormat::Astc8x8Srgb => astc(B::B8x8, true),
        TextureFormat::Astc8x8Unorm => astc(B::B8x8, false),
    })
}

/// The texture-compression features of `available` a player's device
/// should be created with (what [`upload_format`] can then use).
#[must_use]
pub fn compression_features(available: wgpu::Features) -> wgpu::Features {
    available
        & (wgpu::Features::TEXTURE_COMPRESSION_BC
            | wgpu::Features::TEXTURE_COMPRESSION_ETC2
            | wgpu::Features::TEXTURE_COMPRESSION_ASTC)
}

/// How a package's layer colour reaches the GPU.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Upload {
    /// As stored, in this format: the device samples it.
    Native(wgpu::TextureFormat),
    /// Decoded to RGBA8 sRGB on the loading thread first.
    Decoded,
}

impl Upload {
    /// The pass's colour format for this path.
    #[must_use]
    pub fn colour_format(self) -> wgpu::TextureFormat {
        match self {
            Self::Native(f) => f,
            Self::Decoded => wgpu::TextureFormat::Rgba8UnormSrgb,
        }
    }
}

/// The path for `format` layers of `size`² texels on a device with
/// `features`: native where the format is sRGB colour, the device has its
/// feature and its blocks tile the atlas (wgpu wants whole blocks); decoded
/// where this crate can decode it; None otherwise.
#[must_use]
pub fn upload_format(format: TextureFormat, size: u32, features: wgpu::Features) -> Option<Upload> {
    if let Some(w) = wgpu_format(format) {
        let (bw, bh) = w.block_dimensions();
        if w.is_srgb()
            && features.contains(w.required_features())
            && size.is_multiple_of(bw)
            && size.is_multiple_of(bh)
        {
            return Some(Upload::Native(w));
        }
    }
    decodable(format).then_some(Upload::Decoded)
}

/// Whether [`decode_rgba8`] turns `format` into what the layered pass
/// samples (sRGB colour).
#[must_use]
pub fn decodable(format: TextureFormat) -> bool {
    use TextureFormat as F;
    matches!(
        format,
        F::Rgba8Srgb
            | F::Bc7Srgb
            | F::Etc2Rgb8Srgb
            | F::Etc2Rgba8Srgb
            | F::Astc4x4Srgb
            | F::Astc6x6Srgb
            | F::Astc8x8Srgb
    )
}

/// Decodes one level of `format` (`width × height`, `data` exactly its
/// [`TextureFormat::level_bytes`]) to RGBA8, as a GPU's decoder would
/// before sRGB decoding. Partial edge blocks are decoded whole and cropped.
pub fn decode_rgba8(
    format: TextureFormat,
    data: &[u8],
    width: u32,
    height: u32,
) -> Result<Vec<u8>, String> {
    use TextureFormat as F;
    let expected = format.level_bytes(width, height, 0);
    if data.len() as u64 != expected {
        return Err(format!(
            "{format:?} level of {width}x{height} is {} bytes, {expected} expected",
            data.len()
        ));
    }
    if matches!(format, F::Rgba8Srgb | F::Rgba8Unorm) {
        return Ok(data.to_vec());
    }
    let (bw, bh) = format.block_dims();
    // Padded to whole blocks, as the decoders write them.
    let (pw, ph) = (width.div_ceil(bw) * bw, height.div_ceil(bh) * bh);
    let mut px = vec![0u32; (pw * ph) as usize];
    let (w, h) = (pw as usize, ph as usize);
    let r = match format {
        F::Bc7Srgb | F::Bc7Unorm => texture2ddecoder::decode_bc7(data, w, h, &mut px),
        F::Etc2Rgb8Srgb | F::Etc2Rgb8Unorm => {
            texture2ddecoder::decode_etc2_rgb(data, w, h, &mut px)
        }
        F::Etc2Rgba8Srgb | F::Etc2Rgba8Unorm => {
            texture2ddecoder::decode_etc2_rgba8(data, w, h, &mut px)
        }
        F::Astc4x4Srgb
        | F::Astc4x4Unorm
        | F::Astc6x6Srgb
        | F::Astc6x6Unorm
        | F::Astc8x8Srgb
        | F::Astc8x8Unorm => {
            texture2ddecoder::decode_astc(data, w, h, bw as usize, bh as usize, &mut px)
        }
        _ => {
            return Err(format!(
                "{format:?} is not a colour format the player decodes"
            ));
        }
    };
    r.map_err(|e| format!("{format:?}: {e}"))?;
    let mut out = vec![0u8; (width * height * 4) as usize];
    let row = width as usize;
    for (dst, src) in out.chunks_exact_mut(row * 4).zip(px.chunks_exact(w)) {
        for (d, &p) in dst.chunks_exact_mut(4).zip(&src[..row]) {
            // The decoder packs B, G, R, A little-endian.
            let [b, g, r, a] = p.to_le_bytes();
            d.copy_from_slice(&[r, g, b, a]);
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paths_follow_features_and_block_tiling() {
        let none = wgpu::Features::empty();
        let astc = wgpu::Features::TEXTURE_COMPRESSION_ASTC;
        let f = TextureFormat::Astc8x8Srgb;
        assert_eq!(upload_format(f, 1024, none), Some(Upload::Decoded));
        assert!(matches!(
            upload_format(f, 1024, astc),
            Some(Upload::Native(_))
        ));
        // 6x6 blocks do not tile 1024: decoded even with the feature.
        assert_eq!(
            upload_format(TextureFormat::Astc6x6Srgb, 1024, astc),
            Some(Upload::Decoded)
        );
        // Linear colour is not what the layers hold.
        assert_eq!(upload_format(TextureFormat::Bc7Unorm, 1024, none), None);
        assert_eq!(
            compression_features(wgpu::Features::all()),
            wgpu::Features::TEXTURE_COMPRESSION_BC
                | wgpu::Features::TEXTURE_COMPRESSION_ETC2
                | wgpu::Features::TEXTURE_COMPRESSION_ASTC
        );
    }

    #[test]
    fn rgba_passes_through_and_sizes_are_checked() {
        let data: Vec<u8> = (0..4 * 4 * 4).map(|i| i as u8).collect();
        assert_eq!(
            decode_rgba8(TextureFormat::Rgba8Srgb, &data, 4, 4).expect("rgba"),
            data
        );
        assert!(decode_rgba8(TextureFormat::Astc8x8Srgb, &[0; 15], 8, 8).is_err());
        assert!(decode_rgba8(TextureFormat::R8Uint, &[0; 64], 8, 8).is_err());
    }

    #[test]
    fn a_constant_astc_block_decodes_to_its_colour() {
        // An ASTC void-extent block: LDR constant colour, 16-bit channels.
        let mut block = [0u8; 16];
        block[0] = 0xFC;
        block[1] = 0xFD;
        block[2..8].fill(0xFF);
        let rgba: [u16; 4] = [0x4000, 0x8000, 0xC000, 0xFFFF];
        for (i, v) in rgba.iter().enumerate() {
            block[8 + 2 * i..10 + 2 * i].copy_from_slice(&v.to_le_bytes());
        }
        let out = decode_rgba8(TextureFormat::Astc8x8Srgb, &block, 8, 8).expect("decodes");
        assert_eq!(out.len(), 8 * 8 * 4);
        for p in out.chunks_exact(4) {
            assert_eq!(p, [0x40, 0x80, 0xC0, 0xFF]);
        }
    }
}
