//! The whole training path (network, solvers, losses, adaptive weights, AdamW, inference)
//! overfits a handful of samples to near-zero pose error: GRLoc, and the APR baseline (so
//! that APR's larger errors in BENCHMARKS.md are the method's, not a broken head).
use burn::optim::{AdamWConfig, GradientsParams};
use synth::shard::Domain;
use trainer::data::{self, Item};
use trainer::loss::AdaptiveWeights;
use trainer::model::{NetConfig, Variant};
use trainer::train;

mod common;
use common::{random_items, GRID, SIZE};

/// Full-batch steps of an overfitting run.
const STEPS: usize = 300;

/// The backend's seed is global: two runs initialising in parallel test threads would draw
/// from one generator in a racing order, so each run's initial weights (and how close it gets
/// in [`STEPS`]) would change from run to run. One run at a time keeps every run the same.
static ONE_RUN_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// Median (cm, deg) on 4 samples before and after [`STEPS`] full-batch steps of `variant`.
fn overfit(variant: Variant) -> (synth::poses::ErrorSummary, synth::poses::ErrorSummary) {
    let _serial = ONE_RUN_AT_A_TIME.lock().unwrap_or_else(|poisoned| poisoned.into_inner());
    let (items, norm) = random_items(3, &[Domain::Real; 4]);
    let device = burn::tensor::Device::flex().autodiff();
    device.seed(0);
    let config = NetConfig::new(variant, "nano", GRID, SIZE, SIZE).unwrap();
    let mut net = config.init(&device);
    let mut optim = AdamWConfig::new().init();
    let mut weights = AdaptiveWeights::default();
    let refs: Vec<&Item> = items.iter().collect();
    let sw = train::switches(variant);
    let errors = |net: &trainer::model::GrlocNet| -> Vec<(f64, f64)> {
        use burn::module::Module;
        let poses = trainer::eval::predict(&net.valid(), &items, &norm, 4, &burn::tensor::Device::flex());
        items.iter().zip(&poses).map(|(it, p)| synth::poses::pose_error(p, &it.camera.c2w)).collect()
    };
    let before = synth::poses::summarize(&errors(&net));
    let steps = STEPS;
    for step in 0..steps {
        let (images, targets) = data::batch(&refs, &norm, &device);
        let pred = net.forward(images, 0.0);
        let p = if step < steps / 3 { 1 } else { 2 };
        let (total, _) = weights.combine(train::batch_terms(&pred, &targets, GRID, p, sw, norm.scale));
        let lr = if step < 2 * steps / 3 { 1e-3 } else { 2e-4 };
        let grads = GradientsParams::from_grads(total.backward(), &net);
        net = optim.step(lr, net, grads);
    }
    let after = synth::poses::summarize(&errors(&net));
    (before, after)
}

fn assert_overfits(variant: Variant) {
    let (before, after) = overfit(variant);
    let steps = STEPS;
    eprintln!("{variant:?} before: {:.2} cm / {:.2} deg, after: {:.3} cm / {:.3} deg", before.median_t_cm, before.median_r_deg, after.median_t_cm, after.median_r_deg);
    assert!(before.median_t_cm > 10.0 && before.median_r_deg > 5.0, "the untrained network must be far off");
    assert!(after.median_t_cm < 1.0 && after.median_r_deg < 0.5, "{variant:?} after {steps} steps: {:.3} cm / {:.3} deg", after.median_t_cm, after.median_r_deg);
}

#[test]
fn a_tiny_model_overfits_a_handful_of_samples() {
    assert_overfits(Variant::Grloc);
}

#[test]
fn the_apr_baseline_overfits_a_handful_of_samples_too() {
    assert_overfits(Variant::Apr);
}
