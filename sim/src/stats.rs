//! Scenario statistics for `af-sim check`: path lengths and speeds, how much of each robot's image moving bodies
//! cover, how often a sounding body is in view, how close robots come, and how much of their paths they share
//! (places one robot sees from where another also looked the same way, which lets a server merge their maps).

use std::fmt;

use crate::audio::signals::gate;
use crate::geometry::Owner;
use crate::render::Renderer;
use crate::scenario::SourceKind;
use crate::trajectory::wrap_angle;
use crate::world::World;

#[derive(Debug, Clone)]
pub struct RobotStats {
    pub id: String,
    pub path_length: f64,
    pub end_time: f64,
    pub peak_speed: f64,
    /// Mean and largest image fraction covered by moving bodies, and the share of sampled frames above half.
    pub mean_dynamic: f64,
    pub max_dynamic: f64,
    pub over_half: f64,
    /// Share of sampled frames where a moving body covers at least 5 % of the image while one of its sources is on.
    pub noisy_occluder: f64,
}

#[derive(Debug, Clone)]
pub struct PairStats {
    pub a: String,
    pub b: String,
    pub min_distance: f64,
    /// Seconds of `a`'s path from where `b`, at some other time, looked within 0.75 m and 35 degrees.
    pub shared_viewpoints: f64,
}

#[derive(Debug, Clone)]
pub struct Stats {
    pub robots: Vec<RobotStats>,
    pub pairs: Vec<PairStats>,
}

/// Samples the scenario every `step` seconds, rendering masks at 1/`downscale` resolution.
pub fn compute(world: &World, step: f64, downscale: u32) -> Stats {
    let sc = &world.scenario;
    let times: Vec<f64> = (0..).map(|k| k as f64 * step).take_while(|&t| t < sc.duration).collect();
    let renderer = Renderer::new(world).downscaled(downscale);
    let sounding = |host: Owner, t: f64| {
        world
            .sources
            .iter()
            .any(|s| s.host == host && s.config.kind != SourceKind::Wav && gate(&s.config.intervals, t) > 0.5)
    };
    let mut robots = Vec::new();
    for (r, robot) in world.robots.iter().enumerate() {
        let (mut sum, mut max, mut half, mut noisy) = (0.0, 0.0f64, 0usize, 0usize);
        for (k, &t) in times.iter().enumerate() {
            let f = renderer.render_robot(r, k as u64, t);
            let frac = f.dynamic_fraction();
            sum += frac;
            max = max.max(frac);
            half += usize::from(frac > 0.5);
            // The occluder is taken to be a body whose base projects near the image while one of its sources is on.
            if frac >= 0.05 {
                let hosts = (0..world.robots.len())
                    .filter(|&o| o != r)
                    .map(Owner::Robot)
                    .chain((0..world.people.len()).map(Owner::Person));
                let t_cam_world = world.t_world_cam(r, t).inverse();
                let cam = renderer.intrinsics();
                let visible_and_sounding = hosts.into_iter().any(|h| {
                    let p = match h {
                        Owner::Robot(o) => world.t_world_base(o, t).translation.vector,
                        Owner::Person(o) => world.t_world_person(o, t).translation.vector,
                        Owner::Static => unreachable!(),
                    };
                    let c = t_cam_world * nalgebra::Point3::new(p.x, p.y, 0.4);
                    let u = cam.fx * c.x / c.z + cam.cx;
                    c.z > 0.1 && u > -0.25 * cam.width as f64 && u < 1.25 * cam.width as f64 && sounding(h, t)
                });
                noisy += usize::from(visible_and_sounding);
            }
        }
        let n = times.len().max(1) as f64;
        robots.push(RobotStats {
            id: robot.id.clone(),
            path_length: robot.trajectory.length(),
            end_time: robot.trajectory.end_time(),
            peak_speed: robot.trajectory.peak_speed(),
            mean_dynamic: sum / n,
            max_dynamic: max,
            over_half: half as f64 / n,
            noisy_occluder: noisy as f64 / n,
        });
    }
    Stats { robots, pairs: shared_viewpoints(world, step) }
}

/// Every body's position (m) and heading (degrees) every `dt` seconds, one line per time.
pub fn timeline(world: &World, dt: f64) -> String {
    let mut out = String::from("t_s");
    let bodies: Vec<(&str, &crate::trajectory::Trajectory)> = world
        .robots
        .iter()
        .map(|r| (r.id.as_str(), &r.trajectory))
        .chain(world.people.iter().map(|p| (p.name.as_str(), &p.trajectory)))
        .collect();
    for (name, _) in &bodies {
        out.push_str(&format!("  {name:>18}"));
    }
    out.push('\n');
    let mut t = 0.0;
    while t <= world.scenario.duration + 1e-9 {
        out.push_str(&format!("{t:5.1}"));
        for (_, tr) in &bodies {
            let s = tr.state(t);
            out.push_str(&format!("  {:5.2} {:5.2} {:>5.0}deg", s.x, s.y, wrap_angle(s.yaw).to_degrees()));
        }
        out.push('\n');
        t += dt;
    }
    out
}

/// For every ordered pair of robots: their closest approach and how many seconds of the first one's path
/// (sampled every `step` s) the second one also passes within 0.75 m and 35 degrees of heading, at any time.
pub fn shared_viewpoints(world: &World, step: f64) -> Vec<PairStats> {
    let times: Vec<f64> = (0..).map(|k| k as f64 * step).take_while(|&t| t < world.scenario.duration).collect();
    let mut pairs = Vec::new();
    let poses: Vec<Vec<(f64, f64, f64)>> = (0..world.robots.len())
        .map(|r| {
            times
                .iter()
                .map(|&t| {
                    let s = world.robots[r].trajectory.state(t);
                    (s.x, s.y, s.yaw)
                })
                .collect()
        })
        .collect();
    for a in 0..world.robots.len() {
        for b in 0..world.robots.len() {
            if a == b {
                continue;
            }
            let min_distance = if a < b {
                poses[a]
                    .iter()
                    .zip(&poses[b])
                    .map(|(p, q)| ((p.0 - q.0).powi(2) + (p.1 - q.1).powi(2)).sqrt())
                    .fold(f64::INFINITY, f64::min)
            } else {
                f64::NAN
            };
            let shared = poses[a]
                .iter()
                .filter(|p| {
                    poses[b].iter().any(|q| {
                        ((p.0 - q.0).powi(2) + (p.1 - q.1).powi(2)).sqrt() < 0.75
                            && wrap_angle(p.2 - q.2).abs() < 35f64.to_radians()
                    })
                })
                .count() as f64
                * step;
            pairs.push(PairStats {
                a: world.robots[a].id.clone(),
                b: world.robots[b].id.clone(),
                min_distance,
                shared_viewpoints: shared,
            });
        }
    }
    pairs
}

impl fmt::Display for Stats {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(f, "robot        path_m  end_s  peak_m/s  dyn_mean  dyn_max  frames>50%  noisy_occluder")?;
        for r in &self.robots {
            writeln!(
                f,
                "{:<12} {:>6.1} {:>6.1} {:>9.2} {:>9.3} {:>8.3} {:>11.3} {:>15.3}",
                r.id,
                r.path_length,
                r.end_time,
                r.peak_speed,
                r.mean_dynamic,
                r.max_dynamic,
                r.over_half,
                r.noisy_occluder
            )?;
        }
        writeln!(f, "pair                     min_dist_m  shared_viewpoints_s")?;
        for p in &self.pairs {
            let d = if p.min_distance.is_nan() { "-".to_string() } else { format!("{:.2}", p.min_distance) };
            writeln!(f, "{:<24} {:>10} {:>20.1}", format!("{} -> {}", p.a, p.b), d, p.shared_viewpoints)?;
        }
        Ok(())
    }
}
