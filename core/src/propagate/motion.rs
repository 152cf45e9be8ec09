//! Motion between two frames' top layers, in UV space: DIS flow at a
//! coarser resolution than the labels, trusted per texel only as far as it
//! explains the change between the frames better than standing still.

use image::RgbaImage;
use rayon::prelude::*;

use super::{PropagateError, PropagateParams};
use crate::color::decode_u8;
use crate::flow::{Flow, Gray, dis_flow, gray_from_rgba, warp};
use crate::meshflow::Features;

/// Largest displacement (label texels per frame) the temporal motion may carry;
/// longer vectors are not trusted. The texture of a tracked mesh slides
/// slowly over it, so real motion in UV space is a fraction of this.
pub(super) const MAX_STEP: f32 = 2.0;

/// Luma of a top layer at 1/2^`levels` resolution, with its data mask: each
/// coarse texel averages the luma of the fine texels with data in its
/// block, and has data when at least half of them do.
pub(super) fn luma(img: &RgbaImage, levels: u32) -> (Gray, Vec<bool>) {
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
pub(crate) struct Motion {
    flow: Flow,
    /// Label texels per flow texel.
    scale: usize,
}

impl Motion {
    /// Displacement (in label texels) and trust at label texel (x, y): the
    /// coarse flow at the texel's centre, nearest.
    pub(super) fn at(&self, x: usize, y: usize) -> ([f32; 2], f32) {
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
pub(super) fn motion(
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
pub(super) fn box_sum(src: &[f32], w: usize, h: usize, r: usize) -> Vec<f32> {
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

/// What the motion to a keyframe is matched on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MatchFeatures {
    /// Luma of the sRGB code values, as the frame-to-frame flow uses.
    Luma,
    /// Features that baked diffuse shading does not change: the log of
    /// linear luminance less its local mean (a change of shading that is
    /// smooth over the window only adds a constant to the log), and the
    /// two chromaticities r/(r+g+b), g/(r+g+b) (which a white light's
    /// strength does not change).
    ShadingFree,
}

/// A top layer as the keyframe motion matches it, at 1/2^`levels` of the
/// label resolution, each channel divided by `scales` (or, for a
/// keyframe, by its own robust spread, which is returned so later frames
/// use the same scaling).
pub(super) fn match_features(
    img: &RgbaImage,
    kind: MatchFeatures,
    radius: usize,
    levels: u32,
    scales: Option<&[f32]>,
) -> (Features, Vec<f32>) {
    let (w, h) = (img.width() as usize, img.height() as usize);
    let raw = img.as_raw();
    let valid: Vec<bool> = raw.chunks(4).map(|p| p[3] > 0).collect();
    let (channels, mut data) = match kind {
        MatchFeatures::Luma => (
            1,
            raw.chunks(4)
                .map(|p| {
                    (0.2126 * f32::from(p[0]) + 0.7152 * f32::from(p[1]) + 0.0722 * f32::from(p[2]))
                        / 255.0
                })
                .collect::<Vec<f32>>(),
        ),
        MatchFeatures::ShadingFree => {
            let lin: Vec<[f32; 3]> = raw
                .chunks(4)
                .map(|p| [decode_u8(p[0]), decode_u8(p[1]), decode_u8(p[2])])
                .collect();
            // Floor of the log: about the darkest code values' light.
            let log_y: Vec<f32> = lin
                .iter()
                .zip(&valid)
                .map(|(c, &v)| {
                    if v {
                        (0.2126 * c[0] + 0.7152 * c[1] + 0.0722 * c[2] + 0.005).ln()
                    } else {
                        0.0
                    }
                })
                .collect();
            let ones: Vec<f32> = valid.iter().map(|&v| f32::from(u8::from(v))).collect();
            let sum = box_sum(&log_y, w, h, radius);
            let n = box_sum(&ones, w, h, radius);
            let mut out = Vec::with_capacity(w * h * 3);
            for i in 0..w * h {
                let c = lin[i];
                let t = c[0] + c[1] + c[2] + 0.01;
                let hp = if valid[i] {
                    log_y[i] - sum[i] / n[i].max(1.0)
                } else {
                    0.0
                };
                out.extend_from_slice(&[hp, c[0] / t, c[1] / t]);
            }
            (3, out)
        }
    };
    let scales = scales.map_or_else(|| spreads(&data, &valid, channels), <[f32]>::to_vec);
    for px in data.chunks_mut(channels) {
        for (v, s) in px.iter_mut().zip(&scales) {
            *v /= s;
        }
    }
    let mut f = Features {
        width: w as u32,
        height: h as u32,
        channels,
        data,
        valid,
    };
    for _ in 0..levels {
        f = f.half();
    }
    (f, scales)
}

/// Per channel, the robust spread (1.4826 × median absolute deviation)
/// over texels with data; 1 where a channel does not vary.
fn spreads(data: &[f32], valid: &[bool], channels: usize) -> Vec<f32> {
    (0..channels)
        .map(|c| {
            let mut v: Vec<f32> = data
                .chunks(channels)
                .zip(valid)
                .filter(|(_, ok)| **ok)
                .map(|(p, _)| p[c])
                .collect();
            if v.is_empty() {
                return 1.0;
            }
            let mid = v.len() / 2;
            let median = *v.select_nth_unstable_by(mid, f32::total_cmp).1;
            for x in &mut v {
                *x = (*x - median).abs();
            }
            let mad = *v.select_nth_unstable_by(mid, f32::total_cmp).1;
            let s = 1.4826 * mad;
            if s > 1e-6 { s } else { 1.0 }
        })
        .collect()
}
