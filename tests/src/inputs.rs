//! Synthetic inputs for the benches of the label-propagation algorithms:
//! a smooth textured image pair under a known warp (optical flow), a grid
//! network with noisy terminal links (max-flow) and a noisy Voronoi
//! segmentation (alpha-expansion). All are built from `fvv_core::rng::Rng`
//! with a fixed seed, so every run sees the same data.
//!
//! Sizes scale the content with the grid (warp amplitude and wavelengths,
//! region count), so throughput at different sizes compares like with like.

use std::f32::consts::TAU;

use fvv_core::flow::Gray;
use fvv_core::graphcut::{GridProblem, contrast_weights};
use fvv_core::labels::palette_colour;
use fvv_core::maxflow::Graph;

use fvv_core::rng::Rng;

/// The project's seeded generator as a stream of `f32` in [0, 1).
fn rng(seed: u64) -> impl FnMut() -> f32 {
    let mut r = Rng::new(seed);
    move || r.next_f32()
}

/// An index below `n` (> 0) from a uniform draw in [0, 1).
fn below(u: f32, n: usize) -> usize {
    ((u * n as f32) as usize).min(n.saturating_sub(1))
}

/// Two views of one smooth random texture, `b` warped from `a` by a known
/// smooth motion, every texel valid.
#[derive(Debug, Clone)]
pub struct FlowPair {
    /// The first image.
    pub a: Gray,
    /// The second image: `b(y) = a(y − v(y))` for a smooth field `v`.
    pub b: Gray,
    /// All-true validity mask, shared by both images.
    pub valid: Vec<bool>,
    /// The true forward flow: texel x of `a` is at x + `truth[x]` in `b`.
    pub truth: Vec<[f32; 2]>,
}

/// A `size²` [`FlowPair`]: a sum of 24 sinusoids (wavelengths 6..64
/// texels, 1/f amplitudes, values mapped onto [0.1, 0.9], as in the flow
/// module's tests) under a sinusoidal warp of amplitude 2.5 % of the size
/// and wavelengths of half and five eighths of it (largest gradient ≈ 0.3).
#[must_use]
pub fn flow_pair(size: u32, seed: u64) -> FlowPair {
    let mut r = rng(seed);
    let mut waves: Vec<[f32; 4]> = (0..24)
        .map(|_| {
            let lambda = 6.0 * (64.0f32 / 6.0).powf(r());
            let th = r() * TAU;
            let k = TAU / lambda;
            [k * th.cos(), k * th.sin(), r() * TAU, lambda]
        })
        .collect();
    let total: f32 = waves.iter().map(|w| w[3]).sum();
    for w in &mut waves {
        w[3] *= 0.8 / total;
    }
    let raw = |x: f32, y: f32| {
        waves
            .iter()
            .map(|w| w[3] * (w[0] * x + w[1] * y + w[2]).sin())
            .sum::<f32>()
    };
    // Mapped onto [0.1, 0.9] by its range over the grid: a random sum of
    // sinusoids may reach past ±0.4 somewhere, and images live in [0, 1].
    let (lo, hi) = (0..size * size).fold((f32::INFINITY, f32::NEG_INFINITY), |(l, h), i| {
        let v = raw((i % size) as f32, (i / size) as f32);
        (l.min(v), h.max(v))
    });
    let scale = 0.8 / (hi - lo).max(1e-6);
    let tex = |x: f32, y: f32| 0.1 + scale * (raw(x, y) - lo);
    let s = size as f32;
    let amp = 0.025 * s;
    let v = |x: f32, y: f32| {
        [
            amp * (TAU * y / (0.5 * s) + 0.3).sin(),
            amp * (TAU * x / (0.625 * s) + 1.1).cos(),
        ]
    };
    let n = (size * size) as usize;
    let at = |i: usize| ((i % size as usize) as f32, (i / size as usize) as f32);
    let gray = |data: Vec<f32>| Gray {
        width: size,
        height: size,
        data,
    };
    let a = gray((0..n).map(at).map(|(x, y)| tex(x, y)).collect());
    let b = gray(
        (0..n)
            .map(|i| {
                let (x, y) = at(i);
                let d = v(x, y);
                tex(x - d[0], y - d[1])
            })
            .collect(),
    );
    // The forward flow at x solves q = x + v(q); the map is a contraction
    // (|∇v| ≈ 0.3), so fixed-point iteration converges.
    let truth = (0..n)
        .map(|i| {
            let (x, y) = at(i);
            let mut q = [x, y];
            for _ in 0..40 {
                let d = v(q[0], q[1]);
                q = [x + d[0], y + d[1]];
            }
            [q[0] - x, q[1] - y]
        })
        .collect();
    FlowPair {
        a,
        b,
        valid: vec![true; n],
        truth,
    }
}

/// Nearest-site regions on a `size²` grid: the region index of each texel
/// (row-major) for `sites` random sites.
fn voronoi(size: u32, sites: usize, r: &mut impl FnMut() -> f32) -> Vec<usize> {
    let s = size as usize;
    let pts: Vec<(f32, f32)> = (0..sites)
        .map(|_| (r() * size as f32, r() * size as f32))
        .collect();
    (0..s * s)
        .map(|t| {
            let (x, y) = ((t % s) as f32, (t / s) as f32);
            let d2 = |&(px, py): &(f32, f32)| (px - x) * (px - x) + (py - y) * (py - y);
            (0..sites)
                .min_by(|&a, &b| d2(&pts[a]).total_cmp(&d2(&pts[b])))
                .unwrap_or(0)
        })
        .collect()
}

/// Colours of a labelled image as a segmentation sees them: each label's
/// palette colour in [0, 1] plus uniform noise of ±0.15 per channel.
fn noisy_colours(labels: &[u8], r: &mut impl FnMut() -> f32) -> Vec<[f32; 3]> {
    labels
        .iter()
        .map(|&l| palette_colour(l).map(|c| f32::from(c) / 255.0 + 0.3 * (r() - 0.5)))
        .collect()
}

/// Regions per texel: about one per 2048 texels (a 45-texel region side),
/// at least `min`.
fn site_count(size: u32, min: usize) -> usize {
    ((size as usize * size as usize) / 2048).max(min)
}

/// A max-flow problem: nodes with source and sink capacities, and edge
/// pairs `(i, j, cap i → j, cap j → i)`.
#[derive(Debug, Clone, Default)]
pub struct Network {
    /// Per node: (capacity from the source, capacity to the sink).
    pub terminals: Vec<(f32, f32)>,
    /// Edge pairs between nodes, both directions' capacities.
    pub edges: Vec<(usize, usize, f32, f32)>,
}

impl Network {
    /// The network as a [`fvv_core::maxflow::Graph`], ready for `maxflow`.
    ///
    /// # Panics
    /// If an index or capacity is invalid (the generators here never make one).
    #[must_use]
    pub fn to_graph(&self) -> Graph {
        let mut g = Graph::new(self.terminals.len(), self.edges.len());
        for (i, &(s, t)) in self.terminals.iter().enumerate() {
            g.add_terminal(i, s, t).expect("valid terminal");
        }
        for &(i, j, c, r) in &self.edges {
            g.add_edge(i, j, c, r).expect("valid edge");
        }
        g
    }
}

/// A binary segmentation's cut on a 4-connected `size²` grid, as a
/// foreground/background graph cut builds it: Voronoi regions alternately
/// foreground and background as the truth; each node's terminal link is
/// its preference `±1 + noise` (uniform noise of ±1.5, so about a sixth of
/// the nodes prefer the wrong side) towards the source or the sink; edge
/// pairs carry the same contrast-sensitive weight both ways
/// ([`fvv_core::graphcut::contrast_weight`], λ = 1, σ = 0.25) over noisy
/// colours of the truth.
#[must_use]
pub fn grid_network(size: u32, seed: u64) -> Network {
    let mut r = rng(seed);
    let s = size as usize;
    let region = voronoi(size, site_count(size, 2), &mut r);
    let fg: Vec<bool> = region.iter().map(|&k| k % 2 == 0).collect();
    let colour_ids: Vec<u8> = fg.iter().map(|&f| if f { 1 } else { 2 }).collect();
    let colours = noisy_colours(&colour_ids, &mut r);
    let (right, down) =
        contrast_weights(size, size, &colours, 1.0, 0.25).expect("colours fit the grid");
    let terminals = fg
        .iter()
        .map(|&f| {
            let v = if f { 1.0 } else { -1.0 } + 3.0 * (r() - 0.5);
            if v > 0.0 { (v, 0.0) } else { (0.0, -v) }
        })
        .collect();
    let mut edges = Vec::with_capacity(2 * s * s);
    for p in 0..s * s {
        if p % s + 1 < s {
            edges.push((p, p + 1, right[p], right[p]));
        }
        if p + s < s * s {
            edges.push((p, p + s, down[p], down[p]));
        }
    }
    Network { terminals, edges }
}

/// A random network on a `w × h` 4-connected grid for checking solvers:
/// each node has a source or a sink link (or neither) of random strength,
/// each grid edge pair independent random capacities in [0, 1) per
/// direction, some of them zero.
#[must_use]
pub fn random_grid_network(w: usize, h: usize, seed: u64) -> Network {
    let mut r = rng(seed);
    let cap = |r: &mut dyn FnMut() -> f32| {
        let u = r();
        if u < 0.1 { 0.0 } else { r() }
    };
    let mut net = Network::default();
    for p in 0..w * h {
        let v = 4.0 * (r() - 0.5);
        net.terminals.push(match below(r(), 3) {
            0 => (v.max(0.0), (-v).max(0.0)),
            1 => (r(), r()),
            _ => (0.0, 0.0),
        });
        if p % w + 1 < w {
            net.edges.push((p, p + 1, cap(&mut r), cap(&mut r)));
        }
        if p + w < w * h {
            net.edges.push((p, p + w, cap(&mut r), cap(&mut r)));
        }
    }
    net
}

/// A multi-label segmentation problem owning its data; see
/// [`segmentation`]. [`Segmentation::problem`] borrows it as a
/// [`GridProblem`].
#[derive(Debug, Clone)]
pub struct Segmentation {
    /// Grid side in texels.
    pub size: u32,
    /// The candidate labels.
    pub labels: Vec<u8>,
    /// Data costs, `labels.len()` per texel.
    pub costs: Vec<f32>,
    /// Every texel free.
    pub mask: Vec<bool>,
    /// Contrast-sensitive weights to the right neighbour.
    pub right: Vec<f32>,
    /// Contrast-sensitive weights to the neighbour below.
    pub down: Vec<f32>,
    /// The per-texel cheapest label: where a solver starts.
    pub start: Vec<u8>,
    /// The regions' true labels.
    pub truth: Vec<u8>,
}

impl Segmentation {
    /// The problem as [`fvv_core::graphcut`] takes it.
    #[must_use]
    pub fn problem(&self) -> GridProblem<'_> {
        GridProblem {
            width: self.size,
            height: self.size,
            labels: &self.labels,
            costs: &self.costs,
            mask: &self.mask,
            right: &self.right,
            down: &self.down,
            extra_edges: &[],
        }
    }
}

/// A noisy `k`-label segmentation of a `size²` grid, after the graph-cut
/// module's tests: Voronoi regions (about one per 2048 texels) with labels
/// `1..=k` as the truth; per texel and label a cost of 1 for a wrong label
/// plus uniform noise in [0, 2.5), so the per-texel cheapest label (the
/// start) is wrong about a third of the time; a contrast-sensitive Potts
/// term (λ = 1, σ = 0.25) over noisy palette colours of the truth.
///
/// The whole grid is free: one connected component, the hardest case for
/// the solver (the uncertain bands of propagation fall apart into many
/// small ones).
#[must_use]
pub fn segmentation(size: u32, k: u8, seed: u64) -> Segmentation {
    let mut r = rng(seed);
    let labels: Vec<u8> = (1..=k).collect();
    let k = labels.len();
    let region = voronoi(size, site_count(size, k), &mut r);
    let truth: Vec<u8> = region.iter().map(|&i| labels[i % k]).collect();
    let colours = noisy_colours(&truth, &mut r);
    let (right, down) =
        contrast_weights(size, size, &colours, 1.0, 0.25).expect("colours fit the grid");
    let n = truth.len();
    let mut costs = vec![0.0f32; n * k];
    let mut start = truth.clone();
    for (t, &lt) in truth.iter().enumerate() {
        let mut best = (f32::INFINITY, 0);
        for (c, &l) in labels.iter().enumerate() {
            let v = if l == lt { 0.0 } else { 1.0 } + 2.5 * r();
            costs[t * k + c] = v;
            if v < best.0 {
                best = (v, c);
            }
        }
        start[t] = labels[best.1];
    }
    Segmentation {
        size,
        labels,
        costs,
        mask: vec![true; n],
        right,
        down,
        start,
        truth,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use fvv_core::flow::{Flow, FlowParams, Preset, dis_flow, endpoint_error};
    use fvv_core::graphcut::{ExpansionParams, alpha_expansion, energy};

    #[test]
    fn flow_pair_is_a_warp_the_flow_recovers() {
        let p = flow_pair(128, 1);
        assert_eq!(p.a.data.len(), 128 * 128);
        let lo = p.a.data.iter().copied().fold(f32::INFINITY, f32::min);
        let hi = p.a.data.iter().copied().fold(f32::NEG_INFINITY, f32::max);
        assert!(lo > 0.0 && hi < 1.0 && hi - lo > 0.4, "range {lo}..{hi}");
        let truth = Flow {
            width: 128,
            height: 128,
            uv: p.truth.clone(),
            confidence: vec![1.0; p.truth.len()],
        };
        let largest = p.truth.iter().map(|d| d[0].hypot(d[1])).fold(0.0, f32::max);
        assert!((3.0..5.0).contains(&largest), "largest motion {largest}");
        // Away from the border (where texels leave the image) Medium follows it.
        let inner: Vec<bool> = (0..128 * 128)
            .map(|i| (12..116).contains(&(i % 128)) && (12..116).contains(&(i / 128)))
            .collect();
        let f = dis_flow(
            &p.a,
            &p.valid,
            &p.b,
            &p.valid,
            &FlowParams::preset(Preset::Medium),
        )
        .expect("valid pair");
        let e = endpoint_error(&f, &truth, Some(&inner)).expect("same size");
        assert!(e < 0.5, "EPE {e}");
    }

    #[test]
    fn grid_network_is_noisy_and_segmentation_like() {
        let net = grid_network(64, 2);
        assert_eq!(net.terminals.len(), 64 * 64);
        assert_eq!(net.edges.len(), 2 * 64 * 63);
        let source = net.terminals.iter().filter(|t| t.0 > 0.0).count();
        let sink = net.terminals.iter().filter(|t| t.1 > 0.0).count();
        assert!(source > 800 && sink > 800, "{source} / {sink}");
        assert!(net.terminals.iter().all(|t| t.0 == 0.0 || t.1 == 0.0));
        // Weak links across region boundaries, strong ones inside.
        let weak = net.edges.iter().filter(|e| e.2 < 0.1).count();
        assert!((50..1000).contains(&weak), "{weak} weak links");
        let flow = net.to_graph().maxflow();
        assert!(flow > 100.0, "flow {flow}");
    }

    #[test]
    fn segmentation_starts_noisy_and_expansion_cleans_it() {
        let s = segmentation(64, 4, 3);
        let p = s.problem();
        let acc = |l: &[u8]| {
            l.iter().zip(&s.truth).filter(|(a, b)| a == b).count() as f64 / l.len() as f64
        };
        let a0 = acc(&s.start);
        assert!((0.5..0.8).contains(&a0), "start accuracy {a0}");
        assert!((1..=4).all(|l| s.truth.contains(&l)));
        let (out, e) = alpha_expansion(&p, &s.start, &ExpansionParams::default()).expect("valid");
        assert!(e < energy(&p, &s.start).expect("valid"));
        assert!(acc(&out) > 0.9, "accuracy after {}", acc(&out));
    }
}
