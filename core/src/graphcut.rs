//! Multi-label graph cuts on texel grids: alpha-expansion over [`crate::maxflow`].
//!
//! What: [`alpha_expansion`] lowers a Potts energy over the masked texels of a
//! row-major `width × height` grid,
//!
//! ```text
//! E(L) = Σ_{p ∈ M} D_p(L_p)
//!      + Σ_{(p, q) 4-neighbours or extra pairs, p or q in M} w_pq · [L_p ≠ L_q]
//! ```
//!
//! where M is the mask (texels free to change). Texels outside M keep their
//! label and act as fixed neighbours, so a pair with one fixed end is a data
//! term of the other; pairs with both ends fixed are constant and left out.
//! [`energy`] evaluates exactly this sum.
//!
//! Why: issue 4 decides the final material labels of each frame in the
//! uncertain band left by propagation; a graph cut with contrast-sensitive
//! weights ([`contrast_weight`]) snaps the band's boundaries to colour edges.
//!
//! How: alpha-expansion (Boykov, Veksler & Zabih, "Fast Approximate Energy
//! Minimization via Graph Cuts", PAMI 2001). A move for label α lets every
//! texel keep its label or switch to α; the best move is one s-t min cut,
//! built only over the masked texels not already α (texels already α are
//! fixed neighbours of the move). For Potts every move is regular, and the
//! construction used is the Kolmogorov–Zabih decomposition ("What Energy
//! Functions Can Be Minimized via Graph Cuts?", PAMI 2004), which needs no
//! auxiliary nodes: for neighbours p, q with current labels a, b (neither
//! α), q the later node, and y = 1 meaning "switch to α",
//! - a = b: `w·[y_p ≠ y_q]`, an edge pair of weight w both ways;
//! - a ≠ b: the table E(0,0) = E(0,1) = E(1,0) = w, E(1,1) = 0 equals
//!   `w − w·y_q + w·(1 − y_p)·y_q`: a −w on q's "switch" cost and one arc
//!   q → p of weight w.
//!
//! Nodes on the source side of the canonical cut switch to α, so ties keep
//! the current label. Capacities are `f32` (the flow in `f64`), so each move
//! is checked in `f64` before it is taken: a move is applied only when it
//! lowers the energy by more than rounding noise, so the energy never rises
//! and nothing flips back and forth on ties.
//!
//! Structure, for speed on bands of 10⁵ texels: the fixed neighbours are
//! folded into the data terms once, after which the band falls apart into
//! connected components that share no term. Each component is solved on
//! its own (largest first, in parallel on rayon's threads) with one max-flow
//! graph whose adjacency is built once and whose capacities each move
//! rewrites; isolated texels reduce to picking the cheapest label. Within a
//! component, cycles over all labels stop after
//! [`ExpansionParams::max_cycles`], when a cycle changes nothing, or when it
//! gains less than [`ExpansionParams::min_relative_gain`] of the
//! component's energy; a label is skipped when nothing changed since its
//! last move was tried, and a move that no texel is drawn to on its own is
//! skipped without a max-flow. Large components also split their per-move
//! loops across threads. Results do not depend on the number of threads.
//!
//! The result is within a factor 2 of the optimum for non-negative data
//! costs once converged, and optimal for two labels (a labelling no
//! expansion can improve is then a global minimum, by submodularity).
//!
//! This module depends on [`crate::maxflow`] only.

use std::ops::Range;

use rayon::prelude::*;
use thiserror::Error;

use crate::maxflow::{Graph, MaxFlowError};

/// Marks "no node": a fixed or missing neighbour, a component not yet numbered.
const NONE: u32 = u32::MAX;
/// Marks "not a candidate" in label value → index maps.
const NOT_CANDIDATE: u32 = u32::MAX;
/// How loops are split across threads. Loops over fewer than `par_min`
/// items stay on the calling thread, where rayon's overhead would exceed
/// the gain; the others run `chunk` items per task. `chunk` also fixes the
/// order in which the energy is summed, so no result depends on the number
/// of threads. Tests pass tiny values to run the parallel and chunked
/// paths on small problems.
#[derive(Debug, Clone, Copy)]
struct Split {
    par_min: usize,
    chunk: usize,
}

impl Split {
    const DEFAULT: Split = Split {
        par_min: 1 << 15,
        chunk: 1 << 12,
    };
}

/// Why a problem could not be solved or evaluated.
#[derive(Debug, Error, PartialEq)]
pub enum GraphCutError {
    /// A slice's length does not fit the grid and label set.
    #[error("{what} has length {found}, expected {expected}")]
    SizeMismatch {
        /// Which slice.
        what: &'static str,
        /// The length it must have.
        expected: usize,
        /// The length it has.
        found: usize,
    },
    /// The candidate label set is empty.
    #[error("no candidate labels")]
    NoLabels,
    /// A masked texel starts with a label outside the candidate set.
    #[error("texel {texel} is free but holds label {label}, which is not a candidate")]
    LabelNotCandidate {
        /// The texel.
        texel: usize,
        /// Its label.
        label: u8,
    },
    /// A cost or weight that enters the energy is NaN or infinite.
    #[error("{what}[{index}] is not finite")]
    NonFinite {
        /// Which slice (`costs`, `right`, `down`, `extra_edges`).
        what: &'static str,
        /// Index into that slice.
        index: usize,
    },
    /// A weight that enters the energy is negative.
    #[error("{what}[{index}] = {value} is a negative weight")]
    NegativeWeight {
        /// Which slice (`right`, `down`, `extra_edges`).
        what: &'static str,
        /// Index into that slice.
        index: usize,
        /// The weight.
        value: f32,
    },
    /// The grid has `u32::MAX` texels or more.
    #[error("a {width}x{height} grid has too many texels")]
    GridTooLarge {
        /// Grid width.
        width: u32,
        /// Grid height.
        height: u32,
    },
    /// An extra edge names a texel outside the grid.
    #[error("extra edge {edge} names texel {texel}, but the grid has {texels}")]
    EdgeOutOfRange {
        /// Index into `extra_edges`.
        edge: usize,
        /// The texel named.
        texel: u32,
        /// Texels in the grid.
        texels: usize,
    },
    /// The max-flow graph rejected a capacity; the checks above should make
    /// this impossible, so it indicates a bug here.
    #[error("internal max-flow error: {0}")]
    MaxFlow(#[from] MaxFlowError),
}

/// When [`alpha_expansion`] stops, applied to each connected component of
/// the band on its own (see the module docs).
#[derive(Debug, Clone, PartialEq)]
pub struct ExpansionParams {
    /// Most cycles over all labels. Each cycle tries one expansion per
    /// label; on band-sized problems two or three reach convergence.
    pub max_cycles: usize,
    /// Stop when a full cycle lowers the energy by less than this fraction
    /// of its magnitude at the start of the cycle (0: run until a cycle
    /// changes nothing or `max_cycles` is reached).
    pub min_relative_gain: f64,
}

impl Default for ExpansionParams {
    fn default() -> Self {
        Self {
            max_cycles: 4,
            min_relative_gain: 1e-4,
        }
    }
}

/// Contrast-sensitive Potts weight between two colours: lambda * exp(-|c_p - c_q|² / (2 σ²)) (document; helper for callers).
///
/// Neighbours of similar colour get nearly `lambda`, so label boundaries
/// are cheap only across colour edges (the GrabCut/Boykov–Jolly term).
/// `sigma` is in the colours' units; a typical choice is the root mean
/// square neighbour difference of the image. For `sigma` ≤ 0 (or so small
/// that `2σ²` underflows) the limit is used: `lambda` for equal colours,
/// 0 otherwise. Finite inputs give a finite weight between 0 and `lambda`.
#[must_use]
pub fn contrast_weight(a: [f32; 3], b: [f32; 3], lambda: f32, sigma: f32) -> f32 {
    let d2: f32 = a.iter().zip(&b).map(|(x, y)| (x - y) * (x - y)).sum();
    let s2 = 2.0 * sigma * sigma;
    if sigma > 0.0 && s2 > 0.0 {
        lambda * (-d2 / s2).exp()
    } else if d2 == 0.0 {
        lambda
    } else {
        0.0
    }
}

/// The `right` and `down` weight arrays of [`GridProblem`] from a row-major
/// colour image by [`contrast_weight`]; entries of the last column
/// (`right`) and last row (`down`) are 0.
pub fn contrast_weights(
    width: u32,
    height: u32,
    colours: &[[f32; 3]],
    lambda: f32,
    sigma: f32,
) -> Result<(Vec<f32>, Vec<f32>), GraphCutError> {
    let w = width as usize;
    let n = texel_count(width, height)?;
    if colours.len() != n {
        return Err(GraphCutError::SizeMismatch {
            what: "colours",
            expected: n,
            found: colours.len(),
        });
    }
    let mut right = vec![0.0; n];
    let mut down = vec![0.0; n];
    for (p, &c) in colours.iter().enumerate() {
        if p % w + 1 < w {
            right[p] = contrast_weight(c, colours[p + 1], lambda, sigma);
        }
        if p + w < n {
            down[p] = contrast_weight(c, colours[p + w], lambda, sigma);
        }
    }
    Ok((right, down))
}

/// A Potts labelling problem on a grid, restricted to a mask (see the module docs).
#[derive(Debug, Clone, Copy)]
pub struct GridProblem<'a> {
    /// Grid width in texels.
    pub width: u32,
    /// Grid height in texels.
    pub height: u32,
    /// The candidate label set, e.g. `[1, 2, 5]`. A label listed twice uses
    /// its first cost column.
    pub labels: &'a [u8],
    /// data cost per texel per candidate label index: costs[p * labels.len() + k]; only read for masked texels
    pub costs: &'a [f32],
    /// Per texel, true = free to change; false = fixed neighbour.
    pub mask: &'a [bool],
    /// horizontal weights w(p, p+1): length width*height (last column ignored); vertical w(p, p+width): length width*height (last row ignored)
    ///
    /// Weights are read only for pairs with at least one masked texel.
    pub right: &'a [f32],
    /// Vertical weights w(p, p + width), length `width * height` (last row ignored).
    pub down: &'a [f32],
    /// Extra neighbour pairs `(p, q, w)`, e.g. across UV chart seams; all
    /// are checked, and count like grid pairs when p or q is masked.
    pub extra_edges: &'a [(u32, u32, f32)],
}

/// Texels in a `width × height` grid; texel and node indices are `u32`
/// (as in [`GridProblem::extra_edges`]), with `u32::MAX` kept as a marker.
fn texel_count(width: u32, height: u32) -> Result<usize, GraphCutError> {
    let n = u64::from(width) * u64::from(height);
    if n >= u64::from(u32::MAX) {
        return Err(GraphCutError::GridTooLarge { width, height });
    }
    Ok(n as usize)
}

/// A checked problem: sizes, labels, costs and weights touching the mask.
struct Checked {
    /// Texels.
    n: usize,
    /// Candidate labels.
    k: usize,
    /// Label value → its first index in `labels`, or [`NOT_CANDIDATE`].
    index_of: [u32; 256],
    /// Masked texels in increasing order.
    masked: Vec<u32>,
    split: Split,
}

fn check_len(what: &'static str, found: usize, expected: usize) -> Result<(), GraphCutError> {
    if found == expected {
        Ok(())
    } else {
        Err(GraphCutError::SizeMismatch {
            what,
            expected,
            found,
        })
    }
}

fn check_weight(what: &'static str, index: usize, value: f32) -> Result<(), GraphCutError> {
    if !value.is_finite() {
        Err(GraphCutError::NonFinite { what, index })
    } else if value < 0.0 {
        Err(GraphCutError::NegativeWeight { what, index, value })
    } else {
        Ok(())
    }
}

impl Checked {
    fn new(p: &GridProblem, current: &[u8], split: Split) -> Result<Checked, GraphCutError> {
        let Split { par_min, chunk } = split;
        let n = texel_count(p.width, p.height)?;
        let k = p.labels.len();
        check_len("current", current.len(), n)?;
        check_len("mask", p.mask.len(), n)?;
        check_len("right", p.right.len(), n)?;
        check_len("down", p.down.len(), n)?;
        if k == 0 {
            return Err(GraphCutError::NoLabels);
        }
        if k >= NOT_CANDIDATE as usize {
            return Err(GraphCutError::SizeMismatch {
                what: "labels",
                expected: NOT_CANDIDATE as usize - 1,
                found: k,
            });
        }
        let Some(nk) = n.checked_mul(k) else {
            return Err(GraphCutError::SizeMismatch {
                what: "costs",
                expected: usize::MAX,
                found: p.costs.len(),
            });
        };
        check_len("costs", p.costs.len(), nk)?;
        let mut index_of = [NOT_CANDIDATE; 256];
        for (c, &l) in p.labels.iter().enumerate().rev() {
            // Reverse order leaves the first occurrence. `k` fits in u32
            // (checked above), so `c` does.
            index_of[l as usize] = c as u32;
        }
        for (e, &(a, b, w)) in p.extra_edges.iter().enumerate() {
            for t in [a, b] {
                if t as usize >= n {
                    return Err(GraphCutError::EdgeOutOfRange {
                        edge: e,
                        texel: t,
                        texels: n,
                    });
                }
            }
            check_weight("extra_edges", e, w)?;
        }
        let masked: Vec<u32> = if n >= par_min {
            p.mask
                .par_chunks(chunk)
                .enumerate()
                .flat_map_iter(|(c, ch)| {
                    ch.iter()
                        .enumerate()
                        .filter(|&(_, &m)| m)
                        .map(move |(i, _)| (c * chunk + i) as u32)
                })
                .collect()
        } else {
            (0..n as u32).filter(|&t| p.mask[t as usize]).collect()
        };
        let w = p.width as usize;
        let check = |chunk: &[u32]| -> Result<(), GraphCutError> {
            for &t in chunk {
                let t = t as usize;
                let label = current[t];
                if index_of[label as usize] == NOT_CANDIDATE {
                    return Err(GraphCutError::LabelNotCandidate { texel: t, label });
                }
                for (c, &v) in p.costs[t * k..(t + 1) * k].iter().enumerate() {
                    if !v.is_finite() {
                        return Err(GraphCutError::NonFinite {
                            what: "costs",
                            index: t * k + c,
                        });
                    }
                }
                // Every grid weight touching a masked texel.
                let x = t % w;
                if x + 1 < w {
                    check_weight("right", t, p.right[t])?;
                }
                if x > 0 {
                    check_weight("right", t - 1, p.right[t - 1])?;
                }
                if t + w < n {
                    check_weight("down", t, p.down[t])?;
                }
                if t >= w {
                    check_weight("down", t - w, p.down[t - w])?;
                }
            }
            Ok(())
        };
        // The first error in texel order, whichever thread finds it.
        let first_error = if masked.len() >= par_min {
            masked
                .par_chunks(chunk)
                .map(check)
                .find_first(Result::is_err)
        } else {
            masked.chunks(chunk).map(check).find(Result::is_err)
        };
        if let Some(Err(e)) = first_error {
            return Err(e);
        }
        Ok(Checked {
            n,
            k,
            index_of,
            masked,
            split,
        })
    }

    /// Cost column of label value `l` (a candidate).
    fn col(&self, l: u8) -> usize {
        self.index_of[l as usize] as usize
    }

    /// The energy of `labels` (see the module docs), summed in `f64` by
    /// chunks of [`Split::chunk`] masked texels whose sums are added in order, on
    /// one thread or several alike, so [`energy`] and [`alpha_expansion`]
    /// agree exactly.
    fn energy(&self, p: &GridProblem, labels: &[u8]) -> f64 {
        let w = p.width as usize;
        let n = self.n;
        let part = |chunk: &[u32]| -> f64 {
            let mut e = 0.0f64;
            for &t in chunk {
                let t = t as usize;
                let l = labels[t];
                e += f64::from(p.costs[t * self.k + self.col(l)]);
                // Right and down pairs once each; left and up only when that
                // neighbour is fixed (a masked one counts them as its own).
                let x = t % w;
                if x + 1 < w && labels[t + 1] != l {
                    e += f64::from(p.right[t]);
                }
                if t + w < n && labels[t + w] != l {
                    e += f64::from(p.down[t]);
                }
                if x > 0 && !p.mask[t - 1] && labels[t - 1] != l {
                    e += f64::from(p.right[t - 1]);
                }
                if t >= w && !p.mask[t - w] && labels[t - w] != l {
                    e += f64::from(p.down[t - w]);
                }
            }
            e
        };
        let Split { par_min, chunk } = self.split;
        let parts: Vec<f64> = if self.masked.len() >= par_min {
            self.masked.par_chunks(chunk).map(part).collect()
        } else {
            self.masked.chunks(chunk).map(part).collect()
        };
        let mut e: f64 = parts.iter().sum();
        for &(a, b, wt) in p.extra_edges {
            let (a, b) = (a as usize, b as usize);
            if (p.mask[a] || p.mask[b]) && labels[a] != labels[b] {
                e += f64::from(wt);
            }
        }
        e
    }
}

/// The energy of labelling `current` (see the module docs).
///
/// Costs are read only for masked texels, weights only for pairs touching
/// the mask; unmasked texels may hold any label.
pub fn energy(p: &GridProblem, current: &[u8]) -> Result<f64, GraphCutError> {
    energy_with(p, current, Split::DEFAULT)
}

fn energy_with(p: &GridProblem, current: &[u8], split: Split) -> Result<f64, GraphCutError> {
    let c = Checked::new(p, current, split)?;
    Ok(c.energy(p, current))
}

/// Calls `f(v, texel, [left, right, up, down])` for the nodes `range`
/// (node v is texel `masked[v]`, increasing), with the node of each grid
/// neighbour or [`NONE`] where that neighbour is fixed or off the grid.
/// Two cursors that only move forward stand in for a texel → node map.
fn for_each_node(
    masked: &[u32],
    w: usize,
    n: usize,
    range: Range<usize>,
    mut f: impl FnMut(usize, usize, [u32; 4]),
) {
    let Some(&first) = masked.get(range.start) else {
        return;
    };
    let m = masked.len();
    let first = first as usize;
    let mut up = masked.partition_point(|&t| (t as usize) + w < first);
    let mut down = masked.partition_point(|&t| (t as usize) < first + w);
    for v in range {
        let t = masked[v] as usize;
        let x = t % w;
        let left = if x > 0 && v > 0 && masked[v - 1] as usize == t - 1 {
            (v - 1) as u32
        } else {
            NONE
        };
        let right = if x + 1 < w && v + 1 < m && masked[v + 1] as usize == t + 1 {
            (v + 1) as u32
        } else {
            NONE
        };
        let mut above = NONE;
        if t >= w {
            while up < m && (masked[up] as usize) < t - w {
                up += 1;
            }
            if up < m && masked[up] as usize == t - w {
                above = up as u32;
            }
        }
        let mut below = NONE;
        if t + w < n {
            while down < m && (masked[down] as usize) < t + w {
                down += 1;
            }
            if down < m && masked[down] as usize == t + w {
                below = down as u32;
            }
        }
        f(v, t, [left, right, above, below]);
    }
}

/// The energy restated over the masked texels as nodes (node v = the v-th
/// masked texel): data terms with the fixed neighbours folded in, and the
/// pairs `(a, b, w)` between masked texels with a positive weight, a < b.
struct Terms {
    /// Per node, `unary[node * k + c]`: cost of candidate index c.
    unary: Vec<f64>,
    pairs: Vec<(u32, u32, f32)>,
}

impl Terms {
    fn new(p: &GridProblem, c: &Checked, current: &[u8]) -> Terms {
        let (k, n, w) = (c.k, c.n, p.width as usize);
        let m = c.masked.len();
        // A pair with a fixed end charges w to every candidate but that end's label.
        let fixed = |row: &mut [f64], label: u8, wt: f32| {
            for (cost, &l) in row.iter_mut().zip(p.labels) {
                if l != label {
                    *cost += f64::from(wt);
                }
            }
        };
        // Rows and right/down pairs of one chunk of nodes.
        let build = |(ci, rows): (usize, &mut [f64])| -> Vec<(u32, u32, f32)> {
            let v0 = ci * c.split.chunk;
            let v1 = v0 + rows.len() / k;
            let mut pairs = Vec::with_capacity(2 * (v1 - v0));
            for_each_node(&c.masked, w, n, v0..v1, |v, t, [l, r, u, d]| {
                let row = &mut rows[(v - v0) * k..(v - v0 + 1) * k];
                for (x, &cost) in row.iter_mut().zip(&p.costs[t * k..(t + 1) * k]) {
                    *x = f64::from(cost);
                }
                let x = t % w;
                // Right and down: a pair when that neighbour is masked.
                let ahead = [(x + 1 < w, r, t + 1), (t + w < n, d, t + w)];
                for (i, (exists, node, q)) in ahead.into_iter().enumerate() {
                    let wt = if i == 0 { p.right[t] } else { p.down[t] };
                    if exists && wt != 0.0 {
                        if node == NONE {
                            fixed(row, current[q], wt);
                        } else {
                            pairs.push((v as u32, node, wt));
                        }
                    }
                }
                // Left and up only when fixed: a masked neighbour lists
                // the pair as its own right or down pair.
                if x > 0 && l == NONE {
                    fixed(row, current[t - 1], p.right[t - 1]);
                }
                if t >= w && u == NONE {
                    fixed(row, current[t - w], p.down[t - w]);
                }
            });
            pairs
        };
        let mut unary = vec![0.0f64; m * k];
        let Split { par_min, chunk } = c.split;
        let chunks: Vec<Vec<(u32, u32, f32)>> = if m >= par_min {
            unary
                .par_chunks_mut(chunk * k)
                .enumerate()
                .map(build)
                .collect()
        } else {
            unary.chunks_mut(chunk * k).enumerate().map(build).collect()
        };
        let mut pairs = Vec::with_capacity(chunks.iter().map(Vec::len).sum());
        for ch in chunks {
            pairs.extend(ch);
        }
        for &(a, b, wt) in p.extra_edges {
            if wt == 0.0 || a == b {
                continue;
            }
            let (na, nb) = (
                c.masked.binary_search(&a).ok(),
                c.masked.binary_search(&b).ok(),
            );
            match (na, nb) {
                (None, None) => {}
                (Some(va), None) => {
                    fixed(&mut unary[va * k..(va + 1) * k], current[b as usize], wt)
                }
                (None, Some(vb)) => {
                    fixed(&mut unary[vb * k..(vb + 1) * k], current[a as usize], wt)
                }
                (Some(va), Some(vb)) => pairs.push((va.min(vb) as u32, va.max(vb) as u32, wt)),
            }
        }
        Terms { unary, pairs }
    }
}
/// The nodes grouped by connected component of the pairs: after the fixed
/// neighbours are folded in, components share no term, so each is an
/// independent problem.
struct Components {
    /// Nodes, component by component.
    order: Vec<u32>,
    /// Component i is `order[start[i]..start[i + 1]]`.
    start: Vec<usize>,
    /// Per node: its component and its index within it.
    comp: Vec<u32>,
    local: Vec<u32>,
}

impl Components {
    fn new(m: usize, pairs: &[(u32, u32, f32)]) -> Components {
        // Union-find with path halving and union by size.
        let mut parent: Vec<u32> = (0..m as u32).collect();
        let mut size = vec![1u32; m];
        let find = |parent: &mut [u32], mut x: u32| {
            while parent[x as usize] != x {
                let g = parent[parent[x as usize] as usize];
                parent[x as usize] = g;
                x = g;
            }
            x
        };
        for &(a, b, _) in pairs {
            let (mut ra, mut rb) = (find(&mut parent, a), find(&mut parent, b));
            if ra != rb {
                if size[ra as usize] < size[rb as usize] {
                    std::mem::swap(&mut ra, &mut rb);
                }
                parent[rb as usize] = ra;
                size[ra as usize] += size[rb as usize];
            }
        }
        // Components are numbered in order of their first node. `comp` of a
        // root is set when its component's first node is met, which is
        // never after the root itself; other nodes are never roots.
        let mut comp = vec![NONE; m];
        let mut start = vec![0usize];
        let mut count = 0u32;
        for v in 0..m as u32 {
            let r = find(&mut parent, v);
            if comp[r as usize] == NONE {
                comp[r as usize] = count;
                count += 1;
                start.push(0);
            }
            let c = comp[r as usize];
            comp[v as usize] = c;
            start[c as usize + 1] += 1;
        }
        for i in 0..count as usize {
            start[i + 1] += start[i];
        }
        let mut cursor = start.clone();
        let mut order = vec![0u32; m];
        let mut local = vec![0u32; m];
        for v in 0..m {
            let c = comp[v] as usize;
            order[cursor[c]] = v as u32;
            local[v] = (cursor[c] - start[c]) as u32;
            cursor[c] += 1;
        }
        Components {
            order,
            start,
            comp,
            local,
        }
    }

    fn count(&self) -> usize {
        self.start.len() - 1
    }

    fn nodes(&self, i: usize) -> &[u32] {
        &self.order[self.start[i]..self.start[i + 1]]
    }
}

/// One component's energy in local node numbering, with adjacency for
/// evaluating moves.
struct Model {
    k: usize,
    /// Per node, `unary[node * k + c]`: cost of candidate index c.
    unary: Vec<f64>,
    /// Pairs `(a, b, w)` of nodes with a positive weight, a < b.
    pairs: Vec<(u32, u32, f32)>,
    /// Pairs by node: `adj[adj_first[v]..adj_first[v + 1]]` = (other node, weight).
    adj_first: Vec<u32>,
    adj: Vec<(u32, f32)>,
    /// Size of the energy's terms, the scale of its rounding noise.
    magnitude: f64,
}

impl Model {
    fn new(k: usize, unary: Vec<f64>, pairs: Vec<(u32, u32, f32)>) -> Model {
        let m = unary.len() / k.max(1);
        let mut adj_first = vec![0u32; m + 1];
        for &(a, b, _) in &pairs {
            adj_first[a as usize + 1] += 1;
            adj_first[b as usize + 1] += 1;
        }
        for v in 0..m {
            adj_first[v + 1] += adj_first[v];
        }
        let mut cursor = adj_first.clone();
        let mut adj = vec![(0u32, 0.0f32); 2 * pairs.len()];
        for &(a, b, wt) in &pairs {
            adj[cursor[a as usize] as usize] = (b, wt);
            cursor[a as usize] += 1;
            adj[cursor[b as usize] as usize] = (a, wt);
            cursor[b as usize] += 1;
        }
        let magnitude = unary.iter().map(|v| v.abs()).sum::<f64>()
            + pairs.iter().map(|pr| f64::from(pr.2)).sum::<f64>();
        Model {
            k,
            unary,
            pairs,
            adj_first,
            adj,
            magnitude,
        }
    }

    fn unary(&self, v: usize, c: u32) -> f64 {
        self.unary[v * self.k + c as usize]
    }

    /// The pairs of node v as (other node, weight).
    fn neighbours(&self, v: usize) -> &[(u32, f32)] {
        &self.adj[self.adj_first[v] as usize..self.adj_first[v + 1] as usize]
    }

    /// Energy of labels `lab` (candidate indices per node).
    fn energy(&self, lab: &[u32]) -> f64 {
        let data: f64 = lab.iter().enumerate().map(|(v, &l)| self.unary(v, l)).sum();
        let pairs: f64 = self
            .pairs
            .iter()
            .filter(|&&(a, b, _)| lab[a as usize] != lab[b as usize])
            .map(|&(_, _, wt)| f64::from(wt))
            .sum();
        data + pairs
    }
}

/// Buffers reused by every expansion move.
struct Workspace {
    /// One node per component node and one edge pair per model pair (ids in
    /// pair order), built once; each move only rewrites capacities.
    graph: Graph,
    /// Nodes the move switches, and a flag per node.
    switched: Vec<u32>,
    is_switched: Vec<bool>,
    /// [`Split::par_min`].
    par_min: usize,
}

impl Workspace {
    fn new(model: &Model, m: usize, par_min: usize) -> Result<Workspace, GraphCutError> {
        let mut graph = Graph::new(m, model.pairs.len());
        graph.set_parallel_min(par_min);
        for &(a, b, _) in &model.pairs {
            graph.add_edge(a as usize, b as usize, 0.0, 0.0)?;
        }
        Ok(Workspace {
            graph,
            switched: Vec::new(),
            is_switched: vec![false; m],
            par_min,
        })
    }
}

/// A finite `f64` to the nearest finite `f32` capacity (see [`crate::maxflow`]).
fn cap(x: f64) -> f32 {
    x.clamp(-f64::from(f32::MAX), f64::from(f32::MAX)) as f32
}

/// Tries the expansion of candidate index `alpha` from labels `lab` (per
/// node); applies it and returns the energy change when that is a real
/// decrease.
fn expansion_move(
    model: &Model,
    alpha: u32,
    lab: &mut [u32],
    ws: &mut Workspace,
) -> Result<Option<f64>, GraphCutError> {
    let par = lab.len() >= ws.par_min;
    let lab_now: &[u32] = lab;
    let (caps, tr) = ws.graph.capacities_mut();
    // Net terminal capacity, keeping cost minus switching cost (positive
    // pulls towards the source = switch), node by node so that chunks can
    // run in parallel. Nodes already α are fixed: no terminal link and
    // (below) no capacity on their pairs, so they sit isolated on the sink
    // side. A pair adds w to the keeping cost of its non-α end when the
    // other end is α, and to that of its larger end b when the two differ
    // (the a ≠ b case of the module docs).
    let pull = |(v, t): (usize, &mut f32)| -> bool {
        let l = lab_now[v];
        if l == alpha {
            *t = 0.0;
            return false;
        }
        let mut g = model.unary(v, l) - model.unary(v, alpha);
        for &(u, wt) in model.neighbours(v) {
            let lu = lab_now[u as usize];
            if lu == alpha || (lu != l && v > u as usize) {
                g += f64::from(wt);
            }
        }
        *t = cap(g);
        *t > 0.0
    };
    let any_pull = if par {
        tr.par_iter_mut()
            .enumerate()
            .map(pull)
            .reduce(|| false, |a, b| a || b)
    } else {
        // Not `any`: every node's capacity must be written.
        let mut any = false;
        for vt in tr.iter_mut().enumerate() {
            any |= pull(vt);
        }
        any
    };
    if !any_pull {
        // Nothing is linked to the source, so the canonical cut switches nothing.
        return Ok(None);
    }
    let edge = |(&(a, b, wt), c): (&(u32, u32, f32), &mut [f32; 2])| {
        let (la, lb) = (lab_now[a as usize], lab_now[b as usize]);
        *c = if la == alpha || lb == alpha {
            [0.0, 0.0]
        } else if la == lb {
            [wt, wt]
        } else {
            // w − w·y_b + w·(1 − y_a)·y_b: the arc b → a charges w when b
            // switches without a.
            [0.0, wt]
        };
    };
    if par {
        model
            .pairs
            .par_iter()
            .zip(caps.par_iter_mut())
            .for_each(edge);
    } else {
        model.pairs.iter().zip(caps.iter_mut()).for_each(edge);
    }
    ws.graph.maxflow();

    let graph = &ws.graph;
    let switches = |v: &usize| lab_now[*v] != alpha && graph.is_source_side(*v);
    ws.switched.clear();
    if par {
        ws.switched.par_extend(
            (0..lab_now.len())
                .into_par_iter()
                .filter(switches)
                .map(|v| v as u32),
        );
    } else {
        ws.switched
            .extend((0..lab_now.len()).filter(switches).map(|v| v as u32));
    }
    for &v in &ws.switched {
        ws.is_switched[v as usize] = true;
    }
    // The move's energy change, recounted in f64 from the model rather than
    // read off the f32 flow.
    let mut delta = 0.0f64;
    for &v in &ws.switched {
        let vu = v as usize;
        delta += model.unary(vu, alpha) - model.unary(vu, lab[vu]);
        for &(q, wt) in model.neighbours(vu) {
            let qu = q as usize;
            let wt = f64::from(wt);
            let before = if lab[vu] != lab[qu] { wt } else { 0.0 };
            if ws.is_switched[qu] {
                // Both end at α; count the pair once.
                if q > v {
                    delta -= before;
                }
            } else {
                let after = if lab[qu] != alpha { wt } else { 0.0 };
                delta += after - before;
            }
        }
    }
    let improves = delta < -1e-12 * model.magnitude;
    for &v in &ws.switched {
        ws.is_switched[v as usize] = false;
        if improves {
            lab[v as usize] = alpha;
        }
    }
    Ok(improves.then_some(delta))
}

/// The label an isolated texel (one without pairs) ends with: its
/// expansions reduce to taking each label in turn when that is clearly
/// cheaper, and one cycle reaches the cheapest.
fn cheapest(row: &[f64], alphas: &[u32], mut l: u32, params: &ExpansionParams) -> u32 {
    if params.max_cycles == 0 {
        return l;
    }
    let tol = 1e-12 * row.iter().map(|x| x.abs()).sum::<f64>();
    for &alpha in alphas {
        if row[alpha as usize] - row[l as usize] < -tol {
            l = alpha;
        }
    }
    l
}

/// Cycles of expansion moves over one component, from candidate indices
/// `lab`, until [`ExpansionParams`] says stop; returns the final indices.
fn solve_component(
    model: &Model,
    alphas: &[u32],
    mut lab: Vec<u32>,
    params: &ExpansionParams,
    split: Split,
) -> Result<Vec<u32>, GraphCutError> {
    if model.pairs.is_empty() {
        for (v, l) in lab.iter_mut().enumerate() {
            *l = cheapest(
                &model.unary[v * model.k..(v + 1) * model.k],
                alphas,
                *l,
                params,
            );
        }
        return Ok(lab);
    }
    let mut ws = Workspace::new(model, lab.len(), split.par_min)?;
    // Moves applied so far, and that count when each label was last tried:
    // an expansion tried on an unchanged labelling gives the same answer.
    let mut applied = 0u64;
    let mut tried_at: Vec<Option<u64>> = vec![None; alphas.len()];
    let mut e = model.energy(&lab);
    for _ in 0..params.max_cycles {
        let e_cycle = e;
        let mut changed = false;
        for (slot, &alpha) in tried_at.iter_mut().zip(alphas) {
            if *slot == Some(applied) {
                continue;
            }
            if let Some(delta) = expansion_move(model, alpha, &mut lab, &mut ws)? {
                e += delta;
                applied += 1;
                changed = true;
            }
            *slot = Some(applied);
        }
        if !changed || e_cycle - e < params.min_relative_gain * e_cycle.abs() {
            break;
        }
    }
    Ok(lab)
}

/// Alpha-expansion (Boykov, Veksler, Zabih 2001) starting from `current` (labels of masked texels must be in `labels`; unmasked texels may hold any value). Returns the new labelling (same length) and the final energy. Never increases the energy.
///
/// Unmasked texels are returned unchanged and masked ones only ever get
/// candidate labels. The energy returned is [`energy`] of the labelling
/// returned.
pub fn alpha_expansion(
    p: &GridProblem,
    current: &[u8],
    params: &ExpansionParams,
) -> Result<(Vec<u8>, f64), GraphCutError> {
    alpha_expansion_with(p, current, params, Split::DEFAULT)
}

fn alpha_expansion_with(
    p: &GridProblem,
    current: &[u8],
    params: &ExpansionParams,
    split: Split,
) -> Result<(Vec<u8>, f64), GraphCutError> {
    let checked = Checked::new(p, current, split)?;
    let e_start = checked.energy(p, current);
    let terms = Terms::new(p, &checked, current);
    let m = checked.masked.len();
    let k = checked.k;
    let mut lab: Vec<u32> = checked
        .masked
        .iter()
        .map(|&t| checked.index_of[current[t as usize] as usize])
        .collect();
    // Only first occurrences of repeated labels are expanded.
    let alphas: Vec<u32> = (0..k)
        .filter(|&c| checked.col(p.labels[c]) == c)
        .map(|c| c as u32)
        .collect();

    let comps = Components::new(m, &terms.pairs);
    if comps.count() == 1 {
        // One component: its numbering is the global one; skip the copies.
        let model = Model::new(k, terms.unary, terms.pairs);
        lab = solve_component(&model, &alphas, lab, params, split)?;
    } else {
        // Pairs bucketed by component, in local numbering (which keeps
        // the order, so a < b still holds).
        let mut pair_start = vec![0usize; comps.count() + 1];
        for &(a, _, _) in &terms.pairs {
            pair_start[comps.comp[a as usize] as usize + 1] += 1;
        }
        for i in 0..comps.count() {
            pair_start[i + 1] += pair_start[i];
        }
        let mut cursor = pair_start.clone();
        let mut local_pairs = vec![(0u32, 0u32, 0.0f32); terms.pairs.len()];
        for &(a, b, wt) in &terms.pairs {
            let c = comps.comp[a as usize] as usize;
            local_pairs[cursor[c]] = (comps.local[a as usize], comps.local[b as usize], wt);
            cursor[c] += 1;
        }
        // Isolated texels (common in a band) directly; the other components
        // largest first, so that the big ones do not end up last on one core.
        let mut by_size: Vec<usize> = Vec::new();
        for i in 0..comps.count() {
            match *comps.nodes(i) {
                [v] => {
                    let v = v as usize;
                    lab[v] = cheapest(&terms.unary[v * k..(v + 1) * k], &alphas, lab[v], params);
                }
                _ => by_size.push(i),
            }
        }
        by_size.sort_unstable_by_key(|&i| std::cmp::Reverse(comps.nodes(i).len()));
        let solved: Vec<(usize, Vec<u32>)> = by_size
            .par_iter()
            .map(|&i| {
                let nodes = comps.nodes(i);
                let unary: Vec<f64> = nodes
                    .iter()
                    .flat_map(|&v| {
                        terms.unary[v as usize * k..(v as usize + 1) * k]
                            .iter()
                            .copied()
                    })
                    .collect();
                let start: Vec<u32> = nodes.iter().map(|&v| lab[v as usize]).collect();
                let pairs = local_pairs[pair_start[i]..pair_start[i + 1]].to_vec();
                let model = Model::new(k, unary, pairs);
                solve_component(&model, &alphas, start, params, split).map(|l| (i, l))
            })
            .collect::<Result<_, _>>()?;
        for (i, l) in solved {
            for (&v, &c) in comps.nodes(i).iter().zip(&l) {
                lab[v as usize] = c;
            }
        }
    }

    let mut out = current.to_vec();
    for (&t, &c) in checked.masked.iter().zip(&lab) {
        out[t as usize] = p.labels[c as usize];
    }
    let e_out = checked.energy(p, &out);
    if e_out > e_start {
        // Only reachable through rounding far below the acceptance margin;
        // keep the promise never to raise the energy.
        return Ok((current.to_vec(), e_start));
    }
    Ok((out, e_out))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;
    use proptest::collection::vec;
    use proptest::prelude::*;

    /// Splits every loop over more than 4 items into tasks of 3: the
    /// parallel and chunked paths on test-sized problems.
    const TINY: Split = Split {
        par_min: 4,
        chunk: 3,
    };

    /// A problem owning its data.
    #[derive(Debug, Clone)]
    struct Owned {
        width: u32,
        height: u32,
        labels: Vec<u8>,
        costs: Vec<f32>,
        mask: Vec<bool>,
        right: Vec<f32>,
        down: Vec<f32>,
        extra: Vec<(u32, u32, f32)>,
    }

    impl Owned {
        /// Every texel free, zero costs, uniform weights.
        fn uniform(width: u32, height: u32, labels: &[u8], w: f32) -> Owned {
            let n = (width * height) as usize;
            Owned {
                width,
                height,
                labels: labels.to_vec(),
                costs: vec![0.0; n * labels.len()],
                mask: vec![true; n],
                right: vec![w; n],
                down: vec![w; n],
                extra: Vec::new(),
            }
        }

        fn problem(&self) -> GridProblem<'_> {
            GridProblem {
                width: self.width,
                height: self.height,
                labels: &self.labels,
                costs: &self.costs,
                mask: &self.mask,
                right: &self.right,
                down: &self.down,
                extra_edges: &self.extra,
            }
        }

        fn set_costs(&mut self, t: usize, c: &[f32]) {
            let k = self.labels.len();
            self.costs[t * k..(t + 1) * k].copy_from_slice(c);
        }

        fn solve(&self, start: &[u8]) -> (Vec<u8>, f64) {
            alpha_expansion(&self.problem(), start, &ExpansionParams::default())
                .expect("valid problem")
        }
    }

    /// The energy straight from its definition: every grid pair and extra
    /// pair with a masked end, every masked texel's cost.
    fn reference_energy(o: &Owned, l: &[u8]) -> f64 {
        let (w, h) = (o.width as usize, o.height as usize);
        let k = o.labels.len();
        let col = |v: u8| o.labels.iter().position(|&x| x == v).expect("candidate");
        let mut e = 0.0;
        let mut pair = |a: usize, b: usize, wt: f32| {
            if (o.mask[a] || o.mask[b]) && l[a] != l[b] {
                e += f64::from(wt);
            }
        };
        for y in 0..h {
            for x in 0..w {
                let p = y * w + x;
                if x + 1 < w {
                    pair(p, p + 1, o.right[p]);
                }
                if y + 1 < h {
                    pair(p, p + w, o.down[p]);
                }
            }
        }
        for &(a, b, wt) in &o.extra {
            pair(a as usize, b as usize, wt);
        }
        for (p, &lp) in l.iter().enumerate() {
            if o.mask[p] {
                e += f64::from(o.costs[p * k + col(lp)]);
            }
        }
        e
    }

    /// Distinct candidate labels.
    fn distinct(labels: &[u8]) -> Vec<u8> {
        let mut d: Vec<u8> = Vec::new();
        for &l in labels {
            if !d.contains(&l) {
                d.push(l);
            }
        }
        d
    }

    /// Lowest energy over all labellings of the masked texels.
    fn brute_optimum(o: &Owned, start: &[u8]) -> f64 {
        let free: Vec<usize> = (0..start.len()).filter(|&t| o.mask[t]).collect();
        let d = distinct(&o.labels);
        let mut l = start.to_vec();
        let mut best = f64::INFINITY;
        let total = d.len().pow(free.len() as u32);
        for code in 0..total {
            let mut c = code;
            for &t in &free {
                l[t] = d[c % d.len()];
                c /= d.len();
            }
            best = best.min(reference_energy(o, &l));
        }
        best
    }

    /// Lowest energy over all alpha-expansions of `l`.
    fn best_expansion(o: &Owned, l: &[u8], alpha: u8) -> f64 {
        let free: Vec<usize> = (0..l.len())
            .filter(|&t| o.mask[t] && l[t] != alpha)
            .collect();
        let mut best = f64::INFINITY;
        for set in 0u32..1 << free.len() {
            let mut m = l.to_vec();
            for (i, &t) in free.iter().enumerate() {
                if set >> i & 1 == 1 {
                    m[t] = alpha;
                }
            }
            best = best.min(reference_energy(o, &m));
        }
        best
    }

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() <= 1e-6 * (1.0 + b.abs())
    }

    #[test]
    fn single_outlier_is_smoothed_only_when_links_are_strong() {
        let mut o = Owned::uniform(5, 1, &[1, 2], 2.0);
        for t in 0..5 {
            o.set_costs(t, &[0.0, 5.0]);
        }
        o.set_costs(2, &[1.0, 0.0]);
        let start = [1, 1, 2, 1, 1];
        // Strong links: the outlier pays 1 to join its neighbours, less than 2 × 2.
        let (out, e) = o.solve(&start);
        assert_eq!(out, vec![1; 5]);
        assert!(close(e, 1.0), "{e}");
        // From the worst start the answer is the same.
        let (out, e) = o.solve(&[2; 5]);
        assert_eq!(out, vec![1; 5]);
        assert!(close(e, 1.0), "{e}");
        // Weak links: keeping the outlier costs 2 × 0.2 < 1.
        o.right = vec![0.2; 5];
        let (out, e) = o.solve(&start);
        assert_eq!(out, start.to_vec());
        assert!(close(e, 0.4), "{e}");
        let (out, _) = o.solve(&[1; 5]);
        assert_eq!(out, start.to_vec());
    }

    #[test]
    fn fixed_neighbours_pull_a_free_texel() {
        let mut o = Owned::uniform(3, 3, &[1, 5], 0.5);
        o.mask = vec![false; 9];
        o.mask[4] = true;
        o.set_costs(4, &[0.0, 1.0]);
        let mut start = [5u8; 9];
        start[4] = 1;
        // Label 1 pays 4 × 0.5 for its fixed neighbours, label 5 its cost 1.
        let (out, e) = o.solve(&start);
        assert_eq!(out, vec![5; 9]);
        assert!(close(e, 1.0), "{e}");
        o.right = vec![0.1; 9];
        o.down = vec![0.1; 9];
        let (out, e) = o.solve(&[5; 9]);
        assert_eq!(out[4], 1);
        assert!(close(e, 0.4), "{e}");
        // Fixed neighbours with a non-candidate label charge every candidate.
        o.right = vec![0.5; 9];
        o.down = vec![0.5; 9];
        let mut start = [7u8; 9];
        start[4] = 5;
        let (out, e) = o.solve(&start);
        assert_eq!(out[4], 1);
        assert!(close(e, 2.0), "{e}");
        assert!(out.iter().enumerate().all(|(t, &l)| t == 4 || l == 7));
    }

    #[test]
    fn strong_data_terms_win_over_weak_links() {
        let mut o = Owned::uniform(2, 2, &[4, 5, 6], 1.0);
        for t in 0..4 {
            let mut c = [10.0; 3];
            c[t % 3] = 0.0;
            o.set_costs(t, &c);
        }
        let (out, e) = o.solve(&[4; 4]);
        assert_eq!(out, vec![4, 5, 6, 4]);
        // All four grid pairs differ.
        assert!(close(e, 4.0), "{e}");
    }

    #[test]
    fn extra_edges_join_far_texels() {
        let mut o = Owned::uniform(5, 1, &[1, 2], 0.0);
        o.set_costs(0, &[0.0, 10.0]);
        o.set_costs(4, &[1.0, 0.0]);
        let start = [1, 1, 1, 1, 2];
        let (out, e) = o.solve(&start);
        assert_eq!(out, start.to_vec());
        assert!(close(e, 0.0), "{e}");
        // A seam edge between the ends pulls texel 4 to texel 0's label.
        o.extra = vec![(0, 4, 5.0)];
        let (out, e) = o.solve(&start);
        assert_eq!(out, vec![1; 5]);
        assert!(close(e, 1.0), "{e}");
        // Also when texel 0 is a fixed neighbour.
        o.mask[0] = false;
        let (out, e) = o.solve(&start);
        assert_eq!(out, vec![1; 5]);
        assert!(close(e, 1.0), "{e}");
        // Both ends fixed: a constant, left out of the energy.
        o.mask[4] = false;
        assert!(close(energy(&o.problem(), &start).expect("valid"), 0.0));
    }

    #[test]
    fn repeated_labels_use_their_first_cost_column() {
        let mut o = Owned::uniform(1, 1, &[2, 2, 3], 0.0);
        o.set_costs(0, &[5.0, -100.0, 1.0]);
        let (out, e) = o.solve(&[2]);
        assert_eq!(out, vec![3]);
        assert!(close(e, 1.0), "{e}");
        assert!(close(energy(&o.problem(), &[2]).expect("valid"), 5.0));
    }

    #[test]
    fn nothing_to_do_returns_the_input() {
        let mut o = Owned::uniform(3, 2, &[1, 2], 1.0);
        o.set_costs(0, &[3.0, 0.0]);
        let start = [1, 2, 1, 2, 1, 2];
        let e0 = energy(&o.problem(), &start).expect("valid");
        let none = ExpansionParams {
            max_cycles: 0,
            ..ExpansionParams::default()
        };
        assert_eq!(
            alpha_expansion(&o.problem(), &start, &none),
            Ok((start.to_vec(), e0))
        );
        o.mask = vec![false; 6];
        let (out, e) = o.solve(&start);
        assert_eq!(out, start.to_vec());
        assert_eq!(e, 0.0);
        let empty = Owned::uniform(0, 4, &[1], 1.0);
        assert_eq!(empty.solve(&[]), (Vec::new(), 0.0));
    }

    #[test]
    fn contrast_weight_follows_the_gaussian() {
        let a = [0.2, 0.4, 0.6];
        assert_eq!(contrast_weight(a, a, 3.0, 0.1), 3.0);
        let b = [1.2, 0.4, 0.6];
        let w = contrast_weight(a, b, 2.0, 1.0);
        assert!((w - 2.0 * (-0.5f32).exp()).abs() < 1e-6, "{w}");
        // Degenerate sigma: the limit.
        assert_eq!(contrast_weight(a, a, 2.0, 0.0), 2.0);
        assert_eq!(contrast_weight(a, b, 2.0, 0.0), 0.0);
        assert_eq!(contrast_weight(a, b, 2.0, -1.0), 0.0);
        assert_eq!(contrast_weight(a, b, 2.0, 1e-30), 0.0);

        let colours = [[0.0; 3], [0.0; 3], [1.0, 0.0, 0.0], [0.0; 3]];
        let (right, down) = contrast_weights(2, 2, &colours, 1.0, 1.0).expect("sizes");
        let far = (-0.5f32).exp();
        assert_eq!(right, vec![1.0, 0.0, far, 0.0]);
        assert_eq!(down, vec![far, 1.0, 0.0, 0.0]);
        assert!(matches!(
            contrast_weights(2, 2, &colours[..3], 1.0, 1.0),
            Err(GraphCutError::SizeMismatch {
                what: "colours",
                ..
            })
        ));
    }

    #[test]
    fn bad_problems_are_rejected() {
        let good = Owned::uniform(2, 2, &[1, 2], 1.0);
        let start = [1u8; 4];
        let params = ExpansionParams::default();
        let both = |o: &Owned, l: &[u8]| {
            let e = energy(&o.problem(), l).err();
            let a = alpha_expansion(&o.problem(), l, &params).err();
            assert_eq!(e, a);
            e
        };
        assert_eq!(both(&good, &start), None);
        assert_eq!(
            both(&good, &start[..3]),
            Some(GraphCutError::SizeMismatch {
                what: "current",
                expected: 4,
                found: 3
            })
        );
        for what in ["costs", "mask", "right", "down"] {
            let mut o = good.clone();
            match what {
                "costs" => o.costs.push(0.0),
                "mask" => o.mask.push(true),
                "right" => o.right.pop().map(drop).expect("non-empty"),
                _ => o.down.pop().map(drop).expect("non-empty"),
            }
            assert!(
                matches!(both(&o, &start), Some(GraphCutError::SizeMismatch { what: w, .. }) if w == what),
                "{what}"
            );
        }
        let mut o = good.clone();
        o.labels.clear();
        o.costs.clear();
        assert_eq!(both(&o, &start), Some(GraphCutError::NoLabels));
        assert_eq!(
            both(&good, &[1, 1, 4, 1]),
            Some(GraphCutError::LabelNotCandidate { texel: 2, label: 4 })
        );
        // A free texel's non-finite cost is an error, a fixed texel's is unread.
        let mut o = good.clone();
        o.costs[5] = f32::NAN;
        assert_eq!(
            both(&o, &start),
            Some(GraphCutError::NonFinite {
                what: "costs",
                index: 5
            })
        );
        o.mask[2] = false;
        assert_eq!(both(&o, &start), None);
        // Weights: checked where they touch the mask, ignored elsewhere.
        let mut o = good.clone();
        o.right[0] = -1.0;
        assert_eq!(
            both(&o, &start),
            Some(GraphCutError::NegativeWeight {
                what: "right",
                index: 0,
                value: -1.0
            })
        );
        o.mask = vec![false, false, true, true];
        assert_eq!(both(&o, &start), None);
        o.down[1] = f32::INFINITY;
        assert_eq!(
            both(&o, &start),
            Some(GraphCutError::NonFinite {
                what: "down",
                index: 1
            })
        );
        let mut o = good.clone();
        o.right[1] = f32::NAN; // last column: not a pair
        o.down[3] = -5.0; // last row: not a pair
        assert_eq!(both(&o, &start), None);
        let mut o = good.clone();
        o.extra = vec![(0, 3, 1.0), (1, 4, 1.0)];
        assert_eq!(
            both(&o, &start),
            Some(GraphCutError::EdgeOutOfRange {
                edge: 1,
                texel: 4,
                texels: 4
            })
        );
        o.extra = vec![(0, 3, -2.0)];
        assert_eq!(
            both(&o, &start),
            Some(GraphCutError::NegativeWeight {
                what: "extra_edges",
                index: 0,
                value: -2.0
            })
        );
        let mut o = good.clone();
        o.width = 1 << 16;
        o.height = 1 << 16;
        assert_eq!(
            both(&o, &start),
            Some(GraphCutError::GridTooLarge {
                width: 1 << 16,
                height: 1 << 16
            })
        );
    }

    /// The parts a problem strategy draws, as one problem and a start
    /// labelling: labels 3, 7, 9, 11 (the first `k`); a start pick past
    /// the candidates is the first label on a masked texel and an outside
    /// label (200) on a fixed one.
    #[allow(clippy::type_complexity, reason = "the tuple a strategy draws")]
    fn assemble(
        ((width, height, k), costs, mask, right, down, extra, pick): (
            (u32, u32, usize),
            Vec<f32>,
            Vec<bool>,
            Vec<f32>,
            Vec<f32>,
            Vec<(u32, u32, f32)>,
            Vec<usize>,
        ),
    ) -> (Owned, Vec<u8>) {
        let labels = [3u8, 7, 9, 11][..k].to_vec();
        let start = pick
            .iter()
            .zip(&mask)
            .map(|(&c, &m)| match (labels.get(c), m) {
                (Some(&l), _) => l,
                (None, true) => labels[0],
                (None, false) => 200,
            })
            .collect();
        let o = Owned {
            width,
            height,
            labels,
            costs,
            mask,
            right,
            down,
            extra,
        };
        (o, start)
    }

    /// Problems of at most 3×3 texels and 3 labels; fixed texels sometimes
    /// hold a label outside the candidates.
    fn tiny_problem(
        costs: BoxedStrategy<f32>,
        weights: BoxedStrategy<f32>,
    ) -> impl Strategy<Value = (Owned, Vec<u8>)> {
        (1u32..=3, 1u32..=3, 1usize..=3)
            .prop_flat_map(move |(w, h, k)| {
                let n = (w * h) as usize;
                (
                    Just((w, h, k)),
                    vec(costs.clone(), n * k),
                    vec(any::<bool>(), n),
                    vec(weights.clone(), n),
                    vec(weights.clone(), n),
                    vec((0..n as u32, 0..n as u32, weights.clone()), 0..=2),
                    vec(0..=k, n),
                )
            })
            .prop_map(assemble)
    }

    /// The result's basic promises, whatever the input.
    fn check_promises(o: &Owned, start: &[u8], out: &[u8], e: f64) -> Result<f64, TestCaseError> {
        let e0 = energy(&o.problem(), start).expect("valid");
        prop_assert!(e.is_finite());
        prop_assert!(e <= e0, "energy rose: {} -> {}", e0, e);
        prop_assert_eq!(e, energy(&o.problem(), out).expect("valid"));
        prop_assert_eq!(out.len(), start.len());
        for t in 0..out.len() {
            if o.mask[t] {
                prop_assert!(o.labels.contains(&out[t]), "invented label {}", out[t]);
            } else {
                prop_assert_eq!(out[t], start[t], "fixed texel {} changed", t);
            }
        }
        Ok(e0)
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(256))]

        #[test]
        fn expansion_reaches_a_local_optimum_within_the_bound(
            (o, start) in tiny_problem(
                (0.0f32..5.0).boxed(),
                prop_oneof![Just(0.0f32), 0.0f32..3.0].boxed(),
            )
        ) {
            let e0 = energy(&o.problem(), &start).expect("valid");
            let scale = 1.0 + o.costs.iter().map(|c| f64::from(c.abs())).sum::<f64>()
                + o.right.iter().chain(&o.down).map(|&w| f64::from(w)).sum::<f64>()
                + o.extra.iter().map(|e| f64::from(e.2)).sum::<f64>();
            prop_assert!((e0 - reference_energy(&o, &start)).abs() <= 1e-9 * scale);

            let (out, e) = o.solve(&start);
            check_promises(&o, &start, &out, e)?;

            let converged = ExpansionParams { max_cycles: 100, min_relative_gain: 0.0 };
            let (out, e) = alpha_expansion(&o.problem(), &start, &converged).expect("valid");
            check_promises(&o, &start, &out, e)?;
            // Split into many parallel chunks: the same labels, and the
            // energy of that split's own summation order.
            let (out_t, e_t) = alpha_expansion_with(&o.problem(), &start, &converged, TINY).expect("valid");
            prop_assert_eq!(&out_t, &out);
            prop_assert_eq!(e_t, energy_with(&o.problem(), &out_t, TINY).expect("valid"));
            prop_assert!((e_t - e).abs() <= 1e-9 * scale);
            let tol = 1e-5 * scale;
            prop_assert!((e - reference_energy(&o, &out)).abs() <= 1e-9 * scale);
            // Each move is solved exactly: no expansion improves the result.
            for &alpha in &distinct(&o.labels) {
                let b = best_expansion(&o, &out, alpha);
                prop_assert!(b >= e - tol, "expanding {} reaches {} < {}", alpha, b, e);
            }
            let opt = brute_optimum(&o, &start);
            prop_assert!(e <= 2.0 * opt + tol, "{} above twice the optimum {}", e, opt);
            if distinct(&o.labels).len() <= 2 {
                prop_assert!((e - opt).abs() <= tol, "two labels: {} vs optimum {}", e, opt);
            }
        }

        #[test]
        fn any_finite_input_gives_a_finite_valid_result(
            (o, start) in tiny_problem(
                prop_oneof![-10.0f32..10.0, -1e30f32..1e30, Just(f32::MAX), Just(-f32::MAX)].boxed(),
                prop_oneof![Just(0.0f32), 0.0f32..10.0, 0.0f32..1e30, Just(f32::MAX)].boxed(),
            )
        ) {
            let (out, e) = o.solve(&start);
            check_promises(&o, &start, &out, e)?;
        }
    }

    /// The best expansion of `l` by `alpha`, built the textbook way: every
    /// masked texel not already α is a node, every pair term goes through
    /// the general Kolmogorov–Zabih split of its table E(0,0), E(0,1),
    /// E(1,0), E(1,1) (1 = switch), solved by max-flow; returns its energy.
    fn best_expansion_by_cut(o: &Owned, l: &[u8], alpha: u8) -> f64 {
        let n = l.len();
        let w = o.width as usize;
        let k = o.labels.len();
        let col = |v: u8| o.labels.iter().position(|&x| x == v).expect("candidate");
        let node: Vec<Option<usize>> = {
            let mut next = 0;
            (0..n)
                .map(|t| {
                    (o.mask[t] && l[t] != alpha).then(|| {
                        next += 1;
                        next - 1
                    })
                })
                .collect()
        };
        let count = node.iter().flatten().count();
        let mut g = Graph::new(count, 4 * n);
        // Cost c when a node switches (y = 1): a sink link if positive,
        // else a source link (the constant does not matter for the cut).
        let mut switch_cost = vec![0.0f64; count];
        // The move's label of texel t when y says switch or keep.
        let label = |t: usize, y: bool| if y { alpha } else { l[t] };
        let mut pairs: Vec<(usize, usize, f32)> = Vec::new();
        for t in 0..n {
            if t % w + 1 < w {
                pairs.push((t, t + 1, o.right[t]));
            }
            if t + w < n {
                pairs.push((t, t + w, o.down[t]));
            }
        }
        pairs.extend(
            o.extra
                .iter()
                .map(|&(a, b, wt)| (a as usize, b as usize, wt)),
        );
        for t in 0..n {
            if let Some(v) = node[t] {
                switch_cost[v] +=
                    f64::from(o.costs[t * k + col(alpha)]) - f64::from(o.costs[t * k + col(l[t])]);
            }
        }
        for &(p, q, wt) in &pairs {
            let wt = f64::from(wt);
            let e = |yp: bool, yq: bool| {
                if label(p, yp) != label(q, yq) {
                    wt
                } else {
                    0.0
                }
            };
            match (node[p], node[q]) {
                (None, None) => {}
                (Some(v), None) => switch_cost[v] += e(true, false) - e(false, false),
                (None, Some(v)) => switch_cost[v] += e(false, true) - e(false, false),
                (Some(vp), Some(vq)) if vp != vq => {
                    let (a, b, c, d) = (
                        e(false, false),
                        e(false, true),
                        e(true, false),
                        e(true, true),
                    );
                    switch_cost[vp] += c - a;
                    switch_cost[vq] += d - c;
                    g.add_edge(vq, vp, (b + c - a - d) as f32, 0.0)
                        .expect("regular");
                }
                _ => {}
            }
        }
        for (v, &c) in switch_cost.iter().enumerate() {
            let (source, sink) = if c > 0.0 { (0.0, c) } else { (-c, 0.0) };
            g.add_terminal(v, source as f32, sink as f32)
                .expect("finite");
        }
        g.maxflow();
        let moved: Vec<u8> = (0..n)
            .map(|t| match node[t] {
                Some(v) if g.is_source_side(v) => alpha,
                _ => l[t],
            })
            .collect();
        reference_energy(o, &moved)
    }

    /// Medium problems, larger than brute force allows: 6..=12 texels a
    /// side, 2..=4 labels, several components, seams.
    fn medium_problem() -> impl Strategy<Value = (Owned, Vec<u8>)> {
        (6u32..=12, 6u32..=12, 2usize..=4)
            .prop_flat_map(|(w, h, k)| {
                let n = (w * h) as usize;
                let weight = prop_oneof![Just(0.0f32), 0.0f32..3.0];
                (
                    Just((w, h, k)),
                    vec(0.0f32..5.0, n * k),
                    vec(prop::bool::weighted(0.75), n),
                    vec(weight.clone(), n),
                    vec(weight.clone(), n),
                    vec((0..n as u32, 0..n as u32, weight), 0..=6),
                    vec(0..=k, n),
                )
            })
            .prop_map(assemble)
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(48))]

        #[test]
        fn medium_results_are_local_optima_of_a_textbook_construction((o, start) in medium_problem()) {
            let converged = ExpansionParams { max_cycles: 100, min_relative_gain: 0.0 };
            let (out, e) = alpha_expansion_with(&o.problem(), &start, &converged, TINY).expect("valid");
            let (out_d, e_d) = alpha_expansion(&o.problem(), &start, &converged).expect("valid");
            prop_assert_eq!(&out, &out_d);
            check_promises(&o, &start, &out_d, e_d)?;
            prop_assert_eq!(e, energy_with(&o.problem(), &out, TINY).expect("valid"));
            let scale = 1.0 + o.costs.iter().map(|c| f64::from(c.abs())).sum::<f64>()
                + o.right.iter().chain(&o.down).map(|&w| f64::from(w)).sum::<f64>()
                + o.extra.iter().map(|e| f64::from(e.2)).sum::<f64>();
            prop_assert!((e - reference_energy(&o, &out)).abs() <= 1e-9 * scale);
            for &alpha in &o.labels {
                let b = best_expansion_by_cut(&o, &out, alpha);
                prop_assert!(b >= e - 1e-5 * scale, "expanding {} reaches {} < {}", alpha, b, e);
            }
            // The defaults stop earlier but keep every promise.
            let (out, e) = o.solve(&start);
            check_promises(&o, &start, &out, e)?;
        }
    }

    /// A noisy 3-label segmentation: Voronoi regions as the truth, an
    /// uncertain band around their boundaries, noisy costs and colours
    /// there, and the per-texel best guess as the start. With `chart` > 0
    /// the map is an atlas of `chart`-texel charts parted by fixed 2-texel
    /// gutters of label 0, so the band falls into many components.
    fn synthetic(
        size: u32,
        sites: usize,
        radius: usize,
        chart: usize,
    ) -> (Owned, Vec<u8>, Vec<u8>) {
        let s = size as usize;
        let n = s * s;
        let labels = [1u8, 2, 5];
        let mut rng = Rng::new(12345);
        let pts: Vec<(f32, f32)> = (0..sites)
            .map(|_| {
                (
                    rng.range_f32(0.0, size as f32),
                    rng.range_f32(0.0, size as f32),
                )
            })
            .collect();
        let truth: Vec<u8> = (0..n)
            .map(|t| {
                let (x, y) = ((t % s) as f32, (t / s) as f32);
                let near = (0..sites)
                    .min_by(|&a, &b| {
                        let da = (pts[a].0 - x).hypot(pts[a].1 - y);
                        let db = (pts[b].0 - x).hypot(pts[b].1 - y);
                        da.total_cmp(&db)
                    })
                    .unwrap_or(0);
                let gutter = chart > 0 && ((t % s) % chart < 2 || (t / s) % chart < 2);
                if gutter { 0 } else { labels[near % 3] }
            })
            .collect();
        // Band: within `radius` (Chebyshev) of a label boundary inside a chart.
        let differ = |a: u8, b: u8| a != b && a != 0 && b != 0;
        let edge: Vec<bool> = (0..n)
            .map(|t| {
                let (x, y) = (t % s, t / s);
                (x + 1 < s && differ(truth[t + 1], truth[t]))
                    || (y + 1 < s && differ(truth[t + s], truth[t]))
            })
            .collect();
        let mut rows = vec![false; n];
        for y in 0..s {
            for x in 0..s {
                let lo = x.saturating_sub(radius);
                let hi = (x + radius).min(s - 1);
                rows[y * s + x] = edge[y * s + lo..=y * s + hi].iter().any(|&b| b);
            }
        }
        let mut mask = vec![false; n];
        for y in 0..s {
            for x in 0..s {
                let lo = y.saturating_sub(radius);
                let hi = (y + radius).min(s - 1);
                mask[y * s + x] = truth[y * s + x] != 0 && (lo..=hi).any(|yy| rows[yy * s + x]);
            }
        }
        let colours: Vec<[f32; 3]> = truth
            .iter()
            .map(|&l| {
                let c = crate::labels::palette_colour(l);
                let mut v = [0.0; 3];
                for (o, &ci) in v.iter_mut().zip(&c) {
                    *o = f32::from(ci) / 255.0 + rng.range_f32(-0.15, 0.15);
                }
                v
            })
            .collect();
        let (right, down) = contrast_weights(size, size, &colours, 1.0, 0.25).expect("sizes");
        let mut costs = vec![0.0; n * 3];
        let mut start = truth.clone();
        for t in 0..n {
            if !mask[t] {
                continue;
            }
            let mut best = (f32::INFINITY, 0);
            for (k, &l) in labels.iter().enumerate() {
                let c = if l == truth[t] { 0.0 } else { 1.0 } + rng.range_f32(0.0, 2.5);
                costs[t * 3 + k] = c;
                if c < best.0 {
                    best = (c, k);
                }
            }
            start[t] = labels[best.1];
        }
        let o = Owned {
            width: size,
            height: size,
            labels: labels.to_vec(),
            costs,
            mask,
            right,
            down,
            extra: Vec::new(),
        };
        (o, start, truth)
    }

    /// Share of masked texels whose label is the truth.
    fn accuracy(o: &Owned, l: &[u8], truth: &[u8]) -> f64 {
        let band = o.mask.iter().filter(|&&m| m).count();
        let right = (0..l.len())
            .filter(|&t| o.mask[t] && l[t] == truth[t])
            .count();
        right as f64 / band.max(1) as f64
    }

    /// One connected network of boundaries, and the same map as an atlas
    /// of 64-texel charts, whose band falls into many components.
    #[test]
    fn band_of_a_256_grid_is_cleaned_up() {
        for chart in [0, 64] {
            let (o, start, truth) = synthetic(256, 12, 3, chart);
            let band = o.mask.iter().filter(|&&m| m).count() as f64 / o.mask.len() as f64;
            let (out, e) = o.solve(&start);
            let e0 = energy(&o.problem(), &start).expect("valid");
            let (a0, a1) = (accuracy(&o, &start, &truth), accuracy(&o, &out, &truth));
            eprintln!(
                "256x256, charts {chart}, band {:.1}%: energy {e0:.1} -> {e:.1}, accuracy {a0:.3} -> {a1:.3}",
                100.0 * band,
            );
            assert!(
                (0.05..0.2).contains(&band),
                "charts {chart}: band share {band}"
            );
            assert!(e < e0);
            assert_eq!(e, energy(&o.problem(), &out).expect("valid"));
            assert!((0..out.len()).all(|t| o.mask[t] || out[t] == start[t]));
            assert!(
                a0 < 0.8,
                "charts {chart}: the test should start noisy: {a0}"
            );
            assert!(
                a1 > 0.95,
                "charts {chart}: smoothing should recover the regions: {a1}"
            );
        }
    }
}
