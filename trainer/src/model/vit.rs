//! A plain ViT backbone (Dosovitskiy et al. 2021), the paper's ViT ablation: patch embedding,
//! learned position embedding, pre-norm transformer blocks; the "stages" for the fusion neck
//! are the token maps after evenly spaced blocks (all at the patch resolution), the global
//! feature is the mean of the final normalised tokens. Field names follow timm's `vit_*`.
use burn::module::{Module, Param};
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::{LayerNorm, LayerNormConfig, Linear, LinearConfig};
use burn::tensor::activation::{gelu, softmax};
use burn::tensor::{Device, Distribution, Tensor};
use serde::{Deserialize, Serialize};

use super::swin_v2::BackboneOut;

/// Std of the position embedding's initialisation (timm `trunc_normal_(std=.02)`).
const POS_EMBED_INIT_STD: f64 = 0.02;
/// Feature maps handed to the neck (the Swin backbones have four stages too).
pub const VIT_TAPS: usize = 4;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct VitConfig {
    pub embed_dim: usize,
    pub depth: usize,
    pub num_heads: usize,
    pub patch_size: usize,
    pub mlp_ratio: usize,
}

impl VitConfig {
    /// CPU-sized, comparable in cost with Swin-V2 nano.
    pub fn nano() -> Self {
        Self { embed_dim: 64, depth: 4, num_heads: 2, patch_size: 8, mlp_ratio: 4 }
    }
    /// timm `vit_small_patch16`.
    pub fn small() -> Self {
        Self { embed_dim: 384, depth: 12, num_heads: 6, patch_size: 16, mlp_ratio: 4 }
    }
    /// timm `vit_base_patch16`.
    pub fn base() -> Self {
        Self { embed_dim: 768, depth: 12, num_heads: 12, patch_size: 16, mlp_ratio: 4 }
    }
    pub fn stage_dims(&self) -> Vec<usize> {
        vec![self.embed_dim; VIT_TAPS]
    }
    /// `tokens`: patches of the configured input (the position embedding is sized for it).
    pub fn init(&self, tokens: usize, device: &Device) -> Vit {
        let d = self.embed_dim;
        Vit {
            patch_embed: ViTPatchEmbed {
                proj: Conv2dConfig::new([3, d], [self.patch_size; 2]).with_stride([self.patch_size; 2]).init(device),
            },
            pos_embed: Param::from_tensor(Tensor::random([1, tokens, d], Distribution::Normal(0.0, POS_EMBED_INIT_STD), device)),
            blocks: (0..self.depth)
                .map(|_| VitBlock {
                    norm1: LayerNormConfig::new(d).init(device),
                    attn: VitAttention { qkv: LinearConfig::new(d, 3 * d).init(device), proj: LinearConfig::new(d, d).init(device), num_heads: self.num_heads },
                    norm2: LayerNormConfig::new(d).init(device),
                    mlp: super::swin_v2::Mlp { fc1: LinearConfig::new(d, self.mlp_ratio * d).init(device), fc2: LinearConfig::new(self.mlp_ratio * d, d).init(device) },
                })
                .collect(),
            norm: LayerNormConfig::new(d).init(device),
        }
    }
}

#[derive(Module, Debug)]
pub struct ViTPatchEmbed {
    pub proj: Conv2d,
}

#[derive(Module, Debug)]
pub struct VitAttention {
    pub qkv: Linear,
    pub proj: Linear,
    num_heads: usize,
}

#[derive(Module, Debug)]
pub struct VitBlock {
    pub norm1: LayerNorm,
    pub attn: VitAttention,
    pub norm2: LayerNorm,
    pub mlp: super::swin_v2::Mlp,
}

#[derive(Module, Debug)]
pub struct Vit {
    pub patch_embed: ViTPatchEmbed,
    pub pos_embed: Param<Tensor<3>>,
    pub blocks: Vec<VitBlock>,
    pub norm: LayerNorm,
}

impl Vit {
    pub fn forward(&self, image_b3hw: Tensor<4>) -> BackboneOut {
        let x = self.patch_embed.proj.forward(image_b3hw);
        let [b, c, h, w] = x.dims();
        let mut x = x.reshape([b, c, h * w]).swap_dims(1, 2) + self.pos_embed.val();
        let every = self.blocks.len().div_ceil(VIT_TAPS).max(1);
        let mut stages = Vec::with_capacity(VIT_TAPS);
        for (i, block) in self.blocks.iter().enumerate() {
            x = block.forward(x);
            let tap = (i + 1).is_multiple_of(every) || i + 1 == self.blocks.len();
            if tap && stages.len() < VIT_TAPS {
                stages.push(x.clone().swap_dims(1, 2).reshape([b, c, h, w]));
            }
        }
        while stages.len() < VIT_TAPS {
            stages.push(stages.last().expect("one block at least").clone());
        }
        let global = self.norm.forward(x).mean_dim(1).reshape([b, c]);
        BackboneOut { stages, global }
    }
}

impl VitBlock {
    fn forward(&self, x: Tensor<3>) -> Tensor<3> {
        let x = x.clone() + self.attn.forward(self.norm1.forward(x));
        x.clone() + self.mlp.fc2.forward(gelu(self.mlp.fc1.forward(self.norm2.forward(x))))
    }
}

impl VitAttention {
    fn forward(&self, x: Tensor<3>) -> Tensor<3> {
        let [b, n, c] = x.dims();
        let heads = self.num_heads;
        let hd = c / heads;
        let qkv = self.qkv.forward(x).reshape([b, n, 3, heads, hd]).permute([2, 0, 3, 1, 4]);
        let q = qkv.clone().narrow(0, 0, 1).reshape([b, heads, n, hd]);
        let k = qkv.clone().narrow(0, 1, 1).reshape([b, heads, n, hd]);
        let v = qkv.narrow(0, 2, 1).reshape([b, heads, n, hd]);
        let attn = softmax(q.matmul(k.swap_dims(2, 3)).mul_scalar(1.0 / (hd as f64).sqrt()), 3);
        self.proj.forward(attn.matmul(v).swap_dims(1, 2).reshape([b, n, c]))
    }
}
