//! `trainer bench`: the time of one training step (forward, loss, backward, AdamW) and of a
//! batch-1 inference for a backbone on a backend, on synthetic inputs of the training shape.
//! Prints a table and writes JSON (`--json`).
use std::path::PathBuf;
use std::time::Instant;

use anyhow::Result;
use burn::module::Module;
use burn::optim::AdamWConfig;
use glam::{DMat4, DQuat, DVec3};
use rand::{Rng, SeedableRng};
use serde::Serialize;
use splat::camera::Camera;
use synth::shard::Domain;

use crate::backend::BackendKind;
use crate::data::{self, Item, SceneNorm};
use crate::model::{NetConfig, Variant};
use crate::train;

#[derive(Clone, Debug, clap::Args)]
pub struct BenchArgs {
    #[arg(long, default_value = "nano")]
    pub backbone: String,
    #[arg(long, value_enum, default_value = "grloc")]
    pub variant: Variant,
    #[arg(long, value_enum, default_value = "flex")]
    pub backend: BackendKind,
    #[arg(long, default_value_t = 256)]
    pub width: usize,
    #[arg(long, default_value_t = 192)]
    pub height: usize,
    #[arg(long, default_value_t = 16)]
    pub grid: usize,
    /// Training batch (synthetic + real halves).
    #[arg(long, default_value_t = 8)]
    pub batch_size: usize,
    /// Timed repetitions after the warm-up ones.
    #[arg(long, default_value_t = 5)]
    pub reps: usize,
    #[arg(long, default_value_t = 2)]
    pub warmup: usize,
    /// Data-parallel workers as `trainer fit --devices` (flex: CPU threads; wgpu: GPUs).
    #[arg(long, value_delimiter = ',')]
    pub devices: Vec<usize>,
    #[arg(long)]
    pub json: Option<PathBuf>,
}

#[derive(Serialize)]
struct BenchResult {
    backbone: String,
    variant: String,
    backend: String,
    devices: usize,
    width: usize,
    height: usize,
    batch_size: usize,
    params: usize,
    first_step_s: f64,
    train_step_ms: f64,
    infer_batch1_ms: f64,
}

/// Random images with the poses' ground truth (values are irrelevant to the timing).
fn synthetic_items(n: usize, width: usize, height: usize, grid: usize, norm: &SceneNorm) -> Vec<Item> {
    let mut rng = rand_pcg::Pcg64::seed_from_u64(7);
    (0..n)
        .map(|i| {
            let rgb = image::RgbImage::from_fn(width as u32, height as u32, |_, _| image::Rgb([rng.random(), rng.random(), rng.random()]));
            let q = DQuat::from_euler(glam::EulerRot::YXZ, rng.random_range(-1.0..1.0), rng.random_range(-0.3..0.3), 0.0);
            let c2w = DMat4::from_rotation_translation(q, DVec3::new(rng.random_range(-1.0..1.0), 0.0, rng.random_range(-1.0..1.0)));
            let f = width as f64;
            let camera = Camera { c2w, fx: f, fy: f, cx: width as f64 / 2.0, cy: height as f64 / 2.0, width: width as u32, height: height as u32 };
            let domain = if i % 2 == 0 { Domain::Synthetic } else { Domain::Real };
            data::item_from_frame(&format!("bench-{i}"), domain, &rgb, &camera, grid, norm)
        })
        .collect()
}

/// Settings of the timed step that change its values but not its cost: a mid-ramp reversal
/// strength, the post-warm-up exponent, a small learning rate.
const BENCH_GRL_LAMBDA: f32 = 0.5;
const BENCH_LP_EXPONENT: u32 = 2;
const BENCH_LR: f64 = 1e-4;

pub fn run(args: &BenchArgs) -> Result<()> {
    let net_config = NetConfig::new(args.variant, &args.backbone, args.grid, args.width, args.height).map_err(anyhow::Error::msg)?;
    let devices = args.backend.train_devices(&args.devices).map_err(anyhow::Error::msg)?;
    let norm = SceneNorm { centre: [0.0; 3], scale: 1.0 };
    let mut items = synthetic_items(args.batch_size, args.width, args.height, args.grid, &norm);
    items.sort_by_key(|i| i.domain != Domain::Synthetic);
    let net = net_config.init(&devices[0]);
    let params = net.num_params();
    let mut state = train::State::new(net, AdamWConfig::new().init(), &net_config, norm, String::new());
    let (first_step_s, train_step_ms) = time_training(args, &mut state, &items, &devices)?;
    let infer_batch1_ms = time_inference(args, &state, &items[..1], &devices[0]);
    let result = BenchResult {
        backbone: args.backbone.clone(),
        variant: args.variant.as_str().into(),
        backend: format!("{:?}", args.backend).to_lowercase(),
        devices: devices.len(),
        width: args.width,
        height: args.height,
        batch_size: args.batch_size,
        params,
        first_step_s,
        train_step_ms,
        infer_batch1_ms,
    };
    print_table(&result);
    if let Some(path) = &args.json {
        crate::write_file(path, serde_json::to_string_pretty(&result)?.as_bytes())?;
    }
    Ok(())
}

/// The first step's seconds (kernel compilation and tuning included) and the mean
/// milliseconds of a step after the warm-up; `items` are renders first, then photos.
fn time_training(args: &BenchArgs, state: &mut train::State, items: &[Item], devices: &[burn::tensor::Device]) -> Result<(f64, f64)> {
    let n_main = items.iter().filter(|i| i.domain == Domain::Synthetic).count();
    let refs: Vec<&Item> = items.iter().collect();
    let ctx = train::StepContext {
        lambda: BENCH_GRL_LAMBDA,
        grid: args.grid,
        p: BENCH_LP_EXPONENT,
        sw: train::switches(args.variant),
        norm: state.meta.norm,
        domain_weight: Some(train::DEFAULT_DOMAIN_WEIGHT),
        domain_lr_mult: train::DEFAULT_DOMAIN_LR_MULT,
        drop_seed: 0,
    };
    let mut step = || train::optimisation_step(state, &refs, n_main, devices, BENCH_LR, &ctx).map(|_| ());
    let t0 = Instant::now();
    step()?;
    let first_step_s = t0.elapsed().as_secs_f64();
    for _ in 1..args.warmup {
        step()?;
    }
    let t0 = Instant::now();
    for _ in 0..args.reps {
        step()?;
    }
    Ok((first_step_s, t0.elapsed().as_secs_f64() * 1e3 / args.reps.max(1) as f64))
}

/// Mean milliseconds of one batch-1 prediction after the warm-up.
fn time_inference(args: &BenchArgs, state: &train::State, one: &[Item], device: &burn::tensor::Device) -> f64 {
    let infer_device = device.clone().without_autodiff();
    let net = state.net.valid();
    for _ in 0..args.warmup {
        crate::eval::predict(&net, one, &state.meta.norm, 1, &infer_device);
    }
    let t0 = Instant::now();
    for _ in 0..args.reps {
        crate::eval::predict(&net, one, &state.meta.norm, 1, &infer_device);
    }
    t0.elapsed().as_secs_f64() * 1e3 / args.reps.max(1) as f64
}

fn print_table(r: &BenchResult) {
    println!("| backbone | variant | backend | workers | input | batch | params | first step s | train step ms | infer b1 ms |");
    println!("|---|---|---|---|---|---|---|---|---|---|");
    println!(
        "| {} | {} | {} | {} | {}x{} | {} | {} | {:.2} | {:.1} | {:.1} |",
        r.backbone, r.variant, r.backend, r.devices, r.width, r.height, r.batch_size, r.params, r.first_step_s, r.train_step_ms, r.infer_batch1_ms
    );
}
