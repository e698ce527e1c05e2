//! The agent side of the fleet link: a zenoh client session to the server, keyframes through a durable
//! outbox until acknowledged, the pose stream, a liveliness token, and the server's corrections and
//! fleet state.
//!
//! # Delivery
//! [`Link::send_keyframe`] commits the keyframe's encoded message to the [`Outbox`] and returns; the
//! link thread sends it. Up to `link.window` keyframes are in flight, oldest first and one epoch at a
//! time (the server stores an epoch's keyframes in seq order and refuses a new epoch below one it
//! has, so a later epoch must not overtake an earlier one). The server acknowledges per epoch with a
//! watermark (every seq below it is stored); acknowledged keyframes leave the outbox. When the
//! acknowledgements stop moving for `link.resend_timeout_ms`, or the session reconnects to a router,
//! sending restarts from the oldest unacknowledged keyframe (go-back-N: the server drops keyframes
//! past a hole and counts the resent ones as duplicates). A Hello goes out on every (re)connection and
//! every `link.hello_interval_ms`; the server answers it with the robot's watermarks, which is how an
//! agent restarted with a full outbox, or reconnected to a restarted server, learns where to resume.
//!
//! # Threads
//! One link thread owns the session: it opens it (retrying until the server is reachable, while
//! keyframes keep being queued), sends, resends, and applies acknowledgements. zenoh's callbacks only
//! queue acknowledgements and keep the latest correction and fleet state. [`Link::send_pose`] publishes
//! from the caller's thread, best-effort: a pose that cannot go out now is stale by the next frame.

pub mod config;
pub mod outbox;
pub mod stream;
pub mod synthetic;

use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError, Sender, channel};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use af_common::keyexpr::{Channel, Key, robot_key};
use af_common::link::{ZenohConfig, ZenohMode};
use af_common::protocol::{
    self, Ack, AckWatermark, Correction, Envelope, FleetState, Hello, Keyframe, KeyframeId, Payload, Pose, WireError,
};
use zenoh::Wait;
use zenoh::qos::{CongestionControl, Priority};

pub use config::{AgentConfig, LinkConfig, OutboxConfig};
pub use outbox::{Outbox, OutboxError, Pending};

/// Errors of the agent link.
#[derive(Debug, thiserror::Error)]
pub enum LinkError {
    #[error(transparent)]
    Outbox(#[from] OutboxError),
    #[error("message: {0}")]
    Wire(#[from] WireError),
    #[error("key expression: {0}")]
    KeyExpr(#[from] af_common::keyexpr::KeyExprError),
    #[error("zenoh: {0}")]
    Zenoh(String),
    #[error("{0}")]
    Thread(String),
}

fn zerr(e: impl std::fmt::Display) -> LinkError {
    LinkError::Zenoh(e.to_string())
}

/// Builds the zenoh configuration for `mode` from the `[zenoh]` table.
pub fn zenoh_config(z: &ZenohConfig, mode: ZenohMode) -> Result<zenoh::Config, LinkError> {
    let mut config = match &z.file {
        Some(path) => zenoh::Config::from_file(path).map_err(|e| zerr(format!("{}: {e}", path.display())))?,
        None => zenoh::Config::default(),
    };
    for (key, value) in z.settings(mode) {
        config.insert_json5(key, &value).map_err(|e| zerr(format!("setting {key} = {value}: {e}")))?;
    }
    Ok(config)
}

fn now_ms() -> i64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map_or(0, |d| d.as_millis() as i64)
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    // Every guarded value is consistent between statements, so a panic elsewhere need not spread.
    m.lock().unwrap_or_else(|p| p.into_inner())
}

/// What the link is doing, for logs, tests and the agent's own status.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct LinkStatus {
    /// Whether the session is connected to a router and the server's keyframe subscription is known.
    pub connected: bool,
    /// Times the session (re)connected.
    pub connections: u64,
    /// What waits in the outbox.
    pub pending: Pending,
    /// Keyframe messages put on the wire, resends included.
    pub sent: u64,
    /// Times sending restarted from the oldest unacknowledged keyframe.
    pub rewinds: u64,
    /// Keyframes removed from the outbox by acknowledgements.
    pub acknowledged: u64,
    /// Acknowledgement messages received (and valid).
    pub acks: u64,
    /// Messages from the server that failed validation.
    pub rejected: u64,
}

enum Wake {
    Keyframe,
    Ack(Vec<u8>),
    Stop,
}

struct Shared {
    config: AgentConfig,
    hello: Hello,
    outbox: Mutex<Outbox>,
    status: Mutex<LinkStatus>,
    /// Notified whenever the outbox shrinks or the link stops, for [`Link::wait_drained`].
    drained: Condvar,
    correction: Mutex<Option<Correction>>,
    fleet_state: Mutex<Option<FleetState>>,
    /// Bumped on every new correction or fleet state, so a caller can tell something changed.
    updates: AtomicU64,
    pose_publisher: Mutex<Option<zenoh::pubsub::Publisher<'static>>>,
    stop: AtomicBool,
}

/// The agent's fleet link.
pub struct Link {
    shared: Arc<Shared>,
    wake: Sender<Wake>,
    thread: Option<JoinHandle<()>>,
}

impl Link {
    /// Opens the outbox and starts the link thread, which connects in the background. `hello` is the
    /// robot's announcement; its `oldest_unacked` is filled in at each sending.
    pub fn start(mut config: AgentConfig, hello: Hello) -> Result<Link, LinkError> {
        // One agent configuration serves every robot: `{robot}` in the certificate paths names its own.
        config.zenoh.tls = config.zenoh.tls.with_robot(&config.robot);
        let outbox = Outbox::open(config.outbox_path(), &config.fleet, &config.robot, config.outbox.synchronous)?;
        // Checked now rather than at the first (re)connection.
        Envelope { robot: config.robot.clone(), epoch: 0, seq: 0, payload: Payload::Hello(hello.clone()) }
            .validate(&config.limits)?;
        let pending = outbox.pending()?;
        let shared = Arc::new(Shared {
            config,
            hello,
            outbox: Mutex::new(outbox),
            status: Mutex::new(LinkStatus { pending, ..Default::default() }),
            drained: Condvar::new(),
            correction: Mutex::new(None),
            fleet_state: Mutex::new(None),
            updates: AtomicU64::new(0),
            pose_publisher: Mutex::new(None),
            stop: AtomicBool::new(false),
        });
        let (wake, rx) = channel();
        let thread_shared = shared.clone();
        let thread_wake = wake.clone();
        let thread = std::thread::Builder::new()
            .name(format!("af-link-{}", shared.config.robot))
            .spawn(move || link_thread(&thread_shared, &thread_wake, &rx))
            .map_err(|e| LinkError::Thread(format!("cannot start the link thread: {e}")))?;
        Ok(Link { shared, wake, thread: Some(thread) })
    }

    pub fn robot(&self) -> &str {
        &self.shared.config.robot
    }

    /// The last keyframe id ever queued, from the outbox: a restarted agent continues after it (same
    /// epoch when it resumes a recording, a later epoch when it starts a new odom frame).
    pub fn last_keyframe_id(&self) -> Option<KeyframeId> {
        lock(&self.shared.outbox).last_id()
    }

    /// Stamp of the last keyframe ever queued, from the outbox (where a restarted replay resumes).
    pub fn last_keyframe_stamp(&self) -> Option<f64> {
        lock(&self.shared.outbox).last_stamp()
    }

    /// Queues keyframe `(epoch, seq)` durably and wakes the sender. Ids must follow the outbox's order
    /// (next seq, or seq 0 of a later epoch) with increasing stamps within an epoch; the keyframe is
    /// checked against the server's limits first, so the outbox never holds what would be rejected.
    pub fn send_keyframe(&self, epoch: u32, seq: u64, keyframe: &Keyframe) -> Result<(), LinkError> {
        let env = Envelope {
            robot: self.shared.config.robot.clone(),
            epoch,
            seq,
            payload: Payload::Keyframe(keyframe.clone()),
        };
        let bytes = env.encode(&self.shared.config.limits)?;
        let pending = {
            let mut outbox = lock(&self.shared.outbox);
            outbox.push(KeyframeId { epoch, seq }, keyframe.stamp, &bytes, now_ms())?;
            outbox.pending()?
        };
        lock(&self.shared.status).pending = pending;
        // The thread is gone only after close, which takes `self`.
        let _ = self.wake.send(Wake::Keyframe);
        Ok(())
    }

    /// Publishes the latest pose (frame `frame` of `epoch`), best-effort; returns whether it went out
    /// (false while disconnected or when the link is congested).
    pub fn send_pose(&self, epoch: u32, frame: u64, pose: &Pose) -> Result<bool, LinkError> {
        let env =
            Envelope { robot: self.shared.config.robot.clone(), epoch, seq: frame, payload: Payload::Pose(*pose) };
        let bytes = env.encode(&self.shared.config.limits)?;
        if !lock(&self.shared.status).connected {
            return Ok(false);
        }
        match &*lock(&self.shared.pose_publisher) {
            Some(p) => p.put(bytes).wait().map(|_| true).map_err(zerr),
            None => Ok(false),
        }
    }

    /// The latest correction from the server (`T_world_odom` of this robot's merged epochs).
    pub fn correction(&self) -> Option<Correction> {
        lock(&self.shared.correction).clone()
    }

    /// The latest fleet state (every robot's world pose and footprint).
    pub fn fleet_state(&self) -> Option<FleetState> {
        lock(&self.shared.fleet_state).clone()
    }

    /// Counts corrections and fleet states received; compare two values to see whether either changed.
    pub fn updates(&self) -> u64 {
        self.shared.updates.load(Ordering::Relaxed)
    }

    pub fn status(&self) -> LinkStatus {
        *lock(&self.shared.status)
    }

    /// Waits until the outbox is empty (everything acknowledged) or `timeout`; returns whether it is.
    pub fn wait_drained(&self, timeout: Duration) -> bool {
        let deadline = Instant::now() + timeout;
        let mut status = lock(&self.shared.status);
        while status.pending.keyframes > 0 && !self.shared.stop.load(Ordering::Relaxed) {
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                break;
            }
            status = self.shared.drained.wait_timeout(status, left).unwrap_or_else(|p| p.into_inner()).0;
        }
        status.pending.keyframes == 0
    }

    /// Stops the link thread and closes the session (the liveliness token disappears). What is still in
    /// the outbox stays there for the next start.
    pub fn close(mut self) {
        self.stop();
    }

    fn stop(&mut self) {
        self.shared.stop.store(true, Ordering::Relaxed);
        let _ = self.wake.send(Wake::Stop);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
        self.shared.drained.notify_all();
    }
}

impl Drop for Link {
    fn drop(&mut self) {
        self.stop();
    }
}

/// The session and what is declared on it; dropping it undeclares everything.
struct Session {
    session: zenoh::Session,
    keyframes: zenoh::pubsub::Publisher<'static>,
    _token: zenoh::liveliness::LivelinessToken,
    _subscribers: Vec<zenoh::pubsub::Subscriber<()>>,
}

fn open_session(shared: &Arc<Shared>, wake: &Sender<Wake>) -> Result<Session, LinkError> {
    let c = &shared.config;
    let session = zenoh::open(zenoh_config(&c.zenoh, ZenohMode::Client)?).wait().map_err(zerr)?;
    let key = |channel| robot_key(&c.fleet, &c.robot, channel);
    let keyframes = session
        .declare_publisher(key(Channel::Keyframe)?)
        .congestion_control(CongestionControl::Block)
        .priority(Priority::Data)
        .wait()
        .map_err(zerr)?;
    let poses = session
        .declare_publisher(key(Channel::Pose)?)
        .congestion_control(CongestionControl::Drop)
        .priority(Priority::InteractiveHigh)
        .express(true)
        .wait()
        .map_err(zerr)?;
    let token = session.liveliness().declare_token(key(Channel::Alive)?).wait().map_err(zerr)?;
    let mut subscribers = Vec::new();
    {
        let wake = wake.clone();
        subscribers.push(
            session
                .declare_subscriber(key(Channel::Ack)?)
                .callback(move |s| {
                    let _ = wake.send(Wake::Ack(s.payload().to_bytes().into_owned()));
                })
                .wait()
                .map_err(zerr)?,
        );
    }
    {
        let shared = shared.clone();
        subscribers.push(
            session
                .declare_subscriber(key(Channel::Correction)?)
                .callback(move |s| on_correction(&shared, s.key_expr().as_str(), &s.payload().to_bytes()))
                .wait()
                .map_err(zerr)?,
        );
    }
    {
        let shared = shared.clone();
        let fleet_key = Key::fleet_state(&c.fleet)?.to_string();
        subscribers.push(
            session
                .declare_subscriber(fleet_key)
                .callback(move |s| on_fleet_state(&shared, s.key_expr().as_str(), &s.payload().to_bytes()))
                .wait()
                .map_err(zerr)?,
        );
    }
    *lock(&shared.pose_publisher) = Some(poses);
    Ok(Session { session, keyframes, _token: token, _subscribers: subscribers })
}

/// Decodes a server message and checks it against the key it came on.
fn decode_server(shared: &Shared, key: &str, bytes: &[u8]) -> Option<Envelope> {
    let result =
        Key::parse(key).map_err(|e| WireError::Invalid { field: "key", reason: e.to_string() }).and_then(|k| {
            let h = protocol::decode_header(bytes, &shared.config.limits)?;
            h.check_key(&k)?;
            h.decode(&shared.config.limits)
        });
    match result {
        Ok(env) => Some(env),
        Err(e) => {
            tracing::warn!(key, "server message rejected: {e}");
            lock(&shared.status).rejected += 1;
            None
        }
    }
}

fn on_correction(shared: &Shared, key: &str, bytes: &[u8]) {
    let Some(Envelope { payload: Payload::Correction(c), .. }) = decode_server(shared, key, bytes) else { return };
    let mut held = lock(&shared.correction);
    // Graph versions only grow, across server restarts too; republications repeat the same version.
    if held
        .as_ref()
        .is_none_or(|h| c.graph_version > h.graph_version || (c.graph_version == h.graph_version && c != *h))
    {
        *held = Some(c);
        shared.updates.fetch_add(1, Ordering::Relaxed);
    }
}

fn on_fleet_state(shared: &Shared, key: &str, bytes: &[u8]) {
    let Some(Envelope { payload: Payload::FleetState(f), .. }) = decode_server(shared, key, bytes) else { return };
    let mut held = lock(&shared.fleet_state);
    // Poses move on at a fixed graph version, so the newest state of at least the held version wins.
    if held.as_ref().is_none_or(|h| f.graph_version >= h.graph_version) {
        *held = Some(f);
        shared.updates.fetch_add(1, Ordering::Relaxed);
    }
}

/// Sending state of the link thread.
struct SendState {
    /// Last keyframe put on the wire since the last rewind; the next one sent follows it.
    cursor: Option<KeyframeId>,
    in_flight: VecDeque<KeyframeId>,
    /// Last time the acknowledgements moved (or sending started from idle).
    progress: Instant,
    last_hello: Option<Instant>,
    seq_hello: u64,
}

fn link_thread(shared: &Arc<Shared>, wake: &Sender<Wake>, rx: &Receiver<Wake>) {
    let cfg = shared.config.link.clone();
    let poll = Duration::from_millis(cfg.poll_interval_ms);
    let mut retry = Duration::from_millis(shared.config.zenoh.retry_initial_ms);
    let retry_max = Duration::from_millis(shared.config.zenoh.retry_max_ms);
    let mut session: Option<Session> = None;
    let mut st = SendState {
        cursor: None,
        in_flight: VecDeque::new(),
        progress: Instant::now(),
        last_hello: None,
        seq_hello: 0,
    };
    let mut last_poll = Instant::now() - poll;
    'outer: while !shared.stop.load(Ordering::Relaxed) {
        if session.is_none() {
            match open_session(shared, wake) {
                Ok(s) => {
                    tracing::info!(robot = %shared.config.robot, "link session open");
                    session = Some(s);
                    retry = Duration::from_millis(shared.config.zenoh.retry_initial_ms);
                }
                Err(e) => {
                    tracing::debug!("link session not open yet: {e}");
                    // Queued keyframes wait in the outbox; only a stop ends the wait early.
                    match rx.recv_timeout(retry) {
                        Ok(Wake::Stop) | Err(RecvTimeoutError::Disconnected) => break 'outer,
                        _ => {}
                    }
                    retry = (retry * 2).min(retry_max);
                    continue;
                }
            }
        }
        let Some(s) = &session else { continue };
        match rx.recv_timeout(poll) {
            Ok(Wake::Stop) | Err(RecvTimeoutError::Disconnected) => break,
            Ok(Wake::Ack(bytes)) => on_ack(shared, &mut st, &bytes),
            Ok(Wake::Keyframe) | Err(RecvTimeoutError::Timeout) => {}
        }
        // Drain whatever else is queued (acks come in bursts under load).
        loop {
            match rx.try_recv() {
                Ok(Wake::Stop) => break 'outer,
                Ok(Wake::Ack(bytes)) => on_ack(shared, &mut st, &bytes),
                Ok(Wake::Keyframe) => {}
                Err(_) => break,
            }
        }
        if last_poll.elapsed() >= poll {
            last_poll = Instant::now();
            // Connected means a router is there and the server's subscription is known on this side:
            // right after (re)connecting, zenoh drops publications until the router's declarations
            // arrive, and keyframes sent then would only come back after a resend timeout.
            let connected = s.session.info().routers_zid().wait().next().is_some()
                && s.keyframes.matching_status().wait().is_ok_and(|m| m.matching());
            let was = lock(&shared.status).connected;
            if connected != was {
                let mut status = lock(&shared.status);
                status.connected = connected;
                if connected {
                    status.connections += 1;
                }
                drop(status);
                tracing::info!(robot = %shared.config.robot, connected, "link");
                if connected {
                    // Whatever went out while disconnected is lost: start over, and say hello so the
                    // server tells us where it stands.
                    rewind(shared, &mut st);
                    st.last_hello = None;
                }
            }
        }
        if !lock(&shared.status).connected {
            continue;
        }
        if st.last_hello.is_none_or(|t| t.elapsed() >= Duration::from_millis(cfg.hello_interval_ms)) {
            send_hello(shared, s, &mut st);
        }
        if !st.in_flight.is_empty() && st.progress.elapsed() >= Duration::from_millis(cfg.resend_timeout_ms) {
            tracing::debug!(robot = %shared.config.robot, in_flight = st.in_flight.len(), "no acknowledgement progress; resending");
            rewind(shared, &mut st);
        }
        if let Err(e) = send_window(shared, s, &mut st, cfg.window) {
            tracing::warn!("link: {e}");
        }
    }
    *lock(&shared.pose_publisher) = None;
    lock(&shared.status).connected = false;
    if let Some(s) = session {
        let Session { session, keyframes, _token, _subscribers } = s;
        drop((keyframes, _token, _subscribers));
        if let Err(e) = session.close().wait() {
            tracing::debug!("closing the link session: {e}");
        }
    }
    shared.drained.notify_all();
}

fn rewind(shared: &Shared, st: &mut SendState) {
    if !st.in_flight.is_empty() || st.cursor.is_some() {
        lock(&shared.status).rewinds += 1;
    }
    st.cursor = None;
    st.in_flight.clear();
    st.progress = Instant::now();
}

fn send_hello(shared: &Shared, s: &Session, st: &mut SendState) {
    let (oldest, next) = {
        let outbox = lock(&shared.outbox);
        let oldest = outbox.oldest().ok().flatten();
        let next = match outbox.last_id() {
            Some(l) => KeyframeId { epoch: l.epoch, seq: l.seq + 1 },
            None => KeyframeId { epoch: 0, seq: 0 },
        };
        (oldest, next)
    };
    let mut hello = shared.hello.clone();
    hello.oldest_unacked = oldest;
    let env = Envelope {
        robot: shared.config.robot.clone(),
        epoch: next.epoch,
        seq: next.seq,
        payload: Payload::Hello(hello),
    };
    st.last_hello = Some(Instant::now());
    st.seq_hello += 1;
    let sent = env.encode(&shared.config.limits).map_err(LinkError::from).and_then(|bytes| {
        let key = robot_key(&shared.config.fleet, &shared.config.robot, Channel::Hello)?;
        s.session.put(key, bytes).priority(Priority::Data).wait().map_err(zerr)
    });
    if let Err(e) = sent {
        tracing::warn!("hello not sent: {e}");
    }
}

fn on_ack(shared: &Shared, st: &mut SendState, bytes: &[u8]) {
    let key = match robot_key(&shared.config.fleet, &shared.config.robot, Channel::Ack) {
        Ok(k) => k,
        Err(_) => return,
    };
    let Some(Envelope { payload: Payload::Ack(Ack { watermarks }), .. }) = decode_server(shared, &key, bytes) else {
        return;
    };
    let covered = |id: &KeyframeId, w: &[AckWatermark]| w.iter().any(|w| w.epoch == id.epoch && id.seq < w.next_seq);
    let result = {
        let mut outbox = lock(&shared.outbox);
        outbox.ack(&watermarks).and_then(|removed| Ok((removed, outbox.pending()?)))
    };
    match result {
        Ok((removed, pending)) => {
            let mut status = lock(&shared.status);
            status.acks += 1;
            status.acknowledged += removed;
            status.pending = pending;
            drop(status);
            let before = st.in_flight.len();
            st.in_flight.retain(|id| !covered(id, &watermarks));
            if removed > 0 || st.in_flight.len() < before {
                st.progress = Instant::now();
                shared.drained.notify_all();
            }
        }
        Err(e) => tracing::error!("outbox acknowledgement failed: {e}"),
    }
}

fn send_window(shared: &Shared, s: &Session, st: &mut SendState, window: usize) -> Result<(), LinkError> {
    if st.in_flight.len() >= window {
        return Ok(());
    }
    let batch = {
        let outbox = lock(&shared.outbox);
        let Some(oldest) = outbox.oldest()? else { return Ok(()) };
        // One epoch in flight at a time: the oldest unacknowledged one.
        let from = st.cursor.filter(|c| *c >= oldest);
        outbox.after(from, Some(oldest.epoch), window - st.in_flight.len())?
    };
    if batch.is_empty() {
        return Ok(());
    }
    if st.in_flight.is_empty() {
        st.progress = Instant::now();
    }
    let n = batch.len() as u64;
    for (id, message) in batch {
        s.keyframes.put(message).wait().map_err(zerr)?;
        st.cursor = Some(id);
        st.in_flight.push_back(id);
    }
    lock(&shared.status).sent += n;
    Ok(())
}
