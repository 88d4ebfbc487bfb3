//! Novel-view poses as RAP samples them (DESIGN.md "Synthetic views and shards"): a training
//! pose, per-axis uniform translation noise in world metres, three uniform angles (rotations
//! about the camera's own x, y and z axes, composed `Rx Ry Rz` and applied on the right of the
//! camera-to-world rotation, so the noise is in the camera frame), and the camera centre
//! clamped to the training cameras' box padded by `d_max`.
//!
//! Sampling is seeded ([`rand_pcg::Pcg64`]) and sequential: view `i` is the same whatever part
//! of the set a machine renders, because every part draws the whole list and keeps its share.

use glam::{DMat3, DMat4, DVec3};
use rand::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};

use crate::dataset::{Bounds, Layout};

/// Perturbation ranges: translation `U(-trans_m, trans_m)` per axis, rotation `U(-rot_deg,
/// rot_deg)` per axis, centres clamped to the training box padded by `d_max_m`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct PerturbConfig {
    pub trans_m: f64,
    pub rot_deg: f64,
    pub d_max_m: f64,
}

impl PerturbConfig {
    /// RAP's 7-Scenes setting (DESIGN.md): +-0.2 m, +-10 deg, d_max 0.2 m.
    pub const SEVEN_SCENES: PerturbConfig = PerturbConfig { trans_m: 0.2, rot_deg: 10.0, d_max_m: 0.2 };
    /// RAP's Cambridge Landmarks setting (DESIGN.md): +-1.5 m, +-4 deg, d_max 1 m.
    pub const CAMBRIDGE: PerturbConfig = PerturbConfig { trans_m: 1.5, rot_deg: 4.0, d_max_m: 1.0 };

    /// The default for a layout; the procedural scene is in the 7-Scenes layout and room size. A
    /// COLMAP model's scale is whatever it was made with, so it gets the indoor ranges and its
    /// user the `--trans`, `--rot` and `--d-max` overrides (Cambridge's for a building).
    pub fn for_layout(layout: Layout) -> PerturbConfig {
        match layout {
            Layout::SevenScenes | Layout::Procedural | Layout::Colmap => Self::SEVEN_SCENES,
            Layout::Cambridge => Self::CAMBRIDGE,
        }
    }

    /// `self` with the given overrides.
    pub fn with(self, trans_m: Option<f64>, rot_deg: Option<f64>, d_max_m: Option<f64>) -> PerturbConfig {
        PerturbConfig {
            trans_m: trans_m.unwrap_or(self.trans_m),
            rot_deg: rot_deg.unwrap_or(self.rot_deg),
            d_max_m: d_max_m.unwrap_or(self.d_max_m),
        }
    }

    pub fn validate(&self) -> Result<(), String> {
        for (name, v) in [("--trans", self.trans_m), ("--rot", self.rot_deg), ("--d-max", self.d_max_m)] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(format!("{name} = {v} must be a non-negative number"));
            }
        }
        if self.rot_deg >= 180.0 {
            return Err(format!("--rot = {} must be below 180 degrees", self.rot_deg));
        }
        Ok(())
    }
}

/// One sampled view: its pose and the training frame it was perturbed from.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PerturbedPose {
    pub c2w: DMat4,
    /// Index into the training poses it came from.
    pub source: usize,
    /// The drawn noise, before clamping: translation (m) and the three angles (deg).
    pub delta_t: DVec3,
    pub angles_deg: DVec3,
}

/// `Rx(a) Ry(b) Rz(c)`, angles in radians.
pub fn euler_xyz(a: DVec3) -> DMat3 {
    DMat3::from_rotation_x(a.x) * DMat3::from_rotation_y(a.y) * DMat3::from_rotation_z(a.z)
}

/// The clamp box of RAP: the training centres' box padded by `d_max`.
pub fn clamp_box(train: &[DMat4], cfg: &PerturbConfig) -> Option<Bounds> {
    Bounds::of_points(train.iter().map(|m| m.w_axis.truncate())).map(|b| b.padded(cfg.d_max_m))
}

/// `views` poses: view `i` perturbs training pose `i mod len` (every training pose used
/// equally often, in order) with noise drawn from one `Pcg64` seeded with `seed`.
pub fn sample_poses(train: &[DMat4], views: usize, cfg: &PerturbConfig, seed: u64) -> Vec<PerturbedPose> {
    let Some(bounds) = clamp_box(train, cfg) else { return Vec::new() };
    let mut rng = rand_pcg::Pcg64::seed_from_u64(seed);
    let mut uniform3 = |half: f64| -> DVec3 {
        let mut draw = || if half > 0.0 { rng.random_range(-half..=half) } else { 0.0 };
        DVec3::new(draw(), draw(), draw())
    };
    (0..views)
        .map(|i| {
            let source = i % train.len();
            let base = train[source];
            let delta_t = uniform3(cfg.trans_m);
            let angles_deg = uniform3(cfg.rot_deg);
            let r = DMat3::from_mat4(base) * euler_xyz(angles_deg * (std::f64::consts::PI / 180.0));
            let t = (base.w_axis.truncate() + delta_t).clamp(bounds.min, bounds.max);
            PerturbedPose { c2w: crate::dataset::pose::rigid(r, t), source, delta_t, angles_deg }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn layouts_get_rap_defaults() {
        assert_eq!(PerturbConfig::for_layout(Layout::Procedural), PerturbConfig::SEVEN_SCENES);
        assert_eq!(PerturbConfig::for_layout(Layout::Cambridge).trans_m, 1.5);
        assert!(PerturbConfig { rot_deg: f64::NAN, ..PerturbConfig::SEVEN_SCENES }.validate().is_err());
    }
}
