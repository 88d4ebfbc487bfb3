//! CPU twin of `shaders/fixed_point.wgsl`, `grad_abs_max.wgsl` and `fixed_to_float.wgsl`: the
//! 64-bit fixed point in which the deterministic backward sums gradients ([`crate::backward`]).
//!
//! Written in `f64`/`i64` from the definition (round(v * 2^shift), ties to even), not from the
//! shader's word-by-word steps, so that it checks them.

/// Fraction bits below the largest per-pixel loss gradient (`FIXED_FRACTION_BITS` in
/// `fixed_point.wgsl`): a contribution is resolved to 2^-28 of it (f32 holds a value that
/// large to 2^-24), and one Gaussian's sum may reach 2^(63 - 28) ≈ 3.4e10 times it.
pub const FIXED_FRACTION_BITS: i32 = 28;
/// |log2 scale| at most this, so that both the scale and its inverse are normal f32.
pub const FIXED_SHIFT_LIMIT: i32 = 126;
/// The largest magnitude one value converts to (2^62).
pub const FIXED_MAX: f64 = 4611686018427387904.0;

/// f32 bits of the largest |value| (`grad_abs_max.wgsl`): the u32 order of non-negative
/// floats' bits, so a NaN (above inf) shows.
pub fn abs_max_bits(values: &[f32]) -> u32 {
    values.iter().map(|v| v.abs().to_bits()).max().unwrap_or(0)
}

/// log2 of the scale for a largest |value| with f32 bits `max_bits`.
pub fn fixed_shift(max_bits: u32) -> i32 {
    let exponent = ((max_bits >> 23) & 0xff) as i32 - 127;
    (FIXED_FRACTION_BITS - exponent).clamp(-FIXED_SHIFT_LIMIT, FIXED_SHIFT_LIMIT)
}

/// round(v * 2^shift), ties to even, magnitude clamped at [`FIXED_MAX`].
pub fn to_fixed(v: f32, shift: i32) -> i64 {
    let x = (v.abs() as f64 * 2f64.powi(shift)).round_ties_even().min(FIXED_MAX) as i64;
    if v < 0.0 {
        -x
    } else {
        x
    }
}

/// `x / 2^shift` rounded to the nearest f32 (the shader rounds twice: within an ulp of this).
pub fn fixed_to_f32(x: i64, shift: i32) -> f32 {
    (x as f64 * 2f64.powi(-shift)) as f32
}

/// The (lo, hi) words the shader keeps for `x`.
pub fn words(x: i64) -> [u32; 2] {
    [x as u32, (x >> 32) as u32]
}

/// The i64 of the shader's (lo, hi) words.
pub fn from_words([lo, hi]: [u32; 2]) -> i64 {
    ((hi as u64) << 32 | lo as u64) as i64
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_scale_puts_the_largest_value_at_the_fraction_bits() {
        for m in [1.0f32, 3.5e-6, 0.75, 1234.0] {
            let shift = fixed_shift(m.to_bits());
            let x = to_fixed(m, shift);
            // m in [2^e, 2^(e+1)) becomes an integer in [2^28, 2^29).
            assert!((1i64 << FIXED_FRACTION_BITS..1i64 << (FIXED_FRACTION_BITS + 1)).contains(&x), "{m}: {x}");
        }
        assert_eq!(fixed_shift(0), FIXED_SHIFT_LIMIT);
    }

    #[test]
    fn values_round_to_nearest_and_come_back_within_the_resolution() {
        let shift = fixed_shift(1.0f32.to_bits());
        let unit = 2f64.powi(-shift);
        for v in [0.3f32, -0.3, 1e-9, -7.25e-3, 0.999_999_9, -1.0] {
            let back = fixed_to_f32(to_fixed(v, shift), shift) as f64;
            assert!((back - v as f64).abs() <= 0.5 * unit + v.abs() as f64 * f32::EPSILON as f64, "{v} -> {back}");
        }
        // Ties go to even, like WGSL's round().
        assert_eq!(to_fixed(2.5 * unit as f32, shift), 2);
        assert_eq!(to_fixed(3.5 * unit as f32, shift), 4);
        assert_eq!(to_fixed(f32::MAX, shift), FIXED_MAX as i64);
    }

    #[test]
    fn words_are_twos_complement() {
        for x in [0i64, 1, -1, 1 << 40, -(1 << 40) - 3, i64::MAX, i64::MIN] {
            assert_eq!(from_words(words(x)), x);
        }
        assert_eq!(words(-1), [u32::MAX, u32::MAX]);
    }
}
