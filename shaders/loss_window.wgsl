// The SSIM window of the photometric loss's four blur passes (`#include`d by loss_blur_h.wgsl,
// loss_ssim.wgsl, loss_grad_blur_h.wgsl and loss_grad.wgsl, which all bind `params:
// LossParams`). Rust twin: splat::fit::loss::{SSIM_RADIUS, ssim_window}.

// Window radius: 11x11 window (INRIA 3DGS `ssim(window_size=11)`).
const SSIM_RADIUS: i32 = 5;

// Tap `k` of the window, 0 outside it.
fn tap(k: i32) -> f32 {
    if k < 0 || k > 2 * SSIM_RADIUS {
        return 0.0;
    }
    return params.window[k / 4][k % 4];
}
