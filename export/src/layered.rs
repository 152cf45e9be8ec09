//! The layered export: a capture sequence into a package that a player
//! renders with Eq. 1. Per frame, the quantised positions (predicted from
//! the frames before; the player derives the normals from them) and the
//! λ texture layers: the colour block-compressed
//! in the chosen format and each layer's camera map as a lossless deflated
//! chunk (a lossy alpha can name the wrong camera; `fvv bench encoders`
//! measures by how much). The mesh is written once; vertices are split
//! where a UV seam gives one position two texture coordinates, so the
//! package's mesh has one UV per vertex.

use std::collections::HashMap;
use std::ops::Range;
use std::path::{Path, PathBuf};
use std::time::Instant;

use glam::{Vec2, Vec3};
use serde::Serialize;

use fvv_core::progress::Progress;
use fvv_core::raster::NO_TRI;
use fvv_core::sequence::Sequence;
use fvv_package::codec::camera_map::encode_camera_map;
use fvv_package::codec::mesh::{encode_mesh, encode_sources};
use fvv_package::codec::positions::QuantBounds;
use fvv_package::codec::predicted::SequenceEncoder;
use fvv_package::format::max_mip_count;
use fvv_package::ktx2::Supercompression;
use fvv_package::manifest::{
    BlendParams, BlendRule, DefaultLights, Geometry, Modes, RuntimeCamera, Skipped,
};
use fvv_package::{ChunkKind, Manifest, PackageFile, TextureFormat};

use crate::camera::{fill_unread, readable_texels, split_layer};
use crate::{EncodeParams, ExportError, encode_rgba};

/// Texels of the gutter kept around the charts (see
/// [`readable_texels`]): every tap of Eq. 1 at the base level.
pub const READ_RADIUS: u32 = 2;

/// What [`export_layered`] writes.
#[derive(Debug, Clone, PartialEq)]
pub struct LayeredParams {
    /// Side of the texture layers in texels (≤ 2048, what phones sample).
    pub uv_size: u32,
    /// Layers per frame (λ).
    pub layers: usize,
    /// Colour format of the layers.
    pub format: TextureFormat,
    /// Encoder effort and mips.
    pub encode: EncodeParams,
    /// Frames exported (None: all).
    pub frames: Option<Range<usize>>,
    /// Frames per second the player plays at.
    pub frame_rate: f32,
    /// Cameras blended (k), the angular fall-off γ of Eq. 1 and the rule
    /// the player blends by.
    pub blend: BlendParams,
    /// How the layers' KTX2 levels are stored. With zlib, the colour of
    /// texels no camera map names is first made constant per block
    /// ([`fill_unread`]), so what no renderer reads costs almost nothing.
    pub supercompression: Supercompression,
}

impl Default for LayeredParams {
    fn default() -> Self {
        Self {
            uv_size: 1024,
            layers: 4,
            // 2 bits per texel: the budget of a phone (see `fvv bench encoders`).
            format: TextureFormat::Astc8x8Srgb,
            encode: EncodeParams::default(),
            frames: None,
            frame_rate: 30.0,
            blend: BlendParams {
                k: 3,
                gamma: 0.7,
                rule: stored_blend_rule(fvv_core::blend::BlendRule::default()),
            },
            supercompression: Supercompression::Zlib,
        }
    }
}

/// How a manifest spells the renderer's blend rule `rule`.
#[must_use]
pub fn stored_blend_rule(rule: fvv_core::blend::BlendRule) -> BlendRule {
    use fvv_core::blend::BlendRule as Render;
    match rule {
        Render::Paper => BlendRule::Paper,
        Render::Ulr => BlendRule::Ulr,
        Render::Natural => BlendRule::Natural,
    }
}

/// What an export wrote.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ExportReport {
    /// The package.
    pub path: PathBuf,
    /// Frames written.
    pub frames: usize,
    /// Layers per frame.
    pub layers: usize,
    /// Colour format of the layers.
    pub format: String,
    /// Bytes of the package file.
    pub bytes: u64,
    /// Bytes per kind of chunk (colour layers, camera maps, positions, …).
    pub bytes_by_kind: Vec<(String, u64)>,
    /// Bytes per 10 s at the package's frame rate.
    pub bytes_per_10s: f64,
    /// Bytes the same layers take uncompressed (RGBA8, base level only).
    pub uncompressed_layer_bytes: u64,
    /// Bytes the layers' block data would take without supercompression.
    pub block_layer_bytes: u64,
    /// Share of the layers' texels no camera map names (colour nobody
    /// reads), over all exported layers.
    pub unread_texel_share: f64,
    /// What the export left out and the bytes that saved (also in the
    /// package's manifest).
    pub skipped: Vec<Skipped>,
    /// Capture cameras no texel of any exported layer names (kept in the
    /// manifest, which gives the camera-map order).
    pub unused_cameras: Vec<String>,
    /// Relit: share of the detail texels read whose `k_D` lay beyond the
    /// package's `detail_range` and was clipped (0 for layered).
    pub detail_clipped_share: f64,
    /// Vertices after splitting at UV seams, and of the capture's mesh.
    pub vertices: (usize, usize),
    /// Largest position error per axis the quantisation allows.
    pub position_error: [f32; 3],
    /// Seconds the export took.
    pub seconds: f64,
}

/// The capture's topology with one UV per vertex, as a package stores it.
#[derive(Debug, Clone, PartialEq)]
pub struct SplitMesh {
    /// For each package vertex, the capture vertex it copies.
    pub source: Vec<u32>,
    /// Each package vertex's UV.
    pub uvs: Vec<Vec2>,
    /// Triangles over package vertices.
    pub indices: Vec<u32>,
}

/// Splits `seq`'s vertices where a UV seam gives one position two texture
/// coordinates, in the order of first use by the triangles (so the same
/// capture always splits the same way).
#[must_use]
pub fn split_at_seams(seq: &Sequence) -> SplitMesh {
    let topo = &seq.scene().topology;
    let mut index: HashMap<(u32, u32), u32> = HashMap::new();
    let (mut source, mut uvs, mut indices) = (Vec::new(), Vec::new(), Vec::new());
    for (t, tu) in topo.tris.iter().zip(&topo.tri_uvs) {
        for k in 0..3 {
            let key = (t[k], tu[k]);
            let i = *index.entry(key).or_insert_with(|| {
                source.push(t[k]);
                uvs.push(topo.uvs.get(tu[k] as usize).copied().unwrap_or(Vec2::ZERO));
                (source.len() - 1) as u32
            });
            indices.push(i);
        }
    }
    SplitMesh {
        source,
        uvs,
        indices,
    }
}

/// Frames from one keyframe of the positions to the next (one second at
/// 30 fps): a player that seeks decodes at most this many small chunks.
pub const KEYFRAME_INTERVAL: u32 = 30;

/// The geometry every package holds: the seam-split mesh and which capture
/// vertex each of its vertices copies, once; per frame the capture's
/// positions quantised in the box of every exported frame and predicted
/// from the frames before (`fvv_package::codec::predicted`). No normals:
/// the reader computes the capture mesh's area-weighted normals from the
/// positions, as the layer builder does.
pub(crate) struct GeometryWriter {
    pub mesh: SplitMesh,
    /// Capture positions of each exported frame.
    pub positions: Vec<Vec<Vec3>>,
    pub bounds: QuantBounds,
    /// Vertices of the capture's mesh.
    source_count: u32,
    encoder: SequenceEncoder,
}

impl GeometryWriter {
    pub fn new(seq: &Sequence, frames: Range<usize>) -> Result<Self, ExportError> {
        let mut positions = Vec::with_capacity(frames.len());
        for f in frames {
            positions.push(
                seq.positions(f)
                    .map_err(|e| ExportError::Input(e.to_string()))?,
            );
        }
        let bounds = QuantBounds::around(positions.iter().map(Vec::as_slice))?;
        let source_count = u32::try_from(positions.first().map_or(0, Vec::len))
            .map_err(|_| ExportError::Input("more than 2³² vertices".into()))?;
        Ok(Self {
            mesh: split_at_seams(seq),
            positions,
            bounds,
            source_count,
            encoder: SequenceEncoder::new(bounds, KEYFRAME_INTERVAL)?,
        })
    }

    /// Writes the mesh and vertex sources chunks; `add` counts bytes per kind.
    pub fn write_mesh(
        &self,
        file: &mut PackageFile,
        add: &mut impl FnMut(&'static str, usize),
    ) -> Result<(), ExportError> {
        let bytes = encode_mesh(&self.mesh.indices, &self.mesh.uvs)?;
        add("mesh", bytes.len());
        file.add_chunk(ChunkKind::Mesh, None, &bytes)?;
        let bytes = encode_sources(&self.mesh.source, self.source_count)?;
        add("mesh", bytes.len());
        file.add_chunk(ChunkKind::VertexSources, None, &bytes)?;
        Ok(())
    }

    /// Writes exported frame `j`'s positions; frames go in order.
    pub fn write_frame(
        &mut self,
        file: &mut PackageFile,
        j: usize,
        add: &mut impl FnMut(&'static str, usize),
    ) -> Result<(), ExportError> {
        debug_assert_eq!(self.encoder.next_frame() as usize, j);
        let p = self.encoder.encode_next(&self.positions[j])?;
        add("positions", p.len());
        file.add_chunk(ChunkKind::PredictedPositions, Some(j as u32), &p)?;
        Ok(())
    }

    /// The manifest's geometry entry.
    pub fn manifest_geometry(&self) -> Geometry {
        Geometry {
            vertex_count: self.mesh.source.len() as u32,
            triangle_count: (self.mesh.indices.len() / 3) as u32,
            bounds: self.bounds,
            source_vertex_count: self.source_count,
            keyframe_interval: KEYFRAME_INTERVAL,
        }
    }
}

pub(crate) fn runtime_camera(c: &fvv_core::camera::Camera) -> RuntimeCamera {
    let m = c.camera_to_world();
    RuntimeCamera {
        name: c.name.clone(),
        position: c.centre(),
        forward: (-m.z_axis.truncate()).normalize_or_zero(),
        up: m.y_axis.truncate().normalize_or_zero(),
        width: c.width,
        height: c.height,
        fx: c.fx,
        fy: c.fy,
        cx: c.cx,
        cy: c.cy,
    }
}

/// What a layered export leaves out: the layers beyond λ and the mips the
/// shader never reads (their block data, exact for fixed-rate formats),
/// and what supercompression removed from the layer chunks
/// (`plain_bytes`: those chunks without it), mostly unread texels' blocks.
fn skipped_parts(
    params: &LayeredParams,
    cameras: usize,
    frames: u64,
    by_kind: &HashMap<&'static str, u64>,
    plain_bytes: u64,
) -> Vec<Skipped> {
    let size = params.uv_size;
    let base = params.format.level_bytes(size, size, 0);
    let mut out = Vec::new();
    let beyond = cameras.saturating_sub(params.layers) as u64;
    if beyond > 0 {
        out.push(Skipped {
            kind: format!("layers {}..{cameras}", params.layers),
            reason: format!(
                "beyond λ = {}: each holds a worse-scored camera per texel",
                params.layers
            ),
            bytes: beyond * frames * base,
        });
    }
    if !params.encode.mips {
        let chain: u64 = (1..max_mip_count(size, size))
            .map(|l| params.format.level_bytes(size, size, l))
            .sum();
        out.push(Skipped {
            kind: "layer mips".into(),
            reason: "the layered shader reads the base level only (texel loads at the atlas's resolution)"
                .into(),
            bytes: chain * frames * params.layers as u64,
        });
    }
    let stored = by_kind.get("layers").copied().unwrap_or(0);
    if params.supercompression != Supercompression::None && plain_bytes > stored {
        out.push(Skipped {
            kind: "unread texel blocks".into(),
            reason: "no camera map names their texels: one colour per block, then zlib".into(),
            bytes: plain_bytes - stored,
        });
    }
    out
}

/// Writes `seq`'s frames as a layered package at `out` (through a
/// `.partial` file renamed when complete, so an interrupted export never
/// leaves a package that looks whole). Returns None when cancelled.
pub fn export_layered(
    seq: &Sequence,
    out: &Path,
    params: &LayeredParams,
    progress: &Progress,
) -> Result<Option<ExportReport>, ExportError> {
    let start = Instant::now();
    let frames = params.frames.clone().unwrap_or(0..seq.frames());
    if frames.is_empty() || frames.end > seq.frames() {
        return Err(ExportError::Input(format!(
            "frames {frames:?} of a sequence of {}",
            seq.frames()
        )));
    }
    let cameras = seq.cameras();
    let ncams = u8::try_from(cameras.len())
        .map_err(|_| ExportError::Input(format!("{} cameras, at most 255", cameras.len())))?;
    progress.start(frames.len() + 1);
    let mut geometry = GeometryWriter::new(seq, frames.clone())?;
    let mut file = PackageFile::create(out)?;
    let mut by_kind: HashMap<&'static str, u64> = HashMap::new();
    let mut add = |what: &'static str, n: usize| *by_kind.entry(what).or_default() += n as u64;
    geometry.write_mesh(&mut file, &mut add)?;
    progress.advance();
    let size = params.uv_size;
    let (mut uncompressed, mut block_bytes, mut unread, mut texels) = (0u64, 0u64, 0u64, 0u64);
    let atlas = seq
        .atlas(size)
        .map_err(|e| ExportError::Input(e.to_string()))?;
    let covered: Vec<bool> = atlas.texels.tri.iter().map(|&t| t != NO_TRI).collect();
    let readable = readable_texels(&covered, size, READ_RADIUS);
    // Camera ids any layer names (index 0 is "none").
    let mut named = vec![false; cameras.len() + 1];
    // The layer chunks' bytes had they not been supercompressed.
    let mut plain_bytes = 0u64;
    let topo = &seq.scene().topology;
    for (j, f) in frames.clone().enumerate() {
        if progress.is_cancelled() {
            return Ok(None);
        }
        let frame = j as u32;
        geometry.write_frame(&mut file, j, &mut add)?;
        let stack = seq
            .layer_stack(f, size, params.layers)
            .map_err(|e| ExportError::Input(e.to_string()))?;
        for (l, layer) in stack.layers.iter().enumerate() {
            let mut split = split_layer(layer.as_raw(), ncams)?;
            // The gutter beyond the taps' reach names no camera: the
            // player never reads it, and a zero map costs nothing.
            for (c, &r) in split.camera_map.iter_mut().zip(&readable) {
                if !r {
                    *c = 0;
                }
            }
            uncompressed += layer.as_raw().len() as u64;
            unread += split.camera_map.iter().filter(|&&c| c == 0).count() as u64;
            for &c in &split.camera_map {
                named[c as usize] = true;
            }
            texels += split.camera_map.len() as u64;
            if params.supercompression != Supercompression::None {
                fill_unread(
                    &mut split.color,
                    &split.camera_map,
                    size,
                    size,
                    params.format.block_dims(),
                )?;
            }
            let tex = encode_rgba(&split.color, size, size, params.format, &params.encode)?;
            block_bytes += tex.payload_bytes() as u64;
            let ktx = tex.to_ktx2_with(params.supercompression)?;
            plain_bytes += match params.supercompression {
                Supercompression::None => ktx.len(),
                _ => tex.to_ktx2()?.len(),
            } as u64;
            add("layers", ktx.len());
            file.add_texture(ChunkKind::LayerTexture, Some(frame), Some(l as u32), &ktx)?;
            let map = encode_camera_map(&split.camera_map, size, size, ncams)?;
            add("camera maps", map.len());
            file.add_camera_map(Some(frame), l as u32, &map)?;
        }
        progress.advance();
    }
    let skipped = skipped_parts(
        params,
        cameras.len(),
        frames.len() as u64,
        &by_kind,
        plain_bytes,
    );
    let unused_cameras: Vec<String> = cameras
        .iter()
        .zip(&named[1..])
        .filter(|(_, n)| !**n)
        .map(|(c, _)| c.name.clone())
        .collect();
    let manifest = Manifest {
        format_version: 0,
        frame_rate: params.frame_rate,
        frame_count: frames.len() as u32,
        cameras: cameras.iter().map(runtime_camera).collect(),
        blend: params.blend,
        layers: params.layers as u32,
        modes: Modes {
            layered: true,
            relit: false,
        },
        materials: Vec::new(),
        lights: DefaultLights::default(),
        detail_range: 0.0,
        geometry: geometry.manifest_geometry(),
        texture_size: size,
        chunks: Vec::new(),
        skipped: skipped.clone(),
    };
    let path = file.finish(manifest)?;
    let bytes = std::fs::metadata(&path)
        .map_err(|e| ExportError::Input(format!("{}: {e}", path.display())))?
        .len();
    let mut bytes_by_kind: Vec<(String, u64)> = by_kind
        .into_iter()
        .map(|(k, v)| (k.to_string(), v))
        .collect();
    bytes_by_kind.sort();
    Ok(Some(ExportReport {
        path,
        frames: frames.len(),
        layers: params.layers,
        format: format!("{:?}", params.format),
        bytes,
        bytes_by_kind,
        bytes_per_10s: bytes as f64 / frames.len() as f64 * f64::from(params.frame_rate) * 10.0,
        uncompressed_layer_bytes: uncompressed,
        block_layer_bytes: block_bytes,
        unread_texel_share: unread as f64 / texels.max(1) as f64,
        skipped,
        unused_cameras,
        detail_clipped_share: 0.0,
        vertices: (geometry.mesh.source.len(), topo.vertex_count),
        position_error: geometry.bounds.max_error().to_array(),
        seconds: start.elapsed().as_secs_f64(),
    }))
}
