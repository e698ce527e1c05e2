//! af-agent: the robot side of AcousticFusion. Subcommands run the live agent, dataset replay and the
//! offline tools; each lives in its own module.

mod eval_masks_cmd;
mod run_cmd;
mod ssl_cmd;
mod vo_cmd;

use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Offline sound source localisation of a multi-channel WAV: peaks (and optionally weights) as CSV.
    Ssl(ssl_cmd::SslArgs),
    /// The masks over many generated fleets and seeds (or given fleet folders): ATE, lost frames, recall of
    /// the moving bodies and the static image masked, per scenario and mode.
    EvalMasks(eval_masks_cmd::EvalMasksArgs),
    /// Throughput of the SSL pipeline on one thread on a generated 7-channel broadband signal.
    SslBench(ssl_cmd::SslBenchArgs),
    /// Offline masked RGB-D odometry of a dataset folder: T_odom_cam per frame (TUM) and a summary line.
    Vo(vo_cmd::VoArgs),
    /// Tracking throughput on one thread at 640x480 (optionally with SSL on another), against OpenCV ORB.
    VoBench(vo_cmd::VoBenchArgs),
    /// The live agent on a recorded dataset: masked odometry, keyframes and poses to the server, peers
    /// masked from the server's fleet state.
    Run(run_cmd::RunArgs),
    /// Stream synthetic keyframes and poses to the server through the fleet link (durable outbox).
    Stream(af_agent::link::stream::StreamArgs),
}

fn main() -> std::process::ExitCode {
    let result = match Cli::parse().command {
        Command::Ssl(args) => ssl_cmd::run(&args),
        Command::SslBench(args) => ssl_cmd::bench(&args),
        Command::EvalMasks(args) => eval_masks_cmd::run(&args),
        Command::Vo(args) => vo_cmd::run(&args),
        Command::VoBench(args) => vo_cmd::bench(&args),
        Command::Run(args) => run_cmd::run(&args),
        Command::Stream(args) => af_agent::link::stream::run(&args),
    };
    af_common::cli::exit_code("af-agent", result)
}
