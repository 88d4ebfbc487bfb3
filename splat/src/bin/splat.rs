//! `splat`: render a Gaussian PLY from camera files, inspect a PLY, list adapters, benchmark.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};
use indicatif::{ProgressBar, ProgressStyle};
use splat::camera::read_cameras;
use splat::gpu::GpuContext;
use splat::render::{RenderOptions, Renderer};

#[derive(Parser)]
#[command(name = "splat", about = "3D Gaussian Splatting on wgpu", version)]
struct Cli {
    /// Adapter to use: index or name substring from `splat adapters` (also SPLAT_ADAPTER).
    #[arg(long, global = true)]
    adapter: Option<String>,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Render RGB (rgb.png), expected depth (depth.exr) and alpha (alpha.exr).
    Render(RenderArgs),
    /// Print a PLY's Gaussian count, SH degree and bounds.
    Info {
        ply: PathBuf,
        /// Print JSON instead of text.
        #[arg(long)]
        json: bool,
    },
    /// List the adapters wgpu can see.
    Adapters,
    /// Time the forward renderer per stage on random scenes; prints a table, writes JSON.
    Bench(BenchArgs),
    /// Time one training iteration (forward, loss, backward, Adam) per stage: on random scenes
    /// (--counts, --size), or on a model of your own seen from a camera (--ply with --camera);
    /// each with the backward's fixed-point sums and with float atomics.
    BenchTrain {
        #[arg(long, value_delimiter = ',', default_values_t = [50_000usize, 200_000])]
        counts: Vec<usize>,
        #[arg(long, default_value = "320x240")]
        size: String,
        /// A Gaussian PLY to time instead of the random scenes (needs --camera).
        #[arg(long, requires = "camera")]
        ply: Option<PathBuf>,
        /// Camera JSON (DESIGN.md "Files"): the first camera of the file is used, at its size.
        #[arg(long, requires = "ply")]
        camera: Option<PathBuf>,
        #[arg(long, default_value_t = 3)]
        frames: usize,
        #[arg(long, default_value = "bench-train.json")]
        json: PathBuf,
    },
}

#[derive(clap::Args)]
struct RenderArgs {
    /// Gaussian scene (INRIA PLY).
    #[arg(long)]
    ply: PathBuf,
    /// Camera JSON: one camera object or a list (DESIGN.md "Files").
    #[arg(long)]
    camera: PathBuf,
    /// Output folder. One camera writes into it directly; a list writes one sub-folder per
    /// camera, named by its "name" (or its index).
    #[arg(long)]
    out: PathBuf,
    /// Background colour r,g,b in [0, 1].
    #[arg(long, value_delimiter = ',', num_args = 3, default_values_t = [0.0, 0.0, 0.0])]
    background: Vec<f32>,
}

#[derive(clap::Args)]
struct BenchArgs {
    /// Image sizes WxH.
    #[arg(long, value_delimiter = ',', default_values_t = ["320x240".to_string(), "640x480".to_string()])]
    sizes: Vec<String>,
    /// Gaussian counts.
    #[arg(long, value_delimiter = ',', default_values_t = [10_000usize, 100_000, 500_000])]
    counts: Vec<usize>,
    /// SH degree of the random scenes.
    #[arg(long, default_value_t = 3)]
    sh_degree: u32,
    /// Timed frames per case (median reported).
    #[arg(long, default_value_t = 5)]
    frames: usize,
    /// Where to write the JSON report.
    #[arg(long, default_value = "bench-splat.json")]
    json: PathBuf,
}

fn main() {
    let cli = Cli::parse();
    if let Err(e) = run(cli) {
        eprintln!("error: {}", splat::errors::one_line(&e));
        std::process::exit(1);
    }
}

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Render(args) => render(cli.adapter.as_deref(), &args),
        Command::Info { ply, json } => info(&ply, json),
        Command::Adapters => {
            for (i, a) in splat::gpu::list_adapters().iter().enumerate() {
                println!("[{i}] {}", splat::gpu::describe(a));
            }
            Ok(())
        }
        Command::Bench(args) => bench(cli.adapter.as_deref(), &args),
        Command::BenchTrain { counts, size, ply, camera, frames, json } => {
            let mut renderer = Renderer::new(GpuContext::new(cli.adapter.as_deref())?);
            let mut results = Vec::new();
            let stages = splat::bench::TRAIN_STAGES;
            println!("adapter: {}\n", renderer.ctx.describe());
            println!("| sums | size | Gaussians | isects | {} | total ms |\n|---|---|---|---|{}---|", stages.join(" | "), "---|".repeat(stages.len()));
            let mut row = |r: splat::bench::TrainStepResult| {
                let ms: Vec<String> = r.stage_ms.iter().map(|(_, v)| format!("{v:.1}")).collect();
                println!("| {} | {}x{} | {} | {} | {} | {:.1} |", r.sums, r.width, r.height, r.gaussians, r.intersections, ms.join(" | "), r.total_ms);
                results.push(r);
            };
            // Both ways of summing the backward's gradients, fixed point (the fit's default) first.
            if let (Some(ply), Some(camera)) = (ply, camera) {
                let g = splat::ply::read_ply(&ply)?;
                let cameras = read_cameras(&camera)?;
                let cam = cameras.first().ok_or_else(|| anyhow::anyhow!("{}: no camera in the file", camera.display()))?.camera();
                for deterministic in [true, false] {
                    row(splat::bench::train_step_on(&mut renderer, &g, &cam, frames.max(1), deterministic)?);
                }
            } else {
                let (w, h) = parse_size(&size)?;
                for n in counts {
                    for deterministic in [true, false] {
                        row(splat::bench::train_step(&mut renderer, w, h, n, frames.max(1), deterministic)?);
                    }
                }
            }
            let text = serde_json::to_string_pretty(&results)?;
            splat::output::write_atomic(&json, |tmp| Ok(std::fs::write(tmp, &text)?))?;
            Ok(())
        }
    }
}

/// Folder name for a camera of a list: its name made safe for a path, else its index.
fn camera_dir(out: &Path, index: usize, name: Option<&str>) -> PathBuf {
    let safe: String = name
        .unwrap_or("")
        .chars()
        .map(|c| if c.is_ascii_alphanumeric() || c == '-' || c == '_' || c == '.' { c } else { '_' })
        .collect();
    let safe = safe.trim_matches('.');
    out.join(if safe.is_empty() { format!("{index:06}") } else { safe.to_string() })
}

fn render(adapter: Option<&str>, args: &RenderArgs) -> Result<()> {
    // Read and check every input before touching the GPU or the output folder.
    let gaussians = splat::ply::read_ply(&args.ply)?;
    let cameras = read_cameras(&args.camera)?;
    let background: [f32; 3] = args.background.clone().try_into().map_err(|_| anyhow::anyhow!("--background takes r,g,b"))?;
    if background.iter().any(|v| !v.is_finite()) {
        anyhow::bail!("--background must be finite");
    }
    let mut renderer = Renderer::new(GpuContext::new(adapter)?);
    let scene = renderer.upload(&gaussians).with_context(|| format!("uploading {}", args.ply.display()))?;
    let opts = RenderOptions { background };
    let bar = ProgressBar::new(cameras.len() as u64);
    bar.set_style(ProgressStyle::with_template("{bar:40} {pos}/{len} cameras {per_sec} eta {eta}").expect("template"));
    if cameras.len() == 1 {
        bar.set_draw_target(indicatif::ProgressDrawTarget::hidden());
    }
    for (i, rec) in cameras.iter().enumerate() {
        let dir = if cameras.len() == 1 { args.out.clone() } else { camera_dir(&args.out, i, rec.name.as_deref()) };
        let out = renderer.render(&scene, &rec.camera(), &opts)?;
        out.write_dir(&dir)?;
        bar.inc(1);
    }
    bar.finish_and_clear();
    eprintln!("rendered {} camera(s) into {}", cameras.len(), args.out.display());
    Ok(())
}

fn info(path: &Path, json: bool) -> Result<()> {
    let g = splat::ply::read_ply(path)?;
    let (lo, hi) = g.bounds().unwrap_or(([0.0; 3], [0.0; 3]));
    let mean_opacity = g.opacity_logits.iter().map(|&o| splat::gaussians::sigmoid(o) as f64).sum::<f64>() / g.len().max(1) as f64;
    if json {
        let v = serde_json::json!({
            "file": path.display().to_string(),
            "gaussians": g.len(),
            "sh_degree": g.sh_degree,
            "bounds_min": lo,
            "bounds_max": hi,
            "mean_opacity": mean_opacity,
        });
        println!("{}", serde_json::to_string_pretty(&v)?);
    } else {
        println!("file:         {}", path.display());
        println!("gaussians:    {}", g.len());
        println!("sh degree:    {}", g.sh_degree);
        println!("bounds min:   [{:.4}, {:.4}, {:.4}]", lo[0], lo[1], lo[2]);
        println!("bounds max:   [{:.4}, {:.4}, {:.4}]", hi[0], hi[1], hi[2]);
        println!("mean opacity: {mean_opacity:.4}");
    }
    Ok(())
}

fn parse_size(s: &str) -> Result<(u32, u32)> {
    let (w, h) = s.split_once('x').with_context(|| format!("size `{s}` is not WxH"))?;
    Ok((w.parse().with_context(|| format!("size `{s}`"))?, h.parse().with_context(|| format!("size `{s}`"))?))
}

fn bench(adapter: Option<&str>, args: &BenchArgs) -> Result<()> {
    let cfg = splat::bench::BenchConfig {
        sizes: args.sizes.iter().map(|s| parse_size(s)).collect::<Result<_>>()?,
        counts: args.counts.clone(),
        sh_degree: args.sh_degree,
        frames: args.frames.max(1),
    };
    let mut renderer = Renderer::new(GpuContext::new(adapter)?);
    let bar = ProgressBar::new_spinner();
    let report = splat::bench::run(&mut renderer, &cfg, |msg| bar.set_message(msg.to_string()))?;
    bar.finish_and_clear();
    println!("{}", splat::bench::table(&report));
    let json = serde_json::to_string_pretty(&report)?;
    splat::output::write_atomic(&args.json, |tmp| Ok(std::fs::write(tmp, &json)?))?;
    eprintln!("wrote {}", args.json.display());
    Ok(())
}
