// Order-independent sums in 64-bit fixed point, for the backward's deterministic mode
// (`#if DETERMINISTIC`; `#include`d by the rasterizer's backward kernels and
// fixed_to_float.wgsl). Float atomics give a sum that depends on the order the threads' adds
// land in, which differs from run to run; integer addition is associative, so a sum of
// fixed-point values is the same bits whatever the order (wrapping partial sums included).
// A value v is held as round(v * scale), a two's-complement i64 in two u32 words (lo, hi),
// with scale = 2^(FIXED_FRACTION_BITS - e) and e the exponent of the frame's largest
// |d loss / d pixel| (grad_abs_max.wgsl), so the resolution follows the loss.
// CPU twin: splat::fixed_point (same names).

// Fraction bits below the largest per-pixel loss gradient: a contribution is resolved to
// 2^-28 of it, finer than f32's 2^-24 of a value that large, and a Gaussian's sum may reach
// 2^(63 - 28) = 3.4e10 times it (splat::fixed_point::FIXED_FRACTION_BITS).
const FIXED_FRACTION_BITS: i32 = 28;
// Largest magnitude one value converts to (2^62): its high word stays below 2^30.
const FIXED_MAX: f32 = 4611686018427387904.0;
const TWO_POW_32: f32 = 4294967296.0;
const TWO_POW_MINUS_32: f32 = 2.3283064365386963e-10;
// An f32 exponent range both 2^shift and 2^-shift stay normal in.
const FIXED_SHIFT_LIMIT: i32 = 126;
// f32 bits at or above this are inf or NaN (as u32: NaN orders above inf).
const F32_INF_BITS: u32 = 0x7f800000u;

// 2^k for |k| <= 126, built from the bits (exp2 is not exact in WGSL).
fn pow2(k: i32) -> f32 {
    return bitcast<f32>(u32(k + 127) << 23u);
}

// log2 of the scale for a largest |value| whose f32 bits are `max_bits`.
fn fixed_shift(max_bits: u32) -> i32 {
    let e = i32((max_bits >> 23u) & 0xffu) - 127;
    return clamp(FIXED_FRACTION_BITS - e, -FIXED_SHIFT_LIMIT, FIXED_SHIFT_LIMIT);
}

// Two's-complement negation of (lo, hi).
fn fixed_neg(w: vec2<u32>) -> vec2<u32> {
    let lo = ~w.x + 1u;
    return vec2<u32>(lo, ~w.y + select(0u, 1u, lo == 0u));
}

// round(v * 2^shift) as (lo, hi); every step is exact (a power-of-two product, round, floor,
// and a difference whose bits are a subset of the value's).
fn to_fixed(v: f32, shift: i32) -> vec2<u32> {
    let x = min(round(abs(v) * pow2(shift)), FIXED_MAX);
    let hi = floor(x * TWO_POW_MINUS_32);
    let lo = x - hi * TWO_POW_32;
    let w = vec2<u32>(u32(lo), u32(hi));
    return select(w, fixed_neg(w), v < 0.0);
}

// The carry out of the low word when `add` was added to `old`.
fn fixed_carry(old: u32, add: u32) -> u32 {
    return select(0u, 1u, old + add < old);
}

// (lo, hi) / 2^shift as f32, through the magnitude (no cancellation for small negatives).
fn fixed_to_f32(w: vec2<u32>, shift: i32) -> f32 {
    let negative = (w.y >> 31u) != 0u;
    let m = select(w, fixed_neg(w), negative);
    let magnitude = (f32(m.y) * TWO_POW_32 + f32(m.x)) * pow2(-shift);
    return select(magnitude, -magnitude, negative);
}
