//! What flows back to the agents: a robot's correction (`T_world_odom` per epoch) reaches that robot
//! and no other, also when it was published before the robot connected; the fleet state carries every
//! announced robot's latest pose, placed in the world through its correction, its footprint and its
//! liveliness; the server's live view follows poses (latest wins) and presence.

use std::time::Duration;

use af_agent::link::synthetic::World;
use af_agent::link::{AgentConfig, Link};
use af_common::protocol::{Correction, EpochCorrection};
use af_server::ingest::Server;
use af_tests::fleet_link::{FleetPki, TempDir, free_port, poll};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

const FLEET: &str = "back";

fn agent(dir: &TempDir, pki: &FleetPki, port: u16, robot: &str, world: &World) -> Link {
    let c: AgentConfig = pki.agent_config(robot, port, &dir.join(&format!("outbox-{robot}.sqlite")));
    Link::start(c, world.robot(robot, 100).hello()).unwrap()
}

#[test]
fn corrections_and_fleet_state_reach_the_agents() {
    let dir = TempDir::new("corrections");
    let port = free_port();
    let pki = FleetPki::make(dir.path(), FLEET, &["echo", "foxtrot"]);
    let mut sc = pki.server_config(port, &dir.join("store.sqlite"));
    sc.ingest.republish_interval_ms = 300;
    let server = Server::start(&sc).unwrap();
    let world = World::new(5);

    let a = agent(&dir, &pki, port, "echo", &world);
    assert!(poll(Duration::from_secs(10), || a.status().connected.then_some(())).is_some());
    let mut ra = world.robot("echo", 100);
    // Poses: the newest frame wins even when an older one arrives later.
    a.send_pose(0, 30, &ra.pose(30)).unwrap();
    a.send_pose(0, 10, &ra.pose(10)).unwrap();
    let view = poll(Duration::from_secs(10), || {
        let v = server.fleet_view();
        let r = v.robots.get("echo")?;
        (r.connected && r.hello.is_some() && r.pose.as_ref().is_some_and(|p| p.1 == 30)).then_some(v)
    });
    assert!(
        view.is_some(),
        "the server did not see echo's hello, pose and liveliness: {:?}",
        server.fleet_view().robots.get("echo")
    );

    // A correction for echo, and one for foxtrot before foxtrot is even up.
    let t_world_odom = Isometry3::from_parts(
        Translation3::new(1.0, -2.0, 0.5),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 0.7),
    );
    let c_echo = Correction { graph_version: 4, epochs: vec![EpochCorrection { epoch: 0, t_world_odom }] };
    server.set_correction("echo", c_echo.clone()).unwrap();
    let c_fox = Correction {
        graph_version: 4,
        epochs: vec![EpochCorrection { epoch: 2, t_world_odom: Isometry3::identity() }],
    };
    server.set_correction("foxtrot", c_fox.clone()).unwrap();
    // An older graph version never replaces a newer one.
    server.set_correction("echo", Correction { graph_version: 3, epochs: vec![] }).unwrap();

    let got = poll(Duration::from_secs(10), || a.correction().filter(|c| *c == c_echo));
    assert!(got.is_some(), "echo did not get its correction: {:?}", a.correction());

    let b = agent(&dir, &pki, port, "foxtrot", &world);
    let got = poll(Duration::from_secs(10), || b.correction());
    assert_eq!(got, Some(c_fox), "foxtrot gets its correction from the republication");
    assert_eq!(a.correction(), Some(c_echo.clone()), "and echo never gets foxtrot's");

    // The fleet state: echo placed in the world, foxtrot (no pose yet) absent until it sends one.
    let mut rb = world.robot("foxtrot", 100);
    let mut frame = 5;
    let state = poll(Duration::from_secs(10), || {
        // A pose stream: best-effort, so keep sending as a camera would.
        frame += 1;
        b.send_pose(0, frame, &rb.pose(frame)).unwrap();
        let s = b.fleet_state()?;
        (s.robots.len() == 2).then_some(s)
    })
    .unwrap_or_else(|| panic!("no fleet state with both robots: {:?}", b.fleet_state()));
    assert_eq!(state.graph_version, 4);
    let echo = &state.robots[0];
    assert_eq!(echo.robot, "echo");
    assert!(echo.connected);
    assert_eq!(echo.footprint, ra.hello().footprint);
    let expect = t_world_odom * ra.pose(30).t_odom_cam * ra.hello().t_base_cam.inverse();
    let got = echo.t_world_base.expect("echo is in the world");
    assert!((got.translation.vector - expect.translation.vector).norm() < 1e-9);
    assert!(got.rotation.angle_to(&expect.rotation) < 1e-9);
    // foxtrot's current epoch (0) is not the corrected one (2): not in the world yet.
    let fox = &state.robots[1];
    assert_eq!((fox.robot.as_str(), fox.epoch, fox.t_world_base), ("foxtrot", 0, None));
    assert!(poll(Duration::from_secs(5), || a.fleet_state().filter(|s| s.robots.len() == 2)).is_some());

    // Presence follows the sessions.
    b.close();
    let gone = poll(Duration::from_secs(10), || (!server.fleet_view().robots.get("foxtrot")?.connected).then_some(()));
    assert!(gone.is_some(), "foxtrot still connected after closing its link");
    a.close();
    server.shutdown().unwrap();
}
