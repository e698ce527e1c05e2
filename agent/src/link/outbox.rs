//! The durable outbox: keyframes waiting for the server's acknowledgement, on disk.
//!
//! An SQLite file (WAL) with one row per unacknowledged keyframe, holding the encoded message exactly as
//! it is (re)sent, so every resend is byte-identical and the server can tell a resend from a conflict.
//! A keyframe is committed here before [`Outbox::push`] returns, and deleted only when an
//! acknowledgement covers it, so a keyframe is either acknowledged (stored by the server) or still here,
//! whatever dies in between: the link, the server, or the agent.
//!
//! The file also remembers the last keyframe id ever queued (table `meta`), so an agent that restarts
//! continues its numbering, and which robot and fleet it belongs to, so that one robot's outbox is never
//! sent under another's name. Ids must be queued in order: the next seq of the current epoch, or seq 0 of
//! a later epoch, with stamps increasing within an epoch; that is the order the server stores in.

use std::path::{Path, PathBuf};
use std::time::Duration;

use af_common::link::Durability;
use af_common::protocol::{AckWatermark, KeyframeId};
use rusqlite::{Connection, OptionalExtension, params};

/// Errors of the outbox.
#[derive(Debug, thiserror::Error)]
pub enum OutboxError {
    #[error("outbox {path}: {source}")]
    Open {
        path: PathBuf,
        #[source]
        source: rusqlite::Error,
    },
    #[error("outbox: {0}")]
    Sqlite(#[from] rusqlite::Error),
    #[error("outbox {path} belongs to robot {found_robot} of fleet {found_fleet}, not {robot} of {fleet}")]
    WrongOwner { path: PathBuf, robot: String, fleet: String, found_robot: String, found_fleet: String },
    #[error("keyframe {next:?} cannot follow {last:?}: ids go (epoch, seq+1) or (a later epoch, 0)")]
    OutOfOrder { last: Option<KeyframeId>, next: KeyframeId },
    #[error("keyframe {next:?} has stamp {stamp}, not after the epoch's previous stamp {last}")]
    StampNotIncreasing { next: KeyframeId, stamp: f64, last: f64 },
    #[error("keyframe seq {0} does not fit an SQLite integer")]
    SeqOutOfRange(u64),
}

pub type Result<T> = std::result::Result<T, OutboxError>;

/// What is waiting.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Pending {
    pub keyframes: u64,
    pub bytes: u64,
    pub oldest: Option<KeyframeId>,
}

/// The outbox file.
pub struct Outbox {
    conn: Connection,
    last: Option<KeyframeId>,
    last_stamp: f64,
}

fn seq_sql(seq: u64) -> Result<i64> {
    i64::try_from(seq).map_err(|_| OutboxError::SeqOutOfRange(seq))
}

impl Outbox {
    /// Opens or creates the outbox of `robot` in `fleet`.
    pub fn open(path: impl AsRef<Path>, fleet: &str, robot: &str, durability: Durability) -> Result<Outbox> {
        let path = path.as_ref();
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            // A missing folder shows up as SQLite's "unable to open database file" below.
            let _ = std::fs::create_dir_all(dir);
        }
        let open_err = |source| OutboxError::Open { path: path.to_path_buf(), source };
        let conn = Connection::open(path).map_err(open_err)?;
        conn.busy_timeout(Duration::from_secs(10)).map_err(open_err)?;
        conn.pragma_update(None, "journal_mode", "WAL").map_err(open_err)?;
        conn.pragma_update(None, "synchronous", durability.sqlite_synchronous()).map_err(open_err)?;
        conn.execute_batch(
            "CREATE TABLE IF NOT EXISTS meta (
                 id INTEGER PRIMARY KEY CHECK (id = 1),
                 fleet TEXT NOT NULL, robot TEXT NOT NULL,
                 last_epoch INTEGER, last_seq INTEGER, last_stamp REAL);
             CREATE TABLE IF NOT EXISTS outbox (
                 epoch INTEGER NOT NULL, seq INTEGER NOT NULL, queued_ms INTEGER NOT NULL, message BLOB NOT NULL,
                 PRIMARY KEY (epoch, seq)) WITHOUT ROWID;",
        )
        .map_err(open_err)?;
        conn.execute("INSERT OR IGNORE INTO meta (id, fleet, robot) VALUES (1, ?1, ?2)", params![fleet, robot])?;
        let (found_fleet, found_robot, epoch, seq, stamp): (String, String, Option<u32>, Option<i64>, Option<f64>) =
            conn.query_row("SELECT fleet, robot, last_epoch, last_seq, last_stamp FROM meta", [], |r| {
                Ok((r.get(0)?, r.get(1)?, r.get(2)?, r.get(3)?, r.get(4)?))
            })?;
        if found_fleet != fleet || found_robot != robot {
            return Err(OutboxError::WrongOwner {
                path: path.to_path_buf(),
                robot: robot.into(),
                fleet: fleet.into(),
                found_robot,
                found_fleet,
            });
        }
        let last = epoch.zip(seq).map(|(epoch, seq)| KeyframeId { epoch, seq: seq.max(0) as u64 });
        Ok(Outbox { conn, last, last_stamp: stamp.unwrap_or(f64::NEG_INFINITY) })
    }

    /// The last keyframe id ever queued (acknowledged or not).
    pub fn last_id(&self) -> Option<KeyframeId> {
        self.last
    }

    /// Stamp of the last keyframe ever queued (`None` before the first).
    pub fn last_stamp(&self) -> Option<f64> {
        self.last.map(|_| self.last_stamp)
    }

    /// Queues a keyframe's encoded message durably.
    pub fn push(&mut self, id: KeyframeId, stamp: f64, message: &[u8], now_ms: i64) -> Result<()> {
        let in_order = match self.last {
            None => id.seq == 0,
            Some(l) => {
                (id.epoch == l.epoch && Some(id.seq) == l.seq.checked_add(1)) || (id.epoch > l.epoch && id.seq == 0)
            }
        };
        if !in_order {
            return Err(OutboxError::OutOfOrder { last: self.last, next: id });
        }
        let same_epoch = self.last.is_some_and(|l| l.epoch == id.epoch);
        // Written as a comparison that a NaN stamp fails too.
        if same_epoch && stamp.partial_cmp(&self.last_stamp) != Some(std::cmp::Ordering::Greater) {
            return Err(OutboxError::StampNotIncreasing { next: id, stamp, last: self.last_stamp });
        }
        let seq = seq_sql(id.seq)?;
        let tx = self.conn.transaction()?;
        tx.execute(
            "INSERT INTO outbox (epoch, seq, queued_ms, message) VALUES (?1, ?2, ?3, ?4)",
            params![id.epoch, seq, now_ms, message],
        )?;
        tx.execute("UPDATE meta SET last_epoch = ?1, last_seq = ?2, last_stamp = ?3", params![id.epoch, seq, stamp])?;
        tx.commit()?;
        self.last = Some(id);
        self.last_stamp = stamp;
        Ok(())
    }

    /// Deletes every keyframe the watermarks cover; returns how many.
    pub fn ack(&mut self, watermarks: &[AckWatermark]) -> Result<u64> {
        let tx = self.conn.transaction()?;
        let mut removed = 0;
        for w in watermarks {
            let below = i64::try_from(w.next_seq).unwrap_or(i64::MAX);
            removed += tx.execute("DELETE FROM outbox WHERE epoch = ?1 AND seq < ?2", params![w.epoch, below])? as u64;
        }
        tx.commit()?;
        Ok(removed)
    }

    /// Up to `limit` keyframes after `after` (from the oldest when `None`), in id order, restricted to
    /// one epoch (`epoch`) when given.
    pub fn after(
        &self,
        after: Option<KeyframeId>,
        epoch: Option<u32>,
        limit: usize,
    ) -> Result<Vec<(KeyframeId, Vec<u8>)>> {
        let (e, s) = match after {
            Some(k) => (i64::from(k.epoch), seq_sql(k.seq)?),
            None => (-1, -1),
        };
        let mut stmt = self.conn.prepare_cached(
            "SELECT epoch, seq, message FROM outbox WHERE (epoch, seq) > (?1, ?2) AND (?3 IS NULL OR epoch = ?3)
             ORDER BY epoch, seq LIMIT ?4",
        )?;
        let rows = stmt.query_map(params![e, s, epoch, limit.min(i64::MAX as usize) as i64], |r| {
            Ok((KeyframeId { epoch: r.get(0)?, seq: r.get::<_, i64>(1)?.max(0) as u64 }, r.get(2)?))
        })?;
        Ok(rows.collect::<rusqlite::Result<_>>()?)
    }

    /// Whether keyframe `id` is still waiting.
    pub fn contains(&self, id: KeyframeId) -> Result<bool> {
        Ok(self
            .conn
            .prepare_cached("SELECT 1 FROM outbox WHERE epoch = ?1 AND seq = ?2")?
            .query_row(params![id.epoch, seq_sql(id.seq)?], |_| Ok(()))
            .optional()?
            .is_some())
    }

    /// How much is waiting, and the oldest id.
    pub fn pending(&self) -> Result<Pending> {
        let (n, bytes): (i64, i64) =
            self.conn.query_row("SELECT COUNT(*), coalesce(sum(length(message)), 0) FROM outbox", [], |r| {
                Ok((r.get(0)?, r.get(1)?))
            })?;
        Ok(Pending { keyframes: n.max(0) as u64, bytes: bytes.max(0) as u64, oldest: self.oldest()? })
    }

    /// The oldest keyframe waiting.
    pub fn oldest(&self) -> Result<Option<KeyframeId>> {
        Ok(self
            .conn
            .prepare_cached("SELECT epoch, seq FROM outbox ORDER BY epoch, seq LIMIT 1")?
            .query_row([], |r| Ok(KeyframeId { epoch: r.get(0)?, seq: r.get::<_, i64>(1)?.max(0) as u64 }))
            .optional()?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn temp(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("af-outbox-test-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        dir.join("outbox.sqlite")
    }

    fn id(epoch: u32, seq: u64) -> KeyframeId {
        KeyframeId { epoch, seq }
    }

    #[test]
    fn keeps_order_survives_reopening_and_drains_on_ack() {
        let path = temp("order");
        {
            let mut o = Outbox::open(&path, "f", "a", Durability::Full).unwrap();
            assert_eq!(o.last_id(), None);
            assert!(matches!(o.push(id(0, 1), 0.0, b"x", 0), Err(OutboxError::OutOfOrder { .. })));
            for s in 0..5 {
                o.push(id(0, s), s as f64, &[s as u8; 10], 0).unwrap();
            }
            assert!(matches!(o.push(id(0, 6), 9.0, b"x", 0), Err(OutboxError::OutOfOrder { .. })));
            assert!(matches!(o.push(id(0, 5), 4.0, b"x", 0), Err(OutboxError::StampNotIncreasing { .. })));
            // A new epoch restarts at 0 and may restart the clock.
            o.push(id(2, 0), 1.0, b"e2", 0).unwrap();
            assert!(matches!(o.push(id(1, 0), 9.0, b"x", 0), Err(OutboxError::OutOfOrder { .. })));
        }
        let mut o = Outbox::open(&path, "f", "a", Durability::Full).unwrap();
        assert_eq!(o.last_id(), Some(id(2, 0)));
        assert_eq!(o.pending().unwrap(), Pending { keyframes: 6, bytes: 52, oldest: Some(id(0, 0)) });
        let all = o.after(None, None, 100).unwrap();
        assert_eq!(
            all.iter().map(|(k, _)| *k).collect::<Vec<_>>(),
            [0, 1, 2, 3, 4].map(|s| id(0, s)).into_iter().chain([id(2, 0)]).collect::<Vec<_>>()
        );
        assert_eq!(all[3].1, vec![3u8; 10]);
        assert_eq!(o.after(Some(id(0, 3)), None, 100).unwrap().len(), 2);
        assert_eq!(o.after(None, Some(0), 2).unwrap().len(), 2);
        assert_eq!(o.after(Some(id(0, 4)), Some(0), 10).unwrap().len(), 0);
        assert_eq!(o.ack(&[AckWatermark { epoch: 0, next_seq: 3 }]).unwrap(), 3);
        assert!(!o.contains(id(0, 2)).unwrap());
        assert!(o.contains(id(0, 3)).unwrap());
        assert_eq!(o.ack(&[AckWatermark { epoch: 0, next_seq: 3 }]).unwrap(), 0);
        assert_eq!(
            o.ack(&[AckWatermark { epoch: 0, next_seq: 5 }, AckWatermark { epoch: 2, next_seq: 1 }]).unwrap(),
            3
        );
        assert_eq!(o.pending().unwrap(), Pending { keyframes: 0, bytes: 0, oldest: None });
        // Numbering continues after everything was acknowledged.
        assert!(o.push(id(2, 0), 2.0, b"x", 0).is_err());
        o.push(id(2, 1), 2.0, b"x", 0).unwrap();
    }

    #[test]
    fn refuses_another_robots_outbox() {
        let path = temp("owner");
        drop(Outbox::open(&path, "f", "a", Durability::Normal).unwrap());
        let e = Outbox::open(&path, "f", "b", Durability::Normal).err().unwrap();
        assert!(matches!(e, OutboxError::WrongOwner { .. }), "{e}");
        assert!(Outbox::open(&path, "g", "a", Durability::Normal).is_err());
    }
}
