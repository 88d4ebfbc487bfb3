//! Camera sensor effects that turn rendered radiance into an 8-bit image: optical blur (the lens
//! PSF, which also anti-aliases a one-ray-per-pixel render), per-sequence white balance and base
//! exposure, slow auto-exposure drift within a sequence, radial vignetting, shot and read noise,
//! display gamma. They give a model fit to the rendered images a real
//! domain gap to the "captured" ones, as real sensors do.

use std::f64::consts::TAU;

use rand::Rng;
use serde::{Deserialize, Serialize};
use splat::camera::Camera;

/// Sensor knobs (defaults documented per field; all zero gives a clean image, gamma aside).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct SensorConfig {
    /// Amplitude of the slow auto-exposure drift within a sequence, as log gain (default 0.15:
    /// gain within e^±0.15 = 0.86..1.16).
    pub exposure_drift: f64,
    /// Spread of each sequence's base exposure, as log gain (default 0.1).
    pub exposure_spread: f64,
    /// Spread of each sequence's per-channel white balance, relative (default 0.04).
    pub white_balance_spread: f64,
    /// Relative brightness loss at the image corners, `1 - k r^2` with r = 1 at a corner
    /// (default 0.3).
    pub vignetting: f64,
    /// Read-noise standard deviation in linear [0, 1] units (default 0.008).
    pub read_noise: f64,
    /// Shot-noise variance per unit of linear signal (default 0.0004: sigma 0.014 at mid-grey).
    pub shot_noise: f64,
    /// Display gamma applied after noise (default 2.2).
    pub gamma: f64,
    /// Standard deviation in pixels of the Gaussian lens blur (default 0.6: a sharp lens at
    /// this resolution; 0 turns it off).
    pub blur_sigma: f64,
}

impl Default for SensorConfig {
    fn default() -> Self {
        SensorConfig {
            exposure_drift: 0.15,
            exposure_spread: 0.1,
            white_balance_spread: 0.04,
            vignetting: 0.3,
            read_noise: 0.008,
            shot_noise: 0.0004,
            gamma: 2.2,
            blur_sigma: 0.6,
        }
    }
}

impl SensorConfig {
    /// No effects: unit gain, no vignetting, no noise (gamma kept).
    pub fn clean() -> Self {
        SensorConfig {
            exposure_drift: 0.0,
            exposure_spread: 0.0,
            white_balance_spread: 0.0,
            vignetting: 0.0,
            read_noise: 0.0,
            shot_noise: 0.0,
            blur_sigma: 0.0,
            ..Default::default()
        }
    }

    pub fn validate(&self) -> Result<(), String> {
        let v = [
            self.exposure_drift,
            self.exposure_spread,
            self.white_balance_spread,
            self.vignetting,
            self.read_noise,
            self.shot_noise,
            self.blur_sigma,
        ];
        if v.iter().any(|x| !x.is_finite() || *x < 0.0) {
            return Err("sensor amounts must be finite and non-negative".into());
        }
        if self.blur_sigma > MAX_BLUR_SIGMA {
            return Err(format!("blur sigma {} px is above {MAX_BLUR_SIGMA}", self.blur_sigma));
        }
        if self.vignetting >= 1.0 {
            return Err(format!("vignetting {} must be below 1", self.vignetting));
        }
        if !(self.gamma.is_finite() && self.gamma > 0.0) {
            return Err(format!("gamma {} must be positive", self.gamma));
        }
        Ok(())
    }
}

/// Largest lens blur accepted, pixels.
pub const MAX_BLUR_SIGMA: f64 = 8.0;
/// The blur kernel reaches this many standard deviations each side.
const BLUR_EXTENT_SIGMAS: f64 = 2.5;

/// Separable Gaussian blur of an RGB plane `[h][w][3]`, edges clamped. `sigma` 0 copies.
pub fn blur(radiance: &[f32], width: u32, height: u32, sigma: f64) -> Vec<f32> {
    if sigma <= 0.0 {
        return radiance.to_vec();
    }
    let radius = (BLUR_EXTENT_SIGMAS * sigma).ceil() as i64;
    let mut kernel: Vec<f32> = (-radius..=radius).map(|k| (-0.5 * (k as f64 / sigma).powi(2)).exp() as f32).collect();
    let total: f32 = kernel.iter().sum();
    kernel.iter_mut().for_each(|k| *k /= total);
    let (w, h) = (width as i64, height as i64);
    let pass = |src: &[f32], horizontal: bool| -> Vec<f32> {
        let mut dst = vec![0.0f32; src.len()];
        for y in 0..h {
            for x in 0..w {
                let mut acc = [0.0f32; 3];
                for (k, weight) in kernel.iter().enumerate() {
                    let o = k as i64 - radius;
                    let (sx, sy) = if horizontal { ((x + o).clamp(0, w - 1), y) } else { (x, (y + o).clamp(0, h - 1)) };
                    let i = ((sy * w + sx) * 3) as usize;
                    for c in 0..3 {
                        acc[c] += weight * src[i + c];
                    }
                }
                let i = ((y * w + x) * 3) as usize;
                dst[i..i + 3].copy_from_slice(&acc);
            }
        }
        dst
    };
    pass(&pass(radiance, true), false)
}

/// One sequence's exposure: base gain, white balance and the drift curve.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SequenceExposure {
    pub base: f64,
    pub white_balance: [f64; 3],
    /// Drift as two sinusoids of the sequence parameter: (amplitude, cycles, phase).
    drift: [(f64, f64, f64); 2],
}

/// Drift cycles per sequence: a slow swing and a faster flicker of the auto-exposure.
const DRIFT_SLOW_CYCLES: (f64, f64) = (0.5, 1.5);
const DRIFT_FAST_CYCLES: (f64, f64) = (2.0, 4.0);
/// Shares of the drift amplitude in the slow and the fast component.
const DRIFT_SHARES: (f64, f64) = (0.7, 0.3);

impl SequenceExposure {
    pub fn random(config: &SensorConfig, rng: &mut impl Rng) -> Self {
        // Every spread draws, zero or not: a scene made with one knob at zero keeps the rest of
        // its sequences' draws, so it differs from the default scene in that effect alone (the
        // `--white-balance-spread 0` control). `uniform(-0, 0)` is exactly 0.
        let spread = |rng: &mut _, s: f64| uniform(rng, -s, s);
        let base = spread(rng, config.exposure_spread).exp();
        let white_balance = [
            1.0 + spread(rng, config.white_balance_spread),
            1.0 + spread(rng, config.white_balance_spread),
            1.0 + spread(rng, config.white_balance_spread),
        ];
        let a = config.exposure_drift;
        let drift = [
            (a * DRIFT_SHARES.0, uniform(rng, DRIFT_SLOW_CYCLES.0, DRIFT_SLOW_CYCLES.1), uniform(rng, 0.0, TAU)),
            (a * DRIFT_SHARES.1, uniform(rng, DRIFT_FAST_CYCLES.0, DRIFT_FAST_CYCLES.1), uniform(rng, 0.0, TAU)),
        ];
        SequenceExposure { base, white_balance, drift }
    }

    /// Gain at sequence parameter `s` in [0, 1].
    pub fn gain(&self, s: f64) -> f64 {
        let log: f64 = self.drift.iter().map(|(a, f, p)| a * (TAU * f * s + p).sin()).sum();
        self.base * log.exp()
    }
}

fn uniform(rng: &mut impl Rng, lo: f64, hi: f64) -> f64 {
    lo + (hi - lo) * rng.random::<f64>()
}

/// A standard normal sample (Box-Muller).
pub fn normal(rng: &mut impl Rng) -> f64 {
    let u1 = 1.0 - rng.random::<f64>(); // (0, 1]
    let u2 = rng.random::<f64>();
    (-2.0 * u1.ln()).sqrt() * (TAU * u2).cos()
}

/// Develops linear radiance `[h][w][3]` into an 8-bit image: lens blur, gain and white balance,
/// vignetting around the principal point, noise, gamma, rounding. `rng` drives the noise only.
pub fn develop(
    radiance: &[f32],
    camera: &Camera,
    gain: f64,
    white_balance: [f64; 3],
    config: &SensorConfig,
    rng: &mut impl Rng,
) -> image::RgbImage {
    let (w, h) = (camera.width, camera.height);
    assert_eq!(radiance.len(), (w * h * 3) as usize, "radiance has h*w*3 values");
    let radiance = blur(radiance, w, h, config.blur_sigma);
    // Squared distance from the principal point to the farthest corner normalises r.
    let corner2 = [(0.0, 0.0), (w as f64, 0.0), (0.0, h as f64), (w as f64, h as f64)]
        .iter()
        .map(|(x, y)| (x - camera.cx).powi(2) + (y - camera.cy).powi(2))
        .fold(0.0f64, f64::max)
        .max(f64::MIN_POSITIVE);
    let noisy = config.read_noise > 0.0 || config.shot_noise > 0.0;
    let mut out = image::RgbImage::new(w, h);
    for (i, px) in out.pixels_mut().enumerate() {
        let (u, v) = ((i as u32 % w) as f64 + 0.5, (i as u32 / w) as f64 + 0.5);
        let r2 = ((u - camera.cx).powi(2) + (v - camera.cy).powi(2)) / corner2;
        let vignette = 1.0 - config.vignetting * r2;
        for c in 0..3 {
            let mut x = radiance[i * 3 + c] as f64 * gain * white_balance[c] * vignette;
            if noisy {
                let sigma = (config.read_noise.powi(2) + config.shot_noise * x.max(0.0)).sqrt();
                x += sigma * normal(rng);
            }
            let encoded = x.clamp(0.0, 1.0).powf(1.0 / config.gamma);
            px.0[c] = (encoded * 255.0).round() as u8;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    fn cam() -> Camera {
        Camera { c2w: glam::DMat4::IDENTITY, fx: 50.0, fy: 50.0, cx: 32.0, cy: 24.0, width: 64, height: 48 }
    }

    fn mean(img: &image::RgbImage, x0: u32, y0: u32, n: u32) -> f64 {
        let mut s = 0.0;
        for y in y0..y0 + n {
            for x in x0..x0 + n {
                s += img.get_pixel(x, y).0.iter().map(|&v| v as f64).sum::<f64>() / 3.0;
            }
        }
        s / (n * n) as f64
    }

    #[test]
    fn vignetting_darkens_corners_and_noise_has_its_spread() {
        let c = cam();
        let flat = vec![0.5f32; 64 * 48 * 3];
        let mut rng = rand_pcg::Pcg64::seed_from_u64(1);
        let cfg = SensorConfig { read_noise: 0.0, shot_noise: 0.0, ..Default::default() };
        let img = develop(&flat, &c, 1.0, [1.0; 3], &cfg, &mut rng);
        let (centre, corner) = (mean(&img, 28, 20, 8), mean(&img, 0, 0, 4));
        let expected_corner = 255.0 * (0.5f64 * (1.0 - 0.3 * 0.9)).powf(1.0 / 2.2);
        assert!(centre > corner + 20.0, "centre {centre} corner {corner}");
        assert!((corner - expected_corner).abs() < 6.0, "corner {corner} expected ~{expected_corner}");

        let cfg = SensorConfig { vignetting: 0.0, gamma: 1.0, ..Default::default() };
        let img = develop(&flat, &c, 1.0, [1.0; 3], &cfg, &mut rng);
        let vals: Vec<f64> = img.pixels().flat_map(|p| p.0).map(|v| v as f64 / 255.0).collect();
        let m = vals.iter().sum::<f64>() / vals.len() as f64;
        let sd = (vals.iter().map(|v| (v - m).powi(2)).sum::<f64>() / vals.len() as f64).sqrt();
        let expected = (cfg.read_noise.powi(2) + cfg.shot_noise * 0.5).sqrt();
        assert!((m - 0.5).abs() < 0.005, "mean {m}");
        assert!((sd - expected).abs() < 0.15 * expected, "sd {sd} expected {expected}");
    }

    #[test]
    fn blur_keeps_energy_and_spreads_a_point() {
        let (w, h) = (9u32, 7u32);
        let mut plane = vec![0.0f32; (w * h * 3) as usize];
        let centre = ((3 * w + 4) * 3) as usize;
        plane[centre] = 1.0;
        let b = blur(&plane, w, h, 0.6);
        let total: f32 = b.iter().sum();
        assert!((total - 1.0).abs() < 1e-5, "{total}");
        assert!(b[centre] < 0.5 && b[centre] > 0.2 && b[centre + 3] > 0.05, "{} {}", b[centre], b[centre + 3]);
        assert_eq!(blur(&plane, w, h, 0.0), plane);
    }

    #[test]
    fn exposure_drifts_within_its_bounds() {
        let cfg = SensorConfig::default();
        let e = SequenceExposure::random(&cfg, &mut rand_pcg::Pcg64::seed_from_u64(2));
        let gains: Vec<f64> = (0..=100).map(|i| e.gain(i as f64 / 100.0)).collect();
        let (lo, hi) = gains.iter().fold((f64::MAX, f64::MIN), |(a, b), g| (a.min(*g), b.max(*g)));
        let bound = (cfg.exposure_drift + cfg.exposure_spread).exp();
        assert!(hi / lo > 1.05, "the exposure must drift ({lo}..{hi})");
        assert!(hi <= bound && lo >= 1.0 / bound);
        let clean = SequenceExposure::random(&SensorConfig::clean(), &mut rand_pcg::Pcg64::seed_from_u64(2));
        assert_eq!(clean.gain(0.3), 1.0);
    }

    #[test]
    fn a_zero_white_balance_spread_changes_the_white_balance_alone() {
        let cfg = SensorConfig::default();
        let control = SensorConfig { white_balance_spread: 0.0, ..cfg };
        for seed in 0..8 {
            let e = SequenceExposure::random(&cfg, &mut rand_pcg::Pcg64::seed_from_u64(seed));
            let c = SequenceExposure::random(&control, &mut rand_pcg::Pcg64::seed_from_u64(seed));
            assert_eq!(c.white_balance, [1.0; 3]);
            assert!(e.white_balance.iter().any(|g| (g - 1.0).abs() > 1e-3), "{:?}", e.white_balance);
            assert!(e.white_balance.iter().all(|g| (g - 1.0).abs() <= cfg.white_balance_spread));
            // The same base exposure and drift: the draws after the white balance are the same.
            for i in 0..=10 {
                let s = i as f64 / 10.0;
                assert_eq!(c.gain(s), e.gain(s), "seed {seed}, s {s}");
            }
        }
    }
}
