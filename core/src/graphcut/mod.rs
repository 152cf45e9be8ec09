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
//! Files: `problem` (the grid problem, its checks and [`energy`]), `model`
//! (the energy over band nodes, split into components), `expansion` (the
//! moves and [`alpha_expansion`]) and `weights` ([`contrast_weight`]).
//!
//! This module depends on [`crate::maxflow`] only.

use thiserror::Error;

use crate::maxflow::MaxFlowError;

mod expansion;
mod model;
mod problem;
#[cfg(test)]
mod test_support;
mod weights;

pub use expansion::alpha_expansion;
pub use problem::{GridProblem, energy};
pub use weights::{contrast_weight, contrast_weights};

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
