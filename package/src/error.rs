//! The one error type of the crate: everything the writer refuses to write,
//! everything the reader refuses to read, and why.

use thiserror::Error;

use crate::manifest::ChunkKind;

/// Why a package, a chunk or a texture could not be written or read.
///
/// Messages name the offending value and, where it helps, what was expected,
/// so a failed open in the player's log is enough to tell a truncated
/// download from a bug in the exporter.
#[derive(Debug, Error)]
pub enum PackageError {
    /// Reading or writing the underlying file failed.
    #[error("package I/O failed: {0}")]
    Io(#[from] std::io::Error),

    // ---- container ----
    /// The file is shorter than a header and a footer together.
    #[error(
        "file is {len} bytes, shorter than the {min} bytes of header and footer: not a package"
    )]
    TooShort {
        /// File length in bytes.
        len: u64,
        /// Header plus footer length.
        min: u64,
    },
    /// The first eight bytes are not the package magic.
    #[error("not an fvv package: the file starts with {found:02x?}, expected {expected:02x?}")]
    BadMagic {
        /// The first eight bytes of the file.
        found: [u8; 8],
        /// [`crate::container::HEADER_MAGIC`].
        expected: [u8; 8],
    },
    /// The header's format version is one this reader does not read.
    #[error(
        "package format version {found} is not supported: this reader reads versions 1 to {supported} (a newer exporter wrote it; update the player)"
    )]
    UnsupportedVersion {
        /// Version in the header.
        found: u32,
        /// Newest version this reader reads ([`crate::FORMAT_VERSION`]).
        supported: u32,
    },
    /// The header's reserved word is not zero.
    #[error("header flags are {0:#010x}; version 1 defines none, so they must be 0")]
    ReservedFlags(u32),
    /// The file has no valid footer: the export stopped before finishing or
    /// the file was cut short.
    #[error(
        "package is incomplete: its last {footer} bytes are not a valid footer (the export was interrupted or the file was truncated; {len} bytes present)"
    )]
    Incomplete {
        /// File length in bytes.
        len: u64,
        /// Footer length in bytes.
        footer: u64,
    },
    /// The footer's manifest range does not end exactly at the footer.
    #[error(
        "manifest range {offset}+{len} does not lie between the header and the footer (it must end at byte {footer_start} of the file)"
    )]
    ManifestRange {
        /// Manifest offset from the footer.
        offset: u64,
        /// Manifest length from the footer.
        len: u64,
        /// Where the footer starts.
        footer_start: u64,
    },
    /// The manifest is larger than the reader accepts.
    #[error("manifest is {len} bytes, more than the {max} bytes a reader accepts")]
    ManifestTooLarge {
        /// Manifest length from the footer.
        len: u64,
        /// [`crate::container::MAX_MANIFEST_BYTES`].
        max: u64,
    },
    /// The manifest's CRC-32 differs from the footer's.
    #[error("manifest checksum mismatch: footer says {expected:#010x}, bytes give {actual:#010x}")]
    ManifestChecksum {
        /// CRC-32 stored in the footer.
        expected: u32,
        /// CRC-32 of the bytes read.
        actual: u32,
    },
    /// The manifest is not JSON of this format.
    #[error("manifest is not valid JSON for this format: {0}")]
    ManifestJson(#[from] serde_json::Error),
    /// The header and the manifest disagree on the format version.
    #[error("header says format version {header}, manifest says {manifest}")]
    VersionMismatch {
        /// Version in the header.
        header: u32,
        /// Version in the manifest.
        manifest: u32,
    },
    /// A manifest field holds a value outside its documented range.
    #[error("manifest field `{field}` is invalid: {reason}")]
    InvalidField {
        /// Dotted path of the field, e.g. `cameras[2].width`.
        field: String,
        /// What is wrong with it.
        reason: String,
    },

    // ---- chunks ----
    /// `offset + size` of a chunk does not fit in 64 bits.
    #[error("chunk {index}: offset {offset} + size {size} overflows")]
    ChunkOverflow {
        /// Index in the manifest's chunk list.
        index: usize,
        /// Offset from the manifest.
        offset: u64,
        /// Size from the manifest.
        size: u64,
    },
    /// A chunk lies outside the chunk area between header and manifest.
    #[error(
        "chunk {index} ({kind:?}) at {offset}+{size} lies outside the chunk area [{start}, {end}) between header and manifest"
    )]
    ChunkOutOfBounds {
        /// Index in the manifest's chunk list.
        index: usize,
        /// Its kind.
        kind: ChunkKind,
        /// Offset from the manifest.
        offset: u64,
        /// Size from the manifest.
        size: u64,
        /// First byte after the header.
        start: u64,
        /// Where the manifest starts.
        end: u64,
    },
    /// Two chunks share bytes.
    #[error("chunks {first} and {second} overlap")]
    ChunkOverlap {
        /// Index of the chunk that starts first.
        first: usize,
        /// Index of the chunk that starts inside it.
        second: usize,
    },
    /// A chunk's size does not match the counts in the manifest.
    #[error("chunk {index} ({kind:?}) is {size} bytes, but the manifest's counts need {expected}")]
    ChunkSize {
        /// Index in the manifest's chunk list.
        index: usize,
        /// Its kind.
        kind: ChunkKind,
        /// Size from the manifest.
        size: u64,
        /// Size the counts imply.
        expected: u64,
    },
    /// Two chunks claim the same kind, frame and layer.
    #[error("chunk {index} repeats {kind:?} for frame {frame:?}, layer {layer:?}")]
    DuplicateChunk {
        /// Index of the second one.
        index: usize,
        /// Kind.
        kind: ChunkKind,
        /// Frame, if per frame.
        frame: Option<u32>,
        /// Layer, if layered.
        layer: Option<u32>,
    },
    /// A chunk that the manifest's modes require is absent.
    #[error("package has no {kind:?} chunk for frame {frame:?}, layer {layer:?}")]
    MissingChunk {
        /// Kind.
        kind: ChunkKind,
        /// Frame.
        frame: Option<u32>,
        /// Layer.
        layer: Option<u32>,
    },
    /// A chunk entry is inconsistent (frame, layer or texture fields).
    #[error("chunk {index} ({kind:?}): {reason}")]
    BadChunkEntry {
        /// Index in the manifest's chunk list.
        index: usize,
        /// Its kind.
        kind: ChunkKind,
        /// What is wrong.
        reason: String,
    },
    /// A chunk's bytes do not match its CRC-32.
    #[error(
        "chunk {index} ({kind:?}) is corrupt: manifest CRC-32 {expected:#010x}, bytes give {actual:#010x}"
    )]
    ChunkChecksum {
        /// Index in the manifest's chunk list.
        index: usize,
        /// Its kind.
        kind: ChunkKind,
        /// CRC-32 in the manifest.
        expected: u32,
        /// CRC-32 of the bytes read.
        actual: u32,
    },
    /// A chunk index past the end of the chunk list.
    #[error("chunk index {index} is out of range: the package has {count} chunks")]
    NoSuchChunk {
        /// Index asked for.
        index: usize,
        /// Chunks in the manifest.
        count: usize,
    },
    /// A chunk was read as a kind it is not.
    #[error("chunk {index} is {found:?}, not {wanted:?}")]
    WrongKind {
        /// Index in the manifest's chunk list.
        index: usize,
        /// Its kind.
        found: ChunkKind,
        /// The kind the caller decodes.
        wanted: ChunkKind,
    },

    // ---- textures ----
    /// Texture dimensions beyond the player's limit, or zero.
    #[error(
        "texture {width}x{height} is outside 1..={max} in each dimension (the player's GLES3/WebGL2 limit)"
    )]
    TextureSize {
        /// Width in pixels.
        width: u32,
        /// Height in pixels.
        height: u32,
        /// [`crate::MAX_TEXTURE_SIZE`].
        max: u32,
    },
    /// More mip levels than the base size allows, or none.
    #[error("{mips} mip levels for a {width}x{height} texture: 1..={max} are possible")]
    MipCount {
        /// Mip levels given.
        mips: u32,
        /// Base width.
        width: u32,
        /// Base height.
        height: u32,
        /// `floor(log2(max(width, height))) + 1`.
        max: u32,
    },
    /// A KTX2 file is malformed or uses a feature this reader does not read.
    #[error("KTX2: {0}")]
    Ktx2(String),
    /// A texture chunk's KTX2 header disagrees with its manifest entry.
    #[error("chunk {index}: KTX2 header says {found}, manifest says {expected}")]
    TextureMismatch {
        /// Index in the manifest's chunk list.
        index: usize,
        /// What the KTX2 header holds.
        found: String,
        /// What the manifest holds.
        expected: String,
    },
    /// A level payload has the wrong size for its format and extent.
    #[error("mip level {level} ({width}x{height}) is {size} bytes, its format needs {expected}")]
    LevelSize {
        /// Level index, 0 = base.
        level: u32,
        /// Level width in pixels.
        width: u32,
        /// Level height in pixels.
        height: u32,
        /// Bytes given.
        size: u64,
        /// Bytes its format needs.
        expected: u64,
    },

    // ---- codecs ----
    /// A geometry chunk's byte length does not match its counts.
    #[error("{what} chunk is {len} bytes, {expected} expected for the manifest's counts")]
    CodecLength {
        /// Which codec.
        what: &'static str,
        /// Bytes given.
        len: usize,
        /// Bytes expected.
        expected: u64,
    },
    /// A camera map chunk is malformed (`codec::camera_map`).
    #[error("camera map: {0}")]
    CameraMap(String),
    /// A predicted positions chunk is malformed or refers to a frame it
    /// cannot have (`codec::predicted`).
    #[error("positions: {0}")]
    Positions(String),
    /// The mesh's vertex sources chunk is malformed (`codec::mesh`).
    #[error("vertex sources: {0}")]
    VertexSources(String),
    /// A triangle refers to a vertex that does not exist.
    #[error("triangle index {value} at position {at} is not below the vertex count {vertex_count}")]
    IndexOutOfRange {
        /// Position in the index array.
        at: usize,
        /// The index.
        value: u32,
        /// Vertices in the mesh.
        vertex_count: u32,
    },
    /// A value handed to an encoder is NaN or infinite.
    #[error("{what} {index} is not finite")]
    NonFinite {
        /// What kind of value.
        what: &'static str,
        /// Its position.
        index: usize,
    },
    /// A position lies outside the quantisation box.
    #[error("position {index} ({point:?}) lies outside the quantisation bounds {min:?}..{max:?}")]
    OutsideBounds {
        /// Vertex index.
        index: usize,
        /// The point.
        point: [f32; 3],
        /// Box minimum.
        min: [f32; 3],
        /// Box maximum.
        max: [f32; 3],
    },
    /// A normal has zero or non-finite length and has no direction to encode.
    #[error("normal {index} ({normal:?}) has no direction")]
    DegenerateNormal {
        /// Vertex index.
        index: usize,
        /// The vector.
        normal: [f32; 3],
    },
    /// A count does not fit the format's integer fields.
    #[error("{what} {count} exceeds the format's limit of {max}")]
    TooMany {
        /// What is counted.
        what: &'static str,
        /// The count.
        count: u64,
        /// The limit.
        max: u64,
    },
}
