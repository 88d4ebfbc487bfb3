//! The COLMAP loader: a hand-written text model against closed-form poses and intrinsics, the
//! same model as hand-built binary files (written from the format spec here, not by the crate),
//! the split rules, the undistorter's `sparse/` folder, the procedural scene written in this
//! layout, and bad input named.

mod common;

use std::fmt::Write as _;
use std::path::Path;

use common::{assert_mat_eq, solid_png, TempDir};
use glam::{DMat3, DMat4, DVec3};
use splat::camera::mat4_from_rows;
use synth::dataset::procedural::{make_scene, MakeSceneConfig, OutputLayout};
use synth::dataset::{Dataset, Layout, LoadOptions, PoseChoice, PoseSource, Split};

/// Camera 1: SIMPLE_PINHOLE f 100 at (64, 48) for 128x96; camera 2: PINHOLE fx 90 fy 95 at
/// (63, 47), also 128x96. The image files are 64x48, half that: intrinsics halve.
const CAMERAS_TXT: &str = "# Camera list with one line of data per camera:\n\
#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]\n\
# Number of cameras: 2\n\
1 SIMPLE_PINHOLE 128 96 100 64 48\n\
2 PINHOLE 128 96 90 95 63 47\n";
const FILE_W: u32 = 64;
const FILE_H: u32 = 48;
/// Images `img00.png` .. `img09.png`, listed out of name order.
const IMAGES: u32 = 10;

/// World-to-camera pose of image i: image 3 is 90 degrees about z, (w, x, y, z) = (cos 45, 0, 0,
/// sin 45), t (1, 2, 3); image 5 is 90 degrees about x and image 7 about y, t (0, 0, i); the
/// others turn a = 0.1 i about z, t (0, 0, i).
fn w2c(i: u32) -> ([f64; 4], [f64; 3]) {
    let h = std::f64::consts::FRAC_1_SQRT_2;
    if i == 3 {
        ([h, 0.0, 0.0, h], [1.0, 2.0, 3.0])
    } else if i == 5 {
        ([h, h, 0.0, 0.0], [0.0, 0.0, 5.0])
    } else if i == 7 {
        ([h, 0.0, h, 0.0], [0.0, 0.0, 7.0])
    } else {
        let a = 0.1 * i as f64;
        ([(a / 2.0).cos(), 0.0, 0.0, (a / 2.0).sin()], [0.0, 0.0, i as f64])
    }
}

/// c2w of image i written out by hand: R = Rz(a) maps world to camera, so c2w = [Rz(-a) | -Rz(-a) t].
fn expected_c2w(i: u32) -> DMat4 {
    if i == 3 {
        // Rz(-90) = [[0, 1, 0], [-1, 0, 0], [0, 0, 1]]; centre = -Rz(-90) (1, 2, 3) = (-2, 1, -3).
        return mat4_from_rows(&[[0.0, 1.0, 0.0, -2.0], [-1.0, 0.0, 0.0, 1.0], [0.0, 0.0, 1.0, -3.0], [0.0, 0.0, 0.0, 1.0]]);
    }
    if i == 5 {
        // Rx(90) maps y to z and z to -y; its transpose, Rx(-90) = [[1, 0, 0], [0, 0, 1],
        // [0, -1, 0]], takes t = (0, 0, 5) to (0, 5, 0): the centre is (0, -5, 0).
        return mat4_from_rows(&[[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 1.0, -5.0], [0.0, -1.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]]);
    }
    if i == 7 {
        // Ry(90) maps z to x and x to -z; Ry(-90) = [[0, 0, -1], [0, 1, 0], [1, 0, 0]] takes
        // t = (0, 0, 7) to (-7, 0, 0): the centre is (7, 0, 0).
        return mat4_from_rows(&[[0.0, 0.0, -1.0, 7.0], [0.0, 1.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]]);
    }
    let a = 0.1 * i as f64;
    // Rz(-a) t with t = (0, 0, i) is (0, 0, i): the centre is (0, 0, -i).
    mat4_from_rows(&[[a.cos(), a.sin(), 0.0, 0.0], [-a.sin(), a.cos(), 0.0, 0.0], [0.0, 0.0, 1.0, -(i as f64)], [0.0, 0.0, 0.0, 1.0]])
}

fn camera_of(i: u32) -> u32 {
    1 + i % 2
}

/// Image i's name, with a folder for the odd ones (`seqB/img01.png`).
fn name(i: u32) -> String {
    if i % 2 == 1 {
        format!("seqB/img{i:02}.png")
    } else {
        format!("img{i:02}.png")
    }
}

/// The order images are listed in: not name order.
fn listed() -> Vec<u32> {
    vec![3, 0, 9, 1, 8, 2, 7, 4, 6, 5]
}

/// Points: (1.5, -2, 3) red with a two-element track, (0, 0, 10) grey with none.
const POINTS: [([f64; 3], [u8; 3]); 2] = [([1.5, -2.0, 3.0], [255, 0, 7]), ([0.0, 0.0, 10.0], [128, 128, 128])];

fn write_images(root: &Path) {
    let png = solid_png(FILE_W, FILE_H, [30, 60, 90]);
    for i in 0..IMAGES {
        let p = root.join("images").join(name(i));
        std::fs::create_dir_all(p.parent().unwrap()).unwrap();
        std::fs::write(p, &png).unwrap();
    }
}

fn text_model(model: &Path) {
    std::fs::create_dir_all(model).unwrap();
    std::fs::write(model.join("cameras.txt"), CAMERAS_TXT).unwrap();
    let mut images = String::from(
        "# Image list with two lines of data per image:\n#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME\n\
         #   POINTS2D[] as (X, Y, POINT3D_ID)\n",
    );
    for i in listed() {
        let (q, t) = w2c(i);
        writeln!(images, "{} {} {} {} {} {} {} {} {} {}", i + 100, q[0], q[1], q[2], q[3], t[0], t[1], t[2], camera_of(i), name(i)).unwrap();
        // Some images carry 2D points, some an empty line, as COLMAP writes them.
        if i % 3 == 0 {
            images.push('\n');
        } else {
            images.push_str("10.5 20.25 1 11 21 -1\n");
        }
    }
    std::fs::write(model.join("images.txt"), images).unwrap();
    let mut points = String::from("# 3D point list with one line of data per point:\n");
    for (k, (p, c)) in POINTS.iter().enumerate() {
        let track = if k == 0 { " 103 0 105 1" } else { "" };
        writeln!(points, "{} {} {} {} {} {} {} 0.5{track}", k + 1, p[0], p[1], p[2], c[0], c[1], c[2]).unwrap();
    }
    std::fs::write(model.join("points3D.txt"), points).unwrap();
}

/// The same model as COLMAP's binary files, built byte by byte from the format
/// (`colmap/scene/reconstruction_io.cc`, little-endian).
fn binary_model(model: &Path) {
    std::fs::create_dir_all(model).unwrap();
    let mut cams = Vec::new();
    cams.extend(2u64.to_le_bytes());
    for (id, model_id, params) in [(1u32, 0i32, vec![100.0, 64.0, 48.0]), (2, 1, vec![90.0, 95.0, 63.0, 47.0])] {
        cams.extend(id.to_le_bytes());
        cams.extend(model_id.to_le_bytes());
        cams.extend(128u64.to_le_bytes());
        cams.extend(96u64.to_le_bytes());
        params.iter().for_each(|v: &f64| cams.extend(v.to_le_bytes()));
    }
    std::fs::write(model.join("cameras.bin"), cams).unwrap();
    let mut imgs = Vec::new();
    imgs.extend((IMAGES as u64).to_le_bytes());
    for i in listed() {
        let (q, t) = w2c(i);
        imgs.extend((i + 100).to_le_bytes());
        q.iter().chain(&t).for_each(|v| imgs.extend(v.to_le_bytes()));
        imgs.extend(camera_of(i).to_le_bytes());
        imgs.extend(name(i).as_bytes());
        imgs.push(0);
        let n2d: u64 = if i % 3 == 0 { 0 } else { 2 };
        imgs.extend(n2d.to_le_bytes());
        for k in 0..n2d {
            imgs.extend((10.5 + k as f64).to_le_bytes());
            imgs.extend(20.25f64.to_le_bytes());
            imgs.extend((k as i64 - 1).to_le_bytes());
        }
    }
    std::fs::write(model.join("images.bin"), imgs).unwrap();
    let mut pts = Vec::new();
    pts.extend((POINTS.len() as u64).to_le_bytes());
    for (k, (p, c)) in POINTS.iter().enumerate() {
        pts.extend((k as u64 + 1).to_le_bytes());
        p.iter().for_each(|v| pts.extend(v.to_le_bytes()));
        pts.extend(c);
        pts.extend(0.5f64.to_le_bytes());
        let track: &[(u32, u32)] = if k == 0 { &[(103, 0), (105, 1)] } else { &[] };
        pts.extend((track.len() as u64).to_le_bytes());
        for (image, idx) in track {
            pts.extend(image.to_le_bytes());
            pts.extend(idx.to_le_bytes());
        }
    }
    std::fs::write(model.join("points3D.bin"), pts).unwrap();
}

fn load(root: &Path) -> Dataset {
    Dataset::load(root, &LoadOptions::default()).unwrap()
}

fn load_err(root: &Path) -> String {
    Dataset::load(root, &LoadOptions::default()).unwrap_err().to_string()
}

/// The index i of a frame named by [`name`].
fn index(frame_name: &str) -> u32 {
    frame_name.trim_end_matches(".png").rsplit("img").next().unwrap().parse().unwrap()
}

fn check_frames(d: &Dataset) {
    for f in d.all_frames() {
        let i = index(&f.name);
        assert_mat_eq(&f.camera.c2w, &expected_c2w(i), 1e-12);
        // Files are half the camera's 128x96: every intrinsic halves.
        let want = if camera_of(i) == 1 { (50.0, 50.0, 32.0, 24.0) } else { (45.0, 47.5, 31.5, 23.5) };
        assert_eq!((f.camera.fx, f.camera.fy, f.camera.cx, f.camera.cy), want, "{}", f.name);
        assert_eq!((f.camera.width, f.camera.height, f.image_size), (FILE_W, FILE_H, (FILE_W, FILE_H)));
        assert_eq!(f.image, d.root.join("images").join(&f.name));
        assert_eq!(f.sequence, if i % 2 == 1 { "seqB" } else { "images" });
        assert!(f.depth.is_none());
    }
    // An independent check of the inversion: image 3 sees the world point X at R X + t.
    let f = d.frame(&name(3)).unwrap();
    let x = DVec3::new(0.3, -0.7, 2.0);
    let r = DMat3::from_cols(DVec3::Y, -DVec3::X, DVec3::Z); // Rz(90): x -> y
    let cam = r * x + DVec3::new(1.0, 2.0, 3.0);
    assert!((f.camera.c2w.inverse().transform_point3(x) - cam).length() < 1e-12);
}

#[test]
fn text_model_gives_closed_form_poses_intrinsics_split_and_points() {
    let dir = TempDir::new("colmap-text");
    write_images(dir.path());
    text_model(&dir.path().join("sparse/0"));
    let d = load(dir.path());
    assert_eq!((d.layout, d.pose_source), (Layout::Colmap, PoseSource::Colmap));
    // No test list: every 8th name in sorted order ("img00.png", "img02.png", ..., then
    // "seqB/img01.png", ...), so the 1st and the 9th.
    let sorted = ["img00.png", "img02.png", "img04.png", "img06.png", "img08.png", "seqB/img01.png", "seqB/img03.png", "seqB/img05.png", "seqB/img07.png", "seqB/img09.png"];
    let names = |s: Split| d.frames(s).iter().map(|f| f.name.clone()).collect::<Vec<_>>();
    assert_eq!(names(Split::Test), [sorted[0], sorted[8]]);
    let train: Vec<&str> = sorted.iter().enumerate().filter(|(k, _)| k % 8 != 0).map(|(_, n)| *n).collect();
    assert_eq!(names(Split::Train), train);
    check_frames(&d);
    assert_eq!(d.points.len(), 2);
    assert_eq!((d.points[0].position, d.points[0].color), (DVec3::new(1.5, -2.0, 3.0), [255, 0, 7]));
    assert_eq!((d.points[1].position, d.points[1].color), (DVec3::new(0.0, 0.0, 10.0), [128, 128, 128]));
    assert!(d.scene_bounds.is_some());

    // A test list replaces the every-8th rule; strides apply within each split.
    std::fs::write(dir.path().join("test_images.txt"), "# held out\nseqB/img05.png\n\nimg04.png\nimg06.png\n").unwrap();
    let d = load(dir.path());
    let got = |s: Split| d.frames(s).iter().map(|f| f.name.clone()).collect::<Vec<_>>();
    assert_eq!(got(Split::Test), ["img04.png", "img06.png", "seqB/img05.png"]);
    assert_eq!(got(Split::Train).len(), 7);
    let strided = Dataset::load(dir.path(), &LoadOptions { train_stride: Some(3), test_stride: Some(2), ..Default::default() }).unwrap();
    let got = |s: Split| strided.frames(s).iter().map(|f| f.name.clone()).collect::<Vec<_>>();
    assert_eq!(got(Split::Train), ["img00.png", "seqB/img01.png", "seqB/img09.png"]);
    assert_eq!(got(Split::Test), ["img04.png", "seqB/img05.png"]);
}

#[test]
fn binary_model_loads_as_the_text_model() {
    let text = TempDir::new("colmap-txt");
    write_images(text.path());
    text_model(&text.path().join("sparse/0"));
    let bin = TempDir::new("colmap-bin");
    write_images(bin.path());
    binary_model(&bin.path().join("sparse/0"));
    let (a, b) = (load(text.path()), load(bin.path()));
    check_frames(&b);
    for (fa, fb) in a.all_frames().zip(b.all_frames()) {
        assert_eq!((&fa.name, fa.split, fa.camera.c2w, fa.camera.fx, fa.camera.fy), (&fb.name, fb.split, fb.camera.c2w, fb.camera.fx, fb.camera.fy));
    }
    assert_eq!((a.train.len(), a.test.len()), (b.train.len(), b.test.len()));
    assert_eq!(a.points, b.points);
    // With both formats in one folder the binary one is read (COLMAP's default output).
    std::fs::write(bin.path().join("sparse/0/cameras.txt"), "1 PINHOLE 128 96 1 1 1 1\n2 PINHOLE 128 96 1 1 1 1\n").unwrap();
    std::fs::write(bin.path().join("sparse/0/images.txt"), "").unwrap();
    assert_eq!(load(bin.path()).train[0].camera.fx, a.train[0].camera.fx);
}

#[test]
fn the_undistorters_sparse_folder_is_found() {
    let dir = TempDir::new("colmap-undistorted");
    write_images(dir.path());
    text_model(&dir.path().join("sparse"));
    assert_eq!(Layout::detect(dir.path()), Some(Layout::Colmap));
    check_frames(&load(dir.path()));
}

#[test]
fn benchmark_split_files_come_before_a_model_beside_them() {
    let dir = TempDir::new("colmap-beside-7scenes");
    common::seven_scenes_fixture(dir.path(), 2, (32, 24), (32, 24));
    write_images(dir.path());
    text_model(&dir.path().join("sparse/0"));
    assert_eq!(Layout::detect(dir.path()), Some(Layout::SevenScenes));
    std::fs::remove_file(dir.path().join("TrainSplit.txt")).unwrap();
    assert_eq!(Layout::detect(dir.path()), Some(Layout::Colmap));
}

#[test]
fn procedural_scene_round_trips_through_the_colmap_loader() {
    let dir = TempDir::new("proc-colmap");
    let config = MakeSceneConfig {
        width: 64,
        height: 36,
        focal: Some(50.0),
        train_sequences: 2,
        test_sequences: 1,
        frames_per_sequence: 4,
        layout: OutputLayout::Colmap,
        ..Default::default()
    };
    let report = make_scene(dir.path(), &config).unwrap();
    let d = load(dir.path());
    assert_eq!(d.layout, Layout::Colmap);
    assert_eq!((d.train.len(), d.test.len()), (8, 4));
    assert_eq!(d.sequences(Split::Test), ["seq3"]);
    for f in d.all_frames() {
        let g = report.frames.iter().find(|g| g.name == f.name).unwrap();
        assert_eq!(f.split, g.split);
        assert_mat_eq(&f.camera.c2w, &g.camera.c2w, 1e-9);
        assert_eq!((f.camera.fx, f.camera.fy, f.camera.cx, f.camera.cy, f.camera.width), (50.0, 50.0, 32.0, 18.0, 64));
    }
    let room = report.scene.scene.room.padded(1e-3);
    assert!(!d.points.is_empty() && d.points.iter().all(|p| room.contains(p.position)));

    // Rewritten in the 7-Scenes layout, nothing of the COLMAP one is left, and back.
    make_scene(dir.path(), &MakeSceneConfig { layout: OutputLayout::SevenScenes, ..config.clone() }).unwrap();
    assert!(!dir.path().join("images").exists() && !dir.path().join("sparse").exists());
    assert!(!dir.path().join("test_images.txt").exists());
    assert_eq!(load(dir.path()).layout, Layout::Procedural);
    make_scene(dir.path(), &config).unwrap();
    assert!(!dir.path().join("seq-01").exists() && !dir.path().join("TrainSplit.txt").exists());
    assert_eq!(load(dir.path()).layout, Layout::Colmap);
    // A binary copy of an earlier model would be read first: a rerun removes it.
    std::fs::write(dir.path().join("sparse/0/images.bin"), [0u8; 8]).unwrap();
    make_scene(dir.path(), &config).unwrap();
    assert!(!dir.path().join("sparse/0/images.bin").exists());
    assert_eq!(load(dir.path()).train.len(), 8);
}

/// A fresh text-model fixture, changed by `edit(model folder)`; returns the load error.
fn broken(tag: &str, edit: impl FnOnce(&Path)) -> String {
    let dir = TempDir::new(tag);
    write_images(dir.path());
    text_model(&dir.path().join("sparse/0"));
    edit(&dir.path().join("sparse/0"));
    load_err(dir.path())
}

fn replace(path: &Path, from: &str, to: &str) {
    let text = std::fs::read_to_string(path).unwrap();
    assert!(text.contains(from), "{from}");
    std::fs::write(path, text.replace(from, to)).unwrap();
}

#[test]
fn bad_models_are_named() {
    let e = broken("colmap-distorted", |m| replace(&m.join("cameras.txt"), "1 SIMPLE_PINHOLE 128 96 100 64 48", "1 SIMPLE_RADIAL 128 96 100 64 48 0.02"));
    assert!(e.contains("cameras.txt") && e.contains("camera 1") && e.contains("image_undistorter"), "{e}");
    let e = broken("colmap-fisheye", |m| replace(&m.join("cameras.txt"), "2 PINHOLE 128 96 90 95 63 47", "2 OPENCV_FISHEYE 128 96 90 95 63 47 0 0 0 0"));
    assert!(e.contains("cameras.txt") && e.contains("OPENCV_FISHEYE"), "{e}");
    let e = broken("colmap-model", |m| replace(&m.join("cameras.txt"), "SIMPLE_PINHOLE", "PINHOLE_PLUS"));
    assert!(e.contains("cameras.txt: line 4") && e.contains("PINHOLE_PLUS"), "{e}");
    let e = broken("colmap-params", |m| replace(&m.join("cameras.txt"), "90 95 63 47", "90 95 63"));
    assert!(e.contains("cameras.txt: line 5") && e.contains("takes 4 parameters, found 3"), "{e}");
    let e = broken("colmap-nan", |m| replace(&m.join("images.txt"), "103 0.7071067811865476", "103 NaN"));
    assert!(e.contains("images.txt") && e.contains("img03") && e.contains("non-finite"), "{e}");
    let e = broken("colmap-zeroq", |m| replace(&m.join("images.txt"), "103 0.7071067811865476 0 0 0.7071067811865476", "103 0 0 0 0"));
    assert!(e.contains("images.txt") && e.contains("img03") && e.contains("zero length"), "{e}");
    let e = broken("colmap-nocam", |m| replace(&m.join("images.txt"), " 1 2 3 2 seqB/img03.png", " 1 2 3 7 seqB/img03.png"));
    assert!(e.contains("images.txt") && e.contains("camera 7 is not in"), "{e}");
    let e = broken("colmap-fields", |m| replace(&m.join("images.txt"), " seqB/img03.png", " seqB/img 03.png"));
    assert!(e.contains("images.txt: line 4") && e.contains("10 fields"), "{e}");
    let e = broken("colmap-escape", |m| replace(&m.join("images.txt"), "seqB/img03.png", "seqB/../../img03.png"));
    assert!(e.contains("leaves the images folder"), "{e}");
    let e = broken("colmap-root", |m| replace(&m.join("images.txt"), "seqB/img03.png", "/tmp/img03.png"));
    assert!(e.contains("leaves the images folder"), "{e}");
    let e = broken("colmap-point", |m| replace(&m.join("points3D.txt"), "255 0 7", "256 0 7"));
    assert!(e.contains("points3D.txt: line 2") && e.contains("256"), "{e}");
    let e = broken("colmap-noimage", |m| std::fs::remove_file(m.parent().unwrap().parent().unwrap().join("images/img04.png")).unwrap());
    assert!(e.contains("img04.png"), "{e}");
    let e = broken("colmap-badpng", |m| std::fs::write(m.parent().unwrap().parent().unwrap().join("images/img04.png"), b"not a png").unwrap());
    assert!(e.contains("img04.png") && e.contains("not a readable image"), "{e}");
    let e = broken("colmap-nocameras", |m| std::fs::remove_file(m.join("cameras.txt")).unwrap());
    assert!(e.contains("cameras.txt"), "{e}");
    let e = broken("colmap-testlist", |m| std::fs::write(m.parent().unwrap().parent().unwrap().join("test_images.txt"), "img04.png\nimg99.png\n").unwrap());
    assert!(e.contains("test_images.txt: line 2") && e.contains("img99.png"), "{e}");
    let e = broken("colmap-one-line", |m| std::fs::write(m.join("images.txt"), "1 1 0 0 0 0 0 0 1 img00.png\n2 1 0 0 0 0 0 1 1 img02.png\n").unwrap());
    assert!(e.contains("images.txt: line 2") && e.contains("two lines per image"), "{e}");
    let e = broken("colmap-twice", |m| std::fs::write(m.join("images.txt"), "1 1 0 0 0 0 0 0 1 img00.png\n\n2 1 0 0 0 0 0 1 1 img00.png\n\n").unwrap());
    assert!(e.contains("images.txt") && e.contains("`img00.png` is listed twice"), "{e}");
    let e = broken("colmap-twice-id", |m| std::fs::write(m.join("images.txt"), "1 1 0 0 0 0 0 0 1 img00.png\n\n1 1 0 0 0 0 0 1 1 img02.png\n\n").unwrap());
    assert!(e.contains("images.txt") && e.contains("image id 1 is listed twice"), "{e}");
    let e = broken("colmap-rotated", |m| std::fs::write(m.parent().unwrap().parent().unwrap().join("images/img04.png"), solid_png(FILE_H, FILE_W, [0, 0, 0])).unwrap());
    assert!(e.contains("img04.png") && e.contains("another aspect ratio"), "{e}");
    let e = broken("colmap-alltest", |m| std::fs::write(m.join("images.txt"), "1 1 0 0 0 0 0 0 1 img00.png\n\n").unwrap());
    assert!(e.contains("images.txt") && e.contains("no training image"), "{e}");

    // Binary files cut short or claiming more than they hold.
    let binary = |tag: &str, file: &str, edit: &dyn Fn(&mut Vec<u8>)| {
        let dir = TempDir::new(tag);
        write_images(dir.path());
        binary_model(&dir.path().join("sparse/0"));
        let p = dir.path().join("sparse/0").join(file);
        let mut bytes = std::fs::read(&p).unwrap();
        edit(&mut bytes);
        std::fs::write(&p, bytes).unwrap();
        load_err(dir.path())
    };
    let e = binary("colmap-cut", "images.bin", &|b| b.truncate(b.len() - 5));
    assert!(e.contains("images.bin") && e.contains("truncated"), "{e}");
    let e = binary("colmap-count", "points3D.bin", &|b| b[..8].copy_from_slice(&u64::MAX.to_le_bytes()));
    assert!(e.contains("points3D.bin") && e.contains("claims"), "{e}");
    let e = binary("colmap-tail", "cameras.bin", &|b| b.extend([0u8; 3]));
    assert!(e.contains("cameras.bin") && e.contains("3 bytes after"), "{e}");
    let e = binary("colmap-modelid", "cameras.bin", &|b| b[12..16].copy_from_slice(&42i32.to_le_bytes()));
    assert!(e.contains("cameras.bin") && e.contains("unknown camera model id 42"), "{e}");

    // The SfM pseudo ground truth is a 7-Scenes option.
    let dir = TempDir::new("colmap-pgt");
    write_images(dir.path());
    text_model(&dir.path().join("sparse/0"));
    let e = Dataset::load(dir.path(), &LoadOptions { poses: PoseChoice::Pgt, ..Default::default() }).unwrap_err().to_string();
    assert!(e.contains("--poses pgt"), "{e}");
}
