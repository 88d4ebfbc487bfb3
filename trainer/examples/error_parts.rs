//! Where a GRLoc network's pose error comes from, on a scene's test split.
//!
//! Translation: the point branch's centre `t = mean(P) - R mean(p_cam)` with R from the rigid
//! solve (the model's translation), from the ray branch, and the ground truth's (what the
//! rotation coupling costs); the point branch's own rotation; and the per-patch centre
//! estimates `p_i - R_gt p_cam_i`: their spread about their mean (noise that averaging
//! removes) against a single patch's error (bias that it does not). BENCHMARKS.md, trainer,
//! "Session 20".
//!
//! Rotation, the same split for the ray branch: one predicted world ray's angle to its true
//! ray (what a single patch says), against its angle to the ray that the solved rotation gives
//! (`R_ray d_cam`: how far the rays scatter about the one rotation that fits them). Rays that
//! agree with one another about a wrong rotation are a shared bias; rays that scatter widely
//! about a good fit are noise that the solve averaged. BENCHMARKS.md, trainer, "Session 22".
//!
//! `cargo build --workspace --example error_parts`, then
//! `target/debug/examples/error_parts CHECKPOINT_DIR SCENE_DIR` (`--workspace`: the
//! workspace's feature set, so no second build of burn).
use glam::{DMat3, DVec3};
use trainer::backend::host_f32;
use trainer::{data, eval, solver, train};

/// Frames per forward pass.
const BATCH: usize = 16;

/// The median as `trainer eval` and `synth compare` report it.
fn median(v: Vec<f64>) -> f64 {
    synth::poses::median(&v)
}

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    anyhow::ensure!(args.len() == 3, "usage: error_parts CHECKPOINT_DIR SCENE_DIR");
    let dir = eval::resolve_checkpoint(std::path::Path::new(&args[1]))?;
    let meta = train::read_meta(&dir)?;
    let device = trainer::backend::BackendKind::Flex.device().map_err(anyhow::Error::msg)?;
    let (net, _) = eval::load_eval_model(&dir, &meta, eval::WeightsArg::Ema, &device)?;
    let items = eval::dataset_items(&args[2], std::path::Path::new("."), synth::dataset::Split::Test, &meta.net, &meta.norm)?;
    let norm = &meta.norm;
    let (mut e_rigid, mut e_ray, mut e_gt, mut r_point, mut r_ray, mut spread, mut e_patch) = (vec![], vec![], vec![], vec![], vec![], vec![], vec![]);
    let (mut ray_err, mut ray_fit) = (vec![], vec![]);
    for chunk in items.chunks(BATCH) {
        let refs: Vec<&data::Item> = chunk.iter().collect();
        let (images, targets) = data::batch(&refs, norm, &device);
        let pred = net.forward(images, 0.0);
        let p_cam = targets.d_cam_bn3.clone().mul_scalar(1.0 / norm.scale);
        let (Some(points), Some(rays)) = (pred.points.clone(), pred.rays.clone()) else {
            anyhow::bail!("{}: the {} variant has no point and ray branches", dir.display(), meta.net.variant.as_str());
        };
        let (rp, tp) = solver::rigid_from_points(p_cam.clone(), points.clone());
        let rr = solver::rotation_from_rays(targets.d_cam_bn3.clone(), rays.clone());
        let rp = solver::tensor_to_mats(&rp);
        let rr = solver::tensor_to_mats(&rr);
        let tp = host_f32(tp);
        let pts = host_f32(points);
        let pc = host_f32(p_cam);
        let ray = host_f32(rays);
        let gt_ray = host_f32(targets.rays_bn3);
        let d_cam = host_f32(targets.d_cam_bn3);
        let m = pts.len() / 3 / chunk.len();
        for (k, item) in chunk.iter().enumerate() {
            let v = |buf: &[f32], i: usize| DVec3::new(buf[3 * i] as f64, buf[3 * i + 1] as f64, buf[3 * i + 2] as f64);
            let range = k * m..(k + 1) * m;
            let mean_p = range.clone().map(|i| v(&pts, i)).sum::<DVec3>() / m as f64;
            let mean_c = range.clone().map(|i| v(&pc, i)).sum::<DVec3>() / m as f64;
            let gt_r = DMat3::from_mat4(item.camera.c2w);
            let gt_t = norm.to_norm(item.camera.c2w.w_axis.truncate());
            let metres = |t: DVec3| (t - gt_t).length() * norm.scale * 100.0;
            e_rigid.push(metres(v(&tp, k)));
            e_ray.push(metres(mean_p - rr[k] * mean_c));
            e_gt.push(metres(mean_p - gt_r * mean_c));
            let ang = |r: &DMat3| ((((r.transpose() * gt_r).to_cols_array().iter().step_by(4).sum::<f64>() - 1.0) / 2.0).clamp(-1.0, 1.0)).acos().to_degrees();
            r_point.push(ang(&rp[k]));
            r_ray.push(ang(&rr[k]));
            // Per-patch centre estimates p_i - R_gt p_cam_i: their spread about their mean.
            let est: Vec<DVec3> = range.clone().map(|i| v(&pts, i) - gt_r * v(&pc, i)).collect();
            let c = est.iter().sum::<DVec3>() / m as f64;
            spread.push(median(est.iter().map(|e| (*e - c).length() * norm.scale * 100.0).collect()));
            e_patch.push(median(est.iter().map(|e| metres(*e)).collect()));
            // Each predicted ray's angle to its true ray, and to the solved rotation's ray.
            let angle = |a: DVec3, b: DVec3| a.normalize().dot(b.normalize()).clamp(-1.0, 1.0).acos().to_degrees();
            ray_err.push(median(range.clone().map(|i| angle(v(&ray, i), v(&gt_ray, i))).collect()));
            ray_fit.push(median(range.clone().map(|i| angle(v(&ray, i), rr[k] * v(&d_cam, i))).collect()));
        }
    }
    println!("{} frames", e_rigid.len());
    println!("translation error, median cm: rigid (model) {:.1} | R from rays {:.1} | R ground truth {:.1}", median(e_rigid), median(e_ray), median(e_gt));
    println!("rotation error, median deg: point branch {:.2} | ray branch {:.2}", median(r_point), median(r_ray));
    println!("per-patch centre estimates: median spread about their mean {:.1} cm; median single-patch error {:.1} cm", median(spread), median(e_patch));
    println!("per-patch rays, median deg: one ray's angle to its true ray {:.2}; to the solved rotation's ray {:.2}", median(ray_err), median(ray_fit));
    Ok(())
}
