//! How well a set of trained-on cameras covers a query pose: the trained-on camera nearest to
//! it, with distance measured as the field's recall thresholds pair centimetres and degrees
//! (5 cm / 5 deg, 10 cm / 10 deg). Its pose, taken as an estimate, is what a perfect
//! retrieval of the training set would score: an oracle (it is chosen with the ground truth),
//! the floor below which a regressor has learned more than where its training views stood,
//! and above which it has not even learned that.
use glam::DMat4;

use crate::poses::pose_error;

/// Centimetres that count as one degree: the pairing of DESIGN.md's thresholds (2 cm / 2 deg,
/// 5 cm / 5 deg, 10 cm / 10 deg), so that a camera within radius `r` is within `r` cm and `r`
/// deg, and recall at `r` cm / `r` deg of the oracle is the share of queries within radius `r`.
pub const CM_PER_DEG: f64 = 1.0;

/// The trained-on camera nearest to a query.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct Nearest {
    /// Index into the cameras searched.
    pub index: usize,
    /// Its centre's distance (cm) and rotation angle (deg) to the query.
    pub t_cm: f64,
    pub r_deg: f64,
}

impl Nearest {
    /// `max(t_cm, r_deg * CM_PER_DEG)`: the smallest cm/deg threshold the camera is within.
    pub fn radius(&self) -> f64 {
        self.t_cm.max(self.r_deg * CM_PER_DEG)
    }
}

/// The camera of `cameras_c2w` (`[n]` camera-to-world) with the smallest [`Nearest::radius`]
/// to `query_c2w`; `None` when there are none. Ties go to the first.
pub fn nearest_camera(query_c2w: &DMat4, cameras_c2w: &[DMat4]) -> Option<Nearest> {
    cameras_c2w
        .iter()
        .enumerate()
        .map(|(index, c)| {
            let (t_cm, r_deg) = pose_error(c, query_c2w);
            Nearest { index, t_cm, r_deg }
        })
        .min_by(|a, b| a.radius().total_cmp(&b.radius()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::{DQuat, DVec3};

    fn pose(axis: DVec3, deg: f64, t: DVec3) -> DMat4 {
        DMat4::from_rotation_translation(DQuat::from_axis_angle(axis.normalize(), deg.to_radians()), t)
    }

    #[test]
    fn the_nearest_camera_is_the_one_within_the_smallest_cm_deg_threshold() {
        let q = pose(DVec3::Z, 30.0, DVec3::new(1.0, 2.0, 3.0));
        let cams = [
            // 3 cm off, same rotation: radius 3.
            pose(DVec3::Z, 30.0, DVec3::new(1.03, 2.0, 3.0)),
            // same centre, 2 deg about another axis composed on top: radius 2.
            q * DMat4::from_axis_angle(DVec3::X, 2f64.to_radians()),
            // 1 cm off but 40 deg turned: radius 40, although its centre is the nearest.
            pose(DVec3::Z, 70.0, DVec3::new(1.0, 2.01, 3.0)),
        ];
        let n = nearest_camera(&q, &cams).unwrap();
        assert_eq!(n.index, 1);
        assert!(n.t_cm < 1e-9 && (n.r_deg - 2.0).abs() < 1e-9, "{n:?}");
        assert!((n.radius() - 2.0).abs() < 1e-9);
        let only_first = nearest_camera(&q, &cams[..1]).unwrap();
        assert!((only_first.t_cm - 3.0).abs() < 1e-9 && only_first.r_deg < 1e-6, "{only_first:?}");
        assert!(nearest_camera(&q, &[]).is_none());
    }
}
