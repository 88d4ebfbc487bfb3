//! `synth render`: the trainer's input. Renders, for every real training frame and every
//! perturbed novel view (or, `--around test`, the test frames and views about them: shards
//! for `trainer eval-shards`), RGB (the real image for real frames), expected depth and the
//! ground-truth ray and point maps, into WebDataset shards in `--out`
//! ([`crate::shard`]: `real-%06d.tar`, `synthetic-%06d.tar`, `manifest.json`) and writes
//! `contact-sheet.png`.
//!
//! Resumable: the manifest is rewritten after every finished shard, and a rerun with the same
//! settings skips the shards it lists (after checking their size and sha256) and rewrites the
//! rest, including any left half-written as `.tmp`. `--shard-index I --num-shards K` renders
//! only plan shards `j` with `j % K == I` and writes `manifest.part-I-of-K.json`; `synth
//! manifest` merges the parts.

use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use splat::gpu::GpuContext;
use splat::render::Renderer;

use crate::dataset::{Dataset, DatasetArgs, Frame, Split};
use crate::perturb::{self, PerturbConfig, PerturbedPose};
use crate::render::{self, sheet, RenderSettings, SampleMaker, ShardPlan, ViewJob};
use crate::shard::manifest::{self, Manifest, Part, Planned};
use crate::shard::{Domain, ShardReader, ShardWriter};

/// File name of the contact sheet inside `--out`.
pub const CONTACT_SHEET: &str = "contact-sheet.png";
/// Samples of each domain on the contact sheet.
const SHEET_REAL: usize = 2;
const SHEET_SYNTHETIC: usize = 4;
/// Seconds between progress lines when stderr is not a terminal.
const LOG_EVERY_S: f64 = 10.0;

#[derive(Clone, Debug, clap::Args)]
pub struct Args {
    #[command(flatten)]
    pub dataset: DatasetArgs,
    /// The fitted splat model (`synth fit`'s scene.ply, or any INRIA-layout PLY).
    #[arg(long)]
    pub splat: PathBuf,
    /// Shard folder (created).
    #[arg(long)]
    pub out: PathBuf,
    #[command(flatten)]
    pub view: ViewArgs,
    /// The split whose frames are rendered and perturbed: `train` makes the training shards;
    /// `test` makes evaluation shards for `trainer eval-shards` (the test photos, and
    /// renders at, or with --trans/--rot near, the test poses), which `trainer fit` refuses.
    #[arg(long, value_enum, default_value = "train")]
    pub around: Split,
    /// Samples per shard file.
    #[arg(long, default_value_t = render::DEFAULT_SAMPLES_PER_SHARD)]
    pub samples_per_shard: usize,
    /// Render only part I of --num-shards (plan shards j with j % K == I).
    #[arg(long, default_value_t = 0)]
    pub shard_index: usize,
    /// Machines sharing the render (a Slurm array, a Kubernetes indexed Job).
    #[arg(long, default_value_t = 1)]
    pub num_shards: usize,
    /// Adapter (index or name substring).
    #[arg(long)]
    pub adapter: Option<String>,
}

/// What every rendering command shares: sizes, view count and perturbation.
#[derive(Clone, Debug, clap::Args)]
pub struct ViewArgs {
    /// Synthetic views [default: `render` 4 per frame of the --around split, `bench-render` 24].
    #[arg(long)]
    pub views: Option<usize>,
    /// Stored image width.
    #[arg(long, default_value_t = render::DEFAULT_WIDTH)]
    pub width: u32,
    /// Stored image height.
    #[arg(long, default_value_t = render::DEFAULT_HEIGHT)]
    pub height: u32,
    /// Patch grid side N of the ray and point maps (must divide width and height).
    #[arg(long, default_value_t = render::DEFAULT_GRID)]
    pub grid: u32,
    /// Seed of the pose perturbation.
    #[arg(long, default_value_t = render::DEFAULT_SEED)]
    pub seed: u64,
    /// Translation noise per axis, metres [default: 0.2 for 7-Scenes and procedural, 1.5 for
    /// Cambridge, as RAP].
    #[arg(long)]
    pub trans: Option<f64>,
    /// Rotation noise per axis, degrees [default: 10 for 7-Scenes and procedural, 4 for Cambridge].
    #[arg(long)]
    pub rot: Option<f64>,
    /// Padding of the source cameras' box (the --around split's) that perturbed centres are clamped to, metres
    /// [default: 0.2 for 7-Scenes and procedural, 1 for Cambridge].
    #[arg(long)]
    pub d_max: Option<f64>,
}

/// Everything loaded and checked before any output is written.
pub struct Setup {
    pub dataset: Dataset,
    pub settings: RenderSettings,
    pub gaussians: splat::gaussians::Gaussians,
    pub poses: Vec<PerturbedPose>,
    pub plan: Vec<ShardPlan>,
}

impl Setup {
    /// Loads the dataset and model and draws the poses; fails on any bad input.
    pub fn load(dataset: &DatasetArgs, splat_path: &Path, view: &ViewArgs, around: Split, samples_per_shard: usize) -> Result<Setup> {
        let ds = dataset.open()?;
        let frames: &[Frame] = ds.frames(around);
        if frames.is_empty() {
            bail!("{}: the scene has no {around} frames", ds.root.display());
        }
        for f in frames {
            f.camera.validate().map_err(|p| anyhow::anyhow!("{}: frame {}: {p}", ds.root.display(), f.name))?;
        }
        let perturb = PerturbConfig::for_layout(ds.layout).with(view.trans, view.rot, view.d_max);
        let settings = RenderSettings {
            scene: ds.name.clone(),
            layout: ds.layout,
            splat_sha256: String::new(),
            width: view.width,
            height: view.height,
            grid: view.grid,
            real_frames: frames.len(),
            views: view.views.unwrap_or(render::DEFAULT_VIEWS_PER_FRAME * frames.len()),
            seed: view.seed,
            perturb,
            samples_per_shard,
            background: [0.0; 3],
            around,
        };
        settings.validate().map_err(anyhow::Error::msg)?;
        if !splat_path.is_file() {
            bail!("{}: no such splat model (fit one with `synth fit --scene {} --out DIR`, then pass DIR/scene.ply)", splat_path.display(), dataset.scene);
        }
        let gaussians = splat::ply::read_ply(splat_path).with_context(|| format!("reading the splat model {}", splat_path.display()))?;
        if gaussians.is_empty() {
            bail!("{}: the splat model holds no Gaussians", splat_path.display());
        }
        let splat_sha256 = crate::shard::sha256_file(splat_path)?;
        let c2w: Vec<_> = frames.iter().map(|f| f.camera.c2w).collect();
        let poses = perturb::sample_poses(&c2w, settings.views, &perturb, settings.seed);
        let plan = render::plan_shards(frames.len(), settings.views, samples_per_shard);
        Ok(Setup { settings: RenderSettings { splat_sha256, ..settings }, dataset: ds, gaussians, poses, plan })
    }

    pub fn planned(&self) -> Planned {
        Planned { shards: self.plan.len(), real_samples: self.settings.real_frames, synthetic_samples: self.settings.views }
    }

    /// The sample job of item `i` of `domain`.
    pub fn job(&self, domain: Domain, i: usize) -> ViewJob<'_> {
        let (w, h) = (self.settings.width, self.settings.height);
        let frames = self.dataset.frames(self.settings.around);
        match domain {
            Domain::Real => ViewJob::real(i, &frames[i], w, h),
            Domain::Synthetic => ViewJob::synthetic(i, &self.poses[i], frames, w, h),
        }
    }
}

/// The manifest to continue: the one in `dir` when its settings are `settings`, a new one when
/// there is none; an error when `dir` holds another render.
fn resume_manifest(dir: &Path, settings: &serde_json::Value, planned: Planned, part: Option<Part>) -> Result<Manifest> {
    let fresh = Manifest::new(settings.clone(), planned, part);
    let path = dir.join(fresh.file_name());
    if !path.exists() {
        return Ok(fresh);
    }
    let old = manifest::read_manifest_file(&path)?;
    if &old.settings != settings || old.planned != planned || old.part != part {
        let differ: Vec<String> = match (&old.settings, settings) {
            (serde_json::Value::Object(a), serde_json::Value::Object(b)) => {
                b.iter().filter(|(k, v)| a.get(*k) != Some(v)).map(|(k, v)| format!("{k}: {} -> {v}", a.get(k).unwrap_or(&serde_json::Value::Null))).collect()
            }
            _ => vec!["format".into()],
        };
        bail!(
            "{} holds a render with other settings ({}); use another --out or delete that folder",
            path.display(),
            if differ.is_empty() { "plan or part".to_string() } else { differ.join(", ") }
        );
    }
    Ok(old)
}

/// Whether the manifest's entry for `shard` names a whole file: listed, same size, same sha256.
fn already_done(dir: &Path, m: &Manifest, shard: &ShardPlan) -> bool {
    let Some(e) = m.shards.iter().find(|e| e.index == shard.index) else { return false };
    let path = dir.join(&e.file);
    let whole = e.file == shard.file
        && e.samples == shard.items.len()
        && std::fs::metadata(&path).is_ok_and(|md| md.len() == e.bytes)
        && crate::shard::sha256_file(&path).is_ok_and(|h| h == e.sha256);
    if !whole {
        eprintln!("{}: not as the manifest lists it; rendering it again", path.display());
    }
    whole
}

/// Progress: a bar on a terminal, periodic lines elsewhere.
struct Progress {
    bar: ProgressBar,
    tty: bool,
    started: Instant,
    last_log: f64,
}

impl Progress {
    fn new(total: usize) -> Self {
        let bar = ProgressBar::new(total as u64);
        bar.set_style(ProgressStyle::with_template("{bar:30} {pos}/{len} views {per_sec} eta {eta} {msg}").expect("template"));
        Progress { bar, tty: std::io::stderr().is_terminal(), started: Instant::now(), last_log: 0.0 }
    }

    fn rate(&self) -> f64 {
        self.bar.position() as f64 / self.started.elapsed().as_secs_f64().max(1e-9)
    }

    fn inc(&mut self) {
        self.bar.inc(1);
        let t = self.started.elapsed().as_secs_f64();
        if !self.tty && t - self.last_log >= LOG_EVERY_S {
            self.last_log = t;
            eprintln!("{}/{} views, {:.2} views/s", self.bar.position(), self.bar.length().unwrap_or(0), self.rate());
        }
    }

    fn line(&self, msg: String) {
        if self.tty {
            self.bar.println(msg);
        } else {
            eprintln!("{msg}");
        }
    }
}

/// Renders one planned shard into `dir`; returns its manifest entry.
fn render_shard(setup: &Setup, maker: &mut SampleMaker, dir: &Path, shard: &ShardPlan, progress: &mut Progress, depth_medians: &mut Vec<f32>) -> Result<manifest::ShardEntry> {
    let mut writer = ShardWriter::create(&dir.join(&shard.file), shard.domain, shard.index)?;
    for i in shard.items.clone() {
        let job = setup.job(shard.domain, i);
        let sample = maker.make(&job)?;
        if shard.domain == Domain::Real && render::has_registered_depth(job.frame) {
            if let Some(truth) = job.frame.load_depth()? {
                depth_medians.extend(render::median(render::depth_abs_errors(&sample.depth, sample.meta.pinhole.width, sample.meta.pinhole.height, &truth)));
            }
        }
        let t = Instant::now();
        writer.append(&sample)?;
        maker.times.write += t.elapsed();
        progress.inc();
    }
    let t = Instant::now();
    let entry = writer.finish()?;
    maker.times.write += t.elapsed();
    Ok(entry)
}

/// Writes the contact sheet from the first samples of the finished shards; point maps are
/// normalised to the box of the points shown.
pub fn write_contact_sheet(dir: &Path, m: &Manifest) -> Result<PathBuf> {
    let mut picked = Vec::new();
    for (domain, count) in [(Domain::Real, SHEET_REAL), (Domain::Synthetic, SHEET_SYNTHETIC)] {
        if let Some(e) = m.shards.iter().find(|e| e.domain == domain) {
            for s in ShardReader::open(&dir.join(&e.file), None)?.take(count) {
                picked.push(s?);
            }
        }
    }
    let points = picked.iter().flat_map(|s| s.points.iter().map(|p| glam::Vec3::from(*p).as_dvec3()));
    let points_box = crate::dataset::Bounds::of_points(points).unwrap_or(crate::dataset::Bounds { min: glam::DVec3::ZERO, max: glam::DVec3::ONE });
    let path = dir.join(CONTACT_SHEET);
    splat::output::write_png(&path, &sheet::contact_sheet(&picked, &points_box))?;
    Ok(path)
}

pub fn run(args: &Args) -> Result<()> {
    if args.num_shards == 0 || args.shard_index >= args.num_shards {
        bail!("--shard-index {} must be below --num-shards {} (and that at least 1)", args.shard_index, args.num_shards);
    }
    if args.out.exists() && !args.out.is_dir() {
        bail!("{}: --out must be a folder", args.out.display());
    }
    let setup = Setup::load(&args.dataset, &args.splat, &args.view, args.around, args.samples_per_shard)?;
    let part = (args.num_shards > 1).then_some(Part { index: args.shard_index, count: args.num_shards });
    let settings = serde_json::to_value(&setup.settings)?;
    let dir = args.out.as_path();
    let mut m = resume_manifest(dir, &settings, setup.planned(), part)?;

    let mine = render::part_of(&setup.plan, args.shard_index, args.num_shards);
    let todo: Vec<&ShardPlan> = mine.iter().copied().filter(|s| !already_done(dir, &m, s)).collect();
    m.shards.retain(|e| !todo.iter().any(|s| s.index == e.index));
    let views: usize = todo.iter().map(|s| s.items.len()).sum();
    eprintln!(
        "{} ({} split): {} real + {} synthetic samples in {} shards; this run: {} of its {} shards ({views} views) at {}x{}, grid {}",
        setup.settings.scene,
        setup.settings.around,
        setup.settings.real_frames,
        setup.settings.views,
        setup.plan.len(),
        todo.len(),
        mine.len(),
        setup.settings.width,
        setup.settings.height,
        setup.settings.grid
    );
    // The GPU before the folder: a machine without an adapter leaves nothing behind.
    let maker = if todo.is_empty() {
        None
    } else {
        let renderer = Renderer::new(GpuContext::new(args.adapter.as_deref())?);
        let scene = renderer.upload(&setup.gaussians)?;
        Some(SampleMaker::new(renderer, scene, setup.settings.grid, setup.settings.background))
    };
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    if let Some(maker) = maker {
        render_todo(&setup, maker, dir, &todo, views, &mut m)?;
    }
    close_manifest(dir, &m, part)
}

/// Renders the `todo` shards (`views` samples) into `dir`, recording each in the manifest as it
/// is written (so a kill resumes after the last whole shard), then prints the rates.
fn render_todo(setup: &Setup, mut maker: SampleMaker, dir: &Path, todo: &[&ShardPlan], views: usize, m: &mut Manifest) -> Result<()> {
    let started = Instant::now();
    let mut depth_medians = Vec::new();
    let mut progress = Progress::new(views);
    for shard in todo {
        let entry = render_shard(setup, &mut maker, dir, shard, &mut progress, &mut depth_medians)?;
        progress.line(format!("{}: {} samples, {:.1} MB", entry.file, entry.samples, entry.bytes as f64 / 1e6));
        m.record(entry);
        manifest::write_manifest(dir, m)?;
    }
    progress.bar.finish_and_clear();
    let t = maker.times;
    let rate = |d: std::time::Duration| views as f64 / d.as_secs_f64().max(1e-9);
    eprintln!(
        "rendered {views} views in {:.1} s ({:.2} views/s): render {:.2} views/s, maps + inputs {:.1} views/s, write {:.1} views/s; {}",
        started.elapsed().as_secs_f64(),
        views as f64 / started.elapsed().as_secs_f64(),
        rate(t.render),
        rate(t.prepare),
        rate(t.write),
        maker.renderer.ctx.describe()
    );
    if let Some(d) = render::median(depth_medians) {
        eprintln!("real frames: median over frames of the median |rendered - dataset depth| = {:.2} cm", d * 100.0);
    }
    Ok(())
}

/// Writes the manifest; a whole run (no `part`) is then checked complete and gets its contact
/// sheet, a part says how to merge the parts.
fn close_manifest(dir: &Path, m: &Manifest, part: Option<Part>) -> Result<()> {
    let path = manifest::write_manifest(dir, m)?;
    match part {
        None => {
            m.check_complete(&path)?;
            m.check_files(dir, false)?;
            let sheet = write_contact_sheet(dir, m)?;
            eprintln!("{}: complete; {}", path.display(), sheet.display());
        }
        Some(p) => eprintln!(
            "{}: part {} of {} done; run `synth manifest --out {}` once every part is",
            path.display(),
            p.index,
            p.count,
            dir.display()
        ),
    }
    Ok(())
}
