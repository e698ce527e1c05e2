//! Minimum-controlled maximum thresholds (MCMT) for the speech / noise decision.
//!
//! The smoothed noise power of one bin, normalised to unit mean, is modelled as Erlang with shape L (a sum of L
//! exponential periodograms). The minimum over the tracking window behaves like the minimum of
//! B = N_min (1 + ln L) / L independent such values. A bin is speech when its power exceeds delta_s times the
//! tracked minimum, with delta_s = (q_0.9 of the maximum of B values) / E[minimum of B values], and noise when
//! below delta_n, the same with the median. For L = 25 and N_min = 351 this gives 2.81 and 2.52.

/// The two thresholds, computed once at start.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Thresholds {
    pub delta_speech: f64,
    pub delta_noise: f64,
    /// The effective number of independent values B.
    pub effective_count: f64,
}

impl Thresholds {
    pub fn compute(shape: usize, min_window: usize, speech_quantile: f64, noise_quantile: f64) -> Self {
        let shape = shape.max(1);
        let b = min_window as f64 * (1.0 + (shape as f64).ln()) / shape as f64;
        let b = b.max(1.0);
        let e_min = expected_min(shape, b);
        Self {
            delta_speech: max_quantile(shape, b, speech_quantile) / e_min,
            delta_noise: max_quantile(shape, b, noise_quantile) / e_min,
            effective_count: b,
        }
    }
}

/// CDF of the unit-mean Erlang distribution with integer shape k (rate k).
pub fn erlang_cdf(shape: usize, x: f64) -> f64 {
    if x <= 0.0 {
        return 0.0;
    }
    let kx = shape as f64 * x;
    // 1 - exp(-kx) sum_{n<k} (kx)^n / n!, summed in log space so large kx cannot overflow the terms.
    let mut sum = 0.0;
    let mut log_term = -kx;
    for n in 0..shape {
        if n > 0 {
            log_term += kx.ln() - (n as f64).ln();
        }
        sum += log_term.exp();
    }
    (1.0 - sum).clamp(0.0, 1.0)
}

/// q-quantile of the maximum of `count` independent unit-mean Erlang(shape) values: F(x)^count = q.
fn max_quantile(shape: usize, count: f64, q: f64) -> f64 {
    let target = q.powf(1.0 / count);
    let (mut lo, mut hi) = (0.0f64, 1.0f64);
    while erlang_cdf(shape, hi) < target {
        hi *= 2.0;
    }
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if erlang_cdf(shape, mid) < target {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    0.5 * (lo + hi)
}

/// E[min of `count` values] = integral of (1 - F(x))^count over x >= 0, by composite Simpson.
fn expected_min(shape: usize, count: f64) -> f64 {
    // The survival function of the minimum is negligible beyond the point where a single value's is 1e-30.
    let mut upper = 1.0;
    while (1.0 - erlang_cdf(shape, upper)) > 1e-30 && upper < 1e6 {
        upper *= 2.0;
    }
    let n = 20_000usize;
    let h = upper / n as f64;
    let f = |x: f64| (1.0 - erlang_cdf(shape, x)).powf(count);
    let mut s = f(0.0) + f(upper);
    for i in 1..n {
        s += f(i as f64 * h) * if i % 2 == 1 { 4.0 } else { 2.0 };
    }
    s * h / 3.0
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn erlang_cdf_matches_closed_forms() {
        // Shape 1 is the exponential distribution with unit mean.
        for x in [0.1f64, 0.5, 1.0, 3.0] {
            assert!((erlang_cdf(1, x) - (1.0 - (-x).exp())).abs() < 1e-14);
        }
        // Shape 2, rate 2: 1 - e^{-2x}(1 + 2x).
        for x in [0.1f64, 0.5, 1.0, 3.0] {
            let want = 1.0 - (-2.0 * x).exp() * (1.0 + 2.0 * x);
            assert!((erlang_cdf(2, x) - want).abs() < 1e-14);
        }
        assert!(erlang_cdf(25, 40.0) == 1.0);
    }

    #[test]
    fn reference_thresholds() {
        // Golden values from an independent Python evaluation (bisection on F^B, midpoint rule with 2e5 cells).
        let t = Thresholds::compute(25, 351, 0.9, 0.5);
        assert!((t.effective_count - 59.233).abs() < 1e-3, "B {}", t.effective_count);
        assert!((t.delta_speech - 2.8144).abs() < 1e-3, "delta_s {}", t.delta_speech);
        assert!((t.delta_noise - 2.5209).abs() < 1e-3, "delta_n {}", t.delta_noise);
    }
}
