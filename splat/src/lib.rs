//! 3D Gaussian Splatting for the GRLoc pipeline.
//!
//! Stages, in pipeline order: [`gaussians`] (the INRIA parameter layout) · [`ply`] (INRIA PLY
//! read/write) · [`camera`] (OpenCV pinhole cameras and the camera JSON file) · [`gpu`] (adapter,
//! kernel specs, buffers) · [`render`] (the forward rasterizer on wgpu) · [`backward`] (its
//! gradients; [`fixed_point`] twins the deterministic sums) · [`reference`] (the CPU oracle for
//! every GPU stage) · [`output`] (rendered frames and their files).
pub mod backward;
pub mod bench;
pub mod camera;
pub mod constants;
pub mod errors;
pub mod fit;
pub mod fixed_point;
pub mod gaussians;
pub mod gpu;
pub mod output;
pub mod ply;
pub mod render;
pub mod random_scene;
pub mod reference;
