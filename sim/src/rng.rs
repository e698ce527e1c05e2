//! Deterministic random streams.
//!
//! Every random quantity of a dataset is drawn from a ChaCha stream named by what it is for (a robot's frame
//! row, a source's signal, a texture), derived from the run's seed. Work split over threads therefore draws
//! the same numbers whatever thread runs it and in whatever order, so a seed gives the same bytes.

use std::sync::OnceLock;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Purposes of random streams; part of the stream id so that streams of different kinds never coincide.
#[derive(Debug, Clone, Copy)]
#[repr(u64)]
pub enum Purpose {
    Texture = 1,
    Layout = 2,
    ImageRow = 3,
    DepthRow = 4,
    Signal = 5,
    Tail = 6,
    Ambient = 7,
    SensorNoise = 8,
    Clock = 9,
    Vibration = 10,
}

/// A ChaCha8 stream for `(seed, purpose, a, b)`. The 64-bit seed is the key; `purpose`, `a` and `b` are
/// mixed into the stream number (ChaCha's nonce) so streams are independent.
pub fn stream(seed: u64, purpose: Purpose, a: u64, b: u64) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let id = mix((purpose as u64) << 56 ^ mix(a.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ mix(b)));
    rng.set_stream(id);
    rng
}

/// SplitMix64 finaliser: a bijective mix so nearby ids give unrelated stream numbers.
pub fn mix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Uniform in [0, 1) from 53 random bits.
#[inline]
pub fn uniform(rng: &mut impl Rng) -> f64 {
    (rng.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
}

/// Uniform in [lo, hi).
#[inline]
pub fn uniform_in(rng: &mut impl Rng, lo: f64, hi: f64) -> f64 {
    lo + (hi - lo) * uniform(rng)
}

/// Standard normal sample by the Box-Muller transform (exact; for signals and layout).
pub fn normal(rng: &mut impl Rng) -> f64 {
    let u1 = 1.0 - uniform(rng);
    let u2 = uniform(rng);
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

const TABLE_BITS: u32 = 12;

/// Standard normal quantiles at the centres of 2^12 equal-probability cells. Image and depth noise need
/// millions of samples per frame; a lookup in a table that stays in the L1 cache is an order of magnitude
/// cheaper than Box-Muller, and the distribution is exact up to the cell width (tails end at about 3.5 sigma).
fn normal_table() -> &'static [f32; 1 << TABLE_BITS] {
    static TABLE: OnceLock<[f32; 1 << TABLE_BITS]> = OnceLock::new();
    TABLE.get_or_init(|| {
        let n = 1usize << TABLE_BITS;
        std::array::from_fn(|i| inverse_normal_cdf((i as f64 + 0.5) / n as f64) as f32)
    })
}

/// Standard normal samples from a quantile table, and 16-bit uniforms, each made of a 16-bit slice of random
/// bits (image noise needs several numbers per pixel; this keeps it to two bytes each). The renderer fills a
/// row's random bytes from its stream at once and maps consecutive slices.
pub struct FastNormal {
    /// A fixed-size table: indices of TABLE_BITS bits need no bounds checks.
    table: &'static [f32; 1 << TABLE_BITS],
}

impl Default for FastNormal {
    fn default() -> Self {
        Self::new()
    }
}

impl FastNormal {
    pub fn new() -> Self {
        Self { table: normal_table() }
    }

    /// The standard normal sample (quantised to 2^12 equal-probability cells) of the 16-bit slice `bits`.
    #[inline]
    pub fn normal_of(&self, bits: u16) -> f32 {
        self.table[(bits >> (16 - TABLE_BITS)) as usize]
    }

    /// The uniform sample in [0, 1) of the 16-bit slice `bits`.
    #[inline]
    pub fn uniform_of(bits: u16) -> f64 {
        (bits as f64 + 0.5) * (1.0 / 65536.0)
    }
}

/// Inverse of the standard normal CDF: a rational approximation with relative error below 1.2e-9.
pub fn inverse_normal_cdf(p: f64) -> f64 {
    assert!(p > 0.0 && p < 1.0, "probability {p} outside (0, 1)");
    // Coefficients of P. J. Acklam's published approximation.
    const A: [f64; 6] = [
        -3.969683028665376e+01,
        2.209460984245205e+02,
        -2.759285104469687e+02,
        1.383_577_518_672_69e2,
        -3.066479806614716e+01,
        2.506628277459239e+00,
    ];
    const B: [f64; 5] = [
        -5.447609879822406e+01,
        1.615858368580409e+02,
        -1.556989798598866e+02,
        6.680131188771972e+01,
        -1.328068155288572e+01,
    ];
    const C: [f64; 6] = [
        -7.784894002430293e-03,
        -3.223964580411365e-01,
        -2.400758277161838e+00,
        -2.549732539343734e+00,
        4.374664141464968e+00,
        2.938163982698783e+00,
    ];
    const D: [f64; 4] = [7.784695709041462e-03, 3.224671290700398e-01, 2.445134137142996e+00, 3.754408661907416e+00];
    let p_low = 0.02425;
    if p < p_low {
        let q = (-2.0 * p.ln()).sqrt();
        (((((C[0] * q + C[1]) * q + C[2]) * q + C[3]) * q + C[4]) * q + C[5])
            / ((((D[0] * q + D[1]) * q + D[2]) * q + D[3]) * q + 1.0)
    } else if p <= 1.0 - p_low {
        let q = p - 0.5;
        let r = q * q;
        (((((A[0] * r + A[1]) * r + A[2]) * r + A[3]) * r + A[4]) * r + A[5]) * q
            / (((((B[0] * r + B[1]) * r + B[2]) * r + B[3]) * r + B[4]) * r + 1.0)
    } else {
        let q = (-2.0 * (1.0 - p).ln()).sqrt();
        -(((((C[0] * q + C[1]) * q + C[2]) * q + C[3]) * q + C[4]) * q + C[5])
            / ((((D[0] * q + D[1]) * q + D[2]) * q + D[3]) * q + 1.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn streams_are_reproducible_and_distinct() {
        let a: Vec<u32> = (0..4)
            .map({
                let mut r = stream(7, Purpose::ImageRow, 1, 2);
                move |_| r.next_u32()
            })
            .collect();
        let b: Vec<u32> = (0..4)
            .map({
                let mut r = stream(7, Purpose::ImageRow, 1, 2);
                move |_| r.next_u32()
            })
            .collect();
        let c: Vec<u32> = (0..4)
            .map({
                let mut r = stream(7, Purpose::ImageRow, 1, 3);
                move |_| r.next_u32()
            })
            .collect();
        assert_eq!(a, b);
        assert_ne!(a, c);
    }

    #[test]
    fn fast_normal_has_unit_moments() {
        let mut bytes = vec![0u8; 400_000];
        stream(1, Purpose::SensorNoise, 0, 0).fill_bytes(&mut bytes);
        let g = FastNormal::new();
        let n = bytes.len() / 2;
        let (mut s1, mut s2, mut s4) = (0.0, 0.0, 0.0);
        for b in bytes.chunks_exact(2) {
            let x = g.normal_of(u16::from_le_bytes([b[0], b[1]])) as f64;
            s1 += x;
            s2 += x * x;
            s4 += x * x * x * x;
        }
        let (m, v, k) = (s1 / n as f64, s2 / n as f64, s4 / n as f64);
        assert!(m.abs() < 0.01, "mean {m}");
        assert!((v - 1.0).abs() < 0.01, "variance {v}");
        // The table's tails end at 3.5 sigma, which lowers the fourth moment slightly below 3.
        assert!((k - 3.0).abs() < 0.15, "fourth moment {k}");
    }

    #[test]
    fn inverse_cdf_matches_known_quantiles() {
        assert!(inverse_normal_cdf(0.5).abs() < 1e-9);
        assert!((inverse_normal_cdf(0.975) - 1.959963984540054).abs() < 1e-8);
        assert!((inverse_normal_cdf(0.001) + 3.090232306167814).abs() < 1e-8);
    }
}
