//! The optimisation step. Data-parallel training (`trainer fit --devices`): a batch split over
//! two model forks gives the same gradient as the whole batch on one (the oracle: the
//! single-device step). `--domain-lr-mult` scales the domain classifiers' step and no other. Runs on
//! the flex CPU device twice, which exercises the sharding, loss weighting, fork, device move
//! and accumulation of the multi-GPU path; only the GPUs themselves are left out.
use burn::optim::SgdConfig;
use synth::shard::Domain;
use trainer::data::{Item, SceneNorm};
use trainer::loss::AdaptiveWeights;
use trainer::model::{GrlocNet, NetConfig, Variant};
use trainer::train::{self, State, StepContext};

mod common;
use common::{flatten, flatten_module, random_items, GRID, SIZE};

/// The backend's seed is global: two tests initialising in parallel threads would draw from
/// one generator in a racing order, so their weights (and the steps' sizes) would change from
/// run to run (overfit.rs does the same).
static ONE_TEST_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn serial() -> std::sync::MutexGuard<'static, ()> {
    ONE_TEST_AT_A_TIME.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
}

fn state(net: GrlocNet, config: &NetConfig, norm: SceneNorm, weights: AdaptiveWeights) -> State {
    // Plain SGD (no momentum): the parameter change is exactly -lr * gradient.
    let mut s = State::new(net, SgdConfig::new().init(), config, norm, String::new());
    s.meta.weights = weights;
    s
}

#[test]
fn two_shards_give_the_whole_batch_gradient() {
    let _serial = serial();
    // [synthetic x4, real x4], the layout of a training batch.
    let domains = [[Domain::Synthetic; 4], [Domain::Real; 4]].concat();
    let (items, norm) = random_items(11, &domains);
    let refs: Vec<&Item> = items.iter().collect();
    let device = burn::tensor::Device::flex().autodiff();
    device.seed(1);
    let config = NetConfig::new(Variant::Grloc, "nano", GRID, SIZE, SIZE).unwrap();
    let ctx = StepContext { lambda: 0.5, grid: GRID, p: 2, sw: train::switches(Variant::Grloc), norm, domain_weight: Some(train::DEFAULT_DOMAIN_WEIGHT), domain_lr_mult: train::DEFAULT_DOMAIN_LR_MULT, drop_seed: 0 };

    // A first step sets the adaptive loss weights (from its whole batch), so both runs below
    // weigh the terms the same way.
    let mut s0 = state(config.init(&device), &config, norm, AdaptiveWeights::default());
    train::optimisation_step(&mut s0, &refs, 4, std::slice::from_ref(&device), 1e-3, &ctx).unwrap();
    let before = flatten(&s0.net);

    let lr = 1.0;
    let mut one = state(s0.net.clone(), &config, norm, s0.meta.weights.clone());
    let (loss_one, _) = train::optimisation_step(&mut one, &refs, 4, std::slice::from_ref(&device), lr, &ctx).unwrap();
    let mut two = state(s0.net.clone(), &config, norm, s0.meta.weights.clone());
    let (loss_two, _) = train::optimisation_step(&mut two, &refs, 4, &[device.clone(), device.clone()], lr, &ctx).unwrap();

    assert!((loss_one - loss_two).abs() <= 1e-4 * loss_one.abs(), "loss {loss_one} vs {loss_two}");
    let (a, b) = (flatten(&one.net), flatten(&two.net));
    assert_eq!(a.len(), before.len());
    let grad_a: Vec<f32> = a.iter().zip(&before).map(|(x, y)| y - x).collect();
    let grad_b: Vec<f32> = b.iter().zip(&before).map(|(x, y)| y - x).collect();
    let scale = grad_a.iter().fold(0.0f32, |m, g| m.max(g.abs()));
    assert!(scale > 0.0, "no gradient at all");
    let worst = grad_a.iter().zip(&grad_b).fold(0.0f32, |m, (x, y)| m.max((x - y).abs()));
    assert!(worst <= 1e-3 * scale, "largest gradient difference {worst:e} (largest gradient {scale:e})");
    // And the shards did split the batch: one shard alone gives a different gradient.
    let mut half = state(s0.net.clone(), &config, norm, s0.meta.weights.clone());
    let half_refs = [refs[0], refs[1], refs[4], refs[5]];
    train::optimisation_step(&mut half, &half_refs, 2, std::slice::from_ref(&device), lr, &ctx).unwrap();
    let grad_h: Vec<f32> = flatten(&half.net).iter().zip(&before).map(|(x, y)| y - x).collect();
    let differs = grad_a.iter().zip(&grad_h).fold(0.0f32, |m, (x, y)| m.max((x - y).abs()));
    eprintln!("gradient: largest {scale:e}, two shards vs one differ by {worst:e}, half the batch by {differs:e}");
    assert!(differs > 100.0 * worst.max(1e-9), "half the batch gives the same gradient ({differs:e})");
}

/// Rounding of a step `10 * (w1 - w0)` against `w10 - w0` read off f32 weights, in ulps of the
/// weight: half an ulp in each stored weight, ten times over in the scaled step, and a margin.
const F32_STEP_ULPS: f64 = 8.0;

/// With plain SGD a parameter moves by `-lr * gradient`, so `--domain-lr-mult k` must move
/// every domain-classifier weight exactly `k` times as far as `k = 1` does, and every other
/// weight exactly as far.
#[test]
fn the_domain_lr_multiplier_scales_the_classifiers_step_and_nothing_else() {
    let _serial = serial();
    let domains = [[Domain::Synthetic; 2], [Domain::Real; 2]].concat();
    let (items, norm) = random_items(12, &domains);
    let refs: Vec<&Item> = items.iter().collect();
    let device = burn::tensor::Device::flex().autodiff();
    device.seed(2);
    let config = NetConfig::new(Variant::Grloc, "nano", GRID, SIZE, SIZE).unwrap();
    let ctx = StepContext { lambda: 0.5, grid: GRID, p: 2, sw: train::switches(Variant::Grloc), norm, domain_weight: Some(train::DEFAULT_DOMAIN_WEIGHT), domain_lr_mult: 1.0, drop_seed: 0 };
    let mut s0 = state(config.init(&device), &config, norm, AdaptiveWeights::default());
    train::optimisation_step(&mut s0, &refs, 2, std::slice::from_ref(&device), 1e-3, &ctx).unwrap();
    let step = |mult: f64| {
        let mut s = state(s0.net.clone(), &config, norm, s0.meta.weights.clone());
        train::optimisation_step(&mut s, &refs, 2, std::slice::from_ref(&device), 1e-2, &StepContext { domain_lr_mult: mult, ..ctx }).unwrap();
        s.net
    };
    let (one, ten) = (step(1.0), step(10.0));
    let delta = |after: Vec<f32>, before: Vec<f32>| -> Vec<f64> { after.iter().zip(&before).map(|(a, b)| (a - b) as f64).collect() };
    let mut domain_moved = 0.0;
    for b in 0..s0.net.branches.len() {
        let before = flatten_module(&s0.net.branches[b].domain);
        let (d1, d10) = (delta(flatten_module(&one.branches[b].domain), before.clone()), delta(flatten_module(&ten.branches[b].domain), before.clone()));
        let scale = d1.iter().fold(0.0f64, |m, x| m.max(x.abs()));
        assert!(scale > 0.0, "branch {b}: the classifier got no gradient");
        // A step is read off f32 weights, so each carries up to half an ulp of its weight, and
        // ten times that in `10 * d1`: the bound allows for it (an ulp is at most EPSILON * |w|).
        // Without it, session 44's CI rehearsal (this test racing the other for the seed, so
        // other weights) had a step of 3.7e-5 come out 3.73e-8 off against a bound of
        // 1e-3 * scale = 3.72e-8.
        let (mut worst, mut raw) = (0.0f64, 0.0f64);
        for ((x, y), w) in d1.iter().zip(&d10).zip(&before) {
            let rounding = F32_STEP_ULPS * f64::from(f32::EPSILON) * f64::from(w.abs());
            raw = raw.max((10.0 * x - y).abs());
            worst = worst.max((10.0 * x - y).abs() - rounding);
        }
        eprintln!("branch {b}: classifier step {scale:e}, x10 off by {raw:e} ({worst:e} beyond f32 rounding)");
        assert!(worst <= 1e-3 * scale, "branch {b}: classifier step x10 off by {worst:e} beyond f32 rounding (step {scale:e})");
        domain_moved += d1.iter().map(|x| x.abs()).sum::<f64>();
    }
    // The whole network: the steps differ by 9x the classifiers' step, so nothing else moved more.
    let before = flatten(&s0.net);
    let (d1, d10) = (delta(flatten(&one), before.clone()), delta(flatten(&ten), before));
    let differ: f64 = d1.iter().zip(&d10).map(|(x, y)| (y - x).abs()).sum();
    assert!((differ - 9.0 * domain_moved).abs() <= 1e-3 * differ, "steps differ by {differ:e}; 9x the classifiers' step is {:e}", 9.0 * domain_moved);
}
