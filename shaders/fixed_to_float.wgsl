// The backward's fixed-point gradient sums (fixed_point.wgsl) back to f32 for project_bwd
// and sh_bwd: one value per thread. Where the loss gradient held an inf or a NaN the sums mean
// nothing, and every value becomes NaN, as float atomics would have carried it.
// CPU twin: splat::fixed_point::fixed_to_f32.

#include fixed_point.wgsl

@group(0) @binding(0) var<storage, read> fixed: array<vec2<u32>>; // [len] (lo, hi) words
@group(0) @binding(1) var<storage, read> max_bits: array<u32>;    // [1] (grad_abs_max.wgsl)
@group(0) @binding(2) var<storage, read_write> out: array<f32>;   // [len]

@compute @workgroup_size(WG_SIZE)
fn fixed_to_float(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
                  @builtin(local_invocation_index) lid: u32) {
    let i = block_index(wid, nwg) * WG_SIZE + lid;
    if i >= arrayLength(&out) {
        return;
    }
    let bits = max_bits[0];
    if bits >= F32_INF_BITS {
        out[i] = bitcast<f32>(bits | F32_INF_BITS | 1u);
        return;
    }
    out[i] = fixed_to_f32(fixed[i], fixed_shift(bits));
}
