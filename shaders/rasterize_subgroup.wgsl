// Tile rasterization, per-subgroup walk: the same compositing as rasterize.wgsl (gsplat
// rasterize_to_pixels_fwd) for CPU drivers. On lavapipe every workgroup-memory access is a
// scalar loop over the SIMD lanes and every barrier a coroutine switch, so gsplat's
// 256-Gaussian batches through workgroup memory cost more than the compositing itself
// (session 16: 232 ms against 30 ms here, 10k Gaussians at 320x240). Instead each subgroup
// walks the tile's list on its own, SG_BATCH Gaussians per step: each lane fetches one from
// the storage buffers and `subgroupBroadcast` (a register shuffle there) hands it to the
// others, and each lane composites four pixels with it (PIXELS_PER_LANE). A subgroup stops once
// its own pixels are saturated; no barrier, no workgroup memory.
// Needs subgroups of at least SG_BATCH lanes (splat::gpu::SUBGROUP_WALK_BATCH).
// CPU twin: splat::reference::render.

#include rasterize_bindings.wgsl

// Gaussians fetched per step, one per lane (lavapipe's subgroup size). The step's broadcasts
// are written out lane by lane: their lane index must be a constant, and a loop over a
// `switch` instead ran 2.9x slower on lavapipe (not unrolled).
const SG_BATCH: u32 = 8u;

// One pixel's compositing state.
struct Pixel {
    transmittance: f32,
    rgb: vec3<f32>,
    depth_acc: f32,
    last: u32,
    done: bool,
}

// Composites one Gaussian (xy, opacity, depth; conic; colour) at list position `pos` - 1.
fn composite(s: Pixel, centre: vec2<f32>, xyo: vec4<f32>, conic: vec4<f32>, color: vec4<f32>, pos: u32) -> Pixel {
    if s.done {
        return s;
    }
    let d = xyo.xy - centre;
    let sigma = 0.5 * (conic.x * d.x * d.x + conic.z * d.y * d.y) + conic.y * d.x * d.y;
    if sigma < 0.0 {
        return s;
    }
    let alpha = min(ALPHA_MAX, xyo.z * exp(-sigma));
    if alpha < ALPHA_MIN {
        return s;
    }
    var r = s;
    let next_t = s.transmittance * (1.0 - alpha);
    if next_t <= TRANSMITTANCE_MIN {
        r.done = true;
        return r;
    }
    let w = alpha * s.transmittance;
    r.rgb += w * color.xyz;
    r.depth_acc += w * xyo.w;
    r.transmittance = next_t;
    r.last = pos;
    return r;
}

// Pixels per lane: a lane composites pixels (x, y + k TILE_SIZE / 4), k = 0..3, of its tile, so
// each fetched and broadcast Gaussian serves four pixels of a lane (on lavapipe, session 16: two
// pixels 1.4-1.6x faster than one; session 17: four 1.35x faster than two).
const PIXELS_PER_LANE: u32 = 4u;

// Writes a pixel's outputs (nothing for a pixel outside the image).
fn write_pixel(pix: vec2<u32>, s: Pixel) {
    if pix.x >= camera.img_size.x || pix.y >= camera.img_size.y {
        return;
    }
    let hw = camera.img_size.x * camera.img_size.y;
    let p = pix.y * camera.img_size.x + pix.x;
    let color = s.rgb + s.transmittance * camera.background;
    out_image[3u * p] = color.x;
    out_image[3u * p + 1u] = color.y;
    out_image[3u * p + 2u] = color.z;
    let alpha = 1.0 - s.transmittance;
    out_image[ALPHA_PLANE * hw + p] = alpha;
    out_image[DEPTH_PLANE * hw + p] = select(0.0, s.depth_acc / alpha, alpha > 0.0);
    out_last[p] = s.last;
    out_final_t[p] = s.transmittance;
}

// A pixel before any Gaussian; one outside the image starts done.
fn pixel_start(pix: vec2<u32>) -> Pixel {
    return Pixel(1.0, vec3<f32>(0.0), 0.0, 0u, pix.x >= camera.img_size.x || pix.y >= camera.img_size.y);
}

// A lane's four pixels, top to bottom.
struct Quad {
    a: Pixel,
    b: Pixel,
    c: Pixel,
    d: Pixel,
}

// Composites one broadcast Gaussian into the four pixels of a lane whose first centre is `ca`.
fn composite_quad(s: Quad, ca: vec2<f32>, xyo: vec4<f32>, conic: vec4<f32>, color: vec4<f32>, pos: u32) -> Quad {
    let dy = vec2<f32>(0.0, f32(TILE_SIZE / PIXELS_PER_LANE));
    return Quad(composite(s.a, ca, xyo, conic, color, pos), composite(s.b, ca + dy, xyo, conic, color, pos),
                composite(s.c, ca + 2.0 * dy, xyo, conic, color, pos), composite(s.d, ca + 3.0 * dy, xyo, conic, color, pos));
}

// A 1-D workgroup (row-major over the tile's top quarter): subgroup builtins need one.
@compute @workgroup_size(TILE_SIZE * TILE_SIZE / PIXELS_PER_LANE)
fn rasterize(@builtin(workgroup_id) wid: vec3<u32>, @builtin(subgroup_invocation_id) lane: u32,
             @builtin(local_invocation_index) lid: u32) {
    let tile = wid.y * camera.tile_count.x + wid.x;
    let pix_a = wid.xy * TILE_SIZE + vec2<u32>(lid % TILE_SIZE, lid / TILE_SIZE);
    let dy = vec2<u32>(0u, TILE_SIZE / PIXELS_PER_LANE);
    let centre_a = vec2<f32>(pix_a) + vec2<f32>(0.5);
    let range = ranges[tile];

    var s = Quad(pixel_start(pix_a), pixel_start(pix_a + dy), pixel_start(pix_a + 2u * dy), pixel_start(pix_a + 3u * dy));
    for (var base = range.x; base < range.y; base += SG_BATCH) {
        if subgroupAll(s.a.done && s.b.done && s.c.done && s.d.done) {
            break;
        }
        // Opacity 0 past the list's end: never composited.
        let idx = base + lane % SG_BATCH;
        var xyo = vec4<f32>(0.0);
        var conic = vec4<f32>(0.0);
        var color = vec4<f32>(0.0);
        if idx < range.y {
            let g = isect_ids[idx];
            let p = projected[g];
            xyo = vec4<f32>(p.xy, p.opacity, p.depth);
            conic = vec4<f32>(p.conic, 0.0);
            color = colors[g];
        }
        let pos = base - range.x;
        s = composite_quad(s, centre_a, subgroupBroadcast(xyo, 0u), subgroupBroadcast(conic, 0u), subgroupBroadcast(color, 0u), pos + 1u);
        s = composite_quad(s, centre_a, subgroupBroadcast(xyo, 1u), subgroupBroadcast(conic, 1u), subgroupBroadcast(color, 1u), pos + 2u);
        s = composite_quad(s, centre_a, subgroupBroadcast(xyo, 2u), subgroupBroadcast(conic, 2u), subgroupBroadcast(color, 2u), pos + 3u);
        s = composite_quad(s, centre_a, subgroupBroadcast(xyo, 3u), subgroupBroadcast(conic, 3u), subgroupBroadcast(color, 3u), pos + 4u);
        s = composite_quad(s, centre_a, subgroupBroadcast(xyo, 4u), subgroupBroadcast(conic, 4u), subgroupBroadcast(color, 4u), pos + 5u);
        s = composite_quad(s, centre_a, subgroupBroadcast(xyo, 5u), subgroupBroadcast(conic, 5u), subgroupBroadcast(color, 5u), pos + 6u);
        s = composite_quad(s, centre_a, subgroupBroadcast(xyo, 6u), subgroupBroadcast(conic, 6u), subgroupBroadcast(color, 6u), pos + 7u);
        s = composite_quad(s, centre_a, subgroupBroadcast(xyo, 7u), subgroupBroadcast(conic, 7u), subgroupBroadcast(color, 7u), pos + 8u);
    }
    write_pixel(pix_a, s.a);
    write_pixel(pix_a + dy, s.b);
    write_pixel(pix_a + 2u * dy, s.c);
    write_pixel(pix_a + 3u * dy, s.d);
}
