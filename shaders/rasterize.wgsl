// Tile rasterization (gsplat rasterize_to_pixels_fwd): one 16x16 workgroup per tile composes
// its depth-ordered Gaussians front to back, batch by batch through workgroup memory, and stops
// when every pixel of the tile is saturated. Outputs RGB (background composited), alpha and
// expected depth sum(w z) / sum(w). CPU twin: splat::reference::render.

#include rasterize_bindings.wgsl

const BATCH: u32 = TILE_SIZE * TILE_SIZE;

var<workgroup> wg_xy_opacity: array<vec4<f32>, BATCH>; // xy, opacity, depth
var<workgroup> wg_conic: array<vec4<f32>, BATCH>;
var<workgroup> wg_color: array<vec4<f32>, BATCH>;
var<workgroup> wg_range: vec2<u32>;
var<workgroup> wg_done: atomic<u32>;
var<workgroup> wg_done_snapshot: u32;

@compute @workgroup_size(TILE_SIZE, TILE_SIZE, 1)
fn rasterize(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_id) lxy: vec3<u32>,
             @builtin(local_invocation_index) lid: u32) {
    let tile = wid.y * camera.tile_count.x + wid.x;
    let pix = wid.xy * TILE_SIZE + lxy.xy;
    let inside = pix.x < camera.img_size.x && pix.y < camera.img_size.y;
    let centre = vec2<f32>(pix) + vec2<f32>(0.5);

    if lid == 0u {
        wg_range = ranges[tile];
        atomicStore(&wg_done, 0u);
    }
    let range = workgroupUniformLoad(&wg_range);

    var transmittance = 1.0;
    var rgb = vec3<f32>(0.0);
    var depth_acc = 0.0;
    var last = 0u;
    var done = !inside;
    if done {
        atomicAdd(&wg_done, 1u);
    }

    for (var batch_start = range.x; batch_start < range.y; batch_start += BATCH) {
        // Stop the whole tile once every pixel is saturated.
        workgroupBarrier();
        if lid == 0u {
            wg_done_snapshot = atomicLoad(&wg_done);
        }
        if workgroupUniformLoad(&wg_done_snapshot) == BATCH {
            break;
        }
        let idx = batch_start + lid;
        if idx < range.y {
            let g = isect_ids[idx];
            let p = projected[g];
            wg_xy_opacity[lid] = vec4<f32>(p.xy, p.opacity, p.depth);
            wg_conic[lid] = vec4<f32>(p.conic, 0.0);
            wg_color[lid] = colors[g];
        }
        workgroupBarrier();
        let batch_len = min(BATCH, range.y - batch_start);
        for (var k = 0u; k < batch_len && !done; k++) {
            let xyo = wg_xy_opacity[k];
            let conic = wg_conic[k].xyz;
            let d = xyo.xy - centre;
            let sigma = 0.5 * (conic.x * d.x * d.x + conic.z * d.y * d.y) + conic.y * d.x * d.y;
            if sigma < 0.0 {
                continue;
            }
            let alpha = min(ALPHA_MAX, xyo.z * exp(-sigma));
            if alpha < ALPHA_MIN {
                continue;
            }
            let next_t = transmittance * (1.0 - alpha);
            if next_t <= TRANSMITTANCE_MIN {
                done = true;
                atomicAdd(&wg_done, 1u);
                break;
            }
            let w = alpha * transmittance;
            rgb += w * wg_color[k].xyz;
            depth_acc += w * xyo.w;
            transmittance = next_t;
            last = batch_start + k - range.x + 1u;
        }
    }

    if inside {
        let hw = camera.img_size.x * camera.img_size.y;
        let p = pix.y * camera.img_size.x + pix.x;
        let color = rgb + transmittance * camera.background;
        out_image[3u * p] = color.x;
        out_image[3u * p + 1u] = color.y;
        out_image[3u * p + 2u] = color.z;
        let alpha = 1.0 - transmittance;
        out_image[ALPHA_PLANE * hw + p] = alpha;
        out_image[DEPTH_PLANE * hw + p] = select(0.0, depth_acc / alpha, alpha > 0.0);
        out_last[p] = last;
        out_final_t[p] = transmittance;
    }
}
