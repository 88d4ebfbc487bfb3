//! The query photograph in the forms the matchers take, each made once per query.
//!
//! Every pass of a refinement matches a new render against the same query, so whatever depends
//! on the query alone (its grey image, its opponent-colour planes, their SIFT features) is made
//! here once and reused; the SIFT features only when a coarse pass first asks for them (most
//! queries that LK refines never do).

use std::cell::OnceCell;

use crate::image::Gray;
use crate::matcher::{sift_features, SiftFeatures};

/// Luma, then the two opponent-colour planes.
pub const PLANES: usize = 3;

/// One query image and what the matchers need of it.
pub struct Query {
    /// Luma in [0, 1] (plane 0).
    pub gray: Gray,
    /// The opponent-colour planes ([`Gray::opponent_rgb8`]; planes 1 and 2), where wanted.
    pub colour: Option<[Gray; 2]>,
    /// SIFT contrast threshold the cached features were made with.
    sift_contrast: f64,
    sift: [OnceCell<SiftFeatures>; PLANES],
}

impl Query {
    /// `rgb` with its opponent-colour planes when `colour`; SIFT features at `sift_contrast`.
    pub fn new(rgb: &::image::RgbImage, colour: bool, sift_contrast: f64) -> Self {
        let colour = colour.then(|| Gray::opponent_rgb8(rgb));
        Query { gray: Gray::from_rgb8(rgb), colour, sift_contrast, sift: Default::default() }
    }

    /// Plane `i` (0 luma, 1 and 2 the opponent-colour planes); `None` for a colour plane of a
    /// query made without them.
    pub fn plane(&self, i: usize) -> Option<&Gray> {
        match i {
            0 => Some(&self.gray),
            _ => self.colour.as_ref().and_then(|c| c.get(i - 1)),
        }
    }

    /// SIFT features of plane `i`, made on the first call.
    pub fn sift(&self, i: usize) -> Option<&SiftFeatures> {
        let plane = self.plane(i)?;
        Some(self.sift[i].get_or_init(|| sift_features(plane, self.sift_contrast)))
    }

    /// The contrast threshold of [`Query::sift`]'s features.
    pub fn sift_contrast(&self) -> f64 {
        self.sift_contrast
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::matcher::{match_sift, match_sift_to, MatcherConfig, MatcherKind};

    /// A colourful texture: blobs of three hues on a grey ramp.
    fn texture(w: u32, h: u32, phase: f32) -> ::image::RgbImage {
        ::image::RgbImage::from_fn(w, h, |u, v| {
            let (x, y) = (u as f32 + phase, v as f32);
            let a = ((x * 0.31).sin() * (y * 0.23).cos() * 0.5 + 0.5) * 255.0;
            let b = ((x * 0.17 + y * 0.11).sin() * 0.5 + 0.5) * 255.0;
            let c = ((x * 0.07).cos() * (y * 0.29).sin() * 0.5 + 0.5) * 255.0;
            ::image::Rgb([a as u8, b as u8, c as u8])
        })
    }

    #[test]
    fn planes_are_the_images_own_conversions() {
        let img = texture(64, 48, 0.0);
        let q = Query::new(&img, true, 0.01);
        assert_eq!(q.plane(0), Some(&Gray::from_rgb8(&img)));
        let [rg, yb] = Gray::opponent_rgb8(&img);
        assert_eq!((q.plane(1), q.plane(2)), (Some(&rg), Some(&yb)));
        assert!(q.plane(3).is_none());
        let luma_only = Query::new(&img, false, 0.01);
        assert!(luma_only.plane(1).is_none() && luma_only.sift(1).is_none());
    }

    #[test]
    fn cached_sift_features_match_as_fresh_ones_do() {
        let cfg = MatcherConfig { kind: MatcherKind::Sift, ..MatcherConfig::default() };
        let query_img = texture(96, 72, 0.0);
        let render = Gray::from_rgb8(&texture(96, 72, 3.0));
        let q = Query::new(&query_img, true, cfg.sift_contrast);
        for i in 0..PLANES {
            let fresh = sift_features(q.plane(i).unwrap(), cfg.sift_contrast);
            let cached = q.sift(i).unwrap();
            assert_eq!(cached.keypoints, fresh.keypoints, "plane {i}");
            assert_eq!(cached.descriptors, fresh.descriptors, "plane {i}");
        }
        let direct = match_sift(&render, &q.gray, None, &cfg);
        assert!(direct.len() >= 10, "the texture must give matches to compare ({})", direct.len());
        // Twice from the cache (the second call must not see a changed cache).
        for _ in 0..2 {
            assert_eq!(match_sift_to(&render, q.sift(0).unwrap(), None, &cfg), direct);
        }
    }
}
