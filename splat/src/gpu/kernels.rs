//! Every WGSL kernel, its binding layout declared once ([`KernelSpec`]), and its pipeline.
//!
//! Each kernel file in `shaders/` is compiled with `shaders/common.wgsl` prepended. The
//! layouts here are the only place bindings are declared on the Rust side; [`check_spec`]
//! reflects the shader with naga and checks that it declares exactly these bindings (and that
//! uniform struct sizes match their Rust mirrors), and a test runs it for every kernel.

use std::collections::HashMap;

use super::uniforms::{CameraUniform, IsectParams, LengthParams, SortParams};
use super::{grid, run_pass, GpuContext};

/// How a kernel binds one resource (group 0, binding = position in the list).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Binding {
    /// A uniform buffer holding a struct of this many bytes.
    Uniform(usize),
    /// A read-only storage buffer.
    Storage,
    /// A read-write storage buffer.
    StorageRw,
}

/// One compute entry point and its bindings.
#[derive(Debug)]
pub struct KernelSpec {
    /// File name under `shaders/`.
    pub file: &'static str,
    pub source: &'static str,
    pub entry: &'static str,
    pub bindings: &'static [Binding],
}

/// The text of a file in `shaders/`, embedded at build time.
macro_rules! shader {
    ($file:literal) => {
        include_str!(concat!(env!("CARGO_MANIFEST_DIR"), "/../shaders/", $file))
    };
}
pub(crate) use shader;

/// A [`KernelSpec`] for the entry point `entry` of the file `file` in `shaders/` (the file
/// named once, for both its name and its embedded text).
macro_rules! kernel_spec {
    ($file:literal, $entry:literal, $bindings:expr) => {
        $crate::gpu::kernels::KernelSpec { file: $file, source: $crate::gpu::kernels::shader!($file), entry: $entry, bindings: $bindings }
    };
}
pub(crate) use kernel_spec;

/// Declarations shared by every kernel.
pub const COMMON: &str = shader!("common.wgsl");

/// Snippets that kernel files pull in with an `#include NAME` line: bindings and helpers that
/// some kernels share (not a kernel themselves).
pub const INCLUDES: &[(&str, &str)] = &[
    ("sh_bands.wgsl", shader!("sh_bands.wgsl")),
    ("rasterize_bindings.wgsl", shader!("rasterize_bindings.wgsl")),
    ("rasterize_bwd_bindings.wgsl", shader!("rasterize_bwd_bindings.wgsl")),
    ("loss_window.wgsl", shader!("loss_window.wgsl")),
    ("fixed_point.wgsl", shader!("fixed_point.wgsl")),
];

use Binding::{Storage as R, StorageRw as W, Uniform as U};

const CAMERA: Binding = U(std::mem::size_of::<CameraUniform>());
const LENGTH: Binding = U(std::mem::size_of::<LengthParams>());
const ISECT: Binding = U(std::mem::size_of::<IsectParams>());
const SORT: Binding = U(std::mem::size_of::<SortParams>());

pub const PROJECT: KernelSpec = kernel_spec!("project.wgsl", "project", &[CAMERA, R, R, R, R, W, W, W]);
pub const SH_TO_COLOR: KernelSpec = kernel_spec!("sh.wgsl", "sh_to_color", &[CAMERA, R, R, R, R, R, W]);
pub const TILE_COUNT: KernelSpec = kernel_spec!("tile_count.wgsl", "tile_count", &[CAMERA, R, R, W]);
const SCAN_BINDINGS: &[Binding] = &[LENGTH, W, W];
pub const SCAN_BLOCKS: KernelSpec = kernel_spec!("prefix_sum.wgsl", "scan_blocks", SCAN_BINDINGS);
pub const ADD_BLOCK_OFFSETS: KernelSpec = kernel_spec!("prefix_sum.wgsl", "add_block_offsets", SCAN_BINDINGS);
pub const ISECT_ARGS: KernelSpec = kernel_spec!("isect_args.wgsl", "isect_args", &[ISECT, R, W, W]);
pub const TILE_KEYS: KernelSpec = kernel_spec!("tile_keys.wgsl", "tile_keys", &[CAMERA, ISECT, R, R, R, W, W]);
const SORT_BINDINGS: &[Binding] = &[SORT, R, R, R, W, W, W, W];
pub const SORT_HISTOGRAM: KernelSpec = kernel_spec!("radix_sort.wgsl", "sort_histogram", SORT_BINDINGS);
pub const SORT_SCATTER: KernelSpec = kernel_spec!("radix_sort.wgsl", "sort_scatter", SORT_BINDINGS);
pub const TILE_RANGES: KernelSpec = kernel_spec!("tile_ranges.wgsl", "tile_ranges", &[R, R, W]);
pub const RASTERIZE: KernelSpec = kernel_spec!("rasterize.wgsl", "rasterize", &[CAMERA, R, R, R, R, W, W, W]);

/// [`RASTERIZE`]'s per-subgroup walk ([`crate::gpu::Rasterizer::Subgroup`]).
pub const RASTERIZE_SUBGROUP: KernelSpec = kernel_spec!("rasterize_subgroup.wgsl", "rasterize", RASTERIZE.bindings);

/// Arithmetic-peak probe used by `splat bench` (not part of rendering).
pub const BENCH_FMA: KernelSpec = kernel_spec!("bench_fma.wgsl", "bench_fma", &[W]);
/// Storage-access probe used by `splat bench` (not part of rendering).
pub const BENCH_COPY: KernelSpec = kernel_spec!("bench_copy.wgsl", "bench_copy", &[R, W]);
/// Iterations and independent vec4 chains per thread of `bench_fma.wgsl`.
pub const BENCH_FMA_ITERS: u64 = 1024;
pub const BENCH_FMA_CHAINS: u64 = 4;

pub const SCATTER_ADD: KernelSpec = kernel_spec!("scatter_add.wgsl", "scatter_add", &[LENGTH, R, R, W]);

/// Every kernel of every stage, for validation: the forward rasterizer's here, the fitting
/// stages' beside their launch code. A new stage adds its list here.
pub const REGISTRY: &[&[&KernelSpec]] = &[FORWARD, crate::backward::SPECS, crate::fit::loss::SPECS, crate::fit::adam::SPECS, crate::fit::mcmc::SPECS];

/// All kernels of [`REGISTRY`], flattened.
pub fn all_specs() -> Vec<&'static KernelSpec> {
    REGISTRY.iter().flat_map(|list| list.iter().copied()).collect()
}

/// The forward rasterizer's kernels (and the benchmark probes).
pub const FORWARD: &[&KernelSpec] = &[
    &PROJECT,
    &SH_TO_COLOR,
    &TILE_COUNT,
    &SCAN_BLOCKS,
    &ADD_BLOCK_OFFSETS,
    &ISECT_ARGS,
    &TILE_KEYS,
    &SORT_HISTOGRAM,
    &SORT_SCATTER,
    &TILE_RANGES,
    &RASTERIZE,
    &RASTERIZE_SUBGROUP,
    &SCATTER_ADD,
    &BENCH_FMA,
    &BENCH_COPY,
];

/// Adapter features a kernel's source may depend on, resolved by [`compose_with`].
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub struct ShaderFeatures {
    /// `atomic<f32>` add is available (`#if FLOAT_ATOMICS` blocks).
    pub float_atomics: bool,
    /// Subgroup operations are available (`#if SUBGROUPS` blocks; wgpu `Features::SUBGROUP`).
    pub subgroups: bool,
    /// The walk's backward sums over the subgroup by constant-lane broadcasts (`#if
    /// LANE_SUMS`; [`crate::gpu::lane_sums_fit`]).
    pub lane_sums: bool,
    /// The radix sort and the prefix sum give each thread a long serial run
    /// ([`crate::constants::SORT_KEYS_PER_THREAD_CPU`] keys, [`crate::constants::SCAN_RUN_CPU`]
    /// elements; `#if LONG_RUNS`; CPU adapters).
    pub long_runs: bool,
    /// The rasterizer's backward sums gradients in fixed point, the same bits on every run
    /// (`#if DETERMINISTIC`; a run's choice, not the adapter's: [`crate::backward`]).
    pub deterministic: bool,
    /// Which rasterizer kernels to build (a choice of file, not an `#if` flag).
    pub rasterizer: crate::gpu::Rasterizer,
}

impl ShaderFeatures {
    /// Every combination of the `#if` flags, for validating all variants of every kernel (the
    /// rasterizer is a choice of file: each file has its own spec in the registry).
    pub const ALL: [ShaderFeatures; 32] = {
        let none = ShaderFeatures {
            float_atomics: false,
            subgroups: false,
            lane_sums: false,
            long_runs: false,
            deterministic: false,
            rasterizer: crate::gpu::Rasterizer::Workgroup,
        };
        let mut all = [none; 32];
        let mut i = 0;
        while i < all.len() {
            all[i].float_atomics = i & 1 != 0;
            all[i].subgroups = i & 2 != 0;
            all[i].lane_sums = i & 4 != 0;
            all[i].long_runs = i & 8 != 0;
            all[i].deterministic = i & 16 != 0;
            i += 1;
        }
        all
    };

    /// What `ctx`'s device was opened with (float-atomic sums in the backward).
    pub fn of(ctx: &crate::gpu::GpuContext) -> Self {
        ShaderFeatures {
            float_atomics: ctx.float_atomics,
            subgroups: ctx.subgroups,
            lane_sums: crate::gpu::lane_sums_fit(&ctx.info, ctx.subgroups),
            long_runs: ctx.info.device_type == wgpu::DeviceType::Cpu,
            deterministic: false,
            rasterizer: ctx.rasterizer,
        }
    }

    /// Keys per workgroup block of the radix sort built with these features.
    pub fn sort_block(&self) -> u32 {
        crate::constants::sort_block(self.long_runs)
    }

    /// Threads per workgroup of the radix sort built with these features.
    pub fn sort_threads(&self) -> u32 {
        crate::constants::sort_threads(self.long_runs)
    }

    /// Elements per workgroup block of the prefix sum built with these features.
    pub fn scan_block(&self) -> u32 {
        crate::constants::scan_block(self.long_runs)
    }

    fn flag(&self, name: &str) -> Option<bool> {
        match name {
            "FLOAT_ATOMICS" => Some(self.float_atomics),
            "SUBGROUPS" => Some(self.subgroups),
            "LANE_SUMS" => Some(self.lane_sums),
            "LONG_RUNS" => Some(self.long_runs),
            "DETERMINISTIC" => Some(self.deterministic),
            _ => None,
        }
    }
}

/// The full WGSL source of a kernel file without optional features.
pub fn compose(spec: &KernelSpec) -> String {
    compose_with(spec, ShaderFeatures::default())
}

/// The full WGSL source of a kernel file: common declarations, then the file, with its
/// `#include NAME` lines replaced by [`INCLUDES`] (not nested) and then its `#if FLAG` /
/// `#else` / `#endif` lines (nestable; an included snippet may hold them too) resolved for
/// `features`.
pub fn compose_with(spec: &KernelSpec, features: ShaderFeatures) -> String {
    let mut out = String::with_capacity(COMMON.len() + spec.source.len() + 1);
    out.push_str(COMMON);
    out.push('\n');
    // Whether each open `#if` block's current branch is kept, outermost first.
    let mut open: Vec<bool> = Vec::new();
    for line in expand_includes(spec) {
        let t = line.trim();
        let keep = open.iter().all(|k| *k);
        if let Some(flag) = t.strip_prefix("#if ") {
            open.push(
                features
                    .flag(flag.trim())
                    .unwrap_or_else(|| panic!("{}: unknown shader flag `{flag}`", spec.file)),
            );
        } else if t == "#else" {
            let top = open.last_mut().unwrap_or_else(|| panic!("{}: `#else` outside `#if`", spec.file));
            *top = !*top;
        } else if t == "#endif" {
            open.pop().unwrap_or_else(|| panic!("{}: `#endif` outside `#if`", spec.file));
        } else if keep {
            out.push_str(line);
            out.push('\n');
        }
        if t.starts_with('#') {
            out.push('\n'); // keep line numbers of naga errors meaningful
        }
    }
    assert!(open.is_empty(), "{}: `#if` without `#endif`", spec.file);
    out
}

/// The kernel file's lines with each `#include NAME` line replaced by the snippet's lines.
fn expand_includes(spec: &KernelSpec) -> Vec<&'static str> {
    let mut lines = Vec::with_capacity(spec.source.lines().count());
    for line in spec.source.lines() {
        match line.trim().strip_prefix("#include ") {
            Some(name) => {
                let (_, text) = INCLUDES
                    .iter()
                    .find(|(n, _)| *n == name.trim())
                    .unwrap_or_else(|| panic!("{}: unknown include `{name}`", spec.file));
                lines.extend(text.lines());
            }
            None => lines.push(line),
        }
    }
    lines
}

/// Parses and validates a kernel's source (one feature variant) with naga.
pub fn parse_and_validate(spec: &KernelSpec, features: ShaderFeatures) -> Result<naga::Module, String> {
    let source = compose_with(spec, features);
    let module = naga::front::wgsl::parse_str(&source)
        .map_err(|e| format!("{}: {}", spec.file, e.emit_to_string(&source)))?;
    naga::valid::Validator::new(naga::valid::ValidationFlags::all(), naga::valid::Capabilities::all())
        .validate(&module)
        .map_err(|e| format!("{}: {}", spec.file, e.emit_to_string(&source)))?;
    Ok(module)
}

/// Checks, for every feature variant, that the shader declares exactly `spec.bindings`
/// (group 0, in order, same kind, same uniform size) and has the entry point.
pub fn check_spec(spec: &KernelSpec) -> Result<(), String> {
    ShaderFeatures::ALL.iter().try_for_each(|f| check_variant(spec, *f))
}

fn check_variant(spec: &KernelSpec, features: ShaderFeatures) -> Result<(), String> {
    let module = parse_and_validate(spec, features)?;
    if !module.entry_points.iter().any(|e| e.name == spec.entry) {
        return Err(format!("{}: no entry point `{}`", spec.file, spec.entry));
    }
    let mut layouter = naga::proc::Layouter::default();
    layouter.update(module.to_ctx()).map_err(|e| format!("{}: layout: {e}", spec.file))?;
    let mut found: HashMap<u32, Binding> = HashMap::new();
    for (_, var) in module.global_variables.iter() {
        let Some(rb) = &var.binding else { continue };
        if rb.group != 0 {
            return Err(format!("{}: `{:?}` uses group {}", spec.file, var.name, rb.group));
        }
        let kind = match var.space {
            naga::AddressSpace::Uniform => Binding::Uniform(layouter[var.ty].size as usize),
            naga::AddressSpace::Storage { access } if access == naga::StorageAccess::LOAD => Binding::Storage,
            naga::AddressSpace::Storage { .. } => Binding::StorageRw,
            other => return Err(format!("{}: `{:?}` in unsupported space {other:?}", spec.file, var.name)),
        };
        found.insert(rb.binding, kind);
    }
    let declared: HashMap<u32, Binding> =
        spec.bindings.iter().enumerate().map(|(i, b)| (i as u32, *b)).collect();
    if found != declared {
        let mut f: Vec<_> = found.into_iter().collect();
        f.sort_by_key(|(i, _)| *i);
        return Err(format!(
            "{} ({}, {features:?}): shader declares {f:?}, Rust declares {:?}",
            spec.file, spec.entry, spec.bindings
        ));
    }
    Ok(())
}

/// A scalar constant declared in `shaders/common.wgsl`, as f64 (for the constants test).
pub fn common_constant(name: &str) -> Option<f64> {
    constant_in(COMMON, name)
}

/// A scalar constant declared in a kernel's composed source, as f64.
pub fn kernel_constant(spec: &KernelSpec, name: &str) -> Option<f64> {
    kernel_constant_with(spec, ShaderFeatures::default(), name)
}

/// [`kernel_constant`] in one feature variant of the kernel.
pub fn kernel_constant_with(spec: &KernelSpec, features: ShaderFeatures, name: &str) -> Option<f64> {
    constant_in(&compose_with(spec, features), name)
}

fn constant_in(source: &str, name: &str) -> Option<f64> {
    let module = naga::front::wgsl::parse_str(source).ok()?;
    let (_, c) = module.constants.iter().find(|(_, c)| c.name.as_deref() == Some(name))?;
    match module.global_expressions[c.init] {
        naga::Expression::Literal(naga::Literal::F32(v)) => Some(v as f64),
        naga::Expression::Literal(naga::Literal::U32(v)) => Some(v as f64),
        naga::Expression::Literal(naga::Literal::I32(v)) => Some(v as f64),
        naga::Expression::Literal(naga::Literal::AbstractFloat(v)) => Some(v),
        naga::Expression::Literal(naga::Literal::AbstractInt(v)) => Some(v as f64),
        _ => None,
    }
}

/// A compute pipeline with its bind group layout, built from a [`KernelSpec`].
pub struct Kernel {
    pub spec: &'static KernelSpec,
    pub layout: wgpu::BindGroupLayout,
    pub pipeline: wgpu::ComputePipeline,
}

fn layout_for(device: &wgpu::Device, spec: &KernelSpec) -> wgpu::BindGroupLayout {
    let entries: Vec<wgpu::BindGroupLayoutEntry> = spec
        .bindings
        .iter()
        .enumerate()
        .map(|(i, b)| wgpu::BindGroupLayoutEntry {
            binding: i as u32,
            visibility: wgpu::ShaderStages::COMPUTE,
            ty: wgpu::BindingType::Buffer {
                ty: match b {
                    Binding::Uniform(_) => wgpu::BufferBindingType::Uniform,
                    Binding::Storage => wgpu::BufferBindingType::Storage { read_only: true },
                    Binding::StorageRw => wgpu::BufferBindingType::Storage { read_only: false },
                },
                has_dynamic_offset: false,
                min_binding_size: None,
            },
            count: None,
        })
        .collect();
    device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor { label: Some(spec.entry), entries: &entries })
}

impl Kernel {
    /// A standalone pipeline (for kernels outside [`Kernels`], e.g. the benchmark probe).
    pub fn standalone(device: &wgpu::Device, spec: &'static KernelSpec) -> Self {
        Self::standalone_with(device, spec, ShaderFeatures::default())
    }

    /// A standalone pipeline for one feature variant of the kernel's source.
    pub fn standalone_with(device: &wgpu::Device, spec: &'static KernelSpec, features: ShaderFeatures) -> Self {
        let module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some(spec.file),
            source: wgpu::ShaderSource::Wgsl(compose_with(spec, features).into()),
        });
        Kernel::new(device, &module, layout_for(device, spec), spec)
    }

    /// `layout` must have been made by [`layout_for`] from a spec with the same bindings; entry
    /// points of one file share it, so a bind group serves all of them.
    fn new(device: &wgpu::Device, module: &wgpu::ShaderModule, layout: wgpu::BindGroupLayout, spec: &'static KernelSpec) -> Self {
        let pipeline_layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some(spec.entry),
            bind_group_layouts: &[Some(&layout)],
            immediate_size: 0,
        });
        let pipeline = device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
            label: Some(spec.entry),
            layout: Some(&pipeline_layout),
            module,
            entry_point: Some(spec.entry),
            compilation_options: Default::default(),
            cache: None,
        });
        Kernel { spec, layout, pipeline }
    }

    /// Records one launch over an `(x, y)` workgroup grid with `bind` at group 0.
    pub fn record(&self, pass: &mut wgpu::ComputePass<'_>, bind: &wgpu::BindGroup, (x, y): (u32, u32)) {
        pass.set_pipeline(&self.pipeline);
        pass.set_bind_group(0, bind, &[]);
        pass.dispatch_workgroups(x, y, 1);
    }

    /// Records one launch of `workgroups` blocks (at least one), folded into y past the
    /// per-dimension limit ([`grid`]).
    pub fn record_blocks(&self, pass: &mut wgpu::ComputePass<'_>, bind: &wgpu::BindGroup, workgroups: u32) {
        self.record(pass, bind, grid(workgroups.max(1)));
    }

    /// [`Kernel::record_blocks`] in a pass of its own, submitted (standalone launches: tests
    /// and tools).
    pub fn run_once(&self, ctx: &GpuContext, bind: &wgpu::BindGroup, workgroups: u32) {
        run_pass(ctx, |pass| self.record_blocks(pass, bind, workgroups));
    }

    /// A bind group over whole buffers, one per declared binding, in order.
    pub fn bind(&self, device: &wgpu::Device, buffers: &[&wgpu::Buffer]) -> wgpu::BindGroup {
        let resources: Vec<_> = buffers.iter().map(|b| b.as_entire_binding()).collect();
        self.bind_resources(device, &resources)
    }

    /// A bind group over arbitrary buffer bindings (slices), one per declared binding.
    pub fn bind_resources(&self, device: &wgpu::Device, resources: &[wgpu::BindingResource]) -> wgpu::BindGroup {
        assert_eq!(
            resources.len(),
            self.spec.bindings.len(),
            "{} ({}) takes {} bindings",
            self.spec.file,
            self.spec.entry,
            self.spec.bindings.len()
        );
        let entries: Vec<_> = resources
            .iter()
            .enumerate()
            .map(|(i, r)| wgpu::BindGroupEntry { binding: i as u32, resource: r.clone() })
            .collect();
        device.create_bind_group(&wgpu::BindGroupDescriptor { label: Some(self.spec.entry), layout: &self.layout, entries: &entries })
    }
}

/// All pipelines of the forward rasterizer, compiled once per process (shader compilation on
/// lavapipe takes a noticeable fraction of a second per module).
pub struct Kernels {
    pub project: Kernel,
    pub sh_to_color: Kernel,
    pub tile_count: Kernel,
    pub scan_blocks: Kernel,
    pub add_block_offsets: Kernel,
    pub isect_args: Kernel,
    pub tile_keys: Kernel,
    pub sort_histogram: Kernel,
    pub sort_scatter: Kernel,
    pub tile_ranges: Kernel,
    pub rasterize: Kernel,
    pub scatter_add: Kernel,
    /// The variant the kernels were built for.
    pub features: ShaderFeatures,
}

impl Kernels {
    pub fn new(device: &wgpu::Device, features: ShaderFeatures) -> Self {
        let mut modules: HashMap<&'static str, wgpu::ShaderModule> = HashMap::new();
        let mut layouts: HashMap<&'static [Binding], wgpu::BindGroupLayout> = HashMap::new();
        let mut make = |spec: &'static KernelSpec| {
            let module = modules.entry(spec.file).or_insert_with(|| {
                device.create_shader_module(wgpu::ShaderModuleDescriptor {
                    label: Some(spec.file),
                    source: wgpu::ShaderSource::Wgsl(compose_with(spec, features).into()),
                })
            });
            let layout = layouts.entry(spec.bindings).or_insert_with(|| layout_for(device, spec)).clone();
            Kernel::new(device, module, layout, spec)
        };
        Kernels {
            project: make(&PROJECT),
            sh_to_color: make(&SH_TO_COLOR),
            tile_count: make(&TILE_COUNT),
            scan_blocks: make(&SCAN_BLOCKS),
            add_block_offsets: make(&ADD_BLOCK_OFFSETS),
            isect_args: make(&ISECT_ARGS),
            tile_keys: make(&TILE_KEYS),
            sort_histogram: make(&SORT_HISTOGRAM),
            sort_scatter: make(&SORT_SCATTER),
            tile_ranges: make(&TILE_RANGES),
            rasterize: make(match features.rasterizer {
                crate::gpu::Rasterizer::Workgroup => &RASTERIZE,
                crate::gpu::Rasterizer::Subgroup => &RASTERIZE_SUBGROUP,
            }),
            scatter_add: make(&SCATTER_ADD),
            features,
        }
    }
}
