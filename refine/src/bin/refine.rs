//! `refine`: GRLoc_ref pose refinement (see `refine::cli`).

use std::process::ExitCode;

use clap::Parser;

fn main() -> ExitCode {
    let args = refine::cli::Args::parse();
    match refine::cli::run(&args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {}", splat::errors::one_line(&e));
            ExitCode::FAILURE
        }
    }
}
