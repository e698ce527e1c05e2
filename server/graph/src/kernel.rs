//! Robust kernels, applied to an edge's squared error `s = e^T Omega e` (g2o's convention).
//!
//! An edge contributes `rho(s) / 2` to the cost; the optimiser reweights it by `rho'(s)` (iteratively
//! reweighted least squares), which gives the exact gradient of the robust cost.

/// Robust kernel of one edge. Widths are in units of the squared error `s`, so a width is directly comparable
/// with a chi-square quantile of the edge's dimension.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub enum Kernel {
    /// Plain least squares, `rho(s) = s`.
    #[default]
    None,
    /// `rho(s) = s` for `s <= delta2`, `2 sqrt(delta2 s) - delta2` beyond: quadratic core, linear tails.
    Huber { delta2: f64 },
    /// `rho(s) = c2 ln(1 + s / c2)`: residuals far beyond `sqrt(c2)` lose almost all influence.
    Cauchy { c2: f64 },
}

impl Kernel {
    /// `rho(s)`.
    pub fn cost(&self, s: f64) -> f64 {
        match *self {
            Kernel::None => s,
            Kernel::Huber { delta2 } => {
                if s <= delta2 {
                    s
                } else {
                    2.0 * (delta2 * s).sqrt() - delta2
                }
            }
            Kernel::Cauchy { c2 } => c2 * (s / c2).ln_1p(),
        }
    }

    /// `rho'(s)`, the weight of the edge in the reweighted least-squares step.
    pub fn weight(&self, s: f64) -> f64 {
        match *self {
            Kernel::None => 1.0,
            Kernel::Huber { delta2 } => {
                if s <= delta2 {
                    1.0
                } else {
                    (delta2 / s).sqrt()
                }
            }
            Kernel::Cauchy { c2 } => 1.0 / (1.0 + s / c2),
        }
    }
}

/// Upper quantiles of the chi-square distribution for the edge dimensions used here (3: SE(2), 6: SE(3)).
/// Values from the standard tables (e.g. scipy.stats.chi2.ppf).
pub fn chi2_quantile(dof: usize, probability: f64) -> Option<f64> {
    const TABLE: [(usize, f64, f64); 6] = [
        (3, 0.90, 6.251388631170325),
        (3, 0.95, 7.814727903251179),
        (3, 0.99, 11.344866730144373),
        (6, 0.90, 10.644640675668422),
        (6, 0.95, 12.591587243743977),
        (6, 0.99, 16.811893829770927),
    ];
    TABLE.iter().find(|(d, p, _)| *d == dof && (p - probability).abs() < 1e-12).map(|(_, _, q)| *q)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn weights_are_derivatives_of_the_costs() {
        for k in [Kernel::None, Kernel::Huber { delta2: 2.0 }, Kernel::Cauchy { c2: 3.0 }] {
            for s in [0.1, 1.0, 1.9, 2.5, 10.0, 400.0] {
                let h = 1e-6 * s;
                let numeric = (k.cost(s + h) - k.cost(s - h)) / (2.0 * h);
                assert!((numeric - k.weight(s)).abs() < 1e-6, "{k:?} at {s}");
            }
            assert!(k.cost(0.5) <= 0.5 + 1e-15);
        }
        // Continuity of Huber at the knee.
        let h = Kernel::Huber { delta2: 4.0 };
        assert!((h.cost(4.0 - 1e-12) - h.cost(4.0 + 1e-12)).abs() < 1e-9);
    }

    #[test]
    fn chi2_quantiles() {
        assert_eq!(chi2_quantile(6, 0.99), Some(16.811893829770927));
        assert_eq!(chi2_quantile(3, 0.95), Some(7.814727903251179));
        assert_eq!(chi2_quantile(4, 0.99), None);
    }
}
