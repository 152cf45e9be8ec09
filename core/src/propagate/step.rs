//! One tracking step of [`super::propagate`]: carry the previous frame's
//! soft labels along the motion, diffuse and anchor them, fuse them with
//! the colour models where they are unsure, and cut. Only texels near a
//! label boundary (the active set) are touched, so a step costs in
//! proportion to the boundaries' length, not the texture's area.

use image::RgbaImage;
use rayon::prelude::*;

use super::model::{Appearance, Probs, most_probable};
use super::motion::{MAX_STEP, luma, motion};
use super::{FrameResult, KeyMotion, KeyTrack, Keyframe, PropagateError, PropagateParams};
use crate::flow::Gray;
use crate::graphcut::{GridProblem, alpha_expansion, contrast_weight};
use crate::labels::LabelMap;

/// What tracking carries from one frame to the next.
pub(super) struct State {
    /// Soft probabilities.
    pub(super) carry: Probs,
    /// The frame's luma and data mask at the motion resolution.
    pub(super) gray: (Gray, Vec<bool>),
    /// The frame's labels (the most probable label of `carry`).
    pub(super) labels: LabelMap,
    /// The latest motion straight to the keyframe: per mesh vertex, label
    /// texels (where the keyframe motion runs on a mesh).
    pub(super) key_motion: Option<KeyMotion>,
}

impl State {
    pub(super) fn start(key: &Keyframe, labels: &LabelMap) -> Self {
        Self {
            carry: key.probs.clone(),
            gray: key.gray.clone(),
            labels: labels.clone(),
            key_motion: None,
        }
    }
}

/// Motion from the current frame to the keyframe, per label texel.
enum Anchor<'a> {
    /// DIS flow at the motion resolution.
    Dis(super::motion::Motion),
    /// The mesh's motion.
    Mesh {
        track: &'a KeyTrack,
        motion: &'a KeyMotion,
    },
}

impl Anchor<'_> {
    /// Displacement and trust at label texel (x, y).
    fn at(&self, x: usize, y: usize) -> ([f32; 2], f32) {
        match self {
            Anchor::Dis(m) => m.at(x, y),
            Anchor::Mesh { track, motion } => track
                .cover
                .at(
                    track.prepared.mesh(),
                    &motion.displacements,
                    y * track.cover.width + x,
                )
                .map_or(([0.0; 2], 0.0), |d| (d, motion.trust_at(x, y))),
        }
    }
}

/// What one frame's tracking produced.
pub(super) struct Tracked {
    /// The soft posterior (prior fused with the colour models), kept only
    /// when asked for (a blend between two keyframes needs it).
    pub(super) post: Option<Sparse>,
    /// The cut labels.
    pub(super) result: FrameResult,
    /// What the next frame starts from.
    pub(super) next: State,
}

/// Probabilities stored as a label map plus the soft values of the texels
/// near boundaries (everywhere else: the label, with the floor).
pub(super) struct Sparse {
    labels: Vec<u8>,
    map: LabelMap,
    texels: Vec<u32>,
    values: Vec<f32>,
}

impl Sparse {
    pub(super) fn of(p: &Probs, active: &[u32]) -> Self {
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

    pub(super) fn dense(&self, floor: f32) -> Probs {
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

/// Texels further than this from every label boundary are settled: their
/// neighbourhood holds a single label, so carrying, diffusing and cutting
/// cannot change them, and [`step`] skips them.
pub(super) const REACH: usize = MAX_STEP as usize + 2;

/// Chart texels within [`REACH`] texels (Chebyshev) of a label boundary,
/// in ascending order.
pub(super) fn active_set(labels: &LabelMap, covered: &[bool]) -> Vec<u32> {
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
pub(super) fn sample_probs(p: &Probs, covered: &[bool], x: f32, y: f32, out: &mut [f32]) -> bool {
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
pub(super) fn step(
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
        key_motion: prev_key_motion,
    } = prev;
    let (w, h) = (p.width as usize, p.height as usize);
    let k = p.labels.len();
    let cur = luma(cur_top, params.motion_levels);
    let flow = motion(&cur, &prev_gray, params)?;
    let use_anchor = params.anchor > 0.0
        && params.anchor_every > 0
        && since_key.is_multiple_of(params.anchor_every);
    let mut key_motion = prev_key_motion;
    let dis_anchor = if use_anchor && key.track.is_none() {
        Some(Anchor::Dis(motion(&cur, &key.gray, params)?))
    } else {
        None
    };
    if use_anchor && let Some(track) = &key.track {
        let start = key_motion.as_ref().map(|m| m.displacements.as_slice());
        key_motion = Some(track.motion(cur_top, start, params)?);
    }
    let anchor = match (&key.track, &key_motion) {
        (Some(track), Some(m)) => Some(Anchor::Mesh { track, motion: m }),
        _ => dis_anchor,
    };
    let mut active = active_set(&prev_labels, covered);
    // Where the keyframe's motion puts a boundary further than the
    // carried labels reach, its texels become active too, so a frame that
    // fell behind can catch up.
    if let Some(af @ Anchor::Mesh { .. }) = &anchor {
        let w = prev_labels.width as usize;
        let keyed = LabelMap {
            ids: (0..prev_labels.ids.len())
                .into_par_iter()
                .map(|i| {
                    let ([dx, dy], c) = af.at(i % w, i / w);
                    let (x, y) = ((i % w) as f32 + dx, (i / w) as f32 + dy);
                    let (xr, yr) = (x.round() as isize, y.round() as isize);
                    let inside = c > 0.0
                        && xr >= 0
                        && yr >= 0
                        && (xr as usize) < w
                        && (yr as usize) < h
                        && covered[yr as usize * w + xr as usize];
                    let j = if inside {
                        yr as usize * w + xr as usize
                    } else {
                        i
                    };
                    key.probs.labels[most_probable(&key.probs.data[j * k..(j + 1) * k])]
                })
                .collect(),
            ..prev_labels.clone()
        };
        let extra = active_set(&keyed, covered);
        active.extend(extra);
        active.sort_unstable();
        active.dedup();
    }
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
            // Where the motion explains nothing, the keyframe's own label
            // at this texel: the carried state may have crept.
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
            key_motion,
        },
    })
}

/// Texels of `active` whose most probable label is below `params.band`,
/// dilated by `params.band_dilate` texels within the charts.
pub(super) fn band_of(
    p: &Probs,
    active: &[u32],
    covered: &[bool],
    params: &PropagateParams,
) -> Vec<bool> {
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

/// The mean IoU that `labels` can be expected to score if the truth is
/// drawn from `post`, texel by texel: per material, the expected overlap
/// over the expected union, `E[TP] / (|L| + E[|T|] − E[TP])`, averaged
/// over the materials the truth is expected to hold (at least half a
/// texel). Texels outside `active` are certain of their label.
pub(super) fn expected_miou(post: &Probs, labels: &LabelMap, active: &[u32]) -> f32 {
    let k = post.labels.len();
    let slot = |id: u8| post.labels.iter().position(|&l| l == id);
    // Per channel: |L|, E[|T|], E[TP].
    let mut sums = vec![[0.0f64; 3]; k];
    let mut is_active = vec![false; labels.ids.len()];
    for &i in active {
        is_active[i as usize] = true;
    }
    for (i, &id) in labels.ids.iter().enumerate() {
        let Some(c) = slot(id) else { continue };
        sums[c][0] += 1.0;
        if is_active[i] {
            for (s, p) in sums.iter_mut().zip(&post.data[i * k..(i + 1) * k]) {
                s[1] += f64::from(*p);
            }
            sums[c][2] += f64::from(post.data[i * k + c]);
        } else {
            sums[c][1] += 1.0;
            sums[c][2] += 1.0;
        }
    }
    let ious: Vec<f64> = post
        .labels
        .iter()
        .zip(&sums)
        .filter(|(id, s)| **id != 0 && s[1] >= 0.5)
        .map(|(_, [l, t, tp])| tp / (l + t - tp).max(1e-9))
        .collect();
    if ious.is_empty() {
        1.0
    } else {
        (ious.iter().sum::<f64>() / ious.len() as f64) as f32
    }
}

/// Cuts soft probabilities into labels in `band`, starting from `start`
/// (whose labels stand outside the band).
///
/// The confidence reported is the mean over chart texels of the most
/// probable label's probability, where texels outside `active` (settled,
/// far from every boundary) count as certain.
#[allow(clippy::too_many_arguments, reason = "the parts of one cut")]
pub(super) fn cut(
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
    let labels = LabelMap {
        width: post.width,
        height: post.height,
        ids,
    };
    let doubt_map = active
        .iter()
        .filter_map(|&i| {
            let i = i as usize;
            let top = post.data[i * k..(i + 1) * k]
                .iter()
                .copied()
                .fold(0.0f32, f32::max);
            let d = (255.0 * (1.0 - top)).round().clamp(0.0, 255.0) as u8;
            (d > 0).then_some((i as u32, d))
        })
        .collect();
    Ok(FrameResult {
        expected_miou: expected_miou(post, &labels, active),
        doubt: doubt_map,
        labels,
        confidence: (1.0 - doubt / chart).clamp(0.0, 1.0),
        band_share,
    })
}
