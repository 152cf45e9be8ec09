//! End-to-end evaluation of a capture: build the layers of each frame,
//! render every capture and held-out camera from them, and score the
//! renders against the photographs (PSNR over the figure, see
//! [`crate::metrics`]).
//!
//! Per frame and camera group, the errors of all the group's views are
//! pooled into one PSNR; the report gives avg, max and min over frames (as
//! the method's Table 3), the same for λ = 1..λ_max (Table 1) and for the
//! best-camera baseline (Fig. 3), and the λ chosen by the held-out rule;
//! and where the error lies (silhouette band or interior, material,
//! camera), pooled over frames.

use std::time::Instant;

use glam::Vec3;

use rayon::prelude::*;
use serde::Serialize;
use thiserror::Error;

use crate::layers::{LayerError, LayerStack};
use crate::metrics::{ErrorBreakdown, ErrorSum, MaskParams, MetricError, error_breakdown};
use crate::progress::Progress;
use crate::raster::uv_to_texel;
use crate::render::{BlendMode, RenderError, RenderParams, ViewGeometry, render_view};
use crate::scene::SceneError;
use crate::sequence::{Sequence, SequenceError};
use crate::texture::LinearImage;

/// Why an evaluation stopped.
#[derive(Debug, Error)]
pub enum EvalError {
    /// A scene file could not be read.
    #[error(transparent)]
    Scene(#[from] SceneError),
    /// Layer building failed.
    #[error(transparent)]
    Layers(#[from] LayerError),
    /// Rendering failed.
    #[error(transparent)]
    Render(#[from] RenderError),
    /// Images could not be compared.
    #[error(transparent)]
    Metric(#[from] MetricError),
    /// Loading a frame or building its layers.
    #[error(transparent)]
    Sequence(#[from] SequenceError),
    /// `layers_max` is zero.
    #[error("layers_max must be at least 1")]
    NoLayers,
    /// The caller cancelled.
    #[error("cancelled")]
    Cancelled,
    /// A frame source gave fewer layers than evaluated.
    #[error("frame {frame}: {got} layers, {want} evaluated")]
    StackLayers {
        /// Frame index.
        frame: usize,
        /// Layers given.
        got: usize,
        /// Layers evaluated.
        want: usize,
    },
    /// A frame source failed.
    #[error("frame {frame}: {message}")]
    Source {
        /// Frame index.
        frame: usize,
        /// What went wrong.
        message: String,
    },
}

/// Parameters of [`evaluate`].
#[derive(Debug, Clone, PartialEq)]
pub struct EvalParams {
    /// Largest λ evaluated; the table covers 1..=layers_max.
    pub layers_max: usize,
    /// UV texture size of the layers.
    pub uv_size: u32,
    /// k and γ of Eq. 1 (its `layers` and `mode` are set per row).
    pub render: RenderParams,
    /// Foreground mask of the PSNR.
    pub mask: MaskParams,
    /// Evaluate every `frame_step`-th frame.
    pub frame_step: usize,
    /// Stop after this many evaluated frames (all if `None`).
    pub max_frames: Option<usize>,
    /// The auto rule keeps adding a layer while it raises held-out PSNR by
    /// at least this much (dB).
    pub auto_min_gain_db: f64,
    /// Samples per pixel side of the renders (odd; see
    /// [`ViewGeometry::with_samples`]); 0 = match the photographs
    /// ([`auto_samples`]).
    pub samples: u32,
    /// Width in pixels of the silhouette band of the error breakdown.
    pub band_radius: usize,
}

impl Default for EvalParams {
    fn default() -> Self {
        Self {
            layers_max: 4,
            uv_size: 1024,
            render: RenderParams::default(),
            mask: MaskParams::default(),
            frame_step: 1,
            max_frames: None,
            auto_min_gain_db: 0.05,
            samples: 0,
            band_radius: 2,
        }
    }
}

/// PSNR of one camera group over the evaluated frames.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct GroupStats {
    /// Mean over frames of the per-frame pooled PSNR (dB).
    pub psnr_avg: f64,
    /// Best frame.
    pub psnr_max: f64,
    /// Worst frame.
    pub psnr_min: f64,
    /// Per evaluated frame, in the order of [`EvalReport::frames`].
    pub per_frame: Vec<f64>,
}

impl GroupStats {
    fn from_frames(per_frame: Vec<f64>) -> Option<Self> {
        if per_frame.is_empty() {
            return None;
        }
        let avg = per_frame.iter().sum::<f64>() / per_frame.len() as f64;
        let max = per_frame.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let min = per_frame.iter().copied().fold(f64::INFINITY, f64::min);
        Some(Self {
            psnr_avg: avg,
            psnr_max: max,
            psnr_min: min,
            per_frame,
        })
    }
}

/// Capture and held-out statistics of one rendering setup.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct GroupPair {
    /// Capture cameras (their own photographs are in the layers).
    pub capture: Option<GroupStats>,
    /// Held-out cameras (never used to build layers).
    pub heldout: Option<GroupStats>,
}

/// One row of the λ table.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LayerRow {
    /// λ.
    pub layers: usize,
    /// Scores with the first λ layers.
    #[serde(flatten)]
    pub scores: GroupPair,
    /// Where their error is (no per-camera rows).
    pub breakdown: Breakdown,
}

/// Wall-clock costs measured during the run.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Timing {
    /// Mean layer build time per frame (ms), images already decoded.
    pub layers_ms_per_frame: f64,
    /// Mean shading time per rendered view (ms), rasterisation excluded.
    pub render_ms_per_view: f64,
    /// Whole run (s).
    pub total_s: f64,
}

/// Everything `fvv eval` reports.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EvalReport {
    /// Frame indices evaluated.
    pub frames: Vec<usize>,
    /// UV size of the layers.
    pub uv_size: u32,
    /// k of Eq. 1.
    pub k: usize,
    /// γ of Eq. 1.
    pub gamma: f32,
    /// λ chosen by the auto rule.
    pub layers: usize,
    /// Largest λ evaluated.
    pub layers_max: usize,
    /// How `layers` was chosen.
    pub layers_rule: String,
    /// Scores at the chosen λ.
    #[serde(flatten)]
    pub chosen: GroupPair,
    /// The λ table, λ = 1..=layers_max.
    pub per_layers: Vec<LayerRow>,
    /// Best camera only (top layer), the baseline.
    pub best_camera: GroupPair,
    /// Mean share of texels holding data in each layer, relative to layer 0.
    pub layer_fill: Vec<f32>,
    /// How the foreground was masked.
    pub mask: String,
    /// Costs.
    pub timing: Timing,
    /// Blend rule of the blended rows (`paper`, `ulr` or `natural`).
    pub blend: String,
    /// Samples per pixel side of the renders.
    pub samples: u32,
    /// Where the error is, at the chosen λ.
    pub breakdown: Breakdown,
    /// The same for the best-camera baseline.
    pub best_camera_breakdown: Breakdown,
}

/// PSNR of part of a camera group, errors pooled over every evaluated
/// frame and view (so not the mean of per-frame PSNRs that `psnr_avg` is).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PartScores {
    /// Every compared pixel.
    pub psnr: Option<f64>,
    /// Pixels within `band_px` of a silhouette of the photograph or the render.
    pub band: Option<f64>,
    /// The other pixels.
    pub interior: Option<f64>,
    /// Share of compared pixels in the band.
    pub band_share: f64,
    /// Per material of the scene's ground-truth labels (where it has them),
    /// the material under each pixel of the render; id 0: pixels the render
    /// does not cover (or no material).
    pub per_material: Vec<MaterialScore>,
}

/// PSNR over the pixels of one material.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MaterialScore {
    /// Label id.
    pub id: u8,
    /// Its name in the scene (`uncovered` for 0).
    pub name: String,
    /// Pooled PSNR.
    pub psnr: Option<f64>,
    /// Share of the group's compared pixels.
    pub share: f64,
}

/// PSNR of one camera, pooled over frames.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CameraScore {
    /// Camera name.
    pub camera: String,
    /// `capture` or `heldout`.
    pub group: &'static str,
    /// Its scores.
    #[serde(flatten)]
    pub scores: PartScores,
}

/// Where the error of one rendering setup lies.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Breakdown {
    /// Band radius in pixels.
    pub band_px: usize,
    /// Capture cameras together.
    pub capture: Option<PartScores>,
    /// Held-out cameras together.
    pub heldout: Option<PartScores>,
    /// Every camera alone.
    pub per_camera: Vec<CameraScore>,
}

impl PartScores {
    fn new(e: &ErrorBreakdown, names: &[(u8, String)]) -> Self {
        let total = e.all.count.max(1) as f64;
        let per_material = e
            .per_class
            .iter()
            .enumerate()
            .filter(|(_, v)| v.count > 0)
            .map(|(id, v)| MaterialScore {
                id: id as u8,
                name: if id == 0 {
                    "uncovered".into()
                } else {
                    names
                        .iter()
                        .find(|n| n.0 as usize == id)
                        .map_or_else(|| format!("material {id}"), |n| n.1.clone())
                },
                psnr: v.psnr(),
                share: v.count as f64 / total,
            })
            .collect();
        Self {
            psnr: e.all.psnr(),
            band: e.band.psnr(),
            interior: e.interior.psnr(),
            band_share: e.band.count as f64 / total,
            per_material,
        }
    }
}

/// Mean [`silhouette_softness`](crate::metrics::silhouette_softness) of
/// photographs above which renders are anti-aliased to match them.
pub const SOFT_SILHOUETTES: f64 = 0.25;

/// Samples per pixel side that match photographs: 3 where their
/// silhouettes are anti-aliased (a camera's optics, a path tracer's pixel
/// filter), 1 where they are hard-edged (a 1-sample render such as the
/// built-in sample), since an anti-aliased render of aliased photographs
/// is as wrong at the edges as the reverse.
#[must_use]
pub fn auto_samples(photos: &[LinearImage]) -> u32 {
    let soft: Vec<f64> = photos
        .iter()
        .filter_map(crate::metrics::silhouette_softness)
        .collect();
    let mean = soft.iter().sum::<f64>() / soft.len().max(1) as f64;
    if mean > SOFT_SILHOUETTES { 3 } else { 1 }
}

/// The frames an evaluation visits.
#[must_use]
pub fn frame_list(frames: usize, step: usize, max: Option<usize>) -> Vec<usize> {
    (0..frames)
        .step_by(step.max(1))
        .take(max.unwrap_or(usize::MAX))
        .collect()
}

/// The auto rule: the smallest λ after which one more layer gains less
/// than `min_gain` dB. `psnr[i]` is the score with i + 1 layers.
#[must_use]
pub fn choose_layers(psnr: &[f64], min_gain: f64) -> usize {
    for i in 0..psnr.len().saturating_sub(1) {
        if psnr[i + 1] - psnr[i] < min_gain {
            return i + 1;
        }
    }
    psnr.len().max(1)
}

/// Errors of one frame: `[setup][camera]`, setups being λ = 1..=max then best camera.
type FrameErrors = Vec<Vec<ErrorBreakdown>>;

/// Per pixel of `view`, the ground-truth material under it (0 where the
/// proxy does not cover it).
fn material_image(view: &ViewGeometry, labels: &crate::labels::LabelMap) -> Vec<u8> {
    let mut out = vec![0u8; view.width as usize * view.height as usize];
    for s in &view.pixels {
        let xy = uv_to_texel(s.uv, labels.width, labels.height);
        let (x, y) = (xy.x.floor(), xy.y.floor());
        if x >= 0.0 && y >= 0.0 && x < labels.width as f32 && y < labels.height as f32 {
            out[s.pixel as usize] = labels.ids[y as usize * labels.width as usize + x as usize];
        }
    }
    out
}

/// Runs the evaluation on the layers `seq` builds. `progress` counts
/// frames and is checked for cancellation before each.
pub fn evaluate(
    seq: &Sequence,
    params: &EvalParams,
    progress: &Progress,
) -> Result<EvalReport, EvalError> {
    let layers = params.layers_max.min(seq.cameras().len());
    let mut built = |_: usize, positions: Vec<Vec3>, photos: &[LinearImage]| {
        let stack = seq.build_stack_from(params.uv_size, layers, &positions, photos)?;
        Ok((positions, stack))
    };
    evaluate_with(seq, params, progress, &mut built)
}

/// What [`evaluate_with`] renders a frame from: given the frame index, its
/// captured positions and the capture cameras' photographs, the positions
/// and layer stack to render (built from them, or read from elsewhere,
/// e.g. a package's decoded textures and quantised positions).
pub type FrameSource<'a> =
    dyn FnMut(usize, Vec<Vec3>, &[LinearImage]) -> Result<(Vec<Vec3>, LayerStack), EvalError> + 'a;

/// [`evaluate`] with the layers and positions of each frame from `source`
/// (the stack must hold at least `params.layers_max` layers, or as many as
/// there are cameras); "layers ms/frame" then times `source`.
pub fn evaluate_with(
    seq: &Sequence,
    params: &EvalParams,
    progress: &Progress,
    source: &mut FrameSource<'_>,
) -> Result<EvalReport, EvalError> {
    let start = Instant::now();
    if params.layers_max == 0 {
        return Err(EvalError::NoLayers);
    }
    let scene = seq.scene();
    let frames = frame_list(scene.frames(), params.frame_step, params.max_frames);
    // The atlas is built once, outside the per-frame timing.
    seq.atlas(params.uv_size)?;
    let cams = seq.cameras();
    let layers = params.layers_max.min(cams.len());
    let nsetups = layers + 1;
    let views: Vec<usize> = scene
        .capture
        .iter()
        .chain(&scene.heldout)
        .copied()
        .collect();
    let mut per_frame: Vec<FrameErrors> = Vec::with_capacity(frames.len());
    let mut layer_ms = 0.0;
    let mut render_ms = 0.0;
    let mut renders = 0usize;
    let mut fill = vec![0.0f32; layers];
    let mut samples = params.samples;
    progress.start(frames.len());
    for &f in &frames {
        progress.check().map_err(|_| EvalError::Cancelled)?;
        // Through the sequence: refined where its parameters ask for it.
        let positions = seq.positions(f)?;
        let images: Vec<LinearImage> = views
            .par_iter()
            .map(|&c| scene.load_image(c, f))
            .collect::<Result<_, _>>()?;
        if samples == 0 {
            samples = auto_samples(&images[..cams.len()]);
        }
        let t = Instant::now();
        let (positions, stack) = source(f, positions, &images[..cams.len()])?;
        layer_ms += t.elapsed().as_secs_f64() * 1e3;
        if stack.layers.len() < layers {
            return Err(EvalError::StackLayers {
                frame: f,
                got: stack.layers.len(),
                want: layers,
            });
        }
        for (a, b) in fill.iter_mut().zip(stack.fill_ratio()) {
            *a += b;
        }
        let mut errors: FrameErrors = vec![Vec::with_capacity(views.len()); nsetups];
        let labels = scene.load_labels(f)?;
        for (vi, &c) in views.iter().enumerate() {
            let geom = ViewGeometry::with_samples(
                &scene.cameras[c],
                &scene.topology,
                &positions,
                samples,
            )?;
            let classes = labels.as_ref().map(|l| material_image(&geom, l));
            for (s, errs) in errors.iter_mut().enumerate() {
                let rp = if s < layers {
                    RenderParams {
                        layers: s + 1,
                        mode: BlendMode::Blend,
                        ..params.render.clone()
                    }
                } else {
                    RenderParams {
                        mode: BlendMode::BestCamera,
                        ..params.render.clone()
                    }
                };
                let t = Instant::now();
                let img = render_view(&geom, &stack, cams, &rp)?;
                render_ms += t.elapsed().as_secs_f64() * 1e3;
                renders += 1;
                errs.push(error_breakdown(
                    &images[vi],
                    &img,
                    &params.mask,
                    params.band_radius,
                    classes.as_deref(),
                )?);
            }
        }
        per_frame.push(errors);
        progress.advance();
    }

    let ncap = cams.len();
    let group = |setup: usize, range: std::ops::Range<usize>| -> Option<GroupStats> {
        if range.is_empty() {
            return None;
        }
        let psnrs: Vec<f64> = per_frame
            .iter()
            .filter_map(|fe| {
                let mut e = ErrorSum::default();
                for v in &fe[setup][range.clone()] {
                    e.add(v.all);
                }
                e.psnr()
            })
            .collect();
        GroupStats::from_frames(psnrs)
    };
    let pair = |s: usize| GroupPair {
        capture: group(s, 0..ncap),
        heldout: group(s, ncap..views.len()),
    };
    let names: Vec<(u8, String)> = scene
        .file
        .materials
        .iter()
        .map(|m| (m.id, m.name.clone()))
        .collect();
    let pooled = |setup: usize, range: std::ops::Range<usize>| -> ErrorBreakdown {
        let mut e = ErrorBreakdown::default();
        for fe in &per_frame {
            for v in &fe[setup][range.clone()] {
                e.add(v);
            }
        }
        e
    };
    let breakdown = |setup: usize, cameras: bool| Breakdown {
        band_px: params.band_radius,
        capture: (ncap > 0).then(|| PartScores::new(&pooled(setup, 0..ncap), &names)),
        heldout: (views.len() > ncap)
            .then(|| PartScores::new(&pooled(setup, ncap..views.len()), &names)),
        per_camera: views
            .iter()
            .filter(|_| cameras)
            .enumerate()
            .map(|(vi, &c)| CameraScore {
                camera: scene.cameras[c].name.clone(),
                group: if vi < ncap { "capture" } else { "heldout" },
                scores: PartScores::new(&pooled(setup, vi..vi + 1), &names),
            })
            .collect(),
    };
    let per_layers: Vec<LayerRow> = (0..layers)
        .map(|s| LayerRow {
            layers: s + 1,
            scores: pair(s),
            breakdown: breakdown(s, false),
        })
        .collect();
    let (criterion, scores): (&str, Vec<f64>) = if scene.heldout.is_empty() {
        (
            "capture",
            per_layers
                .iter()
                .map(|r| r.scores.capture.as_ref().map_or(0.0, |g| g.psnr_avg))
                .collect(),
        )
    } else {
        (
            "held-out",
            per_layers
                .iter()
                .map(|r| r.scores.heldout.as_ref().map_or(0.0, |g| g.psnr_avg))
                .collect(),
        )
    };
    let chosen_layers = choose_layers(&scores, params.auto_min_gain_db);

    let nf = frames.len().max(1) as f32;
    Ok(EvalReport {
        uv_size: params.uv_size,
        k: params.render.k,
        gamma: params.render.gamma,
        layers: chosen_layers,
        layers_max: layers,
        layers_rule: format!(
            "smallest λ after which one more layer raises mean {criterion} PSNR by less than {} dB",
            params.auto_min_gain_db
        ),
        chosen: per_layers[chosen_layers - 1].scores.clone(),
        best_camera: pair(layers),
        breakdown: breakdown(chosen_layers - 1, true),
        best_camera_breakdown: breakdown(layers, true),
        blend: params.render.blend.name().into(),
        samples: samples.max(1),
        per_layers,
        layer_fill: fill.into_iter().map(|v| v / nf).collect(),
        mask: format!(
            "pixels where the photograph's alpha or the render's coverage is at least {}; both over black, 8-bit sRGB, peak 1, mean over RGB",
            params.mask.threshold
        ),
        timing: Timing {
            layers_ms_per_frame: layer_ms / frames.len().max(1) as f64,
            render_ms_per_view: render_ms / renders.max(1) as f64,
            total_s: start.elapsed().as_secs_f64(),
        },
        frames,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn auto_rule_stops_when_gain_is_small() {
        assert_eq!(choose_layers(&[30.0, 31.0, 31.02, 31.5], 0.05), 2);
        assert_eq!(choose_layers(&[30.0, 31.0, 32.0], 0.05), 3);
        assert_eq!(choose_layers(&[30.0, 29.0], 0.05), 1);
        assert_eq!(choose_layers(&[], 0.05), 1);
    }

    #[test]
    fn frame_lists() {
        assert_eq!(frame_list(10, 3, None), vec![0, 3, 6, 9]);
        assert_eq!(frame_list(10, 0, Some(2)), vec![0, 1]);
    }
}
