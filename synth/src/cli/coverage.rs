//! `synth coverage`: how far each test frame stands from the cameras a network was trained on
//! (the real training frames, and with `--shards` the synthetic views too), the score of the
//! nearest trained-on pose as an oracle estimate, and, for each `METHOD=poses.json`, its errors
//! by how well covered the frames are. Tells a regressor that has not learned its training
//! views (errors far above the oracle's even where a trained-on camera stands within a few cm)
//! from test frames the training set does not reach (perturbation range too small).
//! Printed and written as Markdown + JSON, with an error CDF PNG of the methods beside the
//! oracles.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use glam::DMat4;
use serde::Serialize;

use crate::cli::compare::{parse_method, write_report};
use crate::coverage::{nearest_camera, Nearest};
use crate::dataset::{DatasetArgs, Split};
use crate::poses::{format_table, median, pose_error, read_poses, summarize, ErrorSummary};
use crate::shard::{load_metas, Domain};

/// Coverage bins the methods' errors are reported in: equal thirds of the test frames by their
/// radius to the nearest trained-on camera.
const COVERAGE_BINS: usize = 3;

#[derive(Clone, Debug, clap::Args)]
pub struct Args {
    /// The scene: its test split is scored, its training split is the real trained-on set.
    #[command(flatten)]
    pub dataset: DatasetArgs,
    /// Shard folder of `synth render`: its synthetic views join the trained-on cameras.
    #[arg(long)]
    pub shards: Option<PathBuf>,
    /// Score the synthetic samples of this shard folder instead of the test split (held-out
    /// views, or renders `--around test`); methods are `trainer eval-shards` poses, named by
    /// sample key.
    #[arg(long)]
    pub queries: Option<PathBuf>,
    /// `METHOD=poses.json` estimates of the test frames, scored by coverage bin.
    #[arg(value_parser = parse_method)]
    pub methods: Vec<(String, PathBuf)>,
    /// Markdown report to write; its JSON goes beside it (`.json`) and the CDF as `.cdf.png`.
    #[arg(long)]
    pub out: Option<PathBuf>,
}

/// One test frame's nearest trained-on cameras.
#[derive(Debug, Serialize)]
struct FrameCoverage {
    name: String,
    /// Among the real training frames.
    real: Nearest,
    /// Among the real training frames and the synthetic views (`None` without `--shards`).
    #[serde(skip_serializing_if = "Option::is_none")]
    all: Option<Nearest>,
}

impl FrameCoverage {
    /// The nearest of everything trained on.
    fn trained(&self) -> &Nearest {
        self.all.as_ref().unwrap_or(&self.real)
    }
}

/// One method's (cm, deg) error on each test frame, in test-split order; `None` where its
/// poses.json has no entry.
struct MethodErrors {
    name: String,
    errors: Vec<Option<(f64, f64)>>,
}

impl MethodErrors {
    fn present(&self) -> Vec<(f64, f64)> {
        self.errors.iter().flatten().copied().collect()
    }
}

/// One method's median errors in one coverage bin.
#[derive(Debug, Serialize)]
struct BinRow {
    method: String,
    /// Radius range (cm / deg) of the bin's frames.
    radius_from: f64,
    radius_to: f64,
    summary: ErrorSummary,
}

#[derive(Debug, Serialize)]
struct Report {
    test_frames: usize,
    real_cameras: usize,
    synthetic_cameras: usize,
    /// The oracles: the nearest trained-on pose taken as the estimate.
    oracle_real: ErrorSummary,
    #[serde(skip_serializing_if = "Option::is_none")]
    oracle_all: Option<ErrorSummary>,
    /// Median radius to the nearest trained-on camera.
    median_radius: f64,
    bins: Vec<BinRow>,
    frames: Vec<FrameCoverage>,
}

pub fn run(args: &Args) -> Result<()> {
    let dataset = args.dataset.open()?;
    let test: Vec<(String, DMat4)> = match &args.queries {
        Some(dir) => query_cameras(dir)?,
        None => dataset.frames(Split::Test).iter().map(|f| (f.name.clone(), f.camera.c2w)).collect(),
    };
    if test.is_empty() {
        bail!("{}: no frames to score", args.queries.as_deref().unwrap_or(&dataset.root).display());
    }
    let real: Vec<DMat4> = dataset.frames(Split::Train).iter().map(|f| f.camera.c2w).collect();
    if real.is_empty() {
        bail!("{}: the training split has no frames to measure coverage against", dataset.root.display());
    }
    let synthetic = match &args.shards {
        Some(dir) => synthetic_cameras(dir)?,
        None => Vec::new(),
    };
    let frames = frame_coverage(&test, &real, &synthetic, args.shards.is_some());
    let methods: Vec<MethodErrors> = args.methods.iter().map(|(m, p)| Ok(MethodErrors { name: m.clone(), errors: method_errors(p, &test)? })).collect::<Result<_>>()?;
    let report = report(frames, real.len(), synthetic.len(), &methods);
    let md = markdown(&report, &methods);
    print!("{md}");
    if let Some(out) = &args.out {
        write_outputs(out, &md, &report, &methods)?;
    }
    Ok(())
}

/// The synthetic views' cameras (`[n]` camera-to-world) from the shards' sample descriptions.
fn synthetic_cameras(dir: &Path) -> Result<Vec<DMat4>> {
    crate::shard::manifest::check_training_shards(dir)?;
    let metas = load_metas(dir, Domain::Synthetic, false).with_context(|| format!("reading the synthetic shards in {}", dir.display()))?;
    Ok(metas.iter().map(|m| m.camera().c2w).collect())
}

/// The query samples (`[n]` sample key, camera-to-world): the synthetic views of `dir`.
fn query_cameras(dir: &Path) -> Result<Vec<(String, DMat4)>> {
    let read = |reader: crate::shard::ShardReader| reader.keys_and_metas();
    let rows = crate::shard::load_each_shard(dir, Domain::Synthetic, false, read).with_context(|| format!("reading the query shards in {}", dir.display()))?;
    Ok(rows.into_iter().map(|(key, m)| (key, m.camera().c2w)).collect())
}

/// Each test frame's nearest real training camera, and nearest of real + synthetic.
fn frame_coverage(test: &[(String, DMat4)], real: &[DMat4], synthetic: &[DMat4], with_synthetic: bool) -> Vec<FrameCoverage> {
    let all: Vec<DMat4> = real.iter().chain(synthetic).copied().collect();
    test.iter()
        .map(|(name, gt)| FrameCoverage {
            name: name.clone(),
            real: nearest_camera(gt, real).expect("training cameras checked non-empty"),
            all: with_synthetic.then(|| nearest_camera(gt, &all).expect("non-empty")),
        })
        .collect()
}

/// A method's (cm, deg) error on each test frame (in `test` order; `None` where its file has no
/// entry), scored against the dataset's ground truth (not the file's own `gt_c2w`). An entry
/// for a frame outside the test split is an error: the file belongs to another scene or split.
fn method_errors(path: &Path, test: &[(String, DMat4)]) -> Result<Vec<Option<(f64, f64)>>> {
    let poses = read_poses(path)?;
    if let Some(p) = poses.poses.iter().find(|p| !test.iter().any(|(n, _)| *n == p.name)) {
        bail!("{}: frame {} is not among the frames scored (the scene's test split, or the --queries samples; another scene or split?)", path.display(), p.name);
    }
    let errors: Vec<Option<(f64, f64)>> = test.iter().map(|(name, gt)| poses.get(name).map(|p| pose_error(&p.c2w, gt))).collect();
    if errors.iter().all(Option::is_none) {
        bail!("{}: no entry for any test frame", path.display());
    }
    Ok(errors)
}

fn report(frames: Vec<FrameCoverage>, real_cameras: usize, synthetic_cameras: usize, methods: &[MethodErrors]) -> Report {
    let oracle = |pick: fn(&FrameCoverage) -> Option<&Nearest>| {
        let e: Vec<(f64, f64)> = frames.iter().filter_map(pick).map(|n| (n.t_cm, n.r_deg)).collect();
        summarize(&e)
    };
    let radii: Vec<f64> = frames.iter().map(|f| f.trained().radius()).collect();
    Report {
        test_frames: frames.len(),
        real_cameras,
        synthetic_cameras,
        oracle_real: oracle(|f| Some(&f.real)),
        oracle_all: frames.iter().any(|f| f.all.is_some()).then(|| oracle(|f| f.all.as_ref())),
        median_radius: median(&radii),
        bins: methods.iter().flat_map(|m| bin_rows(&m.name, &radii, &m.errors)).collect(),
        frames,
    }
}

/// A method's errors in [`COVERAGE_BINS`] bins of equal frame counts, by radius.
fn bin_rows(method: &str, radii: &[f64], errors: &[Option<(f64, f64)>]) -> Vec<BinRow> {
    let mut order: Vec<usize> = (0..radii.len()).collect();
    order.sort_by(|&a, &b| radii[a].total_cmp(&radii[b]));
    let n = order.len();
    (0..COVERAGE_BINS)
        .filter_map(|b| {
            let members = &order[b * n / COVERAGE_BINS..(b + 1) * n / COVERAGE_BINS];
            let first = *members.first()?;
            let last = *members.last()?;
            let e: Vec<(f64, f64)> = members.iter().filter_map(|&i| errors[i]).collect();
            Some(BinRow { method: method.to_string(), radius_from: radii[first], radius_to: radii[last], summary: summarize(&e) })
        })
        .collect()
}

fn markdown(r: &Report, methods: &[MethodErrors]) -> String {
    let mut md = format!(
        "{} test frames; trained-on cameras: {} real training frames, {} synthetic views\n\n",
        r.test_frames, r.real_cameras, r.synthetic_cameras
    );
    md.push_str("The nearest trained-on pose as the estimate (an oracle, chosen with the ground truth):\n\n");
    let mut rows: Vec<(&str, &ErrorSummary)> = vec![("nearest real training frame", &r.oracle_real)];
    if let Some(all) = &r.oracle_all {
        rows.push(("nearest real or synthetic view", all));
    }
    let summaries: Vec<ErrorSummary> = methods.iter().map(|m| summarize(&m.present())).collect();
    rows.extend(methods.iter().zip(&summaries).map(|(m, s)| (m.name.as_str(), s)));
    md.push_str(&format_table(&rows));
    md.push_str(&format!("\nMedian radius to the nearest trained-on camera: {:.2} (cm and deg)\n", r.median_radius));
    if !r.bins.is_empty() {
        md.push_str("\n| method | radius to the nearest trained-on camera | n | median cm | median deg |\n|---|---|---|---|---|\n");
        for b in &r.bins {
            md.push_str(&format!("| {} | {:.2}-{:.2} | {} | {:.2} | {:.2} |\n", b.method, b.radius_from, b.radius_to, b.summary.n, b.summary.median_t_cm, b.summary.median_r_deg));
        }
    }
    md
}

fn write_outputs(out: &Path, md: &str, report: &Report, methods: &[MethodErrors]) -> Result<()> {
    let pairs = |pick: fn(&FrameCoverage) -> Option<&Nearest>| report.frames.iter().filter_map(pick).map(|n| (n.t_cm, n.r_deg)).collect::<Vec<_>>();
    let mut curves: Vec<(&str, Vec<(f64, f64)>)> = vec![("oracle: nearest real", pairs(|f| Some(&f.real)))];
    if report.oracle_all.is_some() {
        curves.push(("oracle: nearest real or synthetic", pairs(|f| f.all.as_ref())));
    }
    curves.extend(methods.iter().map(|m| (m.name.as_str(), m.present())));
    write_report(out, md, report, "pose error CDF: methods and the nearest trained-on pose", &curves)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bins_split_the_frames_into_equal_thirds_by_radius() {
        let radii = [5.0, 1.0, 9.0, 3.0, 7.0, 2.0];
        let errors: Vec<Option<(f64, f64)>> = radii.iter().map(|&r| Some((10.0 * r, r))).collect();
        let bins = bin_rows("m", &radii, &errors);
        let got: Vec<(f64, f64, usize, f64)> = bins.iter().map(|b| (b.radius_from, b.radius_to, b.summary.n, b.summary.median_t_cm)).collect();
        assert_eq!(got, [(1.0, 2.0, 2, 15.0), (3.0, 5.0, 2, 40.0), (7.0, 9.0, 2, 80.0)]);
    }
}
