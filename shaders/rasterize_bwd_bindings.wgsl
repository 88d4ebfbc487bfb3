// The bindings of the rasterizer's backward, shared by rasterize_bwd.wgsl and
// rasterize_bwd_subgroup.wgsl (`#include`d; both launch with splat::backward::RASTERIZE_BWD's layout),
// and the global gradient accumulation they both end with.

@group(0) @binding(0) var<uniform> camera: Camera;
@group(0) @binding(1) var<storage, read> ranges: array<vec2<u32>>;    // [tiles]
@group(0) @binding(2) var<storage, read> isect_ids: array<u32>;       // [m], tile-sorted
@group(0) @binding(3) var<storage, read> projected: array<Projected>; // [n]
@group(0) @binding(4) var<storage, read> colors: array<vec4<f32>>;    // [n]
@group(0) @binding(5) var<storage, read> out_image: array<f32>;       // planar rgb, alpha, depth
@group(0) @binding(6) var<storage, read> out_last: array<u32>;        // [h][w]
@group(0) @binding(7) var<storage, read> out_final_t: array<f32>;     // [h][w]
@group(0) @binding(8) var<storage, read> v_image: array<f32>;         // like out_image
// Per Gaussian: d/d (x, y, conic a, b, c, opacity, r, g, b, depth), summed with float atomics,
// or in the deterministic mode as fixed-point (lo, hi) word pairs (fixed_point.wgsl, which
// the kernel file `#include`s first) scaled by the largest |v_image| in `grad_max`.
#if DETERMINISTIC
@group(0) @binding(9) var<storage, read_write> v_accum: array<atomic<u32>>; // [n][10][2]

// The scale's log2 for this frame, the same for every thread: read once by the entry point
// (`load_accum_shift`), since on CPU drivers each storage load is a loop over the lanes.
var<private> accum_shift: i32;

fn load_accum_shift() {
    accum_shift = fixed_shift(grad_max[0]);
}

// Adds one fixed-point value (lo, hi) into slot i of `v_accum`: the low word first, then its
// carry with the high word.
fn global_add_fixed(i: u32, w: vec2<u32>) {
    if w.x != 0u {
        let old = atomicAdd(&v_accum[2u * i], w.x);
        let hi = w.y + fixed_carry(old, w.x);
        if hi != 0u {
            atomicAdd(&v_accum[2u * i + 1u], hi);
        }
    } else if w.y != 0u {
        atomicAdd(&v_accum[2u * i + 1u], w.y);
    }
}

fn global_add(i: u32, v: f32) {
    global_add_fixed(i, to_fixed(v, accum_shift));
}
#else
#if FLOAT_ATOMICS
@group(0) @binding(9) var<storage, read_write> v_accum: array<atomic<f32>>; // [n][10]

fn global_add(i: u32, v: f32) {
    atomicAdd(&v_accum[i], v);
}
#else
@group(0) @binding(9) var<storage, read_write> v_accum: array<atomic<u32>>; // [n][10]

fn global_add(i: u32, v: f32) {
    var old = atomicLoad(&v_accum[i]);
    loop {
        let r = atomicCompareExchangeWeak(&v_accum[i], old, bitcast<u32>(bitcast<f32>(old) + v));
        if r.exchanged {
            break;
        }
        old = r.old_value;
    }
}
#endif

// Float sums need no scale.
fn load_accum_shift() {}
#endif
// [1] f32 bits of the largest |v_image| (grad_abs_max.wgsl; read in the deterministic mode).
@group(0) @binding(10) var<storage, read> grad_max: array<u32>;

// Gradient values per Gaussian (splat::render::backward::V_PROJECTED_STRIDE).
const V_STRIDE: u32 = 10u;
