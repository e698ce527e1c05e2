//! Generators and helpers shared by the protocol tests.
#![allow(dead_code)]

use af_common::config::{CameraIntrinsics, Footprint};
use af_common::protocol::*;
use nalgebra::{Isometry3, Matrix6, Translation3, UnitQuaternion, Vector3};
use proptest::collection::vec;
use proptest::prelude::*;

pub fn arb_id() -> impl Strategy<Value = String> {
    "[A-Za-z0-9_-]{1,32}"
}

pub fn arb_pose() -> impl Strategy<Value = Isometry3<f64>> {
    (prop::array::uniform3(-100.0..100.0f64), prop::array::uniform3(-1.8..1.8f64)).prop_map(|(t, r)| {
        Isometry3::from_parts(Translation3::from(Vector3::from(t)), UnitQuaternion::from_scaled_axis(Vector3::from(r)))
    })
}

pub fn arb_camera() -> impl Strategy<Value = CameraIntrinsics> {
    (1..4097u32, 1..3073u32, 50.0..3000.0f64, 50.0..3000.0f64, -10.0..4000.0f64, -10.0..3000.0f64)
        .prop_map(|(width, height, fx, fy, cx, cy)| CameraIntrinsics { width, height, fx, fy, cx, cy })
}

pub fn arb_footprint() -> impl Strategy<Value = Footprint> {
    (prop::array::uniform3(0.01..5.0f64), prop::option::of(prop::array::uniform3(-2.0..2.0f64)))
        .prop_map(|(size, center)| Footprint { size, center })
}

/// Printable text without control characters, 1 to `max` bytes or so.
pub fn arb_text() -> impl Strategy<Value = String> {
    "[ -~]{1,40}"
}

pub fn arb_feature() -> impl Strategy<Value = Feature> {
    (
        -100.0..4000.0f32,
        -100.0..3000.0f32,
        0..=MAX_OCTAVE,
        -720.0..720.0f32,
        prop::option::of((DEPTH_MIN.ln()..DEPTH_MAX.ln()).prop_map(f32::exp)),
        prop::array::uniform32(any::<u8>()),
    )
        .prop_map(|(x, y, octave, angle, depth, descriptor)| Feature {
            x,
            y,
            octave,
            angle,
            depth: depth.map(|z| z.clamp(DEPTH_MIN, DEPTH_MAX)),
            descriptor,
        })
}

/// Symmetric positive definite: A^T A is bitwise symmetric and adding a positive diagonal makes it
/// definite.
pub fn arb_information() -> impl Strategy<Value = Matrix6<f64>> {
    (vec(-10.0..10.0f64, 36), prop::array::uniform6(0.1..1000.0f64)).prop_map(|(a, d)| {
        let a = Matrix6::from_column_slice(&a);
        let mut m = a.transpose() * a;
        for (i, v) in d.iter().enumerate() {
            m[(i, i)] += v;
        }
        m
    })
}

pub fn arb_keyframe(max_features: usize) -> impl Strategy<Value = (u64, Keyframe)> {
    (
        1u64..1_000_000,
        0.0..1e6f64,
        arb_pose(),
        prop::option::of((arb_pose(), arb_information())),
        arb_camera(),
        0.0..=1.0f32,
        vec(arb_feature(), 0..max_features),
    )
        .prop_flat_map(|(seq, stamp, t_odom_cam, odo, camera, masked_fraction, features)| {
            (0..seq).prop_map(move |prev_seq| {
                let odometry = odo.map(|(t_prev_cur, information)| OdometryEdge { prev_seq, t_prev_cur, information });
                (seq, Keyframe { stamp, t_odom_cam, odometry, camera, masked_fraction, features: features.clone() })
            })
        })
}

pub fn arb_hello() -> impl Strategy<Value = (u32, u64, Hello)> {
    (
        any::<u32>(),
        any::<u64>(),
        (arb_text(), arb_footprint(), arb_pose(), arb_camera()),
        (arb_text(), any::<u8>(), arb_text(), any::<bool>()),
    )
        .prop_flat_map(
            |(epoch, seq, (robot_type, footprint, t_base_cam, camera), (device, mics, version, pending))| {
                // The oldest unacknowledged keyframe is at or before the next one.
                (0..=epoch, any::<u64>()).prop_map(move |(e, s)| {
                    let oldest = KeyframeId { epoch: e, seq: if e == epoch { s.min(seq) } else { s } };
                    let hello = Hello {
                        robot_type: robot_type.clone(),
                        footprint,
                        t_base_cam,
                        camera,
                        device: device.clone(),
                        microphones: mics,
                        software_version: version.clone(),
                        oldest_unacked: pending.then_some(oldest),
                    };
                    (epoch, seq, hello)
                })
            },
        )
}

fn ascending_epochs(max: usize) -> impl Strategy<Value = Vec<u32>> {
    prop::collection::btree_set(any::<u32>(), 0..max).prop_map(|s| s.into_iter().collect())
}

pub fn arb_ack() -> impl Strategy<Value = Ack> {
    (ascending_epochs(20), vec(any::<u64>(), 20)).prop_map(|(epochs, seqs)| Ack {
        watermarks: epochs.iter().zip(seqs).map(|(&epoch, next_seq)| AckWatermark { epoch, next_seq }).collect(),
    })
}

pub fn arb_correction() -> impl Strategy<Value = Correction> {
    (any::<u64>(), ascending_epochs(10), vec(arb_pose(), 10)).prop_map(|(graph_version, epochs, poses)| Correction {
        graph_version,
        epochs: epochs
            .iter()
            .zip(poses)
            .map(|(&epoch, t_world_odom)| EpochCorrection { epoch, t_world_odom })
            .collect(),
    })
}

pub fn arb_fleet_state() -> impl Strategy<Value = FleetState> {
    let robot = (any::<u32>(), -1e6..1e6f64, prop::option::of(arb_pose()), arb_footprint(), any::<bool>());
    (any::<u64>(), prop::collection::btree_map(arb_id(), robot, 0..10)).prop_map(|(graph_version, robots)| FleetState {
        graph_version,
        robots: robots
            .into_iter()
            .map(|(robot, (epoch, stamp, t_world_base, footprint, connected))| RobotState {
                robot,
                epoch,
                stamp,
                t_world_base,
                footprint,
                connected,
            })
            .collect(),
    })
}

/// A valid message of any kind.
pub fn arb_envelope() -> impl Strategy<Value = Envelope> {
    let robot_msg = |robot: String, epoch: u32, seq: u64, payload: Payload| Envelope { robot, epoch, seq, payload };
    prop_oneof![
        (arb_id(), arb_hello()).prop_map(move |(r, (e, s, h))| robot_msg(r, e, s, Payload::Hello(h))),
        (arb_id(), any::<u32>(), arb_keyframe(40)).prop_map(move |(r, e, (s, k))| robot_msg(
            r,
            e,
            s,
            Payload::Keyframe(k)
        )),
        (arb_id(), any::<u32>(), any::<u64>(), -1e6..1e6f64, arb_pose()).prop_map(
            move |(r, e, s, stamp, t_odom_cam)| robot_msg(r, e, s, Payload::Pose(Pose { stamp, t_odom_cam }))
        ),
        (arb_id(), any::<u64>(), arb_ack()).prop_map(move |(r, s, a)| robot_msg(r, 0, s, Payload::Ack(a))),
        (arb_id(), any::<u64>(), arb_correction()).prop_map(move |(r, s, c)| robot_msg(
            r,
            0,
            s,
            Payload::Correction(c)
        )),
        (arb_id(), any::<u64>(), arb_fleet_state()).prop_map(move |(f, s, st)| robot_msg(
            f,
            0,
            s,
            Payload::FleetState(st)
        )),
    ]
}

/// A keyframe as an agent at 1280x720 would send it: features spread over the image, 90 % with depth
/// between 0.5 and 5 m, all 8 octaves.
pub fn realistic_keyframe(n: usize, seed: u64) -> Envelope {
    let mut state = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
    let mut next = move || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        (state >> 11) as f64 / (1u64 << 53) as f64
    };
    let camera = CameraIntrinsics { width: 1280, height: 720, fx: 605.1, fy: 604.9, cx: 638.2, cy: 367.4 };
    let features = (0..n)
        .map(|_| {
            let mut descriptor = [0u8; 32];
            descriptor.iter_mut().for_each(|b| *b = (next() * 256.0) as u8);
            Feature {
                x: (next() * 1280.0) as f32,
                y: (next() * 720.0) as f32,
                octave: (next() * 8.0) as u8,
                angle: (next() * 360.0) as f32,
                depth: (next() < 0.9).then(|| (0.5 + next() * 4.5) as f32),
                descriptor,
            }
        })
        .collect();
    let mut information = Matrix6::identity() * 1e4;
    information[(0, 1)] = 12.5;
    information[(1, 0)] = 12.5;
    Envelope {
        robot: "spark1".into(),
        epoch: 3,
        seq: 1234,
        payload: Payload::Keyframe(Keyframe {
            stamp: 1_700_000_123.456,
            t_odom_cam: Isometry3::from_parts(
                Translation3::new(1.5, -0.25, 12.0),
                UnitQuaternion::from_euler_angles(0.1, -0.2, 2.9),
            ),
            odometry: Some(OdometryEdge {
                prev_seq: 1233,
                t_prev_cur: Isometry3::from_parts(
                    Translation3::new(0.12, 0.01, 0.3),
                    UnitQuaternion::from_euler_angles(0.01, 0.05, -0.02),
                ),
                information,
            }),
            camera,
            masked_fraction: 0.23,
            features,
        }),
    }
}

/// A small valid message of each kind, for the error tests.
pub fn sample(kind: MessageKind) -> Envelope {
    let pose =
        Isometry3::from_parts(Translation3::new(1.0, 2.0, 3.0), UnitQuaternion::from_euler_angles(0.3, 0.2, 0.1));
    let footprint = Footprint { size: [0.5, 0.4, 0.6], center: None };
    let camera = CameraIntrinsics { width: 640, height: 480, fx: 525.0, fy: 525.0, cx: 319.5, cy: 239.5 };
    let (epoch, seq, payload) = match kind {
        MessageKind::Hello => (
            2,
            17,
            Payload::Hello(Hello {
                robot_type: "spark".into(),
                footprint,
                t_base_cam: pose,
                camera,
                device: "Azure Kinect DK".into(),
                microphones: 7,
                software_version: "0.1.0".into(),
                oldest_unacked: Some(KeyframeId { epoch: 2, seq: 10 }),
            }),
        ),
        MessageKind::Keyframe => {
            let Payload::Keyframe(k) = realistic_keyframe(12, 7).payload else { unreachable!() };
            (3, 1234, Payload::Keyframe(k))
        }
        MessageKind::Pose => (3, 99, Payload::Pose(Pose { stamp: 1234.5678, t_odom_cam: pose })),
        MessageKind::Ack => (
            0,
            5,
            Payload::Ack(Ack {
                watermarks: vec![AckWatermark { epoch: 0, next_seq: 40 }, AckWatermark { epoch: 3, next_seq: 7 }],
            }),
        ),
        MessageKind::Correction => (
            0,
            6,
            Payload::Correction(Correction {
                graph_version: 12,
                epochs: vec![
                    EpochCorrection { epoch: 0, t_world_odom: Isometry3::identity() },
                    EpochCorrection { epoch: 3, t_world_odom: pose },
                ],
            }),
        ),
        MessageKind::FleetState => (
            0,
            7,
            Payload::FleetState(FleetState {
                graph_version: 12,
                robots: vec![
                    RobotState {
                        robot: "spark1".into(),
                        epoch: 3,
                        stamp: 12.5,
                        t_world_base: Some(pose),
                        footprint,
                        connected: true,
                    },
                    RobotState {
                        robot: "spark2".into(),
                        epoch: 0,
                        stamp: 11.0,
                        t_world_base: None,
                        footprint,
                        connected: false,
                    },
                ],
            }),
        ),
    };
    let robot = if kind == MessageKind::FleetState { "lab" } else { "spark1" };
    Envelope { robot: robot.into(), epoch, seq, payload }
}

/// The envelope fields of an encoded message, parsed independently of the library.
pub fn split(bytes: &[u8]) -> ([u8; 4], u16, u8, &str, u32, u64, &[u8]) {
    postcard::from_bytes(bytes).expect("a well-formed envelope")
}

/// Builds an envelope from raw parts, bypassing every check of the library.
pub fn raw(version: u16, tag: u8, robot: &str, epoch: u32, seq: u64, payload: &[u8]) -> Vec<u8> {
    postcard::to_stdvec(&(MAGIC, version, tag, robot, epoch, seq, payload)).unwrap()
}

/// Re-wraps a message after `edit` changed its payload bytes.
pub fn edit_payload(bytes: &[u8], edit: impl FnOnce(&mut Vec<u8>)) -> Vec<u8> {
    let (_, version, tag, robot, epoch, seq, payload) = split(bytes);
    let mut p = payload.to_vec();
    edit(&mut p);
    raw(version, tag, robot, epoch, seq, &p)
}

/// Replaces the first occurrence of `from` in `bytes` by `to` (same length).
pub fn patch(bytes: &mut [u8], from: &[u8], to: &[u8]) {
    assert_eq!(from.len(), to.len());
    let at = bytes.windows(from.len()).position(|w| w == from).expect("pattern present");
    bytes[at..at + to.len()].copy_from_slice(to);
}
