//! Playing a relit package (Eq. 2): per frame the loading thread reads the
//! material and detail maps, samples the mesh over the atlas (the
//! G-buffer of texture-space shading) and rasterises a shadow map per
//! light; the GPU relights the atlas with the studio's WGSL
//! ([`RelightPass`]) and the mesh is drawn textured with it through the
//! [`LayeredPass`] (best-camera mode over one layer: the same bilinear
//! taps, empty texels left out, as `fvv_core::relight::texture_view`).

use std::path::Path;
use std::sync::Arc;
use std::time::{Duration, Instant};

use glam::{Vec2, Vec3};

use fvv_core::camera::Camera;
use fvv_core::layers::UvAtlas;
use fvv_core::mesh::Topology;
use fvv_core::relight::{KIND_EMPTY, Light, Lighting, MaterialParams, SurfaceTexels};
use fvv_core::render::{BlendMode, RenderParams};
use fvv_core::shading::{ShadowMap, ShadowParams};
use fvv_package::codec::mesh::MeshTopology;
use fvv_package::{ChunkKind, Manifest, Package, PackageError};

use crate::backdrop::Backdrop;
use crate::formats::decode_rgba8;
use crate::layered::{IndexedMesh, LayeredPass};
use crate::player::{PlayerError, ShowStats, fetch, runtime_camera};
use crate::relight::{RelightPass, RelitTarget};
use crate::stream::{FrameStream, LoadedFrame, PackageInfo, StreamError, StreamParams};

/// Gutter around the charts the relit atlas fills (the layer builder's).
const GUTTER: u32 = 8;

/// What relighting every frame of a package needs once: the capture's
/// topology rebuilt from the package's mesh (vertices split at UV seams
/// welded back where their positions agree), its atlas, the materials and
/// the lights.
#[derive(Debug)]
pub struct RelitContext {
    /// Welded topology (one UV per package vertex, as `tri_uvs`).
    pub topology: Topology,
    /// Welded vertex of each package vertex.
    pub welded: Vec<u32>,
    /// The atlas of the relit maps.
    pub atlas: UvAtlas,
    /// Materials by label (`materials[id]`).
    pub materials: Vec<MaterialParams>,
    /// The package's default lights.
    pub lighting: Lighting,
    /// Shadow maps of the mesh.
    pub shadow: ShadowParams,
    /// `detail_range` of the manifest.
    pub detail_range: f32,
}

impl RelitContext {
    /// From the manifest, the mesh and frame 0's positions (which tell the
    /// split copies of a vertex: they share a position in every frame).
    pub fn new(
        manifest: &Manifest,
        mesh: &MeshTopology,
        positions: &[Vec3],
    ) -> Result<Self, StreamError> {
        let mut ids: std::collections::HashMap<[u32; 3], u32> = std::collections::HashMap::new();
        let welded: Vec<u32> = positions
            .iter()
            .map(|p| {
                let key = p.to_array().map(f32::to_bits);
                let next = ids.len() as u32;
                *ids.entry(key).or_insert(next)
            })
            .collect();
        let tri = |t: &[u32]| [t[0], t[1], t[2]];
        let topology = Topology {
            vertex_count: ids.len(),
            tris: mesh
                .indices
                .chunks_exact(3)
                .map(|t| tri(t).map(|i| welded[i as usize]))
                .collect(),
            uvs: mesh.uvs.clone(),
            tri_uvs: mesh.indices.chunks_exact(3).map(tri).collect(),
        };
        let atlas = UvAtlas::new(&topology, manifest.texture_size, GUTTER)
            .map_err(|e| StreamError::Package(e.to_string()))?;
        let top = manifest.materials.iter().map(|m| m.id).max().unwrap_or(0);
        let mut materials = vec![MaterialParams::default(); usize::from(top) + 1];
        for m in &manifest.materials {
            materials[usize::from(m.id)] = MaterialParams {
                kd: m.kd,
                is: m.i_s,
                rho: m.rho,
            };
        }
        let lighting = Lighting {
            ambient: manifest.lights.ambient,
            diffuse: manifest.lights.diffuse,
            lights: manifest
                .lights
                .lights
                .iter()
                .map(|l| Light {
                    direction: l.direction,
                    strength: l.strength,
                })
                .collect(),
        };
        Ok(Self {
            topology,
            welded,
            atlas,
            materials,
            lighting,
            shadow: ShadowParams::default(),
            detail_range: manifest.detail_range,
        })
    }

    /// Frame positions on the welded topology.
    #[must_use]
    pub fn welded_positions(&self, positions: &[Vec3]) -> Vec<Vec3> {
        let mut out = vec![Vec3::ZERO; self.topology.vertex_count];
        for (&w, &p) in self.welded.iter().zip(positions) {
            out[w as usize] = p;
        }
        out
    }
}

/// A relit frame as the loading thread prepares it.
#[derive(Debug, Clone)]
pub struct RelitData {
    /// Material label per texel.
    pub labels: Vec<u8>,
    /// Detail `k_D` per texel (zero where the package has no detail map).
    pub detail: Vec<Vec3>,
    /// The surface sampled over the atlas.
    pub surface: SurfaceTexels,
    /// Positions on the welded topology.
    pub positions: Vec<Vec3>,
    /// One shadow map per default light.
    pub shadows: Vec<ShadowMap>,
}

/// Reads frame `frame`'s relit maps and prepares its surface and shadows.
pub fn read_relit(
    package: &mut Package<std::io::BufReader<std::fs::File>>,
    frame: u32,
    positions: &[Vec3],
    ctx: &RelitContext,
) -> Result<RelitData, StreamError> {
    let size = package.manifest().texture_size;
    let n = (size * size) as usize;
    let mi =
        package
            .lookup(ChunkKind::MaterialMap, frame, None)
            .ok_or(PackageError::MissingChunk {
                kind: ChunkKind::MaterialMap,
                frame: Some(frame),
                layer: None,
            })?;
    let tex = package.read_texture(mi)?;
    let labels = tex.level(0).unwrap_or_default().to_vec();
    if labels.len() != n {
        return Err(StreamError::Package(format!(
            "material map of frame {frame} holds {} texels, {n} expected",
            labels.len()
        )));
    }
    let detail = match package.lookup(ChunkKind::DetailMap, frame, None) {
        None => vec![Vec3::ZERO; n],
        Some(di) => {
            let tex = package.read_texture(di)?;
            let rgba = decode_rgba8(tex.format, tex.level(0).unwrap_or_default(), size, size)
                .map_err(StreamError::Package)?;
            let r = ctx.detail_range;
            rgba.chunks_exact(4)
                .map(|p| {
                    (Vec3::new(f32::from(p[0]), f32::from(p[1]), f32::from(p[2])) / 255.0 * 2.0
                        - Vec3::ONE)
                        * r
                })
                .collect()
        }
    };
    let welded = ctx.welded_positions(positions);
    let surface = SurfaceTexels::new(&ctx.atlas, &ctx.topology, &welded)
        .map_err(|e| StreamError::Package(e.to_string()))?;
    let shadows = ctx
        .lighting
        .lights
        .iter()
        .map(|l| ShadowMap::new(&welded, &ctx.topology.tris, l.direction, ctx.shadow))
        .collect();
    Ok(RelitData {
        labels,
        detail,
        surface,
        positions: welded,
        shadows,
    })
}

/// A relit package playing on a device.
#[derive(Debug)]
pub struct RelitPlayer {
    stream: FrameStream,
    info: PackageInfo,
    ctx: Arc<RelitContext>,
    relight: RelightPass,
    relit: RelitTarget,
    view: LayeredPass,
    cameras: Vec<Camera>,
    uvs: Vec<Vec2>,
    shown: Option<Arc<LoadedFrame>>,
    /// The lights drawn with: the package's defaults until changed.
    lighting: Lighting,
    /// Shadow maps for `lighting` when it is not the defaults the loader
    /// prepares them for.
    own_shadows: Option<Vec<ShadowMap>>,
    /// The sky and floor drawn around the figure, if any.
    backdrop: Option<Backdrop>,
}

impl RelitPlayer {
    /// Opens a relit package for `device` with a ring of `ring` frames.
    pub fn open(device: &wgpu::Device, path: &Path, ring: usize) -> Result<Self, PlayerError> {
        let params = StreamParams {
            ring,
            relit: true,
            ..StreamParams::default()
        };
        let (info, stream) = FrameStream::open(path, &params)?;
        let ctx = info
            .relit
            .clone()
            .ok_or_else(|| StreamError::Unsupported("no relit mode".into()))?;
        let size = info.manifest.texture_size;
        let relight = RelightPass::new(device, size)?;
        let relit = relight.create_target();
        let view = LayeredPass::new(device, size)?;
        let cameras = info
            .manifest
            .cameras
            .iter()
            .map(runtime_camera)
            .collect::<Result<Vec<_>, _>>()?;
        let ctx_lighting = ctx.lighting.clone();
        Ok(Self {
            uvs: info.mesh.uvs.clone(),
            stream,
            info,
            ctx,
            relight,
            relit,
            view,
            cameras,
            shown: None,
            lighting: ctx_lighting,
            own_shadows: None,
            backdrop: None,
        })
    }

    /// Draws the figure over `backdrop` (a sky and a floor that takes its
    /// shadow), or alone on transparent black.
    pub fn set_backdrop(&mut self, backdrop: Option<Backdrop>) {
        self.backdrop = backdrop;
    }

    /// The default backdrop: a floor under the package's quantisation box.
    #[must_use]
    pub fn default_backdrop(&self) -> Backdrop {
        let b = self.info.manifest.geometry.bounds;
        Backdrop::under(b.min, b.max)
    }

    /// The lights drawn with.
    #[must_use]
    pub fn lighting(&self) -> &Lighting {
        &self.lighting
    }

    /// Draws with `lighting` from now on (as many lights as the package's
    /// defaults, at most `MAX_LIGHTS`): the shown frame's shadow maps are
    /// rasterised again here, and each later frame's too while the lights
    /// differ from the defaults the loader prepares.
    pub fn set_lighting(
        &mut self,
        queue: &wgpu::Queue,
        lighting: Lighting,
    ) -> Result<(), PlayerError> {
        self.lighting = lighting;
        if let Some(f) = self.shown.clone() {
            self.send_lighting(queue, &f)?;
        }
        Ok(())
    }

    fn send_lighting(&mut self, queue: &wgpu::Queue, f: &LoadedFrame) -> Result<(), PlayerError> {
        let Some(r) = f.relit.as_ref() else {
            return Err(StreamError::Unsupported("frame without relit data".into()).into());
        };
        if self.lighting == self.ctx.lighting {
            self.own_shadows = None;
            self.relight
                .set_lighting(queue, &self.lighting, &r.shadows)?;
        } else {
            let maps: Vec<ShadowMap> = self
                .lighting
                .lights
                .iter()
                .map(|l| {
                    ShadowMap::new(
                        &r.positions,
                        &self.ctx.topology.tris,
                        l.direction,
                        self.ctx.shadow,
                    )
                })
                .collect();
            self.relight.set_lighting(queue, &self.lighting, &maps)?;
            self.own_shadows = Some(maps);
        }
        Ok(())
    }

    /// What the package holds.
    #[must_use]
    pub fn info(&self) -> &PackageInfo {
        &self.info
    }

    /// The relighting context (materials, lights, topology).
    #[must_use]
    pub fn context(&self) -> Arc<RelitContext> {
        Arc::clone(&self.ctx)
    }

    /// The capture cameras.
    #[must_use]
    pub fn cameras(&self) -> &[Camera] {
        &self.cameras
    }

    /// The stream (ring occupancy, frame count).
    #[must_use]
    pub fn stream(&self) -> &FrameStream {
        &self.stream
    }

    /// The frame on the GPU now.
    #[must_use]
    pub fn shown(&self) -> Option<u32> {
        self.shown.as_ref().map(|f| f.index)
    }

    /// The frame shown, as loaded.
    #[must_use]
    pub fn shown_frame(&self) -> Option<Arc<LoadedFrame>> {
        self.shown.clone()
    }

    /// Makes `frame` the one drawn (its surface, labels, detail and shadow
    /// maps sent), waiting at most `wait`; None when not loaded in time.
    pub fn show(
        &mut self,
        queue: &wgpu::Queue,
        frame: u32,
        wait: Duration,
    ) -> Result<Option<ShowStats>, PlayerError> {
        if self.shown.as_ref().is_some_and(|f| f.index == frame) {
            return Ok(Some(ShowStats::default()));
        }
        let Some((f, wait_ms)) = fetch(&self.stream, frame, wait)? else {
            return Ok(None);
        };
        let t = Instant::now();
        let Some(r) = f.relit.as_ref() else {
            return Err(StreamError::Unsupported("frame without relit data".into()).into());
        };
        self.relight.set_materials(queue, &self.ctx.materials);
        self.relight.set_surface(queue, &r.surface)?;
        self.relight.set_labels(queue, &r.labels)?;
        self.relight.set_detail(queue, &r.detail)?;
        self.send_lighting(queue, &f)?;
        let covered: Vec<u8> = r
            .surface
            .kind
            .iter()
            .map(|&k| u8::from(k != KIND_EMPTY))
            .collect();
        self.view
            .set_camera_maps(queue, &[&covered], self.cameras.len())?;
        self.view.set_indexed_mesh(
            queue,
            &IndexedMesh {
                positions: &f.positions,
                normals: &f.normals,
                uvs: &self.uvs,
                indices: &self.info.mesh.indices,
            },
        )?;
        let stats = ShowStats::new(&f, wait_ms, t);
        self.shown = Some(f);
        Ok(Some(stats))
    }

    /// Records the shown frame relit and seen from `viewer` into `target`
    /// (a [`crate::LAYERED_TARGET_FORMAT`] view). Submit before the next
    /// call: the eye is written through `queue`.
    pub fn encode(
        &mut self,
        queue: &wgpu::Queue,
        encoder: &mut wgpu::CommandEncoder,
        viewer: &Camera,
        target: &wgpu::TextureView,
    ) -> Result<(), PlayerError> {
        if self.shown.is_none() {
            return Err(PlayerError::NoFrame);
        }
        self.relight
            .encode(queue, encoder, viewer.centre(), &self.relit.view)?;
        self.view
            .copy_colour_layer(encoder, &self.relit.texture, 0)?;
        let rp = RenderParams {
            mode: BlendMode::BestCamera,
            layers: 1,
            k: 1,
            ..RenderParams::default()
        };
        match &self.backdrop {
            None => self
                .view
                .encode(queue, encoder, viewer, &self.cameras, &rp, target)?,
            Some(b) => {
                self.relight
                    .encode_backdrop(queue, encoder, viewer, b, target)?;
                self.view
                    .encode_over(queue, encoder, viewer, &self.cameras, &rp, target)?;
            }
        }
        Ok(())
    }
}
