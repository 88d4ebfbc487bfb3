//! Rasterization constants shared by the WGSL kernels and the CPU reference.
//!
//! `shaders/common.wgsl` declares the same values; a test (`tests/shader_layouts.rs`) reads
//! them back from the shader with naga and checks that both sides agree.

/// Tile side in pixels (gsplat `tile_size`, INRIA `BLOCK_X/Y`).
pub const TILE_SIZE: u32 = 16;
/// Screen-space dilation added to the 2D covariance diagonal (gsplat `eps2d`, INRIA 0.3).
pub const EPS2D: f32 = 0.3;
/// Largest Gaussian extent in standard deviations of the tile footprint (INRIA, gsplat,
/// DESIGN.md); fainter Gaussians get less ([`crate::reference::footprint_extent`]).
pub const SIGMA_EXTENT: f32 = 3.0;
/// Bits of each footprint half-width packed into the projected Gaussian (two share a u32),
/// and the largest half-width in pixels that this holds.
pub const RADIUS_BITS: u32 = 16;
pub const RADIUS_MAX: u32 = (1 << RADIUS_BITS) - 1;
/// Near and far planes: Gaussians with camera z outside are culled (gsplat defaults).
pub const NEAR_PLANE: f32 = 0.01;
pub const FAR_PLANE: f32 = 1e10;
/// Alpha is clamped to this maximum (INRIA 3DGS `min(0.99f, ...)`, DESIGN.md).
pub const ALPHA_MAX: f32 = 0.99;
/// Contributions with alpha below this are skipped (INRIA, gsplat `ALPHA_THRESHOLD`).
pub const ALPHA_MIN: f32 = 1.0 / 255.0;
/// A pixel stops when its transmittance would fall to this value or below (INRIA, gsplat).
pub const TRANSMITTANCE_MIN: f32 = 1e-4;
/// Clamp of the projected offset `x/z` to `±(1 + this) * tan(fov/2)` beyond the image before
/// forming the EWA Jacobian (gsplat `persp_proj` 0.3 margin, INRIA 1.3 tan_fov).
pub const FOV_CLAMP_MARGIN: f32 = 0.3;
/// Lower bound on the eigenvalue discriminant when computing the radius (gsplat
/// `max(0.01f, b * b - det)`; INRIA uses 0.1).
pub const EIGEN_DISCRIMINANT_MIN: f32 = 0.01;
/// Threads per workgroup of the 1-D kernels, and the block size of the scan and the sort.
pub const WG_SIZE: u32 = 256;
/// Pixels each thread of the loss kernels (`shaders/loss_*.wgsl`) blurs along its pass's
/// direction, loading each input pixel of the run's 11-tap window once for all of them (on
/// lavapipe every storage load is a loop over the SIMD lanes; session 17).
pub const LOSS_RUN: u32 = 4;
/// Values each thread of `grad_abs_max.wgsl` reads: one workgroup atomic per this many.
pub const ABS_MAX_RUN: u32 = 16;
/// The rasterizer's output image (and the loss gradient w.r.t. it), planar in units of
/// `h * w` floats: rgb `[h][w][3]` in planes 0-2, alpha in plane 3, expected depth in plane 4.
pub const OUTPUT_PLANES: u32 = 5;
pub const ALPHA_PLANE: u32 = 3;
pub const DEPTH_PLANE: u32 = 4;
/// Key bits per radix-sort pass, and the bucket count that follows.
pub const RADIX_BITS: u32 = 4;
pub const RADIX_BUCKETS: u32 = 1 << RADIX_BITS;
/// Keys each thread of a radix-sort pass owns on a GPU, and threads per workgroup.
pub const SORT_KEYS_PER_THREAD: u32 = 16;
pub const SORT_THREADS: u32 = 256;
/// The same on a CPU adapter (`#if LONG_RUNS`): lavapipe runs each block's scan over its threads
/// through workgroup memory and its barriers as scalar loops and coroutine switches, which cost
/// more than the keys, so a block is fewer threads with longer runs (session 17: 256 threads of
/// 64 keys, 1.7-1.8x faster than 16; session 18: 64 threads of 256 keys).
pub const SORT_KEYS_PER_THREAD_CPU: u32 = 256;
pub const SORT_THREADS_CPU: u32 = 64;

/// Elements each thread of the prefix sum owns on a GPU (`shaders/prefix_sum.wgsl`).
pub const SCAN_RUN: u32 = 1;
/// Elements each thread owns on a CPU adapter (`#if LONG_RUNS`), for the reason of
/// [`SORT_KEYS_PER_THREAD_CPU`] (session 18).
pub const SCAN_RUN_CPU: u32 = 16;

/// Elements per workgroup block of the prefix sum (`SCAN_BLOCK` in `prefix_sum.wgsl`).
pub const fn scan_block(long_runs: bool) -> u32 {
    WG_SIZE * if long_runs { SCAN_RUN_CPU } else { SCAN_RUN }
}

/// Threads per workgroup of a radix-sort pass (`SORT_WG` in `radix_sort.wgsl`).
pub const fn sort_threads(long_runs: bool) -> u32 {
    if long_runs { SORT_THREADS_CPU } else { SORT_THREADS }
}

/// Keys per workgroup block of a radix-sort pass (`SORT_BLOCK` in `radix_sort.wgsl`).
pub const fn sort_block(long_runs: bool) -> u32 {
    sort_threads(long_runs) * if long_runs { SORT_KEYS_PER_THREAD_CPU } else { SORT_KEYS_PER_THREAD }
}
/// Depth key of a culled Gaussian: sorts after every positive float.
pub const CULLED_KEY: u32 = u32::MAX;
