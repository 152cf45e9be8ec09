//! The problem as callers state it: [`GridProblem`], a Potts energy over a
//! masked texel grid; the checks that turn malformed input (sizes, labels,
//! non-finite or negative terms) into a typed error before any work; and
//! [`energy`], which sums exactly the terms the solver lowers, in a fixed
//! order so that it and [`alpha_expansion`](super::alpha_expansion) agree
//! to the bit whatever the number of threads.

use rayon::prelude::*;

use super::{GraphCutError, NOT_CANDIDATE, Split};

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
pub(super) fn texel_count(width: u32, height: u32) -> Result<usize, GraphCutError> {
    let n = u64::from(width) * u64::from(height);
    if n >= u64::from(u32::MAX) {
        return Err(GraphCutError::GridTooLarge { width, height });
    }
    Ok(n as usize)
}

/// A checked problem: sizes, labels, costs and weights touching the mask.
pub(super) struct Checked {
    /// Texels.
    pub(super) n: usize,
    /// Candidate labels.
    pub(super) k: usize,
    /// Label value → its first index in `labels`, or [`NOT_CANDIDATE`].
    pub(super) index_of: [u32; 256],
    /// Masked texels in increasing order.
    pub(super) masked: Vec<u32>,
    pub(super) split: Split,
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
    pub(super) fn new(
        p: &GridProblem,
        current: &[u8],
        split: Split,
    ) -> Result<Checked, GraphCutError> {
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
    pub(super) fn col(&self, l: u8) -> usize {
        self.index_of[l as usize] as usize
    }

    /// The energy of `labels` (see the module docs), summed in `f64` by
    /// chunks of [`Split::chunk`] masked texels whose sums are added in
    /// order, on one thread or several alike, so [`energy`] and
    /// [`alpha_expansion`](super::alpha_expansion) agree exactly.
    pub(super) fn energy(&self, p: &GridProblem, labels: &[u8]) -> f64 {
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

pub(super) fn energy_with(
    p: &GridProblem,
    current: &[u8],
    split: Split,
) -> Result<f64, GraphCutError> {
    let c = Checked::new(p, current, split)?;
    Ok(c.energy(p, current))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::graphcut::test_support::{Owned, close};
    use crate::graphcut::{ExpansionParams, alpha_expansion};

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
}
