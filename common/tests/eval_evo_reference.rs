//! ATE / RPE on real TUM RGB-D trajectories against golden values computed by evo.
//!
//! Reference values were made with evo 1.38.1 (PyPI, Python 3.11.7), from the data folder
//! `$AF_DATA/trajectories` (see its README), by
//!
//! ```text
//! evo_ape tum GT EST [-a | -as]      --save_results R.zip --no_warnings
//! evo_rpe tum GT EST [-as | --delta 10 -a] --save_results R.zip --no_warnings
//! ```
//!
//! and reading `stats.json` (rmse, mean, median, std, min, max) and the length of `error_array.npy`
//! (pairs) from each R.zip; the exact argument lists are in each case's `evo` field below. evo's
//! defaults apply otherwise: `--t_max_diff 0.01`, `--t_offset 0`, translation part, RPE delta 1 frame
//! with consecutive pairs. The tests skip (with a message naming AF_DATA) when the data is absent.

use af_common::data::data_path;
use af_common::metrics::{self, Alignment, ErrorStats, EvalOptions, RpeOptions};
use af_common::tum::read_tum;
use std::path::PathBuf;
use std::process::Command;

/// The issue's requirement. The library and the JSON output actually agree with evo to ~1e-15 m, so they
/// are held to `TIGHT`; the text line has 9 decimals and is held to `TOL`.
const TOL: f64 = 1e-6;
const TIGHT: f64 = 1e-9;

const FR1_GT: &str = "trajectories/freiburg1_xyz-groundtruth.txt";
const FR1_EST: &str = "trajectories/freiburg1_xyz-rgbdslam.txt";
const FR1_MONO: &str = "trajectories/freiburg1_xyz-ORB_kf_mono.txt";
const FR2_GT: &str = "trajectories/fr2_desk_groundtruth.txt";
const FR2_EST: &str = "trajectories/fr2_desk_ORB.txt";
const FR2_MONO: &str = "trajectories/fr2_desk_ORB_kf_mono.txt";

#[derive(Clone, Copy)]
enum Metric {
    Ate,
    /// RPE with this delta in frames.
    Rpe(usize),
}

struct Case {
    /// The evo command that produced the figures (file names relative to `$AF_DATA/trajectories`).
    evo: &'static str,
    gt: &'static str,
    est: &'static str,
    metric: Metric,
    align: Alignment,
    max_diff: f64,
    /// rmse, mean, median, std, min, max as evo printed them, and the pair count.
    stats: [f64; 6],
    pairs: usize,
}

const CASES: &[Case] = &[
    Case {
        evo: "evo_ape tum freiburg1_xyz-groundtruth.txt freiburg1_xyz-rgbdslam.txt -a",
        gt: FR1_GT,
        est: FR1_EST,
        metric: Metric::Ate,
        align: Alignment::Se3,
        max_diff: 0.01,
        stats: [
            0.013470088849733695,
            0.012024498709110232,
            0.011183186775061079,
            0.006070809205890624,
            0.0009550461813178077,
            0.03475954589500904,
        ],
        pairs: 785,
    },
    Case {
        evo: "evo_ape tum freiburg1_xyz-groundtruth.txt freiburg1_xyz-rgbdslam.txt -as",
        gt: FR1_GT,
        est: FR1_EST,
        metric: Metric::Ate,
        align: Alignment::Sim3,
        max_diff: 0.01,
        stats: [
            0.013389384904168217,
            0.011986889624888907,
            0.011133899090810867,
            0.005965744315062322,
            0.000732706705229504,
            0.03484614485226119,
        ],
        pairs: 785,
    },
    Case {
        evo: "evo_ape tum freiburg1_xyz-groundtruth.txt freiburg1_xyz-rgbdslam.txt",
        gt: FR1_GT,
        est: FR1_EST,
        metric: Metric::Ate,
        align: Alignment::None,
        max_diff: 0.01,
        stats: [
            0.020079418378506592,
            0.01806251843069654,
            0.016517756173282168,
            0.008770887660884508,
            0.0012561023047507462,
            0.04328943388403233,
        ],
        pairs: 785,
    },
    Case {
        evo: "evo_ape tum freiburg1_xyz-groundtruth.txt freiburg1_xyz-rgbdslam.txt -a --t_max_diff 0.02",
        gt: FR1_GT,
        est: FR1_EST,
        metric: Metric::Ate,
        align: Alignment::Se3,
        max_diff: 0.02,
        stats: [
            0.013473467769906789,
            0.012029476392023614,
            0.011175751133287538,
            0.006068445557180484,
            0.0009387027206618755,
            0.03472720168113188,
        ],
        pairs: 786,
    },
    Case {
        evo: "evo_rpe tum freiburg1_xyz-groundtruth.txt freiburg1_xyz-rgbdslam.txt",
        gt: FR1_GT,
        est: FR1_EST,
        metric: Metric::Rpe(1),
        align: Alignment::None,
        max_diff: 0.01,
        stats: [
            0.0057643708489283196,
            0.004815609470203964,
            0.004138857799364448,
            0.0031682608343468967,
            0.00017106115346223795,
            0.020865814532329833,
        ],
        pairs: 784,
    },
    Case {
        evo: "evo_rpe tum freiburg1_xyz-groundtruth.txt freiburg1_xyz-rgbdslam.txt --delta 10 -a",
        gt: FR1_GT,
        est: FR1_EST,
        metric: Metric::Rpe(10),
        align: Alignment::Se3,
        max_diff: 0.01,
        stats: [
            0.014610132023888821,
            0.012477076968475921,
            0.011981234060699723,
            0.007601217539196553,
            0.0010349715017427567,
            0.04315386173025472,
        ],
        pairs: 78,
    },
    Case {
        evo: "evo_ape tum fr2_desk_groundtruth.txt fr2_desk_ORB.txt -a",
        gt: FR2_GT,
        est: FR2_EST,
        metric: Metric::Ate,
        align: Alignment::Se3,
        max_diff: 0.01,
        stats: [
            0.008118977562045396,
            0.007491776870216619,
            0.0074146298293173854,
            0.0031290695070394156,
            0.00034963619840638655,
            0.024299593694385224,
        ],
        pairs: 2174,
    },
    Case {
        evo: "evo_ape tum fr2_desk_groundtruth.txt fr2_desk_ORB.txt -as",
        gt: FR2_GT,
        est: FR2_EST,
        metric: Metric::Ate,
        align: Alignment::Sim3,
        max_diff: 0.01,
        stats: [
            0.006123163030157291,
            0.005586197318706158,
            0.005305225075852879,
            0.0025074937707530087,
            0.0001897958096084112,
            0.021476785562787627,
        ],
        pairs: 2174,
    },
    Case {
        evo: "evo_ape tum fr2_desk_groundtruth.txt fr2_desk_ORB.txt",
        gt: FR2_GT,
        est: FR2_EST,
        metric: Metric::Ate,
        align: Alignment::None,
        max_diff: 0.01,
        stats: [
            3.17399354190223,
            2.9496938875994747,
            2.594642464975095,
            1.1719816438389132,
            1.4603442833644174,
            5.066735062280106,
        ],
        pairs: 2174,
    },
    Case {
        evo: "evo_rpe tum fr2_desk_groundtruth.txt fr2_desk_ORB.txt",
        gt: FR2_GT,
        est: FR2_EST,
        metric: Metric::Rpe(1),
        align: Alignment::None,
        max_diff: 0.01,
        stats: [
            0.0034903213747872943,
            0.003038087417500967,
            0.002750288386204023,
            0.0017182456584898947,
            0.00013196900558823892,
            0.01948467892016712,
        ],
        pairs: 2173,
    },
    Case {
        evo: "evo_rpe tum fr2_desk_groundtruth.txt fr2_desk_ORB.txt --delta 10 -a",
        gt: FR2_GT,
        est: FR2_EST,
        metric: Metric::Rpe(10),
        align: Alignment::Se3,
        max_diff: 0.01,
        stats: [
            0.006234649485655027,
            0.00543000592376204,
            0.004879600973947235,
            0.003063639971812557,
            0.000751642811411404,
            0.021287541537058963,
        ],
        pairs: 217,
    },
    Case {
        evo: "evo_ape tum freiburg1_xyz-groundtruth.txt freiburg1_xyz-ORB_kf_mono.txt -as",
        gt: FR1_GT,
        est: FR1_MONO,
        metric: Metric::Ate,
        align: Alignment::Sim3,
        max_diff: 0.01,
        stats: [
            0.00975458189868511,
            0.008218698588816617,
            0.007909070259951356,
            0.005254032881924038,
            0.001876848097027465,
            0.027924001734076016,
        ],
        pairs: 32,
    },
    Case {
        evo: "evo_ape tum freiburg1_xyz-groundtruth.txt freiburg1_xyz-ORB_kf_mono.txt -a",
        gt: FR1_GT,
        est: FR1_MONO,
        metric: Metric::Ate,
        align: Alignment::Se3,
        max_diff: 0.01,
        stats: [
            0.024301632277621017,
            0.022598292987352657,
            0.021090778176947957,
            0.008937923999144289,
            0.005640417727587571,
            0.04273479767682471,
        ],
        pairs: 32,
    },
    Case {
        evo: "evo_rpe tum freiburg1_xyz-groundtruth.txt freiburg1_xyz-ORB_kf_mono.txt -as",
        gt: FR1_GT,
        est: FR1_MONO,
        metric: Metric::Rpe(1),
        align: Alignment::Sim3,
        max_diff: 0.01,
        stats: [
            0.013834917845974076,
            0.01205827516547714,
            0.01114185876756802,
            0.0067825475920548625,
            0.0017835316098131222,
            0.030228647349587433,
        ],
        pairs: 31,
    },
    Case {
        evo: "evo_ape tum fr2_desk_groundtruth.txt fr2_desk_ORB_kf_mono.txt -as",
        gt: FR2_GT,
        est: FR2_MONO,
        metric: Metric::Ate,
        align: Alignment::Sim3,
        max_diff: 0.01,
        stats: [
            0.007729264783424151,
            0.007103615951625692,
            0.007099822211334254,
            0.0030463378840978545,
            0.0012163596984312152,
            0.015688557595242313,
        ],
        pairs: 118,
    },
    Case {
        evo: "evo_ape tum fr2_desk_groundtruth.txt fr2_desk_ORB_kf_mono.txt -a",
        gt: FR2_GT,
        est: FR2_MONO,
        metric: Metric::Ate,
        align: Alignment::Se3,
        max_diff: 0.01,
        stats: [
            0.9390492628342705,
            0.9169908762115201,
            0.9212130012115443,
            0.2023394449295907,
            0.5316000522870523,
            1.4115244420344986,
        ],
        pairs: 118,
    },
    Case {
        evo: "evo_rpe tum fr2_desk_groundtruth.txt fr2_desk_ORB_kf_mono.txt -as",
        gt: FR2_GT,
        est: FR2_MONO,
        metric: Metric::Rpe(1),
        align: Alignment::Sim3,
        max_diff: 0.01,
        stats: [
            0.007069324681400412,
            0.005698826112083079,
            0.004931194320837705,
            0.004183148622186056,
            0.000570140246012192,
            0.035902583751541095,
        ],
        pairs: 117,
    },
];

fn paths(case: &Case) -> Option<(PathBuf, PathBuf)> {
    Some((data_path(case.gt)?, data_path(case.est)?))
}

fn compute(case: &Case, gt: &PathBuf, est: &PathBuf) -> ErrorStats {
    let gt = read_tum(gt).unwrap_or_else(|e| panic!("{e}"));
    let est = read_tum(est).unwrap_or_else(|e| panic!("{e}"));
    let eval = EvalOptions { align: case.align, max_diff: case.max_diff, offset: 0.0 };
    let result = match case.metric {
        Metric::Ate => metrics::ate(&gt, &est, &eval),
        Metric::Rpe(delta) => metrics::rpe(&gt, &est, &RpeOptions { eval, delta, all_pairs: false }),
    };
    result.unwrap_or_else(|e| panic!("{}: {e}", case.evo)).stats
}

fn check(case: &Case, got: [f64; 6], pairs: usize, tol: f64) {
    const NAMES: [&str; 6] = ["rmse", "mean", "median", "std", "min", "max"];
    assert_eq!(pairs, case.pairs, "{}: pair count", case.evo);
    for ((name, g), want) in NAMES.iter().zip(got).zip(case.stats) {
        assert!((g - want).abs() <= tol, "{}: {name} = {g}, evo {want} (diff {:e})", case.evo, g - want);
    }
}

fn run_cases(filter: impl Fn(&Case) -> bool) {
    let mut ran = 0;
    for case in CASES.iter().filter(|c| filter(c)) {
        let Some((gt, est)) = paths(case) else { continue };
        let s = compute(case, &gt, &est);
        check(case, [s.rmse, s.mean, s.median, s.std, s.min, s.max], s.pairs, TIGHT);
        ran += 1;
    }
    assert!(ran > 0, "no case selected");
}

#[test]
fn eval_ate_matches_evo_ape() {
    run_cases(|c| matches!(c.metric, Metric::Ate));
}

#[test]
fn eval_rpe_matches_evo_rpe() {
    run_cases(|c| matches!(c.metric, Metric::Rpe(_)));
}

/// Parses `key=value` fields of af-eval's text line.
fn parse_line(line: &str, metric: &str) -> ([f64; 6], usize) {
    let mut fields = line.split_whitespace();
    assert_eq!(fields.next(), Some(metric), "{line}");
    let kv: std::collections::HashMap<&str, &str> = fields.filter_map(|f| f.split_once('=')).collect();
    let get = |k: &str| -> f64 { kv.get(k).unwrap_or_else(|| panic!("{k} missing in {line}")).parse().unwrap() };
    (["rmse", "mean", "median", "std", "min", "max"].map(get), get("pairs") as usize)
}

#[test]
fn eval_af_eval_binary_matches_evo() {
    let bin = env!("CARGO_BIN_EXE_af-eval");
    // The issue's headline comparisons plus an RPE, through the command line.
    let selected = [
        "freiburg1_xyz-rgbdslam.txt -a",
        "fr2_desk_ORB.txt -a",
        "freiburg1_xyz-ORB_kf_mono.txt -as",
        "fr2_desk_ORB_kf_mono.txt -as",
        "evo_rpe tum fr2_desk_groundtruth.txt fr2_desk_ORB.txt",
    ];
    for suffix in selected {
        let case = CASES.iter().find(|c| c.evo.ends_with(suffix)).expect("selected case exists");
        let Some((gt, est)) = paths(case) else { continue };
        let (sub, delta) = match case.metric {
            Metric::Ate => ("ate", None),
            Metric::Rpe(d) => ("rpe", Some(d)),
        };
        let mut cmd = Command::new(bin);
        cmd.arg(sub).arg("--gt").arg(&gt).arg("--est").arg(&est).args(["--align", case.align.as_str()]);
        if let Some(d) = delta {
            cmd.args(["--delta", &d.to_string()]);
        }
        let out = cmd.output().expect("run af-eval");
        assert!(out.status.success(), "{}: {}", case.evo, String::from_utf8_lossy(&out.stderr));
        let stdout = String::from_utf8(out.stdout).unwrap();
        assert_eq!(stdout.lines().count(), 1, "exactly one line: {stdout}");
        let (stats, pairs) = parse_line(stdout.trim(), sub);
        check(case, stats, pairs, TOL);

        // The JSON form carries the same numbers at full precision.
        let out = cmd.arg("--json").output().expect("run af-eval --json");
        assert!(out.status.success());
        let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        let get = |k: &str| v[k].as_f64().unwrap_or_else(|| panic!("{k} missing in {v}"));
        let stats = ["rmse", "mean", "median", "std", "min", "max"].map(get);
        check(case, stats, v["pairs"].as_u64().unwrap() as usize, TIGHT);
        assert_eq!(v["metric"], sub);
    }
}
