//! The recorded array signals and the ground-truth azimuths agree: steered-response-power localisation on a
//! generated recording (device geometry, channel order and mic frame from the device file) finds each source
//! where sources.csv says it is. This ties together the acoustics, the array pose (T_cam_mic) and the azimuth
//! convention (mic frame, counter-clockwise from +x).

use std::f64::consts::PI;
use std::path::Path;

use af_sim::audio::AudioScene;
use af_sim::generate::source_rows;
use af_sim::{LoadedScenario, World};
use rustfft::{FftPlanner, num_complex::Complex};

fn scenario(listener_yaw: f64, source_at: [f64; 2]) -> LoadedScenario {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/small.toml");
    let text = std::fs::read_to_string(&p).unwrap();
    let head = &text[..text.find("[[robot]]").unwrap()];
    let text = format!(
        "{head}\n[[robot]]\nid = \"a\"\ntype = \"quiet\"\nwaypoints = [[1.5, 1.5, 0.0, {listener_yaw}]]\n\n\
         [[robot]]\nid = \"b\"\ntype = \"quiet\"\nwaypoints = [[{}, {}]]\n\
         sources = [{{ name = \"hiss\", kind = \"noise\", offset = [0.0, 0.0, 0.6], level_db = 70.0 }}]\n\n\
         [robot_types.quiet]\nfootprint = {{ size = [0.5, 0.4, 0.5] }}\ncamera = {{ height = 0.45, forward = 0.2 }}\n\
         material = \"body\"\nmax_speed = 0.5\nmax_accel = 0.5\nmax_yaw_rate_deg = 90.0\n",
        source_at[0], source_at[1]
    )
    .replace("duration = 2.0", "duration = 1.0")
    .replace("[audio]\n", "[audio]\nego_noise = false\nambient_db_spl = 20.0\n");
    LoadedScenario::parse(&text, &p).unwrap()
}

/// Azimuth (degrees, mic frame) of the steered-response-power maximum with PHAT weighting, 1 degree grid,
/// far field in the array plane.
fn srp_phat(channels: &[Vec<f64>], mics: &[[f64; 3]], fs: f64) -> f64 {
    let n = 512;
    let fft = FftPlanner::<f64>::new().plan_fft_forward(n);
    let m = channels.len();
    let bins = 16..200; // 0.5 - 6.25 kHz
    let mut cross = vec![vec![vec![Complex::new(0.0, 0.0); n]; m]; m];
    let mut start = 0;
    while start + n <= channels[0].len() {
        let spec: Vec<Vec<Complex<f64>>> = channels
            .iter()
            .map(|x| {
                let mut b: Vec<Complex<f64>> = (0..n)
                    .map(|i| Complex::new(x[start + i] * (0.5 - 0.5 * (2.0 * PI * i as f64 / n as f64).cos()), 0.0))
                    .collect();
                fft.process(&mut b);
                b
            })
            .collect();
        for i in 0..m {
            for j in i + 1..m {
                for k in bins.clone() {
                    let c = spec[i][k] * spec[j][k].conj();
                    cross[i][j][k] += c / c.norm().max(1e-30);
                }
            }
        }
        start += n / 2;
    }
    let c = 343.0;
    (0..360)
        .map(|d| {
            let th = (d as f64 - 179.0).to_radians();
            let u = [th.cos(), th.sin()];
            let mut p = 0.0;
            for i in 0..m {
                for j in i + 1..m {
                    let tau = ((mics[i][0] - mics[j][0]) * u[0] + (mics[i][1] - mics[j][1]) * u[1]) / c;
                    for k in bins.clone() {
                        let w = 2.0 * PI * k as f64 * fs / n as f64 * tau;
                        p += (cross[i][j][k] * Complex::new(w.cos(), -w.sin())).re;
                    }
                }
            }
            (d as f64 - 179.0, p)
        })
        .max_by(|a, b| a.1.total_cmp(&b.1))
        .unwrap()
        .0
}

fn angle_diff(a: f64, b: f64) -> f64 {
    let d = (a - b).rem_euclid(360.0);
    d.min(360.0 - d)
}

#[test]
fn srp_localisation_of_the_recording_matches_the_ground_truth_azimuth() {
    for (yaw, src) in [(0.0, [3.4, 2.4]), (120.0, [3.8, 1.2]), (-70.0, [1.2, 2.9])] {
        let loaded = scenario(yaw, src);
        let world = World::build(&loaded, 3).unwrap();
        let scene = AudioScene::new(&world, &loaded).unwrap();
        let rec = scene.record(0, 2);
        let rows = source_rows(&world, &scene, 0, 0.5);
        assert_eq!(rows.len(), 1, "{rows:?}");
        let truth = rows[0].azimuth_deg;
        let mics = world.device.microphones.positions_in_channel_order();
        let est = srp_phat(&rec, &mics, 16000.0);
        eprintln!("listener yaw {yaw}: SRP-PHAT {est:.0} deg, sources.csv {truth:.1} deg");
        assert!(angle_diff(est, truth) < 5.0, "yaw {yaw}: SRP-PHAT says {est}, sources.csv says {truth}");
    }
}
