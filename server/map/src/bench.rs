//! Mapping speed at fleet scale (issue 8 target: loop query at most 5 ms and incremental optimisation at
//! most 50 ms at 5000 keyframes), measured on the [`crate::synthetic`] fleet; `af-server map-bench` runs it.
//!
//! [`run`] builds a map of `keyframes` keyframes by feeding a [`Mapper`] the way the live server does
//! (interleaved robots, an optimisation every [`OPTIMISE_EVERY`] keyframes): several robots with unknown
//! starts walk random routes on a lattice of streets in one world, so they revisit their own places (loops)
//! and each other's (merges). At that size it measures
//! - the loop query: the database query with its candidate grouping for one new keyframe (place recognition
//!   without verification), over fresh keyframes of another robot walking the same world; the BoW
//!   transform before it is timed apart;
//! - the geometric verification of one candidate pair (the candidates the queries returned);
//! - one incremental [`Mapper::optimise`] after adding a keyframe that closed a loop in the graph (warm
//!   start, the map's own robot continuing its walk), on the held factor extended by the new keyframes, and
//!   as the baseline of the same run the same optimisation factorising the whole graph every time;
//! - the full GNC re-judging every loop ([`Mapper::optimise_full`], what every optimisation did before the
//!   incremental scheme), as the baseline.
//!
//! Wall-clock times, and the thread's CPU time where Linux reports it (`/proc/thread-self/schedstat`): on
//! a loaded machine the two differ.

use std::fmt;
use std::sync::Arc;
use std::time::Instant;

use af_common::protocol::Keyframe;
use nalgebra::{Isometry3, Vector3};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::config::MapperConfig;
use crate::mapper::{MapError, Mapper};
use crate::snapshot::LoopStatus;
use crate::synthetic::{self, Noise, Run};
use crate::verify::{View, verify};
use crate::vocab::{Descriptor, TrainParams, VocabError, Vocabulary};

/// Timings of one series of incremental optimisations.
#[derive(Default)]
struct OptimiseSamples {
    ms: Vec<f64>,
    cpu: Vec<f64>,
    again_ms: Vec<f64>,
    iterations: usize,
    fallbacks: usize,
}

impl OptimiseSamples {
    /// Mean thread CPU time, when every sample had one.
    fn cpu_mean(&self) -> Option<f64> {
        (self.cpu.len() == self.ms.len() && !self.cpu.is_empty())
            .then(|| self.cpu.iter().sum::<f64>() / self.cpu.len() as f64)
    }
}

/// Keyframes between two optimisations while the map is built.
pub const OPTIMISE_EVERY: usize = 50;

#[derive(Debug, thiserror::Error)]
pub enum BenchError {
    #[error(transparent)]
    Map(#[from] MapError),
    #[error(transparent)]
    Vocab(#[from] VocabError),
    #[error("bad parameters: {0}")]
    Params(String),
}

#[derive(Debug, Clone, PartialEq)]
pub struct BenchParams {
    /// Keyframes in the map when the measurements start.
    pub keyframes: usize,
    pub seed: u64,
    pub robots: usize,
    /// Fresh keyframes queried for the loop query.
    pub queries: usize,
    /// Incremental optimisations measured.
    pub repetitions: usize,
}

impl Default for BenchParams {
    fn default() -> Self {
        Self { keyframes: 5000, seed: 1, robots: 4, queries: 200, repetitions: 20 }
    }
}

/// Mean and 95th percentile, milliseconds.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Timing {
    pub mean_ms: f64,
    pub p95_ms: f64,
    pub samples: usize,
}

impl Timing {
    fn of(mut ms: Vec<f64>) -> Timing {
        if ms.is_empty() {
            return Timing::default();
        }
        ms.sort_by(f64::total_cmp);
        let n = ms.len();
        let p95 = ms[((0.95 * n as f64).ceil() as usize).clamp(1, n) - 1];
        Timing { mean_ms: ms.iter().sum::<f64>() / n as f64, p95_ms: p95, samples: n }
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct BenchResult {
    pub keyframes: usize,
    /// Loop edges in the graph (accepted) when the measurements start, and loops found in all.
    pub loops: usize,
    pub loops_found: usize,
    pub merged_maps: usize,
    pub maps: usize,
    pub bow: Timing,
    pub query: Timing,
    /// Candidates per query, on average.
    pub candidates_per_query: f64,
    pub verify: Timing,
    pub verified: usize,
    pub optimise: Timing,
    /// The optimisation repeated right after each measured one (no new keyframe).
    pub optimise_unchanged: Timing,
    /// The baseline of the same run: the incremental optimisation factorising the whole graph every time
    /// (`graph.incremental_extension = 0`), over the keyframes after the measured ones.
    pub optimise_factorised: Timing,
    pub optimise_factorised_cpu_ms: Option<f64>,
    /// Thread CPU time of the incremental optimisations (mean, ms), when measurable.
    pub optimise_cpu_ms: Option<f64>,
    /// Incremental optimisations measured that fell back to the full GNC.
    pub optimise_full_fallbacks: usize,
    pub optimise_iterations_mean: f64,
    pub cold_optimise_ms: f64,
    pub cold_optimise_cpu_ms: Option<f64>,
    pub cold_iterations: usize,
    pub build_s: f64,
    pub build_cpu_s: Option<f64>,
}

impl fmt::Display for BenchResult {
    /// The one-line summary of `af-server map-bench`.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "map-bench keyframes={} loops={} query_ms_mean={:.3} query_ms_p95={:.3} verify_ms_mean={:.3} \
             optimise_ms_mean={:.2} optimise_ms_p95={:.2} factorised_ms_mean={:.2} factorised_ms_p95={:.2} \
             optimise_ratio={:.3} cold_optimise_ms={:.2} build_s={:.1}",
            self.keyframes,
            self.loops,
            self.query.mean_ms,
            self.query.p95_ms,
            self.verify.mean_ms,
            self.optimise.mean_ms,
            self.optimise.p95_ms,
            self.optimise_factorised.mean_ms,
            self.optimise_factorised.p95_ms,
            self.optimise.mean_ms / self.optimise_factorised.mean_ms,
            self.cold_optimise_ms,
            self.build_s
        )
    }
}

impl BenchResult {
    /// The context line: sizes, sample counts, CPU times.
    pub fn context(&self) -> String {
        let cpu = |x: Option<f64>| x.map_or("n/a".to_string(), |v| format!("{v:.2}"));
        format!(
            "map-bench context: maps={} merged_maps={} loops_found={} bow_ms_mean={:.3} queries={} \
             candidates_per_query={:.2} verified_pairs={}/{} optimise_samples={} optimise_iterations_mean={:.1} \
             optimise_unchanged_ms_mean={:.2} optimise_unchanged_ms_p95={:.2} optimise_full_fallbacks={} optimise_cpu_ms_mean={} factorised_cpu_ms_mean={} cold_iterations={} cold_optimise_cpu_ms={} \
             build_cpu_s={}",
            self.maps,
            self.merged_maps,
            self.loops_found,
            self.bow.mean_ms,
            self.query.samples,
            self.candidates_per_query,
            self.verified,
            self.verify.samples,
            self.optimise.samples,
            self.optimise_iterations_mean,
            self.optimise_unchanged.mean_ms,
            self.optimise_unchanged.p95_ms,
            self.optimise_full_fallbacks,
            cpu(self.optimise_cpu_ms),
            cpu(self.optimise_factorised_cpu_ms),
            self.cold_iterations,
            cpu(self.cold_optimise_cpu_ms),
            cpu(self.build_cpu_s),
        )
    }
}

/// CPU time of the calling thread, nanoseconds (Linux).
fn thread_cpu_ns() -> Option<u64> {
    let s = std::fs::read_to_string("/proc/thread-self/schedstat").ok()?;
    s.split_whitespace().next()?.parse().ok()
}

fn cpu_ms(start: Option<u64>) -> Option<f64> {
    Some((thread_cpu_ns()? - start?) as f64 * 1e-6)
}

/// Street spacing of the lattice, metres.
const SPACING: f64 = 6.0;
/// Keyframe spacing along a street (metres) and largest turn between keyframes (radians).
const STEP: f64 = 0.3;
const TURN_DEG: f64 = 15.0;

/// Ground truth of a random walk of at least `count` keyframes on a `nodes x nodes` lattice of streets.
fn walk(nodes: i64, count: usize, rng: &mut ChaCha8Rng) -> Vec<Isometry3<f64>> {
    let mut at = [rng.random_range(0..nodes), rng.random_range(0..nodes)];
    let mut waypoints = vec![[at[0] as f64 * SPACING, at[1] as f64 * SPACING]];
    let mut from: Option<[i64; 2]> = None;
    // A street is about SPACING / STEP keyframes; turns add some.
    let streets = count / (SPACING / STEP) as usize + 2;
    for _ in 0..streets {
        let mut next: Vec<[i64; 2]> = [[1, 0], [-1, 0], [0, 1], [0, -1]]
            .iter()
            .map(|d| [at[0] + d[0], at[1] + d[1]])
            .filter(|p| (0..nodes).contains(&p[0]) && (0..nodes).contains(&p[1]))
            .collect();
        // No U-turns where the lattice allows: a robot walks on.
        if next.len() > 1 {
            next.retain(|p| Some(*p) != from);
        }
        let n = next[rng.random_range(0..next.len())];
        from = Some(at);
        at = n;
        waypoints.push([at[0] as f64 * SPACING, at[1] as f64 * SPACING]);
    }
    let mut gt = synthetic::path(&waypoints, 1.0, STEP, TURN_DEG.to_radians());
    gt.truncate(count);
    gt
}

/// Features with a point: descriptors, points and vocabulary nodes, as the mapper keeps them.
fn view_parts(kf: &Keyframe, vocab: &Vocabulary, level: usize) -> (Vec<Descriptor>, Vec<Vector3<f64>>, Vec<u32>) {
    let all: Vec<Descriptor> = kf.features.iter().map(|f| f.descriptor).collect();
    let (_, all_nodes) = vocab.transform_with_nodes(&all, level);
    let (mut d, mut p, mut n) = (Vec::new(), Vec::new(), Vec::new());
    for (i, f) in kf.features.iter().enumerate() {
        if let Some(x) = f.point_cam(&kf.camera)
            && x.iter().all(|v| v.is_finite())
            && x.z > 0.0
        {
            d.push(f.descriptor);
            p.push(x);
            n.push(all_nodes[i]);
        }
    }
    (d, p, n)
}

/// Builds the map and measures (see the module docs). `progress` receives a line now and then.
pub fn run(params: &BenchParams, progress: &mut dyn FnMut(&str)) -> Result<BenchResult, BenchError> {
    if params.keyframes < 100 || params.robots == 0 || params.queries == 0 || params.repetitions == 0 {
        return Err(BenchError::Params("need at least 100 keyframes, one robot, one query and one repetition".into()));
    }
    let build_start = Instant::now();
    let build_cpu = thread_cpu_ns();
    let mut rng = ChaCha8Rng::seed_from_u64(params.seed);
    // A lattice with room for repeated visits: about 150 keyframes of street per lattice node.
    let nodes = ((params.keyframes as f64 / 150.0).sqrt().ceil() as i64).clamp(3, 12);
    let extent = (nodes - 1) as f64 * SPACING;
    // The density of the tests' world (about 24 landmarks per cubic metre).
    let (lo, hi) = ([-4.0, -4.0, 0.0], [extent + 4.0, extent + 4.0, 2.5]);
    let volume = (hi[0] - lo[0]) * (hi[1] - lo[1]) * (hi[2] - lo[2]);
    let world = synthetic::world(params.seed, lo, hi, (volume * 24.0) as usize, None);
    let noise = Noise { odom_rotation: 0.2f64.to_radians(), ..Noise::default() };
    // Robot 0 walks on after the measured map (the incremental optimisations); robot "query" is never fed.
    let per_robot = params.keyframes / params.robots;
    let tail = 20 * params.repetitions.max(10);
    let mut runs: Vec<Run> = Vec::new();
    for r in 0..params.robots {
        let count = per_robot + if r == 0 { params.keyframes - per_robot * params.robots + tail } else { 0 };
        let gt = walk(nodes, count, &mut rng);
        let seed = params.seed.wrapping_mul(1000).wrapping_add(r as u64 + 1);
        runs.push(synthetic::simulate(&format!("r{r}"), &world, gt, 0.1 * r as f64, 0.5, &noise, seed));
    }
    let query_gt = walk(nodes, params.queries, &mut rng);
    let query = synthetic::simulate(
        "query",
        &world,
        query_gt,
        0.0,
        0.5,
        &noise,
        params.seed.wrapping_mul(1000).wrapping_add(999),
    );
    progress(&format!(
        "simulated {} robots on a {nodes}x{nodes} lattice ({} landmarks) in {:.1} s",
        params.robots,
        world.points.len(),
        build_start.elapsed().as_secs_f64()
    ));

    // Vocabulary from keyframes spread over the fleet.
    let all: Vec<&Keyframe> = runs.iter().flat_map(|r| r.keyframes.iter().map(|(_, kf)| kf)).collect();
    let stride = (all.len() / 150).max(1);
    let docs: Vec<Vec<Descriptor>> =
        all.iter().step_by(stride).map(|kf| kf.features.iter().map(|f| f.descriptor).collect()).collect();
    let vocab = Arc::new(Vocabulary::train(&docs, &TrainParams::default())?);
    progress(&format!(
        "vocabulary of {} words from {} keyframes after {:.1} s",
        vocab.num_words(),
        docs.len(),
        build_start.elapsed().as_secs_f64()
    ));

    let config = MapperConfig::default();
    let level = config.verify.match_level;
    let mut mapper = Mapper::new(config.clone(), vocab.clone())?;
    for r in &runs {
        mapper.add_robot(&r.robot, &r.hello, None)?;
    }
    // Feed order: stamp order over the first `keyframes` keyframes of the fleet (robot 0's tail held back).
    let mut order = synthetic::interleave(&runs);
    let fed_of = |r: usize| {
        if r == 0 { runs[0].keyframes.len() - tail } else { runs[r].keyframes.len() }
    };
    order.retain(|&(r, k)| k < fed_of(r));
    for (i, &(r, k)) in order.iter().enumerate() {
        let (id, kf) = &runs[r].keyframes[k];
        mapper.add_keyframe(&runs[r].robot, *id, kf)?;
        if i % OPTIMISE_EVERY == OPTIMISE_EVERY - 1 {
            mapper.optimise()?;
        }
        if i % 1000 == 999 {
            progress(&format!(
                "{} keyframes, {} loops after {:.1} s",
                i + 1,
                mapper.loops().len(),
                build_start.elapsed().as_secs_f64()
            ));
        }
    }
    mapper.optimise()?;
    let build_s = build_start.elapsed().as_secs_f64();
    let build_cpu_s = cpu_ms(build_cpu).map(|ms| ms * 1e-3);
    let loops = mapper.loops();
    let accepted = loops.iter().filter(|l| l.status == LoopStatus::Accepted).count();
    let merged = mapper.merged_maps();
    let maps: usize = merged.iter().map(|m| m.len()).sum();

    // (a) Loop query on a copy of the database (queries update its consistency state, not its size).
    let mut db = mapper.database().clone();
    let query_map = u32::MAX;
    let (mut bow_ms, mut query_ms) = (Vec::new(), Vec::new());
    let mut pairs = Vec::new();
    let mut candidates = 0usize;
    let mut prev = None;
    for (i, (_, kf)) in query.keyframes.iter().enumerate() {
        let descriptors: Vec<Descriptor> = kf.features.iter().map(|f| f.descriptor).collect();
        let t = Instant::now();
        let (bow, _) = vocab.transform_with_nodes(&descriptors, level);
        bow_ms.push(t.elapsed().as_secs_f64() * 1e3);
        let t = Instant::now();
        let found = db.query(query_map, i as u32, &bow, prev.as_ref());
        query_ms.push(t.elapsed().as_secs_f64() * 1e3);
        candidates += found.len();
        if let Some(c) = found.first() {
            pairs.push((i, c.id as usize));
        }
        prev = Some(bow);
    }

    // (b) Verification of the first candidate of each query that had one: the candidate with its stored
    // temporal neighbours, as the mapper verifies.
    let mut verify_ms = Vec::new();
    let mut verified = 0usize;
    let n = config.verify.neighbours as usize;
    for &(q, cand) in &pairs {
        let Some(&(r, k)) = order.get(cand) else {
            continue;
        };
        let qv = view_parts(&query.keyframes[q].1, &vocab, level);
        let c_inv = runs[r].keyframes[k].1.t_odom_cam.inverse();
        let lo = k.saturating_sub(n);
        let hi = (k + n).min(fed_of(r) - 1);
        let parts: Vec<(Isometry3<f64>, _)> = (lo..=hi)
            .map(|j| {
                let kf = &runs[r].keyframes[j].1;
                (c_inv * kf.t_odom_cam, view_parts(kf, &vocab, level))
            })
            .collect();
        let views: Vec<(Isometry3<f64>, View)> =
            parts.iter().map(|(t, (d, p, nd))| (*t, View { descriptors: d, points: p, nodes: Some(nd) })).collect();
        let q_view = View { descriptors: &qv.0, points: &qv.1, nodes: Some(&qv.2) };
        let t = Instant::now();
        let ok = verify(&q_view, &views, &config.verify, (q as u64) << 32 | cand as u64).is_ok();
        verify_ms.push(t.elapsed().as_secs_f64() * 1e3);
        verified += usize::from(ok);
    }

    // (c) Incremental optimisation after a keyframe that put a loop edge into the graph. Every tail
    // keyframe is optimised after (as the live server would); only those with a new loop edge are timed:
    // first with the configured extension of the held factor, then, as the baseline of the same run, with
    // a factorisation on every optimisation (robot 0 walking on).
    let extension = config.graph.incremental_extension;
    let mut tail_keyframes = fed_of(0)..runs[0].keyframes.len();
    let mut phase = |mapper: &mut Mapper, samples: &mut OptimiseSamples| -> Result<(), BenchError> {
        for k in tail_keyframes.by_ref() {
            if samples.ms.len() >= params.repetitions {
                break;
            }
            let edges = mapper.graph().num_edges();
            let (id, kf) = &runs[0].keyframes[k];
            mapper.add_keyframe(&runs[0].robot, *id, kf)?;
            // One odometry edge per keyframe; more edges are loops.
            let new_loop = mapper.graph().num_edges() > edges + 1;
            let cpu = thread_cpu_ns();
            let t = Instant::now();
            let report = mapper.optimise()?;
            if new_loop {
                samples.ms.push(t.elapsed().as_secs_f64() * 1e3);
                if let Some(c) = cpu_ms(cpu) {
                    samples.cpu.push(c);
                }
                samples.iterations += report.iterations;
                samples.fallbacks += usize::from(report.full_gnc);
                // The same solve again, no new keyframe.
                let t = Instant::now();
                mapper.optimise()?;
                samples.again_ms.push(t.elapsed().as_secs_f64() * 1e3);
            }
        }
        Ok(())
    };
    let mut extended = OptimiseSamples::default();
    phase(&mut mapper, &mut extended)?;
    let mut factorised = OptimiseSamples::default();
    mapper.set_incremental_extension(0);
    phase(&mut mapper, &mut factorised)?;
    mapper.set_incremental_extension(extension);
    let optimise_cpu_ms = extended.cpu_mean();

    // (d) The full GNC (every loop re-judged) at the same size.
    let cpu = thread_cpu_ns();
    let t = Instant::now();
    let cold = mapper.optimise_full()?;
    let cold_optimise_ms = t.elapsed().as_secs_f64() * 1e3;
    let cold_optimise_cpu_ms = cpu_ms(cpu);

    let samples = extended.ms.len().max(1) as f64;
    Ok(BenchResult {
        keyframes: order.len(),
        loops: accepted,
        loops_found: loops.len(),
        merged_maps: merged.len(),
        maps,
        bow: Timing::of(bow_ms),
        query: Timing::of(query_ms),
        candidates_per_query: candidates as f64 / query.keyframes.len() as f64,
        verify: Timing::of(verify_ms),
        verified,
        optimise_cpu_ms,
        optimise_full_fallbacks: extended.fallbacks,
        optimise_iterations_mean: extended.iterations as f64 / samples,
        optimise: Timing::of(extended.ms),
        optimise_unchanged: Timing::of(extended.again_ms),
        optimise_factorised_cpu_ms: factorised.cpu_mean(),
        optimise_factorised: Timing::of(factorised.ms),
        cold_optimise_ms,
        cold_optimise_cpu_ms,
        cold_iterations: cold.iterations,
        build_s,
        build_cpu_s,
    })
}
