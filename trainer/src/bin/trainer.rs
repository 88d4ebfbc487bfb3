//! `trainer`: train the GRLoc network on `synth render`'s shards, evaluate it, measure it.
use std::process::ExitCode;

use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(name = "trainer", version, about = "GRLoc: train on shards, evaluate on a dataset split, benchmark")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Train a network on a shard directory; resumes from OUT/checkpoint.
    Fit(trainer::train::FitArgs),
    /// Poses for a dataset split from a checkpoint: poses.json, table, error CDF PNG.
    Eval(trainer::eval::EvalArgs),
    /// Poses for the samples of a shard folder (`synth render --around test`: renders at the
    /// test poses), scored as `eval` scores a split.
    EvalShards(trainer::eval::EvalShardsArgs),
    /// Poses for query photos without ground truth (a list with their cameras): poses.json
    /// for `refine --queries`.
    Localize(trainer::localize::LocalizeArgs),
    /// The paper's ablation table on one scene: every variant trained and evaluated alike.
    Ablate(trainer::ablate::AblateArgs),
    /// Training-step time and batch-1 inference latency of a backbone on a backend.
    Bench(trainer::bench::BenchArgs),
    /// Whether each branch's global feature still tells photos from renders: a linear probe
    /// (cross-validated by pose) and the network's own domain classifier.
    ProbeDomain(trainer::probe::ProbeArgs),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match &cli.command {
        Command::Fit(a) => trainer::train::run(a),
        Command::Eval(a) => trainer::eval::run(a),
        Command::EvalShards(a) => trainer::eval::run_shards(a),
        Command::Localize(a) => trainer::localize::run(a),
        Command::Bench(a) => trainer::bench::run(a),
        Command::Ablate(a) => trainer::ablate::run(a),
        Command::ProbeDomain(a) => trainer::probe::run(a),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {}", splat::errors::one_line(&e));
            ExitCode::FAILURE
        }
    }
}
