//! The wgpu rasterizer against its oracles: the CPU reference rasterizer on random scenes,
//! closed-form cases, and CPU sorts/scans. Runs on whatever adapter wgpu finds (lavapipe in CI).

use std::sync::{Mutex, OnceLock};

use glam::DVec3;
use rand::{Rng, SeedableRng};
use splat::camera::{look_at, Camera};
use splat::gaussians::{logit, rgb_to_sh_dc, Gaussians};
use splat::gpu::GpuContext;
use splat::output::RenderOutput;
use splat::random_scene::{default_camera, random_scene, RandomSceneConfig};
use splat::reference;
use splat::render::{scan, sort, RenderOptions, Renderer};

/// One renderer per test binary: pipelines are compiled once.
fn renderer() -> std::sync::MutexGuard<'static, Renderer> {
    static R: OnceLock<Mutex<Renderer>> = OnceLock::new();
    R.get_or_init(|| Mutex::new(Renderer::new(GpuContext::new(None).expect("a wgpu adapter (lavapipe)"))))
        .lock()
        .unwrap_or_else(|e| e.into_inner())
}

struct Diff {
    mean: f64,
    max: f64,
}

fn diff(a: &[f32], b: &[f32], channels: usize, channel: usize) -> Diff {
    let (mut sum, mut max, mut n) = (0.0f64, 0.0f64, 0usize);
    for (x, y) in a.iter().zip(b).skip(channel).step_by(channels) {
        let d = (*x as f64 - *y as f64).abs();
        sum += d;
        max = max.max(d);
        n += 1;
    }
    Diff { mean: sum / n.max(1) as f64, max }
}

/// Mean < 1e-4 and max < 1e-3 per channel of RGB, alpha and depth (the bar).
fn assert_close(gpu: &RenderOutput, cpu: &RenderOutput, what: &str) {
    assert_eq!((gpu.width, gpu.height), (cpu.width, cpu.height));
    let mut planes = vec![];
    for c in 0..3 {
        planes.push((format!("rgb[{c}]"), diff(&gpu.rgb, &cpu.rgb, 3, c)));
    }
    planes.push(("alpha".into(), diff(&gpu.alpha, &cpu.alpha, 1, 0)));
    planes.push(("depth".into(), diff(&gpu.depth, &cpu.depth, 1, 0)));
    for (name, d) in &planes {
        assert!(d.mean < 1e-4 && d.max < 1e-3, "{what}: {name} mean {:.2e} max {:.2e}", d.mean, d.max);
    }
}

fn render_gpu(g: &Gaussians, cam: &Camera, bg: [f32; 3]) -> RenderOutput {
    let mut r = renderer();
    let scene = r.upload(g).unwrap();
    r.render(&scene, cam, &RenderOptions { background: bg }).unwrap()
}

#[test]
fn random_scenes_match_the_cpu_reference() {
    // Sizes that are not multiples of the tile, Gaussians behind the camera, off-screen, huge
    // and tiny ones (see RandomSceneConfig), SH degrees 0 and 3, 1 to 100k Gaussians.
    let cases = [(1, 0, 64, 48), (100, 3, 100, 75), (2_000, 1, 161, 123), (10_000, 3, 200, 150), (100_000, 0, 160, 120), (100_000, 3, 123, 97)];
    for (seed, &(n, deg, w, h)) in cases.iter().enumerate() {
        let cam = default_camera(w, h);
        let cfg = RandomSceneConfig { num_gaussians: n, sh_degree: deg, seed: seed as u64, ..Default::default() };
        let g = random_scene(&cfg, &cam);
        let bg = [0.1, 0.2, 0.3];
        let gpu = render_gpu(&g, &cam, bg);
        let cpu = reference::render(&g, &cam, bg);
        assert_close(&gpu, &cpu, &format!("{n} Gaussians, SH {deg}, {w}x{h}"));
        assert!(gpu.alpha.iter().any(|&a| a > 0.5) || n < 10, "scene should cover the image");
    }
}

/// 800k degree-3 Gaussians: their SH rest coefficients (180 B each) would not fit one 128 MiB
/// storage binding (lavapipe's limit); split by band they do. The visible ones come last, so
/// the highest offsets into every band are the ones read.
#[test]
fn a_scene_whose_sh_exceeds_one_binding_matches_the_cpu_reference() {
    const OLD_BINDING_LIMIT: usize = 128 << 20; // lavapipe's max_storage_buffer_binding_size
    let (n, visible, deg) = (800_000usize, 2_000usize, 3u32);
    assert!(n * 180 > OLD_BINDING_LIMIT, "the premise: one SH rest buffer would not fit");
    let cam = default_camera(64, 48);
    let behind = RandomSceneConfig { num_gaussians: n - visible, sh_degree: deg, behind_share: 1.0, seed: 11, ..Default::default() };
    let front = RandomSceneConfig { num_gaussians: visible, sh_degree: deg, behind_share: 0.0, seed: 12, ..Default::default() };
    let mut g = random_scene(&behind, &cam);
    let tail = random_scene(&front, &cam);
    for i in 0..visible {
        g.push_from(&tail, i);
    }
    let bg = [0.1, 0.2, 0.3];
    let gpu = render_gpu(&g, &cam, bg);
    let cpu = reference::render(&g, &cam, bg);
    assert_close(&gpu, &cpu, &format!("{n} Gaussians, SH {deg}"));
    assert!(gpu.alpha.iter().any(|&a| a > 0.5), "the visible tail should cover the image");
    // The optimizer's state for this scene fits too (its band-3 moments are the largest).
    let r = renderer();
    splat::fit::adam::GaussianAdam::new(&r.ctx, n as u32, deg, Default::default()).expect("Adam moments by band");
}

/// The other tests render with the rasterizer the device chose (the per-subgroup walk on
/// lavapipe); here both pairs render the same scenes on one device.
#[test]
fn both_rasterizers_match_the_cpu_reference() {
    use splat::gpu::kernels::ShaderFeatures;
    use splat::gpu::Rasterizer;
    let ctx = GpuContext::new(None).expect("a wgpu adapter (lavapipe)");
    let mut variants = vec![Rasterizer::Workgroup];
    if ctx.subgroups && ctx.info.subgroup_min_size >= splat::gpu::SUBGROUP_WALK_BATCH {
        variants.push(Rasterizer::Subgroup);
    } else {
        eprintln!("adapter cannot run the per-subgroup walk: only the workgroup rasterizer runs here");
    }
    let features = ShaderFeatures::of(&ctx);
    let mut outputs = vec![];
    for rasterizer in variants {
        let ctx = GpuContext::new(None).unwrap();
        let mut r = Renderer::with_features(ctx, ShaderFeatures { rasterizer, ..features });
        // Lists longer than one batch of either kernel, saturating pixels, SH 3, ragged tiles.
        for (seed, &(n, w, h)) in [(3_000usize, 97u32, 61u32), (30_000, 160, 120)].iter().enumerate() {
            let cam = default_camera(w, h);
            let cfg = RandomSceneConfig { num_gaussians: n, sh_degree: 3, seed: 40 + seed as u64, ..Default::default() };
            let g = random_scene(&cfg, &cam);
            let scene = r.upload(&g).unwrap();
            let gpu = r.render(&scene, &cam, &RenderOptions { background: [0.3, 0.1, 0.2] }).unwrap();
            assert_close(&gpu, &reference::render(&g, &cam, [0.3, 0.1, 0.2]), &format!("{rasterizer:?}, {n} Gaussians"));
            outputs.push((rasterizer, n, gpu));
        }
    }
    for (rasterizer, n, out) in &outputs {
        assert!(out.alpha.iter().any(|&a| a > 0.99), "{rasterizer:?} {n}: some pixels should saturate");
    }
}

#[test]
fn a_tilted_camera_with_off_centre_intrinsics_matches() {
    let mut cam = default_camera(150, 100);
    cam.c2w = look_at(DVec3::new(0.3, -0.2, -0.5), DVec3::new(0.5, 0.1, 3.0), DVec3::new(0.1, -1.0, 0.0));
    cam.fx = 120.0;
    cam.fy = 135.0;
    cam.cx = 60.0;
    cam.cy = 55.5;
    let cfg = RandomSceneConfig { num_gaussians: 5_000, sh_degree: 2, seed: 42, ..Default::default() };
    let g = random_scene(&cfg, &default_camera(150, 100));
    assert_close(&render_gpu(&g, &cam, [0.0; 3]), &reference::render(&g, &cam, [0.0; 3]), "tilted camera");
}

/// One isotropic Gaussian of std `s` at depth `z` on the optical axis: on screen a Gaussian of
/// variance `(f s / z)^2 + 0.3` (the EWA dilation), peak at the principal point.
#[test]
fn one_isotropic_gaussian_has_the_closed_form_peak_and_falloff() {
    let (w, h) = (64u32, 64u32);
    let cam = Camera {
        c2w: look_at(DVec3::ZERO, DVec3::new(0.0, 0.0, 1.0), DVec3::new(0.0, -1.0, 0.0)),
        fx: 100.0,
        fy: 100.0,
        cx: 32.0,
        cy: 32.0,
        width: w,
        height: h,
    };
    let (z, s, opacity, colour) = (2.0f64, 0.04f64, 0.8f32, 0.7f32);
    let g = Gaussians {
        sh_degree: 0,
        means: vec![[0.0, 0.0, z as f32]],
        log_scales: vec![[(s as f32).ln(); 3]],
        quats: vec![[1.0, 0.0, 0.0, 0.0]],
        opacity_logits: vec![logit(opacity)],
        sh_dc: vec![[rgb_to_sh_dc(colour); 3]],
        sh_rest: vec![],
    };
    let out = render_gpu(&g, &cam, [0.0; 3]);
    let var = (cam.fx * s / z).powi(2) + splat::constants::EPS2D as f64;
    let mut checked = 0;
    for v in 0..h {
        for u in 0..w {
            let (dx, dy) = (u as f64 + 0.5 - cam.cx, v as f64 + 0.5 - cam.cy);
            let alpha = (opacity as f64 * (-0.5 * (dx * dx + dy * dy) / var).exp()).min(0.99);
            let p = (v * w + u) as usize;
            if alpha < 1.0 / 255.0 || (dx * dx + dy * dy).sqrt() > 3.0 * var.sqrt() {
                continue; // outside the footprint: covered by the reference comparison
            }
            assert!((out.alpha[p] as f64 - alpha).abs() < 1e-5, "alpha at ({u},{v}): {} vs {alpha}", out.alpha[p]);
            assert!((out.rgb[3 * p] as f64 - alpha * colour as f64).abs() < 1e-5);
            assert!((out.depth[p] as f64 - z).abs() < 1e-5);
            checked += 1;
        }
    }
    assert!(checked > 50, "checked {checked} pixels");
    // The four pixels around the principal point hold the peak.
    let peak = out.alpha[(31 * w + 31) as usize] as f64;
    let expected = opacity as f64 * (-0.5 * 0.5 / var).exp();
    assert!((peak - expected).abs() < 1e-5, "peak {peak} vs {expected}");
}

#[test]
fn the_nearer_gaussian_occludes_whatever_the_index_order() {
    let cam = default_camera(32, 32);
    let make = |near_first: bool| {
        let mut g = Gaussians { sh_degree: 0, ..Default::default() };
        let near = ([0.0f32, 0.0, 1.0], [1.0f32, 0.0, 0.0]);
        let far = ([0.0f32, 0.0, 2.0], [0.0f32, 1.0, 0.0]);
        let order = if near_first { [near, far] } else { [far, near] };
        for (m, c) in order {
            g.means.push(m);
            g.log_scales.push([(0.2f32 * m[2]).ln(); 3]);
            g.quats.push([1.0, 0.0, 0.0, 0.0]);
            g.opacity_logits.push(logit(0.9));
            g.sh_dc.push(c.map(rgb_to_sh_dc));
        }
        g
    };
    let a = render_gpu(&make(true), &cam, [0.0; 3]);
    let b = render_gpu(&make(false), &cam, [0.0; 3]);
    assert_eq!(a.rgb, b.rgb);
    let p = (16 * 32 + 16) * 3;
    let (a1, a2) = (a.rgb[p] as f64, a.rgb[p + 1] as f64);
    // Centre pixel: red in front with alpha a1; green has the same footprint and opacity, so
    // it shows with weight (1 - a1) a1.
    assert!(a1 > 0.85, "red {a1}");
    assert!((a2 - (1.0 - a1) * a1).abs() < 1e-5, "green {a2} vs {}", (1.0 - a1) * a1);
}

#[test]
fn intermediate_stages_match_their_cpu_twins() {
    let cam = default_camera(100, 70);
    let cfg = RandomSceneConfig { num_gaussians: 3_000, sh_degree: 3, seed: 7, ..Default::default() };
    let g = random_scene(&cfg, &cam);
    let mut r = renderer();
    let scene = r.upload(&g).unwrap();
    r.render(&scene, &cam, &RenderOptions::default()).unwrap();
    let dbg = r.debug_last_frame().unwrap();
    let mut visible = 0;
    for i in 0..g.len() {
        let gpu = dbg.projected[i];
        match reference::project_gaussian(&g, i, &cam) {
            None => assert_eq!(dbg.radii(i), [0, 0], "Gaussian {i} culled on the CPU, not on the GPU"),
            Some(p) => {
                visible += 1;
                assert_eq!(dbg.radii(i).map(f64::from), p.radii, "footprint of {i}");
                for (a, b) in [(gpu[0], p.mean2d[0]), (gpu[1], p.mean2d[1]), (gpu[2], p.depth), (gpu[3], p.opacity)] {
                    assert!((a as f64 - b).abs() <= 1e-4 * b.abs().max(1.0), "Gaussian {i}: {a} vs {b}");
                }
                for (a, b) in [(gpu[4], p.conic[0]), (gpu[5], p.conic[1]), (gpu[6], p.conic[2])] {
                    assert!((a as f64 - b).abs() <= 1e-3 * p.conic[0].abs().max(p.conic[2].abs()), "conic of {i}: {a} vs {b}");
                }
                let dir = (DVec3::from(g.means[i].map(|v| v as f64)) - cam.centre()).normalize();
                let colour = reference::eval_sh(g.sh_degree, g.sh_dc[i], g.sh_rest_of(i), dir.to_array());
                for (got, want) in dbg.colors[i].iter().zip(colour) {
                    assert!((*got as f64 - want).abs() < 1e-5, "colour of {i}");
                }
            }
        }
    }
    assert!(visible > 1000);
    let lists = reference::tile_lists(&g, &cam);
    for (t, list) in lists.iter().enumerate() {
        let [s, e] = dbg.ranges[t];
        let gpu_list = &dbg.isect_ids[s as usize..e as usize];
        assert_eq!(gpu_list, &list[..], "tile {t}");
        assert!(dbg.isect_tiles[s as usize..e as usize].iter().all(|&x| x == t as u32));
    }
}

#[test]
fn the_radix_sort_matches_a_cpu_stable_sort() {
    use splat::gpu::kernels::{Kernels, ShaderFeatures};
    let r = renderer();
    // Both block sizes (GPUs' and CPU adapters'), each over several blocks.
    for long_runs in [false, true] {
        let kernels = Kernels::new(&r.ctx.device, ShaderFeatures { long_runs, ..ShaderFeatures::of(&r.ctx) });
        let mut rng = rand_pcg::Pcg64::seed_from_u64(3);
        for &(n, bits, range) in &[(1usize, 32u32, u32::MAX), (255, 8, 7), (256, 32, 1000), (257, 9, 300), (70_000, 32, u32::MAX), (100_003, 12, 4000)] {
            let keys: Vec<u32> = (0..n).map(|_| rng.random_range(0..=range)).collect();
            let values: Vec<u32> = (0..n as u32).collect();
            let (k, v) = sort::sort_pairs(&r.ctx, &kernels, &keys, &values, bits);
            let mut expected: Vec<(u32, u32)> = keys.iter().copied().zip(values.iter().copied()).collect();
            expected.sort_by_key(|&(k, _)| k); // std's sort_by_key is stable
            let got: Vec<(u32, u32)> = k.into_iter().zip(v).collect();
            assert_eq!(got, expected, "n {n}, bits {bits}, long_runs {long_runs}");
        }
    }
}

#[test]
fn the_prefix_sum_matches_a_cpu_running_sum() {
    use splat::gpu::kernels::{Kernels, ShaderFeatures};
    let r = renderer();
    // Both block sizes (GPUs': one element per thread; CPU adapters': runs), each over
    // lengths around one block and over several levels.
    for long_runs in [false, true] {
        let kernels = Kernels::new(&r.ctx.device, ShaderFeatures { long_runs, ..ShaderFeatures::of(&r.ctx) });
        let mut rng = rand_pcg::Pcg64::seed_from_u64(4);
        for &n in &[1usize, 15, 17, 256, 257, 4095, 4096, 4097, 65_536, 300_001] {
            let data: Vec<u32> = (0..n).map(|_| rng.random_range(0..20)).collect();
            let got = scan::exclusive_scan(&r.ctx, &kernels, &data);
            let expected: Vec<u32> = data.iter().scan(0u32, |acc, &x| { let v = *acc; *acc += x; Some(v) }).collect();
            assert_eq!(got, expected, "n {n}, long_runs {long_runs}");
        }
    }
}

#[test]
fn overflowing_the_intersection_buffers_grows_them() {
    // Many large Gaussians covering every tile: far more intersections than the initial
    // capacity of 4 per Gaussian, so the renderer must notice, grow, and render again.
    let cam = default_camera(256, 256);
    let cfg = RandomSceneConfig { num_gaussians: 20_000, sh_degree: 0, seed: 9, log_scale_range: (-1.5, -1.0), behind_share: 0.0, ..Default::default() };
    let g = random_scene(&cfg, &cam);
    let mut r = renderer();
    let scene = r.upload(&g).unwrap();
    let (out, times) = r.render_profiled(&scene, &cam, &RenderOptions::default()).unwrap();
    assert!(times.intersections as usize > 4 * g.len(), "{} intersections", times.intersections);
    assert_close(&out, &reference::render(&g, &cam, [0.0; 3]), "overflowed scene");
}

#[test]
fn float_atomic_scatter_add_matches_a_serial_sum_in_both_variants() {
    use splat::gpu::kernels::{Kernels, ShaderFeatures};
    let r = renderer();
    let mut rng = rand_pcg::Pcg64::seed_from_u64(5);
    let n = 50_000;
    let len = 17; // heavy contention: ~3000 adds per slot
    let indices: Vec<u32> = (0..n).map(|_| rng.random_range(0..len as u32)).collect();
    let values: Vec<f32> = (0..n).map(|_| rng.random_range(-1.0..1.0)).collect();
    let mut expected = vec![0.0f64; len];
    for (&i, &v) in indices.iter().zip(&values) {
        expected[i as usize] += v as f64;
    }
    let mut variants = vec![ShaderFeatures { float_atomics: false, subgroups: false, ..Default::default() }];
    if r.ctx.float_atomics {
        variants.push(ShaderFeatures { float_atomics: true, subgroups: false, ..Default::default() });
    }
    for features in variants {
        let kernels = Kernels::new(&r.ctx.device, features);
        let got = splat::render::scatter_add::scatter_add(&r.ctx, &kernels, &indices, &values, len);
        for (slot, (g, e)) in got.iter().zip(&expected).enumerate() {
            // f32 accumulation in arbitrary order: error grows like sqrt(adds) ulps.
            assert!((*g as f64 - e).abs() < 1e-2, "{features:?} slot {slot}: {g} vs {e}");
        }
    }
}

/// `splat bench`'s storage probe copies its floats (compared with the uploaded values inside:
/// an error otherwise) and reports finite, positive rates.
#[test]
fn the_storage_copy_probe_copies_and_reports_finite_rates() {
    let r = renderer();
    let rates = splat::bench::copy_rates(&r.ctx).expect("the probe copies");
    for gbps in [rates.kernel_gbps, rates.buffer_copy_gbps] {
        assert!(gbps.is_finite() && gbps > 0.0, "{rates:?}");
    }
}

/// A frame whose intersection list outgrows the limit is rendered in bands of whole tile rows
/// that give the whole frame's image (the same per-tile lists and footprints, so only the
/// crop's rounding of the principal point differs); a limit one tile row cannot meet is an
/// error that says so.
#[test]
fn a_frame_beyond_the_intersection_limit_renders_in_bands_as_the_whole_frame() {
    let mut r = Renderer::new(GpuContext::new(None).expect("a wgpu adapter (lavapipe)"));
    // 120 rows: 8 tile rows, so 3 bands of 48 rows leave the last one 24 rows past the image.
    let cam = default_camera(160, 120);
    let g = random_scene(&RandomSceneConfig { num_gaussians: 3000, sh_degree: 1, ..Default::default() }, &cam);
    let scene = r.upload(&g).unwrap();
    let (whole, t) = r.render_profiled(&scene, &cam, &RenderOptions::default()).unwrap();
    assert_eq!(r.last_bands(), 1);
    let isects = t.intersections;
    assert!(isects > 5000, "the scene must fill the list: {isects}");

    r.set_isect_limit(isects / 3);
    assert!(r.isect_limit() <= isects / 3 && r.isect_limit() > isects / 6, "{}", r.isect_limit());
    let (banded, bt) = r.render_profiled(&scene, &cam, &RenderOptions::default()).unwrap();
    let bands = r.last_bands();
    assert!(bands >= 3, "{bands} bands for {isects} intersections under a limit of {}", r.isect_limit());
    // Gaussians that straddle a band edge are listed in both bands.
    assert!(bt.intersections >= isects, "{} < {isects}", bt.intersections);
    assert_eq!((banded.width, banded.height), (whole.width, whole.height));
    assert_close(&banded, &whole, "banded vs whole");
    for (b, w) in banded.depth.iter().zip(&whole.depth) {
        assert!((b - w).abs() <= 1e-4 * w.abs().max(1.0), "depth {b} vs {w}");
    }
    // The next frame of this size renders in the same bands, to the same image.
    let again = r.render(&scene, &cam, &RenderOptions::default()).unwrap();
    assert_eq!(r.last_bands(), bands);
    assert_eq!(again, banded, "the same bands render the same image");

    // No band can be thinner than one row of tiles.
    r.set_isect_limit(16);
    let err = r.render(&scene, &cam, &RenderOptions::default()).unwrap_err().to_string();
    assert!(err.contains("one 16-pixel row of tiles"), "{err}");
}
