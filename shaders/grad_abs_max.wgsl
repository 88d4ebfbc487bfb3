// The largest |value| of a buffer, as f32 bits (the scale of the backward's fixed-point sums,
// fixed_point.wgsl): for non-negative floats the u32 order of the bits is the float order,
// so an integer atomicMax finds it, the same whatever the order (NaN bits order above inf,
// so a NaN anywhere shows). `max_bits` must be zero before the dispatch.
// CPU twin: splat::fixed_point::abs_max_bits.

@group(0) @binding(0) var<storage, read> values: array<f32>;              // [len]
@group(0) @binding(1) var<storage, read_write> max_bits: array<atomic<u32>>; // [1]

// Values per thread: one workgroup atomic per ABS_MAX_RUN values (splat::constants::ABS_MAX_RUN).
const ABS_MAX_RUN: u32 = 16u;

var<workgroup> wg_max: atomic<u32>;

@compute @workgroup_size(WG_SIZE)
fn grad_abs_max(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
                @builtin(local_invocation_index) lid: u32) {
    if lid == 0u {
        atomicStore(&wg_max, 0u);
    }
    workgroupBarrier();
    let start = block_index(wid, nwg) * WG_SIZE * ABS_MAX_RUN + lid;
    let len = arrayLength(&values);
    var m = 0u;
    for (var k = 0u; k < ABS_MAX_RUN; k++) {
        let i = start + k * WG_SIZE;
        if i < len {
            m = max(m, bitcast<u32>(abs(values[i])));
        }
    }
    atomicMax(&wg_max, m);
    workgroupBarrier();
    if lid == 0u {
        atomicMax(&max_bits[0], atomicLoad(&wg_max));
    }
}
