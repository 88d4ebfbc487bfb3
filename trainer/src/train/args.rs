//! `trainer fit`'s settings: its flags (with their documented defaults) and the learning rate
//! each variant trains at.
use std::path::PathBuf;

use anyhow::Result;
use serde::{Deserialize, Serialize};

use crate::backend::BackendKind;
use crate::ema::DEFAULT_EMA_DECAY;
use crate::model::Variant;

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
    /// Refuses, by flag, a setting out of its range, before any data is read.
    pub fn check(&self) -> Result<()> {
        anyhow::ensure!(self.jitter.is_finite() && self.jitter >= 0.0, "--jitter {} must be a finite strength >= 0", self.jitter);
        anyhow::ensure!(self.wb_jitter.is_finite() && (0.0..1.0).contains(&self.wb_jitter), "--wb-jitter {} must be a strength in [0, 1)", self.wb_jitter);
        anyhow::ensure!(self.rot_aug.is_finite() && (0.0..90.0).contains(&self.rot_aug), "--rot-aug {} must be an angle in [0, 90) degrees", self.rot_aug);
        anyhow::ensure!((0.0..=1.0).contains(&self.rot_aug_prob), "--rot-aug-prob {} must be a probability in [0, 1]", self.rot_aug_prob);
        anyhow::ensure!(self.drop_path.is_finite() && (0.0..1.0).contains(&self.drop_path), "--drop-path {} must be a rate in [0, 1)", self.drop_path);
        anyhow::ensure!(self.ema_decay.is_finite() && (0.0..1.0).contains(&self.ema_decay), "--ema-decay {} must be in [0, 1) (0: no weight average)", self.ema_decay);
        anyhow::ensure!(self.domain_lr_mult.is_finite() && self.domain_lr_mult > 0.0, "--domain-lr-mult {} must be a positive number", self.domain_lr_mult);
        Ok(())
    }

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

#[derive(Clone, Debug, clap::Args, Serialize, Deserialize)]
pub struct ValidationArgs {
    /// Scene for validation after each epoch (its test split, at most 64 frames).
    #[arg(long)]
    pub val_scene: Option<String>,
    #[arg(long, default_value = "data")]
    pub val_data_root: PathBuf,
}

#[cfg(test)]
pub(super) mod testing {
    use clap::Parser;

    use super::FitArgs;

    #[derive(Parser)]
    pub struct Cli {
        #[command(flatten)]
        pub fit: FitArgs,
    }

    /// The settings of `trainer fit --shards shards --out out EXTRA..`.
    pub fn parse(extra: &[&str]) -> FitArgs {
        let mut argv = vec!["fit", "--shards", "shards", "--out", "out"];
        argv.extend_from_slice(extra);
        Cli::try_parse_from(argv).unwrap().fit
    }
}

#[cfg(test)]
mod tests {
    use super::testing::{parse, Cli};
    use super::*;
    use crate::train::run_key::settings_key;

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
}
