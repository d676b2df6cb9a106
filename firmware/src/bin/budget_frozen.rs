//! Memory-budget configuration (a): the frozen mean-only state-value controller alone.
//!
//! Embeds only `bench-opi.gptd` (dictionary and weights in flash, read in place) and makes
//! its successor states on chip (`synthetic`), so `arm-none-eabi-size` of this binary is
//! what such a controller costs: code + model in flash, stack only in RAM. Prints
//! `measure budget config=frozen …` with the instructions per decision (6 actions).
#![no_std]
#![no_main]

use cortex_m_rt::entry;
use gptd_core::FrozenModel;
use gptd_firmware::cost::Clock;
use gptd_firmware::embedded::BENCH_OPI;
use gptd_firmware::harness::{Failure, run_binary};
use gptd_firmware::{D, bench, outln, stack};
use panic_semihosting as _;

const DECISIONS: usize = 20;
const ACTIONS: usize = 6;

fn run(clock: &Clock) -> Result<(), Failure> {
    let model = FrozenModel::<f32, D>::parse(BENCH_OPI)?;
    let c = bench::decisions_nearby(&model, DECISIONS, ACTIONS, 0.95, clock)?;
    outln!(
        "measure budget config=frozen m={} d={} actions={} decisions={} instructions_mean={} instructions_max={} stack_bytes={} high_water_bytes={} model_bytes={}",
        model.len(),
        D,
        ACTIONS,
        c.count,
        c.mean(),
        c.max,
        c.stack,
        stack::high_water(),
        BENCH_OPI.len()
    );
    Ok(())
}

#[entry]
fn main() -> ! {
    run_binary("budget_frozen", run)
}
