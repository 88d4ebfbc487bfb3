//! `trainer ablate`: the paper's ablation table ("Ablation studies") on one scene: every row
//! trained with `trainer fit`'s settings and evaluated on the same split, everything else
//! equal. Writes `ablation.md` (the paper's layout: median cm / deg per row; over several
//! seeds each row's mean, spread and [`permutation`] p against GRLoc), `ablation.json` and
//! `ablation.png` (bars; over several seeds, each mean with a whisker over its seeds), and
//! reuses rows already trained (each row is a resumable fit) and scored (`ROW/score.json`).
//! The table holds every row and seed the folder has finished with the same settings, not
//! only those asked for this time.
mod permutation;

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use synth::plots::Bar;
use synth::poses::ErrorSummary;

use crate::eval::{self, EvalArgs, SplitArg};
use crate::model::Variant;
use crate::train::{self, FitArgs};
use permutation::format_p;

/// One line of the paper's ablation table: the network it trains.
#[derive(Clone, Debug)]
pub struct TableRow {
    pub label: &'static str,
    pub variant: Variant,
    /// The row's backbone: the table's, or its ViT twin for the "ViT" row.
    pub backbone: String,
    pub no_da: bool,
}

/// The table's rows in the paper's order.
pub fn rows(backbone: &str) -> Vec<TableRow> {
    let vit = format!("vit-{}", backbone.trim_start_matches("vit-"));
    let row = |label, variant, backbone: &str, no_da| TableRow { label, variant, backbone: backbone.to_string(), no_da };
    vec![
        row("ViT", Variant::Grloc, &vit, false),
        row("W/o DA", Variant::Grloc, backbone, true),
        row("APR", Variant::Apr, backbone, false),
        row("GR-only", Variant::GrOnly, backbone, false),
        row("W/o point", Variant::NoPoint, backbone, false),
        row("W/o ray", Variant::NoRay, backbone, false),
        row("Share", Variant::Shared, backbone, false),
        row(BASE_LABEL, Variant::Grloc, backbone, false),
    ]
}

/// What a call does with one seed of one row.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
enum SeedTodo {
    /// Asked for: trained (resumed, or restarted with `--restart`) unless finished.
    Train,
    /// Not asked for, and found finished with these settings: only scored (from its cache).
    Finished,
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
    /// Train only these rows (labels as in the table, comma-separated); default all. Rows
    /// and seeds that OUT already holds finished with the same settings stay in the table
    /// (neither trained nor scored again: their score is read from `score.json` while their
    /// checkpoint and the eval settings are unchanged), so a table can be filled a row at a
    /// time.
    #[arg(long, value_delimiter = ',')]
    pub only: Vec<String>,
    /// Train every row once per seed (comma-separated), each into `ROW/seed-S`, and add the
    /// mean over the seeds; empty: `--seed` alone, into `ROW`. Seeds trained before into
    /// `ROW/seed-S` with the same settings join the table too.
    #[arg(long, value_delimiter = ',')]
    pub seeds: Vec<u64>,
}

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
struct Row {
    label: String,
    /// `None` for a single-seed table (the row trained with `--seed`).
    seed: Option<u64>,
    variant: String,
    backbone: String,
    no_da: bool,
    median_t_cm: f64,
    median_r_deg: f64,
    within_5cm_5deg: f64,
    frames: usize,
    /// Seconds the row's training took (its checkpoint's curve; summed over resumes); a seed
    /// mean's is the mean.
    train_seconds: f64,
    /// A seed mean's spread over its seeds; `None` on a per-seed row.
    #[serde(skip_serializing_if = "Option::is_none")]
    spread: Option<Spread>,
}

/// How far one label's seeds scatter: at the CPU budget the seeds of one row differ by up to
/// 26 cm (BENCHMARKS.md, trainer, session 22), more than many rows' means do, so a mean is
/// read beside its spread.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
struct Spread {
    seeds: usize,
    /// Sample standard deviation (n - 1) of the per-seed medians; 0 for one seed.
    sd_t_cm: f64,
    sd_r_deg: f64,
    min_t_cm: f64,
    max_t_cm: f64,
    min_r_deg: f64,
    max_r_deg: f64,
    /// Against GRLoc's seeds (on every other label's mean, where both have seeds): the exact
    /// two-sided permutation p of the difference of the means, and the smallest p their seed
    /// counts allow.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    vs_grloc: Option<VsGrloc>,
}

/// A row's seeds against GRLoc's ([`permutation::permutation_p`] of each error's medians).
#[derive(Clone, Copy, Debug, Serialize, Deserialize, PartialEq)]
struct VsGrloc {
    p_t: f64,
    p_r: f64,
    min_p: f64,
}

impl VsGrloc {
    /// `None` for GRLoc itself, or where the splits are too many to enumerate.
    fn of(group: &[&Row], grloc: &[&Row]) -> Option<VsGrloc> {
        if group.first().is_none_or(|r| r.label == BASE_LABEL) {
            return None;
        }
        let medians = |rows: &[&Row], f: fn(&Row) -> f64| rows.iter().map(|r| f(r)).collect::<Vec<f64>>();
        let p = |f: fn(&Row) -> f64| permutation::permutation_p(&medians(group, f), &medians(grloc, f));
        Some(VsGrloc { p_t: p(|r| r.median_t_cm)?, p_r: p(|r| r.median_r_deg)?, min_p: permutation::min_p(group.len(), grloc.len()) })
    }
}

/// The row the others are tested against.
const BASE_LABEL: &str = "GRLoc";

impl Spread {
    fn of(group: &[&Row]) -> Spread {
        let t: Vec<f64> = group.iter().map(|r| r.median_t_cm).collect();
        let r: Vec<f64> = group.iter().map(|r| r.median_r_deg).collect();
        let min = |v: &[f64]| v.iter().copied().fold(f64::INFINITY, f64::min);
        let max = |v: &[f64]| v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        Spread { seeds: group.len(), sd_t_cm: sample_sd(&t), sd_r_deg: sample_sd(&r), min_t_cm: min(&t), max_t_cm: max(&t), min_r_deg: min(&r), max_r_deg: max(&r), vs_grloc: None }
    }
}

impl Row {
    /// The row's bar in `ablation.png`. A seed mean's label carries its seed count, its
    /// whiskers span its seeds' medians and its dots are those medians (the rows of `seeds`
    /// under its label).
    fn bar(&self, seeds: &[Row]) -> Bar {
        let spread = self.spread.as_ref().filter(|s| s.seeds > 1);
        let points = match spread {
            Some(_) => seeds.iter().filter(|r| r.label == self.label && r.seed.is_some()).map(|r| (r.median_t_cm, r.median_r_deg)).collect(),
            None => Vec::new(),
        };
        Bar {
            label: spread.map_or_else(|| self.label.clone(), |s| format!("{} ({})", self.label, s.seeds)),
            t_cm: self.median_t_cm,
            r_deg: self.median_r_deg,
            t_range: spread.map(|s| (s.min_t_cm, s.max_t_cm)),
            r_range: spread.map(|s| (s.min_r_deg, s.max_r_deg)),
            points,
        }
    }
}

fn sample_sd(v: &[f64]) -> f64 {
    if v.len() < 2 {
        return 0.0;
    }
    let mean = v.iter().sum::<f64>() / v.len() as f64;
    (v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (v.len() - 1) as f64).sqrt()
}

fn slug(label: &str) -> String {
    label.to_lowercase().replace('/', "").replace(' ', "-")
}

pub fn run(args: &AblateArgs) -> Result<()> {
    if args.fit.no_da {
        // Each row fixes its own DA switch (only "W/o DA" trains without it): a global
        // --no-da would be silently overridden row by row.
        bail!("trainer ablate: --no-da is set per row (the \"W/o DA\" row trains without DA, every other row with it); pick rows with --only, or train one variant without DA with `trainer fit --no-da`");
    }
    let table = rows(&args.fit.backbone);
    if let Some(unknown) = args.only.iter().find(|o| !table.iter().any(|r| r.label == o.as_str())) {
        bail!("trainer ablate --only {unknown:?}: no such row; the rows are {}", table.iter().map(|r| format!("{:?}", r.label)).collect::<Vec<_>>().join(", "));
    }
    let asked_seeds: Vec<Option<u64>> = if args.seeds.is_empty() { vec![None] } else { args.seeds.iter().map(|&s| Some(s)).collect() };
    let mut results = Vec::new();
    for row in table {
        let asked = args.only.is_empty() || args.only.iter().any(|o| o == row.label);
        let mut seeds: Vec<(Option<u64>, SeedTodo)> = if asked { asked_seeds.iter().map(|&s| (s, SeedTodo::Train)).collect() } else { Vec::new() };
        for seed in trained_seeds(args, row.label)? {
            if !seeds.iter().any(|(s, _)| *s == seed) && train::is_finished(&row_fit_args(args, &row, seed))? {
                eprintln!("== {}{}: trained before in {} with these settings; in the table", row.label, seed.map(|s| format!(" seed {s}")).unwrap_or_default(), args.fit.out.display());
                seeds.push((seed, SeedTodo::Finished));
            }
        }
        seeds.sort();
        for (seed, todo) in seeds {
            results.push(train_and_score(args, &row, seed, todo)?);
        }
    }
    write_outputs(&args.fit.out, &Settings::of(&args.fit), &results)
}

/// The row folder of `label` at `seed` (`None`: the single-seed layout, `OUT/ROW`).
fn row_dir(args: &AblateArgs, label: &str, seed: Option<u64>) -> PathBuf {
    let dir = args.fit.out.join(slug(label));
    match seed {
        Some(s) => dir.join(format!("seed-{s}")),
        None => dir,
    }
}

/// The seeds of `label` that `OUT` holds a row folder for, in this table's layout: `seed-S`
/// folders when `--seeds` is given, else the row folder itself (`None`). Whether each is a
/// finished run of this table's settings is for [`train::is_finished`] to say.
fn trained_seeds(args: &AblateArgs, label: &str) -> Result<Vec<Option<u64>>> {
    let dir = row_dir(args, label, None);
    if args.seeds.is_empty() {
        return Ok(if dir.is_dir() { vec![None] } else { Vec::new() });
    }
    let Ok(entries) = std::fs::read_dir(&dir) else { return Ok(Vec::new()) };
    let mut seeds = Vec::new();
    for entry in entries {
        let name = entry.with_context(|| format!("reading {}", dir.display()))?.file_name();
        if let Some(seed) = name.to_str().and_then(|n| n.strip_prefix("seed-")).and_then(|s| s.parse().ok()) {
            seeds.push(Some(seed));
        }
    }
    Ok(seeds)
}

/// `trainer fit`'s settings for one row at one seed: the table's, with the row's network.
fn row_fit_args(args: &AblateArgs, row: &TableRow, seed: Option<u64>) -> FitArgs {
    FitArgs {
        out: row_dir(args, row.label, seed),
        variant: row.variant,
        backbone: row.backbone.clone(),
        no_da: row.no_da,
        seed: seed.unwrap_or(args.fit.seed),
        ..args.fit.clone()
    }
}

/// One row at one seed: `trainer fit` where `todo` says to train (resumed, or restarted
/// with `--restart`; skipped when already finished), then `trainer eval` on the test split
/// unless this checkpoint was scored with the same settings before.
fn train_and_score(args: &AblateArgs, table_row: &TableRow, seed: Option<u64>, todo: SeedTodo) -> Result<Row> {
    let TableRow { label, variant, ref backbone, no_da } = *table_row;
    let fit = row_fit_args(args, table_row, seed);
    let out = fit.out.clone();
    let seed_note = seed.map(|s| format!(" --seed {s}")).unwrap_or_default();
    eprintln!("== {label}: trainer fit --variant {} --backbone {backbone}{}{seed_note}", variant.as_str(), if no_da { " --no-da" } else { "" });
    if todo == SeedTodo::Train && (fit.restart || !train::is_finished(&fit)?) {
        train::run(&fit)?;
    }
    let eval_args = EvalArgs {
        network: eval::NetworkArgs { checkpoint: out.clone(), backend: args.fit.backend, weights: eval::WeightsArg::Ema },
        dataset: args.dataset.clone(),
        split: SplitArg::Test,
        out: out.join("poses.json"),
    };
    let key = eval_key(&eval_args, &out)?;
    if let Some(row) = key.as_deref().and_then(|k| cached_score(&out, k, label, seed)) {
        eprintln!("   scored before: {} (same checkpoint, same eval settings)", out.join(SCORE_JSON).display());
        return Ok(row);
    }
    eval::run(&eval_args)?;
    let row = scored_row(table_row, seed, &eval_args.out, &out)?;
    if let Some(eval_key) = key {
        let cached = CachedScore { eval_key, row: row.clone() };
        crate::write_file(&out.join(SCORE_JSON), serde_json::to_string_pretty(&cached)?.as_bytes())?;
    }
    Ok(row)
}

/// The table's row for `table_row` at `seed`, from the poses `trainer eval` wrote and the
/// training time in the checkpoint's curve (0 when the checkpoint has none).
fn scored_row(table_row: &TableRow, seed: Option<u64>, poses: &Path, out: &Path) -> Result<Row> {
    let file = synth::poses::read_poses(poses)?;
    let s: ErrorSummary = synth::poses::summarize(&file.errors());
    let train_seconds = train::checkpoint_dir(out)?.map(|dir| train::read_meta(&dir)).transpose()?.and_then(|m| m.curve.last().map(|c| c.seconds)).unwrap_or(0.0);
    Ok(Row {
        label: table_row.label.to_string(),
        seed,
        variant: table_row.variant.as_str().into(),
        backbone: table_row.backbone.to_string(),
        no_da: table_row.no_da,
        median_t_cm: s.median_t_cm,
        median_r_deg: s.median_r_deg,
        within_5cm_5deg: s.within_5cm_5deg,
        frames: s.n,
        train_seconds,
        spread: None,
    })
}

/// A row folder's score, kept beside its `poses.json` so that filling a table a row at a
/// time scores each finished seed once rather than at every call.
const SCORE_JSON: &str = "score.json";

#[derive(Serialize, Deserialize)]
struct CachedScore {
    /// [`eval_key`] of the evaluation the row came from.
    eval_key: String,
    row: Row,
}

/// What a row's score depends on beyond its folder, as a sha256: the eval settings and the
/// checkpoint (its `checkpoint.json`, rewritten at every save, and the length of each of its
/// files). `None` where the folder holds no checkpoint.
fn eval_key(eval_args: &EvalArgs, out: &Path) -> Result<Option<String>> {
    let Some(dir) = train::checkpoint_dir(out)? else { return Ok(None) };
    let mut hash = Sha256::new();
    hash.update(format!("{eval_args:?}"));
    let meta = dir.join(train::CHECKPOINT_JSON);
    hash.update(std::fs::read(&meta).with_context(|| format!("reading {}", meta.display()))?);
    let mut files: Vec<(String, u64)> = Vec::new();
    for entry in std::fs::read_dir(&dir).with_context(|| format!("reading {}", dir.display()))? {
        let entry = entry.with_context(|| format!("reading {}", dir.display()))?;
        let len = entry.metadata().with_context(|| format!("reading {}", entry.path().display()))?.len();
        files.push((entry.file_name().to_string_lossy().into_owned(), len));
    }
    files.sort();
    for (name, len) in files {
        hash.update(format!("|{name}:{len}"));
    }
    Ok(Some(format!("{:x}", hash.finalize())))
}

/// The score `out` holds for `label` at `seed` under `key`, if its `poses.json` is still
/// there. A stale, foreign or unreadable `score.json` is no score: the row is scored again
/// (and the file rewritten).
fn cached_score(out: &Path, key: &str, label: &str, seed: Option<u64>) -> Option<Row> {
    let path = out.join(SCORE_JSON);
    let text = std::fs::read_to_string(&path).ok()?;
    let cached: CachedScore = match serde_json::from_str(&text) {
        Ok(c) => c,
        Err(e) => {
            eprintln!("   {}: {e}; scoring again", path.display());
            return None;
        }
    };
    let same = cached.eval_key == key && cached.row.label == label && cached.row.seed == seed;
    (same && out.join("poses.json").is_file()).then_some(cached.row)
}

/// Each label's mean over its seeds (labels in first-seen order): the mean of the per-seed
/// medians, with their spread, as BENCHMARKS.md reports a set of seeds.
fn seed_means(rows: &[Row]) -> Vec<Row> {
    let grloc: Vec<&Row> = rows.iter().filter(|r| r.label == BASE_LABEL).collect();
    let mut labels: Vec<&str> = Vec::new();
    for r in rows {
        if !labels.contains(&r.label.as_str()) {
            labels.push(&r.label);
        }
    }
    labels
        .into_iter()
        .map(|label| {
            let group: Vec<&Row> = rows.iter().filter(|r| r.label == label).collect();
            let mean = |f: fn(&Row) -> f64| group.iter().map(|r| f(r)).sum::<f64>() / group.len() as f64;
            let spread = Spread { vs_grloc: VsGrloc::of(&group, &grloc), ..Spread::of(&group) };
            Row {
                seed: None,
                median_t_cm: mean(|r| r.median_t_cm),
                median_r_deg: mean(|r| r.median_r_deg),
                within_5cm_5deg: mean(|r| r.within_5cm_5deg),
                train_seconds: mean(|r| r.train_seconds),
                spread: Some(spread),
                ..group[0].clone()
            }
        })
        .collect()
}

/// GRLoc's (translation, rotation) median over APR's, from the seed means: the paper's
/// ablation has GRLoc at under half of APR's in both.
fn grloc_over_apr(means: &[Row]) -> Option<(f64, f64)> {
    let find = |label: &str| means.iter().find(|r| r.label == label);
    let (g, a) = (find(BASE_LABEL)?, find("APR")?);
    Some((g.median_t_cm / a.median_t_cm, g.median_r_deg / a.median_r_deg))
}

/// The Markdown table: one line per row and seed; with several seeds, each label's mean with
/// its spread (sd and range of the per-seed medians) where it has more than one, and GRLoc's
/// ratio to APR when both were trained.
fn table_markdown(rows: &[Row]) -> String {
    let multi = rows.iter().any(|r| r.seed.is_some());
    let mut md = String::from(if multi {
        "| | seed | median cm / deg | 5cm/5deg | sd cm / deg | range cm | range deg | p vs GRLoc cm / deg (min) |\n|---|---|---|---|---|---|---|---|\n"
    } else {
        "| | median cm / deg | 5cm/5deg |\n|---|---|---|\n"
    });
    let line = |r: &Row, seed: &str| {
        let cells = format!("{:.2}/{:.2} | {:.1}% |", r.median_t_cm, r.median_r_deg, 100.0 * r.within_5cm_5deg);
        let spread = match &r.spread {
            Some(s) => {
                let p = s.vs_grloc.map(|v| format!(" {}/{} ({})", format_p(v.p_t), format_p(v.p_r), format_p(v.min_p))).unwrap_or_default();
                format!(" {:.2}/{:.2} | {:.2}-{:.2} | {:.2}-{:.2} |{p} |", s.sd_t_cm, s.sd_r_deg, s.min_t_cm, s.max_t_cm, s.min_r_deg, s.max_r_deg)
            }
            None => " | | | |".to_string(),
        };
        if multi { format!("| {} | {seed} | {cells}{spread}\n", r.label) } else { format!("| {} | {cells}\n", r.label) }
    };
    for r in rows {
        md.push_str(&line(r, &r.seed.map(|s| s.to_string()).unwrap_or_default()));
    }
    if multi {
        let means = seed_means(rows);
        // A label trained at one seed has its one line already: its mean would repeat it.
        for r in means.iter().filter(|r| r.spread.as_ref().is_some_and(|s| s.seeds > 1)) {
            md.push_str(&line(r, &format!("mean of {}", r.spread.as_ref().map_or(0, |s| s.seeds))));
        }
        if let Some((t, r)) = grloc_over_apr(&means) {
            md.push_str(&format!("\nGRLoc / APR (seed means): {t:.2}x translation, {r:.2}x rotation\n"));
        }
        if means.iter().any(|r| r.spread.as_ref().is_some_and(|s| s.vs_grloc.is_some())) {
            md.push_str("\np vs GRLoc: exact two-sided permutation test of the difference of the seed medians' means (every split of the pooled seeds); (min): the smallest p the two seed counts allow (2 / C(m + n, m) for m seeds against as many, else 1 / C(m + n, m)).\n");
        }
    }
    md
}

/// The schedule every row of a table shares (each row sets its own network, DA switch and
/// seed), so that a table read later says how it was trained; the rest of the `trainer fit`
/// settings that make a run are in each row's `checkpoint/checkpoint.json` (`run_key`).
/// Tables at other settings are other tables (`train::is_finished` keeps their rows apart).
#[derive(Serialize)]
struct Settings<'a> {
    shards: &'a Path,
    backbone: &'a str,
    epochs: usize,
    batch_size: usize,
    /// `None`: each variant's default (`trainer fit --lr`).
    lr: Option<f64>,
}

impl<'a> Settings<'a> {
    fn of(fit: &'a FitArgs) -> Self {
        Settings { shards: &fit.shards, backbone: &fit.backbone, epochs: fit.epochs, batch_size: fit.batch_size, lr: fit.lr }
    }

    /// One line under the Markdown table.
    fn markdown(&self) -> String {
        let lr = self.lr.map_or("each variant's default learning rate".to_string(), |lr| format!("learning rate {lr:e}"));
        let epochs = if self.epochs == 1 { "1 epoch".to_string() } else { format!("{} epochs", self.epochs) };
        format!("\nEvery row: `trainer fit` for {epochs} at batch {}, {lr}, backbone {} (ViT's twin for the ViT row), shards {}.\n", self.batch_size, self.backbone, self.shards.display())
    }
}

/// `ablation.json`: the shared settings, the per-seed rows, and with several seeds each
/// label's mean and spread.
#[derive(Serialize)]
struct Table<'a> {
    settings: &'a Settings<'a>,
    rows: &'a [Row],
    #[serde(skip_serializing_if = "Vec::is_empty")]
    seed_means: Vec<Row>,
}

fn write_outputs(dir: &std::path::Path, settings: &Settings, rows: &[Row]) -> Result<()> {
    let md = table_markdown(rows) + &settings.markdown();
    print!("{md}");
    crate::write_file(&dir.join("ablation.md"), md.as_bytes())?;
    let multi = rows.iter().any(|r| r.seed.is_some());
    let table = Table { settings, rows, seed_means: if multi { seed_means(rows) } else { Vec::new() } };
    crate::write_file(&dir.join("ablation.json"), serde_json::to_string_pretty(&table)?.as_bytes())?;
    let plotted = if multi { table.seed_means.clone() } else { rows.to_vec() };
    let bars: Vec<Bar> = plotted.iter().map(|r| r.bar(rows)).collect();
    let png: PathBuf = dir.join("ablation.png");
    let title = if multi { "ablation: median error (bar: mean over (n) seeds, dots: each seed, whisker: their range)" } else { "ablation: median error" };
    synth::plots::bar_pairs_png(&png, title, &bars)?;
    println!("wrote {}, ablation.json, ablation.png", dir.join("ablation.md").display());
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(label: &str, seed: Option<u64>, t: f64, r: f64) -> Row {
        Row { label: label.into(), seed, variant: String::new(), backbone: "nano".into(), no_da: false, median_t_cm: t, median_r_deg: r, within_5cm_5deg: 0.0, frames: 100, train_seconds: 0.0, spread: None }
    }

    #[test]
    fn seed_means_and_the_ratio_to_apr_match_a_hand_computation() {
        // Session 7's three seeds on the procedural scene (BENCHMARKS.md, trainer).
        let rows = vec![
            row("APR", Some(0), 161.8, 88.86),
            row("APR", Some(1), 154.7, 95.54),
            row("APR", Some(2), 146.8, 44.36),
            row("GRLoc", Some(0), 100.9, 17.94),
            row("GRLoc", Some(1), 81.3, 13.82),
            row("GRLoc", Some(2), 105.3, 16.57),
        ];
        let means = seed_means(&rows);
        assert_eq!(means.iter().map(|r| r.label.as_str()).collect::<Vec<_>>(), ["APR", "GRLoc"]);
        assert!((means[0].median_t_cm - (161.8 + 154.7 + 146.8) / 3.0).abs() < 1e-9);
        assert!((means[1].median_r_deg - (17.94 + 13.82 + 16.57) / 3.0).abs() < 1e-9);
        let (t, r) = grloc_over_apr(&means).unwrap();
        assert!((t - 287.5 / 463.3).abs() < 1e-9, "{t}");
        assert!((r - 48.33 / 228.76).abs() < 1e-9, "{r}");
        let md = table_markdown(&rows);
        // sd of (100.9, 81.3, 105.3): mean 95.833, squared deviations 25.67 + 211.22 + 89.62
        // = 326.51, / 2 = 163.25, sqrt 12.78; of (17.94, 13.82, 16.57): 2.10.
        assert!(md.contains("| GRLoc | mean of 3 | 95.83/16.11 | 0.0% | 12.78/2.10 | 81.30-105.30 | 13.82-17.94 | |"), "{md}");
        // APR's three seeds lie apart from GRLoc's in both errors: the observed split and its
        // mirror are 2 of the C(6, 3) = 20, the floor for three seeds against three.
        assert!(md.contains("| APR | mean of 3 | 154.43/76.25 | 0.0% |") && md.contains("| 0.10/0.10 (0.10) |"), "{md}");
        assert_eq!(means[0].spread.as_ref().unwrap().vs_grloc, Some(VsGrloc { p_t: 0.1, p_r: 0.1, min_p: 0.1 }));
        assert_eq!(means[1].spread.as_ref().unwrap().vs_grloc, None, "GRLoc is not tested against itself");
        let s = means[0].spread.as_ref().unwrap();
        assert_eq!((s.seeds, s.min_t_cm, s.max_t_cm, s.min_r_deg, s.max_r_deg), (3, 146.8, 161.8, 44.36, 95.54));
        assert!(md.contains("| APR | 2 | 146.80/44.36 | 0.0% | | | | |"), "{md}");
        assert!(md.contains("GRLoc / APR (seed means): 0.62x translation, 0.21x rotation"), "{md}");
        // A label at one seed among them gets its line and no mean that repeats it.
        let mut with_one = rows.clone();
        with_one.push(row("Share", Some(1), 90.0, 15.0));
        let md_one = table_markdown(&with_one);
        assert!(md_one.contains("| Share | 1 | 90.00/15.00 |") && !md_one.contains("| Share | mean of 1 |"), "{md_one}");
        assert!(md_one.contains("| GRLoc | mean of 3 |"), "{md_one}");
        // The plotted bar of a seed mean carries its seed count, its seeds' range and each
        // seed's medians; a per-seed row has none of them.
        let grloc = means[1].bar(&rows);
        assert_eq!(grloc.label, "GRLoc (3)");
        assert_eq!(grloc.t_range, Some((81.3, 105.3)));
        assert_eq!(grloc.r_range, Some((13.82, 17.94)));
        assert_eq!(grloc.points, [(100.9, 17.94), (81.3, 13.82), (105.3, 16.57)]);
        assert_eq!(rows[0].bar(&rows), Bar::new("APR", 161.8, 88.86));
    }

    #[test]
    fn a_score_is_reused_only_for_the_same_checkpoint_and_eval_settings() {
        use clap::Parser;
        #[derive(clap::Parser)]
        struct Cli {
            #[command(flatten)]
            eval: EvalArgs,
        }
        let tmp = std::env::temp_dir().join(format!("grloc-ablate-score-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&tmp);
        let ckpt = tmp.join("checkpoint");
        std::fs::create_dir_all(&ckpt).unwrap();
        let parse = |scene: &str| Cli::try_parse_from(["eval", "--checkpoint", tmp.to_str().unwrap(), "--scene", scene, "--out", "poses.json"]).unwrap().eval;
        let args = parse("procedural");
        assert_eq!(eval_key(&args, &tmp).unwrap(), None, "no checkpoint, no key");
        std::fs::write(ckpt.join(train::CHECKPOINT_JSON), "{\"epochs_done\": 10}").unwrap();
        std::fs::write(ckpt.join("model.bpk"), [0u8; 64]).unwrap();
        let key = eval_key(&args, &tmp).unwrap().unwrap();
        assert_eq!(eval_key(&args, &tmp).unwrap().as_deref(), Some(key.as_str()), "the key is a function of its inputs");

        // Written by hand (not by train_and_score) so that the reader is checked against the
        // documented layout.
        let scored = row("APR", Some(3), 61.79, 10.25);
        let cached = serde_json::json!({ "eval_key": key, "row": scored });
        std::fs::write(tmp.join(SCORE_JSON), cached.to_string()).unwrap();
        assert_eq!(cached_score(&tmp, &key, "APR", Some(3)), None, "no poses.json: scored again");
        std::fs::write(tmp.join("poses.json"), "{}").unwrap();
        assert_eq!(cached_score(&tmp, &key, "APR", Some(3)), Some(scored));
        assert_eq!(cached_score(&tmp, &key, "APR", Some(4)), None, "another seed's score");
        assert_eq!(cached_score(&tmp, &key, "GRLoc", Some(3)), None, "another row's score");

        // Any change to the checkpoint or to the eval settings is a new key.
        std::fs::write(ckpt.join(train::CHECKPOINT_JSON), "{\"epochs_done\": 20}").unwrap();
        let retrained = eval_key(&args, &tmp).unwrap().unwrap();
        std::fs::write(ckpt.join("model.bpk"), [0u8; 65]).unwrap();
        let regrown = eval_key(&args, &tmp).unwrap().unwrap();
        let other_scene = eval_key(&parse("chess"), &tmp).unwrap().unwrap();
        let keys = [&key, &retrained, &regrown, &other_scene];
        for (i, a) in keys.iter().enumerate() {
            for b in &keys[i + 1..] {
                assert_ne!(a, b);
            }
        }
        assert_eq!(cached_score(&tmp, &regrown, "APR", Some(3)), None, "a stale score is not reused");
        std::fs::write(tmp.join(SCORE_JSON), "{ not json").unwrap();
        assert_eq!(cached_score(&tmp, &key, "APR", Some(3)), None, "a corrupt score file is scored again");
        std::fs::remove_dir_all(&tmp).unwrap();
    }

    /// The Python interpreter for the analysis scripts: `GRLOC_PYTHON`, else `python3`
    /// (as synth's shard interop test).
    fn python() -> Option<String> {
        let py = std::env::var("GRLOC_PYTHON").unwrap_or_else(|_| "python3".into());
        let ok = std::process::Command::new(&py).arg("--version").output().is_ok_and(|o| o.status.success());
        ok.then_some(py)
    }

    fn analysis_script(name: &str) -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../scripts/analysis").join(name)
    }

    /// `python3 SCRIPT`, writing no bytecode into the source tree (the scripts import each
    /// other).
    fn script_command(py: &str, script: &str) -> std::process::Command {
        let mut cmd = std::process::Command::new(py);
        cmd.env("PYTHONDONTWRITEBYTECODE", "1").arg(analysis_script(script));
        cmd
    }

    /// Runs `script ARGS` under `py`; its stdout, or a panic with its stderr.
    fn run_script(py: &str, script: &str, args: &[&std::ffi::OsStr]) -> String {
        let out = script_command(py, script).args(args).output().unwrap();
        assert!(out.status.success(), "{script}: {}", String::from_utf8_lossy(&out.stderr));
        String::from_utf8(out.stdout).unwrap()
    }

    /// The cells of the Markdown line that starts with `| LABEL |`.
    fn md_cells<'a>(text: &'a str, label: &str) -> Vec<&'a str> {
        let line = text.lines().find(|l| l.starts_with(&format!("| {label} |"))).unwrap_or_else(|| panic!("no line {label:?} in\n{text}"));
        line.trim_matches('|').split('|').map(str::trim).collect()
    }

    /// `"0.90 (0.82-0.98)"` or `"0.90"`: the ratio and, where printed, its interval.
    fn parse_ratio(cell: &str) -> (f64, Option<(f64, f64)>) {
        let (r, ci) = cell.split_once(" (").map_or((cell, None), |(r, ci)| (r, Some(ci)));
        let ci = ci.map(|c| {
            let (lo, hi) = c.trim_end_matches(')').split_once('-').unwrap();
            (lo.parse().unwrap(), hi.parse().unwrap())
        });
        (r.parse().unwrap(), ci)
    }

    fn mean(v: &[f64]) -> f64 {
        v.iter().sum::<f64>() / v.len() as f64
    }

    /// The 95 % percentile bootstrap interval of mean(a) / mean(b), each resampled apart, with
    /// this crate's generator and ten times the script's resamples, so that the two differ
    /// by about the script's Monte Carlo error alone (sd 0.004 and 0.010 at the two ends for
    /// the data below, over 20 of the script's seeds).
    fn bootstrap_ratio_ci(a: &[f64], b: &[f64]) -> (f64, f64) {
        use rand::{Rng, SeedableRng};
        const RESAMPLES: usize = 100_000;
        let mut rng = rand_pcg::Pcg64::seed_from_u64(7);
        let mut resampled_mean = |v: &[f64]| (0..v.len()).map(|_| v[rng.random_range(0..v.len())]).sum::<f64>() / v.len() as f64;
        let mut ratios: Vec<f64> = (0..RESAMPLES).map(|_| resampled_mean(a) / resampled_mean(b)).collect();
        ratios.sort_by(f64::total_cmp);
        (ratios[RESAMPLES * 25 / 1000], ratios[(RESAMPLES * 975 / 1000).min(RESAMPLES - 1)])
    }

    /// Seeds written by the table's own writer (`write_outputs`), for the analysis scripts.
    fn seeded_rows(label: &str, t: &[f64], r: &[f64]) -> Vec<Row> {
        t.iter().zip(r).enumerate().map(|(s, (&t, &r))| Row { train_seconds: 100.0 * (s + 1) as f64, ..row(label, Some(s as u64), t, r) }).collect()
    }

    /// The reading that BENCHMARKS.md quotes (GRLoc / APR with its interval) comes from
    /// `scripts/analysis`, which CI would otherwise never run: here both scripts read an
    /// ablation.json that `write_outputs` wrote, and each number they print is checked
    /// against this crate (the permutation p, the means) or an independent bootstrap.
    #[test]
    fn the_analysis_scripts_read_the_table_and_agree_with_the_crate() {
        let Some(py) = python() else {
            eprintln!("no python3: skipping the analysis-script check");
            return;
        };
        // Seeds spread wide enough that a wrong quantile (a 90 % interval: 0.06 and 0.11 inside
        // at the two ends) lies well outside the printing's 0.005 and the Monte Carlo error.
        let (grloc_t, grloc_r) = ([30.1, 55.3, 28.7, 61.9, 42.2], [4.1, 9.0, 5.4, 8.9, 6.2]);
        let (apr_t, apr_r) = ([58.2, 44.0, 82.5, 57.1, 70.3, 35.6], [9.5, 7.9, 5.8, 12.2, 7.1, 10.7]);
        let mut rows = seeded_rows("GRLoc", &grloc_t, &grloc_r);
        rows.extend(seeded_rows("APR", &apr_t, &apr_r));
        rows.extend(seeded_rows("W/o ray", &[41.0, 44.0], &[6.5, 6.6]));
        let tmp = std::env::temp_dir().join(format!("grloc-ablate-scripts-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&tmp);
        let dir = tmp.join("ablate-30ep");
        std::fs::create_dir_all(&dir).unwrap();
        let settings = Settings { shards: Path::new("shards"), backbone: "nano", epochs: 30, batch_size: 8, lr: None };
        write_outputs(&dir, &settings, &rows).unwrap();
        let table = dir.join("ablation.json");

        let md_path = tmp.join("seeds.md");
        let text = run_script(&py, "ablation-seeds.py", &[table.as_os_str(), "--markdown".as_ref(), md_path.as_os_str()]);
        assert_eq!(std::fs::read_to_string(&md_path).unwrap(), text, "--markdown writes what it prints");
        let apr = md_cells(&text, "APR");
        assert_eq!(apr[1], "0,1,2,3,4,5");
        assert_eq!(apr[2], format!("{:.2} ({:.2})", mean(&apr_t), sample_sd(&apr_t)));
        assert_eq!(apr[3], format!("{:.2} ({:.2})", mean(&apr_r), sample_sd(&apr_r)));
        assert_eq!(apr[4], "350", "mean training seconds of seeds 0-5 at 100 s per seed index");
        assert_eq!(apr[5], format!("{:+.2} / {:+.2}", mean(&apr_t) - mean(&grloc_t), mean(&apr_r) - mean(&grloc_r)));
        let (ratio_cells, wins) = (apr[6].split(" / ").collect::<Vec<_>>(), apr[7]);
        for (cell, (row_v, base_v)) in ratio_cells.iter().zip([(&apr_t[..], &grloc_t[..]), (&apr_r, &grloc_r)]) {
            let (ratio, ci) = parse_ratio(cell);
            assert!((ratio - mean(row_v) / mean(base_v)).abs() <= 0.005 + 1e-12, "{cell}");
            let (lo, hi) = ci.unwrap_or_else(|| panic!("{cell}: six seeds against five get an interval"));
            let (want_lo, want_hi) = bootstrap_ratio_ci(row_v, base_v);
            // 0.005 of rounding and about four sd of the script's Monte Carlo error.
            const CI_TOLERANCE: f64 = 0.045;
            assert!((lo - want_lo).abs() < CI_TOLERANCE && (hi - want_hi).abs() < CI_TOLERANCE, "{cell}: bootstrap here {want_lo:.3}-{want_hi:.3}");
        }
        // Shared seeds 0-4, counted by hand: APR is ahead in translation at seeds 1 (44.0 < 55.3)
        // and 3 (57.1 < 61.9), in rotation at seed 1 (7.9 < 9.0); its seed 5 has no GRLoc twin.
        assert_eq!(wins, "2 / 1 of 5");
        let p = |a: &[f64], b: &[f64]| format_p(permutation::permutation_p(a, b).unwrap());
        assert_eq!(apr[8], format!("{} / {}", p(&apr_t, &grloc_t), p(&apr_r, &grloc_r)), "the script's exact test is the crate's");
        assert_eq!(apr[9], format_p(permutation::min_p(6, 5)));
        let wo_ray = md_cells(&text, "W/o ray");
        let (ratio, ci) = parse_ratio(wo_ray[6].split(" / ").next().unwrap());
        assert!(ci.is_none() && (ratio - (41.0 + 44.0) / 2.0 / mean(&grloc_t)).abs() <= 0.005 + 1e-12, "two seeds: the ratio alone, {}", wo_ray[6]);
        assert_eq!(md_cells(&text, "GRLoc")[1], "0,1,2,3,4", "the base row leads");

        // cross-machine.py pools this folder's APR 30ep with the two seeds of the earlier
        // machine that it carries (BENCHMARKS.md, session 47: 44.70 / 7.33 and 47.21 / 7.00).
        let text = run_script(&py, "cross-machine.py", &[tmp.as_os_str()]);
        let both = md_cells(&text, "APR 30ep (both)");
        let (apr_both_t, apr_both_r) = ([&apr_t[..], &[44.70, 47.21]].concat(), [&apr_r[..], &[7.33, 7.00]].concat());
        assert_eq!(both[1], "8");
        let (rt, rr) = both[2].split_once(" / ").unwrap();
        assert!((parse_ratio(rt).0 - mean(&grloc_t) / mean(&apr_both_t)).abs() <= 0.005 + 1e-12, "{}", both[2]);
        assert!((parse_ratio(rr).0 - mean(&grloc_r) / mean(&apr_both_r)).abs() <= 0.005 + 1e-12, "{}", both[2]);
        assert_eq!(both[3], format!("{} / {}", p(&grloc_t, &apr_both_t), p(&grloc_r, &apr_both_r)));

        // A table that is not there is refused by name, with a non-zero exit.
        let missing = tmp.join("no-such/ablation.json");
        let out = script_command(&py, "ablation-seeds.py").arg(&missing).output().unwrap();
        assert!(!out.status.success() && String::from_utf8_lossy(&out.stderr).contains(missing.to_str().unwrap()), "{out:?}");
        std::fs::remove_dir_all(&tmp).unwrap();
    }

    /// `pairs.py` (the pooled GRLoc-APR seed pairs that README.md quotes) on six pairs
    /// written here, whose every column is worked out by hand.
    #[test]
    fn the_seed_pair_script_matches_a_hand_computation() {
        let Some(py) = python() else {
            eprintln!("no python3: skipping the analysis-script check");
            return;
        };
        let tmp = std::env::temp_dir().join(format!("grloc-ablate-pairs-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&tmp);
        std::fs::create_dir_all(&tmp).unwrap();
        // Translation: every GRLoc at half its APR. Rotation: ratios 0.8 four times and 1.25
        // twice.
        let mut csv = String::from("session,setting,seed,epochs,grloc_t_cm,grloc_r_deg,apr_t_cm,apr_r_deg,source\n");
        for (seed, r_ratio) in [0.8, 1.25, 0.8, 1.25, 0.8, 0.8].into_iter().enumerate() {
            let apr_t = 40.0 + 10.0 * seed as f64;
            csv += &format!("54,test,{seed},10,{},{},{apr_t},10.0,written by the test\n", apr_t / 2.0, 10.0 * r_ratio);
        }
        let csv_path = tmp.join("pairs.csv");
        std::fs::write(&csv_path, csv).unwrap();
        let text = run_script(&py, "pairs.py", &[csv_path.as_os_str()]);
        // Rotation: median of (0.8 x4, 1.25 x2) is 0.8; with a = ln 1.25 = 0.2231 the logs are
        // -a x4, +a x2, mean -a/3 (geometric mean 0.928), sd sqrt((4 (2a/3)^2 + 2 (4a/3)^2) / 5)
        // = 1.0328 a = 0.2305; t quantile 2.571 (5 df) x 0.2305 / sqrt 6 = 0.2419 either side
        // of -a/3: 0.73-1.18. Sign tests: 6 of 6, 2 / 64 = 0.031; 4 of 6, 2 (1 + 6 + 15) / 64
        // = 0.69. Translation's logs do not spread.
        let want = "| 6 | 0.50 / 0.80 | 0.50 / 0.93 | 0.50-0.50 | 0.73-1.18 | 6 / 4 | 6 / 0 | 0.031 / 0.69 |";
        for group in ["all", "epochs >= 6"] {
            assert!(text.contains(&format!("| {group} {want}")), "{group}: {text}");
        }
        assert!(!text.contains("epochs == 2"), "an empty group gets no line: {text}");
        std::fs::remove_dir_all(&tmp).unwrap();
    }

    #[test]
    fn a_single_seed_table_keeps_its_layout_and_claims_no_ratio() {
        let rows = vec![row("APR", None, 160.0, 80.0), row("GRLoc", None, 100.0, 20.0)];
        let md = table_markdown(&rows);
        assert!(md.starts_with("| | median cm / deg | 5cm/5deg |"), "{md}");
        assert!(md.contains("| GRLoc | 100.00/20.00 | 0.0% |"), "{md}");
        assert!(!md.contains("mean") && !md.contains("GRLoc / APR"), "{md}");
    }

    #[test]
    fn a_global_no_da_and_an_unknown_row_are_refused_not_silently_ignored() {
        #[derive(clap::Parser)]
        struct Cli {
            #[command(flatten)]
            ablate: AblateArgs,
        }
        use clap::Parser;
        let cli = Cli::try_parse_from(["ablate", "--shards", "/nonexistent/shards", "--out", "/nonexistent/out", "--scene", "procedural", "--only", "APR", "--no-da"]).unwrap();
        let err = run(&cli.ablate).unwrap_err().to_string();
        assert!(err.contains("--no-da is set per row"), "{err}");
        assert!(!std::path::Path::new("/nonexistent/out").exists());
        // A misspelt row would train nothing and only re-print the table: it is refused by name.
        let cli = Cli::try_parse_from(["ablate", "--shards", "/nonexistent/shards", "--out", "/nonexistent/out", "--scene", "procedural", "--only", "APR,W/o Ray"]).unwrap();
        let err = run(&cli.ablate).unwrap_err().to_string();
        assert!(err.contains("--only \"W/o Ray\": no such row") && err.contains("\"W/o ray\""), "{err}");
        assert!(!std::path::Path::new("/nonexistent/out").exists());
    }
}
