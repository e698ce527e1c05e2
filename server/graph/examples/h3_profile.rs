use af_graph::load::{load, AnyGraph};
use af_graph::{Optimizer, OptimizerOptions};
use std::time::Instant;
fn opts() -> OptimizerOptions {
    let mut o = OptimizerOptions::default();
    if let Ok(v) = std::env::var("H3_LAMBDA") { o.initial_lambda = v.parse().unwrap(); }
    o
}
fn main() {
    let path = std::env::args().nth(1).unwrap();
    let l = load(std::path::Path::new(&path)).unwrap();
    match l.graph {
        AnyGraph::Se3(g) => {
            for _ in 0..3 {
                let mut g2 = g.clone();
                let mut o = Optimizer::<6>::new(opts());
                let t = Instant::now();
                let r = o.optimize(&mut g2).unwrap();
                println!("{:?} total {:?} sizes {:?}", r, t.elapsed(), o.system_sizes());
                let t = Instant::now();
                let mut g3 = g.clone();
                let r = o.optimize(&mut g3).unwrap();
                println!("warm: iters {} {:?}", r.iterations, t.elapsed());
            }
        }
        AnyGraph::Se2(g) => {
            for _ in 0..2 {
            let mut g2 = g.clone();
            let mut o = Optimizer::<3>::new(opts());
            let r = o.optimize(&mut g2).unwrap();
            println!("{:?} sizes {:?}", r, o.system_sizes());
            }
        }
    }
}
