//! The one source of randomness in kftune.
//!
//! Every random draw — simulator noise, GA initial population, crossover, mutation,
//! random-search baselines — comes from a [`SeededRng`] derived from a user-visible seed.
//! It wraps ChaCha8 (a portable, documented stream cipher generator: the same seed gives the
//! same stream on every platform) and derives `f64` uniforms and normals itself, so the
//! numbers do not depend on the version of a distribution crate. Its complete state
//! (seed, stream, position) serialises, which is what lets an interrupted GA resume exactly.

use rand_chacha::ChaCha8Rng;
use rand_core::{RngCore, SeedableRng};
use serde::{Deserialize, Serialize};

/// A seeded, portable, serialisable random-number generator.
#[derive(Clone, Debug)]
pub struct SeededRng {
    inner: ChaCha8Rng,
}

/// The whole state of a [`SeededRng`]: enough to continue its stream exactly.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct RngState {
    /// The 32-byte ChaCha key, hex encoded.
    pub key: String,
    /// The ChaCha stream (independent sequence) number.
    pub stream: u64,
    /// Position in the stream, in 32-bit words (decimal string: it is a u128).
    pub word_pos: String,
}

impl SeededRng {
    /// A generator for `seed`, on the independent sub-stream `stream`.
    ///
    /// Different streams of the same seed never overlap; use them to give each GA run
    /// or simulated sensor its own sequence, so that adding one does not shift the others.
    pub fn new(seed: u64, stream: u64) -> Self {
        let mut inner = ChaCha8Rng::seed_from_u64(seed);
        inner.set_stream(stream);
        Self { inner }
    }

    /// A stream derived from a seed and a label path (e.g. `["ga", "local", "cal1", "2"]`).
    /// The label is hashed with FNV-1a, which is fixed and portable.
    pub fn derived(seed: u64, labels: &[&str]) -> Self {
        let mut h: u64 = 0xcbf2_9ce4_8422_2325;
        for label in labels {
            for b in label.bytes().chain(std::iter::once(0xff)) {
                h ^= u64::from(b);
                h = h.wrapping_mul(0x0000_0100_0000_01b3);
            }
        }
        Self::new(seed, h)
    }

    /// A uniform `f64` in `[0, 1)` with 53 random bits.
    pub fn uniform(&mut self) -> f64 {
        (self.inner.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// A raw 64-bit draw (e.g. the seed of a derived component).
    pub fn next_u64(&mut self) -> u64 {
        self.inner.next_u64()
    }

    /// A uniform `f64` in `[lo, hi)`.
    pub fn uniform_in(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.uniform()
    }

    /// A standard normal draw (Box–Muller; one value per call, the second is discarded so
    /// that the state stays just the stream position).
    pub fn normal(&mut self) -> f64 {
        // 1 - u is in (0, 1], so the logarithm is finite.
        let u1 = 1.0 - self.uniform();
        let u2 = self.uniform();
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }

    /// A uniform integer in `0..n` (n > 0), without modulo bias (Lemire's method).
    pub fn below(&mut self, n: usize) -> usize {
        assert!(n > 0, "below(0) has no values to draw");
        let n = n as u64;
        loop {
            let x = self.inner.next_u64();
            let m = u128::from(x) * u128::from(n);
            let low = m as u64;
            if low >= n.wrapping_neg() % n {
                return (m >> 64) as usize;
            }
        }
    }

    /// Whether a Bernoulli(p) trial succeeds.
    pub fn chance(&mut self, p: f64) -> bool {
        self.uniform() < p
    }

    /// The generator's whole state.
    pub fn state(&self) -> RngState {
        let key = self.inner.get_seed();
        RngState {
            key: key.iter().map(|b| format!("{b:02x}")).collect(),
            stream: self.inner.get_stream(),
            word_pos: self.inner.get_word_pos().to_string(),
        }
    }

    /// Rebuild a generator from [`SeededRng::state`].
    pub fn from_state(state: &RngState) -> Result<Self, String> {
        if state.key.len() != 64 {
            return Err(format!("rng key must be 64 hex digits, found {}", state.key.len()));
        }
        let mut key = [0u8; 32];
        for (i, byte) in key.iter_mut().enumerate() {
            *byte =
                u8::from_str_radix(&state.key[2 * i..2 * i + 2], 16).map_err(|e| format!("rng key is not hex: {e}"))?;
        }
        let word_pos: u128 = state.word_pos.parse().map_err(|e| format!("rng word_pos is not an integer: {e}"))?;
        let mut inner = ChaCha8Rng::from_seed(key);
        inner.set_stream(state.stream);
        inner.set_word_pos(word_pos);
        Ok(Self { inner })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn state_round_trip_continues_the_stream() {
        let mut a = SeededRng::new(42, 7);
        for _ in 0..13 {
            a.uniform();
        }
        let mut b = SeededRng::from_state(&a.state()).unwrap();
        for _ in 0..100 {
            assert_eq!(a.uniform().to_bits(), b.uniform().to_bits());
        }
    }

    #[test]
    fn streams_differ_and_seeds_repeat() {
        let x: Vec<f64> = (0..5)
            .map({
                let mut r = SeededRng::new(1, 0);
                move |_| r.uniform()
            })
            .collect();
        let y: Vec<f64> = (0..5)
            .map({
                let mut r = SeededRng::new(1, 0);
                move |_| r.uniform()
            })
            .collect();
        let z: Vec<f64> = (0..5)
            .map({
                let mut r = SeededRng::new(1, 1);
                move |_| r.uniform()
            })
            .collect();
        assert_eq!(x, y);
        assert_ne!(x, z);
    }

    #[test]
    fn uniform_and_normal_moments() {
        let mut r = SeededRng::new(3, 0);
        let n = 200_000;
        let (mut su, mut sn, mut sn2) = (0.0, 0.0, 0.0);
        for _ in 0..n {
            let u = r.uniform();
            assert!((0.0..1.0).contains(&u));
            su += u;
            let z = r.normal();
            sn += z;
            sn2 += z * z;
        }
        let n = n as f64;
        // Standard errors: uniform mean 0.00065, normal mean 0.0022, variance 0.0032.
        assert!((su / n - 0.5).abs() < 0.004);
        assert!((sn / n).abs() < 0.012);
        assert!((sn2 / n - 1.0).abs() < 0.02);
    }

    #[test]
    fn below_is_in_range_and_covers_it() {
        let mut r = SeededRng::new(9, 0);
        let mut seen = [0usize; 7];
        for _ in 0..7000 {
            seen[r.below(7)] += 1;
        }
        assert!(seen.iter().all(|&c| c > 800 && c < 1200), "{seen:?}");
    }
}
