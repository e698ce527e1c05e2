//! Criterion benchmarks: the whole pipeline on the worst-case broadband signal, and the CTF solve in the
//! information form against the direct Sherman-Morrison form of the reference (the baseline, same data).
//! `cargo bench -p af-ssl`; `af-agent ssl-bench` prints the rtf figure.

use std::hint::black_box;
use std::time::Duration;

use af_ssl::bench::{bench_geometry, bench_signal};
use af_ssl::ctf::{CtfBank, DirectRls};
use af_ssl::{Localizer, SslConfig};
use criterion::{BatchSize, Criterion, criterion_group, criterion_main};
use rustfft::num_complex::Complex64;

fn pipeline(c: &mut Criterion) {
    let cfg = SslConfig::default();
    let g = bench_geometry();
    let sig = bench_signal(&g, &cfg, 2.5);
    let fs = cfg.sample_rate_hz as usize;
    let mut group = c.benchmark_group("pipeline");
    group.sample_size(10).measurement_time(Duration::from_secs(8));
    // One second of audio after 1.5 s of warm-up (statistics settled, every bin speech): time per audio second.
    group.bench_function("one_second_7ch_broadband", |b| {
        b.iter_batched(
            || {
                let mut loc = Localizer::new(g.clone(), cfg.clone()).unwrap();
                let warm: Vec<&[f32]> = sig.iter().map(|c| &c[..3 * fs / 2]).collect();
                loc.push_planar(&warm, |_| {}).unwrap();
                loc
            },
            |mut loc| {
                let part: Vec<&[f32]> = sig.iter().map(|c| &c[3 * fs / 2..5 * fs / 2]).collect();
                loc.push_planar(&part, |f| {
                    black_box(f.peaks().len());
                })
                .unwrap()
            },
            BatchSize::LargeInput,
        )
    });
    group.finish();
}

fn random_phis(frames: usize, bins: usize) -> Vec<Vec<Complex64>> {
    let mut s = 0x2545f4914f6cdd1du64;
    let mut rnd = move || {
        s ^= s << 13;
        s ^= s >> 7;
        s ^= s << 17;
        (s >> 11) as f64 / (1u64 << 53) as f64 - 0.5
    };
    (0..frames * bins).map(|_| (0..56).map(|_| Complex64::new(rnd(), rnd())).collect()).collect()
}

fn ctf(c: &mut Criterion) {
    let bins = 63;
    let phis = random_phis(4, bins);
    let mut group = c.benchmark_group("ctf_frame_63_bins_all_speech");
    group.sample_size(20).measurement_time(Duration::from_secs(5));
    let mut bank = CtfBank::new(7, 8, bins, 0.6, 1e3);
    let mut f = 0;
    group.bench_function("information_form_simd", |b| {
        b.iter(|| {
            bank.begin_frame();
            for k in 0..bins {
                let p = &phis[(f % 4) * bins + k];
                bank.set_speech_bin(k, |m, q| p[m * 8 + q]);
            }
            bank.update();
            f += 1;
            black_box(bank.first_tap_block(0).map(|b| b[1]))
        })
    });
    let mut direct: Vec<DirectRls> = (0..bins).map(|_| DirectRls::new(7, 8, 0.6, 1e3)).collect();
    let mut f = 0;
    group.bench_function("direct_sherman_morrison_baseline", |b| {
        b.iter(|| {
            for (k, d) in direct.iter_mut().enumerate() {
                black_box(d.update(&phis[(f % 4) * bins + k])[1]);
            }
            f += 1;
        })
    });
    group.finish();
}

criterion_group!(benches, pipeline, ctf);
criterion_main!(benches);
