//! Datasets and synthetic data for GRLoc.
//!
//! [`dataset`] loads posed images: 7-Scenes (DSLAM poses or the SfM pseudo ground truth),
//! Cambridge Landmarks, and the built-in procedural scene ([`dataset::procedural`]), which is
//! written in the 7-Scenes layout and doubles as the project's test and default scene.
//! [`perturb`], [`maps`], [`render`] and [`shard`] turn a fitted splat model into the
//! trainer's input: perturbed novel views with ground-truth ray and point maps in WebDataset
//! shards. [`coverage`] measures how near a
//! test frame stands to the cameras trained on; [`retrieval`] is the image-retrieval baseline. [`poses`] reads and scores poses.json files, and
//! [`axes`] splits their errors into the camera's axes. [`cli`] holds one module per `synth` subcommand.
pub mod axes;
pub mod cli;
pub mod coverage;
pub mod dataset;
pub mod init;
pub mod maps;
pub mod perturb;
pub mod render;
pub mod retrieval;
pub mod shard;
pub mod plots;
pub mod poses;
