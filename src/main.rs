//! `gfems`: energy management for islanded, battery-formed microgrids.
//!
//! Exit codes: 0 success; 1 an input, model or solution error (the cause chain is
//! printed); 2 a command-line or scenario error found before any work; 3 a plan that
//! could only be made with slack on some limit (written, with the binding constraints
//! named).

mod cli;
mod commands;
mod output;
mod replay;
mod run;
mod serve;
mod simulate;

use std::process::ExitCode;

fn main() -> ExitCode {
    let raw = cli::parse();
    let config = match cli::Config::from_raw(raw) {
        Ok(c) => c,
        Err(e) => {
            eprintln!("gfems: {}", output::printable(&format!("{e:#}")));
            return ExitCode::from(2);
        }
    };
    match commands::run(config) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("gfems: error: {}", output::printable(&e.to_string()));
            for cause in e.chain().skip(1) {
                eprintln!("  caused by: {}", output::printable(&cause.to_string()));
            }
            if e.downcast_ref::<commands::PlanWithSlack>().is_some()
                || e.downcast_ref::<commands::PlanUnconfirmed>().is_some()
            {
                ExitCode::from(3)
            } else {
                ExitCode::from(1)
            }
        }
    }
}
