//! f32 to IEEE 754 half precision, for the textures stored as `*16Float`.
//! (A conversion of a few lines; the `half` crate would bring its own
//! feature set into the graphics dependencies' build.)

/// Largest finite half, 65504.
pub const MAX: f32 = 65504.0;

/// The bits of the half nearest `x` (ties to even). Magnitudes beyond
/// [`MAX`], infinities and NaN saturate at ±[`MAX`]: the shader must never
/// see a non-finite value.
#[must_use]
pub fn f16_bits(x: f32) -> u16 {
    let b = x.to_bits();
    let sign = ((b >> 16) & 0x8000) as u16;
    let a = b & 0x7fff_ffff;
    // Anything above MAX, up to NaN, saturates.
    if a > MAX.to_bits() {
        return sign | 0x7bff;
    }
    let e = (a >> 23) as i32 - 127;
    let m = a & 0x7f_ffff;
    if e >= -14 {
        let h = (((e + 15) as u32) << 10) | (m >> 13);
        let r = m & 0x1fff;
        // A carry out of the mantissa moves into the exponent, as it should.
        let h = if r > 0x1000 || (r == 0x1000 && h & 1 == 1) {
            h + 1
        } else {
            h
        };
        return sign | h as u16;
    }
    // Subnormal half: units of 2^-24. x = (m | 2^23) · 2^(e-23), so the
    // count of units is (m | 2^23) >> -(e+1).
    let s = -(e + 1) as u32;
    if s > 24 {
        return sign;
    }
    let full = m | 0x80_0000;
    let q = full >> s;
    let r = full & ((1 << s) - 1);
    let halfway = 1 << (s - 1);
    let q = if r > halfway || (r == halfway && q & 1 == 1) {
        q + 1
    } else {
        q
    };
    sign | q as u16
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The value of a finite half.
    fn decode(h: u16) -> f32 {
        let sign = if h & 0x8000 != 0 { -1.0 } else { 1.0 };
        let exp = i32::from((h >> 10) & 0x1f);
        let man = f32::from(h & 0x3ff);
        let mag = if exp == 0 {
            man * 2f32.powi(-24)
        } else {
            (1024.0 + man) * 2f32.powi(exp - 25)
        };
        sign * mag
    }

    #[test]
    fn every_finite_half_round_trips() {
        for h in 0..=u16::MAX {
            if (h >> 10) & 0x1f == 0x1f {
                continue;
            }
            assert_eq!(f16_bits(decode(h)), h, "{h:#06x} = {}", decode(h));
        }
    }

    #[test]
    fn rounds_to_nearest_with_ties_to_even() {
        // Every pair of neighbouring positive halves, 0 up to MAX.
        for lo in 0..0x7bffu16 {
            let hi = lo + 1;
            let (a, b) = (decode(lo), decode(hi));
            // Midpoints need one bit more than a half: exact in f32.
            let mid = (a + b) / 2.0;
            let even = if lo & 1 == 0 { lo } else { hi };
            assert_eq!(f16_bits(mid), even, "tie between {a} and {b}");
            assert_eq!(f16_bits(mid.next_down()), lo, "just below {mid}");
            assert_eq!(f16_bits(mid.next_up()), hi, "just above {mid}");
            assert_eq!(f16_bits(-mid.next_up()), 0x8000 | hi, "negative");
        }
    }

    #[test]
    fn out_of_range_saturates() {
        assert_eq!(f16_bits(MAX), 0x7bff);
        assert_eq!(f16_bits(1e9), 0x7bff);
        assert_eq!(f16_bits(f32::INFINITY), 0x7bff);
        assert_eq!(f16_bits(f32::NEG_INFINITY), 0xfbff);
        assert_eq!(f16_bits(f32::NAN), 0x7bff);
        assert_eq!(f16_bits(1e-9), 0);
        assert_eq!(f16_bits(-0.0), 0x8000);
    }
}
