//! Writers of the on-disk layouts the loaders read: 7-Scenes frames and split files, the 7-Scenes
//! SfM pseudo-GT files, the Cambridge Landmarks layout and a COLMAP text model. `synth make-scene` uses them for the
//! procedural scene; the tests use them to build fixtures with closed-form poses. Every file is
//! written atomically (temporary name, then rename).

use std::path::Path;

use anyhow::{Context, Result};
use glam::{DMat3, DMat4};
use image::{ImageBuffer, Luma, RgbImage};

use crate::dataset::{cambridge, colmap, pose, seven_scenes, Intrinsics, ScenePoint, Split};

/// A uint16 depth image (millimetres).
pub type DepthImage = ImageBuffer<Luma<u16>, Vec<u16>>;

/// Writes `bytes` to `path` atomically.
pub fn write_bytes(path: &Path, bytes: &[u8]) -> Result<()> {
    splat::output::write_atomic(path, |tmp| Ok(std::fs::write(tmp, bytes)?))
}

/// PNG bytes of an 8-bit RGB image.
pub fn encode_png_rgb(img: &RgbImage) -> Result<Vec<u8>> {
    let mut out = Vec::new();
    img.write_to(&mut std::io::Cursor::new(&mut out), image::ImageFormat::Png)?;
    Ok(out)
}

/// PNG bytes of a 16-bit grayscale image.
pub fn encode_png_depth(img: &DepthImage) -> Result<Vec<u8>> {
    let mut out = Vec::new();
    img.write_to(&mut std::io::Cursor::new(&mut out), image::ImageFormat::Png)?;
    Ok(out)
}

/// Camera-z depth in metres to the 7-Scenes uint16 millimetre code: 0 (invalid) for no depth,
/// non-finite values and depths the code cannot hold (65535 is the other invalid code).
pub fn depth_to_mm(metres: f32) -> u16 {
    let mm = (metres as f64 / seven_scenes::DEPTH_UNIT_M).round();
    if metres.is_finite() && mm >= 1.0 && mm < seven_scenes::DEPTH_INVALID_MAX as f64 {
        mm as u16
    } else {
        seven_scenes::DEPTH_INVALID_ZERO
    }
}

/// A depth map in metres `[h][w]` as a uint16 millimetre image.
pub fn depth_image(width: u32, height: u32, metres: &[f32]) -> DepthImage {
    let codes: Vec<u16> = metres.iter().map(|&d| depth_to_mm(d)).collect();
    DepthImage::from_raw(width, height, codes).expect("depth has w*h values")
}

/// One 7-Scenes frame: `seq-XX/frame-XXXXXX.{color.png,depth.png,pose.txt}`.
pub struct SevenScenesFrame<'a> {
    /// 1-based sequence number.
    pub sequence: u32,
    pub index: u32,
    pub c2w: DMat4,
    /// PNG bytes of the colour image.
    pub color_png: &'a [u8],
    /// PNG bytes of the uint16 depth image, if any.
    pub depth_png: Option<&'a [u8]>,
}

impl SevenScenesFrame<'_> {
    /// The frame's name as the loader reports it (`seq-01/frame-000000.color.png`).
    pub fn name(sequence: u32, index: u32) -> String {
        format!("{}/{}.color.png", seven_scenes::sequence_dir_name(sequence), seven_scenes::frame_stem(index))
    }

    /// Writes the frame's files under `root` (the sequence folder is created). Returns bytes written.
    pub fn write(&self, root: &Path) -> Result<u64> {
        let dir = root.join(seven_scenes::sequence_dir_name(self.sequence));
        std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
        let stem = seven_scenes::frame_stem(self.index);
        let pose = pose::format_matrix4(&self.c2w);
        write_bytes(&dir.join(format!("{stem}.color.png")), self.color_png)?;
        write_bytes(&dir.join(format!("{stem}.pose.txt")), pose.as_bytes())?;
        let mut bytes = (self.color_png.len() + pose.len()) as u64;
        if let Some(depth) = self.depth_png {
            write_bytes(&dir.join(format!("{stem}.depth.png")), depth)?;
            bytes += depth.len() as u64;
        }
        Ok(bytes)
    }
}

/// Writes `TrainSplit.txt` and `TestSplit.txt` (`sequenceN` lines).
pub fn write_split_files(root: &Path, train: &[u32], test: &[u32]) -> Result<()> {
    for (split, seqs) in [(Split::Train, train), (Split::Test, test)] {
        let text: String = seqs.iter().map(|n| format!("sequence{n}\n")).collect();
        write_bytes(&root.join(seven_scenes::split_file(split)), text.as_bytes())?;
    }
    Ok(())
}

/// One line of a 7-Scenes pseudo-GT file.
pub struct PgtLine {
    pub name: String,
    pub c2w: DMat4,
    /// Focal length at the native size.
    pub focal: f64,
}

/// Writes `{scene}_{split}.txt`: `name qw qx qy qz tx ty tz f`, COLMAP world-to-camera.
pub fn write_pgt(root: &Path, scene: &str, split: Split, lines: &[PgtLine]) -> Result<()> {
    let mut text = String::new();
    for l in lines {
        let r_c2w = DMat3::from_mat4(l.c2w);
        let r_w2c = r_c2w.transpose();
        let t_w2c = -(r_w2c * l.c2w.w_axis.truncate());
        let q = pose::mat3_to_quat_wxyz(r_w2c);
        text.push_str(&format!(
            "{} {:e} {:e} {:e} {:e} {:e} {:e} {:e} {:e}\n",
            l.name, q[0], q[1], q[2], q[3], t_w2c.x, t_w2c.y, t_w2c.z, l.focal
        ));
    }
    write_bytes(&root.join(seven_scenes::pgt_file_name(scene, split)), text.as_bytes())
}

/// One frame of a Cambridge-layout scene.
pub struct CambridgeFrame<'a> {
    /// `seqN/frameNNNNN.png`.
    pub name: String,
    pub split: Split,
    pub c2w: DMat4,
    /// Focal length in pixels of the image as written.
    pub focal: f64,
    /// PNG bytes of the image.
    pub png: &'a [u8],
}

impl CambridgeFrame<'_> {
    /// `seqN/frameNNNNN.png` (1-based frame numbers, as the dataset).
    pub fn name(sequence: u32, index: u32) -> String {
        format!("seq{sequence}/frame{index:05}.png")
    }
}

/// The Cambridge pose-list header (3 lines, as the dataset's files).
pub const CAMBRIDGE_HEADER: &str = "Visual Landmark Dataset V1\nImageFile, Camera Position [X Y Z W P Q R]\n\n";

/// Writes a Cambridge Landmarks layout: the images, `dataset_{train,test}.txt` (camera centre and
/// w-first world-to-camera quaternion) and `reconstruction.nvm` (every frame, named `.jpg` as
/// the dataset's NVM does, with its focal length; then `points`, each observed once by the
/// first frame). Returns bytes written.
pub fn write_cambridge(root: &Path, frames: &[CambridgeFrame], points: &[ScenePoint]) -> Result<u64> {
    let mut bytes = 0u64;
    let mut lists = [String::from(CAMBRIDGE_HEADER), String::from(CAMBRIDGE_HEADER)];
    let mut nvm = format!("{}\n\n{}\n", cambridge::NVM_HEADER, frames.len());
    for f in frames {
        let path = root.join(&f.name);
        if let Some(dir) = path.parent() {
            std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        }
        write_bytes(&path, f.png)?;
        bytes += f.png.len() as u64;
        let r_w2c = DMat3::from_mat4(f.c2w).transpose();
        let q = pose::mat3_to_quat_wxyz(r_w2c);
        let c = f.c2w.w_axis.truncate();
        let k = match f.split {
            Split::Train => 0,
            Split::Test => 1,
        };
        lists[k].push_str(&format!(
            "{} {:e} {:e} {:e} {:e} {:e} {:e} {:e}\n",
            f.name, c.x, c.y, c.z, q[0], q[1], q[2], q[3]
        ));
        let jpg = format!("{}.jpg", cambridge::stem_key(&f.name));
        nvm.push_str(&format!(
            "{jpg} {:e} {:e} {:e} {:e} {:e} {:e} {:e} {:e} 0 0\n",
            f.focal, q[0], q[1], q[2], q[3], c.x, c.y, c.z
        ));
    }
    nvm.push_str(&format!("\n{}\n", points.len()));
    for p in points {
        let [r, g, b] = p.color;
        nvm.push_str(&format!("{:e} {:e} {:e} {r} {g} {b} 1 0 0 0 0\n", p.position.x, p.position.y, p.position.z));
    }
    for (split, text) in [Split::Train, Split::Test].into_iter().zip(&lists) {
        write_bytes(&root.join(cambridge::split_file(split)), text.as_bytes())?;
        bytes += text.len() as u64;
    }
    write_bytes(&root.join(cambridge::NVM_FILE), nvm.as_bytes())?;
    Ok(bytes + nvm.len() as u64)
}

/// One frame of a COLMAP-layout scene.
pub struct ColmapFrame<'a> {
    /// Path under `images/` (`seqN/frameNNNNN.png`).
    pub name: String,
    pub split: Split,
    /// Pose and pinhole intrinsics of the image as written.
    pub camera: splat::camera::Camera,
    /// PNG bytes of the image.
    pub png: &'a [u8],
}

/// Writes a COLMAP layout: the images under `images/`, a text model in `sparse/0` (one PINHOLE
/// camera per distinct intrinsics; each image's world-to-camera quaternion and translation with
/// an empty 2D-point line; `points` with empty tracks) and `test_images.txt` naming the test
/// frames. Returns bytes written.
pub fn write_colmap(root: &Path, frames: &[ColmapFrame], points: &[ScenePoint]) -> Result<u64> {
    let mut bytes = 0u64;
    let mut intrinsics: Vec<Intrinsics> = Vec::new();
    let mut images = format!(
        "# Image list with two lines of data per image:\n#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME\n\
         #   POINTS2D[] as (X, Y, POINT3D_ID)\n# Number of images: {}, mean observations per image: 0\n",
        frames.len()
    );
    let mut test_list = String::new();
    for (i, f) in frames.iter().enumerate() {
        let path = root.join(colmap::IMAGES_DIR).join(&f.name);
        if let Some(dir) = path.parent() {
            std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        }
        write_bytes(&path, f.png)?;
        bytes += f.png.len() as u64;
        let k = Intrinsics::of(&f.camera);
        let camera_id = match intrinsics.iter().position(|x| *x == k) {
            Some(j) => j + 1,
            None => {
                intrinsics.push(k);
                intrinsics.len()
            }
        };
        let w2c = f.camera.w2c();
        let t = w2c.w_axis.truncate();
        let q = pose::mat3_to_quat_wxyz(DMat3::from_mat4(w2c));
        images.push_str(&format!(
            "{} {:e} {:e} {:e} {:e} {:e} {:e} {:e} {camera_id} {}\n\n",
            i + 1,
            q[0],
            q[1],
            q[2],
            q[3],
            t.x,
            t.y,
            t.z,
            f.name
        ));
        if f.split == Split::Test {
            test_list.push_str(&format!("{}\n", f.name));
        }
    }
    let mut cameras = format!(
        "# Camera list with one line of data per camera:\n#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]\n\
         # Number of cameras: {}\n",
        intrinsics.len()
    );
    for (j, k) in intrinsics.iter().enumerate() {
        cameras.push_str(&format!("{} PINHOLE {} {} {:e} {:e} {:e} {:e}\n", j + 1, k.width, k.height, k.fx, k.fy, k.cx, k.cy));
    }
    let mut points3d = format!(
        "# 3D point list with one line of data per point:\n#   POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[] as \
         (IMAGE_ID, POINT2D_IDX)\n# Number of points: {}, mean track length: 0\n",
        points.len()
    );
    for (i, p) in points.iter().enumerate() {
        let [r, g, b] = p.color;
        points3d.push_str(&format!("{} {:e} {:e} {:e} {r} {g} {b} 0\n", i + 1, p.position.x, p.position.y, p.position.z));
    }
    let model = root.join(colmap::MODEL_DIRS[0]);
    std::fs::create_dir_all(&model).with_context(|| format!("creating {}", model.display()))?;
    for (path, text) in [
        (model.join("cameras.txt"), &cameras),
        (model.join("images.txt"), &images),
        (model.join("points3D.txt"), &points3d),
        (root.join(colmap::TEST_LIST_FILE), &test_list),
    ] {
        write_bytes(&path, text.as_bytes())?;
        bytes += text.len() as u64;
    }
    Ok(bytes)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn depth_codes_round() {
        assert_eq!(depth_to_mm(1.2344), 1234);
        assert_eq!(depth_to_mm(0.0), 0);
        assert_eq!(depth_to_mm(f32::NAN), 0);
        assert_eq!(depth_to_mm(70.0), 0);
        assert_eq!(depth_to_mm(65.534), 65534);
    }
}
