//! `synth`: datasets and the procedural scene. Each subcommand lives in `synth::cli::<name>`.

use std::process::ExitCode;

use clap::{Parser, Subcommand};
use synth::cli;

#[derive(Parser)]
#[command(
    name = "synth",
    version,
    about = "GRLoc datasets: inspect 7-Scenes / Cambridge / procedural scenes, generate the built-in scene"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Print what a scene loads as: layout, frames per split, intrinsics, pose source, bounds.
    Info(cli::info::Args),
    /// Generate the built-in procedural scene (7-Scenes layout, or Cambridge with --layout).
    MakeScene(cli::make_scene::Args),
    /// Initial Gaussians from the scene's points (depth or SfM), written as a PLY.
    Init(cli::init::Args),
    /// A split's cameras as a camera file for `splat render`.
    Cameras(cli::cameras::Args),
    /// Fit a 3DGS model (3DGS-MCMC on wgpu) to the training frames; resumes from its checkpoint.
    Fit(cli::fit::Args),
    /// Render the real frames and perturbed novel views (RGB, depth, ray and point maps) into
    /// WebDataset shards; resumes, and can be split over machines (--shard-index/--num-shards).
    Render(cli::render::Args),
    /// Score a Gaussian model on a split: PSNR (plain and colour-corrected), SSIM, depth error.
    Score(cli::score::Args),
    /// Merge the part manifests of a split render into manifest.json and verify every shard.
    Manifest(cli::manifest::Args),
    /// Views per second of `synth render`, rendering and writing timed separately.
    BenchRender(cli::bench_render::Args),
    /// One result table (median cm/deg, recall) from several poses.json files, as Markdown,
    /// JSON and an error CDF PNG.
    Compare(cli::compare::Args),
    /// How near each test frame stands to the cameras trained on (real, and synthetic with
    /// --shards); the nearest trained-on pose as an oracle; methods' errors by coverage.
    Coverage(cli::coverage::Args),
    /// The image-retrieval baseline: each frame takes the pose of the most similar shard image
    /// (tiny-image NCC); poses.json out.
    Retrieve(cli::retrieve::Args),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match &cli.command {
        Command::Info(a) => cli::info::run(a),
        Command::MakeScene(a) => cli::make_scene::run(a),
        Command::Init(a) => cli::init::run(a),
        Command::Cameras(a) => cli::cameras::run(a),
        Command::Fit(a) => cli::fit::run(a),
        Command::Render(a) => cli::render::run(a),
        Command::Manifest(a) => cli::manifest::run(a),
        Command::Score(a) => cli::score::run(a),
        Command::BenchRender(a) => cli::bench_render::run(a),
        Command::Compare(a) => cli::compare::run(a),
        Command::Coverage(a) => cli::coverage::run(a),
        Command::Retrieve(a) => cli::retrieve::run(a),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {}", splat::errors::one_line(&e));
            ExitCode::FAILURE
        }
    }
}
