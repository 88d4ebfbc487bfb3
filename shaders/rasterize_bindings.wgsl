// The bindings of the forward rasterizer, shared by rasterize.wgsl and rasterize_subgroup.wgsl
// (`#include`d; both launch with splat::gpu::kernels::RASTERIZE's layout).

@group(0) @binding(0) var<uniform> camera: Camera;
@group(0) @binding(1) var<storage, read> ranges: array<vec2<u32>>;    // [tiles]
@group(0) @binding(2) var<storage, read> isect_ids: array<u32>;       // [m], tile-sorted
@group(0) @binding(3) var<storage, read> projected: array<Projected>; // [n]
@group(0) @binding(4) var<storage, read> colors: array<vec4<f32>>;    // [n]
// Planar outputs: rgb [h][w][3], then alpha [h][w], then depth [h][w].
@group(0) @binding(5) var<storage, read_write> out_image: array<f32>;
// Per pixel, for the backward pass: the list position after the last Gaussian composited,
// and the final transmittance (kept apart from alpha = 1 - T for precision at small T).
@group(0) @binding(6) var<storage, read_write> out_last: array<u32>;  // [h][w]
@group(0) @binding(7) var<storage, read_write> out_final_t: array<f32>; // [h][w]
