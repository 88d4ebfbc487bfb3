//! `synth bench-render`: views per second of `synth render`'s work on one machine, with the
//! GPU render (and readback), the CPU preparation (maps, inputs) and the writing (PNG/EXR
//! encoding, tar, fsync) timed separately. Renders `--views` synthetic views of the scene into
//! a shard in a temporary folder (removed afterwards) and prints / writes the figures as JSON.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::Result;
use serde::Serialize;
use splat::gpu::GpuContext;
use splat::render::Renderer;

use super::render::{Setup, ViewArgs};
use crate::dataset::DatasetArgs;
use crate::render::SampleMaker;
use crate::shard::{Domain, ShardWriter};

/// Default views timed (after one untimed warm-up render).
pub const DEFAULT_BENCH_VIEWS: usize = 24;

#[derive(Clone, Debug, clap::Args)]
pub struct Args {
    #[command(flatten)]
    pub dataset: DatasetArgs,
    /// The fitted splat model.
    #[arg(long)]
    pub splat: PathBuf,
    #[command(flatten)]
    pub view: ViewArgs,
    /// Write the figures here as JSON.
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// Adapter (index or name substring).
    #[arg(long)]
    pub adapter: Option<String>,
}

#[derive(Serialize)]
struct Report {
    adapter: String,
    scene: String,
    gaussians: usize,
    width: u32,
    height: u32,
    grid: u32,
    views: usize,
    render_s: f64,
    prepare_s: f64,
    write_s: f64,
    render_views_per_s: f64,
    prepare_views_per_s: f64,
    write_views_per_s: f64,
    total_views_per_s: f64,
    shard_bytes: u64,
}

pub fn run(args: &Args) -> Result<()> {
    let views = args.view.views.unwrap_or(DEFAULT_BENCH_VIEWS).max(1);
    let view = ViewArgs { views: Some(views + 1), ..args.view.clone() };
    let setup = Setup::load(&args.dataset, &args.splat, &view, crate::dataset::Split::Train, views + 1)?;
    let renderer = Renderer::new(GpuContext::new(args.adapter.as_deref())?);
    let scene = renderer.upload(&setup.gaussians)?;
    let mut maker = SampleMaker::new(renderer, scene, setup.settings.grid, setup.settings.background);
    maker.make(&setup.job(Domain::Synthetic, 0))?; // warm-up: pipelines, buffers
    maker.times = Default::default();
    let shard_bytes = time_views(&mut maker, &setup, views)?;
    let report = Report::new(&maker, &setup, views, shard_bytes);
    report.print();
    if let Some(path) = &args.json {
        let json = serde_json::to_string_pretty(&report)?;
        splat::output::write_atomic(path, |tmp| Ok(std::fs::write(tmp, &json)?))?;
    }
    Ok(())
}

/// Makes views `1..=views` into one shard in a temporary folder (removed afterwards), adding
/// the shard writing to `maker.times.write`; returns the shard's size in bytes.
fn time_views(maker: &mut SampleMaker, setup: &Setup, views: usize) -> Result<u64> {
    let dir = std::env::temp_dir().join(format!("synth-bench-render-{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    let result = (|| -> Result<u64> {
        let mut writer = ShardWriter::create(&dir.join(Domain::Synthetic.shard_file(0)), Domain::Synthetic, 0)?;
        for i in 1..=views {
            let sample = maker.make(&setup.job(Domain::Synthetic, i))?;
            let t = Instant::now();
            writer.append(&sample)?;
            maker.times.write += t.elapsed();
        }
        let t = Instant::now();
        let entry = writer.finish()?;
        maker.times.write += t.elapsed();
        Ok(entry.bytes)
    })();
    let _ = std::fs::remove_dir_all(&dir);
    result
}

impl Report {
    fn new(maker: &SampleMaker, setup: &Setup, views: usize, shard_bytes: u64) -> Self {
        let t = maker.times;
        let per_s = |d: std::time::Duration| views as f64 / d.as_secs_f64().max(1e-9);
        Report {
            adapter: maker.renderer.ctx.describe(),
            scene: setup.settings.scene.clone(),
            gaussians: setup.gaussians.len(),
            width: setup.settings.width,
            height: setup.settings.height,
            grid: setup.settings.grid,
            views,
            render_s: t.render.as_secs_f64(),
            prepare_s: t.prepare.as_secs_f64(),
            write_s: t.write.as_secs_f64(),
            render_views_per_s: per_s(t.render),
            prepare_views_per_s: per_s(t.prepare),
            write_views_per_s: per_s(t.write),
            total_views_per_s: per_s(t.render + t.prepare + t.write),
            shard_bytes,
        }
    }

    fn print(&self) {
        println!(
            "{} views at {}x{} ({} Gaussians, {}): render {:.2} views/s, maps + inputs {:.1} views/s, write {:.1} views/s, all {:.2} views/s; {:.0} kB per sample",
            self.views,
            self.width,
            self.height,
            self.gaussians,
            self.adapter,
            self.render_views_per_s,
            self.prepare_views_per_s,
            self.write_views_per_s,
            self.total_views_per_s,
            self.shard_bytes as f64 / self.views as f64 / 1e3
        );
    }
}
