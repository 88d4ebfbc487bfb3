//! Grey images in f32 for the matcher: bilinear sampling in the pixel-centre convention of
//! DESIGN.md (pixel `u` covers `[u, u + 1)`, its centre at `u + 0.5`), local contrast
//! normalisation, 2x2 pyramids and the Shi-Tomasi corner score.

/// A row-major single-channel image.
#[derive(Clone, Debug, PartialEq)]
pub struct Gray {
    pub width: usize,
    pub height: usize,
    pub data: Vec<f32>,
}

/// Rec. 601 luma weights.
const LUMA: [f32; 3] = [0.299, 0.587, 0.114];

impl Gray {
    pub fn new(width: usize, height: usize) -> Self {
        Gray { width, height, data: vec![0.0; width * height] }
    }

    /// Luma of an interleaved `[h][w][3]` RGB plane in [0, 1].
    pub fn from_rgb_f32(width: usize, height: usize, rgb: &[f32]) -> Self {
        let data = rgb.chunks_exact(3).map(|p| LUMA[0] * p[0] + LUMA[1] * p[1] + LUMA[2] * p[2]).collect();
        Gray { width, height, data }
    }

    /// Luma of an 8-bit RGB image, scaled to [0, 1].
    pub fn from_rgb8(img: &image::RgbImage) -> Self {
        let (w, h) = img.dimensions();
        let data = img
            .pixels()
            .map(|p| (LUMA[0] * p.0[0] as f32 + LUMA[1] * p.0[1] as f32 + LUMA[2] * p.0[2] as f32) / 255.0)
            .collect();
        Gray { width: w as usize, height: h as usize, data }
    }

    /// The two opponent-colour planes of an interleaved `[h][w][3]` RGB plane in [0, 1]:
    /// `(R - G) / 2 + 1/2` and `(R + G - 2B) / 4 + 1/2`, both in [0, 1]. They carry the edges
    /// between colours of equal luma (a pink wall beside a blue one), which luma loses.
    pub fn opponent_f32(width: usize, height: usize, rgb: &[f32]) -> [Gray; 2] {
        let rg = rgb.chunks_exact(3).map(|p| 0.5 * (p[0] - p[1]) + 0.5).collect();
        let yb = rgb.chunks_exact(3).map(|p| 0.25 * (p[0] + p[1] - 2.0 * p[2]) + 0.5).collect();
        [Gray { width, height, data: rg }, Gray { width, height, data: yb }]
    }

    /// [`Gray::opponent_f32`] of an 8-bit RGB image.
    pub fn opponent_rgb8(img: &image::RgbImage) -> [Gray; 2] {
        let rgb: Vec<f32> = img.as_raw().iter().map(|v| *v as f32 / 255.0).collect();
        Gray::opponent_f32(img.width() as usize, img.height() as usize, &rgb)
    }

    /// Zero-normalised cross-correlation with `other` (same size) over the pixels where `mask`
    /// holds; in [-1, 1], NaN when fewer than two pixels or a constant image leave no variance.
    /// Gain and offset invariant, so exposure differences between render and query cancel.
    pub fn zncc(&self, other: &Gray, mask: &[bool]) -> f64 {
        assert_eq!((self.width, self.height), (other.width, other.height), "zncc of different sizes");
        let (mut n, mut sa, mut sb) = (0.0f64, 0.0f64, 0.0f64);
        for ((a, b), _) in self.data.iter().zip(&other.data).zip(mask).filter(|(_, m)| **m) {
            n += 1.0;
            sa += *a as f64;
            sb += *b as f64;
        }
        if n < 2.0 {
            return f64::NAN;
        }
        let (ma, mb) = (sa / n, sb / n);
        let (mut ab, mut aa, mut bb) = (0.0f64, 0.0f64, 0.0f64);
        for ((a, b), _) in self.data.iter().zip(&other.data).zip(mask).filter(|(_, m)| **m) {
            let (da, db) = (*a as f64 - ma, *b as f64 - mb);
            ab += da * db;
            aa += da * da;
            bb += db * db;
        }
        ab / (aa * bb).sqrt()
    }

    #[inline]
    pub fn at(&self, u: usize, v: usize) -> f32 {
        self.data[v * self.width + u]
    }

    /// Clamped integer access.
    #[inline]
    fn at_clamped(&self, u: isize, v: isize) -> f32 {
        let u = u.clamp(0, self.width as isize - 1) as usize;
        let v = v.clamp(0, self.height as isize - 1) as usize;
        self.data[v * self.width + u]
    }

    /// Bilinear sample at continuous coordinates `(x, y)` where pixel `(u, v)` has its centre
    /// at `(u + 0.5, v + 0.5)`; clamped at the border.
    #[inline]
    pub fn sample(&self, x: f32, y: f32) -> f32 {
        let fx = x - 0.5;
        let fy = y - 0.5;
        let x0 = fx.floor();
        let y0 = fy.floor();
        let (ax, ay) = (fx - x0, fy - y0);
        let (u, v) = (x0 as isize, y0 as isize);
        let a = self.at_clamped(u, v);
        let b = self.at_clamped(u + 1, v);
        let c = self.at_clamped(u, v + 1);
        let d = self.at_clamped(u + 1, v + 1);
        (a * (1.0 - ax) + b * ax) * (1.0 - ay) + (c * (1.0 - ax) + d * ax) * ay
    }

    /// Whether `(x, y)` lies at least `margin` pixels inside the image.
    pub fn inside(&self, x: f32, y: f32, margin: f32) -> bool {
        x >= margin && y >= margin && x <= self.width as f32 - margin && y <= self.height as f32 - margin
    }

    /// Half-size image, each pixel the mean of a 2x2 block (odd last rows/columns dropped).
    /// Continuous coordinates halve exactly: `x_half = x / 2`.
    pub fn half(&self) -> Gray {
        let (w, h) = (self.width / 2, self.height / 2);
        let mut out = Gray::new(w, h);
        for v in 0..h {
            for u in 0..w {
                out.data[v * w + u] = 0.25
                    * (self.at(2 * u, 2 * v) + self.at(2 * u + 1, 2 * v) + self.at(2 * u, 2 * v + 1) + self.at(2 * u + 1, 2 * v + 1));
            }
        }
        out
    }

    /// Box filter of radius `r` (a `(2r + 1)²` window, clamped border), separable.
    pub fn box_blur(&self, r: usize) -> Gray {
        let (w, h) = (self.width, self.height);
        let norm = 1.0 / (2 * r + 1) as f32;
        let mut tmp = Gray::new(w, h);
        for v in 0..h {
            for u in 0..w {
                let mut s = 0.0;
                for k in -(r as isize)..=(r as isize) {
                    s += self.at_clamped(u as isize + k, v as isize);
                }
                tmp.data[v * w + u] = s * norm;
            }
        }
        let mut out = Gray::new(w, h);
        for v in 0..h {
            for u in 0..w {
                let mut s = 0.0;
                for k in -(r as isize)..=(r as isize) {
                    s += tmp.at_clamped(u as isize, v as isize + k);
                }
                out.data[v * w + u] = s * norm;
            }
        }
        out
    }

    /// Local contrast normalisation: `(I - mean_r) / (std_r + eps)` over a `(2r + 1)²` box.
    /// Removes the smooth gain and offset differences between a render and a photograph
    /// (exposure, white balance, vignetting) that brightness-constancy tracking cannot absorb.
    pub fn normalized(&self, r: usize) -> Gray {
        /// Floor on the local standard deviation (grey levels in [0, 1]): flat regions stay flat
        /// instead of having their noise amplified.
        const STD_FLOOR: f32 = 0.02;
        let mean = self.box_blur(r);
        let centred: Vec<f32> = self.data.iter().zip(&mean.data).map(|(a, m)| a - m).collect();
        let sq = Gray { width: self.width, height: self.height, data: centred.iter().map(|c| c * c).collect() };
        let var = sq.box_blur(r);
        let data = centred.iter().zip(&var.data).map(|(c, v)| c / (v.max(0.0).sqrt() + STD_FLOOR)).collect();
        Gray { width: self.width, height: self.height, data }
    }

    /// Central-difference gradients (per pixel; clamped border).
    pub fn gradients(&self) -> (Gray, Gray) {
        let (w, h) = (self.width, self.height);
        let mut gx = Gray::new(w, h);
        let mut gy = Gray::new(w, h);
        for v in 0..h {
            for u in 0..w {
                let (ui, vi) = (u as isize, v as isize);
                gx.data[v * w + u] = 0.5 * (self.at_clamped(ui + 1, vi) - self.at_clamped(ui - 1, vi));
                gy.data[v * w + u] = 0.5 * (self.at_clamped(ui, vi + 1) - self.at_clamped(ui, vi - 1));
            }
        }
        (gx, gy)
    }

    /// Shi-Tomasi score: the smaller eigenvalue of the structure tensor summed over a
    /// `(2r + 1)²` window (Shi & Tomasi 1994, "Good features to track").
    pub fn min_eigen(&self, r: usize) -> Gray {
        let (gx, gy) = self.gradients();
        let (w, h) = (self.width, self.height);
        let prod = |f: &dyn Fn(usize) -> f32| Gray { width: w, height: h, data: (0..w * h).map(f).collect() };
        let xx = prod(&|i| gx.data[i] * gx.data[i]).box_blur(r);
        let xy = prod(&|i| gx.data[i] * gy.data[i]).box_blur(r);
        let yy = prod(&|i| gy.data[i] * gy.data[i]).box_blur(r);
        let data = (0..w * h)
            .map(|i| {
                let (a, b, c) = (xx.data[i], xy.data[i], yy.data[i]);
                0.5 * (a + c) - (0.25 * (a - c) * (a - c) + b * b).sqrt()
            })
            .collect();
        Gray { width: w, height: h, data }
    }
}

/// `levels` images, level 0 the input, each next one half the size.
pub fn pyramid(img: &Gray, levels: usize) -> Vec<Gray> {
    let mut out = vec![img.clone()];
    while out.len() < levels {
        let last = out.last().expect("non-empty");
        if last.width < 16 || last.height < 16 {
            break;
        }
        out.push(last.half());
    }
    out
}
