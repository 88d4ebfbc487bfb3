//! A COLMAP sparse model: the layout a user's own scene comes in (gsplat, nerfstudio and hloc
//! read the same files).
//!
//! ```text
//! images/NAME                       the images, named as images.{bin,txt} spells them
//! sparse/0/cameras.{bin,txt}        `CAMERA_ID MODEL WIDTH HEIGHT PARAMS[]`
//! sparse/0/images.{bin,txt}         `IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME`, then a line of
//!                                   2D points: a w-first quaternion and translation of the
//!                                   world-to-camera transform, x_cam = R(q) x_world + t
//! sparse/0/points3D.{bin,txt}       `POINT3D_ID X Y Z R G B ERROR TRACK[]`: the loader reads a
//!                                   model without it, but `synth init` needs it (no depth here)
//! test_images.txt                   optional: the test split, one image NAME per line
//! ```
//!
//! The model may also sit in `sparse/` itself, as `colmap image_undistorter` writes it. Binary
//! files are read when both kinds are there (COLMAP writes binary by default).
//!
//! Cameras must be pinhole: `SIMPLE_PINHOLE`, `PINHOLE`, or a radial/OpenCV model whose
//! distortion parameters are all zero. Anything else is refused with the command that
//! undistorts the images (the rasterizer and the ray/point maps are pinhole).
//!
//! Split: the names in `test_images.txt` are the test set and every other registered image
//! trains. Without that file every [`DEFAULT_TEST_EVERY`]-th image in name order is a test image
//! (0, 8, 16, ...), as gsplat's COLMAP parser holds out its validation views. Intrinsics are
//! those of the model, scaled to the size of the files on disk (downsampled copies load as they
//! are).
//!
//! Poses are in whatever units the model was made in: a model from COLMAP alone has an
//! arbitrary scale, so errors in cm, RAP's perturbation ranges (7-Scenes' by default) and
//! refine's thresholds mean metres only once the model is scaled to metres (`colmap
//! model_aligner`, or a known distance).

use std::collections::{HashMap, HashSet};
use std::path::{Path, PathBuf};

use glam::DVec3;

use super::error::read_text;
use super::{
    pose, Bounds, Dataset, DatasetError, Frame, Intrinsics, Layout, LoadOptions, PoseChoice, PoseSource, ScenePoint,
    Split,
};

/// Folder of the images, relative to the scene folder (COLMAP's `--image_path` convention).
pub const IMAGES_DIR: &str = "images";
/// Where the sparse model is looked for, in order: the mapper's first model, then the
/// undistorter's output.
pub const MODEL_DIRS: [&str; 2] = ["sparse/0", "sparse"];
/// Optional list of the test images (one name per line, as images.txt spells it).
pub const TEST_LIST_FILE: &str = "test_images.txt";
/// Without a test list, every 8th image in name order is a test image (gsplat
/// `examples/datasets/colmap.py` `Parser(test_every=8)`).
pub const DEFAULT_TEST_EVERY: usize = 8;
/// Every registered training image is kept.
pub const DEFAULT_TRAIN_STRIDE: usize = 1;
/// Share of the points ignored at each end of each axis for [`Dataset::scene_bounds`] (as for
/// Cambridge's SfM points).
pub const BOUNDS_QUANTILE: f64 = super::cambridge::BOUNDS_QUANTILE;

/// The three files of a model, in one of COLMAP's two formats.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ModelFormat {
    Binary,
    Text,
}

impl ModelFormat {
    fn extension(self) -> &'static str {
        match self {
            ModelFormat::Binary => "bin",
            ModelFormat::Text => "txt",
        }
    }
}

/// Where a scene's model is and in which format: the first of [`MODEL_DIRS`] that holds an
/// `images.bin` or `images.txt`.
pub fn find_model(root: &Path) -> Option<(PathBuf, ModelFormat)> {
    MODEL_DIRS.iter().map(|d| root.join(d)).find_map(|dir| {
        [ModelFormat::Binary, ModelFormat::Text]
            .into_iter()
            .find(|&f| model_file(&dir, "images", f).is_file())
            .map(|f| (dir, f))
    })
}

/// COLMAP's camera models (`colmap/sensor/models.h`): id, name and parameter count.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CameraModel {
    SimplePinhole,
    Pinhole,
    SimpleRadial,
    Radial,
    OpenCv,
    OpenCvFisheye,
    FullOpenCv,
    Fov,
    SimpleRadialFisheye,
    RadialFisheye,
    ThinPrismFisheye,
    RadTanThinPrismFisheye,
}

impl CameraModel {
    pub const ALL: [CameraModel; 12] = [
        CameraModel::SimplePinhole,
        CameraModel::Pinhole,
        CameraModel::SimpleRadial,
        CameraModel::Radial,
        CameraModel::OpenCv,
        CameraModel::OpenCvFisheye,
        CameraModel::FullOpenCv,
        CameraModel::Fov,
        CameraModel::SimpleRadialFisheye,
        CameraModel::RadialFisheye,
        CameraModel::ThinPrismFisheye,
        CameraModel::RadTanThinPrismFisheye,
    ];

    /// The model id of `cameras.bin` (its index in [`CameraModel::ALL`]).
    pub fn id(self) -> i32 {
        CameraModel::ALL.iter().position(|&m| m == self).expect("every model is listed") as i32
    }

    pub fn from_id(id: i32) -> Option<CameraModel> {
        usize::try_from(id).ok().and_then(|i| CameraModel::ALL.get(i).copied())
    }

    pub fn name(self) -> &'static str {
        match self {
            CameraModel::SimplePinhole => "SIMPLE_PINHOLE",
            CameraModel::Pinhole => "PINHOLE",
            CameraModel::SimpleRadial => "SIMPLE_RADIAL",
            CameraModel::Radial => "RADIAL",
            CameraModel::OpenCv => "OPENCV",
            CameraModel::OpenCvFisheye => "OPENCV_FISHEYE",
            CameraModel::FullOpenCv => "FULL_OPENCV",
            CameraModel::Fov => "FOV",
            CameraModel::SimpleRadialFisheye => "SIMPLE_RADIAL_FISHEYE",
            CameraModel::RadialFisheye => "RADIAL_FISHEYE",
            CameraModel::ThinPrismFisheye => "THIN_PRISM_FISHEYE",
            CameraModel::RadTanThinPrismFisheye => "RAD_TAN_THIN_PRISM_FISHEYE",
        }
    }

    pub fn from_name(name: &str) -> Option<CameraModel> {
        CameraModel::ALL.into_iter().find(|m| m.name() == name)
    }

    pub fn param_count(self) -> usize {
        match self {
            CameraModel::SimplePinhole => 3,
            CameraModel::Pinhole | CameraModel::SimpleRadial | CameraModel::SimpleRadialFisheye => 4,
            CameraModel::Radial | CameraModel::Fov | CameraModel::RadialFisheye => 5,
            CameraModel::OpenCv | CameraModel::OpenCvFisheye => 8,
            CameraModel::FullOpenCv | CameraModel::ThinPrismFisheye => 12,
            CameraModel::RadTanThinPrismFisheye => 16,
        }
    }

    /// `(fx, fy, cx, cy)` from the parameters, or why the camera is not a pinhole. Radial and
    /// OpenCV models pass when every distortion parameter is zero (what the undistorter leaves).
    pub fn pinhole(self, p: &[f64]) -> Result<(f64, f64, f64, f64), String> {
        check_params(p, self)?;
        let undistorted = |k: &[f64]| k.iter().all(|&v| v == 0.0);
        let (focal, distortion) = match self {
            CameraModel::SimplePinhole => ((p[0], p[0], p[1], p[2]), &p[3..]),
            CameraModel::Pinhole => ((p[0], p[1], p[2], p[3]), &p[4..]),
            CameraModel::SimpleRadial | CameraModel::Radial => ((p[0], p[0], p[1], p[2]), &p[3..]),
            CameraModel::OpenCv | CameraModel::FullOpenCv => ((p[0], p[1], p[2], p[3]), &p[4..]),
            fisheye => {
                return Err(format!(
                    "the {} camera model is not a pinhole; undistort the images first (`colmap image_undistorter \
                     --image_path images --input_path sparse/0 --output_path undistorted`) and use that folder",
                    fisheye.name()
                ))
            }
        };
        if !undistorted(distortion) {
            return Err(format!(
                "the {} camera has distortion {distortion:?}; the renders and ray maps are pinhole, so undistort the \
                 images first (`colmap image_undistorter --image_path images --input_path sparse/0 --output_path \
                 undistorted`) and use that folder",
                self.name()
            ));
        }
        Ok(focal)
    }
}

/// One camera of a model.
#[derive(Clone, Debug, PartialEq)]
pub struct ColmapCamera {
    pub id: u32,
    pub model: CameraModel,
    pub width: u64,
    pub height: u64,
    pub params: Vec<f64>,
}

/// One registered image of a model.
#[derive(Clone, Debug, PartialEq)]
pub struct ColmapImage {
    pub id: u32,
    /// World-to-camera rotation, w first.
    pub q_wxyz: [f64; 4],
    /// World-to-camera translation.
    pub t: [f64; 3],
    pub camera_id: u32,
    /// Path relative to [`IMAGES_DIR`].
    pub name: String,
}

/// A sparse model: cameras by id, images in file order, points.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ColmapModel {
    pub cameras: HashMap<u32, ColmapCamera>,
    pub images: Vec<ColmapImage>,
    pub points: Vec<ScenePoint>,
}

/// Reads the model in `dir` (`cameras`, `images` and, when there, `points3D`).
pub fn read_model(dir: &Path, format: ModelFormat) -> Result<ColmapModel, DatasetError> {
    let file = |stem: &str| model_file(dir, stem, format);
    let points_path = file("points3D");
    let (cameras, images, points) = match format {
        ModelFormat::Binary => (
            binary::read_cameras(&file("cameras"))?,
            binary::read_images(&file("images"))?,
            if points_path.is_file() { binary::read_points(&points_path)? } else { Vec::new() },
        ),
        ModelFormat::Text => (
            text::read_cameras(&file("cameras"))?,
            text::read_images(&file("images"))?,
            if points_path.is_file() { text::read_points(&points_path)? } else { Vec::new() },
        ),
    };
    Ok(ColmapModel { cameras, images, points })
}

/// Loads a COLMAP-layout scene.
pub fn load(root: &Path, options: &LoadOptions) -> Result<Dataset, DatasetError> {
    if options.poses == PoseChoice::Pgt {
        return Err(DatasetError::Options(
            "--poses pgt applies to 7-Scenes-layout scenes; a COLMAP scene's poses are its model's".into(),
        ));
    }
    let (train_stride, test_stride) = options.strides(Layout::Colmap)?;
    let (dir, format) = find_model(root).ok_or_else(|| {
        DatasetError::file(root, format!("holds no COLMAP model (images.bin or images.txt in {})", MODEL_DIRS.join(" or ")))
    })?;
    let model = read_model(&dir, format)?;
    let files = ModelFiles { images: model_file(&dir, "images", format), cameras: model_file(&dir, "cameras", format) };
    check_unique_images(&model, &files.images)?;
    let test_names = test_split(root, &model, &files.images)?;
    let mut sorted: Vec<&ColmapImage> = model.images.iter().collect();
    sorted.sort_by(|a, b| a.name.cmp(&b.name));
    let (test, train): (Vec<&ColmapImage>, Vec<&ColmapImage>) =
        sorted.into_iter().partition(|i| test_names.contains(i.name.as_str()));
    let to_frames = |list: Vec<&ColmapImage>, split: Split, stride: usize| -> Result<Vec<Frame>, DatasetError> {
        list.into_iter().step_by(stride).map(|image| frame(root, split, image, &model, &files)).collect()
    };
    let train = to_frames(train, Split::Train, train_stride)?;
    let test = to_frames(test, Split::Test, test_stride)?;
    if train.is_empty() {
        return Err(DatasetError::file(&files.images, "registers no training image"));
    }
    let positions: Vec<DVec3> = model.points.iter().map(|p| p.position).collect();
    Ok(Dataset {
        name: super::seven_scenes::scene_name(root),
        root: root.to_path_buf(),
        layout: Layout::Colmap,
        pose_source: PoseSource::Colmap,
        train,
        test,
        train_stride,
        test_stride,
        scene_bounds: Bounds::robust(&positions, BOUNDS_QUANTILE),
        points: model.points,
        procedural: None,
        skipped: Vec::new(),
    })
}

/// Refuses a model that lists an image id or name twice (a duplicate frame would shift the
/// every-8th split and be scored twice).
fn check_unique_images(model: &ColmapModel, images_path: &Path) -> Result<(), DatasetError> {
    let mut ids = HashSet::new();
    let mut names = HashSet::new();
    for image in &model.images {
        if !ids.insert(image.id) {
            return Err(DatasetError::file(images_path, format!("image id {} is listed twice", image.id)));
        }
        if !names.insert(image.name.as_str()) {
            return Err(DatasetError::file(images_path, format!("image `{}` is listed twice", image.name)));
        }
    }
    Ok(())
}

/// The names of the test images: [`TEST_LIST_FILE`]'s (each checked to be in the model), or
/// every [`DEFAULT_TEST_EVERY`]-th name in sorted order.
fn test_split(root: &Path, model: &ColmapModel, images_path: &Path) -> Result<HashSet<String>, DatasetError> {
    let list = root.join(TEST_LIST_FILE);
    if !list.is_file() {
        let mut names: Vec<&str> = model.images.iter().map(|i| i.name.as_str()).collect();
        names.sort_unstable();
        return Ok(names.into_iter().step_by(DEFAULT_TEST_EVERY).map(str::to_string).collect());
    }
    let registered: HashSet<&str> = model.images.iter().map(|i| i.name.as_str()).collect();
    let mut out = HashSet::new();
    for (i, line) in read_text(&list)?.lines().enumerate() {
        let name = line.trim();
        if name.is_empty() || name.starts_with('#') {
            continue;
        }
        if !registered.contains(name) {
            return Err(DatasetError::line(
                &list,
                i + 1,
                format!("`{name}` is not an image of the model {}", images_path.display()),
            ));
        }
        out.insert(name.to_string());
    }
    Ok(out)
}

/// The model's files that errors name.
struct ModelFiles {
    images: PathBuf,
    cameras: PathBuf,
}

/// `dir/stem.{bin,txt}`.
fn model_file(dir: &Path, stem: &str, format: ModelFormat) -> PathBuf {
    dir.join(format!("{stem}.{}", format.extension()))
}

/// The frame of one registered image: its camera-to-world pose and its camera's pinhole
/// intrinsics scaled to the image file's size.
fn frame(root: &Path, split: Split, image: &ColmapImage, model: &ColmapModel, files: &ModelFiles) -> Result<Frame, DatasetError> {
    let bad = |problem: String| DatasetError::file(&files.images, format!("image {} `{}`: {problem}", image.id, image.name));
    if super::leaves_folder(&image.name) {
        return Err(bad("the name leaves the images folder".into()));
    }
    if image.t.iter().any(|v| !v.is_finite()) {
        return Err(bad(format!("translation {:?} holds a non-finite value", image.t)));
    }
    let r_w2c = pose::quat_wxyz_to_mat3(image.q_wxyz).map_err(bad)?;
    let c2w = pose::c2w_from_w2c(r_w2c, DVec3::from_array(image.t));
    let camera = model
        .cameras
        .get(&image.camera_id)
        .ok_or_else(|| bad(format!("camera {} is not in the model's cameras file", image.camera_id)))?;
    let intrinsics = pinhole_intrinsics(camera).map_err(|e| {
        DatasetError::file(&files.cameras, format!("camera {} (of image `{}`): {e}", camera.id, image.name))
    })?;
    let path = root.join(IMAGES_DIR).join(&image.name);
    let image_size = super::image_size(&path)?;
    let intrinsics = scaled_to_file(intrinsics, image_size).map_err(|e| DatasetError::image(&path, e))?;
    let camera = intrinsics.camera(c2w);
    camera.validate().map_err(bad)?;
    let sequence = match image.name.rsplit_once('/') {
        Some((folder, _)) => folder.to_string(),
        None => IMAGES_DIR.to_string(),
    };
    Ok(Frame { name: image.name.clone(), sequence, split, image: path, image_size, camera, depth: None })
}

/// Largest difference, in pixels of the file, between the file's width and the camera's width
/// scaled by the file's height: downsampling rounds each side to a whole pixel.
pub const ASPECT_TOLERANCE_PX: f64 = 1.0;

/// `intrinsics` scaled to an image file of `size`, which must have the camera's aspect ratio
/// (a rotated or cropped file would get a stretched camera).
pub(crate) fn scaled_to_file(intrinsics: Intrinsics, size: (u32, u32)) -> Result<Intrinsics, String> {
    let (w, h) = (size.0 as f64, size.1 as f64);
    let width_at_file_height = intrinsics.width as f64 * h / intrinsics.height as f64;
    if (width_at_file_height - w).abs() > ASPECT_TOLERANCE_PX {
        return Err(format!(
            "is {}x{}, not the {}x{} of its camera scaled (another aspect ratio: rotated or cropped?)",
            size.0, size.1, intrinsics.width, intrinsics.height
        ));
    }
    Ok(intrinsics.resized(size.0, size.1))
}

/// A camera's pinhole intrinsics at its own size.
pub(crate) fn pinhole_intrinsics(camera: &ColmapCamera) -> Result<Intrinsics, String> {
    let (fx, fy, cx, cy) = camera.model.pinhole(&camera.params)?;
    let side = |v: u64| u32::try_from(v).ok().filter(|&s| s > 0 && s <= splat::camera::MAX_IMAGE_SIDE);
    let (Some(width), Some(height)) = (side(camera.width), side(camera.height)) else {
        return Err(format!(
            "size {}x{} is outside 1..={}",
            camera.width,
            camera.height,
            splat::camera::MAX_IMAGE_SIDE
        ));
    };
    Ok(Intrinsics { fx, fy, cx, cy, width, height })
}

/// The text format (`colmap model_converter --output_type TXT`).
pub mod text {
    use super::*;

    /// The non-comment lines of a file with their 1-based numbers, blank lines kept (an image's
    /// 2D-point line may be empty).
    fn content_lines(text: &str) -> impl Iterator<Item = (usize, &str)> {
        text.lines().enumerate().map(|(i, l)| (i + 1, l.trim())).filter(|(_, l)| !l.starts_with('#'))
    }

    fn number<T: std::str::FromStr>(path: &Path, n: usize, what: &str, token: Option<&str>) -> Result<T, DatasetError> {
        let token = token.ok_or_else(|| DatasetError::line(path, n, format!("ends before its {what}")))?;
        token.parse().map_err(|_| DatasetError::line(path, n, format!("{what} `{token}` is not a valid number")))
    }

    /// `cameras.txt`: `CAMERA_ID MODEL WIDTH HEIGHT PARAMS[]` per line.
    pub fn read_cameras(path: &Path) -> Result<HashMap<u32, ColmapCamera>, DatasetError> {
        let text = read_text(path)?;
        let mut out = HashMap::new();
        for (n, line) in content_lines(&text).filter(|(_, l)| !l.is_empty()) {
            let t: Vec<&str> = line.split_whitespace().collect();
            let id: u32 = number(path, n, "camera id", t.first().copied())?;
            let camera = parse_camera_fields(id, &t[1..]).map_err(|e| DatasetError::line(path, n, e))?;
            if out.insert(id, camera).is_some() {
                return Err(DatasetError::line(path, n, format!("camera {id} is listed twice")));
            }
        }
        Ok(out)
    }

    /// `images.txt`: per image, `IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME`, then one line
    /// of 2D points (not read: localization needs the poses only).
    pub fn read_images(path: &Path) -> Result<Vec<ColmapImage>, DatasetError> {
        let text = read_text(path)?;
        let mut lines = content_lines(&text);
        let mut out = Vec::new();
        while let Some((n, line)) = lines.next() {
            if line.is_empty() {
                continue;
            }
            let t: Vec<&str> = line.split_whitespace().collect();
            if t.len() != 10 {
                return Err(DatasetError::line(
                    path,
                    n,
                    format!(
                        "expected `IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME` (10 fields, a name without spaces), found {}",
                        t.len()
                    ),
                ));
            }
            let v = |k: usize, what: &str| number::<f64>(path, n, what, Some(t[k]));
            let image = ColmapImage {
                id: number(path, n, "image id", Some(t[0]))?,
                q_wxyz: [v(1, "QW")?, v(2, "QX")?, v(3, "QY")?, v(4, "QZ")?],
                t: [v(5, "TX")?, v(6, "TY")?, v(7, "TZ")?],
                camera_id: number(path, n, "camera id", Some(t[8]))?,
                name: t[9].to_string(),
            };
            out.push(image);
            if let Some((m, points)) = lines.next() {
                check_points2d_line(path, m, points)?;
            }
        }
        Ok(out)
    }

    /// An image's second line: `X Y POINT3D_ID` triples of numbers, or nothing. Anything else
    /// (say, the next image's line, where a file has one line per image) would be skipped and
    /// its image lost, so it is refused.
    fn check_points2d_line(path: &Path, n: usize, line: &str) -> Result<(), DatasetError> {
        let t: Vec<&str> = line.split_whitespace().collect();
        if !t.len().is_multiple_of(3) || t.iter().any(|v| v.parse::<f64>().is_err()) {
            return Err(DatasetError::line(
                path,
                n,
                "expected the image's 2D points (`X Y POINT3D_ID` triples, or an empty line): images.txt holds two \
                 lines per image",
            ));
        }
        Ok(())
    }

    /// `points3D.txt`: `POINT3D_ID X Y Z R G B ERROR TRACK[]` per line.
    pub fn read_points(path: &Path) -> Result<Vec<ScenePoint>, DatasetError> {
        let text = read_text(path)?;
        let mut out = Vec::new();
        for (n, line) in content_lines(&text).filter(|(_, l)| !l.is_empty()) {
            let t: Vec<&str> = line.split_whitespace().collect();
            if t.len() < 8 {
                return Err(DatasetError::line(
                    path,
                    n,
                    format!("expected `POINT3D_ID X Y Z R G B ERROR TRACK[]`, found {} fields", t.len()),
                ));
            }
            let mut xyz = [0.0; 3];
            for k in 0..3 {
                xyz[k] = number::<f64>(path, n, "point coordinate", Some(t[1 + k]))?;
            }
            let mut color = [0u8; 3];
            for k in 0..3 {
                color[k] = number(path, n, "point colour (0..=255)", Some(t[4 + k]))?;
            }
            out.push(checked_point(xyz, color).map_err(|e| DatasetError::line(path, n, e))?);
        }
        Ok(out)
    }
}

/// The binary format (COLMAP's default; little-endian, `colmap/scene/reconstruction_io.cc`).
pub mod binary {
    use super::*;

    /// Bytes of one `points2D` entry of `images.bin`: x, y (f64) and the point id (i64).
    const POINT2D_BYTES: u64 = 24;
    /// Bytes of one track element of `points3D.bin`: image id and point2D index (u32 each).
    const TRACK_ELEMENT_BYTES: u64 = 8;

    /// A cursor over a file's bytes whose reads name the file and the offset where it ended.
    struct Reader<'a> {
        path: &'a Path,
        bytes: Vec<u8>,
        at: usize,
    }

    impl<'a> Reader<'a> {
        fn open(path: &'a Path) -> Result<Self, DatasetError> {
            let bytes = std::fs::read(path).map_err(|e| DatasetError::io(path, e))?;
            Ok(Reader { path, bytes, at: 0 })
        }

        fn take<const N: usize>(&mut self, what: &str) -> Result<[u8; N], DatasetError> {
            let end = self.at.checked_add(N).filter(|&e| e <= self.bytes.len()).ok_or_else(|| {
                DatasetError::file(self.path, format!("ends at byte {} inside {what} (truncated?)", self.bytes.len()))
            })?;
            let out = self.bytes[self.at..end].try_into().expect("N bytes");
            self.at = end;
            Ok(out)
        }

        fn u64(&mut self, what: &str) -> Result<u64, DatasetError> {
            Ok(u64::from_le_bytes(self.take(what)?))
        }

        fn u32(&mut self, what: &str) -> Result<u32, DatasetError> {
            Ok(u32::from_le_bytes(self.take(what)?))
        }

        fn i32(&mut self, what: &str) -> Result<i32, DatasetError> {
            Ok(i32::from_le_bytes(self.take(what)?))
        }

        fn f64(&mut self, what: &str) -> Result<f64, DatasetError> {
            Ok(f64::from_le_bytes(self.take(what)?))
        }

        fn u8(&mut self, what: &str) -> Result<u8, DatasetError> {
            Ok(self.take::<1>(what)?[0])
        }

        /// Skips `count` items of `size` bytes each.
        fn skip(&mut self, count: u64, size: u64, what: &str) -> Result<(), DatasetError> {
            let len = count.checked_mul(size).and_then(|b| usize::try_from(b).ok());
            match len.and_then(|l| self.at.checked_add(l)).filter(|&e| e <= self.bytes.len()) {
                Some(end) => {
                    self.at = end;
                    Ok(())
                }
                None => Err(DatasetError::file(
                    self.path,
                    format!("ends at byte {} inside its {count} {what} (truncated?)", self.bytes.len()),
                )),
            }
        }

        /// A NUL-terminated name.
        fn name(&mut self) -> Result<String, DatasetError> {
            let rest = &self.bytes[self.at..];
            let len = rest.iter().position(|&b| b == 0).ok_or_else(|| {
                DatasetError::file(self.path, format!("an image name from byte {} has no terminating NUL", self.at))
            })?;
            let name = std::str::from_utf8(&rest[..len])
                .map_err(|_| DatasetError::file(self.path, format!("the image name at byte {} is not UTF-8", self.at)))?
                .to_string();
            self.at += len + 1;
            Ok(name)
        }

        /// A leading item count, refused when even `min_bytes` per item would overrun the file.
        fn count(&mut self, what: &str, min_bytes: u64) -> Result<u64, DatasetError> {
            let n = self.u64(&format!("the number of {what}"))?;
            let left = (self.bytes.len() - self.at) as u64;
            if n.checked_mul(min_bytes).is_none_or(|b| b > left) {
                return Err(DatasetError::file(self.path, format!("claims {n} {what}, more than its {left} bytes hold")));
            }
            Ok(n)
        }

        fn finish(&self) -> Result<(), DatasetError> {
            if self.at != self.bytes.len() {
                return Err(DatasetError::file(
                    self.path,
                    format!("has {} bytes after its last entry (not a COLMAP model file?)", self.bytes.len() - self.at),
                ));
            }
            Ok(())
        }
    }

    /// `cameras.bin`: u64 count; per camera u32 id, i32 model id, u64 width, u64 height,
    /// f64 params[model's count].
    pub fn read_cameras(path: &Path) -> Result<HashMap<u32, ColmapCamera>, DatasetError> {
        let mut r = Reader::open(path)?;
        let n = r.count("cameras", 24)?;
        let mut out = HashMap::new();
        for _ in 0..n {
            let id = r.u32("a camera id")?;
            let model_id = r.i32("a camera model")?;
            let model = CameraModel::from_id(model_id)
                .ok_or_else(|| DatasetError::file(path, format!("camera {id}: unknown camera model id {model_id}")))?;
            let width = r.u64("a camera width")?;
            let height = r.u64("a camera height")?;
            let params =
                (0..model.param_count()).map(|_| r.f64("camera parameters")).collect::<Result<Vec<_>, _>>()?;
            check_params(&params, model).map_err(|e| DatasetError::file(path, format!("camera {id}: {e}")))?;
            if out.insert(id, ColmapCamera { id, model, width, height, params }).is_some() {
                return Err(DatasetError::file(path, format!("camera {id} is listed twice")));
            }
        }
        r.finish()?;
        Ok(out)
    }

    /// `images.bin`: u64 count; per image u32 id, f64 qw qx qy qz tx ty tz, u32 camera id, the
    /// NUL-terminated name, u64 point count and that many [`POINT2D_BYTES`] entries (skipped).
    pub fn read_images(path: &Path) -> Result<Vec<ColmapImage>, DatasetError> {
        let mut r = Reader::open(path)?;
        let n = r.count("images", 4 + 7 * 8 + 4 + 1 + 8)?;
        let mut out = Vec::with_capacity(n as usize);
        for _ in 0..n {
            let id = r.u32("an image id")?;
            let mut v = [0.0; 7];
            for x in &mut v {
                *x = r.f64("an image pose")?;
            }
            let camera_id = r.u32("an image's camera id")?;
            let name = r.name()?;
            let points = r.u64("an image's 2D point count")?;
            r.skip(points, POINT2D_BYTES, "2D points")?;
            out.push(ColmapImage { id, q_wxyz: [v[0], v[1], v[2], v[3]], t: [v[4], v[5], v[6]], camera_id, name });
        }
        r.finish()?;
        Ok(out)
    }

    /// `points3D.bin`: u64 count; per point u64 id, f64 xyz, u8 rgb, f64 error, u64 track
    /// length and that many [`TRACK_ELEMENT_BYTES`] elements (skipped).
    pub fn read_points(path: &Path) -> Result<Vec<ScenePoint>, DatasetError> {
        let mut r = Reader::open(path)?;
        let n = r.count("points", 8 + 24 + 3 + 8 + 8)?;
        let mut out = Vec::with_capacity(n as usize);
        for _ in 0..n {
            let id = r.u64("a point id")?;
            let xyz = [r.f64("a point")?, r.f64("a point")?, r.f64("a point")?];
            let color = [r.u8("a point colour")?, r.u8("a point colour")?, r.u8("a point colour")?];
            r.f64("a point error")?;
            let track = r.u64("a track length")?;
            r.skip(track, TRACK_ELEMENT_BYTES, "track elements")?;
            out.push(checked_point(xyz, color).map_err(|e| DatasetError::file(path, format!("point {id}: {e}")))?);
        }
        r.finish()?;
        Ok(out)
    }
}

/// A camera from its `MODEL WIDTH HEIGHT PARAMS[]` fields, as `cameras.txt` and query lists
/// write them: a known model, whole sizes, and its count of finite parameters.
pub(crate) fn parse_camera_fields(id: u32, fields: &[&str]) -> Result<ColmapCamera, String> {
    let [model, width, height, params @ ..] = fields else {
        return Err(format!("expected `MODEL WIDTH HEIGHT PARAMS[]` after the camera's id or name, found {} fields", fields.len()));
    };
    let model = CameraModel::from_name(model).ok_or_else(|| format!("unknown camera model `{model}`"))?;
    let size = |v: &str| v.parse::<u64>().map_err(|_| format!("camera size `{v}` is not a whole number"));
    let params: Vec<f64> =
        params.iter().map(|v| v.parse::<f64>().map_err(|_| format!("camera parameter `{v}` is not a number"))).collect::<Result<_, _>>()?;
    check_params(&params, model)?;
    Ok(ColmapCamera { id, model, width: size(width)?, height: size(height)?, params })
}

/// Checks a camera's parameter count and finiteness.
pub(crate) fn check_params(params: &[f64], model: CameraModel) -> Result<(), String> {
    if params.len() != model.param_count() {
        return Err(format!("{} takes {} parameters, found {}", model.name(), model.param_count(), params.len()));
    }
    if params.iter().any(|v| !v.is_finite()) {
        return Err(format!("parameters {params:?} hold a non-finite value"));
    }
    Ok(())
}

fn checked_point(xyz: [f64; 3], color: [u8; 3]) -> Result<ScenePoint, String> {
    if xyz.iter().any(|v| !v.is_finite()) {
        return Err(format!("position {xyz:?} holds a non-finite value"));
    }
    Ok(ScenePoint { position: DVec3::from_array(xyz), color })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn model_ids_and_names_follow_colmap() {
        // colmap/sensor/models.h: SIMPLE_PINHOLE 0, PINHOLE 1, SIMPLE_RADIAL 2, OPENCV 4,
        // FULL_OPENCV 6 (12 parameters), RAD_TAN_THIN_PRISM_FISHEYE 11 (16).
        for (id, name, params) in [(0, "SIMPLE_PINHOLE", 3), (1, "PINHOLE", 4), (2, "SIMPLE_RADIAL", 4), (4, "OPENCV", 8), (6, "FULL_OPENCV", 12), (11, "RAD_TAN_THIN_PRISM_FISHEYE", 16)] {
            let m = CameraModel::from_id(id).unwrap();
            assert_eq!((m.name(), m.param_count(), m.id()), (name, params, id));
            assert_eq!(CameraModel::from_name(name), Some(m));
        }
        assert_eq!(CameraModel::from_id(12), None);
        assert_eq!(CameraModel::from_id(-1), None);
    }

    #[test]
    fn only_pinhole_cameras_pass() {
        assert_eq!(CameraModel::SimplePinhole.pinhole(&[500.0, 320.0, 240.0]), Ok((500.0, 500.0, 320.0, 240.0)));
        assert_eq!(CameraModel::SimpleRadial.pinhole(&[500.0, 320.0, 240.0, 0.0]), Ok((500.0, 500.0, 320.0, 240.0)));
        let e = CameraModel::SimpleRadial.pinhole(&[500.0, 320.0, 240.0, 0.01]).unwrap_err();
        assert!(e.contains("distortion") && e.contains("image_undistorter"), "{e}");
        let e = CameraModel::OpenCvFisheye.pinhole(&[500.0, 501.0, 320.0, 240.0, 0.0, 0.0, 0.0, 0.0]).unwrap_err();
        assert!(e.contains("OPENCV_FISHEYE") && e.contains("not a pinhole"), "{e}");
    }
}
