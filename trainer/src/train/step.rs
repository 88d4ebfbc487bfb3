//! One optimisation step: the loss of a mixed real/synthetic batch and its AdamW step, data
//! parallel over the training devices.
use anyhow::{bail, Result};
use burn::module::{Module, ParamGroup};
use burn::optim::lr_scheduler::module_lr_scheduler::{ModuleLearningRate, ModuleLrScheduler};
use burn::optim::{GradientsAccumulator, GradientsParams};
use burn::tensor::{Device, Tensor};
use synth::shard::Domain;

use super::{State, DOMAIN_PARAM_PATH};
use crate::data::{self, Item, SceneNorm};
use crate::loss::{self, AdaptiveWeights, LossSwitches, Targets, Term};
use crate::model::{GrlocNet, Prediction, Variant};

/// Every parameter's learning rate this step: `lr`, times `domain_lr_mult` for the domain
/// classifiers'.
pub fn step_lr(lr: f64, domain_lr_mult: f64) -> ModuleLearningRate {
    if domain_lr_mult == 1.0 {
        return lr.into();
    }
    ModuleLrScheduler::new(lr).with_group(ParamGroup::from_predicate(DOMAIN_PARAM_PATH), lr * domain_lr_mult).step()
}

/// Which loss groups a variant uses.
pub fn switches(variant: Variant) -> LossSwitches {
    LossSwitches { pose: variant != Variant::GrOnly, geometry: variant != Variant::Apr }
}

/// Loss terms of one domain's slice of a batch.
/// `scale`: the scene normalisation's scale (canonical points are `d_cam / scale`).
pub fn batch_terms(pred: &Prediction, tg: &Targets, grid: usize, p: u32, sw: LossSwitches, scale: f64) -> loss::Terms {
    let mut terms = Vec::new();
    if sw.pose {
        let p_cam = tg.d_cam_bn3.clone().mul_scalar(1.0 / scale);
        let (r, t) = GrlocNet::pose(pred, tg.d_cam_bn3.clone(), p_cam);
        terms.extend(loss::pose_terms(r, t, tg, p));
    }
    if sw.geometry {
        terms.extend(loss::geometry_terms(pred, tg, p));
        terms.extend(loss::regularization_terms(pred, tg, grid, p));
    }
    terms
}

/// What one optimisation step needs besides the model and the batch.
#[derive(Clone, Copy, Debug)]
pub struct StepContext {
    /// Gradient reversal strength.
    pub lambda: f32,
    pub grid: usize,
    /// Exponent of the Lp terms (1 in warm-up, then 2).
    pub p: u32,
    pub sw: LossSwitches,
    pub norm: SceneNorm,
    /// `w_domain`; `None` trains without the domain classifier (`--no-da`).
    pub domain_weight: Option<f32>,
    /// `--domain-lr-mult`.
    pub domain_lr_mult: f64,
    /// Seed of the step's stochastic-depth masks ([`drop_path_seed`] of the run's seed and step).
    pub drop_seed: u64,
}

/// Seed of the stochastic-depth masks of `step`: a function of the run's seed and the step
/// alone, so that a resumed run draws the masks that a run never stopped would have
/// (data-parallel worker k seeds its stream with this `^ k`).
pub fn drop_path_seed(seed: u64, step: u64) -> u64 {
    // Odd 64-bit constants (SplitMix64's increment and multiplier) spread the two inputs over
    // the seed's bits; Pcg64::seed_from_u64 mixes the result further.
    seed.wrapping_mul(0x9e37_79b9_7f4a_7c15) ^ step.wrapping_mul(0xbf58_476d_1ce4_e5b9)
}

/// One AdamW step on `items` (`[main.., real..]`: the first `n_main` are the synthetic batch,
/// or all of it without synthetic data, then as many real ones), data parallel over `devices`
/// as burn-train's multi-device strategy: shard k (a contiguous share of the synthetic part and
/// the same share of the real part, so each shard holds both domains) runs forward and backward
/// on `devices[k]` with its own fork of the model, its loss weighted by its share of the batch,
/// so the summed gradient is the whole batch's (every term is a mean over samples); the
/// gradients are moved to `devices[0]`, summed, and the optimizer steps there. Adaptive loss
/// weights seen for the first time are taken from shard 0. Returns the batch loss and the
/// logged weighted terms (shard 0's).
pub fn optimisation_step(state: &mut State, items: &[&Item], n_main: usize, devices: &[Device], lr: f64, ctx: &StepContext) -> Result<(f32, Vec<(String, f32)>)> {
    anyhow::ensure!(!devices.is_empty(), "no training device");
    let k = devices.len().min(n_main).max(1);
    let step = if k == 1 { one_device_step(state, items, &devices[0], ctx)? } else { data_parallel_step(state, items, n_main, &devices[..k], ctx)? };
    state.net = state.optim.step(step_lr(lr, ctx.domain_lr_mult), state.net.clone(), step.grads);
    Ok((step.value, step.logged))
}

/// The batch's gradient, loss and logged terms (the adaptive weights updated in `state`).
struct StepGrads {
    grads: GradientsParams,
    value: f32,
    logged: Vec<(String, f32)>,
}

/// Forward and backward of the whole batch on `device`.
fn one_device_step(state: &mut State, items: &[&Item], device: &Device, ctx: &StepContext) -> Result<StepGrads> {
    let (images, targets) = data::batch(items, &ctx.norm, device);
    crate::model::swin_v2::seed_drop_path(ctx.drop_seed);
    let pred = state.net.forward(images, ctx.lambda);
    let (total, logged) = step_loss(&mut state.meta.weights, &pred, &targets, items, ctx)?;
    let value = check_finite(loss::scalar(&total), &logged)?;
    Ok(StepGrads { grads: GradientsParams::from_grads(total.backward(), &state.net), value, logged })
}

/// Forward and backward of one shard per device, each on its own thread and model fork; the
/// gradients summed on `devices[0]`.
fn data_parallel_step(state: &mut State, items: &[&Item], n_main: usize, devices: &[Device], ctx: &StepContext) -> Result<StepGrads> {
    let shards = shard_items(items, n_main, devices.len());
    let results: Vec<Result<ShardOutput>> = std::thread::scope(|scope| {
        let handles: Vec<_> = shards
            .iter()
            .zip(devices)
            .enumerate()
            .map(|(worker, (shard, device))| {
                let (net, mut weights) = (state.net.clone(), state.meta.weights.clone());
                // The shard's loss weighted by its share of the batch: the summed gradient is the batch's.
                let share = shard.main as f32 / n_main as f32;
                scope.spawn(move || -> Result<ShardOutput> {
                    let net = net.fork(device);
                    let (images, targets) = data::batch(&shard.items, &ctx.norm, device);
                    crate::model::swin_v2::seed_drop_path(ctx.drop_seed ^ worker as u64);
                    let pred = net.forward(images, ctx.lambda);
                    let (total, logged) = step_loss(&mut weights, &pred, &targets, &shard.items, ctx)?;
                    let value = check_finite(loss::scalar(&total), &logged)?;
                    let grads = GradientsParams::from_grads(total.mul_scalar(share).backward(), &net);
                    Ok(ShardOutput { grads: grads.to_device(&devices[0], &net), value: value * share, logged, weights })
                })
            })
            .collect();
        handles.into_iter().map(|h| h.join().unwrap_or_else(|_| Err(anyhow::anyhow!("a training worker panicked")))).collect()
    });
    let outputs = results.into_iter().collect::<Result<Vec<ShardOutput>>>()?;
    let mut accumulator = GradientsAccumulator::<GrlocNet>::new();
    let mut value = 0.0f32;
    let mut weights = Vec::with_capacity(outputs.len());
    let mut logged = None;
    for out in outputs {
        value += out.value;
        accumulator.accumulate(&state.net, out.grads);
        weights.push(out.weights);
        logged.get_or_insert(out.logged);
    }
    state.meta.weights = merged_weights(weights);
    Ok(StepGrads { grads: accumulator.grads(), value, logged: logged.expect("k >= 2 shards") })
}

/// The adaptive loss weights after a data-parallel step: shard 0's, and for a term shard 0
/// did not see (a domain absent from it), the first other shard's that did.
fn merged_weights(shards: Vec<AdaptiveWeights>) -> AdaptiveWeights {
    let mut shards = shards.into_iter();
    let mut merged = shards.next().expect("k >= 2 shards");
    for w in shards {
        for (slot, other) in merged.weights.iter_mut().zip(w.weights) {
            if slot.is_none() {
                *slot = other;
            }
        }
    }
    merged
}

struct Shard<'a> {
    items: Vec<&'a Item>,
    /// How many of `items` belong to the main (synthetic) part.
    main: usize,
}

struct ShardOutput {
    grads: GradientsParams,
    value: f32,
    logged: Vec<(String, f32)>,
    weights: AdaptiveWeights,
}

/// `k` shards of `[main.., real..]`, each a contiguous share of both parts, domains in order.
fn shard_items<'a>(items: &[&'a Item], n_main: usize, k: usize) -> Vec<Shard<'a>> {
    let (main, real) = items.split_at(n_main);
    (0..k)
        .map(|s| {
            let (a, b) = (s * n_main / k, (s + 1) * n_main / k);
            let mut shard: Vec<&Item> = main[a..b].to_vec();
            if !real.is_empty() {
                shard.extend_from_slice(&real[a * real.len() / n_main..b * real.len() / n_main]);
            }
            Shard { items: shard, main: b - a }
        })
        .collect()
}

fn check_finite(value: f32, logged: &[(String, f32)]) -> Result<f32> {
    if !value.is_finite() {
        bail!("the loss became {value} (weighted terms {logged:?})");
    }
    Ok(value)
}

/// Total loss of a mixed batch: per-domain terms (adaptive weights), then the domain BCE.
fn step_loss(weights: &mut AdaptiveWeights, pred: &Prediction, tg: &Targets, items: &[&Item], ctx: &StepContext) -> Result<(Tensor<1>, Vec<(String, f32)>)> {
    let mut terms = Vec::new();
    let mut domain_terms = Vec::new();
    for domain in [Domain::Synthetic, Domain::Real] {
        let idx: Vec<usize> = items.iter().enumerate().filter(|(_, it)| it.domain == domain).map(|(i, _)| i).collect();
        let Some(&start) = idx.first() else { continue };
        let len = idx.len();
        debug_assert!(idx.iter().enumerate().all(|(k, &i)| i == start + k), "domains are contiguous in a batch");
        let sub_pred = slice_prediction(pred, start, len);
        let sub_tg = slice_targets(tg, start, len);
        terms.extend(batch_terms(&sub_pred, &sub_tg, ctx.grid, ctx.p, ctx.sw, ctx.norm.scale));
        if ctx.domain_weight.is_some() {
            let label = if domain == Domain::Real { 1.0 } else { 0.0 };
            domain_terms.push(loss::domain_bce(&sub_pred.domain_logits, label));
        }
    }
    if !domain_terms.is_empty() && items.iter().any(|i| i.domain == Domain::Synthetic) {
        let d = domain_terms.into_iter().reduce(|a, b| a + b).expect("non-empty");
        terms.push((Term::Domain, d));
    }
    let domain_weight = ctx.domain_weight.unwrap_or(0.0);
    let (total, logged) = weights.combine_scaled(terms, |t| if t == Term::Domain { domain_weight } else { 1.0 });
    Ok((total, logged.into_iter().map(|(t, v)| (t.name().to_string(), v)).collect()))
}

fn slice_prediction(pred: &Prediction, start: usize, len: usize) -> Prediction {
    Prediction {
        rays: pred.rays.as_ref().map(|t| t.clone().narrow(0, start, len)),
        points: pred.points.as_ref().map(|t| t.clone().narrow(0, start, len)),
        t_direct: pred.t_direct.as_ref().map(|t| t.clone().narrow(0, start, len)),
        r_direct: pred.r_direct.as_ref().map(|t| t.clone().narrow(0, start, len)),
        domain_logits: pred.domain_logits.iter().map(|t| t.clone().narrow(0, start, len)).collect(),
    }
}

fn slice_targets(tg: &Targets, start: usize, len: usize) -> Targets {
    Targets {
        rays_bn3: tg.rays_bn3.clone().narrow(0, start, len),
        points_bn3: tg.points_bn3.clone().narrow(0, start, len),
        d_cam_bn3: tg.d_cam_bn3.clone().narrow(0, start, len),
        r_b33: tg.r_b33.clone().narrow(0, start, len),
        t_b3: tg.t_b3.clone().narrow(0, start, len),
    }
}
