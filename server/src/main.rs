//! `af-server`: the AcousticFusion central server and its offline tools, as a tree of subcommands
//! (`af-server graph optimize ...`).

use std::process::ExitCode;

use clap::{Parser, Subcommand};

mod graph_cli;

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
    /// Run the server: the fleet link (ingest and store) until interrupted.
    Serve(af_server::ingest::serve::ServeArgs),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Graph { command } => graph_cli::run(command),
        Command::Serve(args) => af_server::ingest::serve::run(&args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("af-server: error: {e:#}");
            ExitCode::from(2)
        }
    }
}
