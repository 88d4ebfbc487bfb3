//! Training-time augmentation of [`crate::data::Item`]s, drawn afresh each time an item enters
//! a batch:
//! - [`colour`]: photometric jitter; the targets do not change;
//! - [`rotation`]: the camera turned about its own centre, an exact novel view whose image is
//!   a homography of the original and whose targets follow from the new pose.
pub mod colour;
pub mod rotation;

pub use colour::{jitter_normalised, jitter_rgb, ColourJitter, JitterFactors};
pub use rotation::{rotated, RotationJitter};
