//! Correspondences between a render (at the current pose estimate) and the query photograph.
//!
//! Two matchers, both built on this crate's own code:
//! - [`MatcherKind::Lk`] (default): Shi-Tomasi corners on the render, tracked into the query by
//!   pyramidal Lucas-Kanade (Bouguet 2001, as OpenCV's `calcOpticalFlowPyrLK`: inverse
//!   compositional steps with the template's gradients, coarse to fine), then tracked back;
//!   a track is kept when the forward-backward error (Kalal et al. 2010) is small. Sub-pixel.
//! - [`MatcherKind::Brief`]: Shi-Tomasi corners on both images, BRIEF descriptors (Calonder et
//!   al. 2010; 256 point-pair tests in a 31x31 patch of the smoothed image, no orientation: the
//!   pose is already close), mutual nearest neighbours in Hamming distance with Lowe's ratio
//!   test and a search radius. Integer-pixel positions.
//!
//! - [`MatcherKind::Sift`]: SIFT keypoints and descriptors on both images (Lowe 2004;
//!   `kornia-imgproc`'s implementation of OpenCV's `cv::SIFT`, 2x upsampled first octave),
//!   mutual nearest neighbours with Lowe's ratio test, no search radius: scale- and
//!   rotation-invariant, so it matches a render made far from the query's pose (the wide
//!   baseline that RAP's MASt3R covers), at lower precision than LK.
//!
//! LK and BRIEF run on local-contrast-normalised grey images (see
//! [`crate::image::Gray::normalized`]), which absorbs the exposure and white-balance differences
//! between render and photograph; SIFT's descriptors are normalised themselves.
//! Positions are in the continuous pixel coordinates that K maps to (pixel centre `u + 0.5`).

use rand::{Rng, SeedableRng};
use rayon::prelude::*;

use crate::image::{pyramid, Gray};

/// Which matcher [`match_images`] runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum MatcherKind {
    /// Pyramidal Lucas-Kanade from the render into the query, forward-backward checked.
    Lk,
    /// Shi-Tomasi + BRIEF, mutual Hamming nearest neighbours.
    Brief,
    /// SIFT on both images, mutual nearest neighbours with Lowe's ratio test (wide baseline).
    Sift,
}

/// Matcher settings.
#[derive(Clone, Debug, PartialEq)]
pub struct MatcherConfig {
    pub kind: MatcherKind,
    /// Most corners kept on the render (best Shi-Tomasi score first, one per grid cell).
    pub max_corners: usize,
    /// Side of the non-maximum-suppression grid cell in pixels.
    pub cell: usize,
    /// Corners scoring below this share of the best score are dropped (OpenCV
    /// `goodFeaturesToTrack` qualityLevel 0.01).
    pub quality: f32,
    /// LK window half-size (OpenCV's default window is 21x21; 7 gives 15x15, enough at 320x240).
    pub lk_half_window: usize,
    /// Pyramid levels (level 0 = full size); 4 levels reach ~ half-window * 8 = 56 px.
    pub lk_levels: usize,
    /// LK iterations per level and the step size (px) that ends them (OpenCV: 30, 0.01).
    pub lk_iterations: usize,
    pub lk_epsilon: f32,
    /// Largest forward-backward error in pixels for a track to be kept.
    pub fb_max_px: f32,
    /// Radius of the local contrast normalisation (pixels at each level); 0 switches it off.
    pub normalize_radius: usize,
    /// BRIEF: Lowe ratio and the largest displacement searched (pixels).
    pub brief_ratio: f32,
    pub brief_radius_px: f32,
    /// SIFT: Lowe's ratio on descriptor distances (Lowe 2004 uses 0.8). Default 0.9: the
    /// matches are mutual nearest neighbours and RANSAC follows; from the procedural scene's
    /// network poses 0.8 refined 12 of 100, 0.9 20 (BENCHMARKS.md, "refine", session 6).
    pub sift_ratio: f32,
    /// SIFT contrast threshold. Default 0.01: OpenCV's 0.04 keeps ~30 keypoints on a 160x120
    /// render, 0.01 ~100 (0.005 refined one frame more of 60, at twice the keypoints).
    pub sift_contrast: f64,
}

impl Default for MatcherConfig {
    fn default() -> Self {
        MatcherConfig {
            kind: MatcherKind::Lk,
            max_corners: 600,
            cell: 8,
            quality: 0.01,
            lk_half_window: 7,
            lk_levels: 4,
            lk_iterations: 30,
            lk_epsilon: 0.01,
            fb_max_px: 0.5,
            normalize_radius: 6,
            brief_ratio: 0.85,
            brief_radius_px: 60.0,
            sift_ratio: 0.9,
            sift_contrast: 0.01,
        }
    }
}

/// One correspondence: `render` position (where the 3D point is lifted from) and `query`
/// position, both in K's continuous pixel coordinates.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Match {
    pub render: [f32; 2],
    pub query: [f32; 2],
}

/// Shi-Tomasi corners of `img` where `mask` (same size, row-major) is true: one per
/// `cell x cell` block (its best), at least `margin` pixels from the border, best first.
/// Returns pixel-centre positions `(u + 0.5, v + 0.5)`.
pub fn corners(img: &Gray, mask: Option<&[bool]>, cfg: &MatcherConfig, margin: usize) -> Vec<[f32; 2]> {
    let score = img.min_eigen(2);
    let best = score.data.iter().copied().fold(0.0f32, f32::max);
    if best <= 0.0 {
        return vec![];
    }
    let floor = cfg.quality * best;
    let (w, h) = (img.width, img.height);
    let cell = cfg.cell.max(1);
    let mut picks = vec![];
    for cv in (0..h).step_by(cell) {
        for cu in (0..w).step_by(cell) {
            let mut top: Option<(f32, usize, usize)> = None;
            for v in cv.max(margin)..(cv + cell).min(h.saturating_sub(margin)) {
                for u in cu.max(margin)..(cu + cell).min(w.saturating_sub(margin)) {
                    let i = v * w + u;
                    if mask.is_some_and(|m| !m[i]) {
                        continue;
                    }
                    let s = score.data[i];
                    if s > floor && top.is_none_or(|t| s > t.0) {
                        top = Some((s, u, v));
                    }
                }
            }
            if let Some(t) = top {
                picks.push(t);
            }
        }
    }
    picks.sort_by(|a, b| b.0.total_cmp(&a.0));
    picks.truncate(cfg.max_corners);
    picks.into_iter().map(|(_, u, v)| [u as f32 + 0.5, v as f32 + 0.5]).collect()
}

/// A pyramid with per-level gradients (the template side of inverse compositional LK).
pub struct LkPyramid {
    pub levels: Vec<Gray>,
    grads: Vec<(Gray, Gray)>,
}

impl LkPyramid {
    pub fn new(img: &Gray, cfg: &MatcherConfig) -> Self {
        let levels: Vec<Gray> = pyramid(img, cfg.lk_levels)
            .into_iter()
            .map(|l| if cfg.normalize_radius > 0 { l.normalized(cfg.normalize_radius) } else { l })
            .collect();
        let grads = levels.iter().map(|l| l.gradients()).collect();
        LkPyramid { levels, grads }
    }
}

/// OpenCV `calcOpticalFlowPyrLK`'s default `minEigThreshold`: the structure tensor's smaller
/// eigenvalue per window pixel below which a track is dropped. It is per pixel on [0, 1]
/// images; these are contrast-normalised (unit local std), so the same bound is far from
/// binding.
const LK_MIN_EIG_PER_PIXEL: f32 = 1e-4;
/// Structure-tensor determinant below which its inverse is not formed.
const LK_MIN_DET: f32 = 1e-12;

/// Tracks `p` (in `from`) into `to` with pyramidal LK starting from the displacement `guess`;
/// returns the position in `to`, or `None` when the window leaves the image or the structure
/// tensor is degenerate.
pub fn lk_track(from: &LkPyramid, to: &LkPyramid, p: [f32; 2], guess: [f32; 2], cfg: &MatcherConfig) -> Option<[f32; 2]> {
    let r = cfg.lk_half_window as isize;
    let top = from.levels.len().min(to.levels.len()) - 1;
    let mut d = [guess[0] / (1 << top) as f32, guess[1] / (1 << top) as f32];
    let mut window = LkWindow::with_half_width(r);
    for level in (0..=top).rev() {
        let scale = 1.0 / (1 << level) as f32;
        let (x, y) = (p[0] * scale, p[1] * scale);
        if !window.fill(&from.levels[level], &from.grads[level], x, y) {
            return None;
        }
        d = window.track(&to.levels[level], x, y, d, cfg)?;
        if level > 0 {
            d = [2.0 * d[0], 2.0 * d[1]];
        }
    }
    let q = [p[0] + d[0], p[1] + d[1]];
    to.levels[0].inside(q[0], q[1], 1.0).then_some(q)
}

/// One level's template window of inverse compositional LK: the template values and
/// gradients, `[(2r+1)^2]` row-major, and the structure tensor `[[a, b], [b, c]]`.
struct LkWindow {
    r: isize,
    tpl: Vec<f32>,
    gxs: Vec<f32>,
    gys: Vec<f32>,
    a: f32,
    b: f32,
    c: f32,
    det: f32,
}

impl LkWindow {
    /// An empty window of half-width `r`, its buffers sized once so that every pyramid
    /// level of a track reuses them.
    fn with_half_width(r: isize) -> Self {
        let n = ((2 * r + 1) * (2 * r + 1)) as usize;
        let empty = || Vec::with_capacity(n);
        LkWindow { r, tpl: empty(), gxs: empty(), gys: empty(), a: 0.0, b: 0.0, c: 0.0, det: 0.0 }
    }

    /// Fills the window from `t` (gradients `gx`, `gy`) around `(x, y)`; false where its
    /// structure tensor is degenerate (a flat or one-directional patch).
    fn fill(&mut self, t: &Gray, (gx, gy): &(Gray, Gray), x: f32, y: f32) -> bool {
        let r = self.r;
        let n = ((2 * r + 1) * (2 * r + 1)) as usize;
        self.tpl.clear();
        self.gxs.clear();
        self.gys.clear();
        let (mut a, mut b, mut c) = (0.0f32, 0.0f32, 0.0f32);
        for dy in -r..=r {
            for dx in -r..=r {
                let (sx, sy) = (x + dx as f32, y + dy as f32);
                self.tpl.push(t.sample(sx, sy));
                let (ix, iy) = (gx.sample(sx, sy), gy.sample(sx, sy));
                self.gxs.push(ix);
                self.gys.push(iy);
                a += ix * ix;
                b += ix * iy;
                c += iy * iy;
            }
        }
        let det = a * c - b * b;
        let min_eig = 0.5 * (a + c) - (0.25 * (a - c) * (a - c) + b * b).sqrt();
        (self.a, self.b, self.c, self.det) = (a, b, c, det);
        !(det.abs() < LK_MIN_DET || min_eig / (n as f32) < LK_MIN_EIG_PER_PIXEL)
    }

    /// Gauss-Newton iterations of the displacement `d` of the window at `(x, y)` into `img`;
    /// `None` where the point leaves the image.
    fn track(&self, img: &Gray, x: f32, y: f32, mut d: [f32; 2], cfg: &MatcherConfig) -> Option<[f32; 2]> {
        let (r, a, b, c, det) = (self.r, self.a, self.b, self.c, self.det);
        for _ in 0..cfg.lk_iterations {
            let (qx, qy) = (x + d[0], y + d[1]);
            // Sampling clamps at the border, so the window may overhang; the point may not.
            if !img.inside(qx, qy, 0.0) {
                return None;
            }
            let (mut bx, mut by) = (0.0f32, 0.0f32);
            let mut k = 0;
            for dy in -r..=r {
                for dx in -r..=r {
                    let e = img.sample(qx + dx as f32, qy + dy as f32) - self.tpl[k];
                    bx += e * self.gxs[k];
                    by += e * self.gys[k];
                    k += 1;
                }
            }
            let step = [-(c * bx - b * by) / det, -(a * by - b * bx) / det];
            d[0] += step[0];
            d[1] += step[1];
            if step[0] * step[0] + step[1] * step[1] < cfg.lk_epsilon * cfg.lk_epsilon {
                break;
            }
        }
        Some(d)
    }
}

/// LK from the render's corners into the query, each track checked by tracking it back.
pub fn match_lk(render: &Gray, query: &Gray, points: &[[f32; 2]], cfg: &MatcherConfig) -> Vec<Match> {
    let pr = LkPyramid::new(render, cfg);
    let pq = LkPyramid::new(query, cfg);
    points
        .par_iter()
        .filter_map(|&p| {
            let q = lk_track(&pr, &pq, p, [0.0, 0.0], cfg)?;
            let back = lk_track(&pq, &pr, q, [p[0] - q[0], p[1] - q[1]], cfg)?;
            let fb = ((back[0] - p[0]).powi(2) + (back[1] - p[1]).powi(2)).sqrt();
            (fb <= cfg.fb_max_px).then_some(Match { render: p, query: q })
        })
        .collect()
}

/// Half the side of the 31x31 test patch (ORB's, Rublee et al. 2011; BRIEF itself used 48x48).
const BRIEF_PATCH_HALF: i32 = 15;
/// Corners nearer the border than this are not described: their test patch would leave the image.
const BRIEF_PATCH_MARGIN: usize = BRIEF_PATCH_HALF as usize + 1;
/// BRIEF compares smoothed pixels (Calonder et al. smooth with a 9x9 Gaussian); a box of this
/// radius (5x5) stands in for it.
const BRIEF_BLUR_RADIUS: usize = 2;
/// The query's corners are found blind (no mask from the model), so it gets this many times the
/// render's corner budget to give each render point a candidate.
const QUERY_CORNER_FACTOR: usize = 2;

/// BRIEF test pairs: 256 pairs of offsets in a 31x31 patch, isotropic Gaussian with
/// sigma = patch / 5 (Calonder et al. 2010, sampling strategy G II), fixed seed.
fn brief_pattern() -> Vec<[i32; 4]> {
    let half = BRIEF_PATCH_HALF as f64;
    let mut rng = rand_pcg::Pcg64::seed_from_u64(0x42f1);
    let sigma = 2.0 * half / 5.0;
    let mut normal = || {
        // Box-Muller.
        let (u1, u2): (f64, f64) = (rng.random_range(1e-12..1.0), rng.random_range(0.0..1.0));
        let z = (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos() * sigma;
        z.round().clamp(-half, half) as i32
    };
    (0..256).map(|_| [normal(), normal(), normal(), normal()]).collect()
}

/// 256-bit descriptor of the patch around integer pixel centre `p` of a smoothed image.
fn brief_descriptor(img: &Gray, p: [f32; 2], pattern: &[[i32; 4]]) -> [u64; 4] {
    let (u, v) = ((p[0] - 0.5) as isize, (p[1] - 0.5) as isize);
    let at = |du: i32, dv: i32| {
        let (x, y) = ((u + du as isize).clamp(0, img.width as isize - 1), (v + dv as isize).clamp(0, img.height as isize - 1));
        img.data[y as usize * img.width + x as usize]
    };
    let mut d = [0u64; 4];
    for (i, t) in pattern.iter().enumerate() {
        if at(t[0], t[1]) < at(t[2], t[3]) {
            d[i / 64] |= 1 << (i % 64);
        }
    }
    d
}

fn hamming(a: &[u64; 4], b: &[u64; 4]) -> u32 {
    a.iter().zip(b).map(|(x, y)| (x ^ y).count_ones()).sum()
}

/// The image BRIEF tests: contrast-normalised when `normalize_radius > 0` (render against
/// photograph), then smoothed.
fn brief_input(g: &Gray, normalize_radius: usize) -> Gray {
    let g = if normalize_radius > 0 { g.normalized(normalize_radius) } else { g.clone() };
    g.box_blur(BRIEF_BLUR_RADIUS)
}

/// The best and second-best Hamming distances from one descriptor to the candidates within
/// the search radius; `best.1` is `usize::MAX` when none is.
struct Nearest {
    best: (u32, usize),
    second: u32,
}

impl Nearest {
    /// `d` at `p` against descriptors `cands` at `pos`, those within `sqrt(r2)` pixels only.
    fn of(d: &[u64; 4], p: [f32; 2], cands: &[[u64; 4]], pos: &[[f32; 2]], r2: f32) -> Nearest {
        let mut n = Nearest { best: (u32::MAX, usize::MAX), second: u32::MAX };
        for (j, c) in cands.iter().enumerate() {
            if (p[0] - pos[j][0]).powi(2) + (p[1] - pos[j][1]).powi(2) > r2 {
                continue;
            }
            let h = hamming(d, c);
            if h < n.best.0 {
                n.second = n.best.0;
                n.best = (h, j);
            } else if h < n.second {
                n.second = h;
            }
        }
        n
    }

    /// Lowe's ratio test: the best clearly ahead of the second (or alone).
    fn distinct(&self, ratio: f32) -> bool {
        self.second == u32::MAX || (self.best.0 as f32) < ratio * self.second as f32
    }
}

/// Shi-Tomasi + BRIEF matching, mutual nearest neighbours within `brief_radius_px`.
pub fn match_brief(render: &Gray, query: &Gray, points: &[[f32; 2]], cfg: &MatcherConfig) -> Vec<Match> {
    let pattern = brief_pattern();
    let (sr, sq) = (brief_input(render, cfg.normalize_radius), brief_input(query, cfg.normalize_radius));
    let qcfg = MatcherConfig { max_corners: cfg.max_corners * QUERY_CORNER_FACTOR, ..cfg.clone() };
    let qpoints = corners(query, None, &qcfg, BRIEF_PATCH_MARGIN);
    let dr: Vec<[u64; 4]> = points.iter().map(|p| brief_descriptor(&sr, *p, &pattern)).collect();
    let dq: Vec<[u64; 4]> = qpoints.iter().map(|p| brief_descriptor(&sq, *p, &pattern)).collect();
    let r2 = cfg.brief_radius_px * cfg.brief_radius_px;
    let backward: Vec<usize> = dq.par_iter().zip(&qpoints).map(|(d, p)| Nearest::of(d, *p, &dr, points, r2).best.1).collect();
    dr.par_iter()
        .zip(points.par_iter())
        .enumerate()
        .filter_map(|(i, (d, p))| {
            let n = Nearest::of(d, *p, &dq, &qpoints, r2);
            let j = n.best.1;
            let mutual = j != usize::MAX && backward[j] == i;
            (mutual && n.distinct(cfg.brief_ratio)).then(|| Match { render: *p, query: qpoints[j] })
        })
        .collect()
}

/// SIFT keypoints and descriptors of one image.
pub type SiftFeatures = kornia_imgproc::features::SiftFeatures;

/// SIFT features of a `[0, 1]` grey image (kornia's SIFT takes OpenCV's 0..255 range).
pub fn sift_features(img: &Gray, contrast: f64) -> SiftFeatures {
    use kornia_imgproc::features::{sift_detect_and_compute, FirstOctave, SiftConfig, SiftWorkspace};
    let scaled: Vec<f32> = img.data.iter().map(|v| v * 255.0).collect();
    // Every octave down to the smallest image SIFT can take (usize::MAX: no cap).
    sift_detect_and_compute(&mut SiftWorkspace::new(), &scaled, img.width, img.height, &SiftConfig { contrast_threshold: contrast, ..SiftConfig::default() }, FirstOctave::Double, usize::MAX, false)
        .unwrap_or_default()
}

/// SIFT matches from `render` (keypoints where `mask` allows) to `query`: mutual nearest
/// neighbours that pass the ratio test. Keypoint `(x, y)` is OpenCV's, pixel centre at integer
/// coordinates, so `+0.5` gives K coordinates.
pub fn match_sift(render: &Gray, query: &Gray, mask: Option<&[bool]>, cfg: &MatcherConfig) -> Vec<Match> {
    match_sift_to(render, &sift_features(query, cfg.sift_contrast), mask, cfg)
}

/// [`match_sift`] against the query's features `fq` (`sift_features(query, cfg.sift_contrast)`),
/// computed once for every render the query is matched to.
pub fn match_sift_to(render: &Gray, fq: &SiftFeatures, mask: Option<&[bool]>, cfg: &MatcherConfig) -> Vec<Match> {
    use kornia_imgproc::features::{sift_match_descriptors, DESCR_LEN};
    let mut fr = sift_features(render, cfg.sift_contrast);
    if let Some(mask) = mask {
        let liftable = |k: &kornia_imgproc::features::SiftKeypoint| {
            let (u, v) = (k.x.round() as isize, k.y.round() as isize);
            u >= 0 && v >= 0 && (u as usize) < render.width && (v as usize) < render.height && mask[v as usize * render.width + u as usize]
        };
        let keep: Vec<usize> = (0..fr.len()).filter(|&i| liftable(&fr.keypoints[i])).collect();
        fr.descriptors = keep.iter().flat_map(|&i| fr.descriptors[i * DESCR_LEN..(i + 1) * DESCR_LEN].to_vec()).collect();
        fr.keypoints = keep.iter().map(|&i| fr.keypoints[i]).collect();
    }
    if fr.is_empty() || fq.is_empty() {
        return vec![];
    }
    sift_match_descriptors(&fr.descriptors, fr.len(), &fq.descriptors, fq.len(), cfg.sift_ratio, true)
        .into_iter()
        .map(|[i, j]| {
            let (a, b) = (fr.keypoints[i as usize], fq.keypoints[j as usize]);
            Match { render: [a.x + 0.5, a.y + 0.5], query: [b.x + 0.5, b.y + 0.5] }
        })
        .collect()
}

/// Corners of `render` (where `mask` allows) matched into `query` with `cfg.kind`.
pub fn match_images(render: &Gray, query: &Gray, mask: Option<&[bool]>, cfg: &MatcherConfig) -> Vec<Match> {
    match cfg.kind {
        MatcherKind::Lk => {
            let points = corners(render, mask, cfg, cfg.lk_half_window + 2);
            match_lk(render, query, &points, cfg)
        }
        MatcherKind::Brief => {
            let points = corners(render, mask, cfg, 16);
            match_brief(render, query, &points, cfg)
        }
        MatcherKind::Sift => match_sift(render, query, mask, cfg),
    }
}
