//! Writes one shard: members appended to `FILE.tmp` while its sha256 is computed, then the end
//! of archive, fsync, rename to `FILE`, fsync of the folder. A crash leaves at most a `.tmp`
//! file, which the next run truncates and rewrites; never a half `FILE`.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use sha2::Digest;

use super::{codec, Domain, Sample, ShardEntry};

/// Modification time of every member: fixed, so that the same samples give the same bytes and
/// the same sha256 on every run and machine.
const MEMBER_MTIME: u64 = 0;
/// Member permissions (rw-r--r--).
const MEMBER_MODE: u32 = 0o644;

/// A `Write` that hashes and counts what passes through.
struct Hashing<W> {
    inner: W,
    hash: sha2::Sha256,
    bytes: u64,
}

impl<W: Write> Write for Hashing<W> {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        let n = self.inner.write(buf)?;
        self.hash.update(&buf[..n]);
        self.bytes += n as u64;
        Ok(n)
    }

    fn flush(&mut self) -> std::io::Result<()> {
        self.inner.flush()
    }
}

/// A shard being written.
pub struct ShardWriter {
    path: PathBuf,
    tmp: PathBuf,
    domain: Domain,
    index: usize,
    builder: tar::Builder<Hashing<BufWriter<File>>>,
    keys: Vec<String>,
}

impl ShardWriter {
    /// Starts `path` (written as `path.tmp` until [`Self::finish`]); `index` is the shard's
    /// place in the set's plan, recorded in the manifest.
    pub fn create(path: &Path, domain: Domain, index: usize) -> Result<ShardWriter> {
        let tmp = splat::output::tmp_path(path);
        let file = File::create(&tmp).with_context(|| format!("creating {}", tmp.display()))?;
        let sink = Hashing { inner: BufWriter::new(file), hash: sha2::Sha256::new(), bytes: 0 };
        let mut builder = tar::Builder::new(sink);
        builder.mode(tar::HeaderMode::Deterministic);
        Ok(ShardWriter { path: path.to_path_buf(), tmp, domain, index, builder, keys: Vec::new() })
    }

    /// Appends one sample's five members.
    pub fn append(&mut self, sample: &Sample) -> Result<()> {
        anyhow::ensure!(sample.meta.domain == self.domain, "{}: a {} sample in a {} shard", sample.key, sample.meta.domain, self.domain);
        anyhow::ensure!(!self.keys.contains(&sample.key), "{}: key {} written twice", self.path.display(), sample.key);
        for (suffix, bytes) in codec::encode(sample)? {
            let mut header = tar::Header::new_ustar();
            header.set_size(bytes.len() as u64);
            header.set_mode(MEMBER_MODE);
            header.set_mtime(MEMBER_MTIME);
            header.set_entry_type(tar::EntryType::Regular);
            let name = format!("{}.{suffix}", sample.key);
            self.builder
                .append_data(&mut header, &name, bytes.as_slice())
                .with_context(|| format!("writing {} member {name}", self.tmp.display()))?;
        }
        self.keys.push(sample.key.clone());
        Ok(())
    }

    pub fn len(&self) -> usize {
        self.keys.len()
    }

    pub fn is_empty(&self) -> bool {
        self.keys.is_empty()
    }

    /// Ends the archive, syncs and renames it into place; returns its manifest entry.
    pub fn finish(self) -> Result<ShardEntry> {
        let ShardWriter { path, tmp, domain, index, builder, keys } = self;
        let result = (|| -> Result<ShardEntry> {
            let sink = builder.into_inner()?;
            let Hashing { inner, hash, bytes } = sink;
            let file = inner.into_inner().map_err(|e| e.into_error())?;
            file.sync_all()?;
            drop(file);
            std::fs::rename(&tmp, &path)?;
            if let Some(dir) = path.parent() {
                super::sync_dir(dir);
            }
            Ok(ShardEntry {
                file: path.file_name().expect("a shard file name").to_string_lossy().into_owned(),
                domain,
                index,
                samples: keys.len(),
                bytes,
                sha256: super::hex(&hash.finalize()),
                first_key: keys.first().cloned().unwrap_or_default(),
                last_key: keys.last().cloned().unwrap_or_default(),
            })
        })();
        if result.is_err() {
            let _ = std::fs::remove_file(&tmp);
        }
        result.with_context(|| format!("finishing {}", path.display()))
    }
}
