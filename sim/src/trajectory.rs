//! Planar trajectories from waypoints.
//!
//! The path is a centripetal Catmull-Rom spline through the waypoints (it never overshoots into loops or cusps
//! between close points, unlike the uniform variant). Motion along it follows a speed profile that respects a
//! top speed, a tangential acceleration, a lateral acceleration and a yaw rate, so a robot slows down in curves
//! and comes to rest at stops the way a velocity-limited base controller drives it. The heading follows the
//! path tangent (a differential-drive base or a walking person); at a stop it may turn in place to a given yaw
//! and back.

use std::f64::consts::PI;

/// Motion limits of a body.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MotionLimits {
    /// Top speed, m/s.
    pub max_speed: f64,
    /// Tangential acceleration and deceleration, m/s^2.
    pub max_accel: f64,
    /// Centripetal acceleration in curves, m/s^2.
    pub max_lateral_accel: f64,
    /// Yaw rate, rad/s.
    pub max_yaw_rate: f64,
}

/// A waypoint: position, time to stand still there, and optionally the yaw to turn to while standing.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Waypoint {
    pub pos: [f64; 2],
    /// Seconds at rest. A waypoint with a wait or a yaw is a stop; others are passed at speed.
    pub wait: f64,
    /// World yaw in radians to face during the stop (turning there and back to the path heading).
    pub yaw: Option<f64>,
}

/// Where a body is at one instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct State {
    pub x: f64,
    pub y: f64,
    /// World yaw, counter-clockwise from +x, radians (unwrapped: continuous over time).
    pub yaw: f64,
    /// Speed along the path, m/s.
    pub speed: f64,
    /// Path length travelled so far, metres (drives the walking gait).
    pub distance: f64,
}

#[derive(Debug, Clone, Copy)]
struct Sample {
    t: f64,
    state: State,
}

/// A timed trajectory, sampled finely enough (5 mm of path, 20 Hz while turning in place) for linear
/// interpolation between samples to be smooth at camera rates.
#[derive(Debug, Clone)]
pub struct Trajectory {
    samples: Vec<Sample>,
    length: f64,
}

/// Path length between spline samples, metres.
const STEP: f64 = 0.005;

impl Trajectory {
    /// Plans the motion through `waypoints`, starting to move at `start_time`. Errors are reasons in words.
    pub fn plan(waypoints: &[Waypoint], limits: &MotionLimits, start_time: f64) -> Result<Self, String> {
        if waypoints.is_empty() {
            return Err("needs at least one waypoint".into());
        }
        let ok = |v: f64| v.is_finite() && v > 0.0;
        if !(ok(limits.max_speed) && ok(limits.max_accel) && ok(limits.max_lateral_accel) && ok(limits.max_yaw_rate)) {
            return Err("motion limits must be positive".into());
        }
        for (i, w) in waypoints.iter().enumerate() {
            if !(w.pos.iter().all(|v| v.is_finite()) && w.wait.is_finite() && w.wait >= 0.0) {
                return Err(format!("waypoint {i}: non-finite position or negative wait"));
            }
            if i > 0 && dist(w.pos, waypoints[i - 1].pos) < 0.05 {
                return Err(format!("waypoints {} and {i} are closer than 5 cm", i - 1));
            }
        }
        let path = sample_spline(waypoints);
        let length = path.last().map_or(0.0, |p| p.s);
        let mut samples = Vec::with_capacity(path.len() + 64);
        let first_yaw = path.first().map_or(waypoints[0].yaw.unwrap_or(0.0), |p| p.heading);
        let mut t = start_time;
        let rest = |x: f64, y: f64, yaw: f64| State { x, y, yaw, speed: 0.0, distance: 0.0 };
        samples.push(Sample { t, state: rest(waypoints[0].pos[0], waypoints[0].pos[1], first_yaw) });
        if path.is_empty() {
            // A single waypoint: a body standing (and perhaps turning) in one place.
            let w = waypoints[0];
            stop(&mut samples, &mut t, w, first_yaw, limits);
            return Ok(Self { samples, length });
        }
        stop(&mut samples, &mut t, waypoints[0], first_yaw, limits);

        // Speed limits per sample, then forward and backward passes for the acceleration limit.
        let n = path.len();
        let mut vmax: Vec<f64> = path
            .iter()
            .map(|p| {
                let k = p.curvature.abs().max(1e-9);
                limits.max_speed.min((limits.max_lateral_accel / k).sqrt()).min(limits.max_yaw_rate / k)
            })
            .collect();
        for p in path.iter().enumerate().filter(|(_, p)| p.stop) {
            vmax[p.0] = 0.0;
        }
        vmax[0] = 0.0;
        vmax[n - 1] = 0.0;
        let mut v = vmax.clone();
        for i in 1..n {
            let ds = path[i].s - path[i - 1].s;
            v[i] = v[i].min((v[i - 1] * v[i - 1] + 2.0 * limits.max_accel * ds).sqrt());
        }
        for i in (0..n - 1).rev() {
            let ds = path[i + 1].s - path[i].s;
            v[i] = v[i].min((v[i + 1] * v[i + 1] + 2.0 * limits.max_accel * ds).sqrt());
        }
        for i in 1..n {
            let ds = path[i].s - path[i - 1].s;
            let dyaw = (path[i].heading - path[i - 1].heading).abs();
            let vm = 0.5 * (v[i] + v[i - 1]);
            let dt_move = if vm > 1e-9 { ds / vm } else { (2.0 * ds / limits.max_accel).sqrt() };
            t += dt_move.max(dyaw / limits.max_yaw_rate);
            let p = &path[i];
            samples.push(Sample {
                t,
                state: State { x: p.pos[0], y: p.pos[1], yaw: p.heading, speed: v[i], distance: p.s },
            });
            if let Some(w) = p.waypoint
                && p.stop
            {
                stop(&mut samples, &mut t, waypoints[w], p.heading, limits);
            }
        }
        Ok(Self { samples, length })
    }

    /// The state at time `t`: at rest at the first waypoint before the start, at the last one after the end.
    pub fn state(&self, t: f64) -> State {
        let s = &self.samples;
        if t <= s[0].t {
            return State { speed: 0.0, ..s[0].state };
        }
        let last = s[s.len() - 1];
        if t >= last.t {
            return State { speed: 0.0, ..last.state };
        }
        let i = s.partition_point(|p| p.t <= t);
        let (a, b) = (s[i - 1], s[i]);
        let u = if b.t > a.t { (t - a.t) / (b.t - a.t) } else { 1.0 };
        let lerp = |p: f64, q: f64| p + (q - p) * u;
        State {
            x: lerp(a.state.x, b.state.x),
            y: lerp(a.state.y, b.state.y),
            yaw: lerp(a.state.yaw, b.state.yaw),
            speed: lerp(a.state.speed, b.state.speed),
            distance: lerp(a.state.distance, b.state.distance),
        }
    }

    /// Time at which the body reaches its last waypoint (and any final wait is over).
    pub fn end_time(&self) -> f64 {
        self.samples[self.samples.len() - 1].t
    }

    pub fn start_time(&self) -> f64 {
        self.samples[0].t
    }

    /// Path length, metres.
    pub fn length(&self) -> f64 {
        self.length
    }

    /// Highest speed reached, m/s.
    pub fn peak_speed(&self) -> f64 {
        self.samples.iter().map(|s| s.state.speed).fold(0.0, f64::max)
    }
}

/// Appends the rest at a stop: turn to the waypoint's yaw (if any) with a smooth rate profile, stand, turn
/// back to the departure heading. The wait is a minimum; turns that need longer extend it.
fn stop(samples: &mut Vec<Sample>, t: &mut f64, w: Waypoint, heading: f64, limits: &MotionLimits) {
    let (x, y) = (w.pos[0], w.pos[1]);
    let distance = samples.last().map_or(0.0, |s| s.state.distance);
    let start = *t;
    if let Some(target) = w.yaw {
        let delta = wrap_angle(target - heading);
        // A raised-cosine yaw profile peaks at pi/2 times its mean rate.
        let dur = PI * delta.abs() / (2.0 * limits.max_yaw_rate) + 0.1;
        let turn = |samples: &mut Vec<Sample>, t0: f64, from: f64, by: f64| {
            let steps = (dur * 20.0).ceil().max(2.0) as usize;
            for k in 1..=steps {
                let u = k as f64 / steps as f64;
                let yaw = from + by * 0.5 * (1.0 - (PI * u).cos());
                samples.push(Sample { t: t0 + dur * u, state: State { x, y, yaw, speed: 0.0, distance } });
            }
        };
        turn(samples, start, heading, delta);
        let hold = (w.wait - 2.0 * dur).max(0.0);
        let back = start + dur + hold;
        samples.push(Sample { t: back, state: State { x, y, yaw: heading + delta, speed: 0.0, distance } });
        turn(samples, back, heading + delta, -delta);
        *t = back + dur;
    } else if w.wait > 0.0 {
        *t += w.wait;
        samples.push(Sample { t: *t, state: State { x, y, yaw: heading, speed: 0.0, distance } });
    }
}

/// Wraps an angle to (-pi, pi].
pub fn wrap_angle(a: f64) -> f64 {
    let mut r = a.rem_euclid(2.0 * PI);
    if r > PI {
        r -= 2.0 * PI;
    }
    r
}

fn dist(a: [f64; 2], b: [f64; 2]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt()
}

struct PathSample {
    pos: [f64; 2],
    s: f64,
    heading: f64,
    curvature: f64,
    /// Index of the waypoint this sample sits on, if any.
    waypoint: Option<usize>,
    stop: bool,
}

/// Samples the centripetal Catmull-Rom spline through the waypoints every ~5 mm of path, with unwrapped
/// headings and curvature. Empty for a single waypoint.
fn sample_spline(w: &[Waypoint]) -> Vec<PathSample> {
    let n = w.len();
    if n < 2 {
        return Vec::new();
    }
    let p = |i: isize| -> [f64; 2] {
        // Phantom end points continue the first and last segments straight.
        if i < 0 {
            [2.0 * w[0].pos[0] - w[1].pos[0], 2.0 * w[0].pos[1] - w[1].pos[1]]
        } else if i as usize >= n {
            [2.0 * w[n - 1].pos[0] - w[n - 2].pos[0], 2.0 * w[n - 1].pos[1] - w[n - 2].pos[1]]
        } else {
            w[i as usize].pos
        }
    };
    let mut pts: Vec<([f64; 2], Option<usize>)> = vec![(w[0].pos, Some(0))];
    for i in 0..n - 1 {
        let (p0, p1, p2, p3) = (p(i as isize - 1), p(i as isize), p(i as isize + 1), p(i as isize + 2));
        let k = ((dist(p1, p2) / STEP).ceil() as usize * 2).max(8);
        for j in 1..=k {
            let u = j as f64 / k as f64;
            let q = if j == k { p2 } else { centripetal(p0, p1, p2, p3, u) };
            pts.push((q, (j == k).then_some(i + 1)));
        }
    }
    // Resample at ~STEP spacing, always keeping the waypoints themselves.
    let mut kept: Vec<([f64; 2], Option<usize>)> = vec![pts[0]];
    let mut since = 0.0;
    for k in 1..pts.len() {
        since += dist(pts[k].0, pts[k - 1].0);
        if since >= STEP || pts[k].1.is_some() {
            kept.push(pts[k]);
            since = 0.0;
        }
    }
    let m = kept.len();
    let mut out: Vec<PathSample> = Vec::with_capacity(m);
    let mut s = 0.0;
    let mut prev_heading: Option<f64> = None;
    for k in 0..m {
        if k > 0 {
            s += dist(kept[k].0, kept[k - 1].0);
        }
        let a = kept[k.saturating_sub(1)].0;
        let b = kept[(k + 1).min(m - 1)].0;
        let raw = (b[1] - a[1]).atan2(b[0] - a[0]);
        let heading = match prev_heading {
            Some(h) => h + wrap_angle(raw - h),
            None => raw,
        };
        prev_heading = Some(heading);
        let stop = kept[k].1.is_some_and(|i| w[i].wait > 0.0 || w[i].yaw.is_some());
        out.push(PathSample { pos: kept[k].0, s, heading, curvature: 0.0, waypoint: kept[k].1, stop });
    }
    for k in 0..m {
        let (a, b) = (k.saturating_sub(1), (k + 1).min(m - 1));
        let ds = out[b].s - out[a].s;
        out[k].curvature = if ds > 1e-12 { (out[b].heading - out[a].heading) / ds } else { 0.0 };
    }
    out
}

/// Point at `u` in [0, 1] of the centripetal (alpha = 1/2) Catmull-Rom segment from p1 to p2.
fn centripetal(p0: [f64; 2], p1: [f64; 2], p2: [f64; 2], p3: [f64; 2], u: f64) -> [f64; 2] {
    let knot = |a: [f64; 2], b: [f64; 2]| dist(a, b).sqrt().max(1e-6);
    let t0 = 0.0;
    let t1 = t0 + knot(p0, p1);
    let t2 = t1 + knot(p1, p2);
    let t3 = t2 + knot(p2, p3);
    let t = t1 + (t2 - t1) * u;
    let mixp = |a: [f64; 2], b: [f64; 2], ta: f64, tb: f64| -> [f64; 2] {
        let wa = (tb - t) / (tb - ta);
        let wb = (t - ta) / (tb - ta);
        [wa * a[0] + wb * b[0], wa * a[1] + wb * b[1]]
    };
    let a1 = mixp(p0, p1, t0, t1);
    let a2 = mixp(p1, p2, t1, t2);
    let a3 = mixp(p2, p3, t2, t3);
    let b1 = mixp(a1, a2, t0, t2);
    let b2 = mixp(a2, a3, t1, t3);
    mixp(b1, b2, t1, t2)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn limits() -> MotionLimits {
        MotionLimits { max_speed: 0.6, max_accel: 0.5, max_lateral_accel: 0.4, max_yaw_rate: 1.5 }
    }

    fn wp(x: f64, y: f64) -> Waypoint {
        Waypoint { pos: [x, y], wait: 0.0, yaw: None }
    }

    #[test]
    fn straight_line_follows_trapezoid() {
        let tr = Trajectory::plan(&[wp(0.0, 0.0), wp(4.0, 0.0)], &limits(), 1.0).unwrap();
        // Accelerate 0.72 s over 0.36 m, cruise 3.28 m at 0.6 m/s, decelerate 0.72 s.
        let expect = 1.0 + 0.6 / 0.5 * 2.0 + (4.0 - 0.36 * 2.0) / 0.6;
        assert!((tr.end_time() - expect).abs() < 0.02, "{} vs {expect}", tr.end_time());
        assert!((tr.length() - 4.0).abs() < 1e-9);
        let mid = tr.state(1.0 + expect / 2.0);
        assert!((mid.speed - 0.6).abs() < 1e-6 && mid.yaw.abs() < 1e-9);
        assert_eq!(tr.state(0.0).x, 0.0);
        assert_eq!(tr.state(100.0).x, 4.0);
    }

    #[test]
    fn limits_hold_along_a_curvy_path() {
        let w = [wp(0.0, 0.0), wp(2.0, 0.5), wp(2.5, 2.0), wp(1.0, 2.5), wp(0.5, 1.0)];
        let l = limits();
        let tr = Trajectory::plan(&w, &l, 0.0).unwrap();
        let dt = 0.01;
        let mut prev = tr.state(0.0);
        let mut t = dt;
        while t < tr.end_time() {
            let s = tr.state(t);
            let v = ((s.x - prev.x).powi(2) + (s.y - prev.y).powi(2)).sqrt() / dt;
            assert!(v <= l.max_speed * 1.02 + 1e-3, "speed {v} at {t}");
            let w = (s.yaw - prev.yaw).abs() / dt;
            assert!(w <= l.max_yaw_rate * 1.05 + 1e-3, "yaw rate {w} at {t}");
            prev = s;
            t += dt;
        }
        // It passes through every waypoint.
        for p in &w {
            let mut best = f64::MAX;
            let mut t = 0.0;
            while t < tr.end_time() {
                let s = tr.state(t);
                best = best.min(dist([s.x, s.y], p.pos));
                t += 0.005;
            }
            assert!(best < 0.01, "missed waypoint {p:?} by {best}");
        }
    }

    #[test]
    fn stop_with_yaw_turns_and_returns() {
        // Turning there and back takes about 3.5 s at 1.5 rad/s; a 5 s wait leaves time to stand facing +y.
        let w = [wp(0.0, 0.0), Waypoint { pos: [2.0, 0.0], wait: 5.0, yaw: Some(PI / 2.0) }, wp(4.0, 0.0)];
        let tr = Trajectory::plan(&w, &limits(), 0.0).unwrap();
        let mut seen_turn = false;
        let mut t = 0.0;
        while t < tr.end_time() {
            let s = tr.state(t);
            if (s.x - 2.0).abs() < 1e-6 && (s.yaw - PI / 2.0).abs() < 1e-6 {
                seen_turn = true;
                assert_eq!(s.speed, 0.0);
            }
            t += 0.05;
        }
        assert!(seen_turn);
        assert!(tr.state(tr.end_time()).yaw.abs() < 1e-6);
    }

    #[test]
    fn rejects_duplicate_waypoints() {
        assert!(Trajectory::plan(&[wp(0.0, 0.0), wp(0.0, 0.01)], &limits(), 0.0).is_err());
    }
}
