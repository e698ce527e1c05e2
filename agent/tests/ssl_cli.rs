//! `af-agent ssl` end to end: a generated 48 kHz 7-channel recording through the device file, the resampler
//! and the tracker into peaks.csv and weights.csv; and the errors a user can run into.

use std::path::{Path, PathBuf};
use std::process::Command;

use af_ssl::synth::{add_sensor_noise, plane_wave, speech_like};
use af_ssl::{ArrayGeometry, Audio};

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn tmp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("af-agent-ssl-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

fn agent(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_af-agent")).args(args).current_dir(repo()).output().unwrap()
}

/// The Azure Kinect geometry of configs/azure_kinect.toml (channel order = microphone order there).
fn kinect() -> ArrayGeometry {
    ArrayGeometry::centre_and_ring(6, 0.04, 90.0).unwrap()
}

#[test]
fn localises_a_48_khz_kinect_recording() {
    let fs = 48000.0;
    let mut src = vec![0.0; (0.3 * fs) as usize];
    src.extend(speech_like(1.7, fs, 5));
    let az = -40.0;
    let mut x = plane_wave(&kinect(), az, &src, fs, 343.0);
    add_sensor_noise(&mut x, 0.02, 6);
    x.iter_mut().for_each(|c| c.iter_mut().for_each(|v| *v *= 0.25));
    let wav = tmp("kinect.wav");
    Audio { sample_rate_hz: 48000, channels: x }.write_wav(&wav, 16, false).unwrap();
    let (peaks, weights) = (tmp("peaks.csv"), tmp("weights.csv"));
    // The shipped constants with the tracker (off by default) switched on, so that its columns are filled.
    let tracked_cfg = tmp("ssl-tracked.toml");
    let shipped = std::fs::read_to_string(repo().join("configs/ssl.toml")).unwrap();
    assert!(shipped.contains("\nenabled = false\n"), "configs/ssl.toml: [tracker] enabled");
    std::fs::write(&tracked_cfg, shipped.replace("\nenabled = false\n", "\nenabled = true\n")).unwrap();
    let out = agent(&[
        "ssl",
        "--wav",
        wav.to_str().unwrap(),
        "--device",
        "configs/azure_kinect.toml",
        "--config",
        tracked_cfg.to_str().unwrap(),
        "--out",
        peaks.to_str().unwrap(),
        "--weights",
        weights.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let text = std::fs::read_to_string(&peaks).unwrap();
    let mut lines = text.lines();
    assert_eq!(
        lines.next(),
        Some("time_s,peak,azimuth_deg,weight,left_deg,right_deg,track_id,rate_deg_s,azimuth_std_deg")
    );
    let rows: Vec<Vec<f64>> = lines.map(|l| l.split(',').map(|v| v.parse().unwrap()).collect()).collect();
    let strongest: Vec<&Vec<f64>> = rows.iter().filter(|r| r[1] == 0.0 && r[0] > 0.9).collect();
    assert!(strongest.len() > 80, "{} frames with a peak after 0.9 s", strongest.len());
    let good = strongest.iter().filter(|r| (r[2] - az).abs() <= 5.0).count();
    assert!(good as f64 >= 0.95 * strongest.len() as f64, "{good} of {}", strongest.len());
    for r in &rows {
        assert_eq!(r.len(), 9);
        // The tracker's peaks take the weight of the weights' maximum nearest to them, which may be low while
        // the weights still build up; the track id starts at 1 and the uncertainty is positive.
        assert!(r[4] <= r[2] && r[2] <= r[5] && r[3] > 0.0 && r[3] <= 1.0, "{r:?}");
        assert!(r[6] >= 1.0 && r[8] > 0.0, "{r:?}");
    }
    let w = std::fs::read_to_string(&weights).unwrap();
    let mut wl = w.lines();
    let header: Vec<&str> = wl.next().unwrap().split(',').collect();
    assert_eq!(header.len(), 73);
    assert_eq!((header[0], header[1], header[72]), ("time_s", "w_-175", "w_180"));
    let frames: Vec<Vec<f64>> = wl.map(|l| l.split(',').map(|v| v.parse().unwrap()).collect()).collect();
    // 2 s at 16 kHz, hop 128, window 256.
    assert_eq!(frames.len(), (32000 - 256) / 128 + 1);
    for f in &frames {
        assert!((f[1..].iter().sum::<f64>() - 1.0).abs() < 1e-3);
    }
}

#[test]
fn user_errors_are_reported_clearly() {
    let fs = 16000.0;
    let src = speech_like(0.5, fs, 1);
    let three = Audio { sample_rate_hz: 16000, channels: vec![src.clone(), src.clone(), src] };
    let wav = tmp("three.wav");
    three.write_wav(&wav, 16, false).unwrap();
    let csv = tmp("never.csv");
    let run = |wav: &str, extra: &[&str]| {
        let mut a = vec!["ssl", "--wav", wav, "--out", csv.to_str().unwrap()];
        a.extend_from_slice(extra);
        let o = agent(&a);
        assert!(!o.status.success());
        String::from_utf8_lossy(&o.stderr).to_string()
    };
    let e = run(wav.to_str().unwrap(), &[]);
    assert!(e.contains("3 channels") && e.contains("has 7"), "{e}");
    let broken = tmp("broken.wav");
    std::fs::write(&broken, b"RIFF....WAVEfmt garbage").unwrap();
    let e = run(broken.to_str().unwrap(), &[]);
    assert!(e.contains("cannot read WAV"), "{e}");
    let e = run(tmp("missing.wav").to_str().unwrap(), &[]);
    assert!(e.contains("missing.wav"), "{e}");
    let bad_cfg = tmp("bad.toml");
    std::fs::write(&bad_cfg, "ctf_tapz = 8\n").unwrap();
    let e = run(wav.to_str().unwrap(), &["--config", bad_cfg.to_str().unwrap()]);
    assert!(e.contains("ctf_tapz"), "{e}");
    let e = run(wav.to_str().unwrap(), &["--device", "configs/no_such_device.toml"]);
    assert!(e.contains("no_such_device"), "{e}");
}

#[test]
fn ssl_bench_prints_the_figure_line() {
    let out = agent(&["ssl-bench", "--seconds", "1.5"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let stdout = String::from_utf8_lossy(&out.stdout);
    let line = stdout.lines().find(|l| l.starts_with("ssl rtf=")).unwrap_or_else(|| panic!("{stdout}"));
    let rest: Vec<&str> = line.split_whitespace().collect();
    assert_eq!(&rest[2..], ["mics=7", "bins=63", "q=8", "d=72", "threads=1"]);
    let rtf: f64 = rest[1].trim_start_matches("rtf=").parse().unwrap();
    assert!(rtf > 0.0 && rtf.is_finite());
}
