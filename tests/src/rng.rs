//! The one seeded generator behind every bench input.
//!
//! A stand-in for `fvv_core::rng::Rng` (xorshift64*, same constants), which
//! is not in this branch yet. Every input builder in this crate draws
//! through [`rng`] only, so switching to the core generator is a change to
//! this function's body: `let mut r = Rng::new(seed); move || r.next_f32()`.
//! (Inputs will then differ by seed scrambling, not in kind.)

/// A deterministic stream of `f32` in [0, 1) from `seed` (xorshift64*).
///
/// Any seed works: the state is scrambled and forced odd, so 0 does not
/// give the all-zero stream.
pub fn rng(seed: u64) -> impl FnMut() -> f32 {
    let mut s = seed.wrapping_mul(0x9e37_79b9_7f4a_7c15) | 1;
    move || {
        s ^= s >> 12;
        s ^= s << 25;
        s ^= s >> 27;
        // The top 24 bits: exactly representable, so the result is < 1.
        (s.wrapping_mul(0x2545_f491_4f6c_dd1d) >> 40) as f32 / (1u64 << 24) as f32
    }
}

/// An index below `n` (> 0) from a uniform draw in [0, 1).
#[must_use]
pub fn below(u: f32, n: usize) -> usize {
    ((u * n as f32) as usize).min(n.saturating_sub(1))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn streams_are_reproducible_in_range_and_differ_by_seed() {
        let a: Vec<f32> = std::iter::repeat_with(rng(3)).take(1000).collect();
        let b: Vec<f32> = std::iter::repeat_with(rng(3)).take(1000).collect();
        let c: Vec<f32> = std::iter::repeat_with(rng(4)).take(1000).collect();
        assert_eq!(a, b);
        assert_ne!(a, c);
        assert!(a.iter().all(|&x| (0.0..1.0).contains(&x)));
        let mean = a.iter().sum::<f32>() / a.len() as f32;
        assert!((mean - 0.5).abs() < 0.05, "mean {mean}");
        let mut z = rng(0);
        assert!((0..10).any(|_| z() != 0.0));
    }

    #[test]
    fn below_stays_below() {
        assert_eq!(below(0.0, 5), 0);
        assert_eq!(below(0.999_999_9, 5), 4);
        assert_eq!(below(0.5, 1), 0);
    }
}
