//! The camera map of a layer, two ways.
//!
//! A layer is RGBA8: sRGB colour, and in alpha the camera map: `0` = no
//! camera at this texel, `i + 1` = capture camera `i`, so values run
//! `0..=cameras`.
//!
//! - **Lossless map** (what export ships): the colour goes into an RGB
//!   format (alpha opaque) and the map into a separate chunk,
//!   [`fvv_package::codec::camera_map`], deflated. No texel can name the
//!   wrong camera, and the colour format spends no bits on alpha.
//! - **Spaced alpha** (measured beside it): index `i` is stored as the
//!   alpha level `round(i · 255 / cameras)` and read back as the nearest
//!   index, `round(a · cameras / 255)`, so the alpha may be off by up to
//!   half a level spacing (`127 / cameras`) before an index changes.
//!   Block compression still changes some: at region edges a block
//!   interpolates between two indices' levels.
//!   [`wrong_camera_rate`] counts the texels that come back wrong.

use crate::error::ExportError;

/// Texels a renderer of the layers can read: those within `radius` texels
/// (8-connected) of a covered texel (`covered[i]`: texel `i`'s centre lies
/// in a triangle). Eq. 1 and the best-camera fallback read the four
/// bilinear taps around a point inside a triangle, so a radius of 1 holds
/// every tap of a covered region; 2 also those of slivers that cover no
/// texel centre. The gutter beyond (filled for filtering and mips in the
/// studio) is never read by the base-level player.
#[must_use]
pub fn readable_texels(covered: &[bool], size: u32, radius: u32) -> Vec<bool> {
    let (n, r) = (size as usize, radius as usize);
    // Separable dilation: rows, then columns.
    let mut rows = vec![false; covered.len()];
    for y in 0..n {
        let row = &covered[y * n..(y + 1) * n];
        for x in 0..n {
            rows[y * n + x] = row[x.saturating_sub(r)..(x + r + 1).min(n)]
                .iter()
                .any(|&c| c);
        }
    }
    let mut out = vec![false; covered.len()];
    for y in 0..n {
        for x in 0..n {
            out[y * n + x] = (y.saturating_sub(r)..(y + r + 1).min(n)).any(|yy| rows[yy * n + x]);
        }
    }
    out
}

/// Gives the colour of texels no renderer reads (camera map 0: no camera,
/// a gutter or a texel this layer has no camera for; Eq. 1 and the
/// best-camera fallback read colour only where the map names a camera) a
/// value that costs the encoder nothing: per `block` (the format's texel
/// block), the mean colour of the block's read texels, or black where the
/// block has none. The encoder then spends its bits on what is read, and a
/// block of unread texels is one constant block, which supercompression
/// shrinks to a few bytes. `color` is RGBA8, `width × height`, as is the
/// map (one byte per texel). Read texels are untouched.
pub fn fill_unread(
    color: &mut [u8],
    camera_map: &[u8],
    width: u32,
    height: u32,
    block: (u32, u32),
) -> Result<(), ExportError> {
    let (w, h) = (width as usize, height as usize);
    crate::error::check_len("layer colour", color.len(), (w * h * 4) as u64)?;
    crate::error::check_len("camera map", camera_map.len(), (w * h) as u64)?;
    let (bw, bh) = (block.0.max(1) as usize, block.1.max(1) as usize);
    for by in (0..h).step_by(bh) {
        for bx in (0..w).step_by(bw) {
            let (ys, xs) = (by..(by + bh).min(h), bx..(bx + bw).min(w));
            let mut sum = [0u32; 3];
            let mut n = 0u32;
            for y in ys.clone() {
                for x in xs.clone() {
                    let i = y * w + x;
                    if camera_map[i] != 0 {
                        for (acc, &c) in sum.iter_mut().zip(&color[i * 4..i * 4 + 3]) {
                            *acc += u32::from(c);
                        }
                        n += 1;
                    }
                }
            }
            let fill = if n == 0 {
                [0, 0, 0]
            } else {
                sum.map(|v| ((v + n / 2) / n) as u8)
            };
            for y in ys.clone() {
                for x in xs.clone() {
                    let i = y * w + x;
                    if camera_map[i] == 0 {
                        color[i * 4..i * 4 + 3].copy_from_slice(&fill);
                    }
                }
            }
        }
    }
    Ok(())
}

/// The alpha level that stores camera index `index` (`0..=cameras`):
/// `round(index · 255 / cameras)`. With no cameras everything is 0.
#[must_use]
pub fn alpha_level(index: u8, cameras: u8) -> u8 {
    if cameras == 0 {
        return 0;
    }
    let i = u32::from(index.min(cameras));
    let n = u32::from(cameras);
    ((i * 255 + n / 2) / n) as u8
}

/// The camera index nearest to alpha level `alpha`:
/// `round(alpha · cameras / 255)`.
#[must_use]
pub fn index_from_alpha(alpha: u8, cameras: u8) -> u8 {
    let n = u32::from(cameras);
    ((u32::from(alpha) * n + 127) / 255) as u8
}

/// A layer split for the lossless design: the colour with alpha 255, and
/// the camera map (one byte per texel).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SplitLayer {
    /// RGBA8, alpha 255.
    pub color: Vec<u8>,
    /// Camera index per texel, `0..=cameras`.
    pub camera_map: Vec<u8>,
}

/// Splits an RGBA8 layer into opaque colour and its camera map, checking
/// every index against `cameras`.
pub fn split_layer(rgba: &[u8], cameras: u8) -> Result<SplitLayer, ExportError> {
    let mut color = rgba.to_vec();
    let mut camera_map = Vec::with_capacity(rgba.len() / 4);
    for (texel, p) in color.chunks_exact_mut(4).enumerate() {
        if p[3] > cameras {
            return Err(ExportError::CameraIndex {
                texel,
                index: p[3],
                cameras,
            });
        }
        camera_map.push(p[3]);
        p[3] = 255;
    }
    Ok(SplitLayer { color, camera_map })
}

/// The layer with its camera map rewritten as spaced alpha levels.
pub fn spaced_alpha_layer(rgba: &[u8], cameras: u8) -> Result<Vec<u8>, ExportError> {
    let mut out = rgba.to_vec();
    for (texel, p) in out.chunks_exact_mut(4).enumerate() {
        if p[3] > cameras {
            return Err(ExportError::CameraIndex {
                texel,
                index: p[3],
                cameras,
            });
        }
        p[3] = alpha_level(p[3], cameras);
    }
    Ok(out)
}

/// Texels of `mask` (all when `None`) whose decoded alpha reads back as
/// another camera than `camera_map` names, and the texels counted.
#[must_use]
pub fn wrong_camera_rate(
    camera_map: &[u8],
    decoded_rgba: &[u8],
    cameras: u8,
    mask: Option<&[bool]>,
) -> (u64, u64) {
    let mut wrong = 0;
    let mut total = 0;
    for (i, (&want, p)) in camera_map
        .iter()
        .zip(decoded_rgba.chunks_exact(4))
        .enumerate()
    {
        if mask.is_some_and(|m| !m.get(i).copied().unwrap_or(false)) {
            continue;
        }
        total += 1;
        if index_from_alpha(p[3], cameras) != want {
            wrong += 1;
        }
    }
    (wrong, total)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn levels_round_trip_and_tolerate_half_a_spacing() {
        for cameras in [1u8, 2, 7, 8, 16, 100, 255] {
            for i in 0..=cameras {
                let a = alpha_level(i, cameras);
                assert_eq!(index_from_alpha(a, cameras), i, "{i} of {cameras}");
            }
        }
        // 8 cameras: levels 32 apart; ±15 still reads back.
        assert_eq!(alpha_level(3, 8), 96);
        assert_eq!(index_from_alpha(96 + 15, 8), 3);
        assert_eq!(index_from_alpha(96 - 15, 8), 3);
        assert_eq!(index_from_alpha(96 + 17, 8), 4);
        assert_eq!(alpha_level(8, 8), 255);
        assert_eq!(alpha_level(0, 8), 0);
    }

    #[test]
    fn split_and_spaced_layers() {
        let layer = [10, 20, 30, 0, 40, 50, 60, 8, 1, 2, 3, 3];
        let split = split_layer(&layer, 8).expect("split");
        assert_eq!(split.camera_map, vec![0, 8, 3]);
        assert_eq!(
            split.color,
            vec![10, 20, 30, 255, 40, 50, 60, 255, 1, 2, 3, 255]
        );
        let spaced = spaced_alpha_layer(&layer, 8).expect("spaced");
        assert_eq!([spaced[3], spaced[7], spaced[11]], [0, 255, 96]);
        assert!(split_layer(&layer, 7).is_err());
        assert!(spaced_alpha_layer(&layer, 2).is_err());
        let (wrong, total) = wrong_camera_rate(&split.camera_map, &spaced, 8, None);
        assert_eq!((wrong, total), (0, 3));
        let mut damaged = spaced.clone();
        damaged[11] = 96 + 20;
        assert_eq!(
            wrong_camera_rate(&split.camera_map, &damaged, 8, None),
            (1, 3)
        );
        assert_eq!(
            wrong_camera_rate(&split.camera_map, &damaged, 8, Some(&[true, true, false])),
            (0, 2)
        );
    }

    #[test]
    fn unread_texels_take_their_blocks_mean() {
        // 4×2 texels in 2×2 blocks: the left block has two read texels,
        // the right one none.
        let map = [1, 0, 0, 0, 0, 2, 0, 0];
        let mut color: Vec<u8> = (0..8u8)
            .flat_map(|i| [10 * i + 1, 10 * i + 2, 10 * i + 3, 255])
            .collect();
        let before = color.clone();
        fill_unread(&mut color, &map, 4, 2, (2, 2)).expect("fill");
        let px = |i: usize| [color[i * 4], color[i * 4 + 1], color[i * 4 + 2]];
        // Read texels keep their colour.
        assert_eq!(color[0..4], before[0..4]);
        assert_eq!(color[20..24], before[20..24]);
        // Unread texels of the left block: mean of texels 0 and 5.
        // Texels 0 and 5 hold (1, 2, 3) and (51, 52, 53); the mean rounds.
        let mean = [26, 27, 28];
        assert_eq!(px(1), mean);
        assert_eq!(px(4), mean);
        // The right block is black.
        for i in [2, 3, 6, 7] {
            assert_eq!(px(i), [0, 0, 0]);
        }
        // Alpha is left alone.
        assert!(color.chunks_exact(4).all(|p| p[3] == 255));
        assert!(fill_unread(&mut color, &map[..7], 4, 2, (2, 2)).is_err());
    }

    #[test]
    fn readable_texels_dilate_coverage_by_the_radius() {
        // One covered texel in the middle of 7×7.
        let mut covered = vec![false; 49];
        covered[3 * 7 + 3] = true;
        let r1 = readable_texels(&covered, 7, 1);
        let r2 = readable_texels(&covered, 7, 2);
        for y in 0..7i32 {
            for x in 0..7i32 {
                let d = (x - 3).abs().max((y - 3).abs());
                assert_eq!(r1[(y * 7 + x) as usize], d <= 1, "({x}, {y})");
                assert_eq!(r2[(y * 7 + x) as usize], d <= 2, "({x}, {y})");
            }
        }
        assert_eq!(readable_texels(&covered, 7, 0), covered);
    }
}
