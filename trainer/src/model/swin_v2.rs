//! Swin Transformer V2 (Liu et al. 2022) as timm's `swinv2_*` builds it: shifted windows,
//! scaled cosine attention, log-spaced continuous position bias, res-post-norm and patch
//! merging, with multi-stage outputs for the fusion neck.
//!
//! Field names follow timm's state-dict keys (`patch_embed.proj`, `layers.{i}.downsample`,
//! `layers.{i}.blocks.{j}.attn.qkv`, ...) so [`super::weights`] can map a timm safetensors
//! file onto the module by path; the only renames are burn's `gamma`/`beta` (LayerNorm) and
//! the `cpb_mlp` Sequential indices (see `weights::timm_name`).
//!
//! Windows that do not tile a stage's token grid are padded, and padded keys are masked
//! together with the shifted-window regions in one additive mask (built on the host per
//! stage); a stage no larger than the window uses one window and no shift (timm's rule).
use burn::module::{Module, Param};
use burn::nn::{LayerNorm, LayerNormConfig, Linear, LinearConfig};
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::tensor::activation::{gelu, relu, sigmoid, softmax};
use burn::tensor::{Device, Int, Tensor, TensorData};
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64;
use serde::{Deserialize, Serialize};

/// Additive attention mask for pairs that must not attend (timm uses -100).
const MASK_VALUE: f32 = -100.0;
/// Hidden width of the continuous position bias MLP (timm `cpb_mlp`).
const CPB_HIDDEN: usize = 512;
/// Upper bound of the attention temperature `exp(logit_scale)` (timm: log(1 / 0.01)).
const LOGIT_SCALE_MAX: f32 = 4.605_170_2; // ln(100)
/// Initial `logit_scale` (timm: log(10)).
const LOGIT_SCALE_INIT: f32 = std::f32::consts::LN_10;
/// Relative coordinates are scaled to +-8 before the log (timm `relative_coords_table`).
const CPB_COORD_RANGE: f64 = 8.0;
/// Bias = 16 sigmoid(cpb) (timm).
const CPB_BIAS_SCALE: f32 = 16.0;

/// A Swin-V2 size. `nano` is this project's CPU size; the others are timm's.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SwinV2Config {
    pub embed_dim: usize,
    pub depths: Vec<usize>,
    pub num_heads: Vec<usize>,
    pub window_size: usize,
    pub patch_size: usize,
    pub mlp_ratio: usize,
    /// Stochastic-depth rate of the last block (timm `drop_path_rate`; block `i` of `n` gets
    /// `rate * i / (n - 1)`, timm's linear rule); 0 is off. Inert outside training.
    #[serde(default)]
    pub drop_path: f64,
}

impl SwinV2Config {
    /// CPU-sized: 1.5M parameters per branch (most of them in the last stage); a batch-8
    /// training step of the two-branch network at 128x96 takes 0.3-0.7 s on 2 cores with two flex
    /// workers (BENCHMARKS.md, "trainer: training step and inference latency").
    pub fn nano() -> Self {
        Self { embed_dim: 32, depths: vec![1, 1, 2, 1], num_heads: vec![1, 2, 4, 8], window_size: 8, patch_size: 4, mlp_ratio: 4, drop_path: 0.0 }
    }
    /// timm `swinv2_tiny_window8_256`.
    pub fn tiny() -> Self {
        Self { embed_dim: 96, depths: vec![2, 2, 6, 2], num_heads: vec![3, 6, 12, 24], window_size: 8, patch_size: 4, mlp_ratio: 4, drop_path: 0.0 }
    }
    /// timm `swinv2_base_window8_256`.
    pub fn base() -> Self {
        Self { embed_dim: 128, depths: vec![2, 2, 18, 2], num_heads: vec![4, 8, 16, 32], window_size: 8, patch_size: 4, mlp_ratio: 4, drop_path: 0.0 }
    }
    /// timm `swinv2_large_window12_192` (the paper's backbone).
    pub fn large() -> Self {
        Self { embed_dim: 192, depths: vec![2, 2, 18, 2], num_heads: vec![6, 12, 24, 48], window_size: 12, patch_size: 4, mlp_ratio: 4, drop_path: 0.0 }
    }
    /// Stochastic-depth rate of block `index` (counted over all stages), timm's linear rule.
    pub fn block_drop_path(&self, index: usize) -> f64 {
        let n: usize = self.depths.iter().sum();
        if n <= 1 { self.drop_path } else { self.drop_path * index as f64 / (n - 1) as f64 }
    }
    /// Channels of each stage's output.
    pub fn stage_dims(&self) -> Vec<usize> {
        (0..self.depths.len()).map(|i| self.embed_dim << i).collect()
    }
    /// Input sides must split into patches and then halve at every merge.
    pub fn input_multiple(&self) -> usize {
        self.patch_size << (self.depths.len() - 1)
    }
    pub fn init(&self, device: &Device) -> SwinV2 {
        let dims = self.stage_dims();
        let layers = dims
            .iter()
            .enumerate()
            .map(|(i, &dim)| Stage {
                downsample: (i > 0).then(|| PatchMerging {
                    reduction: LinearConfig::new(2 * dim, dim).with_bias(false).init(device),
                    norm: LayerNormConfig::new(dim).init(device),
                }),
                blocks: (0..self.depths[i])
                    .map(|j| {
                        let index = self.depths[..i].iter().sum::<usize>() + j;
                        Block::new(dim, self.num_heads[i], j % 2 == 1, self.mlp_ratio, self.block_drop_path(index), device)
                    })
                    .collect(),
            })
            .collect();
        SwinV2 {
            patch_embed: PatchEmbed {
                proj: Conv2dConfig::new([3, self.embed_dim], [self.patch_size; 2])
                    .with_stride([self.patch_size; 2])
                    .init(device),
                norm: LayerNormConfig::new(self.embed_dim).init(device),
            },
            layers,
            norm: LayerNormConfig::new(*dims.last().expect("at least one stage")).init(device),
            window_size: self.window_size,
        }
    }
}

#[derive(Module, Debug)]
pub struct PatchEmbed {
    pub proj: Conv2d,
    pub norm: LayerNorm,
}

#[derive(Module, Debug)]
pub struct PatchMerging {
    pub reduction: Linear,
    pub norm: LayerNorm,
}

#[derive(Module, Debug)]
pub struct CpbMlp {
    /// timm `cpb_mlp.0`.
    pub fc_in: Linear,
    /// timm `cpb_mlp.2`.
    pub fc_out: Linear,
}

#[derive(Module, Debug)]
pub struct WindowAttention {
    pub qkv: Linear,
    pub q_bias: Param<Tensor<1>>,
    pub v_bias: Param<Tensor<1>>,
    pub logit_scale: Param<Tensor<3>>,
    pub cpb_mlp: CpbMlp,
    pub proj: Linear,
    num_heads: usize,
}

#[derive(Module, Debug)]
pub struct Mlp {
    pub fc1: Linear,
    pub fc2: Linear,
}

#[derive(Module, Debug)]
pub struct Block {
    pub attn: WindowAttention,
    pub norm1: LayerNorm,
    pub mlp: Mlp,
    pub norm2: LayerNorm,
    shifted: bool,
    /// Stochastic-depth rate of both residual branches.
    drop_path: f64,
}

#[derive(Module, Debug)]
pub struct Stage {
    pub downsample: Option<PatchMerging>,
    pub blocks: Vec<Block>,
}

#[derive(Module, Debug)]
pub struct SwinV2 {
    pub patch_embed: PatchEmbed,
    pub layers: Vec<Stage>,
    pub norm: LayerNorm,
    window_size: usize,
}

/// Backbone outputs: one feature map per stage and the global feature.
pub struct BackboneOut {
    /// `[b, c_i, h_i, w_i]` per stage.
    pub stages: Vec<Tensor<4>>,
    /// `[b, c_last]`: mean of the final normalised tokens.
    pub global: Tensor<2>,
}

impl SwinV2 {
    /// `image_b3hw`: normalised RGB, sides multiples of [`SwinV2Config::input_multiple`].
    pub fn forward(&self, image_b3hw: Tensor<4>) -> BackboneOut {
        let x = self.patch_embed.proj.forward(image_b3hw);
        let [b, c, mut h, mut w] = x.dims();
        let mut x_bnc = self.patch_embed.norm.forward(x.reshape([b, c, h * w]).swap_dims(1, 2));
        let mut stages = Vec::with_capacity(self.layers.len());
        for stage in &self.layers {
            if let Some(merge) = &stage.downsample {
                x_bnc = merge.forward(x_bnc, h, w);
                h /= 2;
                w /= 2;
            }
            let geometry = WindowGeometry::new(h, w, self.window_size);
            let device = x_bnc.device();
            let mask_plain = geometry.mask(0, &device);
            let mask_shifted = geometry.mask(geometry.shift, &device);
            for block in &stage.blocks {
                let shift = if block.shifted { geometry.shift } else { 0 };
                let mask = if shift > 0 { mask_shifted.as_ref() } else { mask_plain.as_ref() };
                x_bnc = block.forward(x_bnc, &geometry, shift, mask);
            }
            let [_, _, c] = x_bnc.dims();
            stages.push(x_bnc.clone().swap_dims(1, 2).reshape([b, c, h, w]));
        }
        let global = self.norm.forward(x_bnc).mean_dim(1);
        let [_, _, c] = global.dims();
        BackboneOut { stages, global: global.reshape([b, c]) }
    }
}

impl PatchMerging {
    /// `[b, h*w, c] -> [b, h/2*w/2, 2c]`, timm's v2 order (reduce, then norm).
    fn forward(&self, x_bnc: Tensor<3>, h: usize, w: usize) -> Tensor<3> {
        let [b, _, c] = x_bnc.dims();
        let x = x_bnc
            .reshape([b, h / 2, 2, w / 2, 2, c])
            .permute([0, 1, 3, 4, 2, 5])
            .reshape([b, (h / 2) * (w / 2), 4 * c]);
        self.norm.forward(self.reduction.forward(x))
    }
}

impl Block {
    fn new(dim: usize, num_heads: usize, shifted: bool, mlp_ratio: usize, drop_path: f64, device: &Device) -> Self {
        let attn = WindowAttention {
            qkv: LinearConfig::new(dim, 3 * dim).with_bias(false).init(device),
            q_bias: Param::from_tensor(Tensor::zeros([dim], device)),
            v_bias: Param::from_tensor(Tensor::zeros([dim], device)),
            logit_scale: Param::from_tensor(Tensor::ones([num_heads, 1, 1], device).mul_scalar(LOGIT_SCALE_INIT)),
            cpb_mlp: CpbMlp {
                fc_in: LinearConfig::new(2, CPB_HIDDEN).init(device),
                fc_out: LinearConfig::new(CPB_HIDDEN, num_heads).with_bias(false).init(device),
            },
            proj: LinearConfig::new(dim, dim).init(device),
            num_heads,
        };
        Block {
            attn,
            norm1: LayerNormConfig::new(dim).init(device),
            mlp: Mlp {
                fc1: LinearConfig::new(dim, mlp_ratio * dim).init(device),
                fc2: LinearConfig::new(mlp_ratio * dim, dim).init(device),
            },
            norm2: LayerNormConfig::new(dim).init(device),
            shifted,
            drop_path,
        }
    }

    /// Res-post-norm: `x + norm1(attn(x))`, then `x + norm2(mlp(x))`.
    fn forward(&self, x_bnc: Tensor<3>, g: &WindowGeometry, shift: usize, mask: Option<&Tensor<3>>) -> Tensor<3> {
        let [b, _, c] = x_bnc.dims();
        let windows = g.partition(x_bnc.clone(), shift);
        let attended = self.attn.forward(windows, g.window, b, mask);
        let y = g.reverse(attended, shift, b, c);
        let x = x_bnc + drop_path(self.norm1.forward(y), self.drop_path);
        let m = self.mlp.fc2.forward(gelu(self.mlp.fc1.forward(x.clone())));
        x + drop_path(self.norm2.forward(m), self.drop_path)
    }
}

/// Stochastic depth (Huang et al. 2016; timm `drop_path`): in training (an autodiff device),
/// each sample's residual branch `branch_bnc` is zeroed with probability `rate` and otherwise
/// scaled by `1 / (1 - rate)`, so its expectation is unchanged; the identity at inference.
/// The masks come from this thread's [`seed_drop_path`] stream.
pub fn drop_path(branch_bnc: Tensor<3>, rate: f64) -> Tensor<3> {
    if rate <= 0.0 || !branch_bnc.device().is_autodiff() {
        return branch_bnc;
    }
    let [b, _, _] = branch_bnc.dims();
    let keep = 1.0 - rate;
    let scale_b = DROP_PATH_RNG.with_borrow_mut(|rng| {
        let rng = rng.get_or_insert_with(|| Pcg64::seed_from_u64(DROP_PATH_UNSEEDED));
        (0..b).map(|_| if rng.random::<f64>() < keep { (1.0 / keep) as f32 } else { 0.0 }).collect::<Vec<f32>>()
    });
    let mask_b11 = Tensor::<3>::from_data(TensorData::new(scale_b, [b, 1, 1]), &branch_bnc.device());
    branch_bnc * mask_b11
}

/// Seed of a thread's stochastic-depth stream that [`seed_drop_path`] never set.
const DROP_PATH_UNSEEDED: u64 = 0;

thread_local! {
    /// Stochastic depth's own random stream, one per thread. The backend's RNG is one global
    /// stream that data-parallel workers (and a checkpoint, which does not hold it) would share:
    /// seeded per step and worker instead, the masks repeat run to run and after a resume.
    static DROP_PATH_RNG: std::cell::RefCell<Option<Pcg64>> = const { std::cell::RefCell::new(None) };
}

/// Restarts this thread's stochastic-depth stream at `seed` (the trainer does before each
/// forward pass: `train::drop_path_seed`).
pub fn seed_drop_path(seed: u64) {
    DROP_PATH_RNG.with_borrow_mut(|rng| *rng = Some(Pcg64::seed_from_u64(seed)));
}

impl WindowAttention {
    /// `windows_bnc`: `[b * n_windows, ws*ws, c]`; `mask_wnn`: `[n_windows, ws*ws, ws*ws]`.
    fn forward(&self, windows_bnc: Tensor<3>, window: usize, batch: usize, mask_wnn: Option<&Tensor<3>>) -> Tensor<3> {
        let [bw, n, c] = windows_bnc.dims();
        let heads = self.num_heads;
        let hd = c / heads;
        let device = windows_bnc.device();
        let k_bias = Tensor::zeros([c], &device);
        let bias = Tensor::cat(vec![self.q_bias.val(), k_bias, self.v_bias.val()], 0);
        let qkv = self.qkv.forward(windows_bnc) + bias.reshape([1, 1, 3 * c]);
        let qkv = qkv.reshape([bw, n, 3, heads, hd]).permute([2, 0, 3, 1, 4]);
        let q = l2_normalize(qkv.clone().narrow(0, 0, 1).reshape([bw, heads, n, hd]));
        let k = l2_normalize(qkv.clone().narrow(0, 1, 1).reshape([bw, heads, n, hd]));
        let v = qkv.narrow(0, 2, 1).reshape([bw, heads, n, hd]);
        let scale = self.logit_scale.val().clamp_max(LOGIT_SCALE_MAX).exp().reshape([1, heads, 1, 1]);
        let mut attn = q.matmul(k.swap_dims(2, 3)) * scale + self.position_bias(window, &device).reshape([1, heads, n, n]);
        if let Some(mask) = mask_wnn {
            let nw = bw / batch;
            attn = (attn.reshape([batch, nw, heads, n, n]) + mask.clone().reshape([1, nw, 1, n, n])).reshape([bw, heads, n, n]);
        }
        let out = softmax(attn, 3).matmul(v).swap_dims(1, 2).reshape([bw, n, c]);
        self.proj.forward(out)
    }

    /// `[heads, ws*ws, ws*ws]` = 16 sigmoid(cpb_mlp(log-spaced relative coordinates)).
    fn position_bias(&self, window: usize, device: &Device) -> Tensor<3> {
        let (table, index) = relative_tables(window);
        let side = 2 * window - 1;
        let table = Tensor::<2>::from_data(TensorData::new(table, [side * side, 2]), device);
        let bias = self.cpb_mlp.fc_out.forward(relu(self.cpb_mlp.fc_in.forward(table)));
        let n = window * window;
        let index = Tensor::<1, Int>::from_data(TensorData::new(index, [n * n]), device);
        let heads = self.num_heads;
        let gathered = bias.select(0, index).reshape([n, n, heads]).permute([2, 0, 1]);
        sigmoid(gathered).mul_scalar(CPB_BIAS_SCALE)
    }
}

/// `x / sqrt(|x|^2 + eps)`: padded tokens are exactly zero, and `sqrt` of zero has an infinite
/// derivative (NaN once multiplied by the zero upstream gradient); the epsilon inside keeps it
/// finite, where timm's `F.normalize` clamps the norm instead.
fn l2_normalize(x: Tensor<4>) -> Tensor<4> {
    let norm = (x.clone().powf_scalar(2.0).sum_dim(3) + NORMALIZE_EPS).sqrt();
    x / norm
}

/// Inside the square root of [`l2_normalize`] (timm's `F.normalize` eps is 1e-12 on the norm).
const NORMALIZE_EPS: f32 = 1e-24;

/// timm's `relative_coords_table` (log-spaced, flattened `[(2ws-1)^2, 2]`) and
/// `relative_position_index` (`[ws^2 * ws^2]`).
pub fn relative_tables(window: usize) -> (Vec<f32>, Vec<i64>) {
    let side = 2 * window - 1;
    let denom = (window.max(2) - 1) as f64;
    let log_norm = CPB_COORD_RANGE.log2();
    let scale = |d: i64| {
        let x = d as f64 / denom * CPB_COORD_RANGE;
        (x.signum() * (x.abs() + 1.0).log2() / log_norm) as f32
    };
    let r = window as i64 - 1;
    let mut table = Vec::with_capacity(side * side * 2);
    for dh in -r..=r {
        for dw in -r..=r {
            table.push(scale(dh));
            table.push(scale(dw));
        }
    }
    let n = window * window;
    let mut index = Vec::with_capacity(n * n);
    for a in 0..n {
        for b in 0..n {
            let dh = (a / window) as i64 - (b / window) as i64 + r;
            let dw = (a % window) as i64 - (b % window) as i64 + r;
            index.push(dh * side as i64 + dw);
        }
    }
    (table, index)
}

/// How one stage's token grid is cut into windows.
pub struct WindowGeometry {
    pub h: usize,
    pub w: usize,
    pub window: usize,
    pub shift: usize,
    pub hp: usize,
    pub wp: usize,
}

impl WindowGeometry {
    pub fn new(h: usize, w: usize, window: usize) -> Self {
        // timm: a stage no larger than the window is one window, unshifted.
        let (window, shift) = if h.max(w) <= window { (h.max(w), 0) } else { (window, window / 2) };
        let hp = h.div_ceil(window) * window;
        let wp = w.div_ceil(window) * window;
        Self { h, w, window, shift, hp, wp }
    }

    pub fn padded(&self) -> bool {
        self.hp != self.h || self.wp != self.w
    }

    /// `[n_windows, ws^2, ws^2]` additive mask for the shifted layout (shift regions and
    /// padded keys), or `None` when no pair is masked.
    pub fn mask(&self, shift: usize, device: &Device) -> Option<Tensor<3>> {
        if shift == 0 && !self.padded() {
            return None;
        }
        Some(Tensor::from_data(TensorData::new(self.mask_host(shift), [self.hp / self.window * (self.wp / self.window), self.window * self.window, self.window * self.window]), device))
    }

    /// Mask values for a given shift (0: padded keys only, for the unshifted blocks).
    pub fn mask_host(&self, shift: usize) -> Vec<f32> {
        let ws = self.window;
        let label = |i: usize, size: usize| -> usize {
            if shift == 0 || i < size - ws { 0 } else if i < size - shift { 1 } else { 2 }
        };
        let token = |i: usize, j: usize| -> (usize, bool) {
            let oi = (i + shift) % self.hp;
            let oj = (j + shift) % self.wp;
            (label(i, self.hp) * 3 + label(j, self.wp), oi >= self.h || oj >= self.w)
        };
        let (nh, nw) = (self.hp / ws, self.wp / ws);
        let n = ws * ws;
        let mut out = vec![0.0; nh * nw * n * n];
        for wi in 0..nh {
            for wj in 0..nw {
                let base = (wi * nw + wj) * n * n;
                for a in 0..n {
                    let (la, _) = token(wi * ws + a / ws, wj * ws + a % ws);
                    for b in 0..n {
                        let (lb, pad_b) = token(wi * ws + b / ws, wj * ws + b % ws);
                        if la != lb || pad_b {
                            out[base + a * n + b] = MASK_VALUE;
                        }
                    }
                }
            }
        }
        out
    }

    /// `[b, h*w, c]` -> padded, rolled by `-shift`, `[b * n_windows, ws^2, c]`.
    fn partition(&self, x_bnc: Tensor<3>, shift: usize) -> Tensor<3> {
        let [b, _, c] = x_bnc.dims();
        let mut x = x_bnc.reshape([b, self.h, self.w, c]);
        if self.padded() {
            let device = x.device();
            if self.hp > self.h {
                x = Tensor::cat(vec![x, Tensor::zeros([b, self.hp - self.h, self.w, c], &device)], 1);
            }
            if self.wp > self.w {
                x = Tensor::cat(vec![x, Tensor::zeros([b, self.hp, self.wp - self.w, c], &device)], 2);
            }
        }
        if shift > 0 {
            x = x.roll(&[-(shift as i64), -(shift as i64)], &[1, 2]);
        }
        let ws = self.window;
        x.reshape([b, self.hp / ws, ws, self.wp / ws, ws, c])
            .permute([0, 1, 3, 2, 4, 5])
            .reshape([b * (self.hp / ws) * (self.wp / ws), ws * ws, c])
    }

    /// Inverse of [`Self::partition`]: back to `[b, h*w, c]`.
    fn reverse(&self, windows: Tensor<3>, shift: usize, b: usize, c: usize) -> Tensor<3> {
        let ws = self.window;
        let mut x = windows
            .reshape([b, self.hp / ws, self.wp / ws, ws, ws, c])
            .permute([0, 1, 3, 2, 4, 5])
            .reshape([b, self.hp, self.wp, c]);
        if shift > 0 {
            x = x.roll(&[shift as i64, shift as i64], &[1, 2]);
        }
        if self.padded() {
            x = x.narrow(1, 0, self.h).narrow(2, 0, self.w);
        }
        x.reshape([b, self.h * self.w, c])
    }
}
