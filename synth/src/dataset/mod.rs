//! Posed-image datasets: one [`Dataset`] of [`Frame`]s per scene, whatever the on-disk layout.
//!
//! Layouts ([`Layout`], detected from the files in the scene folder):
//! - 7-Scenes ([`seven_scenes`]): `TrainSplit.txt`, `TestSplit.txt`,
//!   `seq-XX/frame-XXXXXX.{color.png,depth.png,pose.txt}`; DSLAM poses or the SfM pseudo ground
//!   truth (`{scene}_{train,test}.txt`).
//! - Procedural ([`procedural`]): the 7-Scenes layout plus a `scene.json` with the generator's
//!   true intrinsics and the scene's 3D description.
//! - Cambridge Landmarks ([`cambridge`]): `dataset_{train,test}.txt`, `reconstruction.nvm`,
//!   `seqN/frameNNNNN.png`.
//! - COLMAP ([`colmap`]): `images/`, `sparse/0/{cameras,images,points3D}.{bin,txt}`: a user's own
//!   scene, reconstructed by COLMAP.
//!
//! Every frame carries a [`splat::camera::Camera`]: camera-to-world pose (OpenCV axes) and the
//! intrinsics of the image as it is used (the file's size for 7-Scenes and procedural, the
//! resized size for Cambridge). Training frames are subsampled as RAP does (7-Scenes every 5th,
//! Cambridge every 2nd, procedural and COLMAP every frame); test sets are whole.

pub mod cambridge;
pub mod colmap;
pub mod error;
pub mod pose;
pub mod procedural;
pub mod queries;
pub mod seven_scenes;

use std::path::{Path, PathBuf};

use glam::DVec3;
use serde::{Deserialize, Serialize};
use splat::camera::{Camera, MAX_IMAGE_SIDE};

pub use error::DatasetError;

/// Default folder that holds one folder per scene (`data/chess`, `data/KingsCollege`, ...).
pub const DEFAULT_DATA_ROOT: &str = "data";
/// Test frames kept by default: every one (RAP, DSAC*, ACE evaluate on the whole test set).
pub const DEFAULT_TEST_STRIDE: usize = 1;

/// Which part of a dataset.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Split {
    Train,
    Test,
}

impl Split {
    pub const ALL: [Split; 2] = [Split::Train, Split::Test];

    pub fn as_str(&self) -> &'static str {
        match self {
            Split::Train => "train",
            Split::Test => "test",
        }
    }
}

impl std::fmt::Display for Split {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// The on-disk layout of a scene folder.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Layout {
    SevenScenes,
    /// The 7-Scenes layout written by `synth make-scene`, with its `scene.json`.
    Procedural,
    Cambridge,
    /// A COLMAP sparse model with its images (a user's own scene).
    Colmap,
}

impl Layout {
    /// Detects the layout from the marker files: `dataset_train.txt` (Cambridge),
    /// `TrainSplit.txt` with `scene.json` (procedural), `TrainSplit.txt` (7-Scenes), then
    /// `sparse/0/images.{bin,txt}` or `sparse/images.{bin,txt}` (COLMAP). A benchmark's own
    /// split files come first, so a COLMAP model kept beside them does not change its split.
    pub fn detect(dir: &Path) -> Option<Layout> {
        if dir.join(cambridge::TRAIN_FILE).is_file() {
            Some(Layout::Cambridge)
        } else if dir.join(seven_scenes::TRAIN_SPLIT_FILE).is_file() {
            if dir.join(procedural::SCENE_JSON).is_file() {
                Some(Layout::Procedural)
            } else {
                Some(Layout::SevenScenes)
            }
        } else if colmap::find_model(dir).is_some() {
            Some(Layout::Colmap)
        } else {
            None
        }
    }

    pub fn as_str(&self) -> &'static str {
        match self {
            Layout::SevenScenes => "7-Scenes",
            Layout::Procedural => "procedural (7-Scenes layout + scene.json)",
            Layout::Cambridge => "Cambridge Landmarks",
            Layout::Colmap => "COLMAP (images/ + sparse model)",
        }
    }

    /// Training-frame subsampling as RAP: 7-Scenes every 5th frame, Cambridge every 2nd. The
    /// procedural scene is rendered at the subsampled rate already (its frames are as far apart
    /// as every 5th 7-Scenes frame), so it keeps every frame; so does a COLMAP model, whose
    /// images are the ones the user chose to reconstruct.
    pub fn default_train_stride(&self) -> usize {
        match self {
            Layout::SevenScenes => seven_scenes::DEFAULT_TRAIN_STRIDE,
            Layout::Procedural => procedural::DEFAULT_TRAIN_STRIDE,
            Layout::Cambridge => cambridge::DEFAULT_TRAIN_STRIDE,
            Layout::Colmap => colmap::DEFAULT_TRAIN_STRIDE,
        }
    }
}

/// Which poses to load (`--poses`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum PoseChoice {
    /// The dataset's own poses: 7-Scenes DSLAM `pose.txt`, Cambridge `dataset_*.txt`, the
    /// procedural scene's ground truth.
    #[default]
    #[value(alias = "dslam")]
    Dataset,
    /// The SfM pseudo ground truth of a 7-Scenes-layout scene (`{scene}_{train,test}.txt`).
    Pgt,
}

/// Where the poses of a loaded dataset came from (reported with every result).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PoseSource {
    /// 7-Scenes `pose.txt` (KinectFusion dense SLAM).
    Dslam,
    /// SfM pseudo ground truth (COLMAP world-to-camera, Brachmann et al. ICCV 2021).
    SfmPgt,
    /// The procedural generator's exact poses (`pose.txt`).
    Procedural,
    /// Cambridge Landmarks `dataset_*.txt` (VisualSFM reconstruction).
    CambridgeSfm,
    /// A COLMAP model's `images.{bin,txt}`.
    Colmap,
}

impl PoseSource {
    pub fn as_str(&self) -> &'static str {
        match self {
            PoseSource::Dslam => "7-Scenes DSLAM (seq-XX/frame-XXXXXX.pose.txt)",
            PoseSource::SfmPgt => {
                "SfM pseudo ground truth ({scene}_{train,test}.txt, COLMAP world-to-camera, inverted)"
            }
            PoseSource::Procedural => "procedural ground truth (seq-XX/frame-XXXXXX.pose.txt)",
            PoseSource::CambridgeSfm => "Cambridge SfM (dataset_{train,test}.txt, centre + world-to-camera quaternion)",
            PoseSource::Colmap => "COLMAP model (images.{bin,txt}, world-to-camera quaternion + translation)",
        }
    }
}

/// Pinhole intrinsics at a given image size (no pose).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Intrinsics {
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    pub width: u32,
    pub height: u32,
}

impl Intrinsics {
    pub fn of(camera: &Camera) -> Self {
        Intrinsics {
            fx: camera.fx,
            fy: camera.fy,
            cx: camera.cx,
            cy: camera.cy,
            width: camera.width,
            height: camera.height,
        }
    }

    /// A camera with these intrinsics and pose `c2w`.
    pub fn camera(&self, c2w: glam::DMat4) -> Camera {
        Camera { c2w, fx: self.fx, fy: self.fy, cx: self.cx, cy: self.cy, width: self.width, height: self.height }
    }

    /// These intrinsics for the image resized to `width x height`.
    pub fn resized(&self, width: u32, height: u32) -> Self {
        Intrinsics::of(&self.camera(glam::DMat4::IDENTITY).resized(width, height))
    }

    pub fn validate(&self) -> Result<(), String> {
        self.camera(glam::DMat4::IDENTITY).validate()
    }
}

/// Options of [`Dataset::load`].
#[derive(Clone, Debug, PartialEq)]
pub struct LoadOptions {
    pub poses: PoseChoice,
    /// Keep every N-th training frame; `None`: the layout's default ([`Layout::default_train_stride`]).
    pub train_stride: Option<usize>,
    /// Keep every N-th test frame; `None`: [`DEFAULT_TEST_STRIDE`].
    pub test_stride: Option<usize>,
    /// Height that Cambridge images are resized to ([`cambridge::TARGET_HEIGHT`]).
    pub cambridge_height: u32,
}

impl Default for LoadOptions {
    fn default() -> Self {
        LoadOptions {
            poses: PoseChoice::Dataset,
            train_stride: None,
            test_stride: None,
            cambridge_height: cambridge::TARGET_HEIGHT,
        }
    }
}

impl LoadOptions {
    /// The strides in force for `layout`, checked to be positive.
    pub(crate) fn strides(&self, layout: Layout) -> Result<(usize, usize), DatasetError> {
        let train = self.train_stride.unwrap_or(layout.default_train_stride());
        let test = self.test_stride.unwrap_or(DEFAULT_TEST_STRIDE);
        if train == 0 || test == 0 {
            return Err(DatasetError::Options(format!(
                "frame strides must be at least 1 (train {train}, test {test})"
            )));
        }
        Ok((train, test))
    }
}

/// The dataset options shared by every `synth` subcommand that reads a scene.
#[derive(Clone, Debug, clap::Args)]
pub struct DatasetArgs {
    /// Scene: a folder name under --data-root (chess, KingsCollege, procedural, ...) or a path to
    /// a scene folder.
    #[arg(long)]
    pub scene: String,
    /// Folder holding one folder per scene.
    #[arg(long, default_value = DEFAULT_DATA_ROOT)]
    pub data_root: PathBuf,
    /// Poses: the dataset's own (7-Scenes DSLAM, Cambridge, procedural ground truth) or the SfM
    /// pseudo ground truth `{scene}_{train,test}.txt` (7-Scenes layout only).
    #[arg(long, value_enum, default_value_t = PoseChoice::Dataset)]
    pub poses: PoseChoice,
    /// Keep every N-th training frame [default: 5 for 7-Scenes, 2 for Cambridge, 1 for the
    /// procedural scene, as RAP].
    #[arg(long)]
    pub train_stride: Option<usize>,
    /// Keep every N-th test frame [default: 1, the whole test set].
    #[arg(long)]
    pub test_stride: Option<usize>,
    /// Height Cambridge images are resized to; the width follows the aspect ratio (480 gives
    /// 854x480 for the 1920x1080 originals, as DSAC*, ACE and RAP).
    #[arg(long, default_value_t = cambridge::TARGET_HEIGHT)]
    pub cambridge_height: u32,
}

impl DatasetArgs {
    pub fn options(&self) -> LoadOptions {
        LoadOptions {
            poses: self.poses,
            train_stride: self.train_stride,
            test_stride: self.test_stride,
            cambridge_height: self.cambridge_height,
        }
    }

    /// Resolves `--scene` under `--data-root` and loads it.
    pub fn open(&self) -> Result<Dataset, DatasetError> {
        Dataset::open(&self.scene, &self.data_root, &self.options())
    }
}

/// An axis-aligned box.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Bounds {
    pub min: DVec3,
    pub max: DVec3,
}

impl Bounds {
    /// The smallest box holding every point; `None` for no points.
    pub fn of_points(points: impl IntoIterator<Item = DVec3>) -> Option<Bounds> {
        points.into_iter().fold(None, |b: Option<Bounds>, p| {
            Some(match b {
                None => Bounds { min: p, max: p },
                Some(b) => Bounds { min: b.min.min(p), max: b.max.max(p) },
            })
        })
    }

    /// Per-axis quantiles `[q, 1 - q]` of the points: bounds that ignore the far outliers SfM
    /// point clouds have. `None` for no points.
    pub fn robust(points: &[DVec3], q: f64) -> Option<Bounds> {
        if points.is_empty() {
            return None;
        }
        let mut lo = DVec3::ZERO;
        let mut hi = DVec3::ZERO;
        for axis in 0..3 {
            let mut v: Vec<f64> = points.iter().map(|p| p[axis]).collect();
            v.sort_by(f64::total_cmp);
            let last = v.len() - 1;
            lo[axis] = v[((last as f64) * q).round() as usize];
            hi[axis] = v[((last as f64) * (1.0 - q)).round() as usize];
        }
        Some(Bounds { min: lo, max: hi })
    }

    pub fn size(&self) -> DVec3 {
        self.max - self.min
    }

    pub fn contains(&self, p: DVec3) -> bool {
        p.cmpge(self.min).all() && p.cmple(self.max).all()
    }

    pub fn padded(&self, d: f64) -> Bounds {
        Bounds { min: self.min - DVec3::splat(d), max: self.max + DVec3::splat(d) }
    }
}

/// Depth map file of a frame and the depth camera's intrinsics at that file's size. The pose
/// is the frame's (7-Scenes registers depth to the depth camera: f=585; the procedural scene's
/// depth is registered to its RGB camera).
#[derive(Clone, Debug, PartialEq)]
pub struct DepthRef {
    pub path: PathBuf,
    pub camera: Camera,
}

/// One posed image.
#[derive(Clone, Debug, PartialEq)]
pub struct Frame {
    /// Name relative to the scene folder as the dataset's own files spell it
    /// (`seq-01/frame-000000.color.png`, `seq1/frame00001.png`); unique in a dataset.
    pub name: String,
    /// Sequence folder (`seq-01`, `seq1`).
    pub sequence: String,
    pub split: Split,
    /// The colour image file.
    pub image: PathBuf,
    /// Size of the image file on disk (width, height).
    pub image_size: (u32, u32),
    /// Camera-to-world pose and the intrinsics of the image as used: `camera.width x
    /// camera.height` is the size [`Frame::load_rgb`] returns (the file's size, or the resized
    /// size for Cambridge).
    pub camera: Camera,
    pub depth: Option<DepthRef>,
}

impl Frame {
    /// The colour image at `camera.width x camera.height` (resized with a triangle filter when
    /// the file has another size).
    pub fn load_rgb(&self) -> Result<image::RgbImage, DatasetError> {
        let img = read_image(&self.image)?.to_rgb8();
        let (w, h) = (self.camera.width, self.camera.height);
        if img.dimensions() == (w, h) {
            Ok(img)
        } else {
            Ok(image::imageops::resize(&img, w, h, image::imageops::FilterType::Triangle))
        }
    }

    /// The depth map in metres, `None` when the frame has no depth file.
    pub fn load_depth(&self) -> Result<Option<DepthMap>, DatasetError> {
        match &self.depth {
            None => Ok(None),
            Some(d) => DepthMap::read(&d.path, d.camera).map(Some),
        }
    }
}

/// A decoded depth map: camera z in metres, row-major, 0 where the sensor gave no depth.
#[derive(Clone, Debug, PartialEq)]
pub struct DepthMap {
    pub width: u32,
    pub height: u32,
    /// The depth camera (intrinsics at this map's size, the frame's pose).
    pub camera: Camera,
    pub metres: Vec<f32>,
}

impl DepthMap {
    /// Reads a uint16 millimetre PNG (7-Scenes convention: 0 and 65535 are invalid).
    pub fn read(path: &Path, camera: Camera) -> Result<DepthMap, DatasetError> {
        let img = match read_image(path)? {
            image::DynamicImage::ImageLuma16(buf) => buf,
            other => {
                return Err(DatasetError::image(
                    path,
                    format!(
                        "a depth map must be a 16-bit grayscale PNG (uint16 millimetres), this one is {:?}",
                        other.color()
                    ),
                ))
            }
        };
        let (width, height) = img.dimensions();
        if (width, height) != (camera.width, camera.height) {
            return Err(DatasetError::image(
                path,
                format!("is {width}x{height}, but the depth camera was set up for {}x{}", camera.width, camera.height),
            ));
        }
        let metres = img.pixels().map(|p| decode_depth_mm(p.0[0]).unwrap_or(0.0)).collect();
        Ok(DepthMap { width, height, camera, metres })
    }

    /// Depth at pixel (u, v) in metres, `None` where invalid or outside.
    pub fn at(&self, u: u32, v: u32) -> Option<f32> {
        if u >= self.width || v >= self.height {
            return None;
        }
        let d = self.metres[(v * self.width + u) as usize];
        (d > 0.0).then_some(d)
    }
}

/// A 7-Scenes depth code in metres: `None` for the invalid codes 0 and 65535.
pub fn decode_depth_mm(raw: u16) -> Option<f32> {
    match raw {
        seven_scenes::DEPTH_INVALID_ZERO | seven_scenes::DEPTH_INVALID_MAX => None,
        mm => Some((mm as f64 * seven_scenes::DEPTH_UNIT_M) as f32),
    }
}

/// A 3D point of a scene's sparse reconstruction (NVM), for 3DGS initialisation.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ScenePoint {
    pub position: DVec3,
    pub color: [u8; 3],
}

/// A frame a loader left out, and why (reported by `synth info`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SkippedFrame {
    pub name: String,
    pub split: Split,
    pub reason: String,
}

/// A loaded scene.
#[derive(Clone, Debug)]
pub struct Dataset {
    /// Scene name (the folder's name).
    pub name: String,
    pub root: PathBuf,
    pub layout: Layout,
    pub pose_source: PoseSource,
    pub train: Vec<Frame>,
    pub test: Vec<Frame>,
    pub train_stride: usize,
    pub test_stride: usize,
    /// Sparse 3D points (Cambridge `reconstruction.nvm`, COLMAP `points3D`); empty for other
    /// layouts.
    pub points: Vec<ScenePoint>,
    /// Extent of the scene itself: the procedural room, or the robust extent of the SfM points;
    /// `None` for 7-Scenes (use [`Dataset::camera_bounds`] or the depth maps).
    pub scene_bounds: Option<Bounds>,
    /// The procedural scene's `scene.json` (intrinsics, sequences, 3D description).
    pub procedural: Option<procedural::SceneFile>,
    pub skipped: Vec<SkippedFrame>,
}

impl Dataset {
    /// Resolves `scene` (a name under `data_root`, or a path) and loads it.
    pub fn open(scene: &str, data_root: &Path, options: &LoadOptions) -> Result<Dataset, DatasetError> {
        let (root, layout) = resolve_scene(scene, data_root)?;
        Dataset::load_layout(&root, layout, options)
    }

    /// Loads the scene folder `root`, detecting its layout.
    pub fn load(root: &Path, options: &LoadOptions) -> Result<Dataset, DatasetError> {
        let layout =
            Layout::detect(root).ok_or_else(|| not_found(&root.display().to_string(), root, &[root.to_path_buf()]))?;
        Dataset::load_layout(root, layout, options)
    }

    pub fn load_layout(root: &Path, layout: Layout, options: &LoadOptions) -> Result<Dataset, DatasetError> {
        match layout {
            Layout::SevenScenes | Layout::Procedural => seven_scenes::load(root, layout, options),
            Layout::Cambridge => cambridge::load(root, options),
            Layout::Colmap => colmap::load(root, options),
        }
    }

    pub fn frames(&self, split: Split) -> &[Frame] {
        match split {
            Split::Train => &self.train,
            Split::Test => &self.test,
        }
    }

    /// Train frames, then test frames.
    pub fn all_frames(&self) -> impl Iterator<Item = &Frame> {
        self.train.iter().chain(self.test.iter())
    }

    /// The frame called `name`.
    pub fn frame(&self, name: &str) -> Option<&Frame> {
        self.all_frames().find(|f| f.name == name)
    }

    /// Box around the camera centres of `split`'s frames (RAP clamps perturbed poses to the
    /// training cameras' box).
    pub fn camera_bounds(&self, split: Split) -> Option<Bounds> {
        Bounds::of_points(self.frames(split).iter().map(|f| f.camera.centre()))
    }

    /// Whether every frame has a depth map.
    pub fn has_depth(&self) -> bool {
        self.all_frames().all(|f| f.depth.is_some())
    }

    /// Distinct intrinsics among `split`'s frames, in first-seen order.
    pub fn distinct_intrinsics(&self, split: Split) -> Vec<Intrinsics> {
        distinct(self.frames(split).iter().map(|f| Intrinsics::of(&f.camera)))
    }

    /// The distinct depth-camera intrinsics of `split`'s frames that have depth, in load order.
    pub fn distinct_depth_intrinsics(&self, split: Split) -> Vec<Intrinsics> {
        distinct(self.frames(split).iter().filter_map(|f| f.depth.as_ref().map(|r| Intrinsics::of(&r.camera))))
    }

    /// Sequence folders of `split`, in load order.
    pub fn sequences(&self, split: Split) -> Vec<String> {
        let mut out: Vec<String> = Vec::new();
        for f in self.frames(split) {
            if !out.contains(&f.sequence) {
                out.push(f.sequence.clone());
            }
        }
        out
    }
}

/// 7-Scenes scenes and their archives (Shotton et al. CVPR 2013; the download links that DSAC*,
/// ACE and hloc use).
pub const SEVEN_SCENES: [&str; 7] = ["chess", "fire", "heads", "office", "pumpkin", "redkitchen", "stairs"];
pub const SEVEN_SCENES_PAGE: &str = "https://www.microsoft.com/en-us/research/project/rgb-d-dataset-7-scenes/";
pub const SEVEN_SCENES_DOWNLOAD: &str =
    "http://download.microsoft.com/download/2/8/5/28564B23-0828-408F-8631-23B1EFF1DAC8";
/// The SfM pseudo ground truth for 7-Scenes (Brachmann et al. ICCV 2021), folder `pgt/sfm/7scenes`.
pub const PGT_REPOSITORY: &str = "https://github.com/tsattler/visloc_pseudo_gt_limitations";
/// Cambridge Landmarks scenes and their repository handles (Kendall et al. ICCV 2015; the links
/// of DSAC*'s and ACE's `setup_cambridge.py`). Street has no handle there.
pub const CAMBRIDGE_SCENES: [(&str, Option<&str>); 6] = [
    ("KingsCollege", Some("https://www.repository.cam.ac.uk/handle/1810/251342")),
    ("OldHospital", Some("https://www.repository.cam.ac.uk/handle/1810/251340")),
    ("ShopFacade", Some("https://www.repository.cam.ac.uk/handle/1810/251336")),
    ("StMarysChurch", Some("https://www.repository.cam.ac.uk/handle/1810/251294")),
    ("GreatCourt", Some("https://www.repository.cam.ac.uk/handle/1810/251291")),
    ("Street", None),
];
pub const CAMBRIDGE_PAGE: &str = "https://mi.eng.cam.ac.uk/projects/relocalisation/";

/// Finds the scene folder for `--scene`: a path (absolute, or containing a separator, or starting
/// with `.`) is used as it is; a bare name is looked up as `data_root/NAME`, then `./NAME`.
pub fn resolve_scene(scene: &str, data_root: &Path) -> Result<(PathBuf, Layout), DatasetError> {
    let path = Path::new(scene);
    let is_path = path.is_absolute()
        || scene.contains('/')
        || scene.contains(std::path::MAIN_SEPARATOR)
        || scene.starts_with('.');
    let candidates: Vec<PathBuf> =
        if is_path { vec![path.to_path_buf()] } else { vec![data_root.join(scene), path.to_path_buf()] };
    for c in &candidates {
        if let Some(layout) = Layout::detect(c) {
            return Ok((c.clone(), layout));
        }
    }
    let dir = candidates[0].clone();
    Err(not_found(scene, &dir, &candidates))
}

/// The "no dataset here" error, with where the files go and how to get them.
fn not_found(scene: &str, dir: &Path, looked_in: &[PathBuf]) -> DatasetError {
    let name = dir.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_else(|| scene.to_string());
    let d = dir.display();
    let state = if dir.is_dir() {
        format!(
            "{d} exists but holds neither {} (7-Scenes layout) nor {} (Cambridge Landmarks layout) nor \
             {}/images.bin or .txt (a COLMAP model)",
            seven_scenes::TRAIN_SPLIT_FILE,
            cambridge::TRAIN_FILE,
            colmap::MODEL_DIRS[0]
        )
    } else {
        format!("{d} does not exist")
    };
    let seven = format!(
        "7-Scenes ({}): download {SEVEN_SCENES_DOWNLOAD}/{name}.zip (see {SEVEN_SCENES_PAGE}), unzip it and the \
         seq-XX.zip files inside so that {d}/TrainSplit.txt, {d}/TestSplit.txt and \
         {d}/seq-01/frame-000000.color.png exist. The optional SfM pseudo ground truth \
         ({name}_train.txt, {name}_test.txt, from {PGT_REPOSITORY}, folder pgt/sfm/7scenes) goes into {d}/ too (--poses pgt).",
        SEVEN_SCENES.join(", ")
    );
    let cam_link = CAMBRIDGE_SCENES
        .iter()
        .find(|(n, _)| n.eq_ignore_ascii_case(&name))
        .and_then(|(_, l)| *l)
        .map(|l| format!("{l} (see {CAMBRIDGE_PAGE})"))
        .unwrap_or_else(|| CAMBRIDGE_PAGE.to_string());
    let cambridge = format!(
        "Cambridge Landmarks ({}): download {name}.zip from {cam_link} and unzip it so that {d}/dataset_train.txt, \
         {d}/dataset_test.txt, {d}/reconstruction.nvm and {d}/seq1/frame00001.png exist.",
        CAMBRIDGE_SCENES.iter().map(|(n, _)| *n).collect::<Vec<_>>().join(", ")
    );
    let is_seven = SEVEN_SCENES.iter().any(|s| s.eq_ignore_ascii_case(&name));
    let is_cambridge = CAMBRIDGE_SCENES.iter().any(|(s, _)| s.eq_ignore_ascii_case(&name));
    let help = match (is_seven, is_cambridge) {
        (true, _) => seven,
        (_, true) => cambridge,
        _ => format!("{seven}\n  {cambridge}"),
    };
    let message = format!(
        "no dataset for --scene {scene}: {state}.\n  {help}\n  A scene of your own: a COLMAP model, with \
         {d}/{}/ holding the images and {d}/{}/ the model (cameras, images, points3D; .bin or .txt).\n  \
         Or use the built-in procedural scene: `synth make-scene --out data/procedural`, then `--scene procedural`.",
        colmap::IMAGES_DIR,
        colmap::MODEL_DIRS[0]
    );
    DatasetError::NotFound { scene: scene.to_string(), looked_in: looked_in.to_vec(), message }
}

/// Whether a file name from a dataset's own lists (a relative path) reaches outside the folder
/// it is relative to: a `..`, a root or a drive prefix.
pub(crate) fn leaves_folder(name: &str) -> bool {
    use std::path::Component;
    Path::new(name).components().any(|c| matches!(c, Component::ParentDir | Component::RootDir | Component::Prefix(_)))
}

/// Size of an image file from its header, checked against [`MAX_IMAGE_SIDE`].
pub(crate) fn image_size(path: &Path) -> Result<(u32, u32), DatasetError> {
    let reader = image::ImageReader::open(path)
        .map_err(|e| DatasetError::io(path, e))?
        .with_guessed_format()
        .map_err(|e| DatasetError::io(path, e))?;
    let (w, h) =
        reader.into_dimensions().map_err(|e| DatasetError::image(path, format!("not a readable image: {e}")))?;
    if w == 0 || h == 0 || w > MAX_IMAGE_SIDE || h > MAX_IMAGE_SIDE {
        return Err(DatasetError::image(path, format!("image size {w}x{h} is outside 1..={MAX_IMAGE_SIDE}")));
    }
    Ok((w, h))
}

/// Decodes an image file after checking its size ([`image_size`]).
pub(crate) fn read_image(path: &Path) -> Result<image::DynamicImage, DatasetError> {
    image_size(path)?;
    image::ImageReader::open(path)
        .map_err(|e| DatasetError::io(path, e))?
        .with_guessed_format()
        .map_err(|e| DatasetError::io(path, e))?
        .decode()
        .map_err(|e| DatasetError::image(path, format!("not a readable image: {e}")))
}

/// Each value once, in first-seen order (a scene has a handful of intrinsics, so a linear scan).
fn distinct(values: impl Iterator<Item = Intrinsics>) -> Vec<Intrinsics> {
    let mut out: Vec<Intrinsics> = Vec::new();
    for k in values {
        if !out.contains(&k) {
            out.push(k);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn depth_codes() {
        assert_eq!(decode_depth_mm(0), None);
        assert_eq!(decode_depth_mm(65535), None);
        assert_eq!(decode_depth_mm(1500), Some(1.5));
        assert_eq!(decode_depth_mm(65534), Some(65.534));
    }

    #[test]
    fn robust_bounds_ignore_outliers() {
        let mut pts: Vec<DVec3> = (0..100).map(|i| DVec3::splat(i as f64 / 100.0)).collect();
        pts.push(DVec3::splat(1e6));
        let b = Bounds::robust(&pts, 0.02).unwrap();
        assert!(b.max.x < 1.0 && b.min.x >= 0.0, "{b:?}");
        let all = Bounds::of_points(pts.iter().copied()).unwrap();
        assert_eq!(all.max.x, 1e6);
    }
}
