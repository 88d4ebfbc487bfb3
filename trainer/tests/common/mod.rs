//! Shared by the training-path tests: random images at random poses as training items.
use burn::module::{Module, ModuleVisitor, Param};
use burn::tensor::Tensor;
use glam::{DMat4, DQuat, DVec3};
use rand::{Rng, SeedableRng};
use splat::camera::Camera;
use synth::shard::Domain;
use trainer::data::{self, Item, SceneNorm};
use trainer::model::GrlocNet;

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

/// Every float parameter, flattened in visiting order.
struct Flatten(Vec<f32>);
impl ModuleVisitor for Flatten {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        self.0.extend(param.val().into_data().convert::<f32>().try_to_vec::<f32>().unwrap());
    }
}

/// A network's float parameters in visiting order, as host values.
#[allow(dead_code)] // not every test file that shares this module reads weights
pub fn flatten(net: &GrlocNet) -> Vec<f32> {
    flatten_module(net)
}

/// Any module's float parameters in visiting order, as host values.
#[allow(dead_code)]
pub fn flatten_module<M: Module>(m: &M) -> Vec<f32> {
    let mut v = Flatten(Vec::new());
    m.visit(&mut v);
    v.0
}
