//! Image retrieval as a localisation baseline: a query takes the pose of the most similar
//! trained-on image. Sattler et al. ("Understanding the Limitations of CNN-based Absolute
//! Camera Pose Regression", CVPR 2019) showed that absolute pose regressors behave more like
//! retrieval than like structure-based methods, so retrieval is the floor an APR (and GRLoc,
//! which claims to do better) is read against. The descriptor is a tiny image (Torralba et
//! al., "80 Million Tiny Images", 2008): the grey image shrunk to a thumbnail, zero-mean and
//! unit-norm, so that similarity is normalised cross-correlation, blind to the exposure that
//! changes from one sequence to the next.
use image::RgbImage;

/// Thumbnail width in pixels (Torralba et al.'s 32); the height keeps the image's aspect.
pub const THUMB_WIDTH: u32 = 32;

/// A tiny-image descriptor: `[h][w]` grey values, zero mean, unit L2 norm (all zero for a
/// uniform image, which then matches nothing better than anything else).
#[derive(Clone, Debug, PartialEq)]
pub struct TinyImage {
    pub width: u32,
    pub height: u32,
    pub values: Vec<f32>,
}

/// Thumbnail height of a `width x height` image: the aspect kept, at least one row.
pub fn thumb_height(width: u32, height: u32) -> u32 {
    ((THUMB_WIDTH as f64 * height as f64 / width as f64).round() as u32).max(1)
}

/// The descriptor of `img` (`[h][w]` RGB): Rec. 601 luma, area-averaged down to
/// `THUMB_WIDTH x thumb_height`, then zero mean and unit norm.
pub fn tiny_image(img: &RgbImage) -> TinyImage {
    let (w, h) = (THUMB_WIDTH, thumb_height(img.width(), img.height()));
    let grey = image::DynamicImage::ImageRgb8(img.clone()).to_luma32f();
    let small = image::imageops::resize(&grey, w, h, image::imageops::FilterType::Triangle);
    // Sums in f64: f32 rounding over a thousand values would leave a visible mean.
    let grey: Vec<f64> = small.pixels().map(|p| p.0[0] as f64).collect();
    let mean = grey.iter().sum::<f64>() / grey.len() as f64;
    let norm = grey.iter().map(|v| (v - mean) * (v - mean)).sum::<f64>().sqrt();
    let scale = if norm > f32::EPSILON as f64 { 1.0 / norm } else { 0.0 };
    TinyImage { width: w, height: h, values: grey.iter().map(|v| ((v - mean) * scale) as f32).collect() }
}

/// Normalised cross-correlation of two descriptors of one size, in [-1, 1].
pub fn similarity(a: &TinyImage, b: &TinyImage) -> f32 {
    a.values.iter().zip(&b.values).map(|(x, y)| x * y).sum()
}

/// The database entry most similar to `query` and its similarity; `None` for an empty
/// database. Ties go to the first.
pub fn best_match(query: &TinyImage, database: &[TinyImage]) -> Option<(usize, f32)> {
    database.iter().map(|d| similarity(query, d)).enumerate().fold(None, |best, (i, s)| match best {
        Some((_, b)) if b >= s => best,
        _ => Some((i, s)),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pattern(seed: u32, gain: f32, offset: f32) -> RgbImage {
        RgbImage::from_fn(64, 48, |x, y| {
            let v = (((x * 7 + y * 13 + seed * 29) % 17) as f32 * 10.0 + ((x / 8 + seed) % 3) as f32 * 30.0) * gain + offset;
            let c = v.clamp(0.0, 255.0) as u8;
            image::Rgb([c, c, c])
        })
    }

    #[test]
    fn the_descriptor_is_blind_to_gain_and_offset_and_keeps_the_aspect() {
        let a = tiny_image(&pattern(1, 1.0, 10.0));
        let b = tiny_image(&pattern(1, 0.6, 40.0));
        assert_eq!((a.width, a.height), (32, 24));
        let norm: f32 = a.values.iter().map(|v| v * v).sum();
        assert!((norm - 1.0).abs() < 1e-5 && a.values.iter().sum::<f32>().abs() < 1e-4, "norm {norm}, sum {}", a.values.iter().sum::<f32>());
        assert!(similarity(&a, &b) > 0.999, "{}", similarity(&a, &b));
        assert_eq!(thumb_height(854, 480), 18);
        let flat = tiny_image(&RgbImage::from_pixel(8, 6, image::Rgb([90, 90, 90])));
        assert!(flat.values.iter().all(|v| *v == 0.0));
    }

    #[test]
    fn the_best_match_is_the_same_scene_under_another_exposure() {
        let db: Vec<TinyImage> = (0..5).map(|s| tiny_image(&pattern(s, 1.0, 0.0))).collect();
        let query = tiny_image(&pattern(3, 0.7, 30.0));
        let (i, s) = best_match(&query, &db).unwrap();
        assert_eq!(i, 3);
        assert!(s > 0.99);
        assert!(best_match(&query, &[]).is_none());
    }
}
