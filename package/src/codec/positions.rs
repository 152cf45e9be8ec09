//! The positions chunk: one frame's vertex positions, each axis quantised
//! to u16 inside the whole sequence's bounding box.
//!
//! Layout: `3 × vertex_count` u16 (x, y, z per vertex), little-endian:
//! `6 × vertex_count` bytes. Axis `a` decodes as
//! `min[a] + q × step[a]` with `step = (max − min) / 65535`; the encoder
//! rounds to the nearest step, so the error is at most half a step per
//! axis ([`QuantBounds::max_error`]), plus the f32 rounding of the decoder
//! itself (a few ulps of the box's largest coordinate). One box for the
//! sequence keeps a vertex that does not move bit-identical across frames.

use glam::Vec3;
use serde::{Deserialize, Serialize};

use super::{check_len, count_u32};
use crate::PackageError;

/// Largest quantised value.
const Q_MAX: f32 = u16::MAX as f32;

/// The box positions are quantised in: every position of every frame lies
/// inside it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct QuantBounds {
    /// Smallest x, y, z over the sequence (metres, world space).
    pub min: Vec3,
    /// Largest x, y, z over the sequence.
    pub max: Vec3,
}

impl QuantBounds {
    /// A box from its corners; both finite and `min <= max` on every axis.
    pub fn new(min: Vec3, max: Vec3) -> Result<Self, PackageError> {
        let b = Self { min, max };
        b.check()?;
        Ok(b)
    }

    /// The smallest box holding every point of every frame.
    pub fn around<'a>(frames: impl IntoIterator<Item = &'a [Vec3]>) -> Result<Self, PackageError> {
        let mut min = Vec3::splat(f32::INFINITY);
        let mut max = Vec3::splat(f32::NEG_INFINITY);
        for frame in frames {
            if let Some(index) = frame.iter().position(|p| !p.is_finite()) {
                return Err(PackageError::NonFinite {
                    what: "position",
                    index,
                });
            }
            for &p in frame {
                min = min.min(p);
                max = max.max(p);
            }
        }
        if !min.is_finite() {
            return Err(PackageError::InvalidField {
                field: "geometry.bounds".into(),
                reason: "no positions to bound".into(),
            });
        }
        Self::new(min, max)
    }

    /// Checks that both corners are finite and ordered.
    pub fn check(&self) -> Result<(), PackageError> {
        let ok = self.min.is_finite()
            && self.max.is_finite()
            && self.min.cmple(self.max).all()
            && (self.max - self.min).is_finite();
        if ok {
            Ok(())
        } else {
            Err(PackageError::InvalidField {
                field: "geometry.bounds".into(),
                reason: format!(
                    "min {:?} and max {:?} must be finite with min <= max",
                    self.min, self.max
                ),
            })
        }
    }

    /// Size of one quantisation step per axis: `(max − min) / 65535`.
    #[must_use]
    pub fn step(&self) -> Vec3 {
        (self.max - self.min) / Q_MAX
    }

    /// The largest quantisation error per axis: half a step.
    #[must_use]
    pub fn max_error(&self) -> Vec3 {
        0.5 * self.step()
    }

    /// Quantises one point (which must lie in the box), rounding to nearest.
    #[must_use]
    pub fn quantise(&self, p: Vec3) -> [u16; 3] {
        let q = |v: f32, lo: f32, hi: f32| -> u16 {
            let extent = f64::from(hi) - f64::from(lo);
            if extent <= 0.0 {
                return 0;
            }
            let t = (f64::from(v) - f64::from(lo)) / extent * f64::from(u16::MAX);
            t.round().clamp(0.0, f64::from(u16::MAX)) as u16
        };
        [
            q(p.x, self.min.x, self.max.x),
            q(p.y, self.min.y, self.max.y),
            q(p.z, self.min.z, self.max.z),
        ]
    }

    /// The point a quantised value stands for.
    #[must_use]
    pub fn dequantise(&self, q: [u16; 3]) -> Vec3 {
        let step = self.step();
        Vec3::new(
            self.min.x + f32::from(q[0]) * step.x,
            self.min.y + f32::from(q[1]) * step.y,
            self.min.z + f32::from(q[2]) * step.z,
        )
    }

    fn contains(&self, p: Vec3) -> bool {
        p.cmpge(self.min).all() && p.cmple(self.max).all()
    }
}

/// Bytes of a positions chunk with this many vertices.
#[must_use]
pub fn positions_bytes(vertex_count: u32) -> u64 {
    6 * u64::from(vertex_count)
}

/// Quantises one frame's positions. Fails on a non-finite point or one
/// outside `bounds` (compute the box over the whole sequence with
/// [`QuantBounds::around`]).
pub fn quantise_all(points: &[Vec3], bounds: &QuantBounds) -> Result<Vec<[u16; 3]>, PackageError> {
    bounds.check()?;
    count_u32("vertex count", points.len())?;
    points
        .iter()
        .enumerate()
        .map(|(index, &p)| {
            if !p.is_finite() {
                return Err(PackageError::NonFinite {
                    what: "position",
                    index,
                });
            }
            if !bounds.contains(p) {
                return Err(PackageError::OutsideBounds {
                    index,
                    point: p.to_array(),
                    min: bounds.min.to_array(),
                    max: bounds.max.to_array(),
                });
            }
            Ok(bounds.quantise(p))
        })
        .collect()
}

/// Encodes one frame's positions as a version-1 `positions` chunk
/// ([`quantise_all`], then `x, y, z` u16 per vertex).
pub fn encode_positions(points: &[Vec3], bounds: &QuantBounds) -> Result<Vec<u8>, PackageError> {
    Ok(quantise_all(points, bounds)?
        .iter()
        .flatten()
        .flat_map(|q| q.to_le_bytes())
        .collect())
}

/// Decodes one frame's positions, checking the length against the count.
pub fn decode_positions(
    bytes: &[u8],
    vertex_count: u32,
    bounds: &QuantBounds,
) -> Result<Vec<Vec3>, PackageError> {
    bounds.check()?;
    check_len("positions", bytes, positions_bytes(vertex_count))?;
    Ok(bytes
        .chunks_exact(6)
        .map(|b| {
            bounds.dequantise([
                u16::from_le_bytes([b[0], b[1]]),
                u16::from_le_bytes([b[2], b[3]]),
                u16::from_le_bytes([b[4], b[5]]),
            ])
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn corners_are_exact_and_layout_is_xyz() {
        let b = QuantBounds::new(Vec3::new(-1.0, 0.0, 2.0), Vec3::new(1.0, 2.0, 2.0)).expect("box");
        let pts = [b.min, b.max, Vec3::new(0.0, 1.0, 2.0)];
        let bytes = encode_positions(&pts, &b).expect("inside");
        assert_eq!(bytes.len(), 18);
        assert_eq!(&bytes[0..6], &[0, 0, 0, 0, 0, 0]);
        assert_eq!(&bytes[6..12], &[0xFF, 0xFF, 0xFF, 0xFF, 0, 0]);
        // The middle rounds to 32768 (32767.5 rounds half away from zero).
        assert_eq!(u16::from_le_bytes([bytes[12], bytes[13]]), 32768);
        let back = decode_positions(&bytes, 3, &b).expect("decodes");
        assert_eq!(back[0], b.min);
        assert!((back[1] - b.max).abs().max_element() < 1e-6);
        // A flat axis (z) decodes to its one value exactly.
        assert!(back.iter().all(|p| p.z == 2.0));
        assert!((back[2] - pts[2]).abs().cmple(b.max_error() + 1e-6).all());
    }

    #[test]
    fn rejects_bad_input() {
        let b = QuantBounds::new(Vec3::ZERO, Vec3::ONE).expect("box");
        assert!(matches!(
            encode_positions(&[Vec3::new(0.5, 1.5, 0.5)], &b),
            Err(PackageError::OutsideBounds { index: 0, .. })
        ));
        assert!(matches!(
            encode_positions(&[Vec3::ZERO, Vec3::new(f32::NAN, 0.0, 0.0)], &b),
            Err(PackageError::NonFinite { index: 1, .. })
        ));
        assert!(matches!(
            decode_positions(&[0; 7], 1, &b),
            Err(PackageError::CodecLength {
                len: 7,
                expected: 6,
                ..
            })
        ));
        assert!(matches!(
            QuantBounds::new(Vec3::ONE, Vec3::ZERO),
            Err(PackageError::InvalidField { .. })
        ));
        assert!(matches!(
            QuantBounds::new(Vec3::ZERO, Vec3::splat(f32::INFINITY)),
            Err(PackageError::InvalidField { .. })
        ));
        let empty: [&[Vec3]; 0] = [];
        assert!(QuantBounds::around(empty).is_err());
    }

    #[test]
    fn around_bounds_every_frame() {
        let f0 = [Vec3::new(0.0, 1.0, 2.0), Vec3::new(-1.0, 5.0, 0.0)];
        let f1 = [Vec3::new(3.0, -2.0, 1.0)];
        let b = QuantBounds::around([&f0[..], &f1[..]]).expect("box");
        assert_eq!(b.min, Vec3::new(-1.0, -2.0, 0.0));
        assert_eq!(b.max, Vec3::new(3.0, 5.0, 2.0));
    }

    fn point_in(b: QuantBounds, t: (f32, f32, f32)) -> Vec3 {
        let p = b.min + (b.max - b.min) * Vec3::new(t.0, t.1, t.2);
        p.clamp(b.min, b.max)
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(512))]

        /// The stated bound: at most half a step per axis, plus the
        /// decoder's own f32 rounding (4 ulps of the box's magnitude).
        #[test]
        fn error_is_at_most_half_a_step(
            lo in (-100.0f32..100.0, -100.0f32..100.0, -100.0f32..100.0),
            ext in (0.0f32..50.0, 0.0f32..50.0, 1e-4f32..50.0),
            ts in prop::collection::vec((0.0f32..=1.0, 0.0f32..=1.0, 0.0f32..=1.0), 1..32),
        ) {
            let min = Vec3::new(lo.0, lo.1, lo.2);
            let b = QuantBounds::new(min, min + Vec3::new(ext.0, ext.1, ext.2)).expect("box");
            let pts: Vec<Vec3> = ts.into_iter().map(|t| point_in(b, t)).collect();
            let bytes = encode_positions(&pts, &b).expect("inside");
            let back = decode_positions(&bytes, pts.len() as u32, &b).expect("decodes");
            let magnitude = b.min.abs().max(b.max.abs()).max_element();
            let slack = 4.0 * f32::EPSILON * magnitude;
            for (p, q) in pts.iter().zip(&back) {
                let err = (*p - *q).abs();
                prop_assert!(
                    err.cmple(b.max_error() + Vec3::splat(slack)).all(),
                    "error {err:?} over bound {:?} (+{slack})", b.max_error()
                );
            }
        }

        /// Re-encoding decoded positions gives the same bytes: quantisation
        /// is idempotent, so a player-side re-export loses nothing more.
        #[test]
        fn requantising_is_stable(
            qs in prop::collection::vec((any::<u16>(), any::<u16>(), any::<u16>()), 1..32),
        ) {
            let b = QuantBounds::new(Vec3::new(-1.5, 0.0, -0.25), Vec3::new(1.5, 1.8, 0.25)).expect("box");
            let bytes: Vec<u8> = qs.iter().flat_map(|&(x, y, z)| {
                [x.to_le_bytes(), y.to_le_bytes(), z.to_le_bytes()].concat()
            }).collect();
            let pts = decode_positions(&bytes, qs.len() as u32, &b).expect("decodes");
            let pts: Vec<Vec3> = pts.into_iter().map(|p| p.clamp(b.min, b.max)).collect();
            let again = encode_positions(&pts, &b).expect("inside");
            prop_assert_eq!(again, bytes);
        }
    }
}
