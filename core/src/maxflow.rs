//! Minimum s-t cuts by the Boykov–Kolmogorov max-flow algorithm.
//!
//! What: [`Graph`] holds a directed graph whose nodes may also be linked to
//! two terminals, the source s and the sink t; [`Graph::maxflow`] computes
//! the maximum s-t flow and with it a minimum cut.
//!
//! Why: the label step of issue 4 minimises a multi-label energy on texel
//! grids by alpha-expansion ([`crate::graphcut`]), which solves one binary
//! cut per move. Grid graphs from vision are short-path graphs on which the
//! BK algorithm (Boykov & Kolmogorov, "An Experimental Comparison of
//! Min-Cut/Max-Flow Algorithms for Energy Minimization in Vision", PAMI 2004)
//! beats push-relabel and Dinic in practice, and no Rust crate implements it.
//!
//! How: two search trees, S rooted at the source and T rooted at the sink,
//! grow from the terminals along non-saturated arcs (growth). When they touch,
//! the path through both trees is augmented by its bottleneck (augmentation);
//! nodes whose tree arc saturated become orphans and look for a new parent in
//! their own tree, else become free (adoption). The trees are kept between
//! augmentations, which is what makes BK fast on grids. This follows the
//! authors' reference implementation (maxflow 3.0): the distance/timestamp
//! heuristic picks short parents, and the node that found a path keeps
//! growing before the next active node is taken.
//!
//! Two additions to the reference, both for the graphs of expansion moves,
//! where nearly every node has a terminal link and most links point the
//! same way. First, flow along the one-arc paths source → i → j → sink is
//! pushed in a plain pass before the search. Second, only the roots of the
//! tree with fewer roots start active; the other tree's roots are passive
//! path ends that still adopt and grow when orphan processing wakes them.
//! This stays exact: BK's invariant (a node of tree X with a residual arc
//! leaving X is active) never needs the other tree's nodes active, so when
//! no node is left active no augmenting path is left either. If S was the
//! passive tree, a second pass then activates it, and it grows to exactly
//! the nodes the source reaches. On move graphs this removes most growth
//! steps, which otherwise scan the many roots of the large tree for nothing.
//!
//! Adjacency lives in flat arrays. Arcs are stored in edge order, the two
//! arcs of edge pair e at 2e and 2e + 1, so an arc's sister is `a ^ 1` in
//! the same cache line and loading capacities streams through memory; each
//! node's row lists its arc ids (compressed rows, rebuilt only when edges
//! were added since the last run). A run allocates nothing per edge.
//!
//! Terminal links: as in the reference, a node's source and sink capacities
//! are folded into one residual `tr_cap = source − sink` (positive: linked to
//! the source) and `min(source, sink)` is added to the flow up front; the two
//! are equivalent because every s-t cut cuts exactly one of the two links.
//!
//! Numerics: capacities are `f32`, the flow is accumulated in `f64`. An arc
//! counts as saturated only when its residual is exactly zero (residuals are
//! never negative: the bottleneck `b` of a path is at most every residual `r`
//! on it and IEEE subtraction keeps `r − b ≥ 0`). No tolerance is needed for
//! progress because the bottleneck arc itself always drops to exactly zero
//! (`x − x = 0`), and by Sterbenz's lemma `r − b` is exact whenever `r` is
//! close to `b`, so near-zero leftovers only come from rounded additions and
//! cost at most an extra tiny augmentation. A scale-relative tolerance (say
//! `1e-12 · max capacity`) was rejected: one huge capacity, the usual
//! stand-in for infinity, would then make every ordinary arc look saturated.
//! Sums that overflow `f32` saturate at `f32::MAX`, which acts as infinite.
//!
//! Cut convention: after [`Graph::maxflow`], [`Graph::is_source_side`] is
//! true exactly for the nodes reachable from the source in the final
//! residual graph: the smallest source side among all minimum cuts, so the
//! answer is canonical. Nodes the source cannot reach, unconnected nodes and
//! ties included, are on the sink side.
//!
//! This module depends on nothing else in the crate (rayon only splits
//! the capacity copy of large graphs across threads).

use std::collections::VecDeque;

use rayon::prelude::*;
use thiserror::Error;

/// Parent marker: the node is in no tree (free).
const NO_PARENT: u32 = u32::MAX;
/// Parent marker: the node hangs directly from its terminal.
const TERMINAL: u32 = u32::MAX - 1;
/// Parent marker: the node lost its parent and waits for adoption.
const ORPHAN: u32 = u32::MAX - 2;
/// Distance of a node whose path to the terminal is broken.
const INFINITE_D: u32 = u32::MAX;
/// Graphs with fewer edges or nodes than this load their capacities on one
/// thread; larger ones split the copy across rayon's threads.
const PAR_MIN: usize = 1 << 15;

/// Most nodes a graph holds: larger indices are reserved as tree markers.
pub const MAX_NODES: usize = ORPHAN as usize;
/// Most edge pairs a graph holds: each becomes two arcs, and arc indices
/// share the tree-marker range with nodes.
pub const MAX_EDGES: usize = ORPHAN as usize / 2;

/// Why a capacity or edge was rejected.
#[derive(Debug, Error, PartialEq)]
pub enum MaxFlowError {
    /// A node index is not below the graph's node count.
    #[error("node {node} is out of range: the graph has {count} nodes")]
    NodeOutOfRange {
        /// The index given.
        node: usize,
        /// The graph's node count.
        count: usize,
    },
    /// A capacity is below zero.
    #[error("capacity {value} at node {node} is negative")]
    NegativeCapacity {
        /// The node the capacity leaves (the tail of an arc).
        node: usize,
        /// The capacity given.
        value: f32,
    },
    /// A capacity is NaN or infinite.
    #[error("capacity {value} at node {node} is not finite")]
    NonFinite {
        /// The node the capacity leaves (the tail of an arc).
        node: usize,
        /// The capacity given.
        value: f32,
    },
    /// An edge id is not below the number of edges added.
    #[error("edge {edge} is out of range: the graph has {count} edges")]
    EdgeOutOfRange {
        /// The id given.
        edge: usize,
        /// Edges added so far.
        count: usize,
    },
    /// The graph already holds [`MAX_EDGES`] edge pairs.
    #[error("too many edges: a graph holds at most {limit} edge pairs")]
    TooManyEdges {
        /// [`MAX_EDGES`].
        limit: usize,
    },
}

/// The ends of an edge pair as added (its capacities live in `Graph::caps`).
#[derive(Debug, Clone, Copy)]
struct Edge {
    i: u32,
    j: u32,
}

/// One direction of an edge pair in the residual graph: arc `2e` runs from
/// edge pair e's `i` to its `j`, arc `2e + 1` back, so the sister of arc
/// `a` is `a ^ 1`.
#[derive(Debug, Clone, Copy, Default)]
struct Arc {
    /// The node the arc points to.
    head: u32,
    /// Residual capacity.
    r_cap: f32,
}

/// Search-tree state of a node.
#[derive(Debug, Clone, Copy)]
struct Node {
    /// The arc to the parent, or [`NO_PARENT`], [`TERMINAL`], [`ORPHAN`].
    parent: u32,
    /// Time at which `dist` was last known to be right (reference's `TS`).
    ts: u32,
    /// Distance to the terminal along tree arcs, valid at time `ts`.
    dist: u32,
    /// Residual terminal capacity: positive from the source, negative to the sink.
    tr_cap: f32,
    /// In T (true) or S (false); meaningless while free.
    sink: bool,
    /// In the active queue (or the node being processed, which must not be queued).
    queued: bool,
}

/// The solver's working state, rebuilt by every [`Graph::maxflow`] call
/// (the rows only when edges were added since the last call).
#[derive(Debug, Clone, Default)]
struct State {
    /// The arcs leaving node `i` are `out[first[i]..first[i + 1]]`.
    first: Vec<u32>,
    out: Vec<u32>,
    arcs: Vec<Arc>,
    /// Whether `first`, `out` and the arcs' heads match the edge list.
    rows_built: bool,
    nodes: Vec<Node>,
    /// Active nodes, first in first out.
    active: VecDeque<u32>,
    /// Orphans waiting for adoption.
    orphans: VecDeque<u32>,
    /// Incremented once per growth step; stamps `Node::ts`.
    time: u32,
    /// Flow pushed along augmenting paths.
    flow: f64,
}

/// A directed graph with terminal capacities for s-t min cut (Boykov–Kolmogorov 2004).
///
/// Build it with [`Graph::add_terminal`] and [`Graph::add_edge`], run
/// [`Graph::maxflow`], read the cut with [`Graph::is_source_side`].
/// [`Graph::reset`] empties it for the next problem while keeping its
/// allocations. A series of problems on one topology (the moves of an
/// alpha-expansion) can instead change capacities in place with
/// [`Graph::set_edge`] and [`Graph::clear_terminals`]: the adjacency rows are
/// then built once, not per run.
#[derive(Debug, Clone)]
pub struct Graph {
    count: usize,
    /// See [`Graph::set_parallel_min`].
    par_min: usize,
    /// Net terminal capacity per node (positive: from the source).
    tr: Vec<f32>,
    /// Terminal flow fixed by construction: Σ min(source, sink) per node.
    base_flow: f64,
    edges: Vec<Edge>,
    /// Per edge pair: capacity from `i` to `j`, and back. Kept apart from
    /// the ends so that rewriting all capacities streams through memory.
    caps: Vec<[f32; 2]>,
    /// Scratch: next free arc slot per node while building rows.
    cursor: Vec<u32>,
    state: State,
}

impl Default for Graph {
    fn default() -> Self {
        Graph::new(0, 0)
    }
}

impl Graph {
    /// A graph of `nodes` nodes (at most [`MAX_NODES`]; more are cut off)
    /// with room for `edges_hint` edge pairs.
    #[must_use]
    pub fn new(nodes: usize, edges_hint: usize) -> Graph {
        let count = nodes.min(MAX_NODES);
        Graph {
            count,
            par_min: PAR_MIN,
            tr: vec![0.0; count],
            base_flow: 0.0,
            edges: Vec::with_capacity(edges_hint.min(MAX_EDGES)),
            caps: Vec::with_capacity(edges_hint.min(MAX_EDGES)),
            cursor: Vec::new(),
            state: State::default(),
        }
    }

    /// Graphs with at least `n` edges (or nodes) copy capacities across
    /// rayon's threads in [`Graph::maxflow`]; results are the same either
    /// way. For callers that already run graphs in parallel, and for tests.
    pub(crate) fn set_parallel_min(&mut self, n: usize) {
        self.par_min = n;
    }

    /// Empties the graph and gives it `nodes` nodes, keeping allocations.
    pub fn reset(&mut self, nodes: usize) {
        self.count = nodes.min(MAX_NODES);
        self.tr.clear();
        self.tr.resize(self.count, 0.0);
        self.base_flow = 0.0;
        self.edges.clear();
        self.caps.clear();
        self.state.nodes.clear();
        self.state.rows_built = false;
    }

    /// Sets every terminal capacity to zero, keeping the edges.
    pub fn clear_terminals(&mut self) {
        self.tr.fill(0.0);
        self.base_flow = 0.0;
    }

    /// Number of edge pairs added (the next [`Graph::add_edge`] id).
    #[must_use]
    pub fn edge_count(&self) -> usize {
        self.edges.len()
    }

    /// Number of nodes.
    #[must_use]
    pub fn node_count(&self) -> usize {
        self.count
    }

    /// Source and sink capacities of node i (t-links); may be called repeatedly (adds).
    ///
    /// Deviation from a plain setter: returns an error for a bad index or
    /// capacity instead of panicking.
    pub fn add_terminal(
        &mut self,
        i: usize,
        source_cap: f32,
        sink_cap: f32,
    ) -> Result<(), MaxFlowError> {
        let count = self.count;
        let Some(tr) = self.tr.get_mut(i) else {
            return Err(MaxFlowError::NodeOutOfRange { node: i, count });
        };
        check_cap(i, source_cap)?;
        check_cap(i, sink_cap)?;
        // Fold the node's earlier net capacity back into the two links, then
        // move their common part into the flow (see the module docs).
        let old = f64::from(*tr);
        let mut source = f64::from(source_cap);
        let mut sink = f64::from(sink_cap);
        if old > 0.0 {
            source += old;
        } else {
            sink -= old;
        }
        self.base_flow += source.min(sink);
        *tr = saturate(source - sink);
        Ok(())
    }

    /// An edge pair i->j with capacity `cap`, j->i with `rev_cap`.
    ///
    /// Returns the pair's id for [`Graph::set_edge`]: ids count up from 0 in
    /// the order of the calls that succeed. Self loops get an id but never
    /// cross a cut, so they get no arcs.
    pub fn add_edge(
        &mut self,
        i: usize,
        j: usize,
        cap: f32,
        rev_cap: f32,
    ) -> Result<usize, MaxFlowError> {
        for node in [i, j] {
            if node >= self.count {
                return Err(MaxFlowError::NodeOutOfRange {
                    node,
                    count: self.count,
                });
            }
        }
        check_cap(i, cap)?;
        check_cap(j, rev_cap)?;
        if self.edges.len() >= MAX_EDGES {
            return Err(MaxFlowError::TooManyEdges { limit: MAX_EDGES });
        }
        // Both indices are below count ≤ MAX_NODES < u32::MAX.
        self.edges.push(Edge {
            i: i as u32,
            j: j as u32,
        });
        self.caps.push([cap, rev_cap]);
        self.state.rows_built = false;
        Ok(self.edges.len() - 1)
    }

    /// Replaces the capacities of edge pair `edge` (an id from
    /// [`Graph::add_edge`]): `cap` from its `i` to its `j`, `rev_cap` back.
    pub fn set_edge(&mut self, edge: usize, cap: f32, rev_cap: f32) -> Result<(), MaxFlowError> {
        let count = self.edges.len();
        let (Some(e), Some(c)) = (self.edges.get(edge), self.caps.get_mut(edge)) else {
            return Err(MaxFlowError::EdgeOutOfRange { edge, count });
        };
        check_cap(e.i as usize, cap)?;
        check_cap(e.j as usize, rev_cap)?;
        *c = [cap, rev_cap];
        Ok(())
    }

    /// Direct access for callers that rewrite every capacity per problem
    /// (the expansion moves of [`crate::graphcut`]): the edge capacities in
    /// id order and the net terminal capacity per node (source − sink).
    /// Skips the per-call checks, so the caller must write only finite
    /// values, the edge capacities non-negative. The terminal flow folded
    /// away by [`Graph::add_terminal`] is reset to zero, so
    /// [`Graph::maxflow`] then returns the flow over net capacities only.
    pub(crate) fn capacities_mut(&mut self) -> (&mut [[f32; 2]], &mut [f32]) {
        self.base_flow = 0.0;
        (&mut self.caps, &mut self.tr)
    }

    /// Runs BK max-flow; returns the flow value. Afterwards `is_source_side(i)` tells the cut.
    ///
    /// Every call solves the graph as built so far from scratch, so more
    /// capacities may be added or changed and `maxflow` run again.
    pub fn maxflow(&mut self) -> f64 {
        if !self.state.rows_built {
            self.state
                .build_rows(self.tr.len(), &self.edges, &mut self.cursor);
        }
        let grew_source = self.state.load(&self.tr, &self.caps, self.par_min);
        self.state.prepush(&self.tr, grew_source);
        if !grew_source {
            self.state.queue_sink_roots();
        }
        self.state.run();
        if !grew_source {
            // Max flow is reached; grow S to everything the source reaches.
            self.state.activate_source_tree();
            self.state.run();
        }
        self.base_flow + self.state.flow
    }

    /// Whether node `i` is reachable from the source in the residual graph
    /// of the last [`Graph::maxflow`] run (false before any run, after
    /// [`Graph::reset`] and for indices out of range).
    #[must_use]
    pub fn is_source_side(&self, i: usize) -> bool {
        self.state
            .nodes
            .get(i)
            .is_some_and(|n| n.parent != NO_PARENT && !n.sink)
    }
}

/// Rejects capacities the algorithm cannot carry.
fn check_cap(node: usize, value: f32) -> Result<(), MaxFlowError> {
    if !value.is_finite() {
        Err(MaxFlowError::NonFinite { node, value })
    } else if value < 0.0 {
        Err(MaxFlowError::NegativeCapacity { node, value })
    } else {
        Ok(())
    }
}

/// Nearest finite `f32`: overflow saturates so that "huge" stays huge
/// instead of becoming infinite (and then NaN in `inf − inf`).
fn saturate(x: f64) -> f32 {
    x.clamp(-f64::from(f32::MAX), f64::from(f32::MAX)) as f32
}

/// `r + b` for residuals, saturating at `f32::MAX`.
#[inline]
fn add_cap(r: f32, b: f32) -> f32 {
    (r + b).min(f32::MAX)
}

impl State {
    /// Lays out the arcs in edge order and lists each node's arc ids in its
    /// row, the one place growth and adoption look for neighbours.
    fn build_rows(&mut self, n: usize, edges: &[Edge], cursor: &mut Vec<u32>) {
        self.first.clear();
        self.first.resize(n + 1, 0);
        for e in edges.iter().filter(|e| e.i != e.j) {
            self.first[e.i as usize + 1] += 1;
            self.first[e.j as usize + 1] += 1;
        }
        for k in 0..n {
            self.first[k + 1] += self.first[k];
        }
        cursor.clear();
        cursor.extend_from_slice(&self.first[..n]);
        self.out.clear();
        self.out.resize(self.first[n] as usize, 0);
        self.arcs.clear();
        for (k, e) in edges.iter().enumerate() {
            // Edge ids are below MAX_EDGES, so arc ids fit in u32.
            let a = 2 * k as u32;
            self.arcs.push(Arc {
                head: e.j,
                r_cap: 0.0,
            });
            self.arcs.push(Arc {
                head: e.i,
                r_cap: 0.0,
            });
            // A self loop keeps its arcs (ids stay 2e, 2e + 1) but is in no row.
            if e.i != e.j {
                self.out[cursor[e.i as usize] as usize] = a;
                cursor[e.i as usize] += 1;
                self.out[cursor[e.j as usize] as usize] = a + 1;
                cursor[e.j as usize] += 1;
            }
        }
        self.rows_built = true;
    }

    /// Loads the capacities into the arcs and resets the nodes, each one
    /// linked to a terminal a root of its tree. Returns whether the source
    /// tree is the one to grow: the tree with fewer roots (see the module
    /// docs; the choice only affects speed).
    fn load(&mut self, tr: &[f32], caps: &[[f32; 2]], par_min: usize) -> bool {
        let put = |(pair, &[cap, rev]): (&mut [Arc], &[f32; 2])| {
            pair[0].r_cap = cap;
            pair[1].r_cap = rev;
        };
        if caps.len() >= par_min {
            self.arcs.par_chunks_exact_mut(2).zip(caps).for_each(put);
        } else {
            self.arcs.chunks_exact_mut(2).zip(caps).for_each(put);
        }
        self.active.clear();
        self.orphans.clear();
        self.time = 0;
        self.flow = 0.0;
        let node = |&t: &f32| Node {
            parent: if t != 0.0 { TERMINAL } else { NO_PARENT },
            ts: 0,
            dist: 1,
            tr_cap: t,
            sink: t < 0.0,
            queued: false,
        };
        // (source roots, sink roots)
        let count =
            |(s, t): (usize, usize), &x: &f32| (s + usize::from(x > 0.0), t + usize::from(x < 0.0));
        self.nodes.clear();
        let (s, t) = if tr.len() >= par_min {
            self.nodes.par_extend(tr.par_iter().map(node));
            tr.par_iter()
                .fold(|| (0, 0), count)
                .reduce(|| (0, 0), |a, b| (a.0 + b.0, a.1 + b.1))
        } else {
            self.nodes.extend(tr.iter().map(node));
            tr.iter().fold((0, 0), count)
        };
        s <= t
    }

    /// Pushes flow along every source → i → j → sink path of one arc before
    /// the search starts. On energy graphs most flow takes such paths, and
    /// here each costs a few operations instead of a tree search with its
    /// orphans. Any feasible flow is a valid start for BK. Source roots are
    /// found from the terminal capacities `tr` as loaded (pushing only ever
    /// lowers sink links), and queued here when `queue_source` says so.
    fn prepush(&mut self, tr: &[f32], queue_source: bool) {
        for (i, &t) in tr.iter().enumerate() {
            if t <= 0.0 {
                continue;
            }
            let mut ti = t;
            for k in self.first[i] as usize..self.first[i + 1] as usize {
                let a = self.out[k] as usize;
                let arc = self.arcs[a];
                let j = arc.head as usize;
                let tj = self.nodes[j].tr_cap;
                if tj >= 0.0 || arc.r_cap <= 0.0 {
                    continue;
                }
                let b = ti.min(arc.r_cap).min(-tj);
                self.arcs[a].r_cap = arc.r_cap - b;
                self.arcs[a ^ 1].r_cap = add_cap(self.arcs[a ^ 1].r_cap, b);
                let nj = &mut self.nodes[j];
                nj.tr_cap = tj + b;
                if nj.tr_cap >= 0.0 {
                    nj.parent = NO_PARENT;
                }
                ti -= b;
                self.flow += f64::from(b);
                if ti <= 0.0 {
                    break;
                }
            }
            let ni = &mut self.nodes[i];
            ni.tr_cap = ti;
            if ti <= 0.0 {
                ni.parent = NO_PARENT;
            } else if queue_source {
                ni.queued = true;
                self.active.push_back(i as u32);
            }
        }
    }

    /// Queues every sink root.
    fn queue_sink_roots(&mut self) {
        for (i, n) in self.nodes.iter_mut().enumerate() {
            if n.parent == TERMINAL && n.sink {
                n.queued = true;
                self.active.push_back(i as u32);
            }
        }
    }

    /// Queues every node of the source tree.
    fn activate_source_tree(&mut self) {
        for i in 0..self.nodes.len() {
            let n = self.nodes[i];
            if n.parent != NO_PARENT && !n.sink {
                self.set_active(i as u32);
            }
        }
    }

    /// The main loop: grow, augment, adopt until no active node is left.
    fn run(&mut self) {
        let mut current: Option<u32> = None;
        loop {
            // The node that found the last path stays current: it likely
            // borders the other tree along more arcs.
            let mut next = None;
            if let Some(c) = current.take() {
                let n = &mut self.nodes[c as usize];
                n.queued = false;
                if n.parent != NO_PARENT {
                    next = Some(c);
                }
            }
            let Some(i) = next.or_else(|| self.next_active()) else {
                break;
            };
            let found = self.grow(i);
            self.tick();
            if let Some(a) = found {
                // Marked as queued so adoption does not queue it a second time.
                self.nodes[i as usize].queued = true;
                current = Some(i);
                self.augment(a);
                self.adopt();
            }
        }
    }

    /// Advances the clock; on wrap-around, forgets all stamps so that a
    /// stale stamp can never pass for a fresh one.
    fn tick(&mut self) {
        self.time = self.time.wrapping_add(1);
        if self.time == u32::MAX {
            for n in &mut self.nodes {
                n.ts = 0;
            }
            self.time = 1;
        }
    }

    /// Queues node `i` unless it already is.
    #[inline]
    fn set_active(&mut self, i: u32) {
        let n = &mut self.nodes[i as usize];
        if !n.queued {
            n.queued = true;
            self.active.push_back(i);
        }
    }

    /// The next queued node still in a tree.
    fn next_active(&mut self) -> Option<u32> {
        while let Some(i) = self.active.pop_front() {
            let n = &mut self.nodes[i as usize];
            n.queued = false;
            if n.parent != NO_PARENT {
                return Some(i);
            }
        }
        None
    }

    /// Grows `i`'s tree over its free neighbours; returns the arc (oriented
    /// from S to T) where it meets the other tree, if it does.
    fn grow(&mut self, i: u32) -> Option<u32> {
        let iu = i as usize;
        let ni = self.nodes[iu];
        let d1 = ni.dist.saturating_add(1);
        let (lo, hi) = (self.first[iu] as usize, self.first[iu + 1] as usize);
        for k in lo..hi {
            let a = self.out[k];
            let arc = self.arcs[a as usize];
            // S pushes flow out of i, T pulls it into i.
            let open = if ni.sink {
                self.arcs[(a ^ 1) as usize].r_cap > 0.0
            } else {
                arc.r_cap > 0.0
            };
            if !open {
                continue;
            }
            let nj = &mut self.nodes[arc.head as usize];
            if nj.parent == NO_PARENT {
                nj.sink = ni.sink;
                nj.parent = a ^ 1;
                nj.ts = ni.ts;
                nj.dist = d1;
                if !nj.queued {
                    nj.queued = true;
                    self.active.push_back(arc.head);
                }
            } else if nj.sink != ni.sink {
                return Some(if ni.sink { a ^ 1 } else { a });
            } else if nj.ts <= ni.ts && nj.dist > ni.dist {
                // Reference heuristic: hang j from i when that is a shorter
                // route to the terminal, keeping later paths short.
                nj.parent = a ^ 1;
                nj.ts = ni.ts;
                nj.dist = d1;
            }
        }
        None
    }

    /// Makes `i` an orphan to be adopted before those already waiting.
    #[inline]
    fn orphan_front(&mut self, i: usize) {
        self.nodes[i].parent = ORPHAN;
        self.orphans.push_front(i as u32);
    }

    /// Makes `i` an orphan to be adopted after those already waiting.
    #[inline]
    fn orphan_back(&mut self, i: u32) {
        self.nodes[i as usize].parent = ORPHAN;
        self.orphans.push_back(i);
    }

    /// Pushes the bottleneck along source → S → `mid` → T → sink and
    /// orphans the nodes whose tree arc saturated.
    fn augment(&mut self, mid: u32) {
        let m = self.arcs[mid as usize];
        let s_start = self.arcs[(mid ^ 1) as usize].head as usize;
        let t_start = m.head as usize;

        let mut b = m.r_cap;
        let mut i = s_start;
        loop {
            let a = self.nodes[i].parent;
            if a == TERMINAL {
                break;
            }
            let arc = self.arcs[a as usize];
            b = b.min(self.arcs[(a ^ 1) as usize].r_cap);
            i = arc.head as usize;
        }
        b = b.min(self.nodes[i].tr_cap);
        let mut i = t_start;
        loop {
            let a = self.nodes[i].parent;
            if a == TERMINAL {
                break;
            }
            let arc = self.arcs[a as usize];
            b = b.min(arc.r_cap);
            i = arc.head as usize;
        }
        b = b.min(-self.nodes[i].tr_cap);

        let sis = (mid ^ 1) as usize;
        self.arcs[sis].r_cap = add_cap(self.arcs[sis].r_cap, b);
        self.arcs[mid as usize].r_cap -= b;

        // S: flow runs from parent to child, against the tree arc.
        let mut i = s_start;
        loop {
            let a = self.nodes[i].parent;
            if a == TERMINAL {
                break;
            }
            let arc = self.arcs[a as usize];
            self.arcs[a as usize].r_cap = add_cap(arc.r_cap, b);
            let r = self.arcs[(a ^ 1) as usize].r_cap - b;
            self.arcs[(a ^ 1) as usize].r_cap = r;
            if r <= 0.0 {
                self.orphan_front(i);
            }
            i = arc.head as usize;
        }
        self.nodes[i].tr_cap -= b;
        if self.nodes[i].tr_cap <= 0.0 {
            self.orphan_front(i);
        }

        // T: flow runs from child to parent, along the tree arc.
        let mut i = t_start;
        loop {
            let a = self.nodes[i].parent;
            if a == TERMINAL {
                break;
            }
            let arc = self.arcs[a as usize];
            let s = (a ^ 1) as usize;
            self.arcs[s].r_cap = add_cap(self.arcs[s].r_cap, b);
            let r = arc.r_cap - b;
            self.arcs[a as usize].r_cap = r;
            if r <= 0.0 {
                self.orphan_front(i);
            }
            i = arc.head as usize;
        }
        self.nodes[i].tr_cap += b;
        if self.nodes[i].tr_cap >= 0.0 {
            self.orphan_front(i);
        }

        self.flow += f64::from(b);
    }

    /// Finds new parents for all orphans or frees them.
    fn adopt(&mut self) {
        while let Some(i) = self.orphans.pop_front() {
            self.process_orphan(i);
        }
    }

    /// Hangs orphan `i` from the closest valid neighbour of its own tree, or
    /// frees it and orphans its children.
    fn process_orphan(&mut self, i: u32) {
        let iu = i as usize;
        let sink = self.nodes[iu].sink;
        let time = self.time;
        let (lo, hi) = (self.first[iu] as usize, self.first[iu + 1] as usize);
        // Whether arc a0 (i → j) lets j be i's parent: in S, j must push
        // into i; in T, i must push into j.
        let open = |arcs: &[Arc], a0: usize| {
            if sink {
                arcs[a0].r_cap > 0.0
            } else {
                arcs[a0 ^ 1].r_cap > 0.0
            }
        };

        let mut best = NO_PARENT;
        let mut d_min = INFINITE_D;
        for k in lo..hi {
            let a0 = self.out[k] as usize;
            if !open(&self.arcs, a0) {
                continue;
            }
            let j0 = self.arcs[a0].head as usize;
            let nj = self.nodes[j0];
            if nj.sink != sink || nj.parent == NO_PARENT {
                continue;
            }
            // Walk up from j to a terminal or a node already checked at this
            // time; meeting an orphan means j is cut off too.
            let mut d: u32 = 0;
            let mut j = j0;
            loop {
                let n = self.nodes[j];
                if n.ts == time {
                    d = d.saturating_add(n.dist);
                    break;
                }
                d = d.saturating_add(1);
                if n.parent == TERMINAL {
                    self.nodes[j].ts = time;
                    self.nodes[j].dist = 1;
                    break;
                }
                if n.parent == ORPHAN {
                    d = INFINITE_D;
                    break;
                }
                j = self.arcs[n.parent as usize].head as usize;
            }
            if d == INFINITE_D {
                continue;
            }
            if d < d_min {
                best = a0 as u32;
                d_min = d;
            }
            // Stamp the path so later walks stop early.
            let mut j = j0;
            while self.nodes[j].ts != time {
                self.nodes[j].ts = time;
                self.nodes[j].dist = d;
                d = d.saturating_sub(1);
                j = self.arcs[self.nodes[j].parent as usize].head as usize;
            }
        }

        if best != NO_PARENT {
            let n = &mut self.nodes[iu];
            n.parent = best;
            n.ts = time;
            n.dist = d_min.saturating_add(1);
            return;
        }

        self.nodes[iu].parent = NO_PARENT;
        for k in lo..hi {
            let a0 = self.out[k] as usize;
            let j = self.arcs[a0].head;
            let nj = self.nodes[j as usize];
            if nj.sink != sink || nj.parent == NO_PARENT {
                continue;
            }
            // A neighbour that can reach i must look at it again.
            if open(&self.arcs, a0) {
                self.set_active(j);
            }
            if nj.parent != TERMINAL
                && nj.parent != ORPHAN
                && self.arcs[nj.parent as usize].head == i
            {
                self.orphan_back(j);
            }
        }
    }

    /// Nodes reachable from the source in the residual graph, by plain
    /// breadth-first search: the definition `is_source_side` must match.
    #[cfg(test)]
    fn reachable_from_source(&self) -> Vec<bool> {
        let mut seen: Vec<bool> = self.nodes.iter().map(|n| n.tr_cap > 0.0).collect();
        let mut queue: Vec<usize> = (0..seen.len()).filter(|&i| seen[i]).collect();
        while let Some(i) = queue.pop() {
            for k in self.first[i] as usize..self.first[i + 1] as usize {
                let arc = self.arcs[self.out[k] as usize];
                let j = arc.head as usize;
                if arc.r_cap > 0.0 && !seen[j] {
                    seen[j] = true;
                    queue.push(j);
                }
            }
        }
        seen
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;
    use proptest::collection::vec;
    use proptest::prelude::*;

    /// A graph as plain data, for building and for the references.
    #[derive(Debug, Clone)]
    struct Spec {
        /// (source, sink) capacity per node.
        terminals: Vec<(f32, f32)>,
        /// (i, j, cap i→j, cap j→i).
        edges: Vec<(usize, usize, f32, f32)>,
    }

    /// The graph of `spec`; every test graph splits its loops across
    /// threads, and `sequential` compares against the one-thread path.
    fn build(spec: &Spec) -> Graph {
        let mut g = sequential(spec);
        g.set_parallel_min(1);
        g
    }

    fn sequential(spec: &Spec) -> Graph {
        let mut g = Graph::new(spec.terminals.len(), spec.edges.len());
        for (i, &(s, t)) in spec.terminals.iter().enumerate() {
            g.add_terminal(i, s, t).expect("valid terminal");
        }
        for &(i, j, c, r) in &spec.edges {
            g.add_edge(i, j, c, r).expect("valid edge");
        }
        g
    }

    /// Cut value of the partition `side` (true = with the source).
    fn cut_value(spec: &Spec, side: &[bool]) -> f64 {
        let mut v = 0.0;
        for (i, &(s, t)) in spec.terminals.iter().enumerate() {
            v += f64::from(if side[i] { t } else { s });
        }
        for &(i, j, c, r) in &spec.edges {
            if side[i] && !side[j] {
                v += f64::from(c);
            }
            if side[j] && !side[i] {
                v += f64::from(r);
            }
        }
        v
    }

    /// Minimum cut over all 2^n partitions, and the source sides of all
    /// partitions within `tol` of it intersected (the smallest minimum
    /// source side when the minimum is exact).
    fn brute_min_cut(spec: &Spec, tol: f64) -> (f64, Vec<bool>) {
        let n = spec.terminals.len();
        let sides: Vec<(f64, Vec<bool>)> = (0u32..1 << n)
            .map(|m| {
                let side: Vec<bool> = (0..n).map(|i| m >> i & 1 == 1).collect();
                (cut_value(spec, &side), side)
            })
            .collect();
        let best = sides.iter().map(|s| s.0).fold(f64::INFINITY, f64::min);
        let mut inter = vec![true; n];
        for (v, side) in &sides {
            if *v <= best + tol {
                for i in 0..n {
                    inter[i] &= side[i];
                }
            }
        }
        (best, inter)
    }

    /// Edmonds–Karp (shortest augmenting paths) on the same graph, in f64.
    fn edmonds_karp(spec: &Spec) -> f64 {
        let n = spec.terminals.len();
        let (s, t) = (n, n + 1);
        // Residual arcs: (head, cap); arc k's reverse is k ^ 1.
        let mut head: Vec<usize> = Vec::new();
        let mut cap: Vec<f64> = Vec::new();
        let mut adj: Vec<Vec<usize>> = vec![Vec::new(); n + 2];
        let mut add = |a: usize, b: usize, c: f64, r: f64| {
            adj[a].push(head.len());
            head.push(b);
            cap.push(c);
            adj[b].push(head.len());
            head.push(a);
            cap.push(r);
        };
        for (i, &(cs, ct)) in spec.terminals.iter().enumerate() {
            add(s, i, f64::from(cs), 0.0);
            add(i, t, f64::from(ct), 0.0);
        }
        for &(i, j, c, r) in &spec.edges {
            add(i, j, f64::from(c), f64::from(r));
        }
        let mut flow = 0.0;
        loop {
            let mut via: Vec<Option<usize>> = vec![None; n + 2];
            let mut queue = std::collections::VecDeque::from([s]);
            let mut seen = vec![false; n + 2];
            seen[s] = true;
            while let Some(u) = queue.pop_front() {
                for &k in &adj[u] {
                    let v = head[k];
                    if cap[k] > 0.0 && !seen[v] {
                        seen[v] = true;
                        via[v] = Some(k);
                        queue.push_back(v);
                    }
                }
            }
            if !seen[t] {
                return flow;
            }
            let mut b = f64::INFINITY;
            let mut v = t;
            while let Some(k) = via[v] {
                b = b.min(cap[k]);
                v = head[k ^ 1];
            }
            let mut v = t;
            while let Some(k) = via[v] {
                cap[k] -= b;
                cap[k ^ 1] += b;
                v = head[k ^ 1];
            }
            flow += b;
        }
    }

    fn sides(g: &Graph) -> Vec<bool> {
        (0..g.node_count()).map(|i| g.is_source_side(i)).collect()
    }

    #[test]
    fn chain_is_limited_by_its_weakest_link() {
        // s -3-> 0 -2-> 1 -5-> t
        let spec = Spec {
            terminals: vec![(3.0, 0.0), (0.0, 5.0)],
            edges: vec![(0, 1, 2.0, 0.0)],
        };
        let mut g = build(&spec);
        assert_eq!(g.maxflow(), 2.0);
        assert_eq!(sides(&g), vec![true, false]);
    }

    #[test]
    fn textbook_network_has_flow_23() {
        // CLRS (3rd ed.) figure 26.1 with v1..v4 as nodes 0..3.
        let spec = Spec {
            terminals: vec![(16.0, 0.0), (13.0, 0.0), (0.0, 20.0), (0.0, 4.0)],
            edges: vec![
                (0, 2, 12.0, 0.0),
                (1, 0, 4.0, 0.0),
                (1, 3, 14.0, 0.0),
                (2, 1, 9.0, 0.0),
                (3, 2, 7.0, 0.0),
            ],
        };
        let mut g = build(&spec);
        assert_eq!(g.maxflow(), 23.0);
        // The unique minimum cut: {s, v1, v2, v4} | {v3, t}.
        assert_eq!(sides(&g), vec![true, true, false, true]);
        assert_eq!(cut_value(&spec, &sides(&g)), 23.0);
        // Solving again gives the same answer.
        assert_eq!(g.maxflow(), 23.0);
        assert_eq!(sides(&g), vec![true, true, false, true]);
    }

    #[test]
    fn terminal_capacities_fold_into_the_flow() {
        let mut g = Graph::new(3, 0);
        g.add_terminal(0, 5.0, 3.0).expect("ok");
        g.add_terminal(1, 3.0, 5.0).expect("ok");
        g.add_terminal(2, 2.0, 0.0).expect("ok");
        g.add_terminal(2, 2.0, 1.0).expect("ok");
        // Each isolated node carries min(source, sink): 3 + 3 + 1.
        assert_eq!(g.maxflow(), 7.0);
        assert_eq!(sides(&g), vec![true, false, true]);
    }

    #[test]
    fn ties_and_unconnected_nodes_are_on_the_sink_side() {
        let mut g = Graph::new(4, 1);
        g.add_terminal(0, 2.0, 2.0).expect("ok");
        g.add_terminal(2, 1.0, 0.0).expect("ok");
        g.add_terminal(3, 0.0, 1.0).expect("ok");
        // 2 -> 3 carries all of 2's source link: both cuts cost 1, and the
        // smaller source side leaves 2 with the sink.
        g.add_edge(2, 3, 1.0, 0.0).expect("ok");
        assert_eq!(g.maxflow(), 3.0);
        assert_eq!(sides(&g), vec![false, false, false, false]);
    }

    #[test]
    fn adding_after_a_run_and_rerunning_solves_the_larger_graph() {
        let mut g = Graph::new(2, 2);
        g.add_terminal(0, 4.0, 0.0).expect("ok");
        g.add_terminal(1, 0.0, 4.0).expect("ok");
        g.add_edge(0, 1, 1.0, 0.0).expect("ok");
        assert_eq!(g.maxflow(), 1.0);
        g.add_edge(1, 0, 0.0, 2.0).expect("ok");
        assert_eq!(g.maxflow(), 3.0);
        g.reset(2);
        assert!(!g.is_source_side(0));
        assert_eq!(g.maxflow(), 0.0);
    }

    #[test]
    fn edges_get_ids_and_can_change_in_place() {
        let mut g = Graph::new(3, 3);
        assert_eq!(g.add_edge(0, 1, 2.0, 0.0), Ok(0));
        assert_eq!(g.add_edge(1, 1, 5.0, 5.0), Ok(1)); // self loop: an id, no arcs
        assert_eq!(g.add_edge(1, 2, 1.0, 0.0), Ok(2));
        assert_eq!(g.edge_count(), 3);
        g.add_terminal(0, 9.0, 0.0).expect("ok");
        g.add_terminal(2, 0.0, 9.0).expect("ok");
        assert_eq!(g.maxflow(), 1.0);
        assert_eq!(sides(&g), vec![true, true, false]);
        // Same topology, new capacities: the weak link moves to 0 → 1.
        g.set_edge(0, 0.5, 0.0).expect("ok");
        g.set_edge(2, 3.0, 0.0).expect("ok");
        assert_eq!(g.maxflow(), 0.5);
        assert_eq!(sides(&g), vec![true, false, false]);
        g.clear_terminals();
        assert_eq!(g.maxflow(), 0.0);
        assert_eq!(sides(&g), vec![false, false, false]);
        assert_eq!(
            g.set_edge(3, 1.0, 1.0),
            Err(MaxFlowError::EdgeOutOfRange { edge: 3, count: 3 })
        );
        assert_eq!(
            g.set_edge(2, 1.0, -1.0),
            Err(MaxFlowError::NegativeCapacity {
                node: 2,
                value: -1.0
            })
        );
        assert!(matches!(
            g.set_edge(0, f32::NAN, 1.0),
            Err(MaxFlowError::NonFinite { node: 0, .. })
        ));
    }

    #[test]
    fn huge_capacities_do_not_hide_small_ones() {
        // A stand-in for infinity beside unit capacities.
        let mut g = Graph::new(3, 2);
        g.add_terminal(0, f32::MAX, 0.0).expect("ok");
        g.add_terminal(0, f32::MAX, 0.0).expect("ok");
        g.add_terminal(2, 0.0, 1.5).expect("ok");
        g.add_edge(0, 1, f32::MAX, f32::MAX).expect("ok");
        g.add_edge(1, 2, 1.0, 0.0).expect("ok");
        assert_eq!(g.maxflow(), 1.0);
        assert_eq!(sides(&g), vec![true, true, false]);
    }

    #[test]
    fn bad_input_is_rejected() {
        let mut g = Graph::new(2, 1);
        assert_eq!(
            g.add_edge(0, 2, 1.0, 1.0),
            Err(MaxFlowError::NodeOutOfRange { node: 2, count: 2 })
        );
        assert_eq!(
            g.add_edge(5, 0, 1.0, 1.0),
            Err(MaxFlowError::NodeOutOfRange { node: 5, count: 2 })
        );
        assert_eq!(
            g.add_terminal(2, 1.0, 1.0),
            Err(MaxFlowError::NodeOutOfRange { node: 2, count: 2 })
        );
        assert_eq!(
            g.add_edge(0, 1, -1.0, 1.0),
            Err(MaxFlowError::NegativeCapacity {
                node: 0,
                value: -1.0
            })
        );
        assert_eq!(
            g.add_edge(0, 1, 1.0, -0.5),
            Err(MaxFlowError::NegativeCapacity {
                node: 1,
                value: -0.5
            })
        );
        assert_eq!(
            g.add_terminal(1, 0.0, -2.0),
            Err(MaxFlowError::NegativeCapacity {
                node: 1,
                value: -2.0
            })
        );
        assert_eq!(
            g.add_terminal(0, f32::INFINITY, 0.0),
            Err(MaxFlowError::NonFinite {
                node: 0,
                value: f32::INFINITY
            })
        );
        assert!(matches!(
            g.add_edge(0, 1, f32::NAN, 0.0),
            Err(MaxFlowError::NonFinite { node: 0, .. })
        ));
        // Nothing bad was stored.
        assert_eq!(g.maxflow(), 0.0);
    }

    #[test]
    fn grid_halves_split_along_the_weak_middle() {
        // 64×64, 4-connected with unit links; the left half is tied hard to
        // the source, the right half to the sink. The cheapest cut is the
        // 64 links across the middle.
        let (w, h) = (64usize, 64usize);
        let mut g = Graph::new(w * h, 2 * w * h);
        for y in 0..h {
            for x in 0..w {
                let p = y * w + x;
                if x < w / 2 {
                    g.add_terminal(p, 10.0, 0.0).expect("ok");
                } else {
                    g.add_terminal(p, 0.0, 10.0).expect("ok");
                }
                if x + 1 < w {
                    g.add_edge(p, p + 1, 1.0, 1.0).expect("ok");
                }
                if y + 1 < h {
                    g.add_edge(p, p + w, 1.0, 1.0).expect("ok");
                }
            }
        }
        assert_eq!(g.maxflow(), 64.0);
        for y in 0..h {
            for x in 0..w {
                assert_eq!(g.is_source_side(y * w + x), x < w / 2, "({x}, {y})");
            }
        }
    }

    #[test]
    fn noisy_grid_matches_edmonds_karp() {
        // Segmentation-like: noisy terminal preferences, random links.
        let (w, h) = (40usize, 30usize);
        let mut rng = Rng::new(7);
        let mut spec = Spec {
            terminals: Vec::new(),
            edges: Vec::new(),
        };
        for y in 0..h {
            for x in 0..w {
                let bias = if (x as f32 - 20.0).hypot(y as f32 - 15.0) < 9.0 {
                    1.0
                } else {
                    -1.0
                };
                let v = bias + rng.range_f32(-1.0, 1.0);
                spec.terminals
                    .push(if v > 0.0 { (v, 0.0) } else { (0.0, -v) });
                let p = y * w + x;
                if x + 1 < w {
                    spec.edges.push((p, p + 1, rng.next_f32(), rng.next_f32()));
                }
                if y + 1 < h {
                    spec.edges.push((p, p + w, rng.next_f32(), rng.next_f32()));
                }
            }
        }
        let mut g = build(&spec);
        let f = g.maxflow();
        let ek = edmonds_karp(&spec);
        assert!((f - ek).abs() <= 1e-4 * ek.max(1.0), "bk {f} ek {ek}");
        let cut = cut_value(&spec, &sides(&g));
        assert!((cut - ek).abs() <= 1e-4 * ek.max(1.0), "cut {cut} ek {ek}");
        assert_eq!(sides(&g), g.state.reachable_from_source());
        assert!(f > 1.0, "the test graph should carry flow: {f}");
    }

    fn spec_strategy(
        min_n: usize,
        max_n: usize,
        max_edges_per_node: usize,
        integer: bool,
    ) -> BoxedStrategy<Spec> {
        let cap: BoxedStrategy<f32> = if integer {
            prop_oneof![Just(0.0f32), (0u8..=6).prop_map(f32::from)].boxed()
        } else {
            prop_oneof![Just(0.0f32), 0.0f32..10.0].boxed()
        };
        (min_n..=max_n)
            .prop_flat_map(move |n| {
                (
                    prop::collection::vec((cap.clone(), cap.clone()), n),
                    prop::collection::vec(
                        (0..n, 0..n, cap.clone(), cap.clone()),
                        0..=max_edges_per_node * n,
                    ),
                )
            })
            .prop_map(|(terminals, edges)| Spec { terminals, edges })
            .boxed()
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(512))]

        #[test]
        fn flow_equals_brute_force_min_cut(spec in spec_strategy(2, 9, 3, false)) {
            let mut g = build(&spec);
            let f = g.maxflow();
            let (best, _) = brute_min_cut(&spec, 0.0);
            let tol = 1e-4 * best.max(1.0);
            prop_assert!((f - best).abs() <= tol, "flow {} brute {}", f, best);
            let side = sides(&g);
            let cut = cut_value(&spec, &side);
            prop_assert!((cut - f).abs() <= tol, "cut {} flow {}", cut, f);
            prop_assert_eq!(side, g.state.reachable_from_source());
        }

        #[test]
        fn capacities_changed_in_place_solve_like_a_fresh_graph(
            (first, caps) in spec_strategy(2, 12, 3, false).prop_flat_map(|spec| {
                let e = spec.edges.len();
                let n = spec.terminals.len();
                let cap = prop_oneof![Just(0.0f32), 0.0f32..10.0];
                (Just(spec), (vec((cap.clone(), cap.clone()), e), vec((cap.clone(), cap), n)))
            })
        ) {
            let (edge_caps, terminal_caps) = caps;
            let second = Spec {
                terminals: terminal_caps,
                edges: first.edges.iter().zip(&edge_caps).map(|(&(i, j, _, _), &(c, r))| (i, j, c, r)).collect(),
            };
            let mut g = build(&first);
            g.maxflow();
            for (e, &(c, r)) in edge_caps.iter().enumerate() {
                g.set_edge(e, c, r).expect("valid");
            }
            g.clear_terminals();
            for (i, &(s, t)) in second.terminals.iter().enumerate() {
                g.add_terminal(i, s, t).expect("valid");
            }
            let f = g.maxflow();
            let mut fresh = sequential(&second);
            let f2 = fresh.maxflow();
            prop_assert!((f - f2).abs() <= 1e-4 * f2.max(1.0), "in place {} fresh {}", f, f2);
            prop_assert_eq!(sides(&g), sides(&fresh));
        }

        #[test]
        fn integer_graphs_are_solved_exactly_with_the_smallest_source_side(spec in spec_strategy(2, 9, 3, true)) {
            let mut g = build(&spec);
            let f = g.maxflow();
            let (best, smallest) = brute_min_cut(&spec, 1e-9);
            prop_assert_eq!(f, best);
            prop_assert_eq!(cut_value(&spec, &sides(&g)), best);
            prop_assert_eq!(sides(&g), smallest);
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]

        #[test]
        fn flow_equals_edmonds_karp_on_larger_graphs(spec in spec_strategy(40, 60, 4, false)) {
            let mut g = build(&spec);
            let f = g.maxflow();
            let ek = edmonds_karp(&spec);
            let tol = 1e-4 * ek.max(1.0);
            prop_assert!((f - ek).abs() <= tol, "bk {} ek {}", f, ek);
            let cut = cut_value(&spec, &sides(&g));
            prop_assert!((cut - ek).abs() <= tol, "cut {} ek {}", cut, ek);
            prop_assert_eq!(sides(&g), g.state.reachable_from_source());
        }
    }
}
