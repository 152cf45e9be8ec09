//! The fast low-pass: a mask-normalised Gaussian per material by Deriche's
//! fourth-order recursive filter, at a cost per texel that does not depend
//! on σ.
//!
//! Deriche (1993, "Recursively implementing the Gaussian and its
//! derivatives", INRIA RR-1893) fits the half kernel, for n ≥ 0 texels and
//! t = n/σ, as
//!
//! ```text
//! h(n) = (1.680 cos 0.6318t + 3.735 sin 0.6318t) e^(−1.783t)
//!      − (0.6803 cos 1.997t + 0.2598 sin 1.997t) e^(−1.723t)
//! ```
//!
//! Each term is a damped cosine, whose z-transform over n ≥ 0 is one
//! second-order section `(b₀ + b₁z⁻¹) / (1 + a₁z⁻¹ + a₂z⁻²)` with
//! `r = e^(−λ/σ)`, `θ = ω/σ`, `a₁ = −2r cos θ`, `a₂ = r²`, `b₀ = A`,
//! `b₁ = r (B sin θ − A cos θ)`. The causal half `Σ_{m≥0} h(m) x[n−m]` is
//! the sum of the two sections run forwards; the anti-causal half
//! `Σ_{m≥1} h(m) x[n+m]` is `H(z) − b₀` mirrored, the same denominators run
//! backwards over `c₁ x[n+1] + c₂ x[n+2]` with `c₁ = b₁ − b₀a₁`,
//! `c₂ = −b₀a₂`. Parallel sections stay accurate in f32 for large σ, where
//! the poles crowd towards 1 (a fourth-order direct form loses digits
//! there), and each half starts from rest at the first and last texel of
//! the material's bounding box: beyond it the masked signal is zero, so
//! that start is exact. The kernel's scale is irrelevant, since the mask
//! normalisation divides it out.
//!
//! Layout: per material, a vertical pass over strips of [`LANES`] columns
//! of its bounding box (the columns run in lockstep, so the recursion's
//! latency is hidden), then a horizontal pass over groups of as many rows
//! that writes the base colour of the material's texels. Both passes are
//! parallel (rayon) and carry `(I·M, M)` as one `Vec4`.

use glam::{Vec3, Vec4, Vec4Swizzles};
use rayon::prelude::*;

/// Columns filtered in lockstep by the vertical pass.
const LANES: usize = 8;

/// Deriche's fit: (cos weight A, sin weight B, decay λ, frequency ω) of
/// each term `(A cos ωt + B sin ωt) e^(−λt)`.
const DERICHE: [(f64, f64, f64, f64); 2] = [
    (1.680, 3.735, 1.783, 0.6318),
    (-0.6803, -0.2598, 1.723, 1.997),
];

/// One second-order section per term: `[b₀, b₁, c₁, c₂, a₁, a₂]`.
#[derive(Debug, Clone, Copy)]
struct Coeffs([[f32; 6]; 2]);

impl Coeffs {
    fn new(sigma: f32) -> Self {
        Self(DERICHE.map(|(a, b, lambda, omega)| {
            let r = (-lambda / f64::from(sigma)).exp();
            let theta = omega / f64::from(sigma);
            let (a1, a2) = (-2.0 * r * theta.cos(), r * r);
            let (b0, b1) = (a, r * (b * theta.sin() - a * theta.cos()));
            [b0, b1, b1 - b0 * a1, -b0 * a2, a1, a2].map(|v| v as f32)
        }))
    }
}

/// Per lane: the last two inputs and, per section, the last two outputs.
#[derive(Debug, Clone, Copy)]
struct State {
    x1: Vec4,
    x2: Vec4,
    y: [[Vec4; 2]; 2],
}

const REST: State = State {
    x1: Vec4::ZERO,
    x2: Vec4::ZERO,
    y: [[Vec4::ZERO; 2]; 2],
};

/// The full kernel `Σ_m h(|m|) x[n−m]` over `L` independent signals in
/// lockstep: `x(n)` gives sample n of each, `out[n]` receives the result.
/// Zero is assumed before sample 0 and after the last.
#[inline(always)]
fn recurse<const L: usize>(k: &Coeffs, x: impl Fn(usize) -> [Vec4; L], out: &mut [[Vec4; L]]) {
    let [p, q] = k.0;
    let mut s = [REST; L];
    for (n, o) in out.iter_mut().enumerate() {
        let xn = x(n);
        for (st, (&x0, ol)) in s.iter_mut().zip(xn.iter().zip(o.iter_mut())) {
            let u = x0 * p[0] + st.x1 * p[1] - st.y[0][0] * p[4] - st.y[0][1] * p[5];
            let v = x0 * q[0] + st.x1 * q[1] - st.y[1][0] * q[4] - st.y[1][1] * q[5];
            *st = State {
                x1: x0,
                x2: Vec4::ZERO,
                y: [[u, st.y[0][0]], [v, st.y[1][0]]],
            };
            *ol = u + v;
        }
    }
    let mut s = [REST; L];
    for (n, o) in out.iter_mut().enumerate().rev() {
        for (st, ol) in s.iter_mut().zip(o.iter_mut()) {
            let u = st.x1 * p[2] + st.x2 * p[3] - st.y[0][0] * p[4] - st.y[0][1] * p[5];
            let v = st.x1 * q[2] + st.x2 * q[3] - st.y[1][0] * q[4] - st.y[1][1] * q[5];
            st.y = [[u, st.y[0][0]], [v, st.y[1][0]]];
            *ol += u + v;
        }
        let xn = x(n);
        for (st, &x0) in s.iter_mut().zip(&xn) {
            st.x2 = st.x1;
            st.x1 = x0;
        }
    }
}

/// Mask-normalised Gaussian of each material by the recursive filter:
/// the base colour per texel, zero off the surface.
pub(super) fn masked_gaussian(
    image: &[Vec3],
    labels: &[u8],
    w: usize,
    h: usize,
    sigma: f32,
) -> Vec<Vec3> {
    let k = Coeffs::new(sigma);
    let mut base = vec![Vec3::ZERO; w * h];
    let mut vert: Vec<[Vec4; LANES]> = Vec::new();
    for (m, [x0, y0, x1, y1]) in super::label_boxes(labels, w) {
        let bh = y1 - y0;
        // Strips are padded with rows of zeros to whole groups of rows.
        let ph = bh.div_ceil(LANES) * LANES;
        let strips = (x1 - x0).div_ceil(LANES);
        vert.clear();
        vert.resize(strips * ph, [Vec4::ZERO; LANES]);
        // Vertical pass: strip s holds columns x0 + s·LANES + l, row-major.
        vert.par_chunks_mut(ph).enumerate().for_each(|(s, strip)| {
            let cx = x0 + s * LANES;
            let lanes = LANES.min(x1 - cx);
            let texel = |i: usize| image[i].extend(1.0) * f32::from(labels[i] == m);
            let strip = &mut strip[..bh];
            if lanes == LANES {
                recurse::<LANES>(
                    &k,
                    |n| {
                        let row = (y0 + n) * w + cx;
                        std::array::from_fn(|l| texel(row + l))
                    },
                    strip,
                );
            } else {
                recurse::<LANES>(
                    &k,
                    |n| {
                        let row = (y0 + n) * w + cx;
                        std::array::from_fn(|l| {
                            if l < lanes {
                                texel(row + l)
                            } else {
                                Vec4::ZERO
                            }
                        })
                    },
                    strip,
                );
            }
        });
        // Horizontal pass over groups of LANES rows (a LANES × LANES block
        // of a strip is contiguous), writing the material's texels.
        let vert = &vert;
        let bw = x1 - x0;
        base[y0 * w..y1 * w]
            .par_chunks_mut(LANES * w)
            .enumerate()
            .for_each_init(Vec::new, |tmp: &mut Vec<[Vec4; LANES]>, (g, rows)| {
                let ry = g * LANES;
                let nrows = rows.len() / w;
                let lab = &labels[(y0 + ry) * w..(y0 + ry + nrows) * w];
                if !lab.contains(&m) {
                    return;
                }
                tmp.clear();
                tmp.resize(bw, [Vec4::ZERO; LANES]);
                recurse::<LANES>(
                    &k,
                    |n| {
                        let (s, l) = (n / LANES, n % LANES);
                        let block = &vert[s * ph + ry..s * ph + ry + LANES];
                        std::array::from_fn(|r| block[r][l])
                    },
                    tmp,
                );
                let img = &image[(y0 + ry) * w..(y0 + ry + nrows) * w];
                for r in 0..nrows {
                    let row = r * w + x0;
                    let (out, lab, img) = (
                        &mut rows[row..row + bw],
                        &lab[row..row + bw],
                        &img[row..row + bw],
                    );
                    for (((o, &l), t), &i) in out.iter_mut().zip(lab).zip(tmp.iter()).zip(img) {
                        if l == m {
                            let v = t[r];
                            // At a texel of the material the weight is at least h(0)² > 0.
                            *o = if v.w > 1e-12 {
                                v.xyz() * (1.0 / v.w)
                            } else {
                                i
                            };
                        }
                    }
                }
            });
    }
    base
}

/// The recursive kernel's response to a unit impulse at `centre` over `len`
/// samples (for tests: how close it is to the Gaussian).
#[cfg(test)]
pub(super) fn impulse_response(sigma: f32, len: usize, centre: usize) -> Vec<f32> {
    let k = Coeffs::new(sigma);
    let mut out = vec![[Vec4::ZERO; 1]; len];
    recurse::<1>(
        &k,
        |n| [if n == centre { Vec4::ONE } else { Vec4::ZERO }],
        &mut out,
    );
    out.iter().map(|v| v[0].x).collect()
}
