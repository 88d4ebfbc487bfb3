// One pass of a stable LSD radix sort of (u32 key, u32 value) pairs on RADIX_BITS key bits.
// A workgroup owns a block of SORT_BLOCK keys; thread t owns the KEYS_PER_THREAD consecutive
// keys at t * KEYS_PER_THREAD of the block (a CPU-friendly layout: serial per thread, no
// per-key barrier). `sort_histogram` counts digits per block into a digit-major table (and
// keeps each thread's own counts for the scatter, which then need not read its keys twice),
// the host scans it (prefix_sum.wgsl), and `sort_scatter` gives each key its block's offset
// for its digit plus the count of equal digits before it in block order (threads before it,
// then keys before it in its own run), which makes every pass stable.
// The key count is read from a buffer so a pass can run over a GPU-computed length.
// CPU twin: a stable sort by key (splat::render::sort tests).

struct SortParams {
    // Bit offset of this pass's digit.
    shift: u32,
    pad0: u32,
    pad1: u32,
    pad2: u32,
}

@group(0) @binding(0) var<uniform> params: SortParams;
@group(0) @binding(1) var<storage, read> key_count: array<u32>;     // [1] number of keys
@group(0) @binding(2) var<storage, read> keys_in: array<u32>;       // [n]
@group(0) @binding(3) var<storage, read> values_in: array<u32>;     // [n]
@group(0) @binding(4) var<storage, read_write> hist: array<u32>;    // [RADIX_BUCKETS][blocks]
@group(0) @binding(5) var<storage, read_write> keys_out: array<u32>;   // [n]
@group(0) @binding(6) var<storage, read_write> values_out: array<u32>; // [n]
// Each thread's digit counts (Counters, packed), [blocks][SORT_WG][2].
@group(0) @binding(7) var<storage, read_write> thread_counts: array<vec4<u32>>;

// Keys per thread, threads per workgroup, and keys per workgroup block
// (splat::constants::SORT_KEYS_PER_THREAD, SORT_THREADS; their _CPU twins on CPU adapters,
// where the scan over a block's threads in workgroup memory and its barriers cost more than
// the keys, so a block is fewer threads with longer runs).
#if LONG_RUNS
const KEYS_PER_THREAD: u32 = 256u;
const SORT_WG: u32 = 64u;
#else
const KEYS_PER_THREAD: u32 = 16u;
const SORT_WG: u32 = 256u;
#endif
const SORT_BLOCK: u32 = SORT_WG * KEYS_PER_THREAD;
// Per-thread digit counts fit 16 bits, so two digits share a u32 and 16 digits two vec4s.
const HALF_BITS: u32 = 16u;
const HALF_MASK: u32 = 0xffffu;

var<workgroup> wg_hist: array<atomic<u32>, RADIX_BUCKETS>;
var<workgroup> wg_lo: array<vec4<u32>, SORT_WG>; // digits 0..7, two per component
var<workgroup> wg_hi: array<vec4<u32>, SORT_WG>; // digits 8..15
var<workgroup> wg_offsets: array<u32, RADIX_BUCKETS>;

fn num_blocks(n: u32) -> u32 {
    return (n + SORT_BLOCK - 1u) / SORT_BLOCK;
}

fn digit_of(key: u32) -> u32 {
    return (key >> params.shift) & (RADIX_BUCKETS - 1u);
}

// Per-thread digit counters live in registers as 16 half-words of two vec4s; updating one by
// vector compare-and-select avoids dynamically indexed private arrays (slow on CPU drivers).
struct Counters {
    lo: vec4<u32>,
    hi: vec4<u32>,
}

const LANES_LO = vec4<u32>(0u, 1u, 2u, 3u);
const LANES_HI = vec4<u32>(4u, 5u, 6u, 7u);

fn bump(c: ptr<function, Counters>, d: u32) {
    let word = vec4<u32>(d / 2u);
    let inc = vec4<u32>(1u << (HALF_BITS * (d % 2u)));
    (*c).lo += select(vec4<u32>(0u), inc, word == LANES_LO);
    (*c).hi += select(vec4<u32>(0u), inc, word == LANES_HI);
}

fn counter(c: Counters, d: u32) -> u32 {
    let word = d / 2u;
    let lo = dot(c.lo, select(vec4<u32>(0u), vec4<u32>(1u), vec4<u32>(word) == LANES_LO));
    let hi = dot(c.hi, select(vec4<u32>(0u), vec4<u32>(1u), vec4<u32>(word) == LANES_HI));
    return ((lo + hi) >> (HALF_BITS * (d % 2u))) & HALF_MASK;
}

fn count_run(start: u32, end: u32) -> Counters {
    var c = Counters(vec4<u32>(0u), vec4<u32>(0u));
    for (var i = start; i < end; i++) {
        bump(&c, digit_of(keys_in[i]));
    }
    return c;
}

@compute @workgroup_size(SORT_WG)
fn sort_histogram(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
                  @builtin(local_invocation_index) lid: u32) {
    let block = block_index(wid, nwg);
    let n = key_count[0];
    if lid < RADIX_BUCKETS {
        atomicStore(&wg_hist[lid], 0u);
    }
    workgroupBarrier();
    let start = block * SORT_BLOCK + lid * KEYS_PER_THREAD;
    let c = count_run(start, min(start + KEYS_PER_THREAD, n));
    let slot = 2u * (block * SORT_WG + lid);
    thread_counts[slot] = c.lo;
    thread_counts[slot + 1u] = c.hi;
    for (var d = 0u; d < RADIX_BUCKETS; d++) {
        let k = counter(c, d);
        if k > 0u {
            atomicAdd(&wg_hist[d], k);
        }
    }
    workgroupBarrier();
    let nb = num_blocks(n);
    if lid < RADIX_BUCKETS && block < nb {
        hist[lid * nb + block] = atomicLoad(&wg_hist[lid]);
    }
}

@compute @workgroup_size(SORT_WG)
fn sort_scatter(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
                @builtin(local_invocation_index) lid: u32) {
    let block = block_index(wid, nwg);
    let n = key_count[0];
    let nb = num_blocks(n);
    let start = block * SORT_BLOCK + lid * KEYS_PER_THREAD;
    let end = min(start + KEYS_PER_THREAD, n);
    if lid < RADIX_BUCKETS && block < nb {
        wg_offsets[lid] = hist[lid * nb + block];
    }

    // Inclusive scan over threads of the packed counts (Hillis-Steele); halves never carry
    // into each other since a block holds SORT_BLOCK < 2^16 keys.
    let slot = 2u * (block * SORT_WG + lid);
    let own = Counters(thread_counts[slot], thread_counts[slot + 1u]);
    wg_lo[lid] = own.lo;
    wg_hi[lid] = own.hi;
    workgroupBarrier();
    for (var offset = 1u; offset < SORT_WG; offset = offset * 2u) {
        var lo = wg_lo[lid];
        var hi = wg_hi[lid];
        if lid >= offset {
            lo += wg_lo[lid - offset];
            hi += wg_hi[lid - offset];
        }
        workgroupBarrier();
        wg_lo[lid] = lo;
        wg_hi[lid] = hi;
        workgroupBarrier();
    }
    // Equal digits in earlier threads' runs, then in this run so far.
    var seen = Counters(wg_lo[lid] - own.lo, wg_hi[lid] - own.hi);
    for (var i = start; i < end; i++) {
        let key = keys_in[i];
        let d = digit_of(key);
        let dest = wg_offsets[d] + counter(seen, d);
        bump(&seen, d);
        keys_out[dest] = key;
        values_out[dest] = values_in[i];
    }
}
