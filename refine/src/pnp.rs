//! PnP-RANSAC and a least-squares polish on the inliers.
//!
//! Hypotheses: `kornia-3d`'s `solve_pnp_ransac` with the AP3P minimal solver (Ke & Roumeliotis
//! 2017) and its EPnP refit on the consensus set (f32). Polish: Levenberg-Marquardt in f64 on
//! the reprojection error of the inliers over a left-multiplied twist of the world-to-camera
//! transform, Huber-weighted (IRLS), then the inliers are re-selected at the RANSAC threshold
//! with the polished pose and polished once more.

use glam::{DMat3, DMat4, DQuat, DVec2, DVec3};
use kornia_3d::pnp::ransac::{solve_pnp_ransac, RansacParams};
use kornia_3d::pnp::{AP3PParams, PnPMethod};
use kornia_algebra::{Mat3AF32, Vec2F32, Vec3AF32};
use splat::camera::Camera;

/// PnP settings.
#[derive(Clone, Debug, PartialEq)]
pub struct PnpConfig {
    /// RANSAC inlier threshold (px). Sub-pixel LK tracks on a render vs a photograph scatter
    /// by ~0.5-1 px; 2 px keeps them and rejects wrong tracks.
    pub reproj_px: f32,
    /// RANSAC iterations (upper bound; kornia stops early at `confidence`).
    pub iterations: usize,
    pub confidence: f32,
    /// Fewest inliers for a pose to be accepted (RAP_ref and most PnP-based refiners use a few
    /// dozen; 20 is where a 6-DoF fit is still over-determined tenfold).
    pub min_inliers: usize,
    /// LM iterations of the polish.
    pub polish_iterations: usize,
    /// Huber threshold of the polish (px).
    pub huber_px: f64,
    pub seed: u64,
}

impl Default for PnpConfig {
    fn default() -> Self {
        PnpConfig {
            reproj_px: 2.0,
            iterations: 1000,
            confidence: 0.999,
            min_inliers: 20,
            polish_iterations: 20,
            huber_px: 1.0,
            seed: 0,
        }
    }
}

/// A solved pose.
#[derive(Clone, Debug, PartialEq)]
pub struct PnpSolution {
    /// World-to-camera and camera-to-world of the solution.
    pub w2c: DMat4,
    pub c2w: DMat4,
    /// Indices of the inlier correspondences.
    pub inliers: Vec<usize>,
    /// RMS reprojection error over the inliers (px).
    pub rmse_px: f64,
}

/// Why no pose came out.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum PnpFailure {
    #[error("{found} correspondences, fewer than the {min} needed")]
    TooFewMatches { found: usize, min: usize },
    #[error("PnP-RANSAC failed: {0}")]
    Ransac(String),
    #[error("{found} inliers, fewer than the {min} needed")]
    TooFewInliers { found: usize, min: usize },
}

fn project(w2c: &DMat4, cam: &Camera, x: DVec3) -> Option<DVec2> {
    let p = w2c.transform_point3(x);
    (p.z > MIN_DEPTH).then(|| DVec2::new(cam.fx * p.x / p.z + cam.cx, cam.fy * p.y / p.z + cam.cy))
}

fn residual(w2c: &DMat4, cam: &Camera, x: DVec3, q: DVec2) -> f64 {
    project(w2c, cam, x).map_or(f64::INFINITY, |p| (p - q).length())
}

/// `exp(xi) * w2c` for a twist `xi = (omega, nu)` (rotation vector, translation), applied on the
/// left (camera frame).
pub fn apply_twist(w2c: &DMat4, omega: DVec3, nu: DVec3) -> DMat4 {
    DMat4::from_rotation_translation(DQuat::from_scaled_axis(omega), nu) * *w2c
}

/// Rigid inverse of a pose matrix.
pub fn rigid_inverse(m: &DMat4) -> DMat4 {
    let r = DMat3::from_mat4(*m);
    let t = m.w_axis.truncate();
    let rt = r.transpose();
    let mut out = DMat4::from_mat3(rt);
    out.w_axis = (-(rt * t)).extend(1.0);
    out
}

/// Re-orthonormalises the rotation block (polar decomposition by quaternion round trip).
fn orthonormal(m: &DMat4) -> DMat4 {
    let q = DQuat::from_mat3(&DMat3::from_mat4(*m)).normalize();
    DMat4::from_rotation_translation(q, m.w_axis.truncate())
}

// Row operations read one row while writing another: indices are the clear way to write them.
#[allow(clippy::needless_range_loop)]
fn solve6(a: &[[f64; 6]; 6], b: &[f64; 6]) -> Option<[f64; 6]> {
    // Gaussian elimination with partial pivoting.
    let mut m = [[0.0f64; 7]; 6];
    for i in 0..6 {
        m[i][..6].copy_from_slice(&a[i]);
        m[i][6] = b[i];
    }
    for col in 0..6 {
        let piv = (col..6).max_by(|&i, &j| m[i][col].abs().total_cmp(&m[j][col].abs()))?;
        if m[piv][col].abs() < 1e-300 {
            return None;
        }
        m.swap(col, piv);
        for row in 0..6 {
            if row != col {
                let f = m[row][col] / m[col][col];
                for k in col..7 {
                    m[row][k] -= f * m[col][k];
                }
            }
        }
    }
    Some(std::array::from_fn(|i| m[i][6] / m[i][i]))
}

/// Huber-weighted cost of the reprojection errors.
fn robust_cost(w2c: &DMat4, cam: &Camera, world: &[DVec3], image: &[DVec2], idx: &[usize], k: f64) -> f64 {
    idx.iter()
        .map(|&i| {
            let r = residual(w2c, cam, world[i], image[i]);
            if r <= k {
                0.5 * r * r
            } else {
                k * (r - 0.5 * k)
            }
        })
        .sum()
}

/// Initial LM damping (Marquardt 1963; Numerical Recipes' `mrqmin` starts at 0.001).
const LM_LAMBDA_INIT: f64 = 1e-3;
/// Damping factor after an accepted step: milder than Numerical Recipes' 0.1, so that one
/// lucky step does not turn the next into a Gauss-Newton jump.
const LM_LAMBDA_DECREASE: f64 = 0.3;
/// Damping factor after a rejected step (Numerical Recipes' `mrqmin`).
const LM_LAMBDA_INCREASE: f64 = 10.0;
/// Smallest damping kept after accepted steps.
const LM_LAMBDA_MIN: f64 = 1e-9;
/// Rejected steps tried (each with 10x the damping) before an iteration gives up.
const LM_TRIES: usize = 10;
/// Floor of a Hessian diagonal entry in the damping term (`lambda * max(H_ii, floor)`), so
/// that a direction the points do not constrain is still damped.
const LM_DIAGONAL_FLOOR: f64 = 1e-9;
/// A step whose squared norm is below this has converged.
const LM_CONVERGED_STEP_SQ: f64 = 1e-20;
/// Points nearer the camera plane than this (scene units) are left out of the normal equations.
const MIN_DEPTH: f64 = 1e-6;

/// Levenberg-Marquardt on the reprojection error of the points `idx` (Huber IRLS weights).
pub fn polish(w2c: &DMat4, cam: &Camera, world: &[DVec3], image: &[DVec2], idx: &[usize], cfg: &PnpConfig) -> DMat4 {
    let k = cfg.huber_px;
    let mut pose = *w2c;
    let mut cost = robust_cost(&pose, cam, world, image, idx, k);
    let mut lambda = LM_LAMBDA_INIT;
    for _ in 0..cfg.polish_iterations {
        let (h, g) = normal_equations(&pose, cam, world, image, idx, k);
        let mut improved = false;
        for _ in 0..LM_TRIES {
            let mut hd = h;
            for (c, row) in hd.iter_mut().enumerate() {
                row[c] += lambda * h[c][c].max(LM_DIAGONAL_FLOOR);
            }
            let Some(step) = solve6(&hd, &g.map(|v| -v)) else { break };
            let cand = orthonormal(&apply_twist(&pose, DVec3::new(step[0], step[1], step[2]), DVec3::new(step[3], step[4], step[5])));
            let c = robust_cost(&cand, cam, world, image, idx, k);
            if c < cost {
                let small = step.iter().map(|v| v * v).sum::<f64>() < LM_CONVERGED_STEP_SQ;
                pose = cand;
                cost = c;
                lambda = (lambda * LM_LAMBDA_DECREASE).max(LM_LAMBDA_MIN);
                improved = !small;
                break;
            }
            lambda *= LM_LAMBDA_INCREASE;
        }
        if !improved {
            break;
        }
    }
    pose
}

/// The Huber-weighted Gauss-Newton system `(J^T W J, J^T W r)` of the reprojection errors of
/// the points `idx` at `pose`, over a left-multiplied twist (omega, nu).
fn normal_equations(pose: &DMat4, cam: &Camera, world: &[DVec3], image: &[DVec2], idx: &[usize], k: f64) -> ([[f64; 6]; 6], [f64; 6]) {
    let mut h = [[0.0f64; 6]; 6];
    let mut g = [0.0f64; 6];
    for &i in idx {
        let p = pose.transform_point3(world[i]);
        if p.z <= MIN_DEPTH {
            continue;
        }
        let (j, r) = reprojection_jacobian(cam, p, image[i]);
        let n = r.length();
        let w = if n <= k { 1.0 } else { k / n };
        let rr = [r.x, r.y];
        for a in 0..2 {
            for c in 0..6 {
                g[c] += w * j[a][c] * rr[a];
                for d in 0..6 {
                    h[c][d] += w * j[a][c] * j[a][d];
                }
            }
        }
    }
    (h, g)
}

/// The residual `project(p) - observed` (px) of the camera-frame point `p` and its 2x6
/// Jacobian with respect to a left-multiplied twist (omega, nu) of the pose.
fn reprojection_jacobian(cam: &Camera, p: DVec3, observed: DVec2) -> ([[f64; 6]; 2], DVec2) {
    let (iz, iz2) = (1.0 / p.z, 1.0 / (p.z * p.z));
    let proj = DVec2::new(cam.fx * p.x * iz + cam.cx, cam.fy * p.y * iz + cam.cy);
    // d proj / d p_cam.
    let jp = [[cam.fx * iz, 0.0, -cam.fx * p.x * iz2], [0.0, cam.fy * iz, -cam.fy * p.y * iz2]];
    // d p_cam / d (omega, nu) = [-[p]x | I].
    let dp: [[f64; 6]; 3] = [
        [0.0, p.z, -p.y, 1.0, 0.0, 0.0],
        [-p.z, 0.0, p.x, 0.0, 1.0, 0.0],
        [p.y, -p.x, 0.0, 0.0, 0.0, 1.0],
    ];
    let mut j = [[0.0f64; 6]; 2];
    for a in 0..2 {
        for c in 0..6 {
            j[a][c] = (0..3).map(|b| jp[a][b] * dp[b][c]).sum();
        }
    }
    (j, proj - observed)
}

fn inliers_of(w2c: &DMat4, cam: &Camera, world: &[DVec3], image: &[DVec2], px: f64) -> Vec<usize> {
    (0..world.len()).filter(|&i| residual(w2c, cam, world[i], image[i]) <= px).collect()
}

/// The floor under [`PnpConfig::min_inliers`]: 6 matches give 12 equations for the pose's 6
/// unknowns, so even the smallest accepted set over-determines it twice.
const MIN_CORRESPONDENCES: usize = 6;
/// Polish, re-select the inliers, and polish again on them (the module's doc).
const POLISH_ROUNDS: usize = 2;

/// PnP-RANSAC on `world` ↔ `image` (K's continuous pixel coordinates) for the intrinsics of
/// `cam` (its pose is ignored), then the polish.
pub fn solve(world: &[DVec3], image: &[DVec2], cam: &Camera, cfg: &PnpConfig) -> Result<PnpSolution, PnpFailure> {
    assert_eq!(world.len(), image.len());
    let min = cfg.min_inliers.max(MIN_CORRESPONDENCES);
    if world.len() < min {
        return Err(PnpFailure::TooFewMatches { found: world.len(), min });
    }
    let (mut w2c, mut inliers) = ransac(world, image, cam, cfg)?;
    if inliers.len() < min {
        return Err(PnpFailure::TooFewInliers { found: inliers.len(), min });
    }
    for _ in 0..POLISH_ROUNDS {
        w2c = polish(&w2c, cam, world, image, &inliers, cfg);
        inliers = inliers_of(&w2c, cam, world, image, cfg.reproj_px as f64);
        if inliers.len() < min {
            return Err(PnpFailure::TooFewInliers { found: inliers.len(), min });
        }
    }
    let rmse_px = (inliers.iter().map(|&i| residual(&w2c, cam, world[i], image[i]).powi(2)).sum::<f64>() / inliers.len() as f64).sqrt();
    Ok(PnpSolution { w2c, c2w: rigid_inverse(&w2c), inliers, rmse_px })
}

/// kornia's PnP-RANSAC (in f32): the world-to-camera pose and its consensus set.
fn ransac(world: &[DVec3], image: &[DVec2], cam: &Camera, cfg: &PnpConfig) -> Result<(DMat4, Vec<usize>), PnpFailure> {
    // Centred world points keep sub-millimetre precision in f32 far from the origin.
    let centre = world.iter().copied().sum::<DVec3>() / world.len() as f64;
    let w32: Vec<Vec3AF32> = world
        .iter()
        .map(|p| {
            let c = *p - centre;
            Vec3AF32::new(c.x as f32, c.y as f32, c.z as f32)
        })
        .collect();
    let i32s: Vec<Vec2F32> = image.iter().map(|q| Vec2F32::new(q.x as f32, q.y as f32)).collect();
    let k = Mat3AF32::from_cols_array(&[
        cam.fx as f32, 0.0, 0.0, //
        0.0, cam.fy as f32, 0.0, //
        cam.cx as f32, cam.cy as f32, 1.0,
    ]);
    let params = RansacParams {
        max_iterations: cfg.iterations,
        reproj_threshold_px: cfg.reproj_px,
        confidence: cfg.confidence,
        random_seed: Some(cfg.seed),
        refine: true,
        sprt: None,
    };
    let res = solve_pnp_ransac(&w32, &i32s, &k, None, PnPMethod::AP3P(AP3PParams { pick_lowest_rmse: true }), &params)
        .map_err(|e| PnpFailure::Ransac(e.to_string()))?;
    let rot = DMat3::from_cols_array(&res.pose.rotation.0.to_cols_array().map(|v| v as f64));
    let t = &res.pose.translation;
    let t_centred = DVec3::new(t.x as f64, t.y as f64, t.z as f64);
    // x_cam = R (X - c) + t  =>  translation t - R c.
    let mut w2c = orthonormal(&DMat4::from_mat3(rot));
    w2c.w_axis = (t_centred - DMat3::from_mat4(w2c) * centre).extend(1.0);
    Ok((w2c, res.inliers))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The polish's Jacobian against central differences of the projection under
    /// [`apply_twist`], one twist coordinate at a time.
    #[test]
    fn reprojection_jacobian_matches_finite_differences_of_a_twist() {
        let c2w = DMat4::from_rotation_translation(DQuat::from_axis_angle(DVec3::new(0.3, 1.0, -0.2).normalize(), 0.4), DVec3::new(0.5, -0.3, 1.2));
        let cam = Camera { c2w, fx: 262.5, fy: 250.0, cx: 160.0, cy: 120.0, width: 320, height: 240 };
        let w2c = rigid_inverse(&c2w);
        let observed = DVec2::new(150.0, 131.0);
        let h = 1e-6;
        for x_cam in [DVec3::new(0.3, -0.2, 2.0), DVec3::new(-1.1, 0.7, 0.8), DVec3::new(0.05, 0.4, 5.0)] {
            let x = c2w.transform_point3(x_cam);
            let (j, r) = reprojection_jacobian(&cam, w2c.transform_point3(x), observed);
            assert!((r - (project(&w2c, &cam, x).unwrap() - observed)).length() < 1e-9);
            for c in 0..6 {
                let moved = |sign: f64| {
                    let mut xi = [0.0; 6];
                    xi[c] = sign * h;
                    let pose = apply_twist(&w2c, DVec3::new(xi[0], xi[1], xi[2]), DVec3::new(xi[3], xi[4], xi[5]));
                    project(&pose, &cam, x).unwrap()
                };
                let fd = (moved(1.0) - moved(-1.0)) / (2.0 * h);
                let scale = fd.length().max(1.0);
                assert!((fd.x - j[0][c]).abs() < 1e-5 * scale, "point {x_cam}, column {c}: x {} vs {}", fd.x, j[0][c]);
                assert!((fd.y - j[1][c]).abs() < 1e-5 * scale, "point {x_cam}, column {c}: y {} vs {}", fd.y, j[1][c]);
            }
        }
    }
}
