//! Every WGSL kernel parses and validates with naga, declares exactly the bindings its Rust
//! launch code declares, and the shared constants agree with `splat::constants`.

use splat::constants as c;
use splat::gpu::kernels::{all_specs, check_spec, common_constant};

#[test]
fn every_kernel_validates_and_matches_its_bindings() {
    let errors: Vec<String> = all_specs().iter().filter_map(|spec| check_spec(spec).err()).collect();
    assert!(errors.is_empty(), "{}", errors.join("\n"));
}

#[test]
fn every_shader_file_is_covered_by_a_spec() {
    let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/../shaders");
    for entry in std::fs::read_dir(dir).unwrap() {
        let name = entry.unwrap().file_name().into_string().unwrap();
        let include = splat::gpu::kernels::INCLUDES.iter().any(|(n, _)| *n == name);
        if name == "common.wgsl" || include || !name.ends_with(".wgsl") {
            continue;
        }
        assert!(all_specs().iter().any(|s| s.file == name), "{name} has no KernelSpec in splat::gpu::kernels::REGISTRY");
    }
}

#[test]
fn every_include_is_pulled_in_by_a_kernel() {
    for (name, text) in splat::gpu::kernels::INCLUDES {
        let users: Vec<&str> = all_specs().iter().filter(|s| s.source.lines().any(|l| l.trim() == format!("#include {name}"))).map(|s| s.file).collect();
        assert!(!users.is_empty(), "{name} is #include'd by no kernel");
        // The composed source carries the snippet's text (its first declaration line).
        let first = text.lines().find(|l| !l.trim().is_empty() && !l.trim_start().starts_with("//") && !l.trim_start().starts_with('#')).unwrap();
        for spec in all_specs().iter().filter(|s| users.contains(&s.file)) {
            assert!(splat::gpu::kernels::compose(spec).contains(first), "{}: {name} not expanded", spec.file);
        }
    }
}

#[test]
fn a_wrong_binding_declaration_is_caught() {
    // The checker itself must be able to fail: declare one binding too few.
    let spec = splat::gpu::kernels::KernelSpec {
        bindings: &splat::gpu::kernels::PROJECT.bindings[..7],
        ..splat::gpu::kernels::PROJECT
    };
    assert!(check_spec(&spec).is_err());
}

#[test]
fn shader_constants_match_rust() {
    let f = |name: &str| common_constant(name).unwrap_or_else(|| panic!("{name} missing in common.wgsl"));
    let pairs: [(&str, f64); 18] = [
        ("TILE_SIZE", c::TILE_SIZE as f64),
        ("EPS2D", c::EPS2D as f64),
        ("SIGMA_EXTENT", c::SIGMA_EXTENT as f64),
        ("NEAR_PLANE", c::NEAR_PLANE as f64),
        ("FAR_PLANE", c::FAR_PLANE as f64),
        ("ALPHA_MAX", c::ALPHA_MAX as f64),
        ("ALPHA_MIN", c::ALPHA_MIN as f64),
        ("TRANSMITTANCE_MIN", c::TRANSMITTANCE_MIN as f64),
        ("EIGEN_DISCRIMINANT_MIN", c::EIGEN_DISCRIMINANT_MIN as f64),
        ("WG_SIZE", c::WG_SIZE as f64),
        ("LOSS_RUN", c::LOSS_RUN as f64),
        ("RADIX_BITS", c::RADIX_BITS as f64),
        ("RADIX_BUCKETS", c::RADIX_BUCKETS as f64),
        ("RADIUS_BITS", c::RADIUS_BITS as f64),
        ("RADIUS_MAX", c::RADIUS_MAX as f64),
        ("OUTPUT_PLANES", c::OUTPUT_PLANES as f64),
        ("ALPHA_PLANE", c::ALPHA_PLANE as f64),
        ("DEPTH_PLANE", c::DEPTH_PLANE as f64),
    ];
    for (name, rust) in pairs {
        assert_eq!(f(name) as f32, rust as f32, "{name}: shader vs splat::constants");
    }
    assert_eq!(f("CULLED_KEY") as u32, c::CULLED_KEY);
}

#[test]
fn kernel_local_constants_match_rust() {
    use splat::gpu::kernels::{kernel_constant, BENCH_FMA, ISECT_ARGS, SCAN_BLOCKS, SORT_SCATTER};
    let get = |spec, name| kernel_constant(spec, name).unwrap_or_else(|| panic!("{name} missing"));
    assert_eq!(get(&BENCH_FMA, "FMA_ITERS") as u64, splat::gpu::kernels::BENCH_FMA_ITERS);
    assert_eq!(get(&BENCH_FMA, "FMA_CHAINS") as u64, splat::gpu::kernels::BENCH_FMA_CHAINS);
    for long_runs in [false, true] {
        let f = splat::gpu::kernels::ShaderFeatures { long_runs, ..Default::default() };
        let get = |spec, name| splat::gpu::kernels::kernel_constant_with(spec, f, name).unwrap_or_else(|| panic!("{name} missing"));
        let per_thread = if long_runs { c::SORT_KEYS_PER_THREAD_CPU } else { c::SORT_KEYS_PER_THREAD };
        assert_eq!(get(&SORT_SCATTER, "KEYS_PER_THREAD") as u32, per_thread);
        assert_eq!(get(&SORT_SCATTER, "SORT_BLOCK") as u32, f.sort_block());
        assert_eq!(get(&SORT_SCATTER, "SORT_WG") as u32, f.sort_threads());
        // One thread per digit clears and writes a block's histogram.
        assert!(f.sort_threads() >= c::RADIX_BUCKETS);
        assert_eq!(get(&ISECT_ARGS, "SORT_BLOCK_KEYS") as u32, f.sort_block());
        let scan_run = if long_runs { c::SCAN_RUN_CPU } else { c::SCAN_RUN };
        assert_eq!(get(&SCAN_BLOCKS, "SCAN_RUN") as u32, scan_run);
        assert_eq!(get(&SCAN_BLOCKS, "SCAN_BLOCK") as u32, f.scan_block());
        // The scatter's per-thread digit counts are 16-bit halves: a block must stay below 2^16.
        assert!(f.sort_block() < 1 << 16);
    }
    assert_eq!(get(&splat::backward::GRAD_ABS_MAX, "ABS_MAX_RUN") as u32, c::ABS_MAX_RUN);
    assert_eq!(get(&splat::backward::FIXED_TO_FLOAT, "FIXED_FRACTION_BITS") as i32, splat::fixed_point::FIXED_FRACTION_BITS);
    assert_eq!(get(&splat::backward::FIXED_TO_FLOAT, "FIXED_SHIFT_LIMIT") as i32, splat::fixed_point::FIXED_SHIFT_LIMIT);
    // The backward kernels' strides of the gradient buffers the host reads and clears.
    use splat::backward::{POSE_PARTIAL_STRIDE, PROJECT_BWD, RASTERIZE_BWD, RASTERIZE_BWD_SUBGROUP, SH_BWD, V_PROJECTED_STRIDE};
    for spec in [&PROJECT_BWD, &SH_BWD, &RASTERIZE_BWD, &RASTERIZE_BWD_SUBGROUP] {
        assert_eq!(get(spec, "V_STRIDE") as usize, V_PROJECTED_STRIDE, "{}", spec.file);
    }
    assert_eq!(get(&PROJECT_BWD, "POSE_PARTIAL_STRIDE") as usize, POSE_PARTIAL_STRIDE);
    for spec in [&splat::gpu::kernels::RASTERIZE_SUBGROUP, &splat::backward::RASTERIZE_BWD_SUBGROUP] {
        assert_eq!(get(spec, "SG_BATCH") as u32, splat::gpu::SUBGROUP_WALK_BATCH, "{}", spec.file);
    }
}
