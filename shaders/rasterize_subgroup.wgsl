// Tile rasterization, per-subgroup walk: the same compositing as rasterize.wgsl (gsplat
// rasterize_to_pixels_fwd) for CPU drivers. On lavapipe every workgroup-memory access is a
// scalar loop over the SIMD lanes and every barrier a coroutine switch, so gsplat's
// 256-Gaussian batches through workgroup memory cost more than the compositing itself
// (session 16: 232 ms against 30 ms here, 10k Gaussians at 320x240). Instead each subgroup
// walks the tile's list on its own, SG_BATCH Gaussians per step: each lane fetches one from
// the storage buffers and `subgroupBroadcast` (a register shuffle there) hands it to the
// others, and each lane composites two pixels with it (PIXELS_PER_LANE). A subgroup stops once
// its own pixels are saturated; no barrier, no workgroup memory.
// Needs subgroups of at least SG_BATCH lanes (splat::gpu::SUBGROUP_WALK_BATCH).
// CPU twin: splat::reference::render.

@group(0) @binding(0) var<uniform> camera: Camera;
@group(0) @binding(1) var<storage, read> ranges: array<vec2<u32>>;    // [tiles]
@group(0) @binding(2) var<storage, read> isect_ids: array<u32>;       // [m], tile-sorted
@group(0) @binding(3) var<storage, read> projected: array<Projected>; // [n]
@group(0) @binding(4) var<storage, read> colors: array<vec4<f32>>;    // [n]
// Planar outputs: rgb [h][w][3], then alpha [h][w], then depth [h][w].
@group(0) @binding(5) var<storage, read_write> out_image: array<f32>;
// Per pixel, for the backward pass: the list position after the last Gaussian composited,
// and the final transmittance (kept apart from alpha = 1 - T for precision at small T).
@group(0) @binding(6) var<storage, read_write> out_last: array<u32>;  // [h][w]
@group(0) @binding(7) var<storage, read_write> out_final_t: array<f32>; // [h][w]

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

// Pixels per lane: a lane composites pixels (x, y) and (x, y + TILE_SIZE / 2) of its tile, so
// each fetched and broadcast Gaussian serves twice the pixels (1.4-1.6x faster than one pixel
// per lane on lavapipe, session 16).
const PIXELS_PER_LANE: u32 = 2u;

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
    out_image[3u * hw + p] = alpha;
    out_image[4u * hw + p] = select(0.0, s.depth_acc / alpha, alpha > 0.0);
    out_last[p] = s.last;
    out_final_t[p] = s.transmittance;
}

// A pixel before any Gaussian; one outside the image starts done.
fn pixel_start(pix: vec2<u32>) -> Pixel {
    return Pixel(1.0, vec3<f32>(0.0), 0.0, 0u, pix.x >= camera.img_size.x || pix.y >= camera.img_size.y);
}

// A 1-D workgroup (row-major over the tile's top half): subgroup builtins need one.
@compute @workgroup_size(TILE_SIZE * TILE_SIZE / PIXELS_PER_LANE)
fn rasterize(@builtin(workgroup_id) wid: vec3<u32>, @builtin(subgroup_invocation_id) lane: u32,
             @builtin(local_invocation_index) lid: u32) {
    let tile = wid.y * camera.tile_count.x + wid.x;
    let pix_a = wid.xy * TILE_SIZE + vec2<u32>(lid % TILE_SIZE, lid / TILE_SIZE);
    let pix_b = pix_a + vec2<u32>(0u, TILE_SIZE / PIXELS_PER_LANE);
    let centre_a = vec2<f32>(pix_a) + vec2<f32>(0.5);
    let centre_b = vec2<f32>(pix_b) + vec2<f32>(0.5);
    let range = ranges[tile];

    var a = pixel_start(pix_a);
    var b = pixel_start(pix_b);
    for (var base = range.x; base < range.y; base += SG_BATCH) {
        if subgroupAll(a.done && b.done) {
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
        {
            let x = subgroupBroadcast(xyo, 0u);
            let q = subgroupBroadcast(conic, 0u);
            let c = subgroupBroadcast(color, 0u);
            a = composite(a, centre_a, x, q, c, pos + 1u);
            b = composite(b, centre_b, x, q, c, pos + 1u);
        }
        {
            let x = subgroupBroadcast(xyo, 1u);
            let q = subgroupBroadcast(conic, 1u);
            let c = subgroupBroadcast(color, 1u);
            a = composite(a, centre_a, x, q, c, pos + 2u);
            b = composite(b, centre_b, x, q, c, pos + 2u);
        }
        {
            let x = subgroupBroadcast(xyo, 2u);
            let q = subgroupBroadcast(conic, 2u);
            let c = subgroupBroadcast(color, 2u);
            a = composite(a, centre_a, x, q, c, pos + 3u);
            b = composite(b, centre_b, x, q, c, pos + 3u);
        }
        {
            let x = subgroupBroadcast(xyo, 3u);
            let q = subgroupBroadcast(conic, 3u);
            let c = subgroupBroadcast(color, 3u);
            a = composite(a, centre_a, x, q, c, pos + 4u);
            b = composite(b, centre_b, x, q, c, pos + 4u);
        }
        {
            let x = subgroupBroadcast(xyo, 4u);
            let q = subgroupBroadcast(conic, 4u);
            let c = subgroupBroadcast(color, 4u);
            a = composite(a, centre_a, x, q, c, pos + 5u);
            b = composite(b, centre_b, x, q, c, pos + 5u);
        }
        {
            let x = subgroupBroadcast(xyo, 5u);
            let q = subgroupBroadcast(conic, 5u);
            let c = subgroupBroadcast(color, 5u);
            a = composite(a, centre_a, x, q, c, pos + 6u);
            b = composite(b, centre_b, x, q, c, pos + 6u);
        }
        {
            let x = subgroupBroadcast(xyo, 6u);
            let q = subgroupBroadcast(conic, 6u);
            let c = subgroupBroadcast(color, 6u);
            a = composite(a, centre_a, x, q, c, pos + 7u);
            b = composite(b, centre_b, x, q, c, pos + 7u);
        }
        {
            let x = subgroupBroadcast(xyo, 7u);
            let q = subgroupBroadcast(conic, 7u);
            let c = subgroupBroadcast(color, 7u);
            a = composite(a, centre_a, x, q, c, pos + 8u);
            b = composite(b, centre_b, x, q, c, pos + 8u);
        }
    }
    write_pixel(pix_a, a);
    write_pixel(pix_b, b);
}
