//! The paper's evaluation protocol: a fixed set of test start states, made by a long
//! random-action run from the initial configuration, and the greedy policy run from each of
//! them for one episode (success rate and mean time to goal).

use anyhow::{Context, Result, ensure};
use rand_core::{Rng, SeedableRng};
use rand_xoshiro::Xoshiro256PlusPlus;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::arm::ArmState;
use crate::controller::Controller;
use crate::env::{Environment, Outcome};
use crate::task::TestStateSpec;

/// The evaluation start states of a task, with the protocol that made them.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TestSet {
    /// Task name.
    pub task: String,
    /// The protocol parameters.
    pub spec: TestStateSpec,
    /// The start states.
    pub states: Vec<ArmState>,
}

impl TestSet {
    /// Runs `spec.run_decisions` uniformly random actions from the initial configuration and
    /// samples `spec.count` distinct decision times after the warm-up (seeded), skipping
    /// states that already touch the goal or the obstacle. The run itself passes through
    /// contacts (it is not an episode); a failed simulation step restarts it from the initial
    /// configuration.
    pub fn generate(env: &Environment, spec: &TestStateSpec) -> Result<TestSet> {
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(spec.seed);
        let mut ws = env.workspace();
        let initial = env.model().initial_state();
        let mut state = initial.clone();
        let mut candidates = Vec::new();
        for t in 0..spec.run_decisions {
            let action = (rng.next_u32() as usize) % env.action_count();
            state = env.step_free(&state, action, &mut ws).unwrap_or_else(|_| initial.clone());
            if t >= spec.warmup_decisions && !env.in_contact(&state) {
                candidates.push(state.clone());
            }
        }
        ensure!(
            candidates.len() >= spec.count,
            "the random run gave only {} usable states for {} test states; lengthen run_decisions",
            candidates.len(),
            spec.count
        );
        // A partial Fisher–Yates shuffle picks `count` distinct times uniformly.
        for i in 0..spec.count {
            let j = i + (rng.next_u64() % (candidates.len() - i) as u64) as usize;
            candidates.swap(i, j);
        }
        candidates.truncate(spec.count);
        Ok(TestSet { task: env.task().name.clone(), spec: *spec, states: candidates })
    }

    /// Reads a test set written by [`TestSet::save`].
    pub fn load(path: &std::path::Path) -> Result<TestSet> {
        let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
        serde_json::from_str(&text).with_context(|| format!("parsing test states {}", path.display()))
    }

    /// The JSON form.
    pub fn to_json(&self) -> Result<String> {
        Ok(serde_json::to_string(self)?)
    }
}

/// The result of one greedy episode.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeResult {
    /// The goal was reached.
    pub success: bool,
    /// The obstacle was touched.
    pub obstacle: bool,
    /// A simulation step failed.
    pub failure: bool,
    /// Time until the episode ended (goal, obstacle, failure or time-out), in seconds on the
    /// paper's clock (each decision interval counts 0.4 s; see
    /// [`EpisodeSpec::paper_seconds_per_unit`](crate::task::EpisodeSpec::paper_seconds_per_unit)).
    pub time: f64,
    /// The actions taken.
    pub actions: Vec<usize>,
    /// Sum of rewards.
    pub total_reward: f64,
}

/// Runs one greedy episode of at most the task's episode length from `start`.
pub fn run_episode(env: &Environment, controller: &Controller<'_>, start: &ArmState) -> Result<EpisodeResult> {
    let mut ws = env.workspace();
    let episode = env.task().episode;
    let (interval, to_seconds) = (episode.decision_interval, episode.paper_seconds_per_unit());
    let mut state = start.clone();
    let mut result = EpisodeResult {
        success: false,
        obstacle: false,
        failure: false,
        time: 0.0,
        actions: vec![],
        total_reward: 0.0,
    };
    for _ in 0..env.task().episode.max_decisions() {
        let decision = controller.decide(env, &state, &mut ws)?;
        result.actions.push(decision.choice.action);
        result.total_reward += decision.transition.reward;
        match decision.transition.outcome {
            Outcome::Running => {
                result.time += interval * to_seconds;
                state = decision.transition.state;
            }
            Outcome::Goal { time } => {
                result.time += time * to_seconds;
                result.success = true;
                return Ok(result);
            }
            Outcome::Obstacle { time } => {
                result.time += time * to_seconds;
                result.obstacle = true;
                return Ok(result);
            }
            Outcome::Failure(_) => {
                result.failure = true;
                return Ok(result);
            }
        }
    }
    Ok(result)
}

/// Averages over the test set.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Evaluation {
    /// Fraction of test states from which the goal was reached.
    pub success_rate: f64,
    /// Mean episode duration over all test states (paper seconds), a failure counting as the
    /// full episode, as in the paper's learning curves.
    pub mean_time_to_goal_s: f64,
    /// Mean time to goal over the successful episodes only.
    pub mean_time_successful_s: Option<f64>,
    /// Episodes that hit the obstacle.
    pub obstacle_hits: usize,
    /// Episodes whose simulation failed.
    pub failures: usize,
    /// Per test state.
    pub episodes: Vec<EpisodeResult>,
}

/// Runs the greedy controller from every test state, in parallel on the rayon pool. The
/// result does not depend on the number of threads: each episode is a pure function of its
/// start state, and results are collected in test-state order.
pub fn evaluate(env: &Environment, controller: &Controller<'_>, tests: &TestSet) -> Result<Evaluation> {
    let episodes: Vec<EpisodeResult> =
        tests.states.par_iter().map(|s| run_episode(env, controller, s)).collect::<Result<_>>()?;
    let episode = env.task().episode;
    let full = episode.duration * episode.paper_seconds_per_unit();
    let n = episodes.len().max(1) as f64;
    let successes: Vec<&EpisodeResult> = episodes.iter().filter(|e| e.success).collect();
    let mean_time_to_goal_s = episodes.iter().map(|e| if e.success { e.time } else { full }).sum::<f64>() / n;
    let mean_time_successful_s =
        (!successes.is_empty()).then(|| successes.iter().map(|e| e.time).sum::<f64>() / successes.len() as f64);
    Ok(Evaluation {
        success_rate: successes.len() as f64 / n,
        mean_time_to_goal_s,
        mean_time_successful_s,
        obstacle_hits: episodes.iter().filter(|e| e.obstacle).count(),
        failures: episodes.iter().filter(|e| e.failure).count(),
        episodes,
    })
}
