//! Quality of a decoded texture against its source.

/// Squared error summed over the RGB channels of the texels in `mask`
/// (all texels when `None`), and the number of channel samples summed.
/// `a` and `b` are RGBA8 of the same length; a shorter one ends the sum.
#[must_use]
pub fn rgb_squared_error(a: &[u8], b: &[u8], mask: Option<&[bool]>) -> (f64, u64) {
    let mut sum = 0f64;
    let mut n = 0u64;
    for (i, (pa, pb)) in a.chunks_exact(4).zip(b.chunks_exact(4)).enumerate() {
        if mask.is_some_and(|m| !m.get(i).copied().unwrap_or(false)) {
            continue;
        }
        for c in 0..3 {
            let d = f64::from(pa[c]) - f64::from(pb[c]);
            sum += d * d;
        }
        n += 3;
    }
    (sum, n)
}

/// PSNR in dB of a squared-error sum over `n` 8-bit samples (peak 255);
/// infinite for no error, NaN for no samples.
#[must_use]
pub fn psnr_from(sum: f64, n: u64) -> f64 {
    if n == 0 {
        return f64::NAN;
    }
    let mse = sum / n as f64;
    if mse == 0.0 {
        f64::INFINITY
    } else {
        10.0 * (255.0f64 * 255.0 / mse).log10()
    }
}

/// PSNR in dB of the RGB channels of `b` against `a` over `mask`, on the
/// stored (sRGB-encoded for sRGB textures) 8-bit values.
#[must_use]
pub fn psnr_rgb(a: &[u8], b: &[u8], mask: Option<&[bool]>) -> f64 {
    let (sum, n) = rgb_squared_error(a, b, mask);
    psnr_from(sum, n)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn psnr_of_known_errors() {
        let a = [10, 20, 30, 255, 0, 0, 0, 0];
        assert!(psnr_rgb(&a, &a, None).is_infinite());
        // Error 1 on every channel: MSE 1, 48.13 dB.
        let b = [11, 21, 31, 0, 1, 1, 1, 9];
        assert!((psnr_rgb(&a, &b, None) - 48.1308).abs() < 1e-3);
        // The mask leaves out texel 1 (and alpha never counts).
        let c = [10, 20, 30, 0, 200, 200, 200, 0];
        assert!(psnr_rgb(&a, &c, Some(&[true, false])).is_infinite());
        assert!(psnr_rgb(&a, &c, Some(&[false, false])).is_nan());
    }
}
