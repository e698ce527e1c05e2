//! `af-server vocab ...`: training the place-recognition vocabulary from recorded keyframe logs.

use std::io::Write;
use std::path::PathBuf;
use std::time::Instant;

use af_common::protocol::Limits;
use af_common::protocol::log::read_log;
use af_map::vocab::{TrainParams, Vocabulary};
use anyhow::Context;
use clap::{Args, Subcommand};

#[derive(Subcommand)]
pub enum VocabCommand {
    /// Train a vocabulary on the ORB descriptors of keyframe logs (one training document per keyframe).
    ///
    /// Prints `vocab words=W nodes=N descriptors=D time_ms=T`.
    Train(TrainArgs),
}

#[derive(Args)]
pub struct TrainArgs {
    /// Keyframe logs (.afkl) recorded by agents.
    #[arg(long, num_args = 1.., required = true)]
    keyframes: Vec<PathBuf>,
    /// Output vocabulary file.
    #[arg(long)]
    out: PathBuf,
    /// Branching factor.
    #[arg(long, default_value_t = 10)]
    k: usize,
    /// Levels below the root (at most k^levels words).
    #[arg(long, default_value_t = 4)]
    levels: usize,
    /// Seed of the k-means++ seeding; the same logs and seed give the same file.
    #[arg(long, default_value_t = 1)]
    seed: u64,
}

pub fn run(command: VocabCommand) -> anyhow::Result<()> {
    match command {
        VocabCommand::Train(args) => train(&args),
    }
}

fn train(args: &TrainArgs) -> anyhow::Result<()> {
    let start = Instant::now();
    let limits = Limits::default();
    let mut docs: Vec<Vec<[u8; 32]>> = Vec::new();
    for path in &args.keyframes {
        let log = read_log(path, &limits).with_context(|| format!("cannot read keyframe log {}", path.display()))?;
        docs.extend(log.keyframes.iter().map(|(_, kf)| kf.features.iter().map(|f| f.descriptor).collect()));
    }
    let descriptors: usize = docs.iter().map(Vec::len).sum();
    let params = TrainParams { k: args.k, levels: args.levels, seed: args.seed, ..TrainParams::default() };
    let vocab = Vocabulary::train(&docs, &params).context("cannot train the vocabulary")?;
    vocab.save(&args.out).with_context(|| format!("cannot write {}", args.out.display()))?;
    let mut out = std::io::stdout().lock();
    writeln!(
        out,
        "vocab words={} nodes={} descriptors={descriptors} time_ms={:.0}",
        vocab.num_words(),
        vocab.num_nodes(),
        start.elapsed().as_secs_f64() * 1e3
    )
    .context("cannot write to stdout")?;
    Ok(())
}
