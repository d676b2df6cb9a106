//! Sparse online GPTD in the value-space (Kalman) form on a Cholesky-maintained dictionary.
//!
//! # Model
//! Each transition x → x′ with reward r is an observation r = V(x) − γV(x′) + N of a
//! Gaussian-process value function V ~ GP(0, k). Two noise models are offered
//! ([`NoiseModel`]): white noise (deterministic GPTD, Engel et al. 2003) and the coloured
//! noise of MC-GPTD (Engel et al. 2005), whose terminal-only episodes reduce exactly to GP
//! regression on discounted returns. A step into an absorbing terminal state (goal, obstacle)
//! has the row e_tᵀ: the terminal state is not a GP node. A time-out keeps its normal row and
//! simply ends the episode. Episodes are never linked.
//!
//! # Representation
//! The learner keeps a dictionary 𝒟 = {x̃_1 … x̃_m} chosen online by the approximate linear
//! dependence (ALD) test δ(x) = k(x,x) − k̃(x)ᵀK̃⁻¹k̃(x) > ν, the Cholesky factor L of the
//! dictionary Gram matrix K̃ = LLᵀ, and the posterior of the dictionary values ṽ:
//! mean μ̃ and covariance S̃ (plus the MC-GPTD gain ũ). Every observation row is projected on
//! the dictionary, so each update is one rank-1 Kalman step, with S̃ ← S̃ − qqᵀ/s. This form is
//! mathematically identical to Engel's (α̃, C̃, K̃⁻¹) recursions but stays accurate in `f32`
//! on workloads where the Engel form fails (errors far above 100 %, negative variances),
//! as long as the dictionary is well-conditioned. With ν small against k(x,x), `f32`
//! rounding breaks S̃'s definiteness (in `tests/precision_loss.rs`, ν ≈ 10⁻⁴·k(x,x) and
//! pivots of L spanning a ratio of 5·10⁻³, within 93 steps; the same stream in `f64` is
//! fine), and the learner then reports [`LearnError::PrecisionLoss`] (see
//! [`VARIANCE_SLACK`]) rather than answer with values outside the prior.
//!
//! Predictions: with l = L⁻¹k̃(x), δ = k(x,x) − lᵀl and a = L⁻ᵀl,
//! V̂(x) = aᵀμ̃ and P(x) = max(δ, 0) + aᵀS̃a. At a dictionary point P = S̃_ii.
//!
//! When the dictionary is full (m = M) the update takes the no-growth (projected) branch even
//! if the ALD test asks for growth; the result is the exact posterior of the projected model,
//! and [`LearnerStats::capacity_refusals`] counts how often it happened. A residual below the
//! rounding floor [`GROWTH_FLOOR`]·ε·k(x,x) never grows the dictionary either, whatever ν.
//!
//! # Failures
//! Every learning step validates all the quantities it is about to apply before its first
//! write, so a step that returns an error leaves the model exactly as it was, and a step that
//! returns `Ok` never leaves a NaN or an infinity in μ̃ or S̃, nor a dictionary variance far
//! below zero; a query never returns a variance outside [0, k(x,x)] beyond the slack.

use crate::error::{ConfigError, LearnError};
use crate::kernel::{ActionKernel, InputScaling, Kernel};
use crate::linalg::{
    self, backward_solve_transposed, dot, forward_solve, quadratic_form, row_start, symmetric_matvec,
    symmetric_rank1_downdate,
};
use crate::scalar::Real;
use crate::storage::{Buffers, BuffersMut, Storage};

/// The observation-noise model.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum NoiseModel {
    /// White noise N_t ~ 𝒩(0, σ²), independent across transitions (deterministic GPTD).
    Deterministic,
    /// Coloured noise N_t = ΔV(x_t) − γΔV(x_{t+1}) with Var ΔV = σ² (MC-GPTD), for
    /// stochastic transitions such as those of an ε-greedy behaviour policy.
    MonteCarlo,
}

/// Learner hyper-parameters.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LearnerConfig<T> {
    /// Discount factor γ ∈ [0, 1] (the paper uses 1).
    pub discount: T,
    /// Noise variance σ² > 0; also the main conditioning knob. In the deterministic model the
    /// innovation variance is s ≥ σ², so every gain 1/s is bounded by 1/σ²; MC-GPTD has no
    /// such bound (its s subtracts the carried-over γ²σ⁴/s term) and floors s at 10⁻⁶·σ².
    pub noise_variance: T,
    /// ALD threshold ν ≥ 0: a state joins the dictionary when its residual δ exceeds ν (and
    /// the rounding floor [`GROWTH_FLOOR`]·ε·k(x,x)).
    pub ald_threshold: T,
    /// White (deterministic GPTD) or coloured (MC-GPTD) noise.
    pub noise: NoiseModel,
}

impl<T: Real> LearnerConfig<T> {
    /// Checks every parameter's range.
    pub fn validate(&self) -> Result<(), ConfigError> {
        if !(self.discount.is_finite() && self.discount >= T::ZERO && self.discount <= T::ONE) {
            return Err(ConfigError::Discount);
        }
        if !(self.noise_variance.is_finite() && self.noise_variance > T::ZERO) {
            return Err(ConfigError::NoiseVariance);
        }
        // The Monte-Carlo update takes γ²σ⁴ (γ ≤ 1); an infinite one would turn the first
        // step's 0 innovation weight into NaN, and every step would fail.
        if self.noise == NoiseModel::MonteCarlo && !(self.noise_variance * self.noise_variance).is_finite() {
            return Err(ConfigError::NoiseVariance);
        }
        if !(self.ald_threshold.is_finite() && self.ald_threshold >= T::ZERO) {
            return Err(ConfigError::AldThreshold);
        }
        Ok(())
    }
}

/// What follows a state: another state, or an absorbing terminal state.
#[derive(Clone, Copy, Debug)]
pub enum Next<'a, T, const D: usize> {
    /// A non-terminal successor state (raw, unscaled). A time-out ends the episode after it
    /// with [`Learner::end_episode`].
    State(&'a [T; D]),
    /// An absorbing state of value zero (goal reached, obstacle hit); ends the episode.
    Terminal,
}

/// What the ALD test decided for an input.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Admission {
    /// The input joined the dictionary at this index.
    Added {
        /// Its dictionary index.
        index: usize,
    },
    /// The input is well approximated by the dictionary and was projected onto it.
    Projected,
    /// The ALD test asked for growth but the dictionary is full; the input was projected.
    CapacityFull,
    /// The successor was terminal: no test, no growth.
    Terminal,
}

/// Counters kept by a learner.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct LearnerStats {
    /// Episodes started.
    pub episodes: u64,
    /// Transitions observed.
    pub transitions: u64,
    /// Inputs added to the dictionary.
    pub additions: u64,
    /// Inputs the ALD test would have added but the full dictionary refused.
    pub capacity_refusals: u64,
    /// Numerical guards that fired: an innovation variance floored, a diagonal entry of S̃
    /// clamped at zero, or a growth refused only because δ was below the rounding floor
    /// [`GROWTH_FLOOR`]·ε·k(x,x). Zero in a healthy run.
    pub guard_activations: u64,
}

/// Posterior moments of the value at one input.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Posterior<T> {
    /// Posterior mean V̂(x).
    pub mean: T,
    /// Posterior variance P(x) ≥ 0.
    pub variance: T,
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum Episode<T> {
    Idle,
    Running {
        /// MC-GPTD innovation carried between steps (d).
        residual: T,
        /// MC-GPTD 1/s of the previous step (0 on the first step of an episode).
        inv_innovation: T,
    },
}

/// Growth also needs δ > `GROWTH_FLOOR`·ε·k(x,x), with ε the machine epsilon of the
/// learner's scalar type, whatever ν is.
///
/// Why: δ = k(x,x) − lᵀl is a difference of two numbers of size k(x,x), computed after a
/// triangular solve, so its rounding error is a modest multiple of ε·k(x,x). A residual below
/// that is rounding noise: a state already in the span of the dictionary (for example a
/// revisited state with ν = 0) would otherwise join it in `f32` with a pivot √δ made of
/// noise, and the factor would become nearly singular. 64 leaves a wide margin above the
/// rounding error of the dictionaries this crate targets (m ≤ a few hundred) and is far below
/// any useful ν (in `f32`, 64·ε ≈ 7.6e-6 relative to k(x,x); in `f64`, 1.4e-14). A refusal
/// that only this floor caused counts as a guard activation.
pub const GROWTH_FLOOR: f64 = 64.0;

/// How far, as a fraction of the prior variance k(x,x), a computed posterior variance may lie
/// outside [0, k(x,x)] before it counts as lost precision ([`LearnError::PrecisionLoss`],
/// [`crate::PredictError::PrecisionLoss`]); the same fraction of the largest dictionary
/// variance bounds how far below zero an update may drive a diagonal entry of S̃. Exact
/// arithmetic keeps both inside (conditioning never adds variance), so only rounding can
/// leave, and rounding of a healthy model stays far below 10⁻³: it is a screen for a broken
/// model, not an accuracy guarantee (an `f32` model can be inaccurate well inside it).
pub const VARIANCE_SLACK: f64 = 1e-3;

/// max(δ, 0) + `spread`, the posterior variance at a point of prior variance `self_k`,
/// clamped at zero; `Ok(None)` if it is outside [0, k(x,x)] by more than
/// [`VARIANCE_SLACK`]·k(x,x), `Err` if it is not finite. (Not clamped at k(x,x), so that a
/// healthy model's values are the unchecked computation's, bit for bit.)
pub(crate) fn posterior_variance<T: Real>(delta: T, spread: T, self_k: T) -> Result<Option<T>, ()> {
    let v = delta.max_of(T::ZERO) + spread;
    if !v.is_finite() {
        return Err(());
    }
    let slack = T::from_f64(VARIANCE_SLACK) * self_k;
    if v < -slack || v > self_k + slack {
        return Ok(None);
    }
    Ok(Some(v.max_of(T::ZERO)))
}

/// What the ALD test decided.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Decision {
    Grow,
    Project,
    /// δ > ν but below the rounding floor: projected, counted as a guard activation.
    BelowFloor,
    /// δ passes the test but the dictionary is full: projected, counted as a refusal.
    Full,
}

/// The ALD decision for a residual `delta` of an input with prior variance `self_k`.
///
/// An empty dictionary takes the first input with a positive prior variance whatever ν is
/// (as the recursions of Engel et al. start); an input with k(x,x) = 0 (the origin under a
/// homogeneous polynomial kernel) has δ = 0 and never joins.
fn decide<T: Real>(delta: T, self_k: T, nu: T, len: usize, capacity: usize) -> Decision {
    if len == 0 {
        return if delta > T::ZERO { Decision::Grow } else { Decision::Project };
    }
    let floor = T::from_f64(GROWTH_FLOOR) * T::EPSILON * self_k;
    // δ, ν and the floor are finite here ([`project`] rejects a non-finite δ).
    if delta <= nu {
        Decision::Project
    } else if delta <= floor {
        Decision::BelowFloor
    } else if len < capacity {
        Decision::Grow
    } else {
        Decision::Full
    }
}

/// A sparse online GPTD learner over states of dimension `D`.
///
/// `K` is the state kernel and `S` the owner of the buffers (for example [`crate::ArrayStorage`],
/// or `&mut` one that lives in a `static` of its own). [`Learner::new`] is a `const fn`, so a
/// learner can live in a `static`.
pub struct Learner<T: Real, K: Kernel<T>, S: Storage<T, D>, const D: usize> {
    kernel: K,
    action_kernel: Option<ActionKernel<T>>,
    config: LearnerConfig<T>,
    scaling: InputScaling<T, D>,
    storage: S,
    len: usize,
    episode: Episode<T>,
    weights_fresh: bool,
    row_valid: bool,
    /// An upper bound on every |S̃_ij| of the stored triangle, so that an update can prove
    /// before its first write that no entry of S̃ will overflow (see `prepare_update`).
    covariance_bound: T,
    scaled: [T; D],
    stats: LearnerStats,
    /// Set by the first [`LearnError::PrecisionLoss`] of a learning step; cleared by
    /// [`Learner::reset`].
    precision_lost: bool,
}

/// A scaled input together with its action tag (0 for state-value learners).
#[derive(Clone, Copy)]
pub(crate) struct Tagged<'a, T, const D: usize> {
    pub(crate) x: &'a [T; D],
    pub(crate) tag: u16,
}

/// Mutable views whose capacity covers the current dictionary, so that every `[..len]`
/// below is in bounds whatever the storage reports on other calls.
fn views_mut<T: Real, S: Storage<T, D>, const D: usize>(
    storage: &mut S,
    len: usize,
) -> Result<BuffersMut<'_, T, D>, LearnError> {
    let b = storage.buffers_mut().ok_or(LearnError::Storage)?;
    if len > b.capacity() { Err(LearnError::Storage) } else { Ok(b) }
}

/// Read-only counterpart of [`views_mut`].
fn views<T: Real, S: Storage<T, D>, const D: usize>(storage: &S, len: usize) -> Option<Buffers<'_, T, D>> {
    storage.buffers().filter(|b| len <= b.capacity())
}

/// The largest |v_i|, or `None` if some entry is NaN or infinite.
fn max_abs<T: Real>(v: &[T]) -> Option<T> {
    let mut max = T::ZERO;
    for x in v {
        if !x.is_finite() {
            return None;
        }
        max = max.max_of(x.abs());
    }
    Some(max)
}

/// Fills `kvec` with k̃(x), turns it into l = L⁻¹k̃ and `coeffs` into a = L⁻ᵀl; returns δ.
/// Writes only the scratch vectors `kvec` and `coeffs`.
fn project<T: Real, K: Kernel<T>, const D: usize>(
    kernel: &K,
    action_kernel: Option<ActionKernel<T>>,
    b: &mut BuffersMut<'_, T, D>,
    m: usize,
    input: Tagged<'_, T, D>,
    self_k: T,
) -> Result<T, LearnError> {
    for j in 0..m {
        let kx = kernel.eval(input.x, &b.dictionary[j]);
        b.kvec[j] = match action_kernel {
            Some(ak) => kx * ak.eval(input.tag, b.tags[j]),
            None => kx,
        };
    }
    forward_solve(&b.cholesky[..], m, &mut b.kvec[..]);
    let delta = self_k - dot(&b.kvec[..m], &b.kvec[..m]);
    b.coeffs[..m].copy_from_slice(&b.kvec[..m]);
    backward_solve_transposed(&b.cholesky[..], m, &mut b.coeffs[..]);
    if !delta.is_finite() || b.coeffs[..m].iter().any(|c| !c.is_finite()) {
        return Err(LearnError::NumericalFailure);
    }
    Ok(delta)
}

/// Writes the projected input (after [`project`]) as dictionary point m, with the conditional
/// prior of its value given the current posterior: mean aᵀμ̃, covariance S̃a, variance
/// aᵀS̃a + δ. Afterwards `coeffs` = e_m, the input's own coefficients, and `previous` is
/// zero-padded. Everything it writes lies beyond the first m entries (or in scratch vectors),
/// so the caller can undo it by keeping the old length. Returns the largest magnitude among
/// the new entries of S̃.
fn grow<T: Real, const D: usize>(
    b: &mut BuffersMut<'_, T, D>,
    m: usize,
    input: Tagged<'_, T, D>,
    delta: T,
    self_k: T,
) -> Result<T, LearnError> {
    // The caller decided with this capacity, but check again here, before the first index.
    if m >= b.capacity() {
        return Err(LearnError::Storage);
    }
    symmetric_matvec(b.covariance, m, b.coeffs, b.product);
    let spread = dot(&b.coeffs[..m], &b.product[..m]);
    let prior_var = spread + delta;
    let prior_mean = dot(&b.coeffs[..m], &b.mean[..m]);
    let prior_gain = dot(&b.coeffs[..m], &b.gain[..m]);
    let pivot = delta.sqrt();
    let cross = max_abs(&b.product[..m]);
    let finite = prior_var.is_finite() && prior_mean.is_finite() && prior_gain.is_finite() && pivot.is_finite();
    let (Some(cross), true, true) = (cross, finite, pivot > T::ZERO) else {
        return Err(LearnError::NumericalFailure);
    };
    // The new point's variance is a posterior variance like any other: it must fit its prior.
    if !matches!(posterior_variance(delta, spread, self_k), Ok(Some(_))) {
        return Err(LearnError::PrecisionLoss);
    }
    b.dictionary[m] = *input.x;
    b.tags[m] = input.tag;
    let start = row_start(m);
    b.cholesky[start..start + m].copy_from_slice(&b.kvec[..m]);
    b.cholesky[start + m] = pivot;
    b.covariance[start..start + m].copy_from_slice(&b.product[..m]);
    b.covariance[start + m] = prior_var;
    b.mean[m] = prior_mean;
    b.gain[m] = prior_gain;
    b.previous[m] = T::ZERO;
    for c in b.coeffs[..m].iter_mut() {
        *c = T::ZERO;
    }
    b.coeffs[m] = T::ONE;
    Ok(cross.max_of(prior_var.abs()))
}

/// A validated rank-1 update, ready to be written.
struct Update<T> {
    /// μ̃ ← μ̃ + step·g, with g the gain direction left in `product`.
    step: T,
    /// S̃ ← S̃ − g·gᵀ·inv_s.
    inv_s: T,
    /// The MC-GPTD innovation to carry to the next step.
    residual: T,
    /// The bound on |S̃_ij| after the update.
    covariance_bound: T,
    /// Guards that fired while computing it (innovation variance floored).
    guards: u64,
}

/// What [`prepare_update`] needs to know about the step and the learner.
struct Step<T> {
    reward: T,
    terminal: bool,
    residual: T,
    inv_innovation: T,
    covariance_bound: T,
}

/// Computes the rank-1 update of (μ̃, S̃) for the observation row in `row`, leaving the gain
/// direction in `product` (q = S̃h̃ deterministic, ũ_new = λũ + q MC-GPTD), and proves before
/// any write that the result is finite: every applied quantity, and each updated entry through
/// the bounds |μ̃_j + step·g_j| ≤ max|μ̃| + |step|·max|g| and
/// |S̃_ij − g_i·inv_s·g_j| ≤ bound + max|g|·inv_s·max|g| (floating-point rounding is
/// monotone, so a finite bound implies finite entries). Writes only the scratch `product`.
fn prepare_update<T: Real, const D: usize>(
    b: &mut BuffersMut<'_, T, D>,
    m: usize,
    config: &LearnerConfig<T>,
    step: Step<T>,
) -> Result<Update<T>, LearnError> {
    let gamma = config.discount;
    let sigma2 = config.noise_variance;
    let mut guards = 0u64;
    symmetric_matvec(b.covariance, m, b.row, b.product);
    let hq = dot(&b.row[..m], &b.product[..m]);
    let predicted = dot(&b.row[..m], &b.mean[..m]);
    let (s, innovation) = match config.noise {
        NoiseModel::Deterministic => {
            let mut s = sigma2 + hq;
            // s ≥ σ² exactly, because S̃ is positive semi-definite.
            if s < sigma2 {
                s = sigma2;
                guards += 1;
            }
            (s, step.reward - predicted)
        }
        NoiseModel::MonteCarlo => {
            let lambda = gamma * sigma2 * step.inv_innovation;
            let d = lambda * step.residual + step.reward - predicted;
            let uh = dot(&b.gain[..m], &b.row[..m]);
            let sigma2_next = if step.terminal { T::ZERO } else { sigma2 };
            let mut s = sigma2 + gamma * gamma * sigma2_next - gamma * gamma * sigma2 * sigma2 * step.inv_innovation
                + hq
                + (lambda + lambda) * uh;
            let floor = sigma2 * T::from_f64(1e-6);
            if s < floor {
                s = floor;
                guards += 1;
            }
            if !lambda.is_finite() {
                return Err(LearnError::NumericalFailure);
            }
            for j in 0..m {
                b.product[j] = lambda * b.gain[j] + b.product[j];
            }
            (s, d)
        }
    };
    let step_size = innovation / s;
    let inv_s = T::ONE / s;
    let (Some(max_g), Some(max_mean)) = (max_abs(&b.product[..m]), max_abs(&b.mean[..m])) else {
        return Err(LearnError::NumericalFailure);
    };
    let shift = step_size.abs() * max_g;
    let spread = max_g * inv_s * max_g;
    let mut bound = step.covariance_bound + spread;
    if !bound.is_finite() && spread.is_finite() {
        // The running bound only grows; before giving up, replace it by the exact maximum.
        let exact = max_abs(&b.covariance[..row_start(m)]).ok_or(LearnError::NumericalFailure)?;
        bound = exact + spread;
    }
    let finite =
        [s, innovation, step_size, inv_s, shift, max_mean + shift, spread, bound].iter().all(|v| v.is_finite());
    if !finite {
        return Err(LearnError::NumericalFailure);
    }
    // The downdate keeps S̃ positive semi-definite in exact arithmetic, so a diagonal entry
    // may go below zero by rounding only (the downdate clamps those); one driven further
    // down, against the largest variance, means S̃ has lost its definiteness. O(m).
    let (mut largest, mut lowest) = (T::ZERO, T::ZERO);
    let mut diagonal_at = 0; // S̃_ii's index in the packed triangle: row_start(i) + i
    for (i, &g) in b.product[..m].iter().enumerate() {
        let s_ii = b.covariance[diagonal_at];
        let updated = s_ii - (g * inv_s) * g;
        largest = largest.max_of(s_ii);
        if updated < lowest {
            lowest = updated;
        }
        diagonal_at += i + 2;
    }
    if lowest < -(T::from_f64(VARIANCE_SLACK) * largest) {
        return Err(LearnError::PrecisionLoss);
    }
    Ok(Update { step: step_size, inv_s, residual: innovation, covariance_bound: bound, guards })
}

impl<T: Real, K: Kernel<T>, S: Storage<T, D>, const D: usize> Learner<T, K, S, D> {
    /// A learner with an empty dictionary and identity input scaling.
    ///
    /// The configuration is validated when the first episode starts (see
    /// [`LearnerConfig::validate`] to check it earlier). The contents of `storage` do not
    /// matter.
    ///
    /// `storage` is moved in: fine in a `const` or `static` initialiser, or for a small
    /// capacity. At run time with a large [`crate::ArrayStorage`] (115 456 bytes in `f32` for
    /// d = 88, M = 128) pass `&mut` storage that lives in a `static` instead, as `firmware/src/learn.rs`
    /// does, so that no buffer is copied on the stack.
    pub const fn new(kernel: K, config: LearnerConfig<T>, storage: S) -> Self {
        Learner {
            kernel,
            action_kernel: None,
            config,
            scaling: InputScaling::identity(),
            storage,
            len: 0,
            episode: Episode::Idle,
            weights_fresh: false,
            row_valid: false,
            covariance_bound: T::ZERO,
            scaled: [T::ZERO; D],
            stats: LearnerStats {
                episodes: 0,
                transitions: 0,
                additions: 0,
                capacity_refusals: 0,
                guard_activations: 0,
            },
            precision_lost: false,
        }
    }

    /// The same learner with a fixed input scaling (builder form of [`Learner::set_scaling`]).
    #[deprecated(
        since = "0.1.0",
        note = "moves the whole learner, buffers included, by value (a stack copy of M×M data with \
                `ArrayStorage`); call `set_scaling(&mut self, ..)` on the learner in place"
    )]
    pub fn with_scaling(mut self, scaling: InputScaling<T, D>) -> Result<Self, ConfigError> {
        self.set_scaling(scaling)?;
        Ok(self)
    }

    /// Sets the input scaling. Only allowed while the dictionary is empty, because the
    /// dictionary holds scaled inputs.
    pub fn set_scaling(&mut self, scaling: InputScaling<T, D>) -> Result<(), ConfigError> {
        scaling.validate()?;
        if self.len != 0 {
            return Err(ConfigError::Scaling);
        }
        self.scaling = scaling;
        Ok(())
    }

    /// Empties the dictionary and clears the counters, in place: the kernel, configuration,
    /// input scaling and storage stay. No buffer is rewritten (the learner never reads an entry
    /// it has not written since), so this is O(1) whatever the capacity.
    pub fn reset(&mut self) {
        self.len = 0;
        self.episode = Episode::Idle;
        self.weights_fresh = false;
        self.row_valid = false;
        self.covariance_bound = T::ZERO;
        self.stats = LearnerStats::default();
        self.precision_lost = false;
    }

    pub(crate) const fn with_action_kernel(mut self, action_kernel: ActionKernel<T>) -> Self {
        self.action_kernel = Some(action_kernel);
        self
    }

    /// The hyper-parameters.
    pub fn config(&self) -> &LearnerConfig<T> {
        &self.config
    }

    /// The state kernel.
    pub fn kernel(&self) -> &K {
        &self.kernel
    }

    /// The action kernel (GPSARSA learners only).
    pub fn action_kernel(&self) -> Option<&ActionKernel<T>> {
        self.action_kernel.as_ref()
    }

    /// The input scaling.
    pub fn scaling(&self) -> &InputScaling<T, D> {
        &self.scaling
    }

    /// Current dictionary size m.
    pub fn len(&self) -> usize {
        self.len
    }

    /// True while the dictionary is empty.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// The dictionary capacity M, as reported by the storage's read-only views (0 if the
    /// storage is inconsistent). Growth uses the capacity of the mutable views it obtains.
    pub fn capacity(&self) -> usize {
        self.storage.buffers().map_or(0, |b| b.capacity())
    }

    /// True while an episode is running.
    pub fn in_episode(&self) -> bool {
        matches!(self.episode, Episode::Running { .. })
    }

    /// Counters (episodes, transitions, growth, capacity refusals, guards).
    pub fn stats(&self) -> LearnerStats {
        self.stats
    }

    fn bufs(&self) -> Result<Buffers<'_, T, D>, LearnError> {
        views(&self.storage, self.len).ok_or(LearnError::Storage)
    }

    /// Dictionary point `i`, in scaled coordinates.
    pub fn dictionary_point(&self, i: usize) -> Option<&[T; D]> {
        if i >= self.len {
            return None;
        }
        views(&self.storage, self.len).and_then(|b| b.dictionary.get(i))
    }

    /// Action tag of dictionary point `i` (0 for state-value learners).
    pub fn dictionary_action(&self, i: usize) -> Option<u16> {
        if i >= self.len {
            return None;
        }
        views(&self.storage, self.len).and_then(|b| b.tags.get(i).copied())
    }

    /// Posterior mean μ̃_i of the value at dictionary point `i`.
    pub fn dictionary_mean(&self, i: usize) -> Option<T> {
        if i >= self.len {
            return None;
        }
        views(&self.storage, self.len).and_then(|b| b.mean.get(i).copied())
    }

    /// Posterior covariance S̃_ij of the values at dictionary points `i` and `j`.
    pub fn dictionary_covariance(&self, i: usize, j: usize) -> Option<T> {
        if i >= self.len || j >= self.len {
            return None;
        }
        let (r, c) = if j <= i { (i, j) } else { (j, i) };
        views(&self.storage, self.len).and_then(|b| b.covariance.get(row_start(r) + c).copied())
    }

    /// Posterior variance at dictionary point `i`, P(x̃_i) = S̃_ii: O(1), no kernel evaluation.
    /// This is what the active-learning start-state selection reads.
    pub fn dictionary_variance(&self, i: usize) -> Option<T> {
        self.dictionary_covariance(i, i)
    }

    /// Entry (i, j), j ≤ i, of the Cholesky factor L of the dictionary Gram matrix.
    pub fn cholesky_entry(&self, i: usize, j: usize) -> Option<T> {
        if i >= self.len || j > i {
            return None;
        }
        views(&self.storage, self.len).and_then(|b| b.cholesky.get(row_start(i) + j).copied())
    }

    /// The observation row h̃ (length [`Learner::len`]) used by the most recent update:
    /// a_{t−1} − γa_t, or a_{t−1} for a terminal step, zero-padded to the dictionary size at
    /// the time. With these rows, the learner's posterior equals the batch posterior of the
    /// projected model (useful for testing). `None` before the first update, after any call
    /// to [`Learner::start_episode`] (which may grow the dictionary) and after a failed
    /// [`Learner::observe`].
    pub fn last_observation_row(&mut self) -> Option<&[T]> {
        if !self.row_valid {
            return None;
        }
        let len = self.len;
        views_mut(&mut self.storage, len).ok().and_then(|b| b.row.get(..len))
    }

    /// k(x, x′) between two tagged inputs.
    #[inline]
    fn pair_kernel(&self, x: &[T; D], tx: u16, y: &[T; D], ty: u16) -> T {
        let kx = self.kernel.eval(x, y);
        match self.action_kernel {
            Some(ak) => kx * ak.eval(tx, ty),
            None => kx,
        }
    }

    /// k(x, x) of a scaled input: finite and ≥ 0, or a numerical failure (an overflowing
    /// kernel, for example unscaled inputs under a high-degree polynomial).
    fn prior_variance(&self, x: &[T; D], tag: u16) -> Result<T, LearnError> {
        let self_k = self.pair_kernel(x, tag, x, tag);
        if self_k.is_finite() && self_k >= T::ZERO { Ok(self_k) } else { Err(LearnError::NumericalFailure) }
    }

    fn scale(&mut self, x: &[T; D]) -> Result<(), LearnError> {
        let mut scaled = [T::ZERO; D];
        if !self.scaling.apply(x, &mut scaled) {
            return Err(LearnError::NonFiniteInput);
        }
        self.scaled = scaled;
        Ok(())
    }

    /// Whether a learning step has reported [`LearnError::PrecisionLoss`] since the learner
    /// was made or [`Learner::reset`]; while it has, every learning step, query and freeze
    /// refuses. The inspection accessors ([`Learner::stats`], [`Learner::len`],
    /// `dictionary_*`, [`Learner::cholesky_entry`]) answer regardless. A query that reports
    /// it does not set it (see [`LearnError::PrecisionLoss`]).
    pub fn precision_lost(&self) -> bool {
        self.precision_lost
    }

    /// Records a [`LearnError::PrecisionLoss`] of a learning step: the first one makes the
    /// learner refuse from then on, since it shows S̃ as a whole, not one answer, to be broken.
    fn note<R>(&mut self, outcome: Result<R, LearnError>) -> Result<R, LearnError> {
        if outcome.as_ref().err() == Some(&LearnError::PrecisionLoss) {
            self.precision_lost = true;
        }
        outcome
    }

    /// The latch's refusal, first thing in every learning step, query and weight refresh.
    fn unless_latched(&self) -> Result<(), LearnError> {
        if self.precision_lost { Err(LearnError::PrecisionLoss) } else { Ok(()) }
    }

    fn validate(&self) -> Result<(), LearnError> {
        self.unless_latched()?;
        self.config.validate()?;
        self.kernel.validate()?;
        if let Some(ak) = &self.action_kernel {
            ak.validate()?;
        }
        self.scaling.validate()?;
        Ok(())
    }

    /// Starts an episode at state `x0` (raw). A running episode is ended first as a time-out.
    ///
    /// On an error the learner is unchanged (a running episode keeps running).
    pub fn start_episode(&mut self, x0: &[T; D]) -> Result<Admission, LearnError> {
        if self.action_kernel.is_some() {
            return Err(LearnError::InvalidAction);
        }
        self.start_episode_tagged(x0, 0)
    }

    pub(crate) fn start_episode_tagged(&mut self, x0: &[T; D], tag: u16) -> Result<Admission, LearnError> {
        let outcome = self.try_start_episode(x0, tag);
        self.note(outcome)
    }

    fn try_start_episode(&mut self, x0: &[T; D], tag: u16) -> Result<Admission, LearnError> {
        // The row of the last update may no longer match the dictionary size after this call.
        self.row_valid = false;
        self.validate()?;
        self.scale(x0)?;
        let x = self.scaled;
        let input = Tagged { x: &x, tag };
        let self_k = self.prior_variance(&x, tag)?;
        let len = self.len;
        let nu = self.config.ald_threshold;
        let (kernel, action_kernel) = (self.kernel, self.action_kernel);
        let mut b = views_mut(&mut self.storage, len)?;
        // Every check comes before the first write to the first `len` entries: growth writes
        // beyond them, and only the copies below (after the last fallible call) touch them.
        let delta = project(&kernel, action_kernel, &mut b, len, input, self_k)?;
        let decision = decide(delta, self_k, nu, len, b.capacity());
        let grown = if decision == Decision::Grow { Some(grow(&mut b, len, input, delta, self_k)?) } else { None };
        let m = if grown.is_some() { len + 1 } else { len };
        // Episodes are never linked: the carried-over coefficients are those of x0 alone, and
        // the MC-GPTD gain starts at zero.
        b.previous[..m].copy_from_slice(&b.coeffs[..m]);
        for g in b.gain[..m].iter_mut() {
            *g = T::ZERO;
        }
        let admission = match decision {
            Decision::Grow => {
                self.stats.additions += 1;
                Admission::Added { index: len }
            }
            Decision::Full => {
                self.stats.capacity_refusals += 1;
                Admission::CapacityFull
            }
            Decision::BelowFloor => {
                self.stats.guard_activations += 1;
                Admission::Projected
            }
            Decision::Project => Admission::Projected,
        };
        if let Some(bound) = grown {
            self.len = m;
            self.covariance_bound = self.covariance_bound.max_of(bound);
            self.weights_fresh = false;
        }
        self.episode = Episode::Running { residual: T::ZERO, inv_innovation: T::ZERO };
        self.stats.episodes += 1;
        Ok(admission)
    }

    /// Ends the running episode without a terminal state (a time-out): the last state keeps
    /// its ordinary observation row and no absorbing row is added. Idempotent.
    pub fn end_episode(&mut self) {
        self.episode = Episode::Idle;
    }

    /// Observes the reward `reward` of the transition from the previous state to `next`.
    ///
    /// On an error the learner's model and episode are unchanged (see
    /// [`LearnError::NumericalFailure`]); only [`Learner::last_observation_row`] is cleared.
    pub fn observe(&mut self, reward: T, next: Next<'_, T, D>) -> Result<Admission, LearnError> {
        if self.action_kernel.is_some() {
            return Err(LearnError::InvalidAction);
        }
        match next {
            Next::State(x) => self.observe_tagged(reward, Some((x, 0))),
            Next::Terminal => self.observe_tagged(reward, None),
        }
    }

    pub(crate) fn observe_tagged(&mut self, reward: T, next: Option<(&[T; D], u16)>) -> Result<Admission, LearnError> {
        let outcome = self.try_observe(reward, next);
        // On success the row is the one just used; on failure it may hold a half-built row.
        self.row_valid = outcome.is_ok();
        self.note(outcome)
    }

    fn try_observe(&mut self, reward: T, next: Option<(&[T; D], u16)>) -> Result<Admission, LearnError> {
        self.unless_latched()?;
        let Episode::Running { residual, inv_innovation } = self.episode else {
            return Err(LearnError::NoActiveEpisode);
        };
        if !reward.is_finite() {
            return Err(LearnError::NonFiniteInput);
        }
        let input = match next {
            Some((raw, tag)) => {
                self.scale(raw)?;
                let x = self.scaled;
                Some((x, tag, self.prior_variance(&x, tag)?))
            }
            None => None,
        };
        let gamma = self.config.discount;
        let nu = self.config.ald_threshold;
        let config = self.config;
        let len = self.len;
        let (kernel, action_kernel) = (self.kernel, self.action_kernel);
        let mut b = views_mut(&mut self.storage, len)?;

        // Build the row; growth writes only beyond the first `len` entries.
        let (decision, grown) = match &input {
            Some((x, tag, self_k)) => {
                let input = Tagged { x, tag: *tag };
                let delta = project(&kernel, action_kernel, &mut b, len, input, *self_k)?;
                let decision = decide(delta, *self_k, nu, len, b.capacity());
                let grown =
                    if decision == Decision::Grow { Some(grow(&mut b, len, input, delta, *self_k)?) } else { None };
                let m = if grown.is_some() { len + 1 } else { len };
                for j in 0..m {
                    b.row[j] = b.previous[j] - gamma * b.coeffs[j];
                }
                (Some(decision), grown)
            }
            None => {
                b.row[..len].copy_from_slice(&b.previous[..len]);
                (None, None)
            }
        };
        let m = if grown.is_some() { len + 1 } else { len };
        let terminal = input.is_none();
        let bound = grown.map_or(self.covariance_bound, |g| self.covariance_bound.max_of(g));
        let step = Step { reward, terminal, residual, inv_innovation, covariance_bound: bound };
        let update = prepare_update(&mut b, m, &config, step)?;

        // Commit: nothing below can fail.
        if config.noise == NoiseModel::MonteCarlo {
            b.gain[..m].copy_from_slice(&b.product[..m]);
        }
        // `product` holds the gain direction: q (deterministic) or ũ (MC-GPTD).
        linalg::axpy(update.step, &b.product[..m], &mut b.mean[..m]);
        let clamped = symmetric_rank1_downdate(b.covariance, m, b.product, update.inv_s) as u64;
        if !terminal {
            b.previous[..m].copy_from_slice(&b.coeffs[..m]);
        }
        self.len = m;
        self.covariance_bound = update.covariance_bound;
        self.weights_fresh = false;
        self.episode = if terminal {
            Episode::Idle
        } else {
            Episode::Running { residual: update.residual, inv_innovation: update.inv_s }
        };
        self.stats.transitions += 1;
        self.stats.guard_activations += update.guards + clamped;
        Ok(match decision {
            None => Admission::Terminal,
            Some(Decision::Grow) => {
                self.stats.additions += 1;
                Admission::Added { index: len }
            }
            Some(Decision::Full) => {
                self.stats.capacity_refusals += 1;
                Admission::CapacityFull
            }
            Some(Decision::BelowFloor) => {
                self.stats.guard_activations += 1;
                Admission::Projected
            }
            Some(Decision::Project) => Admission::Projected,
        })
    }

    fn posterior_tagged(&mut self, raw: &[T; D], tag: u16, with_variance: bool) -> Result<Posterior<T>, LearnError> {
        self.validate()?;
        self.scale(raw)?;
        let x = self.scaled;
        let self_k = self.prior_variance(&x, tag)?;
        let m = self.len;
        if m == 0 {
            return Ok(Posterior { mean: T::ZERO, variance: if with_variance { self_k } else { T::ZERO } });
        }
        let (kernel, action_kernel) = (self.kernel, self.action_kernel);
        let mut b = views_mut(&mut self.storage, m)?;
        let delta = project(&kernel, action_kernel, &mut b, m, Tagged { x: &x, tag }, self_k)?;
        let mean = dot(&b.coeffs[..m], &b.mean[..m]);
        if !mean.is_finite() {
            return Err(LearnError::NumericalFailure);
        }
        let variance = if with_variance {
            let spread = quadratic_form(&b.covariance[..], m, &b.coeffs[..]);
            match posterior_variance(delta, spread, self_k) {
                Ok(Some(v)) => v,
                // This answer lost its precision (a large a = L⁻ᵀl amplifies the rounding of
                // S̃), which does not show S̃ itself broken: refused, but not latched.
                Ok(None) => return Err(LearnError::PrecisionLoss),
                Err(()) => return Err(LearnError::NumericalFailure),
            }
        } else {
            T::ZERO
        };
        Ok(Posterior { mean, variance })
    }

    /// Posterior mean and variance of the value at raw state `x`. Cost: m kernel evaluations
    /// and about 1.5·m² multiply-adds (two triangular solves and a quadratic form).
    pub fn posterior(&mut self, x: &[T; D]) -> Result<Posterior<T>, LearnError> {
        if self.action_kernel.is_some() {
            return Err(LearnError::InvalidAction);
        }
        self.posterior_tagged(x, 0, true)
    }

    /// Posterior mean V̂(x) through the dictionary projection (accurate in `f32`); about m²
    /// multiply-adds beyond the kernel vector. See [`Learner::value_by_weights`] for the fast path.
    pub fn value(&mut self, x: &[T; D]) -> Result<T, LearnError> {
        if self.action_kernel.is_some() {
            return Err(LearnError::InvalidAction);
        }
        self.posterior_tagged(x, 0, false).map(|p| p.mean)
    }

    pub(crate) fn posterior_of(
        &mut self,
        x: &[T; D],
        tag: u16,
        with_variance: bool,
    ) -> Result<Posterior<T>, LearnError> {
        self.posterior_tagged(x, tag, with_variance)
    }

    /// Recomputes the weights α̃ = K̃⁻¹μ̃ (two triangular solves) if an update or a growth
    /// made them stale.
    pub fn refresh_weights(&mut self) -> Result<(), LearnError> {
        self.unless_latched()?;
        if self.weights_fresh {
            return Ok(());
        }
        let m = self.len;
        let b = views_mut(&mut self.storage, m)?;
        b.weights[..m].copy_from_slice(&b.mean[..m]);
        forward_solve(&b.cholesky[..], m, &mut b.weights[..]);
        backward_solve_transposed(&b.cholesky[..], m, &mut b.weights[..]);
        // α̃ carries the conditioning of K̃ and can overflow where μ̃ does not (in f32).
        if b.weights[..m].iter().any(|w| !w.is_finite()) {
            return Err(LearnError::NumericalFailure);
        }
        self.weights_fresh = true;
        Ok(())
    }

    /// The weights α̃ = K̃⁻¹μ̃ (refreshed if stale), so that V̂(x) = Σ_i α̃_i k(x̃_i, x).
    pub fn weights(&mut self) -> Result<&[T], LearnError> {
        self.refresh_weights()?;
        let m = self.len;
        Ok(&self.bufs()?.weights[..m])
    }

    /// V̂(x) = k̃(x)ᵀα̃ with cached weights: m kernel evaluations only. In `f64` this is the
    /// fast path for action selection; in `f32` prefer [`Learner::value`], because α̃ carries the
    /// conditioning of K̃.
    pub fn value_by_weights(&mut self, x: &[T; D]) -> Result<T, LearnError> {
        if self.action_kernel.is_some() {
            return Err(LearnError::InvalidAction);
        }
        self.value_by_weights_tagged(x, 0)
    }

    pub(crate) fn value_by_weights_tagged(&mut self, raw: &[T; D], tag: u16) -> Result<T, LearnError> {
        self.validate()?;
        self.refresh_weights()?;
        self.scale(raw)?;
        let x = self.scaled;
        let m = self.len;
        let kernel = self.kernel;
        let action_kernel = self.action_kernel;
        let b = self.bufs()?;
        let mut acc = T::ZERO;
        for j in 0..m {
            let mut k = kernel.eval(&x, &b.dictionary[j]);
            if let Some(ak) = action_kernel {
                k *= ak.eval(tag, b.tags[j]);
            }
            acc += b.weights[j] * k;
        }
        if acc.is_finite() { Ok(acc) } else { Err(LearnError::NumericalFailure) }
    }

    /// The read-only views for freezing, with their capacity checked against the dictionary.
    pub(crate) fn buffers_for_freeze(&self) -> Option<Buffers<'_, T, D>> {
        views(&self.storage, self.len)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::storage::VECTOR_COUNT;

    #[test]
    fn posterior_variance_allows_the_slack_around_the_prior_and_clamps_at_zero() {
        // Inside [−slack, k + slack], slack = VARIANCE_SLACK·k: accepted, a negative value as zero.
        assert_eq!(posterior_variance(0.0f64, -5e-4, 1.0), Ok(Some(0.0)));
        assert_eq!(posterior_variance(0.0f64, 1.0005, 1.0), Ok(Some(1.0005)));
        // The slack is relative to k(x,x): 2e-3 below zero or above k is rounding at k = 4.
        assert_eq!(posterior_variance(0.0f64, -2e-3, 4.0), Ok(Some(0.0)));
        assert_eq!(posterior_variance(0.0f64, 4.002, 4.0), Ok(Some(4.002)));
        // A negative δ is rounding of zero: it neither adds to nor takes from the spread.
        assert_eq!(posterior_variance(-0.5f64, 0.25, 1.0), Ok(Some(0.25)));
        assert_eq!(posterior_variance(0.5f64, 0.25, 1.0), Ok(Some(0.75)));
        // Beyond the slack on either side the precision is lost.
        assert_eq!(posterior_variance(0.0f64, -2e-3, 1.0), Ok(None));
        assert_eq!(posterior_variance(0.0f64, 1.002, 1.0), Ok(None));
        assert_eq!(posterior_variance(0.0f64, f64::NAN, 1.0), Err(()));
        assert_eq!(posterior_variance(0.0f64, f64::INFINITY, 1.0), Err(()));
    }

    #[test]
    fn a_residual_equal_to_the_ald_threshold_is_projected() {
        // The docs say growth needs δ > ν.
        assert_eq!(decide(0.5f64, 1.0, 0.5, 1, 4), Decision::Project);
        assert_eq!(decide(f64::from_bits(0.5f64.to_bits() + 1), 1.0, 0.5, 1, 4), Decision::Grow);
        // With ν = 0, a state in the span of the dictionary (δ = 0) is projected.
        assert_eq!(decide(0.0f64, 1.0, 0.0, 1, 4), Decision::Project);
    }

    #[test]
    fn growth_needs_a_residual_above_64_epsilon_of_the_prior_variance() {
        let eps = f32::EPSILON;
        for k in [1.0f32, 1e4] {
            assert_eq!(decide(63.0 * eps * k, k, 0.0, 1, 4), Decision::BelowFloor, "k = {k}");
            assert_eq!(decide(64.0 * eps * k, k, 0.0, 1, 4), Decision::BelowFloor, "k = {k}");
            assert_eq!(decide(65.0 * eps * k, k, 0.0, 1, 4), Decision::Grow, "k = {k}");
            assert_eq!(decide(65.0 * eps * k, k, 0.0, 4, 4), Decision::Full, "k = {k}");
        }
        // A refusal that ν alone explains is no guard activation.
        assert_eq!(decide(30.0 * eps, 1.0, 50.0 * eps, 1, 4), Decision::Project);
        // The first point needs no more than a positive prior variance.
        assert_eq!(decide(eps, 1.0, 0.0, 0, 4), Decision::Grow);
        assert_eq!(decide(0.0f32, 0.0, 0.0, 0, 4), Decision::Project);
    }

    /// `prepare_update` for one MC-GPTD step on a one-point dictionary with S̃ = [1], μ̃ = 0,
    /// ũ = 0 and a zero row, so that s = σ² + γ²σ² − γ²σ⁴·(1/s_prev) exactly (γ = σ² = 1).
    fn monte_carlo_step(inv_innovation: f64) -> Result<Update<f64>, LearnError> {
        let (mut dictionary, mut tags) = ([[0.0f64; 1]; 1], [0u16; 1]);
        let (mut cholesky, mut covariance) = ([1.0f64], [1.0f64]);
        let mut vectors = [[0.0f64; 1]; VECTOR_COUNT];
        let [mean, gain, previous, weights, row, kvec, coeffs, product] = &mut vectors;
        let vectors = [mean, gain, previous, weights, row, kvec, coeffs, product].map(|v| &mut v[..]);
        let mut b = BuffersMut::new(1, &mut dictionary, &mut tags, &mut cholesky, &mut covariance, vectors).unwrap();
        let config =
            LearnerConfig { discount: 1.0, noise_variance: 1.0, ald_threshold: 0.0, noise: NoiseModel::MonteCarlo };
        let step = Step { reward: 0.0, terminal: false, residual: 0.0, inv_innovation, covariance_bound: 1.0 };
        prepare_update(&mut b, 1, &config, step)
    }

    #[test]
    fn the_monte_carlo_innovation_variance_is_floored_and_counted() {
        // s = 1 + 1 − 2 = 0: floored at 1e-6·σ², one guard.
        let Ok(floored) = monte_carlo_step(2.0) else { panic!("a floored step is still an update") };
        assert_eq!((floored.inv_s, floored.guards), (1.0 / 1e-6, 1));
        // s = 1 + 1 − 1.5 = 0.5, well above the floor: no guard.
        let Ok(healthy) = monte_carlo_step(1.5) else { panic!("a healthy step is an update") };
        assert_eq!((healthy.inv_s, healthy.guards), (2.0, 0));
    }
}
