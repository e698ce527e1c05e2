//! Keyframe logs: round trip, and every kind of damage rejected with the record it is in.

mod protocol_support;

use std::fs;

use af_common::protocol::log::{LogError, LogWriter, read_log};
use af_common::protocol::*;
use protocol_support::*;

fn hello() -> Hello {
    let Payload::Hello(h) = sample(MessageKind::Hello).payload else { unreachable!() };
    Hello { oldest_unacked: None, ..h }
}

/// A keyframe to be stored as `seq`: its odometry edge (if any) starts from the previous seq.
fn keyframe(seed: u64, seq: u64) -> Keyframe {
    let Payload::Keyframe(mut k) = realistic_keyframe(50, seed).payload else { unreachable!() };
    k.odometry = match (seq.checked_sub(1), k.odometry) {
        (Some(prev), Some(o)) => Some(OdometryEdge { prev_seq: prev, ..o }),
        _ => None,
    };
    k
}

fn write_sample(path: &std::path::Path, n: u64) -> Vec<(KeyframeId, Keyframe)> {
    let limits = Limits::default();
    let mut w = LogWriter::create(path, "rover1", &hello(), &limits).unwrap();
    let mut written = Vec::new();
    for i in 0..n {
        let id = KeyframeId { epoch: (i / 3) as u32, seq: i % 3 };
        let kf = keyframe(i, id.seq);
        w.append(id, &kf).unwrap();
        written.push((id, kf));
    }
    w.finish().unwrap();
    written
}

#[test]
fn round_trip_keeps_every_keyframe_in_order() {
    let dir = tempdir();
    let path = dir.join("a.afkl");
    let written = write_sample(&path, 7);
    let log = read_log(&path, &Limits::default()).unwrap();
    assert_eq!(log.robot, "rover1");
    assert_eq!(log.hello, hello());
    assert_eq!(log.keyframes.len(), 7);
    for ((id_w, kf_w), (id_r, kf_r)) in written.iter().zip(&log.keyframes) {
        assert_eq!(id_w, id_r);
        assert_eq!(kf_w.features.len(), kf_r.features.len());
        assert!((kf_w.t_odom_cam.translation.vector - kf_r.t_odom_cam.translation.vector).norm() < 1e-12);
        assert_eq!(kf_w.features[0].descriptor, kf_r.features[0].descriptor);
    }
}

#[test]
fn damaged_logs_are_rejected_with_the_record() {
    let dir = tempdir();
    let path = dir.join("a.afkl");
    write_sample(&path, 4);
    let bytes = fs::read(&path).unwrap();
    let limits = Limits::default();

    let cut = dir.join("cut.afkl");
    fs::write(&cut, &bytes[..bytes.len() - 10]).unwrap();
    assert!(matches!(read_log(&cut, &limits), Err(LogError::Truncated { record: 4, .. })));

    let magic = dir.join("magic.afkl");
    let mut b = bytes.clone();
    b[0] = b'X';
    fs::write(&magic, &b).unwrap();
    assert!(matches!(read_log(&magic, &limits), Err(LogError::BadMagic { .. })));

    let version = dir.join("version.afkl");
    let mut b = bytes.clone();
    b[4] = 9;
    fs::write(&version, &b).unwrap();
    assert!(matches!(read_log(&version, &limits), Err(LogError::Version { found: 9, .. })));

    // Corrupt the first message's magic: the record fails to decode.
    let corrupt = dir.join("corrupt.afkl");
    let mut b = bytes.clone();
    b[10] ^= 0xff;
    fs::write(&corrupt, &b).unwrap();
    assert!(matches!(read_log(&corrupt, &limits), Err(LogError::Message { record: 0, .. })));

    let empty = dir.join("empty.afkl");
    fs::write(&empty, b"").unwrap();
    assert!(matches!(read_log(&empty, &limits), Err(LogError::BadMagic { .. })));

    let header_only = dir.join("header.afkl");
    fs::write(&header_only, &bytes[..6]).unwrap();
    assert!(matches!(read_log(&header_only, &limits), Err(LogError::Content { .. })));
}

#[test]
fn ids_must_increase() {
    let dir = tempdir();
    let limits = Limits::default();
    let mut w = LogWriter::create(&dir.join("b.afkl"), "rover1", &hello(), &limits).unwrap();
    w.append(KeyframeId { epoch: 1, seq: 0 }, &keyframe(1, 0)).unwrap();
    assert!(matches!(
        w.append(KeyframeId { epoch: 0, seq: 5 }, &keyframe(2, 5)),
        Err(LogError::Content { record: 2, .. })
    ));
}

fn tempdir() -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("af-kflog-{}-{:?}", std::process::id(), std::thread::current().id()));
    fs::create_dir_all(&dir).unwrap();
    dir
}
