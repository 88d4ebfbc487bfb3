//! End-to-end tests of the whole pipeline (`scripts/pipeline.sh`, the README's main command)
//! live in `tests/pipeline.rs`; this crate has no library code.
