//! Adam on the GPU (`splat::fit::adam`) against its CPU twin, the closed form of its first step,
//! the learning-rate schedule's closed form, moment resets and resizing.

use std::sync::{Mutex, OnceLock};

use rand::{Rng, SeedableRng};
use splat::fit::adam::{
    adam_reference, adam_reset_reference, means_lr, AdamConfig, GaussianAdam, LearningRates, ParamBuffers, ParamGroup,
};
use splat::gaussians::{join_rows, split_rows};
use splat::gpu::{buffers, GpuContext};

/// One context per test binary.
fn ctx() -> std::sync::MutexGuard<'static, GpuContext> {
    static C: OnceLock<Mutex<GpuContext>> = OnceLock::new();
    C.get_or_init(|| Mutex::new(GpuContext::new(None).expect("a wgpu adapter (lavapipe)")))
        .lock()
        .unwrap_or_else(|e| e.into_inner())
}

/// Host copies of the six groups (parameters or gradients) in their row layout, and their GPU
/// buffers (the SH rest split by band, as `GpuScene` holds it).
struct Arrays {
    n: usize,
    sh_degree: u32,
    host: Vec<Vec<f32>>,
    bufs: Vec<Vec<wgpu::Buffer>>,
}

impl Arrays {
    fn new(ctx: &GpuContext, n: usize, sh_degree: u32, rng: &mut impl Rng, label: &str) -> Self {
        let host: Vec<Vec<f32>> = ParamGroup::ALL.iter().map(|g| random_values(rng, n * g.stride(sh_degree))).collect();
        let bufs = ParamGroup::ALL
            .iter()
            .zip(&host)
            .map(|(g, h)| split_rows(h, n, &g.part_strides(sh_degree)).iter().map(|p| buffers::storage_init(&ctx.device, label, p)).collect())
            .collect();
        Arrays { n, sh_degree, host, bufs }
    }

    fn buffers(&self) -> ParamBuffers<'_> {
        let b = &self.bufs;
        let rest = &b[5];
        ParamBuffers {
            means: &b[0][0],
            log_scales: &b[1][0],
            quats: &b[2][0],
            opacity_logits: &b[3][0],
            sh_dc: &b[4][0],
            sh_rest: [&rest[0], &rest[1], &rest[2]],
        }
    }

    fn refill(&mut self, ctx: &GpuContext, rng: &mut impl Rng) {
        for ((h, bufs), group) in self.host.iter_mut().zip(&self.bufs).zip(ParamGroup::ALL) {
            *h = random_values(rng, h.len());
            let parts = split_rows(h, self.n, &group.part_strides(self.sh_degree));
            for (b, p) in bufs.iter().zip(parts) {
                if !p.is_empty() {
                    ctx.queue.write_buffer(b, 0, bytemuck::cast_slice(&p));
                }
            }
        }
    }

    /// Group `group`'s buffers read back and joined into its row layout.
    fn read(&self, ctx: &GpuContext, group: usize) -> Vec<f32> {
        let widths = ParamGroup::ALL[group].part_strides(self.sh_degree);
        let parts: Vec<Vec<f32>> = self.bufs[group].iter().zip(&widths).map(|(b, w)| buffers::read_buffer(ctx, b, self.n * w)).collect();
        join_rows(&parts, self.n, &widths)
    }
}

/// Values of mixed sign and magnitude (1e-4 .. 1), with some exact zeros.
fn random_values(rng: &mut impl Rng, len: usize) -> Vec<f32> {
    (0..len)
        .map(|_| {
            if rng.random_bool(0.05) {
                0.0
            } else {
                let mag = 10f32.powf(rng.random_range(-4.0..0.0));
                if rng.random_bool(0.5) {
                    mag
                } else {
                    -mag
                }
            }
        })
        .collect()
}

fn run_step(ctx: &GpuContext, adam: &GaussianAdam, params: &Arrays, grads: &Arrays, step: u32) {
    let mut encoder = ctx.device.create_command_encoder(&Default::default());
    {
        let mut pass = encoder.begin_compute_pass(&Default::default());
        adam.step(ctx, &mut pass, &params.buffers(), &grads.buffers(), step);
    }
    ctx.queue.submit([encoder.finish()]);
}

fn f64s(v: &[f32]) -> Vec<f64> {
    v.iter().map(|&x| x as f64).collect()
}

/// Max |gpu - cpu| / max(1, max |cpu|).
fn max_err(gpu: &[f32], cpu: &[f64]) -> f64 {
    let scale = cpu.iter().fold(1e-30f64, |m, v| m.max(v.abs()));
    gpu.iter().zip(cpu).fold(0.0f64, |m, (g, c)| m.max((*g as f64 - c).abs())) / scale
}

#[test]
fn gpu_steps_match_the_cpu_twin() {
    let ctx = ctx();
    let mut rng = rand_pcg::Pcg64::seed_from_u64(1);
    let (n, deg) = (1_003usize, 2u32);
    let cfg = AdamConfig { scene_scale: 2.5, total_steps: 10, ..Default::default() };
    let adam = GaussianAdam::new(&ctx, n as u32, deg, cfg).unwrap();
    let params = Arrays::new(&ctx, n, deg, &mut rng, "params");
    let mut grads = Arrays::new(&ctx, n, deg, &mut rng, "grads");
    let mut cpu: Vec<[Vec<f64>; 3]> =
        params.host.iter().map(|p| [f64s(p), vec![0.0; p.len()], vec![0.0; p.len()]]).collect();
    for step in 0..6u32 {
        if step > 0 {
            grads.refill(&ctx, &mut rng);
        }
        run_step(&ctx, &adam, &params, &grads, step);
        for (gi, group) in ParamGroup::ALL.iter().enumerate() {
            let lr = cfg.lr.of(*group, step, cfg.total_steps, cfg.scene_scale);
            let [p, m, v] = &mut cpu[gi];
            adam_reference(p, &f64s(&grads.host[gi]), m, v, lr, cfg.beta1, cfg.beta2, cfg.eps, step + 1);
        }
        // zero_grad (default on): the gradients are 0 after the step.
        for gi in 0..6 {
            assert!(grads.read(&ctx, gi).iter().all(|&g| g == 0.0), "{} gradient not zeroed", ParamGroup::ALL[gi].name());
        }
    }
    for (gi, group) in ParamGroup::ALL.iter().enumerate() {
        let (m, v) = adam.read_moments(&ctx, *group);
        let p = params.read(&ctx, gi);
        let [cp, cm, cv] = &cpu[gi];
        let (ep, em, ev) = (max_err(&p, cp), max_err(&m, cm), max_err(&v, cv));
        // Parameter change against the twin, relative to the total update size.
        let moved = p.iter().zip(&params.host[gi]).fold(0.0f64, |a, (x, y)| a.max((*x as f64 - *y as f64).abs()));
        let ed = p.iter().zip(cp).fold(0.0f64, |a, (x, c)| a.max((*x as f64 - c).abs())) / moved;
        println!("{}: params err {ep:.1e} (of the update {ed:.1e}), exp_avg {em:.1e}, exp_avg_sq {ev:.1e}", group.name());
        assert!(ep < 1e-6 && em < 1e-6 && ev < 1e-6, "{}: {ep:.2e} {em:.2e} {ev:.2e}", group.name());
        // f32 rounding of p (~1 ulp of |p| <= 1 per step) against updates of a few lr.
        assert!(ed < 1e-3, "{}: update error {ed:.2e}", group.name());
    }
}

#[test]
fn the_first_step_moves_every_entry_by_its_group_learning_rate() {
    // From zero moments, m̂ = g and v̂ = g², so p moves by lr g / (|g| + eps) = lr sign(g).
    let ctx = ctx();
    let mut rng = rand_pcg::Pcg64::seed_from_u64(2);
    let (n, deg) = (300usize, 3u32);
    let cfg = AdamConfig { scene_scale: 4.0, zero_grad: false, ..Default::default() };
    let adam = GaussianAdam::new(&ctx, n as u32, deg, cfg).unwrap();
    let params = Arrays::new(&ctx, n, deg, &mut rng, "params");
    let grads = Arrays::new(&ctx, n, deg, &mut rng, "grads");
    run_step(&ctx, &adam, &params, &grads, 0);
    let lr = LearningRates::default();
    let expected = [lr.means * 4.0, lr.log_scales, lr.quats, lr.opacity, lr.sh_dc, lr.sh_rest];
    assert_eq!(expected, [1.6e-4 * 4.0, 5e-3, 1e-3, 5e-2, 2.5e-3, 2.5e-3 / 20.0]);
    for (gi, group) in ParamGroup::ALL.iter().enumerate() {
        let p = params.read(&ctx, gi);
        for (i, ((new, old), g)) in p.iter().zip(&params.host[gi]).zip(&grads.host[gi]).enumerate() {
            let want = if *g == 0.0 { 0.0 } else { -expected[gi] * g.signum() as f64 };
            let got = *new as f64 - *old as f64;
            // f32 rounding of p (|p| <= 1) dominates: 1.2e-7 absolute.
            assert!((got - want).abs() < 2e-7 + 1e-5 * want.abs(), "{} [{i}]: moved {got:.4e}, expected {want:.4e}", group.name());
        }
        // zero_grad off: the gradient is left as it was.
        assert_eq!(grads.read(&ctx, gi), grads.host[gi], "{}", group.name());
    }
}

#[test]
fn the_means_learning_rate_decays_geometrically_to_one_percent() {
    let (total, scale) = (30_000u32, 3.7);
    let lr0 = 1.6e-4 * scale;
    assert!((means_lr(0, total, scale) - lr0).abs() < 1e-18);
    assert!((means_lr(total, total, scale) - 0.01 * lr0).abs() < 1e-15 * lr0);
    // gsplat's ExponentialLR: lr(s) = lr0 γ^s with γ = 0.01^(1/total).
    let gamma = 0.01f64.powf(1.0 / total as f64);
    for s in [1u32, 17, 1_000, 15_000, 29_999] {
        let lr = means_lr(s, total, scale);
        assert!((lr - lr0 * gamma.powi(s as i32)).abs() < 1e-12 * lr0, "step {s}");
        assert!((lr / means_lr(s - 1, total, scale) - gamma).abs() < 1e-12, "ratio at {s}");
    }
    // Half-way the rate is 10% (the geometric mean of the end points).
    assert!((means_lr(total / 2, total, scale) - 0.1 * lr0).abs() < 1e-12 * lr0);
    // The other groups are constant.
    let lr = LearningRates::default();
    for g in [ParamGroup::LogScales, ParamGroup::Quats, ParamGroup::OpacityLogits, ParamGroup::ShDc, ParamGroup::ShRest] {
        assert_eq!(lr.of(g, 0, total, scale), lr.of(g, total - 1, total, scale));
    }
    let cfg = AdamConfig::default();
    assert_eq!((cfg.beta1, cfg.beta2, cfg.eps), (0.9, 0.999, 1e-15));
}

#[test]
fn resetting_moments_zeroes_exactly_the_given_gaussians() {
    let ctx = ctx();
    let mut rng = rand_pcg::Pcg64::seed_from_u64(3);
    let (n, deg) = (517usize, 1u32);
    let adam = GaussianAdam::new(&ctx, n as u32, deg, AdamConfig::default()).unwrap();
    let params = Arrays::new(&ctx, n, deg, &mut rng, "params");
    let mut grads = Arrays::new(&ctx, n, deg, &mut rng, "grads");
    run_step(&ctx, &adam, &params, &grads, 0);
    grads.refill(&ctx, &mut rng);
    run_step(&ctx, &adam, &params, &grads, 1);
    let before: Vec<_> = ParamGroup::ALL.iter().map(|g| adam.read_moments(&ctx, *g)).collect();
    let indices = [0u32, 7, 300, 7, n as u32 - 1];
    adam.reset_moments_of(&ctx, &indices);
    for (gi, group) in ParamGroup::ALL.iter().enumerate() {
        let stride = group.stride(deg);
        let (mut m, mut v) = (f64s(&before[gi].0), f64s(&before[gi].1));
        assert!(m.iter().filter(|&&x| x != 0.0).count() > m.len() / 2, "moments are non-zero before the reset");
        adam_reset_reference(&mut m, &mut v, stride, &indices);
        let (gm, gv) = adam.read_moments(&ctx, *group);
        assert_eq!(f64s(&gm), m, "{}", group.name());
        assert_eq!(f64s(&gv), v, "{}", group.name());
        assert!(gm[7 * stride..8 * stride].iter().all(|&x| x == 0.0));
    }
}

#[test]
fn resizing_keeps_existing_moments_and_zeroes_new_ones() {
    let ctx = ctx();
    let mut rng = rand_pcg::Pcg64::seed_from_u64(4);
    let (n, deg) = (260usize, 0u32);
    let mut adam = GaussianAdam::new(&ctx, n as u32, deg, AdamConfig::default()).unwrap();
    let params = Arrays::new(&ctx, n, deg, &mut rng, "params");
    let grads = Arrays::new(&ctx, n, deg, &mut rng, "grads");
    run_step(&ctx, &adam, &params, &grads, 0);
    let before: Vec<_> = ParamGroup::ALL.iter().map(|g| adam.read_moments(&ctx, *g)).collect();
    let resize = |adam: &mut GaussianAdam, new_n: usize| {
        let mut encoder = ctx.device.create_command_encoder(&Default::default());
        adam.resize(&ctx, &mut encoder, new_n as u32).unwrap();
        ctx.queue.submit([encoder.finish()]);
        assert_eq!(adam.num_gaussians() as usize, new_n);
    };
    // Grow: the first n keep their moments, the 300 new ones are zero.
    resize(&mut adam, n + 300);
    for (gi, group) in ParamGroup::ALL.iter().enumerate() {
        let s = group.stride(deg);
        let (m, v) = adam.read_moments(&ctx, *group);
        assert_eq!(m.len(), (n + 300) * s);
        assert_eq!((&m[..n * s], &v[..n * s]), (&before[gi].0[..], &before[gi].1[..]), "{}", group.name());
        assert!(m[n * s..].iter().chain(&v[n * s..]).all(|&x| x == 0.0), "{}", group.name());
    }
    // Shrink: the first n / 2 keep theirs.
    resize(&mut adam, n / 2);
    for (gi, group) in ParamGroup::ALL.iter().enumerate() {
        let s = group.stride(deg);
        let (m, v) = adam.read_moments(&ctx, *group);
        assert_eq!((&m[..], &v[..]), (&before[gi].0[..n / 2 * s], &before[gi].1[..n / 2 * s]), "{}", group.name());
    }
    // The grown-then-shrunk state steps on a scene of its size.
    let mut rng = rand_pcg::Pcg64::seed_from_u64(5);
    let params = Arrays::new(&ctx, n / 2, deg, &mut rng, "params");
    let grads = Arrays::new(&ctx, n / 2, deg, &mut rng, "grads");
    run_step(&ctx, &adam, &params, &grads, 1);
    assert!(params.read(&ctx, 0).iter().all(|v| v.is_finite()));
}
