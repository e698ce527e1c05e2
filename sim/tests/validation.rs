//! Bad scenario files are rejected with the offending key and the reason.

use std::path::Path;

use af_sim::LoadedScenario;

fn base() -> String {
    std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/small.toml")).unwrap()
}

fn error_of(text: &str) -> String {
    match LoadedScenario::parse(text, Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/small.toml")) {
        Ok(_) => panic!("accepted a bad scenario:\n{text}"),
        Err(e) => e.to_string(),
    }
}

fn expect(text: String, parts: &[&str]) {
    let e = error_of(&text);
    for p in parts {
        assert!(e.contains(p), "error {e:?} should mention {p:?}");
    }
    assert!(e.contains("small.toml"), "error {e:?} should name the file");
}

#[test]
fn the_test_scenario_itself_is_valid() {
    let l =
        LoadedScenario::parse(&base(), Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/small.toml")).unwrap();
    assert_eq!(l.scenario.robots.len(), 2);
}

#[test]
fn unknown_keys_and_wrong_types_are_named() {
    expect(base().replace("duration = 2.0", "duration = 2.0\nlength = 3.0"), &["length"]);
    expect(base().replace("rt60 = 0.4", "rt_60 = 0.4"), &["rt_60"]);
    expect(base().replace("max_speed = 0.5", "max_speed = \"fast\""), &["max_speed"]);
    expect(base().replace("pattern = \"bricks\"", "pattern = \"marble\""), &["marble"]);
}

#[test]
fn semantic_errors_name_key_and_reason() {
    let b = base();
    expect(b.replace("floor = \"tiles\"", "floor = \"lava\""), &["room.floor", "unknown material"]);
    expect(
        b.replace("type = \"bot\"\nwaypoints = [[1.0", "type = \"tank\"\nwaypoints = [[1.0"),
        &["robot[0].type", "tank"],
    );
    expect(b.replace("id = \"b\"", "id = \"a\""), &["robot[1].id", "duplicate"]);
    expect(b.replace("duration = 2.0", "duration = -1.0"), &["duration"]);
    expect(b.replace("rt60 = 0.4", "rt60 = 0.05"), &["audio.rt60", "Sabine"]);
    expect(b.replace("early_ms = 50.0", "early_ms = 12.0"), &["audio.early_ms", "diagonal"]);
    expect(
        b.replace("position = [4.2, 3.3, 0.0]", "position = [5.2, 3.3, 0.0]"),
        &["furniture[0].position", "inside the room"],
    );
    expect(b.replace("center = [1.5, 1.2]", "center = [3.9, 1.2]"), &["poster[0].center", "within its wall"]);
    expect(
        b.replace("intervals = [[0.3, 1.5]]", "intervals = [[0.3, 2.5]]"),
        &["robot[1].sources[0].intervals[0]", "duration"],
    );
    expect(
        b.replace("intervals = [[0.3, 1.5]]", "intervals = [[1.0, 0.5]]"),
        &["robot[1].sources[0].intervals[0]", "start < end"],
    );
    expect(
        b.replace("{ name = \"voice\", kind = \"speech\"", "{ name = \"voice\", kind = \"speech\", period = 1.0"),
        &["person[0].sources[0].period", "not used"],
    );
    expect(
        b.replace("waypoints = [[1.0, 1.0], [2.4, 1.1], [3.4, 1.6]]", "waypoints = [[1.0, 1.0], [2.4]]"),
        &["robot[0].waypoints[1]"],
    );
    expect(b.replace("texture_size = 256", "texture_size = 300"), &["render.texture_size", "power of two"]);
}

#[test]
fn paths_through_walls_furniture_or_other_bodies_are_rejected() {
    let b = base();
    let a_path = "waypoints = [[1.0, 1.0], [2.4, 1.1], [3.4, 1.6]]";
    let b_path = "waypoints = [[3.6, 2.5], [2.6, 2.5], [1.6, 2.2]]";
    expect(
        b.replace(a_path, "waypoints = [[1.0, 1.0], [1.2, 0.3], [2.0, 0.2]]"),
        &["robot[0].waypoints", "leaves the room"],
    );
    expect(b.replace(b_path, "waypoints = [[3.6, 2.5], [4.1, 3.2]]"), &["robot[1].waypoints", "table"]);
    expect(b.replace(b_path, "waypoints = [[1.45, 1.1], [2.6, 2.5]]"), &["collides", "b", "a"]);
}

#[test]
fn missing_device_file_is_reported() {
    let e = error_of(&base().replace("../../../configs/azure_kinect.toml", "../nowhere/kinect.toml"));
    assert!(e.contains("kinect.toml"), "{e}");
}
