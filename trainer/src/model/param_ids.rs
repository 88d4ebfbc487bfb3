//! Parameter ids numbered by position. burn draws each `ParamId` at random, and a record
//! stores the ids beside the values, so two networks trained to the same bits were saved as
//! different `model.bpk` files (about 1,900 bytes apart for `nano`; BENCHMARKS.md, trainer,
//! "Session 39"). Numbered in visiting order, the same network gives the same file: a
//! checkpoint's sha256 then shows whether a training was remade, as `poses.json`'s does.

use burn::module::{Flag, Module, ModuleMapper, Param, ParamId};
use burn::tensor::{Bool, Int, Tensor};

/// Id of the first parameter in visiting order (then one more per parameter).
const FIRST_ID: u64 = 1;

/// `module` with its parameters' ids set to their positions in visiting order. Values,
/// gradient requirements and structure are unchanged; ids stay unique within the module
/// (what optimizers key their state on).
pub fn number_params<M: Module>(module: M) -> M {
    module.map(&mut Numbering { next: FIRST_ID })
}

struct Numbering {
    next: u64,
}

impl Numbering {
    fn take(&mut self) -> ParamId {
        let id = ParamId::from(self.next);
        self.next += 1;
        id
    }
}

impl ModuleMapper for Numbering {
    fn map_float<const D: usize>(&mut self, mut param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        param.id = self.take();
        param
    }

    fn map_int<const D: usize>(&mut self, mut param: Param<Tensor<D, Int>>) -> Param<Tensor<D, Int>> {
        param.id = self.take();
        param
    }

    fn map_bool<const D: usize>(&mut self, mut param: Param<Tensor<D, Bool>>) -> Param<Tensor<D, Bool>> {
        param.id = self.take();
        param
    }

    fn map_flag(&mut self, mut flag: Param<Flag>) -> Param<Flag> {
        flag.id = self.take();
        flag
    }
}
