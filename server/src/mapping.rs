//! The live server's mapping: a thread that feeds every stored keyframe, in ingest order, to the
//! [`af_map::Mapper`], optimises the shared pose graph incrementally, and publishes the results: the
//! snapshot for the API and viewer, and per robot the correction (`T_world_odom` of its merged epochs)
//! that the ingest side sends to the agent and turns into the fleet state peers mask with.
//!
//! It reads keyframes back from the store rather than taking them from ingest directly, so it sees exactly
//! what is durable, and a restarted server rebuilds the same map from the store before it carries on.
//!
//! # One world for the fleet
//! Each merged map has its own world frame until loops join them. Corrections and the fleet state speak of
//! one world, so they are published for the robots of the *fleet map*: the merged map holding the most
//! robots (ties: the one with the most keyframes, then the smallest id). Robots outside it get no
//! correction yet, so peers neither mask them in a wrong frame nor are masked by them.

use std::collections::{BTreeMap, BTreeSet};
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use af_common::protocol::{Correction, EpochCorrection, KeyframeId};
use af_map::config::MapperConfig;
use af_map::mapper::Mapper;
use af_map::snapshot::MapId;
use af_map::vocab::Vocabulary;
use nalgebra::Isometry3;

use crate::api::SnapshotCell;
use crate::ingest::Server;
use crate::store::Store;

/// How the live mapping runs.
#[derive(Debug, Clone)]
pub struct MappingOptions {
    pub config: MapperConfig,
    /// Robots whose start is known from the fleet file: `T_world_cam` at their first frame, taken to be
    /// the first keyframe of epoch 0.
    pub known_starts: BTreeMap<String, Isometry3<f64>>,
    /// Longest time new keyframes wait for an optimisation when no loop forces one sooner.
    pub batch: Duration,
    /// Keyframes read from the store per step.
    pub chunk: usize,
}

impl Default for MappingOptions {
    fn default() -> Self {
        Self {
            config: MapperConfig::default(),
            known_starts: BTreeMap::new(),
            batch: Duration::from_millis(500),
            chunk: 64,
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum MappingError {
    #[error("vocabulary {path}: {message}")]
    Vocabulary { path: PathBuf, message: String },
    #[error("mapping: {0}")]
    Map(#[from] af_map::mapper::MapError),
    #[error(transparent)]
    Store(#[from] crate::store::StoreError),
    #[error("cannot start the mapping thread: {0}")]
    Thread(std::io::Error),
}

/// The running mapping thread.
pub struct MappingHandle {
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl MappingHandle {
    /// Stops the thread after its current step.
    pub fn shutdown(mut self) {
        self.stop_thread();
    }

    fn stop_thread(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

impl Drop for MappingHandle {
    fn drop(&mut self) {
        self.stop_thread();
    }
}

/// A mapper ready to run: the vocabulary is loaded (the slow part), so that starting it once the link is
/// up costs nothing.
pub struct PreparedMapping {
    mapper: Mapper,
    options: MappingOptions,
}

/// Loads the vocabulary and builds the mapper.
pub fn prepare(vocab_path: &std::path::Path, options: MappingOptions) -> Result<PreparedMapping, MappingError> {
    let vocab = Vocabulary::load(vocab_path)
        .map_err(|e| MappingError::Vocabulary { path: vocab_path.to_path_buf(), message: e.to_string() })?;
    let mapper = Mapper::new(options.config.clone(), Arc::new(vocab))?;
    Ok(PreparedMapping { mapper, options })
}

impl PreparedMapping {
    /// Starts the mapping thread on `server`'s store, publishing snapshots into `snapshots`.
    pub fn start(self, server: Arc<Server>, snapshots: SnapshotCell) -> Result<MappingHandle, MappingError> {
        let PreparedMapping { mut mapper, options } = self;
        // Graph versions only grow, across restarts too: continue after the highest one the store has seen.
        mapper.set_graph_version(server.fleet_view().graph_version);
        let store = Store::open_read_only(server.store_path())?;
        let stop = Arc::new(AtomicBool::new(false));
        let stop2 = stop.clone();
        let thread = std::thread::Builder::new()
            .name("af-mapping".into())
            .spawn(move || {
                let mut worker =
                    Worker { server, store, mapper, options, snapshots, cursor: 0, robots: BTreeSet::new() };
                if let Err(e) = worker.run(&stop2) {
                    tracing::error!("mapping stopped: {e}");
                }
            })
            .map_err(MappingError::Thread)?;
        Ok(MappingHandle { stop, thread: Some(thread) })
    }
}

struct Worker {
    server: Arc<Server>,
    store: Store,
    mapper: Mapper,
    options: MappingOptions,
    snapshots: SnapshotCell,
    /// Ingest-order id of the last keyframe fed to the mapper.
    cursor: i64,
    robots: BTreeSet<String>,
}

impl Worker {
    fn run(&mut self, stop: &AtomicBool) -> Result<(), MappingError> {
        let commits = self.server.commits();
        let mut dirty = false;
        let mut since = Instant::now();
        while !stop.load(Ordering::Relaxed) {
            let latest = commits.wait_after(self.cursor, Duration::from_millis(100));
            let (fed, loops) = self.feed()?;
            if fed == 0 && latest > self.cursor {
                // Waiting for a robot's hello: do not spin.
                std::thread::sleep(Duration::from_millis(50));
            }
            if fed > 0 && !dirty {
                dirty = true;
                since = Instant::now();
            }
            // Optimise at once after a loop or a merge, when caught up, and at least every `batch`.
            if dirty && (loops || fed == 0 || since.elapsed() >= self.options.batch) {
                self.optimise_and_publish()?;
                dirty = false;
            }
        }
        Ok(())
    }

    /// Feeds the next stored keyframes; returns how many, and whether any closed a loop.
    fn feed(&mut self) -> Result<(usize, bool), MappingError> {
        let batch = self.store.keyframes_after(self.cursor, self.options.chunk)?;
        let (mut fed, mut loops) = (0, false);
        for kf in batch {
            if !self.robots.contains(&kf.robot) {
                let view = self.server.fleet_view();
                let Some(hello) = view.robots.get(&kf.robot).and_then(|r| r.hello.clone()) else {
                    // A keyframe is only stored after its robot's hello, but be safe: retry later.
                    break;
                };
                let known = self
                    .options
                    .known_starts
                    .get(&kf.robot)
                    .filter(|_| kf.epoch == 0)
                    .map(|t_world_cam| t_world_cam * kf.keyframe.t_odom_cam.inverse());
                self.mapper.add_robot(&kf.robot, &hello, known)?;
                self.robots.insert(kf.robot.clone());
            }
            self.cursor = kf.id;
            fed += 1;
            match self.mapper.add_keyframe(&kf.robot, KeyframeId { epoch: kf.epoch, seq: kf.seq }, &kf.keyframe) {
                Ok(r) => {
                    loops |= !r.loops.is_empty() || !r.merges.is_empty();
                    for (a, b) in &r.merges {
                        tracing::info!("merged maps {}/{} and {}/{}", a.robot, a.epoch, b.robot, b.epoch);
                    }
                }
                // One bad keyframe (say, a gap left its odometry edge dangling) must not stop the mapping.
                Err(e) => tracing::warn!("keyframe {}/{}/{} not mapped: {e}", kf.robot, kf.epoch, kf.seq),
            }
        }
        Ok((fed, loops))
    }

    fn optimise_and_publish(&mut self) -> Result<(), MappingError> {
        let report = self.mapper.optimise()?;
        let snapshot = self.mapper.snapshot();
        let fleet_map = fleet_map(&snapshot);
        if let Some(world) = &fleet_map {
            for (robot, maps) in self.mapper.corrections() {
                let epochs: Vec<EpochCorrection> = maps
                    .iter()
                    .filter(|m| &m.merged == world)
                    .map(|m| EpochCorrection { epoch: m.epoch, t_world_odom: m.t_world_odom })
                    .collect();
                if epochs.is_empty() {
                    continue;
                }
                let correction = Correction { graph_version: report.graph_version, epochs };
                if let Err(e) = self.server.set_correction(&robot, correction) {
                    tracing::warn!("correction for {robot} not published: {e}");
                }
            }
        }
        self.snapshots.publish(snapshot);
        Ok(())
    }
}

/// The merged map that defines the fleet's world (see the module docs).
fn fleet_map(snapshot: &af_map::snapshot::Snapshot) -> Option<MapId> {
    let mut by_merged: BTreeMap<&MapId, (BTreeSet<&str>, usize)> = BTreeMap::new();
    for m in &snapshot.maps {
        let e = by_merged.entry(&m.merged).or_default();
        e.0.insert(m.id.robot.as_str());
        e.1 += m.keyframes;
    }
    by_merged
        .into_iter()
        .max_by(|a, b| (a.1.0.len(), a.1.1).cmp(&(b.1.0.len(), b.1.1)).then_with(|| b.0.cmp(a.0)))
        .map(|(id, _)| id.clone())
}
