//! Keyframe logs: an agent's reliable stream (its `Hello`, then its keyframes) recorded to a file, so the
//! server's mapping can be run, tested and benchmarked offline on exactly what it would receive live.
//!
//! # Format
//! `b"AFKL"`, a `u16` little-endian format version ([`LOG_VERSION`]), then records, each a `u32`
//! little-endian length followed by that many bytes of one wire-protocol message (see the module
//! documentation of [`crate::protocol`]). The first record is the robot's `Hello`; every further one is a
//! `Keyframe` of the same robot, in the order the agent made them. Each record is decoded and validated
//! with the receiver's [`Limits`], so a log holds nothing the live server would reject.

use std::fs::File;
use std::io::{self, BufReader, BufWriter, Read, Write};
use std::path::{Path, PathBuf};

use super::{Envelope, Hello, Keyframe, KeyframeId, Limits, Payload, WireError, decode};

/// First four bytes of a keyframe log.
pub const LOG_MAGIC: [u8; 4] = *b"AFKL";
/// Version of the file layout (the messages carry their own schema version).
pub const LOG_VERSION: u16 = 1;

#[derive(Debug, thiserror::Error)]
pub enum LogError {
    #[error("{path}: {source}")]
    Io { path: PathBuf, source: io::Error },
    #[error("{path}: not a keyframe log (bad magic)")]
    BadMagic { path: PathBuf },
    #[error("{path}: keyframe log version {found}, this build reads version {LOG_VERSION}")]
    Version { path: PathBuf, found: u16 },
    #[error("{path}: record {record}: truncated (file ends inside the record)")]
    Truncated { path: PathBuf, record: usize },
    #[error("{path}: record {record}: {source}")]
    Message { path: PathBuf, record: usize, source: WireError },
    #[error("{path}: record {record}: {reason}")]
    Content { path: PathBuf, record: usize, reason: String },
}

/// What a log holds.
#[derive(Debug, Clone, PartialEq)]
pub struct KeyframeLog {
    pub robot: String,
    pub hello: Hello,
    /// In recording order.
    pub keyframes: Vec<(KeyframeId, Keyframe)>,
}

/// Writes a log record by record (nothing is kept in memory).
pub struct LogWriter {
    path: PathBuf,
    out: BufWriter<File>,
    robot: String,
    limits: Limits,
    last: Option<KeyframeId>,
    records: usize,
}

impl LogWriter {
    /// Creates the file and writes the header and `hello` (whose envelope id is the first keyframe's).
    pub fn create(path: &Path, robot: &str, hello: &Hello, limits: &Limits) -> Result<LogWriter, LogError> {
        let io_err = |source| LogError::Io { path: path.to_path_buf(), source };
        let file = File::create(path).map_err(io_err)?;
        let mut w = LogWriter {
            path: path.to_path_buf(),
            out: BufWriter::new(file),
            robot: robot.to_string(),
            limits: *limits,
            last: None,
            records: 0,
        };
        w.out.write_all(&LOG_MAGIC).map_err(io_err)?;
        w.out.write_all(&LOG_VERSION.to_le_bytes()).map_err(io_err)?;
        let env = Envelope { robot: robot.to_string(), epoch: 0, seq: 0, payload: Payload::Hello(hello.clone()) };
        w.record(&env, 0)?;
        Ok(w)
    }

    /// Appends a keyframe; ids must increase.
    pub fn append(&mut self, id: KeyframeId, keyframe: &Keyframe) -> Result<(), LogError> {
        let record = self.records;
        if self.last.is_some_and(|l| l >= id) {
            return Err(LogError::Content {
                path: self.path.clone(),
                record,
                reason: format!("keyframe id ({}, {}) does not increase", id.epoch, id.seq),
            });
        }
        let env = Envelope {
            robot: self.robot.clone(),
            epoch: id.epoch,
            seq: id.seq,
            payload: Payload::Keyframe(keyframe.clone()),
        };
        self.record(&env, record)?;
        self.last = Some(id);
        Ok(())
    }

    fn record(&mut self, env: &Envelope, record: usize) -> Result<(), LogError> {
        let bytes =
            env.encode(&self.limits).map_err(|source| LogError::Message { path: self.path.clone(), record, source })?;
        let io_err = |source| LogError::Io { path: self.path.clone(), source };
        self.out.write_all(&(bytes.len() as u32).to_le_bytes()).map_err(io_err)?;
        self.out.write_all(&bytes).map_err(io_err)?;
        self.records += 1;
        Ok(())
    }

    /// Flushes the file to disk.
    pub fn finish(mut self) -> Result<(), LogError> {
        let io_err = |source| LogError::Io { path: self.path.clone(), source };
        self.out.flush().map_err(io_err)?;
        self.out.get_ref().sync_all().map_err(io_err)
    }
}

/// Reads and validates a whole log.
pub fn read_log(path: &Path, limits: &Limits) -> Result<KeyframeLog, LogError> {
    let io_err = |source| LogError::Io { path: path.to_path_buf(), source };
    let mut r = BufReader::new(File::open(path).map_err(io_err)?);
    let mut head = [0u8; 6];
    match r.read_exact(&mut head) {
        Ok(()) => {}
        Err(e) if e.kind() == io::ErrorKind::UnexpectedEof => {
            return Err(LogError::BadMagic { path: path.to_path_buf() });
        }
        Err(e) => return Err(io_err(e)),
    }
    if head[..4] != LOG_MAGIC {
        return Err(LogError::BadMagic { path: path.to_path_buf() });
    }
    let version = u16::from_le_bytes([head[4], head[5]]);
    if version != LOG_VERSION {
        return Err(LogError::Version { path: path.to_path_buf(), found: version });
    }
    let content = |record, reason: String| LogError::Content { path: path.to_path_buf(), record, reason };
    let mut hello: Option<(String, Hello)> = None;
    let mut keyframes: Vec<(KeyframeId, Keyframe)> = Vec::new();
    let mut buf = Vec::new();
    for record in 0.. {
        let mut len = [0u8; 4];
        match read_full(&mut r, &mut len).map_err(io_err)? {
            0 => break,
            4 => {}
            _ => return Err(LogError::Truncated { path: path.to_path_buf(), record }),
        }
        let len = u32::from_le_bytes(len) as usize;
        if len > limits.max_message_bytes {
            return Err(LogError::Message {
                path: path.to_path_buf(),
                record,
                source: WireError::Oversized { len, max: limits.max_message_bytes },
            });
        }
        buf.resize(len, 0);
        if read_full(&mut r, &mut buf).map_err(io_err)? != len {
            return Err(LogError::Truncated { path: path.to_path_buf(), record });
        }
        let env =
            decode(&buf, limits).map_err(|source| LogError::Message { path: path.to_path_buf(), record, source })?;
        match (&hello, env.payload) {
            (None, Payload::Hello(h)) => hello = Some((env.robot, h)),
            (None, _) => return Err(content(record, "the first record must be a hello".into())),
            (Some((robot, _)), Payload::Keyframe(kf)) => {
                if *robot != env.robot {
                    return Err(content(record, format!("keyframe of robot {:?} in the log of {robot:?}", env.robot)));
                }
                let id = KeyframeId { epoch: env.epoch, seq: env.seq };
                if keyframes.last().is_some_and(|(last, _)| *last >= id) {
                    return Err(content(record, format!("keyframe id ({}, {}) does not increase", id.epoch, id.seq)));
                }
                keyframes.push((id, kf));
            }
            (Some(_), p) => return Err(content(record, format!("unexpected {} message", p.kind().name()))),
        }
    }
    let (robot, hello) = hello.ok_or_else(|| content(0, "empty log: no hello".into()))?;
    Ok(KeyframeLog { robot, hello, keyframes })
}

/// Reads until `buf` is full or the input ends; returns the bytes read.
fn read_full(r: &mut impl Read, buf: &mut [u8]) -> io::Result<usize> {
    let mut n = 0;
    while n < buf.len() {
        match r.read(&mut buf[n..]) {
            Ok(0) => break,
            Ok(k) => n += k,
            Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    }
    Ok(n)
}
