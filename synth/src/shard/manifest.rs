//! `manifest.json`: the shard set's plan and every finished shard with its sample count, size
//! and sha256. A render rewrites it (atomically) after each shard, so after a crash it lists
//! exactly the shards that are whole. A render of part `I` of `K` writes
//! `manifest.part-I-of-K.json` instead; [`merge_parts`] joins the `K` parts into
//! `manifest.json` once every machine is done.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::{Domain, ShardError};
use crate::dataset::Split;

pub const MANIFEST_FILE: &str = "manifest.json";
/// The settings key of [`crate::render::RenderSettings::around`].
pub const AROUND_SETTING: &str = "around";
/// Format tag; a reader refuses another.
pub const FORMAT: &str = "grloc-shards-v1";

/// What the whole set will hold once every part is rendered.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Planned {
    pub shards: usize,
    pub real_samples: usize,
    pub synthetic_samples: usize,
}

/// Which part of the set a part manifest covers: shards whose plan index `j` has
/// `j % count == index`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Part {
    pub index: usize,
    pub count: usize,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    pub format: String,
    /// The settings that produced the set (scene, model checksum, sizes, grid, perturbation,
    /// seed, views, shard size): a rerun only resumes, and a merge only joins, equal settings.
    pub settings: serde_json::Value,
    pub planned: Planned,
    /// `Some` in a part manifest, `None` in `manifest.json`.
    pub part: Option<Part>,
    /// Finished shards, in plan order.
    pub shards: Vec<ShardEntry>,
}

/// One finished shard.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ShardEntry {
    /// File name inside the shard folder (`real-000000.tar`).
    pub file: String,
    pub domain: Domain,
    /// Place in the plan (real shards first, then synthetic).
    pub index: usize,
    pub samples: usize,
    pub bytes: u64,
    pub sha256: String,
    pub first_key: String,
    pub last_key: String,
}

/// `manifest.part-I-of-K.json`.
pub fn part_file(part: Part) -> String {
    format!("manifest.part-{}-of-{}.json", part.index, part.count)
}

impl Manifest {
    pub fn new(settings: serde_json::Value, planned: Planned, part: Option<Part>) -> Manifest {
        Manifest { format: FORMAT.into(), settings, planned, part, shards: Vec::new() }
    }

    /// The file this manifest is stored as.
    pub fn file_name(&self) -> String {
        self.part.map_or(MANIFEST_FILE.to_string(), part_file)
    }

    pub fn samples(&self, domain: Domain) -> usize {
        self.shards.iter().filter(|s| s.domain == domain).map(|s| s.samples).sum()
    }

    /// The set's content in one sha256: over each listed shard's file name (which names its
    /// domain) and sha256, in plan order. The same shards copied to another folder give the
    /// same digest, one re-rendered shard another; no file is read.
    pub fn content_digest(&self) -> String {
        use sha2::Digest;
        let mut h = sha2::Sha256::new();
        for s in &self.shards {
            h.update(format!("{} {}\n", s.file, s.sha256).as_bytes());
        }
        super::hex(&h.finalize())
    }

    /// Adds or replaces the entry of a shard, keeping plan order.
    pub fn record(&mut self, entry: ShardEntry) {
        self.shards.retain(|s| s.index != entry.index);
        self.shards.push(entry);
        self.shards.sort_by_key(|s| s.index);
    }

    /// The whole set is there: every planned shard listed once, sample totals as planned.
    /// (`path` names the manifest in the error.)
    pub fn check_complete(&self, path: &Path) -> Result<(), ShardError> {
        let bad = |p: String| Err(ShardError::manifest(path, p));
        if let Some(part) = self.part {
            return bad(format!("is part {} of {}: run `synth manifest` to merge the parts first", part.index, part.count));
        }
        let mut indices: Vec<usize> = self.shards.iter().map(|s| s.index).collect();
        indices.sort_unstable();
        indices.dedup();
        if indices.len() != self.shards.len() {
            return bad("lists a shard twice".into());
        }
        if self.shards.len() != self.planned.shards {
            return bad(format!("lists {} of {} planned shards: the render is not finished (rerun it to resume)", self.shards.len(), self.planned.shards));
        }
        let (real, synthetic) = (self.samples(Domain::Real), self.samples(Domain::Synthetic));
        if (real, synthetic) != (self.planned.real_samples, self.planned.synthetic_samples) {
            return bad(format!(
                "holds {real} real and {synthetic} synthetic samples, {} and {} were planned",
                self.planned.real_samples, self.planned.synthetic_samples
            ));
        }
        Ok(())
    }

    /// Every listed shard file exists with the listed size, and (with `verify_sha`) the listed
    /// sha256.
    pub fn check_files(&self, dir: &Path, verify_sha: bool) -> Result<(), ShardError> {
        for s in &self.shards {
            let path = dir.join(&s.file);
            check_file_name(&dir.join(self.file_name()), &s.file)?;
            let len = std::fs::metadata(&path).map_err(|e| ShardError::io(&path, e))?.len();
            if len != s.bytes {
                return Err(ShardError::tar(&path, format!("is {len} bytes, the manifest says {}: truncated or replaced", s.bytes)));
            }
            if verify_sha {
                let actual = super::sha256_file(&path)?;
                if actual != s.sha256 {
                    return Err(ShardError::Checksum { shard: path, expected: s.sha256.clone(), actual });
                }
            }
        }
        Ok(())
    }
}

/// A manifest's file names must be plain names inside the folder.
fn check_file_name(manifest: &Path, file: &str) -> Result<(), ShardError> {
    let ok = !file.is_empty() && !file.contains(['/', '\\']) && file != "." && file != "..";
    if ok {
        Ok(())
    } else {
        Err(ShardError::manifest(manifest, format!("shard file {file:?} is not a plain file name")))
    }
}

/// Reads `dir/manifest.json`.
pub fn read_manifest(dir: &Path) -> Result<Manifest, ShardError> {
    read_manifest_file(&dir.join(MANIFEST_FILE))
}

/// Reads one manifest file and checks its format tag and file names.
pub fn read_manifest_file(path: &Path) -> Result<Manifest, ShardError> {
    let text = std::fs::read_to_string(path).map_err(|e| ShardError::io(path, e))?;
    let m: Manifest = serde_json::from_str(&text).map_err(|e| ShardError::manifest(path, format!("not a shard manifest: {e}")))?;
    if m.format != FORMAT {
        return Err(ShardError::manifest(path, format!("format {:?}, this reader knows {FORMAT:?}", m.format)));
    }
    for s in &m.shards {
        check_file_name(path, &s.file)?;
    }
    Ok(m)
}

/// The split a shard set's frames and views come from (`synth render --around`); a set
/// written before that setting existed holds training views.
pub fn views_around(dir: &Path) -> Result<Split, ShardError> {
    let path = dir.join(MANIFEST_FILE);
    let m = read_manifest_file(&path)?;
    match m.settings.get(AROUND_SETTING) {
        None => Ok(Split::Train),
        Some(v) => serde_json::from_value(v.clone()).map_err(|e| ShardError::manifest(&path, format!("settings.{AROUND_SETTING}: {e}"))),
    }
}

/// Fails unless `dir` holds training shards: shards rendered `--around test` hold the test
/// split's photos and poses, so training on them, or matching against them, would score the
/// test set with itself.
pub fn check_training_shards(dir: &Path) -> Result<(), ShardError> {
    match views_around(dir)? {
        Split::Train => Ok(()),
        split => Err(ShardError::manifest(
            &dir.join(MANIFEST_FILE),
            format!("these shards were rendered around the {split} split (`synth render --around {split}`): they are for `trainer eval-shards`, not for training or as a database"),
        )),
    }
}

/// Writes `m` into `dir` under [`Manifest::file_name`] atomically (temporary name, fsync,
/// rename, folder fsync).
pub fn write_manifest(dir: &Path, m: &Manifest) -> anyhow::Result<PathBuf> {
    let path = dir.join(m.file_name());
    let json = serde_json::to_string_pretty(m)?;
    splat::output::write_atomic(&path, |tmp| Ok(std::fs::write(tmp, &json)?))?;
    super::sync_dir(dir);
    Ok(path)
}

/// Joins `manifest.part-*-of-K.json` in `dir` into one complete manifest (not written): all
/// `K` parts present with equal settings and plan, each complete for its share.
pub fn merge_parts(dir: &Path) -> Result<Manifest, ShardError> {
    let listing = std::fs::read_dir(dir).map_err(|e| ShardError::io(dir, e))?;
    let mut parts: Vec<(PathBuf, Manifest)> = Vec::new();
    for entry in listing {
        let entry = entry.map_err(|e| ShardError::io(dir, e))?;
        let name = entry.file_name().to_string_lossy().into_owned();
        if name.starts_with("manifest.part-") && name.ends_with(".json") {
            let path = entry.path();
            let m = read_manifest_file(&path)?;
            parts.push((path, m));
        }
    }
    let Some((first_path, first)) = parts.first().cloned() else {
        return Err(ShardError::manifest(dir, "holds no manifest.part-I-of-K.json to merge"));
    };
    let count = first.part.map_or(0, |p| p.count);
    let mut merged = Manifest::new(first.settings.clone(), first.planned, None);
    let mut have = vec![false; count];
    for (path, m) in &parts {
        let Some(part) = m.part.filter(|p| p.count == count && p.index < count) else {
            return Err(ShardError::manifest(path, format!("is not a part of {count} (as {} is)", first_path.display())));
        };
        if m.settings != first.settings || m.planned != first.planned {
            return Err(ShardError::manifest(path, format!("has other settings than {}: parts of different renders", first_path.display())));
        }
        if std::mem::replace(&mut have[part.index], true) {
            return Err(ShardError::manifest(path, format!("part {} appears twice", part.index)));
        }
        let expected = (0..m.planned.shards).filter(|j| j % count == part.index).count();
        if m.shards.len() != expected || m.shards.iter().any(|s| s.index % count != part.index) {
            return Err(ShardError::manifest(path, format!("lists {} of its {expected} shards: that part is not finished", m.shards.len())));
        }
        for s in &m.shards {
            merged.record(s.clone());
        }
    }
    if let Some(missing) = have.iter().position(|h| !h) {
        return Err(ShardError::manifest(dir, format!("has no {} yet: that part is not finished", part_file(Part { index: missing, count }))));
    }
    merged.check_complete(&dir.join(MANIFEST_FILE))?;
    Ok(merged)
}
