//! `af-server serve`: runs the fleet link until interrupted (SIGINT or SIGTERM).

use std::path::PathBuf;

use anyhow::Context;
use clap::Args;

use super::{Server, ServerConfig, stats};
use crate::store::Store;

/// Options of `af-server serve`; each overrides the configuration file's value.
#[derive(Debug, Clone, Args)]
pub struct ServeArgs {
    /// Server configuration (TOML, see configs/server.toml).
    #[arg(long, default_value = "configs/server.toml")]
    pub config: PathBuf,
    /// Endpoint to listen on instead of the configured ones (repeatable), e.g. tcp/127.0.0.1:7447.
    #[arg(long)]
    pub listen: Vec<String>,
    /// SQLite store file instead of the configured one.
    #[arg(long)]
    pub store: Option<PathBuf>,
    /// Fleet name instead of the configured one.
    #[arg(long)]
    pub fleet: Option<String>,
}

impl ServeArgs {
    /// The configuration file with the command-line overrides applied and checked.
    pub fn load(&self) -> anyhow::Result<ServerConfig> {
        let mut config: ServerConfig = af_common::config::load(&self.config)?;
        if !self.listen.is_empty() {
            config.zenoh.listen = self.listen.clone();
        }
        if let Some(s) = &self.store {
            config.store.path = s.clone();
        }
        if let Some(f) = &self.fleet {
            config.fleet = f.clone();
        }
        af_common::config::Validate::validate(&config)
            .map_err(|(key, reason)| anyhow::anyhow!("{}: {key}: {reason}", self.config.display()))?;
        Ok(config)
    }
}

/// Runs the server link until SIGINT or SIGTERM, then shuts it down cleanly and prints the counters.
pub fn run(args: &ServeArgs) -> anyhow::Result<()> {
    let _ = tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info,zenoh=warn")),
        )
        .with_writer(std::io::stderr)
        .try_init();
    let config = args.load()?;
    let server = Server::start(&config).context("starting the server link")?;
    let stored = Store::open_read_only(server.store_path())?.keyframe_count(None)?;
    // Tests and scripts wait for this line.
    println!(
        "af-server ready: fleet {} listening on {} store {} ({stored} keyframes)",
        config.fleet,
        config.zenoh.listen.join(","),
        config.store.path.display()
    );
    wait_for_signal()?;
    let totals = server.stats();
    server.shutdown()?;
    let robots: std::collections::BTreeSet<String> = totals.records().into_iter().map(|r| r.robot).collect();
    for robot in robots {
        let c = totals.robot(&robot);
        let get = |name: &str| c.get(name).copied().unwrap_or_default();
        println!(
            "robot {robot}: received {} ({} bytes), stored {}, duplicate {}, out of order {}, rejected {}",
            get(stats::RECEIVED).messages,
            get(stats::RECEIVED).bytes,
            get(stats::STORED).messages,
            get(stats::DUPLICATE).messages,
            get(stats::OUT_OF_ORDER).messages,
            totals.rejected_total(&robot).messages,
        );
    }
    Ok(())
}

fn wait_for_signal() -> anyhow::Result<()> {
    let rt = tokio::runtime::Builder::new_current_thread().enable_all().build()?;
    rt.block_on(async {
        let mut term = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())?;
        tokio::select! {
            r = tokio::signal::ctrl_c() => r,
            _ = term.recv() => Ok(()),
        }
    })?;
    Ok(())
}
