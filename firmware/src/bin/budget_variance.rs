//! Memory-budget configuration (b): the frozen controller with posterior variances.
//!
//! Embeds only `bench-opi-var.gptd` (dictionary, weights, Cholesky factor and posterior
//! covariance, all in flash) plus an m-value scratch vector in RAM, and after each greedy
//! decision queries the variance of the chosen successor. Prints
//! `measure budget config=variance …`.
#![no_std]
#![no_main]

use cortex_m_rt::entry;
use gptd_core::FrozenModel;
use gptd_firmware::cost::Clock;
use gptd_firmware::embedded::BENCH_OPI_VAR;
use gptd_firmware::harness::{Failure, run_binary};
use gptd_firmware::{D, bench, outln, stack};
use panic_semihosting as _;

const DECISIONS: usize = 20;
const ACTIONS: usize = 6;

fn run(clock: &Clock) -> Result<(), Failure> {
    let model = FrozenModel::<f32, D>::parse(BENCH_OPI_VAR)?;
    let (dc, vc) = bench::variance_nearby(&model, DECISIONS, ACTIONS, 0.95, clock)?;
    outln!(
        "measure budget config=variance m={} d={} actions={} decisions={} instructions_mean={} instructions_max={} variance_instructions_mean={} variance_instructions_max={} stack_bytes={} high_water_bytes={} model_bytes={}",
        model.len(),
        D,
        ACTIONS,
        dc.count,
        dc.mean(),
        dc.max,
        vc.mean(),
        vc.max,
        dc.stack,
        stack::high_water(),
        BENCH_OPI_VAR.len()
    );
    Ok(())
}

#[entry]
fn main() -> ! {
    run_binary("budget_variance", run)
}
