//! Greedy controllers from frozen models, as they are evaluated and deployed.

use anyhow::{Context, Result, bail};
use gptd_core::{
    Choice, EpsilonGreedy, FrozenModel, ModelHeader, PredictError, QFunction, ScalarKind, ValueFunction,
    choose_by_lookahead, choose_by_q,
};
use rand_core::SeedableRng;
use rand_xoshiro::Xoshiro256PlusPlus;

use crate::arm::{ArmState, Workspace};
use crate::env::{Environment, Features, STATE_DIM, Transition};
use crate::lookahead::Lookahead;

/// A frozen model in either scalar type, queried in f64.
// Both variants are the same struct (header, kernel, the 2·88 scaling values and borrowed
// sections); the f64 one is simply twice as wide. Copied once per decision: negligible.
#[allow(clippy::large_enum_variant)]
#[derive(Clone, Copy, Debug)]
pub enum ModelRef<'a> {
    /// Stored in f64.
    F64(FrozenModel<'a, f64, STATE_DIM>),
    /// Stored in f32 (what a microcontroller runs); inputs are rounded to f32.
    F32(FrozenModel<'a, f32, STATE_DIM>),
}

impl<'a> ModelRef<'a> {
    /// Parses a model file of either scalar type.
    pub fn parse(bytes: &'a [u8]) -> Result<ModelRef<'a>> {
        let header = ModelHeader::parse(bytes).context("invalid model header")?;
        Ok(match header.scalar {
            ScalarKind::F64 => ModelRef::F64(FrozenModel::parse(bytes).context("invalid model file")?),
            ScalarKind::F32 => ModelRef::F32(FrozenModel::parse(bytes).context("invalid model file")?),
        })
    }

    /// The model header.
    pub fn header(&self) -> &ModelHeader {
        match self {
            ModelRef::F64(m) => m.header(),
            ModelRef::F32(m) => m.header(),
        }
    }
}

fn to_f32(x: &Features) -> [f32; STATE_DIM] {
    x.map(|v| v as f32)
}

impl ValueFunction<f64, STATE_DIM> for ModelRef<'_> {
    type Error = PredictError;
    fn value(&mut self, x: &Features) -> Result<f64, PredictError> {
        match self {
            ModelRef::F64(m) => m.value(x),
            ModelRef::F32(m) => m.value(&to_f32(x)).map(f64::from),
        }
    }
}

impl QFunction<f64, STATE_DIM> for ModelRef<'_> {
    type Error = PredictError;
    fn action_count(&self) -> usize {
        self.header().action_count as usize
    }
    fn q_value(&mut self, x: &Features, action: usize) -> Result<f64, PredictError> {
        match self {
            ModelRef::F64(m) => m.q_value(x, action),
            ModelRef::F32(m) => m.q_value(&to_f32(x), action).map(f64::from),
        }
    }
}

/// One decision of a controller and the interval it led to.
pub struct Decision {
    /// The chosen action and its score margin.
    pub choice: Choice<f64>,
    /// The simulated interval of the chosen action.
    pub transition: Transition,
}

/// A greedy controller.
#[derive(Clone, Copy, Debug)]
pub struct Controller<'a> {
    model: ModelRef<'a>,
    parallel_lookahead: bool,
}

impl<'a> Controller<'a> {
    /// The greedy controller of a frozen model: one-step lookahead on V̂ for a state-value
    /// model, argmax of Q̂ for a state-action (GPSARSA) model.
    pub fn new(model: ModelRef<'a>, env: &Environment) -> Result<Controller<'a>> {
        let h = model.header();
        if h.dimension as usize != STATE_DIM {
            bail!("model input dimension {} does not match the arm's {STATE_DIM}", h.dimension);
        }
        if h.state_action && h.action_count as usize != env.action_count() {
            bail!("model has {} actions, task `{}` has {}", h.action_count, env.task().name, env.action_count());
        }
        Ok(Controller { model, parallel_lookahead: false })
    }

    /// Simulate the lookahead's successors on the rayon pool (for single-episode use).
    pub fn with_parallel_lookahead(mut self, parallel: bool) -> Self {
        self.parallel_lookahead = parallel;
        self
    }

    /// True for a state-action model.
    pub fn uses_q_values(&self) -> bool {
        self.model.header().state_action
    }

    /// The greedy decision at `state`.
    pub fn decide(&self, env: &Environment, state: &ArmState, ws: &mut Workspace) -> Result<Decision> {
        // Greedy choices consume no randomness; the generator only satisfies the signature.
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(0);
        let mut model = self.model;
        if self.uses_q_values() {
            let x = env.features(state);
            let choice = choose_by_q(&mut model, &x, EpsilonGreedy::GREEDY, &mut rng)
                .map_err(|e| anyhow::anyhow!("controller failed: {e}"))?;
            let transition = env.step(state, choice.action, ws)?;
            Ok(Decision { choice, transition })
        } else {
            let mut look = Lookahead::simulate(env, state, self.parallel_lookahead, ws)?;
            let discount = model.header().discount;
            let choice = choose_by_lookahead(&mut model, &mut look, discount, EpsilonGreedy::GREEDY, &mut rng)
                .map_err(|e| anyhow::anyhow!("controller failed: {e}"))?;
            Ok(Decision { choice, transition: look.into_transition(choice.action) })
        }
    }
}
