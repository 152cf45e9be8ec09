//! Fixtures shared by the graph-cut unit tests: a problem that owns its
//! data, with a shortcut to solve it, and the tolerance energies are
//! compared with.

use super::{ExpansionParams, GridProblem, alpha_expansion};

/// A problem owning its data.
#[derive(Debug, Clone)]
pub(super) struct Owned {
    pub(super) width: u32,
    pub(super) height: u32,
    pub(super) labels: Vec<u8>,
    pub(super) costs: Vec<f32>,
    pub(super) mask: Vec<bool>,
    pub(super) right: Vec<f32>,
    pub(super) down: Vec<f32>,
    pub(super) extra: Vec<(u32, u32, f32)>,
}

impl Owned {
    /// Every texel free, zero costs, uniform weights.
    pub(super) fn uniform(width: u32, height: u32, labels: &[u8], w: f32) -> Owned {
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

    pub(super) fn problem(&self) -> GridProblem<'_> {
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

    pub(super) fn set_costs(&mut self, t: usize, c: &[f32]) {
        let k = self.labels.len();
        self.costs[t * k..(t + 1) * k].copy_from_slice(c);
    }

    pub(super) fn solve(&self, start: &[u8]) -> (Vec<u8>, f64) {
        alpha_expansion(&self.problem(), start, &ExpansionParams::default()).expect("valid problem")
    }
}

pub(super) fn close(a: f64, b: f64) -> bool {
    (a - b).abs() <= 1e-6 * (1.0 + b.abs())
}
