// Emits one (tile id, Gaussian id) pair per tile a Gaussian touches, in depth order, at the
// slots given by the scanned counts. A stable sort by tile id then leaves each tile's list
// depth-ordered (ties by Gaussian index). One thread per depth-sorted Gaussian.

@group(0) @binding(0) var<uniform> camera: Camera;
@group(0) @binding(1) var<uniform> params: IsectParams;
@group(0) @binding(2) var<storage, read> projected: array<Projected>; // [n]
@group(0) @binding(3) var<storage, read> depth_ids: array<u32>;      // [n]
@group(0) @binding(4) var<storage, read> offsets: array<u32>;        // [n + 1]
@group(0) @binding(5) var<storage, read_write> tile_ids: array<u32>; // [capacity]
@group(0) @binding(6) var<storage, read_write> isect_ids: array<u32>; // [capacity]

@compute @workgroup_size(WG_SIZE)
fn tile_keys(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
             @builtin(local_invocation_index) lid: u32) {
    let s = block_index(wid, nwg) * WG_SIZE + lid;
    if s >= params.n {
        return;
    }
    let g = depth_ids[s];
    let p = projected[g];
    if p.radii == 0u {
        return;
    }
    let r = tile_rect(p.xy, projected_radii(p), camera.tile_count);
    var slot = offsets[s];
    for (var ty = r.y; ty < r.w; ty++) {
        for (var tx = r.x; tx < r.z; tx++) {
            if slot < params.capacity {
                tile_ids[slot] = ty * camera.tile_count.x + tx;
                isect_ids[slot] = g;
            }
            slot++;
        }
    }
}
