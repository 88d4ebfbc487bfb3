//! Adam on the GPU for the six parameter groups of a Gaussian scene (`shaders/adam.wgsl`,
//! `shaders/adam_reset.wgsl`).
//!
//! Semantics are PyTorch's `torch.optim.Adam` (one optimizer per group, as gsplat's
//! `simple_trainer.py` `create_splats_with_optimizers`): `m = β1 m + (1-β1) g`,
//! `v = β2 v + (1-β2) g²`, `p -= lr m̂ / (sqrt(v̂) + eps)` with bias corrections by the step
//! count. Learning rates are gsplat's (the `mcmc` preset keeps the simple_trainer defaults):
//! [`LearningRates`]; the means' rate decays exponentially to 0.01x over the run
//! ([`means_lr`], gsplat `ExponentialLR(gamma = 0.01 ** (1 / max_steps))`).
//!
//! [`GaussianAdam`] owns the moments; the parameters and gradients are the caller's buffers
//! (the parameters those of [`crate::render::GpuScene`]), updated in place. MCMC relocation
//! resets the moments of given Gaussians ([`GaussianAdam::reset_moments`]) and growth resizes
//! them ([`GaussianAdam::resize`]; new entries zero). CPU twins: [`adam_reference`],
//! [`adam_reset_reference`].

use bytemuck::{Pod, Zeroable};

use crate::constants::WG_SIZE;
use crate::gaussians::{join_rows, sh_band_floats, sh_rest_coeffs, split_rows, SH_REST_BANDS};
use crate::gpu::kernels::{kernel_spec, Binding, Kernel, KernelSpec};
use crate::gpu::{buffers, grid, GpuContext, GpuError};
use crate::render::GpuScene;

/// `AdamParams` in `shaders/adam.wgsl` (48 bytes).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, Pod, Zeroable)]
pub struct AdamParams {
    pub n: u32,
    /// 1: zero the gradient after the update.
    pub zero_grad: u32,
    pub pad0: [u32; 2],
    pub lr: f32,
    pub beta1: f32,
    pub beta2: f32,
    pub eps: f32,
    /// `1 - β1`, `1 - β2`, computed in f64.
    pub one_minus_beta1: f32,
    pub one_minus_beta2: f32,
    /// `1 - β1^t`.
    pub bias_correction1: f32,
    /// `sqrt(1 - β2^t)`.
    pub bias_correction2_sqrt: f32,
}

/// `ResetParams` in `shaders/adam_reset.wgsl` (16 bytes).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, Pod, Zeroable)]
pub struct ResetParams {
    /// Gaussians to reset.
    pub count: u32,
    /// Floats per Gaussian in the group.
    pub stride: u32,
    pub pad: [u32; 2],
}

use Binding::{Storage as R, StorageRw as W};

/// One Adam step over a flat array.
pub const ADAM: KernelSpec = kernel_spec!("adam.wgsl", "adam", &[Binding::Uniform(std::mem::size_of::<AdamParams>()), W, W, W, W]);
/// Zeroes the moments of selected Gaussians.
pub const ADAM_RESET: KernelSpec = kernel_spec!("adam_reset.wgsl", "adam_reset", &[Binding::Uniform(std::mem::size_of::<ResetParams>()), R, W, W]);

/// The optimizer's kernels, for [`crate::gpu::kernels::REGISTRY`].
pub const SPECS: &[&KernelSpec] = &[&ADAM, &ADAM_RESET];

/// Per-group learning rates. Defaults are gsplat `examples/simple_trainer.py` `Config`
/// (`means_lr`, `scales_lr`, `quats_lr`, `opacities_lr`, `sh0_lr`, `shN_lr`), which its `mcmc`
/// preset keeps (DESIGN.md "Optimizer").
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LearningRates {
    /// Initial rate of the means, per unit of scene scale (gsplat multiplies by `scene_scale`):
    /// 1.6e-4.
    pub means: f64,
    /// Factor the means' rate has decayed to at the last step: 0.01 (gsplat
    /// `ExponentialLR(gamma = 0.01 ** (1.0 / max_steps))`).
    pub means_final_factor: f64,
    /// Log-scales: 5e-3.
    pub log_scales: f64,
    /// Quaternions: 1e-3.
    pub quats: f64,
    /// Opacity logits: 5e-2.
    pub opacity: f64,
    /// SH DC: 2.5e-3.
    pub sh_dc: f64,
    /// SH rest: 2.5e-3 / 20.
    pub sh_rest: f64,
}

impl Default for LearningRates {
    fn default() -> Self {
        LearningRates {
            means: 1.6e-4,
            means_final_factor: 0.01,
            log_scales: 5e-3,
            quats: 1e-3,
            opacity: 5e-2,
            sh_dc: 2.5e-3,
            sh_rest: 2.5e-3 / 20.0,
        }
    }
}

impl LearningRates {
    /// The means' rate at (0-based) `step` of `total_steps`: `means · scene_scale ·
    /// final_factor^(step / total_steps)`, i.e. gsplat's exponential decay (the rate used at
    /// step s is `lr0 · γ^s`, γ = final_factor^(1 / total_steps)).
    pub fn means_at(&self, step: u32, total_steps: u32, scene_scale: f64) -> f64 {
        let t = step as f64 / total_steps.max(1) as f64;
        self.means * scene_scale * self.means_final_factor.powf(t)
    }

    /// The rate of `group` at `step`.
    pub fn of(&self, group: ParamGroup, step: u32, total_steps: u32, scene_scale: f64) -> f64 {
        match group {
            ParamGroup::Means => self.means_at(step, total_steps, scene_scale),
            ParamGroup::LogScales => self.log_scales,
            ParamGroup::Quats => self.quats,
            ParamGroup::OpacityLogits => self.opacity,
            ParamGroup::ShDc => self.sh_dc,
            ParamGroup::ShRest => self.sh_rest,
        }
    }
}

/// The means' learning rate at `step` of `total_steps` with the default rates:
/// `1.6e-4 · scene_scale · 0.01^(step / total_steps)`.
pub fn means_lr(step: u32, total_steps: u32, scene_scale: f64) -> f64 {
    LearningRates::default().means_at(step, total_steps, scene_scale)
}

/// Optimizer settings. Defaults: gsplat simple_trainer (`betas = (0.9, 0.999)`, `eps = 1e-15`
/// in `create_splats_with_optimizers`, batch size 1; 30,000 steps; scene scale 1).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AdamConfig {
    pub lr: LearningRates,
    pub beta1: f64,
    pub beta2: f64,
    pub eps: f64,
    /// Scene scale the means' rate is multiplied by (gsplat `scene_scale`: the camera extent).
    pub scene_scale: f64,
    /// Steps of the run, for the means' decay (gsplat `max_steps` 30,000).
    pub total_steps: u32,
    /// Zero each gradient after its step, so that the backward pass can accumulate into it.
    pub zero_grad: bool,
}

impl Default for AdamConfig {
    fn default() -> Self {
        AdamConfig {
            lr: LearningRates::default(),
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-15,
            scene_scale: 1.0,
            total_steps: 30_000,
            zero_grad: true,
        }
    }
}

/// The parameter groups of a Gaussian scene, each its own optimizer (as gsplat).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum ParamGroup {
    /// `[n][3]`
    Means,
    /// `[n][3]`
    LogScales,
    /// `[n][4]`
    Quats,
    /// `[n]`
    OpacityLogits,
    /// `[n][3]`
    ShDc,
    /// `[n][(deg+1)² - 1][3]`
    ShRest,
}

impl ParamGroup {
    pub const ALL: [ParamGroup; 6] =
        [ParamGroup::Means, ParamGroup::LogScales, ParamGroup::Quats, ParamGroup::OpacityLogits, ParamGroup::ShDc, ParamGroup::ShRest];

    pub fn name(self) -> &'static str {
        match self {
            ParamGroup::Means => "means",
            ParamGroup::LogScales => "log_scales",
            ParamGroup::Quats => "quats",
            ParamGroup::OpacityLogits => "opacity_logits",
            ParamGroup::ShDc => "sh_dc",
            ParamGroup::ShRest => "sh_rest",
        }
    }

    /// Floats per Gaussian, over all of the group's parts.
    pub fn stride(self, sh_degree: u32) -> usize {
        match self {
            ParamGroup::Means | ParamGroup::LogScales | ParamGroup::ShDc => 3,
            ParamGroup::Quats => 4,
            ParamGroup::OpacityLogits => 1,
            ParamGroup::ShRest => 3 * sh_rest_coeffs(sh_degree),
        }
    }

    /// Floats per Gaussian of each GPU buffer of the group: one buffer, or the SH rest's
    /// bands ([`sh_band_floats`]). A Gaussian's row in [`ParamGroup::stride`] is their
    /// concatenation.
    pub fn part_strides(self, sh_degree: u32) -> Vec<usize> {
        match self {
            ParamGroup::ShRest => sh_band_floats(sh_degree).to_vec(),
            _ => vec![self.stride(sh_degree)],
        }
    }
}

/// One flat f32 buffer per parameter group (the parameters, or their gradients).
#[derive(Clone, Copy, Debug)]
pub struct ParamBuffers<'a> {
    pub means: &'a wgpu::Buffer,
    pub log_scales: &'a wgpu::Buffer,
    pub quats: &'a wgpu::Buffer,
    pub opacity_logits: &'a wgpu::Buffer,
    pub sh_dc: &'a wgpu::Buffer,
    /// By band, as [`GpuScene::sh_rest`].
    pub sh_rest: [&'a wgpu::Buffer; SH_REST_BANDS],
}

impl<'a> ParamBuffers<'a> {
    /// The parameter buffers of an uploaded scene.
    pub fn of_scene(scene: &'a GpuScene) -> Self {
        ParamBuffers {
            means: &scene.means,
            log_scales: &scene.log_scales,
            quats: &scene.quats,
            opacity_logits: &scene.opacity_logits,
            sh_dc: &scene.sh_dc,
            sh_rest: scene.sh_rest.each_ref(),
        }
    }

    /// The buffers of `group`, one per [`ParamGroup::part_strides`] entry.
    pub fn parts(&self, group: ParamGroup) -> &[&'a wgpu::Buffer] {
        match group {
            ParamGroup::Means => std::slice::from_ref(&self.means),
            ParamGroup::LogScales => std::slice::from_ref(&self.log_scales),
            ParamGroup::Quats => std::slice::from_ref(&self.quats),
            ParamGroup::OpacityLogits => std::slice::from_ref(&self.opacity_logits),
            ParamGroup::ShDc => std::slice::from_ref(&self.sh_dc),
            ParamGroup::ShRest => &self.sh_rest,
        }
    }
}

/// The moments of one part of a group (one GPU buffer of it).
struct GroupState {
    group: ParamGroup,
    /// Index into [`ParamGroup::part_strides`].
    part: usize,
    stride: usize,
    /// `[n][stride]` first moment.
    exp_avg: wgpu::Buffer,
    /// `[n][stride]` second moment.
    exp_avg_sq: wgpu::Buffer,
    /// [`AdamParams`], rewritten by every step.
    params: wgpu::Buffer,
    /// [`ResetParams`], rewritten by every reset.
    reset_params: wgpu::Buffer,
}

impl GroupState {
    fn new(ctx: &GpuContext, group: ParamGroup, part: usize, stride: usize, n: u32) -> Result<Self, GpuError> {
        let bytes = n as u64 * stride as u64 * 4;
        let what = match group {
            ParamGroup::ShRest => format!("the Adam moments of the SH band-{} coefficients", part + 1),
            _ => format!("the Adam moments of {}", group.name()),
        };
        ctx.check_binding(&what, bytes)?;
        let d = &ctx.device;
        Ok(GroupState {
            group,
            part,
            stride,
            exp_avg: buffers::storage(d, "adam_exp_avg", bytes),
            exp_avg_sq: buffers::storage(d, "adam_exp_avg_sq", bytes),
            params: buffers::uniform_init(d, "adam_params", &AdamParams::default()),
            reset_params: buffers::uniform_init(d, "adam_reset_params", &ResetParams::default()),
        })
    }
}

/// Adam state of a Gaussian scene: the moments of its six parameter groups (of each of their
/// GPU buffers) and the pipelines.
pub struct GaussianAdam {
    adam: Kernel,
    reset: Kernel,
    pub cfg: AdamConfig,
    num_gaussians: u32,
    sh_degree: u32,
    groups: Vec<GroupState>,
}

impl GaussianAdam {
    /// Zero moments for `num_gaussians` Gaussians of SH degree `sh_degree`.
    pub fn new(ctx: &GpuContext, num_gaussians: u32, sh_degree: u32, cfg: AdamConfig) -> Result<Self, GpuError> {
        let groups = Self::states(ctx, sh_degree, num_gaussians)?;
        Ok(GaussianAdam {
            adam: Kernel::standalone(&ctx.device, &ADAM),
            reset: Kernel::standalone(&ctx.device, &ADAM_RESET),
            cfg,
            num_gaussians,
            sh_degree,
            groups,
        })
    }

    pub fn num_gaussians(&self) -> u32 {
        self.num_gaussians
    }

    pub fn sh_degree(&self) -> u32 {
        self.sh_degree
    }

    /// Zero moments of every part of every group, in [`ParamGroup::ALL`] order.
    fn states(ctx: &GpuContext, sh_degree: u32, n: u32) -> Result<Vec<GroupState>, GpuError> {
        let mut states = Vec::new();
        for group in ParamGroup::ALL {
            for (part, stride) in group.part_strides(sh_degree).into_iter().enumerate() {
                states.push(GroupState::new(ctx, group, part, stride, n)?);
            }
        }
        Ok(states)
    }

    fn parts_of(&self, group: ParamGroup) -> impl Iterator<Item = &GroupState> {
        self.groups.iter().filter(move |s| s.group == group)
    }

    /// Records one Adam step of every group into `pass`: `params` updated in place from
    /// `grads` (zeroed afterwards when `cfg.zero_grad`). `step` is the 0-based iteration: Adam's
    /// step count is `step + 1` and the means' rate is [`LearningRates::means_at`] `step`.
    ///
    /// The step's uniforms are written through the queue, so submit each step before
    /// recording the next one.
    pub fn step(&self, ctx: &GpuContext, pass: &mut wgpu::ComputePass<'_>, params: &ParamBuffers, grads: &ParamBuffers, step: u32) {
        let c = &self.cfg;
        let t = step as i32 + 1;
        let bias_correction1 = 1.0 - c.beta1.powi(t);
        let bias_correction2_sqrt = (1.0 - c.beta2.powi(t)).sqrt();
        pass.set_pipeline(&self.adam.pipeline);
        for s in &self.groups {
            let len = self.num_gaussians as u64 * s.stride as u64;
            if len == 0 {
                continue;
            }
            let (p, g) = (params.parts(s.group)[s.part], grads.parts(s.group)[s.part]);
            assert!(p.size() >= len * 4 && g.size() >= len * 4, "{} buffers hold fewer than {len} floats", s.group.name());
            let uniform = AdamParams {
                n: len as u32,
                zero_grad: c.zero_grad as u32,
                lr: c.lr.of(s.group, step, c.total_steps, c.scene_scale) as f32,
                beta1: c.beta1 as f32,
                beta2: c.beta2 as f32,
                eps: c.eps as f32,
                one_minus_beta1: (1.0 - c.beta1) as f32,
                one_minus_beta2: (1.0 - c.beta2) as f32,
                bias_correction1: bias_correction1 as f32,
                bias_correction2_sqrt: bias_correction2_sqrt as f32,
                ..Default::default()
            };
            ctx.queue.write_buffer(&s.params, 0, bytemuck::bytes_of(&uniform));
            let bind = self.adam.bind(&ctx.device, &[&s.params, p, g, &s.exp_avg, &s.exp_avg_sq]);
            pass.set_bind_group(0, &bind, &[]);
            let (x, y) = grid((len as u32).div_ceil(WG_SIZE));
            pass.dispatch_workgroups(x, y, 1);
        }
    }

    /// Records the reset of the moments of the `count` Gaussians whose ids are in `indices`
    /// (`[count]` u32, each < the Gaussian count) in every group. Uniforms are written through
    /// the queue: one reset per submission.
    pub fn reset_moments(&self, ctx: &GpuContext, pass: &mut wgpu::ComputePass<'_>, indices: &wgpu::Buffer, count: u32) {
        if count == 0 {
            return;
        }
        pass.set_pipeline(&self.reset.pipeline);
        for s in &self.groups {
            if s.stride == 0 {
                continue;
            }
            let uniform = ResetParams { count, stride: s.stride as u32, pad: [0; 2] };
            ctx.queue.write_buffer(&s.reset_params, 0, bytemuck::bytes_of(&uniform));
            let bind = self.reset.bind(&ctx.device, &[&s.reset_params, indices, &s.exp_avg, &s.exp_avg_sq]);
            pass.set_bind_group(0, &bind, &[]);
            let (x, y) = grid((count * s.stride as u32).div_ceil(WG_SIZE));
            pass.dispatch_workgroups(x, y, 1);
        }
    }

    /// Resets the moments of the Gaussians `indices` (uploads them and submits).
    pub fn reset_moments_of(&self, ctx: &GpuContext, indices: &[u32]) {
        if indices.is_empty() {
            return;
        }
        assert!(indices.iter().all(|&i| i < self.num_gaussians), "Gaussian index out of range");
        let buf = buffers::storage_init(&ctx.device, "adam_reset_indices", indices);
        let mut encoder = ctx.device.create_command_encoder(&Default::default());
        {
            let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor { label: Some("adam_reset"), timestamp_writes: None });
            self.reset_moments(ctx, &mut pass, &buf, indices.len() as u32);
        }
        ctx.queue.submit([encoder.finish()]);
    }

    /// Changes the Gaussian count to `n`: the first `min(old, n)` Gaussians keep their moments
    /// (copied by `encoder`), new ones start at zero. Submit `encoder` before the next step.
    pub fn resize(&mut self, ctx: &GpuContext, encoder: &mut wgpu::CommandEncoder, n: u32) -> Result<(), GpuError> {
        if n == self.num_gaussians {
            return Ok(());
        }
        let keep = self.num_gaussians.min(n) as u64;
        let groups = Self::states(ctx, self.sh_degree, n)?;
        for (old, new) in self.groups.iter().zip(&groups) {
            let bytes = keep * old.stride as u64 * 4;
            if bytes > 0 {
                encoder.copy_buffer_to_buffer(&old.exp_avg, 0, &new.exp_avg, 0, bytes);
                encoder.copy_buffer_to_buffer(&old.exp_avg_sq, 0, &new.exp_avg_sq, 0, bytes);
            }
        }
        self.groups = groups;
        self.num_gaussians = n;
        Ok(())
    }

    /// Reads the moments of `group` back, `[n][stride]` each in the group's row layout (the
    /// parts joined; tests, checkpoints).
    pub fn read_moments(&self, ctx: &GpuContext, group: ParamGroup) -> (Vec<f32>, Vec<f32>) {
        let n = self.num_gaussians as usize;
        let widths = group.part_strides(self.sh_degree);
        let (m, v): (Vec<_>, Vec<_>) = self
            .parts_of(group)
            .map(|s| (buffers::read_buffer(ctx, &s.exp_avg, n * s.stride), buffers::read_buffer(ctx, &s.exp_avg_sq, n * s.stride)))
            .unzip();
        (join_rows(&m, n, &widths), join_rows(&v, n, &widths))
    }

    /// Overwrites the moments of `group`, given in its row layout (resuming from a checkpoint).
    pub fn write_moments(&self, ctx: &GpuContext, group: ParamGroup, exp_avg: &[f32], exp_avg_sq: &[f32]) {
        let n = self.num_gaussians as usize;
        let len = n * group.stride(self.sh_degree);
        assert!(exp_avg.len() == len && exp_avg_sq.len() == len, "{} moments are [{len}]", group.name());
        let widths = group.part_strides(self.sh_degree);
        let (m, v) = (split_rows(exp_avg, n, &widths), split_rows(exp_avg_sq, n, &widths));
        for ((s, m), v) in self.parts_of(group).zip(&m).zip(&v) {
            if !m.is_empty() {
                ctx.queue.write_buffer(&s.exp_avg, 0, bytemuck::cast_slice(m));
                ctx.queue.write_buffer(&s.exp_avg_sq, 0, bytemuck::cast_slice(v));
            }
        }
    }
}

/// One Adam step on the CPU in f64 (twin of `adam.wgsl`), PyTorch semantics: `t` is the
/// 1-based step count.
#[allow(clippy::too_many_arguments)]
pub fn adam_reference(
    param: &mut [f64],
    grad: &[f64],
    exp_avg: &mut [f64],
    exp_avg_sq: &mut [f64],
    lr: f64,
    beta1: f64,
    beta2: f64,
    eps: f64,
    t: u32,
) {
    assert!(t >= 1, "Adam steps count from 1");
    assert!(grad.len() == param.len() && exp_avg.len() == param.len() && exp_avg_sq.len() == param.len());
    let bias_correction1 = 1.0 - beta1.powi(t as i32);
    let bias_correction2_sqrt = (1.0 - beta2.powi(t as i32)).sqrt();
    for i in 0..param.len() {
        let g = grad[i];
        exp_avg[i] = beta1 * exp_avg[i] + (1.0 - beta1) * g;
        exp_avg_sq[i] = beta2 * exp_avg_sq[i] + (1.0 - beta2) * g * g;
        let denom = exp_avg_sq[i].sqrt() / bias_correction2_sqrt + eps;
        param[i] -= lr / bias_correction1 * exp_avg[i] / denom;
    }
}

/// Zeroes the moments `[n][stride]` of the Gaussians `indices` (twin of `adam_reset.wgsl`).
pub fn adam_reset_reference(exp_avg: &mut [f64], exp_avg_sq: &mut [f64], stride: usize, indices: &[u32]) {
    for &i in indices {
        let range = i as usize * stride..(i as usize + 1) * stride;
        exp_avg[range.clone()].fill(0.0);
        exp_avg_sq[range].fill(0.0);
    }
}
