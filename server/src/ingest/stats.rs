//! Link counters per robot: messages and bytes received, stored, duplicated, rejected (by reason).
//!
//! Counter names (the `counter` column of the store's `link_counters`):
//!
//! | counter             | counts                                                                    |
//! |---------------------|---------------------------------------------------------------------------|
//! | `received`          | every message on the robot's keys (keyframe, pose, hello), valid or not   |
//! | `received:<kind>`   | the same split by channel: `keyframe`, `pose`, `hello`                    |
//! | `stored`            | keyframes stored (and acknowledged)                                       |
//! | `duplicate`         | keyframes already stored, byte-identical (a resend): acknowledged again   |
//! | `out_of_order`      | keyframes ahead of the robot's watermark, dropped; the agent resends them |
//! | `gap`               | seqs skipped because the agent no longer holds them (see store `gaps`)    |
//! | `rejected:<reason>` | messages refused, e.g. `rejected:truncated`, `rejected:robot_mismatch`    |
//!
//! Every keyframe message ends up in exactly one of `stored`, `duplicate`, `out_of_order` or a
//! `rejected:*` counter. Reasons are [`WireError::reason`](af_common::protocol::WireError::reason)
//! labels plus the ingest's own: `bad_key` (a key that names no valid robot), `epoch_regressed` (a new
//! epoch below the robot's latest), `stamp_regressed` (a keyframe not after its predecessor),
//! `conflict` (a resent keyframe whose bytes differ from the stored one), `store_error` (the batch
//! failed to commit; the agent resends). Messages on keys naming no valid robot are counted under the
//! robot [`UNKNOWN_ROBOT`].

use std::collections::BTreeMap;

use crate::store::CounterRecord;

/// Robot name for messages whose key expression names no valid robot (never a valid id).
pub const UNKNOWN_ROBOT: &str = "*";

pub const RECEIVED: &str = "received";
pub const STORED: &str = "stored";
pub const DUPLICATE: &str = "duplicate";
pub const OUT_OF_ORDER: &str = "out_of_order";
pub const GAP: &str = "gap";

/// The counter name of a rejection reason.
pub fn rejected(reason: &str) -> String {
    format!("rejected:{reason}")
}

/// Messages and bytes of one counter.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Counter {
    pub messages: u64,
    pub bytes: u64,
}

impl Counter {
    fn add(&mut self, other: Counter) {
        self.messages += other.messages;
        self.bytes += other.bytes;
    }
}

/// A set of counters by robot and name.
#[derive(Debug, Default, Clone, PartialEq)]
pub struct Stats {
    counters: BTreeMap<(String, String), Counter>,
}

impl Stats {
    /// Starts from the totals saved in the store.
    pub fn from_records(records: &[CounterRecord]) -> Stats {
        let counters = records
            .iter()
            .map(|r| ((r.robot.clone(), r.counter.clone()), Counter { messages: r.messages, bytes: r.bytes }))
            .collect();
        Stats { counters }
    }

    pub fn add(&mut self, robot: &str, counter: &str, messages: u64, bytes: u64) {
        self.counters.entry((robot.to_string(), counter.to_string())).or_default().add(Counter { messages, bytes });
    }

    /// Counts one message of `bytes` bytes.
    pub fn count(&mut self, robot: &str, counter: &str, bytes: usize) {
        self.add(robot, counter, 1, bytes as u64);
    }

    /// Adds every counter of `other` into `self`.
    pub fn merge(&mut self, other: &Stats) {
        for ((robot, counter), c) in &other.counters {
            self.add(robot, counter, c.messages, c.bytes);
        }
    }

    pub fn get(&self, robot: &str, counter: &str) -> Counter {
        self.counters.get(&(robot.to_string(), counter.to_string())).copied().unwrap_or_default()
    }

    /// One robot's counters by name.
    pub fn robot(&self, robot: &str) -> BTreeMap<String, Counter> {
        self.counters.iter().filter(|((r, _), _)| r == robot).map(|((_, c), v)| (c.clone(), *v)).collect()
    }

    /// Sum of a robot's `rejected:*` counters.
    pub fn rejected_total(&self, robot: &str) -> Counter {
        let mut total = Counter::default();
        for ((r, c), v) in &self.counters {
            if r == robot && c.starts_with("rejected:") {
                total.add(*v);
            }
        }
        total
    }

    /// Every counter, by robot then name.
    pub fn records(&self) -> Vec<CounterRecord> {
        self.counters
            .iter()
            .map(|((robot, counter), c)| CounterRecord {
                robot: robot.clone(),
                counter: counter.clone(),
                messages: c.messages,
                bytes: c.bytes,
            })
            .collect()
    }

    pub fn is_empty(&self) -> bool {
        self.counters.is_empty()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counts_merge() {
        let mut s =
            Stats::from_records(&[CounterRecord { robot: "a".into(), counter: STORED.into(), messages: 2, bytes: 10 }]);
        let mut delta = Stats::default();
        assert!(delta.is_empty());
        delta.count("a", STORED, 5);
        delta.count("b", &rejected("truncated"), 3);
        delta.count("b", &rejected("oversized"), 7);
        s.merge(&delta);
        assert_eq!(s.get("a", STORED), Counter { messages: 3, bytes: 15 });
        assert_eq!(s.get("b", "rejected:truncated"), Counter { messages: 1, bytes: 3 });
        assert_eq!(s.rejected_total("b"), Counter { messages: 2, bytes: 10 });
        assert_eq!(s.robot("a").len(), 1);
        assert_eq!(s.records().len(), 3);
    }
}
