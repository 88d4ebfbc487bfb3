//! The `synth` binary: `make-scene` then `info` (text and JSON; the 7-Scenes and COLMAP layouts), a `fit` whose cap no adapter
//! can bind, a fit's resume and `--restart` (the same model on another thread count), the missing-dataset error, `coverage`, `compare --axes` and `retrieve`.

mod common;

use std::process::Command;

use common::TempDir;
use synth::shard::{manifest, Domain, Sample, SampleMeta, ShardWriter};

fn synth(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_synth")).args(args).output().expect("running synth")
}

#[test]
fn make_scene_then_info() {
    let dir = TempDir::new("cli");
    let out = dir.path().join("procedural");
    let out_s = out.to_str().unwrap();
    let made = synth(&[
        "make-scene",
        "--out",
        out_s,
        "--width",
        "40",
        "--height",
        "30",
        "--frames",
        "3",
        "--samples",
        "1",
        "--seed",
        "9",
    ]);
    assert!(made.status.success(), "{}", String::from_utf8_lossy(&made.stderr));
    assert!(String::from_utf8_lossy(&made.stdout).contains("wrote 15 frames"));

    // By name under --data-root.
    let root = dir.path().to_str().unwrap();
    let info = synth(&["info", "--scene", "procedural", "--data-root", root, "--json"]);
    assert!(info.status.success(), "{}", String::from_utf8_lossy(&info.stderr));
    let v: serde_json::Value = serde_json::from_slice(&info.stdout).unwrap();
    assert_eq!(v["layout"], "procedural");
    assert_eq!(v["pose_source"], "procedural");
    assert_eq!(v["convention"], "opencv_c2w");
    assert_eq!(v["train"]["frames"], 12);
    assert_eq!(v["test"]["frames"], 3);
    assert_eq!(v["test"]["sequences"][0], "seq-05");
    assert_eq!(v["depth"], true);
    assert_eq!(v["train"]["intrinsics"][0]["width"], 40);
    let frames = v["frames"].as_array().unwrap();
    assert_eq!(frames.len(), 15);
    assert_eq!(frames[0]["name"], "seq-01/frame-000000.color.png");
    assert_eq!(frames[0]["c2w"][3], serde_json::json!([0.0, 0.0, 0.0, 1.0]));

    // By path, as text.
    let text = synth(&["info", "--scene", out_s]);
    assert!(text.status.success());
    let t = String::from_utf8_lossy(&text.stdout);
    assert!(t.contains("procedural (7-Scenes layout + scene.json)") && t.contains("12 frames"), "{t}");
    assert!(!t.contains("\"frames\""), "text mode prints no JSON");

    // A cap no adapter can bind (84 TB of SH band 3) stops the fit before it writes anything.
    let fit_out = dir.path().join("fit");
    let fit = synth(&["fit", "--scene", out_s, "--out", fit_out.to_str().unwrap(), "--iters", "2", "--cap-max", "1000000000000"]);
    assert!(!fit.status.success());
    let err = String::from_utf8_lossy(&fit.stderr);
    assert!(err.contains("SH band-3") && err.contains("the fit's cap"), "{err}");
    assert!(!fit_out.exists(), "no output folder for a refused cap");

    // A rerun of the finished fit resumes from its last checkpoint, written at its last step,
    // with no step left to run; `--restart` fits from step 0 again.
    let fit_args = ["fit", "--scene", out_s, "--out", fit_out.to_str().unwrap(), "--iters", "4", "--checkpoint-every", "3", "--cap-max", "200"];
    let first = synth(&fit_args);
    assert!(first.status.success(), "{}", String::from_utf8_lossy(&first.stderr));
    let first_ply = std::fs::read(fit_out.join("scene.ply")).unwrap();
    let rerun = synth(&fit_args);
    let log = String::from_utf8_lossy(&rerun.stderr);
    assert!(rerun.status.success() && log.contains("at step 4"), "{log}");
    let report: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(fit_out.join("report.json")).unwrap()).unwrap();
    assert_eq!(report["steps_run_now"], 0, "a finished fit has nothing to rerun");
    let restart: Vec<&str> = fit_args.iter().copied().chain(["--restart"]).collect();
    // On one lavapipe thread instead of the machine's: other interleavings of the backward's
    // atomic adds, which its fixed-point sums do not see.
    let again = Command::new(env!("CARGO_BIN_EXE_synth")).args(&restart).env("LP_NUM_THREADS", "1").output().expect("running synth");
    let log = String::from_utf8_lossy(&again.stderr);
    assert!(again.status.success() && log.contains("--restart: starting afresh") && !log.contains("resuming"), "{log}");
    let report: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(fit_out.join("report.json")).unwrap()).unwrap();
    assert_eq!(report["steps_run_now"], 4, "a restarted fit runs every step");
    assert!(std::fs::read(fit_out.join("scene.ply")).unwrap() == first_ply, "the same fit wrote another model");
}

#[test]
fn missing_dataset_fails_with_directions() {
    let dir = TempDir::new("cli-missing");
    let out = synth(&["info", "--scene", "chess", "--data-root", dir.path().to_str().unwrap()]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("chess") && err.contains("TrainSplit.txt") && err.contains("synth make-scene"), "{err}");
}

/// `make-scene --layout colmap` then `info --json`: the COLMAP loader reads the folder by its
/// model, with the test list's split and the lifted points; a folder with no dataset names the
/// COLMAP layout among the ways to bring one.
#[test]
fn make_scene_in_the_colmap_layout_then_info() {
    let dir = TempDir::new("cli-colmap");
    let out = dir.path().join("mine");
    let out_s = out.to_str().unwrap();
    let args = ["make-scene", "--out", out_s, "--width", "40", "--height", "30", "--frames", "3", "--layout", "colmap"];
    let made = synth(&args);
    assert!(made.status.success(), "{}", String::from_utf8_lossy(&made.stderr));
    assert!(out.join("sparse/0/images.txt").is_file() && out.join("images/seq1/frame00001.png").is_file());
    let info = synth(&["info", "--scene", out_s, "--json"]);
    assert!(info.status.success(), "{}", String::from_utf8_lossy(&info.stderr));
    let v: serde_json::Value = serde_json::from_slice(&info.stdout).unwrap();
    assert_eq!((v["layout"].as_str(), v["pose_source"].as_str()), (Some("colmap"), Some("colmap")));
    assert_eq!((v["train"]["frames"].as_u64(), v["test"]["frames"].as_u64()), (Some(12), Some(3)));
    assert_eq!(v["test"]["sequences"][0], "seq5");
    assert_eq!(v["depth"], false);
    assert!(v["points"].as_u64().unwrap() > 0);

    let empty = dir.path().join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    let e = synth(&["info", "--scene", empty.to_str().unwrap()]);
    let err = String::from_utf8_lossy(&e.stderr);
    assert!(!e.status.success() && err.contains("COLMAP model") && err.contains("sparse/0"), "{err}");
}

/// `synth coverage` against an independent brute force over `synth info --json`'s cameras: the
/// nearest real training frame of each test frame, a synthetic view placed on a test frame's
/// own pose (radius 0), a method 10 cm off every test frame, and a poses.json of another split
/// refused with its file and frame named and nothing written.
#[test]
fn coverage_finds_the_nearest_trained_on_camera_and_scores_methods_by_it() {
    use glam::{DMat3, DMat4, DVec3};

    let dir = TempDir::new("coverage");
    let scene = small_scene(&dir, 4, 3);
    let (train, test) = (split_poses(&scene, "train"), split_poses(&scene, "test"));
    assert_eq!((train.len(), test.len()), (16, 4));

    // The oracle, computed here: radius max(cm, deg), the DESIGN thresholds' pairing.
    let cm_deg = |a: &DMat4, b: &DMat4| {
        let t = (a.w_axis - b.w_axis).truncate().length() * 100.0;
        let m = DMat3::from_mat4(*a).transpose() * DMat3::from_mat4(*b);
        let r = ((m.x_axis.x + m.y_axis.y + m.z_axis.z - 1.0) / 2.0).clamp(-1.0, 1.0).acos().to_degrees();
        (t, r)
    };
    let nearest = |q: &DMat4| train.iter().map(|(_, c)| cm_deg(c, q)).min_by(|a, b| a.0.max(a.1).total_cmp(&b.0.max(b.1))).unwrap();

    // One synthetic view on test frame 0's pose.
    let shards = dir.path().join("shards");
    let view = shard_sample("synthetic-000000", Domain::Synthetic, test[0].1, &test[0].0, image::RgbImage::new(8, 6));
    write_shard_set(&shards, &[], &[view]);

    // A method 10 cm off along x on every test frame, rotation exact.
    let off = |p: &DMat4| DMat4::from_translation(DVec3::new(0.1, 0.0, 0.0)) * *p;
    let entries: Vec<serde_json::Value> = test.iter().map(|(n, p)| serde_json::json!({"name": n, "c2w": splat::camera::mat4_to_rows(&off(p))})).collect();
    let method = dir.path().join("method.json");
    std::fs::write(&method, serde_json::json!({"convention": "opencv_c2w", "poses": entries}).to_string()).unwrap();

    let out = dir.path().join("report/coverage.md");
    let run = synth(&["coverage", "--scene", scene.to_str().unwrap(), "--shards", shards.to_str().unwrap(), &format!("M={}", method.display()), "--out", out.to_str().unwrap()]);
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    let stdout = String::from_utf8_lossy(&run.stdout);
    assert!(stdout.contains("4 test frames; trained-on cameras: 16 real training frames, 1 synthetic views"), "{stdout}");
    assert!(stdout.contains("| M | 4 | 10.000 | 0.000 |"), "{stdout}");
    let report: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(out.with_extension("json")).unwrap()).unwrap();
    for (k, f) in report["frames"].as_array().unwrap().iter().enumerate() {
        assert_eq!(f["name"], test[k].0.as_str());
        let (t, r) = nearest(&test[k].1);
        let got = (f["real"]["t_cm"].as_f64().unwrap(), f["real"]["r_deg"].as_f64().unwrap());
        assert!((got.0 - t).abs() < 1e-6 && (got.1 - r).abs() < 1e-6, "frame {k}: {got:?} against {:?}", (t, r));
        let all = (f["all"]["t_cm"].as_f64().unwrap(), f["all"]["r_deg"].as_f64().unwrap());
        if k == 0 {
            assert!(all.0 < 1e-6 && all.1 < 1e-3, "the synthetic view stands on frame 0: {all:?}");
        } else {
            assert_eq!(all, got, "frame {k}: the synthetic view on frame 0 is not nearer");
        }
    }
    assert!(out.with_extension("cdf.png").exists());

    // A poses.json of the training split is refused, naming the file and the frame.
    let wrong = dir.path().join("train.json");
    let train_entry = serde_json::json!({"name": train[0].0, "c2w": splat::camera::mat4_to_rows(&train[0].1)});
    std::fs::write(&wrong, serde_json::json!({"convention": "opencv_c2w", "poses": [train_entry]}).to_string()).unwrap();
    let out2 = dir.path().join("refused.md");
    let refused = synth(&["coverage", "--scene", scene.to_str().unwrap(), &format!("T={}", wrong.display()), "--out", out2.to_str().unwrap()]);
    assert!(!refused.status.success());
    let e = String::from_utf8_lossy(&refused.stderr);
    assert!(e.contains("train.json") && e.contains(&train[0].0) && e.contains("not among the frames scored"), "{e}");
    assert!(!out2.exists());

    // `--queries`: the synthetic samples of another shard folder are scored instead, by key;
    // one stands on a training camera (radius 0), one on test frame 1's pose.
    let queries = dir.path().join("queries");
    let on_train = shard_sample("synthetic-000000", Domain::Synthetic, train[3].1, &train[3].0, image::RgbImage::new(8, 6));
    let on_test = shard_sample("synthetic-000001", Domain::Synthetic, test[1].1, &test[1].0, image::RgbImage::new(8, 6));
    write_shard_set(&queries, &[], &[on_train, on_test]);
    let keyed: Vec<serde_json::Value> = [("synthetic-000000", train[3].1), ("synthetic-000001", test[1].1)].iter().map(|(k, p)| serde_json::json!({"name": k, "c2w": splat::camera::mat4_to_rows(&off(p))})).collect();
    let method = dir.path().join("keyed.json");
    std::fs::write(&method, serde_json::json!({"convention": "opencv_c2w", "poses": keyed}).to_string()).unwrap();
    let out3 = dir.path().join("queries.md");
    let run = synth(&["coverage", "--scene", scene.to_str().unwrap(), "--queries", queries.to_str().unwrap(), &format!("M={}", method.display()), "--out", out3.to_str().unwrap()]);
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    assert!(String::from_utf8_lossy(&run.stdout).contains("| M | 2 | 10.000 | 0.000 |"), "{}", String::from_utf8_lossy(&run.stdout));
    let report: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(out3.with_extension("json")).unwrap()).unwrap();
    let frames = report["frames"].as_array().unwrap();
    assert_eq!((frames[0]["name"].as_str(), frames[1]["name"].as_str()), (Some("synthetic-000000"), Some("synthetic-000001")));
    assert!(frames[0]["real"]["t_cm"].as_f64().unwrap() < 1e-9 && frames[0]["real"]["r_deg"].as_f64().unwrap() < 1e-3);
    let (t, r) = nearest(&test[1].1);
    assert!((frames[1]["real"]["t_cm"].as_f64().unwrap() - t).abs() < 1e-6 && (frames[1]["real"]["r_deg"].as_f64().unwrap() - r).abs() < 1e-6);
}

/// A 40x30 procedural scene of `frames` frames per path under `dir/scene`.
fn small_scene(dir: &TempDir, frames: u32, seed: u32) -> std::path::PathBuf {
    let scene = dir.path().join("scene");
    let (frames, seed) = (frames.to_string(), seed.to_string());
    let made = synth(&["make-scene", "--out", scene.to_str().unwrap(), "--width", "40", "--height", "30", "--frames", &frames, "--samples", "1", "--seed", &seed]);
    assert!(made.status.success(), "{}", String::from_utf8_lossy(&made.stderr));
    scene
}

/// `(name, camera-to-world)` of every frame of `split`, as `synth info --json` prints them.
fn split_poses(scene: &std::path::Path, split: &str) -> Vec<(String, glam::DMat4)> {
    let info = synth(&["info", "--scene", scene.to_str().unwrap(), "--json"]);
    assert!(info.status.success(), "{}", String::from_utf8_lossy(&info.stderr));
    let v: serde_json::Value = serde_json::from_slice(&info.stdout).unwrap();
    let pose = |f: &serde_json::Value| {
        let r: Vec<Vec<f64>> = serde_json::from_value(f["c2w"].clone()).unwrap();
        glam::DMat4::from_cols_array_2d(&[0, 1, 2, 3].map(|c| [r[0][c], r[1][c], r[2][c], r[3][c]]))
    };
    let frames = v["frames"].as_array().unwrap();
    frames.iter().filter(|f| f["split"] == split).map(|f| (f["name"].as_str().unwrap().to_string(), pose(f))).collect()
}

/// A shard sample at pose `c2w` with image `rgb` (its maps are placeholders: these tests read
/// poses and pixels only).
fn shard_sample(key: &str, domain: Domain, c2w: glam::DMat4, source: &str, rgb: image::RgbImage) -> Sample {
    let (w, h, g) = (rgb.width(), rgb.height(), 2u32);
    Sample {
        key: key.into(),
        meta: SampleMeta {
            pinhole: splat::camera::CameraJson { c2w: splat::camera::mat4_to_rows(&c2w), fx: w as f64, fy: w as f64, cx: w as f64 / 2.0, cy: h as f64 / 2.0, width: w, height: h },
            grid: g,
            domain,
            source: source.into(),
        },
        rgb,
        depth: vec![1.0; (w * h) as usize],
        rays: vec![[0.0, 0.0, 1.0]; (g * g) as usize],
        points: vec![[0.0, 0.0, 1.0]; (g * g) as usize],
    }
}

/// A complete shard folder: one real and one synthetic shard (each left out when empty) and
/// its manifest.
fn write_shard_set(dir: &std::path::Path, real: &[Sample], synthetic: &[Sample]) {
    std::fs::create_dir_all(dir).unwrap();
    let parts: Vec<(Domain, &[Sample])> = [(Domain::Real, real), (Domain::Synthetic, synthetic)].into_iter().filter(|(_, s)| !s.is_empty()).collect();
    let planned = manifest::Planned { shards: parts.len(), real_samples: real.len(), synthetic_samples: synthetic.len() };
    let mut m = manifest::Manifest::new(serde_json::json!({}), planned, None);
    for (index, (domain, samples)) in parts.into_iter().enumerate() {
        let mut writer = ShardWriter::create(&dir.join(domain.shard_file(0)), domain, index).unwrap();
        for s in samples {
            writer.append(s).unwrap();
        }
        m.record(writer.finish().unwrap());
    }
    manifest::write_manifest(dir, &m).unwrap();
}

/// `synth retrieve` over shards holding the training frames' own images: each training frame
/// retrieves itself (error 0, the oracle being its own pose), a test frame gets a database
/// pose, and a missing shard folder is named with nothing written.
#[test]
fn retrieve_finds_a_frame_itself_and_gives_test_frames_database_poses() {
    let dir = TempDir::new("retrieve");
    let scene = small_scene(&dir, 3, 5);
    let train = split_poses(&scene, "train");
    let real: Vec<Sample> = train
        .iter()
        .enumerate()
        .map(|(k, (name, c2w))| {
            let img = image::open(scene.join(name)).unwrap().to_rgb8();
            shard_sample(&format!("real-{k:06}"), Domain::Real, *c2w, name, image::imageops::resize(&img, 32, 24, image::imageops::FilterType::Triangle))
        })
        .collect();
    let shards = dir.path().join("shards");
    write_shard_set(&shards, &real, &[]);

    let own = dir.path().join("train.json");
    let run = synth(&["retrieve", "--scene", scene.to_str().unwrap(), "--shards", shards.to_str().unwrap(), "--split", "train", "--real-only", "--out", own.to_str().unwrap()]);
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    let file = synth::poses::read_poses(&own).unwrap();
    assert_eq!(file.poses.len(), train.len());
    for (e, (name, c2w)) in file.poses.iter().zip(&train) {
        assert_eq!(&e.name, name);
        assert!(e.c2w.abs_diff_eq(*c2w, 1e-9), "{name} retrieved another frame: {:?}", e.note);
    }

    let test = dir.path().join("test.json");
    let run = synth(&["retrieve", "--scene", scene.to_str().unwrap(), "--shards", shards.to_str().unwrap(), "--out", test.to_str().unwrap()]);
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    let file = synth::poses::read_poses(&test).unwrap();
    let test_gt = split_poses(&scene, "test");
    assert_eq!(file.poses.len(), test_gt.len());
    for (e, (name, gt)) in file.poses.iter().zip(&test_gt) {
        assert!(train.iter().any(|(_, c)| e.c2w.abs_diff_eq(*c, 1e-9)), "{name}: not a database pose");
        let t_cm = (e.c2w.w_axis - gt.w_axis).truncate().length() * 100.0;
        assert!((e.t_err_cm.unwrap() - t_cm).abs() < 1e-6, "{name}: {:?} against {t_cm}", e.t_err_cm);
    }

    let out = dir.path().join("none.json");
    let missing = dir.path().join("no-shards");
    let run = synth(&["retrieve", "--scene", scene.to_str().unwrap(), "--shards", missing.to_str().unwrap(), "--out", out.to_str().unwrap()]);
    assert!(!run.status.success());
    let e = String::from_utf8_lossy(&run.stderr);
    assert!(e.contains("no-shards"), "{e}");
    assert!(!out.exists());
}

#[test]
fn compare_axes_reads_an_orbit_and_a_forward_step_in_the_camera_axes() {
    use glam::{DMat3, DMat4, DVec3};

    let dir = TempDir::new("compare-axes");
    let pose = |r: DMat3, c: DVec3| DMat4::from_cols(r.x_axis.extend(0.0), r.y_axis.extend(0.0), r.z_axis.extend(0.0), c.extend(1.0));
    // Eight true cameras turned every which way, so that world and camera axes differ.
    let truth: Vec<DMat4> = (0..8).map(|i| pose(DMat3::from_euler(glam::EulerRot::YXZ, 0.8 * i as f64, 0.1 * i as f64 - 0.3, 0.05 * i as f64), DVec3::new(0.3 * i as f64, -0.2, 1.0 - 0.1 * i as f64))).collect();
    let write = |name: &str, est: &dyn Fn(usize, &DMat4) -> DMat4| {
        let entries: Vec<serde_json::Value> = truth
            .iter()
            .enumerate()
            .map(|(i, g)| serde_json::json!({"name": format!("f{i}"), "c2w": splat::camera::mat4_to_rows(&est(i, g)), "gt_c2w": splat::camera::mat4_to_rows(g)}))
            .collect();
        let path = dir.path().join(name);
        std::fs::write(&path, serde_json::json!({"convention": "opencv_c2w", "poses": entries}).to_string()).unwrap();
        path
    };
    // Orbit: frame i turned by phi_i = (i - 3.5) deg about the point 2 m ahead of it, kept in view.
    let pivot_m = 2.0;
    let phi = |i: usize| (i as f64 - 3.5).to_radians();
    let orbit = write("orbit.json", &|i, g| {
        let r = DMat3::from_mat4(*g);
        let c = g.w_axis.truncate() + r * (pivot_m * DVec3::new(-phi(i).sin(), 0.0, 1.0 - phi(i).cos()));
        pose(r * DMat3::from_rotation_y(phi(i)), c)
    });
    // Forward: each camera 7 cm along its own view direction, rotation exact.
    let forward = write("forward.json", &|_, g| {
        let r = DMat3::from_mat4(*g);
        pose(r, g.w_axis.truncate() + r * DVec3::new(0.0, 0.0, 0.07))
    });

    let out = dir.path().join("report/axes.md");
    let run = synth(&["compare", &format!("orbit={}", orbit.display()), &format!("forward={}", forward.display()), "--axes", "--out", out.to_str().unwrap()]);
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    let rows: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(out.with_extension("json")).unwrap()).unwrap();
    let (o, f) = (&rows[0]["axes"], &rows[1]["axes"]);
    let num = |v: &serde_json::Value, k: &str| v[k].as_f64().unwrap_or_else(|| panic!("{k} in {v}"));
    // |phi| over the eight frames: 0.5, 0.5, 1.5, 1.5, 2.5, 2.5, 3.5, 3.5 deg, median 2.
    assert!((num(o, "median_abs_yaw_deg") - 2.0).abs() < 1e-9, "{o}");
    assert!((num(o, "yaw_pivot_m") - pivot_m).abs() < 1e-3 * pivot_m && num(o, "yaw_x_corr") < -0.9999, "{o}");
    assert!(num(o, "median_abs_pitch_deg") < 1e-6 && num(o, "median_abs_roll_deg") < 1e-6 && num(o, "median_abs_y_cm") < 1e-6, "{o}");
    assert!((num(f, "median_abs_z_cm") - 7.0).abs() < 1e-9 && num(f, "median_abs_x_cm") < 1e-9 && num(f, "median_abs_yaw_deg") < 1e-6, "{f}");
    // No yaw at all: the coupling is undefined and says so (JSON null), not 0.
    assert!(f["yaw_x_corr"].is_null() && f["yaw_pivot_m"].is_null(), "{f}");
    let md = std::fs::read_to_string(&out).unwrap();
    assert!(md.contains("| method | n | pitch deg | yaw deg |") && md.contains("| forward | 8 | 0.000 | 0.000 | 0.000 | 0.000 | 0.000 | 7.000 |"), "{md}");
    let png = image::open(out.with_extension("axes.png")).unwrap();
    assert_eq!((png.width(), png.height()), synth::plots::SCATTER_SIZE);

    // Without --axes the JSON has no axes and no scatter is drawn.
    let plain = dir.path().join("plain.md");
    let run = synth(&["compare", &format!("orbit={}", orbit.display()), "--out", plain.to_str().unwrap()]);
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    let rows: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(plain.with_extension("json")).unwrap()).unwrap();
    assert!(rows[0].get("axes").is_none() && !plain.with_extension("axes.png").exists());

    // Stored errors without a ground truth score the plain table but cannot be split: refused,
    // naming the file, nothing written.
    let bare = dir.path().join("bare.json");
    let entry = serde_json::json!({"name": "f0", "c2w": splat::camera::mat4_to_rows(&truth[0]), "t_err_cm": 1.0, "r_err_deg": 1.0});
    std::fs::write(&bare, serde_json::json!({"convention": "opencv_c2w", "poses": [entry]}).to_string()).unwrap();
    let refused_out = dir.path().join("refused.md");
    let run = synth(&["compare", &format!("bare={}", bare.display()), "--axes", "--out", refused_out.to_str().unwrap()]);
    assert!(!run.status.success());
    let e = String::from_utf8_lossy(&run.stderr);
    assert!(e.contains("bare.json") && e.contains("--axes needs every scored entry's gt_c2w"), "{e}");
    assert!(!refused_out.exists() && !refused_out.with_extension("json").exists());
}
