//! The 7-Scenes loader on fixtures in the real layout: DSLAM poses, the SfM pseudo ground truth,
//! intrinsics scaled to the files' size, split membership, depth codes, and every bad input.

mod common;

use common::{assert_mat_eq, closed_form_pose, seven_scenes_fixture, TempDir};
use glam::{DMat4, DVec3};
use splat::camera::mat4_from_rows;
use synth::dataset::procedural::writer::{self, PgtLine};
use synth::dataset::{Dataset, DatasetError, Layout, LoadOptions, PoseChoice, PoseSource, Split};

const FRAMES: u32 = 7;
const SIZE: (u32, u32) = (64, 48);
const DEPTH_SIZE: (u32, u32) = (32, 24);

fn fixture(tag: &str) -> TempDir {
    let dir = TempDir::new(tag);
    seven_scenes_fixture(dir.path(), FRAMES, SIZE, DEPTH_SIZE);
    dir
}

#[test]
fn dslam_poses_intrinsics_splits_and_depth() {
    let dir = fixture("dslam");
    let d = Dataset::load(dir.path(), &LoadOptions::default()).unwrap();
    assert_eq!(d.layout, Layout::SevenScenes);
    assert_eq!(d.pose_source, PoseSource::Dslam);
    // Train: every 5th of 7 frames per sequence = frames 0 and 5 of seq-01 and seq-02.
    let names: Vec<&str> = d.train.iter().map(|f| f.name.as_str()).collect();
    assert_eq!(
        names,
        [
            "seq-01/frame-000000.color.png",
            "seq-01/frame-000005.color.png",
            "seq-02/frame-000000.color.png",
            "seq-02/frame-000005.color.png"
        ]
    );
    // Test: the whole of seq-03, nothing of the training sequences.
    assert_eq!(d.test.len(), FRAMES as usize);
    assert!(d.test.iter().all(|f| f.sequence == "seq-03" && f.split == Split::Test));
    assert!(d.train.iter().all(|f| f.sequence != "seq-03" && f.split == Split::Train));
    for f in d.all_frames() {
        let seq: u32 = f.sequence[4..].parse().unwrap();
        let idx: u32 = f.name[13..19].parse().unwrap();
        assert_mat_eq(&f.camera.c2w, &closed_form_pose(seq * 100 + idx), 1e-12);
        // RGB 525 / (320, 240) at 640x480, scaled by 64/640 = 0.1.
        assert_eq!((f.camera.fx, f.camera.fy, f.camera.cx, f.camera.cy), (52.5, 52.5, 32.0, 24.0));
        assert_eq!((f.camera.width, f.camera.height), SIZE);
        // Depth 585 / (320, 240) scaled by 32/640 = 0.05, same pose.
        let depth = f.depth.as_ref().unwrap();
        assert_eq!((depth.camera.fx, depth.camera.fy, depth.camera.cx, depth.camera.cy), (29.25, 29.25, 16.0, 12.0));
        assert_eq!((depth.camera.width, depth.camera.height), DEPTH_SIZE);
        assert_eq!(depth.camera.c2w, f.camera.c2w);
    }
    assert!(d.has_depth());
    // One camera of each kind, as worked out above.
    let one = |k: Vec<synth::dataset::Intrinsics>| k.iter().map(|k| (k.fx, k.fy, k.cx, k.cy, k.width, k.height)).collect::<Vec<_>>();
    assert_eq!(one(d.distinct_intrinsics(Split::Train)), [(52.5, 52.5, 32.0, 24.0, SIZE.0, SIZE.1)]);
    assert_eq!(one(d.distinct_depth_intrinsics(Split::Test)), [(29.25, 29.25, 16.0, 12.0, DEPTH_SIZE.0, DEPTH_SIZE.1)]);
    // Strides are configurable.
    let all =
        Dataset::load(dir.path(), &LoadOptions { train_stride: Some(1), test_stride: Some(3), ..Default::default() })
            .unwrap();
    assert_eq!((all.train.len(), all.test.len()), (14, 3));
}

#[test]
fn depth_decoding_honours_the_invalid_codes() {
    let dir = fixture("depth");
    let d = Dataset::load(dir.path(), &LoadOptions::default()).unwrap();
    let depth = d.test[0].load_depth().unwrap().unwrap();
    assert_eq!((depth.width, depth.height), DEPTH_SIZE);
    assert_eq!(depth.at(0, 0), None, "code 0 is invalid");
    assert_eq!(depth.at(1, 0), None, "code 65535 is invalid");
    assert_eq!(depth.metres[1], 0.0);
    // Pixel (u, v) holds 1000 + 10 u + v millimetres.
    assert_eq!(depth.at(2, 0), Some(1.02));
    assert_eq!(depth.at(5, 7), Some(1.057));
    assert_eq!(depth.at(31, 23), Some(1.333));
    let rgb = d.test[0].load_rgb().unwrap();
    assert_eq!(rgb.dimensions(), SIZE);
    assert_eq!(rgb.get_pixel(3, 3).0, [120, 80, 40]);
}

#[test]
fn pseudo_ground_truth_is_inverted_from_world_to_camera() {
    let dir = fixture("pgt");
    let h = std::f64::consts::FRAC_1_SQRT_2;
    // Closed form: w2c rotation 90 degrees about x, q = (cos 45, sin 45, 0, 0), t = (1, 2, 3).
    // R_w2c = [[1,0,0],[0,0,-1],[0,1,0]], so c2w = [R^T | -R^T t] with R^T = [[1,0,0],[0,0,1],
    // [0,-1,0]] and -R^T t = -(1, 3, -2).
    let expected =
        mat4_from_rows(&[[1.0, 0.0, 0.0, -1.0], [0.0, 0.0, 1.0, -3.0], [0.0, -1.0, 0.0, 2.0], [0.0, 0.0, 0.0, 1.0]]);
    let scene = dir.path().file_name().unwrap().to_str().unwrap().to_string();
    let mut train = String::new();
    for seq in 1..=2 {
        for i in 0..FRAMES {
            train.push_str(&format!("seq-0{seq}/frame-{i:06}.color.png {h} {h} 0 0 1 2 3 500\n"));
        }
    }
    std::fs::write(dir.path().join(format!("{scene}_train.txt")), train).unwrap();
    let test: Vec<PgtLine> = (0..FRAMES)
        .map(|i| PgtLine { name: format!("seq-03/frame-{i:06}.color.png"), c2w: closed_form_pose(7 + i), focal: 510.0 })
        .collect();
    writer::write_pgt(dir.path(), &scene, Split::Test, &test).unwrap();

    let d = Dataset::load(dir.path(), &LoadOptions { poses: PoseChoice::Pgt, ..Default::default() }).unwrap();
    assert_eq!(d.pose_source, PoseSource::SfmPgt);
    for f in &d.train {
        assert_mat_eq(&f.camera.c2w, &expected, 1e-12);
        // The pGT focal (at 640x480) replaces 525, scaled by 0.1.
        assert!((f.camera.fx - 50.0).abs() < 1e-12 && (f.camera.cx - 32.0).abs() < 1e-12);
        // Independent check: the world point the camera looks at 1 m ahead.
        let ahead = f.camera.c2w.transform_point3(DVec3::Z);
        assert!((ahead - DVec3::new(-1.0, -2.0, 2.0)).length() < 1e-12);
    }
    for (i, f) in d.test.iter().enumerate() {
        assert_mat_eq(&f.camera.c2w, &closed_form_pose(7 + i as u32), 1e-12);
        assert!((f.camera.fx - 51.0).abs() < 1e-12);
    }
    // The default still reads pose.txt.
    let dslam = Dataset::load(dir.path(), &LoadOptions::default()).unwrap();
    assert_eq!(dslam.pose_source, PoseSource::Dslam);
    assert_mat_eq(&dslam.train[0].camera.c2w, &closed_form_pose(100), 1e-12);
}

fn load_err(dir: &TempDir, options: &LoadOptions) -> (DatasetError, String) {
    let e = Dataset::load(dir.path(), options).unwrap_err();
    let msg = e.to_string();
    (e, msg)
}

#[test]
fn split_naming_a_missing_sequence() {
    let dir = fixture("missing-seq");
    std::fs::write(dir.path().join("TestSplit.txt"), "sequence3\nsequence9\n").unwrap();
    let (e, msg) = load_err(&dir, &LoadOptions::default());
    assert!(matches!(e, DatasetError::MissingSequence { line: 2, .. }), "{e:?}");
    assert!(msg.contains("TestSplit.txt") && msg.contains("seq-09") && msg.contains("sequence9"), "{msg}");
    std::fs::write(dir.path().join("TestSplit.txt"), "seq3\n").unwrap();
    let (e, msg) = load_err(&dir, &LoadOptions::default());
    assert!(matches!(e, DatasetError::Line { .. }) && msg.contains("sequenceN"), "{msg}");
}

#[test]
fn bad_pose_files() {
    let cases = [
        ("1 0 0 0\n0 1 0 0\n0 0 1 0\n", "3 rows"),
        ("1 0 0 0\n0 1 0 NaN\n0 0 1 0\n0 0 0 1\n", "not a finite number"),
        ("2 0 0 0\n0 2 0 0\n0 0 2 0\n0 0 0 1\n", "not a rotation"),
        ("1 0 0 0\n0 1 0 0\n0 0 -1 0\n0 0 0 1\n", "det = -1"),
    ];
    for (text, problem) in cases {
        let dir = fixture("bad-pose");
        let bad = dir.path().join("seq-02/frame-000005.pose.txt");
        std::fs::write(&bad, text).unwrap();
        let (e, msg) = load_err(&dir, &LoadOptions::default());
        assert!(matches!(e, DatasetError::Pose { .. }), "{e:?}");
        assert!(msg.contains("seq-02/frame-000005.pose.txt") && msg.contains(problem), "{msg}");
    }
    // A missing pose file is named too.
    let dir = fixture("no-pose");
    std::fs::remove_file(dir.path().join("seq-03/frame-000004.pose.txt")).unwrap();
    let (e, msg) = load_err(&dir, &LoadOptions::default());
    assert!(matches!(e, DatasetError::Io { .. }) && msg.contains("frame-000004.pose.txt"), "{msg}");
}

#[test]
fn unreadable_images() {
    let dir = fixture("bad-image");
    std::fs::write(dir.path().join("seq-01/frame-000005.color.png"), b"this is not a png").unwrap();
    let (e, msg) = load_err(&dir, &LoadOptions::default());
    assert!(matches!(e, DatasetError::Image { .. }), "{e:?}");
    assert!(msg.contains("seq-01/frame-000005.color.png") && msg.contains("not a readable image"), "{msg}");

    // An 8-bit depth map loads as a frame but fails, named, when decoded.
    let dir = fixture("bad-depth");
    let png = common::solid_png(DEPTH_SIZE.0, DEPTH_SIZE.1, [1, 2, 3]);
    std::fs::write(dir.path().join("seq-03/frame-000000.depth.png"), png).unwrap();
    let d = Dataset::load(dir.path(), &LoadOptions::default()).unwrap();
    let msg = d.test[0].load_depth().unwrap_err().to_string();
    assert!(msg.contains("frame-000000.depth.png") && msg.contains("16-bit"), "{msg}");
}

#[test]
fn pgt_problems_are_named() {
    let dir = fixture("pgt-bad");
    let (_, msg) = load_err(&dir, &LoadOptions { poses: PoseChoice::Pgt, ..Default::default() });
    assert!(msg.contains("_train.txt") && msg.contains("visloc_pseudo_gt_limitations"), "{msg}");
    let scene = dir.path().file_name().unwrap().to_str().unwrap().to_string();
    std::fs::write(dir.path().join(format!("{scene}_train.txt")), "seq-01/frame-000000.color.png 1 0 0 0 1 2 3\n")
        .unwrap();
    std::fs::write(dir.path().join(format!("{scene}_test.txt")), "").unwrap();
    let (e, msg) = load_err(&dir, &LoadOptions { poses: PoseChoice::Pgt, ..Default::default() });
    assert!(matches!(e, DatasetError::Line { line: 1, .. }) && msg.contains("8 fields"), "{msg}");
    std::fs::write(dir.path().join(format!("{scene}_train.txt")), "seq-01/frame-000000.color.png 1 0 0 0 1 2 3 500\n")
        .unwrap();
    let (_, msg) = load_err(&dir, &LoadOptions { poses: PoseChoice::Pgt, ..Default::default() });
    assert!(msg.contains("no pose for seq-01/frame-000005.color.png"), "{msg}");
}

#[test]
fn zero_stride_is_refused() {
    let dir = fixture("stride");
    let (e, _) = load_err(&dir, &LoadOptions { train_stride: Some(0), ..Default::default() });
    assert!(matches!(e, DatasetError::Options(_)));
}

#[test]
fn scene_resolution_and_the_missing_dataset_message() {
    let root = TempDir::new("data-root");
    seven_scenes_fixture(&root.path().join("chess"), 2, SIZE, DEPTH_SIZE);
    let by_name = Dataset::open("chess", root.path(), &LoadOptions::default()).unwrap();
    assert_eq!(by_name.name, "chess");
    let path = root.path().join("chess");
    let by_path =
        Dataset::open(path.to_str().unwrap(), std::path::Path::new("/nonexistent"), &LoadOptions::default()).unwrap();
    assert_eq!(by_path.train.len(), by_name.train.len());

    let e = Dataset::open("fire", root.path(), &LoadOptions::default()).unwrap_err();
    let msg = e.to_string();
    assert!(matches!(e, DatasetError::NotFound { .. }));
    let expected_dir = root.path().join("fire").display().to_string();
    for needle in [expected_dir.as_str(), "TrainSplit.txt", "fire.zip", "rgb-d-dataset-7-scenes", "synth make-scene"] {
        assert!(msg.contains(needle), "missing `{needle}` in: {msg}");
    }
    let e = Dataset::open("KingsCollege", root.path(), &LoadOptions::default()).unwrap_err().to_string();
    assert!(e.contains("dataset_train.txt") && e.contains("1810/251342") && e.contains("synth make-scene"), "{e}");
}

#[test]
fn identity_pose_file_round_trips() {
    // Guards the writer/loader pair itself: a pose written is the pose read.
    let dir = fixture("round-trip");
    let m = DMat4::from_cols_array_2d(&[
        [0.0, 1.0, 0.0, 0.0],
        [-1.0, 0.0, 0.0, 0.0],
        [0.0, 0.0, 1.0, 0.0],
        [0.25, -0.5, 1.75, 1.0],
    ]);
    std::fs::write(dir.path().join("seq-03/frame-000002.pose.txt"), synth::dataset::pose::format_matrix4(&m)).unwrap();
    let d = Dataset::load(dir.path(), &LoadOptions::default()).unwrap();
    assert_eq!(d.test[2].camera.c2w, m);
}
