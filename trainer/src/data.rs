//! Shards to batches: `synth render`'s samples (or dataset frames at evaluation) become
//! normalised image tensors and the ground truth of [`crate::loss::Targets`].
//!
//! Scene-scale normalisation: points and camera centres are mapped by
//! `x -> (x - centre) / scale` ([`SceneNorm`], from the training cameras), so a Cambridge
//! scene (100 m) and a 7-Scenes room (3 m) present the network with targets of the same size.
//! The canonical points are scaled with them (`p_cam = d_cam / scale`), which keeps the rigid
//! Kabsch exact: `R p_cam + t_n = p_n`.
use std::path::Path;

use anyhow::{bail, Context, Result};
use burn::tensor::{Device, Tensor, TensorData};
use glam::{DMat3, DVec3};
use serde::{Deserialize, Serialize};
use splat::camera::Camera;
use synth::shard::{self, Domain, Sample};

use crate::loss::Targets;

/// timm `IMAGENET_DEFAULT_MEAN` / `IMAGENET_DEFAULT_STD` (the Swin-V2 weights' preprocessing).
pub const IMAGENET_MEAN: [f32; 3] = [0.485, 0.456, 0.406];
pub const IMAGENET_STD: [f32; 3] = [0.229, 0.224, 0.225];
/// Smallest scene scale (metres): a scene whose cameras barely move is not blown up.
const MIN_SCENE_SCALE: f64 = 0.1;

/// `x -> (x - centre) / scale`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct SceneNorm {
    pub centre: [f64; 3],
    pub scale: f64,
}

impl SceneNorm {
    /// Centre of the camera centres' box and half its largest side.
    pub fn from_centres(centres: impl IntoIterator<Item = DVec3>) -> Self {
        let (mut lo, mut hi) = (DVec3::splat(f64::INFINITY), DVec3::splat(f64::NEG_INFINITY));
        for c in centres {
            lo = lo.min(c);
            hi = hi.max(c);
        }
        if !lo.is_finite() {
            return Self { centre: [0.0; 3], scale: 1.0 };
        }
        let centre = (lo + hi) * 0.5;
        let scale = ((hi - lo).max_element() * 0.5).max(MIN_SCENE_SCALE);
        Self { centre: centre.to_array(), scale }
    }
    pub fn to_norm(&self, p: DVec3) -> DVec3 {
        (p - DVec3::from_array(self.centre)) / self.scale
    }
    pub fn from_norm(&self, p: DVec3) -> DVec3 {
        p * self.scale + DVec3::from_array(self.centre)
    }
}

/// One training or evaluation example, on the host.
#[derive(Clone)]
pub struct Item {
    pub name: String,
    pub domain: Domain,
    pub width: usize,
    pub height: usize,
    /// `[3, h, w]` ImageNet-normalised.
    pub image_chw: Vec<f32>,
    /// `[n*n]` canonical rays.
    pub d_cam: Vec<DVec3>,
    /// `[n*n]` world rays and normalised world points (ground truth).
    pub rays: Vec<DVec3>,
    pub points: Vec<DVec3>,
    /// Ground-truth camera (pose in metres, intrinsics at the image's size).
    pub camera: Camera,
}

/// A set of items at one image size and grid.
pub struct Set {
    pub items: Vec<Item>,
    pub width: usize,
    pub height: usize,
    pub grid: usize,
}

/// `[3, h, w]` normalised planes of an RGB image.
pub fn normalise_image(rgb: &image::RgbImage) -> Vec<f32> {
    let (w, h) = (rgb.width() as usize, rgb.height() as usize);
    let mut out = vec![0.0; 3 * w * h];
    for (i, px) in rgb.pixels().enumerate() {
        for c in 0..3 {
            out[c * w * h + i] = (px.0[c] as f32 / 255.0 - IMAGENET_MEAN[c]) / IMAGENET_STD[c];
        }
    }
    out
}

/// An item from an image, its camera (intrinsics at the image's size) and ground-truth pose.
pub fn item_from_frame(name: &str, domain: Domain, rgb: &image::RgbImage, camera: &Camera, grid: usize, norm: &SceneNorm) -> Item {
    let d_cam = synth::maps::patch_rays_cam(camera, grid as u32);
    let rays = synth::maps::world_rays(&camera.c2w, &d_cam);
    let points = synth::maps::world_points(&camera.c2w, &d_cam).into_iter().map(|p| norm.to_norm(p)).collect();
    Item { name: name.to_string(), domain, width: rgb.width() as usize, height: rgb.height() as usize, image_chw: normalise_image(rgb), d_cam, rays, points, camera: *camera }
}

fn camera_of(sample: &Sample) -> Camera {
    sample.meta.camera()
}

/// Item from a shard sample: the stored maps are the ground truth; `d_cam` is recomputed from
/// the stored intrinsics (the solver needs the canonical side).
fn item_from_sample(sample: &Sample, norm: &SceneNorm) -> Item {
    let camera = camera_of(sample);
    let to_d = |v: &[f32; 3]| DVec3::new(v[0] as f64, v[1] as f64, v[2] as f64);
    Item {
        name: sample.key.clone(),
        domain: sample.meta.domain,
        width: sample.rgb.width() as usize,
        height: sample.rgb.height() as usize,
        image_chw: normalise_image(&sample.rgb),
        d_cam: synth::maps::patch_rays_cam(&camera, sample.meta.grid),
        rays: sample.rays.iter().map(to_d).collect(),
        points: sample.points.iter().map(|p| norm.to_norm(to_d(p))).collect(),
        camera,
    }
}

/// Camera centres of every sample in a shard directory (both domains), for [`SceneNorm`].
pub fn shard_centres(samples: &[Sample]) -> Vec<DVec3> {
    samples.iter().map(|s| camera_of(s).c2w.w_axis.truncate()).collect()
}

/// Every sample of `domain` in `dir` as items (checksums verified when `verify`).
pub fn load_samples(dir: &Path, domain: Domain, verify: bool) -> Result<Vec<Sample>> {
    shard::load_samples(dir, domain, verify).with_context(|| format!("reading {domain:?} shards in {}", dir.display()))
}

/// Items of a sample list; all must share one image size and grid.
pub fn make_set(samples: &[Sample], norm: &SceneNorm) -> Result<Set> {
    let Some(first) = samples.first() else { bail!("no samples") };
    let (width, height, grid) = (first.meta.pinhole.width as usize, first.meta.pinhole.height as usize, first.meta.grid as usize);
    for s in samples {
        if (s.meta.pinhole.width as usize, s.meta.pinhole.height as usize, s.meta.grid as usize) != (width, height, grid) {
            bail!("sample {} is {}x{} with a {} grid; the set is {width}x{height} with a {grid} grid", s.key, s.meta.pinhole.width, s.meta.pinhole.height, s.meta.grid);
        }
    }
    Ok(Set { items: samples.iter().map(|s| item_from_sample(s, norm)).collect(), width, height, grid })
}

fn vecs_to_tensor(rows: impl Iterator<Item = DVec3>, b: usize, n: usize, device: &Device) -> Tensor<3> {
    let data: Vec<f32> = rows.flat_map(|v| [v.x as f32, v.y as f32, v.z as f32]).collect();
    Tensor::from_data(TensorData::new(data, [b, n, 3]), device)
}

/// Images `[b, 3, h, w]` and targets of a batch (one image size); `norm` maps camera centres.
pub fn batch(items: &[&Item], norm: &SceneNorm, device: &Device) -> (Tensor<4>, Targets) {
    let b = items.len();
    let (width, height) = (items[0].width, items[0].height);
    let n = items[0].d_cam.len();
    let pixels: Vec<f32> = items.iter().flat_map(|it| it.image_chw.iter().copied()).collect();
    let images = Tensor::from_data(TensorData::new(pixels, [b, 3, height, width]), device);
    let rotations: Vec<DMat3> = items.iter().map(|it| DMat3::from_mat4(it.camera.c2w)).collect();
    let centres: Vec<f32> = items.iter().flat_map(|it| norm.to_norm(it.camera.c2w.w_axis.truncate()).to_array().map(|v| v as f32)).collect();
    let targets = Targets {
        rays_bn3: vecs_to_tensor(items.iter().flat_map(|it| it.rays.iter().copied()), b, n, device),
        points_bn3: vecs_to_tensor(items.iter().flat_map(|it| it.points.iter().copied()), b, n, device),
        d_cam_bn3: vecs_to_tensor(items.iter().flat_map(|it| it.d_cam.iter().copied()), b, n, device),
        r_b33: crate::solver::mats_to_tensor(&rotations, device),
        t_b3: Tensor::from_data(TensorData::new(centres, [b, 3]), device),
    };
    (images, targets)
}
