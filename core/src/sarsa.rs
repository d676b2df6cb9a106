//! GPSARSA: the GPTD learner over state-action pairs with a product kernel.
//!
//! The inputs are z = (x, a) and the kernel is k((x,a),(x′,a′)) = k_x(x,x′)·k_a(a,a′), so the
//! posterior is over Q(x, a) and a controller can pick actions without a model of the arm.
//! The transition z_{t−1} → z_t uses the action actually chosen next (on-policy SARSA).
//! Usually run with [`NoiseModel::MonteCarlo`](crate::NoiseModel::MonteCarlo), as in
//! Engel et al. (2005).

use crate::error::{ConfigError, LearnError};
use crate::kernel::{ActionKernel, InputScaling, Kernel};
use crate::learner::{Admission, Learner, LearnerConfig, Posterior};
use crate::scalar::Real;
use crate::storage::Storage;

/// What follows a state-action pair.
#[derive(Clone, Copy, Debug)]
pub enum NextPair<'a, T, const D: usize> {
    /// The next state and the action chosen in it.
    Pair(&'a [T; D], usize),
    /// An absorbing terminal state (ends the episode).
    Terminal,
}

/// A GPSARSA learner: a [`Learner`] whose dictionary holds state-action pairs.
pub struct GpSarsa<T: Real, K: Kernel<T>, S: Storage<T, D>, const D: usize> {
    learner: Learner<T, K, S, D>,
    actions: u16,
}

impl<T: Real, K: Kernel<T>, S: Storage<T, D>, const D: usize> GpSarsa<T, K, S, D> {
    /// A GPSARSA learner over `actions` discrete actions (a `const fn`, like [`Learner::new`]).
    /// `actions` must be at least 1; that is checked with the rest of the configuration when
    /// the first episode starts.
    pub const fn new(
        kernel: K,
        action_kernel: ActionKernel<T>,
        actions: u16,
        config: LearnerConfig<T>,
        storage: S,
    ) -> Self {
        GpSarsa { learner: Learner::new(kernel, config, storage).with_action_kernel(action_kernel), actions }
    }

    /// Sets the state-input scaling (only while the dictionary is empty).
    pub fn set_scaling(&mut self, scaling: InputScaling<T, D>) -> Result<(), ConfigError> {
        self.learner.set_scaling(scaling)
    }

    /// Number of actions.
    pub fn action_count(&self) -> usize {
        usize::from(self.actions)
    }

    pub(crate) fn action_tag_count(&self) -> u16 {
        self.actions
    }

    /// The underlying learner, for dictionary and statistics queries.
    pub fn learner(&self) -> &Learner<T, K, S, D> {
        &self.learner
    }

    /// Empties the dictionary and clears the counters in place (see [`Learner::reset`]).
    pub fn reset(&mut self) {
        self.learner.reset();
    }

    /// The observation row of the most recent update (see [`Learner::last_observation_row`]).
    pub fn last_observation_row(&mut self) -> Option<&[T]> {
        self.learner.last_observation_row()
    }

    fn tag(&self, action: usize) -> Result<u16, LearnError> {
        if action < usize::from(self.actions) { Ok(action as u16) } else { Err(LearnError::InvalidAction) }
    }

    /// Starts an episode at state `x0` with first action `action`.
    ///
    /// A learner built with no actions fails here with
    /// [`ConfigError::ActionCount`] (before the action index is looked at).
    pub fn start_episode(&mut self, x0: &[T; D], action: usize) -> Result<Admission, LearnError> {
        if self.actions == 0 {
            return Err(LearnError::Config(ConfigError::ActionCount));
        }
        let tag = self.tag(action)?;
        self.learner.start_episode_tagged(x0, tag)
    }

    /// Observes `reward` for the step from the previous pair to `next`.
    pub fn observe(&mut self, reward: T, next: NextPair<'_, T, D>) -> Result<Admission, LearnError> {
        match next {
            NextPair::Pair(x, action) => {
                let tag = self.tag(action)?;
                self.learner.observe_tagged(reward, Some((x, tag)))
            }
            NextPair::Terminal => self.learner.observe_tagged(reward, None),
        }
    }

    /// Ends the running episode as a time-out.
    pub fn end_episode(&mut self) {
        self.learner.end_episode();
    }

    /// Posterior mean and variance of Q(x, action).
    pub fn posterior(&mut self, x: &[T; D], action: usize) -> Result<Posterior<T>, LearnError> {
        let tag = self.tag(action)?;
        self.learner.posterior_of(x, tag, true)
    }

    /// Posterior mean of Q(x, action) through the dictionary projection.
    pub fn q_value(&mut self, x: &[T; D], action: usize) -> Result<T, LearnError> {
        let tag = self.tag(action)?;
        self.learner.posterior_of(x, tag, false).map(|p| p.mean)
    }

    /// Posterior mean of Q(x, action) with cached weights (fast path, see
    /// [`Learner::value_by_weights`]).
    pub fn q_value_by_weights(&mut self, x: &[T; D], action: usize) -> Result<T, LearnError> {
        let tag = self.tag(action)?;
        self.learner.value_by_weights_tagged(x, tag)
    }
}
