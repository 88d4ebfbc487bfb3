//! Rotation augmentation: the camera turned about its own centre by `Δ` (camera frame,
//! `c2w' = c2w Δ`) sees the same bundle of rays, so its image is the original warped by the
//! infinite homography `u = K Δ K^-1 u'` (Hartley & Zisserman, "Multiple View Geometry",
//! 2nd ed., 8.4.2), exact whatever the scene's depth, and its targets follow from the new pose
//! alone: rays `R Δ d_cam`, points `c + R Δ d_cam` (the intrinsics, hence `d_cam`, stay).
//!
//! Why it was tried: along a recorded trajectory (and RAP's perturbations of it) where the
//! camera stands and where it looks are correlated, so a regressor can read its position off
//! the view direction; held-out trajectories break that correlation. Turning real frames in
//! place gives real-domain views of new orientations at the same centre, with exact labels and
//! no render. On the procedural scene it measured no better (BENCHMARKS.md, trainer, session
//! 6), so `trainer fit` leaves it off unless `--rot-aug` is given.
//! Pixels the original did not see are filled with the ImageNet mean (0 after normalisation).
use glam::{DMat3, DMat4, DVec3};
use rand::Rng;
use serde::{Deserialize, Serialize};

use crate::data::{Item, SceneNorm};

/// Rotation augmentation strength: with probability `prob`, three angles uniform in
/// `[-max_deg, max_deg]` about the camera's x, y, z axes, composed `Rx Ry Rz` as
/// `synth::perturb` composes its rotation noise.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct RotationJitter {
    pub max_deg: f64,
    pub prob: f64,
}

impl RotationJitter {
    pub fn is_identity(&self) -> bool {
        self.max_deg == 0.0 || self.prob == 0.0
    }

    /// `Some(Δ)` for an item that is to be turned, `None` otherwise.
    pub fn sample(&self, rng: &mut impl Rng) -> Option<DMat3> {
        if self.is_identity() || rng.random::<f64>() >= self.prob {
            return None;
        }
        let mut angle = || rng.random_range(-self.max_deg..=self.max_deg).to_radians();
        Some(synth::perturb::euler_xyz(DVec3::new(angle(), angle(), angle())))
    }
}

/// `item` seen by its camera turned by `delta_33` (camera frame): image warped, rays and
/// points recomputed (`norm`: the scene normalisation the item's points are in).
pub fn rotated(item: &Item, delta_33: DMat3, norm: &SceneNorm) -> Item {
    let r = DMat3::from_mat4(item.camera.c2w) * delta_33;
    let centre = item.camera.c2w.w_axis.truncate();
    let mut camera = item.camera;
    camera.c2w = DMat4::from_cols(r.x_axis.extend(0.0), r.y_axis.extend(0.0), r.z_axis.extend(0.0), centre.extend(1.0));
    let rays: Vec<DVec3> = item.d_cam.iter().map(|d| r * *d).collect();
    let points = rays.iter().map(|ray| norm.to_norm(centre + *ray)).collect();
    let image_chw = warp_rotation(&item.image_chw, item.width, item.height, &item.camera, delta_33);
    Item { image_chw, rays, points, camera, ..item.clone() }
}

/// `[c, h, w]` planes seen after turning the camera by `delta_33`: output pixel `u'` samples
/// the input bilinearly at `K Δ K^-1 u'` (pixel centres at `+0.5`); rays that leave the input
/// (or point behind it) read 0.
pub fn warp_rotation(chw: &[f32], width: usize, height: usize, camera: &splat::camera::Camera, delta_33: DMat3) -> Vec<f32> {
    let hw = width * height;
    let channels = chw.len() / hw.max(1);
    let mut out = vec![0.0f32; chw.len()];
    for v in 0..height {
        for u in 0..width {
            let ray_new = DVec3::new((u as f64 + 0.5 - camera.cx) / camera.fx, (v as f64 + 0.5 - camera.cy) / camera.fy, 1.0);
            let ray_old = delta_33 * ray_new;
            if ray_old.z <= 0.0 {
                continue;
            }
            // Continuous pixel-index coordinates of the input (centre of pixel i at i).
            let x = camera.fx * ray_old.x / ray_old.z + camera.cx - 0.5;
            let y = camera.fy * ray_old.y / ray_old.z + camera.cy - 0.5;
            if !(x > -0.5 && y > -0.5 && x < width as f64 - 0.5 && y < height as f64 - 0.5) {
                continue;
            }
            let (x, y) = (x.clamp(0.0, (width - 1) as f64), y.clamp(0.0, (height - 1) as f64));
            let (x0, y0) = (x.floor() as usize, y.floor() as usize);
            let (x1, y1) = ((x0 + 1).min(width - 1), (y0 + 1).min(height - 1));
            let (fx, fy) = ((x - x0 as f64) as f32, (y - y0 as f64) as f32);
            for c in 0..channels {
                let p = &chw[c * hw..(c + 1) * hw];
                let top = p[y0 * width + x0] * (1.0 - fx) + p[y0 * width + x1] * fx;
                let bottom = p[y1 * width + x0] * (1.0 - fx) + p[y1 * width + x1] * fx;
                out[c * hw + v * width + u] = top * (1.0 - fy) + bottom * fy;
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::item_from_frame;
    use splat::camera::Camera;
    use synth::shard::Domain;

    const W: usize = 64;
    const H: usize = 48;

    fn camera(c2w: DMat4) -> Camera {
        Camera { c2w, fx: 50.0, fy: 52.0, cx: 31.0, cy: 25.0, width: W as u32, height: H as u32 }
    }

    /// A smooth colour per world direction: an environment at infinity, which a camera turning
    /// in place sees exactly as the homography predicts.
    fn sky(dir: DVec3) -> [f32; 3] {
        let d = dir.normalize();
        [(3.0 * d.x).sin() as f32, (2.0 * d.y + d.z).cos() as f32, (d.x * d.y * 4.0 + d.z) as f32]
    }

    /// Ray-cast image of the sky (independent of the homography code): `[3, h, w]`.
    fn render_sky(cam: &Camera) -> Vec<f32> {
        let r = DMat3::from_mat4(cam.c2w);
        let mut out = vec![0.0; 3 * W * H];
        for v in 0..H {
            for u in 0..W {
                let d = DVec3::new((u as f64 + 0.5 - cam.cx) / cam.fx, (v as f64 + 0.5 - cam.cy) / cam.fy, 1.0);
                let colour = sky(r * d);
                for c in 0..3 {
                    out[c * W * H + v * W + u] = colour[c];
                }
            }
        }
        out
    }

    fn base_pose() -> DMat4 {
        let r = synth::perturb::euler_xyz(DVec3::new(0.3, -0.7, 0.2));
        DMat4::from_cols(r.x_axis.extend(0.0), r.y_axis.extend(0.0), r.z_axis.extend(0.0), DVec3::new(0.4, -1.2, 1.5).extend(1.0))
    }

    #[test]
    fn warp_matches_a_ray_cast_of_the_turned_camera() {
        let cam = camera(base_pose());
        let delta = synth::perturb::euler_xyz(DVec3::new(6f64.to_radians(), -8f64.to_radians(), 9f64.to_radians()));
        let mut turned = cam;
        turned.c2w = base_pose() * DMat4::from_mat3(delta);
        let warped = warp_rotation(&render_sky(&cam), W, H, &cam, delta);
        let want = render_sky(&turned);
        let (mut valid, mut worst) = (0, 0.0f32);
        for i in 0..W * H {
            // Filled pixels read exactly 0 in every channel; a sky value is never 0 in all three.
            if (0..3).all(|c| warped[c * W * H + i] == 0.0) {
                continue;
            }
            valid += 1;
            for c in 0..3 {
                worst = worst.max((warped[c * W * H + i] - want[c * W * H + i]).abs());
            }
        }
        // Bilinear interpolation of a smooth field: error ~ (pixel angle)^2 times its curvature.
        assert!(valid > W * H / 2, "only {valid} valid pixels");
        assert!(worst < 0.02, "worst difference {worst}");
        // The inverse turn (a sign error) does not match.
        let wrong = warp_rotation(&render_sky(&cam), W, H, &cam, delta.transpose());
        let err: f32 = (0..3 * W * H).filter(|&i| wrong[i] != 0.0).map(|i| (wrong[i] - want[i]).abs()).fold(0.0, f32::max);
        assert!(err > 0.2, "the transposed turn also matched ({err})");
    }

    #[test]
    fn targets_are_those_of_the_turned_frame() {
        let norm = SceneNorm { centre: [0.1, -0.3, 1.0], scale: 2.0 };
        let rgb = image::RgbImage::from_fn(W as u32, H as u32, |u, v| image::Rgb([(u * 4) as u8, (v * 5) as u8, 77]));
        let grid = 8;
        let item = item_from_frame("f", Domain::Real, &rgb, &camera(base_pose()), grid, &norm);
        let delta = synth::perturb::euler_xyz(DVec3::new(0.1, 0.05, -0.15));
        let got = rotated(&item, delta, &norm);
        // Independent path: the frame built from the turned camera by `item_from_frame`.
        let want = item_from_frame("f", Domain::Real, &rgb, &camera(base_pose() * DMat4::from_mat3(delta)), grid, &norm);
        assert!(got.camera.c2w.abs_diff_eq(want.camera.c2w, 1e-12));
        for (a, b) in got.rays.iter().zip(&want.rays).chain(got.points.iter().zip(&want.points)).chain(got.d_cam.iter().zip(&want.d_cam)) {
            assert!((*a - *b).length() < 1e-12, "{a} vs {b}");
        }
        assert_eq!(got.image_chw.len(), item.image_chw.len());
        // The identity turn leaves the image as it was.
        let same = rotated(&item, DMat3::IDENTITY, &norm);
        assert!(same.image_chw.iter().zip(&item.image_chw).all(|(a, b)| (a - b).abs() < 1e-5));
    }

    #[test]
    fn sampling_respects_probability_and_range() {
        let mut rng = rand_pcg::Pcg64::new(3, 0);
        let jitter = RotationJitter { max_deg: 10.0, prob: 0.5 };
        let turned: Vec<DMat3> = (0..2000).filter_map(|_| jitter.sample(&mut rng)).collect();
        assert!((900..1100).contains(&turned.len()), "{} of 2000 turned", turned.len());
        // Three angles of at most 10 degrees compose to at most sqrt(3) * 10 degrees.
        let most = turned.iter().map(|d| glam::DQuat::from_mat3(d).to_axis_angle().1.to_degrees()).fold(0.0, f64::max);
        assert!(most <= 10.0 * 3f64.sqrt() + 1e-9 && most > 8.0, "largest turn {most}");
        assert!(RotationJitter { max_deg: 10.0, prob: 0.0 }.sample(&mut rng).is_none());
    }
}
