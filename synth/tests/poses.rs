//! poses.json: round trip, every bad input named, the error formulas on hand-made cases, the
//! summary on a hand-computed set, and the PNG writers.

use std::path::PathBuf;

use glam::{DMat4, DQuat, DVec3};
use synth::poses::{
    format_table, parse_poses, pose_error, read_poses, summarize, write_poses, PoseEntry, PosesError, PosesFile,
};

fn tmp_dir(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("synth-poses-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn pose(axis: DVec3, deg: f64, t: DVec3) -> DMat4 {
    DMat4::from_rotation_translation(DQuat::from_axis_angle(axis.normalize(), deg.to_radians()), t)
}

fn sample() -> PosesFile {
    let gt = pose(DVec3::new(0.3, -1.0, 0.2), 37.0, DVec3::new(0.1, -0.2, 1.5));
    let mut a = PoseEntry::new("seq-03/frame-000000.color.png", gt * pose(DVec3::X, 1.0, DVec3::new(0.01, 0.0, 0.0)));
    a.gt_c2w = Some(gt);
    a.note = Some("kept the initial pose: 3 inliers < 12".into());
    let b = PoseEntry::new("seq-03/frame-000001.color.png", pose(DVec3::Z, -12.345678901234, DVec3::new(1.0 / 3.0, 2.0, -0.7)));
    let mut f = PosesFile { poses: vec![a, b], ..Default::default() };
    f.fill_errors();
    f
}

#[test]
fn round_trip_is_exact() {
    let dir = tmp_dir("rt");
    let path = dir.join("poses.json");
    let f = sample();
    write_poses(&path, &f).unwrap();
    let back = read_poses(&path).unwrap();
    assert_eq!(back, f);
    assert!(back.poses[0].t_err_cm.unwrap() > 0.9 && back.poses[1].t_err_cm.is_none());
    assert!(!dir.join("poses.json.tmp").exists());
    // The file is the DESIGN.md layout: row-major rows, last row 0 0 0 1.
    let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    assert_eq!(v["convention"], "opencv_c2w");
    assert_eq!(v["poses"][1]["c2w"][0][3].as_f64().unwrap(), 1.0 / 3.0);
    assert_eq!(v["poses"][1]["c2w"][3], serde_json::json!([0.0, 0.0, 0.0, 1.0]));
    assert!(v["poses"][1].get("gt_c2w").is_none());
}

const I: &str = "[[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]";

fn entry(name: &str, c2w: &str) -> String {
    format!(r#"{{"name": "{name}", "c2w": {c2w}}}"#)
}

fn file(entries: &[String]) -> String {
    format!(r#"{{"convention": "opencv_c2w", "poses": [{}]}}"#, entries.join(","))
}

fn bad(text: &str) -> (PosesError, String) {
    let e = parse_poses(text, "in/poses.json").expect_err("must be rejected");
    let msg = e.to_string();
    assert!(msg.starts_with("in/poses.json"), "the message names the file: {msg}");
    (e, msg)
}

#[test]
fn every_bad_input_is_named() {
    // Malformed JSON.
    let (e, msg) = bad("{\"convention\": \"opencv_c2w\", \"poses\": [");
    assert!(matches!(e, PosesError::Json { .. }), "{msg}");
    assert!(msg.contains("malformed JSON"), "{msg}");
    // Missing field.
    let (e, msg) = bad(r#"{"convention": "opencv_c2w", "poses": [{"name": "a"}]}"#);
    assert!(matches!(e, PosesError::Json { .. }) && msg.contains("c2w"), "{msg}");
    // Wrong convention.
    let (e, msg) = bad(r#"{"convention": "opengl_w2c", "poses": []}"#);
    assert!(matches!(e, PosesError::Convention { .. }) && msg.contains("opengl_w2c"), "{msg}");
    // NaN as Python writes it, and null as JavaScript writes it.
    let (_, msg) = bad(&file(&[entry("a", "[[NaN,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]")]));
    assert!(msg.contains("non-finite"), "{msg}");
    let (e, msg) = bad(&file(&[entry("a", I), entry("b", "[[1,0,0,0],[0,1,0,null],[0,0,1,0],[0,0,0,1]]")]));
    assert!(matches!(e, PosesError::Entry { index: 1, .. }), "{msg}");
    assert!(msg.contains("pose 1 (b)") && msg.contains("c2w[1][3] is not a finite number"), "{msg}");
    // Wrong shape.
    let (_, msg) = bad(&file(&[entry("a", "[[1,0,0],[0,1,0],[0,0,1]]")]));
    assert!(msg.contains("4 rows of 4"), "{msg}");
    // Last row.
    let (_, msg) = bad(&file(&[entry("a", "[[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,1,1]]")]));
    assert!(msg.contains("last row"), "{msg}");
    // Not a rotation: scaled, and a reflection (det -1).
    let (_, msg) = bad(&file(&[entry("a", "[[2,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]")]));
    assert!(msg.contains("not a rotation"), "{msg}");
    let (_, msg) = bad(&file(&[entry("a", "[[-1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]")]));
    assert!(msg.contains("not a rotation") && msg.contains("det = -1"), "{msg}");
    // A bad ground truth is named as such.
    let (_, msg) = bad(&file(&[format!(
        r#"{{"name": "a", "c2w": {I}, "gt_c2w": [[1,1,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]}}"#
    )]));
    assert!(msg.contains("gt_c2w is not a rotation"), "{msg}");
    // Duplicate names.
    let (e, msg) = bad(&file(&[entry("a", I), entry("b", I), entry("a", I)]));
    assert!(matches!(e, PosesError::Duplicate { first: 0, second: 2, .. }), "{msg}");
    // Negative error.
    let (_, msg) = bad(&file(&[format!(r#"{{"name": "a", "c2w": {I}, "t_err_cm": -1}}"#)]));
    assert!(msg.contains("t_err_cm"), "{msg}");
    // Missing file.
    let e = read_poses(std::path::Path::new("/nonexistent/poses.json")).unwrap_err();
    assert!(matches!(e, PosesError::Io { .. }) && e.to_string().contains("/nonexistent/poses.json"));
}

#[test]
fn a_float32_written_rotation_is_accepted() {
    let r = pose(DVec3::new(1.0, 2.0, 3.0), 71.0, DVec3::ZERO);
    let rows = splat::camera::mat4_to_rows(&r);
    let text: Vec<String> = rows.iter().map(|row| format!("[{}]", row.map(|v| format!("{}", v as f32)).join(","))).collect();
    let f = parse_poses(&file(&[entry("a", &format!("[{}]", text.join(",")))]), "p.json").unwrap();
    assert!((f.poses[0].c2w - r).to_cols_array().iter().all(|v| v.abs() < 1e-6));
}

#[test]
fn write_refuses_invalid_poses_and_leaves_the_old_file() {
    let dir = tmp_dir("wr");
    let path = dir.join("poses.json");
    write_poses(&path, &sample()).unwrap();
    let before = std::fs::read(&path).unwrap();
    let mut f = sample();
    f.poses[1].c2w.x_axis.x = f64::NAN;
    let e = write_poses(&path, &f).unwrap_err();
    assert!(e.to_string().contains("non-finite"), "{e}");
    let mut f = sample();
    f.poses[1].name = f.poses[0].name.clone();
    assert!(matches!(write_poses(&path, &f), Err(PosesError::Duplicate { .. })));
    assert_eq!(std::fs::read(&path).unwrap(), before);
    // Writing into a folder that does not exist fails without leaving anything.
    let e = write_poses(&dir.join("missing/poses.json"), &sample()).unwrap_err();
    assert!(matches!(e, PosesError::Write { .. }), "{e}");
    assert_eq!(std::fs::read_dir(&dir).unwrap().count(), 1);
}

#[test]
fn pose_error_on_a_hand_made_case() {
    let gt = pose(DVec3::new(0.2, 1.0, -0.4), 50.0, DVec3::new(1.0, 2.0, 3.0));
    // 3 cm along a 3-4-0 direction... (0.018, 0.024, 0) has length 0.03; 10 degrees about any axis.
    let rot = DMat4::from_quat(DQuat::from_axis_angle(DVec3::new(1.0, -2.0, 0.5).normalize(), 10f64.to_radians()));
    let mut est = gt * rot;
    est.w_axis = (gt.w_axis.truncate() + DVec3::new(0.018, 0.024, 0.0)).extend(1.0);
    let (t, r) = pose_error(&est, &gt);
    assert!((t - 3.0).abs() < 1e-9, "t = {t}");
    assert!((r - 10.0).abs() < 1e-6, "r = {r}");
    assert_eq!(pose_error(&gt, &gt), (0.0, 0.0));
    // 180 degrees: the clamp keeps it finite.
    let flip = gt * DMat4::from_quat(DQuat::from_axis_angle(DVec3::Y, std::f64::consts::PI));
    let (_, r) = pose_error(&flip, &gt);
    assert!((r - 180.0).abs() < 1e-6 && r.is_finite(), "r = {r}");
}

#[test]
fn summary_on_a_hand_computed_set() {
    let errors = [(1.0, 1.0), (3.0, 1.0), (1.5, 6.0), (8.0, 9.0), (20.0, 0.5)];
    let s = summarize(&errors);
    assert_eq!(s.n, 5);
    assert_eq!(s.median_t_cm, 3.0);
    assert_eq!(s.median_r_deg, 1.0);
    assert_eq!(s.within_2cm_2deg, 0.2); // only (1, 1)
    assert_eq!(s.within_5cm_5deg, 0.4); // (1, 1), (3, 1)
    assert_eq!(s.within_10cm_10deg, 0.8); // all but (20, 0.5)
    let even = summarize(&[(1.0, 4.0), (2.0, 2.0), (4.0, 1.0), (10.0, 3.0)]);
    assert_eq!((even.median_t_cm, even.median_r_deg), (3.0, 2.5));
    let empty = summarize(&[]);
    assert!(empty.n == 0 && empty.median_t_cm.is_nan() && empty.within_5cm_5deg == 0.0);
    let table = format_table(&[("before", &s), ("after", &even)]);
    assert!(table.lines().next().unwrap().contains("median cm"), "{table}");
    assert!(table.contains("| before | 5 | 3.000 | 1.000 | 20.0% | 40.0% | 80.0% |"), "{table}");
    // errors() reads the ground truth.
    let f = sample();
    let e = f.errors();
    assert_eq!(e.len(), 1);
    assert!((e[0].0 - 1.0).abs() < 1e-9 && (e[0].1 - 1.0).abs() < 1e-6, "{e:?}");
}

#[test]
fn png_writers_produce_decodable_pngs() {
    let dir = tmp_dir("png");
    let cdf = dir.join("cdf.png");
    let before: Vec<(f64, f64)> = (0..50).map(|i| (i as f64 * 0.3, i as f64 * 0.1)).collect();
    let after: Vec<(f64, f64)> = before.iter().map(|(t, r)| (t * 0.1, r * 0.2)).collect();
    synth::plots::error_cdf_png(&cdf, "errors", &[("before", before), ("after", after)]).unwrap();
    let img = image::open(&cdf).unwrap().to_rgb8();
    assert_eq!(img.dimensions(), synth::plots::CDF_SIZE);
    assert!(img.pixels().any(|p| p.0 != [255, 255, 255]), "something is drawn");
    let line = dir.join("loss.png");
    let loss: Vec<(f64, f64)> = (0..100).map(|i| (i as f64, 1.0 / (1.0 + i as f64))).collect();
    synth::plots::line_chart_png(&line, "loss", "loss", &[("train", loss.clone())], true).unwrap();
    synth::plots::line_chart_png(&dir.join("lin.png"), "loss", "loss", &[("train", loss), ("val", vec![(0.0, 2.0)])], false).unwrap();
    assert_eq!(image::open(&line).unwrap().to_rgb8().dimensions(), synth::plots::LINE_SIZE);
    assert!(synth::plots::line_chart_png(&dir.join("none.png"), "x", "y", &[("a", vec![(0.0, -1.0)])], true).is_err());
    assert!(!dir.join("none.png").exists());
    assert!(std::fs::read_dir(&dir).unwrap().all(|e| !e.unwrap().file_name().to_string_lossy().ends_with(".tmp")));
}
