//! The parts of one Gauss–Newton step of [`super::mesh_flow`]: the sparse
//! 2×2-block pattern of the mesh, the key image's gradients, the membrane
//! stiffness, the robust data term and the conjugate-gradient solve.

use rayon::prelude::*;

use super::{Coverage, Features, MeshFlowParams, UvMotionMesh};
use crate::raster::{NO_TRI, uv_to_texel};

/// Which vertex pairs share a triangle: a compressed row layout of the
/// normal equations' 2×2 blocks, and each triangle's nine slots in it.
pub(super) struct Pattern {
    start: Vec<usize>,
    cols: Vec<u32>,
    diag: Vec<usize>,
    tri_slots: Vec<[usize; 9]>,
}

impl Pattern {
    pub(super) fn of(mesh: &UvMotionMesh) -> Self {
        let n = mesh.uvs.len();
        let mut rows: Vec<Vec<u32>> = (0..n).map(|v| vec![v as u32]).collect();
        for t in &mesh.tris {
            for &a in t {
                for &b in t {
                    rows[a as usize].push(b);
                }
            }
        }
        let mut start = Vec::with_capacity(n + 1);
        let mut cols = Vec::new();
        let mut diag = Vec::with_capacity(n);
        for (v, r) in rows.iter_mut().enumerate() {
            r.sort_unstable();
            r.dedup();
            start.push(cols.len());
            diag.push(cols.len() + r.binary_search(&(v as u32)).unwrap_or(0));
            cols.extend_from_slice(r);
        }
        start.push(cols.len());
        let slot = |a: u32, b: u32| {
            let (s, e) = (start[a as usize], start[a as usize + 1]);
            s + cols[s..e].binary_search(&b).unwrap_or(0)
        };
        let tri_slots = mesh
            .tris
            .iter()
            .map(|t| {
                let mut s = [0usize; 9];
                for (ai, &a) in t.iter().enumerate() {
                    for (bi, &b) in t.iter().enumerate() {
                        s[ai * 3 + bi] = slot(a, b);
                    }
                }
                s
            })
            .collect();
        Self {
            start,
            cols,
            diag,
            tri_slots,
        }
    }

    fn len(&self) -> usize {
        self.cols.len()
    }

    /// Row `v`'s (slot, column) pairs.
    #[cfg(test)]
    pub(super) fn row(&self, v: usize) -> Vec<(usize, usize)> {
        (self.start[v]..self.start[v + 1])
            .map(|s| (s, self.cols[s] as usize))
            .collect()
    }
}

/// Per texel and channel, the key image's gradient: central differences
/// where both neighbours have data, one-sided where one has, else zero.
pub(super) fn gradients(f: &Features) -> Vec<[f32; 2]> {
    let (w, h, c) = (f.width as usize, f.height as usize, f.channels);
    let mut g = vec![[0.0f32; 2]; w * h * c];
    g.par_chunks_mut(c).enumerate().for_each(|(i, out)| {
        if !f.valid[i] {
            return;
        }
        let (x, y) = (i % w, i / w);
        let val = |j: usize, ch: usize| f.data[j * c + ch];
        let diff = |lo: Option<usize>, hi: Option<usize>, ch: usize| -> f32 {
            let ok = |j: Option<usize>| j.filter(|&j| f.valid[j]);
            match (ok(lo), ok(hi)) {
                (Some(a), Some(b)) => 0.5 * (val(b, ch) - val(a, ch)),
                (Some(a), None) => val(i, ch) - val(a, ch),
                (None, Some(b)) => val(b, ch) - val(i, ch),
                (None, None) => 0.0,
            }
        };
        let left = (x > 0).then(|| i - 1);
        let right = (x + 1 < w).then_some(i + 1);
        let up = (y > 0).then(|| i - w);
        let down = (y + 1 < h).then_some(i + w);
        for (ch, o) in out.iter_mut().enumerate() {
            *o = [diff(left, right, ch), diff(up, down, ch)];
        }
    });
    g
}

/// Bilinear taps at (x, y) in texel indices, or `None` where any of the
/// four has no data or the point lies outside the image.
fn taps(f: &Features, x: f32, y: f32) -> Option<[(usize, f32); 4]> {
    let (w, h) = (f.width as usize, f.height as usize);
    if !(x >= 0.0 && y >= 0.0 && x <= (w - 1) as f32 && y <= (h - 1) as f32) {
        return None;
    }
    let (x0, y0) = (x.floor() as usize, y.floor() as usize);
    let (x1, y1) = ((x0 + 1).min(w - 1), (y0 + 1).min(h - 1));
    let (tx, ty) = (x - x0 as f32, y - y0 as f32);
    let t = [
        (y0 * w + x0, (1.0 - tx) * (1.0 - ty)),
        (y0 * w + x1, tx * (1.0 - ty)),
        (y1 * w + x0, (1.0 - tx) * ty),
        (y1 * w + x1, tx * ty),
    ];
    t.iter().all(|&(j, _)| f.valid[j]).then_some(t)
}

/// Bilinear sample of every channel of `f` at (x, y); false where
/// [`taps`] finds no data.
pub(super) fn sample(f: &Features, x: f32, y: f32, out: &mut [f32]) -> bool {
    let Some(t) = taps(f, x, y) else {
        return false;
    };
    let c = f.channels;
    out.fill(0.0);
    for (j, wt) in t {
        for (o, v) in out.iter_mut().zip(&f.data[j * c..(j + 1) * c]) {
            *o += wt * v;
        }
    }
    true
}

/// `cur(i) − key(x, y)` per channel into `out` (one value per channel);
/// false where [`taps`] finds no data.
pub(super) fn residual_at(
    key: &Features,
    cur: &Features,
    i: usize,
    (x, y): (f32, f32),
    out: &mut [f32],
) -> bool {
    if !sample(key, x, y, out) {
        return false;
    }
    let c = key.channels;
    for (o, b) in out.iter_mut().zip(&cur.data[i * c..(i + 1) * c]) {
        *o = b - *o;
    }
    true
}

/// The linear-element membrane stiffness per block slot: for every
/// triangle, area × ∇φ_a · ∇φ_b, with the triangle in texels of a
/// `width` × `height` level. Triangles without area are left out.
pub(super) fn membrane(mesh: &UvMotionMesh, width: u32, height: u32, pat: &Pattern) -> Vec<f32> {
    let mut k = vec![0.0f32; pat.len()];
    for (t, slots) in mesh.tris.iter().zip(&pat.tri_slots) {
        let p = t.map(|v| uv_to_texel(mesh.uvs[v as usize], width, height));
        let e = [p[2] - p[1], p[0] - p[2], p[1] - p[0]];
        let twice = e[1].perp_dot(e[2]);
        if twice.abs() < 1e-6 {
            continue;
        }
        // ∇φ_i = perp(e_i) / (2A); area × ∇φ_a·∇φ_b = e_a·e_b / (4A).
        let area = 0.5 * twice.abs();
        for a in 0..3 {
            for b in 0..3 {
                k[slots[a * 3 + b]] += e[a].dot(e[b]) / (4.0 * area);
            }
        }
    }
    k
}

/// Lumped mass: a third of the area (texels) of every triangle around each
/// vertex.
pub(super) fn mass(mesh: &UvMotionMesh, width: u32, height: u32) -> Vec<f32> {
    let mut m = vec![0.0f32; mesh.uvs.len()];
    for t in &mesh.tris {
        let p = t.map(|v| uv_to_texel(mesh.uvs[v as usize], width, height));
        let area = 0.5 * (p[1] - p[0]).perp_dot(p[2] - p[0]).abs();
        for &v in t {
            m[v as usize] += area / 3.0;
        }
    }
    m
}

/// One level's fixed inputs.
pub(super) struct Level<'a> {
    pub(super) key: &'a Features,
    pub(super) grad: &'a [[f32; 2]],
    pub(super) cur: &'a Features,
    pub(super) cov: &'a Coverage,
    pub(super) mesh: &'a UvMotionMesh,
    pub(super) pattern: &'a Pattern,
    pub(super) stiffness: &'a [f32],
    /// Lumped mass per vertex.
    pub(super) mass: &'a [f32],
    /// Mean squared gradient of the key image per texel (summed over
    /// channels): the regularisers are weighed relative to it, so their
    /// weights mean the same whatever the features' contrast.
    pub(super) energy: f32,
}

/// Mean over texels with data of the squared gradient summed over channels.
pub(super) fn gradient_energy(f: &Features, grad: &[[f32; 2]]) -> f32 {
    let c = f.channels;
    let (sum, n) = grad
        .par_chunks(c)
        .zip(f.valid.par_iter())
        .filter(|(_, v)| **v)
        .map(|(g, _)| {
            (
                g.iter()
                    .map(|g| f64::from(g[0] * g[0] + g[1] * g[1]))
                    .sum::<f64>(),
                1u64,
            )
        })
        .reduce(|| (0.0, 0), |a, b| (a.0 + b.0, a.1 + b.1));
    if n == 0 { 0.0 } else { (sum / n as f64) as f32 }
}

/// Robust spread of the residuals: 1.4826 × their median absolute value,
/// over at most about 100 000 texels.
fn spread(l: &Level<'_>, d: &[[f32; 2]]) -> f32 {
    let (c, w) = (l.key.channels, l.cov.width);
    let n = l.cov.tri.len();
    let stride = (n / 100_000).max(1);
    let mut r: Vec<f32> = (0..n.div_ceil(stride))
        .into_par_iter()
        .fold(
            || (Vec::new(), vec![0.0f32; c]),
            |(mut out, mut v), s| {
                let i = s * stride;
                if let Some(f) = l.cov.at(l.mesh, d, i).filter(|_| l.cur.valid[i]) {
                    let at = ((i % w) as f32 + f[0], (i / w) as f32 + f[1]);
                    if residual_at(l.key, l.cur, i, at, &mut v) {
                        out.extend(v.iter().map(|r| r.abs()));
                    }
                }
                (out, v)
            },
        )
        .flat_map_iter(|(out, _)| out)
        .collect();
    if r.is_empty() {
        return 0.0;
    }
    let mid = r.len() / 2;
    let (_, m, _) = r.select_nth_unstable_by(mid, f32::total_cmp);
    1.4826 * *m
}

/// The energy at `d` with Huber threshold `k`: the robust data term
/// (a texel whose sample leaves the data costs as much as the largest
/// quadratic residual, k²/2 per channel) plus the membrane and the pull.
pub(super) fn energy(
    l: &Level<'_>,
    d: &[[f32; 2]],
    d0: &[[f32; 2]],
    k: f32,
    params: &MeshFlowParams,
) -> f64 {
    let (c, w) = (l.key.channels, l.cov.width);
    let data: f64 = (0..l.cov.tri.len())
        .into_par_iter()
        .map_init(
            || vec![0.0f32; c],
            |v, i| {
                if !l.cur.valid[i] {
                    return 0.0;
                }
                let Some(f) = l.cov.at(l.mesh, d, i) else {
                    return 0.0;
                };
                if !residual_at(
                    l.key,
                    l.cur,
                    i,
                    ((i % w) as f32 + f[0], (i / w) as f32 + f[1]),
                    v,
                ) {
                    return f64::from(c as f32 * 0.5 * k * k);
                }
                v.iter()
                    .map(|r| {
                        let r = r.abs();
                        f64::from(if r <= k {
                            0.5 * r * r
                        } else {
                            k * (r - 0.5 * k)
                        })
                    })
                    .sum::<f64>()
            },
        )
        .sum();
    let pat = l.pattern;
    let scale = f64::from(l.energy.max(1e-12));
    let m = l.mass;
    let mut reg = 0.0f64;
    for v in 0..d.len() {
        for s in pat.start[v]..pat.start[v + 1] {
            let u = pat.cols[s] as usize;
            reg += 0.5
                * f64::from(params.smoothness * l.stiffness[s])
                * f64::from(d[v][0] * d[u][0] + d[v][1] * d[u][1]);
        }
        let (dx, dy) = (d[v][0] - d0[v][0], d[v][1] - d0[v][1]);
        reg += 0.5 * f64::from((params.pull * m[v]).max(1e-6) * (dx * dx + dy * dy));
    }
    data + scale * reg
}

/// The Huber threshold at `d`: `params.huber` robust spreads.
pub(super) fn threshold(l: &Level<'_>, d: &[[f32; 2]], params: &MeshFlowParams) -> f32 {
    params.huber * spread(l, d).max(1e-4)
}

/// One triangle's share of the normal equations: its 3×3 blocks (xx, xy,
/// yy), corner by corner, and its right-hand side per corner.
type TriSums = ([[f32; 3]; 9], [[f32; 2]; 3]);

/// One Gauss–Newton step from `d` (texels of this level): the update, or
/// `None` when no texel constrains anything.
pub(super) fn gauss_newton_step(
    l: &Level<'_>,
    d: &[[f32; 2]],
    d0: &[[f32; 2]],
    k: f32,
    params: &MeshFlowParams,
) -> Option<Vec<[f32; 2]>> {
    let (c, w) = (l.key.channels, l.cov.width);
    let ntri = l.mesh.tris.len();
    // Per triangle: the 3×3 blocks (xx, xy, yy) and the right-hand side.
    let mut per_tri: Vec<TriSums> = vec![([[0.0f32; 3]; 9], [[0.0f32; 2]; 3]); ntri];
    // Texels grouped by triangle, in parallel over chunks of texels.
    let n = l.cov.tri.len();
    let chunk = 4096;
    let partial: Vec<Vec<(u32, TriSums)>> = (0..n.div_ceil(chunk))
        .into_par_iter()
        .map(|ci| {
            let mut acc: Vec<(u32, TriSums)> = Vec::new();
            let mut v = vec![0.0f32; c];
            let mut gv = vec![[0.0f32; 2]; c];
            for i in ci * chunk..((ci + 1) * chunk).min(n) {
                let t = l.cov.tri[i];
                if t == NO_TRI || !l.cur.valid[i] {
                    continue;
                }
                let Some(f) = l.cov.at(l.mesh, d, i) else {
                    continue;
                };
                let (x, y) = ((i % w) as f32 + f[0], (i / w) as f32 + f[1]);
                let Some(taps) = taps(l.key, x, y) else {
                    continue;
                };
                v.fill(0.0);
                gv.fill([0.0; 2]);
                for (j, wt) in taps {
                    for ch in 0..c {
                        v[ch] += wt * l.key.data[j * c + ch];
                        let g = l.grad[j * c + ch];
                        gv[ch][0] += wt * g[0];
                        gv[ch][1] += wt * g[1];
                    }
                }
                let mut gg = [0.0f32; 3];
                let mut gr = [0.0f32; 2];
                for ch in 0..c {
                    let r = l.cur.data[i * c + ch] - v[ch];
                    let wr = if r.abs() <= k { 1.0 } else { k / r.abs() };
                    let g = gv[ch];
                    gg[0] += wr * g[0] * g[0];
                    gg[1] += wr * g[0] * g[1];
                    gg[2] += wr * g[1] * g[1];
                    gr[0] += wr * g[0] * r;
                    gr[1] += wr * g[1] * r;
                }
                if acc.last().is_none_or(|a| a.0 != t) {
                    acc.push((t, ([[0.0; 3]; 9], [[0.0; 2]; 3])));
                }
                let Some((_, (hb, rb))) = acc.last_mut() else {
                    continue;
                };
                let b = l.cov.bary[i];
                for (ai, (row, r)) in hb.chunks_mut(3).zip(rb.iter_mut()).enumerate() {
                    for (bi, blk) in row.iter_mut().enumerate() {
                        let s = b[ai] * b[bi];
                        for (x, g) in blk.iter_mut().zip(&gg) {
                            *x += s * g;
                        }
                    }
                    r[0] += b[ai] * gr[0];
                    r[1] += b[ai] * gr[1];
                }
            }
            acc
        })
        .collect();
    let mut any = false;
    for (t, (hb, rb)) in partial.into_iter().flatten() {
        let e = &mut per_tri[t as usize];
        for (x, y) in e.0.iter_mut().zip(&hb) {
            for (p, q) in x.iter_mut().zip(y) {
                *p += q;
            }
        }
        for (x, y) in e.1.iter_mut().zip(&rb) {
            x[0] += y[0];
            x[1] += y[1];
        }
        any = true;
    }
    if !any {
        return None;
    }
    // Assemble A = H + λK + μM and b = data − λK·d − μM·(d − d0).
    let pat = l.pattern;
    let nv = d.len();
    let mut a = vec![[0.0f32; 3]; pat.len()];
    let mut rhs = vec![[0.0f32; 2]; nv];
    for ((tri, slots), (hb, rb)) in l.mesh.tris.iter().zip(&pat.tri_slots).zip(&per_tri) {
        for (s, h) in slots.iter().zip(hb) {
            for (p, q) in a[*s].iter_mut().zip(h) {
                *p += q;
            }
        }
        for (v, r) in tri.iter().zip(rb) {
            rhs[*v as usize][0] += r[0];
            rhs[*v as usize][1] += r[1];
        }
    }
    let scale = l.energy.max(1e-12);
    let lam = params.smoothness * scale;
    let m = l.mass;
    for v in 0..nv {
        let row = pat.start[v]..pat.start[v + 1];
        for ((blk, &u), &st) in a[row.clone()]
            .iter_mut()
            .zip(&pat.cols[row.clone()])
            .zip(&l.stiffness[row])
        {
            let kk = lam * st;
            blk[0] += kk;
            blk[2] += kk;
            rhs[v][0] -= kk * d[u as usize][0];
            rhs[v][1] -= kk * d[u as usize][1];
        }
        let mu = (params.pull * m[v]).max(1e-6) * scale;
        let dg = pat.diag[v];
        a[dg][0] += mu;
        a[dg][2] += mu;
        rhs[v][0] -= mu * (d[v][0] - d0[v][0]);
        rhs[v][1] -= mu * (d[v][1] - d0[v][1]);
    }
    Some(conjugate_gradient(pat, &a, &rhs, params.cg_iterations))
}

/// Solves the symmetric positive-definite block system by conjugate
/// gradients with a block-Jacobi preconditioner.
fn conjugate_gradient(pat: &Pattern, a: &[[f32; 3]], b: &[[f32; 2]], iters: u32) -> Vec<[f32; 2]> {
    let n = b.len();
    let mul = |x: &[[f32; 2]]| -> Vec<[f32; 2]> {
        (0..n)
            .into_par_iter()
            .map(|v| {
                let mut y = [0.0f32; 2];
                for s in pat.start[v]..pat.start[v + 1] {
                    let xu = x[pat.cols[s] as usize];
                    let m = a[s];
                    y[0] += m[0] * xu[0] + m[1] * xu[1];
                    y[1] += m[1] * xu[0] + m[2] * xu[1];
                }
                y
            })
            .collect()
    };
    let inv: Vec<[f32; 3]> = pat
        .diag
        .iter()
        .map(|&s| {
            let [xx, xy, yy] = a[s];
            let det = xx * yy - xy * xy;
            if det.abs() < 1e-20 {
                [0.0; 3]
            } else {
                [yy / det, -xy / det, xx / det]
            }
        })
        .collect();
    let precond = |r: &[[f32; 2]]| -> Vec<[f32; 2]> {
        r.iter()
            .zip(&inv)
            .map(|(r, m)| [m[0] * r[0] + m[1] * r[1], m[1] * r[0] + m[2] * r[1]])
            .collect()
    };
    let dot = |x: &[[f32; 2]], y: &[[f32; 2]]| -> f64 {
        x.iter()
            .zip(y)
            .map(|(p, q)| f64::from(p[0] * q[0] + p[1] * q[1]))
            .sum()
    };
    let mut x = vec![[0.0f32; 2]; n];
    let mut r = b.to_vec();
    let mut z = precond(&r);
    let mut p = z.clone();
    let mut rz = dot(&r, &z);
    let b_norm = dot(b, b).sqrt();
    if b_norm == 0.0 {
        return x;
    }
    for _ in 0..iters {
        let ap = mul(&p);
        let pap = dot(&p, &ap);
        if pap <= 0.0 || !pap.is_finite() {
            break;
        }
        let alpha = (rz / pap) as f32;
        for ((xv, rv), (pv, av)) in x.iter_mut().zip(&mut r).zip(p.iter().zip(&ap)) {
            xv[0] += alpha * pv[0];
            xv[1] += alpha * pv[1];
            rv[0] -= alpha * av[0];
            rv[1] -= alpha * av[1];
        }
        if dot(&r, &r).sqrt() < 1e-3 * b_norm {
            break;
        }
        z = precond(&r);
        let rz2 = dot(&r, &z);
        let beta = (rz2 / rz) as f32;
        rz = rz2;
        for (pv, zv) in p.iter_mut().zip(&z) {
            pv[0] = zv[0] + beta * pv[0];
            pv[1] = zv[1] + beta * pv[1];
        }
    }
    x
}
