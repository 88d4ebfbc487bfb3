//! Training samples from a fitted splat model: the real training frames and perturbed novel
//! views ([`crate::perturb`]), each with RGB, rendered expected depth and the ground-truth ray
//! and point maps ([`crate::maps`]), planned into shards ([`plan_shards`]) that any number of
//! machines can share ([`part_of`]). `synth render` ([`crate::cli::render`]) drives it.

pub mod sheet;

use std::collections::HashMap;
use std::ops::Range;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use glam::DVec3;
use serde::{Deserialize, Serialize};
use splat::camera::Camera;
use splat::render::{GpuScene, RenderOptions, Renderer};

use crate::dataset::{DepthMap, Frame, Layout, Split};
use crate::maps;
use crate::perturb::{PerturbConfig, PerturbedPose};
use crate::shard::{Domain, Sample, SampleMeta};

/// Default stored image size: small enough for CPU training runs, 4:3 like 7-Scenes and the
/// procedural scene, and divisible by the default grid.
pub const DEFAULT_WIDTH: u32 = 256;
pub const DEFAULT_HEIGHT: u32 = 192;
/// Default patch grid side N (DESIGN.md: 16 x 16).
pub const DEFAULT_GRID: u32 = 16;
/// Default synthetic views per real training frame ("several times the real set").
pub const DEFAULT_VIEWS_PER_FRAME: usize = 4;
/// Default samples per shard: ~90 MB at 256x192 (WebDataset suggests shards of 100 MB or
/// more); small enough that a crash loses little work on a CPU.
pub const DEFAULT_SAMPLES_PER_SHARD: usize = 256;
/// Default perturbation seed.
pub const DEFAULT_SEED: u64 = 0;

/// Everything that determines a shard set's content; stored in the manifest as its settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RenderSettings {
    /// Dataset scene name.
    pub scene: String,
    pub layout: Layout,
    /// sha256 of the splat PLY (the model, not its path, decides the renders).
    pub splat_sha256: String,
    pub width: u32,
    pub height: u32,
    pub grid: u32,
    pub real_frames: usize,
    pub views: usize,
    pub seed: u64,
    pub perturb: PerturbConfig,
    pub samples_per_shard: usize,
    pub background: [f32; 3],
    /// The split whose frames are the real samples and the sources of the perturbed views:
    /// `train` for training shards, `test` for evaluation shards (`trainer eval-shards`),
    /// which `trainer fit` refuses. Left out of the manifest when `train`, so a shard set
    /// written before this field has the same settings and still resumes.
    #[serde(default = "training_split", skip_serializing_if = "is_training_split")]
    pub around: Split,
}

fn training_split() -> Split {
    Split::Train
}

fn is_training_split(split: &Split) -> bool {
    *split == Split::Train
}

impl RenderSettings {
    /// Checks the sizes: positive, within the camera limit, and the grid dividing both sides
    /// (DESIGN.md patches are `H/N x W/N` pixels).
    pub fn validate(&self) -> Result<(), String> {
        let (w, h, n) = (self.width, self.height, self.grid);
        let max = splat::camera::MAX_IMAGE_SIDE;
        if w == 0 || h == 0 || w > max || h > max {
            return Err(format!("image size {w}x{h} is outside 1..={max}"));
        }
        if n == 0 || n > w.min(h) {
            return Err(format!("--grid {n} must be in 1..={} for a {w}x{h} image", w.min(h)));
        }
        if w % n != 0 || h % n != 0 {
            return Err(format!("--grid {n} does not divide the image size {w}x{h}: patches must be whole pixels"));
        }
        if self.samples_per_shard == 0 {
            return Err("--samples-per-shard must be at least 1".into());
        }
        self.perturb.validate()
    }
}

/// One shard of the plan: which samples of which domain go into which file.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ShardPlan {
    /// Place in the plan: real shards first, then synthetic.
    pub index: usize,
    pub domain: Domain,
    pub file: String,
    /// Indices into the real frames or the synthetic views.
    pub items: Range<usize>,
}

/// Real frames and synthetic views cut into shards of `per_shard` samples.
pub fn plan_shards(real: usize, synthetic: usize, per_shard: usize) -> Vec<ShardPlan> {
    let mut out = Vec::new();
    for (domain, total) in [(Domain::Real, real), (Domain::Synthetic, synthetic)] {
        for (k, start) in (0..total).step_by(per_shard.max(1)).enumerate() {
            let index = out.len();
            out.push(ShardPlan { index, domain, file: domain.shard_file(k), items: start..(start + per_shard).min(total) });
        }
    }
    out
}

/// The shards machine `index` of `count` renders: plan index `j` with `j % count == index`
/// (round-robin, so that every machine gets a mix of real and synthetic shards).
pub fn part_of(plan: &[ShardPlan], index: usize, count: usize) -> Vec<&ShardPlan> {
    plan.iter().filter(|s| s.index % count == index).collect()
}

/// `real-000012-seq-01_frame-000000`: the frame's index and name, with every character
/// WebDataset or a file system could misread replaced (stable: it depends on the dataset only).
pub fn real_key(index: usize, frame_name: &str) -> String {
    let stem = frame_name.split('.').next().unwrap_or(frame_name);
    let clean: String = stem.chars().map(|c| if c.is_ascii_alphanumeric() || c == '-' { c } else { '_' }).collect();
    format!("real-{index:06}-{clean}")
}

/// `synthetic-00000042`: view `i` of the perturbation sequence.
pub fn synthetic_key(index: usize) -> String {
    format!("synthetic-{index:08}")
}

/// What to produce for one sample.
#[derive(Clone, Debug)]
pub struct ViewJob<'a> {
    pub key: String,
    pub domain: Domain,
    /// Pose and intrinsics at the stored size.
    pub camera: Camera,
    /// The real frame (real) or the frame the view was perturbed from (synthetic).
    pub frame: &'a Frame,
}

impl<'a> ViewJob<'a> {
    pub fn real(index: usize, frame: &'a Frame, width: u32, height: u32) -> Self {
        ViewJob { key: real_key(index, &frame.name), domain: Domain::Real, camera: frame.camera.resized(width, height), frame }
    }

    pub fn synthetic(index: usize, pose: &PerturbedPose, train: &'a [Frame], width: u32, height: u32) -> Self {
        let frame = &train[pose.source];
        let camera = Camera { c2w: pose.c2w, ..frame.camera.resized(width, height) };
        ViewJob { key: synthetic_key(index), domain: Domain::Synthetic, camera, frame }
    }
}

/// Time spent per phase, summed over samples.
#[derive(Clone, Copy, Debug, Default, Serialize)]
pub struct PhaseTimes {
    /// GPU render and readback.
    pub render: Duration,
    /// Loading and resizing real images, ray and point maps.
    pub prepare: Duration,
    /// Encoding members and writing shards (including fsync).
    pub write: Duration,
}

/// Renders samples with one GPU scene; caches `d_cam` per distinct intrinsics.
pub struct SampleMaker {
    pub renderer: Renderer,
    pub scene: GpuScene,
    pub grid: u32,
    pub options: RenderOptions,
    pub times: PhaseTimes,
    d_cam: HashMap<[u64; 6], Vec<DVec3>>,
}

impl SampleMaker {
    pub fn new(renderer: Renderer, scene: GpuScene, grid: u32, background: [f32; 3]) -> Self {
        SampleMaker { renderer, scene, grid, options: RenderOptions { background }, times: PhaseTimes::default(), d_cam: HashMap::new() }
    }

    fn d_cam(&mut self, camera: &Camera) -> &[DVec3] {
        let k = [camera.fx.to_bits(), camera.fy.to_bits(), camera.cx.to_bits(), camera.cy.to_bits(), camera.width as u64, camera.height as u64];
        let grid = self.grid;
        self.d_cam.entry(k).or_insert_with(|| maps::patch_rays_cam(camera, grid))
    }

    /// The sample of `job`: rendered RGB (synthetic) or the real image resized (real),
    /// rendered depth, and the ground-truth maps from pose and intrinsics.
    pub fn make(&mut self, job: &ViewJob) -> Result<Sample> {
        let cam = job.camera;
        cam.validate().map_err(|p| anyhow::anyhow!("{}: camera of {} is invalid: {p}", job.key, job.frame.name))?;
        let started = Instant::now();
        let out = self.renderer.render(&self.scene, &cam, &self.options).with_context(|| format!("rendering {}", job.key))?;
        let rendered = Instant::now();
        self.times.render += rendered - started;

        let rgb = match job.domain {
            Domain::Synthetic => out.rgb8(),
            Domain::Real => {
                let img = job.frame.load_rgb()?;
                if img.dimensions() == (cam.width, cam.height) {
                    img
                } else {
                    image::imageops::resize(&img, cam.width, cam.height, image::imageops::FilterType::Triangle)
                }
            }
        };
        let grid = self.grid;
        let d_cam = self.d_cam(&cam).to_vec();
        let f32x3 = |v: Vec<DVec3>| v.into_iter().map(|p| p.as_vec3().to_array()).collect::<Vec<[f32; 3]>>();
        let meta = SampleMeta {
            pinhole: (&cam).into(),
            grid,
            domain: job.domain,
            source: job.frame.name.clone(),
        };
        let sample = Sample {
            key: job.key.clone(),
            meta,
            rgb,
            depth: out.depth,
            rays: f32x3(maps::world_rays(&cam.c2w, &d_cam)),
            points: f32x3(maps::world_points(&cam.c2w, &d_cam)),
        };
        self.times.prepare += rendered.elapsed();
        Ok(sample)
    }
}

/// `|rendered - dataset|` (metres) at every pixel where both are valid; the dataset depth is
/// sampled at the nearest pixel of its own size. Only meaningful for depth registered to the
/// colour camera (the procedural scene).
pub fn depth_abs_errors(rendered: &[f32], width: u32, height: u32, truth: &DepthMap) -> Vec<f32> {
    let mut out = Vec::new();
    for v in 0..height {
        let tv = ((v as f64 + 0.5) * truth.height as f64 / height as f64) as u32;
        for u in 0..width {
            let tu = ((u as f64 + 0.5) * truth.width as f64 / width as f64) as u32;
            let d = rendered[(v * width + u) as usize];
            if let (true, Some(t)) = (d > 0.0, truth.at(tu, tv)) {
                out.push((d - t).abs());
            }
        }
    }
    out
}

/// Whether `frame`'s depth map lies in its colour camera (same intrinsics and size).
pub fn has_registered_depth(frame: &Frame) -> bool {
    frame.depth.as_ref().is_some_and(|d| d.camera == frame.camera)
}

/// The median of `v` (upper median), `None` when empty.
pub fn median(mut v: Vec<f32>) -> Option<f32> {
    if v.is_empty() {
        return None;
    }
    v.sort_by(f32::total_cmp);
    Some(v[v.len() / 2])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plan_covers_every_sample_once() {
        let plan = plan_shards(5, 7, 3);
        let files: Vec<&str> = plan.iter().map(|s| s.file.as_str()).collect();
        assert_eq!(files, ["real-000000.tar", "real-000001.tar", "synthetic-000000.tar", "synthetic-000001.tar", "synthetic-000002.tar"]);
        assert_eq!(plan[1].items, 3..5);
        assert_eq!(plan[4].items, 6..7);
        let mut seen: Vec<usize> = (0..3).flat_map(|i| part_of(&plan, i, 3)).map(|s| s.index).collect();
        seen.sort_unstable();
        assert_eq!(seen, [0, 1, 2, 3, 4]);
    }

    #[test]
    fn keys_are_webdataset_safe() {
        let k = real_key(3, "seq-01/frame-000000.color.png");
        assert_eq!(k, "real-000003-seq-01_frame-000000");
        assert!(crate::shard::is_valid_key(&k) && crate::shard::is_valid_key(&synthetic_key(9)));
    }
}
