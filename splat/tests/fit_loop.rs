//! The fitting loop end to end on a small synthetic case with a known answer: views rendered
//! by the CPU reference from a ground-truth scene, a start with every colour grey and the
//! means jittered; fitting must bring the held-out view much closer, and the MCMC refine
//! steps and checkpoints must run.

use glam::DVec3;
use rand::{Rng, SeedableRng};
use splat::camera::{look_at, Camera};
use splat::fit::adam::AdamConfig;
use splat::fit::loss::{psnr, LossConfig};
use splat::fit::mcmc::McmcConfig;
use splat::fit::run::{check_capacity, fit, scene_scale, FitConfig, FitEvent, TrainView};
use splat::gaussians::rgb_to_sh_dc;
use splat::gpu::GpuContext;
use splat::random_scene::{random_scene, RandomSceneConfig};
use splat::reference;
use splat::render::{RenderOptions, Renderer};

fn camera_at(angle: f64) -> Camera {
    let eye = DVec3::new(2.5 * angle.sin(), -0.3, 2.5 * -angle.cos() + 2.5);
    Camera {
        c2w: look_at(eye, DVec3::new(0.0, 0.0, 2.5), DVec3::new(0.0, -1.0, 0.0)),
        fx: 60.0,
        fy: 60.0,
        cx: 32.0,
        cy: 24.0,
        width: 64,
        height: 48,
    }
}

fn view(g: &splat::gaussians::Gaussians, cam: Camera, name: String) -> TrainView {
    let out = reference::render(g, &cam, [0.0; 3]);
    TrainView { name, camera: cam, rgb: out.rgb, depth: Some(out.depth) }
}

/// `n` degree-1 Gaussians 2-3 m in front of `cam`, all in view, none extreme.
fn visible_scene(n: usize, seed: u64, cam: &Camera) -> splat::gaussians::Gaussians {
    let cfg = RandomSceneConfig {
        num_gaussians: n,
        sh_degree: 1,
        seed,
        depth_range: (2.0, 3.0),
        log_scale_range: (-3.0, -2.2),
        behind_share: 0.0,
        offscreen_share: 0.0,
        extreme_share: 0.0,
    };
    random_scene(&cfg, cam)
}

#[test]
fn fitting_recovers_a_known_scene_and_runs_refine_and_checkpoints() {
    let centre = camera_at(0.0);
    let truth = visible_scene(300, 21, &centre);
    let views: Vec<TrainView> = (0..12).map(|k| view(&truth, camera_at(-0.5 + k as f64 / 11.0), format!("train-{k}"))).collect();
    let held_out = view(&truth, camera_at(0.23), "test".into());

    // Start: grey, jittered by ~1 cm, SH rest zero.
    let mut init = truth.clone();
    let mut rng = rand_pcg::Pcg64::seed_from_u64(5);
    for (m, c) in init.means.iter_mut().zip(init.sh_dc.iter_mut()) {
        for v in m.iter_mut() {
            *v += rng.random_range(-0.01..0.01);
        }
        *c = [rgb_to_sh_dc(0.5); 3];
    }
    init.sh_rest.iter_mut().for_each(|v| *v = 0.0);

    let iters = 300;
    let cams: Vec<Camera> = views.iter().map(|v| v.camera).collect();
    let fit_cfg = FitConfig {
        iters,
        mcmc: McmcConfig { cap_max: 400, ..Default::default() },
        loss: LossConfig::with_depth(),
        adam: AdamConfig { scene_scale: scene_scale(&cams), total_steps: iters, ..Default::default() },
        background: [0.0; 3],
        log_every: 10,
        checkpoint_every: 100,
        seed: 1,
        deterministic: true,
    };
    let mut renderer = Renderer::new(GpuContext::new(None).expect("a wgpu adapter (lavapipe)"));
    let scene0 = renderer.upload(&init).unwrap();
    let before = renderer.render(&scene0, &held_out.camera, &RenderOptions::default()).unwrap();
    let (mut checkpoints, mut max_n, mut logged_psnr) = (0, 0, Vec::new());
    let outcome = fit(&mut renderer, init.clone(), &views, &fit_cfg, None, |e| {
        match e {
            FitEvent::Checkpoint(c) => {
                checkpoints += 1;
                assert_eq!(c.moments.len(), 6);
            }
            FitEvent::Log { gaussians, loss, psnr, .. } => {
                assert!(loss.is_finite() && psnr.is_finite());
                max_n = max_n.max(gaussians);
                logged_psnr.push(psnr);
            }
            FitEvent::Step { .. } => {}
        }
        Ok(())
    })
    .unwrap();
    // The progress log's PSNR (the step's own view) rises with training too.
    let (first, last) = (logged_psnr[0], *logged_psnr.last().unwrap());
    assert!(last > first + 3.0, "logged training PSNR {first:.2} -> {last:.2} dB");
    let scene = renderer.upload(&outcome.gaussians).unwrap();
    let after = renderer.render(&scene, &held_out.camera, &RenderOptions::default()).unwrap();
    let (p0, p1) = (psnr(&before.rgb, &held_out.rgb), psnr(&after.rgb, &held_out.rgb));
    eprintln!("held-out PSNR {p0:.2} -> {p1:.2} dB, {} Gaussians, {:.1} s", outcome.gaussians.len(), outcome.seconds);
    assert!(p1 > p0 + 6.0, "held-out PSNR {p0:.2} -> {p1:.2} dB");
    // Steps 100 and 200, and the last (300).
    assert_eq!(checkpoints, 3);
    // MCMC growth ran (300 -> up to the 400 cap) and the curve went down.
    assert!(outcome.gaussians.len() > 300 && outcome.gaussians.len() <= 400, "{}", outcome.gaussians.len());
    let (first, last) = (outcome.curve.first().unwrap().1, outcome.curve.last().unwrap().1);
    assert!(last < 0.5 * first, "loss {first} -> {last}");
    assert!(outcome.gaussians.validate().is_ok());
}

#[test]
fn a_cap_beyond_the_adapter_stops_the_fit_before_its_first_step() {
    let mut renderer = Renderer::new(GpuContext::new(None).expect("a wgpu adapter (lavapipe)"));
    let limit = renderer.ctx.device.limits().max_storage_buffer_binding_size;
    // The largest per-Gaussian bindings: SH band 3 (7 coefficients x rgb x f32) at degree 3,
    // the projected-space gradients (10 x f32) at degree 0, and their fixed-point sums (10 x
    // two u32 words) at degree 0 in the deterministic mode.
    for (degree, deterministic, bytes, name) in [
        (3u32, true, 7 * 3 * 4u64, "SH band-3"),
        (0, false, 10 * 4, "projected-space gradients"),
        (0, true, 10 * 8, "fixed-point gradient sums"),
    ] {
        let fits = (limit / bytes) as usize;
        check_capacity(&renderer.ctx, fits, degree, deterministic).unwrap_or_else(|e| panic!("degree {degree}, {fits}: {e}"));
        let err = check_capacity(&renderer.ctx, fits + 1, degree, deterministic).unwrap_err().to_string();
        assert!(err.contains(name) && err.contains(&format!("at most {fits} fit")), "degree {degree}: {err}");
    }
    // fit() checks its cap before it steps.
    let cam = camera_at(0.0);
    let g = random_scene(&RandomSceneConfig { num_gaussians: 10, sh_degree: 3, ..Default::default() }, &cam);
    let views = vec![view(&g, cam, "v".into())];
    let cap_max = (limit / (7 * 3 * 4)) as usize + 1;
    let cfg = FitConfig {
        iters: 10,
        mcmc: McmcConfig { cap_max, ..Default::default() },
        loss: LossConfig::default(),
        adam: AdamConfig::default(),
        background: [0.0; 3],
        log_every: 1,
        checkpoint_every: 0,
        seed: 0,
        deterministic: true,
    };
    let mut events = 0;
    let err = fit(&mut renderer, g, &views, &cfg, None, |_| {
        events += 1;
        Ok(())
    })
    .err()
    .expect("a cap beyond the adapter fails");
    assert!(err.to_string().contains("SH band-3") && err.to_string().contains("cap"), "{err}");
    assert_eq!(events, 0, "no step ran");
}

/// Largest absolute difference between two models' parameters (same count).
fn max_param_diff(a: &splat::gaussians::Gaussians, b: &splat::gaussians::Gaussians) -> f32 {
    assert_eq!(a.len(), b.len());
    let flat = |g: &splat::gaussians::Gaussians| -> Vec<f32> {
        let mut v: Vec<f32> = g.means.iter().chain(&g.log_scales).chain(&g.sh_dc).flatten().copied().collect();
        v.extend(g.quats.iter().flatten());
        v.extend(&g.opacity_logits);
        v.extend(&g.sh_rest);
        v
    };
    flat(a).iter().zip(flat(b)).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max)
}

/// Six training views along a line of a known scene of `n` Gaussians, and a start from its
/// geometry in flat grey; with the views' cameras.
fn six_views_and_a_grey_start(n: usize, seed: u64) -> (Vec<TrainView>, splat::gaussians::Gaussians, Vec<Camera>) {
    let truth = visible_scene(n, seed, &camera_at(0.0));
    let views: Vec<TrainView> = (0..6).map(|k| view(&truth, camera_at(-0.4 + k as f64 / 7.5), format!("train-{k}"))).collect();
    let mut init = truth;
    init.sh_dc.iter_mut().for_each(|c| *c = [rgb_to_sh_dc(0.5); 3]);
    let cams = views.iter().map(|v| v.camera).collect();
    (views, init, cams)
}

#[test]
fn a_fit_resumed_from_its_checkpoint_takes_the_uninterrupted_fits_next_step() {
    let (views, init, cams) = six_views_and_a_grey_start(200, 4);
    // Checkpoint after 40 steps, then one more: the resumed fit runs that one step.
    let k = 40;
    let fit_cfg = FitConfig {
        iters: k + 1,
        mcmc: McmcConfig::default(),
        loss: LossConfig::with_depth(),
        adam: AdamConfig { scene_scale: scene_scale(&cams), total_steps: 100, ..Default::default() },
        background: [0.0; 3],
        log_every: 0,
        checkpoint_every: k,
        seed: 2,
        deterministic: true,
    };
    let mut renderer = Renderer::new(GpuContext::new(None).expect("a wgpu adapter (lavapipe)"));
    let mut saved = Vec::new();
    let whole = fit(&mut renderer, init.clone(), &views, &fit_cfg, None, |e| {
        if let FitEvent::Checkpoint(c) = e {
            saved.push(c.clone());
        }
        Ok(())
    })
    .unwrap();
    // Step 40, and the last step (a rerun of the finished fit resumes with nothing to run).
    assert_eq!(saved.iter().map(|c| c.step).collect::<Vec<_>>(), [k, k + 1]);
    let finished = fit(&mut renderer, init.clone(), &views, &fit_cfg, Some(saved[1].clone()), |_| Ok(())).unwrap();
    assert_eq!(finished.steps_run, 0);
    assert!(max_param_diff(&whole.gaussians, &finished.gaussians) == 0.0, "the last checkpoint holds the fitted model");
    let saved = saved.swap_remove(0);
    let resumed = fit(&mut renderer, init.clone(), &views, &fit_cfg, Some(saved.clone()), |_| Ok(())).unwrap();
    assert_eq!(resumed.steps_run, 1);
    // The same step without the saved Adam moments: what a resume that lost them would do.
    let zeroed = splat::fit::run::Checkpoint {
        moments: saved.moments.iter().map(|(m1, m2)| (vec![0.0; m1.len()], vec![0.0; m2.len()])).collect(),
        ..saved.clone()
    };
    let no_moments = fit(&mut renderer, init, &views, &fit_cfg, Some(zeroed), |_| Ok(())).unwrap();
    let (same, lost) = (max_param_diff(&whole.gaussians, &resumed.gaussians), max_param_diff(&whole.gaussians, &no_moments.gaussians));
    let moved = max_param_diff(&saved.gaussians, &whole.gaussians);
    eprintln!("step 41 moved the model by {moved:e}; resumed vs whole {same:e}; without moments {lost:e}");
    // The deterministic backward: the resumed step is the uninterrupted one, to the bit.
    assert!(same == 0.0, "resumed vs uninterrupted: {same:e}");
    assert!(lost > 1e-7, "the oracle must tell lost moments apart: {lost:e}");
}

/// The same fit twice: with fixed-point sums every bit agrees, MCMC relocation and growth
/// included (they sample from the opacities, so a last-bit difference would change which
/// Gaussians move); float atomics are printed beside it (they may or may not differ here:
/// that depends on how lavapipe's threads interleave).
#[test]
fn a_deterministic_fit_repeats_to_the_bit() {
    let (views, mut init, cams) = six_views_and_a_grey_start(300, 6);
    init.opacity_logits.iter_mut().for_each(|o| *o -= 1.0);
    // gsplat's schedule scaled by 60 / 30k: refine steps 30 and 40 (after 20, every 10,
    // before 50), so relocation and growth run.
    let iters = 60;
    let cfg = |deterministic| FitConfig {
        iters,
        mcmc: McmcConfig { cap_max: 360, refine_start: 10_000, refine_every: 5_000, ..Default::default() },
        loss: LossConfig::with_depth(),
        adam: AdamConfig { scene_scale: scene_scale(&cams), total_steps: iters, ..Default::default() },
        background: [0.0; 3],
        log_every: 0,
        checkpoint_every: 0,
        seed: 3,
        deterministic,
    };
    let mut renderer = Renderer::new(GpuContext::new(None).expect("a wgpu adapter (lavapipe)"));
    let mut run = |deterministic| fit(&mut renderer, init.clone(), &views, &cfg(deterministic), None, |_| Ok(())).unwrap().gaussians;
    let (a, b) = (run(true), run(true));
    assert!(a.len() > init.len(), "growth ran: {} -> {}", init.len(), a.len());
    assert_eq!(a.len(), b.len());
    assert!(max_param_diff(&a, &b) == 0.0, "two deterministic fits differ by {:e}", max_param_diff(&a, &b));
    let (c, d) = (run(false), run(false));
    let float_diff = if c.len() == d.len() { format!("{:e}", max_param_diff(&c, &d)) } else { format!("{} vs {} Gaussians", c.len(), d.len()) };
    eprintln!("float atomics: two fits differ by {float_diff}; fixed point vs float: {} vs {} Gaussians", a.len(), c.len());
}
