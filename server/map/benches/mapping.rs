//! Speed of the mapping stages on the synthetic fleet of the tests (light: a few seconds in all).
//! `cargo bench -p af-map --bench mapping`

use af_map::synthetic as common;

use std::hint::black_box;
use std::sync::Arc;
use std::time::Duration;

use af_map::verify::{VerifyConfig, View, verify};
use af_map::vocab::{TrainParams, Vocabulary};
use af_map::{Mapper, MapperConfig};
use criterion::{Criterion, criterion_group, criterion_main};

fn bench(c: &mut Criterion) {
    let w = common::world(42, [-4.0, -4.0, 0.0], [20.0, 10.0, 2.5], 20_000, None);
    let noise = common::Noise::default();
    let turn = 15f64.to_radians();
    let a = common::simulate(
        "a",
        &w,
        common::path(&[[0.0, 0.0], [8.0, 0.0], [8.0, 6.0]], 1.0, 0.3, turn),
        0.0,
        0.5,
        &noise,
        1,
    );
    let b = common::simulate(
        "b",
        &w,
        common::path(&[[0.0, 0.0], [8.0, 0.0], [8.0, 6.0]], 1.0, 0.3, turn),
        0.1,
        0.5,
        &noise,
        2,
    );
    let docs: Vec<Vec<[u8; 32]>> = a
        .keyframes
        .iter()
        .chain(&b.keyframes)
        .map(|(_, kf)| kf.features.iter().map(|f| f.descriptor).collect())
        .collect();
    let vocab = Arc::new(Vocabulary::train(&docs, &TrainParams::default()).unwrap());

    c.bench_function("vocab_transform_keyframe", |bch| {
        bch.iter(|| black_box(vocab.transform_with_nodes(black_box(&docs[5]), 2)))
    });

    let view = |kf: &af_common::protocol::Keyframe| {
        let mut d = Vec::new();
        let mut p = Vec::new();
        for (i, f) in kf.features.iter().enumerate() {
            if let Some(x) = kf.point_cam(i) {
                d.push(f.descriptor);
                p.push(x);
            }
        }
        let (_, nodes) = vocab.transform_with_nodes(&d, 2);
        (d, p, nodes)
    };
    let (qd, qp, qn) = view(&a.keyframes[10].1);
    let (cd, cp, cn) = view(&b.keyframes[10].1);
    c.bench_function("verify_pair", |bch| {
        bch.iter(|| {
            let q = View { descriptors: &qd, points: &qp, nodes: Some(&qn) };
            let cv = View { descriptors: &cd, points: &cp, nodes: Some(&cn) };
            black_box(verify(&q, &[(nalgebra::Isometry3::identity(), cv)], &VerifyConfig::default(), 1))
        })
    });

    let runs = [a, b];
    let order = common::interleave(&runs);
    c.bench_function("map_two_robots", |bch| {
        bch.iter(|| {
            let mut m = Mapper::new(MapperConfig::default(), vocab.clone()).unwrap();
            for r in &runs {
                m.add_robot(&r.robot, &r.hello, None).unwrap();
            }
            for (i, &(r, k)) in order.iter().enumerate() {
                let (id, kf) = &runs[r].keyframes[k];
                m.add_keyframe(&runs[r].robot, *id, kf).unwrap();
                if i % 10 == 9 {
                    m.optimise().unwrap();
                }
            }
            black_box(m.optimise().unwrap())
        })
    });

    let mut m = Mapper::new(MapperConfig::default(), vocab.clone()).unwrap();
    for r in &runs {
        m.add_robot(&r.robot, &r.hello, None).unwrap();
    }
    for &(r, k) in &order {
        let (id, kf) = &runs[r].keyframes[k];
        m.add_keyframe(&runs[r].robot, *id, kf).unwrap();
    }
    m.optimise().unwrap();
    c.bench_function("snapshot_two_robots", |bch| bch.iter(|| black_box(m.snapshot())));
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(10).measurement_time(Duration::from_secs(2)).warm_up_time(Duration::from_millis(500));
    targets = bench
}
criterion_main!(benches);
