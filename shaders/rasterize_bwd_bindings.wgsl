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
// Per Gaussian: d/d (x, y, conic a, b, c, opacity, r, g, b, depth).
#if FLOAT_ATOMICS
@group(0) @binding(9) var<storage, read_write> v_projected: array<atomic<f32>>; // [n][10]

fn global_add(i: u32, v: f32) {
    atomicAdd(&v_projected[i], v);
}
#else
@group(0) @binding(9) var<storage, read_write> v_projected: array<atomic<u32>>; // [n][10]

fn global_add(i: u32, v: f32) {
    var old = atomicLoad(&v_projected[i]);
    loop {
        let r = atomicCompareExchangeWeak(&v_projected[i], old, bitcast<u32>(bitcast<f32>(old) + v));
        if r.exchanged {
            break;
        }
        old = r.old_value;
    }
}
#endif

// Gradient values per Gaussian (splat::render::backward::V_PROJECTED_STRIDE).
const V_STRIDE: u32 = 10u;
