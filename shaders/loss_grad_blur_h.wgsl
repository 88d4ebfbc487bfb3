// Photometric loss, pass 4 of 5: horizontal 11-tap blur of the nine scaled SSIM partials of
// loss_ssim.wgsl (3 partials x 3 channels). The window is symmetric and the padding zero, so
// the adjoint of the forward blur is the same blur. One thread per run of LOSS_RUN pixels of a
// row, each input pixel loaded once for the whole run (as loss_blur_h.wgsl).
// CPU twin: splat::fit::loss::loss_reference (the adjoint as a direct 2-D scatter).

#include loss_window.wgsl

@group(0) @binding(0) var<uniform> params: LossParams;
@group(0) @binding(1) var<storage, read> partials: array<f32>;            // [3 partials][3 channels][h][w]
@group(0) @binding(2) var<storage, read_write> partials_h: array<f32>;    // [3][3][h][w]

fn load3(plane: u32, n: u32, j: u32) -> vec3<f32> {
    return vec3<f32>(partials[(3u * plane) * n + j], partials[(3u * plane + 1u) * n + j],
                     partials[(3u * plane + 2u) * n + j]);
}

fn store3(plane: u32, n: u32, i: u32, v: vec3<f32>) {
    partials_h[(3u * plane) * n + i] = v.x;
    partials_h[(3u * plane + 1u) * n + i] = v.y;
    partials_h[(3u * plane + 2u) * n + i] = v.z;
}

@compute @workgroup_size(WG_SIZE)
fn loss_grad_blur_h(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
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
    var acc: array<Partials, LOSS_RUN>;
    // Input q of the window is tap q - o of output o.
    for (var q = 0; q < i32(LOSS_RUN) + 2 * SSIM_RADIUS; q++) {
        let qx = x0 + q - SSIM_RADIUS;
        if qx < 0 || qx >= i32(w) {
            continue;
        }
        let j = row + u32(qx);
        let v = Partials(load3(0u, n, j), load3(1u, n, j), load3(2u, n, j));
        for (var o = 0; o < i32(LOSS_RUN); o++) {
            acc[o] = partials_add(acc[o], tap(q - o), v);
        }
    }
    for (var o = 0u; o < LOSS_RUN; o++) {
        let px = u32(x0) + o;
        if px < w {
            let i = row + px;
            store3(0u, n, i, acc[o].mu);
            store3(1u, n, i, acc[o].exx);
            store3(2u, n, i, acc[o].exy);
        }
    }
}
