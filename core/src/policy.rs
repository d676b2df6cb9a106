//! Action selection: greedy and ε-greedy, by one-step lookahead or by Q-values.
//!
//! * **Lookahead** (the paper's optimistic policy iteration): a caller-supplied
//!   [`SuccessorModel`] gives, for every action, the reward r and the successor x′ (or
//!   "terminal"); the score is r + γ·V̂(x′), with V̂ := 0 at terminal successors.
//! * **Q-values** (GPSARSA): the score is Q(x, a).
//!
//! ε-greedy follows the paper: with probability 1 − ε the greedy action, otherwise an action
//! drawn uniformly from the *other* actions. Ties go to the lowest action index. All
//! randomness comes from the caller's [`rand_core::Rng`], so a seeded generator gives the
//! same choices on every platform: exactly one draw decides whether to explore (whenever
//! there are at least two actions) and one more picks the exploratory action.

use rand_core::Rng;

use crate::error::{LearnError, PolicyError, PredictError};
use crate::frozen::FrozenModel;
use crate::kernel::Kernel;
use crate::learner::Learner;
use crate::sarsa::GpSarsa;
use crate::scalar::Real;
use crate::storage::Storage;

/// A value estimate V̂ that can be queried at raw states.
pub trait ValueFunction<T: Real, const D: usize> {
    /// Why a query can fail.
    type Error;
    /// V̂(x).
    fn value(&mut self, x: &[T; D]) -> Result<T, Self::Error>;
}

/// An action-value estimate Q̂ over a finite action set.
pub trait QFunction<T: Real, const D: usize> {
    /// Why a query can fail.
    type Error;
    /// Number of actions.
    fn action_count(&self) -> usize;
    /// Q̂(x, action).
    fn q_value(&mut self, x: &[T; D], action: usize) -> Result<T, Self::Error>;
}

/// The outcome of one action from the current decision state.
#[derive(Clone, Copy, Debug)]
pub struct Successor<'a, T, const D: usize> {
    /// The reward of the transition (penalties included).
    pub reward: T,
    /// The successor state, or `None` if it is terminal (value 0).
    pub next: Option<&'a [T; D]>,
}

/// A one-step model of the environment from the current decision state, for example an
/// arm simulator on the host or a table of successors computed off-board.
pub trait SuccessorModel<T: Real, const D: usize> {
    /// Why a successor cannot be produced.
    type Error;
    /// Number of actions.
    fn action_count(&self) -> usize;
    /// The successor of taking `action` (0 ≤ action < [`Self::action_count`]).
    fn successor(&mut self, action: usize) -> Result<Successor<'_, T, D>, Self::Error>;
}

/// An exploration probability ε, held as an integer threshold on a 32-bit draw so that the
/// decision is exact and identical on every platform.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct EpsilonGreedy {
    threshold: u64,
}

impl EpsilonGreedy {
    /// Always greedy.
    pub const GREEDY: EpsilonGreedy = EpsilonGreedy { threshold: 0 };

    /// ε-greedy with ε ∈ [0, 1]; `None` for anything else (NaN included).
    pub fn new(epsilon: f64) -> Option<Self> {
        if !(0.0..=1.0).contains(&epsilon) {
            return None;
        }
        // ε·2³² rounded down: P(draw < threshold) = threshold/2³², within 2⁻³² of ε.
        Some(EpsilonGreedy { threshold: (epsilon * 4_294_967_296.0) as u64 })
    }

    /// The exploration probability actually applied, threshold/2³².
    pub fn epsilon(&self) -> f64 {
        self.threshold as f64 / 4_294_967_296.0
    }
}

/// The paper's schedule ε = ε₀·N½ / (N½ + N_goals): ε halves after N½ successful episodes.
/// Returns ε₀ when `n_half` is not positive, or infinite (ε never halves). ε₀ is not
/// checked here: [`EpsilonGreedy::new`] refuses a result outside [0, 1].
pub fn epsilon_schedule(epsilon0: f64, n_half: f64, successes: u64) -> f64 {
    if n_half > 0.0 && n_half.is_finite() { epsilon0 * n_half / (n_half + successes as f64) } else { epsilon0 }
}

/// A chosen action and the evidence behind it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Choice<T> {
    /// The action to take.
    pub action: usize,
    /// The greedy action (equal to `action` unless exploring).
    pub greedy: usize,
    /// True if `action` was drawn by exploration.
    pub explored: bool,
    /// The greedy action's score.
    pub best_score: T,
    /// The best score among the other actions (`None` with a single action); the margin
    /// `best_score − runner_up` tells how close the decision was to a tie.
    pub runner_up: Option<T>,
    /// The chosen action's score.
    pub score: T,
}

/// Uniform integer in 0..n (n ≥ 1) from one 32-bit draw, by multiply-shift (bias ≤ n/2³²).
fn uniform_below<R: Rng + ?Sized>(rng: &mut R, n: usize) -> usize {
    let (draw, n) = (u64::from(rng.next_u32()), n as u64);
    // ⌊draw·n / 2³²⌋ with n split at 2³², so that no product overflows (n > 2³² only on a
    // 64-bit host); the high half is 0 for every n a 32-bit target can hold.
    (draw * (n >> 32) + ((draw * (n & 0xffff_ffff)) >> 32)) as usize
}

/// Picks greedily or ε-greedily among `n` actions given a scoring function.
///
/// Evaluates every score exactly once, in action order.
pub fn choose<T: Real, E, R: Rng + ?Sized>(
    n: usize,
    mut score: impl FnMut(usize) -> Result<T, E>,
    exploration: EpsilonGreedy,
    rng: &mut R,
) -> Result<Choice<T>, PolicyError<E, core::convert::Infallible>> {
    choose_inner::<T, E, core::convert::Infallible, R>(n, |a| score(a).map_err(PolicyError::Value), exploration, rng)
}

fn choose_inner<T: Real, V, S, R: Rng + ?Sized>(
    n: usize,
    mut score: impl FnMut(usize) -> Result<T, PolicyError<V, S>>,
    exploration: EpsilonGreedy,
    rng: &mut R,
) -> Result<Choice<T>, PolicyError<V, S>> {
    if n == 0 {
        return Err(PolicyError::NoActions);
    }
    // Exploration is drawn before scoring, so the scores can be streamed: an exploratory
    // pick `o` among the n − 1 other actions means action `o` if o < greedy, else `o + 1`.
    let explore = n >= 2 && u64::from(rng.next_u32()) < exploration.threshold;
    let other = if explore { Some(uniform_below(rng, n - 1)) } else { None };
    let mut best: Option<(usize, T)> = None;
    let mut runner_up: Option<T> = None;
    let mut candidates: [Option<T>; 2] = [None, None];
    for a in 0..n {
        let s = score(a)?;
        if !s.is_finite() {
            return Err(PolicyError::NonFiniteScore);
        }
        if let Some(o) = other {
            if a == o {
                candidates[0] = Some(s);
            } else if a == o + 1 {
                candidates[1] = Some(s);
            }
        }
        let displaced = match best {
            Some((_, b)) if s <= b => s,
            Some((_, b)) => {
                best = Some((a, s));
                b
            }
            None => {
                best = Some((a, s));
                continue;
            }
        };
        runner_up = Some(match runner_up {
            Some(r) if r >= displaced => r,
            _ => displaced,
        });
    }
    let Some((greedy, best_score)) = best else {
        return Err(PolicyError::NoActions);
    };
    let (action, score) = match other {
        Some(o) if o < greedy => (o, candidates[0]),
        Some(o) => (o + 1, candidates[1]),
        None => (greedy, Some(best_score)),
    };
    let score = score.unwrap_or(best_score);
    Ok(Choice { action, greedy, explored: action != greedy, best_score, runner_up, score })
}

/// ε-greedy choice by one-step lookahead: score(a) = r(x, a) + γ·V̂(x′_a), V̂ := 0 if x′_a
/// is terminal.
pub fn choose_by_lookahead<T, V, M, R, const D: usize>(
    values: &mut V,
    model: &mut M,
    discount: T,
    exploration: EpsilonGreedy,
    rng: &mut R,
) -> Result<Choice<T>, PolicyError<V::Error, M::Error>>
where
    T: Real,
    V: ValueFunction<T, D> + ?Sized,
    M: SuccessorModel<T, D> + ?Sized,
    R: Rng + ?Sized,
{
    let n = model.action_count();
    choose_inner(
        n,
        |a| {
            let succ = model.successor(a).map_err(PolicyError::Successor)?;
            let future = match succ.next {
                Some(x) => discount * values.value(x).map_err(PolicyError::Value)?,
                None => T::ZERO,
            };
            Ok(succ.reward + future)
        },
        exploration,
        rng,
    )
}

/// ε-greedy choice by action values: score(a) = Q̂(x, a).
pub fn choose_by_q<T, Q, R, const D: usize>(
    q: &mut Q,
    x: &[T; D],
    exploration: EpsilonGreedy,
    rng: &mut R,
) -> Result<Choice<T>, PolicyError<Q::Error, core::convert::Infallible>>
where
    T: Real,
    Q: QFunction<T, D> + ?Sized,
    R: Rng + ?Sized,
{
    let n = q.action_count();
    choose_inner(n, |a| q.q_value(x, a).map_err(PolicyError::Value), exploration, rng)
}

impl<T: Real, K: Kernel<T>, S: Storage<T, D>, const D: usize> ValueFunction<T, D> for Learner<T, K, S, D> {
    type Error = LearnError;
    fn value(&mut self, x: &[T; D]) -> Result<T, LearnError> {
        Learner::value(self, x)
    }
}

impl<T: Real, K: Kernel<T>, S: Storage<T, D>, const D: usize> QFunction<T, D> for GpSarsa<T, K, S, D> {
    type Error = LearnError;
    fn action_count(&self) -> usize {
        GpSarsa::action_count(self)
    }
    fn q_value(&mut self, x: &[T; D], action: usize) -> Result<T, LearnError> {
        GpSarsa::q_value(self, x, action)
    }
}

impl<T: Real, const D: usize> ValueFunction<T, D> for FrozenModel<'_, T, D> {
    type Error = PredictError;
    fn value(&mut self, x: &[T; D]) -> Result<T, PredictError> {
        FrozenModel::value(self, x)
    }
}

impl<T: Real, const D: usize> QFunction<T, D> for FrozenModel<'_, T, D> {
    type Error = PredictError;
    fn action_count(&self) -> usize {
        self.header().action_count as usize
    }
    fn q_value(&mut self, x: &[T; D], action: usize) -> Result<T, PredictError> {
        FrozenModel::q_value(self, x, action)
    }
}

#[cfg(test)]
mod tests {
    use super::uniform_below;
    use core::convert::Infallible;
    use rand_core::TryRng;

    /// Hands out the same 32-bit draw every time.
    struct Fixed(u32);

    impl TryRng for Fixed {
        type Error = Infallible;
        fn try_next_u32(&mut self) -> Result<u32, Infallible> {
            Ok(self.0)
        }
        fn try_next_u64(&mut self) -> Result<u64, Infallible> {
            Ok(u64::from(self.0))
        }
        fn try_fill_bytes(&mut self, dst: &mut [u8]) -> Result<(), Infallible> {
            dst.fill(0);
            Ok(())
        }
    }

    /// The split multiply is ⌊draw·n / 2³²⌋ exactly, also where draw·n overflows 64 bits
    /// (the plain product panicked there in debug builds and wrapped in release).
    #[test]
    fn uniform_below_is_the_exact_multiply_shift_for_every_n() {
        let ns = [1usize, 2, 3, 7, 1 << 16, u32::MAX as usize, 1 << 32, (1 << 33) + 1, usize::MAX];
        for &n in &ns {
            for draw in [0u32, 1, 12345, 1 << 31, u32::MAX - 1, u32::MAX] {
                let exact = ((u128::from(draw) * n as u128) >> 32) as usize;
                let got = uniform_below(&mut Fixed(draw), n);
                assert_eq!(got, exact, "n = {n}, draw = {draw}");
                assert!(got < n, "n = {n}, draw = {draw}");
            }
        }
    }
}
