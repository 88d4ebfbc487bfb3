// Exclusive prefix sum of u32 in blocks of SCAN_BLOCK (a run of SCAN_RUN elements per thread,
// summed serially, then a Hillis-Steele scan of the runs' totals in workgroup memory).
// `scan_blocks` scans each block in place and writes the block totals; the host scans the
// totals with the same kernel (recursively) and `add_block_offsets` adds them back.
// CPU twin: an exclusive running sum (splat::render::scan tests).

@group(0) @binding(0) var<uniform> params: LengthParams;
@group(0) @binding(1) var<storage, read_write> data: array<u32>;       // [n]
@group(0) @binding(2) var<storage, read_write> block_sums: array<u32>; // [ceil(n / SCAN_BLOCK)]

// Elements per thread (splat::constants::SCAN_RUN, SCAN_RUN_CPU): one on a GPU, where
// neighbouring threads then read neighbouring words; a run on CPU adapters, where each block's
// workgroup-memory scan and its barriers cost more than the elements (session 18).
#if LONG_RUNS
const SCAN_RUN: u32 = 16u;
#else
const SCAN_RUN: u32 = 1u;
#endif
const SCAN_BLOCK: u32 = WG_SIZE * SCAN_RUN;

var<workgroup> temp: array<u32, WG_SIZE>;

@compute @workgroup_size(WG_SIZE)
fn scan_blocks(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
               @builtin(local_invocation_index) lid: u32) {
    let block = block_index(wid, nwg);
    let start = block * SCAN_BLOCK + lid * SCAN_RUN;
    let end = min(start + SCAN_RUN, params.n);
    var run_total = 0u;
    for (var i = start; i < end; i++) {
        run_total += data[i];
    }
    temp[lid] = run_total;
    workgroupBarrier();
    for (var offset = 1u; offset < WG_SIZE; offset = offset * 2u) {
        var t = temp[lid];
        if lid >= offset {
            t = t + temp[lid - offset];
        }
        workgroupBarrier();
        temp[lid] = t;
        workgroupBarrier();
    }
    // The runs before this one, then this run's elements before each.
    var running = temp[lid] - run_total;
    for (var i = start; i < end; i++) {
        let v = data[i];
        data[i] = running;
        running += v;
    }
    // Blocks past the end exist only when a wide dispatch folds into y.
    if lid == WG_SIZE - 1u && block * SCAN_BLOCK < params.n {
        block_sums[block] = temp[lid];
    }
}

@compute @workgroup_size(WG_SIZE)
fn add_block_offsets(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
                     @builtin(local_invocation_index) lid: u32) {
    let block = block_index(wid, nwg);
    let start = block * SCAN_BLOCK + lid * SCAN_RUN;
    let end = min(start + SCAN_RUN, params.n);
    if start >= end {
        return;
    }
    let offset = block_sums[block];
    for (var i = start; i < end; i++) {
        data[i] += offset;
    }
}
