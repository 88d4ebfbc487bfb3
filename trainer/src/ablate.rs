//! `trainer ablate`: the paper's ablation table ("Ablation studies") on one scene: every row
//! trained with `trainer fit`'s settings and evaluated on the same split, everything else
//! equal. Writes `ablation.md` (the paper's layout: median cm / deg per row), `ablation.json`
//! and `ablation.png` (bars), and reuses rows already trained (each row is a resumable fit).
use std::path::PathBuf;

use anyhow::Result;
use serde::Serialize;
use synth::poses::ErrorSummary;

use crate::eval::{self, EvalArgs, SplitArg};
use crate::model::Variant;
use crate::train::{self, FitArgs};

/// The table's rows in the paper's order: (label, variant, backbone override, no-DA).
pub fn rows(backbone: &str) -> Vec<(&'static str, Variant, String, bool)> {
    let vit = format!("vit-{}", backbone.trim_start_matches("vit-"));
    vec![
        ("ViT", Variant::Grloc, vit, false),
        ("W/o DA", Variant::Grloc, backbone.to_string(), true),
        ("APR", Variant::Apr, backbone.to_string(), false),
        ("GR-only", Variant::GrOnly, backbone.to_string(), false),
        ("W/o point", Variant::NoPoint, backbone.to_string(), false),
        ("W/o ray", Variant::NoRay, backbone.to_string(), false),
        ("Share", Variant::Shared, backbone.to_string(), false),
        ("GRLoc", Variant::Grloc, backbone.to_string(), false),
    ]
}

#[derive(Clone, Debug, clap::Args)]
pub struct AblateArgs {
    /// Training settings shared by every row (`--out` is the ablation folder; each row trains
    /// into a subfolder).
    #[command(flatten)]
    pub fit: FitArgs,
    /// Scene whose test split every row is evaluated on.
    #[command(flatten)]
    pub dataset: synth::dataset::DatasetArgs,
    /// Only these rows (labels as in the table, comma-separated); default all.
    #[arg(long, value_delimiter = ',')]
    pub only: Vec<String>,
}

#[derive(Serialize)]
struct Row {
    label: String,
    variant: String,
    backbone: String,
    no_da: bool,
    median_t_cm: f64,
    median_r_deg: f64,
    within_5cm_5deg: f64,
    frames: usize,
}

fn slug(label: &str) -> String {
    label.to_lowercase().replace('/', "").replace(' ', "-")
}

pub fn run(args: &AblateArgs) -> Result<()> {
    let mut results = Vec::new();
    for (label, variant, backbone, no_da) in rows(&args.fit.backbone) {
        if !args.only.is_empty() && !args.only.iter().any(|o| o == label) {
            continue;
        }
        let out = args.fit.out.join(slug(label));
        let fit = FitArgs { out: out.clone(), variant, backbone: backbone.clone(), no_da, ..args.fit.clone() };
        eprintln!("== {label}: trainer fit --variant {} --backbone {backbone}{}", variant.as_str(), if no_da { " --no-da" } else { "" });
        train::run(&fit)?;
        let poses = out.join("poses.json");
        let eval_args = EvalArgs { checkpoint: out.clone(), dataset: args.dataset.clone(), split: SplitArg::Test, out: poses.clone(), backend: args.fit.backend };
        eval::run(&eval_args)?;
        let file = synth::poses::read_poses(&poses)?;
        let s: ErrorSummary = synth::poses::summarize(&file.errors());
        results.push(Row {
            label: label.to_string(),
            variant: variant.as_str().into(),
            backbone,
            no_da,
            median_t_cm: s.median_t_cm,
            median_r_deg: s.median_r_deg,
            within_5cm_5deg: s.within_5cm_5deg,
            frames: s.n,
        });
    }
    write_outputs(&args.fit.out, &results)
}

fn write_outputs(dir: &std::path::Path, rows: &[Row]) -> Result<()> {
    let mut md = String::from("| | median cm / deg | 5cm/5deg |\n|---|---|---|\n");
    for r in rows {
        md.push_str(&format!("| {} | {:.2}/{:.2} | {:.1}% |\n", r.label, r.median_t_cm, r.median_r_deg, 100.0 * r.within_5cm_5deg));
    }
    print!("{md}");
    crate::write_file(&dir.join("ablation.md"), md.as_bytes())?;
    crate::write_file(&dir.join("ablation.json"), serde_json::to_string_pretty(rows)?.as_bytes())?;
    let bars: Vec<(String, f64, f64)> = rows.iter().map(|r| (r.label.clone(), r.median_t_cm, r.median_r_deg)).collect();
    let png: PathBuf = dir.join("ablation.png");
    synth::plots::bar_pairs_png(&png, "ablation: median error", &bars)?;
    println!("wrote {}, ablation.json, ablation.png", dir.join("ablation.md").display());
    Ok(())
}
