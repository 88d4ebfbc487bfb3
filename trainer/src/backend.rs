//! Run-time backend choice (`--backend`). burn 0.22's tensors carry their device, so the
//! network code is backend-free and this is the only place that names one.
//!
//! * `flex`: burn's pure-Rust CPU backend, the CPU default (fastest CPU backend measured, see
//!   BENCHMARKS.md).
//! * `wgpu`: burn-wgpu (any Vulkan/Metal/DX12 GPU, and lavapipe), compiled in with the cargo
//!   feature `wgpu`. Its autotune cache lives in [`CACHE_DIR_ENV`] or `target/`-style
//!   `.cache/burn` under the working directory (cubecl's default is relative to the crate).
//! * `ndarray`: the deprecated ndarray backend, compiled in with the cargo feature `ndarray`
//!   (kept only to measure it).
use burn::tensor::Device;

/// Environment variable that points cubecl's kernel/autotune cache somewhere persistent.
pub const CACHE_DIR_ENV: &str = "CUBECL_CACHE_DIR";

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
    /// by index; an empty list is the backend's default device. The CPU backends are one
    /// device each (they already spread over every core), so they take no list.
    pub fn train_devices(&self, indices: &[usize]) -> Result<Vec<Device>, String> {
        if indices.is_empty() {
            return Ok(vec![self.train_device()?]);
        }
        match self {
            #[cfg(feature = "wgpu")]
            BackendKind::Wgpu => Ok(indices.iter().map(|&i| Device::wgpu(burn::tensor::DeviceKind::DiscreteGpu(i)).autodiff()).collect()),
            other => Err(format!(
                "--devices picks GPUs of the wgpu backend; {other:?} is one CPU device (it already uses every core){}",
                if cfg!(feature = "wgpu") { "" } else { ", and this build has no wgpu (rebuild with `--features wgpu`)" }
            )),
        }
    }
}
