//! The ingest thread: batches of keyframes and hellos validated, stored in one transaction each,
//! committed, then acknowledged.

use std::collections::{BTreeMap, BTreeSet};
use std::sync::Arc;
use std::sync::mpsc::{Receiver, RecvTimeoutError};
use std::time::Duration;

use af_common::keyexpr::{Channel, robot_key};
use af_common::protocol::{Ack, AckWatermark, Envelope, Payload};
use zenoh::qos::Priority;

use super::sequencer::{Decision, Sequencer};
use super::stats::{self, Stats};
use super::{Event, IngestConfig, IngestError, Shared, lock, now_ms};
use crate::store::{Batch, NewKeyframe, Store, StoreError};

pub(super) struct Worker {
    store: Store,
    seq: Sequencer,
    shared: Arc<Shared>,
    config: IngestConfig,
}

/// What one batch will acknowledge, by robot.
#[derive(Default)]
struct Acks {
    /// Epochs whose watermark to send.
    epochs: BTreeMap<String, BTreeSet<u32>>,
    /// Robots that said hello: send every epoch from this one on.
    from_epoch: BTreeMap<String, u32>,
}

/// Results of a batch that only count once it is committed.
#[derive(Default)]
struct Outcomes {
    stats: Stats,
    /// Keyframes counted in `stats`, by robot: bytes of each, to recount as `store_error` on failure.
    pending: Vec<(String, usize)>,
    last_id: i64,
}

impl Worker {
    pub(super) fn new(store: Store, seq: Sequencer, shared: Arc<Shared>, config: IngestConfig) -> Worker {
        Worker { store, seq, shared, config }
    }

    pub(super) fn run(mut self, rx: Receiver<Event>) -> Result<(), IngestError> {
        // Marks the thread stopped however it ends, a panic included, so `/healthz` turns unhealthy.
        struct Running<'a>(&'a Shared);
        impl Drop for Running<'_> {
            fn drop(&mut self) {
                lock(&self.0.health).running = false;
            }
        }
        let shared = self.shared.clone();
        let _running = Running(&shared);
        let flush = Duration::from_millis(self.config.flush_interval_ms);
        let mut stopping = false;
        while !stopping {
            let mut batch = Vec::new();
            let mut bytes = 0;
            match rx.recv_timeout(flush) {
                Ok(Event::Stop) | Err(RecvTimeoutError::Disconnected) => stopping = true,
                Ok(ev) => {
                    bytes += ev.bytes();
                    batch.push(ev);
                }
                Err(RecvTimeoutError::Timeout) => {}
            }
            while !stopping && batch.len() < self.config.batch_messages && bytes < self.config.batch_bytes {
                match rx.try_recv() {
                    Ok(Event::Stop) => stopping = true,
                    Ok(ev) => {
                        bytes += ev.bytes();
                        batch.push(ev);
                    }
                    Err(_) => break,
                }
            }
            let idle = batch.is_empty()
                && lock(&self.shared.unsaved).is_empty()
                && lock(&self.shared.view).unsaved_poses.is_empty();
            if idle {
                continue;
            }
            match self.process(batch) {
                Ok(()) => {
                    let mut h = lock(&self.shared.health);
                    h.last_commit_ms = Some(now_ms());
                    h.consecutive_failures = 0;
                    h.last_error = None;
                }
                Err(e) => {
                    // Nothing of the batch was acknowledged; the agents resend it.
                    tracing::error!("ingest batch not stored: {e}");
                    let mut h = lock(&self.shared.health);
                    h.consecutive_failures += 1;
                    h.last_error = Some(e.to_string());
                }
            }
        }
        Ok(())
    }

    fn process(&mut self, batch: Vec<Event>) -> Result<(), StoreError> {
        let mut acks = Acks::default();
        let mut out = Outcomes::default();
        let unsaved = std::mem::take(&mut *lock(&self.shared.unsaved));
        let poses = std::mem::take(&mut lock(&self.shared.view).unsaved_poses);
        let result = self.write(&batch, &unsaved, &poses, &mut acks, &mut out);
        match result {
            Ok(()) => {
                self.seq.commit();
                lock(&self.shared.stats).merge(&out.stats);
                if out.last_id > 0 {
                    self.shared.commits.publish(out.last_id);
                }
                self.acknowledge(acks);
                Ok(())
            }
            Err(e) => {
                self.seq.discard();
                // Put back what was not saved, and count the keyframes of the batch as failed.
                let mut back = lock(&self.shared.unsaved);
                back.merge(&unsaved);
                for (robot, bytes) in &out.pending {
                    back.count(robot, &stats::rejected("store_error"), *bytes);
                    lock(&self.shared.stats).count(robot, &stats::rejected("store_error"), *bytes);
                }
                drop(back);
                let mut view = lock(&self.shared.view);
                for (robot, message) in poses {
                    view.unsaved_poses.entry(robot).or_insert(message);
                }
                Err(e)
            }
        }
    }

    fn write(
        &mut self,
        batch: &[Event],
        unsaved: &Stats,
        poses: &BTreeMap<String, Vec<u8>>,
        acks: &mut Acks,
        out: &mut Outcomes,
    ) -> Result<(), StoreError> {
        let mut tx = self.store.batch()?;
        for ev in batch {
            match ev {
                Event::Keyframe { key, bytes, at_ms } => {
                    keyframe(&self.shared, &mut self.seq, &mut tx, key, bytes, *at_ms, acks, out)?
                }
                Event::Hello { key, bytes, at_ms } => {
                    hello(&self.shared, &mut self.seq, &mut tx, key, bytes, *at_ms, acks, out)?
                }
                Event::Presence { robot, connected, at_ms } => tx.set_presence(robot, *connected, *at_ms)?,
                Event::Stop => {}
            }
        }
        let now = now_ms();
        for (robot, message) in poses {
            tx.set_pose(robot, message, now)?;
        }
        for r in unsaved.records().iter().chain(out.stats.records().iter()) {
            tx.add_counter(&r.robot, &r.counter, r.messages, r.bytes)?;
        }
        tx.commit()
    }

    fn acknowledge(&self, acks: Acks) {
        let mut robots: BTreeMap<String, BTreeMap<u32, u64>> = BTreeMap::new();
        for (robot, epochs) in acks.epochs {
            let w = robots.entry(robot.clone()).or_default();
            for e in epochs {
                w.insert(e, self.seq.next_seq(&robot, e));
            }
        }
        for (robot, from) in acks.from_epoch {
            robots.entry(robot.clone()).or_default().extend(self.seq.watermarks(&robot, from));
        }
        let max = self.shared.limits.max_epochs;
        for (robot, marks) in robots {
            if marks.is_empty() {
                continue;
            }
            // The agent resends oldest first, so the oldest epochs are the ones it needs.
            let watermarks =
                marks.into_iter().take(max).map(|(epoch, next_seq)| AckWatermark { epoch, next_seq }).collect();
            let sent =
                robot_key(&self.shared.fleet, &robot, Channel::Ack).map_err(super::IngestError::from).and_then(|key| {
                    self.shared.publish(&key, &robot, Payload::Ack(Ack { watermarks }), Priority::InteractiveHigh)
                });
            if let Err(e) = sent {
                tracing::warn!(robot, "ack not published: {e}");
            }
        }
    }
}

#[allow(clippy::too_many_arguments)]
fn keyframe(
    shared: &Shared,
    seq: &mut Sequencer,
    tx: &mut Batch<'_>,
    key: &str,
    bytes: &[u8],
    at_ms: i64,
    acks: &mut Acks,
    out: &mut Outcomes,
) -> Result<(), StoreError> {
    let Some(k) = shared.accept_key(key, Channel::Keyframe, bytes.len()) else { return Ok(()) };
    let robot = k.robot_id().unwrap_or(stats::UNKNOWN_ROBOT);
    lock(&shared.view).seen(robot, at_ms);
    let env = match shared.decode(&k, bytes) {
        Ok(env) => env,
        Err(e) => {
            tracing::debug!(robot, "keyframe rejected: {e}");
            shared.count_now(robot, &stats::rejected(e.reason()), bytes.len());
            return Ok(());
        }
    };
    let Envelope { epoch, seq: s, payload: Payload::Keyframe(kf), .. } = &env else {
        shared.count_now(robot, &stats::rejected("kind_mismatch"), bytes.len());
        return Ok(());
    };
    tx.touch_robot(robot, at_ms)?;
    match seq.decide(robot, *epoch, *s, kf.stamp) {
        Decision::Store => {
            let id = tx.insert_keyframe(&NewKeyframe {
                robot,
                epoch: *epoch,
                seq: *s,
                keyframe: kf,
                message: bytes,
                received_ms: at_ms,
            })?;
            seq.stored(robot, *epoch, *s, kf.stamp);
            out.stats.count(robot, stats::STORED, bytes.len());
            out.pending.push((robot.to_string(), bytes.len()));
            out.last_id = out.last_id.max(id);
        }
        Decision::Duplicate => {
            if tx.stored_message(robot, *epoch, *s)?.is_some_and(|m| m == bytes) {
                out.stats.count(robot, stats::DUPLICATE, bytes.len());
            } else {
                tracing::warn!(
                    robot,
                    epoch,
                    seq = s,
                    "resent keyframe differs from the stored one; keeping the stored one"
                );
                out.stats.count(robot, &stats::rejected("conflict"), bytes.len());
            }
            out.pending.push((robot.to_string(), bytes.len()));
        }
        Decision::OutOfOrder { .. } => {
            out.stats.count(robot, stats::OUT_OF_ORDER, bytes.len());
            out.pending.push((robot.to_string(), bytes.len()));
        }
        Decision::Reject(reason) => {
            tracing::debug!(robot, epoch, seq = s, reason, "keyframe rejected");
            shared.count_now(robot, &stats::rejected(reason), bytes.len());
            return Ok(());
        }
    }
    // The watermark also tells an agent that sent ahead (out of order) where to resume.
    acks.epochs.entry(robot.to_string()).or_default().insert(*epoch);
    Ok(())
}

#[allow(clippy::too_many_arguments)]
fn hello(
    shared: &Shared,
    seq: &mut Sequencer,
    tx: &mut Batch<'_>,
    key: &str,
    bytes: &[u8],
    at_ms: i64,
    acks: &mut Acks,
    out: &mut Outcomes,
) -> Result<(), StoreError> {
    let Some(k) = shared.accept_key(key, Channel::Hello, bytes.len()) else { return Ok(()) };
    let robot = k.robot_id().unwrap_or(stats::UNKNOWN_ROBOT);
    let env = match shared.decode(&k, bytes) {
        Ok(env) => env,
        Err(e) => {
            tracing::debug!(robot, "hello rejected: {e}");
            shared.count_now(robot, &stats::rejected(e.reason()), bytes.len());
            return Ok(());
        }
    };
    let Payload::Hello(h) = &env.payload else {
        shared.count_now(robot, &stats::rejected("kind_mismatch"), bytes.len());
        return Ok(());
    };
    let from = h.oldest_unacked.unwrap_or(env.keyframe_id());
    if let Some(gap) = seq.gap_before(robot, from.epoch, from.seq) {
        tracing::warn!(
            robot,
            epoch = gap.epoch,
            from = gap.from_seq,
            to = gap.to_seq,
            "the agent no longer holds keyframes this store never received (was the store replaced?); skipping them"
        );
        tx.record_gap(robot, gap.epoch, gap.from_seq, gap.to_seq, at_ms)?;
        seq.skip(robot, &gap);
        out.stats.add(robot, stats::GAP, gap.to_seq - gap.from_seq, 0);
    }
    tx.set_hello(robot, bytes, at_ms)?;
    {
        let mut view = lock(&shared.view);
        view.seen(robot, at_ms);
        view.robot_mut(robot).hello = Some(h.clone());
    }
    let e = acks.from_epoch.entry(robot.to_string()).or_insert(from.epoch);
    *e = (*e).min(from.epoch);
    Ok(())
}
