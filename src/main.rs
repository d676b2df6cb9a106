//! The `octo` binary: runs the command line of `host_sim::cli` and turns an error into a
//! one-line message (with its causes, never a backtrace) and a non-zero exit status.

use std::process::ExitCode;

use host_sim::cli::train::INTERRUPTED_EXIT_CODE;
use host_sim::eval::Cancelled;
use host_sim::train::Interrupted;

fn main() -> ExitCode {
    match host_sim::cli::run() {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            // An interruption (Ctrl-C, SIGTERM, SIGHUP) exits as a shell expects of SIGINT.
            let interrupted = e.chain().any(|c| c.is::<Interrupted>() || c.is::<Cancelled>());
            ExitCode::from(if interrupted { INTERRUPTED_EXIT_CODE as u8 } else { 1 })
        }
    }
}
