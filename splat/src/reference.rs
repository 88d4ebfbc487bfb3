//! The CPU reference rasterizer: the test oracle for every GPU stage.
//!
//! Written from the gsplat / INRIA 3DGS equations, in `f64`, with rayon over tiles. It shares no
//! code with the WGSL kernels; only the named constants of [`crate::constants`] (which are
//! `f32`, exactly as the shaders see them, and are widened to `f64` here).
//!
//! Stages, each public so that a GPU stage can be compared on its own:
//! - [`project_gaussian`] / [`project_all`]: EWA projection (world → camera → screen), culling,
//!   the conic, the footprint (gsplat's tight box, opacity-aware, at most 3 sigma) and the
//!   tile bounding box.
//! - [`eval_sh`] / [`sh_basis`] / [`gaussian_colour`]: view-dependent colour, INRIA's real SH
//!   basis up to degree 3, `+ 0.5`, clamped at 0.
//! - [`tile_lists`]: per 16x16 tile, the Gaussians touching it, front to back.
//! - [`render`]: front-to-back alpha compositing of RGB, alpha and expected depth.
//!
//! Non-finite inputs (a NaN mean, a zero quaternion, an infinite scale or opacity logit) cull
//! the Gaussian instead of poisoning the image; every comparison below is written so that a
//! NaN takes the culling branch.

use glam::{DMat3, DVec3};
use rayon::prelude::*;

use crate::camera::Camera;
use crate::constants::{
    ALPHA_MAX, ALPHA_MIN, EIGEN_DISCRIMINANT_MIN, EPS2D, FAR_PLANE, FOV_CLAMP_MARGIN, NEAR_PLANE,
    RADIUS_MAX, SIGMA_EXTENT, TILE_SIZE, TRANSMITTANCE_MIN,
};
use crate::gaussians::{sh_rest_coeffs, Gaussians, MAX_SH_DEGREE, SH_C0};
use crate::output::RenderOutput;

/// Degree-1 SH basis constant, `sqrt(3 / (4 pi))` (INRIA `SH_C1`).
pub const SH_C1: f64 = 0.488_602_511_902_919_9;
/// Degree-2 SH basis constants (INRIA `SH_C2`).
pub const SH_C2: [f64; 5] = [
    1.092_548_430_592_079_2,
    -1.092_548_430_592_079_2,
    0.315_391_565_252_520_05,
    -1.092_548_430_592_079_2,
    0.546_274_215_296_039_6,
];
/// Degree-3 SH basis constants (INRIA `SH_C3`).
pub const SH_C3: [f64; 7] = [
    -0.590_043_589_926_643_5,
    2.890_611_442_640_554,
    -0.457_045_799_464_465_8,
    0.373_176_332_590_115_4,
    -0.457_045_799_464_465_8,
    1.445_305_721_320_277,
    -0.590_043_589_926_643_5,
];

/// One Gaussian after projection into a camera (gsplat's `means2d`, `conics`, `depths`,
/// `radii`, plus the opacity and the tile bounding box).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Projected {
    /// Pixel coordinates of the projected mean `(x, y)` (pixel `(u, v)` has its centre at
    /// `(u + 0.5, v + 0.5)`).
    pub mean2d: [f64; 2],
    /// Inverse of the dilated 2D covariance: `(a, b, c)` for `[[a, b], [b, c]]`.
    pub conic: [f64; 3],
    /// Camera-space z of the mean (metres).
    pub depth: f64,
    /// Footprint half-widths `(x, y)` in whole pixels ([`footprint_radii`]).
    pub radii: [f64; 2],
    /// `sigmoid(opacity logit)`.
    pub opacity: f64,
    /// First tile `(x, y)` touched, inclusive.
    pub tile_min: [u32; 2],
    /// Last tile `(x, y)` touched, exclusive.
    pub tile_max: [u32; 2],
}

impl Projected {
    /// The dilated 2D covariance `(xx, xy, yy)`, recovered from the conic.
    pub fn cov2d(&self) -> [f64; 3] {
        let [a, b, c] = self.conic;
        let det = a * c - b * b;
        [c / det, -b / det, a / det]
    }
}

/// The tile grid of a camera: `(tiles_x, tiles_y) = (ceil(W / 16), ceil(H / 16))`.
pub fn tile_grid(cam: &Camera) -> (u32, u32) {
    (cam.width.div_ceil(TILE_SIZE), cam.height.div_ceil(TILE_SIZE))
}

fn sigmoid64(x: f64) -> f64 {
    1.0 / (1.0 + (-x).exp())
}

/// Rotation matrix of a `(w, x, y, z)` quaternion, normalised first; `None` when its norm is
/// zero or not finite.
fn quat_to_rotmat(q: [f32; 4]) -> Option<DMat3> {
    let [w, x, y, z] = q.map(f64::from);
    let n = (w * w + x * x + y * y + z * z).sqrt();
    if !n.is_finite() || n <= 0.0 {
        return None;
    }
    let (w, x, y, z) = (w / n, x / n, y / n, z / n);
    // Rows of R; glam takes columns.
    let r0 = [1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - w * z), 2.0 * (x * z + w * y)];
    let r1 = [2.0 * (x * y + w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - w * x)];
    let r2 = [2.0 * (x * z - w * y), 2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y)];
    Some(DMat3::from_cols(
        DVec3::new(r0[0], r1[0], r2[0]),
        DVec3::new(r0[1], r1[1], r2[1]),
        DVec3::new(r0[2], r1[2], r2[2]),
    ))
}

/// The world-space covariance `Σ = (R S)(R S)^T` of Gaussian `i`; `None` if its quaternion
/// cannot be normalised.
pub fn covariance3d(g: &Gaussians, i: usize) -> Option<DMat3> {
    let r = quat_to_rotmat(g.quats[i])?;
    let s = g.log_scales[i].map(|v| f64::from(v).exp());
    let m = r * DMat3::from_diagonal(DVec3::from(s));
    Some(m * m.transpose())
}

/// Standard deviations within which a Gaussian of peak `opacity` reaches [`ALPHA_MIN`], at most
/// [`SIGMA_EXTENT`] (gsplat's opacity-aware box, StopThePop arXiv 2402.00525 B.2): beyond it
/// every pixel's alpha is below [`ALPHA_MIN`] and skipped anyway.
pub fn footprint_extent(opacity: f64) -> f64 {
    let below = (opacity / f64::from(ALPHA_MIN)).max(1.0).ln();
    f64::from(SIGMA_EXTENT).min((2.0 * below).sqrt())
}

/// Footprint half-widths `(x, y)` in whole pixels of a Gaussian with the dilated 2D covariance
/// `[[a, b], [b, c]]` and peak `opacity`: the bounding box of its ellipse at
/// [`footprint_extent`] standard deviations, each side capped by the largest eigenvalue's
/// (gsplat `fully_fused_projection`). 0 when the Gaussian is too faint to show.
pub fn footprint_radii([a, b, c]: [f64; 3], opacity: f64) -> [f64; 2] {
    let extent = footprint_extent(opacity);
    let mid = 0.5 * (a + c);
    let det = a * c - b * b;
    let v1 = mid + (mid * mid - det).max(f64::from(EIGEN_DISCRIMINANT_MIN)).sqrt();
    let r1 = extent * v1.sqrt();
    [(extent * a.sqrt()).min(r1).ceil(), (extent * c.sqrt()).min(r1).ceil()]
}

/// Projects Gaussian `i` into `cam` (gsplat `fully_fused_projection`, pinhole). `None` when it
/// is culled: outside the near/far planes, a degenerate 2D covariance, a zero footprint (too
/// faint to show), off the image, or an empty tile box.
pub fn project_gaussian(g: &Gaussians, i: usize, cam: &Camera) -> Option<Projected> {
    let w2c = cam.w2c();
    project_with(g, i, cam, &DMat3::from_mat4(w2c), w2c.w_axis.truncate())
}

fn project_with(g: &Gaussians, i: usize, cam: &Camera, r_w2c: &DMat3, t_w2c: DVec3) -> Option<Projected> {
    let mean = DVec3::from(g.means[i].map(f64::from));
    let p = *r_w2c * mean + t_w2c;
    let z = p.z;
    if z.is_nan() || z < f64::from(NEAR_PLANE) || z > f64::from(FAR_PLANE) {
        return None;
    }
    let sigma_c = *r_w2c * covariance3d(g, i)? * r_w2c.transpose();
    let cov2d = ewa_covariance2d(&sigma_c, p, cam);
    let conic = conic_of(cov2d)?;
    let mean2d = [cam.fx * p.x / z + cam.cx, cam.fy * p.y / z + cam.cy];
    if !(mean2d[0].is_finite() && mean2d[1].is_finite()) {
        return None;
    }
    let opacity = sigmoid64(f64::from(g.opacity_logits[i]));
    if !opacity.is_finite() {
        return None;
    }
    let exact = footprint_radii(cov2d, opacity);
    if !exact.iter().all(|r| r.is_finite() && *r > 0.0) {
        return None;
    }
    let radii = exact.map(|r| r.min(f64::from(RADIUS_MAX)));
    let (tile_min, tile_max) = tile_box(mean2d, radii, cam)?;
    Some(Projected { mean2d, conic, depth: z, radii, opacity, tile_min, tile_max })
}

/// The image-plane covariance `[a, b, c]` (of `[[a, b], [b, c]]`) of a camera-space covariance
/// `sigma_c` centred at `p`: the EWA Jacobian of the pinhole projection, with gsplat's clamp of
/// x/z, y/z to the frustum widened by [`FOV_CLAMP_MARGIN`], then dilated by [`EPS2D`].
fn ewa_covariance2d(sigma_c: &DMat3, p: DVec3, cam: &Camera) -> [f64; 3] {
    let (x, y, z) = (p.x, p.y, p.z);
    let (w, h) = (f64::from(cam.width), f64::from(cam.height));
    let (fx, fy, cx, cy) = (cam.fx, cam.fy, cam.cx, cam.cy);
    let margin = f64::from(FOV_CLAMP_MARGIN);
    let tan_fovx = 0.5 * w / fx;
    let tan_fovy = 0.5 * h / fy;
    let lim_x_pos = (w - cx) / fx + margin * tan_fovx;
    let lim_x_neg = cx / fx + margin * tan_fovx;
    let lim_y_pos = (h - cy) / fy + margin * tan_fovy;
    let lim_y_neg = cy / fy + margin * tan_fovy;
    let tx = z * lim_x_pos.min((-lim_x_neg).max(x / z));
    let ty = z * lim_y_pos.min((-lim_y_neg).max(y / z));
    let j0 = DVec3::new(fx / z, 0.0, -fx * tx / (z * z));
    let j1 = DVec3::new(0.0, fy / z, -fy * ty / (z * z));
    let eps = f64::from(EPS2D);
    [j0.dot(*sigma_c * j0) + eps, j0.dot(*sigma_c * j1), j1.dot(*sigma_c * j1) + eps]
}

/// The inverse `[c, -b, a] / det` of a 2D covariance `[a, b, c]`; `None` where it is
/// degenerate (det <= 0 or NaN) or the inverse is not finite.
fn conic_of([a, b, c]: [f64; 3]) -> Option<[f64; 3]> {
    let det = a * c - b * b;
    if det.is_nan() || det <= 0.0 {
        return None;
    }
    let conic = [c / det, -b / det, a / det];
    conic.iter().all(|v| v.is_finite()).then_some(conic)
}

/// The tiles `[min, max)` (x, y) covered by the box of half-widths `radii` around `mean2d`,
/// clamped to the image's tile grid; `None` where the box misses the image or covers no tile.
fn tile_box(mean2d: [f64; 2], radii: [f64; 2], cam: &Camera) -> Option<([u32; 2], [u32; 2])> {
    let (w, h) = (f64::from(cam.width), f64::from(cam.height));
    if mean2d[0] + radii[0] <= 0.0 || mean2d[0] - radii[0] >= w || mean2d[1] + radii[1] <= 0.0 || mean2d[1] - radii[1] >= h {
        return None;
    }
    let (tiles_x, tiles_y) = tile_grid(cam);
    let ts = f64::from(TILE_SIZE);
    let tile = |v: f64, n: u32| v.clamp(0.0, f64::from(n)) as u32;
    let tile_min = [tile(((mean2d[0] - radii[0]) / ts).floor(), tiles_x), tile(((mean2d[1] - radii[1]) / ts).floor(), tiles_y)];
    let tile_max = [tile(((mean2d[0] + radii[0]) / ts).ceil(), tiles_x), tile(((mean2d[1] + radii[1]) / ts).ceil(), tiles_y)];
    (tile_min[0] < tile_max[0] && tile_min[1] < tile_max[1]).then_some((tile_min, tile_max))
}

/// [`project_gaussian`] for every Gaussian, in parallel: `[n]`, `None` where culled.
pub fn project_all(g: &Gaussians, cam: &Camera) -> Vec<Option<Projected>> {
    let w2c = cam.w2c();
    let (r, t) = (DMat3::from_mat4(w2c), w2c.w_axis.truncate());
    (0..g.len()).into_par_iter().map(|i| project_with(g, i, cam, &r, t)).collect()
}

/// INRIA's real SH basis at unit direction `dir`, `[16]`: index 0 is `C0`, index `k` multiplies
/// SH coefficient `k` (rest coefficient `k - 1`). Signs as INRIA's `computeColorFromSH`.
pub fn sh_basis(dir: [f64; 3]) -> [f64; 16] {
    let [x, y, z] = dir;
    let (xx, yy, zz) = (x * x, y * y, z * z);
    let (xy, yz, xz) = (x * y, y * z, x * z);
    [
        SH_C0,
        -SH_C1 * y,
        SH_C1 * z,
        -SH_C1 * x,
        SH_C2[0] * xy,
        SH_C2[1] * yz,
        SH_C2[2] * (2.0 * zz - xx - yy),
        SH_C2[3] * xz,
        SH_C2[4] * (xx - yy),
        SH_C3[0] * y * (3.0 * xx - yy),
        SH_C3[1] * xy * z,
        SH_C3[2] * y * (4.0 * zz - xx - yy),
        SH_C3[3] * z * (2.0 * zz - 3.0 * xx - 3.0 * yy),
        SH_C3[4] * x * (4.0 * zz - xx - yy),
        SH_C3[5] * z * (xx - yy),
        SH_C3[6] * x * (xx - 3.0 * yy),
    ]
}

/// Colour of SH coefficients seen along unit direction `dir` (world, from the camera centre
/// to the mean): `max(SH(dir) + 0.5, 0)` per channel.
///
/// `dc` is `[3]` (rgb); `rest` is `[sh_rest_coeffs(degree)][3]` flattened, coefficient-major
/// with rgb innermost (the layout of [`Gaussians::sh_rest`]); extra trailing values are ignored.
pub fn eval_sh(degree: u32, dc: [f32; 3], rest: &[f32], dir: [f64; 3]) -> [f64; 3] {
    assert!(degree <= MAX_SH_DEGREE, "SH degree {degree} > {MAX_SH_DEGREE}");
    let k = sh_rest_coeffs(degree);
    assert!(rest.len() >= k * 3, "SH rest has {} values, degree {degree} needs {}", rest.len(), k * 3);
    let basis = sh_basis(dir);
    std::array::from_fn(|c| {
        let mut v = basis[0] * f64::from(dc[c]);
        for j in 0..k {
            v += basis[j + 1] * f64::from(rest[j * 3 + c]);
        }
        (v + 0.5).max(0.0)
    })
}

/// Colour of Gaussian `i` seen from `cam`: [`eval_sh`] along `normalize(mean - centre)`.
pub fn gaussian_colour(g: &Gaussians, i: usize, cam: &Camera) -> [f64; 3] {
    let mean = DVec3::from(g.means[i].map(f64::from));
    let dir = (mean - cam.centre()).normalize();
    eval_sh(g.sh_degree, g.sh_dc[i], g.sh_rest_of(i), dir.to_array())
}

fn build_tile_lists(projected: &[Option<Projected>], tiles_x: u32, tiles_y: u32) -> Vec<Vec<u32>> {
    assert!(projected.len() <= u32::MAX as usize, "more Gaussians than u32 indices");
    let mut lists = vec![Vec::new(); tiles_x as usize * tiles_y as usize];
    for (i, p) in projected.iter().enumerate() {
        if let Some(p) = p {
            for ty in p.tile_min[1]..p.tile_max[1] {
                for tx in p.tile_min[0]..p.tile_max[0] {
                    lists[(ty * tiles_x + tx) as usize].push(i as u32);
                }
            }
        }
    }
    // The sort key is the depth rounded to f32, as the renderer's depth key is an f32 bit
    // pattern: two Gaussians less than one f32 step apart are ties, broken by index.
    let depth = |i: u32| projected[i as usize].as_ref().map_or(f32::INFINITY, |p| p.depth as f32);
    lists.par_iter_mut().for_each(|l| l.sort_by(|&a, &b| depth(a).total_cmp(&depth(b)).then(a.cmp(&b))));
    lists
}

/// Per tile (row-major, `tiles_x * tiles_y` of [`tile_grid`]), the indices of the Gaussians
/// whose tile box contains it, sorted by (depth as f32 ascending, index ascending).
pub fn tile_lists(g: &Gaussians, cam: &Camera) -> Vec<Vec<u32>> {
    let (tiles_x, tiles_y) = tile_grid(cam);
    build_tile_lists(&project_all(g, cam), tiles_x, tiles_y)
}

/// One composited pixel: rgb (background included), alpha, expected depth.
type Pixel = ([f64; 3], f64, f64);

/// Front-to-back compositing of one pixel over its tile's list (gsplat
/// `rasterize_to_pixels_fwd`).
fn composite(
    px: f64,
    py: f64,
    list: &[u32],
    projected: &[Option<Projected>],
    colours: &[[f64; 3]],
    background: [f64; 3],
) -> Pixel {
    let (alpha_max, alpha_min, t_min) =
        (f64::from(ALPHA_MAX), f64::from(ALPHA_MIN), f64::from(TRANSMITTANCE_MIN));
    let mut t = 1.0f64;
    let mut rgb = [0.0f64; 3];
    let mut depth_acc = 0.0f64;
    for &gi in list {
        let p = projected[gi as usize].as_ref().expect("listed Gaussians are projected");
        let dx = p.mean2d[0] - px;
        let dy = p.mean2d[1] - py;
        let sigma = 0.5 * (p.conic[0] * dx * dx + p.conic[2] * dy * dy) + p.conic[1] * dx * dy;
        if sigma < 0.0 {
            continue;
        }
        let alpha = alpha_max.min(p.opacity * (-sigma).exp());
        if alpha < alpha_min {
            continue;
        }
        let next_t = t * (1.0 - alpha);
        if next_t <= t_min {
            break;
        }
        let w = alpha * t;
        for (acc, col) in rgb.iter_mut().zip(colours[gi as usize]) {
            *acc += w * col;
        }
        depth_acc += w * p.depth;
        t = next_t;
    }
    let alpha = 1.0 - t;
    for (acc, bg) in rgb.iter_mut().zip(background) {
        *acc += t * bg;
    }
    let depth = if alpha > 0.0 { depth_acc / alpha } else { 0.0 };
    (rgb, alpha, depth)
}

/// Renders `g` from `cam` over `background`: RGB `[h][w][3]`, alpha `[h][w]`, expected depth
/// `[h][w]` (0 where nothing was hit), as gsplat's `rasterization` with `render_mode="RGB+ED"`
/// and the constants of [`crate::constants`].
pub fn render(g: &Gaussians, cam: &Camera, background: [f32; 3]) -> RenderOutput {
    let planes = render_f64(g, cam, background);
    RenderOutput {
        width: cam.width,
        height: cam.height,
        rgb: planes.rgb.iter().map(|&v| v as f32).collect(),
        alpha: planes.alpha.iter().map(|&v| v as f32).collect(),
        depth: planes.depth.iter().map(|&v| v as f32).collect(),
    }
}

/// [`render`]'s planes before rounding to f32 (finite-difference oracles need the f64 values:
/// f32 rounding of the outputs would swamp small parameter steps).
#[derive(Clone, Debug)]
pub struct RenderF64 {
    /// `[h][w][3]`
    pub rgb: Vec<f64>,
    /// `[h][w]`
    pub alpha: Vec<f64>,
    /// `[h][w]`
    pub depth: Vec<f64>,
}

/// The CPU render in f64 throughout.
pub fn render_f64(g: &Gaussians, cam: &Camera, background: [f32; 3]) -> RenderF64 {
    let (width, height) = (cam.width as usize, cam.height as usize);
    let (tiles_x, tiles_y) = tile_grid(cam);
    let projected = project_all(g, cam);
    let colours: Vec<[f64; 3]> = projected
        .par_iter()
        .enumerate()
        .map(|(i, p)| if p.is_some() { gaussian_colour(g, i, cam) } else { [0.0; 3] })
        .collect();
    let lists = build_tile_lists(&projected, tiles_x, tiles_y);
    let bg = background.map(f64::from);
    let ts = TILE_SIZE as usize;

    let tiles: Vec<Vec<Pixel>> = (0..lists.len())
        .into_par_iter()
        .map(|tile| {
            let (tx, ty) = (tile % tiles_x as usize, tile / tiles_x as usize);
            let (u0, v0) = (tx * ts, ty * ts);
            let (u1, v1) = ((u0 + ts).min(width), (v0 + ts).min(height));
            let mut out = Vec::with_capacity((u1 - u0) * (v1 - v0));
            for v in v0..v1 {
                for u in u0..u1 {
                    out.push(composite(
                        u as f64 + 0.5,
                        v as f64 + 0.5,
                        &lists[tile],
                        &projected,
                        &colours,
                        bg,
                    ));
                }
            }
            out
        })
        .collect();

    let mut out = RenderF64 { rgb: vec![0.0; width * height * 3], alpha: vec![0.0; width * height], depth: vec![0.0; width * height] };
    for (tile, pixels) in tiles.iter().enumerate() {
        let (tx, ty) = (tile % tiles_x as usize, tile / tiles_x as usize);
        let (u0, v0) = (tx * ts, ty * ts);
        let tile_w = (u0 + ts).min(width) - u0;
        for (k, (rgb, alpha, depth)) in pixels.iter().enumerate() {
            let pix = (v0 + k / tile_w) * width + u0 + k % tile_w;
            out.rgb[pix * 3..pix * 3 + 3].copy_from_slice(rgb);
            out.alpha[pix] = *alpha;
            out.depth[pix] = *depth;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::look_at;
    use crate::gaussians::{logit, rgb_to_sh_dc};
    use glam::{DMat4, DQuat};
    use rand::{Rng, SeedableRng};

    const F: f64 = 200.0;
    const W: u32 = 64;
    const H: u32 = 48;

    /// Camera at the origin looking along +z (identity c2w), principal point at the centre.
    fn cam() -> Camera {
        Camera { c2w: DMat4::IDENTITY, fx: F, fy: F, cx: 32.0, cy: 24.0, width: W, height: H }
    }

    fn eps() -> f64 {
        f64::from(EPS2D)
    }

    /// One test Gaussian: (mean, scales, quat, opacity, rgb).
    type Item = ([f32; 3], [f32; 3], [f32; 4], f32, [f32; 3]);

    /// A degree-0 model.
    fn model(items: &[Item]) -> Gaussians {
        let mut g = Gaussians::default();
        for &(m, s, q, o, c) in items {
            g.means.push(m);
            g.log_scales.push(s.map(f32::ln));
            g.quats.push(q);
            g.opacity_logits.push(logit(o));
            g.sh_dc.push(c.map(rgb_to_sh_dc));
        }
        g.validate().unwrap();
        g
    }

    const ID: [f32; 4] = [1.0, 0.0, 0.0, 0.0];

    /// The scale actually stored (exp of the f32 log-scale), axis `a` of Gaussian `i`.
    fn scale(g: &Gaussians, i: usize, a: usize) -> f64 {
        f64::from(g.log_scales[i][a]).exp()
    }

    fn pix(out: &RenderOutput, u: usize, v: usize) -> ([f32; 3], f32, f32) {
        let i = v * out.width as usize + u;
        ([out.rgb[i * 3], out.rgb[i * 3 + 1], out.rgb[i * 3 + 2]], out.alpha[i], out.depth[i])
    }

    #[test]
    fn isotropic_gaussian_closed_form() {
        // sigma_px = f s / z = 200 * 0.05 / 2 = 5 px.
        let colour = [0.2, 0.5, 0.9];
        let g = model(&[([0.0, 0.0, 2.0], [0.05; 3], ID, 0.8, colour)]);
        let p = project_gaussian(&g, 0, &cam()).expect("visible");
        let s2 = (F * scale(&g, 0, 0) / 2.0).powi(2) + eps();
        assert!((s2 - 25.3).abs() < 1e-5);
        assert_eq!(p.mean2d, [32.0, 24.0]);
        assert!((p.depth - 2.0).abs() < 1e-12);
        assert!((p.conic[0] - 1.0 / s2).abs() < 1e-12 && (p.conic[2] - 1.0 / s2).abs() < 1e-12);
        assert!(p.conic[1].abs() < 1e-15);
        // Isotropic: each axis' variance is s2 (below the floored largest eigenvalue), and
        // opacity 0.8 reaches 1/255 beyond 3 sigma, so the half-width is ceil(3 sqrt(s2)).
        let expect_r = (3.0 * s2.sqrt()).ceil();
        assert_eq!(p.radii, [expect_r; 2]);
        assert_eq!(p.radii, [16.0; 2]);
        assert_eq!((p.tile_min, p.tile_max), ([1, 0], [3, 3]));
        let o = p.opacity;
        assert!((o - 0.8).abs() < 1e-6);

        let bg = [0.1f32, 0.2, 0.3];
        let out = render(&g, &cam(), bg);
        assert_eq!(
            (out.width, out.height, out.rgb.len(), out.alpha.len()),
            (W, H, (W * H * 3) as usize, (W * H) as usize)
        );
        // Peak: pixel (32, 24) has its centre at (32.5, 24.5), offset (0.5, 0.5) from the mean.
        let peak = (0.99f64).min(o * (-0.5 * 0.5 / s2).exp());
        let (rgb, a, d) = pix(&out, 32, 24);
        assert!((f64::from(a) - peak).abs() < 1e-6, "{a} vs {peak}");
        for c in 0..3 {
            let want = peak * f64::from(colour[c]) + (1.0 - peak) * f64::from(bg[c]);
            assert!((f64::from(rgb[c]) - want).abs() < 1e-5, "channel {c}: {} vs {want}", rgb[c]);
        }
        assert!((d - 2.0).abs() < 1e-6);
        // Falloff along +x.
        for k in [1usize, 3, 6, 9, 12] {
            let r2 = (k as f64 + 0.5).powi(2) + 0.25;
            let want = o * (-0.5 * r2 / s2).exp();
            let (_, a, _) = pix(&out, 32 + k, 24);
            assert!((f64::from(a) - want).abs() < 1e-6, "k={k}: {a} vs {want}");
        }
        // In a listed tile but below ALPHA_MIN: skipped, exactly nothing.
        assert_eq!(pix(&out, 47, 39).1, 0.0);
        assert_eq!(pix(&out, 47, 39).0, bg);
        // In an unlisted tile.
        assert_eq!(pix(&out, 5, 5), (bg, 0.0, 0.0));
    }

    #[test]
    fn the_footprint_shrinks_with_opacity_and_follows_each_axis() {
        // sigma_px = 5 px as above; a faint one reaches 1/255 at sqrt(2 ln(255 o)) sigma.
        let faint = model(&[([0.0, 0.0, 2.0], [0.05; 3], ID, 0.05, [1.0; 3])]);
        let p = project_gaussian(&faint, 0, &cam()).expect("visible");
        let s2 = (F * scale(&faint, 0, 0) / 2.0).powi(2) + eps();
        let extent = (2.0 * (p.opacity * 255.0).ln()).sqrt();
        assert!(extent > 2.2 && extent < 2.3, "{extent}");
        assert_eq!(p.radii, [(extent * s2.sqrt()).ceil(); 2]);
        assert_eq!(p.radii, [12.0; 2]);
        // Below 1/255 nowhere shows: culled.
        let invisible = model(&[([0.0, 0.0, 2.0], [0.05; 3], ID, 0.003, [1.0; 3])]);
        assert!(project_gaussian(&invisible, 0, &cam()).is_none());
        // Long in x, thin in y (scales 0.1 and 0.01 m at 2 m: 10 and 1 px): each half-width
        // from its own axis, not both from the long one.
        let needle = model(&[([0.0, 0.0, 2.0], [0.1, 0.01, 0.01], ID, 0.9, [1.0; 3])]);
        let p = project_gaussian(&needle, 0, &cam()).expect("visible");
        let (sx2, sy2) = ((F * scale(&needle, 0, 0) / 2.0).powi(2) + eps(), (F * scale(&needle, 0, 1) / 2.0).powi(2) + eps());
        assert_eq!(p.radii, [(3.0 * sx2.sqrt()).ceil(), (3.0 * sy2.sqrt()).ceil()]);
        assert_eq!(p.radii, [31.0, 4.0]);
        assert_eq!((p.tile_min, p.tile_max), ([0, 1], [4, 2]));
    }

    /// Composites every Gaussian at every pixel, front to back, with no tiles: the oracle
    /// for the footprint (only the alpha threshold decides what shows). Every Gaussian must
    /// project: the caller keeps their centres on the image, so no culling decision rests on
    /// the footprint under test.
    fn render_without_tiles(g: &Gaussians, cam: &Camera) -> Vec<f64> {
        let mut order: Vec<(usize, Projected)> = (0..g.len())
            .map(|i| (i, project_gaussian(g, i, cam).unwrap_or_else(|| panic!("Gaussian {i} culled"))))
            .collect();
        order.sort_by(|a, b| a.1.depth.total_cmp(&b.1.depth).then(a.0.cmp(&b.0)));
        let mut alpha = vec![0.0; (cam.width * cam.height) as usize];
        for (k, a) in alpha.iter_mut().enumerate() {
            let centre = [(k % cam.width as usize) as f64 + 0.5, (k / cam.width as usize) as f64 + 0.5];
            let mut t = 1.0;
            for (_, p) in &order {
                let (dx, dy) = (p.mean2d[0] - centre[0], p.mean2d[1] - centre[1]);
                let sigma = 0.5 * (p.conic[0] * dx * dx + p.conic[2] * dy * dy) + p.conic[1] * dx * dy;
                let a = f64::from(ALPHA_MAX).min(p.opacity * (-sigma).exp());
                if sigma < 0.0 || a < f64::from(ALPHA_MIN) {
                    continue;
                }
                if t * (1.0 - a) <= f64::from(TRANSMITTANCE_MIN) {
                    break;
                }
                t *= 1.0 - a;
            }
            *a = 1.0 - t;
        }
        alpha
    }

    #[test]
    fn faint_gaussians_lose_nothing_to_their_footprint() {
        // Below opacity ALPHA_MIN e^4.5 (0.35) the 3-sigma cap never binds: every pixel whose
        // alpha reaches 1/255 lies in the footprint, so the tiled render equals one with no
        // tiles, for round, long and thin Gaussians alike. Centres lie on the image (|x/z| <
        // 0.15, |y/z| < 0.11 against half-widths 0.16 and 0.12), so none is culled off it;
        // their footprints still run over its edges.
        let cam = cam();
        let mut rng = rand_pcg::Pcg64::seed_from_u64(11);
        let mut g = Gaussians::default();
        for _ in 0..300 {
            let z = rng.random_range(1.5..4.0f32);
            g.means.push([rng.random_range(-0.15..0.15f32) * z, rng.random_range(-0.11..0.11f32) * z, z]);
            g.log_scales.push([0; 3].map(|_| rng.random_range(0.002..0.08f32).ln()));
            let q = DQuat::from_euler(glam::EulerRot::XYZ, rng.random_range(-3.0..3.0), rng.random_range(-3.0..3.0), rng.random_range(-3.0..3.0));
            g.quats.push([q.w as f32, q.x as f32, q.y as f32, q.z as f32]);
            g.opacity_logits.push(logit(rng.random_range(0.01..0.34f32)));
            g.sh_dc.push([rgb_to_sh_dc(0.5); 3]);
        }
        let tiled = render_f64(&g, &cam, [0.0; 3]).alpha;
        let free = render_without_tiles(&g, &cam);
        let worst = tiled.iter().zip(&free).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
        assert!(worst < 1e-12, "largest alpha difference {worst}");
        assert!(free.iter().filter(|&&a| a > 0.5).count() > 100, "the scene must cover the image");
    }

    #[test]
    fn nearer_gaussian_occludes_regardless_of_index() {
        let near = ([0.0, 0.0, 2.0], [0.2; 3], ID, 0.99, [1.0, 0.0, 0.0]);
        let far = ([0.0, 0.0, 3.0], [0.3; 3], ID, 0.99, [0.0, 1.0, 0.0]);
        let a = render(&model(&[near, far]), &cam(), [0.0; 3]);
        let b = render(&model(&[far, near]), &cam(), [0.0; 3]);
        assert_eq!(a, b);
        let (rgb, alpha, depth) = pix(&a, 32, 24);
        assert!(rgb[0] > 0.95 && rgb[1] < 0.02 && rgb[2] < 1e-6, "{rgb:?}");
        assert!(alpha > 0.98);
        // Expected depth is dominated by the near one.
        let g = model(&[near, far]);
        let (pn, pf) = (project_gaussian(&g, 0, &cam()).unwrap(), project_gaussian(&g, 1, &cam()).unwrap());
        let alpha_at = |p: &Projected| {
            let (dx, dy) = (p.mean2d[0] - 32.5, p.mean2d[1] - 24.5);
            let s = 0.5 * (p.conic[0] * dx * dx + p.conic[2] * dy * dy) + p.conic[1] * dx * dy;
            (0.99f64).min(p.opacity * (-s).exp())
        };
        let (an, af) = (alpha_at(&pn), alpha_at(&pf));
        let wf = (1.0 - an) * af;
        let want = (an * 2.0 + wf * 3.0) / (an + wf);
        assert!((f64::from(depth) - want).abs() < 1e-5, "{depth} vs {want}");
        assert!((f64::from(rgb[1]) - wf).abs() < 1e-6);
    }

    #[test]
    fn gaussians_behind_or_too_near_are_culled() {
        let behind = ([0.0, 0.0, -2.0], [0.3; 3], ID, 0.9, [1.0; 3]);
        let too_near = ([0.0, 0.0, 0.005], [0.3; 3], ID, 0.9, [1.0; 3]);
        let off_image = ([50.0, 0.0, 2.0], [0.01; 3], ID, 0.9, [1.0; 3]);
        let g = model(&[behind, too_near, off_image]);
        for i in 0..3 {
            assert!(project_gaussian(&g, i, &cam()).is_none(), "Gaussian {i} should be culled");
        }
        assert!(tile_lists(&g, &cam()).iter().all(Vec::is_empty));
        let out = render(&g, &cam(), [0.25, 0.5, 0.75]);
        assert!(out.alpha.iter().all(|&a| a == 0.0));
        assert!(out.depth.iter().all(|&d| d == 0.0));
        assert!(out.rgb.chunks(3).all(|c| c == [0.25, 0.5, 0.75]));
    }

    #[test]
    fn non_finite_or_degenerate_inputs_are_culled() {
        let mut g = model(&[([0.0, 0.0, 2.0], [0.1; 3], ID, 0.9, [1.0; 3]); 4]);
        g.means[0][0] = f32::NAN;
        g.quats[1] = [0.0; 4];
        g.log_scales[2][1] = f32::INFINITY;
        g.opacity_logits[3] = f32::NAN;
        for i in 0..4 {
            assert!(project_gaussian(&g, i, &cam()).is_none(), "Gaussian {i} should be culled");
        }
    }

    #[test]
    fn expected_depth_of_one_opaque_gaussian_is_its_z() {
        let g = model(&[([0.1, -0.05, 2.5], [0.5; 3], [0.3, 0.2, -0.4, 0.8], 0.999, [0.5; 3])]);
        let out = render(&g, &cam(), [0.0; 3]);
        let mut hit = 0;
        for (&a, &d) in out.alpha.iter().zip(&out.depth) {
            if a > 0.0 {
                hit += 1;
                assert!((d - 2.5).abs() < 1e-6, "{d}");
            } else {
                assert_eq!(d, 0.0);
            }
        }
        assert_eq!(hit, (W * H) as usize, "the Gaussian covers the whole image");
    }

    #[test]
    fn saturated_pixel_stops_before_the_gaussian_that_would_cross_the_threshold() {
        // Two clamped Gaussians (alpha = ALPHA_MAX each) leave T = (1 - 0.99f32)^2 < 1e-4f32:
        // the second is not composited, nor is anything behind it.
        let layers = [
            ([0.0, 0.0, 2.0], [0.5; 3], ID, 0.99995, [1.0, 0.0, 0.0]),
            ([0.0, 0.0, 2.5], [0.5; 3], ID, 0.99995, [0.0, 1.0, 0.0]),
            ([0.0, 0.0, 3.0], [0.5; 3], ID, 0.99995, [0.0, 0.0, 1.0]),
        ];
        let out = render(&model(&layers), &cam(), [0.0; 3]);
        let (rgb, a, d) = pix(&out, 32, 24);
        let amax = f64::from(ALPHA_MAX);
        assert!((f64::from(a) - amax).abs() < 1e-7, "{a}");
        assert!((f64::from(rgb[0]) - amax).abs() < 1e-6 && rgb[1] < 1e-6 && rgb[2] < 1e-6, "{rgb:?}");
        assert!((d - 2.0).abs() < 1e-6);
        // With an unclamped second layer (alpha 0.9), T stays above the threshold
        // (0.01 * 0.1 > 1e-4) and the second layer is composited.
        let two = [layers[0], ([0.0, 0.0, 2.5], [0.5; 3], ID, 0.9, [0.0, 1.0, 0.0])];
        let out = render(&model(&two), &cam(), [0.0; 3]);
        let (rgb, _, _) = pix(&out, 32, 24);
        assert!(rgb[1] > 0.008 && rgb[1] < 0.0099, "{rgb:?}");
    }

    #[test]
    fn tile_lists_sorted_by_depth_then_index_and_match_boxes() {
        let mut rng = rand_pcg::Pcg64::seed_from_u64(7);
        let mut items = Vec::new();
        for _ in 0..300 {
            let m = [rng.random_range(-1.5..1.5), rng.random_range(-1.0..1.0), rng.random_range(1.0..6.0)];
            let s = [rng.random_range(0.01..0.2), rng.random_range(0.01..0.2), rng.random_range(0.01..0.2)];
            items.push((m, s, [rng.random(), rng.random(), rng.random(), rng.random()], 0.5, [0.5; 3]));
        }
        // Equal depths (the same mean): ties go by index.
        items.push(([0.0, 0.0, 2.0], [0.1; 3], ID, 0.5, [0.5; 3]));
        items.push(([0.0, 0.0, 2.0], [0.2; 3], ID, 0.5, [0.5; 3]));
        let g = model(&items);
        let c =
            Camera { c2w: look_at(DVec3::new(0.2, 0.1, -0.5), DVec3::new(0.0, 0.0, 3.0), DVec3::Y), ..cam() };
        let lists = tile_lists(&g, &c);
        let (tx, ty) = tile_grid(&c);
        assert_eq!(lists.len(), (tx * ty) as usize);
        let proj: Vec<_> = (0..g.len()).map(|i| project_gaussian(&g, i, &c)).collect();
        for (t, l) in lists.iter().enumerate() {
            let (x, y) = (t as u32 % tx, t as u32 / tx);
            for w in l.windows(2) {
                let (a, b) = (proj[w[0] as usize].unwrap(), proj[w[1] as usize].unwrap());
                assert!(a.depth < b.depth || (a.depth == b.depth && w[0] < w[1]));
            }
            for (i, p) in proj.iter().enumerate() {
                let inside = p.is_some_and(|p| {
                    (p.tile_min[0]..p.tile_max[0]).contains(&x) && (p.tile_min[1]..p.tile_max[1]).contains(&y)
                });
                assert_eq!(inside, l.contains(&(i as u32)), "tile {t}, Gaussian {i}");
            }
        }
        let n = g.len() as u32;
        let l = lists.iter().find(|l| l.contains(&(n - 2))).unwrap();
        let pos = |i| l.iter().position(|&v| v == i).unwrap();
        assert!(pos(n - 2) < pos(n - 1));
        assert!(lists.iter().map(Vec::len).sum::<usize>() > 300, "a useful number of pairs");
    }

    #[test]
    fn sh_constants_match_closed_forms() {
        use std::f64::consts::PI;
        let tol = 1e-15;
        assert!((SH_C0 - 0.5 / PI.sqrt()).abs() < tol);
        assert!((SH_C1 - (3.0 / (4.0 * PI)).sqrt()).abs() < tol);
        let c2 = [
            0.5 * (15.0 / PI).sqrt(),
            -0.5 * (15.0 / PI).sqrt(),
            0.25 * (5.0 / PI).sqrt(),
            -0.5 * (15.0 / PI).sqrt(),
            0.25 * (15.0 / PI).sqrt(),
        ];
        let c3 = [
            -0.25 * (35.0 / (2.0 * PI)).sqrt(),
            0.5 * (105.0 / PI).sqrt(),
            -0.25 * (21.0 / (2.0 * PI)).sqrt(),
            0.25 * (7.0 / PI).sqrt(),
            -0.25 * (21.0 / (2.0 * PI)).sqrt(),
            0.25 * (105.0 / PI).sqrt(),
            -0.25 * (35.0 / (2.0 * PI)).sqrt(),
        ];
        for (a, b) in SH_C2.iter().zip(c2).chain(SH_C3.iter().zip(c3)) {
            assert!((a - b).abs() < 1e-14, "{a} vs {b}");
        }
    }

    #[test]
    fn sh_basis_is_orthonormal_on_the_sphere() {
        // Midpoint rule in (cos theta, phi): exact enough for degree <= 6 products.
        let (nt, np) = (200, 64);
        let mut gram = [[0.0f64; 16]; 16];
        for i in 0..nt {
            let ct = -1.0 + (i as f64 + 0.5) * 2.0 / nt as f64;
            let st = (1.0 - ct * ct).sqrt();
            for j in 0..np {
                let phi = (j as f64 + 0.5) * 2.0 * std::f64::consts::PI / np as f64;
                let b = sh_basis([st * phi.cos(), st * phi.sin(), ct]);
                let w = (2.0 / nt as f64) * (2.0 * std::f64::consts::PI / np as f64);
                for (r, row) in gram.iter_mut().enumerate() {
                    for (c, v) in row.iter_mut().enumerate() {
                        *v += w * b[r] * b[c];
                    }
                }
            }
        }
        for (r, row) in gram.iter().enumerate() {
            for (c, v) in row.iter().enumerate() {
                let want = if r == c { 1.0 } else { 0.0 };
                assert!((v - want).abs() < 1e-3, "<Y{r}, Y{c}> = {v}");
            }
        }
    }

    #[test]
    fn degree_one_sh_matches_direct_formula() {
        // Real SH of degree 1: Y_1^{-1} = k y, Y_1^0 = k z, Y_1^1 = k x, k = sqrt(3 / 4 pi);
        // INRIA's coefficient 1..3 multiply -Y_1^{-1}, Y_1^0, -Y_1^1.
        let k = (3.0 / (4.0 * std::f64::consts::PI)).sqrt();
        let c0 = 0.5 / std::f64::consts::PI.sqrt();
        let dc = [0.3f32, -0.7, 1.1];
        let rest = [0.2f32, -0.1, 0.05, 0.4, 0.3, -0.6, -0.25, 0.15, 0.35];
        let mut rng = rand_pcg::Pcg64::seed_from_u64(3);
        for _ in 0..50 {
            let d = DVec3::new(
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
            )
            .normalize();
            let got = eval_sh(1, dc, &rest, d.to_array());
            for c in 0..3 {
                let r = |j: usize| f64::from(rest[j * 3 + c]);
                let v = c0 * f64::from(dc[c]) - k * d.y * r(0) + k * d.z * r(1) - k * d.x * r(2) + 0.5;
                assert!((got[c] - v.max(0.0)).abs() < 1e-12, "{got:?} vs {v}");
            }
        }
        // Along +x only the third coefficient and DC matter.
        let got = eval_sh(1, [0.0; 3], &[9.0, 9.0, 9.0, 9.0, 9.0, 9.0, 0.1, 0.2, 0.3], [1.0, 0.0, 0.0]);
        for (c, v) in got.iter().enumerate() {
            assert!((v - (0.5 - k * 0.1 * (c + 1) as f64)).abs() < 1e-6);
        }
        // Clamped at zero.
        assert_eq!(eval_sh(0, [-10.0; 3], &[], [0.0, 0.0, 1.0]), [0.0; 3]);
        // A model's colour uses the direction from the camera centre.
        let g = model(&[([0.0, 0.0, 2.0], [0.1; 3], ID, 0.5, [0.25, 0.5, 1.0])]);
        let col = gaussian_colour(&g, 0, &cam());
        assert!((col[0] - 0.25).abs() < 1e-6 && (col[1] - 0.5).abs() < 1e-6 && (col[2] - 1.0).abs() < 1e-6);
    }

    #[test]
    fn anisotropic_analytic_cases() {
        // Scale along x only, camera looking along z: cov2d_xx = (fx s / z)^2 + 0.3.
        let s = 0.1f32;
        let tiny = 1e-4f32;
        let g = model(&[([0.0, 0.0, 2.0], [s, tiny, tiny], ID, 0.5, [0.5; 3])]);
        let cov = project_gaussian(&g, 0, &cam()).unwrap().cov2d();
        let sx = F * scale(&g, 0, 0) / 2.0;
        let st = F * scale(&g, 0, 1) / 2.0;
        assert!((cov[0] - (sx * sx + eps())).abs() < 1e-9, "{cov:?}");
        assert!((cov[2] - (st * st + eps())).abs() < 1e-9, "{cov:?}");
        assert!(cov[1].abs() < 1e-9);
        // Rotated 90 degrees about z (not normalised): the long axis becomes y.
        let h = std::f32::consts::FRAC_1_SQRT_2 * 3.0;
        let g = model(&[([0.0, 0.0, 2.0], [s, tiny, tiny], [h, 0.0, 0.0, h], 0.5, [0.5; 3])]);
        let cov = project_gaussian(&g, 0, &cam()).unwrap().cov2d();
        assert!(
            (cov[2] - (sx * sx + eps())).abs() < 1e-6 && (cov[0] - (st * st + eps())).abs() < 1e-6,
            "{cov:?}"
        );
        // Rotated 45 degrees about z: [[1, 1], [1, 1]] * sx^2 / 2 + 0.3 I.
        let (c45, s45) = ((std::f32::consts::PI / 8.0).cos(), (std::f32::consts::PI / 8.0).sin());
        let g = model(&[([0.0, 0.0, 2.0], [s, tiny, tiny], [c45, 0.0, 0.0, s45], 0.5, [0.5; 3])]);
        let cov = project_gaussian(&g, 0, &cam()).unwrap().cov2d();
        let half = (sx * sx + st * st) / 2.0;
        let off = (sx * sx - st * st) / 2.0;
        assert!(
            (cov[0] - half - eps()).abs() < 1e-4
                && (cov[1] - off).abs() < 1e-4
                && (cov[2] - half - eps()).abs() < 1e-4,
            "{cov:?}"
        );
    }

    #[test]
    fn jacobian_fov_clamp_beyond_the_image() {
        // x/z = 0.5 lies beyond lim_x_pos = (W - cx)/fx + 0.3 tan_fovx = 0.16 + 0.048.
        let s = 1.0f32;
        let g = model(&[([1.0, 0.0, 2.0], [s; 3], ID, 0.5, [0.5; 3])]);
        let p = project_gaussian(&g, 0, &cam()).expect("large enough to reach the image");
        assert_eq!(p.mean2d, [F * 0.5 + 32.0, 24.0]);
        let lim = (f64::from(W) - 32.0) / F + f64::from(FOV_CLAMP_MARGIN) * 0.5 * f64::from(W) / F;
        let z = 2.0;
        let s2 = scale(&g, 0, 0).powi(2);
        let want_xx = s2 * (F / z).powi(2) * (1.0 + lim * lim) + eps();
        let cov = p.cov2d();
        assert!((cov[0] - want_xx).abs() < 1e-9, "{} vs {want_xx}", cov[0]);
        assert!((cov[2] - (s2 * (F / z).powi(2) + eps())).abs() < 1e-9);
        // Unclamped it would be (1 + 0.25): the clamp is in effect.
        assert!(cov[0] < s2 * (F / z).powi(2) * 1.2);
    }

    #[test]
    fn rotated_anisotropic_cov2d_matches_finite_difference_jacobian() {
        let c = Camera {
            c2w: look_at(DVec3::new(1.0, 2.0, 3.0), DVec3::ZERO, DVec3::Z),
            fx: 300.0,
            fy: 280.0,
            cx: 30.0,
            cy: 26.0,
            width: W,
            height: H,
        };
        let mean = [0.05f32, -0.03, 0.02];
        let q = [0.9f32 * 2.0, 0.3 * 2.0, -0.4 * 2.0, 0.2 * 2.0];
        let scales = [0.05f32, 0.02, 0.01];
        let g = model(&[(mean, scales, q, 0.5, [0.5; 3])]);
        let p = project_gaussian(&g, 0, &c).expect("visible");

        // Independent covariance: glam's quaternion (x, y, z, w order), diag(s^2).
        let rot = DMat3::from_quat(
            DQuat::from_xyzw(q[1].into(), q[2].into(), q[3].into(), q[0].into()).normalize(),
        );
        let s2 = DVec3::from(g.log_scales[0].map(|v| f64::from(v).exp().powi(2)));
        let sigma = rot * DMat3::from_diagonal(s2) * rot.transpose();
        // Numeric Jacobian of world point -> pixel.
        let w2c = c.w2c();
        let proj = |x: DVec3| {
            let pc = w2c.transform_point3(x);
            [c.fx * pc.x / pc.z + c.cx, c.fy * pc.y / pc.z + c.cy]
        };
        let m = DVec3::from(mean.map(f64::from));
        let hstep = 1e-5;
        let mut jac = [[0.0; 3]; 2];
        for a in 0..3 {
            let mut e = DVec3::ZERO;
            e[a] = hstep;
            let (pp, pm) = (proj(m + e), proj(m - e));
            for r in 0..2 {
                jac[r][a] = (pp[r] - pm[r]) / (2.0 * hstep);
            }
        }
        let j0 = DVec3::from(jac[0]);
        let j1 = DVec3::from(jac[1]);
        let want = [j0.dot(sigma * j0) + eps(), j0.dot(sigma * j1), j1.dot(sigma * j1) + eps()];
        let got = p.cov2d();
        for k in 0..3 {
            assert!((got[k] - want[k]).abs() < 1e-6 * want[0].abs().max(1.0), "{got:?} vs {want:?}");
        }
        let pm = proj(m);
        assert!((p.mean2d[0] - pm[0]).abs() < 1e-9 && (p.mean2d[1] - pm[1]).abs() < 1e-9);
        assert!((p.depth - w2c.transform_point3(m).z).abs() < 1e-12);
        assert!(got[0] > 1.0 && got[1].abs() > 1e-2, "a genuinely anisotropic, rotated case: {got:?}");
    }

    #[test]
    fn random_scene_renders_finite_bounded_values() {
        let mut rng = rand_pcg::Pcg64::seed_from_u64(11);
        let mut g = Gaussians { sh_degree: 3, ..Default::default() };
        for _ in 0..2000 {
            g.means.push([
                rng.random_range(-2.0..2.0),
                rng.random_range(-2.0..2.0),
                rng.random_range(-1.0..8.0),
            ]);
            g.log_scales.push([
                rng.random_range(-5.0..-1.0),
                rng.random_range(-5.0..-1.0),
                rng.random_range(-5.0..-1.0),
            ]);
            g.quats.push([
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
            ]);
            g.opacity_logits.push(rng.random_range(-4.0..6.0));
            g.sh_dc.push([
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
            ]);
            for _ in 0..45 {
                g.sh_rest.push(rng.random_range(-0.3..0.3));
            }
        }
        g.validate().unwrap();
        let c = Camera { width: 70, height: 50, cx: 35.0, cy: 25.0, ..cam() };
        let out = render(&g, &c, [0.1, 0.1, 0.1]);
        assert!(out.rgb.iter().all(|v| v.is_finite() && *v >= 0.0));
        assert!(out.alpha.iter().all(|a| (0.0..=1.0).contains(a)));
        assert!(out.depth.iter().all(|d| d.is_finite() && *d >= 0.0));
        assert!(out.alpha.iter().filter(|&&a| a > 0.5).count() > 100);
    }
}
