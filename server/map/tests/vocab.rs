//! Vocabulary: training separates clustered descriptors, the file round-trips, damaged files are refused.

mod common;

use af_map::vocab::{TrainParams, VocabError, Vocabulary, hamming};
use common::{perturb, random_descriptor};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// `clusters` random centres, `per` noisy copies each, one document (training keyframe) per cluster. Returns all descriptors,
/// the documents and each descriptor's cluster.
/// All descriptors, the documents, each descriptor's cluster.
type Clustered = (Vec<[u8; 32]>, Vec<Vec<[u8; 32]>>, Vec<usize>);

fn clustered(clusters: usize, per: usize, flip: f64, seed: u64) -> Clustered {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let centres: Vec<[u8; 32]> = (0..clusters).map(|_| random_descriptor(&mut rng)).collect();
    let mut docs = vec![Vec::new(); clusters];
    let (mut flat, mut labels) = (Vec::new(), Vec::new());
    for _ in 0..per {
        for (c, centre) in centres.iter().enumerate() {
            let d = perturb(centre, flip, &mut rng);
            docs[c].push(d);
            flat.push(d);
            labels.push(c);
        }
    }
    (flat, docs, labels)
}

#[test]
fn words_separate_clustered_descriptors() {
    let (flat, docs, labels) = clustered(8, 200, 0.05, 3);
    let params = TrainParams { k: 8, levels: 3, seed: 7, max_iterations: 10 };
    let v = Vocabulary::train(&docs, &params).unwrap();
    // Level 1: every cluster lands in one node, and different clusters in different nodes.
    let (_, nodes) = v.transform_with_nodes(&flat, 1);
    let mut node_of_cluster = vec![std::collections::HashMap::new(); 8];
    for (n, &c) in nodes.iter().zip(&labels) {
        *node_of_cluster[c].entry(*n).or_insert(0usize) += 1;
    }
    let mut majority_nodes = Vec::new();
    for (c, counts) in node_of_cluster.iter().enumerate() {
        let (&node, &count) = counts.iter().max_by_key(|(_, n)| **n).unwrap();
        let purity = count as f64 / 200.0;
        println!("cluster {c}: node {node} purity {purity:.3}");
        assert!(purity >= 0.99, "cluster {c} split: purity {purity}");
        majority_nodes.push(node);
    }
    majority_nodes.sort();
    majority_nodes.dedup();
    assert_eq!(majority_nodes.len(), 8, "two clusters share a node");
    // BoW vectors: a document of one cluster is closer to another of the same cluster than to others.
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let centre_of = |c: usize| flat[labels.iter().position(|&l| l == c).unwrap()];
    let doc = |c: usize, rng: &mut ChaCha8Rng| -> Vec<[u8; 32]> {
        (0..50).map(|_| perturb(&centre_of(c), 0.05, rng)).collect()
    };
    let a = v.transform(&doc(0, &mut rng));
    let b = v.transform(&doc(0, &mut rng));
    let c = v.transform(&doc(1, &mut rng));
    let (same, other) = (a.score(&b), a.score(&c));
    println!("bow score same cluster {same:.3}, other cluster {other:.3}");
    assert!(same > 0.3 && other < 0.05, "same {same}, other {other}");
    let total: f32 = a.0.iter().map(|x| x.1).sum();
    assert!((total - 1.0).abs() < 1e-5);
}

fn trained() -> Vocabulary {
    let (_, docs, _) = clustered(30, 40, 0.1, 5);
    Vocabulary::train(&docs, &TrainParams { k: 6, levels: 3, seed: 1, max_iterations: 8 }).unwrap()
}

#[test]
fn file_round_trips_and_training_is_deterministic() {
    let v = trained();
    let bytes = v.to_bytes();
    println!("vocab words={} nodes={} bytes={}", v.num_words(), v.num_nodes(), bytes.len());
    assert!(v.num_words() > 30);
    assert!(Vocabulary::from_bytes(&bytes).unwrap() == v, "round trip changed the vocabulary");
    assert!(trained().to_bytes() == bytes, "same seed, same vocabulary");
    let path = std::env::temp_dir().join(format!("af-map-vocab-{}.afbw", std::process::id()));
    v.save(&path).unwrap();
    let loaded = Vocabulary::load(&path).unwrap();
    std::fs::remove_file(&path).ok();
    assert!(loaded == v);
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let descs: Vec<[u8; 32]> = (0..100).map(|_| random_descriptor(&mut rng)).collect();
    assert_eq!(loaded.transform(&descs), v.transform(&descs));
    assert!(matches!(Vocabulary::load(std::path::Path::new("/nonexistent/vocab")), Err(VocabError::Io { .. })));
}

#[test]
fn damaged_files_are_refused() {
    let bytes = trained().to_bytes();
    assert!(matches!(Vocabulary::from_bytes(b"NOPE"), Err(VocabError::BadMagic)));
    assert!(matches!(Vocabulary::from_bytes(&[]), Err(VocabError::BadMagic)));
    let mut version = bytes.clone();
    version[4] = 9;
    assert!(matches!(Vocabulary::from_bytes(&version), Err(VocabError::Version(9))));
    // Every truncation and every single flipped byte after the magic is an error, never a panic.
    for len in 4..bytes.len() {
        let r = Vocabulary::from_bytes(&bytes[..len]);
        assert!(
            matches!(r, Err(VocabError::Truncated(_) | VocabError::Checksum { .. } | VocabError::Corrupt(_))),
            "length {len}: {r:?}"
        );
    }
    for i in (6..bytes.len()).step_by(7) {
        let mut b = bytes.clone();
        b[i] ^= 0x10;
        assert!(Vocabulary::from_bytes(&b).is_err(), "flipped byte {i} accepted");
    }
    let mut extra = bytes.clone();
    extra.insert(bytes.len() - 8, 0);
    assert!(Vocabulary::from_bytes(&extra).is_err());
}

#[test]
fn training_rejects_bad_parameters() {
    let (_, docs, _) = clustered(4, 10, 0.1, 1);
    assert!(matches!(
        Vocabulary::train(&docs, &TrainParams { k: 1, ..Default::default() }),
        Err(VocabError::Params(_))
    ));
    assert!(matches!(
        Vocabulary::train(&docs, &TrainParams { levels: 0, ..Default::default() }),
        Err(VocabError::Params(_))
    ));
    assert!(matches!(Vocabulary::train(&docs[..1], &TrainParams::default()), Err(VocabError::TooFewDocuments(1))));
    // Identical descriptors everywhere cannot be split into words.
    let same = vec![vec![[7u8; 32]; 5]; 3];
    assert!(matches!(Vocabulary::train(&same, &TrainParams::default()), Err(VocabError::Params(_))));
    assert_eq!(hamming(&[0; 32], &[1; 32]), 32);
}
