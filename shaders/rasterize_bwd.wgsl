// Backward of rasterize.wgsl (gsplat rasterize_to_pixels_bwd): one 16x16 workgroup per tile
// walks its list back to front, recovering each pixel's transmittance from the final one,
// and accumulates per-Gaussian gradients of the 2D mean, conic, opacity, colour and depth:
// first into workgroup memory, then into the global gradient buffer with one atomic add per
// Gaussian and value per batch. Floats by compare-exchange on their bits, or in the
// deterministic mode (`#if DETERMINISTIC`) fixed-point word pairs by integer adds, the same
// sums whatever order the subgroups and tiles land in (fixed_point.wgsl).
// Inputs: the forward's outputs and per-pixel state, and the loss gradient w.r.t. the planar
// outputs (rgb [h][w][3], alpha [h][w], depth [h][w]). CPU twin: finite differences of
// splat::reference::render (splat/tests/gpu_backward.rs).

#include fixed_point.wgsl
#include rasterize_bwd_bindings.wgsl

// Gaussians per batch: half the forward's, so that the batch and its accumulators fit the
// WebGPU default of 16 KiB workgroup memory (a quarter with two words per fixed-point value).
#if DETERMINISTIC
const BWD_BATCH: u32 = 64u;
const ACC_WORDS: u32 = 2u;
#else
const BWD_BATCH: u32 = 128u;
const ACC_WORDS: u32 = 1u;
#endif

var<workgroup> wg_xy_opacity: array<vec4<f32>, BWD_BATCH>; // xy, opacity, depth
var<workgroup> wg_conic: array<vec4<f32>, BWD_BATCH>;
var<workgroup> wg_color: array<vec4<f32>, BWD_BATCH>;
var<workgroup> wg_ids: array<u32, BWD_BATCH>;
var<workgroup> wg_acc: array<atomic<u32>, BWD_BATCH * V_STRIDE * ACC_WORDS>;
var<workgroup> wg_range: vec2<u32>;
var<workgroup> wg_max_last: atomic<u32>;
var<workgroup> wg_max_last_snapshot: u32;

#if DETERMINISTIC
fn shared_add(i: u32, v: f32) {
    let w = to_fixed(v, accum_shift);
    let old = atomicAdd(&wg_acc[2u * i], w.x);
    atomicAdd(&wg_acc[2u * i + 1u], w.y + fixed_carry(old, w.x));
}

// Adds accumulator slot j of the batch into the global sums.
fn flush_slot(g: u32, j: u32) {
    let w = vec2<u32>(atomicLoad(&wg_acc[2u * j]), atomicLoad(&wg_acc[2u * j + 1u]));
    global_add_fixed(g * V_STRIDE + j % V_STRIDE, w);
}
#else
fn shared_add(i: u32, v: f32) {
    var old = atomicLoad(&wg_acc[i]);
    loop {
        let r = atomicCompareExchangeWeak(&wg_acc[i], old, bitcast<u32>(bitcast<f32>(old) + v));
        if r.exchanged {
            break;
        }
        old = r.old_value;
    }
}

// Adds accumulator slot j of the batch into the global sums.
fn flush_slot(g: u32, j: u32) {
    let v = bitcast<f32>(atomicLoad(&wg_acc[j]));
    if v != 0.0 {
        global_add(g * V_STRIDE + j % V_STRIDE, v);
    }
}
#endif

// Adds one Gaussian's gradient (the layout of `v_projected`) into the batch accumulators.
fn add_grads(k: u32, a: vec4<f32>, b: vec4<f32>, c: vec2<f32>) {
    let base = k * V_STRIDE;
    let v = array<f32, 10>(a.x, a.y, a.z, a.w, b.x, b.y, b.z, b.w, c.x, c.y);
    for (var j = 0u; j < V_STRIDE; j++) {
        if v[j] != 0.0 {
            shared_add(base + j, v[j]);
        }
    }
}

// A 1-D workgroup (row-major over the tile's pixels): subgroup builtins need one.
@compute @workgroup_size(TILE_SIZE * TILE_SIZE)
fn rasterize_bwd(@builtin(workgroup_id) wid: vec3<u32>,
#if SUBGROUPS
                 @builtin(subgroup_invocation_id) subgroup_lane: u32,
#endif
                 @builtin(local_invocation_index) lid: u32) {
    load_accum_shift();
    let tile = wid.y * camera.tile_count.x + wid.x;
    let pix = wid.xy * TILE_SIZE + vec2<u32>(lid % TILE_SIZE, lid / TILE_SIZE);
    let inside = pix.x < camera.img_size.x && pix.y < camera.img_size.y;
    let centre = vec2<f32>(pix) + vec2<f32>(0.5);
    let hw = camera.img_size.x * camera.img_size.y;
    let p = pix.y * camera.img_size.x + pix.x;

    if lid == 0u {
        wg_range = ranges[tile];
        atomicStore(&wg_max_last, 0u);
    }
    workgroupBarrier();

    // Pixel state from the forward pass.
    var last = 0u;
    var t_final = 1.0;
    var v_rgb = vec3<f32>(0.0);
    var v_alpha_out = 0.0;
    var v_depth_num = 0.0;
    if inside {
        last = out_last[p];
        t_final = out_final_t[p];
        v_rgb = vec3<f32>(v_image[3u * p], v_image[3u * p + 1u], v_image[3u * p + 2u]);
        let alpha = 1.0 - t_final;
        let v_depth = v_image[DEPTH_PLANE * hw + p];
        v_alpha_out = v_image[ALPHA_PLANE * hw + p];
        if alpha > 0.0 {
            // depth = num / alpha: d/d num = v / alpha, d/d alpha = -v depth / alpha.
            v_depth_num = v_depth / alpha;
            v_alpha_out -= v_depth * out_image[DEPTH_PLANE * hw + p] / alpha;
        }
        atomicMax(&wg_max_last, last);
    }
    let range = workgroupUniformLoad(&wg_range);
    if lid == 0u {
        wg_max_last_snapshot = atomicLoad(&wg_max_last);
    }
    let max_last = workgroupUniformLoad(&wg_max_last_snapshot);
    // Everything composited behind the current Gaussian (colour and depth), and T before it.
    var t = t_final;
    var behind_rgb = vec3<f32>(0.0);
    var behind_z = 0.0;
    let v_bg = dot(v_rgb, camera.background);

    let end = range.x + max_last;
    var batch_end = end;
    while batch_end > range.x {
        let batch_start = max(batch_end, range.x + BWD_BATCH) - BWD_BATCH;
        let batch_len = batch_end - batch_start;
        workgroupBarrier();
        if lid < batch_len {
            let g = isect_ids[batch_start + lid];
            let pr = projected[g];
            wg_ids[lid] = g;
            wg_xy_opacity[lid] = vec4<f32>(pr.xy, pr.opacity, pr.depth);
            wg_conic[lid] = vec4<f32>(pr.conic, 0.0);
            wg_color[lid] = colors[g];
        }
        for (var j = lid; j < BWD_BATCH * V_STRIDE * ACC_WORDS; j += TILE_SIZE * TILE_SIZE) {
            atomicStore(&wg_acc[j], 0u);
        }
        workgroupBarrier();
        for (var kk = batch_len; kk > 0u; kk--) {
            let k = kk - 1u;
            let pos = batch_start + k - range.x;
            // This pixel's gradient for Gaussian k: (x, y, a, b), (c, opacity, r, g), (b, depth).
            var g_a = vec4<f32>(0.0);
            var g_b = vec4<f32>(0.0);
            var g_c = vec2<f32>(0.0);
            var contributes = inside && pos < last;
            if contributes {
                let xyo = wg_xy_opacity[k];
                let conic = wg_conic[k].xyz;
                let d = xyo.xy - centre;
                let sigma = 0.5 * (conic.x * d.x * d.x + conic.z * d.y * d.y) + conic.y * d.x * d.y;
                let vis = exp(-sigma);
                let raw = xyo.z * vis;
                let alpha = min(ALPHA_MAX, raw);
                contributes = sigma >= 0.0 && alpha >= ALPHA_MIN;
                if contributes {
                    let ra = 1.0 / (1.0 - alpha);
                    t = t * ra;
                    let w = alpha * t;
                    let c = wg_color[k].xyz;
                    let z = xyo.w;
                    let v_alpha = dot(c * t - behind_rgb * ra, v_rgb)
                        + v_depth_num * (z * t - behind_z * ra)
                        + (v_alpha_out - v_bg) * t_final * ra;
                    behind_rgb += c * w;
                    behind_z += z * w;
                    g_b.z = w * v_rgb.x;
                    g_b.w = w * v_rgb.y;
                    g_c.x = w * v_rgb.z;
                    g_c.y = w * v_depth_num;
                    if raw <= ALPHA_MAX {
                        // alpha = opacity exp(-sigma); the clamp has no gradient.
                        let v_sigma = -raw * v_alpha;
                        g_a = vec4<f32>(
                            v_sigma * (conic.x * d.x + conic.y * d.y),
                            v_sigma * (conic.y * d.x + conic.z * d.y),
                            0.5 * v_sigma * d.x * d.x,
                            v_sigma * d.x * d.y,
                        );
                        g_b.x = 0.5 * v_sigma * d.y * d.y;
                        g_b.y = vis * v_alpha;
                    }
                }
            }
#if SUBGROUPS
            // Sum over the subgroup first: one workgroup atomic per subgroup, not per pixel;
            // most Gaussians of a tile's list miss most of its rows, so skip empty subgroups.
            if subgroupAny(contributes) {
                let s_a = subgroupAdd(g_a);
                let s_b = subgroupAdd(g_b);
                let s_c = subgroupAdd(g_c);
                if subgroup_lane == 0u {
                    add_grads(k, s_a, s_b, s_c);
                }
            }
#else
            if contributes {
                add_grads(k, g_a, g_b, g_c);
            }
#endif
        }
        workgroupBarrier();
        for (var j = lid; j < batch_len * V_STRIDE; j += TILE_SIZE * TILE_SIZE) {
            flush_slot(wg_ids[j / V_STRIDE], j);
        }
        batch_end = batch_start;
    }
}
