//! The one error type of the dataset loaders: every variant names the file and the problem.

use std::path::{Path, PathBuf};

use thiserror::Error;

#[derive(Debug, Error)]
pub enum DatasetError {
    /// No dataset where `--scene` points; the message says where the files go, where the public
    /// dataset can be obtained and how to use the built-in scene instead.
    #[error("{message}")]
    NotFound { scene: String, looked_in: Vec<PathBuf>, message: String },
    #[error("{}: {cause}", path.display())]
    Io { path: PathBuf, cause: std::io::Error },
    /// A line of a text file (split file, pose list, NVM) is malformed.
    #[error("{}: line {line}: {problem}", path.display())]
    Line { path: PathBuf, line: usize, problem: String },
    /// A split file names a sequence whose folder is not there.
    #[error("{}: line {line}: `{entry}` names the sequence folder {} which does not exist", path.display(), dir.display())]
    MissingSequence { path: PathBuf, line: usize, entry: String, dir: PathBuf },
    /// A pose file (or a pose in a list) is not a rigid camera-to-world transform.
    #[error("{}: {problem}", path.display())]
    Pose { path: PathBuf, problem: String },
    /// An image (colour or depth) that cannot be read or has the wrong kind of pixels.
    #[error("{}: {problem}", path.display())]
    Image { path: PathBuf, problem: String },
    /// Any other problem with a whole file (missing required file, bad JSON, no frames).
    #[error("{}: {problem}", path.display())]
    File { path: PathBuf, problem: String },
    /// Options that do not fit the dataset (e.g. `--poses pgt` on Cambridge).
    #[error("{0}")]
    Options(String),
}

impl DatasetError {
    pub fn io(path: &Path, source: std::io::Error) -> Self {
        DatasetError::Io { path: path.to_path_buf(), cause: source }
    }

    pub fn line(path: &Path, line: usize, problem: impl Into<String>) -> Self {
        DatasetError::Line { path: path.to_path_buf(), line, problem: problem.into() }
    }

    pub fn pose(path: &Path, problem: impl Into<String>) -> Self {
        DatasetError::Pose { path: path.to_path_buf(), problem: problem.into() }
    }

    pub fn image(path: &Path, problem: impl Into<String>) -> Self {
        DatasetError::Image { path: path.to_path_buf(), problem: problem.into() }
    }

    pub fn file(path: &Path, problem: impl Into<String>) -> Self {
        DatasetError::File { path: path.to_path_buf(), problem: problem.into() }
    }
}

/// Reads a whole text file, naming it when that fails.
pub(crate) fn read_text(path: &Path) -> Result<String, DatasetError> {
    std::fs::read_to_string(path).map_err(|e| DatasetError::io(path, e))
}
