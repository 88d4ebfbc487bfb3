//! GRLoc_ref: refines camera poses (e.g. `trainer eval`'s) against a fitted 3DGS model.
//!
//! Two modes ([`Mode`]):
//! - [`Mode::Matcher`] (default), as RAP_ref with matchers that run here: render RGB and
//!   depth at the current estimate ([`splat::render`]); match render to query ([`matcher`]);
//!   lift the render's matched pixels to 3D with the rendered expected depth; PnP-RANSAC then a
//!   least-squares polish on the inliers ([`pnp`]); repeat for a few passes while the pose still
//!   moves. Each pass tracks Shi-Tomasi corners by pyramidal Lucas-Kanade, forward-backward
//!   checked (sub-pixel, but only within a few tens of centimetres and ~10 degrees); where
//!   that finds no pose, it matches SIFT features (on luma and on the two opponent-colour
//!   planes) against a render of a wider field instead
//!   (wide baseline: a start a metre and 20 degrees off can still match, where RAP uses
//!   MASt3R); a SIFT pose with fewer inliers than a fine one needs stands only once a later
//!   LK pass confirms it. The true pose is a fixed point of this loop whatever the rendered depth's error (a
//!   render at the true pose matches the query with zero flow), so passes shrink the error;
//!   optionally ([`RefineConfig::fixed_point_cm`]) a refined pose stands only if it is one,
//!   since where the model is wrong the render comparison can accept a pose that the next pass
//!   walks away from.
//! - [`Mode::Photometric`]: Adam steps on a twist of the pose that lower a gain-compensated L2
//!   render-vs-query difference, through the splat backward pass ([`photometric`]).
//!
//! When a mode fails (too few matches or inliers, a pose that jumps further than
//! [`RefineConfig::max_shift_cm`] / [`RefineConfig::max_shift_deg`], a loss that does not fall)
//! the initial pose is kept and [`Outcome::note`] says why. Units: translations in scene units
//! (metres), reported in cm as DESIGN.md.

pub mod cli;
pub mod image;
pub mod journal;
pub mod matcher;
pub mod photometric;
pub mod pnp;
pub mod query;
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
use crate::matcher::{match_images, match_sift_to, sift_features, Match, MatcherConfig, MatcherKind};
use crate::photometric::{Photometric, PhotometricConfig};
use crate::pnp::PnpConfig;
use crate::query::Query;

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
    /// Matcher of a pass where `matcher.kind` finds no pose, i.e. a start beyond its reach
    /// (default SIFT: wide baseline, so a start a metre away still matches; on the first pass
    /// also where the fine pose is no better). `None`: `matcher.kind` only.
    pub coarse: Option<MatcherKind>,
    /// The coarse matcher matches a render of a field this many times wider and taller than the
    /// query's (same focal length, image grown about the principal point), so a start that looks the wrong
    /// way by more than half the field of view still shares part of its render with the query
    /// (default 2: on the procedural scene it refined 19 of 60 network poses, a field of 1 15,
    /// a field of 3 also 19 at twice the time; BENCHMARKS.md, "refine", session 6).
    pub coarse_field: f64,
    /// Fewest PnP inliers a coarse-matcher pose needs (fewer than `pnp.min_inliers`: its pose is
    /// only a start, which the render comparison has to accept and a later fine pass has to
    /// confirm, [`confirmed_passes`]). Default 6: from the procedural scene's network poses of
    /// three seeds, 6 refined 24, 23 and 21 of 100 where 8 refined 20, 19 and 14, none worse than
    /// its start (without the confirmation two 6-inlier poses of 100 were; 5 gave the same as 6;
    /// 12 for every pass refined 14; BENCHMARKS.md, "refine", session 7).
    pub coarse_min_inliers: usize,
    /// The coarse matcher also matches the two opponent-colour planes
    /// ([`Refiner::correspondences_with`]; default on: from the procedural scene's network
    /// poses of three seeds it refined 39, 47 and 45 of 100 where luma alone refined 24, 23 and
    /// 21, none worse, at about twice the time per query; BENCHMARKS.md, "refine", session 7).
    pub coarse_colour: bool,
    /// With a value > 0, a refined pose stands only if it is (nearly) a fixed point of the fine
    /// pass: the fine pass into it, or a fine solve from it, moved it less than this (cm);
    /// otherwise the initial pose is kept ([`is_fixed_point`]). The true pose is one; where the
    /// model is wrong, the render comparison can accept a pose that the next pass walks away
    /// from. Default 0 (off): on the procedural scene, 1.5 cm kept the two GT + 5 cm starts that
    /// otherwise end 11-15 cm off at 5 cm, but from the network's poses (starts ~1 m off) it
    /// also returned the partly corrected ones (e.g. 53 -> 11 cm) and those still converging
    /// after the last pass to their starts: medians 77.0 / 11.5 / 17.5 cm became 85.6 / 53.9 /
    /// 44.4 cm over the three seeds (BENCHMARKS.md, "refine", session 8). Turn it on where the
    /// initial poses are already within a few centimetres.
    pub fixed_point_cm: f64,
    pub pnp: PnpConfig,
    pub photometric: PhotometricConfig,
    /// Rendered alpha above which a render pixel may be lifted to 3D (default 0.95: the expected
    /// depth of a pixel that is partly background is not a surface point).
    pub min_alpha: f32,
    /// Largest relative depth change to a 8-neighbour for a pixel to be lifted (default 0.02):
    /// at depth edges the expected depth blends foreground and background.
    pub max_depth_jump: f32,
    /// A refined pose further than this from the initial one is rejected (default 150 cm, 45°:
    /// the SIFT pass brings back starts up to 1.2 m and 24° off on the procedural scene, and the render
    /// comparison, not this bound, is what rejects wrong solutions: no accepted pose was worse
    /// than its start over its 100 test frames; BENCHMARKS.md, "refine", session 6).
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
            coarse: Some(MatcherKind::Sift),
            coarse_field: 2.0,
            coarse_min_inliers: 6,
            coarse_colour: true,
            fixed_point_cm: 0.0,
            pnp: PnpConfig::default(),
            photometric: PhotometricConfig::default(),
            min_alpha: 0.95,
            max_depth_jump: 0.02,
            max_shift_cm: 150.0,
            max_shift_deg: 45.0,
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
    /// The matcher that made this pass's correspondences.
    pub matcher: MatcherKind,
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

/// Matches of two colour planes whose query points lie closer than this (pixels) are one.
pub const DUPLICATE_MATCH_PX: f32 = 1.5;

/// Adds to `matches` each of `more` whose query point lies [`DUPLICATE_MATCH_PX`] or further
/// from every match already there.
pub fn merge_matches(matches: &mut Vec<Match>, more: Vec<Match>) {
    for m in more {
        let near = |n: &Match| (n.query[0] - m.query[0]).hypot(n.query[1] - m.query[1]) < DUPLICATE_MATCH_PX;
        if !matches.iter().any(near) {
            matches.push(m);
        }
    }
}

/// Lifts the render side of `matches` (render `out` made at `cam`) to 3D with its depth.
fn lifted(out: &RenderOutput, cam: &Camera, matches: &[Match]) -> Correspondences {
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

/// `cam` with its image grown `field` times in each direction about the principal point, focal
/// length kept: the same pose seeing a wider field.
pub fn widened(cam: &Camera, field: f64) -> Camera {
    let (w, h) = ((cam.width as f64 * field).round(), (cam.height as f64 * field).round());
    Camera { width: w as u32, height: h as u32, cx: cam.cx + (w - cam.width as f64) / 2.0, cy: cam.cy + (h - cam.height as f64) / 2.0, ..*cam }
}

/// Why a pass's pose was not taken.
enum PassFailure {
    /// No pose: too few correspondences or inliers, or PnP failed.
    NoPose(String),
    /// A pose whose render lines up worse with the query than the current one, `step_cm` away.
    NotBetter { why: String, step_cm: f64 },
}

/// A pose estimate with its render and how well that render lines up with the query.
/// What a pass's pose must line up with the query better than (ZNCC of renders).
#[derive(Clone, Copy)]
struct PassBaseline {
    /// The current pose's score.
    current: f64,
    /// The last confirmed pose's score (at first the initial one's).
    confirmed: f64,
    /// The current pose is a coarse one awaiting confirmation: a start to match from, not a
    /// pose to beat, so a fine pose from it need only beat `confirmed` (seen on the procedural
    /// scene: LK poses with 20-37 inliers from 8-15-inlier SIFT poses scored a ZNCC 0.001-0.04
    /// below the SIFT pose's and were dropped, and the initial pose kept).
    awaiting: bool,
}

struct Aligned {
    cam: Camera,
    render: RenderOutput,
    score: f64,
}

impl Aligned {
    fn at(refiner: &mut Refiner, cam: Camera, query: &Gray) -> Result<Self> {
        let render = refiner.render(&cam)?;
        let score = refiner.alignment(&render, query);
        Ok(Aligned { cam, render, score })
    }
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
        Ok(self.correspondences_in(&out, query, cam, self.cfg.matcher.kind))
    }

    /// How well the render `out` lines up with `query`: ZNCC of their grey values where the
    /// render is opaque (alpha > [`RefineConfig::min_alpha`]).
    pub fn alignment(&self, out: &RenderOutput, query: &Gray) -> f64 {
        let render = Gray::from_rgb_f32(out.width as usize, out.height as usize, &out.rgb);
        let mask: Vec<bool> = out.alpha.iter().map(|a| *a > self.cfg.min_alpha).collect();
        render.zncc(query, &mask)
    }

    /// Matches the render `out` (made at `cam`) to the grey `query` with `kind` and lifts the
    /// render side to 3D.
    pub fn correspondences_in(&self, out: &RenderOutput, query: &Gray, cam: &Camera, kind: MatcherKind) -> Correspondences {
        let mask = liftable_mask(out, self.cfg.min_alpha, self.cfg.max_depth_jump);
        let cfg = MatcherConfig { kind, ..self.cfg.matcher.clone() };
        let matches = match_images(&Gray::from_rgb_f32(out.width as usize, out.height as usize, &out.rgb), query, Some(&mask), &cfg);
        lifted(out, cam, &matches)
    }

    /// [`Refiner::correspondences_in`] against a [`Query`] (SIFT features made once per query),
    /// and with `colour` (where the query has its opponent-colour planes) also on those two
    /// planes, their matches added where the query point is not within [`DUPLICATE_MATCH_PX`] of
    /// one already found (a feature seen in two planes must not count twice towards the inlier
    /// floor).
    pub fn correspondences_with(&self, out: &RenderOutput, query: &Query, colour: bool, cam: &Camera, kind: MatcherKind) -> Correspondences {
        let mask = liftable_mask(out, self.cfg.min_alpha, self.cfg.max_depth_jump);
        let (w, h) = (out.width as usize, out.height as usize);
        let cfg = MatcherConfig { kind, ..self.cfg.matcher.clone() };
        let render_gray = Gray::from_rgb_f32(w, h, &out.rgb);
        let render_colour = (colour && query.colour.is_some()).then(|| Gray::opponent_f32(w, h, &out.rgb));
        let render_planes = std::iter::once(&render_gray).chain(render_colour.iter().flatten());
        let mut matches = vec![];
        for (i, render_plane) in render_planes.enumerate() {
            let query_plane = query.plane(i).expect("a render plane has its query plane");
            let found = match kind {
                MatcherKind::Sift if query.sift_contrast() == cfg.sift_contrast => {
                    match_sift_to(render_plane, query.sift(i).expect("the plane exists"), Some(&mask), &cfg)
                }
                MatcherKind::Sift => match_sift_to(render_plane, &sift_features(query_plane, cfg.sift_contrast), Some(&mask), &cfg),
                _ => match_images(render_plane, query_plane, Some(&mask), &cfg),
            };
            if i == 0 {
                matches = found;
            } else {
                merge_matches(&mut matches, found);
            }
        }
        lifted(out, cam, &matches)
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
    /// -> 10.9 cm from a 22 dB model), and the render comparison catches most of those. A pass
    /// falls back to [`RefineConfig::coarse`] where `matcher.kind` finds no pose.
    fn refine_matcher(&mut self, query: &::image::RgbImage, init: &Camera) -> Result<Outcome> {
        let query = Query::new(query, self.cfg.coarse_colour, self.cfg.matcher.sift_contrast);
        let mut current = Aligned::at(self, *init, &query.gray)?;
        // How well the last confirmed pose (at first the initial one) lines up with the query.
        let mut confirmed_score = current.score;
        let mut passes: Vec<PassReport> = vec![];
        // Fine solves not taken: (passes taken before, step in cm), evidence for [`is_fixed_point`].
        let mut rejected_fine: Vec<(usize, f64)> = vec![];
        // The pose after each taken pass.
        let mut poses: Vec<DMat4> = vec![];
        let mut note = None;
        for pass in 0..self.cfg.passes.max(1) {
            let fine = self.cfg.matcher.kind;
            // A coarse pose awaiting confirmation is a start, not a pose to beat ([`PassBaseline`]).
            let awaiting = passes.last().is_some_and(|p| !confirms(p, fine, self.cfg.pnp.min_inliers));
            let baseline = PassBaseline { current: current.score, confirmed: confirmed_score, awaiting };
            let (taken, failures) = self.pass_with_fallback(&current, baseline, &query, pass, passes.len(), &mut rejected_fine)?;
            let Some((next, report)) = taken else {
                let kept = if passes.is_empty() { "kept the initial pose".to_string() } else { format!("kept pass {pass}'s pose") };
                note = Some(format!("{kept}: pass {} found no better pose ({})", pass + 1, failures.join("; ")));
                break;
            };
            let converged = report.step_cm < self.cfg.converge_cm && report.step_deg < self.cfg.converge_deg;
            if confirms(&report, self.cfg.matcher.kind, self.cfg.pnp.min_inliers) {
                confirmed_score = next.score;
            }
            passes.push(report);
            poses.push(next.cam.c2w);
            current = next;
            if converged {
                break;
            }
        }
        self.drop_unconfirmed(&mut passes, &mut poses, &mut note);
        self.require_fixed_point(&mut passes, &mut poses, &rejected_fine, &mut note);
        let c2w = poses.last().copied().unwrap_or(init.c2w);
        Ok(Outcome { c2w, kept_initial: passes.is_empty(), note, passes, losses: vec![], seconds: 0.0 })
    }

    /// One pass: the fine matcher first, then the coarse one where it finds no pose (a start
    /// beyond its reach), or on the first pass also where its pose is no better. The taken
    /// pose and its report, or why none was; fine poses not taken go to `rejected_fine` as
    /// (passes taken before, step in cm), evidence for [`is_fixed_point`].
    #[allow(clippy::type_complexity)]
    fn pass_with_fallback(
        &mut self,
        current: &Aligned,
        baseline: PassBaseline,
        query: &Query,
        pass: usize,
        taken_before: usize,
        rejected_fine: &mut Vec<(usize, f64)>,
    ) -> Result<(Option<(Aligned, PassReport)>, Vec<String>)> {
        let fine = self.cfg.matcher.kind;
        let kinds: Vec<MatcherKind> = match self.cfg.coarse {
            Some(coarse) if coarse != fine => vec![fine, coarse],
            _ => vec![fine],
        };
        let mut failures = vec![];
        for kind in kinds {
            let coarse = Some(kind) == self.cfg.coarse && kind != fine;
            let beat = if baseline.awaiting && !coarse { baseline.confirmed } else { baseline.current };
            match self.try_pass(current, beat, query, kind, coarse, pass)? {
                Ok(step) => return Ok((Some(step), failures)),
                Err(PassFailure::NoPose(why)) => failures.push(format!("{kind:?}: {why}").to_lowercase()),
                // After the first pass a fine pose no better than the current one means
                // converged: the coarse matcher cannot do better.
                Err(PassFailure::NotBetter { why, step_cm }) => {
                    failures.push(format!("{kind:?}: {why}").to_lowercase());
                    if !coarse {
                        rejected_fine.push((taken_before, step_cm));
                    }
                    if pass > 0 {
                        break;
                    }
                }
            }
        }
        Ok((None, failures))
    }

    /// A coarse pose with fewer inliers than a fine one needs is only a start: where no fine
    /// pass confirmed it, the last confirmed pose (or the initial one) stands.
    fn drop_unconfirmed(&self, passes: &mut Vec<PassReport>, poses: &mut Vec<DMat4>, note: &mut Option<String>) {
        let confirmed = confirmed_passes(passes, self.cfg.matcher.kind, self.cfg.pnp.min_inliers);
        if confirmed == passes.len() {
            return;
        }
        let last = &passes[passes.len() - 1];
        let kept = if confirmed == 0 { "kept the initial pose".to_string() } else { format!("kept pass {confirmed}'s pose") };
        // The later pass's failure, without its own "kept ..." (superseded here).
        let why = note.take().map(|n: String| format!("; then {}", n.split_once(": ").map_or(n.as_str(), |(_, r)| r))).unwrap_or_default();
        *note = Some(format!(
            "{kept}: the {:?} pose of pass {} ({} inliers, fewer than {}) was not confirmed by a {:?} pass{why}",
            last.matcher,
            passes.len(),
            last.inliers,
            self.cfg.pnp.min_inliers,
            self.cfg.matcher.kind
        ));
        passes.truncate(confirmed);
        poses.truncate(confirmed);
    }

    /// With [`RefineConfig::fixed_point_cm`] set, the initial pose stands unless the refined
    /// one is a fixed point of the fine pass.
    fn require_fixed_point(&self, passes: &mut Vec<PassReport>, poses: &mut Vec<DMat4>, rejected_fine: &[(usize, f64)], note: &mut Option<String>) {
        let fine = self.cfg.matcher.kind;
        if is_fixed_point(passes, rejected_fine, fine, self.cfg.fixed_point_cm) {
            return;
        }
        *note = Some(format!(
            "kept the initial pose: pass {}'s pose is not a fixed point of the {fine:?} pass (no {fine:?} step into or from it under {} cm{})",
            passes.len(),
            self.cfg.fixed_point_cm,
            note.take().map(|n| format!("; {n}")).unwrap_or_default()
        ));
        passes.clear();
        poses.clear();
    }

    /// One render-match-solve pass from `current` with `kind` (`coarse`: against a render of a
    /// wider field, [`widened`], with the coarse inlier floor): the new pose and its report, or
    /// why it was not taken (PnP failed, or its render's alignment score is not above `baseline`).
    fn try_pass(&mut self, current: &Aligned, baseline: f64, query: &Query, kind: MatcherKind, coarse: bool, pass: usize) -> Result<std::result::Result<(Aligned, PassReport), PassFailure>> {
        let c = if coarse && self.cfg.coarse_field > 1.0 {
            let wide = widened(&current.cam, self.cfg.coarse_field);
            let render = self.render(&wide)?;
            self.correspondences_with(&render, query, true, &wide, kind)
        } else if coarse {
            self.correspondences_with(&current.render, query, true, &current.cam, kind)
        } else {
            self.correspondences_in(&current.render, &query.gray, &current.cam, kind)
        };
        let min_inliers = if coarse { self.cfg.coarse_min_inliers } else { self.cfg.pnp.min_inliers };
        let pnp_cfg = PnpConfig { seed: self.cfg.pnp.seed.wrapping_add(pass as u64), min_inliers, ..self.cfg.pnp.clone() };
        let sol = match pnp::solve(&c.world, &c.query, &current.cam, &pnp_cfg) {
            Ok(sol) => sol,
            Err(e) => return Ok(Err(PassFailure::NoPose(e.to_string()))),
        };
        let candidate = Aligned::at(self, Camera { c2w: sol.c2w, ..current.cam }, &query.gray)?;
        // NaN (no opaque pixel) never passes this test.
        let (step_cm, step_deg) = pose_error(&sol.c2w, &current.cam.c2w);
        if !(candidate.score > baseline || baseline.is_nan() && candidate.score.is_finite()) {
            let why = format!(
                "its pose ({} inliers, {step_cm:.2} cm / {step_deg:.2} deg away) lines up worse with the query (render ZNCC {:.3} vs {:.3})",
                sol.inliers.len(),
                candidate.score,
                baseline
            );
            return Ok(Err(PassFailure::NotBetter { why, step_cm }));
        }
        let report = PassReport { matches: c.world.len(), inliers: sol.inliers.len(), rmse_px: sol.rmse_px, step_cm, step_deg, matcher: kind };
        Ok(Ok((candidate, report)))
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

/// How many of `passes` stand: up to the last one made by the `fine` matcher or with at least
/// `min_inliers` inliers (a later coarse pose with fewer is only an unconfirmed start).
pub fn confirmed_passes(passes: &[PassReport], fine: MatcherKind, min_inliers: usize) -> usize {
    passes.iter().rposition(|p| confirms(p, fine, min_inliers)).map_or(0, |i| i + 1)
}

/// Whether the pose after `passes` (the initial one where there are none) is (nearly) a fixed
/// point of the `fine` matcher's pass: the last pass, if fine, moved less than `max_cm` into it,
/// or a fine solve from it that was not taken did (`rejected_from`: the number of passes taken
/// before each such solve, and its step in cm). `max_cm <= 0` accepts every pose.
pub fn is_fixed_point(passes: &[PassReport], rejected_from: &[(usize, f64)], fine: MatcherKind, max_cm: f64) -> bool {
    let k = passes.len();
    if k == 0 || max_cm <= 0.0 {
        return true;
    }
    let into = passes.last().filter(|p| p.matcher == fine).map(|p| p.step_cm);
    let from = rejected_from.iter().filter(|(j, _)| *j == k).map(|(_, step)| *step);
    into.into_iter().chain(from).any(|step| step < max_cm)
}

/// Whether `pass`'s pose stands on its own: made by the `fine` matcher, or with at least
/// `min_inliers` inliers.
fn confirms(pass: &PassReport, fine: MatcherKind, min_inliers: usize) -> bool {
    pass.matcher == fine || pass.inliers >= min_inliers
}

/// `c2w` with its rotation block re-orthonormalised (poses read from files carry rounding).
pub fn clean_pose(c2w: &DMat4) -> DMat4 {
    let q = glam::DQuat::from_mat3(&glam::DMat3::from_mat4(*c2w)).normalize();
    DMat4::from_rotation_translation(q, c2w.w_axis.truncate())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pass(matcher: MatcherKind, inliers: usize) -> PassReport {
        PassReport { matches: inliers, inliers, rmse_px: 0.5, step_cm: 1.0, step_deg: 0.1, matcher }
    }

    #[test]
    fn a_coarse_pass_stands_only_when_confirmed() {
        use MatcherKind::{Lk, Sift};
        let n = |passes: &[PassReport]| confirmed_passes(passes, Lk, 20);
        assert_eq!(n(&[]), 0);
        assert_eq!(n(&[pass(Sift, 7)]), 0);
        assert_eq!(n(&[pass(Sift, 7), pass(Lk, 30)]), 2);
        assert_eq!(n(&[pass(Sift, 25)]), 1);
        assert_eq!(n(&[pass(Lk, 30), pass(Sift, 7)]), 1);
        assert_eq!(n(&[pass(Sift, 7), pass(Lk, 30), pass(Sift, 6)]), 2);
    }

    #[test]
    fn a_pose_stands_only_as_a_fixed_point_of_the_fine_pass() {
        use MatcherKind::{Lk, Sift};
        let step = |matcher, cm| PassReport { step_cm: cm, ..pass(matcher, 30) };
        let fixed = |passes: &[PassReport], rejected: &[(usize, f64)]| is_fixed_point(passes, rejected, Lk, 1.5);
        // The initial pose needs no check; a check of 0 cm accepts everything.
        assert!(fixed(&[], &[]));
        assert!(is_fixed_point(&[step(Lk, 9.0)], &[], Lk, 0.0));
        // The last LK pass moved 0.2 cm into the pose: converged.
        assert!(fixed(&[step(Sift, 40.0), step(Lk, 0.2)], &[]));
        // It moved 4 cm and the next LK solve from it (after 2 passes) wanted 3.8 cm more: not.
        assert!(!fixed(&[step(Sift, 40.0), step(Lk, 4.0)], &[(2, 3.8)]));
        // ... but one that stayed within 0.6 cm of it confirms it.
        assert!(fixed(&[step(Sift, 40.0), step(Lk, 4.0)], &[(2, 0.6)]));
        // A rejected solve from an earlier pose is no evidence about this one.
        assert!(!fixed(&[step(Lk, 4.0), step(Lk, 3.0)], &[(1, 0.1)]));
        // A SIFT pose (self-confirmed, 30 inliers) with no LK step from it: not shown converged.
        assert!(!fixed(&[step(Sift, 0.1)], &[]));
    }

    #[test]
    fn merged_matches_skip_query_points_already_matched() {
        let m = |q: [f32; 2]| Match { render: [1.0, 1.0], query: q };
        let mut matches = vec![m([10.0, 10.0])];
        merge_matches(&mut matches, vec![m([11.0, 10.5]), m([12.0, 10.0]), m([12.5, 10.0])]);
        // (11, 10.5) is 1.12 px from (10, 10): a duplicate; (12, 10) is 2 px away: new; (12.5, 10)
        // is 0.5 px from it: a duplicate of the one just added.
        let q: Vec<[f32; 2]> = matches.iter().map(|m| m.query).collect();
        assert_eq!(q, vec![[10.0, 10.0], [12.0, 10.0]]);
    }
}
