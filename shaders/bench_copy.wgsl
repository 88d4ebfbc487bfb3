// Storage-access probe for `splat bench`: every thread reads one f32 and writes one f32
// (`dst[i] = src[i]`), so the time per element is the adapter's cost of one storage load plus
// one store. Memory-bound kernels (Adam: five loads and four stores per element) are bounded
// by it. Not part of rendering.

@group(0) @binding(0) var<storage, read> src: array<f32>;       // [n]
@group(0) @binding(1) var<storage, read_write> dst: array<f32>; // [n]

@compute @workgroup_size(WG_SIZE)
fn bench_copy(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
              @builtin(local_invocation_index) lid: u32) {
    // The launch covers exactly n elements (n a multiple of WG_SIZE): no bounds test, which
    // would be one more instruction per element than a plain copy.
    let i = block_index(wid, nwg) * WG_SIZE + lid;
    dst[i] = src[i];
}
