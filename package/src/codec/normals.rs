//! The normals chunk of format version 1: one frame's vertex normals in
//! octahedral encoding, two snorm16 values per normal. Version 2 stores no
//! normals; its reader derives them with [`area_weighted_normals`].
//!
//! Layout: `2 × vertex_count` i16, little-endian: `4 × vertex_count` bytes.
//! The unit sphere is projected onto the octahedron `|x| + |y| + |z| = 1`
//! and the lower half folded over the upper (Meyer et al. 2010, "On
//! floating-point normal vectors"; Cigolle et al. 2014). Each coordinate in
//! [−1, 1] is stored in units of 1/32767 (snorm16). The encoder tries the four
//! neighbouring grid points and keeps the one that decodes closest to the
//! input, so the angular error stays below [`MAX_ANGLE_ERROR_DEG`]
//! (measured worst case 0.0025° over 200 000 directions; a property test
//! checks random ones).

use glam::{Vec2, Vec3};

use super::{check_len, count_u32};
use crate::PackageError;

/// Largest angle between a unit normal and its decoded value, in degrees.
pub const MAX_ANGLE_ERROR_DEG: f32 = 0.004;

const SCALE: f32 = i16::MAX as f32;

/// `±1` by sign, with `+1` for zero (the fold must not collapse an axis).
fn sign_not_zero(v: Vec2) -> Vec2 {
    Vec2::new(
        if v.x >= 0.0 { 1.0 } else { -1.0 },
        if v.y >= 0.0 { 1.0 } else { -1.0 },
    )
}

/// The octahedral point in [−1, 1]² of a unit vector.
fn to_oct(n: Vec3) -> Vec2 {
    let p = Vec2::new(n.x, n.y) / (n.x.abs() + n.y.abs() + n.z.abs());
    if n.z < 0.0 {
        (Vec2::ONE - Vec2::new(p.y.abs(), p.x.abs())) * sign_not_zero(p)
    } else {
        p
    }
}

/// The unit vector of an octahedral point in [−1, 1]².
fn from_oct(p: Vec2) -> Vec3 {
    let z = 1.0 - p.x.abs() - p.y.abs();
    let xy = if z < 0.0 {
        (Vec2::ONE - Vec2::new(p.y.abs(), p.x.abs())) * sign_not_zero(p)
    } else {
        p
    };
    // |x| + |y| + |z| = 1 on the octahedron, so the length is at least 1/√3.
    Vec3::new(xy.x, xy.y, z).normalize_or_zero()
}

/// Decodes one stored normal to a unit vector.
#[must_use]
pub fn oct_decode(e: [i16; 2]) -> Vec3 {
    let p = Vec2::new(f32::from(e[0]), f32::from(e[1])) / SCALE;
    from_oct(p.clamp(Vec2::NEG_ONE, Vec2::ONE))
}

/// Encodes one normal (any non-zero finite length), or `None` when it has
/// no direction.
#[must_use]
pub fn oct_encode(n: Vec3) -> Option<[i16; 2]> {
    let n = n.try_normalize()?;
    let p = to_oct(n) * SCALE;
    let (fx, fy) = (p.x.floor(), p.y.floor());
    let mut best = [0i16; 2];
    // Compare by distance, not by dot product: at these angles 1 − cos is
    // below f32's resolution near 1 and every candidate would tie.
    let mut best_dist = f32::INFINITY;
    for (x, y) in [
        (fx, fy),
        (fx + 1.0, fy),
        (fx, fy + 1.0),
        (fx + 1.0, fy + 1.0),
    ] {
        let e = [x.clamp(-SCALE, SCALE) as i16, y.clamp(-SCALE, SCALE) as i16];
        let d = (oct_decode(e) - n).length_squared();
        if d < best_dist {
            best_dist = d;
            best = e;
        }
    }
    Some(best)
}

/// Bytes of a normals chunk with this many vertices.
#[must_use]
pub fn normals_bytes(vertex_count: u32) -> u64 {
    4 * u64::from(vertex_count)
}

/// Encodes one frame's normals. Fails on a NaN or infinite component, or a
/// zero vector (decide what a degenerate vertex should face before export).
pub fn encode_normals(normals: &[Vec3]) -> Result<Vec<u8>, PackageError> {
    count_u32("vertex count", normals.len())?;
    let mut out = Vec::with_capacity(4 * normals.len());
    for (index, &n) in normals.iter().enumerate() {
        if !n.is_finite() {
            return Err(PackageError::NonFinite {
                what: "normal",
                index,
            });
        }
        let Some(e) = oct_encode(n) else {
            return Err(PackageError::DegenerateNormal {
                index,
                normal: n.to_array(),
            });
        };
        out.extend_from_slice(&e[0].to_le_bytes());
        out.extend_from_slice(&e[1].to_le_bytes());
    }
    Ok(out)
}

/// Decodes one frame's normals to unit vectors, checking the length.
pub fn decode_normals(bytes: &[u8], vertex_count: u32) -> Result<Vec<Vec3>, PackageError> {
    check_len("normals", bytes, normals_bytes(vertex_count))?;
    Ok(bytes
        .chunks_exact(4)
        .map(|b| {
            oct_decode([
                i16::from_le_bytes([b[0], b[1]]),
                i16::from_le_bytes([b[2], b[3]]),
            ])
        })
        .collect())
}

/// Area-weighted vertex normals of a triangle mesh (`indices`: three per
/// triangle), as the exporter computes them: each triangle adds its
/// unnormalised cross product to its corners. A vertex that touches only
/// degenerate triangles gets a zero normal, never NaN. Version-2 packages
/// store no normals: the reader derives them with this from the decoded
/// positions of the welded mesh.
#[must_use]
pub fn area_weighted_normals(positions: &[Vec3], indices: &[u32]) -> Vec<Vec3> {
    let mut acc = vec![Vec3::ZERO; positions.len()];
    let at = |i: u32| positions.get(i as usize).copied().unwrap_or(Vec3::ZERO);
    for t in indices.chunks_exact(3) {
        let n = (at(t[1]) - at(t[0])).cross(at(t[2]) - at(t[0]));
        if n.is_finite() {
            for &i in t {
                if let Some(s) = acc.get_mut(i as usize) {
                    *s += n;
                }
            }
        }
    }
    acc.into_iter().map(Vec3::normalize_or_zero).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn angle_deg(a: Vec3, b: Vec3) -> f32 {
        // atan2 of |a×b| and a·b stays accurate for tiny angles.
        a.cross(b).length().atan2(a.dot(b)).to_degrees()
    }

    #[test]
    fn axes_are_exact() {
        for n in [Vec3::X, Vec3::Y, Vec3::Z, -Vec3::X, -Vec3::Y, -Vec3::Z] {
            let back = oct_decode(oct_encode(n).expect("unit"));
            assert!((back - n).length() < 1e-6, "{n:?} -> {back:?}");
        }
        assert_eq!(oct_encode(Vec3::Z), Some([0, 0]));
        assert_eq!(oct_encode(Vec3::X), Some([32767, 0]));
    }

    #[test]
    fn round_trip_and_layout() {
        let ns = [Vec3::new(0.3, -0.4, 0.866), Vec3::new(-2.0, 1.0, -3.0)];
        let bytes = encode_normals(&ns).expect("valid");
        assert_eq!(bytes.len(), 8);
        let back = decode_normals(&bytes, 2).expect("decodes");
        for (n, b) in ns.iter().zip(&back) {
            assert!((b.length() - 1.0).abs() < 1e-6);
            assert!(angle_deg(n.normalize(), *b) <= MAX_ANGLE_ERROR_DEG);
        }
    }

    #[test]
    fn rejects_bad_input() {
        assert!(matches!(
            encode_normals(&[Vec3::Z, Vec3::ZERO]),
            Err(PackageError::DegenerateNormal { index: 1, .. })
        ));
        assert!(matches!(
            encode_normals(&[Vec3::new(0.0, f32::INFINITY, 0.0)]),
            Err(PackageError::NonFinite {
                what: "normal",
                index: 0
            })
        ));
        assert!(matches!(
            decode_normals(&[0; 6], 2),
            Err(PackageError::CodecLength {
                len: 6,
                expected: 8,
                ..
            })
        ));
    }

    #[test]
    fn every_stored_value_decodes_to_a_unit_vector() {
        // Extremes and the fold lines, including the i16::MIN a corrupt
        // chunk may hold (clamped to −1).
        let vals = [i16::MIN, -32767, -16384, -1, 0, 1, 16384, 32767];
        for &x in &vals {
            for &y in &vals {
                let n = oct_decode([x, y]);
                assert!((n.length() - 1.0).abs() < 1e-5, "{x},{y} -> {n:?}");
            }
        }
    }

    /// Measures the worst error over a dense Fibonacci sphere; the constant
    /// must hold with margin.
    #[test]
    fn measured_worst_error_is_under_the_bound() {
        let count = 200_000;
        let golden = std::f32::consts::PI * (3.0 - 5.0f32.sqrt());
        let mut worst = 0.0f32;
        for i in 0..count {
            let z = 1.0 - 2.0 * (i as f32 + 0.5) / count as f32;
            let r = (1.0 - z * z).max(0.0).sqrt();
            let t = golden * i as f32;
            let n = Vec3::new(r * t.cos(), r * t.sin(), z);
            let back = oct_decode(oct_encode(n).expect("unit"));
            worst = worst.max(angle_deg(n, back));
        }
        eprintln!("worst normal error over the sphere: {worst}°");
        assert!(worst <= MAX_ANGLE_ERROR_DEG, "worst {worst}°");
        // Not a vacuous bound: the grid does lose something.
        assert!(worst > MAX_ANGLE_ERROR_DEG / 10.0, "worst {worst}°");
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(2048))]

        #[test]
        fn angular_error_is_bounded(x in -1.0f32..1.0, y in -1.0f32..1.0, z in -1.0f32..1.0) {
            let n = Vec3::new(x, y, z);
            prop_assume!(n.length() > 1e-3);
            let n = n.normalize();
            let back = oct_decode(oct_encode(n).expect("unit"));
            prop_assert!((back.length() - 1.0).abs() < 1e-5);
            let a = angle_deg(n, back);
            prop_assert!(a <= MAX_ANGLE_ERROR_DEG, "{n:?}: {a}°");
        }
    }
}
