//! Decoders for measurement: a level payload back to RGBA8, as the GPU's
//! block decoder would produce it before sRGB decoding (so values compare
//! directly with the sRGB-encoded source).
//!
//! BC7 through bcdec and ETC2 through etcpak's decoder (both in
//! `ctt-etcpak`), ASTC through astcenc's decompressor with the LDR sRGB or
//! LDR profile. Block decoders write whole blocks, so a level whose sides
//! are not multiples of 4 is decoded padded and cropped.

use ctt_astcenc as astc;
use ctt_etcpak::decode as ep;
use fvv_package::TextureFormat;

use crate::error::{ExportError, check_len, check_size};

/// Decodes one level of `format` (`width × height` texels, `data` exactly
/// [`TextureFormat::level_bytes`] long) to `width × height × 4` RGBA bytes.
/// ETC2 RGB decodes with alpha 255.
pub fn decode_level(
    format: TextureFormat,
    data: &[u8],
    width: u32,
    height: u32,
) -> Result<Vec<u8>, ExportError> {
    check_size(width, height)?;
    check_len(
        "level payload",
        data.len(),
        format.level_bytes(width, height, 0),
    )?;
    match format {
        TextureFormat::Rgba8Srgb | TextureFormat::Rgba8Unorm => Ok(data.to_vec()),
        TextureFormat::Bc7Srgb | TextureFormat::Bc7Unorm => {
            Ok(padded(width, height, |w, h| ep::decode_bc7(data, w, h)))
        }
        // etcpak's encoders take BGRA (ctt swaps for them); its decoders
        // write RGBA, which `a_solid_colour_keeps_its_channels` checks.
        TextureFormat::Etc2Rgb8Srgb | TextureFormat::Etc2Rgb8Unorm => {
            Ok(padded(width, height, |w, h| ep::decode_rgb(data, w, h)))
        }
        TextureFormat::Etc2Rgba8Srgb | TextureFormat::Etc2Rgba8Unorm => {
            Ok(padded(width, height, |w, h| ep::decode_rgba(data, w, h)))
        }
        TextureFormat::Astc4x4Srgb
        | TextureFormat::Astc4x4Unorm
        | TextureFormat::Astc6x6Srgb
        | TextureFormat::Astc6x6Unorm
        | TextureFormat::Astc8x8Srgb
        | TextureFormat::Astc8x8Unorm => decode_astc(format, data, width, height),
        TextureFormat::R8Unorm | TextureFormat::R8Uint | TextureFormat::Rgba16Float => {
            Err(ExportError::UnsupportedFormat(format))
        }
    }
}

/// Runs a 4x4-block decoder on the size rounded up to whole blocks and
/// crops the result to `width × height`.
fn padded(width: u32, height: u32, decode: impl FnOnce(u32, u32) -> Vec<u8>) -> Vec<u8> {
    let (pw, ph) = (width.div_ceil(4) * 4, height.div_ceil(4) * 4);
    let full = decode(pw, ph);
    if pw == width && ph == height {
        return full;
    }
    let mut out = Vec::with_capacity(width as usize * height as usize * 4);
    for y in 0..height as usize {
        let row = y * pw as usize * 4;
        out.extend_from_slice(&full[row..row + width as usize * 4]);
    }
    out
}

fn decode_astc(
    format: TextureFormat,
    data: &[u8],
    width: u32,
    height: u32,
) -> Result<Vec<u8>, ExportError> {
    let (bw, bh) = format.block_dims();
    let profile = if format.is_srgb() {
        astc::Profile::LdrSrgb
    } else {
        astc::Profile::Ldr
    };
    let err = |e: astc::Error| ExportError::Decoder(e.to_string());
    let config = astc::config_init(
        profile,
        bw,
        bh,
        1,
        astc::Preset::Fastest,
        astc::Flags::DECOMPRESS_ONLY,
    )
    .map_err(err)?;
    let mut context = astc::Context::new(&config).map_err(err)?;
    let mut out = vec![0u8; width as usize * height as usize * 4];
    let mut plane = out.as_mut_ptr().cast::<std::ffi::c_void>();
    let mut image = astc::bindings::astcenc_image {
        dim_x: width,
        dim_y: height,
        dim_z: 1,
        data_type: astc::bindings::astcenc_type_ASTCENC_TYPE_U8,
        data: &mut plane,
    };
    context
        .decompress(data, &mut image, astc::Swizzle::IDENTITY)
        .map_err(err)?;
    Ok(out)
}
