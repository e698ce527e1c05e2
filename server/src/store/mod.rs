//! The server's SQLite store: robots, epochs, keyframes and the link counters.
//!
//! One file (WAL journal) holds everything the server needs to restart where it stopped. The ingest
//! thread is the only writer of the tables below and commits a batch of keyframes before it
//! acknowledges any of them, so an acknowledged keyframe is on disk (with `synchronous = "full"`, even
//! across a power cut). Readers (mapping, API) open their own connection with [`Store::open_read_only`];
//! WAL lets them read while the writer writes.
//!
//! # Tables (schema `link`, version 1)
//! - `robots`: one row per robot ever heard of: first and last seen, liveliness (connected flag and
//!   when it last changed), its last `Hello` and latest `Pose` messages as received.
//! - `epochs`: per (robot, epoch), `next_seq` (keyframes `0..next_seq` are stored, except recorded gaps),
//!   the number of keyframes and the first and last stamps.
//! - `keyframes`: one row per keyframe, `id` in ingest order, the keyframe's id, stamp, `T_odom_cam`,
//!   the odometry edge's source, feature count, and the message exactly as received (`message`), which
//!   [`StoredKeyframe`] decodes. Keeping the message, not a second encoding, means what is stored is
//!   what was validated, and a resent duplicate can be compared byte for byte.
//! - `gaps`: seqs an agent no longer holds and the server never received (only after a store was lost
//!   or replaced while agents had already been acknowledged); logged, never silent.
//! - `link_counters`: per robot and counter (`received`, `stored`, `duplicate`, `rejected:<reason>`...),
//!   messages and bytes. See [`crate::ingest::stats`].
//!
//! Other modules keep their own tables in the same file and version them with [`Store::ensure_schema`].

use std::path::{Path, PathBuf};
use std::time::Duration;

use af_common::link::Durability;
use af_common::protocol::{self, Envelope, Hello, Keyframe, Limits, Payload, Pose};
use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion, Vector3};
use rusqlite::{Connection, OpenFlags, OptionalExtension, Transaction, params};
use serde::{Deserialize, Serialize};

/// Errors of the store.
#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    #[error("{path}: {source}")]
    Open {
        path: PathBuf,
        #[source]
        source: rusqlite::Error,
    },
    #[error("store: {0}")]
    Sqlite(#[from] rusqlite::Error),
    #[error("store schema {module} is at version {found}, newer than this build's {known}")]
    SchemaTooNew { module: String, found: i64, known: i64 },
    #[error("store: {what} {value} does not fit an SQLite integer")]
    OutOfRange { what: &'static str, value: u64 },
    #[error("store: stored {what} of robot {robot} does not decode: {source}")]
    Corrupt {
        what: &'static str,
        robot: String,
        #[source]
        source: protocol::WireError,
    },
}

pub type Result<T> = std::result::Result<T, StoreError>;

/// The `[store]` table of `configs/server.toml`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StoreConfig {
    /// SQLite file; created with its folder if missing.
    pub path: PathBuf,
    /// `"full"` (fsync at every commit) or `"normal"`; see [`Durability`].
    #[serde(default)]
    pub synchronous: Durability,
}

/// Limits for decoding stored messages: they were validated against the server's limits when they
/// arrived, and a later, tighter configuration must not make the store unreadable.
const STORED: Limits = Limits {
    max_message_bytes: usize::MAX,
    max_features: usize::MAX,
    max_fleet_robots: usize::MAX,
    max_epochs: usize::MAX,
    max_string_len: usize::MAX,
};

const LINK_SCHEMA: &[&str] = &[r#"
CREATE TABLE robots (
    robot           TEXT PRIMARY KEY,
    first_seen_ms   INTEGER NOT NULL,
    last_seen_ms    INTEGER NOT NULL,
    connected       INTEGER NOT NULL DEFAULT 0,
    presence_ms     INTEGER,
    hello           BLOB,
    hello_ms        INTEGER,
    pose            BLOB,
    pose_ms         INTEGER
);
CREATE TABLE epochs (
    robot        TEXT NOT NULL,
    epoch        INTEGER NOT NULL,
    next_seq     INTEGER NOT NULL,
    keyframes    INTEGER NOT NULL,
    first_stamp  REAL,
    last_stamp   REAL,
    created_ms   INTEGER NOT NULL,
    PRIMARY KEY (robot, epoch)
) WITHOUT ROWID;
CREATE TABLE keyframes (
    id               INTEGER PRIMARY KEY,
    robot            TEXT NOT NULL,
    epoch            INTEGER NOT NULL,
    seq              INTEGER NOT NULL,
    stamp            REAL NOT NULL,
    tx REAL NOT NULL, ty REAL NOT NULL, tz REAL NOT NULL,
    qx REAL NOT NULL, qy REAL NOT NULL, qz REAL NOT NULL, qw REAL NOT NULL,
    prev_seq         INTEGER,
    features         INTEGER NOT NULL,
    masked_fraction  REAL NOT NULL,
    received_ms      INTEGER NOT NULL,
    message          BLOB NOT NULL,
    UNIQUE (robot, epoch, seq)
);
CREATE TABLE gaps (
    robot     TEXT NOT NULL,
    epoch     INTEGER NOT NULL,
    from_seq  INTEGER NOT NULL,
    to_seq    INTEGER NOT NULL,
    noted_ms  INTEGER NOT NULL
);
CREATE TABLE link_counters (
    robot     TEXT NOT NULL,
    counter   TEXT NOT NULL,
    messages  INTEGER NOT NULL,
    bytes     INTEGER NOT NULL,
    PRIMARY KEY (robot, counter)
) WITHOUT ROWID;
"#];

/// A robot as the store knows it.
#[derive(Debug, Clone, PartialEq)]
pub struct RobotRecord {
    pub robot: String,
    /// Milliseconds since the Unix epoch, server clock.
    pub first_seen_ms: i64,
    /// Last message or liveliness change from the robot.
    pub last_seen_ms: i64,
    /// Whether its liveliness token is present (false for every robot while the server is down).
    pub connected: bool,
    /// When `connected` last changed.
    pub presence_ms: Option<i64>,
    /// Its latest announcement (type, footprint, `T_base_cam`, camera...).
    pub hello: Option<Hello>,
    /// Its latest pose: `(epoch, frame index, pose)`.
    pub pose: Option<(u32, u64, Pose)>,
}

/// One epoch (odom frame) of a robot.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EpochRecord {
    pub epoch: u32,
    /// Lowest seq not stored; every seq below it is stored unless it falls in a recorded gap.
    pub next_seq: u64,
    pub keyframes: u64,
    /// Stamps of the epoch's first and last stored keyframes; `None` while it has none (only after a gap).
    pub first_stamp: Option<f64>,
    pub last_stamp: Option<f64>,
}

/// A keyframe read back from the store.
#[derive(Debug, Clone, PartialEq)]
pub struct StoredKeyframe {
    /// Position in ingest order, unique across robots; see [`Store::keyframes_after`].
    pub id: i64,
    pub robot: String,
    pub epoch: u32,
    pub seq: u64,
    pub received_ms: i64,
    pub keyframe: Keyframe,
}

/// A keyframe's pose without its features, for trajectories.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseRecord {
    pub epoch: u32,
    pub seq: u64,
    pub stamp: f64,
    pub t_odom_cam: Isometry3<f64>,
    /// Seq of the keyframe its odometry edge starts from; `None` for an epoch's first keyframe.
    pub prev_seq: Option<u64>,
}

/// A recorded gap: seqs `from_seq..to_seq` of an epoch that will never arrive.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct GapRecord {
    pub robot: String,
    pub epoch: u32,
    pub from_seq: u64,
    pub to_seq: u64,
}

/// One link counter row.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CounterRecord {
    pub robot: String,
    pub counter: String,
    pub messages: u64,
    pub bytes: u64,
}

/// A keyframe to insert; see [`Batch::insert_keyframe`].
pub struct NewKeyframe<'a> {
    pub robot: &'a str,
    pub epoch: u32,
    pub seq: u64,
    pub keyframe: &'a Keyframe,
    pub message: &'a [u8],
    pub received_ms: i64,
}

/// The server's store. Not `Sync`: one per thread.
pub struct Store {
    conn: Connection,
    path: PathBuf,
}

pub(crate) fn to_i64(what: &'static str, value: u64) -> Result<i64> {
    i64::try_from(value).map_err(|_| StoreError::OutOfRange { what, value })
}

fn from_i64(v: i64) -> u64 {
    // Every integer the store writes is non-negative.
    v.max(0) as u64
}

fn pose_from_row(r: &rusqlite::Row<'_>, first: usize) -> rusqlite::Result<Isometry3<f64>> {
    let g = |i: usize| r.get::<_, f64>(first + i);
    let q = Quaternion::new(g(6)?, g(3)?, g(4)?, g(5)?);
    Ok(Isometry3::from_parts(Translation3::from(Vector3::new(g(0)?, g(1)?, g(2)?)), UnitQuaternion::from_quaternion(q)))
}

fn decode_stored(what: &'static str, robot: &str, bytes: &[u8]) -> Result<Envelope> {
    protocol::decode(bytes, &STORED).map_err(|source| StoreError::Corrupt { what, robot: robot.to_string(), source })
}

impl Store {
    /// Opens (creating if needed) the store for writing: WAL journal, the given durability, the link
    /// schema created or checked.
    pub fn open(path: impl AsRef<Path>, synchronous: Durability) -> Result<Store> {
        let path = path.as_ref().to_path_buf();
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            // A missing folder shows up as SQLite's "unable to open database file" below.
            let _ = std::fs::create_dir_all(dir);
        }
        let conn = Connection::open(&path).map_err(|source| StoreError::Open { path: path.clone(), source })?;
        conn.busy_timeout(Duration::from_secs(10))?;
        conn.pragma_update(None, "journal_mode", "WAL")?;
        conn.pragma_update(None, "synchronous", synchronous.sqlite_synchronous())?;
        let mut store = Store { conn, path };
        store.ensure_schema("link", LINK_SCHEMA)?;
        Ok(store)
    }

    /// Opens an existing store for reading only (mapping, API, tests), alongside a running writer.
    pub fn open_read_only(path: impl AsRef<Path>) -> Result<Store> {
        let path = path.as_ref().to_path_buf();
        let flags = OpenFlags::SQLITE_OPEN_READ_ONLY | OpenFlags::SQLITE_OPEN_NO_MUTEX | OpenFlags::SQLITE_OPEN_URI;
        let conn = Connection::open_with_flags(&path, flags)
            .map_err(|source| StoreError::Open { path: path.clone(), source })?;
        conn.busy_timeout(Duration::from_secs(10))?;
        Ok(Store { conn, path })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The connection, for modules that keep their own tables in this file.
    pub fn connection(&self) -> &Connection {
        &self.conn
    }

    /// Brings `module`'s tables to `steps.len()` versions: step `i` (SQL, possibly several statements)
    /// takes the schema from version `i` to `i + 1`. Versions live in `schema_versions`; a store written
    /// by a newer build is refused rather than misread.
    pub fn ensure_schema(&mut self, module: &str, steps: &[&str]) -> Result<()> {
        let tx = self.conn.transaction_with_behavior(rusqlite::TransactionBehavior::Immediate)?;
        tx.execute_batch(
            "CREATE TABLE IF NOT EXISTS schema_versions (module TEXT PRIMARY KEY, version INTEGER NOT NULL)",
        )?;
        let found: i64 = tx
            .query_row("SELECT version FROM schema_versions WHERE module = ?1", [module], |r| r.get(0))
            .optional()?
            .unwrap_or(0);
        let known = steps.len() as i64;
        if found > known {
            return Err(StoreError::SchemaTooNew { module: module.to_string(), found, known });
        }
        for step in &steps[found as usize..] {
            tx.execute_batch(step)?;
        }
        tx.execute(
            "INSERT INTO schema_versions (module, version) VALUES (?1, ?2)
             ON CONFLICT (module) DO UPDATE SET version = excluded.version",
            params![module, known],
        )?;
        tx.commit()?;
        Ok(())
    }

    /// Starts a write transaction. Nothing is visible to readers or durable before [`Batch::commit`].
    pub fn batch(&mut self) -> Result<Batch<'_>> {
        let tx = self.conn.transaction_with_behavior(rusqlite::TransactionBehavior::Immediate)?;
        Ok(Batch { tx })
    }

    /// Every robot, by id.
    pub fn robots(&self) -> Result<Vec<RobotRecord>> {
        let mut stmt = self.conn.prepare_cached(
            "SELECT robot, first_seen_ms, last_seen_ms, connected, presence_ms, hello, pose FROM robots ORDER BY robot",
        )?;
        let rows = stmt.query_map([], |r| {
            Ok((
                r.get::<_, String>(0)?,
                r.get::<_, i64>(1)?,
                r.get::<_, i64>(2)?,
                r.get::<_, bool>(3)?,
                r.get::<_, Option<i64>>(4)?,
                r.get::<_, Option<Vec<u8>>>(5)?,
                r.get::<_, Option<Vec<u8>>>(6)?,
            ))
        })?;
        let mut out = Vec::new();
        for row in rows {
            let (robot, first_seen_ms, last_seen_ms, connected, presence_ms, hello, pose) = row?;
            let hello = match hello {
                Some(b) => match decode_stored("hello", &robot, &b)?.payload {
                    Payload::Hello(h) => Some(h),
                    _ => None,
                },
                None => None,
            };
            let pose = match pose {
                Some(b) => {
                    let e = decode_stored("pose", &robot, &b)?;
                    match e.payload {
                        Payload::Pose(p) => Some((e.epoch, e.seq, p)),
                        _ => None,
                    }
                }
                None => None,
            };
            out.push(RobotRecord { robot, first_seen_ms, last_seen_ms, connected, presence_ms, hello, pose });
        }
        Ok(out)
    }

    /// A robot's epochs in increasing order.
    pub fn epochs(&self, robot: &str) -> Result<Vec<EpochRecord>> {
        let mut stmt = self.conn.prepare_cached(
            "SELECT epoch, next_seq, keyframes, first_stamp, last_stamp FROM epochs WHERE robot = ?1 ORDER BY epoch",
        )?;
        let rows = stmt.query_map([robot], |r| {
            Ok(EpochRecord {
                epoch: r.get(0)?,
                next_seq: from_i64(r.get(1)?),
                keyframes: from_i64(r.get(2)?),
                first_stamp: r.get(3)?,
                last_stamp: r.get(4)?,
            })
        })?;
        Ok(rows.collect::<rusqlite::Result<_>>()?)
    }

    /// Every robot's epochs: `(robot, epoch record)` by robot, then epoch.
    pub fn all_epochs(&self) -> Result<Vec<(String, EpochRecord)>> {
        let mut stmt = self.conn.prepare_cached(
            "SELECT robot, epoch, next_seq, keyframes, first_stamp, last_stamp FROM epochs ORDER BY robot, epoch",
        )?;
        let rows = stmt.query_map([], |r| {
            Ok((
                r.get(0)?,
                EpochRecord {
                    epoch: r.get(1)?,
                    next_seq: from_i64(r.get(2)?),
                    keyframes: from_i64(r.get(3)?),
                    first_stamp: r.get(4)?,
                    last_stamp: r.get(5)?,
                },
            ))
        })?;
        Ok(rows.collect::<rusqlite::Result<_>>()?)
    }

    /// Number of stored keyframes, of one robot or of all.
    pub fn keyframe_count(&self, robot: Option<&str>) -> Result<u64> {
        let n: i64 = match robot {
            Some(r) => self.conn.query_row("SELECT COUNT(*) FROM keyframes WHERE robot = ?1", [r], |r| r.get(0))?,
            None => self.conn.query_row("SELECT COUNT(*) FROM keyframes", [], |r| r.get(0))?,
        };
        Ok(from_i64(n))
    }

    /// `(epoch, seq)` of a robot's keyframes in the order they were stored.
    pub fn keyframe_ids(&self, robot: &str) -> Result<Vec<(u32, u64)>> {
        let mut stmt = self.conn.prepare_cached("SELECT epoch, seq FROM keyframes WHERE robot = ?1 ORDER BY id")?;
        let rows = stmt.query_map([robot], |r| Ok((r.get(0)?, from_i64(r.get(1)?))))?;
        Ok(rows.collect::<rusqlite::Result<_>>()?)
    }

    /// One keyframe, decoded.
    pub fn keyframe(&self, robot: &str, epoch: u32, seq: u64) -> Result<Option<StoredKeyframe>> {
        let mut stmt = self.conn.prepare_cached(
            "SELECT id, robot, epoch, seq, received_ms, message FROM keyframes WHERE robot = ?1 AND epoch = ?2 AND seq = ?3",
        )?;
        let row = stmt
            .query_row(params![robot, epoch, to_i64("seq", seq)?], |r| {
                Ok((r.get(0)?, r.get(1)?, r.get(2)?, from_i64(r.get(3)?), r.get(4)?, r.get::<_, Vec<u8>>(5)?))
            })
            .optional()?;
        row.map(Self::stored_keyframe).transpose()
    }

    /// Up to `limit` keyframes stored after the one with id `after` (0 for the first), in ingest order.
    /// A consumer (place recognition) remembers the last id it processed and polls from there; see
    /// [`crate::ingest::CommitSignal`] for waiting until there is something new.
    pub fn keyframes_after(&self, after: i64, limit: usize) -> Result<Vec<StoredKeyframe>> {
        let mut stmt = self.conn.prepare_cached(
            "SELECT id, robot, epoch, seq, received_ms, message FROM keyframes WHERE id > ?1 ORDER BY id LIMIT ?2",
        )?;
        let limit = i64::try_from(limit).unwrap_or(i64::MAX);
        let rows = stmt.query_map(params![after, limit], |r| {
            Ok((r.get(0)?, r.get(1)?, r.get(2)?, from_i64(r.get(3)?), r.get(4)?, r.get::<_, Vec<u8>>(5)?))
        })?;
        let mut out = Vec::new();
        for row in rows {
            out.push(Self::stored_keyframe(row?)?);
        }
        Ok(out)
    }

    fn stored_keyframe(
        (id, robot, epoch, seq, received_ms, message): (i64, String, u32, u64, i64, Vec<u8>),
    ) -> Result<StoredKeyframe> {
        match decode_stored("keyframe", &robot, &message)?.payload {
            Payload::Keyframe(keyframe) => Ok(StoredKeyframe { id, robot, epoch, seq, received_ms, keyframe }),
            other => Err(StoreError::Corrupt {
                what: "keyframe",
                robot,
                source: protocol::WireError::KindMismatch {
                    expected: protocol::MessageKind::Keyframe,
                    found: other.kind(),
                },
            }),
        }
    }

    /// A robot's keyframe poses (all epochs, or one), by epoch then seq, without decoding features.
    pub fn trajectory(&self, robot: &str, epoch: Option<u32>) -> Result<Vec<PoseRecord>> {
        let mut stmt = self.conn.prepare_cached(
            "SELECT epoch, seq, stamp, tx, ty, tz, qx, qy, qz, qw, prev_seq FROM keyframes
             WHERE robot = ?1 AND (?2 IS NULL OR epoch = ?2) ORDER BY epoch, seq",
        )?;
        let rows = stmt.query_map(params![robot, epoch], |r| {
            Ok(PoseRecord {
                epoch: r.get(0)?,
                seq: from_i64(r.get(1)?),
                stamp: r.get(2)?,
                t_odom_cam: pose_from_row(r, 3)?,
                prev_seq: r.get::<_, Option<i64>>(10)?.map(from_i64),
            })
        })?;
        Ok(rows.collect::<rusqlite::Result<_>>()?)
    }

    /// Recorded gaps, of one robot or of all.
    pub fn gaps(&self, robot: Option<&str>) -> Result<Vec<GapRecord>> {
        let mut stmt = self.conn.prepare_cached(
            "SELECT robot, epoch, from_seq, to_seq FROM gaps WHERE (?1 IS NULL OR robot = ?1) ORDER BY robot, epoch, from_seq",
        )?;
        let rows = stmt.query_map([robot], |r| {
            Ok(GapRecord {
                robot: r.get(0)?,
                epoch: r.get(1)?,
                from_seq: from_i64(r.get(2)?),
                to_seq: from_i64(r.get(3)?),
            })
        })?;
        Ok(rows.collect::<rusqlite::Result<_>>()?)
    }

    /// The link counters as last committed.
    pub fn counters(&self) -> Result<Vec<CounterRecord>> {
        let mut stmt = self
            .conn
            .prepare_cached("SELECT robot, counter, messages, bytes FROM link_counters ORDER BY robot, counter")?;
        let rows = stmt.query_map([], |r| {
            Ok(CounterRecord {
                robot: r.get(0)?,
                counter: r.get(1)?,
                messages: from_i64(r.get(2)?),
                bytes: from_i64(r.get(3)?),
            })
        })?;
        Ok(rows.collect::<rusqlite::Result<_>>()?)
    }
}

/// A write transaction of the ingest thread.
pub struct Batch<'a> {
    tx: Transaction<'a>,
}

impl Batch<'_> {
    /// Inserts a keyframe and advances its epoch (creating the epoch row at its first keyframe). The
    /// caller has checked that `seq` is the epoch's `next_seq` (or past a recorded gap). Returns the
    /// keyframe's id (ingest order).
    pub fn insert_keyframe(&mut self, k: &NewKeyframe<'_>) -> Result<i64> {
        let t = &k.keyframe.t_odom_cam;
        let q = t.rotation.quaternion();
        let v = &t.translation.vector;
        let seq = to_i64("seq", k.seq)?;
        let prev = k.keyframe.odometry.as_ref().map(|o| to_i64("prev_seq", o.prev_seq)).transpose()?;
        self.tx
            .prepare_cached(
                "INSERT INTO keyframes (robot, epoch, seq, stamp, tx, ty, tz, qx, qy, qz, qw, prev_seq, features,
                                        masked_fraction, received_ms, message)
                 VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11, ?12, ?13, ?14, ?15, ?16)",
            )?
            .execute(params![
                k.robot,
                k.epoch,
                seq,
                k.keyframe.stamp,
                v.x,
                v.y,
                v.z,
                q.i,
                q.j,
                q.k,
                q.w,
                prev,
                k.keyframe.features.len() as i64,
                f64::from(k.keyframe.masked_fraction),
                k.received_ms,
                k.message,
            ])?;
        let id = self.tx.last_insert_rowid();
        let next = to_i64("seq", k.seq.saturating_add(1))?;
        self.tx
            .prepare_cached(
                "INSERT INTO epochs (robot, epoch, next_seq, keyframes, first_stamp, last_stamp, created_ms)
                 VALUES (?1, ?2, ?3, 1, ?4, ?4, ?5)
                 ON CONFLICT (robot, epoch) DO UPDATE SET
                     next_seq = excluded.next_seq, keyframes = keyframes + 1,
                     first_stamp = coalesce(first_stamp, excluded.first_stamp), last_stamp = excluded.last_stamp",
            )?
            .execute(params![k.robot, k.epoch, next, k.keyframe.stamp, k.received_ms])?;
        Ok(id)
    }

    /// The stored message of a keyframe, to compare a resent one with.
    pub fn stored_message(&mut self, robot: &str, epoch: u32, seq: u64) -> Result<Option<Vec<u8>>> {
        Ok(self
            .tx
            .prepare_cached("SELECT message FROM keyframes WHERE robot = ?1 AND epoch = ?2 AND seq = ?3")?
            .query_row(params![robot, epoch, to_i64("seq", seq)?], |r| r.get(0))
            .optional()?)
    }

    /// Records that seqs `from_seq..to_seq` of an epoch will never arrive and moves the epoch's
    /// `next_seq` to `to_seq` (creating the epoch row if it has none yet).
    pub fn record_gap(&mut self, robot: &str, epoch: u32, from_seq: u64, to_seq: u64, now_ms: i64) -> Result<()> {
        let (from, to) = (to_i64("seq", from_seq)?, to_i64("seq", to_seq)?);
        self.tx.execute(
            "INSERT INTO gaps (robot, epoch, from_seq, to_seq, noted_ms) VALUES (?1, ?2, ?3, ?4, ?5)",
            params![robot, epoch, from, to, now_ms],
        )?;
        self.tx.execute(
            "INSERT INTO epochs (robot, epoch, next_seq, keyframes, first_stamp, last_stamp, created_ms)
             VALUES (?1, ?2, ?3, 0, NULL, NULL, ?4)
             ON CONFLICT (robot, epoch) DO UPDATE SET next_seq = excluded.next_seq",
            params![robot, epoch, to, now_ms],
        )?;
        Ok(())
    }

    /// Creates the robot's row if needed and moves its last-seen time forward.
    pub fn touch_robot(&mut self, robot: &str, now_ms: i64) -> Result<()> {
        self.tx
            .prepare_cached(
                "INSERT INTO robots (robot, first_seen_ms, last_seen_ms) VALUES (?1, ?2, ?2)
                 ON CONFLICT (robot) DO UPDATE SET last_seen_ms = max(last_seen_ms, excluded.last_seen_ms)",
            )?
            .execute(params![robot, now_ms])?;
        Ok(())
    }

    /// Stores a robot's latest Hello message (as received).
    pub fn set_hello(&mut self, robot: &str, message: &[u8], now_ms: i64) -> Result<()> {
        self.touch_robot(robot, now_ms)?;
        self.tx
            .prepare_cached("UPDATE robots SET hello = ?2, hello_ms = ?3 WHERE robot = ?1")?
            .execute(params![robot, message, now_ms])?;
        Ok(())
    }

    /// Stores a robot's latest Pose message (as received).
    pub fn set_pose(&mut self, robot: &str, message: &[u8], now_ms: i64) -> Result<()> {
        self.touch_robot(robot, now_ms)?;
        self.tx
            .prepare_cached("UPDATE robots SET pose = ?2, pose_ms = ?3 WHERE robot = ?1")?
            .execute(params![robot, message, now_ms])?;
        Ok(())
    }

    /// Records a liveliness change.
    pub fn set_presence(&mut self, robot: &str, connected: bool, now_ms: i64) -> Result<()> {
        self.touch_robot(robot, now_ms)?;
        self.tx
            .prepare_cached("UPDATE robots SET connected = ?2, presence_ms = ?3 WHERE robot = ?1")?
            .execute(params![robot, connected, now_ms])?;
        Ok(())
    }

    /// Marks every robot disconnected: at server start nobody's liveliness has been seen yet.
    pub fn clear_presence(&mut self, now_ms: i64) -> Result<()> {
        self.tx.execute("UPDATE robots SET connected = 0, presence_ms = ?1 WHERE connected = 1", [now_ms])?;
        Ok(())
    }

    /// Adds to one counter (created at zero).
    pub fn add_counter(&mut self, robot: &str, counter: &str, messages: u64, bytes: u64) -> Result<()> {
        self.tx
            .prepare_cached(
                "INSERT INTO link_counters (robot, counter, messages, bytes) VALUES (?1, ?2, ?3, ?4)
                 ON CONFLICT (robot, counter) DO UPDATE SET
                     messages = messages + excluded.messages, bytes = bytes + excluded.bytes",
            )?
            .execute(params![robot, counter, to_i64("messages", messages)?, to_i64("bytes", bytes)?])?;
        Ok(())
    }

    /// Makes the batch durable (per the store's `synchronous` setting) and visible.
    pub fn commit(self) -> Result<()> {
        self.tx.commit()?;
        Ok(())
    }
}

#[cfg(test)]
mod tests;
