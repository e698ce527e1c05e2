//! Binary bag-of-words vocabulary on 256-bit ORB descriptors (the DBoW2 scheme of Galvez-Lopez and Tardos,
//! "Bags of Binary Words for Fast Place Recognition in Image Sequences", T-RO 2012).
//!
//! # Tree
//! A hierarchical k-majority tree: the training descriptors are split into `k` clusters by k-majority
//! (k-means with the Hamming distance, cluster centres the bitwise majority of their members, seeded
//! k-means++-style: each further seed drawn with probability proportional to its squared distance to the
//! nearest seed so far), each cluster again into `k`, down to `levels` levels below the root. A node whose
//! descriptors are all equal, or that cannot be split, becomes a leaf early. The leaves are the words.
//! Training is deterministic for a given seed and input order.
//!
//! # Weights
//! Word `w` carries the inverse document frequency `idf(w) = ln(N / n_w)` of the training keyframes (`N`
//! documents, `n_w` of them containing `w`); a word no training keyframe contains gets `ln(N)`, the weight of
//! the rarest word. [`Vocabulary::transform`] gives the tf-idf vector of a keyframe: each descriptor adds the
//! idf of its word, and the vector is normalised to unit L1 norm, which is what DBoW2's L1 score expects.
//!
//! # File format (all integers little-endian)
//! | field                | type                                                                     |
//! |----------------------|--------------------------------------------------------------------------|
//! | magic                | `b"AFBW"`                                                               |
//! | version              | u16 ([`VOCAB_VERSION`])                                                 |
//! | k, levels            | u16, u16                                                                 |
//! | node count           | u32 (root included)                                                      |
//! | training documents   | u32 (informational)                                                      |
//! | nodes, in BFS order  | u8 child count, 32-byte descriptor, and for a leaf (child count 0) its idf as f32 |
//! | checksum             | u64, FNV-1a 64 of every byte before it                                  |
//!
//! The children of a node are contiguous in BFS order, so the child counts alone rebuild the tree. A
//! vocabulary with `k = 10, levels = 4` (10^4 words at most) takes about 400 kB.

use std::path::{Path, PathBuf};

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

pub use af_common::descriptor::{Descriptor, hamming};

pub const VOCAB_MAGIC: [u8; 4] = *b"AFBW";
pub const VOCAB_VERSION: u16 = 1;
/// Header bytes before the nodes.
const HEADER_LEN: usize = 4 + 2 + 2 + 2 + 4 + 4;
/// Largest branching factor and depth accepted (u8 child counts; deeper trees are of no use here).
pub const MAX_K: usize = 64;
pub const MAX_LEVELS: usize = 8;

#[derive(Debug, thiserror::Error)]
pub enum VocabError {
    #[error("{path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("not a vocabulary file (bad magic)")]
    BadMagic,
    #[error("vocabulary format version {0}, this build reads version {VOCAB_VERSION}")]
    Version(u16),
    #[error("vocabulary file truncated: {0}")]
    Truncated(String),
    #[error("vocabulary file damaged: checksum {found:#018x}, expected {expected:#018x}")]
    Checksum { found: u64, expected: u64 },
    #[error("vocabulary file inconsistent: {0}")]
    Corrupt(String),
    #[error("invalid training parameters: {0}")]
    Params(String),
    #[error("training needs descriptors from at least 2 keyframes, got {0}")]
    TooFewDocuments(usize),
}

/// A sparse bag-of-words vector: `(word, weight)` sorted by word, weights summing to 1 (or empty).
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct BowVector(pub Vec<(u32, f32)>);

impl BowVector {
    pub fn len(&self) -> usize {
        self.0.len()
    }

    pub fn is_empty(&self) -> bool {
        self.0.is_empty()
    }

    /// DBoW2's L1 score `1 - |a - b|_1 / 2` of two L1-normalised vectors, in [0, 1]. With non-negative
    /// weights it equals `sum_w min(a_w, b_w)`, which only needs the common words.
    pub fn score(&self, other: &BowVector) -> f32 {
        let (a, b) = (&self.0, &other.0);
        let (mut i, mut j, mut s) = (0, 0, 0.0f32);
        while i < a.len() && j < b.len() {
            match a[i].0.cmp(&b[j].0) {
                std::cmp::Ordering::Less => i += 1,
                std::cmp::Ordering::Greater => j += 1,
                std::cmp::Ordering::Equal => {
                    s += a[i].1.min(b[j].1);
                    i += 1;
                    j += 1;
                }
            }
        }
        s
    }
}

/// Training settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrainParams {
    /// Branching factor.
    pub k: usize,
    /// Levels below the root (the words are at most this deep).
    pub levels: usize,
    pub seed: u64,
    /// k-majority iterations per node at most (it usually settles in fewer).
    pub max_iterations: usize,
}

impl Default for TrainParams {
    fn default() -> Self {
        Self { k: 10, levels: 4, seed: 1, max_iterations: 10 }
    }
}

/// The vocabulary tree (see the module docs).
#[derive(Debug, Clone, PartialEq)]
pub struct Vocabulary {
    k: usize,
    levels: usize,
    documents: u32,
    /// Per node, BFS order; node 0 is the root.
    descriptors: Vec<Descriptor>,
    first_child: Vec<u32>,
    child_count: Vec<u8>,
    depth: Vec<u8>,
    /// Word id of each leaf, `u32::MAX` for inner nodes.
    word_of_node: Vec<u32>,
    /// Per word.
    idf: Vec<f32>,
}

impl Vocabulary {
    /// Trains a vocabulary on the descriptors of `documents` (one entry per training keyframe).
    pub fn train(documents: &[Vec<Descriptor>], params: &TrainParams) -> Result<Vocabulary, VocabError> {
        if !(2..=MAX_K).contains(&params.k) {
            return Err(VocabError::Params(format!("k must be 2..={MAX_K}, got {}", params.k)));
        }
        if !(1..=MAX_LEVELS).contains(&params.levels) {
            return Err(VocabError::Params(format!("levels must be 1..={MAX_LEVELS}, got {}", params.levels)));
        }
        let used = documents.iter().filter(|d| !d.is_empty()).count();
        if used < 2 {
            return Err(VocabError::TooFewDocuments(used));
        }
        let all: Vec<Descriptor> = documents.iter().flatten().copied().collect();
        let mut rng = ChaCha8Rng::seed_from_u64(params.seed);
        let mut v = Vocabulary {
            k: params.k,
            levels: params.levels,
            documents: u32::try_from(used).unwrap_or(u32::MAX),
            descriptors: vec![[0; 32]],
            first_child: vec![0],
            child_count: vec![0],
            depth: vec![0],
            word_of_node: Vec::new(),
            idf: Vec::new(),
        };
        // FIFO processing keeps the children of successive parents contiguous and in BFS order.
        let mut queue = std::collections::VecDeque::new();
        queue.push_back((0usize, (0..all.len() as u32).collect::<Vec<u32>>()));
        while let Some((node, members)) = queue.pop_front() {
            if usize::from(v.depth[node]) >= params.levels {
                continue;
            }
            let clusters = k_majority(&all, &members, params.k, params.max_iterations, &mut rng);
            if clusters.len() < 2 {
                continue;
            }
            v.first_child[node] = v.descriptors.len() as u32;
            v.child_count[node] = clusters.len() as u8;
            let depth = v.depth[node] + 1;
            for (centre, cluster) in clusters {
                let child = v.descriptors.len();
                v.descriptors.push(centre);
                v.first_child.push(0);
                v.child_count.push(0);
                v.depth.push(depth);
                let first = all[cluster[0] as usize];
                if cluster.iter().any(|&i| all[i as usize] != first) {
                    queue.push_back((child, cluster));
                }
            }
        }
        if v.child_count[0] == 0 {
            return Err(VocabError::Params("the descriptors are all equal: nothing to split into words".into()));
        }
        v.number_words();
        // Document frequencies.
        let mut df = vec![0u32; v.idf.len()];
        let mut seen = vec![u32::MAX; v.idf.len()];
        for (d, doc) in documents.iter().enumerate() {
            for desc in doc {
                let w = v.word(desc) as usize;
                if seen[w] != d as u32 {
                    seen[w] = d as u32;
                    df[w] += 1;
                }
            }
        }
        let n = f64::from(v.documents);
        for (w, &count) in df.iter().enumerate() {
            v.idf[w] = if count == 0 { n.ln() as f32 } else { (n / f64::from(count)).ln() as f32 };
        }
        Ok(v)
    }

    fn number_words(&mut self) {
        let mut words = 0u32;
        self.word_of_node = self
            .child_count
            .iter()
            .map(|&c| {
                if c == 0 {
                    words += 1;
                    words - 1
                } else {
                    u32::MAX
                }
            })
            .collect();
        self.idf = vec![0.0; words as usize];
    }

    pub fn k(&self) -> usize {
        self.k
    }

    pub fn levels(&self) -> usize {
        self.levels
    }

    pub fn num_words(&self) -> usize {
        self.idf.len()
    }

    pub fn num_nodes(&self) -> usize {
        self.descriptors.len()
    }

    pub fn training_documents(&self) -> u32 {
        self.documents
    }

    pub fn idf(&self, word: u32) -> f32 {
        self.idf.get(word as usize).copied().unwrap_or(0.0)
    }

    /// Descends from the root to a leaf, calling `visit(node)` at every node below the root.
    fn descend(&self, d: &Descriptor, mut visit: impl FnMut(usize)) -> usize {
        let mut node = 0usize;
        while self.child_count[node] > 0 {
            let first = self.first_child[node] as usize;
            let mut best = first;
            let mut best_d = u32::MAX;
            for c in first..first + usize::from(self.child_count[node]) {
                let dist = hamming(d, &self.descriptors[c]);
                if dist < best_d {
                    best_d = dist;
                    best = c;
                }
            }
            node = best;
            visit(node);
        }
        node
    }

    /// The word of one descriptor.
    pub fn word(&self, d: &Descriptor) -> u32 {
        self.word_of_node[self.descend(d, |_| {})]
    }

    /// The tf-idf bag-of-words vector of a keyframe's descriptors.
    pub fn transform(&self, descriptors: &[Descriptor]) -> BowVector {
        self.transform_with_nodes(descriptors, 0).0
    }

    /// [`Vocabulary::transform`] plus, per descriptor, the node at depth `level` (1 = the root's children)
    /// on its path, or its leaf when the path ends above that depth. Features of two keyframes can then be
    /// matched within equal nodes only, as DBoW2's direct index does. Level 0 gives the root (node 0) for all.
    pub fn transform_with_nodes(&self, descriptors: &[Descriptor], level: usize) -> (BowVector, Vec<u32>) {
        let mut weights: Vec<(u32, f32)> = Vec::with_capacity(descriptors.len());
        let mut nodes = Vec::with_capacity(descriptors.len());
        for d in descriptors {
            let mut at_level = 0usize;
            let leaf = self.descend(d, |n| {
                if usize::from(self.depth[n]) <= level {
                    at_level = n;
                }
            });
            nodes.push(at_level as u32);
            let w = self.word_of_node[leaf];
            weights.push((w, self.idf[w as usize]));
        }
        weights.sort_unstable_by_key(|&(w, _)| w);
        let mut merged: Vec<(u32, f32)> = Vec::with_capacity(weights.len());
        for (w, x) in weights {
            match merged.last_mut() {
                Some(last) if last.0 == w => last.1 += x,
                _ => merged.push((w, x)),
            }
        }
        let total: f32 = merged.iter().map(|&(_, x)| x).sum();
        if total > 0.0 {
            merged.retain(|&(_, x)| x > 0.0);
            for e in &mut merged {
                e.1 /= total;
            }
        } else {
            merged.clear();
        }
        (BowVector(merged), nodes)
    }

    /// The file image (see the module docs).
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut out = Vec::with_capacity(HEADER_LEN + self.num_nodes() * 37 + 8);
        out.extend_from_slice(&VOCAB_MAGIC);
        out.extend_from_slice(&VOCAB_VERSION.to_le_bytes());
        out.extend_from_slice(&(self.k as u16).to_le_bytes());
        out.extend_from_slice(&(self.levels as u16).to_le_bytes());
        out.extend_from_slice(&(self.num_nodes() as u32).to_le_bytes());
        out.extend_from_slice(&self.documents.to_le_bytes());
        for n in 0..self.num_nodes() {
            out.push(self.child_count[n]);
            out.extend_from_slice(&self.descriptors[n]);
            if self.child_count[n] == 0 {
                out.extend_from_slice(&self.idf[self.word_of_node[n] as usize].to_le_bytes());
            }
        }
        let sum = fnv1a64(&out);
        out.extend_from_slice(&sum.to_le_bytes());
        out
    }

    /// Parses a file image, checking magic, version, checksum and the tree's structure.
    pub fn from_bytes(bytes: &[u8]) -> Result<Vocabulary, VocabError> {
        if bytes.len() < 4 || bytes[..4] != VOCAB_MAGIC {
            return Err(VocabError::BadMagic);
        }
        if bytes.len() < HEADER_LEN + 8 {
            return Err(VocabError::Truncated(format!(
                "{} bytes, the header alone takes {}",
                bytes.len(),
                HEADER_LEN + 8
            )));
        }
        let u16_at = |o: usize| u16::from_le_bytes([bytes[o], bytes[o + 1]]);
        let u32_at = |o: usize| u32::from_le_bytes([bytes[o], bytes[o + 1], bytes[o + 2], bytes[o + 3]]);
        let version = u16_at(4);
        if version != VOCAB_VERSION {
            return Err(VocabError::Version(version));
        }
        let (k, levels) = (usize::from(u16_at(6)), usize::from(u16_at(8)));
        let count = u32_at(10) as usize;
        let documents = u32_at(14);
        if !(2..=MAX_K).contains(&k) || !(1..=MAX_LEVELS).contains(&levels) {
            return Err(VocabError::Corrupt(format!("k = {k}, levels = {levels}")));
        }
        // The largest complete tree bounds the node count before anything is allocated.
        let max_nodes: usize = (0..=levels).map(|l| k.pow(l as u32)).sum();
        if count == 0 || count > max_nodes {
            return Err(VocabError::Corrupt(format!("{count} nodes for k = {k}, levels = {levels}")));
        }
        let body = &bytes[..bytes.len() - 8];
        let stored = u64::from_le_bytes(std::array::from_fn(|j| bytes[bytes.len() - 8 + j]));
        let mut v = Vocabulary {
            k,
            levels,
            documents,
            descriptors: Vec::with_capacity(count),
            first_child: Vec::with_capacity(count),
            child_count: Vec::with_capacity(count),
            depth: vec![0; count],
            word_of_node: Vec::new(),
            idf: Vec::new(),
        };
        let mut idf = Vec::new();
        let mut o = HEADER_LEN;
        let truncated = |n: usize| VocabError::Truncated(format!("file ends inside node {n} of {count}"));
        for n in 0..count {
            if o + 33 > body.len() {
                return Err(truncated(n));
            }
            let c = body[o];
            v.child_count.push(c);
            v.descriptors.push(std::array::from_fn(|j| body[o + 1 + j]));
            o += 33;
            if c == 0 {
                if o + 4 > body.len() {
                    return Err(truncated(n));
                }
                idf.push(f32::from_le_bytes([body[o], body[o + 1], body[o + 2], body[o + 3]]));
                o += 4;
            }
        }
        if o != body.len() {
            // A file cut short loses its real checksum, so the last 8 bytes read are node data.
            let found = fnv1a64(body);
            return if found != stored {
                Err(VocabError::Checksum { found, expected: stored })
            } else {
                Err(VocabError::Corrupt(format!("{} bytes after the last node", body.len() - o)))
            };
        }
        let found = fnv1a64(body);
        if found != stored {
            return Err(VocabError::Checksum { found, expected: stored });
        }
        let mut next = 1usize;
        for n in 0..count {
            let c = usize::from(v.child_count[n]);
            // Leaves keep 0, as training leaves them.
            v.first_child.push(if c == 0 { 0 } else { next as u32 });
            if c > k {
                return Err(VocabError::Corrupt(format!("node {n} has {c} children, k = {k}")));
            }
            if c > 0 && usize::from(v.depth[n]) >= levels {
                return Err(VocabError::Corrupt(format!("node {n} is below the last level")));
            }
            if next + c > count {
                return Err(VocabError::Corrupt(format!("node {n}'s children lie beyond the {count} nodes")));
            }
            for child in next..next + c {
                v.depth[child] = v.depth[n] + 1;
            }
            next += c;
        }
        if next != count {
            return Err(VocabError::Corrupt(format!("{} nodes are nobody's child", count - next)));
        }
        if count == 1 {
            return Err(VocabError::Corrupt("the root has no children".into()));
        }
        if let Some(w) = idf.iter().position(|x| !(x.is_finite() && *x >= 0.0)) {
            return Err(VocabError::Corrupt(format!("word {w} has weight {}", idf[w])));
        }
        v.number_words();
        v.idf = idf;
        Ok(v)
    }

    pub fn save(&self, path: &Path) -> Result<(), VocabError> {
        std::fs::write(path, self.to_bytes()).map_err(|source| VocabError::Io { path: path.to_path_buf(), source })
    }

    pub fn load(path: &Path) -> Result<Vocabulary, VocabError> {
        let bytes = std::fs::read(path).map_err(|source| VocabError::Io { path: path.to_path_buf(), source })?;
        Self::from_bytes(&bytes)
    }
}

fn fnv1a64(bytes: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for &b in bytes {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    h
}

/// Bitwise majority of `members` (a bit is set when more than half the members have it).
fn majority(all: &[Descriptor], members: &[u32]) -> Descriptor {
    let mut counts = [0u32; 256];
    for &i in members {
        let d = &all[i as usize];
        for (byte, &b) in d.iter().enumerate() {
            for bit in 0..8 {
                counts[byte * 8 + bit] += u32::from((b >> bit) & 1);
            }
        }
    }
    let half = members.len() as u32;
    std::array::from_fn(|byte| {
        (0..8).fold(0u8, |acc, bit| if 2 * counts[byte * 8 + bit] > half { acc | (1 << bit) } else { acc })
    })
}

/// Splits `members` into at most `k` non-empty clusters; returns `(centre, members)` per cluster.
fn k_majority(
    all: &[Descriptor],
    members: &[u32],
    k: usize,
    max_iterations: usize,
    rng: &mut ChaCha8Rng,
) -> Vec<(Descriptor, Vec<u32>)> {
    // k-means++ seeding with squared Hamming distances.
    let mut centres: Vec<Descriptor> = vec![all[members[rng.random_range(0..members.len())] as usize]];
    let mut nearest: Vec<u32> = members.iter().map(|&i| hamming(&all[i as usize], &centres[0])).collect();
    // Greedy k-means++ (as scikit-learn does it): of a few seeds drawn by squared distance, the one that
    // lowers the potential most; plain k-means++ too often puts two seeds into one tight cluster.
    let trials = 2 + (k as f64).ln() as usize;
    while centres.len() < k {
        let total: f64 = nearest.iter().map(|&d| f64::from(d * d)).sum();
        if total == 0.0 {
            break;
        }
        let mut best: Option<(f64, Descriptor, Vec<u32>)> = None;
        for _ in 0..trials {
            let mut target = rng.random_range(0.0..total);
            let mut pick = members.len() - 1;
            for (j, &d) in nearest.iter().enumerate() {
                target -= f64::from(d * d);
                if target < 0.0 {
                    pick = j;
                    break;
                }
            }
            let c = all[members[pick] as usize];
            let updated: Vec<u32> =
                members.iter().zip(&nearest).map(|(&i, &n)| n.min(hamming(&all[i as usize], &c))).collect();
            let potential: f64 = updated.iter().map(|&d| f64::from(d * d)).sum();
            if best.as_ref().is_none_or(|b| potential < b.0) {
                best = Some((potential, c, updated));
            }
        }
        let Some((_, c, updated)) = best else { break };
        nearest = updated;
        centres.push(c);
    }
    let mut assignment = vec![usize::MAX; members.len()];
    for _ in 0..max_iterations.max(1) {
        let mut changed = false;
        for (j, &i) in members.iter().enumerate() {
            let d = &all[i as usize];
            let mut best = 0;
            let mut best_d = u32::MAX;
            for (c, centre) in centres.iter().enumerate() {
                let dist = hamming(d, centre);
                if dist < best_d {
                    best_d = dist;
                    best = c;
                }
            }
            if assignment[j] != best {
                assignment[j] = best;
                changed = true;
            }
        }
        let mut groups: Vec<Vec<u32>> = vec![Vec::new(); centres.len()];
        for (j, &c) in assignment.iter().enumerate() {
            groups[c].push(members[j]);
        }
        if !changed {
            break;
        }
        // Empty clusters are dropped; indices are then renumbered so the assignment stays valid.
        let mut remap = vec![usize::MAX; centres.len()];
        let mut kept = Vec::with_capacity(centres.len());
        for (c, g) in groups.iter().enumerate() {
            if !g.is_empty() {
                remap[c] = kept.len();
                kept.push(majority(all, g));
            }
        }
        for a in &mut assignment {
            *a = remap[*a];
        }
        centres = kept;
    }
    let mut groups: Vec<Vec<u32>> = vec![Vec::new(); centres.len()];
    for (j, &c) in assignment.iter().enumerate() {
        groups[c].push(members[j]);
    }
    centres.into_iter().zip(groups).filter(|(_, g)| !g.is_empty()).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn l1_score_is_one_for_equal_and_zero_for_disjoint() {
        let a = BowVector(vec![(1, 0.5), (4, 0.5)]);
        let b = BowVector(vec![(2, 0.25), (3, 0.75)]);
        let c = BowVector(vec![(1, 0.25), (3, 0.75)]);
        assert!((a.score(&a) - 1.0).abs() < 1e-6);
        assert_eq!(a.score(&b), 0.0);
        // 1 - |a - c|_1 / 2 = 1 - (0.25 + 0.75 + 0.5) / 2.
        assert!((a.score(&c) - 0.25).abs() < 1e-6);
    }
}
