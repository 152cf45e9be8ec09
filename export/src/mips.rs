//! Mip chains for RGBA8 textures: a 2x2 box filter per level, in linear
//! light for sRGB textures, optionally weighted by coverage.
//!
//! Each level halves each side (rounded down, at least 1, as KTX2 and the
//! GPU expect); a destination texel averages the 2x2 source texels under it
//! (for an odd side the last source row or column is left out, as a 2x2
//! box does). Colour is averaged in linear light when `srgb` is set (sRGB
//! decoded, averaged, re-encoded and rounded); alpha is always averaged as
//! it is. With weights (e.g. 1 on chart texels, 0 in the gutter) a
//! destination texel averages only the weighted source texels, so gutter
//! colour does not bleed into the charts; where all four weigh 0 it takes
//! the plain mean. Each level's weight is the mean of the four below, so
//! coverage carries down the chain.

use crate::error::{ExportError, check_len, check_size};

/// sRGB-encoded byte to linear light, exact to f32.
fn srgb_to_linear_table() -> [f32; 256] {
    let mut t = [0.0f32; 256];
    for (i, v) in t.iter_mut().enumerate() {
        let c = i as f32 / 255.0;
        *v = if c <= 0.04045 {
            c / 12.92
        } else {
            ((c + 0.055) / 1.055).powf(2.4)
        };
    }
    t
}

/// Linear light in `[0, 1]` to the nearest sRGB-encoded byte.
fn linear_to_srgb(v: f32) -> u8 {
    let v = v.clamp(0.0, 1.0);
    let c = if v <= 0.003_130_8 {
        v * 12.92
    } else {
        1.055 * v.powf(1.0 / 2.4) - 0.055
    };
    (c * 255.0 + 0.5) as u8
}

/// One mip level: its size and RGBA8 texels.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct MipLevel {
    /// Width in texels.
    pub width: u32,
    /// Height in texels.
    pub height: u32,
    /// `width × height × 4` bytes, RGBA.
    pub rgba: Vec<u8>,
}

/// The full chain of `rgba` (`width × height` texels), base level first,
/// down to 1x1. `weights`, when given, holds one non-negative weight per
/// base texel. `srgb` says the colour channels are sRGB-encoded.
pub fn mip_chain(
    rgba: &[u8],
    width: u32,
    height: u32,
    srgb: bool,
    weights: Option<&[f32]>,
) -> Result<Vec<MipLevel>, ExportError> {
    check_size(width, height)?;
    let n = width as usize * height as usize;
    check_len("RGBA texels", rgba.len(), n as u64 * 4)?;
    if let Some(w) = weights {
        check_len("weights", w.len(), n as u64)?;
    }
    let to_lin = srgb_to_linear_table();
    let decode = |c: u8| {
        if srgb {
            to_lin[c as usize]
        } else {
            f32::from(c) / 255.0
        }
    };
    let encode = |v: f32| {
        if srgb {
            linear_to_srgb(v)
        } else {
            (v.clamp(0.0, 1.0) * 255.0 + 0.5) as u8
        }
    };
    let mut chain = vec![MipLevel {
        width,
        height,
        rgba: rgba.to_vec(),
    }];
    let mut weight: Vec<f32> = weights.map_or_else(|| vec![1.0; n], <[f32]>::to_vec);
    let (mut w, mut h) = (width, height);
    while w > 1 || h > 1 {
        let (nw, nh) = ((w / 2).max(1), (h / 2).max(1));
        let src = &chain[chain.len() - 1].rgba;
        let mut dst = vec![0u8; nw as usize * nh as usize * 4];
        let mut dst_weight = vec![0f32; nw as usize * nh as usize];
        for y in 0..nh {
            for x in 0..nw {
                let taps = [(0, 0), (1, 0), (0, 1), (1, 1)].map(|(dx, dy)| {
                    let (sx, sy) = ((2 * x + dx).min(w - 1), (2 * y + dy).min(h - 1));
                    let i = sy as usize * w as usize + sx as usize;
                    (i, weight[i].max(0.0))
                });
                let total: f32 = taps.iter().map(|t| t.1).sum();
                let uniform = total <= 0.0;
                let norm = if uniform { 4.0 } else { total };
                let mut acc = [0f32; 4];
                for &(i, wt) in &taps {
                    let wt = if uniform { 1.0 } else { wt };
                    for (c, a) in acc.iter_mut().enumerate() {
                        let byte = src[i * 4 + c];
                        *a += wt
                            * if c < 3 {
                                decode(byte)
                            } else {
                                f32::from(byte) / 255.0
                            };
                    }
                }
                let o = (y as usize * nw as usize + x as usize) * 4;
                for c in 0..3 {
                    dst[o + c] = encode(acc[c] / norm);
                }
                dst[o + 3] = ((acc[3] / norm).clamp(0.0, 1.0) * 255.0 + 0.5) as u8;
                dst_weight[y as usize * nw as usize + x as usize] = total / 4.0;
            }
        }
        chain.push(MipLevel {
            width: nw,
            height: nh,
            rgba: dst,
        });
        weight = dst_weight;
        (w, h) = (nw, nh);
    }
    Ok(chain)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn chain_sizes_follow_ktx2() {
        let chain = mip_chain(&[0u8; 5 * 3 * 4], 5, 3, true, None).expect("chain");
        let sizes: Vec<(u32, u32)> = chain.iter().map(|l| (l.width, l.height)).collect();
        assert_eq!(sizes, vec![(5, 3), (2, 1), (1, 1)]);
        for l in &chain {
            assert_eq!(l.rgba.len(), (l.width * l.height * 4) as usize);
        }
    }

    #[test]
    fn srgb_average_is_in_linear_light() {
        // Black and white average to linear 0.5, sRGB 188, not 128.
        let rgba = [
            0, 0, 0, 255, 255, 255, 255, 255, 0, 0, 0, 255, 255, 255, 255, 255,
        ];
        let chain = mip_chain(&rgba, 2, 2, true, None).expect("chain");
        assert_eq!(chain[1].rgba, vec![188, 188, 188, 255]);
        let chain = mip_chain(&rgba, 2, 2, false, None).expect("chain");
        assert_eq!(chain[1].rgba, vec![128, 128, 128, 255]);
    }

    #[test]
    fn weights_keep_the_gutter_out() {
        // One red chart texel, three blue gutter texels.
        let rgba = [
            255, 0, 0, 255, 0, 0, 255, 255, 0, 0, 255, 255, 0, 0, 255, 255,
        ];
        let chain = mip_chain(&rgba, 2, 2, true, Some(&[1.0, 0.0, 0.0, 0.0])).expect("chain");
        assert_eq!(chain[1].rgba, vec![255, 0, 0, 255]);
        // All weights 0: the plain mean.
        let chain = mip_chain(&rgba, 2, 2, false, Some(&[0.0; 4])).expect("chain");
        assert_eq!(chain[1].rgba, vec![64, 0, 191, 255]);
    }

    #[test]
    fn bad_sizes_are_errors() {
        assert!(mip_chain(&[0u8; 15], 2, 2, true, None).is_err());
        assert!(mip_chain(&[], 0, 2, true, None).is_err());
        assert!(mip_chain(&[0u8; 16], 2, 2, true, Some(&[1.0; 3])).is_err());
    }
}
