// Tile intersection counting: how many 16x16 tiles each Gaussian's footprint touches, in depth
// order (entry s is the s-th nearest Gaussian), so that the exclusive scan of the counts gives
// each Gaussian's slot range in the intersection list. One thread per entry; entry n is 0 so
// that the scan's last element is the total. CPU twin: splat::reference::tile_lists.

@group(0) @binding(0) var<uniform> camera: Camera;
@group(0) @binding(1) var<storage, read> projected: array<Projected>; // [n]
@group(0) @binding(2) var<storage, read> depth_ids: array<u32>;      // [n], depth-sorted ids
@group(0) @binding(3) var<storage, read_write> counts: array<u32>;   // [n + 1]

@compute @workgroup_size(WG_SIZE)
fn tile_count(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
              @builtin(local_invocation_index) lid: u32) {
    let s = block_index(wid, nwg) * WG_SIZE + lid;
    let n = camera.num_gaussians;
    if s > n {
        return;
    }
    var count = 0u;
    if s < n {
        let p = projected[depth_ids[s]];
        if p.radii != 0u {
            let r = tile_rect(p.xy, projected_radii(p), camera.tile_count);
            count = (r.z - r.x) * (r.w - r.y);
        }
    }
    counts[s] = count;
}
