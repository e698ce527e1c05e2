//! Which keyframes to store: the per-robot, per-epoch watermarks and the rules that keep each epoch a
//! gap-free, duplicate-free, in-order sequence.
//!
//! An epoch's keyframes are stored strictly in seq order: seq `s` is stored only when `0..s` are (its
//! `next_seq` is `s`). A resend of a stored seq is a duplicate; a seq beyond `next_seq` (its
//! predecessors were lost in transit, e.g. while a link reconnected) is dropped and the agent, whose
//! outbox resends from the acknowledged watermark, sends the missing ones first. This go-back-N costs a
//! few resent keyframes after a link loss and buys a store in which every acknowledged watermark means
//! "all of `0..next_seq`", which is what the agents' outboxes and the odometry chain of the pose graph
//! rely on.
//!
//! Decisions are made against an overlay of the batch being written, so a batch that fails to commit
//! leaves the committed state untouched ([`Sequencer::commit`] / [`Sequencer::discard`]).

use std::collections::{BTreeMap, HashMap};

use crate::store::{EpochRecord, GapRecord};

#[derive(Debug, Clone, Copy, PartialEq)]
struct EpochSeq {
    next_seq: u64,
    last_stamp: Option<f64>,
}

/// What to do with a keyframe.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Decision {
    /// It is the epoch's next seq: store it.
    Store,
    /// Already stored: compare bytes, acknowledge again.
    Duplicate,
    /// Ahead of the watermark: drop, the agent resends in order.
    OutOfOrder { next_seq: u64 },
    /// Refused, with the counter reason.
    Reject(&'static str),
}

/// A gap to record because an agent announced it no longer holds seqs the server never received.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Gap {
    pub epoch: u32,
    pub from_seq: u64,
    pub to_seq: u64,
}

/// Watermarks of every robot's epochs.
#[derive(Debug, Default)]
pub struct Sequencer {
    committed: HashMap<String, BTreeMap<u32, EpochSeq>>,
    overlay: HashMap<String, BTreeMap<u32, EpochSeq>>,
}

impl Sequencer {
    /// Rebuilds the state from the store.
    pub fn from_records(epochs: &[(String, EpochRecord)]) -> Sequencer {
        let mut committed: HashMap<String, BTreeMap<u32, EpochSeq>> = HashMap::new();
        for (robot, e) in epochs {
            committed
                .entry(robot.clone())
                .or_default()
                .insert(e.epoch, EpochSeq { next_seq: e.next_seq, last_stamp: e.last_stamp });
        }
        Sequencer { committed, overlay: HashMap::new() }
    }

    fn epoch(&self, robot: &str, epoch: u32) -> Option<EpochSeq> {
        let find = |m: &HashMap<String, BTreeMap<u32, EpochSeq>>| m.get(robot).and_then(|e| e.get(&epoch)).copied();
        find(&self.overlay).or_else(|| find(&self.committed))
    }

    fn latest_epoch(&self, robot: &str) -> Option<u32> {
        let last =
            |m: &HashMap<String, BTreeMap<u32, EpochSeq>>| m.get(robot).and_then(|e| e.keys().next_back().copied());
        last(&self.overlay).max(last(&self.committed))
    }

    fn set(&mut self, robot: &str, epoch: u32, e: EpochSeq) {
        self.overlay.entry(robot.to_string()).or_default().insert(epoch, e);
    }

    /// Lowest seq of the epoch not stored (0 for an unknown epoch).
    pub fn next_seq(&self, robot: &str, epoch: u32) -> u64 {
        self.epoch(robot, epoch).map_or(0, |e| e.next_seq)
    }

    /// A robot's epochs from `from_epoch` on, with their watermarks, in increasing order.
    pub fn watermarks(&self, robot: &str, from_epoch: u32) -> Vec<(u32, u64)> {
        let mut all: BTreeMap<u32, u64> = BTreeMap::new();
        for m in [&self.committed, &self.overlay] {
            if let Some(epochs) = m.get(robot) {
                all.extend(epochs.range(from_epoch..).map(|(k, v)| (*k, v.next_seq)));
            }
        }
        all.into_iter().collect()
    }

    /// Decides about keyframe `(epoch, seq)` with capture time `stamp`.
    pub fn decide(&self, robot: &str, epoch: u32, seq: u64, stamp: f64) -> Decision {
        if i64::try_from(seq).is_err() {
            return Decision::Reject("seq_out_of_range");
        }
        let Some(e) = self.epoch(robot, epoch) else {
            // A new epoch: a robot's odom frames are numbered in the order it creates them.
            if self.latest_epoch(robot).is_some_and(|latest| epoch < latest) {
                return Decision::Reject("epoch_regressed");
            }
            return if seq == 0 { Decision::Store } else { Decision::OutOfOrder { next_seq: 0 } };
        };
        if seq < e.next_seq {
            Decision::Duplicate
        } else if seq > e.next_seq {
            Decision::OutOfOrder { next_seq: e.next_seq }
        } else if e.last_stamp.is_some_and(|last| stamp <= last) {
            Decision::Reject("stamp_regressed")
        } else {
            Decision::Store
        }
    }

    /// Records that keyframe `(epoch, seq)` is stored in the current batch. `decide` must have said
    /// [`Decision::Store`].
    pub fn stored(&mut self, robot: &str, epoch: u32, seq: u64, stamp: f64) {
        self.set(robot, epoch, EpochSeq { next_seq: seq + 1, last_stamp: Some(stamp) });
    }

    /// The gap implied by an agent announcing that its oldest unacknowledged keyframe is `(epoch, seq)`:
    /// everything of the epoch before `seq` was acknowledged once, so what the server lacks of it is
    /// gone. `None` when the server has all of it (the normal case) or when the epoch is older than the
    /// robot's latest epoch (nothing can be stored there any more).
    pub fn gap_before(&self, robot: &str, epoch: u32, seq: u64) -> Option<Gap> {
        if i64::try_from(seq).is_err() {
            return None;
        }
        match self.epoch(robot, epoch) {
            Some(e) if e.next_seq < seq => Some(Gap { epoch, from_seq: e.next_seq, to_seq: seq }),
            Some(_) => None,
            None if seq > 0 && self.latest_epoch(robot).is_none_or(|l| epoch >= l) => {
                Some(Gap { epoch, from_seq: 0, to_seq: seq })
            }
            None => None,
        }
    }

    /// Applies a gap in the current batch.
    pub fn skip(&mut self, robot: &str, gap: &Gap) {
        let last_stamp = self.epoch(robot, gap.epoch).and_then(|e| e.last_stamp);
        self.set(robot, gap.epoch, EpochSeq { next_seq: gap.to_seq, last_stamp });
    }

    /// The batch committed: its decisions become the state.
    pub fn commit(&mut self) {
        for (robot, epochs) in self.overlay.drain() {
            self.committed.entry(robot).or_default().extend(epochs);
        }
    }

    /// The batch failed: forget its decisions.
    pub fn discard(&mut self) {
        self.overlay.clear();
    }
}

impl From<&GapRecord> for Gap {
    fn from(g: &GapRecord) -> Gap {
        Gap { epoch: g.epoch, from_seq: g.from_seq, to_seq: g.to_seq }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn epochs_fill_in_order() {
        let mut s = Sequencer::default();
        assert_eq!(s.decide("a", 0, 1, 1.0), Decision::OutOfOrder { next_seq: 0 });
        assert_eq!(s.decide("a", 0, 0, 1.0), Decision::Store);
        s.stored("a", 0, 0, 1.0);
        assert_eq!(s.decide("a", 0, 0, 1.0), Decision::Duplicate);
        assert_eq!(s.decide("a", 0, 1, 1.0), Decision::Reject("stamp_regressed"));
        assert_eq!(s.decide("a", 0, 1, 2.0), Decision::Store);
        assert_eq!(s.decide("a", 0, 3, 3.0), Decision::OutOfOrder { next_seq: 1 });
        s.commit();
        s.stored("a", 0, 1, 2.0);
        s.stored("a", 2, 0, 5.0);
        s.discard();
        assert_eq!(s.next_seq("a", 0), 1);
        assert_eq!(s.watermarks("a", 0), vec![(0, 1)]);
        s.stored("a", 2, 0, 5.0);
        assert_eq!(s.decide("a", 1, 0, 9.0), Decision::Reject("epoch_regressed"));
        assert_eq!(s.watermarks("a", 1), vec![(2, 1)]);
        // Other robots are independent.
        assert_eq!(s.decide("b", 0, 0, 0.0), Decision::Store);
        assert_eq!(s.decide("a", 0, u64::MAX, 9.0), Decision::Reject("seq_out_of_range"));
    }

    proptest::proptest! {
        /// Whatever order, repetition and loss the keyframes of two robots arrive with, and however often
        /// batches fail, what is stored is each epoch's seqs 0, 1, 2... exactly once and in order, and an
        /// agent resending from the acknowledged watermark always completes it.
        #[test]
        fn any_arrival_order_stores_each_epoch_in_order_once(
            arrivals in proptest::collection::vec((0usize..2, 0u32..3, 0u64..12, proptest::bool::weighted(0.1)), 0..300),
        ) {
            let robots = ["a", "b"];
            let mut s = Sequencer::default();
            let mut stored: Vec<(usize, u32, u64)> = Vec::new();
            let mut batch: Vec<(usize, u32, u64)> = Vec::new();
            let stamp = |e: u32, q: u64| f64::from(e) * 1000.0 + q as f64;
            let apply = |s: &mut Sequencer, batch: &mut Vec<(usize, u32, u64)>, r: usize, e: u32, q: u64| {
                if s.decide(robots[r], e, q, stamp(e, q)) == Decision::Store {
                    s.stored(robots[r], e, q, stamp(e, q));
                    batch.push((r, e, q));
                }
            };
            for (r, e, q, fail) in arrivals {
                apply(&mut s, &mut batch, r, e, q);
                if fail {
                    s.discard();
                    batch.clear();
                } else {
                    s.commit();
                    stored.append(&mut batch);
                }
            }
            // The agents resend from the watermarks until seqs 0..12 of every epoch the server can still
            // take (a known one, or a new one not below the latest) are in.
            for (r, robot) in robots.iter().enumerate() {
                for e in 0..3u32 {
                    let known = s.watermarks(robot, 0);
                    let latest = known.iter().map(|w| w.0).max();
                    if !known.iter().any(|w| w.0 == e) && latest.is_some_and(|l| e < l) {
                        continue;
                    }
                    for q in s.next_seq(robot, e)..12 {
                        apply(&mut s, &mut batch, r, e, q);
                    }
                    s.commit();
                    stored.append(&mut batch);
                    proptest::prop_assert_eq!(s.next_seq(robot, e), 12);
                }
            }
            for (r, robot) in robots.iter().enumerate() {
                for e in 0..3u32 {
                    let seqs: Vec<u64> = stored.iter().filter(|x| x.0 == r && x.1 == e).map(|x| x.2).collect();
                    let n = seqs.len() as u64;
                    proptest::prop_assert_eq!(seqs, (0..n).collect::<Vec<_>>());
                    proptest::prop_assert_eq!(s.next_seq(robot, e), n);
                }
            }
        }
    }

    #[test]
    fn gaps_only_where_the_server_is_behind() {
        let mut s = Sequencer::default();
        s.stored("a", 3, 0, 1.0);
        s.commit();
        assert_eq!(s.gap_before("a", 3, 1), None);
        assert_eq!(s.gap_before("a", 3, 0), None);
        let g = s.gap_before("a", 3, 7).unwrap();
        assert_eq!(g, Gap { epoch: 3, from_seq: 1, to_seq: 7 });
        s.skip("a", &g);
        assert_eq!(s.decide("a", 3, 7, 2.0), Decision::Store);
        assert_eq!(s.gap_before("a", 2, 5), None, "older epochs cannot be filled");
        assert_eq!(s.gap_before("a", 4, 2), Some(Gap { epoch: 4, from_seq: 0, to_seq: 2 }));
        assert_eq!(s.gap_before("b", 0, 0), None);
    }
}
