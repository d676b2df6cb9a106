//! Runs both frozen controllers on every test state of `decisions.bin` and prints one
//! machine-readable line per decision, for `tests/firmware_agreement.rs` on the host:
//!
//! ```text
//! decision opi 17 3 best=-1.234 runner_up=-1.301 instructions=412345
//! decision sarsa 17 2 best=-0.98 runner_up=-1.02 instructions=398765
//! summary opi states=100 agree=100 ties=0 disagree=0 agreement=1 max_rel_score_error=3.1e-7
//! ```
//!
//! Scores print in Rust's shortest round-trip form, so the host parses back the exact f32.
#![no_std]
#![no_main]

use cortex_m_rt::entry;
use gptd_core::FrozenModel;
use gptd_firmware::bench::{self, Controller};
use gptd_firmware::controller::{self, Tally, XorShift32};
use gptd_firmware::cost::Clock;
use gptd_firmware::data::Decisions;
use gptd_firmware::embedded::{DECISIONS, MODEL_OPI, MODEL_SARSA};
use gptd_firmware::harness::{Failure, run_binary};
use gptd_firmware::{D, outln};
use panic_semihosting as _;

fn run(clock: &Clock) -> Result<(), Failure> {
    let file = Decisions::parse(DECISIONS)?;
    for (name, bytes, kind) in [("opi", MODEL_OPI, Controller::Lookahead), ("sarsa", MODEL_SARSA, Controller::QValues)]
    {
        let model = FrozenModel::<f32, D>::parse(bytes)?;
        let mut rng = XorShift32::new(1);
        let mut tally = Tally::default();
        for i in 0..file.states {
            let (choice, n) = bench::decide_on_case(kind, &model, &file, i, clock, &mut rng)?;
            let runner_up = choice.runner_up.unwrap_or(f32::NEG_INFINITY);
            outln!(
                "decision {} {} {} best={} runner_up={} instructions={}",
                name,
                i,
                choice.action,
                choice.best_score,
                runner_up,
                n
            );
            let (host_opi, host_sarsa) = file.case(i).expectations();
            tally.add(&choice, if kind == Controller::Lookahead { &host_opi } else { &host_sarsa });
        }
        outln!(
            "summary {} states={} agree={} ties={} disagree={} agreement={} max_rel_score_error={:e} tie_relative={:e}",
            name,
            tally.states,
            tally.agree,
            tally.ties,
            tally.disagree,
            tally.agreement(),
            tally.max_rel_score_error,
            controller::TIE_RELATIVE
        );
    }
    Ok(())
}

#[entry]
fn main() -> ! {
    run_binary("decide", run)
}
