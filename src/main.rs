//! The `octo` binary: runs the command line of `host_sim::cli` and turns an error into a
//! one-line message (with its causes, never a backtrace) and a non-zero exit status.

use std::process::ExitCode;

use host_sim::cli::train::INTERRUPTED_EXIT_CODE;
use host_sim::eval::Cancelled;
use host_sim::train::Interrupted;

fn main() -> ExitCode {
    restore_default_sigpipe();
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

/// Rust starts with SIGPIPE ignored, so a write to a closed pipe (`octo inspect FILE | head`)
/// fails and `println!` panics; with the default disposition the process ends quietly, as
/// other Unix tools do. A run being written when that happens is left as a `.…partial`
/// directory, like any other interruption.
#[cfg(unix)]
fn restore_default_sigpipe() {
    // SAFETY: called first in `main`, before any other thread exists, with a disposition
    // valid for SIGPIPE; nothing in this process installed a SIGPIPE handler to lose.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
}

#[cfg(not(unix))]
fn restore_default_sigpipe() {}
