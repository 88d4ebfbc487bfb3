//! The `refine` command end to end on a small 7-Scenes-layout fixture whose images are renders
//! of the synthetic room (so the PLY is the exact model): a happy path with
//! --perturb-from-gt, and every bad input (named error, non-zero exit, nothing written).

use std::path::{Path, PathBuf};
use std::process::Command;

use glam::DMat4;
use rand::SeedableRng;
use refine::synthetic::{perturb_pose, room_scene};
use splat::random_scene::default_camera as room_camera;
use splat::camera::Camera;
use splat::gpu::GpuContext;
use splat::render::{RenderOptions, Renderer};
use synth::dataset::procedural::writer::{encode_png_rgb, write_split_files, SevenScenesFrame};
use synth::poses::{read_poses, write_poses, PoseEntry, PosesFile};

const W: u32 = 160;
const H: u32 = 120;

struct Fixture {
    dir: PathBuf,
    /// (name, ground-truth c2w) of the test frames.
    test: Vec<(String, DMat4)>,
}

fn fixture(tag: &str) -> Fixture {
    fixture_with(tag, 2)
}

/// One training frame (sequence 1) and `test_frames` test frames (sequence 2).
fn fixture_with(tag: &str, test_frames: u32) -> Fixture {
    let dir = std::env::temp_dir().join(format!("refine-cli-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let scene_dir = dir.join("room");
    std::fs::create_dir_all(&scene_dir).unwrap();
    let g = room_scene(0.06, 7);
    let ply = dir.join("room.ply");
    splat::ply::write_ply(&ply, &g).unwrap();
    let mut renderer = Renderer::new(GpuContext::new(None).expect("a wgpu adapter (lavapipe)"));
    let scene = renderer.upload(&g).unwrap();
    // 7-Scenes intrinsics at 160x120: f = 525 / 4, c = (80, 60).
    let base = Camera { fx: 131.25, fy: 131.25, cx: 80.0, cy: 60.0, ..room_camera(W, H) };
    let mut rng = rand_pcg::Pcg64::seed_from_u64(3);
    let mut test = vec![];
    for (seq, count) in [(1u32, 1u32), (2, test_frames)] {
        for i in 0..count {
            let c2w = perturb_pose(&base.c2w, 20.0, 8.0, &mut rng);
            let img = renderer.render(&scene, &Camera { c2w, ..base }, &RenderOptions::default()).unwrap().rgb8();
            let png = encode_png_rgb(&img).unwrap();
            SevenScenesFrame { sequence: seq, index: i, c2w, color_png: &png, depth_png: None }.write(&scene_dir).unwrap();
            if seq == 2 {
                test.push((SevenScenesFrame::name(seq, i), c2w));
            }
        }
    }
    write_split_files(&scene_dir, &[1], &[2]).unwrap();
    Fixture { dir, test }
}

fn refine(dir: &Path, args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_refine"))
        .current_dir(dir)
        .args(args)
        .output()
        .expect("runs refine")
}

fn text(o: &std::process::Output) -> String {
    format!("{}{}", String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr))
}

#[test]
fn refines_perturbed_ground_truth_and_writes_the_report() {
    let f = fixture("ok");
    let o = refine(&f.dir, &["--perturb-from-gt", "5", "3", "--splat", "room.ply", "--scene", "room", "--data-root", ".", "--out", "refined.json"]);
    let log = text(&o);
    assert!(o.status.success(), "{log}");
    assert!(log.contains("| initial |") && log.contains("| refined (matcher, lk + sift) |"), "{log}");
    let init = read_poses(&f.dir.join("refined.init.json")).unwrap();
    let out = read_poses(&f.dir.join("refined.json")).unwrap();
    assert_eq!(out.poses.len(), f.test.len());
    for (p, (name, gt)) in out.poses.iter().zip(&f.test) {
        assert_eq!(&p.name, name);
        let d = (p.gt_c2w.unwrap() - *gt).to_cols_array().iter().fold(0.0f64, |a, v| a.max(v.abs()));
        assert!(d < 1e-5, "{name}: ground truth off by {d} (pose.txt precision)");
        let (t, r) = (p.t_err_cm.unwrap(), p.r_err_deg.unwrap());
        assert!(t < 0.2 && r < 0.1, "{name}: {t} cm {r} deg\n{log}");
        let i = init.get(name).unwrap();
        assert!((i.t_err_cm.unwrap() - 5.0).abs() < 1e-6 && (i.r_err_deg.unwrap() - 3.0).abs() < 1e-6);
    }
    let report = f.dir.join("refined_report");
    for file in ["error_cdf.png", "summary.json"] {
        assert!(report.join(file).is_file(), "{file} missing");
    }
    let strips: Vec<_> = std::fs::read_dir(&report).unwrap().filter_map(|e| {
        let n = e.unwrap().file_name().to_string_lossy().into_owned();
        n.starts_with("example_").then_some(n)
    }).collect();
    assert_eq!(strips.len(), f.test.len(), "{strips:?}");
    let strip = image::open(report.join(&strips[0])).unwrap();
    assert_eq!((strip.width(), strip.height()), (3 * W, H));
    // The refined file fed back as --init: the start is already right, it stays right.
    let o = refine(&f.dir, &["--init", "refined.json", "--splat", "room.ply", "--scene", "room", "--data-root", ".", "--out", "again.json", "--examples", "0"]);
    assert!(o.status.success(), "{}", text(&o));
    let again = read_poses(&f.dir.join("again.json")).unwrap();
    assert!(again.poses.iter().all(|p| p.t_err_cm.unwrap() < 0.2), "{again:?}");
    let _ = std::fs::remove_dir_all(&f.dir);
}

#[test]
fn a_killed_run_resumes_from_its_journal_and_gives_the_uninterrupted_result() {
    let f = fixture_with("resume", 6);
    let args = |out: &str| -> Vec<String> {
        ["--perturb-from-gt", "8", "3", "--splat", "room.ply", "--scene", "room", "--data-root", ".", "--examples", "0", "--out", out]
            .map(String::from)
            .to_vec()
    };
    let whole = refine(&f.dir, &args("whole.json").iter().map(String::as_str).collect::<Vec<_>>());
    assert!(whole.status.success(), "{}", text(&whole));
    assert!(!f.dir.join("whole.progress.jsonl").exists(), "the journal is removed once the output is written");

    // SIGKILL as soon as the journal holds its header and two finished queries.
    let journal = f.dir.join("killed.progress.jsonl");
    let mut child = Command::new(env!("CARGO_BIN_EXE_refine"))
        .current_dir(&f.dir)
        .args(args("killed.json"))
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let lines = || std::fs::read_to_string(&journal).map_or(0, |t| t.lines().count());
    while lines() < 3 {
        assert!(child.try_wait().unwrap().is_none(), "refine ended before it could be killed");
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    child.kill().unwrap();
    child.wait().unwrap();
    let held = lines() - 1;
    assert!((2..6).contains(&held), "killed part-way ({held} of 6 in the journal)");
    assert!(!f.dir.join("killed.json").exists(), "no output from a killed run");

    let resumed = refine(&f.dir, &args("killed.json").iter().map(String::as_str).collect::<Vec<_>>());
    let log = text(&resumed);
    assert!(resumed.status.success(), "{log}");
    assert!(log.contains(&format!("resuming, {held} of 6 poses already refined")), "{log}");
    assert!(log.contains(&format!("[{}/6]", held + 1)) && !log.contains(&format!("[{held}/6]")), "only the rest is refined:\n{log}");
    assert!(!journal.exists());
    let (a, b) = (read_poses(&f.dir.join("whole.json")).unwrap(), read_poses(&f.dir.join("killed.json")).unwrap());
    assert_eq!(a, b, "the resumed run's poses are the uninterrupted run's");
    // And they are refined: every start is 8 cm off.
    assert!(a.poses.iter().all(|p| p.t_err_cm.unwrap() < 4.0), "{a:?}");

    // Other settings beside a journal start afresh.
    std::fs::copy(f.dir.join("whole.init.json"), f.dir.join("start.json")).unwrap();
    let stale = f.dir.join("other.progress.jsonl");
    std::fs::write(&stale, "{\"key\": 1}\n").unwrap();
    let o = refine(&f.dir, &["--init", "start.json", "--splat", "room.ply", "--scene", "room", "--data-root", ".", "--examples", "0", "--out", "other.json", "--limit", "1"]);
    let log = text(&o);
    assert!(o.status.success() && log.contains("starting afresh") && log.contains("[1/1]"), "{log}");
    let _ = std::fs::remove_dir_all(&f.dir);
}

#[test]
fn bad_inputs_are_named_exit_non_zero_and_write_nothing() {
    let f = fixture("bad");
    let good = PosesFile { poses: f.test.iter().map(|(n, c)| PoseEntry::new(n.clone(), *c)).collect(), ..Default::default() };
    write_poses(&f.dir.join("good.json"), &good).unwrap();
    let (name0, _) = &f.test[0];
    let row = "[1,0,0,0],[0,1,0,0],[0,0,1,0]";
    let cases: Vec<(&str, String, &str)> = vec![
        ("malformed.json", "{\"convention\": \"opencv_c2w\", \"poses\": [".into(), "malformed JSON"),
        (
            "unknown.json",
            format!(r#"{{"convention": "opencv_c2w", "poses": [{{"name": "seq-09/frame-000000.color.png", "c2w": [{row},[0,0,0,1]]}}]}}"#),
            "seq-09/frame-000000.color.png",
        ),
        (
            "nan.json",
            format!(r#"{{"convention": "opencv_c2w", "poses": [{{"name": "{name0}", "c2w": [[NaN,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]}}]}}"#),
            "non-finite",
        ),
        (
            "scaled.json",
            format!(r#"{{"convention": "opencv_c2w", "poses": [{{"name": "{name0}", "c2w": [[1,0,0,0],[0,1,0,0],[0,0,3,0],[0,0,0,1]]}}]}}"#),
            "not a rotation",
        ),
    ];
    for (file, body, expect) in &cases {
        std::fs::write(f.dir.join(file), body).unwrap();
        let out = format!("out-{file}");
        let o = refine(&f.dir, &["--init", file, "--splat", "room.ply", "--scene", "room", "--data-root", ".", "--out", &out]);
        let log = text(&o);
        assert!(!o.status.success(), "{file}: {log}");
        assert!(log.contains(file) && log.contains(expect), "{file}: {log}");
        assert!(!f.dir.join(&out).exists(), "{file}: output written");
    }
    // A missing PLY.
    let o = refine(&f.dir, &["--init", "good.json", "--splat", "missing.ply", "--scene", "room", "--data-root", ".", "--out", "out-ply.json"]);
    let log = text(&o);
    assert!(!o.status.success() && log.contains("missing.ply"), "{log}");
    assert_eq!(log.matches("No such file").count(), 1, "the cause is said once: {log}");
    assert!(!f.dir.join("out-ply.json").exists());
    // An existing output is left intact when the run fails.
    std::fs::write(f.dir.join("keep.json"), "old").unwrap();
    let o = refine(&f.dir, &["--init", "malformed.json", "--splat", "room.ply", "--scene", "room", "--data-root", ".", "--out", "keep.json"]);
    assert!(!o.status.success());
    assert_eq!(std::fs::read_to_string(f.dir.join("keep.json")).unwrap(), "old");
    // Neither --init nor --perturb-from-gt.
    let o = refine(&f.dir, &["--splat", "room.ply", "--scene", "room", "--data-root", "."]);
    assert!(!o.status.success());
    // Neither --scene nor --queries; both; a query list that does not name the poses' frames;
    // --perturb-from-gt with queries, which have no ground truth.
    let o = refine(&f.dir, &["--init", "good.json", "--splat", "room.ply", "--out", "out-none.json"]);
    assert!(!o.status.success() && text(&o).contains("--scene <SCENE>"), "{}", text(&o));
    std::fs::write(f.dir.join("queries.txt"), format!("room/{name0} PINHOLE 4 3 1 1 2 1.5\n")).unwrap();
    let o = refine(&f.dir, &["--init", "good.json", "--splat", "room.ply", "--scene", "room", "--queries", "queries.txt"]);
    assert!(!o.status.success() && text(&o).contains("cannot be used with"), "{}", text(&o));
    let o = refine(&f.dir, &["--init", "good.json", "--splat", "room.ply", "--queries", "queries.txt", "--out", "out-q.json"]);
    let log = text(&o);
    assert!(!o.status.success() && log.contains("query list queries.txt") && log.contains(name0.as_str()), "{log}");
    assert!(!f.dir.join("out-q.json").exists());
    let o = refine(&f.dir, &["--perturb-from-gt", "5", "2", "--splat", "room.ply", "--queries", "queries.txt"]);
    assert!(!o.status.success() && text(&o).contains("cannot be used with"), "{}", text(&o));
    assert!(std::fs::read_dir(&f.dir).unwrap().all(|e| !e.unwrap().file_name().to_string_lossy().contains("_report")));
    let _ = std::fs::remove_dir_all(&f.dir);
}
