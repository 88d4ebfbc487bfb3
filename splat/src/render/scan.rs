//! Multi-level exclusive prefix sum over a u32 buffer (`shaders/prefix_sum.wgsl`).
//!
//! Level k scans blocks of its data in place ([`crate::gpu::kernels::ShaderFeatures::scan_block`]
//! elements each) and writes block totals into level k+1's data; the top level fits one block.
//! Offsets are then added back top-down.

use crate::gpu::buffers;
use crate::gpu::kernels::Kernels;
use crate::gpu::uniforms::LengthParams;

struct Level {
    n: u32,
    bind_group: wgpu::BindGroup,
    // Kept alive for the bind group.
    _params: wgpu::Buffer,
}

/// A prefix sum planned for one buffer and a fixed length.
pub struct ScanPlan {
    /// Elements per workgroup block.
    block: u32,
    levels: Vec<Level>,
    _sums: Vec<wgpu::Buffer>,
}

impl ScanPlan {
    /// Plans an exclusive scan of the first `n` u32 of `data`, in place.
    pub fn new(device: &wgpu::Device, kernels: &Kernels, data: &wgpu::Buffer, n: u32) -> Self {
        let block = kernels.features.scan_block();
        let mut levels = Vec::new();
        let mut sums = Vec::new();
        let mut len = n;
        loop {
            let blocks = len.div_ceil(block).max(1);
            let sum_buf = buffers::storage(device, "scan_block_sums", blocks as u64 * 4);
            let params = buffers::uniform_init(device, "scan_params", &LengthParams { n: len, pad: [0; 3] });
            let level_data = sums.last().unwrap_or(data);
            let bind_group = kernels.scan_blocks.bind(device, &[&params, level_data, &sum_buf]);
            levels.push(Level { n: len, bind_group, _params: params });
            sums.push(sum_buf);
            if blocks == 1 {
                break;
            }
            len = blocks;
        }
        ScanPlan { block, levels, _sums: sums }
    }

    /// Records the scan into a compute pass.
    pub fn encode(&self, kernels: &Kernels, pass: &mut wgpu::ComputePass<'_>) {
        pass.set_pipeline(&kernels.scan_blocks.pipeline);
        for level in &self.levels {
            let (x, y) = crate::gpu::grid(level.n.div_ceil(self.block).max(1));
            pass.set_bind_group(0, &level.bind_group, &[]);
            pass.dispatch_workgroups(x, y, 1);
        }
        pass.set_pipeline(&kernels.add_block_offsets.pipeline);
        for level in self.levels.iter().rev().skip(1) {
            let (x, y) = crate::gpu::grid(level.n.div_ceil(self.block).max(1));
            pass.set_bind_group(0, &level.bind_group, &[]);
            pass.dispatch_workgroups(x, y, 1);
        }
    }
}

/// Exclusive prefix sum of `data` on the GPU, standalone (for the tests).
pub fn exclusive_scan(ctx: &crate::gpu::GpuContext, kernels: &Kernels, data: &[u32]) -> Vec<u32> {
    let d = &ctx.device;
    let buf = buffers::storage_init(d, "scan_data", data);
    let plan = ScanPlan::new(d, kernels, &buf, data.len() as u32);
    let mut encoder = d.create_command_encoder(&Default::default());
    {
        let mut pass = encoder.begin_compute_pass(&Default::default());
        plan.encode(kernels, &mut pass);
    }
    ctx.queue.submit([encoder.finish()]);
    buffers::read_buffer(ctx, &buf, data.len())
}
