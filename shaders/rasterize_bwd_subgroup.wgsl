// Backward of rasterize_subgroup.wgsl, per-subgroup walk (the gradients of rasterize_bwd.wgsl,
// gsplat rasterize_to_pixels_bwd, for CPU drivers; why: rasterize_subgroup.wgsl). Each
// subgroup walks its pixels' part of the tile list back to front, SG_BATCH Gaussians per step
// fetched one per lane and broadcast, four pixels per lane (PIXELS_PER_LANE). It recovers each
// pixel's transmittance from the final one, sums each Gaussian's gradient over the lane's
// pixels and then the subgroup (`subgroupAdd`, or the broadcast sums of `#if LANE_SUMS` on
// subgroups of exactly SG_BATCH lanes; skipped where no pixel of the subgroup is touched), and
// the lane that fetched the Gaussian adds the sums into the global gradient buffer (float
// atomics, or fixed point in the deterministic mode: rasterize_bwd_bindings.wgsl). No barrier,
// no workgroup memory.
// Inputs: the forward's outputs and per-pixel state, and the loss gradient w.r.t. the planar
// outputs (rgb [h][w][3], alpha [h][w], depth [h][w]). CPU twin: finite differences of
// splat::reference::render (splat/tests/gpu_backward.rs).

#include fixed_point.wgsl
#include rasterize_bwd_bindings.wgsl

// Gaussians fetched per step, one per lane (as rasterize_subgroup.wgsl).
const SG_BATCH: u32 = 8u;

// What the backward walk carries per pixel: the forward's state and output gradients.
struct PixelIn {
    centre: vec2<f32>,
    last: u32,
    t_final: f32,
    v_rgb: vec3<f32>,
    v_alpha_out: f32,
    v_depth_num: f32,
    v_bg: f32,
}

// The walk's running state: T before the current Gaussian, and what lies behind it.
struct Walk {
    t: f32,
    behind_rgb: vec3<f32>,
    behind_z: f32,
}

// One pixel's gradient for one Gaussian: (x, y, a, b), (c, opacity, r, g), (b, depth).
struct Step {
    walk: Walk,
    g_a: vec4<f32>,
    g_b: vec4<f32>,
    g_c: vec2<f32>,
    contributes: bool,
}

// The step of the walk past the Gaussian at list position `pos` (same formulas as
// rasterize_bwd.wgsl).
fn pixel_grad(w0: Walk, px: PixelIn, xyo: vec4<f32>, conic: vec4<f32>, color: vec4<f32>, pos: u32) -> Step {
    var r = Step(w0, vec4<f32>(0.0), vec4<f32>(0.0), vec2<f32>(0.0), false);
    if pos >= px.last {
        return r;
    }
    let d = xyo.xy - px.centre;
    let sigma = 0.5 * (conic.x * d.x * d.x + conic.z * d.y * d.y) + conic.y * d.x * d.y;
    let vis = exp(-sigma);
    let raw = xyo.z * vis;
    let alpha = min(ALPHA_MAX, raw);
    if sigma < 0.0 || alpha < ALPHA_MIN {
        return r;
    }
    r.contributes = true;
    let ra = 1.0 / (1.0 - alpha);
    let t = w0.t * ra;
    let w = alpha * t;
    let c = color.xyz;
    let z = xyo.w;
    let v_alpha = dot(c * t - w0.behind_rgb * ra, px.v_rgb)
        + px.v_depth_num * (z * t - w0.behind_z * ra)
        + (px.v_alpha_out - px.v_bg) * px.t_final * ra;
    r.walk = Walk(t, w0.behind_rgb + c * w, w0.behind_z + z * w);
    r.g_b.z = w * px.v_rgb.x;
    r.g_b.w = w * px.v_rgb.y;
    r.g_c.x = w * px.v_rgb.z;
    r.g_c.y = w * px.v_depth_num;
    if raw <= ALPHA_MAX {
        // alpha = opacity exp(-sigma); the clamp has no gradient.
        let v_sigma = -raw * v_alpha;
        r.g_a = vec4<f32>(
            v_sigma * (conic.x * d.x + conic.y * d.y),
            v_sigma * (conic.y * d.x + conic.z * d.y),
            0.5 * v_sigma * d.x * d.x,
            v_sigma * d.x * d.y,
        );
        r.g_b.x = 0.5 * v_sigma * d.y * d.y;
        r.g_b.y = vis * v_alpha;
    }
    return r;
}

// The subgroup's sums of one Gaussian's gradient, kept by the lane that fetched it.
struct Sums {
    a: vec4<f32>,
    b: vec4<f32>,
    c: vec2<f32>,
}

#if LANE_SUMS
// Sums and votes over a subgroup of exactly SG_BATCH lanes, from constant-lane broadcasts.
// llvmpipe compiles subgroupAdd and subgroupAny to a loop over the lanes with a branch per
// lane (its execution mask rules out LLVM's vector reductions), and a broadcast from a
// constant lane to a register extract and splat. Summed as a tree (0+1)+(2+3) ... .
fn lane_sum4(v: vec4<f32>) -> vec4<f32> {
    return ((subgroupBroadcast(v, 0u) + subgroupBroadcast(v, 1u)) + (subgroupBroadcast(v, 2u) + subgroupBroadcast(v, 3u)))
        + ((subgroupBroadcast(v, 4u) + subgroupBroadcast(v, 5u)) + (subgroupBroadcast(v, 6u) + subgroupBroadcast(v, 7u)));
}

fn lane_sum2(v: vec2<f32>) -> vec2<f32> {
    return ((subgroupBroadcast(v, 0u) + subgroupBroadcast(v, 1u)) + (subgroupBroadcast(v, 2u) + subgroupBroadcast(v, 3u)))
        + ((subgroupBroadcast(v, 4u) + subgroupBroadcast(v, 5u)) + (subgroupBroadcast(v, 6u) + subgroupBroadcast(v, 7u)));
}

fn lane_any(b: bool) -> bool {
    let u = select(0u, 1u, b);
    return ((subgroupBroadcast(u, 0u) | subgroupBroadcast(u, 1u)) | (subgroupBroadcast(u, 2u) | subgroupBroadcast(u, 3u))
        | (subgroupBroadcast(u, 4u) | subgroupBroadcast(u, 5u)) | (subgroupBroadcast(u, 6u) | subgroupBroadcast(u, 7u))) != 0u;
}
#else
fn lane_sum4(v: vec4<f32>) -> vec4<f32> {
    return subgroupAdd(v);
}

fn lane_sum2(v: vec2<f32>) -> vec2<f32> {
    return subgroupAdd(v);
}

fn lane_any(b: bool) -> bool {
    return subgroupAny(b);
}
#endif

// Sums a step's gradients over the subgroup into lane `owner`'s `m`.
fn reduce_into(m: Sums, r: Step, lane: u32, owner: u32) -> Sums {
    var out = m;
    if lane_any(r.contributes) {
        let s_a = lane_sum4(r.g_a);
        let s_b = lane_sum4(r.g_b);
        let s_c = lane_sum2(r.g_c);
        if lane == owner {
            out = Sums(s_a, s_b, s_c);
        }
    }
    return out;
}

// Pixels per lane, as rasterize_subgroup.wgsl: (x, y + k TILE_SIZE / 4), k = 0..3.
const PIXELS_PER_LANE: u32 = 4u;

// A pixel's forward state and output gradients (a pixel outside the image takes nothing).
fn pixel_in(pix: vec2<u32>) -> PixelIn {
    var px = PixelIn(vec2<f32>(pix) + vec2<f32>(0.5), 0u, 1.0, vec3<f32>(0.0), 0.0, 0.0, 0.0);
    if pix.x < camera.img_size.x && pix.y < camera.img_size.y {
        let hw = camera.img_size.x * camera.img_size.y;
        let p = pix.y * camera.img_size.x + pix.x;
        px.last = out_last[p];
        px.t_final = out_final_t[p];
        px.v_rgb = vec3<f32>(v_image[3u * p], v_image[3u * p + 1u], v_image[3u * p + 2u]);
        let alpha = 1.0 - px.t_final;
        let v_depth = v_image[DEPTH_PLANE * hw + p];
        px.v_alpha_out = v_image[ALPHA_PLANE * hw + p];
        if alpha > 0.0 {
            // depth = num / alpha: d/d num = v / alpha, d/d alpha = -v depth / alpha.
            px.v_depth_num = v_depth / alpha;
            px.v_alpha_out -= v_depth * out_image[DEPTH_PLANE * hw + p] / alpha;
        }
    }
    px.v_bg = dot(px.v_rgb, camera.background);
    return px;
}

// Two pixels' steps, gradients summed.
fn both(r: Step, s: Step) -> Step {
    return Step(r.walk, r.g_a + s.g_a, r.g_b + s.g_b, r.g_c + s.g_c, r.contributes || s.contributes);
}

// The walk of a lane's four pixels and the sums it holds for the step's Gaussians.
struct QuadWalk {
    a: Walk,
    b: Walk,
    c: Walk,
    d: Walk,
    m: Sums,
}

// The four pixels' steps past the broadcast Gaussian at list position `pos`, fetched by lane `owner`.
fn step_quad(w: QuadWalk, px_a: PixelIn, px_b: PixelIn, px_c: PixelIn, px_d: PixelIn, xyo: vec4<f32>, conic: vec4<f32>,
             color: vec4<f32>, pos: u32, lane: u32, owner: u32) -> QuadWalk {
    let ra = pixel_grad(w.a, px_a, xyo, conic, color, pos);
    let rb = pixel_grad(w.b, px_b, xyo, conic, color, pos);
    let rc = pixel_grad(w.c, px_c, xyo, conic, color, pos);
    let rd = pixel_grad(w.d, px_d, xyo, conic, color, pos);
    return QuadWalk(ra.walk, rb.walk, rc.walk, rd.walk, reduce_into(w.m, both(both(ra, rb), both(rc, rd)), lane, owner));
}

// A 1-D workgroup (row-major over the tile's top quarter): subgroup builtins need one.
@compute @workgroup_size(TILE_SIZE * TILE_SIZE / PIXELS_PER_LANE)
fn rasterize_bwd(@builtin(workgroup_id) wid: vec3<u32>,
                 @builtin(subgroup_invocation_id) lane: u32,
                 @builtin(local_invocation_index) lid: u32) {
    load_accum_shift();
    let tile = wid.y * camera.tile_count.x + wid.x;
    let pix_a = wid.xy * TILE_SIZE + vec2<u32>(lid % TILE_SIZE, lid / TILE_SIZE);
    let dy = vec2<u32>(0u, TILE_SIZE / PIXELS_PER_LANE);
    let px_a = pixel_in(pix_a);
    let px_b = pixel_in(pix_a + dy);
    let px_c = pixel_in(pix_a + 2u * dy);
    let px_d = pixel_in(pix_a + 3u * dy);
    let range = ranges[tile];
    var w = QuadWalk(Walk(px_a.t_final, vec3<f32>(0.0), 0.0), Walk(px_b.t_final, vec3<f32>(0.0), 0.0),
                     Walk(px_c.t_final, vec3<f32>(0.0), 0.0), Walk(px_d.t_final, vec3<f32>(0.0), 0.0),
                     Sums(vec4<f32>(0.0), vec4<f32>(0.0), vec2<f32>(0.0)));

    var batch_end = range.x + subgroupMax(max(max(px_a.last, px_b.last), max(px_c.last, px_d.last)));
    while batch_end > range.x {
        let batch_start = max(batch_end, range.x + SG_BATCH) - SG_BATCH;
        let idx = batch_start + lane % SG_BATCH;
        var g = 0u;
        var xyo = vec4<f32>(0.0); // opacity 0 beyond the batch: never contributes
        var conic = vec4<f32>(0.0);
        var color = vec4<f32>(0.0);
        if idx < batch_end {
            g = isect_ids[idx];
            let pr = projected[g];
            xyo = vec4<f32>(pr.xy, pr.opacity, pr.depth);
            conic = vec4<f32>(pr.conic, 0.0);
            color = colors[g];
        }
        let pos = batch_start - range.x;
        w.m = Sums(vec4<f32>(0.0), vec4<f32>(0.0), vec2<f32>(0.0));
        // Back to front through the step's Gaussians (lane indices must be constants).
        w = step_quad(w, px_a, px_b, px_c, px_d, subgroupBroadcast(xyo, 7u), subgroupBroadcast(conic, 7u), subgroupBroadcast(color, 7u), pos + 7u, lane, 7u);
        w = step_quad(w, px_a, px_b, px_c, px_d, subgroupBroadcast(xyo, 6u), subgroupBroadcast(conic, 6u), subgroupBroadcast(color, 6u), pos + 6u, lane, 6u);
        w = step_quad(w, px_a, px_b, px_c, px_d, subgroupBroadcast(xyo, 5u), subgroupBroadcast(conic, 5u), subgroupBroadcast(color, 5u), pos + 5u, lane, 5u);
        w = step_quad(w, px_a, px_b, px_c, px_d, subgroupBroadcast(xyo, 4u), subgroupBroadcast(conic, 4u), subgroupBroadcast(color, 4u), pos + 4u, lane, 4u);
        w = step_quad(w, px_a, px_b, px_c, px_d, subgroupBroadcast(xyo, 3u), subgroupBroadcast(conic, 3u), subgroupBroadcast(color, 3u), pos + 3u, lane, 3u);
        w = step_quad(w, px_a, px_b, px_c, px_d, subgroupBroadcast(xyo, 2u), subgroupBroadcast(conic, 2u), subgroupBroadcast(color, 2u), pos + 2u, lane, 2u);
        w = step_quad(w, px_a, px_b, px_c, px_d, subgroupBroadcast(xyo, 1u), subgroupBroadcast(conic, 1u), subgroupBroadcast(color, 1u), pos + 1u, lane, 1u);
        w = step_quad(w, px_a, px_b, px_c, px_d, subgroupBroadcast(xyo, 0u), subgroupBroadcast(conic, 0u), subgroupBroadcast(color, 0u), pos, lane, 0u);
        if lane < SG_BATCH && idx < batch_end {
            let m = w.m;
            let v = array<f32, 10>(m.a.x, m.a.y, m.a.z, m.a.w, m.b.x, m.b.y, m.b.z, m.b.w, m.c.x, m.c.y);
            for (var j = 0u; j < V_STRIDE; j++) {
                if v[j] != 0.0 {
                    global_add(g * V_STRIDE + j, v[j]);
                }
            }
        }
        batch_end = batch_start;
    }
}
