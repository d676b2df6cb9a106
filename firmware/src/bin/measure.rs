//! The measured figures for the shipped data, one `measure KIND key=value …` line each
//! (collected by `scripts/measure.sh`; static sizes come from `arm-none-eabi-size`):
//!
//! * `calibration`: the empty window and 1000 NOPs (must read 1000), checking the
//!   `-icount shift` the runner uses against `cost::ICOUNT_SHIFT`;
//! * `decision`: instructions per decision (mean, max over the test states) and stack for
//!   the shipped state-value and GPSARSA models (the m = 200 target is measured by
//!   `tests/budget.rs` and the `budget_*` binaries, so this binary carries only the shipped
//!   data and stays well inside 1 MiB of flash);
//! * `learn`: instructions per learning step of the static f32 learner replaying the stream;
//! * `stack`: the whole-run high-water mark and the size of the stack region.
#![no_std]
#![no_main]

use cortex_m_rt::entry;
use gptd_core::FrozenModel;
use gptd_firmware::bench::{self, Controller};
use gptd_firmware::cost::{Clock, ICOUNT_SHIFT};
use gptd_firmware::data::{Decisions, Transitions};
use gptd_firmware::embedded::{DECISIONS, LEARN_M, MODEL_OPI, MODEL_SARSA, TRANSITIONS};
use gptd_firmware::harness::{Failure, run_binary};
use gptd_firmware::{D, learn, outln, stack};
use panic_semihosting as _;

fn run(clock: &Clock) -> Result<(), Failure> {
    let cal = clock.calibrate();
    outln!(
        "measure calibration icount_shift={} empty_window={} nops_1000={}",
        ICOUNT_SHIFT,
        cal.empty_window,
        cal.nops_1000
    );
    let file = Decisions::parse(DECISIONS)?;
    for (name, bytes, kind) in [("opi", MODEL_OPI, Controller::Lookahead), ("sarsa", MODEL_SARSA, Controller::QValues)]
    {
        let model = FrozenModel::<f32, D>::parse(bytes)?;
        let c = bench::decisions_on_file(kind, &model, &file, clock, |_, _, _| ())?;
        outln!(
            "measure decision model={} m={} d={} actions={} states={} instructions_mean={} instructions_max={} stack_bytes={}",
            name,
            model.len(),
            D,
            file.actions,
            c.count,
            c.mean(),
            c.max,
            c.stack
        );
    }

    let stream = Transitions::parse(TRANSITIONS)?;
    learn::configure(&stream)?;
    let (costs, stack_bytes) = stack::measure(|| learn::replay(&stream, clock));
    let costs = costs?;
    outln!(
        "measure learn M={} d={} steps={} instructions_mean={} instructions_max={} instructions_full_mean={} full_steps={} stack_bytes={} learner_bytes={}",
        LEARN_M,
        D,
        costs.steps,
        costs.mean(),
        costs.max,
        costs.full_mean(),
        costs.full_steps,
        stack_bytes,
        learn::LEARNER_BYTES
    );
    outln!("measure stack high_water_bytes={} region_bytes={}", stack::high_water(), stack::size());
    Ok(())
}

#[entry]
fn main() -> ! {
    run_binary("measure", run)
}
