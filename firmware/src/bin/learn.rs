//! Replays `transitions.bin` into the static f32 learner and compares its final posterior
//! with the host's f64 learner at every probe:
//!
//! ```text
//! probe 3 mean=-4.5123 expected=-4.5121 variance=0.0312 expected=0.0311
//! learn M=64 records=298 dictionary=64 expected_dictionary=64 max_rel_mean_error=2.1e-5 ...
//! ```
#![no_std]
#![no_main]

use cortex_m_rt::entry;
use gptd_firmware::cost::Clock;
use gptd_firmware::data::Transitions;
use gptd_firmware::embedded::{LEARN_M, TRANSITIONS};
use gptd_firmware::harness::exit;
use gptd_firmware::learn::{self, with_learner};
use gptd_firmware::{banner, outln};
use panic_semihosting as _;

#[entry]
fn main() -> ! {
    banner("learn");
    let Some(p) = cortex_m::Peripherals::take() else {
        outln!("error: core peripherals already taken");
        exit(false)
    };
    let clock = Clock::start(p.SYST);
    let file = match Transitions::parse(TRANSITIONS) {
        Ok(f) => f,
        Err(e) => {
            outln!("error: transitions.bin: {}", e);
            exit(false)
        }
    };
    let run = || -> Result<(), learn::ReplayError> {
        learn::configure(&file)?;
        let costs = learn::replay(&file, &clock)?;
        let errors = learn::compare_probes(&file, |i, p, e| {
            outln!("probe {} mean={} expected={} variance={} expected={}", i, p.mean, e.mean, p.variance, e.variance);
        })?;
        let (len, stats) = with_learner(|l| (l.len(), l.stats()))?;
        outln!(
            "learn M={} records={} dictionary={} expected_dictionary={} max_rel_mean_error={:e} max_rel_variance_error={:e} \
             max_pointwise_rel_mean_error={:e} capacity_refusals={} guards={} instructions_mean={} instructions_max={} \
             instructions_full_mean={}",
            LEARN_M,
            file.records,
            len,
            file.dictionary_len,
            errors.mean,
            errors.variance,
            errors.mean_pointwise,
            stats.capacity_refusals,
            stats.guard_activations,
            costs.mean(),
            costs.max,
            costs.full_mean()
        );
        Ok(())
    };
    match run() {
        Ok(()) => exit(true),
        Err(e) => {
            outln!("error: {}", e);
            exit(false)
        }
    }
}
