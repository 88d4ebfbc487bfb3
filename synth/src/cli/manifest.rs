//! `synth manifest`: after the parts of a render (`synth render --shard-index I --num-shards
//! K`, one per machine) have finished, joins their `manifest.part-I-of-K.json` into
//! `manifest.json`, checks every shard's size and sha256, and writes the contact sheet. With
//! `manifest.json` already there and no parts, it only validates.

use std::path::PathBuf;

use anyhow::Result;

use crate::shard::manifest::{self, MANIFEST_FILE};

#[derive(Clone, Debug, clap::Args)]
pub struct Args {
    /// Shard folder that the parts rendered into.
    #[arg(long)]
    pub out: PathBuf,
    /// Skip the sha256 check of every shard (sizes are still checked).
    #[arg(long)]
    pub no_verify: bool,
}

pub fn run(args: &Args) -> Result<()> {
    let dir = args.out.as_path();
    let has_parts = std::fs::read_dir(dir)
        .map_err(|e| crate::shard::ShardError::io(dir, e))?
        .filter_map(|e| e.ok())
        .any(|e| e.file_name().to_string_lossy().starts_with("manifest.part-"));
    let m = if has_parts { manifest::merge_parts(dir)? } else { manifest::read_manifest(dir)? };
    let path = dir.join(MANIFEST_FILE);
    m.check_complete(&path)?;
    m.check_files(dir, !args.no_verify)?;
    if has_parts {
        manifest::write_manifest(dir, &m)?;
    }
    let sheet = super::render::write_contact_sheet(dir, &m)?;
    println!(
        "{}: {} shards, {} real + {} synthetic samples, {}; {}",
        path.display(),
        m.shards.len(),
        m.samples(crate::shard::Domain::Real),
        m.samples(crate::shard::Domain::Synthetic),
        if args.no_verify { "sizes checked" } else { "sha256 verified" },
        sheet.display()
    );
    Ok(())
}
