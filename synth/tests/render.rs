//! `synth render` on a tiny procedural scene (lavapipe where there is no GPU): rendered depth
//! against the dataset's, the shard set the CLI writes (manifest, counts, maps, contact sheet),
//! resume after `kill -9`, a render split into parts and merged, and bad input refused without
//! output.

mod common;

use std::path::Path;
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

use common::TempDir;
use glam::DMat3;
use splat::gpu::GpuContext;
use splat::render::Renderer;
use synth::dataset::{Dataset, Split};
use synth::render::{depth_abs_errors, median, SampleMaker, ViewJob};
use synth::shard::{load_samples, manifest, Domain};

/// Median |rendered - dataset depth| of the procedural fit `synth fit` reported (BENCHMARKS.md,
/// "synth fit on the procedural scene": 3.25 cm after 300 steps).
const FIT_DEPTH_MEDIAN_M: f32 = 0.0325;

fn synth(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_synth")).args(args).output().expect("running synth")
}

fn ok(out: &Output) -> String {
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(out.status.success(), "synth failed: {err}");
    err
}

/// `render` arguments for the fixture at 32x24 with an 8 x 8 grid (unless `extra` sets one).
fn render_args<'a>(scene: &'a str, ply: &'a str, out: &'a str, extra: &[&'a str]) -> Vec<&'a str> {
    let mut a = vec!["render", "--scene", scene, "--splat", ply, "--out", out, "--width", "32", "--height", "24"];
    if !extra.contains(&"--grid") {
        a.extend(["--grid", "8"]);
    }
    a.extend_from_slice(extra);
    a
}

#[test]
fn rendered_depth_of_real_frames_agrees_with_the_dataset() {
    let dir = TempDir::new("render-depth");
    // Twice the other tests' resolution: the surfels are then small enough for a fitted
    // model's depth accuracy (see common::SURFEL_WIDTH).
    let (w, h) = (128, 96);
    let (scene, ply) = common::render_fixture_sized(dir.path(), w, h);
    let ds = Dataset::load(&scene, &Default::default()).unwrap();
    let renderer = Renderer::new(GpuContext::new(None).expect("a wgpu adapter (lavapipe)"));
    let gpu_scene = renderer.upload(&splat::ply::read_ply(&ply).unwrap()).unwrap();
    let mut maker = SampleMaker::new(renderer, gpu_scene, 16, [0.0; 3]);
    let mut medians = Vec::new();
    for (i, frame) in ds.frames(Split::Train).iter().enumerate() {
        let s = maker.make(&ViewJob::real(i, frame, w, h)).unwrap();
        let truth = frame.load_depth().unwrap().unwrap();
        let errors = depth_abs_errors(&s.depth, w, h, &truth);
        assert!(errors.len() > (w * h / 2) as usize, "most pixels have both depths");
        medians.push(median(errors).unwrap());
        // The real image, not a render, at the stored size.
        assert_eq!(s.rgb, frame.load_rgb().unwrap());
    }
    let m = median(medians.clone()).unwrap();
    eprintln!("median over frames of the median |rendered - dataset depth|: {:.2} cm", m * 100.0);
    assert!(m < FIT_DEPTH_MEDIAN_M, "median |diff| {m} m per frame {medians:?}");
}

fn rotation_error_deg(a: DMat3, b: DMat3) -> f64 {
    let m = (a.transpose() * b).to_cols_array();
    ((m[0] + m[4] + m[8] - 1.0) / 2.0).clamp(-1.0, 1.0).acos().to_degrees()
}

#[test]
fn render_writes_a_complete_verified_shard_set_and_resumes() {
    let dir = TempDir::new("render-cli");
    let (scene, ply) = common::render_fixture(dir.path());
    let out = dir.path().join("shards");
    let (scene_s, ply_s, out_s) = (scene.to_str().unwrap(), ply.to_str().unwrap(), out.to_str().unwrap());
    let log = ok(&synth(&render_args(scene_s, ply_s, out_s, &["--views", "10", "--samples-per-shard", "4", "--seed", "3"])));
    assert!(log.contains("views/s") && log.contains("complete"), "{log}");

    let m = manifest::read_manifest(&out).unwrap();
    m.check_complete(&out.join("manifest.json")).unwrap();
    m.check_files(&out, true).unwrap();
    let files: Vec<&str> = m.shards.iter().map(|s| s.file.as_str()).collect();
    assert_eq!(files, ["real-000000.tar", "real-000001.tar", "synthetic-000000.tar", "synthetic-000001.tar", "synthetic-000002.tar"]);
    let real = load_samples(&out, Domain::Real, true).unwrap();
    let synthetic = load_samples(&out, Domain::Synthetic, true).unwrap();
    assert_eq!((real.len(), synthetic.len()), (8, 10));
    let mut keys: Vec<&str> = real.iter().chain(&synthetic).map(|s| s.key.as_str()).collect();
    keys.sort_unstable();
    keys.dedup();
    assert_eq!(keys.len(), 18, "keys are unique");
    assert_eq!(real[0].key, "real-000000-seq-01_frame-000000");
    assert_eq!(synthetic[9].key, "synthetic-00000009");

    // The stored maps close the loop: Kabsch on them gives back the stored pose (f32 storage).
    let ds = Dataset::load(&scene, &Default::default()).unwrap();
    for s in real.iter().chain(&synthetic) {
        let cam = s.meta.camera();
        assert_eq!((cam.width, cam.height, s.meta.grid), (32, 24, 8));
        let d = synth::maps::patch_rays_cam(&cam, s.meta.grid);
        let rays: Vec<_> = s.rays.iter().map(|r| glam::Vec3::from(*r).as_dvec3()).collect();
        let points: Vec<_> = s.points.iter().map(|r| glam::Vec3::from(*r).as_dvec3()).collect();
        let r = synth::maps::kabsch_rotation(&d, &rays);
        let (_, t) = synth::maps::kabsch_rigid(&d, &points);
        assert!(rotation_error_deg(r, DMat3::from_mat4(cam.c2w)) < 1e-3, "{}", s.key);
        assert!((t - cam.centre()).length() < 1e-5, "{}", s.key);
        assert!(s.depth.iter().any(|d| *d > 0.0), "{}: something rendered", s.key);
        assert!(ds.frame(&s.meta.source).is_some(), "{}: source names a dataset frame", s.key);
    }
    // Real frames keep their ground-truth pose (intrinsics rescaled 64x48 -> 32x24).
    let f0 = &ds.frames(Split::Train)[0];
    assert_eq!(real[0].meta.camera().c2w, f0.camera.c2w);
    assert_eq!(real[0].meta.pinhole.fx, f0.camera.fx / 2.0);
    assert!(out.join("contact-sheet.png").is_file());
    let sheet = image::open(out.join("contact-sheet.png")).unwrap();
    assert_eq!(sheet.height(), 6 * 24 + 7 * 2, "2 real + 4 synthetic rows");

    // A rerun renders nothing and leaves the shards as they were.
    let log = ok(&synth(&render_args(scene_s, ply_s, out_s, &["--views", "10", "--samples-per-shard", "4", "--seed", "3"])));
    assert!(log.contains("this run: 0 of its 5 shards"), "{log}");
    assert_eq!(manifest::read_manifest(&out).unwrap(), m);
    // Other settings into the same folder are refused, naming what differs.
    let e = synth(&render_args(scene_s, ply_s, out_s, &["--views", "11", "--samples-per-shard", "4", "--seed", "3"]));
    assert!(!e.status.success());
    let e = String::from_utf8_lossy(&e.stderr);
    assert!(e.contains("other settings") && e.contains("views"), "{e}");
    // Training shards keep the settings of sets written before `--around` (no key for it).
    assert!(m.settings.get(manifest::AROUND_SETTING).is_none(), "{}", m.settings);
    assert_eq!(manifest::views_around(&out).unwrap(), Split::Train);
    evaluation_shards_hold_the_test_frames_and_renders_at_their_poses(&dir, &ds, scene_s, ply_s, out_s);
}

/// `--around test --trans 0 --rot 0`: the real samples are the test photos with their poses
/// (as the dataset loads them), view `i` is a render at test pose `i mod n`, the manifest says
/// so, and the commands that take training shards refuse the set.
fn evaluation_shards_hold_the_test_frames_and_renders_at_their_poses(dir: &TempDir, ds: &Dataset, scene_s: &str, ply_s: &str, train_s: &str) {
    let out = dir.path().join("at-test");
    let out_s = out.to_str().unwrap();
    ok(&synth(&render_args(scene_s, ply_s, out_s, &["--around", "test", "--views", "6", "--trans", "0", "--rot", "0"])));
    let test = ds.frames(Split::Test);
    assert_eq!(test.len(), 4);
    let real = load_samples(&out, Domain::Real, true).unwrap();
    let synthetic = load_samples(&out, Domain::Synthetic, true).unwrap();
    assert_eq!((real.len(), synthetic.len()), (4, 6));
    for (s, f) in real.iter().zip(test) {
        assert_eq!((s.meta.source.as_str(), s.meta.camera().c2w), (f.name.as_str(), f.camera.c2w));
        assert_eq!(s.rgb, image::imageops::resize(&f.load_rgb().unwrap(), 32, 24, image::imageops::FilterType::Triangle), "{}: the photo", s.key);
    }
    for (i, s) in synthetic.iter().enumerate() {
        let f = &test[i % test.len()];
        assert_eq!(s.meta.source, f.name);
        assert!(s.meta.camera().c2w.abs_diff_eq(f.camera.c2w, 1e-12), "{}: at its test pose", s.key);
    }
    assert_eq!(manifest::read_manifest(&out).unwrap().settings[manifest::AROUND_SETTING], "test");
    assert_eq!(manifest::views_around(&out).unwrap(), Split::Test);
    let retrieved = dir.path().join("retrieved.json");
    let e = synth(&["retrieve", "--scene", scene_s, "--shards", out_s, "--out", retrieved.to_str().unwrap()]);
    let err = String::from_utf8_lossy(&e.stderr);
    assert!(!e.status.success() && err.contains("manifest.json") && err.contains("around the test split"), "{err}");
    assert!(!retrieved.exists());
    let e = synth(&["coverage", "--scene", scene_s, "--shards", out_s]);
    assert!(!e.status.success() && String::from_utf8_lossy(&e.stderr).contains("around the test split"));
    // The training shards still serve as a database.
    ok(&synth(&["retrieve", "--scene", scene_s, "--shards", train_s, "--out", retrieved.to_str().unwrap()]));
}

#[test]
fn kill_9_during_a_render_then_rerun_gives_the_exact_set() {
    let dir = TempDir::new("render-kill");
    let (scene, ply) = common::render_fixture(dir.path());
    let out = dir.path().join("shards");
    let (scene_s, ply_s, out_s) = (scene.to_str().unwrap(), ply.to_str().unwrap(), out.to_str().unwrap());
    let args = render_args(scene_s, ply_s, out_s, &["--views", "24", "--samples-per-shard", "1"]);
    let mut child = Command::new(env!("CARGO_BIN_EXE_synth")).args(&args).stderr(Stdio::null()).spawn().unwrap();
    // Kill it as soon as the first shard is whole.
    let started = Instant::now();
    while !out.join("real-000000.tar").exists() {
        assert!(child.try_wait().unwrap().is_none(), "render ended before its first shard appeared");
        assert!(started.elapsed() < Duration::from_secs(60), "no shard after 60 s");
        std::thread::sleep(Duration::from_millis(2));
    }
    child.kill().unwrap(); // SIGKILL
    child.wait().unwrap();
    let partial = manifest::read_manifest(&out).map(|m| m.shards.len()).unwrap_or(0);
    assert!(partial < 32, "killed before the end ({partial} shards listed)");

    ok(&synth(&args));
    let m = manifest::read_manifest(&out).unwrap();
    m.check_complete(&out.join("manifest.json")).unwrap();
    m.check_files(&out, true).unwrap();
    assert_eq!(load_samples(&out, Domain::Real, true).unwrap().len(), 8);
    assert_eq!(load_samples(&out, Domain::Synthetic, true).unwrap().len(), 24);
    let leftovers: Vec<_> = std::fs::read_dir(&out).unwrap().filter_map(|e| e.ok()).filter(|e| e.file_name().to_string_lossy().ends_with(".tmp")).collect();
    assert!(leftovers.is_empty(), "no temporary files left: {leftovers:?}");
}

#[test]
fn parts_rendered_separately_merge_into_one_manifest() {
    let dir = TempDir::new("render-parts");
    let (scene, ply) = common::render_fixture(dir.path());
    let out = dir.path().join("shards");
    let (scene_s, ply_s, out_s) = (scene.to_str().unwrap(), ply.to_str().unwrap(), out.to_str().unwrap());
    let base = ["--views", "6", "--samples-per-shard", "3", "--num-shards", "2"];
    let part = |i: &'static str| {
        let mut a = base.to_vec();
        a.extend(["--shard-index", i]);
        synth(&render_args(scene_s, ply_s, out_s, &a))
    };
    ok(&part("1"));
    // Merging with part 0 missing names it.
    let e = synth(&["manifest", "--out", out_s]);
    assert!(!e.status.success());
    assert!(String::from_utf8_lossy(&e.stderr).contains("manifest.part-0-of-2.json"), "{}", String::from_utf8_lossy(&e.stderr));
    ok(&part("0"));
    let merged = synth(&["manifest", "--out", out_s]);
    ok(&merged);
    assert!(String::from_utf8_lossy(&merged.stdout).contains("5 shards, 8 real + 6 synthetic samples, sha256 verified"));
    let m = manifest::read_manifest(&out).unwrap();
    assert!(m.part.is_none());
    assert_eq!(m.shards.iter().map(|s| s.index).collect::<Vec<_>>(), [0, 1, 2, 3, 4]);
    assert_eq!(load_samples(&out, Domain::Synthetic, true).unwrap().len(), 6);
    assert!(out.join("contact-sheet.png").is_file());

    // A flipped byte in a shard makes the merge fail, naming the shard.
    let shard = out.join("synthetic-000001.tar");
    let mut bytes = std::fs::read(&shard).unwrap();
    let mid = bytes.len() / 2;
    bytes[mid] ^= 1;
    std::fs::write(&shard, bytes).unwrap();
    let e = synth(&["manifest", "--out", out_s]);
    assert!(!e.status.success());
    assert!(String::from_utf8_lossy(&e.stderr).contains("synthetic-000001.tar: sha256"), "{}", String::from_utf8_lossy(&e.stderr));
}

fn refused(args: &[&str], out: &Path, words: &[&str]) {
    let o = synth(args);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "accepted {args:?}");
    for w in words {
        assert!(err.contains(w), "{args:?}: `{w}` not in: {err}");
    }
    assert!(!out.exists(), "{args:?} left output behind");
}

#[test]
fn bad_input_is_refused_without_output() {
    let dir = TempDir::new("render-bad");
    let (scene, ply) = common::render_fixture(dir.path());
    let out = dir.path().join("shards");
    let (scene_s, ply_s, out_s) = (scene.to_str().unwrap(), ply.to_str().unwrap(), out.to_str().unwrap());
    let missing_ply = dir.path().join("nope.ply");
    refused(&render_args(scene_s, missing_ply.to_str().unwrap(), out_s, &[]), &out, &["nope.ply", "synth fit"]);
    let not_ply = dir.path().join("scene").join("TrainSplit.txt");
    refused(&render_args(scene_s, not_ply.to_str().unwrap(), out_s, &[]), &out, &["TrainSplit.txt"]);
    refused(&render_args(dir.path().join("nowhere").to_str().unwrap(), ply_s, out_s, &[]), &out, &["nowhere", "synth make-scene"]);
    refused(&render_args(scene_s, ply_s, out_s, &["--grid", "5"]), &out, &["--grid 5 does not divide", "32x24"]);
    refused(&render_args(scene_s, ply_s, out_s, &["--grid", "48"]), &out, &["--grid 48"]);
    refused(&render_args(scene_s, ply_s, out_s, &["--num-shards", "2", "--shard-index", "2"]), &out, &["--shard-index 2"]);
    refused(&render_args(scene_s, ply_s, out_s, &["--rot=-1"]), &out, &["--rot"]);

    // A NaN in a pose file: the file is named.
    let pose = scene.join("seq-01").join("frame-000001.pose.txt");
    let text = std::fs::read_to_string(&pose).unwrap();
    let mut values: Vec<&str> = text.split_whitespace().collect();
    values[3] = "nan"; // t_x
    let rows: Vec<String> = values.chunks(4).map(|r| r.join(" ")).collect();
    std::fs::write(&pose, rows.join("\n")).unwrap();
    refused(&render_args(scene_s, ply_s, out_s, &[]), &out, &["frame-000001.pose.txt"]);
}
