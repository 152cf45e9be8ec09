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

use std::collections::BTreeMap;
use std::ops::Range;
use std::sync::atomic::{AtomicBool, Ordering};

use image::RgbaImage;
use rayon::prelude::*;
use thiserror::Error;

use crate::flow::{Flow, FlowError, FlowParams, Gray, Preset, dis_flow, gray_from_rgba, warp};
use crate::graphcut::{
    ExpansionParams, GraphCutError, GridProblem, alpha_expansion, contrast_weight,
};
use crate::labels::LabelMap;

/// Why propagation stopped.
#[derive(Debug, Error)]
pub enum PropagateError {
    /// No keyframe was given.
    #[error("at least one keyframe is needed")]
    NoKeyframe,
    /// Sizes of layers, masks and keyframes disagree.
    #[error("size mismatch: {0}")]
    Size(String),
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
    #[error("frame {frame}: {message}")]
    Frame {
        /// The frame.
        frame: usize,
        /// What went wrong.
        message: String,
    },
    /// Motion estimation failed.
    #[error(transparent)]
    Flow(#[from] FlowError),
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
            anchor: 0.2,
            anchor_every: 4,
            appearance: 0.25,
            band: 0.95,
            band_dilate: 1,
            smooth: 1.5,
            smooth_sigma: 0.1,
            carry_cut: 0.5,
            expansion: ExpansionParams::default(),
        };
        match p {
            Preset::UltraFast | Preset::Fast => Self {
                flow: FlowParams {
                    coarsest_scale: Some(3),
                    ..FlowParams::preset(Preset::UltraFast)
                },
                anchor_every: 8,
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
                anchor_every: 2,
                band_dilate: 2,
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

/// Soft labels: per texel, a probability for each tracked label.
#[derive(Debug, Clone, PartialEq)]
pub struct Probs {
    /// Width in texels.
    pub width: u32,
    /// Height in texels.
    pub height: u32,
    /// The tracked labels, in channel order.
    pub labels: Vec<u8>,
    /// Texel-major probabilities: `data[i * labels.len() + k]`.
    pub data: Vec<f32>,
}

impl Probs {
    /// One-hot probabilities of a label map.
    #[must_use]
    pub fn one_hot(map: &LabelMap, labels: &[u8]) -> Self {
        let k = labels.len();
        let mut data = vec![0.0; map.ids.len() * k];
        for (i, &id) in map.ids.iter().enumerate() {
            if let Some(c) = labels.iter().position(|&l| l == id) {
                data[i * k + c] = 1.0;
            }
        }
        Self {
            width: map.width,
            height: map.height,
            labels: labels.to_vec(),
            data,
        }
    }

    /// The most probable label per texel.
    #[must_use]
    pub fn argmax(&self) -> LabelMap {
        let k = self.labels.len();
        let ids = self
            .data
            .par_chunks(k)
            .map(|p| self.labels[most_probable(p)])
            .collect();
        LabelMap {
            width: self.width,
            height: self.height,
            ids,
        }
    }
}

/// Per-label colour likelihoods over chromaticity and coarse brightness.
///
/// Baked lighting scales a texel's colour up and down from frame to frame;
/// its chromaticity (r, g over r + g + b) barely moves, so the models bin
/// finely in chromaticity and coarsely in brightness. Histograms carry a
/// count of one per bin, so no colour is impossible for any label.
#[derive(Debug, Clone, PartialEq)]
pub struct Appearance {
    labels: Vec<u8>,
    /// `log p(bin | label)`, label-major.
    loglik: Vec<f32>,
}

const CHROMA_BINS: usize = 24;
const LUMA_BINS: usize = 4;
const APP_BINS: usize = CHROMA_BINS * CHROMA_BINS * LUMA_BINS;

fn bin(px: [u8; 4]) -> usize {
    let [r, g, b] = [px[0], px[1], px[2]].map(|v| f32::from(v) + 1.0);
    let sum = r + g + b;
    let q = |v: f32, n: usize| ((v * n as f32) as usize).min(n - 1);
    let l = q(sum / (3.0 * 256.0), LUMA_BINS);
    (q(r / sum, CHROMA_BINS) * CHROMA_BINS + q(g / sum, CHROMA_BINS)) * LUMA_BINS + l
}

impl Appearance {
    /// Learns the models from labelled top layers (texels with data only),
    /// pooled: every keyframe the artist painted adds its lighting.
    #[must_use]
    pub fn learn(examples: &[(&RgbaImage, &LabelMap)], set: &[u8]) -> Self {
        let mut counts = vec![1.0f32; set.len() * APP_BINS];
        for (top, labels) in examples {
            for (px, &id) in top.pixels().zip(&labels.ids) {
                if px.0[3] == 0 {
                    continue;
                }
                if let Some(k) = set.iter().position(|&l| l == id) {
                    counts[k * APP_BINS + bin(px.0)] += 1.0;
                }
            }
        }
        let loglik = counts
            .chunks(APP_BINS)
            .flat_map(|c| {
                let total: f32 = c.iter().sum();
                c.iter().map(move |v| (v / total).ln())
            })
            .collect();
        Self {
            labels: set.to_vec(),
            loglik,
        }
    }

    /// `log p(colour | label k)`.
    #[inline]
    #[must_use]
    pub fn get(&self, k: usize, px: [u8; 4]) -> f32 {
        self.loglik[k * APP_BINS + bin(px)]
    }
}

/// What one frame's propagation produced.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameResult {
    /// The labels.
    pub labels: LabelMap,
    /// Mean over chart texels of the winning label's probability.
    pub confidence: f32,
    /// Share of chart texels in the uncertain band.
    pub band_share: f32,
}

struct Keyframe {
    gray: (Gray, Vec<bool>),
    probs: Probs,
}

/// Propagates keyframe labels through a sequence of `frames` frames and
/// returns the labels of the frames in `range`, in order.
///
/// `top(f)` gives frame f's top layer (RGBA8, alpha 0 = no data);
/// `covered[i]` says whether texel i lies in a UV chart (outside, labels
/// stay 0); `seams` pairs texels that are neighbours across chart seams.
/// Frames before the first keyframe are propagated backwards from it;
/// frames between two keyframes blend the forward and backward passes by
/// distance. Only the frames that `range` needs are loaded: to re-run
/// "from frame N on", make N a keyframe and pass `N..frames`.
///
/// `on_frame(f, result)` runs once for every frame in `range` as soon as
/// its result is final (keyframes first, then in processing order, which
/// is not always ascending); `cancel` is checked before every frame.
#[allow(clippy::too_many_arguments, reason = "the inputs of a sequence job")]
pub fn propagate(
    frames: usize,
    range: Range<usize>,
    top: &(dyn Fn(usize) -> Result<RgbaImage, String> + Sync),
    covered: &[bool],
    seams: &[(u32, u32)],
    keyframes: &BTreeMap<usize, LabelMap>,
    params: &PropagateParams,
    on_frame: &(dyn Fn(usize, &FrameResult) + Sync),
    cancel: &AtomicBool,
) -> Result<Vec<FrameResult>, PropagateError> {
    let Some((_, first)) = keyframes.iter().next() else {
        return Err(PropagateError::NoKeyframe);
    };
    let (w, h) = (first.width, first.height);
    let n = w as usize * h as usize;
    if covered.len() != n
        || keyframes
            .values()
            .any(|k| k.width != w || k.height != h || k.ids.len() != n)
    {
        return Err(PropagateError::Size(
            "keyframes and the chart mask must share one size".into(),
        ));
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
        return Err(PropagateError::Size(format!(
            "frame range {}..{} is not within 0..{frames}",
            range.start, range.end
        )));
    }
    let set = label_set(keyframes)?;
    let load = |f: usize| -> Result<RgbaImage, PropagateError> {
        let img = top(f).map_err(|message| PropagateError::Frame { frame: f, message })?;
        if img.width() != w || img.height() != h {
            return Err(PropagateError::Size(format!(
                "frame {f}'s top layer is {}x{}, labels are {w}x{h}",
                img.width(),
                img.height()
            )));
        }
        Ok(img)
    };
    let check = || {
        if cancel.load(Ordering::Relaxed) {
            Err(PropagateError::Cancelled)
        } else {
            Ok(())
        }
    };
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
        on_frame(f, &r);
        results[f - range.start] = Some(r);
    };
    for &kf in &keys {
        if range.contains(&kf) {
            emit(
                kf,
                FrameResult {
                    labels: keyframes[&kf].clone(),
                    confidence: 1.0,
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
            covered,
            seams,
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
        let key = make_key(&key_tops[&kf], &keyframes[&kf], &set, params.motion_levels);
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
        let nkey = make_key(&key_tops[&nk], &keyframes[&nk], &set, params.motion_levels);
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
                let active = active_set(&start, covered);
                let band = band_of(&blended, &active, covered, params);
                emit(
                    f,
                    cut(
                        &blended, &band, &active, start, &cur, covered, seams, params,
                    )?,
                );
            }
            state = back.next;
        }
    }
    // Frames before the first keyframe: backwards from it.
    let kf = keys[0];
    if range.start < kf {
        let key = make_key(&key_tops[&kf], &keyframes[&kf], &set, params.motion_levels);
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
            r.ok_or_else(|| PropagateError::Frame {
                frame: range.start + i,
                message: "not reached".into(),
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

fn make_key(top: &RgbaImage, labels: &LabelMap, set: &[u8], levels: u32) -> Keyframe {
    Keyframe {
        gray: luma(top, levels),
        probs: Probs::one_hot(labels, set),
    }
}

/// Luma of a top layer at 1/2^`levels` resolution, with its data mask: each
/// coarse texel averages the luma of the fine texels with data in its
/// block, and has data when at least half of them do.
fn luma(img: &RgbaImage, levels: u32) -> (Gray, Vec<bool>) {
    if levels == 0 {
        return gray_from_rgba(img);
    }
    let b = 1usize << levels;
    let (w, h) = (img.width() as usize, img.height() as usize);
    let (w2, h2) = (w.div_ceil(b), h.div_ceil(b));
    let raw = img.as_raw();
    let (data, valid): (Vec<f32>, Vec<bool>) = (0..w2 * h2)
        .into_par_iter()
        .map(|o| {
            let (x2, y2) = (o % w2, o / w2);
            let (mut sum, mut n, mut all) = (0.0f32, 0u32, 0u32);
            for y in y2 * b..((y2 + 1) * b).min(h) {
                for x in x2 * b..((x2 + 1) * b).min(w) {
                    let p = &raw[4 * (y * w + x)..4 * (y * w + x) + 4];
                    all += 1;
                    if p[3] > 0 {
                        sum += 0.2126 * f32::from(p[0])
                            + 0.7152 * f32::from(p[1])
                            + 0.0722 * f32::from(p[2]);
                        n += 1;
                    }
                }
            }
            if 2 * n >= all && n > 0 {
                (sum / (255.0 * n as f32), true)
            } else {
                (0.0, false)
            }
        })
        .unzip();
    (
        Gray {
            width: w2 as u32,
            height: h2 as u32,
            data,
        },
        valid,
    )
}

/// Motion from one frame to another, estimated at a coarser resolution
/// than the labels, with a per-texel trust.
struct Motion {
    flow: Flow,
    /// Label texels per flow texel.
    scale: usize,
}

impl Motion {
    /// Displacement (in label texels) and trust at label texel (x, y): the
    /// coarse flow at the texel's centre, nearest.
    fn at(&self, x: usize, y: usize) -> ([f32; 2], f32) {
        let (w, h) = (self.flow.width as usize, self.flow.height as usize);
        let i = (y / self.scale).min(h - 1) * w + (x / self.scale).min(w - 1);
        let s = self.scale as f32;
        let [dx, dy] = self.flow.uv[i];
        ([dx * s, dy * s], self.flow.confidence[i])
    }
}

/// Motion from `cur` to `prev` (both from [`luma`]) and how far to trust
/// it per texel: the share of the windowed squared difference between the
/// frames that the flow removes (0 where it explains nothing more than
/// standing still, which in UV space is the expected motion), 0 where
/// either frame has no data.
fn motion(
    cur: &(Gray, Vec<bool>),
    prev: &(Gray, Vec<bool>),
    params: &PropagateParams,
) -> Result<Motion, PropagateError> {
    let (cg, cv) = cur;
    let (pg, pv) = prev;
    let mut flow = dis_flow(cg, cv, pg, pv, &params.flow)?;
    let warped = warp(pg, &flow)?;
    let w = cg.width as usize;
    let h = cg.height as usize;
    let sq = |other: &[f32]| -> Vec<f32> {
        cg.data
            .par_iter()
            .zip(other)
            .zip(cv.par_iter().zip(pv))
            .map(|((a, b), (&va, &vb))| if va && vb { (a - b) * (a - b) } else { 0.0 })
            .collect()
    };
    let r = params.motion_window;
    let still = box_sum(&sq(&pg.data), w, h, r);
    let moved = box_sum(&sq(&warped.data), w, h, r);
    // Noise floor: two code values of difference per texel of the window.
    let eps = ((2 * r + 1) * (2 * r + 1)) as f32 * (2.0f32 / 255.0).powi(2);
    let scale = 1usize << params.motion_levels;
    let max_step = MAX_STEP / scale as f32;
    flow.confidence
        .par_iter_mut()
        .zip(&flow.uv)
        .enumerate()
        .for_each(|(i, (c, d))| {
            let gain = (still[i] - moved[i]) / (still[i] + eps);
            *c = if cv[i] && *c > 0.0 && d[0].hypot(d[1]) <= max_step {
                gain.clamp(0.0, 1.0)
            } else {
                0.0
            };
        });
    Ok(Motion { flow, scale })
}

/// Windowed sum of radius `r` (running sums, separable, clamped at the
/// borders).
fn box_sum(src: &[f32], w: usize, h: usize, r: usize) -> Vec<f32> {
    let mut tmp = vec![0.0f32; w * h];
    tmp.par_chunks_mut(w).enumerate().for_each(|(y, row)| {
        let s = &src[y * w..(y + 1) * w];
        let mut acc: f32 = s[..=r.min(w - 1)].iter().sum();
        for x in 0..w {
            row[x] = acc;
            if x + r + 1 < w {
                acc += s[x + r + 1];
            }
            if x >= r {
                acc -= s[x - r];
            }
        }
    });
    let mut out = vec![0.0f32; w * h];
    out.par_chunks_mut(w).enumerate().for_each(|(y, row)| {
        for yy in y.saturating_sub(r)..=(y + r).min(h - 1) {
            for (o, v) in row.iter_mut().zip(&tmp[yy * w..(yy + 1) * w]) {
                *o += v;
            }
        }
    });
    out
}

/// What tracking carries from one frame to the next.
struct State {
    /// Soft probabilities.
    carry: Probs,
    /// The frame's luma and data mask at the motion resolution.
    gray: (Gray, Vec<bool>),
    /// The frame's labels (the most probable label of `carry`).
    labels: LabelMap,
}

impl State {
    fn start(key: &Keyframe, labels: &LabelMap) -> Self {
        Self {
            carry: key.probs.clone(),
            gray: key.gray.clone(),
            labels: labels.clone(),
        }
    }
}

/// What one frame's tracking produced.
struct Tracked {
    /// The soft posterior (prior fused with the colour models), kept only
    /// when asked for (a blend between two keyframes needs it).
    post: Option<Sparse>,
    /// The cut labels.
    result: FrameResult,
    /// What the next frame starts from.
    next: State,
}

/// Probabilities stored as a label map plus the soft values of the texels
/// near boundaries (everywhere else: the label, with the floor).
struct Sparse {
    labels: Vec<u8>,
    map: LabelMap,
    texels: Vec<u32>,
    values: Vec<f32>,
}

impl Sparse {
    fn of(p: &Probs, active: &[u32]) -> Self {
        let k = p.labels.len();
        Self {
            labels: p.labels.clone(),
            map: p.argmax(),
            texels: active.to_vec(),
            values: active
                .iter()
                .flat_map(|&i| p.data[i as usize * k..(i as usize + 1) * k].iter().copied())
                .collect(),
        }
    }

    fn dense(&self, floor: f32) -> Probs {
        let k = self.labels.len();
        let mut p = Probs::one_hot(&self.map, &self.labels);
        let f = floor / k as f32;
        for v in &mut p.data {
            *v = (1.0 - floor) * *v + f;
        }
        for (v, &i) in self.values.chunks(k).zip(&self.texels) {
            let i = i as usize;
            p.data[i * k..(i + 1) * k].copy_from_slice(v);
        }
        p
    }
}

/// Largest displacement (label texels per frame) the temporal motion may carry;
/// longer vectors are not trusted. The texture of a tracked mesh slides
/// slowly over it, so real motion in UV space is a fraction of this.
const MAX_STEP: f32 = 2.0;
/// Texels further than this from every label boundary are settled: their
/// neighbourhood holds a single label, so carrying, diffusing and cutting
/// cannot change them, and [`step`] skips them.
const REACH: usize = MAX_STEP as usize + 2;

/// Chart texels within [`REACH`] texels (Chebyshev) of a label boundary,
/// in ascending order.
fn active_set(labels: &LabelMap, covered: &[bool]) -> Vec<u32> {
    let (w, h) = (labels.width as usize, labels.height as usize);
    let ids = &labels.ids;
    let edges: Vec<usize> = (0..h)
        .into_par_iter()
        .flat_map_iter(|y| {
            (0..w).filter_map(move |x| {
                let i = y * w + x;
                let l = ids[i];
                // Chart outlines are no boundaries: nothing moves across them.
                let other = |j: usize| covered[j] && ids[j] != l;
                let edge = covered[i]
                    && ((x > 0 && other(i - 1))
                        || (x + 1 < w && other(i + 1))
                        || (y > 0 && other(i - w))
                        || (y + 1 < h && other(i + w)));
                edge.then_some(i)
            })
        })
        .collect();
    let mut mark = vec![false; w * h];
    let mut out = Vec::new();
    for i in edges {
        let (x, y) = (i % w, i / w);
        for yy in y.saturating_sub(REACH)..=(y + REACH).min(h - 1) {
            for xx in x.saturating_sub(REACH)..=(x + REACH).min(w - 1) {
                let j = yy * w + xx;
                if covered[j] && !mark[j] {
                    mark[j] = true;
                    out.push(j as u32);
                }
            }
        }
    }
    out.sort_unstable();
    out
}

/// Bilinear sample of `p` at (x, y), reading chart texels only; `None`
/// when all four taps miss the charts.
fn sample_probs(p: &Probs, covered: &[bool], x: f32, y: f32, out: &mut [f32]) -> bool {
    let (w, h) = (p.width as usize, p.height as usize);
    let k = p.labels.len();
    let fx = x.clamp(0.0, (w - 1) as f32);
    let fy = y.clamp(0.0, (h - 1) as f32);
    let (x0, y0) = (fx.floor() as usize, fy.floor() as usize);
    let (x1, y1) = ((x0 + 1).min(w - 1), (y0 + 1).min(h - 1));
    let (tx, ty) = (fx - x0 as f32, fy - y0 as f32);
    let taps = [
        (y0 * w + x0, (1.0 - tx) * (1.0 - ty)),
        (y0 * w + x1, tx * (1.0 - ty)),
        (y1 * w + x0, (1.0 - tx) * ty),
        (y1 * w + x1, tx * ty),
    ];
    let total: f32 = taps.iter().filter(|t| covered[t.0]).map(|t| t.1).sum();
    if total < 1e-3 {
        return false;
    }
    out.fill(0.0);
    for (j, wt) in taps {
        if covered[j] {
            for (o, v) in out.iter_mut().zip(&p.data[j * k..(j + 1) * k]) {
                *o += v * wt / total;
            }
        }
    }
    true
}

/// `f(texel, values)` for every texel of `texels`, in parallel: the values
/// of texel `texels[n]` are `out[n * k..(n + 1) * k]`.
fn compute(texels: &[u32], k: usize, f: impl Fn(usize, &mut [f32]) + Sync) -> Vec<f32> {
    let mut vals = vec![0.0f32; texels.len() * k];
    vals.par_chunks_mut(k)
        .zip(texels.par_iter())
        .for_each(|(v, &i)| f(i as usize, v));
    vals
}

/// Writes values from [`compute`] back into `dst`.
fn scatter(dst: &mut Probs, texels: &[u32], vals: &[f32]) {
    let k = dst.labels.len();
    for (v, &i) in vals.chunks(k).zip(texels) {
        let i = i as usize;
        dst.data[i * k..(i + 1) * k].copy_from_slice(v);
    }
}

/// One frame: carry the previous frame's state to `cur`, fuse with the
/// colour models in the uncertain band, cut.
///
/// Only texels near a label boundary of the previous frame can change; the
/// rest keep their probabilities, so the work follows the boundaries'
/// length rather than the texture's area (apart from the motion, which is
/// estimated at a coarser resolution).
#[allow(clippy::too_many_arguments, reason = "one step of a sequence job")]
fn step(
    prev: State,
    cur_top: &RgbaImage,
    key: &Keyframe,
    since_key: usize,
    covered: &[bool],
    seams: &[(u32, u32)],
    appearance: &Appearance,
    params: &PropagateParams,
    keep_post: bool,
) -> Result<Tracked, PropagateError> {
    let State {
        carry: mut p,
        gray: prev_gray,
        labels: prev_labels,
    } = prev;
    let (w, h) = (p.width as usize, p.height as usize);
    let k = p.labels.len();
    let cur = luma(cur_top, params.motion_levels);
    let flow = motion(&cur, &prev_gray, params)?;
    let use_anchor = params.anchor > 0.0
        && params.anchor_every > 0
        && since_key.is_multiple_of(params.anchor_every);
    let anchor = if use_anchor {
        Some(motion(&cur, &key.gray, params)?)
    } else {
        None
    };
    let active = active_set(&prev_labels, covered);
    // 1. Motion: per texel, moved by the flow (weight: its confidence) or
    //    stayed.
    let vals = compute(&active, k, |i, out| {
        let own = &p.data[i * k..(i + 1) * k];
        let ([dx, dy], c) = flow.at(i % w, i / w);
        let (x, y) = ((i % w) as f32 + dx, (i / w) as f32 + dy);
        if c > 0.0 && sample_probs(&p, covered, x, y, out) {
            for (o, s) in out.iter_mut().zip(own) {
                *o = c * *o + (1.0 - c) * s;
            }
        } else {
            out.copy_from_slice(own);
        }
    });
    scatter(&mut p, &active, &vals);
    // 2. Diffusion over the chart, the keyframe anchor, the floor.
    let floor = params.floor / k as f32;
    let prior = compute(&active, k, |i, out| {
        let (x, y) = (i % w, i / w);
        let mut mean = [0.0f32; 32];
        let mut n = 0.0f32;
        for yy in y.saturating_sub(1)..=(y + 1).min(h - 1) {
            for xx in x.saturating_sub(1)..=(x + 1).min(w - 1) {
                let j = yy * w + xx;
                if covered[j] {
                    for (m, v) in mean.iter_mut().zip(&p.data[j * k..(j + 1) * k]) {
                        *m += v;
                    }
                    n += 1.0;
                }
            }
        }
        let d = params.diffusion;
        for ((o, v), m) in out.iter_mut().zip(&p.data[i * k..(i + 1) * k]).zip(&mean) {
            *o = (1.0 - d) * v + d * m / n.max(1.0);
        }
        if let Some(af) = &anchor {
            let ([dx, dy], c) = af.at(x, y);
            let own = &key.probs.data[i * k..(i + 1) * k];
            let mut t = [0.0f32; 32];
            let t = &mut t[..k];
            if !(c > 0.0 && sample_probs(&key.probs, covered, x as f32 + dx, y as f32 + dy, t)) {
                t.copy_from_slice(own);
            }
            let a = params.anchor;
            for ((o, t), s) in out.iter_mut().zip(t.iter()).zip(own) {
                *o = (1.0 - a) * *o + a * (c * t + (1.0 - c) * s);
            }
        }
        let sum: f32 = out.iter().sum();
        for v in out.iter_mut() {
            *v = (1.0 - params.floor) * (*v / sum.max(1e-12)) + floor;
        }
    });
    scatter(&mut p, &active, &prior);
    // 3. The colour models speak only in the band where the prior is
    //    unsure: elsewhere the motion has settled the label, and shading or
    //    a highlight must not flip it.
    let band = band_of(&p, &active, covered, params);
    let raw = cur_top.as_raw();
    let band_list: Vec<u32> = active
        .iter()
        .copied()
        .filter(|&i| band[i as usize])
        .collect();
    let post = compute(&band_list, k, |i, q| {
        let prior = &p.data[i * k..(i + 1) * k];
        let px = [raw[4 * i], raw[4 * i + 1], raw[4 * i + 2], raw[4 * i + 3]];
        if px[3] == 0 {
            q.copy_from_slice(prior);
            return;
        }
        let mut best = f32::NEG_INFINITY;
        for (c, (q, v)) in q.iter_mut().zip(prior).enumerate() {
            *q = v.ln() + params.appearance * appearance.get(c, px);
            best = best.max(*q);
        }
        let mut sum = 0.0;
        for q in q.iter_mut() {
            *q = (*q - best).exp();
            sum += *q;
        }
        for q in q.iter_mut() {
            *q /= sum;
        }
    });
    scatter(&mut p, &band_list, &post);
    // 4. The cut, started from the previous labels with the texels that
    //    could change at their most probable label.
    let mut start = prev_labels;
    for &i in &active {
        let i = i as usize;
        start.ids[i] = p.labels[most_probable(&p.data[i * k..(i + 1) * k])];
    }
    let result = cut(&p, &band, &active, start, cur_top, covered, seams, params)?;
    let kept = keep_post.then(|| Sparse::of(&p, &active));
    // 5. What the next frame starts from: the soft posterior with a share
    //    of the cut's labels.
    let hcut = params.carry_cut;
    let ids = &result.labels.ids;
    let vals = compute(&active, k, |i, out| {
        for (c, (o, v)) in out.iter_mut().zip(&p.data[i * k..(i + 1) * k]).enumerate() {
            let hard = if p.labels[c] == ids[i] { hcut } else { 0.0 };
            *o = (1.0 - hcut) * v + hard;
        }
    });
    scatter(&mut p, &active, &vals);
    let labels = result.labels.clone();
    Ok(Tracked {
        post: kept,
        result,
        next: State {
            carry: p,
            gray: cur,
            labels,
        },
    })
}

/// Index of the largest value (the first on ties).
fn most_probable(p: &[f32]) -> usize {
    let mut best = 0;
    for c in 1..p.len() {
        if p[c] > p[best] {
            best = c;
        }
    }
    best
}

/// Texels of `active` whose most probable label is below `params.band`,
/// dilated by `params.band_dilate` texels within the charts.
fn band_of(p: &Probs, active: &[u32], covered: &[bool], params: &PropagateParams) -> Vec<bool> {
    let (w, h) = (p.width as usize, p.height as usize);
    let k = p.labels.len();
    let mut band = vec![false; w * h];
    let mut front: Vec<usize> = active
        .iter()
        .map(|&i| i as usize)
        .filter(|&i| {
            p.data[i * k..(i + 1) * k]
                .iter()
                .copied()
                .fold(0.0f32, f32::max)
                < params.band
        })
        .collect();
    for &i in &front {
        band[i] = true;
    }
    for _ in 0..params.band_dilate {
        let mut next = Vec::new();
        for &i in &front {
            let (x, y) = (i % w, i / w);
            let mut visit = |j: usize| {
                if covered[j] && !band[j] {
                    band[j] = true;
                    next.push(j);
                }
            };
            if x > 0 {
                visit(i - 1);
            }
            if x + 1 < w {
                visit(i + 1);
            }
            if y > 0 {
                visit(i - w);
            }
            if y + 1 < h {
                visit(i + w);
            }
        }
        front = next;
    }
    band
}

/// Cuts soft probabilities into labels in `band`, starting from `start`
/// (whose labels stand outside the band).
///
/// The confidence reported is the mean over chart texels of the most
/// probable label's probability, where texels outside `active` (settled,
/// far from every boundary) count as certain.
#[allow(clippy::too_many_arguments, reason = "the parts of one cut")]
fn cut(
    post: &Probs,
    band: &[bool],
    active: &[u32],
    start: LabelMap,
    cur_top: &RgbaImage,
    covered: &[bool],
    seams: &[(u32, u32)],
    params: &PropagateParams,
) -> Result<FrameResult, PropagateError> {
    let (w, h) = (post.width as usize, post.height as usize);
    let k = post.labels.len();
    let raw = cur_top.as_raw();
    let rgb = |i: usize| {
        [
            f32::from(raw[4 * i]) / 255.0,
            f32::from(raw[4 * i + 1]) / 255.0,
            f32::from(raw[4 * i + 2]) / 255.0,
        ]
    };
    let mut costs = vec![0.0f32; w * h * k];
    for &i in active {
        let i = i as usize;
        if band[i] {
            for (cost, p) in costs[i * k..(i + 1) * k]
                .iter_mut()
                .zip(&post.data[i * k..(i + 1) * k])
            {
                *cost = -p.max(1e-6).ln();
            }
        }
    }
    // Edges with a band texel at either end; the band lies within the
    // active texels and their band_dilate ring.
    let mut right = vec![0.0f32; w * h];
    let mut down = vec![0.0f32; w * h];
    let weight =
        |a: usize, b: usize| contrast_weight(rgb(a), rgb(b), params.smooth, params.smooth_sigma);
    let reach = params.band_dilate + 1;
    for &i in active {
        let (x, y) = (i as usize % w, i as usize / w);
        for yy in y.saturating_sub(reach)..=(y + reach).min(h - 1) {
            for xx in x.saturating_sub(reach)..=(x + reach).min(w - 1) {
                let j = yy * w + xx;
                if xx + 1 < w && right[j] == 0.0 && (band[j] || band[j + 1]) {
                    right[j] = weight(j, j + 1).max(f32::MIN_POSITIVE);
                }
                if yy + 1 < h && down[j] == 0.0 && (band[j] || band[j + w]) {
                    down[j] = weight(j, j + w).max(f32::MIN_POSITIVE);
                }
            }
        }
    }
    let extra: Vec<(u32, u32, f32)> = seams
        .iter()
        .filter(|(a, b)| band[*a as usize] || band[*b as usize])
        .map(|&(a, b)| (a, b, params.smooth))
        .collect();
    let problem = GridProblem {
        width: post.width,
        height: post.height,
        labels: &post.labels,
        costs: &costs,
        mask: band,
        right: &right,
        down: &down,
        extra_edges: &extra,
    };
    let (ids, _) = alpha_expansion(&problem, &start.ids, &params.expansion)?;
    let chart = covered.iter().filter(|&&c| c).count().max(1) as f32;
    let doubt: f32 = active
        .iter()
        .map(|&i| {
            let i = i as usize;
            1.0 - post.data[i * k..(i + 1) * k]
                .iter()
                .copied()
                .fold(0.0f32, f32::max)
        })
        .sum();
    let band_share = band.iter().filter(|&&b| b).count() as f32 / chart;
    Ok(FrameResult {
        labels: LabelMap {
            width: post.width,
            height: post.height,
            ids,
        },
        confidence: (1.0 - doubt / chart).clamp(0.0, 1.0),
        band_share,
    })
}

/// Nearest-neighbour warp of a label map by a flow: the hard-warp baseline.
#[must_use]
pub fn hard_warp(labels: &LabelMap, flow: &Flow) -> LabelMap {
    let (w, h) = (labels.width as usize, labels.height as usize);
    let ids = (0..w * h)
        .map(|i| {
            let [dx, dy] = flow.uv[i];
            let x = ((i % w) as f32 + dx).round().clamp(0.0, (w - 1) as f32) as usize;
            let y = ((i / w) as f32 + dy).round().clamp(0.0, (h - 1) as f32) as usize;
            labels.ids[y * w + x]
        })
        .collect();
    LabelMap {
        width: labels.width,
        height: labels.height,
        ids,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn one_hot_round_trips_through_argmax() {
        let mut m = LabelMap::new(4, 2);
        m.ids = vec![0, 1, 1, 3, 3, 0, 1, 3];
        let p = Probs::one_hot(&m, &[0, 1, 3]);
        assert_eq!(p.argmax(), m);
        assert!(
            p.data
                .chunks(3)
                .all(|c| (c.iter().sum::<f32>() - 1.0).abs() < 1e-6)
        );
    }

    #[test]
    fn box_sum_matches_a_direct_sum() {
        let (w, h, r) = (7, 5, 2);
        let src: Vec<f32> = (0..w * h).map(|i| ((i * 37) % 11) as f32).collect();
        let fast = box_sum(&src, w, h, r);
        for y in 0..h {
            for x in 0..w {
                let mut want = 0.0;
                for yy in y.saturating_sub(r)..=(y + r).min(h - 1) {
                    for xx in x.saturating_sub(r)..=(x + r).min(w - 1) {
                        want += src[yy * w + xx];
                    }
                }
                assert!((fast[y * w + x] - want).abs() < 1e-4, "({x}, {y})");
            }
        }
    }

    #[test]
    fn sampling_reads_chart_texels_only_and_hard_warp_moves() {
        let mut m = LabelMap::new(5, 1);
        m.ids = vec![0, 0, 1, 0, 0];
        let p = Probs::one_hot(&m, &[0, 1]);
        let mut out = [0.0; 2];
        assert!(sample_probs(&p, &[true; 5], 1.5, 0.0, &mut out));
        assert_eq!(out, [0.5, 0.5]);
        // Texel 1 outside the charts: only texel 2 is read.
        let covered = [true, false, true, true, true];
        assert!(sample_probs(&p, &covered, 1.5, 0.0, &mut out));
        assert_eq!(out, [0.0, 1.0]);
        assert!(!sample_probs(&p, &[false; 5], 1.0, 0.0, &mut out));
        let shift = Flow {
            width: 5,
            height: 1,
            uv: vec![[1.0, 0.0]; 5],
            confidence: vec![1.0; 5],
        };
        assert_eq!(hard_warp(&m, &shift).ids, vec![0, 1, 0, 0, 0]);
    }

    #[test]
    fn active_set_is_the_neighbourhood_of_boundaries() {
        let mut m = LabelMap::new(40, 3);
        for (i, v) in m.ids.iter_mut().enumerate() {
            *v = 1 + u8::from(i % 40 >= 20);
        }
        let active = active_set(&m, &[true; 120]);
        let xs: std::collections::BTreeSet<u32> = active.iter().map(|i| i % 40).collect();
        let want: std::collections::BTreeSet<u32> =
            ((19 - REACH as u32)..=(20 + REACH as u32)).collect();
        assert_eq!(xs, want);
        let sp = Sparse::of(&Probs::one_hot(&m, &[0, 1, 2]), &active);
        let d = sp.dense(0.0);
        assert_eq!(d, Probs::one_hot(&m, &[0, 1, 2]));
    }

    /// A `w`² texture of two materials split at column `edge(f)`, each with
    /// its own colour and fine texture, lit by a gain that changes per frame;
    /// the outer two-texel frame lies outside the charts.
    fn scene(w: u32, f: usize, edge: impl Fn(usize) -> f32) -> (RgbaImage, LabelMap) {
        let mut img = RgbaImage::new(w, w);
        let mut lab = LabelMap::new(w, w);
        let gain = 0.8 + 0.2 * (f as f32 * 0.7).sin();
        let e = edge(f);
        for y in 0..w {
            for x in 0..w {
                let i = (y * w + x) as usize;
                if x < 2 || y < 2 || x + 2 >= w || y + 2 >= w {
                    continue;
                }
                // The surface slides with the edge: texture moves with it.
                let u = x as f32 - (e - edge(0));
                let tex = 0.5 + 0.25 * (u * 0.9).sin() * (y as f32 * 0.7).cos();
                let right = x as f32 + 0.5 > e;
                let base = if right {
                    [0.2, 0.3, 0.8]
                } else {
                    [0.8, 0.5, 0.3]
                };
                let c = base.map(|b| ((b * tex * gain) * 255.0) as u8);
                img.put_pixel(x, y, image::Rgba([c[0], c[1], c[2], 1]));
                lab.ids[i] = if right { 2 } else { 1 };
            }
        }
        (img, lab)
    }

    fn run(
        frames: usize,
        range: Range<usize>,
        keys: &[usize],
        edge: &(dyn Fn(usize) -> f32 + Sync),
    ) -> Result<Vec<FrameResult>, PropagateError> {
        let w = 48;
        let covered: Vec<bool> = scene(w, 0, edge).0.pixels().map(|p| p.0[3] > 0).collect();
        let keyframes: BTreeMap<usize, LabelMap> =
            keys.iter().map(|&k| (k, scene(w, k, edge).1)).collect();
        let calls = std::sync::Mutex::new(Vec::new());
        let out = propagate(
            frames,
            range.clone(),
            &|f| Ok(scene(w, f, edge).0),
            &covered,
            &[],
            &keyframes,
            &PropagateParams::preset(Preset::Fast),
            &|f, _| calls.lock().expect("lock").push(f),
            &AtomicBool::new(false),
        )?;
        let mut calls = calls.into_inner().expect("lock");
        calls.sort_unstable();
        assert_eq!(calls, range.collect::<Vec<_>>(), "one call per frame");
        Ok(out)
    }

    #[test]
    fn follows_a_moving_boundary_better_than_copying() {
        let edge = |f: usize| 20.0 + 0.4 * f as f32;
        let out = run(16, 0..16, &[0], &edge).expect("test input is valid");
        let (_, truth) = scene(48, 15, edge);
        let (_, key) = scene(48, 0, edge);
        let ours =
            crate::metrics::label_scores(&out[15].labels, &truth, 1).expect("test input is valid");
        let copy = crate::metrics::label_scores(&key, &truth, 1).expect("test input is valid");
        assert!(
            ours.miou > copy.miou + 0.02,
            "ours {} copy {}",
            ours.miou,
            copy.miou
        );
        assert!(ours.miou > 0.95, "ours {}", ours.miou);
        for r in &out {
            assert!(r.labels.ids.iter().all(|&l| l <= 2), "no invented label");
            assert!((0.0..=1.0).contains(&r.confidence));
        }
    }

    #[test]
    fn ranges_keyframes_and_errors() {
        let edge = |f: usize| 20.0 + 0.3 * f as f32;
        let full = run(10, 0..10, &[3, 8], &edge).expect("test input is valid");
        // Keyframes come back as painted.
        assert_eq!(full[3].labels, scene(48, 3, edge).1);
        assert_eq!(full[8].labels, scene(48, 8, edge).1);
        // "From frame 8 on" gives the same frames as the full run.
        let tail = run(10, 8..10, &[3, 8], &edge).expect("test input is valid");
        assert_eq!(tail.len(), 2);
        assert_eq!(tail[1].labels, full[9].labels);
        assert!(matches!(
            run(10, 0..10, &[12], &edge),
            Err(PropagateError::KeyframeOutOfRange { frame: 12, .. })
        ));
        assert!(matches!(
            run(10, 0..10, &[], &edge),
            Err(PropagateError::NoKeyframe)
        ));
        assert!(matches!(
            run(10, 4..11, &[0], &edge),
            Err(PropagateError::Size(_))
        ));
    }

    #[test]
    fn cancel_stops() {
        let (img, lab) = scene(16, 0, |_| 8.0);
        let covered: Vec<bool> = img.pixels().map(|p| p.0[3] > 0).collect();
        let r = propagate(
            5,
            0..5,
            &|_| Ok(img.clone()),
            &covered,
            &[],
            &BTreeMap::from([(0, lab)]),
            &PropagateParams::default(),
            &|_, _| {},
            &AtomicBool::new(true),
        );
        assert!(matches!(r, Err(PropagateError::Cancelled)));
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(24))]

        /// On any images (noise, constant, black, saturated) and any key
        /// labels, one step keeps every texel's probabilities in [0, 1]
        /// summing to one, and never produces a label no keyframe has.
        #[test]
        fn step_keeps_probabilities_and_labels(
            seed in any::<u64>(),
            kind in 0u8..4,
            ids in proptest::collection::vec(prop_oneof![Just(0u8), Just(1u8), Just(4u8), Just(9u8)], 24 * 24),
        ) {
            let w = 24u32;
            let mut rng = seed;
            let mut next = move || {
                rng = rng.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                (rng >> 33) as u8
            };
            let mut img = |alpha_holes: bool| {
                RgbaImage::from_fn(w, w, |_, _| {
                    let v = match kind { 0 => next(), 1 => 128, 2 => 0, _ => 255 };
                    let a = if alpha_holes && next() < 20 { 0 } else { 1 };
                    image::Rgba([v, next() / 2 + v / 2, v, a])
                })
            };
            let (a, b) = (img(false), img(true));
            let labels = LabelMap { width: w, height: w, ids };
            let covered: Vec<bool> = (0..(w * w) as usize).map(|i| i % 7 != 3).collect();
            let set = label_set(&BTreeMap::from([(0, labels.clone())])).expect("test input is valid");
            let params = PropagateParams::preset(Preset::Fast);
            let key = make_key(&a, &labels, &set, params.motion_levels);
            let app = Appearance::learn(&[(&a, &labels)], &set);
            let t = step(State::start(&key, &labels), &b, &key, 4, &covered, &[], &app, &params, true).expect("test input is valid");
            let k = set.len();
            for p in [&t.next.carry, &t.post.as_ref().expect("kept").dense(params.floor)] {
                for q in p.data.chunks(k) {
                    prop_assert!(q.iter().all(|v| (0.0..=1.0 + 1e-5).contains(v)));
                    prop_assert!((q.iter().sum::<f32>() - 1.0).abs() < 1e-4);
                }
            }
            prop_assert!(t.result.labels.ids.iter().all(|l| set.contains(l)));
            prop_assert!(t.result.confidence.is_finite());
        }
    }
}
