//! Ground-truth maps and pose perturbation (no GPU): the ray and point maps against a direct
//! per-pixel computation, Kabsch on them recovering the pose, and the perturbation's
//! statistics, clamp box and reproducibility.

mod common;

use glam::{DMat3, DMat4, DVec3};
use splat::camera::Camera;
use synth::maps::{kabsch_rigid, kabsch_rotation, patch_rays_cam, world_points, world_rays};
use synth::perturb::{clamp_box, euler_xyz, sample_poses, PerturbConfig};

fn camera(c2w: DMat4) -> Camera {
    // Off-centre principal point and fx != fy, so a swapped axis or a missing 0.5 shows.
    Camera { c2w, fx: 31.0, fy: 27.5, cx: 21.3, cy: 13.9, width: 40, height: 30 }
}

/// `d_cam` the slow way: every pixel's K^-1 ray, assigned to the patch whose row and column
/// ranges (DESIGN.md) contain it by search, summed, normalised.
fn direct_d_cam(cam: &Camera, n: u32) -> Vec<DVec3> {
    let k = DMat3::from_cols(DVec3::new(cam.fx, 0.0, 0.0), DVec3::new(0.0, cam.fy, 0.0), DVec3::new(cam.cx, cam.cy, 1.0));
    let k_inv = k.inverse();
    let which = |p: u32, len: u32| (0..n).find(|&i| i * len / n <= p && p < (i + 1) * len / n).unwrap();
    let mut sums = vec![DVec3::ZERO; (n * n) as usize];
    for v in 0..cam.height {
        for u in 0..cam.width {
            let ray = (k_inv * DVec3::new(u as f64 + 0.5, v as f64 + 0.5, 1.0)).normalize();
            sums[(which(v, cam.height) * n + which(u, cam.width)) as usize] += ray;
        }
    }
    sums.into_iter().map(|s| s.normalize()).collect()
}

fn max_diff(a: &[DVec3], b: &[DVec3]) -> f64 {
    assert_eq!(a.len(), b.len());
    a.iter().zip(b).map(|(x, y)| (*x - *y).abs().max_element()).fold(0.0, f64::max)
}

#[test]
fn maps_match_a_direct_per_pixel_computation() {
    let pose = common::closed_form_pose(7);
    let cam = camera(pose);
    // 5 divides 40x30; 7 does not (uneven patches must still follow the DESIGN.md ranges).
    for n in [1, 5, 7, 30] {
        let d = patch_rays_cam(&cam, n);
        assert_eq!(d.len(), (n * n) as usize);
        assert!(max_diff(&d, &direct_d_cam(&cam, n)) < 1e-12, "grid {n}");
        assert!(d.iter().all(|v| (v.length() - 1.0).abs() < 1e-12));
    }
    // Patch (0, 0) looks up-left of the principal point in OpenCV axes: x < 0, y < 0, z > 0.
    let d = patch_rays_cam(&cam, 5);
    assert!(d[0].x < 0.0 && d[0].y < 0.0 && d[0].z > 0.0, "{:?}", d[0]);
    let rays = world_rays(&pose, &d);
    let points = world_points(&pose, &d);
    for i in 0..d.len() {
        assert!((rays[i] - pose.transform_vector3(d[i])).length() < 1e-12);
        assert!((points[i] - pose.transform_point3(d[i])).length() < 1e-12);
    }
}

fn rotation_error_deg(a: DMat3, b: DMat3) -> f64 {
    let tr = (a.transpose() * b).to_cols_array();
    (((tr[0] + tr[4] + tr[8]) - 1.0) / 2.0).clamp(-1.0, 1.0).acos().to_degrees()
}

#[test]
fn kabsch_on_ground_truth_maps_recovers_the_pose() {
    let cfg = PerturbConfig { trans_m: 2.0, rot_deg: 170.0, d_max_m: 5.0 };
    let poses = sample_poses(&[common::closed_form_pose(3)], 50, &cfg, 11);
    for p in &poses {
        let cam = camera(p.c2w);
        let d = patch_rays_cam(&cam, 5);
        let r_gt = DMat3::from_mat4(p.c2w);
        let t_gt = p.c2w.w_axis.truncate();
        let r = kabsch_rotation(&d, &world_rays(&p.c2w, &d));
        let (r2, t) = kabsch_rigid(&d, &world_points(&p.c2w, &d));
        let dr = (r - r_gt).to_cols_array().iter().fold(0.0f64, |m, v| m.max(v.abs()));
        assert!(dr < 1e-6 && (r.determinant() - 1.0).abs() < 1e-9, "rotation off by {dr}");
        assert!((t - t_gt).abs().max_element() < 1e-6, "translation {t} vs {t_gt}");
        assert!(rotation_error_deg(r2, r_gt) < 1e-4);
    }
    // A single patch (n = 1) leaves the pose undetermined; the solvers still return a finite
    // proper rotation (no NaN), and the rigid one maps the point onto its target.
    let cam = camera(poses[0].c2w);
    let d = patch_rays_cam(&cam, 1);
    let p = world_points(&poses[0].c2w, &d);
    let (r1, t) = kabsch_rigid(&d, &p);
    let r = kabsch_rotation(&d, &world_rays(&poses[0].c2w, &d));
    for m in [r, r1] {
        assert!(m.to_cols_array().iter().all(|v| v.is_finite()) && (m.determinant() - 1.0).abs() < 1e-9);
    }
    assert!((r1 * d[0] + t - p[0]).length() < 1e-9);
}

#[test]
fn perturbation_stays_in_its_ranges_and_the_clamp_box() {
    let train: Vec<DMat4> = (0..20).map(|i| common::closed_form_pose(i * 3)).collect();
    // RAP's 7-Scenes setting pads the box by as much as the noise reaches: nothing clamps.
    assert_eq!(check_perturbation(&train, &PerturbConfig::SEVEN_SCENES), 0);
    // A tighter box clamps some centres (and they still lie in it).
    assert!(check_perturbation(&train, &PerturbConfig { d_max_m: 0.05, ..PerturbConfig::SEVEN_SCENES }) > 0);
}

/// Checks ranges, statistics, the clamp box and reproducibility; returns how many centres
/// were clamped.
fn check_perturbation(train: &[DMat4], cfg: &PerturbConfig) -> usize {
    let cfg = *cfg;
    let n = 6000;
    let poses = sample_poses(train, n, &cfg, 42);
    assert_eq!(poses.len(), n);
    let bounds = clamp_box(train, &cfg).unwrap();
    let mut sum_t = DVec3::ZERO;
    let mut sum_t2 = DVec3::ZERO;
    let mut sum_a = DVec3::ZERO;
    let (mut max_t, mut max_a) = (0.0f64, 0.0f64);
    let mut clamped = 0;
    for (i, p) in poses.iter().enumerate() {
        assert_eq!(p.source, i % train.len(), "sources cycle through the training frames");
        let src = train[p.source];
        assert!(p.delta_t.abs().max_element() <= cfg.trans_m && p.angles_deg.abs().max_element() <= cfg.rot_deg);
        max_t = max_t.max(p.delta_t.abs().max_element());
        max_a = max_a.max(p.angles_deg.abs().max_element());
        sum_t += p.delta_t;
        sum_t2 += p.delta_t * p.delta_t;
        sum_a += p.angles_deg;
        // Centre: the source's plus the noise, clamped to the padded training box.
        let c = p.c2w.w_axis.truncate();
        assert!(bounds.contains(c), "{c} outside {bounds:?}");
        let want = (src.w_axis.truncate() + p.delta_t).clamp(bounds.min, bounds.max);
        assert!((c - want).length() < 1e-12);
        clamped += (want != src.w_axis.truncate() + p.delta_t) as usize;
        // Rotation: the source's times the three angles in the camera frame; a proper rotation.
        let r = DMat3::from_mat4(p.c2w);
        let rel = DMat3::from_mat4(src).transpose() * r;
        let want = euler_xyz(p.angles_deg * std::f64::consts::PI / 180.0);
        assert!((rel - want).to_cols_array().iter().all(|v| v.abs() < 1e-12));
        assert!((r.determinant() - 1.0).abs() < 1e-12);
        // Three rotations of at most rot_deg each: at most 3 rot_deg in all (triangle
        // inequality of the geodesic distance).
        assert!(rotation_error_deg(DMat3::from_mat4(src), r) <= 3.0 * cfg.rot_deg + 1e-9);
    }
    let nf = n as f64;
    // Uniform on [-a, a]: mean 0, standard deviation a / sqrt(3); 6000 draws give the mean to
    // ~0.013 a (3 sigma) and the deviation to ~2%.
    let (mean_t, mean_a) = (sum_t / nf, sum_a / nf);
    assert!(mean_t.abs().max_element() < 0.03 * cfg.trans_m, "{mean_t}");
    assert!(mean_a.abs().max_element() < 0.03 * cfg.rot_deg, "{mean_a}");
    let sd = (sum_t2 / nf - mean_t * mean_t).to_array().map(f64::sqrt);
    for s in sd {
        assert!((s / (cfg.trans_m / 3f64.sqrt()) - 1.0).abs() < 0.04, "sd {sd:?}");
    }
    assert!(max_t > 0.99 * cfg.trans_m && max_a > 0.99 * cfg.rot_deg, "the whole range is drawn");

    // Seeded and reproducible; another seed differs.
    assert_eq!(sample_poses(train, 50, &cfg, 42), poses[..50].to_vec());
    assert_ne!(sample_poses(train, 50, &cfg, 43)[0].c2w, poses[0].c2w);
    clamped
}
