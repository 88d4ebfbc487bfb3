//! The Kabsch solvers against the f64 SVD reference (`synth::maps`), their gradients against
//! central finite differences of the host solution, and the degenerate inputs.
use burn::tensor::{Device, Tensor, TensorData};
use glam::{DMat3, DQuat, DVec3};
use rand::{Rng, SeedableRng};
use trainer::solver::{self, host};

fn rng() -> rand_pcg::Pcg64 {
    rand_pcg::Pcg64::seed_from_u64(11)
}

fn random_rotation(r: &mut impl Rng) -> DMat3 {
    let axis = DVec3::new(r.random_range(-1.0..1.0), r.random_range(-1.0..1.0), r.random_range(-1.0..1.0)).normalize();
    DMat3::from_quat(DQuat::from_axis_angle(axis, r.random_range(-3.1..3.1)))
}

fn max_diff(a: &DMat3, b: &DMat3) -> f64 {
    (0..3).flat_map(|c| (0..3).map(move |r| (a.col(c)[r] - b.col(c)[r]).abs())).fold(0.0, f64::max)
}

fn random_points(r: &mut impl Rng, n: usize, spread: DVec3) -> Vec<DVec3> {
    (0..n).map(|_| DVec3::new(r.random_range(-1.0..1.0), r.random_range(-1.0..1.0), r.random_range(-1.0..1.0)) * spread).collect()
}

#[test]
fn horn_matches_the_svd_reference_on_random_and_near_degenerate_inputs() {
    let mut r = rng();
    let spreads = [DVec3::ONE, DVec3::new(1.0, 1.0, 1e-3), DVec3::new(1.0, 1e-3, 1e-3), DVec3::new(1.0, 0.5, 0.0)];
    for trial in 0..200 {
        let spread = spreads[trial % spreads.len()];
        let src = random_points(&mut r, 20, spread);
        let rot = random_rotation(&mut r);
        let noise = if trial % 2 == 0 { 0.0 } else { 0.05 };
        let dst: Vec<DVec3> = src.iter().map(|p| rot * *p + random_points(&mut r, 1, DVec3::splat(noise))[0]).collect();
        let reference = synth::maps::kabsch_rotation(&src, &dst);
        let m = host::cross_covariance(src.iter().copied(), dst.iter().copied());
        let ours = host::horn_rotation(&m);
        assert!(max_diff(&ours, &reference) < 1e-5, "trial {trial} (spread {spread}): diff {}", max_diff(&ours, &reference));
        assert!((ours.determinant() - 1.0).abs() < 1e-9);
        let (rr, tr) = synth::maps::kabsch_rigid(&src, &dst);
        let (ro, to) = host::rigid(&src, &dst);
        assert!(max_diff(&ro, &rr) < 1e-5 && (to - tr).length() < 1e-5, "trial {trial} rigid");
    }
}

#[test]
fn a_reflected_input_still_gets_a_proper_rotation() {
    let mut r = rng();
    let src = random_points(&mut r, 30, DVec3::ONE);
    let mirror = DMat3::from_diagonal(DVec3::new(1.0, 1.0, -1.0));
    let dst: Vec<DVec3> = src.iter().map(|p| mirror * *p).collect();
    let m = host::cross_covariance(src.iter().copied(), dst.iter().copied());
    let ours = host::horn_rotation(&m);
    assert!((ours.determinant() - 1.0).abs() < 1e-9);
    let reference = synth::maps::kabsch_rotation(&src, &dst);
    assert!(max_diff(&ours, &reference) < 1e-5, "diff {}", max_diff(&ours, &reference));
}

fn tensor33(m: &DMat3, device: &Device) -> Tensor<3> {
    solver::mats_to_tensor(&[*m], device)
}

/// d/dM of sum(G .* R(M)) by autodiff through `procrustes`, and by central differences of
/// the f64 host solution.
fn gradients(m: &DMat3, g: &DMat3) -> (Vec<f64>, Vec<f64>) {
    let device = Device::flex().autodiff();
    let m_t = tensor33(m, &device).require_grad();
    let g_t = tensor33(g, &device);
    let loss = (solver::procrustes(m_t.clone()) * g_t).sum();
    let grads = loss.backward();
    let auto: Vec<f64> = m_t.grad(&grads).expect("gradient").into_data().convert::<f32>().try_to_vec::<f32>().unwrap().iter().map(|v| *v as f64).collect();
    let h = 1e-6;
    let objective = |m: &DMat3| {
        let r = host::horn_rotation(m);
        (0..3).map(|c| r.col(c).dot(g.col(c))).sum::<f64>()
    };
    let mut fd = Vec::with_capacity(9);
    for row in 0..3 {
        for col in 0..3 {
            let mut plus = *m;
            let mut minus = *m;
            plus.col_mut(col)[row] += h;
            minus.col_mut(col)[row] -= h;
            fd.push((objective(&plus) - objective(&minus)) / (2.0 * h));
        }
    }
    (auto, fd)
}

#[test]
fn procrustes_gradient_matches_finite_differences() {
    let mut r = rng();
    for trial in 0..30 {
        let src = random_points(&mut r, 12, DVec3::new(1.0, 0.7, 0.4));
        let rot = random_rotation(&mut r);
        let dst: Vec<DVec3> = src.iter().map(|p| rot * *p + random_points(&mut r, 1, DVec3::splat(0.1))[0]).collect();
        let m = host::cross_covariance(src.iter().copied(), dst.iter().copied());
        let g = DMat3::from_cols_array(&std::array::from_fn(|_| r.random_range(-1.0..1.0)));
        let (auto, fd) = gradients(&m, &g);
        let scale = fd.iter().fold(0.0f64, |a, v| a.max(v.abs())).max(1e-3);
        for (k, (a, f)) in auto.iter().zip(&fd).enumerate() {
            assert!((a - f).abs() < 1e-3 * scale + 1e-4, "trial {trial} entry {k}: autodiff {a} fd {f}");
        }
    }
}

#[test]
fn repeated_singular_values_and_rank_deficient_inputs_stay_finite() {
    let cases = [
        DMat3::IDENTITY,                                            // all singular values equal
        DMat3::from_diagonal(DVec3::new(2.0, 2.0, 1.0)),            // two equal
        DMat3::from_diagonal(DVec3::new(1.0, 1.0, 0.0)),            // rank 2, repeated
        DMat3::from_diagonal(DVec3::new(1.0, 0.0, 0.0)),            // rank 1: rotation undetermined
        DMat3::from_diagonal(DVec3::new(1.0, 1.0, -1.0)),           // reflection with repeats
        DMat3::ZERO,                                                // nothing at all
    ];
    let g = DMat3::from_cols_array(&[0.3, -0.2, 0.5, 0.1, 0.9, -0.4, 0.7, 0.2, -0.6]);
    for (k, m) in cases.iter().enumerate() {
        let r = host::horn_rotation(m);
        assert!((r.determinant() - 1.0).abs() < 1e-9, "case {k}: det {}", r.determinant());
        let (auto, _) = gradients(m, &g);
        assert!(auto.iter().all(|v| v.is_finite()), "case {k}: gradient {auto:?}");
    }
    // Where the derivative exists despite the repeats, it is the right one.
    for m in &cases[..3] {
        let (auto, fd) = gradients(m, &g);
        for (a, f) in auto.iter().zip(&fd) {
            assert!((a - f).abs() < 1e-3, "M = {m:?}: autodiff {a} fd {f}");
        }
    }
}

#[test]
fn solvers_recover_the_pose_from_exact_maps_and_rays_gradients_are_finite() {
    let device = Device::flex().autodiff();
    let mut r = rng();
    let (b, n) = (4, 16);
    let mut d_cam = Vec::new();
    let mut rays = Vec::new();
    let mut points = Vec::new();
    let mut truth = Vec::new();
    for _ in 0..b {
        let rot = random_rotation(&mut r);
        let t = random_points(&mut r, 1, DVec3::splat(2.0))[0];
        for _ in 0..n {
            let d = DVec3::new(r.random_range(-0.5..0.5), r.random_range(-0.4..0.4), 1.0).normalize();
            d_cam.push(d);
            rays.push(rot * d);
            points.push(rot * d + t);
        }
        truth.push((rot, t));
    }
    let to_t = |v: &[DVec3]| Tensor::<3>::from_data(TensorData::new(v.iter().flat_map(|p| [p.x as f32, p.y as f32, p.z as f32]).collect::<Vec<_>>(), [b, n, 3]), &device);
    let rays_t = to_t(&rays).require_grad();
    let r_b33 = solver::rotation_from_rays(to_t(&d_cam), rays_t.clone());
    let (_, t_b3) = solver::rigid_from_points(to_t(&d_cam), to_t(&points));
    let rs = solver::tensor_to_mats(&r_b33);
    let ts = t_b3.clone().into_data().convert::<f32>().try_to_vec::<f32>().unwrap();
    for (k, (rot, t)) in truth.iter().enumerate() {
        assert!(max_diff(&rs[k], rot) < 1e-5, "batch {k} rotation");
        let tk = DVec3::new(ts[3 * k] as f64, ts[3 * k + 1] as f64, ts[3 * k + 2] as f64);
        assert!((tk - *t).length() < 1e-4, "batch {k} translation {tk} vs {t}");
    }
    let grads = r_b33.sum().backward();
    let g = rays_t.grad(&grads).unwrap().into_data().convert::<f32>().try_to_vec::<f32>().unwrap();
    assert!(g.iter().all(|v| v.is_finite()));
}
