//! GRLoc in burn: the dual-branch network ([`model`]), the differentiable Kabsch solvers
//! ([`solver`]), the paper's losses ([`loss`]), shards to batches ([`data`]) and their colour jitter
//! ([`augment`]), the weight average ([`ema`]), training
//! ([`train`]), evaluation ([`eval`]) and the domain probe ([`probe`]). The `trainer` binary
//! wraps `fit`, `eval`, `eval-shards`, `ablate`, `bench` and `probe-domain`.
pub mod ablate;
pub mod augment;
pub mod backend;
pub mod bench;
pub mod data;
pub mod ema;
pub mod eval;
pub mod localize;
pub mod loss;
pub mod model;
pub mod probe;
pub mod solver;
pub mod train;

/// Writes `bytes` to `path` atomically (temporary file, fsync, rename).
pub(crate) fn write_file(path: &std::path::Path, bytes: &[u8]) -> anyhow::Result<()> {
    splat::output::write_atomic(path, |tmp| Ok(std::fs::write(tmp, bytes)?))
}
