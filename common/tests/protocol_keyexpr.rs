//! Key expressions: every form round-trips through its string, everything else is rejected.

mod protocol_support;

use af_common::keyexpr::*;
use proptest::prelude::*;
use protocol_support::arb_id;

fn arb_key() -> impl Strategy<Value = Key> {
    (arb_id(), arb_id(), prop::sample::select(Channel::ALL.to_vec())).prop_map(|(fleet, robot, channel)| {
        if channel.has_robot() {
            Key::robot(&fleet, &robot, channel).unwrap()
        } else {
            Key::fleet_state(&fleet).unwrap()
        }
    })
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 500, ..ProptestConfig::default() })]

    #[test]
    fn keys_round_trip(key in arb_key()) {
        let s = key.to_string();
        let parsed = Key::parse(&s).unwrap();
        prop_assert_eq!(&parsed, &key);
        prop_assert_eq!(parsed.to_string(), s);
    }

    #[test]
    fn wildcards_cover_exactly_their_channel(key in arb_key(), other in prop::sample::select(Channel::ALL.to_vec())) {
        // Zenoh's `*` matches one chunk: substitute the robot chunk and compare.
        let pattern = subscription(key.fleet(), other).unwrap();
        let concrete = key.to_string();
        let matches = match key.robot_id() {
            Some(r) => pattern.replace('*', r) == concrete,
            None => pattern == concrete,
        };
        prop_assert_eq!(matches, other == key.channel());
    }

    #[test]
    fn garbage_never_parses_or_panics(s in "\\PC{0,80}") {
        // Random text is accepted only if it prints back identically.
        if let Ok(k) = Key::parse(&s) {
            prop_assert_eq!(k.to_string(), s);
        }
    }

    #[test]
    fn bad_ids_are_rejected(fleet in arb_id(), bad in "[A-Za-z0-9]{0,3}[/*$#? .]{1,2}[A-Za-z0-9]{0,3}") {
        prop_assert!(Key::robot(&fleet, &bad, Channel::Keyframe).is_err());
        prop_assert!(Key::fleet_state(&bad).is_err());
        let key = format!("af/{fleet}/robot/{bad}/pose");
        prop_assert!(Key::parse(&key).is_err());
    }
}

#[test]
fn parses_the_design_forms() {
    let k = Key::parse("af/lab/robot/spark1/keyframe").unwrap();
    assert_eq!((k.fleet(), k.robot_id(), k.channel()), ("lab", Some("spark1"), Channel::Keyframe));
    let k = Key::parse("af/lab/server/correction/spark-2").unwrap();
    assert_eq!((k.fleet(), k.robot_id(), k.channel()), ("lab", Some("spark-2"), Channel::Correction));
    let k = Key::parse("af/lab/server/fleet").unwrap();
    assert_eq!((k.fleet(), k.robot_id(), k.channel()), ("lab", None, Channel::Fleet));
    // Ids that look like keywords are still just ids.
    let k = Key::parse("af/server/robot/robot/alive").unwrap();
    assert_eq!((k.fleet(), k.robot_id(), k.channel()), ("server", Some("robot"), Channel::Alive));
}

#[test]
fn rejects_everything_else() {
    for s in [
        "",
        "af",
        "af/lab",
        "af/lab/robot",
        "af/lab/robot/spark1",
        "af/lab/robot/spark1/keyframe/",
        "af/lab/robot/spark1/keyframe/extra",
        "af/lab/robot/spark1/ack",
        "af/lab/robot/spark1/fleet",
        "af/lab/robot/*/keyframe",
        "af/lab/robot/**",
        "af/*/robot/spark1/pose",
        "af//robot/spark1/pose",
        "af/lab/robot//pose",
        "/af/lab/robot/spark1/pose",
        "AF/lab/robot/spark1/pose",
        "xx/lab/robot/spark1/pose",
        "af/lab/server/ack",
        "af/lab/server/ack/",
        "af/lab/server/ack/spark1/x",
        "af/lab/server/keyframe/spark1",
        "af/lab/server/fleet/spark1",
        "af/lab/server/fleet/",
        "af/lab/servers/fleet",
        "af/lab/robot/sp ark/pose",
        "af/lab/robot/spark1/Pose",
    ] {
        assert!(Key::parse(s).is_err(), "{s:?} parsed");
    }
    let e = Key::parse(&format!("af/lab/robot/{}/pose", "x".repeat(40))).unwrap_err();
    assert!(matches!(e, KeyExprError::InvalidRobot(_)), "{e}");
    let e = Key::parse("af/l*b/server/fleet").unwrap_err();
    assert!(matches!(e, KeyExprError::InvalidFleet(_)), "{e}");
    // Long input is cut in the error message.
    let e = Key::parse(&"a/".repeat(10_000)).unwrap_err();
    assert!(e.to_string().len() < 200);
}

#[test]
fn construction_checks_the_robot_against_the_channel() {
    assert_eq!(Key::robot("lab", "a", Channel::Fleet), Err(KeyExprError::NoRobotOnChannel(Channel::Fleet)));
    assert!(matches!(subscription("l/ab", Channel::Pose), Err(KeyExprError::InvalidFleet(_))));
    assert_eq!(subscription("lab", Channel::Alive).unwrap(), "af/lab/robot/*/alive");
    assert_eq!(subscription("lab", Channel::Ack).unwrap(), "af/lab/server/ack/*");
    assert!(Channel::ALL.iter().filter(|c| c.is_agent()).all(|c| c.has_robot()));
}
