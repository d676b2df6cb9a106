//! The controller as it runs on the chip: greedy one-step lookahead on a frozen state-value
//! model over a table of successors (what an onboard predictor would supply), and greedy
//! choice on a frozen GPSARSA model; plus the comparison with the host's f64 decisions.

use core::convert::Infallible;

use gptd_core::{
    Choice, EpsilonGreedy, FrozenModel, PolicyError, PredictError, QFunction, Successor, SuccessorModel, ValueFunction,
    choose_by_lookahead, choose_by_q,
};
use rand_core::TryRng;

use crate::D;
use crate::data::{Case, HostDecision};

/// A disagreement whose host margin (best − runner-up) is at most
/// `TIE_RELATIVE · max(|best|, |runner-up|)` counts as a tie and is excepted.
///
/// Why 1e-3: the firmware scores in f32 from the f32 model, the host in f64 from the learner
/// the model was frozen from. A score is r + γ·Σᵢ αᵢ k(x̃ᵢ, x′), and the weights α = K̃⁻¹μ̃
/// alternate in sign: on the shipped model Σ|αᵢkᵢ| is up to about 4·10³ times |V̂| (printed
/// by the data generator). Each kernel value carries an f32 error of a few units of 6·10⁻⁸,
/// so scores are only good to about 10⁻⁴ relative (measured: `max_rel_score_error`, up to
/// 1.7·10⁻⁴). A host margin below 1e-3 of the score scale — 5× the largest error seen — is
/// a decision f32 cannot be expected to reproduce; anything above it must be reproduced.
/// The on-target test also checks that the measured score error stays below this
/// tolerance, so the exception cannot silently hide a broken model.
pub const TIE_RELATIVE: f64 = 1e-3;

/// Required fraction of agreeing states among those that are not ties (99 %).
pub const REQUIRED_AGREEMENT: f64 = 0.99;

/// The successor table of one test state: reward and successor (or terminal) per action,
/// decoded from flash into one state buffer on demand.
pub struct TableSuccessors<'a> {
    case: Case<'a>,
    buffer: [f32; D],
}

impl<'a> TableSuccessors<'a> {
    /// The successors of `case`.
    pub fn new(case: Case<'a>) -> Self {
        TableSuccessors { case, buffer: [0.0; D] }
    }
}

/// An action index outside the table.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct NoSuchAction(pub usize);

impl core::fmt::Display for NoSuchAction {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(f, "action {} is not in the successor table", self.0)
    }
}

impl SuccessorModel<f32, D> for TableSuccessors<'_> {
    type Error = NoSuchAction;

    fn action_count(&self) -> usize {
        self.case.actions()
    }

    fn successor(&mut self, action: usize) -> Result<Successor<'_, f32, D>, NoSuchAction> {
        if action >= self.case.actions() {
            return Err(NoSuchAction(action));
        }
        let (reward, has_next) = self.case.outcome(action, &mut self.buffer);
        Ok(Successor { reward, next: if has_next { Some(&self.buffer) } else { None } })
    }
}

/// A small deterministic generator (xorshift32). With [`EpsilonGreedy::GREEDY`] gptd-core
/// still draws once per decision but never explores, so its values never matter; it is here
/// because the selection API is the same one an exploring controller uses.
pub struct XorShift32(u32);

impl XorShift32 {
    /// A generator from a non-zero seed (0 is replaced by 1).
    pub const fn new(seed: u32) -> Self {
        XorShift32(if seed == 0 { 1 } else { seed })
    }
}

impl TryRng for XorShift32 {
    type Error = Infallible;

    fn try_next_u32(&mut self) -> Result<u32, Infallible> {
        let mut x = self.0;
        x ^= x << 13;
        x ^= x >> 17;
        x ^= x << 5;
        self.0 = x;
        Ok(x)
    }

    fn try_next_u64(&mut self) -> Result<u64, Infallible> {
        let hi = u64::from(self.try_next_u32()?);
        let lo = u64::from(self.try_next_u32()?);
        Ok(hi << 32 | lo)
    }

    fn try_fill_bytes(&mut self, dst: &mut [u8]) -> Result<(), Infallible> {
        for chunk in dst.chunks_mut(4) {
            let w = self.try_next_u32()?.to_le_bytes();
            chunk.copy_from_slice(&w[..chunk.len()]);
        }
        Ok(())
    }
}

/// A frozen model queried through a shared reference.
///
/// gptd-core's `ValueFunction::value` takes `&mut self` (a learner caches while it
/// predicts), but a frozen model only reads. Wrapping a `&FrozenModel` lets a successor
/// generator that reads the same model (the budget binaries) borrow it at the same time,
/// instead of holding an 850-byte copy (the model struct carries its 2·88-value scaling).
pub struct SharedModel<'r, 'a>(pub &'r FrozenModel<'a, f32, D>);

impl ValueFunction<f32, D> for SharedModel<'_, '_> {
    type Error = PredictError;

    fn value(&mut self, x: &[f32; D]) -> Result<f32, PredictError> {
        self.0.value(x)
    }
}

impl QFunction<f32, D> for SharedModel<'_, '_> {
    type Error = PredictError;

    fn action_count(&self) -> usize {
        self.0.header().action_count as usize
    }

    fn q_value(&mut self, x: &[f32; D], action: usize) -> Result<f32, PredictError> {
        self.0.q_value(x, action)
    }
}

/// Greedy lookahead r + γ·V̂(x′) on a state-value model.
pub fn decide_by_lookahead(
    model: &mut impl ValueFunction<f32, D, Error = PredictError>,
    successors: &mut impl SuccessorModel<f32, D, Error = NoSuchAction>,
    discount: f32,
    rng: &mut XorShift32,
) -> Result<Choice<f32>, PolicyError<PredictError, NoSuchAction>> {
    choose_by_lookahead(model, successors, discount, EpsilonGreedy::GREEDY, rng)
}

/// Greedy choice by Q̂(x, a) on a GPSARSA model.
pub fn decide_by_q(
    model: &mut impl QFunction<f32, D, Error = PredictError>,
    state: &[f32; D],
    rng: &mut XorShift32,
) -> Result<Choice<f32>, PolicyError<PredictError, Infallible>> {
    choose_by_q(model, state, EpsilonGreedy::GREEDY, rng)
}

/// How a firmware decision compares with the host's.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Verdict {
    /// Same action.
    Agree,
    /// Different action, but the host's margin is within the tie tolerance.
    Tie,
    /// Different action with a clear host margin.
    Disagree,
}

/// The tie threshold for a host decision (see [`TIE_RELATIVE`]).
pub fn tie_threshold(host: &HostDecision) -> f64 {
    TIE_RELATIVE * f64::from(host.best).abs().max(f64::from(host.runner_up).abs())
}

/// Compares the firmware's action with the host's decision.
pub fn verdict(action: usize, host: &HostDecision) -> Verdict {
    if action == host.action {
        Verdict::Agree
    } else if host.margin() <= tie_threshold(host) {
        Verdict::Tie
    } else {
        Verdict::Disagree
    }
}

/// Agreement counts over a set of test states.
#[derive(Clone, Copy, Debug, Default)]
pub struct Tally {
    /// States compared.
    pub states: usize,
    /// Same action as the host.
    pub agree: usize,
    /// Different action within the tie tolerance (excepted).
    pub ties: usize,
    /// Different action with a clear margin.
    pub disagree: usize,
    /// Largest |firmware best − host best| / max(|host best|, |host runner-up|) over agreeing
    /// states: the f32 error of the scores themselves.
    pub max_rel_score_error: f64,
}

impl Tally {
    /// Records one decision and returns its verdict.
    pub fn add(&mut self, choice: &Choice<f32>, host: &HostDecision) -> Verdict {
        self.states += 1;
        let v = verdict(choice.action, host);
        match v {
            Verdict::Agree => {
                self.agree += 1;
                let scale = f64::from(host.best).abs().max(f64::from(host.runner_up).abs());
                if scale > 0.0 {
                    let err = (f64::from(choice.best_score) - f64::from(host.best)).abs() / scale;
                    self.max_rel_score_error = self.max_rel_score_error.max(err);
                }
            }
            Verdict::Tie => self.ties += 1,
            Verdict::Disagree => self.disagree += 1,
        }
        v
    }

    /// Fraction of agreeing states among the non-tie states (1 if every state is a tie).
    pub fn agreement(&self) -> f64 {
        let decided = self.states - self.ties;
        if decided == 0 { 1.0 } else { self.agree as f64 / decided as f64 }
    }

    /// True when the agreement meets [`REQUIRED_AGREEMENT`].
    pub fn passes(&self) -> bool {
        self.states > 0 && self.agreement() >= REQUIRED_AGREEMENT
    }
}
