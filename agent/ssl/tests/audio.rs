//! WAV input and resampling: formats, round trips, rejected files, and a 48 kHz recording localised through
//! the resampler.

use std::path::PathBuf;

use af_ssl::synth::{plane_wave, speech_like};
use af_ssl::{ArrayGeometry, Audio, Localizer, SslConfig, SslError};

fn tmp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("af-ssl-audio-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

/// Written with hound directly so formats the library refuses to write (8-bit) can be produced too.
fn write_wav(path: &PathBuf, channels: &[Vec<f64>], rate: u32, bits: u16, float: bool) {
    let spec = hound::WavSpec {
        channels: channels.len() as u16,
        sample_rate: rate,
        bits_per_sample: bits,
        sample_format: if float { hound::SampleFormat::Float } else { hound::SampleFormat::Int },
    };
    let mut w = hound::WavWriter::create(path, spec).unwrap();
    for t in 0..channels[0].len() {
        for c in channels {
            if float {
                w.write_sample(c[t] as f32).unwrap();
            } else {
                let full = (1i64 << (bits - 1)) as f64;
                w.write_sample((c[t] * full).round().clamp(-full, full - 1.0) as i32).unwrap();
            }
        }
    }
    w.finalize().unwrap();
}

#[test]
fn formats_round_trip() {
    let x: Vec<Vec<f64>> =
        (0..3).map(|c| (0..1000).map(|t| 0.5 * ((t * (c + 1)) as f64 * 0.01).sin()).collect()).collect();
    for (bits, float, tol) in
        [(16, false, 1.0 / 32768.0), (24, false, 1.0 / 8_388_608.0), (32, false, 1e-9), (32, true, 1e-7)]
    {
        let p = tmp(&format!("rt_{bits}_{float}.wav"));
        write_wav(&p, &x, 16000, bits, float);
        let a = Audio::read_wav(&p).unwrap();
        assert_eq!(a.sample_rate_hz, 16000);
        assert_eq!(a.channels.len(), 3);
        for (c, ch) in a.channels.iter().enumerate() {
            for (t, v) in ch.iter().enumerate() {
                assert!((v - x[c][t]).abs() <= tol, "{bits} bit float={float}: {v} vs {}", x[c][t]);
            }
        }
    }
}

#[test]
fn library_writer_round_trips() {
    let a = Audio { sample_rate_hz: 22050, channels: vec![vec![0.25, -0.5, 0.75], vec![0.0, 0.125, -1.0]] };
    for (bits, float) in [(16, false), (24, false), (32, true)] {
        let p = tmp(&format!("lib_{bits}.wav"));
        a.write_wav(&p, bits, float).unwrap();
        assert_eq!(Audio::read_wav(&p).unwrap(), a);
    }
    assert!(a.write_wav(&tmp("x.wav"), 8, false).is_err());
}

#[test]
fn broken_and_unsupported_files_are_errors() {
    let p = tmp("broken.wav");
    std::fs::write(&p, b"RIFF\x10\x00\x00\x00WAVEjunkjunkjunk").unwrap();
    assert!(matches!(Audio::read_wav(&p), Err(SslError::Wav { .. })));
    assert!(matches!(Audio::read_wav(&tmp("missing.wav")), Err(SslError::Wav { .. })));
    let p = tmp("8bit.wav");
    write_wav(&p, &[vec![0.1; 100]], 16000, 8, false);
    let e = Audio::read_wav(&p).unwrap_err();
    assert!(matches!(e, SslError::UnsupportedWav { .. }), "{e}");
    assert!(e.to_string().contains("8-bit"), "{e}");
}

#[test]
fn resampling_keeps_the_band_and_removes_aliases() {
    let fs = 48000.0;
    let n = 48000;
    // 1 kHz must survive at full amplitude; 10 kHz lies above the new Nyquist and must be filtered, not aliased
    // to 6 kHz.
    let x: Vec<f64> = (0..n)
        .map(|t| {
            let t = t as f64 / fs;
            0.5 * (2.0 * std::f64::consts::PI * 1000.0 * t).sin()
                + 0.3 * (2.0 * std::f64::consts::PI * 10000.0 * t).sin()
        })
        .collect();
    let a = Audio { sample_rate_hz: 48000, channels: vec![x] }.resampled(16000).unwrap();
    assert_eq!(a.sample_rate_hz, 16000);
    assert!((a.frames() as i64 - 16000).abs() <= 2, "{} frames", a.frames());
    let y = &a.channels[0][2000..14000];
    // Project on the expected 1 kHz tone (delay trimmed, so phase 0 at t = 0) and measure what is left.
    let (mut s, mut c) = (0.0, 0.0);
    for (i, v) in y.iter().enumerate() {
        let t = (i + 2000) as f64 / 16000.0;
        s += v * (2.0 * std::f64::consts::PI * 1000.0 * t).sin();
        c += v * (2.0 * std::f64::consts::PI * 1000.0 * t).cos();
    }
    let amp = 2.0 * (s * s + c * c).sqrt() / y.len() as f64;
    assert!((amp - 0.5).abs() < 0.01, "1 kHz amplitude {amp}");
    assert!(c.abs() < 0.02 * s.abs(), "phase shift: delay not trimmed ({s}, {c})");
    let resid: f64 = y
        .iter()
        .enumerate()
        .map(|(i, v)| {
            let t = (i + 2000) as f64 / 16000.0;
            (v - 0.5 * (2.0 * std::f64::consts::PI * 1000.0 * t).sin()).powi(2)
        })
        .sum::<f64>()
        / y.len() as f64;
    assert!(resid.sqrt() < 0.003, "residual rms {} (the 10 kHz tone would alias at 0.21)", resid.sqrt());
}

#[test]
fn a_48_khz_recording_is_localised_after_resampling() {
    let g = ArrayGeometry::centre_and_ring(6, 0.04, 90.0).unwrap();
    let fs = 48000.0;
    let mut src = vec![0.0; 14400];
    src.extend(speech_like(1.5, fs, 12));
    let mut x = plane_wave(&g, 135.0, &src, fs, 343.0);
    af_ssl::synth::add_sensor_noise(&mut x, 0.02, 13);
    x.iter_mut().for_each(|c| c.iter_mut().for_each(|v| *v *= 0.2));
    let p = tmp("kinect48k.wav");
    Audio { sample_rate_hz: 48000, channels: x }.write_wav(&p, 24, false).unwrap();
    let a = Audio::read_wav(&p).unwrap().resampled(16000).unwrap();
    let ch: Vec<&[f64]> = a.channels.iter().map(|c| c.as_slice()).collect();
    let mut loc = Localizer::new(g, SslConfig::default()).unwrap();
    let (mut n, mut ok) = (0, 0);
    loc.push_planar(&ch, |f| {
        if f.time_s > 0.9 {
            n += 1;
            ok += f.peaks().first().is_some_and(|p| af_ssl::geometry::angle_diff_deg(p.azimuth_deg, 135.0) <= 5.0)
                as usize;
        }
    })
    .unwrap();
    assert!(n > 50 && ok as f64 >= 0.95 * n as f64, "{ok} of {n}");
}
