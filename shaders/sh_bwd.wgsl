// Backward of sh.wgsl (gsplat sh_coeffs_to_color_fast_vjp): colour gradients become SH
// coefficient gradients and, through the view direction, an addition to the mean's gradient
// (run after project_bwd.wgsl, which writes v_means). One thread per Gaussian.
// The camera centre's share of that direction gradient is not propagated (the pose gradient
// covers projection only). CPU twin: finite differences of splat::reference::render.

@group(0) @binding(0) var<uniform> camera: Camera;
@group(0) @binding(1) var<storage, read> means: array<f32>;    // [n][3]
@group(0) @binding(2) var<storage, read> sh_dc: array<f32>;    // [n][3]
// The SH rest coefficients by band (bindings 3-5), their readers and BAND*_FIRST:
#include sh_bands.wgsl
@group(0) @binding(6) var<storage, read> v_projected: array<f32>; // [n][10], colour at 6..8
@group(0) @binding(7) var<storage, read_write> v_sh_dc: array<f32>;    // [n][3]
@group(0) @binding(8) var<storage, read_write> v_sh_band1: array<f32>; // [n][3][3]
@group(0) @binding(9) var<storage, read_write> v_sh_band2: array<f32>; // [n][5][3]
@group(0) @binding(10) var<storage, read_write> v_sh_band3: array<f32>; // [n][7][3]
@group(0) @binding(11) var<storage, read_write> v_means: array<f32>;   // [n][3], added to

// The stores of the bands' gradients, as sh_bands.wgsl reads the bands.
fn store_v_band1(i: u32, k: u32, v: vec3<f32>) {
    let j = 3u * (3u * i + k);
    v_sh_band1[j] = v.x;
    v_sh_band1[j + 1u] = v.y;
    v_sh_band1[j + 2u] = v.z;
}

fn store_v_band2(i: u32, k: u32, v: vec3<f32>) {
    let j = 3u * (5u * i + k);
    v_sh_band2[j] = v.x;
    v_sh_band2[j + 1u] = v.y;
    v_sh_band2[j + 2u] = v.z;
}

fn store_v_band3(i: u32, k: u32, v: vec3<f32>) {
    let j = 3u * (7u * i + k);
    v_sh_band3[j] = v.x;
    v_sh_band3[j + 1u] = v.y;
    v_sh_band3[j + 2u] = v.z;
}

const V_STRIDE: u32 = 10u;
const MAX_REST: u32 = 15u;

@compute @workgroup_size(WG_SIZE)
fn sh_bwd(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
          @builtin(local_invocation_index) lid: u32) {
    let i = block_index(wid, nwg) * WG_SIZE + lid;
    if i >= camera.num_gaussians {
        return;
    }
    let deg = camera.sh_degree;
    let mean = vec3<f32>(means[3u * i], means[3u * i + 1u], means[3u * i + 2u]);
    let offset = mean - camera.centre;
    let dist = length(offset);
    let d = offset / dist;
    let x = d.x;
    let y = d.y;
    let z = d.z;
    let xx = x * x;
    let yy = y * y;
    let zz = z * z;

    // Basis values and their gradients w.r.t. the direction (INRIA's sign convention).
    var basis: array<f32, MAX_REST>;
    var grad: array<vec3<f32>, MAX_REST>;
    if deg > 0u {
        basis[0] = -SH_C1 * y;  grad[0] = vec3<f32>(0.0, -SH_C1, 0.0);
        basis[1] = SH_C1 * z;   grad[1] = vec3<f32>(0.0, 0.0, SH_C1);
        basis[2] = -SH_C1 * x;  grad[2] = vec3<f32>(-SH_C1, 0.0, 0.0);
    }
    if deg > 1u {
        basis[3] = SH_C2_0 * x * y;              grad[3] = SH_C2_0 * vec3<f32>(y, x, 0.0);
        basis[4] = SH_C2_1 * y * z;              grad[4] = SH_C2_1 * vec3<f32>(0.0, z, y);
        basis[5] = SH_C2_2 * (2.0 * zz - xx - yy); grad[5] = SH_C2_2 * vec3<f32>(-2.0 * x, -2.0 * y, 4.0 * z);
        basis[6] = SH_C2_3 * x * z;              grad[6] = SH_C2_3 * vec3<f32>(z, 0.0, x);
        basis[7] = SH_C2_4 * (xx - yy);          grad[7] = SH_C2_4 * vec3<f32>(2.0 * x, -2.0 * y, 0.0);
    }
    if deg > 2u {
        basis[8] = SH_C3_0 * y * (3.0 * xx - yy);
        grad[8] = SH_C3_0 * vec3<f32>(6.0 * x * y, 3.0 * xx - 3.0 * yy, 0.0);
        basis[9] = SH_C3_1 * x * y * z;
        grad[9] = SH_C3_1 * vec3<f32>(y * z, x * z, x * y);
        basis[10] = SH_C3_2 * y * (4.0 * zz - xx - yy);
        grad[10] = SH_C3_2 * vec3<f32>(-2.0 * x * y, 4.0 * zz - xx - 3.0 * yy, 8.0 * y * z);
        basis[11] = SH_C3_3 * z * (2.0 * zz - 3.0 * xx - 3.0 * yy);
        grad[11] = SH_C3_3 * vec3<f32>(-6.0 * x * z, -6.0 * y * z, 6.0 * zz - 3.0 * xx - 3.0 * yy);
        basis[12] = SH_C3_4 * x * (4.0 * zz - xx - yy);
        grad[12] = SH_C3_4 * vec3<f32>(4.0 * zz - 3.0 * xx - yy, -2.0 * x * y, 8.0 * x * z);
        basis[13] = SH_C3_5 * z * (xx - yy);
        grad[13] = SH_C3_5 * vec3<f32>(2.0 * x * z, -2.0 * y * z, xx - yy);
        basis[14] = SH_C3_6 * x * (xx - 3.0 * yy);
        grad[14] = SH_C3_6 * vec3<f32>(3.0 * xx - 3.0 * yy, -6.0 * x * y, 0.0);
    }

    // Colour before the clamp at 0 (sh.wgsl): the clamp passes no gradient.
    let dc = vec3<f32>(sh_dc[3u * i], sh_dc[3u * i + 1u], sh_dc[3u * i + 2u]);
    var raw = SH_C0 * dc + vec3<f32>(0.5);
    if deg > 0u {
        for (var k = 0u; k < 3u; k++) {
            raw += basis[k] * band1(i, k);
        }
    }
    if deg > 1u {
        for (var k = 0u; k < 5u; k++) {
            raw += basis[BAND2_FIRST + k] * band2(i, k);
        }
    }
    if deg > 2u {
        for (var k = 0u; k < 7u; k++) {
            raw += basis[BAND3_FIRST + k] * band3(i, k);
        }
    }
    let vp = i * V_STRIDE;
    let v_color = select(vec3<f32>(0.0), vec3<f32>(v_projected[vp + 6u], v_projected[vp + 7u], v_projected[vp + 8u]),
                         raw > vec3<f32>(0.0));

    v_sh_dc[3u * i] = SH_C0 * v_color.x;
    v_sh_dc[3u * i + 1u] = SH_C0 * v_color.y;
    v_sh_dc[3u * i + 2u] = SH_C0 * v_color.z;
    var v_dir = vec3<f32>(0.0);
    if deg > 0u {
        for (var k = 0u; k < 3u; k++) {
            store_v_band1(i, k, basis[k] * v_color);
            v_dir += dot(band1(i, k), v_color) * grad[k];
        }
    }
    if deg > 1u {
        for (var k = 0u; k < 5u; k++) {
            store_v_band2(i, k, basis[BAND2_FIRST + k] * v_color);
            v_dir += dot(band2(i, k), v_color) * grad[BAND2_FIRST + k];
        }
    }
    if deg > 2u {
        for (var k = 0u; k < 7u; k++) {
            store_v_band3(i, k, basis[BAND3_FIRST + k] * v_color);
            v_dir += dot(band3(i, k), v_color) * grad[BAND3_FIRST + k];
        }
    }
    if deg > 0u {
        // d = offset / |offset|: project out the radial part.
        let v_offset = (v_dir - dot(v_dir, d) * d) / dist;
        v_means[3u * i] += v_offset.x;
        v_means[3u * i + 1u] += v_offset.y;
        v_means[3u * i + 2u] += v_offset.z;
    }
}
