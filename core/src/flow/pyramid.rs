//! The coarse-to-fine pyramid of the flow: 2× box downsampling of image and
//! mask, push-pull filling of invalid texels (so that gradients and bilinear
//! taps next to a chart edge stay sensible), the choice of the coarsest
//! level, the upsampling of a flow from one level to the next, and the
//! per-level data ([`Level`]: gradients, summed-area tables of invalid
//! texels, valid bilinear cells) that the patch search, the densification
//! and the refinement read, computed once per level.

use std::borrow::Cow;

use rayon::prelude::*;

use super::params::MAX_SCALE;
use super::sample::{min_rows, row_of};

/// Pyramid level at which the patch search starts, as OpenCV picks it: the
/// coarsest level is about four patches across (and at least one patch fits).
pub(super) fn auto_coarsest(w: usize, h: usize, patch: u32) -> u32 {
    let p = f64::from(patch);
    let big = w.max(h) as f64;
    let small = w.min(h) as f64;
    let by_motion = ((big / (4.0 * p)).log2() + 0.5).floor();
    let by_fit = (small / p).log2().floor();
    let s = by_motion.min(by_fit);
    if s.is_finite() && s > 0.0 {
        (s as u32).min(MAX_SCALE)
    } else {
        0
    }
}

/// One pyramid level of one image: values (invalid texels filled) and mask.
/// Level 0 borrows the caller's data when nothing needs filling.
pub(super) struct Plane<'a> {
    pub(super) w: usize,
    pub(super) h: usize,
    pub(super) v: Cow<'a, [f32]>,
    pub(super) m: Cow<'a, [bool]>,
}

impl Plane<'_> {
    /// 2× box downsampling; odd sizes round up and average the texels that
    /// exist. A coarse texel is valid when at least half its children are.
    pub(super) fn downsample(&self) -> Plane<'static> {
        let (w, h) = (self.w, self.h);
        let (w2, h2) = (w.div_ceil(2), h.div_ceil(2));
        let mut v = vec![0.0; w2 * h2];
        let mut m = vec![false; w2 * h2];
        let (sv, sm) = (&*self.v, &*self.m);
        v.par_chunks_mut(w2)
            .zip(m.par_chunks_mut(w2))
            .enumerate()
            .with_min_len(min_rows(w2))
            .for_each(|(y2, (vr, mr))| {
                // An odd last row is paired with itself, which averages right.
                let (ya, yb) = (2 * y2, (2 * y2 + 1).min(h - 1));
                let (Some(v0), Some(v1), Some(m0), Some(m1)) = (
                    sv.get(ya * w..ya * w + w),
                    sv.get(yb * w..yb * w + w),
                    sm.get(ya * w..ya * w + w),
                    sm.get(yb * w..yb * w + w),
                ) else {
                    return;
                };
                // Full column pairs first (the hot loop), then an odd last column.
                let pairs = w / 2;
                let cols = v0.chunks_exact(2).zip(v1.chunks_exact(2));
                let masks = m0.chunks_exact(2).zip(m1.chunks_exact(2));
                for ((o, om), ((a, b), (ma, mb))) in
                    vr.iter_mut().zip(mr.iter_mut()).zip(cols.zip(masks))
                {
                    *o = 0.25 * (a[0] + a[1] + b[0] + b[1]);
                    let nv =
                        u32::from(ma[0]) + u32::from(ma[1]) + u32::from(mb[0]) + u32::from(mb[1]);
                    *om = nv >= 2;
                }
                if w % 2 == 1
                    && let (Some(o), Some(om)) = (vr.get_mut(pairs), mr.get_mut(pairs))
                {
                    let x = w - 1;
                    *o = 0.5 * (v0[x] + v1[x]);
                    let nv = u32::from(m0[x]) + u32::from(m1[x]);
                    *om = nv >= 1;
                }
            });
        Plane {
            w: w2,
            h: h2,
            v: Cow::Owned(v),
            m: Cow::Owned(m),
        }
    }
}

/// Push-pull fill: invalid texels get the bilinear upsampling of a masked
/// average pyramid, so they continue valid data smoothly. All-invalid
/// images become 0. Valid texels are returned unchanged (borrowed when
/// there is nothing to fill).
pub(super) fn fill_invalid<'a>(v: &'a [f32], m: &[bool], w: usize, h: usize) -> Cow<'a, [f32]> {
    if m.iter().all(|&x| x) {
        return Cow::Borrowed(v);
    }
    Cow::Owned(fill_invalid_owned(v, m, w, h))
}

fn fill_invalid_owned(v: &[f32], m: &[bool], w: usize, h: usize) -> Vec<f32> {
    if w <= 1 && h <= 1 {
        return v
            .iter()
            .zip(m)
            .map(|(&x, &ok)| if ok { x } else { 0.0 })
            .collect();
    }
    let (w2, h2) = (w.div_ceil(2), h.div_ceil(2));
    let mut cv = vec![0.0; w2 * h2];
    let mut cm = vec![false; w2 * h2];
    // Pull: masked 2×2 means. An odd last row or column is paired with
    // itself, which leaves a mean unchanged.
    let pick = |ok: bool, x: f32| if ok { x } else { 0.0 };
    cv.par_chunks_mut(w2)
        .zip(cm.par_chunks_mut(w2))
        .enumerate()
        .with_min_len(min_rows(w2))
        .for_each(|(y2, (cr, mr))| {
            let (ya, yb) = (2 * y2, (2 * y2 + 1).min(h - 1));
            let (Some(v0), Some(v1), Some(m0), Some(m1)) = (
                row_of(v, w, ya),
                row_of(v, w, yb),
                row_of(m, w, ya),
                row_of(m, w, yb),
            ) else {
                return;
            };
            for (x2, (o, om)) in cr.iter_mut().zip(mr.iter_mut()).enumerate() {
                let (xa, xb) = (2 * x2, (2 * x2 + 1).min(w - 1));
                let s = pick(m0[xa], v0[xa])
                    + pick(m0[xb], v0[xb])
                    + pick(m1[xa], v1[xa])
                    + pick(m1[xb], v1[xb]);
                let n =
                    u32::from(m0[xa]) + u32::from(m0[xb]) + u32::from(m1[xa]) + u32::from(m1[xb]);
                if n > 0 {
                    *o = s / n as f32;
                    *om = true;
                }
            }
        });
    let coarse = fill_invalid_owned(&cv, &cm, w2, h2);
    // Push: bilinear upsampling of the filled coarse level.
    let (tx, ty) = (axis_taps(w, w2, 2.0), axis_taps(h, h2, 2.0));
    let mut out = vec![0.0; w * h];
    out.par_chunks_mut(w)
        .zip(ty.par_iter())
        .enumerate()
        .with_min_len(min_rows(w))
        .for_each(|(y, (row, &(y0, y1, fy)))| {
            let (Some(r0), Some(r1), Some(vr), Some(mr)) = (
                row_of(&coarse, w2, y0),
                row_of(&coarse, w2, y1),
                row_of(v, w, y),
                row_of(m, w, y),
            ) else {
                return;
            };
            for (((o, &(x0, x1, fx)), &val), &ok) in row.iter_mut().zip(&tx).zip(vr).zip(mr) {
                let top = r0[x0] + fx * (r0[x1] - r0[x0]);
                let bot = r1[x0] + fx * (r1[x1] - r1[x0]);
                *o = if ok { val } else { top + fy * (bot - top) };
            }
        });
    out
}

/// Summed-area table of invalid texels, (w+1)×(h+1).
fn invalid_sat(m: &[bool], w: usize, h: usize) -> Vec<u32> {
    let mut s = vec![0u32; (w + 1) * (h + 1)];
    for y in 0..h {
        let mut run = 0u32;
        for x in 0..w {
            run += u32::from(!m.get(y * w + x).copied().unwrap_or(false));
            let above = s.get(y * (w + 1) + x + 1).copied().unwrap_or(0);
            if let Some(o) = s.get_mut((y + 1) * (w + 1) + x + 1) {
                *o = above + run;
            }
        }
    }
    s
}

/// Whether all four bilinear taps based at each texel are valid (clamped at
/// the border, as the samplers clamp).
fn cell_valid(m: &[bool], w: usize, h: usize) -> Vec<bool> {
    let mut out = vec![false; w * h];
    out.par_chunks_mut(w)
        .enumerate()
        .with_min_len(min_rows(w))
        .for_each(|(y, row)| {
            let (Some(r0), Some(r1)) = (row_of(m, w, y), row_of(m, w, (y + 1).min(h - 1))) else {
                return;
            };
            for (x, o) in row.iter_mut().enumerate() {
                let x1 = (x + 1).min(w - 1);
                *o = r0[x] && r0[x1] && r1[x] && r1[x1];
            }
        });
    out
}

/// Whether the inclusive rectangle [x0, x1] × [y0, y1] has no invalid texel.
pub(super) fn rect_clear(
    sat: &[u32],
    w: usize,
    x0: usize,
    y0: usize,
    x1: usize,
    y1: usize,
) -> bool {
    let at = |x: usize, y: usize| u64::from(sat.get(y * (w + 1) + x).copied().unwrap_or(u32::MAX));
    at(x1 + 1, y1 + 1) + at(x0, y0) == at(x0, y1 + 1) + at(x1 + 1, y0)
}

/// Central differences (half the difference of the neighbours; one-sided at
/// the border by replication).
fn grad_x(v: &[f32], w: usize) -> Vec<f32> {
    let mut g = vec![0.0; v.len()];
    grad_x_into(v, w, &mut g);
    g
}

fn grad_x_into(v: &[f32], w: usize, g: &mut [f32]) {
    g.par_chunks_mut(w)
        .zip(v.par_chunks(w))
        .with_min_len(min_rows(w))
        .for_each(|(gr, vr)| {
            if w < 2 || vr.len() < w || gr.len() < w {
                gr.fill(0.0);
                return;
            }
            // Interior by shifted slices (vectorisable), then the two ends.
            for ((o, l), r) in gr[1..w - 1].iter_mut().zip(&vr[..w - 2]).zip(&vr[2..]) {
                *o = 0.5 * (r - l);
            }
            gr[0] = 0.5 * (vr[1] - vr[0]);
            gr[w - 1] = 0.5 * (vr[w - 1] - vr[w - 2]);
        });
}

fn grad_y(v: &[f32], w: usize, h: usize) -> Vec<f32> {
    let mut g = vec![0.0; v.len()];
    grad_y_into(v, w, h, &mut g);
    g
}

fn grad_y_into(v: &[f32], w: usize, h: usize, g: &mut [f32]) {
    g.par_chunks_mut(w)
        .enumerate()
        .with_min_len(min_rows(w))
        .for_each(|(y, gr)| {
            let (Some(up), Some(dn)) = (
                row_of(v, w, y.saturating_sub(1)),
                row_of(v, w, (y + 1).min(h - 1)),
            ) else {
                return;
            };
            for ((o, u), d) in gr.iter_mut().zip(up).zip(dn) {
                *o = 0.5 * (d - u);
            }
        });
}

/// The bilinear taps along one axis of `n` texels that read a level of
/// `nc` texels `factor` times coarser (texel centres aligned as in the box
/// pyramid, clamped at the border): per texel, the two coarse texels and the
/// weight of the second. Bilinear sampling is separable, so one table per
/// axis serves a whole image instead of a computation per texel.
fn axis_taps(n: usize, nc: usize, factor: f32) -> Vec<(usize, usize, f32)> {
    (0..n)
        .map(|i| {
            let c = ((i as f32 + 0.5) / factor - 0.5).clamp(0.0, (nc - 1) as f32);
            let i0 = c as usize;
            (i0, (i0 + 1).min(nc - 1), c - i0 as f32)
        })
        .collect()
}

/// Resamples a flow from a level of size wc×hc to one of size wf×hf that is
/// `factor` times finer (texel centres aligned as in the box pyramid),
/// scaling the displacements by `factor`.
pub(super) fn resample_flow(
    f: &[[f32; 2]],
    wc: usize,
    hc: usize,
    wf: usize,
    hf: usize,
    factor: f32,
) -> Vec<[f32; 2]> {
    let mut out = vec![[0.0; 2]; wf * hf];
    if wc == 0 || hc == 0 {
        return out;
    }
    let (tx, ty) = (axis_taps(wf, wc, factor), axis_taps(hf, hc, factor));
    out.par_chunks_mut(wf)
        .zip(ty.par_iter())
        .with_min_len(min_rows(wf))
        .for_each(|(row, &(y0, y1, fy))| {
            let (Some(r0), Some(r1)) = (f.get(y0 * wc..y0 * wc + wc), f.get(y1 * wc..y1 * wc + wc))
            else {
                return;
            };
            for (o, &(x0, x1, fx)) in row.iter_mut().zip(&tx) {
                let (a, b, c, d) = (r0[x0], r0[x1], r1[x0], r1[x1]);
                for k in 0..2 {
                    let top = a[k] + fx * (b[k] - a[k]);
                    let bot = c[k] + fx * (d[k] - c[k]);
                    o[k] = factor * (top + fy * (bot - top));
                }
            }
        });
    out
}

/// Everything the patch search and refinement read at one level.
pub(super) struct Level<'a> {
    pub(super) w: usize,
    pub(super) h: usize,
    pub(super) a: &'a [f32],
    pub(super) ax: Vec<f32>,
    pub(super) ay: Vec<f32>,
    pub(super) av: &'a [bool],
    pub(super) b: &'a [f32],
    pub(super) bv: &'a [bool],
    pub(super) a_bad: Vec<u32>,
    pub(super) b_bad: Vec<u32>,
    /// No texel of `b` is invalid, so samples need no validity check.
    pub(super) b_clear: bool,
    /// Texels whose bilinear cell (the texel, its right, lower and
    /// lower-right neighbours) is valid in `b`: a sample based there may be
    /// used. Empty when `b_clear`.
    pub(super) b_cell: Vec<bool>,
}

impl<'a> Level<'a> {
    pub(super) fn new(pa: &'a Plane<'_>, pb: &'a Plane<'_>) -> Level<'a> {
        let (w, h) = (pa.w, pa.h);
        let b_bad = invalid_sat(&pb.m, w, h);
        Level {
            w,
            h,
            ax: grad_x(&pa.v, w),
            ay: grad_y(&pa.v, w, h),
            a: &pa.v,
            av: &pa.m,
            b: &pb.v,
            bv: &pb.m,
            a_bad: invalid_sat(&pa.m, w, h),
            b_clear: b_bad.last() == Some(&0),
            b_cell: if b_bad.last() == Some(&0) {
                Vec::new()
            } else {
                cell_valid(&pb.m, w, h)
            },
            b_bad,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn auto_coarsest_matches_opencv_rule() {
        assert_eq!(auto_coarsest(1024, 1024, 8), 5);
        assert_eq!(auto_coarsest(1024, 1024, 12), 4);
        assert_eq!(auto_coarsest(256, 256, 12), 2);
        assert_eq!(auto_coarsest(8, 8, 12), 0);
    }

    #[test]
    fn fill_invalid_keeps_valid_and_interpolates() {
        let v = [1.0, f32::NAN, 3.0, f32::NAN];
        let m = [true, false, true, false];
        let out = fill_invalid(&v, &m, 4, 1);
        assert_eq!(out[0], 1.0);
        assert_eq!(out[2], 3.0);
        assert!(
            out.iter().all(|x| x.is_finite() && (1.0..=3.0).contains(x)),
            "{out:?}"
        );
        assert_eq!(
            fill_invalid(&v, &[false; 4], 2, 2).into_owned(),
            vec![0.0; 4]
        );
        assert!(matches!(
            fill_invalid(&v, &[true; 4], 2, 2),
            Cow::Borrowed(_)
        ));
    }

    #[test]
    fn resample_doubles_constant_flow() {
        let f = vec![[1.0, -0.5]; 6];
        let up = resample_flow(&f, 3, 2, 6, 4, 2.0);
        assert_eq!(up.len(), 24);
        assert!(up.iter().all(|d| *d == [2.0, -1.0]));
        // A linear ramp stays linear (texel centres aligned).
        let ramp: Vec<[f32; 2]> = (0..4).map(|x| [x as f32, 0.0]).collect();
        let up = resample_flow(&ramp, 4, 1, 8, 1, 2.0);
        assert!((up[3][0] - 2.0 * 1.25).abs() < 1e-6, "{up:?}");
    }
}
