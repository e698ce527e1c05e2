//! Criterion benchmark of the optimiser on the public benchmark graphs (skipped when AF_DATA is absent).
//!
//! Each sample loads nothing: it copies the graph at its initial guess and runs Levenberg-Marquardt to
//! convergence, single-threaded, so the figures compare with `bench/gtsam_compare.sh`. A fresh optimiser per
//! sample includes the ordering and symbolic analysis; the `warm` variants reuse the optimiser's symbolic
//! factorisation, as the server does when it optimises again after new edges.

use std::hint::black_box;

use af_graph::load::{AnyGraph, load};
use af_graph::{GraphPose, Optimizer, OptimizerOptions, PoseGraph};
use criterion::{Criterion, criterion_group, criterion_main};

fn bench_graph<P: GraphPose<D>, const D: usize>(c: &mut Criterion, name: &str, graph: &PoseGraph<P, D>) {
    let options = OptimizerOptions::default();
    c.bench_function(&format!("lm/{name}"), |b| {
        b.iter(|| {
            let mut g = graph.clone();
            let mut opt = Optimizer::<D>::new(options);
            black_box(opt.optimize(&mut g).expect("optimises"))
        })
    });
    let mut warm = Optimizer::<D>::new(options);
    c.bench_function(&format!("lm-warm-symbolic/{name}"), |b| {
        b.iter(|| {
            let mut g = graph.clone();
            black_box(warm.optimize(&mut g).expect("optimises"))
        })
    });
}

fn benchmarks(c: &mut Criterion) {
    for name in ["sphere2500", "parking-garage", "M3500", "intel", "smallGrid3D"] {
        let Some(path) = af_common::data::data_path(format!("posegraph/{name}.g2o")) else {
            continue;
        };
        match load(&path).expect("benchmark graph loads").graph {
            AnyGraph::Se3(g) => bench_graph(c, name, &g),
            AnyGraph::Se2(g) => bench_graph(c, name, &g),
        }
    }
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(10).warm_up_time(std::time::Duration::from_secs(1));
    targets = benchmarks
}
criterion_main!(benches);
