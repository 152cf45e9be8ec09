//! A small deterministic random-number generator for tests, benchmarks and
//! synthetic data: one seed gives the same sequence on every machine and
//! every run, with no dependency.
//!
//! [`Rng`] is xorshift64 with Marsaglia's (13, 7, 17) shift triple and the
//! xorshift64* output multiplier: 64 bits of state, a period of 2⁶⁴ − 1, and
//! statistics more than good enough for noise, random masks and random
//! problem instances. It is **not** for cryptography, and not for
//! simulations that need a high-quality stream: every output is a fixed
//! function of the few bits of state.
//!
//! Float outputs take the top 24 bits, so every value is an exact multiple
//! of 2⁻²⁴ and the same bits give the same `f32` everywhere.

/// The xorshift64* output multiplier (Vigna, "An experimental exploration of
/// Marsaglia's xorshift generators, scrambled", 2016).
const MUL: u64 = 0x2545_f491_4f6c_dd1d;
/// Stands in for a zero state, which xorshift would keep forever (2⁶⁴/φ).
const NONZERO: u64 = 0x9e37_79b9_7f4a_7c15;
/// 2²⁴: floats are built from the top 24 bits of an output.
const F32_STEPS: f32 = (1u64 << 24) as f32;

/// A seeded xorshift64* generator (see the module docs).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Rng {
    state: u64,
}

impl Rng {
    /// A generator for `seed`. The seed is mixed first (SplitMix64's
    /// finaliser), so nearby seeds such as 1, 2, 3 start unrelated streams
    /// and no seed gives the zero state.
    #[must_use]
    pub fn new(seed: u64) -> Rng {
        let mut z = seed.wrapping_add(NONZERO);
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        Rng::from_state(z ^ (z >> 31))
    }

    /// A generator whose raw state is `state`, without mixing: reproduces a
    /// sequence recorded from another xorshift64* with the same shifts that
    /// was started from that state. A zero state, which would stay zero,
    /// is replaced by a fixed non-zero one.
    #[must_use]
    pub fn from_state(state: u64) -> Rng {
        Rng {
            state: if state == 0 { NONZERO } else { state },
        }
    }

    /// The next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.state ^= self.state << 13;
        self.state ^= self.state >> 7;
        self.state ^= self.state << 17;
        self.state.wrapping_mul(MUL)
    }

    /// The top 24 bits of the next output.
    fn next_bits24(&mut self) -> u32 {
        (self.next_u64() >> 40) as u32
    }

    /// Uniform in [0, 1), in steps of 2⁻²⁴.
    pub fn next_f32(&mut self) -> f32 {
        self.next_bits24() as f32 / F32_STEPS
    }

    /// Uniform in (0, 1], in steps of 2⁻²⁴: never 0, so its logarithm is
    /// finite.
    pub fn uniform_open(&mut self) -> f32 {
        (self.next_bits24() as f32 + 1.0) / F32_STEPS
    }

    /// Standard normal (mean 0, standard deviation 1) by Box–Muller from two
    /// [`Rng::uniform_open`] draws; the second value of the pair is not kept.
    pub fn gauss(&mut self) -> f32 {
        let (u1, u2) = (self.uniform_open(), self.uniform_open());
        (-2.0 * u1.ln()).sqrt() * (std::f32::consts::TAU * u2).cos()
    }

    /// Uniform between `lo` and `hi`: `lo + (hi − lo) · u` with `u` from
    /// [`Rng::next_f32`], so `lo` is reached and `hi` only by rounding.
    pub fn range_f32(&mut self, lo: f32, hi: f32) -> f32 {
        lo + (hi - lo) * self.next_f32()
    }

    /// Uniform in `0..n` (multiply-shift: each value within 2⁻⁶⁴ of
    /// probability 1/n); 0 when `n` is 0.
    pub fn below(&mut self, n: usize) -> usize {
        ((u128::from(self.next_u64()) * n as u128) >> 64) as usize
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The generator `app/src/flowbench.rs` used before this module (its
    /// `Noise`), written out: `Rng::from_state` must reproduce it exactly.
    struct OldNoise(u64);

    impl OldNoise {
        fn uniform(&mut self) -> f32 {
            self.0 ^= self.0 << 13;
            self.0 ^= self.0 >> 7;
            self.0 ^= self.0 << 17;
            ((self.0.wrapping_mul(0x2545_f491_4f6c_dd1d) >> 40) as f32 + 1.0) / (1u64 << 24) as f32
        }

        fn gauss(&mut self) -> f32 {
            let (u1, u2) = (self.uniform(), self.uniform());
            (-2.0 * u1.ln()).sqrt() * (std::f32::consts::TAU * u2).cos()
        }
    }

    #[test]
    fn from_state_reproduces_the_old_noise_sequence() {
        for seed in [0x5eed_f10e_u64, 1, 0xdead_beef_cafe_f00d] {
            let (mut old, mut new) = (OldNoise(seed), Rng::from_state(seed));
            for i in 0..64 {
                assert_eq!(new.uniform_open(), old.uniform(), "seed {seed:#x} draw {i}");
                assert_eq!(new.gauss(), old.gauss(), "seed {seed:#x} gauss {i}");
            }
        }
    }

    #[test]
    fn next_f32_is_the_same_draw_as_uniform_open_minus_one_step() {
        let (mut a, mut b) = (Rng::new(5), Rng::new(5));
        for _ in 0..1000 {
            let (x, y) = (a.next_f32(), b.uniform_open());
            assert!((0.0..1.0).contains(&x), "{x}");
            assert!(y > 0.0 && y <= 1.0, "{y}");
            assert_eq!(y - x, 1.0 / F32_STEPS);
        }
    }

    #[test]
    fn seeds_are_mixed_and_never_zero() {
        assert_ne!(Rng::new(0).state, 0);
        assert_ne!(Rng::from_state(0).state, 0);
        let mut zero = Rng::from_state(0);
        assert!((0..8).map(|_| zero.next_u64()).any(|v| v != 0));
        // Neighbouring seeds start unrelated streams; equal seeds equal ones.
        let firsts: Vec<u64> = (0..16).map(|s| Rng::new(s).next_u64()).collect();
        for (i, a) in firsts.iter().enumerate() {
            for b in &firsts[i + 1..] {
                assert_ne!(a, b);
                assert!((a ^ b).count_ones() > 12, "{a:#x} vs {b:#x}");
            }
        }
        assert_eq!(Rng::new(42), Rng::new(42));
        let (mut a, mut b) = (Rng::new(42), Rng::new(42));
        assert!((0..100).all(|_| a.next_u64() == b.next_u64()));
    }

    #[test]
    fn moments_are_those_of_the_distributions() {
        let mut r = Rng::new(7);
        let n = 40_000;
        let u: Vec<f64> = (0..n).map(|_| f64::from(r.next_f32())).collect();
        let mean = u.iter().sum::<f64>() / f64::from(n);
        let var = u.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / f64::from(n);
        assert!((mean - 0.5).abs() < 0.01, "uniform mean {mean}");
        assert!((var - 1.0 / 12.0).abs() < 0.005, "uniform variance {var}");
        let g: Vec<f64> = (0..n).map(|_| f64::from(r.gauss())).collect();
        let mean = g.iter().sum::<f64>() / f64::from(n);
        let var = g.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / f64::from(n);
        assert!(mean.abs() < 0.03, "gauss mean {mean}");
        assert!((var - 1.0).abs() < 0.05, "gauss variance {var}");
        assert!(g.iter().all(|x| x.is_finite()));
    }

    #[test]
    fn ranges_stay_inside_and_cover() {
        let mut r = Rng::new(3);
        let mut hits = [0u32; 7];
        for _ in 0..7000 {
            let k = r.below(7);
            hits[k] += 1;
            let x = r.range_f32(-2.5, 4.0);
            assert!((-2.5..=4.0).contains(&x), "{x}");
        }
        // Each bucket near its expected 1000.
        assert!(hits.iter().all(|&h| (850..1150).contains(&h)), "{hits:?}");
        assert_eq!(r.below(0), 0);
        assert_eq!(r.below(1), 0);
        assert_eq!(r.range_f32(1.5, 1.5), 1.5);
    }
}
