//! `trainer localize`: poses for query photos that have no ground truth, the toolkit's use
//! beyond the benchmarks. The queries come as a list with their cameras
//! ([`synth::dataset::queries`]); the poses go to a poses.json without `gt_c2w` or errors,
//! which `refine --queries` takes as its starts.
use std::path::PathBuf;
use std::time::Instant;

use anyhow::Result;
use synth::poses::{PoseEntry, PosesFile};

use crate::eval::{self, NetworkArgs, EVAL_BATCH};

#[derive(Clone, Debug, clap::Args)]
pub struct LocalizeArgs {
    #[command(flatten)]
    pub network: NetworkArgs,
    /// Query list, hloc's `queries_with_intrinsics.txt` format: `NAME MODEL WIDTH HEIGHT
    /// PARAMS[]` per line (a pinhole COLMAP camera), names relative to the list's folder.
    #[arg(long)]
    pub queries: PathBuf,
    /// poses.json to write.
    #[arg(long)]
    pub out: PathBuf,
}

pub fn run(args: &LocalizeArgs) -> Result<()> {
    let frames = synth::dataset::queries::read_queries(&args.queries)?;
    let network = eval::load_network(&args.network)?;
    let (net, norm) = (&network.meta.net, &network.meta.norm);
    let items = eval::items_of_frames(&frames, net, norm)?;
    let start = Instant::now();
    let poses = eval::predict(&network.net, &items, norm, EVAL_BATCH, &network.device);
    let per_frame_ms = start.elapsed().as_secs_f64() * 1e3 / items.len() as f64;
    let file = PosesFile {
        convention: synth::poses::CONVENTION.to_string(),
        poses: frames.iter().zip(&poses).map(|(f, c2w)| PoseEntry::new(f.name.clone(), *c2w)).collect(),
    };
    synth::poses::write_poses(&args.out, &file)?;
    for e in &file.poses {
        let c = e.c2w.w_axis.truncate();
        let view = e.c2w.z_axis.truncate();
        println!("{}: centre [{:.3}, {:.3}, {:.3}], looking along [{:.3}, {:.3}, {:.3}]", e.name, c.x, c.y, c.z, view.x, view.y, view.z);
    }
    println!("{} queries, {per_frame_ms:.1} ms per frame (batch {EVAL_BATCH}, {:?}); wrote {}", items.len(), network.backend, args.out.display());
    Ok(())
}
