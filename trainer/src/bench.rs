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

pub fn run(args: &BenchArgs) -> Result<()> {
    let net_config = NetConfig::new(args.variant, &args.backbone, args.grid, args.width, args.height).map_err(anyhow::Error::msg)?;
    let devices = args.backend.train_devices(&args.devices).map_err(anyhow::Error::msg)?;
    let device = devices[0].clone();
    let norm = SceneNorm { centre: [0.0; 3], scale: 1.0 };
    let mut items = synthetic_items(args.batch_size, args.width, args.height, args.grid, &norm);
    items.sort_by_key(|i| i.domain != Domain::Synthetic);
    let n_main = items.iter().filter(|i| i.domain == Domain::Synthetic).count();
    let refs: Vec<&Item> = items.iter().collect();
    let net = net_config.init(&device);
    let params = net.num_params();
    let mut state = train::State::new(net, AdamWConfig::new().init(), &net_config, norm, String::new());
    let ctx = train::StepContext { lambda: 0.5, grid: args.grid, p: 2, sw: train::switches(args.variant), norm, domain_weight: Some(train::DEFAULT_DOMAIN_WEIGHT), domain_lr_mult: train::DEFAULT_DOMAIN_LR_MULT, drop_seed: 0 };
    let step = |state: &mut train::State| train::optimisation_step(state, &refs, n_main, &devices, 1e-4, &ctx).map(|_| ());
    let t0 = Instant::now();
    step(&mut state)?;
    let first_step_s = t0.elapsed().as_secs_f64();
    for _ in 1..args.warmup {
        step(&mut state)?;
    }
    let t0 = Instant::now();
    for _ in 0..args.reps {
        step(&mut state)?;
    }
    let train_step_ms = t0.elapsed().as_secs_f64() * 1e3 / args.reps.max(1) as f64;

    let infer_device = device.clone().without_autodiff();
    let infer_net = state.net.valid();
    let one = &items[..1];
    for _ in 0..args.warmup {
        crate::eval::predict(&infer_net, one, &norm, 1, &infer_device);
    }
    let t0 = Instant::now();
    for _ in 0..args.reps {
        crate::eval::predict(&infer_net, one, &norm, 1, &infer_device);
    }
    let infer_batch1_ms = t0.elapsed().as_secs_f64() * 1e3 / args.reps.max(1) as f64;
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
    println!("| backbone | variant | backend | workers | input | batch | params | first step s | train step ms | infer b1 ms |");
    println!("|---|---|---|---|---|---|---|---|---|---|");
    println!(
        "| {} | {} | {} | {} | {}x{} | {} | {} | {:.2} | {:.1} | {:.1} |",
        result.backbone, result.variant, result.backend, result.devices, result.width, result.height, result.batch_size, result.params, result.first_step_s, result.train_step_ms, result.infer_batch1_ms
    );
    if let Some(path) = &args.json {
        crate::write_file(path, serde_json::to_string_pretty(&result)?.as_bytes())?;
    }
    Ok(())
}
