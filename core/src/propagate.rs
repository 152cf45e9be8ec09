//! Label propagation through a sequence by probabilistic motion diffusion
//! (after Wang & Collomosse, IEEE TMM 2012): per frame, soft per-material
//! probabilities are carried from the previous frame by dense motion,
//! spread where the motion is unsure, anchored to the keyframe, fused with
//! per-material colour models near boundaries, and cut into labels by a
//! multi-label graph cut restricted to the uncertain band.
//!
//! Probabilities are carried forward soft; only the output of each frame is
//! hard. Everything happens in UV space on the top texture layers, whose
//! chart layout never changes: texels outside the charts stay label 0.

use std::collections::BTreeMap;
use std::sync::atomic::{AtomicBool, Ordering};

use image::RgbaImage;
use rayon::prelude::*;
use thiserror::Error;

use crate::flow::{
    Flow, FlowError, FlowParams, Gray, Preset, flow_with_confidence, gray_from_rgba,
};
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
    /// Texels whose motion confidence is below this get the wide spread.
    pub confident: f32,
    /// Box radius (texels) of the spread where motion is unsure.
    pub spread_unsure: u32,
    /// Weight of the prior warped straight from the keyframe (the anchor
    /// that keeps drift from accumulating), scaled by that flow's confidence.
    pub anchor: f32,
    /// Estimate the keyframe anchor every this many frames (0 = never);
    /// in between, the last anchor flow is reused through the temporal chain.
    pub anchor_every: usize,
    /// Texels whose top prior is below this are uncertain (the band).
    pub band: f32,
    /// Band dilation in texels.
    pub band_dilate: usize,
    /// Weight of the colour models' log-likelihood in the band.
    pub appearance: f32,
    /// Smoothness strength λ of the contrast-sensitive Potts term.
    pub smooth: f32,
    /// Colour scale σ of the contrast-sensitive term (RGB in [0, 1]).
    pub smooth_sigma: f32,
    /// Alpha-expansion settings.
    pub expansion: ExpansionParams,
}

impl PropagateParams {
    /// A preset trading time for accuracy.
    #[must_use]
    pub fn preset(p: Preset) -> Self {
        let base = Self {
            flow: FlowParams::preset(p),
            floor: 0.01,
            confident: 0.5,
            spread_unsure: 2,
            anchor: 0.5,
            anchor_every: 1,
            band: 0.95,
            band_dilate: 1,
            appearance: 0.5,
            smooth: 1.5,
            smooth_sigma: 0.1,
            expansion: ExpansionParams::default(),
        };
        match p {
            Preset::UltraFast | Preset::Fast => Self {
                anchor_every: 4,
                expansion: ExpansionParams {
                    max_cycles: 1,
                    ..ExpansionParams::default()
                },
                ..base
            },
            Preset::Medium => Self {
                anchor_every: 2,
                ..base
            },
            Preset::Accurate => Self {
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
            .chunks(k)
            .map(|p| {
                let mut best = 0;
                for c in 1..k {
                    if p[c] > p[best] {
                        best = c;
                    }
                }
                self.labels[best]
            })
            .collect();
        LabelMap {
            width: self.width,
            height: self.height,
            ids,
        }
    }
}

/// Per-label colour likelihoods: smoothed histograms over 16³ RGB bins.
#[derive(Debug, Clone, PartialEq)]
pub struct Appearance {
    labels: Vec<u8>,
    /// `log p(bin | label)`, label-major.
    loglik: Vec<f32>,
}

const BINS: usize = 16;

fn bin(px: [u8; 4]) -> usize {
    let q = |v: u8| v as usize * BINS / 256;
    (q(px[0]) * BINS + q(px[1])) * BINS + q(px[2])
}

impl Appearance {
    /// Learns the models from a labelled top layer (texels with data only).
    #[must_use]
    pub fn learn(top: &RgbaImage, labels: &LabelMap, set: &[u8]) -> Self {
        let nb = BINS * BINS * BINS;
        let mut counts = vec![1.0f32; set.len() * nb];
        for (px, &id) in top.pixels().zip(&labels.ids) {
            if px.0[3] == 0 {
                continue;
            }
            if let Some(k) = set.iter().position(|&l| l == id) {
                counts[k * nb + bin(px.0)] += 1.0;
            }
        }
        let loglik = counts
            .chunks(nb)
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

    #[inline]
    fn get(&self, k: usize, px: [u8; 4]) -> f32 {
        self.loglik[k * BINS * BINS * BINS + bin(px)]
    }
}

/// Bilinear warp of probabilities: `out(p) = src(p + flow(p))`.
fn warp_probs(src: &Probs, flow: &Flow) -> Probs {
    let (w, h) = (src.width as usize, src.height as usize);
    let k = src.labels.len();
    let mut data = vec![0.0f32; src.data.len()];
    data.par_chunks_mut(w * k).enumerate().for_each(|(y, row)| {
        for x in 0..w {
            let i = y * w + x;
            let [dx, dy] = flow.uv[i];
            let fx = (x as f32 + dx).clamp(0.0, (w - 1) as f32);
            let fy = (y as f32 + dy).clamp(0.0, (h - 1) as f32);
            let (x0, y0) = (fx.floor() as usize, fy.floor() as usize);
            let (x1, y1) = ((x0 + 1).min(w - 1), (y0 + 1).min(h - 1));
            let (tx, ty) = (fx - x0 as f32, fy - y0 as f32);
            let taps = [
                (y0 * w + x0, (1.0 - tx) * (1.0 - ty)),
                (y0 * w + x1, tx * (1.0 - ty)),
                (y1 * w + x0, (1.0 - tx) * ty),
                (y1 * w + x1, tx * ty),
            ];
            let out = &mut row[x * k..(x + 1) * k];
            for (j, wt) in taps {
                for (o, v) in out.iter_mut().zip(&src.data[j * k..(j + 1) * k]) {
                    *o += v * wt;
                }
            }
        }
    });
    Probs {
        data,
        ..src.clone()
    }
}

/// Box mean of radius `r` of every channel (running sums, separable).
fn box_blur(p: &Probs, r: usize) -> Vec<f32> {
    let (w, h) = (p.width as usize, p.height as usize);
    let k = p.labels.len();
    let mut tmp = vec![0.0f32; p.data.len()];
    tmp.par_chunks_mut(w * k).enumerate().for_each(|(y, row)| {
        let src = &p.data[y * w * k..(y + 1) * w * k];
        for c in 0..k {
            let mut acc = 0.0f32;
            let mut n = 0.0f32;
            for x in 0..=r.min(w - 1) {
                acc += src[x * k + c];
                n += 1.0;
            }
            for x in 0..w {
                row[x * k + c] = acc / n;
                if x + r + 1 < w {
                    acc += src[(x + r + 1) * k + c];
                    n += 1.0;
                }
                if x >= r {
                    acc -= src[(x - r) * k + c];
                    n -= 1.0;
                }
            }
        }
    });
    let mut out = vec![0.0f32; p.data.len()];
    // Vertical pass, a column band per task.
    out.par_chunks_mut(w * k).enumerate().for_each(|(y, row)| {
        let (a, b) = (y.saturating_sub(r), (y + r).min(h - 1));
        let n = (b - a + 1) as f32;
        for yy in a..=b {
            let src = &tmp[yy * w * k..(yy + 1) * w * k];
            for (o, s) in row.iter_mut().zip(src) {
                *o += s;
            }
        }
        for o in row.iter_mut() {
            *o /= n;
        }
    });
    out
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
    gray: Gray,
    valid: Vec<bool>,
    probs: Probs,
}

/// Propagates keyframe labels through frames `0..frames`.
#[allow(
    clippy::needless_range_loop,
    reason = "frame indices address several per-frame tables"
)]
///
/// `top(f)` gives frame f's top layer (RGBA8, alpha 0 = no data);
/// `covered[i]` says whether texel i lies in a UV chart (outside, labels
/// stay 0); `seams` pairs texels that are neighbours across chart seams.
/// Frames before the first keyframe are propagated backwards from it;
/// frames between two keyframes blend the forward and backward passes by
/// distance. `progress(done, total)` runs after each frame.
#[allow(clippy::too_many_arguments, reason = "the inputs of a sequence job")]
pub fn propagate(
    frames: usize,
    top: &(dyn Fn(usize) -> Result<RgbaImage, String> + Sync),
    covered: &[bool],
    seams: &[(u32, u32)],
    keyframes: &BTreeMap<usize, LabelMap>,
    params: &PropagateParams,
    progress: &(dyn Fn(usize, usize) + Sync),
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
    // Colour models from every keyframe together.
    let mut key_tops = BTreeMap::new();
    for &f in keyframes.keys() {
        key_tops.insert(f, load(f)?);
    }
    let appearance = {
        let mut counts_img = Vec::new();
        for (f, k) in keyframes {
            counts_img.push((&key_tops[f], k));
        }
        // One model per keyframe set: learn on the first, which the artist painted.
        let (img, k) = counts_img[0];
        Appearance::learn(img, k, &set)
    };

    let mut results: Vec<Option<FrameResult>> = vec![None; frames];
    let mut done = 0usize;
    let keys: Vec<usize> = keyframes.keys().copied().collect();
    for (ki, &kf) in keys.iter().enumerate() {
        let key = make_key(&key_tops[&kf], &keyframes[&kf], &set);
        results[kf] = Some(FrameResult {
            labels: keyframes[&kf].clone(),
            confidence: 1.0,
            band_share: 0.0,
        });
        done += 1;
        progress(done, frames);
        let next = keys.get(ki + 1).copied();
        // Forward to the next keyframe (or the end); store soft results when a backward pass will blend with them.
        let end = next.unwrap_or(frames);
        let mut forward: Vec<Probs> = Vec::new();
        let mut state = (key.probs.clone(), key_tops[&kf].clone());
        for f in kf + 1..end {
            if cancel.load(Ordering::Relaxed) {
                return Err(PropagateError::Cancelled);
            }
            let cur = load(f)?;
            let post = step(&state.0, &state.1, &cur, &key, f - kf, covered, params)?;
            if next.is_some() {
                forward.push(post.clone());
            } else {
                results[f] = Some(finish(&post, &cur, covered, seams, &appearance, params)?);
                done += 1;
                progress(done, frames);
            }
            state = (post, cur);
        }
        if let Some(nk) = next {
            let nkey = make_key(&key_tops[&nk], &keyframes[&nk], &set);
            let mut state = (nkey.probs.clone(), key_tops[&nk].clone());
            for f in (kf + 1..nk).rev() {
                if cancel.load(Ordering::Relaxed) {
                    return Err(PropagateError::Cancelled);
                }
                let cur = load(f)?;
                let back = step(&state.0, &state.1, &cur, &nkey, nk - f, covered, params)?;
                // Nearer keyframe weighs more.
                let a = (nk - f) as f32 / (nk - kf) as f32;
                let fwd = &forward[f - kf - 1];
                let blended = Probs {
                    data: fwd
                        .data
                        .iter()
                        .zip(&back.data)
                        .map(|(x, y)| a * x + (1.0 - a) * y)
                        .collect(),
                    ..back.clone()
                };
                results[f] = Some(finish(&blended, &cur, covered, seams, &appearance, params)?);
                done += 1;
                progress(done, frames);
                state = (back, cur);
            }
        }
    }
    // Frames before the first keyframe: backwards from it.
    let kf = keys[0];
    if kf > 0 {
        let key = make_key(&key_tops[&kf], &keyframes[&kf], &set);
        let mut state = (key.probs.clone(), key_tops[&kf].clone());
        for f in (0..kf).rev() {
            if cancel.load(Ordering::Relaxed) {
                return Err(PropagateError::Cancelled);
            }
            let cur = load(f)?;
            let post = step(&state.0, &state.1, &cur, &key, kf - f, covered, params)?;
            results[f] = Some(finish(&post, &cur, covered, seams, &appearance, params)?);
            done += 1;
            progress(done, frames);
            state = (post, cur);
        }
    }
    results
        .into_iter()
        .enumerate()
        .map(|(f, r)| {
            r.ok_or_else(|| PropagateError::Frame {
                frame: f,
                message: "not reached".into(),
            })
        })
        .collect()
}

fn make_key(top: &RgbaImage, labels: &LabelMap, set: &[u8]) -> Keyframe {
    let (gray, valid) = gray_from_rgba(top);
    Keyframe {
        gray,
        valid,
        probs: Probs::one_hot(labels, set),
    }
}

/// One frame: carry `prev` probabilities to `cur` (soft, not yet cut).
fn step(
    prev: &Probs,
    prev_top: &RgbaImage,
    cur_top: &RgbaImage,
    key: &Keyframe,
    since_key: usize,
    covered: &[bool],
    params: &PropagateParams,
) -> Result<Probs, PropagateError> {
    let (cur_g, cur_v) = gray_from_rgba(cur_top);
    let (prev_g, prev_v) = gray_from_rgba(prev_top);
    let flow = flow_with_confidence(&cur_g, &cur_v, &prev_g, &prev_v, &params.flow)?;
    let mut prior = warp_probs(prev, &flow);
    let use_anchor = params.anchor > 0.0
        && params.anchor_every > 0
        && since_key.is_multiple_of(params.anchor_every);
    let anchor = if use_anchor {
        let f = flow_with_confidence(&cur_g, &cur_v, &key.gray, &key.valid, &params.flow)?;
        Some((warp_probs(&key.probs, &f), f.confidence))
    } else {
        None
    };
    let k = prior.labels.len();
    let spread = box_blur(&prior, params.spread_unsure as usize);
    let small = box_blur(&prior, 1);
    let floor = params.floor / k as f32;
    prior.data.par_chunks_mut(k).enumerate().for_each(|(i, p)| {
        if !covered[i] {
            p.fill(0.0);
            p[0] = 1.0;
            return;
        }
        // Where motion is unsure the prior spreads wider, and falls back
        // towards staying put: in UV space the expected motion is none.
        let c = flow.confidence[i];
        let src = if c >= params.confident {
            &small
        } else {
            &spread
        };
        let (moved, stay) = (&src[i * k..(i + 1) * k], &prev.data[i * k..(i + 1) * k]);
        for ((v, m), s) in p.iter_mut().zip(moved).zip(stay) {
            *v = c * m + (1.0 - c) * s;
        }
        if let Some((a, ac)) = &anchor {
            let wgt = params.anchor * ac[i];
            for (v, t) in p.iter_mut().zip(&a.data[i * k..(i + 1) * k]) {
                *v = (1.0 - wgt) * *v + wgt * t;
            }
        }
        let sum: f32 = p.iter().sum();
        for v in p.iter_mut() {
            *v = (1.0 - params.floor) * (*v / sum.max(1e-12)) + floor;
        }
    });
    Ok(prior)
}

/// Cuts soft probabilities into labels in the uncertain band.
fn finish(
    prior: &Probs,
    cur_top: &RgbaImage,
    covered: &[bool],
    seams: &[(u32, u32)],
    appearance: &Appearance,
    params: &PropagateParams,
) -> Result<FrameResult, PropagateError> {
    let (w, h) = (prior.width as usize, prior.height as usize);
    let k = prior.labels.len();
    let start = prior.argmax();
    let uncertain: Vec<bool> = prior
        .data
        .chunks(k)
        .zip(covered)
        .map(|(p, &c)| c && p.iter().copied().fold(0.0f32, f32::max) < params.band)
        .collect();
    let mut band = uncertain.clone();
    for _ in 0..params.band_dilate {
        let b = band.clone();
        for y in 0..h {
            for x in 0..w {
                let i = y * w + x;
                if covered[i]
                    && !b[i]
                    && ((x > 0 && b[i - 1])
                        || (x + 1 < w && b[i + 1])
                        || (y > 0 && b[i - w])
                        || (y + 1 < h && b[i + w]))
                {
                    band[i] = true;
                }
            }
        }
    }
    let raw = cur_top.as_raw();
    let rgb = |i: usize| {
        [
            raw[4 * i] as f32 / 255.0,
            raw[4 * i + 1] as f32 / 255.0,
            raw[4 * i + 2] as f32 / 255.0,
        ]
    };
    let mut costs = vec![0.0f32; w * h * k];
    costs.par_chunks_mut(k).enumerate().for_each(|(i, c)| {
        if !band[i] {
            return;
        }
        let px = [raw[4 * i], raw[4 * i + 1], raw[4 * i + 2], raw[4 * i + 3]];
        for (ch, cost) in c.iter_mut().enumerate() {
            let app = if px[3] != 0 {
                params.appearance * appearance.get(ch, px)
            } else {
                0.0
            };
            *cost = -prior.data[i * k + ch].max(1e-6).ln() - app;
        }
    });
    let mut right = vec![0.0f32; w * h];
    let mut down = vec![0.0f32; w * h];
    for i in 0..w * h {
        let (x, y) = (i % w, i / w);
        if x + 1 < w {
            right[i] = contrast_weight(rgb(i), rgb(i + 1), params.smooth, params.smooth_sigma);
        }
        if y + 1 < h {
            down[i] = contrast_weight(rgb(i), rgb(i + w), params.smooth, params.smooth_sigma);
        }
    }
    let extra: Vec<(u32, u32, f32)> = seams
        .iter()
        .filter(|(a, b)| band[*a as usize] && band[*b as usize])
        .map(|&(a, b)| (a, b, params.smooth))
        .collect();
    let problem = GridProblem {
        width: prior.width,
        height: prior.height,
        labels: &prior.labels,
        costs: &costs,
        mask: &band,
        right: &right,
        down: &down,
        extra_edges: &extra,
    };
    let (ids, _) = alpha_expansion(&problem, &start.ids, &params.expansion)?;
    let chart = covered.iter().filter(|&&c| c).count().max(1) as f32;
    let confidence = prior
        .data
        .chunks(k)
        .zip(covered)
        .filter(|(_, c)| **c)
        .map(|(p, _)| p.iter().copied().fold(0.0f32, f32::max))
        .sum::<f32>()
        / chart;
    let band_share = band.iter().filter(|&&b| b).count() as f32 / chart;
    Ok(FrameResult {
        labels: LabelMap {
            width: prior.width,
            height: prior.height,
            ids,
        },
        confidence,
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
    fn box_blur_preserves_sums_and_constants() {
        let mut m = LabelMap::new(7, 5);
        for (i, v) in m.ids.iter_mut().enumerate() {
            *v = (i % 3 == 0) as u8;
        }
        let p = Probs::one_hot(&m, &[0, 1]);
        let b = box_blur(&p, 2);
        assert!(b.chunks(2).all(|c| (c[0] + c[1] - 1.0).abs() < 1e-5
            && c.iter().all(|v| (0.0..=1.0 + 1e-6).contains(v))));
        let all = Probs::one_hot(&LabelMap::new(6, 6), &[0, 1]);
        assert!(
            box_blur(&all, 3)
                .chunks(2)
                .all(|c| (c[0] - 1.0).abs() < 1e-6 && c[1].abs() < 1e-6)
        );
    }

    #[test]
    fn warp_by_zero_flow_is_identity_and_shift_moves() {
        let mut m = LabelMap::new(5, 1);
        m.ids = vec![0, 0, 1, 0, 0];
        let p = Probs::one_hot(&m, &[0, 1]);
        let zero = Flow {
            width: 5,
            height: 1,
            uv: vec![[0.0, 0.0]; 5],
            confidence: vec![1.0; 5],
        };
        assert_eq!(warp_probs(&p, &zero), p);
        let shift = Flow {
            uv: vec![[1.0, 0.0]; 5],
            ..zero
        };
        assert_eq!(warp_probs(&p, &shift).argmax().ids, vec![0, 1, 0, 0, 0]);
        assert_eq!(hard_warp(&m, &shift).ids, vec![0, 1, 0, 0, 0]);
    }
}
