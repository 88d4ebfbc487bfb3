//! The `splat` binary end to end: render from a PLY and a camera file, info, and bad input.

use std::path::Path;
use std::process::Command;

use splat::camera::CameraRecord;
use splat::random_scene::{default_camera, random_scene, RandomSceneConfig};

fn splat_cmd() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_splat"));
    c.env("XDG_RUNTIME_DIR", std::env::temp_dir());
    c
}

fn tempdir(name: &str) -> std::path::PathBuf {
    let d = std::env::temp_dir().join(format!("splat-cli-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn write_scene(dir: &Path) -> (std::path::PathBuf, splat::gaussians::Gaussians) {
    let cam = default_camera(80, 60);
    let g = random_scene(&RandomSceneConfig { num_gaussians: 500, sh_degree: 1, seed: 11, ..Default::default() }, &cam);
    let ply = dir.join("scene.ply");
    splat::ply::write_ply(&ply, &g).unwrap();
    (ply, g)
}

#[test]
fn render_writes_png_and_exrs_that_match_the_reference() {
    let dir = tempdir("render");
    let (ply, g) = write_scene(&dir);
    let cam = default_camera(80, 60);
    let cams = vec![
        CameraRecord::from_camera(&cam, Some("seq-01/frame-000000.color.png".into())),
        CameraRecord::from_camera(&cam.resized(40, 30), None),
    ];
    let cam_file = dir.join("cams.json");
    std::fs::write(&cam_file, serde_json::to_string(&cams).unwrap()).unwrap();
    let out = dir.join("out");
    let status = splat_cmd()
        .args(["render", "--ply"])
        .arg(&ply)
        .arg("--camera")
        .arg(&cam_file)
        .arg("--out")
        .arg(&out)
        .status()
        .unwrap();
    assert!(status.success());
    // A list of cameras: one folder per camera, named from "name" (made path-safe) or index.
    let first = out.join("seq-01_frame-000000.color.png");
    let second = out.join("000001");
    let rgb = image::open(first.join("rgb.png")).unwrap().to_rgb8();
    assert_eq!(rgb.dimensions(), (80, 60));
    let (w, h, depth) = splat::output::read_exr_gray(&first.join("depth.exr")).unwrap();
    assert_eq!((w, h), (80, 60));
    let (_, _, alpha) = splat::output::read_exr_gray(&first.join("alpha.exr")).unwrap();
    // The files hold what the CPU reference computes (written and read by other code paths).
    let cpu = splat::reference::render(&g, &cam, [0.0; 3]);
    let max_depth = depth.iter().zip(&cpu.depth).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
    let max_alpha = alpha.iter().zip(&cpu.alpha).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
    assert!(max_depth < 1e-3 && max_alpha < 1e-3, "depth {max_depth} alpha {max_alpha}");
    let max_rgb = rgb
        .as_raw()
        .iter()
        .zip(&cpu.rgb)
        .map(|(&a, &b)| (a as f32 - (b.clamp(0.0, 1.0) * 255.0).round()).abs())
        .fold(0.0f32, f32::max);
    assert!(max_rgb <= 1.0, "rgb differs by {max_rgb} levels");
    assert_eq!(image::open(second.join("rgb.png")).unwrap().to_rgb8().dimensions(), (40, 30));
}

#[test]
fn info_prints_count_degree_and_bounds() {
    let dir = tempdir("info");
    let (ply, g) = write_scene(&dir);
    let out = splat_cmd().arg("info").arg(&ply).arg("--json").output().unwrap();
    assert!(out.status.success());
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["gaussians"], 500);
    assert_eq!(v["sh_degree"], 1);
    let (lo, _) = g.bounds().unwrap();
    assert!((v["bounds_min"][0].as_f64().unwrap() - lo[0] as f64).abs() < 1e-6);
}

#[test]
fn bad_input_names_the_file_and_writes_nothing() {
    let dir = tempdir("bad");
    let (ply, _) = write_scene(&dir);
    let cam_file = dir.join("cam.json");
    std::fs::write(&cam_file, serde_json::to_string(&CameraRecord::from_camera(&default_camera(8, 8), None)).unwrap()).unwrap();

    // A truncated PLY.
    let bytes = std::fs::read(&ply).unwrap();
    let truncated = dir.join("truncated.ply");
    std::fs::write(&truncated, &bytes[..bytes.len() - 100]).unwrap();
    // A camera with a NaN focal length (serde_json cannot write NaN, so edit the text).
    let nan_cam = dir.join("nan.json");
    let text = std::fs::read_to_string(&cam_file).unwrap().replace("\"fx\":7.2", "\"fx\":NaN");
    std::fs::write(&nan_cam, text).unwrap();

    for (ply_arg, cam_arg, needle) in [
        (truncated.as_path(), cam_file.as_path(), "truncated.ply"),
        (dir.join("missing.ply").as_path(), cam_file.as_path(), "missing.ply"),
        (ply.as_path(), nan_cam.as_path(), "nan.json"),
    ] {
        let out_dir = dir.join("never");
        let out = splat_cmd()
            .args(["render", "--ply"])
            .arg(ply_arg)
            .arg("--camera")
            .arg(cam_arg)
            .arg("--out")
            .arg(&out_dir)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{needle}: should fail");
        assert!(err.contains(needle), "{needle}: error does not name the file: {err}");
        assert!(!out_dir.exists(), "{needle}: output written despite the error");
    }
}

#[test]
fn the_rasterizer_setting_is_checked_and_both_pairs_write_the_same_render() {
    let dir = tempdir("rasterizer");
    let (ply, _) = write_scene(&dir);
    let cam_file = dir.join("cam.json");
    std::fs::write(&cam_file, serde_json::to_string(&CameraRecord::from_camera(&default_camera(80, 60), None)).unwrap()).unwrap();
    let render = |value: &str, out: &Path| {
        splat_cmd()
            .env("SPLAT_RASTERIZER", value)
            .args(["render", "--ply"])
            .arg(&ply)
            .arg("--camera")
            .arg(&cam_file)
            .arg("--out")
            .arg(out)
            .output()
            .unwrap()
    };

    let bogus = dir.join("bogus");
    let out = render("bogus", &bogus);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("SPLAT_RASTERIZER=bogus"), "{err}");
    assert!(!bogus.exists(), "output written despite the error");

    let (workgroup, subgroup) = (dir.join("workgroup"), dir.join("subgroup"));
    assert!(render("workgroup", &workgroup).status.success());
    let out = render("subgroup", &subgroup);
    if !out.status.success() {
        // Only an adapter without subgroups of 8+ lanes may refuse, and it must say why.
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains("needs subgroups of at least"), "{err}");
        return;
    }
    let (_, _, a) = splat::output::read_exr_gray(&workgroup.join("depth.exr")).unwrap();
    let (_, _, b) = splat::output::read_exr_gray(&subgroup.join("depth.exr")).unwrap();
    let max = a.iter().zip(&b).map(|(x, y)| (x - y).abs()).fold(0.0f32, f32::max);
    assert!(max < 1e-4, "depth differs between the rasterizers by {max}");
    let rgb = |d: &Path| image::open(d.join("rgb.png")).unwrap().to_rgb8().into_raw();
    let levels = rgb(&workgroup).iter().zip(rgb(&subgroup)).map(|(&x, y)| (x as i32 - y as i32).abs()).max().unwrap();
    assert!(levels <= 1, "rgb differs by {levels} levels");
}
