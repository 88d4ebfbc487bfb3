//! Rust mirrors of the WGSL uniform structs. Sizes are checked against the shaders by
//! `kernels::check_spec` (naga layouter); field order and padding follow WGSL's layout rules.

use bytemuck::{Pod, Zeroable};

use crate::camera::Camera;
use crate::constants::{FOV_CLAMP_MARGIN, TILE_SIZE};

/// `Camera` in shaders/common.wgsl (144 bytes).
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub struct CameraUniform {
    /// World-to-camera, column-major.
    pub w2c: [[f32; 4]; 4],
    pub focal: [f32; 2],
    pub principal: [f32; 2],
    pub img_size: [u32; 2],
    pub tile_count: [u32; 2],
    pub centre: [f32; 3],
    pub sh_degree: u32,
    pub background: [f32; 3],
    pub num_gaussians: u32,
    /// Where the EWA Jacobian clamps `x / z` and `y / z` ([`fov_clamp`]): `+` side, `-` side.
    pub fov_lim_pos: [f32; 2],
    pub fov_lim_neg: [f32; 2],
}

/// The limits of `x / z` and `y / z` at which the projection's Jacobian is clamped: the image's
/// field of view widened by [`FOV_CLAMP_MARGIN`] of its half-width on each side (gsplat
/// `persp_proj`), as `(positive, negative)` magnitudes. In f32, as the kernels used to compute
/// them. They are the full image's: a band of it rendered alone keeps them, so that its
/// Gaussians get the whole frame's footprints.
pub fn fov_clamp(camera: &Camera) -> ([f32; 2], [f32; 2]) {
    let size = [camera.width as f32, camera.height as f32];
    let f = [camera.fx as f32, camera.fy as f32];
    let c = [camera.cx as f32, camera.cy as f32];
    let lim = |k: usize| {
        let tan_fov = 0.5 * size[k] / f[k];
        ((size[k] - c[k]) / f[k] + FOV_CLAMP_MARGIN * tan_fov, c[k] / f[k] + FOV_CLAMP_MARGIN * tan_fov)
    };
    let (x, y) = (lim(0), lim(1));
    ([x.0, y.0], [x.1, y.1])
}

impl CameraUniform {
    pub fn new(camera: &Camera, sh_degree: u32, background: [f32; 3], num_gaussians: u32) -> Self {
        let w2c = camera.w2c().as_mat4().to_cols_array_2d();
        let c = camera.centre().as_vec3();
        let (tx, ty) = tile_count(camera.width, camera.height);
        let (fov_lim_pos, fov_lim_neg) = fov_clamp(camera);
        CameraUniform {
            w2c,
            focal: [camera.fx as f32, camera.fy as f32],
            principal: [camera.cx as f32, camera.cy as f32],
            img_size: [camera.width, camera.height],
            tile_count: [tx, ty],
            centre: c.to_array(),
            sh_degree,
            background,
            num_gaussians,
            fov_lim_pos,
            fov_lim_neg,
        }
    }

    /// The same with the Jacobian clamp of `frame`, the image this camera is a crop of.
    pub fn with_fov_clamp_of(self, frame: &Camera) -> Self {
        let (fov_lim_pos, fov_lim_neg) = fov_clamp(frame);
        CameraUniform { fov_lim_pos, fov_lim_neg, ..self }
    }
}

/// Tiles per row and column for an image size.
pub fn tile_count(width: u32, height: u32) -> (u32, u32) {
    (width.div_ceil(TILE_SIZE), height.div_ceil(TILE_SIZE))
}

/// `LengthParams` in shaders/common.wgsl.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, Pod, Zeroable)]
pub struct LengthParams {
    pub n: u32,
    pub pad: [u32; 3],
}

/// `IsectParams` in shaders/common.wgsl.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, Pod, Zeroable)]
pub struct IsectParams {
    pub n: u32,
    pub capacity: u32,
    pub max_wg_x: u32,
    pub pad: u32,
}

/// `SortParams` in shaders/radix_sort.wgsl.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, Pod, Zeroable)]
pub struct SortParams {
    pub shift: u32,
    pub pad: [u32; 3],
}
