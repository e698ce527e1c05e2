//! Rendered depth and colour are geometrically consistent with the ground-truth poses: static surface points
//! of frame t, back-projected with their depth and moved with the poses, land where frame t+1 sees the same
//! surface at the predicted depth and colour. Moving bodies are left out through the ground-truth mask.

use std::path::Path;

use af_sim::render::{Frame, Renderer};
use af_sim::{LoadedScenario, World};
use nalgebra::{Isometry3, Point3, Translation3};

fn small() -> LoadedScenario {
    LoadedScenario::load(Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/small.toml")).unwrap()
}

struct Consistency {
    compared: usize,
    consistent: f64,
    median_depth_error: f64,
    median_photo_error: f64,
}

fn bilinear_depth(f: &Frame, u: f64, v: f64, scale: f64) -> Option<f64> {
    let (x0, y0) = (u.floor() as isize, v.floor() as isize);
    if x0 < 0 || y0 < 0 || x0 as usize + 1 >= f.width || y0 as usize + 1 >= f.height {
        return None;
    }
    let (fx, fy) = (u - x0 as f64, v - y0 as f64);
    let mut vals = [0.0; 4];
    for (k, (dx, dy)) in [(0, 0), (1, 0), (0, 1), (1, 1)].iter().enumerate() {
        let i = (y0 as usize + dy) * f.width + x0 as usize + dx;
        if f.depth[i] == 0 || f.mask[i] != 0 {
            return None;
        }
        vals[k] = f.depth[i] as f64 / scale;
    }
    let (lo, hi) = vals.iter().fold((f64::MAX, f64::MIN), |(a, b), &v| (a.min(v), b.max(v)));
    // Straddling a depth edge: no sensible interpolation.
    if hi - lo > 0.05 {
        return None;
    }
    Some((vals[0] * (1.0 - fx) + vals[1] * fx) * (1.0 - fy) + (vals[2] * (1.0 - fx) + vals[3] * fx) * fy)
}

fn bilinear_grey(f: &Frame, u: f64, v: f64) -> f64 {
    let (x0, y0) = (u.floor() as usize, v.floor() as usize);
    let (fx, fy) = (u - x0 as f64, v - y0 as f64);
    let g = |x: usize, y: usize| {
        let i = 3 * (y * f.width + x);
        (f.rgb[i] as f64 + f.rgb[i + 1] as f64 + f.rgb[i + 2] as f64) / 3.0
    };
    (g(x0, y0) * (1.0 - fx) + g(x0 + 1, y0) * fx) * (1.0 - fy)
        + (g(x0, y0 + 1) * (1.0 - fx) + g(x0 + 1, y0 + 1) * fx) * fy
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn check(world: &World, f0: &Frame, f1: &Frame, t_w_c0: &Isometry3<f64>, t_w_c1: &Isometry3<f64>) -> Consistency {
    let cam = world.device.camera;
    let scale = world.device.depth.scale;
    let t_c1_c0 = t_w_c1.inverse() * t_w_c0;
    let (mut depth_err, mut photo_err) = (Vec::new(), Vec::new());
    let mut consistent = 0usize;
    for v in (0..f0.height).step_by(2) {
        for u in (0..f0.width).step_by(2) {
            let i = v * f0.width + u;
            if f0.mask[i] != 0 || f0.depth[i] == 0 {
                continue;
            }
            let z = f0.depth[i] as f64 / scale;
            let p = Point3::new((u as f64 - cam.cx) / cam.fx * z, (v as f64 - cam.cy) / cam.fy * z, z);
            let q = t_c1_c0 * p;
            if q.z < 0.1 {
                continue;
            }
            let (u1, v1) = (cam.fx * q.x / q.z + cam.cx, cam.fy * q.y / q.z + cam.cy);
            let Some(z1) = bilinear_depth(f1, u1, v1, scale) else { continue };
            let r = q.z - z1;
            // Noise of two measurements at up to 4 sigma, plus a little for interpolation on slopes.
            let sigma = (1.5 + 2.5 * (z - 0.5).powi(2)) * 1e-3;
            if r.abs() < 4.0 * sigma * 2f64.sqrt() + 0.005 {
                consistent += 1;
            }
            depth_err.push(r);
            let i0 = 3 * i;
            let g0 = (f0.rgb[i0] as f64 + f0.rgb[i0 + 1] as f64 + f0.rgb[i0 + 2] as f64) / 3.0;
            photo_err.push((g0 - bilinear_grey(f1, u1, v1)).abs());
        }
    }
    let n = depth_err.len();
    Consistency {
        compared: n,
        consistent: consistent as f64 / n.max(1) as f64,
        median_depth_error: median(depth_err),
        median_photo_error: median(photo_err),
    }
}

#[test]
fn consecutive_frames_agree_on_static_surfaces() {
    let loaded = small();
    let world = World::build(&loaded, 7).unwrap();
    let renderer = Renderer::new(&world);
    // Robot a drives and turns while the person walks through its view.
    let (t0, t1) = (1.2, 1.2 + 1.0 / 30.0);
    let f0 = renderer.render_robot(0, 36, t0);
    let f1 = renderer.render_robot(0, 37, t1);
    assert!(f0.dynamic_fraction() > 0.01, "the person should be in view: {}", f0.dynamic_fraction());
    let (p0, p1) = (world.t_world_cam(0, t0), world.t_world_cam(0, t1));
    // The robot really moved between the frames.
    assert!((p1.translation.vector - p0.translation.vector).norm() > 0.01);

    let good = check(&world, &f0, &f1, &p0, &p1);
    eprintln!(
        "true poses: {} points, {:.4} consistent, median depth residual {:.5} m, median photometric error {:.2}",
        good.compared, good.consistent, good.median_depth_error, good.median_photo_error
    );
    let pixels = f0.width * f0.height / 4;
    assert!(good.compared > pixels / 2, "only {} of {pixels} points compared", good.compared);
    assert!(good.consistent > 0.95, "consistent fraction {}", good.consistent);
    assert!(good.median_depth_error.abs() < 0.002, "median depth residual {} m", good.median_depth_error);
    assert!(good.median_photo_error < 5.0, "median photometric error {}", good.median_photo_error);

    // The same check with a pose off by 2 cm sideways and 1 degree must fail visibly.
    let off = p1
        * Translation3::new(0.02, 0.0, 0.0)
        * nalgebra::UnitQuaternion::from_euler_angles(0.0, 1f64.to_radians(), 0.0);
    let bad = check(&world, &f0, &f1, &p0, &off);
    eprintln!(
        "perturbed pose: {:.4} consistent, median photometric error {:.2}",
        bad.consistent, bad.median_photo_error
    );
    assert!(
        bad.median_photo_error > 2.0 * good.median_photo_error,
        "{} vs {}",
        bad.median_photo_error,
        good.median_photo_error
    );
    assert!(bad.consistent < good.consistent - 0.1, "{} vs {}", bad.consistent, good.consistent);
}

#[test]
fn depth_noise_grows_with_range_and_is_quantised() {
    let loaded = small();
    let world = World::build(&loaded, 7).unwrap();
    let f = Renderer::new(&world).render_robot(1, 0, 0.0);
    let scale = world.device.depth.scale;
    // Residuals against the noise-free depth, binned by range.
    let (mut near, mut far) = (Vec::new(), Vec::new());
    let mut invalid = 0;
    for (i, &d) in f.depth.iter().enumerate() {
        let z = f.depth_clean[i] as f64;
        if d == 0 {
            invalid += 1;
            continue;
        }
        assert!(z >= world.device.depth.min && z <= world.device.depth.max, "depth outside the valid range");
        let r = d as f64 / scale - z;
        if z < 1.5 {
            near.push(r.abs());
        } else if z > 3.0 {
            far.push(r.abs());
        }
    }
    assert!(!near.is_empty() && !far.is_empty());
    let (mn, mf) = (median(near), median(far));
    // Median |N(0, s)| = 0.674 s: s(1 m) ~ 2.1 mm, s(3.5 m) ~ 24 mm.
    assert!(mn > 0.0005 && mn < 0.003, "near median error {mn}");
    assert!(mf > 3.0 * mn, "far {mf} vs near {mn}");
    // Some pixels lack depth (edges, grazing floor), but not most.
    let frac = invalid as f64 / f.depth.len() as f64;
    assert!(frac > 0.001 && frac < 0.3, "invalid fraction {frac}");
}

#[test]
fn frames_do_not_depend_on_the_thread_count() {
    let loaded = small();
    let world = World::build(&loaded, 7).unwrap();
    let a = Renderer::new(&world).with_threads(1).render_robot(0, 5, 0.7);
    let b = Renderer::new(&world).with_threads(3).render_robot(0, 5, 0.7);
    assert_eq!(a.rgb, b.rgb);
    assert_eq!(a.depth, b.depth);
    assert_eq!(a.mask, b.mask);
}
