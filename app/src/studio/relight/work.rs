//! The relighting jobs' work, off the UI thread: a frame's inputs (layer
//! stack, surface, capture shadow map), the material estimate, the detail
//! filter and the texture-space shading. Each runs on a [`Job`] and sends
//! back what the studio caches, so a later request starts from it.

use std::collections::BTreeMap;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

use glam::Vec3;
use image::RgbaImage;

use fvv_core::detail::SeamFill;
use fvv_core::labels::LabelMap;
use fvv_core::layers::{LayerStack, UvAtlas};
use fvv_core::progress::Progress;
use fvv_core::relight::{
    CaptureLight, EstimateParams, FrameInput, KIND_OPEN, Lighting, MaterialEstimate,
    MaterialParams, RelightInput, SurfaceTexels, estimate_materials, frame_detail, labels_on_atlas,
};
use fvv_core::sequence::Sequence;
use fvv_core::shading::{ShadowMap, ShadowParams};

use super::super::document::EstimateResult;
use super::super::jobs::{Job, Wake};
use super::texture::{InputIds, RelitSource};

/// A number no other frame geometry or set of shadow maps of this process
/// has: what [`InputIds`] name them by.
fn next_id() -> u64 {
    static NEXT: AtomicU64 = AtomicU64::new(1);
    NEXT.fetch_add(1, Ordering::Relaxed)
}

/// Layers per frame the estimate reads (λ ≥ 2 lets i_s be estimated from
/// the view dependence between them).
pub const LAYERS: usize = 3;

/// One frame's inputs that do not depend on the labels: built once per
/// frame and shared by the estimate, the detail filter and the shading.
pub struct FrameGeometry {
    /// The frame.
    pub frame: usize,
    /// Its number for [`InputIds::surface`].
    pub id: u64,
    /// The UV atlas of the label grid.
    pub atlas: Arc<UvAtlas>,
    /// Its [`LAYERS`] layers.
    pub stack: LayerStack,
    /// The surface per texel.
    pub surface: SurfaceTexels,
    /// Vertex positions (for shadow maps of other lights).
    pub positions: Vec<Vec3>,
    /// The mesh's triangles.
    pub tris: Vec<[u32; 3]>,
    /// Shadow map under the capture light.
    pub shadow_capture: ShadowMap,
    /// Some texel lies on an open sheet, whose shading follows the viewer.
    pub has_open: bool,
    /// The atlas's seam-aware gutter fill.
    pub seams: Arc<SeamFill>,
}

impl FrameGeometry {
    fn input<'a>(&'a self, labels: &'a [u8], cameras: &'a [Vec3]) -> FrameInput<'a> {
        FrameInput {
            stack: &self.stack,
            surface: &self.surface,
            labels,
            cameras,
            shadow: &self.shadow_capture,
            seams: Some(&self.seams),
        }
    }
}

/// The scene's capture light, when it names one.
#[must_use]
pub fn capture_light(seq: &Sequence) -> Option<CaptureLight> {
    let d = seq.scene().file.lights.capture.as_ref()?;
    let strengths = match (d.strength, d.ambient) {
        (Some(s), Some(a)) => Some((a as f32, s as f32)),
        _ => None,
    };
    Some(CaptureLight {
        direction: d.direction(),
        strengths,
    })
}

fn centres(seq: &Sequence) -> Vec<Vec3> {
    seq.cameras().iter().map(|c| c.centre()).collect()
}

/// Builds frame `f`'s geometry at `size`²; the layers come from the
/// sequence's cache when it holds them.
pub fn load_geometry(seq: &Sequence, f: usize, size: u32) -> Result<FrameGeometry, String> {
    let scene = seq.scene();
    let atlas = seq.atlas(size).map_err(|e| e.to_string())?;
    let positions = seq.positions(f).map_err(|e| e.to_string())?;
    let stack = seq
        .layer_stack(f, size, LAYERS)
        .map_err(|e| e.to_string())?;
    let surface =
        SurfaceTexels::new(&atlas, &scene.topology, &positions).map_err(|e| e.to_string())?;
    // Without a capture light the map is never read (nothing is de-shaded).
    let dir = capture_light(seq).map_or(Vec3::Y, |c| c.direction);
    let shadow_capture = ShadowMap::new(
        &positions,
        &scene.topology.tris,
        dir,
        ShadowParams::default(),
    );
    let has_open = surface.kind.contains(&KIND_OPEN);
    Ok(FrameGeometry {
        frame: f,
        id: next_id(),
        atlas,
        stack,
        surface,
        positions,
        tris: scene.topology.tris.clone(),
        shadow_capture,
        has_open,
        seams: seq.seam_fill(size).map_err(|e| e.to_string())?,
    })
}

/// What the estimate reads.
pub struct EstimateInput {
    /// The sequence.
    pub seq: Arc<Sequence>,
    /// Side of the label grid.
    pub size: u32,
    /// The frames and their labels (the shown frame first).
    pub frames: Vec<(usize, Arc<LabelMap>)>,
    /// Geometry already built, reused when its frame is asked for.
    pub cached: Option<Arc<FrameGeometry>>,
    /// Detail cutoff σ the k_d are taken at.
    pub sigma: f32,
}

/// A message of the estimate job.
pub enum EstimateMsg {
    /// A frame's geometry, for the studio to keep.
    Geometry(Arc<FrameGeometry>),
    /// The estimate, and a line for the artist.
    Done(EstimateResult, String),
    /// Why it failed.
    Failed(String),
    /// The artist cancelled.
    Cancelled,
}

/// The estimate's parameters: the detail cutoff, and de-shading only when
/// the scene names its capture light.
fn params(sigma: f32, deshade: bool) -> EstimateParams {
    let mut p = EstimateParams {
        deshade,
        ..EstimateParams::default()
    };
    p.detail.sigma = sigma;
    p
}

/// Runs the material estimate over `input.frames`.
pub fn estimate(input: EstimateInput, wake: Wake) -> std::io::Result<Job<EstimateMsg>> {
    Job::start("fvv-estimate", wake, move |progress, out| {
        let msg = match run_estimate(&input, progress, &|g| {
            out.send(EstimateMsg::Geometry(g));
        }) {
            Ok(Some((r, line))) => EstimateMsg::Done(r, line),
            Ok(None) => EstimateMsg::Cancelled,
            Err(e) => EstimateMsg::Failed(e),
        };
        out.send(msg);
    })
}

type Estimated = Option<(EstimateResult, String)>;

fn run_estimate(
    input: &EstimateInput,
    progress: &Progress,
    keep: &dyn Fn(Arc<FrameGeometry>),
) -> Result<Estimated, String> {
    progress.start(input.frames.len() + 1);
    let seq = &input.seq;
    let light = capture_light(seq);
    let mut loaded = Vec::with_capacity(input.frames.len());
    for (f, map) in &input.frames {
        if progress.is_cancelled() {
            return Ok(None);
        }
        let g = match &input.cached {
            Some(g) if g.frame == *f => g.clone(),
            _ => {
                let g = Arc::new(load_geometry(seq, *f, input.size)?);
                keep(g.clone());
                g
            }
        };
        let labels = labels_on_atlas(map, &g.atlas);
        loaded.push((g, labels));
        progress.advance();
    }
    if progress.is_cancelled() {
        return Ok(None);
    }
    let cams = centres(seq);
    let frames: Vec<FrameInput<'_>> = loaded.iter().map(|(g, l)| g.input(l, &cams)).collect();
    let est = estimate_materials(
        &frames,
        // Without a capture light nothing can be de-shaded: a zero
        // direction leaves every texel unlit, so i_s comes out 0 and k_d
        // is the low-pass of the top layer itself.
        light.unwrap_or(CaptureLight {
            direction: Vec3::ZERO,
            strengths: None,
        }),
        &params(input.sigma, light.is_some()),
    )
    .map_err(|e| e.to_string())?;
    progress.advance();
    if est.stats.is_empty() {
        return Err("no labelled texels: paint or propagate this frame's labels first".into());
    }
    let materials: BTreeMap<u8, MaterialParams> =
        est.stats.iter().map(|s| (s.id, s.params)).collect();
    let list: Vec<String> = est
        .stats
        .iter()
        .map(|s| format!("{} i_s {:.3}", s.id, s.params.is))
        .collect();
    let line = format!(
        "Estimated {} material{} from {} frame{} ({}; capture strengths {})",
        est.stats.len(),
        if est.stats.len() == 1 { "" } else { "s" },
        input.frames.len(),
        if input.frames.len() == 1 { "" } else { "s" },
        list.join(", "),
        if est.strengths_estimated {
            "estimated"
        } else {
            "from the scene"
        },
    );
    Ok(Some((
        EstimateResult {
            materials,
            capture: est.capture,
        },
        line,
    )))
}

/// What a detail map is computed from; a map is current while its key is
/// the wanted one.
#[derive(Debug, Clone, PartialEq)]
pub struct DetailKey {
    /// The frame.
    pub frame: usize,
    /// Version of the frame's labels (see `Relight::labels_version`).
    pub labels: u64,
    /// Cutoff σ, texels.
    pub sigma: f32,
    /// The capture strengths the albedo is de-shaded with (None: the
    /// scene has no capture light, nothing is de-shaded).
    pub capture: Option<Lighting>,
}

/// What the detail filter reads.
pub struct DetailInput {
    /// What the result is for.
    pub key: DetailKey,
    /// The sequence.
    pub seq: Arc<Sequence>,
    /// Side of the label grid.
    pub size: u32,
    /// The frame's geometry, when already built.
    pub geometry: Option<Arc<FrameGeometry>>,
    /// The frame's labels (empty map when it has none).
    pub labels: Arc<LabelMap>,
    /// Parameters per label value; their i_s are taken out of the albedo.
    pub materials: Vec<MaterialParams>,
}

/// A finished detail map.
pub struct DetailMap {
    /// What it was computed from.
    pub key: DetailKey,
    /// k_D per texel of the atlas, linear RGB.
    pub detail: Arc<Vec<Vec3>>,
    /// The labels on the atlas grid it was split by.
    pub labels: Arc<Vec<u8>>,
    /// Counts detail maps landed (the shading's key names it).
    pub serial: u64,
}

/// A message of the detail job.
pub enum DetailMsg {
    /// The frame's geometry, for the studio to keep.
    Geometry(Arc<FrameGeometry>),
    /// The map (serial 0: the studio numbers it when it lands).
    Done(DetailMap),
    /// Why it failed.
    Failed(DetailKey, String),
}

/// Computes a detail map.
pub fn detail(input: DetailInput, wake: Wake) -> std::io::Result<Job<DetailMsg>> {
    Job::start("fvv-detail", wake, move |progress, out| {
        let key = input.key.clone();
        match run_detail(input, progress, &|g| {
            out.send(DetailMsg::Geometry(g));
        }) {
            Ok(Some(m)) => {
                out.send(DetailMsg::Done(m));
            }
            Ok(None) => {}
            Err(e) => {
                out.send(DetailMsg::Failed(key, e));
            }
        }
    })
}

fn run_detail(
    input: DetailInput,
    progress: &Progress,
    keep: &dyn Fn(Arc<FrameGeometry>),
) -> Result<Option<DetailMap>, String> {
    progress.start(2);
    let seq = &input.seq;
    let g = match input.geometry {
        Some(g) => g,
        None => {
            let g = Arc::new(load_geometry(seq, input.key.frame, input.size)?);
            keep(g.clone());
            g
        }
    };
    progress.advance();
    // A newer request replaced this one: stop before the filter.
    if progress.is_cancelled() {
        return Ok(None);
    }
    let labels = labels_on_atlas(&input.labels, &g.atlas);
    let cams = centres(seq);
    let light = capture_light(seq);
    let est = MaterialEstimate {
        materials: input.materials,
        stats: Vec::new(),
        capture: input.key.capture.clone().unwrap_or_default(),
        strengths_estimated: false,
    };
    let p = params(
        input.key.sigma,
        light.is_some() && input.key.capture.is_some(),
    );
    let dir = light.map_or(Vec3::Y, |l| l.direction);
    let split = frame_detail(&g.input(&labels, &cams), &est, dir, &p).map_err(|e| e.to_string())?;
    progress.advance();
    Ok(Some(DetailMap {
        key: input.key,
        detail: Arc::new(split.detail),
        labels: Arc::new(labels),
        serial: 0,
    }))
}

/// Shadow maps of one frame's mesh, one per light direction.
pub struct Shadows {
    /// The frame.
    pub frame: usize,
    /// Their number for [`InputIds::shadows`].
    pub id: u64,
    /// The directions, in the lights' order.
    pub dirs: Vec<Vec3>,
    /// The maps.
    pub maps: Vec<ShadowMap>,
}

/// What a relit texture is computed from.
#[derive(Debug, Clone, PartialEq)]
pub struct ShadeKey {
    /// The frame.
    pub frame: usize,
    /// The detail map's serial (it carries the labels).
    pub detail: u64,
    /// Parameters per label value.
    pub materials: Vec<MaterialParams>,
    /// The lights.
    pub lighting: Lighting,
    /// The viewer, when the shading depends on it (some i_s > 0, or open
    /// sheets); None otherwise, so orbiting does not re-shade.
    pub eye: Option<Vec3>,
}

/// What the shading reads.
pub struct ShadeInput {
    /// What the result is for.
    pub key: ShadeKey,
    /// The viewer (used even when the key leaves it out).
    pub eye: Vec3,
    /// The frame's geometry.
    pub geometry: Arc<FrameGeometry>,
    /// The detail map and its labels.
    pub detail: Arc<Vec<Vec3>>,
    /// The labels on the atlas grid.
    pub labels: Arc<Vec<u8>>,
    /// Shadow maps built before, reused when frame and directions match.
    pub shadows: Option<Arc<Shadows>>,
    /// Where the texture comes from.
    pub source: Box<dyn RelitSource>,
}

/// A finished relit texture.
pub struct Shaded {
    /// What it was computed from.
    pub key: ShadeKey,
    /// The texture (sRGB, alpha 0 off the surface), or why not.
    pub image: Result<Arc<RgbaImage>, String>,
    /// The shadow maps used.
    pub shadows: Arc<Shadows>,
    /// They were built for this request.
    pub built_shadows: bool,
    /// The source, handed back.
    pub source: Box<dyn RelitSource>,
}

/// Shades the frame into its relit UV texture.
pub fn shade(input: ShadeInput, wake: Wake) -> std::io::Result<Job<Shaded>> {
    Job::start("fvv-relight", wake, move |_, out| {
        out.send(run_shade(input));
    })
}

fn run_shade(input: ShadeInput) -> Shaded {
    let ShadeInput {
        key,
        eye,
        geometry: g,
        detail,
        labels,
        shadows,
        mut source,
    } = input;
    let dirs: Vec<Vec3> = key.lighting.lights.iter().map(|l| l.direction).collect();
    // Only the maps of lights that turned (or of another frame) are built.
    let (shadows, built_shadows) = match shadows {
        Some(s) if s.frame == g.frame && s.dirs == dirs => (s, false),
        old => {
            let old = old.filter(|s| s.frame == g.frame);
            let maps = dirs
                .iter()
                .enumerate()
                .map(|(j, &d)| match &old {
                    Some(s) if s.dirs.get(j) == Some(&d) => s.maps[j].clone(),
                    _ => ShadowMap::new(&g.positions, &g.tris, d, ShadowParams::default()),
                })
                .collect();
            (
                Arc::new(Shadows {
                    frame: g.frame,
                    id: next_id(),
                    dirs,
                    maps,
                }),
                true,
            )
        }
    };
    let ids = InputIds {
        surface: g.id,
        detail: key.detail,
        shadows: shadows.id,
    };
    let image = source
        .relit(
            &RelightInput {
                surface: &g.surface,
                labels: &labels,
                detail: &detail,
                materials: &key.materials,
                lighting: &key.lighting,
                shadows: &shadows.maps,
                eye,
            },
            ids,
        )
        .map(Arc::new);
    Shaded {
        key,
        image,
        shadows,
        built_shadows,
        source,
    }
}
