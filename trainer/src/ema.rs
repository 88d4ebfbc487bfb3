//! An exponential moving average of the trained network's weights (Polyak averaging, as timm's
//! `ModelEmaV2`), kept beside the network during `trainer fit` and used by `trainer eval`.
//!
//! Why: a small backbone trained from scratch for a few hundred steps ends wherever the last
//! noisy AdamW steps left it, and runs that differ only in their seed spread widely on held-out
//! poses (BENCHMARKS.md, trainer: 79-154 cm over six seeds of one room). Averaging the weights
//! of the last few hundred steps is the usual cure for that variance; on the CPU pipeline it
//! measured no better (see [`DEFAULT_EMA_DECAY`]), so it is off unless `--ema-decay` is given.
//!
//! The average is updated after every optimizer step:
//! `ema = decay_n ema + (1 - decay_n) w`, with `decay_n = min(decay, n / (n + 1))` for the
//! `n`-th update (from 0). The cap makes the first `1 / (1 - decay)` updates a plain running mean
//! of the weights so far (the first update copies them), so the early random weights do not
//! linger as they would with a fixed decay from the initial network.
use burn::module::{Module, ModuleMapper, ModuleVisitor, Param};
use burn::tensor::Tensor;

use crate::model::GrlocNet;

/// Off (0) by default: measured on the procedural pipeline with three seeds (BENCHMARKS.md,
/// trainer, session 10), a decay of 0.995 (a 200-step window, a quarter of the pipeline's 800
/// steps) gave seed means of 94.0 cm / 17.8 deg against the trained weights' 94.8 / 17.1, and
/// no smaller spread between seeds (75-124 cm against 82-115). timm's default 0.9998 is sized
/// for ImageNet's ~10^5 steps; longer runs than the CPU pipeline's may gain from it.
pub const DEFAULT_EMA_DECAY: f64 = 0.0;

/// The averaged network (without autodiff) and how many updates it has seen.
#[derive(Clone, Debug)]
pub struct WeightEma {
    pub net: GrlocNet,
    pub decay: f64,
    pub updates: usize,
}

impl WeightEma {
    /// An average that has seen no update yet (its weights are `trained`'s until the first).
    pub fn new(trained: &GrlocNet, decay: f64) -> Self {
        WeightEma { net: trained.valid(), decay, updates: 0 }
    }

    /// The weight kept of the average at update `n` (from 0).
    pub fn decay_at(decay: f64, n: usize) -> f64 {
        decay.min(n as f64 / (n as f64 + 1.0))
    }

    /// Folds `trained`'s current weights into the average.
    pub fn update(&mut self, trained: &GrlocNet) {
        let keep = Self::decay_at(self.decay, self.updates);
        let mut current = Collect::default();
        trained.visit(&mut current);
        let mut mix = Mix { current: current.params.into_iter(), keep };
        self.net = self.net.clone().map(&mut mix);
        assert!(mix.current.next().is_none(), "the averaged network has fewer parameters than the trained one");
        self.updates += 1;
    }
}

/// The float parameters of a module in visiting order, flattened and detached from autodiff.
#[derive(Default)]
struct Collect {
    params: Vec<Tensor<1>>,
}

impl ModuleVisitor for Collect {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        let value = param.val().without_autodiff();
        let n = value.shape().num_elements();
        self.params.push(value.reshape([n]));
    }
}

/// `keep * average + (1 - keep) * current`, parameter by parameter in visiting order (the two
/// networks share one structure, so their visiting orders agree).
struct Mix {
    current: std::vec::IntoIter<Tensor<1>>,
    keep: f64,
}

impl ModuleMapper for Mix {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let current = self.current.next().expect("the averaged network has more parameters than the trained one");
        let keep = self.keep;
        param.map(|average| {
            let shape = average.shape();
            assert_eq!(shape.num_elements(), current.shape().num_elements(), "parameter shapes differ between the average and the trained network");
            average.mul_scalar(keep) + current.reshape(shape).mul_scalar(1.0 - keep)
        })
    }
}
