//! `poses.json` (DESIGN.md, "Files"): estimated camera poses, optionally with their ground truth
//! and errors, as `trainer eval` writes them and `refine` reads and rewrites them.
//!
//! ```json
//! {"convention": "opencv_c2w",
//!  "poses": [{"name": "seq-03/frame-000000.color.png",
//!             "c2w": [[r00, r01, r02, tx], [..], [..], [0, 0, 0, 1]],
//!             "gt_c2w": [[..]], "t_err_cm": 1.2, "r_err_deg": 0.4, "note": ".."}]}
//! ```
//!
//! Matrices are 4x4 row-major camera-to-world (OpenCV axes), the translation is the camera
//! centre in world metres. Errors follow DESIGN.md: translation `||t_est - t_gt||` in cm,
//! rotation `acos((trace(R_est^T R_gt) - 1) / 2)` in degrees with the argument clamped.
//! [`read_poses`] checks every entry and names the file, the entry and what is wrong;
//! [`write_poses`] checks the same and writes atomically (temporary name, fsync, rename).

use std::collections::HashMap;
use std::path::Path;

use glam::{DMat3, DMat4, DVec4};
use serde::{Deserialize, Serialize};
use splat::camera::{mat4_from_rows, mat4_to_rows};
use thiserror::Error;

/// The only pose convention this project writes and reads.
pub const CONVENTION: &str = "opencv_c2w";
/// Largest |R^T R - I| entry accepted for a rotation. Looser than `splat::camera`'s 1e-4: a
/// network's pose written with 6 to 7 significant digits (f32) is still a rotation.
pub const ROTATION_TOLERANCE: f64 = 1e-3;
/// Largest |last row - [0, 0, 0, 1]| entry accepted.
pub const LAST_ROW_TOLERANCE: f64 = 1e-9;

#[derive(Debug, Error)]
pub enum PosesError {
    #[error("{path}: {cause}")]
    Io { path: String, cause: std::io::Error },
    #[error("{path}: not a poses file (malformed JSON): {message}")]
    Json { path: String, message: String },
    #[error("{path}: convention is {found:?}, expected \"{CONVENTION}\" (4x4 row-major OpenCV camera-to-world)")]
    Convention { path: String, found: String },
    #[error("{path}: pose {index} ({name}): {problem}")]
    Entry { path: String, index: usize, name: String, problem: String },
    #[error("{path}: pose {second} has the name {name:?} of pose {first}: names must be unique")]
    Duplicate { path: String, name: String, first: usize, second: usize },
    #[error("writing {path}: {message}")]
    Write { path: String, message: String },
}

/// One estimated pose.
#[derive(Clone, Debug, PartialEq)]
pub struct PoseEntry {
    /// Frame name as the dataset spells it (`seq-03/frame-000000.color.png`).
    pub name: String,
    /// Estimated camera-to-world.
    pub c2w: DMat4,
    /// Ground-truth camera-to-world where known.
    pub gt_c2w: Option<DMat4>,
    pub t_err_cm: Option<f64>,
    pub r_err_deg: Option<f64>,
    /// Free text, e.g. why `refine` kept the initial pose.
    pub note: Option<String>,
}

impl PoseEntry {
    pub fn new(name: impl Into<String>, c2w: DMat4) -> Self {
        PoseEntry { name: name.into(), c2w, gt_c2w: None, t_err_cm: None, r_err_deg: None, note: None }
    }
}

/// A whole `poses.json`.
#[derive(Clone, Debug, PartialEq)]
pub struct PosesFile {
    pub convention: String,
    pub poses: Vec<PoseEntry>,
}

impl Default for PosesFile {
    fn default() -> Self {
        PosesFile { convention: CONVENTION.into(), poses: vec![] }
    }
}

#[derive(Serialize, Deserialize)]
struct FileJson {
    convention: String,
    poses: Vec<EntryJson>,
}

#[derive(Serialize, Deserialize)]
struct EntryJson {
    name: String,
    /// `Option` elements so that `null` (what JavaScript writes for NaN) reads as non-finite.
    c2w: Vec<Vec<Option<f64>>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    gt_c2w: Option<Vec<Vec<Option<f64>>>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    t_err_cm: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    r_err_deg: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    note: Option<String>,
}

/// A 4x4 row-major matrix from JSON rows, or what is wrong with it.
fn matrix(field: &str, rows: &[Vec<Option<f64>>]) -> Result<DMat4, String> {
    if rows.len() != 4 || rows.iter().any(|r| r.len() != 4) {
        let shape: Vec<usize> = rows.iter().map(|r| r.len()).collect();
        return Err(format!("{field} must be 4 rows of 4 numbers, got rows of lengths {shape:?}"));
    }
    let mut m = [[0.0f64; 4]; 4];
    for (r, row) in rows.iter().enumerate() {
        for (c, v) in row.iter().enumerate() {
            match v {
                Some(x) if x.is_finite() => m[r][c] = *x,
                _ => return Err(format!("{field}[{r}][{c}] is not a finite number ({v:?})")),
            }
        }
    }
    let m = mat4_from_rows(&m);
    check_pose(field, &m)?;
    Ok(m)
}

/// Checks that `m` is finite, has last row `[0, 0, 0, 1]` and a rotation block.
pub fn check_pose(field: &str, m: &DMat4) -> Result<(), String> {
    if m.to_cols_array().iter().any(|v| !v.is_finite()) {
        return Err(format!("{field} holds a non-finite value"));
    }
    let row3 = m.row(3);
    if (row3 - DVec4::new(0.0, 0.0, 0.0, 1.0)).abs().max_element() > LAST_ROW_TOLERANCE {
        return Err(format!("{field} last row is {:?}, expected [0, 0, 0, 1]", row3.to_array()));
    }
    let r = DMat3::from_mat4(*m);
    let err = (r.transpose() * r - DMat3::IDENTITY).to_cols_array().iter().fold(0.0f64, |a, v| a.max(v.abs()));
    let det = r.determinant();
    if err > ROTATION_TOLERANCE || det <= 0.0 {
        return Err(format!(
            "{field} is not a rotation: max |R^T R - I| = {err:.2e} (tolerance {ROTATION_TOLERANCE:.0e}), det = {det:.6}"
        ));
    }
    Ok(())
}

fn entry_error(path: &str, index: usize, name: &str, problem: String) -> PosesError {
    PosesError::Entry { path: path.into(), index, name: name.into(), problem }
}

/// serde_json's message, plus a plain reason when the file holds NaN / Infinity tokens (which
/// Python's `json.dump` writes and JSON does not have).
fn json_message(text: &str, e: &serde_json::Error) -> String {
    let line = text.lines().nth(e.line().saturating_sub(1)).unwrap_or("");
    let at = line.get(e.column().saturating_sub(1)..).unwrap_or("");
    let at = at.trim_start_matches('-');
    if at.starts_with("NaN") || at.starts_with("Infinity") {
        format!("{e}: a non-finite number (NaN / Infinity is not JSON and not a pose)")
    } else {
        e.to_string()
    }
}

/// Parses `poses.json` text; `path` names the file in errors.
pub fn parse_poses(text: &str, path: &str) -> Result<PosesFile, PosesError> {
    let raw: FileJson =
        serde_json::from_str(text).map_err(|e| PosesError::Json { path: path.into(), message: json_message(text, &e) })?;
    if raw.convention != CONVENTION {
        return Err(PosesError::Convention { path: path.into(), found: raw.convention });
    }
    let mut seen: HashMap<String, usize> = HashMap::new();
    let mut poses = Vec::with_capacity(raw.poses.len());
    for (index, e) in raw.poses.into_iter().enumerate() {
        if e.name.is_empty() {
            return Err(entry_error(path, index, "", "the name is empty".into()));
        }
        if let Some(&first) = seen.get(&e.name) {
            return Err(PosesError::Duplicate { path: path.into(), name: e.name, first, second: index });
        }
        seen.insert(e.name.clone(), index);
        let c2w = matrix("c2w", &e.c2w).map_err(|p| entry_error(path, index, &e.name, p))?;
        let gt_c2w = match &e.gt_c2w {
            None => None,
            Some(rows) => Some(matrix("gt_c2w", rows).map_err(|p| entry_error(path, index, &e.name, p))?),
        };
        for (field, v) in [("t_err_cm", e.t_err_cm), ("r_err_deg", e.r_err_deg)] {
            if let Some(v) = v {
                if !(v.is_finite() && v >= 0.0) {
                    return Err(entry_error(path, index, &e.name, format!("{field} = {v} must be a non-negative number")));
                }
            }
        }
        poses.push(PoseEntry { name: e.name, c2w, gt_c2w, t_err_cm: e.t_err_cm, r_err_deg: e.r_err_deg, note: e.note });
    }
    Ok(PosesFile { convention: raw.convention, poses })
}

/// Reads and checks a `poses.json`.
pub fn read_poses(path: &Path) -> Result<PosesFile, PosesError> {
    let shown = path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|source| PosesError::Io { path: shown.clone(), cause: source })?;
    parse_poses(&text, &shown)
}

fn rows_json(m: &DMat4) -> Vec<Vec<Option<f64>>> {
    mat4_to_rows(m).iter().map(|r| r.iter().map(|v| Some(*v)).collect()).collect()
}

/// The JSON text of `poses` (checked as [`read_poses`] checks; pretty-printed).
pub fn poses_to_string(poses: &PosesFile, path: &str) -> Result<String, PosesError> {
    if poses.convention != CONVENTION {
        return Err(PosesError::Convention { path: path.into(), found: poses.convention.clone() });
    }
    let mut seen: HashMap<&str, usize> = HashMap::new();
    let mut entries = Vec::with_capacity(poses.poses.len());
    for (index, p) in poses.poses.iter().enumerate() {
        if let Some(&first) = seen.get(p.name.as_str()) {
            return Err(PosesError::Duplicate { path: path.into(), name: p.name.clone(), first, second: index });
        }
        seen.insert(&p.name, index);
        check_pose("c2w", &p.c2w).map_err(|e| entry_error(path, index, &p.name, e))?;
        if let Some(gt) = &p.gt_c2w {
            check_pose("gt_c2w", gt).map_err(|e| entry_error(path, index, &p.name, e))?;
        }
        for (field, v) in [("t_err_cm", p.t_err_cm), ("r_err_deg", p.r_err_deg)] {
            if v.is_some_and(|v| !v.is_finite()) {
                return Err(entry_error(path, index, &p.name, format!("{field} is not finite")));
            }
        }
        entries.push(EntryJson {
            name: p.name.clone(),
            c2w: rows_json(&p.c2w),
            gt_c2w: p.gt_c2w.as_ref().map(rows_json),
            t_err_cm: p.t_err_cm,
            r_err_deg: p.r_err_deg,
            note: p.note.clone(),
        });
    }
    let file = FileJson { convention: poses.convention.clone(), poses: entries };
    serde_json::to_string_pretty(&file).map_err(|e| PosesError::Write { path: path.into(), message: e.to_string() })
}

/// Writes `poses` atomically (temporary name, fsync, rename): a failure leaves no file and an
/// earlier file at `path` intact.
pub fn write_poses(path: &Path, poses: &PosesFile) -> Result<(), PosesError> {
    let shown = path.display().to_string();
    let text = poses_to_string(poses, &shown)?;
    splat::output::write_atomic(path, |tmp| {
        std::fs::write(tmp, text.as_bytes())?;
        Ok(())
    })
    .map_err(|e| PosesError::Write { path: shown, message: format!("{e:#}") })
}

/// Translation error in cm and rotation error in degrees of `est` against `gt` (DESIGN.md).
pub fn pose_error(est: &DMat4, gt: &DMat4) -> (f64, f64) {
    let t_cm = (est.w_axis.truncate() - gt.w_axis.truncate()).length() * 100.0;
    let (re, rg) = (DMat3::from_mat4(*est), DMat3::from_mat4(*gt));
    let m = re.transpose() * rg;
    let trace = m.x_axis.x + m.y_axis.y + m.z_axis.z;
    let r_deg = ((trace - 1.0) / 2.0).clamp(-1.0, 1.0).acos().to_degrees();
    (t_cm, r_deg)
}

/// Medians and recall at the DESIGN.md thresholds.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ErrorSummary {
    pub n: usize,
    /// NaN when `n == 0`.
    pub median_t_cm: f64,
    pub median_r_deg: f64,
    /// Fractions in [0, 1]; a frame counts when both its errors are within the threshold.
    pub within_2cm_2deg: f64,
    pub within_5cm_5deg: f64,
    pub within_10cm_10deg: f64,
}

/// Median of `v` (mean of the two middle values for an even count; NaN when empty).
pub fn median(v: &[f64]) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    let n = s.len();
    if n % 2 == 1 {
        s[n / 2]
    } else {
        0.5 * (s[n / 2 - 1] + s[n / 2])
    }
}

/// Summary of `(t_cm, r_deg)` errors.
pub fn summarize(errors: &[(f64, f64)]) -> ErrorSummary {
    let n = errors.len();
    let ts: Vec<f64> = errors.iter().map(|e| e.0).collect();
    let rs: Vec<f64> = errors.iter().map(|e| e.1).collect();
    let within = |cm: f64, deg: f64| {
        if n == 0 {
            0.0
        } else {
            errors.iter().filter(|(t, r)| *t <= cm && *r <= deg).count() as f64 / n as f64
        }
    };
    ErrorSummary {
        n,
        median_t_cm: median(&ts),
        median_r_deg: median(&rs),
        within_2cm_2deg: within(2.0, 2.0),
        within_5cm_5deg: within(5.0, 5.0),
        within_10cm_10deg: within(10.0, 10.0),
    }
}

impl PosesFile {
    /// Sets `t_err_cm` / `r_err_deg` of every entry with a `gt_c2w` (others are left alone).
    pub fn fill_errors(&mut self) {
        for p in &mut self.poses {
            if let Some(gt) = &p.gt_c2w {
                let (t, r) = pose_error(&p.c2w, gt);
                p.t_err_cm = Some(t);
                p.r_err_deg = Some(r);
            }
        }
    }

    /// `(t_cm, r_deg)` of every entry with a ground truth (computed from it), or else with
    /// both errors stored; entries with neither are skipped.
    pub fn errors(&self) -> Vec<(f64, f64)> {
        self.poses
            .iter()
            .filter_map(|p| match (&p.gt_c2w, p.t_err_cm, p.r_err_deg) {
                (Some(gt), _, _) => Some(pose_error(&p.c2w, gt)),
                (None, Some(t), Some(r)) => Some((t, r)),
                _ => None,
            })
            .collect()
    }

    /// The entry named `name`.
    pub fn get(&self, name: &str) -> Option<&PoseEntry> {
        self.poses.iter().find(|p| p.name == name)
    }
}

/// A markdown table, one row per method:
/// `| method | n | median cm | median deg | 2cm/2deg | 5cm/5deg | 10cm/10deg |` (recall in %).
pub fn format_table(rows: &[(&str, &ErrorSummary)]) -> String {
    let mut s = String::from("| method | n | median cm | median deg | 2cm/2deg | 5cm/5deg | 10cm/10deg |\n");
    s.push_str("|---|---|---|---|---|---|---|\n");
    for (name, e) in rows {
        s.push_str(&format!(
            "| {name} | {} | {:.3} | {:.3} | {:.1}% | {:.1}% | {:.1}% |\n",
            e.n,
            e.median_t_cm,
            e.median_r_deg,
            100.0 * e.within_2cm_2deg,
            100.0 * e.within_5cm_5deg,
            100.0 * e.within_10cm_10deg
        ));
    }
    s
}
