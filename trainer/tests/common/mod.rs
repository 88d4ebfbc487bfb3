//! Shared by the training-path tests: random images at random poses as training items.
use glam::{DMat4, DQuat, DVec3};
use rand::{Rng, SeedableRng};
use splat::camera::Camera;
use synth::shard::Domain;
use trainer::data::{self, Item, SceneNorm};

/// Image side (square) and patch grid of the test items.
pub const SIZE: usize = 32;
pub const GRID: usize = 4;

/// `domains.len()` items with random RGB at random poses in a 1 m box (seeded), item `i` of
/// `domains[i]`, and the scene normalisation of their centres.
pub fn random_items(seed: u64, domains: &[Domain]) -> (Vec<Item>, SceneNorm) {
    let mut rng = rand_pcg::Pcg64::seed_from_u64(seed);
    let poses: Vec<DMat4> = domains
        .iter()
        .map(|_| {
            let q = DQuat::from_euler(glam::EulerRot::YXZ, rng.random_range(-0.6..0.6), rng.random_range(-0.2..0.2), rng.random_range(-0.1..0.1));
            DMat4::from_rotation_translation(q, DVec3::new(rng.random_range(-0.5..0.5), rng.random_range(-0.2..0.2), rng.random_range(-0.5..0.5)))
        })
        .collect();
    let norm = SceneNorm::from_centres(poses.iter().map(|p| p.w_axis.truncate()));
    let items = poses
        .iter()
        .zip(domains)
        .enumerate()
        .map(|(i, (c2w, domain))| {
            let rgb = image::RgbImage::from_fn(SIZE as u32, SIZE as u32, |_, _| image::Rgb([rng.random(), rng.random(), rng.random()]));
            let camera = Camera { c2w: *c2w, fx: 30.0, fy: 30.0, cx: 16.0, cy: 16.0, width: SIZE as u32, height: SIZE as u32 };
            data::item_from_frame(&format!("f{i}"), *domain, &rgb, &camera, GRID, &norm)
        })
        .collect();
    (items, norm)
}
