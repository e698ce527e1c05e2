//! `af-server`: the AcousticFusion central server and its offline tools, as a tree of subcommands
//! (`af-server graph optimize ...`).

use std::process::ExitCode;

use clap::{Parser, Subcommand};

mod fleet_cli;
mod graph_cli;
mod map_bench_cmd;
mod map_cli;
mod report_cmd;
mod vocab_cli;

#[derive(Parser)]
#[command(version, about = "AcousticFusion central server and offline tools")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Pose-graph tools (the server's back end, usable on its own).
    Graph {
        #[command(subcommand)]
        command: graph_cli::GraphCommand,
    },
    /// Place-recognition vocabulary tools.
    Vocab {
        #[command(subcommand)]
        command: vocab_cli::VocabCommand,
    },
    /// Fleet administration: the certificates of the link's mutual TLS.
    Fleet {
        #[command(subcommand)]
        command: fleet_cli::FleetCommand,
    },
    /// Run the server's mapping offline on keyframe logs and write trajectories, loops and the map.
    Map(map_cli::MapArgs),
    /// Run the server until interrupted: fleet link (ingest, store), mapping, HTTP API and viewer.
    Serve(af_server::ingest::serve::ServeArgs),
    /// Mapping speed at fleet scale on a synthetic fleet (loop query, verification, incremental optimisation).
    MapBench(map_bench_cmd::MapBenchArgs),
    /// Wait for a running server's map to settle and print its fleet and ATE tables.
    Report(report_cmd::ReportArgs),
    /// Check a running server's /healthz: exits 0 only when its store and ingest work (healthchecks).
    Health(report_cmd::HealthArgs),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Graph { command } => graph_cli::run(command),
        Command::Vocab { command } => vocab_cli::run(command),
        Command::Fleet { command } => fleet_cli::run(command),
        Command::Map(args) => map_cli::run(&args),
        Command::Serve(args) => af_server::ingest::serve::run(&args),
        Command::Report(args) => report_cmd::run(&args),
        Command::Health(args) => report_cmd::health(&args),
        Command::MapBench(args) => map_bench_cmd::run(&args),
    };
    af_common::cli::exit_code("af-server", result)
}
