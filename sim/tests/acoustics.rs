//! Room acoustics against geometry and theory: direct-path arrival times at every microphone of the Azure
//! Kinect array, for static and moving sources and arrays, and the reverberation time of generated responses.

use std::path::Path;

use af_common::config::{DeviceConfig, load};
use af_sim::audio::acoustics::{self, PairGeometry, Room};
use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};

const FS: f64 = 16000.0;
const C: f64 = 343.0;

fn array() -> Vec<Point3<f64>> {
    let d: DeviceConfig = load(Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/azure_kinect.toml")).unwrap();
    d.microphones.positions_in_channel_order().into_iter().map(Point3::from).collect()
}

/// A source on a straight line and an array moving and turning at constant rates.
struct Moving {
    src0: Point3<f64>,
    src_vel: Vector3<f64>,
    arr0: Point3<f64>,
    arr_vel: Vector3<f64>,
    yaw_rate: f64,
    mics: Vec<Point3<f64>>,
}

impl Moving {
    fn t_world_mic(&self, t: f64) -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::from(self.arr0.coords + self.arr_vel * t),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 0.3 + self.yaw_rate * t),
        )
    }
}

impl PairGeometry for Moving {
    fn source(&self, t: f64) -> Point3<f64> {
        self.src0 + self.src_vel * t
    }
    fn mics(&self, t: f64) -> Vec<Point3<f64>> {
        let p = self.t_world_mic(t);
        self.mics.iter().map(|m| p * m).collect()
    }
}

/// Arrival time in samples of a sound emitted at sample `n` at microphone `m`: solves t_a = t_e + |s(t_e) -
/// m(t_a)| / c by fixed-point iteration.
fn arrival(g: &Moving, n: usize, m: usize) -> f64 {
    let te = n as f64 / FS;
    let mut ta = te;
    for _ in 0..10 {
        ta = te + (g.source(te) - g.mics(ta)[m]).norm() / C;
    }
    ta * FS
}

/// Sub-sample position of the largest peak of |x| in [lo, hi): band-limited (sinc) interpolation of the
/// samples around the largest one, searched on a 1/200-sample grid. Parabolic interpolation would be biased
/// by up to a tenth of a sample on sinc-shaped pulses.
fn peak(x: &[f32], lo: usize, hi: usize) -> f64 {
    let k = (lo..hi).max_by(|&a, &b| x[a].abs().total_cmp(&x[b].abs())).unwrap();
    let at = |t: f64| -> f64 {
        (k.saturating_sub(48)..(k + 48).min(x.len()))
            .map(|j| {
                let d = t - j as f64;
                let s =
                    if d.abs() < 1e-12 { 1.0 } else { (std::f64::consts::PI * d).sin() / (std::f64::consts::PI * d) };
                x[j] as f64 * s
            })
            .sum()
    };
    (-200..=200).map(|i| k as f64 + i as f64 / 200.0).max_by(|&a, &b| at(a).abs().total_cmp(&at(b).abs())).unwrap()
}

fn room() -> Room {
    Room::new([6.0, 5.0, 3.0], 0.5, C, FS, 0.06)
}

fn run(room: &Room, g: &Moving, signal: &[f64]) -> Vec<Vec<f32>> {
    let rel: Vec<Vector3<f64>> = g.mics.iter().map(|p| p.coords).collect();
    let tail = room.tail(&rel, 1, 0);
    acoustics::propagate(room, 256, signal, g, &tail)
}

#[test]
fn direct_path_delay_matches_geometry_for_a_static_pair() {
    let room = room();
    let g = Moving {
        src0: Point3::new(4.1, 3.3, 1.6),
        src_vel: Vector3::zeros(),
        arr0: Point3::new(1.6, 1.4, 1.1),
        arr_vel: Vector3::zeros(),
        yaw_rate: 0.0,
        mics: array(),
    };
    let n0 = 4000;
    let mut x = vec![0.0; 12000];
    x[n0] = 1.0;
    let y = run(&room, &g, &x);
    let mut arrivals = Vec::new();
    for (m, ch) in y.iter().enumerate() {
        let expect = arrival(&g, n0, m);
        // Nothing arrives before the direct path, and the first reflection comes more than 2 ms after it here,
        // so the largest value up to half a millisecond after the expected arrival is the direct path's.
        let got = peak(ch, n0, expect as usize + 8);
        assert!((got - expect).abs() < 0.05, "mic {m}: peak at {got}, geometry says {expect}");
        arrivals.push((got, expect));
    }
    // Time differences between microphones (what SSL uses) agree more tightly still.
    for (a, b) in arrivals.iter().zip(arrivals.iter().skip(1)) {
        assert!(((a.0 - b.0) - (a.1 - b.1)).abs() < 0.05, "{a:?} {b:?}");
    }
    // Amplitude: unit gain at 1 m, so the direct peak is about 1/r.
    let r = (g.src0 - g.mics(0.0)[0]).norm();
    let amp = y[0][(arrivals[0].0.round()) as usize].abs() as f64;
    assert!((amp * r - 1.0).abs() < 0.25, "direct amplitude {amp} at {r} m");
}

#[test]
fn direct_path_delay_follows_moving_sources_and_arrays() {
    let room = room();
    let g = Moving {
        src0: Point3::new(1.0, 4.0, 1.5),
        src_vel: Vector3::new(1.2, -0.4, 0.0),
        arr0: Point3::new(2.0, 1.0, 0.5),
        arr_vel: Vector3::new(0.4, 0.3, 0.0),
        yaw_rate: 0.6,
        mics: array(),
    };
    let mut x = vec![0.0; 3 * 16000];
    let emits: Vec<usize> = (1..10).map(|k| k * 4000 + 37 * k).collect();
    for &n in &emits {
        x[n] = 1.0;
    }
    let y = run(&room, &g, &x);
    let mut worst: f64 = 0.0;
    for &n in &emits {
        for (m, ch) in y.iter().enumerate() {
            let expect = arrival(&g, n, m);
            let e = expect.round() as usize;
            let got = peak(ch, e - 24, e + 24);
            worst = worst.max((got - expect).abs());
        }
    }
    // Segments use the geometry at their centres and crossfade, so an impulse between two centres sees two
    // slightly different responses: the error stays well within a sample.
    eprintln!("moving source and array: worst direct-path arrival error {worst:.3} samples");
    assert!(worst < 1.0, "worst arrival error {worst} samples");
}

#[test]
fn rt60_of_generated_responses_matches_the_target() {
    for rt60 in [0.3, 0.5, 0.8] {
        let room = Room::new([7.0, 5.5, 3.0], rt60, C, FS, 0.06);
        let src = Point3::new(5.1, 3.9, 1.4);
        let mics: Vec<Point3<f64>> = array().iter().map(|p| Point3::new(1.8 + p.x, 1.5 + p.y, 0.9)).collect();
        let irs = room.impulse_response(&src, &mics, 3);
        for (m, ir) in irs.iter().enumerate().take(3) {
            let t20 = acoustics::schroeder_rt60(ir, FS, 20.0).unwrap();
            let t30 = acoustics::schroeder_rt60(ir, FS, 30.0).unwrap();
            eprintln!("rt60 {rt60}: mic {m} T20 {t20:.3} T30 {t30:.3}");
            for (name, t) in [("T20", t20), ("T30", t30)] {
                assert!((t - rt60).abs() < 0.2 * rt60, "rt60 {rt60}: mic {m} {name} = {t}");
            }
        }
    }
    // The time-varying convolution gives the same decay as the static response.
    let room = Room::new([7.0, 5.5, 3.0], 0.6, C, FS, 0.06);
    let g = Moving {
        src0: Point3::new(5.1, 3.9, 1.4),
        src_vel: Vector3::zeros(),
        arr0: Point3::new(1.8, 1.5, 0.9),
        arr_vel: Vector3::zeros(),
        yaw_rate: 0.0,
        mics: array(),
    };
    let mut x = vec![0.0; 20000];
    x[100] = 1.0;
    let y = run(&room, &g, &x);
    let ir: Vec<f64> = y[0][100..].iter().map(|&v| v as f64).collect();
    let t20 = acoustics::schroeder_rt60(&ir, FS, 20.0).unwrap();
    assert!((t20 - 0.6).abs() < 0.12, "T20 through propagate: {t20}");
}

#[test]
fn diffuse_tail_has_the_coherence_of_a_diffuse_field() {
    use rustfft::{FftPlanner, num_complex::Complex};
    // Two microphones 8 cm apart: the real part of their coherence in a diffuse field is sin(kd) / (kd).
    let room = room();
    let d = 0.08;
    let mics = [Vector3::new(0.0, d / 2.0, 0.0), Vector3::new(0.0, -d / 2.0, 0.0)];
    let (_, tail) = room.tail(&mics, 5, 0);
    let n = 256;
    let fft = FftPlanner::<f64>::new().plan_fft_forward(n);
    let (mut s11, mut s22, mut s12) = (vec![0.0; n / 2], vec![0.0; n / 2], vec![Complex::new(0.0, 0.0); n / 2]);
    let mut start = 0;
    while start + n <= tail[0].len() {
        let seg = |x: &[f64]| {
            let mut b: Vec<Complex<f64>> = (0..n)
                .map(|i| {
                    Complex::new(
                        x[start + i] * (0.5 - 0.5 * (2.0 * std::f64::consts::PI * i as f64 / n as f64).cos()),
                        0.0,
                    )
                })
                .collect();
            fft.process(&mut b);
            b
        };
        let (a, b) = (seg(&tail[0]), seg(&tail[1]));
        for k in 0..n / 2 {
            s11[k] += a[k].norm_sqr();
            s22[k] += b[k].norm_sqr();
            s12[k] += a[k] * b[k].conj();
        }
        start += n / 2;
    }
    // Band averages of 8 bins (500 Hz) against theory.
    for band in 0..(n / 2 / 8) {
        let ks = (band * 8).max(1)..band * 8 + 8;
        let (mut got, mut want) = (0.0, 0.0);
        for k in ks.clone() {
            let f = k as f64 * FS / n as f64;
            let x = 2.0 * std::f64::consts::PI * f * d / C;
            got += s12[k].re / (s11[k] * s22[k]).sqrt();
            want += x.sin() / x;
        }
        let m = ks.len() as f64;
        let (got, want) = (got / m, want / m);
        assert!((got - want).abs() < 0.2, "band {band}: coherence {got:.3}, diffuse field {want:.3}");
    }
}
