//! Measurement loops shared by the tests and the measurement binaries: instructions and
//! stack per decision, per variance query and per learning step, printed as
//! `measure KIND key=value …` lines that `scripts/measure.sh` collects.

use core::cell::RefCell;

use cortex_m::interrupt::{self, Mutex};
use gptd_core::{Choice, FrozenModel};

use crate::controller::{self, NoSuchAction, SharedModel, TableSuccessors, XorShift32};
use crate::cost::Clock;
use crate::data::Decisions;
use crate::embedded::BENCH_VAR_M;
use crate::harness::Failure;
use crate::synthetic::NearbySuccessors;
use crate::{D, stack};

/// Instruction counts over a set of operations.
#[derive(Clone, Copy, Debug, Default)]
pub struct Costs {
    /// Operations measured.
    pub count: u64,
    /// Total instructions.
    pub total: u64,
    /// The most expensive one.
    pub max: u64,
    /// Stack bytes used below the caller by the whole loop (resolution 64 B).
    pub stack: usize,
}

impl Costs {
    /// Adds one measurement.
    pub fn add(&mut self, n: u64) {
        self.count += 1;
        self.total += n;
        self.max = self.max.max(n);
    }

    /// Mean instructions per operation.
    pub fn mean(&self) -> u64 {
        self.total.checked_div(self.count).unwrap_or(0)
    }
}

/// Which controller a decision loop runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Controller {
    /// Greedy one-step lookahead on a state-value model.
    Lookahead,
    /// Greedy choice on a GPSARSA model.
    QValues,
}

/// One decision on test state `i` of `file`.
pub fn decide_on_case(
    kind: Controller,
    model: &FrozenModel<'_, f32, D>,
    file: &Decisions<'_>,
    i: usize,
    clock: &Clock,
    rng: &mut XorShift32,
) -> Result<(Choice<f32>, u64), Failure> {
    let case = file.case(i);
    match kind {
        Controller::Lookahead => {
            let mut succ = TableSuccessors::new(case);
            let (c, n) = clock.measure(|| {
                controller::decide_by_lookahead(
                    &mut SharedModel(model),
                    &mut succ,
                    core::hint::black_box(file.discount),
                    rng,
                )
            });
            Ok((c?, n))
        }
        Controller::QValues => {
            let mut x = [0.0f32; D];
            case.state(&mut x);
            let state = core::hint::black_box(&x);
            let (c, n) = clock.measure(|| controller::decide_by_q(&mut SharedModel(model), state, rng));
            Ok((c?, n))
        }
    }
}

/// Decides on every test state of `file`, timing each decision; `each` sees every choice.
pub fn decisions_on_file(
    kind: Controller,
    model: &FrozenModel<'_, f32, D>,
    file: &Decisions<'_>,
    clock: &Clock,
    mut each: impl FnMut(usize, &Choice<f32>, u64),
) -> Result<Costs, Failure> {
    let mut rng = XorShift32::new(1);
    let (result, stack_bytes) = stack::measure(|| -> Result<Costs, Failure> {
        let mut costs = Costs::default();
        for i in 0..file.states {
            let (c, n) = decide_on_case(kind, model, file, i, clock, &mut rng)?;
            costs.add(n);
            each(i, &c, n);
        }
        Ok(costs)
    });
    let mut costs = result?;
    costs.stack = stack_bytes;
    Ok(costs)
}

/// `decisions` lookahead decisions with on-chip successors near the model's dictionary
/// points (the budget binaries, which carry no test-input file).
pub fn decisions_nearby(
    model: &FrozenModel<'_, f32, D>,
    decisions: usize,
    actions: usize,
    discount: f32,
    clock: &Clock,
) -> Result<Costs, Failure> {
    let mut rng = XorShift32::new(7);
    let (result, stack_bytes) = stack::measure(|| -> Result<Costs, Failure> {
        let mut costs = Costs::default();
        for i in 0..decisions {
            let mut succ = NearbySuccessors::new(model, i, actions);
            let (c, n) = clock.measure(|| {
                controller::decide_by_lookahead(
                    &mut SharedModel(model),
                    &mut succ,
                    core::hint::black_box(discount),
                    &mut rng,
                )
            });
            c?;
            costs.add(n);
        }
        Ok(costs)
    });
    let mut costs = result?;
    costs.stack = stack_bytes;
    Ok(costs)
}

/// Scratch for the variance query of the model with variance factors (m values, in `.bss`).
static SCRATCH: Mutex<RefCell<[f32; BENCH_VAR_M]>> = Mutex::new(RefCell::new([0.0; BENCH_VAR_M]));

/// A mean-plus-variance decision: greedy lookahead on the means, then the posterior variance
/// of the chosen successor (what an uncertainty-aware controller reads before acting).
/// Returns the choice, the variance (`None` for a terminal choice) and the instructions of
/// the variance query alone.
pub fn variance_of_choice(
    model: &FrozenModel<'_, f32, D>,
    successors: &mut impl gptd_core::SuccessorModel<f32, D, Error = NoSuchAction>,
    choice: &Choice<f32>,
    clock: &Clock,
) -> Result<(Option<f32>, u64), Failure> {
    let succ = successors.successor(choice.action)?;
    let Some(x) = succ.next else {
        return Ok((None, 0));
    };
    let x = core::hint::black_box(*x);
    // The window encloses the critical section (not the reverse), so a SysTick wrap during
    // the query is counted when the section ends.
    let (r, n) = clock.measure(|| {
        interrupt::free(|cs| match SCRATCH.borrow(cs).try_borrow_mut() {
            Ok(mut scratch) => Ok(model.variance(&x, &mut scratch[..])),
            Err(_) => Err(Failure::new(format_args!("variance scratch already borrowed"))),
        })
    });
    Ok((Some(r??), n))
}

/// Mean-plus-variance decisions with on-chip successors: (decision costs, variance costs).
pub fn variance_nearby(
    model: &FrozenModel<'_, f32, D>,
    decisions: usize,
    actions: usize,
    discount: f32,
    clock: &Clock,
) -> Result<(Costs, Costs), Failure> {
    let mut rng = XorShift32::new(7);
    let (result, stack_bytes) = stack::measure(|| -> Result<(Costs, Costs), Failure> {
        let (mut dc, mut vc) = (Costs::default(), Costs::default());
        for i in 0..decisions {
            let mut succ = NearbySuccessors::new(model, i, actions);
            let (c, n) = clock.measure(|| {
                controller::decide_by_lookahead(
                    &mut SharedModel(model),
                    &mut succ,
                    core::hint::black_box(discount),
                    &mut rng,
                )
            });
            let c = c?;
            dc.add(n);
            let (v, n) = variance_of_choice(model, &mut succ, &c, clock)?;
            if let Some(v) = v {
                crate::ensure!(v.is_finite() && v >= 0.0, "variance {} at decision {}", v, i);
                vc.add(n);
            }
        }
        Ok((dc, vc))
    });
    let (mut dc, mut vc) = result?;
    dc.stack = stack_bytes;
    vc.stack = stack_bytes;
    Ok((dc, vc))
}
