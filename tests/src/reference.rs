//! Simple reference solvers, the baselines of the benches: Dinic's max-flow
//! beside `fvv_core::maxflow` (Boykov–Kolmogorov) and iterated conditional
//! modes beside `fvv_core::graphcut::alpha_expansion`. Each is checked
//! against the solver it stands beside in this module's tests: a baseline
//! must be right before its time means anything.

use fvv_core::graphcut::{GraphCutError, GridProblem, energy};

use crate::inputs::Network;

/// Maximum s-t flow of `net` by Dinic's algorithm, in `f64`.
///
/// The textbook method (Dinic 1970): a breadth-first search from the
/// source labels nodes by distance in the residual graph, then depth-first
/// searches push flow along shortest paths only, each node remembering the
/// arc it got to (current-arc), until the level graph is blocked; repeat
/// until the sink is unreachable. O(V²E) in general, and a common general
/// max-flow baseline for the vision-specific BK algorithm. The search is
/// iterative, so long paths do not overflow the stack. Capacities are
/// widened to `f64`; each augmentation drops its bottleneck arc to exactly
/// zero, so every phase ends.
///
/// Self loops are ignored (they never cross a cut).
///
/// # Panics
/// If an edge names a node outside `net.terminals`.
#[must_use]
pub fn dinic_maxflow(net: &Network) -> f64 {
    let n = net.terminals.len() + 2;
    let (s, t) = (n - 2, n - 1);
    // Arc k runs to head[k]; its reverse is k ^ 1, so tail(k) = head[k ^ 1].
    let mut head: Vec<u32> = Vec::with_capacity(2 * (net.edges.len() + n));
    let mut cap: Vec<f64> = Vec::with_capacity(head.capacity());
    let mut add = |a: usize, b: usize, c: f32, r: f32| {
        if a != b && (c > 0.0 || r > 0.0) {
            head.push(b as u32);
            cap.push(f64::from(c));
            head.push(a as u32);
            cap.push(f64::from(r));
        }
    };
    for (i, &(cs, ct)) in net.terminals.iter().enumerate() {
        add(s, i, cs, 0.0);
        add(i, t, ct, 0.0);
    }
    for &(i, j, c, r) in &net.edges {
        assert!(i < n - 2 && j < n - 2, "edge ({i}, {j}) out of range");
        add(i, j, c, r);
    }
    // Compressed rows: the arcs leaving node u are out[first[u]..first[u + 1]].
    let mut first = vec![0usize; n + 1];
    for k in 0..head.len() {
        first[head[k ^ 1] as usize + 1] += 1;
    }
    for u in 0..n {
        first[u + 1] += first[u];
    }
    let mut out = vec![0u32; head.len()];
    let mut fill = first.clone();
    for k in 0..head.len() {
        let u = head[k ^ 1] as usize;
        out[fill[u]] = k as u32;
        fill[u] += 1;
    }

    let mut flow = 0.0;
    let mut level = vec![u32::MAX; n];
    let mut queue = Vec::with_capacity(n);
    let mut current = vec![0usize; n];
    let mut path: Vec<usize> = Vec::new();
    loop {
        // Levels by breadth-first search over arcs with residual capacity.
        level.fill(u32::MAX);
        level[s] = 0;
        queue.clear();
        queue.push(s);
        let mut qi = 0;
        while let Some(&u) = queue.get(qi) {
            qi += 1;
            for &k in &out[first[u]..first[u + 1]] {
                let v = head[k as usize] as usize;
                if cap[k as usize] > 0.0 && level[v] == u32::MAX {
                    level[v] = level[u] + 1;
                    queue.push(v);
                }
            }
        }
        if level[t] == u32::MAX {
            return flow;
        }
        // Blocking flow: advance along admissible arcs, augment at the
        // sink, retreat from dead ends.
        current.copy_from_slice(&first[..n]);
        path.clear();
        let mut u = s;
        loop {
            if u == t {
                let b = path.iter().map(|&k| cap[k]).fold(f64::INFINITY, f64::min);
                for &k in &path {
                    cap[k] -= b;
                    cap[k ^ 1] += b;
                }
                flow += b;
                // Resume from the tail of the first saturated arc.
                let cut = path.iter().position(|&k| cap[k] == 0.0).unwrap_or(0);
                path.truncate(cut);
                u = path.last().map_or(s, |&k| head[k] as usize);
                continue;
            }
            let mut advanced = false;
            while current[u] < first[u + 1] {
                let k = out[current[u]] as usize;
                let v = head[k] as usize;
                // Nodes at the sink's level or beyond cannot lead to it.
                if cap[k] > 0.0 && level[v] == level[u] + 1 && (v == t || level[v] < level[t]) {
                    path.push(k);
                    u = v;
                    advanced = true;
                    break;
                }
                current[u] += 1;
            }
            if advanced {
                continue;
            }
            // Dead end: no admissible arc leaves u in this phase.
            let Some(k) = path.pop() else {
                break;
            };
            level[u] = u32::MAX;
            u = head[k ^ 1] as usize;
            current[u] += 1;
        }
    }
}

/// Iterated conditional modes (Besag 1986) on a Potts grid problem: sweeps
/// the masked texels in raster order, giving each the label that minimises
/// its data cost plus the weights of its neighbours (grid and extra pairs)
/// that hold another label, until a sweep changes nothing or `sweeps`
/// sweeps ran. Returns the labelling and its [`energy`].
///
/// The classic greedy baseline for alpha-expansion: every change lowers
/// the energy, but it stops in the first local minimum of single-texel
/// changes, which expansion moves (a whole region at once) escape. A texel
/// changes only when that lowers its local cost by more than rounding
/// noise, so ties keep the current label and the energy never rises. A
/// sweep costs O(texels × (neighbours + labels)). As in `alpha_expansion`,
/// unmasked texels keep their label and a label listed twice uses its
/// first cost column. The problem is checked by [`energy`], so the errors
/// are its.
pub fn icm(
    p: &GridProblem,
    current: &[u8],
    sweeps: usize,
) -> Result<(Vec<u8>, f64), GraphCutError> {
    energy(p, current)?;
    let (w, h) = (p.width as usize, p.height as usize);
    let n = w * h;
    let k = p.labels.len();
    let cols: Vec<usize> = (0..k)
        .filter(|&c| !p.labels[..c].contains(&p.labels[c]))
        .collect();
    // Extra pairs per texel, both ends (checked to be on the grid above).
    let mut extra_first = vec![0usize; n + 1];
    for &(a, b, _) in p.extra_edges.iter().filter(|e| e.0 != e.1) {
        extra_first[a as usize + 1] += 1;
        extra_first[b as usize + 1] += 1;
    }
    for t in 0..n {
        extra_first[t + 1] += extra_first[t];
    }
    let mut extra = vec![(0u32, 0.0f32); extra_first[n]];
    let mut fill = extra_first.clone();
    for &(a, b, wt) in p.extra_edges.iter().filter(|e| e.0 != e.1) {
        for (from, to) in [(a, b), (b, a)] {
            extra[fill[from as usize]] = (to, wt);
            fill[from as usize] += 1;
        }
    }

    // Label value → its first cost column, or NONE for non-candidates.
    const NONE: usize = usize::MAX;
    let mut col_of = [NONE; 256];
    for &c in cols.iter().rev() {
        col_of[p.labels[c] as usize] = c;
    }
    let mut lab = current.to_vec();
    // Per cost column: the weight of the neighbours that hold its label.
    let mut agree = vec![0.0f64; k];
    for _ in 0..sweeps {
        let mut changed = false;
        for t in 0..n {
            if !p.mask[t] {
                continue;
            }
            let x = t % w;
            agree.fill(0.0);
            let mut total = 0.0f64;
            let mut add = |q: usize, wt: f32| {
                total += f64::from(wt);
                if let Some(a) = agree.get_mut(col_of[lab[q] as usize]) {
                    *a += f64::from(wt);
                }
            };
            if x > 0 {
                add(t - 1, p.right[t - 1]);
            }
            if x + 1 < w {
                add(t + 1, p.right[t]);
            }
            if t >= w {
                add(t - w, p.down[t - w]);
            }
            if t + w < n {
                add(t + w, p.down[t]);
            }
            for &(q, wt) in &extra[extra_first[t]..extra_first[t + 1]] {
                add(q as usize, wt);
            }
            // The local energy of column c: its data cost plus the weight
            // of the neighbours that disagree with it.
            let local = |c: usize| f64::from(p.costs[t * k + c]) + (total - agree[c]);
            // `energy` accepted `current`, so a masked label is a candidate.
            let now = col_of[lab[t] as usize];
            if now == NONE {
                continue;
            }
            let e_now = local(now);
            let mut best = (e_now, now);
            for &c in &cols {
                let e = local(c);
                if e < best.0 {
                    best = (e, c);
                }
            }
            // Only a gain beyond rounding counts: ties must not flip back
            // and forth between sweeps.
            if best.1 != now && best.0 < e_now - 1e-9 * (1.0 + e_now.abs()) {
                lab[t] = p.labels[best.1];
                changed = true;
            }
        }
        if !changed {
            break;
        }
    }
    let e = energy(p, &lab)?;
    Ok((lab, e))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::inputs::{grid_network, random_grid_network, segmentation};
    use fvv_core::graphcut::{ExpansionParams, alpha_expansion};

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() <= 1e-4 * b.abs().max(1.0)
    }

    #[test]
    fn dinic_solves_the_textbook_network() {
        // CLRS (3rd ed.) figure 26.1, v1..v4 as nodes 0..3: flow 23.
        let net = Network {
            terminals: vec![(16.0, 0.0), (13.0, 0.0), (0.0, 20.0), (0.0, 4.0)],
            edges: vec![
                (0, 2, 12.0, 0.0),
                (1, 0, 4.0, 0.0),
                (1, 3, 14.0, 0.0),
                (2, 1, 9.0, 0.0),
                (3, 2, 7.0, 0.0),
            ],
        };
        assert_eq!(dinic_maxflow(&net), 23.0);
        // A chain is limited by its weakest link; a self loop adds nothing;
        // a node linked to both terminals carries the smaller link.
        let chain = Network {
            terminals: vec![(3.0, 0.0), (0.0, 5.0), (2.0, 1.5)],
            edges: vec![(0, 1, 2.0, 0.0), (1, 1, 9.0, 9.0)],
        };
        assert_eq!(dinic_maxflow(&chain), 3.5);
        assert_eq!(dinic_maxflow(&Network::default()), 0.0);
    }

    #[test]
    fn dinic_matches_bk_on_small_random_grids() {
        let mut total = 0.0;
        for seed in 0..40 {
            let (w, h) = (3 + seed as usize % 7, 2 + seed as usize % 11);
            let net = random_grid_network(w, h, seed);
            let d = dinic_maxflow(&net);
            let bk = net.to_graph().maxflow();
            assert!(close(d, bk), "seed {seed} {w}x{h}: dinic {d} bk {bk}");
            total += d;
        }
        assert!(total > 40.0, "the grids should carry flow: {total}");
    }

    #[test]
    fn dinic_matches_bk_on_the_bench_network() {
        let net = grid_network(48, 5);
        let d = dinic_maxflow(&net);
        let bk = net.to_graph().maxflow();
        assert!(close(d, bk), "dinic {d} bk {bk}");
        assert!(d > 50.0, "flow {d}");
    }

    #[test]
    fn icm_smooths_an_outlier_only_under_strong_links() {
        let (labels, mask) = ([1u8, 2], [true; 5]);
        let mut costs = [0.0, 5.0].repeat(5);
        costs[4..6].copy_from_slice(&[1.0, 0.0]);
        let (strong, weak, zero) = ([2.0f32; 5], [0.2f32; 5], [0.0f32; 5]);
        let strong = GridProblem {
            width: 5,
            height: 1,
            labels: &labels,
            costs: &costs,
            mask: &mask,
            right: &strong,
            down: &zero,
            extra_edges: &[],
        };
        let weak = GridProblem {
            right: &weak,
            ..strong
        };
        let start = [1, 1, 2, 1, 1];
        // Joining the neighbours costs 1, less than the two links of 2.
        assert_eq!(icm(&strong, &start, 5), Ok((vec![1; 5], 1.0)));
        // Keeping the outlier costs two links of 0.2, less than 1.
        let (l, e) = icm(&weak, &start, 5).expect("valid");
        assert_eq!(l, start.to_vec());
        assert!(close(e, 0.4), "{e}");
        // Zero sweeps change nothing; bad input is the energy's error.
        assert_eq!(icm(&strong, &start, 0), Ok((start.to_vec(), 4.0)));
        assert!(icm(&strong, &start[..4], 5).is_err());
    }

    #[test]
    fn icm_uses_extra_pairs_and_keeps_fixed_texels() {
        let labels = [1u8, 2];
        let mut costs = vec![0.0f32; 10];
        costs[..2].copy_from_slice(&[0.0, 10.0]);
        costs[8..].copy_from_slice(&[1.0, 0.0]);
        let zero = [0.0f32; 5];
        let mut mask = [true; 5];
        mask[0] = false;
        let p = GridProblem {
            width: 5,
            height: 1,
            labels: &labels,
            costs: &costs,
            mask: &mask,
            right: &zero,
            down: &zero,
            extra_edges: &[(0, 4, 5.0)],
        };
        // The seam pair pulls texel 4 to fixed texel 0's label.
        assert_eq!(icm(&p, &[1, 1, 1, 1, 2], 3), Ok((vec![1; 5], 1.0)));
        // A fixed texel with a non-candidate label stays.
        assert_eq!(icm(&p, &[7, 1, 1, 1, 1], 3), Ok((vec![7, 1, 1, 1, 2], 5.0)));
    }

    #[test]
    fn expansion_reaches_lower_energy_than_icm() {
        for (size, k, seed) in [(48, 3, 1), (64, 4, 2), (64, 5, 3)] {
            let s = segmentation(size, k, seed);
            let p = s.problem();
            let e0 = energy(&p, &s.start).expect("valid");
            let (l_icm, e_icm) = icm(&p, &s.start, 5).expect("valid");
            assert_eq!(e_icm, energy(&p, &l_icm).expect("valid"));
            assert!(e_icm < e0, "ICM should improve the start: {e_icm} vs {e0}");
            for cycles in [1, ExpansionParams::default().max_cycles] {
                let params = ExpansionParams {
                    max_cycles: cycles,
                    ..ExpansionParams::default()
                };
                let (_, e_ae) = alpha_expansion(&p, &s.start, &params).expect("valid");
                assert!(
                    e_ae <= e_icm,
                    "{size}² {k} labels, {cycles} cycles: expansion {e_ae} > ICM {e_icm}"
                );
            }
        }
    }
}
