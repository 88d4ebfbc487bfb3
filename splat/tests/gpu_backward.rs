//! The backward pass against central finite differences of the CPU reference rasterizer
//! (f64): every parameter's gradient and the camera pose gradient, on small random scenes.
//! The scalar loss is `L = sum(W * render)` over the rgb, alpha and depth planes with random
//! weights `W`, so `d L / d render = W` is what the backward pass receives.

use std::sync::{Mutex, OnceLock};

use glam::{DMat3, DMat4, DVec3};
use rand::{Rng, SeedableRng};
use splat::backward::{Backward, Gradients};
use splat::camera::Camera;
use splat::gaussians::Gaussians;
use splat::gpu::kernels::ShaderFeatures;
use splat::gpu::{buffers, GpuContext, Rasterizer};
use splat::random_scene::{default_camera, random_scene, RandomSceneConfig};
use splat::reference;
use splat::render::{RenderOptions, Renderer};

fn renderer() -> std::sync::MutexGuard<'static, Renderer> {
    static R: OnceLock<Mutex<Renderer>> = OnceLock::new();
    R.get_or_init(|| Mutex::new(Renderer::new(GpuContext::new(None).expect("a wgpu adapter (lavapipe)"))))
        .lock()
        .unwrap_or_else(|e| e.into_inner())
}

/// Planar weights: rgb [h][w][3], alpha [h][w], depth [h][w].
fn weights(w: u32, h: u32, seed: u64) -> Vec<f32> {
    let mut rng = rand_pcg::Pcg64::seed_from_u64(seed);
    (0..(w * h * 5) as usize).map(|_| rng.random_range(-1.0..1.0)).collect()
}

fn loss(g: &Gaussians, cam: &Camera, bg: [f32; 3], wts: &[f32]) -> f64 {
    let out = reference::render_f64(g, cam, bg);
    let planes = out.rgb.iter().chain(&out.alpha).chain(&out.depth);
    planes.zip(wts).map(|(v, w)| *v * *w as f64).sum()
}

fn gpu_gradients(g: &Gaussians, cam: &Camera, bg: [f32; 3], wts: &[f32], features: ShaderFeatures) -> splat::backward::HostGradients {
    let mut r = renderer();
    let scene = r.upload(g).unwrap();
    let grads = Gradients::new(&r.ctx.device, g.len() as u32, g.sh_degree, features.deterministic);
    let backward = Backward::new(&r.ctx.device, features);
    let v_image = buffers::storage_init(&r.ctx.device, "v_image", wts);
    let mut encoder = r.ctx.device.create_command_encoder(&Default::default());
    r.encode_forward(&mut encoder, &scene, cam, &RenderOptions { background: bg }).unwrap();
    backward.encode(&r, &mut encoder, &scene, &v_image, &grads);
    r.ctx.queue.submit([encoder.finish()]);
    assert!(!r.check_overflow(&scene).unwrap());
    grads.read(&r.ctx)
}

/// Mutable views of every parameter entry of a scene, by group name.
fn entries(g: &mut Gaussians) -> Vec<(&'static str, Vec<&mut f32>)> {
    vec![
        ("means", g.means.iter_mut().flatten().collect()),
        ("log_scales", g.log_scales.iter_mut().flatten().collect()),
        ("quats", g.quats.iter_mut().flatten().collect()),
        ("opacity_logits", g.opacity_logits.iter_mut().collect()),
        ("sh_dc", g.sh_dc.iter_mut().flatten().collect()),
        ("sh_rest", g.sh_rest.iter_mut().collect()),
    ]
}

fn flat_grads(h: &Gaussians) -> Vec<(&'static str, Vec<f32>)> {
    let mut h = h.clone();
    entries(&mut h).into_iter().map(|(n, v)| (n, v.into_iter().map(|x| *x).collect())).collect()
}

/// Share of entries within tolerance: relative error < 1e-2, or both values negligible
/// (below 1e-4 of the group's largest finite-difference gradient: f32 noise).
fn agreement(gpu: &[f32], fd: &[f64]) -> (f64, Vec<(usize, f32, f64)>) {
    let scale = fd.iter().fold(0.0f64, |m, v| m.max(v.abs())).max(1e-12);
    let mut bad = vec![];
    for (i, (&g, &f)) in gpu.iter().zip(fd).enumerate() {
        let err = (g as f64 - f).abs();
        let ok = err <= 1e-2 * f.abs().max((g as f64).abs()) || err <= 1e-4 * scale;
        if !ok {
            bad.push((i, g, f));
        }
    }
    (1.0 - bad.len() as f64 / gpu.len().max(1) as f64, bad)
}

fn check_all_parameters(g: &Gaussians, cam: &Camera, bg: [f32; 3], seed: u64, features: ShaderFeatures) {
    let wts = weights(cam.width, cam.height, seed);
    let gpu = gpu_gradients(g, cam, bg, &wts, features);
    // Small enough that few entries straddle the discontinuities of the rasterizer (the 1/255
    // alpha cut, tile-footprint edges), large enough for f64 rounding to stay far below 1e-2.
    let step = 1e-5f32;
    let mut failures = vec![];
    for (name, gpu_values) in flat_grads(&gpu.params) {
        let originals = flat_grads(g).into_iter().find(|(n, _)| *n == name).unwrap().1;
        let fd: Vec<f64> = originals
            .iter()
            .enumerate()
            .map(|(i, &orig)| {
                let plus = loss(&current(g, name, i, orig + step), cam, bg, &wts);
                let minus = loss(&current(g, name, i, orig - step), cam, bg, &wts);
                (plus - minus) / (2.0 * step as f64)
            })
            .collect();
        let (share, bad) = agreement(&gpu_values, &fd);
        eprintln!("{name}: {:.2}% of {} entries agree", 100.0 * share, fd.len());
        if share < 0.99 {
            failures.push(format!("{name} ({features:?}): {:.1}% agree; worst: {:?}", 100.0 * share, &bad[..bad.len().min(8)]));
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

/// A copy of `g` with one entry of one group set to `value`.
fn current(g: &Gaussians, group: &str, i: usize, value: f32) -> Gaussians {
    let mut c = g.clone();
    for (name, mut params) in entries(&mut c) {
        if name == group {
            *params[i] = value;
        }
    }
    c
}

fn small_scene(n: usize, deg: u32, seed: u64, cam: &Camera) -> Gaussians {
    let cfg = RandomSceneConfig {
        num_gaussians: n,
        sh_degree: deg,
        seed,
        depth_range: (1.0, 3.0),
        log_scale_range: (-3.5, -2.2),
        behind_share: 0.0,
        offscreen_share: 0.1,
        extreme_share: 0.0,
    };
    let mut g = random_scene(&cfg, cam);
    // Moderate opacities: far from the 0.99 clamp, where the gradient is cut.
    for o in &mut g.opacity_logits {
        *o = o.clamp(-2.0, 1.5);
    }
    g
}

#[test]
fn every_parameter_gradient_matches_finite_differences() {
    let cam = default_camera(40, 34);
    let g = small_scene(100, 3, 1, &cam);
    check_all_parameters(&g, &cam, [0.2, 0.1, 0.3], 2, ShaderFeatures::default());
}

#[test]
fn the_native_float_atomic_variant_gives_the_same_gradients() {
    if !renderer().ctx.float_atomics {
        eprintln!("adapter has no atomic<f32> add: only the compare-exchange variant runs here");
        return;
    }
    let cam = default_camera(40, 34);
    let g = small_scene(100, 1, 3, &cam);
    check_all_parameters(&g, &cam, [0.0; 3], 4, ShaderFeatures { float_atomics: true, subgroups: false, rasterizer: Rasterizer::Workgroup, ..Default::default() });
}

#[test]
fn the_subgroup_reduction_variant_gives_the_same_gradients() {
    let ctx_has = renderer().ctx.subgroups;
    if !ctx_has {
        eprintln!("adapter has no subgroup operations: only the per-pixel atomic variant runs here");
        return;
    }
    let float_atomics = renderer().ctx.float_atomics;
    let cam = default_camera(40, 34);
    let g = small_scene(100, 2, 7, &cam);
    check_all_parameters(&g, &cam, [0.1, 0.1, 0.1], 8, ShaderFeatures { float_atomics, subgroups: true, rasterizer: Rasterizer::Workgroup, ..Default::default() });
}

#[test]
fn the_subgroup_walk_gives_the_same_gradients() {
    let ctx_features = ShaderFeatures::of(&renderer().ctx);
    let info = renderer().ctx.info.clone();
    if !ctx_features.subgroups || info.subgroup_min_size < splat::gpu::SUBGROUP_WALK_BATCH {
        eprintln!("adapter cannot run the per-subgroup walk: only the workgroup rasterizer runs here");
        return;
    }
    let cam = default_camera(40, 34);
    let g = small_scene(100, 2, 9, &cam);
    // Both ways of summing over the subgroup where the adapter can take the broadcast sums.
    let lane_sums: &[bool] = if splat::gpu::lane_sums_fit(&info, ctx_features.subgroups) { &[false, true] } else { &[false] };
    for &lane_sums in lane_sums {
        eprintln!("lane_sums = {lane_sums}");
        check_all_parameters(&g, &cam, [0.1, 0.2, 0.0], 10, ShaderFeatures { rasterizer: Rasterizer::Subgroup, lane_sums, ..ctx_features });
    }
}

/// The deterministic mode's fixed-point sums, on the adapter's own rasterizer (the one fits
/// use), against finite differences like the float variants.
#[test]
fn the_fixed_point_sums_give_the_same_gradients() {
    let features = ShaderFeatures { deterministic: true, ..ShaderFeatures::of(&renderer().ctx) };
    let cam = default_camera(40, 34);
    let g = small_scene(100, 2, 11, &cam);
    check_all_parameters(&g, &cam, [0.1, 0.0, 0.2], 12, features);
}

/// Every rasterizer variant, fixed point against its float-atomic twin (itself checked against
/// finite differences above), on a scene where many pixels and tiles add into each Gaussian:
/// within 1e-4 of each group's largest gradient, and the fixed-point runs repeat to the bit.
#[test]
fn every_variant_sums_in_fixed_point_to_its_float_gradients_and_repeats_to_the_bit() {
    let ctx = ShaderFeatures::of(&renderer().ctx);
    let info = renderer().ctx.info.clone();
    let mut variants = vec![ShaderFeatures { float_atomics: false, subgroups: false, rasterizer: Rasterizer::Workgroup, ..ctx }];
    if ctx.subgroups {
        variants.push(ShaderFeatures { subgroups: true, rasterizer: Rasterizer::Workgroup, ..ctx });
        if info.subgroup_min_size >= splat::gpu::SUBGROUP_WALK_BATCH {
            variants.push(ShaderFeatures { rasterizer: Rasterizer::Subgroup, ..ctx });
        }
    }
    let cam = default_camera(96, 80);
    let mut g = small_scene(600, 1, 13, &cam);
    // Larger footprints: each Gaussian spans several tiles, so tile order matters to a float sum.
    g.log_scales.iter_mut().flatten().for_each(|s| *s += 0.8);
    let wts = weights(cam.width, cam.height, 14);
    for features in variants {
        let float = gpu_gradients(&g, &cam, [0.0; 3], &wts, features);
        let again = flat_grads(&gpu_gradients(&g, &cam, [0.0; 3], &wts, features).params);
        let moved = flat_grads(&float.params).iter().zip(&again).map(|((_, a), (_, b))| a.iter().zip(b).filter(|(x, y)| x.to_bits() != y.to_bits()).count()).sum::<usize>();
        eprintln!("{features:?}: a second float-atomic run differs in {moved} values");
        let fixed: Vec<_> = (0..3).map(|_| gpu_gradients(&g, &cam, [0.0; 3], &wts, ShaderFeatures { deterministic: true, ..features })).collect();
        for (name, f) in flat_grads(&float.params) {
            let scale = f.iter().fold(0.0f32, |m, v| m.max(v.abs()));
            let runs: Vec<Vec<f32>> = fixed.iter().map(|h| flat_grads(&h.params).into_iter().find(|(n, _)| *n == name).unwrap().1).collect();
            let worst = runs[0].iter().zip(&f).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
            assert!(worst <= 1e-4 * scale, "{name} ({features:?}): fixed vs float differ by {worst:e} of {scale:e}");
            for run in &runs[1..] {
                assert!(run.iter().zip(&runs[0]).all(|(a, b)| a.to_bits() == b.to_bits()), "{name} ({features:?}): fixed-point runs differ");
            }
        }
        for run in &fixed[1..] {
            assert_eq!(run.w2c, fixed[0].w2c, "pose gradient ({features:?})");
        }
    }
}

/// `grad_abs_max.wgsl` and `fixed_to_float.wgsl` against their twins in splat::fixed_point:
/// the maximum exactly (NaN included), the conversion within one f32 rounding of the exact
/// quotient (the shader rounds twice), signs and both words exercised.
#[test]
fn the_fixed_point_kernels_match_their_cpu_twins() {
    use splat::fixed_point as fx;
    let r = renderer();
    let mut rng = rand_pcg::Pcg64::seed_from_u64(15);
    // More than one workgroup's run, the largest value near the end.
    let mut values: Vec<f32> = (0..10_000).map(|_| rng.random_range(-1e-3f32..1e-3)).collect();
    values[9_321] = -0.25;
    assert_eq!(splat::backward::abs_max_bits(&r.ctx, &values), fx::abs_max_bits(&values));
    assert_eq!(fx::abs_max_bits(&values), 0.25f32.to_bits());
    values[17] = f32::NAN;
    assert!(f32::from_bits(splat::backward::abs_max_bits(&r.ctx, &values)).is_nan());

    let max_bits = 0.25f32.to_bits();
    let shift = fx::fixed_shift(max_bits);
    let mut xs: Vec<i64> = vec![0, 1, -1, 1 << 31, -(1 << 31), (1 << 32) - 1, 1 << 32, -(1 << 32) - 1, i64::MAX / 2, -(i64::MAX / 2)];
    xs.extend((0..1000).map(|_| {
        let bits = rng.random_range(0..62);
        let m = rng.random_range(0..1i64 << bits);
        if rng.random_bool(0.5) { -m } else { m }
    }));
    let words: Vec<[u32; 2]> = xs.iter().map(|&x| fx::words(x)).collect();
    let got = splat::backward::fixed_to_float(&r.ctx, &words, max_bits);
    for (&x, &v) in xs.iter().zip(&got) {
        let want = fx::fixed_to_f32(x, shift);
        let ulp = want.abs().max(f32::MIN_POSITIVE) * f32::EPSILON;
        assert!((v - want).abs() <= ulp, "{x}: gpu {v:e}, twin {want:e}");
        assert_eq!(v < 0.0, x < 0, "{x}: sign");
    }
    // A non-finite loss gradient makes every value NaN.
    let nan = splat::backward::fixed_to_float(&r.ctx, &words[..4], f32::INFINITY.to_bits());
    assert!(nan.iter().all(|v| v.is_nan()));
}

/// The pose gradient, checked along the 6 directions of a left-multiplied twist on the
/// world-to-camera transform (SH degree 0: the view direction's dependence on the camera
/// centre is not part of the pose gradient).
#[test]
fn the_pose_gradient_matches_finite_differences_of_a_twist() {
    let cam = default_camera(40, 34);
    let g = small_scene(30, 0, 5, &cam);
    let wts = weights(cam.width, cam.height, 6);
    let gpu = gpu_gradients(&g, &cam, [0.0; 3], &wts, ShaderFeatures::default());
    let w2c = cam.w2c();
    let (rot, t) = (DMat3::from_mat4(w2c), w2c.w_axis.truncate());
    let vw = gpu.w2c;
    let step = 1e-5;
    for axis in 0..6 {
        let mut xi = [0.0f64; 6];
        xi[axis] = 1.0;
        let (omega, nu) = (DVec3::new(xi[0], xi[1], xi[2]), DVec3::new(xi[3], xi[4], xi[5]));
        // Analytic: dW = [omega]x W, dt = [omega]x t + nu.
        let d_rot = skew(omega) * rot;
        let d_t = omega.cross(t) + nu;
        let mut analytic = 0.0;
        for (r, row) in vw.iter().enumerate().take(3) {
            for (c, v) in row[..3].iter().enumerate() {
                analytic += *v as f64 * d_rot.col(c)[r];
            }
            analytic += row[3] as f64 * d_t[r];
        }
        let at = |s: f64| {
            let delta = DMat4::from_rotation_translation(glam::DQuat::from_scaled_axis(omega * s), nu * s);
            let c = Camera { c2w: (delta * w2c).inverse(), ..cam };
            loss(&g, &c, [0.0; 3], &wts)
        };
        let fd = (at(step) - at(-step)) / (2.0 * step);
        assert!((analytic - fd).abs() <= 1e-2 * fd.abs().max(1e-3), "twist axis {axis}: analytic {analytic} vs fd {fd}");
    }
}

fn skew(v: DVec3) -> DMat3 {
    DMat3::from_cols(DVec3::new(0.0, v.z, -v.y), DVec3::new(-v.z, 0.0, v.x), DVec3::new(v.y, -v.x, 0.0))
}
