use super::*;
use af_common::config::CameraIntrinsics;
use af_common::protocol::{Feature, OdometryEdge};
use nalgebra::Matrix6;

fn temp_store(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("af-store-test-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir.join("store.sqlite")
}

fn keyframe(seq: u64) -> Keyframe {
    let t = Isometry3::from_parts(
        Translation3::new(seq as f64 * 0.1, 0.0, 0.0),
        UnitQuaternion::from_euler_angles(0.0, 0.01 * seq as f64, 0.0),
    );
    Keyframe {
        stamp: seq as f64 * 0.5,
        t_odom_cam: t,
        odometry: (seq > 0).then(|| OdometryEdge {
            prev_seq: seq - 1,
            t_prev_cur: Isometry3::translation(0.1, 0.0, 0.0),
            information: Matrix6::identity() * 100.0,
        }),
        camera: CameraIntrinsics { width: 640, height: 480, fx: 525.0, fy: 525.0, cx: 319.5, cy: 239.5 },
        masked_fraction: 0.25,
        features: (0..50)
            .map(|i| Feature {
                x: 10.0 + i as f32,
                y: 20.0,
                octave: 1,
                angle: 90.0,
                depth: Some(2.0),
                descriptor: [i as u8; 32],
            })
            .collect(),
    }
}

fn message(robot: &str, epoch: u32, seq: u64, kf: &Keyframe) -> Vec<u8> {
    Envelope { robot: robot.into(), epoch, seq, payload: Payload::Keyframe(kf.clone()) }
        .encode(&Limits::default())
        .unwrap()
}

#[test]
fn keyframes_round_trip_and_survive_reopening() {
    let path = temp_store("roundtrip");
    {
        let mut store = Store::open(&path, Durability::Full).unwrap();
        let mut b = store.batch().unwrap();
        b.touch_robot("a", 1000).unwrap();
        for seq in 0..3 {
            let kf = keyframe(seq);
            let m = message("a", 2, seq, &kf);
            let id = b
                .insert_keyframe(&NewKeyframe {
                    robot: "a",
                    epoch: 2,
                    seq,
                    keyframe: &kf,
                    message: &m,
                    received_ms: 1000,
                })
                .unwrap();
            assert_eq!(id, seq as i64 + 1);
        }
        b.add_counter("a", "stored", 3, 300).unwrap();
        b.add_counter("a", "stored", 1, 100).unwrap();
        b.commit().unwrap();
        // An uncommitted batch leaves nothing behind.
        let mut b = store.batch().unwrap();
        let kf = keyframe(3);
        let m = message("a", 2, 3, &kf);
        b.insert_keyframe(&NewKeyframe { robot: "a", epoch: 2, seq: 3, keyframe: &kf, message: &m, received_ms: 1 })
            .unwrap();
        drop(b);
    }
    let store = Store::open_read_only(&path).unwrap();
    assert_eq!(store.keyframe_count(None).unwrap(), 3);
    assert_eq!(store.keyframe_count(Some("b")).unwrap(), 0);
    assert_eq!(store.keyframe_ids("a").unwrap(), vec![(2, 0), (2, 1), (2, 2)]);
    let e = store.epochs("a").unwrap();
    assert_eq!(e.len(), 1);
    assert_eq!((e[0].epoch, e[0].next_seq, e[0].keyframes), (2, 3, 3));
    assert_eq!((e[0].first_stamp, e[0].last_stamp), (Some(0.0), Some(1.0)));
    let k = store.keyframe("a", 2, 1).unwrap().unwrap();
    assert_eq!(k.keyframe.features.len(), 50);
    assert_eq!(k.keyframe.odometry.unwrap().prev_seq, 0);
    // The keyframe comes back exactly as the stored message decodes (features as the wire quantised them).
    let sent = protocol::decode(&message("a", 2, 1, &keyframe(1)), &Limits::default()).unwrap();
    assert_eq!(Payload::Keyframe(k.keyframe.clone()), sent.payload);
    assert!((k.keyframe.features[3].depth.unwrap() - 2.0).abs() < 2e-3);
    let after = store.keyframes_after(1, 10).unwrap();
    assert_eq!(after.iter().map(|k| k.seq).collect::<Vec<_>>(), vec![1, 2]);
    let traj = store.trajectory("a", Some(2)).unwrap();
    assert_eq!(traj.len(), 3);
    assert!((traj[2].t_odom_cam.translation.vector - keyframe(2).t_odom_cam.translation.vector).norm() < 1e-12);
    assert!(traj[2].t_odom_cam.rotation.angle_to(&keyframe(2).t_odom_cam.rotation) < 1e-12);
    assert_eq!(traj[0].prev_seq, None);
    assert_eq!(traj[2].prev_seq, Some(1));
    assert_eq!(store.counters().unwrap()[0].messages, 4);
    assert_eq!(store.counters().unwrap()[0].bytes, 400);
}

#[test]
fn duplicate_ids_are_refused_by_the_schema() {
    let path = temp_store("unique");
    let mut store = Store::open(&path, Durability::Normal).unwrap();
    let kf = keyframe(0);
    let m = message("a", 0, 0, &kf);
    let mut b = store.batch().unwrap();
    let new = NewKeyframe { robot: "a", epoch: 0, seq: 0, keyframe: &kf, message: &m, received_ms: 0 };
    b.insert_keyframe(&new).unwrap();
    assert!(b.insert_keyframe(&new).is_err());
    assert_eq!(b.stored_message("a", 0, 0).unwrap().as_deref(), Some(&m[..]));
    assert_eq!(b.stored_message("a", 0, 1).unwrap(), None);
}

#[test]
fn robots_presence_gaps_and_schema_versions() {
    let path = temp_store("robots");
    let mut store = Store::open(&path, Durability::Full).unwrap();
    let hello = Envelope {
        robot: "a".into(),
        epoch: 1,
        seq: 4,
        payload: Payload::Hello(Hello {
            robot_type: "spark".into(),
            footprint: af_common::config::Footprint { size: [0.5, 0.4, 0.3], center: None },
            t_base_cam: Isometry3::identity(),
            camera: keyframe(0).camera,
            device: "dev".into(),
            microphones: 7,
            software_version: "1".into(),
            oldest_unacked: None,
        }),
    }
    .encode(&Limits::default())
    .unwrap();
    let mut b = store.batch().unwrap();
    b.set_hello("a", &hello, 10).unwrap();
    b.set_presence("a", true, 20).unwrap();
    b.record_gap("a", 1, 0, 4, 30).unwrap();
    b.commit().unwrap();
    let r = &store.robots().unwrap()[0];
    assert_eq!((r.first_seen_ms, r.last_seen_ms, r.connected), (10, 20, true));
    assert_eq!(r.hello.as_ref().unwrap().microphones, 7);
    assert_eq!(store.gaps(None).unwrap(), vec![GapRecord { robot: "a".into(), epoch: 1, from_seq: 0, to_seq: 4 }]);
    let e = store.epochs("a").unwrap();
    assert_eq!((e[0].next_seq, e[0].keyframes, e[0].first_stamp), (4, 0, None));
    let mut b = store.batch().unwrap();
    b.clear_presence(40).unwrap();
    b.commit().unwrap();
    assert!(!store.robots().unwrap()[0].connected);

    // Another module's schema, then a store from a newer build.
    store.ensure_schema("graph", &["CREATE TABLE g (x INTEGER)"]).unwrap();
    store.ensure_schema("graph", &["CREATE TABLE g (x INTEGER)", "ALTER TABLE g ADD COLUMN y"]).unwrap();
    store.connection().execute("INSERT INTO g (x, y) VALUES (1, 2)", []).unwrap();
    let e = store.ensure_schema("graph", &["CREATE TABLE g (x INTEGER)"]).unwrap_err();
    assert!(matches!(e, StoreError::SchemaTooNew { found: 2, known: 1, .. }), "{e}");
}
