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
//! mathematically identical to Engel's (α̃, C̃, K̃⁻¹) recursions but stays accurate in `f32`,
//! where the Engel form fails (errors far above 100 %, negative variances).
//!
//! Predictions: with l = L⁻¹k̃(x), δ = k(x,x) − lᵀl and a = L⁻ᵀl,
//! V̂(x) = aᵀμ̃ and P(x) = max(δ, 0) + aᵀS̃a. At a dictionary point P = S̃_ii.
//!
//! When the dictionary is full (m = M) the update takes the no-growth (projected) branch even
//! if the ALD test asks for growth; the result is the exact posterior of the projected model,
//! and [`LearnerStats::capacity_refusals`] counts how often it happened.

use crate::error::{ConfigError, LearnError};
use crate::kernel::{ActionKernel, InputScaling, Kernel};
use crate::linalg::{
    self, backward_solve_transposed, dot, forward_solve, quadratic_form, row_start, symmetric_matvec,
    symmetric_rank1_downdate,
};
use crate::scalar::Real;
use crate::storage::{Buffers, Storage};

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
    /// Noise variance σ² > 0; also the main conditioning knob (every gain is bounded by 1/σ²).
    pub noise_variance: T,
    /// ALD threshold ν ≥ 0: a state joins the dictionary when its residual δ exceeds ν.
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
    /// Numerical guards that fired: an innovation variance floored, or a diagonal entry of
    /// S̃ clamped at zero. Zero in a healthy run.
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

/// A sparse online GPTD learner over states of dimension `D`.
///
/// `K` is the state kernel and `S` the owner of the buffers (for example [`crate::ArrayStorage`]).
/// [`Learner::new`] is a `const fn`, so a learner can live in a `static`.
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
    scaled: [T; D],
    stats: LearnerStats,
}

/// A scaled input together with its action tag (0 for state-value learners).
#[derive(Clone, Copy)]
pub(crate) struct Tagged<'a, T, const D: usize> {
    pub(crate) x: &'a [T; D],
    pub(crate) tag: u16,
}

impl<T: Real, K: Kernel<T>, S: Storage<T, D>, const D: usize> Learner<T, K, S, D> {
    /// A learner with an empty dictionary and identity input scaling.
    ///
    /// The configuration is validated when the first episode starts (see
    /// [`LearnerConfig::validate`] to check it earlier). `storage` must be zero-filled.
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
            scaled: [T::ZERO; D],
            stats: LearnerStats {
                episodes: 0,
                transitions: 0,
                additions: 0,
                capacity_refusals: 0,
                guard_activations: 0,
            },
        }
    }

    /// The same learner with a fixed input scaling (builder form of [`Learner::set_scaling`]).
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

    /// The dictionary capacity M (0 if the storage is inconsistent).
    pub fn capacity(&self) -> usize {
        self.storage.buffers().map_or(0, |b| b.tags.len())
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
        self.storage.buffers().ok_or(LearnError::Storage)
    }

    /// Dictionary point `i`, in scaled coordinates.
    pub fn dictionary_point(&self, i: usize) -> Option<&[T; D]> {
        if i >= self.len {
            return None;
        }
        self.storage.buffers().map(|b| &b.dictionary[i])
    }

    /// Action tag of dictionary point `i` (0 for state-value learners).
    pub fn dictionary_action(&self, i: usize) -> Option<u16> {
        if i >= self.len {
            return None;
        }
        self.storage.buffers().map(|b| b.tags[i])
    }

    /// Posterior mean μ̃_i of the value at dictionary point `i`.
    pub fn dictionary_mean(&self, i: usize) -> Option<T> {
        if i >= self.len {
            return None;
        }
        self.storage.buffers().map(|b| b.mean[i])
    }

    /// Posterior covariance S̃_ij of the values at dictionary points `i` and `j`.
    pub fn dictionary_covariance(&self, i: usize, j: usize) -> Option<T> {
        if i >= self.len || j >= self.len {
            return None;
        }
        let (r, c) = if j <= i { (i, j) } else { (j, i) };
        self.storage.buffers().map(|b| b.covariance[row_start(r) + c])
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
        self.storage.buffers().map(|b| b.cholesky[row_start(i) + j])
    }

    /// The observation row h̃ (length [`Learner::len`]) used by the most recent update:
    /// a_{t−1} − γa_t, or a_{t−1} for a terminal step, zero-padded to the dictionary size at
    /// the time. With these rows, the learner's posterior equals the batch posterior of the
    /// projected model (useful for testing). `None` before the first update.
    pub fn last_observation_row(&mut self) -> Option<&[T]> {
        if !self.row_valid {
            return None;
        }
        let len = self.len;
        self.storage.buffers_mut().map(|b| &b.row[..len])
    }

    /// k(x, x′) between two raw-or-scaled-consistent tagged inputs.
    #[inline]
    fn pair_kernel(&self, x: &[T; D], tx: u16, y: &[T; D], ty: u16) -> T {
        let kx = self.kernel.eval(x, y);
        match self.action_kernel {
            Some(ak) => kx * ak.eval(tx, ty),
            None => kx,
        }
    }

    fn scale(&mut self, x: &[T; D]) -> Result<(), LearnError> {
        let mut scaled = [T::ZERO; D];
        if !self.scaling.apply(x, &mut scaled) {
            return Err(LearnError::NonFiniteInput);
        }
        self.scaled = scaled;
        Ok(())
    }

    fn validate(&self) -> Result<(), LearnError> {
        self.config.validate()?;
        self.kernel.validate()?;
        if let Some(ak) = &self.action_kernel {
            ak.validate()?;
        }
        self.scaling.validate()?;
        Ok(())
    }

    /// Starts an episode at state `x0` (raw). A running episode is ended first as a time-out.
    pub fn start_episode(&mut self, x0: &[T; D]) -> Result<Admission, LearnError> {
        if self.action_kernel.is_some() {
            return Err(LearnError::InvalidAction);
        }
        self.start_episode_tagged(x0, 0)
    }

    pub(crate) fn start_episode_tagged(&mut self, x0: &[T; D], tag: u16) -> Result<Admission, LearnError> {
        self.validate()?;
        self.scale(x0)?;
        self.episode = Episode::Idle;
        let x = self.scaled;
        let input = Tagged { x: &x, tag };
        let len = self.len;
        let capacity = self.capacity();
        let nu = self.config.ald_threshold;
        let self_k = self.pair_kernel(&x, tag, &x, tag);
        if !(self_k.is_finite() && self_k > T::ZERO) {
            return Err(LearnError::NumericalFailure);
        }
        let admission = if len == 0 {
            let b = self.storage.buffers_mut().ok_or(LearnError::Storage)?;
            b.dictionary[0] = x;
            b.tags[0] = tag;
            b.cholesky[0] = self_k.sqrt();
            b.covariance[0] = self_k;
            b.mean[0] = T::ZERO;
            b.gain[0] = T::ZERO;
            b.previous[0] = T::ONE;
            self.len = 1;
            self.stats.additions += 1;
            Admission::Added { index: 0 }
        } else {
            let delta = self.project(input, self_k)?;
            let admission = if delta > nu && len < capacity {
                self.grow(input, delta)?;
                self.stats.additions += 1;
                Admission::Added { index: len }
            } else if delta > nu {
                self.stats.capacity_refusals += 1;
                Admission::CapacityFull
            } else {
                Admission::Projected
            };
            let m = self.len;
            let b = self.storage.buffers_mut().ok_or(LearnError::Storage)?;
            b.previous[..m].copy_from_slice(&b.coeffs[..m]);
            admission
        };
        let m = self.len;
        let b = self.storage.buffers_mut().ok_or(LearnError::Storage)?;
        for g in b.gain[..m].iter_mut() {
            *g = T::ZERO;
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
        let Episode::Running { residual, inv_innovation } = self.episode else {
            return Err(LearnError::NoActiveEpisode);
        };
        if !reward.is_finite() {
            return Err(LearnError::NonFiniteInput);
        }
        let gamma = self.config.discount;
        let nu = self.config.ald_threshold;
        let capacity = self.capacity();
        let len_before = self.len;

        let admission = match next {
            Some((raw, tag)) => {
                self.scale(raw)?;
                let x = self.scaled;
                let input = Tagged { x: &x, tag };
                let self_k = self.pair_kernel(&x, tag, &x, tag);
                if !(self_k.is_finite() && self_k > T::ZERO) {
                    return Err(LearnError::NumericalFailure);
                }
                let delta = self.project(input, self_k)?;
                let admission = if delta > nu && self.len < capacity {
                    self.grow(input, delta)?;
                    Admission::Added { index: len_before }
                } else if delta > nu {
                    Admission::CapacityFull
                } else {
                    Admission::Projected
                };
                let m = self.len;
                let b = self.storage.buffers_mut().ok_or(LearnError::Storage)?;
                for j in 0..m {
                    b.row[j] = b.previous[j] - gamma * b.coeffs[j];
                }
                admission
            }
            None => {
                let m = self.len;
                let b = self.storage.buffers_mut().ok_or(LearnError::Storage)?;
                b.row[..m].copy_from_slice(&b.previous[..m]);
                Admission::Terminal
            }
        };

        let outcome = self.kalman_update(reward, next.is_none(), residual, inv_innovation);
        match outcome {
            Ok(next_episode) => {
                self.episode = next_episode;
                self.stats.transitions += 1;
                if admission == Admission::CapacityFull {
                    self.stats.capacity_refusals += 1;
                }
                if matches!(admission, Admission::Added { .. }) {
                    self.stats.additions += 1;
                }
                self.row_valid = true;
                Ok(admission)
            }
            Err(e) => {
                // Growth only appended; dropping the new point restores the learner exactly.
                self.len = len_before;
                Err(e)
            }
        }
    }

    /// Fills `kvec` with k̃(x), turns it into l = L⁻¹k̃ and `coeffs` into a = L⁻ᵀl; returns δ.
    fn project(&mut self, input: Tagged<'_, T, D>, self_k: T) -> Result<T, LearnError> {
        let m = self.len;
        let kernel = self.kernel;
        let action_kernel = self.action_kernel;
        let b = self.storage.buffers_mut().ok_or(LearnError::Storage)?;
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

    /// Appends the projected input as dictionary point m, with the conditional prior of its
    /// value given the current posterior: mean aᵀμ̃, covariance S̃a, variance aᵀS̃a + δ.
    /// Afterwards `coeffs` = e_m, the input's own coefficients. Uses `kvec` = l and `coeffs` = a.
    fn grow(&mut self, input: Tagged<'_, T, D>, delta: T) -> Result<(), LearnError> {
        let m = self.len;
        let b = self.storage.buffers_mut().ok_or(LearnError::Storage)?;
        symmetric_matvec(b.covariance, m, b.coeffs, b.product);
        let prior_var = dot(&b.coeffs[..m], &b.product[..m]) + delta;
        let prior_mean = dot(&b.coeffs[..m], &b.mean[..m]);
        let prior_gain = dot(&b.coeffs[..m], &b.gain[..m]);
        let pivot = delta.sqrt();
        if !(prior_var.is_finite() && prior_mean.is_finite() && prior_gain.is_finite() && pivot > T::ZERO) {
            return Err(LearnError::NumericalFailure);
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
        self.len = m + 1;
        Ok(())
    }

    /// The rank-1 update of (μ̃, S̃) with the observation row in `row`. Validates every scalar
    /// before the first write, so a failure leaves μ̃ and S̃ untouched.
    fn kalman_update(
        &mut self,
        reward: T,
        terminal: bool,
        residual: T,
        inv_innovation: T,
    ) -> Result<Episode<T>, LearnError> {
        let m = self.len;
        let gamma = self.config.discount;
        let sigma2 = self.config.noise_variance;
        let noise = self.config.noise;
        let mut guards = 0u64;
        let b = self.storage.buffers_mut().ok_or(LearnError::Storage)?;
        symmetric_matvec(b.covariance, m, b.row, b.product);
        let hq = dot(&b.row[..m], &b.product[..m]);
        let predicted = dot(&b.row[..m], &b.mean[..m]);
        let (step, inv_s, new_residual) = match noise {
            NoiseModel::Deterministic => {
                let mut s = sigma2 + hq;
                // s ≥ σ² exactly, because S̃ is positive semi-definite.
                if s < sigma2 {
                    s = sigma2;
                    guards += 1;
                }
                let innovation = reward - predicted;
                let step = innovation / s;
                if !(step.is_finite() && s.is_finite()) {
                    return Err(LearnError::NumericalFailure);
                }
                (step, T::ONE / s, T::ZERO)
            }
            NoiseModel::MonteCarlo => {
                let lambda = gamma * sigma2 * inv_innovation;
                let d = lambda * residual + reward - predicted;
                let uh = dot(&b.gain[..m], &b.row[..m]);
                let sigma2_next = if terminal { T::ZERO } else { sigma2 };
                let mut s = sigma2 + gamma * gamma * sigma2_next - gamma * gamma * sigma2 * sigma2 * inv_innovation
                    + hq
                    + (lambda + lambda) * uh;
                let floor = sigma2 * T::from_f64(1e-6);
                if s < floor {
                    s = floor;
                    guards += 1;
                }
                let step = d / s;
                if !(step.is_finite() && s.is_finite() && lambda.is_finite()) {
                    return Err(LearnError::NumericalFailure);
                }
                for j in 0..m {
                    b.gain[j] = lambda * b.gain[j] + b.product[j];
                }
                b.product[..m].copy_from_slice(&b.gain[..m]);
                (step, T::ONE / s, d)
            }
        };
        // `product` now holds the gain direction: q (deterministic) or ũ (MC-GPTD).
        linalg::axpy(step, &b.product[..m], &mut b.mean[..m]);
        guards += symmetric_rank1_downdate(b.covariance, m, b.product, inv_s) as u64;
        if !terminal {
            b.previous[..m].copy_from_slice(&b.coeffs[..m]);
        }
        self.stats.guard_activations += guards;
        self.weights_fresh = false;
        Ok(if terminal {
            Episode::Idle
        } else {
            Episode::Running { residual: new_residual, inv_innovation: inv_s }
        })
    }

    fn posterior_tagged(&mut self, raw: &[T; D], tag: u16, with_variance: bool) -> Result<Posterior<T>, LearnError> {
        self.validate()?;
        self.scale(raw)?;
        let x = self.scaled;
        let self_k = self.pair_kernel(&x, tag, &x, tag);
        if self.len == 0 {
            return Ok(Posterior { mean: T::ZERO, variance: self_k });
        }
        let delta = self.project(Tagged { x: &x, tag }, self_k)?;
        let m = self.len;
        let b = self.storage.buffers_mut().ok_or(LearnError::Storage)?;
        let mean = dot(&b.coeffs[..m], &b.mean[..m]);
        let variance = if with_variance {
            let v = delta.max_of(T::ZERO) + quadratic_form(&b.covariance[..], m, &b.coeffs[..]);
            v.max_of(T::ZERO)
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

    pub(crate) fn posterior_of(&mut self, x: &[T; D], tag: u16, with_variance: bool) -> Result<Posterior<T>, LearnError> {
        self.posterior_tagged(x, tag, with_variance)
    }

    /// Recomputes the weights α̃ = K̃⁻¹μ̃ (two triangular solves) if an update made them stale.
    pub fn refresh_weights(&mut self) -> Result<(), LearnError> {
        if self.weights_fresh {
            return Ok(());
        }
        let m = self.len;
        let b = self.storage.buffers_mut().ok_or(LearnError::Storage)?;
        b.weights[..m].copy_from_slice(&b.mean[..m]);
        forward_solve(&b.cholesky[..], m, &mut b.weights[..]);
        backward_solve_transposed(&b.cholesky[..], m, &mut b.weights[..]);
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
        Ok(acc)
    }

    pub(crate) fn buffers_for_freeze(&self) -> Result<Buffers<'_, T, D>, LearnError> {
        self.bufs()
    }
}
