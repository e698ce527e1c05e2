//! Keyframe database for place recognition: an inverted index `word -> (keyframe, weight)` scored with
//! DBoW2's L1 score, and the candidate selection of DBoW2 / ORB-SLAM.
//!
//! # Query
//! For a query keyframe `q` of map `m` (one robot epoch) the database:
//! 1. scores every stored keyframe sharing a word with `q` through the inverted index, skipping the
//!    keyframes of `m` among its `recent_window` latest ones (they trivially look alike);
//! 2. keeps those scoring at least `max(min_score, min_score_ratio * s(q, prev))`, where `prev` is the
//!    previous keyframe of `m` (DBoW2's normalisation: how alike a place looks to itself a moment later);
//! 3. groups each survivor with its temporal neighbours (keyframes of the same map within `group_radius`
//!    positions that also survived) and keeps the groups whose summed score reaches `group_ratio` times
//!    the best group's: an isolated look-alike has no neighbours to back it up, a real revisit has;
//! 4. asks for consistency across consecutive queries of the same map: a group counts when the previous
//!    query of `m` had an overlapping group (same map, neighbouring positions); a candidate is returned
//!    when `consistency` earlier queries in a row agreed with it.
//!
//! The database knows keyframes by a caller's id (`u32`), their map (`u32`) and their position within
//! the map (`u32`, growing in the map's keyframe order).

use std::collections::HashMap;

use serde::{Deserialize, Serialize};

use crate::vocab::BowVector;

/// Settings of the candidate selection (see the module docs).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DatabaseConfig {
    /// Latest keyframes of the query's own map that are never candidates.
    pub recent_window: u32,
    /// Absolute floor of the L1 score of a candidate.
    pub min_score: f32,
    /// Fraction of the query's score against its map's previous keyframe that a candidate must reach.
    pub min_score_ratio: f32,
    /// Positions either side of a keyframe that form its temporal group.
    pub group_radius: u32,
    /// Fraction of the best group's summed score that a group must reach.
    pub group_ratio: f32,
    /// Earlier consecutive queries of the same map that must have agreed with a group (0: none).
    pub consistency: u32,
    /// Candidates returned per query at most (best groups first).
    pub max_candidates: usize,
}

impl Default for DatabaseConfig {
    fn default() -> Self {
        Self {
            recent_window: 20,
            min_score: 0.01,
            min_score_ratio: 0.3,
            group_radius: 3,
            group_ratio: 0.75,
            consistency: 1,
            max_candidates: 3,
        }
    }
}

/// A place-recognition candidate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Candidate {
    /// The group's best keyframe.
    pub id: u32,
    pub map: u32,
    pub score: f32,
    /// Summed score of its temporal group.
    pub group_score: f32,
    /// Earlier consecutive queries that agreed with the group.
    pub consistency: u32,
}

#[derive(Debug, Clone)]
struct Entry {
    id: u32,
    map: u32,
    position: u32,
}

/// A group remembered for the consistency test: map and position range.
#[derive(Debug, Clone, Copy)]
struct Group {
    map: u32,
    lo: u32,
    hi: u32,
    count: u32,
}

#[derive(Debug, Clone, Default)]
pub struct Database {
    config: DatabaseConfig,
    /// Per word: `(entry index, weight)`.
    inverted: Vec<Vec<(u32, f32)>>,
    entries: Vec<Entry>,
    by_id: HashMap<u32, u32>,
    /// Per map: entry index by position, for the temporal groups.
    by_map: HashMap<u32, HashMap<u32, u32>>,
    /// Latest position stored per map.
    latest: HashMap<u32, u32>,
    /// Groups of the previous query of each map.
    previous: HashMap<u32, Vec<Group>>,
}

impl Database {
    pub fn new(config: DatabaseConfig, words: usize) -> Self {
        Self { config, inverted: vec![Vec::new(); words], ..Default::default() }
    }

    pub fn len(&self) -> usize {
        self.entries.len()
    }

    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }

    /// Stores a keyframe. Words beyond the vocabulary given to [`Database::new`] are ignored.
    pub fn add(&mut self, id: u32, map: u32, position: u32, bow: &BowVector) {
        let e = self.entries.len() as u32;
        self.entries.push(Entry { id, map, position });
        self.by_id.insert(id, e);
        self.by_map.entry(map).or_default().insert(position, e);
        let latest = self.latest.entry(map).or_insert(position);
        *latest = (*latest).max(position);
        for &(w, x) in &bow.0 {
            if let Some(list) = self.inverted.get_mut(w as usize) {
                list.push((e, x));
            }
        }
    }

    /// Candidates for a query keyframe of `map` at `position` (not yet stored), with `prev`, the BoW of the
    /// map's previous keyframe when it has one. Updates the map's consistency state.
    pub fn query(&mut self, map: u32, position: u32, bow: &BowVector, prev: Option<&BowVector>) -> Vec<Candidate> {
        let c = &self.config;
        // Dense scores by entry (a hash map per query costs more than the scoring itself at thousands of
        // keyframes); `UNSCORED` marks entries sharing no word, or below the floor.
        const UNSCORED: f32 = f32::NEG_INFINITY;
        let mut scores = vec![UNSCORED; self.entries.len()];
        let mut touched: Vec<u32> = Vec::new();
        for &(w, x) in &bow.0 {
            let Some(list) = self.inverted.get(w as usize) else {
                continue;
            };
            for &(e, y) in list {
                let entry = &self.entries[e as usize];
                if entry.map == map && entry.position + c.recent_window >= position {
                    continue;
                }
                let s = &mut scores[e as usize];
                if *s == UNSCORED {
                    *s = 0.0;
                    touched.push(e);
                }
                *s += x.min(y);
            }
        }
        let floor = prev.map_or(0.0, |p| c.min_score_ratio * bow.score(p)).max(c.min_score);
        let mut survivors: Vec<(u32, f32)> = Vec::new();
        for &e in &touched {
            let s = scores[e as usize];
            if s >= floor {
                survivors.push((e, s));
            } else {
                scores[e as usize] = UNSCORED;
            }
        }
        // Temporal groups around every survivor; one group per best keyframe.
        let mut groups: Vec<(u32, f32, f32, u32, u32)> = Vec::new(); // (best entry, best score, sum, lo, hi)
        let mut seen_best = std::collections::HashSet::new();
        survivors.sort_by(|a, b| b.1.total_cmp(&a.1).then(a.0.cmp(&b.0)));
        for (e, s) in survivors {
            let entry = &self.entries[e as usize];
            let positions = &self.by_map[&entry.map];
            let (mut best, mut best_s, mut sum) = (e, s, 0.0f32);
            let lo = entry.position.saturating_sub(c.group_radius);
            let hi = entry.position + c.group_radius;
            for p in lo..=hi {
                if let Some(&n) = positions.get(&p)
                    && scores[n as usize] != UNSCORED
                {
                    let ns = scores[n as usize];
                    sum += ns;
                    if ns > best_s || (ns == best_s && n < best) {
                        best = n;
                        best_s = ns;
                    }
                }
            }
            if seen_best.insert(best) {
                groups.push((best, best_s, sum, lo, hi));
            }
        }
        let top = groups.iter().map(|g| g.2).fold(0.0f32, f32::max);
        groups.retain(|g| g.2 >= c.group_ratio * top);
        groups.sort_by(|a, b| b.2.total_cmp(&a.2).then(a.0.cmp(&b.0)));
        let previous = self.previous.remove(&map).unwrap_or_default();
        let mut current = Vec::with_capacity(groups.len());
        let mut out = Vec::new();
        for &(best, best_s, sum, lo, hi) in &groups {
            let gmap = self.entries[best as usize].map;
            let count = previous
                .iter()
                .filter(|g| g.map == gmap && g.lo <= hi + c.group_radius && lo <= g.hi + c.group_radius)
                .map(|g| g.count + 1)
                .max()
                .unwrap_or(0);
            current.push(Group { map: gmap, lo, hi, count });
            if count >= c.consistency && out.len() < c.max_candidates {
                out.push(Candidate {
                    id: self.entries[best as usize].id,
                    map: gmap,
                    score: best_s,
                    group_score: sum,
                    consistency: count,
                });
            }
        }
        self.previous.insert(map, current);
        out
    }

    /// Whether a keyframe id is stored.
    pub fn contains(&self, id: u32) -> bool {
        self.by_id.contains_key(&id)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn bow(words: &[u32]) -> BowVector {
        let x = 1.0 / words.len() as f32;
        BowVector(words.iter().map(|&w| (w, x)).collect())
    }

    #[test]
    fn finds_revisit_after_consistent_queries_and_skips_recent() {
        let config = DatabaseConfig { recent_window: 5, consistency: 1, ..Default::default() };
        let mut db = Database::new(config, 1000);
        // Map 0: 30 places with distinct words, places 3..6 share words with the later revisit.
        let place = |p: u32| -> Vec<u32> { (0..20).map(|i| p * 20 + i).collect() };
        for p in 0..30 {
            db.add(p, 0, p, &bow(&place(p)));
        }
        // Map 1 revisits places 3, 4, 5 in a row.
        let mut found = Vec::new();
        for (i, p) in [3u32, 4, 5].iter().enumerate() {
            let q = bow(&place(*p));
            let prev = if i > 0 { Some(bow(&place(*p - 1))) } else { None };
            found.push(db.query(1, i as u32, &q, prev.as_ref()));
            db.add(100 + i as u32, 1, i as u32, &q);
        }
        assert!(found[0].is_empty(), "first query has no earlier agreeing query");
        assert_eq!(found[1].first().map(|c| c.id), Some(4));
        assert_eq!(found[2].first().map(|c| c.id), Some(5));
        // The map's own latest keyframes are never candidates.
        let q = bow(&place(29));
        for _ in 0..3 {
            assert!(db.query(0, 30, &q, None).iter().all(|c| c.id < 25));
        }
    }
}
