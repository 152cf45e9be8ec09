//! Relighting accuracy against a scene's relit photographs.
//!
//! Per evaluated frame: the layers, the label maps, the estimated materials
//! and the frame's detail map; every held-out camera that has an
//! `image_relit` photograph is rendered three ways under the novel light
//! and compared with it over the figure ([`crate::metrics`]):
//! - **ours**: Eq. 2 with `k_d + ρ·k_D`;
//! - **unrelit**: the layered render (Eq. 1) under the captured light, what
//!   the viewer would see without relighting;
//! - **material only**: flat `k_d`, ρ = 0.
//!
//! Then the same cameras are relit under the capture light and compared
//! with their `image` photographs beside the layered render: how much of
//! the capture's view dependence the material model explains.

use std::path::PathBuf;
use std::sync::Arc;
use std::time::Instant;

use glam::{Vec2, Vec3};
use serde::Serialize;
use thiserror::Error;

use super::estimate::{
    CaptureLight, EstimateError, EstimateParams, FrameInput, MaterialEstimate, MaterialStats,
    estimate_materials, frame_detail,
};
use super::{Lighting, MaterialParams, RelightError, RelightInput, SurfaceTexels, relight_texels};
use crate::detail::SeamFill;
use crate::eval::frame_list;
use crate::labels::{LabelError, LabelMap, read_label_png};
use crate::layers::{LayerStack, UvAtlas};
use crate::metrics::{ErrorSum, MaskParams, MetricError, masked_error};
use crate::progress::Progress;
use crate::raster::uv_to_texel;
use crate::render::{RenderError, RenderParams, ViewGeometry, render_view, shade_samples};
use crate::scene::SceneError;
use crate::sequence::{Sequence, SequenceError};
use crate::shading::{ShadowMap, ShadowParams};
use crate::texture::{LinearImage, taps};

/// Where the evaluation's label maps come from.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum LabelSource {
    /// The scene's own `labels_uv`.
    Scene,
    /// A folder of `frame_NNNN.png` (as `fvv propagate` writes).
    Folder(PathBuf),
    /// Label maps in memory by frame (a project's).
    Maps(std::sync::Arc<std::collections::BTreeMap<usize, std::sync::Arc<LabelMap>>>),
}

/// Parameters of [`relight_eval`].
#[derive(Debug, Clone, PartialEq)]
pub struct RelightEvalParams {
    /// UV texture size of layers, labels and detail maps.
    pub uv_size: u32,
    /// Layers built per frame (λ ≥ 2 lets i_s be estimated); also the λ
    /// of the unrelit baseline.
    pub layers: usize,
    /// Eq. 1 blending of the unrelit baseline.
    pub render: RenderParams,
    /// Material estimation and detail filter.
    pub estimate: EstimateParams,
    /// Frames the materials are estimated from (spread evenly over the
    /// evaluated frames).
    pub estimate_frames: usize,
    /// Shadow maps of the mesh.
    pub shadow: ShadowParams,
    /// Foreground mask of the PSNR.
    pub mask: MaskParams,
    /// Write the renders of the first evaluated frame here as PNGs
    /// (`<camera>_<render>.png`), beside the photographs.
    pub dump: Option<PathBuf>,
    /// The true albedo as an 8-bit sRGB image over the scene's UV square
    /// (a texture map), to score the estimated albedo map `k_d + ρ·k_D`.
    pub albedo_truth: Option<PathBuf>,
    /// Capture strengths `(i_a, i_d)` to use instead of the scene's or the
    /// estimate.
    pub strengths: Option<(f32, f32)>,
    /// Evaluate every `frame_step`-th frame.
    pub frame_step: usize,
    /// Stop after this many evaluated frames.
    pub max_frames: Option<usize>,
}

impl Default for RelightEvalParams {
    fn default() -> Self {
        Self {
            uv_size: 1024,
            layers: 3,
            render: RenderParams::default(),
            estimate: EstimateParams::default(),
            estimate_frames: 4,
            shadow: ShadowParams::default(),
            mask: MaskParams::default(),
            strengths: None,
            dump: None,
            albedo_truth: None,
            frame_step: 1,
            max_frames: None,
        }
    }
}

/// Why the evaluation stopped.
#[derive(Debug, Error)]
pub enum RelightEvalError {
    /// A frame could not be loaded or its layers built.
    #[error(transparent)]
    Sequence(#[from] SequenceError),
    /// A scene file could not be read.
    #[error(transparent)]
    Scene(#[from] SceneError),
    /// A label map could not be read.
    #[error(transparent)]
    Labels(#[from] LabelError),
    /// The scene has no label maps and none were given.
    #[error("the scene has no labels_uv; pass a folder of label maps")]
    NoLabels,
    /// The scene names no capture or no novel light.
    #[error("the scene's lights must name both a capture and a novel light")]
    NoLights,
    /// No held-out camera has a relit photograph.
    #[error("no held-out camera has image_relit photographs")]
    NoRelitPhotos,
    /// Material estimation failed.
    #[error(transparent)]
    Estimate(#[from] EstimateError),
    /// Relighting failed.
    #[error(transparent)]
    Relight(#[from] RelightError),
    /// The layered baseline failed.
    #[error(transparent)]
    Render(#[from] RenderError),
    /// Images could not be compared.
    #[error(transparent)]
    Metric(#[from] MetricError),
    /// A debug render or a truth image could not be written or read.
    #[error("{path}: {cause}")]
    Dump {
        /// The file or folder.
        path: PathBuf,
        /// The cause.
        cause: std::io::Error,
    },
    /// `layers` is zero.
    #[error("layers must be at least 1")]
    NoLayers,
    /// The caller cancelled.
    #[error("cancelled")]
    Cancelled,
}

/// PSNRs (dB) of one camera, frame or the whole run.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct RelightScores {
    /// Ours under the novel light against `image_relit`.
    pub ours: f64,
    /// The layered render (captured light) against `image_relit`.
    pub unrelit: f64,
    /// Flat k_d, ρ = 0, under the novel light against `image_relit`.
    pub material_only: f64,
    /// Ours under the capture light against `image`.
    pub capture_light: f64,
    /// The layered render against `image`.
    pub layered: f64,
}

impl RelightScores {
    fn mean(all: &[RelightScores]) -> Self {
        let n = all.len().max(1) as f64;
        let mut m = Self::default();
        for s in all {
            m.ours += s.ours / n;
            m.unrelit += s.unrelit / n;
            m.material_only += s.material_only / n;
            m.capture_light += s.capture_light / n;
            m.layered += s.layered / n;
        }
        m
    }
}

/// One camera's scores, averaged over frames.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CameraScores {
    /// Camera name.
    pub camera: String,
    /// Its scores.
    #[serde(flatten)]
    pub psnr: RelightScores,
}

/// One frame's scores, averaged over cameras.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FrameScores {
    /// Frame index.
    pub frame: usize,
    /// Its scores.
    #[serde(flatten)]
    pub psnr: RelightScores,
}

/// What [`relight_eval`] measured.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RelightEvalReport {
    /// Mean over held-out cameras and frames of the per-view PSNR.
    pub psnr: RelightScores,
    /// Per held-out camera.
    pub per_camera: Vec<CameraScores>,
    /// Per evaluated frame.
    pub per_frame: Vec<FrameScores>,
    /// The estimated materials.
    pub materials: Vec<MaterialStats>,
    /// The capture lighting used (strengths given or estimated).
    pub capture_lighting: Lighting,
    /// True when the strengths were estimated from the images.
    pub strengths_estimated: bool,
    /// Frames evaluated.
    pub frames: Vec<usize>,
    /// Frames the materials were estimated from.
    pub estimate_frames: Vec<usize>,
    /// UV size.
    pub uv_size: u32,
    /// λ.
    pub layers: usize,
    /// Detail filter σ in texels.
    pub detail_sigma: f32,
    /// How pixels are compared.
    pub mask: String,
    /// The estimated albedo map against the given truth, over labelled
    /// texels, in linear light.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub albedo: Option<AlbedoScore>,
    /// Seconds the evaluation took.
    pub total_s: f64,
}

/// The estimated albedo map `k_d + ρ·k_D` (ρ = 1) of the first evaluated
/// frame against a true albedo texture, over labelled texels, linear RGB.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct AlbedoScore {
    /// PSNR (dB, peak 1) of the map as estimated.
    pub psnr: f64,
    /// PSNR after the one gain that fits the map to the truth best: images
    /// fix albedo only up to the light's strength, so this is the part the
    /// method can be held to when the scene names no strengths.
    pub psnr_gain_fitted: f64,
    /// That gain (truth ≈ gain × estimate).
    pub gain: f64,
    /// PSNR of the flat k_d map (ρ = 0) after its own best gain.
    pub psnr_material_only_gain_fitted: f64,
    /// Texels compared.
    pub texels: usize,
}

/// Scores `k_d + ρ·k_D` (and flat k_d) against a true albedo image sampled
/// bilinearly at each texel centre.
fn score_albedo(
    truth: &LinearImage,
    labels: &[u8],
    detail: &[Vec3],
    materials: &[MaterialParams],
    size: u32,
) -> AlbedoScore {
    let mut pairs = Vec::new();
    for (i, &id) in labels.iter().enumerate() {
        if id == 0 {
            continue;
        }
        let (x, y) = (
            (i as u32 % size) as f32 + 0.5,
            (i as u32 / size) as f32 + 0.5,
        );
        // Same UV square: texel centres map by scale.
        let t = truth.sample(
            x * truth.width as f32 / size as f32,
            y * truth.height as f32 / size as f32,
        );
        if t.w <= 0.0 {
            continue;
        }
        let m = super::material_of(materials, id);
        let est = (m.kd + m.rho * detail[i]).max(Vec3::ZERO);
        pairs.push((t.truncate() / t.w, est, m.kd));
    }
    let fit = |f: &dyn Fn(&(Vec3, Vec3, Vec3)) -> Vec3| -> (f64, f64, f64) {
        let (mut tt, mut te, mut ee) = (0.0f64, 0.0f64, 0.0f64);
        for p in &pairs {
            let e = f(p);
            for k in 0..3 {
                tt += f64::from(p.0[k]) * f64::from(p.0[k]);
                te += f64::from(p.0[k]) * f64::from(e[k]);
                ee += f64::from(e[k]) * f64::from(e[k]);
            }
        }
        let n = (pairs.len() * 3).max(1) as f64;
        let gain = if ee > 0.0 { te / ee } else { 1.0 };
        let mse_raw = (tt - 2.0 * te + ee) / n;
        let mse_fit = (tt - 2.0 * gain * te + gain * gain * ee) / n;
        let db = |m: f64| if m <= 1e-10 { 100.0 } else { -10.0 * m.log10() };
        (db(mse_raw.max(0.0)), db(mse_fit.max(0.0)), gain)
    };
    let (psnr, psnr_gain_fitted, gain) = fit(&|p| p.1);
    let (_, flat, _) = fit(&|p| p.2);
    AlbedoScore {
        psnr,
        psnr_gain_fitted,
        gain,
        psnr_material_only_gain_fitted: flat,
        texels: pairs.len(),
    }
}

/// One frame's relighting inputs, owned: what [`FrameInput`] borrows.
#[derive(Debug, Clone)]
pub struct RelightFrame {
    /// The frame's λ layers.
    pub stack: LayerStack,
    /// The surface per texel.
    pub surface: SurfaceTexels,
    /// Labels on the atlas grid.
    pub labels: Vec<u8>,
    /// Vertex positions.
    pub positions: Vec<Vec3>,
    /// Shadow map under the capture light.
    pub shadow_capture: ShadowMap,
    /// The atlas's seam-aware gutter fill (shared by every frame).
    pub seams: Arc<SeamFill>,
}

impl RelightFrame {
    /// Loads frame `f` of `seq` at `uv_size` with `layers` layers (through
    /// the sequence's cache), puts `labels` on the atlas grid and builds
    /// the capture light's shadow map.
    pub fn load(
        seq: &Sequence,
        labels: &LabelMap,
        f: usize,
        uv_size: u32,
        layers: usize,
        capture: Vec3,
        shadow: ShadowParams,
    ) -> Result<Self, RelightEvalError> {
        let scene = seq.scene();
        let atlas = seq.atlas(uv_size)?;
        let positions = seq.positions(f)?;
        let stack = seq.layer_stack(f, uv_size, layers)?;
        let surface = SurfaceTexels::new(&atlas, &scene.topology, &positions)?;
        let labels = labels_on_atlas(labels, &atlas);
        let shadow_capture = ShadowMap::new(&positions, &scene.topology.tris, capture, shadow);
        Ok(Self {
            stack,
            surface,
            labels,
            positions,
            shadow_capture,
            seams: seq.seam_fill(uv_size)?,
        })
    }

    /// The borrowed view the estimate reads; `cameras` are the capture
    /// cameras' centres in camera-map order.
    #[must_use]
    pub fn input<'a>(&'a self, cameras: &'a [Vec3]) -> FrameInput<'a> {
        FrameInput {
            stack: &self.stack,
            surface: &self.surface,
            labels: &self.labels,
            cameras,
            shadow: &self.shadow_capture,
            seams: Some(&self.seams),
        }
    }
}

/// Label map on the atlas's grid: resampled to its size, then the gutter
/// filled from the nearest chart texels like the layers.
#[must_use]
pub fn labels_on_atlas(map: &LabelMap, atlas: &UvAtlas) -> Vec<u8> {
    let mut ids = map.resampled_nearest(atlas.size, atlas.size).ids;
    for &(dst, src) in &atlas.gutter {
        ids[dst as usize] = ids[src as usize];
    }
    ids
}

/// Frame `frame`'s label map from `source`.
pub fn load_labels(
    seq: &Sequence,
    source: &LabelSource,
    frame: usize,
) -> Result<LabelMap, RelightEvalError> {
    match source {
        LabelSource::Scene => seq
            .scene()
            .load_labels(frame)?
            .ok_or(RelightEvalError::NoLabels),
        LabelSource::Folder(dir) => Ok(read_label_png(&dir.join(format!("frame_{frame:04}.png")))?),
        LabelSource::Maps(maps) => maps
            .get(&frame)
            .map(|m| (**m).clone())
            .ok_or(RelightEvalError::NoLabels),
    }
}

fn load_frame(
    seq: &Sequence,
    source: &LabelSource,
    f: usize,
    p: &RelightEvalParams,
    capture: Vec3,
) -> Result<RelightFrame, RelightEvalError> {
    RelightFrame::load(
        seq,
        &load_labels(seq, source, f)?,
        f,
        p.uv_size,
        p.layers,
        capture,
        p.shadow,
    )
}

/// Bilinear lookup of shaded texels (empty ones carry no weight) into a
/// camera view: the CPU counterpart of texturing the mesh with the GPU's
/// relit texture.
#[must_use]
pub fn texture_view(view: &ViewGeometry, texels: &[Option<Vec3>], size: u32) -> LinearImage {
    shade_samples(view, |s| {
        let xy: Vec2 = uv_to_texel(s.uv, size, size);
        let tp = taps(size, size, xy.x, xy.y)?;
        let mut acc = Vec3::ZERO;
        let mut w = 0.0;
        for (t, tw) in tp {
            if let Some(c) = texels[t] {
                acc += c * tw;
                w += tw;
            }
        }
        (w > 0.0).then(|| acc / w)
    })
}

fn psnr(e: ErrorSum) -> f64 {
    e.psnr().unwrap_or(0.0)
}

/// Runs the evaluation. `progress` counts evaluated frames (the estimate
/// comes first) and is checked for cancellation before each.
pub fn relight_eval(
    seq: &Sequence,
    labels: &LabelSource,
    params: &RelightEvalParams,
    progress: &Progress,
) -> Result<RelightEvalReport, RelightEvalError> {
    let start = Instant::now();
    if params.layers == 0 {
        return Err(RelightEvalError::NoLayers);
    }
    let scene = seq.scene();
    let lights = &scene.file.lights;
    let (Some(cap_desc), Some(nov_desc)) = (&lights.capture, &lights.novel) else {
        return Err(RelightEvalError::NoLights);
    };
    let (l_cap, l_nov) = (cap_desc.direction(), nov_desc.direction());
    let strengths = params
        .strengths
        .or(match (cap_desc.strength, cap_desc.ambient) {
            (Some(d), Some(a)) => Some((a as f32, d as f32)),
            _ => None,
        });
    let frames = frame_list(scene.frames(), params.frame_step, params.max_frames);
    let heldout: Vec<usize> = scene
        .heldout
        .iter()
        .copied()
        .filter(|&c| {
            frames
                .first()
                .is_some_and(|&f| scene.load_relit(c, f).is_ok_and(|r| r.is_some()))
        })
        .collect();
    if heldout.is_empty() || frames.is_empty() {
        return Err(RelightEvalError::NoRelitPhotos);
    }
    let cams = seq.cameras();
    let centres: Vec<Vec3> = cams.iter().map(|c| c.centre()).collect();
    progress.start(frames.len() + 1);

    // Materials from a few frames spread over the evaluated ones.
    let ne = params.estimate_frames.clamp(1, frames.len());
    let estimate_frames: Vec<usize> = (0..ne).map(|k| frames[k * frames.len() / ne]).collect();
    let mut loaded = Vec::with_capacity(ne);
    for &f in &estimate_frames {
        progress.check().map_err(|_| RelightEvalError::Cancelled)?;
        loaded.push(load_frame(seq, labels, f, params, l_cap)?);
    }
    let inputs: Vec<FrameInput<'_>> = loaded.iter().map(|f| f.input(&centres)).collect();
    let est: MaterialEstimate = estimate_materials(
        &inputs,
        CaptureLight {
            direction: l_cap,
            strengths,
        },
        &params.estimate,
    )?;
    drop(inputs);
    drop(loaded);
    progress.advance();

    let novel = est.capture.with_directions(&[l_nov]);
    let flat: Vec<MaterialParams> = est
        .materials
        .iter()
        .map(|m| MaterialParams { rho: 0.0, ..*m })
        .collect();
    let truth = match &params.albedo_truth {
        Some(path) => Some(LinearImage::from_rgba8(
            &image::open(path)
                .map_err(|e| RelightEvalError::Dump {
                    path: path.clone(),
                    cause: std::io::Error::other(e),
                })?
                .to_rgba8(),
        )),
        None => None,
    };
    let mut albedo = None;
    let mut views: Vec<Vec<RelightScores>> = Vec::with_capacity(frames.len());
    for &f in &frames {
        progress.check().map_err(|_| RelightEvalError::Cancelled)?;
        let fr = load_frame(seq, labels, f, params, l_cap)?;
        let split = frame_detail(&fr.input(&centres), &est, l_cap, &params.estimate)?;
        if let Some(dir) = params.dump.as_ref().filter(|_| views.is_empty()) {
            let size = params.uv_size;
            let mut img = image::RgbaImage::new(size, size);
            for (i, px) in img.pixels_mut().enumerate() {
                let m = super::material_of(&est.materials, fr.labels[i]);
                let a = (m.kd + m.rho * split.detail[i]).max(Vec3::ZERO);
                px.0 = [
                    crate::color::encode_u8(a.x),
                    crate::color::encode_u8(a.y),
                    crate::color::encode_u8(a.z),
                    if fr.labels[i] == 0 { 0 } else { 255 },
                ];
            }
            std::fs::create_dir_all(dir).map_err(|cause| RelightEvalError::Dump {
                path: dir.clone(),
                cause,
            })?;
            let path = dir.join("albedo_map.png");
            img.save(&path).map_err(|e| RelightEvalError::Dump {
                path: path.clone(),
                cause: std::io::Error::other(e),
            })?;
        }
        if let (Some(t), None) = (&truth, &albedo) {
            albedo = Some(score_albedo(
                t,
                &fr.labels,
                &split.detail,
                &est.materials,
                params.uv_size,
            ));
        }
        let shadow_novel =
            ShadowMap::new(&fr.positions, &scene.topology.tris, l_nov, params.shadow);
        let mut row = Vec::with_capacity(heldout.len());
        for &c in &heldout {
            let cam = &scene.cameras[c];
            let relit = scene
                .load_relit(c, f)?
                .ok_or(RelightEvalError::NoRelitPhotos)?;
            let photo = scene.load_image(c, f)?;
            let geom = ViewGeometry::new(cam, &scene.topology, &fr.positions)?;
            let shaded = |materials: &[MaterialParams], lighting: &Lighting, shadow: &ShadowMap| {
                relight_texels(&RelightInput {
                    surface: &fr.surface,
                    labels: &fr.labels,
                    detail: &split.detail,
                    materials,
                    lighting,
                    shadows: std::slice::from_ref(shadow),
                    eye: cam.centre(),
                })
                .map(|t| texture_view(&geom, &t, params.uv_size))
            };
            let ours = shaded(&est.materials, &novel, &shadow_novel)?;
            let material_only = shaded(&flat, &novel, &shadow_novel)?;
            let under_capture = shaded(&est.materials, &est.capture, &fr.shadow_capture)?;
            let layered = render_view(
                &geom,
                &fr.stack,
                cams,
                &RenderParams {
                    layers: params.layers,
                    ..params.render.clone()
                },
            )?;
            if let Some(dir) = params.dump.as_ref().filter(|_| views.is_empty()) {
                std::fs::create_dir_all(dir).map_err(|cause| RelightEvalError::Dump {
                    path: dir.clone(),
                    cause,
                })?;
                for (what, img) in [
                    ("ours", &ours),
                    ("material_only", &material_only),
                    ("ours_capture_light", &under_capture),
                    ("layered", &layered),
                    ("photo_relit", &relit),
                    ("photo", &photo),
                ] {
                    let path = dir.join(format!("{}_{what}.png", cam.name));
                    img.to_rgba8()
                        .save(&path)
                        .map_err(|e| RelightEvalError::Dump {
                            path: path.clone(),
                            cause: std::io::Error::other(e),
                        })?;
                }
            }
            let m = &params.mask;
            row.push(RelightScores {
                ours: psnr(masked_error(&relit, &ours, m)?),
                unrelit: psnr(masked_error(&relit, &layered, m)?),
                material_only: psnr(masked_error(&relit, &material_only, m)?),
                capture_light: psnr(masked_error(&photo, &under_capture, m)?),
                layered: psnr(masked_error(&photo, &layered, m)?),
            });
        }
        views.push(row);
        progress.advance();
    }
    let all: Vec<RelightScores> = views.iter().flatten().copied().collect();
    let per_camera = heldout
        .iter()
        .enumerate()
        .map(|(k, &c)| CameraScores {
            camera: scene.cameras[c].name.clone(),
            psnr: RelightScores::mean(&views.iter().map(|r| r[k]).collect::<Vec<_>>()),
        })
        .collect();
    let per_frame = frames
        .iter()
        .zip(&views)
        .map(|(&frame, r)| FrameScores {
            frame,
            psnr: RelightScores::mean(r),
        })
        .collect();
    Ok(RelightEvalReport {
        psnr: RelightScores::mean(&all),
        per_camera,
        per_frame,
        materials: est.stats.clone(),
        capture_lighting: est.capture.clone(),
        strengths_estimated: est.strengths_estimated,
        frames,
        estimate_frames,
        uv_size: params.uv_size,
        layers: params.layers,
        detail_sigma: params.estimate.detail.sigma,
        albedo,
        mask: format!(
            "pixels where the photograph's alpha or the render's coverage is at least {}; 8-bit sRGB over black, peak 1; mean over held-out views of the per-view PSNR",
            params.mask.threshold
        ),
        total_s: start.elapsed().as_secs_f64(),
    })
}
