//! WebDataset shards of training samples (DESIGN.md "Synthetic views and shards").
//!
//! A shard is a plain tar file (`real-%06d.tar`, `synthetic-%06d.tar`); each sample is five
//! members that share a key, in this order:
//!
//! | member | content |
//! |---|---|
//! | `KEY.json` | [`SampleMeta`]: c2w (row-major 4x4, OpenCV camera-to-world), intrinsics at the stored size, width, height, grid, domain, source frame |
//! | `KEY.rgb.png` | 8-bit RGB, `width x height` |
//! | `KEY.depth.exr` | one f32 channel `Y`, `width x height`, camera-z metres, 0 where nothing was rendered |
//! | `KEY.rays.exr` | f32 channels `R G B` = world ray x y z, `grid x grid`, row-major patches |
//! | `KEY.points.exr` | f32 channels `R G B` = world point x y z (unit distance), `grid x grid` |
//!
//! The JSON comes first so that a reader knows the sizes before it decodes an image. EXRs are
//! uncompressed (cheapest to write and read; the depth plane is noise-free floats that ZIP
//! hardly shrinks). `manifest.json` ([`manifest`]) lists every shard with its sample count and
//! sha256. [`writer`] writes a shard under a temporary name, syncs and renames it; [`reader`]
//! streams one back and names the shard and member of anything wrong.

pub mod codec;
pub mod manifest;
pub mod reader;
pub mod writer;

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use thiserror::Error;

pub use manifest::{read_manifest, Manifest, ShardEntry};
pub use reader::{load_each_shard, load_metas, load_samples, ShardReader};
pub use writer::ShardWriter;

/// Member suffixes of a sample, in the order they are written.
pub const MEMBER_SUFFIXES: [&str; 5] = ["json", "rgb.png", "depth.exr", "rays.exr", "points.exr"];
/// Largest grid side a reader accepts (bounds allocations from untrusted JSON).
pub const MAX_GRID: u32 = 1024;

/// Which set a sample belongs to: a real training frame or a rendered novel view.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Domain {
    Real,
    Synthetic,
}

impl Domain {
    pub const ALL: [Domain; 2] = [Domain::Real, Domain::Synthetic];

    pub fn as_str(&self) -> &'static str {
        match self {
            Domain::Real => "real",
            Domain::Synthetic => "synthetic",
        }
    }

    /// Shard file name: `real-000003.tar`, `synthetic-000012.tar`.
    pub fn shard_file(&self, index: usize) -> String {
        format!("{}-{index:06}.tar", self.as_str())
    }
}

impl std::fmt::Display for Domain {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// `KEY.json`: everything about a sample except its pixels.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SampleMeta {
    /// Pose, intrinsics at the stored size, and that size.
    #[serde(flatten)]
    pub pinhole: splat::camera::CameraJson,
    /// Patch grid side N of the ray and point maps.
    pub grid: u32,
    pub domain: Domain,
    /// The dataset frame this sample is (real) or was perturbed from (synthetic).
    pub source: String,
}

impl SampleMeta {
    pub fn camera(&self) -> splat::camera::Camera {
        self.pinhole.camera()
    }
}

/// One training sample as stored in a shard.
#[derive(Clone, Debug, PartialEq)]
pub struct Sample {
    /// WebDataset key: `[A-Za-z0-9_-]+`, unique in the set (see [`is_valid_key`]).
    pub key: String,
    pub meta: SampleMeta,
    pub rgb: image::RgbImage,
    /// `height * width`, row-major, camera-z metres, 0 where nothing was rendered.
    pub depth: Vec<f32>,
    /// `grid * grid` world rays (unit), row-major patches.
    pub rays: Vec<[f32; 3]>,
    /// `grid * grid` unit-distance world points, row-major patches.
    pub points: Vec<[f32; 3]>,
}

/// A key WebDataset splits correctly: no dot (it splits the basename at the first one), no
/// path separator, not empty.
pub fn is_valid_key(key: &str) -> bool {
    !key.is_empty() && key.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'-' || b == b'_')
}

/// Everything that can be wrong with a shard set; every variant names the file, and the
/// member where there is one.
#[derive(Debug, Error)]
pub enum ShardError {
    #[error("{}: {cause}", path.display())]
    Io { path: PathBuf, cause: std::io::Error },
    #[error("{}: sha256 is {actual}, the manifest says {expected}: the shard is corrupt or was changed", shard.display())]
    Checksum { shard: PathBuf, expected: String, actual: String },
    /// The tar structure itself (truncated file, bad header, unsafe member name).
    #[error("{}: {problem}", shard.display())]
    Tar { shard: PathBuf, problem: String },
    /// One member of a sample.
    #[error("{}: member {member}: {problem}", shard.display())]
    Member { shard: PathBuf, member: String, problem: String },
    #[error("{}: {problem}", path.display())]
    Manifest { path: PathBuf, problem: String },
}

impl ShardError {
    pub fn io(path: &Path, source: std::io::Error) -> Self {
        ShardError::Io { path: path.to_path_buf(), cause: source }
    }

    pub fn tar(shard: &Path, problem: impl Into<String>) -> Self {
        ShardError::Tar { shard: shard.to_path_buf(), problem: problem.into() }
    }

    pub fn member(shard: &Path, member: &str, problem: impl Into<String>) -> Self {
        ShardError::Member { shard: shard.to_path_buf(), member: member.to_string(), problem: problem.into() }
    }

    pub fn manifest(path: &Path, problem: impl Into<String>) -> Self {
        ShardError::Manifest { path: path.to_path_buf(), problem: problem.into() }
    }
}

/// Hex sha256 of a file, streamed.
pub fn sha256_file(path: &Path) -> Result<String, ShardError> {
    use sha2::Digest;
    let mut f = std::fs::File::open(path).map_err(|e| ShardError::io(path, e))?;
    let mut h = sha2::Sha256::new();
    std::io::copy(&mut f, &mut h).map_err(|e| ShardError::io(path, e))?;
    Ok(hex(&h.finalize()))
}

pub(crate) fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// Syncs a directory so that a rename inside it survives a power cut (POSIX: the rename is
/// durable only once the directory is synced). Best effort where directories cannot be opened.
pub(crate) fn sync_dir(dir: &Path) {
    if let Ok(d) = std::fs::File::open(dir) {
        let _ = d.sync_all();
    }
}
