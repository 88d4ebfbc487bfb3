//! `trainer eval`: poses for a dataset split from a checkpoint, written as DESIGN.md's
//! poses.json (ground truth and errors filled in where known), with the result table printed
//! and an error CDF PNG beside the poses. `trainer eval-shards` does the same for the samples
//! of a shard folder: renders of held-out poses (`synth render --around test`) score the
//! network on the test poses apart from the photographs' domain.
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context, Result};
use burn::module::Module;
use burn::tensor::Device;
use glam::{DMat3, DMat4};
use synth::dataset::{Dataset, DatasetArgs, LoadOptions, Split};
use synth::poses::{PoseEntry, PosesFile};
use splat::camera::Camera;
use synth::shard::{load_each_shard, Domain, ShardReader};

use crate::backend::BackendKind;
use crate::data::{self, Item, SceneNorm};
use crate::model::{GrlocNet, NetConfig};
use crate::solver;
use crate::train;

/// Batch size of inference.
pub const EVAL_BATCH: usize = 8;

/// The network a scoring command loads: which checkpoint, which of its weights, on what.
#[derive(Clone, Debug, clap::Args)]
pub struct NetworkArgs {
    /// `trainer fit`'s output folder (or its `checkpoint/` folder).
    #[arg(long)]
    pub checkpoint: PathBuf,
    #[arg(long, value_enum, default_value = "flex")]
    pub backend: BackendKind,
    /// Which weights to evaluate: the weight average when the checkpoint kept one (`ema`), or
    /// the trained weights as the last step left them (`raw`).
    #[arg(long, value_enum, default_value = "ema")]
    pub weights: WeightsArg,
}

#[derive(Clone, Debug, clap::Args)]
pub struct EvalArgs {
    #[command(flatten)]
    pub network: NetworkArgs,
    #[command(flatten)]
    pub dataset: DatasetArgs,
    #[arg(long, value_enum, default_value = "test")]
    pub split: SplitArg,
    /// poses.json to write.
    #[arg(long)]
    pub out: PathBuf,
}

#[derive(Clone, Debug, clap::Args)]
pub struct EvalShardsArgs {
    #[command(flatten)]
    pub network: NetworkArgs,
    /// Shard folder whose samples are scored (`synth render --around test`: the test photos
    /// and renders at or near the test poses).
    #[arg(long)]
    pub shards: PathBuf,
    /// Which samples: the renders (`synthetic`) or the photographs (`real`).
    #[arg(long, value_enum, default_value = "synthetic")]
    pub domain: Domain,
    /// poses.json to write (frames named by sample key).
    #[arg(long)]
    pub out: PathBuf,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum WeightsArg {
    /// `ema.bpk` when the checkpoint has one, else `model.bpk`.
    Ema,
    /// `model.bpk`.
    Raw,
}

/// The network `trainer eval` scores: the checkpoint's weight average unless `weights` is
/// `Raw` or it kept none. Returns the network and the file it came from.
pub fn load_eval_model(dir: &Path, meta: &train::CheckpointMeta, weights: WeightsArg, device: &Device) -> Result<(GrlocNet, PathBuf)> {
    let file = match (weights, meta.ema_decay) {
        (WeightsArg::Ema, Some(_)) => dir.join(train::EMA_FILE),
        _ => dir.join(train::MODEL_FILE),
    };
    let net = train::load_weights(&file, dir, &meta.net, device)?.valid();
    Ok((net, file))
}

#[derive(Clone, Copy, Debug, clap::ValueEnum)]
pub enum SplitArg {
    Train,
    Test,
}

impl SplitArg {
    fn split(&self) -> Split {
        match self {
            SplitArg::Train => Split::Train,
            SplitArg::Test => Split::Test,
        }
    }
}

/// Resolves a fit folder or a checkpoint folder to the checkpoint folder.
pub fn resolve_checkpoint(path: &Path) -> Result<PathBuf> {
    if path.join(train::CHECKPOINT_JSON).is_file() {
        return Ok(path.to_path_buf());
    }
    match train::checkpoint_dir(path)? {
        Some(dir) => Ok(dir),
        None => bail!("{}: no trainer checkpoint here (expected {} or checkpoint/{})", path.display(), train::CHECKPOINT_JSON, train::CHECKPOINT_JSON),
    }
}

/// The frames of a split as items at the network's input size (intrinsics rescaled).
pub fn frames_items(dataset: &Dataset, split: Split, net: &NetConfig, norm: &SceneNorm) -> Result<Vec<Item>> {
    items_of_frames(dataset.frames(split), net, norm)
}

/// Frames as items at the network's input size (intrinsics rescaled; the targets come from
/// each frame's pose, which prediction does not read).
pub fn items_of_frames(frames: &[synth::dataset::Frame], net: &NetConfig, norm: &SceneNorm) -> Result<Vec<Item>> {
    let mut items = Vec::with_capacity(frames.len());
    for frame in frames {
        let rgb = frame.load_rgb().with_context(|| format!("frame {}", frame.name))?;
        items.push(item_at_net_size(&frame.name, Domain::Real, rgb, &frame.camera, net, norm));
    }
    Ok(items)
}

/// An image and its camera as an item at the network's input size (image resized, intrinsics
/// rescaled, ground truth from the pose).
fn item_at_net_size(name: &str, domain: Domain, rgb: image::RgbImage, camera: &Camera, net: &NetConfig, norm: &SceneNorm) -> Item {
    let rgb = if (rgb.width() as usize, rgb.height() as usize) == (net.width, net.height) {
        rgb
    } else {
        image::imageops::resize(&rgb, net.width as u32, net.height as u32, image::imageops::FilterType::Triangle)
    };
    let camera = camera.resized(net.width as u32, net.height as u32);
    data::item_from_frame(name, domain, &rgb, &camera, net.grid, norm)
}

/// The `domain` samples of a shard folder as items at the network's input size, one shard's
/// pixels held at a time.
pub fn shard_items(dir: &Path, domain: Domain, net: &NetConfig, norm: &SceneNorm) -> Result<Vec<Item>> {
    let item = |s: synth::shard::Sample| {
        let camera = s.meta.camera();
        item_at_net_size(&s.key, domain, s.rgb, &camera, net, norm)
    };
    let read = |reader: ShardReader| reader.map(|s| s.map(item)).collect();
    load_each_shard(dir, domain, false, read).with_context(|| format!("reading the {domain} shards in {}", dir.display()))
}

/// Items of `scene`'s `split` with the default load options (validation during training).
pub fn dataset_items(scene: &str, data_root: &Path, split: Split, net: &NetConfig, norm: &SceneNorm) -> Result<Vec<Item>> {
    let dataset = Dataset::open(scene, data_root, &LoadOptions::default())?;
    frames_items(&dataset, split, net, norm)
}

/// Camera-to-world poses (metres) predicted for `items`.
pub fn predict(net: &GrlocNet, items: &[Item], norm: &SceneNorm, batch: usize, device: &Device) -> Vec<DMat4> {
    let mut out = Vec::with_capacity(items.len());
    for chunk in items.chunks(batch.max(1)) {
        let refs: Vec<&Item> = chunk.iter().collect();
        let (images, targets) = data::batch(&refs, norm, device);
        let pred = net.forward(images, 0.0);
        let p_cam = targets.d_cam_bn3.clone().mul_scalar(1.0 / norm.scale);
        let (r, t) = GrlocNet::pose(&pred, targets.d_cam_bn3, p_cam);
        let rs = solver::tensor_to_mats(&r);
        let ts = crate::backend::host_f32(t);
        for (k, r) in rs.iter().enumerate() {
            let t = norm.from_norm(glam::DVec3::new(ts[3 * k] as f64, ts[3 * k + 1] as f64, ts[3 * k + 2] as f64));
            out.push(pose_matrix(r, t));
        }
    }
    out
}

/// The nearest rotation (the solver's output is one already; a regressed one is
/// re-orthonormalised against f32 rounding) and the centre as a 4x4 pose.
fn pose_matrix(r: &DMat3, t: glam::DVec3) -> DMat4 {
    let r = solver::host::horn_rotation(r);
    DMat4::from_cols(r.x_axis.extend(0.0), r.y_axis.extend(0.0), r.z_axis.extend(0.0), t.extend(1.0))
}

pub fn run(args: &EvalArgs) -> Result<()> {
    let network = load_network(&args.network)?;
    let dataset = args.dataset.open()?;
    let items = frames_items(&dataset, args.split.split(), &network.meta.net, &network.meta.norm)?;
    if items.is_empty() {
        bail!("{}: the {:?} split has no frames", args.dataset.scene, args.split);
    }
    network.score(&items, &args.out, &args.dataset.scene)
}

pub fn run_shards(args: &EvalShardsArgs) -> Result<()> {
    let around = synth::shard::manifest::views_around(&args.shards)?;
    let network = load_network(&args.network)?;
    let items = shard_items(&args.shards, args.domain, &network.meta.net, &network.meta.norm)?;
    if items.is_empty() {
        bail!("{}: no {} samples", args.shards.display(), args.domain);
    }
    eprintln!("{}: {} {} samples of the {around} split", args.shards.display(), items.len(), args.domain);
    network.score(&items, &args.out, &format!("{} {}", args.shards.display(), args.domain))
}

/// A checkpoint's network (the weights [`NetworkArgs::weights`] choose) on its device.
pub(crate) struct LoadedNetwork {
    pub(crate) net: GrlocNet,
    pub(crate) meta: train::CheckpointMeta,
    pub(crate) backend: BackendKind,
    pub(crate) device: Device,
}

pub(crate) fn load_network(args: &NetworkArgs) -> Result<LoadedNetwork> {
    let dir = resolve_checkpoint(&args.checkpoint)?;
    let meta = train::read_meta(&dir)?;
    let device = args.backend.device().map_err(anyhow::Error::msg)?;
    let (net, weights_file) = load_eval_model(&dir, &meta, args.weights, &device)?;
    eprintln!("weights: {}", weights_file.display());
    Ok(LoadedNetwork { net, meta, backend: args.backend, device })
}

impl LoadedNetwork {
    /// Predicts `items`' poses, writes them with their errors to `out` (poses.json) and the
    /// error CDF beside it, and prints the result table.
    fn score(&self, items: &[Item], out: &Path, title: &str) -> Result<()> {
        let (meta, backend) = (&self.meta, self.backend);
        let start = Instant::now();
        let poses = predict(&self.net, items, &meta.norm, EVAL_BATCH, &self.device);
        let per_frame_ms = start.elapsed().as_secs_f64() * 1e3 / items.len() as f64;
        let mut file = PosesFile { convention: synth::poses::CONVENTION.to_string(), poses: Vec::with_capacity(items.len()) };
        for (item, c2w) in items.iter().zip(&poses) {
            let mut e = PoseEntry::new(item.name.clone(), *c2w);
            e.gt_c2w = Some(item.camera.c2w);
            file.poses.push(e);
        }
        file.fill_errors();
        synth::poses::write_poses(out, &file)?;
        let errors = file.errors();
        let summary = synth::poses::summarize(&errors);
        let label = format!("{} ({})", meta.net.variant.as_str(), meta.net.backbone_name);
        println!("{}", synth::poses::format_table(&[(label.as_str(), &summary)]));
        println!("{} frames, {per_frame_ms:.1} ms per frame (batch {EVAL_BATCH}, {backend:?})", items.len());
        let cdf = out.with_extension("cdf.png");
        synth::plots::error_cdf_png(&cdf, &format!("{title} {label}"), &[(label.as_str(), errors)])?;
        println!("wrote {} and {}", out.display(), cdf.display());
        Ok(())
    }
}
