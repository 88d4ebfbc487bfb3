//! `splat bench`: forward-render time per stage for random scenes at a few image sizes and
//! Gaussian counts, next to the adapter's measured FMA peak and storage-access rate.

use std::time::{Duration, Instant};

use serde::Serialize;

use crate::gpu::kernels::{Kernel, BENCH_COPY, BENCH_FMA, BENCH_FMA_CHAINS, BENCH_FMA_ITERS};
use crate::gpu::{buffers, grid, GpuContext};
use crate::random_scene::{default_camera, random_scene, RandomSceneConfig};
use crate::render::{RenderOptions, Renderer, Stage};

/// Estimated flops of one Gaussian-pixel evaluation in `rasterize.wgsl`: offset (2), the
/// quadratic form (8), exp (~10 as a polynomial), alpha clamp and product (2), transmittance
/// (2), rgb + depth accumulation (8). An estimate, stated as such in the report.
pub const FLOPS_PER_EVALUATION: f64 = 32.0;
/// Threads launched by the FMA probe (enough workgroups to fill any adapter).
const FMA_THREADS: u32 = 1 << 20;
/// Flops per FMA (multiply + add).
const FLOPS_PER_FMA: f64 = 2.0;
/// Lanes of a vec4.
const VEC4_LANES: f64 = 4.0;
/// f32 elements the copy probes move: 16 MiB, past any adapter's caches, a multiple of the
/// workgroup size.
const COPY_ELEMENTS: u32 = 1 << 22;
/// Bytes a copied f32 element moves (one read, one write).
const COPY_BYTES_PER_ELEMENT: f64 = 8.0;

/// What to measure.
#[derive(Clone, Debug)]
pub struct BenchConfig {
    pub sizes: Vec<(u32, u32)>,
    pub counts: Vec<usize>,
    pub sh_degree: u32,
    /// Timed frames per case (after one warm-up frame); the median is reported.
    pub frames: usize,
}

impl Default for BenchConfig {
    fn default() -> Self {
        BenchConfig { sizes: vec![(320, 240), (640, 480)], counts: vec![10_000, 100_000, 500_000], sh_degree: 3, frames: 5 }
    }
}

#[derive(Clone, Debug, Serialize)]
pub struct CaseResult {
    pub width: u32,
    pub height: u32,
    pub gaussians: usize,
    /// Summed over the bands.
    pub intersections: u32,
    /// Horizontal bands the frame was rendered in (1: whole; more when its intersection list
    /// outgrew the adapter's binding limit).
    pub bands: u32,
    /// Median wall time of a whole frame submitted at once, readback included (ms).
    pub frame_ms: f64,
    /// Median wall time per stage, each submitted alone (ms; includes one submit-and-wait).
    pub stage_ms: Vec<(String, f64)>,
    pub readback_ms: f64,
    /// Gaussian-pixel evaluations in the rasterizer (sum over pixels of list entries walked).
    pub evaluations: u64,
    /// Estimated rasterizer GFLOP/s (evaluations x FLOPS_PER_EVALUATION / rasterize time).
    pub rasterize_gflops: f64,
    /// `rasterize_gflops` as a share of the measured FMA peak.
    pub rasterize_share_of_peak: f64,
}

#[derive(Clone, Debug, Serialize)]
pub struct BenchReport {
    pub adapter: String,
    pub fma_peak_gflops: f64,
    pub copy: CopyRates,
    pub flops_per_evaluation: f64,
    pub cases: Vec<CaseResult>,
}

/// Measures the adapter's FMA throughput with `shaders/bench_fma.wgsl` (best of 3 runs).
pub fn fma_peak_gflops(ctx: &GpuContext) -> f64 {
    let kernel = Kernel::standalone(&ctx.device, &BENCH_FMA);
    let sink = buffers::storage(&ctx.device, "fma_sink", FMA_THREADS as u64 * 4);
    let bind = kernel.bind(&ctx.device, &[&sink]);
    let (x, y) = grid(FMA_THREADS / crate::constants::WG_SIZE);
    let seconds = best_of_three(ctx, &dispatch(&kernel, &bind, (x, y)));
    let flops = FMA_THREADS as f64 * BENCH_FMA_ITERS as f64 * BENCH_FMA_CHAINS as f64 * VEC4_LANES * FLOPS_PER_FMA;
    flops / seconds / 1e9
}

/// Records one dispatch of `kernel` over a `(x, y)` grid of workgroups.
fn dispatch<'a>(kernel: &'a Kernel, bind: &'a wgpu::BindGroup, xy: (u32, u32)) -> impl Fn(&mut wgpu::CommandEncoder) + 'a {
    move |enc| kernel.record(&mut enc.begin_compute_pass(&Default::default()), bind, xy)
}

/// Seconds of the fastest of three submissions of what `record` encodes, after a warm-up one
/// (pipeline creation is lazy on some drivers).
fn best_of_three(ctx: &GpuContext, record: &dyn Fn(&mut wgpu::CommandEncoder)) -> f64 {
    let run = || {
        let mut enc = ctx.device.create_command_encoder(&Default::default());
        record(&mut enc);
        let start = Instant::now();
        ctx.queue.submit([enc.finish()]);
        ctx.wait();
        start.elapsed()
    };
    run();
    (0..3).map(|_| run()).min().unwrap_or(Duration::from_secs(1)).as_secs_f64()
}

/// How fast the adapter moves f32s through storage buffers: a kernel's loads and stores
/// (`shaders/bench_copy.wgsl`) against the driver's buffer copy.
#[derive(Clone, Copy, Debug, Serialize)]
pub struct CopyRates {
    /// `bench_copy.wgsl`: GB/s counting one read and one write per element.
    pub kernel_gbps: f64,
    /// `copy_buffer_to_buffer` of the same bytes, GB/s counted the same way.
    pub buffer_copy_gbps: f64,
}

impl CopyRates {
    /// The kernel's time per element (one storage load plus one store), ns.
    pub fn kernel_ns_per_element(&self) -> f64 {
        COPY_BYTES_PER_ELEMENT / self.kernel_gbps
    }
}

/// Measures [`CopyRates`] over [`COPY_ELEMENTS`] floats (best of 3 runs after a warm-up),
/// and checks that the kernel copied them: a probe that moved nothing would report a rate.
pub fn copy_rates(ctx: &GpuContext) -> anyhow::Result<CopyRates> {
    let kernel = Kernel::standalone(&ctx.device, &BENCH_COPY);
    let bytes = COPY_ELEMENTS as u64 * 4;
    let values: Vec<f32> = (0..COPY_ELEMENTS).map(|i| i as f32).collect();
    let src = buffers::storage_init(&ctx.device, "copy_src", &values);
    let dst = buffers::storage(&ctx.device, "copy_dst", bytes);
    let bind = kernel.bind(&ctx.device, &[&src, &dst]);
    let (x, y) = grid(COPY_ELEMENTS / crate::constants::WG_SIZE);
    let kernel_s = best_of_three(ctx, &dispatch(&kernel, &bind, (x, y)));
    let copied: Vec<f32> = buffers::read_buffer(ctx, &dst, values.len());
    anyhow::ensure!(copied == values, "bench_copy.wgsl did not copy its {COPY_ELEMENTS} floats");
    let buffer_s = best_of_three(ctx, &|enc| enc.copy_buffer_to_buffer(&src, 0, &dst, 0, bytes));
    let gbps = |s: f64| COPY_ELEMENTS as f64 * COPY_BYTES_PER_ELEMENT / s / 1e9;
    Ok(CopyRates { kernel_gbps: gbps(kernel_s), buffer_copy_gbps: gbps(buffer_s) })
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

/// Runs every (size, count) case.
pub fn run(renderer: &mut Renderer, cfg: &BenchConfig, mut progress: impl FnMut(&str)) -> anyhow::Result<BenchReport> {
    let fma = fma_peak_gflops(&renderer.ctx);
    let copy = copy_rates(&renderer.ctx)?;
    let mut cases = Vec::new();
    for &n in &cfg.counts {
        // One scene per count, seen through each image size with the same field of view.
        let base = default_camera(cfg.sizes[0].0, cfg.sizes[0].1);
        let g = random_scene(&RandomSceneConfig { sh_degree: cfg.sh_degree, ..RandomSceneConfig::bench(n) }, &base);
        let scene = renderer.upload(&g)?;
        for &(w, h) in &cfg.sizes {
            progress(&format!("{n} Gaussians at {w}x{h}"));
            cases.push(time_case(renderer, &scene, &base.resized(w, h), cfg.frames, fma)?);
        }
    }
    Ok(BenchReport { adapter: renderer.ctx.describe(), fma_peak_gflops: fma, copy, flops_per_evaluation: FLOPS_PER_EVALUATION, cases })
}

/// One case: `frames` whole frames timed end to end (after a warm-up that sizes the buffers),
/// then `frames` profiled ones for the per-stage medians; the rasterizer's GFLOP/s is set
/// against `fma_gflops`, the adapter's FMA peak.
fn time_case(renderer: &mut Renderer, scene: &crate::render::GpuScene, cam: &crate::camera::Camera, frames: usize, fma_gflops: f64) -> anyhow::Result<CaseResult> {
    let opts = RenderOptions::default();
    renderer.render(scene, cam, &opts)?;
    let mut frame = Vec::new();
    for _ in 0..frames {
        let start = Instant::now();
        renderer.render(scene, cam, &opts)?;
        frame.push(start.elapsed().as_secs_f64() * 1e3);
    }
    let mut per_stage: Vec<Vec<f64>> = vec![Vec::new(); Stage::ALL.len()];
    let mut readback = Vec::new();
    let mut intersections = 0;
    for _ in 0..frames {
        let (_, t) = renderer.render_profiled(scene, cam, &opts)?;
        for (i, (_, d)) in t.stages.iter().enumerate() {
            per_stage[i].push(d.as_secs_f64() * 1e3);
        }
        readback.push(t.readback.as_secs_f64() * 1e3);
        intersections = t.intersections;
    }
    // The per-pixel counts are the last band's: a banded frame has no total.
    let bands = renderer.last_bands();
    let stage_ms: Vec<(String, f64)> = Stage::ALL.iter().zip(per_stage).map(|(s, v)| (s.name().to_string(), median(v))).collect();
    let raster_ms = stage_ms.iter().find(|(s, _)| s == Stage::Rasterize.name()).map_or(f64::NAN, |s| s.1);
    let (evaluations, gflops) = match bands {
        1 => {
            let e: u64 = renderer.debug_last_counts().unwrap_or_default().iter().map(|&c| c as u64).sum();
            (e, e as f64 * FLOPS_PER_EVALUATION / (raster_ms * 1e-3) / 1e9)
        }
        _ => (0, f64::NAN),
    };
    Ok(CaseResult {
        width: cam.width,
        height: cam.height,
        gaussians: scene.num_gaussians as usize,
        intersections,
        bands,
        frame_ms: median(frame),
        stage_ms,
        readback_ms: median(readback),
        evaluations,
        rasterize_gflops: gflops,
        rasterize_share_of_peak: gflops / fma_gflops,
    })
}

/// The report as a Markdown table.
pub fn table(report: &BenchReport) -> String {
    let mut s = format!(
        "adapter: {}\nFMA peak (bench_fma.wgsl): {:.1} GFLOP/s\nstorage copy (bench_copy.wgsl, one f32 load + store per element): {:.2} GB/s, {:.2} ns per element; copy_buffer_to_buffer: {:.2} GB/s\n\n",
        report.adapter, report.fma_peak_gflops, report.copy.kernel_gbps, report.copy.kernel_ns_per_element(), report.copy.buffer_copy_gbps
    );
    s.push_str("Scene: splat::random_scene::RandomSceneConfig::bench (scales 2.5 mm to 3 cm, depth 0.5 to 6 m).\n\n");
    s.push_str("| size | Gaussians | isects | bands | frame ms |");
    for st in Stage::ALL {
        s.push_str(&format!(" {} |", st.name()));
    }
    s.push_str(" readback | raster GFLOP/s (est.) | % of peak |\n|---|---|---|---|---|");
    for _ in Stage::ALL {
        s.push_str("---|");
    }
    s.push_str("---|---|---|\n");
    for c in &report.cases {
        s.push_str(&format!("| {}x{} | {} | {} | {} | {:.1} |", c.width, c.height, c.gaussians, c.intersections, c.bands, c.frame_ms));
        for (_, ms) in &c.stage_ms {
            s.push_str(&format!(" {ms:.2} |"));
        }
        s.push_str(&format!(
            " {:.2} | {:.1} | {:.0}% |\n",
            c.readback_ms,
            c.rasterize_gflops,
            100.0 * c.rasterize_share_of_peak
        ));
    }
    s.push_str("\nStage columns: ms, each stage submitted and waited for alone (includes one submit round trip); a frame in bands sums them over its bands and has no GFLOP/s estimate.\n");
    s
}

/// The stages [`train_step_on`] times: forward, loss, backward (rasterize_bwd, project_bwd,
/// sh_bwd), the MCMC opacity/scale regularisation gradients, Adam over every parameter, the
/// MCMC position noise.
pub const TRAIN_STAGES: [&str; 6] = ["forward", "loss", "backward", "reg", "adam", "noise"];

/// One training iteration's stages, timed (each submitted and waited for alone).
#[derive(Clone, Debug, Serialize)]
pub struct TrainStepResult {
    /// How the backward summed the gradients: "fixed" (deterministic) or "float" (atomics).
    pub sums: &'static str,
    pub width: u32,
    pub height: u32,
    pub gaussians: usize,
    /// Tile-Gaussian intersections of the view.
    pub intersections: u32,
    /// Median ms per stage ([`TRAIN_STAGES`]).
    pub stage_ms: Vec<(String, f64)>,
    pub total_ms: f64,
}

/// Times one training iteration (forward, loss, backward, Adam) on a random scene.
pub fn train_step(renderer: &mut Renderer, width: u32, height: u32, n: usize, frames: usize, deterministic: bool) -> anyhow::Result<TrainStepResult> {
    let cam = default_camera(width, height);
    let g = random_scene(&RandomSceneConfig::bench(n), &cam);
    train_step_on(renderer, &g, &cam, frames, deterministic)
}

/// Times one training iteration of `g` seen from `cam` (a fitted model: `splat bench-train
/// --ply --camera`), the target image black.
/// The backward sums in fixed point where `deterministic` ([`crate::backward`]).
pub fn train_step_on(
    renderer: &mut Renderer,
    g: &crate::gaussians::Gaussians,
    cam: &crate::camera::Camera,
    frames: usize,
    deterministic: bool,
) -> anyhow::Result<TrainStepResult> {
    let plan = TrainStepPlan::new(renderer, g, cam, deterministic)?;
    let intersections = renderer.render_profiled(&plan.scene, cam, &RenderOptions::default())?.1.intersections;
    let mut times: Vec<Vec<f64>> = vec![Vec::new(); TRAIN_STAGES.len()];
    // Iteration 0 is a warm-up (first binds, first dispatches) and is not counted.
    for it in 0..=frames {
        let t = plan.time_iteration(renderer, cam, it as u32)?;
        if it > 0 {
            for (k, v) in t.iter().enumerate() {
                times[k].push(*v);
            }
        }
    }
    let stage_ms: Vec<(String, f64)> = TRAIN_STAGES.iter().zip(times).map(|(n, v)| (n.to_string(), median(v))).collect();
    let total_ms = stage_ms.iter().map(|s| s.1).sum();
    let sums = if deterministic { "fixed" } else { "float" };
    Ok(TrainStepResult { sums, width: cam.width, height: cam.height, gaussians: g.len(), intersections, stage_ms, total_ms })
}

/// The GPU state of one training iteration as `synth fit` runs it (forward, loss, backward,
/// MCMC regulariser, Adam, MCMC noise), with the fit's default configs.
struct TrainStepPlan {
    scene: crate::render::GpuScene,
    grads: crate::backward::Gradients,
    backward: crate::backward::Backward,
    loss: crate::fit::loss::LossPlan,
    mcmc_kernels: crate::fit::mcmc::McmcKernels,
    noise: crate::fit::mcmc::NoiseBinding,
    noise_scaler: f32,
    reg: crate::fit::mcmc::RegGradBinding,
    adam: crate::fit::adam::GaussianAdam,
    /// `[h][w][3]` the (black) target image.
    target: wgpu::Buffer,
    /// `[5][h][w]` d loss / d the rendered planes.
    v_image: wgpu::Buffer,
}

impl TrainStepPlan {
    fn new(renderer: &Renderer, g: &crate::gaussians::Gaussians, cam: &crate::camera::Camera, deterministic: bool) -> anyhow::Result<Self> {
        use crate::backward::{Backward, Gradients};
        use crate::fit::adam::{AdamConfig, GaussianAdam};
        use crate::fit::loss::{LossConfig, LossPlan};
        use crate::fit::mcmc::{McmcConfig, McmcKernels, NoiseBinding, RegGradBinding};
        let features = crate::gpu::kernels::ShaderFeatures { deterministic, ..crate::gpu::kernels::ShaderFeatures::of(&renderer.ctx) };
        let d = &renderer.ctx.device;
        let pixels = cam.width as u64 * cam.height as u64;
        let scene = renderer.upload(g)?;
        let grads = Gradients::new(d, scene.num_gaussians, scene.sh_degree, features.deterministic);
        let mcmc_kernels = McmcKernels::new(d);
        let mcmc = McmcConfig::default();
        let adam_cfg = AdamConfig::default();
        // The first step's noise, as the fit draws it (the magnitude does not change the time).
        let noise_scaler = mcmc.noise_scaler(adam_cfg.lr.means_at(0, adam_cfg.total_steps, adam_cfg.scene_scale) as f32);
        Ok(TrainStepPlan {
            backward: Backward::new(d, features),
            loss: LossPlan::new(&renderer.ctx, cam.width, cam.height, LossConfig::default())?,
            noise: NoiseBinding::new(d, &mcmc_kernels, &scene),
            reg: RegGradBinding::new(d, &mcmc_kernels, &scene, &grads.opacity_logits, &grads.log_scales, mcmc.opacity_reg, mcmc.scale_reg),
            adam: GaussianAdam::new(&renderer.ctx, scene.num_gaussians, scene.sh_degree, adam_cfg)?,
            target: buffers::storage(d, "target", pixels * 3 * 4),
            v_image: buffers::storage(d, "v_image", pixels * crate::render::OUTPUT_PLANES * 4),
            noise_scaler,
            mcmc_kernels,
            grads,
            scene,
        })
    }

    /// Runs iteration `it`, each stage submitted and waited for alone; ms per [`TRAIN_STAGES`].
    fn time_iteration(&self, renderer: &mut Renderer, cam: &crate::camera::Camera, it: u32) -> anyhow::Result<[f64; TRAIN_STAGES.len()]> {
        use crate::fit::adam::ParamBuffers;
        let d = renderer.ctx.device.clone();
        let q = renderer.ctx.queue.clone();
        let timed = |f: &mut dyn FnMut(&mut wgpu::CommandEncoder)| {
            let mut enc = d.create_command_encoder(&Default::default());
            f(&mut enc);
            let start = Instant::now();
            q.submit([enc.finish()]);
            renderer_wait(&d);
            start.elapsed().as_secs_f64() * 1e3
        };
        let mut t = [0.0f64; TRAIN_STAGES.len()];
        let mut forward = Ok(());
        t[0] = timed(&mut |enc| forward = renderer.encode_forward(enc, &self.scene, cam, &RenderOptions::default()).map(drop));
        forward?;
        let renderer = &*renderer;
        let render_buf = &renderer.frame_buffers().expect("encoded").buf.out_image;
        let bindings = self.loss.bind(&d, render_buf, &self.target, None, &self.v_image);
        t[1] = timed(&mut |enc| {
            let mut pass = enc.begin_compute_pass(&Default::default());
            self.loss.encode(&mut pass, &bindings);
        });
        t[2] = timed(&mut |enc| self.backward.encode(renderer, enc, &self.scene, &self.v_image, &self.grads));
        t[3] = timed(&mut |enc| {
            let mut pass = enc.begin_compute_pass(&Default::default());
            self.reg.encode(&self.mcmc_kernels, &mut pass);
        });
        t[4] = timed(&mut |enc| {
            let mut pass = enc.begin_compute_pass(&Default::default());
            let g = &self.grads;
            let gb = ParamBuffers { means: &g.means, log_scales: &g.log_scales, quats: &g.quats, opacity_logits: &g.opacity_logits, sh_dc: &g.sh_dc, sh_rest: g.sh_rest.each_ref() };
            self.adam.step(&renderer.ctx, &mut pass, &ParamBuffers::of_scene(&self.scene), &gb, it);
        });
        t[5] = timed(&mut |enc| {
            let mut pass = enc.begin_compute_pass(&Default::default());
            self.noise.encode(&q, &self.mcmc_kernels, &mut pass, it, 0, self.noise_scaler);
        });
        Ok(t)
    }
}

fn renderer_wait(d: &wgpu::Device) {
    d.poll(wgpu::PollType::wait_indefinitely()).expect("waiting for the GPU");
}
