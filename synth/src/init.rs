//! Initial Gaussians for fitting a scene: the dataset's points (back-projected depth of the
//! training frames for 7-Scenes and the procedural scene; the NVM points for Cambridge), as
//! INRIA 3DGS and gsplat initialise from SfM points: isotropic scales from the mean squared
//! distance to the 3 nearest neighbours (INRIA `simple_knn`), identity rotations, opacity 0.1
//! (gsplat `init_opa`), SH DC from the point colour, higher bands zero.

use std::collections::HashMap;

use anyhow::{bail, Context, Result};
use glam::DVec3;
use rand::seq::SliceRandom;
use rand::SeedableRng;
use splat::camera::Camera;
use splat::gaussians::{logit, rgb_to_sh_dc, sh_rest_coeffs, Gaussians};

use crate::dataset::{Dataset, DepthMap, Split};

/// Initial opacity of every Gaussian (gsplat simple_trainer `init_opa`).
pub const INIT_OPACITY: f32 = 0.1;
/// Neighbours averaged for the initial scale (INRIA simple_knn).
pub const KNN_NEIGHBOURS: usize = 3;
/// Floor of the squared neighbour distance, so coincident points get a finite scale
/// (INRIA simple_knn's 1e-7 clamp).
pub const MIN_NEIGHBOUR_DIST2: f64 = 1e-7;

/// Grid shells searched around a point before settling for the neighbours found.
const MAX_SEARCH_SHELLS: i32 = 64;

/// How to initialise.
#[derive(Clone, Copy, Debug)]
pub struct InitConfig {
    /// Most points kept (a random subset when the dataset has more).
    pub max_points: usize,
    /// Back-project every n-th pixel in each direction.
    pub pixel_stride: u32,
    pub sh_degree: u32,
    pub seed: u64,
}

impl Default for InitConfig {
    fn default() -> Self {
        // 100k points: gsplat's random-init default count (`init_num_pts`), enough for a room.
        InitConfig { max_points: 100_000, pixel_stride: 4, sh_degree: 3, seed: 0 }
    }
}

/// A coloured 3D point.
#[derive(Clone, Copy, Debug)]
pub struct ColouredPoint {
    pub position: DVec3,
    /// Linear RGB in [0, 1].
    pub colour: [f32; 3],
}

/// The dataset's points: NVM points where the dataset has them, else back-projected depth of
/// the training frames.
pub fn dataset_points(ds: &Dataset, cfg: &InitConfig) -> Result<Vec<ColouredPoint>> {
    if !ds.points.is_empty() {
        return Ok(ds.points.iter().map(|p| ColouredPoint { position: p.position, colour: p.color.map(|c| c as f32 / 255.0) }).collect());
    }
    if !ds.has_depth() {
        bail!("{}: the scene has neither depth maps nor SfM points to initialise from", ds.root.display());
    }
    let mut points = Vec::new();
    for frame in ds.frames(Split::Train) {
        let Some(depth) = frame.load_depth()? else { continue };
        back_project(&depth, &frame.load_rgb()?, &frame.camera, cfg.pixel_stride, &mut points);
    }
    if points.is_empty() {
        bail!("{}: no valid depth in the training frames", ds.root.display());
    }
    Ok(points)
}

/// Appends every `stride`-th pixel (in each axis) of `depth` that measured something, lifted
/// into the world, with the colour of the `rgb` pixel it lands on through `rgb_cam` (the same
/// camera when depth and colour are registered); points outside the colour image are dropped.
fn back_project(depth: &DepthMap, rgb: &image::RgbImage, rgb_cam: &Camera, stride: u32, points: &mut Vec<ColouredPoint>) {
    let dc = depth.camera;
    let w2c_rgb = rgb_cam.w2c();
    for v in (0..depth.height).step_by(stride as usize) {
        for u in (0..depth.width).step_by(stride as usize) {
            let z = depth.metres[(v * depth.width + u) as usize] as f64;
            if z <= 0.0 {
                continue;
            }
            let ray = DVec3::new((u as f64 + 0.5 - dc.cx) / dc.fx, (v as f64 + 0.5 - dc.cy) / dc.fy, 1.0);
            let world = dc.c2w.transform_point3(ray * z);
            let p_rgb = w2c_rgb.transform_point3(world);
            if p_rgb.z <= 0.0 {
                continue;
            }
            let (pu, pv) = (rgb_cam.fx * p_rgb.x / p_rgb.z + rgb_cam.cx, rgb_cam.fy * p_rgb.y / p_rgb.z + rgb_cam.cy);
            if pu < 0.0 || pv < 0.0 || pu >= rgb.width() as f64 || pv >= rgb.height() as f64 {
                continue;
            }
            let px = rgb.get_pixel(pu as u32, pv as u32).0;
            points.push(ColouredPoint { position: world, colour: px.map(|c| c as f32 / 255.0) });
        }
    }
}

/// Mean squared distance of each point to its `KNN_NEIGHBOURS` nearest others, on a uniform
/// grid whose cell is about the mean spacing.
pub fn mean_knn_dist2(points: &[DVec3]) -> Vec<f64> {
    if points.len() < 2 {
        return vec![MIN_NEIGHBOUR_DIST2.max(LONE_POINT_DIST2); points.len()];
    }
    let grid = PointGrid::new(points);
    use rayon::prelude::*;
    (0..points.len())
        .into_par_iter()
        .map(|i| {
            let best = grid.nearest(points, i);
            let found: Vec<f64> = best.iter().copied().filter(|d| d.is_finite()).collect();
            let mean = if found.is_empty() { grid.cell * grid.cell } else { found.iter().sum::<f64>() / found.len() as f64 };
            mean.max(MIN_NEIGHBOUR_DIST2)
        })
        .collect()
}

/// Squared neighbour distance given to a point with no others: (1 cm)^2.
const LONE_POINT_DIST2: f64 = 1e-4;
/// Smallest bounding-box side the grid divides (a flat or single-line set stays finite).
const MIN_EXTENT: f64 = 1e-6;
/// Grid cell in units of the estimated mean spacing: a few points per cell.
const CELL_PER_SPACING: f64 = 2.0;

/// The points binned on a uniform grid (indices per cell).
struct PointGrid {
    lo: DVec3,
    cell: f64,
    cells: HashMap<glam::IVec3, Vec<u32>>,
}

impl PointGrid {
    fn new(points: &[DVec3]) -> Self {
        let n = points.len();
        let (lo, hi) = points.iter().fold((points[0], points[0]), |(lo, hi), p| (lo.min(*p), hi.max(*p)));
        let extent = (hi - lo).max(DVec3::splat(MIN_EXTENT));
        // Scanned scenes are surfaces: a cell of about the mean spacing on the bounding box's
        // (half) surface area holds a few points; the spacing along the longest side bounds it
        // from below for line-like sets.
        let area = extent.x * extent.y + extent.y * extent.z + extent.x * extent.z;
        let cell = (area / n as f64).sqrt().max(extent.max_element() / n as f64) * CELL_PER_SPACING;
        let mut grid = PointGrid { lo, cell, cells: HashMap::new() };
        for (i, p) in points.iter().enumerate() {
            grid.cells.entry(grid.key(*p)).or_default().push(i as u32);
        }
        grid
    }

    fn key(&self, p: DVec3) -> glam::IVec3 {
        ((p - self.lo) / self.cell).floor().as_ivec3()
    }

    /// The squared distances of point `i`'s `KNN_NEIGHBOURS` nearest others, ascending
    /// (infinite where fewer lie within `MAX_SEARCH_SHELLS` cells). The search widens shell by
    /// shell until the k-th neighbour is provably inside it.
    fn nearest(&self, points: &[DVec3], i: usize) -> [f64; KNN_NEIGHBOURS] {
        let (p, c) = (points[i], self.key(points[i]));
        let mut best = [f64::INFINITY; KNN_NEIGHBOURS];
        for radius in 1i32..=MAX_SEARCH_SHELLS {
            for offset in shell(radius) {
                let Some(cellpts) = self.cells.get(&(c + offset)) else { continue };
                for &j in cellpts {
                    if j as usize == i {
                        continue;
                    }
                    let d2 = (points[j as usize] - p).length_squared();
                    if d2 < best[KNN_NEIGHBOURS - 1] {
                        best[KNN_NEIGHBOURS - 1] = d2;
                        best.sort_by(|a, b| a.total_cmp(b));
                    }
                }
            }
            let searched = (radius as f64 - 1.0).max(0.0) * self.cell;
            if best[KNN_NEIGHBOURS - 1] <= searched * searched {
                break;
            }
        }
        best
    }
}

/// The cell offsets searched at `radius`: the whole 3x3x3 block at 1, then each cube's surface.
fn shell(radius: i32) -> impl Iterator<Item = glam::IVec3> {
    let span = move || -radius..=radius;
    span()
        .flat_map(move |dz| span().flat_map(move |dy| span().map(move |dx| glam::IVec3::new(dx, dy, dz))))
        .filter(move |o| radius == 1 || o.abs().max_element() == radius)
}

/// Gaussians at the points (a random subset of at most `cfg.max_points`).
pub fn gaussians_from_points(mut points: Vec<ColouredPoint>, cfg: &InitConfig) -> Result<Gaussians> {
    if points.is_empty() {
        bail!("no points to initialise from");
    }
    if points.len() > cfg.max_points {
        let mut rng = rand_pcg::Pcg64::seed_from_u64(cfg.seed);
        points.shuffle(&mut rng);
        points.truncate(cfg.max_points);
    }
    let positions: Vec<DVec3> = points.iter().map(|p| p.position).collect();
    let d2 = mean_knn_dist2(&positions);
    let rest = sh_rest_coeffs(cfg.sh_degree) * 3;
    let n = points.len();
    let g = Gaussians {
        sh_degree: cfg.sh_degree,
        means: positions.iter().map(|p| p.as_vec3().to_array()).collect(),
        log_scales: d2.iter().map(|d| [(0.5 * d.ln()) as f32; 3]).collect(),
        quats: vec![[1.0, 0.0, 0.0, 0.0]; n],
        opacity_logits: vec![logit(INIT_OPACITY); n],
        sh_dc: points.iter().map(|p| p.colour.map(rgb_to_sh_dc)).collect(),
        sh_rest: vec![0.0; n * rest],
    };
    g.validate().context("initial Gaussians")?;
    Ok(g)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn knn_on_a_regular_grid_is_the_spacing() {
        // Points on a 2-D grid of spacing 0.1: the 3 nearest are at 0.1 (interior points).
        let pts: Vec<DVec3> = (0..20).flat_map(|i| (0..20).map(move |j| DVec3::new(i as f64 * 0.1, j as f64 * 0.1, 1.0))).collect();
        let d2 = mean_knn_dist2(&pts);
        let interior = 5 * 20 + 5;
        assert!((d2[interior] - 0.01).abs() < 1e-9, "{}", d2[interior]);
        // Brute force agrees everywhere.
        for (i, p) in pts.iter().enumerate() {
            let mut all: Vec<f64> = pts.iter().enumerate().filter(|(j, _)| *j != i).map(|(_, q)| (*q - *p).length_squared()).collect();
            all.sort_by(|a, b| a.total_cmp(b));
            let expected = all[..3].iter().sum::<f64>() / 3.0;
            assert!((d2[i] - expected).abs() < 1e-12, "point {i}: {} vs {expected}", d2[i]);
        }
    }

    #[test]
    fn knn_on_scattered_clusters_matches_brute_force() {
        // Two dense clusters far apart and a few stragglers: the shells must widen for these.
        use rand::Rng;
        let mut rng = rand::rngs::StdRng::seed_from_u64(7);
        let mut pts: Vec<DVec3> = (0..300).map(|_| DVec3::new(rng.random(), rng.random(), rng.random()) * 0.2).collect();
        pts.extend((0..300).map(|_| DVec3::new(5.0, 1.0, -2.0) + DVec3::new(rng.random(), rng.random(), rng.random()) * 0.05));
        pts.extend([DVec3::new(2.0, 0.5, 3.0), DVec3::new(-3.0, 2.0, 0.0), DVec3::new(2.1, 0.4, 3.0)]);
        let d2 = mean_knn_dist2(&pts);
        for (i, p) in pts.iter().enumerate() {
            let mut all: Vec<f64> = pts.iter().enumerate().filter(|(j, _)| *j != i).map(|(_, q)| (*q - *p).length_squared()).collect();
            all.sort_by(|a, b| a.total_cmp(b));
            let expected = (all[..KNN_NEIGHBOURS].iter().sum::<f64>() / KNN_NEIGHBOURS as f64).max(MIN_NEIGHBOUR_DIST2);
            assert!((d2[i] - expected).abs() <= 1e-12 * expected.max(1.0), "point {i}: {} vs {expected}", d2[i]);
        }
    }

    /// Depth lifted to the world lands back on its pixel centre at its depth (projected by
    /// the camera's own `w2c`, not the lift's formula); a pixel with no depth gives no point,
    /// and a colour camera that sees only part of the points keeps only those.
    #[test]
    fn back_projected_depth_reprojects_to_its_pixels_with_their_colours() {
        let c2w = glam::DMat4::from_rotation_translation(glam::DQuat::from_euler(glam::EulerRot::YXZ, 0.4, -0.2, 0.1), DVec3::new(1.0, -2.0, 0.5));
        let camera = Camera { c2w, fx: 10.0, fy: 12.0, cx: 4.0, cy: 3.0, width: 8, height: 6 };
        let (w, h) = (8u32, 6u32);
        let z_at = |u: u32, v: u32| if (u, v) == (2, 2) { 0.0 } else { 1.5 + 0.25 * u as f32 + 0.1 * v as f32 };
        let depth = DepthMap { width: w, height: h, camera, metres: (0..h).flat_map(|v| (0..w).map(move |u| z_at(u, v))).collect() };
        let rgb = image::RgbImage::from_fn(w, h, |u, v| image::Rgb([(u * 30) as u8, (v * 40) as u8, 7]));
        let mut points = Vec::new();
        back_project(&depth, &rgb, &camera, 2, &mut points);
        let expected: Vec<(u32, u32)> = (0..h).step_by(2).flat_map(|v| (0..w).step_by(2).map(move |u| (u, v))).filter(|&p| p != (2, 2)).collect();
        assert_eq!(points.len(), expected.len());
        for (p, (u, v)) in points.iter().zip(expected) {
            let c = camera.w2c().transform_point3(p.position);
            assert!((c.z - z_at(u, v) as f64).abs() < 1e-6, "({u}, {v}): depth {}", c.z);
            let (pu, pv) = (camera.fx * c.x / c.z + camera.cx, camera.fy * c.y / c.z + camera.cy);
            assert!((pu - (u as f64 + 0.5)).abs() < 1e-6 && (pv - (v as f64 + 0.5)).abs() < 1e-6, "({u}, {v}) -> ({pu}, {pv})");
            assert_eq!(p.colour, [u as f32 * 30.0 / 255.0, v as f32 * 40.0 / 255.0, 7.0 / 255.0]);
        }
        // A colour camera of half the width over the same pose: only the left half's points.
        let narrow = Camera { width: 4, ..camera };
        let mut left = Vec::new();
        back_project(&depth, &image::imageops::crop_imm(&rgb, 0, 0, 4, h).to_image(), &narrow, 2, &mut left);
        let kept: Vec<[f32; 3]> = left.iter().map(|p| p.colour).collect();
        let left_half: Vec<[f32; 3]> = points.iter().filter(|p| p.colour[0] * 255.0 < 4.0 * 30.0).map(|p| p.colour).collect();
        assert_eq!(kept, left_half, "u = 0 and 2 at v = 0, 2, 4, less the hole at (2, 2)");
        assert_eq!(kept.len(), 5);
    }

    #[test]
    fn gaussians_carry_colour_scale_and_init_opacity() {
        let pts: Vec<ColouredPoint> = (0..10)
            .map(|i| ColouredPoint { position: DVec3::new(i as f64 * 0.2, 0.0, 0.0), colour: [0.25, 0.5, 1.0] })
            .collect();
        let g = gaussians_from_points(pts, &InitConfig { sh_degree: 1, ..Default::default() }).unwrap();
        assert_eq!(g.len(), 10);
        let c = splat::gaussians::SH_C0 as f32 * g.sh_dc[3][2] + 0.5;
        assert!((c - 1.0).abs() < 1e-6);
        assert!((splat::gaussians::sigmoid(g.opacity_logits[0]) - INIT_OPACITY).abs() < 1e-6);
        // Interior point: neighbours at 0.2, 0.2, 0.4 -> mean d^2 = (0.04 + 0.04 + 0.16) / 3.
        let expected = (0.5 * ((0.04f64 + 0.04 + 0.16) / 3.0).ln()) as f32;
        assert!((g.log_scales[5][0] - expected).abs() < 1e-5);
        assert_eq!(g.sh_rest.len(), 10 * 9);
    }
}
