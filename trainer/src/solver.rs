//! Differentiable Kabsch solvers (paper, "Deterministic Pose Solver"; DESIGN.md
//! "Geometric representations").
//!
//! * Rotation from rays: the rotation `R` in SO(3) minimising `sum_i |R d_cam_i - d_i|^2`.
//! * Rigid from points: `(R, t)` minimising `sum_i |R p_cam_i + t - p_i|^2`; the network keeps
//!   only `t` (the ray branch owns rotation).
//!
//! Both reduce to maximising `tr(R^T M)` over SO(3) with `M = sum_i dst_i src_i^T`.
//!
//! **Forward** ([`host::horn_rotation`], f64 on the host): Horn's closed-form quaternion method,
//! the eigenvector of the largest eigenvalue of a symmetric 4x4 matrix. It returns a proper
//! rotation by construction (det = +1; a reflected input gets the SO(3) optimum, which the SVD
//! solution reaches with its `diag(1, 1, det)` fix), and it is independent of the SVD reference
//! the tests compare it with (`synth::maps::kabsch_rotation`).
//!
//! **Backward**: the closed-form derivative of the orthogonal Procrustes solution. With
//! `K = R0^T M` (symmetric at the optimum) a perturbation `dM` moves the solution to
//! `R0 (I + [w]x)` with `w = (tr(K) I - K)^-1 vee(R0^T dM - dM^T R0)`. The eigenvalues of
//! `tr(K) I - K` are sums of pairs of `K`'s eigenvalues, so repeated singular values (which
//! make the SVD's own derivative divide by zero) leave it finite; only a rank-<=1 `M`, whose
//! rotation is not determined about some axis, has eigenvalues below [`TANGENT_EIGEN_FLOOR`],
//! and those directions get no gradient (a pseudo-inverse). The tensor result is
//! `R0 + R0 [w(M) - w(M).detach()]x`: its value is exactly the host solution and its gradient
//! is the derivative above, so burn's autodiff carries it back into the predictions.
use burn::tensor::{Device, Tensor, TensorData};
use glam::DMat3;

/// Relative floor on the eigenvalues of `tr(K) I - K` (relative to their absolute sum): below
/// it the rotation is undetermined about that axis (collinear or single-point input) and the
/// direction gets no gradient.
pub const TANGENT_EIGEN_FLOOR: f64 = 1e-6;

pub mod host {
    //! f64 host-side parts of the solver: the forward solution and the tangent map.
    use super::TANGENT_EIGEN_FLOOR;
    use glam::{DMat3, DQuat, DVec3};
    use nalgebra::{Matrix3, Matrix4, SymmetricEigen};

    /// `R` in SO(3) maximising `tr(R^T M)` (Horn 1987, closed-form unit quaternions).
    pub fn horn_rotation(m: &DMat3) -> DMat3 {
        // Horn's S = sum src dst^T = M^T; s[a][b] = S_ab.
        let s = |a: usize, b: usize| m.col(a)[b];
        let (sxx, sxy, sxz) = (s(0, 0), s(0, 1), s(0, 2));
        let (syx, syy, syz) = (s(1, 0), s(1, 1), s(1, 2));
        let (szx, szy, szz) = (s(2, 0), s(2, 1), s(2, 2));
        #[rustfmt::skip]
        let n = Matrix4::new(
            sxx + syy + szz, syz - szy,        szx - sxz,        sxy - syx,
            syz - szy,       sxx - syy - szz,  sxy + syx,        szx + sxz,
            szx - sxz,       sxy + syx,        -sxx + syy - szz, syz + szy,
            sxy - syx,       szx + sxz,        syz + szy,        -sxx - syy + szz,
        );
        let eig = SymmetricEigen::new(n);
        let best = eig.eigenvalues.imax();
        let q = eig.eigenvectors.column(best);
        let quat = DQuat::from_xyzw(q[1], q[2], q[3], q[0]).normalize();
        DMat3::from_quat(quat)
    }

    /// `(tr(K) I - K)^-1` with `K = sym(R0^T M)`, as a pseudo-inverse below the floor (see the
    /// module docs).
    pub fn tangent_map(r0: &DMat3, m: &DMat3) -> DMat3 {
        let k = r0.transpose() * *m;
        let k = (k + k.transpose()) * 0.5;
        let trace = k.x_axis.x + k.y_axis.y + k.z_axis.z;
        let g = DMat3::from_diagonal(DVec3::splat(trace)) - k;
        let g = Matrix3::from_column_slice(&g.to_cols_array());
        let eig = SymmetricEigen::new(g);
        let floor = TANGENT_EIGEN_FLOOR * eig.eigenvalues.abs().sum();
        let inv = eig.eigenvalues.map(|l| if l > floor { 1.0 / l } else { 0.0 });
        let a = eig.eigenvectors * Matrix3::from_diagonal(&inv) * eig.eigenvectors.transpose();
        DMat3::from_cols_slice(a.as_slice())
    }

    /// Host rigid Kabsch: `(R, t)` minimising `sum |R src + t - dst|^2`.
    pub fn rigid(src: &[DVec3], dst: &[DVec3]) -> (DMat3, DVec3) {
        let n = src.len().max(1) as f64;
        let cs = src.iter().copied().sum::<DVec3>() / n;
        let cd = dst.iter().copied().sum::<DVec3>() / n;
        let m = cross_covariance(src.iter().map(|s| *s - cs), dst.iter().map(|d| *d - cd));
        let r = horn_rotation(&m);
        (r, cd - r * cs)
    }

    /// `M = sum dst_i src_i^T`.
    pub fn cross_covariance(src: impl Iterator<Item = DVec3>, dst: impl Iterator<Item = DVec3>) -> DMat3 {
        src.zip(dst).fold(DMat3::ZERO, |acc, (s, d)| {
            acc + DMat3::from_cols(d * s.x, d * s.y, d * s.z)
        })
    }
}

/// The generators of so(3): `hat(w) = sum_k w_k E_k`, shape [3, 3, 3] row-major per k.
fn so3_generators(device: &Device) -> Tensor<3> {
    #[rustfmt::skip]
    let e: [f32; 27] = [
        0.0, 0.0, 0.0,   0.0, 0.0, -1.0,  0.0, 1.0, 0.0,
        0.0, 0.0, 1.0,   0.0, 0.0, 0.0,   -1.0, 0.0, 0.0,
        0.0, -1.0, 0.0,  1.0, 0.0, 0.0,   0.0, 0.0, 0.0,
    ];
    Tensor::from_data(TensorData::new(e.to_vec(), [3, 3, 3]), device)
}

/// Row-major [b, 3, 3] tensor of f64 matrices.
pub fn mats_to_tensor(mats: &[DMat3], device: &Device) -> Tensor<3> {
    let data: Vec<f32> = mats
        .iter()
        .flat_map(|m| {
            let r = m.transpose().to_cols_array(); // rows of m
            r.map(|v| v as f32)
        })
        .collect();
    Tensor::from_data(TensorData::new(data, [mats.len(), 3, 3]), device)
}

/// Row-major [b, 3, 3] tensor back to f64 matrices.
pub fn tensor_to_mats(t: &Tensor<3>) -> Vec<DMat3> {
    let data = crate::backend::host_f32(t.clone());
    data.chunks_exact(9)
        .map(|r| DMat3::from_cols_array(&std::array::from_fn(|i| r[i] as f64)).transpose())
        .collect()
}

/// Rotation maximising `tr(R^T M)` for each `m_b33`, differentiable in `m_b33` (module docs).
pub fn procrustes(m_b33: Tensor<3>) -> Tensor<3> {
    let device = m_b33.device();
    let [b, _, _] = m_b33.dims();
    let host_m = tensor_to_mats(&m_b33.clone().detach());
    let (r0, a): (Vec<DMat3>, Vec<DMat3>) = host_m
        .iter()
        .map(|m| {
            let r0 = host::horn_rotation(m);
            (r0, host::tangent_map(&r0, m))
        })
        .unzip();
    let r0_b33 = mats_to_tensor(&r0, &device);
    let a_b33 = mats_to_tensor(&a, &device);
    let e_k33 = so3_generators(&device);

    let x_b33 = r0_b33.clone().swap_dims(1, 2).matmul(m_b33);
    let skew_b33 = x_b33.clone() - x_b33.swap_dims(1, 2);
    // vee(W)_k = 0.5 sum_ij E_k,ij W_ij for skew W.
    let w_b3 = (skew_b33.reshape([b, 1, 9]) * e_k33.clone().reshape([1, 3, 9]))
        .sum_dim(2)
        .reshape([b, 3, 1])
        .mul_scalar(0.5);
    let omega_b31 = a_b33.matmul(w_b3);
    let omega_b31 = omega_b31.clone() - omega_b31.detach();
    let hat_b33 = (omega_b31.reshape([b, 3, 1, 1]) * e_k33.reshape([1, 3, 3, 3])).sum_dim(1).reshape([b, 3, 3]);
    r0_b33.clone() + r0_b33.matmul(hat_b33)
}

/// Rotation from rays: `R` minimising `sum |R d_cam - rays|^2` per batch element.
/// `d_cam_bn3`: canonical camera rays, `rays_bn3`: predicted world rays. Returns `R_b33`.
pub fn rotation_from_rays(d_cam_bn3: Tensor<3>, rays_bn3: Tensor<3>) -> Tensor<3> {
    procrustes(rays_bn3.swap_dims(1, 2).matmul(d_cam_bn3))
}

/// Rigid Kabsch: `(R_b33, t_b3)` minimising `sum |R p_cam + t - points|^2` per batch element.
pub fn rigid_from_points(p_cam_bn3: Tensor<3>, points_bn3: Tensor<3>) -> (Tensor<3>, Tensor<2>) {
    let [b, _, _] = p_cam_bn3.dims();
    let c_src_b13 = p_cam_bn3.clone().mean_dim(1);
    let c_dst_b13 = points_bn3.clone().mean_dim(1);
    let src = p_cam_bn3 - c_src_b13.clone();
    let dst = points_bn3 - c_dst_b13.clone();
    let r_b33 = procrustes(dst.swap_dims(1, 2).matmul(src));
    let rc_b31 = r_b33.clone().matmul(c_src_b13.swap_dims(1, 2));
    let t_b3 = c_dst_b13.reshape([b, 3]) - rc_b31.reshape([b, 3]);
    (r_b33, t_b3)
}

/// Geodesic angle (radians) between rotations, `[b]`, differentiable; the acos argument is
/// kept inside (-1, 1) by [`ACOS_MARGIN`] so the gradient stays finite at zero error.
pub fn geodesic_b(r_b33: Tensor<3>, gt_b33: Tensor<3>) -> Tensor<1> {
    let [b, _, _] = r_b33.dims();
    let trace = (r_b33 * gt_b33).sum_dim(2).sum_dim(1).reshape([b]);
    ((trace - 1.0) * 0.5).clamp(-1.0 + ACOS_MARGIN, 1.0 - ACOS_MARGIN).acos()
}

/// Margin inside [-1, 1] for the geodesic's acos, so its derivative stays finite at zero
/// error (in f32, 1 - 1e-7 rounds to 1 - 1.2e-7: a dead zone below ~0.03 degrees).
pub const ACOS_MARGIN: f32 = 1e-7;
