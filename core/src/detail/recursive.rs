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
//! Layout: per material, a vertical pass over chunks of [`CHUNK`] columns
//! of its bounding box (the columns run in lockstep, so the recursion's
//! latency is hidden), then a horizontal pass over groups of [`ROWS`] rows
//! that writes the base colour of the material's texels. Both passes are
//! parallel (rayon) and carry `(I·M, M)` as one `Vec4`.

use glam::{Vec3, Vec4, Vec4Swizzles};
use rayon::prelude::*;

/// Columns filtered in lockstep by the vertical pass: wide enough that each
/// row piece it reads spans most of a 4 KiB page (a narrow strip swept down
/// a 2048² map misses the TLB on every row).
const CHUNK: usize = 128;
/// Rows filtered in lockstep by the horizontal pass: few enough that a
/// 2048-wide group and its causal half stay in a 512 KiB L2 cache.
const ROWS: usize = 4;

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

/// Scratch of one [`recurse`] call: per lane its state and its input.
#[derive(Debug, Default)]
struct Scratch {
    state: Vec<State>,
    x: Vec<Vec4>,
}

/// The full kernel `Σ_m h(|m|) x[n−m]` over `lanes` independent signals in
/// lockstep: `x(n, buf)` fills sample n of each, and `out[n·stride + l]`
/// receives lane l's result. Zero is assumed before sample 0 and after the
/// last, and the input is zero outside samples `span.0..=span.1`, so the
/// causal half starts at `span.0` and the anti-causal half at `span.1`;
/// `out` must hold zeros before `span.0`.
#[inline(always)]
fn recurse(
    k: &Coeffs,
    lanes: usize,
    mut x: impl FnMut(usize, &mut [Vec4]),
    span: (usize, usize),
    (out, stride): (&mut [Vec4], usize),
    scratch: &mut Scratch,
) {
    let [p, q] = k.0;
    let len = out.len() / stride.max(1);
    let (first, last) = (span.0, span.1.min(len.saturating_sub(1)));
    if first > last || lanes == 0 {
        return;
    }
    scratch.state.clear();
    scratch.state.resize(lanes, REST);
    scratch.x.clear();
    scratch.x.resize(lanes, Vec4::ZERO);
    let Scratch { state, x: xn } = scratch;
    for (n, o) in out.chunks_exact_mut(stride).enumerate().skip(first) {
        x(n, xn);
        for ((st, &x0), ol) in state.iter_mut().zip(xn.iter()).zip(o.iter_mut()) {
            let u = x0 * p[0] + st.x1 * p[1] - st.y[0][0] * p[4] - st.y[0][1] * p[5];
            let v = x0 * q[0] + st.x1 * q[1] - st.y[1][0] * q[4] - st.y[1][1] * q[5];
            st.x1 = x0;
            st.y = [[u, st.y[0][0]], [v, st.y[1][0]]];
            *ol = u + v;
        }
    }
    state.fill(REST);
    for (n, o) in out[..(last + 1) * stride]
        .chunks_exact_mut(stride)
        .enumerate()
        .rev()
    {
        for (st, ol) in state.iter_mut().zip(o.iter_mut()) {
            let u = st.x1 * p[2] + st.x2 * p[3] - st.y[0][0] * p[4] - st.y[0][1] * p[5];
            let v = st.x1 * q[2] + st.x2 * q[3] - st.y[1][0] * q[4] - st.y[1][1] * q[5];
            st.y = [[u, st.y[0][0]], [v, st.y[1][0]]];
            *ol += u + v;
        }
        x(n, xn);
        for (st, &x0) in state.iter_mut().zip(xn.iter()) {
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
    let mut vert: Vec<Vec4> = Vec::new();
    for (m, [x0, y0, x1, y1]) in super::label_boxes(labels, w) {
        let (bw, bh) = (x1 - x0, y1 - y0);
        // Chunks are padded with rows of zeros to whole groups of rows.
        let ph = bh.div_ceil(ROWS) * ROWS;
        let chunks = bw.div_ceil(CHUNK);
        vert.clear();
        vert.resize(chunks * ph * CHUNK, Vec4::ZERO);
        // Vertical pass: chunk c holds columns x0 + c·CHUNK + l, row-major,
        // swept row by row so the image is read a row piece at a time.
        vert.par_chunks_mut(ph * CHUNK).enumerate().for_each_init(
            Scratch::default,
            |scratch, (c, chunk)| {
                let cx = x0 + c * CHUNK;
                let lanes = CHUNK.min(x1 - cx);
                // Rows that hold the material: the input is zero elsewhere.
                let has = |n: usize| {
                    let row = (y0 + n) * w + cx;
                    labels[row..row + lanes].contains(&m)
                };
                let Some(first) = (0..bh).find(|&n| has(n)) else {
                    return;
                };
                let last = (0..bh).rev().find(|&n| has(n)).unwrap_or(first);
                recurse(
                    &k,
                    lanes,
                    |n, buf| {
                        let row = (y0 + n) * w + cx;
                        let (img, lab) = (&image[row..row + lanes], &labels[row..row + lanes]);
                        for ((b, &i), &l) in buf.iter_mut().zip(img).zip(lab) {
                            *b = i.extend(1.0) * f32::from(l == m);
                        }
                    },
                    (first, last),
                    (&mut chunk[..bh * CHUNK], CHUNK),
                    scratch,
                );
            },
        );
        // Horizontal pass over groups of ROWS rows, writing the material's
        // texels.
        let vert = &vert;
        base[y0 * w..y1 * w]
            .par_chunks_mut(ROWS * w)
            .enumerate()
            .for_each_init(
                || (Vec::new(), Scratch::default()),
                |(tmp, scratch): &mut (Vec<Vec4>, Scratch), (g, rows)| {
                    let ry = g * ROWS;
                    let nrows = rows.len() / w;
                    let lab = &labels[(y0 + ry) * w..(y0 + ry + nrows) * w];
                    if !lab.contains(&m) {
                        return;
                    }
                    tmp.clear();
                    tmp.resize(bw * ROWS, Vec4::ZERO);
                    recurse(
                        &k,
                        ROWS,
                        |n, buf| {
                            let (c, l) = (n / CHUNK, n % CHUNK);
                            for (r, b) in buf.iter_mut().enumerate() {
                                *b = vert[(c * ph + ry + r) * CHUNK + l];
                            }
                        },
                        (0, bw),
                        (tmp, ROWS),
                        scratch,
                    );
                    let img = &image[(y0 + ry) * w..(y0 + ry + nrows) * w];
                    for r in 0..nrows {
                        let row = r * w + x0;
                        let (out, lab, img) = (
                            &mut rows[row..row + bw],
                            &lab[row..row + bw],
                            &img[row..row + bw],
                        );
                        for (((o, &l), t), &i) in
                            out.iter_mut().zip(lab).zip(tmp.chunks_exact(ROWS)).zip(img)
                        {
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
                },
            );
    }
    base
}

/// The recursive kernel's response to a unit impulse at `centre` over `len`
/// samples (for tests: how close it is to the Gaussian).
#[cfg(test)]
pub(super) fn impulse_response(sigma: f32, len: usize, centre: usize) -> Vec<f32> {
    let k = Coeffs::new(sigma);
    let mut out = vec![Vec4::ZERO; len];
    recurse(
        &k,
        1,
        |n, buf| buf[0] = if n == centre { Vec4::ONE } else { Vec4::ZERO },
        (centre, centre),
        (&mut out, 1),
        &mut Scratch::default(),
    );
    out.iter().map(|v| v.x).collect()
}
