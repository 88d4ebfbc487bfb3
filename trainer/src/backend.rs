//! Run-time backend choice (`--backend`). burn 0.22's tensors carry their device, so the
//! network code is backend-free and this is the only place that names one.
//!
//! * `flex`: burn's pure-Rust CPU backend, the CPU default (fastest CPU backend measured, see
//!   BENCHMARKS.md).
//! * `wgpu`: burn-wgpu (any Vulkan/Metal/DX12 GPU, and lavapipe), compiled in with the cargo
//!   feature `wgpu`. cubecl keeps its kernel and autotune cache in
//!   `<outermost Cargo.toml above the working directory>/target/environment/default.db` (run
//!   from the repository: `target/environment/`), or in the user cache directory
//!   (`~/.cache/cubecl`) when no Cargo.toml is above it; a `cubecl.toml` there can move it.
//!   The first run on a device tunes its kernels (minutes on lavapipe), later runs read them.
//! * `ndarray`: the deprecated ndarray backend, compiled in with the cargo feature `ndarray`
//!   (kept only to measure it).
use burn::tensor::{Device, Tensor};

/// Most flex workers used by default (one per core up to this): a batch of 8 (the default) still
/// gives each worker a synthetic and a real pair. Measured on 2 cores: 2 workers 677 ms, 1 worker
/// 919 ms per batch-8 nano step (BENCHMARKS.md).
pub const MAX_DEFAULT_CPU_WORKERS: usize = 4;

/// Default flex workers: one per core the process may use, at most [`MAX_DEFAULT_CPU_WORKERS`].
pub fn default_cpu_workers() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get()).clamp(1, MAX_DEFAULT_CPU_WORKERS)
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum BackendKind {
    Flex,
    Wgpu,
    Ndarray,
}

impl BackendKind {
    /// The device for this backend, or why it cannot be used in this build.
    pub fn device(&self) -> Result<Device, String> {
        match self {
            BackendKind::Flex => Ok(Device::flex()),
            #[cfg(feature = "wgpu")]
            BackendKind::Wgpu => Ok(Device::wgpu(Default::default())),
            #[cfg(feature = "ndarray")]
            #[allow(deprecated)] // kept only to be measured against flex
            BackendKind::Ndarray => Ok(Device::ndarray()),
            #[allow(unreachable_patterns)]
            other => Err(format!("backend {other:?} is not compiled in: rebuild with `--features {}`", format!("{other:?}").to_lowercase())),
        }
    }

    /// The training device (autodiff on top of the backend).
    pub fn train_device(&self) -> Result<Device, String> {
        Ok(self.device()?.autodiff())
    }

    /// Training devices for data-parallel training (`--devices 0,1,..`): wgpu's discrete GPUs
    /// by index; on `flex`, one worker thread per entry on the CPU (flex runs each op on one
    /// core, so 2 workers use 2 cores). An empty list is the backend's default device, and on
    /// flex [`default_cpu_workers`] workers on it.
    pub fn train_devices(&self, indices: &[usize]) -> Result<Vec<Device>, String> {
        if indices.is_empty() {
            let workers = if *self == BackendKind::Flex { default_cpu_workers() } else { 1 };
            return (0..workers).map(|_| self.train_device()).collect();
        }
        match self {
            BackendKind::Flex => indices.iter().map(|_| self.train_device()).collect(),
            #[cfg(feature = "wgpu")]
            BackendKind::Wgpu => Ok(indices.iter().map(|&i| Device::wgpu(burn::tensor::DeviceKind::DiscreteGpu(i)).autodiff()).collect()),
            other => Err(format!(
                "--devices: {other:?} takes no device list{}",
                if cfg!(feature = "wgpu") { "" } else { " (GPUs need the wgpu backend: rebuild with `--features wgpu`)" }
            )),
        }
    }
}

/// A tensor's values on the host, row-major, as f32 (the one device-to-host path for losses,
/// solvers, evaluation and the examples).
pub fn host_f32<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data().convert::<f32>().try_to_vec::<f32>().expect("f32 tensor data")
}
