//! Levenberg-Marquardt and Gauss-Newton on the pose graph.

use std::time::{Duration, Instant};

use crate::GraphError;
use crate::graph::PoseGraph;
use crate::lie::{ErrorModel, GraphPose, Linearization};
use crate::solver::LinearSystem;
use nalgebra::{SMatrix, SVector};

/// Nonlinear least-squares method.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Method {
    /// Damped steps `(H + D) d = -g` with the damping `D` of [`OptimizerOptions::damping`].
    #[default]
    LevenbergMarquardt,
    /// Undamped steps; stops (and keeps the previous estimate) if a step raises the cost.
    GaussNewton,
}

/// Levenberg-Marquardt damping and its schedule.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Damping {
    /// `D = lambda I`; lambda is divided by `factor` after an accepted step and multiplied by it after a
    /// rejected one. With `initial = 1e-5, factor = 10` this is GTSAM's `LevenbergMarquardtParams` default,
    /// so the iterates follow GTSAM's step for step (the linearisation is the same).
    Identity { initial: f64, factor: f64 },
    /// `D = lambda diag(H)` (Marquardt's scale-invariant form; the diagonal clamped to `[1e-6, 1e32]`) with
    /// the gain-ratio update of Nielsen, allowed to fall tenfold after a very good step: pose graphs have weak
    /// directions (long corridors) whose convergence a slowly shrinking damping holds back. For graphs whose
    /// units differ wildly between variables.
    Diagonal { initial: f64 },
}

impl Default for Damping {
    fn default() -> Self {
        Damping::Identity { initial: 1e-5, factor: 10.0 }
    }
}

/// Optimiser settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OptimizerOptions {
    pub method: Method,
    pub error_model: ErrorModel,
    /// Maximum number of linearisations.
    pub max_iterations: usize,
    /// Converged when an accepted step lowers the cost by less than this fraction of it (GTSAM's default
    /// relative tolerance).
    pub relative_decrease: f64,
    /// Converged when the cost falls below this value.
    pub absolute_cost: f64,
    /// Converged when no step component exceeds this (metres / radians).
    pub step_tolerance: f64,
    pub damping: Damping,
    /// Threads for the factorisation; 1 runs sequentially.
    pub threads: usize,
    /// Nodes with which a solve may border the Cholesky factor held from an earlier solve instead of
    /// factorising (see [`Optimizer`], "Extending the held factor"); 0 always factorises.
    pub max_extension: usize,
}

impl Default for OptimizerOptions {
    fn default() -> Self {
        Self {
            method: Method::LevenbergMarquardt,
            error_model: ErrorModel::Geodesic,
            max_iterations: 100,
            relative_decrease: 1e-5,
            absolute_cost: 1e-12,
            step_tolerance: 1e-10,
            damping: Damping::default(),
            threads: 1,
            max_extension: 0,
        }
    }
}

/// Why an optimisation stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Termination {
    /// The relative cost decrease, the step or the cost fell below its tolerance.
    Converged,
    /// `max_iterations` linearisations were done.
    MaxIterations,
    /// No damping gave a cost decrease (the estimate is at a minimum to machine precision).
    NoDecrease,
    /// A Gauss-Newton step raised the cost; the estimate before it was kept.
    CostIncreased,
    /// Nothing to optimise: no free node or no edge.
    Trivial,
}

/// Outcome of one optimisation.
#[derive(Debug, Clone, PartialEq)]
pub struct Report {
    /// Cost `sum w rho(e^T Omega e) / 2` minimised, at the start and at the end.
    pub initial_cost: f64,
    pub final_cost: f64,
    /// Linearisations (accepted iterations).
    pub iterations: usize,
    /// Steps tried and rejected (Levenberg-Marquardt raised its damping).
    pub rejected_steps: usize,
    pub termination: Termination,
    /// True when the sparsity pattern changed and the symbolic factorisation was recomputed.
    pub symbolic_analysis: bool,
    /// True when the steps were taken on the held factor extended by the new nodes and edges (no
    /// factorisation at all; see [`Optimizer`]).
    pub extended: bool,
    pub time: Duration,
}

/// Reusable optimiser: keeps the linear system (pattern, symbolic factorisation, workspace) across calls, so
/// optimising again after adding edges or nodes, or after changing kernels, costs only numeric work until the
/// sparsity pattern changes.
///
/// # Extending the held factor
/// With [`OptimizerOptions::max_extension`] > 0 a solve on a graph that grew since the last factorisation
/// need not factorise at all. The Cholesky factor `M = L L^T` held from the last solve stands for the
/// Hessian of the edges it covered (frozen at that linearisation), and the new nodes and edges border it
/// exactly: with `I` the old free nodes that new edges touch and `N` the new nodes, a step solves
///
/// ```text
/// [ M + P A P^T   P B ] [d_O]     [g_O]
/// [ B^T P^T       C   ] [d_N] = - [g_N]
/// ```
///
/// (`P` selects `I`'s blocks; `A`, `B`, `C` the new edges' Hessian blocks; `g` the exact gradient of every
/// edge at the current poses). `X = L^-1 P` is sparse (forward substitution of a unit block only reaches
/// the supernodes on its path to the root of the elimination tree) and kept per factor and interface node,
/// so a step costs one forward and one backward substitution, `X^T X` for new interface nodes and a dense
/// system of `|I| + |N|` blocks, instead of a symbolic analysis and a numeric factorisation. It is a
/// Gauss-Newton step whose Hessian is exact for the new edges and slightly stale for the old ones (a
/// quasi-Newton step); with the exact gradient successive calls converge to the same optimum. Weights
/// (GNC) may differ from 1 on the new edges only.
///
/// A solve factorises instead when no factor is held, the gauge or the active edges changed, more than
/// `max_extension` nodes would border the factor, or a step does not lower the cost; a step whose cost
/// decrease falls short of a quarter of the predicted one is taken, but the next solve factorises (the
/// frozen Hessian has gone stale).
pub struct Optimizer<const D: usize> {
    pub options: OptimizerOptions,
    system: Option<LinearSystem<D>>,
    analyses: usize,
}

/// Per-edge constant weights (graduated non-convexity) multiply the kernel weights; this floor keeps edges with
/// weight zero in the Hessian (not in the gradient, so the optimum is unchanged) so that a part of the graph held
/// only by rejected edges does not make the system singular.
const HESSIAN_WEIGHT_FLOOR: f64 = 1e-6;

impl<const D: usize> Optimizer<D> {
    pub fn new(options: OptimizerOptions) -> Self {
        Self { options, system: None, analyses: 0 }
    }

    /// Number of times the symbolic factorisation has been computed by this optimiser.
    pub fn symbolic_analyses(&self) -> usize {
        self.analyses
    }

    /// Nonzeros of the Hessian's lower triangle and of its Cholesky factor, once a system has been built.
    pub fn system_sizes(&self) -> Option<(usize, usize)> {
        self.system.as_ref().map(|s| s.sizes())
    }

    /// Optimises the graph's poses in place, starting from the current poses.
    pub fn optimize<P: GraphPose<D>>(&mut self, graph: &mut PoseGraph<P, D>) -> Result<Report, GraphError> {
        self.optimize_weighted(graph, None)
    }

    /// The cost minimised: `sum w_k rho_k(s_k) / 2`.
    pub fn cost<P: GraphPose<D>>(&self, graph: &PoseGraph<P, D>, weights: Option<&[f64]>) -> f64 {
        cost_at(graph, &graph.poses, self.options.error_model, weights)
    }

    /// Up to `max_iterations` steps on the held factor extended by the new nodes and edges; None when the
    /// first one cannot be taken (the caller factorises instead).
    fn extended_steps<P: GraphPose<D>>(
        &mut self,
        graph: &mut PoseGraph<P, D>,
        weights: Option<&[f64]>,
        start: Instant,
    ) -> Result<Option<Report>, GraphError> {
        let mut total: Option<Report> = None;
        for _ in 0..self.options.max_iterations.max(1) {
            let Some(step) = self.extended_step(graph, weights)? else {
                break;
            };
            let converged = step.termination == Termination::Converged
                || step.initial_cost - step.final_cost <= self.options.relative_decrease * step.initial_cost;
            let r = match total.as_mut() {
                Some(r) => {
                    r.iterations += 1;
                    r.final_cost = step.final_cost;
                    r.rejected_steps += step.rejected_steps;
                    r
                }
                None => total.insert(step),
            };
            if converged {
                r.termination = Termination::Converged;
                break;
            }
            r.termination = Termination::MaxIterations;
        }
        if let Some(r) = total.as_mut() {
            r.time = start.elapsed();
        }
        Ok(total)
    }

    /// One step on the held factor bordered by the nodes and edges added since it was computed (see
    /// "Extending the held factor"); None when it cannot apply or would not lower the cost.
    fn extended_step<P: GraphPose<D>>(
        &mut self,
        graph: &mut PoseGraph<P, D>,
        weights: Option<&[f64]>,
    ) -> Result<Option<Report>, GraphError> {
        let max_extension = self.options.max_extension;
        let model = self.options.error_model;
        let Some(system) = self.system.as_mut() else {
            return Ok(None);
        };
        let Some((n_old, e_old)) = system.factored() else {
            return Ok(None);
        };
        let (n_nodes, n_edges) = (graph.num_nodes(), graph.num_edges());
        if n_nodes < n_old || n_edges < e_old || system.n() == 0 {
            return Ok(None);
        }
        // The factor holds each old edge at weight 1, or 0 if it was switched off; only new edges may
        // carry other weights.
        let weight = |k: usize| weights.map_or(1.0, |w| w[k]);
        if (0..e_old).any(|k| weight(k) != if system.is_active(k) { 1.0 } else { 0.0 }) {
            return Ok(None);
        }
        let active: Option<Vec<bool>> = weights.map(|w| w.iter().map(|&x| x > 0.0).collect());
        let fixed = graph.gauge_fixed_over(active.as_deref());
        if fixed[..n_old] != system.fixed()[..n_old] || fixed[n_old..].iter().any(|&f| f) {
            return Ok(None);
        }
        // Extension blocks: interface nodes first, then the new nodes, in order of appearance.
        let mut interface: Vec<usize> = Vec::new();
        let mut block_of: std::collections::HashMap<usize, usize> = Default::default();
        for &(i, j) in &graph.ends[e_old..] {
            for v in [i, j] {
                if v < n_old && !fixed[v] && !block_of.contains_key(&v) {
                    block_of.insert(v, interface.len());
                    interface.push(v);
                }
            }
        }
        let (ni, nn) = (interface.len(), n_nodes - n_old);
        if ni + nn > max_extension {
            return Ok(None);
        }
        for v in n_old..n_nodes {
            block_of.insert(v, ni + (v - n_old));
        }
        let m = (ni + nn) * D;
        let mi = ni * D;
        let n = system.n();

        // Exact gradient of every edge; Hessian blocks of the new edges over the extension blocks.
        let mut g_old = vec![0.0; n];
        let mut g_ext = nalgebra::DVector::<f64>::zeros(m);
        let mut h_ext = nalgebra::DMatrix::<f64>::zeros(m, m);
        let mut add_g = |v: usize, g: &SVector<f64, D>, sign: f64, g_ext: &mut nalgebra::DVector<f64>| {
            if v >= n_old {
                let b = block_of[&v] * D;
                for r in 0..D {
                    g_ext[b + r] += sign * g[r];
                }
            } else if let Some(var) = system.var(v) {
                for r in 0..D {
                    g_old[var * D + r] += sign * g[r];
                }
            }
        };
        let mut initial_cost = 0.0;
        for (k, edge) in graph.edges().iter().enumerate() {
            let (i, j) = graph.ends[k];
            let (lin, omega_e, omega_h, s) = linearize_weighted(graph, k, model, weights);
            initial_cost += 0.5 * weight(k) * edge.kernel.cost(s);
            let (b, adt_b) = lin.gradient_blocks(&omega_e);
            add_g(j, &b, 1.0, &mut g_ext);
            add_g(i, &adt_b, -1.0, &mut g_ext);
            if k < e_old {
                continue;
            }
            let (mj, n_ij, hii) = lin.hessian_blocks(&omega_h);
            let hij = -n_ij;
            let (bi, bj) = (block_of.get(&i).copied(), block_of.get(&j).copied());
            let mut put = |a: usize, b: usize, blk: &SMatrix<f64, D, D>| {
                let mut v = h_ext.fixed_view_mut::<D, D>(a * D, b * D);
                v += blk;
            };
            if let Some(a) = bi {
                put(a, a, &hii);
            }
            if let Some(b) = bj {
                put(b, b, &mj);
            }
            if let (Some(a), Some(b)) = (bi, bj) {
                put(a, b, &hij);
                put(b, a, &hij.transpose());
            }
        }

        // With M = L L^T: u = L^-1 g_O, X = L^-1 P (sparse: the supernodal paths of the interface blocks),
        // P^T M^-1 g_O = X^T u and K = P^T M^-1 P = X^T X.
        let mut u = g_old.clone();
        system.forward(&mut u)?;
        for &v in &interface {
            system.interface_column(v)?;
        }
        let mut kmat = nalgebra::DMatrix::<f64>::zeros(mi, mi);
        for a in 0..ni {
            for b in a..ni {
                let p = system.interface_product(interface[a], interface[b]);
                kmat.fixed_view_mut::<D, D>(a * D, b * D).copy_from(&p);
                if b != a {
                    kmat.fixed_view_mut::<D, D>(b * D, a * D).copy_from(&p.transpose());
                }
            }
        }
        // [I + K A, K B; B^T, C] [s; d_N] = [-P^T M^-1 g_O; -g_N].
        let a_blk = h_ext.view((0, 0), (mi, mi)).into_owned();
        let b_blk = h_ext.view((0, mi), (mi, m - mi)).into_owned();
        let mut lhs = nalgebra::DMatrix::<f64>::zeros(m, m);
        lhs.view_mut((0, 0), (mi, mi)).copy_from(&(nalgebra::DMatrix::<f64>::identity(mi, mi) + &kmat * &a_blk));
        lhs.view_mut((0, mi), (mi, m - mi)).copy_from(&(&kmat * &b_blk));
        lhs.view_mut((mi, 0), (m - mi, mi)).copy_from(&b_blk.transpose());
        lhs.view_mut((mi, mi), (m - mi, m - mi)).copy_from(&h_ext.view((mi, mi), (m - mi, m - mi)));
        let mut rhs = nalgebra::DVector::<f64>::zeros(m);
        for (a, &v) in interface.iter().enumerate() {
            let py = system.interface(v).dot_dense(&u);
            for r in 0..D {
                rhs[a * D + r] = -py[r];
            }
        }
        for r in mi..m {
            rhs[r] = -g_ext[r];
        }
        let sol = if m == 0 {
            rhs
        } else {
            use faer::linalg::solvers::Solve;
            let lu = faer::Mat::<f64>::from_fn(m, m, |i, j| lhs[(i, j)]).partial_piv_lu();
            let x = lu.solve(faer::Mat::<f64>::from_fn(m, 1, |i, _| rhs[i]));
            nalgebra::DVector::<f64>::from_fn(m, |i, _| x[(i, 0)])
        };
        if !sol.iter().all(|v| v.is_finite()) {
            return Ok(None);
        }
        // d_O = -M^-1 (g_O + P w) = -L^-T (u + X w), w = A s + B d_N.
        let w = &a_blk * sol.rows(0, mi) + &b_blk * sol.rows(mi, m - mi);
        for (a, &v) in interface.iter().enumerate() {
            let wa = SVector::<f64, D>::from_fn(|r, _| w[a * D + r]);
            system.interface(v).add_to(&wa, &mut u);
        }
        system.backward(&mut u)?;
        let d_old: Vec<f64> = u.iter().map(|v| -v).collect();
        // Predicted decrease of the quadratic model at its minimiser: -g^T d / 2.
        let mut g_dot_d: f64 = g_old.iter().zip(&d_old).map(|(g, d)| g * d).sum();
        for r in mi..m {
            g_dot_d += g_ext[r] * sol[r];
        }
        let predicted = -0.5 * g_dot_d;
        let candidate: Vec<P> = (0..n_nodes)
            .map(|v| {
                let pose = &graph.poses[v];
                if v >= n_old {
                    let b = block_of[&v] * D;
                    pose.retract(&SVector::<f64, D>::from_fn(|r, _| sol[b + r]))
                } else if let Some(var) = system.var(v) {
                    pose.retract(&SVector::<f64, D>::from_column_slice(&d_old[var * D..(var + 1) * D]))
                } else {
                    *pose
                }
            })
            .collect();
        let new_cost = cost_at(graph, &candidate, model, weights);
        let actual = initial_cost - new_cost;
        if !new_cost.is_finite() {
            return Ok(None);
        }
        if actual < 0.0 {
            // At the optimum to rounding the step cannot lower the cost: keep the poses, nothing to refactor.
            if predicted.abs() <= 1e-12 * initial_cost.max(f64::MIN_POSITIVE) {
                return Ok(Some(Report {
                    initial_cost,
                    final_cost: initial_cost,
                    iterations: 1,
                    rejected_steps: 1,
                    termination: Termination::Converged,
                    symbolic_analysis: false,
                    extended: true,
                    time: Duration::ZERO,
                }));
            }
            // The frozen Hessian has gone stale: factorise afresh.
            system.forget_factor();
            return Ok(None);
        }
        if !(predicted > 0.0 && actual >= 0.25 * predicted) {
            system.forget_factor();
        }
        graph.poses = candidate;
        Ok(Some(Report {
            initial_cost,
            final_cost: new_cost,
            iterations: 1,
            rejected_steps: 0,
            termination: Termination::MaxIterations,
            symbolic_analysis: false,
            extended: true,
            time: Duration::ZERO,
        }))
    }

    pub(crate) fn optimize_weighted<P: GraphPose<D>>(
        &mut self,
        graph: &mut PoseGraph<P, D>,
        weights: Option<&[f64]>,
    ) -> Result<Report, GraphError> {
        let start = Instant::now();
        let opts = self.options;
        if let Some(w) = weights {
            assert_eq!(w.len(), graph.num_edges(), "one weight per edge");
        }
        if opts.max_extension > 0
            && let Some(report) = self.extended_steps(graph, weights, start)?
        {
            return Ok(report);
        }
        // Edges with weight zero (rejected by a robust solve) leave the sparsity pattern: with many wrong long
        // loop closures the fill-in they cause would dominate the cost of every factorisation.
        let active: Vec<bool> = match weights {
            Some(w) => w.iter().map(|&x| x > 0.0).collect(),
            None => vec![true; graph.num_edges()],
        };
        let fixed = graph.gauge_fixed_over(Some(&active));
        let rebuilt =
            LinearSystem::update(&mut self.system, &graph.ends, active, fixed, graph.revision(), opts.threads)?;
        self.analyses += usize::from(rebuilt);
        let system = self.system.as_mut().expect("system was just built");
        let initial_cost = cost_at(graph, &graph.poses, opts.error_model, weights);
        let mut report = Report {
            initial_cost,
            final_cost: initial_cost,
            iterations: 0,
            rejected_steps: 0,
            termination: Termination::Trivial,
            symbolic_analysis: rebuilt,
            extended: false,
            time: Duration::ZERO,
        };
        if system.n() == 0 || graph.num_edges() == 0 {
            report.time = start.elapsed();
            return Ok(report);
        }
        let mut cost = initial_cost;
        let (mut lambda, relative) = match (opts.method, opts.damping) {
            (Method::GaussNewton, _) => (0.0, false),
            (Method::LevenbergMarquardt, Damping::Identity { initial, .. }) => (initial, false),
            (Method::LevenbergMarquardt, Damping::Diagonal { initial }) => (initial, true),
        };
        let mut nu = 2.0;
        let mut candidate: Vec<P> = graph.poses.clone();
        report.termination = Termination::MaxIterations;
        'outer: while report.iterations < opts.max_iterations {
            if cost <= opts.absolute_cost {
                report.termination = Termination::Converged;
                break;
            }
            assemble(system, graph, opts.error_model, weights);
            report.iterations += 1;
            if system.gradient_norm_max() == 0.0 {
                report.termination = Termination::Converged;
                break;
            }
            loop {
                // Some(cost change) for a step worth taking; None for a failed factorisation or a rejected step,
                // which is retried with more damping.
                let step = if system.solve(lambda, relative) {
                    let mut max_step = 0.0f64;
                    for (n, pose) in graph.poses.iter().enumerate() {
                        candidate[n] = match system.var(n) {
                            Some(v) => {
                                let d = system.step_of(v);
                                max_step = max_step.max(d.amax());
                                pose.retract(&d)
                            }
                            None => *pose,
                        };
                    }
                    let new_cost = cost_at(graph, &candidate, opts.error_model, weights);
                    let predicted = system.predicted_decrease();
                    let actual = cost - new_cost;
                    if opts.method == Method::GaussNewton {
                        if new_cost.is_nan() || new_cost > cost {
                            report.termination = Termination::CostIncreased;
                            break 'outer;
                        }
                        Some((new_cost, actual, max_step))
                    } else if actual.is_nan() || actual <= 0.0 || predicted <= 0.0 {
                        if max_step <= opts.step_tolerance {
                            report.termination = Termination::Converged;
                            break 'outer;
                        }
                        None
                    } else {
                        match opts.damping {
                            Damping::Identity { factor, .. } => lambda /= factor,
                            Damping::Diagonal { .. } => {
                                let rho = actual / predicted;
                                lambda *= (0.1f64).max(1.0 - (2.0 * rho - 1.0).powi(3));
                                nu = 2.0;
                            }
                        }
                        lambda = lambda.max(1e-12);
                        Some((new_cost, actual, max_step))
                    }
                } else if opts.method == Method::GaussNewton && lambda == 0.0 {
                    // Rank-deficient Gauss-Newton system: the smallest damping that makes it solvable.
                    lambda = 1e-12;
                    continue;
                } else {
                    None
                };
                let Some((new_cost, actual, max_step)) = step else {
                    report.rejected_steps += 1;
                    if opts.method == Method::GaussNewton || !raise(opts.damping, &mut lambda, &mut nu) {
                        report.termination = Termination::NoDecrease;
                        break 'outer;
                    }
                    continue;
                };
                std::mem::swap(&mut graph.poses, &mut candidate);
                let previous = cost;
                cost = new_cost;
                if actual <= opts.relative_decrease * previous || max_step <= opts.step_tolerance {
                    report.termination = Termination::Converged;
                    break 'outer;
                }
                break;
            }
        }
        report.final_cost = cost;
        report.time = start.elapsed();
        Ok(report)
    }
}

/// Raises the damping after a failed or rejected step; false once it is hopelessly large.
fn raise(damping: Damping, lambda: &mut f64, nu: &mut f64) -> bool {
    match damping {
        Damping::Identity { factor, .. } => *lambda *= factor,
        Damping::Diagonal { .. } => {
            *lambda *= *nu;
            *nu *= 2.0;
        }
    }
    *lambda <= 1e32
}

fn edge_weight(kernel_weight: f64, weights: Option<&[f64]>, k: usize) -> f64 {
    weights.map_or(1.0, |w| w[k]) * kernel_weight
}

/// `sum w_k rho_k(s_k) / 2` at the given poses.
fn cost_at<P: GraphPose<D>, const D: usize>(
    graph: &PoseGraph<P, D>,
    poses: &[P],
    model: ErrorModel,
    weights: Option<&[f64]>,
) -> f64 {
    let mut total = 0.0;
    for (k, edge) in graph.edges().iter().enumerate() {
        let (i, j) = graph.ends[k];
        let e = P::error(model, &graph.z_inv[k], &poses[i], &poses[j]);
        let s = (e.transpose() * edge.information * e)[(0, 0)];
        total += weights.map_or(1.0, |w| w[k]) * edge.kernel.cost(s);
    }
    0.5 * total
}

/// Linearises every edge at the graph's poses into the system (reweighted by kernels and weights).
fn assemble<P: GraphPose<D>, const D: usize>(
    system: &mut LinearSystem<D>,
    graph: &PoseGraph<P, D>,
    model: ErrorModel,
    weights: Option<&[f64]>,
) {
    system.clear();
    for k in 0..graph.num_edges() {
        if !system.is_active(k) {
            continue;
        }
        let (lin, omega_e, omega_h, _) = linearize_weighted(graph, k, model, weights);
        system.add_edge(k, &lin, &omega_e, &omega_h);
    }
}

/// Edge `k` linearised at the graph's poses with its kernel and external weight `w`: the linearisation,
/// `w Omega e`, the Hessian's information `max(w, floor) Omega`, and the squared error `e^T Omega e`.
fn linearize_weighted<P: GraphPose<D>, const D: usize>(
    graph: &PoseGraph<P, D>,
    k: usize,
    model: ErrorModel,
    weights: Option<&[f64]>,
) -> (Linearization<D>, SVector<f64, D>, SMatrix<f64, D, D>, f64) {
    let edge = &graph.edges()[k];
    let (i, j) = graph.ends[k];
    let lin = P::linearize(model, &graph.z_inv[k], &graph.poses[i], &graph.poses[j]);
    let omega_e = edge.information * lin.error;
    let s = lin.error.dot(&omega_e);
    let w = edge_weight(edge.kernel.weight(s), weights, k);
    let omega_h = edge.information * w.max(HESSIAN_WEIGHT_FLOOR);
    (lin, omega_e * w, omega_h, s)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::graph::{Edge, PoseGraph2, PoseGraph3};
    use crate::key::NodeKey;
    use nalgebra::{Isometry2, Isometry3, Matrix3, Matrix6, Translation3, UnitQuaternion, Vector2, Vector3};

    fn k(seq: u64) -> NodeKey {
        NodeKey::new(0, 0, seq)
    }

    /// A square loop with a perturbed initial guess: consistent measurements, so the optimum costs zero.
    fn square3() -> PoseGraph3 {
        let mut g = PoseGraph3::new();
        let step = Isometry3::from_parts(
            Translation3::new(1.0, 0.0, 0.0),
            UnitQuaternion::from_scaled_axis(Vector3::new(0.0, 0.0, std::f64::consts::FRAC_PI_2)),
        );
        let mut truth = Isometry3::identity();
        for i in 0..4 {
            let noise = Isometry3::from_parts(
                Translation3::new(0.1 * i as f64, -0.05, 0.02),
                UnitQuaternion::from_scaled_axis(Vector3::new(0.03, -0.02, 0.1 * i as f64)),
            );
            g.add_node(k(i), truth * noise).unwrap();
            truth *= step;
        }
        for i in 0..4 {
            g.add_edge(Edge::new(k(i), k((i + 1) % 4), step, Matrix6::identity() * 100.0)).unwrap();
        }
        g
    }

    #[test]
    fn consistent_loop_converges_to_zero_cost_with_every_method_damping_and_model() {
        let methods = [
            (Method::LevenbergMarquardt, Damping::default()),
            (Method::LevenbergMarquardt, Damping::Diagonal { initial: 1e-4 }),
            (Method::GaussNewton, Damping::default()),
        ];
        for (method, damping) in methods {
            for model in [ErrorModel::Geodesic, ErrorModel::G2o] {
                let mut g = square3();
                let opts = OptimizerOptions { method, damping, error_model: model, ..Default::default() };
                let mut opt = Optimizer::new(opts);
                let r = opt.optimize(&mut g).unwrap();
                assert!(r.initial_cost > 1.0);
                assert!(r.final_cost < 1e-12, "{method:?} {damping:?} {model:?}: {r:?}");
                assert_eq!(r.termination, Termination::Converged);
                // The gauge node (smallest key) did not move.
                assert_eq!(*g.pose(k(0)).unwrap(), square3().poses()[0]);
            }
        }
    }

    #[test]
    fn warm_restart_reuses_the_symbolic_factorisation() {
        let mut g = square3();
        let mut opt = Optimizer::new(OptimizerOptions::default());
        let r1 = opt.optimize(&mut g).unwrap();
        assert!(r1.symbolic_analysis);
        // A second measurement parallel to an existing edge keeps the pattern.
        let z = Isometry3::from_parts(
            Translation3::new(1.05, 0.0, 0.0),
            UnitQuaternion::from_scaled_axis(Vector3::new(0.0, 0.0, std::f64::consts::FRAC_PI_2)),
        );
        g.add_edge(Edge::new(k(1), k(2), z, Matrix6::identity() * 100.0)).unwrap();
        let r2 = opt.optimize(&mut g).unwrap();
        assert!(!r2.symbolic_analysis);
        assert_eq!(opt.symbolic_analyses(), 1);
        assert!(r2.initial_cost > 0.1 && r2.final_cost < r2.initial_cost);
        // A new node changes the pattern; the optimum of the old part is the warm start.
        let p3 = *g.pose(k(3)).unwrap();
        g.add_node(k(4), p3).unwrap();
        g.add_edge(Edge::new(k(3), k(4), z, Matrix6::identity() * 100.0)).unwrap();
        let r3 = opt.optimize(&mut g).unwrap();
        assert!(r3.symbolic_analysis);
        assert_eq!(opt.symbolic_analyses(), 2);
        assert!((r3.final_cost - r2.final_cost).abs() < 1e-9 * r2.final_cost.max(1.0));
    }

    #[test]
    fn disconnected_components_each_get_a_gauge() {
        let mut g = PoseGraph2::new();
        let z = Isometry2::new(Vector2::new(1.0, 0.0), 0.1);
        for (robot, offset) in [(0u32, 0.0), (1, 10.0)] {
            for s in 0..5u64 {
                let key = NodeKey::new(robot, 0, s);
                g.add_node(key, Isometry2::new(Vector2::new(offset + s as f64 * 1.1, 0.3), 0.0)).unwrap();
                if s > 0 {
                    g.add_edge(Edge::new(NodeKey::new(robot, 0, s - 1), key, z, Matrix3::identity())).unwrap();
                }
            }
        }
        let mut opt = Optimizer::new(OptimizerOptions::default());
        let r = opt.optimize(&mut g).unwrap();
        assert!(r.final_cost < 1e-12, "{r:?}");
        assert_eq!(g.pose(NodeKey::new(1, 0, 0)).unwrap().translation.x, 10.0);
    }
}
