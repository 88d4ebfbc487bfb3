// Photometric loss, pass 1 of 5: horizontal 11-tap Gaussian blur of the five SSIM moment
// images x, y, x^2, y^2, x*y per colour channel (x = rendered, y = target), zero padding, as
// INRIA 3DGS `ssim()` (torch conv2d, padding = window // 2). One thread per run of LOSS_RUN
// pixels of a row: each input pixel of the run's window is loaded once and added to every
// output of the run it reaches.
// CPU twin: splat::fit::loss::loss_reference (a direct 2-D window sum, not separable).

#include loss_window.wgsl

@group(0) @binding(0) var<uniform> params: LossParams;
@group(0) @binding(1) var<storage, read> render: array<f32>;             // [5][h][w]: rgb [h][w][3], alpha, depth
@group(0) @binding(2) var<storage, read> target_rgb: array<f32>;         // [h][w][3]
@group(0) @binding(3) var<storage, read_write> moments_h: array<f32>;    // [5 moments][3 channels][h][w]

fn render_rgb(j: u32) -> vec3<f32> {
    return vec3<f32>(render[3u * j], render[3u * j + 1u], render[3u * j + 2u]);
}

fn target_rgb_at(j: u32) -> vec3<f32> {
    return vec3<f32>(target_rgb[3u * j], target_rgb[3u * j + 1u], target_rgb[3u * j + 2u]);
}

fn store3(plane: u32, n: u32, i: u32, v: vec3<f32>) {
    moments_h[(3u * plane) * n + i] = v.x;
    moments_h[(3u * plane + 1u) * n + i] = v.y;
    moments_h[(3u * plane + 2u) * n + i] = v.z;
}

@compute @workgroup_size(WG_SIZE)
fn loss_blur_h(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
               @builtin(local_invocation_index) lid: u32) {
    let w = params.width;
    let n = w * params.height;
    let runs = (w + LOSS_RUN - 1u) / LOSS_RUN; // per row
    let t = block_index(wid, nwg) * WG_SIZE + lid;
    if t >= runs * params.height {
        return;
    }
    let row = (t / runs) * w;
    let x0 = i32((t % runs) * LOSS_RUN);
    var acc: array<Moments, LOSS_RUN>;
    // Input q of the window is tap q - o of output o.
    for (var q = 0; q < i32(LOSS_RUN) + 2 * SSIM_RADIUS; q++) {
        let qx = x0 + q - SSIM_RADIUS;
        if qx < 0 || qx >= i32(w) {
            continue;
        }
        let j = row + u32(qx);
        let x = render_rgb(j);
        let y = target_rgb_at(j);
        let v = Moments(x, y, x * x, y * y, x * y);
        for (var o = 0; o < i32(LOSS_RUN); o++) {
            acc[o] = moments_add(acc[o], tap(q - o), v);
        }
    }
    for (var o = 0u; o < LOSS_RUN; o++) {
        let px = u32(x0) + o;
        if px < w {
            let i = row + px;
            let m = acc[o];
            store3(0u, n, i, m.x);
            store3(1u, n, i, m.y);
            store3(2u, n, i, m.xx);
            store3(3u, n, i, m.yy);
            store3(4u, n, i, m.xy);
        }
    }
}
