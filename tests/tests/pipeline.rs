//! The README's main command, `scripts/pipeline.sh`, end to end on a tiny procedural scene:
//! make the scene, synth init/fit/render, trainer fit/eval, refine, compare. Every output file
//! is parsed by the library that owns its format (not by the code that wrote it), the errors
//! must be finite, a rerun must reuse every stage, and refinement must lower the error.
//!
//! The binaries are the workspace's own (`cargo test --workspace` builds them next to this
//! test); the script is told where they are with `GRLOC_BIN` so that it does not start a nested
//! cargo build.

use std::path::{Path, PathBuf};
use std::process::Command;

use synth::poses::{read_poses, summarize};

/// Small budgets: the whole pipeline in about three minutes on 2 CPU cores with lavapipe. The
/// fit is the smallest whose renders still give the matcher enough tracks on some frames
/// (at 128x96 with 24 training images no frame reached 20 inliers).
const TINY: &[(&str, &str)] = &[
    ("SCENE_WIDTH", "160"),
    ("SCENE_HEIGHT", "120"),
    ("SCENE_FRAMES", "25"),
    ("FIT_INIT_POINTS", "4000"),
    ("FIT_ITERS", "200"),
    ("FIT_CAP_MAX", "6000"),
    ("RENDER_VIEWS", "8"),
    ("RENDER_WIDTH", "128"),
    ("RENDER_HEIGHT", "96"),
    ("TRAIN_EPOCHS", "1"),
    ("TRAIN_BATCH", "2"),
    ("TRAIN_MAX_SYNTHETIC", "8"),
    ("EVAL_STRIDE", "3"),
];
/// The gap table's sets, in its order (`scripts/pipeline.sh`, `gap_stages`).
const GAP_SETS: &[&str] = &["training-photos", "trained-views", "heldout-views", "renders-at-test", "test-photos"];
const STAGES: &[&str] = &[
    "make-scene", "init", "fit", "render", "trainer-fit", "trainer-eval", "refine",
    "gap-render-test", "gap-render-heldout",
    "gap-training-photos", "gap-trained-views", "gap-heldout-views", "gap-renders-at-test", "gap-test-photos",
];

/// `target/<profile>`, where cargo put the workspace binaries.
fn bin_dir() -> PathBuf {
    let exe = std::env::current_exe().unwrap();
    let dir = exe.parent().and_then(Path::parent).unwrap().to_path_buf();
    for b in ["synth", "trainer", "refine", "splat"] {
        assert!(
            dir.join(b).exists(),
            "{} missing: run this test with `cargo test --workspace`, which builds every binary",
            dir.join(b).display()
        );
    }
    dir
}

fn pipeline(run: &Path) -> String {
    pipeline_with(run, &[])
}

/// The pipeline with `TINY` and then `overrides` in its environment (`GRLOC_BIN` among them
/// replaces the workspace's binaries).
fn pipeline_with(run: &Path, overrides: &[(&str, &str)]) -> String {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("../scripts/pipeline.sh");
    let out = Command::new("bash")
        .arg(&script)
        .arg("--run")
        .arg(run)
        .env("GRLOC_BIN", bin_dir())
        .envs(TINY.iter().copied())
        .envs(overrides.iter().copied())
        .output()
        .expect("running scripts/pipeline.sh");
    let log = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "pipeline failed:\n{log}");
    log
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for entry in std::fs::read_dir(from).unwrap() {
        let entry = entry.unwrap();
        let target = to.join(entry.file_name());
        if entry.file_type().unwrap().is_dir() {
            copy_dir(&entry.path(), &target);
        } else {
            std::fs::copy(entry.path(), &target).unwrap();
        }
    }
}

fn png(path: &Path) {
    let img = image::open(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    assert!(img.width() > 0 && img.height() > 0, "{}", path.display());
}

fn json(path: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

fn check_outputs(run: &Path) {
    // The scene loads as a dataset.
    let ds = synth::dataset::Dataset::load(&run.join("scene"), &synth::dataset::LoadOptions::default())
        .expect("the generated scene loads");
    let test_frames = ds.frames(synth::dataset::Split::Test).len();
    // Gaussians: both PLYs load and hold finite parameters.
    for ply in ["init.ply", "fit/scene.ply"] {
        let g = splat::ply::read_ply(&run.join(ply)).unwrap_or_else(|e| panic!("{ply}: {e}"));
        assert!(!g.is_empty() && g.means.iter().flatten().all(|m| m.is_finite()), "{ply}");
    }
    // The fit's report: held-out scores, its loss curve as JSON and PNG.
    let report = json(&run.join("fit/report.json"));
    assert!(report["psnr"].as_f64().is_some_and(|p| p.is_finite()), "fit/report.json: psnr");
    assert!(!report["curve"].as_array().unwrap().is_empty(), "fit/report.json: curve");
    png(&run.join("fit/curve.png"));
    // Shards: complete, sizes and sha256 as listed, every sample readable.
    let shards = run.join("shards");
    let m = synth::shard::manifest::read_manifest(&shards).unwrap();
    m.check_complete(&shards.join("manifest.json")).unwrap();
    m.check_files(&shards, true).unwrap();
    let synthetic = synth::shard::load_samples(&shards, synth::shard::Domain::Synthetic, true).unwrap();
    assert_eq!(synthetic.len(), 8);
    png(&shards.join("contact-sheet.png"));
    // Network: training curve, eval poses.
    let curve = json(&run.join("grloc/curve.json"));
    assert!(!curve.as_array().unwrap().is_empty());
    png(&run.join("grloc/curve.png"));
    let net = read_poses(&run.join("grloc/poses.json")).unwrap();
    let refined = read_poses(&run.join("grloc/refined.json")).unwrap();
    assert!(!run.join("grloc/refined.progress.jsonl").exists(), "a finished refine removes its journal");
    let expected = test_frames.div_ceil(3);
    for (name, p) in [("poses.json", &net), ("refined.json", &refined)] {
        let e = p.errors();
        assert_eq!(e.len(), expected, "{name}: one scored entry per 3rd test frame");
        assert!(e.iter().all(|(t, r)| t.is_finite() && r.is_finite()), "{name}: {e:?}");
    }
    // Refinement keeps the network's pose where it cannot do better: never much worse.
    let (before, after) = (summarize(&net.errors()), summarize(&refined.errors()));
    assert!(after.median_t_cm <= 1.1 * before.median_t_cm, "{before:?} -> {after:?}");
    // Result table: both methods, medians equal to an independent summary of the files.
    let rows = json(&run.join("results.json"));
    let rows = rows.as_array().unwrap();
    assert_eq!(rows.len(), 2);
    for (row, s) in rows.iter().zip([before, after]) {
        let t = row["median_t_cm"].as_f64().unwrap();
        assert!((t - s.median_t_cm).abs() < 1e-9, "{row} vs {s:?}");
    }
    assert!(std::fs::read_to_string(run.join("results.md")).unwrap().contains("| GRLoc_ref |"));
    png(&run.join("results.cdf.png"));
    check_gap(run, &net, ds.frames(synth::dataset::Split::Train).len(), test_frames);
    let timings = std::fs::read_to_string(run.join("timings.tsv")).unwrap();
    for s in STAGES {
        assert!(timings.lines().any(|l| l.split('\t').next() == Some(s)), "{s} missing from timings.tsv:\n{timings}");
    }
}

/// `TINY`'s value of `key`.
fn tiny(key: &str) -> usize {
    TINY.iter().find(|(k, _)| *k == key).unwrap().1.parse().unwrap()
}

/// The gap table: one row per set, each the summary of its own poses file, which holds one
/// entry per sample of the set (the script's default GAP_VIEWS: RENDER_VIEWS / 4 held-out views).
/// The test photos, read from the evaluation shards, score exactly as `trainer eval` scored
/// them from the dataset (`net`: every 3rd test frame).
fn check_gap(run: &Path, net: &synth::poses::PosesFile, train_frames: usize, test_frames: usize) {
    let rows = json(&run.join("gap.json"));
    let rows = rows.as_array().unwrap();
    assert_eq!(rows.len(), GAP_SETS.len());
    for ((row, set), n) in rows.iter().zip(GAP_SETS).zip([train_frames, tiny("RENDER_VIEWS"), tiny("RENDER_VIEWS") / 4, test_frames, test_frames]) {
        assert_eq!(row["method"], *set);
        let errors = read_poses(&run.join("gap").join(format!("{set}.json"))).unwrap().errors();
        assert_eq!(errors.len(), n, "{set}");
        let t = row["median_t_cm"].as_f64().unwrap();
        assert!((t - summarize(&errors).median_t_cm).abs() < 1e-9, "{row}");
        // `--axes`: each row split into the camera's axes over the same frames.
        assert_eq!(row["axes"]["n"].as_u64(), Some(n as u64), "{row}");
    }
    let photos = read_poses(&run.join("gap/test-photos.json")).unwrap();
    for (i, x) in net.poses.iter().enumerate() {
        let y = &photos.poses[3 * i];
        assert!(x.c2w.abs_diff_eq(y.c2w, 1e-9) && x.gt_c2w == y.gt_c2w, "{} against {}", x.name, y.name);
    }
    let md = std::fs::read_to_string(run.join("gap.md")).unwrap();
    assert!(md.contains("| renders-at-test |") && md.contains("| corr(yaw, x) | pivot m |"), "{md}");
    assert!(run.join("gap.axes.png").exists());
}

#[test]
fn pipeline_end_to_end_on_a_tiny_procedural_scene() {
    let run = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("e2e-pipeline");
    let _ = std::fs::remove_dir_all(&run);
    pipeline(&run);
    check_outputs(&run);
    queries_localize_and_refine_as_the_scenes_own_frames(&run);
    a_rerun_reuses_every_stage(&run);
    a_changed_setting_reruns_its_stage_and_the_later_ones(&run);
    a_rebuilt_binary_reruns_its_stage_and_the_later_ones(&run);
    init_from_reruns_the_training_only_from_the_other_runs_backbones(&run);
    refinement_lowers_the_error_from_a_start_in_its_basin(&run);
}

/// The test frames `trainer eval` scored, given instead as query photos without ground truth
/// (a list with their cameras): `trainer localize` finds the same poses and `refine --queries`
/// refines them to the same poses, and neither writes ground truth or errors. (refine starts
/// from eval's poses.json, equal to localize's, whose ground truth it must drop.)
fn queries_localize_and_refine_as_the_scenes_own_frames(run: &Path) {
    let net = read_poses(&run.join("grloc/poses.json")).unwrap();
    let refined = read_poses(&run.join("grloc/refined.json")).unwrap();
    let ds = synth::dataset::Dataset::load(&run.join("scene"), &synth::dataset::LoadOptions::default()).unwrap();
    // Names relative to the list's folder: the scene folder, so they are the frames' own.
    let list = run.join("scene/queries.txt");
    let mut text = String::from("# NAME MODEL WIDTH HEIGHT PARAMS[]\n");
    for p in &net.poses {
        let c = ds.frame(&p.name).unwrap().camera;
        text.push_str(&format!("{} PINHOLE {} {} {} {} {} {}\n", p.name, c.width, c.height, c.fx, c.fy, c.cx, c.cy));
    }
    std::fs::write(&list, text).unwrap();
    let out = run.join("queries");
    std::fs::create_dir_all(&out).unwrap();
    let bin = bin_dir();
    let localize = Command::new(bin.join("trainer"))
        .args(["localize", "--checkpoint"]).arg(run.join("grloc"))
        .arg("--queries").arg(&list)
        .arg("--out").arg(out.join("poses.json"))
        .output().unwrap();
    assert!(localize.status.success(), "{}", String::from_utf8_lossy(&localize.stderr));
    let found = read_poses(&out.join("poses.json")).unwrap();
    assert_eq!(found.poses.len(), net.poses.len());
    for (x, y) in found.poses.iter().zip(&net.poses) {
        assert_eq!(x.name, y.name);
        assert!(x.c2w.abs_diff_eq(y.c2w, 1e-12), "{}: localize {:?} against eval {:?}", x.name, x.c2w, y.c2w);
        assert!(x.gt_c2w.is_none() && x.t_err_cm.is_none(), "{}: a query has no ground truth", x.name);
    }
    let refine = Command::new(bin.join("refine"))
        .arg("--init").arg(run.join("grloc/poses.json"))
        .arg("--splat").arg(run.join("fit/scene.ply"))
        .arg("--queries").arg(&list)
        .arg("--out").arg(out.join("refined.json"))
        .output().unwrap();
    let (log, err) = (String::from_utf8_lossy(&refine.stdout), String::from_utf8_lossy(&refine.stderr));
    assert!(refine.status.success(), "{err}");
    assert!(log.contains("no ground truth") && err.contains("dropping the ground truth"), "{log}{err}");
    let again = read_poses(&out.join("refined.json")).unwrap();
    assert_eq!(again.poses.len(), refined.poses.len());
    for (x, y) in again.poses.iter().zip(&refined.poses) {
        assert!(x.c2w.abs_diff_eq(y.c2w, 1e-12) && x.gt_c2w.is_none() && x.t_err_cm.is_none(), "{}: refine --queries {:?} against --scene {:?}", x.name, x.c2w, y.c2w);
    }
    std::fs::remove_file(&list).unwrap();
}

/// The stages before `first_rerun` were reused by the run that logged `log`, it and the ones
/// after it rerun (`None`: every stage reused).
fn assert_reused_before(log: &str, first_rerun: Option<&str>) {
    let at = first_rerun.map_or(STAGES.len(), |f| STAGES.iter().position(|s| *s == f).unwrap());
    let (reused, rerun) = STAGES.split_at(at);
    for s in reused {
        assert!(log.contains(&format!("== {s}: done in an earlier run")), "{s} reran:\n{log}");
    }
    for s in rerun {
        assert!(log.contains(&format!("== {s}: its settings, its program or an earlier stage changed")), "{s} was not rerun:\n{log}");
    }
}

fn test_frames(run: &Path) -> usize {
    let ds = synth::dataset::Dataset::load(&run.join("scene"), &synth::dataset::LoadOptions::default()).unwrap();
    ds.frames(synth::dataset::Split::Test).len()
}

/// A rerun reuses every stage and reproduces the same table.
fn a_rerun_reuses_every_stage(run: &Path) {
    let table = std::fs::read(run.join("results.md")).unwrap();
    assert_reused_before(&pipeline(run), None);
    assert_eq!(std::fs::read(run.join("results.md")).unwrap(), table);
}

/// A changed setting reruns its stage and the later ones, afresh, and reuses the rest.
fn a_changed_setting_reruns_its_stage_and_the_later_ones(run: &Path) {
    assert_reused_before(&pipeline_with(run, &[("EVAL_STRIDE", "2")]), Some("trainer-eval"));
    for file in ["poses.json", "refined.json"] {
        let poses = read_poses(&run.join("grloc").join(file)).unwrap();
        assert_eq!(poses.poses.len(), test_frames(run).div_ceil(2), "{file} after EVAL_STRIDE=2");
    }
}

/// A rebuilt binary reruns its stage and the later ones, though every command is the same:
/// the binaries again, `refine` changed by one trailing byte (the ELF loader ignores it).
fn a_rebuilt_binary_reruns_its_stage_and_the_later_ones(run: &Path) {
    let rebuilt = run.join("bin-rebuilt");
    std::fs::create_dir_all(&rebuilt).unwrap();
    for b in ["synth", "trainer", "splat"] {
        std::os::unix::fs::symlink(bin_dir().join(b), rebuilt.join(b)).unwrap();
    }
    let mut refine = std::fs::read(bin_dir().join("refine")).unwrap();
    refine.push(0);
    std::fs::write(rebuilt.join("refine"), refine).unwrap();
    use std::os::unix::fs::PermissionsExt;
    std::fs::set_permissions(rebuilt.join("refine"), std::fs::Permissions::from_mode(0o755)).unwrap();
    let log = pipeline_with(run, &[("EVAL_STRIDE", "2"), ("GRLOC_BIN", rebuilt.to_str().unwrap())]);
    assert_reused_before(&log, Some("refine"));
}

/// TRAIN_INIT_FROM starts the network from another run's backbones (a copy of this one's
/// network: the stage empties its own folder first): the fit and render are reused, the
/// training and what follows it rerun.
fn init_from_reruns_the_training_only_from_the_other_runs_backbones(run: &Path) {
    let source = run.join("grloc-source");
    copy_dir(&run.join("grloc"), &source);
    let log = pipeline_with(run, &[("EVAL_STRIDE", "2"), ("TRAIN_INIT_FROM", source.to_str().unwrap())]);
    for s in ["make-scene", "init", "fit", "render"] {
        assert!(log.contains(&format!("== {s}: done in an earlier run")), "{s} reran:\n{log}");
    }
    assert!(log.contains("== trainer-fit: its settings, its program or an earlier stage changed"), "trainer-fit was not rerun:\n{log}");
    assert!(log.contains("backbones and necks loaded"), "the network did not start from TRAIN_INIT_FROM:\n{log}");
    assert_eq!(read_poses(&run.join("grloc/poses.json")).unwrap().poses.len(), test_frames(run).div_ceil(2));
}

/// Refinement lowers the error from a start inside its basin. The pipeline's network is metres
/// off (a few training steps), which no render-and-match recovers from, so the start here is
/// the ground truth of every 2nd training frame moved 5 cm and turned 2 degrees, refined
/// against the same fitted model by the same CLI. This small model (~22 dB, 200 steps)
/// gives >= 20 inliers on only some frames (6 of 26 when this test was written) and its
/// rendered depth is ~7 cm off, so the lifted points move the translation both ways (mean
/// 5.000 -> 4.6..5.06 cm over runs) while the rotation improves on every refined frame. So:
/// frames without enough inliers keep their start exactly, the mean rotation error falls, and
/// the mean translation error may not grow by more than 5 %. (With the 320x240, 20k-Gaussian
/// model of BENCHMARKS.md the same start falls to 4.3 cm / 1.46 deg median.)
fn refinement_lowers_the_error_from_a_start_in_its_basin(run: &Path) {
    let out = run.join("perturbed.json");
    let status = Command::new(bin_dir().join("refine"))
        .args(["--perturb-from-gt", "5", "2", "--split", "train", "--train-stride", "2", "--examples", "0"])
        .arg("--splat")
        .arg(run.join("fit/scene.ply"))
        .arg("--scene")
        .arg(run.join("scene"))
        .arg("--out")
        .arg(&out)
        .status()
        .unwrap();
    assert!(status.success());
    let start = read_poses(&out.with_extension("init.json")).unwrap();
    let end = read_poses(&out).unwrap();
    let (e0, e1) = (start.errors(), end.errors());
    assert_eq!(e0.len(), e1.len());
    assert!(e0.iter().all(|(t, r)| (t - 5.0).abs() < 1e-6 && (r - 2.0).abs() < 1e-6), "{e0:?}");
    let kept: Vec<bool> = end.poses.iter().zip(&start.poses).map(|(a, b)| a.c2w == b.c2w).collect();
    assert!(kept.iter().any(|k| !k), "no frame was refined: {e1:?}");
    let mean = |e: &[(f64, f64)]| {
        let n = e.len() as f64;
        (e.iter().map(|x| x.0).sum::<f64>() / n, e.iter().map(|x| x.1).sum::<f64>() / n)
    };
    let ((t0, r0), (t1, r1)) = (mean(&e0), mean(&e1));
    assert!(r1 < r0 && t1 < 1.05 * t0, "mean error {t0:.3} cm {r0:.3} deg -> {t1:.3} cm {r1:.3} deg");
}
