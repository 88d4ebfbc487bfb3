//! The training state between epochs and its checkpoint on disk (`OUT/checkpoint/`), written
//! whole or not at all, and the training curve beside it.
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use burn::module::Module;
use burn::optim::ModuleOptimizer;
use burn::store::ModuleRecord;
use burn::tensor::Device;
use serde::{Deserialize, Serialize};

use crate::data::SceneNorm;
use crate::ema::WeightEma;
use crate::loss::AdaptiveWeights;
use crate::model::{GrlocNet, NetConfig};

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
pub(super) const OPTIM_FILE: &str = "optim.bpk";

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
    pub(super) fn stepped(&mut self) {
        self.meta.step += 1;
        if let Some(ema) = &mut self.ema {
            ema.update(&self.net);
        }
    }
}

/// The checkpoint's metadata, or `None` (with a message) when it is JSON of another shape: a
/// checkpoint of another version of this program, which a resume replaces. Not JSON: an error.
pub(super) fn read_meta_of_this_version(dir: &Path) -> Result<Option<CheckpointMeta>> {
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

pub(super) fn save_checkpoint(out: &Path, state: State) -> Result<State> {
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

pub(super) fn write_curve(out: &Path, curve: &[CurvePoint]) -> Result<()> {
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

/// The checkpoint folder of the trainer run in `out` (`--init-from`).
pub(super) fn source_checkpoint(out: &Path) -> Result<PathBuf> {
    checkpoint_dir(out)?.with_context(|| format!("{}: --init-from names no trainer checkpoint (no checkpoint/{CHECKPOINT_JSON})", out.display()))
}
