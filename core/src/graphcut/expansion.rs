//! Alpha-expansion itself: each move for a label is one s-t min cut on the
//! component's max-flow graph (built once, its capacities rewritten per
//! move, the move's gain recounted in `f64` before it is taken); cycles
//! over the labels stop when they no longer pay; and [`alpha_expansion`]
//! runs them over every component, largest first, and keeps the promise
//! never to raise the energy.

use rayon::prelude::*;

use super::model::{Components, Model, Terms};
use super::problem::{Checked, GridProblem};
use super::{ExpansionParams, GraphCutError, Split};
use crate::maxflow::Graph;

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
/// candidate labels. The energy returned is [`energy`](super::energy) of the labelling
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
    use crate::graphcut::contrast_weights;
    use crate::graphcut::problem::{energy, energy_with};
    use crate::graphcut::test_support::{Owned, close};
    use crate::rng::Rng;
    use proptest::collection::vec;
    use proptest::prelude::*;

    /// Splits every loop over more than 4 items into tasks of 3: the
    /// parallel and chunked paths on test-sized problems.
    const TINY: Split = Split {
        par_min: 4,
        chunk: 3,
    };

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

    /// The size of a problem's terms, the scale of its rounding noise.
    fn scale(o: &Owned) -> f64 {
        1.0 + o.costs.iter().map(|c| f64::from(c.abs())).sum::<f64>()
            + o.right
                .iter()
                .chain(&o.down)
                .map(|&w| f64::from(w))
                .sum::<f64>()
            + o.extra.iter().map(|e| f64::from(e.2)).sum::<f64>()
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
            let scale = scale(&o);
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
            let scale = scale(&o);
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
