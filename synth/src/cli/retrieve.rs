//! `synth retrieve`: the image-retrieval baseline ([`crate::retrieval`]). Every frame of a
//! split takes the pose of the most similar image in a shard folder (its real training frames
//! and synthetic views: what a network trained on those shards saw). Writes poses.json
//! (DESIGN.md, with the ground truth and errors) for `synth compare`, `synth coverage` and
//! `refine --init`, prints the median / recall table and writes `<out>.cdf.png`.

use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use rayon::prelude::*;

use crate::dataset::{DatasetArgs, Split};
use crate::poses::{format_table, summarize, write_poses, PoseEntry, PosesFile, CONVENTION};
use crate::retrieval::{best_match, tiny_image, TinyImage};
use crate::shard::{load_each_shard, Domain, ShardReader};

#[derive(Clone, Debug, clap::Args)]
pub struct Args {
    /// The scene whose frames are localised.
    #[command(flatten)]
    pub dataset: DatasetArgs,
    /// Shard folder of `synth render`: the retrieval database.
    #[arg(long)]
    pub shards: PathBuf,
    /// Which split to localise.
    #[arg(long, value_enum, default_value_t = Split::Test)]
    pub split: Split,
    /// Search the real samples only (the training frames), not the synthetic views.
    #[arg(long)]
    pub real_only: bool,
    /// poses.json to write.
    #[arg(long)]
    pub out: PathBuf,
}

/// The database: each sample's descriptor, pose and a name for the poses.json note.
struct Database {
    descriptors: Vec<TinyImage>,
    entries: Vec<(String, glam::DMat4)>,
}

pub fn run(args: &Args) -> Result<()> {
    let dataset = args.dataset.open()?;
    let frames = dataset.frames(args.split);
    if frames.is_empty() {
        bail!("{}: the {:?} split has no frames", dataset.root.display(), args.split);
    }
    let db = database(args)?;
    let size = (db.descriptors[0].width, db.descriptors[0].height);
    let results: Vec<Result<PoseEntry>> = frames
        .par_iter()
        .map(|f| {
            let q = tiny_image(&f.load_rgb()?);
            if (q.width, q.height) != size {
                bail!("{}: its thumbnail is {}x{}, the shards' {}x{}: the images have another aspect ratio (another scene?)", f.image.display(), q.width, q.height, size.0, size.1);
            }
            let (i, s) = best_match(&q, &db.descriptors).expect("database checked non-empty");
            let (name, c2w) = &db.entries[i];
            let mut e = PoseEntry::new(f.name.clone(), *c2w);
            e.gt_c2w = Some(f.camera.c2w);
            e.note = Some(format!("retrieved {name} (similarity {s:.3})"));
            Ok(e)
        })
        .collect();
    let mut file = PosesFile { convention: CONVENTION.to_string(), poses: results.into_iter().collect::<Result<_>>()? };
    file.fill_errors();
    write_poses(&args.out, &file)?;
    let errors = file.errors();
    let label = if args.real_only { "retrieval (real frames)" } else { "retrieval (real + synthetic)" };
    print!("{}", format_table(&[(label, &summarize(&errors))]));
    let cdf = args.out.with_extension("cdf.png");
    crate::plots::error_cdf_png(&cdf, &format!("{} {label}", dataset.name), &[(label, errors)])?;
    println!("{} frames against {} images; wrote {} and {}", file.poses.len(), db.entries.len(), args.out.display(), cdf.display());
    Ok(())
}

/// The shards' samples as descriptors and poses (real first, then synthetic), read one shard
/// at a time so that the pixels of only one are held.
fn database(args: &Args) -> Result<Database> {
    crate::shard::manifest::check_training_shards(&args.shards)?;
    let domains: &[Domain] = if args.real_only { &[Domain::Real] } else { &[Domain::Real, Domain::Synthetic] };
    let mut rows: Vec<(TinyImage, String, glam::DMat4)> = Vec::new();
    for &d in domains {
        let read = |reader: ShardReader| reader.map(|s| s.map(|s| (tiny_image(&s.rgb), format!("{} ({})", s.key, s.meta.source), s.meta.camera().c2w))).collect();
        rows.extend(load_each_shard(&args.shards, d, false, read).with_context(|| format!("reading the {d} shards in {}", args.shards.display()))?);
    }
    let Some(first) = rows.first() else {
        bail!("{}: the shards hold no samples to retrieve from", args.shards.display());
    };
    let size = (first.0.width, first.0.height);
    if let Some(k) = rows.iter().position(|r| (r.0.width, r.0.height) != size) {
        bail!("{}: sample {} has another aspect ratio than sample {}", args.shards.display(), rows[k].1, rows[0].1);
    }
    let (descriptors, entries) = rows.into_iter().map(|(t, name, c2w)| (t, (name, c2w))).unzip();
    Ok(Database { descriptors, entries })
}
