//! `af-agent eval-masks`: the masks judged over many runs, never one. Fleets are generated with `af-sim` for
//! every scenario and seed asked for (or reused when already there), or given as folders (held-out data); every
//! robot is replayed in every mode, graded against its ground truth and the simulator's dynamic-object masks,
//! and the table gives per scenario and mode the mean, median and worst ATE, lost frames, epochs, the recall of
//! the moving bodies and the share of the static image masked.

use std::fmt::Write as _;
use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::str::FromStr;
use std::sync::Mutex;

use af_agent::fusion::replay::{MaskMode, ReplayOptions, ReplayResult, SCORED_DYNAMIC_FRACTION, replay_dataset};
use af_common::dataset::Fleet;
use af_common::metrics::{EvalOptions, ate};
use anyhow::{Context, Result, bail};

use crate::vo_cmd::{load_config, load_ssl};

#[derive(clap::Args)]
pub struct EvalMasksArgs {
    /// Scenario file to generate fleets from (repeatable), e.g. configs/scenarios/demo.toml.
    #[arg(long)]
    scenario: Vec<PathBuf>,
    /// Seeds of each scenario: `A-B` (inclusive) or a comma-separated list.
    #[arg(long, default_value = "1-10")]
    seeds: SeedList,
    /// Generated fleet folders to evaluate as well (repeatable): held-out scenes, other seeds.
    #[arg(long)]
    fleet: Vec<PathBuf>,
    /// Where generated fleets are kept (`<scenario>-seed<N>`) and reused.
    #[arg(long, default_value = "out/eval-masks")]
    work: PathBuf,
    /// The simulator (default: af-sim next to this executable, else on the PATH).
    #[arg(long)]
    sim: Option<PathBuf>,
    /// Modes to compare, comma-separated.
    #[arg(long, default_value = "none,ssl,auto,oracle", value_delimiter = ',')]
    modes: Vec<MaskMode>,
    /// Replays run at once (default: the number of cores).
    #[arg(long)]
    jobs: Option<usize>,
    /// Every run as a CSV row: scenario, seed, robot, mode, ATE, lost frames, epochs, recall, static masked.
    #[arg(long)]
    csv: Option<PathBuf>,
    /// Write every run's trajectory (TUM, T_odom_cam per frame) here as `<fleet>_<seed>_<robot>_<mode>.txt`.
    #[arg(long)]
    trajectories: Option<PathBuf>,
    /// Odometry configuration (default configs/vo.toml when present, else the built-in values).
    #[arg(long)]
    config: Option<PathBuf>,
    /// SSL constants (default configs/ssl.toml when present, else the built-in values).
    #[arg(long)]
    ssl_config: Option<PathBuf>,
}

/// Seeds, from `A-B` or `a,b,c`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SeedList(pub Vec<u64>);

impl FromStr for SeedList {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        let bad = || format!("bad seed list {s:?} (expected A-B or a,b,c)");
        let seeds: Vec<u64> = if let Some((a, b)) = s.split_once('-') {
            let (a, b): (u64, u64) = (a.trim().parse().map_err(|_| bad())?, b.trim().parse().map_err(|_| bad())?);
            if b < a || b - a > 10_000 {
                return Err(bad());
            }
            (a..=b).collect()
        } else {
            s.split(',').map(|x| x.trim().parse().map_err(|_| bad())).collect::<Result<_, _>>()?
        };
        if seeds.is_empty() { Err(bad()) } else { Ok(Self(seeds)) }
    }
}

/// One robot of one fleet replayed in one mode.
#[derive(Debug, Clone)]
pub struct Run {
    pub scenario: String,
    pub seed: String,
    pub robot: String,
    pub mode: MaskMode,
    pub ate: f64,
    pub lost: usize,
    pub epochs: u32,
    /// Mean share of the moving bodies' pixels masked, over frames where they cover at least 5 % of the image.
    pub recall: f64,
    /// Mean share of the static pixels masked.
    pub static_masked: f64,
    pub mask_ms: f64,
}

impl Run {
    fn of(scenario: &str, seed: &str, robot: &str, mode: MaskMode, r: &ReplayResult) -> Result<Self> {
        let e = ate(&r.ground_truth, &r.trajectory, &EvalOptions::default())
            .with_context(|| format!("ATE of {robot} ({scenario} {seed}, {mode})"))?;
        let scores: Vec<_> = r.frames.iter().filter_map(|f| f.mask_score).collect();
        let seen: Vec<_> = scores.iter().filter(|s| s.dynamic >= SCORED_DYNAMIC_FRACTION).collect();
        let mean = |v: &mut dyn Iterator<Item = f64>, n: usize| if n == 0 { 0.0 } else { v.sum::<f64>() / n as f64 };
        Ok(Self {
            scenario: scenario.into(),
            seed: seed.into(),
            robot: robot.into(),
            mode,
            ate: e.stats.rmse,
            lost: r.lost(),
            epochs: r.epochs(),
            recall: if seen.is_empty() { 1.0 } else { mean(&mut seen.iter().map(|s| s.recall), seen.len()) },
            static_masked: mean(&mut scores.iter().map(|s| s.excess / (1.0 - s.dynamic).max(1e-9)), scores.len()),
            mask_ms: 1e3 * r.mask_seconds / r.frames.len().max(1) as f64,
        })
    }
}

/// The fleets to evaluate: `(scenario name, seed label, fleet folder)`.
fn fleets(args: &EvalMasksArgs) -> Result<Vec<(String, String, PathBuf)>> {
    let mut out = Vec::new();
    if !args.scenario.is_empty() {
        let sim = match &args.sim {
            Some(s) => s.clone(),
            None => std::env::current_exe()
                .ok()
                .and_then(|e| e.parent().map(|d| d.join("af-sim")))
                .filter(|p| p.is_file())
                .unwrap_or_else(|| PathBuf::from("af-sim")),
        };
        for scenario in &args.scenario {
            let name = scenario
                .file_stem()
                .and_then(|s| s.to_str())
                .with_context(|| format!("scenario file name {}", scenario.display()))?
                .to_string();
            for &seed in &args.seeds.0 {
                let dir = args.work.join(format!("{name}-seed{seed}"));
                if !dir.join(af_common::dataset::FLEET_FILE).is_file() {
                    eprintln!("eval-masks: generating {name} seed {seed} into {}", dir.display());
                    generate(&sim, scenario, seed, &dir)?;
                }
                out.push((name.clone(), format!("seed {seed}"), dir));
            }
        }
    }
    for dir in &args.fleet {
        let name = dir.file_name().and_then(|s| s.to_str()).unwrap_or("fleet");
        let (scenario, seed) = split_seed(name);
        out.push((scenario, seed, dir.clone()));
    }
    if out.is_empty() {
        bail!("nothing to evaluate: give --scenario (with --seeds) or --fleet");
    }
    Ok(out)
}

/// A fleet folder's scenario and seed from its name: `talking-3` and `demo-seed3` are seed 3 of `talking` and
/// `demo` (so that seeds of one scene are summarised together); other names are a scenario of their own.
fn split_seed(name: &str) -> (String, String) {
    if let Some((stem, tail)) = name.rsplit_once('-') {
        let digits = tail.strip_prefix("seed").unwrap_or(tail);
        if !stem.is_empty() && !digits.is_empty() && digits.bytes().all(|b| b.is_ascii_digit()) {
            return (stem.to_string(), format!("seed {digits}"));
        }
    }
    (name.to_string(), "-".into())
}

fn generate(sim: &Path, scenario: &Path, seed: u64, dir: &Path) -> Result<()> {
    // Into a temporary name first: an interrupted generation must not be taken for a finished one.
    let partial = dir.with_extension("partial");
    let _ = std::fs::remove_dir_all(&partial);
    let status = Command::new(sim)
        .args(["generate", "--quiet", "--scenario"])
        .arg(scenario)
        .arg("--out")
        .arg(&partial)
        .args(["--seed", &seed.to_string()])
        .status()
        .with_context(|| format!("running {} (give --sim)", sim.display()))?;
    if !status.success() {
        bail!("{} generate --scenario {} --seed {seed} failed ({status})", sim.display(), scenario.display());
    }
    let _ = std::fs::remove_dir_all(dir);
    std::fs::rename(&partial, dir).with_context(|| format!("moving {} to {}", partial.display(), dir.display()))?;
    Ok(())
}

pub fn run(args: &EvalMasksArgs) -> Result<()> {
    if args.modes.is_empty() {
        bail!("--modes is empty");
    }
    let config = load_config(args.config.as_deref())?;
    let ssl = load_ssl(args.ssl_config.as_deref())?;
    let mut jobs = Vec::new();
    for (scenario, seed, dir) in fleets(args)? {
        let fleet = Fleet::open(&dir).with_context(|| format!("opening the fleet {}", dir.display()))?;
        for m in fleet.robots {
            for &mode in &args.modes {
                jobs.push((scenario.clone(), seed.clone(), m.robot.id.clone(), m.dataset.clone(), mode));
            }
        }
    }
    let total = jobs.len();
    let workers = args.jobs.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get())).max(1);
    let queue = Mutex::new(jobs.into_iter().enumerate());
    let runs = Mutex::new(Vec::new());
    let failure: Mutex<Option<anyhow::Error>> = Mutex::new(None);
    std::thread::scope(|s| {
        for _ in 0..workers.min(total) {
            s.spawn(|| {
                loop {
                    let next = queue.lock().map(|mut q| q.next()).unwrap_or(None);
                    let Some((k, (scenario, seed, robot, dataset, mode))) = next else { break };
                    if failure.lock().map(|f| f.is_some()).unwrap_or(true) {
                        break;
                    }
                    let opts = ReplayOptions {
                        mode,
                        config: config.clone(),
                        ssl: ssl.clone(),
                        score_masks: true,
                        ..Default::default()
                    };
                    let result = replay_dataset(&dataset, &opts, &mut af_agent::fusion::NoHooks)
                        .with_context(|| format!("replaying {} in mode {mode}", dataset.dir().display()))
                        .and_then(|r| {
                            if let Some(dir) = &args.trajectories {
                                let name = format!("{scenario}_{seed}_{robot}_{mode}.txt").replace([' ', '+'], "-");
                                let path = dir.join(name);
                                std::fs::create_dir_all(dir)
                                    .and_then(|_| {
                                        af_common::tum::write_tum(&path, &r.trajectory).map_err(std::io::Error::other)
                                    })
                                    .with_context(|| format!("writing {}", path.display()))?;
                            }
                            Run::of(&scenario, &seed, &robot, mode, &r)
                        });
                    match result {
                        Ok(run) => {
                            eprintln!(
                                "eval-masks [{}/{total}] {scenario} {seed} {robot} {mode}: ate {:.4} m, lost {}, \
                                 recall {:.2}, static masked {:.3}",
                                k + 1,
                                run.ate,
                                run.lost,
                                run.recall,
                                run.static_masked
                            );
                            if let Ok(mut r) = runs.lock() {
                                r.push(run);
                            }
                        }
                        Err(e) => {
                            if let Ok(mut f) = failure.lock() {
                                f.get_or_insert(e);
                            }
                        }
                    }
                }
            });
        }
    });
    if let Some(e) = failure.into_inner().ok().flatten() {
        return Err(e);
    }
    let mut runs = runs.into_inner().map_err(|_| anyhow::anyhow!("a replay thread panicked"))?;
    runs.sort_by(|a, b| (&a.scenario, &a.seed, &a.robot).cmp(&(&b.scenario, &b.seed, &b.robot)));
    if let Some(path) = &args.csv {
        write_csv(path, &runs).with_context(|| format!("writing {}", path.display()))?;
    }
    print!("{}", table(&runs, &args.modes));
    std::io::stdout().flush()?;
    Ok(())
}

fn write_csv(path: &Path, runs: &[Run]) -> Result<()> {
    let mut s = String::from("scenario,seed,robot,mode,ate_rmse,lost,epochs,recall,static_masked,mask_ms\n");
    for r in runs {
        writeln!(
            s,
            "{},{},{},{},{:.6},{},{},{:.4},{:.5},{:.3}",
            r.scenario, r.seed, r.robot, r.mode, r.ate, r.lost, r.epochs, r.recall, r.static_masked, r.mask_ms
        )?;
    }
    std::fs::write(path, s)?;
    Ok(())
}

/// The per-scenario tables, and how `auto` compares with `none` run by run where both were evaluated.
pub fn table(runs: &[Run], modes: &[MaskMode]) -> String {
    let mut out = String::new();
    let mut scenarios: Vec<&str> = runs.iter().map(|r| r.scenario.as_str()).collect();
    scenarios.dedup();
    for sc in scenarios {
        let of = |m: MaskMode| runs.iter().filter(|r| r.scenario == sc && r.mode == m).collect::<Vec<_>>();
        let n = of(modes[0]).len();
        let _ = writeln!(out, "\n{sc}: {n} robot runs per mode");
        let _ = writeln!(
            out,
            "{:<18} {:>9} {:>9} {:>9} {:>6} {:>7} {:>7} {:>8} {:>8}",
            "mode", "ate_mean", "ate_med", "ate_worst", "lost", "epochs", "recall", "static", "mask_ms"
        );
        for &m in modes {
            let rs = of(m);
            if rs.is_empty() {
                continue;
            }
            let mut a: Vec<f64> = rs.iter().map(|r| r.ate).collect();
            a.sort_by(f64::total_cmp);
            let k = rs.len() as f64;
            let _ = writeln!(
                out,
                "{:<18} {:>9.4} {:>9.4} {:>9.4} {:>6} {:>7.2} {:>7.3} {:>8.4} {:>8.2}",
                m.to_string(),
                a.iter().sum::<f64>() / k,
                a[a.len() / 2],
                a[a.len() - 1],
                rs.iter().map(|r| r.lost).sum::<usize>(),
                rs.iter().map(|r| r.epochs as f64).sum::<f64>() / k,
                rs.iter().map(|r| r.recall).sum::<f64>() / k,
                rs.iter().map(|r| r.static_masked).sum::<f64>() / k,
                rs.iter().map(|r| r.mask_ms).sum::<f64>() / k,
            );
        }
        // Run by run against `none`: the do-no-harm figure is the worst ratio, not the mean.
        let none = of(MaskMode::NONE);
        for &m in modes.iter().filter(|m| !m.is_none()) {
            let pairs: Vec<(f64, f64)> = of(m)
                .iter()
                .filter_map(|r| none.iter().find(|b| b.seed == r.seed && b.robot == r.robot).map(|b| (r.ate, b.ate)))
                .collect();
            if pairs.is_empty() {
                continue;
            }
            let mean_m = pairs.iter().map(|p| p.0).sum::<f64>() / pairs.len() as f64;
            let mean_n = pairs.iter().map(|p| p.1).sum::<f64>() / pairs.len() as f64;
            let worst = pairs.iter().map(|p| p.0 / p.1.max(1e-9)).fold(0.0, f64::max);
            let _ = writeln!(
                out,
                "{sc}: {m} / none: mean ATE ratio {:.2}, worst run ratio {:.2} over {} runs",
                mean_m / mean_n.max(1e-12),
                worst,
                pairs.len()
            );
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn seed_lists_parse() {
        assert_eq!("1-4".parse::<SeedList>().unwrap().0, vec![1, 2, 3, 4]);
        assert_eq!("7, 9,11".parse::<SeedList>().unwrap().0, vec![7, 9, 11]);
        for bad in ["", "4-1", "a-b", "1,,2", "1-"] {
            assert!(bad.parse::<SeedList>().is_err(), "{bad:?} accepted");
        }
    }

    #[test]
    fn fleet_folders_name_their_scenario_and_seed() {
        assert_eq!(split_seed("talking-3"), ("talking".into(), "seed 3".into()));
        assert_eq!(split_seed("demo-seed10"), ("demo".into(), "seed 10".into()));
        assert_eq!(split_seed("demo"), ("demo".into(), "-".into()));
        assert_eq!(split_seed("my-lab"), ("my-lab".into(), "-".into()));
    }
}
