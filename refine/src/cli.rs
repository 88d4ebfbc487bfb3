//! The `refine` command: reads `poses.json` (or builds one by perturbing the ground truth),
//! refines every pose against a fitted splat model, writes the refined `poses.json`
//! atomically, prints the before/after table and writes the report (error CDF, a few
//! query | initial render | refined render strips, `summary.json`).
//!
//! The poses name frames of a scene (`--scene`: their images, cameras and ground truth) or
//! query photos without ground truth (`--queries`, the list `trainer localize` read).
//!
//! Every input is checked before anything is written: the poses file (named errors from
//! [`synth::poses::read_poses`]), that every pose names a frame of the scene or a query of the
//! list, and the PLY. A killed run resumes from its journal (`<out stem>.progress.jsonl`,
//! [`crate::journal`]).

use std::collections::HashMap;
use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context, Result};
use glam::DMat4;
use indicatif::{ProgressBar, ProgressStyle};
use rand::SeedableRng;
use serde::Serialize;
use splat::camera::Camera;
use splat::gpu::GpuContext;
use synth::dataset::{Dataset, DatasetArgs, Frame, Split};
use synth::poses::{format_table, read_poses, summarize, write_poses, ErrorSummary, PoseEntry, PosesFile};

use crate::journal::{journal_path, Done, Found, Journal, RunKey};
use crate::matcher::MatcherKind;
use crate::{clean_pose, synthetic, Mode, RefineConfig, Refiner};

/// Query | initial render | refined render strips written by default.
pub const DEFAULT_EXAMPLES: usize = 3;

#[derive(Clone, Debug, clap::Parser)]
#[command(name = "refine", version, about = "GRLoc_ref: refine camera poses against a fitted 3DGS model (render, match, PnP-RANSAC)")]
pub struct Args {
    /// Initial poses (poses.json of DESIGN.md, e.g. `trainer eval`'s output).
    #[arg(long, required_unless_present = "perturb_from_gt", conflicts_with = "perturb_from_gt")]
    pub init: Option<PathBuf>,
    /// Instead of --init: start from the ground truth of --split's frames, each moved by exactly
    /// CM centimetres and turned by DEG degrees in random directions (seeded by --seed); the start
    /// poses are written next to --out as `<out>.init.json`.
    #[arg(long, num_args = 2, value_names = ["CM", "DEG"])]
    pub perturb_from_gt: Option<Vec<f64>>,
    /// Split used by --perturb-from-gt.
    #[arg(long, value_enum, default_value_t = Split::Test)]
    pub split: Split,
    /// The fitted model (INRIA PLY, e.g. `synth fit`'s scene.ply).
    #[arg(long)]
    pub splat: PathBuf,
    /// The scene whose frames --init names (or --perturb-from-gt draws from).
    #[command(flatten)]
    pub dataset: Option<DatasetArgs>,
    /// Instead of --scene: query photos without ground truth, the list `trainer localize` read
    /// (hloc's `queries_with_intrinsics.txt`: `NAME MODEL WIDTH HEIGHT PARAMS[]` per line); --init
    /// names its images.
    #[arg(long, conflicts_with_all = ["scene", "perturb_from_gt"])]
    pub queries: Option<PathBuf>,
    /// Refined poses [default: refined.json].
    #[arg(long, default_value = "refined.json")]
    pub out: PathBuf,
    /// Report folder (CDF PNG, example strips, summary.json) [default: <out without .json>_report].
    #[arg(long)]
    pub report: Option<PathBuf>,
    /// Refinement mode.
    #[arg(long, value_enum, default_value_t = Mode::Matcher)]
    pub mode: Mode,
    /// Matcher (matcher mode).
    #[arg(long, value_enum, default_value_t = MatcherKind::Lk)]
    pub matcher: MatcherKind,
    /// Wide-baseline matcher of a pass where --matcher finds no pose (a start beyond its reach).
    #[arg(long, value_enum, default_value_t = MatcherKind::Sift)]
    pub coarse: MatcherKind,
    /// Every pass uses --matcher only (no wide-baseline fallback).
    #[arg(long)]
    pub no_coarse: bool,
    /// A refined pose further than this from its start is rejected (cm).
    #[arg(long, default_value_t = RefineConfig::default().max_shift_cm)]
    pub max_shift_cm: f64,
    /// A refined pose turned further than this from its start is rejected (degrees).
    #[arg(long, default_value_t = RefineConfig::default().max_shift_deg)]
    pub max_shift_deg: f64,
    /// Fewest PnP inliers for a wide-baseline (--coarse) pose, a start for the fine passes.
    #[arg(long, default_value_t = RefineConfig::default().coarse_min_inliers)]
    pub coarse_min_inliers: usize,
    /// The wide-baseline matcher matches luma only, not also the opponent-colour planes
    /// (R-G, R+G-2B).
    #[arg(long)]
    pub coarse_luma_only: bool,
    /// With a value > 0, a refined pose stands only if a fine pass into it or from it moved
    /// less than this (cm), i.e. it is a fixed point of the loop; otherwise the initial pose is
    /// kept. For initial poses already within a few cm (1.5 measured); 0 (default) is off.
    #[arg(long, default_value_t = RefineConfig::default().fixed_point_cm)]
    pub fixed_point_cm: f64,
    /// Most render-match-solve passes (matcher mode).
    #[arg(long, default_value_t = RefineConfig::default().passes)]
    pub passes: usize,
    /// Fewest PnP inliers for a pose to be accepted.
    #[arg(long, default_value_t = crate::pnp::PnpConfig::default().min_inliers)]
    pub min_inliers: usize,
    /// Adam steps per image scale (photometric mode).
    #[arg(long, default_value_t = crate::photometric::PhotometricConfig::default().steps)]
    pub photometric_steps: usize,
    /// Refine only the first N poses.
    #[arg(long)]
    pub limit: Option<usize>,
    /// Query | initial render | refined render strips to write.
    #[arg(long, default_value_t = DEFAULT_EXAMPLES)]
    pub examples: usize,
    /// Seed of --perturb-from-gt and of RANSAC.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Adapter (index or name substring).
    #[arg(long)]
    pub adapter: Option<String>,
}

/// Where the posed images come from: a scene's frames, with their ground truth, or a query
/// list, without.
pub enum Frames {
    Scene { scene: String, dataset: Box<Dataset> },
    /// `index`: each query's position in `frames` by name.
    Queries { list: PathBuf, frames: Vec<Frame>, index: HashMap<String, usize> },
}

impl Frames {
    /// `--scene`'s dataset or `--queries`' list, whichever was given.
    pub fn open(args: &Args) -> Result<Frames> {
        match (&args.dataset, &args.queries) {
            (Some(d), None) => Ok(Frames::Scene { scene: d.scene.clone(), dataset: Box::new(d.open()?) }),
            (None, Some(list)) => {
                let frames = synth::dataset::queries::read_queries(list)?;
                let index = frames.iter().enumerate().map(|(i, f)| (f.name.clone(), i)).collect();
                Ok(Frames::Queries { list: list.clone(), frames, index })
            }
            _ => bail!("give --scene (the scene's frames, with their ground truth) or --queries LIST (photos without)"),
        }
    }

    /// The image and camera that a pose names.
    pub fn get(&self, name: &str) -> Option<&Frame> {
        match self {
            Frames::Scene { dataset, .. } => dataset.frame(name),
            Frames::Queries { frames, index, .. } => index.get(name).map(|&i| &frames[i]),
        }
    }

    /// The ground-truth pose of `name`: a scene frame's; a query has none.
    pub fn ground_truth(&self, name: &str) -> Option<DMat4> {
        match self {
            Frames::Scene { dataset, .. } => dataset.frame(name).map(|f| f.camera.c2w),
            Frames::Queries { .. } => None,
        }
    }

    /// `scene NAME` or `query list FILE`, for messages.
    pub fn describe(&self) -> String {
        match self {
            Frames::Scene { scene, .. } => format!("scene {scene}"),
            Frames::Queries { list, .. } => format!("query list {}", list.display()),
        }
    }
}

/// What `summary.json` holds.
#[derive(Serialize)]
struct Summary {
    mode: Mode,
    matcher: MatcherKind,
    poses: usize,
    kept_initial: usize,
    before: Option<ErrorSummary>,
    after: Option<ErrorSummary>,
    seconds_per_query_mean: f64,
    seconds_per_query_median: f64,
    adapter: String,
}

fn report_dir(args: &Args) -> PathBuf {
    args.report.clone().unwrap_or_else(|| {
        let stem = args.out.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_else(|| "refined".into());
        args.out.with_file_name(format!("{stem}_report"))
    })
}

fn init_path(out: &Path) -> PathBuf {
    let stem = out.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_else(|| "refined".into());
    out.with_file_name(format!("{stem}.init.json"))
}

/// `query | initial render | refined render`.
fn strip(query: &image::RgbImage, a: &image::RgbImage, b: &image::RgbImage) -> image::RgbImage {
    let (w, h) = query.dimensions();
    let mut out = image::RgbImage::new(3 * w, h);
    for (k, img) in [query, a, b].into_iter().enumerate() {
        image::imageops::replace(&mut out, img, (k as u32 * w) as i64, 0);
    }
    out
}

/// The refine stages, in order: inputs (all checked before anything is written), the
/// journal of an earlier run, the refinement, then the outputs (poses first, then the report).
pub fn run(args: &Args) -> Result<()> {
    let frames = Frames::open(args)?;
    // Made now, so that a path that cannot be written fails before the refinement, not after.
    if let Some(dir) = args.out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("creating the output folder {}", dir.display()))?;
    }
    let poses = initial_poses(args, &frames)?;
    let gaussians = splat::ply::read_ply(&args.splat)?;
    if args.perturb_from_gt.is_some() {
        write_poses(&init_path(&args.out), &poses)?;
    }
    let cfg = refine_config(args);
    let key = run_key(args, &poses, &cfg)?;
    let ctx = GpuContext::new(args.adapter.as_deref())?;
    let adapter = ctx.describe();
    let mut refiner = Refiner::new(ctx, &gaussians, cfg)?;
    // Opened last of the inputs: a run that cannot start leaves no journal.
    let path = journal_path(&args.out);
    let (mut journal, done, found) = Journal::open(&path, &key)?;
    match found {
        Found::Resumed => eprintln!("{}: resuming, {} of {} poses already refined", path.display(), done.len(), poses.poses.len()),
        Found::Replaced => eprintln!("{}: from another run (its poses, model, settings or program differ); starting afresh", path.display()),
        Found::Nothing => {}
    }
    let started = Instant::now();
    let results = refine_all(&mut refiner, &frames, &poses, done, &mut journal)?;
    let refined = refined_poses(&poses, &results);
    write_poses(&args.out, &refined)?;
    journal.finish()?;
    let seconds = started.elapsed().as_secs_f64();
    write_report(args, &mut refiner, &frames, &poses, &refined, &results, adapter, seconds)
}

/// The initial poses, checked: read from `--init` or drawn around the ground truth, every name
/// a frame of the scene (or a query of the list), cut to `--limit`, with ground truth and
/// errors where known.
fn initial_poses(args: &Args, frames: &Frames) -> Result<PosesFile> {
    let mut poses = match (&args.init, &args.perturb_from_gt, frames) {
        (Some(path), _, _) => read_poses(path)?,
        (None, Some(v), Frames::Scene { dataset, scene }) => perturbed_ground_truth(args, dataset, scene, v[0], v[1])?,
        (None, Some(_), Frames::Queries { .. }) => bail!("--perturb-from-gt needs ground truth: give --scene, not --queries"),
        (None, None, _) => bail!("give --init poses.json or --perturb-from-gt CM DEG"),
    };
    let unknown: Vec<&str> = poses.poses.iter().filter(|p| frames.get(&p.name).is_none()).map(|p| p.name.as_str()).collect();
    if !unknown.is_empty() {
        let shown: Vec<&str> = unknown.iter().take(5).copied().collect();
        bail!(
            "{}: {} pose(s) name frames that {} does not have: {}{}",
            args.init.as_ref().map_or("--perturb-from-gt".into(), |p| p.display().to_string()),
            unknown.len(),
            frames.describe(),
            shown.join(", "),
            if unknown.len() > shown.len() { ", ..." } else { "" }
        );
    }
    if let Some(n) = args.limit {
        poses.poses.truncate(n);
    }
    if let Frames::Queries { list, .. } = frames {
        drop_ground_truth(&mut poses, list);
    }
    for p in &mut poses.poses {
        if p.gt_c2w.is_none() {
            p.gt_c2w = frames.ground_truth(&p.name);
        }
    }
    poses.fill_errors();
    Ok(poses)
}

/// A query has no ground truth: whatever `--init` carries (say, `trainer eval`'s poses of the
/// same images) is dropped, with a line saying so, rather than reported as the refined
/// poses' errors.
fn drop_ground_truth(poses: &mut PosesFile, list: &Path) {
    let carried = poses.poses.iter().filter(|p| p.gt_c2w.is_some() || p.t_err_cm.is_some() || p.r_err_deg.is_some()).count();
    if carried > 0 {
        eprintln!("--queries {}: dropping the ground truth that {carried} entries of --init carry (queries have none)", list.display());
    }
    for p in &mut poses.poses {
        (p.gt_c2w, p.t_err_cm, p.r_err_deg) = (None, None, None);
    }
}

/// `--perturb-from-gt CM DEG`: every frame of `--split` at its ground truth moved by exactly
/// `cm` and turned by exactly `deg`, in directions drawn from `--seed`.
fn perturbed_ground_truth(args: &Args, dataset: &Dataset, scene: &str, cm: f64, deg: f64) -> Result<PosesFile> {
    if !(cm.is_finite() && deg.is_finite() && cm >= 0.0 && deg >= 0.0) {
        bail!("--perturb-from-gt {cm} {deg}: both must be non-negative numbers");
    }
    let mut rng = rand_pcg::Pcg64::seed_from_u64(args.seed);
    let frames = dataset.frames(args.split);
    if frames.is_empty() {
        bail!("the {} split of {scene} has no frames", args.split.as_str());
    }
    let poses = frames
        .iter()
        .map(|f| {
            let mut e = PoseEntry::new(f.name.clone(), synthetic::perturb_pose(&f.camera.c2w, cm, deg, &mut rng));
            e.gt_c2w = Some(f.camera.c2w);
            e
        })
        .collect();
    Ok(PosesFile { poses, ..Default::default() })
}

/// The refinement settings the flags give; every other field at its default.
fn refine_config(args: &Args) -> RefineConfig {
    RefineConfig {
        mode: args.mode,
        passes: args.passes,
        matcher: crate::matcher::MatcherConfig { kind: args.matcher, ..Default::default() },
        coarse: (!args.no_coarse).then_some(args.coarse),
        coarse_min_inliers: args.coarse_min_inliers,
        coarse_colour: !args.coarse_luma_only,
        fixed_point_cm: args.fixed_point_cm,
        max_shift_cm: args.max_shift_cm,
        max_shift_deg: args.max_shift_deg,
        pnp: crate::pnp::PnpConfig { min_inliers: args.min_inliers, seed: args.seed, ..Default::default() },
        photometric: crate::photometric::PhotometricConfig { steps: args.photometric_steps, ..Default::default() },
        ..Default::default()
    }
}

/// What a journal must match to be resumed (see [`crate::journal`]).
fn run_key(args: &Args, poses: &PosesFile, cfg: &RefineConfig) -> Result<RunKey> {
    let program = std::env::current_exe().context("locating the refine program")?;
    Ok(RunKey {
        init: poses.poses.iter().map(|p| (p.name.clone(), p.c2w.to_cols_array())).collect(),
        splat_sha256: synth::shard::sha256_file(&args.splat)?,
        // A query list's content too: its cameras are the intrinsics every result used.
        dataset: match &args.queries {
            Some(list) => format!("queries {} sha256 {}", list.display(), synth::shard::sha256_file(list)?),
            None => format!("{:?}", args.dataset),
        },
        config: format!("{cfg:?}"),
        program_sha256: synth::shard::sha256_file(&program)?,
    })
}

/// Refines every pose the journal does not hold yet, recording each in it as it finishes; all
/// results in the order of `poses`.
fn refine_all(refiner: &mut Refiner, frames: &Frames, poses: &PosesFile, mut done: Vec<Done>, journal: &mut Journal) -> Result<Vec<Done>> {
    let n = poses.poses.len();
    let tty = std::io::stderr().is_terminal();
    let bar = if tty { ProgressBar::new(n as u64) } else { ProgressBar::hidden() };
    bar.set_style(ProgressStyle::with_template("{bar:30} {pos}/{len} {per_sec} eta {eta} {msg}").expect("template"));
    bar.set_position(done.len() as u64);
    for (i, entry) in poses.poses.iter().enumerate().skip(done.len()) {
        let frame = frames.get(&entry.name).expect("checked by initial_poses");
        let query = frame.load_rgb()?;
        let init = Camera { c2w: clean_pose(&entry.c2w), ..frame.camera };
        let out = refiner.refine(&query, &init).with_context(|| format!("refining {}", entry.name))?;
        let result = Done { name: entry.name.clone(), c2w: out.c2w.to_cols_array(), kept_initial: out.kept_initial, note: out.note, seconds: out.seconds };
        journal.append(&result)?;
        let msg = match &entry.gt_c2w {
            Some(gt) => {
                let (t0, r0) = synth::poses::pose_error(&entry.c2w, gt);
                let (t1, r1) = synth::poses::pose_error(&out.c2w, gt);
                format!("{}: {t0:.2} cm {r0:.2} deg -> {t1:.2} cm {r1:.2} deg ({:.2} s)", entry.name, out.seconds)
            }
            None => format!("{}: {:.2} s", entry.name, out.seconds),
        };
        if tty {
            bar.set_message(msg);
            bar.inc(1);
        } else {
            eprintln!("[{}/{n}] {msg}{}", i + 1, result.note.as_deref().map(|s| format!(" ({s})")).unwrap_or_default());
        }
        done.push(result);
    }
    bar.finish_and_clear();
    Ok(done)
}

/// The initial poses with the refined ones in their place, errors recomputed.
fn refined_poses(poses: &PosesFile, results: &[Done]) -> PosesFile {
    let mut refined = poses.clone();
    for (entry, result) in refined.poses.iter_mut().zip(results) {
        entry.c2w = result.c2w();
        if result.note.is_some() {
            entry.note = result.note.clone();
        }
    }
    refined.fill_errors();
    refined
}

/// The before/after table (printed), and the report folder: error CDF, example strips and
/// `summary.json`. `seconds`: this run's refinement (a resumed run's, not the journal's).
#[allow(clippy::too_many_arguments)]
fn write_report(
    args: &Args,
    refiner: &mut Refiner,
    frames: &Frames,
    poses: &PosesFile,
    refined: &PosesFile,
    results: &[Done],
    adapter: String,
    seconds: f64,
) -> Result<()> {
    let (before, after) = (poses.errors(), refined.errors());
    let label = method_label(args);
    let summary = Summary::new(args, &before, &after, results, adapter);
    summary.print(&label, seconds);
    println!("wrote {}", args.out.display());
    let dir = report_dir(args);
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    if !before.is_empty() {
        synth::plots::error_cdf_png(&dir.join("error_cdf.png"), "pose error CDF", &[("initial", before), (label.as_str(), after)])?;
    }
    write_examples(&dir, args.examples, refiner, frames, poses, refined)?;
    let text = serde_json::to_string_pretty(&summary)?;
    splat::output::write_atomic(&dir.join("summary.json"), |tmp| Ok(std::fs::write(tmp, text.as_bytes())?))?;
    println!("report in {}", dir.display());
    Ok(())
}

/// The refined poses' name in the table and the CDF: the mode and its matchers.
fn method_label(args: &Args) -> String {
    match args.mode {
        Mode::Matcher if !args.no_coarse && args.coarse != args.matcher => format!("refined (matcher, {:?} + {:?})", args.matcher, args.coarse).to_lowercase(),
        Mode::Matcher => format!("refined (matcher, {:?})", args.matcher).to_lowercase(),
        Mode::Photometric => "refined (photometric)".to_string(),
    }
}

impl Summary {
    /// `before`, `after`: the initial and refined poses' errors (empty without ground truth).
    fn new(args: &Args, before: &[(f64, f64)], after: &[(f64, f64)], results: &[Done], adapter: String) -> Self {
        let secs: Vec<f64> = results.iter().map(|o| o.seconds).collect();
        Summary {
            mode: args.mode,
            matcher: args.matcher,
            poses: results.len(),
            kept_initial: results.iter().filter(|d| d.kept_initial).count(),
            before: (!before.is_empty()).then(|| summarize(before)),
            after: (!after.is_empty()).then(|| summarize(after)),
            seconds_per_query_mean: secs.iter().sum::<f64>() / secs.len().max(1) as f64,
            seconds_per_query_median: synth::poses::median(&secs),
            adapter,
        }
    }

    /// The run's line and, with ground truth, the before/after table.
    fn print(&self, label: &str, seconds: f64) {
        println!(
            "{} poses refined ({seconds:.1} s this run, {:.2} s per query, median {:.2} s); {} kept their initial pose",
            self.poses, self.seconds_per_query_mean, self.seconds_per_query_median, self.kept_initial
        );
        if let (Some(b), Some(a)) = (&self.before, &self.after) {
            print!("{}", format_table(&[("initial", b), (label, a)]));
        } else {
            println!("(no ground truth: no error table)");
        }
    }
}

/// `example_{name}.png` for the first `count` poses: the query beside renders from its initial
/// and its refined pose.
fn write_examples(
    dir: &std::path::Path,
    count: usize,
    refiner: &mut Refiner,
    frames: &Frames,
    poses: &PosesFile,
    refined: &PosesFile,
) -> Result<()> {
    for (entry, start) in refined.poses.iter().zip(&poses.poses).take(count) {
        let frame = frames.get(&entry.name).expect("checked by initial_poses");
        let query = frame.load_rgb()?;
        let init_c2w: DMat4 = clean_pose(&start.c2w);
        let a = refiner.render(&Camera { c2w: init_c2w, ..frame.camera })?.rgb8();
        let b = refiner.render(&Camera { c2w: entry.c2w, ..frame.camera })?.rgb8();
        let name: String = entry.name.chars().map(|c| if c.is_ascii_alphanumeric() || c == '-' { c } else { '_' }).collect();
        splat::output::write_png(&dir.join(format!("example_{name}.png")), &strip(&query, &a, &b))?;
    }
    Ok(())
}
