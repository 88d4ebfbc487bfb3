//! `trainer fit`: the paper's training (section "Training and Objective Functions").
//!
//! Each epoch runs the synthetic set once in shuffled batches while cycling the (smaller) real
//! set, one real batch beside every synthetic one; both go through one forward. Loss:
//! `w_syn L_syn + w_real L_real + w_domain (L_dom_syn + L_dom_real)` with scale-adaptive term
//! weights, `p = 1` during warm-up and 2 after. The gradient reversal strength follows Ganin &
//! Lempitsky's ramp `2 / (1 + exp(-10 progress)) - 1`. AdamW with a cosine learning-rate decay.
//!
//! Checkpoints (`OUT/checkpoint/`: model, optimizer, `checkpoint.json` with the network config,
//! scene normalisation, loss weights and curve) are written after every epoch by building
//! `checkpoint.tmp/` and renaming it into place, so a kill leaves the previous one whole; a
//! rerun with the same settings resumes after the last finished epoch.
//!
//! Stage by stage: [`args`] (the flags), [`run_key`] (which checkpoint a run may resume),
//! [`epoch`] (the batch, learning-rate and reversal schedules), [`step`] (one optimisation
//! step, data parallel) and [`checkpoint`] (the state between epochs, on disk); this file
//! runs them in order and validates after each epoch.
mod args;
mod checkpoint;
mod epoch;
mod run_key;
mod step;

use std::path::Path;
use std::time::Instant;

use anyhow::{bail, Context, Result};
use burn::module::Module;
use burn::optim::{AdamWConfig, ModuleOptimizer};
use burn::tensor::Device;
use indicatif::{ProgressBar, ProgressStyle};
use synth::shard::Domain;

use crate::data::{self, Item, SceneNorm};
use crate::ema::WeightEma;
use crate::eval;
use crate::model::{GrlocNet, NetConfig};
use checkpoint::{read_meta_of_this_version, save_checkpoint, source_checkpoint, write_curve, OPTIM_FILE};
use epoch::{train_epoch, TrainingSets};
use run_key::{run_key, same_run};

pub use args::*;
pub use checkpoint::{checkpoint_dir, load_model, load_weights, read_meta, CheckpointMeta, CurvePoint, State, CHECKPOINT_JSON, EMA_FILE, MODEL_FILE};
pub use step::{batch_terms, drop_path_seed, optimisation_step, step_lr, switches, StepContext};

/// Validation frames evaluated after each epoch at most.
const MAX_VALIDATION_FRAMES: usize = 64;

pub fn run(args: &FitArgs) -> Result<()> {
    args.check()?;
    let devices = args.backend.train_devices(&args.devices).map_err(anyhow::Error::msg)?;
    if let Some(n) = args.real_per_step {
        let k = devices.len().min(args.batch_size).max(1);
        anyhow::ensure!(n >= 1 && n % k == 0, "--real-per-step {n} must be a positive multiple of the {k} training workers (each takes an equal share)");
    }
    let device = devices[0].clone();
    let (sets, norm) = load_sets(args)?;
    let mut net_config = NetConfig::new(args.variant, &args.backbone, sets.real.grid, sets.real.width, sets.real.height)
        .map_err(|e| anyhow::anyhow!("{}: {e}", args.shards.display()))?;
    net_config.backbone.set_drop_path(args.drop_path).map_err(|e| anyhow::anyhow!("--drop-path: {e}"))?;
    let validation = validation_items(args, &net_config, &norm)?;
    let mut state = resume_or_init(args, &net_config, norm, &device)?;
    let total_steps = sets.steps_per_epoch(args.batch_size) * args.epochs;
    let bar = progress_bar(total_steps as u64, state.meta.step as u64);
    let start = Instant::now();
    let seconds_before = state.meta.curve.last().map_or(0.0, |c| c.seconds);
    for epoch in state.meta.epochs_done..args.epochs {
        let loss = train_epoch(args, &mut state, &sets, epoch, &devices, &bar)?;
        let point = epoch_point(&state, epoch, loss, &validation, &device, seconds_before + start.elapsed().as_secs_f64());
        say(&bar, epoch_line(args, &point));
        state.meta.epochs_done = epoch + 1;
        state.meta.curve.push(point);
        state = save_checkpoint(&args.out, state)?;
        write_curve(&args.out, &state.meta.curve)?;
    }
    bar.finish_and_clear();
    println!("trained {} epochs ({} steps); checkpoint {}", state.meta.epochs_done, state.meta.step, args.out.join("checkpoint").display());
    Ok(())
}

/// The curve point closing `epoch` (0-based): its mean loss and last terms, and the validation
/// medians of the weight average where one is kept (beside the trained weights') or else of
/// the trained weights.
fn epoch_point(state: &State, epoch: usize, loss: (f32, Vec<(String, f32)>), validation: &[Item], device: &Device, seconds: f64) -> CurvePoint {
    let (val_t, val_r) = validate(state.ema.as_ref().map_or(&state.net, |e| &e.net), &state.meta.norm, validation, device);
    let (raw_t, raw_r) = if state.ema.is_some() { validate(&state.net, &state.meta.norm, validation, device) } else { (None, None) };
    CurvePoint {
        epoch: epoch + 1,
        step: state.meta.step,
        loss: loss.0,
        terms: loss.1,
        val_median_t_cm: val_t,
        val_median_r_deg: val_r,
        val_raw_median_t_cm: raw_t,
        val_raw_median_r_deg: raw_r,
        seconds,
    }
}

/// The line an epoch ends with: its loss and validation medians.
fn epoch_line(args: &FitArgs, p: &CurvePoint) -> String {
    let raw_note = p.val_raw_median_t_cm.map(|t| format!(" (weight average; trained weights {t:.2} cm / {:.2} deg)", p.val_raw_median_r_deg.unwrap_or(f64::NAN))).unwrap_or_default();
    let validation = p.val_median_t_cm.map(|t| format!(", validation median {t:.2} cm / {:.2} deg{raw_note}", p.val_median_r_deg.unwrap_or(f64::NAN))).unwrap_or_default();
    format!("epoch {:>3}/{}: loss {:.4}{validation}", p.epoch, args.epochs, p.loss)
}

/// Whether `args.out` holds a finished run of exactly these settings (its checkpoint's run
/// key, and every epoch done): [`run`] would train it no further.
pub fn is_finished(args: &FitArgs) -> Result<bool> {
    let Some(dir) = checkpoint_dir(&args.out)? else { return Ok(false) };
    let Ok(meta) = read_meta(&dir) else { return Ok(false) };
    Ok(meta.epochs_done >= args.epochs && same_run(&meta.run_key, &run_key(args)?, args)?)
}

/// The shards' real and synthetic sets, and the scene normalisation they share.
fn load_sets(args: &FitArgs) -> Result<(TrainingSets, SceneNorm)> {
    synth::shard::manifest::check_training_shards(&args.shards)?;
    let real = data::load_samples(&args.shards, Domain::Real, args.verify)?;
    if real.is_empty() {
        bail!("{}: no real samples (the real training frames are required)", args.shards.display());
    }
    let mut synthetic = data::load_samples(&args.shards, Domain::Synthetic, args.verify)?;
    if args.max_synthetic > 0 {
        synthetic.truncate(args.max_synthetic);
    }
    let norm = SceneNorm::from_centres(data::shard_centres(&real).into_iter().chain(data::shard_centres(&synthetic)));
    let real = data::make_set(&real, &norm).with_context(|| format!("real shards in {}", args.shards.display()))?;
    let synthetic = if synthetic.is_empty() {
        None
    } else {
        let set = data::make_set(&synthetic, &norm).with_context(|| format!("synthetic shards in {}", args.shards.display()))?;
        if (set.width, set.height, set.grid) != (real.width, real.height, real.grid) {
            bail!("{}: synthetic samples are {}x{} (grid {}), real ones {}x{} (grid {})", args.shards.display(), set.width, set.height, set.grid, real.width, real.height, real.grid);
        }
        Some(set)
    };
    Ok((TrainingSets { real, synthetic }, norm))
}

fn validation_items(args: &FitArgs, net: &NetConfig, norm: &SceneNorm) -> Result<Vec<Item>> {
    let Some(scene) = &args.validation.val_scene else { return Ok(Vec::new()) };
    let items = eval::dataset_items(scene, &args.validation.val_data_root, synth::dataset::Split::Test, net, norm)?;
    let every = items.len().div_ceil(MAX_VALIDATION_FRAMES).max(1);
    Ok(items.into_iter().step_by(every).collect())
}

fn optimizer(args: &FitArgs) -> ModuleOptimizer {
    AdamWConfig::new().with_weight_decay(args.weight_decay).init()
}

fn resume_or_init(args: &FitArgs, net_config: &NetConfig, norm: SceneNorm, device: &Device) -> Result<State> {
    let dir = checkpoint_dir(&args.out)?;
    let key = run_key(args)?;
    if let Some(dir) = dir.filter(|dir| !restarted(args, dir)) {
        let Some(meta) = read_meta_of_this_version(&dir)? else {
            return fresh_state(args, net_config, norm, key, device);
        };
        if same_run(&meta.run_key, &key, args)? && meta.net == *net_config {
            let net = load_model(&dir, &meta.net, device)?;
            let optim = optimizer(args).load(dir.join(OPTIM_FILE)).map_err(|e| anyhow::anyhow!("{}: {e}", dir.join(OPTIM_FILE).display()))?;
            let ema = match meta.ema_decay {
                Some(decay) => Some(WeightEma { net: load_weights(&dir.join(EMA_FILE), &dir, &meta.net, device)?.valid(), decay, updates: meta.ema_updates }),
                None => None,
            };
            eprintln!("resuming from {} after epoch {}", dir.display(), meta.epochs_done);
            // A checkpoint keyed by the shards' path is re-keyed by their content from now on.
            let meta = CheckpointMeta { run_key: key, ..meta };
            return Ok(State { net, optim, meta, ema });
        }
        eprintln!("{}: checkpoint of a different run (settings changed): starting afresh", dir.display());
    }
    fresh_state(args, net_config, norm, key, device)
}

/// Whether `--restart` sets the checkpoint in `dir` aside (said once, on stderr).
fn restarted(args: &FitArgs, dir: &Path) -> bool {
    if args.restart {
        eprintln!("{}: --restart: starting afresh", dir.display());
    }
    args.restart
}

/// A new network (from `--pretrained` or `--init-from` where given) and optimizer, keyed `key`.
fn fresh_state(args: &FitArgs, net_config: &NetConfig, norm: SceneNorm, key: String, device: &Device) -> Result<State> {
    device.seed(args.seed);
    let mut net = net_config.init(device);
    if let Some(file) = &args.pretrained {
        net = load_pretrained(net, file)?;
    }
    if let Some(out) = &args.init_from {
        net = init_features_from(net, net_config, out, device)?;
    }
    // The source checkpoint's backbones keep the ids it was saved with: number them again.
    let net = crate::model::param_ids::number_params(net);
    Ok(State::new(net, optimizer(args), net_config, norm, key).with_ema(args.ema_decay))
}

/// `net` with each branch's backbone and neck taken from the checkpoint in `out`, which must
/// hold the same network (variant, backbone, grid and input size).
fn init_features_from(mut net: GrlocNet, config: &NetConfig, out: &Path, device: &Device) -> Result<GrlocNet> {
    let dir = source_checkpoint(out)?;
    let meta = read_meta(&dir)?;
    if meta.net != *config {
        bail!("{}: --init-from needs the same network; it holds {:?}, this run builds {:?}", dir.display(), meta.net, config);
    }
    let source = load_model(&dir, &meta.net, device)?;
    for (branch, from) in net.branches.iter_mut().zip(source.branches) {
        branch.backbone = from.backbone;
        branch.neck = from.neck;
    }
    eprintln!("{}: backbones and necks loaded (heads start afresh)", dir.display());
    Ok(net)
}

/// Loads timm weights into every branch's Swin backbone.
fn load_pretrained(mut net: GrlocNet, file: &Path) -> Result<GrlocNet> {
    for branch in net.branches.iter_mut() {
        let Some(swin) = branch.backbone.swin.take() else { bail!("--pretrained loads Swin-V2 weights; this backbone is a ViT") };
        let (swin, report) = crate::model::weights::load_timm(swin, file)?;
        eprintln!("{}: loaded {} tensors ({} unused in the file)", file.display(), report.loaded, report.unused.len());
        branch.backbone.swin = Some(swin);
    }
    Ok(net)
}

/// Median errors of `net` on the validation items (none without items).
fn validate(net: &GrlocNet, norm: &SceneNorm, items: &[Item], device: &Device) -> (Option<f64>, Option<f64>) {
    if items.is_empty() {
        return (None, None);
    }
    let net = net.valid();
    let poses = eval::predict(&net, items, norm, DEFAULT_BATCH, &device.clone().without_autodiff());
    let errors: Vec<(f64, f64)> = items.iter().zip(&poses).map(|(it, est)| synth::poses::pose_error(est, &it.camera.c2w)).collect();
    let s = synth::poses::summarize(&errors);
    (Some(s.median_t_cm), Some(s.median_r_deg))
}

/// A line above the progress bar, or on stderr when there is no bar (not a terminal).
fn say(bar: &ProgressBar, line: String) {
    if bar.is_hidden() {
        eprintln!("{line}");
    } else {
        bar.println(line);
    }
}

fn progress_bar(total: u64, done: u64) -> ProgressBar {
    let bar = ProgressBar::new(total);
    bar.set_style(ProgressStyle::with_template("{bar:30} {pos}/{len} steps {per_sec} eta {eta} {msg}").expect("valid template"));
    bar.set_position(done);
    if !console_is_tty() {
        bar.set_draw_target(indicatif::ProgressDrawTarget::hidden());
    }
    bar
}

fn console_is_tty() -> bool {
    use std::io::IsTerminal;
    std::io::stderr().is_terminal()
}

#[cfg(test)]
mod tests {
    use super::args::testing::parse;
    use super::*;
    use crate::model::Variant;

    fn flat(t: burn::tensor::Tensor<1>) -> Vec<f32> {
        crate::backend::host_f32(t)
    }

    /// `--init-from` takes each branch's backbone and neck from the checkpoint's network and
    /// keeps this run's fresh heads; another network is refused by name.
    #[test]
    fn init_from_takes_the_backbones_and_necks_and_keeps_fresh_heads() {
        let device = Device::flex();
        let config = NetConfig::new(Variant::Grloc, "nano", 4, 64, 64).unwrap();
        let out = std::env::temp_dir().join(format!("trainer-init-from-{}", std::process::id()));
        std::fs::create_dir_all(&out).unwrap();
        device.seed(1);
        let source = config.init(&device);
        let args = parse(&[]);
        let state = State::new(source.clone(), optimizer(&args), &config, SceneNorm { centre: [0.0; 3], scale: 1.0 }, "source".into());
        save_checkpoint(&out, state).unwrap();
        device.seed(2);
        let fresh = config.init(&device);
        let net = init_features_from(fresh.clone(), &config, &out, &device).unwrap();
        let embed = |n: &GrlocNet, b: usize| flat(n.branches[b].backbone.swin.as_ref().unwrap().patch_embed.proj.weight.val().flatten(0, 3));
        let neck = |n: &GrlocNet, b: usize| flat(n.branches[b].neck.as_ref().unwrap().convs[0].weight.val().flatten(0, 3));
        let domain = |n: &GrlocNet, b: usize| flat(n.branches[b].domain.fc1.weight.val().flatten(0, 1));
        for b in 0..2 {
            assert_eq!(embed(&net, b), embed(&source, b), "branch {b}: backbone");
            assert_eq!(neck(&net, b), neck(&source, b), "branch {b}: neck");
            assert_eq!(domain(&net, b), domain(&fresh, b), "branch {b}: domain classifier");
            assert_ne!(embed(&fresh, b), embed(&source, b), "the two seeds must differ for the test to tell");
        }
        let head = |n: &GrlocNet, b: usize, ray: bool| {
            let br = &n.branches[b];
            let h = if ray { br.ray_head.as_ref() } else { br.point_head.as_ref() };
            flat(h.unwrap().fc3.weight.val().flatten(0, 1))
        };
        assert_eq!(head(&net, 0, true), head(&fresh, 0, true), "ray head");
        assert_eq!(head(&net, 1, false), head(&fresh, 1, false), "point head");
        let apr = NetConfig::new(Variant::Apr, "nano", 4, 64, 64).unwrap();
        let err = init_features_from(apr.init(&device), &apr, &out, &device).unwrap_err().to_string();
        assert!(err.contains("same network") && err.contains("checkpoint"), "{err}");
        std::fs::remove_dir_all(&out).unwrap();
    }
}
