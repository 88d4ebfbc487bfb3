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
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context, Result};
use burn::module::Module;
use burn::module::ParamGroup;
use burn::optim::lr_scheduler::module_lr_scheduler::{ModuleLearningRate, ModuleLrScheduler};
use burn::optim::{AdamWConfig, GradientsAccumulator, GradientsParams, ModuleOptimizer};
use burn::store::ModuleRecord;
use burn::tensor::{Device, Tensor};
use indicatif::{ProgressBar, ProgressStyle};
use rand::seq::SliceRandom;
use rand::SeedableRng;
use serde::{Deserialize, Serialize};
use synth::shard::Domain;

use crate::augment::{self, ColourJitter, RotationJitter};
use crate::backend::BackendKind;
use crate::data::{self, Item, SceneNorm, Set};
use crate::ema::{WeightEma, DEFAULT_EMA_DECAY};
use crate::eval;
use crate::loss::{self, AdaptiveWeights, LossSwitches, Targets, Term};
use crate::model::{GrlocNet, NetConfig, Prediction, Variant};

/// Defaults sized for a CPU (2 cores, the `nano` backbone).
pub const DEFAULT_EPOCHS: usize = 30;
pub const DEFAULT_BATCH: usize = 8;
/// AdamW learning rate of a nano backbone trained from scratch, chosen on a held-out path of
/// the procedural room over {1e-3, 3e-4, 1e-4} and three seeds (BENCHMARKS.md, trainer,
/// "Session 13: the learning rate, chosen on a held-out path"); sessions 1-12 trained at 1e-3.
pub const DEFAULT_LR: f64 = 3e-4;
/// AdamW learning rate of the `apr` variant (one global feature regressed straight to the pose),
/// chosen the same way over {1e-3, 3e-4, 1e-4, 3e-5}: at 1e-3 its loss rose again after the
/// first epochs and it ended no better than the mean-centre predictor.
pub const DEFAULT_APR_LR: f64 = 1e-4;
/// AdamW weight decay (PyTorch's default).
pub const DEFAULT_WEIGHT_DECAY: f32 = 0.01;
/// Share of the epochs trained with `p = 1` before switching to `p = 2` (paper: "warm-up").
pub const DEFAULT_WARMUP_FRACTION: f64 = 0.3;
/// Colour jitter strength (brightness, contrast, saturation) of training images: torchvision
/// `ColorJitter(0.4, 0.4, 0.4)`, the usual setting of pose regressors' appearance augmentation.
pub const DEFAULT_JITTER: f32 = 0.4;
/// White-balance jitter strength (per-channel gains in `[1 - s, 1 + s]`); off by default, as
/// torchvision's `ColorJitter` has none. BENCHMARKS.md, trainer, "Session 27": a 3 % red gain
/// on the test photos moved three networks' median rotation errors by 2.6-4.7 deg.
pub const DEFAULT_WB_JITTER: f32 = 0.0;
/// Rotation augmentation range per axis (degrees); off by default. Measured on the procedural
/// pipeline (BENCHMARKS.md, trainer, "Session 6: perturbation range, rotation augmentation, ..."): +-10 deg (RAP's 7-Scenes rotation noise)
/// on half the items gave 98.4 cm / 22.1 deg against 100.9 cm / 17.9 deg without.
pub const DEFAULT_ROT_AUG_DEG: f64 = 0.0;
/// Share of training items turned by the rotation augmentation (the rest stay as recorded).
pub const DEFAULT_ROT_AUG_PROB: f64 = 0.5;
/// Stochastic-depth rate of the Swin-V2 backbone's last block (timm `drop_path_rate`, rising
/// linearly from 0 at the first block); 0 (off) by default.
pub const DEFAULT_DROP_PATH: f64 = 0.0;
/// `w_domain` of the total loss, applied after the scale-adaptive normalisation (the domain
/// term then weighs as much as each other term). Until session 26 the weight was applied before
/// the normalisation, which divided it out: every run measured until then trained at this
/// effective weight whatever `--domain-weight` said.
pub const DEFAULT_DOMAIN_WEIGHT: f32 = 1.0;
/// Learning-rate multiplier of the domain classifiers: 1, Ganin & Lempitsky's DANN (one rate
/// for the whole network, the GRL's ramp doing the scheduling).
pub const DEFAULT_DOMAIN_LR_MULT: f64 = 1.0;
/// Parameters whose module path holds this are the domain classifiers' (`Branch::domain`; no
/// other module of the network has it in its name: `tests/data_parallel.rs` checks that the
/// multiplier moves those weights and no others).
pub const DOMAIN_PARAM_PATH: &str = "domain";
/// The cosine schedule ends at this fraction of the initial learning rate.
const LR_FINAL_FRACTION: f64 = 0.01;
/// Ganin & Lempitsky's GRL ramp steepness.
const GRL_RAMP: f64 = 10.0;
/// Log-line interval when stderr is not a terminal (no progress bar).
const LOG_EVERY_STEPS: usize = 10;
/// Validation frames evaluated after each epoch at most.
const MAX_VALIDATION_FRAMES: usize = 64;

/// The learning rate a variant trains at when `--lr` is not given.
pub fn default_lr(variant: Variant) -> f64 {
    match variant {
        Variant::Apr => DEFAULT_APR_LR,
        _ => DEFAULT_LR,
    }
}

#[derive(Clone, Debug, clap::Args, Serialize, Deserialize)]
pub struct FitArgs {
    /// Shard directory written by `synth render` (manifest.json, real-*.tar, synthetic-*.tar).
    #[arg(long)]
    pub shards: PathBuf,
    /// Output folder (checkpoint/, curve.png, curve.json).
    #[arg(long)]
    pub out: PathBuf,
    #[arg(long, value_enum, default_value = "grloc")]
    pub variant: Variant,
    /// nano | tiny | base | large | vit-nano | vit-small | vit-base.
    #[arg(long, default_value = "nano")]
    pub backbone: String,
    /// timm safetensors weights for the backbone (Swin-V2 only).
    #[arg(long)]
    pub pretrained: Option<PathBuf>,
    /// A trainer checkpoint (its OUT folder) of the same network, trained on another scene:
    /// each branch's backbone and fusion neck start from its weights; the heads and domain
    /// classifiers, which map features into that scene's frame, start afresh.
    #[arg(long, conflicts_with = "pretrained")]
    #[serde(default)]
    pub init_from: Option<PathBuf>,
    #[arg(long, default_value_t = DEFAULT_EPOCHS)]
    pub epochs: usize,
    #[arg(long, default_value_t = DEFAULT_BATCH)]
    pub batch_size: usize,
    /// AdamW peak learning rate (cosine decay) [default: 3e-4; 1e-4 for `--variant apr`].
    #[arg(long)]
    pub lr: Option<f64>,
    #[arg(long, default_value_t = DEFAULT_WEIGHT_DECAY)]
    pub weight_decay: f32,
    #[arg(long, default_value_t = DEFAULT_WARMUP_FRACTION)]
    pub warmup_fraction: f64,
    /// The paper's `w_domain`: the domain term's weight after the scale-adaptive normalisation
    /// (1: it weighs as much as each other term at the start).
    #[arg(long, default_value_t = DEFAULT_DOMAIN_WEIGHT)]
    pub domain_weight: f32,
    /// Learning-rate multiplier of the domain classifiers (their AdamW step is this many times
    /// the backbone's). A classifier that learns no faster than the features move under the
    /// reversed gradient can collapse to a constant (BENCHMARKS.md, trainer, "Session 26").
    #[arg(long, default_value_t = DEFAULT_DOMAIN_LR_MULT)]
    #[serde(default = "default_domain_lr_mult")]
    pub domain_lr_mult: f64,
    /// Train without the domain classifier (the paper's "W/o DA").
    #[arg(long)]
    pub no_da: bool,
    /// Colour jitter strength of training images (brightness, contrast and saturation factors
    /// uniform in [1 - s, 1 + s], torchvision `ColorJitter` semantics); 0 turns it off.
    #[arg(long, default_value_t = DEFAULT_JITTER)]
    #[serde(default)]
    pub jitter: f32,
    /// White-balance jitter of training images: each channel's gain uniform in [1 - s, 1 + s],
    /// drawn independently (before the colour jitter); 0 turns it off.
    #[arg(long, default_value_t = DEFAULT_WB_JITTER)]
    #[serde(default)]
    pub wb_jitter: f32,
    /// Apply `--wb-jitter` to the real photos only: the renders keep the 3DGS model's one
    /// white balance, which is the same on every path, while each photo path has its own cast.
    #[arg(long, requires = "wb_jitter")]
    #[serde(default)]
    pub wb_jitter_real_only: bool,
    /// Rotation augmentation: turn training items in place by up to this many degrees per axis
    /// (image warped by the rotation homography, targets recomputed exactly); 0 turns it off.
    #[arg(long, default_value_t = DEFAULT_ROT_AUG_DEG)]
    pub rot_aug: f64,
    /// Share of training items the rotation augmentation turns.
    #[arg(long, default_value_t = DEFAULT_ROT_AUG_PROB)]
    pub rot_aug_prob: f64,
    /// Use at most this many synthetic samples (0: all).
    #[arg(long, default_value_t = 0)]
    pub max_synthetic: usize,
    /// Real samples beside each synthetic batch [default: the batch size, one real batch beside
    /// every synthetic one as the paper]. Fewer cycle the real set fewer times per epoch; with
    /// several workers it must be a multiple of their count (each takes an equal share).
    #[arg(long)]
    #[serde(default)]
    pub real_per_step: Option<usize>,
    /// Stochastic depth of the Swin-V2 backbone (timm `drop_path_rate`: the rate of the last
    /// block, rising linearly from 0 at the first; residual branches dropped per sample in
    /// training); 0 turns it off.
    #[arg(long, default_value_t = DEFAULT_DROP_PATH)]
    #[serde(default)]
    pub drop_path: f64,
    /// Decay of an exponential moving average of the weights (e.g. 0.995), which validation and
    /// `trainer eval` then use (`ema.bpk` beside the trained `model.bpk`); 0 (the default) keeps
    /// none.
    #[arg(long, default_value_t = DEFAULT_EMA_DECAY)]
    #[serde(default = "default_ema_decay")]
    pub ema_decay: f64,
    /// Verify shard checksums before training.
    #[arg(long)]
    pub verify: bool,
    /// Start afresh even where OUT/checkpoint holds this run's checkpoint (it is replaced at
    /// the first epoch's end). Without it a rerun resumes.
    #[arg(long)]
    #[serde(default)]
    pub restart: bool,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    #[arg(long, value_enum, default_value = "flex")]
    pub backend: BackendKind,
    /// Data-parallel training: wgpu discrete GPU indexes (`--devices 0,1,2,3`), or on `flex`
    /// one CPU worker thread per entry (`--devices 0,1` uses two cores). Each step's batch is
    /// split between them and their gradients summed on the first. Empty: one device (flex:
    /// one worker per core, up to 4).
    #[arg(long, value_delimiter = ',')]
    #[serde(default)]
    pub devices: Vec<usize>,
    /// Dataset whose test split is the validation set (optional), e.g. the scene folder.
    #[command(flatten)]
    pub validation: ValidationArgs,
}

impl FitArgs {
    /// `--lr`, or the variant's default.
    pub fn peak_lr(&self) -> f64 {
        self.lr.unwrap_or_else(|| default_lr(self.variant))
    }
}

fn default_ema_decay() -> f64 {
    DEFAULT_EMA_DECAY
}

fn default_domain_lr_mult() -> f64 {
    DEFAULT_DOMAIN_LR_MULT
}

/// Every parameter's learning rate this step: `lr`, times `domain_lr_mult` for the domain
/// classifiers'.
pub fn step_lr(lr: f64, domain_lr_mult: f64) -> ModuleLearningRate {
    if domain_lr_mult == 1.0 {
        return lr.into();
    }
    ModuleLrScheduler::new(lr).with_group(ParamGroup::from_predicate(DOMAIN_PARAM_PATH), lr * domain_lr_mult).step()
}

#[derive(Clone, Debug, clap::Args, Serialize, Deserialize)]
pub struct ValidationArgs {
    /// Scene for validation after each epoch (its test split, at most 64 frames).
    #[arg(long)]
    pub val_scene: Option<String>,
    #[arg(long, default_value = "data")]
    pub val_data_root: PathBuf,
}

/// One point of the training curve.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct CurvePoint {
    pub epoch: usize,
    pub step: usize,
    pub loss: f32,
    pub terms: Vec<(String, f32)>,
    pub val_median_t_cm: Option<f64>,
    pub val_median_r_deg: Option<f64>,
    /// The trained (not averaged) weights' validation medians, when an average is kept (the
    /// `val_median_*` fields are then the average's).
    #[serde(default)]
    pub val_raw_median_t_cm: Option<f64>,
    #[serde(default)]
    pub val_raw_median_r_deg: Option<f64>,
    /// Seconds of training (validation included) up to this epoch's end, summed over the
    /// processes that trained the run; an epoch a kill cut short is not counted.
    pub seconds: f64,
}

/// `checkpoint.json`: what a checkpoint needs to be evaluated or resumed.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct CheckpointMeta {
    pub net: NetConfig,
    pub norm: SceneNorm,
    pub epochs_done: usize,
    pub step: usize,
    pub weights: AdaptiveWeights,
    pub curve: Vec<CurvePoint>,
    /// The settings that must match for a resume.
    pub run_key: String,
    /// Decay of the weight average saved as `ema.bpk` (`None`: no average kept). This and
    /// `ema_updates` are copied from [`State::ema`] when the checkpoint is saved; in memory the
    /// average itself is the record.
    #[serde(default)]
    pub ema_decay: Option<f64>,
    /// Updates the average has seen.
    #[serde(default)]
    pub ema_updates: usize,
}

pub const CHECKPOINT_JSON: &str = "checkpoint.json";
pub const MODEL_FILE: &str = "model.bpk";
/// The weight average (same network config as `model.bpk`).
pub const EMA_FILE: &str = "ema.bpk";
const OPTIM_FILE: &str = "optim.bpk";

/// The training state between epochs.
pub struct State {
    pub net: GrlocNet,
    pub optim: ModuleOptimizer,
    pub meta: CheckpointMeta,
    /// The weight average, when one is kept (`--ema-decay` > 0).
    pub ema: Option<WeightEma>,
}

impl State {
    /// A state before the first step (no loss weights, no curve, no weight average).
    pub fn new(net: GrlocNet, optim: ModuleOptimizer, config: &NetConfig, norm: SceneNorm, run_key: String) -> Self {
        let meta = CheckpointMeta { net: config.clone(), norm, epochs_done: 0, step: 0, weights: AdaptiveWeights::default(), curve: Vec::new(), run_key, ema_decay: None, ema_updates: 0 };
        State { net, optim, meta, ema: None }
    }

    /// Keeps an average of the weights from now on (decay 0: none).
    pub fn with_ema(mut self, decay: f64) -> Self {
        self.ema = (decay > 0.0).then(|| WeightEma::new(&self.net, decay));
        self
    }

    /// One optimizer step done: the average takes the new weights in.
    fn stepped(&mut self) {
        self.meta.step += 1;
        if let Some(ema) = &mut self.ema {
            ema.update(&self.net);
        }
    }
}

pub fn run(args: &FitArgs) -> Result<()> {
    anyhow::ensure!(args.jitter.is_finite() && args.jitter >= 0.0, "--jitter {} must be a finite strength >= 0", args.jitter);
    anyhow::ensure!(args.wb_jitter.is_finite() && (0.0..1.0).contains(&args.wb_jitter), "--wb-jitter {} must be a strength in [0, 1)", args.wb_jitter);
    anyhow::ensure!(args.rot_aug.is_finite() && (0.0..90.0).contains(&args.rot_aug), "--rot-aug {} must be an angle in [0, 90) degrees", args.rot_aug);
    anyhow::ensure!((0.0..=1.0).contains(&args.rot_aug_prob), "--rot-aug-prob {} must be a probability in [0, 1]", args.rot_aug_prob);
    anyhow::ensure!(args.drop_path.is_finite() && (0.0..1.0).contains(&args.drop_path), "--drop-path {} must be a rate in [0, 1)", args.drop_path);
    anyhow::ensure!(args.ema_decay.is_finite() && (0.0..1.0).contains(&args.ema_decay), "--ema-decay {} must be in [0, 1) (0: no weight average)", args.ema_decay);
    anyhow::ensure!(args.domain_lr_mult.is_finite() && args.domain_lr_mult > 0.0, "--domain-lr-mult {} must be a positive number", args.domain_lr_mult);
    let devices = args.backend.train_devices(&args.devices).map_err(anyhow::Error::msg)?;
    if let Some(n) = args.real_per_step {
        let k = devices.len().min(args.batch_size).max(1);
        anyhow::ensure!(n >= 1 && n % k == 0, "--real-per-step {n} must be a positive multiple of the {k} training workers (each takes an equal share)");
    }
    let device = devices[0].clone();
    let (real, synthetic, norm) = load_sets(args)?;
    let mut net_config = NetConfig::new(args.variant, &args.backbone, real.grid, real.width, real.height)
        .map_err(|e| anyhow::anyhow!("{}: {e}", args.shards.display()))?;
    net_config.backbone.set_drop_path(args.drop_path).map_err(|e| anyhow::anyhow!("--drop-path: {e}"))?;
    let validation = validation_items(args, &net_config, &norm)?;
    let mut state = resume_or_init(args, &net_config, norm, &device)?;
    let steps_per_epoch = steps_per_epoch(&real, synthetic.as_ref(), args.batch_size);
    let total_steps = steps_per_epoch * args.epochs;
    let bar = progress_bar(total_steps as u64, state.meta.step as u64);
    let start = Instant::now();
    let seconds_before = state.meta.curve.last().map_or(0.0, |c| c.seconds);
    for epoch in state.meta.epochs_done..args.epochs {
        let loss = train_epoch(args, &mut state, &real, synthetic.as_ref(), epoch, total_steps, &devices, &bar)?;
        let (val_t, val_r) = validate(state.ema.as_ref().map_or(&state.net, |e| &e.net), &state.meta.norm, &validation, &device);
        let (raw_t, raw_r) = if state.ema.is_some() { validate(&state.net, &state.meta.norm, &validation, &device) } else { (None, None) };
        let raw_note = raw_t.map(|t| format!(" (weight average; trained weights {t:.2} cm / {:.2} deg)", raw_r.unwrap_or(f64::NAN))).unwrap_or_default();
        say(&bar, format!(
            "epoch {:>3}/{}: loss {:.4}{}",
            epoch + 1,
            args.epochs,
            loss.0,
            val_t.map(|t| format!(", validation median {t:.2} cm / {:.2} deg{raw_note}", val_r.unwrap_or(f64::NAN))).unwrap_or_default()
        ));
        state.meta.epochs_done = epoch + 1;
        state.meta.curve.push(CurvePoint {
            epoch: epoch + 1,
            step: state.meta.step,
            loss: loss.0,
            terms: loss.1,
            val_median_t_cm: val_t,
            val_median_r_deg: val_r,
            val_raw_median_t_cm: raw_t,
            val_raw_median_r_deg: raw_r,
            seconds: seconds_before + start.elapsed().as_secs_f64(),
        });
        state = save_checkpoint(&args.out, state)?;
        write_curve(&args.out, &state.meta.curve)?;
    }
    bar.finish_and_clear();
    println!("trained {} epochs ({} steps); checkpoint {}", state.meta.epochs_done, state.meta.step, args.out.join("checkpoint").display());
    Ok(())
}

/// The settings a checkpoint must share with this run to be resumed: the shards by content
/// (the manifest's [`content_digest`](synth::shard::manifest::Manifest::content_digest)), so
/// the same set under another folder resumes and a re-rendered one does not, then the
/// training settings. Settings added later append to it only when set, so checkpoints
/// written before them still resume.
fn run_key(args: &FitArgs) -> Result<String> {
    let manifest = synth::shard::manifest::read_manifest(&args.shards)?;
    Ok(format!("shards {}|{}", manifest.content_digest(), settings_key(args)?))
}

/// The key of checkpoints written before the shards were keyed by content: the shards'
/// path in place of their digest. Such a checkpoint still resumes from the same path.
fn path_run_key(args: &FitArgs) -> Result<String> {
    Ok(format!("{}|{}", args.shards.display(), settings_key(args)?))
}

/// Whether a checkpoint keyed `stored` belongs to the run of `args`, whose [`run_key`] is
/// `key` (by either key).
fn same_run(stored: &str, key: &str, args: &FitArgs) -> Result<bool> {
    Ok(stored == key || stored == path_run_key(args)?)
}

/// Every setting of [`run_key`] but the shards.
fn settings_key(args: &FitArgs) -> Result<String> {
    let mut key = format!(
        "{}|{}|{}|{}|{}|{}|{}|{}|{}|{}|{}|{}|{}",
        args.variant.as_str(),
        args.backbone,
        args.epochs,
        args.batch_size,
        args.peak_lr(),
        args.warmup_fraction,
        args.domain_weight,
        args.no_da,
        args.max_synthetic,
        args.seed,
        args.jitter,
        args.rot_aug,
        args.rot_aug_prob
    );
    if let Some(n) = args.real_per_step {
        key.push_str(&format!("|real-per-step {n}"));
    }
    if args.drop_path != DEFAULT_DROP_PATH {
        key.push_str(&format!("|drop-path {}", args.drop_path));
    }
    if args.ema_decay > 0.0 {
        key.push_str(&format!("|ema {}", args.ema_decay));
    }
    if args.wb_jitter != DEFAULT_WB_JITTER {
        key.push_str(&format!("|wb-jitter {}", args.wb_jitter));
    }
    if args.wb_jitter_real_only {
        key.push_str("|wb-jitter-real-only");
    }
    if args.domain_lr_mult != DEFAULT_DOMAIN_LR_MULT {
        key.push_str(&format!("|domain-lr-mult {}", args.domain_lr_mult));
    }
    // The start weights by content: another file under the same name is another run.
    if let Some(file) = &args.pretrained {
        key.push_str(&format!("|pretrained {}", synth::shard::sha256_file(file)?));
    }
    if let Some(out) = &args.init_from {
        let dir = source_checkpoint(out)?;
        key.push_str(&format!("|init-from {}", synth::shard::sha256_file(&dir.join(MODEL_FILE))?));
    }
    Ok(key)
}

/// Whether `args.out` holds a finished run of exactly these settings (its checkpoint's run
/// key, and every epoch done): [`run`] would train it no further.
pub fn is_finished(args: &FitArgs) -> Result<bool> {
    let Some(dir) = checkpoint_dir(&args.out)? else { return Ok(false) };
    let Ok(meta) = read_meta(&dir) else { return Ok(false) };
    Ok(meta.epochs_done >= args.epochs && same_run(&meta.run_key, &run_key(args)?, args)?)
}

fn load_sets(args: &FitArgs) -> Result<(Set, Option<Set>, SceneNorm)> {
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
    Ok((real, synthetic, norm))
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

/// The checkpoint's metadata, or `None` (with a message) when it is JSON of another shape: a
/// checkpoint of another version of this program, which a resume replaces. Not JSON: an error.
fn read_meta_of_this_version(dir: &Path) -> Result<Option<CheckpointMeta>> {
    match read_meta(dir) {
        Ok(meta) => Ok(Some(meta)),
        Err(e) => {
            let text = std::fs::read_to_string(dir.join(CHECKPOINT_JSON)).unwrap_or_default();
            if serde_json::from_str::<serde_json::Value>(&text).is_ok() {
                eprintln!("{}: written by another version ({}); starting afresh", dir.display(), splat::errors::one_line(&e));
                Ok(None)
            } else {
                Err(e)
            }
        }
    }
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

/// The checkpoint folder of the trainer run in `out` (`--init-from`).
fn source_checkpoint(out: &Path) -> Result<PathBuf> {
    checkpoint_dir(out)?.with_context(|| format!("{}: --init-from names no trainer checkpoint (no checkpoint/{CHECKPOINT_JSON})", out.display()))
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

fn steps_per_epoch(real: &Set, synthetic: Option<&Set>, batch: usize) -> usize {
    synthetic.map_or(real.items.len(), |s| s.items.len()).div_ceil(batch)
}

/// Which loss groups a variant uses.
pub fn switches(variant: Variant) -> LossSwitches {
    LossSwitches { pose: variant != Variant::GrOnly, geometry: variant != Variant::Apr }
}

/// Loss terms of one domain's slice of a batch.
/// `scale`: the scene normalisation's scale (canonical points are `d_cam / scale`).
pub fn batch_terms(pred: &Prediction, tg: &Targets, grid: usize, p: u32, sw: LossSwitches, scale: f64) -> loss::Terms {
    let mut terms = Vec::new();
    if sw.pose {
        let p_cam = tg.d_cam_bn3.clone().mul_scalar(1.0 / scale);
        let (r, t) = GrlocNet::pose(pred, tg.d_cam_bn3.clone(), p_cam);
        terms.extend(loss::pose_terms(r, t, tg, p));
    }
    if sw.geometry {
        terms.extend(loss::geometry_terms(pred, tg, p));
        terms.extend(loss::regularization_terms(pred, tg, grid, p));
    }
    terms
}

/// The colour jitter of each training item: the renders' differs from the photos' under
/// `--wb-jitter-real-only`.
#[derive(Clone, Copy, Debug, PartialEq)]
struct ItemJitters {
    synthetic: ColourJitter,
    real: ColourJitter,
}

impl ItemJitters {
    fn new(args: &FitArgs) -> Self {
        let real = ColourJitter::uniform(args.jitter).with_white_balance(args.wb_jitter);
        let synthetic = if args.wb_jitter_real_only { real.with_white_balance(0.0) } else { real };
        ItemJitters { synthetic, real }
    }

    fn for_item(&self, is_synthetic: bool) -> &ColourJitter {
        if is_synthetic { &self.synthetic } else { &self.real }
    }

    fn is_identity(&self) -> bool {
        self.synthetic.is_identity() && self.real.is_identity()
    }
}

/// A fresh augmented copy of `item`: turned in place (sometimes), then colour-jittered.
fn augment_item(item: &Item, jitter: &ColourJitter, turn: &RotationJitter, norm: &SceneNorm, rng: &mut impl rand::Rng) -> Item {
    let mut out = match turn.sample(rng) {
        Some(delta_33) => augment::rotated(item, delta_33, norm),
        None => item.clone(),
    };
    if !jitter.is_identity() {
        augment::jitter_normalised(&mut out.image_chw, &jitter.sample(rng));
    }
    out
}

#[allow(clippy::too_many_arguments)]
fn train_epoch(args: &FitArgs, state: &mut State, real: &Set, synthetic: Option<&Set>, epoch: usize, total_steps: usize, devices: &[Device], bar: &ProgressBar) -> Result<(f32, Vec<(String, f32)>)> {
    let mut rng = rand_pcg::Pcg64::seed_from_u64(args.seed.wrapping_add(epoch as u64));
    let mut real_order: Vec<usize> = (0..real.items.len()).collect();
    real_order.shuffle(&mut rng);
    let mut real_cursor = 0;
    let main: Vec<usize> = match synthetic {
        Some(s) => {
            let mut o: Vec<usize> = (0..s.items.len()).collect();
            o.shuffle(&mut rng);
            o
        }
        None => real_order.clone(),
    };
    let p = if (epoch as f64) < args.warmup_fraction * args.epochs as f64 { 1 } else { 2 };
    let norm = state.meta.norm;
    let sw = switches(args.variant);
    let (mut loss_sum, mut count) = (0.0f32, 0usize);
    let mut last_terms = Vec::new();
    let jitters = ItemJitters::new(args);
    let turn = RotationJitter { max_deg: args.rot_aug, prob: args.rot_aug_prob };
    for chunk in main.chunks(args.batch_size) {
        let progress = state.meta.step as f64 / total_steps.max(1) as f64;
        let lambda = (2.0 / (1.0 + (-GRL_RAMP * progress).exp()) - 1.0) as f32;
        let lr = args.peak_lr() * (LR_FINAL_FRACTION + (1.0 - LR_FINAL_FRACTION) * 0.5 * (1.0 + (std::f64::consts::PI * progress).cos()));
        let mut items: Vec<&Item> = Vec::with_capacity(2 * chunk.len());
        let n_main = chunk.len();
        match synthetic {
            Some(s) => {
                items.extend(chunk.iter().map(|&i| &s.items[i]));
                for _ in 0..args.real_per_step.unwrap_or(n_main) {
                    if real_cursor == real_order.len() {
                        real_order.shuffle(&mut rng);
                        real_cursor = 0;
                    }
                    items.push(&real.items[real_order[real_cursor]]);
                    real_cursor += 1;
                }
            }
            None => items.extend(chunk.iter().map(|&i| &real.items[i])),
        }
        let augmented: Vec<Item>;
        let main_is_synthetic = synthetic.is_some();
        if !jitters.is_identity() || !turn.is_identity() {
            augmented = items.iter().enumerate().map(|(i, it)| augment_item(it, jitters.for_item(main_is_synthetic && i < n_main), &turn, &norm, &mut rng)).collect();
            items = augmented.iter().collect();
        }
        let domain_weight = (!args.no_da).then_some(args.domain_weight);
        let drop_seed = drop_path_seed(args.seed, state.meta.step as u64);
        let ctx = StepContext { lambda, grid: real.grid, p, sw, norm, domain_weight, domain_lr_mult: args.domain_lr_mult, drop_seed };
        let (value, logged) = optimisation_step(state, &items, n_main, devices, lr, &ctx)
            .with_context(|| format!("epoch {}, step {}", epoch + 1, state.meta.step))?;
        state.stepped();
        loss_sum += value;
        count += 1;
        last_terms = logged;
        bar.set_message(format!("epoch {} loss {value:.4} p={p}", epoch + 1));
        bar.inc(1);
        if bar.is_hidden() && state.meta.step.is_multiple_of(LOG_EVERY_STEPS) {
            let grl = if args.no_da { "no DA".to_string() } else { format!("grl {lambda:.2}") };
            eprintln!("step {}/{total_steps}: loss {value:.4} (p = {p}, lr {lr:.2e}, {grl})", state.meta.step);
        }
    }
    Ok((loss_sum / count.max(1) as f32, last_terms))
}

/// What one optimisation step needs besides the model and the batch.
#[derive(Clone, Copy, Debug)]
pub struct StepContext {
    /// Gradient reversal strength.
    pub lambda: f32,
    pub grid: usize,
    /// Exponent of the Lp terms (1 in warm-up, then 2).
    pub p: u32,
    pub sw: LossSwitches,
    pub norm: SceneNorm,
    /// `w_domain`; `None` trains without the domain classifier (`--no-da`).
    pub domain_weight: Option<f32>,
    /// `--domain-lr-mult`.
    pub domain_lr_mult: f64,
    /// Seed of the step's stochastic-depth masks ([`drop_path_seed`] of the run's seed and step).
    pub drop_seed: u64,
}

/// Seed of the stochastic-depth masks of `step`: a function of the run's seed and the step
/// alone, so that a resumed run draws the masks that a run never stopped would have
/// (data-parallel worker k seeds its stream with this `^ k`).
pub fn drop_path_seed(seed: u64, step: u64) -> u64 {
    // Odd 64-bit constants (SplitMix64's increment and multiplier) spread the two inputs over
    // the seed's bits; Pcg64::seed_from_u64 mixes the result further.
    seed.wrapping_mul(0x9e37_79b9_7f4a_7c15) ^ step.wrapping_mul(0xbf58_476d_1ce4_e5b9)
}

/// One AdamW step on `items` (`[main.., real..]`: the first `n_main` are the synthetic batch,
/// or all of it without synthetic data, then as many real ones), data parallel over `devices`
/// as burn-train's multi-device strategy: shard k (a contiguous share of the synthetic part and
/// the same share of the real part, so each shard holds both domains) runs forward and backward
/// on `devices[k]` with its own fork of the model, its loss weighted by its share of the batch,
/// so the summed gradient is the whole batch's (every term is a mean over samples); the
/// gradients are moved to `devices[0]`, summed, and the optimizer steps there. Adaptive loss
/// weights seen for the first time are taken from shard 0. Returns the batch loss and the
/// logged weighted terms (shard 0's).
pub fn optimisation_step(state: &mut State, items: &[&Item], n_main: usize, devices: &[Device], lr: f64, ctx: &StepContext) -> Result<(f32, Vec<(String, f32)>)> {
    anyhow::ensure!(!devices.is_empty(), "no training device");
    let k = devices.len().min(n_main).max(1);
    if k == 1 {
        let (images, targets) = data::batch(items, &ctx.norm, &devices[0]);
        crate::model::swin_v2::seed_drop_path(ctx.drop_seed);
        let pred = state.net.forward(images, ctx.lambda);
        let (total, logged) = step_loss(&mut state.meta.weights, &pred, &targets, items, ctx)?;
        let value = check_finite(loss::scalar(&total), &logged)?;
        let grads = GradientsParams::from_grads(total.backward(), &state.net);
        state.net = state.optim.step(step_lr(lr, ctx.domain_lr_mult), state.net.clone(), grads);
        return Ok((value, logged));
    }
    let shards = shard_items(items, n_main, k);
    let results: Vec<Result<ShardOutput>> = std::thread::scope(|scope| {
        let handles: Vec<_> = shards
            .iter()
            .zip(devices)
            .enumerate()
            .map(|(worker, (shard, device))| {
                let (net, mut weights) = (state.net.clone(), state.meta.weights.clone());
                let share = shard.main as f32 / n_main as f32;
                scope.spawn(move || -> Result<ShardOutput> {
                    let net = net.fork(device);
                    let (images, targets) = data::batch(&shard.items, &ctx.norm, device);
                    crate::model::swin_v2::seed_drop_path(ctx.drop_seed ^ worker as u64);
                    let pred = net.forward(images, ctx.lambda);
                    let (total, logged) = step_loss(&mut weights, &pred, &targets, &shard.items, ctx)?;
                    let value = check_finite(loss::scalar(&total), &logged)?;
                    let grads = GradientsParams::from_grads(total.mul_scalar(share).backward(), &net);
                    Ok(ShardOutput { grads: grads.to_device(&devices[0], &net), value: value * share, logged, weights })
                })
            })
            .collect();
        handles.into_iter().map(|h| h.join().unwrap_or_else(|_| Err(anyhow::anyhow!("a training worker panicked")))).collect()
    });
    let mut accumulator = GradientsAccumulator::<GrlocNet>::new();
    let (mut value, mut first) = (0.0f32, None);
    let mut other_weights = vec![];
    for r in results {
        let out = r?;
        value += out.value;
        accumulator.accumulate(&state.net, out.grads);
        if first.is_none() {
            first = Some((out.logged, out.weights));
        } else {
            other_weights.push(out.weights);
        }
    }
    let (logged, weights) = first.expect("k >= 2 shards");
    state.meta.weights = weights;
    // A term the first shard did not see (a domain absent from it) keeps another shard's weight.
    for w in &other_weights {
        for (slot, other) in state.meta.weights.weights.iter_mut().zip(w.weights) {
            if slot.is_none() {
                *slot = other;
            }
        }
    }
    state.net = state.optim.step(step_lr(lr, ctx.domain_lr_mult), state.net.clone(), accumulator.grads());
    Ok((value, logged))
}

struct Shard<'a> {
    items: Vec<&'a Item>,
    /// How many of `items` belong to the main (synthetic) part.
    main: usize,
}

struct ShardOutput {
    grads: GradientsParams,
    value: f32,
    logged: Vec<(String, f32)>,
    weights: AdaptiveWeights,
}

/// `k` shards of `[main.., real..]`, each a contiguous share of both parts, domains in order.
fn shard_items<'a>(items: &[&'a Item], n_main: usize, k: usize) -> Vec<Shard<'a>> {
    let (main, real) = items.split_at(n_main);
    (0..k)
        .map(|s| {
            let (a, b) = (s * n_main / k, (s + 1) * n_main / k);
            let mut shard: Vec<&Item> = main[a..b].to_vec();
            if !real.is_empty() {
                shard.extend_from_slice(&real[a * real.len() / n_main..b * real.len() / n_main]);
            }
            Shard { items: shard, main: b - a }
        })
        .collect()
}

fn check_finite(value: f32, logged: &[(String, f32)]) -> Result<f32> {
    if !value.is_finite() {
        bail!("the loss became {value} (weighted terms {logged:?})");
    }
    Ok(value)
}

/// Total loss of a mixed batch: per-domain terms (adaptive weights), then the domain BCE.
fn step_loss(weights: &mut AdaptiveWeights, pred: &Prediction, tg: &Targets, items: &[&Item], ctx: &StepContext) -> Result<(Tensor<1>, Vec<(String, f32)>)> {
    let mut terms = Vec::new();
    let mut domain_terms = Vec::new();
    for domain in [Domain::Synthetic, Domain::Real] {
        let idx: Vec<usize> = items.iter().enumerate().filter(|(_, it)| it.domain == domain).map(|(i, _)| i).collect();
        let Some(&start) = idx.first() else { continue };
        let len = idx.len();
        debug_assert!(idx.iter().enumerate().all(|(k, &i)| i == start + k), "domains are contiguous in a batch");
        let sub_pred = slice_prediction(pred, start, len);
        let sub_tg = slice_targets(tg, start, len);
        terms.extend(batch_terms(&sub_pred, &sub_tg, ctx.grid, ctx.p, ctx.sw, ctx.norm.scale));
        if ctx.domain_weight.is_some() {
            let label = if domain == Domain::Real { 1.0 } else { 0.0 };
            domain_terms.push(loss::domain_bce(&sub_pred.domain_logits, label));
        }
    }
    if !domain_terms.is_empty() && items.iter().any(|i| i.domain == Domain::Synthetic) {
        let d = domain_terms.into_iter().reduce(|a, b| a + b).expect("non-empty");
        terms.push((Term::Domain, d));
    }
    let domain_weight = ctx.domain_weight.unwrap_or(0.0);
    let (total, logged) = weights.combine_scaled(terms, |t| if t == Term::Domain { domain_weight } else { 1.0 });
    Ok((total, logged.into_iter().map(|(t, v)| (t.name().to_string(), v)).collect()))
}

fn slice_prediction(pred: &Prediction, start: usize, len: usize) -> Prediction {
    Prediction {
        rays: pred.rays.as_ref().map(|t| t.clone().narrow(0, start, len)),
        points: pred.points.as_ref().map(|t| t.clone().narrow(0, start, len)),
        t_direct: pred.t_direct.as_ref().map(|t| t.clone().narrow(0, start, len)),
        r_direct: pred.r_direct.as_ref().map(|t| t.clone().narrow(0, start, len)),
        domain_logits: pred.domain_logits.iter().map(|t| t.clone().narrow(0, start, len)).collect(),
    }
}

fn slice_targets(tg: &Targets, start: usize, len: usize) -> Targets {
    Targets {
        rays_bn3: tg.rays_bn3.clone().narrow(0, start, len),
        points_bn3: tg.points_bn3.clone().narrow(0, start, len),
        d_cam_bn3: tg.d_cam_bn3.clone().narrow(0, start, len),
        r_b33: tg.r_b33.clone().narrow(0, start, len),
        t_b3: tg.t_b3.clone().narrow(0, start, len),
    }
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

/// `OUT/checkpoint`, or the previous one when a save was interrupted between its renames.
pub fn checkpoint_dir(out: &Path) -> Result<Option<PathBuf>> {
    for name in ["checkpoint", "checkpoint.old"] {
        let dir = out.join(name);
        if dir.join(CHECKPOINT_JSON).is_file() {
            return Ok(Some(dir));
        }
    }
    Ok(None)
}

pub fn read_meta(dir: &Path) -> Result<CheckpointMeta> {
    let file = dir.join(CHECKPOINT_JSON);
    let text = std::fs::read_to_string(&file).with_context(|| format!("{}: cannot read", file.display()))?;
    serde_json::from_str(&text).with_context(|| format!("{}: not a trainer checkpoint", file.display()))
}

/// The trained weights of a checkpoint folder.
pub fn load_model(dir: &Path, net: &NetConfig, device: &Device) -> Result<GrlocNet> {
    load_weights(&dir.join(MODEL_FILE), dir, net, device)
}

/// A weights file (`model.bpk` or `ema.bpk`) of the checkpoint folder `dir`.
pub fn load_weights(file: &Path, dir: &Path, net: &NetConfig, device: &Device) -> Result<GrlocNet> {
    let record = ModuleRecord::load(file).map_err(|e| anyhow::anyhow!("{}: {e}", file.display()))?;
    net.init(device).try_load_record(record).map_err(|e| anyhow::anyhow!("{}: does not fit the network of {}: {e}", file.display(), dir.join(CHECKPOINT_JSON).display()))
}

fn save_checkpoint(out: &Path, state: State) -> Result<State> {
    let tmp = out.join("checkpoint.tmp");
    let dir = out.join("checkpoint");
    let old = out.join("checkpoint.old");
    if tmp.exists() {
        std::fs::remove_dir_all(&tmp).with_context(|| format!("removing {}", tmp.display()))?;
    }
    std::fs::create_dir_all(&tmp).with_context(|| format!("creating {}", tmp.display()))?;
    save_optimizer(&state.optim, &tmp.join(OPTIM_FILE))?;
    let State { net, optim, mut meta, ema } = state;
    net.clone().into_record().save(tmp.join(MODEL_FILE)).map_err(|e| anyhow::anyhow!("{}: {e}", tmp.join(MODEL_FILE).display()))?;
    if let Some(ema) = &ema {
        ema.net.clone().into_record().save(tmp.join(EMA_FILE)).map_err(|e| anyhow::anyhow!("{}: {e}", tmp.join(EMA_FILE).display()))?;
    }
    (meta.ema_decay, meta.ema_updates) = ema.as_ref().map_or((None, 0), |e| (Some(e.decay), e.updates));
    crate::write_file(&tmp.join(CHECKPOINT_JSON), serde_json::to_string_pretty(&meta)?.as_bytes())?;
    sync_dir(&tmp);
    if dir.exists() {
        if old.exists() {
            std::fs::remove_dir_all(&old)?;
        }
        std::fs::rename(&dir, &old)?;
    }
    std::fs::rename(&tmp, &dir)?;
    if old.exists() {
        std::fs::remove_dir_all(&old)?;
    }
    Ok(State { net, optim, meta, ema })
}

/// Saves the optimizer state with its tensors in name order. burn writes them in the order of
/// a `HashMap`, which changes from process to process, so one state was saved as other bytes
/// (BENCHMARKS.md, trainer, "Session 40"); in order, a checkpoint's sha256 shows it was remade.
/// burn's order is written to a scratch file first and re-read lazily, one tensor at a time,
/// so no second copy of the state is held in memory (1.6 GB for `large`).
fn save_optimizer(optim: &ModuleOptimizer, file: &Path) -> Result<()> {
    let named = |e: &dyn std::fmt::Display| anyhow::anyhow!("{}: {e}", file.display());
    let unsorted = file.with_extension("unsorted.bpk");
    optim.save(&unsorted).map_err(|e| anyhow::anyhow!("{}: {e}", unsorted.display()))?;
    write_in_name_order(&unsorted, file).map_err(|e| named(&e))?;
    std::fs::remove_file(&unsorted).with_context(|| format!("removing {}", unsorted.display()))
}

/// Re-writes the burnpack file `from` as `to` with its tensors in name order.
fn write_in_name_order(from: &Path, to: &Path) -> std::result::Result<(), burn_pack::Error> {
    let reader = burn_pack::Reader::from_file(from)?;
    let (scalars, metadata) = (reader.scalars().clone(), reader.metadata().clone());
    let mut tensors = reader.into_tensors()?;
    tensors.sort_by(|a, b| a.name.cmp(&b.name));
    let mut writer = burn_pack::Writer::new(tensors);
    for (key, value) in &scalars {
        writer = writer.with_scalar(key, *value);
    }
    for (key, value) in &metadata {
        writer = writer.with_metadata(key, value);
    }
    writer.write_to_file(to)
}

fn sync_dir(dir: &Path) {
    if let Ok(entries) = std::fs::read_dir(dir) {
        for e in entries.flatten() {
            if let Ok(f) = std::fs::File::open(e.path()) {
                let _ = f.sync_all();
            }
        }
    }
}

fn write_curve(out: &Path, curve: &[CurvePoint]) -> Result<()> {
    let loss: Vec<(f64, f64)> = curve.iter().map(|c| (c.step as f64, c.loss as f64)).collect();
    let mut series = vec![("training loss", loss)];
    let val: Vec<(f64, f64)> = curve.iter().filter_map(|c| c.val_median_t_cm.map(|t| (c.step as f64, t))).collect();
    if !val.is_empty() {
        series.push(("validation median cm", val));
    }
    synth::plots::line_chart_png(&out.join("curve.png"), "trainer fit", "loss / cm", &series, true)?;
    crate::write_file(&out.join("curve.json"), serde_json::to_string_pretty(curve)?.as_bytes())?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Parser)]
    struct Cli {
        #[command(flatten)]
        fit: FitArgs,
    }

    fn parse(extra: &[&str]) -> FitArgs {
        let mut argv = vec!["fit", "--shards", "shards", "--out", "out"];
        argv.extend_from_slice(extra);
        Cli::try_parse_from(argv).unwrap().fit
    }

    #[test]
    fn wb_jitter_real_only_spares_the_renders_and_keys_the_run() {
        let both = parse(&["--wb-jitter", "0.04"]);
        let real_only = parse(&["--wb-jitter", "0.04", "--wb-jitter-real-only"]);
        let j = ItemJitters::new(&both);
        assert_eq!(j.for_item(true).white_balance, 0.04);
        assert_eq!(j.for_item(false).white_balance, 0.04);
        let j = ItemJitters::new(&real_only);
        assert_eq!(j.for_item(true).white_balance, 0.0);
        assert_eq!(j.for_item(false).white_balance, 0.04);
        // The other jitters are the photos' on the renders too.
        assert_eq!(j.for_item(true).brightness, j.for_item(false).brightness);
        assert!(!j.is_identity());
        assert_ne!(settings_key(&both).unwrap(), settings_key(&real_only).unwrap());
        assert!(Cli::try_parse_from(["fit", "--shards", "s", "--out", "o", "--wb-jitter-real-only"]).is_err());
    }

    #[test]
    fn the_learning_rate_defaults_per_variant_and_an_explicit_one_wins() {
        assert_eq!(parse(&[]).peak_lr(), DEFAULT_LR);
        assert_eq!(parse(&["--variant", "apr"]).peak_lr(), DEFAULT_APR_LR);
        assert_eq!(parse(&["--variant", "no-point"]).peak_lr(), DEFAULT_LR);
        assert_eq!(parse(&["--variant", "apr", "--lr", "5e-4"]).peak_lr(), 5e-4);
        // `--help` states the defaults; it must state these ones.
        use clap::CommandFactory;
        let help = Cli::command().render_long_help().to_string();
        let stated = format!("[default: {DEFAULT_LR:e}; {DEFAULT_APR_LR:e} for `--variant apr`]");
        assert!(help.contains(&stated), "{stated} not in\n{help}");
        // A run keyed before the default moved (1e-3, written into the key as `0.001`) still
        // resumes when its learning rate is given explicitly.
        let key = settings_key(&parse(&["--lr", "1e-3", "--batch-size", "4"])).unwrap();
        assert!(key.contains("|nano|30|4|0.001|0.3|"), "{key}");
    }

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

    /// `--pretrained` keys the run by the file's content: the same bytes under another name
    /// resume, other bytes under the same name start afresh.
    #[test]
    fn the_run_key_holds_the_pretrained_files_content() {
        let dir = std::env::temp_dir().join(format!("trainer-key-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let (a, b) = (dir.join("a.safetensors"), dir.join("b.safetensors"));
        std::fs::write(&a, b"weights one").unwrap();
        std::fs::write(&b, b"weights one").unwrap();
        let key = |f: &Path| settings_key(&parse(&["--pretrained", f.to_str().unwrap()])).unwrap();
        let (ka, kb) = (key(&a), key(&b));
        assert_eq!(ka, kb);
        assert_ne!(ka, settings_key(&parse(&[])).unwrap());
        std::fs::write(&a, b"weights two").unwrap();
        assert_ne!(key(&a), kb);
        let err = settings_key(&parse(&["--pretrained", dir.join("none").to_str().unwrap()])).unwrap_err();
        assert!(format!("{err:#}").contains("none"), "{err:#}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    fn manifest_with(shas: &[&str]) -> synth::shard::manifest::Manifest {
        use synth::shard::manifest::{Manifest, Planned, ShardEntry};
        let planned = Planned { shards: shas.len(), real_samples: shas.len(), synthetic_samples: 0 };
        let mut m = Manifest::new(serde_json::json!({}), planned, None);
        for (index, sha) in shas.iter().enumerate() {
            let file = format!("real-{index:06}.tar");
            m.record(ShardEntry { file, domain: Domain::Real, index, samples: 1, bytes: 1, sha256: sha.to_string(), first_key: String::new(), last_key: String::new() });
        }
        m
    }

    /// The shards are keyed by content: the same manifest in two folders is one run, another
    /// shard's checksum another; a checkpoint keyed by path (written before) still matches.
    #[test]
    fn the_run_key_holds_the_shards_content_not_their_folder() {
        let root = std::env::temp_dir().join(format!("trainer-shards-key-{}", std::process::id()));
        let (a, b) = (root.join("a"), root.join("b"));
        for dir in [&a, &b] {
            std::fs::create_dir_all(dir).unwrap();
            synth::shard::manifest::write_manifest(dir, &manifest_with(&["00", "11"])).unwrap();
        }
        let args = |dir: &Path| Cli::try_parse_from(["fit", "--shards", dir.to_str().unwrap(), "--out", "out"]).unwrap().fit;
        let (ka, kb) = (run_key(&args(&a)).unwrap(), run_key(&args(&b)).unwrap());
        assert_eq!(ka, kb);
        // The digest by an independent path: sha256sum over the same lines.
        let lines = "real-000000.tar 00\nreal-000001.tar 11\n";
        let out = std::process::Command::new("sh").arg("-c").arg(format!("printf '{lines}' | sha256sum")).output().expect("sh runs");
        let digest = String::from_utf8_lossy(&out.stdout).split_whitespace().next().unwrap_or_default().to_string();
        assert_eq!(digest.len(), 64, "sha256sum printed {:?}", String::from_utf8_lossy(&out.stdout));
        assert!(ka.starts_with(&format!("shards {digest}|")), "{ka} vs {digest}");
        synth::shard::manifest::write_manifest(&b, &manifest_with(&["00", "12"])).unwrap();
        assert_ne!(run_key(&args(&b)).unwrap(), ka);
        // A checkpoint of the path key resumes from its path only.
        let legacy = format!("{}|{}", a.display(), settings_key(&args(&a)).unwrap());
        let kb = run_key(&args(&b)).unwrap();
        assert!(same_run(&legacy, &ka, &args(&a)).unwrap());
        assert!(!same_run(&legacy, &kb, &args(&b)).unwrap());
        assert!(same_run(&ka, &ka, &args(&a)).unwrap());
        let err = run_key(&args(&root.join("none"))).unwrap_err();
        assert!(format!("{err:#}").contains("none"), "{err:#}");
        std::fs::remove_dir_all(&root).unwrap();
    }
}
