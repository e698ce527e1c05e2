//! The server side of the fleet link: a zenoh router session that takes every robot's keyframes,
//! validates, de-duplicates and stores them, acknowledges what is stored, tracks who is connected, and
//! publishes corrections and the fleet state.
//!
//! # Threads
//! - zenoh's own receive threads run the subscriber callbacks. Keyframes and hellos go into a bounded
//!   queue; a full queue makes zenoh wait, which pushes back on the agents. Poses (every frame, latest
//!   wins) and liveliness changes update the live [`FleetView`] directly.
//! - The ingest thread drains the queue in batches: for each batch it validates every message, decides
//!   with the [`sequencer`], writes one SQLite transaction, commits it, and only then publishes the new
//!   per-robot watermarks ([`Ack`]). A crash between commit and ack costs a resend, which is a
//!   duplicate and acknowledged again; a crash before commit loses nothing acknowledged.
//! - The publisher thread sends the fleet state at `ingest.fleet_state_hz` and republishes the latest
//!   corrections, because zenoh does not replay a publication to an agent whose link was down.
//!
//! # For the mapping and API code
//! [`Server::commits`] signals new keyframes (poll the store with
//! [`Store::keyframes_after`](crate::store::Store::keyframes_after) from a read-only connection);
//! [`Server::set_correction`] publishes a robot's `T_world_odom` per epoch and feeds the fleet state;
//! [`Server::stats`] and [`Server::fleet_view`] give the counters and the robots' live status.

pub mod config;
pub mod fleet;
pub mod sequencer;
pub mod serve;
pub mod stats;
mod worker;

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{SyncSender, sync_channel};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use af_common::config::FleetConfig;
use af_common::dataset::FLEET_FILE;
use af_common::keyexpr::{Channel, Key, robot_key, subscription};
use af_common::link::{AccessControlError, ZenohConfig, ZenohMode, access_control};
use af_common::protocol::{self, Correction, Envelope, Limits, Payload, WireError};
use zenoh::Wait;
use zenoh::qos::{CongestionControl, Priority};
use zenoh::sample::SampleKind;

pub use config::{IngestConfig, ServerConfig};
pub use fleet::{FleetView, RobotView};
pub use stats::{Counter, Stats};

/// Whether the ingest thread runs and its last transactions committed, for `/healthz`.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct IngestHealth {
    /// The ingest thread is running (false once it stopped, or if it panicked).
    pub running: bool,
    /// Wall-clock time of the last committed batch, ms since the epoch (`None` before the first).
    pub last_commit_ms: Option<i64>,
    /// Batches that failed to commit since the last one that did (0: the store takes writes).
    pub consecutive_failures: u64,
    /// The last commit failure, kept until a batch commits again.
    pub last_error: Option<String>,
}

impl IngestHealth {
    /// Ingest works: the thread runs and the store took the last batch it was given.
    pub fn ok(&self) -> bool {
        self.running && self.consecutive_failures == 0
    }
}

use crate::store::{Store, StoreError};

/// Errors of the server link.
#[derive(Debug, thiserror::Error)]
pub enum IngestError {
    #[error("zenoh: {0}")]
    Zenoh(String),
    #[error(transparent)]
    Store(#[from] StoreError),
    #[error("key expression: {0}")]
    KeyExpr(#[from] af_common::keyexpr::KeyExprError),
    #[error("message: {0}")]
    Wire(#[from] WireError),
    #[error("fleet roster: {0}")]
    Roster(String),
    #[error("access control: {0}")]
    AccessControl(#[from] AccessControlError),
    #[error("{0}")]
    Thread(String),
}

fn zerr(e: impl std::fmt::Display) -> IngestError {
    IngestError::Zenoh(e.to_string())
}

/// Builds the zenoh configuration for `mode` from the `[zenoh]` table.
pub fn zenoh_config(z: &ZenohConfig, mode: ZenohMode) -> Result<zenoh::Config, IngestError> {
    let mut config = match &z.file {
        Some(path) => zenoh::Config::from_file(path).map_err(|e| zerr(format!("{}: {e}", path.display())))?,
        None => zenoh::Config::default(),
    };
    for (key, value) in z.settings(mode) {
        config.insert_json5(key, &value).map_err(|e| zerr(format!("setting {key} = {value}: {e}")))?;
    }
    Ok(config)
}

/// The robots allowed on the link: the roster of the fleet file `[api] fleet` (`serve --fleet-file`),
/// which must name the fleet the server serves. `None` when no fleet file is configured.
pub fn roster(config: &ServerConfig) -> Result<Option<Vec<String>>, IngestError> {
    let Some(path) = &config.api.fleet else { return Ok(None) };
    let file = if path.is_dir() { path.join(FLEET_FILE) } else { path.clone() };
    let fleet: FleetConfig = af_common::config::load(&file).map_err(|e| IngestError::Roster(e.to_string()))?;
    if fleet.name != config.fleet {
        return Err(IngestError::Roster(format!(
            "{} is fleet {:?}, the server serves {:?}",
            file.display(),
            fleet.name,
            config.fleet
        )));
    }
    Ok(Some(fleet.robots.into_iter().map(|r| r.id).collect()))
}

/// The router's zenoh configuration: the `[zenoh]` table, and with TLS the access control built from the
/// roster, so that each robot's certificate opens only its own keys. TLS without a roster is refused:
/// the router would otherwise have to either let every certificate of the CA act as any robot or deny
/// them all.
pub fn router_config(config: &ServerConfig) -> Result<zenoh::Config, IngestError> {
    let mut z = zenoh_config(&config.zenoh, ZenohMode::Router)?;
    if config.zenoh.uses_tls() {
        let robots = roster(config)?.ok_or_else(|| {
            IngestError::Roster(
                "tls/ endpoints need the fleet roster for their access control: set [api] fleet or serve \
                 --fleet-file"
                    .into(),
            )
        })?;
        let acl = access_control(&config.fleet, &robots)?;
        z.insert_json5("access_control", &acl).map_err(|e| zerr(format!("setting access_control: {e}")))?;
    }
    Ok(z)
}

pub(crate) fn now_ms() -> i64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map_or(0, |d| d.as_millis() as i64)
}

/// Signals commits of new keyframes: the id (ingest order) of the last keyframe committed.
#[derive(Clone, Default)]
pub struct CommitSignal {
    inner: Arc<(Mutex<i64>, Condvar)>,
}

impl CommitSignal {
    fn lock(&self) -> MutexGuard<'_, i64> {
        self.inner.0.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Id of the last committed keyframe (0 before the first).
    pub fn latest(&self) -> i64 {
        *self.lock()
    }

    /// Waits until a keyframe with id above `after` is committed, or `timeout`; returns the latest id.
    pub fn wait_after(&self, after: i64, timeout: Duration) -> i64 {
        let deadline = Instant::now() + timeout;
        let mut id = self.lock();
        while *id <= after {
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                break;
            }
            id = self.inner.1.wait_timeout(id, left).unwrap_or_else(|p| p.into_inner()).0;
        }
        *id
    }

    fn publish(&self, id: i64) {
        let mut latest = self.lock();
        if id > *latest {
            *latest = id;
            self.inner.1.notify_all();
        }
    }
}

enum Event {
    Keyframe { key: String, bytes: Vec<u8>, at_ms: i64 },
    Hello { key: String, bytes: Vec<u8>, at_ms: i64 },
    Presence { robot: String, connected: bool, at_ms: i64 },
    Stop,
}

impl Event {
    fn bytes(&self) -> usize {
        match self {
            Event::Keyframe { bytes, .. } | Event::Hello { bytes, .. } => bytes.len(),
            _ => 0,
        }
    }
}

/// State shared by the callbacks, the threads and the handle.
struct Shared {
    fleet: String,
    limits: Limits,
    session: zenoh::Session,
    /// Counter totals (what [`Server::stats`] shows).
    stats: Mutex<Stats>,
    /// Counts made outside the ingest thread, not yet written to the store.
    unsaved: Mutex<Stats>,
    view: Mutex<FleetView>,
    commits: CommitSignal,
    /// Publication counter of server messages (the envelope `seq` of acks, corrections, fleet states).
    published: AtomicU64,
    stop: AtomicBool,
    health: Mutex<IngestHealth>,
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    // A panicking thread holding one of these leaves consistent data behind (every update is one
    // statement), so carry on rather than cascade the panic.
    m.lock().unwrap_or_else(|p| p.into_inner())
}

impl Shared {
    /// Counts a message that did not need the store: into the totals now, saved with the next batch.
    fn count_now(&self, robot: &str, counter: &str, bytes: usize) {
        lock(&self.stats).count(robot, counter, bytes);
        lock(&self.unsaved).count(robot, counter, bytes);
    }

    fn received(&self, robot: &str, channel: Channel, bytes: usize) {
        self.count_now(robot, stats::RECEIVED, bytes);
        self.count_now(robot, &format!("{}:{}", stats::RECEIVED, channel.name()), bytes);
    }

    /// Parses the key a message arrived on and counts it as received; `None` (counted as rejected)
    /// when it names no valid robot on the expected channel.
    fn accept_key(&self, key: &str, channel: Channel, bytes: usize) -> Option<Key> {
        match Key::parse(key) {
            Ok(k) if k.channel() == channel && k.fleet() == self.fleet => {
                let robot = k.robot_id().unwrap_or(stats::UNKNOWN_ROBOT).to_string();
                self.received(&robot, channel, bytes);
                Some(k)
            }
            _ => {
                self.received(stats::UNKNOWN_ROBOT, channel, bytes);
                self.count_now(stats::UNKNOWN_ROBOT, &stats::rejected("bad_key"), bytes);
                None
            }
        }
    }

    /// Decodes a message fully and checks it against its key.
    fn decode(&self, key: &Key, bytes: &[u8]) -> Result<Envelope, WireError> {
        let header = protocol::decode_header(bytes, &self.limits)?;
        header.check_key(key)?;
        header.decode(&self.limits)
    }

    fn next_publication(&self) -> u64 {
        self.published.fetch_add(1, Ordering::Relaxed)
    }

    /// Encodes and publishes a server message to `key`. Acknowledgements and corrections wait for room
    /// in a congested link (they are small and rare); the fleet state, superseded ten times a second,
    /// is dropped instead.
    fn publish(&self, key: &str, robot: &str, payload: Payload, priority: Priority) -> Result<(), IngestError> {
        let congestion = match payload {
            Payload::FleetState(_) => CongestionControl::Drop,
            _ => CongestionControl::Block,
        };
        let env = Envelope { robot: robot.to_string(), epoch: 0, seq: self.next_publication(), payload };
        let bytes = env.encode(&self.limits)?;
        self.session.put(key, bytes).congestion_control(congestion).priority(priority).wait().map_err(zerr)
    }

    fn on_pose(&self, key: &str, bytes: &[u8]) {
        let Some(k) = self.accept_key(key, Channel::Pose, bytes.len()) else { return };
        let robot = k.robot_id().unwrap_or(stats::UNKNOWN_ROBOT);
        let now = now_ms();
        match self.decode(&k, bytes) {
            Ok(Envelope { epoch, seq, payload: Payload::Pose(p), .. }) => {
                let mut view = lock(&self.view);
                view.seen(robot, now);
                view.offer_pose(robot, epoch, seq, p, bytes);
            }
            Ok(_) => self.count_now(robot, &stats::rejected("kind_mismatch"), bytes.len()),
            Err(e) => {
                tracing::debug!(robot, "pose rejected: {e}");
                self.count_now(robot, &stats::rejected(e.reason()), bytes.len());
            }
        }
    }
}

/// A running server link. Dropping it without [`Server::shutdown`] stops it too, less gracefully.
pub struct Server {
    shared: Arc<Shared>,
    events: SyncSender<Event>,
    worker: Option<JoinHandle<Result<(), IngestError>>>,
    publisher: Option<JoinHandle<()>>,
    subscribers: Vec<zenoh::pubsub::Subscriber<()>>,
    store_path: PathBuf,
}

impl Server {
    /// Opens the store, the zenoh router session and the subscriptions, and starts the threads. When
    /// this returns, the server listens and serves.
    pub fn start(config: &ServerConfig) -> Result<Server, IngestError> {
        let mut store = Store::open(&config.store.path, config.store.synchronous)?;
        let now = now_ms();
        {
            let mut b = store.batch()?;
            b.clear_presence(now)?;
            b.commit()?;
        }
        let stats = Stats::from_records(&store.counters()?);
        let view = FleetView::from_records(store.robots()?);
        let sequencer = sequencer::Sequencer::from_records(&store.all_epochs()?);
        let last_id: i64 = store
            .connection()
            .query_row("SELECT coalesce(max(id), 0) FROM keyframes", [], |r| r.get(0))
            .map_err(StoreError::from)?;

        let session = zenoh::open(router_config(config)?).wait().map_err(zerr)?;
        let shared = Arc::new(Shared {
            fleet: config.fleet.clone(),
            limits: config.limits,
            session: session.clone(),
            stats: Mutex::new(stats),
            unsaved: Mutex::new(Stats::default()),
            view: Mutex::new(view),
            commits: CommitSignal::default(),
            published: AtomicU64::new(0),
            stop: AtomicBool::new(false),
            health: Mutex::new(IngestHealth { running: true, ..IngestHealth::default() }),
        });
        shared.commits.publish(last_id);
        let (tx, rx) = sync_channel(config.ingest.queue);

        let worker_state = worker::Worker::new(store, sequencer, shared.clone(), config.ingest.clone());
        let worker = std::thread::Builder::new()
            .name("af-ingest".into())
            .spawn(move || worker_state.run(rx))
            .map_err(|e| IngestError::Thread(format!("cannot start the ingest thread: {e}")))?;

        let mut server = Server {
            shared: shared.clone(),
            events: tx.clone(),
            worker: Some(worker),
            publisher: None,
            subscribers: Vec::new(),
            store_path: config.store.path.clone(),
        };

        let fleet = &config.fleet;
        for (channel, is_hello) in [(Channel::Keyframe, false), (Channel::Hello, true)] {
            let tx = tx.clone();
            let sub = session
                .declare_subscriber(subscription(fleet, channel)?)
                .callback(move |sample| {
                    let key = sample.key_expr().as_str().to_string();
                    let bytes = sample.payload().to_bytes().into_owned();
                    let at_ms = now_ms();
                    let ev = if is_hello {
                        Event::Hello { key, bytes, at_ms }
                    } else {
                        Event::Keyframe { key, bytes, at_ms }
                    };
                    // Fails only once the ingest thread has stopped, i.e. during shutdown.
                    let _ = tx.send(ev);
                })
                .wait()
                .map_err(zerr)?;
            server.subscribers.push(sub);
        }
        {
            let shared = shared.clone();
            let sub = session
                .declare_subscriber(subscription(fleet, Channel::Pose)?)
                .callback(move |sample| shared.on_pose(sample.key_expr().as_str(), &sample.payload().to_bytes()))
                .wait()
                .map_err(zerr)?;
            server.subscribers.push(sub);
        }
        {
            let shared = shared.clone();
            let tx = tx.clone();
            let sub = session
                .liveliness()
                .declare_subscriber(subscription(fleet, Channel::Alive)?)
                .history(true)
                .callback(move |sample| {
                    let Ok(key) = Key::parse(sample.key_expr().as_str()) else { return };
                    let Some(robot) = key.robot_id() else { return };
                    let connected = sample.kind() == SampleKind::Put;
                    let at_ms = now_ms();
                    {
                        let mut view = lock(&shared.view);
                        let r = view.robot_mut(robot);
                        r.connected = connected;
                        r.presence_ms = Some(at_ms);
                        r.last_seen_ms = r.last_seen_ms.max(at_ms);
                    }
                    tracing::info!(robot, connected, "liveliness");
                    let _ = tx.send(Event::Presence { robot: robot.to_string(), connected, at_ms });
                })
                .wait()
                .map_err(zerr)?;
            server.subscribers.push(sub);
        }

        let period = Duration::from_secs_f64(1.0 / config.ingest.fleet_state_hz);
        let republish = Duration::from_millis(config.ingest.republish_interval_ms);
        let publisher = std::thread::Builder::new()
            .name("af-fleet-state".into())
            .spawn(move || publisher_loop(&shared, period, republish))
            .map_err(|e| IngestError::Thread(format!("cannot start the fleet-state thread: {e}")))?;
        server.publisher = Some(publisher);
        tracing::info!(fleet, listen = ?config.zenoh.listen, store = %config.store.path.display(), "server link up");
        Ok(server)
    }

    pub fn fleet(&self) -> &str {
        &self.shared.fleet
    }

    pub fn store_path(&self) -> &Path {
        &self.store_path
    }

    /// The zenoh session, for other server parts that publish or query on the fleet's keys.
    pub fn session(&self) -> &zenoh::Session {
        &self.shared.session
    }

    /// Signals newly committed keyframes.
    pub fn commits(&self) -> CommitSignal {
        self.shared.commits.clone()
    }

    /// The link counters (see [`stats`] for their names).
    pub fn stats(&self) -> Stats {
        lock(&self.shared.stats).clone()
    }

    /// Whether the ingest thread runs and commits (what `/healthz` reports).
    pub fn ingest_health(&self) -> IngestHealth {
        lock(&self.shared.health).clone()
    }

    /// The live view of the fleet.
    pub fn fleet_view(&self) -> FleetView {
        lock(&self.shared.view).clone()
    }

    /// Sets and publishes a robot's correction (`T_world_odom` of its merged epochs). It also places
    /// the robot in the world in the fleet state, and is republished periodically. A correction with a
    /// lower graph version than the one held is ignored.
    pub fn set_correction(&self, robot: &str, correction: Correction) -> Result<(), IngestError> {
        let key = robot_key(&self.shared.fleet, robot, Channel::Correction)?;
        // Validate before keeping it, so a bad correction is never republished.
        Envelope { robot: robot.to_string(), epoch: 0, seq: 0, payload: Payload::Correction(correction.clone()) }
            .validate(&self.shared.limits)?;
        if !lock(&self.shared.view).set_correction(robot, correction.clone()) {
            return Ok(());
        }
        self.shared.publish(&key, robot, Payload::Correction(correction), Priority::InteractiveHigh)
    }

    /// Stops the subscriptions, lets the ingest thread commit what it holds, and closes the session.
    pub fn shutdown(mut self) -> Result<(), IngestError> {
        self.stop()
    }

    fn stop(&mut self) -> Result<(), IngestError> {
        if self.worker.is_none() {
            return Ok(());
        }
        // Undeclaring first means no callback runs after the stop event is queued.
        for sub in self.subscribers.drain(..) {
            let _ = sub.undeclare().wait();
        }
        self.shared.stop.store(true, Ordering::Relaxed);
        let _ = self.events.send(Event::Stop);
        let result = match self.worker.take().map(|w| w.join()) {
            Some(Ok(r)) => r,
            Some(Err(_)) => Err(IngestError::Thread("the ingest thread panicked".into())),
            None => Ok(()),
        };
        if let Some(p) = self.publisher.take() {
            let _ = p.join();
        }
        self.shared.session.close().wait().map_err(zerr)?;
        result
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        if let Err(e) = self.stop() {
            tracing::warn!("server link shutdown: {e}");
        }
    }
}

fn publisher_loop(shared: &Shared, period: Duration, republish: Duration) {
    let fleet_key = match Key::fleet_state(&shared.fleet) {
        Ok(k) => k.to_string(),
        Err(e) => {
            tracing::error!("fleet state key: {e}");
            return;
        }
    };
    let mut last_republish = Instant::now();
    let mut next = Instant::now();
    while !shared.stop.load(Ordering::Relaxed) {
        let state = lock(&shared.view).fleet_state();
        if !state.robots.is_empty()
            && let Err(e) =
                shared.publish(&fleet_key, &shared.fleet, Payload::FleetState(state), Priority::InteractiveLow)
        {
            tracing::warn!("fleet state not published: {e}");
        }
        if last_republish.elapsed() >= republish {
            last_republish = Instant::now();
            let corrections: Vec<(String, Correction)> = lock(&shared.view)
                .robots
                .iter()
                .filter(|(_, r)| r.connected)
                .filter_map(|(id, r)| Some((id.clone(), r.correction.clone()?)))
                .collect();
            for (robot, c) in corrections {
                let published = robot_key(&shared.fleet, &robot, Channel::Correction)
                    .map_err(IngestError::from)
                    .and_then(|key| shared.publish(&key, &robot, Payload::Correction(c), Priority::InteractiveLow));
                if let Err(e) = published {
                    tracing::warn!(robot, "correction not republished: {e}");
                }
            }
        }
        next += period;
        let now = Instant::now();
        if next > now {
            std::thread::sleep(next - now);
        } else {
            next = now;
        }
    }
}

#[cfg(test)]
mod tests;
