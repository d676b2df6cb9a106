//! Training: optimistic policy iteration with GPTD (the paper's method), the paired
//! actor-critic variant, and model-free GPSARSA, with the paper's ε schedule and
//! active-learning start states, evaluated on the fixed test set as training goes.
//!
//! The learning curve starts with an episode-0 point, the greedy policy of the untrained
//! estimator (V̂ ≡ 0: a lookahead on immediate rewards; for GPSARSA Q̂ ≡ 0, always the first
//! action), then has a point after every `eval_every`-th episode and after the last one.
//!
//! A simulation failure ends a training episode, and the failed transition is not learned
//! from. Learning it as an absorbing −2 would make breaking the simulator look cheaper than
//! a 10-step miss (−10), which GPSARSA, which does not look ahead, would learn to seek;
//! failures are counted instead. Since the lookahead never chooses a failing action while
//! another one simulates, only GPSARSA or a state from which every action fails can meet
//! one. An episode that runs out of time learns its last transition either bootstrapped or
//! as terminal ([`TimeOut`], a task setting).

use std::sync::atomic::AtomicBool;
use std::time::Instant;

use anyhow::{Result, anyhow, bail, ensure};
use gptd_core::{
    ActionKernel, Admission, AnyKernel, Choice, EpsilonGreedy, FreezeOptions, Gaussian, GpSarsa, Learner,
    LearnerConfig, LearnerStats, Next, NextPair, NoiseModel, Polynomial, QFunction, ScalarKind, ValueFunction,
    choose_by_q, epsilon_schedule,
};
use rand_core::{Rng, SeedableRng};
use rand_xoshiro::Xoshiro256PlusPlus;
use serde::{Deserialize, Serialize};

use crate::arm::ArmState;
use crate::controller::{Controller, ModelRef, Zero};
use crate::env::{Environment, Features, Outcome, STATE_DIM};
use crate::eval::{Cancelled, Evaluation, Evaluator, TestSet, check_cancel};
use crate::learner_storage::HeapStorage;
use crate::lookahead::Lookahead;
use crate::task::{TaskSpec, TimeOut};

/// A state-value learner on the host.
pub type StateLearner = Learner<f64, AnyKernel<f64>, HeapStorage<f64, STATE_DIM>, STATE_DIM>;
/// A state-action (GPSARSA) learner on the host.
pub type PairLearner = GpSarsa<f64, AnyKernel<f64>, HeapStorage<f64, STATE_DIM>, STATE_DIM>;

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

/// The discount of every training run: the paper's episodes are undiscounted.
pub const DISCOUNT: f64 = 1.0;

/// The state kernel on the scaled inputs: the paper's a·(xᵀy + 1)³, or with a length scale
/// ℓ the Gaussian a·exp(−‖x − y‖²/2ℓ²).
pub fn kernel(amplitude: f64, length_scale: Option<f64>) -> AnyKernel<f64> {
    match length_scale {
        None => AnyKernel::Polynomial(Polynomial { offset: 1.0, degree: 3, amplitude }),
        Some(length_scale) => AnyKernel::Gaussian(Gaussian { length_scale, amplitude }),
    }
}

/// Everything a training run depends on (with the task and the seed it is reproducible).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainSettings {
    /// Algorithm.
    pub method: Method,
    /// Training episodes.
    pub episodes: usize,
    /// Evaluate after every k-th episode (and before the first, and after the last).
    pub eval_every: usize,
    /// Seed of exploration and start-state draws.
    pub seed: u64,
    /// ε₀.
    pub epsilon0: f64,
    /// N½: ε = ε₀·N½/(N½ + successes); 0 keeps ε = ε₀ throughout.
    pub n_half: f64,
    /// Kernel amplitude a (see [`kernel`]).
    pub kernel_amplitude: f64,
    /// Gaussian kernel length scale ℓ; `None` is the paper's polynomial (and is not written
    /// out, so that runs from before the choice existed still compare equal).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub kernel_length_scale: Option<f64>,
    /// Noise variance σ².
    pub noise_variance: f64,
    /// ALD threshold ν (absolute, in the kernel's units).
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
    /// Actor-critic: after at least `swap_min_episodes` episodes in a phase, swap when the
    /// critic's mean posterior variance over its dictionary (the states it met in this phase)
    /// falls below this fraction of their mean prior variance…
    pub swap_variance_ratio: f64,
    /// …or after `swap_max_episodes` episodes in one phase.
    pub swap_max_episodes: usize,
    /// Actor-critic: episodes a critic learns from before it may become the actor, so that a
    /// swap never hands over an estimate of a handful of transitions.
    pub swap_min_episodes: usize,
    /// Simulate lookahead successors in parallel.
    pub parallel_lookahead: bool,
    /// How the last transition of an episode that runs out of time is learned.
    #[serde(default, skip_serializing_if = "TimeOut::is_bootstrap")]
    pub timeout: TimeOut,
    /// β of the exploration bonus: training episodes of the lookahead methods score a
    /// non-terminal successor by r + V̂(x′) + β·σ(x′), σ(x′)² the posterior variance of the
    /// acting estimator there (a terminal successor, whose value is known, scores r alone; so
    /// a large β can make training prefer an uncertain state to the goal). Not applied while
    /// actor-critic acts on V̂ ≡ 0 before its first swap; GPSARSA takes none (the task's
    /// value is dropped for it). 0, the paper's rule, is not written out.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub variance_bonus: f64,
    /// The frozen models carry the posterior-variance factors, so that the controller can
    /// answer variance queries too (at m(m + 1) more stored values, m the dictionary size).
    /// Off, the default, is not written out.
    #[serde(default, skip_serializing_if = "is_false")]
    pub freeze_variance: bool,
}

/// The most dictionary states drawn for a start state: each draw costs a posterior variance,
/// and the paper draws 10.
pub const MAX_START_CANDIDATES: usize = 10_000;

/// A setting the frozen model stores as f32 must be a positive, normal f32 (so that the
/// firmware's copy neither overflows nor flushes to zero), checked before training rather
/// than found when freezing.
pub(crate) fn storable_positive(name: &str, value: f64) -> Result<()> {
    ensure!(
        value >= f64::from(f32::MIN_POSITIVE) && value <= f64::from(f32::MAX),
        "{name} must be positive and within f32's normal range (the frozen model stores it as f32), not {value:?}"
    );
    Ok(())
}

/// Whether a setting is 0 (and so left out of written settings, like a setting that
/// did not exist yet).
pub(crate) fn is_zero(x: &f64) -> bool {
    *x == 0.0
}

/// Whether a switch is off (and so left out of written settings, like a setting that did
/// not exist yet).
fn is_false(x: &bool) -> bool {
    !*x
}

/// Refuses a capacity whose learner buffers (`learners` of them) need more than `available`
/// bytes, the machine's memory and swap. The buffers are allocated whole (zeroed lazily, so
/// only the dictionary's share is ever touched), and an allocation beyond what the system
/// will commit aborts the process: such a capacity is refused before any work instead.
fn check_learner_memory(capacity: usize, learners: u64, available: Option<u64>) -> Result<()> {
    let needed = learners * crate::learner_storage::triangle_bytes(capacity);
    if let Some(available) = available {
        let gb = |b: u64| b as f64 / 1e9;
        ensure!(
            needed <= available,
            "a capacity (`capacity`, `--capacity`) of {capacity} needs at least {:.1} GB for the learner's \
             buffers, more than this machine's {:.1} GB of memory and swap",
            gb(needed),
            gb(available)
        );
    }
    Ok(())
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
            kernel_length_scale: t.kernel_length_scale,
            noise_variance: t.noise_variance,
            ald_threshold: t.ald_threshold,
            capacity: t.capacity,
            noise: t.noise.unwrap_or(if method == Method::Sarsa { Noise::MonteCarlo } else { Noise::Deterministic }),
            start_candidates: 10,
            action_cross: 0.0,
            swap_variance_ratio: 0.05,
            swap_max_episodes: 25,
            swap_min_episodes: 5,
            parallel_lookahead: true,
            timeout: t.timeout,
            // GPSARSA has no successors to score: the task's bonus is for the lookahead methods.
            variance_bonus: if method == Method::Sarsa { 0.0 } else { t.variance_bonus },
            freeze_variance: false,
        }
    }

    /// The state kernel these settings train with.
    pub fn kernel(&self) -> AnyKernel<f64> {
        kernel(self.kernel_amplitude, self.kernel_length_scale)
    }

    fn config(&self) -> LearnerConfig<f64> {
        LearnerConfig {
            discount: DISCOUNT,
            noise_variance: self.noise_variance,
            ald_threshold: self.ald_threshold,
            noise: self.noise.into(),
        }
    }

    /// Checks every setting; [`train`] calls it first, and the pipeline before any work.
    pub fn validate(&self) -> Result<()> {
        ensure!(self.episodes >= 1, "episodes (`--episodes`) must be at least 1");
        ensure!(self.eval_every >= 1, "eval_every (`--eval-every`) must be at least 1");
        ensure!(
            (1..=MAX_START_CANDIDATES).contains(&self.start_candidates),
            "start_candidates (`--start-candidates`) must be 1 to {MAX_START_CANDIDATES}, not {}",
            self.start_candidates
        );
        ensure!(
            (0.0..=1.0).contains(&self.epsilon0),
            "ε₀ (`epsilon0`, `--epsilon0`) must be in [0, 1], not {:?}",
            self.epsilon0
        );
        ensure!(
            self.n_half >= 0.0 && self.n_half.is_finite(),
            "N½ (`n_half`, `--n-half`) must be finite and ≥ 0, not {:?}",
            self.n_half
        );
        storable_positive("the kernel amplitude (`kernel_amplitude`, `--kernel-amplitude`)", self.kernel_amplitude)?;
        if let Some(l) = self.kernel_length_scale {
            storable_positive("the kernel length scale (`kernel_length_scale`, `--kernel-length-scale`)", l)?;
        }
        storable_positive("the noise variance σ² (`noise_variance`, `--noise-variance`)", self.noise_variance)?;
        ensure!(
            self.ald_threshold >= 0.0 && self.ald_threshold <= f64::from(f32::MAX),
            "the ALD threshold ν (`ald_threshold`, `--ald-threshold`) must be ≥ 0 and finite in f32, not {:?}",
            self.ald_threshold
        );
        self.config().validate().map_err(|e| anyhow!("learner settings: {e}"))?;
        gptd_core::Kernel::validate(&self.kernel()).map_err(|e| anyhow!("kernel settings: {e}"))?;
        // The shipped model evaluates the kernel in f32, where the Gaussian's divisor 2ℓ² must
        // fit too: checked now, not when the trained model is frozen.
        let f32_kernel = gptd_core::Kernel::validate(&self.kernel().narrowed::<f32>());
        if let (Some(l), Err(_)) = (self.kernel_length_scale, f32_kernel) {
            bail!(
                "the kernel length scale ℓ (`kernel_length_scale`, `--kernel-length-scale`) must be about 3e-23 to \
                 1.3e19, so that 2ℓ² fits f32's range (the frozen model stores it as f32), not {l:?}"
            );
        }
        f32_kernel.map_err(|e| anyhow!("kernel settings in f32: {e}"))?;
        ensure!(
            ActionKernel { cross: self.action_cross }.validate().is_ok(),
            "the action-kernel cross-correlation ρ (`action_cross`, `--action-cross`) must be in [0, 1), not {:?}",
            self.action_cross
        );
        if !(self.variance_bonus >= 0.0 && self.variance_bonus.is_finite()) {
            bail!(
                "the variance bonus β (`variance_bonus`, `--variance-bonus`) must be finite and ≥ 0, not {:?}",
                self.variance_bonus
            );
        }
        if self.method == Method::Sarsa && self.variance_bonus != 0.0 {
            bail!("the variance bonus applies to the lookahead methods (opi, actor-critic), not to sarsa");
        }
        if !(1..=u16::MAX as usize).contains(&self.capacity) {
            bail!("the capacity (`capacity`, `--capacity`) must be in 1..=65535, not {}", self.capacity);
        }
        let learners = if self.method == Method::ActorCritic { 2 } else { 1 };
        check_learner_memory(self.capacity, learners, crate::learner_storage::memory_and_swap_bytes())?;
        if self.method == Method::ActorCritic {
            // A posterior variance never exceeds its prior, so a ratio above 1 means nothing more.
            if !(0.0..=1.0).contains(&self.swap_variance_ratio) {
                bail!(
                    "the swap variance ratio (`--swap-variance-ratio`) is a fraction of the prior variance, in [0, 1], not {:?}",
                    self.swap_variance_ratio
                );
            }
            if !(1..=self.swap_max_episodes).contains(&self.swap_min_episodes) {
                bail!(
                    "actor-critic needs 1 ≤ swap_min_episodes ({}, `--swap-min-episodes`) ≤ swap_max_episodes ({}, `--swap-max-episodes`)",
                    self.swap_min_episodes,
                    self.swap_max_episodes
                );
            }
        }
        Ok(())
    }

    /// Screens the task's input scaling and these kernel settings at a probe state, the
    /// arm's initial configuration with every velocity component set to 1: the scaled inputs
    /// and the prior variance k(x, x) must fit the shipped model's f32, and the exploration
    /// score's bonus β·√k must be finite. Scales or an amplitude far out of range would
    /// otherwise fail only during training or at the freeze, with a message that names none
    /// of them. A screen, not a guarantee: states met in training lie farther out than the
    /// probe, and settings near the limits can still overflow there.
    pub fn check_scale(&self, env: &Environment) -> Result<()> {
        let fits = |v: f64| v.is_finite() && v.abs() <= f64::from(f32::MAX);
        let features = env.task().features;
        let (position, velocity) = (features.position_scale, features.velocity_scale);
        let mut probe = env.features(&env.model().initial_state());
        for node in probe.chunks_exact_mut(4) {
            node[2..].fill(1.0);
        }
        let mut x = [0.0; STATE_DIM];
        ensure!(
            env.scaling().apply(&probe, &mut x) && x.iter().all(|&v| fits(v)),
            "the feature scales `position_scale` = {position:?} and `velocity_scale` = {velocity:?} put kernel \
             inputs beyond f32 already at the initial configuration: lower them"
        );
        let prior = gptd_core::Kernel::eval(&self.kernel(), &x, &x);
        ensure!(
            fits(prior),
            "with `position_scale` = {position:?}, `velocity_scale` = {velocity:?} and `kernel_amplitude` = {:?}, \
             the prior variance k(x, x) is {prior:e} already at the initial configuration, beyond f32: lower them",
            self.kernel_amplitude
        );
        ensure!(
            (self.variance_bonus * prior.sqrt()).is_finite(),
            "the variance bonus β (`variance_bonus`, `--variance-bonus`) = {:?} times the prior standard deviation \
             {:e} is not finite: lower it",
            self.variance_bonus,
            prior.sqrt()
        );
        Ok(())
    }
}

/// One point of a learning curve.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CurvePoint {
    /// Training episodes completed (0: the untrained estimator, before any training).
    pub episode: usize,
    /// Greedy success rate on the test set.
    pub success_rate: f64,
    /// Mean episode duration on the test set (failures count as a full episode).
    pub mean_time_to_goal_s: f64,
    /// Dictionary size of the evaluated estimator (0 for the untrained one).
    pub dictionary_size: usize,
    /// ε of the next training episode (the schedule after the successes so far; at the last
    /// point, the ε an episode after the run would use).
    pub epsilon: f64,
    /// Wall-clock seconds since training started (0 in reproducible mode).
    pub wall_s: f64,
}

/// Per training episode.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeLog {
    /// Episode number, 1-based like the curve's `episode` (the curve point k follows
    /// episode k).
    pub episode: usize,
    /// ε used.
    pub epsilon: f64,
    /// Reached the goal.
    pub success: bool,
    /// Decisions taken.
    pub steps: usize,
    /// Sum of rewards.
    pub total_reward: f64,
    /// Dictionary size of the learning estimator afterwards.
    pub dictionary_size: usize,
    /// Ended by a simulation failure (treated as a time-out).
    pub failure: bool,
    /// Started from the initial configuration rather than from a dictionary state.
    pub from_initial: bool,
    /// The actions taken.
    pub actions: Vec<usize>,
}

/// The outcome of a training run.
pub struct TrainOutcome {
    /// The learning curve.
    pub curve: Vec<CurvePoint>,
    /// Per-episode training log.
    pub episodes: Vec<EpisodeLog>,
    /// The last evaluation.
    pub final_evaluation: Evaluation,
    /// The evaluated estimator frozen in f64, as evaluated (with its variance factors if
    /// `freeze_variance` is set and f64 can hold them).
    pub model_f64: Vec<u8>,
    /// The evaluated estimator frozen in f32, mean only: the shipped controller, as a
    /// microcontroller embeds it, unless `model_f32_with_variance` passes the pipeline's check.
    pub model_f32: Vec<u8>,
    /// With `freeze_variance`: the same f32 model with its variance factors, or why freezing
    /// refused it (a dictionary below the pivot bound of f32, or of f64 too). The pipeline
    /// ships it only if its variances pass its check against the f64 model's.
    pub model_f32_with_variance: Option<Result<Vec<u8>, String>>,
    /// Learner counters of the frozen estimator.
    pub stats: LearnerStats,
    /// Training episodes ended by a simulation failure.
    pub simulation_failures: usize,
    /// Actor-critic role swaps.
    pub swaps: usize,
    /// The frozen estimator's own greedy first decision on every test state (through its
    /// posterior, not a frozen copy): (action, margin between the best and the runner-up
    /// score). A frozen model must reproduce these.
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

/// V̂(x) + β·σ(x): optimism where the estimator is uncertain, for exploring (never for the
/// greedy policy that is evaluated and frozen).
struct Optimistic<'a> {
    learner: &'a mut StateLearner,
    bonus: f64,
}

impl ValueFunction<f64, STATE_DIM> for Optimistic<'_> {
    type Error = gptd_core::LearnError;
    fn value(&mut self, x: &Features) -> Result<f64, Self::Error> {
        let p = self.learner.posterior(x)?;
        Ok(p.mean + self.bonus * p.variance.sqrt())
    }
}

/// The values a lookahead episode scores successors by: the estimator's mean, plus the
/// exploration bonus when one is set.
fn choose_with(
    look: &Lookahead,
    learner: &mut StateLearner,
    bonus: f64,
    explore: EpsilonGreedy,
    rng: &mut Xoshiro256PlusPlus,
) -> Result<Choice<f64>> {
    let choice = if bonus > 0.0 {
        look.choose(&mut Optimistic { learner, bonus }, DISCOUNT, explore, rng)
    } else {
        look.choose(&mut ByWeights(learner), DISCOUNT, explore, rng)
    };
    choice.map_err(|e| anyhow!("{e}"))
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
    /// Policy iteration with two estimators: the actor's greedy policy acts, the critic
    /// learns its value; when the critic is done, it becomes the actor and a fresh critic
    /// starts. Before the first swap there is no actor, and the acting policy is greedy on
    /// V̂ ≡ 0, that is on immediate rewards (not on the critic's own values, which would make
    /// the first phase optimistic policy iteration).
    ActorCritic {
        actor: Option<Box<StateLearner>>,
        critic: Box<StateLearner>,
        phase_episodes: usize,
        /// `swap_min_episodes`: a critic with fewer episodes in its phase is not ready to act,
        /// nor to be evaluated while an actor exists.
        min_phase: usize,
    },
    Sarsa(Box<PairLearner>),
}

/// The estimator whose greedy policy is evaluated and frozen: the learning estimator, or
/// V̂ ≡ 0 while it has learned nothing. For actor-critic it is the critic (the newest
/// estimate, whose greedy policy the actor will follow after the next swap) once the critic
/// has had `swap_min_episodes` episodes in its phase, and the actor before that: right after
/// a swap the critic is empty, and for a few episodes more it knows too little to stand for
/// what was learned, while the actor is the critic that just finished its phase (so the
/// curve does not jump at a swap, and a swap at the last episode freezes the actor). Before
/// the first swap there is no actor and the critic is evaluated from its first episode on,
/// as OPI's estimator is.
enum Policy<'a> {
    Untrained { state_action: bool },
    State(&'a StateLearner),
    Pair(&'a PairLearner),
}

impl Policy<'_> {
    fn len(&self) -> usize {
        match self {
            Policy::Untrained { .. } => 0,
            Policy::State(l) => l.len(),
            Policy::Pair(q) => q.learner().len(),
        }
    }

    fn stats(&self) -> LearnerStats {
        match self {
            Policy::Untrained { .. } => LearnerStats::default(),
            Policy::State(l) => l.stats(),
            Policy::Pair(q) => q.learner().stats(),
        }
    }

    fn freeze(&self, scalar: ScalarKind, task_fingerprint: u64, include_variance: bool) -> Result<Vec<u8>> {
        let options = FreezeOptions { scalar, include_variance, task_fingerprint: Some(task_fingerprint) };
        let mut scratch = vec![0.0; self.len()];
        let (out, written) = match self {
            Policy::Untrained { .. } => bail!("nothing was learned: the dictionary is empty"),
            Policy::State(l) => {
                let mut out = vec![0u8; l.frozen_len(options).map_err(|e| anyhow!("freezing the model: {e}"))?];
                let n = l.freeze_into(options, &mut out, &mut scratch);
                (out, n)
            }
            Policy::Pair(q) => {
                let mut out = vec![0u8; q.frozen_len(options).map_err(|e| anyhow!("freezing the model: {e}"))?];
                let n = q.freeze_into(options, &mut out, &mut scratch);
                (out, n)
            }
        };
        written.map_err(|e| anyhow!("freezing the model: {e}"))?;
        Ok(out)
    }

    /// Greedy evaluation on the test states (through the f64 frozen model, as shipped
    /// controllers decide).
    fn evaluate(&self, evaluator: &Evaluator<'_>) -> Result<Evaluation> {
        let env = evaluator.env();
        match self {
            Policy::Untrained { state_action } => evaluator.evaluate(&Controller::untrained(env, *state_action)),
            _ => {
                let bytes = self.freeze(ScalarKind::F64, env.task_fingerprint(), false)?;
                evaluator.evaluate(&Controller::new(ModelRef::parse(&bytes)?, env)?)
            }
        }
    }
}

/// Actor-critic with an actor: whether the actor, not the critic, is the estimator evaluated
/// and frozen (see [`Policy`]).
fn actor_stands_in(critic: &StateLearner, phase_episodes: usize, min_phase: usize) -> bool {
    phase_episodes < min_phase || critic.is_empty()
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
                let critic = new_state_learner(s, env)?;
                Estimators::ActorCritic { actor: None, critic, phase_episodes: 0, min_phase: s.swap_min_episodes }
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

    /// The learning estimator's dictionary size.
    fn learning_len(&self) -> usize {
        match self {
            Estimators::Opi(l) | Estimators::ActorCritic { critic: l, .. } => l.len(),
            Estimators::Sarsa(q) => q.learner().len(),
        }
    }

    /// See [`Policy`].
    fn policy(&self) -> Policy<'_> {
        match self {
            Estimators::Opi(l) if !l.is_empty() => Policy::State(l),
            Estimators::ActorCritic { actor: Some(actor), critic, phase_episodes, min_phase }
                if actor_stands_in(critic, *phase_episodes, *min_phase) =>
            {
                Policy::State(actor)
            }
            Estimators::ActorCritic { critic, .. } if !critic.is_empty() => Policy::State(critic),
            Estimators::Sarsa(q) if !q.learner().is_empty() => Policy::Pair(q),
            Estimators::Sarsa(_) => Policy::Untrained { state_action: true },
            Estimators::Opi(_) | Estimators::ActorCritic { .. } => Policy::Untrained { state_action: false },
        }
    }
}

/// The sequence of training start states: the initial configuration first, then after each
/// episode the dictionary state with the largest posterior variance among
/// `start_candidates` random draws (the paper's active learning). The simulator state of each
/// dictionary point is kept, indexed like the dictionary, to restart the arm there.
struct StartStates {
    initial: ArmState,
    /// The learning estimator's dictionary points (the critic's for actor-critic).
    learning: Vec<ArmState>,
    /// Actor-critic: the actor's dictionary points (the critic's before the last swap), so
    /// that the episode after a swap still starts where the new actor is uncertain.
    actor: Vec<ArmState>,
}

impl StartStates {
    /// No dictionary points yet: every start is `initial`.
    fn new(initial: ArmState) -> Self {
        StartStates { initial, learning: Vec::new(), actor: Vec::new() }
    }

    fn record(&mut self, admission: Admission, state: &ArmState) {
        if let Admission::Added { index } = admission {
            debug_assert_eq!(index, self.learning.len());
            self.learning.push(state.clone());
        }
    }

    /// The next start state, and whether it is the initial configuration (when there is no
    /// dictionary to draw from, or every draw touches the goal or the obstacle). Draws come
    /// from the learning estimator's dictionary, where learning is uncertain; for
    /// actor-critic right after a swap, when the new critic has none yet, from the actor's.
    fn next(
        &self,
        estimators: &Estimators,
        env: &Environment,
        candidates: usize,
        rng: &mut Xoshiro256PlusPlus,
    ) -> (ArmState, bool) {
        let (states, learner): (&[ArmState], &StateLearner) = match estimators {
            Estimators::Opi(l) => (&self.learning, l),
            Estimators::ActorCritic { critic, .. } if !critic.is_empty() => (&self.learning, critic),
            Estimators::ActorCritic { actor: Some(actor), .. } => (&self.actor, actor),
            Estimators::ActorCritic { critic, .. } => (&self.learning, critic),
            Estimators::Sarsa(q) => (&self.learning, q.learner()),
        };
        let m = states.len().min(learner.len());
        if m == 0 {
            return (self.initial.clone(), true);
        }
        let mut best: Option<(f64, usize)> = None;
        for _ in 0..candidates {
            let i = (rng.next_u64() % m as u64) as usize;
            let state = &states[i];
            if env.in_contact(state) {
                continue;
            }
            let v = learner.dictionary_variance(i).unwrap_or(0.0);
            if best.is_none_or(|(b, _)| v > b) {
                best = Some((v, i));
            }
        }
        best.map_or_else(|| (self.initial.clone(), true), |(_, i)| (states[i].clone(), false))
    }
}

struct EpisodeOutcome {
    success: bool,
    actions: Vec<usize>,
    total_reward: f64,
    failure: bool,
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
    timeout: TimeOut,
    variance_bonus: f64,
    /// Checked at every decision, so that Ctrl-C never waits for a whole long episode.
    cancel: Option<&'a AtomicBool>,
}

/// Which values a lookahead episode acts on.
enum Acting<'a> {
    /// The learning estimator's own (OPI).
    Own,
    /// V̂ ≡ 0: greedy on immediate rewards (actor-critic before its first swap).
    Untrained,
    /// A separate, fixed actor.
    Actor(&'a mut StateLearner),
}

/// One lookahead episode: ε-greedy on r + V̂(x′) (plus the exploration bonus, if set) with
/// the values of `acting`; `learner` learns from the transitions taken.
fn lookahead_episode(
    cx: &mut EpisodeContext<'_>,
    mut acting: Acting<'_>,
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
    let mut out = EpisodeOutcome { success: false, actions: Vec::new(), total_reward: 0.0, failure: false };
    let decisions = env.task().episode.max_decisions();
    for decision in 1..=decisions {
        check_cancel(cx.cancel)?;
        let look = Lookahead::simulate(env, &state, parallel, &mut ws)?;
        let choice = match &mut acting {
            Acting::Own => choose_with(&look, learner, cx.variance_bonus, explore, rng),
            Acting::Untrained => look
                .choose(&mut Zero { actions: env.action_count() }, DISCOUNT, explore, rng)
                .map_err(|e| anyhow!("{e}")),
            Acting::Actor(actor) => choose_with(&look, actor, cx.variance_bonus, explore, rng),
        }
        .map_err(|e| e.context("action selection"))?;
        let t = look.into_transition(choice.action);
        out.actions.push(choice.action);
        out.total_reward += t.reward;
        match t.outcome {
            Outcome::Running if decision == decisions && cx.timeout == TimeOut::Terminal => {
                learner.observe(t.reward, Next::Terminal).map_err(|e| anyhow!("learner: {e}"))?;
                return Ok(out);
            }
            Outcome::Running => {
                let admission = learner
                    .observe(t.reward, Next::State(&env.features(&t.state)))
                    .map_err(|e| anyhow!("learner: {e}"))?;
                starts.record(admission, &t.state);
                state = t.state;
            }
            Outcome::Failure(_) => {
                learner.end_episode();
                out.failure = true;
                return Ok(out);
            }
            outcome => {
                learner.observe(t.reward, Next::Terminal).map_err(|e| anyhow!("learner: {e}"))?;
                out.success = matches!(outcome, Outcome::Goal { .. });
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
    let mut out = EpisodeOutcome { success: false, actions: Vec::new(), total_reward: 0.0, failure: false };
    let decisions = env.task().episode.max_decisions();
    for decision in 1..=decisions {
        check_cancel(cx.cancel)?;
        let t = env.step(&state, action, &mut ws)?;
        out.actions.push(action);
        out.total_reward += t.reward;
        match t.outcome {
            Outcome::Running if decision == decisions && cx.timeout == TimeOut::Terminal => {
                q.observe(t.reward, NextPair::Terminal).map_err(|e| anyhow!("learner: {e}"))?;
                return Ok(out);
            }
            Outcome::Running => {
                x = env.features(&t.state);
                action = choose_by_q(&mut QByWeights(q), &x, explore, rng)
                    .map_err(|e| anyhow!("action selection: {e}"))?
                    .action;
                let admission = q.observe(t.reward, NextPair::Pair(&x, action)).map_err(|e| anyhow!("learner: {e}"))?;
                starts.record(admission, &t.state);
                state = t.state;
            }
            Outcome::Failure(_) => {
                q.end_episode();
                out.failure = true;
                return Ok(out);
            }
            outcome => {
                q.observe(t.reward, NextPair::Terminal).map_err(|e| anyhow!("learner: {e}"))?;
                out.success = matches!(outcome, Outcome::Goal { .. });
                return Ok(out);
            }
        }
    }
    q.end_episode();
    Ok(out)
}

/// Mean of S̃_ii over the dictionary relative to the mean prior variance k(x̃_i, x̃_i). A
/// critic is fresh at the start of its phase, so its dictionary holds exactly the distinct
/// states (in the ALD sense) that the phase visited.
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

/// A cancelled evaluation (or test-state generation) becomes an [`Interrupted`] training run;
/// any other error passes through.
pub(crate) fn interrupted(e: anyhow::Error, episodes: usize) -> anyhow::Error {
    if e.is::<Cancelled>() { Interrupted { episodes }.into() } else { e }
}

/// Trains with `settings` on `env`, evaluating on `tests` (see [`train_with`]); the
/// successor cache lives as long as the call.
pub fn train(
    env: &Environment,
    tests: &TestSet,
    settings: &TrainSettings,
    reproducible: bool,
    progress: &mut dyn Progress,
    cancel: &AtomicBool,
) -> Result<TrainOutcome> {
    train_with(&Evaluator::new(env, tests).with_cancel(cancel), settings, reproducible, progress)
}

/// Trains with `settings` on the evaluator's environment, evaluating on its test states
/// before training, after every `eval_every`-th episode and after the last one.
///
/// Deterministic: the same task, settings and seed give the same curve (except `wall_s`,
/// which is 0 when `reproducible`), whatever the number of threads. When the evaluator's
/// cancel flag is raised, training stops with [`Interrupted`] at the next decision of a
/// training or evaluation episode, or after the last episode.
pub fn train_with(
    evaluator: &Evaluator<'_>,
    settings: &TrainSettings,
    reproducible: bool,
    progress: &mut dyn Progress,
) -> Result<TrainOutcome> {
    settings.validate()?;
    let env = evaluator.env();
    settings.check_scale(env)?;
    let started = Instant::now();
    let wall = || if reproducible { 0.0 } else { started.elapsed().as_secs_f64() };
    let schedule = |successes: u64| epsilon_schedule(settings.epsilon0, settings.n_half, successes);
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(settings.seed);
    let mut estimators = Estimators::new(settings, env)?;
    let initial = env.model().initial_state();
    let mut starts = StartStates::new(initial.clone());
    let mut episodes = Vec::new();
    let (mut successes, mut failures, mut swaps) = (0u64, 0usize, 0usize);

    let untrained = estimators.policy().evaluate(evaluator).map_err(|e| interrupted(e, 0))?;
    let mut curve = vec![CurvePoint {
        episode: 0,
        success_rate: untrained.success_rate,
        mean_time_to_goal_s: untrained.mean_time_to_goal_s,
        dictionary_size: 0,
        epsilon: schedule(0),
        wall_s: wall(),
    }];
    let mut last_eval = untrained;
    let (mut start, mut from_initial) = (initial, true);
    for episode in 0..settings.episodes {
        if evaluator.cancelled() {
            return Err(Interrupted { episodes: episode }.into());
        }
        let epsilon = schedule(successes);
        let mut cx = EpisodeContext {
            env,
            rng: &mut rng,
            starts: &mut starts,
            parallel: settings.parallel_lookahead,
            timeout: settings.timeout,
            variance_bonus: settings.variance_bonus,
            cancel: evaluator.cancel_flag(),
        };
        let outcome = match &mut estimators {
            Estimators::Opi(l) => lookahead_episode(&mut cx, Acting::Own, l, &start, epsilon),
            Estimators::ActorCritic { actor, critic, .. } => {
                let acting = actor.as_deref_mut().map_or(Acting::Untrained, Acting::Actor);
                lookahead_episode(&mut cx, acting, critic, &start, epsilon)
            }
            Estimators::Sarsa(q) => sarsa_episode(&mut cx, q, &start, epsilon),
        }
        .map_err(|e| interrupted(e, episode))?;
        successes += u64::from(outcome.success);
        failures += usize::from(outcome.failure);
        if let Estimators::ActorCritic { actor, critic, phase_episodes, .. } = &mut estimators {
            *phase_episodes += 1;
            let ready = *phase_episodes >= settings.swap_min_episodes;
            if ready
                && (*phase_episodes >= settings.swap_max_episodes
                    || relative_dictionary_variance(critic) < settings.swap_variance_ratio)
            {
                // The critic has evaluated the actor's policy: it becomes the actor, and a fresh
                // critic evaluates the new, improved policy. Its dictionary's simulator states
                // go with it, for the start states until the new critic has its own.
                // The old actor goes first, so that no more than two learners' buffers (what
                // `check_learner_memory` allows for) are ever alive at once.
                *actor = None;
                let fresh = new_state_learner(settings, env)?;
                *actor = Some(std::mem::replace(critic, fresh));
                *phase_episodes = 0;
                starts.actor = std::mem::take(&mut starts.learning);
                swaps += 1;
            }
        }
        let done = episode + 1;
        episodes.push(EpisodeLog {
            episode: done,
            epsilon,
            success: outcome.success,
            steps: outcome.actions.len(),
            total_reward: outcome.total_reward,
            dictionary_size: estimators.learning_len(),
            failure: outcome.failure,
            from_initial,
            actions: outcome.actions,
        });
        let point = if done % settings.eval_every == 0 || done == settings.episodes {
            let policy = estimators.policy();
            let evaluation = policy.evaluate(evaluator).map_err(|e| interrupted(e, done))?;
            let p = CurvePoint {
                episode: done,
                success_rate: evaluation.success_rate,
                mean_time_to_goal_s: evaluation.mean_time_to_goal_s,
                dictionary_size: policy.len(),
                epsilon: schedule(successes),
                wall_s: wall(),
            };
            last_eval = evaluation;
            curve.push(p.clone());
            Some(p)
        } else {
            None
        };
        progress.episode(done, settings.episodes, point.as_ref());
        (start, from_initial) = starts.next(&estimators, env, settings.start_candidates, &mut rng);
    }
    // A cancel during the last episode or evaluation must not yield a complete-looking run.
    if evaluator.cancelled() {
        return Err(Interrupted { episodes: settings.episodes }.into());
    }
    let learner_decisions =
        greedy_decisions(evaluator, &mut estimators).map_err(|e| interrupted(e, settings.episodes))?;
    let policy = estimators.policy();
    let fingerprint = env.task_fingerprint();
    // A dictionary that cannot hold its variance factors still ships its means: the run is
    // not lost, and the pipeline reports why the factors are missing.
    let (model_f64, model_f32_with_variance) = match settings.freeze_variance {
        false => (policy.freeze(ScalarKind::F64, fingerprint, false)?, None),
        true => match policy.freeze(ScalarKind::F64, fingerprint, true) {
            Ok(bytes) => (bytes, Some(policy.freeze(ScalarKind::F32, fingerprint, true).map_err(|e| format!("{e:#}")))),
            Err(e) => (
                policy.freeze(ScalarKind::F64, fingerprint, false)?,
                Some(Err(format!("the f64 model could not hold them either ({e:#})"))),
            ),
        },
    };
    Ok(TrainOutcome {
        curve,
        episodes,
        final_evaluation: last_eval,
        model_f64,
        model_f32: policy.freeze(ScalarKind::F32, fingerprint, false)?,
        model_f32_with_variance,
        stats: policy.stats(),
        simulation_failures: failures,
        swaps,
        learner_decisions,
    })
}

/// The greedy first decision of the evaluated estimator itself (through its own posterior,
/// not a frozen copy) on every test state, from the evaluator's cached lookaheads.
fn greedy_decisions(evaluator: &Evaluator<'_>, estimators: &mut Estimators) -> Result<Vec<(usize, f64)>> {
    let env = evaluator.env();
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(0);
    let greedy = EpsilonGreedy::GREEDY;
    let n = evaluator.tests().states.len();
    let margin = |c: gptd_core::Choice<f64>| (c.action, c.best_score - c.runner_up.unwrap_or(f64::NEG_INFINITY));
    // The same estimator as `Estimators::policy`, mutably (posterior queries use scratch).
    let learner: &mut StateLearner = match estimators {
        Estimators::Sarsa(q) => {
            return (0..n)
                .map(|i| {
                    let x = env.features(&evaluator.tests().states[i]);
                    choose_by_q(&mut **q, &x, greedy, &mut rng).map(margin).map_err(|e| anyhow!("{e}"))
                })
                .collect();
        }
        Estimators::Opi(l) => l,
        Estimators::ActorCritic { actor, critic, phase_episodes, min_phase } => match actor.as_deref_mut() {
            Some(actor) if actor_stands_in(critic, *phase_episodes, *min_phase) => actor,
            _ => critic,
        },
    };
    let mut out = Vec::with_capacity(n);
    for i in 0..n {
        let look = evaluator.root_lookahead(i)?;
        out.push(look.choose(learner, DISCOUNT, greedy, &mut rng).map(margin).map_err(|e| anyhow!("{e}"))?);
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::Transition;

    /// Every setting out of its range is refused by its own check, naming it (the command
    /// line's ranges refuse most of these first; task files and library callers reach these).
    #[test]
    fn each_setting_out_of_range_is_refused_by_name() {
        let task = TaskSpec::builtin("fixed-zero-g").unwrap();
        let refused = |edit: &dyn Fn(&mut TrainSettings), needle: &str| {
            let mut s = TrainSettings::from_task(&task, Method::Opi, 1);
            s.validate().unwrap();
            edit(&mut s);
            let err = format!("{:#}", s.validate().unwrap_err());
            assert!(err.contains(needle), "expected `{needle}` in: {err}");
        };
        refused(&|s| s.episodes = 0, "`--episodes`");
        refused(&|s| s.eval_every = 0, "`--eval-every`");
        refused(&|s| s.start_candidates = 0, "`--start-candidates`");
        refused(&|s| s.epsilon0 = 1.5, "`--epsilon0`");
        for bad in [-1.0, f64::NAN, f64::INFINITY] {
            refused(&|s| s.n_half = bad, "`--n-half`");
        }
        refused(&|s| s.kernel_amplitude = 0.0, "`--kernel-amplitude`");
        refused(&|s| s.kernel_length_scale = Some(-1.0), "`--kernel-length-scale`");
        for bad in [1e-30, 1e30] {
            refused(&|s| s.kernel_length_scale = Some(bad), "so that 2ℓ² fits f32's range");
        }
        for good in [1e-15, 1e15] {
            let mut s = TrainSettings::from_task(&task, Method::Opi, 1);
            s.kernel_length_scale = Some(good);
            s.validate().unwrap();
        }
        refused(&|s| s.noise_variance = f64::NAN, "`--noise-variance`");
        refused(&|s| s.ald_threshold = -1e-3, "`--ald-threshold`");
        refused(&|s| s.action_cross = 1.0, "`--action-cross`");
        refused(&|s| s.variance_bonus = -0.5, "`--variance-bonus`");
        refused(&|s| s.capacity = 0, "`--capacity`");
        refused(&|s| s.capacity = 70_000, "`--capacity`");
        refused(
            &|s| {
                s.method = Method::Sarsa;
                s.variance_bonus = 0.5;
            },
            "not to sarsa",
        );
        for bad in [-1.0, 1.0 + 1e-9, 1e300, f64::NAN] {
            refused(
                &|s| {
                    s.method = Method::ActorCritic;
                    s.swap_variance_ratio = bad;
                },
                "`--swap-variance-ratio`",
            );
        }
        for good in [0.0, 1.0] {
            let mut s = TrainSettings::from_task(&task, Method::ActorCritic, 1);
            s.swap_variance_ratio = good;
            s.validate().unwrap();
        }
        refused(
            &|s| {
                s.method = Method::ActorCritic;
                s.swap_min_episodes = s.swap_max_episodes + 1;
            },
            "`--swap-min-episodes`",
        );
    }

    /// The counted settings' limits admit their own value and refuse one beyond: up to
    /// `MAX_START_CANDIDATES` draws, and a phase of at least one episode before a swap (a
    /// critic of no episode would hand over an empty estimate).
    #[test]
    fn counted_settings_admit_their_limits_and_refuse_one_beyond() {
        let task = TaskSpec::builtin("fixed-zero-g").unwrap();
        let check = |method: Method, edit: &dyn Fn(&mut TrainSettings), ok: bool, needle: &str| {
            let mut s = TrainSettings::from_task(&task, method, 1);
            edit(&mut s);
            match s.validate() {
                Ok(()) => assert!(ok, "`{needle}` accepted"),
                Err(e) => assert!(!ok && format!("{e:#}").contains(needle), "{e:#}"),
            }
        };
        for (n, ok) in [(1, true), (MAX_START_CANDIDATES, true), (MAX_START_CANDIDATES + 1, false)] {
            check(Method::Opi, &|s| s.start_candidates = n, ok, "`--start-candidates`");
        }
        for (n, ok) in [(0, false), (1, true), (25, true)] {
            check(Method::ActorCritic, &|s| s.swap_min_episodes = n, ok, "`--swap-min-episodes`");
        }
    }

    /// An OPI learner after one episode of fixed actions on `env`, with the simulator state
    /// of each of its dictionary points.
    fn learned_dictionary(env: &Environment) -> (Estimators, StartStates) {
        let mut estimators = Estimators::new(&TrainSettings::from_task(env.task(), Method::Opi, 1), env).unwrap();
        let initial = env.model().initial_state();
        let mut starts = StartStates::new(initial.clone());
        let Estimators::Opi(learner) = &mut estimators else { unreachable!() };
        let mut ws = env.workspace();
        let mut state = initial;
        let admission = learner.start_episode(&env.features(&state)).unwrap();
        starts.record(admission, &state);
        for action in [2, 5, 3, 1, 4, 2, 0, 5] {
            let t = env.step(&state, action, &mut ws).unwrap();
            assert!(matches!(t.outcome, Outcome::Running));
            let admission = learner.observe(-1.0, Next::State(&env.features(&t.state))).unwrap();
            starts.record(admission, &t.state);
            state = t.state;
        }
        learner.observe(-1.0, Next::Terminal).unwrap();
        (estimators, starts)
    }

    /// The paper's active start states: of `candidates` states drawn (uniformly, with the
    /// run's generator) from the dictionary, the next episode starts from the one with the
    /// largest posterior variance; more candidates start, on average, where the learner is
    /// more uncertain.
    #[test]
    fn the_next_start_is_the_most_uncertain_of_the_drawn_dictionary_states() {
        let task = TaskSpec::builtin("fixed-zero-g").unwrap();
        let env = Environment::new(task).unwrap();
        let (estimators, starts) = learned_dictionary(&env);
        let Estimators::Opi(learner) = &estimators else { unreachable!() };
        let m = learner.len();
        assert!(m >= 5 && starts.learning.len() == m, "{m} dictionary states");
        let variances: Vec<f64> = (0..m).map(|i| learner.dictionary_variance(i).unwrap()).collect();
        let variance_of = |s: &ArmState| variances[starts.learning.iter().position(|d| d == s).unwrap()];
        let mut mean_variance = Vec::new();
        for candidates in [1, 10] {
            let mut rng = Xoshiro256PlusPlus::seed_from_u64(7);
            let mut total = 0.0;
            for _ in 0..200 {
                let mut draws = rng.clone();
                let drawn: Vec<usize> = (0..candidates).map(|_| (draws.next_u64() % m as u64) as usize).collect();
                let (start, from_initial) = starts.next(&estimators, &env, candidates, &mut rng);
                assert!(!from_initial);
                let most = drawn.iter().map(|&i| variances[i]).fold(f64::MIN, f64::max);
                assert_eq!(variance_of(&start), most, "the most uncertain of the drawn states {drawn:?}");
                total += most;
            }
            mean_variance.push(total / 200.0);
        }
        assert!(mean_variance[1] > mean_variance[0], "{mean_variance:?}");
    }

    /// Every method draws the paper's 10 dictionary states for the next start: fewer start
    /// less often where the learner is uncertain (see the test above).
    #[test]
    fn every_method_draws_the_papers_ten_start_candidates() {
        let task = TaskSpec::builtin("fixed-zero-g").unwrap();
        for method in [Method::Opi, Method::ActorCritic, Method::Sarsa] {
            assert_eq!(TrainSettings::from_task(&task, method, 1).start_candidates, 10, "{method:?}");
        }
    }

    /// The learner's own greedy decisions, which a frozen model must reproduce unless the
    /// decision was a near tie, carry the margin of the best score over the runner-up: never
    /// negative, or every decision would pass for a tie.
    #[test]
    fn the_learners_greedy_decisions_carry_their_margin_over_the_runner_up() {
        let env = Environment::new(TaskSpec::builtin("fixed-zero-g").unwrap()).unwrap();
        let (mut estimators, starts) = learned_dictionary(&env);
        let tests = TestSet { task: env.task().name.clone(), spec: env.task().test_states, states: starts.learning };
        let decisions = greedy_decisions(&Evaluator::new(&env, &tests), &mut estimators).unwrap();
        let Estimators::Opi(learner) = &mut estimators else { unreachable!() };
        let mut ws = env.workspace();
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(0);
        assert_eq!(decisions.len(), tests.states.len());
        for (state, &(action, margin)) in tests.states.iter().zip(&decisions) {
            let look = Lookahead::simulate(&env, state, false, &mut ws).unwrap();
            let c = look.choose(&mut **learner, DISCOUNT, EpsilonGreedy::GREEDY, &mut rng).unwrap();
            assert_eq!((action, margin), (c.action, c.best_score - c.runner_up.unwrap()));
            assert!(margin > 0.0, "{margin}");
        }
    }

    /// A drawn dictionary state that already touches the goal cannot start an episode: the
    /// draw is passed over, and when no draw is left the episode starts from the initial
    /// configuration.
    #[test]
    fn a_drawn_state_touching_the_goal_never_starts_an_episode() {
        let mut task = TaskSpec::builtin("fixed-zero-g").unwrap();
        let (estimators, starts) = learned_dictionary(&Environment::new(task.clone()).unwrap());
        let m = starts.learning.len();
        // The goal moved onto the tip of a dictionary state that alone touches it.
        let (touched, env) = (1..m)
            .rev()
            .find_map(|i| {
                let tip = *starts.learning[i].nodes().last().unwrap();
                task.goal.circle = crate::task::CircleSpec { x: tip[0], y: tip[1], radius: 1e-4 };
                let env = Environment::new(task.clone()).ok()?;
                let touching: Vec<usize> = (0..m).filter(|&j| env.in_contact(&starts.learning[j])).collect();
                (touching == [i]).then_some((i, env))
            })
            .expect("no dictionary state's tip is clear of the others");
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(3);
        let mut passed_over = 0;
        for _ in 0..100 {
            let drawn = (rng.clone().next_u64() % m as u64) as usize;
            let (start, from_initial) = starts.next(&estimators, &env, 1, &mut rng);
            if drawn == touched {
                passed_over += 1;
                assert!(from_initial && start == starts.initial, "the state on the goal was drawn and kept");
            } else {
                assert!(!from_initial && start == starts.learning[drawn]);
            }
        }
        assert!(passed_over > 0, "the state on the goal was never drawn");
    }

    /// The context of a test episode: sequential lookahead, no bonus.
    fn test_context<'a>(
        env: &'a Environment,
        timeout: TimeOut,
        rng: &'a mut Xoshiro256PlusPlus,
        starts: &'a mut StartStates,
        cancel: Option<&'a AtomicBool>,
    ) -> EpisodeContext<'a> {
        EpisodeContext { env, rng, starts, parallel: false, timeout, variance_bonus: 0.0, cancel }
    }

    /// One training episode of OPI or GPSARSA from the initial configuration, without a
    /// bonus, and the start-state bookkeeping it leaves.
    fn one_episode(
        env: &Environment,
        method: Method,
        epsilon: f64,
        cancel: Option<&AtomicBool>,
    ) -> (Result<EpisodeOutcome>, Estimators, StartStates) {
        let settings = TrainSettings::from_task(env.task(), method, 1);
        let mut estimators = Estimators::new(&settings, env).unwrap();
        let initial = env.model().initial_state();
        let mut starts = StartStates::new(initial.clone());
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(5);
        let mut cx = test_context(env, settings.timeout, &mut rng, &mut starts, cancel);
        let outcome = match &mut estimators {
            Estimators::Opi(l) => lookahead_episode(&mut cx, Acting::Own, l, &initial, epsilon),
            Estimators::Sarsa(q) => sarsa_episode(&mut cx, q, &initial, epsilon),
            Estimators::ActorCritic { .. } => unreachable!(),
        };
        (outcome, estimators, starts)
    }

    /// The simulator state kept for a dictionary point is the one the point was learned
    /// from, so that a start drawn there restarts the arm where the learner is uncertain;
    /// GPSARSA draws its starts from its own dictionary as OPI does.
    #[test]
    fn each_kept_start_state_is_the_state_of_its_dictionary_point() {
        let env = Environment::new(TaskSpec::builtin("fixed-zero-g").unwrap()).unwrap();
        for method in [Method::Opi, Method::Sarsa] {
            let (outcome, estimators, starts) = one_episode(&env, method, 0.5, None);
            outcome.unwrap();
            let learner = match &estimators {
                Estimators::Opi(l) => &**l,
                Estimators::Sarsa(q) => q.learner(),
                Estimators::ActorCritic { .. } => unreachable!(),
            };
            assert!(learner.len() >= 3 && starts.learning.len() == learner.len(), "{method:?}: {}", learner.len());
            for (i, state) in starts.learning.iter().enumerate() {
                let mut x = [0.0; STATE_DIM];
                assert!(env.scaling().apply(&env.features(state), &mut x));
                assert_eq!(learner.dictionary_point(i), Some(&x), "{method:?}: dictionary point {i}");
            }
            let (start, from_initial) = starts.next(&estimators, &env, 10, &mut Xoshiro256PlusPlus::seed_from_u64(2));
            assert!(!from_initial && starts.learning.contains(&start), "{method:?} started from the initial state");
        }
    }

    /// GPSARSA explores at every decision, not only at the first: with ε = 1 it never takes
    /// the action its estimate, as it stood at that decision, ranks first.
    #[test]
    fn gpsarsa_explores_at_every_decision() {
        let env = Environment::new(TaskSpec::builtin("fixed-zero-g").unwrap()).unwrap();
        let outcome = one_episode(&env, Method::Sarsa, 1.0, None).0.unwrap();
        assert!(outcome.actions.len() >= 3, "{:?}", outcome.actions);
        // The same transitions replayed into a fresh learner give its estimate at each decision.
        let Estimators::Sarsa(mut q) =
            Estimators::new(&TrainSettings::from_task(env.task(), Method::Sarsa, 1), &env).unwrap()
        else {
            unreachable!()
        };
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(0);
        let mut ws = env.workspace();
        let (mut state, mut reward) = (env.model().initial_state(), 0.0);
        for (i, &action) in outcome.actions.iter().enumerate() {
            let x = env.features(&state);
            let greedy = choose_by_q(&mut QByWeights(&mut q), &x, EpsilonGreedy::GREEDY, &mut rng).unwrap().action;
            assert_ne!(action, greedy, "decision {i} took the greedy action");
            if i == 0 {
                q.start_episode(&x, action).unwrap();
            } else {
                q.observe(reward, NextPair::Pair(&x, action)).unwrap();
            }
            let t = env.step(&state, action, &mut ws).unwrap();
            (state, reward) = (t.state, t.reward);
        }
    }

    /// Touching the obstacle ends an episode but is no success: only goals lower ε and count
    /// as successes in the log.
    #[test]
    fn an_episode_ended_by_the_obstacle_is_no_success() {
        let mut task = TaskSpec::builtin("fixed-zero-g").unwrap();
        // Rewarded above a step, the obstacle is what the untrained lookahead heads for;
        // GPSARSA's untrained Q̂ ≡ 0 takes action 0, whose first step is made to reach it.
        task.rewards.obstacle = 5.0;
        let env = obstacle_on_the_first_step_of_action_zero(task);
        for method in [Method::Opi, Method::Sarsa] {
            let outcome = one_episode(&env, method, 0.0, None).0.unwrap();
            assert_eq!(outcome.actions.len(), 1, "{method:?}: {:?}", outcome.actions);
            let t = env.step(&env.model().initial_state(), outcome.actions[0], &mut env.workspace()).unwrap();
            assert!(matches!(t.outcome, Outcome::Obstacle { .. }), "{method:?}: {:?}", t.outcome);
            assert!(!outcome.success && !outcome.failure, "{method:?}: the obstacle counted as a success");
        }
    }

    /// `task` with an obstacle that action 0's first step from the initial configuration
    /// touches.
    fn obstacle_on_the_first_step_of_action_zero(task: TaskSpec) -> Environment {
        let plain = Environment::new(task.clone()).unwrap();
        let start = plain.model().initial_state();
        for l in crate::env::first_step_landings(&plain, 0) {
            let mut with = task.clone();
            with.obstacle = Some(crate::task::CircleSpec { x: l.at[0], y: l.at[1], radius: 0.2 * l.moved });
            // Circles that touch the initial arm or the goal are not tasks.
            let Ok(env) = Environment::new(with) else { continue };
            if matches!(env.step(&start, 0, &mut env.workspace()).unwrap().outcome, Outcome::Obstacle { .. }) {
                return env;
            }
        }
        panic!("no obstacle on the first step of action 0");
    }

    /// Actor-critic with an actor evaluates and freezes the critic from its
    /// `swap_min_episodes`-th episode in the phase on, and the actor before that.
    #[test]
    fn the_critic_stands_for_the_run_from_its_minimum_phase_on() {
        let env = Environment::new(TaskSpec::builtin("fixed-zero-g").unwrap()).unwrap();
        let mut settings = TrainSettings::from_task(env.task(), Method::ActorCritic, 1);
        settings.swap_min_episodes = 3;
        let learned = || {
            let mut l = new_state_learner(&settings, &env).unwrap();
            l.start_episode(&env.features(&env.model().initial_state())).unwrap();
            l.observe(-1.0, Next::Terminal).unwrap();
            l
        };
        for (phase_episodes, actor_evaluated) in [(0, true), (2, true), (3, false), (4, false)] {
            let estimators = Estimators::ActorCritic {
                actor: Some(learned()),
                critic: learned(),
                phase_episodes,
                min_phase: settings.swap_min_episodes,
            };
            let Estimators::ActorCritic { actor: Some(actor), critic, .. } = &estimators else { unreachable!() };
            let Policy::State(evaluated) = estimators.policy() else { panic!("an untrained policy") };
            let want: &StateLearner = if actor_evaluated { actor } else { critic };
            assert!(std::ptr::eq(evaluated, want), "phase episode {phase_episodes}: the wrong estimator");
        }
    }

    /// After a swap the actor's values choose the actions, not the critic's: acting on the
    /// critic would make the paired method optimistic policy iteration again.
    #[test]
    fn the_actor_chooses_the_actions_the_critic_learns_from() {
        let env = Environment::new(TaskSpec::builtin("fixed-zero-g").unwrap()).unwrap();
        let settings = TrainSettings::from_task(env.task(), Method::ActorCritic, 1);
        let initial = env.model().initial_state();
        let mut ws = env.workspace();
        let look = Lookahead::simulate(&env, &initial, false, &mut ws).unwrap();
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(1);
        let on_rewards =
            look.choose(&mut Zero { actions: env.action_count() }, DISCOUNT, EpsilonGreedy::GREEDY, &mut rng).unwrap();
        // An actor that has seen another action's successor lead to the goal.
        let favoured = (on_rewards.action + 1) % env.action_count();
        let mut actor = new_state_learner(&settings, &env).unwrap();
        actor.start_episode(&env.features(&initial)).unwrap();
        actor.observe(-1.0, Next::State(&env.features(&look.transition(favoured).state))).unwrap();
        actor.observe(10.0, Next::Terminal).unwrap();
        let by_actor = choose_with(&look, &mut actor, 0.0, EpsilonGreedy::GREEDY, &mut rng).unwrap();
        assert_ne!(by_actor.action, on_rewards.action, "the actor must decide otherwise than V̂ ≡ 0");
        let mut critic = new_state_learner(&settings, &env).unwrap();
        let mut starts = StartStates::new(initial.clone());
        let mut cx = test_context(&env, settings.timeout, &mut rng, &mut starts, None);
        let outcome = lookahead_episode(&mut cx, Acting::Actor(&mut actor), &mut critic, &initial, 0.0).unwrap();
        assert_eq!(outcome.actions[0], by_actor.action);
        assert!(!critic.is_empty(), "the critic learned from the actor's episode");
    }

    /// Training scores a running successor by r + V̂(x′) + β·σ(x′) and a terminal one (the
    /// goal) by its reward alone, its value being known; β = 0 is the paper's r + V̂(x′).
    #[test]
    fn the_exploration_score_adds_the_bonus_to_running_successors_only() {
        let task = TaskSpec::builtin("fixed-zero-g").unwrap();
        let env = Environment::new(task.clone()).unwrap();
        let mut learner = new_state_learner(&TrainSettings::from_task(&task, Method::Opi, 1), &env).unwrap();
        let mut ws = env.workspace();
        let start = env.model().initial_state();
        let steps: Vec<Transition> = (0..2).map(|a| env.step(&start, a, &mut ws).unwrap()).collect();
        // One episode learned, so that V̂ and σ at the running successor are not the prior's.
        learner.start_episode(&env.features(&start)).unwrap();
        learner.observe(-1.0, Next::State(&env.features(&steps[1].state))).unwrap();
        learner.observe(10.0, Next::Terminal).unwrap();
        let running = steps[1].clone();
        assert!(matches!(running.outcome, Outcome::Running));
        let goal = Transition { reward: 10.0, outcome: Outcome::Goal { time: 0.1 }, ..steps[0].clone() };
        let look = Lookahead::from_transitions(vec![goal, running.clone()]);
        let x = env.features(&running.state);
        let p = learner.posterior(&x).unwrap();
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(1);
        for bonus in [0.0, 0.5, 1e3] {
            let expected = running.reward + p.mean + bonus * p.variance.sqrt();
            let c = choose_with(&look, &mut learner, bonus, EpsilonGreedy::GREEDY, &mut rng).unwrap();
            let mut scores = [c.best_score, c.runner_up.unwrap()];
            scores.sort_by(f64::total_cmp);
            let mut want = [10.0, expected];
            want.sort_by(f64::total_cmp);
            assert!(
                (scores[0] - want[0]).abs() < 1e-9 && (scores[1] - want[1]).abs() < 1e-9,
                "β = {bonus}: {scores:?} vs {want:?}"
            );
            assert!(scores.contains(&10.0), "the goal scores its reward exactly");
        }
        assert!(
            p.variance > 0.0 && running.reward + p.mean + 1e3 * p.variance.sqrt() > 10.0,
            "the bonus can outbid the goal"
        );
    }

    /// The largest capacity needs two packed 65535-point f64 triangles, 34.4 GB.
    #[test]
    fn a_capacity_beyond_the_machine_is_refused_before_any_work() {
        assert_eq!(crate::learner_storage::triangle_bytes(65535), 16 * (65535 * 65536 / 2));
        let err = check_learner_memory(65535, 1, Some(24_000_000_000)).unwrap_err().to_string();
        assert!(err.contains("of 65535 needs at least 34.4 GB") && err.contains("machine's 24.0 GB"), "{err}");
        // Two learners (the paired actor-critic) need twice as much.
        let half = crate::learner_storage::triangle_bytes(30_000);
        assert!(check_learner_memory(30_000, 1, Some(half)).is_ok());
        assert!(check_learner_memory(30_000, 2, Some(half)).is_err());
        // Where the system does not tell, nothing is refused.
        assert!(check_learner_memory(65535, 2, None).is_ok());
        let available = crate::learner_storage::memory_and_swap_bytes();
        assert!(cfg!(not(target_os = "linux")) || available.is_some_and(|b| b > 0), "{available:?}");
    }

    /// Every shipped task passes the scale check at its own settings; scales or an
    /// amplitude that would overflow the shipped f32 model are refused up front, by name.
    #[test]
    fn the_scale_check_passes_the_shipped_tasks_and_names_what_overflows() {
        let mut tasks: Vec<TaskSpec> =
            crate::task::BUILTIN_TASKS.iter().map(|n| TaskSpec::builtin(n).unwrap()).collect();
        let tasks_dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../tasks");
        for dir in std::fs::read_dir(tasks_dir).unwrap().map(|e| e.unwrap().path()).filter(|p| p.is_dir()) {
            for file in std::fs::read_dir(dir).unwrap().map(|e| e.unwrap().path()) {
                tasks.push(TaskSpec::load(&file).unwrap());
            }
        }
        assert_eq!(tasks.len(), 8, "the four built-in tasks and the four paper-si task files");
        for task in &tasks {
            let env = Environment::new(task.clone()).unwrap();
            for method in [Method::Opi, Method::ActorCritic, Method::Sarsa] {
                TrainSettings::from_task(task, method, 1).check_scale(&env).unwrap();
            }
        }
        let task = &tasks[0];
        let env = Environment::new(task.clone()).unwrap();
        let refused = |settings: &TrainSettings, env: &Environment, needle: &str| {
            let message = settings.check_scale(env).unwrap_err().to_string();
            assert!(message.contains(needle), "{message}");
        };
        let mut settings = TrainSettings::from_task(task, Method::Opi, 1);
        settings.kernel_amplitude = 3e38;
        refused(&settings, &env, "`kernel_amplitude`");
        let mut settings = TrainSettings::from_task(task, Method::Opi, 1);
        settings.variance_bonus = 1e308;
        refused(&settings, &env, "`variance_bonus`");
        for scale in [3e38, 1e10] {
            let mut fast = task.clone();
            fast.features.velocity_scale = scale;
            let env = Environment::new(fast.clone()).unwrap();
            refused(&TrainSettings::from_task(&fast, Method::Opi, 1), &env, "`velocity_scale`");
        }
    }

    /// A raised cancel flag stops a training episode at its next decision (it once waited
    /// for the whole episode, which a long task turns into minutes).
    #[test]
    fn a_raised_cancel_flag_stops_a_training_episode_at_its_next_decision() {
        let task = TaskSpec::builtin("fixed-zero-g").unwrap();
        let env = Environment::new(task.clone()).unwrap();
        for (method, raised) in [(Method::Opi, true), (Method::Sarsa, true), (Method::Opi, false)] {
            let cancel = AtomicBool::new(raised);
            let (outcome, _, _) = one_episode(&env, method, 0.2, Some(&cancel));
            match outcome {
                Err(e) => assert!(raised && e.is::<Cancelled>(), "{method:?}: {e:#}"),
                Ok(o) => assert!(!raised && !o.actions.is_empty(), "{method:?}: the episode ran although cancelled"),
            }
        }
    }
}
