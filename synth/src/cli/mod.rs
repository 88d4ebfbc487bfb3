//! The `synth` subcommands, one module each: its clap arguments (`Args`) and its `run`.
//! `src/bin/synth.rs` only dispatches; a new subcommand (`fit`, `render`) is a new module here
//! and one enum variant there.

pub mod bench_render;
pub mod cameras;
pub mod compare;
pub mod coverage;
pub mod fit;
pub mod info;
pub mod init;
pub mod make_scene;
pub mod manifest;
pub mod render;
pub mod retrieve;
pub mod score;
