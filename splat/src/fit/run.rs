//! The fitting loop (3DGS-MCMC as gsplat's `simple_trainer --strategy mcmc`), one step per
//! submission: forward → loss (0.8 L1 + 0.2 (1 - SSIM), optional depth L1) → backward →
//! opacity/scale regularisation gradients → Adam → position noise. Every refine step of the
//! MCMC schedule reads the model back, relocates dead Gaussians and grows the set on the CPU,
//! resets the touched Adam moments and uploads the model again.
//!
//! Datasets are not known here: the caller passes [`TrainView`]s (pose, intrinsics, target
//! images). Checkpoints ([`Checkpoint`]) carry the model, the Adam moments and the step, so
//! a killed run resumes where its last checkpoint left it.

use std::time::Instant;

use anyhow::{ensure, Result};
use rand::seq::SliceRandom;
use rand::SeedableRng;
use serde::{Deserialize, Serialize};

use super::adam::{AdamConfig, GaussianAdam, ParamBuffers, ParamGroup};
use super::loss::{LossConfig, LossPlan};
use super::mcmc::{refine, McmcConfig, McmcKernels, NoiseBinding, RegGradBinding};
use crate::backward::{Backward, Gradients, V_PROJECTED_STRIDE};
use crate::camera::Camera;
use crate::gaussians::Gaussians;
use crate::gpu::{buffers, GpuContext, GpuError};
use crate::gpu::kernels::ShaderFeatures;
use crate::render::{GpuScene, RenderOptions, Renderer};

/// Factor on the camera extent for the means' learning rate (gsplat simple_trainer:
/// `scene_scale = parser.scene_scale * 1.1`).
pub const SCENE_SCALE_MARGIN: f64 = 1.1;

/// One training image.
#[derive(Clone, Debug)]
pub struct TrainView {
    pub name: String,
    pub camera: Camera,
    /// `[h][w][3]` linear RGB in [0, 1].
    pub rgb: Vec<f32>,
    /// `[h][w]` camera-z depth in metres, 0 where unknown; registered to `camera`.
    pub depth: Option<Vec<f32>>,
}

/// Settings of a fit; the learning rates, MCMC constants and loss weights have their own
/// typed defaults ([`AdamConfig`], [`McmcConfig`], [`LossConfig`]).
#[derive(Clone, Debug)]
pub struct FitConfig {
    /// Optimisation steps (one image each).
    pub iters: u32,
    pub mcmc: McmcConfig,
    pub loss: LossConfig,
    pub adam: AdamConfig,
    pub background: [f32; 3],
    /// Read the loss back every this many steps (a GPU sync) for the log.
    pub log_every: u32,
    /// Steps between checkpoints, and one at the last step, so that a rerun of a finished fit
    /// has nothing left to run (0: none).
    pub checkpoint_every: u32,
    /// Seed of the image order.
    pub seed: u64,
    /// Sum the backward's gradients in fixed point, so that a fit with the same inputs and
    /// seeds gives the same bits on every run of one machine ([`crate::backward`]); float
    /// atomics otherwise.
    pub deterministic: bool,
}

/// What the loop reports while it runs.
pub enum FitEvent<'a> {
    /// The loss of the step's image, read back every `log_every` steps.
    Log { step: u32, loss: f64, l1: f64, ssim: f64, depth_l1: f64, psnr: f64, gaussians: usize },
    /// A checkpoint to persist (every `checkpoint_every` steps, and at the last step).
    Checkpoint(&'a Checkpoint),
    /// One step finished (for progress bars).
    Step { step: u32 },
}

/// Everything needed to resume: the model, Adam's moments and the next step.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Checkpoint {
    /// The next step to run.
    pub step: u32,
    #[serde(skip)]
    pub gaussians: Gaussians,
    /// Per group (in [`ParamGroup::ALL`] order): first and second moments.
    #[serde(skip)]
    pub moments: Vec<(Vec<f32>, Vec<f32>)>,
    /// Loss log so far: (step, total loss).
    pub curve: Vec<(u32, f64)>,
}

/// Result of a fit.
pub struct FitOutcome {
    pub gaussians: Gaussians,
    pub curve: Vec<(u32, f64)>,
    pub seconds: f64,
    pub steps_run: u32,
}

/// gsplat's scene scale from camera centres: the largest distance to their mean, times 1.1.
pub fn scene_scale(cameras: &[Camera]) -> f64 {
    let n = cameras.len().max(1) as f64;
    let mean = cameras.iter().map(|c| c.centre()).sum::<glam::DVec3>() / n;
    let radius = cameras.iter().map(|c| (c.centre() - mean).length()).fold(0.0, f64::max);
    radius.max(1e-3) * SCENE_SCALE_MARGIN
}

/// GPU state that follows the Gaussian count (rebuilt after each refine step).
struct Model {
    scene: GpuScene,
    grads: Gradients,
    noise: NoiseBinding,
    reg: RegGradBinding,
}

impl Model {
    fn new(renderer: &Renderer, mcmc_kernels: &McmcKernels, g: &Gaussians, cfg: &McmcConfig, deterministic: bool) -> Result<Self> {
        let d = &renderer.ctx.device;
        let scene = renderer.upload(g)?;
        let grads = Gradients::new(d, scene.num_gaussians, scene.sh_degree, deterministic);
        let noise = NoiseBinding::new(d, mcmc_kernels, &scene);
        let reg = RegGradBinding::new(d, mcmc_kernels, &scene, &grads.opacity_logits, &grads.log_scales, cfg.opacity_reg, cfg.scale_reg);
        Ok(Model { scene, grads, noise, reg })
    }

    fn grad_buffers(&self) -> ParamBuffers<'_> {
        let g = &self.grads;
        ParamBuffers {
            means: &g.means,
            log_scales: &g.log_scales,
            quats: &g.quats,
            opacity_logits: &g.opacity_logits,
            sh_dc: &g.sh_dc,
            sh_rest: g.sh_rest.each_ref(),
        }
    }
}

/// The image order: a fresh seeded permutation of the views per epoch.
fn view_order(views: usize, iters: u32, seed: u64) -> Vec<usize> {
    let mut rng = rand_pcg::Pcg64::seed_from_u64(seed);
    let mut order = Vec::with_capacity(iters as usize);
    while order.len() < iters as usize {
        let mut epoch: Vec<usize> = (0..views).collect();
        epoch.shuffle(&mut rng);
        order.extend(epoch);
    }
    order.truncate(iters as usize);
    order
}

/// PSNR of the last encoded frame's RGB (clamped to [0, 1], as the reports score it) against
/// `target_hw3`; reads the frame back (a GPU sync), so only at log steps.
fn step_psnr(renderer: &Renderer, target_hw3: &[f32]) -> f64 {
    let frame = renderer.frame_buffers().expect("encoded");
    let rgb: Vec<f32> =
        buffers::read_buffer::<f32>(&renderer.ctx, &frame.buf.out_image, target_hw3.len()).into_iter().map(|v| v.clamp(0.0, 1.0)).collect();
    super::loss::psnr(&rgb, target_hw3)
}

/// Bytes per Gaussian of the largest per-Gaussian buffers a fit binds whole, by name: a
/// render's (the parameters' gradients and Adam moments are the parameters' sizes) and the
/// projected-space gradients (and their fixed-point sums in the deterministic mode).
fn per_gaussian_bindings(sh_degree: u32, deterministic: bool) -> Vec<(String, u64)> {
    let mut out = crate::render::per_gaussian_bindings(sh_degree);
    out.push(("the projected-space gradients".to_string(), V_PROJECTED_STRIDE as u64 * 4));
    if deterministic {
        out.push(("the fixed-point gradient sums".to_string(), V_PROJECTED_STRIDE as u64 * 8));
    }
    out
}

/// Fails unless every per-Gaussian binding of a fit of `max_gaussians` fits the adapter, so
/// that a fit whose MCMC cap is beyond the adapter stops before its first step, not when the
/// growth reaches the limit hours later.
/// The error names the largest binding, which sets how many Gaussians fit.
pub fn check_capacity(ctx: &GpuContext, max_gaussians: usize, sh_degree: u32, deterministic: bool) -> Result<(), GpuError> {
    let mut bindings = per_gaussian_bindings(sh_degree, deterministic);
    bindings.sort_by_key(|(_, bytes)| std::cmp::Reverse(*bytes));
    let fits = ctx.device.limits().max_storage_buffer_binding_size / bindings[0].1;
    for (what, bytes) in bindings {
        let what = format!("{what} of {max_gaussians} Gaussians (the fit's cap; at most {fits} fit this adapter)");
        ctx.check_binding(&what, max_gaussians as u64 * bytes)?;
    }
    Ok(())
}

/// Fits `init` (or the model of `resume`) to `views`.
pub fn fit(
    renderer: &mut Renderer,
    init: Gaussians,
    views: &[TrainView],
    cfg: &FitConfig,
    resume: Option<Checkpoint>,
    mut on_event: impl FnMut(FitEvent<'_>) -> Result<()>,
) -> Result<FitOutcome> {
    let (w, h) = check_views(views)?;
    let start = resume.as_ref().map_or(&init, |c| &c.gaussians);
    check_capacity(&renderer.ctx, cfg.mcmc.cap_max.max(start.len()), start.sh_degree, cfg.deterministic)?;
    let started = Instant::now();
    let (gaussians, first_step, mut curve, moments) = match resume {
        Some(c) => (c.gaussians, c.step, c.curve, Some(c.moments)),
        None => (init, 0, Vec::new(), None),
    };
    let has_depth = views.iter().all(|v| v.depth.is_some());
    let mut run = FitRun::new(renderer, &gaussians, (w, h), has_depth, cfg, moments)?;
    drop(gaussians);
    let order = view_order(views.len(), cfg.iters, cfg.seed);
    for step in first_step..cfg.iters {
        let view = &views[order[step as usize]];
        run.step(renderer, view, step)?;
        if cfg.log_every > 0 && step % cfg.log_every == 0 {
            let (t, psnr, gaussians) = run.log(renderer, view)?;
            curve.push((step, t.total));
            on_event(FitEvent::Log { step, loss: t.total, l1: t.l1, ssim: t.ssim, depth_l1: t.depth_l1, psnr, gaussians })?;
        }
        if cfg.mcmc.is_refine_step(step, cfg.iters) {
            run.refine(renderer, step)?;
        }
        let next = step + 1;
        if cfg.checkpoint_every > 0 && (next % cfg.checkpoint_every == 0 || next == cfg.iters) {
            on_event(FitEvent::Checkpoint(&run.checkpoint(renderer, next, &curve)))?;
        }
        on_event(FitEvent::Step { step })?;
    }
    let gaussians = run.gaussians(renderer);
    Ok(FitOutcome { gaussians, curve, seconds: started.elapsed().as_secs_f64(), steps_run: cfg.iters.saturating_sub(first_step) })
}

/// The views' shared size; fails on an empty set, mixed sizes or an image of the wrong length.
fn check_views(views: &[TrainView]) -> Result<(u32, u32)> {
    ensure!(!views.is_empty(), "no training views");
    let (w, h) = (views[0].camera.width, views[0].camera.height);
    for v in views {
        ensure!((v.camera.width, v.camera.height) == (w, h), "{}: training views must share one size ({w}x{h})", v.name);
        ensure!(v.rgb.len() == (w * h * 3) as usize, "{}: rgb has {} values, expected {}", v.name, v.rgb.len(), w * h * 3);
    }
    Ok((w, h))
}

/// The GPU state of a running fit: kernels, loss plan, target and image-gradient buffers, the
/// model (rebuilt at refine steps) and Adam.
struct FitRun<'c> {
    cfg: &'c FitConfig,
    backward: Backward,
    mcmc_kernels: McmcKernels,
    loss: LossPlan,
    /// `[h][w][3]` RGB and `[h][w]` depth of the step's view.
    target_rgb: wgpu::Buffer,
    target_depth: Option<wgpu::Buffer>,
    /// `[5][h][w]` (rgb `[h][w][3]`, alpha, depth; the rasterizer's layout) loss gradient with
    /// respect to the render.
    v_image: wgpu::Buffer,
    /// The loss's bind group and the render buffer it was made for.
    loss_bindings: Option<(wgpu::Buffer, super::loss::LossBindings)>,
    /// `None` only inside [`Self::refine`], between dropping the old model and uploading the new.
    model: Option<Model>,
    adam: GaussianAdam,
}

impl<'c> FitRun<'c> {
    fn new(
        renderer: &Renderer,
        gaussians: &Gaussians,
        (w, h): (u32, u32),
        has_depth: bool,
        cfg: &'c FitConfig,
        moments: Option<Vec<(Vec<f32>, Vec<f32>)>>,
    ) -> Result<Self> {
        let features = ShaderFeatures { deterministic: cfg.deterministic, ..ShaderFeatures::of(&renderer.ctx) };
        let d = &renderer.ctx.device;
        let mcmc_kernels = McmcKernels::new(d);
        let loss_cfg = if has_depth { cfg.loss } else { LossConfig { lambda_depth: 0.0, ..cfg.loss } };
        let model = Model::new(renderer, &mcmc_kernels, gaussians, &cfg.mcmc, cfg.deterministic)?;
        let adam = GaussianAdam::new(&renderer.ctx, model.scene.num_gaussians, model.scene.sh_degree, cfg.adam)?;
        for (group, (m1, m2)) in ParamGroup::ALL.iter().zip(moments.iter().flatten()) {
            adam.write_moments(&renderer.ctx, *group, m1, m2);
        }
        Ok(FitRun {
            cfg,
            backward: Backward::new(d, features),
            mcmc_kernels,
            loss: LossPlan::new(&renderer.ctx, w, h, loss_cfg)?,
            target_rgb: buffers::storage(d, "target_rgb", (w * h * 3) as u64 * 4),
            target_depth: has_depth.then(|| buffers::storage(d, "target_depth", (w * h) as u64 * 4)),
            v_image: buffers::storage(d, "v_image", (w * h) as u64 * crate::render::OUTPUT_PLANES * 4),
            loss_bindings: None,
            model: Some(model),
            adam,
        })
    }

    /// One optimisation step on `view`, in one submission: forward, loss, backward,
    /// regularisation gradients, Adam, position noise.
    fn step(&mut self, renderer: &mut Renderer, view: &TrainView, step: u32) -> Result<()> {
        let (d, q) = (renderer.ctx.device.clone(), renderer.ctx.queue.clone());
        let model = self.model.as_ref().expect("a model");
        q.write_buffer(&self.target_rgb, 0, bytemuck::cast_slice(&view.rgb));
        if let (Some(buf), Some(depth)) = (&self.target_depth, &view.depth) {
            q.write_buffer(buf, 0, bytemuck::cast_slice(depth));
        }
        let mut encoder = d.create_command_encoder(&Default::default());
        let opts = RenderOptions { background: self.cfg.background };
        renderer.encode_forward(&mut encoder, &model.scene, &view.camera, &opts)?;
        // The loss reads the frame's output buffer; bind it again only when the renderer
        // reallocated its frame buffers (new scene after a refine step, grown capacity).
        let render_buf = &renderer.frame_buffers().expect("encoded").buf.out_image;
        if self.loss_bindings.as_ref().is_none_or(|(bound, _)| bound != render_buf) {
            let bindings = self.loss.bind(&d, render_buf, &self.target_rgb, self.target_depth.as_ref(), &self.v_image);
            self.loss_bindings = Some((render_buf.clone(), bindings));
        }
        {
            let mut pass = encoder.begin_compute_pass(&Default::default());
            self.loss.encode(&mut pass, &self.loss_bindings.as_ref().expect("bound").1);
        }
        self.backward.encode(renderer, &mut encoder, &model.scene, &self.v_image, &model.grads);
        {
            let mut pass = encoder.begin_compute_pass(&Default::default());
            model.reg.encode(&self.mcmc_kernels, &mut pass);
            self.adam.step(&renderer.ctx, &mut pass, &ParamBuffers::of_scene(&model.scene), &model.grad_buffers(), step);
            let lr_means = self.adam.cfg.lr.means_at(step, self.adam.cfg.total_steps, self.adam.cfg.scene_scale) as f32;
            let mcmc = &self.cfg.mcmc;
            model.noise.encode(&q, &self.mcmc_kernels, &mut pass, step, mcmc.noise_seed(), mcmc.noise_scaler(lr_means));
        }
        q.submit([encoder.finish()]);
        Ok(())
    }

    /// The step's loss terms, its PSNR on `view` and the Gaussian count (GPU syncs, so only
    /// every `log_every` steps).
    fn log(&self, renderer: &mut Renderer, view: &TrainView) -> Result<(super::loss::LossTerms, f64, usize)> {
        // Checked with the log, not every step (a GPU sync): a frame whose intersection
        // list overflowed rendered without its farthest entries; the buffers grow then.
        let scene = &self.model.as_ref().expect("a model").scene;
        renderer.check_overflow(scene)?;
        let t = self.loss.read_terms(&renderer.ctx);
        let psnr = step_psnr(renderer, &view.rgb);
        Ok((t, psnr, scene.num_gaussians as usize))
    }

    /// An MCMC refine step: reads the model back, relocates and grows it on the CPU, uploads
    /// it again and resets the touched Adam moments.
    fn refine(&mut self, renderer: &Renderer, step: u32) -> Result<()> {
        let mut gaussians = self.gaussians(renderer);
        let report = refine(&mut gaussians, &self.cfg.mcmc, step);
        // Free the old buffers first: near the cap, old and new together would need twice
        // the parameters and gradients of the 2 GiB heap of some adapters.
        self.model = None;
        let model = self.model.insert(Model::new(renderer, &self.mcmc_kernels, &gaussians, &self.cfg.mcmc, self.cfg.deterministic)?);
        let mut encoder = renderer.ctx.device.create_command_encoder(&Default::default());
        self.adam.resize(&renderer.ctx, &mut encoder, model.scene.num_gaussians)?;
        renderer.ctx.queue.submit([encoder.finish()]);
        self.adam.reset_moments_of(&renderer.ctx, &report.touched);
        Ok(())
    }

    /// The model as it stands on the GPU (a sync).
    fn gaussians(&self, renderer: &Renderer) -> Gaussians {
        self.model.as_ref().expect("a model").scene.download(&renderer.ctx)
    }

    /// A checkpoint whose next step is `next`.
    fn checkpoint(&self, renderer: &Renderer, next: u32, curve: &[(u32, f64)]) -> Checkpoint {
        Checkpoint {
            step: next,
            gaussians: self.gaussians(renderer),
            moments: ParamGroup::ALL.iter().map(|g| self.adam.read_moments(&renderer.ctx, *g)).collect(),
            curve: curve.to_vec(),
        }
    }
}
