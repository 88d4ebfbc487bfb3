// Photometric loss, pass 5 of 5: the gradient, in the rasterizer's planar output layout.
// Vertical blur of the horizontally blurred partials (pass 4) gives blur(a), blur(b),
// blur(c) per channel (a, b, c: the partials w.r.t. mu_x, E[x^2], E[xy]; `Partials` mu, exx,
// exy); then, per pixel and channel,
//   dL/dx = blur(a) + 2 x blur(b) + y blur(c) + w_l1 sign(x - y) / (3 h w)
// (a, b, c already carry dL/dSSIM_p), 0 for alpha, and for depth
//   dL/dd = lambda_depth sign(d - d*) / valid   where d* > 0, else 0.
// The gradient buffer is overwritten. One thread per run of LOSS_RUN pixels of a column, each
// input row of the run's window loaded once for the whole run.
// CPU twin: splat::fit::loss::loss_reference.

#include loss_window.wgsl

@group(0) @binding(0) var<uniform> params: LossParams;
@group(0) @binding(1) var<storage, read> render: array<f32>;          // [5][h][w]: rgb [h][w][3], alpha, depth
@group(0) @binding(2) var<storage, read> target_rgb: array<f32>;      // [h][w][3]
@group(0) @binding(3) var<storage, read> target_depth: array<f32>;    // [h][w] (0 = no depth); unused unless has_depth
@group(0) @binding(4) var<storage, read> partials_h: array<f32>;      // [3 partials][3 channels][h][w] from loss_grad_blur_h
@group(0) @binding(5) var<storage, read> terms: array<f32>;           // [8] from loss_reduce ([3]: valid depth pixels)
@group(0) @binding(6) var<storage, read_write> grad: array<f32>;      // [5][h][w], layout of `render`

fn load3(plane: u32, n: u32, j: u32) -> vec3<f32> {
    return vec3<f32>(partials_h[(3u * plane) * n + j], partials_h[(3u * plane + 1u) * n + j],
                     partials_h[(3u * plane + 2u) * n + j]);
}

// Writes pixel `i`'s gradient from its blurred partials.
fn grad_pixel(i: u32, n: u32, p: Partials) {
    let x = vec3<f32>(render[3u * i], render[3u * i + 1u], render[3u * i + 2u]);
    let y = vec3<f32>(target_rgb[3u * i], target_rgb[3u * i + 1u], target_rgb[3u * i + 2u]);
    let g = p.mu + 2.0 * x * p.exx + y * p.exy + params.w_l1 * params.inv_rgb_count * sign(x - y);
    grad[3u * i] = g.x;
    grad[3u * i + 1u] = g.y;
    grad[3u * i + 2u] = g.z;
    grad[ALPHA_PLANE * n + i] = 0.0;
    var gd = 0.0;
    let valid = terms[3];
    if params.has_depth != 0u && valid > 0.0 {
        let dt = target_depth[i];
        if dt > 0.0 {
            gd = params.lambda_depth * sign(render[DEPTH_PLANE * n + i] - dt) / valid;
        }
    }
    grad[DEPTH_PLANE * n + i] = gd;
}

@compute @workgroup_size(WG_SIZE)
fn loss_grad(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
             @builtin(local_invocation_index) lid: u32) {
    let w = params.width;
    let h = params.height;
    let n = w * h;
    let runs = (h + LOSS_RUN - 1u) / LOSS_RUN; // per column
    let t = block_index(wid, nwg) * WG_SIZE + lid;
    if t >= runs * w {
        return;
    }
    let px = t % w;
    let y0 = i32((t / w) * LOSS_RUN);
    var acc: array<Partials, LOSS_RUN>;
    // Input row q of the window is tap q - o of output o.
    for (var q = 0; q < i32(LOSS_RUN) + 2 * SSIM_RADIUS; q++) {
        let qy = y0 + q - SSIM_RADIUS;
        if qy < 0 || qy >= i32(h) {
            continue;
        }
        let j = u32(qy) * w + px;
        let v = Partials(load3(0u, n, j), load3(1u, n, j), load3(2u, n, j));
        for (var o = 0; o < i32(LOSS_RUN); o++) {
            acc[o] = partials_add(acc[o], tap(q - o), v);
        }
    }
    for (var o = 0u; o < LOSS_RUN; o++) {
        let py = u32(y0) + o;
        if py < h {
            grad_pixel(py * w + px, n, acc[o]);
        }
    }
}
