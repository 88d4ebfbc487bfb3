//! Streams samples out of a shard. [`ShardReader::open`] reads the tar headers once (seeking
//! past the data), checks every member name and size, and groups members into samples; the
//! iterator then reads and decodes one sample at a time. Nothing is ever written to disk, so a
//! hostile member name cannot escape the shard; such names are rejected anyway.

use std::collections::HashSet;
use std::fs::File;
use std::io::{Read, Seek, SeekFrom};
use std::path::{Component, Path, PathBuf};

use super::{codec, manifest, Domain, Sample, SampleMeta, ShardError, MEMBER_SUFFIXES};

/// Tar block size: headers and data are padded to it (POSIX ustar).
const TAR_BLOCK: u64 = 512;
/// The end-of-archive marker: two zero blocks (POSIX ustar). A file that stops before it was
/// truncated.
const END_OF_ARCHIVE: u64 = 2 * TAR_BLOCK;

/// Where a member's data lies in the shard file.
#[derive(Clone, Debug)]
struct Member {
    name: String,
    offset: u64,
    size: u64,
}

/// The five members of one sample, in [`MEMBER_SUFFIXES`] order.
#[derive(Clone, Debug)]
struct SampleIndex {
    key: String,
    members: [Option<Member>; 5],
}

/// A shard opened for reading; iterate it for its samples in file order.
pub struct ShardReader {
    path: PathBuf,
    file: File,
    samples: std::vec::IntoIter<SampleIndex>,
    failed: bool,
}

impl ShardReader {
    /// Opens `path`. With `expected_sha256`, the whole file is hashed first and a mismatch is
    /// an error ([`ShardError::Checksum`]).
    pub fn open(path: &Path, expected_sha256: Option<&str>) -> Result<Self, ShardError> {
        if let Some(expected) = expected_sha256 {
            let actual = super::sha256_file(path)?;
            if !actual.eq_ignore_ascii_case(expected) {
                return Err(ShardError::Checksum { shard: path.to_path_buf(), expected: expected.to_string(), actual });
            }
        }
        let samples = index(path)?;
        let file = File::open(path).map_err(|e| ShardError::io(path, e))?;
        Ok(ShardReader { path: path.to_path_buf(), file, samples: samples.into_iter(), failed: false })
    }

    /// Samples left to read.
    pub fn remaining(&self) -> usize {
        self.samples.len()
    }

    fn read(&mut self, s: &SampleIndex) -> Result<Sample, ShardError> {
        let mut bytes: [Vec<u8>; 5] = Default::default();
        for (slot, member) in bytes.iter_mut().zip(&s.members) {
            *slot = self.read_member(member.as_ref().expect("indexed samples are complete"))?;
        }
        codec::decode(&self.path, &s.key, &bytes)
    }

    fn read_member(&mut self, m: &Member) -> Result<Vec<u8>, ShardError> {
        let bad = |e: std::io::Error| ShardError::member(&self.path, &m.name, format!("cannot be read: {e}"));
        self.file.seek(SeekFrom::Start(m.offset)).map_err(bad)?;
        let mut bytes = vec![0; m.size as usize];
        self.file.read_exact(&mut bytes).map_err(bad)?;
        Ok(bytes)
    }

    /// The remaining samples' descriptions (`KEY.json`) without reading their pixels.
    pub fn metas(self) -> Result<Vec<SampleMeta>, ShardError> {
        Ok(self.keys_and_metas()?.into_iter().map(|(_, m)| m).collect())
    }

    /// The remaining samples' keys and descriptions, without reading their pixels.
    pub fn keys_and_metas(mut self) -> Result<Vec<(String, SampleMeta)>, ShardError> {
        let rest: Vec<SampleIndex> = self.samples.by_ref().collect();
        rest.into_iter()
            .map(|s| {
                let json = self.read_member(s.members[0].as_ref().expect("indexed samples are complete"))?;
                Ok((s.key.clone(), codec::decode_meta(&self.path, &s.key, &json)?))
            })
            .collect()
    }
}

impl Iterator for ShardReader {
    type Item = Result<Sample, ShardError>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.failed {
            return None;
        }
        let s = self.samples.next()?;
        let r = self.read(&s);
        self.failed = r.is_err();
        Some(r)
    }
}

/// A member name as a (key, suffix) pair, or why it is refused.
fn split_name(name: &str) -> Result<(&str, &str), String> {
    let p = Path::new(name);
    if p.is_absolute() || name.starts_with('/') {
        return Err("is an absolute path".into());
    }
    if p.components().any(|c| matches!(c, Component::ParentDir | Component::RootDir | Component::Prefix(_))) {
        return Err("contains `..`".into());
    }
    // WebDataset: the key is the path up to the first dot of the file name.
    let base_start = name.rfind('/').map_or(0, |i| i + 1);
    let dot = name[base_start..].find('.').map(|i| base_start + i).ok_or("has no extension (KEY.suffix)")?;
    Ok((&name[..dot], &name[dot + 1..]))
}

/// Reads the tar headers of `path` and groups the members into complete samples.
fn index(path: &Path) -> Result<Vec<SampleIndex>, ShardError> {
    let file = File::open(path).map_err(|e| ShardError::io(path, e))?;
    let len = file.metadata().map_err(|e| ShardError::io(path, e))?.len();
    let mut archive = tar::Archive::new(file);
    let entries = archive.entries_with_seek().map_err(|e| ShardError::tar(path, format!("not a tar file: {e}")))?;
    let mut samples = SampleGrouper::default();
    let mut end = 0u64;
    for entry in entries {
        let entry = entry.map_err(|e| ShardError::tar(path, format!("bad tar header after byte {end}: {e}")))?;
        let member = member(path, &entry, len)?;
        end = member.offset + member.size.div_ceil(TAR_BLOCK) * TAR_BLOCK;
        samples.add(path, member)?;
    }
    let samples = samples.finish(path)?;
    if len < end + END_OF_ARCHIVE {
        return Err(ShardError::tar(path, format!("ends at byte {len} without the end-of-archive blocks: truncated")));
    }
    Ok(samples)
}

/// Where `entry`'s data lies in the shard of `len` bytes; refuses anything but a regular file
/// and data that would run past the end of the file.
fn member<R: Read>(path: &Path, entry: &tar::Entry<'_, R>, len: u64) -> Result<Member, ShardError> {
    let name = entry
        .path()
        .map_err(|e| ShardError::tar(path, format!("a member name is not a path: {e}")))?
        .to_string_lossy()
        .into_owned();
    let kind = entry.header().entry_type();
    if !(kind.is_file() || kind.is_contiguous()) {
        return Err(ShardError::member(path, &name, format!("is a {kind:?} entry, only regular files belong in a shard")));
    }
    let (size, offset) = (entry.size(), entry.raw_file_position());
    if size > len || offset.saturating_add(size) > len {
        return Err(ShardError::member(path, &name, format!("claims {size} bytes at byte {offset}, the shard has {len}: truncated or corrupt")));
    }
    Ok(Member { name, offset, size })
}

/// Groups members, in file order, into samples: WebDataset keeps a sample's members adjacent,
/// so a key that comes back after another sample, or a member that comes twice, is an error.
#[derive(Default)]
struct SampleGrouper {
    samples: Vec<SampleIndex>,
    seen: HashSet<String>,
}

impl SampleGrouper {
    fn add(&mut self, path: &Path, member: Member) -> Result<(), ShardError> {
        let (key, suffix) = split_name(&member.name).map_err(|p| ShardError::member(path, &member.name, p))?;
        let Some(slot) = MEMBER_SUFFIXES.iter().position(|s| *s == suffix) else {
            return Ok(()); // WebDataset allows extra members; this reader does not need them.
        };
        if self.samples.last().is_none_or(|s| s.key != key) {
            self.start(path, key.to_string(), &member.name)?;
        }
        let s = self.samples.last_mut().expect("started");
        if s.members[slot].is_some() {
            return Err(ShardError::member(path, &member.name, "appears twice"));
        }
        s.members[slot] = Some(member);
        Ok(())
    }

    /// Opens the sample `key` (first seen in member `name`), after checking that the one
    /// before it is complete.
    fn start(&mut self, path: &Path, key: String, name: &str) -> Result<(), ShardError> {
        if !self.seen.insert(key.clone()) {
            return Err(ShardError::member(path, name, format!("key {key} appears again after other samples")));
        }
        if let Some(prev) = self.samples.last() {
            check_complete(path, prev)?;
        }
        self.samples.push(SampleIndex { key, members: Default::default() });
        Ok(())
    }

    fn finish(self, path: &Path) -> Result<Vec<SampleIndex>, ShardError> {
        if let Some(last) = self.samples.last() {
            check_complete(path, last)?;
        }
        Ok(self.samples)
    }
}

fn check_complete(path: &Path, s: &SampleIndex) -> Result<(), ShardError> {
    match s.members.iter().position(Option::is_none) {
        None => Ok(()),
        Some(i) => Err(ShardError::member(path, &format!("{}.{}", s.key, MEMBER_SUFFIXES[i]), "is missing from its sample")),
    }
}

/// Every sample of `domain` in the shard folder `dir`, in manifest order. The manifest must be
/// complete ([`manifest::Manifest::check_complete`]); each shard must hold the count the
/// manifest gives; with `verify`, each shard's sha256 is checked first.
pub fn load_samples(dir: &Path, domain: Domain, verify: bool) -> Result<Vec<Sample>, ShardError> {
    load_each_shard(dir, domain, verify, |reader| reader.collect())
}

/// Every sample description of `domain` in the shard folder `dir`, in manifest order, checked
/// as [`load_samples`] checks the samples (pixels are not read).
pub fn load_metas(dir: &Path, domain: Domain, verify: bool) -> Result<Vec<SampleMeta>, ShardError> {
    load_each_shard(dir, domain, verify, ShardReader::metas)
}

/// `read` applied to each shard of `domain` that the complete manifest of `dir` lists, its
/// outputs concatenated; a shard whose count disagrees with the manifest is an error. Keeps
/// only what `read` returns, so a pass over many samples need not hold their pixels.
pub fn load_each_shard<T>(dir: &Path, domain: Domain, verify: bool, read: impl Fn(ShardReader) -> Result<Vec<T>, ShardError>) -> Result<Vec<T>, ShardError> {
    let m = manifest::read_manifest(dir)?;
    m.check_complete(&dir.join(manifest::MANIFEST_FILE))?;
    let mut out = Vec::new();
    for entry in m.shards.iter().filter(|e| e.domain == domain) {
        let path = dir.join(&entry.file);
        let items = read(ShardReader::open(&path, verify.then_some(entry.sha256.as_str()))?)?;
        if items.len() != entry.samples {
            return Err(ShardError::tar(&path, format!("holds {} samples, the manifest says {}", items.len(), entry.samples)));
        }
        out.extend(items);
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_are_split_and_checked() {
        assert_eq!(split_name("real-000001.rgb.png").unwrap(), ("real-000001", "rgb.png"));
        assert_eq!(split_name("dir/k.json").unwrap(), ("dir/k", "json"));
        assert!(split_name("/etc/k.json").unwrap_err().contains("absolute"));
        assert!(split_name("../k.json").unwrap_err().contains(".."));
        assert!(split_name("a/../../k.json").is_err());
        assert!(split_name("noext").is_err());
    }
}
