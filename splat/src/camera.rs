//! Pinhole cameras in the OpenCV convention and the camera JSON file of DESIGN.md.
//!
//! Camera frame: x right, y down, z forward. Pose is camera-to-world `[R | t]` with `t` the
//! camera centre in world metres. Pixel `(u, v)` has its centre at `(u + 0.5, v + 0.5)` in the
//! coordinates that K maps to (gsplat's convention).

use std::path::Path;

use glam::{DMat3, DMat4, DVec3};
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// Largest image side a camera may ask for; bounds allocations from untrusted camera files.
pub const MAX_IMAGE_SIDE: u32 = 16384;
/// How far `R^T R` may be from identity (max abs entry) for a pose to count as a rotation.
pub const ROTATION_TOLERANCE: f64 = 1e-4;

#[derive(Debug, Error)]
pub enum CameraError {
    #[error("{path}: {cause}")]
    Io { path: String, cause: std::io::Error },
    #[error("{path}: not a camera file (an object with c2w, fx, fy, cx, cy, width, height, or a list of them): {cause}")]
    Json { path: String, cause: serde_json::Error },
    #[error("{path}: camera {index}{name}: {problem}")]
    Invalid { path: String, index: usize, name: String, problem: String },
    #[error("{path}: the file holds no camera")]
    Empty { path: String },
}

/// A pinhole camera: intrinsics in pixels of the image actually rendered, and its pose.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Camera {
    /// Camera-to-world transform (OpenCV axes).
    pub c2w: DMat4,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    pub width: u32,
    pub height: u32,
}

impl Camera {
    /// World-to-camera transform (the "viewmat" of gsplat).
    pub fn w2c(&self) -> DMat4 {
        let r = DMat3::from_mat4(self.c2w);
        let t = self.c2w.w_axis.truncate();
        let rt = r.transpose();
        DMat4::from_cols(
            rt.x_axis.extend(0.0),
            rt.y_axis.extend(0.0),
            rt.z_axis.extend(0.0),
            (-(rt * t)).extend(1.0),
        )
    }

    /// Camera centre in world coordinates.
    pub fn centre(&self) -> DVec3 {
        self.c2w.w_axis.truncate()
    }

    /// The same camera for an image resized to `width x height` (intrinsics rescaled).
    pub fn resized(&self, width: u32, height: u32) -> Camera {
        let sx = width as f64 / self.width as f64;
        let sy = height as f64 / self.height as f64;
        Camera {
            fx: self.fx * sx,
            fy: self.fy * sy,
            cx: self.cx * sx,
            cy: self.cy * sy,
            width,
            height,
            ..*self
        }
    }

    /// Checks finiteness, positive focal lengths, image size and that R is a rotation.
    pub fn validate(&self) -> Result<(), String> {
        let m = self.c2w.to_cols_array();
        if m.iter().any(|v| !v.is_finite()) {
            return Err("c2w holds a non-finite value".into());
        }
        let row3 = self.c2w.row(3);
        if (row3 - glam::DVec4::new(0.0, 0.0, 0.0, 1.0)).abs().max_element() > 1e-9 {
            return Err(format!("c2w last row is {row3:?}, expected [0, 0, 0, 1]"));
        }
        let r = DMat3::from_mat4(self.c2w);
        let rtr = r.transpose() * r - DMat3::IDENTITY;
        let err = rtr.to_cols_array().iter().fold(0.0f64, |a, v| a.max(v.abs()));
        if err > ROTATION_TOLERANCE || r.determinant() < 0.0 {
            return Err(format!(
                "c2w rotation is not a rotation (|R^T R - I| = {err:.2e}, det = {:.6})",
                r.determinant()
            ));
        }
        for (name, v) in [("fx", self.fx), ("fy", self.fy)] {
            if !(v.is_finite() && v > 0.0) {
                return Err(format!("{name} = {v} must be a positive number"));
            }
        }
        for (name, v) in [("cx", self.cx), ("cy", self.cy)] {
            if !v.is_finite() {
                return Err(format!("{name} = {v} must be finite"));
            }
        }
        if self.width == 0 || self.height == 0 || self.width > MAX_IMAGE_SIDE || self.height > MAX_IMAGE_SIDE {
            return Err(format!(
                "image size {}x{} is outside 1..={MAX_IMAGE_SIDE}",
                self.width, self.height
            ));
        }
        Ok(())
    }
}

/// A camera in the JSON form the project's files share (camera files, shard `KEY.json`,
/// `synth info --json`): row-major camera-to-world, pinhole intrinsics, image size.
#[derive(Clone, Copy, Debug, Serialize, Deserialize, PartialEq)]
pub struct CameraJson {
    /// Camera-to-world, row-major 4x4 (OpenCV axes; translation = camera centre, metres).
    pub c2w: [[f64; 4]; 4],
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    pub width: u32,
    pub height: u32,
}

impl CameraJson {
    pub fn camera(&self) -> Camera {
        Camera { c2w: mat4_from_rows(&self.c2w), fx: self.fx, fy: self.fy, cx: self.cx, cy: self.cy, width: self.width, height: self.height }
    }
}

impl From<&Camera> for CameraJson {
    fn from(c: &Camera) -> Self {
        CameraJson { c2w: mat4_to_rows(&c.c2w), fx: c.fx, fy: c.fy, cx: c.cx, cy: c.cy, width: c.width, height: c.height }
    }
}

/// One camera as stored in a camera JSON file (DESIGN.md, "Files"): [`CameraJson`] and an
/// optional name.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct CameraRecord {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub name: Option<String>,
    #[serde(flatten)]
    pub pinhole: CameraJson,
}

impl CameraRecord {
    pub fn camera(&self) -> Camera {
        self.pinhole.camera()
    }

    pub fn from_camera(camera: &Camera, name: Option<String>) -> Self {
        CameraRecord { name, pinhole: camera.into() }
    }
}

/// Reads a camera file: one camera object or a list of them. Every camera is validated.
pub fn read_cameras(path: &Path) -> Result<Vec<CameraRecord>, CameraError> {
    let p = path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|source| CameraError::Io { path: p.clone(), cause: source })?;
    parse_cameras(&text, &p)
}

/// Parses camera JSON text; `path` names the source in errors.
pub fn parse_cameras(text: &str, path: &str) -> Result<Vec<CameraRecord>, CameraError> {
    // Parse as a generic value first so that the error for a bad single object is the
    // object's own error, not serde's "did not match any variant".
    let value: serde_json::Value =
        serde_json::from_str(text).map_err(|source| CameraError::Json { path: path.into(), cause: source })?;
    let records = match value {
        serde_json::Value::Array(_) => serde_json::from_value::<Vec<CameraRecord>>(value),
        _ => serde_json::from_value::<CameraRecord>(value).map(|c| vec![c]),
    }
    .map_err(|source| CameraError::Json { path: path.into(), cause: source })?;
    if records.is_empty() {
        return Err(CameraError::Empty { path: path.into() });
    }
    for (index, r) in records.iter().enumerate() {
        r.camera().validate().map_err(|problem| CameraError::Invalid {
            path: path.into(),
            index,
            name: r.name.as_ref().map(|n| format!(" ({n})")).unwrap_or_default(),
            problem,
        })?;
    }
    Ok(records)
}

/// Row-major rows to a glam (column-major) matrix.
pub fn mat4_from_rows(rows: &[[f64; 4]; 4]) -> DMat4 {
    DMat4::from_cols_array_2d(rows).transpose()
}

/// A glam matrix to row-major rows.
pub fn mat4_to_rows(m: &DMat4) -> [[f64; 4]; 4] {
    m.transpose().to_cols_array_2d()
}

/// A camera at `eye` looking at `target` with the OpenCV axes (y down); `up` is world up.
pub fn look_at(eye: DVec3, target: DVec3, up: DVec3) -> DMat4 {
    let z = (target - eye).normalize();
    let x = z.cross(up).normalize();
    let y = z.cross(x);
    DMat4::from_cols(x.extend(0.0), y.extend(0.0), z.extend(0.0), eye.extend(1.0))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cam() -> Camera {
        Camera {
            c2w: look_at(DVec3::new(1.0, 2.0, 3.0), DVec3::ZERO, DVec3::new(0.0, 0.0, 1.0)),
            fx: 100.0,
            fy: 110.0,
            cx: 50.0,
            cy: 40.0,
            width: 100,
            height: 80,
        }
    }

    #[test]
    fn w2c_inverts_c2w() {
        let c = cam();
        let id = c.w2c() * c.c2w;
        assert!((id - DMat4::IDENTITY).abs_diff_eq(DMat4::ZERO, 1e-12));
        assert!(c.validate().is_ok());
    }

    #[test]
    fn rows_are_row_major() {
        let mut rows = [[0.0; 4]; 4];
        rows[0][3] = 7.0; // t_x sits at row 0, column 3
        rows[3][3] = 1.0;
        let m = mat4_from_rows(&rows);
        assert_eq!(m.w_axis.x, 7.0);
        assert_eq!(mat4_to_rows(&m), rows);
    }

    #[test]
    fn bad_cameras_are_named() {
        let good = serde_json::to_string(&CameraRecord::from_camera(&cam(), Some("a".into()))).unwrap();
        assert_eq!(parse_cameras(&good, "x.json").unwrap().len(), 1);
        let list = format!("[{good},{good}]");
        assert_eq!(parse_cameras(&list, "x.json").unwrap().len(), 2);
        let nan = good.replace("\"fx\":100.0", "\"fx\":-1.0");
        let e = parse_cameras(&nan, "x.json").unwrap_err().to_string();
        assert!(e.contains("x.json") && e.contains("fx"), "{e}");
        let mut rec = CameraRecord::from_camera(&cam(), None);
        rec.pinhole.c2w[0][0] *= 2.0;
        let e = parse_cameras(&serde_json::to_string(&rec).unwrap(), "y.json").unwrap_err().to_string();
        assert!(e.contains("not a rotation"), "{e}");
        assert!(parse_cameras("[]", "z.json").unwrap_err().to_string().contains("no camera"));
        assert!(parse_cameras("{\"c2w\": 3}", "z.json").unwrap_err().to_string().contains("z.json"));
    }

    #[test]
    fn resize_scales_intrinsics() {
        let c = cam().resized(50, 40);
        assert_eq!((c.fx, c.fy, c.cx, c.cy), (50.0, 55.0, 25.0, 20.0));
    }
}
