//! On-target checks of the stated cost target with a model of exactly the stated size:
//! the instruction counter is calibrated, and one greedy lookahead decision of the
//! state-value controller with m = 200, d = 88 and 6 actions takes at most 10⁶ instructions
//! (on all 100 test states); the mean-plus-variance query is measured with the same model.
#![no_std]
#![no_main]

use cortex_m_rt::entry;
use gptd_core::FrozenModel;
use gptd_firmware::bench::{self, Controller};
use gptd_firmware::controller::{TableSuccessors, XorShift32};
use gptd_firmware::cost::ICOUNT_SHIFT;
use gptd_firmware::data::Decisions;
use gptd_firmware::embedded::{BENCH_M, BENCH_OPI, BENCH_OPI_VAR, BENCH_VAR_M, DECISIONS};
use gptd_firmware::harness::{self, Context, Outcome, Test};
use gptd_firmware::{D, ensure, outln};
use panic_semihosting as _;

const TARGET_M: usize = 200;
const TARGET_ACTIONS: usize = 6;
const TARGET_INSTRUCTIONS: u64 = 1_000_000;

fn instruction_counter_is_calibrated(cx: &mut Context) -> Outcome {
    let cal = cx.clock.calibrate();
    outln!(
        "  icount shift {}: empty window {} instructions, 1000 NOPs read {}",
        ICOUNT_SHIFT,
        cal.empty_window,
        cal.nops_1000
    );
    // 1000 NOPs plus the call and return around them; a runner with another -icount shift
    // would read a power of two away from this.
    ensure!((1000..=1010).contains(&cal.nops_1000), "1000 NOPs read {} instructions", cal.nops_1000);
    Ok(())
}

fn benchmark_model_has_the_stated_size(_: &mut Context) -> Outcome {
    let file = Decisions::parse(DECISIONS)?;
    let model = FrozenModel::<f32, D>::parse(BENCH_OPI)?;
    ensure!(BENCH_M == TARGET_M && model.len() == TARGET_M, "benchmark model has m = {}", model.len());
    ensure!(
        file.actions == TARGET_ACTIONS,
        "the cost target is for {} actions (task 1's) and the benchmark decides on decisions.bin's successors, \
         which has {} actions",
        TARGET_ACTIONS,
        file.actions
    );
    ensure!(!model.header().has_variance, "the mean-only benchmark carries variance factors");
    Ok(())
}

fn decision_at_m200_within_one_million_instructions(cx: &mut Context) -> Outcome {
    let file = Decisions::parse(DECISIONS)?;
    let model = FrozenModel::<f32, D>::parse(BENCH_OPI)?;
    let c = bench::decisions_on_file(Controller::Lookahead, &model, &file, &cx.clock, |_, _, _| ())?;
    outln!(
        "measure decision model=bench m={} d={} actions={} states={} instructions_mean={} instructions_max={} stack_bytes={}",
        model.len(),
        D,
        file.actions,
        c.count,
        c.mean(),
        c.max,
        c.stack
    );
    ensure!(c.max <= TARGET_INSTRUCTIONS, "{} instructions for one decision", c.max);
    Ok(())
}

fn mean_plus_variance_at_m200(cx: &mut Context) -> Outcome {
    let file = Decisions::parse(DECISIONS)?;
    let model = FrozenModel::<f32, D>::parse(BENCH_OPI_VAR)?;
    ensure!(model.header().has_variance && BENCH_VAR_M == model.len(), "variance model shape");
    let mut rng = XorShift32::new(1);
    let mut costs = bench::Costs::default();
    for i in 0..file.states {
        let (choice, _) = bench::decide_on_case(Controller::Lookahead, &model, &file, i, &cx.clock, &mut rng)?;
        let mut succ = TableSuccessors::new(file.case(i));
        if let (Some(v), n) = bench::variance_of_choice(&model, &mut succ, &choice, &cx.clock)? {
            ensure!(v.is_finite() && v >= 0.0, "variance {} at state {}", v, i);
            costs.add(n);
        }
    }
    outln!(
        "measure variance model=bench-var m={} queries={} instructions_mean={} instructions_max={}",
        model.len(),
        costs.count,
        costs.mean(),
        costs.max
    );
    ensure!(costs.count > 0, "no non-terminal choice to query");
    Ok(())
}

#[entry]
fn main() -> ! {
    harness::run(&[
        Test { name: "instruction_counter_is_calibrated", run: instruction_counter_is_calibrated },
        Test { name: "benchmark_model_has_the_stated_size", run: benchmark_model_has_the_stated_size },
        Test {
            name: "decision_at_m200_within_one_million_instructions",
            run: decision_at_m200_within_one_million_instructions,
        },
        Test { name: "mean_plus_variance_at_m200", run: mean_plus_variance_at_m200 },
        harness::STACK_TEST,
    ])
}
