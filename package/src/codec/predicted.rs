//! Predicted positions (format version 2): one frame's quantised positions
//! of the welded mesh, coded as residuals against a prediction and
//! deflated; lossless with respect to the quantised values.
//!
//! A temporally coherent mesh moves a little from frame to frame, so the
//! quantised positions of frame `f` are close to those of `f − 1`, and
//! closer still to the straight-line continuation `2·q(f−1) − q(f−2)` of a
//! vertex in steady motion. The residuals are small integers that deflate
//! to a fraction of the 6 bytes a vertex takes as it is. A keyframe every
//! [`crate::manifest::Geometry::keyframe_interval`] frames is predicted
//! from within the frame only (each vertex from the one before it in the
//! mesh's order), so decoding any frame needs at most that many chunks.
//!
//! Layout: [`HEADER_BYTES`] bytes, then raw deflate (RFC 1951) of the
//! residuals, which inflate to exactly `6 × source_vertex_count` bytes:
//!
//! | bytes | type | value |
//! |---|---|---|
//! | 0 | u8 | predictor: `0` [`Predictor::Spatial`], `1` [`Predictor::Previous`], `2` [`Predictor::Linear`] |
//! | 1..4 | `[u8; 3]` | reserved, `0` |
//! | 4.. | | deflate of six planes of `source_vertex_count` bytes: x low bytes, x high bytes, y low, y high, z low, z high |
//!
//! Each residual is `q − prediction` modulo 2¹⁶, as a signed 16-bit value
//! zigzag-mapped (`0, −1, 1, −2, …` → `0, 1, 2, 3, …`) so that small
//! residuals of either sign have a zero high byte. Predictions use the same
//! wrapping arithmetic, so decoding restores `q` exactly whatever it is.

use miniz_oxide::deflate::compress_to_vec;
use miniz_oxide::inflate::decompress_to_vec_with_limit;

use glam::Vec3;

use super::positions::{QuantBounds, quantise_all};
use crate::PackageError;

/// Bytes before the deflate stream.
pub const HEADER_BYTES: usize = 4;
/// Deflate level the encoder uses (miniz's 0..=10; 9 is zlib's best).
const LEVEL: u8 = 9;

/// Quantised positions, one `[x, y, z]` per vertex
/// ([`super::positions::QuantBounds::quantise`]).
pub type Quantised = [u16; 3];

/// What a frame's positions are predicted from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum Predictor {
    /// Each vertex from the vertex before it in the mesh's order (the
    /// first from zero): needs no other frame, so keyframes use it.
    Spatial = 0,
    /// Each vertex from itself in the frame before.
    Previous = 1,
    /// Each vertex from `2·q(f−1) − q(f−2)`: steady motion continued.
    Linear = 2,
}

impl Predictor {
    /// Frames before this one that the predictor reads.
    #[must_use]
    pub const fn references(self) -> u32 {
        self as u32
    }

    fn from_byte(b: u8) -> Result<Self, PackageError> {
        Ok(match b {
            0 => Self::Spatial,
            1 => Self::Previous,
            2 => Self::Linear,
            _ => return Err(bad(format!("predictor {b} is not 0, 1 or 2"))),
        })
    }
}

fn bad(reason: impl Into<String>) -> PackageError {
    PackageError::Positions(reason.into())
}

/// The frames a predicted chunk may refer to: the one before and the one
/// before that, where they lie in the same keyframe interval.
#[derive(Debug, Clone, Copy, Default)]
pub struct References<'a> {
    /// Frame `f − 1`'s quantised positions.
    pub previous: Option<&'a [Quantised]>,
    /// Frame `f − 2`'s.
    pub before_previous: Option<&'a [Quantised]>,
}

fn zigzag(r: u16) -> u16 {
    let s = r as i16;
    ((s << 1) ^ (s >> 15)) as u16
}

fn unzigzag(z: u16) -> u16 {
    (z >> 1) ^ (z & 1).wrapping_neg()
}

fn prediction(p: Predictor, refs: &References<'_>, q: &[Quantised], i: usize, a: usize) -> u16 {
    match p {
        Predictor::Spatial => i.checked_sub(1).map_or(0, |j| q[j][a]),
        Predictor::Previous => refs.previous.map_or(0, |r| r[i][a]),
        Predictor::Linear => match (refs.previous, refs.before_previous) {
            (Some(r1), Some(r2)) => r1[i][a].wrapping_mul(2).wrapping_sub(r2[i][a]),
            _ => 0,
        },
    }
}

fn check_references(p: Predictor, refs: &References<'_>, n: usize) -> Result<(), PackageError> {
    let need = |r: Option<&[Quantised]>, what: &str| match r {
        Some(r) if r.len() == n => Ok(()),
        Some(r) => Err(bad(format!(
            "the {what} frame has {} vertices, this one {n}",
            r.len()
        ))),
        None => Err(bad(format!(
            "predictor {p:?} needs the {what} frame, which lies before the keyframe"
        ))),
    };
    match p {
        Predictor::Spatial => Ok(()),
        Predictor::Previous => need(refs.previous, "previous"),
        Predictor::Linear => {
            need(refs.previous, "previous")?;
            need(refs.before_previous, "second previous")
        }
    }
}

/// Encodes `q` with predictor `p`. Fails when `p` needs a frame that
/// `refs` lacks or one of another vertex count.
pub fn encode_predicted_with(
    q: &[Quantised],
    refs: &References<'_>,
    p: Predictor,
) -> Result<Vec<u8>, PackageError> {
    check_references(p, refs, q.len())?;
    let n = q.len();
    let mut planes = vec![0u8; 6 * n];
    for a in 0..3 {
        for i in 0..n {
            let z = zigzag(q[i][a].wrapping_sub(prediction(p, refs, q, i, a)));
            let [lo, hi] = z.to_le_bytes();
            planes[2 * a * n + i] = lo;
            planes[(2 * a + 1) * n + i] = hi;
        }
    }
    let stream = compress_to_vec(&planes, LEVEL);
    let mut out = Vec::with_capacity(HEADER_BYTES + stream.len());
    out.extend_from_slice(&[p as u8, 0, 0, 0]);
    out.extend_from_slice(&stream);
    Ok(out)
}

/// Encodes `q` with whichever predictor that `refs` allows gives the
/// fewest bytes.
pub fn encode_predicted(q: &[Quantised], refs: &References<'_>) -> Result<Vec<u8>, PackageError> {
    let mut best = encode_predicted_with(q, refs, Predictor::Spatial)?;
    for p in [Predictor::Previous, Predictor::Linear] {
        if check_references(p, refs, q.len()).is_ok() {
            let b = encode_predicted_with(q, refs, p)?;
            if b.len() < best.len() {
                best = b;
            }
        }
    }
    Ok(best)
}

/// The predictor a chunk names, checking the header.
pub fn chunk_predictor(bytes: &[u8]) -> Result<Predictor, PackageError> {
    if bytes.len() < HEADER_BYTES {
        return Err(bad(format!(
            "{} bytes, shorter than the {HEADER_BYTES}-byte header",
            bytes.len()
        )));
    }
    if bytes[1..HEADER_BYTES] != [0, 0, 0] {
        return Err(bad("reserved bytes 1..4 are not zero"));
    }
    Predictor::from_byte(bytes[0])
}

/// Decodes a chunk of `vertex_count` vertices against `refs`, rejecting a
/// short or malformed header, a predictor whose frames `refs` lacks, and a
/// deflate stream that is damaged or inflates to anything but
/// `6 × vertex_count` bytes (it never inflates more).
pub fn decode_predicted(
    bytes: &[u8],
    vertex_count: u32,
    refs: &References<'_>,
) -> Result<Vec<Quantised>, PackageError> {
    let p = chunk_predictor(bytes)?;
    let n = vertex_count as usize;
    check_references(p, refs, n)?;
    let planes = decompress_to_vec_with_limit(&bytes[HEADER_BYTES..], 6 * n)
        .map_err(|e| bad(format!("deflate stream: {e}")))?;
    if planes.len() != 6 * n {
        return Err(bad(format!(
            "deflate stream holds {} bytes, {} expected for {n} vertices",
            planes.len(),
            6 * n
        )));
    }
    let mut q = vec![[0u16; 3]; n];
    for i in 0..n {
        for a in 0..3 {
            let z = u16::from_le_bytes([planes[2 * a * n + i], planes[(2 * a + 1) * n + i]]);
            // The spatial predictor reads this frame's earlier vertices,
            // which are decoded already.
            q[i][a] = unzigzag(z).wrapping_add(prediction(p, refs, &q, i, a));
        }
    }
    Ok(q)
}

/// Encodes a sequence's frames in order, as a version-2 writer stores
/// them: frame `f` is a keyframe when `f % interval == 0`, and the others
/// are predicted from the frames since.
#[derive(Debug, Clone)]
pub struct SequenceEncoder {
    bounds: QuantBounds,
    interval: u32,
    next: u32,
    /// The frames since the keyframe that predictions may read, newest last.
    history: Vec<Vec<Quantised>>,
}

impl SequenceEncoder {
    /// Starts at frame 0. `bounds` must hold every frame's positions;
    /// `interval` is the manifest's `geometry.keyframe_interval` (≥ 1).
    pub fn new(bounds: QuantBounds, interval: u32) -> Result<Self, PackageError> {
        bounds.check()?;
        if interval == 0 {
            return Err(bad("the keyframe interval must be at least 1"));
        }
        Ok(Self {
            bounds,
            interval,
            next: 0,
            history: Vec::new(),
        })
    }

    /// The frame the next call to [`Self::encode_next`] encodes.
    #[must_use]
    pub const fn next_frame(&self) -> u32 {
        self.next
    }

    /// Encodes the next frame's welded positions (the same count every
    /// frame), failing on a non-finite point or one outside the box.
    pub fn encode_next(&mut self, points: &[Vec3]) -> Result<Vec<u8>, PackageError> {
        let q = quantise_all(points, &self.bounds)?;
        if self.next.is_multiple_of(self.interval) {
            self.history.clear();
        }
        let n = self.history.len();
        let refs = References {
            previous: n.checked_sub(1).map(|i| self.history[i].as_slice()),
            before_previous: n.checked_sub(2).map(|i| self.history[i].as_slice()),
        };
        let bytes = encode_predicted(&q, &refs)?;
        if n == 2 {
            self.history.remove(0);
        }
        self.history.push(q);
        self.next += 1;
        Ok(bytes)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn zigzag_orders_small_residuals_first() {
        let r = |v: i16| v as u16;
        assert_eq!([0, -1, 1, -2, 2].map(|v| zigzag(r(v))), [0, 1, 2, 3, 4]);
        assert_eq!(zigzag(r(i16::MIN)), u16::MAX);
        for v in 0..=u16::MAX {
            assert_eq!(unzigzag(zigzag(v)), v);
        }
    }

    #[test]
    fn layout_and_predictor_byte() {
        let q = [[1, 2, 3], [1, 2, 5]];
        let b = encode_predicted_with(&q, &References::default(), Predictor::Spatial).expect("ok");
        assert_eq!(&b[..4], &[0, 0, 0, 0]);
        let planes = decompress_to_vec_with_limit(&b[4..], 12).expect("inflates");
        // x: 1 then 0 (no change); y: 2, 0; z: 3, then +2 → zigzag 4.
        assert_eq!(planes, [2, 0, 0, 0, 4, 0, 0, 0, 6, 4, 0, 0]);
        assert_eq!(chunk_predictor(&b).expect("header"), Predictor::Spatial);
    }

    #[test]
    fn steady_motion_picks_linear_and_shrinks() {
        let frame = |t: u16| -> Vec<Quantised> {
            (0..2000u16)
                .map(|i| {
                    [
                        i.wrapping_mul(31).wrapping_add(7 * t),
                        i ^ 0x5A5A,
                        60_000 - 3 * t,
                    ]
                })
                .collect()
        };
        let (f0, f1, f2) = (frame(0), frame(1), frame(2));
        let refs = References {
            previous: Some(&f1),
            before_previous: Some(&f0),
        };
        let b = encode_predicted(&f2, &refs).expect("encodes");
        assert_eq!(chunk_predictor(&b).expect("header"), Predictor::Linear);
        assert!(
            b.len() < 200,
            "{} bytes for 2000 vertices in steady motion",
            b.len()
        );
        assert_eq!(decode_predicted(&b, 2000, &refs).expect("decodes"), f2);
    }

    #[test]
    fn refuses_what_it_cannot_decode() {
        let q = [[5, 6, 7]; 4];
        let prev = [[5, 6, 8]; 4];
        let one = References {
            previous: Some(&prev),
            before_previous: None,
        };
        let b = encode_predicted_with(&q, &one, Predictor::Previous).expect("encodes");
        // Without the previous frame, or with one of another size.
        assert!(decode_predicted(&b, 4, &References::default()).is_err());
        let short = [[0u16; 3]; 3];
        let wrong = References {
            previous: Some(&short),
            before_previous: None,
        };
        assert!(decode_predicted(&b, 4, &wrong).is_err());
        assert!(encode_predicted_with(&q, &one, Predictor::Linear).is_err());
        // Header and stream damage.
        assert!(decode_predicted(&b[..3], 4, &one).is_err());
        let mut reserved = b.clone();
        reserved[2] = 1;
        assert!(decode_predicted(&reserved, 4, &one).is_err());
        let mut predictor = b.clone();
        predictor[0] = 3;
        assert!(decode_predicted(&predictor, 4, &one).is_err());
        assert!(
            decode_predicted(&b, 5, &one).is_err(),
            "fewer bytes than the count needs"
        );
        assert!(decode_predicted(&b, 3, &References::default()).is_err());
        assert!(decode_predicted(&b[..b.len() - 2], 4, &one).is_err());
    }

    fn arb_frame(n: usize) -> impl Strategy<Value = Vec<Quantised>> {
        proptest::collection::vec(any::<[u16; 3]>(), n)
    }

    proptest! {
        #[test]
        fn every_predictor_round_trips_exactly(
            (f0, f1, f2) in (1usize..300).prop_flat_map(|n| (arb_frame(n), arb_frame(n), arb_frame(n)))
        ) {
            let refs = References { previous: Some(&f1), before_previous: Some(&f0) };
            for p in [Predictor::Spatial, Predictor::Previous, Predictor::Linear] {
                let b = encode_predicted_with(&f2, &refs, p).expect("encodes");
                prop_assert_eq!(decode_predicted(&b, f2.len() as u32, &refs).expect("decodes"), f2.clone());
            }
            let best = encode_predicted(&f2, &refs).expect("encodes");
            prop_assert_eq!(decode_predicted(&best, f2.len() as u32, &refs).expect("decodes"), f2.clone());
        }
    }
}
