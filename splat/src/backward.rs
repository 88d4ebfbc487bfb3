//! The backward pass of the rasterizer on wgpu: from the loss gradient w.r.t. the rendered
//! planes (rgb, alpha, depth) to gradients of every Gaussian parameter and of the camera's
//! world-to-camera transform.
//!
//! Stages: `rasterize_bwd.wgsl` (per tile, back to front; float atomics into
//! `[n][10]` projected-space gradients) → `project_bwd.wgsl` (means, log-scales, quaternions,
//! opacity logits, pose partial sums) → `sh_bwd.wgsl` (SH coefficients, and the view
//! direction's share of the means' gradient). The frame must be the last one the
//! [`Renderer`] encoded.

use crate::constants::WG_SIZE;
use crate::gaussians::{sh_band_floats, Gaussians, SH_REST_BANDS};
use crate::gpu::kernels::{shader, Binding, Kernel, KernelSpec, ShaderFeatures};
use crate::gpu::Rasterizer;
use crate::gpu::uniforms::CameraUniform;
use crate::gpu::{buffers, grid, GpuContext};
use crate::render::{GpuScene, Renderer};

use Binding::{Storage as R, StorageRw as W, Uniform as U};

/// Gradient values per Gaussian in `v_projected`: x, y, conic a, b, c, opacity, r, g, b, depth.
pub const V_PROJECTED_STRIDE: usize = 10;
/// Values per workgroup in the pose partial sums: d/d w2c rows `[R | t]`, row-major 3x4.
pub const POSE_PARTIAL_STRIDE: usize = 12;

const CAMERA: Binding = U(std::mem::size_of::<CameraUniform>());

pub const RASTERIZE_BWD: KernelSpec = KernelSpec {
    file: "rasterize_bwd.wgsl",
    source: shader!("rasterize_bwd.wgsl"),
    entry: "rasterize_bwd",
    bindings: &[CAMERA, R, R, R, R, R, R, R, R, W],
};
/// [`RASTERIZE_BWD`]'s per-subgroup walk ([`crate::gpu::Rasterizer::Subgroup`]).
pub const RASTERIZE_BWD_SUBGROUP: KernelSpec = KernelSpec {
    file: "rasterize_bwd_subgroup.wgsl",
    source: shader!("rasterize_bwd_subgroup.wgsl"),
    entry: "rasterize_bwd",
    bindings: RASTERIZE_BWD.bindings,
};
pub const PROJECT_BWD: KernelSpec = KernelSpec {
    file: "project_bwd.wgsl",
    source: shader!("project_bwd.wgsl"),
    entry: "project_bwd",
    bindings: &[CAMERA, R, R, R, R, R, W, W, W, W, W],
};
pub const SH_BWD: KernelSpec = KernelSpec {
    file: "sh_bwd.wgsl",
    source: shader!("sh_bwd.wgsl"),
    entry: "sh_bwd",
    bindings: &[CAMERA, R, R, R, R, R, R, W, W, W, W, W],
};
/// The backward pass's kernels (registered in `gpu::kernels::REGISTRY`).
pub const SPECS: &[&KernelSpec] = &[&RASTERIZE_BWD, &RASTERIZE_BWD_SUBGROUP, &PROJECT_BWD, &SH_BWD];

/// Gradient buffers for a scene of `n` Gaussians, laid out like the parameters.
pub struct Gradients {
    pub n: u32,
    pub sh_degree: u32,
    /// `[n][10]` projected-space gradients (accumulated with atomics; cleared every pass).
    pub v_projected: wgpu::Buffer,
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
    pub fn new(device: &wgpu::Device, n: u32, sh_degree: u32) -> Self {
        let n64 = n as u64;
        let workgroups = n.div_ceil(WG_SIZE).max(1);
        let band_floats = sh_band_floats(sh_degree);
        Gradients {
            n,
            sh_degree,
            v_projected: buffers::storage(device, "v_projected", n64 * V_PROJECTED_STRIDE as u64 * 4),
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
}

impl Backward {
    pub fn new(device: &wgpu::Device, features: ShaderFeatures) -> Self {
        Backward {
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
    /// d the planar outputs (rgb `[h][w][3]`, alpha `[h][w]`, depth `[h][w]`); gradients are
    /// written (not accumulated) into `grads`.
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
        let d = &renderer.ctx.device;
        let sorted_ids = &frame.isect_pairs[frame.tile_sort.result_index()].1;
        let raster = self.rasterize_bwd.bind(
            d,
            &[
                &frame.camera,
                &frame.ranges,
                sorted_ids,
                &frame.projected,
                &frame.colors,
                &frame.out_image,
                &frame.out_last,
                &frame.out_final_t,
                v_image,
                &grads.v_projected,
            ],
        );
        let project = self.project_bwd.bind(
            d,
            &[
                &frame.camera,
                &scene.means,
                &scene.log_scales,
                &scene.quats,
                &frame.projected,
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
                &frame.camera,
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
        encoder.clear_buffer(&grads.v_projected, 0, None);
        let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor { label: Some("backward"), timestamp_writes: None });
        let (tx, ty) = crate::gpu::uniforms::tile_count(frame.width, frame.height);
        let per_gaussian = grid(scene.num_gaussians.div_ceil(WG_SIZE).max(1));
        for (kernel, bind, (x, y)) in [
            (&self.rasterize_bwd, &raster, (tx, ty)),
            (&self.project_bwd, &project, per_gaussian),
            (&self.sh_bwd, &sh, per_gaussian),
        ] {
            pass.set_pipeline(&kernel.pipeline);
            pass.set_bind_group(0, bind, &[]);
            pass.dispatch_workgroups(x, y, 1);
        }
    }
}
