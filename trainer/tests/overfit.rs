//! The whole training path (network, solvers, losses, adaptive weights, AdamW, inference)
//! overfits a handful of samples to near-zero pose error.
use burn::optim::{AdamWConfig, GradientsParams};
use synth::shard::Domain;
use trainer::data::{self, Item};
use trainer::loss::AdaptiveWeights;
use trainer::model::{NetConfig, Variant};
use trainer::train;

mod common;
use common::{random_items, GRID, SIZE};

#[test]
fn a_tiny_model_overfits_a_handful_of_samples() {
    let (items, norm) = random_items(3, &[Domain::Real; 4]);
    let device = burn::tensor::Device::flex().autodiff();
    device.seed(0);
    let config = NetConfig::new(Variant::Grloc, "nano", GRID, SIZE, SIZE).unwrap();
    let mut net = config.init(&device);
    let mut optim = AdamWConfig::new().init();
    let mut weights = AdaptiveWeights::default();
    let refs: Vec<&Item> = items.iter().collect();
    let sw = train::switches(Variant::Grloc);
    let errors = |net: &trainer::model::GrlocNet| -> Vec<(f64, f64)> {
        use burn::module::Module;
        let poses = trainer::eval::predict(&net.valid(), &items, &norm, 4, &burn::tensor::Device::flex());
        items.iter().zip(&poses).map(|(it, p)| synth::poses::pose_error(p, &it.c2w)).collect()
    };
    let before = synth::poses::summarize(&errors(&net));
    let steps = 300;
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
    eprintln!("before: {:.2} cm / {:.2} deg, after: {:.3} cm / {:.3} deg", before.median_t_cm, before.median_r_deg, after.median_t_cm, after.median_r_deg);
    assert!(before.median_t_cm > 10.0 && before.median_r_deg > 5.0, "the untrained network must be far off");
    assert!(after.median_t_cm < 1.0 && after.median_r_deg < 0.5, "after {steps} steps: {:.3} cm / {:.3} deg", after.median_t_cm, after.median_r_deg);
}
