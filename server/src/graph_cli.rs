//! `af-server graph ...`: offline pose-graph optimisation, g2o (or Kimera CSV) in, g2o out.

use std::io::Write;
use std::path::PathBuf;
use std::time::Instant;

use af_graph::load::{AnyGraph, LoadedGraph, load};
use af_graph::{
    ErrorModel, GncOptions, GraphPose, Kernel, Method, Optimizer, OptimizerOptions, PoseGraph, kernel::chi2_quantile,
};
use anyhow::Context;
use clap::{Args, Subcommand, ValueEnum};

#[derive(Subcommand)]
pub enum GraphCommand {
    /// Optimise a pose graph and write the optimised poses as g2o.
    ///
    /// Prints `graph nodes=N edges=E initial_chi2=A final_chi2=B iterations=I time_ms=T` (chi2 as g2o
    /// defines it: sum of e^T Omega e over all edges with g2o's error, no kernels), with `rejected=K` for gnc
    /// after one `rejected ...` line per rejected edge, and an `objective ...` line with the cost minimised.
    Optimize(OptimizeArgs),
}

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Robust {
    None,
    Huber,
    Cauchy,
    Gnc,
}

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum MethodArg {
    Lm,
    Gn,
}

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum ErrorArg {
    /// Lie-group logarithm of the edge error (GTSAM's BetweenFactor): GTSAM's optimum.
    Geodesic,
    /// g2o's edge error: minimises the printed chi2 itself.
    G2o,
}

#[derive(Args)]
pub struct OptimizeArgs {
    /// g2o file, folder of per-robot g2o files, or Kimera-Multi CSV folder (robot*/measurements.csv).
    #[arg(long = "in")]
    input: PathBuf,
    /// Output g2o file: the input's vertices (same ids) at their optimised poses, and its edges.
    #[arg(long)]
    out: PathBuf,
    /// Robust treatment of loop closures (odometry edges always stay plain least squares).
    #[arg(long, value_enum, default_value = "none")]
    robust: Robust,
    /// Maximum number of linearisations (gnc: of its final solve; the graduated solves stop after 5 each).
    #[arg(long, default_value_t = 100)]
    max_iters: usize,
    #[arg(long, value_enum, default_value = "lm")]
    method: MethodArg,
    /// Edge error minimised.
    #[arg(long, value_enum, default_value = "geodesic")]
    error: ErrorArg,
    /// Kernel width in squared-error units (e^T Omega e): Huber/Cauchy knee, GNC inlier bound. Default: the
    /// chi-square quantile of the edge dimension, 95 % for Huber/Cauchy, 99 % for gnc.
    #[arg(long)]
    kernel_width: Option<f64>,
    /// Threads for the sparse factorisation (1 = sequential).
    #[arg(long, default_value_t = 1)]
    threads: usize,
}

pub fn run(command: GraphCommand) -> anyhow::Result<()> {
    match command {
        GraphCommand::Optimize(args) => optimize(&args),
    }
}

fn optimize(args: &OptimizeArgs) -> anyhow::Result<()> {
    let mut loaded = load(&args.input).with_context(|| format!("cannot load {}", args.input.display()))?;
    let options = OptimizerOptions {
        method: match args.method {
            MethodArg::Lm => Method::LevenbergMarquardt,
            MethodArg::Gn => Method::GaussNewton,
        },
        error_model: match args.error {
            ErrorArg::Geodesic => ErrorModel::Geodesic,
            ErrorArg::G2o => ErrorModel::G2o,
        },
        max_iterations: args.max_iters,
        threads: args.threads,
        ..OptimizerOptions::default()
    };
    let mut graph = std::mem::replace(&mut loaded.graph, AnyGraph::Se2(PoseGraph::new()));
    let lines = match &mut graph {
        AnyGraph::Se2(g) => run_graph(g, &loaded, args, options)?,
        AnyGraph::Se3(g) => run_graph(g, &loaded, args, options)?,
    };
    loaded.graph = graph;
    loaded.write_g2o(&args.out).with_context(|| format!("cannot write {}", args.out.display()))?;
    // Written, not println!ed, so that a closed pipe is an error report rather than a panic.
    let mut out = std::io::stdout().lock();
    for line in lines {
        writeln!(out, "{line}").context("cannot write to stdout")?;
    }
    Ok(())
}

fn run_graph<P: GraphPose<D>, const D: usize>(
    graph: &mut PoseGraph<P, D>,
    loaded: &LoadedGraph,
    args: &OptimizeArgs,
    options: OptimizerOptions,
) -> anyhow::Result<Vec<String>> {
    let width = |p| args.kernel_width.or_else(|| chi2_quantile(D, p)).unwrap_or(D as f64);
    let kernel = match args.robust {
        Robust::Huber => Some(Kernel::Huber { delta2: width(0.95) }),
        Robust::Cauchy => Some(Kernel::Cauchy { c2: width(0.95) }),
        Robust::None | Robust::Gnc => None,
    };
    if let Some(kernel) = kernel {
        for k in 0..graph.num_edges() {
            if !graph.edges()[k].known_inlier {
                graph.set_edge_kernel(k, kernel);
            }
        }
    }
    let initial_chi2 = graph.chi2(ErrorModel::G2o);
    let mut optimizer = Optimizer::<D>::new(options);
    let start = Instant::now();
    let cpu_start = thread_cpu_ns();
    let (initial_cost, final_cost, iterations, termination, rejected) = if args.robust == Robust::Gnc {
        let gnc = GncOptions { threshold: Some(width(0.99)), ..GncOptions::default() };
        let r = optimizer.optimize_gnc(graph, &gnc)?;
        (r.initial.initial_cost, r.last.final_cost, r.iterations, r.last.termination, Some(r))
    } else {
        let r = optimizer.optimize(graph)?;
        (r.initial_cost, r.final_cost, r.iterations, r.termination, None)
    };
    let time_ms = start.elapsed().as_secs_f64() * 1e3;
    let cpu_ms = match (cpu_start, thread_cpu_ns()) {
        (Some(a), Some(b)) => format!("{:.1}", (b - a) as f64 * 1e-6),
        _ => "unknown".to_string(),
    };
    let final_chi2 = graph.chi2(ErrorModel::G2o);
    let model = match options.error_model {
        ErrorModel::Geodesic => "geodesic",
        ErrorModel::G2o => "g2o",
    };
    let mut lines = vec![format!(
        "objective error={model} initial={initial_cost:.6} final={final_cost:.6} gtsam_error={:.6} \
         termination={termination:?} init={} cpu_ms={cpu_ms}",
        graph.gtsam_error(),
        if loaded.had_vertices { "file" } else { "odometry" },
    )];
    let mut line = format!(
        "graph nodes={} edges={} initial_chi2={initial_chi2:.6} final_chi2={final_chi2:.6} iterations={iterations} time_ms={time_ms:.1}",
        graph.num_nodes(),
        graph.num_edges(),
    );
    if let Some(r) = rejected {
        for &k in &r.rejected {
            let (i, j) = graph.edge_ends(k);
            let src = &loaded.sources[k];
            lines.push(format!(
                "rejected from={} to={} chi2={:.3} source={}:{}",
                graph.key(i),
                graph.key(j),
                graph.edge_chi2(k, options.error_model),
                src.file.display(),
                src.line,
            ));
        }
        line.push_str(&format!(" rejected={}", r.rejected.len()));
    }
    lines.push(line);
    Ok(lines)
}

/// CPU time of the calling thread in nanoseconds (Linux: first field of /proc/thread-self/schedstat). The
/// optimiser runs on this thread (faer sequential), so this is its compute time even on a shared machine.
fn thread_cpu_ns() -> Option<u64> {
    let text = std::fs::read_to_string("/proc/thread-self/schedstat").ok()?;
    text.split_whitespace().next()?.parse().ok()
}
