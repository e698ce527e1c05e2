//! The default scenarios are valid and do what they are for: robots that see and hear each other, large
//! occlusions in the manipulator scenario, and shared viewpoints so that every robot's map can be merged.

use std::path::{Path, PathBuf};

use af_sim::render::Renderer;
use af_sim::{LoadedScenario, World, stats};

fn path(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/scenarios").join(format!("{name}.toml"))
}

/// The scenario with small textures: statistics need geometry, not texel detail.
fn quick(name: &str) -> World {
    let p = path(name);
    let text = std::fs::read_to_string(&p).unwrap().replace("texture_size = 1024", "texture_size = 64");
    let loaded = LoadedScenario::parse(&text, &p).unwrap();
    World::build(&loaded, loaded.scenario.seed).unwrap()
}

/// Every robot shares viewpoints with at least one other, and the sharing graph is connected.
fn assert_mergeable(world: &World) {
    let pairs = stats::shared_viewpoints(world, 0.5);
    let n = world.robots.len();
    let mut linked = vec![vec![false; n]; n];
    for p in &pairs {
        let a = world.robots.iter().position(|r| r.id == p.a).unwrap();
        let b = world.robots.iter().position(|r| r.id == p.b).unwrap();
        if p.shared_viewpoints >= 3.0 {
            linked[a][b] = true;
            linked[b][a] = true;
        }
    }
    let mut seen = vec![false; n];
    let mut stack = vec![0];
    while let Some(i) = stack.pop() {
        if !std::mem::replace(&mut seen[i], true) {
            stack.extend((0..n).filter(|&j| linked[i][j]));
        }
    }
    assert!(seen.iter().all(|&s| s), "{}: shared-viewpoint graph not connected: {pairs:?}", world.scenario.name);
}

#[test]
fn default_scenarios_load_and_match_their_descriptions() {
    for (name, robots, kind) in
        [("demo", 2..=3, "spark"), ("spark", 3..=3, "spark"), ("manipulator", 2..=2, "manipulator")]
    {
        let l = LoadedScenario::load(path(name)).unwrap();
        let s = &l.scenario;
        assert!(robots.contains(&s.robots.len()), "{name}: {} robots", s.robots.len());
        assert!(s.robots.iter().all(|r| r.kind == kind), "{name}: robot types");
        if name == "demo" {
            assert_eq!(s.duration, 20.0);
        } else {
            assert!((30.0..=60.0).contains(&s.duration), "{name}: duration {}", s.duration);
        }
        // Sounds on robots and on people.
        assert!(s.robot_types.values().all(|t| !t.sources.is_empty()));
        assert!(s.people.iter().all(|p| !p.sources.is_empty()) && !s.people.is_empty());
    }
}

#[test]
fn robots_can_merge_their_maps() {
    for name in ["demo", "spark", "manipulator"] {
        assert_mergeable(&quick(name));
    }
}

#[test]
fn manipulator_occludes_more_than_half_of_the_image_at_times() {
    let world = quick("manipulator");
    let r = Renderer::new(&world).downscaled(4);
    let manip1 = world.robots.iter().position(|x| x.id == "manip1").unwrap();
    let max = (80..140).map(|k| r.render_robot(manip1, k, k as f64 * 0.25).dynamic_fraction()).fold(0.0, f64::max);
    assert!(max > 0.5, "largest occlusion {max}");
}

#[test]
fn robots_pass_in_front_of_each_other_while_sounding() {
    // Some frame of every scenario shows another robot that is making noise at that moment.
    for name in ["demo", "spark", "manipulator"] {
        let world = quick(name);
        let s = stats::compute(&world, 1.0, 8);
        let best = s.robots.iter().map(|r| r.noisy_occluder).fold(0.0, f64::max);
        assert!(best > 0.05, "{name}: {:?}", s.robots);
    }
}
