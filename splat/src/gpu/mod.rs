//! The wgpu side: adapter and device ([`GpuContext`]), kernel specs and pipelines
//! ([`kernels`]), and buffer helpers ([`buffers`]).

pub mod buffers;
pub mod kernels;
pub mod uniforms;

use thiserror::Error;

/// Environment variable that picks the adapter: an index into `splat adapters` or a
/// case-insensitive substring of the adapter name (e.g. `llvmpipe`, `nvidia`).
pub const ADAPTER_ENV: &str = "SPLAT_ADAPTER";
/// Set to turn subgroup operations off even where the adapter has them.
pub const NO_SUBGROUPS_ENV: &str = "SPLAT_NO_SUBGROUPS";
/// `workgroup` or `subgroup`: which rasterizer pair to use, overriding [`Rasterizer::choose`].
pub const RASTERIZER_ENV: &str = "SPLAT_RASTERIZER";
/// Gaussians a subgroup fetches per step in the per-subgroup walk (`SG_BATCH` in
/// `shaders/rasterize_subgroup.wgsl` and `rasterize_bwd_subgroup.wgsl`); the walk needs
/// subgroups at least this wide.
pub const SUBGROUP_WALK_BATCH: u32 = 8;

/// Whether the walk's backward may sum over the subgroup by broadcasting from each of its
/// [`SUBGROUP_WALK_BATCH`] lanes (`#if LANE_SUMS` in `rasterize_bwd_subgroup.wgsl`), which is
/// only right where every subgroup has exactly that many lanes.
pub fn lane_sums_fit(info: &wgpu::AdapterInfo, subgroups: bool) -> bool {
    subgroups && info.subgroup_min_size == SUBGROUP_WALK_BATCH && info.subgroup_max_size == SUBGROUP_WALK_BATCH
}

/// Which forward/backward rasterizer kernels a device runs. Both composite the same Gaussians
/// in the same order with the same per-pixel arithmetic.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub enum Rasterizer {
    /// gsplat's: each 16x16 workgroup loads 256-Gaussian batches into workgroup memory
    /// (`rasterize.wgsl`, `rasterize_bwd.wgsl`). Right for GPUs.
    #[default]
    Workgroup,
    /// Each subgroup walks the tile list on its own, fetching a Gaussian per lane and
    /// broadcasting it (`rasterize_subgroup.wgsl`, `rasterize_bwd_subgroup.wgsl`): no
    /// workgroup memory or barriers, which CPU drivers (lavapipe) emulate slowly.
    Subgroup,
}

impl Rasterizer {
    /// Both pairs, as `SPLAT_RASTERIZER` names them.
    pub const ALL: [Rasterizer; 2] = [Rasterizer::Workgroup, Rasterizer::Subgroup];

    /// The pair's name in `SPLAT_RASTERIZER` and in reports.
    pub fn name(self) -> &'static str {
        match self {
            Rasterizer::Workgroup => "workgroup",
            Rasterizer::Subgroup => "subgroup",
        }
    }

    /// [`Rasterizer::Subgroup`] on a CPU adapter with subgroups of at least
    /// [`SUBGROUP_WALK_BATCH`] lanes, [`Rasterizer::Workgroup`] otherwise; `SPLAT_RASTERIZER`
    /// overrides (an error where the adapter cannot run the walk).
    pub fn choose(info: &wgpu::AdapterInfo, subgroups: bool) -> Result<Self, GpuError> {
        let walk_ok = subgroups && info.subgroup_min_size >= SUBGROUP_WALK_BATCH;
        let wanted = std::env::var(RASTERIZER_ENV).ok();
        let wanted = wanted.as_deref().map(str::trim).filter(|w| !w.is_empty());
        let Some(wanted) = wanted else {
            let cpu = info.device_type == wgpu::DeviceType::Cpu;
            return Ok(if walk_ok && cpu { Rasterizer::Subgroup } else { Rasterizer::Workgroup });
        };
        let bad = |why: String| GpuError::BadSetting { var: RASTERIZER_ENV, value: wanted.into(), why };
        match Self::ALL.into_iter().find(|r| r.name() == wanted) {
            Some(Rasterizer::Subgroup) if !walk_ok => Err(bad(format!(
                "adapter {} has {} (the walk needs subgroups of at least {SUBGROUP_WALK_BATCH} lanes)",
                describe(info),
                if subgroups { format!("subgroups of {} lanes at least", info.subgroup_min_size) } else { "no subgroups in use".into() }
            ))),
            Some(r) => Ok(r),
            None => Err(bad(format!("expected one of {}", Self::ALL.map(Rasterizer::name).join(", ")))),
        }
    }
}
/// Most workgroups per dispatch dimension guaranteed by WebGPU (`maxComputeWorkgroupsPerDimension`).
pub const MAX_WORKGROUPS_PER_DIM: u32 = 65535;

#[derive(Debug, Error)]
pub enum GpuError {
    #[error(
        "no GPU adapter found (wgpu backends: Vulkan, Metal, DX12). On a machine without a GPU, \
         install Mesa's CPU Vulkan driver: `apt-get install -y mesa-vulkan-drivers`"
    )]
    NoAdapter,
    #[error("no adapter matches `{wanted}` (set by {source_name}); available: {available}")]
    NoMatch { wanted: String, source_name: String, available: String },
    #[error("requesting a device from {adapter}: {cause}")]
    Device { adapter: String, cause: wgpu::RequestDeviceError },
    #[error("{var}={value}: {why}")]
    BadSetting { var: &'static str, value: String, why: String },
    #[error("{what} would need {needed} bytes in one storage binding; adapter {adapter} allows {limit}")]
    BindingTooLarge { what: String, needed: u64, limit: u64, adapter: String },
}

/// A device and queue on the chosen adapter, with the features the kernels may use.
pub struct GpuContext {
    pub adapter: wgpu::Adapter,
    pub device: wgpu::Device,
    pub queue: wgpu::Queue,
    pub info: wgpu::AdapterInfo,
    /// Whether WGSL `atomic<f32>` add is available (`SHADER_FLOAT32_ATOMIC`); kernels that
    /// accumulate floats fall back to a compare-exchange loop otherwise.
    pub float_atomics: bool,
    /// Whether subgroup operations are available (`Features::SUBGROUP`); the backward pass
    /// then reduces over the subgroup before its workgroup atomics. `SPLAT_NO_SUBGROUPS=1`
    /// turns them off (to compare the two paths).
    pub subgroups: bool,
    /// The rasterizer pair this device runs ([`Rasterizer::choose`]).
    pub rasterizer: Rasterizer,
}

/// Short description of an adapter for lists and errors.
pub fn describe(info: &wgpu::AdapterInfo) -> String {
    format!("{} ({:?}, {:?})", info.name, info.backend, info.device_type)
}

fn instance() -> wgpu::Instance {
    let mut desc = wgpu::InstanceDescriptor::new_without_display_handle_from_env();
    if std::env::var_os("WGPU_BACKEND").is_none() {
        desc.backends = wgpu::Backends::VULKAN | wgpu::Backends::METAL | wgpu::Backends::DX12;
    }
    wgpu::Instance::new(desc)
}

/// Every adapter wgpu can see, in enumeration order.
pub fn list_adapters() -> Vec<wgpu::AdapterInfo> {
    let instance = instance();
    pollster::block_on(instance.enumerate_adapters(wgpu::Backends::all()))
        .iter()
        .map(|a| a.get_info())
        .collect()
}

impl GpuContext {
    /// Opens a device. `wanted` (or, when `None`, the `SPLAT_ADAPTER` variable) selects the
    /// adapter by index or name substring; otherwise a discrete GPU is preferred, then an
    /// integrated one, then anything else (lavapipe).
    pub fn new(wanted: Option<&str>) -> Result<Self, GpuError> {
        let instance = instance();
        let adapters = pollster::block_on(instance.enumerate_adapters(wgpu::Backends::all()));
        if adapters.is_empty() {
            return Err(GpuError::NoAdapter);
        }
        let env = std::env::var(ADAPTER_ENV).ok();
        let (wanted, source_name) = match (wanted, env.as_deref()) {
            (Some(w), _) => (Some(w.to_string()), "--adapter".to_string()),
            (None, Some(e)) => (Some(e.to_string()), ADAPTER_ENV.to_string()),
            (None, None) => (None, String::new()),
        };
        let adapter = match wanted {
            Some(w) => pick_named(&adapters, &w).ok_or_else(|| GpuError::NoMatch {
                wanted: w.clone(),
                source_name,
                available: adapters
                    .iter()
                    .enumerate()
                    .map(|(i, a)| format!("[{i}] {}", describe(&a.get_info())))
                    .collect::<Vec<_>>()
                    .join(", "),
            })?,
            None => pick_best(&adapters),
        };
        Self::open(adapter.clone())
    }

    fn open(adapter: wgpu::Adapter) -> Result<Self, GpuError> {
        let info = adapter.get_info();
        let float_atomics = adapter.features().contains(wgpu::Features::SHADER_FLOAT32_ATOMIC);
        let mut required_features = wgpu::Features::empty();
        if float_atomics {
            required_features |= wgpu::Features::SHADER_FLOAT32_ATOMIC;
        }
        let subgroups = adapter.features().contains(wgpu::Features::SUBGROUP) && std::env::var_os(NO_SUBGROUPS_ENV).is_none();
        let rasterizer = Rasterizer::choose(&info, subgroups)?;
        if subgroups {
            required_features |= wgpu::Features::SUBGROUP;
        }
        // Ask for everything the adapter offers: storage-binding size and per-stage counts
        // bound how many Gaussians fit, and lavapipe's limits differ from the WebGPU defaults.
        let required_limits = adapter.limits();
        let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
            label: Some("splat"),
            required_features,
            required_limits,
            experimental_features: wgpu::ExperimentalFeatures::disabled(),
            memory_hints: wgpu::MemoryHints::Performance,
            trace: wgpu::Trace::Off,
        }))
        .map_err(|source| GpuError::Device { adapter: describe(&info), cause: source })?;
        Ok(GpuContext { adapter, device, queue, info, float_atomics, subgroups, rasterizer })
    }

    /// The adapter and the rasterizer pair its device runs, for logs and reports.
    pub fn describe(&self) -> String {
        format!("{}, {} rasterizer", describe(&self.info), self.rasterizer.name())
    }

    /// Fails with a clear message when `bytes` exceed the adapter's storage-binding limit.
    pub fn check_binding(&self, what: &str, bytes: u64) -> Result<(), GpuError> {
        let limit = self.device.limits().max_storage_buffer_binding_size;
        if bytes > limit {
            return Err(GpuError::BindingTooLarge {
                what: what.to_string(),
                needed: bytes,
                limit,
                adapter: describe(&self.info),
            });
        }
        Ok(())
    }

    /// Blocks until all submitted work has finished.
    pub fn wait(&self) {
        self.device
            .poll(wgpu::PollType::wait_indefinitely())
            .expect("waiting for the GPU");
    }
}

fn pick_named<'a>(adapters: &'a [wgpu::Adapter], wanted: &str) -> Option<&'a wgpu::Adapter> {
    if let Ok(i) = wanted.parse::<usize>() {
        return adapters.get(i);
    }
    let w = wanted.to_lowercase();
    adapters.iter().find(|a| a.get_info().name.to_lowercase().contains(&w))
}

fn pick_best(adapters: &[wgpu::Adapter]) -> &wgpu::Adapter {
    use wgpu::DeviceType::*;
    let rank = |a: &wgpu::Adapter| match a.get_info().device_type {
        DiscreteGpu => 0,
        IntegratedGpu => 1,
        VirtualGpu => 2,
        Cpu => 3,
        Other => 4,
    };
    adapters.iter().min_by_key(|a| rank(a)).expect("adapters is not empty")
}

/// Records what `record` puts in one compute pass and submits it without waiting
/// (standalone launches: tests and tools; the training step records its passes itself).
pub fn run_pass(ctx: &GpuContext, record: impl FnOnce(&mut wgpu::ComputePass<'_>)) {
    let mut encoder = ctx.device.create_command_encoder(&Default::default());
    record(&mut encoder.begin_compute_pass(&Default::default()));
    ctx.queue.submit([encoder.finish()]);
}

/// Workgroup grid for `workgroups` blocks: folded into y past the per-dimension limit.
/// Kernels recover the block with `block_index` (shaders/common.wgsl).
pub fn grid(workgroups: u32) -> (u32, u32) {
    if workgroups <= MAX_WORKGROUPS_PER_DIM {
        (workgroups, 1)
    } else {
        (MAX_WORKGROUPS_PER_DIM, workgroups.div_ceil(MAX_WORKGROUPS_PER_DIM))
    }
}
