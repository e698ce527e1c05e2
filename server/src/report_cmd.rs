//! `af-server report`: waits until a running server's map has settled, then prints its per-robot ATE
//! table (per-robot and joint alignments), keyframes, loops and merged maps, as the API serves them.
//! The fleet replay ends with it.

use std::time::{Duration, Instant};

use af_server::api::client::get;
use anyhow::{Result, bail};
use serde_json::Value;

#[derive(clap::Args)]
pub struct ReportArgs {
    /// The server's HTTP API, host:port.
    #[arg(long, default_value = "127.0.0.1:8080")]
    api: String,
    /// Seconds the graph version and keyframe count must stay unchanged to count as settled.
    #[arg(long, default_value_t = 5.0)]
    settle: f64,
    /// Give up waiting for the map to settle after this many seconds (the table is printed anyway).
    #[arg(long, default_value_t = 120.0)]
    timeout: f64,
}

fn graph_state(api: &str) -> Result<(u64, u64)> {
    let g: Value = serde_json::from_str(&get(api, "/api/v1/graph")?)?;
    Ok((g["graph_version"].as_u64().unwrap_or(0), g["keyframes"].as_u64().unwrap_or(0)))
}

pub fn run(args: &ReportArgs) -> Result<()> {
    if !(args.settle >= 0.0 && args.timeout >= 0.0) {
        bail!("--settle and --timeout must be non-negative seconds");
    }
    let start = Instant::now();
    let mut last = graph_state(&args.api)?;
    let mut since = Instant::now();
    while since.elapsed().as_secs_f64() < args.settle {
        if start.elapsed().as_secs_f64() > args.timeout {
            eprintln!("af-server report: the map had not settled after {} s; reporting it as it is", args.timeout);
            break;
        }
        std::thread::sleep(Duration::from_millis(500));
        let now = graph_state(&args.api)?;
        if now != last {
            last = now;
            since = Instant::now();
        }
    }
    let robots: Value = serde_json::from_str(&get(&args.api, "/api/v1/robots")?)?;
    let graph: Value = serde_json::from_str(&get(&args.api, "/api/v1/graph")?)?;
    af_common::outln!("Fleet (graph version {}):", graph["graph_version"]);
    af_common::outln!("{:<16} {:<13} {:>9} {:>7} {:<14}", "robot", "status", "keyframes", "epochs", "merged map");
    for r in robots["robots"].as_array().into_iter().flatten() {
        af_common::outln!(
            "{:<16} {:<13} {:>9} {:>7} {:<14}",
            r["id"].as_str().unwrap_or("?"),
            r["status"].as_str().unwrap_or("?"),
            r["keyframes"].as_u64().unwrap_or(0),
            r["epochs"].as_array().map_or(0, Vec::len),
            r["merged_map"]["label"].as_str().unwrap_or("-"),
        );
    }
    let loops = &graph["loops"];
    af_common::outln!(
        "loops: {} accepted, {} pending, {} rejected by consistency, {} rejected by the graph; merged maps: {}",
        loops["accepted"].as_u64().unwrap_or(0),
        loops["pending"].as_u64().unwrap_or(0),
        loops["rejected_consistency"].as_u64().unwrap_or(0),
        loops["rejected_graph"].as_u64().unwrap_or(0),
        graph["merged_maps"].as_array().map_or(0, Vec::len)
    );
    af_common::outln!("");
    af_common::out!("{}", get(&args.api, "/api/v1/ate?format=text")?);
    Ok(())
}

#[derive(clap::Args)]
pub struct HealthArgs {
    /// The server's HTTP API, host:port.
    #[arg(long, default_value = "127.0.0.1:8080")]
    api: String,
}

/// `af-server health`: prints a running server's `/healthz` answer; succeeds only when it is healthy
/// (store readable, ingest running and committing). Container healthchecks run it, so the image needs
/// no HTTP client of its own.
pub fn health(args: &HealthArgs) -> Result<()> {
    let body = get(&args.api, "/healthz")?;
    af_common::outln!("{}", body.trim_end());
    Ok(())
}
