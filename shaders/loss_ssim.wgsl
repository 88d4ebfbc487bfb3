// Photometric loss, pass 2 of 5: vertical blur of the horizontal moments (pass 1), the SSIM
// map per pixel and channel, its partial derivatives w.r.t. (mu_x, E[x^2], E[xy]) scaled by
// dL/dSSIM_p = -w_ssim / (3 h w), and per-workgroup partial sums of the loss terms
// (sum |x - y|, sum SSIM, sum |d - d*| over valid pixels, valid count). One thread per run of
// LOSS_RUN pixels of a column, each input row of the run's window loaded once for the whole run.
//
// With A1 = 2 mx my + C1, A2 = 2 sxy + C2, B1 = mx^2 + my^2 + C1, B2 = sxx + syy + C2 and
// S = A1 A2 / (B1 B2), sxx = E[x^2] - mx^2, sxy = E[xy] - mx my (INRIA 3DGS `_ssim`):
//   dS/dmx     = 2 my (A2 - A1) / (B1 B2) - 2 mx S (1/B1 - 1/B2)
//   dS/dE[x^2] = -S / B2
//   dS/dE[xy]  = 2 A1 / (B1 B2)
// CPU twin: splat::fit::loss::loss_reference.

#include loss_window.wgsl
// SSIM stabilisers C1 = (0.01 L)^2, C2 = (0.03 L)^2 with dynamic range L = 1 (Wang et al.
// 2004; INRIA 3DGS `_ssim`).
const SSIM_C1: f32 = 0.0001;
const SSIM_C2: f32 = 0.0009;

@group(0) @binding(0) var<uniform> params: LossParams;
@group(0) @binding(1) var<storage, read> render: array<f32>;                 // [5][h][w]: rgb [h][w][3], alpha, depth
@group(0) @binding(2) var<storage, read> target_rgb: array<f32>;             // [h][w][3]
@group(0) @binding(3) var<storage, read> target_depth: array<f32>;           // [h][w] (0 = no depth); unused unless has_depth
@group(0) @binding(4) var<storage, read> moments_h: array<f32>;              // [5][3][h][w] from loss_blur_h
@group(0) @binding(5) var<storage, read_write> partials: array<f32>;         // [3 partials][3 channels][h][w]
@group(0) @binding(6) var<storage, read_write> group_sums: array<vec4<f32>>; // [num_groups]

var<workgroup> red: array<vec4<f32>, WG_SIZE>;

fn load3(plane: u32, n: u32, j: u32) -> vec3<f32> {
    return vec3<f32>(moments_h[(3u * plane) * n + j], moments_h[(3u * plane + 1u) * n + j],
                     moments_h[(3u * plane + 2u) * n + j]);
}

fn store3(plane: u32, n: u32, i: u32, v: vec3<f32>) {
    partials[(3u * plane) * n + i] = v.x;
    partials[(3u * plane + 1u) * n + i] = v.y;
    partials[(3u * plane + 2u) * n + i] = v.z;
}

// Pixel `i`'s SSIM partials (stored) and its loss sums (returned) from its blurred moments.
fn ssim_pixel(i: u32, n: u32, m: Moments) -> vec4<f32> {
    let mx = m.x;
    let my = m.y;
    let a1 = 2.0 * mx * my + SSIM_C1;
    let a2 = 2.0 * (m.xy - mx * my) + SSIM_C2;
    let b1 = mx * mx + my * my + SSIM_C1;
    let b2 = (m.xx - mx * mx) + (m.yy - my * my) + SSIM_C2;
    let b = b1 * b2;
    let s = a1 * a2 / b;
    let scale = -params.w_ssim * params.inv_rgb_count;
    let d_mu = 2.0 * my * (a2 - a1) / b - 2.0 * mx * s * (1.0 / b1 - 1.0 / b2);
    let d_exx = -s / b2;
    let d_exy = 2.0 * a1 / b;
    store3(0u, n, i, scale * d_mu);
    store3(1u, n, i, scale * d_exx);
    store3(2u, n, i, scale * d_exy);

    var acc = vec4<f32>(0.0);
    let x = vec3<f32>(render[3u * i], render[3u * i + 1u], render[3u * i + 2u]);
    let y = vec3<f32>(target_rgb[3u * i], target_rgb[3u * i + 1u], target_rgb[3u * i + 2u]);
    let ad = abs(x - y);
    acc.x = ad.x + ad.y + ad.z;
    acc.y = s.x + s.y + s.z;
    if params.has_depth != 0u {
        let dt = target_depth[i];
        if dt > 0.0 {
            acc.z = abs(render[DEPTH_PLANE * n + i] - dt);
            acc.w = 1.0;
        }
    }
    return acc;
}

@compute @workgroup_size(WG_SIZE)
fn loss_ssim(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
             @builtin(local_invocation_index) lid: u32) {
    let w = params.width;
    let h = params.height;
    let n = w * h;
    let runs = (h + LOSS_RUN - 1u) / LOSS_RUN; // per column
    let block = block_index(wid, nwg);
    let t = block * WG_SIZE + lid;
    var acc = vec4<f32>(0.0);
    if t < runs * w {
        let px = t % w;
        let y0 = i32((t / w) * LOSS_RUN);
        var m: array<Moments, LOSS_RUN>;
        // Input row q of the window is tap q - o of output o.
        for (var q = 0; q < i32(LOSS_RUN) + 2 * SSIM_RADIUS; q++) {
            let qy = y0 + q - SSIM_RADIUS;
            if qy < 0 || qy >= i32(h) {
                continue;
            }
            let j = u32(qy) * w + px;
            let v = Moments(load3(0u, n, j), load3(1u, n, j), load3(2u, n, j), load3(3u, n, j), load3(4u, n, j));
            for (var o = 0; o < i32(LOSS_RUN); o++) {
                m[o] = moments_add(m[o], tap(q - o), v);
            }
        }
        for (var o = 0u; o < LOSS_RUN; o++) {
            let py = u32(y0) + o;
            if py < h {
                acc += ssim_pixel(py * w + px, n, m[o]);
            }
        }
    }
    red[lid] = acc;
    workgroupBarrier();
    for (var stride = WG_SIZE / 2u; stride > 0u; stride = stride / 2u) {
        if lid < stride {
            red[lid] = red[lid] + red[lid + stride];
        }
        workgroupBarrier();
    }
    if lid == 0u && block < params.num_groups {
        group_sums[block] = red[0];
    }
}
