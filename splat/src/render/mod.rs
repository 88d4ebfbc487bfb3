//! The forward rasterizer on wgpu.
//!
//! [`Renderer::render`] runs the stages of [`Stage`] in order, each a kernel in `shaders/`:
//! project → SH colour → depth sort → tile count → scan → intersection sizing → tile keys →
//! tile sort → tile ranges → rasterize, then reads back the image (and the intersection count,
//! which tells whether the intersection buffers were large enough; if not, they grow and the
//! frame is rendered again). A frame whose list would outgrow [`Renderer::isect_limit`] (the
//! adapter's storage-binding limit, 128 MiB on lavapipe: 33.5M intersections) is rendered in
//! horizontal bands of whole tile rows, each band a crop of the camera. Pipelines are built
//! once per [`Renderer`]; the per-frame buffers are kept and reused while the scene and image
//! size stay the same.

pub mod scan;
pub mod scatter_add;
pub mod sort;

use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use crate::camera::Camera;
use crate::constants::{ALPHA_PLANE, DEPTH_PLANE, TILE_SIZE, WG_SIZE};
use crate::gaussians::{join_rows, sh_band_floats, split_rows, Gaussians, SH_REST_BANDS};
use crate::gpu::uniforms::{tile_count, CameraUniform, IsectParams};
use crate::gpu::{buffers, grid, kernels::Kernels, GpuContext, GpuError, MAX_WORKGROUPS_PER_DIM};
use crate::output::RenderOutput;
use sort::{SortDispatch, SortPlan};

/// Bytes of one `Projected` (shaders/common.wgsl).
const PROJECTED_BYTES: u64 = 32;
/// Bytes of one colour (vec4<f32>).
const COLOR_BYTES: u64 = 16;
/// Float planes of the output image ([`crate::constants::OUTPUT_PLANES`]), as a byte-size factor.
pub(crate) const OUTPUT_PLANES: u64 = crate::constants::OUTPUT_PLANES as u64;
/// Depth keys are full f32 bit patterns.
const DEPTH_KEY_BITS: u32 = 32;
/// Byte offsets in the indirect-dispatch buffer written by `isect_args.wgsl`: one grid for
/// passes with one thread per intersection, one for radix-sort blocks.
const PER_ISECT_DISPATCH_OFFSET: u64 = 0;
const SORT_DISPATCH_OFFSET: u64 = 16;
/// Initial intersection capacity per Gaussian; grows on overflow.
const INITIAL_ISECTS_PER_GAUSSIAN: u64 = 4;
/// Minimum initial intersection capacity.
const MIN_ISECT_CAPACITY: u64 = 1 << 16;
/// Headroom when the intersection buffers grow after an overflow.
const ISECT_GROWTH: f64 = 1.25;

static NEXT_SCENE_ID: AtomicU64 = AtomicU64::new(0);

/// Bytes per Gaussian of the per-Gaussian buffers that a render binds whole and that can be
/// the largest, by name: the projection's output and the SH bands (every other parameter and
/// the colours take at most 16 B, half a projected Gaussian).
pub(crate) fn per_gaussian_bindings(sh_degree: u32) -> Vec<(String, u64)> {
    let mut out = vec![("the projected Gaussians".to_string(), PROJECTED_BYTES)];
    for (l, floats) in sh_band_floats(sh_degree).into_iter().enumerate() {
        out.push((format!("the SH band-{} coefficients", l + 1), floats as u64 * 4));
    }
    out
}

/// A Gaussian scene uploaded to the GPU, one buffer per parameter.
pub struct GpuScene {
    id: u64,
    pub num_gaussians: u32,
    pub sh_degree: u32,
    pub means: wgpu::Buffer,
    pub log_scales: wgpu::Buffer,
    pub quats: wgpu::Buffer,
    pub opacity_logits: wgpu::Buffer,
    pub sh_dc: wgpu::Buffer,
    /// The SH rest coefficients by band ([`sh_band_floats`]): band `l` is `[n][2l + 1][3]`.
    pub sh_rest: [wgpu::Buffer; SH_REST_BANDS],
    /// `[num_gaussians]`, the live key count of the depth sort.
    count: wgpu::Buffer,
}

impl GpuScene {
    /// Uploads `g` (validated first). Fails when a parameter buffer would exceed the adapter's
    /// storage-binding limit.
    pub fn new(ctx: &GpuContext, g: &Gaussians) -> anyhow::Result<Self> {
        g.validate()?;
        let n = u32::try_from(g.len()).map_err(|_| anyhow::anyhow!("{} Gaussians exceed u32", g.len()))?;
        let nb = g.len() as u64;
        for (what, bytes) in per_gaussian_bindings(g.sh_degree) {
            ctx.check_binding(&what, nb * bytes)?;
        }
        let d = &ctx.device;
        let bands = split_rows(&g.sh_rest, g.len(), &sh_band_floats(g.sh_degree));
        Ok(GpuScene {
            id: NEXT_SCENE_ID.fetch_add(1, Ordering::Relaxed),
            num_gaussians: n,
            sh_degree: g.sh_degree,
            means: buffers::storage_init(d, "means", &g.means),
            log_scales: buffers::storage_init(d, "log_scales", &g.log_scales),
            quats: buffers::storage_init(d, "quats", &g.quats),
            opacity_logits: buffers::storage_init(d, "opacity_logits", &g.opacity_logits),
            sh_dc: buffers::storage_init(d, "sh_dc", &g.sh_dc),
            sh_rest: std::array::from_fn(|l| buffers::storage_init(d, &format!("sh_band{}", l + 1), &bands[l])),
            count: buffers::storage_init(d, "num_gaussians", &[n]),
        })
    }
}

impl GpuScene {
    /// Reads the parameters back (refine steps, checkpoints; not for per-frame paths).
    pub fn download(&self, ctx: &GpuContext) -> Gaussians {
        read_params(
            ctx,
            [&self.means, &self.log_scales, &self.quats, &self.opacity_logits, &self.sh_dc],
            self.sh_rest.each_ref(),
            self.num_gaussians as usize,
            self.sh_degree,
        )
    }
}

/// Reads flat f32 buffers in the parameter layout (means, log-scales, quats, opacity logits,
/// SH DC; the SH rest by band) back into a [`Gaussians`]: the parameters or their gradients.
pub(crate) fn read_params(
    ctx: &GpuContext,
    b: [&wgpu::Buffer; 5],
    sh_rest: [&wgpu::Buffer; SH_REST_BANDS],
    n: usize,
    sh_degree: u32,
) -> Gaussians {
    let widths = sh_band_floats(sh_degree);
    let bands: Vec<Vec<f32>> = sh_rest.iter().zip(widths).map(|(b, w)| buffers::read_buffer(ctx, b, n * w)).collect();
    let v3 = |b: &wgpu::Buffer| -> Vec<[f32; 3]> { bytemuck::cast_slice(&buffers::read_buffer::<f32>(ctx, b, 3 * n)).to_vec() };
    let quats: Vec<f32> = buffers::read_buffer(ctx, b[2], 4 * n);
    Gaussians {
        sh_degree,
        means: v3(b[0]),
        log_scales: v3(b[1]),
        quats: bytemuck::cast_slice(&quats).to_vec(),
        opacity_logits: buffers::read_buffer(ctx, b[3], n),
        sh_dc: v3(b[4]),
        sh_rest: join_rows(&bands, n, &widths),
    }
}

/// The stages of a forward render, in order (also the rows of the benchmark table).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Stage {
    Project,
    ShColor,
    DepthSort,
    TileCount,
    Scan,
    IsectArgs,
    TileKeys,
    TileSort,
    TileRanges,
    Rasterize,
}

impl Stage {
    pub const ALL: [Stage; 10] = [
        Stage::Project,
        Stage::ShColor,
        Stage::DepthSort,
        Stage::TileCount,
        Stage::Scan,
        Stage::IsectArgs,
        Stage::TileKeys,
        Stage::TileSort,
        Stage::TileRanges,
        Stage::Rasterize,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Stage::Project => "project",
            Stage::ShColor => "sh",
            Stage::DepthSort => "depth_sort",
            Stage::TileCount => "tile_count",
            Stage::Scan => "prefix_sum",
            Stage::IsectArgs => "isect_args",
            Stage::TileKeys => "tile_keys",
            Stage::TileSort => "tile_sort",
            Stage::TileRanges => "tile_ranges",
            Stage::Rasterize => "rasterize",
        }
    }
}

/// Per-frame GPU state for one (scene, image size, intersection capacity).
pub(crate) struct FrameState {
    pub(crate) scene_id: u64,
    pub(crate) width: u32,
    pub(crate) height: u32,
    pub(crate) isect_capacity: u32,
    pub(crate) n: u32,
    pub(crate) buf: FrameBuffers,
    pub(crate) depth_sort: SortPlan,
    pub(crate) tile_sort: SortPlan,
    pub(crate) count_scan: scan::ScanPlan,
    pub(crate) bind: FrameBindGroups,
}

/// The buffers of one frame; the shapes are for `n` Gaussians, an `hw` = width x height image
/// and `cap` tile-Gaussian intersections.
pub(crate) struct FrameBuffers {
    pub(crate) camera: wgpu::Buffer,
    /// `[n]` projected splats, `PROJECTED_BYTES` each.
    pub(crate) projected: wgpu::Buffer,
    /// `[n]` view-dependent colours, `COLOR_BYTES` each.
    pub(crate) colors: wgpu::Buffer,
    /// `[n + 1]` tiles per Gaussian, scanned in place into slot offsets.
    pub(crate) tile_offsets: wgpu::Buffer,
    /// `[4]` u32: intersections to process, intersections wanted, overflow flag.
    pub(crate) isect_info: wgpu::Buffer,
    /// `[8]` u32: indirect grids of the per-intersection kernels and of the tile sort's blocks.
    pub(crate) dispatch: wgpu::Buffer,
    /// `[tiles]` (start, end) into the sorted intersection list.
    pub(crate) ranges: wgpu::Buffer,
    /// `OUTPUT_PLANES * hw` floats: RGB interleaved `[hw, 3]`, then the alpha and depth planes.
    pub(crate) out_image: wgpu::Buffer,
    /// `[hw]` entries of the pixel's tile range composited before it saturated (where the
    /// backward pass starts).
    pub(crate) out_last: wgpu::Buffer,
    /// `[hw]` final transmittance per pixel.
    pub(crate) out_final_t: wgpu::Buffer,
    /// Read-back of `out_image` and `isect_info`.
    pub(crate) staging: wgpu::Buffer,
    // Buffer pairs of the two sorts, `[n]` and `[cap]` (keys, values); the sorted result is
    // pair `*_sort.result_index()`.
    pub(crate) depth_pairs: [(wgpu::Buffer, wgpu::Buffer); 2],
    pub(crate) isect_pairs: [(wgpu::Buffer, wgpu::Buffer); 2],
    isect_params: wgpu::Buffer,
}

pub(crate) struct FrameBindGroups {
    project: wgpu::BindGroup,
    sh: wgpu::BindGroup,
    tile_count: wgpu::BindGroup,
    isect_args: wgpu::BindGroup,
    tile_keys: wgpu::BindGroup,
    tile_ranges: wgpu::BindGroup,
    rasterize: wgpu::BindGroup,
}

/// Number of significant bits of tile ids `0..tiles`.
fn tile_bits(tiles: u32) -> u32 {
    u32::BITS - tiles.saturating_sub(1).leading_zeros()
}

impl FrameBuffers {
    fn new(d: &wgpu::Device, n: u32, width: u32, height: u32, isect_capacity: u32) -> Self {
        let n64 = n as u64;
        let (tx, ty) = tile_count(width, height);
        let hw = width as u64 * height as u64;
        let cap = isect_capacity as u64;
        let pair = |label: &str, len: u64| (buffers::storage(d, label, len * 4), buffers::storage(d, label, len * 4));
        FrameBuffers {
            camera: buffers::uniform_init(d, "camera", &CameraUniform::new(&dummy_camera(width, height), 0, [0.0; 3], 0)),
            projected: buffers::storage(d, "projected", n64 * PROJECTED_BYTES),
            colors: buffers::storage(d, "colors", n64 * COLOR_BYTES),
            tile_offsets: buffers::storage(d, "tile_counts", (n64 + 1) * 4),
            isect_info: buffers::storage(d, "isect_info", 16),
            dispatch: buffers::storage_with(d, "isect_dispatch", 32, wgpu::BufferUsages::INDIRECT),
            ranges: buffers::storage(d, "tile_ranges", (tx * ty) as u64 * 8),
            out_image: buffers::storage(d, "out_image", hw * OUTPUT_PLANES * 4),
            out_last: buffers::storage(d, "out_last", hw * 4),
            out_final_t: buffers::storage(d, "out_final_t", hw * 4),
            staging: buffers::staging(d, "frame_staging", hw * OUTPUT_PLANES * 4 + 16),
            depth_pairs: [pair("depth_keys", n64), pair("depth_keys_b", n64)],
            isect_pairs: [pair("isect_keys", cap), pair("isect_keys_b", cap)],
            isect_params: buffers::uniform_init(
                d,
                "isect_params",
                &IsectParams { n, capacity: isect_capacity, max_wg_x: MAX_WORKGROUPS_PER_DIM, pad: 0 },
            ),
        }
    }

    /// The depth sort over the scene's `n` Gaussians and the tile sort over the intersection
    /// list (its length read on the GPU from `isect_info`).
    fn sort_plans(&self, d: &wgpu::Device, k: &Kernels, scene: &GpuScene, isect_capacity: u32, tiles: u32) -> (SortPlan, SortPlan) {
        let (dp, ip) = (&self.depth_pairs, &self.isect_pairs);
        let depth_sort = SortPlan::new(
            d,
            k,
            [&dp[0].0, &dp[1].0],
            [&dp[0].1, &dp[1].1],
            scene.count.as_entire_buffer_binding(),
            scene.num_gaussians,
            DEPTH_KEY_BITS,
        );
        let tile_sort = SortPlan::new(
            d,
            k,
            [&ip[0].0, &ip[1].0],
            [&ip[0].1, &ip[1].1],
            wgpu::BufferBinding { buffer: &self.isect_info, offset: 0, size: wgpu::BufferSize::new(4) },
            isect_capacity,
            tile_bits(tiles),
        );
        (depth_sort, tile_sort)
    }
}

impl FrameBindGroups {
    /// Each forward kernel's bindings, in its WGSL binding order; the sorted keys and ids are
    /// read from the buffer of each pair that its sort leaves them in.
    fn new(d: &wgpu::Device, k: &Kernels, scene: &GpuScene, b: &FrameBuffers, depth_sort: &SortPlan, tile_sort: &SortPlan) -> Self {
        let depth_ids = &b.depth_pairs[depth_sort.result_index()].1;
        let (sorted_tiles, sorted_ids) = &b.isect_pairs[tile_sort.result_index()];
        FrameBindGroups {
            project: k.project.bind(
                d,
                &[
                    &b.camera,
                    &scene.means,
                    &scene.log_scales,
                    &scene.quats,
                    &scene.opacity_logits,
                    &b.projected,
                    &b.depth_pairs[0].0,
                    &b.depth_pairs[0].1,
                ],
            ),
            sh: k.sh_to_color.bind(d, &[&b.camera, &scene.means, &scene.sh_dc, &scene.sh_rest[0], &scene.sh_rest[1], &scene.sh_rest[2], &b.colors]),
            tile_count: k.tile_count.bind(d, &[&b.camera, &b.projected, depth_ids, &b.tile_offsets]),
            isect_args: k.isect_args.bind(d, &[&b.isect_params, &b.tile_offsets, &b.isect_info, &b.dispatch]),
            tile_keys: k.tile_keys.bind(
                d,
                &[&b.camera, &b.isect_params, &b.projected, depth_ids, &b.tile_offsets, &b.isect_pairs[0].0, &b.isect_pairs[0].1],
            ),
            tile_ranges: k.tile_ranges.bind(d, &[&b.isect_info, sorted_tiles, &b.ranges]),
            rasterize: k.rasterize.bind(
                d,
                &[&b.camera, &b.ranges, sorted_ids, &b.projected, &b.colors, &b.out_image, &b.out_last, &b.out_final_t],
            ),
        }
    }
}

impl FrameState {
    fn new(ctx: &GpuContext, k: &Kernels, scene: &GpuScene, width: u32, height: u32, isect_capacity: u32) -> Self {
        let d = &ctx.device;
        let n = scene.num_gaussians;
        let (tx, ty) = tile_count(width, height);
        let buf = FrameBuffers::new(d, n, width, height, isect_capacity);
        let (depth_sort, tile_sort) = buf.sort_plans(d, k, scene, isect_capacity, tx * ty);
        let count_scan = scan::ScanPlan::new(d, k, &buf.tile_offsets, n + 1);
        let bind = FrameBindGroups::new(d, k, scene, &buf, &depth_sort, &tile_sort);
        FrameState { scene_id: scene.id, width, height, isect_capacity, n, buf, depth_sort, tile_sort, count_scan, bind }
    }

    fn matches(&self, scene: &GpuScene, width: u32, height: u32) -> bool {
        self.scene_id == scene.id && self.width == width && self.height == height
    }

    /// Records one stage into a compute pass.
    fn encode(&self, k: &Kernels, stage: Stage, pass: &mut wgpu::ComputePass<'_>) {
        let per_gaussian = grid(self.n.div_ceil(WG_SIZE).max(1));
        let run = |pass: &mut wgpu::ComputePass<'_>, kernel: &crate::gpu::kernels::Kernel, bg: &wgpu::BindGroup, xy: (u32, u32)| {
            kernel.record(pass, bg, xy);
        };
        match stage {
            Stage::Project => run(pass, &k.project, &self.bind.project, per_gaussian),
            Stage::ShColor => run(pass, &k.sh_to_color, &self.bind.sh, per_gaussian),
            Stage::DepthSort => self.depth_sort.encode(k, pass, &SortDispatch::Capacity),
            Stage::TileCount => run(pass, &k.tile_count, &self.bind.tile_count, grid((self.n + 1).div_ceil(WG_SIZE))),
            Stage::Scan => self.count_scan.encode(k, pass),
            Stage::IsectArgs => run(pass, &k.isect_args, &self.bind.isect_args, (1, 1)),
            Stage::TileKeys => run(pass, &k.tile_keys, &self.bind.tile_keys, per_gaussian),
            Stage::TileSort => self.tile_sort.encode(k, pass, &SortDispatch::Indirect(&self.buf.dispatch, SORT_DISPATCH_OFFSET)),
            Stage::TileRanges => {
                pass.set_pipeline(&k.tile_ranges.pipeline);
                pass.set_bind_group(0, &self.bind.tile_ranges, &[]);
                pass.dispatch_workgroups_indirect(&self.buf.dispatch, PER_ISECT_DISPATCH_OFFSET);
            }
            Stage::Rasterize => {
                let (tx, ty) = tile_count(self.width, self.height);
                run(pass, &k.rasterize, &self.bind.rasterize, (tx, ty));
            }
        }
    }
}

fn dummy_camera(width: u32, height: u32) -> Camera {
    Camera { c2w: glam::DMat4::IDENTITY, fx: 1.0, fy: 1.0, cx: 0.0, cy: 0.0, width, height }
}

/// Wall-clock time of each stage of one frame (each stage submitted and waited for alone, so
/// every row includes one submit-and-wait round trip).
#[derive(Clone, Debug, Default)]
pub struct StageTimes {
    pub stages: Vec<(Stage, Duration)>,
    pub readback: Duration,
    /// Tile-Gaussian intersections of the frame (summed over its bands).
    pub intersections: u32,
}

impl StageTimes {
    /// Adds a band's times stage by stage (a frame in bands reports their sums).
    fn add(&mut self, band: &StageTimes) {
        if self.stages.is_empty() {
            self.stages = band.stages.iter().map(|&(s, _)| (s, Duration::ZERO)).collect();
        }
        for ((_, total), (_, d)) in self.stages.iter_mut().zip(&band.stages) {
            *total += *d;
        }
        self.readback += band.readback;
        self.intersections = self.intersections.saturating_add(band.intersections);
    }
}

/// Render options beside the camera.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RenderOptions {
    /// Colour composited behind the Gaussians (DESIGN.md default: black).
    pub background: [f32; 3],
}

impl Default for RenderOptions {
    fn default() -> Self {
        RenderOptions { background: [0.0; 3] }
    }
}

/// The forward rasterizer: pipelines built once, per-frame buffers reused.
pub struct Renderer {
    pub ctx: GpuContext,
    kernels: Kernels,
    frame: Option<FrameState>,
    /// Most tile-Gaussian intersections one frame's list may hold.
    isect_limit: u32,
    /// The band count the last banded frame needed, for the next frame of that size.
    bands: Option<BandMemory>,
    /// Bands of the last frame [`Self::render`] returned (1: whole).
    last_bands: u32,
}

/// How many bands frames of one scene and image size need.
#[derive(Clone, Copy, Debug)]
struct BandMemory {
    scene_id: u64,
    width: u32,
    height: u32,
    bands: u32,
}

impl BandMemory {
    /// Whether this is the memory of `other`'s scene and image size.
    fn is_for(&self, other: &BandMemory) -> bool {
        (self.scene_id, self.width, self.height) == (other.scene_id, other.width, other.height)
    }
}

/// One attempt at a frame (or band): rendered, or the intersections it needs beyond the limit.
enum Attempt {
    Rendered(RenderOutput),
    NeedsMore { wanted: u64 },
}

/// The largest intersection list a binding limit of `bytes` allows: 4-byte keys, rounded down
/// to a power of two (capacities grow in powers of two).
fn isect_limit_for(bytes: u64) -> u32 {
    let n = (bytes / 4).clamp(1, u32::MAX as u64);
    1 << n.ilog2()
}

/// The largest intersection list `ctx`'s storage bindings allow.
fn adapter_isect_limit(ctx: &GpuContext) -> u32 {
    isect_limit_for(ctx.device.limits().max_storage_buffer_binding_size)
}

impl Renderer {
    pub fn new(ctx: GpuContext) -> Self {
        let features = crate::gpu::kernels::ShaderFeatures::of(&ctx);
        Self::with_features(ctx, features)
    }

    /// A renderer whose kernels are built for `features` instead of what `ctx` was opened
    /// with (to compare variants on one device; `features` must be ones the device has).
    pub fn with_features(ctx: GpuContext, features: crate::gpu::kernels::ShaderFeatures) -> Self {
        let kernels = Kernels::new(&ctx.device, features);
        let isect_limit = adapter_isect_limit(&ctx);
        Renderer { ctx, kernels, frame: None, isect_limit, bands: None, last_bands: 1 }
    }

    /// Most tile-Gaussian intersections one frame's list holds (16 bytes of GPU memory each:
    /// two key/value buffer pairs). [`Self::render`] splits a frame that needs more into
    /// horizontal bands; the training path ([`Self::encode_forward`]) does not, and fails.
    pub fn isect_limit(&self) -> u32 {
        self.isect_limit
    }

    /// How many bands the last frame [`Self::render`] returned was rendered in (1: whole).
    pub fn last_bands(&self) -> u32 {
        self.last_bands
    }

    /// Lowers [`Self::isect_limit`] (to bound the list's memory), rounded down to a power of
    /// two; it never rises above the adapter's binding limit.
    pub fn set_isect_limit(&mut self, max_intersections: u32) {
        self.isect_limit = isect_limit_for(max_intersections as u64 * 4).min(adapter_isect_limit(&self.ctx));
        self.frame = None;
        self.bands = None;
    }

    pub fn kernels(&self) -> &Kernels {
        &self.kernels
    }

    /// Uploads a scene to this renderer's device.
    pub fn upload(&self, g: &Gaussians) -> anyhow::Result<GpuScene> {
        GpuScene::new(&self.ctx, g)
    }

    /// Renders one frame and reads back RGB, alpha and depth.
    pub fn render(&mut self, scene: &GpuScene, camera: &Camera, opts: &RenderOptions) -> Result<RenderOutput, GpuError> {
        self.render_inner(scene, camera, opts, None)
    }

    /// Like [`Self::render`], but submits each stage alone and times it.
    pub fn render_profiled(
        &mut self,
        scene: &GpuScene,
        camera: &Camera,
        opts: &RenderOptions,
    ) -> Result<(RenderOutput, StageTimes), GpuError> {
        let mut times = StageTimes::default();
        let out = self.render_inner(scene, camera, opts, Some(&mut times))?;
        Ok((out, times))
    }

    fn prepare(&mut self, scene: &GpuScene, width: u32, height: u32, min_capacity: u64) -> Result<(), GpuError> {
        let fits = self
            .frame
            .as_ref()
            .is_some_and(|f| f.matches(scene, width, height) && f.isect_capacity as u64 >= min_capacity);
        if fits {
            return Ok(());
        }
        // A new scene of the same image size (e.g. after an MCMC refine step) starts from the
        // capacity the last one needed.
        let keep = self.frame.as_ref().filter(|f| f.width == width && f.height == height).map_or(0, |f| f.isect_capacity as u64);
        let initial = (scene.num_gaussians as u64 * INITIAL_ISECTS_PER_GAUSSIAN).max(MIN_ISECT_CAPACITY);
        if min_capacity > self.isect_limit as u64 {
            return Err(self.list_too_large("the tile-Gaussian intersection list", min_capacity));
        }
        let capacity = min_capacity.max(keep).max(initial).next_power_of_two().min(self.isect_limit as u64);
        self.ctx.check_binding("the tile-Gaussian intersection list", capacity * 4)?;
        let capacity = u32::try_from(capacity).unwrap_or(u32::MAX);
        self.frame = None; // free the old buffers first
        self.frame = Some(FrameState::new(&self.ctx, &self.kernels, scene, width, height, capacity));
        Ok(())
    }

    /// Records a whole forward frame into `encoder` without reading anything back (the
    /// training path): the outputs stay on the GPU in [`Self::frame_buffers`]. The
    /// intersection buffers keep the size of the last frame; [`Self::check_overflow`] tells
    /// whether they were large enough and grows them for the next frame.
    pub fn encode_forward(
        &mut self,
        encoder: &mut wgpu::CommandEncoder,
        scene: &GpuScene,
        camera: &Camera,
        opts: &RenderOptions,
    ) -> Result<(), GpuError> {
        self.prepare(scene, camera.width, camera.height, 0)?;
        let frame = self.frame.as_ref().expect("prepared");
        let uniform = CameraUniform::new(camera, scene.sh_degree, opts.background, scene.num_gaussians);
        self.ctx.queue.write_buffer(&frame.buf.camera, 0, bytemuck::bytes_of(&uniform));
        encoder.clear_buffer(&frame.buf.ranges, 0, None);
        let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor { label: Some("forward"), timestamp_writes: None });
        for stage in Stage::ALL {
            frame.encode(&self.kernels, stage, &mut pass);
        }
        Ok(())
    }

    /// The GPU buffers of the last encoded frame (outputs and per-pixel state).
    pub(crate) fn frame_buffers(&self) -> Option<&FrameState> {
        self.frame.as_ref()
    }

    /// Reads the last frame's intersection info (waits for the GPU); when the list overflowed,
    /// grows the buffers for the next frame and returns `true`.
    pub fn check_overflow(&mut self, scene: &GpuScene) -> Result<bool, GpuError> {
        let Some(frame) = self.frame.as_ref() else { return Ok(false) };
        let info: Vec<u32> = buffers::read_buffer(&self.ctx, &frame.buf.isect_info, 4);
        if info[2] == 0 {
            return Ok(false);
        }
        let (w, h) = (frame.width, frame.height);
        self.prepare(scene, w, h, (info[1] as f64 * ISECT_GROWTH) as u64)?;
        Ok(true)
    }

    /// An intersection list of `needed` entries is beyond [`Self::isect_limit`].
    fn list_too_large(&self, what: &str, needed: u64) -> GpuError {
        GpuError::BindingTooLarge { what: what.to_string(), needed: needed * 4, limit: self.isect_limit as u64 * 4, adapter: self.ctx.describe() }
    }

    /// The whole frame, or, when its intersections outgrow the limit, the frame in bands (as
    /// many as the last frame of this scene and size needed, more when a band outgrows it).
    fn render_inner(
        &mut self,
        scene: &GpuScene,
        camera: &Camera,
        opts: &RenderOptions,
        mut times: Option<&mut StageTimes>,
    ) -> Result<RenderOutput, GpuError> {
        let memory = BandMemory { scene_id: scene.id, width: camera.width, height: camera.height, bands: 1 };
        let mut bands = self.bands.filter(|m| m.is_for(&memory)).map_or(1, |m| m.bands);
        loop {
            if let Some(t) = times.as_deref_mut() {
                *t = StageTimes::default();
            }
            let attempt = if bands == 1 { self.attempt(scene, camera, camera, opts, times.as_deref_mut())? } else { self.render_bands(scene, camera, opts, bands, times.as_deref_mut())? };
            match attempt {
                Attempt::Rendered(out) => {
                    self.bands = (bands > 1).then_some(BandMemory { bands, ..memory });
                    self.last_bands = bands;
                    return Ok(out);
                }
                Attempt::NeedsMore { wanted } => bands = self.more_bands(camera, bands, wanted)?,
            }
        }
    }

    /// The band count after a band of `bands` wanted `wanted` intersections: enough for that
    /// density over the frame, and at least one more. A frame cannot have more bands than tile
    /// rows.
    fn more_bands(&self, camera: &Camera, bands: u32, wanted: u64) -> Result<u32, GpuError> {
        let per_band = (wanted as f64 * ISECT_GROWTH / self.isect_limit as f64).ceil() as u32;
        let next = (bands.saturating_mul(per_band)).max(bands + 1);
        let tile_rows = camera.height.div_ceil(TILE_SIZE);
        if bands >= tile_rows {
            return Err(self.list_too_large(&format!("the tile-Gaussian intersection list of one {TILE_SIZE}-pixel row of tiles"), wanted));
        }
        Ok(next.min(tile_rows))
    }

    /// The frame as `bands` horizontal bands of whole tile rows, each rendered through a crop
    /// of `camera` (the principal point moved up by the band's first row) and its rows stacked.
    /// Every band has the same height, so they share one set of buffers; the last may reach
    /// past the image, and its extra rows are dropped.
    fn render_bands(
        &mut self,
        scene: &GpuScene,
        camera: &Camera,
        opts: &RenderOptions,
        bands: u32,
        mut times: Option<&mut StageTimes>,
    ) -> Result<Attempt, GpuError> {
        let band_height = camera.height.div_ceil(TILE_SIZE).div_ceil(bands) * TILE_SIZE;
        let mut out = RenderOutput { width: camera.width, height: camera.height, ..Default::default() };
        for top in (0..camera.height).step_by(band_height as usize) {
            let band = Camera { height: band_height, cy: camera.cy - top as f64, ..*camera };
            let mut band_times = times.as_ref().map(|_| StageTimes::default());
            let part = match self.attempt(scene, &band, camera, opts, band_times.as_mut())? {
                Attempt::Rendered(part) => part,
                more => return Ok(more),
            };
            let rows = band_height.min(camera.height - top) as usize;
            let w = camera.width as usize;
            out.rgb.extend_from_slice(&part.rgb[..rows * w * 3]);
            out.alpha.extend_from_slice(&part.alpha[..rows * w]);
            out.depth.extend_from_slice(&part.depth[..rows * w]);
            if let (Some(t), Some(b)) = (times.as_deref_mut(), band_times) {
                t.add(&b);
            }
        }
        Ok(Attempt::Rendered(out))
    }

    /// One frame (or band: `camera` a crop of `frame`) within the limit: grows the list on
    /// overflow and renders again; `NeedsMore` when it would outgrow [`Self::isect_limit`].
    fn attempt(
        &mut self,
        scene: &GpuScene,
        camera: &Camera,
        frame: &Camera,
        opts: &RenderOptions,
        mut times: Option<&mut StageTimes>,
    ) -> Result<Attempt, GpuError> {
        let (mut min_capacity, mut wanted_before) = (0, 0);
        loop {
            if min_capacity > self.isect_limit as u64 {
                return Ok(Attempt::NeedsMore { wanted: wanted_before });
            }
            self.prepare(scene, camera.width, camera.height, min_capacity)?;
            let state = self.frame.as_ref().expect("prepared");
            let uniform = CameraUniform::new(camera, scene.sh_degree, opts.background, scene.num_gaussians).with_fov_clamp_of(frame);
            self.ctx.queue.write_buffer(&state.buf.camera, 0, bytemuck::bytes_of(&uniform));
            let (out, info) = self.run_frame(state, times.as_deref_mut());
            let (wanted, overflow) = (info[1], info[2] != 0);
            if !overflow {
                if let Some(t) = times.as_deref_mut() {
                    t.intersections = wanted;
                }
                return Ok(Attempt::Rendered(out));
            }
            wanted_before = wanted as u64;
            min_capacity = (wanted as f64 * ISECT_GROWTH) as u64;
            if let Some(t) = times.as_deref_mut() {
                t.stages.clear();
            }
        }
    }

    /// Encodes and submits all stages (one pass, or one submission per stage when timing),
    /// then reads back the image planes and the intersection info.
    fn run_frame(&self, frame: &FrameState, mut times: Option<&mut StageTimes>) -> (RenderOutput, [u32; 4]) {
        let ctx = &self.ctx;
        let hw = frame.width as u64 * frame.height as u64;
        let image_bytes = hw * OUTPUT_PLANES * 4;
        let mut encoder = ctx.device.create_command_encoder(&Default::default());
        encoder.clear_buffer(&frame.buf.ranges, 0, None);
        for stage in Stage::ALL {
            {
                let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor { label: Some(stage.name()), timestamp_writes: None });
                frame.encode(&self.kernels, stage, &mut pass);
            }
            if let Some(t) = times.as_deref_mut() {
                let start = Instant::now();
                ctx.queue.submit([std::mem::replace(&mut encoder, ctx.device.create_command_encoder(&Default::default())).finish()]);
                ctx.wait();
                t.stages.push((stage, start.elapsed()));
            }
        }
        let start = Instant::now();
        encoder.copy_buffer_to_buffer(&frame.buf.out_image, 0, &frame.buf.staging, 0, image_bytes);
        encoder.copy_buffer_to_buffer(&frame.buf.isect_info, 0, &frame.buf.staging, image_bytes, 16);
        ctx.queue.submit([encoder.finish()]);
        let bytes = buffers::map_read(ctx, &frame.buf.staging, image_bytes + 16);
        let floats: &[f32] = bytemuck::cast_slice(&bytes[..image_bytes as usize]);
        let info: [u32; 4] = bytemuck::pod_read_unaligned(&bytes[image_bytes as usize..]);
        // Start of plane `k` (rgb is planes 0-2, interleaved).
        let plane = |k: u32| k as usize * hw as usize;
        let out = RenderOutput {
            width: frame.width,
            height: frame.height,
            rgb: floats[..plane(ALPHA_PLANE)].to_vec(),
            alpha: floats[plane(ALPHA_PLANE)..plane(ALPHA_PLANE + 1)].to_vec(),
            depth: floats[plane(DEPTH_PLANE)..plane(DEPTH_PLANE + 1)].to_vec(),
        };
        if let Some(t) = times {
            t.readback = start.elapsed();
        }
        (out, info)
    }
}

/// GPU buffers of the last frame, for tests that check one stage against its CPU twin.
pub struct FrameDebug {
    /// `[n]` projected Gaussians as 8 words: x, y, depth, opacity, conic a, b, c as floats,
    /// then the footprint half-widths packed into a u32 ([`FrameDebug::radii`]).
    pub projected: Vec<[f32; 8]>,
    /// `[n]` colours (rgb, unused).
    pub colors: Vec<[f32; 4]>,
    /// `[n]` Gaussian ids in depth order.
    pub depth_ids: Vec<u32>,
    /// `[tiles]` ranges into `isect_ids`.
    pub ranges: Vec<[u32; 2]>,
    /// `[m]` Gaussian ids, tile-sorted.
    pub isect_ids: Vec<u32>,
    /// `[m]` tile ids, sorted.
    pub isect_tiles: Vec<u32>,
}

impl FrameDebug {
    /// Footprint half-widths `(x, y)` in pixels of projected Gaussian `i`; `[0, 0]` if culled.
    pub fn radii(&self, i: usize) -> [u32; 2] {
        let packed = self.projected[i][7].to_bits();
        [packed & crate::constants::RADIUS_MAX, packed >> crate::constants::RADIUS_BITS]
    }
}

impl Renderer {
    /// Reads the intermediate buffers of the last rendered frame (tests only: slow; after a
    /// frame rendered in bands, the last band's).
    pub fn debug_last_frame(&self) -> Option<FrameDebug> {
        let f = self.frame.as_ref()?;
        let ctx = &self.ctx;
        let n = f.n as usize;
        let info: Vec<u32> = buffers::read_buffer(ctx, &f.buf.isect_info, 4);
        let m = info[0] as usize;
        let (tx, ty) = tile_count(f.width, f.height);
        let (tiles_buf, ids_buf) = &f.buf.isect_pairs[f.tile_sort.result_index()];
        Some(FrameDebug {
            projected: buffers::read_buffer(ctx, &f.buf.projected, n),
            colors: buffers::read_buffer(ctx, &f.buf.colors, n),
            depth_ids: buffers::read_buffer(ctx, &f.buf.depth_pairs[f.depth_sort.result_index()].1, n),
            ranges: buffers::read_buffer(ctx, &f.buf.ranges, (tx * ty) as usize),
            isect_ids: buffers::read_buffer(ctx, ids_buf, m),
            isect_tiles: buffers::read_buffer(ctx, tiles_buf, m),
        })
    }

    /// The `[h][w]` count of list entries each pixel walked in the last frame (band).
    pub fn debug_last_counts(&self) -> Option<Vec<u32>> {
        let f = self.frame.as_ref()?;
        Some(buffers::read_buffer(&self.ctx, &f.buf.out_last, (f.width * f.height) as usize))
    }
}

#[cfg(test)]
mod tests {
    use super::tile_bits;

    #[test]
    fn tile_bits_cover_ids() {
        assert_eq!(tile_bits(1), 0);
        assert_eq!(tile_bits(2), 1);
        assert_eq!(tile_bits(300), 9);
        assert_eq!(tile_bits(256), 8);
        assert_eq!(tile_bits(257), 9);
    }
}
