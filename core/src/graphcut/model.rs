//! The energy restated for the solver: masked texels become nodes, pairs
//! with a fixed end fold into data terms, and the remaining pairs split the
//! band into connected components that share no term. Each component then
//! becomes a [`Model`] with adjacency lists, to be solved on its own and in
//! parallel with the others, which is what keeps bands of 10⁵ texels fast.

use std::ops::Range;

use rayon::prelude::*;

use super::problem::{Checked, GridProblem};
use super::{NONE, Split};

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
pub(super) struct Terms {
    /// Per node, `unary[node * k + c]`: cost of candidate index c.
    pub(super) unary: Vec<f64>,
    pub(super) pairs: Vec<(u32, u32, f32)>,
}

impl Terms {
    pub(super) fn new(p: &GridProblem, c: &Checked, current: &[u8]) -> Terms {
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
pub(super) struct Components {
    /// Nodes, component by component.
    order: Vec<u32>,
    /// Component i is `order[start[i]..start[i + 1]]`.
    start: Vec<usize>,
    /// Per node: its component and its index within it.
    pub(super) comp: Vec<u32>,
    pub(super) local: Vec<u32>,
}

impl Components {
    pub(super) fn new(m: usize, pairs: &[(u32, u32, f32)]) -> Components {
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

    pub(super) fn count(&self) -> usize {
        self.start.len() - 1
    }

    pub(super) fn nodes(&self, i: usize) -> &[u32] {
        &self.order[self.start[i]..self.start[i + 1]]
    }
}

/// One component's energy in local node numbering, with adjacency for
/// evaluating moves.
pub(super) struct Model {
    pub(super) k: usize,
    /// Per node, `unary[node * k + c]`: cost of candidate index c.
    pub(super) unary: Vec<f64>,
    /// Pairs `(a, b, w)` of nodes with a positive weight, a < b.
    pub(super) pairs: Vec<(u32, u32, f32)>,
    /// Pairs by node: `adj[adj_first[v]..adj_first[v + 1]]` = (other node, weight).
    adj_first: Vec<u32>,
    adj: Vec<(u32, f32)>,
    /// Size of the energy's terms, the scale of its rounding noise.
    pub(super) magnitude: f64,
}

impl Model {
    pub(super) fn new(k: usize, unary: Vec<f64>, pairs: Vec<(u32, u32, f32)>) -> Model {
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

    pub(super) fn unary(&self, v: usize, c: u32) -> f64 {
        self.unary[v * self.k + c as usize]
    }

    /// The pairs of node v as (other node, weight).
    pub(super) fn neighbours(&self, v: usize) -> &[(u32, f32)] {
        &self.adj[self.adj_first[v] as usize..self.adj_first[v + 1] as usize]
    }

    /// Energy of labels `lab` (candidate indices per node).
    pub(super) fn energy(&self, lab: &[u32]) -> f64 {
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
