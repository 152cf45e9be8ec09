//! The container: header, chunks, manifest, footer; the writer that
//! produces it and the reader that checks it before trusting a byte.
//!
//! ```text
//! offset 0   header   16 bytes  magic "\x89FVVPKG\n", version u32, flags u32 (0)
//! offset 16  chunks   back to back, each starting on a 16-byte boundary
//!            manifest JSON, UTF-8
//! end − 32   footer   32 bytes  manifest offset u64, manifest length u64,
//!                               manifest CRC-32 u32, reserved u32 (0),
//!                               magic "FVVPKEND"
//! ```
//!
//! All integers are little-endian. The footer is written last, so a file
//! cut short anywhere lacks it and is rejected as incomplete.

use std::borrow::Cow;
use std::fs::File;
use std::io::{BufReader, BufWriter, Read, Seek, SeekFrom, Write};
use std::ops::Range;
use std::path::{Path, PathBuf};

use glam::Vec3;

use crate::codec::camera_map::{IndexMap, decode_camera_map};
use crate::codec::mesh::{MeshTopology, decode_mesh, decode_sources};
use crate::codec::normals::{area_weighted_normals, decode_normals};
use crate::codec::positions::decode_positions;
use crate::codec::predicted::{Quantised, References, decode_predicted};
use crate::format::TextureFormat;
use crate::ktx2::{Supercompression, parse_ktx2, parse_layout, unpack_level};
use crate::manifest::{ChunkArea, ChunkEntry, ChunkKind, Manifest, TextureInfo};
use crate::{FORMAT_VERSION, PackageError};

/// First eight bytes of every package (a PNG-style non-ASCII lead byte and
/// a line feed catch text-mode transfers).
pub const HEADER_MAGIC: [u8; 8] = *b"\x89FVVPKG\n";
/// Last eight bytes of every complete package.
pub const FOOTER_MAGIC: [u8; 8] = *b"FVVPKEND";
/// Header length in bytes.
pub const HEADER_LEN: u64 = 16;
/// Footer length in bytes.
pub const FOOTER_LEN: u64 = 32;
/// Chunks start on multiples of this (KTX2 levels then stay aligned for
/// memory-mapped uploads); readers do not rely on it.
pub const CHUNK_ALIGN: u64 = 16;
/// Largest manifest a reader accepts, in bytes.
pub const MAX_MANIFEST_BYTES: u64 = 16 << 20;

/// CRC-32 (IEEE 802.3, as zlib and PNG) of `bytes`.
#[must_use]
pub fn crc32(bytes: &[u8]) -> u32 {
    crc32fast::hash(bytes)
}

fn header_bytes(version: u32) -> [u8; HEADER_LEN as usize] {
    let mut h = [0u8; HEADER_LEN as usize];
    h[..8].copy_from_slice(&HEADER_MAGIC);
    h[8..12].copy_from_slice(&version.to_le_bytes());
    h
}

/// The footer's fields.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Footer {
    manifest_offset: u64,
    manifest_len: u64,
    manifest_crc: u32,
}

impl Footer {
    fn to_bytes(self) -> [u8; FOOTER_LEN as usize] {
        let mut f = [0u8; FOOTER_LEN as usize];
        f[0..8].copy_from_slice(&self.manifest_offset.to_le_bytes());
        f[8..16].copy_from_slice(&self.manifest_len.to_le_bytes());
        f[16..20].copy_from_slice(&self.manifest_crc.to_le_bytes());
        f[24..32].copy_from_slice(&FOOTER_MAGIC);
        f
    }

    /// The footer, or `None` when the magic or the reserved word is wrong.
    fn parse(f: &[u8; FOOTER_LEN as usize]) -> Option<Self> {
        let u64_at = |at: usize| {
            let mut b = [0u8; 8];
            b.copy_from_slice(&f[at..at + 8]);
            u64::from_le_bytes(b)
        };
        let u32_at = |at: usize| u32::from_le_bytes([f[at], f[at + 1], f[at + 2], f[at + 3]]);
        (f[24..32] == FOOTER_MAGIC && u32_at(20) == 0).then(|| Self {
            manifest_offset: u64_at(0),
            manifest_len: u64_at(8),
            manifest_crc: u32_at(16),
        })
    }
}

/// Writes a package to any byte sink: the header on creation, then chunks
/// as they are added, then the manifest and footer on [`Self::finish`].
/// For files use [`PackageFile`], which makes the result appear atomically.
#[derive(Debug)]
pub struct PackageWriter<W: Write> {
    out: W,
    offset: u64,
    chunks: Vec<ChunkEntry>,
    version: u32,
}

impl<W: Write> PackageWriter<W> {
    /// Starts a package of the current [`FORMAT_VERSION`]: writes the header.
    pub fn new(out: W) -> Result<Self, PackageError> {
        Self::with_version(out, FORMAT_VERSION)
    }

    /// Starts a package of an older format version (`1..=FORMAT_VERSION`),
    /// for tests that readers still read it; the chunks added must be that
    /// version's, which [`Self::finish`] checks as a reader of it would.
    pub fn with_version(mut out: W, version: u32) -> Result<Self, PackageError> {
        if version == 0 || version > FORMAT_VERSION {
            return Err(PackageError::UnsupportedVersion {
                found: version,
                supported: FORMAT_VERSION,
            });
        }
        out.write_all(&header_bytes(version))?;
        Ok(Self {
            out,
            offset: HEADER_LEN,
            chunks: Vec::new(),
            version,
        })
    }

    fn push(
        &mut self,
        kind: ChunkKind,
        frame: Option<u32>,
        layer: Option<u32>,
        texture: Option<TextureInfo>,
        bytes: &[u8],
    ) -> Result<usize, PackageError> {
        let index = self.chunks.len();
        if kind == ChunkKind::Unknown {
            return Err(PackageError::BadChunkEntry {
                index,
                kind,
                reason: "writers name the kind of every chunk".into(),
            });
        }
        let pad = self.offset.next_multiple_of(CHUNK_ALIGN) - self.offset;
        self.out
            .write_all(&[0u8; CHUNK_ALIGN as usize][..pad as usize])?;
        self.offset += pad;
        self.out.write_all(bytes)?;
        self.chunks.push(ChunkEntry {
            kind,
            frame,
            layer,
            offset: self.offset,
            size: bytes.len() as u64,
            crc32: crc32(bytes),
            texture,
        });
        self.offset += bytes.len() as u64;
        Ok(index)
    }

    /// Appends a geometry chunk (mesh, positions or normals, already
    /// encoded by [`crate::codec`]) and returns its index.
    pub fn add_chunk(
        &mut self,
        kind: ChunkKind,
        frame: Option<u32>,
        bytes: &[u8],
    ) -> Result<usize, PackageError> {
        if kind.is_texture() {
            return Err(PackageError::BadChunkEntry {
                index: self.chunks.len(),
                kind,
                reason: "textures go through add_texture".into(),
            });
        }
        self.push(kind, frame, None, None, bytes)
    }

    /// Appends one layer's deflated camera map
    /// ([`ChunkKind::CameraMapDeflate`], bytes from
    /// [`crate::codec::camera_map::encode_camera_map`]) and returns its index.
    pub fn add_camera_map(
        &mut self,
        frame: Option<u32>,
        layer: u32,
        bytes: &[u8],
    ) -> Result<usize, PackageError> {
        self.push(ChunkKind::CameraMapDeflate, frame, Some(layer), None, bytes)
    }

    /// Appends a texture chunk: a KTX2 file (see [`crate::ktx2::write_ktx2`]),
    /// whose header gives the entry's texture info. Returns its index.
    pub fn add_texture(
        &mut self,
        kind: ChunkKind,
        frame: Option<u32>,
        layer: Option<u32>,
        ktx2: &[u8],
    ) -> Result<usize, PackageError> {
        if !kind.is_texture() {
            return Err(PackageError::BadChunkEntry {
                index: self.chunks.len(),
                kind,
                reason: "only texture kinds hold KTX2 files".into(),
            });
        }
        let view = parse_ktx2(ktx2)?;
        let info = TextureInfo {
            format: view.format,
            width: view.width,
            height: view.height,
            mip_count: view.levels.len() as u32,
            zlib: view.supercompression == Supercompression::Zlib,
        };
        self.push(kind, frame, layer, Some(info), ktx2)
    }

    /// The chunks written so far.
    #[must_use]
    pub fn chunks(&self) -> &[ChunkEntry] {
        &self.chunks
    }

    /// Completes the package: fills in the manifest's version and chunk
    /// list, validates it exactly as the reader will, writes it and the
    /// footer, flushes, and returns the sink.
    pub fn finish(mut self, mut manifest: Manifest) -> Result<W, PackageError> {
        manifest.format_version = self.version;
        manifest.chunks = std::mem::take(&mut self.chunks);
        manifest.validate(ChunkArea {
            start: HEADER_LEN,
            end: self.offset,
        })?;
        let json = serde_json::to_vec(&manifest)?;
        let footer = Footer {
            manifest_offset: self.offset,
            manifest_len: json.len() as u64,
            manifest_crc: crc32(&json),
        };
        self.out.write_all(&json)?;
        self.out.write_all(&footer.to_bytes())?;
        self.out.flush()?;
        Ok(self.out)
    }
}

/// A package being written to a file. Bytes go to `<path>.partial`; only
/// [`Self::finish`], after the footer is written and the file synced,
/// renames it to `<path>`. Dropped unfinished (an error, a cancelled
/// export), it removes the partial file.
#[derive(Debug)]
pub struct PackageFile {
    writer: Option<PackageWriter<BufWriter<File>>>,
    partial: PathBuf,
    path: PathBuf,
}

/// `<path>.partial`, beside `path`.
#[must_use]
pub fn partial_path(path: &Path) -> PathBuf {
    let mut name = path.file_name().unwrap_or_default().to_os_string();
    name.push(".partial");
    path.with_file_name(name)
}

impl PackageFile {
    /// Creates `<path>.partial` and writes the header.
    pub fn create(path: impl AsRef<Path>) -> Result<Self, PackageError> {
        let path = path.as_ref().to_path_buf();
        let partial = partial_path(&path);
        let file = File::create(&partial)?;
        Ok(Self {
            writer: Some(PackageWriter::new(BufWriter::new(file))?),
            partial,
            path,
        })
    }

    fn writer(&mut self) -> Result<&mut PackageWriter<BufWriter<File>>, PackageError> {
        self.writer
            .as_mut()
            .ok_or_else(|| std::io::Error::other("package file already finished").into())
    }

    /// See [`PackageWriter::add_chunk`].
    pub fn add_chunk(
        &mut self,
        kind: ChunkKind,
        frame: Option<u32>,
        bytes: &[u8],
    ) -> Result<usize, PackageError> {
        self.writer()?.add_chunk(kind, frame, bytes)
    }

    /// See [`PackageWriter::add_camera_map`].
    pub fn add_camera_map(
        &mut self,
        frame: Option<u32>,
        layer: u32,
        bytes: &[u8],
    ) -> Result<usize, PackageError> {
        self.writer()?.add_camera_map(frame, layer, bytes)
    }

    /// See [`PackageWriter::add_texture`].
    pub fn add_texture(
        &mut self,
        kind: ChunkKind,
        frame: Option<u32>,
        layer: Option<u32>,
        ktx2: &[u8],
    ) -> Result<usize, PackageError> {
        self.writer()?.add_texture(kind, frame, layer, ktx2)
    }

    /// Writes manifest and footer, syncs the file, renames it into place
    /// and syncs the folder (where the platform allows), returning the path.
    /// On any error the partial file is removed.
    pub fn finish(mut self, manifest: Manifest) -> Result<PathBuf, PackageError> {
        let writer = self
            .writer
            .take()
            .ok_or_else(|| std::io::Error::other("finished twice"))?;
        let complete = writer
            .finish(manifest)
            .and_then(|w| w.into_inner().map_err(|e| PackageError::Io(e.into_error())))
            .and_then(|file| Ok(file.sync_all()?))
            .and_then(|()| Ok(std::fs::rename(&self.partial, &self.path)?));
        if let Err(e) = complete {
            let _ = std::fs::remove_file(&self.partial);
            return Err(e);
        }
        // Persist the rename itself; opening a folder fails on some
        // platforms, where the rename is durable anyway.
        let dir = match self.path.parent() {
            Some(d) if !d.as_os_str().is_empty() => d,
            _ => Path::new("."),
        };
        if let Ok(d) = File::open(dir) {
            let _ = d.sync_all();
        }
        Ok(self.path.clone())
    }
}

impl Drop for PackageFile {
    fn drop(&mut self) {
        if self.writer.take().is_some() {
            // Best effort: an unfinished export leaves nothing behind.
            let _ = std::fs::remove_file(&self.partial);
        }
    }
}

/// A texture chunk read and checked: its KTX2 bytes and where each level is.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Texture {
    /// GPU format of every level.
    pub format: TextureFormat,
    /// Base width in pixels.
    pub width: u32,
    /// Base height in pixels.
    pub height: u32,
    bytes: Vec<u8>,
    levels: Vec<Range<usize>>,
    /// The payloads inflated, where the file is supercompressed.
    inflated: Option<Vec<Vec<u8>>>,
}

impl Texture {
    /// Mip levels held.
    #[must_use]
    pub fn level_count(&self) -> usize {
        self.levels.len()
    }

    /// Payload of mip `level` (0 = base), ready for upload.
    #[must_use]
    pub fn level(&self, level: usize) -> Option<&[u8]> {
        match &self.inflated {
            Some(levels) => levels.get(level).map(Vec::as_slice),
            None => self
                .levels
                .get(level)
                .and_then(|r| self.bytes.get(r.clone())),
        }
    }

    /// Bytes the level payloads take as the GPU takes them.
    #[must_use]
    pub fn payload_bytes(&self) -> usize {
        (0..self.level_count())
            .filter_map(|l| self.level(l))
            .map(<[u8]>::len)
            .sum()
    }

    /// The whole KTX2 file.
    #[must_use]
    pub fn ktx2_bytes(&self) -> &[u8] {
        &self.bytes
    }
}

/// What [`Package::verify`] read.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct VerifyReport {
    /// Chunks read, checked and decoded.
    pub chunks: usize,
    /// Their bytes.
    pub bytes: u64,
}

/// An open package: the checked manifest and a source to read chunks from
/// on demand, one at a time.
#[derive(Debug)]
pub struct Package<R> {
    source: R,
    manifest: Manifest,
    /// Version 2: the vertex sources and the welded triangles, read once.
    welded: Option<Welded>,
    /// Version 2: the last two frames decoded, newest last, so playing in
    /// order decodes one chunk per frame.
    decoded: Vec<(u32, Vec<Quantised>)>,
}

/// The welded mesh of a version-2 package.
#[derive(Debug)]
struct Welded {
    /// Per mesh vertex, its welded vertex.
    sources: Vec<u32>,
    /// The mesh's triangles over welded vertices.
    indices: Vec<u32>,
}

impl Package<BufReader<File>> {
    /// Opens and checks a package file (see [`Package::from_reader`]).
    pub fn open(path: impl AsRef<Path>) -> Result<Self, PackageError> {
        Self::from_reader(BufReader::new(File::open(path)?))
    }
}

impl<R: Read + Seek> Package<R> {
    /// Reads and checks header, footer and manifest, in that order, before
    /// allocating anything whose size comes from the file: wrong magic,
    /// unsupported version, missing footer (incomplete), a manifest range
    /// outside the file or over [`MAX_MANIFEST_BYTES`], a manifest CRC
    /// mismatch, JSON errors and every check of [`Manifest::validate`].
    /// Chunks are not read.
    pub fn from_reader(mut source: R) -> Result<Self, PackageError> {
        let len = source.seek(SeekFrom::End(0))?;
        if len < HEADER_LEN + FOOTER_LEN {
            return Err(PackageError::TooShort {
                len,
                min: HEADER_LEN + FOOTER_LEN,
            });
        }
        source.seek(SeekFrom::Start(0))?;
        let mut header = [0u8; HEADER_LEN as usize];
        source.read_exact(&mut header)?;
        let mut magic = [0u8; 8];
        magic.copy_from_slice(&header[..8]);
        if magic != HEADER_MAGIC {
            return Err(PackageError::BadMagic {
                found: magic,
                expected: HEADER_MAGIC,
            });
        }
        let version = u32::from_le_bytes([header[8], header[9], header[10], header[11]]);
        if version == 0 || version > FORMAT_VERSION {
            return Err(PackageError::UnsupportedVersion {
                found: version,
                supported: FORMAT_VERSION,
            });
        }
        let flags = u32::from_le_bytes([header[12], header[13], header[14], header[15]]);
        if flags != 0 {
            return Err(PackageError::ReservedFlags(flags));
        }
        let footer_start = len - FOOTER_LEN;
        source.seek(SeekFrom::Start(footer_start))?;
        let mut footer = [0u8; FOOTER_LEN as usize];
        source.read_exact(&mut footer)?;
        let Some(footer) = Footer::parse(&footer) else {
            return Err(PackageError::Incomplete {
                len,
                footer: FOOTER_LEN,
            });
        };
        if footer.manifest_len > MAX_MANIFEST_BYTES {
            return Err(PackageError::ManifestTooLarge {
                len: footer.manifest_len,
                max: MAX_MANIFEST_BYTES,
            });
        }
        let ends_at_footer = footer
            .manifest_offset
            .checked_add(footer.manifest_len)
            .is_some_and(|end| end == footer_start);
        if footer.manifest_offset < HEADER_LEN || !ends_at_footer {
            return Err(PackageError::ManifestRange {
                offset: footer.manifest_offset,
                len: footer.manifest_len,
                footer_start,
            });
        }
        // Bounded by MAX_MANIFEST_BYTES and by the file's length.
        let mut json = vec![0u8; footer.manifest_len as usize];
        source.seek(SeekFrom::Start(footer.manifest_offset))?;
        source.read_exact(&mut json)?;
        let actual = crc32(&json);
        if actual != footer.manifest_crc {
            return Err(PackageError::ManifestChecksum {
                expected: footer.manifest_crc,
                actual,
            });
        }
        let manifest: Manifest = serde_json::from_slice(&json)?;
        if manifest.format_version != version {
            return Err(PackageError::VersionMismatch {
                header: version,
                manifest: manifest.format_version,
            });
        }
        manifest.validate(ChunkArea {
            start: HEADER_LEN,
            end: footer.manifest_offset,
        })?;
        Ok(Self {
            source,
            manifest,
            welded: None,
            decoded: Vec::new(),
        })
    }

    /// The checked manifest.
    #[must_use]
    pub fn manifest(&self) -> &Manifest {
        &self.manifest
    }

    /// Index of the chunk with exactly this kind, frame and layer.
    #[must_use]
    pub fn find(&self, kind: ChunkKind, frame: Option<u32>, layer: Option<u32>) -> Option<usize> {
        self.manifest
            .chunks
            .iter()
            .position(|c| c.kind == kind && c.frame == frame && c.layer == layer)
    }

    /// Index of the chunk a frame uses: its own, else the shared one.
    #[must_use]
    pub fn lookup(&self, kind: ChunkKind, frame: u32, layer: Option<u32>) -> Option<usize> {
        self.find(kind, Some(frame), layer)
            .or_else(|| self.find(kind, None, layer))
    }

    /// Indices of the chunks that belong to `frame` alone.
    pub fn frame_chunks(&self, frame: u32) -> impl Iterator<Item = usize> + '_ {
        self.manifest
            .chunks
            .iter()
            .enumerate()
            .filter(move |(_, c)| c.frame == Some(frame))
            .map(|(i, _)| i)
    }

    /// Reads chunk `index` and checks its CRC-32. Reads only that chunk's
    /// bytes, whose size the manifest check bounded by the file.
    pub fn read_chunk(&mut self, index: usize) -> Result<Vec<u8>, PackageError> {
        let count = self.manifest.chunks.len();
        let entry = self
            .manifest
            .chunks
            .get(index)
            .ok_or(PackageError::NoSuchChunk { index, count })?;
        let (offset, size, expected, kind) = (entry.offset, entry.size, entry.crc32, entry.kind);
        self.source.seek(SeekFrom::Start(offset))?;
        let mut bytes = vec![0u8; size as usize];
        self.source.read_exact(&mut bytes)?;
        let actual = crc32(&bytes);
        if actual != expected {
            return Err(PackageError::ChunkChecksum {
                index,
                kind,
                expected,
                actual,
            });
        }
        Ok(bytes)
    }

    fn read_kind(&mut self, index: usize, wanted: ChunkKind) -> Result<Vec<u8>, PackageError> {
        let found =
            self.manifest
                .chunks
                .get(index)
                .map(|c| c.kind)
                .ok_or(PackageError::NoSuchChunk {
                    index,
                    count: self.manifest.chunks.len(),
                })?;
        if found != wanted {
            return Err(PackageError::WrongKind {
                index,
                found,
                wanted,
            });
        }
        self.read_chunk(index)
    }

    fn required(&self, kind: ChunkKind, frame: Option<u32>) -> Result<usize, PackageError> {
        let index = match frame {
            Some(f) => self.lookup(kind, f, None),
            None => self.find(kind, None, None),
        };
        index.ok_or(PackageError::MissingChunk {
            kind,
            frame,
            layer: None,
        })
    }

    /// Reads and decodes the mesh (topology and UVs).
    pub fn read_mesh(&mut self) -> Result<MeshTopology, PackageError> {
        let index = self.required(ChunkKind::Mesh, None)?;
        let bytes = self.read_kind(index, ChunkKind::Mesh)?;
        let g = self.manifest.geometry;
        decode_mesh(&bytes, g.vertex_count, g.triangle_count)
    }

    /// Reads and decodes one frame's positions, one per mesh vertex. In a
    /// version-2 package this decodes the frames since the last keyframe
    /// that are not decoded already: one chunk per frame when frames are
    /// read in order.
    pub fn read_positions(&mut self, frame: u32) -> Result<Vec<Vec3>, PackageError> {
        let g = self.manifest.geometry;
        if self.manifest.format_version < 2 {
            let index = self.required(ChunkKind::Positions, Some(frame))?;
            let bytes = self.read_kind(index, ChunkKind::Positions)?;
            return decode_positions(&bytes, g.vertex_count, &g.bounds);
        }
        let points = self.welded_positions(frame)?;
        let welded = self.welded()?;
        Ok(welded.sources.iter().map(|&s| points[s as usize]).collect())
    }

    /// Reads one frame's normals, one per mesh vertex: the stored ones in
    /// a version-1 package; in version 2 the area-weighted normals of the
    /// welded mesh at the decoded positions, so the vertices a UV seam
    /// split share one normal.
    pub fn read_normals(&mut self, frame: u32) -> Result<Vec<Vec3>, PackageError> {
        if self.manifest.format_version < 2 {
            let index = self.required(ChunkKind::Normals, Some(frame))?;
            let bytes = self.read_kind(index, ChunkKind::Normals)?;
            return decode_normals(&bytes, self.manifest.geometry.vertex_count);
        }
        let points = self.welded_positions(frame)?;
        let welded = self.welded()?;
        let normals = area_weighted_normals(&points, &welded.indices);
        Ok(welded
            .sources
            .iter()
            .map(|&s| normals[s as usize])
            .collect())
    }

    /// Version 2: frame `frame`'s positions of the welded vertices, after
    /// checking the mesh's structure.
    fn welded_positions(&mut self, frame: u32) -> Result<Vec<Vec3>, PackageError> {
        self.welded()?;
        let bounds = self.manifest.geometry.bounds;
        let q = self.read_quantised(frame)?;
        Ok(q.iter().map(|&v| bounds.dequantise(v)).collect())
    }

    /// The vertex sources and welded triangles, read on first use.
    fn welded(&mut self) -> Result<&Welded, PackageError> {
        if self.welded.is_none() {
            let g = self.manifest.geometry;
            let index = self.required(ChunkKind::VertexSources, None)?;
            let bytes = self.read_kind(index, ChunkKind::VertexSources)?;
            let sources = decode_sources(&bytes, g.vertex_count, g.source_vertex_count)?;
            let mesh = self.read_mesh()?;
            let indices = mesh.indices.iter().map(|&i| sources[i as usize]).collect();
            self.welded = Some(Welded { sources, indices });
        }
        Ok(self.welded.as_ref().expect("just read"))
    }

    /// Version 2: frame `frame`'s quantised welded positions, decoding
    /// from the newest decoded frame of its keyframe interval, or from the
    /// keyframe.
    fn read_quantised(&mut self, frame: u32) -> Result<Vec<Quantised>, PackageError> {
        let g = self.manifest.geometry;
        if let Some((_, q)) = self.decoded.iter().find(|(f, _)| *f == frame) {
            return Ok(q.clone());
        }
        let key = frame - frame % g.keyframe_interval;
        // Continue from what is decoded when it leads up to `frame`.
        let mut next = match self.decoded.last() {
            Some(&(f, _)) if f >= key && f < frame => f + 1,
            _ => {
                self.decoded.clear();
                key
            }
        };
        while next <= frame {
            let index = self.required(ChunkKind::PredictedPositions, Some(next))?;
            let bytes = self.read_kind(index, ChunkKind::PredictedPositions)?;
            let n = self.decoded.len();
            let at = |k: usize| -> Option<&[Quantised]> {
                let (f, q) = self.decoded.get(n.checked_sub(k)?)?;
                // Only frames since the keyframe may be referred to.
                (*f >= key && *f + k as u32 == next).then_some(q.as_slice())
            };
            let refs = References {
                previous: at(1),
                before_previous: at(2),
            };
            let q = decode_predicted(&bytes, g.source_vertex_count, &refs)?;
            if self.decoded.len() == 2 {
                self.decoded.remove(0);
            }
            self.decoded.push((next, q));
            next += 1;
        }
        Ok(self.decoded.last().expect("decoded above").1.clone())
    }

    /// Reads and decodes a deflated camera map chunk
    /// ([`ChunkKind::CameraMapDeflate`]): values are checked against the
    /// manifest's camera count, and its size against `texture_size`.
    pub fn read_camera_map(&mut self, index: usize) -> Result<IndexMap, PackageError> {
        let bytes = self.read_kind(index, ChunkKind::CameraMapDeflate)?;
        self.decode_camera_map_chunk(&bytes)
    }

    fn decode_camera_map_chunk(&self, bytes: &[u8]) -> Result<IndexMap, PackageError> {
        // The manifest caps the camera count at 255, so it fits a byte.
        let cameras = u8::try_from(self.manifest.cameras.len()).unwrap_or(u8::MAX);
        let map = decode_camera_map(bytes, cameras)?;
        let size = self.manifest.texture_size;
        if map.width != size || map.height != size {
            return Err(PackageError::CameraMap(format!(
                "map is {}x{}, the package's textures are {size}x{size}",
                map.width, map.height
            )));
        }
        Ok(map)
    }

    /// Reads a texture chunk, parses its KTX2 file and checks that its
    /// header matches the manifest entry.
    pub fn read_texture(&mut self, index: usize) -> Result<Texture, PackageError> {
        let count = self.manifest.chunks.len();
        let entry = self
            .manifest
            .chunks
            .get(index)
            .ok_or(PackageError::NoSuchChunk { index, count })?;
        let Some(info) = entry.texture else {
            return Err(PackageError::WrongKind {
                index,
                found: entry.kind,
                wanted: ChunkKind::LayerTexture,
            });
        };
        let bytes = self.read_chunk(index)?;
        let layout = parse_layout(&bytes)?;
        let found = TextureInfo {
            format: layout.format,
            width: layout.width,
            height: layout.height,
            mip_count: layout.levels.len() as u32,
            zlib: layout.supercompression == Supercompression::Zlib,
        };
        if found != info {
            return Err(PackageError::TextureMismatch {
                index,
                found: format!("{found:?}"),
                expected: format!("{info:?}"),
            });
        }
        let inflated = match layout.supercompression {
            Supercompression::None => None,
            sc => Some(
                layout
                    .levels
                    .iter()
                    .enumerate()
                    .map(|(i, r)| {
                        let expected =
                            found
                                .format
                                .level_bytes(found.width, found.height, i as u32);
                        unpack_level(&bytes[r.clone()], sc, i, expected).map(Cow::into_owned)
                    })
                    .collect::<Result<Vec<_>, _>>()?,
            ),
        };
        Ok(Texture {
            format: found.format,
            width: found.width,
            height: found.height,
            bytes,
            levels: layout.levels,
            inflated,
        })
    }

    /// Reads every chunk once, checking its CRC and decoding it as its kind
    /// (unknown kinds: CRC only). What a "check package" command runs, and
    /// what the fuzz tests drive.
    pub fn verify(&mut self) -> Result<VerifyReport, PackageError> {
        let mut bytes = 0;
        let count = self.manifest.chunks.len();
        let g = self.manifest.geometry;
        for index in 0..count {
            let kind = self.manifest.chunks[index].kind;
            bytes += self.manifest.chunks[index].size;
            match kind {
                ChunkKind::Mesh => {
                    let b = self.read_chunk(index)?;
                    decode_mesh(&b, g.vertex_count, g.triangle_count)?;
                }
                ChunkKind::Positions => {
                    let b = self.read_chunk(index)?;
                    decode_positions(&b, g.vertex_count, &g.bounds)?;
                }
                ChunkKind::VertexSources => {
                    let b = self.read_chunk(index)?;
                    decode_sources(&b, g.vertex_count, g.source_vertex_count)?;
                }
                ChunkKind::PredictedPositions => {
                    // Decodes from its keyframe, against the frames it refers to.
                    let frame = self.manifest.chunks[index].frame.expect("validated");
                    self.read_quantised(frame)?;
                }
                ChunkKind::Normals => {
                    let b = self.read_chunk(index)?;
                    decode_normals(&b, g.vertex_count)?;
                }
                ChunkKind::CameraMapDeflate => {
                    let b = self.read_chunk(index)?;
                    self.decode_camera_map_chunk(&b)?;
                }
                ChunkKind::Unknown => {
                    self.read_chunk(index)?;
                }
                _ => {
                    self.read_texture(index)?;
                }
            }
        }
        Ok(VerifyReport {
            chunks: count,
            bytes,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crc32_matches_known_vectors() {
        assert_eq!(crc32(b""), 0);
        assert_eq!(crc32(b"123456789"), 0xCBF4_3926);
        assert_eq!(
            crc32(b"The quick brown fox jumps over the lazy dog"),
            0x414F_A339
        );
    }

    #[test]
    fn header_and_footer_bytes() {
        let h = header_bytes(1);
        assert_eq!(h, *b"\x89FVVPKG\n\x01\0\0\0\0\0\0\0");
        let f = Footer {
            manifest_offset: 0x0102,
            manifest_len: 0x30,
            manifest_crc: 0xAABB_CCDD,
        };
        let b = f.to_bytes();
        assert_eq!(&b[0..8], &[0x02, 0x01, 0, 0, 0, 0, 0, 0]);
        assert_eq!(&b[8..16], &[0x30, 0, 0, 0, 0, 0, 0, 0]);
        assert_eq!(&b[16..20], &[0xDD, 0xCC, 0xBB, 0xAA]);
        assert_eq!(&b[20..24], &[0; 4]);
        assert_eq!(&b[24..], b"FVVPKEND");
        assert_eq!(Footer::parse(&b), Some(f));
        let mut bad = b;
        bad[21] = 1;
        assert_eq!(Footer::parse(&bad), None);
        bad = b;
        bad[31] = b'X';
        assert_eq!(Footer::parse(&bad), None);
    }

    #[test]
    fn partial_path_appends_a_suffix() {
        assert_eq!(
            partial_path(Path::new("out/a.fvvpkg")),
            Path::new("out/a.fvvpkg.partial")
        );
        assert_eq!(partial_path(Path::new("a")), Path::new("a.partial"));
    }
}
