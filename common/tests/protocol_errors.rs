//! Every error the encoder and decoder can give, provoked on purpose.

mod protocol_support;

use af_common::keyexpr::{Channel, Key};
use af_common::protocol::*;
use nalgebra::{Isometry3, Matrix6, Quaternion, Translation3, Unit};
use protocol_support::*;

fn enc(env: &Envelope) -> Vec<u8> {
    env.encode(&Limits::default()).unwrap()
}

fn dec(bytes: &[u8]) -> Result<Envelope, WireError> {
    decode(bytes, &Limits::default())
}

fn keyframe_mut(env: &mut Envelope) -> &mut Keyframe {
    match &mut env.payload {
        Payload::Keyframe(k) => k,
        _ => panic!("not a keyframe"),
    }
}

#[test]
fn samples_decode() {
    for kind in MessageKind::ALL {
        let env = sample(kind);
        let got = dec(&enc(&env)).unwrap();
        assert_eq!(got.kind(), kind);
        assert_eq!(got.robot, env.robot);
    }
}

#[test]
fn oversized_is_rejected_before_anything_else() {
    let bytes = enc(&sample(MessageKind::Keyframe));
    let limits = Limits { max_message_bytes: bytes.len() - 1, ..Limits::default() };
    let e = decode(&bytes, &limits).unwrap_err();
    assert_eq!(e, WireError::Oversized { len: bytes.len(), max: bytes.len() - 1 });
    assert_eq!(e.reason(), "oversized");
    // Even garbage: the size is the first check.
    assert!(matches!(
        decode(&[0u8; 100], &Limits { max_message_bytes: 99, ..limits }),
        Err(WireError::Oversized { .. })
    ));
    // The encoder refuses to produce what the receiver would reject.
    assert!(matches!(sample(MessageKind::Keyframe).encode(&limits), Err(WireError::Oversized { .. })));
}

#[test]
fn bad_magic() {
    let mut bytes = enc(&sample(MessageKind::Pose));
    bytes[0] = b'X';
    assert_eq!(dec(&bytes).unwrap_err(), WireError::BadMagic { found: *b"XFWP" });
    assert_eq!(dec(b"AFW").unwrap_err(), WireError::Truncated { what: "magic" });
    assert_eq!(dec(b"").unwrap_err(), WireError::Truncated { what: "magic" });
}

#[test]
fn unsupported_version() {
    let bytes = enc(&sample(MessageKind::Pose));
    let (_, _, tag, robot, epoch, seq, payload) = split(&bytes);
    for v in [0u16, 2, 300, u16::MAX] {
        let e = dec(&raw(v, tag, robot, epoch, seq, payload)).unwrap_err();
        assert_eq!(e, WireError::UnsupportedVersion { found: v });
        assert_eq!(e.reason(), "unsupported_version");
    }
}

#[test]
fn unknown_kind() {
    let bytes = enc(&sample(MessageKind::Pose));
    let (_, v, _, robot, epoch, seq, payload) = split(&bytes);
    for tag in [0u8, 7, 200] {
        assert_eq!(dec(&raw(v, tag, robot, epoch, seq, payload)).unwrap_err(), WireError::UnknownKind(tag));
    }
}

#[test]
fn every_truncation_is_an_error() {
    for kind in MessageKind::ALL {
        let bytes = enc(&sample(kind));
        for cut in 0..bytes.len() {
            let e = dec(&bytes[..cut]).unwrap_err();
            assert!(matches!(e, WireError::Truncated { .. }), "{kind} cut at {cut}: {e}");
        }
    }
}

#[test]
fn truncated_payload_inside_a_complete_envelope() {
    // The envelope is whole but the payload it carries is short: the payload decoder notices.
    for kind in MessageKind::ALL {
        let bytes = edit_payload(&enc(&sample(kind)), |p| {
            p.pop();
        });
        assert!(matches!(dec(&bytes), Err(WireError::Truncated { .. })), "{kind}");
    }
}

#[test]
fn trailing_bytes() {
    let mut bytes = enc(&sample(MessageKind::Ack));
    bytes.push(0);
    assert_eq!(dec(&bytes).unwrap_err(), WireError::TrailingBytes { what: "envelope", count: 1 });
    let bytes = edit_payload(&enc(&sample(MessageKind::Correction)), |p| p.extend_from_slice(&[1, 2, 3]));
    assert_eq!(dec(&bytes).unwrap_err(), WireError::TrailingBytes { what: "payload", count: 3 });
}

#[test]
fn malformed_encodings() {
    let bytes = enc(&sample(MessageKind::Pose));
    let (_, v, tag, robot, epoch, seq, payload) = split(&bytes);
    // An epoch varint that never ends within 5 bytes.
    let mut m = raw(v, tag, robot, epoch, seq, payload);
    let at = 4 + 1 + 1 + 1 + robot.len();
    m.splice(at..at + 1, [0xff, 0xff, 0xff, 0xff, 0xff, 0x01]);
    assert_eq!(dec(&m).unwrap_err(), WireError::Malformed { what: "epoch", reason: "bad varint" });
    // A robot id that is not UTF-8.
    let mut m = raw(v, tag, "abc", epoch, seq, payload);
    patch(&mut m, b"abc", &[b'a', 0xff, b'c']);
    assert_eq!(dec(&m).unwrap_err(), WireError::Malformed { what: "robot", reason: "invalid UTF-8" });
    // An option tag other than 0 or 1: the keyframe's odometry option follows stamp and pose.
    let kf = edit_payload(&enc(&sample(MessageKind::Keyframe)), |p| p[8 + 56] = 2);
    assert_eq!(dec(&kf).unwrap_err(), WireError::Malformed { what: "keyframe", reason: "bad option tag" });
    // A bool other than 0 or 1: `connected` is the last byte of the last robot of the fleet state.
    let fs = edit_payload(&enc(&sample(MessageKind::FleetState)), |p| *p.last_mut().unwrap() = 2);
    assert_eq!(dec(&fs).unwrap_err(), WireError::Malformed { what: "fleet.robots", reason: "bad bool" });
    // A feature block that is not a whole number of records.
    let mut env = sample(MessageKind::Keyframe);
    keyframe_mut(&mut env).features.truncate(1);
    let kf = edit_payload(&enc(&env), |p| {
        // The block is the payload's tail: its length prefix is the byte before the last 39.
        let n = p.len();
        p[n - FEATURE_WIRE_BYTES - 1] = FEATURE_WIRE_BYTES as u8 - 1;
        p.pop();
    });
    assert!(matches!(dec(&kf), Err(WireError::Malformed { what: "keyframe.features", .. })));
}

#[test]
fn kind_payload_mismatch_in_the_envelope_is_an_error() {
    // A pose payload labelled as every other kind never decodes.
    let bytes = enc(&sample(MessageKind::Pose));
    let (_, v, _, robot, epoch, seq, payload) = split(&bytes);
    for kind in MessageKind::ALL.into_iter().filter(|k| *k != MessageKind::Pose) {
        let e = dec(&raw(v, kind.tag(), robot, if kind.is_server() { 0 } else { epoch }, seq, payload));
        assert!(e.is_err(), "{kind}: {e:?}");
    }
}

#[test]
fn too_many_features() {
    let env = realistic_keyframe(11, 5);
    let bytes = enc(&env);
    let limits = Limits { max_features: 10, ..Limits::default() };
    let e = decode(&bytes, &limits).unwrap_err();
    assert_eq!(e, WireError::TooMany { what: "keyframe.features", count: 11, max: 10 });
    assert_eq!(e.reason(), "too_many");
    assert_eq!(env.encode(&limits).unwrap_err(), e);
    assert!(decode(&bytes, &Limits { max_features: 11, ..limits }).is_ok());
}

#[test]
fn too_many_list_entries() {
    let limits = Limits { max_epochs: 1, max_fleet_robots: 1, ..Limits::default() };
    for (kind, what) in [
        (MessageKind::Ack, "ack.watermarks"),
        (MessageKind::Correction, "correction.epochs"),
        (MessageKind::FleetState, "fleet.robots"),
    ] {
        let e = decode(&enc(&sample(kind)), &limits).unwrap_err();
        assert_eq!(e, WireError::TooMany { what, count: 2, max: 1 });
    }
}

#[test]
fn list_lengths_beyond_the_remaining_bytes_are_rejected_before_reserving() {
    let unlimited = Limits { max_epochs: usize::MAX, max_fleet_robots: usize::MAX, ..Limits::default() };
    for (kind, prefix, what) in [
        (MessageKind::Ack, 0usize, "ack.watermarks"),
        (MessageKind::Correction, 1, "correction.epochs"),
        (MessageKind::FleetState, 1, "fleet.robots"),
    ] {
        let bytes = enc(&sample(kind));
        for count in [3u64, 1 << 20, 1 << 40, u64::MAX] {
            let m = edit_payload(&bytes, |p| {
                // Replace the list length (one byte: 2) after the `prefix` bytes of graph version.
                assert_eq!(p[prefix], 2);
                let len = postcard::to_stdvec(&count).unwrap();
                p.splice(prefix..prefix + 1, len);
            });
            assert_eq!(decode(&m, &unlimited).unwrap_err(), WireError::Truncated { what }, "{kind} {count}");
            let e = dec(&m).unwrap_err();
            assert!(matches!(e, WireError::TooMany { .. } | WireError::Truncated { .. }), "{e}");
        }
    }
}

#[test]
fn strings_too_long() {
    let mut env = sample(MessageKind::Hello);
    if let Payload::Hello(h) = &mut env.payload {
        h.software_version = "v".repeat(200);
    }
    let e = env.encode(&Limits::default()).unwrap_err();
    assert_eq!(e, WireError::StringTooLong { field: "hello.software_version", len: 200, max: 128 });
    let wide = Limits { max_string_len: 1000, ..Limits::default() };
    let bytes = env.encode(&wide).unwrap();
    assert_eq!(dec(&bytes).unwrap_err(), e);
    assert!(decode(&bytes, &wide).is_ok());
}

#[test]
fn non_finite_numbers() {
    let nan = f64::NAN.to_le_bytes();
    // Pose stamp, patched on the wire.
    let mut bytes = enc(&sample(MessageKind::Pose));
    patch(&mut bytes, &1234.5678f64.to_le_bytes(), &nan);
    let e = dec(&bytes).unwrap_err();
    assert_eq!(e, WireError::NonFinite { field: "pose.stamp" });
    assert_eq!(e.reason(), "non_finite");
    // A translation of the fleet state's first robot.
    let mut bytes = enc(&sample(MessageKind::FleetState));
    patch(&mut bytes, &1.0f64.to_le_bytes(), &f64::INFINITY.to_le_bytes());
    assert_eq!(dec(&bytes).unwrap_err(), WireError::NonFinite { field: "fleet.robots.t_world_base" });
    // Rejected by the encoder too, including in features.
    let mut env = sample(MessageKind::Keyframe);
    keyframe_mut(&mut env).stamp = f64::INFINITY;
    assert_eq!(env.encode(&Limits::default()).unwrap_err(), WireError::NonFinite { field: "keyframe.stamp" });
    let mut env = sample(MessageKind::Keyframe);
    keyframe_mut(&mut env).features[3].depth = Some(f32::NAN);
    assert_eq!(env.encode(&Limits::default()).unwrap_err(), WireError::NonFinite { field: "keyframe.features.depth" });
    let mut env = sample(MessageKind::Keyframe);
    keyframe_mut(&mut env).features[0].angle = f32::NEG_INFINITY;
    assert!(matches!(env.encode(&Limits::default()), Err(WireError::NonFinite { .. })));
    let mut env = sample(MessageKind::Keyframe);
    keyframe_mut(&mut env).odometry.as_mut().unwrap().information[(2, 2)] = f64::NAN;
    assert!(matches!(env.encode(&Limits::default()), Err(WireError::NonFinite { .. })));
}

#[test]
fn invalid_ids() {
    let mut env = sample(MessageKind::Pose);
    for bad in ["", "a/b", "r*", "robot 1", &"x".repeat(33)] {
        env.robot = bad.to_string();
        assert!(matches!(env.encode(&Limits::default()), Err(WireError::InvalidId { field: "robot", .. })), "{bad:?}");
    }
    // On the wire, in the envelope and inside the fleet state.
    let bytes = enc(&sample(MessageKind::Pose));
    let (_, v, tag, _, epoch, seq, payload) = split(&bytes);
    let e = dec(&raw(v, tag, "a*b", epoch, seq, payload)).unwrap_err();
    assert_eq!(e, WireError::InvalidId { field: "robot", id: "a*b".into() });
    assert_eq!(e.reason(), "invalid_id");
    let mut fs = enc(&sample(MessageKind::FleetState));
    patch(&mut fs, b"spark2", b"spa/k2");
    assert!(matches!(dec(&fs), Err(WireError::InvalidId { field: "fleet.robots.robot", .. })));
    // Very long ids are cut in the error.
    let long = "é".repeat(3000);
    let WireError::InvalidId { id, .. } = dec(&raw(v, tag, &long, epoch, seq, payload)).unwrap_err() else { panic!() };
    assert!(id.len() < 200);
}

#[test]
fn invalid_values() {
    let limits = Limits::default();
    let invalid = |env: &Envelope, field: &str| match env.encode(&limits) {
        Err(WireError::Invalid { field: f, .. }) => assert_eq!(f, field),
        other => panic!("{field}: {other:?}"),
    };
    let mut env = sample(MessageKind::Keyframe);
    keyframe_mut(&mut env).masked_fraction = 1.5;
    invalid(&env, "keyframe.masked_fraction");
    let mut env = sample(MessageKind::Keyframe);
    keyframe_mut(&mut env).odometry.as_mut().unwrap().prev_seq = env.seq;
    invalid(&env, "keyframe.odometry.prev_seq");
    let mut env = sample(MessageKind::Keyframe);
    keyframe_mut(&mut env).odometry.as_mut().unwrap().information = -Matrix6::identity();
    invalid(&env, "keyframe.odometry.information");
    let mut env = sample(MessageKind::Keyframe);
    keyframe_mut(&mut env).odometry.as_mut().unwrap().information[(0, 5)] = 3.0;
    invalid(&env, "keyframe.odometry.information");
    let mut env = sample(MessageKind::Keyframe);
    keyframe_mut(&mut env).camera.fx = 0.0;
    invalid(&env, "keyframe.camera");
    let mut env = sample(MessageKind::Hello);
    if let Payload::Hello(h) = &mut env.payload {
        h.oldest_unacked = Some(KeyframeId { epoch: 2, seq: 18 });
    }
    invalid(&env, "hello.oldest_unacked");
    let mut env = sample(MessageKind::Hello);
    if let Payload::Hello(h) = &mut env.payload {
        h.footprint.size[1] = 0.0;
    }
    invalid(&env, "hello.footprint");
    let mut env = sample(MessageKind::Hello);
    if let Payload::Hello(h) = &mut env.payload {
        h.device = "Kinect\n".into();
    }
    invalid(&env, "hello.device");
    let mut env = sample(MessageKind::Ack);
    if let Payload::Ack(a) = &mut env.payload {
        a.watermarks.reverse();
    }
    invalid(&env, "ack.watermarks");
    let mut env = sample(MessageKind::FleetState);
    if let Payload::FleetState(f) = &mut env.payload {
        f.robots[1].robot = f.robots[0].robot.clone();
    }
    invalid(&env, "fleet.robots");
    let mut env = sample(MessageKind::Correction);
    env.epoch = 1;
    invalid(&env, "epoch");
    // A quaternion far from unit norm on the wire.
    let pose = Isometry3::from_parts(
        Translation3::new(0.0, 0.0, 0.0),
        Unit::new_unchecked(Quaternion::new(0.5, 0.0, 0.0, 0.0)),
    );
    let mut env = sample(MessageKind::Pose);
    env.payload = Payload::Pose(Pose { stamp: 1.0, t_odom_cam: pose });
    invalid(&env, "pose.t_odom_cam");
    let bytes = edit_payload(&enc(&sample(MessageKind::Pose)), |p| {
        // The quaternion's w is the payload's last f64.
        let n = p.len();
        p[n - 8..].copy_from_slice(&2.0f64.to_le_bytes());
    });
    assert!(matches!(dec(&bytes), Err(WireError::Invalid { field: "pose.t_odom_cam", .. })));
}

#[test]
fn slightly_off_quaternions_are_renormalised() {
    let bytes = edit_payload(&enc(&sample(MessageKind::Pose)), |p| {
        let n = p.len();
        let w = f64::from_le_bytes(p[n - 8..].try_into().unwrap());
        p[n - 8..].copy_from_slice(&(w * (1.0 + 1e-8)).to_le_bytes());
    });
    let Payload::Pose(p) = dec(&bytes).unwrap().payload else { panic!() };
    assert!((p.t_odom_cam.rotation.quaternion().norm() - 1.0).abs() < 1e-15);
}

#[test]
fn values_outside_the_quantisation_ranges() {
    let limits = Limits::default();
    let out = |env: &Envelope, field: &str| match env.encode(&limits) {
        Err(e @ WireError::OutOfRange { .. }) => {
            assert!(e.to_string().starts_with(field), "{e}");
            assert_eq!(e.reason(), "out_of_range");
        }
        other => panic!("{field}: {other:?}"),
    };
    let mut env = sample(MessageKind::Keyframe);
    keyframe_mut(&mut env).features[0].x = 9000.0;
    out(&env, "keyframe.features.x");
    let mut env = sample(MessageKind::Keyframe);
    keyframe_mut(&mut env).features[0].y = PIXEL_MIN - 1.0;
    out(&env, "keyframe.features.y");
    let mut env = sample(MessageKind::Keyframe);
    keyframe_mut(&mut env).features[0].depth = Some(0.02);
    out(&env, "keyframe.features.depth");
    let mut env = sample(MessageKind::Keyframe);
    keyframe_mut(&mut env).features[0].depth = Some(150.0);
    out(&env, "keyframe.features.depth");
    let mut env = sample(MessageKind::Keyframe);
    keyframe_mut(&mut env).features[0].octave = MAX_OCTAVE + 1;
    out(&env, "keyframe.features.octave");
    // The range ends themselves are fine.
    let mut env = sample(MessageKind::Keyframe);
    let k = keyframe_mut(&mut env);
    k.features[0].x = PIXEL_MIN;
    k.features[0].y = PIXEL_MAX;
    k.features[0].depth = Some(DEPTH_MAX);
    k.features[1].depth = Some(DEPTH_MIN);
    k.features[1].octave = MAX_OCTAVE;
    k.features[1].angle = -0.1;
    let Payload::Keyframe(got) = dec(&enc(&env)).unwrap().payload else { panic!() };
    assert_eq!((got.features[0].x, got.features[0].y), (PIXEL_MIN, PIXEL_MAX));
    assert_eq!(got.features[1].octave, MAX_OCTAVE);
    assert_eq!(got.features[1].angle, 0.0);
}

#[test]
fn key_checks() {
    let fleet = "lab";
    let keyframe = enc(&sample(MessageKind::Keyframe));
    let header = decode_header(&keyframe, &Limits::default()).unwrap();
    let own = Key::robot(fleet, "spark1", Channel::Keyframe).unwrap();
    header.check_key(&own).unwrap();
    // Another robot's key.
    let e = header.check_key(&Key::robot(fleet, "spark2", Channel::Keyframe).unwrap()).unwrap_err();
    assert_eq!(e, WireError::RobotMismatch { expected: "spark2".into(), found: "spark1".into() });
    assert_eq!(e.reason(), "robot_mismatch");
    // The right robot on the wrong channel.
    let e = header.check_key(&Key::robot(fleet, "spark1", Channel::Pose).unwrap()).unwrap_err();
    assert_eq!(e, WireError::KindMismatch { expected: MessageKind::Pose, found: MessageKind::Keyframe });
    assert_eq!(e.reason(), "kind_mismatch");
    assert!(header.check_key(&Key::robot(fleet, "spark1", Channel::Alive).unwrap()).is_err());
    // Server messages name their addressee; the fleet state names the fleet.
    let ack = dec(&enc(&sample(MessageKind::Ack))).unwrap();
    ack.check_key(&Key::robot(fleet, "spark1", Channel::Ack).unwrap()).unwrap();
    assert!(ack.check_key(&Key::robot(fleet, "spark9", Channel::Ack).unwrap()).is_err());
    let fs = dec(&enc(&sample(MessageKind::FleetState))).unwrap();
    fs.check_key(&Key::fleet_state("lab").unwrap()).unwrap();
    assert!(matches!(fs.check_key(&Key::fleet_state("other").unwrap()), Err(WireError::RobotMismatch { .. })));
    // Every kind fits the channel it names.
    for kind in MessageKind::ALL {
        let env = sample(kind);
        let key = match kind.channel() {
            Channel::Fleet => Key::fleet_state(&env.robot).unwrap(),
            c => Key::robot(fleet, &env.robot, c).unwrap(),
        };
        env.check_key(&key).unwrap();
    }
}

#[test]
fn errors_read_well() {
    let e = WireError::TooMany { what: "keyframe.features", count: 5000, max: 4000 };
    assert_eq!(e.to_string(), "keyframe.features: 5000 entries exceed the limit of 4000");
    let e = WireError::UnsupportedVersion { found: 9 };
    assert_eq!(e.to_string(), "unsupported schema version 9 (this build speaks version 1)");
}

#[test]
fn limits_load_from_toml() {
    let l: Limits = toml::from_str("max_features = 2000\nmax_string_len = 64").unwrap();
    assert_eq!(l, Limits { max_features: 2000, max_string_len: 64, ..Limits::default() });
    assert!(toml::from_str::<Limits>("max_feature = 2000").is_err());
}
