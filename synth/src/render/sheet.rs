//! A contact sheet for a person to look at: one row per sample, `RGB | depth | rays | points`.
//! Depth is colour-mapped (turbo) between the sample's own valid minimum and maximum, black
//! where nothing was rendered; rays are shown as `0.5 + 0.5 d`; points are normalised to a box
//! given by the caller (the box of the points shown). The N x N maps are
//! scaled up with nearest-neighbour so each patch is a flat block.

use crate::dataset::Bounds;
use crate::shard::Sample;

/// Widest tile; larger samples are scaled down to it.
const MAX_TILE_WIDTH: u32 = 256;
/// Gap between tiles and rows, pixels (mid grey).
const GAP: u32 = 2;
const GAP_COLOUR: image::Rgb<u8> = image::Rgb([128, 128, 128]);

/// The turbo colour map (Mikhailov 2019, Google's polynomial approximation), `x` in [0, 1].
pub fn turbo(x: f32) -> [u8; 3] {
    let x = x.clamp(0.0, 1.0) as f64;
    let v4 = [1.0, x, x * x, x * x * x];
    let v2 = [v4[2] * v4[2], v4[2] * v4[3]];
    let poly = |c4: [f64; 4], c2: [f64; 2]| {
        let s = c4.iter().zip(&v4).map(|(a, b)| a * b).sum::<f64>() + c2[0] * v2[0] + c2[1] * v2[1];
        (s.clamp(0.0, 1.0) * 255.0).round() as u8
    };
    [
        poly([0.13572138, 4.61539260, -42.66032258, 132.13108234], [-152.94239396, 59.28637943]),
        poly([0.09140261, 2.19418839, 4.84296658, -14.18503333], [4.27729857, 2.82956604]),
        poly([0.10667330, 12.64194608, -60.58204836, 110.36276771], [-89.90310912, 27.34824973]),
    ]
}

fn depth_image(s: &Sample) -> image::RgbImage {
    let (w, h) = (s.meta.pinhole.width, s.meta.pinhole.height);
    let valid = s.depth.iter().copied().filter(|d| *d > 0.0);
    let (lo, hi) = valid.fold((f32::INFINITY, 0.0f32), |(lo, hi), d| (lo.min(d), hi.max(d)));
    let span = (hi - lo).max(1e-6);
    image::RgbImage::from_fn(w, h, |u, v| {
        let d = s.depth[(v * w + u) as usize];
        image::Rgb(if d > 0.0 { turbo((d - lo) / span) } else { [0, 0, 0] })
    })
}

/// An `N x N` map scaled to `w x h`, each value mapped to a colour.
fn map_image(values: &[[f32; 3]], n: u32, w: u32, h: u32, colour: impl Fn([f32; 3]) -> [f32; 3]) -> image::RgbImage {
    image::RgbImage::from_fn(w, h, |u, v| {
        let (r, c) = (v * n / h, u * n / w);
        let x = colour(values[(r * n + c) as usize]);
        image::Rgb(x.map(|c| (c.clamp(0.0, 1.0) * 255.0).round() as u8))
    })
}

/// The sheet of `samples`; `points_box` normalises the point maps.
pub fn contact_sheet(samples: &[Sample], points_box: &Bounds) -> image::RgbImage {
    let Some(first) = samples.first() else { return image::RgbImage::new(1, 1) };
    let scale = (MAX_TILE_WIDTH as f32 / first.meta.pinhole.width as f32).min(1.0);
    let (tw, th) = (((first.meta.pinhole.width as f32 * scale) as u32).max(1), ((first.meta.pinhole.height as f32 * scale) as u32).max(1));
    let rows = samples.len() as u32;
    let mut sheet = image::RgbImage::from_pixel(4 * tw + 5 * GAP, rows * th + (rows + 1) * GAP, GAP_COLOUR);
    let (lo, size) = (points_box.min.as_vec3(), points_box.size().as_vec3().max(glam::Vec3::splat(1e-6)));
    for (row, s) in samples.iter().enumerate() {
        let n = s.meta.grid;
        let fit = |img: image::RgbImage| image::imageops::resize(&img, tw, th, image::imageops::FilterType::Triangle);
        let tiles = [
            fit(s.rgb.clone()),
            fit(depth_image(s)),
            map_image(&s.rays, n, tw, th, |d| d.map(|x| 0.5 + 0.5 * x)),
            map_image(&s.points, n, tw, th, |p| ((glam::Vec3::from(p) - lo) / size).to_array()),
        ];
        let y = GAP + row as u32 * (th + GAP);
        for (k, tile) in tiles.iter().enumerate() {
            image::imageops::replace(&mut sheet, tile, (GAP + k as u32 * (tw + GAP)) as i64, y as i64);
        }
    }
    sheet
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn turbo_runs_blue_to_red() {
        // Near the ends turbo is dark; blue dominates at 0.15, red at 0.9.
        let (a, b) = (turbo(0.15), turbo(0.9));
        assert!(a[2] > a[0], "{a:?}");
        assert!(b[0] > b[2], "{b:?}");
    }
}
