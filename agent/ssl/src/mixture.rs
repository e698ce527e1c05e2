//! DP-RTF features and the complex Gaussian mixture over candidate azimuths, with the exponentiated-gradient
//! (recursive EM) weight update, spatial smoothing and relaxation.

use rustfft::num_complex::Complex64;

use crate::config::SslConfig;
use crate::geometry::{ArrayGeometry, candidate_azimuths_deg};
use crate::simd::{Isa, PORTABLE_FMA, exp_nonpos, exp_nonpos8, madd};

/// One localisation feature: the normalised, folded DP-RTF of a microphone pair in a band bin.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Feature {
    /// Band bin index (0 = `bin_first`).
    pub bin: usize,
    /// Index into `ArrayGeometry::pairs()`.
    pub pair: usize,
    pub value: Complex64,
}

/// Normalise c <- c / (1 + |c|), then fold |c| > 0.5 onto the louder channel as reference:
/// c <- c (1 - |c|) / |c|. The template means all have modulus 0.5, which the fold leaves unchanged.
#[inline]
pub fn normalise_and_fold(c: Complex64) -> Complex64 {
    // sqrt(norm_sqr) instead of norm(): hypot's overflow care costs more than the rest of this path, and a
    // non-finite result is dropped by the caller.
    let v = c / (1.0 + c.norm_sqr().sqrt());
    let a = v.norm_sqr().sqrt();
    if a > 0.5 { v * ((1.0 - a) / a) } else { v }
}

/// Features of one bin from its first-tap block of P (`block[r * M + m] = P[(m,0),(r,0)]`): for each pair the
/// DP-RTF estimated with either microphone as reference, kept when both agree (consistency > `consistency_min`).
pub fn extract_features(
    block: &[Complex64],
    mics: usize,
    pairs: &[(usize, usize)],
    consistency_min: f64,
    bin: usize,
    out: &mut Vec<Feature>,
) {
    for (p, &(i, j)) in pairs.iter().enumerate() {
        // a = P[j0,i0] / P[i0,i0]: reference i. b = P[j0,j0] / P[i0,j0]: reference j, inverted.
        let a = block[i * mics + j] / block[i * mics + i];
        let b = block[j * mics + j] / block[j * mics + i];
        let s = ((Complex64::new(1.0, 0.0) + a * b.conj()).norm_sqr() / ((1.0 + a.norm_sqr()) * (1.0 + b.norm_sqr())))
            .sqrt();
        if s > consistency_min && s.is_finite() {
            let c = normalise_and_fold((a + b) * 0.5);
            if c.re.is_finite() && c.im.is_finite() && out.len() < out.capacity() {
                out.push(Feature { bin, pair: p, value: c });
            }
        }
    }
}

/// Weights over D candidate azimuths and the precomputed template means.
pub struct Mixture {
    directions: usize,
    pairs: usize,
    /// mu[(bin * pairs + pair) * D + d], real and imaginary parts apart.
    mu_re: Vec<f64>,
    mu_im: Vec<f64>,
    weights: Vec<f64>,
    grad: Vec<f64>,
    /// This frame's evidence alone: the mean over the bins with features of each bin's posterior under a
    /// uniform prior, all its pairs' features taken jointly and tempered: p_kd ~ exp(tau sum_{n in k} log l_nd).
    /// The weights are a recursive estimate with ~0.5 s of memory; this has none beyond the features' own (the
    /// cross-PSD smoothing), and the tracker reads it. One pair's feature alone says little (a cone, aliases at
    /// high frequencies, a lobe ~60 degrees wide), so the mean of per-feature posteriors merges two talkers 35
    /// degrees apart into one lobe; a bin's 21 pairs together point at the one talker that dominates the bin,
    /// and the mean over bins shows both.
    evidence: Vec<f64>,
    /// Sum of the current bin's log-likelihoods per direction.
    bin_log: Vec<f64>,
    /// tau above.
    temperature: f64,
    tmp: Vec<f64>,
    inv_variance: f64,
    step: f64,
    entropy: f64,
    max_gain: f64,
    smoothing: f64,
    relaxation: f64,
    isa: Isa,
}

impl Mixture {
    pub fn new(cfg: &SslConfig, geometry: &ArrayGeometry) -> Self {
        let d = cfg.directions;
        let pairs = geometry.pairs();
        let bins = cfg.bin_last - cfg.bin_first + 1;
        let az = candidate_azimuths_deg(d);
        let mut mu_re = vec![0.0; bins * pairs.len() * d];
        let mut mu_im = vec![0.0; bins * pairs.len() * d];
        for k in 0..bins {
            // f_k = k fs / N with the 0-based FFT bin index (the reference MATLAB templates sit one bin higher).
            let f = (cfg.bin_first + k) as f64 * cfg.sample_rate_hz as f64 / cfg.fft_len as f64;
            for (p, &(i, j)) in pairs.iter().enumerate() {
                for (di, a) in az.iter().enumerate() {
                    let tau = geometry.pair_delay(i, j, a.to_radians(), cfg.speed_of_sound);
                    let ph = -2.0 * std::f64::consts::PI * f * tau;
                    let idx = (k * pairs.len() + p) * d + di;
                    mu_re[idx] = 0.5 * ph.cos();
                    mu_im[idx] = 0.5 * ph.sin();
                }
            }
        }
        Self {
            directions: d,
            pairs: pairs.len(),
            mu_re,
            mu_im,
            weights: vec![1.0 / d as f64; d],
            grad: vec![0.0; d],
            evidence: vec![1.0 / d as f64; d],
            bin_log: vec![0.0; d],
            temperature: cfg.tracker.bin_temperature,
            tmp: vec![0.0; d],
            inv_variance: 1.0 / cfg.variance,
            step: cfg.step_size,
            entropy: cfg.entropy_weight,
            max_gain: cfg.max_step_gain,
            smoothing: cfg.spatial_smoothing,
            relaxation: cfg.relaxation,
            isa: Isa::detect(),
        }
    }

    pub fn weights(&self) -> &[f64] {
        &self.weights
    }

    /// The last updated frame's evidence (see the field); uniform before the first update.
    pub fn evidence(&self) -> &[f64] {
        &self.evidence
    }

    /// Template mean of bin k, pair p, direction d.
    pub fn template(&self, k: usize, p: usize, d: usize) -> Complex64 {
        let i = (k * self.pairs + p) * self.directions + d;
        Complex64::new(self.mu_re[i], self.mu_im[i])
    }

    /// Shifts the weights by `steps` candidate directions: the weight of direction `d + steps` moves to
    /// `d` (circularly), what the array sees after turning by `steps` directions counter-clockwise.
    pub fn shift(&mut self, steps: i64) {
        let d = self.directions as i64;
        let s = steps.rem_euclid(d) as usize;
        if s != 0 {
            self.weights.rotate_left(s);
        }
    }

    /// Skipped or warm-up frame: w <- (1 - rho) w + rho / D.
    pub fn relax(&mut self) {
        let (r, u) = (self.relaxation, 1.0 / self.directions as f64);
        self.weights.iter_mut().for_each(|w| *w = (1.0 - r) * *w + r * u);
    }

    /// One exponentiated-gradient step on the frame's features, then circular spatial smoothing.
    pub fn update(&mut self, features: &[Feature]) {
        if features.is_empty() {
            self.relax();
            return;
        }
        let mut args = GradArgs {
            features,
            pairs: self.pairs,
            directions: self.directions,
            mu_re: &self.mu_re,
            mu_im: &self.mu_im,
            weights: &self.weights,
            inv_variance: self.inv_variance,
            grad: &mut self.grad,
            evidence: &mut self.evidence,
            bin_log: &mut self.bin_log,
            temperature: self.temperature,
            lik: &mut self.tmp,
        };
        match self.isa {
            #[cfg(target_arch = "x86_64")]
            // SAFETY: the features were detected at construction.
            Isa::Avx512 => unsafe { grad_avx512(&mut args) },
            #[cfg(target_arch = "x86_64")]
            // SAFETY: as above.
            Isa::Avx2 => unsafe { grad_avx2(&mut args) },
            Isa::Portable => grad_generic::<PORTABLE_FMA>(&mut args),
        }
        // grad holds sum_n l_nd / sum_d' w_d' l_nd'; evidence is normalised already.
        let inv_n = 1.0 / features.len() as f64;
        let mut total = 0.0;
        for (w, g) in self.weights.iter_mut().zip(&self.grad) {
            let gd = -g * inv_n;
            let ed = -(1.0 + w.max(1e-300).ln());
            let step = (-self.step * (gd + self.entropy * ed)).exp().min(self.max_gain);
            *w *= step;
            total += *w;
        }
        if total > 0.0 && total.is_finite() {
            self.weights.iter_mut().for_each(|w| *w /= total);
        } else {
            self.weights.iter_mut().for_each(|w| *w = 1.0 / self.directions as f64);
        }
        self.smooth();
    }

    fn smooth(&mut self) {
        let d = self.directions;
        let a = self.smoothing;
        self.tmp.copy_from_slice(&self.weights);
        for i in 0..d {
            let prev = self.tmp[(i + d - 1) % d];
            let next = self.tmp[(i + 1) % d];
            self.weights[i] = (self.tmp[i] + a * (prev + next)) / (1.0 + 2.0 * a);
        }
    }

    #[cfg(test)]
    pub(crate) fn set_weights_for_test(&mut self, w: &[f64]) {
        self.weights.copy_from_slice(w);
    }

    /// Reset the weights to uniform.
    pub fn reset(&mut self) {
        self.weights.iter_mut().for_each(|w| *w = 1.0 / self.directions as f64);
    }
}

struct GradArgs<'a> {
    features: &'a [Feature],
    pairs: usize,
    directions: usize,
    mu_re: &'a [f64],
    mu_im: &'a [f64],
    weights: &'a [f64],
    inv_variance: f64,
    grad: &'a mut [f64],
    evidence: &'a mut [f64],
    bin_log: &'a mut [f64],
    temperature: f64,
    lik: &'a mut [f64],
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512dq,avx512vl,avx2,fma")]
unsafe fn grad_avx512(a: &mut GradArgs<'_>) {
    grad_generic::<true>(a)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn grad_avx2(a: &mut GradArgs<'_>) {
    grad_generic::<true>(a)
}

/// grad_d = sum_n e_nd / sum_d' w_d' e_nd' with e_nd = exp(-|c_n - mu_nd|^2 / s2). The Gaussian's 1 / (pi s2)
/// cancels in the ratio.
#[inline(always)]
fn grad_generic<const FMA: bool>(a: &mut GradArgs<'_>) {
    let d = a.directions;
    a.grad.iter_mut().for_each(|g| *g = 0.0);
    a.evidence.iter_mut().for_each(|g| *g = 0.0);
    a.bin_log.iter_mut().for_each(|g| *g = 0.0);
    let mut bin = a.features.first().map_or(0, |f| f.bin);
    let mut bins = 0usize;
    let lik = &mut a.lik[..d];
    let w = &a.weights[..d];
    for f in a.features {
        let base = (f.bin * a.pairs + f.pair) * d;
        let mr = &a.mu_re[base..base + d];
        let mi = &a.mu_im[base..base + d];
        let (cr, ci) = (f.value.re, f.value.im);
        // Fixed 8-wide blocks with eight partial sums: a single running sum would be a serial dependency, and
        // bounds-checked indexing would keep the lane loop from vectorising.
        let (mr8, mr_tail) = mr.as_chunks::<8>();
        let (mi8, mi_tail) = mi.as_chunks::<8>();
        let (w8, w_tail) = w.as_chunks::<8>();
        let (l8, l_tail) = lik.as_chunks_mut::<8>();
        if f.bin != bin {
            bins += add_bin_posterior::<FMA>(a.bin_log, a.evidence, a.temperature);
            bin = f.bin;
        }
        let mut zl = [0.0f64; 8];
        for (((mr, mi), w), out) in mr8.iter().zip(mi8).zip(w8).zip(l8.iter_mut()) {
            let (mr, mi) = (*mr, *mi);
            let mut x = [0.0; 8];
            for l in 0..8 {
                let dr = cr - mr[l];
                let di = ci - mi[l];
                x[l] = -madd::<FMA>(dr, dr, di * di) * a.inv_variance;
            }
            let e = exp_nonpos8::<FMA>(x);
            // Whole-array copies keep the loads and stores full-width.
            *out = e;
            let wv = *w;
            for l in 0..8 {
                zl[l] = madd::<FMA>(wv[l], e[l], zl[l]);
            }
        }
        let mut z = zl.iter().sum::<f64>();
        for (((mr, mi), w), out) in mr_tail.iter().zip(mi_tail).zip(w_tail).zip(l_tail.iter_mut()) {
            let dr = cr - mr;
            let di = ci - mi;
            let e = exp_nonpos::<FMA>(-madd::<FMA>(dr, dr, di * di) * a.inv_variance);
            *out = e;
            z = madd::<FMA>(*w, e, z);
        }
        let inv = 1.0 / z;
        for (g, &l) in a.grad[..d].iter_mut().zip(lik.iter()) {
            *g = madd::<FMA>(l, inv, *g);
        }
        // The bin's joint log-likelihood: -|c - mu|^2 / s2 summed over its pairs (recomputed: cheaper than
        // keeping the exponent, and the lane loop above stays as it was).
        for ((b, &mr), &mi) in a.bin_log[..d].iter_mut().zip(mr).zip(mi) {
            let dr = cr - mr;
            let di = ci - mi;
            *b -= madd::<FMA>(dr, dr, di * di) * a.inv_variance;
        }
    }
    if !a.features.is_empty() {
        bins += add_bin_posterior::<FMA>(a.bin_log, a.evidence, a.temperature);
    }
    let inv_bins = 1.0 / bins.max(1) as f64;
    a.evidence.iter_mut().for_each(|e| *e *= inv_bins);
}

/// Adds the tempered posterior exp(tau (bin_log - max)) / sum of one bin to `evidence` and clears `bin_log`.
/// Returns 1 (the bin counted) or 0 when its log-likelihoods are not finite.
#[inline(always)]
fn add_bin_posterior<const FMA: bool>(bin_log: &mut [f64], evidence: &mut [f64], tau: f64) -> usize {
    let m = bin_log.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    if !m.is_finite() {
        bin_log.iter_mut().for_each(|b| *b = 0.0);
        return 0;
    }
    let mut sum = 0.0;
    for b in bin_log.iter_mut() {
        *b = exp_nonpos::<FMA>((tau * (*b - m)).min(0.0));
        sum += *b;
    }
    let inv = 1.0 / sum;
    for (e, b) in evidence.iter_mut().zip(bin_log.iter_mut()) {
        *e = madd::<FMA>(*b, inv, *e);
        *b = 0.0;
    }
    1
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shifting_moves_weights_to_lower_directions() {
        let cfg = SslConfig { directions: 8, ..SslConfig::default() };
        let g = ArrayGeometry::centre_and_ring(6, 0.04, 90.0).unwrap();
        let mut m = Mixture::new(&cfg, &g);
        m.weights = (0..8).map(|i| i as f64).collect();
        m.shift(3);
        assert_eq!(m.weights, vec![3.0, 4.0, 5.0, 6.0, 7.0, 0.0, 1.0, 2.0]);
        m.shift(-3 - 16);
        assert_eq!(m.weights, (0..8).map(|i| i as f64).collect::<Vec<_>>());
    }

    #[test]
    fn fold_and_normalise() {
        let c = normalise_and_fold(Complex64::new(1.0, 0.0));
        assert!((c - Complex64::new(0.5, 0.0)).norm() < 1e-15);
        // |c| = 3: v = 0.75, folded to 0.25 with the same phase.
        let c = normalise_and_fold(Complex64::from_polar(3.0, 0.7));
        assert!((c - Complex64::from_polar(0.25, 0.7)).norm() < 1e-15);
    }

    #[test]
    fn weights_converge_to_the_features_direction_and_relax_back() {
        let cfg = SslConfig::default();
        let g = ArrayGeometry::centre_and_ring(6, 0.04, 90.0).unwrap();
        let mut mix = Mixture::new(&cfg, &g);
        let d_true = 20;
        let pairs = g.pairs().len();
        let feats: Vec<Feature> = (0..63)
            .flat_map(|k| (0..pairs).map(move |p| (k, p)))
            .map(|(k, p)| Feature { bin: k, pair: p, value: Complex64::default() })
            .map(|f| Feature { value: mix.template(f.bin, f.pair, d_true), ..f })
            .collect();
        for _ in 0..40 {
            mix.update(&feats);
        }
        let w = mix.weights();
        let best = (0..w.len()).max_by(|&a, &b| w[a].total_cmp(&w[b])).unwrap();
        assert_eq!(best, d_true);
        assert!(w[d_true] > 0.2, "peak weight {}", w[d_true]);
        assert!((w.iter().sum::<f64>() - 1.0).abs() < 1e-12);
        for _ in 0..200 {
            mix.relax();
        }
        assert!(mix.weights().iter().all(|&v| (v - 1.0 / 72.0).abs() < 1e-4));
    }
}
