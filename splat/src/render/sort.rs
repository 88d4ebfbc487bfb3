//! Stable LSD radix sort of (u32 key, u32 value) pairs on the GPU (`shaders/radix_sort.wgsl`),
//! `RADIX_BITS` bits per pass, ping-ponging between two buffer pairs.

use crate::constants::{RADIX_BITS, RADIX_BUCKETS};
use crate::gpu::buffers;
use crate::gpu::kernels::Kernels;
use crate::gpu::uniforms::SortParams;

/// Bytes of one thread's digit counts kept from the histogram for the scatter: the
/// `RADIX_BUCKETS` 16-bit counts as two `vec4<u32>` (`Counters` in `radix_sort.wgsl`).
const THREAD_COUNTS_BYTES: u64 = RADIX_BUCKETS as u64 * 2;

/// How many workgroups a sort pass launches.
pub enum SortDispatch<'a> {
    /// Enough blocks for the full capacity (blocks past the live count do nothing).
    Capacity,
    /// An indirect-dispatch buffer written on the GPU: x, y, z at the byte offset.
    Indirect(&'a wgpu::Buffer, u64),
}

/// A radix sort planned for fixed buffers, capacity and key width.
pub struct SortPlan {
    capacity: u32,
    /// Keys per workgroup block ([`crate::gpu::kernels::ShaderFeatures::sort_block`]).
    sort_block: u32,
    passes: Vec<wgpu::BindGroup>,
    scan: super::scan::ScanPlan,
    _params: Vec<wgpu::Buffer>,
    _hist: wgpu::Buffer,
    _thread_counts: wgpu::Buffer,
}

/// Number of passes needed for keys of `bits` significant bits.
pub fn passes_for_bits(bits: u32) -> u32 {
    bits.div_ceil(RADIX_BITS)
}

impl SortPlan {
    /// Sorts the first `key_count[0]` pairs of `(keys[0], values[0])` by the low `bits` bits
    /// of the key. The result lands in pair [`Self::result_index`]; the other pair is scratch.
    /// `key_count` is a storage binding whose first u32 is the live count (≤ `capacity`).
    pub fn new(
        device: &wgpu::Device,
        kernels: &Kernels,
        keys: [&wgpu::Buffer; 2],
        values: [&wgpu::Buffer; 2],
        key_count: wgpu::BufferBinding<'_>,
        capacity: u32,
        bits: u32,
    ) -> Self {
        let sort_block = kernels.features.sort_block();
        let blocks = capacity.div_ceil(sort_block).max(1);
        let hist_len = RADIX_BUCKETS * blocks;
        let hist = buffers::storage(device, "sort_hist", hist_len as u64 * 4);
        let scan = super::scan::ScanPlan::new(device, kernels, &hist, hist_len);
        let threads = kernels.features.sort_threads() as u64;
        let thread_counts = buffers::storage(device, "sort_thread_counts", blocks as u64 * threads * THREAD_COUNTS_BYTES);
        let mut params = Vec::new();
        let mut passes = Vec::new();
        for p in 0..passes_for_bits(bits) {
            let src = (p % 2) as usize;
            let dst = 1 - src;
            let buf = buffers::uniform_init(device, "sort_params", &SortParams { shift: p * RADIX_BITS, pad: [0; 3] });
            let resources = [
                buf.as_entire_binding(),
                wgpu::BindingResource::Buffer(key_count.clone()),
                keys[src].as_entire_binding(),
                values[src].as_entire_binding(),
                hist.as_entire_binding(),
                keys[dst].as_entire_binding(),
                values[dst].as_entire_binding(),
                thread_counts.as_entire_binding(),
            ];
            passes.push(kernels.sort_histogram.bind_resources(device, &resources));
            params.push(buf);
        }
        SortPlan { capacity, sort_block, passes, scan, _params: params, _hist: hist, _thread_counts: thread_counts }
    }

    /// Which of the two buffer pairs holds the sorted result.
    pub fn result_index(&self) -> usize {
        self.passes.len() % 2
    }

    /// Records all passes into a compute pass.
    pub fn encode(&self, kernels: &Kernels, pass: &mut wgpu::ComputePass<'_>, dispatch: &SortDispatch<'_>) {
        let launch = |pass: &mut wgpu::ComputePass<'_>| match dispatch {
            SortDispatch::Capacity => {
                let (x, y) = crate::gpu::grid(self.capacity.div_ceil(self.sort_block).max(1));
                pass.dispatch_workgroups(x, y, 1);
            }
            SortDispatch::Indirect(args, offset) => pass.dispatch_workgroups_indirect(args, *offset),
        };
        for bind_group in &self.passes {
            pass.set_pipeline(&kernels.sort_histogram.pipeline);
            pass.set_bind_group(0, bind_group, &[]);
            launch(pass);
            self.scan.encode(kernels, pass);
            pass.set_pipeline(&kernels.sort_scatter.pipeline);
            pass.set_bind_group(0, bind_group, &[]);
            launch(pass);
        }
    }
}

/// Sorts `(keys, values)` by the low `bits` bits of the keys on the GPU, standalone (used by
/// the tests that check the sort against a CPU stable sort).
pub fn sort_pairs(ctx: &crate::gpu::GpuContext, kernels: &Kernels, keys: &[u32], values: &[u32], bits: u32) -> (Vec<u32>, Vec<u32>) {
    assert_eq!(keys.len(), values.len());
    let d = &ctx.device;
    let n = keys.len() as u32;
    let k = [buffers::storage_init(d, "keys", keys), buffers::storage(d, "keys_b", n as u64 * 4)];
    let v = [buffers::storage_init(d, "values", values), buffers::storage(d, "values_b", n as u64 * 4)];
    let count = buffers::storage_init(d, "count", &[n]);
    let plan = SortPlan::new(d, kernels, [&k[0], &k[1]], [&v[0], &v[1]], count.as_entire_buffer_binding(), n, bits);
    let mut encoder = d.create_command_encoder(&Default::default());
    {
        let mut pass = encoder.begin_compute_pass(&Default::default());
        plan.encode(kernels, &mut pass, &SortDispatch::Capacity);
    }
    ctx.queue.submit([encoder.finish()]);
    let r = plan.result_index();
    (buffers::read_buffer(ctx, &k[r], n as usize), buffers::read_buffer(ctx, &v[r], n as usize))
}
