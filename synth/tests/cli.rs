//! The `synth` binary: `make-scene` then `info` (text and JSON), a `fit` whose cap no adapter
//! can bind, a fit's resume and `--restart`, and the missing-dataset error.

mod common;

use std::process::Command;

use common::TempDir;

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
    let rerun = synth(&fit_args);
    let log = String::from_utf8_lossy(&rerun.stderr);
    assert!(rerun.status.success() && log.contains("at step 4"), "{log}");
    let report: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(fit_out.join("report.json")).unwrap()).unwrap();
    assert_eq!(report["steps_run_now"], 0, "a finished fit has nothing to rerun");
    let restart: Vec<&str> = fit_args.iter().copied().chain(["--restart"]).collect();
    let again = synth(&restart);
    let log = String::from_utf8_lossy(&again.stderr);
    assert!(again.status.success() && log.contains("--restart: starting afresh") && !log.contains("resuming"), "{log}");
    let report: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(fit_out.join("report.json")).unwrap()).unwrap();
    assert_eq!(report["steps_run_now"], 4, "a restarted fit runs every step");
}

#[test]
fn missing_dataset_fails_with_directions() {
    let dir = TempDir::new("cli-missing");
    let out = synth(&["info", "--scene", "chess", "--data-root", dir.path().to_str().unwrap()]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("chess") && err.contains("TrainSplit.txt") && err.contains("synth make-scene"), "{err}");
}
