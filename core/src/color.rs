//! sRGB transfer functions, exact and table-driven.
//!
//! Images on disk are 8-bit sRGB; all filtering and blending happens on
//! linear values. The tables make the per-texel conversions cheap enough for
//! the layer builder and the reference renderer.

use std::sync::OnceLock;

/// Exact sRGB decode of one channel in [0, 1].
#[must_use]
pub fn srgb_to_linear(c: f32) -> f32 {
    if c <= 0.040_45 {
        c / 12.92
    } else {
        ((c + 0.055) / 1.055).powf(2.4)
    }
}

/// Exact sRGB encode of one linear channel; clamps to [0, 1].
#[must_use]
pub fn linear_to_srgb(c: f32) -> f32 {
    let c = if c.is_nan() { 0.0 } else { c.clamp(0.0, 1.0) };
    if c <= 0.003_130_8 {
        c * 12.92
    } else {
        1.055 * c.powf(1.0 / 2.4) - 0.055
    }
}

/// Linear value of each 8-bit sRGB code.
#[must_use]
pub fn decode_table() -> &'static [f32; 256] {
    static TABLE: OnceLock<[f32; 256]> = OnceLock::new();
    TABLE.get_or_init(|| {
        let mut t = [0.0; 256];
        for (i, v) in t.iter_mut().enumerate() {
            *v = srgb_to_linear(i as f32 / 255.0);
        }
        t
    })
}

/// Number of entries of the encode table: linear [0, 1] in 1/65535 steps.
const ENCODE_STEPS: usize = 1 << 16;

fn encode_table() -> &'static [u8] {
    static TABLE: OnceLock<Vec<u8>> = OnceLock::new();
    TABLE.get_or_init(|| {
        (0..ENCODE_STEPS)
            .map(|i| {
                let lin = i as f32 / (ENCODE_STEPS - 1) as f32;
                (linear_to_srgb(lin) * 255.0 + 0.5) as u8
            })
            .collect()
    })
}

/// Decode an 8-bit sRGB code to linear.
#[inline]
#[must_use]
pub fn decode_u8(c: u8) -> f32 {
    decode_table()[c as usize]
}

/// Encode a linear value to 8-bit sRGB with rounding (table lookup; within
/// one code of the exact encode for every input).
#[inline]
#[must_use]
pub fn encode_u8(c: f32) -> u8 {
    let c = if c.is_nan() { 0.0 } else { c.clamp(0.0, 1.0) };
    encode_table()[(c * (ENCODE_STEPS - 1) as f32 + 0.5) as usize]
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn round_trips_every_code() {
        for c in 0..=255u8 {
            assert_eq!(encode_u8(decode_u8(c)), c, "code {c}");
        }
    }

    #[test]
    fn known_values() {
        assert!((srgb_to_linear(0.5) - 0.214_041).abs() < 1e-5);
        assert!((linear_to_srgb(0.214_041) - 0.5).abs() < 1e-5);
        assert_eq!(encode_u8(f32::NAN), 0);
        assert_eq!(encode_u8(7.0), 255);
        assert_eq!(encode_u8(-1.0), 0);
    }

    proptest! {
        #[test]
        fn table_encode_matches_exact(x in 0.0f32..1.0) {
            let exact = (linear_to_srgb(x) * 255.0).round() as i32;
            prop_assert!((i32::from(encode_u8(x)) - exact).abs() <= 1);
        }
    }
}
