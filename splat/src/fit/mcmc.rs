//! MCMC densification: 3DGS-MCMC (Kheradmand et al., "3D Gaussian Splatting as Markov Chain
//! Monte Carlo", 2024) as gsplat's `MCMCStrategy` (gsplat/strategy/mcmc.py, ops.py).
//!
//! Per fitting step, after the backward pass and the Adam step:
//! - **every step**, on the GPU: opacity-gated position noise ([`NoiseBinding`],
//!   `shaders/mcmc_noise.wgsl`, CPU twin [`mcmc_noise`]) and, before Adam, the gradients of the
//!   opacity and scale regularisers ([`RegGradBinding`], `shaders/mcmc_reg_grad.wgsl`, CPU twin
//!   [`mcmc_reg_grad`]);
//! - **on refine steps** ([`McmcConfig::is_refine_step`]), on the CPU over a read-back
//!   [`Gaussians`]: [`refine`] relocates dead Gaussians onto live ones ([`relocate`]) and then
//!   grows the set ([`sample_add`]), both with the opacity/scale formula of Eq. 9
//!   ([`compute_relocation`]). It returns the indices whose Adam moments must be reset.
//!
//! Formulas and their sources:
//! - dead: `sigmoid(o) <= min_opacity` (gsplat `MCMCStrategy._relocate_gs`);
//! - sources: drawn with replacement with probability proportional to opacity (gsplat
//!   `_multinomial_sample` = `torch.multinomial(..., replacement=True)`), among live Gaussians
//!   for relocation and among all for growth;
//! - copies per source `n = bincount(sources)[source] + 1`, clamped to `[1, 51]` (gsplat
//!   `relocate`/`sample_add` `ratios`, gsplat/relocation.py `ratios.clamp_(min=1, max=n_max)`);
//! - Eq. 9 (gsplat `compute_relocation` CUDA kernel): `o' = 1 - (1 - o)^(1/n)`,
//!   `s' = s * o / Σ_{i=1..n} Σ_{k=0..i-1} C(i-1, k) (-1)^k o'^(k+1) / sqrt(k+1)`;
//! - `o'` clamped to `[min_opacity, 1 - f32::EPSILON]` before the logit (gsplat `relocate`);
//! - growth target `min(cap_max, int(1.05 N))` (gsplat `_add_new_gs`);
//! - noise `Σ (ε · sigmoid(100 ((1 - o) - 0.995)) · lr_means · noise_lr)` (gsplat
//!   `inject_noise_to_position`, `MCMCPerturbCUDA.cu`);
//! - regularisers `opacity_reg · mean(sigmoid(o)) + scale_reg · mean(exp(s))` (gsplat
//!   simple_trainer).

use bytemuck::{Pod, Zeroable};
use glam::{DMat3, DVec3};
use rand::distr::weighted::WeightedIndex;
use rand::distr::Distribution;
use rand::Rng;
use rand_pcg::Pcg64;

use crate::constants::WG_SIZE;
use crate::gaussians::{sigmoid, Gaussians};
use crate::gpu::kernels::{kernel_spec, Binding, Kernel, KernelSpec};
use crate::gpu::{buffers, run_pass, GpuContext};
use crate::render::GpuScene;

/// Run length the schedule fields of [`McmcConfig`] are written for (gsplat simple_trainer
/// `max_steps` default).
pub const REFERENCE_STEPS: u32 = 30_000;
/// Most copies the relocation formula distinguishes (gsplat `MCMCStrategy.initialize_state`
/// binomial table `n_max = 51`; gsplat/relocation.py clamps `ratios` to `[1, n_max]`).
pub const MAX_COPIES: u32 = 51;
/// Upper opacity clamp is `1 - this` (gsplat `relocate`/`sample_add`:
/// `torch.finfo(torch.float32).eps`).
pub const OPACITY_CLAMP_EPS: f64 = f32::EPSILON as f64;
/// Steepness and centre of the noise gate `sigmoid(k (x - x0))` on `x = 1 - opacity` (gsplat
/// `inject_noise_to_position` `op_sigmoid(x, k=100, x0=0.995)`). Also in `mcmc_noise.wgsl`.
pub const NOISE_GATE_K: f32 = 100.0;
pub const NOISE_GATE_X0: f32 = 0.995;
/// Log-scales are clamped to this inside the noise covariance so that `Σ` stays finite in f32
/// (ours, not gsplat's: `exp(20)` m is beyond any scene). Also in `mcmc_noise.wgsl`.
pub const NOISE_MAX_LOG_SCALE: f32 = 20.0;
/// Uniform draws per Gaussian in the noise hash (two Box-Muller pairs). Also in
/// `mcmc_noise.wgsl`.
pub const NOISE_DRAWS: u32 = 4;
/// PCG stream of the refine-step RNG (an arbitrary fixed value).
const REFINE_STREAM: u128 = 0x6d63_6d63_7265_6c6f_6361_7465;

/// MCMC densification settings. [`Default`] holds gsplat's values, each cited there.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct McmcConfig {
    /// Most Gaussians growth may reach.
    pub cap_max: usize,
    /// Refinement runs on steps `start < step < stop` that are multiples of `every`; the three
    /// are given for a [`REFERENCE_STEPS`] run and scaled by [`McmcConfig::schedule`].
    pub refine_start: u32,
    pub refine_stop: u32,
    pub refine_every: u32,
    /// Gaussians with `sigmoid(logit) <= min_opacity` are dead; also the lower opacity clamp.
    pub min_opacity: f32,
    /// Position-noise multiplier on the means' learning rate.
    pub noise_lr: f32,
    /// Each refine step grows the count to `min(cap_max, floor(growth * N))`.
    pub growth: f64,
    /// Weight of `mean(sigmoid(opacity logit))` in the loss.
    pub opacity_reg: f32,
    /// Weight of `mean(exp(log scale))` (over all `3 n` entries) in the loss.
    pub scale_reg: f32,
    /// Seed of the relocation sampling and of the position noise.
    pub seed: u64,
}

impl Default for McmcConfig {
    fn default() -> Self {
        McmcConfig {
            cap_max: 1_000_000,   // gsplat MCMCStrategy default
            refine_start: 500,    // gsplat MCMCStrategy refine_start_iter
            refine_stop: 25_000,  // gsplat MCMCStrategy refine_stop_iter
            refine_every: 100,    // gsplat MCMCStrategy refine_every
            min_opacity: 0.005,   // gsplat MCMCStrategy min_opacity
            noise_lr: 5e5,        // gsplat MCMCStrategy noise_lr
            growth: 1.05,         // gsplat MCMCStrategy._add_new_gs int(1.05 * N)
            opacity_reg: 0.01,    // gsplat simple_trainer --opacity-reg for the mcmc preset
            scale_reg: 0.01,      // gsplat simple_trainer --scale-reg for the mcmc preset
            seed: 42,             // gsplat simple_trainer set_random_seed(42)
        }
    }
}

/// The refine schedule of one run length.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct RefineSchedule {
    pub start: u32,
    pub stop: u32,
    pub every: u32,
}

impl McmcConfig {
    /// The schedule for a run of `total_steps`: each field times `total_steps / 30_000`,
    /// truncated (gsplat simple_trainer `Config.adjust_steps(factor)`: `int(x * factor)`), with
    /// `every` at least 1.
    pub fn schedule(&self, total_steps: u32) -> RefineSchedule {
        let scale = |x: u32| (x as u64 * total_steps as u64 / REFERENCE_STEPS as u64) as u32;
        RefineSchedule {
            start: scale(self.refine_start),
            stop: scale(self.refine_stop),
            every: scale(self.refine_every).max(1),
        }
    }

    /// Whether `step` (0-based) of a `total_steps` run refines: `start < step < stop` and
    /// `step % every == 0` (gsplat `MCMCStrategy.step_post_backward`).
    #[allow(clippy::manual_is_multiple_of)] // u32::is_multiple_of needs Rust 1.87; README: 1.85+
    pub fn is_refine_step(&self, step: u32, total_steps: u32) -> bool {
        let s = self.schedule(total_steps);
        step > s.start && step < s.stop && step % s.every == 0
    }

    /// The noise kernel's `scaler` for the current means learning rate:
    /// `lr_means * noise_lr` (gsplat `step_post_backward(..., lr)`, `scaler=lr * noise_lr`;
    /// gsplat simple_trainer passes the means scheduler's lr after the optimizer step).
    pub fn noise_scaler(&self, lr_means: f32) -> f32 {
        lr_means * self.noise_lr
    }

    /// Gaussian count after growth from `n`: `min(cap_max, floor(growth * n))`, never below
    /// `n` (gsplat `_add_new_gs`).
    pub fn growth_target(&self, n: usize) -> usize {
        ((self.growth * n as f64) as usize).min(self.cap_max).max(n)
    }

    /// The noise kernel's 32-bit seed.
    pub fn noise_seed(&self) -> u32 {
        (self.seed ^ (self.seed >> 32)) as u32
    }
}

// ---------------------------------------------------------------------------------------------
// Relocation and growth (CPU)
// ---------------------------------------------------------------------------------------------

/// Eq. 9 of 3DGS-MCMC (gsplat `compute_relocation`): a Gaussian of opacity `opacity` that is
/// to become `copies` identical Gaussians gets opacity `o' = 1 - (1 - o)^(1/n)` and its scales
/// multiplied by `o / D`, `D = Σ_{i=1..n} Σ_{k=0..i-1} C(i-1, k) (-1)^k o'^(k+1) / sqrt(k+1)`.
/// Returns `(o', o / D)`, both unclamped (the caller clamps `o'`, as gsplat does).
///
/// `copies` is clamped to `[1, MAX_COPIES]` as gsplat's `ratios`. `opacity` is clamped to
/// `[0, 1 - f32::EPSILON]` first (ours, the upper clamp gsplat applies to `o'`: at
/// `o = o' = 1` the sum's largest term is `C(51, 25) = 2.5e14`, leaving ~2 digits in f64 and
/// none in f32). `D` is evaluated in f64 in the collapsed form
/// `Σ_{j=1..n} (-1)^(j+1) C(n, j) o'^j / sqrt(j)`, equal to the double sum by
/// `Σ_{i=k+1..n} C(i-1, k) = C(n, k+1)`; its largest term is below 2e5 for these inputs, so
/// cancellation costs at most ~1e-11 relative.
pub fn compute_relocation(opacity: f64, copies: u32) -> (f64, f64) {
    let n = copies.clamp(1, MAX_COPIES);
    let o = opacity.clamp(0.0, 1.0 - OPACITY_CLAMP_EPS);
    // o' = 1 - exp(ln(1 - o) / n), accurate for small o.
    let o_new = -((-o).ln_1p() / n as f64).exp_m1();
    let mut denom = 0.0;
    let mut binom = 1.0; // C(n, j)
    let mut power = 1.0; // o'^j
    for j in 1..=n {
        binom = binom * (n - j + 1) as f64 / j as f64;
        power *= o_new;
        let sign = if j % 2 == 1 { 1.0 } else { -1.0 };
        denom += sign * binom * power / (j as f64).sqrt();
    }
    let factor = if denom > 0.0 && o > 0.0 { o / denom } else { 1.0 };
    (o_new, factor)
}

/// Logit of a relocated opacity after gsplat's clamp to `[min_opacity, 1 - f32::EPSILON]`.
fn clamped_logit(o_new: f64, min_opacity: f32) -> f32 {
    let o = o_new.clamp(min_opacity as f64, 1.0 - OPACITY_CLAMP_EPS);
    (o / (1.0 - o)).ln() as f32
}

/// Opacity of a logit in f64, as a sampling weight: 0 when not finite (never drawn).
fn opacity_weight(x: f32) -> f64 {
    let o = 1.0 / (1.0 + (-(x as f64)).exp());
    if o.is_finite() {
        o
    } else {
        0.0
    }
}

/// Copies of sources written by [`relocate`] or [`sample_add`]: `targets[j]` became a copy of
/// `sources[j]` (sources repeat when drawn more than once).
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct Resample {
    /// `[copies]`: the sampled source of each copy.
    pub sources: Vec<u32>,
    /// `[copies]`: the dead index overwritten (relocation) or the new index (growth).
    pub targets: Vec<u32>,
}

impl Resample {
    /// Sources and targets, sorted and deduplicated.
    pub fn touched(&self) -> Vec<u32> {
        let mut t: Vec<u32> = self.sources.iter().chain(&self.targets).copied().collect();
        t.sort_unstable();
        t.dedup();
        t
    }
}

/// Draws `count` indices into `weights` with replacement, with probability proportional to
/// the weight (`torch.multinomial(weights, count, replacement=True)`). `None` when no weight
/// is positive.
fn multinomial<R: Rng + ?Sized>(weights: &[f64], count: usize, rng: &mut R) -> Option<Vec<usize>> {
    let dist = WeightedIndex::new(weights).ok()?;
    Some((0..count).map(|_| dist.sample(rng)).collect())
}

/// Applies Eq. 9 to every distinct source, with `n` = its number of draws + 1 (the source
/// keeps one copy; gsplat `ratios = bincount(sampled_idxs)[sampled_idxs] + 1`).
fn update_sources(g: &mut Gaussians, sources: &[u32], min_opacity: f32) {
    let mut draws: std::collections::HashMap<u32, u32> = std::collections::HashMap::new();
    for &s in sources {
        *draws.entry(s).or_insert(0) += 1;
    }
    for (&s, &count) in &draws {
        let s = s as usize;
        let (o_new, factor) = compute_relocation(opacity_weight(g.opacity_logits[s]), count + 1);
        g.opacity_logits[s] = clamped_logit(o_new, min_opacity);
        // log(exp(s) * factor), in the log domain so that huge or tiny scales cannot overflow.
        let ln_factor = factor.ln();
        for v in &mut g.log_scales[s] {
            *v = (*v as f64 + ln_factor) as f32;
        }
    }
}

/// Overwrites Gaussian `dst` with Gaussian `src` (every field).
fn copy_gaussian(g: &mut Gaussians, src: usize, dst: usize) {
    g.means[dst] = g.means[src];
    g.log_scales[dst] = g.log_scales[src];
    g.quats[dst] = g.quats[src];
    g.opacity_logits[dst] = g.opacity_logits[src];
    g.sh_dc[dst] = g.sh_dc[src];
    let k = g.rest_coeffs() * 3;
    g.sh_rest.copy_within(src * k..(src + 1) * k, dst * k);
}

/// Whether Gaussian `i` is dead: `sigmoid(logit) <= min_opacity` in f32 (gsplat compares the
/// float32 sigmoid); a NaN logit counts as dead.
pub fn is_dead(logit: f32, min_opacity: f32) -> bool {
    let o = sigmoid(logit);
    o.is_nan() || o <= min_opacity
}

/// Relocates every dead Gaussian onto a live one (gsplat `relocate`): sources are drawn among
/// the live Gaussians by opacity, each source gets Eq. 9's opacity and scales, and each dead
/// Gaussian becomes a copy of its source. Nothing happens without dead or without live ones
/// (3DGS-MCMC `relocate_gs` returns early then).
pub fn relocate<R: Rng + ?Sized>(g: &mut Gaussians, min_opacity: f32, rng: &mut R) -> Resample {
    let (dead, alive): (Vec<usize>, Vec<usize>) =
        (0..g.len()).partition(|&i| is_dead(g.opacity_logits[i], min_opacity));
    if dead.is_empty() || alive.is_empty() {
        return Resample::default();
    }
    let weights: Vec<f64> = alive.iter().map(|&i| opacity_weight(g.opacity_logits[i])).collect();
    let Some(draws) = multinomial(&weights, dead.len(), rng) else {
        return Resample::default();
    };
    let sources: Vec<u32> = draws.iter().map(|&j| alive[j] as u32).collect();
    update_sources(g, &sources, min_opacity);
    for (&d, &s) in dead.iter().zip(&sources) {
        copy_gaussian(g, s as usize, d);
    }
    Resample { sources, targets: dead.iter().map(|&d| d as u32).collect() }
}

/// Appends `count` Gaussians (gsplat `sample_add`): sources are drawn among all Gaussians by
/// opacity, each source gets Eq. 9's opacity and scales, and the copies are appended in draw
/// order at indices `len..len + count`.
pub fn sample_add<R: Rng + ?Sized>(g: &mut Gaussians, count: usize, min_opacity: f32, rng: &mut R) -> Resample {
    if count == 0 || g.is_empty() {
        return Resample::default();
    }
    let weights: Vec<f64> = g.opacity_logits.iter().map(|&l| opacity_weight(l)).collect();
    let Some(draws) = multinomial(&weights, count, rng) else {
        return Resample::default();
    };
    let sources: Vec<u32> = draws.iter().map(|&j| j as u32).collect();
    update_sources(g, &sources, min_opacity);
    let first = g.len();
    let k = g.rest_coeffs() * 3;
    g.means.reserve(count);
    g.sh_rest.reserve(count * k);
    for &s in &sources {
        let s = s as usize;
        g.means.push(g.means[s]);
        g.log_scales.push(g.log_scales[s]);
        g.quats.push(g.quats[s]);
        g.opacity_logits.push(g.opacity_logits[s]);
        g.sh_dc.push(g.sh_dc[s]);
        g.sh_rest.extend_from_within(s * k..(s + 1) * k);
    }
    Resample { sources, targets: (first..first + count).map(|i| i as u32).collect() }
}

/// What one refine step did.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct RefineReport {
    /// Gaussian count before the step.
    pub before: usize,
    pub relocation: Resample,
    pub growth: Resample,
    /// Every index whose parameters changed or that is new (relocation sources and dead
    /// targets, growth sources, appended indices `>= before`), sorted, unique: reset the Adam
    /// moments of these (new ones start at zero). gsplat resets a subset: relocation sources
    /// and the appended ones; it keeps the dead slots' old moments and the growth sources'.
    pub touched: Vec<u32>,
}

impl RefineReport {
    pub fn relocated(&self) -> usize {
        self.relocation.targets.len()
    }
    pub fn added(&self) -> usize {
        self.growth.targets.len()
    }
}

/// The RNG of refine step `step`: a pure function of `(seed, step)`, so that a resumed run
/// draws what the uninterrupted one would have.
pub fn refine_rng(seed: u64, step: u32) -> Pcg64 {
    Pcg64::new(((seed as u128) << 64) | step as u128, REFINE_STREAM)
}

/// One refine step over a read-back model (gsplat `MCMCStrategy.step_post_backward` on a
/// refine step): relocation of the dead, then growth to [`McmcConfig::growth_target`].
pub fn refine(g: &mut Gaussians, cfg: &McmcConfig, step: u32) -> RefineReport {
    let mut rng = refine_rng(cfg.seed, step);
    let before = g.len();
    let relocation = relocate(g, cfg.min_opacity, &mut rng);
    let add = cfg.growth_target(g.len()) - g.len();
    let growth = sample_add(g, add, cfg.min_opacity, &mut rng);
    let mut touched = relocation.touched();
    touched.extend(growth.touched());
    touched.sort_unstable();
    touched.dedup();
    RefineReport { before, relocation, growth, touched }
}

// ---------------------------------------------------------------------------------------------
// Position noise and regularisers: CPU twins
// ---------------------------------------------------------------------------------------------

/// PCG hash (Jarzynski & Olano 2020, "Hash Functions for GPU Rendering"), as in
/// `mcmc_noise.wgsl`: a bijection on u32.
pub fn pcg_hash(v: u32) -> u32 {
    let state = v.wrapping_mul(747_796_405).wrapping_add(2_891_336_453);
    let word = ((state >> ((state >> 28) + 4)) ^ state).wrapping_mul(277_803_737);
    (word >> 22) ^ word
}

/// Uniform in (0, 1) from a hash: `(top 23 bits + 0.5) / 2^23` (exact in f32 and f64).
fn to_unit(h: u32) -> f64 {
    ((h >> 9) as f64 + 0.5) / 8_388_608.0
}

/// The three standard normals `mcmc_noise.wgsl` draws for Gaussian `index` at `(seed, step)`:
/// uniforms `pcg(base ^ pcg(4 index + k))`, `base = pcg(pcg(seed) ^ step)`, then Box-Muller
/// with angles in `(-pi, pi)`. `index < 2^30`.
pub fn noise_normals(seed: u32, step: u32, index: u32) -> [f64; 3] {
    let base = pcg_hash(pcg_hash(seed) ^ step);
    let u: [f64; 4] = std::array::from_fn(|k| to_unit(pcg_hash(base ^ pcg_hash(NOISE_DRAWS * index + k as u32))));
    let two_pi = std::f64::consts::TAU;
    let (r0, t0) = ((-2.0 * u[0].ln()).sqrt(), two_pi * (u[1] - 0.5));
    let (r1, t1) = ((-2.0 * u[2].ln()).sqrt(), two_pi * (u[3] - 0.5));
    [r0 * t0.cos(), r0 * t0.sin(), r1 * t1.cos()]
}

/// Logistic function without overflow.
fn sigmoid_stable(x: f64) -> f64 {
    let e = (-x.abs()).exp();
    if x >= 0.0 {
        1.0 / (1.0 + e)
    } else {
        e / (1.0 + e)
    }
}

/// The noise gate of an opacity logit: `sigmoid(100 ((1 - o) - 0.995))` (gsplat `op_sigmoid`
/// of `1 - opacities`).
pub fn noise_gate(logit: f32) -> f64 {
    let one_minus_o = sigmoid_stable(-(logit as f64));
    sigmoid_stable(NOISE_GATE_K as f64 * (one_minus_o - NOISE_GATE_X0 as f64))
}

/// The covariance `R S S^T R^T` the noise uses, log-scales `[3]` clamped to
/// [`NOISE_MAX_LOG_SCALE`], quaternion `[4]` `(w, x, y, z)` normalised; `None` when the
/// quaternion's f32 squared norm is zero or not finite (the kernel skips those).
pub fn noise_covariance(log_scales: [f32; 3], quat: [f32; 4]) -> Option<DMat3> {
    let qn32: f32 = quat.iter().map(|v| v * v).sum();
    if !(qn32 > 0.0 && qn32.is_finite()) {
        return None;
    }
    let [w, x, y, z] = quat.map(f64::from);
    let norm = (w * w + x * x + y * y + z * z).sqrt();
    let (w, x, y, z) = (w / norm, x / norm, y / norm, z / norm);
    let r = DMat3::from_cols(
        DVec3::new(1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y + w * z), 2.0 * (x * z - w * y)),
        DVec3::new(2.0 * (x * y - w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z + w * x)),
        DVec3::new(2.0 * (x * z + w * y), 2.0 * (y * z - w * x), 1.0 - 2.0 * (x * x + y * y)),
    );
    let s = DVec3::from(log_scales.map(|v| (v.min(NOISE_MAX_LOG_SCALE) as f64).exp()));
    Some(r * DMat3::from_diagonal(s * s) * r.transpose())
}

/// CPU twin of `mcmc_noise.wgsl` (f64): `means[i] += Σ_i (ε_i · gate(o_i) · scaler)` for every
/// Gaussian of `g`, with [`noise_normals`]`(seed, step, i)`; `scaler` = `lr_means * noise_lr`.
pub fn mcmc_noise(g: &mut Gaussians, scaler: f64, step: u32, seed: u32) {
    for i in 0..g.len() {
        let Some(cov) = noise_covariance(g.log_scales[i], g.quats[i]) else { continue };
        let eps = DVec3::from(noise_normals(seed, step, i as u32));
        let d = cov * (eps * (noise_gate(g.opacity_logits[i]) * scaler));
        for (a, m) in g.means[i].iter_mut().enumerate() {
            *m = (*m as f64 + d[a]) as f32;
        }
    }
}

/// The regularisation loss `opacity_reg · mean_i sigmoid(o_i) + scale_reg · mean_{i,j} exp(s_ij)`
/// (gsplat simple_trainer), in f64; 0 for an empty model.
pub fn mcmc_reg_loss(g: &Gaussians, opacity_reg: f64, scale_reg: f64) -> f64 {
    if g.is_empty() {
        return 0.0;
    }
    let n = g.len() as f64;
    let o: f64 = g.opacity_logits.iter().map(|&l| sigmoid_stable(l as f64)).sum();
    let s: f64 = g.log_scales.iter().flatten().map(|&v| (v as f64).exp()).sum();
    opacity_reg * o / n + scale_reg * s / (3.0 * n)
}

/// CPU twin of `mcmc_reg_grad.wgsl` (f64): adds the gradient of [`mcmc_reg_loss`] to
/// `grad_opacity_logits` `[n]` and `grad_log_scales` `[n][3]`.
pub fn mcmc_reg_grad(
    g: &Gaussians,
    opacity_reg: f64,
    scale_reg: f64,
    grad_opacity_logits: &mut [f32],
    grad_log_scales: &mut [[f32; 3]],
) {
    let n = g.len();
    assert_eq!(grad_opacity_logits.len(), n, "grad_opacity_logits is [n]");
    assert_eq!(grad_log_scales.len(), n, "grad_log_scales is [n][3]");
    let (co, cs) = reg_coefficients(n, opacity_reg, scale_reg);
    for (go, &l) in grad_opacity_logits.iter_mut().zip(&g.opacity_logits) {
        let l = l as f64;
        *go = (*go as f64 + co * sigmoid_stable(l) * sigmoid_stable(-l)) as f32;
    }
    for (gs, ls) in grad_log_scales.iter_mut().zip(&g.log_scales) {
        for (v, &s) in gs.iter_mut().zip(ls) {
            *v = (*v as f64 + cs * (s as f64).exp()) as f32;
        }
    }
}

/// `(opacity_reg / n, scale_reg / (3 n))`, zeros for `n = 0`.
fn reg_coefficients(n: usize, opacity_reg: f64, scale_reg: f64) -> (f64, f64) {
    if n == 0 {
        return (0.0, 0.0);
    }
    (opacity_reg / n as f64, scale_reg / (3.0 * n as f64))
}

// ---------------------------------------------------------------------------------------------
// GPU kernels
// ---------------------------------------------------------------------------------------------

/// `NoiseParams` in shaders/mcmc_noise.wgsl.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Pod, Zeroable)]
pub struct NoiseParams {
    pub n: u32,
    pub step: u32,
    pub seed: u32,
    /// `lr_means * noise_lr`.
    pub scaler: f32,
}

/// `RegParams` in shaders/mcmc_reg_grad.wgsl.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Pod, Zeroable)]
pub struct RegParams {
    pub n: u32,
    /// `opacity_reg / n`.
    pub opacity_coeff: f32,
    /// `scale_reg / (3 n)`.
    pub scale_coeff: f32,
    pub pad: u32,
}

use Binding::{Storage as R, StorageRw as W, Uniform as U};

/// Position noise: params, means `[n][3]` (rw), log_scales `[n][3]`, quats `[n][4]`,
/// opacity_logits `[n]`.
pub const MCMC_NOISE: KernelSpec = kernel_spec!("mcmc_noise.wgsl", "mcmc_noise", &[U(std::mem::size_of::<NoiseParams>()), W, R, R, R]);
/// Regulariser gradients: params, opacity_logits `[n]`, log_scales `[n][3]`,
/// grad_opacity_logits `[n]` (rw), grad_log_scales `[n][3]` (rw).
pub const MCMC_REG_GRAD: KernelSpec = kernel_spec!("mcmc_reg_grad.wgsl", "mcmc_reg_grad", &[U(std::mem::size_of::<RegParams>()), R, R, W, W]);

/// This module's kernels, for `splat::gpu::kernels::REGISTRY`.
pub const SPECS: &[&KernelSpec] = &[&MCMC_NOISE, &MCMC_REG_GRAD];

/// The MCMC pipelines, compiled once.
pub struct McmcKernels {
    pub noise: Kernel,
    pub reg_grad: Kernel,
}

impl McmcKernels {
    pub fn new(device: &wgpu::Device) -> Self {
        McmcKernels { noise: Kernel::standalone(device, &MCMC_NOISE), reg_grad: Kernel::standalone(device, &MCMC_REG_GRAD) }
    }
}

fn dispatch(pass: &mut wgpu::ComputePass<'_>, kernel: &Kernel, bind: &wgpu::BindGroup, n: u32) {
    kernel.record_blocks(pass, bind, n.div_ceil(WG_SIZE));
}

/// The noise kernel bound to one scene's parameter buffers.
pub struct NoiseBinding {
    n: u32,
    params: wgpu::Buffer,
    bind: wgpu::BindGroup,
}

impl NoiseBinding {
    /// Over a [`GpuScene`]'s buffers (rebuild it when the scene is re-uploaded after a refine
    /// step).
    pub fn new(device: &wgpu::Device, k: &McmcKernels, scene: &GpuScene) -> Self {
        Self::from_buffers(device, k, scene.num_gaussians, &scene.means, &scene.log_scales, &scene.quats, &scene.opacity_logits)
    }

    /// Over flat f32 buffers: means `[n][3]` (updated in place), log_scales `[n][3]`, quats
    /// `[n][4]`, opacity_logits `[n]`. `n < 2^30`.
    pub fn from_buffers(
        device: &wgpu::Device,
        k: &McmcKernels,
        n: u32,
        means: &wgpu::Buffer,
        log_scales: &wgpu::Buffer,
        quats: &wgpu::Buffer,
        opacity_logits: &wgpu::Buffer,
    ) -> Self {
        assert!(n < 1 << 30, "the noise hash counts 4 draws per Gaussian in u32");
        let params = buffers::uniform_init(device, "mcmc_noise_params", &NoiseParams { n, ..Default::default() });
        let bind = k.noise.bind(device, &[&params, means, log_scales, quats, opacity_logits]);
        NoiseBinding { n, params, bind }
    }

    /// Writes this step's uniform and records the dispatch into `pass`. The uniform is written
    /// with `queue.write_buffer`, which lands before the next submit: record at most one noise
    /// dispatch per submit. `scaler` = [`McmcConfig::noise_scaler`].
    pub fn encode(&self, queue: &wgpu::Queue, k: &McmcKernels, pass: &mut wgpu::ComputePass<'_>, step: u32, seed: u32, scaler: f32) {
        let p = NoiseParams { n: self.n, step, seed, scaler };
        queue.write_buffer(&self.params, 0, bytemuck::bytes_of(&p));
        dispatch(pass, &k.noise, &self.bind, self.n);
    }
}

/// The regulariser-gradient kernel bound to one scene and its gradient buffers.
pub struct RegGradBinding {
    n: u32,
    _params: wgpu::Buffer,
    bind: wgpu::BindGroup,
}

impl RegGradBinding {
    /// Over a [`GpuScene`] and flat f32 gradient buffers `grad_opacity_logits` `[n]` and
    /// `grad_log_scales` `[n][3]` (added to, not overwritten).
    pub fn new(
        device: &wgpu::Device,
        k: &McmcKernels,
        scene: &GpuScene,
        grad_opacity_logits: &wgpu::Buffer,
        grad_log_scales: &wgpu::Buffer,
        opacity_reg: f32,
        scale_reg: f32,
    ) -> Self {
        let n = scene.num_gaussians;
        let (co, cs) = reg_coefficients(n as usize, opacity_reg as f64, scale_reg as f64);
        let p = RegParams { n, opacity_coeff: co as f32, scale_coeff: cs as f32, pad: 0 };
        let params = buffers::uniform_init(device, "mcmc_reg_params", &p);
        let bind = k.reg_grad.bind(device, &[&params, &scene.opacity_logits, &scene.log_scales, grad_opacity_logits, grad_log_scales]);
        RegGradBinding { n, _params: params, bind }
    }

    /// Records the dispatch (after the backward pass has written the gradients).
    pub fn encode(&self, k: &McmcKernels, pass: &mut wgpu::ComputePass<'_>) {
        dispatch(pass, &k.reg_grad, &self.bind, self.n);
    }
}

/// Runs the noise kernel once on `scene` and submits (tests and tools).
pub fn run_noise(ctx: &GpuContext, k: &McmcKernels, scene: &GpuScene, step: u32, seed: u32, scaler: f32) {
    let b = NoiseBinding::new(&ctx.device, k, scene);
    run_pass(ctx, |pass| b.encode(&ctx.queue, k, pass, step, seed, scaler));
}

/// Runs the regulariser-gradient kernel once and submits (tests and tools).
pub fn run_reg_grad(
    ctx: &GpuContext,
    k: &McmcKernels,
    scene: &GpuScene,
    grad_opacity_logits: &wgpu::Buffer,
    grad_log_scales: &wgpu::Buffer,
    opacity_reg: f32,
    scale_reg: f32,
) {
    let b = RegGradBinding::new(&ctx.device, k, scene, grad_opacity_logits, grad_log_scales, opacity_reg, scale_reg);
    run_pass(ctx, |pass| b.encode(k, pass));
}
