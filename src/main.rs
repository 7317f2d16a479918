//! The `bridgeseg` binary: the command-line front end and the HTTP service (`serve`).

use std::process::ExitCode;

use bridgeseg::cli;

fn main() -> ExitCode {
    // `bridgeseg info scan.ply | head` closes stdout early; println! then panics with
    // "failed printing to stdout: Broken pipe". That is the reader's choice, not an error.
    let default_hook = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| {
        let msg = info.payload().downcast_ref::<String>().map(String::as_str).or_else(|| info.payload().downcast_ref::<&str>().copied()).unwrap_or("");
        if msg.contains("Broken pipe") {
            std::process::exit(0);
        }
        default_hook(info);
    }));
    match cli::run() {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
