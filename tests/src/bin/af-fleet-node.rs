//! One fleet-link node per process, for the integration tests: `serve` is `af-server serve`, `stream` is
//! `af-agent stream` (both call the same library functions as those binaries).

use clap::Parser;

#[derive(Parser)]
#[command(about = "Fleet-link server or streaming agent for the integration tests")]
enum Node {
    /// Run the server link (as `af-server serve`).
    Serve(af_server::ingest::serve::ServeArgs),
    /// Stream synthetic keyframes (as `af-agent stream`).
    Stream(af_agent::link::stream::StreamArgs),
}

fn main() -> anyhow::Result<()> {
    match Node::parse() {
        Node::Serve(args) => af_server::ingest::serve::run(&args),
        Node::Stream(args) => af_agent::link::stream::run(&args),
    }
}
