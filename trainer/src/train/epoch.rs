//! One training epoch, stage by stage: the paper's batch schedule (the synthetic set once in
//! shuffled batches, the real set cycled beside it), the learning-rate and gradient-reversal
//! schedules over the run, each batch's augmentation, then the optimisation step.
use anyhow::{Context, Result};
use burn::tensor::Device;
use indicatif::ProgressBar;
use rand::seq::SliceRandom;
use rand::SeedableRng;

use super::step::{optimisation_step, switches, StepContext};
use super::{drop_path_seed, FitArgs, State};
use crate::augment::{self, ColourJitter, RotationJitter};
use crate::data::{Item, SceneNorm, Set};

/// The cosine schedule ends at this fraction of the initial learning rate.
const LR_FINAL_FRACTION: f64 = 0.01;
/// Ganin & Lempitsky's GRL ramp steepness.
const GRL_RAMP: f64 = 10.0;
/// Log-line interval when stderr is not a terminal (no progress bar).
const LOG_EVERY_STEPS: usize = 10;

/// The training sets: the real photos and, where the shards hold them, the renders.
pub(super) struct TrainingSets {
    pub real: Set,
    pub synthetic: Option<Set>,
}

impl TrainingSets {
    /// One step per batch of the main set: the synthetic one, or the real one without it.
    pub fn steps_per_epoch(&self, batch: usize) -> usize {
        self.synthetic.as_ref().map_or(self.real.items.len(), |s| s.items.len()).div_ceil(batch)
    }
}

/// Gradient reversal strength at `progress` (0 to 1 over the run): Ganin & Lempitsky's ramp
/// `2 / (1 + exp(-10 progress)) - 1`.
fn grl_lambda(progress: f64) -> f32 {
    (2.0 / (1.0 + (-GRL_RAMP * progress).exp()) - 1.0) as f32
}

/// The learning rate at `progress`: a cosine decay from `peak` to `LR_FINAL_FRACTION` of it.
fn cosine_lr(peak: f64, progress: f64) -> f64 {
    peak * (LR_FINAL_FRACTION + (1.0 - LR_FINAL_FRACTION) * 0.5 * (1.0 + (std::f64::consts::PI * progress).cos()))
}

/// Exponent of the Lp terms in `epoch`: 1 during the warm-up, 2 after (the paper's schedule).
fn lp_exponent(args: &FitArgs, epoch: usize) -> u32 {
    if (epoch as f64) < args.warmup_fraction * args.epochs as f64 { 1 } else { 2 }
}

fn shuffled(n: usize, rng: &mut impl rand::Rng) -> Vec<usize> {
    let mut order: Vec<usize> = (0..n).collect();
    order.shuffle(rng);
    order
}

/// One epoch's batches: main batches (the synthetic set, or the real set without one) in a
/// shuffled order, and beside each synthetic batch real items taken in turn from a shuffled
/// pass over the real set, which is reshuffled when it runs out.
struct EpochBatches<'a> {
    sets: &'a TrainingSets,
    /// Real items beside each synthetic batch (`--real-per-step`; `None`: as many as it has).
    real_per_step: Option<usize>,
    real_order: Vec<usize>,
    real_cursor: usize,
}

impl<'a> EpochBatches<'a> {
    /// The schedule and the epoch's main order. `rng` draws the real pass first, then the
    /// synthetic order; without renders the main order is the real pass.
    fn new(sets: &'a TrainingSets, real_per_step: Option<usize>, rng: &mut impl rand::Rng) -> (Self, Vec<usize>) {
        let real_order = shuffled(sets.real.items.len(), rng);
        let main = match &sets.synthetic {
            Some(s) => shuffled(s.items.len(), rng),
            None => real_order.clone(),
        };
        (EpochBatches { sets, real_per_step, real_order, real_cursor: 0 }, main)
    }

    /// The batch of the main indices `chunk`: `[main.., real..]`.
    fn items(&mut self, chunk: &[usize], rng: &mut impl rand::Rng) -> Vec<&'a Item> {
        let sets = self.sets;
        let Some(synthetic) = &sets.synthetic else { return chunk.iter().map(|&i| &sets.real.items[i]).collect() };
        let mut items: Vec<&Item> = chunk.iter().map(|&i| &synthetic.items[i]).collect();
        for _ in 0..self.real_per_step.unwrap_or(chunk.len()) {
            items.push(self.next_real(rng));
        }
        items
    }

    fn next_real(&mut self, rng: &mut impl rand::Rng) -> &'a Item {
        if self.real_cursor == self.real_order.len() {
            self.real_order.shuffle(rng);
            self.real_cursor = 0;
        }
        self.real_cursor += 1;
        &self.sets.real.items[self.real_order[self.real_cursor - 1]]
    }
}

/// The colour jitter of each training item: the renders' differs from the photos' under
/// `--wb-jitter-real-only`.
#[derive(Clone, Copy, Debug, PartialEq)]
struct ItemJitters {
    synthetic: ColourJitter,
    real: ColourJitter,
}

impl ItemJitters {
    fn new(args: &FitArgs) -> Self {
        let real = ColourJitter::uniform(args.jitter).with_white_balance(args.wb_jitter);
        let synthetic = if args.wb_jitter_real_only { real.with_white_balance(0.0) } else { real };
        ItemJitters { synthetic, real }
    }

    fn for_item(&self, is_synthetic: bool) -> &ColourJitter {
        if is_synthetic { &self.synthetic } else { &self.real }
    }

    fn is_identity(&self) -> bool {
        self.synthetic.is_identity() && self.real.is_identity()
    }
}

/// Each batch's augmentation: a turn in place (sometimes), then a colour jitter.
struct Augmentation {
    jitters: ItemJitters,
    turn: RotationJitter,
    norm: SceneNorm,
}

impl Augmentation {
    fn new(args: &FitArgs, norm: SceneNorm) -> Self {
        Augmentation { jitters: ItemJitters::new(args), turn: RotationJitter { max_deg: args.rot_aug, prob: args.rot_aug_prob }, norm }
    }

    /// Fresh augmented copies of `items`, whose first `n_synthetic` are renders; `None` when
    /// no augmentation is set (the batch is used as it is).
    fn batch(&self, items: &[&Item], n_synthetic: usize, rng: &mut impl rand::Rng) -> Option<Vec<Item>> {
        if self.jitters.is_identity() && self.turn.is_identity() {
            return None;
        }
        Some(items.iter().enumerate().map(|(i, it)| self.item(it, self.jitters.for_item(i < n_synthetic), rng)).collect())
    }

    fn item(&self, item: &Item, jitter: &ColourJitter, rng: &mut impl rand::Rng) -> Item {
        let mut out = match self.turn.sample(rng) {
            Some(delta_33) => augment::rotated(item, delta_33, &self.norm),
            None => item.clone(),
        };
        if !jitter.is_identity() {
            augment::jitter_normalised(&mut out.image_chw, &jitter.sample(rng));
        }
        out
    }
}

/// Trains `epoch` (0-based) of the run: its batches in the paper's schedule, one optimisation
/// step each. Returns the epoch's mean loss and the last step's logged weighted terms.
pub(super) fn train_epoch(args: &FitArgs, state: &mut State, sets: &TrainingSets, epoch: usize, devices: &[Device], bar: &ProgressBar) -> Result<(f32, Vec<(String, f32)>)> {
    let mut rng = rand_pcg::Pcg64::seed_from_u64(args.seed.wrapping_add(epoch as u64));
    let (mut batches, main) = EpochBatches::new(sets, args.real_per_step, &mut rng);
    let total_steps = (sets.steps_per_epoch(args.batch_size) * args.epochs).max(1);
    let p = lp_exponent(args, epoch);
    let augmentation = Augmentation::new(args, state.meta.norm);
    let (mut loss_sum, mut count, mut last_terms) = (0.0f32, 0usize, Vec::new());
    for chunk in main.chunks(args.batch_size) {
        let progress = state.meta.step as f64 / total_steps as f64;
        let (lambda, lr) = (grl_lambda(progress), cosine_lr(args.peak_lr(), progress));
        let n_main = chunk.len();
        let items = batches.items(chunk, &mut rng);
        let augmented = augmentation.batch(&items, if sets.synthetic.is_some() { n_main } else { 0 }, &mut rng);
        let items: Vec<&Item> = augmented.as_ref().map_or(items, |a| a.iter().collect());
        let ctx = step_context(args, state, sets.real.grid, p, lambda);
        let (value, logged) = optimisation_step(state, &items, n_main, devices, lr, &ctx).with_context(|| format!("epoch {}, step {}", epoch + 1, state.meta.step))?;
        state.stepped();
        (loss_sum, count, last_terms) = (loss_sum + value, count + 1, logged);
        bar.set_message(format!("epoch {} loss {value:.4} p={p}", epoch + 1));
        bar.inc(1);
        if bar.is_hidden() && state.meta.step.is_multiple_of(LOG_EVERY_STEPS) {
            let grl = if args.no_da { "no DA".to_string() } else { format!("grl {lambda:.2}") };
            eprintln!("step {}/{total_steps}: loss {value:.4} (p = {p}, lr {lr:.2e}, {grl})", state.meta.step);
        }
    }
    Ok((loss_sum / count.max(1) as f32, last_terms))
}

/// The step's settings besides the batch and the learning rate.
fn step_context(args: &FitArgs, state: &State, grid: usize, p: u32, lambda: f32) -> StepContext {
    StepContext {
        lambda,
        grid,
        p,
        sw: switches(args.variant),
        norm: state.meta.norm,
        domain_weight: (!args.no_da).then_some(args.domain_weight),
        domain_lr_mult: args.domain_lr_mult,
        drop_seed: drop_path_seed(args.seed, state.meta.step as u64),
    }
}

#[cfg(test)]
mod tests {
    use super::super::args::testing::{parse, Cli};
    use super::super::run_key::settings_key;
    use super::*;
    use clap::Parser;

    #[test]
    fn wb_jitter_real_only_spares_the_renders_and_keys_the_run() {
        let both = parse(&["--wb-jitter", "0.04"]);
        let real_only = parse(&["--wb-jitter", "0.04", "--wb-jitter-real-only"]);
        let j = ItemJitters::new(&both);
        assert_eq!(j.for_item(true).white_balance, 0.04);
        assert_eq!(j.for_item(false).white_balance, 0.04);
        let j = ItemJitters::new(&real_only);
        assert_eq!(j.for_item(true).white_balance, 0.0);
        assert_eq!(j.for_item(false).white_balance, 0.04);
        // The other jitters are the photos' on the renders too.
        assert_eq!(j.for_item(true).brightness, j.for_item(false).brightness);
        assert!(!j.is_identity());
        assert_ne!(settings_key(&both).unwrap(), settings_key(&real_only).unwrap());
        assert!(Cli::try_parse_from(["fit", "--shards", "s", "--out", "o", "--wb-jitter-real-only"]).is_err());
    }

    fn set(prefix: &str, domain: synth::shard::Domain, n: usize) -> Set {
        let camera = splat::camera::Camera { c2w: glam::DMat4::IDENTITY, fx: 1.0, fy: 1.0, cx: 0.5, cy: 0.5, width: 1, height: 1 };
        let item = |i: usize| Item { name: format!("{prefix}{i}"), domain, width: 1, height: 1, image_chw: vec![0.0; 3], d_cam: Vec::new(), rays: Vec::new(), points: Vec::new(), camera };
        Set { items: (0..n).map(item).collect(), width: 1, height: 1, grid: 1 }
    }

    /// The paper's schedule against a count: each render once per epoch, and beside them the
    /// photos in passes, each photo once per pass before any repeats.
    #[test]
    fn an_epoch_takes_each_render_once_and_cycles_the_photos_in_whole_passes() {
        let sets = TrainingSets { real: set("real", synth::shard::Domain::Real, 3), synthetic: Some(set("syn", synth::shard::Domain::Synthetic, 10)) };
        let mut rng = rand_pcg::Pcg64::seed_from_u64(7);
        let (mut batches, main) = EpochBatches::new(&sets, None, &mut rng);
        let (mut synthetic, mut real) = (Vec::new(), Vec::new());
        for chunk in main.chunks(4) {
            let items = batches.items(chunk, &mut rng);
            assert_eq!(items.len(), 2 * chunk.len(), "as many photos as renders by default");
            let (main_part, real_part) = items.split_at(chunk.len());
            synthetic.extend(main_part.iter().map(|it| it.name.clone()));
            real.extend(real_part.iter().map(|it| it.name.clone()));
        }
        let mut seen = synthetic.clone();
        seen.sort();
        seen.dedup();
        assert_eq!((synthetic.len(), seen.len()), (10, 10), "{synthetic:?}");
        assert!(synthetic.iter().all(|n| n.starts_with("syn")) && real.iter().all(|n| n.starts_with("real")));
        assert_eq!(real.len(), 10);
        for pass in real.chunks(3) {
            let mut names = pass.to_vec();
            names.sort();
            names.dedup();
            assert_eq!(names.len(), pass.len(), "a photo repeated within one pass: {real:?}");
        }
        // `--real-per-step` sets the photos per batch; without renders the photos are the batches.
        let (mut batches, main) = EpochBatches::new(&sets, Some(2), &mut rng);
        assert_eq!(batches.items(&main[..4], &mut rng).len(), 6);
        let photos_only = TrainingSets { real: set("real", synth::shard::Domain::Real, 3), synthetic: None };
        let (mut batches, main) = EpochBatches::new(&photos_only, None, &mut rng);
        assert_eq!(batches.items(&main, &mut rng).iter().map(|it| it.name.as_str()).collect::<std::collections::BTreeSet<_>>().len(), 3);
        assert_eq!(photos_only.steps_per_epoch(2), 2);
        assert_eq!(sets.steps_per_epoch(4), 3);
    }

    /// The schedules at their closed-form points.
    #[test]
    fn the_learning_rate_and_reversal_strength_follow_their_formulas() {
        assert_eq!(cosine_lr(2.0, 0.0), 2.0);
        assert!((cosine_lr(2.0, 1.0) - 2.0 * LR_FINAL_FRACTION).abs() < 1e-15);
        assert!((cosine_lr(2.0, 0.5) - (LR_FINAL_FRACTION + 1.0)).abs() < 1e-15);
        assert_eq!(grl_lambda(0.0), 0.0);
        let end = 2.0 / (1.0 + (-10.0f64).exp()) - 1.0;
        assert!((grl_lambda(1.0) as f64 - end).abs() < 1e-7 && end > 0.9999);
        let args = parse(&["--epochs", "10", "--warmup-fraction", "0.3"]);
        assert_eq!((0..10).map(|e| lp_exponent(&args, e)).collect::<Vec<_>>(), [1, 1, 1, 2, 2, 2, 2, 2, 2, 2]);
    }
}
