// Sizes the intersection list from the scanned tile counts, without a readback: writes the
// intersection count (clamped to the buffer capacity), an overflow flag the host reads with
// the frame's outputs, and the indirect dispatch sizes of the passes over intersections
// (one thread each: WG_SIZE per workgroup; radix-sort blocks: SORT_BLOCK per workgroup).
// One thread.

// Keys per radix-sort workgroup (radix_sort.wgsl SORT_BLOCK; splat::constants::sort_block).
#if LONG_RUNS
const SORT_BLOCK_KEYS: u32 = 16384u;
#else
const SORT_BLOCK_KEYS: u32 = 4096u;
#endif

@group(0) @binding(0) var<uniform> params: IsectParams;
@group(0) @binding(1) var<storage, read> offsets: array<u32>;          // [n + 1]
// [0] intersections to process, [1] intersections wanted, [2] overflow flag.
@group(0) @binding(2) var<storage, read_write> isect_info: array<u32>; // [4]
// [0..3] grid for one thread per intersection, [4..7] grid for sort blocks.
@group(0) @binding(3) var<storage, read_write> dispatch: array<u32>;   // [8]

fn write_grid(at: u32, blocks: u32) {
    let x = min(blocks, params.max_wg_x);
    dispatch[at] = x;
    dispatch[at + 1u] = select(0u, (blocks + x - 1u) / max(x, 1u), blocks > 0u);
    dispatch[at + 2u] = 1u;
}

@compute @workgroup_size(1)
fn isect_args() {
    let total = offsets[params.n];
    let m = min(total, params.capacity);
    isect_info[0] = m;
    isect_info[1] = total;
    isect_info[2] = select(0u, 1u, total > params.capacity);
    write_grid(0u, (m + WG_SIZE - 1u) / WG_SIZE);
    write_grid(4u, (m + SORT_BLOCK_KEYS - 1u) / SORT_BLOCK_KEYS);
}
