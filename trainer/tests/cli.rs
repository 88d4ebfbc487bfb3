//! `trainer fit` / `trainer eval` from the command line on a tiny procedural scene whose real
//! frames are written into shards here (by `synth::shard`, not by `synth render`): training
//! runs and resumes, eval's poses.json carries errors that agree with an independent
//! computation from its poses, eval-shards agrees with eval on the same frames, and bad input
//! is named.
use std::path::{Path, PathBuf};
use std::process::Command;

use glam::{DMat3, DMat4};
use synth::shard::manifest::{write_manifest, Planned};
use synth::shard::{Domain, Manifest, Sample, SampleMeta, ShardWriter};

const SIZE: u32 = 64;
const GRID: u32 = 4;

fn tmp(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("trainer-cli-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn make_scene(dir: &Path) -> PathBuf {
    let scene = dir.join("scene");
    let config = synth::dataset::procedural::MakeSceneConfig { width: SIZE, height: SIZE, frames_per_sequence: 6, samples: 1, train_sequences: 2, ..Default::default() };
    synth::dataset::procedural::make_scene(&scene, &config).unwrap();
    scene
}

/// The scene's training frames as real samples in one shard with a complete manifest.
fn write_shards(scene: &Path, dir: &Path) -> PathBuf {
    write_shards_as(scene, &dir.join("shards"), None)
}

/// The scene's training frames as real samples, and when `synthetic` is given, as synthetic
/// samples too, each image passed through it (same poses, same targets), in folder `shards`.
fn write_shards_as(scene: &Path, shards: &Path, synthetic: Option<&dyn Fn(&image::RgbImage) -> image::RgbImage>) -> PathBuf {
    let ds = synth::dataset::Dataset::load(scene, &Default::default()).unwrap();
    std::fs::create_dir_all(shards).unwrap();
    let frames = ds.frames(synth::dataset::Split::Train);
    let mut domains = vec![(Domain::Real, None)];
    if let Some(f) = synthetic {
        domains.push((Domain::Synthetic, Some(f)));
    }
    let mut m = Manifest::new(serde_json::json!({}), Planned { shards: domains.len(), real_samples: frames.len(), synthetic_samples: if synthetic.is_some() { frames.len() } else { 0 } }, None);
    // Shard indices run over both domains (real 0, synthetic 1), file names per domain, as
    // `synth render` numbers them.
    for (index, (domain, image_of)) in domains.into_iter().enumerate() {
        let mut w = ShardWriter::create(&shards.join(domain.shard_file(0)), domain, index).unwrap();
        for (i, f) in frames.iter().enumerate() {
            let cam = f.camera;
            let d = synth::maps::patch_rays_cam(&cam, GRID);
            let f32s = |v: Vec<glam::DVec3>| v.iter().map(|p| [p.x as f32, p.y as f32, p.z as f32]).collect();
            let rgb = f.load_rgb().unwrap();
            let (key, rgb) = match image_of {
                None => (format!("real{i:04}"), rgb),
                Some(g) => (format!("synthetic{i:04}"), g(&rgb)),
            };
            w.append(&Sample {
                key,
                meta: SampleMeta { pinhole: splat::camera::CameraJson { c2w: splat::camera::mat4_to_rows(&cam.c2w), fx: cam.fx, fy: cam.fy, cx: cam.cx, cy: cam.cy, width: SIZE, height: SIZE }, grid: GRID, domain, source: f.name.clone() },
                rgb,
                depth: vec![0.0; (SIZE * SIZE) as usize],
                rays: f32s(synth::maps::world_rays(&cam.c2w, &d)),
                points: f32s(synth::maps::world_points(&cam.c2w, &d)),
            })
            .unwrap();
        }
        m.record(w.finish().unwrap());
    }
    write_manifest(shards, &m).unwrap();
    shards.to_path_buf()
}

fn trainer(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_trainer")).args(args).output().unwrap()
}

fn rotation_deg(a: &DMat4, b: &DMat4) -> f64 {
    let (ra, rb) = (DMat3::from_mat4(*a), DMat3::from_mat4(*b));
    let m = ra.transpose() * rb;
    (((m.x_axis.x + m.y_axis.y + m.z_axis.z) - 1.0) / 2.0).clamp(-1.0, 1.0).acos().to_degrees()
}

#[test]
fn fit_resumes_and_eval_writes_errors_that_agree_with_its_poses() {
    let dir = tmp("fit");
    let scene = make_scene(&dir);
    let shards = write_shards(&scene, &dir);
    let out = dir.join("run");
    let s = |p: &Path| p.to_str().unwrap().to_string();
    let fit_args = ["fit", "--shards", &s(&shards), "--out", &s(&out), "--epochs", "2", "--batch-size", "4", "--ema-decay", "0.995"];
    let r = trainer(&fit_args);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let meta: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(out.join("checkpoint/checkpoint.json")).unwrap()).unwrap();
    assert_eq!(meta["epochs_done"], 2);
    assert!(out.join("curve.png").is_file());
    // The weight average is saved beside the trained weights and has seen every step.
    assert!(out.join("checkpoint/ema.bpk").is_file());
    assert_eq!(meta["ema_decay"], 0.995);
    assert_eq!(meta["ema_updates"], meta["step"]);
    // The same command again resumes after the last epoch and trains no more.
    let r = trainer(&fit_args);
    assert!(r.status.success());
    assert!(String::from_utf8_lossy(&r.stderr).contains("resuming"), "{}", String::from_utf8_lossy(&r.stderr));
    // `--restart` trains the run again from its first epoch, and leaves a whole checkpoint:
    // the same weights, saved to the same bytes (parameter ids numbered by position).
    let weights = std::fs::read(out.join("checkpoint/model.bpk")).unwrap();
    let restart: Vec<&str> = fit_args.iter().copied().chain(["--restart"]).collect();
    let r = trainer(&restart);
    let log = String::from_utf8_lossy(&r.stderr);
    assert!(r.status.success() && log.contains("--restart: starting afresh") && log.contains("epoch   1/2") && !log.contains("resuming"), "{log}");
    let again: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(out.join("checkpoint/checkpoint.json")).unwrap()).unwrap();
    assert_eq!((&again["epochs_done"], &again["step"]), (&meta["epochs_done"], &meta["step"]));
    assert!(std::fs::read(out.join("checkpoint/model.bpk")).unwrap() == weights, "a restarted run saved other model.bpk bytes");

    let poses = dir.join("poses.json");
    let r = trainer(&["eval", "--checkpoint", &s(&out), "--scene", &s(&scene), "--split", "test", "--out", &s(&poses)]);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    assert!(String::from_utf8_lossy(&r.stdout).contains("median cm"));
    assert!(String::from_utf8_lossy(&r.stderr).contains("ema.bpk"), "eval scores the weight average: {}", String::from_utf8_lossy(&r.stderr));
    let file = synth::poses::read_poses(&poses).unwrap();
    assert!(!file.poses.is_empty());
    for e in &file.poses {
        let gt = e.gt_c2w.expect("ground truth filled in");
        let t = (e.c2w.w_axis.truncate() - gt.w_axis.truncate()).length() * 100.0;
        assert!((e.t_err_cm.unwrap() - t).abs() < 1e-6, "{}: t error", e.name);
        assert!((e.r_err_deg.unwrap() - rotation_deg(&e.c2w, &gt)).abs() < 1e-6, "{}: r error", e.name);
        assert!(e.t_err_cm.unwrap().is_finite() && e.r_err_deg.unwrap().is_finite());
    }
    assert!(poses.with_extension("cdf.png").is_file());
    eval_shards_scores_the_shards_as_eval_scores_the_split(&dir, &out, &scene, &shards);
    probe_domain_reads_the_domain_and_nothing_else(&dir, &out, &scene);
    // `--weights raw` scores the last step's weights: other poses than the average's.
    let raw = dir.join("raw.json");
    let r = trainer(&["eval", "--checkpoint", &s(&out), "--scene", &s(&scene), "--split", "test", "--out", &s(&raw), "--weights", "raw"]);
    assert!(r.status.success() && String::from_utf8_lossy(&r.stderr).contains("model.bpk"), "{}", String::from_utf8_lossy(&r.stderr));
    let raw = synth::poses::read_poses(&raw).unwrap();
    assert_eq!(raw.poses.len(), file.poses.len());
    assert!(raw.poses.iter().zip(&file.poses).any(|(a, b)| (a.c2w.w_axis - b.c2w.w_axis).length() > 1e-6), "raw and averaged weights gave the same poses");
    // A checkpoint of another version's shape is replaced by a fresh run; one that is not JSON
    // is an error that names it.
    let json = out.join("checkpoint/checkpoint.json");
    std::fs::write(&json, r#"{"format": "an older one"}"#).unwrap();
    let r = trainer(&fit_args);
    let log = String::from_utf8_lossy(&r.stderr);
    assert!(r.status.success() && log.contains("written by another version") && log.contains("epoch   2/2"), "{log}");
    std::fs::write(&json, "{\"epochs").unwrap();
    let r = trainer(&fit_args);
    let log = String::from_utf8_lossy(&r.stderr);
    assert!(!r.status.success() && log.contains("checkpoint.json") && log.contains("not a trainer checkpoint"), "{log}");
    std::fs::remove_dir_all(&dir).ok();
}

/// `trainer eval-shards` on the training frames read from their shards gives the poses that
/// `trainer eval --split train` gives from the scene's files; shards rendered around the test
/// split are scored but not trained on.
fn eval_shards_scores_the_shards_as_eval_scores_the_split(dir: &Path, run: &Path, scene: &Path, shards: &Path) {
    let s = |p: &Path| p.to_str().unwrap().to_string();
    let from_split = dir.join("train.json");
    let r = trainer(&["eval", "--checkpoint", &s(run), "--scene", &s(scene), "--split", "train", "--out", &s(&from_split)]);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let from_shards = dir.join("shards.json");
    let r = trainer(&["eval-shards", "--checkpoint", &s(run), "--shards", &s(shards), "--domain", "real", "--out", &s(&from_shards)]);
    assert!(r.status.success() && String::from_utf8_lossy(&r.stdout).contains("median cm"), "{}", String::from_utf8_lossy(&r.stderr));
    let (a, b) = (synth::poses::read_poses(&from_split).unwrap(), synth::poses::read_poses(&from_shards).unwrap());
    assert_eq!(a.poses.len(), b.poses.len());
    for (i, (x, y)) in a.poses.iter().zip(&b.poses).enumerate() {
        assert_eq!(y.name, format!("real{i:04}"));
        assert!(x.c2w.abs_diff_eq(y.c2w, 1e-9) && x.gt_c2w == y.gt_c2w, "{} against {}", x.name, y.name);
        assert_eq!((x.t_err_cm, x.r_err_deg), (y.t_err_cm, y.r_err_deg));
    }
    assert!(from_shards.with_extension("cdf.png").is_file());
    let none = dir.join("none.json");
    let r = trainer(&["eval-shards", "--checkpoint", &s(run), "--shards", &s(shards), "--out", &s(&none)]);
    assert!(!r.status.success() && String::from_utf8_lossy(&r.stderr).contains("no synthetic samples"), "{}", String::from_utf8_lossy(&r.stderr));
    assert!(!none.exists());

    let held_out = dir.join("held-out");
    std::fs::create_dir_all(&held_out).unwrap();
    std::fs::copy(shards.join(Domain::Real.shard_file(0)), held_out.join(Domain::Real.shard_file(0))).unwrap();
    let mut m = synth::shard::manifest::read_manifest(shards).unwrap();
    m.settings = serde_json::json!({ "around": "test" });
    write_manifest(&held_out, &m).unwrap();
    let r = trainer(&["eval-shards", "--checkpoint", &s(run), "--shards", &s(&held_out), "--domain", "real", "--out", &s(&dir.join("held.json"))]);
    assert!(r.status.success() && String::from_utf8_lossy(&r.stderr).contains("of the test split"), "{}", String::from_utf8_lossy(&r.stderr));
    let refit = dir.join("refit");
    let r = trainer(&["fit", "--shards", &s(&held_out), "--out", &s(&refit), "--epochs", "1"]);
    let err = String::from_utf8_lossy(&r.stderr);
    assert!(!r.status.success() && err.contains("manifest.json") && err.contains("around the test split"), "{err}");
    assert!(!refit.join("checkpoint").exists());
}

/// `trainer probe-domain` on renders that are the photos themselves finds no domain (each
/// photo and its twin share a fold and a feature, so exactly one of the two is classified
/// right: 0.5, and the network's own classifier too); on noise images in the renders' place
/// the linear probe separates the two. Bad settings are refused and write nothing.
fn probe_domain_reads_the_domain_and_nothing_else(dir: &Path, run: &Path, scene: &Path) {
    let s = |p: &Path| p.to_str().unwrap().to_string();
    let same = write_shards_as(scene, &dir.join("twins"), Some(&|rgb: &image::RgbImage| rgb.clone()));
    let out = dir.join("probe-twins.json");
    let r = trainer(&["probe-domain", "--checkpoint", &s(run), "--shards", &s(&same), "--folds", "3", "--out", &s(&out)]);
    assert!(r.status.success() && String::from_utf8_lossy(&r.stdout).contains("linear probe"), "{}", String::from_utf8_lossy(&r.stderr));
    let report: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    let frames = report["n_real"].as_u64().unwrap();
    assert!(frames >= 6 && report["n_synthetic"] == report["n_real"], "{report}");
    let branches = report["branches"].as_array().unwrap();
    assert_eq!(branches.iter().map(|b| b["branch"].as_str().unwrap()).collect::<Vec<_>>(), ["ray", "point"]);
    for b in branches {
        assert_eq!(b["probe_accuracy"], 0.5, "{b}");
        assert_eq!(b["classifier_accuracy"], 0.5, "{b}");
        assert!((b["logit_mean_real"].as_f64().unwrap() - b["logit_mean_synthetic"].as_f64().unwrap()).abs() < 1e-6, "{b}");
    }
    // Renders of another kind altogether (each pixel white noise, hashed from its place).
    let noise = write_shards_as(scene, &dir.join("noise"), Some(&|rgb: &image::RgbImage| {
        image::RgbImage::from_fn(rgb.width(), rgb.height(), |x, y| {
            let h = (x.wrapping_mul(73_856_093) ^ y.wrapping_mul(19_349_663)).wrapping_mul(2_654_435_761);
            image::Rgb([(h >> 8) as u8, (h >> 16) as u8, (h >> 24) as u8])
        })
    }));
    let out = dir.join("probe-noise.json");
    let r = trainer(&["probe-domain", "--checkpoint", &s(run), "--shards", &s(&noise), "--folds", "3", "--out", &s(&out)]);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let report: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    for b in report["branches"].as_array().unwrap() {
        assert!(b["probe_accuracy"].as_f64().unwrap() >= 0.9, "noise against photos: {b}");
    }
    // The synthetic samples from another folder: the training photos against their twins.
    let out = dir.join("probe-two-folders.json");
    let r = trainer(&["probe-domain", "--checkpoint", &s(run), "--shards", &s(&dir.join("shards")), "--synthetic-shards", &s(&same), "--folds", "3", "--out", &s(&out)]);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let two: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    assert_eq!(two["branches"][0]["probe_accuracy"], 0.5);
    // A folder without renders, and too many folds, are refused, naming the problem.
    let bad = dir.join("probe-bad.json");
    let r = trainer(&["probe-domain", "--checkpoint", &s(run), "--shards", &s(&dir.join("shards")), "--out", &s(&bad)]);
    let err = String::from_utf8_lossy(&r.stderr);
    assert!(!r.status.success() && err.contains("synthetic samples") && err.contains("--folds"), "{err}");
    let r = trainer(&["probe-domain", "--checkpoint", &s(run), "--shards", &s(&same), "--folds", "1", "--out", &s(&bad)]);
    assert!(!r.status.success() && String::from_utf8_lossy(&r.stderr).contains("--folds 1"));
    assert!(!bad.exists());
}

/// A run killed in the middle of an epoch, run again, resumes after its last checkpoint and
/// ends with the bytes of a run that was never stopped: the weights, the weight average and
/// the optimizer state (each epoch's sample order, real-set cycling, augmentation draws,
/// stochastic-depth masks and the loss normalisation come back from the checkpoint and the
/// seed, not from the process). With drop-path it failed before the masks had their own
/// per-step stream (they came from the backend's global RNG, which no checkpoint holds).
#[test]
fn a_killed_run_resumes_to_the_bytes_of_one_never_stopped() {
    const EPOCHS: u64 = 4;
    let dir = tmp("resume");
    let scene = make_scene(&dir);
    let halve = |img: &image::RgbImage| image::RgbImage::from_fn(img.width(), img.height(), |x, y| image::Rgb(img.get_pixel(x, y).0.map(|c| c / 2)));
    let shards = write_shards_as(&scene, &dir.join("shards"), Some(&halve));
    let s = |p: &Path| p.to_str().unwrap().to_string();
    let epochs = EPOCHS.to_string();
    let args = |out: &Path| -> Vec<String> {
        ["fit", "--shards", &s(&shards), "--out", &s(out), "--epochs", &epochs, "--batch-size", "2", "--ema-decay", "0.9", "--rot-aug", "5", "--drop-path", "0.2"].map(String::from).to_vec()
    };
    let whole = dir.join("whole");
    let r = Command::new(env!("CARGO_BIN_EXE_trainer")).args(args(&whole)).output().unwrap();
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));

    let killed = dir.join("killed");
    // The checkpoint a rerun resumes from: `checkpoint.old` where the kill fell between a
    // save's two renames.
    let epochs_done = || -> u64 {
        let Ok(Some(dir)) = trainer::train::checkpoint_dir(&killed) else { return 0 };
        trainer::train::read_meta(&dir).map_or(0, |m| m.epochs_done as u64)
    };
    let mut child = Command::new(env!("CARGO_BIN_EXE_trainer")).args(args(&killed)).stderr(std::process::Stdio::null()).spawn().unwrap();
    while epochs_done() == 0 {
        assert!(child.try_wait().unwrap().is_none(), "the run ended before its first checkpoint");
        std::thread::sleep(std::time::Duration::from_millis(2));
    }
    child.kill().unwrap();
    child.wait().unwrap();
    let at_kill = epochs_done();
    assert!(at_kill < EPOCHS, "killed after the last epoch: nothing left to resume");

    let r = Command::new(env!("CARGO_BIN_EXE_trainer")).args(args(&killed)).output().unwrap();
    let log = String::from_utf8_lossy(&r.stderr);
    assert!(r.status.success() && log.contains(&format!("after epoch {at_kill}")), "{log}");
    for file in ["model.bpk", "ema.bpk", "optim.bpk"] {
        let (a, b) = (std::fs::read(whole.join("checkpoint").join(file)).unwrap(), std::fs::read(killed.join("checkpoint").join(file)).unwrap());
        assert!(a == b, "{file}: the resumed run (killed after epoch {at_kill}) saved other bytes than the run never stopped");
    }
    // Its curve counts the seconds of both processes: they rise epoch to epoch across the resume.
    let curve: serde_json::Value = serde_json::from_slice(&std::fs::read(killed.join("curve.json")).unwrap()).unwrap();
    let seconds: Vec<f64> = curve.as_array().unwrap().iter().map(|c| c["seconds"].as_f64().unwrap()).collect();
    assert!(seconds.len() == EPOCHS as usize && seconds.windows(2).all(|w| w[1] > w[0]), "{seconds:?}");
    std::fs::remove_dir_all(&dir).ok();
}

/// `trainer ablate` one row at a time: the second call trains only its row, and its table holds
/// the first call's row too, scored from the same checkpoint (not trained again, even with
/// `--restart`), with the GRLoc / APR ratio of the two.
#[test]
fn ablate_one_row_at_a_time_fills_one_table() {
    let dir = tmp("ablate");
    let scene = make_scene(&dir);
    let shards = write_shards(&scene, &dir);
    let out = dir.join("ablate");
    let s = |p: &Path| p.to_str().unwrap().to_string();
    let ablate_for = |epochs: &str, row: &str, extra: &[&str]| {
        let (shards_arg, scene_arg, out_arg) = (s(&shards), s(&scene), s(&out));
        let mut args = vec!["ablate", "--shards", &shards_arg, "--scene", &scene_arg, "--out", &out_arg, "--epochs", epochs, "--batch-size", "4", "--seeds", "3", "--only", row];
        args.extend_from_slice(extra);
        let r = trainer(&args);
        assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
        let table: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(out.join("ablation.json")).unwrap()).unwrap();
        (String::from_utf8_lossy(&r.stderr).to_string(), table)
    };
    let (_, first) = ablate_for("1", "APR", &[]);
    let apr_meta = std::fs::read(out.join("apr/seed-3/checkpoint/checkpoint.json")).unwrap();
    // --restart restarts the rows asked for, not the ones found.
    let (log, second) = ablate_for("1", "GRLoc", &["--restart"]);
    let labels: Vec<&str> = second["rows"].as_array().unwrap().iter().map(|r| r["label"].as_str().unwrap()).collect();
    assert_eq!(labels, ["APR", "GRLoc"], "{log}");
    assert_eq!(second["rows"][0], first["rows"][0], "APR scored again from its checkpoint gives its first scores");
    let apr_curve: serde_json::Value = serde_json::from_slice(&std::fs::read(out.join("apr/seed-3/curve.json")).unwrap()).unwrap();
    assert_eq!(second["rows"][0]["train_seconds"], apr_curve[0]["seconds"], "a row's training seconds are its curve's");
    assert!(log.contains("APR seed 3: trained before"), "{log}");
    assert_eq!(std::fs::read(out.join("apr/seed-3/checkpoint/checkpoint.json")).unwrap(), apr_meta, "APR was not trained again");
    let md = std::fs::read_to_string(out.join("ablation.md")).unwrap();
    assert!(md.contains("GRLoc / APR (seed means)"), "{md}");
    assert!(md.contains("for 1 epoch at batch 4, each variant's default learning rate, backbone nano"), "{md}");
    assert_eq!((&second["settings"]["epochs"], &second["settings"]["batch_size"]), (&serde_json::json!(1), &serde_json::json!(4)));
    assert_eq!(second["settings"]["shards"], serde_json::json!(s(&shards)));
    // Other settings make another table: the 1-epoch APR is not a row of a 2-epoch one.
    let (log, third) = ablate_for("2", "GRLoc", &[]);
    let labels: Vec<&str> = third["rows"].as_array().unwrap().iter().map(|r| r["label"].as_str().unwrap()).collect();
    assert_eq!(labels, ["GRLoc"], "{log}");
    assert_eq!(third["settings"]["epochs"], serde_json::json!(2), "the table says its own schedule");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn bad_inputs_are_named_and_write_nothing() {
    let dir = tmp("bad");
    let s = |p: &Path| p.to_str().unwrap().to_string();
    let missing = dir.join("no-shards");
    let r = trainer(&["fit", "--shards", &s(&missing), "--out", &s(&dir.join("o"))]);
    assert!(!r.status.success());
    assert!(String::from_utf8_lossy(&r.stderr).contains("no-shards"), "{}", String::from_utf8_lossy(&r.stderr));
    assert!(!dir.join("o").join("checkpoint").exists());
    // Settings refused before any data is read, each by its flag.
    for (flag, value) in [("--real-per-step", "3"), ("--real-per-step", "0"), ("--drop-path", "1.5"), ("--ema-decay", "1")] {
        let r = trainer(&["fit", "--shards", &s(&missing), "--out", &s(&dir.join("o")), "--devices", "0,1", flag, value]);
        let err = String::from_utf8_lossy(&r.stderr);
        assert!(!r.status.success() && err.contains(&format!("{flag} {value}")), "{flag} {value}: {err}");
    }
    assert!(!dir.join("o").exists());
    let r = trainer(&["eval", "--checkpoint", &s(&dir), "--scene", "x", "--out", &s(&dir.join("p.json"))]);
    assert!(!r.status.success());
    assert!(String::from_utf8_lossy(&r.stderr).contains("no trainer checkpoint"), "{}", String::from_utf8_lossy(&r.stderr));
    assert!(!dir.join("p.json").exists());
    // A query list is read before the network: its bad line is named, nothing is written.
    std::fs::write(dir.join("queries.txt"), "a.png FISHEYE_X 64 48 1 2 3\n").unwrap();
    let r = trainer(&["localize", "--checkpoint", &s(&dir), "--queries", &s(&dir.join("queries.txt")), "--out", &s(&dir.join("p.json"))]);
    let err = String::from_utf8_lossy(&r.stderr);
    assert!(!r.status.success() && err.contains("queries.txt: line 1") && err.contains("FISHEYE_X"), "{err}");
    assert!(!dir.join("p.json").exists());
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn every_subcommand_parses_its_help() {
    // clap checks argument ids only when a command is built: a clash panics here, not in use.
    for sub in ["fit", "eval", "eval-shards", "localize", "bench", "ablate", "probe-domain"] {
        let r = trainer(&[sub, "--help"]);
        assert!(r.status.success(), "trainer {sub} --help: {}", String::from_utf8_lossy(&r.stderr));
    }
}
