//! af-eval: trajectory evaluation (ATE and RPE, translation part, metres) with evo's definitions.
//!
//! ```text
//! af-eval ate --gt GT.txt --est EST.txt [--align se3|sim3|none] [--max-dt SECONDS] [--offset SECONDS] [--json]
//! af-eval rpe --gt GT.txt --est EST.txt [--delta FRAMES] [--all-pairs] [--align ...] [--max-dt ...] [--json]
//! ```
//! Prints one line `ate rmse=R mean=M median=D std=S min=A max=B pairs=N` (or `rpe ...`), or with `--json`
//! one JSON object with those keys. Errors go to stderr as `af-eval: error: ...` with exit code 2.

use af_common::metrics::{self, Alignment, EvalOptions, Evaluation, RpeOptions};
use af_common::tum::{self, DEFAULT_MAX_DIFF};
use anyhow::{Context, Result};
use clap::{Args, Parser, Subcommand};
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Parser)]
#[command(name = "af-eval", version, about = "Trajectory error metrics (ATE, RPE) as evo defines them")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Absolute trajectory error (evo_ape, translation part).
    Ate(Common),
    /// Relative pose error (evo_rpe, translation part).
    Rpe {
        #[command(flatten)]
        common: Common,
        /// Index distance of the pose pairs, in frames of the associated sequence.
        #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..))]
        delta: u64,
        /// Use every pair (i, i + delta) instead of non-overlapping consecutive pairs (evo --all_pairs).
        #[arg(long)]
        all_pairs: bool,
    },
}

#[derive(Args)]
struct Common {
    /// Ground-truth TUM trajectory.
    #[arg(long)]
    gt: PathBuf,
    /// Estimated TUM trajectory.
    #[arg(long)]
    est: PathBuf,
    /// Alignment of the estimate to the ground truth: se3 (evo -a), sim3 (evo -as) or none.
    #[arg(long, default_value = "se3")]
    align: Alignment,
    /// Maximum timestamp difference for association, seconds (evo --t_max_diff).
    #[arg(long, default_value_t = DEFAULT_MAX_DIFF)]
    max_dt: f64,
    /// Time offset added to the estimate's timestamps, seconds (evo --t_offset).
    #[arg(long, default_value_t = 0.0, allow_negative_numbers = true)]
    offset: f64,
    /// Print one JSON object instead of the text line.
    #[arg(long)]
    json: bool,
}

impl Common {
    fn options(&self) -> EvalOptions {
        EvalOptions { align: self.align, max_diff: self.max_dt, offset: self.offset }
    }

    fn load(&self) -> Result<(tum::Trajectory, tum::Trajectory)> {
        let gt = tum::read_tum(&self.gt).context("reading the ground truth (--gt)")?;
        let est = tum::read_tum(&self.est).context("reading the estimate (--est)")?;
        Ok((gt, est))
    }
}

fn report(metric: &str, common: &Common, eval: &Evaluation, delta: Option<u64>) -> String {
    let s = &eval.stats;
    if common.json {
        let mut obj = serde_json::json!({
            "metric": metric,
            "align": common.align.as_str(),
            "max_dt": common.max_dt,
            "rmse": s.rmse,
            "mean": s.mean,
            "median": s.median,
            "std": s.std,
            "min": s.min,
            "max": s.max,
            "pairs": s.pairs,
            "scale": eval.alignment.scale,
        });
        if let Some(d) = delta {
            obj["delta"] = d.into();
        }
        obj.to_string()
    } else {
        format!(
            "{metric} rmse={:.9} mean={:.9} median={:.9} std={:.9} min={:.9} max={:.9} pairs={}",
            s.rmse, s.mean, s.median, s.std, s.min, s.max, s.pairs
        )
    }
}

fn run(cli: Cli) -> Result<String> {
    match cli.command {
        Command::Ate(common) => {
            let (gt, est) = common.load()?;
            let eval = metrics::ate(&gt, &est, &common.options()).context("computing ATE")?;
            Ok(report("ate", &common, &eval, None))
        }
        Command::Rpe { common, delta, all_pairs } => {
            let (gt, est) = common.load()?;
            let delta_frames = usize::try_from(delta).context("--delta is too large")?;
            let opts = RpeOptions { eval: common.options(), delta: delta_frames, all_pairs };
            let eval = metrics::rpe(&gt, &est, &opts).context("computing RPE")?;
            Ok(report("rpe", &common, &eval, Some(delta)))
        }
    }
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    af_common::cli::exit_code("af-eval", run(cli).map(|line| af_common::outln!("{line}")))
}
