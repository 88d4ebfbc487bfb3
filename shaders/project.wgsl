// Projection (gsplat fully_fused_projection_fwd): world Gaussians -> screen-space conics, EWA
// with a 0.3 px dilation, the footprint's half-widths (gsplat's tight, opacity-aware box, at
// most 3 sigma), and the depth sort keys. One thread per Gaussian.
// CPU twin: splat::reference::project_gaussian.

@group(0) @binding(0) var<uniform> camera: Camera;
@group(0) @binding(1) var<storage, read> means: array<f32>;        // [n][3]
@group(0) @binding(2) var<storage, read> log_scales: array<f32>;   // [n][3]
@group(0) @binding(3) var<storage, read> quats: array<f32>;        // [n][4] (w, x, y, z)
@group(0) @binding(4) var<storage, read> opacity_logits: array<f32>; // [n]
@group(0) @binding(5) var<storage, read_write> projected: array<Projected>; // [n]
@group(0) @binding(6) var<storage, read_write> depth_keys: array<u32>;      // [n]
@group(0) @binding(7) var<storage, read_write> depth_ids: array<u32>;       // [n]



fn cull(i: u32) {
    projected[i] = Projected(vec2<f32>(0.0), 0.0, 0.0, vec3<f32>(0.0), 0u);
    depth_keys[i] = CULLED_KEY;
}

@compute @workgroup_size(WG_SIZE)
fn project(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
           @builtin(local_invocation_index) lid: u32) {
    let i = block_index(wid, nwg) * WG_SIZE + lid;
    if i >= camera.num_gaussians {
        return;
    }
    depth_ids[i] = i;
    let mean = vec3<f32>(means[3u * i], means[3u * i + 1u], means[3u * i + 2u]);
    let rot = mat3x3<f32>(camera.w2c[0].xyz, camera.w2c[1].xyz, camera.w2c[2].xyz);
    let p = rot * mean + camera.w2c[3].xyz;
    if p.z < NEAR_PLANE || p.z > FAR_PLANE {
        cull(i);
        return;
    }

    // 3D covariance R S S^T R^T, rotated into the camera frame.
    let s = exp(vec3<f32>(log_scales[3u * i], log_scales[3u * i + 1u], log_scales[3u * i + 2u]));
    let q = vec4<f32>(quats[4u * i], quats[4u * i + 1u], quats[4u * i + 2u], quats[4u * i + 3u]);
    let m = unit_quat_to_mat(normalize(q)) * mat3x3<f32>(vec3<f32>(s.x, 0.0, 0.0), vec3<f32>(0.0, s.y, 0.0), vec3<f32>(0.0, 0.0, s.z));
    let cov_world = m * transpose(m);
    let cov_cam = rot * cov_world * transpose(rot);

    // EWA Jacobian with gsplat's clamp of x/z, y/z to the widened field of view.
    let size = vec2<f32>(camera.img_size);
    let f = camera.focal;
    let c = camera.principal;
    let rz = 1.0 / p.z;
    let t = p.z * min(camera.fov_lim_pos, max(-camera.fov_lim_neg, p.xy * rz));
    // J is 2x3; as a mat3x2 its columns are d(u,v)/dx, /dy, /dz.
    let jac = mat3x2<f32>(
        vec2<f32>(f.x * rz, 0.0),
        vec2<f32>(0.0, f.y * rz),
        vec2<f32>(-f.x * t.x * rz * rz, -f.y * t.y * rz * rz),
    );
    let cov2 = jac * cov_cam * transpose(jac);
    let a = cov2[0][0] + EPS2D;
    let b = cov2[1][0];
    let cc = cov2[1][1] + EPS2D;
    let det = a * cc - b * b;
    if det <= 0.0 {
        cull(i);
        return;
    }
    // The footprint: the bounding box of the ellipse at `extent` standard deviations (gsplat
    // fully_fused_projection: per axis sqrt of the covariance diagonal, capped by the largest
    // eigenvalue's), so long, thin and faint Gaussians touch fewer tiles.
    let opacity = 1.0 / (1.0 + exp(-opacity_logits[i]));
    let extent = projected_extent(opacity);
    let mid = 0.5 * (a + cc);
    let lambda = mid + sqrt(max(EIGEN_DISCRIMINANT_MIN, mid * mid - det));
    let exact = ceil(min(extent * sqrt(vec2<f32>(a, cc)), vec2<f32>(extent * sqrt(lambda))));
    let radii = min(exact, vec2<f32>(f32(RADIUS_MAX)));
    let xy = f * p.xy * rz + c;
    if !(exact.x > 0.0 && exact.y > 0.0) || any(xy + radii <= vec2<f32>(0.0)) || any(xy - radii >= size) {
        cull(i);
        return;
    }
    let rect = tile_rect(xy, radii, camera.tile_count);
    if rect.z <= rect.x || rect.w <= rect.y {
        cull(i);
        return;
    }
    let packed = vec2<u32>(radii);
    projected[i] = Projected(xy, p.z, opacity, vec3<f32>(cc / det, -b / det, a / det), packed.x | (packed.y << RADIUS_BITS));
    depth_keys[i] = bitcast<u32>(p.z);
}
