// Spherical-harmonics colour (INRIA / gsplat sh_coeffs_to_color): view-dependent RGB of each
// Gaussian, SH + 0.5 clamped at 0. One thread per Gaussian.
// CPU twin: splat::reference::eval_sh.

@group(0) @binding(0) var<uniform> camera: Camera;
@group(0) @binding(1) var<storage, read> means: array<f32>;   // [n][3]
@group(0) @binding(2) var<storage, read> sh_dc: array<f32>;   // [n][3]
// The SH rest coefficients by band (bindings 3-5) and their readers:
#include sh_bands.wgsl
@group(0) @binding(6) var<storage, read_write> colors: array<vec4<f32>>; // [n], w unused


@compute @workgroup_size(WG_SIZE)
fn sh_to_color(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
               @builtin(local_invocation_index) lid: u32) {
    let i = block_index(wid, nwg) * WG_SIZE + lid;
    if i >= camera.num_gaussians {
        return;
    }
    var rgb = SH_C0 * vec3<f32>(sh_dc[3u * i], sh_dc[3u * i + 1u], sh_dc[3u * i + 2u]);
    let deg = camera.sh_degree;
    if deg > 0u {
        let mean = vec3<f32>(means[3u * i], means[3u * i + 1u], means[3u * i + 2u]);
        let d = normalize(mean - camera.centre);
        let x = d.x;
        let y = d.y;
        let z = d.z;
        rgb += SH_C1 * (-y * band1(i, 0u) + z * band1(i, 1u) - x * band1(i, 2u));
        if deg > 1u {
            let xx = x * x;
            let yy = y * y;
            let zz = z * z;
            rgb += SH_C2_0 * x * y * band2(i, 0u)
                + SH_C2_1 * y * z * band2(i, 1u)
                + SH_C2_2 * (2.0 * zz - xx - yy) * band2(i, 2u)
                + SH_C2_3 * x * z * band2(i, 3u)
                + SH_C2_4 * (xx - yy) * band2(i, 4u);
            if deg > 2u {
                rgb += SH_C3_0 * y * (3.0 * xx - yy) * band3(i, 0u)
                    + SH_C3_1 * x * y * z * band3(i, 1u)
                    + SH_C3_2 * y * (4.0 * zz - xx - yy) * band3(i, 2u)
                    + SH_C3_3 * z * (2.0 * zz - 3.0 * xx - 3.0 * yy) * band3(i, 3u)
                    + SH_C3_4 * x * (4.0 * zz - xx - yy) * band3(i, 4u)
                    + SH_C3_5 * z * (xx - yy) * band3(i, 5u)
                    + SH_C3_6 * x * (xx - 3.0 * yy) * band3(i, 6u);
            }
        }
    }
    colors[i] = vec4<f32>(max(rgb + 0.5, vec3<f32>(0.0)), 0.0);
}
