//! The GRLoc network (paper, "Geometric Representation Prediction", Fig. overview) and the
//! ablation variants of its Table "Ablation studies" as one configurable module.
//!
//! A [`Branch`] is backbone -> fusion neck (1x1 conv per stage, resize to N x N, concat) ->
//! heads, plus a domain classifier on the global feature behind a gradient reversal layer.
//! [`Variant`] decides which branches and heads exist and where rotation and translation come
//! from (see [`GrlocNet::pose`]).
use burn::module::Module;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::{Linear, LinearConfig};
use burn::tensor::activation::gelu;
use burn::tensor::{Device, Tensor, TensorData};
use serde::{Deserialize, Serialize};

use super::swin_v2::{BackboneOut, SwinV2, SwinV2Config};
use super::vit::{Vit, VitConfig};
use crate::solver;

/// Channels each stage is projected to by the neck's 1x1 convolution.
pub const NECK_DIM: usize = 32;
/// Hidden width of the per-patch MLP heads.
pub const HEAD_HIDDEN: usize = 128;
/// Hidden width of the domain classifier and the APR pose head.
pub const CLASSIFIER_HIDDEN: usize = 64;

/// The paper's ablation rows (Table "Ablation studies"), selected with `--variant`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum Variant {
    /// Two branches: rotation from the ray branch, translation from the point branch.
    Grloc,
    /// Absolute pose regression: one branch, global feature -> translation + 6-D rotation.
    Apr,
    /// GRLoc trained with the geometry losses only (no pose supervision).
    GrOnly,
    /// Ray branch only; translation regressed directly from its global feature.
    NoPoint,
    /// Point branch only; rotation and translation from the rigid Kabsch of the points.
    NoRay,
    /// One shared backbone and neck feeding both heads.
    Shared,
}

impl Variant {
    pub fn as_str(&self) -> &'static str {
        match self {
            Variant::Grloc => "grloc",
            Variant::Apr => "apr",
            Variant::GrOnly => "gr-only",
            Variant::NoPoint => "no-point",
            Variant::NoRay => "no-ray",
            Variant::Shared => "shared",
        }
    }
    pub fn all() -> [Variant; 6] {
        [Variant::Grloc, Variant::Apr, Variant::GrOnly, Variant::NoPoint, Variant::NoRay, Variant::Shared]
    }
}

/// Backbone choice: Swin-V2 sizes or the plain ViT ablation.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum BackboneConfig {
    Swin(SwinV2Config),
    Vit(VitConfig),
}

impl BackboneConfig {
    /// `nano | tiny | base | large | vit-nano | vit-small | vit-base`.
    pub fn parse(name: &str) -> Result<Self, String> {
        Ok(match name {
            "nano" => Self::Swin(SwinV2Config::nano()),
            "tiny" => Self::Swin(SwinV2Config::tiny()),
            "base" => Self::Swin(SwinV2Config::base()),
            "large" => Self::Swin(SwinV2Config::large()),
            "vit-nano" => Self::Vit(VitConfig::nano()),
            "vit-small" => Self::Vit(VitConfig::small()),
            "vit-base" => Self::Vit(VitConfig::base()),
            other => return Err(format!("unknown backbone {other:?}: nano, tiny, base, large, vit-nano, vit-small or vit-base")),
        })
    }
    pub fn stage_dims(&self) -> Vec<usize> {
        match self {
            Self::Swin(c) => c.stage_dims(),
            Self::Vit(c) => c.stage_dims(),
        }
    }
    /// Sets the stochastic-depth rate (Swin-V2 only: a ViT takes none, and says so).
    pub fn set_drop_path(&mut self, rate: f64) -> Result<(), String> {
        match self {
            Self::Swin(c) => c.drop_path = rate,
            Self::Vit(_) if rate > 0.0 => return Err(format!("stochastic depth ({rate}) is implemented for the Swin-V2 backbones, not the ViT")),
            Self::Vit(_) => {}
        }
        Ok(())
    }
    /// Input sides must be multiples of this.
    pub fn input_multiple(&self) -> usize {
        match self {
            Self::Swin(c) => c.input_multiple(),
            Self::Vit(c) => c.patch_size,
        }
    }
    fn init(&self, width: usize, height: usize, device: &Device) -> Backbone {
        match self {
            Self::Swin(c) => Backbone { swin: Some(c.init(device)), vit: None },
            Self::Vit(c) => Backbone { swin: None, vit: Some(c.init((width / c.patch_size) * (height / c.patch_size), device)) },
        }
    }
}

/// Everything that fixes the network's shape; stored in checkpoints.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct NetConfig {
    pub variant: Variant,
    pub backbone_name: String,
    pub backbone: BackboneConfig,
    pub grid: usize,
    pub width: usize,
    pub height: usize,
}

impl NetConfig {
    pub fn new(variant: Variant, backbone_name: &str, grid: usize, width: usize, height: usize) -> Result<Self, String> {
        let backbone = BackboneConfig::parse(backbone_name)?;
        let m = backbone.input_multiple();
        if !width.is_multiple_of(m) || !height.is_multiple_of(m) || width == 0 || height == 0 {
            return Err(format!("image size {width}x{height} cannot be taken by backbone {backbone_name}: both sides must be non-zero multiples of {m}"));
        }
        if grid == 0 {
            return Err("the patch grid must be at least 1x1".into());
        }
        Ok(Self { variant, backbone_name: backbone_name.to_string(), backbone, grid, width, height })
    }

    /// A new network, its parameters drawn from `device`'s RNG and their ids numbered by
    /// position ([`super::param_ids`]).
    pub fn init(&self, device: &Device) -> GrlocNet {
        let branch = |rays: bool, points: bool, pose: Option<usize>| self.branch(rays, points, pose, device);
        let branches = match self.variant {
            Variant::Grloc | Variant::GrOnly => vec![branch(true, false, None), branch(false, true, None)],
            Variant::NoPoint => vec![branch(true, false, Some(3))],
            Variant::NoRay => vec![branch(false, true, None)],
            Variant::Shared => vec![branch(true, true, None)],
            Variant::Apr => vec![branch(false, false, Some(9))],
        };
        super::param_ids::number_params(GrlocNet { branches, grid: self.grid })
    }

    fn branch(&self, rays: bool, points: bool, pose_outputs: Option<usize>, device: &Device) -> Branch {
        let dims = self.backbone.stage_dims();
        let global = *dims.last().expect("one stage");
        let neck = (rays || points).then(|| Neck {
            convs: dims.iter().map(|&d| Conv2dConfig::new([d, NECK_DIM], [1, 1]).init(device)).collect(),
        });
        let head_in = NECK_DIM * dims.len();
        Branch {
            backbone: self.backbone.init(self.width, self.height, device),
            neck,
            ray_head: rays.then(|| Head::new(head_in, 3, device)),
            point_head: points.then(|| Head::new(head_in, 3, device)),
            pose_head: pose_outputs.map(|n| Head::new(global, n, device)),
            domain: Head::new(global, 1, device),
        }
    }
}

#[derive(Module, Debug)]
pub struct Backbone {
    pub swin: Option<SwinV2>,
    pub vit: Option<Vit>,
}

impl Backbone {
    fn forward(&self, image: Tensor<4>) -> BackboneOut {
        match (&self.swin, &self.vit) {
            (Some(s), _) => s.forward(image),
            (None, Some(v)) => v.forward(image),
            (None, None) => unreachable!("a backbone is always built"),
        }
    }
}

/// 1x1 conv per stage, bilinear resize to N x N, concat: `[b, n*n, stages * NECK_DIM]`.
#[derive(Module, Debug)]
pub struct Neck {
    pub convs: Vec<Conv2d>,
}

impl Neck {
    fn forward(&self, stages: &[Tensor<4>], grid: usize) -> Tensor<3> {
        let maps: Vec<Tensor<4>> = stages
            .iter()
            .zip(&self.convs)
            .map(|(x, conv)| {
                let y = conv.forward(x.clone());
                resize_bilinear(y, grid)
            })
            .collect();
        let fused = Tensor::cat(maps, 1);
        let [b, c, _, _] = fused.dims();
        fused.reshape([b, c, grid * grid]).swap_dims(1, 2)
    }
}

/// Bilinear resize of `[b, c, h, w]` to `[b, c, n, n]` with `align_corners = true` weights (what
/// burn's `interpolate(Bilinear)` computes), as two matmuls `A_h x A_w^T`: burn 0.22's wgpu
/// (cubecl) and ndarray backends have no backward for bilinear interpolation ("not supported
/// by JIT backend"), and matmul has one on every backend.
pub fn resize_bilinear(x: Tensor<4>, n: usize) -> Tensor<4> {
    let [b, c, h, w] = x.dims();
    let device = x.device();
    let a_h = Tensor::<2>::from_data(TensorData::new(interpolation_matrix(h, n), [n, h]), &device);
    let a_w = Tensor::<2>::from_data(TensorData::new(interpolation_matrix(w, n), [n, w]), &device);
    let left = a_h.unsqueeze::<4>().expand([b, c, n, h]);
    let right = a_w.transpose().unsqueeze::<4>().expand([b, c, w, n]);
    left.matmul(x).matmul(right)
}

/// `[output][input]` row-major 1-D linear interpolation weights with `align_corners = true`:
/// output `i` samples input coordinate `i (input - 1) / (output - 1)`.
pub fn interpolation_matrix(input: usize, output: usize) -> Vec<f32> {
    let mut m = vec![0.0f32; output * input];
    let step = if output > 1 { (input - 1) as f64 / (output - 1) as f64 } else { 0.0 };
    for i in 0..output {
        let src = i as f64 * step;
        let lo = (src.floor() as usize).min(input - 1);
        let hi = (lo + 1).min(input - 1);
        let frac = (src - lo as f64) as f32;
        m[i * input + lo] += 1.0 - frac;
        m[i * input + hi] += frac;
    }
    m
}

/// Three-layer MLP (GELU), applied per patch or to the global feature.
#[derive(Module, Debug)]
pub struct Head {
    pub fc1: Linear,
    pub fc2: Linear,
    pub fc3: Linear,
}

impl Head {
    fn new(d_in: usize, d_out: usize, device: &Device) -> Self {
        let hidden = if d_out == 1 || d_in == 0 { CLASSIFIER_HIDDEN } else { HEAD_HIDDEN };
        Head {
            fc1: LinearConfig::new(d_in, hidden).init(device),
            fc2: LinearConfig::new(hidden, hidden).init(device),
            fc3: LinearConfig::new(hidden, d_out).init(device),
        }
    }
    fn forward<const D: usize>(&self, x: Tensor<D>) -> Tensor<D> {
        self.fc3.forward(gelu(self.fc2.forward(gelu(self.fc1.forward(x)))))
    }
}

#[derive(Module, Debug)]
pub struct Branch {
    pub backbone: Backbone,
    pub neck: Option<Neck>,
    pub ray_head: Option<Head>,
    pub point_head: Option<Head>,
    pub pose_head: Option<Head>,
    pub domain: Head,
}

#[derive(Module, Debug)]
pub struct GrlocNet {
    pub branches: Vec<Branch>,
    grid: usize,
}

/// What the network predicts for a batch (points and translations in normalised scene units).
pub struct Prediction {
    /// `[b, n*n, 3]` unit world rays.
    pub rays: Option<Tensor<3>>,
    /// `[b, n*n, 3]` world points (normalised).
    pub points: Option<Tensor<3>>,
    /// `[b, 3]` directly regressed translation (normalised) for `apr` / `no-point`.
    pub t_direct: Option<Tensor<2>>,
    /// `[b, 3, 3]` directly regressed rotation for `apr`.
    pub r_direct: Option<Tensor<3>>,
    /// `[b, 1]` domain logits per branch (already behind the gradient reversal).
    pub domain_logits: Vec<Tensor<2>>,
}

/// Gradient reversal (Ganin & Lempitsky 2015): identity forward, `-lambda` times the gradient
/// backward. `x.detach() + (x - x.detach()) (-lambda)`: the second term is exactly zero in
/// value (so the forward is bit-exact) and carries the gradient `-lambda`.
pub fn grad_reverse<const D: usize>(x: Tensor<D>, lambda: f32) -> Tensor<D> {
    let frozen = x.clone().detach();
    frozen.clone() + (x - frozen).mul_scalar(-lambda)
}

impl GrlocNet {
    /// `image_b3hw`: ImageNet-normalised RGB; `grl_lambda`: gradient reversal strength.
    pub fn forward(&self, image_b3hw: Tensor<4>, grl_lambda: f32) -> Prediction {
        let mut pred = Prediction { rays: None, points: None, t_direct: None, r_direct: None, domain_logits: Vec::new() };
        for branch in &self.branches {
            let out = branch.backbone.forward(image_b3hw.clone());
            let spatial = branch.neck.as_ref().map(|neck| neck.forward(&out.stages, self.grid));
            if let (Some(head), Some(f)) = (&branch.ray_head, &spatial) {
                pred.rays = Some(normalize_rows(head.forward(f.clone())));
            }
            if let (Some(head), Some(f)) = (&branch.point_head, &spatial) {
                pred.points = Some(head.forward(f.clone()));
            }
            if let Some(head) = &branch.pose_head {
                let y = head.forward(out.global.clone());
                let [b, n] = y.dims();
                pred.t_direct = Some(y.clone().narrow(1, 0, 3));
                if n == 9 {
                    pred.r_direct = Some(rotation_from_6d(y.narrow(1, 3, 6), b));
                }
            }
            pred.domain_logits.push(branch.domain.forward(grad_reverse(out.global, grl_lambda)));
        }
        pred
    }

    /// Each branch's global feature `[b, c]` (what its domain classifier reads) and that
    /// classifier's logit `[b, 1]` (real > 0), without the heads: for probing what the
    /// features say about the domain (`trainer probe-domain`).
    pub fn domain_features(&self, image_b3hw: Tensor<4>) -> Vec<(Tensor<2>, Tensor<2>)> {
        self.branches
            .iter()
            .map(|branch| {
                let global_bc = branch.backbone.forward(image_b3hw.clone()).global;
                let logit_b1 = branch.domain.forward(global_bc.clone());
                (global_bc, logit_b1)
            })
            .collect()
    }

    /// Pose from a prediction: `(R_b33, t_b3)`, `t` in normalised units. `d_cam_bn3` are the
    /// canonical rays, `p_cam_bn3` the canonical points in normalised units (`d_cam / scale`).
    pub fn pose(pred: &Prediction, d_cam_bn3: Tensor<3>, p_cam_bn3: Tensor<3>) -> (Tensor<3>, Tensor<2>) {
        let rigid = pred.points.as_ref().map(|p| solver::rigid_from_points(p_cam_bn3, p.clone()));
        let r = match (&pred.rays, &pred.r_direct, &rigid) {
            (Some(rays), _, _) => solver::rotation_from_rays(d_cam_bn3, rays.clone()),
            (None, Some(r), _) => r.clone(),
            (None, None, Some((r, _))) => r.clone(),
            (None, None, None) => unreachable!("every variant predicts a rotation"),
        };
        let t = match (&rigid, &pred.t_direct) {
            (Some((_, t)), _) => t.clone(),
            (None, Some(t)) => t.clone(),
            (None, None) => unreachable!("every variant predicts a translation"),
        };
        (r, t)
    }
}

/// Unit rows, with the epsilon inside the square root so a zero row has a finite gradient.
fn normalize_rows(x: Tensor<3>) -> Tensor<3> {
    let norm = (x.clone().powf_scalar(2.0).sum_dim(2) + ROW_NORM_EPS).sqrt();
    x / norm
}

/// Inside the square root of [`normalize_rows`].
const ROW_NORM_EPS: f32 = 1e-12;

/// Continuous 6-D rotation representation (Zhou et al. 2019): Gram-Schmidt on two columns.
pub fn rotation_from_6d(x_b6: Tensor<2>, b: usize) -> Tensor<3> {
    let a1 = x_b6.clone().narrow(1, 0, 3).reshape([b, 1, 3]);
    let a2 = x_b6.narrow(1, 3, 3).reshape([b, 1, 3]);
    let b1 = normalize_rows(a1);
    let proj = (b1.clone() * a2.clone()).sum_dim(2);
    let b2 = normalize_rows(a2 - b1.clone() * proj);
    let b3 = cross(b1.clone(), b2.clone());
    // Columns b1, b2, b3.
    Tensor::cat(vec![b1, b2, b3], 1).swap_dims(1, 2)
}

fn cross(a: Tensor<3>, b: Tensor<3>) -> Tensor<3> {
    let c = |t: &Tensor<3>, i: usize| t.clone().narrow(2, i, 1);
    let x = c(&a, 1) * c(&b, 2) - c(&a, 2) * c(&b, 1);
    let y = c(&a, 2) * c(&b, 0) - c(&a, 0) * c(&b, 2);
    let z = c(&a, 0) * c(&b, 1) - c(&a, 1) * c(&b, 0);
    Tensor::cat(vec![x, y, z], 2)
}
