//! The ground-truth geometric representations of GRLoc (paper, Method; DESIGN.md "Geometric
//! representations"): per-patch camera rays `d_cam`, world rays `d = R d_cam` and unit-distance
//! world points `p = R d_cam + t`, and the f64 Kabsch solvers that recover the pose from them
//! (the reference the trainer's differentiable solvers are checked against).
//!
//! Patches are row-major (index `r * n + c`); patch `(r, c)` of an `H x W` image covers rows
//! `[r*H/n, (r+1)*H/n)` and columns `[c*W/n, (c+1)*W/n)` (integer division), and pixel `(u, v)`
//! has its centre at `(u + 0.5, v + 0.5)`.

use glam::{DMat3, DMat4, DVec3};
use splat::camera::Camera;

/// Pixel range `[lo, hi)` of patch `i` of `n` along a side of `len` pixels.
fn patch_range(i: u32, n: u32, len: u32) -> std::ops::Range<u32> {
    let lo = (i as u64 * len as u64 / n as u64) as u32;
    let hi = ((i as u64 + 1) * len as u64 / n as u64) as u32;
    lo..hi
}

/// `d_cam(r, c)` for every patch of an `n x n` grid, row-major: the normalised mean of the
/// unit rays `normalize(K^-1 [u + 0.5, v + 0.5, 1])` through the patch's pixel centres.
///
/// `n` must be in `1..=min(width, height)` so that every patch holds a pixel.
pub fn patch_rays_cam(camera: &Camera, n: u32) -> Vec<DVec3> {
    assert!(n >= 1 && n <= camera.width.min(camera.height), "grid {n} does not fit a {}x{} image", camera.width, camera.height);
    // Unit rays of one row of pixel centres share x/fx per column; only y changes per row.
    let xs: Vec<f64> = (0..camera.width).map(|u| (u as f64 + 0.5 - camera.cx) / camera.fx).collect();
    let mut out = Vec::with_capacity((n * n) as usize);
    for r in 0..n {
        for c in 0..n {
            let mut sum = DVec3::ZERO;
            for v in patch_range(r, n, camera.height) {
                let y = (v as f64 + 0.5 - camera.cy) / camera.fy;
                for u in patch_range(c, n, camera.width) {
                    sum += DVec3::new(xs[u as usize], y, 1.0).normalize();
                }
            }
            out.push(sum.normalize());
        }
    }
    out
}

/// World rays `R d_cam` of the camera-to-world pose `c2w`.
pub fn world_rays(c2w: &DMat4, d_cam: &[DVec3]) -> Vec<DVec3> {
    let r = DMat3::from_mat4(*c2w);
    d_cam.iter().map(|d| r * *d).collect()
}

/// Unit-distance world points `R d_cam + t` of the camera-to-world pose `c2w`.
pub fn world_points(c2w: &DMat4, d_cam: &[DVec3]) -> Vec<DVec3> {
    let r = DMat3::from_mat4(*c2w);
    let t = c2w.w_axis.truncate();
    d_cam.iter().map(|d| r * *d + t).collect()
}

/// The rotation `R` in SO(3) (det +1) minimising `sum |R src_i - dst_i|^2` (Kabsch 1976, via
/// the SVD of the cross-covariance `H = sum dst_i src_i^T = U S V^T`: `R = U diag(1, 1, s) V^T`
/// with `s = sign(det(U V^T))`, which keeps the result proper when the best orthogonal map is a
/// reflection). Repeated singular values (e.g. points symmetric about an axis) leave the optimum
/// non-unique; the SVD then returns one of the optima, still a proper rotation. Zero input gives
/// the identity.
pub fn kabsch_rotation(src: &[DVec3], dst: &[DVec3]) -> DMat3 {
    assert_eq!(src.len(), dst.len(), "Kabsch needs paired points");
    let mut h = nalgebra::Matrix3::<f64>::zeros();
    for (s, d) in src.iter().zip(dst) {
        h += nalgebra::Vector3::new(d.x, d.y, d.z) * nalgebra::RowVector3::new(s.x, s.y, s.z);
    }
    let svd = h.svd(true, true);
    let (Some(u), Some(v_t)) = (svd.u, svd.v_t) else {
        return DMat3::IDENTITY;
    };
    // No correlation at all (empty or all-zero input): every rotation is optimal.
    if svd.singular_values.max() <= 0.0 || !svd.singular_values.iter().all(|s| s.is_finite()) {
        return DMat3::IDENTITY;
    }
    let s = (u * v_t).determinant().signum();
    let r = u * nalgebra::Matrix3::from_diagonal(&nalgebra::Vector3::new(1.0, 1.0, if s == 0.0 { 1.0 } else { s })) * v_t;
    // nalgebra is column-major like glam.
    DMat3::from_cols_slice(r.as_slice())
}

/// The rigid transform `(R, t)` minimising `sum |R src_i + t - dst_i|^2`: Kabsch on the
/// centred sets, then `t = mean(dst) - R mean(src)`.
pub fn kabsch_rigid(src: &[DVec3], dst: &[DVec3]) -> (DMat3, DVec3) {
    assert_eq!(src.len(), dst.len(), "Kabsch needs paired points");
    assert!(!src.is_empty(), "Kabsch needs at least one point pair");
    let mean = |v: &[DVec3]| v.iter().copied().sum::<DVec3>() / v.len() as f64;
    let (cs, cd) = (mean(src), mean(dst));
    let s: Vec<DVec3> = src.iter().map(|p| *p - cs).collect();
    let d: Vec<DVec3> = dst.iter().map(|p| *p - cd).collect();
    let r = kabsch_rotation(&s, &d);
    (r, cd - r * cs)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn patch_ranges_tile_the_side() {
        let mut next = 0;
        for i in 0..7 {
            let r = patch_range(i, 7, 30);
            assert_eq!(r.start, next);
            assert!(!r.is_empty());
            next = r.end;
        }
        assert_eq!(next, 30);
    }

    #[test]
    fn reflection_is_not_returned() {
        // dst is src mirrored in z: the best orthogonal map is a reflection, Kabsch returns a
        // proper rotation instead.
        let src = [DVec3::X, DVec3::Y, DVec3::Z, DVec3::new(1.0, 1.0, 1.0)];
        let dst: Vec<DVec3> = src.iter().map(|p| DVec3::new(p.x, p.y, -p.z)).collect();
        let r = kabsch_rotation(&src, &dst);
        assert!((r.determinant() - 1.0).abs() < 1e-12);
    }
}
