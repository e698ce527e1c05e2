//! The streaming API: results do not depend on how the samples are chunked or laid out, bad input is rejected,
//! and frame times follow the STFT hop.

use af_ssl::synth::{add_sensor_noise, plane_wave, speech_like};
use af_ssl::{ArrayGeometry, FrameStatus, Localizer, SslConfig, SslError};

fn signal(g: &ArrayGeometry) -> Vec<Vec<f64>> {
    let mut src = vec![0.0; 3200];
    src.extend(speech_like(1.2, 16000.0, 77));
    let mut x = plane_wave(g, -110.0, &src, 16000.0, 343.0);
    add_sensor_noise(&mut x, 0.02, 78);
    x
}

type Trace = Vec<(u64, f64, FrameStatus, Vec<f64>, Vec<(f64, f64, f64, f64)>)>;

fn record(loc: &mut Localizer, mut feed: impl FnMut(&mut Localizer, &mut dyn FnMut(&af_ssl::Frame))) -> Trace {
    let mut out = Trace::new();
    feed(loc, &mut |f| {
        out.push((
            f.index,
            f.time_s,
            f.status,
            f.weights().to_vec(),
            f.peaks().iter().map(|p| (p.azimuth_deg, p.weight, p.left_deg, p.right_deg)).collect(),
        ))
    });
    out
}

#[test]
fn chunking_and_layout_do_not_change_results() {
    let g = ArrayGeometry::centre_and_ring(6, 0.04, 90.0).unwrap();
    let x = signal(&g);
    let n = x[0].len();
    let planar: Vec<&[f64]> = x.iter().map(|c| c.as_slice()).collect();
    let mut loc = Localizer::new(g.clone(), SslConfig::default()).unwrap();
    let whole = record(&mut loc, |l, cb| {
        l.push_planar(&planar, |f| cb(f)).unwrap();
    });
    assert!(whole.iter().filter(|r| r.2 == FrameStatus::Updated).count() > 50);
    assert!(whole.iter().any(|r| !r.4.is_empty()));
    for chunk in [1usize, 37, 128, 1000] {
        let mut loc = Localizer::new(g.clone(), SslConfig::default()).unwrap();
        let got = record(&mut loc, |l, cb| {
            let mut t = 0;
            while t < n {
                let e = (t + chunk).min(n);
                let part: Vec<&[f64]> = x.iter().map(|c| &c[t..e]).collect();
                l.push_planar(&part, |f| cb(f)).unwrap();
                t = e;
            }
        });
        assert_eq!(got, whole, "planar chunks of {chunk}");
    }
    let inter: Vec<f64> = (0..n).flat_map(|t| x.iter().map(move |c| c[t])).collect();
    let mut loc = Localizer::new(g.clone(), SslConfig::default()).unwrap();
    let got = record(&mut loc, |l, cb| {
        for part in inter.chunks(7 * 211) {
            l.push_interleaved(part, |f| cb(f)).unwrap();
        }
    });
    assert_eq!(got, whole, "interleaved");
    // Frame k's window centre: (k * 128 + 128) / 16000 s.
    for r in &whole {
        assert!((r.1 - (r.0 as f64 * 128.0 + 128.0) / 16000.0).abs() < 1e-12);
    }
    assert_eq!(whole.len(), (n - 256) / 128 + 1);
}

#[test]
fn integer_and_float_samples_agree() {
    let g = ArrayGeometry::centre_and_ring(6, 0.04, 90.0).unwrap();
    let x = signal(&g);
    let n = x[0].len();
    let as_i16: Vec<i16> = (0..n).flat_map(|t| x.iter().map(move |c| (c[t] * 0.25 * 32767.0).round() as i16)).collect();
    let as_f32: Vec<f32> = as_i16.iter().map(|&v| v as f32 / 32768.0).collect();
    let run = |push: &mut dyn FnMut(&mut Localizer, &mut Vec<Option<f64>>)| {
        let mut loc = Localizer::new(g.clone(), SslConfig::default()).unwrap();
        let mut v = Vec::new();
        push(&mut loc, &mut v);
        v
    };
    let a = run(&mut |l, v| {
        l.push_interleaved(&as_i16, |f| v.push(f.peaks().first().map(|p| p.azimuth_deg))).unwrap();
    });
    let b = run(&mut |l, v| {
        l.push_interleaved(&as_f32, |f| v.push(f.peaks().first().map(|p| p.azimuth_deg))).unwrap();
    });
    assert_eq!(a, b);
    assert!(a.iter().flatten().filter(|az| (**az - -110.0).abs() <= 5.0).count() > 50);
}

#[test]
fn bad_input_is_rejected() {
    let g = ArrayGeometry::planar(&[[0.0, 0.0], [0.05, 0.0], [0.0, 0.05]]).unwrap();
    let mut loc = Localizer::new(g, SslConfig::default()).unwrap();
    assert!(matches!(loc.push_interleaved(&[0.0f32; 7], |_| {}), Err(SslError::RaggedInterleaved { .. })));
    let a = [0.0f64; 10];
    let b = [0.0f64; 9];
    assert!(matches!(
        loc.push_planar(&[&a[..], &a[..]], |_| {}),
        Err(SslError::ChannelMismatch { expected: 3, got: 2 })
    ));
    assert!(matches!(loc.push_planar(&[&a[..], &a[..], &b[..]], |_| {}), Err(SslError::RaggedPlanar { .. })));
    let cfg = SslConfig { ctf_taps: 40, ..SslConfig::default() };
    assert!(Localizer::new(ArrayGeometry::centre_and_ring(6, 0.04, 90.0).unwrap(), cfg).is_err());
}

#[test]
fn a_four_microphone_array_localises_too() {
    // Any planar array of two or more microphones: a 6 cm square.
    let g = ArrayGeometry::planar(&[[0.03, 0.03], [-0.03, 0.03], [-0.03, -0.03], [0.03, -0.03]]).unwrap();
    let x = signal(&g);
    let ch: Vec<&[f64]> = x.iter().map(|c| c.as_slice()).collect();
    let mut loc = Localizer::new(g, SslConfig::default()).unwrap();
    let (mut n, mut ok) = (0, 0);
    loc.push_planar(&ch, |f| {
        if f.time_s > 0.8 {
            n += 1;
            ok += f.peaks().first().is_some_and(|p| af_ssl::geometry::angle_diff_deg(p.azimuth_deg, -110.0) <= 5.0)
                as usize;
        }
    })
    .unwrap();
    assert!(ok as f64 >= 0.9 * n as f64, "{ok} of {n} frames within 5 deg");
}
