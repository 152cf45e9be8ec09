//! The detail map's mip chain (the paper's §5: "the detail map must be
//! mipmapped if reasonable renders are to be achieved").
//!
//! Each level halves the size (`max(1, n / 2)`, the GPU's convention, so the
//! chain uploads as is) with a coverage-weighted box: a texel averages the
//! covered texels of its footprint only, so texels off the surface do not
//! pull the detail towards zero at chart edges, and records the covered
//! share of the footprint. Detail is zero-mean, so zero is the neutral value
//! where nothing is covered. For an odd size the footprint of a texel is
//! `n / n'` source texels wide (2 < r < 3) and the texel it shares with its
//! neighbour counts by the part inside it.

use glam::Vec3;
use rayon::prelude::*;

use super::DetailError;

/// One level of the chain.
#[derive(Debug, Clone, PartialEq)]
pub struct MipLevel {
    /// Width in texels.
    pub width: u32,
    /// Height in texels.
    pub height: u32,
    /// Coverage-weighted mean detail per texel (zero where nothing is
    /// covered), row-major.
    pub texels: Vec<Vec3>,
    /// Share of the texel's footprint on the surface, in [0, 1].
    pub coverage: Vec<f32>,
}

/// The source texels of each texel of a level `to` wide under one `from`
/// wide, with the length of their overlap (at most three taps).
fn footprints(from: usize, to: usize) -> Vec<[(usize, f32); 3]> {
    let r = from as f64 / to as f64;
    (0..to)
        .map(|x| {
            let (lo, hi) = (x as f64 * r, (x + 1) as f64 * r);
            let mut taps = [(lo.floor() as usize, 0.0f32); 3];
            for (k, t) in taps.iter_mut().enumerate() {
                let s = lo.floor() as usize + k;
                let overlap = (hi.min((s + 1) as f64) - lo.max(s as f64)).max(0.0);
                if s < from && overlap > 0.0 {
                    *t = (s, overlap as f32);
                }
            }
            taps
        })
        .collect()
}

/// The next level down.
fn halve(l: &MipLevel) -> MipLevel {
    let (w, h) = (l.width as usize, l.height as usize);
    let (nw, nh) = ((w / 2).max(1), (h / 2).max(1));
    let (fx, fy) = (footprints(w, nw), footprints(h, nh));
    let mut texels = vec![Vec3::ZERO; nw * nh];
    let mut coverage = vec![0.0f32; nw * nh];
    texels
        .par_chunks_mut(nw)
        .zip(coverage.par_chunks_mut(nw))
        .zip(&fy)
        .for_each(|((trow, crow), ty)| {
            for ((t, c), tx) in trow.iter_mut().zip(crow.iter_mut()).zip(&fx) {
                let (mut sum, mut wc, mut area) = (Vec3::ZERO, 0.0f32, 0.0f32);
                for &(y, wy) in ty {
                    for &(x, wx) in tx {
                        let a = wx * wy;
                        let i = y * w + x;
                        area += a;
                        wc += a * l.coverage[i];
                        sum += l.texels[i] * (a * l.coverage[i]);
                    }
                }
                if wc > 0.0 {
                    *t = sum / wc;
                }
                if area > 0.0 {
                    *c = (wc / area).clamp(0.0, 1.0);
                }
            }
        });
    MipLevel {
        width: nw as u32,
        height: nh as u32,
        texels,
        coverage,
    }
}

/// The mip chain of a detail map, from the map itself (level 0: covered
/// where `labels` is non-zero, zero elsewhere) down to 1 × 1.
pub fn detail_mips(
    detail: &[Vec3],
    labels: &[u8],
    width: u32,
    height: u32,
) -> Result<Vec<MipLevel>, DetailError> {
    super::check_sizes(
        width,
        height,
        &[("detail map", detail.len()), ("label map", labels.len())],
    )?;
    if width == 0 || height == 0 {
        return Ok(Vec::new());
    }
    let coverage: Vec<f32> = labels.iter().map(|&l| f32::from(l != 0)).collect();
    let texels = detail
        .iter()
        .zip(&coverage)
        .map(|(&d, &c)| if c > 0.0 { d } else { Vec3::ZERO })
        .collect();
    let mut levels = vec![MipLevel {
        width,
        height,
        texels,
        coverage,
    }];
    while let Some(last) = levels.last()
        && (last.width > 1 || last.height > 1)
    {
        let next = halve(last);
        levels.push(next);
    }
    Ok(levels)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn footprints_of_even_and_odd_sizes() {
        assert_eq!(
            footprints(4, 2),
            vec![
                [(0, 1.0), (1, 1.0), (0, 0.0)],
                [(2, 1.0), (3, 1.0), (2, 0.0)]
            ]
        );
        // 5 → 2: the middle texel is shared half and half.
        assert_eq!(
            footprints(5, 2),
            vec![
                [(0, 1.0), (1, 1.0), (2, 0.5)],
                [(2, 0.5), (3, 1.0), (4, 1.0)]
            ]
        );
        assert_eq!(footprints(1, 1), vec![[(0, 1.0), (0, 0.0), (0, 0.0)]]);
    }

    #[test]
    fn chain_sizes_follow_the_gpu_convention() {
        let (w, h) = (13u32, 6u32);
        let n = (w * h) as usize;
        let mips = detail_mips(&vec![Vec3::ONE; n], &vec![1; n], w, h).expect("mips");
        let sizes: Vec<(u32, u32)> = mips.iter().map(|m| (m.width, m.height)).collect();
        assert_eq!(sizes, vec![(13, 6), (6, 3), (3, 1), (1, 1)]);
    }

    #[test]
    fn holes_do_not_darken_a_constant() {
        // A constant over a coverage with holes: every level stays that
        // constant wherever anything is covered (36 → 18 → 9 → 4 and
        // 22 → 11 → 5 → 2: odd sizes on the way).
        let (w, h) = (36u32, 22u32);
        let c = Vec3::new(0.25, -0.5, 1.0);
        let labels: Vec<u8> = (0..w * h)
            .map(|i| u8::from((i % 3 != 0) && (i / w) % 4 != 1))
            .collect();
        let mips = detail_mips(&vec![c; labels.len()], &labels, w, h).expect("mips");
        for m in &mips {
            for (t, &cov) in m.texels.iter().zip(&m.coverage) {
                if cov > 0.0 {
                    assert!((*t - c).abs().max_element() < 1e-5, "{t} at {}²", m.width);
                } else {
                    assert_eq!(*t, Vec3::ZERO);
                }
            }
        }
        // Level 1 texel (0, 0) covers source rows 0–1, columns 0–1: row 1
        // is a hole row, row 0 has columns 1 (covered) and 0 (i % 3 == 0).
        assert!((mips[1].coverage[0] - 0.25).abs() < 1e-6);
        let top = mips.last().expect("1×1");
        let share = labels.iter().filter(|&&l| l != 0).count() as f32 / labels.len() as f32;
        assert!(
            (top.coverage[0] - share).abs() < 1e-4,
            "{} vs {share}",
            top.coverage[0]
        );
    }

    #[test]
    fn uncovered_texels_are_ignored_and_sizes_checked() {
        let d = vec![Vec3::ONE, Vec3::splat(100.0), Vec3::ONE, Vec3::ONE];
        let mips = detail_mips(&d, &[1, 0, 1, 1], 2, 2).expect("mips");
        assert_eq!(mips[0].texels[1], Vec3::ZERO);
        assert!((mips[1].texels[0] - Vec3::ONE).abs().max_element() < 1e-6);
        assert!((mips[1].coverage[0] - 0.75).abs() < 1e-6);
        assert!(matches!(
            detail_mips(&d, &[1, 1], 2, 2),
            Err(DetailError::Size {
                what: "label map",
                ..
            })
        ));
        assert!(detail_mips(&[], &[], 0, 5).expect("empty").is_empty());
    }

    proptest! {
        #[test]
        fn mean_is_kept_and_output_bounded(
            w in 1u32..20, h in 1u32..20, seed in any::<u64>()
        ) {
            let mut rng = crate::rng::Rng::new(seed);
            let n = (w * h) as usize;
            let d: Vec<Vec3> = (0..n)
                .map(|_| Vec3::new(rng.range_f32(-1.0, 1.0), rng.range_f32(-1.0, 1.0), 0.0))
                .collect();
            let labels: Vec<u8> = (0..n).map(|_| u8::from(rng.next_f32() < 0.7)).collect();
            let mips = detail_mips(&d, &labels, w, h).expect("mips");
            // The area-weighted sum of coverage × detail is the same at every level.
            let total = |m: &MipLevel| -> (Vec3, f32) {
                let a = (w * h) as f32 / (m.width * m.height) as f32;
                m.texels.iter().zip(&m.coverage).fold((Vec3::ZERO, 0.0), |(s, c), (&t, &cv)| {
                    (s + t * cv * a, c + cv * a)
                })
            };
            let (s0, c0) = total(&mips[0]);
            for m in &mips {
                let (s, c) = total(m);
                prop_assert!((s - s0).abs().max_element() < 1e-3 * n as f32, "{s} vs {s0}");
                prop_assert!((c - c0).abs() < 1e-3 * n as f32);
                for (t, &cv) in m.texels.iter().zip(&m.coverage) {
                    prop_assert!(t.is_finite() && t.abs().max_element() <= 1.0 + 1e-5);
                    prop_assert!((0.0..=1.0).contains(&cv));
                }
            }
        }
    }
}
