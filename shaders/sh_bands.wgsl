// The SH rest coefficients by band, shared by sh.wgsl and sh_bwd.wgsl (`#include`d): one
// buffer per band so that none exceeds a 128 MiB binding below 1.6M degree-3 Gaussians. Band
// l is [n][2l + 1][3]; a band above the model's degree is unused.

@group(0) @binding(3) var<storage, read> sh_band1: array<f32>; // [n][3][3]
@group(0) @binding(4) var<storage, read> sh_band2: array<f32>; // [n][5][3]
@group(0) @binding(5) var<storage, read> sh_band3: array<f32>; // [n][7][3]

// Where bands 2 and 3 start among a Gaussian's 15 rest coefficients.
const BAND2_FIRST: u32 = 3u;
const BAND3_FIRST: u32 = 8u;

// Coefficient k of Gaussian i's band 1, 2 or 3. One function per band rather than one
// branching on k: llvmpipe runs every side of a branch.
fn band1(i: u32, k: u32) -> vec3<f32> {
    let j = 3u * (3u * i + k);
    return vec3<f32>(sh_band1[j], sh_band1[j + 1u], sh_band1[j + 2u]);
}

fn band2(i: u32, k: u32) -> vec3<f32> {
    let j = 3u * (5u * i + k);
    return vec3<f32>(sh_band2[j], sh_band2[j + 1u], sh_band2[j + 2u]);
}

fn band3(i: u32, k: u32) -> vec3<f32> {
    let j = 3u * (7u * i + k);
    return vec3<f32>(sh_band3[j], sh_band3[j + 1u], sh_band3[j + 2u]);
}
