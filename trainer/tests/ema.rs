//! The weight average (`trainer::ema`) against its closed form: networks that differ from one
//! another by known constants added to every weight, averaged update by update.
use burn::module::{Module, ModuleMapper, ModuleVisitor, Param};
use burn::tensor::Tensor;
use trainer::ema::WeightEma;
use trainer::model::{GrlocNet, NetConfig, Variant};

#[allow(dead_code)] // the shared training items are not used here
mod common;
use common::flatten;


/// Adds a constant to every float parameter.
struct Shift(f32);
impl ModuleMapper for Shift {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let c = self.0;
        param.map(|t| t.add_scalar(c))
    }
}

/// `ema` equals `base + offset` in every weight (to f32 rounding of weights of order 1).
fn assert_offset(ema: &WeightEma, base: &[f32], offset: f32) {
    let got = flatten(&ema.net);
    assert_eq!(got.len(), base.len());
    let worst = got.iter().zip(base).map(|(g, b)| (g - (b + offset)).abs()).fold(0.0f32, f32::max);
    assert!(worst < 1e-5, "worst weight {worst} off the closed form (offset {offset})");
}

/// The nano network on the autodiff CPU device, as training holds it.
fn base_net() -> GrlocNet {
    let device = burn::tensor::Device::flex().autodiff();
    device.seed(3);
    NetConfig::new(Variant::Grloc, "nano", 4, 32, 32).unwrap().init(&device)
}

#[test]
fn first_updates_are_a_running_mean_then_the_decay_holds() {
    let net = base_net();
    let base = flatten(&net);
    // Decay 0.5: keep 0 (copy), then min(0.5, 1/2), then min(0.5, 2/3) = 0.5.
    let mut ema = WeightEma::new(&net, 0.5);
    for c in [1.0f32, 2.0, 4.0] {
        ema.update(&net.clone().map(&mut Shift(c)));
    }
    assert_eq!(ema.updates, 3);
    // 1 -> (1 + 2) / 2 = 1.5 -> 0.5 * 1.5 + 0.5 * 4 = 2.75.
    assert_offset(&ema, &base, 2.75);

    // A decay whose window is longer than the run: the plain mean of the weights seen.
    let mut ema = WeightEma::new(&net, 0.999);
    for c in [1.0f32, 2.0, 4.0] {
        ema.update(&net.clone().map(&mut Shift(c)));
    }
    assert_offset(&ema, &base, 7.0 / 3.0);
}

#[test]
fn decay_schedule_is_capped_by_the_running_mean() {
    assert_eq!(WeightEma::decay_at(0.995, 0), 0.0);
    assert_eq!(WeightEma::decay_at(0.995, 1), 0.5);
    assert!((WeightEma::decay_at(0.995, 99) - 0.99).abs() < 1e-12);
    assert_eq!(WeightEma::decay_at(0.995, 10_000), 0.995);
}

#[test]
fn the_average_holds_no_autodiff_graph_and_leaves_the_trained_network_alone() {
    let net = base_net();
    let before = flatten(&net);
    let mut ema = WeightEma::new(&net, 0.9);
    ema.update(&net.clone().map(&mut Shift(1.0)));
    assert_eq!(flatten(&net), before, "the trained network was changed by the update");
    let mut autodiff = 0;
    struct CountAutodiff<'a>(&'a mut usize);
    impl ModuleVisitor for CountAutodiff<'_> {
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            if param.val().is_autodiff() {
                *self.0 += 1;
            }
        }
    }
    ema.net.visit(&mut CountAutodiff(&mut autodiff));
    assert_eq!(autodiff, 0, "the average's weights are on an autodiff device");
}
