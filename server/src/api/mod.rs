//! The server's HTTP API (JSON under `/api/v1`, OpenAPI 3 at `/api/v1/openapi.json`), Prometheus
//! metrics, health, and the web viewer at `/`.
//!
//! # Plugging it in
//! ```no_run
//! # use std::sync::Arc;
//! # fn demo(config: &af_server::ingest::ServerConfig, server: Arc<af_server::ingest::Server>) -> anyhow::Result<()> {
//! use af_server::api::{self, ApiState};
//! let state = ApiState::from_config(config)?.with_live(server.clone());
//! let snapshots = state.snapshots(); // hand to the mapper: snapshots.publish(Arc::new(snapshot))
//! let handle = api::spawn(api::bind(&config.api.listen)?, state)?;
//! // ... until interrupted; stop the API before the link so the `Arc<Server>` is unique again:
//! handle.shutdown()?;
//! # Ok(()) }
//! ```
//! The API reads the store through its own read-only connections (one per request), the mapping's
//! latest [`Snapshot`] from a [`SnapshotCell`], and the live link state (who is connected, counters)
//! through a [`LiveSource`]; without one it shows the store's last committed state.

pub mod client;
mod error;
mod handlers;
pub mod openapi;

use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::sync::{Arc, RwLock};
use std::thread::JoinHandle;
use std::time::Duration;

use af_common::tum::Trajectory;
use af_map::snapshot::Snapshot;
use serde::{Deserialize, Serialize};

pub use error::ApiError;
pub use handlers::router;

use crate::eval::GroundTruth;
use crate::ingest::{FleetView, IngestHealth, Server, ServerConfig, Stats};

/// The `[api]` table of `configs/server.toml`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ApiConfig {
    /// Serve the API and viewer at all.
    pub enabled: bool,
    /// Address and port to listen on, e.g. `127.0.0.1:8080` (port 0: any free port).
    pub listen: String,
    /// Bearer token that mutating requests (ground-truth uploads) must present; `None` disables them.
    pub token: Option<String>,
    /// File holding the bearer token (e.g. a container secret under /run/secrets), read at start
    /// instead of `token`; surrounding whitespace is dropped. Relative to the directory the server runs in.
    pub token_file: Option<PathBuf>,
    /// Fleet file (`fleet.toml` or its folder) whose robots' dataset folders hold the ground truth
    /// served and evaluated; relative to the directory the server runs in.
    pub fleet: Option<PathBuf>,
    /// Largest request body accepted (a ground-truth upload), bytes.
    pub max_upload_bytes: usize,
}

impl Default for ApiConfig {
    fn default() -> Self {
        ApiConfig {
            enabled: true,
            listen: "127.0.0.1:8080".into(),
            token: None,
            token_file: None,
            fleet: None,
            max_upload_bytes: 64 << 20,
        }
    }
}

impl ApiConfig {
    /// Reads `token_file` into `token` (and clears it), so the token never has to be written in the
    /// configuration file or on the command line.
    pub fn read_token_file(&mut self) -> std::io::Result<()> {
        if let Some(path) = self.token_file.take() {
            let text = std::fs::read_to_string(&path)
                .map_err(|e| std::io::Error::new(e.kind(), format!("api.token_file {}: {e}", path.display())))?;
            self.token = Some(text.trim().to_string());
        }
        Ok(())
    }

    /// Checks the table; `Err((key, reason))` as [`af_common::config::Validate`] reports it.
    pub fn check(&self) -> Result<(), (String, String)> {
        let err = |key: &str, reason: &str| Err((format!("api.{key}"), reason.to_string()));
        if self.listen.parse::<SocketAddr>().is_err() {
            return err("listen", "must be an IP address and port, e.g. 127.0.0.1:8080 or [::]:8080");
        }
        if let Some(t) = &self.token
            && (t.is_empty() || t.chars().any(|c| c.is_whitespace() || c.is_control()))
        {
            return err("token", "must be non-empty, without spaces or control characters");
        }
        if self.token.is_some() && self.token_file.is_some() {
            return err("token_file", "give either token or token_file, not both");
        }
        if self.max_upload_bytes < 1024 {
            return err("max_upload_bytes", "must be at least 1024");
        }
        Ok(())
    }
}

/// The live state of the fleet link: the ingest [`Server`] in production, a stub in tests.
pub trait LiveSource: Send + Sync {
    fn fleet_view(&self) -> FleetView;
    fn stats(&self) -> Stats;
    /// Whether ingest runs and commits; `None` when the source has no ingest of its own (a stub).
    fn ingest_health(&self) -> Option<IngestHealth> {
        None
    }
}

impl LiveSource for Server {
    fn fleet_view(&self) -> FleetView {
        Server::fleet_view(self)
    }
    fn stats(&self) -> Stats {
        Server::stats(self)
    }
    fn ingest_health(&self) -> Option<IngestHealth> {
        Some(Server::ingest_health(self))
    }
}

/// Where the mapping publishes its latest [`Snapshot`] and the API reads it. Cloning shares the cell.
#[derive(Clone, Default)]
pub struct SnapshotCell(Arc<RwLock<Arc<Snapshot>>>);

impl SnapshotCell {
    pub fn new(snapshot: Snapshot) -> SnapshotCell {
        SnapshotCell(Arc::new(RwLock::new(Arc::new(snapshot))))
    }

    /// Replaces the snapshot; requests already running keep the one they started with.
    pub fn publish(&self, snapshot: impl Into<Arc<Snapshot>>) {
        *self.0.write().unwrap_or_else(|p| p.into_inner()) = snapshot.into();
    }

    pub fn get(&self) -> Arc<Snapshot> {
        self.0.read().unwrap_or_else(|p| p.into_inner()).clone()
    }
}

/// Everything the handlers read. Cheap to clone.
#[derive(Clone)]
pub struct ApiState {
    store_path: Arc<PathBuf>,
    token: Option<Arc<str>>,
    truth: Arc<RwLock<GroundTruth>>,
    snapshots: SnapshotCell,
    live: Option<Arc<dyn LiveSource>>,
    max_upload_bytes: usize,
}

impl ApiState {
    /// State over the store at `store_path` (opened read-only per request), with ground truth and
    /// the upload token (`None`: uploads refused). The snapshot starts empty.
    pub fn new(store_path: impl Into<PathBuf>, truth: GroundTruth, token: Option<String>) -> ApiState {
        ApiState {
            store_path: Arc::new(store_path.into()),
            token: token.map(Arc::from),
            truth: Arc::new(RwLock::new(truth)),
            snapshots: SnapshotCell::default(),
            live: None,
            max_upload_bytes: ApiConfig::default().max_upload_bytes,
        }
    }

    /// State from the server configuration: its store, the `[api]` token and upload limit, and the
    /// ground truth of `[api] fleet` if set.
    pub fn from_config(config: &ServerConfig) -> Result<ApiState, crate::eval::EvalError> {
        let truth = match &config.api.fleet {
            Some(path) => GroundTruth::from_fleet(path)?,
            None => GroundTruth::default(),
        };
        let mut state = ApiState::new(&config.store.path, truth, config.api.token.clone());
        state.max_upload_bytes = config.api.max_upload_bytes;
        Ok(state)
    }

    /// Reads connection status and counters from the running link.
    pub fn with_live(mut self, live: Arc<dyn LiveSource>) -> ApiState {
        self.live = Some(live);
        self
    }

    /// Shares an existing snapshot cell (e.g. one the mapper already publishes into).
    pub fn with_snapshots(mut self, snapshots: SnapshotCell) -> ApiState {
        self.snapshots = snapshots;
        self
    }

    pub fn with_max_upload_bytes(mut self, bytes: usize) -> ApiState {
        self.max_upload_bytes = bytes;
        self
    }

    /// The cell the mapping publishes snapshots into.
    pub fn snapshots(&self) -> SnapshotCell {
        self.snapshots.clone()
    }

    pub fn store_path(&self) -> &Path {
        &self.store_path
    }

    /// A copy of the ground truth as it stands (fleet files plus uploads).
    pub fn ground_truth(&self) -> GroundTruth {
        self.truth.read().unwrap_or_else(|p| p.into_inner()).clone()
    }

    /// Sets a robot's ground truth, as an upload does.
    pub fn set_ground_truth(&self, robot: &str, trajectory: Trajectory, source: String) {
        self.truth.write().unwrap_or_else(|p| p.into_inner()).insert(robot, trajectory, source);
    }
}

/// Binds a listener for [`spawn`] (`"127.0.0.1:0"` for any free port).
pub fn bind(addr: &str) -> std::io::Result<std::net::TcpListener> {
    std::net::TcpListener::bind(addr)
}

/// Serves the API on `listener` inside the caller's tokio runtime until `shutdown` completes.
pub async fn serve(
    listener: tokio::net::TcpListener,
    state: ApiState,
    shutdown: impl std::future::Future<Output = ()> + Send + 'static,
) -> std::io::Result<()> {
    axum::serve(listener, router(state)).with_graceful_shutdown(shutdown).await
}

/// A running API on its own thread and tokio runtime; see [`spawn`].
pub struct ApiHandle {
    addr: SocketAddr,
    stop: Option<tokio::sync::oneshot::Sender<()>>,
    thread: Option<JoinHandle<std::io::Result<()>>>,
}

/// Longest wait for open requests when stopping; then connections are dropped.
const SHUTDOWN_GRACE: Duration = Duration::from_secs(3);

/// Serves the API on `listener` from a new thread with its own two-worker tokio runtime (the
/// handlers' store reads run on its blocking pool).
pub fn spawn(listener: std::net::TcpListener, state: ApiState) -> std::io::Result<ApiHandle> {
    let addr = listener.local_addr()?;
    listener.set_nonblocking(true)?;
    let runtime =
        tokio::runtime::Builder::new_multi_thread().worker_threads(2).thread_name("af-api").enable_all().build()?;
    let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
    let thread = std::thread::Builder::new().name("af-api".into()).spawn(move || {
        runtime.block_on(async move {
            let listener = tokio::net::TcpListener::from_std(listener)?;
            let (grace_tx, grace_rx) = tokio::sync::oneshot::channel::<()>();
            let server = serve(listener, state, async move {
                let _ = stopped.await;
                let _ = grace_tx.send(());
            });
            tokio::pin!(server);
            tokio::select! {
                r = &mut server => r,
                _ = async {
                    let _ = grace_rx.await;
                    tokio::time::sleep(SHUTDOWN_GRACE).await;
                } => Ok(()),
            }
        })
    })?;
    tracing::info!(%addr, "HTTP API and viewer up");
    Ok(ApiHandle { addr, stop: Some(stop), thread: Some(thread) })
}

impl ApiHandle {
    /// The address it listens on (with the port chosen when bound to port 0).
    pub fn local_addr(&self) -> SocketAddr {
        self.addr
    }

    /// Stops accepting, lets open requests finish (a few seconds at most) and joins the thread.
    pub fn shutdown(mut self) -> std::io::Result<()> {
        self.stop_now()
    }

    fn stop_now(&mut self) -> std::io::Result<()> {
        if let Some(s) = self.stop.take() {
            let _ = s.send(());
        }
        match self.thread.take().map(JoinHandle::join) {
            Some(Ok(r)) => r,
            Some(Err(_)) => Err(std::io::Error::other("the API thread panicked")),
            None => Ok(()),
        }
    }
}

impl Drop for ApiHandle {
    fn drop(&mut self) {
        if let Err(e) = self.stop_now() {
            tracing::warn!("API shutdown: {e}");
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn repo_config() -> String {
        std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/server.toml")).unwrap()
    }

    #[test]
    fn shipped_api_table_is_the_default_and_bad_values_are_named() {
        let c: ServerConfig = af_common::config::parse(&repo_config(), Path::new("server.toml")).unwrap();
        assert_eq!(c.api, ApiConfig::default());
        let state = ApiState::from_config(&c).unwrap();
        assert_eq!(state.store_path(), c.store.path);
        for (from, to, key) in [
            ("listen = \"127.0.0.1:8080\"", "listen = \"localhost\"", "api.listen"),
            ("# token = \"change-me\"", "token = \"two words\"", "api.token"),
            ("max_upload_bytes = 67108864", "max_upload_bytes = 10", "api.max_upload_bytes"),
            ("max_upload_bytes = 67108864", "max_upload = 10", "max_upload"),
        ] {
            let text = repo_config().replace(from, to);
            assert_ne!(text, repo_config(), "{from}");
            let e = af_common::config::parse::<ServerConfig>(&text, Path::new("s.toml")).unwrap_err().to_string();
            assert!(e.contains(key), "{key}: {e}");
        }
    }

    #[test]
    fn the_ingest_server_can_be_the_live_source() {
        fn shared<T: LiveSource + 'static>() {}
        shared::<Server>();
    }
}
