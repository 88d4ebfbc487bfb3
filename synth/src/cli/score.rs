//! `synth score`: how well a Gaussian model renders a split of its scene: mean PSNR and SSIM
//! against the images, median depth error where depth is registered to the colour camera, and
//! a colour-corrected PSNR. `synth fit` scores its result with the same [`evaluate`].
//!
//! Colour-corrected PSNR (as Zip-NeRF's "color-corrected" metric, for captures whose exposure
//! changes between images): each render is mapped onto its image by the least-squares affine
//! colour transform `rgb' = M [r g b 1]` (3x4, fitted on that image) before the PSNR. The
//! built-in procedural scene gives every sequence its own exposure and a slow drift within it
//! (`synth::dataset::procedural::sensor`), which no static model can predict for a held-out
//! sequence: the plain PSNR is bounded by it, the corrected one is not.

use std::path::{Path, PathBuf};

use anyhow::Result;
use glam::{DMat3, DVec3};
use serde::Serialize;
use splat::fit::loss::{psnr, ssim};
use splat::gpu::GpuContext;
use splat::output::write_atomic;
use splat::render::{GpuScene, RenderOptions, Renderer};

use crate::dataset::{Dataset, DatasetArgs, Frame, Split};

/// Views rendered beside their ground truth in the previews folder.
pub const PREVIEW_VIEWS: usize = 4;
/// Rendered alpha above which a pixel's expected depth counts in the depth error.
pub const DEPTH_EVAL_MIN_ALPHA: f32 = 0.5;
/// Ridge added to the colour map's normal equations, relative to their trace (plus a tiny
/// absolute one): keeps the solve finite on a flat render.
const COLOR_FIT_RIDGE: f64 = 1e-9;
/// The absolute part (colours are in [0, 1], so the sums are O(pixels)).
const COLOR_FIT_RIDGE_ABS: f64 = 1e-9;

#[derive(Clone, Debug, clap::Args)]
pub struct Args {
    #[command(flatten)]
    pub dataset: DatasetArgs,
    /// Gaussian model (INRIA PLY).
    #[arg(long)]
    pub splat: PathBuf,
    #[arg(long, value_enum, default_value = "test")]
    pub split: Split,
    /// Score every n-th frame of the split.
    #[arg(long, default_value_t = 1)]
    pub every: usize,
    /// Write the scores as JSON here.
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// Adapter (index or name substring).
    #[arg(long)]
    pub adapter: Option<String>,
}

/// Scores of renders at a set of frames.
#[derive(Clone, Debug, Serialize)]
pub struct ViewScores {
    pub views: usize,
    /// Means over the views.
    pub psnr: f64,
    pub psnr_color_corrected: f64,
    pub ssim: f64,
    /// Median |rendered depth - ground truth| over valid pixels with alpha >
    /// [`DEPTH_EVAL_MIN_ALPHA`], metres (None without registered depth).
    pub depth_median_abs_error_m: Option<f64>,
}

impl std::fmt::Display for ViewScores {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let depth = self.depth_median_abs_error_m.map_or("n/a".into(), |e| format!("{:.2} cm", e * 100.0));
        write!(f, "{} views: PSNR {:.2} dB, colour-corrected {:.2} dB, SSIM {:.3}, depth median error {depth}", self.views, self.psnr, self.psnr_color_corrected, self.ssim)
    }
}

/// Depth registered to the colour camera (same intrinsics and size), as in the procedural
/// scene; 7-Scenes depth lives in its own camera and is not used as a per-pixel target.
pub fn registered_depth(ds: &Dataset) -> bool {
    ds.frames(Split::Train).first().and_then(|f| f.depth.as_ref().map(|d| d.camera == f.camera)).unwrap_or(false)
}

/// Renders `frames` and scores them against their images (and depth when `registered`);
/// the first [`PREVIEW_VIEWS`] are written as `render | truth` PNGs into `previews`.
pub fn evaluate(renderer: &mut Renderer, scene: &GpuScene, frames: &[&Frame], registered: bool, previews: Option<&Path>) -> Result<ViewScores> {
    let (mut psnrs, mut psnrs_cc, mut ssims, mut depth_err) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for (k, frame) in frames.iter().enumerate() {
        let out = renderer.render(scene, &frame.camera, &RenderOptions::default())?;
        let truth = frame.load_rgb()?;
        let truth_f: Vec<f32> = truth.as_raw().iter().map(|&v| v as f32 / 255.0).collect();
        let rgb: Vec<f32> = out.rgb.iter().map(|v| v.clamp(0.0, 1.0)).collect();
        psnrs.push(psnr(&rgb, &truth_f));
        psnrs_cc.push(psnr(&color_corrected(&rgb, &truth_f), &truth_f));
        ssims.push(ssim(&rgb, &truth_f, out.width, out.height));
        if registered {
            if let Some(gt) = frame.load_depth()? {
                for ((d, a), t) in out.depth.iter().zip(&out.alpha).zip(&gt.metres) {
                    if *t > 0.0 && *a > DEPTH_EVAL_MIN_ALPHA {
                        depth_err.push((*d - *t).abs() as f64);
                    }
                }
            }
        }
        if let Some(dir) = previews.filter(|_| k < PREVIEW_VIEWS) {
            let name = Path::new(&frame.name).with_extension("").to_string_lossy().replace(['/', '\\'], "_");
            splat::output::write_png(&dir.join(format!("{name}.png")), &side_by_side(&out.rgb8(), &truth))?;
        }
    }
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len().max(1) as f64;
    Ok(ViewScores {
        views: frames.len(),
        psnr: mean(&psnrs),
        psnr_color_corrected: mean(&psnrs_cc),
        ssim: mean(&ssims),
        depth_median_abs_error_m: median(depth_err),
    })
}

/// `render_hw3` mapped by the least-squares affine colour transform onto `truth_hw3` (both
/// interleaved RGB in [0, 1]), clamped to [0, 1]. Solved on centred colours,
/// `t - mean(t) = A (x - mean(x))`, which stays well conditioned (a flat render maps to the
/// image's mean colour).
pub fn color_corrected(render_hw3: &[f32], truth_hw3: &[f32]) -> Vec<f32> {
    let px = |v: &[f32], i: usize| DVec3::new(v[3 * i] as f64, v[3 * i + 1] as f64, v[3 * i + 2] as f64);
    let n = (render_hw3.len() / 3).max(1);
    let (mut mx, mut mt) = (DVec3::ZERO, DVec3::ZERO);
    for i in 0..n {
        mx += px(render_hw3, i);
        mt += px(truth_hw3, i);
    }
    let (mx, mt) = (mx / n as f64, mt / n as f64);
    // Normal equations: (sum dx dx^T) A^T = sum dx dt^T.
    let (mut xx, mut xt) = (DMat3::ZERO, DMat3::ZERO);
    for i in 0..n {
        let (dx, dt) = (px(render_hw3, i) - mx, px(truth_hw3, i) - mt);
        xx += DMat3::from_cols(dx * dx.x, dx * dx.y, dx * dx.z);
        xt += DMat3::from_cols(dx * dt.x, dx * dt.y, dx * dt.z);
    }
    let ridge = COLOR_FIT_RIDGE * (xx.x_axis.x + xx.y_axis.y + xx.z_axis.z) + COLOR_FIT_RIDGE_ABS;
    let a_t = (xx + DMat3::from_diagonal(DVec3::splat(ridge))).inverse() * xt;
    (0..n).flat_map(|i| (mt + a_t.transpose() * (px(render_hw3, i) - mx)).to_array().map(|v| v.clamp(0.0, 1.0) as f32)).collect()
}

/// `render | ground truth` side by side.
pub fn side_by_side(render: &image::RgbImage, truth: &image::RgbImage) -> image::RgbImage {
    let (w, h) = render.dimensions();
    let mut out = image::RgbImage::new(2 * w, h);
    image::imageops::replace(&mut out, render, 0, 0);
    image::imageops::replace(&mut out, truth, w as i64, 0);
    out
}

fn median(mut v: Vec<f64>) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    v.sort_by(|a, b| a.total_cmp(b));
    Some(v[v.len() / 2])
}

pub fn run(args: &Args) -> Result<()> {
    let ds = args.dataset.open()?;
    let g = splat::ply::read_ply(&args.splat)?;
    let frames: Vec<&Frame> = ds.frames(args.split).iter().step_by(args.every.max(1)).collect();
    anyhow::ensure!(!frames.is_empty(), "{}: no {:?} frames", ds.name, args.split);
    let mut renderer = Renderer::new(GpuContext::new(args.adapter.as_deref())?);
    let scene = renderer.upload(&g)?;
    let scores = evaluate(&mut renderer, &scene, &frames, registered_depth(&ds), None)?;
    println!("{} ({:?}, {} Gaussians), {scores}", ds.name, args.split, g.len());
    if let Some(path) = &args.json {
        let text = serde_json::to_string_pretty(&scores)?;
        write_atomic(path, |tmp| Ok(std::fs::write(tmp, &text)?))?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Pseudo-random colours in [0.1, 0.9].
    fn image(n: usize) -> Vec<f32> {
        (0..3 * n).map(|i| 0.1 + 0.8 * ((i as f32 * 0.618_034).fract())).collect()
    }

    #[test]
    fn an_affine_change_of_colour_is_undone_exactly() {
        let render = image(500);
        // truth = M render + b with a gain, a channel mix and an offset, inside [0, 1].
        let truth: Vec<f32> = render
            .chunks(3)
            .flat_map(|p| [0.8 * p[0] + 0.05, 0.6 * p[1] + 0.1 * p[0] + 0.1, 0.9 * p[2] - 0.05 * p[1] + 0.08])
            .collect();
        let fixed = color_corrected(&render, &truth);
        let worst = fixed.iter().zip(&truth).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
        assert!(worst < 1e-4, "largest residual {worst}");
        assert!(psnr(&render, &truth) < 25.0 && psnr(&fixed, &truth) > 75.0);
    }

    #[test]
    fn it_never_does_worse_than_no_correction() {
        let render = image(400);
        let truth: Vec<f32> = image(400).iter().rev().copied().collect();
        let fixed = color_corrected(&render, &truth);
        assert!(psnr(&fixed, &truth) >= psnr(&render, &truth) - 1e-6);
    }

    #[test]
    fn a_flat_render_maps_to_the_mean_colour() {
        let render = vec![0.5f32; 300];
        let truth = image(100);
        let fixed = color_corrected(&render, &truth);
        for (c, got) in fixed.iter().enumerate().take(3) {
            let mean = truth.iter().skip(c).step_by(3).sum::<f32>() / 100.0;
            assert!((got - mean).abs() < 1e-3, "channel {c}: {got} vs {mean}");
        }
    }
}
