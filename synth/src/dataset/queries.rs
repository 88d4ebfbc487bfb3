//! Query photos: images of a known scene whose poses are what is being asked for (no ground
//! truth). They come as a list in hloc's `queries_with_intrinsics.txt` format, one image per
//! line with its COLMAP camera:
//!
//! ```text
//! # NAME MODEL WIDTH HEIGHT PARAMS[]
//! photos/IMG_0001.jpg PINHOLE 1440 1080 1210.5 1211.0 720 540
//! photos/IMG_0002.jpg SIMPLE_PINHOLE 1440 1080 1210.5 720 540
//! ```
//!
//! Names are paths relative to the list's folder. Cameras must be pinhole, as in a COLMAP
//! model ([`colmap::CameraModel::pinhole`]), and their intrinsics are scaled to the size of the
//! files on disk.

use std::collections::HashSet;
use std::path::Path;

use glam::DMat4;

use super::colmap;
use super::error::read_text;
use super::{DatasetError, Frame, Split};

/// Fields before a camera's parameters: name, model, width, height.
const LEADING_FIELDS: usize = 4;
/// The sequence a query in the list's own folder is reported under.
pub const ROOT_SEQUENCE: &str = "queries";

/// The queries of a list file, in its order, each as a [`Frame`] whose `camera` holds the
/// query's intrinsics at its file's size and, in place of a pose, the identity: a query has no
/// ground truth, and nothing may read one from it. `split` is [`Split::Test`].
pub fn read_queries(path: &Path) -> Result<Vec<Frame>, DatasetError> {
    let text = read_text(path)?;
    let root = path.parent().unwrap_or_else(|| Path::new("."));
    let mut names = HashSet::new();
    let mut out = Vec::new();
    for (i, raw) in text.lines().enumerate() {
        let line = raw.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let frame = query_line(root, line).map_err(|e| DatasetError::line(path, i + 1, e))?;
        if !names.insert(frame.name.clone()) {
            return Err(DatasetError::line(path, i + 1, format!("`{}` is listed twice", frame.name)));
        }
        out.push(frame);
    }
    if out.is_empty() {
        return Err(DatasetError::file(path, "lists no query image (`NAME MODEL WIDTH HEIGHT PARAMS[]` per line)"));
    }
    Ok(out)
}

/// One `NAME MODEL WIDTH HEIGHT PARAMS[]` line as a frame (the error is the problem alone).
fn query_line(root: &Path, line: &str) -> Result<Frame, String> {
    let t: Vec<&str> = line.split_whitespace().collect();
    if t.len() < LEADING_FIELDS {
        return Err(format!("expected `NAME MODEL WIDTH HEIGHT PARAMS[]`, found {} fields", t.len()));
    }
    let name = t[0];
    if super::leaves_folder(name) {
        return Err(format!("image name `{name}` leaves the list's folder"));
    }
    let intrinsics = colmap::pinhole_intrinsics(&colmap::parse_camera_fields(0, &t[1..])?)?;
    let image = root.join(name);
    let image_size = super::image_size(&image).map_err(|e| e.to_string())?;
    let intrinsics = colmap::scaled_to_file(intrinsics, image_size).map_err(|e| format!("{}: {e}", image.display()))?;
    let camera = intrinsics.camera(DMat4::IDENTITY);
    camera.validate()?;
    let sequence = name.rsplit_once('/').map_or(ROOT_SEQUENCE, |(folder, _)| folder).to_string();
    Ok(Frame { name: name.to_string(), sequence, split: Split::Test, image, image_size, camera, depth: None })
}
