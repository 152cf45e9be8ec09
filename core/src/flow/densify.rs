//! Stage 2 of the flow, densification: every texel takes the average of the
//! displacements of the patches covering it, each weighted by the inverse of
//! that patch's photometric residual at the texel (the paper's
//! 1/max(1, |d|) on 8-bit code values), so that a patch which does not fit
//! a texel has little say there and motion edges stay sharper than a plain
//! average would leave them.

use rayon::prelude::*;

use super::patch::{PatchFit, PatchGrid};
use super::pyramid::Level;
use super::sample::{bilinear_weights, min_rows, sample_checked};

/// Lower bound of the densification residual, in [0,1] intensity units: the
/// paper's max(1, |d|) on 8-bit code values.
const R_MIN: f32 = 1.0 / 255.0;

/// Dense flow from overlapping patches: weighted average with weights
/// 1/max(R_MIN, |r|) of each patch's photometric residual at the texel.
/// Texels invalid in `a` average their patches uniformly; a sample outside
/// valid `b` counts as the largest residual (weight 1).
pub(super) fn densify(lv: &Level, grid: &PatchGrid, fits: &[PatchFit]) -> Vec<[f32; 2]> {
    let (w, h) = (lv.w, lv.h);
    let (nx, pw) = (grid.xs.len(), grid.pw);
    let mut out = vec![[0.0; 2]; w * h];
    // Patch by patch along each texel row: within one patch the offset and
    // bilinear weights are constant, so the inner loop is branch-free.
    out.par_chunks_mut(w)
        .enumerate()
        .with_min_len(min_rows(w))
        .for_each_init(
            || vec![[0.0f32; 3]; w],
            |acc, (y, row)| {
                acc.fill([0.0; 3]);
                let (j0, j1) = grid.cover_y.get(y).copied().unwrap_or((0, 0));
                for j in j0..j1 {
                    for (i, &x0) in grid.xs.iter().enumerate() {
                        if let Some(f) = fits.get(j * nx + i) {
                            densify_patch_row(lv, f, x0, y, pw, acc);
                        }
                    }
                }
                for (o, a) in row.iter_mut().zip(acc.iter()) {
                    if a[2] > 0.0 {
                        *o = [a[0] / a[2], a[1] / a[2]];
                    }
                }
            },
        );
    out
}

/// Adds one patch's weighted displacement to the texels [x0, x0+pw) of row y.
fn densify_patch_row(
    lv: &Level,
    f: &PatchFit,
    x0: usize,
    y: usize,
    pw: usize,
    acc: &mut [[f32; 3]],
) {
    let w = lv.w;
    let (Some(acc), Some(t), Some(ok)) = (
        acc.get_mut(x0..x0 + pw),
        lv.a.get(y * w + x0..y * w + x0 + pw),
        lv.av.get(y * w + x0..y * w + x0 + pw),
    ) else {
        return;
    };
    let (fx, fy) = (f.u[0].floor(), f.u[1].floor());
    let (ax, ay) = (f.u[0] - fx, f.u[1] - fy);
    let [w00, w10, w01, w11] = bilinear_weights(ax, ay);
    let (sx, sy) = (x0 as f32 + fx, y as f32 + fy);
    let inside =
        sx >= 0.0 && sy >= 0.0 && sx + pw as f32 <= (w - 1) as f32 && sy + 1.0 <= (lv.h - 1) as f32;
    let weight = |s: f32, t: f32| 1.0 / (f.k * (s - f.mi) - (t - f.mt)).abs().max(R_MIN);
    if inside {
        let (sx, sy) = (sx as usize, sy as usize);
        let b0 = sy * w + sx;
        if let (Some(r0), Some(r1)) = (lv.b.get(b0..b0 + pw + 1), lv.b.get(b0 + w..b0 + w + pw + 1))
        {
            let taps = r0.iter().zip(&r0[1..]).zip(r1.iter().zip(&r1[1..]));
            let rows = acc.iter_mut().zip(t.iter().zip(ok)).zip(taps);
            if lv.b_clear {
                for ((a, (&t, &ok)), ((p, q), (r, u))) in rows {
                    let s = w00 * p + w10 * q + w01 * r + w11 * u;
                    let wgt = if ok { weight(s, t) } else { 1.0 };
                    a[0] += wgt * f.u[0];
                    a[1] += wgt * f.u[1];
                    a[2] += wgt;
                }
                return;
            }
            if let Some(cell) = lv.b_cell.get(b0..b0 + pw) {
                for (((a, (&t, &ok)), ((p, q), (r, u))), &cell) in rows.zip(cell) {
                    let s = w00 * p + w10 * q + w01 * r + w11 * u;
                    let wgt = if ok && cell { weight(s, t) } else { 1.0 };
                    a[0] += wgt * f.u[0];
                    a[1] += wgt * f.u[1];
                    a[2] += wgt;
                }
                return;
            }
        }
    }
    for (dx, (a, (&t, &ok))) in acc.iter_mut().zip(t.iter().zip(ok)).enumerate() {
        let s = sample_checked(
            lv.b,
            lv.bv,
            w,
            lv.h,
            (x0 + dx) as f32 + f.u[0],
            y as f32 + f.u[1],
        );
        let wgt = match s {
            Some(s) if ok => weight(s, t),
            _ => 1.0,
        };
        let wgt = if wgt.is_finite() { wgt } else { 1.0 };
        a[0] += wgt * f.u[0];
        a[1] += wgt * f.u[1];
        a[2] += wgt;
    }
}
