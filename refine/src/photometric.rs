//! Photometric refinement: gradient steps on the camera pose that lower the difference between
//! the splat render and the query, through the rasterizer's backward pass
//! (`splat::backward`, whose pose gradient is d loss / d world-to-camera `[R | t]`).
//!
//! Loss per level: `mean over covered pixels and channels of (a_c r + b_c - q)^2`, where `r` is
//! the render, `q` the query, and `(a_c, b_c)` a per-channel gain and offset refit by least
//! squares every step (held fixed in the gradient), so exposure and white balance do not pull
//! the pose. The pose moves by a left-multiplied twist on world-to-camera, `W <- exp(xi) W`,
//! with Adam on the six twist coordinates; coarse to fine over a few image scales. The pose
//! gradient covers the projection only (not the SH view direction), as the backward pass does.

use anyhow::Result;
use glam::{DMat3, DMat4, DVec3};
use splat::backward::{Backward, Gradients};
use splat::camera::Camera;
use splat::constants::OUTPUT_PLANES;
use splat::gpu::buffers;
use splat::render::{GpuScene, RenderOptions, Renderer};

use crate::pnp::{apply_twist, rigid_inverse};

/// Photometric settings.
#[derive(Clone, Debug, PartialEq)]
pub struct PhotometricConfig {
    /// Image scales, coarse to fine (1 = the query's size).
    pub scales: Vec<f64>,
    /// Adam steps per scale.
    pub steps: usize,
    /// Adam learning rates: rotation (rad per step) and translation (scene metres per step).
    pub lr_rot: f64,
    pub lr_trans: f64,
    /// The learning rate decays geometrically to this share over a scale's steps.
    pub lr_final_share: f64,
    /// Rendered alpha above which a pixel counts in the loss.
    pub min_alpha: f32,
}

impl Default for PhotometricConfig {
    fn default() -> Self {
        PhotometricConfig { scales: vec![0.25, 0.5, 1.0], steps: 40, lr_rot: 2e-3, lr_trans: 4e-3, lr_final_share: 0.1, min_alpha: 0.5 }
    }
}

/// Fewest covered pixels (rendered alpha above `min_alpha`) a step's gain and offset are fit
/// over; with fewer the step scores an infinite loss and the scale keeps its best pose.
const MIN_COVERED_PIXELS: usize = 16;
/// Bounds of the per-channel gain: two stops of exposure either way, so that a nearly flat
/// render cannot be stretched onto the query.
const GAIN_RANGE: (f64, f64) = (0.25, 4.0);
/// Spread (sum of squared deviations) of a render channel below which its gain is not fit
/// (it stays 1; a flat channel has no gain to fit).
const GAIN_MIN_SPREAD: f64 = 1e-9;
/// Smallest side a coarse scale renders at.
const MIN_SCALE_SIDE: u32 = 8;

/// Adam (Kingma & Ba 2015) with the usual betas on a 6-vector.
struct Adam {
    m: [f64; 6],
    v: [f64; 6],
    t: i32,
}

impl Adam {
    const B1: f64 = 0.9;
    const B2: f64 = 0.999;
    const EPS: f64 = 1e-12;

    fn new() -> Self {
        Adam { m: [0.0; 6], v: [0.0; 6], t: 0 }
    }

    fn step(&mut self, g: &[f64; 6], lr: &[f64; 6]) -> [f64; 6] {
        self.t += 1;
        let (c1, c2) = (1.0 - Self::B1.powi(self.t), 1.0 - Self::B2.powi(self.t));
        std::array::from_fn(|i| {
            self.m[i] = Self::B1 * self.m[i] + (1.0 - Self::B1) * g[i];
            self.v[i] = Self::B2 * self.v[i] + (1.0 - Self::B2) * g[i] * g[i];
            -lr[i] * (self.m[i] / c1) / ((self.v[i] / c2).sqrt() + Self::EPS)
        })
    }
}

/// d loss / d twist from d loss / d world-to-camera `[R | t]` (row-major 3x4):
/// `dW = [omega]x W`, `dt = omega x t + nu`.
pub fn twist_gradient(g: &[[f32; 4]; 3], w2c: &DMat4) -> [f64; 6] {
    let rot = DMat3::from_mat4(*w2c);
    let t = w2c.w_axis.truncate();
    let mut out = [0.0; 6];
    for (axis, o) in out.iter_mut().enumerate().take(3) {
        let mut omega = DVec3::ZERO;
        omega[axis] = 1.0;
        let skew = DMat3::from_cols(DVec3::new(0.0, omega.z, -omega.y), DVec3::new(-omega.z, 0.0, omega.x), DVec3::new(omega.y, -omega.x, 0.0));
        let d_rot = skew * rot;
        let d_t = omega.cross(t);
        let mut s = 0.0;
        for (r, row) in g.iter().enumerate().take(3) {
            for (c, v) in row[..3].iter().enumerate() {
                s += *v as f64 * d_rot.col(c)[r];
            }
            s += row[3] as f64 * d_t[r];
        }
        *o = s;
    }
    for r in 0..3 {
        out[3 + r] = g[r][3] as f64;
    }
    out
}

/// The loss of a render against the query (`rgb`, `query`: `[hw, 3]`; `alpha`: `[hw]`) and
/// d loss / d the render's output planes (`OUTPUT_PLANES * hw`, the rasterizer's layout: RGB
/// interleaved, then alpha and depth, which the loss does not depend on).
pub fn loss_and_gradient(rgb: &[f32], alpha: &[f32], query: &[f32], min_alpha: f32) -> (f64, Vec<f32>) {
    let n = alpha.len();
    let mask: Vec<bool> = alpha.iter().map(|a| *a > min_alpha).collect();
    let count = mask.iter().filter(|m| **m).count();
    let mut grad = vec![0.0f32; OUTPUT_PLANES as usize * n];
    if count < MIN_COVERED_PIXELS {
        return (f64::INFINITY, grad);
    }
    let mut gain = [1.0f64; 3];
    let mut offset = [0.0f64; 3];
    for c in 0..3 {
        let (mut sr, mut sq, mut srr, mut srq) = (0.0f64, 0.0f64, 0.0f64, 0.0f64);
        for i in (0..n).filter(|&i| mask[i]) {
            let (r, q) = (rgb[3 * i + c] as f64, query[3 * i + c] as f64);
            sr += r;
            sq += q;
            srr += r * r;
            srq += r * q;
        }
        let k = count as f64;
        let var = srr - sr * sr / k;
        if var > GAIN_MIN_SPREAD {
            gain[c] = ((srq - sr * sq / k) / var).clamp(GAIN_RANGE.0, GAIN_RANGE.1);
        }
        offset[c] = (sq - gain[c] * sr) / k;
    }
    let norm = 1.0 / (3.0 * count as f64);
    let mut loss = 0.0;
    for i in (0..n).filter(|&i| mask[i]) {
        for c in 0..3 {
            let e = gain[c] * rgb[3 * i + c] as f64 + offset[c] - query[3 * i + c] as f64;
            loss += e * e * norm;
            grad[3 * i + c] = (2.0 * gain[c] * e * norm) as f32;
        }
    }
    (loss, grad)
}

/// A query image as f32 RGB at `width x height`.
pub fn query_plane(img: &image::RgbImage, width: u32, height: u32) -> Vec<f32> {
    let img = if img.dimensions() == (width, height) {
        img.clone()
    } else {
        image::imageops::resize(img, width, height, image::imageops::FilterType::Triangle)
    };
    img.as_raw().iter().map(|v| *v as f32 / 255.0).collect()
}

/// GPU state of the photometric mode for one scene.
pub struct Photometric {
    backward: Backward,
    grads: Gradients,
}

/// One photometric run's record.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct PhotometricTrace {
    /// Loss at the start and the end of each scale.
    pub losses: Vec<(f64, f64)>,
    pub steps: usize,
}

impl Photometric {
    pub fn new(renderer: &Renderer, scene: &GpuScene) -> Self {
        // Fixed-point sums: a refinement repeats to the bit (splat::backward).
        let features = splat::gpu::kernels::ShaderFeatures { deterministic: true, ..splat::gpu::kernels::ShaderFeatures::of(&renderer.ctx) };
        Photometric {
            backward: Backward::new(&renderer.ctx.device, features),
            grads: Gradients::new(&renderer.ctx.device, scene.num_gaussians, scene.sh_degree, features.deterministic),
        }
    }

    /// Refines `init` (query-sized camera) against `query`; returns the camera-to-world after the
    /// last step that lowered the loss at the finest scale, and the trace.
    pub fn refine(
        &self,
        renderer: &mut Renderer,
        scene: &GpuScene,
        opts: &RenderOptions,
        query: &image::RgbImage,
        init: &Camera,
        cfg: &PhotometricConfig,
    ) -> Result<(DMat4, PhotometricTrace)> {
        let mut w2c = init.w2c();
        let mut trace = PhotometricTrace::default();
        for &scale in &cfg.scales {
            let side = |v: u32| ((v as f64 * scale).round() as u32).max(MIN_SCALE_SIDE);
            let base = init.resized(side(init.width), side(init.height));
            let (first, best) = self.refine_scale(renderer, scene, opts, query, &base, w2c, cfg, &mut trace.steps)?;
            // The pose after the last step has not been scored; keep the best scored one.
            w2c = best.1;
            trace.losses.push((first, best.0));
        }
        Ok((rigid_inverse(&w2c), trace))
    }

    /// Adam steps at one scale (`base`: the camera at that size) from world-to-camera `w2c`;
    /// returns the first loss and the best (loss, world-to-camera) scored, and counts the steps
    /// taken into `steps`.
    #[allow(clippy::too_many_arguments)]
    fn refine_scale(
        &self,
        renderer: &mut Renderer,
        scene: &GpuScene,
        opts: &RenderOptions,
        query: &image::RgbImage,
        base: &Camera,
        mut w2c: DMat4,
        cfg: &PhotometricConfig,
        steps: &mut usize,
    ) -> Result<(f64, (f64, DMat4))> {
        let (w, h) = (base.width, base.height);
        let target = query_plane(query, w, h);
        let mut adam = Adam::new();
        let mut best = (f64::INFINITY, w2c);
        let mut first = f64::NAN;
        let v_image = buffers::storage(&renderer.ctx.device, "photometric_v_image", OUTPUT_PLANES as u64 * w as u64 * h as u64 * 4);
        for step in 0..cfg.steps {
            let cam = Camera { c2w: rigid_inverse(&w2c), ..*base };
            let out = renderer.render(scene, &cam, opts)?;
            let (loss, grad) = loss_and_gradient(&out.rgb, &out.alpha, &target, cfg.min_alpha);
            if step == 0 {
                first = loss;
            }
            if loss < best.0 {
                best = (loss, w2c);
            }
            if !loss.is_finite() {
                break;
            }
            let tg = twist_gradient(&self.pose_gradient(renderer, scene, &v_image, &grad), &w2c);
            let decay = cfg.lr_final_share.powf(step as f64 / cfg.steps.max(1) as f64);
            let (lr, lt) = (cfg.lr_rot * decay, cfg.lr_trans * decay);
            let d = adam.step(&tg, &[lr, lr, lr, lt, lt, lt]);
            w2c = apply_twist(&w2c, DVec3::new(d[0], d[1], d[2]), DVec3::new(d[3], d[4], d[5]));
            *steps += 1;
        }
        Ok((first, best))
    }

    /// d loss / d world-to-camera `[R | t]` (row-major 3x4) of the renderer's last frame, from
    /// d loss / d its output planes `grad`: the backward pass, then the sum of its
    /// per-workgroup partials.
    fn pose_gradient(&self, renderer: &Renderer, scene: &GpuScene, v_image: &wgpu::Buffer, grad: &[f32]) -> [[f32; 4]; 3] {
        // The renderer's last frame is the one scored: its backward pass needs no new forward.
        renderer.ctx.queue.write_buffer(v_image, 0, bytemuck::cast_slice(grad));
        let mut encoder = renderer.ctx.device.create_command_encoder(&Default::default());
        self.backward.encode(renderer, &mut encoder, scene, v_image, &self.grads);
        renderer.ctx.queue.submit([encoder.finish()]);
        let partials: Vec<f32> = buffers::read_buffer(&renderer.ctx, &self.grads.pose_partials, (self.grads.pose_partials.size() / 4) as usize);
        let mut g = [[0.0f32; 4]; 3];
        for chunk in partials.chunks(splat::backward::POSE_PARTIAL_STRIDE) {
            for (k, v) in chunk.iter().enumerate() {
                g[k / 4][k % 4] += v;
            }
        }
        g
    }
}
