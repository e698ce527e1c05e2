//! `af-server serve`: runs the fleet link until interrupted (SIGINT or SIGTERM).

use std::path::{Path, PathBuf};
use std::sync::Arc;

use af_common::config::FleetConfig;
use af_map::config::MapperConfig;

use anyhow::Context;
use clap::Args;

use super::{Server, ServerConfig, stats};
use crate::api::{self, ApiState};
use crate::mapping::MappingOptions;
use crate::store::Store;

/// Options of `af-server serve`; each overrides the configuration file's value.
#[derive(Debug, Clone, Args)]
pub struct ServeArgs {
    /// Server configuration (TOML, see configs/server.toml).
    #[arg(long, default_value = "configs/server.toml")]
    pub config: PathBuf,
    /// Endpoint to listen on instead of the configured ones (repeatable), e.g. tls/127.0.0.1:7447.
    #[arg(long)]
    pub listen: Vec<String>,
    /// Folder made by `af-server fleet certs`: its ca.crt, server.crt and server.key instead of the
    /// configured `[zenoh.tls]` files.
    #[arg(long)]
    pub tls_dir: Option<PathBuf>,
    /// Allow plain tcp/ endpoints (no encryption, no identity, no access control): `zenoh.insecure`.
    #[arg(long)]
    pub insecure: bool,
    /// SQLite store file instead of the configured one.
    #[arg(long)]
    pub store: Option<PathBuf>,
    /// Fleet name instead of the configured one.
    #[arg(long)]
    pub fleet: Option<String>,
    /// HTTP API and viewer address instead of the configured one (`[api] listen`), e.g. 0.0.0.0:8080.
    #[arg(long)]
    pub api: Option<String>,
    /// File holding the API's bearer token for uploads (instead of `[api] token` or `token_file`), e.g. a
    /// compose secret: /run/secrets/af_api_token.
    #[arg(long)]
    pub api_token_file: Option<PathBuf>,
    /// Fleet file (`fleet.toml`): its robots' ground truth for the ATE endpoints, and their start poses
    /// when it says `known_starts = true` (instead of `[api] fleet`).
    #[arg(long)]
    pub fleet_file: Option<PathBuf>,
    /// Place-recognition vocabulary.
    #[arg(long, default_value = "configs/vocab/orb.afv")]
    pub vocab: PathBuf,
    /// Mapping configuration (default: configs/mapping.toml when present, else the built-in defaults,
    /// which are the same).
    #[arg(long)]
    pub mapping: Option<PathBuf>,
    /// Run only the fleet link (no mapping, no corrections).
    #[arg(long)]
    pub no_mapping: bool,
}

impl ServeArgs {
    /// The configuration file with the command-line overrides applied and checked.
    pub fn load(&self) -> anyhow::Result<ServerConfig> {
        let mut config: ServerConfig = af_common::config::load(&self.config)?;
        if !self.listen.is_empty() {
            config.zenoh.listen = self.listen.clone();
        }
        if let Some(d) = &self.tls_dir {
            config.zenoh.tls = af_common::link::TlsFiles::for_server(d);
        }
        if self.insecure {
            config.zenoh.insecure = true;
        }
        if let Some(s) = &self.store {
            config.store.path = s.clone();
        }
        if let Some(f) = &self.fleet {
            config.fleet = f.clone();
        }
        if let Some(a) = &self.api {
            config.api.listen = a.clone();
        }
        if let Some(f) = &self.fleet_file {
            config.api.fleet = Some(f.clone());
        }
        if let Some(f) = &self.api_token_file {
            config.api.token = None;
            config.api.token_file = Some(f.clone());
        }
        af_common::config::Validate::validate(&config)
            .map_err(|(key, reason)| anyhow::anyhow!("{}: {key}: {reason}", self.config.display()))?;
        // Checked again: the token read from the file obeys the same rules as one written in the file.
        config.api.read_token_file()?;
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
    if let Some(w) = config.zenoh.insecure_warning() {
        eprintln!("af-server: {w}");
    }
    // Everything slow or fallible comes before the link starts, so that "ready" follows at once and a
    // restarted server does not ingest for long before saying so.
    let mapping = if args.no_mapping {
        None
    } else {
        Some(crate::mapping::prepare(&args.vocab, mapping_options(args, &config)?).context("preparing the mapping")?)
    };
    let api_parts = if config.api.enabled {
        let listener =
            api::bind(&config.api.listen).with_context(|| format!("binding the HTTP API to {}", config.api.listen))?;
        Some((listener, ApiState::from_config(&config)?))
    } else {
        None
    };
    let server = Arc::new(Server::start(&config).context("starting the server link")?);
    let snapshots = api_parts.as_ref().map(|(_, s)| s.snapshots()).unwrap_or_default();
    let api = match api_parts {
        Some((listener, state)) => Some(api::spawn(listener, state.with_live(server.clone()))?),
        None => None,
    };
    let mapper = match mapping {
        Some(m) => Some(m.start(server.clone(), snapshots).context("starting the mapping")?),
        None => None,
    };
    let stored = Store::open_read_only(server.store_path())?.keyframe_count(None)?;
    // Tests and scripts wait for this line.
    af_common::outln!(
        "af-server ready: fleet {} listening on {} store {} ({stored} keyframes) api {} mapping {}",
        config.fleet,
        config.zenoh.listen.join(","),
        config.store.path.display(),
        api.as_ref().map_or("off".to_string(), |a| format!("http://{}/", a.local_addr())),
        if mapper.is_some() { "on" } else { "off" }
    );
    wait_for_signal()?;
    // The API and the mapping hold the server; stop them first so it can shut down cleanly.
    if let Some(a) = api {
        a.shutdown()?;
    }
    if let Some(m) = mapper {
        m.shutdown();
    }
    let totals = server.stats();
    let server = Arc::try_unwrap(server).map_err(|_| anyhow::anyhow!("the server is still in use at shutdown"))?;
    server.shutdown()?;
    let robots: std::collections::BTreeSet<String> = totals.records().into_iter().map(|r| r.robot).collect();
    for robot in robots {
        let c = totals.robot(&robot);
        let get = |name: &str| c.get(name).copied().unwrap_or_default();
        af_common::outln!(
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

/// The mapping's configuration, and the known starts of the fleet file (if it declares them).
fn mapping_options(args: &ServeArgs, config: &ServerConfig) -> anyhow::Result<MappingOptions> {
    let default = Path::new("configs/mapping.toml");
    let mapper = match &args.mapping {
        Some(p) => MapperConfig::load(p).with_context(|| format!("loading {}", p.display()))?,
        None if default.is_file() => {
            MapperConfig::load(default).with_context(|| format!("loading {}", default.display()))?
        }
        None => MapperConfig::default(),
    };
    let mut options = MappingOptions { config: mapper, ..MappingOptions::default() };
    if let Some(path) = &config.api.fleet {
        let file = if path.is_dir() { path.join(af_common::dataset::FLEET_FILE) } else { path.clone() };
        let fleet: FleetConfig = af_common::config::load(&file)?;
        if fleet.known_starts {
            for r in &fleet.robots {
                if let Some(start) = &r.start {
                    options.known_starts.insert(r.id.clone(), start.to_isometry());
                }
            }
        }
    }
    Ok(options)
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
