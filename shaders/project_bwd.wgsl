// Backward of project.wgsl (gsplat fully_fused_projection_bwd: persp_proj_vjp,
// covar_world_to_cam_vjp, quat_scale_to_covar_vjp): per Gaussian, the gradients of the 2D
// mean, conic, depth and opacity become gradients of the mean, log-scales, quaternion and
// opacity logit, plus this Gaussian's share of the world-to-camera gradient, summed per
// workgroup. One thread per Gaussian; culled Gaussians get zeros.
// CPU twin: finite differences of splat::reference::render (splat/tests/gpu_backward.rs).

@group(0) @binding(0) var<uniform> camera: Camera;
@group(0) @binding(1) var<storage, read> means: array<f32>;          // [n][3]
@group(0) @binding(2) var<storage, read> log_scales: array<f32>;     // [n][3]
@group(0) @binding(3) var<storage, read> quats: array<f32>;          // [n][4]
@group(0) @binding(4) var<storage, read> projected: array<Projected>; // [n]
@group(0) @binding(5) var<storage, read> v_projected: array<f32>;    // [n][10]
@group(0) @binding(6) var<storage, read_write> v_means: array<f32>;      // [n][3]
@group(0) @binding(7) var<storage, read_write> v_log_scales: array<f32>; // [n][3]
@group(0) @binding(8) var<storage, read_write> v_quats: array<f32>;      // [n][4]
@group(0) @binding(9) var<storage, read_write> v_opacity_logits: array<f32>; // [n]
// Per workgroup: d/d w2c rows 0..2 as (R row | t) x 3 = 12 values.
@group(0) @binding(10) var<storage, read_write> v_w2c_partials: array<f32>; // [workgroups][12]

// Projected-space gradient values per Gaussian (splat::backward::V_PROJECTED_STRIDE).
const V_STRIDE: u32 = 10u;
// Values per workgroup in v_w2c_partials (splat::backward::POSE_PARTIAL_STRIDE).
const POSE_PARTIAL_STRIDE: u32 = 12u;

var<workgroup> wg_pose: array<array<vec4<f32>, 3>, WG_SIZE>;

// d L / d q for R(q) with q = (w, x, y, z) unit, given G = d L / d R (G[c][r] = G_rc).
fn quat_to_mat_vjp(q: vec4<f32>, g: mat3x3<f32>) -> vec4<f32> {
    let w = q.x;
    let x = q.y;
    let y = q.z;
    let z = q.w;
    // G_rc in row/column notation.
    let g00 = g[0][0]; let g10 = g[0][1]; let g20 = g[0][2];
    let g01 = g[1][0]; let g11 = g[1][1]; let g21 = g[1][2];
    let g02 = g[2][0]; let g12 = g[2][1]; let g22 = g[2][2];
    return 2.0 * vec4<f32>(
        x * (g21 - g12) + y * (g02 - g20) + z * (g10 - g01),
        -2.0 * x * (g11 + g22) + y * (g01 + g10) + z * (g02 + g20) + w * (g21 - g12),
        x * (g01 + g10) - 2.0 * y * (g00 + g22) + z * (g12 + g21) + w * (g02 - g20),
        x * (g02 + g20) + y * (g12 + g21) - 2.0 * z * (g00 + g11) + w * (g10 - g01),
    );
}

fn outer(a: vec3<f32>, b: vec3<f32>) -> mat3x3<f32> {
    // a b^T as columns b_j a.
    return mat3x3<f32>(a * b.x, a * b.y, a * b.z);
}

@compute @workgroup_size(WG_SIZE)
fn project_bwd(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
               @builtin(local_invocation_index) lid: u32) {
    let block = block_index(wid, nwg);
    let i = block * WG_SIZE + lid;
    var v_rot = mat3x3<f32>(vec3<f32>(0.0), vec3<f32>(0.0), vec3<f32>(0.0));
    var v_t = vec3<f32>(0.0);
    if i < camera.num_gaussians {
        var v_mean = vec3<f32>(0.0);
        var v_ls = vec3<f32>(0.0);
        var v_q = vec4<f32>(0.0);
        var v_logit = 0.0;
        let pr = projected[i];
        if pr.radii != 0u {
            let vp = i * V_STRIDE;
            let v_xy = vec2<f32>(v_projected[vp], v_projected[vp + 1u]);
            let v_conic = vec3<f32>(v_projected[vp + 2u], v_projected[vp + 3u], v_projected[vp + 4u]);
            let v_opacity = v_projected[vp + 5u];
            let v_depth = v_projected[vp + 9u];

            // Forward recomputation (project.wgsl).
            let mean = vec3<f32>(means[3u * i], means[3u * i + 1u], means[3u * i + 2u]);
            let rot = mat3x3<f32>(camera.w2c[0].xyz, camera.w2c[1].xyz, camera.w2c[2].xyz);
            let p = rot * mean + camera.w2c[3].xyz;
            let s = exp(vec3<f32>(log_scales[3u * i], log_scales[3u * i + 1u], log_scales[3u * i + 2u]));
            let q_raw = vec4<f32>(quats[4u * i], quats[4u * i + 1u], quats[4u * i + 2u], quats[4u * i + 3u]);
            let q_len = length(q_raw);
            let q = q_raw / q_len;
            let r = unit_quat_to_mat(q);
            let m = r * mat3x3<f32>(vec3<f32>(s.x, 0.0, 0.0), vec3<f32>(0.0, s.y, 0.0), vec3<f32>(0.0, 0.0, s.z));
            let cov_world = m * transpose(m);
            let cov_cam = rot * cov_world * transpose(rot);
            let f = camera.focal;
            let lim_pos = camera.fov_lim_pos;
            let lim_neg = camera.fov_lim_neg;
            let rz = 1.0 / p.z;
            let rz2 = rz * rz;
            let rz3 = rz2 * rz;
            let ratio = p.xy * rz;
            let t = p.z * min(lim_pos, max(-lim_neg, ratio));
            let jac = mat3x2<f32>(
                vec2<f32>(f.x * rz, 0.0),
                vec2<f32>(0.0, f.y * rz),
                vec2<f32>(-f.x * t.x * rz2, -f.y * t.y * rz2),
            );

            // Opacity logit: o = sigmoid(logit).
            v_logit = v_opacity * pr.opacity * (1.0 - pr.opacity);

            // Conic = inverse(cov2): d cov2 = -Q dQ' Q with the symmetric split of b.
            let qm = mat2x2<f32>(vec2<f32>(pr.conic.x, pr.conic.y), vec2<f32>(pr.conic.y, pr.conic.z));
            let v_qm = mat2x2<f32>(vec2<f32>(v_conic.x, 0.5 * v_conic.y), vec2<f32>(0.5 * v_conic.y, v_conic.z));
            let v_cov2 = -1.0 * (qm * v_qm * qm);

            // cov2 = J cov_cam J^T.
            let v_cov_cam = transpose(jac) * v_cov2 * jac;
            let v_jac = v_cov2 * jac * transpose(cov_cam) + transpose(v_cov2) * jac * cov_cam;

            // Mean in camera: from the 2D mean, the depth and J (with gsplat's clamp).
            var v_p = vec3<f32>(f.x * rz * v_xy.x, f.y * rz * v_xy.y,
                                -(f.x * p.x * v_xy.x + f.y * p.y * v_xy.y) * rz2 + v_depth);
            if ratio.x <= lim_pos.x && ratio.x >= -lim_neg.x {
                v_p.x += -f.x * rz2 * v_jac[2][0];
            } else {
                v_p.z += -f.x * rz3 * v_jac[2][0] * t.x;
            }
            if ratio.y <= lim_pos.y && ratio.y >= -lim_neg.y {
                v_p.y += -f.y * rz2 * v_jac[2][1];
            } else {
                v_p.z += -f.y * rz3 * v_jac[2][1] * t.y;
            }
            v_p.z += -f.x * rz2 * v_jac[0][0] - f.y * rz2 * v_jac[1][1]
                + 2.0 * f.x * t.x * rz3 * v_jac[2][0] + 2.0 * f.y * t.y * rz3 * v_jac[2][1];

            // cov_cam = W cov_world W^T and p = W mean + t.
            let v_cov_world = transpose(rot) * v_cov_cam * rot;
            v_rot = v_cov_cam * rot * transpose(cov_world) + transpose(v_cov_cam) * rot * cov_world + outer(v_p, mean);
            v_t = v_p;
            v_mean = transpose(rot) * v_p;

            // cov_world = M M^T, M = R S.
            let v_m = (v_cov_world + transpose(v_cov_world)) * m;
            let v_r = mat3x3<f32>(v_m[0] * s.x, v_m[1] * s.y, v_m[2] * s.z);
            let v_s = vec3<f32>(dot(r[0], v_m[0]), dot(r[1], v_m[1]), dot(r[2], v_m[2]));
            v_ls = v_s * s;
            let v_qn = quat_to_mat_vjp(q, v_r);
            v_q = (v_qn - dot(v_qn, q) * q) / q_len;
        }
        v_means[3u * i] = v_mean.x;
        v_means[3u * i + 1u] = v_mean.y;
        v_means[3u * i + 2u] = v_mean.z;
        v_log_scales[3u * i] = v_ls.x;
        v_log_scales[3u * i + 1u] = v_ls.y;
        v_log_scales[3u * i + 2u] = v_ls.z;
        v_quats[4u * i] = v_q.x;
        v_quats[4u * i + 1u] = v_q.y;
        v_quats[4u * i + 2u] = v_q.z;
        v_quats[4u * i + 3u] = v_q.w;
        v_opacity_logits[i] = v_logit;
    }

    // Workgroup sum of the pose gradient: rows of [v_R | v_t].
    let vr = transpose(v_rot);
    wg_pose[lid] = array<vec4<f32>, 3>(vec4<f32>(vr[0], v_t.x), vec4<f32>(vr[1], v_t.y), vec4<f32>(vr[2], v_t.z));
    workgroupBarrier();
    for (var stride = WG_SIZE / 2u; stride > 0u; stride = stride / 2u) {
        if lid < stride {
            let other = wg_pose[lid + stride];
            var mine = wg_pose[lid];
            mine[0] += other[0];
            mine[1] += other[1];
            mine[2] += other[2];
            wg_pose[lid] = mine;
        }
        workgroupBarrier();
    }
    if lid == 0u {
        let total = wg_pose[0];
        for (var row = 0u; row < 3u; row++) {
            let at = block * POSE_PARTIAL_STRIDE + 4u * row;
            v_w2c_partials[at] = total[row].x;
            v_w2c_partials[at + 1u] = total[row].y;
            v_w2c_partials[at + 2u] = total[row].z;
            v_w2c_partials[at + 3u] = total[row].w;
        }
    }
}
