//! Photometric augmentation of training images: torchvision's `ColorJitter` (brightness,
//! contrast, saturation; no hue), applied to a copy of each training item every time it enters
//! a batch, so the 200-odd real frames that are cycled many times per run do not look the
//! same twice. The pose targets do not change: only the colours move. Optionally first a
//! white-balance jitter, one gain per channel, which `ColorJitter` lacks: a camera's white
//! balance differs between recordings, and a network trained on a few of them can read the
//! colour cast as a cue to where it is (BENCHMARKS.md, trainer, "Session 27").
//!
//! Semantics as `torchvision.transforms.functional` on RGB in [0, 1] (the order is fixed
//! here, torchvision shuffles it):
//! - white balance `g`: `x_c g_c` per channel `c`;
//! - brightness `f`: `x f`;
//! - contrast `f`: `mean(gray) (1 - f) + x f` (one mean over the image);
//! - saturation `f`: `gray (1 - f) + x f` (per pixel);
//!
//! each result clamped to [0, 1]; `gray = 0.299 r + 0.587 g + 0.114 b` (torchvision's
//! `rgb_to_grayscale`), each factor uniform in `[max(0, 1 - s), 1 + s]`.
use rand::Rng;
use serde::{Deserialize, Serialize};

use crate::data::{IMAGENET_MEAN, IMAGENET_STD};

/// ITU-R 601 luma weights (torchvision `rgb_to_grayscale`).
const GRAY_WEIGHTS: [f32; 3] = [0.299, 0.587, 0.114];

/// Jitter strengths; 0 leaves that property alone.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ColourJitter {
    pub brightness: f32,
    pub contrast: f32,
    pub saturation: f32,
    /// Each channel's gain uniform in `[1 - s, 1 + s]`, drawn independently.
    #[serde(default)]
    pub white_balance: f32,
}

/// The factors drawn for one image.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct JitterFactors {
    pub brightness: f32,
    pub contrast: f32,
    pub saturation: f32,
    /// Per-channel gains (R, G, B).
    pub gains: [f32; 3],
}

impl JitterFactors {
    /// Factors that change nothing.
    pub const IDENTITY: JitterFactors = JitterFactors { brightness: 1.0, contrast: 1.0, saturation: 1.0, gains: [1.0; 3] };
}

impl ColourJitter {
    /// The same strength `s` for brightness, contrast and saturation; no white-balance jitter.
    pub fn uniform(s: f32) -> Self {
        ColourJitter { brightness: s, contrast: s, saturation: s, white_balance: 0.0 }
    }

    /// The same with white-balance jitter of strength `s`.
    pub fn with_white_balance(self, s: f32) -> Self {
        ColourJitter { white_balance: s, ..self }
    }

    pub fn is_identity(&self) -> bool {
        self.brightness == 0.0 && self.contrast == 0.0 && self.saturation == 0.0 && self.white_balance == 0.0
    }

    /// One image's factors. The gains are drawn after the other three and only when
    /// `white_balance > 0`, so runs without it draw the same random numbers as before it existed.
    pub fn sample(&self, rng: &mut impl Rng) -> JitterFactors {
        let mut factor = |s: f32| if s > 0.0 { rng.random_range((1.0 - s).max(0.0)..=1.0 + s) } else { 1.0 };
        let (brightness, contrast, saturation) = (factor(self.brightness), factor(self.contrast), factor(self.saturation));
        let gains = if self.white_balance > 0.0 { [0; 3].map(|_| factor(self.white_balance)) } else { [1.0; 3] };
        JitterFactors { brightness, contrast, saturation, gains }
    }
}

/// Applies `f` to `rgb_3hw` (`[3, h, w]` planes in [0, 1]) in place.
pub fn jitter_rgb(rgb_3hw: &mut [f32], f: &JitterFactors) {
    let hw = rgb_3hw.len() / 3;
    let gray = |px: &[f32], i: usize| GRAY_WEIGHTS[0] * px[i] + GRAY_WEIGHTS[1] * px[hw + i] + GRAY_WEIGHTS[2] * px[2 * hw + i];
    if f.gains != [1.0; 3] {
        for (plane, gain) in rgb_3hw.chunks_mut(hw.max(1)).zip(f.gains) {
            for v in plane {
                *v = (*v * gain).clamp(0.0, 1.0);
            }
        }
    }
    for v in rgb_3hw.iter_mut() {
        *v = (*v * f.brightness).clamp(0.0, 1.0);
    }
    if f.contrast != 1.0 {
        let mean = (0..hw).map(|i| gray(rgb_3hw, i) as f64).sum::<f64>() as f32 / hw.max(1) as f32;
        for v in rgb_3hw.iter_mut() {
            *v = (mean * (1.0 - f.contrast) + *v * f.contrast).clamp(0.0, 1.0);
        }
    }
    if f.saturation != 1.0 {
        for i in 0..hw {
            let g = gray(rgb_3hw, i);
            for c in 0..3 {
                let v = &mut rgb_3hw[c * hw + i];
                *v = (g * (1.0 - f.saturation) + *v * f.saturation).clamp(0.0, 1.0);
            }
        }
    }
}

/// [`jitter_rgb`] on ImageNet-normalised planes (the form [`crate::data::Item`] stores).
pub fn jitter_normalised(chw: &mut [f32], f: &JitterFactors) {
    let hw = chw.len() / 3;
    for c in 0..3 {
        for v in &mut chw[c * hw..(c + 1) * hw] {
            *v = *v * IMAGENET_STD[c] + IMAGENET_MEAN[c];
        }
    }
    jitter_rgb(chw, f);
    for c in 0..3 {
        for v in &mut chw[c * hw..(c + 1) * hw] {
            *v = (*v - IMAGENET_MEAN[c]) / IMAGENET_STD[c];
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A 2x1 image: pixel 0 = (0.2, 0.4, 0.6), pixel 1 = (0.8, 0.1, 0.5), as planes.
    fn image() -> Vec<f32> {
        vec![0.2, 0.8, 0.4, 0.1, 0.6, 0.5]
    }

    fn close(a: &[f32], b: &[f32]) -> bool {
        a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-6)
    }

    #[test]
    fn unit_factors_change_nothing() {
        let mut x = image();
        jitter_rgb(&mut x, &JitterFactors::IDENTITY);
        assert!(close(&x, &image()));
    }

    #[test]
    fn brightness_scales_and_clamps() {
        let mut x = image();
        jitter_rgb(&mut x, &JitterFactors { brightness: 1.5, ..JitterFactors::IDENTITY });
        // 0.8 * 1.5 = 1.2 clamps to 1.
        assert!(close(&x, &[0.3, 1.0, 0.6, 0.15, 0.9, 0.75]), "{x:?}");
    }

    #[test]
    fn contrast_blends_with_the_mean_gray() {
        // gray: p0 = 0.0598 + 0.2348 + 0.0684 = 0.363, p1 = 0.2392 + 0.0587 + 0.057 = 0.3549.
        let mean = (0.363f32 + 0.3549) / 2.0;
        let mut x = image();
        jitter_rgb(&mut x, &JitterFactors { contrast: 0.5, ..JitterFactors::IDENTITY });
        let want: Vec<f32> = image().iter().map(|v| mean * 0.5 + v * 0.5).collect();
        assert!(close(&x, &want), "{x:?} vs {want:?}");
    }

    #[test]
    fn zero_saturation_gives_gray() {
        let mut x = image();
        jitter_rgb(&mut x, &JitterFactors { saturation: 0.0, ..JitterFactors::IDENTITY });
        assert!(close(&x, &[0.363, 0.3549, 0.363, 0.3549, 0.363, 0.3549]), "{x:?}");
    }

    #[test]
    fn normalised_round_trip_matches_rgb() {
        let f = JitterFactors { brightness: 0.9, contrast: 1.2, saturation: 0.7, gains: [1.1, 0.95, 1.02] };
        let mut rgb = image();
        jitter_rgb(&mut rgb, &f);
        let mut norm: Vec<f32> = image().iter().enumerate().map(|(i, v)| (v - IMAGENET_MEAN[i / 2]) / IMAGENET_STD[i / 2]).collect();
        jitter_normalised(&mut norm, &f);
        let back: Vec<f32> = norm.iter().enumerate().map(|(i, v)| v * IMAGENET_STD[i / 2] + IMAGENET_MEAN[i / 2]).collect();
        assert!(close(&back, &rgb), "{back:?} vs {rgb:?}");
    }

    #[test]
    fn factors_stay_in_range() {
        let j = ColourJitter::uniform(0.4);
        let mut rng = rand_pcg::Pcg64::new(7, 0);
        for _ in 0..1000 {
            let f = j.sample(&mut rng);
            for v in [f.brightness, f.contrast, f.saturation] {
                assert!((0.6..=1.4).contains(&v), "{v}");
            }
        }
        assert_eq!(ColourJitter::uniform(0.0).sample(&mut rng), JitterFactors::IDENTITY);
    }

    #[test]
    fn white_balance_scales_each_channel_and_clamps() {
        let mut x = image();
        jitter_rgb(&mut x, &JitterFactors { gains: [2.0, 0.5, 1.0], ..JitterFactors::IDENTITY });
        // R: 0.4, 1.6 -> 1; G: 0.2, 0.05; B unchanged.
        assert!(close(&x, &[0.4, 1.0, 0.2, 0.05, 0.6, 0.5]), "{x:?}");
    }

    #[test]
    fn white_balance_gains_are_drawn_per_channel_in_range_and_only_when_asked() {
        let j = ColourJitter::uniform(0.4).with_white_balance(0.1);
        let mut rng = rand_pcg::Pcg64::new(8, 0);
        let mut apart = 0;
        for _ in 0..1000 {
            let f = j.sample(&mut rng);
            assert!(f.gains.iter().all(|g| (0.9..=1.1).contains(g)), "{:?}", f.gains);
            apart += usize::from(f.gains[0] != f.gains[1]);
        }
        assert_eq!(apart, 1000, "the channels draw their own gains");
        // Without it the stream of draws is the one of the three ColorJitter factors alone.
        let (mut a, mut b) = (rand_pcg::Pcg64::new(9, 0), rand_pcg::Pcg64::new(9, 0));
        for _ in 0..10 {
            let f = ColourJitter::uniform(0.4).sample(&mut a);
            assert_eq!(f.gains, [1.0; 3]);
            let s = 0.4f32;
            let want: Vec<f32> = (0..3).map(|_| b.random_range((1.0 - s).max(0.0)..=1.0 + s)).collect();
            assert_eq!(vec![f.brightness, f.contrast, f.saturation], want);
        }
    }
}
