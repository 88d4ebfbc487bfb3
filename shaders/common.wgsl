// Shared declarations, prepended to every kernel in this folder by splat::gpu::kernels.
// Each constant mirrors splat/src/constants.rs; a naga test checks that both agree.

// Tile side in pixels (gsplat tile_size, INRIA BLOCK_X/Y).
const TILE_SIZE: u32 = 16u;
// Screen-space dilation of the 2D covariance (gsplat eps2d, INRIA 0.3).
const EPS2D: f32 = 0.3;
// Largest Gaussian footprint in standard deviations (INRIA, gsplat; DESIGN.md); fainter
// Gaussians get less (projected_extent).
const SIGMA_EXTENT: f32 = 3.0;
// Near/far culling planes on camera z (gsplat defaults).
const NEAR_PLANE: f32 = 0.01;
const FAR_PLANE: f32 = 1e10;
// Alpha clamp (INRIA min(0.99f, ...), DESIGN.md).
const ALPHA_MAX: f32 = 0.99;
// Skip contributions below this alpha (INRIA, gsplat ALPHA_THRESHOLD = 1/255).
const ALPHA_MIN: f32 = 1.0 / 255.0;
// Stop a pixel when its transmittance would fall to this or below (INRIA, gsplat).
const TRANSMITTANCE_MIN: f32 = 1e-4;
// Floor of the eigenvalue discriminant in the radius (gsplat max(0.01f, b*b - det)).
const EIGEN_DISCRIMINANT_MIN: f32 = 0.01;
// Threads per workgroup of the 1-D kernels; the scan and sort block size.
const WG_SIZE: u32 = 256u;
// Pixels each loss-kernel thread blurs along its pass's direction (loss_*.wgsl): each input
// pixel of the run's window is then loaded once for all of them.
const LOSS_RUN: u32 = 4u;
// The rasterizer's output image, planar in units of h * w floats: rgb [h][w][3] in planes
// 0-2, alpha in plane 3, expected depth in plane 4 (the loss gradient has the same layout).
const OUTPUT_PLANES: u32 = 5u;
const ALPHA_PLANE: u32 = 3u;
const DEPTH_PLANE: u32 = 4u;
// Key bits consumed per radix-sort pass and the resulting bucket count.
const RADIX_BITS: u32 = 4u;
const RADIX_BUCKETS: u32 = 16u;
// Depth key of a culled Gaussian: sorts after every positive float.
const CULLED_KEY: u32 = 0xffffffffu;

// Per-frame camera, mirrored by splat::render::CameraUniform (128 bytes).
struct Camera {
    // World-to-camera, column-major (OpenCV axes).
    w2c: mat4x4<f32>,
    focal: vec2<f32>,
    principal: vec2<f32>,
    img_size: vec2<u32>,
    tile_count: vec2<u32>,
    // Camera centre in world coordinates (SH view directions).
    centre: vec3<f32>,
    sh_degree: u32,
    background: vec3<f32>,
    num_gaussians: u32,
    // |x / z| and |y / z| beyond which the EWA Jacobian is clamped (positive, negative side):
    // the field of view widened by gsplat's persp_proj margin (splat::gpu::uniforms::fov_clamp,
    // splat::constants::FOV_CLAMP_MARGIN), the whole image's also when this camera renders one
    // band of it.
    fov_lim_pos: vec2<f32>,
    fov_lim_neg: vec2<f32>,
}

// A length, for kernels over one array (splat::gpu::uniforms::LengthParams).
struct LengthParams {
    n: u32,
    pad0: u32,
    pad1: u32,
    pad2: u32,
}

// Sizes of the intersection list, mirrored by splat::gpu::uniforms::IsectParams.
struct IsectParams {
    // Number of Gaussians (the tile-count scan has n + 1 entries; entry n is the total).
    n: u32,
    // Slots in the intersection buffers.
    capacity: u32,
    // Workgroups per row of a folded 2-D dispatch (splat::gpu::MAX_WORKGROUPS_PER_DIM).
    max_wg_x: u32,
    pad: u32,
}

// Parameters of the loss kernels (loss_*.wgsl), mirrored by splat::fit::loss::LossParams
// (80 bytes).
struct LossParams {
    width: u32,
    height: u32,
    // Workgroups of the vertical passes (loss_ssim's partial sums in `group_sums`).
    num_groups: u32,
    // 1 when a target depth buffer is bound.
    has_depth: u32,
    w_l1: f32,
    w_ssim: f32,
    lambda_depth: f32,
    // 1 / (3 h w): mean over pixels and channels.
    inv_rgb_count: f32,
    // Normalised 1-D Gaussian window, taps 0..2R (tap 11 unused).
    window: array<vec4<f32>, 3>,
}

// The five SSIM moments x, y, x^2, y^2, x*y of a pixel's colour channels, raw or blurred
// (loss_blur_h.wgsl, loss_ssim.wgsl).
struct Moments {
    x: vec3<f32>,
    y: vec3<f32>,
    xx: vec3<f32>,
    yy: vec3<f32>,
    xy: vec3<f32>,
}

// `m + t v`: one tap of a blur of the moments.
fn moments_add(m: Moments, t: f32, v: Moments) -> Moments {
    return Moments(m.x + t * v.x, m.y + t * v.y, m.xx + t * v.xx, m.yy + t * v.yy, m.xy + t * v.xy);
}

// The three scaled SSIM partials of a pixel's colour channels, w.r.t. mu_x, E[x^2] and E[xy],
// raw or blurred (loss_ssim.wgsl writes them; loss_grad_blur_h.wgsl, loss_grad.wgsl blur them).
struct Partials {
    mu: vec3<f32>,
    exx: vec3<f32>,
    exy: vec3<f32>,
}

// `p + t v`: one tap of a blur of the partials.
fn partials_add(p: Partials, t: f32, v: Partials) -> Partials {
    return Partials(p.mu + t * v.mu, p.exx + t * v.exx, p.exy + t * v.exy);
}

// One projected Gaussian (32 bytes), written by project.wgsl.
struct Projected {
    xy: vec2<f32>,
    // Camera z.
    depth: f32,
    opacity: f32,
    // Inverse of the dilated 2D covariance [[a, b], [b, c]] as (a, b, c).
    conic: vec3<f32>,
    // Footprint half-widths in whole pixels, x in the low RADIUS_BITS bits and y above;
    // 0 means culled (project.wgsl).
    radii: u32,
}

// Bits of each packed footprint half-width in Projected.radii.
const RADIUS_BITS: u32 = 16u;
const RADIUS_MAX: u32 = (1u << RADIUS_BITS) - 1u;

// Footprint half-widths (x, y) in pixels of a projected Gaussian.
fn projected_radii(p: Projected) -> vec2<f32> {
    return vec2<f32>(f32(p.radii & RADIUS_MAX), f32(p.radii >> RADIUS_BITS));
}

// Standard deviations of a Gaussian of peak opacity `opacity` within which its alpha reaches
// ALPHA_MIN (gsplat's opacity-aware bounding box, StopThePop arXiv 2402.00525 B.2), at most
// SIGMA_EXTENT: beyond it every pixel's alpha falls below ALPHA_MIN and is skipped anyway.
fn projected_extent(opacity: f32) -> f32 {
    return min(SIGMA_EXTENT, sqrt(2.0 * log(max(opacity / ALPHA_MIN, 1.0))));
}

// Linear workgroup index of a 2-D dispatch (dispatches wider than 65535 workgroups fold
// into y; see splat::gpu::grid).
fn block_index(wid: vec3<u32>, nwg: vec3<u32>) -> u32 {
    return wid.x + wid.y * nwg.x;
}

// Tile rectangle [min.xy, max.zw) touched by a Gaussian at `xy` with half-widths `radii`
// (gsplat isect_tiles).
fn tile_rect(xy: vec2<f32>, radii: vec2<f32>, tiles: vec2<u32>) -> vec4<u32> {
    let ts = f32(TILE_SIZE);
    let tmax = vec2<f32>(tiles);
    let lo = clamp(floor((xy - radii) / ts), vec2<f32>(0.0), tmax);
    let hi = clamp(ceil((xy + radii) / ts), vec2<f32>(0.0), tmax);
    return vec4<u32>(vec2<u32>(lo), vec2<u32>(hi));
}

// Real SH basis constants (INRIA sh_utils.py), for sh.wgsl and sh_bwd.wgsl.
const SH_C0: f32 = 0.28209479177387814;
const SH_C1: f32 = 0.4886025119029199;
const SH_C2_0: f32 = 1.0925484305920792;
const SH_C2_1: f32 = -1.0925484305920792;
const SH_C2_2: f32 = 0.31539156525252005;
const SH_C2_3: f32 = -1.0925484305920792;
const SH_C2_4: f32 = 0.5462742152960396;
const SH_C3_0: f32 = -0.5900435899266435;
const SH_C3_1: f32 = 2.890611442640554;
const SH_C3_2: f32 = -0.4570457994644658;
const SH_C3_3: f32 = 0.3731763325901154;
const SH_C3_4: f32 = -0.4570457994644658;
const SH_C3_5: f32 = 1.445305721320277;
const SH_C3_6: f32 = -0.5900435899266435;

// Rotation matrix (columns) of a unit (w, x, y, z) quaternion.
fn unit_quat_to_mat(q: vec4<f32>) -> mat3x3<f32> {
    let w = q.x;
    let x = q.y;
    let y = q.z;
    let z = q.w;
    return mat3x3<f32>(
        vec3<f32>(1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y + w * z), 2.0 * (x * z - w * y)),
        vec3<f32>(2.0 * (x * y - w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z + w * x)),
        vec3<f32>(2.0 * (x * z + w * y), 2.0 * (y * z - w * x), 1.0 - 2.0 * (x * x + y * y)),
    );
}
