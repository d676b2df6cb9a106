//! Greedy controllers from frozen models, as they are evaluated and deployed, and the
//! untrained controller of V̂ ≡ 0 that the learning curve starts from.

use std::convert::Infallible;

use anyhow::{Context, Result, bail, ensure};
use gptd_core::{
    AnyKernel, Choice, EpsilonGreedy, FrozenModel, ModelHeader, PredictError, QFunction, ScalarKind, ValueFunction,
    choose_by_q,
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

    /// The posterior variance at `x` (of Q(x, a) for a state-action model, which needs the
    /// action), in f64 whatever the stored type; the model must carry variance factors.
    pub fn variance(&self, x: &Features, action: Option<usize>) -> Result<f64, PredictError> {
        let m = self.header().dictionary_len as usize;
        match (self, action) {
            (ModelRef::F64(model), None) => model.variance(x, &mut vec![0.0; m]),
            (ModelRef::F64(model), Some(a)) => model.q_variance(x, a, &mut vec![0.0; m]),
            (ModelRef::F32(model), None) => model.variance(&to_f32(x), &mut vec![0.0; m]).map(f64::from),
            (ModelRef::F32(model), Some(a)) => model.q_variance(&to_f32(x), a, &mut vec![0.0; m]).map(f64::from),
        }
    }

    /// The prior variance k(x, x) at `x`, in f64 whatever the stored type.
    pub fn prior_variance(&self, x: &Features) -> Result<f64, PredictError> {
        match self {
            ModelRef::F64(model) => model.prior_variance(x),
            ModelRef::F32(model) => model.prior_variance(&to_f32(x)).map(f64::from),
        }
    }

    /// Checks that the model was trained for `env`'s kernel inputs with the given kernel and
    /// discount, and on `env`'s task if it records a task fingerprint. The input scaling is a
    /// property of the task (base centre, position and velocity scales of its preset), so a
    /// model without a fingerprint trained on a task of another preset is caught here too;
    /// the comparison is exact in the model's scalar type, since freezing stores the task's
    /// scaling rounded to that type. The fingerprint is checked last, after the checks that
    /// can say what differs.
    pub fn check_matches(&self, env: &Environment, kernel: &AnyKernel<f64>, discount: f64) -> Result<()> {
        let h = self.header();
        let task = &env.task().name;
        ensure!(
            h.dimension as usize == STATE_DIM,
            "the model's input dimension {} does not match the arm's {STATE_DIM}",
            h.dimension
        );
        let want = env.scaling();
        let same_scaling = match self {
            ModelRef::F64(m) => *m.scaling() == want,
            ModelRef::F32(m) => {
                let s = m.scaling();
                s.offset == want.offset.map(|v| v as f32) && s.scale == want.scale.map(|v| v as f32)
            }
        };
        ensure!(
            same_scaling,
            "the model's input scaling (base centre, position and velocity scales) differs from task `{task}`'s: \
             it was trained on another task"
        );
        ensure!(
            h.discount == discount,
            "the model was trained with discount {}, task `{task}` uses {discount}",
            h.discount
        );
        ensure!(
            h.kernel == *kernel,
            "the model's kernel {:?} differs from the training kernel {:?} of task `{task}` \
             (trained with another --kernel-amplitude or --kernel-length-scale? evaluate it from its run directory)",
            h.kernel,
            kernel
        );
        if h.state_action {
            ensure!(
                h.action_count as usize == env.action_count(),
                "the model has {} actions, task `{task}` has {}",
                h.action_count,
                env.action_count()
            );
        }
        env.check_task_fingerprint(h.task_fingerprint)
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

/// V̂ ≡ 0 (and Q̂ ≡ 0 over `actions` actions): what every estimator predicts before it has
/// learned anything.
pub struct Zero {
    /// Number of actions (for Q̂).
    pub actions: usize,
}

impl ValueFunction<f64, STATE_DIM> for Zero {
    type Error = Infallible;
    fn value(&mut self, _: &Features) -> Result<f64, Infallible> {
        Ok(0.0)
    }
}

impl QFunction<f64, STATE_DIM> for Zero {
    type Error = Infallible;
    fn action_count(&self) -> usize {
        self.actions
    }
    fn q_value(&mut self, _: &Features, _: usize) -> Result<f64, Infallible> {
        Ok(0.0)
    }
}

/// One decision of a controller and the interval it led to.
pub struct Decision {
    /// The chosen action and its score margin.
    pub choice: Choice<f64>,
    /// The simulated interval of the chosen action.
    pub transition: Transition,
}

// The model variant is a ModelRef (see there); the controller is copied rarely.
#[allow(clippy::large_enum_variant)]
#[derive(Clone, Copy, Debug)]
enum Policy<'a> {
    Model(ModelRef<'a>),
    Untrained { state_action: bool, actions: usize },
}

/// A greedy controller.
#[derive(Clone, Copy, Debug)]
pub struct Controller<'a> {
    policy: Policy<'a>,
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
        Ok(Controller { policy: Policy::Model(model), parallel_lookahead: false })
    }

    /// The greedy controller of an estimator that has learned nothing, which needs no model.
    /// For a state-value method that is V̂ ≡ 0, a lookahead on immediate rewards (it takes
    /// the goal when one step reaches it, and otherwise the first action with the best
    /// reward); for a state-action method Q̂ ≡ 0 ties everywhere and the first action wins.
    pub fn untrained(env: &Environment, state_action: bool) -> Controller<'static> {
        Controller {
            policy: Policy::Untrained { state_action, actions: env.action_count() },
            parallel_lookahead: false,
        }
    }

    /// Simulate the lookahead's successors on the rayon pool (for single-episode use).
    pub fn with_parallel_lookahead(mut self, parallel: bool) -> Self {
        self.parallel_lookahead = parallel;
        self
    }

    /// True for a state-action model: it decides from Q̂(x, ·) without a lookahead.
    pub fn uses_q_values(&self) -> bool {
        match self.policy {
            Policy::Model(m) => m.header().state_action,
            Policy::Untrained { state_action, .. } => state_action,
        }
    }

    /// The greedy choice by lookahead (state-value controllers).
    pub fn choose_by_lookahead(&self, look: &Lookahead) -> Result<Choice<f64>> {
        // Greedy choices consume no randomness; the generator only satisfies the signature.
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(0);
        let greedy = EpsilonGreedy::GREEDY;
        match self.policy {
            Policy::Model(mut m) => {
                let discount = m.header().discount;
                look.choose(&mut m, discount, greedy, &mut rng).map_err(|e| anyhow::anyhow!("controller failed: {e}"))
            }
            Policy::Untrained { actions, .. } => look
                .choose(&mut Zero { actions }, 1.0, greedy, &mut rng)
                .map_err(|e| anyhow::anyhow!("controller failed: {e}")),
        }
    }

    /// The greedy choice by action values at kernel input `x` (state-action controllers).
    pub fn choose_by_q(&self, x: &Features) -> Result<Choice<f64>> {
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(0);
        let greedy = EpsilonGreedy::GREEDY;
        match self.policy {
            Policy::Model(mut m) => {
                choose_by_q(&mut m, x, greedy, &mut rng).map_err(|e| anyhow::anyhow!("controller failed: {e}"))
            }
            Policy::Untrained { actions, .. } => choose_by_q(&mut Zero { actions }, x, greedy, &mut rng)
                .map_err(|e| anyhow::anyhow!("controller failed: {e}")),
        }
    }

    /// The greedy decision at `state`.
    pub fn decide(&self, env: &Environment, state: &ArmState, ws: &mut Workspace) -> Result<Decision> {
        if self.uses_q_values() {
            let choice = self.choose_by_q(&env.features(state))?;
            let transition = env.step(state, choice.action, ws)?;
            Ok(Decision { choice, transition })
        } else {
            let look = Lookahead::simulate(env, state, self.parallel_lookahead, ws)?;
            let choice = self.choose_by_lookahead(&look)?;
            Ok(Decision { choice, transition: look.into_transition(choice.action) })
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::Outcome;
    use crate::task::TaskSpec;
    use crate::train::{StateLearner, kernel};
    use gptd_core::{FreezeOptions, Learner, LearnerConfig, Next, NoiseModel};

    /// A model scores a successor by r + γ·V̂(x′) with the γ it was trained with, read from
    /// its header: a controller that assumed the training runs' γ = 1 would misjudge a model
    /// discounted otherwise.
    #[test]
    fn the_controller_discounts_successors_by_the_models_own_discount() {
        let env = Environment::new(TaskSpec::builtin("fixed-zero-g").unwrap()).unwrap();
        let discount = 0.5;
        let config =
            LearnerConfig { discount, noise_variance: 0.1, ald_threshold: 0.0, noise: NoiseModel::Deterministic };
        let mut learner: StateLearner =
            Learner::new(kernel(1.0, None), config, crate::learner_storage::HeapStorage::new(16));
        learner.set_scaling(env.scaling()).unwrap();
        let start = env.model().initial_state();
        let mut ws = env.workspace();
        let look = Lookahead::simulate(&env, &start, false, &mut ws).unwrap();
        learner.start_episode(&env.features(&start)).unwrap();
        learner.observe(-1.0, Next::State(&env.features(&look.transition(1).state))).unwrap();
        learner.observe(10.0, Next::Terminal).unwrap();
        let options = FreezeOptions { scalar: ScalarKind::F64, include_variance: false, task_fingerprint: None };
        let mut bytes = vec![0u8; learner.frozen_len(options).unwrap()];
        learner.freeze_into(options, &mut bytes, &mut vec![0.0; learner.len()]).unwrap();
        let mut model = ModelRef::parse(&bytes).unwrap();
        assert_eq!(model.header().discount, discount);
        let mut scores: Vec<f64> = (0..look.action_count())
            .map(|a| {
                let t = look.transition(a);
                assert!(!t.outcome.is_terminal());
                t.reward + discount * model.value(&env.features(&t.state)).unwrap()
            })
            .collect();
        let choice = Controller::new(model, &env).unwrap().choose_by_lookahead(&look).unwrap();
        scores.sort_by(|a, b| b.total_cmp(a));
        let close = |a: f64, b: f64| (a - b).abs() <= 1e-12 * (1.0 + b.abs());
        assert!(close(choice.best_score, scores[0]), "{} vs {}", choice.best_score, scores[0]);
        assert!(close(choice.runner_up.unwrap(), scores[1]), "{:?} vs {}", choice.runner_up, scores[1]);
    }

    /// Before learning, a GPSARSA controller has Q̂ ≡ 0 and takes the first action without
    /// looking ahead (the episode-0 point of its curve); a state-value one looks ahead on
    /// the immediate rewards and takes a goal one step away.
    #[test]
    fn untrained_controllers_decide_by_their_own_kind_of_estimate() {
        let mut task = TaskSpec::builtin("fixed-zero-g").unwrap();
        let plain = Environment::new(task.clone()).unwrap();
        let start = plain.model().initial_state();
        let mut ws = plain.workspace();
        // The goal moved onto the first step of action 1 (and off action 0's).
        let env = crate::env::first_step_landings(&plain, 1)
            .into_iter()
            .find_map(|l| {
                task.goal.circle = crate::task::CircleSpec { x: l.at[0], y: l.at[1], radius: 0.2 * l.moved };
                let env = Environment::new(task.clone()).ok()?;
                let reached =
                    |a| matches!(env.step(&start, a, &mut env.workspace()).unwrap().outcome, Outcome::Goal { .. });
                (reached(1) && !reached(0)).then_some(env)
            })
            .expect("no goal on the first step of action 1 alone");
        let by_q = Controller::untrained(&env, true);
        assert!(by_q.uses_q_values());
        assert_eq!(by_q.decide(&env, &start, &mut ws).unwrap().choice.action, 0);
        let by_lookahead = Controller::untrained(&env, false);
        assert!(!by_lookahead.uses_q_values());
        let decision = by_lookahead.decide(&env, &start, &mut ws).unwrap();
        assert!(matches!(decision.transition.outcome, Outcome::Goal { .. }), "action {}", decision.choice.action);
    }

    /// A model without a task fingerprint is matched to a task by its input scaling, offset
    /// and scale both, in either scalar type: one trained under other feature scales reads
    /// every state wrongly.
    #[test]
    fn an_unmarked_model_under_other_feature_scales_is_refused() {
        let task = TaskSpec::builtin("fixed-zero-g").unwrap();
        let env = Environment::new(task.clone()).unwrap();
        let config =
            LearnerConfig { discount: 1.0, noise_variance: 0.1, ald_threshold: 0.0, noise: NoiseModel::Deterministic };
        let mut learner: StateLearner =
            Learner::new(kernel(1.0, None), config, crate::learner_storage::HeapStorage::new(4));
        learner.set_scaling(env.scaling()).unwrap();
        learner.start_episode(&env.features(&env.model().initial_state())).unwrap();
        learner.observe(-1.0, Next::Terminal).unwrap();
        for edit in
            [|t: &mut TaskSpec| t.features.position_scale *= 2.0, |t: &mut TaskSpec| t.features.velocity_scale *= 2.0]
        {
            let mut other = task.clone();
            edit(&mut other);
            let other = Environment::new(other).unwrap();
            for scalar in [ScalarKind::F64, ScalarKind::F32] {
                let options = FreezeOptions { scalar, include_variance: false, task_fingerprint: None };
                let mut bytes = vec![0u8; learner.frozen_len(options).unwrap()];
                learner.freeze_into(options, &mut bytes, &mut vec![0.0; learner.len()]).unwrap();
                let model = ModelRef::parse(&bytes).unwrap();
                model.check_matches(&env, &kernel(1.0, None), 1.0).unwrap();
                let err = model.check_matches(&other, &kernel(1.0, None), 1.0).unwrap_err().to_string();
                assert!(err.contains("input scaling"), "{scalar:?}: {err}");
            }
        }
    }
}
