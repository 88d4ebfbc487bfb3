//! The network: Swin-V2 and ViT backbones, the GRLoc branches and variants, timm weight
//! loading, and parameter ids numbered by position.
pub mod grloc;
pub mod param_ids;
pub mod swin_v2;
pub mod vit;
pub mod weights;

pub use grloc::{BackboneConfig, GrlocNet, NetConfig, Prediction, Variant};
