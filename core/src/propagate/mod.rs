//! Label propagation through a sequence by probabilistic motion diffusion
//! (after Wang & Collomosse, IEEE TMM 2012): per frame, soft per-material
//! probabilities are carried from the previous frame by a mixture of two
//! motions (the dense flow, weighted by how much of the change between the
//! frames it explains, and standing still), diffused, anchored to the
//! keyframe, fused with per-material colour models in the band where they
//! are unsure, and cut into labels by a multi-label graph cut in that band.
//!
//! Probabilities are carried forward soft; only the output of each frame is
//! hard. Everything happens in UV space on the top texture layers, whose
//! chart layout never changes: texels outside the charts stay label 0.
//! Only texels near a label boundary can change from one frame to the
//! next, so each step works on those alone.
//!
//! Stages: [`model`] (soft labels and colour models), [`motion`] (trusted
//! flow between frames), [`step`] (one frame's carry, fuse and cut), this
//! module (the driver over keyframe segments) and [`score`] (scoring
//! against ground truth beside the copy and hard-warp baselines).

mod model;
mod motion;
pub mod score;
mod step;

use std::collections::BTreeMap;
use std::ops::Range;

use image::RgbaImage;
use thiserror::Error;

use crate::flow::{FlowError, FlowParams, Gray, Preset};
use crate::graphcut::{ExpansionParams, GraphCutError};
use crate::labels::LabelMap;
use crate::meshflow::{
    Coverage, MeshFlowError, MeshFlowKey, MeshFlowParams, UvMotionMesh, mesh_flow_to,
};
use crate::progress::Progress;
use crate::sequence::{SequenceError, TopLayers, UvGrid};

pub use model::{Appearance, Probs};
pub use motion::MatchFeatures;
use motion::{box_sum, luma, match_features};
pub use score::{
    MethodScores, PropagationScores, ScoreError, ScoreRequest, hard_warp, score_frame,
    score_propagation,
};
use step::{Sparse, State, active_set, band_of, cut, step};

/// Why propagation stopped.
#[derive(Debug, Error)]
pub enum PropagateError {
    /// No keyframe was given.
    #[error("at least one keyframe is needed")]
    NoKeyframe,
    /// Keyframes and the label grid differ in size.
    #[error("keyframe {frame} is {keyframe:?} texels but the label grid is {grid:?}")]
    KeyframeSize {
        /// The keyframe.
        frame: usize,
        /// Its width and height.
        keyframe: (u32, u32),
        /// The grid's width and height.
        grid: (u32, u32),
    },
    /// A top layer came back at another size than the labels.
    #[error("frame {frame}'s top layer is {layer:?} texels, the labels {labels:?}")]
    LayerSize {
        /// The frame.
        frame: usize,
        /// The layer's width and height.
        layer: (u32, u32),
        /// The labels' width and height.
        labels: (u32, u32),
    },
    /// The frame range does not lie within the sequence.
    #[error("frame range {start}..{end} is not within 0..{frames}")]
    Range {
        /// First frame asked for.
        start: usize,
        /// One past the last frame asked for.
        end: usize,
        /// Frames in the sequence.
        frames: usize,
    },
    /// A keyframe index past the end.
    #[error("keyframe {frame} is past the last frame {last}")]
    KeyframeOutOfRange {
        /// The keyframe.
        frame: usize,
        /// Last frame index.
        last: usize,
    },
    /// More labels than the propagation tracks.
    #[error("{0} distinct labels; at most 32 are supported")]
    TooManyLabels(usize),
    /// A frame's top layer could not be produced.
    #[error("frame {frame}: {source}")]
    Frame {
        /// The frame.
        frame: usize,
        /// What went wrong.
        source: Box<SequenceError>,
    },
    /// A frame of the range was never produced (a defect of the driver).
    #[error("frame {frame} was not reached")]
    NotReached {
        /// The frame.
        frame: usize,
    },
    /// Motion estimation failed.
    #[error(transparent)]
    Flow(#[from] FlowError),
    /// The motion to the keyframe failed.
    #[error(transparent)]
    MeshFlow(#[from] MeshFlowError),
    /// The graph cut failed.
    #[error(transparent)]
    GraphCut(#[from] GraphCutError),
    /// The caller cancelled.
    #[error("cancelled")]
    Cancelled,
}

/// Parameters of [`propagate`].
#[derive(Debug, Clone, PartialEq)]
pub struct PropagateParams {
    /// Dense motion between top layers.
    pub flow: FlowParams,
    /// Uniform floor mixed into every prior, so no label becomes impossible.
    pub floor: f32,
    /// The motion is estimated at 1/2^`motion_levels` of the label
    /// resolution (texture sliding in UV space is smooth, and the cut
    /// places boundaries at full resolution).
    pub motion_levels: u32,
    /// Half side (texels) of the window over which a flow must explain the
    /// change between two frames better than no motion before it is
    /// trusted: the motion confidence is the share of the windowed
    /// squared difference that the flow removes.
    pub motion_window: usize,
    /// Weight of the one-texel diffusion applied to the carried
    /// probabilities every frame: the spread of the motion distribution
    /// that no flow resolves.
    pub diffusion: f32,
    /// Weight of the prior carried straight from the keyframe (the anchor
    /// that keeps drift from accumulating), scaled by that motion's
    /// confidence.
    pub anchor: f32,
    /// Estimate the keyframe anchor every this many frames (0 = never).
    pub anchor_every: usize,
    /// Weight of the colour models' log-likelihood in the posterior.
    pub appearance: f32,
    /// Texels whose top posterior is below this are uncertain (the band
    /// the graph cut decides).
    pub band: f32,
    /// Band dilation in texels.
    pub band_dilate: usize,
    /// Smoothness strength λ of the contrast-sensitive Potts term.
    pub smooth: f32,
    /// Colour scale σ of the contrast-sensitive term (RGB in [0, 1]).
    pub smooth_sigma: f32,
    /// Share of the cut's hard labels mixed into the soft posterior that is
    /// carried to the next frame, so the spatial coherence the cut found
    /// survives without binarising the carried probabilities.
    pub carry_cut: f32,
    /// Alpha-expansion settings.
    pub expansion: ExpansionParams,
    /// The motion straight to the keyframe (the anchor), estimated on the
    /// grid's UV mesh and started from the previous frame's; `None`
    /// estimates it as a DIS flow instead.
    pub key_motion: Option<MeshFlowParams>,
    /// What the motion to the keyframe matches.
    pub key_features: MatchFeatures,
    /// Radius in label texels of the local mean that
    /// [`MatchFeatures::ShadingFree`] takes from the log luminance.
    pub feature_radius: usize,
    /// The motion to the keyframe runs at the finest halving of the label
    /// grid whose longer side is at most this many texels (its cost grows
    /// with the texels it matches, its accuracy hardly beyond this).
    pub key_motion_size: u32,
}

impl PropagateParams {
    /// A preset trading time for accuracy.
    #[must_use]
    pub fn preset(p: Preset) -> Self {
        // The motion search starts at pyramid level 3 at most: texture
        // slides a few texels at most between frames, and coarser levels
        // only find false matches in flat, shaded texture.
        let base = Self {
            flow: FlowParams {
                coarsest_scale: Some(3),
                ..FlowParams::preset(Preset::Fast)
            },
            floor: 0.01,
            motion_levels: 1,
            motion_window: 3,
            diffusion: 0.5,
            anchor: 0.7,
            anchor_every: 1,
            appearance: 0.25,
            band: 0.95,
            band_dilate: 1,
            smooth: 1.5,
            smooth_sigma: 0.1,
            carry_cut: 0.5,
            expansion: ExpansionParams::default(),
            key_motion: Some(MeshFlowParams::default()),
            key_features: MatchFeatures::ShadingFree,
            feature_radius: 4,
            key_motion_size: 512,
        };
        match p {
            Preset::UltraFast | Preset::Fast => Self {
                flow: FlowParams {
                    coarsest_scale: Some(3),
                    ..FlowParams::preset(Preset::UltraFast)
                },
                expansion: ExpansionParams {
                    max_cycles: 1,
                    ..ExpansionParams::default()
                },
                ..base
            },
            Preset::Medium => Self {
                expansion: ExpansionParams {
                    max_cycles: 2,
                    ..ExpansionParams::default()
                },
                ..base
            },
            Preset::Accurate => Self {
                flow: FlowParams {
                    coarsest_scale: Some(3),
                    ..FlowParams::preset(Preset::Medium)
                },
                motion_levels: 0,
                band_dilate: 2,
                key_motion: Some(MeshFlowParams {
                    iterations: vec![6, 4, 3],
                    ..MeshFlowParams::default()
                }),
                ..base
            },
        }
    }
}

impl Default for PropagateParams {
    fn default() -> Self {
        Self::preset(Preset::Medium)
    }
}

/// What one frame's propagation produced.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameResult {
    /// The labels.
    pub labels: LabelMap,
    /// Mean over chart texels of the winning label's probability.
    pub confidence: f32,
    /// The mean IoU these labels are expected to score, from the per-texel
    /// posteriors (1 on keyframes).
    pub expected_miou: f32,
    /// Per texel in doubt, row-major index and 255 × (1 − the winning
    /// label's probability), ascending by index; texels not listed are
    /// certain (none on keyframes).
    pub doubt: Vec<(u32, u8)>,
    /// Share of chart texels in the uncertain band.
    pub band_share: f32,
}

/// A keyframe as tracking uses it: its luma at the motion resolution, its
/// labels as probabilities, and what the motion straight to it on a mesh
/// needs.
struct Keyframe {
    gray: (Gray, Vec<bool>),
    probs: Probs,
    track: Option<KeyTrack>,
}

/// The motion of later frames straight to a keyframe, on the grid's UV
/// mesh (or a lattice where the grid has none).
struct KeyTrack {
    /// The keyframe's features at the motion resolution and the mesh,
    /// prepared for matching.
    prepared: MeshFlowKey,
    /// The features' per-channel scaling, which later frames reuse.
    scales: Vec<f32>,
    /// Where each label texel lies on the mesh.
    cover: Coverage,
    /// Label texels per motion texel, per axis.
    scale: [f32; 2],
    params: MeshFlowParams,
}

/// Halvings that bring `side` to at most `size` texels.
fn key_levels(side: u32, size: u32) -> u32 {
    let mut l = 0;
    while (side >> l) > size.max(1) {
        l += 1;
    }
    l
}

/// A frame's motion straight to its keyframe.
struct KeyMotion {
    /// Per mesh vertex, in label texels.
    displacements: Vec<[f32; 2]>,
    /// Per motion texel, how much of the windowed difference between the
    /// frame and the keyframe the motion removes against standing still
    /// (0 where it does no better, or either has no data): where nothing
    /// moves, the keyframe's labels stay where they are.
    trust: Vec<f32>,
    /// Width of `trust`.
    width: usize,
    /// Label texels per motion texel, per axis.
    scale: [f32; 2],
}

impl KeyMotion {
    fn trust_at(&self, x: usize, y: usize) -> f32 {
        let h = self.trust.len() / self.width.max(1);
        let xm = ((x as f32 + 0.5) / self.scale[0]) as usize;
        let ym = ((y as f32 + 0.5) / self.scale[1]) as usize;
        self.trust[ym.min(h - 1) * self.width + xm.min(self.width - 1)]
    }
}

impl KeyTrack {
    fn new(top: &RgbaImage, grid: &UvGrid, params: &PropagateParams) -> Option<Self> {
        let mp = params.key_motion.clone()?;
        let (features, scales) = match_features(
            top,
            params.key_features,
            params.feature_radius,
            key_levels(grid.width.max(grid.height), params.key_motion_size),
            None,
        );
        let mesh = grid.mesh.clone().unwrap_or_else(|| {
            // About one lattice cell per 16 label texels.
            UvMotionMesh::lattice((grid.width.max(grid.height) / 16).max(1))
        });
        let cover = Coverage::of(&mesh, grid.width, grid.height);
        // Features and mesh were made together, so they fit.
        let prepared = MeshFlowKey::new(&features, &mesh, &mp).ok()?;
        let scale = [
            grid.width as f32 / features.width as f32,
            grid.height as f32 / features.height as f32,
        ];
        Some(Self {
            prepared,
            scales,
            cover,
            scale,
            params: mp,
        })
    }

    /// Motion from `cur` to the keyframe per mesh vertex, in label texels,
    /// started from `start`.
    fn motion(
        &self,
        cur: &RgbaImage,
        start: Option<&[[f32; 2]]>,
        params: &PropagateParams,
    ) -> Result<KeyMotion, PropagateError> {
        let (f, _) = match_features(
            cur,
            params.key_features,
            params.feature_radius,
            key_levels(cur.width().max(cur.height()), params.key_motion_size),
            Some(&self.scales),
        );
        let [sx, sy] = self.scale;
        let start: Option<Vec<[f32; 2]>> =
            start.map(|s| s.iter().map(|d| [d[0] / sx, d[1] / sy]).collect());
        let m = mesh_flow_to(&self.prepared, &f, start.as_deref(), &self.params)?;
        // Squared differences moved and still, windowed.
        let c = f.channels;
        let (w, h) = (f.width as usize, f.height as usize);
        let key = self.prepared.features();
        // Both only where the motion lands on data and the keyframe has
        // data at the texel itself.
        let (still, moved): (Vec<f32>, Vec<f32>) = (0..w * h)
            .map(|i| match m.residual[i] {
                Some(r) if key.valid[i] => {
                    let (a, b) = (&f.data[i * c..(i + 1) * c], &key.data[i * c..(i + 1) * c]);
                    let s = a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum::<f32>();
                    (s / c as f32, r)
                }
                _ => (0.0, 0.0),
            })
            .unzip();
        let r = params.motion_window;
        let (still, moved) = (box_sum(&still, w, h, r), box_sum(&moved, w, h, r));
        // Noise floor: a hundredth of a feature spread per texel of the window.
        let eps = ((2 * r + 1) * (2 * r + 1)) as f32 * 0.01;
        let trust: Vec<f32> = still
            .iter()
            .zip(&moved)
            .map(|(s, m)| ((s - m) / (s + eps)).clamp(0.0, 1.0))
            .collect();
        Ok(KeyMotion {
            displacements: m
                .displacements
                .iter()
                .map(|d| [d[0] * sx, d[1] * sy])
                .collect(),
            trust,
            width: w,
            scale: self.scale,
        })
    }
}

/// Called with a frame and its final result.
pub type OnFrame<'a> = dyn Fn(usize, &FrameResult) + Sync + 'a;

/// What [`propagate`] works on.
pub struct PropagateRequest<'a> {
    /// The frames' top layers.
    pub sequence: &'a dyn TopLayers,
    /// The label grid: its size, chart texels and seams.
    pub grid: &'a UvGrid,
    /// The frames to produce.
    pub range: Range<usize>,
    /// Labels painted by the artist, by frame, at the grid's size.
    pub keyframes: &'a BTreeMap<usize, LabelMap>,
    /// How.
    pub params: &'a PropagateParams,
    /// Called once for every frame of `range` as soon as its result is
    /// final (keyframes first, then in processing order, which is not
    /// always ascending).
    pub on_frame: Option<&'a OnFrame<'a>>,
}

/// Propagates keyframe labels through the sequence and returns the labels
/// of the frames in `req.range`, in order.
///
/// Texels outside the grid's charts stay label 0; labels do not tear
/// across its seams. Frames before the first keyframe are propagated
/// backwards from it; frames between two keyframes blend the forward and
/// backward passes by distance. Only the frames that the range needs are
/// loaded: to re-run "from frame N on", make N a keyframe and pass
/// `N..frames`. `progress` counts the frames of the range and is checked
/// for cancellation before every frame.
pub fn propagate(
    req: &PropagateRequest<'_>,
    progress: &Progress,
) -> Result<Vec<FrameResult>, PropagateError> {
    let (grid, keyframes, params, range) = (req.grid, req.keyframes, req.params, req.range.clone());
    let frames = req.sequence.frames();
    let Some((_, first)) = keyframes.iter().next() else {
        return Err(PropagateError::NoKeyframe);
    };
    let (w, h) = (grid.width, grid.height);
    let n = grid.len();
    if grid.covered.len() != n {
        return Err(PropagateError::KeyframeSize {
            frame: 0,
            keyframe: (first.width, first.height),
            grid: (w, h),
        });
    }
    if let Some((&f, k)) = keyframes
        .iter()
        .find(|(_, k)| k.width != w || k.height != h || k.ids.len() != n)
    {
        return Err(PropagateError::KeyframeSize {
            frame: f,
            keyframe: (k.width, k.height),
            grid: (w, h),
        });
    }
    if let Some((&f, _)) = keyframes.iter().next_back()
        && f >= frames
    {
        return Err(PropagateError::KeyframeOutOfRange {
            frame: f,
            last: frames.saturating_sub(1),
        });
    }
    if range.end > frames || range.start > range.end {
        return Err(PropagateError::Range {
            start: range.start,
            end: range.end,
            frames,
        });
    }
    progress.start(range.len());
    let set = label_set(keyframes)?;
    let load = |f: usize| -> Result<RgbaImage, PropagateError> {
        let img = req
            .sequence
            .top_layer(f, grid)
            .map_err(|source| PropagateError::Frame {
                frame: f,
                source: Box::new(source),
            })?;
        if img.width() != w || img.height() != h {
            return Err(PropagateError::LayerSize {
                frame: f,
                layer: (img.width(), img.height()),
                labels: (w, h),
            });
        }
        Ok(img)
    };
    let check = || progress.check().map_err(|_| PropagateError::Cancelled);
    // Colour models from every keyframe.
    let keys: Vec<usize> = keyframes.keys().copied().collect();
    let mut key_tops = BTreeMap::new();
    for &f in &keys {
        key_tops.insert(f, load(f)?);
    }
    let examples: Vec<(&RgbaImage, &LabelMap)> =
        keys.iter().map(|f| (&key_tops[f], &keyframes[f])).collect();
    let appearance = Appearance::learn(&examples, &set);

    let mut results: Vec<Option<FrameResult>> = vec![None; range.len()];
    let mut emit = |f: usize, r: FrameResult| {
        if let Some(on_frame) = req.on_frame {
            on_frame(f, &r);
        }
        progress.advance();
        results[f - range.start] = Some(r);
    };
    for &kf in &keys {
        if range.contains(&kf) {
            emit(
                kf,
                FrameResult {
                    labels: keyframes[&kf].clone(),
                    confidence: 1.0,
                    expected_miou: 1.0,
                    doubt: Vec::new(),
                    band_share: 0.0,
                },
            );
        }
    }
    // One tracking step from `state` to frame f, `since` frames from `key`.
    let advance = |state: State, f: usize, key: &Keyframe, since: usize, keep: bool| {
        check()?;
        let cur = load(f)?;
        let t = step(
            state,
            &cur,
            key,
            since,
            &grid.covered,
            &grid.seams,
            &appearance,
            params,
            keep,
        )?;
        Ok::<_, PropagateError>((t, cur))
    };
    // Segments: before the first keyframe (backward only), between two
    // keyframes (both ways, blended), after the last (forward only).
    for (ki, &kf) in keys.iter().enumerate() {
        let next = keys.get(ki + 1).copied();
        let end = next.unwrap_or(frames);
        // Frames of this segment that the range wants.
        let (lo, hi) = (range.start.max(kf + 1), range.end.min(end));
        if lo >= hi {
            continue;
        }
        let key = make_key(&key_tops[&kf], &keyframes[&kf], &set, grid, params);
        // Forward from kf up to hi; soft results are kept when a backward
        // pass will blend with them.
        let mut forward: Vec<Sparse> = Vec::new();
        let mut state = State::start(&key, &keyframes[&kf]);
        for f in kf + 1..hi {
            let (t, _) = advance(state, f, &key, f - kf, next.is_some())?;
            if let Some(post) = t.post {
                forward.push(post);
            } else if f >= lo {
                emit(f, t.result);
            }
            state = t.next;
        }
        let Some(nk) = next else { continue };
        let nkey = make_key(&key_tops[&nk], &keyframes[&nk], &set, grid, params);
        let mut state = State::start(&nkey, &keyframes[&nk]);
        for f in (lo..nk).rev() {
            let (back, cur) = advance(state, f, &nkey, nk - f, f < hi)?;
            if let Some(bpost) = &back.post {
                // The nearer keyframe weighs more.
                let a = (nk - f) as f32 / (nk - kf) as f32;
                let fwd = forward[f - kf - 1].dense(params.floor);
                let bwd = bpost.dense(params.floor);
                let blended = Probs {
                    data: fwd
                        .data
                        .iter()
                        .zip(&bwd.data)
                        .map(|(x, y)| a * x + (1.0 - a) * y)
                        .collect(),
                    ..bwd
                };
                let start = blended.argmax();
                let active = active_set(&start, &grid.covered);
                let band = band_of(&blended, &active, &grid.covered, params);
                emit(
                    f,
                    cut(
                        &blended,
                        &band,
                        &active,
                        start,
                        &cur,
                        &grid.covered,
                        &grid.seams,
                        params,
                    )?,
                );
            }
            state = back.next;
        }
    }
    // Frames before the first keyframe: backwards from it.
    let kf = keys[0];
    if range.start < kf {
        let key = make_key(&key_tops[&kf], &keyframes[&kf], &set, grid, params);
        let mut state = State::start(&key, &keyframes[&kf]);
        for f in (range.start..kf).rev() {
            let (t, _) = advance(state, f, &key, kf - f, false)?;
            if f < range.end {
                emit(f, t.result);
            }
            state = t.next;
        }
    }
    results
        .into_iter()
        .enumerate()
        .map(|(i, r)| {
            r.ok_or(PropagateError::NotReached {
                frame: range.start + i,
            })
        })
        .collect()
}

/// The labels that keyframes use, with 0 (no material) always first.
fn label_set(keyframes: &BTreeMap<usize, LabelMap>) -> Result<Vec<u8>, PropagateError> {
    let mut set: Vec<u8> = keyframes
        .values()
        .flat_map(|k| k.ids.iter().copied())
        .collect::<std::collections::BTreeSet<u8>>()
        .into_iter()
        .collect();
    if !set.contains(&0) {
        set.insert(0, 0);
    }
    if set.len() > 32 {
        return Err(PropagateError::TooManyLabels(set.len()));
    }
    Ok(set)
}

fn make_key(
    top: &RgbaImage,
    labels: &LabelMap,
    set: &[u8],
    grid: &UvGrid,
    params: &PropagateParams,
) -> Keyframe {
    Keyframe {
        gray: luma(top, params.motion_levels),
        probs: Probs::one_hot(labels, set),
        track: KeyTrack::new(top, grid, params),
    }
}

#[cfg(test)]
mod tests;
