//! Training: optimistic policy iteration with GPTD (the paper's method), the paired
//! actor-critic variant, and model-free GPSARSA, with the paper's ε schedule and
//! active-learning start states, evaluated on the fixed test set as training goes.

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use anyhow::{Result, anyhow, bail};
use gptd_core::{
    ActionKernel, Admission, EpsilonGreedy, FreezeOptions, GpSarsa, Learner, LearnerConfig, LearnerStats, Next,
    NextPair, NoiseModel, Polynomial, QFunction, ScalarKind, ValueFunction, choose_by_lookahead, choose_by_q,
    epsilon_schedule,
};
use rand_core::{Rng, SeedableRng};
use rand_xoshiro::Xoshiro256PlusPlus;
use serde::{Deserialize, Serialize};

use crate::arm::ArmState;
use crate::controller::{Controller, ModelRef};
use crate::env::{Environment, Features, Outcome, STATE_DIM};
use crate::eval::{Evaluation, TestSet, evaluate};
use crate::learner_storage::HeapStorage;
use crate::lookahead::Lookahead;
use crate::task::TaskSpec;

/// A state-value learner on the host.
pub type StateLearner = Learner<f64, Polynomial<f64>, HeapStorage<f64, STATE_DIM>, STATE_DIM>;
/// A state-action (GPSARSA) learner on the host.
pub type PairLearner = GpSarsa<f64, Polynomial<f64>, HeapStorage<f64, STATE_DIM>, STATE_DIM>;

/// The learning algorithm.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum Method {
    /// Optimistic policy iteration: ε-greedy on r + V̂(x′) over simulated successors, one GPTD
    /// estimator that both evaluates and improves (the paper's choice).
    Opi,
    /// Paired actor-critic: a frozen actor picks by lookahead, a critic evaluates its policy;
    /// the critic becomes the actor when its posterior variance is low.
    ActorCritic,
    /// GPSARSA: model-free, ε-greedy on Q̂(x, a) with a state-action product kernel.
    Sarsa,
}

impl Method {
    /// The command-line name.
    pub fn name(self) -> &'static str {
        match self {
            Method::Opi => "opi",
            Method::ActorCritic => "actor-critic",
            Method::Sarsa => "sarsa",
        }
    }
}

/// The GPTD noise model, as a setting.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum Noise {
    /// White noise (deterministic GPTD): suits the deterministic simulator.
    Deterministic,
    /// Coloured noise (MC-GPTD): suits stochastic (ε-greedy) transitions; GPSARSA's usual choice.
    MonteCarlo,
}

impl From<Noise> for NoiseModel {
    fn from(n: Noise) -> NoiseModel {
        match n {
            Noise::Deterministic => NoiseModel::Deterministic,
            Noise::MonteCarlo => NoiseModel::MonteCarlo,
        }
    }
}

/// Everything a training run depends on (with the task and the seed it is reproducible).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainSettings {
    /// Algorithm.
    pub method: Method,
    /// Training episodes.
    pub episodes: usize,
    /// Evaluate after every k-th episode (and before the first).
    pub eval_every: usize,
    /// Seed of exploration and start-state draws.
    pub seed: u64,
    /// ε₀.
    pub epsilon0: f64,
    /// N½.
    pub n_half: f64,
    /// Polynomial kernel amplitude a in a·(xᵀy + 1)³.
    pub kernel_amplitude: f64,
    /// Noise variance σ².
    pub noise_variance: f64,
    /// ALD threshold ν (absolute).
    pub ald_threshold: f64,
    /// Dictionary capacity.
    pub capacity: usize,
    /// Noise model.
    pub noise: Noise,
    /// Dictionary states drawn at the end of an episode; the one with the largest posterior
    /// variance starts the next episode (the paper: 10).
    pub start_candidates: usize,
    /// GPSARSA action-kernel cross-correlation.
    pub action_cross: f64,
    /// Actor-critic: swap when the critic's mean dictionary variance falls below this
    /// fraction of its mean prior variance…
    pub swap_variance_ratio: f64,
    /// …or after this many episodes in one phase.
    pub swap_max_episodes: usize,
    /// Simulate lookahead successors in parallel.
    pub parallel_lookahead: bool,
}

impl TrainSettings {
    /// The task's defaults for `method`.
    pub fn from_task(task: &TaskSpec, method: Method, seed: u64) -> TrainSettings {
        let t = &task.training;
        TrainSettings {
            method,
            episodes: t.episodes,
            eval_every: t.eval_every,
            seed,
            epsilon0: t.epsilon0,
            n_half: t.n_half,
            kernel_amplitude: t.kernel_amplitude,
            noise_variance: t.noise_variance,
            ald_threshold: t.ald_threshold,
            capacity: t.capacity,
            noise: if method == Method::Sarsa { Noise::MonteCarlo } else { Noise::Deterministic },
            start_candidates: 10,
            action_cross: 0.0,
            swap_variance_ratio: 0.05,
            swap_max_episodes: 25,
            parallel_lookahead: true,
        }
    }

    fn kernel(&self) -> Polynomial<f64> {
        Polynomial { offset: 1.0, degree: 3, amplitude: self.kernel_amplitude }
    }

    fn config(&self) -> LearnerConfig<f64> {
        LearnerConfig {
            discount: 1.0,
            noise_variance: self.noise_variance,
            ald_threshold: self.ald_threshold,
            noise: self.noise.into(),
        }
    }

    fn validate(&self) -> Result<()> {
        if self.episodes == 0 || self.eval_every == 0 || self.start_candidates == 0 {
            bail!("episodes, eval_every and start_candidates must be positive");
        }
        self.config().validate().map_err(|e| anyhow!("learner settings: {e}"))?;
        gptd_core::Kernel::validate(&self.kernel()).map_err(|e| anyhow!("kernel settings: {e}"))?;
        ActionKernel { cross: self.action_cross }.validate().map_err(|e| anyhow!("action kernel: {e}"))?;
        if !(0.0..=1.0).contains(&self.epsilon0) || self.n_half < 0.0 {
            bail!("ε₀ must be in [0, 1] and N½ ≥ 0");
        }
        if !(1..=u16::MAX as usize).contains(&self.capacity) {
            bail!("capacity must be in 1..=65535");
        }
        Ok(())
    }
}

/// One point of a learning curve.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CurvePoint {
    /// Training episodes completed.
    pub episode: usize,
    /// Greedy success rate on the test set.
    pub success_rate: f64,
    /// Mean episode duration on the test set (failures count as a full episode).
    pub mean_time_to_goal_s: f64,
    /// Dictionary size of the evaluated estimator.
    pub dictionary_size: usize,
    /// ε of the next training episode.
    pub epsilon: f64,
    /// Wall-clock seconds since training started (0 in reproducible mode).
    pub wall_s: f64,
}

/// Per training episode.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeLog {
    /// Episode index (0-based).
    pub episode: usize,
    /// ε used.
    pub epsilon: f64,
    /// Reached the goal.
    pub success: bool,
    /// Decisions taken.
    pub steps: usize,
    /// Sum of rewards.
    pub total_reward: f64,
    /// Dictionary size afterwards.
    pub dictionary_size: usize,
}

/// The outcome of a training run.
pub struct TrainOutcome {
    /// The learning curve.
    pub curve: Vec<CurvePoint>,
    /// Per-episode training log.
    pub episodes: Vec<EpisodeLog>,
    /// The last evaluation.
    pub final_evaluation: Evaluation,
    /// The final estimator frozen in f64 (mean only), as evaluated.
    pub model_f64: Vec<u8>,
    /// The final estimator frozen in f32, mean only (the shipped controller, as a
    /// microcontroller embeds it).
    pub model_f32: Vec<u8>,
    /// Learner counters of the final estimator.
    pub stats: LearnerStats,
    /// Simulation failures met during training.
    pub simulation_failures: usize,
    /// Actor-critic role swaps.
    pub swaps: usize,
    /// The live learner's greedy first decision on every test state: (action, margin between
    /// the best and the runner-up score). A frozen model must reproduce these.
    pub learner_decisions: Vec<(usize, f64)>,
}

/// Training stopped because the cancel flag was raised.
#[derive(Debug, thiserror::Error)]
#[error("training interrupted after {episodes} episodes")]
pub struct Interrupted {
    /// Episodes completed.
    pub episodes: usize,
}

/// Progress callbacks (progress bars on the command line).
pub trait Progress {
    /// After each training episode; `point` is set when an evaluation ran.
    fn episode(&mut self, done: usize, total: usize, point: Option<&CurvePoint>);
}

impl Progress for () {
    fn episode(&mut self, _: usize, _: usize, _: Option<&CurvePoint>) {}
}

struct ByWeights<'a>(&'a mut StateLearner);

impl ValueFunction<f64, STATE_DIM> for ByWeights<'_> {
    type Error = gptd_core::LearnError;
    fn value(&mut self, x: &Features) -> Result<f64, Self::Error> {
        if self.0.is_empty() { Ok(0.0) } else { self.0.value_by_weights(x) }
    }
}

struct QByWeights<'a>(&'a mut PairLearner);

impl QFunction<f64, STATE_DIM> for QByWeights<'_> {
    type Error = gptd_core::LearnError;
    fn action_count(&self) -> usize {
        self.0.action_count()
    }
    fn q_value(&mut self, x: &Features, action: usize) -> Result<f64, Self::Error> {
        if self.0.learner().is_empty() { Ok(0.0) } else { self.0.q_value_by_weights(x, action) }
    }
}

/// The estimators of a run.
enum Estimators {
    Opi(Box<StateLearner>),
    ActorCritic {
        /// The frozen policy (`None` before the first swap: V̂ ≡ 0).
        actor: Option<Box<StateLearner>>,
        critic: Box<StateLearner>,
        phase_episodes: usize,
    },
    Sarsa(Box<PairLearner>),
}

/// The estimator that learns, and that is evaluated and frozen.
enum Learning<'a> {
    State(&'a StateLearner),
    Pair(&'a PairLearner),
}

impl Learning<'_> {
    fn len(&self) -> usize {
        match self {
            Learning::State(l) => l.len(),
            Learning::Pair(q) => q.learner().len(),
        }
    }

    fn dictionary_variance(&self, i: usize) -> Option<f64> {
        match self {
            Learning::State(l) => l.dictionary_variance(i),
            Learning::Pair(q) => q.learner().dictionary_variance(i),
        }
    }

    fn stats(&self) -> LearnerStats {
        match self {
            Learning::State(l) => l.stats(),
            Learning::Pair(q) => q.learner().stats(),
        }
    }

    fn freeze(&self, scalar: ScalarKind, include_variance: bool) -> Result<Vec<u8>> {
        let options = FreezeOptions { scalar, include_variance };
        let mut scratch = vec![0.0; self.len()];
        let (len, written) = match self {
            Learning::State(l) => {
                let mut out = vec![0u8; l.frozen_len(options).map_err(|e| anyhow!("freezing the model: {e}"))?];
                let n = l.freeze_into(options, &mut out, &mut scratch);
                (out, n)
            }
            Learning::Pair(q) => {
                let mut out = vec![0u8; q.frozen_len(options).map_err(|e| anyhow!("freezing the model: {e}"))?];
                let n = q.freeze_into(options, &mut out, &mut scratch);
                (out, n)
            }
        };
        written.map_err(|e| anyhow!("freezing the model: {e}"))?;
        Ok(len)
    }
}

fn new_state_learner(s: &TrainSettings, env: &Environment) -> Result<Box<StateLearner>> {
    let mut l = Box::new(Learner::new(s.kernel(), s.config(), HeapStorage::new(s.capacity)));
    l.set_scaling(env.scaling()).map_err(|e| anyhow!("{e}"))?;
    Ok(l)
}

impl Estimators {
    fn new(s: &TrainSettings, env: &Environment) -> Result<Estimators> {
        Ok(match s.method {
            Method::Opi => Estimators::Opi(new_state_learner(s, env)?),
            Method::ActorCritic => {
                Estimators::ActorCritic { actor: None, critic: new_state_learner(s, env)?, phase_episodes: 0 }
            }
            Method::Sarsa => {
                let mut q = Box::new(GpSarsa::new(
                    s.kernel(),
                    ActionKernel { cross: s.action_cross },
                    env.action_count() as u16,
                    s.config(),
                    HeapStorage::new(s.capacity),
                ));
                q.set_scaling(env.scaling()).map_err(|e| anyhow!("{e}"))?;
                Estimators::Sarsa(q)
            }
        })
    }

    fn learning(&self) -> Learning<'_> {
        match self {
            Estimators::Opi(l) => Learning::State(l),
            Estimators::ActorCritic { critic, .. } => Learning::State(critic),
            Estimators::Sarsa(q) => Learning::Pair(q),
        }
    }
}

/// The sequence of training start states: the initial configuration first, then after each
/// episode the dictionary state with the largest posterior variance among
/// `start_candidates` random draws (the paper's active learning). The simulator state of each
/// dictionary point is kept, indexed like the dictionary, to restart the arm there.
struct StartStates {
    initial: ArmState,
    by_dictionary_index: Vec<ArmState>,
}

impl StartStates {
    fn record(&mut self, admission: Admission, state: &ArmState) {
        if let Admission::Added { index } = admission {
            debug_assert_eq!(index, self.by_dictionary_index.len());
            self.by_dictionary_index.push(state.clone());
        }
    }

    fn next(
        &self,
        learning: &Learning<'_>,
        env: &Environment,
        candidates: usize,
        rng: &mut Xoshiro256PlusPlus,
    ) -> ArmState {
        let m = self.by_dictionary_index.len().min(learning.len());
        if m == 0 {
            return self.initial.clone();
        }
        let mut best: Option<(f64, usize)> = None;
        for _ in 0..candidates {
            let i = (rng.next_u64() % m as u64) as usize;
            let state = &self.by_dictionary_index[i];
            if env.in_contact(state) {
                continue;
            }
            let v = learning.dictionary_variance(i).unwrap_or(0.0);
            if best.is_none_or(|(b, _)| v > b) {
                best = Some((v, i));
            }
        }
        best.map_or_else(|| self.initial.clone(), |(_, i)| self.by_dictionary_index[i].clone())
    }
}

struct EpisodeOutcome {
    success: bool,
    steps: usize,
    total_reward: f64,
    failures: usize,
}

fn exploration(epsilon: f64) -> Result<EpsilonGreedy> {
    EpsilonGreedy::new(epsilon).ok_or_else(|| anyhow!("ε = {epsilon} is not a probability"))
}

/// What every training episode shares.
struct EpisodeContext<'a> {
    env: &'a Environment,
    rng: &'a mut Xoshiro256PlusPlus,
    starts: &'a mut StartStates,
    parallel: bool,
}

/// One lookahead episode: `values` picks, `learner` learns from the transitions taken.
/// For OPI both are the same estimator (`values = None`).
fn lookahead_episode(
    cx: &mut EpisodeContext<'_>,
    mut values: Option<&mut StateLearner>,
    learner: &mut StateLearner,
    start: &ArmState,
    epsilon: f64,
) -> Result<EpisodeOutcome> {
    let (env, parallel) = (cx.env, cx.parallel);
    let rng = &mut *cx.rng;
    let starts = &mut *cx.starts;
    let mut ws = env.workspace();
    let explore = exploration(epsilon)?;
    let mut state = start.clone();
    let admission = learner.start_episode(&env.features(&state)).map_err(|e| anyhow!("learner: {e}"))?;
    starts.record(admission, &state);
    let mut out = EpisodeOutcome { success: false, steps: 0, total_reward: 0.0, failures: 0 };
    for _ in 0..env.task().episode.max_decisions() {
        let mut look = Lookahead::simulate(env, &state, parallel, &mut ws)?;
        let choice = match values.as_deref_mut() {
            Some(actor) => choose_by_lookahead(&mut ByWeights(actor), &mut look, 1.0, explore, rng),
            None => choose_by_lookahead(&mut ByWeights(learner), &mut look, 1.0, explore, rng),
        }
        .map_err(|e| anyhow!("action selection: {e}"))?;
        let t = look.into_transition(choice.action);
        out.steps += 1;
        out.total_reward += t.reward;
        match t.outcome {
            Outcome::Running => {
                let admission = learner
                    .observe(t.reward, Next::State(&env.features(&t.state)))
                    .map_err(|e| anyhow!("learner: {e}"))?;
                starts.record(admission, &t.state);
                state = t.state;
            }
            outcome => {
                learner.observe(t.reward, Next::Terminal).map_err(|e| anyhow!("learner: {e}"))?;
                out.success = matches!(outcome, Outcome::Goal { .. });
                out.failures += usize::from(matches!(outcome, Outcome::Failure(_)));
                return Ok(out);
            }
        }
    }
    learner.end_episode();
    Ok(out)
}

/// One GPSARSA episode: ε-greedy on Q̂, one simulation per decision.
fn sarsa_episode(
    cx: &mut EpisodeContext<'_>,
    q: &mut PairLearner,
    start: &ArmState,
    epsilon: f64,
) -> Result<EpisodeOutcome> {
    let env = cx.env;
    let rng = &mut *cx.rng;
    let starts = &mut *cx.starts;
    let mut ws = env.workspace();
    let explore = exploration(epsilon)?;
    let mut state = start.clone();
    let mut x = env.features(&state);
    let mut action =
        choose_by_q(&mut QByWeights(q), &x, explore, rng).map_err(|e| anyhow!("action selection: {e}"))?.action;
    let admission = q.start_episode(&x, action).map_err(|e| anyhow!("learner: {e}"))?;
    starts.record(admission, &state);
    let mut out = EpisodeOutcome { success: false, steps: 0, total_reward: 0.0, failures: 0 };
    for _ in 0..env.task().episode.max_decisions() {
        let t = env.step(&state, action, &mut ws)?;
        out.steps += 1;
        out.total_reward += t.reward;
        match t.outcome {
            Outcome::Running => {
                x = env.features(&t.state);
                action = choose_by_q(&mut QByWeights(q), &x, explore, rng)
                    .map_err(|e| anyhow!("action selection: {e}"))?
                    .action;
                let admission = q.observe(t.reward, NextPair::Pair(&x, action)).map_err(|e| anyhow!("learner: {e}"))?;
                starts.record(admission, &t.state);
                state = t.state;
            }
            outcome => {
                q.observe(t.reward, NextPair::Terminal).map_err(|e| anyhow!("learner: {e}"))?;
                out.success = matches!(outcome, Outcome::Goal { .. });
                out.failures += usize::from(matches!(outcome, Outcome::Failure(_)));
                return Ok(out);
            }
        }
    }
    q.end_episode();
    Ok(out)
}

/// Mean of S̃_ii over the dictionary relative to the mean prior variance k(x̃_i, x̃_i).
fn relative_dictionary_variance(l: &StateLearner) -> f64 {
    let m = l.len();
    if m == 0 {
        return 1.0;
    }
    let (mut post, mut prior) = (0.0, 0.0);
    for i in 0..m {
        post += l.dictionary_variance(i).unwrap_or(0.0);
        if let Some(x) = l.dictionary_point(i) {
            prior += gptd_core::Kernel::eval(l.kernel(), x, x);
        }
    }
    if prior > 0.0 { post / prior } else { 1.0 }
}

fn evaluate_learning(env: &Environment, tests: &TestSet, learning: &Learning<'_>) -> Result<Evaluation> {
    if learning.len() == 0 {
        // An empty estimator is V̂ ≡ 0; evaluate it as such through a one-point-free path.
        return Err(anyhow!("cannot evaluate an empty estimator"));
    }
    let bytes = learning.freeze(ScalarKind::F64, false)?;
    let model = ModelRef::parse(&bytes)?;
    let controller = Controller::new(model, env)?;
    evaluate(env, &controller, tests)
}

/// Trains with `settings` on `env`, evaluating on `tests` after every `eval_every` episodes.
///
/// Deterministic: the same task, settings and seed give the same curve (except `wall_s`,
/// which is 0 when `reproducible`), whatever the number of threads. Raising `cancel` stops
/// after the current episode with [`Interrupted`].
pub fn train(
    env: &Environment,
    tests: &TestSet,
    settings: &TrainSettings,
    reproducible: bool,
    progress: &mut dyn Progress,
    cancel: &AtomicBool,
) -> Result<TrainOutcome> {
    settings.validate()?;
    let started = Instant::now();
    let wall = || if reproducible { 0.0 } else { started.elapsed().as_secs_f64() };
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(settings.seed);
    let mut estimators = Estimators::new(settings, env)?;
    let mut starts = StartStates { initial: env.model().initial_state(), by_dictionary_index: Vec::new() };
    let mut curve = Vec::new();
    let mut episodes = Vec::new();
    let mut successes = 0u64;
    let mut failures = 0usize;
    let mut swaps = 0usize;
    let mut last_eval: Option<Evaluation> = None;
    let mut start = starts.initial.clone();
    for episode in 0..settings.episodes {
        if cancel.load(Ordering::Relaxed) {
            return Err(Interrupted { episodes: episode }.into());
        }
        let epsilon = epsilon_schedule(settings.epsilon0, settings.n_half, successes);
        let mut cx = EpisodeContext { env, rng: &mut rng, starts: &mut starts, parallel: settings.parallel_lookahead };
        let outcome = match &mut estimators {
            Estimators::Opi(l) => lookahead_episode(&mut cx, None, l, &start, epsilon)?,
            Estimators::ActorCritic { actor, critic, .. } => {
                lookahead_episode(&mut cx, actor.as_deref_mut(), critic, &start, epsilon)?
            }
            Estimators::Sarsa(q) => sarsa_episode(&mut cx, q, &start, epsilon)?,
        };
        successes += u64::from(outcome.success);
        failures += outcome.failures;
        if let Estimators::ActorCritic { actor, critic, phase_episodes } = &mut estimators {
            *phase_episodes += 1;
            let settled = relative_dictionary_variance(critic) < settings.swap_variance_ratio;
            if settled || *phase_episodes >= settings.swap_max_episodes {
                // The critic has evaluated the actor's policy: it becomes the actor, and a fresh
                // critic evaluates the new, improved policy.
                let fresh = new_state_learner(settings, env)?;
                *actor = Some(std::mem::replace(critic, fresh));
                *phase_episodes = 0;
                starts.by_dictionary_index.clear();
                swaps += 1;
            }
        }
        let learning = estimators.learning();
        episodes.push(EpisodeLog {
            episode,
            epsilon,
            success: outcome.success,
            steps: outcome.steps,
            total_reward: outcome.total_reward,
            dictionary_size: learning.len(),
        });
        let done = episode + 1;
        let point = if done % settings.eval_every == 0 || done == settings.episodes {
            let evaluation = match learning.len() {
                0 => last_eval.clone().ok_or_else(|| anyhow!("nothing learned yet"))?,
                _ => evaluate_learning(env, tests, &learning)?,
            };
            let p = CurvePoint {
                episode: done,
                success_rate: evaluation.success_rate,
                mean_time_to_goal_s: evaluation.mean_time_to_goal_s,
                dictionary_size: learning.len(),
                epsilon: epsilon_schedule(settings.epsilon0, settings.n_half, successes),
                wall_s: wall(),
            };
            last_eval = Some(evaluation);
            curve.push(p.clone());
            Some(p)
        } else {
            None
        };
        progress.episode(done, settings.episodes, point.as_ref());
        start = starts.next(&learning, env, settings.start_candidates, &mut rng);
    }
    let learner_decisions = greedy_decisions(env, tests, &mut estimators)?;
    let learning = estimators.learning();
    let final_evaluation = last_eval.ok_or_else(|| anyhow!("no evaluation ran"))?;
    Ok(TrainOutcome {
        curve,
        episodes,
        final_evaluation,
        model_f64: learning.freeze(ScalarKind::F64, false)?,
        model_f32: learning.freeze(ScalarKind::F32, false)?,
        stats: learning.stats(),
        simulation_failures: failures,
        swaps,
        learner_decisions,
    })
}

/// The greedy first decision of the learning estimator itself (through its own posterior,
/// not a frozen copy) on every test state.
fn greedy_decisions(env: &Environment, tests: &TestSet, estimators: &mut Estimators) -> Result<Vec<(usize, f64)>> {
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(0);
    let mut ws = env.workspace();
    let mut out = Vec::with_capacity(tests.states.len());
    for s in &tests.states {
        let choice = match estimators {
            Estimators::Opi(l) | Estimators::ActorCritic { critic: l, .. } => {
                let mut look = Lookahead::simulate(env, s, false, &mut ws)?;
                choose_by_lookahead(&mut **l, &mut look, 1.0, EpsilonGreedy::GREEDY, &mut rng)
                    .map_err(|e| anyhow!("{e}"))?
            }
            Estimators::Sarsa(q) => {
                choose_by_q(&mut **q, &env.features(s), EpsilonGreedy::GREEDY, &mut rng).map_err(|e| anyhow!("{e}"))?
            }
        };
        out.push((choice.action, choice.best_score - choice.runner_up.unwrap_or(f64::NEG_INFINITY)));
    }
    Ok(out)
}
