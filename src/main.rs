//! `gfems`: energy management for islanded, battery-formed microgrids.
//!
//! Exit codes: 0 success; 1 an input, model or solution error (the cause chain is
//! printed); 2 a command-line usage error.

mod cli;
mod commands;

use std::process::ExitCode;

fn main() -> ExitCode {
    let raw = cli::parse();
    let config = match cli::Config::from_raw(raw) {
        Ok(c) => c,
        Err(e) => {
            eprintln!("gfems: {e:#}");
            return ExitCode::from(2);
        }
    };
    match commands::run(config) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("gfems: error: {e}");
            for cause in e.chain().skip(1) {
                eprintln!("  caused by: {cause}");
            }
            ExitCode::from(1)
        }
    }
}
