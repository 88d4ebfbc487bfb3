//! Pose error split into the ground-truth camera's own axes (OpenCV: x right, y down, z forward),
//! and the coupling of a sideways slide with a yaw.
//!
//! A localiser that confuses a slide with a turn (a view from `x` cm to the right looks much like
//! one turned by `yaw` degrees, when what it sees is far) shows it here: the signed yaw error and
//! the signed sideways error are correlated, and the least-squares slope of one against the other
//! is the distance of the point the camera pivots about ([`AxisSummary::yaw_pivot_m`]).
//!
//! - Rotation: the rotation vector of `R_gt^T R_est` (the estimate as seen from the true camera),
//!   in degrees. Its x part is pitch, y yaw and z roll; its length is DESIGN.md's rotation error.
//! - Translation: `R_gt^T (c_est - c_gt)` in cm, the centre's error in the true camera's axes;
//!   its length is DESIGN.md's translation error.

use glam::{DMat3, DMat4, DQuat, DVec3};
use serde::{Deserialize, Serialize};

use crate::poses::{median, PosesFile};

/// One pose's error in the true camera's axes.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AxisError {
    /// Rotation vector of `R_gt^T R_est`, degrees: (pitch, yaw, roll).
    pub rot_deg: DVec3,
    /// `R_gt^T (c_est - c_gt)`, cm: (right, down, forward).
    pub t_cm: DVec3,
}

/// The error of `est` against `gt` (both camera-to-world) in `gt`'s camera axes.
pub fn axis_error(est: &DMat4, gt: &DMat4) -> AxisError {
    let (re, rg) = (DMat3::from_mat4(*est), DMat3::from_mat4(*gt));
    let mut q = DQuat::from_mat3(&(rg.transpose() * re)).normalize();
    // q and -q are one rotation; w >= 0 picks the angle in [0, pi].
    if q.w < 0.0 {
        q = -q;
    }
    let (axis, angle) = q.to_axis_angle();
    let rot_deg = if angle > 0.0 { axis * angle.to_degrees() } else { DVec3::ZERO };
    let t_cm = rg.transpose() * (est.w_axis.truncate() - gt.w_axis.truncate()) * 100.0;
    AxisError { rot_deg, t_cm }
}

/// Medians of the per-axis errors and the slide-yaw coupling of a set of poses.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct AxisSummary {
    pub n: usize,
    /// Medians of |pitch|, |yaw|, |roll|, degrees.
    pub median_abs_pitch_deg: f64,
    pub median_abs_yaw_deg: f64,
    pub median_abs_roll_deg: f64,
    /// Medians of |right|, |down|, |forward| centre error, cm.
    pub median_abs_x_cm: f64,
    pub median_abs_y_cm: f64,
    pub median_abs_z_cm: f64,
    /// Pearson correlation of the signed yaw with the signed sideways (x) error; NaN when either
    /// does not vary.
    pub yaw_x_corr: f64,
    /// Distance in front of the camera (m) of the point that the errors turn it about: from the
    /// least-squares slope `k` (cm per degree) of sideways error on yaw, `-k * 180 / pi / 100`.
    /// A camera orbiting a point `D` m ahead slides `-D` m per radian of yaw (a positive yaw
    /// turns the view to the right, so keeping the point in view means sliding left). NaN when
    /// the yaw does not vary.
    pub yaw_pivot_m: f64,
}

/// Pearson correlation and least-squares slope of `y` on `x` (both NaN when `x` does not vary;
/// the correlation is NaN when `y` does not vary either).
fn correlation_and_slope(x: &[f64], y: &[f64]) -> (f64, f64) {
    let n = x.len() as f64;
    let (mx, my) = (x.iter().sum::<f64>() / n, y.iter().sum::<f64>() / n);
    let sxy: f64 = x.iter().zip(y).map(|(a, b)| (a - mx) * (b - my)).sum();
    let sxx: f64 = x.iter().map(|a| (a - mx).powi(2)).sum();
    let syy: f64 = y.iter().map(|b| (b - my).powi(2)).sum();
    if sxx == 0.0 {
        return (f64::NAN, f64::NAN);
    }
    let corr = if syy == 0.0 { f64::NAN } else { sxy / (sxx * syy).sqrt() };
    (corr, sxy / sxx)
}

/// Summary of `errors` (NaN medians and coupling when empty).
pub fn summarize_axes(errors: &[AxisError]) -> AxisSummary {
    let part = |f: fn(&AxisError) -> f64| errors.iter().map(f).collect::<Vec<f64>>();
    let abs_median = |f: fn(&AxisError) -> f64| median(&part(f).iter().map(|v| v.abs()).collect::<Vec<_>>());
    let (yaw_x_corr, slope_cm_per_deg) = if errors.is_empty() {
        (f64::NAN, f64::NAN)
    } else {
        correlation_and_slope(&part(|e| e.rot_deg.y), &part(|e| e.t_cm.x))
    };
    AxisSummary {
        n: errors.len(),
        median_abs_pitch_deg: abs_median(|e| e.rot_deg.x),
        median_abs_yaw_deg: abs_median(|e| e.rot_deg.y),
        median_abs_roll_deg: abs_median(|e| e.rot_deg.z),
        median_abs_x_cm: abs_median(|e| e.t_cm.x),
        median_abs_y_cm: abs_median(|e| e.t_cm.y),
        median_abs_z_cm: abs_median(|e| e.t_cm.z),
        yaw_x_corr,
        yaw_pivot_m: -slope_cm_per_deg * 180.0 / std::f64::consts::PI / 100.0,
    }
}

impl PosesFile {
    /// [`axis_error`] of every entry with a ground truth (entries without one are skipped).
    pub fn axis_errors(&self) -> Vec<AxisError> {
        self.poses.iter().filter_map(|p| p.gt_c2w.as_ref().map(|gt| axis_error(&p.c2w, gt))).collect()
    }
}

/// A markdown table, one row per method:
/// `| method | n | pitch deg | yaw deg | roll deg | x cm | y cm | z cm | corr(yaw, x) | pivot m |`
/// (medians of the absolute errors; the coupling as [`AxisSummary`]).
pub fn format_axes_table(rows: &[(&str, &AxisSummary)]) -> String {
    let mut s = String::from("| method | n | pitch deg | yaw deg | roll deg | x (right) cm | y (down) cm | z (fwd) cm | corr(yaw, x) | pivot m |\n");
    s.push_str("|---|---|---|---|---|---|---|---|---|---|\n");
    for (name, a) in rows {
        s.push_str(&format!(
            "| {name} | {} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} |\n",
            a.n,
            a.median_abs_pitch_deg,
            a.median_abs_yaw_deg,
            a.median_abs_roll_deg,
            a.median_abs_x_cm,
            a.median_abs_y_cm,
            a.median_abs_z_cm,
            a.yaw_x_corr,
            a.yaw_pivot_m
        ));
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::poses::pose_error;

    fn pose(r: DMat3, c: DVec3) -> DMat4 {
        DMat4::from_cols(r.x_axis.extend(0.0), r.y_axis.extend(0.0), r.z_axis.extend(0.0), c.extend(1.0))
    }

    /// A tilted camera away from the origin, so that world and camera axes differ.
    fn gt() -> DMat4 {
        pose(DMat3::from_euler(glam::EulerRot::YXZ, 0.7, -0.3, 0.2), DVec3::new(1.5, -0.4, 2.0))
    }

    #[test]
    fn a_turn_about_one_camera_axis_lands_on_that_axis_with_its_sign() {
        let g = gt();
        let rg = DMat3::from_mat4(g);
        let theta = 7.0f64;
        let cases = [(DMat3::from_rotation_x(theta.to_radians()), 0), (DMat3::from_rotation_y(theta.to_radians()), 1), (DMat3::from_rotation_z(-theta.to_radians()), 2)];
        for (turn, axis) in cases {
            let e = axis_error(&pose(rg * turn, g.w_axis.truncate()), &g);
            let mut want = DVec3::ZERO;
            want[axis] = if axis == 2 { -theta } else { theta };
            assert!((e.rot_deg - want).length() < 1e-9, "axis {axis}: {:?}", e.rot_deg);
            assert!(e.t_cm.length() < 1e-9);
        }
    }

    #[test]
    fn a_step_in_camera_axes_is_read_back_in_cm() {
        let g = gt();
        let rg = DMat3::from_mat4(g);
        let step_m = DVec3::new(0.12, -0.05, 0.3);
        let e = axis_error(&pose(rg, g.w_axis.truncate() + rg * step_m), &g);
        assert!((e.t_cm - step_m * 100.0).length() < 1e-9, "{:?}", e.t_cm);
        assert!(e.rot_deg.length() < 1e-9);
    }

    #[test]
    fn the_lengths_are_design_md_errors_for_random_poses() {
        let mut s = 1u64;
        let mut rnd = move || {
            s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            ((s >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
        };
        for _ in 0..200 {
            let r = |rnd: &mut dyn FnMut() -> f64| DMat3::from_euler(glam::EulerRot::ZYX, 3.0 * rnd(), 1.5 * rnd(), 3.0 * rnd());
            let est = pose(r(&mut rnd), DVec3::new(rnd(), rnd(), rnd()));
            let g = pose(r(&mut rnd), DVec3::new(rnd(), rnd(), rnd()));
            let (t_cm, r_deg) = pose_error(&est, &g);
            let e = axis_error(&est, &g);
            assert!((e.t_cm.length() - t_cm).abs() < 1e-9);
            // acos loses digits near 0 and 180 deg; the rotation vector does not.
            assert!((e.rot_deg.length() - r_deg).abs() < 1e-5, "{} against {r_deg}", e.rot_deg.length());
        }
    }

    #[test]
    fn an_orbit_about_a_point_ahead_gives_its_distance_and_a_negative_coupling() {
        // Estimates on a circle of radius D about the point D m ahead of the true camera, each
        // turned to keep that point centred: yaw phi, centre D (-sin phi, 0, 1 - cos phi).
        let g = gt();
        let rg = DMat3::from_mat4(g);
        let d = 2.5;
        let phis: Vec<f64> = (-10..=10).map(|i| (i as f64 * 0.4).to_radians()).collect();
        let errors: Vec<AxisError> = phis
            .iter()
            .map(|&phi| {
                let c = g.w_axis.truncate() + rg * (d * DVec3::new(-phi.sin(), 0.0, 1.0 - phi.cos()));
                axis_error(&pose(rg * DMat3::from_rotation_y(phi), c), &g)
            })
            .collect();
        let a = summarize_axes(&errors);
        assert_eq!(a.n, 21);
        assert!(a.yaw_x_corr < -0.9999, "{}", a.yaw_x_corr);
        // sin(phi) against phi over +-4 deg: the slope is D within 0.1 %.
        assert!((a.yaw_pivot_m - d).abs() < 1e-3 * d, "{}", a.yaw_pivot_m);
        let mut abs_deg: Vec<f64> = phis.iter().map(|p| p.to_degrees().abs()).collect();
        abs_deg.sort_by(f64::total_cmp);
        assert!((a.median_abs_yaw_deg - abs_deg[10]).abs() < 1e-9);
        assert!(a.median_abs_pitch_deg < 1e-9 && a.median_abs_roll_deg < 1e-9 && a.median_abs_y_cm < 1e-9);
    }

    #[test]
    fn no_yaw_variation_gives_nan_coupling_not_a_number_that_means_nothing() {
        let g = gt();
        let a = summarize_axes(&[axis_error(&g, &g), axis_error(&g, &g)]);
        assert!(a.yaw_x_corr.is_nan() && a.yaw_pivot_m.is_nan());
        assert_eq!(a.median_abs_yaw_deg, 0.0);
        let empty = summarize_axes(&[]);
        assert_eq!(empty.n, 0);
        assert!(empty.median_abs_x_cm.is_nan() && empty.yaw_x_corr.is_nan());
    }
}
