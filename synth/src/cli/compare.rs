//! `synth compare`: one result table from several poses.json files (e.g. `trainer eval`'s and
//! `refine`'s), printed and written as Markdown + JSON, with an error CDF PNG of every method.
//! Errors come from each file's `gt_c2w` (recomputed, not trusted from `t_err_cm`). `--axes` adds
//! a second table, the errors in the true camera's axes and the slide-yaw coupling
//! ([`crate::axes`]), and a scatter of signed yaw against sideways error (`.axes.png`).

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use serde::Serialize;

use crate::axes::{format_axes_table, summarize_axes, AxisSummary};
use crate::poses::{format_table, read_poses, summarize, ErrorSummary};

#[derive(Clone, Debug, clap::Args)]
pub struct Args {
    /// `METHOD=poses.json`, one per method, in table order (e.g. `GRLoc=poses.json
    /// GRLoc_ref=refined.json`).
    #[arg(required = true, value_parser = parse_method)]
    pub methods: Vec<(String, PathBuf)>,
    /// Markdown table to write; its JSON goes beside it (`.json`) and the CDF as `.cdf.png`.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Also split each method's errors into the true camera's axes (pitch / yaw / roll, right /
    /// down / forward) with the yaw-sideways coupling, as a second table and `.axes.png`.
    #[arg(long)]
    pub axes: bool,
}

pub(crate) fn parse_method(s: &str) -> Result<(String, PathBuf), String> {
    match s.split_once('=') {
        Some((m, p)) if !m.is_empty() && !p.is_empty() => Ok((m.to_string(), PathBuf::from(p))),
        _ => Err(format!("expected METHOD=poses.json, got {s:?}")),
    }
}

/// One table row as written to the JSON.
#[derive(Debug, Serialize)]
pub struct Row {
    pub method: String,
    pub file: String,
    #[serde(flatten)]
    pub summary: ErrorSummary,
    /// With `--axes` only.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub axes: Option<AxisSummary>,
}

/// Signed (yaw deg, sideways cm) of every scored entry, for the scatter.
type YawSlide = Vec<(f64, f64)>;

pub fn run(args: &Args) -> Result<()> {
    let mut rows = Vec::new();
    let mut curves = Vec::new();
    let mut slides: Vec<YawSlide> = Vec::new();
    for (method, path) in &args.methods {
        let poses = read_poses(path)?;
        let errors = poses.errors();
        if errors.is_empty() {
            bail!("{}: no entry has a ground truth (gt_c2w) to score against", path.display());
        }
        let axes = if args.axes {
            let e = poses.axis_errors();
            if e.len() != errors.len() {
                bail!("{}: --axes needs every scored entry's gt_c2w ({} of {} have one)", path.display(), e.len(), errors.len());
            }
            slides.push(e.iter().map(|a| (a.rot_deg.y, a.t_cm.x)).collect());
            Some(summarize_axes(&e))
        } else {
            None
        };
        rows.push(Row { method: method.clone(), file: path.display().to_string(), summary: summarize(&errors), axes });
        curves.push((method.as_str(), errors));
    }
    let mut table = format_table(&rows.iter().map(|r| (r.method.as_str(), &r.summary)).collect::<Vec<_>>());
    if args.axes {
        let axes: Vec<(&str, &AxisSummary)> = rows.iter().filter_map(|r| r.axes.as_ref().map(|a| (r.method.as_str(), a))).collect();
        table.push_str("\nError in the true camera's axes (medians of |error|; pivot: the distance ahead that the yaw-sideways coupling turns the camera about):\n\n");
        table.push_str(&format_axes_table(&axes));
    }
    print!("{table}");
    if let Some(out) = &args.out {
        write_outputs(out, &table, &rows, &curves)?;
        if args.axes {
            let series: Vec<(&str, YawSlide)> = rows.iter().map(|r| r.method.as_str()).zip(slides).collect();
            write_scatter(out, &series)?;
        }
    }
    Ok(())
}

fn write_outputs(out: &Path, table: &str, rows: &[Row], curves: &[(&str, Vec<(f64, f64)>)]) -> Result<()> {
    write_report(out, table, rows, "pose error CDF", curves)
}

/// `out` with `.axes.png`: signed yaw against signed sideways error, one colour per method.
fn write_scatter(out: &Path, series: &[(&str, YawSlide)]) -> Result<()> {
    let path = out.with_extension("axes.png");
    crate::plots::scatter_png(&path, "yaw against sideways error", "yaw error (deg, + turns right)", "sideways error (cm, + right)", series)?;
    println!("wrote {}", path.display());
    Ok(())
}

/// `out` (Markdown), its JSON beside it (`.json`) and an error CDF of `curves` (`.cdf.png`),
/// each written atomically (the folder is made if missing).
pub(crate) fn write_report<T: Serialize + ?Sized>(out: &Path, markdown: &str, json: &T, cdf_title: &str, curves: &[(&str, Vec<(f64, f64)>)]) -> Result<()> {
    let json = serde_json::to_string_pretty(json).context("serialising the table")?;
    if let Some(dir) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    let json_path = out.with_extension("json");
    let cdf_path = out.with_extension("cdf.png");
    splat::output::write_atomic(out, |tmp| std::fs::write(tmp, markdown).with_context(|| format!("writing {}", tmp.display())))?;
    splat::output::write_atomic(&json_path, |tmp| std::fs::write(tmp, &json).with_context(|| format!("writing {}", tmp.display())))?;
    crate::plots::error_cdf_png(&cdf_path, cdf_title, curves)?;
    println!("wrote {}, {} and {}", out.display(), json_path.display(), cdf_path.display());
    Ok(())
}
