//! Stage 3 of the flow, the optional variational refinement of the dense
//! field after OpenCV's `VariationalRefinement`: brightness and gradient
//! constancy with Charbonnier penalties plus smoothness, linearised in
//! fixed-point iterations that each warp `b` again by the current flow and
//! solve for the increment by red-black SOR ([`super::sor`]). It smooths
//! the blocky densified field, sharpens it towards the data, and fills in
//! texels that no data term constrains.

use rayon::prelude::*;

use super::FlowParams;
use super::pyramid::Level;
use super::sample::{min_rows, row_of, row_or_empty, sample_checked};
use super::sor::{KINDS, SplitSystem, scatter_row, sor_sweeps};

/// OpenCV's `VariationalRefinement` constants: data-term normaliser ζ and
/// Charbonnier ε (both in 8-bit code values).
const VR_ZETA: f32 = 0.1;
const VR_EPS: f32 = 1e-3;
/// SOR sweeps per fixed-point iteration (OpenCV's DIS fixes it at 5 too).
const VR_SOR: u32 = 5;
/// Locally normalised images are scaled to this standard deviation (in code
/// values, a moderately textured 8-bit image) so ζ and ε keep the meaning
/// they have for OpenCV's 8-bit input.
const NORM_SCALE: f32 = 32.0;
/// Added to the local standard deviation before dividing (a quarter of an
/// 8-bit code value) so quantisation noise in flat areas is not blown up to
/// full contrast.
const NORM_EPS: f32 = 1e-3;

/// Zero-mean, unit-variance over a (2r+1)² window of valid texels, times
/// `NORM_SCALE`. Separable running box sums: along rows in f64 (so they do
/// not drift), then down columns in bands of rows, each band restarting its
/// sums so the bands run in parallel.
fn local_normalize(v: &[f32], m: &[bool], w: usize, h: usize, r: usize) -> Vec<f32> {
    // Count, Σv and Σv² of the valid texels in each texel's row window.
    let mut hn = vec![0.0f32; w * h];
    let mut h1 = vec![0.0f32; w * h];
    let mut h2 = vec![0.0f32; w * h];
    hn.par_chunks_mut(w)
        .zip(h1.par_chunks_mut(w).zip(h2.par_chunks_mut(w)))
        .enumerate()
        .with_min_len(min_rows(w))
        .for_each(|(y, (on, (o1, o2)))| {
            let (Some(vr), Some(mr)) = (row_of(v, w, y), row_of(m, w, y)) else {
                return;
            };
            let term = |x: usize| {
                let t = if mr[x] { f64::from(vr[x]) } else { 0.0 };
                (f64::from(u8::from(mr[x])), t, t * t)
            };
            let (mut rn, mut r1, mut r2) = (0.0f64, 0.0f64, 0.0f64);
            for x in 0..r.min(w) {
                let (a, b, c) = term(x);
                (rn, r1, r2) = (rn + a, r1 + b, r2 + c);
            }
            for x in 0..w {
                if x + r < w {
                    let (a, b, c) = term(x + r);
                    (rn, r1, r2) = (rn + a, r1 + b, r2 + c);
                }
                if x > r {
                    let (a, b, c) = term(x - r - 1);
                    (rn, r1, r2) = (rn - a, r1 - b, r2 - c);
                }
                (on[x], o1[x], o2[x]) = (rn as f32, r1 as f32, r2 as f32);
            }
        });
    const BAND: usize = 32;
    let mut out = vec![0.0; w * h];
    out.par_chunks_mut(w * BAND)
        .enumerate()
        .for_each(|(band, rows)| {
            let y0 = band * BAND;
            let mut acc = [vec![0.0f32; w], vec![0.0f32; w], vec![0.0f32; w]];
            let add = |acc: &mut [Vec<f32>; 3], yy: usize, sign: f32| {
                for (a, src) in acc.iter_mut().zip([&hn, &h1, &h2]) {
                    let Some(s) = row_of(src, w, yy) else {
                        continue;
                    };
                    for (a, s) in a.iter_mut().zip(s) {
                        *a += sign * s;
                    }
                }
            };
            for yy in y0.saturating_sub(r)..(y0 + r).min(h) {
                add(&mut acc, yy, 1.0);
            }
            for (dy, orow) in rows.chunks_mut(w).enumerate() {
                let y = y0 + dy;
                if y + r < h {
                    add(&mut acc, y + r, 1.0);
                }
                // The band's first row starts from a fresh sum.
                if dy > 0 && y > r {
                    add(&mut acc, y - r - 1, -1.0);
                }
                let Some(vr) = row_of(v, w, y) else { continue };
                let [an, a1, a2] = &acc;
                for ((((o, &val), &n), &s1), &s2) in orow.iter_mut().zip(vr).zip(an).zip(a1).zip(a2)
                {
                    // n is a small integer; below one half means no valid texel.
                    let inv = if n > 0.5 { 1.0 / n } else { 0.0 };
                    let mean = s1 * inv;
                    let var = (s2 * inv - mean * mean).max(0.0);
                    *o = if n > 0.5 {
                        (val - mean) / (var.sqrt() + NORM_EPS) * NORM_SCALE
                    } else {
                        0.0
                    };
                }
            }
        });
    out
}

/// Scratch buffers of the variational refinement, reused across its
/// fixed-point iterations. The flow is held as two planes (`fu`, `fv`) so
/// that the per-row loops run over plain `f32` slices.
struct VarWork {
    fu: Vec<f32>,
    fv: Vec<f32>,
    i1w: Vec<f32>,
    data_ok: Vec<bool>,
    iz: Vec<f32>,
    ix: Vec<f32>,
    iy: Vec<f32>,
    wr: Vec<f32>,
    wd: Vec<f32>,
    sys: SplitSystem,
    /// Increments per colour, with a frame of zeros (see [`sor_sweeps`]).
    du: [Vec<f32>; 2],
    dv: [Vec<f32>; 2],
}

impl VarWork {
    fn new(w: usize, h: usize, flow: &[[f32; 2]]) -> VarWork {
        let n = w * h;
        let framed = (w.div_ceil(2) + 2) * (h + 2);
        VarWork {
            fu: flow.iter().map(|d| d[0]).collect(),
            fv: flow.iter().map(|d| d[1]).collect(),
            i1w: vec![0.0; n],
            data_ok: vec![false; n],
            iz: vec![0.0; n],
            ix: vec![0.0; n],
            iy: vec![0.0; n],
            wr: vec![0.0; n],
            wd: vec![0.0; n],
            sys: SplitSystem::new(w, h),
            du: [vec![0.0; framed], vec![0.0; framed]],
            dv: [vec![0.0; framed], vec![0.0; framed]],
        }
    }
}

/// OpenCV's variational refinement as DIS uses it: `variational_iterations`
/// fixed-point iterations of [`VR_SOR`] red-black SOR sweeps each. Unlike
/// OpenCV, each fixed-point iteration warps `b` again by the current flow
/// (the classic warping scheme) instead of only re-weighting around the
/// first linearisation; that costs one warp per iteration and converges
/// further under large deformations. Texels invalid in `a` keep their flow;
/// texels whose target is outside valid `b` get no data term (the
/// smoothness term fills them in).
pub(super) fn variational_refine(lv: &Level, flow: &mut [[f32; 2]], params: &FlowParams) {
    let (w, h) = (lv.w, lv.h);
    // The compared images do not depend on the flow: prepare them once.
    let (i0, i1) = if params.normalize {
        let r = (params.patch_size / 2) as usize;
        rayon::join(
            || local_normalize(lv.a, lv.av, w, h, r),
            || local_normalize(lv.b, lv.bv, w, h, r),
        )
    } else {
        (
            lv.a.iter().map(|x| x * 255.0).collect(),
            lv.b.iter().map(|x| x * 255.0).collect(),
        )
    };
    let mut work = VarWork::new(w, h, flow);
    for _ in 0..params.variational_iterations {
        fixed_point_step(lv, &i0, &i1, params, &mut work);
    }
    for ((f, &u), &v) in flow.iter_mut().zip(&work.fu).zip(&work.fv) {
        *f = [u, v];
    }
}

/// A row copied with one replicated texel at each end, so that the left and
/// right neighbours of texel x are at x and x + 2 for every x.
fn padded(row: &[f32], out: &mut Vec<f32>) {
    out.clear();
    out.push(row.first().copied().unwrap_or(0.0));
    out.extend_from_slice(row);
    out.push(row.last().copied().unwrap_or(0.0));
}

/// One linearisation of the energy around the current flow (after warping
/// `i1` by it), solved for the increment by [`VR_SOR`] red-black SOR sweeps.
fn fixed_point_step(lv: &Level, i0: &[f32], i1: &[f32], params: &FlowParams, work: &mut VarWork) {
    let (w, h) = (lv.w, lv.h);
    let mr = min_rows(w);
    let av = lv.av;
    // Warp the second image and linearise around the current flow.
    let (fu, fv) = (&work.fu, &work.fv);
    work.i1w
        .par_chunks_mut(w)
        .zip(work.data_ok.par_chunks_mut(w))
        .zip(work.iz.par_chunks_mut(w))
        .enumerate()
        .with_min_len(mr)
        .for_each(|(y, ((row, ok), iz))| {
            for (x, ((o, k), z)) in row
                .iter_mut()
                .zip(ok.iter_mut())
                .zip(iz.iter_mut())
                .enumerate()
            {
                let p = y * w + x;
                let s = if av.get(p).copied().unwrap_or(false) {
                    sample_checked(i1, lv.bv, w, h, x as f32 + fu[p], y as f32 + fv[p])
                } else {
                    None
                };
                let base = i0.get(p).copied().unwrap_or(0.0);
                *k = s.is_some();
                // Where there is no sample, the average below is i0 and the
                // temporal difference 0.
                *o = s.unwrap_or(base);
                *z = *o - base;
            }
        });
    // Spatial derivatives of the average of the two images.
    let i1w = &work.i1w;
    let avg = |y: usize, x: usize| 0.5 * (i0[y * w + x] + i1w[y * w + x]);
    work.ix
        .par_chunks_mut(w)
        .zip(work.iy.par_chunks_mut(w))
        .enumerate()
        .with_min_len(mr)
        .for_each(|(y, (gx, gy))| {
            let (yu, yd) = (y.saturating_sub(1), (y + 1).min(h - 1));
            for (x, (gx, gy)) in gx.iter_mut().zip(gy.iter_mut()).enumerate() {
                // Central differences, replicated at the border (as `grad_x`).
                let (xl, xr) = (x.saturating_sub(1), (x + 1).min(w - 1));
                *gx = 0.5 * (avg(y, xr) - avg(y, xl));
                *gy = 0.5 * (avg(yd, x) - avg(yu, x));
            }
        });

    // Charbonnier weight of the smoothness term from forward differences,
    // on the edges to the right and down; none into or out of an invalid
    // texel.
    let alpha2 = params.alpha * 0.5;
    let eps2 = VR_EPS * VR_EPS;
    work.wr
        .par_chunks_mut(w)
        .zip(work.wd.par_chunks_mut(w))
        .enumerate()
        .with_min_len(mr)
        .for_each_init(
            || (Vec::with_capacity(w + 2), Vec::with_capacity(w + 2)),
            |(pu, pv), (y, (er, ed))| {
                let yd = (y + 1).min(h - 1);
                let (Some(u), Some(v), Some(ud), Some(vd), Some(ok), Some(okd)) = (
                    row_of(fu, w, y),
                    row_of(fv, w, y),
                    row_of(fu, w, yd),
                    row_of(fv, w, yd),
                    row_of(av, w, y),
                    row_of(av, w, yd),
                ) else {
                    return;
                };
                padded(u, pu);
                padded(v, pv);
                let down = y + 1 < h;
                for x in 0..w {
                    let (ux, vx) = (pu[x + 2] - u[x], pv[x + 2] - v[x]);
                    let (uy, vy) = (ud[x] - u[x], vd[x] - v[x]);
                    let ws = alpha2 / (ux * ux + uy * uy + vx * vx + vy * vy + eps2).sqrt();
                    let right_ok = x + 1 < w && ok[x] && ok[(x + 1).min(w - 1)];
                    er[x] = if right_ok { ws } else { 0.0 };
                    ed[x] = if down && ok[x] && okd[x] { ws } else { 0.0 };
                }
            },
        );

    // The system per texel, row by row over plain slices: data terms
    // (second derivatives are central differences of the first ones) and
    // the smoothness pull towards the neighbours' current flow.
    let zeta2 = VR_ZETA * VR_ZETA;
    let (delta2, gamma2) = (params.delta * 0.5, params.gamma * 0.5);
    let (ix, iy, iz, dok) = (&work.ix, &work.iy, &work.iz, &work.data_ok);
    let (wr, wd) = (&work.wr, &work.wd);
    let hw = w.div_ceil(2);
    let [c0, c1] = &mut work.sys.colours;
    c0.par_chunks_mut(KINDS * hw)
        .zip(c1.par_chunks_mut(KINDS * hw))
        .enumerate()
        .with_min_len(mr)
        .for_each_init(
            || {
                let rows: [Vec<f32>; KINDS] = std::array::from_fn(|_| vec![0.0; w]);
                let pads: [Vec<f32>; 5] = std::array::from_fn(|_| Vec::with_capacity(w + 2));
                (rows, pads, vec![0.0f32; w])
            },
            |(out, pads, zeros), (y, (b0, b1))| {
                let (yu, yd) = (y.saturating_sub(1), (y + 1).min(h - 1));
                let r = |v, yy| row_or_empty(v, w, yy);
                let (gx, gy, gz) = (r(ix, y), r(iy, y), r(iz, y));
                let (gx_u, gx_d, gy_u, gy_d, gz_u, gz_d) = (
                    r(ix, yu),
                    r(ix, yd),
                    r(iy, yu),
                    r(iy, yd),
                    r(iz, yu),
                    r(iz, yd),
                );
                let (u, v, u_u, u_d, v_u, v_d) = (
                    r(fu, y),
                    r(fv, y),
                    r(fu, yu),
                    r(fu, yd),
                    r(fv, yu),
                    r(fv, yd),
                );
                let (er, ed) = (r(wr, y), r(wd, y));
                // The upper edge of texel x is the lower edge of the texel above.
                let eu: &[f32] = if y > 0 { r(wd, y - 1) } else { zeros };
                let (Some(ok), Some(valid)) = (row_of(dok, w, y), row_of(av, w, y)) else {
                    return;
                };
                let [pgx, pgz, pu, pv, pwr] = pads;
                padded(gx, pgx);
                padded(gz, pgz);
                padded(u, pu);
                padded(v, pv);
                // The left edge of texel x is the right edge of x − 1.
                pwr.clear();
                pwr.push(0.0);
                pwr.extend_from_slice(er);
                let rows = [
                    gx, gy, gz, gx_u, gx_d, gy_u, gy_d, gz_u, gz_d, u, v, u_u, u_d, v_u, v_d, er,
                    ed, eu,
                ];
                if rows.iter().any(|r| r.len() < w) || ok.len() < w || valid.len() < w {
                    return;
                }
                // Exact lengths let the compiler drop the bounds checks and
                // vectorise the loop (square roots and divisions included).
                let (pgx, pgz, pu, pv, pwr) = (
                    &pgx[..w + 2],
                    &pgz[..w + 2],
                    &pu[..w + 2],
                    &pv[..w + 2],
                    &pwr[..w + 1],
                );
                let [o0, o1, o2, o3, o4, o5, o6, o7, o8] = out;
                let (o0, o1, o2, o3, o4) = (
                    &mut o0[..w],
                    &mut o1[..w],
                    &mut o2[..w],
                    &mut o3[..w],
                    &mut o4[..w],
                );
                let (o5, o6, o7, o8) = (&mut o5[..w], &mut o6[..w], &mut o7[..w], &mut o8[..w]);
                for x in 0..w {
                    let m = if ok[x] { 1.0 } else { 0.0 };
                    // Brightness constancy, normalised by the gradient magnitude.
                    let (ax, ay, az) = (gx[x], gy[x], gz[x]);
                    let dn = 1.0 / (ax * ax + ay * ay + zeta2);
                    let wb = m * delta2 / (az * az * dn + eps2).sqrt() * dn;
                    // Gradient constancy.
                    let xx = 0.5 * (pgx[x + 2] - pgx[x]);
                    let xy = 0.5 * (gx_d[x] - gx_u[x]);
                    let yy = 0.5 * (gy_d[x] - gy_u[x]);
                    let xz = 0.5 * (pgz[x + 2] - pgz[x]);
                    let yz = 0.5 * (gz_d[x] - gz_u[x]);
                    let dn1 = 1.0 / (xx * xx + xy * xy + zeta2);
                    let dn2 = 1.0 / (yy * yy + xy * xy + zeta2);
                    let wg = m * gamma2 / (xz * xz * dn1 + yz * yz * dn2 + eps2).sqrt();
                    // Smoothness: weights of the four edges.
                    let (kl, kr, kd) = (pwr[x], er[x], ed[x]);
                    let ku = eu[x];
                    let ks = kl + kr + ku + kd;
                    let (su, sv) = (
                        kl * (pu[x] - u[x])
                            + kr * (pu[x + 2] - u[x])
                            + ku * (u_u[x] - u[x])
                            + kd * (u_d[x] - u[x]),
                        kl * (pv[x] - v[x])
                            + kr * (pv[x + 2] - v[x])
                            + ku * (v_u[x] - v[x])
                            + kd * (v_d[x] - v[x]),
                    );
                    let a11 = zeta2 + wb * ax * ax + wg * (xx * xx * dn1 + xy * xy * dn2) + ks;
                    let a12 = wb * ax * ay + wg * (xx * xy * dn1 + xy * yy * dn2);
                    let a22 = zeta2 + wb * ay * ay + wg * (xy * xy * dn1 + yy * yy * dn2) + ks;
                    let b1 = su - wb * az * ax - wg * (xx * xz * dn1 + xy * yz * dn2);
                    let b2 = sv - wb * az * ay - wg * (xy * xz * dn1 + yy * yz * dn2);
                    // A fixed texel keeps a zero increment (unit diagonal, no
                    // coupling); its edge weights are already 0. So does a
                    // valid texel with no valid neighbour: without the
                    // smoothness term its data term alone, which on flat
                    // texture is rounding noise, would move it anywhere;
                    // it keeps the densified flow.
                    let free = valid[x] && ks > 0.0;
                    let keep = if free { 1.0 } else { 0.0 };
                    o0[x] = if free { 1.0 / a11 } else { 1.0 };
                    o1[x] = keep * a12;
                    o2[x] = if free { 1.0 / a22 } else { 1.0 };
                    o3[x] = keep * b1;
                    o4[x] = keep * b2;
                    (o5[x], o6[x], o7[x], o8[x]) = (keep * kl, keep * kr, keep * ku, keep * kd);
                }
                scatter_row(y, w, out, b0, b1);
            },
        );

    for d in work.du.iter_mut().chain(work.dv.iter_mut()) {
        d.fill(0.0);
    }
    sor_sweeps(&work.sys, &mut work.du, &mut work.dv, VR_SOR);
    let (du, dv) = (&work.du, &work.dv);
    work.fu
        .par_chunks_mut(w)
        .zip(work.fv.par_chunks_mut(w))
        .enumerate()
        .with_min_len(mr)
        .for_each(|(y, (ru, rv))| {
            for (x, (u, v)) in ru.iter_mut().zip(rv.iter_mut()).enumerate() {
                let colour = (x + y) % 2;
                let q = (y + 1) * (hw + 2) + x / 2 + 1;
                let (a, b) = (du[colour][q], dv[colour][q]);
                if a.is_finite() && b.is_finite() {
                    *u += a;
                    *v += b;
                }
            }
        });
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::flow::Flow;
    use crate::flow::test_support::{all, epe, planes, translated};
    use crate::rng::Rng;

    #[test]
    fn variational_keeps_exact_flow() {
        // With the exact flow as input, the refinement must not move it.
        let (a, b, t) = translated(64, [1.25, -0.5], 1.0, 0.0);
        let (pa, pb) = planes(&a, &b, all(4096), all(4096));
        let lv = Level::new(&pa, &pb);
        let mut f = t.uv.clone();
        variational_refine(&lv, &mut f, &FlowParams::default());
        let fl = Flow { uv: f, ..t.clone() };
        let e = epe(&fl, &t, 6.0);
        assert!(e < 0.02, "{e}");
    }

    #[test]
    fn variational_improves_a_perturbed_flow() {
        let (a, b, t) = translated(64, [1.25, -0.5], 1.0, 0.0);
        let (pa, pb) = planes(&a, &b, all(4096), all(4096));
        let lv = Level::new(&pa, &pb);
        // Texel-wise noise: smoothness and data terms together remove it (a
        // constant offset would barely move, the smoothness weight of a flat
        // field being α/2ε).
        let mut r = Rng::new(9);
        let start: Vec<[f32; 2]> =
            t.uv.iter()
                .map(|d| [d[0] + r.range_f32(-0.3, 0.3), d[1] + r.range_f32(-0.3, 0.3)])
                .collect();
        let mut f = start.clone();
        let p = FlowParams {
            variational_iterations: 30,
            ..FlowParams::default()
        };
        variational_refine(&lv, &mut f, &p);
        let before = epe(
            &Flow {
                uv: start,
                ..t.clone()
            },
            &t,
            6.0,
        );
        let after = epe(&Flow { uv: f, ..t.clone() }, &t, 6.0);
        assert!(after < 0.5 * before, "{before} -> {after}");
    }
}
