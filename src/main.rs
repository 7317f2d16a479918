//! The `bridgeseg` binary: command-line front end (and, later, the HTTP service).

use std::process::ExitCode;

mod cli;
mod files;
mod imageio;
mod segment;
mod views;

fn main() -> ExitCode {
    match cli::run() {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
