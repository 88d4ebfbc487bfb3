//! The Cambridge Landmarks loader on a fixture in the real layout: the centre + world-to-camera
//! quaternion inversion against closed-form poses, NVM focal lengths matched by stem (.jpg vs
//! .png), intrinsics after the 854x480 resize, subsampling, skipped outliers, bad input.

mod common;

use std::fmt::Write as _;
use std::path::Path;

use common::{assert_mat_eq, solid_png, TempDir};
use glam::{DMat3, DMat4, DVec3};
use splat::camera::mat4_from_rows;
use synth::dataset::{Dataset, DatasetError, Layout, LoadOptions, PoseChoice, PoseSource, Split};

const W: u32 = 96;
const H: u32 = 54;
const TRAIN: u32 = 6;
const TEST: u32 = 3;
const HEADER: &str = "Visual Landmark Dataset V1\nImageFile, Camera Position [X Y Z W P Q R]\n\n";

/// Train frame i (1-based): centre (i, 0, 1), world-to-camera rotation a = 0.2 i about z.
/// Frame 1 is written as the explicit 90-degree case instead (see the test).
fn angle(i: u32) -> f64 {
    0.2 * i as f64
}

/// c2w = [Rz(a)^T | C], written out by hand: Rz(-a) = [[cos, sin, 0], [-sin, cos, 0], [0, 0, 1]].
fn expected_c2w(a: f64, c: DVec3) -> DMat4 {
    mat4_from_rows(&[
        [a.cos(), a.sin(), 0.0, c.x],
        [-a.sin(), a.cos(), 0.0, c.y],
        [0.0, 0.0, 1.0, c.z],
        [0.0, 0.0, 0.0, 1.0],
    ])
}

fn focal(seq: u32, i: u32) -> f64 {
    80.0 + 10.0 * seq as f64 + i as f64
}

/// Writes the fixture; `extra_train` lines are appended to dataset_train.txt.
fn fixture(root: &Path, extra_train: &str) {
    let png = solid_png(W, H, [10, 200, 30]);
    let h = std::f64::consts::FRAC_1_SQRT_2;
    let mut train = String::from(HEADER);
    let mut nvm = String::new();
    let mut cams = 0;
    for i in 1..=TRAIN {
        if i == 1 {
            // 90 degrees about z, w first: (cos 45, 0, 0, sin 45); centre (1, 2, 3).
            writeln!(train, "seq1/frame00001.png 1 2 3 {h} 0 0 {h}").unwrap();
        } else {
            let a = angle(i);
            writeln!(train, "seq1/frame{i:05}.png {i} 0 1 {} 0 0 {}", (a / 2.0).cos(), (a / 2.0).sin()).unwrap();
        }
    }
    train.push_str(extra_train);
    let mut test = String::from(HEADER);
    for i in 1..=TEST {
        writeln!(test, "seq2/frame{i:05}.png 0 {i} 2 1 0 0 0").unwrap();
    }
    for (seq, n) in [(1, TRAIN + 3), (2, TEST)] {
        for i in 1..=n {
            std::fs::create_dir_all(root.join(format!("seq{seq}"))).unwrap();
            std::fs::write(root.join(format!("seq{seq}/frame{i:05}.png")), &png).unwrap();
            // NVM: .jpg names; pose fields are ignored by the loader (the txt's are used).
            writeln!(nvm, "seq{seq}/frame{i:05}.jpg {} 1 0 0 0 0 0 0 0 0", focal(seq, i)).unwrap();
            cams += 1;
        }
    }
    let points = "1.5 2.5 3.5 255 0 7 1 0 0 1.0 2.0\n-1 -2 -3 1 2 3 2 0 0 1 1 1 0 2 2\n";
    let nvm = format!("NVM_V3\n\n{cams}\n{nvm}\n2\n{points}\n0\n");
    std::fs::write(root.join("dataset_train.txt"), train).unwrap();
    std::fs::write(root.join("dataset_test.txt"), test).unwrap();
    std::fs::write(root.join("reconstruction.nvm"), nvm).unwrap();
}

#[test]
fn poses_focal_lengths_resize_and_points() {
    let dir = TempDir::new("cambridge");
    fixture(dir.path(), "");
    let d = Dataset::load(dir.path(), &LoadOptions::default()).unwrap();
    assert_eq!(d.layout, Layout::Cambridge);
    assert_eq!(d.pose_source, PoseSource::CambridgeSfm);
    // Every 2nd training line: frames 1, 3, 5; the whole test set.
    let names: Vec<&str> = d.train.iter().map(|f| f.name.as_str()).collect();
    assert_eq!(names, ["seq1/frame00001.png", "seq1/frame00003.png", "seq1/frame00005.png"]);
    assert_eq!(d.test.len(), TEST as usize);
    assert!(d.test.iter().all(|f| f.split == Split::Test && f.sequence == "seq2"));

    // The explicit case: c2w = [Rz(90)^T | C] = [[0,1,0,1],[-1,0,0,2],[0,0,1,3]].
    let first =
        mat4_from_rows(&[[0.0, 1.0, 0.0, 1.0], [-1.0, 0.0, 0.0, 2.0], [0.0, 0.0, 1.0, 3.0], [0.0, 0.0, 0.0, 1.0]]);
    assert_mat_eq(&d.train[0].camera.c2w, &first, 1e-12);
    for (f, i) in d.train[1..].iter().zip([3, 5]) {
        assert_mat_eq(&f.camera.c2w, &expected_c2w(angle(i), DVec3::new(i as f64, 0.0, 1.0)), 1e-12);
    }
    // Identity rotation in the test set: c2w rotation is the identity, t the centre.
    for (k, f) in d.test.iter().enumerate() {
        assert_mat_eq(&f.camera.c2w, &expected_c2w(0.0, DVec3::new(0.0, k as f64 + 1.0, 2.0)), 1e-12);
    }

    // 96x54 -> 854x480 (height 480, width ceil(480 * 96 / 54)); focal scaled per axis,
    // principal point at the centre of the resized image.
    for (f, i) in d.train.iter().zip([1, 3, 5]) {
        let k = &f.camera;
        assert_eq!((k.width, k.height), (854, 480));
        assert_eq!(f.image_size, (W, H));
        assert!((k.fx - focal(1, i) * 854.0 / 96.0).abs() < 1e-9, "{k:?}");
        assert!((k.fy - focal(1, i) * 480.0 / 54.0).abs() < 1e-9, "{k:?}");
        assert_eq!((k.cx, k.cy), (427.0, 240.0));
        assert!(f.depth.is_none());
    }
    let img = d.train[1].load_rgb().unwrap();
    assert_eq!(img.dimensions(), (854, 480));
    assert_eq!(img.get_pixel(400, 200).0, [10, 200, 30]);

    // No resize when the target height is the files' height.
    let native = Dataset::load(dir.path(), &LoadOptions { cambridge_height: H, ..Default::default() }).unwrap();
    assert_eq!(
        (native.test[2].camera.width, native.test[2].camera.fx, native.test[2].camera.cx),
        (W, focal(2, 3), 48.0)
    );

    // NVM points, for 3DGS initialisation.
    assert_eq!(d.points.len(), 2);
    assert_eq!(d.points[0].position, DVec3::new(1.5, 2.5, 3.5));
    assert_eq!(d.points[0].color, [255, 0, 7]);
    assert_eq!(d.points[1].position, DVec3::new(-1.0, -2.0, -3.0));
    assert!(d.scene_bounds.is_some());
    assert!(d.skipped.is_empty());
}

#[test]
fn outliers_are_skipped_and_reported() {
    let dir = TempDir::new("cambridge-skip");
    // Lines 10, 11, 12 (after 3 header lines and 6 frames): with stride 1 all are visited.
    let extra = "seq1/frame00007.png 1 NaN 3 1 0 0 0\n\
                 seq1/frame00008.png 100000 0 0 1 0 0 0\n\
                 seq1/frame00010.png 0 0 0 1 0 0 0\n";
    fixture(dir.path(), extra);
    let d = Dataset::load(dir.path(), &LoadOptions { train_stride: Some(1), ..Default::default() }).unwrap();
    assert_eq!(d.train.len(), TRAIN as usize);
    let reasons: Vec<(&str, &str)> = d.skipped.iter().map(|s| (s.name.as_str(), s.reason.as_str())).collect();
    assert_eq!(reasons.len(), 3, "{reasons:?}");
    assert!(reasons[0].0 == "seq1/frame00007.png" && reasons[0].1.contains("non-finite"), "{reasons:?}");
    assert!(reasons[1].0 == "seq1/frame00008.png" && reasons[1].1.contains("exceeds"), "{reasons:?}");
    assert!(reasons[2].0 == "seq1/frame00010.png" && reasons[2].1.contains("not in reconstruction.nvm"), "{reasons:?}");
    assert!(d.skipped.iter().all(|s| s.split == Split::Train));
    // A just-inside translation is kept: centre 9999 along x with identity rotation.
    let dir = TempDir::new("cambridge-keep");
    fixture(dir.path(), "seq1/frame00007.png 9999 0 0 1 0 0 0\n");
    let d = Dataset::load(dir.path(), &LoadOptions { train_stride: Some(1), ..Default::default() }).unwrap();
    assert_eq!(d.train.len(), TRAIN as usize + 1);
}

#[test]
fn bad_lines_and_files_are_named() {
    // An image name and 6 numbers (7 fields): a truncated line.
    let dir = TempDir::new("cambridge-bad");
    fixture(dir.path(), "seq1/frame00007.png 1 2 3 1 0 0\n");
    let e = Dataset::load(dir.path(), &LoadOptions::default()).unwrap_err();
    let msg = e.to_string();
    assert!(matches!(e, DatasetError::Line { line: 10, .. }), "{e:?}");
    assert!(msg.contains("dataset_train.txt") && msg.contains("found 6 numbers"), "{msg}");

    // 7 numbers and no image name.
    let dir = TempDir::new("cambridge-noname");
    fixture(dir.path(), "1 2 3 1 0 0 0\n");
    let msg = Dataset::load(dir.path(), &LoadOptions::default()).unwrap_err().to_string();
    assert!(msg.contains("line 10") && msg.contains("starts with the number"), "{msg}");

    // A word where a number belongs.
    let dir = TempDir::new("cambridge-word");
    fixture(dir.path(), "seq1/frame00007.png 1 2 three 1 0 0 0\n");
    let msg = Dataset::load(dir.path(), &LoadOptions::default()).unwrap_err().to_string();
    assert!(msg.contains("`three` is not a number"), "{msg}");

    // A name that leaves the scene folder, up or from the root; `..` inside a file name is fine.
    for (tag, name) in [("up", "seq1/../../frame00007.png"), ("root", "/tmp/frame00007.png")] {
        let dir = TempDir::new(&format!("cambridge-escape-{tag}"));
        fixture(dir.path(), &format!("{name} 1 2 3 1 0 0 0\n"));
        let msg = Dataset::load(dir.path(), &LoadOptions::default()).unwrap_err().to_string();
        assert!(msg.contains("line 10") && msg.contains("leaves the scene folder"), "{msg}");
    }
    let dir = TempDir::new("cambridge-dots");
    fixture(dir.path(), "seq1/frame..00007.png 1 2 3 1 0 0 0\n");
    let d = Dataset::load(dir.path(), &LoadOptions::default()).unwrap();
    assert!(d.skipped.iter().any(|s| s.name == "seq1/frame..00007.png" && s.reason.contains("not in")), "{:?}", d.skipped);

    // No NVM: no focal lengths.
    let dir = TempDir::new("cambridge-nonvm");
    fixture(dir.path(), "");
    std::fs::remove_file(dir.path().join("reconstruction.nvm")).unwrap();
    let e = Dataset::load(dir.path(), &LoadOptions::default()).unwrap_err();
    assert!(matches!(e, DatasetError::File { .. }) && e.to_string().contains("reconstruction.nvm"), "{e}");

    // NVM camera with a bad focal length.
    let dir = TempDir::new("cambridge-badnvm");
    fixture(dir.path(), "");
    let nvm = std::fs::read_to_string(dir.path().join("reconstruction.nvm")).unwrap();
    std::fs::write(dir.path().join("reconstruction.nvm"), nvm.replacen(" 91 ", " -5 ", 1)).unwrap();
    let e = Dataset::load(dir.path(), &LoadOptions::default()).unwrap_err();
    assert!(matches!(e, DatasetError::Line { line: 4, .. }) && e.to_string().contains("must be positive"), "{e}");

    // An unreadable image.
    let dir = TempDir::new("cambridge-badimg");
    fixture(dir.path(), "");
    std::fs::write(dir.path().join("seq2/frame00002.png"), b"garbage").unwrap();
    let e = Dataset::load(dir.path(), &LoadOptions::default()).unwrap_err();
    assert!(matches!(e, DatasetError::Image { .. }) && e.to_string().contains("seq2/frame00002.png"), "{e}");

    // The pseudo ground truth is a 7-Scenes thing.
    let dir = TempDir::new("cambridge-pgt");
    fixture(dir.path(), "");
    let e = Dataset::load(dir.path(), &LoadOptions { poses: PoseChoice::Pgt, ..Default::default() }).unwrap_err();
    assert!(matches!(e, DatasetError::Options(_)), "{e}");
}

#[test]
fn world_to_camera_convention_by_projection() {
    // Independent geometry: Cambridge's quaternion maps world to camera, x_cam = R(q) (X - C).
    // For frame 1, R(q) is 90 degrees about z (x -> y), C = (1, 2, 3): the world point C + e_x
    // must land at camera (0, 1, 0), and C + 2 e_z (on the rotation axis) at camera (0, 0, 2).
    let dir = TempDir::new("cambridge-proj");
    fixture(dir.path(), "");
    let d = Dataset::load(dir.path(), &LoadOptions::default()).unwrap();
    let cam = &d.train[0].camera;
    let c = DVec3::new(1.0, 2.0, 3.0);
    assert!((cam.w2c().transform_point3(c + DVec3::X) - DVec3::Y).length() < 1e-12);
    assert!((cam.w2c().transform_point3(c + 2.0 * DVec3::Z) - 2.0 * DVec3::Z).length() < 1e-12);
    assert!((cam.centre() - c).length() < 1e-12);
    assert!((DMat3::from_mat4(cam.c2w).determinant() - 1.0).abs() < 1e-12);
}
