//! The run key: the settings a checkpoint must share with a run to be resumed (or counted
//! as that run's finished result).
use anyhow::Result;

use super::checkpoint::{source_checkpoint, MODEL_FILE};
use super::{FitArgs, DEFAULT_DOMAIN_LR_MULT, DEFAULT_DROP_PATH, DEFAULT_WB_JITTER};

/// The settings a checkpoint must share with this run to be resumed: the shards by content
/// (the manifest's [`content_digest`](synth::shard::manifest::Manifest::content_digest)), so
/// the same set under another folder resumes and a re-rendered one does not, then the
/// training settings. Settings added later append to it only when set, so checkpoints
/// written before them still resume.
pub(super) fn run_key(args: &FitArgs) -> Result<String> {
    let manifest = synth::shard::manifest::read_manifest(&args.shards)?;
    Ok(format!("shards {}|{}", manifest.content_digest(), settings_key(args)?))
}

/// The key of checkpoints written before the shards were keyed by content: the shards'
/// path in place of their digest. Such a checkpoint still resumes from the same path.
fn path_run_key(args: &FitArgs) -> Result<String> {
    Ok(format!("{}|{}", args.shards.display(), settings_key(args)?))
}

/// Whether a checkpoint keyed `stored` belongs to the run of `args`, whose [`run_key`] is
/// `key` (by either key).
pub(super) fn same_run(stored: &str, key: &str, args: &FitArgs) -> Result<bool> {
    Ok(stored == key || stored == path_run_key(args)?)
}

/// Every setting of [`run_key`] but the shards.
pub(super) fn settings_key(args: &FitArgs) -> Result<String> {
    let mut key = format!(
        "{}|{}|{}|{}|{}|{}|{}|{}|{}|{}|{}|{}|{}",
        args.variant.as_str(),
        args.backbone,
        args.epochs,
        args.batch_size,
        args.peak_lr(),
        args.warmup_fraction,
        args.domain_weight,
        args.no_da,
        args.max_synthetic,
        args.seed,
        args.jitter,
        args.rot_aug,
        args.rot_aug_prob
    );
    if let Some(n) = args.real_per_step {
        key.push_str(&format!("|real-per-step {n}"));
    }
    if args.drop_path != DEFAULT_DROP_PATH {
        key.push_str(&format!("|drop-path {}", args.drop_path));
    }
    if args.ema_decay > 0.0 {
        key.push_str(&format!("|ema {}", args.ema_decay));
    }
    if args.wb_jitter != DEFAULT_WB_JITTER {
        key.push_str(&format!("|wb-jitter {}", args.wb_jitter));
    }
    if args.wb_jitter_real_only {
        key.push_str("|wb-jitter-real-only");
    }
    if args.domain_lr_mult != DEFAULT_DOMAIN_LR_MULT {
        key.push_str(&format!("|domain-lr-mult {}", args.domain_lr_mult));
    }
    // The start weights by content: another file under the same name is another run.
    if let Some(file) = &args.pretrained {
        key.push_str(&format!("|pretrained {}", synth::shard::sha256_file(file)?));
    }
    if let Some(out) = &args.init_from {
        let dir = source_checkpoint(out)?;
        key.push_str(&format!("|init-from {}", synth::shard::sha256_file(&dir.join(MODEL_FILE))?));
    }
    Ok(key)
}

#[cfg(test)]
mod tests {
    use std::path::Path;

    use synth::shard::Domain;

    use super::super::args::testing::{parse, Cli};
    use super::*;
    use clap::Parser;

    /// `--pretrained` keys the run by the file's content: the same bytes under another name
    /// resume, other bytes under the same name start afresh.
    #[test]
    fn the_run_key_holds_the_pretrained_files_content() {
        let dir = std::env::temp_dir().join(format!("trainer-key-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let (a, b) = (dir.join("a.safetensors"), dir.join("b.safetensors"));
        std::fs::write(&a, b"weights one").unwrap();
        std::fs::write(&b, b"weights one").unwrap();
        let key = |f: &Path| settings_key(&parse(&["--pretrained", f.to_str().unwrap()])).unwrap();
        let (ka, kb) = (key(&a), key(&b));
        assert_eq!(ka, kb);
        assert_ne!(ka, settings_key(&parse(&[])).unwrap());
        std::fs::write(&a, b"weights two").unwrap();
        assert_ne!(key(&a), kb);
        let err = settings_key(&parse(&["--pretrained", dir.join("none").to_str().unwrap()])).unwrap_err();
        assert!(format!("{err:#}").contains("none"), "{err:#}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    fn manifest_with(shas: &[&str]) -> synth::shard::manifest::Manifest {
        use synth::shard::manifest::{Manifest, Planned, ShardEntry};
        let planned = Planned { shards: shas.len(), real_samples: shas.len(), synthetic_samples: 0 };
        let mut m = Manifest::new(serde_json::json!({}), planned, None);
        for (index, sha) in shas.iter().enumerate() {
            let file = format!("real-{index:06}.tar");
            m.record(ShardEntry { file, domain: Domain::Real, index, samples: 1, bytes: 1, sha256: sha.to_string(), first_key: String::new(), last_key: String::new() });
        }
        m
    }

    /// The shards are keyed by content: the same manifest in two folders is one run, another
    /// shard's checksum another; a checkpoint keyed by path (written before) still matches.
    #[test]
    fn the_run_key_holds_the_shards_content_not_their_folder() {
        let root = std::env::temp_dir().join(format!("trainer-shards-key-{}", std::process::id()));
        let (a, b) = (root.join("a"), root.join("b"));
        for dir in [&a, &b] {
            std::fs::create_dir_all(dir).unwrap();
            synth::shard::manifest::write_manifest(dir, &manifest_with(&["00", "11"])).unwrap();
        }
        let args = |dir: &Path| Cli::try_parse_from(["fit", "--shards", dir.to_str().unwrap(), "--out", "out"]).unwrap().fit;
        let (ka, kb) = (run_key(&args(&a)).unwrap(), run_key(&args(&b)).unwrap());
        assert_eq!(ka, kb);
        // The digest by an independent path: sha256sum over the same lines.
        let lines = "real-000000.tar 00\nreal-000001.tar 11\n";
        let out = std::process::Command::new("sh").arg("-c").arg(format!("printf '{lines}' | sha256sum")).output().expect("sh runs");
        let digest = String::from_utf8_lossy(&out.stdout).split_whitespace().next().unwrap_or_default().to_string();
        assert_eq!(digest.len(), 64, "sha256sum printed {:?}", String::from_utf8_lossy(&out.stdout));
        assert!(ka.starts_with(&format!("shards {digest}|")), "{ka} vs {digest}");
        synth::shard::manifest::write_manifest(&b, &manifest_with(&["00", "12"])).unwrap();
        assert_ne!(run_key(&args(&b)).unwrap(), ka);
        // A checkpoint of the path key resumes from its path only.
        let legacy = format!("{}|{}", a.display(), settings_key(&args(&a)).unwrap());
        let kb = run_key(&args(&b)).unwrap();
        assert!(same_run(&legacy, &ka, &args(&a)).unwrap());
        assert!(!same_run(&legacy, &kb, &args(&b)).unwrap());
        assert!(same_run(&ka, &ka, &args(&a)).unwrap());
        let err = run_key(&args(&root.join("none"))).unwrap_err();
        assert!(format!("{err:#}").contains("none"), "{err:#}");
        std::fs::remove_dir_all(&root).unwrap();
    }
}
