//! The shard format (no GPU): samples read back exactly by the reader, by the `tar` command
//! and by Python's `tarfile` (and `webdataset` where it is installed); corruption (a flipped
//! byte, truncation), unsafe member names and oversized members detected and named.

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;

use common::TempDir;
use synth::maps::{patch_rays_cam, world_points, world_rays};
use synth::shard::manifest::{self, Manifest, Planned};
use synth::shard::{load_metas, load_samples, Domain, Sample, SampleMeta, ShardError, ShardReader, ShardWriter};

/// A sample with varied pixels and exact maps of pose `i`.
fn sample(i: usize, domain: Domain) -> Sample {
    let (w, h, g) = (24u32, 16u32, 8u32);
    let c2w = common::closed_form_pose(i as u32);
    let cam = splat::camera::Camera { c2w, fx: 20.0, fy: 20.0, cx: 12.0, cy: 8.0, width: w, height: h };
    let d = patch_rays_cam(&cam, g);
    let f32x3 = |v: Vec<glam::DVec3>| v.into_iter().map(|p| p.as_vec3().to_array()).collect();
    Sample {
        key: format!("{}-{i:04}", domain.as_str()),
        meta: SampleMeta {
            pinhole: splat::camera::CameraJson { c2w: splat::camera::mat4_to_rows(&c2w), fx: cam.fx, fy: cam.fy, cx: cam.cx, cy: cam.cy, width: w, height: h },
            grid: g,
            domain,
            source: format!("seq-01/frame-{i:06}.color.png"),
        },
        rgb: image::RgbImage::from_fn(w, h, |u, v| image::Rgb([(u * 10) as u8, (v * 15) as u8, (i * 40) as u8])),
        depth: (0..w * h).map(|k| if k % 7 == 0 { 0.0 } else { 0.5 + k as f32 * 0.01 }).collect(),
        rays: f32x3(world_rays(&c2w, &d)),
        points: f32x3(world_points(&c2w, &d)),
    }
}

/// Writes `n` samples into `dir/FILE` and returns (path, sha256, samples).
fn write_shard(dir: &Path, domain: Domain, n: usize) -> (PathBuf, String, Vec<Sample>) {
    let path = dir.join(domain.shard_file(0));
    let samples: Vec<Sample> = (0..n).map(|i| sample(i, domain)).collect();
    let mut w = ShardWriter::create(&path, domain, 0).unwrap();
    for s in &samples {
        w.append(s).unwrap();
    }
    let entry = w.finish().unwrap();
    assert_eq!((entry.samples, entry.bytes), (n, std::fs::metadata(&path).unwrap().len()));
    assert!(!splat::output::tmp_path(&path).exists(), "the temporary file is renamed");
    (path, entry.sha256, samples)
}

fn read_all(path: &Path, sha: Option<&str>) -> Result<Vec<Sample>, ShardError> {
    ShardReader::open(path, sha)?.collect()
}

#[test]
fn shards_read_back_with_the_reader_and_the_tar_command() {
    let dir = TempDir::new("shard-roundtrip");
    let (path, sha, samples) = write_shard(dir.path(), Domain::Synthetic, 3);
    assert_eq!(read_all(&path, Some(&sha)).unwrap(), samples, "bit-exact round trip");
    // The same samples give the same bytes (fixed mtime, fixed order).
    let again = TempDir::new("shard-roundtrip-2");
    assert_eq!(write_shard(again.path(), Domain::Synthetic, 3).1, sha);

    let listing = Command::new("tar").arg("-tf").arg(&path).output().expect("the tar command");
    assert!(listing.status.success());
    let names: Vec<String> = String::from_utf8(listing.stdout).unwrap().lines().map(String::from).collect();
    let want: Vec<String> = samples
        .iter()
        .flat_map(|s| synth::shard::MEMBER_SUFFIXES.iter().map(move |x| format!("{}.{x}", s.key)))
        .collect();
    assert_eq!(names, want);
    let json = Command::new("tar").arg("-xOf").arg(&path).arg("synthetic-0001.json").output().unwrap();
    let meta: serde_json::Value = serde_json::from_slice(&json.stdout).unwrap();
    assert_eq!(meta["domain"], "synthetic");
    assert_eq!(meta["grid"], 8);
    assert_eq!(meta["c2w"][3], serde_json::json!([0.0, 0.0, 0.0, 1.0]));
    let sha_cmd = Command::new("sha256sum").arg(&path).output().unwrap();
    assert!(String::from_utf8_lossy(&sha_cmd.stdout).starts_with(&sha), "sha256 as sha256sum computes it");
}

/// The Python interpreter for the interop check: `GRLOC_PYTHON`, else `python3`.
fn python() -> Option<String> {
    let py = std::env::var("GRLOC_PYTHON").unwrap_or_else(|_| "python3".into());
    Command::new(&py).arg("--version").output().ok().filter(|o| o.status.success()).map(|_| py)
}

const PY_TARFILE: &str = r#"
import json, sys, tarfile
samples = {}
with tarfile.open(sys.argv[1]) as t:
    for m in t.getmembers():
        assert m.isfile(), m.name
        key, ext = m.name.split(".", 1)
        samples.setdefault(key, {})[ext] = t.extractfile(m).read()
assert len(samples) == 3, samples.keys()
for key, s in samples.items():
    assert sorted(s) == ["depth.exr", "json", "points.exr", "rays.exr", "rgb.png"], sorted(s)
    meta = json.loads(s["json"])
    assert s["rgb.png"][:8] == b"\x89PNG\r\n\x1a\n"
    assert s["depth.exr"][:4] == b"\x76\x2f\x31\x01"  # OpenEXR magic
    assert meta["domain"] == "real" and meta["width"] == 24 and meta["height"] == 16
print("tarfile ok", len(samples))
"#;

const PY_WEBDATASET: &str = r#"
import json, sys
import webdataset as wds
n = 0
for s in wds.WebDataset(sys.argv[1], shardshuffle=False):
    meta = json.loads(s["json"])
    assert meta["grid"] == 8 and len(s["rays.exr"]) > 0 and s["__key__"].startswith("real-")
    n += 1
assert n == 3, n
print("webdataset ok", n)
"#;

#[test]
fn python_reads_a_shard_with_the_standard_library() {
    let Some(py) = python() else {
        eprintln!("no python3: skipping the Python interop check");
        return;
    };
    let dir = TempDir::new("shard-python");
    let (path, _, _) = write_shard(dir.path(), Domain::Real, 3);
    let out = Command::new(&py).arg("-c").arg(PY_TARFILE).arg(&path).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(String::from_utf8_lossy(&out.stdout).contains("tarfile ok 3"));
    let has_wds = Command::new(&py).args(["-c", "import webdataset"]).output().is_ok_and(|o| o.status.success());
    if has_wds {
        let out = Command::new(&py).arg("-c").arg(PY_WEBDATASET).arg(&path).output().unwrap();
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        assert!(String::from_utf8_lossy(&out.stdout).contains("webdataset ok 3"));
        eprintln!("{py}: tarfile and webdataset read the shard");
    } else {
        eprintln!("python has no webdataset module: checked with tarfile only (pip install webdataset for both)");
    }
}

#[test]
fn corrupt_shards_are_detected_and_named() {
    let dir = TempDir::new("shard-corrupt");
    let (path, sha, _) = write_shard(dir.path(), Domain::Synthetic, 3);
    let good = std::fs::read(&path).unwrap();

    // One flipped byte in the middle of the pixel data: the checksum catches it.
    let mut flipped = good.clone();
    flipped[good.len() / 2] ^= 0x40;
    std::fs::write(&path, &flipped).unwrap();
    let e = read_all(&path, Some(&sha)).unwrap_err();
    assert!(matches!(e, ShardError::Checksum { .. }), "{e}");
    assert!(e.to_string().contains("synthetic-000000.tar") && e.to_string().contains("sha256"), "{e}");

    // A flipped byte inside a JSON member, read without the checksum: the member is named.
    let at = find(&good, b"\"domain\"").unwrap();
    let mut bad_json = good.clone();
    bad_json[at + 1] = b'X';
    std::fs::write(&path, &bad_json).unwrap();
    let e = read_all(&path, None).unwrap_err().to_string();
    assert!(e.contains("synthetic-000000.tar: member synthetic-0000.json"), "{e}");
    let e = ShardReader::open(&path, None).unwrap().metas().unwrap_err().to_string();
    assert!(e.contains("synthetic-000000.tar: member synthetic-0000.json") && e.contains("not a sample description"), "{e}");

    // Truncated anywhere: in a member's data, at a block boundary, or just before the end
    // marker; with or without the checksum.
    for cut in [good.len() / 3, 512 * 7, good.len() - 600] {
        std::fs::write(&path, &good[..cut]).unwrap();
        assert!(read_all(&path, Some(&sha)).is_err(), "cut at {cut}");
        let e = read_all(&path, None).map(|v| v.len());
        assert!(e.is_err(), "cut at {cut}: read {e:?}");
        assert!(e.unwrap_err().to_string().contains("synthetic-000000.tar"));
    }
}

fn find(hay: &[u8], needle: &[u8]) -> Option<usize> {
    hay.windows(needle.len()).position(|w| w == needle)
}

/// A tar with one member named `name` (written into the header's bytes directly: the tar crate
/// itself refuses such names) of `size` claimed bytes and `data` actual bytes.
fn hostile_tar(path: &Path, name: &[u8], size: u64, data: &[u8]) {
    let mut h = tar::Header::new_ustar();
    h.as_old_mut().name[..name.len()].copy_from_slice(name);
    h.set_size(size);
    h.set_mode(0o644);
    h.set_entry_type(tar::EntryType::Regular);
    h.set_cksum();
    let mut bytes = h.as_bytes().to_vec();
    bytes.extend_from_slice(data);
    bytes.resize(bytes.len().div_ceil(512) * 512 + 1024, 0);
    std::fs::write(path, bytes).unwrap();
}

#[test]
fn unsafe_member_names_and_oversized_members_are_rejected() {
    let dir = TempDir::new("shard-hostile");
    let path = dir.path().join("real-000000.tar");
    for name in [&b"../evil.json"[..], b"/etc/evil.json", b"a/../../evil.json"] {
        hostile_tar(&path, name, 2, b"{}");
        let e = ShardReader::open(&path, None).err().expect("refused").to_string();
        assert!(e.contains("real-000000.tar: member") && (e.contains("..") || e.contains("absolute")), "{e}");
    }
    hostile_tar(&path, b"k.json", 1 << 40, b"{}");
    let e = ShardReader::open(&path, None).err().expect("refused").to_string();
    assert!(e.contains("member k.json") && e.contains("claims"), "{e}");
    assert!(!dir.path().join("evil.json").exists() && !Path::new("/etc/evil.json").exists());
}

/// A tar written by the `tar` crate (not [`ShardWriter`]) holding a byte or two under each
/// of `names`, or a symbolic link where the name starts with `@`.
fn tar_of(path: &Path, names: &[&str]) {
    let mut b = tar::Builder::new(std::fs::File::create(path).unwrap());
    for name in names {
        let mut h = tar::Header::new_ustar();
        h.set_mode(0o644);
        match name.strip_prefix('@') {
            Some(link) => {
                h.set_entry_type(tar::EntryType::Symlink);
                h.set_size(0);
                b.append_link(&mut h, link, "elsewhere").unwrap();
            }
            None => {
                h.set_size(2);
                b.append_data(&mut h, name, &b"{}"[..]).unwrap();
            }
        }
    }
    b.finish().unwrap();
}

/// The five members of sample `key`, in the writer's order.
fn whole(key: &str) -> Vec<String> {
    synth::shard::MEMBER_SUFFIXES.iter().map(|s| format!("{key}.{s}")).collect()
}

#[test]
fn members_are_grouped_into_whole_samples_or_refused() {
    let dir = TempDir::new("shard-grouping");
    let path = dir.path().join("real-000000.tar");
    let open = |names: Vec<String>| {
        tar_of(&path, &names.iter().map(String::as_str).collect::<Vec<_>>());
        ShardReader::open(&path, None).map(|r| r.remaining())
    };
    let refused = |names: Vec<String>| open(names).expect_err("refused").to_string();

    // Two whole samples, with a member of a suffix the reader does not use among them.
    let mut names = whole("a");
    names.insert(2, "a.txt".into());
    names.extend(whole("b"));
    assert_eq!(open(names).unwrap(), 2);

    // A sample that stops short: named by its first missing member, mid-shard and at the end.
    let e = refused(["a.json", "a.rgb.png", "b.json"].map(String::from).to_vec());
    assert!(e.contains("real-000000.tar: member a.depth.exr") && e.contains("missing from its sample"), "{e}");
    let e = refused(vec!["a.json".into()]);
    assert!(e.contains("member a.rgb.png") && e.contains("missing from its sample"), "{e}");

    // A member twice, and a key that comes back after another sample.
    let e = refused(["a.json", "a.json"].map(String::from).to_vec());
    assert!(e.contains("member a.json") && e.contains("appears twice"), "{e}");
    let e = refused([whole("a"), whole("b"), vec!["a.json".into()]].concat());
    assert!(e.contains("member a.json") && e.contains("key a appears again after other samples"), "{e}");

    // A link is not a member, whatever its name.
    let e = refused([whole("a"), vec!["@b.json".into()]].concat());
    assert!(e.contains("member b.json") && e.contains("only regular files"), "{e}");
}

#[test]
fn load_samples_follows_the_manifest_and_refuses_an_unfinished_one() {
    let dir = TempDir::new("shard-manifest");
    let (path, sha, samples) = write_shard(dir.path(), Domain::Real, 2);
    let bytes = std::fs::metadata(&path).unwrap().len();
    let entry = manifest::ShardEntry {
        file: "real-000000.tar".into(),
        domain: Domain::Real,
        index: 0,
        samples: 2,
        bytes,
        sha256: sha,
        first_key: samples[0].key.clone(),
        last_key: samples[1].key.clone(),
    };
    let planned = Planned { shards: 2, real_samples: 2, synthetic_samples: 1 };
    let mut m = Manifest::new(serde_json::json!({"test": 1}), planned, None);
    m.record(entry.clone());
    manifest::write_manifest(dir.path(), &m).unwrap();
    let e = load_samples(dir.path(), Domain::Real, true).unwrap_err().to_string();
    assert!(e.contains("manifest.json") && e.contains("1 of 2 planned shards"), "{e}");

    let (_, sha2, _) = write_shard(dir.path(), Domain::Synthetic, 1);
    let syn = std::fs::metadata(dir.path().join("synthetic-000000.tar")).unwrap().len();
    m.record(manifest::ShardEntry { file: "synthetic-000000.tar".into(), domain: Domain::Synthetic, index: 1, samples: 1, bytes: syn, sha256: sha2, first_key: String::new(), last_key: String::new() });
    manifest::write_manifest(dir.path(), &m).unwrap();
    assert_eq!(load_samples(dir.path(), Domain::Real, true).unwrap(), samples);
    assert_eq!(load_samples(dir.path(), Domain::Synthetic, false).unwrap().len(), 1);
    // The descriptions alone, as the whole samples hold them.
    let metas: Vec<SampleMeta> = samples.iter().map(|s| s.meta.clone()).collect();
    assert_eq!(load_metas(dir.path(), Domain::Real, true).unwrap(), metas);
    m.check_files(dir.path(), true).unwrap();

    // A count that disagrees with the shard is named.
    m.shards[0].samples = 3;
    m.planned.real_samples = 3;
    manifest::write_manifest(dir.path(), &m).unwrap();
    let e = load_samples(dir.path(), Domain::Real, false).unwrap_err().to_string();
    assert!(e.contains("real-000000.tar: holds 2 samples, the manifest says 3"), "{e}");
    let e = load_metas(dir.path(), Domain::Real, false).unwrap_err().to_string();
    assert!(e.contains("real-000000.tar: holds 2 samples, the manifest says 3"), "{e}");
}
