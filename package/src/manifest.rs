//! The manifest: the JSON document at the end of a package that says what
//! the package holds and where each chunk lies.
//!
//! Unknown fields are ignored on reading, so a later writer may add fields
//! with defaults without a version bump (see `docs/PACKAGE.md`).
//! [`Manifest::validate`] checks every field a reader relies on before any
//! chunk is read.

use std::collections::HashSet;

use glam::Vec3;
use serde::{Deserialize, Serialize};

use crate::codec::mesh::{mesh_bytes, sources_bytes};
use crate::codec::normals::normals_bytes;
use crate::codec::positions::{QuantBounds, positions_bytes};
use crate::format::{TextureFormat, check_texture_extent};
use crate::{MAX_TEXTURE_SIZE, PackageError};

/// Most capture cameras a package may name (camera maps hold a u8 index).
pub const MAX_CAMERAS: usize = 255;
/// Most texture layers λ.
pub const MAX_LAYERS: u32 = 16;
/// Most materials (material maps hold a u8 label).
pub const MAX_MATERIALS: usize = 256;
/// Most lights in the default lighting (the relight shader's array).
pub const MAX_LIGHTS: usize = 4;
/// Most vertices of the mesh (16 Mi: far beyond a phone's budget).
pub const MAX_VERTICES: u32 = 1 << 24;
/// Most triangles of the mesh.
pub const MAX_TRIANGLES: u32 = 1 << 25;
/// Most frames of a sequence (over nine hours at 30 fps).
pub const MAX_FRAMES: u32 = 1_000_000;
/// Largest camera image side accepted, in pixels.
pub const MAX_CAMERA_SIZE: u32 = 1 << 14;
/// Longest name (camera, material), in bytes.
pub const MAX_NAME_BYTES: usize = 256;

/// What a package holds and where.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    /// Format version of the package; equal to the header's. Filled in by
    /// the writer.
    #[serde(default)]
    pub format_version: u32,
    /// Playback rate in frames per second, positive.
    pub frame_rate: f32,
    /// Frames in the sequence, numbered `0..frame_count`; at least 1.
    pub frame_count: u32,
    /// The capture cameras the layered textures were made from, in
    /// camera-map order (value `i` of a camera map is `cameras[i]`).
    pub cameras: Vec<RuntimeCamera>,
    /// Parameters of Eq. 1's blend of the nearest cameras.
    pub blend: BlendParams,
    /// Texture layers λ per frame (1..=16 when `modes.layered`).
    pub layers: u32,
    /// Which ways of drawing the package supports.
    pub modes: Modes,
    /// Materials of Eq. 2, indexed by the material map's labels.
    #[serde(default)]
    pub materials: Vec<Material>,
    /// The lighting a relit package starts with.
    #[serde(default)]
    pub lights: DefaultLights,
    /// Detail maps in a unorm format store `k_D` per channel as
    /// `(k_D / detail_range + 1) / 2`: the largest `|k_D|` they hold.
    /// 0 when the package has none.
    #[serde(default)]
    pub detail_range: f32,
    /// Mesh counts and the quantisation box of the positions.
    pub geometry: Geometry,
    /// Side of the UV atlas the textures were made at, in texels
    /// (1..=2048; a texture chunk may be smaller, e.g. a detail map).
    pub texture_size: u32,
    /// Every chunk of the file. Filled in by the writer.
    #[serde(default)]
    pub chunks: Vec<ChunkEntry>,
    /// What the exporter left out, for its report.
    #[serde(default)]
    pub skipped: Vec<Skipped>,
}

/// A capture camera as a renderer needs it, in the capture's convention
/// (OpenGL: the camera looks down its local −Z with +Y up in the image,
/// pixel origin at the top left).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RuntimeCamera {
    /// Camera name from the capture, non-empty.
    pub name: String,
    /// Centre of projection in world space, metres.
    pub position: Vec3,
    /// Unit viewing direction in world space (the camera's −Z axis).
    pub forward: Vec3,
    /// Unit image-up direction in world space (the camera's +Y axis),
    /// orthogonal to `forward`.
    pub up: Vec3,
    /// Image width in pixels.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
    /// Focal length in x, pixels.
    pub fx: f32,
    /// Focal length in y, pixels.
    pub fy: f32,
    /// Principal point x, pixels from the left edge.
    pub cx: f32,
    /// Principal point y, pixels from the top edge.
    pub cy: f32,
}

/// How the layered view blends the capture cameras.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct BlendParams {
    /// Cameras blended: the nearest per view for Eq. 1, per pixel for the
    /// unstructured lumigraph; `1..=cameras.len()`.
    pub k: u32,
    /// Angular fall-off γ of Eq. 1 in radians, positive.
    pub gamma: f32,
    /// The rule the package was made and checked with. Packages written
    /// before the field existed were played by Eq. 1, so it defaults to
    /// [`BlendRule::Paper`].
    #[serde(default)]
    pub rule: BlendRule,
}

/// The blend rules of `fvv_core::blend::BlendRule`, as a manifest spells
/// them (`"paper"`, `"ulr"`, `"natural"`); the package format knows nothing
/// of how they are computed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum BlendRule {
    /// Eq. 1 of the method: the k cameras nearest the viewer.
    #[default]
    Paper,
    /// Unstructured-lumigraph weights per pixel.
    Ulr,
    /// Natural-neighbour weights over the camera directions.
    Natural,
}

/// Ways of drawing a package; at least one is set.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Modes {
    /// View-dependent layered textures (Eq. 1): needs λ layer textures per
    /// frame.
    pub layered: bool,
    /// Relighting (Eq. 2): needs normals per frame, a material map and the
    /// materials table.
    pub relit: bool,
}

/// One material of Eq. 2.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Material {
    /// Label of the material in the material map, unique.
    pub id: u8,
    /// Name the artist gave it.
    pub name: String,
    /// Albedo `k_d`, linear RGB, each channel in `[0, 1]`.
    pub kd: Vec3,
    /// Specular strength `i_s`, non-negative.
    pub i_s: f32,
    /// Detail weight ρ, finite (0: no detail map).
    pub rho: f32,
}

/// The default lights of Eq. 2.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DefaultLights {
    /// Ambient strength `i_a`, non-negative.
    pub ambient: f32,
    /// Diffuse strength `i_d` of a light of strength 1, non-negative.
    pub diffuse: f32,
    /// Directional lights, at most [`MAX_LIGHTS`].
    pub lights: Vec<Light>,
}

impl Default for DefaultLights {
    /// `core::relight::Lighting::default()`: one light from above and in
    /// front, `i_a + i_d = 1`.
    fn default() -> Self {
        Self {
            ambient: 0.25,
            diffuse: 0.75,
            lights: vec![Light {
                direction: Vec3::new(0.0, 0.7, 0.7).normalize_or_zero(),
                strength: 1.0,
            }],
        }
    }
}

/// One directional light.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Light {
    /// Unit vector from the scene towards the light.
    pub direction: Vec3,
    /// Scales the light's diffuse and specular terms, non-negative.
    pub strength: f32,
}

/// The mesh's counts and the box its positions are quantised in.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Geometry {
    /// Vertices of the mesh (the same every frame), `1..=MAX_VERTICES`.
    pub vertex_count: u32,
    /// Triangles of the mesh, `1..=MAX_TRIANGLES`.
    pub triangle_count: u32,
    /// Quantisation box of every frame's positions.
    pub bounds: QuantBounds,
    /// Format version 2: vertices of the welded mesh, whose positions the
    /// [`ChunkKind::PredictedPositions`] chunks hold
    /// (`1..=vertex_count`; the [`ChunkKind::VertexSources`] chunk maps
    /// each vertex to one). 0 in version 1.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub source_vertex_count: u32,
    /// Format version 2: every frame `f` with `f % keyframe_interval == 0`
    /// is coded without reference to another frame, and the others refer
    /// only to frames since the last such one (`1..=MAX_FRAMES`). 0 in
    /// version 1.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub keyframe_interval: u32,
}

// serde's `skip_serializing_if` passes a reference.
#[allow(clippy::trivially_copy_pass_by_ref)]
fn is_zero(v: &u32) -> bool {
    *v == 0
}

/// What a chunk holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ChunkKind {
    /// Topology and UVs ([`crate::codec::mesh`]); one, not per frame.
    Mesh,
    /// One frame's positions ([`crate::codec::positions`]).
    Positions,
    /// One frame's normals ([`crate::codec::normals`]); version 1 only
    /// (version 2 derives them from the positions).
    Normals,
    /// Version 2: which welded vertex each mesh vertex is a copy of
    /// ([`crate::codec::mesh::decode_sources`]); one, not per frame.
    VertexSources,
    /// Version 2: one frame's positions of the welded mesh, predicted from
    /// earlier frames ([`crate::codec::predicted`]).
    PredictedPositions,
    /// One of a frame's λ view-dependent texture layers (KTX2, colour).
    LayerTexture,
    /// Which camera each texel of a layer came from (KTX2, `r8_uint`).
    CameraMap,
    /// Which camera each texel of a layer came from, deflated
    /// ([`crate::codec::camera_map`]): lossless and a few percent of the
    /// `r8_uint` texture's size. A frame's layer uses this when present.
    CameraMapDeflate,
    /// The material label of each texel (KTX2, `r8_uint`).
    MaterialMap,
    /// The detail map `k_D` of Eq. 2 (KTX2).
    DetailMap,
    /// A kind a newer writer added; readers skip it.
    #[serde(other)]
    Unknown,
}

impl ChunkKind {
    /// Whether the chunk is a KTX2 texture.
    #[must_use]
    pub const fn is_texture(self) -> bool {
        matches!(
            self,
            Self::LayerTexture | Self::CameraMap | Self::MaterialMap | Self::DetailMap
        )
    }
}

/// Format, size and mip count of a texture chunk, as in its KTX2 header.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct TextureInfo {
    /// GPU format of every level.
    pub format: TextureFormat,
    /// Base level width in pixels, `1..=2048`.
    pub width: u32,
    /// Base level height in pixels, `1..=2048`.
    pub height: u32,
    /// Mip levels, `1..=floor(log2(max(width, height))) + 1`.
    pub mip_count: u32,
    /// Levels stored as zlib streams (KTX2 `supercompressionScheme` 3),
    /// inflated by the reader to their exact sizes.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub zlib: bool,
}

/// Where one chunk lies and what it holds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ChunkEntry {
    /// What the chunk holds.
    pub kind: ChunkKind,
    /// Frame it belongs to; `None` for chunks shared by every frame.
    #[serde(default)]
    pub frame: Option<u32>,
    /// Texture layer (`0..layers`) of a layer texture or camera map.
    #[serde(default)]
    pub layer: Option<u32>,
    /// Offset of the first byte from the start of the file.
    pub offset: u64,
    /// Length in bytes, positive.
    pub size: u64,
    /// CRC-32 (IEEE) of the chunk's bytes.
    pub crc32: u32,
    /// Format and size of a texture chunk; `None` for geometry.
    #[serde(default)]
    pub texture: Option<TextureInfo>,
}

/// Something the exporter left out, and what leaving it out saved.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Skipped {
    /// What was left out, free-form (e.g. `"detail_map"`, `"layer 3"`).
    pub kind: String,
    /// Why (e.g. `"material has rho 0"`).
    pub reason: String,
    /// Bytes not written.
    pub bytes: u64,
}

fn invalid(field: impl Into<String>, reason: impl Into<String>) -> PackageError {
    PackageError::InvalidField {
        field: field.into(),
        reason: reason.into(),
    }
}

fn finite(field: &str, v: f32) -> Result<(), PackageError> {
    if v.is_finite() {
        Ok(())
    } else {
        Err(invalid(field, format!("{v} is not finite")))
    }
}

fn non_negative(field: &str, v: f32) -> Result<(), PackageError> {
    if v.is_finite() && v >= 0.0 {
        Ok(())
    } else {
        Err(invalid(
            field,
            format!("{v} must be finite and non-negative"),
        ))
    }
}

fn finite3(field: &str, v: Vec3) -> Result<(), PackageError> {
    if v.is_finite() {
        Ok(())
    } else {
        Err(invalid(field, format!("{v:?} is not finite")))
    }
}

fn unit(field: &str, v: Vec3) -> Result<(), PackageError> {
    if v.is_finite() && (v.length() - 1.0).abs() <= 1e-3 {
        Ok(())
    } else {
        Err(invalid(field, format!("{v:?} must be a unit vector")))
    }
}

fn name(field: &str, s: &str) -> Result<(), PackageError> {
    if s.is_empty() || s.len() > MAX_NAME_BYTES {
        Err(invalid(
            field,
            format!("name must be 1..={MAX_NAME_BYTES} bytes, is {}", s.len()),
        ))
    } else {
        Ok(())
    }
}

impl RuntimeCamera {
    fn validate(&self, i: usize) -> Result<(), PackageError> {
        let f = |s: &str| format!("cameras[{i}].{s}");
        name(&f("name"), &self.name)?;
        finite3(&f("position"), self.position)?;
        unit(&f("forward"), self.forward)?;
        unit(&f("up"), self.up)?;
        if self.forward.dot(self.up).abs() > 1e-3 {
            return Err(invalid(f("up"), "must be orthogonal to forward"));
        }
        for (field, v) in [("width", self.width), ("height", self.height)] {
            if v == 0 || v > MAX_CAMERA_SIZE {
                return Err(invalid(
                    f(field),
                    format!("{v} is outside 1..={MAX_CAMERA_SIZE}"),
                ));
            }
        }
        for (field, v) in [("fx", self.fx), ("fy", self.fy)] {
            if !(v.is_finite() && v > 0.0) {
                return Err(invalid(
                    f(field),
                    format!("{v} must be finite and positive"),
                ));
            }
        }
        finite(&f("cx"), self.cx)?;
        finite(&f("cy"), self.cy)
    }
}

/// Where chunks may lie: after the header and before the manifest.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ChunkArea {
    /// First byte after the header.
    pub start: u64,
    /// First byte of the manifest.
    pub end: u64,
}

impl Manifest {
    /// Checks every field against its documented range, and every chunk
    /// entry against the file's chunk area, the other entries and the
    /// manifest's counts. Nothing is read or allocated by file contents
    /// beyond the manifest itself (the bookkeeping is one entry per chunk).
    pub fn validate(&self, area: ChunkArea) -> Result<(), PackageError> {
        self.validate_scalars()?;
        self.validate_chunks(area)?;
        self.validate_required()
    }

    fn validate_scalars(&self) -> Result<(), PackageError> {
        if !(self.frame_rate.is_finite() && self.frame_rate > 0.0) {
            return Err(invalid(
                "frame_rate",
                format!("{} must be positive", self.frame_rate),
            ));
        }
        if self.frame_count == 0 || self.frame_count > MAX_FRAMES {
            return Err(invalid(
                "frame_count",
                format!("{} is outside 1..={MAX_FRAMES}", self.frame_count),
            ));
        }
        if self.cameras.len() > MAX_CAMERAS {
            return Err(invalid(
                "cameras",
                format!("{} cameras, at most {MAX_CAMERAS}", self.cameras.len()),
            ));
        }
        for (i, c) in self.cameras.iter().enumerate() {
            c.validate(i)?;
        }
        if !self.modes.layered && !self.modes.relit {
            return Err(invalid(
                "modes",
                "neither layered nor relit: nothing to draw",
            ));
        }
        if !(self.blend.gamma.is_finite() && self.blend.gamma > 0.0) {
            return Err(invalid(
                "blend.gamma",
                format!("{} must be positive", self.blend.gamma),
            ));
        }
        if self.layers > MAX_LAYERS {
            return Err(invalid(
                "layers",
                format!("{} is more than {MAX_LAYERS}", self.layers),
            ));
        }
        if self.modes.layered {
            if self.layers == 0 {
                return Err(invalid(
                    "layers",
                    "a layered package needs at least one layer",
                ));
            }
            if self.blend.k == 0 || self.blend.k as usize > self.cameras.len() {
                return Err(invalid(
                    "blend.k",
                    format!(
                        "{} is outside 1..={} (the camera count)",
                        self.blend.k,
                        self.cameras.len()
                    ),
                ));
            }
        }
        if self.materials.len() > MAX_MATERIALS {
            return Err(invalid(
                "materials",
                format!("{} materials", self.materials.len()),
            ));
        }
        let mut ids = HashSet::new();
        for (i, m) in self.materials.iter().enumerate() {
            let f = |s: &str| format!("materials[{i}].{s}");
            if !ids.insert(m.id) {
                return Err(invalid(f("id"), format!("id {} repeats", m.id)));
            }
            name(&f("name"), &m.name)?;
            if !(m.kd.is_finite() && m.kd.cmpge(Vec3::ZERO).all() && m.kd.cmple(Vec3::ONE).all()) {
                return Err(invalid(f("kd"), format!("{:?} must lie in [0, 1]", m.kd)));
            }
            non_negative(&f("i_s"), m.i_s)?;
            finite(&f("rho"), m.rho)?;
        }
        if self.modes.relit && self.materials.is_empty() {
            return Err(invalid(
                "materials",
                "a relit package needs at least one material",
            ));
        }
        non_negative("detail_range", self.detail_range)?;
        non_negative("lights.ambient", self.lights.ambient)?;
        non_negative("lights.diffuse", self.lights.diffuse)?;
        if self.lights.lights.len() > MAX_LIGHTS {
            return Err(invalid(
                "lights.lights",
                format!("{} lights, at most {MAX_LIGHTS}", self.lights.lights.len()),
            ));
        }
        for (i, l) in self.lights.lights.iter().enumerate() {
            unit(&format!("lights.lights[{i}].direction"), l.direction)?;
            non_negative(&format!("lights.lights[{i}].strength"), l.strength)?;
        }
        let g = &self.geometry;
        if g.vertex_count == 0 || g.vertex_count > MAX_VERTICES {
            return Err(invalid(
                "geometry.vertex_count",
                format!("{} is outside 1..={MAX_VERTICES}", g.vertex_count),
            ));
        }
        if g.triangle_count == 0 || g.triangle_count > MAX_TRIANGLES {
            return Err(invalid(
                "geometry.triangle_count",
                format!("{} is outside 1..={MAX_TRIANGLES}", g.triangle_count),
            ));
        }
        g.bounds.check()?;
        if self.format_version >= 2 {
            if g.source_vertex_count == 0 || g.source_vertex_count > g.vertex_count {
                return Err(invalid(
                    "geometry.source_vertex_count",
                    format!(
                        "{} is outside 1..={} (the vertex count)",
                        g.source_vertex_count, g.vertex_count
                    ),
                ));
            }
            if g.keyframe_interval == 0 || g.keyframe_interval > MAX_FRAMES {
                return Err(invalid(
                    "geometry.keyframe_interval",
                    format!("{} is outside 1..={MAX_FRAMES}", g.keyframe_interval),
                ));
            }
        }
        if self.texture_size == 0 || self.texture_size > MAX_TEXTURE_SIZE {
            return Err(invalid(
                "texture_size",
                format!("{} is outside 1..={MAX_TEXTURE_SIZE}", self.texture_size),
            ));
        }
        Ok(())
    }

    fn validate_entry(
        &self,
        index: usize,
        c: &ChunkEntry,
        area: ChunkArea,
    ) -> Result<(), PackageError> {
        let kind = c.kind;
        let bad = |reason: String| PackageError::BadChunkEntry {
            index,
            kind,
            reason,
        };
        let end = c
            .offset
            .checked_add(c.size)
            .ok_or(PackageError::ChunkOverflow {
                index,
                offset: c.offset,
                size: c.size,
            })?;
        if c.size == 0 || c.offset < area.start || end > area.end {
            return Err(PackageError::ChunkOutOfBounds {
                index,
                kind,
                offset: c.offset,
                size: c.size,
                start: area.start,
                end: area.end,
            });
        }
        if let Some(f) = c.frame
            && f >= self.frame_count
        {
            return Err(bad(format!(
                "frame {f} is not below frame_count {}",
                self.frame_count
            )));
        }
        if let Some(l) = c.layer
            && l >= self.layers
        {
            return Err(bad(format!(
                "layer {l} is not below layers {}",
                self.layers
            )));
        }
        if matches!(
            kind,
            ChunkKind::VertexSources | ChunkKind::PredictedPositions
        ) && self.format_version < 2
        {
            return Err(bad("this kind needs format version 2".into()));
        }
        let g = &self.geometry;
        let fixed = match kind {
            ChunkKind::Mesh => Some(mesh_bytes(g.vertex_count, g.triangle_count)),
            ChunkKind::Positions => Some(positions_bytes(g.vertex_count)),
            ChunkKind::Normals => Some(normals_bytes(g.vertex_count)),
            ChunkKind::VertexSources => Some(sources_bytes(g.vertex_count)),
            _ => None,
        };
        match kind {
            ChunkKind::Mesh | ChunkKind::VertexSources if c.frame.is_some() => {
                return Err(bad(
                    "the mesh is shared by every frame: frame must be absent".into(),
                ));
            }
            ChunkKind::Positions | ChunkKind::Normals | ChunkKind::PredictedPositions
                if c.frame.is_none() =>
            {
                return Err(bad("per-frame geometry needs a frame".into()));
            }
            ChunkKind::LayerTexture if c.layer.is_none() => {
                return Err(bad("a layer texture needs a layer".into()));
            }
            ChunkKind::LayerTexture
            | ChunkKind::CameraMap
            | ChunkKind::CameraMapDeflate
            | ChunkKind::Unknown => {}
            _ if c.layer.is_some() => {
                return Err(bad(
                    "only layer textures and camera maps have a layer".into()
                ));
            }
            _ => {}
        }
        if let Some(expected) = fixed
            && c.size != expected
        {
            return Err(PackageError::ChunkSize {
                index,
                kind,
                size: c.size,
                expected,
            });
        }
        match (kind.is_texture(), c.texture) {
            (true, None) => return Err(bad("a texture chunk needs texture info".into())),
            (false, Some(_)) if kind != ChunkKind::Unknown => {
                return Err(bad("only texture chunks have texture info".into()));
            }
            (true, Some(t)) => {
                check_texture_extent(t.width, t.height, t.mip_count)?;
                let integer = t.format.is_integer();
                let wants_integer = matches!(kind, ChunkKind::CameraMap | ChunkKind::MaterialMap);
                if integer != wants_integer {
                    return Err(bad(format!(
                        "format {:?} does not suit a {kind:?} (index maps are r8_uint, colour is not)",
                        t.format
                    )));
                }
                // The level payloads alone need this much; the KTX2 header more
                // (zlib streams: each at least 6 bytes, whatever they inflate to).
                let payload: u64 = (0..t.mip_count)
                    .map(|l| {
                        if t.zlib {
                            6
                        } else {
                            t.format.level_bytes(t.width, t.height, l)
                        }
                    })
                    .sum();
                if c.size < payload {
                    return Err(PackageError::ChunkSize {
                        index,
                        kind,
                        size: c.size,
                        expected: payload,
                    });
                }
            }
            _ => {}
        }
        Ok(())
    }

    fn validate_chunks(&self, area: ChunkArea) -> Result<(), PackageError> {
        let mut seen = HashSet::with_capacity(self.chunks.len());
        for (index, c) in self.chunks.iter().enumerate() {
            self.validate_entry(index, c, area)?;
            if c.kind != ChunkKind::Unknown && !seen.insert((c.kind, c.frame, c.layer)) {
                return Err(PackageError::DuplicateChunk {
                    index,
                    kind: c.kind,
                    frame: c.frame,
                    layer: c.layer,
                });
            }
        }
        let mut order: Vec<usize> = (0..self.chunks.len()).collect();
        order.sort_by_key(|&i| self.chunks[i].offset);
        for pair in order.windows(2) {
            let (a, b) = (&self.chunks[pair[0]], &self.chunks[pair[1]]);
            // Both ends were checked for overflow above.
            if a.offset + a.size > b.offset {
                return Err(PackageError::ChunkOverlap {
                    first: pair[0],
                    second: pair[1],
                });
            }
        }
        Ok(())
    }

    fn validate_required(&self) -> Result<(), PackageError> {
        let present: HashSet<(ChunkKind, Option<u32>, Option<u32>)> = self
            .chunks
            .iter()
            .map(|c| (c.kind, c.frame, c.layer))
            .collect();
        let has = |kind, frame: u32, layer: Option<u32>| {
            present.contains(&(kind, Some(frame), layer)) || present.contains(&(kind, None, layer))
        };
        let missing = |kind, frame: Option<u32>, layer: Option<u32>| PackageError::MissingChunk {
            kind,
            frame,
            layer,
        };
        if !present.contains(&(ChunkKind::Mesh, None, None)) {
            return Err(missing(ChunkKind::Mesh, None, None));
        }
        // Version 2 stores positions once per welded vertex, predicted, and
        // no normals; version 1 positions and normals per mesh vertex.
        let v2 = self.format_version >= 2;
        if v2 && !present.contains(&(ChunkKind::VertexSources, None, None)) {
            return Err(missing(ChunkKind::VertexSources, None, None));
        }
        let positions = if v2 {
            ChunkKind::PredictedPositions
        } else {
            ChunkKind::Positions
        };
        // Each frame needs its own chunks, so a frame count far beyond the
        // chunk count fails at the first absent frame.
        for f in 0..self.frame_count {
            if !present.contains(&(positions, Some(f), None)) {
                return Err(missing(positions, Some(f), None));
            }
            if self.modes.layered {
                for l in 0..self.layers {
                    if !has(ChunkKind::LayerTexture, f, Some(l)) {
                        return Err(missing(ChunkKind::LayerTexture, Some(f), Some(l)));
                    }
                    // A layer is useless without the map of its cameras.
                    if !has(ChunkKind::CameraMapDeflate, f, Some(l))
                        && !has(ChunkKind::CameraMap, f, Some(l))
                    {
                        return Err(missing(ChunkKind::CameraMapDeflate, Some(f), Some(l)));
                    }
                }
            }
            if self.modes.relit {
                if !v2 && !present.contains(&(ChunkKind::Normals, Some(f), None)) {
                    return Err(missing(ChunkKind::Normals, Some(f), None));
                }
                if !has(ChunkKind::MaterialMap, f, None) {
                    return Err(missing(ChunkKind::MaterialMap, Some(f), None));
                }
            }
        }
        Ok(())
    }
}
