//! A minimal KTX 2.0 writer and reader for one 2D texture with a mip chain.
//!
//! What it writes (KTX 2.0 specification, "File Structure"): the 12-byte
//! identifier `«KTX 20»\r\n\x1A\n`; the header (`vkFormat`, `typeSize`,
//! `pixelWidth`, `pixelHeight`, `pixelDepth` 0, `layerCount` 0, `faceCount`
//! 1, `levelCount`, `supercompressionScheme` 0, or 3 for zlib); the index (DFD, key/value
//! and supercompression global data offsets and lengths); the level index,
//! base level first; a basic Data Format Descriptor for the format (Khronos
//! Data Format 1.3 block, version 2); one `KTXwriter` key/value entry; and
//! the mip levels, **smallest first**, each aligned to
//! `lcm(texel block size, 4)` with zero `mipPadding` (byte-aligned and
//! each a zlib stream of its payload under scheme 3,
//! [`Supercompression::Zlib`]).
//!
//! The writer takes level payloads already encoded (raw pixels or compressed
//! blocks); encoders are not part of this crate. The reader accepts any file
//! of that shape (other writers' key/value data included) and checks every
//! offset and length before slicing.

use crate::PackageError;
use crate::format::{TextureFormat, check_texture_extent, level_extent};

/// The KTX 2.0 file identifier.
pub const KTX2_IDENTIFIER: [u8; 12] = [
    0xAB, 0x4B, 0x54, 0x58, 0x20, 0x32, 0x30, 0xBB, 0x0D, 0x0A, 0x1A, 0x0A,
];

/// Identifier, header (9 × u32) and index (4 × u32 + 2 × u64).
const FIXED_BYTES: usize = 12 + 9 * 4 + 4 * 4 + 2 * 8;
/// One level index entry: byteOffset, byteLength, uncompressedByteLength.
const LEVEL_ENTRY_BYTES: usize = 24;
/// The basic descriptor block without samples.
const BASIC_BLOCK_BYTES: usize = 24;
/// One sample of a basic descriptor block.
const SAMPLE_BYTES: usize = 16;
/// `KHR_DF_VERSIONNUMBER_1_3`.
const DFD_VERSION: u32 = 2;
/// `KHR_DF_PRIMARIES_BT709`.
const PRIMARIES_BT709: u32 = 1;
/// `KHR_DF_TRANSFER_LINEAR`.
const TRANSFER_LINEAR: u32 = 1;
/// `KHR_DF_TRANSFER_SRGB`.
const TRANSFER_SRGB: u32 = 2;
/// `KHR_DF_SAMPLE_DATATYPE_LINEAR`: set on the alpha sample of sRGB formats.
const QUALIFIER_LINEAR: u8 = 0x10;
/// `KHR_DF_SAMPLE_DATATYPE_SIGNED | KHR_DF_SAMPLE_DATATYPE_FLOAT`.
const QUALIFIER_SIGNED_FLOAT: u8 = 0xC0;
/// `KHR_DF_CHANNEL_RGBSDA_ALPHA` (also `KHR_DF_CHANNEL_ETC2_ALPHA`).
const CHANNEL_ALPHA: u8 = 15;
/// `KHR_DF_CHANNEL_ETC2_COLOR`.
const CHANNEL_ETC2_COLOR: u8 = 2;

/// The value of the `KTXwriter` key this crate writes.
const WRITER: &str = concat!("fvv-package ", env!("CARGO_PKG_VERSION"));

/// One sample of a basic Data Format Descriptor block.
#[derive(Debug, Clone, Copy)]
struct Sample {
    bit_offset: u16,
    /// Bit length minus one, as stored.
    bit_length: u8,
    /// Channel id in the low nibble, qualifiers in the high one.
    channel_type: u8,
    lower: u32,
    upper: u32,
}

/// A parsed KTX2 texture: its format, base size and level payloads, which
/// borrow from the file's bytes. `levels[0]` is the base level.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Ktx2View<'a> {
    /// Texture format from `vkFormat`.
    pub format: TextureFormat,
    /// Base level width in pixels.
    pub width: u32,
    /// Base level height in pixels.
    pub height: u32,
    /// Level payloads as stored (zlib streams when `supercompression` is
    /// [`Supercompression::Zlib`]), base level first; [`Ktx2View::level`]
    /// gives them as the GPU takes them.
    pub levels: Vec<&'a [u8]>,
    /// How the payloads are stored.
    pub supercompression: Supercompression,
}

impl Ktx2View<'_> {
    /// Level `index`'s payload as the GPU takes it: inflated (to exactly
    /// the size its format and extent need, never more) where the file is
    /// supercompressed.
    pub fn level(&self, index: usize) -> Result<std::borrow::Cow<'_, [u8]>, PackageError> {
        let stored = self
            .levels
            .get(index)
            .ok_or_else(|| bad(format!("no level {index} of {}", self.levels.len())))?;
        let expected = self
            .format
            .level_bytes(self.width, self.height, index as u32);
        unpack_level(stored, self.supercompression, index, expected)
    }
}

/// A stored level payload as the GPU takes it, `expected` bytes long.
pub(crate) fn unpack_level(
    stored: &[u8],
    supercompression: Supercompression,
    index: usize,
    expected: u64,
) -> Result<std::borrow::Cow<'_, [u8]>, PackageError> {
    match supercompression {
        Supercompression::None => Ok(stored.into()),
        Supercompression::Zlib => {
            // The limit caps what a hostile stream can make us allocate.
            let out =
                miniz_oxide::inflate::decompress_to_vec_zlib_with_limit(stored, expected as usize)
                    .map_err(|e| {
                        bad(format!("level {index}: zlib stream does not inflate: {e}"))
                    })?;
            if out.len() as u64 != expected {
                return Err(bad(format!(
                    "level {index} inflates to {} bytes, {expected} expected",
                    out.len()
                )));
            }
            Ok(out.into())
        }
    }
}

fn rgba_samples(bits: u8, qualifier: u8, lower: u32, upper: u32, srgb: bool) -> Vec<Sample> {
    [0u8, 1, 2, CHANNEL_ALPHA]
        .iter()
        .enumerate()
        .map(|(i, &ch)| {
            let linear_alpha = if srgb && ch == CHANNEL_ALPHA {
                QUALIFIER_LINEAR
            } else {
                0
            };
            Sample {
                bit_offset: u16::from(bits) * i as u16,
                bit_length: bits - 1,
                channel_type: ch | qualifier | linear_alpha,
                lower,
                upper,
            }
        })
        .collect()
}

/// The samples of a format's basic descriptor block, as KDFS defines them.
fn samples(format: TextureFormat) -> Vec<Sample> {
    let block = |bits: u8, channel: u8, bit_offset: u16| Sample {
        bit_offset,
        bit_length: bits - 1,
        channel_type: channel,
        lower: 0,
        upper: u32::MAX,
    };
    let srgb_alpha = if format.is_srgb() {
        QUALIFIER_LINEAR
    } else {
        0
    };
    match format {
        TextureFormat::Rgba8Srgb => rgba_samples(8, 0, 0, 255, true),
        TextureFormat::Rgba8Unorm => rgba_samples(8, 0, 0, 255, false),
        TextureFormat::R8Unorm => vec![Sample {
            bit_offset: 0,
            bit_length: 7,
            channel_type: 0,
            lower: 0,
            upper: 255,
        }],
        // Unnormalised integers: sampleUpper 1 (KDFS: "1" for integer formats).
        TextureFormat::R8Uint => vec![Sample {
            bit_offset: 0,
            bit_length: 7,
            channel_type: 0,
            lower: 0,
            upper: 1,
        }],
        TextureFormat::Rgba16Float => rgba_samples(
            16,
            QUALIFIER_SIGNED_FLOAT,
            (-1.0f32).to_bits(),
            1.0f32.to_bits(),
            false,
        ),
        TextureFormat::Bc7Srgb | TextureFormat::Bc7Unorm => vec![block(128, 0, 0)],
        TextureFormat::Etc2Rgb8Srgb | TextureFormat::Etc2Rgb8Unorm => {
            vec![block(64, CHANNEL_ETC2_COLOR, 0)]
        }
        TextureFormat::Etc2Rgba8Srgb | TextureFormat::Etc2Rgba8Unorm => vec![
            block(64, CHANNEL_ALPHA | srgb_alpha, 0),
            block(64, CHANNEL_ETC2_COLOR, 64),
        ],
        TextureFormat::Astc4x4Srgb
        | TextureFormat::Astc4x4Unorm
        | TextureFormat::Astc6x6Srgb
        | TextureFormat::Astc6x6Unorm
        | TextureFormat::Astc8x8Srgb
        | TextureFormat::Astc8x8Unorm => vec![block(128, 0, 0)],
    }
}

/// `(colorPrimaries, transferFunction)` of a format's descriptor.
fn primaries_transfer(format: TextureFormat) -> (u32, u32) {
    if format.is_integer() {
        // KTX2: integer formats must leave both unspecified.
        (0, 0)
    } else if format.is_srgb() {
        (PRIMARIES_BT709, TRANSFER_SRGB)
    } else {
        (PRIMARIES_BT709, TRANSFER_LINEAR)
    }
}

/// The whole Data Format Descriptor (`dfdTotalSize` and one basic block).
fn dfd_bytes(format: TextureFormat) -> Vec<u8> {
    let samples = samples(format);
    let block_size = BASIC_BLOCK_BYTES + SAMPLE_BYTES * samples.len();
    let total = 4 + block_size;
    let (bw, bh) = format.block_dims();
    let (primaries, transfer) = primaries_transfer(format);
    let mut out = Vec::with_capacity(total);
    let mut word = |w: u32| out.extend_from_slice(&w.to_le_bytes());
    word(total as u32);
    // vendorId 0 (Khronos) and descriptorType 0 (basic).
    word(0);
    word(DFD_VERSION | ((block_size as u32) << 16));
    // flags 0: alpha straight.
    word(format.color_model() as u32 | (primaries << 8) | (transfer << 16));
    // texelBlockDimension0..3, each stored minus one.
    word((bw - 1) | ((bh - 1) << 8));
    // bytesPlane0 = bytes per block; planes 1..7 unused.
    word(format.block_bytes());
    word(0);
    for s in samples {
        word(
            u32::from(s.bit_offset)
                | (u32::from(s.bit_length) << 16)
                | (u32::from(s.channel_type) << 24),
        );
        word(0); // samplePosition0..3
        word(s.lower);
        word(s.upper);
    }
    out
}

/// The key/value data: one `KTXwriter` entry and its padding.
fn kvd_bytes() -> Vec<u8> {
    let mut kv = Vec::new();
    kv.extend_from_slice(b"KTXwriter\0");
    kv.extend_from_slice(WRITER.as_bytes());
    kv.push(0);
    let mut out = Vec::with_capacity(4 + kv.len() + 3);
    out.extend_from_slice(&(kv.len() as u32).to_le_bytes());
    out.extend_from_slice(&kv);
    while out.len() % 4 != 0 {
        out.push(0);
    }
    out
}

fn align_up(v: u64, a: u64) -> u64 {
    v.div_ceil(a) * a
}

/// How a KTX2 file stores its level payloads (`supercompressionScheme`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Supercompression {
    /// Scheme 0: payloads as the GPU takes them.
    #[default]
    None,
    /// Scheme 3: each level a zlib stream (RFC 1950) of its payload. Block
    /// data of texels nobody reads (gutters, texels no camera sees, filled
    /// with one colour per block by the exporter) shrinks to almost
    /// nothing; the player inflates a level before upload.
    Zlib,
}

impl Supercompression {
    /// The header's `supercompressionScheme` value.
    #[must_use]
    pub const fn scheme(self) -> u32 {
        match self {
            Self::None => 0,
            Self::Zlib => 3,
        }
    }
}

/// zlib level the writer uses: close to the best ratio on block data at a
/// fraction of level 9's time.
const ZLIB_LEVEL: u8 = 6;

/// Writes a KTX2 file for one 2D texture. `levels[0]` is the base level;
/// each payload must have exactly the size its format and extent need
/// ([`TextureFormat::level_bytes`]). Levels are stored smallest first.
pub fn write_ktx2(
    format: TextureFormat,
    width: u32,
    height: u32,
    levels: &[&[u8]],
) -> Result<Vec<u8>, PackageError> {
    write_ktx2_with(format, width, height, levels, Supercompression::None)
}

/// [`write_ktx2`] with the level payloads stored as `supercompression` says.
pub fn write_ktx2_with(
    format: TextureFormat,
    width: u32,
    height: u32,
    levels: &[&[u8]],
    supercompression: Supercompression,
) -> Result<Vec<u8>, PackageError> {
    let count = u32::try_from(levels.len()).unwrap_or(u32::MAX);
    check_texture_extent(width, height, count)?;
    for (i, level) in levels.iter().enumerate() {
        let expected = format.level_bytes(width, height, i as u32);
        if level.len() as u64 != expected {
            let (w, h) = level_extent(width, height, i as u32);
            return Err(PackageError::LevelSize {
                level: i as u32,
                width: w,
                height: h,
                size: level.len() as u64,
                expected,
            });
        }
    }
    let stored: Vec<std::borrow::Cow<'_, [u8]>> = match supercompression {
        Supercompression::None => levels.iter().map(|l| (*l).into()).collect(),
        Supercompression::Zlib => levels
            .iter()
            .map(|l| miniz_oxide::deflate::compress_to_vec_zlib(l, ZLIB_LEVEL).into())
            .collect(),
    };
    let dfd = dfd_bytes(format);
    let kvd = kvd_bytes();
    let dfd_offset = FIXED_BYTES + LEVEL_ENTRY_BYTES * levels.len();
    let kvd_offset = dfd_offset + dfd.len();
    let mut data_start = (kvd_offset + kvd.len()) as u64;
    // Supercompressed levels are byte-aligned (KTX 2.0, "mipPadding").
    let align = match supercompression {
        Supercompression::None => format.level_alignment(),
        Supercompression::Zlib => 1,
    };
    // Offsets, smallest level (last index) first in the file.
    let mut offsets = vec![0u64; levels.len()];
    for (i, level) in stored.iter().enumerate().rev() {
        let offset = align_up(data_start, align);
        offsets[i] = offset;
        data_start = offset + level.len() as u64;
    }
    let mut out = Vec::with_capacity(data_start as usize);
    out.extend_from_slice(&KTX2_IDENTIFIER);
    for w in [
        format.vk_format(),
        format.type_size(),
        width,
        height,
        0, // pixelDepth: 2D
        0, // layerCount: not an array
        1, // faceCount: not a cubemap
        count,
        supercompression.scheme(),
        dfd_offset as u32,
        dfd.len() as u32,
        kvd_offset as u32,
        kvd.len() as u32,
    ] {
        out.extend_from_slice(&w.to_le_bytes());
    }
    out.extend_from_slice(&0u64.to_le_bytes()); // sgdByteOffset
    out.extend_from_slice(&0u64.to_le_bytes()); // sgdByteLength
    for ((level, raw), &offset) in stored.iter().zip(levels).zip(&offsets) {
        out.extend_from_slice(&offset.to_le_bytes());
        out.extend_from_slice(&(level.len() as u64).to_le_bytes());
        out.extend_from_slice(&(raw.len() as u64).to_le_bytes());
    }
    out.extend_from_slice(&dfd);
    out.extend_from_slice(&kvd);
    for (i, level) in stored.iter().enumerate().rev() {
        out.resize(offsets[i] as usize, 0);
        out.extend_from_slice(level);
    }
    Ok(out)
}

fn bad(msg: impl Into<String>) -> PackageError {
    PackageError::Ktx2(msg.into())
}

fn u32_at(bytes: &[u8], at: usize) -> Result<u32, PackageError> {
    bytes
        .get(at..at + 4)
        .and_then(|b| b.try_into().ok())
        .map(u32::from_le_bytes)
        .ok_or_else(|| bad(format!("file ends before byte {}", at + 4)))
}

fn u64_at(bytes: &[u8], at: usize) -> Result<u64, PackageError> {
    bytes
        .get(at..at + 8)
        .and_then(|b| b.try_into().ok())
        .map(u64::from_le_bytes)
        .ok_or_else(|| bad(format!("file ends before byte {}", at + 8)))
}

/// Checks that `offset + len` lies inside a file of `file_len` bytes.
fn range(
    what: &str,
    offset: u64,
    len: u64,
    file_len: usize,
) -> Result<(usize, usize), PackageError> {
    let end = offset
        .checked_add(len)
        .filter(|&e| e <= file_len as u64)
        .ok_or_else(|| {
            bad(format!(
                "{what} at {offset}+{len} runs past the end of the {file_len}-byte file"
            ))
        })?;
    Ok((offset as usize, end as usize))
}

/// Checks the first basic descriptor block against the format.
fn check_dfd(dfd: &[u8], format: TextureFormat) -> Result<(), PackageError> {
    let total = u32_at(dfd, 0)? as usize;
    if total != dfd.len() {
        return Err(bad(format!(
            "dfdTotalSize {total} differs from dfdByteLength {}",
            dfd.len()
        )));
    }
    let vendor_type = u32_at(dfd, 4)?;
    if vendor_type != 0 {
        return Err(bad(format!(
            "first descriptor block is not a Khronos basic block (word {vendor_type:#x})"
        )));
    }
    let version_size = u32_at(dfd, 8)?;
    let block_size = (version_size >> 16) as usize;
    if version_size & 0xFFFF != DFD_VERSION {
        return Err(bad(format!(
            "basic descriptor block version {} is not 2",
            version_size & 0xFFFF
        )));
    }
    if block_size < BASIC_BLOCK_BYTES
        || !(block_size - BASIC_BLOCK_BYTES).is_multiple_of(SAMPLE_BYTES)
        || 4 + block_size > dfd.len()
    {
        return Err(bad(format!(
            "descriptor block size {block_size} does not fit the {}-byte DFD",
            dfd.len()
        )));
    }
    let model = u32_at(dfd, 12)?;
    if model & 0xFF != format.color_model() as u32 {
        return Err(bad(format!(
            "DFD colour model {} does not match {format:?} (expected {})",
            model & 0xFF,
            format.color_model() as u32
        )));
    }
    let transfer = (model >> 16) & 0xFF;
    if format.is_srgb() != (transfer == TRANSFER_SRGB) {
        return Err(bad(format!(
            "DFD transfer function {transfer} does not match {format:?}"
        )));
    }
    let (bw, bh) = format.block_dims();
    let dims = u32_at(dfd, 16)?;
    if dims & 0xFF != bw - 1 || (dims >> 8) & 0xFF != bh - 1 {
        return Err(bad(format!(
            "DFD texel block {}x{} does not match {format:?} ({bw}x{bh})",
            (dims & 0xFF) + 1,
            ((dims >> 8) & 0xFF) + 1
        )));
    }
    let bytes = u32_at(dfd, 20)? & 0xFF;
    if bytes != format.block_bytes() {
        return Err(bad(format!(
            "DFD bytesPlane0 {bytes} does not match {format:?} ({})",
            format.block_bytes()
        )));
    }
    Ok(())
}

/// Parses and checks a KTX2 file of one 2D texture without copying its
/// levels. Rejects, with a message naming the field: a wrong identifier,
/// formats other than [`TextureFormat`]'s, a wrong `typeSize`, arrays,
/// cubemaps and 3D textures, supercompression other than zlib, sizes outside the player's
/// limits, too many levels, a descriptor that does not match the format,
/// and any level that is out of the file, misaligned, of the wrong size,
/// overlapping another or not stored smallest first.
pub fn parse_ktx2(bytes: &[u8]) -> Result<Ktx2View<'_>, PackageError> {
    let layout = parse_layout(bytes)?;
    Ok(Ktx2View {
        format: layout.format,
        width: layout.width,
        height: layout.height,
        levels: layout.levels.into_iter().map(|r| &bytes[r]).collect(),
        supercompression: layout.supercompression,
    })
}

/// What [`parse_ktx2`] finds, with level byte ranges instead of slices.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) struct Ktx2Layout {
    pub format: TextureFormat,
    pub width: u32,
    pub height: u32,
    /// Byte range of each level in the file, base level first.
    pub levels: Vec<std::ops::Range<usize>>,
    /// How the levels are stored.
    pub supercompression: Supercompression,
}

/// [`parse_ktx2`]'s checks, returning where the levels are.
pub(crate) fn parse_layout(bytes: &[u8]) -> Result<Ktx2Layout, PackageError> {
    if bytes.len() < FIXED_BYTES {
        return Err(bad(format!(
            "file is {} bytes, shorter than the {FIXED_BYTES}-byte header",
            bytes.len()
        )));
    }
    if bytes[..12] != KTX2_IDENTIFIER {
        return Err(bad("missing the «KTX 20» identifier"));
    }
    let field = |i: usize| u32_at(bytes, 12 + 4 * i);
    let vk = field(0)?;
    let format = TextureFormat::from_vk_format(vk)
        .ok_or_else(|| bad(format!("vkFormat {vk} is not a format a package holds")))?;
    let type_size = field(1)?;
    if type_size != format.type_size() {
        return Err(bad(format!(
            "typeSize {type_size} is wrong for {format:?} (expected {})",
            format.type_size()
        )));
    }
    let (width, height, depth, layers, faces) =
        (field(2)?, field(3)?, field(4)?, field(5)?, field(6)?);
    if depth != 0 || layers != 0 || faces != 1 {
        return Err(bad(format!(
            "only plain 2D textures are read (pixelDepth {depth}, layerCount {layers}, faceCount {faces})"
        )));
    }
    let level_count = match field(7)? {
        0 if format.is_block_compressed() => {
            return Err(bad(
                "levelCount 0 is not allowed for block-compressed formats",
            ));
        }
        // levelCount 0 means "base level only, generate the rest".
        0 => 1,
        n => n,
    };
    check_texture_extent(width, height, level_count)?;
    let supercompression = match field(8)? {
        0 => Supercompression::None,
        3 => Supercompression::Zlib,
        scheme => {
            return Err(bad(format!(
                "supercompressionScheme {scheme} is not supported (only 0, none, and 3, zlib)"
            )));
        }
    };
    let (dfd_offset, dfd_len) = (field(9)?, field(10)?);
    let (kvd_offset, kvd_len) = (field(11)?, field(12)?);
    let sgd_len = u64_at(bytes, 12 + 4 * 13 + 8)?;
    if sgd_len != 0 {
        return Err(bad(format!(
            "{sgd_len} bytes of supercompression global data without supercompression"
        )));
    }
    let index_end = FIXED_BYTES + LEVEL_ENTRY_BYTES * level_count as usize;
    if index_end > bytes.len() {
        return Err(bad(format!(
            "level index of {level_count} levels runs past the end of the {}-byte file",
            bytes.len()
        )));
    }
    let (dfd_start, dfd_end) = range("DFD", dfd_offset.into(), dfd_len.into(), bytes.len())?;
    if dfd_start < index_end {
        return Err(bad(format!(
            "DFD at {dfd_start} overlaps the level index (which ends at {index_end})"
        )));
    }
    check_dfd(&bytes[dfd_start..dfd_end], format)?;
    let mut meta_end = dfd_end;
    if kvd_len > 0 {
        let (kvd_start, kvd_end) = range(
            "key/value data",
            kvd_offset.into(),
            kvd_len.into(),
            bytes.len(),
        )?;
        if kvd_start < dfd_end {
            return Err(bad("key/value data overlaps the DFD"));
        }
        meta_end = kvd_end;
    }
    let align = match supercompression {
        Supercompression::None => format.level_alignment(),
        Supercompression::Zlib => 1,
    };
    let mut levels = Vec::with_capacity(level_count as usize);
    // The level stored just after this one (the next smaller level sits before it).
    let mut prev_start: Option<usize> = None;
    for p in 0..level_count as usize {
        let at = FIXED_BYTES + LEVEL_ENTRY_BYTES * p;
        let (offset, len, ulen) = (
            u64_at(bytes, at)?,
            u64_at(bytes, at + 8)?,
            u64_at(bytes, at + 16)?,
        );
        let expected = format.level_bytes(width, height, p as u32);
        let stored_ok = match supercompression {
            Supercompression::None => len == expected,
            // A zlib stream is at least its 2-byte header and 4-byte check.
            Supercompression::Zlib => len >= 6,
        };
        if !stored_ok || ulen != expected {
            let (w, h) = level_extent(width, height, p as u32);
            return Err(PackageError::LevelSize {
                level: p as u32,
                width: w,
                height: h,
                size: if stored_ok { ulen } else { len },
                expected,
            });
        }
        if offset % align != 0 {
            return Err(bad(format!(
                "level {p} at {offset} is not aligned to {align} bytes"
            )));
        }
        let (start, end) = range(&format!("level {p}"), offset, len, bytes.len())?;
        if start < meta_end {
            return Err(bad(format!(
                "level {p} at {start} overlaps the header data (which ends at {meta_end})"
            )));
        }
        if let Some(larger_start) = prev_start
            && end > larger_start
        {
            return Err(bad(format!(
                "level {p} is not stored before level {} (levels go smallest first)",
                p - 1
            )));
        }
        prev_start = Some(start);
        levels.push(start..end);
    }
    Ok(Ktx2Layout {
        format,
        width,
        height,
        levels,
        supercompression,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn chain(format: TextureFormat, w: u32, h: u32, mips: u32) -> Vec<Vec<u8>> {
        (0..mips)
            .map(|l| {
                let n = format.level_bytes(w, h, l) as usize;
                (0..n).map(|i| (i * 7 + l as usize * 31) as u8).collect()
            })
            .collect()
    }

    fn write(format: TextureFormat, w: u32, h: u32, levels: &[Vec<u8>]) -> Vec<u8> {
        let refs: Vec<&[u8]> = levels.iter().map(Vec::as_slice).collect();
        write_ktx2(format, w, h, &refs).expect("valid texture")
    }

    #[test]
    fn rgba8_srgb_round_trip_with_mips() {
        let levels = chain(TextureFormat::Rgba8Srgb, 8, 4, 4);
        let file = write(TextureFormat::Rgba8Srgb, 8, 4, &levels);
        let view = parse_ktx2(&file).expect("parses");
        assert_eq!(view.format, TextureFormat::Rgba8Srgb);
        assert_eq!((view.width, view.height), (8, 4));
        assert_eq!(view.levels.len(), 4);
        for (got, want) in view.levels.iter().zip(&levels) {
            assert_eq!(*got, want.as_slice());
        }
    }

    #[test]
    fn r8_uint_round_trip_odd_size() {
        let levels = chain(TextureFormat::R8Uint, 5, 3, 3);
        let file = write(TextureFormat::R8Uint, 5, 3, &levels);
        let view = parse_ktx2(&file).expect("parses");
        assert_eq!(view.format, TextureFormat::R8Uint);
        assert_eq!(
            view.levels,
            levels.iter().map(Vec::as_slice).collect::<Vec<_>>()
        );
        // Level sizes 15, 2, 1 bytes: each stored at a multiple of 4.
        for p in 0..3 {
            let off = u64_at(&file, FIXED_BYTES + 24 * p).expect("entry");
            assert_eq!(off % 4, 0);
        }
    }

    #[test]
    fn header_fields_are_spec_values() {
        let levels = chain(TextureFormat::Rgba8Srgb, 4, 4, 3);
        let file = write(TextureFormat::Rgba8Srgb, 4, 4, &levels);
        assert_eq!(&file[..12], b"\xABKTX 20\xBB\r\n\x1A\n");
        let f = |i: usize| u32_at(&file, 12 + 4 * i).expect("field");
        assert_eq!(f(0), 43); // vkFormat
        assert_eq!(f(1), 1); // typeSize
        assert_eq!(
            (f(2), f(3), f(4), f(5), f(6), f(7), f(8)),
            (4, 4, 0, 0, 1, 3, 0)
        );
        // DFD right after a 3-entry level index; 4 samples: 4 + 24 + 64 bytes.
        assert_eq!(f(9) as usize, FIXED_BYTES + 3 * 24);
        assert_eq!(f(10), 92);
        // dfdTotalSize == kvdByteOffset - dfdByteOffset.
        assert_eq!(f(11) - f(9), f(10));
        let dfd = &file[f(9) as usize..][..92];
        assert_eq!(u32_at(dfd, 0).expect("total"), 92);
        assert_eq!(u32_at(dfd, 8).expect("version"), 2 | (88 << 16));
        assert_eq!(u32_at(dfd, 12).expect("model"), 1 | (1 << 8) | (2 << 16));
        // The alpha sample (4th) is channel 15 with the linear qualifier.
        let alpha = u32_at(dfd, 28 + 3 * 16).expect("sample");
        assert_eq!(alpha >> 24, 0x1F);
        assert_eq!((alpha >> 16) & 0xFF, 7);
        assert_eq!(alpha & 0xFFFF, 24);
        // Levels smallest first: level 2 (1x1) before level 1 before level 0.
        let off = |p: usize| u64_at(&file, FIXED_BYTES + 24 * p).expect("entry");
        assert!(off(2) < off(1) && off(1) < off(0));
        assert_eq!(off(0) as usize + 64, file.len());
        // The KTXwriter key is there.
        let kvd = &file[f(11) as usize..][..f(12) as usize];
        assert_eq!(&kvd[4..14], b"KTXwriter\0");
    }

    #[test]
    fn integer_format_has_unspecified_colour_space() {
        let levels = chain(TextureFormat::R8Uint, 2, 2, 1);
        let file = write(TextureFormat::R8Uint, 2, 2, &levels);
        let dfd_off = u32_at(&file, 12 + 36).expect("dfd") as usize;
        let model = u32_at(&file, dfd_off + 12).expect("model");
        assert_eq!(model, 1); // RGBSDA, primaries 0, transfer 0
        let upper = u32_at(&file, dfd_off + 28 + 12).expect("upper");
        assert_eq!(upper, 1);
    }

    #[test]
    fn block_formats_round_trip_with_block_sizes() {
        for (format, block) in [
            (TextureFormat::Bc7Srgb, 16),
            (TextureFormat::Astc4x4Srgb, 16),
            (TextureFormat::Etc2Rgba8Srgb, 16),
            (TextureFormat::Etc2Rgb8Srgb, 8),
        ] {
            let levels = chain(format, 16, 8, 5);
            assert_eq!(levels[0].len(), 4 * 2 * block);
            assert_eq!(levels[4].len(), block); // 1x1 is still one block
            let file = write(format, 16, 8, &levels);
            let view = parse_ktx2(&file).expect("parses");
            assert_eq!(view.format, format);
            assert_eq!(view.levels.len(), 5);
            for p in 0..5 {
                let off = u64_at(&file, FIXED_BYTES + 24 * p).expect("entry");
                assert_eq!(off % format.level_alignment(), 0, "{format:?} level {p}");
            }
            let dfd_off = u32_at(&file, 12 + 36).expect("dfd") as usize;
            assert_eq!(u32_at(&file, dfd_off + 16).expect("dims"), 3 | (3 << 8));
            assert_eq!(u32_at(&file, dfd_off + 20).expect("bytes"), block as u32);
        }
    }

    #[test]
    fn large_astc_blocks_round_trip_with_their_dimensions() {
        for (format, side) in [
            (TextureFormat::Astc6x6Srgb, 6u32),
            (TextureFormat::Astc8x8Unorm, 8),
        ] {
            // 20x13: 4x3 blocks of 6x6 or 3x2 of 8x8; then 10x6, 5x3, 2x1, 1x1.
            let levels = chain(format, 20, 13, 5);
            assert_eq!(
                levels[0].len() as u32,
                20u32.div_ceil(side) * 13u32.div_ceil(side) * 16
            );
            assert_eq!(levels[4].len(), 16);
            let file = write(format, 20, 13, &levels);
            let view = parse_ktx2(&file).expect("parses");
            assert_eq!(view.format, format);
            assert_eq!(view.levels.len(), 5);
            let dfd_off = u32_at(&file, 12 + 36).expect("dfd") as usize;
            let dims = u32_at(&file, dfd_off + 16).expect("dims");
            assert_eq!(dims, (side - 1) | ((side - 1) << 8));
            assert_eq!(u32_at(&file, dfd_off + 12).expect("model") & 0xFF, 162);
        }
    }

    #[test]
    fn writer_rejects_wrong_level_sizes() {
        let mut levels = chain(TextureFormat::Bc7Srgb, 8, 8, 2);
        levels[1].pop();
        let refs: Vec<&[u8]> = levels.iter().map(Vec::as_slice).collect();
        let err = write_ktx2(TextureFormat::Bc7Srgb, 8, 8, &refs).expect_err("short level");
        assert!(matches!(
            err,
            PackageError::LevelSize {
                level: 1,
                size: 15,
                expected: 16,
                ..
            }
        ));
        let err =
            write_ktx2(TextureFormat::R8Uint, 4096, 1, &[&[0u8; 4096]]).expect_err("too wide");
        assert!(matches!(err, PackageError::TextureSize { width: 4096, .. }));
        let err = write_ktx2(TextureFormat::R8Uint, 2, 2, &[]).expect_err("no levels");
        assert!(matches!(err, PackageError::MipCount { mips: 0, .. }));
    }

    fn set_u64(file: &mut [u8], at: usize, v: u64) {
        file[at..at + 8].copy_from_slice(&v.to_le_bytes());
    }

    fn set_u32(file: &mut [u8], at: usize, v: u32) {
        file[at..at + 4].copy_from_slice(&v.to_le_bytes());
    }

    fn ktx_err(file: &[u8]) -> String {
        match parse_ktx2(file) {
            Err(e) => e.to_string(),
            Ok(_) => panic!("expected an error"),
        }
    }

    #[test]
    fn reader_rejects_malformed_files() {
        let levels = chain(TextureFormat::Rgba8Srgb, 4, 4, 3);
        let good = write(TextureFormat::Rgba8Srgb, 4, 4, &levels);

        let mut f = good.clone();
        f[1] = b'k';
        assert!(ktx_err(&f).contains("identifier"));

        let mut f = good.clone();
        set_u32(&mut f, 12, 44);
        assert!(ktx_err(&f).contains("vkFormat 44"));

        let mut f = good.clone();
        set_u32(&mut f, 16, 2);
        assert!(ktx_err(&f).contains("typeSize"));

        let mut f = good.clone();
        set_u32(&mut f, 12 + 4 * 6, 6);
        assert!(ktx_err(&f).contains("2D"));

        let mut f = good.clone();
        set_u32(&mut f, 12 + 4 * 7, 4);
        assert!(matches!(
            parse_ktx2(&f),
            Err(PackageError::MipCount { mips: 4, .. })
        ));

        let mut f = good.clone();
        set_u32(&mut f, 12 + 4 * 2, 4096);
        assert!(matches!(
            parse_ktx2(&f),
            Err(PackageError::TextureSize { .. })
        ));

        let mut f = good.clone();
        set_u32(&mut f, 12 + 4 * 8, 2);
        assert!(ktx_err(&f).contains("supercompression"));

        // Swap the base and smallest level offsets: wrong order.
        let mut f = good.clone();
        let a = FIXED_BYTES;
        let b = FIXED_BYTES + 48;
        let (oa, ob) = (u64_at(&f, a).expect("a"), u64_at(&f, b).expect("b"));
        f[a..a + 8].copy_from_slice(&ob.to_le_bytes());
        f[b..b + 8].copy_from_slice(&oa.to_le_bytes());
        assert!(parse_ktx2(&f).is_err());

        // A level past the end of the file.
        let mut f = good.clone();
        f[a..a + 8].copy_from_slice(&(u64::MAX - 3).to_le_bytes());
        assert!(ktx_err(&f).contains("level 0"));

        // A misaligned level.
        let mut f = good.clone();
        f[a..a + 8].copy_from_slice(&(oa + 1).to_le_bytes());
        assert!(ktx_err(&f).contains("aligned"));

        // The DFD claims a different colour model.
        let mut f = good.clone();
        let dfd_off = u32_at(&f, 12 + 36).expect("dfd") as usize;
        f[dfd_off + 12] = 134;
        assert!(ktx_err(&f).contains("colour model"));

        // A linear transfer function on an sRGB format.
        let mut f = good.clone();
        f[dfd_off + 14] = 1;
        assert!(ktx_err(&f).contains("transfer"));

        // Truncated files.
        for cut in [0, 11, 40, 79, good.len() - 1] {
            assert!(parse_ktx2(&good[..cut]).is_err(), "cut at {cut}");
        }
    }

    #[test]
    fn zlib_levels_round_trip_and_shrink_constant_blocks() {
        let format = TextureFormat::Astc8x8Srgb;
        // 64×64 at 8×8: 64 blocks of 16 bytes; all but one constant.
        let mut base = vec![7u8; format.level_bytes(64, 64, 0) as usize];
        for (i, b) in base[..16].iter_mut().enumerate() {
            *b = (i * 37) as u8;
        }
        let levels = [base.as_slice()];
        let plain = write_ktx2(format, 64, 64, &levels).expect("plain");
        let packed =
            write_ktx2_with(format, 64, 64, &levels, Supercompression::Zlib).expect("zlib");
        assert_eq!(u32_at(&packed, 12 + 4 * 8).expect("scheme"), 3);
        assert!(
            packed.len() + 900 < plain.len(),
            "{} vs {}",
            packed.len(),
            plain.len()
        );
        let view = parse_ktx2(&packed).expect("parses");
        assert_eq!(view.supercompression, Supercompression::Zlib);
        assert_ne!(view.levels[0], base.as_slice());
        assert_eq!(view.level(0).expect("inflates").as_ref(), base.as_slice());
        // uncompressedByteLength is the payload's size, byteLength the stream's.
        let at = FIXED_BYTES;
        assert_eq!(u64_at(&packed, at + 16).expect("ulen"), base.len() as u64);
        assert_eq!(
            u64_at(&packed, at + 8).expect("len"),
            view.levels[0].len() as u64
        );
        // Mips round-trip too.
        let chain = chain(TextureFormat::Rgba8Srgb, 8, 4, 4);
        let refs: Vec<&[u8]> = chain.iter().map(Vec::as_slice).collect();
        let file = write_ktx2_with(
            TextureFormat::Rgba8Srgb,
            8,
            4,
            &refs,
            Supercompression::Zlib,
        )
        .expect("zlib mips");
        let view = parse_ktx2(&file).expect("parses");
        for (l, want) in chain.iter().enumerate() {
            assert_eq!(view.level(l).expect("inflates").as_ref(), want.as_slice());
        }
    }

    #[test]
    fn hostile_zlib_levels_are_refused() {
        let format = TextureFormat::Rgba8Unorm;
        let base = vec![9u8; format.level_bytes(16, 16, 0) as usize];
        let good = write_ktx2_with(format, 16, 16, &[&base], Supercompression::Zlib).expect("zlib");
        let view = parse_ktx2(&good).expect("parses");
        let (start, len) = {
            let off = u64_at(&good, FIXED_BYTES).expect("offset") as usize;
            (off, view.levels[0].len())
        };
        // A damaged stream parses (the layout is sound) but does not inflate.
        let mut f = good.clone();
        f[start + len - 1] ^= 0xFF;
        let v = parse_ktx2(&f).expect("layout still sound");
        assert!(v.level(0).is_err());
        // A stream that inflates to more than the level holds: refused
        // without inflating past the expected size.
        let big = vec![0u8; base.len() * 64];
        let bomb = miniz_oxide::deflate::compress_to_vec_zlib(&big, 6);
        let v = Ktx2View {
            levels: vec![&bomb],
            ..view.clone()
        };
        assert!(v.level(0).is_err());
        // And one that inflates to less.
        let short = miniz_oxide::deflate::compress_to_vec_zlib(&base[..10], 6);
        let v = Ktx2View {
            levels: vec![&short],
            ..view.clone()
        };
        let e = v.level(0).expect_err("short");
        assert!(e.to_string().contains("inflates to 10 bytes"), "{e}");
        // uncompressedByteLength must be the level's size.
        let mut f = good.clone();
        set_u64(&mut f, FIXED_BYTES + 16, base.len() as u64 + 1);
        assert!(matches!(
            parse_ktx2(&f),
            Err(PackageError::LevelSize { .. })
        ));
        // A stored length too short to be a zlib stream.
        let mut f = good.clone();
        set_u64(&mut f, FIXED_BYTES + 8, 3);
        assert!(matches!(
            parse_ktx2(&f),
            Err(PackageError::LevelSize { .. })
        ));
    }
}
