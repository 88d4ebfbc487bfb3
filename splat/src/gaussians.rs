//! The Gaussian scene model in the INRIA 3DGS parameter layout.
//!
//! Per Gaussian: mean (3), log-scale (3), rotation quaternion `(w, x, y, z)` (normalised when
//! used), opacity logit, SH DC (3) and SH rest (`3 * ((deg+1)^2 - 1)`). Storage is
//! structure-of-arrays so that each field uploads to its own GPU buffer.

use thiserror::Error;

/// Highest SH degree supported (as INRIA 3DGS and gsplat).
pub const MAX_SH_DEGREE: u32 = 3;

/// Number of SH coefficients per colour channel for a degree: `(deg + 1)^2`.
pub const fn sh_coeffs(degree: u32) -> usize {
    ((degree + 1) * (degree + 1)) as usize
}

/// Number of SH coefficients beyond DC per colour channel.
pub const fn sh_rest_coeffs(degree: u32) -> usize {
    sh_coeffs(degree) - 1
}

/// SH bands beyond DC (degrees 1..=3). On the GPU each band is its own buffer: the SH rest
/// coefficients of 745k degree-3 Gaussians (180 B each) would exceed a 128 MiB storage binding
/// (lavapipe's limit and wgpu's default), while the largest band (84 B) fits 1.6M, above
/// gsplat's MCMC cap of 1M.
pub const SH_REST_BANDS: usize = MAX_SH_DEGREE as usize;

/// Floats per Gaussian of each SH rest band on the GPU, `3 (2l + 1)` for band `l <= degree`,
/// 0 above it. Their concatenation is one Gaussian's [`Gaussians::sh_rest`] row.
pub const fn sh_band_floats(degree: u32) -> [usize; SH_REST_BANDS] {
    let mut out = [0; SH_REST_BANDS];
    let mut l = 1;
    while l <= SH_REST_BANDS && l <= degree as usize {
        out[l - 1] = 3 * (2 * l + 1);
        l += 1;
    }
    out
}

/// Splits `[n][sum(widths)]` rows into one `[n][width]` array per part (a row's parts are
/// consecutive in it).
pub fn split_rows(rows: &[f32], n: usize, widths: &[usize]) -> Vec<Vec<f32>> {
    let stride: usize = widths.iter().sum();
    assert_eq!(rows.len(), n * stride, "rows are [{n}][{stride}]");
    let mut start = 0;
    widths
        .iter()
        .map(|&w| {
            let part = if w == 0 { Vec::new() } else { rows.chunks_exact(stride).flat_map(|r| &r[start..start + w]).copied().collect() };
            start += w;
            part
        })
        .collect()
}

/// Inverse of [`split_rows`]: parts `[n][width]` joined into `[n][sum(widths)]` rows.
pub fn join_rows(parts: &[Vec<f32>], n: usize, widths: &[usize]) -> Vec<f32> {
    assert_eq!(parts.len(), widths.len(), "one part per width");
    let stride: usize = widths.iter().sum();
    let mut rows = Vec::with_capacity(n * stride);
    for i in 0..n {
        for (part, &w) in parts.iter().zip(widths) {
            rows.extend_from_slice(&part[i * w..(i + 1) * w]);
        }
    }
    rows
}

#[derive(Debug, Error, PartialEq)]
pub enum GaussiansError {
    #[error("SH degree {0} is not supported (0..={MAX_SH_DEGREE})")]
    ShDegree(u32),
    #[error("field `{field}` has {got} values, expected {expected} for {n} Gaussians")]
    Length { field: &'static str, got: usize, expected: usize, n: usize },
    #[error("Gaussian {index}: field `{field}` holds a non-finite value ({value})")]
    NonFinite { index: usize, field: &'static str, value: f32 },
}

/// A set of 3D Gaussians, INRIA layout, structure of arrays.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Gaussians {
    /// SH degree, 0..=3.
    pub sh_degree: u32,
    /// World positions `[n][3]`.
    pub means: Vec<[f32; 3]>,
    /// Natural-log scales `[n][3]`.
    pub log_scales: Vec<[f32; 3]>,
    /// Rotations `[n][4]`, `(w, x, y, z)`, not necessarily normalised.
    pub quats: Vec<[f32; 4]>,
    /// Opacity logits `[n]` (opacity = sigmoid).
    pub opacity_logits: Vec<f32>,
    /// SH DC term `[n][3]` (rgb).
    pub sh_dc: Vec<[f32; 3]>,
    /// SH rest `[n][sh_rest_coeffs][3]`: coefficient-major per Gaussian, rgb innermost.
    /// (The PLY stores it channel-major; [`crate::ply`] converts.)
    pub sh_rest: Vec<f32>,
}

impl Gaussians {
    pub fn len(&self) -> usize {
        self.means.len()
    }

    pub fn is_empty(&self) -> bool {
        self.means.is_empty()
    }

    /// SH rest coefficients per channel for this model's degree.
    pub fn rest_coeffs(&self) -> usize {
        sh_rest_coeffs(self.sh_degree)
    }

    /// The SH rest coefficients of Gaussian `i`: `[rest_coeffs][3]` flattened.
    pub fn sh_rest_of(&self, i: usize) -> &[f32] {
        let k = self.rest_coeffs() * 3;
        &self.sh_rest[i * k..(i + 1) * k]
    }

    /// Checks field lengths, the SH degree and that every value is finite.
    pub fn validate(&self) -> Result<(), GaussiansError> {
        if self.sh_degree > MAX_SH_DEGREE {
            return Err(GaussiansError::ShDegree(self.sh_degree));
        }
        let n = self.len();
        let check = |field, got, per| {
            if got != n * per {
                Err(GaussiansError::Length { field, got, expected: n * per, n })
            } else {
                Ok(())
            }
        };
        check("log_scales", self.log_scales.len(), 1)?;
        check("quats", self.quats.len(), 1)?;
        check("opacity_logits", self.opacity_logits.len(), 1)?;
        check("sh_dc", self.sh_dc.len(), 1)?;
        check("sh_rest", self.sh_rest.len(), self.rest_coeffs() * 3)?;
        for i in 0..n {
            let fields: [(&'static str, &[f32]); 5] = [
                ("means", &self.means[i]),
                ("log_scales", &self.log_scales[i]),
                ("quats", &self.quats[i]),
                ("opacity_logits", std::slice::from_ref(&self.opacity_logits[i])),
                ("sh_dc", &self.sh_dc[i]),
            ];
            for (field, values) in fields {
                if let Some(&value) = values.iter().find(|v| !v.is_finite()) {
                    return Err(GaussiansError::NonFinite { index: i, field, value });
                }
            }
            if let Some(&value) = self.sh_rest_of(i).iter().find(|v| !v.is_finite()) {
                return Err(GaussiansError::NonFinite { index: i, field: "sh_rest", value });
            }
        }
        Ok(())
    }

    /// Axis-aligned bounds of the means, `(min, max)`; `None` when empty.
    pub fn bounds(&self) -> Option<([f32; 3], [f32; 3])> {
        let first = *self.means.first()?;
        Some(self.means.iter().fold((first, first), |(mut lo, mut hi), m| {
            for a in 0..3 {
                lo[a] = lo[a].min(m[a]);
                hi[a] = hi[a].max(m[a]);
            }
            (lo, hi)
        }))
    }

    /// Appends Gaussian `i` of `other` (same SH degree).
    pub fn push_from(&mut self, other: &Gaussians, i: usize) {
        debug_assert_eq!(self.sh_degree, other.sh_degree);
        self.means.push(other.means[i]);
        self.log_scales.push(other.log_scales[i]);
        self.quats.push(other.quats[i]);
        self.opacity_logits.push(other.opacity_logits[i]);
        self.sh_dc.push(other.sh_dc[i]);
        self.sh_rest.extend_from_slice(other.sh_rest_of(i));
    }
}

/// Opacity from its logit.
pub fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

/// Inverse of [`sigmoid`].
pub fn logit(p: f32) -> f32 {
    (p / (1.0 - p)).ln()
}

/// Degree-0 SH basis constant, `1 / (2 sqrt(pi))`.
pub const SH_C0: f64 = 0.282_094_791_773_878_14;

/// SH DC coefficient that yields colour `c` (colour = C0 * dc + 0.5).
pub fn rgb_to_sh_dc(c: f32) -> f32 {
    (c - 0.5) / SH_C0 as f32
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sh_bands_partition_the_rest_coefficients() {
        for degree in 0..=MAX_SH_DEGREE {
            assert_eq!(sh_band_floats(degree).iter().sum::<usize>(), 3 * sh_rest_coeffs(degree), "degree {degree}");
        }
        assert_eq!(sh_band_floats(3), [9, 15, 21]);
        assert_eq!(sh_band_floats(1), [9, 0, 0]);
    }

    #[test]
    fn split_rows_takes_each_rows_consecutive_parts() {
        // Degree 3, two Gaussians: value = 100 i + float index within the row.
        let n = 2;
        let widths = sh_band_floats(3);
        let rows: Vec<f32> = (0..n).flat_map(|i| (0..45).map(move |j| (100 * i + j) as f32)).collect();
        let parts = split_rows(&rows, n, &widths);
        // Band 2 of Gaussian 1 is coefficients 3..8 of its row: floats 9..24.
        assert_eq!(parts[1][15..30], (109..124).map(|v| v as f32).collect::<Vec<_>>()[..]);
        assert_eq!(parts[2][..21], (24..45).map(|v| v as f32).collect::<Vec<_>>()[..]);
        assert_eq!(join_rows(&parts, n, &widths), rows);
        let empty = split_rows(&[], 0, &sh_band_floats(0));
        assert!(empty.iter().all(Vec::is_empty));
    }
}
