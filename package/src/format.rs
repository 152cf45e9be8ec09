//! GPU texture formats a package may hold, with their Vulkan `VkFormat`
//! numbers (what KTX2 stores) and the block arithmetic of their mip levels.

use serde::{Deserialize, Serialize};

use crate::{MAX_TEXTURE_SIZE, PackageError};

/// A texture format of a package texture chunk.
///
/// Raw formats have 1x1 blocks; BC7, ETC2 and ASTC 4x4 4x4 blocks, ASTC
/// 6x6 and 8x8 blocks of their name (every ASTC block is 16 bytes). The names follow
/// wgpu's (`Rgba8UnormSrgb` is `Rgba8Srgb` here), the numbers Vulkan's.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TextureFormat {
    /// 8-bit RGBA, sRGB colour, linear alpha (`VK_FORMAT_R8G8B8A8_SRGB`, 43).
    Rgba8Srgb,
    /// 8-bit RGBA, linear (`VK_FORMAT_R8G8B8A8_UNORM`, 37).
    Rgba8Unorm,
    /// 8-bit single channel, normalised (`VK_FORMAT_R8_UNORM`, 9).
    R8Unorm,
    /// 8-bit unsigned integer, e.g. a camera or material index map
    /// (`VK_FORMAT_R8_UINT`, 13).
    R8Uint,
    /// 16-bit float RGBA, e.g. signed detail (`VK_FORMAT_R16G16B16A16_SFLOAT`, 97).
    Rgba16Float,
    /// BC7, sRGB (`VK_FORMAT_BC7_SRGB_BLOCK`, 146).
    Bc7Srgb,
    /// BC7, linear (`VK_FORMAT_BC7_UNORM_BLOCK`, 145).
    Bc7Unorm,
    /// ETC2 RGB, sRGB (`VK_FORMAT_ETC2_R8G8B8_SRGB_BLOCK`, 148).
    Etc2Rgb8Srgb,
    /// ETC2 RGB, linear (`VK_FORMAT_ETC2_R8G8B8_UNORM_BLOCK`, 147).
    Etc2Rgb8Unorm,
    /// ETC2 RGBA (EAC alpha), sRGB (`VK_FORMAT_ETC2_R8G8B8A8_SRGB_BLOCK`, 152).
    Etc2Rgba8Srgb,
    /// ETC2 RGBA (EAC alpha), linear (`VK_FORMAT_ETC2_R8G8B8A8_UNORM_BLOCK`, 151).
    Etc2Rgba8Unorm,
    /// ASTC 4x4 LDR, sRGB (`VK_FORMAT_ASTC_4x4_SRGB_BLOCK`, 158).
    Astc4x4Srgb,
    /// ASTC 4x4 LDR, linear (`VK_FORMAT_ASTC_4x4_UNORM_BLOCK`, 157).
    Astc4x4Unorm,
    /// ASTC 6x6 LDR, sRGB (`VK_FORMAT_ASTC_6x6_SRGB_BLOCK`, 166): 3.56 bits per texel.
    Astc6x6Srgb,
    /// ASTC 6x6 LDR, linear (`VK_FORMAT_ASTC_6x6_UNORM_BLOCK`, 165).
    Astc6x6Unorm,
    /// ASTC 8x8 LDR, sRGB (`VK_FORMAT_ASTC_8x8_SRGB_BLOCK`, 172): 2 bits per texel.
    Astc8x8Srgb,
    /// ASTC 8x8 LDR, linear (`VK_FORMAT_ASTC_8x8_UNORM_BLOCK`, 171).
    Astc8x8Unorm,
}

/// The Khronos Data Format colour model of a format family (KDFS §5.6).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum ColorModel {
    /// `KHR_DF_MODEL_RGBSDA` (1): uncompressed.
    Rgbsda = 1,
    /// `KHR_DF_MODEL_BC7` (134).
    Bc7 = 134,
    /// `KHR_DF_MODEL_ETC2` (161).
    Etc2 = 161,
    /// `KHR_DF_MODEL_ASTC` (162).
    Astc = 162,
}

impl TextureFormat {
    /// Every format, for tables and tests.
    pub const ALL: [TextureFormat; 17] = [
        Self::Rgba8Srgb,
        Self::Rgba8Unorm,
        Self::R8Unorm,
        Self::R8Uint,
        Self::Rgba16Float,
        Self::Bc7Srgb,
        Self::Bc7Unorm,
        Self::Etc2Rgb8Srgb,
        Self::Etc2Rgb8Unorm,
        Self::Etc2Rgba8Srgb,
        Self::Etc2Rgba8Unorm,
        Self::Astc4x4Srgb,
        Self::Astc4x4Unorm,
        Self::Astc6x6Srgb,
        Self::Astc6x6Unorm,
        Self::Astc8x8Srgb,
        Self::Astc8x8Unorm,
    ];

    /// The Vulkan `VkFormat` number KTX2 stores in `vkFormat`.
    #[must_use]
    pub const fn vk_format(self) -> u32 {
        match self {
            Self::Rgba8Srgb => 43,
            Self::Rgba8Unorm => 37,
            Self::R8Unorm => 9,
            Self::R8Uint => 13,
            Self::Rgba16Float => 97,
            Self::Bc7Srgb => 146,
            Self::Bc7Unorm => 145,
            Self::Etc2Rgb8Srgb => 148,
            Self::Etc2Rgb8Unorm => 147,
            Self::Etc2Rgba8Srgb => 152,
            Self::Etc2Rgba8Unorm => 151,
            Self::Astc4x4Srgb => 158,
            Self::Astc4x4Unorm => 157,
            Self::Astc6x6Srgb => 166,
            Self::Astc6x6Unorm => 165,
            Self::Astc8x8Srgb => 172,
            Self::Astc8x8Unorm => 171,
        }
    }

    /// The format with this `VkFormat` number, if it is one of ours.
    #[must_use]
    pub fn from_vk_format(vk: u32) -> Option<Self> {
        Self::ALL.into_iter().find(|f| f.vk_format() == vk)
    }

    /// Block width and height in pixels (1x1 for raw formats).
    #[must_use]
    pub const fn block_dims(self) -> (u32, u32) {
        match self {
            Self::Astc6x6Srgb | Self::Astc6x6Unorm => (6, 6),
            Self::Astc8x8Srgb | Self::Astc8x8Unorm => (8, 8),
            _ if self.is_block_compressed() => (4, 4),
            _ => (1, 1),
        }
    }

    /// Bytes of one block (one pixel for raw formats): 16 for BC7, every
    /// ASTC block size and ETC2 RGBA, 8 for ETC2 RGB.
    #[must_use]
    pub const fn block_bytes(self) -> u32 {
        match self {
            Self::R8Unorm | Self::R8Uint => 1,
            Self::Rgba8Srgb | Self::Rgba8Unorm => 4,
            Self::Rgba16Float | Self::Etc2Rgb8Srgb | Self::Etc2Rgb8Unorm => 8,
            Self::Bc7Srgb
            | Self::Bc7Unorm
            | Self::Etc2Rgba8Srgb
            | Self::Etc2Rgba8Unorm
            | Self::Astc4x4Srgb
            | Self::Astc4x4Unorm
            | Self::Astc6x6Srgb
            | Self::Astc6x6Unorm
            | Self::Astc8x8Srgb
            | Self::Astc8x8Unorm => 16,
        }
    }

    /// KTX2 `typeSize`: 1 for block formats and 8-bit components, 2 for
    /// 16-bit components.
    #[must_use]
    pub const fn type_size(self) -> u32 {
        match self {
            Self::Rgba16Float => 2,
            _ => 1,
        }
    }

    /// Bits per texel of a level that is a whole number of blocks:
    /// `8 · block_bytes / (bw · bh)` (3.56 for ASTC 6x6, 2 for ASTC 8x8).
    #[must_use]
    pub fn bits_per_texel(self) -> f64 {
        let (bw, bh) = self.block_dims();
        8.0 * f64::from(self.block_bytes()) / f64::from(bw * bh)
    }

    /// Whether blocks are larger than one pixel.
    #[must_use]
    pub const fn is_block_compressed(self) -> bool {
        !matches!(
            self,
            Self::Rgba8Srgb | Self::Rgba8Unorm | Self::R8Unorm | Self::R8Uint | Self::Rgba16Float
        )
    }

    /// Whether colour is sRGB-encoded (the GPU decodes it when sampling).
    #[must_use]
    pub const fn is_srgb(self) -> bool {
        matches!(
            self,
            Self::Rgba8Srgb
                | Self::Bc7Srgb
                | Self::Etc2Rgb8Srgb
                | Self::Etc2Rgba8Srgb
                | Self::Astc4x4Srgb
                | Self::Astc6x6Srgb
                | Self::Astc8x8Srgb
        )
    }

    /// The Data Format Descriptor colour model.
    pub(crate) const fn color_model(self) -> ColorModel {
        match self {
            Self::Rgba8Srgb
            | Self::Rgba8Unorm
            | Self::R8Unorm
            | Self::R8Uint
            | Self::Rgba16Float => ColorModel::Rgbsda,
            Self::Bc7Srgb | Self::Bc7Unorm => ColorModel::Bc7,
            Self::Etc2Rgb8Srgb
            | Self::Etc2Rgb8Unorm
            | Self::Etc2Rgba8Srgb
            | Self::Etc2Rgba8Unorm => ColorModel::Etc2,
            Self::Astc4x4Srgb
            | Self::Astc4x4Unorm
            | Self::Astc6x6Srgb
            | Self::Astc6x6Unorm
            | Self::Astc8x8Srgb
            | Self::Astc8x8Unorm => ColorModel::Astc,
        }
    }

    /// Whether the format holds unnormalised integers (KTX2 then requires
    /// unspecified primaries and transfer function in the DFD).
    #[must_use]
    pub const fn is_integer(self) -> bool {
        matches!(self, Self::R8Uint)
    }

    /// Alignment of each mip level inside a KTX2 file:
    /// `lcm(texel block size, 4)`.
    #[must_use]
    pub const fn level_alignment(self) -> u64 {
        let b = self.block_bytes() as u64;
        // Block sizes are 1, 4, 8 or 16: lcm with 4 is the larger of the two.
        if b < 4 { 4 } else { b }
    }

    /// Bytes of one mip level of a `width`x`height` base: whole blocks,
    /// `ceil(w/bw) * ceil(h/bh) * block_bytes`, each side at least one block.
    #[must_use]
    pub fn level_bytes(self, width: u32, height: u32, level: u32) -> u64 {
        let (w, h) = level_extent(width, height, level);
        let (bw, bh) = self.block_dims();
        u64::from(w.div_ceil(bw)) * u64::from(h.div_ceil(bh)) * u64::from(self.block_bytes())
    }
}

/// Extent of mip `level` of a `width`x`height` base: each side halved and
/// rounded down per level, never below 1.
#[must_use]
pub fn level_extent(width: u32, height: u32, level: u32) -> (u32, u32) {
    let shrink = |v: u32| v.checked_shr(level).unwrap_or(0).max(1);
    (shrink(width), shrink(height))
}

/// Most mip levels a `width`x`height` base can have:
/// `floor(log2(max(width, height))) + 1`, and 0 for an empty size.
#[must_use]
pub fn max_mip_count(width: u32, height: u32) -> u32 {
    let m = width.max(height);
    if m == 0 { 0 } else { m.ilog2() + 1 }
}

/// Checks a texture's size and mip count against the player's limits:
/// each side in `1..=MAX_TEXTURE_SIZE`, `1..=max_mip_count` levels.
pub fn check_texture_extent(width: u32, height: u32, mips: u32) -> Result<(), PackageError> {
    if width == 0 || height == 0 || width > MAX_TEXTURE_SIZE || height > MAX_TEXTURE_SIZE {
        return Err(PackageError::TextureSize {
            width,
            height,
            max: MAX_TEXTURE_SIZE,
        });
    }
    let max = max_mip_count(width, height);
    if mips == 0 || mips > max {
        return Err(PackageError::MipCount {
            mips,
            width,
            height,
            max,
        });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn vk_numbers_round_trip_and_are_distinct() {
        for f in TextureFormat::ALL {
            assert_eq!(TextureFormat::from_vk_format(f.vk_format()), Some(f));
        }
        let mut v: Vec<u32> = TextureFormat::ALL.iter().map(|f| f.vk_format()).collect();
        v.sort_unstable();
        v.dedup();
        assert_eq!(v.len(), TextureFormat::ALL.len());
        assert_eq!(TextureFormat::from_vk_format(0), None);
        assert_eq!(TextureFormat::Bc7Srgb.vk_format(), 146);
        assert_eq!(TextureFormat::Etc2Rgb8Srgb.vk_format(), 148);
        assert_eq!(TextureFormat::Astc4x4Srgb.vk_format(), 158);
        assert_eq!(TextureFormat::R8Uint.vk_format(), 13);
        assert_eq!(TextureFormat::Astc6x6Srgb.vk_format(), 166);
        assert_eq!(TextureFormat::Astc6x6Unorm.vk_format(), 165);
        assert_eq!(TextureFormat::Astc8x8Srgb.vk_format(), 172);
        assert_eq!(TextureFormat::Astc8x8Unorm.vk_format(), 171);
    }

    #[test]
    fn block_arithmetic_of_large_astc_blocks() {
        use TextureFormat::{Astc6x6Srgb, Astc6x6Unorm, Astc8x8Srgb, Astc8x8Unorm};
        assert_eq!(Astc6x6Srgb.block_dims(), (6, 6));
        assert_eq!(Astc8x8Unorm.block_dims(), (8, 8));
        assert!(Astc6x6Unorm.is_block_compressed() && Astc8x8Srgb.is_srgb());
        assert!(!Astc6x6Unorm.is_srgb());
        // 1024 = 170·6 + 4: 171 blocks per side, the last one partly outside.
        assert_eq!(Astc6x6Srgb.level_bytes(1024, 1024, 0), 171 * 171 * 16);
        assert_eq!(Astc8x8Srgb.level_bytes(1024, 1024, 0), 128 * 128 * 16);
        // Level 1 is 512²: 86 and 64 blocks per side.
        assert_eq!(Astc6x6Unorm.level_bytes(1024, 1024, 1), 86 * 86 * 16);
        assert_eq!(Astc8x8Unorm.level_bytes(1024, 1024, 1), 64 * 64 * 16);
        // Levels smaller than a block take one block.
        assert_eq!(Astc8x8Srgb.level_bytes(1024, 1024, 8), 16); // 4x4
        assert_eq!(Astc6x6Srgb.level_bytes(10, 7, 0), 2 * 2 * 16);
        assert_eq!(Astc6x6Srgb.level_alignment(), 16);
        assert!((Astc6x6Srgb.bits_per_texel() - 128.0 / 36.0).abs() < 1e-9);
        assert_eq!(Astc8x8Srgb.bits_per_texel(), 2.0);
        assert_eq!(TextureFormat::Bc7Srgb.bits_per_texel(), 8.0);
        assert_eq!(TextureFormat::Etc2Rgb8Srgb.bits_per_texel(), 4.0);
    }

    #[test]
    fn block_arithmetic_of_compressed_formats() {
        // 256x256 base: 64x64 blocks.
        assert_eq!(
            TextureFormat::Bc7Srgb.level_bytes(256, 256, 0),
            64 * 64 * 16
        );
        assert_eq!(
            TextureFormat::Astc4x4Srgb.level_bytes(256, 256, 0),
            64 * 64 * 16
        );
        assert_eq!(
            TextureFormat::Etc2Rgba8Srgb.level_bytes(256, 256, 0),
            64 * 64 * 16
        );
        assert_eq!(
            TextureFormat::Etc2Rgb8Srgb.level_bytes(256, 256, 0),
            64 * 64 * 8
        );
        // Levels below one block still take one whole block.
        assert_eq!(TextureFormat::Bc7Srgb.level_bytes(256, 256, 7), 16); // 2x2
        assert_eq!(TextureFormat::Bc7Srgb.level_bytes(256, 256, 8), 16); // 1x1
        assert_eq!(TextureFormat::Etc2Rgb8Srgb.level_bytes(256, 256, 8), 8);
        // Non-multiple-of-4 sizes round up to whole blocks: 10x6 is 3x2 blocks.
        assert_eq!(
            TextureFormat::Astc4x4Unorm.level_bytes(10, 6, 0),
            3 * 2 * 16
        );
        assert_eq!(
            TextureFormat::Etc2Rgb8Unorm.level_bytes(10, 6, 0),
            3 * 2 * 8
        );
        // Raw formats: a pixel is a block.
        assert_eq!(TextureFormat::Rgba8Srgb.level_bytes(10, 6, 1), 5 * 3 * 4);
        assert_eq!(TextureFormat::R8Uint.level_bytes(10, 6, 3), 1);
        assert_eq!(TextureFormat::Rgba16Float.level_bytes(4, 4, 0), 16 * 8);
    }

    #[test]
    fn alignment_is_lcm_of_block_size_and_four() {
        assert_eq!(TextureFormat::R8Uint.level_alignment(), 4);
        assert_eq!(TextureFormat::Rgba8Srgb.level_alignment(), 4);
        assert_eq!(TextureFormat::Etc2Rgb8Srgb.level_alignment(), 8);
        assert_eq!(TextureFormat::Bc7Srgb.level_alignment(), 16);
    }

    #[test]
    fn mip_counts_and_extents() {
        assert_eq!(max_mip_count(1, 1), 1);
        assert_eq!(max_mip_count(2048, 2048), 12);
        assert_eq!(max_mip_count(2048, 3), 12);
        assert_eq!(max_mip_count(5, 3), 3);
        assert_eq!(max_mip_count(0, 7), 3);
        assert_eq!(max_mip_count(0, 0), 0);
        assert_eq!(level_extent(5, 3, 1), (2, 1));
        assert_eq!(level_extent(5, 3, 2), (1, 1));
        assert_eq!(level_extent(5, 3, 40), (1, 1));
    }

    #[test]
    fn extent_limits() {
        assert!(check_texture_extent(2048, 2048, 12).is_ok());
        assert!(matches!(
            check_texture_extent(4096, 16, 1),
            Err(PackageError::TextureSize { width: 4096, .. })
        ));
        assert!(matches!(
            check_texture_extent(0, 16, 1),
            Err(PackageError::TextureSize { width: 0, .. })
        ));
        assert!(matches!(
            check_texture_extent(16, 16, 6),
            Err(PackageError::MipCount {
                mips: 6,
                max: 5,
                ..
            })
        ));
        assert!(matches!(
            check_texture_extent(16, 16, 0),
            Err(PackageError::MipCount { mips: 0, .. })
        ));
    }
}
