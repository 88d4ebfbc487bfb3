//! The photometric loss on the GPU (`splat::fit::loss`) against its oracles: the f64 CPU twin
//! (a direct 2-D window, not separable), central finite differences of the CPU loss, and
//! closed cases (identical images, invalid depth pixels, PSNR of a constant offset).

use std::sync::{Mutex, OnceLock};

use rand::{Rng, SeedableRng};
use splat::fit::loss::{self, loss_gpu, loss_reference, LossConfig, LossPlan, LossTerms, IMAGE_PLANES};
use splat::gpu::GpuContext;

/// One context and one plan (pipelines compiled once) per test binary.
struct Fixture {
    ctx: GpuContext,
    plan: LossPlan,
}

fn fixture() -> std::sync::MutexGuard<'static, Fixture> {
    static F: OnceLock<Mutex<Fixture>> = OnceLock::new();
    F.get_or_init(|| {
        let ctx = GpuContext::new(None).expect("a wgpu adapter (lavapipe)");
        let plan = LossPlan::new(&ctx, 8, 8, LossConfig::default()).unwrap();
        Mutex::new(Fixture { ctx, plan })
    })
    .lock()
    .unwrap_or_else(|e| e.into_inner())
}

/// A random rendered image `[5][h][w]` (rgb in [0,1], alpha, depth in [0.5, 4]), a target
/// rgb `[h][w][3]` correlated with it (so that SSIM is neither 0 nor 1) and a target depth
/// `[h][w]` with about `invalid` of its pixels 0.
fn random_case(seed: u64, w: usize, h: usize, invalid: f64) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
    let mut rng = rand_pcg::Pcg64::seed_from_u64(seed);
    let n = w * h;
    let mut render = vec![0.0f32; IMAGE_PLANES * n];
    let mut target = vec![0.0f32; 3 * n];
    for p in 0..n {
        // A smooth pattern plus noise: windows have structure, not only noise.
        let (u, v) = ((p % w) as f32 / w as f32, (p / w) as f32 / h as f32);
        for c in 0..3 {
            let base = 0.5 + 0.3 * ((6.0 * u + 2.0 * c as f32).sin() * (4.0 * v).cos());
            target[3 * p + c] = (base + rng.random_range(-0.1..0.1f32)).clamp(0.0, 1.0);
            render[3 * p + c] = (base + rng.random_range(-0.2..0.2f32)).clamp(0.0, 1.0);
        }
        render[3 * n + p] = rng.random_range(0.0..1.0);
        render[4 * n + p] = rng.random_range(0.5..4.0);
    }
    let depth = (0..n)
        .map(|p| if rng.random_bool(invalid) { 0.0 } else { render[4 * n + p] + rng.random_range(-0.3..0.3f32) })
        .collect();
    (render, target, depth)
}

fn f64s(v: &[f32]) -> Vec<f64> {
    v.iter().map(|&x| x as f64).collect()
}

fn rel(a: f64, b: f64) -> f64 {
    (a - b).abs() / b.abs().max(1e-12)
}

/// Max |gpu - cpu| over a plane, relative to the plane's max |cpu|.
fn plane_error(gpu: &[f32], cpu: &[f64]) -> f64 {
    let scale = cpu.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    let err = gpu.iter().zip(cpu).fold(0.0f64, |m, (g, c)| m.max((*g as f64 - c).abs()));
    if scale == 0.0 {
        err
    } else {
        err / scale
    }
}

fn compare(f: &mut Fixture, w: usize, h: usize, seed: u64, depth: bool, cfg: LossConfig) {
    let Fixture { ctx, plan } = f;
    plan.resize(ctx, w as u32, h as u32).unwrap();
    plan.set_config(cfg);
    let (render, target, target_depth) = random_case(seed, w, h, 0.25);
    let td = depth.then_some(&target_depth[..]);
    let (gt, gg) = loss_gpu(ctx, plan, &render, &target, td);
    let td64 = depth.then(|| f64s(&target_depth));
    let (ct, cg) = loss_reference(&f64s(&render), &f64s(&target), td64.as_deref(), w as u32, h as u32, &cfg);
    let n = w * h;
    let what = format!("{w}x{h} depth {depth}");
    let e_total = rel(gt.total, ct.total);
    let e_l1 = rel(gt.l1, ct.l1);
    let e_ssim = rel(gt.ssim, ct.ssim);
    let e_rgb = plane_error(&gg[..3 * n], &cg[..3 * n]);
    let e_depth = plane_error(&gg[4 * n..], &cg[4 * n..]);
    println!(
        "{what}: loss {:.6} (cpu {:.6}) rel {e_total:.1e}; L1 rel {e_l1:.1e}; SSIM {:.6} rel {e_ssim:.1e}; depth rel {:.1e}; \
         grad rgb max err / max {e_rgb:.1e}, depth {e_depth:.1e}",
        gt.total,
        ct.total,
        gt.ssim,
        rel(gt.depth_l1, ct.depth_l1.max(1e-30))
    );
    assert!(e_total < 1e-4 && e_l1 < 1e-4 && e_ssim < 1e-4, "{what}: terms {gt:?} vs {ct:?}");
    assert_eq!(gt.depth_pixels, ct.depth_pixels, "{what}");
    if depth {
        assert!(rel(gt.depth_l1, ct.depth_l1) < 1e-4, "{what}: depth {} vs {}", gt.depth_l1, ct.depth_l1);
        assert!(ct.depth_pixels > 0 && (ct.depth_pixels as usize) < n);
    } else {
        assert_eq!(gt.depth_l1, 0.0);
    }
    assert!(e_rgb < 1e-3, "{what}: rgb gradient error {e_rgb:.2e} of its max");
    assert!(e_depth < 1e-3, "{what}: depth gradient error {e_depth:.2e} of its max");
    assert!(gg[3 * n..4 * n].iter().all(|&v| v == 0.0), "{what}: alpha gradient must be 0");
    assert!(gg.iter().all(|v| v.is_finite()));
}

#[test]
fn gpu_loss_and_gradient_match_the_cpu_twin() {
    let mut f = fixture();
    compare(&mut f, 37, 29, 1, true, LossConfig::with_depth());
    compare(&mut f, 64, 48, 2, true, LossConfig { ssim_lambda: 0.2, lambda_depth: 0.05 });
    compare(&mut f, 64, 48, 3, false, LossConfig::default());
    // More than WG_SIZE workgroups in the vertical passes (600 * ceil(458 / LOSS_RUN) / WG_SIZE
    // = 270): the reduction loops over its partial sums.
    let (w, h) = (600usize, 458usize);
    let groups = (w * h.div_ceil(splat::constants::LOSS_RUN as usize)).div_ceil(splat::constants::WG_SIZE as usize);
    assert!(groups > splat::constants::WG_SIZE as usize, "{groups} workgroups");
    compare(&mut f, w, h, 4, true, LossConfig::with_depth());
}

#[test]
fn the_cpu_gradient_matches_central_finite_differences() {
    let (w, h) = (13usize, 11usize);
    let n = w * h;
    let (render, target, depth) = random_case(5, w, h, 0.3);
    let (render, target, depth) = (f64s(&render), f64s(&target), f64s(&depth));
    let cfg = LossConfig::with_depth();
    let (_, grad) = loss_reference(&render, &target, Some(&depth), w as u32, h as u32, &cfg);
    let loss_at = |r: &[f64]| loss_reference(r, &target, Some(&depth), w as u32, h as u32, &cfg).0.total;
    let eps = 1e-6;
    let gmax = grad.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    let (mut checked, mut bad, mut worst) = (0usize, 0usize, 0.0f64);
    let mut r = render.clone();
    // Every rgb and depth entry (alpha has no effect on the loss: its gradient is 0).
    for i in (0..3 * n).chain(4 * n..5 * n) {
        let v = r[i];
        r[i] = v + eps;
        let up = loss_at(&r);
        r[i] = v - eps;
        let down = loss_at(&r);
        r[i] = v;
        let fd = (up - down) / (2.0 * eps);
        let e = (fd - grad[i]).abs() / fd.abs().max(grad[i].abs()).max(1e-4 * gmax);
        worst = worst.max(e);
        checked += 1;
        if e >= 1e-2 {
            bad += 1;
        }
    }
    println!("finite differences: {checked} entries, {bad} with rel. error >= 1e-2, worst {worst:.1e}");
    assert!(bad as f64 <= 0.01 * checked as f64, "{bad} of {checked} entries off (worst {worst:.2e})");
    assert!(grad[3 * n..4 * n].iter().all(|&v| v == 0.0));
}

#[test]
fn identical_images_have_ssim_one_l1_zero_and_zero_gradient() {
    let mut f = fixture();
    let Fixture { ctx, plan } = &mut *f;
    let (w, h) = (37usize, 29usize);
    let n = w * h;
    plan.resize(ctx, w as u32, h as u32).unwrap();
    plan.set_config(LossConfig::with_depth());
    let (render, _, _) = random_case(6, w, h, 0.0);
    let target: Vec<f32> = render[..3 * n].to_vec();
    let depth: Vec<f32> = render[4 * n..].to_vec();
    let (gt, gg) = loss_gpu(ctx, plan, &render, &target, Some(&depth));
    let gmax = gg.iter().fold(0.0f32, |m, v| m.max(v.abs()));
    println!("identical images (GPU): SSIM {:.8}, L1 {}, depth {}, total {:.2e}, max |grad| {gmax:.1e}", gt.ssim, gt.l1, gt.depth_l1, gt.total);
    assert!((gt.ssim - 1.0).abs() < 1e-5, "SSIM {}", gt.ssim);
    assert_eq!(gt.l1, 0.0);
    assert_eq!(gt.depth_l1, 0.0);
    assert!(gt.total.abs() < 1e-5);
    // A typical gradient entry of a random pair is ~1/(3hw) = 3e-4 here.
    assert!(gmax < 1e-7, "max |grad| {gmax}");

    let (ct, cg) = loss_reference(&f64s(&render), &f64s(&target), Some(&f64s(&depth)), w as u32, h as u32, &LossConfig::with_depth());
    let cmax = cg.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    assert!((ct.ssim - 1.0).abs() < 1e-12 && ct.l1 == 0.0 && ct.total.abs() < 1e-12, "{ct:?}");
    assert!(cmax < 1e-12, "CPU max |grad| {cmax}");
    // And the CPU metrics agree.
    assert!((loss::ssim(&render[..3 * n], &target, w as u32, h as u32) - 1.0).abs() < 1e-12);
    assert_eq!(loss::psnr(&render[..3 * n], &target), f64::INFINITY);
    let mut other = target.clone();
    other[0] += 0.5;
    assert!(loss::ssim(&other, &target, w as u32, h as u32) < 1.0);
}

#[test]
fn the_depth_term_ignores_pixels_without_target_depth() {
    let mut f = fixture();
    let Fixture { ctx, plan } = &mut *f;
    let (w, h) = (40usize, 30usize);
    let n = w * h;
    plan.resize(ctx, w as u32, h as u32).unwrap();
    let cfg = LossConfig::with_depth();
    plan.set_config(cfg);
    let (mut render, target, depth) = random_case(7, w, h, 0.4);
    let valid: Vec<usize> = (0..n).filter(|&p| depth[p] > 0.0).collect();
    let expected = valid.iter().map(|&p| (render[4 * n + p] as f64 - depth[p] as f64).abs()).sum::<f64>() / valid.len() as f64;
    let (a, ga) = loss_gpu(ctx, plan, &render, &target, Some(&depth));
    assert_eq!(a.depth_pixels as usize, valid.len());
    assert!(rel(a.depth_l1, expected) < 1e-5, "depth L1 {} vs {expected}", a.depth_l1);
    for p in 0..n {
        let g = ga[4 * n + p] as f64;
        if depth[p] > 0.0 {
            let want = cfg.lambda_depth as f64 / valid.len() as f64;
            assert!((g.abs() - want).abs() < 1e-6 * want, "pixel {p}: {g} vs ±{want}");
        } else {
            assert_eq!(g, 0.0, "pixel {p} has no target depth");
        }
    }
    // Moving the rendered depth where there is no target depth changes nothing.
    for p in 0..n {
        if depth[p] == 0.0 {
            render[4 * n + p] += 10.0;
        }
    }
    let (b, gb) = loss_gpu(ctx, plan, &render, &target, Some(&depth));
    assert_eq!(a, b);
    assert_eq!(ga, gb);
    // Without a target depth buffer the term is 0 whatever lambda_depth.
    let (c, gc) = loss_gpu(ctx, plan, &render, &target, None);
    assert_eq!((c.depth_l1, c.depth_pixels), (0.0, 0));
    assert!(gc[4 * n..].iter().all(|&v| v == 0.0));
    assert!((c.total - a.photometric(&cfg)).abs() < 1e-6);
}

#[test]
fn a_reused_plan_and_bindings_give_the_same_result_each_step() {
    let mut f = fixture();
    let Fixture { ctx, plan } = &mut *f;
    let (w, h) = (33usize, 17usize);
    let n = w * h;
    plan.resize(ctx, w as u32, h as u32).unwrap();
    plan.set_config(LossConfig::default());
    let (render, target, _) = random_case(8, w, h, 0.0);
    let d = &ctx.device;
    let rb = splat::gpu::buffers::storage_init(d, "render", &render);
    let tb = splat::gpu::buffers::storage_init(d, "target", &target);
    let gb = splat::gpu::buffers::storage(d, "grad", (IMAGE_PLANES * n * 4) as u64);
    let bindings = plan.bind(d, &rb, &tb, None, &gb);
    let mut terms: Vec<LossTerms> = vec![];
    let mut grads: Vec<Vec<f32>> = vec![];
    for i in 0..4 {
        let mut encoder = d.create_command_encoder(&Default::default());
        {
            let mut pass = encoder.begin_compute_pass(&Default::default());
            if i < 3 {
                plan.encode(&mut pass, &bindings);
            } else {
                plan.encode_with(d, &mut pass, &rb, &tb, None, &gb);
            }
        }
        ctx.queue.submit([encoder.finish()]);
        terms.push(plan.read_terms(ctx));
        grads.push(splat::gpu::buffers::read_buffer(ctx, &gb, IMAGE_PLANES * n));
    }
    assert!(terms.windows(2).all(|t| t[0] == t[1]));
    assert!(grads.windows(2).all(|g| g[0] == g[1]));
    assert!(terms[0].total > 0.0);
}

#[test]
fn cpu_metrics_have_their_closed_forms() {
    let (w, h) = (20u32, 10u32);
    let a: Vec<f32> = (0..3 * w * h).map(|i| 0.2 + 0.5 * ((i % 7) as f32 / 7.0)).collect();
    // A constant offset of 0.1: MSE 0.01, PSNR 20 dB.
    let b: Vec<f32> = a.iter().map(|v| v + 0.1).collect();
    assert!((loss::psnr(&a, &b) - 20.0).abs() < 1e-4, "{}", loss::psnr(&a, &b));
    // The report SSIM is the loss's SSIM term.
    let (terms, _) = loss_reference(
        &[f64s(&a), vec![0.0; 2 * (w * h) as usize]].concat(),
        &f64s(&b),
        None,
        w,
        h,
        &LossConfig::default(),
    );
    assert!((loss::ssim(&a, &b, w, h) - terms.ssim).abs() < 1e-12);
    assert!(terms.ssim < 1.0 && terms.ssim > 0.5);
    // The window is normalised, symmetric and peaks at the centre.
    let g = loss::ssim_window();
    assert!((g.iter().sum::<f64>() - 1.0).abs() < 1e-15);
    assert!((0..loss::SSIM_WINDOW).all(|k| g[k] == g[loss::SSIM_WINDOW - 1 - k]));
    assert!(g[loss::SSIM_RADIUS] > g[loss::SSIM_RADIUS - 1]);
}

#[test]
fn shader_constants_and_uniform_declarations_agree() {
    use splat::gpu::kernels::kernel_constant;
    let get = |spec, name| kernel_constant(spec, name).unwrap_or_else(|| panic!("{name} missing"));
    assert_eq!(get(&loss::LOSS_SSIM, "SSIM_C1") as f32, loss::SSIM_C1 as f32);
    assert_eq!(get(&loss::LOSS_SSIM, "SSIM_C2") as f32, loss::SSIM_C2 as f32);
    for spec in [&loss::LOSS_BLUR_H, &loss::LOSS_SSIM, &loss::LOSS_GRAD_BLUR_H, &loss::LOSS_GRAD] {
        assert_eq!(get(spec, "SSIM_RADIUS") as usize, loss::SSIM_RADIUS, "{}", spec.file);
    }
    // `LossParams` is declared once, in common.wgsl, and no loss kernel declares its own.
    assert!(splat::gpu::kernels::COMMON.contains("struct LossParams"));
    for spec in loss::SPECS {
        assert!(!spec.source.contains("struct LossParams"), "{} declares its own LossParams", spec.file);
    }
}
