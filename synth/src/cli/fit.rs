//! `synth fit`: fit a 3DGS model of a scene (3DGS-MCMC, `splat::fit::run`) from its training
//! frames, starting from `synth init`'s Gaussians. Writes into `--out`:
//! `scene.ply` (atomically, at the end), `report.json` (held-out PSNR/SSIM/depth error, time,
//! loss curve), `curve.png` (the loss against the step), `renders/*.png` (render | ground
//! truth for a few test views) and
//! `checkpoint/` (model, Adam moments, step; a rerun resumes from it).

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use serde::{Deserialize, Serialize};
use splat::fit::adam::{AdamConfig, ParamGroup};
use splat::fit::loss::LossConfig;
use splat::fit::mcmc::McmcConfig;
use splat::fit::run::{check_capacity, fit, scene_scale, Checkpoint, FitConfig, FitEvent, FitOutcome, TrainView};
use splat::gpu::GpuContext;
use splat::output::write_atomic;
use splat::render::Renderer;

use super::score::{evaluate, registered_depth, ViewScores};
use crate::dataset::{DatasetArgs, Frame, Split};
use crate::init::{dataset_points, gaussians_from_points, InitConfig};

/// Default steps on a CPU (lavapipe): a tenth of gsplat's 30k, the schedule scaled with it.
pub const DEFAULT_ITERS: u32 = 3_000;
/// Default Gaussian budget on a CPU.
pub const DEFAULT_CAP_MAX: usize = 100_000;
/// Steps between progress-log lines (each reads the loss back, a GPU sync).
const LOG_EVERY: u32 = 25;

#[derive(Clone, Debug, clap::Args)]
pub struct Args {
    #[command(flatten)]
    pub dataset: DatasetArgs,
    /// Output folder.
    #[arg(long)]
    pub out: PathBuf,
    /// Optimisation steps (the MCMC schedule scales with them).
    #[arg(long, default_value_t = DEFAULT_ITERS)]
    pub iters: u32,
    /// Most Gaussians MCMC growth may reach.
    #[arg(long, default_value_t = DEFAULT_CAP_MAX)]
    pub cap_max: usize,
    /// Initial Gaussians (a PLY); by default `synth init`'s, capped at --cap-max / 2.
    #[arg(long)]
    pub init: Option<PathBuf>,
    /// SH degree of a model initialised here.
    #[arg(long, default_value_t = 3)]
    pub sh_degree: u32,
    /// Depth L1 weight where the dataset has depth registered to the colour camera
    /// (procedural scene); 0 turns it off.
    #[arg(long, default_value_t = splat::fit::loss::DEPTH_LAMBDA)]
    pub depth_lambda: f32,
    /// Evaluate on every n-th test frame.
    #[arg(long, default_value_t = 5)]
    pub test_every: usize,
    /// Steps between checkpoints; one is also written at the last step, so a rerun of a
    /// finished fit only rewrites its outputs.
    #[arg(long, default_value_t = 500)]
    pub checkpoint_every: u32,
    /// Seed of the image order, relocation sampling and noise.
    #[arg(long, default_value_t = 42)]
    pub seed: u64,
    /// Start afresh even where OUT/checkpoint holds this run's checkpoint (a rebuilt program
    /// resumes otherwise); it is replaced at the first checkpoint.
    #[arg(long)]
    pub restart: bool,
    /// Sum the backward's per-pixel gradients with float atomics (gsplat's way) instead of
    /// fixed point: faster, but two runs of the same fit then differ from the first steps,
    /// and MCMC's sampling carries the difference on (splat::backward).
    #[arg(long)]
    pub float_atomics: bool,
    /// Adapter (index or name substring).
    #[arg(long)]
    pub adapter: Option<String>,
}

/// What identifies a run, so that a checkpoint is only resumed by the same run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
struct RunKey {
    scene: String,
    iters: u32,
    cap_max: usize,
    seed: u64,
    sh_degree: u32,
    depth_lambda: f32,
    /// sha256 of `--init`'s PLY (its content, not its path: a PLY rewritten in place is
    /// another start), and how many training views the dataset options selected (a changed
    /// stride is another run too).
    init_sha256: Option<String>,
    train_views: usize,
    /// `--float-atomics` (absent in checkpoints of earlier builds, which had only those).
    #[serde(default)]
    float_atomics: bool,
}

#[derive(Serialize, Deserialize)]
struct CheckpointFile {
    key: RunKey,
    state: Checkpoint,
}

#[derive(Serialize)]
struct Report {
    scene: String,
    iters: u32,
    steps_run_now: u32,
    seconds: f64,
    seconds_per_step: f64,
    gaussians: usize,
    adapter: String,
    /// Held-out scores (every `--test-every`-th test frame) at the top level: `views`, `psnr`,
    /// `psnr_color_corrected` (see `synth score`), `ssim`, `depth_median_abs_error_m`.
    #[serde(flatten)]
    test: ViewScores,
    /// The same on every k-th training frame (about as many as test views).
    train: ViewScores,
    curve: Vec<(u32, f64)>,
}

fn train_view(frame: &Frame, with_depth: bool) -> Result<TrainView> {
    let rgb = frame.load_rgb()?;
    let rgb: Vec<f32> = rgb.as_raw().iter().map(|&v| v as f32 / 255.0).collect();
    let depth = if with_depth { frame.load_depth()?.map(|d| d.metres) } else { None };
    Ok(TrainView { name: frame.name.clone(), camera: frame.camera, rgb, depth })
}

fn checkpoint_dir(out: &Path) -> PathBuf {
    out.join("checkpoint")
}

fn save_checkpoint(out: &Path, key: &RunKey, c: &Checkpoint) -> Result<()> {
    let dir = checkpoint_dir(out);
    std::fs::create_dir_all(&dir)?;
    splat::ply::write_ply(&dir.join("model.ply"), &c.gaussians)?;
    let mut moments = Vec::new();
    for (m1, m2) in &c.moments {
        moments.extend_from_slice(bytemuck::cast_slice::<f32, u8>(m1));
        moments.extend_from_slice(bytemuck::cast_slice::<f32, u8>(m2));
    }
    write_atomic(&dir.join("adam.bin"), |tmp| Ok(std::fs::write(tmp, &moments)?))?;
    // state.json last: it names a complete checkpoint.
    let json = serde_json::to_string(&CheckpointFile { key: key.clone(), state: c.clone() })?;
    write_atomic(&dir.join("state.json"), |tmp| Ok(std::fs::write(tmp, &json)?))
}

fn load_checkpoint(out: &Path, key: &RunKey) -> Result<Option<Checkpoint>> {
    let dir = checkpoint_dir(out);
    let state = dir.join("state.json");
    if !state.exists() {
        return Ok(None);
    }
    let text = std::fs::read_to_string(&state).with_context(|| format!("reading {}", state.display()))?;
    let file: CheckpointFile = match serde_json::from_str(&text) {
        Ok(file) => file,
        // JSON of another shape: a checkpoint of another version of this program.
        Err(e) if serde_json::from_str::<serde_json::Value>(&text).is_ok() => {
            eprintln!("{}: written by another version ({e}); starting afresh", state.display());
            return Ok(None);
        }
        Err(e) => return Err(e).with_context(|| format!("{}: not a checkpoint", state.display())),
    };
    if &file.key != key {
        eprintln!("{}: from another run ({:?}); starting afresh", state.display(), file.key);
        return Ok(None);
    }
    let mut c = file.state;
    c.gaussians = splat::ply::read_ply(&dir.join("model.ply"))?;
    let bytes = std::fs::read(dir.join("adam.bin")).with_context(|| format!("reading {}", dir.join("adam.bin").display()))?;
    let floats: Vec<f32> = bytes.chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect();
    let n = c.gaussians.len();
    let mut at = 0;
    for group in ParamGroup::ALL {
        let len = n * group.stride(c.gaussians.sh_degree);
        anyhow::ensure!(at + 2 * len <= floats.len(), "{}: truncated", dir.join("adam.bin").display());
        c.moments.push((floats[at..at + len].to_vec(), floats[at + len..at + 2 * len].to_vec()));
        at += 2 * len;
    }
    Ok(Some(c))
}

/// The fit's stages: inputs (the views, the start model and the adapter's capacity, all
/// checked before the output folder exists), the checkpoint of an earlier run, the fit, then
/// the model and the report.
pub fn run(args: &Args) -> Result<()> {
    let ds = args.dataset.open()?;
    let with_depth = registered_depth(&ds) && args.depth_lambda > 0.0;
    let train: Vec<TrainView> = ds.frames(Split::Train).iter().map(|f| train_view(f, with_depth)).collect::<Result<_>>()?;
    let init = start_model(args, &ds)?;
    // After the start model: a missing or corrupt --init fails there, with the PLY reader's error.
    let key = run_key(args, &ds)?;
    // A cap beyond the adapter fails here, before the output folder exists.
    let mut renderer = Renderer::new(GpuContext::new(args.adapter.as_deref())?);
    check_capacity(&renderer.ctx, args.cap_max.max(init.len()), init.sh_degree, !args.float_atomics)?;
    std::fs::create_dir_all(&args.out).with_context(|| format!("creating {}", args.out.display()))?;
    let resume = if args.restart { restart(&args.out) } else { load_checkpoint(&args.out, &key)? };
    if let Some(c) = &resume {
        eprintln!("resuming {} at step {}", args.out.display(), c.step);
    }
    let cfg = fit_config(args, &train, with_depth);
    let outcome = fit_with_progress(args, &key, &mut renderer, init, &train, &cfg, resume)?;
    splat::ply::write_ply(&args.out.join("scene.ply"), &outcome.gaussians)?;
    write_report(args, &ds, &mut renderer, outcome)
}

/// `--restart`: no checkpoint to resume (said when one is there).
fn restart(out: &Path) -> Option<Checkpoint> {
    let state = checkpoint_dir(out).join("state.json");
    if state.exists() {
        eprintln!("{}: --restart: starting afresh", state.display());
    }
    None
}

fn run_key(args: &Args, ds: &crate::dataset::Dataset) -> Result<RunKey> {
    let init_sha256 = args.init.as_deref().map(crate::shard::sha256_file).transpose()?;
    Ok(RunKey {
        scene: ds.name.clone(),
        iters: args.iters,
        cap_max: args.cap_max,
        seed: args.seed,
        sh_degree: args.sh_degree,
        depth_lambda: args.depth_lambda,
        init_sha256,
        train_views: ds.frames(Split::Train).len(),
        float_atomics: args.float_atomics,
    })
}

/// `--init`'s Gaussians, or `synth init`'s from the dataset's points (at most half the cap).
fn start_model(args: &Args, ds: &crate::dataset::Dataset) -> Result<splat::gaussians::Gaussians> {
    match &args.init {
        Some(p) => Ok(splat::ply::read_ply(p)?),
        None => {
            let cfg = InitConfig { max_points: (args.cap_max / 2).max(1), sh_degree: args.sh_degree, seed: args.seed, ..Default::default() };
            gaussians_from_points(dataset_points(ds, &cfg)?, &cfg)
        }
    }
}

/// The fit's settings from the flags; the rest at their typed defaults.
fn fit_config(args: &Args, train: &[TrainView], with_depth: bool) -> FitConfig {
    let cameras: Vec<_> = train.iter().map(|v| v.camera).collect();
    FitConfig {
        iters: args.iters,
        mcmc: McmcConfig { cap_max: args.cap_max, seed: args.seed, ..Default::default() },
        loss: LossConfig { lambda_depth: if with_depth { args.depth_lambda } else { 0.0 }, ..Default::default() },
        adam: AdamConfig { scene_scale: scene_scale(&cameras), total_steps: args.iters, ..Default::default() },
        background: [0.0; 3],
        log_every: LOG_EVERY,
        checkpoint_every: args.checkpoint_every,
        seed: args.seed,
        deterministic: !args.float_atomics,
    }
}

/// Runs the fit with a progress bar (log lines without a terminal), saving its checkpoints.
fn fit_with_progress(
    args: &Args,
    key: &RunKey,
    renderer: &mut Renderer,
    init: splat::gaussians::Gaussians,
    train: &[TrainView],
    cfg: &FitConfig,
    resume: Option<Checkpoint>,
) -> Result<FitOutcome> {
    let bar = ProgressBar::new(args.iters as u64);
    bar.set_style(ProgressStyle::with_template("{bar:30} {pos}/{len} {per_sec} eta {eta} {msg}").expect("template"));
    bar.set_position(resume.as_ref().map_or(0, |c| c.step) as u64);
    let started = std::time::Instant::now();
    let outcome = fit(renderer, init, train, cfg, resume, |event| {
        match event {
            FitEvent::Log { step, loss, l1, ssim, psnr, gaussians, .. } => {
                let msg = format!("loss {loss:.4} (L1 {l1:.4}, SSIM {ssim:.3}) PSNR {psnr:.2} dB, {gaussians} Gaussians");
                if !std::io::IsTerminal::is_terminal(&std::io::stderr()) {
                    eprintln!("step {step}/{}: {msg} ({:.0} s)", args.iters, started.elapsed().as_secs_f64());
                }
                bar.set_message(msg)
            }
            FitEvent::Checkpoint(c) => save_checkpoint(&args.out, key, c)?,
            FitEvent::Step { .. } => bar.inc(1),
        }
        Ok(())
    })?;
    bar.finish_and_clear();
    Ok(outcome)
}

/// Scores the fitted model on the test frames (and as many training frames: a gap between
/// the two tells over-fitting, few views of a region, from under-fitting, too few steps),
/// writes renders, `report.json` and `curve.png`, and prints the scores.
fn write_report(args: &Args, ds: &crate::dataset::Dataset, renderer: &mut Renderer, outcome: FitOutcome) -> Result<()> {
    let scene = renderer.upload(&outcome.gaussians)?;
    let renders = args.out.join("renders");
    std::fs::create_dir_all(&renders)?;
    let registered = registered_depth(ds);
    let test: Vec<&Frame> = ds.frames(Split::Test).iter().step_by(args.test_every.max(1)).collect();
    let test_scores = evaluate(renderer, &scene, &test, registered, Some(&renders))?;
    let train_frames = ds.frames(Split::Train);
    let train_every = train_frames.len().div_ceil(test.len().max(1)).max(1);
    let train_eval: Vec<&Frame> = train_frames.iter().step_by(train_every).collect();
    let train_scores = evaluate(renderer, &scene, &train_eval, registered, None)?;
    let report = Report {
        scene: ds.name.clone(),
        iters: args.iters,
        steps_run_now: outcome.steps_run,
        seconds: outcome.seconds,
        seconds_per_step: outcome.seconds / outcome.steps_run.max(1) as f64,
        gaussians: outcome.gaussians.len(),
        adapter: renderer.ctx.describe(),
        test: test_scores,
        train: train_scores,
        curve: outcome.curve,
    };
    let curve: Vec<(f64, f64)> = report.curve.iter().map(|&(step, loss)| (step as f64, loss)).collect();
    if !curve.is_empty() {
        crate::plots::line_chart_png(&args.out.join("curve.png"), &format!("synth fit {}", ds.name), "loss", &[("loss", curve)], true)?;
    }
    let json = serde_json::to_string_pretty(&report)?;
    write_atomic(&args.out.join("report.json"), |tmp| Ok(std::fs::write(tmp, &json)?))?;
    eprintln!("{}: {} steps in {:.0} s, {} Gaussians", ds.name, outcome.steps_run, outcome.seconds, report.gaussians);
    eprintln!("test frames, {}", report.test);
    eprintln!("training frames, {}", report.train);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use splat::random_scene::{default_camera, random_scene, RandomSceneConfig};

    fn key(depth_lambda: f32) -> RunKey {
        RunKey { scene: "room".into(), iters: 40, cap_max: 64, seed: 7, sh_degree: 1, depth_lambda, init_sha256: None, train_views: 10, float_atomics: false }
    }

    /// A checkpoint is resumed by the run that wrote it, and only by it: a changed loss weight
    /// starts afresh (it would otherwise continue another optimisation).
    #[test]
    fn a_checkpoint_resumes_only_the_run_that_wrote_it() {
        let cfg = RandomSceneConfig { num_gaussians: 16, sh_degree: 1, ..Default::default() };
        let gaussians = random_scene(&cfg, &default_camera(32, 24));
        let moments: Vec<_> = ParamGroup::ALL
            .iter()
            .map(|g| {
                let len = gaussians.len() * g.stride(1);
                ((0..len).map(|i| i as f32).collect(), (0..len).map(|i| 0.5 * i as f32).collect())
            })
            .collect();
        let written = Checkpoint { step: 20, gaussians, moments, curve: vec![(0, 0.5), (10, 0.25)] };
        let out = std::env::temp_dir().join(format!("synth-fit-resume-{}", std::process::id()));
        save_checkpoint(&out, &key(0.5), &written).unwrap();

        let read = load_checkpoint(&out, &key(0.5)).unwrap().expect("same run resumes");
        assert_eq!((read.step, read.curve.clone()), (20, written.curve.clone()));
        assert_eq!(read.moments, written.moments);
        assert_eq!(read.gaussians.means, written.gaussians.means);
        assert!(load_checkpoint(&out, &key(1.0)).unwrap().is_none(), "another depth weight must start afresh");
        let strided = RunKey { train_views: 5, ..key(0.5) };
        assert!(load_checkpoint(&out, &strided).unwrap().is_none(), "other training views must start afresh");
        let other_init = RunKey { init_sha256: Some("ab12".into()), ..key(0.5) };
        assert!(load_checkpoint(&out, &other_init).unwrap().is_none(), "another start model must start afresh");
        // A state.json of another version's shape starts afresh; one that is not JSON is an error.
        let state = checkpoint_dir(&out).join("state.json");
        std::fs::write(&state, r#"{"key": {"scene": "room", "init": null}, "state": {}}"#).unwrap();
        assert!(load_checkpoint(&out, &key(0.5)).unwrap().is_none());
        std::fs::write(&state, "{\"key\": ").unwrap();
        let err = load_checkpoint(&out, &key(0.5)).unwrap_err().to_string();
        assert!(err.contains("state.json") && err.contains("not a checkpoint"), "{err}");
        std::fs::remove_dir_all(&out).unwrap();
    }
}
