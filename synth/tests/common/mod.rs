//! Shared test helpers: temporary folders and small fixtures in the real on-disk layouts.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};

use glam::{DMat3, DMat4, DVec3};
use synth::dataset::procedural::writer::{self, DepthImage, SevenScenesFrame};

/// A folder under the system temp dir, removed on drop.
pub struct TempDir(pub PathBuf);

impl TempDir {
    pub fn new(tag: &str) -> TempDir {
        static COUNTER: AtomicUsize = AtomicUsize::new(0);
        let n = COUNTER.fetch_add(1, Ordering::SeqCst);
        let p = std::env::temp_dir().join(format!("synth-test-{tag}-{}-{n}", std::process::id()));
        let _ = std::fs::remove_dir_all(&p);
        std::fs::create_dir_all(&p).unwrap();
        TempDir(p)
    }

    pub fn path(&self) -> &Path {
        &self.0
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// A closed-form pose: rotation `angle` about world z, then camera centre `(i, 2i, 3)` scaled.
pub fn closed_form_pose(i: u32) -> DMat4 {
    let a = 0.1 * i as f64;
    let r = DMat3::from_cols(DVec3::new(a.cos(), a.sin(), 0.0), DVec3::new(-a.sin(), a.cos(), 0.0), DVec3::Z);
    synth::dataset::pose::rigid(r, DVec3::new(0.1 * i as f64, 0.2 * i as f64, 3.0))
}

pub fn solid_png(w: u32, h: u32, rgb: [u8; 3]) -> Vec<u8> {
    writer::encode_png_rgb(&image::RgbImage::from_pixel(w, h, image::Rgb(rgb))).unwrap()
}

/// Depth image whose pixel (u, v) holds `1000 + 10 u + v` mm, except (0, 0) = 0 and
/// (1, 0) = 65535, the two invalid codes.
pub fn depth_png(w: u32, h: u32) -> Vec<u8> {
    let mut d = DepthImage::from_fn(w, h, |u, v| image::Luma([(1000 + 10 * u + v) as u16]));
    d.put_pixel(0, 0, image::Luma([0]));
    d.put_pixel(1, 0, image::Luma([65535]));
    writer::encode_png_depth(&d).unwrap()
}

/// A real-7-Scenes-style fixture (no scene.json): sequences 1 and 2 train, 3 test, `frames`
/// frames each, colour `w x h`, depth `dw x dh`, poses [`closed_form_pose`] of `seq * 100 + i`.
pub fn seven_scenes_fixture(root: &Path, frames: u32, (w, h): (u32, u32), (dw, dh): (u32, u32)) {
    let color = solid_png(w, h, [120, 80, 40]);
    let depth = depth_png(dw, dh);
    for seq in 1..=3 {
        for i in 0..frames {
            SevenScenesFrame {
                sequence: seq,
                index: i,
                c2w: closed_form_pose(seq * 100 + i),
                color_png: &color,
                depth_png: Some(&depth),
            }
            .write(root)
            .unwrap();
        }
    }
    writer::write_split_files(root, &[1, 2], &[3]).unwrap();
}

pub fn assert_mat_eq(a: &DMat4, b: &DMat4, tol: f64) {
    let d = (*a - *b).abs().to_cols_array().iter().fold(0.0f64, |m, v| m.max(*v));
    assert!(d < tol, "matrices differ by {d}:\n{a:?}\n{b:?}");
}

/// A tiny procedural scene (64x48, 2 x 4 training frames, 4 test frames, focal 40) and a splat
/// model of it made of surfels: one flat, nearly opaque Gaussian per depth pixel of every
/// training frame, oriented by the normal of its neighbours' back-projections and as wide as
/// their spacing. It stands in for a fitted model (which takes minutes to fit): isotropic
/// `synth init` blobs would stick out of surfaces seen at grazing angles. Returns (scene dir,
/// PLY path).
pub fn render_fixture(root: &Path) -> (PathBuf, PathBuf) {
    render_fixture_sized(root, 64, 48)
}

/// [`render_fixture`] at `width x height` (focal scaled with the width).
pub fn render_fixture_sized(root: &Path, width: u32, height: u32) -> (PathBuf, PathBuf) {
    use synth::dataset::procedural::{make_scene, MakeSceneConfig};
    let scene = root.join("scene");
    let cfg = MakeSceneConfig {
        seed: 5,
        width,
        height,
        focal: Some(40.0 * width as f64 / 64.0),
        train_sequences: 2,
        test_sequences: 1,
        frames_per_sequence: 4,
        samples: 1,
        ..Default::default()
    };
    make_scene(&scene, &cfg).unwrap();
    let ds = synth::dataset::Dataset::load(&scene, &Default::default()).unwrap();
    let mut g = splat::gaussians::Gaussians::default();
    for frame in ds.frames(synth::dataset::Split::Train) {
        surfels(&mut g, &frame.load_depth().unwrap().unwrap(), &frame.load_rgb().unwrap());
    }
    let ply = root.join("scene.ply");
    splat::ply::write_ply(&ply, &g).unwrap();
    (scene, ply)
}

/// Surfel standard deviation per pixel step. Expected depth is the weighted mean of Gaussian
/// *centres*, so a wide surfel seen at a grazing angle pulls the depth of the pixels it reaches
/// towards its centre; narrow ones (the 8 frames' surfels still overlap) keep that small.
const SURFEL_WIDTH: f64 = 0.2;

/// Surfels of one registered depth map (see [`render_fixture`]); skips depth edges.
fn surfels(g: &mut splat::gaussians::Gaussians, depth: &synth::dataset::DepthMap, rgb: &image::RgbImage) {
    let c = &depth.camera;
    let point = |u: u32, v: u32| -> Option<DVec3> {
        let z = depth.at(u, v)? as f64;
        Some(c.c2w.transform_point3(DVec3::new((u as f64 + 0.5 - c.cx) / c.fx * z, (v as f64 + 0.5 - c.cy) / c.fy * z, z)))
    };
    for v in 0..depth.height - 1 {
        for u in 0..depth.width - 1 {
            let (Some(p), Some(pu), Some(pv)) = (point(u, v), point(u + 1, v), point(u, v + 1)) else { continue };
            let (du, dv) = (pu - p, pv - p);
            let spacing = du.length().max(dv.length());
            let range = (p - c.centre()).length();
            if spacing > 0.1 * range {
                continue; // a depth edge, not a surface
            }
            // In-plane axes along the pixel steps, each as wide as its step: at grazing angles
            // the surfel stays one pixel long instead of reaching over its neighbours.
            let n = du.cross(dv).normalize();
            let x = du.normalize();
            let y = n.cross(x);
            let q = glam::DQuat::from_mat3(&DMat3::from_cols(x, y, n));
            let (sx, sy) = ((SURFEL_WIDTH * du.length()) as f32, (SURFEL_WIDTH * dv.dot(y).abs().max(1e-4)) as f32);
            g.means.push(p.as_vec3().to_array());
            g.log_scales.push([sx.ln(), sy.ln(), (0.05 * sx.min(sy)).ln()]);
            g.quats.push([q.w as f32, q.x as f32, q.y as f32, q.z as f32]);
            g.opacity_logits.push(splat::gaussians::logit(0.95));
            let px = rgb.get_pixel(u, v).0;
            g.sh_dc.push(px.map(|x| splat::gaussians::rgb_to_sh_dc(x as f32 / 255.0)));
        }
    }
}
