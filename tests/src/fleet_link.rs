//! Helpers for the fleet-link tests: loopback ports, scratch folders, the fleet's roster and
//! certificates, server and agent processes, and a TCP proxy that can cut a link.
//!
//! Every link runs as shipped: mutual TLS with certificates of a fleet CA made in the test's scratch
//! folder, and the server's access control generated from the roster.

use std::io::{BufRead, BufReader};
use std::net::{Shutdown, TcpListener, TcpStream};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, channel};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use af_common::link::TlsFiles;

/// The repository root (for `configs/`).
pub fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// A TCP port on 127.0.0.1 that was free a moment ago (the OS picks it).
pub fn free_port() -> u16 {
    let l = TcpListener::bind("127.0.0.1:0").expect("bind an ephemeral port on 127.0.0.1");
    l.local_addr().expect("local address").port()
}

/// The zenoh endpoint (TLS) of a loopback port.
pub fn endpoint(port: u16) -> String {
    format!("tls/127.0.0.1:{port}")
}

/// The plain-TCP endpoint of a loopback port (only accepted with `insecure = true`).
pub fn plain_endpoint(port: u16) -> String {
    format!("tcp/127.0.0.1:{port}")
}

/// A fleet's roster (`fleet.toml`) and its certificates, made in a folder by the code of
/// `af-server fleet certs`.
#[derive(Debug, Clone)]
pub struct FleetPki {
    pub fleet: String,
    /// The certificate folder (`ca.crt`, `server.crt`, `robot-<id>.crt`, keys).
    pub dir: PathBuf,
    /// The roster.
    pub fleet_file: PathBuf,
}

impl FleetPki {
    /// Writes `root/fleet.toml` naming `robots` and makes their certificates in `root/certs`.
    pub fn make(root: &Path, fleet: &str, robots: &[&str]) -> FleetPki {
        let mut toml = format!("name = \"{fleet}\"\n");
        for r in robots {
            toml.push_str(&format!(
                "\n[[robot]]\nid = \"{r}\"\ntype = \"test\"\nfootprint = {{ size = [0.5, 0.5, 0.5] }}\n"
            ));
        }
        std::fs::create_dir_all(root).expect("create the fleet folder");
        let fleet_file = root.join("fleet.toml");
        std::fs::write(&fleet_file, toml).expect("write fleet.toml");
        let config: af_common::config::FleetConfig = af_common::config::load(&fleet_file).expect("roster loads");
        let dir = root.join("certs");
        af_server::certs::make_fleet_certs(&config, &dir, &af_server::certs::CertOptions::default())
            .expect("make the fleet certificates");
        FleetPki { fleet: fleet.to_string(), dir, fleet_file }
    }

    /// Certificates in `dir` for the roster `fleet_file` (a scenario's own fleet.toml).
    pub fn for_fleet_file(fleet_file: &Path, dir: &Path) -> FleetPki {
        let config: af_common::config::FleetConfig = af_common::config::load(fleet_file).expect("roster loads");
        af_server::certs::make_fleet_certs(&config, dir, &af_server::certs::CertOptions::default())
            .expect("make the fleet certificates");
        FleetPki { fleet: config.name, dir: dir.to_path_buf(), fleet_file: fleet_file.to_path_buf() }
    }

    pub fn server_tls(&self) -> TlsFiles {
        TlsFiles::for_server(&self.dir)
    }

    pub fn robot_tls(&self, robot: &str) -> TlsFiles {
        TlsFiles::for_robot(&self.dir, robot)
    }

    /// A server configuration from configs/server.toml for this fleet, listening on `port` with its TLS
    /// files and roster, its store at `store`.
    pub fn server_config(&self, port: u16, store: &Path) -> af_server::ingest::ServerConfig {
        let mut c: af_server::ingest::ServerConfig =
            af_common::config::load(repo_root().join("configs/server.toml")).expect("configs/server.toml");
        c.fleet = self.fleet.clone();
        c.zenoh.listen = vec![endpoint(port)];
        c.zenoh.tls = self.server_tls();
        c.api.fleet = Some(self.fleet_file.clone());
        c.store.path = store.to_path_buf();
        c
    }

    /// An agent configuration from configs/agent.toml for robot `robot` of this fleet, connecting to
    /// `port` with its certificate, its outbox at `outbox`.
    pub fn agent_config(&self, robot: &str, port: u16, outbox: &Path) -> af_agent::link::AgentConfig {
        let mut c: af_agent::link::AgentConfig =
            af_common::config::load(repo_root().join("configs/agent.toml")).expect("configs/agent.toml");
        c.fleet = self.fleet.clone();
        c.robot = robot.to_string();
        c.zenoh.connect = vec![endpoint(port)];
        c.zenoh.tls = self.robot_tls(robot);
        c.outbox.path = outbox.to_path_buf();
        c
    }
}

/// A scratch folder removed on drop.
pub struct TempDir(PathBuf);

impl TempDir {
    pub fn new(name: &str) -> TempDir {
        static COUNTER: AtomicU64 = AtomicU64::new(0);
        let n = COUNTER.fetch_add(1, Ordering::Relaxed);
        let dir = std::env::temp_dir().join(format!("af-{name}-{}-{n}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).expect("create a scratch folder");
        TempDir(dir)
    }

    pub fn path(&self) -> &Path {
        &self.0
    }

    pub fn join(&self, rel: &str) -> PathBuf {
        self.0.join(rel)
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// A child process killed (SIGKILL) on drop unless it was waited for. Its stdout lines are collected.
pub struct Proc {
    pub name: String,
    child: Child,
    lines: Receiver<String>,
    seen: Vec<String>,
    reader: Option<JoinHandle<()>>,
}

impl Proc {
    /// Starts `exe args...`; stderr goes to this process's stderr with the name in front of nothing
    /// (it is already labelled by the child's log lines).
    pub fn spawn(name: &str, exe: &Path, args: &[String]) -> Proc {
        Self::spawn_in(name, exe, args, &std::env::current_dir().unwrap_or_else(|_| PathBuf::from(".")))
    }

    /// Like [`Proc::spawn`], in working directory `dir` (where relative config paths resolve).
    pub fn spawn_in(name: &str, exe: &Path, args: &[String], dir: &Path) -> Proc {
        let mut child = Command::new(exe)
            .current_dir(dir)
            .args(args)
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .env("RUST_LOG", std::env::var("RUST_LOG").unwrap_or_else(|_| "warn".into()))
            .spawn()
            .unwrap_or_else(|e| panic!("cannot start {}: {e}", exe.display()));
        let stdout = child.stdout.take().expect("piped stdout");
        let (tx, rx) = channel();
        let label = name.to_string();
        let reader = std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines().map_while(Result::ok) {
                eprintln!("[{label}] {line}");
                if tx.send(line).is_err() {
                    break;
                }
            }
        });
        Proc { name: name.to_string(), child, lines: rx, seen: Vec::new(), reader: Some(reader) }
    }

    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    /// Waits for a stdout line containing `needle`; panics after `timeout`.
    pub fn wait_line(&mut self, needle: &str, timeout: Duration) -> String {
        if let Some(l) = self.seen.iter().find(|l| l.contains(needle)) {
            return l.clone();
        }
        let deadline = Instant::now() + timeout;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            match self.lines.recv_timeout(left) {
                Ok(line) => {
                    self.seen.push(line.clone());
                    if line.contains(needle) {
                        return line;
                    }
                }
                Err(_) => panic!("{}: no line with {needle:?} within {timeout:?}; got {:?}", self.name, self.seen),
            }
        }
    }

    /// Kills the process with SIGKILL (no clean shutdown) and reaps it.
    pub fn kill(mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }

    /// Asks the process to stop (SIGTERM) and waits for it.
    pub fn terminate(mut self, timeout: Duration) -> ExitStatus {
        let _ = Command::new("kill").arg("-TERM").arg(self.child.id().to_string()).status();
        self.wait(timeout)
    }

    /// Waits for the process to exit; kills it and panics after `timeout`.
    pub fn wait(&mut self, timeout: Duration) -> ExitStatus {
        let deadline = Instant::now() + timeout;
        loop {
            if let Ok(Some(status)) = self.child.try_wait() {
                if let Some(r) = self.reader.take() {
                    let _ = r.join();
                }
                self.seen.extend(self.lines.try_iter());
                return status;
            }
            if Instant::now() > deadline {
                let _ = self.child.kill();
                panic!("{} did not exit within {timeout:?}", self.name);
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// Every stdout line so far.
    pub fn output(&mut self) -> Vec<String> {
        self.seen.extend(self.lines.try_iter());
        self.seen.clone()
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// Starts the fleet-link server (`af-fleet-node serve`) of `pki`'s fleet on `port` with its store at
/// `store`, its certificate and roster, and waits until it serves.
pub fn start_server(exe: &Path, pki: &FleetPki, port: u16, store: &Path) -> Proc {
    let args = vec![
        "serve".into(),
        "--config".into(),
        repo_root().join("configs/server.toml").display().to_string(),
        "--fleet".into(),
        pki.fleet.clone(),
        "--fleet-file".into(),
        pki.fleet_file.display().to_string(),
        "--tls-dir".into(),
        pki.dir.display().to_string(),
        "--listen".into(),
        endpoint(port),
        "--store".into(),
        store.display().to_string(),
        // The whole server runs, mapping included; the API on any free port so servers never collide.
        "--vocab".into(),
        repo_root().join("configs/vocab/orb.afv").display().to_string(),
        "--mapping".into(),
        repo_root().join("configs/mapping.toml").display().to_string(),
        "--api".into(),
        "127.0.0.1:0".into(),
    ];
    let mut p = Proc::spawn("server", exe, &args);
    p.wait_line("af-server ready", Duration::from_secs(30));
    p
}

/// Options of a streaming agent process.
pub struct AgentRun<'a> {
    pub robot: &'a str,
    pub pki: &'a FleetPki,
    pub port: u16,
    pub outbox: &'a Path,
    pub keyframes: u64,
    pub features: usize,
    /// Keyframes per second (0: as fast as possible).
    pub rate: f64,
    pub drain_timeout_s: f64,
}

/// Starts a streaming agent (`af-fleet-node stream`).
pub fn start_agent(exe: &Path, run: &AgentRun<'_>) -> Proc {
    let args = vec![
        "stream".into(),
        "--config".into(),
        repo_root().join("configs/agent.toml").display().to_string(),
        "--robot".into(),
        run.robot.into(),
        "--fleet".into(),
        run.pki.fleet.clone(),
        "--tls-dir".into(),
        run.pki.dir.display().to_string(),
        "--connect".into(),
        endpoint(run.port),
        "--outbox".into(),
        run.outbox.display().to_string(),
        "--synthetic".into(),
        run.keyframes.to_string(),
        "--features".into(),
        run.features.to_string(),
        "--rate".into(),
        run.rate.to_string(),
        "--poses-per-keyframe".into(),
        "2".into(),
        "--drain-timeout".into(),
        run.drain_timeout_s.to_string(),
    ];
    Proc::spawn(run.robot, exe, &args)
}

/// Polls `f` every 50 ms until it returns `Some` or `timeout` passes.
pub fn poll<T>(timeout: Duration, mut f: impl FnMut() -> Option<T>) -> Option<T> {
    let deadline = Instant::now() + timeout;
    loop {
        if let Some(v) = f() {
            return Some(v);
        }
        if Instant::now() > deadline {
            return None;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// A TCP proxy on a loopback port that forwards to another and can cut the link: while cut, live
/// connections are closed and new ones are accepted and closed at once, as a dead network would.
pub struct Proxy {
    pub port: u16,
    cut: Arc<AtomicBool>,
    stop: Arc<AtomicBool>,
    conns: Arc<Mutex<Vec<TcpStream>>>,
    thread: Option<JoinHandle<()>>,
}

impl Proxy {
    pub fn start(target: u16) -> Proxy {
        let listener = TcpListener::bind("127.0.0.1:0").expect("proxy bind");
        let port = listener.local_addr().expect("proxy address").port();
        listener.set_nonblocking(true).expect("non-blocking proxy listener");
        let cut = Arc::new(AtomicBool::new(false));
        let stop = Arc::new(AtomicBool::new(false));
        let conns: Arc<Mutex<Vec<TcpStream>>> = Arc::new(Mutex::new(Vec::new()));
        let (c, s, k) = (cut.clone(), stop.clone(), conns.clone());
        let thread = std::thread::spawn(move || {
            while !s.load(Ordering::Relaxed) {
                match listener.accept() {
                    Ok((client, _)) => {
                        if c.load(Ordering::Relaxed) {
                            let _ = client.shutdown(Shutdown::Both);
                            continue;
                        }
                        let Ok(server) = TcpStream::connect(("127.0.0.1", target)) else {
                            let _ = client.shutdown(Shutdown::Both);
                            continue;
                        };
                        let _ = client.set_nonblocking(false);
                        let _ = client.set_nodelay(true);
                        let _ = server.set_nodelay(true);
                        let mut all = k.lock().unwrap_or_else(|p| p.into_inner());
                        for (from, to) in [(&client, &server), (&server, &client)] {
                            let (Ok(mut from), Ok(mut to)) = (from.try_clone(), to.try_clone()) else { continue };
                            std::thread::spawn(move || {
                                let _ = std::io::copy(&mut from, &mut to);
                                let _ = from.shutdown(Shutdown::Both);
                                let _ = to.shutdown(Shutdown::Both);
                            });
                        }
                        all.push(client);
                        all.push(server);
                    }
                    Err(_) => std::thread::sleep(Duration::from_millis(5)),
                }
            }
        });
        Proxy { port, cut, stop, conns, thread: Some(thread) }
    }

    fn close_all(&self) {
        for s in self.conns.lock().unwrap_or_else(|p| p.into_inner()).drain(..) {
            let _ = s.shutdown(Shutdown::Both);
        }
    }

    /// Cuts the link: closes every forwarded connection and refuses new ones until [`Proxy::restore`].
    pub fn cut(&self) {
        self.cut.store(true, Ordering::Relaxed);
        self.close_all();
    }

    pub fn restore(&self) {
        self.cut.store(false, Ordering::Relaxed);
    }
}

impl Drop for Proxy {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        self.close_all();
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}
