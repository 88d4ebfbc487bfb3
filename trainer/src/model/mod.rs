//! The network: Swin-V2 and ViT backbones, the GRLoc branches and variants, and timm weight
//! loading.
pub mod grloc;
pub mod swin_v2;
pub mod vit;
pub mod weights;

pub use grloc::{BackboneConfig, GrlocNet, NetConfig, Prediction, Variant};
