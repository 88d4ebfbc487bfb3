//! The photometric loss of the fitting stage and its gradient, on the GPU.
//!
//! `L = (1 - λ) L1 + λ (1 - SSIM) + λ_depth · depth L1` with λ = 0.2, as INRIA 3DGS and gsplat
//! (DESIGN.md "Optimizer"):
//! - L1 = mean |x - y| over all pixels and channels (x rendered, y target);
//! - SSIM = mean of the SSIM map of each channel, an 11x11 Gaussian window (σ = 1.5),
//!   C1 = 0.01², C2 = 0.03², zero padding of 5 (INRIA's `ssim()`: torch `conv2d` with
//!   `padding = window_size // 2`);
//! - depth L1 = mean over the pixels with target depth > 0 of |d - d*| (camera z, metres), only
//!   where the dataset has depth ("optional depth loss", DESIGN.md); off by default.
//!
//! [`LossPlan`] owns the pipelines and the scratch buffers for one image size. It reads the
//! rasterizer's planar output buffer (rgb `[h][w][3]`, alpha `[h][w]`, depth `[h][w]`) and
//! writes the gradient in the same layout (d L/d rgb, 0 for alpha, d L/d depth), ready for the
//! backward rasterizer. Per step it only records kernels into a compute pass; the loss terms
//! stay on the GPU (reduced there into [`LossPlan::terms_buffer`]) until
//! [`LossPlan::read_terms`] is called, e.g. for the progress bar every N steps.
//!
//! Kernels (`shaders/loss_*.wgsl`), in order: horizontal blur of the five SSIM moments
//! (x, y, x², y², xy per channel) → vertical blur, SSIM map and its partials w.r.t.
//! (μx, E[x²], E[xy]) plus per-workgroup partial sums → one-workgroup reduction into the
//! terms → horizontal blur of the partials → vertical blur and the gradient
//! `dL/dx = blur(a) + 2x blur(b) + y blur(c) + L1 term` (the window is symmetric and the
//! padding zero, so the blur's adjoint is the same blur).
//!
//! CPU twin: [`loss_reference`], in f64, written from the definitions with a direct 2-D
//! 11x11 window sum (not separable), so that it is an independent path. [`psnr`] and [`ssim`]
//! are the CPU metrics for reports.

use bytemuck::{Pod, Zeroable};

use crate::constants::{LOSS_RUN, WG_SIZE};
use crate::gpu::kernels::{kernel_spec, Binding, Kernel, KernelSpec};
use crate::gpu::{buffers, grid, GpuContext, GpuError};

/// SSIM window radius in pixels: an 11x11 window (INRIA 3DGS `ssim(window_size=11)`; Wang et
/// al. 2004). Also `SSIM_RADIUS` in `shaders/loss_window.wgsl`.
pub const SSIM_RADIUS: usize = 5;
/// SSIM window side.
pub const SSIM_WINDOW: usize = 2 * SSIM_RADIUS + 1;
/// Standard deviation of the Gaussian window in pixels (INRIA 3DGS `create_window(11, 1.5)`).
pub const SSIM_SIGMA: f64 = 1.5;
/// SSIM stabilisers `(K1 L)²`, `(K2 L)²` with K1 = 0.01, K2 = 0.03 and dynamic range L = 1
/// (Wang et al. 2004; INRIA 3DGS `_ssim`). Also `SSIM_C1`, `SSIM_C2` in `shaders/loss_ssim.wgsl`.
pub const SSIM_C1: f64 = 0.01 * 0.01;
pub const SSIM_C2: f64 = 0.03 * 0.03;
/// Weight of `1 - SSIM`; L1 gets `1 - SSIM_LAMBDA` (INRIA `lambda_dssim = 0.2`, gsplat
/// simple_trainer `ssim_lambda = 0.2` via `torch.lerp(l1, 1 - ssim, 0.2)`; DESIGN.md 0.8/0.2).
pub const SSIM_LAMBDA: f32 = 0.2;
/// Weight of the depth L1 term when it is switched on ([`LossConfig::with_depth`]), chosen by
/// measurement (BENCHMARKS.md "synth fit", session 5: the pipeline's 160x120 procedural scene,
/// 1500 steps, 20k Gaussians, held-out sequence): 0.2 (DN-Splatter's `sensor_depth_lambda`)
/// gave 27.30 dB colour-corrected PSNR / 2.22 cm median depth error, 0.5 gave 27.17 dB /
/// 1.82 cm, 1.0 gave 26.97 dB / 1.60 cm: 0.5 is the weight that keeps both within the
/// fit's quality bar. gsplat's `depth_lambda = 1e-2` applies to a sparse disparity loss scaled
/// by the scene size, a different quantity.
pub const DEPTH_LAMBDA: f32 = 0.5;
/// Float planes of the rasterizer's output image and of the gradient: rgb (3), alpha, depth
/// ([`crate::constants::OUTPUT_PLANES`]).
pub const IMAGE_PLANES: usize = crate::constants::OUTPUT_PLANES as usize;
/// The depth plane's offset in `h * w` floats ([`crate::constants::DEPTH_PLANE`]).
const DEPTH_OFFSET: usize = crate::constants::DEPTH_PLANE as usize;
/// Planes of the blurred SSIM moments: 5 moments x 3 channels.
const MOMENT_PLANES: u64 = 15;
/// Planes of the SSIM partials: 3 partials x 3 channels.
const PARTIAL_PLANES: u64 = 9;
/// Floats in the terms buffer written by `loss_reduce.wgsl`.
pub const TERMS_LEN: usize = 8;

/// Loss weights. Defaults: λ = 0.2, depth off.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LossConfig {
    /// Weight of `1 - SSIM`; L1 gets `1 - ssim_lambda` (default [`SSIM_LAMBDA`] = 0.2).
    pub ssim_lambda: f32,
    /// Weight of the depth L1 term; 0 switches it off (default). [`DEPTH_LAMBDA`] (0.5) is the
    /// value to use where the dataset has depth.
    pub lambda_depth: f32,
}

impl Default for LossConfig {
    fn default() -> Self {
        LossConfig { ssim_lambda: SSIM_LAMBDA, lambda_depth: 0.0 }
    }
}

impl LossConfig {
    /// The default weights with the depth term on at [`DEPTH_LAMBDA`].
    pub fn with_depth() -> Self {
        LossConfig { lambda_depth: DEPTH_LAMBDA, ..Default::default() }
    }

    fn l1_weight(&self) -> f64 {
        1.0 - self.ssim_lambda as f64
    }
}

/// The loss and its terms for one image.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct LossTerms {
    /// Mean |x - y| over pixels and channels.
    pub l1: f64,
    /// Mean SSIM over pixels and channels.
    pub ssim: f64,
    /// Mean |d - d*| over the pixels with target depth > 0 (0 without target depth or valid pixels).
    pub depth_l1: f64,
    /// Pixels with target depth > 0.
    pub depth_pixels: u64,
    /// `(1 - λ) l1 + λ (1 - ssim) + λ_depth depth_l1`.
    pub total: f64,
}

impl LossTerms {
    fn from_gpu(t: &[f32]) -> Self {
        LossTerms {
            l1: t[0] as f64,
            ssim: t[1] as f64,
            depth_l1: t[2] as f64,
            depth_pixels: t[3].round() as u64,
            total: t[4] as f64,
        }
    }

    /// The photometric part of the loss, `(1 - λ) l1 + λ (1 - ssim)`.
    pub fn photometric(&self, cfg: &LossConfig) -> f64 {
        cfg.l1_weight() * self.l1 + cfg.ssim_lambda as f64 * (1.0 - self.ssim)
    }
}

/// `LossParams` in `shaders/common.wgsl` (80 bytes), used by every `loss_*.wgsl` kernel.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, Pod, Zeroable)]
pub struct LossParams {
    pub width: u32,
    pub height: u32,
    /// Workgroups of the vertical passes (`loss_ssim`'s partial sums).
    pub num_groups: u32,
    /// 1 when a target depth buffer is bound.
    pub has_depth: u32,
    pub w_l1: f32,
    pub w_ssim: f32,
    pub lambda_depth: f32,
    /// `1 / (3 h w)`.
    pub inv_rgb_count: f32,
    /// [`ssim_window`] taps 0..=10, then one 0.
    pub window: [[f32; 4]; 3],
}

use Binding::{Storage as R, StorageRw as W};
const PARAMS: Binding = Binding::Uniform(std::mem::size_of::<LossParams>());

/// Horizontal blur of the SSIM moments.
pub const LOSS_BLUR_H: KernelSpec = kernel_spec!("loss_blur_h.wgsl", "loss_blur_h", &[PARAMS, R, R, W]);
/// Vertical blur, SSIM map, partials, per-workgroup sums.
pub const LOSS_SSIM: KernelSpec = kernel_spec!("loss_ssim.wgsl", "loss_ssim", &[PARAMS, R, R, R, R, W, W]);
/// Reduction of the per-workgroup sums into the loss terms.
pub const LOSS_REDUCE: KernelSpec = kernel_spec!("loss_reduce.wgsl", "loss_reduce", &[PARAMS, R, W]);
/// Horizontal blur of the SSIM partials.
pub const LOSS_GRAD_BLUR_H: KernelSpec = kernel_spec!("loss_grad_blur_h.wgsl", "loss_grad_blur_h", &[PARAMS, R, W]);
/// Vertical blur of the partials and the gradient in the planar image layout.
pub const LOSS_GRAD: KernelSpec = kernel_spec!("loss_grad.wgsl", "loss_grad", &[PARAMS, R, R, R, R, R, W]);

/// The loss kernels, for [`crate::gpu::kernels::REGISTRY`].
pub const SPECS: &[&KernelSpec] = &[&LOSS_BLUR_H, &LOSS_SSIM, &LOSS_REDUCE, &LOSS_GRAD_BLUR_H, &LOSS_GRAD];

/// The normalised 1-D Gaussian window `[11]`: `exp(-(k - 5)² / (2 σ²))` over its sum (INRIA
/// 3DGS `gaussian(window_size, sigma)`); the 2-D window is its outer product.
pub fn ssim_window() -> [f64; SSIM_WINDOW] {
    let mut g = [0.0; SSIM_WINDOW];
    for (k, v) in g.iter_mut().enumerate() {
        let d = k as f64 - SSIM_RADIUS as f64;
        *v = (-d * d / (2.0 * SSIM_SIGMA * SSIM_SIGMA)).exp();
    }
    let sum: f64 = g.iter().sum();
    g.map(|v| v / sum)
}

/// The loss pipelines, compiled once.
pub struct LossKernels {
    blur_h: Kernel,
    ssim: Kernel,
    reduce: Kernel,
    grad_blur_h: Kernel,
    grad: Kernel,
}

impl LossKernels {
    pub fn new(device: &wgpu::Device) -> Self {
        LossKernels {
            blur_h: Kernel::standalone(device, &LOSS_BLUR_H),
            ssim: Kernel::standalone(device, &LOSS_SSIM),
            reduce: Kernel::standalone(device, &LOSS_REDUCE),
            grad_blur_h: Kernel::standalone(device, &LOSS_GRAD_BLUR_H),
            grad: Kernel::standalone(device, &LOSS_GRAD),
        }
    }
}

/// Scratch buffers for one image size.
struct Scratch {
    width: u32,
    height: u32,
    /// Workgroups of the vertical passes (`loss_ssim`, `loss_grad`).
    num_groups: u32,
    /// Workgroups of the horizontal passes (`loss_blur_h`, `loss_grad_blur_h`).
    row_groups: u32,
    /// `[15][h][w]` horizontally blurred moments.
    moments_h: wgpu::Buffer,
    /// `[9][h][w]` scaled SSIM partials.
    partials: wgpu::Buffer,
    /// `[9][h][w]` horizontally blurred partials.
    partials_h: wgpu::Buffer,
    /// `[num_groups]` vec4 partial sums.
    group_sums: wgpu::Buffer,
}

impl Scratch {
    fn new(ctx: &GpuContext, width: u32, height: u32) -> Result<Self, GpuError> {
        assert!(width > 0 && height > 0, "empty image {width}x{height}");
        let n = width as u64 * height as u64;
        ctx.check_binding("the loss's SSIM moment planes", MOMENT_PLANES * n * 4)?;
        ctx.check_binding("the rendered image", IMAGE_PLANES as u64 * n * 4)?;
        // One thread per LOSS_RUN pixels: of a column in the vertical passes, of a row in the
        // horizontal ones.
        let groups = |runs: u64| u32::try_from(runs.div_ceil(WG_SIZE as u64)).expect("image size fits u32 workgroups");
        let num_groups = groups(width as u64 * (height as u64).div_ceil(LOSS_RUN as u64));
        let row_groups = groups(height as u64 * (width as u64).div_ceil(LOSS_RUN as u64));
        let d = &ctx.device;
        Ok(Scratch {
            width,
            height,
            num_groups,
            row_groups,
            moments_h: buffers::storage(d, "loss_moments_h", MOMENT_PLANES * n * 4),
            partials: buffers::storage(d, "loss_partials", PARTIAL_PLANES * n * 4),
            partials_h: buffers::storage(d, "loss_partials_h", PARTIAL_PLANES * n * 4),
            group_sums: buffers::storage(d, "loss_group_sums", num_groups as u64 * 16),
        })
    }
}

/// The bind groups of one (render, target, depth, gradient) buffer set, made by
/// [`LossPlan::bind`]; valid until the plan is resized.
pub struct LossBindings {
    generation: u64,
    blur_h: wgpu::BindGroup,
    ssim: wgpu::BindGroup,
    reduce: wgpu::BindGroup,
    grad_blur_h: wgpu::BindGroup,
    grad: wgpu::BindGroup,
    // Kept alive for the bind groups.
    _params: wgpu::Buffer,
}

/// The loss and its gradient for one image size: pipelines, scratch and result buffers.
pub struct LossPlan {
    kernels: LossKernels,
    cfg: LossConfig,
    scratch: Scratch,
    generation: u64,
    /// `[8]` loss terms (see `loss_reduce.wgsl`), rewritten by every [`Self::encode`].
    terms: wgpu::Buffer,
    staging: wgpu::Buffer,
    /// Bound in place of the target depth when there is none.
    no_depth: wgpu::Buffer,
}

impl LossPlan {
    /// Compiles the pipelines and allocates the scratch buffers for `width` x `height`.
    pub fn new(ctx: &GpuContext, width: u32, height: u32, cfg: LossConfig) -> Result<Self, GpuError> {
        let d = &ctx.device;
        Ok(LossPlan {
            kernels: LossKernels::new(d),
            cfg,
            scratch: Scratch::new(ctx, width, height)?,
            generation: 0,
            terms: buffers::storage(d, "loss_terms", TERMS_LEN as u64 * 4),
            staging: buffers::staging(d, "loss_terms_staging", TERMS_LEN as u64 * 4),
            no_depth: buffers::storage(d, "loss_no_depth", 16),
        })
    }

    pub fn width(&self) -> u32 {
        self.scratch.width
    }

    pub fn height(&self) -> u32 {
        self.scratch.height
    }

    pub fn config(&self) -> &LossConfig {
        &self.cfg
    }

    /// Changes the weights for bindings made from now on.
    pub fn set_config(&mut self, cfg: LossConfig) {
        self.cfg = cfg;
    }

    /// Reallocates the scratch buffers for another image size (pipelines are kept). Bindings
    /// made before are invalid afterwards (a no-op when the size is unchanged).
    pub fn resize(&mut self, ctx: &GpuContext, width: u32, height: u32) -> Result<(), GpuError> {
        if (width, height) != (self.scratch.width, self.scratch.height) {
            self.scratch = Scratch::new(ctx, width, height)?;
            self.generation += 1;
        }
        Ok(())
    }

    /// Binds one buffer set, with the current weights:
    /// - `render`: the rasterizer's output `[5][h][w]` (rgb `[h][w][3]`, alpha, depth);
    /// - `target_rgb`: `[h][w][3]`;
    /// - `target_depth`: `[h][w]`, 0 where the dataset has no depth; `None` when it has none
    ///   (the depth term is then 0 whatever `lambda_depth`);
    /// - `grad`: `[5][h][w]`, overwritten with d loss / d `render`.
    pub fn bind(
        &self,
        device: &wgpu::Device,
        render: &wgpu::Buffer,
        target_rgb: &wgpu::Buffer,
        target_depth: Option<&wgpu::Buffer>,
        grad: &wgpu::Buffer,
    ) -> LossBindings {
        let s = &self.scratch;
        let n = s.width as u64 * s.height as u64;
        let image_bytes = IMAGE_PLANES as u64 * n * 4;
        assert!(render.size() >= image_bytes, "render buffer holds {} bytes, needs {image_bytes}", render.size());
        assert!(grad.size() >= image_bytes, "gradient buffer holds {} bytes, needs {image_bytes}", grad.size());
        assert!(target_rgb.size() >= 3 * n * 4, "target rgb buffer holds {} bytes, needs {}", target_rgb.size(), 3 * n * 4);
        if let Some(td) = target_depth {
            assert!(td.size() >= n * 4, "target depth buffer holds {} bytes, needs {}", td.size(), n * 4);
        }
        let g = ssim_window();
        let mut window = [[0.0f32; 4]; 3];
        for (k, v) in g.iter().enumerate() {
            window[k / 4][k % 4] = *v as f32;
        }
        let params = LossParams {
            width: s.width,
            height: s.height,
            num_groups: s.num_groups,
            has_depth: target_depth.is_some() as u32,
            w_l1: self.cfg.l1_weight() as f32,
            w_ssim: self.cfg.ssim_lambda,
            lambda_depth: self.cfg.lambda_depth,
            inv_rgb_count: (1.0 / (3.0 * n as f64)) as f32,
            window,
        };
        let params = buffers::uniform_init(device, "loss_params", &params);
        let depth = target_depth.unwrap_or(&self.no_depth);
        let k = &self.kernels;
        LossBindings {
            generation: self.generation,
            blur_h: k.blur_h.bind(device, &[&params, render, target_rgb, &s.moments_h]),
            ssim: k.ssim.bind(device, &[&params, render, target_rgb, depth, &s.moments_h, &s.partials, &s.group_sums]),
            reduce: k.reduce.bind(device, &[&params, &s.group_sums, &self.terms]),
            grad_blur_h: k.grad_blur_h.bind(device, &[&params, &s.partials, &s.partials_h]),
            grad: k.grad.bind(device, &[&params, render, target_rgb, depth, &s.partials_h, &self.terms, grad]),
            _params: params,
        }
    }

    /// Records the five loss kernels into `pass`: afterwards the gradient buffer of `b` holds
    /// d loss / d render and [`Self::terms_buffer`] the loss terms. No readback.
    pub fn encode(&self, pass: &mut wgpu::ComputePass<'_>, b: &LossBindings) {
        assert_eq!(b.generation, self.generation, "LossBindings made before LossPlan::resize");
        let k = &self.kernels;
        let columns = grid(self.scratch.num_groups);
        let rows = grid(self.scratch.row_groups);
        let steps: [(&Kernel, &wgpu::BindGroup, (u32, u32)); 5] = [
            (&k.blur_h, &b.blur_h, rows),
            (&k.ssim, &b.ssim, columns),
            (&k.reduce, &b.reduce, (1, 1)),
            (&k.grad_blur_h, &b.grad_blur_h, rows),
            (&k.grad, &b.grad, columns),
        ];
        for (kernel, bind, xy) in steps {
            kernel.record(pass, bind, xy);
        }
    }

    /// [`Self::bind`] and [`Self::encode`] in one call (the bind groups are made anew; keep a
    /// [`LossBindings`] instead where the buffers stay the same).
    pub fn encode_with(
        &self,
        device: &wgpu::Device,
        pass: &mut wgpu::ComputePass<'_>,
        render: &wgpu::Buffer,
        target_rgb: &wgpu::Buffer,
        target_depth: Option<&wgpu::Buffer>,
        grad: &wgpu::Buffer,
    ) {
        let b = self.bind(device, render, target_rgb, target_depth, grad);
        self.encode(pass, &b);
    }

    /// `[8]` f32 on the GPU: L1, SSIM, depth L1, valid depth pixels, total loss, 0, 0, 0, as of
    /// the last submitted [`Self::encode`].
    pub fn terms_buffer(&self) -> &wgpu::Buffer {
        &self.terms
    }

    /// Reads the terms of the last submitted [`Self::encode`] back (waits for the GPU).
    pub fn read_terms(&self, ctx: &GpuContext) -> LossTerms {
        let bytes = TERMS_LEN as u64 * 4;
        let mut encoder = ctx.device.create_command_encoder(&Default::default());
        encoder.copy_buffer_to_buffer(&self.terms, 0, &self.staging, 0, bytes);
        ctx.queue.submit([encoder.finish()]);
        let data = buffers::map_read(ctx, &self.staging, bytes);
        LossTerms::from_gpu(bytemuck::cast_slice(&data))
    }
}

/// The loss and gradient of host images on the GPU, standalone (tests and tools; uploads and
/// reads back everything). `render` is the planar `[5][h][w]` image of the plan's size.
pub fn loss_gpu(
    ctx: &GpuContext,
    plan: &LossPlan,
    render: &[f32],
    target_rgb: &[f32],
    target_depth: Option<&[f32]>,
) -> (LossTerms, Vec<f32>) {
    let n = plan.width() as usize * plan.height() as usize;
    assert_eq!(render.len(), IMAGE_PLANES * n, "render is [5][h][w]");
    assert_eq!(target_rgb.len(), 3 * n, "target rgb is [h][w][3]");
    let d = &ctx.device;
    let render_buf = buffers::storage_init(d, "loss_render", render);
    let target_buf = buffers::storage_init(d, "loss_target_rgb", target_rgb);
    let depth_buf = target_depth.map(|t| {
        assert_eq!(t.len(), n, "target depth is [h][w]");
        buffers::storage_init(d, "loss_target_depth", t)
    });
    let grad_buf = buffers::storage(d, "loss_grad", (IMAGE_PLANES * n * 4) as u64);
    let bindings = plan.bind(d, &render_buf, &target_buf, depth_buf.as_ref(), &grad_buf);
    let mut encoder = d.create_command_encoder(&Default::default());
    {
        let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor { label: Some("loss"), timestamp_writes: None });
        plan.encode(&mut pass, &bindings);
    }
    ctx.queue.submit([encoder.finish()]);
    let grad = buffers::read_buffer(ctx, &grad_buf, IMAGE_PLANES * n);
    (plan.read_terms(ctx), grad)
}

/// `sign` with `sign(0) = 0` (as torch's `abs` backward and WGSL `sign`).
fn sign(v: f64) -> f64 {
    if v > 0.0 {
        1.0
    } else if v < 0.0 {
        -1.0
    } else {
        0.0
    }
}

/// Two interleaved RGB images `[h][w][3]` in f64.
struct ImagePair<'a> {
    x: &'a [f64],
    y: &'a [f64],
    width: usize,
    height: usize,
}

/// The taps of the separable SSIM window around pixel `(px, py)` that fall inside the image
/// (zero padding): `(qy * width + qx, g[dy] * g[dx])`, rows outer, columns inner.
fn window_taps(px: usize, py: usize, width: usize, height: usize, g: &[f64; SSIM_WINDOW]) -> impl Iterator<Item = (usize, f64)> + '_ {
    let r = SSIM_RADIUS as isize;
    let rows = (-r..=r).filter_map(move |dy| {
        let qy = py as isize + dy;
        (0..height as isize).contains(&qy).then_some((dy, qy as usize))
    });
    rows.flat_map(move |(dy, qy)| {
        (-r..=r).filter_map(move |dx| {
            let qx = px as isize + dx;
            (0..width as isize).contains(&qx).then(|| (qy * width + qx as usize, g[(dy + r) as usize] * g[(dx + r) as usize]))
        })
    })
}

/// SSIM statistics of one pixel and channel by a direct 2-D window sum with zero padding.
/// Returns the SSIM value and its partials w.r.t. (μx, E[x²], E[xy]).
fn ssim_pixel(im: &ImagePair, c: usize, px: usize, py: usize, g: &[f64; SSIM_WINDOW]) -> [f64; 4] {
    let ImagePair { x, y, width, height } = *im;
    let (mut mx, mut my, mut exx, mut eyy, mut exy) = (0.0, 0.0, 0.0, 0.0, 0.0);
    for (pixel, wgt) in window_taps(px, py, width, height, g) {
        let q = 3 * pixel + c;
        let (a, b) = (x[q], y[q]);
        mx += wgt * a;
        my += wgt * b;
        exx += wgt * a * a;
        eyy += wgt * b * b;
        exy += wgt * a * b;
    }
    let (sxx, syy, sxy) = (exx - mx * mx, eyy - my * my, exy - mx * my);
    let a1 = 2.0 * mx * my + SSIM_C1;
    let a2 = 2.0 * sxy + SSIM_C2;
    let b1 = mx * mx + my * my + SSIM_C1;
    let b2 = sxx + syy + SSIM_C2;
    let s = a1 * a2 / (b1 * b2);
    // S(μx, E[x²], E[xy]) with sxx = E[x²] - μx², sxy = E[xy] - μx μy:
    let d_mu = (2.0 * my * a2 - 2.0 * my * a1) / (b1 * b2) - s * (2.0 * mx / b1 - 2.0 * mx / b2);
    let d_exx = -s / b2;
    let d_exy = 2.0 * a1 / (b1 * b2);
    [s, d_mu, d_exx, d_exy]
}

/// The loss and its gradient on the CPU in f64, from the definitions (CPU twin of the
/// `loss_*.wgsl` kernels together). `render` is the rasterizer's planar `[5][h][w]` image
/// (rgb `[h][w][3]`, alpha, depth), `target_rgb` `[h][w][3]`, `target_depth` `[h][w]` (0 =
/// no depth). Returns the terms and d loss / d render `[5][h][w]` (0 for alpha).
pub fn loss_reference(
    render: &[f64],
    target_rgb: &[f64],
    target_depth: Option<&[f64]>,
    width: u32,
    height: u32,
    cfg: &LossConfig,
) -> (LossTerms, Vec<f64>) {
    let (w, h) = (width as usize, height as usize);
    let n = w * h;
    assert_eq!(render.len(), IMAGE_PLANES * n, "render is [5][h][w]");
    assert_eq!(target_rgb.len(), 3 * n, "target rgb is [h][w][3]");
    let (w_l1, w_ssim, w_depth) = (cfg.l1_weight(), cfg.ssim_lambda as f64, cfg.lambda_depth as f64);
    let inv = 1.0 / (3 * n) as f64;
    let mut grad = vec![0.0f64; IMAGE_PLANES * n];
    let im = ImagePair { x: &render[..3 * n], y: target_rgb, width: w, height: h };
    let (l1_sum, ssim_sum) = rgb_terms_reference(&im, w_l1 * inv, -w_ssim * inv, &mut grad[..3 * n]);
    let (mut depth_sum, mut valid) = (0.0, 0u64);
    if let Some(td) = target_depth {
        assert_eq!(td.len(), n, "target depth is [h][w]");
        let d = &render[DEPTH_OFFSET * n..(DEPTH_OFFSET + 1) * n];
        (depth_sum, valid) = depth_term_reference(d, td, w_depth, &mut grad[DEPTH_OFFSET * n..(DEPTH_OFFSET + 1) * n]);
    }
    let l1 = l1_sum * inv;
    let ssim = ssim_sum * inv;
    let depth_l1 = if valid > 0 { depth_sum / valid as f64 } else { 0.0 };
    let terms = LossTerms { l1, ssim, depth_l1, depth_pixels: valid, total: w_l1 * l1 + w_ssim * (1.0 - ssim) + w_depth * depth_l1 };
    (terms, grad)
}

/// The L1 and SSIM sums over every pixel and channel of `im` (`[h][w][3]` each), with
/// `l1_scale` / `ssim_scale` times their gradients (d sum / d x) added into `grad_rgb`
/// (`[h][w][3]`).
fn rgb_terms_reference(im: &ImagePair<'_>, l1_scale: f64, ssim_scale: f64, grad_rgb: &mut [f64]) -> (f64, f64) {
    let (x, y, w, h) = (im.x, im.y, im.width, im.height);
    let g = ssim_window();
    let (mut l1_sum, mut ssim_sum) = (0.0, 0.0);
    for c in 0..3 {
        for py in 0..h {
            for px in 0..w {
                let [s, d_mu, d_exx, d_exy] = ssim_pixel(im, c, px, py, &g);
                ssim_sum += s;
                // d SSIM_p / d x_q = W(q - p) (d_mu + 2 x_q d_exx + y_q d_exy), scattered over
                // the window around p.
                for (pixel, wgt) in window_taps(px, py, w, h, &g) {
                    let q = 3 * pixel + c;
                    grad_rgb[q] += ssim_scale * wgt * (d_mu + 2.0 * x[q] * d_exx + y[q] * d_exy);
                }
                let p = 3 * (py * w + px) + c;
                let diff = x[p] - y[p];
                l1_sum += diff.abs();
                grad_rgb[p] += l1_scale * sign(diff);
            }
        }
    }
    (l1_sum, ssim_sum)
}

/// The depth L1 sum over pixels with a target (`target > 0`) and their count, with the mean's
/// gradient times `weight` written into `grad_depth` (`[h][w]`, left 0 elsewhere).
fn depth_term_reference(depth: &[f64], target: &[f64], weight: f64, grad_depth: &mut [f64]) -> (f64, u64) {
    let (mut sum, mut valid) = (0.0, 0u64);
    for (d, t) in depth.iter().zip(target) {
        if *t > 0.0 {
            sum += (d - t).abs();
            valid += 1;
        }
    }
    for ((g, d), t) in grad_depth.iter_mut().zip(depth).zip(target) {
        if *t > 0.0 {
            *g = weight * sign(d - t) / valid as f64;
        }
    }
    (sum, valid)
}

/// PSNR in dB of `a` against `b` (any layout, same length, values in [0, 1]): `-10 log10(MSE)`
/// (data range 1, as gsplat's torchmetrics `PeakSignalNoiseRatio(data_range=1.0)`); infinite
/// for identical images.
pub fn psnr(a: &[f32], b: &[f32]) -> f64 {
    assert_eq!(a.len(), b.len(), "images of different sizes");
    assert!(!a.is_empty(), "empty image");
    let mse = a.iter().zip(b).map(|(x, y)| (*x as f64 - *y as f64).powi(2)).sum::<f64>() / a.len() as f64;
    if mse == 0.0 {
        f64::INFINITY
    } else {
        -10.0 * mse.log10()
    }
}

/// Mean SSIM of two RGB images `[h][w][3]` (f32, values in [0, 1]) with the loss's definition:
/// 11x11 Gaussian window, σ 1.5, zero padding (INRIA 3DGS `ssim()`, as its `metrics.py`).
pub fn ssim(a: &[f32], b: &[f32], width: u32, height: u32) -> f64 {
    let (w, h) = (width as usize, height as usize);
    assert_eq!(a.len(), 3 * w * h, "image a is [h][w][3]");
    assert_eq!(b.len(), 3 * w * h, "image b is [h][w][3]");
    let x: Vec<f64> = a.iter().map(|&v| v as f64).collect();
    let y: Vec<f64> = b.iter().map(|&v| v as f64).collect();
    let g = ssim_window();
    let im = ImagePair { x: &x, y: &y, width: w, height: h };
    let mut sum = 0.0;
    for c in 0..3 {
        for py in 0..h {
            for px in 0..w {
                sum += ssim_pixel(&im, c, px, py, &g)[0];
            }
        }
    }
    sum / (3 * w * h) as f64
}
