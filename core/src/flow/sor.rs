//! The linear solver of the variational refinement: red-black successive
//! over-relaxation on the 2×2-per-texel system of one fixed-point
//! iteration, stored split by colour as structure-of-arrays rows so that a
//! half-sweep is a plain vectorisable loop over rows that run in parallel.
//! It is kept apart from the energy it solves so that it can be checked
//! against a plain per-texel SOR.

use rayon::prelude::*;

use super::sample::min_rows;

/// SOR relaxation factor (OpenCV's `VariationalRefinement` value).
const VR_OMEGA: f32 = 1.6;

/// Linear system of one texel: A = [a11 a12; a12 a22], right side (b1, b2)
/// (the per-texel form the tests build systems from).
#[cfg(test)]
#[derive(Debug, Clone, Copy, Default, PartialEq)]
struct Coef {
    a11: f32,
    a12: f32,
    a22: f32,
    b1: f32,
    b2: f32,
}

/// Values per texel of the split SOR system (see [`SplitSystem`]): 1/a11,
/// a12, 1/a22, b1, b2 and the weights to the left, right, upper and lower
/// neighbours.
pub(super) const KINDS: usize = 9;

/// The linear system of one fixed-point iteration, split by colour
/// ((x + y) mod 2) for red-black SOR. Colour c, row y holds the texels
/// x = 2k + (x mod 2) at index k, as nine runs of `hw` values per row
/// (structure of arrays, so a sweep loads contiguous slices). Invalid texels
/// have a12 = b = weights = 0 and unit diagonal, which keeps their increment
/// at 0.
pub(super) struct SplitSystem {
    w: usize,
    h: usize,
    hw: usize,
    pub(super) colours: [Vec<f32>; 2],
}

impl SplitSystem {
    pub(super) fn new(w: usize, h: usize) -> SplitSystem {
        let hw = w.div_ceil(2);
        SplitSystem {
            w,
            h,
            hw,
            colours: [vec![0.0; KINDS * hw * h], vec![0.0; KINDS * hw * h]],
        }
    }

    /// Fills every texel from `f(x, y)`: its system (a11 and a22 not yet
    /// inverted) and its four neighbour weights, or `None` for a fixed texel.
    /// The per-texel form of the row builder in [`fixed_point_step`], for
    /// tests.
    #[cfg(test)]
    fn fill(&mut self, f: impl Fn(usize, usize) -> Option<(Coef, [f32; 4])> + Sync) {
        let (w, hw) = (self.w, self.hw);
        let [c0, c1] = &mut self.colours;
        c0.par_chunks_mut(KINDS * hw)
            .zip(c1.par_chunks_mut(KINDS * hw))
            .enumerate()
            .with_min_len(min_rows(w))
            .for_each(|(y, (b0, b1))| {
                for x in 0..w {
                    let block = if (x + y) % 2 == 0 { &mut *b0 } else { &mut *b1 };
                    let vals = match f(x, y) {
                        Some((c, nb)) => [
                            1.0 / c.a11,
                            c.a12,
                            1.0 / c.a22,
                            c.b1,
                            c.b2,
                            nb[0],
                            nb[1],
                            nb[2],
                            nb[3],
                        ],
                        None => [1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
                    };
                    for (kind, v) in vals.into_iter().enumerate() {
                        if let Some(o) = block.get_mut(kind * hw + x / 2) {
                            *o = v;
                        }
                    }
                }
            });
    }
}

/// Moves one row of the system, held as `KINDS` full rows, into the two
/// colour blocks of a [`SplitSystem`] row.
pub(super) fn scatter_row(
    y: usize,
    w: usize,
    rows: &[Vec<f32>; KINDS],
    b0: &mut [f32],
    b1: &mut [f32],
) {
    let hw = w.div_ceil(2);
    for (kind, src) in rows.iter().enumerate() {
        for (colour, block) in [&mut *b0, &mut *b1].into_iter().enumerate() {
            let off = (y + colour) % 2;
            let Some(dst) = block.get_mut(kind * hw..(kind + 1) * hw) else {
                continue;
            };
            for (d, s) in dst.iter_mut().zip(src.iter().skip(off).step_by(2)) {
                *d = *s;
            }
        }
    }
}

/// Red-black SOR sweeps on a [`SplitSystem`], updating the increments `du`,
/// `dv` in place. Per colour they are stored like the system but with a
/// frame of zeros, (h + 2) rows of hw + 2 values, texel (y, k) at
/// (y + 1)(hw + 2) + k + 1. A texel's four neighbours are then the other
/// colour at indices k - 1 + (x mod 2), k + (x mod 2) (left, right) and k
/// in the rows above and below: contiguous slices, so a half-sweep is a
/// plain vectorisable loop over rows that run in parallel.
pub(super) fn sor_sweeps(
    sys: &SplitSystem,
    du: &mut [Vec<f32>; 2],
    dv: &mut [Vec<f32>; 2],
    sweeps: u32,
) {
    let (w, h, hw) = (sys.w, sys.h, sys.hw);
    let stride = hw + 2;
    for _ in 0..sweeps {
        for colour in 0..2 {
            let [u0, u1] = &mut *du;
            let [v0, v1] = &mut *dv;
            let ((own_u, oth_u), (own_v, oth_v)) = if colour == 0 {
                ((u0, &*u1), (v0, &*v1))
            } else {
                ((u1, &*u0), (v1, &*v0))
            };
            let cs = &sys.colours[colour];
            own_u
                .par_chunks_mut(stride)
                .zip(own_v.par_chunks_mut(stride))
                .enumerate()
                .skip(1)
                .take(h)
                .with_min_len(min_rows(hw))
                .for_each(|(yy, (ru, rv))| {
                    let y = yy - 1;
                    let off = (y + colour) % 2;
                    let n = (w - off).div_ceil(2);
                    let base = yy * stride + 1;
                    let (Some(block), Some(ru), Some(rv)) = (
                        cs.get(y * KINDS * hw..(y + 1) * KINDS * hw),
                        ru.get_mut(1..1 + n),
                        rv.get_mut(1..1 + n),
                    ) else {
                        return;
                    };
                    let kind = |i: usize| block.get(i * hw..i * hw + n);
                    let (Some(ia11), Some(a12), Some(ia22), Some(b1), Some(b2)) =
                        (kind(0), kind(1), kind(2), kind(3), kind(4))
                    else {
                        return;
                    };
                    let (Some(wl), Some(wr), Some(wu), Some(wd)) =
                        (kind(5), kind(6), kind(7), kind(8))
                    else {
                        return;
                    };
                    let su_at = |from: usize| oth_u.get(from..from + n);
                    let sv_at = |from: usize| oth_v.get(from..from + n);
                    let (Some(ul), Some(ur), Some(uu), Some(ud)) = (
                        su_at(base + off - 1),
                        su_at(base + off),
                        su_at(base - stride),
                        su_at(base + stride),
                    ) else {
                        return;
                    };
                    let (Some(vl), Some(vr), Some(vu), Some(vd)) = (
                        sv_at(base + off - 1),
                        sv_at(base + off),
                        sv_at(base - stride),
                        sv_at(base + stride),
                    ) else {
                        return;
                    };
                    for k in 0..n {
                        let su = wl[k] * ul[k] + wr[k] * ur[k] + wu[k] * uu[k] + wd[k] * ud[k];
                        let sv = wl[k] * vl[k] + wr[k] * vr[k] + wu[k] * vu[k] + wd[k] * vd[k];
                        let (d0, d1) = (ru[k], rv[k]);
                        let u = d0 + VR_OMEGA * ((su + b1[k] - d1 * a12[k]) * ia11[k] - d0);
                        let v = d1 + VR_OMEGA * ((sv + b2[k] - u * a12[k]) * ia22[k] - d1);
                        ru[k] = u;
                        rv[k] = v;
                    }
                });
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;

    /// Plain red-black SOR on the full grid, in place: the reference the
    /// split-layout solver must reproduce. `wr`/`wd` are the weights of the
    /// edges to the right and down neighbours.
    fn sor_reference(
        (w, h): (usize, usize),
        coef: &[Coef],
        (wr, wd): (&[f32], &[f32]),
        valid: &[bool],
        sweeps: u32,
    ) -> Vec<[f32; 2]> {
        let mut d = vec![[0.0f32; 2]; w * h];
        for _ in 0..sweeps {
            for colour in 0..2 {
                for y in 0..h {
                    for x in 0..w {
                        let p = y * w + x;
                        if (x + y) % 2 != colour || !valid[p] {
                            continue;
                        }
                        let mut nb = vec![];
                        if x > 0 {
                            nb.push((wr[p - 1], d[p - 1]));
                        }
                        if x + 1 < w {
                            nb.push((wr[p], d[p + 1]));
                        }
                        if y > 0 {
                            nb.push((wd[p - w], d[p - w]));
                        }
                        if y + 1 < h {
                            nb.push((wd[p], d[p + w]));
                        }
                        let su: f32 = nb.iter().map(|(k, q)| k * q[0]).sum();
                        let sv: f32 = nb.iter().map(|(k, q)| k * q[1]).sum();
                        let c = coef[p];
                        let u =
                            d[p][0] + VR_OMEGA * ((su + c.b1 - d[p][1] * c.a12) / c.a11 - d[p][0]);
                        let v = d[p][1] + VR_OMEGA * ((sv + c.b2 - u * c.a12) / c.a22 - d[p][1]);
                        d[p] = [u, v];
                    }
                }
            }
        }
        d
    }

    #[test]
    fn split_sor_matches_reference() {
        for (w, h) in [(1usize, 1usize), (1, 5), (6, 1), (7, 5), (16, 9), (33, 20)] {
            let mut r = Rng::new((w * 31 + h) as u64);
            let n = w * h;
            let valid: Vec<bool> = (0..n).map(|_| r.next_f32() > 0.15).collect();
            // A diagonally dominant system, as the refinement builds.
            let mut edge = |ok: bool| if ok { r.range_f32(0.0, 3.0) } else { 0.0 };
            let wr: Vec<f32> = (0..n).map(|i| edge(i % w + 1 < w)).collect();
            let wd: Vec<f32> = (0..n).map(|i| edge(i / w + 1 < h)).collect();
            let coef: Vec<Coef> = (0..n)
                .map(|_| Coef {
                    a11: r.range_f32(13.0, 14.0),
                    a12: r.range_f32(-0.5, 0.5),
                    a22: r.range_f32(13.0, 14.0),
                    b1: r.range_f32(-2.0, 2.0),
                    b2: r.range_f32(-2.0, 2.0),
                })
                .collect();
            let mut sys = SplitSystem::new(w, h);
            sys.fill(|x, y| {
                let p = y * w + x;
                let nb = [
                    if x > 0 { wr[p - 1] } else { 0.0 },
                    wr[p],
                    if y > 0 { wd[p - w] } else { 0.0 },
                    wd[p],
                ];
                valid[p].then_some((coef[p], nb))
            });
            let framed = (w.div_ceil(2) + 2) * (h + 2);
            let mut du = [vec![0.0; framed], vec![0.0; framed]];
            let mut dv = [vec![0.0; framed], vec![0.0; framed]];
            sor_sweeps(&sys, &mut du, &mut dv, 4);
            let slow = sor_reference((w, h), &coef, (&wr, &wd), &valid, 4);
            for (p, b) in slow.iter().enumerate() {
                let (x, y) = (p % w, p / w);
                let q = (y + 1) * (w.div_ceil(2) + 2) + x / 2 + 1;
                let a = [du[(x + y) % 2][q], dv[(x + y) % 2][q]];
                let close = |s: f32, t: f32| (s - t).abs() < 1e-5;
                assert!(
                    close(a[0], b[0]) && close(a[1], b[1]),
                    "{w}x{h} texel {p}: {a:?} vs {b:?}"
                );
                if !valid[p] {
                    assert_eq!(a, [0.0, 0.0]);
                }
            }
            // The frame stays zero: neighbours outside the image read 0.
            let stride = w.div_ceil(2) + 2;
            for d in &du {
                assert!(d[..stride].iter().all(|&v| v == 0.0));
                assert!(d[framed - stride..].iter().all(|&v| v == 0.0));
            }
            assert!(valid.iter().all(|v| !v) || slow.iter().any(|d| d[0] != 0.0));
        }
    }
}
