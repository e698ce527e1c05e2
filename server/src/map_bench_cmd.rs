//! `af-server map-bench`: mapping speed at fleet scale on the synthetic fleet ([`af_map::bench`]): builds a
//! map of `--keyframes` keyframes, then times the loop query, one verification and the incremental
//! optimisation (on the held factor extended by new keyframes) against two baselines of the same run: the
//! same optimisation factorising every time, and the full GNC. Prints one summary line on stdout and a line of context on stderr.

use af_map::bench::{BenchParams, run as run_bench};
use anyhow::Result;

#[derive(clap::Args)]
pub struct MapBenchArgs {
    /// Keyframes in the map when the measurements start.
    #[arg(long, default_value_t = 5000)]
    keyframes: usize,
    /// Seed of the synthetic world and robots.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Robots (unknown starts) sharing the world.
    #[arg(long, default_value_t = 4)]
    robots: usize,
    /// Fresh keyframes queried for the loop-query timing.
    #[arg(long, default_value_t = 200)]
    queries: usize,
    /// Incremental optimisations timed.
    #[arg(long, default_value_t = 20)]
    repetitions: usize,
    /// Print progress on stderr while the map is built.
    #[arg(long)]
    verbose: bool,
}

pub fn run(args: &MapBenchArgs) -> Result<()> {
    let params = BenchParams {
        keyframes: args.keyframes,
        seed: args.seed,
        robots: args.robots,
        queries: args.queries,
        repetitions: args.repetitions,
    };
    let verbose = args.verbose;
    let result = run_bench(&params, &mut |line| {
        if verbose {
            eprintln!("map-bench: {line}");
        }
    })?;
    af_common::outln!("{result}");
    eprintln!("{}", result.context());
    Ok(())
}
