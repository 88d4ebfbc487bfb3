//! Scatter-add of f32 values by index with float atomics (`shaders/scatter_add.wgsl`):
//! native `atomic<f32>` where the adapter has it, a compare-exchange loop elsewhere.

use crate::constants::WG_SIZE;
use crate::gpu::kernels::Kernels;
use crate::gpu::uniforms::LengthParams;
use crate::gpu::{buffers, GpuContext};

/// `target[indices[i]] += values[i]` on the GPU, standalone; returns `target` `[len]`,
/// starting from zeros. Uses whichever float-atomic variant `kernels` was built with.
pub fn scatter_add(ctx: &GpuContext, kernels: &Kernels, indices: &[u32], values: &[f32], len: usize) -> Vec<f32> {
    assert_eq!(indices.len(), values.len());
    assert!(indices.iter().all(|&i| (i as usize) < len), "index out of range");
    let d = &ctx.device;
    let n = indices.len() as u32;
    let params = buffers::uniform_init(d, "scatter_params", &LengthParams { n, pad: [0; 3] });
    let idx = buffers::storage_init(d, "scatter_indices", indices);
    let val = buffers::storage_init(d, "scatter_values", values);
    let target = buffers::storage(d, "scatter_target", len as u64 * 4);
    let bind = kernels.scatter_add.bind(d, &[&params, &idx, &val, &target]);
    kernels.scatter_add.run_once(ctx, &bind, n.div_ceil(WG_SIZE));
    buffers::read_buffer(ctx, &target, len)
}
