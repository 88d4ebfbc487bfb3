//! The Cambridge Landmarks layout (Kendall et al., PoseNet, ICCV 2015).
//!
//! ```text
//! dataset_train.txt, dataset_test.txt   3 header lines, then `seqN/frameNNNNN.png X Y Z W P Q R`:
//!                                       XYZ the camera centre, WPQR a w-first quaternion of the
//!                                       world-to-camera rotation, so c2w = [R(q)^T | C]
//! reconstruction.nvm                    VisualSFM model: per image `<file.jpg> <focal> <qw qx qy qz>
//!                                       <cx cy cz> <radial> 0`, then the 3D points
//! seqN/frameNNNNN.png                   images (1920x1080 in the original)
//! ```
//!
//! The NVM names images `.jpg` where the pose lists name `.png`: they are matched by the name
//! without its extension. The focal length of an image is the NVM's, in pixels of the image on
//! disk. Images are resized as DSAC*, ACE and RAP do: height [`TARGET_HEIGHT`] (480), width
//! `ceil(480 * w / h)` (854 for 1920x1080; portrait images get width 480 instead); the focal
//! length is scaled per axis by the resize factors and the principal point is the centre of the
//! resized image.
//!
//! Frames that are left out (each reported in [`Dataset::skipped`] with its reason):
//! - a pose with a NaN or infinite value, or a zero-length quaternion: no usable pose;
//! - an image the NVM does not list: it has no focal length (DSAC*/ACE `setup_cambridge.py`
//!   iterate over the NVM's cameras, so such images never enter their sets);
//! - a world-to-camera translation `-R C` with a component above [`MAX_TRANSLATION`] (DSAC*/ACE:
//!   "Extremely large translation. Outlier?").
//!
//! Subsampling counts the pose lines of the file in order (every `train_stride`-th line from the
//! first), before any frame is left out, so a skipped outlier does not shift the others.

use std::collections::HashMap;
use std::path::Path;

use glam::{DMat3, DMat4, DVec3};

use super::error::read_text;
use super::{
    pose, Bounds, Dataset, DatasetError, Frame, Layout, LoadOptions, PoseChoice, PoseSource, ScenePoint, SkippedFrame,
    Split,
};

pub const TRAIN_FILE: &str = "dataset_train.txt";
pub const TEST_FILE: &str = "dataset_test.txt";
pub const NVM_FILE: &str = "reconstruction.nvm";
/// Header lines of the pose lists (`Visual Landmark Dataset V1`, the column names, a blank line);
/// DSAC*/ACE skip exactly 3.
pub const HEADER_LINES: usize = 3;
/// Image height after resizing (DSAC*/ACE `setup_cambridge.py` `target_height`; RAP's 854x480).
pub const TARGET_HEIGHT: u32 = 480;
/// Largest world-to-camera translation component accepted (DSAC*/ACE `setup_cambridge.py`).
pub const MAX_TRANSLATION: f64 = 10000.0;
/// RAP keeps every 2nd Cambridge training frame.
pub const DEFAULT_TRAIN_STRIDE: usize = 2;
/// Share of NVM points ignored at each end of each axis for [`Dataset::scene_bounds`].
pub const BOUNDS_QUANTILE: f64 = 0.01;
/// First line of an NVM file.
pub const NVM_HEADER: &str = "NVM_V3";
/// Numbers after the image name on a pose-list line.
const POSE_NUMBERS: usize = 7;
/// Fields of an NVM camera line: name, focal, 4 quaternion, 3 centre, radial, 0.
const NVM_CAMERA_FIELDS: usize = 11;
/// Leading fields of an NVM point line: X Y Z R G B and the number of measurements.
const NVM_POINT_FIELDS: usize = 7;

/// The pose-list file of `split`.
pub fn split_file(split: Split) -> &'static str {
    match split {
        Split::Train => TRAIN_FILE,
        Split::Test => TEST_FILE,
    }
}

/// The size an image of `width x height` is resized to (see the module docs).
pub fn target_size(width: u32, height: u32, target_height: u32) -> (u32, u32) {
    let aspect = height as f64 / width as f64;
    if aspect > 1.0 {
        (target_height, (target_height as f64 * aspect).ceil() as u32)
    } else {
        ((target_height as f64 / aspect).ceil() as u32, target_height)
    }
}

/// The name without its extension, with `/` separators: how pose lists and the NVM are matched.
pub fn stem_key(name: &str) -> String {
    let name = name.replace('\\', "/");
    match name.rsplit_once('.') {
        Some((stem, ext)) if !ext.contains('/') => stem.to_string(),
        _ => name,
    }
}

/// Loads a Cambridge Landmarks scene.
pub fn load(root: &Path, options: &LoadOptions) -> Result<Dataset, DatasetError> {
    check_options(options)?;
    let (train_stride, test_stride) = options.strides(Layout::Cambridge)?;
    let nvm = read_scene_nvm(root)?;
    let mut skipped = Vec::new();
    let train = split_frames(root, Split::Train, train_stride, &nvm, options.cambridge_height, &mut skipped)?;
    let test = split_frames(root, Split::Test, test_stride, &nvm, options.cambridge_height, &mut skipped)?;
    let positions: Vec<DVec3> = nvm.points.iter().map(|p| p.position).collect();
    Ok(Dataset {
        name: super::seven_scenes::scene_name(root),
        root: root.to_path_buf(),
        layout: Layout::Cambridge,
        pose_source: PoseSource::CambridgeSfm,
        train,
        test,
        train_stride,
        test_stride,
        scene_bounds: Bounds::robust(&positions, BOUNDS_QUANTILE),
        points: nvm.points,
        procedural: None,
        skipped,
    })
}

/// Refuses the options that do not apply to this layout or that no image can take.
fn check_options(options: &LoadOptions) -> Result<(), DatasetError> {
    if options.poses == PoseChoice::Pgt {
        return Err(DatasetError::Options(
            "--poses pgt applies to 7-Scenes-layout scenes; Cambridge Landmarks poses come from dataset_{train,test}.txt".into(),
        ));
    }
    if options.cambridge_height == 0 || options.cambridge_height > splat::camera::MAX_IMAGE_SIDE {
        return Err(DatasetError::Options(format!(
            "--cambridge-height {} is outside 1..={}",
            options.cambridge_height,
            splat::camera::MAX_IMAGE_SIDE
        )));
    }
    Ok(())
}

/// The scene's `reconstruction.nvm`, which every frame needs for its focal length.
fn read_scene_nvm(root: &Path) -> Result<Nvm, DatasetError> {
    let nvm_path = root.join(NVM_FILE);
    if !nvm_path.is_file() {
        return Err(DatasetError::file(
            &nvm_path,
            "missing: Cambridge Landmarks focal lengths come from the scene's reconstruction.nvm",
        ));
    }
    read_nvm(&nvm_path)
}

/// The frames of every `stride`-th line of `split`'s pose list; the lines left out go to
/// `skipped` with their reasons.
fn split_frames(
    root: &Path,
    split: Split,
    stride: usize,
    nvm: &Nvm,
    target_height: u32,
    skipped: &mut Vec<SkippedFrame>,
) -> Result<Vec<Frame>, DatasetError> {
    let list = root.join(split_file(split));
    let mut frames = Vec::new();
    for line in read_pose_list(&list)?.into_iter().step_by(stride) {
        match frame(root, split, &line, nvm, target_height, &list)? {
            Ok(f) => frames.push(f),
            Err(reason) => skipped.push(SkippedFrame { name: line.name.clone(), split, reason }),
        }
    }
    Ok(frames)
}

/// The frame of one pose line: `Ok(Err(reason))` when it is skipped.
fn frame(
    root: &Path,
    split: Split,
    line: &PoseLine,
    nvm: &Nvm,
    target_height: u32,
    list: &Path,
) -> Result<Result<Frame, String>, DatasetError> {
    let (r_w2c, centre) = match world_to_camera(line, list) {
        Ok(pose) => pose,
        Err(reason) => return Ok(Err(reason)),
    };
    let Some(cam) = nvm.camera(&line.name) else {
        return Ok(Err(format!("not in {NVM_FILE}, so it has no focal length")));
    };
    let image = root.join(&line.name);
    let image_size = super::image_size(&image)?;
    let c2w = pose::c2w_from_w2c_rotation_and_centre(r_w2c, centre);
    let camera = resized_camera(c2w, cam.focal, image_size, target_height);
    camera.validate().map_err(|e| DatasetError::line(list, line.line, format!("{}: {e}", line.name)))?;
    let sequence = line.name.split('/').next().unwrap_or_default().to_string();
    Ok(Ok(Frame { name: line.name.clone(), sequence, split, image, image_size, camera, depth: None }))
}

/// A pose line's world-to-camera rotation and camera centre, or why the frame has no usable
/// pose (a non-finite value, a zero quaternion, an outlier translation).
fn world_to_camera(line: &PoseLine, list: &Path) -> Result<(DMat3, DVec3), String> {
    let v = line.values;
    if v.iter().any(|x| !x.is_finite()) {
        return Err(format!("{}: line {}: the pose holds a non-finite value", list.display(), line.line));
    }
    let centre = DVec3::new(v[0], v[1], v[2]);
    let r_w2c = pose::quat_wxyz_to_mat3([v[3], v[4], v[5], v[6]])
        .map_err(|e| format!("{}: line {}: {e}", list.display(), line.line))?;
    let t_w2c = -(r_w2c * centre);
    if t_w2c.abs().max_element() > MAX_TRANSLATION {
        return Err(format!("world-to-camera translation {t_w2c:?} exceeds {MAX_TRANSLATION} (outlier, as DSAC*/ACE skip)"));
    }
    Ok((r_w2c, centre))
}

/// The camera of an image of `image_size` resized to [`target_size`]: the NVM's focal length
/// (in pixels of the image on disk) scaled per axis, the principal point at the resized
/// image's centre.
fn resized_camera(c2w: DMat4, focal: f64, image_size: (u32, u32), target_height: u32) -> splat::camera::Camera {
    let (tw, th) = target_size(image_size.0, image_size.1, target_height);
    splat::camera::Camera {
        c2w,
        fx: focal * tw as f64 / image_size.0 as f64,
        fy: focal * th as f64 / image_size.1 as f64,
        cx: tw as f64 / 2.0,
        cy: th as f64 / 2.0,
        width: tw,
        height: th,
    }
}

/// One line of a pose list.
#[derive(Clone, Debug, PartialEq)]
pub struct PoseLine {
    /// 1-based line number in the file.
    pub line: usize,
    pub name: String,
    /// X Y Z W P Q R.
    pub values: [f64; POSE_NUMBERS],
}

/// Reads `dataset_{train,test}.txt`: skips [`HEADER_LINES`], then one `IMAGE X Y Z W P Q R`
/// per non-empty line. Values are not checked for finiteness here (the loader skips such frames).
pub fn read_pose_list(path: &Path) -> Result<Vec<PoseLine>, DatasetError> {
    let text = read_text(path)?;
    let lines: Vec<&str> = text.lines().collect();
    if lines.len() < HEADER_LINES {
        return Err(DatasetError::file(
            path,
            format!("shorter than the {HEADER_LINES} header lines of a Cambridge pose list"),
        ));
    }
    let mut out = Vec::new();
    for (i, raw) in lines.iter().enumerate().skip(HEADER_LINES) {
        let line = raw.trim();
        if line.is_empty() {
            continue;
        }
        let err = |p: String| DatasetError::line(path, i + 1, p);
        let tokens: Vec<&str> = line.split_whitespace().collect();
        if tokens[0].parse::<f64>().is_ok() {
            return Err(err(format!(
                "expected `IMAGE X Y Z W P Q R` (an image name, then {POSE_NUMBERS} numbers), the line starts with the number `{}`",
                tokens[0]
            )));
        }
        if tokens.len() != POSE_NUMBERS + 1 {
            return Err(err(format!(
                "expected `IMAGE X Y Z W P Q R` (an image name, then {POSE_NUMBERS} numbers), found {} numbers after the name",
                tokens.len() - 1
            )));
        }
        let mut values = [0.0; POSE_NUMBERS];
        for (k, t) in tokens[1..].iter().enumerate() {
            values[k] = t.parse().map_err(|_| err(format!("`{t}` is not a number")))?;
        }
        if super::leaves_folder(tokens[0]) {
            return Err(err(format!("image name `{}` leaves the scene folder", tokens[0])));
        }
        out.push(PoseLine { line: i + 1, name: tokens[0].to_string(), values });
    }
    Ok(out)
}

/// One camera of an NVM model.
#[derive(Clone, Debug, PartialEq)]
pub struct NvmCamera {
    pub name: String,
    /// Focal length in pixels of the image on disk.
    pub focal: f64,
    /// World-to-camera rotation, w first.
    pub q_wxyz: [f64; 4],
    pub centre: DVec3,
}

/// The first model of an NVM file.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Nvm {
    pub cameras: Vec<NvmCamera>,
    pub points: Vec<ScenePoint>,
    by_stem: HashMap<String, usize>,
}

impl Nvm {
    /// The camera of an image, matched by name without extension.
    pub fn camera(&self, image_name: &str) -> Option<&NvmCamera> {
        self.by_stem.get(&stem_key(image_name)).map(|&i| &self.cameras[i])
    }
}

/// Reads the first model of an NVM_V3 file: its cameras and its points (position and colour).
pub fn read_nvm(path: &Path) -> Result<Nvm, DatasetError> {
    let text = read_text(path)?;
    let mut lines = text.lines().enumerate().map(|(i, l)| (i + 1, l.trim()));
    match lines.next() {
        Some((_, first)) if first.starts_with(NVM_HEADER) => {}
        _ => {
            return Err(DatasetError::file(
                path,
                format!("not an NVM file: the first line must start with {NVM_HEADER}"),
            ))
        }
    }
    let mut content = lines.filter(|(_, l)| !l.is_empty());
    let total_lines = text.lines().count();
    let n_cams = nvm_count(path, content.next(), "cameras", total_lines)?;
    let mut nvm = Nvm { cameras: Vec::with_capacity(n_cams), ..Default::default() };
    for _ in 0..n_cams {
        let (n, l) =
            content.next().ok_or_else(|| DatasetError::file(path, format!("ends before its {n_cams} cameras")))?;
        let camera = parse_nvm_camera(path, n, l)?;
        nvm.by_stem.insert(stem_key(&camera.name), nvm.cameras.len());
        nvm.cameras.push(camera);
    }
    let n_points = nvm_count(path, content.next(), "points", total_lines)?;
    nvm.points.reserve(n_points);
    for _ in 0..n_points {
        let (n, l) =
            content.next().ok_or_else(|| DatasetError::file(path, format!("ends before its {n_points} points")))?;
        nvm.points.push(parse_nvm_point(path, n, l)?);
    }
    Ok(nvm)
}

/// A section's count line (`(line number, text)`; none: the file ends, 0 items). A count
/// beyond the file's line count is refused before anything is reserved for it.
fn nvm_count(path: &Path, item: Option<(usize, &str)>, what: &str, total_lines: usize) -> Result<usize, DatasetError> {
    let Some((n, l)) = item else { return Ok(0) };
    let c: usize =
        l.parse().map_err(|_| DatasetError::line(path, n, format!("expected the number of {what}, found `{l}`")))?;
    if c > total_lines {
        return Err(DatasetError::line(path, n, format!("claims {c} {what}, but the file has only {total_lines} lines")));
    }
    Ok(c)
}

/// One camera line, `<file> <focal> <qw qx qy qz> <cx cy cz> <radial> 0` (line `n` of `path`).
fn parse_nvm_camera(path: &Path, n: usize, line: &str) -> Result<NvmCamera, DatasetError> {
    let t: Vec<&str> = line.split_whitespace().collect();
    if t.len() < NVM_CAMERA_FIELDS - 1 {
        return Err(DatasetError::line(
            path,
            n,
            format!("expected `<file> <focal> <qw qx qy qz> <cx cy cz> <radial> 0`, found {} fields", t.len()),
        ));
    }
    let num = |k: usize| -> Result<f64, DatasetError> {
        t[k].parse::<f64>()
            .ok()
            .filter(|v| v.is_finite())
            .ok_or_else(|| DatasetError::line(path, n, format!("field {} `{}` is not a finite number", k + 1, t[k])))
    };
    let focal = num(1)?;
    if focal <= 0.0 {
        return Err(DatasetError::line(path, n, format!("focal length {focal} of {} must be positive", t[0])));
    }
    Ok(NvmCamera {
        name: t[0].to_string(),
        focal,
        q_wxyz: [num(2)?, num(3)?, num(4)?, num(5)?],
        centre: DVec3::new(num(6)?, num(7)?, num(8)?),
    })
}

/// One point line, `X Y Z R G B <measurements> ...` (line `n` of `path`).
fn parse_nvm_point(path: &Path, n: usize, line: &str) -> Result<ScenePoint, DatasetError> {
    let t: Vec<&str> = line.split_whitespace().collect();
    if t.len() < NVM_POINT_FIELDS {
        return Err(DatasetError::line(
            path,
            n,
            format!("expected `X Y Z R G B <measurements> ...`, found {} fields", t.len()),
        ));
    }
    let mut xyz = [0.0; 3];
    for k in 0..3 {
        xyz[k] = t[k].parse::<f64>().ok().filter(|v| v.is_finite()).ok_or_else(|| {
            DatasetError::line(path, n, format!("point coordinate `{}` is not a finite number", t[k]))
        })?;
    }
    let mut color = [0u8; 3];
    for k in 0..3 {
        color[k] = t[3 + k]
            .parse::<u8>()
            .map_err(|_| DatasetError::line(path, n, format!("point colour `{}` is not 0..=255", t[3 + k])))?;
    }
    Ok(ScenePoint { position: DVec3::from_array(xyz), color })
}
