//! Each loss term against a hand computation on tiny inputs.
use burn::tensor::{Device, Tensor, TensorData};
use glam::DMat3;
use trainer::loss::{self, Targets, Term};
use trainer::model::Prediction;

fn t3(v: &[[f32; 3]], b: usize, device: &Device) -> Tensor<3> {
    let n = v.len() / b;
    Tensor::from_data(TensorData::new(v.iter().flatten().copied().collect::<Vec<_>>(), [b, n, 3]), device)
}

fn value(terms: &loss::Terms, term: Term) -> f32 {
    loss::scalar(&terms.iter().find(|(t, _)| *t == term).expect("term present").1)
}

fn targets(device: &Device, rays: &[[f32; 3]], points: &[[f32; 3]], d_cam: &[[f32; 3]]) -> Targets {
    Targets {
        rays_bn3: t3(rays, 1, device),
        points_bn3: t3(points, 1, device),
        d_cam_bn3: t3(d_cam, 1, device),
        r_b33: trainer::solver::mats_to_tensor(&[DMat3::IDENTITY], device),
        t_b3: Tensor::from_data(TensorData::new(vec![0.0f32, 0.0, 0.0], [1, 3]), device),
    }
}

#[test]
fn pose_terms_are_the_geodesic_angle_and_the_translation_norm() {
    let device = Device::flex();
    let tg = targets(&device, &[[0.0, 0.0, 1.0]], &[[0.0, 0.0, 1.0]], &[[0.0, 0.0, 1.0]]);
    let angle = 30f64.to_radians();
    let r = trainer::solver::mats_to_tensor(&[DMat3::from_rotation_z(angle)], &device);
    let t = Tensor::from_data(TensorData::new(vec![0.3f32, -0.4, 1.2], [1, 3]), &device);
    let p1 = loss::pose_terms(r.clone(), t.clone(), &tg, 1);
    assert!((value(&p1, Term::PoseRotation) - angle as f32).abs() < 1e-5);
    assert!((value(&p1, Term::PoseTranslation) - 1.9).abs() < 1e-5, "L1 = 0.3 + 0.4 + 1.2");
    let p2 = loss::pose_terms(r, t, &tg, 2);
    assert!((value(&p2, Term::PoseRotation) - (angle * angle) as f32).abs() < 1e-5);
    assert!((value(&p2, Term::PoseTranslation) - 1.3).abs() < 1e-5, "L2 = sqrt(0.09 + 0.16 + 1.44)");
}

#[test]
fn geometry_and_regularisation_terms_match_a_hand_computation() {
    let device = Device::flex();
    // A 2x2 grid. Ground-truth rays/points; predictions tilted by known amounts.
    let s = std::f32::consts::FRAC_1_SQRT_2;
    let gt_rays = [[0.0, 0.0, 1.0], [0.0, 0.0, 1.0], [0.0, 0.0, 1.0], [0.0, 0.0, 1.0]];
    let pred_rays = [[0.0, 0.0, 1.0], [s, 0.0, s], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
    let gt_points = [[0.0, 0.0, 1.0], [1.0, 0.0, 1.0], [0.0, 1.0, 1.0], [1.0, 1.0, 1.0]];
    let pred_points = [[0.0, 0.0, 1.0], [2.0, 0.0, 1.0], [0.0, 1.0, 1.0], [1.0, 1.0, 2.0]];
    let d_cam = gt_rays;
    let tg = targets(&device, &gt_rays, &gt_points, &d_cam);
    let pred = Prediction { rays: Some(t3(&pred_rays, 1, &device)), points: Some(t3(&pred_points, 1, &device)), t_direct: None, r_direct: None, domain_logits: vec![] };
    let geo = loss::geometry_terms(&pred, &tg, 1);
    // 1 - cos: 0, 1 - s, 1, 0.
    assert!((value(&geo, Term::GeoRay) - (2.0 - s) / 4.0).abs() < 1e-6);
    // L1 point residuals: 0, 1, 0, 1.
    assert!((value(&geo, Term::GeoPoint) - 0.5).abs() < 1e-6);

    let reg = loss::regularization_terms(&pred, &tg, 2, 1);
    // Pairs: right (0,1), (2,3); down (0,2), (1,3). Canonical dots are all 1.
    let dot = |a: [f32; 3], b: [f32; 3]| a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
    let pairs = [(0, 1), (2, 3), (0, 2), (1, 3)];
    let expect_r: f32 = pairs.iter().map(|&(i, j)| (dot(pred_rays[i], pred_rays[j]) - 1.0).abs()).sum::<f32>() / 4.0;
    assert!((value(&reg, Term::RegRay) - expect_r).abs() < 1e-6);
    let dist = |a: [f32; 3], b: [f32; 3]| ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt();
    let expect_p: f32 = pairs.iter().map(|&(i, j)| (dist(pred_points[i], pred_points[j]) - dist(gt_points[i], gt_points[j])).abs()).sum::<f32>() / 4.0;
    assert!((value(&reg, Term::RegPoint) - expect_p).abs() < 1e-5, "{} vs {expect_p}", value(&reg, Term::RegPoint));
    let reg2 = loss::regularization_terms(&pred, &tg, 2, 2);
    let expect_r2: f32 = pairs.iter().map(|&(i, j)| (dot(pred_rays[i], pred_rays[j]) - 1.0).powi(2)).sum::<f32>() / 4.0;
    assert!((value(&reg2, Term::RegRay) - expect_r2).abs() < 1e-6);
}

#[test]
fn domain_bce_is_the_binary_cross_entropy_of_the_sigmoid() {
    let device = Device::flex();
    let logits = vec![Tensor::<2>::from_data(TensorData::new(vec![2.0f32, -1.0, 0.0], [3, 1]), &device), Tensor::<2>::from_data(TensorData::new(vec![40.0f32, -40.0, 0.5], [3, 1]), &device)];
    for label in [0.0f32, 1.0] {
        let got = loss::scalar(&loss::domain_bce(&logits, label));
        // -(y ln sigmoid(z) + (1 - y) ln sigmoid(-z)), with sigmoid(-z) computed directly so
        // that z = 40 does not round 1 - sigmoid(z) to zero.
        let y = label as f64;
        let bce = |z: f64| y * (1.0 + (-z).exp()).ln() + (1.0 - y) * (1.0 + z.exp()).ln();
        let expect = [2.0, -1.0, 0.0].iter().map(|z| bce(*z)).sum::<f64>() / 3.0 + [40.0, -40.0, 0.5].iter().map(|z| bce(*z)).sum::<f64>() / 3.0;
        assert!((got as f64 - expect).abs() < 1e-4, "label {label}: {got} vs {expect}");
    }
}

#[test]
fn adaptive_weights_normalise_each_first_magnitude_to_one() {
    let device = Device::flex();
    let mut w = loss::AdaptiveWeights::default();
    let one = |v: f32| Tensor::<1>::from_data(TensorData::new(vec![v], [1]), &device);
    let (total, logged) = w.combine(vec![(Term::PoseRotation, one(0.25)), (Term::GeoPoint, one(40.0))]);
    assert!((loss::scalar(&total) - 2.0).abs() < 1e-6);
    assert!(logged.iter().all(|(_, v)| (v - 1.0).abs() < 1e-6));
    // Later values keep the first weights.
    let (total, _) = w.combine(vec![(Term::PoseRotation, one(0.5)), (Term::GeoPoint, one(20.0))]);
    assert!((loss::scalar(&total) - 2.5).abs() < 1e-6);
}

#[test]
fn a_user_weight_scales_its_term_after_the_normalisation_instead_of_being_divided_out() {
    let device = Device::flex();
    let one = |v: f32| Tensor::<1>::from_data(TensorData::new(vec![v], [1]), &device);
    let domain_weight = |w: f32| move |t: Term| if t == Term::Domain { w } else { 1.0 };
    // By hand: 0.25 / 0.25 + 0.1 * 0.8 / 0.8 = 1.1; then 0.5 / 0.25 + 0.1 * 0.4 / 0.8 = 2.05.
    let mut w = loss::AdaptiveWeights::default();
    let (total, logged) = w.combine_scaled(vec![(Term::PoseRotation, one(0.25)), (Term::Domain, one(0.8))], domain_weight(0.1));
    assert!((loss::scalar(&total) - 1.1).abs() < 1e-6, "{}", loss::scalar(&total));
    assert!((logged[1].1 - 0.1).abs() < 1e-6, "{logged:?}");
    let (total, _) = w.combine_scaled(vec![(Term::PoseRotation, one(0.5)), (Term::Domain, one(0.4))], domain_weight(0.1));
    assert!((loss::scalar(&total) - 2.05).abs() < 1e-6, "{}", loss::scalar(&total));
    // The normalisation is the raw term's: weight 0 drops the term, and a later weight of 1
    // gives the plain normalised value (0.4 / 0.8).
    let (total, _) = w.combine_scaled(vec![(Term::Domain, one(0.4))], domain_weight(0.0));
    assert!(loss::scalar(&total).abs() < 1e-9);
    let (total, _) = w.combine_scaled(vec![(Term::Domain, one(0.4))], domain_weight(1.0));
    assert!((loss::scalar(&total) - 0.5).abs() < 1e-6);
}
