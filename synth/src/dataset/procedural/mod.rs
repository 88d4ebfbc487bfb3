//! The built-in procedural scene: a textured room rendered by a CPU ray tracer and written in
//! the 7-Scenes layout (or the Cambridge or COLMAP layout), so that the real loaders read it.
//!
//! `make_scene` generates the room ([`scene`]), one smooth hand-held trajectory per sequence
//! ([`trajectory`]), renders colour and exact depth for every frame ([`raytrace`]), applies the
//! sensor effects ([`sensor`]) and writes the files ([`writer`]) plus `scene.json`: the true
//! intrinsics (RGB and depth are the same camera), the sequences, the sensor settings and the
//! whole 3D description of the room. Output is a pure function of the configuration: the same
//! seed gives the same bytes, whatever the thread count.

pub mod raytrace;
pub mod scene;
pub mod sensor;
pub mod trajectory;
pub mod writer;

use std::collections::HashSet;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context, Result};
use glam::DVec3;
use rand::SeedableRng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use splat::camera::Camera;

use super::error::read_text;
use super::{seven_scenes, DatasetError, Intrinsics, ScenePoint, Split};
use scene::Scene;
use sensor::{SensorConfig, SequenceExposure};
use trajectory::TrajectoryConfig;
use writer::{CambridgeFrame, ColmapFrame, SevenScenesFrame};

/// The scene description file in a procedural scene's folder.
pub const SCENE_JSON: &str = "scene.json";
pub const SCENE_FORMAT: &str = "grloc-procedural-scene";
pub const SCENE_FORMAT_VERSION: u32 = 1;
/// Every procedural training frame is kept: sequences are rendered at the rate RAP's 7-Scenes
/// subsampling leaves (see [`super::Layout::default_train_stride`]).
pub const DEFAULT_TRAIN_STRIDE: usize = 1;
/// Default image size: half the 7-Scenes resolution, so the whole pipeline fits a CPU budget.
pub const DEFAULT_WIDTH: u32 = 320;
pub const DEFAULT_HEIGHT: u32 = 240;
/// Default focal length: the 7-Scenes RGB focal scaled to the image width (525 at 640 px).
pub fn default_focal(width: u32) -> f64 {
    seven_scenes::RGB_FOCAL * width as f64 / seven_scenes::NATIVE_WIDTH as f64
}
/// Default sequences and frames: 4 train + 1 test sequences of 100 frames (500 frames). Four
/// training paths, as 7-Scenes chess, pumpkin and stairs train on: with two, the test path had
/// frames with no training camera within 20 deg and networks put a seed-dependent 29-55 % of
/// their poses within refine's reach (BENCHMARKS.md, sessions 12 and 14).
pub const DEFAULT_TRAIN_SEQUENCES: u32 = 4;
pub const DEFAULT_TEST_SEQUENCES: u32 = 1;
pub const DEFAULT_FRAMES: u32 = 100;
/// Default colour rays per pixel per axis: 1, the pixel-centre ray; the sensor's lens blur
/// anti-aliases it ([`sensor::SensorConfig::blur_sigma`]). 2 (4 rays) renders ~3x slower.
pub const DEFAULT_SAMPLES: u32 = 1;
/// Grid spacing in pixels of the depth samples lifted into SfM points (Cambridge and COLMAP
/// layouts).
pub const NVM_POINT_GRID: u32 = 16;
/// Smallest image side the generator accepts.
pub const MIN_SIDE: u32 = 8;

/// RNG streams: each random decision draws from its own stream, so that changing one (say, the
/// frame count) leaves the others as they were.
const STREAM_TRAJECTORY: u64 = 2;
const STREAM_EXPOSURE: u64 = 3;
const STREAM_NOISE: u64 = 4;

/// A PCG64 stream for `(seed, stream, index)`.
pub fn stream_rng(seed: u64, stream: u64, index: u64) -> rand_pcg::Pcg64 {
    use scene::splitmix64;
    rand_pcg::Pcg64::seed_from_u64(splitmix64(splitmix64(seed ^ splitmix64(stream)) ^ index))
}

/// Which on-disk layout `make-scene` writes.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum OutputLayout {
    /// `seq-XX/frame-XXXXXX.{color,depth}.png`, `pose.txt`, split files, `scene.json`.
    #[default]
    SevenScenes,
    /// `seqN/frameNNNNN.png`, `dataset_{train,test}.txt`, `reconstruction.nvm` (no depth files).
    Cambridge,
    /// `images/seqN/frameNNNNN.png`, a text model in `sparse/0`, `test_images.txt` (no depth
    /// files).
    Colmap,
}

/// Everything `make_scene` needs.
#[derive(Clone, Debug, PartialEq)]
pub struct MakeSceneConfig {
    pub seed: u64,
    pub width: u32,
    pub height: u32,
    /// Focal length in pixels; `None`: [`default_focal`].
    pub focal: Option<f64>,
    pub train_sequences: u32,
    pub test_sequences: u32,
    pub frames_per_sequence: u32,
    /// Colour rays per pixel per axis.
    pub samples: u32,
    pub sensor: SensorConfig,
    pub trajectory: TrajectoryConfig,
    pub layout: OutputLayout,
}

impl Default for MakeSceneConfig {
    fn default() -> Self {
        MakeSceneConfig {
            seed: 0,
            width: DEFAULT_WIDTH,
            height: DEFAULT_HEIGHT,
            focal: None,
            train_sequences: DEFAULT_TRAIN_SEQUENCES,
            test_sequences: DEFAULT_TEST_SEQUENCES,
            frames_per_sequence: DEFAULT_FRAMES,
            samples: DEFAULT_SAMPLES,
            sensor: SensorConfig::default(),
            trajectory: TrajectoryConfig::default(),
            layout: OutputLayout::SevenScenes,
        }
    }
}

impl MakeSceneConfig {
    pub fn validate(&self) -> Result<()> {
        let max = splat::camera::MAX_IMAGE_SIDE;
        if !(MIN_SIDE..=max).contains(&self.width) || !(MIN_SIDE..=max).contains(&self.height) {
            bail!("image size {}x{} is outside {MIN_SIDE}..={max}", self.width, self.height);
        }
        if self.train_sequences == 0 || self.test_sequences == 0 {
            bail!("need at least one train and one test sequence");
        }
        if self.frames_per_sequence == 0 || self.samples == 0 {
            bail!("frames per sequence and samples must be at least 1");
        }
        if let Some(f) = self.focal {
            if !(f.is_finite() && f > 0.0) {
                bail!("focal length {f} must be positive");
            }
        }
        self.sensor.validate().map_err(anyhow::Error::msg)
    }

    pub fn intrinsics(&self) -> Intrinsics {
        let f = self.focal.unwrap_or_else(|| default_focal(self.width));
        Intrinsics {
            fx: f,
            fy: f,
            cx: self.width as f64 / 2.0,
            cy: self.height as f64 / 2.0,
            width: self.width,
            height: self.height,
        }
    }
}

/// A sequence of the generated scene.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SequenceInfo {
    /// Folder name (`seq-01` or, in the Cambridge and COLMAP layouts, `seq1`).
    pub name: String,
    pub split: Split,
    pub frames: u32,
}

/// `scene.json`: what the generator knows about the scene it wrote.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SceneFile {
    /// [`SCENE_FORMAT`].
    pub format: String,
    pub version: u32,
    pub seed: u64,
    /// The RGB camera at the size of the files.
    pub intrinsics: Intrinsics,
    /// The depth camera: the RGB camera (registered depth).
    pub depth_intrinsics: Intrinsics,
    /// Metres per depth code in the depth PNGs.
    pub depth_unit_m: f64,
    /// World up (the room's floor is z = 0).
    pub world_up: DVec3,
    pub layout: OutputLayout,
    pub sequences: Vec<SequenceInfo>,
    pub samples: u32,
    pub sensor: SensorConfig,
    pub trajectory: TrajectoryConfig,
    /// Geometry, materials and lights.
    pub scene: Scene,
}

impl SceneFile {
    /// Reads and checks a `scene.json`.
    pub fn read(path: &Path) -> Result<SceneFile, DatasetError> {
        let text = read_text(path)?;
        let file: SceneFile = serde_json::from_str(&text)
            .map_err(|e| DatasetError::file(path, format!("not a procedural scene description: {e}")))?;
        if file.format != SCENE_FORMAT || file.version != SCENE_FORMAT_VERSION {
            return Err(DatasetError::file(
                path,
                format!(
                    "format {} version {}, expected {SCENE_FORMAT} version {SCENE_FORMAT_VERSION}",
                    file.format, file.version
                ),
            ));
        }
        for (what, k) in [("intrinsics", file.intrinsics), ("depth_intrinsics", file.depth_intrinsics)] {
            k.validate().map_err(|e| DatasetError::file(path, format!("{what}: {e}")))?;
        }
        file.scene.validate().map_err(|e| DatasetError::file(path, e))?;
        Ok(file)
    }
}

/// A frame `make_scene` wrote.
#[derive(Clone, Debug, PartialEq)]
pub struct GeneratedFrame {
    /// Name as the loader of the layout reports it.
    pub name: String,
    pub split: Split,
    /// 1-based sequence number.
    pub sequence: u32,
    pub index: u32,
    pub camera: Camera,
    /// Exposure gain applied to the frame.
    pub gain: f64,
}

/// What `make_scene` did.
#[derive(Clone, Debug)]
pub struct MakeSceneReport {
    pub out: PathBuf,
    pub frames: Vec<GeneratedFrame>,
    pub bytes: u64,
    pub seconds: f64,
    pub scene: SceneFile,
}

/// Generates the procedural scene into `out`. The folder is created if needed; a non-empty
/// folder must hold an earlier procedural scene (a `scene.json`), whose files are overwritten
/// and whose frames this run does not write are removed.
pub fn make_scene(out: &Path, config: &MakeSceneConfig) -> Result<MakeSceneReport> {
    make_scene_with_progress(out, config, &|| {})
}

/// [`make_scene`], calling `on_frame` after each frame is written.
pub fn make_scene_with_progress(
    out: &Path,
    config: &MakeSceneConfig,
    on_frame: &(dyn Fn() + Sync),
) -> Result<MakeSceneReport> {
    let started = Instant::now();
    config.validate()?;
    prepare_out(out)?;
    let scene = Scene::generate(config.seed);
    let (jobs, sequences) = plan_frames(config, &scene);
    let rendered = render_frames(out, config, &scene, &jobs, on_frame)?;
    let frames: Vec<GeneratedFrame> = jobs.into_iter().map(|j| j.frame).collect();
    let mut bytes = rendered.bytes + write_layout_files(out, config, &frames, &rendered)?;
    let scene_file = SceneFile {
        format: SCENE_FORMAT.into(),
        version: SCENE_FORMAT_VERSION,
        seed: config.seed,
        intrinsics: config.intrinsics(),
        depth_intrinsics: config.intrinsics(),
        depth_unit_m: seven_scenes::DEPTH_UNIT_M,
        world_up: DVec3::Z,
        layout: config.layout,
        sequences,
        samples: config.samples,
        sensor: config.sensor,
        trajectory: config.trajectory,
        scene,
    };
    let json = serde_json::to_string_pretty(&scene_file)?;
    writer::write_bytes(&out.join(SCENE_JSON), json.as_bytes())?;
    bytes += json.len() as u64;
    remove_stale(out, config.layout, &written_files(config.layout, &frames))?;
    Ok(MakeSceneReport { out: out.to_path_buf(), frames, bytes, seconds: started.elapsed().as_secs_f64(), scene: scene_file })
}

/// One frame to render: where and how it is taken.
struct FrameJob {
    frame: GeneratedFrame,
    /// The white balance of its sequence.
    white_balance: [f64; 3],
}

/// Every frame of every sequence (a hand-held trajectory and an exposure drawn per sequence),
/// and the sequences as `scene.json` lists them.
fn plan_frames(config: &MakeSceneConfig, scene: &Scene) -> (Vec<FrameJob>, Vec<SequenceInfo>) {
    let intrinsics = config.intrinsics();
    let mut jobs = Vec::new();
    let mut sequences = Vec::new();
    for seq in 1..=config.train_sequences + config.test_sequences {
        let split = if seq <= config.train_sequences { Split::Train } else { Split::Test };
        let poses = trajectory::hand_held(
            &scene.camera_region,
            config.frames_per_sequence,
            &config.trajectory,
            &mut stream_rng(config.seed, STREAM_TRAJECTORY, seq as u64),
        );
        let exposure = SequenceExposure::random(&config.sensor, &mut stream_rng(config.seed, STREAM_EXPOSURE, seq as u64));
        let frames = config.frames_per_sequence;
        for (i, c2w) in poses.into_iter().enumerate() {
            let s = if frames > 1 { i as f64 / (frames - 1) as f64 } else { 0.0 };
            let (name, index) = match config.layout {
                OutputLayout::SevenScenes => (SevenScenesFrame::name(seq, i as u32), i as u32),
                OutputLayout::Cambridge | OutputLayout::Colmap => (CambridgeFrame::name(seq, i as u32 + 1), i as u32 + 1),
            };
            let frame = GeneratedFrame { name, split, sequence: seq, index, camera: intrinsics.camera(c2w), gain: exposure.gain(s) };
            jobs.push(FrameJob { frame, white_balance: exposure.white_balance });
        }
        let name = match config.layout {
            OutputLayout::SevenScenes => seven_scenes::sequence_dir_name(seq),
            OutputLayout::Cambridge | OutputLayout::Colmap => format!("seq{seq}"),
        };
        sequences.push(SequenceInfo { name, split, frames });
    }
    (jobs, sequences)
}

/// What the frames gave: bytes written so far, and what the Cambridge or COLMAP writer needs.
struct RenderedFrames {
    bytes: u64,
    /// Each frame's colour PNG (Cambridge and COLMAP layouts; `None` for 7-Scenes, written already).
    pngs: Vec<Option<Vec<u8>>>,
    /// SfM points lifted from the training frames (Cambridge and COLMAP layouts).
    points: Vec<ScenePoint>,
}

/// Renders, develops and (7-Scenes) writes every frame. Frames run in parallel, and each
/// one's bytes depend only on its own inputs.
fn render_frames(out: &Path, config: &MakeSceneConfig, scene: &Scene, jobs: &[FrameJob], on_frame: &(dyn Fn() + Sync)) -> Result<RenderedFrames> {
    let tracer = raytrace::Tracer::new(scene);
    let rendered: Vec<Result<FrameOutput>> = jobs
        .par_iter()
        .map(|job| {
            let result = render_frame(out, config, &tracer, job);
            on_frame();
            result
        })
        .collect();
    let mut all = RenderedFrames { bytes: 0, pngs: Vec::new(), points: Vec::new() };
    for r in rendered {
        let r = r?;
        all.bytes += r.bytes;
        all.pngs.push(r.png);
        all.points.extend(r.points);
    }
    Ok(all)
}

/// One frame: traced, developed by the sensor model, encoded; written at once in the 7-Scenes
/// layout, kept for the writer in the Cambridge and COLMAP ones.
fn render_frame(out: &Path, config: &MakeSceneConfig, tracer: &raytrace::Tracer, job: &FrameJob) -> Result<FrameOutput> {
    let frame = &job.frame;
    let view = tracer.render(&frame.camera, config.samples);
    let noise_index = ((frame.sequence as u64) << 32) | frame.index as u64;
    let mut rng = stream_rng(config.seed, STREAM_NOISE, noise_index);
    let rgb = sensor::develop(&view.radiance, &frame.camera, frame.gain, job.white_balance, &config.sensor, &mut rng);
    let color_png = writer::encode_png_rgb(&rgb)?;
    Ok(match config.layout {
        OutputLayout::SevenScenes => {
            let depth_png = writer::encode_png_depth(&writer::depth_image(view.width, view.height, &view.depth))?;
            let f = SevenScenesFrame {
                sequence: frame.sequence,
                index: frame.index,
                c2w: frame.camera.c2w,
                color_png: &color_png,
                depth_png: Some(&depth_png),
            };
            FrameOutput { bytes: f.write(out)?, png: None, points: Vec::new() }
        }
        OutputLayout::Cambridge | OutputLayout::Colmap => {
            let points = if frame.split == Split::Train { lift_points(&view, &rgb, &frame.camera) } else { Vec::new() };
            FrameOutput { bytes: 0, png: Some(color_png), points }
        }
    })
}

/// The layout's own files: the split lists (7-Scenes), or the images, pose lists and NVM
/// reconstruction (Cambridge), or the images, sparse model and test list (COLMAP). Returns the
/// bytes written.
fn write_layout_files(out: &Path, config: &MakeSceneConfig, frames: &[GeneratedFrame], rendered: &RenderedFrames) -> Result<u64> {
    match config.layout {
        OutputLayout::SevenScenes => {
            let train: Vec<u32> = (1..=config.train_sequences).collect();
            let test: Vec<u32> = (config.train_sequences + 1..=config.train_sequences + config.test_sequences).collect();
            writer::write_split_files(out, &train, &test)?;
            Ok(0)
        }
        OutputLayout::Cambridge => {
            let cam_frames: Vec<CambridgeFrame> = frames
                .iter()
                .zip(&rendered.pngs)
                .map(|(f, png)| CambridgeFrame {
                    name: f.name.clone(),
                    split: f.split,
                    c2w: f.camera.c2w,
                    focal: f.camera.fx,
                    png: png.as_deref().unwrap_or_default(),
                })
                .collect();
            writer::write_cambridge(out, &cam_frames, &rendered.points)
        }
        OutputLayout::Colmap => {
            let colmap_frames: Vec<ColmapFrame> = frames
                .iter()
                .zip(&rendered.pngs)
                .map(|(f, png)| ColmapFrame {
                    name: f.name.clone(),
                    split: f.split,
                    camera: f.camera,
                    png: png.as_deref().unwrap_or_default(),
                })
                .collect();
            writer::write_colmap(out, &colmap_frames, &rendered.points)
        }
    }
}

/// The frame files this run wrote (relative names), so that an earlier run's others go.
fn written_files(layout: OutputLayout, frames: &[GeneratedFrame]) -> HashSet<String> {
    match layout {
        OutputLayout::SevenScenes => frames
            .iter()
            .flat_map(|f| {
                let stem = f.name.trim_end_matches(".color.png").to_string();
                [format!("{stem}.color.png"), format!("{stem}.depth.png"), format!("{stem}.pose.txt")]
            })
            .collect(),
        OutputLayout::Cambridge => frames.iter().map(|f| f.name.clone()).collect(),
        OutputLayout::Colmap => frames.iter().map(|f| format!("{}/{}", super::colmap::IMAGES_DIR, f.name)).collect(),
    }
}

/// Creates `out`, or checks that a non-empty `out` holds a procedural scene.
fn prepare_out(out: &Path) -> Result<()> {
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let mut entries = std::fs::read_dir(out).with_context(|| format!("reading {}", out.display()))?;
    if entries.next().is_some() && !out.join(SCENE_JSON).is_file() {
        bail!(
            "{}: refusing to write into a non-empty folder that holds no {SCENE_JSON} (not a procedural scene)",
            out.display()
        );
    }
    Ok(())
}

/// Removes what an earlier run into `out` left and this one did not write: frame files in
/// `seq*` folders and in `images/seq*` (then the folders if empty), and the other layouts'
/// index files.
fn remove_stale(out: &Path, layout: OutputLayout, written: &HashSet<String>) -> Result<()> {
    let model = super::colmap::MODEL_DIRS[0];
    let model_files = |ext: &str| ["cameras", "images", "points3D"].map(|f| format!("{model}/{f}.{ext}"));
    let index_files = |l: OutputLayout| -> Vec<String> {
        match l {
            OutputLayout::SevenScenes => vec![seven_scenes::TRAIN_SPLIT_FILE.into(), seven_scenes::TEST_SPLIT_FILE.into()],
            OutputLayout::Cambridge => {
                [super::cambridge::TRAIN_FILE, super::cambridge::TEST_FILE, super::cambridge::NVM_FILE].map(String::from).to_vec()
            }
            OutputLayout::Colmap => model_files("txt").into_iter().chain([super::colmap::TEST_LIST_FILE.to_string()]).collect(),
        }
    };
    // The other layouts' index files, and a binary copy of a model (`colmap model_converter`),
    // which would be read before the text model written now.
    let others = [OutputLayout::SevenScenes, OutputLayout::Cambridge, OutputLayout::Colmap].into_iter().filter(|&l| l != layout);
    for name in others.flat_map(index_files).chain(model_files("bin")) {
        let p = out.join(name);
        if p.is_file() {
            std::fs::remove_file(&p).with_context(|| format!("removing stale {}", p.display()))?;
        }
    }
    remove_stale_frames(out, "", written)?;
    let images = out.join(super::colmap::IMAGES_DIR);
    if images.is_dir() {
        remove_stale_frames(&images, &format!("{}/", super::colmap::IMAGES_DIR), written)?;
    }
    for dir in [images, out.join(model), out.join(super::colmap::MODEL_DIRS[1])] {
        if dir.is_dir() && std::fs::read_dir(&dir)?.next().is_none() {
            std::fs::remove_dir(&dir).with_context(|| format!("removing empty {}", dir.display()))?;
        }
    }
    Ok(())
}

/// Removes the `frame*` files of `dir`'s `seq*` folders that `written` (names relative to the
/// scene folder, `prefix` being `dir`'s) does not hold, then the folders left empty.
fn remove_stale_frames(dir: &Path, prefix: &str, written: &HashSet<String>) -> Result<()> {
    for entry in std::fs::read_dir(dir).with_context(|| format!("reading {}", dir.display()))? {
        let seq_dir = entry?.path();
        let Some(seq) = seq_dir.file_name().and_then(|n| n.to_str()).map(str::to_string) else { continue };
        if !seq_dir.is_dir() || !seq.starts_with("seq") {
            continue;
        }
        for file in std::fs::read_dir(&seq_dir).with_context(|| format!("reading {}", seq_dir.display()))? {
            let path = file?.path();
            let Some(name) = path.file_name().and_then(|n| n.to_str()) else { continue };
            if path.is_file() && name.starts_with("frame") && !written.contains(&format!("{prefix}{seq}/{name}")) {
                std::fs::remove_file(&path).with_context(|| format!("removing stale {}", path.display()))?;
            }
        }
        if std::fs::read_dir(&seq_dir)?.next().is_none() {
            std::fs::remove_dir(&seq_dir).with_context(|| format!("removing empty {}", seq_dir.display()))?;
        }
    }
    Ok(())
}

/// What rendering one frame leaves for the layout writer.
struct FrameOutput {
    /// Bytes already written (7-Scenes layout).
    bytes: u64,
    /// The colour PNG, kept for the Cambridge and COLMAP writers.
    png: Option<Vec<u8>>,
    /// SfM points lifted from the frame (Cambridge and COLMAP layouts, training frames).
    points: Vec<ScenePoint>,
}

/// World points from a grid of depth samples, coloured by the developed image (the Cambridge
/// and COLMAP layouts' stand-in for an SfM point cloud).
fn lift_points(view: &raytrace::View, rgb: &image::RgbImage, camera: &Camera) -> Vec<ScenePoint> {
    let mut out = Vec::new();
    let step = NVM_POINT_GRID as usize;
    let half = step / 2;
    for v in (half..view.height as usize).step_by(step) {
        for u in (half..view.width as usize).step_by(step) {
            let z = view.depth[v * view.width as usize + u] as f64;
            if z <= 0.0 {
                continue;
            }
            let x = (u as f64 + 0.5 - camera.cx) / camera.fx * z;
            let y = (v as f64 + 0.5 - camera.cy) / camera.fy * z;
            let p = camera.c2w.transform_point3(DVec3::new(x, y, z));
            out.push(ScenePoint { position: p, color: rgb.get_pixel(u as u32, v as u32).0 });
        }
    }
    out
}
