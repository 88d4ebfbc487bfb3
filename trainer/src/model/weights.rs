//! Loading timm safetensors weights into a backbone by parameter path (`--pretrained FILE`).
//!
//! A burn module path (`layers.1.blocks.0.attn.qkv.weight`) becomes the timm key through
//! [`timm_name`]; 2-D `weight`s are `nn.Linear` weights, stored `[out, in]` by PyTorch and
//! `[in, out]` by burn, so they are transposed. Every tensor of the module must be found with
//! the right shape; file tensors the module does not use (timm's `head.*`, buffers) are
//! counted and reported, not an error.
use std::collections::{HashMap, HashSet};
use std::path::Path;

use burn::module::{Module, ModuleMapper, ModuleVisitor, Param};
use burn::tensor::{Tensor, TensorData};
use safetensors::{Dtype, SafeTensors};

#[derive(Debug, thiserror::Error)]
pub enum WeightsError {
    #[error("{file}: cannot read: {cause}")]
    Io { file: String, cause: std::io::Error },
    #[error("{file}: not a safetensors file: {reason}")]
    Format { file: String, reason: String },
    #[error("{file}: tensor {name} has dtype {dtype:?}; F32, F16 and BF16 are supported")]
    Dtype { file: String, name: String, dtype: Dtype },
    #[error("{file}: tensor {name} has shape {found:?}, the model expects {expected:?}")]
    Shape { file: String, name: String, found: Vec<usize>, expected: Vec<usize> },
    #[error("{file}: {missing} model tensors are missing, e.g. {example}")]
    Missing { file: String, missing: usize, example: String },
}

/// What a load did: tensors assigned and file tensors left unused.
#[derive(Debug, Default)]
pub struct LoadReport {
    pub loaded: usize,
    pub unused: Vec<String>,
}

/// timm key of a burn parameter path (see the module docs).
pub fn timm_name(path: &str) -> String {
    let mut parts: Vec<&str> = path.split('.').collect();
    if let Some(last) = parts.last_mut() {
        *last = match *last {
            "gamma" => "weight",
            "beta" => "bias",
            other => other,
        };
    }
    parts
        .iter()
        .map(|p| match *p {
            "fc_in" => "0",
            "fc_out" => "2",
            other => other,
        })
        .collect::<Vec<_>>()
        .join(".")
}

/// A 2-D `weight` is an `nn.Linear` weight (the only 2-D weights in these backbones).
fn is_linear_weight(timm_name: &str, rank: usize) -> bool {
    rank == 2 && timm_name.ends_with(".weight")
}

/// The shape timm stores for a burn parameter of shape `dims`: Linear weights are `[out, in]`.
fn timm_shape(timm_name: &str, mut dims: Vec<usize>) -> Vec<usize> {
    if is_linear_weight(timm_name, dims.len()) {
        dims.reverse();
    }
    dims
}

/// Every tensor a timm file must hold for `module`: timm key and timm shape, in module order.
/// What [`load_timm`] will ask the file for, without a file.
pub fn timm_tensors<M: Module>(module: &M) -> Vec<(String, Vec<usize>)> {
    let mut visitor = TimmLister { stack: Vec::new(), tensors: Vec::new() };
    module.visit(&mut visitor);
    visitor.tensors
}

struct TimmLister {
    stack: Vec<String>,
    tensors: Vec<(String, Vec<usize>)>,
}

impl ModuleVisitor for TimmLister {
    fn enter_module(&mut self, name: &str, _container_type: &str) {
        self.stack.push(name.to_string());
    }
    fn exit_module(&mut self, _name: &str, _container_type: &str) {
        self.stack.pop();
    }
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        let name = timm_name(&self.stack.join("."));
        let shape = timm_shape(&name, param.val().dims().to_vec());
        self.tensors.push((name, shape));
    }
}

/// Host copies of tensors: name -> (shape, f32 values).
pub type HostTensors = HashMap<String, (Vec<usize>, Vec<f32>)>;

/// Host copies of a safetensors file's tensors.
pub fn read_safetensors(path: &Path) -> Result<HostTensors, WeightsError> {
    let file = path.display().to_string();
    let bytes = std::fs::read(path).map_err(|source| WeightsError::Io { file: file.clone(), cause: source })?;
    let st = SafeTensors::deserialize(&bytes).map_err(|e| WeightsError::Format { file: file.clone(), reason: e.to_string() })?;
    let mut out = HashMap::new();
    for (name, view) in st.tensors() {
        let data = view.data();
        let values: Vec<f32> = match view.dtype() {
            Dtype::F32 => data.chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect(),
            Dtype::F16 => data.chunks_exact(2).map(|b| half::f16::from_le_bytes([b[0], b[1]]).to_f32()).collect(),
            Dtype::BF16 => data.chunks_exact(2).map(|b| half::bf16::from_le_bytes([b[0], b[1]]).to_f32()).collect(),
            dtype => return Err(WeightsError::Dtype { file, name, dtype }),
        };
        out.insert(name, (view.shape().to_vec(), values));
    }
    Ok(out)
}

/// Loads `path` into `module` (every parameter must be present, see the module docs).
pub fn load_timm<M: Module>(module: M, path: &Path) -> Result<(M, LoadReport), WeightsError> {
    let tensors = read_safetensors(path)?;
    let mut mapper = TimmMapper { file: path.display().to_string(), tensors: &tensors, stack: Vec::new(), used: HashSet::new(), missing: Vec::new(), error: None };
    let module = module.map(&mut mapper);
    if let Some(e) = mapper.error {
        return Err(e);
    }
    if let Some(example) = mapper.missing.first() {
        return Err(WeightsError::Missing { file: mapper.file, missing: mapper.missing.len(), example: example.clone() });
    }
    let loaded = mapper.used.len();
    let mut unused: Vec<String> = tensors.keys().filter(|k| !mapper.used.contains(*k)).cloned().collect();
    unused.sort();
    Ok((module, LoadReport { loaded, unused }))
}

struct TimmMapper<'a> {
    file: String,
    tensors: &'a HashMap<String, (Vec<usize>, Vec<f32>)>,
    stack: Vec<String>,
    used: HashSet<String>,
    missing: Vec<String>,
    error: Option<WeightsError>,
}

impl ModuleMapper for TimmMapper<'_> {
    fn enter_module(&mut self, name: &str, _container_type: &str) {
        self.stack.push(name.to_string());
    }
    fn exit_module(&mut self, _name: &str, _container_type: &str) {
        self.stack.pop();
    }
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let name = timm_name(&self.stack.join("."));
        let Some((shape, values)) = self.tensors.get(&name) else {
            self.missing.push(name);
            return param;
        };
        let current = param.val();
        let expected = timm_shape(&name, current.dims().to_vec());
        if *shape != expected {
            self.error.get_or_insert(WeightsError::Shape { file: self.file.clone(), name, found: shape.clone(), expected });
            return param;
        }
        let device = current.device();
        let mut tensor = Tensor::<D>::from_data(TensorData::new(values.clone(), shape.clone()), &device);
        if is_linear_weight(&name, D) {
            tensor = tensor.transpose();
        }
        self.used.insert(name);
        param.map(|_| tensor)
    }
}
