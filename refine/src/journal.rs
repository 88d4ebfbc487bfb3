//! The progress journal of a `refine` run, so that a killed run resumes where it stopped: a
//! benchmark's test split is thousands of queries at about a second each.
//!
//! `<out stem>.progress.jsonl`, beside the output. Line 1 is the run's [`RunKey`], everything
//! that decides the refined poses; each later line is one finished query ([`Done`]), written
//! and synced as it finishes. A rerun with the same key skips the queries that the journal
//! holds. A torn last line (a kill in mid-write) is cut off. A journal of another run (another
//! key, or a file that is not a journal) is replaced, and the run starts afresh. The journal is
//! removed once the outputs are written.

use std::fs::{File, OpenOptions};
use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use glam::DMat4;
use serde::{Deserialize, Serialize};

/// Everything that decides a run's refined poses. Queries are refined independently (RANSAC
/// is seeded per pass, not per run), so a resumed run gives the uninterrupted run's result.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunKey {
    /// The initial poses in order (after `--limit`): frame name and column-major camera-to-world.
    pub init: Vec<(String, [f64; 16])>,
    /// sha256 of the splat PLY: the model, not its path, decides the renders.
    pub splat_sha256: String,
    /// The dataset options as given (`Debug` text): which scene the queries are read from.
    pub dataset: String,
    /// The refinement settings (`Debug` text of [`crate::RefineConfig`]: every field, floats
    /// written exactly).
    pub config: String,
    /// sha256 of the refine program itself: a rebuilt program, whose fixes or defaults may
    /// differ, starts afresh rather than mixing its poses with an older build's.
    pub program_sha256: String,
}

/// One finished query.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Done {
    pub name: String,
    /// Refined camera-to-world, column-major.
    pub c2w: [f64; 16],
    pub kept_initial: bool,
    pub note: Option<String>,
    pub seconds: f64,
}

impl Done {
    pub fn c2w(&self) -> DMat4 {
        DMat4::from_cols_array(&self.c2w)
    }
}

/// The journal's first line.
#[derive(Serialize, Deserialize)]
struct Header {
    key: RunKey,
}

/// Where the journal of a run writing `out` lives.
pub fn journal_path(out: &Path) -> PathBuf {
    let stem = out.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_else(|| "refined".into());
    out.with_file_name(format!("{stem}.progress.jsonl"))
}

/// An open journal, ready to append.
pub struct Journal {
    path: PathBuf,
    file: File,
}

/// What [`Journal::open`] found.
#[derive(Debug, PartialEq)]
pub enum Found {
    /// No journal: a first run.
    Nothing,
    /// A journal of this run; its finished queries are returned.
    Resumed,
    /// A journal of another run (other key or not a journal), replaced.
    Replaced,
}

impl Journal {
    /// Opens the journal at `path` for the run `key`: the queries it already holds (in the
    /// order of `key.init`, a prefix of it) and what was found there.
    pub fn open(path: &Path, key: &RunKey) -> Result<(Journal, Vec<Done>, Found)> {
        let (done, kept_bytes, found) = match std::fs::read(path) {
            Ok(bytes) => match read_prefix(&bytes, key) {
                Some((done, len)) => (done, len, Found::Resumed),
                None => (Vec::new(), 0, Found::Replaced),
            },
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => (Vec::new(), 0, Found::Nothing),
            Err(e) => return Err(e).with_context(|| format!("reading {}", path.display())),
        };
        let context = || format!("opening {}", path.display());
        let file = OpenOptions::new().create(true).write(true).truncate(false).open(path).with_context(context)?;
        // Cut a torn tail (or another run's journal) before appending: a line written after a
        // fragment would join it.
        file.set_len(kept_bytes as u64).with_context(context)?;
        drop(file);
        let mut file = OpenOptions::new().append(true).open(path).with_context(context)?;
        if kept_bytes == 0 {
            let mut line = serde_json::to_string(&Header { key: key.clone() })?;
            line.push('\n');
            file.write_all(line.as_bytes()).and_then(|()| file.sync_data()).with_context(|| format!("writing {}", path.display()))?;
        }
        Ok((Journal { path: path.to_path_buf(), file }, done, found))
    }

    /// Records a finished query; it is on disk when this returns.
    pub fn append(&mut self, done: &Done) -> Result<()> {
        let mut line = serde_json::to_string(done)?;
        line.push('\n');
        self.file
            .write_all(line.as_bytes())
            .and_then(|()| self.file.sync_data())
            .with_context(|| format!("writing {}", self.path.display()))
    }

    /// Removes the journal: the run's outputs are written.
    pub fn finish(self) -> Result<()> {
        drop(self.file);
        std::fs::remove_file(&self.path).with_context(|| format!("removing {}", self.path.display()))
    }
}

/// The finished queries of a journal of run `key`, and the byte length of the whole lines that
/// hold them (header included); `None` when `bytes` is not a journal of this run.
fn read_prefix(bytes: &[u8], key: &RunKey) -> Option<(Vec<Done>, usize)> {
    let mut lines = whole_lines(bytes);
    let (header, mut len) = lines.next()?;
    let header: Header = serde_json::from_slice(header).ok()?;
    if &header.key != key {
        return None;
    }
    let mut done = Vec::new();
    for (line, end) in lines {
        let Ok(d) = serde_json::from_slice::<Done>(line) else { break };
        // A line for another query than the next one is not this run's: stop there.
        if key.init.get(done.len()).is_none_or(|(name, _)| *name != d.name) {
            break;
        }
        done.push(d);
        len = end;
    }
    Some((done, len))
}

/// The newline-terminated lines of `bytes` (without the newline) and the offset after each.
fn whole_lines(bytes: &[u8]) -> impl Iterator<Item = (&[u8], usize)> {
    let mut start = 0;
    std::iter::from_fn(move || {
        let at = bytes[start..].iter().position(|&b| b == b'\n')?;
        let line = &bytes[start..start + at];
        start += at + 1;
        Some((line, start))
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn key(names: &[&str]) -> RunKey {
        RunKey {
            init: names.iter().map(|n| (n.to_string(), DMat4::IDENTITY.to_cols_array())).collect(),
            splat_sha256: "ab".into(),
            dataset: "scene".into(),
            config: "cfg".into(),
            program_sha256: "cd".into(),
        }
    }

    fn done(name: &str, x: f64) -> Done {
        let c2w = DMat4::from_translation(glam::DVec3::new(x, 0.1 + x / 3.0, -x)).to_cols_array();
        Done { name: name.into(), c2w, kept_initial: x > 1.0, note: (x > 1.0).then(|| "kept".into()), seconds: x }
    }

    fn temp(tag: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("refine-journal-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        dir.join("refined.progress.jsonl")
    }

    /// A journal of run `k` at `path` holding `entries`, closed.
    fn write_journal(path: &Path, k: &RunKey, entries: &[Done]) {
        let (mut j, _, _) = Journal::open(path, k).unwrap();
        for e in entries {
            j.append(e).unwrap();
        }
    }

    #[test]
    fn the_journal_sits_beside_the_output() {
        assert_eq!(journal_path(Path::new("a/b/refined.json")), Path::new("a/b/refined.progress.jsonl"));
        assert_eq!(journal_path(Path::new("out")), Path::new("out.progress.jsonl"));
    }

    #[test]
    fn a_reopened_journal_returns_what_was_appended_exactly() {
        let path = temp("reopen");
        let k = key(&["a", "b", "c"]);
        let (mut j, d, found) = Journal::open(&path, &k).unwrap();
        assert!(d.is_empty() && found == Found::Nothing);
        let written = [done("a", 0.123456789012345), done("b", 7.0 / 3.0)];
        for w in &written {
            j.append(w).unwrap();
        }
        drop(j);
        let (j, d, found) = Journal::open(&path, &k).unwrap();
        assert_eq!(found, Found::Resumed);
        assert_eq!(d, written, "f64 poses must round-trip bit for bit");
        j.finish().unwrap();
        assert!(!path.exists());
    }

    #[test]
    fn a_torn_last_line_is_cut_and_the_next_append_is_whole() {
        let path = temp("torn");
        let k = key(&["a", "b", "c"]);
        write_journal(&path, &k, &[done("a", 1.0)]);
        let whole = std::fs::metadata(&path).unwrap().len();
        let b_line = serde_json::to_string(&done("b", 2.0)).unwrap();
        let mut f = OpenOptions::new().append(true).open(&path).unwrap();
        f.write_all(&b_line.as_bytes()[..b_line.len() / 2]).unwrap();
        drop(f);
        let (mut j, d, _) = Journal::open(&path, &k).unwrap();
        assert_eq!(d, vec![done("a", 1.0)]);
        assert_eq!(std::fs::metadata(&path).unwrap().len(), whole, "the fragment is cut off");
        j.append(&done("b", 2.0)).unwrap();
        drop(j);
        let (_, d, _) = Journal::open(&path, &k).unwrap();
        assert_eq!(d, vec![done("a", 1.0), done("b", 2.0)]);
    }

    #[test]
    fn another_run_or_a_foreign_file_starts_afresh() {
        let path = temp("other");
        let k = key(&["a", "b"]);
        write_journal(&path, &k, &[done("a", 1.0)]);
        for other in [RunKey { config: "cfg2".into(), ..k.clone() }, RunKey { program_sha256: "ef".into(), ..k.clone() }, key(&["b", "a"])] {
            let (j, d, found) = Journal::open(&path, &other).unwrap();
            assert!(d.is_empty() && found == Found::Replaced, "{other:?}");
            drop(j);
            // Now a journal of `other`, with its own header only.
            let text = std::fs::read_to_string(&path).unwrap();
            assert_eq!(text.lines().count(), 1);
            write_journal(&path, &k, &[done("a", 1.0)]);
        }
        std::fs::write(&path, "not a journal\n{}\n").unwrap();
        let (_, d, found) = Journal::open(&path, &k).unwrap();
        assert!(d.is_empty() && found == Found::Replaced);
    }

    #[test]
    fn a_line_for_another_query_ends_the_prefix() {
        let path = temp("order");
        let k = key(&["a", "b", "c"]);
        write_journal(&path, &k, &[done("a", 1.0), done("c", 3.0)]);
        let (_, d, found) = Journal::open(&path, &k).unwrap();
        assert_eq!((d, found), (vec![done("a", 1.0)], Found::Resumed));
    }
}
