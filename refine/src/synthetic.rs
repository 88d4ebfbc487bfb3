//! A small textured Gaussian scene with a known geometry, for tests and quick benchmarks: the
//! inside of a box-shaped room (back wall, two side walls, floor, ceiling) tiled with flat,
//! opaque Gaussians whose colours mix a smooth pattern with per-Gaussian noise, so that the
//! render has corners everywhere and a well-defined depth.

use glam::{DMat4, DQuat, DVec3};
use rand::{Rng, SeedableRng};
use splat::gaussians::{rgb_to_sh_dc, Gaussians};

/// Room half-width (x), half-height (y) and depth (z) in metres; the camera sits at the origin
/// looking down +z.
pub const ROOM: (f64, f64, f64) = (1.6, 1.2, 3.5);

/// The room tiled every `spacing` metres (SH degree 0).
pub fn room_scene(spacing: f64, seed: u64) -> Gaussians {
    let mut rng = rand_pcg::Pcg64::seed_from_u64(seed);
    let mut g = Gaussians { sh_degree: 0, ..Default::default() };
    let (hx, hy, d) = ROOM;
    let phase: [f64; 6] = std::array::from_fn(|_| rng.random_range(0.0..std::f64::consts::TAU));
    let in_plane = (0.7 * spacing).ln() as f32;
    let thin = (0.05 * spacing).ln() as f32;
    let mut push = |p: DVec3, normal_axis: usize, rng: &mut rand_pcg::Pcg64| {
        g.means.push(p.as_vec3().to_array());
        let mut s = [in_plane; 3];
        s[normal_axis] = thin;
        g.log_scales.push(s);
        g.quats.push([1.0, 0.0, 0.0, 0.0]);
        g.opacity_logits.push(5.0);
        let base = |k: usize| {
            0.5 + 0.2 * (3.1 * p.x + 1.7 * p.y + phase[k]).sin() * (2.3 * p.z - 1.3 * p.y + phase[k + 3]).cos()
        };
        let noise = rng.random_range(-0.25..0.25);
        g.sh_dc.push(std::array::from_fn(|k| rgb_to_sh_dc((base(k) + noise).clamp(0.02, 0.98) as f32)));
    };
    let steps = |a: f64, b: f64| {
        let n = ((b - a) / spacing).round() as usize;
        (0..=n).map(move |i| a + (b - a) * i as f64 / n as f64)
    };
    for x in steps(-hx, hx) {
        for y in steps(-hy, hy) {
            push(DVec3::new(x, y, d), 2, &mut rng);
        }
    }
    for z in steps(0.3, d) {
        for y in steps(-hy, hy) {
            push(DVec3::new(-hx, y, z), 0, &mut rng);
            push(DVec3::new(hx, y, z), 0, &mut rng);
        }
        for x in steps(-hx, hx) {
            push(DVec3::new(x, hy, z), 1, &mut rng);
            push(DVec3::new(x, -hy, z), 1, &mut rng);
        }
    }
    g
}

/// `c2w` moved by exactly `t_cm` centimetres (scene units / 100) in a random direction and
/// turned by exactly `r_deg` degrees about a random axis through the camera centre.
pub fn perturb_pose(c2w: &DMat4, t_cm: f64, r_deg: f64, rng: &mut impl Rng) -> DMat4 {
    let unit = |rng: &mut dyn rand::RngCore| loop {
        let v = DVec3::new(rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0));
        let n = v.length();
        if n > 1e-3 && n <= 1.0 {
            return v / n;
        }
    };
    let dir = unit(rng);
    let axis = unit(rng);
    let rot = DMat4::from_quat(DQuat::from_axis_angle(axis, r_deg.to_radians()));
    let mut out = *c2w * rot;
    out.w_axis = (c2w.w_axis.truncate() + dir * (t_cm / 100.0)).extend(1.0);
    out
}
