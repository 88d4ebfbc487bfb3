//! GRLoc_ref: refines camera poses (e.g. `trainer eval`'s) against a fitted 3DGS model.
//!
//! Two modes ([`Mode`]):
//! - [`Mode::Matcher`] (default), as RAP_ref with a matcher that runs here: render RGB and
//!   depth at the current estimate ([`splat::render`]); match render to query
//!   ([`matcher`]: Shi-Tomasi corners + pyramidal Lucas-Kanade, forward-backward checked); lift
//!   the render's matched pixels to 3D with the rendered expected depth; PnP-RANSAC then a
//!   least-squares polish on the inliers ([`pnp`]); repeat for a few passes while the pose still
//!   moves. The true pose is a fixed point of this loop whatever the rendered depth's error (a
//!   render at the true pose matches the query with zero flow), so passes shrink the error.
//! - [`Mode::Photometric`]: Adam steps on a twist of the pose that lower a gain-compensated L2
//!   render-vs-query difference, through the splat backward pass ([`photometric`]).
//!
//! When a mode fails (too few matches or inliers, a pose that jumps further than
//! [`RefineConfig::max_shift_cm`] / [`RefineConfig::max_shift_deg`], a loss that does not fall)
//! the initial pose is kept and [`Outcome::note`] says why. Units: translations in scene units
//! (metres), reported in cm as DESIGN.md.

pub mod cli;
pub mod image;
pub mod matcher;
pub mod photometric;
pub mod pnp;
pub mod synthetic;

use std::time::Instant;

use anyhow::Result;
use glam::{DMat4, DVec2, DVec3};
use splat::camera::Camera;
use splat::gaussians::Gaussians;
use splat::gpu::GpuContext;
use splat::output::RenderOutput;
use splat::render::{GpuScene, RenderOptions, Renderer};
use synth::poses::pose_error;

use crate::image::Gray;
use crate::matcher::{match_images, MatcherConfig};
use crate::photometric::{Photometric, PhotometricConfig};
use crate::pnp::PnpConfig;

/// How poses are refined.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Mode {
    /// Render, match, PnP-RANSAC + polish, repeated (the default: recovers translation that
    /// photometric misses on exact-model tests, and is ~36x faster; see BENCHMARKS.md).
    Matcher,
    /// Gradient steps on the pose through the splat backward pass.
    Photometric,
}

/// Every setting of a refinement, with its default.
#[derive(Clone, Debug, PartialEq)]
pub struct RefineConfig {
    pub mode: Mode,
    /// Most render-match-solve passes (matcher mode). Default 4: on the procedural scene the
    /// error stops falling after the third.
    pub passes: usize,
    pub matcher: MatcherConfig,
    pub pnp: PnpConfig,
    pub photometric: PhotometricConfig,
    /// Rendered alpha above which a render pixel may be lifted to 3D (default 0.95: the expected
    /// depth of a pixel that is partly background is not a surface point).
    pub min_alpha: f32,
    /// Largest relative depth change to a 8-neighbour for a pixel to be lifted (default 0.02):
    /// at depth edges the expected depth blends foreground and background.
    pub max_depth_jump: f32,
    /// A refined pose further than this from the initial one is rejected (default 50 cm, 20°: far
    /// beyond a network's error on 7-Scenes, 2.75 cm / 0.75° median in the paper).
    pub max_shift_cm: f64,
    pub max_shift_deg: f64,
    /// Passes stop when a pass moves the pose by less than this (default 0.01 cm, 0.005°).
    pub converge_cm: f64,
    pub converge_deg: f64,
    pub render: RenderOptions,
}

impl Default for RefineConfig {
    fn default() -> Self {
        RefineConfig {
            mode: Mode::Matcher,
            passes: 4,
            matcher: MatcherConfig::default(),
            pnp: PnpConfig::default(),
            photometric: PhotometricConfig::default(),
            min_alpha: 0.95,
            max_depth_jump: 0.02,
            max_shift_cm: 50.0,
            max_shift_deg: 20.0,
            converge_cm: 0.01,
            converge_deg: 0.005,
            render: RenderOptions::default(),
        }
    }
}

/// One render-match-solve pass.
#[derive(Clone, Debug, PartialEq)]
pub struct PassReport {
    pub matches: usize,
    pub inliers: usize,
    pub rmse_px: f64,
    /// How far this pass moved the pose.
    pub step_cm: f64,
    pub step_deg: f64,
}

/// The result for one query.
#[derive(Clone, Debug, PartialEq)]
pub struct Outcome {
    pub c2w: DMat4,
    /// The initial pose was returned unchanged.
    pub kept_initial: bool,
    /// Why the initial pose (or an earlier pass's) was kept; `None` when every pass succeeded.
    pub note: Option<String>,
    pub passes: Vec<PassReport>,
    /// Photometric mode: loss at the start and end of each scale.
    pub losses: Vec<(f64, f64)>,
    pub seconds: f64,
}

/// Correspondences of one render: 3D points lifted from the render, 2D points in the query.
#[derive(Clone, Debug, Default)]
pub struct Correspondences {
    pub world: Vec<DVec3>,
    pub query: Vec<DVec2>,
    /// Render-side pixel positions (K coordinates).
    pub render_px: Vec<DVec2>,
}

/// Pixels whose rendered depth may be lifted: covered (alpha), positive depth, no depth edge.
pub fn liftable_mask(out: &RenderOutput, min_alpha: f32, max_depth_jump: f32) -> Vec<bool> {
    let (w, h) = (out.width as usize, out.height as usize);
    let mut mask = vec![false; w * h];
    for v in 1..h.saturating_sub(1) {
        for u in 1..w.saturating_sub(1) {
            let i = v * w + u;
            let d = out.depth[i];
            if out.alpha[i] < min_alpha || d <= 0.0 || !d.is_finite() {
                continue;
            }
            let mut ok = true;
            'n: for dv in -1isize..=1 {
                for du in -1isize..=1 {
                    let j = (v as isize + dv) as usize * w + (u as isize + du) as usize;
                    if (out.depth[j] - d).abs() > max_depth_jump * d || out.alpha[j] < min_alpha {
                        ok = false;
                        break 'n;
                    }
                }
            }
            mask[i] = ok;
        }
    }
    mask
}

/// The world point seen at K-coordinate `px` (a pixel centre) of `cam` at camera-z `depth`.
pub fn lift(cam: &Camera, px: DVec2, depth: f64) -> DVec3 {
    let p_cam = DVec3::new((px.x - cam.cx) / cam.fx * depth, (px.y - cam.cy) / cam.fy * depth, depth);
    cam.c2w.transform_point3(p_cam)
}

/// The pose refiner: a renderer with the scene uploaded, and the settings.
pub struct Refiner {
    pub renderer: Renderer,
    pub scene: GpuScene,
    pub cfg: RefineConfig,
    photometric: Option<Photometric>,
}

impl Refiner {
    pub fn new(ctx: GpuContext, gaussians: &Gaussians, cfg: RefineConfig) -> Result<Self> {
        let renderer = Renderer::new(ctx);
        let scene = renderer.upload(gaussians)?;
        Ok(Refiner { renderer, scene, cfg, photometric: None })
    }

    /// RGB, alpha and depth at `cam`.
    pub fn render(&mut self, cam: &Camera) -> Result<RenderOutput> {
        Ok(self.renderer.render(&self.scene, cam, &self.cfg.render)?)
    }

    /// Renders at `cam` and matches the render to `query` (grey, the camera's size).
    pub fn correspondences(&mut self, query: &Gray, cam: &Camera) -> Result<Correspondences> {
        let out = self.render(cam)?;
        Ok(self.correspondences_in(&out, query, cam))
    }

    /// How well the render `out` lines up with `query`: ZNCC of their grey values where the
    /// render is opaque (alpha > [`RefineConfig::min_alpha`]).
    pub fn alignment(&self, out: &RenderOutput, query: &Gray) -> f64 {
        let render = Gray::from_rgb_f32(out.width as usize, out.height as usize, &out.rgb);
        let mask: Vec<bool> = out.alpha.iter().map(|a| *a > self.cfg.min_alpha).collect();
        render.zncc(query, &mask)
    }

    /// Matches the render `out` (made at `cam`) to `query` and lifts the render side to 3D.
    pub fn correspondences_in(&self, out: &RenderOutput, query: &Gray, cam: &Camera) -> Correspondences {
        let mask = liftable_mask(&out, self.cfg.min_alpha, self.cfg.max_depth_jump);
        let render = Gray::from_rgb_f32(out.width as usize, out.height as usize, &out.rgb);
        let matches = match_images(&render, query, Some(&mask), &self.cfg.matcher);
        let mut c = Correspondences::default();
        for m in matches {
            let (u, v) = ((m.render[0] - 0.5).round() as usize, (m.render[1] - 0.5).round() as usize);
            let d = out.depth[v * out.width as usize + u] as f64;
            let px = DVec2::new(m.render[0] as f64, m.render[1] as f64);
            c.world.push(lift(cam, px, d));
            c.query.push(DVec2::new(m.query[0] as f64, m.query[1] as f64));
            c.render_px.push(px);
        }
        c
    }

    /// Refines `init` (a camera of the query's size) against `query`.
    pub fn refine(&mut self, query: &::image::RgbImage, init: &Camera) -> Result<Outcome> {
        anyhow::ensure!(
            query.dimensions() == (init.width, init.height),
            "query image is {:?}, the camera {}x{}",
            query.dimensions(),
            init.width,
            init.height
        );
        let start = Instant::now();
        let mut out = match self.cfg.mode {
            Mode::Matcher => self.refine_matcher(query, init)?,
            Mode::Photometric => self.refine_photometric(query, init)?,
        };
        // The jump guard, for both modes.
        let (t, r) = pose_error(&out.c2w, &init.c2w);
        if !out.kept_initial && (t > self.cfg.max_shift_cm || r > self.cfg.max_shift_deg) {
            out.note = Some(format!(
                "kept the initial pose: the refined pose moved {t:.1} cm / {r:.1} deg, more than {} cm / {} deg",
                self.cfg.max_shift_cm, self.cfg.max_shift_deg
            ));
            out.c2w = init.c2w;
            out.kept_initial = true;
        }
        out.seconds = start.elapsed().as_secs_f64();
        Ok(out)
    }

    /// Render-match-solve passes. A pass's pose is taken only if its render lines up with the
    /// query better than the current one ([`Refiner::alignment`]): on an under-fitted model a
    /// PnP solution with enough inliers can still be worse (seen on the procedural scene: 5 cm
    /// -> 10.9 cm from a 22 dB model), and the render comparison catches most of those.
    fn refine_matcher(&mut self, query: &::image::RgbImage, init: &Camera) -> Result<Outcome> {
        let gray = Gray::from_rgb8(query);
        let mut cam = *init;
        let mut render = self.render(&cam)?;
        let mut score = self.alignment(&render, &gray);
        let mut passes = vec![];
        let mut note = None;
        let kept = |passes: &Vec<PassReport>, pass: usize| {
            if passes.is_empty() { "kept the initial pose".to_string() } else { format!("kept pass {pass}'s pose") }
        };
        for pass in 0..self.cfg.passes.max(1) {
            let c = self.correspondences_in(&render, &gray, &cam);
            let pnp_cfg = PnpConfig { seed: self.cfg.pnp.seed.wrapping_add(pass as u64), ..self.cfg.pnp.clone() };
            let sol = match pnp::solve(&c.world, &c.query, &cam, &pnp_cfg) {
                Ok(sol) => sol,
                Err(e) => {
                    note = Some(if passes.is_empty() { format!("kept the initial pose: {e}") } else { format!("pass {} failed ({e}); {}", pass + 1, kept(&passes, pass)) });
                    break;
                }
            };
            let candidate = Camera { c2w: sol.c2w, ..cam };
            let candidate_render = self.render(&candidate)?;
            let candidate_score = self.alignment(&candidate_render, &gray);
            // NaN (no opaque pixel) never passes this test.
            if !(candidate_score > score || score.is_nan() && candidate_score.is_finite()) {
                note = Some(format!(
                    "{}: pass {}'s pose ({} inliers) lines up worse with the query (render ZNCC {candidate_score:.3} vs {score:.3})",
                    kept(&passes, pass),
                    pass + 1,
                    sol.inliers.len()
                ));
                break;
            }
            let (step_cm, step_deg) = pose_error(&sol.c2w, &cam.c2w);
            passes.push(PassReport { matches: c.world.len(), inliers: sol.inliers.len(), rmse_px: sol.rmse_px, step_cm, step_deg });
            (cam, render, score) = (candidate, candidate_render, candidate_score);
            if step_cm < self.cfg.converge_cm && step_deg < self.cfg.converge_deg {
                break;
            }
        }
        Ok(Outcome { c2w: cam.c2w, kept_initial: passes.is_empty(), note, passes, losses: vec![], seconds: 0.0 })
    }

    fn refine_photometric(&mut self, query: &::image::RgbImage, init: &Camera) -> Result<Outcome> {
        if self.photometric.is_none() {
            self.photometric = Some(Photometric::new(&self.renderer, &self.scene));
        }
        let ph = self.photometric.as_ref().expect("set");
        let (c2w, trace) = ph.refine(&mut self.renderer, &self.scene, &self.cfg.render, query, init, &self.cfg.photometric)?;
        let fell = trace.losses.iter().all(|(a, b)| b <= a) && trace.losses.iter().any(|(a, b)| b < a);
        let mut out = Outcome { c2w, kept_initial: false, note: None, passes: vec![], losses: trace.losses, seconds: 0.0 };
        if !fell || !c2w.to_cols_array().iter().all(|v| v.is_finite()) {
            out.note = Some("kept the initial pose: the photometric loss did not fall".into());
            out.c2w = init.c2w;
            out.kept_initial = true;
        }
        Ok(out)
    }
}

/// `c2w` with its rotation block re-orthonormalised (poses read from files carry rounding).
pub fn clean_pose(c2w: &DMat4) -> DMat4 {
    let q = glam::DQuat::from_mat3(&glam::DMat3::from_mat4(*c2w)).normalize();
    DMat4::from_rotation_translation(q, c2w.w_axis.truncate())
}
