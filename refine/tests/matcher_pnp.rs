//! The matcher and PnP on synthetic cases with a known answer (CPU only).

use glam::{DMat4, DQuat, DVec2, DVec3};
use rand::{Rng, SeedableRng};
use refine::image::Gray;
use refine::matcher::{corners, match_images, MatcherConfig, MatcherKind};
use refine::pnp::{self, PnpConfig, PnpFailure};
use splat::camera::Camera;

/// Colour planes that luma cannot see: a texture that moves between two colours of equal luma
/// (Rec. 601: pink (0.8, 0.3, 0.5) and green (0.2, 0.6, 0.5291) both have luma 0.4723)
/// gives SIFT nothing on luma and matches on the opponent planes, each at the known shift.
#[test]
fn opponent_planes_match_an_isoluminant_texture_that_luma_cannot() {
    let f = texture(6);
    let (w, h, shift) = (160usize, 120usize, (6.0, -4.0));
    let (a, b) = ([0.8f32, 0.3, 0.5], [0.2f32, 0.6, 0.5291]);
    let rgb_of = |dx: f64, dy: f64| -> Vec<f32> {
        let mut rgb = Vec::with_capacity(w * h * 3);
        for v in 0..h {
            for u in 0..w {
                let t = f(u as f64 + 0.5 - dx, v as f64 + 0.5 - dy).clamp(0.0, 1.0);
                rgb.extend((0..3).map(|c| a[c] + t * (b[c] - a[c])));
            }
        }
        rgb
    };
    let (render, query) = (rgb_of(0.0, 0.0), rgb_of(shift.0, shift.1));
    let cfg = MatcherConfig { kind: MatcherKind::Sift, ..Default::default() };
    let luma = match_images(&Gray::from_rgb_f32(w, h, &render), &Gray::from_rgb_f32(w, h, &query), None, &cfg);
    assert!(luma.len() < 5, "{} luma matches on an isoluminant texture", luma.len());
    let (rp, qp) = (Gray::opponent_f32(w, h, &render), Gray::opponent_f32(w, h, &query));
    let mut total = 0;
    for (r, q) in rp.iter().zip(&qp) {
        let m = match_images(r, q, None, &cfg);
        let good = m.iter().filter(|m| ((m.query[0] - m.render[0]) as f64 - shift.0).abs() < 1.0 && ((m.query[1] - m.render[1]) as f64 - shift.1).abs() < 1.0).count();
        assert!(good * 10 >= m.len() * 8, "{good} of {} opponent-plane matches at the shift", m.len());
        total += m.len();
    }
    assert!(total >= 30, "{total} opponent-plane matches");
}

/// A smooth random texture: a sum of blobs, sampled at continuous positions so that a shifted
/// copy is exact.
fn texture(seed: u64) -> impl Fn(f64, f64) -> f32 {
    let mut rng = rand_pcg::Pcg64::seed_from_u64(seed);
    let blobs: Vec<(f64, f64, f64, f64)> =
        (0..400).map(|_| (rng.random_range(-20.0..180.0), rng.random_range(-20.0..140.0), rng.random_range(1.5..5.0), rng.random_range(-1.0..1.0))).collect();
    move |x, y| {
        let mut v = 0.5;
        for (bx, by, s, a) in &blobs {
            let d2 = (x - bx).powi(2) + (y - by).powi(2);
            v += 0.3 * a * (-0.5 * d2 / (s * s)).exp();
        }
        v as f32
    }
}

fn image_of(f: &dyn Fn(f64, f64) -> f32, w: usize, h: usize, dx: f64, dy: f64, gain: f32, offset: f32) -> Gray {
    let mut g = Gray::new(w, h);
    for v in 0..h {
        for u in 0..w {
            // Pixel centre (u + 0.5, v + 0.5) of the shifted image sees the texture at -d.
            g.data[v * w + u] = gain * f(u as f64 + 0.5 - dx, v as f64 + 0.5 - dy) + offset;
        }
    }
    g
}

#[test]
fn lk_recovers_a_known_subpixel_shift_under_a_gain_change() {
    let f = texture(1);
    let (w, h) = (160, 120);
    let render = image_of(&f, w, h, 0.0, 0.0, 1.0, 0.0);
    // The query: shifted by (6.3, -4.7) px, 30% brighter and offset (exposure / white balance).
    let (dx, dy) = (6.3, -4.7);
    let query = image_of(&f, w, h, dx, dy, 1.3, 0.05);
    let cfg = MatcherConfig::default();
    let m = match_images(&render, &query, None, &cfg);
    assert!(m.len() > 100, "{} matches", m.len());
    let errs: Vec<f64> = m
        .iter()
        .filter(|m| m.query[0] > 10.0 && m.query[0] < w as f32 - 10.0 && m.query[1] > 10.0 && m.query[1] < h as f32 - 10.0)
        .map(|m| ((m.query[0] - m.render[0]) as f64 - dx).hypot((m.query[1] - m.render[1]) as f64 - dy))
        .collect();
    let median = synth::poses::median(&errs);
    assert!(median < 0.05, "median error {median} px over {} tracks", errs.len());
    let bad = errs.iter().filter(|e| **e > 0.5).count();
    assert!(bad * 20 < errs.len(), "{bad} of {} tracks off by > 0.5 px", errs.len());
}

#[test]
fn brief_matches_a_known_integer_shift() {
    let f = texture(2);
    let (w, h) = (160, 120);
    let render = image_of(&f, w, h, 0.0, 0.0, 1.0, 0.0);
    let query = image_of(&f, w, h, 5.0, 3.0, 0.8, 0.1);
    let cfg = MatcherConfig { kind: MatcherKind::Brief, ..Default::default() };
    let m = match_images(&render, &query, None, &cfg);
    assert!(m.len() > 30, "{} matches", m.len());
    let good = m.iter().filter(|m| ((m.query[0] - m.render[0]) - 5.0).abs() < 1.01 && ((m.query[1] - m.render[1]) - 3.0).abs() < 1.01).count();
    assert!(good * 10 >= m.len() * 8, "{good} of {} BRIEF matches are right", m.len());
}

#[test]
fn sift_matches_across_a_known_rotation_and_scale() {
    let f = texture(4);
    // The render: 200x160 (a wider field, as the coarse pass renders); the query: 160x120 seeing
    // the texture turned by 20 degrees and magnified 1.3x about (80, 60), then shifted.
    let (angle, scale, shift) = (20f64.to_radians(), 1.3, DVec2::new(7.0, -5.0));
    let centre = DVec2::new(80.0, 60.0);
    let to_query = |p: DVec2| centre + scale * DVec2::from_angle(angle).rotate(p - centre) + shift;
    let render = image_of(&f, 200, 160, 0.0, 0.0, 1.0, 0.0);
    let mut query = Gray::new(160, 120);
    for v in 0..120 {
        for u in 0..160 {
            // Query pixel centre q sees the texture at to_query^-1(q); 20% darker.
            let q = DVec2::new(u as f64 + 0.5, v as f64 + 0.5);
            let p = centre + DVec2::from_angle(-angle).rotate(q - shift - centre) / scale;
            query.data[v * 160 + u] = 0.8 * f(p.x, p.y);
        }
    }
    let cfg = MatcherConfig { kind: MatcherKind::Sift, ..Default::default() };
    let m = match_images(&render, &query, None, &cfg);
    assert!(m.len() >= 30, "{} SIFT matches", m.len());
    let good = m.iter().filter(|m| (to_query(DVec2::new(m.render[0] as f64, m.render[1] as f64)) - DVec2::new(m.query[0] as f64, m.query[1] as f64)).length() < 1.5).count();
    assert!(good * 10 >= m.len() * 8, "{good} of {} SIFT matches within 1.5 px", m.len());
    // The mask drops render keypoints: only the left half may be matched.
    let mask: Vec<bool> = (0..200 * 160).map(|i| (i % 200) < 100).collect();
    let left = match_images(&render, &query, Some(&mask), &cfg);
    assert!(!left.is_empty() && left.len() < m.len() && left.iter().all(|m| m.render[0] < 101.0), "{} of {}", left.len(), m.len());
}

#[test]
fn corners_respect_the_mask_and_the_grid() {
    let f = texture(3);
    let img = image_of(&f, 96, 64, 0.0, 0.0, 1.0, 0.0);
    let mask: Vec<bool> = (0..96 * 64).map(|i| (i % 96) < 48).collect();
    let cfg = MatcherConfig::default();
    let c = corners(&img, Some(&mask), &cfg, 5);
    assert!(!c.is_empty());
    assert!(c.iter().all(|p| p[0] < 48.0 && p[0] >= 5.0 && p[1] >= 5.0 && p[1] <= 59.0), "{c:?}");
    // At most one per 8x8 cell.
    let mut cells: Vec<(i32, i32)> = c.iter().map(|p| ((p[0] / 8.0) as i32, (p[1] / 8.0) as i32)).collect();
    cells.sort();
    let n = cells.len();
    cells.dedup();
    assert_eq!(cells.len(), n);
}

fn camera() -> Camera {
    let c2w = DMat4::from_rotation_translation(
        DQuat::from_axis_angle(DVec3::new(0.3, 1.0, -0.2).normalize(), 0.4),
        DVec3::new(0.5, -0.3, 1.2),
    );
    Camera { c2w, fx: 262.5, fy: 262.5, cx: 160.0, cy: 120.0, width: 320, height: 240 }
}

/// 3D points in front of `cam` with their projections; `outliers` of them moved at random.
fn correspondences(cam: &Camera, n: usize, noise_px: f64, outliers: f64, seed: u64) -> (Vec<DVec3>, Vec<DVec2>) {
    let mut rng = rand_pcg::Pcg64::seed_from_u64(seed);
    let mut world = vec![];
    let mut image = vec![];
    for _ in 0..n {
        let (u, v, z) = (rng.random_range(5.0..315.0), rng.random_range(5.0..235.0), rng.random_range(0.8..4.0));
        let p_cam = DVec3::new((u - cam.cx) / cam.fx * z, (v - cam.cy) / cam.fy * z, z);
        world.push(cam.c2w.transform_point3(p_cam));
        let mut q = DVec2::new(u + rng.random_range(-noise_px..=noise_px), v + rng.random_range(-noise_px..=noise_px));
        if rng.random_bool(outliers) {
            q = DVec2::new(rng.random_range(0.0..320.0), rng.random_range(0.0..240.0));
        }
        image.push(q);
    }
    (world, image)
}

#[test]
fn pnp_ransac_and_polish_recover_a_known_pose() {
    let cam = camera();
    // Exact correspondences with 40% outliers: the answer to 1e-6.
    let (world, image) = correspondences(&cam, 200, 0.0, 0.4, 1);
    let sol = pnp::solve(&world, &image, &cam, &PnpConfig::default()).unwrap();
    let (t, r) = synth::poses::pose_error(&sol.c2w, &cam.c2w);
    assert!(t < 1e-4 && r < 1e-5, "{t} cm {r} deg");
    assert!(sol.inliers.len() >= 100 && sol.inliers.len() <= 140, "{} inliers", sol.inliers.len());
    // 0.5 px noise: within 1 mm and 0.05 deg.
    let (world, image) = correspondences(&cam, 300, 0.5, 0.3, 2);
    let sol = pnp::solve(&world, &image, &cam, &PnpConfig::default()).unwrap();
    let (t, r) = synth::poses::pose_error(&sol.c2w, &cam.c2w);
    assert!(t < 0.1 && r < 0.05, "{t} cm {r} deg");
    assert!(sol.rmse_px < 0.6, "rmse {}", sol.rmse_px);
}

#[test]
fn pnp_reports_too_few_matches_and_inliers() {
    let cam = camera();
    let (world, image) = correspondences(&cam, 10, 0.0, 0.0, 3);
    assert!(matches!(pnp::solve(&world, &image, &cam, &PnpConfig::default()), Err(PnpFailure::TooFewMatches { found: 10, .. })));
    // All outliers: no consensus.
    let (world, image) = correspondences(&cam, 100, 0.0, 1.0, 4);
    let e = pnp::solve(&world, &image, &cam, &PnpConfig::default()).unwrap_err();
    assert!(matches!(e, PnpFailure::TooFewInliers { .. } | PnpFailure::Ransac(_)), "{e}");
}
