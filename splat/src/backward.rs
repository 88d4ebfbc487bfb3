//! The backward pass of the rasterizer on wgpu: from the loss gradient w.r.t. the rendered
//! planes (rgb, alpha, depth) to gradients of every Gaussian parameter and of the camera's
//! world-to-camera transform.
//!
//! Stages: `rasterize_bwd.wgsl` (per tile, back to front; atomics into `[n][10]`
//! projected-space gradients) → `project_bwd.wgsl` (means, log-scales, quaternions, opacity
//! logits, pose partial sums) → `sh_bwd.wgsl` (SH coefficients, and the view direction's
//! share of the means' gradient). The frame must be the last one the [`Renderer`] encoded.
//!
//! Float atomics sum a Gaussian's per-pixel gradients in whatever order the threads land, so
//! two runs differ in the last bits, and a fit, whose MCMC steps sample from the opacities,
//! drifts apart from there. The deterministic mode ([`ShaderFeatures::deterministic`]) sums
//! in 64-bit fixed point instead (`fixed_point.wgsl`, twin [`crate::fixed_point`]):
//! `grad_abs_max.wgsl` finds the frame's largest |d loss / d pixel|, which sets the scale;
//! the rasterizer's backward adds integers, which is order-free; `fixed_to_float.wgsl` turns
//! the sums back into the `[n][10]` floats the later stages read. This is the default, where
//! DESIGN.md names float atomics (`atomic<f32>` add, a compare-exchange loop elsewhere): that
//! path stays, behind `Gradients::new(.., deterministic: false)` and `synth fit --float-atomics`.

use crate::constants::{ABS_MAX_RUN, WG_SIZE};
use crate::gaussians::{sh_band_floats, Gaussians, SH_REST_BANDS};
use crate::gpu::kernels::{kernel_spec, Binding, Kernel, KernelSpec, ShaderFeatures};
use crate::gpu::Rasterizer;
use crate::gpu::uniforms::CameraUniform;
use crate::gpu::{buffers, grid, GpuContext};
use crate::render::{FrameState, GpuScene, Renderer};

use Binding::{Storage as R, StorageRw as W, Uniform as U};

/// Gradient values per Gaussian in `v_projected`: x, y, conic a, b, c, opacity, r, g, b, depth.
pub const V_PROJECTED_STRIDE: usize = 10;
/// Values per workgroup in the pose partial sums: d/d w2c rows `[R | t]`, row-major 3x4.
pub const POSE_PARTIAL_STRIDE: usize = 12;

const CAMERA: Binding = U(std::mem::size_of::<CameraUniform>());

pub const RASTERIZE_BWD: KernelSpec = kernel_spec!("rasterize_bwd.wgsl", "rasterize_bwd", &[CAMERA, R, R, R, R, R, R, R, R, W, R]);
/// [`RASTERIZE_BWD`]'s per-subgroup walk ([`crate::gpu::Rasterizer::Subgroup`]).
pub const RASTERIZE_BWD_SUBGROUP: KernelSpec = kernel_spec!("rasterize_bwd_subgroup.wgsl", "rasterize_bwd", RASTERIZE_BWD.bindings);
/// The largest |value| of the loss gradient, as f32 bits (the fixed-point scale).
pub const GRAD_ABS_MAX: KernelSpec = kernel_spec!("grad_abs_max.wgsl", "grad_abs_max", &[R, W]);
/// Fixed-point sums back to f32.
pub const FIXED_TO_FLOAT: KernelSpec = kernel_spec!("fixed_to_float.wgsl", "fixed_to_float", &[R, R, W]);
pub const PROJECT_BWD: KernelSpec = kernel_spec!("project_bwd.wgsl", "project_bwd", &[CAMERA, R, R, R, R, R, W, W, W, W, W]);
pub const SH_BWD: KernelSpec = kernel_spec!("sh_bwd.wgsl", "sh_bwd", &[CAMERA, R, R, R, R, R, R, W, W, W, W, W]);
/// The backward pass's kernels (registered in `gpu::kernels::REGISTRY`).
pub const SPECS: &[&KernelSpec] = &[&RASTERIZE_BWD, &RASTERIZE_BWD_SUBGROUP, &GRAD_ABS_MAX, &FIXED_TO_FLOAT, &PROJECT_BWD, &SH_BWD];

/// Gradient buffers for a scene of `n` Gaussians, laid out like the parameters.
pub struct Gradients {
    pub n: u32,
    pub sh_degree: u32,
    /// `[n][10]` projected-space gradients (accumulated with float atomics, or converted from
    /// `v_fixed`; cleared every pass).
    pub v_projected: wgpu::Buffer,
    /// `[n][10][2]` u32 fixed-point sums (the deterministic mode's; `None` otherwise).
    pub v_fixed: Option<wgpu::Buffer>,
    /// `[1]` f32 bits of the frame's largest |d loss / d pixel| (bound in both modes).
    pub grad_max: wgpu::Buffer,
    pub means: wgpu::Buffer,
    pub log_scales: wgpu::Buffer,
    pub quats: wgpu::Buffer,
    pub opacity_logits: wgpu::Buffer,
    pub sh_dc: wgpu::Buffer,
    /// By band, as [`GpuScene::sh_rest`].
    pub sh_rest: [wgpu::Buffer; SH_REST_BANDS],
    /// `[workgroups][12]` per-workgroup sums of d/d w2c.
    pub pose_partials: wgpu::Buffer,
    workgroups: u32,
}

/// Gradients read back to the CPU, in the layout of [`Gaussians`].
#[derive(Clone, Debug)]
pub struct HostGradients {
    pub params: Gaussians,
    /// d/d world-to-camera `[R | t]`, row-major 3x4 (projection terms only).
    pub w2c: [[f32; 4]; 3],
}

impl Gradients {
    /// The buffer the rasterizer's backward adds into: the fixed-point sums in the
    /// deterministic mode, the float `v_projected` otherwise.
    fn accumulator(&self) -> &wgpu::Buffer {
        self.v_fixed.as_ref().unwrap_or(&self.v_projected)
    }

    /// Buffers for `n` Gaussians; `deterministic` must match the [`Backward`] that fills them.
    pub fn new(device: &wgpu::Device, n: u32, sh_degree: u32, deterministic: bool) -> Self {
        let n64 = n as u64;
        let workgroups = n.div_ceil(WG_SIZE).max(1);
        let band_floats = sh_band_floats(sh_degree);
        Gradients {
            n,
            sh_degree,
            v_projected: buffers::storage(device, "v_projected", n64 * V_PROJECTED_STRIDE as u64 * 4),
            v_fixed: deterministic.then(|| buffers::storage(device, "v_fixed", n64 * V_PROJECTED_STRIDE as u64 * 8)),
            grad_max: buffers::storage(device, "grad_max", 4),
            means: buffers::storage(device, "v_means", n64 * 12),
            log_scales: buffers::storage(device, "v_log_scales", n64 * 12),
            quats: buffers::storage(device, "v_quats", n64 * 16),
            opacity_logits: buffers::storage(device, "v_opacity_logits", n64 * 4),
            sh_dc: buffers::storage(device, "v_sh_dc", n64 * 12),
            sh_rest: std::array::from_fn(|l| buffers::storage(device, &format!("v_sh_band{}", l + 1), n64 * band_floats[l] as u64 * 4)),
            pose_partials: buffers::storage(device, "v_pose_partials", workgroups as u64 * POSE_PARTIAL_STRIDE as u64 * 4),
            workgroups,
        }
    }

    /// Reads every gradient back (tests, pose refinement; not for the training loop).
    pub fn read(&self, ctx: &GpuContext) -> HostGradients {
        let partials: Vec<f32> = buffers::read_buffer(ctx, &self.pose_partials, self.workgroups as usize * POSE_PARTIAL_STRIDE);
        let mut w2c = [[0.0f32; 4]; 3];
        for chunk in partials.chunks(POSE_PARTIAL_STRIDE) {
            for (k, v) in chunk.iter().enumerate() {
                w2c[k / 4][k % 4] += v;
            }
        }
        let params = crate::render::read_params(
            ctx,
            [&self.means, &self.log_scales, &self.quats, &self.opacity_logits, &self.sh_dc],
            self.sh_rest.each_ref(),
            self.n as usize,
            self.sh_degree,
        );
        HostGradients { params, w2c }
    }
}

/// The backward pipelines, built once.
pub struct Backward {
    rasterize_bwd: Kernel,
    project_bwd: Kernel,
    sh_bwd: Kernel,
    /// The deterministic mode's scale and conversion kernels.
    fixed: Option<(Kernel, Kernel)>,
}

impl Backward {
    pub fn new(device: &wgpu::Device, features: ShaderFeatures) -> Self {
        Backward {
            fixed: features.deterministic.then(|| {
                (Kernel::standalone_with(device, &GRAD_ABS_MAX, features), Kernel::standalone_with(device, &FIXED_TO_FLOAT, features))
            }),
            rasterize_bwd: Kernel::standalone_with(
                device,
                match features.rasterizer {
                    Rasterizer::Workgroup => &RASTERIZE_BWD,
                    Rasterizer::Subgroup => &RASTERIZE_BWD_SUBGROUP,
                },
                features,
            ),
            project_bwd: Kernel::standalone_with(device, &PROJECT_BWD, features),
            sh_bwd: Kernel::standalone_with(device, &SH_BWD, features),
        }
    }

    /// Records the backward pass of `renderer`'s last encoded frame: `v_image` holds d loss /
    /// d the planar outputs (rgb `[h][w][3]`, alpha `[h][w]`, depth `[h][w]`), and nothing
    /// else (in the deterministic mode its largest value, over the whole buffer, sets the
    /// fixed-point scale); gradients are written (not accumulated) into `grads`.
    pub fn encode(
        &self,
        renderer: &Renderer,
        encoder: &mut wgpu::CommandEncoder,
        scene: &GpuScene,
        v_image: &wgpu::Buffer,
        grads: &Gradients,
    ) {
        let frame = renderer.frame_buffers().expect("encode a forward frame before its backward pass");
        assert_eq!(grads.n, scene.num_gaussians, "gradient buffers are for another scene size");
        assert_eq!(grads.v_fixed.is_some(), self.fixed.is_some(), "gradient buffers are for the other accumulation mode");
        let binds = self.bind(&renderer.ctx.device, frame, scene, v_image, grads);
        encoder.clear_buffer(grads.accumulator(), 0, None);
        encoder.clear_buffer(&grads.grad_max, 0, None);
        let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor { label: Some("backward"), timestamp_writes: None });
        for (kernel, bind, xy) in self.stages(&binds, frame, scene, v_image) {
            kernel.record(&mut pass, bind, xy);
        }
    }

    /// The bind groups of one backward pass over `frame`.
    fn bind(&self, d: &wgpu::Device, frame: &FrameState, scene: &GpuScene, v_image: &wgpu::Buffer, grads: &Gradients) -> BackwardBinds {
        let sorted_ids = &frame.buf.isect_pairs[frame.tile_sort.result_index()].1;
        let accum = grads.accumulator();
        let raster = self.rasterize_bwd.bind(
            d,
            &[
                &frame.buf.camera,
                &frame.buf.ranges,
                sorted_ids,
                &frame.buf.projected,
                &frame.buf.colors,
                &frame.buf.out_image,
                &frame.buf.out_last,
                &frame.buf.out_final_t,
                v_image,
                accum,
                &grads.grad_max,
            ],
        );
        let project = self.project_bwd.bind(
            d,
            &[
                &frame.buf.camera,
                &scene.means,
                &scene.log_scales,
                &scene.quats,
                &frame.buf.projected,
                &grads.v_projected,
                &grads.means,
                &grads.log_scales,
                &grads.quats,
                &grads.opacity_logits,
                &grads.pose_partials,
            ],
        );
        let sh = self.sh_bwd.bind(
            d,
            &[
                &frame.buf.camera,
                &scene.means,
                &scene.sh_dc,
                &scene.sh_rest[0],
                &scene.sh_rest[1],
                &scene.sh_rest[2],
                &grads.v_projected,
                &grads.sh_dc,
                &grads.sh_rest[0],
                &grads.sh_rest[1],
                &grads.sh_rest[2],
                &grads.means,
            ],
        );
        let fixed = self.fixed.as_ref().map(|(abs_max, to_float)| FixedBinds {
            scale: abs_max.bind(d, &[v_image, &grads.grad_max]),
            convert: to_float.bind(d, &[accum, &grads.grad_max, &grads.v_projected]),
        });
        BackwardBinds { raster, project, sh, fixed }
    }

    /// The pass's kernels in order, each with its bind group and workgroup grid: (in the
    /// deterministic mode, the fixed-point scale), the rasterizer's backward, (the conversion
    /// back to floats), the projection's and the SH colour's backward.
    fn stages<'a>(
        &'a self,
        binds: &'a BackwardBinds,
        frame: &FrameState,
        scene: &GpuScene,
        v_image: &wgpu::Buffer,
    ) -> Vec<(&'a Kernel, &'a wgpu::BindGroup, (u32, u32))> {
        let (tx, ty) = crate::gpu::uniforms::tile_count(frame.width, frame.height);
        let per_gaussian = grid(scene.num_gaussians.div_ceil(WG_SIZE).max(1));
        let fixed = self.fixed.as_ref().zip(binds.fixed.as_ref());
        let mut stages = Vec::with_capacity(5);
        if let Some(((abs_max, _), b)) = fixed {
            let values = (v_image.size() / 4) as u32;
            stages.push((abs_max, &b.scale, grid(values.div_ceil(WG_SIZE * ABS_MAX_RUN).max(1))));
        }
        stages.push((&self.rasterize_bwd, &binds.raster, (tx, ty)));
        if let Some(((_, to_float), b)) = fixed {
            let values = scene.num_gaussians * V_PROJECTED_STRIDE as u32;
            stages.push((to_float, &b.convert, grid(values.div_ceil(WG_SIZE).max(1))));
        }
        stages.push((&self.project_bwd, &binds.project, per_gaussian));
        stages.push((&self.sh_bwd, &binds.sh, per_gaussian));
        stages
    }
}

/// Bind groups of one [`Backward::encode`].
struct BackwardBinds {
    raster: wgpu::BindGroup,
    project: wgpu::BindGroup,
    sh: wgpu::BindGroup,
    fixed: Option<FixedBinds>,
}

/// The deterministic mode's extra bind groups: the scale search and the conversion to floats.
struct FixedBinds {
    scale: wgpu::BindGroup,
    convert: wgpu::BindGroup,
}

/// `grad_abs_max.wgsl` on `values`, standalone (tests): the f32 bits of the largest |value|.
pub fn abs_max_bits(ctx: &GpuContext, values: &[f32]) -> u32 {
    let d = &ctx.device;
    let kernel = Kernel::standalone(d, &GRAD_ABS_MAX);
    let input = buffers::storage_init(d, "abs_max_values", values);
    let out = buffers::storage(d, "abs_max_bits", 4);
    let bind = kernel.bind(d, &[&input, &out]);
    kernel.run_once(ctx, &bind, (values.len() as u32).div_ceil(WG_SIZE * ABS_MAX_RUN));
    buffers::read_buffer::<u32>(ctx, &out, 1)[0]
}

/// `fixed_to_float.wgsl` on (lo, hi) word pairs at the scale of `max_bits`, standalone (tests).
pub fn fixed_to_float(ctx: &GpuContext, words: &[[u32; 2]], max_bits: u32) -> Vec<f32> {
    let d = &ctx.device;
    let kernel = Kernel::standalone(d, &FIXED_TO_FLOAT);
    let fixed = buffers::storage_init(d, "fixed_words", words);
    let scale = buffers::storage_init(d, "fixed_max_bits", &[max_bits]);
    let out = buffers::storage(d, "fixed_floats", words.len() as u64 * 4);
    let bind = kernel.bind(d, &[&fixed, &scale, &out]);
    kernel.run_once(ctx, &bind, (words.len() as u32).div_ceil(WG_SIZE));
    buffers::read_buffer(ctx, &out, words.len())
}
