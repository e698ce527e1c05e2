//! Graduated non-convexity with a truncated-least-squares kernel (Yang, Antonante, Tzoumas, Carlone,
//! "Graduated Non-Convexity for Robust Spatial Perception", RA-L 2020).
//!
//! Truncated least squares gives an edge the cost `min(s, c2)` (`s = e^T Omega e`): edges beyond `c2` are
//! ignored, which is the right model for wrong loop closures but is non-convex. GNC starts from the
//! least-squares solution with a convex surrogate (control parameter `mu` small) and makes it gradually
//! non-convex (`mu <- 1.4 mu`), alternating weighted least squares with the closed-form weight update
//!
//! ```text
//! w = 1                                    if s <= mu / (mu + 1) c2
//! w = sqrt(c2 mu (mu + 1) / s) - mu         if mu / (mu + 1) c2 < s < (mu + 1) / mu c2
//! w = 0                                    if s >= (mu + 1) / mu c2
//! ```
//!
//! until the weights are binary. Known inliers (odometry) keep weight 1 throughout.

use crate::GraphError;
use crate::graph::PoseGraph;
use crate::kernel::chi2_quantile;
use crate::lie::GraphPose;
use crate::optimize::{Optimizer, Report};

/// Settings of graduated non-convexity.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GncOptions {
    /// `c2`: largest squared error `e^T Omega e` of an inlier. `None` uses the 99 % chi-square quantile of the
    /// edge dimension (16.81 for SE(3), 11.34 for SE(2)), right when the information matrices are honest.
    pub threshold: Option<f64>,
    /// Factor by which `mu` grows after every outer iteration.
    pub mu_factor: f64,
    /// Maximum number of outer (weight update) iterations.
    pub max_outer_iterations: usize,
    /// Linearisations per weighted least-squares solve inside the loop (warm-started, so few are needed).
    pub inner_iterations: usize,
    /// Relative cost decrease that ends an inner solve early.
    pub inner_relative_decrease: f64,
    /// Weights within this distance of 0 or 1 count as binary (the convergence test).
    pub weight_tolerance: f64,
}

impl Default for GncOptions {
    fn default() -> Self {
        Self {
            threshold: None,
            mu_factor: 1.4,
            max_outer_iterations: 100,
            inner_iterations: 5,
            inner_relative_decrease: 1e-3,
            weight_tolerance: 1e-4,
        }
    }
}

/// Outcome of a GNC optimisation.
#[derive(Debug, Clone, PartialEq)]
pub struct GncReport {
    /// Final weight of every edge (known inliers 1; the others 0 or 1 after convergence).
    pub weights: Vec<f64>,
    /// Indices of the edges rejected as outliers (weight 0 at the end).
    pub rejected: Vec<usize>,
    /// The threshold `c2` used.
    pub threshold: f64,
    pub outer_iterations: usize,
    /// Linearisations over all solves, the initial and final ones included.
    pub iterations: usize,
    /// True when the weights became binary before `max_outer_iterations`.
    pub converged: bool,
    /// The initial least-squares solve (all weights 1) and the final solve with the outliers removed.
    pub initial: Report,
    pub last: Report,
}

fn tls_weight(s: f64, mu: f64, c2: f64) -> f64 {
    if s <= mu / (mu + 1.0) * c2 {
        1.0
    } else if s >= (mu + 1.0) / mu * c2 {
        0.0
    } else {
        ((c2 * mu * (mu + 1.0) / s).sqrt() - mu).clamp(0.0, 1.0)
    }
}

impl<const D: usize> Optimizer<D> {
    /// Robust optimisation by GNC-TLS. Edge kernels still apply (use [`crate::Kernel::None`] for the edges GNC
    /// should judge); edges marked `known_inlier` are never down-weighted.
    pub fn optimize_gnc<P: GraphPose<D>>(
        &mut self,
        graph: &mut PoseGraph<P, D>,
        gnc: &GncOptions,
    ) -> Result<GncReport, GraphError> {
        let c2 = gnc.threshold.or_else(|| chi2_quantile(D, 0.99)).unwrap_or(D as f64 * 3.0);
        // Inner solves are warm-started and the weights change after each, so they stop early; the final solve,
        // with the outliers removed, runs to the caller's tolerances.
        let saved = self.options;
        self.options.max_iterations = gnc.inner_iterations.max(1);
        self.options.relative_decrease = self.options.relative_decrease.max(gnc.inner_relative_decrease);
        let graduated = self.graduate(graph, gnc, c2);
        self.options = saved;
        let (mut weights, initial, mut iterations, outer_iterations, converged) = graduated?;
        let candidates: Vec<usize> = (0..graph.num_edges()).filter(|&k| !graph.edges()[k].known_inlier).collect();
        for &k in &candidates {
            weights[k] = if weights[k] >= 0.5 { 1.0 } else { 0.0 };
        }
        let last = self.optimize_weighted(graph, Some(&weights))?;
        iterations += last.iterations;
        let rejected = candidates.into_iter().filter(|&k| weights[k] == 0.0).collect();
        Ok(GncReport { weights, rejected, threshold: c2, outer_iterations, iterations, converged, initial, last })
    }

    /// The GNC loop: least-squares start, then weight updates with growing `mu` until the weights are binary.
    /// Returns the weights, the start's report, linearisations, outer iterations and convergence.
    fn graduate<P: GraphPose<D>>(
        &mut self,
        graph: &mut PoseGraph<P, D>,
        gnc: &GncOptions,
        c2: f64,
    ) -> Result<(Vec<f64>, Report, usize, usize, bool), GraphError> {
        let model = self.options.error_model;
        let m = graph.num_edges();
        let candidates: Vec<usize> = (0..m).filter(|&k| !graph.edges()[k].known_inlier).collect();
        let mut weights = vec![1.0; m];
        // The least-squares start only has to rank residuals (with gross outliers least squares converges
        // slowly, and its optimum is not worth reaching).
        let initial = self.optimize_weighted(graph, Some(&weights))?;
        let mut iterations = initial.iterations;
        let s_max = candidates.iter().map(|&k| graph.edge_chi2(k, model)).fold(0.0f64, f64::max);
        if s_max <= c2 {
            return Ok((weights, initial, iterations, 0, true));
        }
        let mut mu = c2 / (2.0 * s_max - c2);
        for outer in 1..=gnc.max_outer_iterations {
            for &k in &candidates {
                weights[k] = tls_weight(graph.edge_chi2(k, model), mu, c2);
            }
            iterations += self.optimize_weighted(graph, Some(&weights))?.iterations;
            let binary = candidates.iter().all(|&k| {
                let w = tls_weight(graph.edge_chi2(k, model), mu, c2);
                w <= gnc.weight_tolerance || w >= 1.0 - gnc.weight_tolerance
            });
            if binary {
                return Ok((weights, initial, iterations, outer, true));
            }
            mu *= gnc.mu_factor;
        }
        Ok((weights, initial, iterations, gnc.max_outer_iterations, false))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tls_weights_are_continuous_and_graduate() {
        let c2 = 10.0;
        for mu in [0.01, 0.3, 1.0, 7.0, 1e4] {
            let lo = mu / (mu + 1.0) * c2;
            let hi = (mu + 1.0) / mu * c2;
            assert!((tls_weight(lo * (1.0 + 1e-12), mu, c2) - 1.0).abs() < 1e-6);
            assert!(tls_weight(hi * (1.0 - 1e-12), mu, c2) < 1e-6);
            let mid = tls_weight(c2, mu, c2);
            assert!(mid > 0.0 && mid < 1.0);
        }
        // Large mu: truncated least squares, a step at c2.
        assert_eq!(tls_weight(0.999 * c2, 1e6, c2), 1.0);
        assert_eq!(tls_weight(1.001 * c2, 1e6, c2), 0.0);
    }
}
