//! Refinement on lavapipe with GT-rendered queries: the render at a known pose is the query,
//! the start is perturbed by 5 cm / 3 deg, refinement must return to within 2 mm / 0.1 deg.
//! Also the fallback path and the photometric mode.

use std::sync::{Mutex, OnceLock};

use rand::SeedableRng;
use refine::synthetic::{perturb_pose, room_scene};
use splat::random_scene::default_camera as room_camera;
use refine::{Mode, RefineConfig, Refiner};
use splat::camera::Camera;
use splat::gpu::GpuContext;
use synth::poses::pose_error;

/// Test image size: small enough for lavapipe to render in milliseconds.
const W: u32 = 160;
const H: u32 = 120;

fn refiner() -> std::sync::MutexGuard<'static, Refiner> {
    static R: OnceLock<Mutex<Refiner>> = OnceLock::new();
    R.get_or_init(|| {
        let ctx = GpuContext::new(None).expect("a wgpu adapter (lavapipe)");
        Mutex::new(Refiner::new(ctx, &room_scene(0.06, 7), RefineConfig::default()).unwrap())
    })
    .lock()
    .unwrap_or_else(|e| e.into_inner())
}

/// A few ground-truth cameras inside the room.
fn gt_cameras() -> Vec<Camera> {
    let base = room_camera(W, H);
    let mut rng = rand_pcg::Pcg64::seed_from_u64(11);
    (0..3).map(|_| Camera { c2w: perturb_pose(&base.c2w, 30.0, 10.0, &mut rng), ..base }).collect()
}

#[test]
fn matcher_mode_returns_gt_rendered_queries_to_2mm_and_a_tenth_of_a_degree() {
    let mut r = refiner();
    r.cfg = RefineConfig::default();
    let mut rng = rand_pcg::Pcg64::seed_from_u64(5);
    for (i, gt) in gt_cameras().into_iter().enumerate() {
        let query = r.render(&gt).unwrap().rgb8();
        let init = Camera { c2w: perturb_pose(&gt.c2w, 5.0, 3.0, &mut rng), ..gt };
        let out = r.refine(&query, &init).unwrap();
        let (t, deg) = pose_error(&out.c2w, &gt.c2w);
        eprintln!("query {i}: {t:.4} cm {deg:.4} deg after {} passes {:?} ({:.2} s)", out.passes.len(), out.passes, out.seconds);
        assert!(!out.kept_initial && out.note.is_none(), "{:?}", out.note);
        assert!(t < 0.2 && deg < 0.1, "query {i}: {t} cm {deg} deg");
    }
}

/// Far starts (80 cm / 20 deg, beyond LK's reach on this scene): the SIFT first pass on the
/// wide-field render brings them into the fine passes' basin, where LK alone keeps them.
#[test]
fn a_coarse_sift_pass_brings_far_starts_back() {
    let mut r = refiner();
    r.cfg = RefineConfig::default();
    let mut rng = rand_pcg::Pcg64::seed_from_u64(21);
    let mut lk_only_kept = 0;
    for (i, gt) in gt_cameras().into_iter().enumerate() {
        let query = r.render(&gt).unwrap().rgb8();
        let init = Camera { c2w: perturb_pose(&gt.c2w, 80.0, 20.0, &mut rng), ..gt };
        r.cfg = RefineConfig { max_shift_cm: 150.0, max_shift_deg: 45.0, ..Default::default() };
        let out = r.refine(&query, &init).unwrap();
        let (t, deg) = pose_error(&out.c2w, &gt.c2w);
        eprintln!("far query {i}: {t:.4} cm {deg:.4} deg after {:?} ({:.2} s)", out.passes, out.seconds);
        assert_eq!(out.passes.first().map(|p| p.matcher), Some(refine::matcher::MatcherKind::Sift), "{:?}", out.note);
        assert!(t < 0.2 && deg < 0.1, "far query {i}: {t} cm {deg} deg ({:?})", out.note);
        r.cfg.coarse = None;
        let lk = r.refine(&query, &init).unwrap();
        let (t, deg) = pose_error(&lk.c2w, &gt.c2w);
        eprintln!("  LK only: {t:.3} cm {deg:.3} deg ({:?})", lk.note);
        lk_only_kept += usize::from(t > 1.0);
    }
    // The contrast this pass exists for: LK alone cannot match that far (0 to 5 tracks).
    assert!(lk_only_kept >= 2, "LK alone refined {} of 3 far starts: the test no longer starts beyond its reach", 3 - lk_only_kept);
    r.cfg = RefineConfig::default();
}

/// A coarse pose is only a start: with the fine passes unable to take any pose (their inlier
/// floor out of reach), the SIFT pose of a far start, right as it is, is not the result.
#[test]
fn an_unconfirmed_coarse_pose_is_not_kept() {
    let mut r = refiner();
    let gt = gt_cameras()[0];
    let query = r.render(&gt).unwrap().rgb8();
    let init = Camera { c2w: perturb_pose(&gt.c2w, 80.0, 20.0, &mut rand_pcg::Pcg64::seed_from_u64(21)), ..gt };
    r.cfg = RefineConfig { max_shift_cm: 150.0, max_shift_deg: 45.0, ..Default::default() };
    r.cfg.pnp.min_inliers = 100_000;
    let out = r.refine(&query, &init).unwrap();
    assert!(out.kept_initial && out.c2w == init.c2w && out.passes.is_empty(), "{:?} {:?}", out.passes, out.note);
    let note = out.note.expect("a note");
    assert!(note.starts_with("kept the initial pose: the Sift pose of pass ") && note.contains("not confirmed by a Lk pass"), "{note}");
    r.cfg = RefineConfig::default();
}

#[test]
fn fallback_keeps_the_initial_pose_and_says_why() {
    let mut r = refiner();
    r.cfg = RefineConfig::default();
    let gt = gt_cameras()[0];
    let init = Camera { c2w: perturb_pose(&gt.c2w, 5.0, 3.0, &mut rand_pcg::Pcg64::seed_from_u64(1)), ..gt };
    // A featureless query: nothing to match.
    let blank = image::RgbImage::from_pixel(W, H, image::Rgb([128, 128, 128]));
    let out = r.refine(&blank, &init).unwrap();
    assert!(out.kept_initial);
    assert_eq!(out.c2w, init.c2w);
    let note = out.note.expect("a note");
    assert!(note.starts_with("kept the initial pose"), "{note}");
    // Too few inliers demanded: the same path, the reason names the count.
    r.cfg.pnp.min_inliers = 100_000;
    r.cfg.coarse_min_inliers = 100_000;
    let query = r.render(&gt).unwrap().rgb8();
    let out = r.refine(&query, &init).unwrap();
    assert!(out.kept_initial && out.c2w == init.c2w);
    assert!(out.note.as_deref().unwrap().contains("fewer than the 100000 needed"), "{:?}", out.note);
    // A jump guard tighter than the true correction rejects it.
    r.cfg = RefineConfig { max_shift_cm: 1.0, ..Default::default() };
    let out = r.refine(&query, &init).unwrap();
    assert!(out.kept_initial && out.c2w == init.c2w, "{:?}", out.note);
    assert!(out.note.as_deref().unwrap().contains("moved"), "{:?}", out.note);
    r.cfg = RefineConfig::default();
}

#[test]
fn photometric_mode_lowers_the_error_of_gt_rendered_queries() {
    let mut r = refiner();
    r.cfg = RefineConfig { mode: Mode::Photometric, ..Default::default() };
    r.cfg.photometric.steps = 20;
    let gt = gt_cameras()[1];
    let query = r.render(&gt).unwrap().rgb8();
    let init = Camera { c2w: perturb_pose(&gt.c2w, 5.0, 3.0, &mut rand_pcg::Pcg64::seed_from_u64(2)), ..gt };
    let out = r.refine(&query, &init).unwrap();
    let (t, deg) = pose_error(&out.c2w, &gt.c2w);
    eprintln!("photometric: {t:.3} cm {deg:.3} deg, losses {:?}, {:.1} s", out.losses, out.seconds);
    assert!(!out.kept_initial, "{:?}", out.note);
    // The loss falls several-fold and the rotation error with it; translation is
    // the weak direction (on a far wall a small turn looks like a shift), see BENCHMARKS.md.
    let (first, last) = (out.losses[0].0, out.losses.last().unwrap().1);
    assert!(last < 0.25 * first, "loss {first} -> {last}");
    assert!(deg < 2.0 && t < 7.0, "{t} cm {deg} deg (from 5 cm / 3 deg)");
    r.cfg = RefineConfig::default();
}
