//! Round trips of every message kind, the keyframe size budget and the accuracy of the feature
//! quantisation.

mod protocol_support;

use af_common::protocol::*;
use nalgebra::Vector3;
use proptest::prelude::*;
use protocol_support::*;

/// Half a depth step of the logarithmic code, relative: exp(ln(1000) / 8190 / 2) - 1 = 4.218e-4.
const DEPTH_REL_BOUND: f64 = 4.22e-4;

fn angle_diff(a: f32, b: f32) -> f32 {
    let d = (a - b).rem_euclid(360.0);
    d.min(360.0 - d)
}

/// Asserts that `got` is `want` up to the documented quantisation of its features.
fn assert_keyframe_close(want: &Keyframe, got: &Keyframe) {
    assert_eq!(got.stamp, want.stamp);
    assert_eq!(got.t_odom_cam, want.t_odom_cam);
    assert_eq!(got.odometry, want.odometry);
    assert_eq!(got.camera, want.camera);
    assert_eq!(got.masked_fraction, want.masked_fraction);
    assert_eq!(got.features.len(), want.features.len());
    for (w, g) in want.features.iter().zip(&got.features) {
        assert!((g.x - w.x).abs() <= PIXEL_STEP / 2.0 + 1e-3, "x {} -> {}", w.x, g.x);
        assert!((g.y - w.y).abs() <= PIXEL_STEP / 2.0 + 1e-3, "y {} -> {}", w.y, g.y);
        assert!(angle_diff(g.angle, w.angle) <= ANGLE_STEP_DEG / 2.0 + 1e-3, "angle {} -> {}", w.angle, g.angle);
        assert!((0.0..360.0).contains(&g.angle));
        assert_eq!(g.octave, w.octave);
        assert_eq!(g.descriptor, w.descriptor);
        match (w.depth, g.depth) {
            (None, None) => {}
            (Some(a), Some(b)) => {
                let rel = (f64::from(b) / f64::from(a) - 1.0).abs();
                assert!(rel <= DEPTH_REL_BOUND, "depth {a} -> {b} ({rel:e})");
            }
            other => panic!("depth presence changed: {other:?}"),
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 300, ..ProptestConfig::default() })]

    #[test]
    fn every_kind_round_trips(env in arb_envelope()) {
        let limits = Limits::default();
        let bytes = env.encode(&limits).unwrap();
        let header = decode_header(&bytes, &limits).unwrap();
        prop_assert_eq!(header.kind, env.kind());
        prop_assert_eq!(header.robot, env.robot.as_str());
        prop_assert_eq!((header.epoch, header.seq), (env.epoch, env.seq));
        let got = header.decode(&limits).unwrap();
        match (&env.payload, &got.payload) {
            (Payload::Keyframe(want), Payload::Keyframe(k)) => {
                prop_assert_eq!((&got.robot, got.epoch, got.seq), (&env.robot, env.epoch, env.seq));
                assert_keyframe_close(want, k);
            }
            _ => prop_assert_eq!(&got, &env),
        }
        // Quantisation is idempotent: what was received encodes to the very same bytes.
        prop_assert_eq!(got.encode(&limits).unwrap(), bytes);
    }

    #[test]
    fn points_are_rebuilt_within_the_quantisation(
        (seq, mut kf) in arb_keyframe(30),
        pts in proptest::collection::vec((-1.0..1.0f64, -1.0..1.0f64, 0.3..20.0f64), 30),
    ) {
        // Put each feature at the projection of a known camera-frame point.
        let c = kf.camera;
        kf.camera.cx = c.cx.clamp(0.0, 2000.0);
        kf.camera.cy = c.cy.clamp(0.0, 2000.0);
        let c = kf.camera;
        let mut truth = Vec::new();
        for (f, &(u, v, z)) in kf.features.iter_mut().zip(&pts) {
            let p = Vector3::new(u * z * 0.5, v * z * 0.5, z);
            let x = c.fx * p.x / p.z + c.cx;
            let y = c.fy * p.y / p.z + c.cy;
            let encodable = PIXEL_MIN as f64..PIXEL_MAX as f64;
            if !encodable.contains(&x) || !encodable.contains(&y) {
                continue;
            }
            f.x = x as f32;
            f.y = y as f32;
            f.depth = Some(z as f32);
            truth.push((p, *f));
        }
        kf.features = truth.iter().map(|(_, f)| *f).collect();
        let env = Envelope { robot: "r".into(), epoch: 0, seq, payload: Payload::Keyframe(kf) };
        let limits = Limits::default();
        let got = decode(&env.encode(&limits).unwrap(), &limits).unwrap();
        let Payload::Keyframe(k) = got.payload else { panic!("not a keyframe") };
        for (i, (p, _)) in truth.iter().enumerate() {
            let q = k.point_cam(i).unwrap();
            // Lateral: half a pixel step through the focal length (plus the f32 pixel of the input);
            // depth: half a logarithmic step.
            let lateral = (PIXEL_STEP as f64 / 2.0 + 1e-3) * p.z / c.fx.min(c.fy) * 2f64.sqrt();
            let lateral = lateral + DEPTH_REL_BOUND * p.xy().norm();
            prop_assert!((q.xy() - p.xy()).norm() <= lateral * 1.001 + 1e-6, "{p} -> {q}");
            prop_assert!((q.z - p.z).abs() <= DEPTH_REL_BOUND * p.z + 1e-6, "{p} -> {q}");
        }
    }
}

#[test]
fn keyframe_of_1000_features_is_under_40_kb() {
    let env = realistic_keyframe(1000, 1);
    let bytes = env.encode(&Limits::default()).unwrap();
    println!(
        "keyframe with 1000 features: {} bytes ({:.2} bytes per feature, {} of them the fixed part)",
        bytes.len(),
        bytes.len() as f64 / 1000.0,
        bytes.len() - 1000 * FEATURE_WIRE_BYTES
    );
    assert!(bytes.len() <= 40_000, "{} bytes", bytes.len());
    // The size is the fixed part plus a record per feature, whatever the content; only the varint
    // length prefixes of the feature block and of the payload grow (by 2 and 1 bytes here).
    let empty = realistic_keyframe(0, 1).encode(&Limits::default()).unwrap().len();
    assert!(bytes.len() - empty <= 1000 * FEATURE_WIRE_BYTES + 4);
    // And what goes out comes back within the stated quantisation.
    let got = decode(&bytes, &Limits::default()).unwrap();
    let (Payload::Keyframe(want), Payload::Keyframe(k)) = (&env.payload, &got.payload) else { panic!() };
    assert_keyframe_close(want, k);
}

#[test]
fn default_limits_take_a_4000_feature_keyframe() {
    let limits = Limits::default();
    let bytes = realistic_keyframe(limits.max_features, 2).encode(&limits).unwrap();
    assert!(bytes.len() <= limits.max_message_bytes);
    assert_eq!(decode(&bytes, &limits).unwrap().kind(), MessageKind::Keyframe);
}

#[test]
fn measured_quantisation_errors_match_the_documentation() {
    let env = realistic_keyframe(4000, 3);
    let got = decode(&env.encode(&Limits::default()).unwrap(), &Limits::default()).unwrap();
    let (Payload::Keyframe(want), Payload::Keyframe(k)) = (&env.payload, &got.payload) else { panic!() };
    let (mut px, mut ang, mut dep) = (0f32, 0f32, 0f64);
    for (w, g) in want.features.iter().zip(&k.features) {
        px = px.max((g.x - w.x).abs()).max((g.y - w.y).abs());
        ang = ang.max(angle_diff(g.angle, w.angle));
        if let (Some(a), Some(b)) = (w.depth, g.depth) {
            dep = dep.max((f64::from(b) / f64::from(a) - 1.0).abs());
        }
    }
    println!("max errors over 4000 features: pixel {px:.4} px, angle {ang:.4} deg, depth {:.4} %", dep * 100.0);
    assert!(px <= 0.125 + 1e-4 && ang <= 0.7032 && dep <= DEPTH_REL_BOUND);
    // With 4000 uniform samples the worst cases come close to the bounds: the steps are what they say.
    assert!(px > 0.12 && ang > 0.69 && dep > 0.9 * DEPTH_REL_BOUND);
}

#[test]
fn small_messages_are_small() {
    let limits = Limits::default();
    let pose = sample(MessageKind::Pose).encode(&limits).unwrap().len();
    let ack = sample(MessageKind::Ack).encode(&limits).unwrap().len();
    println!("pose message {pose} bytes, ack with 2 epochs {ack} bytes");
    assert!(pose <= 90, "{pose}");
    assert!(ack <= 24, "{ack}");
}
