//! Block-compression encoders behind one function per level and per chain.
//!
//! Encoders, chosen per format (all vendored C/C++ in `ctt`, built from
//! source, no prebuilt kernels):
//!
//! | formats | encoder | why |
//! |---|---|---|
//! | BC7 | bc7f (Basis Universal's real-time BC7 encoder) | plain C++; bc7enc-rdo, the other choice, is an ISPC kernel that needs prebuilt binaries or the ISPC compiler |
//! | ETC2 RGB, ETC2 RGBA | etcpak | milliseconds per 1024² layer at a quality near the slow encoders on smooth content |
//! | ASTC 4x4, 6x6, 8x8 | astcenc (Arm's reference encoder) | the only ASTC encoder; every block size |
//!
//! Raw `rgba8_*` formats pass the texels through. Levels come out base
//! first, each exactly [`TextureFormat::level_bytes`] long, as
//! [`fvv_package::ktx2::write_ktx2`] takes them.

use ctt::encoders::Encoder;
use ctt::encoders::astcenc::{AstcencSettings, astc};
use ctt::{
    AlphaMode, ColorSpace, Container, ConvertSettings, Format, FormatDesc, ImageRef,
    PipelineOutput, Quality, SurfaceRef, TargetFormat, TextureKind,
};
use fvv_package::TextureFormat;
use fvv_package::ktx2::Supercompression;

use crate::error::{ExportError, check_len, check_size};
use crate::mips::mip_chain;

/// How hard the encoder searches: more effort, better quality, slower.
/// etcpak has one effort; bc7f and astcenc map these to their presets.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Effort {
    /// astcenc `fastest`, bc7f's fastest flags.
    Fastest,
    /// astcenc `fast`, bc7f's fast flags.
    Fast,
    /// astcenc `medium`, bc7f's default flags.
    #[default]
    Medium,
    /// astcenc `thorough`, bc7f's partially analytical search.
    Thorough,
}

impl Effort {
    fn quality(self) -> Quality {
        match self {
            Effort::Fastest => Quality::UltraFast,
            Effort::Fast => Quality::Fast,
            Effort::Medium => Quality::Basic,
            Effort::Thorough => Quality::Slow,
        }
    }

    fn astc_preset(self) -> astc::Preset {
        match self {
            Effort::Fastest => astc::Preset::Fastest,
            Effort::Fast => astc::Preset::Fast,
            Effort::Medium => astc::Preset::Medium,
            Effort::Thorough => astc::Preset::Thorough,
        }
    }
}

/// How [`encode_rgba`] encodes a texture.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct EncodeParams {
    /// Encoder effort. Default [`Effort::Medium`].
    pub effort: Effort,
    /// Build and encode the full mip chain ([`crate::mips::mip_chain`], in
    /// linear light for sRGB formats); otherwise the base level only.
    /// Default `false`.
    pub mips: bool,
    /// Per-texel weights of the base level for the mip filter (e.g. 1 on
    /// chart texels, 0 in the gutter); `None` weighs all alike.
    pub mip_weights: Option<Vec<f32>>,
}

/// Every format [`encode_level`] handles.
pub const ENCODABLE: [TextureFormat; 14] = [
    TextureFormat::Rgba8Srgb,
    TextureFormat::Rgba8Unorm,
    TextureFormat::Bc7Srgb,
    TextureFormat::Bc7Unorm,
    TextureFormat::Etc2Rgb8Srgb,
    TextureFormat::Etc2Rgb8Unorm,
    TextureFormat::Etc2Rgba8Srgb,
    TextureFormat::Etc2Rgba8Unorm,
    TextureFormat::Astc4x4Srgb,
    TextureFormat::Astc4x4Unorm,
    TextureFormat::Astc6x6Srgb,
    TextureFormat::Astc6x6Unorm,
    TextureFormat::Astc8x8Srgb,
    TextureFormat::Astc8x8Unorm,
];

/// An encoded texture: its format, base size and level payloads.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct EncodedTexture {
    /// Format of every level.
    pub format: TextureFormat,
    /// Base width in texels.
    pub width: u32,
    /// Base height in texels.
    pub height: u32,
    /// Payloads, base level first.
    pub levels: Vec<Vec<u8>>,
}

impl EncodedTexture {
    /// Bytes of all level payloads.
    #[must_use]
    pub fn payload_bytes(&self) -> usize {
        self.levels.iter().map(Vec::len).sum()
    }

    /// The texture as a KTX2 file (`fvv_package::ktx2::write_ktx2`).
    pub fn to_ktx2(&self) -> Result<Vec<u8>, ExportError> {
        self.to_ktx2_with(Supercompression::None)
    }

    /// The texture as a KTX2 file with its levels stored as
    /// `supercompression` says.
    pub fn to_ktx2_with(&self, supercompression: Supercompression) -> Result<Vec<u8>, ExportError> {
        let refs: Vec<&[u8]> = self.levels.iter().map(Vec::as_slice).collect();
        Ok(fvv_package::ktx2::write_ktx2_with(
            self.format,
            self.width,
            self.height,
            &refs,
            supercompression,
        )?)
    }
}

/// The `ctt` (Vulkan) format of a block-compressed colour format.
fn ctt_format(format: TextureFormat) -> Option<Format> {
    Some(match format {
        TextureFormat::Bc7Srgb => Format::BC7_SRGB_BLOCK,
        TextureFormat::Bc7Unorm => Format::BC7_UNORM_BLOCK,
        TextureFormat::Etc2Rgb8Srgb => Format::ETC2_R8G8B8_SRGB_BLOCK,
        TextureFormat::Etc2Rgb8Unorm => Format::ETC2_R8G8B8_UNORM_BLOCK,
        TextureFormat::Etc2Rgba8Srgb => Format::ETC2_R8G8B8A8_SRGB_BLOCK,
        TextureFormat::Etc2Rgba8Unorm => Format::ETC2_R8G8B8A8_UNORM_BLOCK,
        TextureFormat::Astc4x4Srgb => Format::ASTC_4x4_SRGB_BLOCK,
        TextureFormat::Astc4x4Unorm => Format::ASTC_4x4_UNORM_BLOCK,
        TextureFormat::Astc6x6Srgb => Format::ASTC_6x6_SRGB_BLOCK,
        TextureFormat::Astc6x6Unorm => Format::ASTC_6x6_UNORM_BLOCK,
        TextureFormat::Astc8x8Srgb => Format::ASTC_8x8_SRGB_BLOCK,
        TextureFormat::Astc8x8Unorm => Format::ASTC_8x8_UNORM_BLOCK,
        _ => return None,
    })
}

fn is_astc(format: TextureFormat) -> bool {
    matches!(
        format,
        TextureFormat::Astc4x4Srgb
            | TextureFormat::Astc4x4Unorm
            | TextureFormat::Astc6x6Srgb
            | TextureFormat::Astc6x6Unorm
            | TextureFormat::Astc8x8Srgb
            | TextureFormat::Astc8x8Unorm
    )
}

/// Encodes one level of `width × height` RGBA8 texels (sRGB-encoded colour
/// for sRGB formats) into `format`'s payload. ETC2 RGB ignores alpha.
/// Runs on the current rayon pool.
pub fn encode_level(
    rgba: &[u8],
    width: u32,
    height: u32,
    format: TextureFormat,
    effort: Effort,
) -> Result<Vec<u8>, ExportError> {
    check_size(width, height)?;
    check_len(
        "RGBA texels",
        rgba.len(),
        u64::from(width) * u64::from(height) * 4,
    )?;
    let expected = format.level_bytes(width, height, 0);
    if matches!(format, TextureFormat::Rgba8Srgb | TextureFormat::Rgba8Unorm) {
        return Ok(rgba.to_vec());
    }
    let target = ctt_format(format).ok_or(ExportError::UnsupportedFormat(format))?;
    let (input, color_space) = if format.is_srgb() {
        (Format::R8G8B8A8_SRGB, ColorSpace::Srgb)
    } else {
        (Format::R8G8B8A8_UNORM, ColorSpace::Linear)
    };
    let image = ImageRef {
        surfaces: vec![vec![SurfaceRef {
            data: rgba,
            width,
            height,
            depth: 1,
            stride: width * 4,
            slice_stride: 0,
        }]],
        kind: TextureKind::Texture2D,
        desc: FormatDesc {
            format: input,
            color_space,
            alpha: AlphaMode::Straight,
        },
    };
    let encoder = if is_astc(format) {
        Encoder::Astcenc(AstcencSettings {
            preset: Some(effort.astc_preset()),
            ..AstcencSettings::default()
        })
    } else {
        Encoder::Auto
    };
    let out = ctt::convert(
        image,
        ConvertSettings {
            format: Some(TargetFormat::Compressed {
                format: target,
                encoder,
            }),
            container: Container::Raw,
            quality: effort.quality(),
            allow_discarding_alpha: true,
            ..ConvertSettings::default()
        },
    )
    .map_err(|e| ExportError::Encoder(e.to_string()))?;
    let PipelineOutput::Raw(mut image) = out else {
        return Err(ExportError::Encoder(
            "ctt returned a file where raw blocks were asked for".into(),
        ));
    };
    let Some(surface) = image.surfaces.first_mut().and_then(|s| s.first_mut()) else {
        return Err(ExportError::Encoder("ctt returned no surface".into()));
    };
    let data = std::mem::take(&mut surface.data);
    check_len("encoded level", data.len(), expected)?;
    Ok(data)
}

/// Encodes `width × height` RGBA8 texels into `format`: the base level, and
/// with [`EncodeParams::mips`] the whole chain down to 1x1, base first.
pub fn encode_rgba(
    rgba: &[u8],
    width: u32,
    height: u32,
    format: TextureFormat,
    params: &EncodeParams,
) -> Result<EncodedTexture, ExportError> {
    check_size(width, height)?;
    check_len(
        "RGBA texels",
        rgba.len(),
        u64::from(width) * u64::from(height) * 4,
    )?;
    let levels = if params.mips {
        mip_chain(
            rgba,
            width,
            height,
            format.is_srgb(),
            params.mip_weights.as_deref(),
        )?
        .into_iter()
        .map(|l| encode_level(&l.rgba, l.width, l.height, format, params.effort))
        .collect::<Result<Vec<_>, _>>()?
    } else {
        vec![encode_level(rgba, width, height, format, params.effort)?]
    };
    Ok(EncodedTexture {
        format,
        width,
        height,
        levels,
    })
}
