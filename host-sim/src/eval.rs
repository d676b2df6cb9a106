//! The paper's evaluation protocol: a fixed set of test start states, made by a long
//! random-action run from the initial configuration, and the greedy policy run from each of
//! them for one episode (success rate and mean time to goal).
//!
//! Evaluations during a training run go through an [`Evaluator`], which keeps a successor
//! cache: the simulator is pure and the test states are fixed, so the state reached from
//! test state i after the actions a₁…a_k, and the lookahead simulated there, depend on
//! (i, a₁…a_k) only. The cache is a tree per test state keyed by that action prefix; an
//! evaluation of a greedy policy that has not changed along a path simulates nothing, only
//! the value queries run again. Results are bit-identical with and without the cache, and
//! for any number of threads (each episode is a pure function of its start state and the
//! controller; episodes are collected in test-state order).

use std::path::Path;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, PoisonError};

use anyhow::{Context, Result, bail, ensure};
use gptd_core::Choice;
use rand_core::{Rng, SeedableRng};
use rand_xoshiro::Xoshiro256PlusPlus;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::arm::{ArmState, Workspace};
use crate::controller::Controller;
use crate::env::{Environment, Explored, Outcome, Transition};
use crate::lookahead::Lookahead;
use crate::task::TestStateSpec;

/// The evaluation start states of a task, with the protocol that made them.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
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
    /// samples `spec.count` distinct decision times (seeded) at least `spec.warmup_decisions`
    /// decisions after the last (re)start, skipping states that touch the goal or the
    /// obstacle. The run is not an episode: it passes through the goal. It does not pass
    /// through the obstacle, though: touching it (at any substep) restarts the run from the
    /// initial configuration, as does a failed simulation step, so every test state is
    /// reachable from the initial configuration without touching the obstacle.
    pub fn generate(env: &Environment, spec: &TestStateSpec) -> Result<TestSet> {
        Self::generate_unless_cancelled(env, spec, &AtomicBool::new(false))
    }

    /// [`TestSet::generate`], stopping with [`Cancelled`] within one decision interval of
    /// `cancel` being raised (the random run of a `paper-si` task takes seconds).
    pub fn generate_unless_cancelled(env: &Environment, spec: &TestStateSpec, cancel: &AtomicBool) -> Result<TestSet> {
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(spec.seed);
        let mut ws = env.workspace();
        let initial = env.model().initial_state();
        let mut state = initial.clone();
        let mut since_restart = 0usize;
        let mut candidates = Vec::new();
        let (mut failures, mut obstacle_hits, mut touching, mut first_failure) = (0usize, 0usize, 0usize, None);
        for _ in 0..spec.run_decisions {
            if cancel.load(Ordering::Relaxed) {
                return Err(Cancelled.into());
            }
            let action = (rng.next_u32() as usize) % env.action_count();
            let restart = match env.explore_step(&state, action, &mut ws) {
                Ok(Explored::Moved(next)) => {
                    state = next;
                    since_restart += 1;
                    false
                }
                Ok(Explored::HitObstacle) => {
                    obstacle_hits += 1;
                    true
                }
                Err(e) => {
                    failures += 1;
                    first_failure.get_or_insert(e);
                    true
                }
            };
            if restart {
                state = initial.clone();
                since_restart = 0;
            }
            if since_restart > spec.warmup_decisions {
                if env.in_contact(&state) {
                    touching += 1;
                } else {
                    candidates.push(state.clone());
                }
            }
        }
        if candidates.len() < spec.count {
            // Say why: a simulator that fails (unstable settings) or an obstacle in the way
            // is not cured by a longer run.
            let mut why = String::new();
            if let Some(e) = &first_failure {
                why += &format!(
                    "; {failures} of its {} steps failed in the simulator (first: {e:#}): check the arm settings",
                    spec.run_decisions
                );
            }
            if obstacle_hits > 0 {
                why += &format!("; it touched the obstacle {obstacle_hits} times");
            }
            if touching > 0 {
                why += &format!("; {touching} states after the warm-up touched the goal (or the obstacle)");
            }
            bail!(
                "the random run gave only {} usable states for {} test states{why}; lengthen run_decisions \
                 if the arm is otherwise sound",
                candidates.len(),
                spec.count
            );
        }
        // A partial Fisher–Yates shuffle picks `count` distinct times uniformly.
        for i in 0..spec.count {
            let j = i + (rng.next_u64() % (candidates.len() - i) as u64) as usize;
            candidates.swap(i, j);
        }
        candidates.truncate(spec.count);
        Ok(TestSet { task: env.task().name.clone(), spec: *spec, states: candidates })
    }

    /// Reads a test set written as [`TestSet::to_json`] and checks it against `env`
    /// ([`TestSet::check`]).
    pub fn load(path: &Path, env: &Environment) -> Result<TestSet> {
        let text = crate::input::read_text(path)?;
        let set: TestSet =
            serde_json::from_str(&text).with_context(|| format!("parsing test states {}", path.display()))?;
        set.check(env).with_context(|| format!("test states {}", path.display()))?;
        Ok(set)
    }

    /// Checks that the set belongs to `env`'s task: same task name and test-state protocol,
    /// as many states as the protocol says (at least one), and every state valid for the
    /// task's arm (node count, finite values, no inverted compartment, consistent base) and
    /// clear of the goal and the obstacle.
    pub fn check(&self, env: &Environment) -> Result<()> {
        let task = env.task();
        ensure!(self.task == task.name, "the test states belong to task `{}`, not `{}`", self.task, task.name);
        ensure!(
            self.spec == task.test_states,
            "the test states were made with protocol ({}), task `{}` specifies ({})",
            self.spec,
            task.name,
            task.test_states
        );
        ensure!(!self.states.is_empty(), "there are no test states");
        ensure!(
            self.states.len() == self.spec.count,
            "{} test states, but the protocol makes {}",
            self.states.len(),
            self.spec.count
        );
        for (i, s) in self.states.iter().enumerate() {
            env.model().check_state(s).with_context(|| format!("test state {i} does not fit task `{}`", task.name))?;
            ensure!(!env.in_contact(s), "test state {i} already touches the goal or the obstacle");
        }
        Ok(())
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

impl Evaluation {
    fn of(env: &Environment, episodes: Vec<EpisodeResult>) -> Evaluation {
        let episode = env.task().episode;
        let full = episode.duration * episode.paper_seconds_per_unit();
        let n = episodes.len().max(1) as f64;
        let successes: Vec<&EpisodeResult> = episodes.iter().filter(|e| e.success).collect();
        let mean_time_to_goal_s = episodes.iter().map(|e| if e.success { e.time } else { full }).sum::<f64>() / n;
        let mean_time_successful_s =
            (!successes.is_empty()).then(|| successes.iter().map(|e| e.time).sum::<f64>() / successes.len() as f64);
        Evaluation {
            success_rate: successes.len() as f64 / n,
            mean_time_to_goal_s,
            mean_time_successful_s,
            obstacle_hits: episodes.iter().filter(|e| e.obstacle).count(),
            failures: episodes.iter().filter(|e| e.failure).count(),
            episodes,
        }
    }
}

/// An evaluation stopped early because its cancel flag was raised.
#[derive(Debug, thiserror::Error)]
#[error("evaluation cancelled")]
pub struct Cancelled;

/// [`Cancelled`] if `cancel` is given and raised: the one check of evaluation, its episodes
/// and training episodes.
pub(crate) fn check_cancel(cancel: Option<&AtomicBool>) -> Result<()> {
    if raised(cancel) { Err(Cancelled.into()) } else { Ok(()) }
}

fn raised(cancel: Option<&AtomicBool>) -> bool {
    cancel.is_some_and(|c| c.load(Ordering::Relaxed))
}

/// Runs one greedy episode of at most the task's episode length from `start` (no cache).
pub fn run_episode(env: &Environment, controller: &Controller<'_>, start: &ArmState) -> Result<EpisodeResult> {
    episode(env, controller, start, None, None)
}

/// How one uniformly random episode from every test state ended: goals and obstacle hits.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RandomPolicyOutcome {
    /// Episodes that reached the goal.
    pub goals: usize,
    /// Episodes that touched the obstacle.
    pub obstacles: usize,
}

/// A uniformly random policy (seeded) from every test state, the chance baseline of a task.
pub fn random_policy(env: &Environment, tests: &TestSet, seed: u64) -> Result<RandomPolicyOutcome> {
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(seed);
    let mut ws = env.workspace();
    let mut out = RandomPolicyOutcome { goals: 0, obstacles: 0 };
    for start in &tests.states {
        let mut state = start.clone();
        for _ in 0..env.task().episode.max_decisions() {
            let t = env.step(&state, rng.next_u32() as usize % env.action_count(), &mut ws)?;
            match t.outcome {
                Outcome::Running => state = t.state,
                Outcome::Goal { .. } => {
                    out.goals += 1;
                    break;
                }
                Outcome::Obstacle { .. } => {
                    out.obstacles += 1;
                    break;
                }
                Outcome::Failure(_) => break,
            }
        }
    }
    Ok(out)
}

/// Runs the greedy controller from every test state, in parallel on the rayon pool, without
/// a cache or a cancel flag (see [`Evaluator`] for those).
pub fn evaluate(env: &Environment, controller: &Controller<'_>, tests: &TestSet) -> Result<Evaluation> {
    Evaluator::new(env, tests).without_cache().evaluate(controller)
}

/// Cache nodes unused for this many evaluations are dropped, which bounds the cache to about
/// `KEEP_GENERATIONS × test states × decisions per episode` lookaheads (≈ 5 KB each with six
/// actions: some 20 MB for the paper's 100 test states) while keeping the paths of recent
/// policies, which later greedy policies mostly follow again.
const KEEP_GENERATIONS: u64 = 4;

/// The successors met along one test state's evaluation episodes: a node is the state after
/// an action prefix, its children the nodes one action deeper.
struct Node {
    last_used: u64,
    /// Every action's successor (state-value controllers need them all).
    lookahead: Option<Arc<Lookahead>>,
    /// Successors simulated one at a time (state-action controllers simulate only the action
    /// they take).
    single: Vec<Option<Transition>>,
    children: Vec<Option<Box<Node>>>,
}

impl Node {
    fn new(actions: usize) -> Node {
        Node {
            last_used: 0,
            lookahead: None,
            single: vec![None; actions],
            children: (0..actions).map(|_| None).collect(),
        }
    }

    fn lookahead(
        &mut self,
        env: &Environment,
        state: &ArmState,
        ws: &mut Workspace,
        simulated: &AtomicU64,
    ) -> Result<Arc<Lookahead>> {
        if let Some(look) = &self.lookahead {
            return Ok(Arc::clone(look));
        }
        simulated.fetch_add(env.action_count() as u64, Ordering::Relaxed);
        // Serial: the caller holds this tree's lock, and a rayon task that waits on other
        // tasks while holding it could be handed a task that needs the same lock.
        let look = Arc::new(Lookahead::simulate(env, state, false, ws)?);
        self.single.iter_mut().for_each(|s| *s = None);
        self.lookahead = Some(Arc::clone(&look));
        Ok(look)
    }

    /// The same decision as [`Controller::decide`] at `state`, from cached successors where
    /// possible.
    fn decide(
        &mut self,
        env: &Environment,
        controller: &Controller<'_>,
        state: &ArmState,
        ws: &mut Workspace,
        simulated: &AtomicU64,
    ) -> Result<(Choice<f64>, Transition)> {
        if controller.uses_q_values() {
            let choice = controller.choose_by_q(&env.features(state))?;
            let a = choice.action;
            if let Some(look) = &self.lookahead {
                return Ok((choice, look.transition(a).clone()));
            }
            if self.single[a].is_none() {
                simulated.fetch_add(1, Ordering::Relaxed);
                self.single[a] = Some(env.step(state, a, ws)?);
            }
            let t = self.single[a].clone().context("cached successor")?;
            Ok((choice, t))
        } else {
            let look = self.lookahead(env, state, ws, simulated)?;
            let choice = controller.choose_by_lookahead(&look)?;
            Ok((choice, look.transition(choice.action).clone()))
        }
    }

    fn child(&mut self, action: usize) -> &mut Node {
        let actions = self.children.len();
        self.children[action].get_or_insert_with(|| Box::new(Node::new(actions)))
    }

    fn prune(&mut self, generation: u64) {
        for slot in &mut self.children {
            if let Some(child) = slot {
                if child.last_used + KEEP_GENERATIONS <= generation {
                    *slot = None;
                } else {
                    child.prune(generation);
                }
            }
        }
    }
}

/// Where an episode's successors come from: a cache tree (with the generation that marks
/// the nodes in use and a counter of simulated intervals), or fresh simulation.
struct CacheCursor<'n> {
    node: &'n mut Node,
    generation: u64,
    simulated: &'n AtomicU64,
}

/// One greedy episode from `start`; with a cursor, successors come from (and go into) the
/// cache tree it points into. A raised `cancel` stops it at the next decision.
fn episode(
    env: &Environment,
    controller: &Controller<'_>,
    start: &ArmState,
    cursor: Option<CacheCursor<'_>>,
    cancel: Option<&AtomicBool>,
) -> Result<EpisodeResult> {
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
    let (generation, simulated) = cursor.as_ref().map_or((0, None), |c| (c.generation, Some(c.simulated)));
    let mut node = cursor.map(|c| c.node);
    for _ in 0..episode.max_decisions() {
        check_cancel(cancel)?;
        let (choice, transition) = match (node.as_deref_mut(), simulated) {
            (Some(n), Some(simulated)) => {
                n.last_used = generation;
                n.decide(env, controller, &state, &mut ws, simulated)?
            }
            _ => {
                let d = controller.decide(env, &state, &mut ws)?;
                (d.choice, d.transition)
            }
        };
        result.actions.push(choice.action);
        result.total_reward += transition.reward;
        match transition.outcome {
            Outcome::Running => {
                result.time += interval * to_seconds;
                state = transition.state;
                node = node.map(|n| n.child(choice.action));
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

/// Evaluations on one test set: parallel over test states, with a successor cache shared by
/// all evaluations (on by default) and an optional cancel flag, checked before each test
/// state's episode and at each of its decisions.
pub struct Evaluator<'a> {
    env: &'a Environment,
    tests: &'a TestSet,
    cache: Option<Vec<Mutex<Node>>>,
    generation: AtomicU64,
    cancel: Option<&'a AtomicBool>,
    simulated: AtomicU64,
}

impl<'a> Evaluator<'a> {
    /// An evaluator with a successor cache and no cancel flag.
    pub fn new(env: &'a Environment, tests: &'a TestSet) -> Evaluator<'a> {
        let cache = tests.states.iter().map(|_| Mutex::new(Node::new(env.action_count()))).collect();
        Evaluator {
            env,
            tests,
            cache: Some(cache),
            generation: AtomicU64::new(0),
            cancel: None,
            simulated: AtomicU64::new(0),
        }
    }

    /// Simulates every successor afresh (same results, only slower).
    pub fn without_cache(mut self) -> Self {
        self.cache = None;
        self
    }

    /// Stops evaluations with [`Cancelled`] once `cancel` is raised.
    pub fn with_cancel(mut self, cancel: &'a AtomicBool) -> Self {
        self.cancel = Some(cancel);
        self
    }

    /// The environment.
    pub fn env(&self) -> &'a Environment {
        self.env
    }

    /// The test states.
    pub fn tests(&self) -> &'a TestSet {
        self.tests
    }

    /// Decision intervals the cache has simulated so far (0 without a cache): what its
    /// evaluations cost beyond the value queries.
    pub fn simulated_intervals(&self) -> u64 {
        self.simulated.load(Ordering::Relaxed)
    }

    /// True once the cancel flag is raised.
    pub fn cancelled(&self) -> bool {
        raised(self.cancel)
    }

    /// The cancel flag, for work done beside the evaluations (training episodes).
    pub(crate) fn cancel_flag(&self) -> Option<&'a AtomicBool> {
        self.cancel
    }

    fn tree(&self, i: usize) -> Option<std::sync::MutexGuard<'_, Node>> {
        // A panic while a tree was locked leaves at worst a node without some successors,
        // which are simulated again: the tree stays usable.
        self.cache.as_ref().map(|c| c[i].lock().unwrap_or_else(PoisonError::into_inner))
    }

    /// Runs the greedy controller from every test state.
    pub fn evaluate(&self, controller: &Controller<'_>) -> Result<Evaluation> {
        let generation = self.generation.load(Ordering::Relaxed) + 1;
        let episodes: Vec<EpisodeResult> = (0..self.tests.states.len())
            .into_par_iter()
            .map(|i| {
                check_cancel(self.cancel)?;
                let start = &self.tests.states[i];
                match self.tree(i) {
                    Some(mut root) => {
                        let cursor = CacheCursor { node: &mut root, generation, simulated: &self.simulated };
                        episode(self.env, controller, start, Some(cursor), self.cancel)
                    }
                    None => episode(self.env, controller, start, None, self.cancel),
                }
            })
            .collect::<Result<_>>()?;
        if let Some(cache) = &self.cache {
            self.generation.store(generation, Ordering::Relaxed);
            cache.par_iter().for_each(|t| t.lock().unwrap_or_else(PoisonError::into_inner).prune(generation));
        }
        Ok(Evaluation::of(self.env, episodes))
    }

    /// All actions' successors of test state `i` (cached).
    pub fn root_lookahead(&self, i: usize) -> Result<Arc<Lookahead>> {
        let start = &self.tests.states[i];
        let mut ws = self.env.workspace();
        match self.tree(i) {
            Some(mut root) => root.lookahead(self.env, start, &mut ws, &self.simulated),
            None => Ok(Arc::new(Lookahead::simulate(self.env, start, false, &mut ws)?)),
        }
    }

    /// The first greedy choice of each controller on every test state (`[state][controller]`),
    /// in parallel over test states, all from one lookahead per state.
    pub fn first_choices(&self, controllers: &[&Controller<'_>]) -> Result<Vec<Vec<Choice<f64>>>> {
        let needs_lookahead = controllers.iter().any(|c| !c.uses_q_values());
        (0..self.tests.states.len())
            .into_par_iter()
            .map(|i| {
                check_cancel(self.cancel)?;
                let look = if needs_lookahead { Some(self.root_lookahead(i)?) } else { None };
                let x = self.env.features(&self.tests.states[i]);
                controllers
                    .iter()
                    .map(|c| match &look {
                        Some(look) if !c.uses_q_values() => c.choose_by_lookahead(look),
                        _ => c.choose_by_q(&x),
                    })
                    .collect()
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::task::TaskSpec;

    /// A raised cancel flag stops a greedy episode at its next decision, not after all of
    /// them: raised before the first, it stops the episode before anything is simulated
    /// (the successor cache counts every simulated interval).
    #[test]
    fn a_raised_cancel_flag_stops_an_evaluation_episode() {
        let task = TaskSpec::builtin("fixed-zero-g").unwrap();
        let env = Environment::new(task).unwrap();
        let controller = Controller::untrained(&env, false);
        let start = env.model().initial_state();
        let tests =
            TestSet { task: env.task().name.clone(), spec: env.task().test_states, states: vec![start.clone()] };
        let evaluator = Evaluator::new(&env, &tests);
        let run = |raised: bool| {
            let mut root = evaluator.tree(0).unwrap();
            let cursor = CacheCursor { node: &mut root, generation: 1, simulated: &evaluator.simulated };
            episode(&env, &controller, &start, Some(cursor), Some(&AtomicBool::new(raised)))
        };
        let err = run(true).unwrap_err();
        assert!(err.is::<Cancelled>(), "{err:#}");
        assert_eq!(evaluator.simulated_intervals(), 0, "a cancelled episode simulated nothing");
        let ran = run(false).unwrap();
        assert!(!ran.actions.is_empty());
        assert!(evaluator.simulated_intervals() > 0);
    }

    /// The evaluation statistics: the rate counts goals only (an obstacle hit or a failed
    /// simulation is a miss), the mean time counts every miss as the full episode (4 s on
    /// this task) and the successful-only mean averages over the successes.
    #[test]
    fn evaluation_statistics_count_misses_as_full_episodes() {
        let env = Environment::new(TaskSpec::builtin("fixed-zero-g").unwrap()).unwrap();
        let result = |success, obstacle, failure, time| EpisodeResult {
            success,
            obstacle,
            failure,
            time,
            actions: vec![0],
            total_reward: 0.0,
        };
        let e = Evaluation::of(
            &env,
            vec![
                result(true, false, false, 2.0),
                result(true, false, false, 1.0),
                result(false, false, false, 4.0),
                result(false, true, false, 1.0),
                result(false, false, true, 0.5),
            ],
        );
        assert_eq!(e.success_rate, 2.0 / 5.0);
        assert_eq!(e.mean_time_to_goal_s, (2.0 + 1.0 + 3.0 * 4.0) / 5.0);
        assert_eq!(e.mean_time_successful_s, Some(1.5));
        assert_eq!((e.obstacle_hits, e.failures), (1, 1));
        assert_eq!(Evaluation::of(&env, vec![result(false, false, false, 4.0)]).mean_time_successful_s, None);
    }

    /// When every step of the random run fails, the error names the simulator's failure, not
    /// only the short run.
    #[test]
    fn a_random_run_that_cannot_simulate_says_why() {
        // The explicit integrator of the rl-competition arm, out of the water (the surface
        // below it) under the strongest gravity accepted: every step fails.
        let mut task = env_with_obstacle().task().clone();
        task.obstacle = None;
        task.arm.gravity = crate::arm::MAX_GRAVITY;
        task.arm.surface_level = Some(-100.0);
        let env = Environment::new(task.clone()).unwrap();
        let spec = TestStateSpec { count: 3, run_decisions: 20, warmup_decisions: 2, seed: 1 };
        let err = format!("{:#}", TestSet::generate(&env, &spec).unwrap_err());
        assert!(err.contains("20 of its 20 steps failed in the simulator (first: "), "{err}");
    }

    /// Out of the water (the surface at the base) the arm droops onto the goal: the error
    /// says so rather than only asking for a longer run.
    #[test]
    fn a_random_run_that_keeps_touching_the_goal_says_so() {
        let mut task = TaskSpec::builtin("fixed-zero-g").unwrap();
        task.arm.surface_level = Some(0.0);
        let env = Environment::new(task.clone()).unwrap();
        let err = format!("{:#}", TestSet::generate(&env, &task.test_states).unwrap_err());
        assert!(err.contains("states after the warm-up touched the goal"), "{err}");
    }

    fn env_with_obstacle() -> Environment {
        let mut task = TaskSpec::builtin("fixed-zero-g").unwrap();
        task.arm.preset = crate::arm::Preset::RlCompetition;
        task.arm.gravity = 0.01;
        task.arm.surface_level = None;
        task.episode.duration = 250.0;
        task.episode.decision_interval = 25.0;
        task.features.position_scale = 0.05;
        task.features.velocity_scale = 2.8;
        task.goal.circle = crate::task::CircleSpec { x: -6.0, y: -3.0, radius: 0.5 };
        // Just above the resting arm, where dorsal bends sweep through it.
        task.obstacle = Some(crate::task::CircleSpec { x: 5.0, y: 2.0, radius: 0.7 });
        task.test_states = TestStateSpec { count: 20, run_decisions: 300, warmup_decisions: 2, seed: 3 };
        Environment::new(task).unwrap()
    }

    /// The random run must not carry the arm through the obstacle: an interval that touches
    /// it at some substep but ends clear of it (so that the end state looks fine) restarts
    /// the run instead of continuing from beyond the obstacle. The test replays the run of
    /// `generate` (same seed, same draws) with unrestricted steps and checks every interval.
    #[test]
    fn the_random_run_never_passes_through_the_obstacle() {
        let env = env_with_obstacle();
        let spec = env.task().test_states;
        let model = env.model();
        let mut ws = env.workspace();
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(spec.seed);
        let mut state = model.initial_state();
        let (mut since_restart, mut passed_through, mut restarts) = (0, 0, 0);
        let mut reachable = Vec::new();
        for _ in 0..spec.run_decisions {
            let a = (rng.next_u32() as usize) % env.action_count();
            let free = model.step(&state, &env_activations(&env, a), env.circles()).unwrap();
            match env.explore_step(&state, a, &mut ws).unwrap() {
                Explored::Moved(next) => {
                    assert!(free.contacts[1].any.is_none(), "the obstacle was touched but the run went on");
                    assert_eq!(next, free.state);
                    state = next;
                    since_restart += 1;
                }
                Explored::HitObstacle => {
                    assert!(free.contacts[1].any.is_some());
                    passed_through += usize::from(!env.in_contact(&free.state));
                    restarts += 1;
                    state = model.initial_state();
                    since_restart = 0;
                }
            }
            if since_restart > spec.warmup_decisions {
                reachable.push(state.clone());
            }
        }
        assert!(restarts > 0, "the run should meet the obstacle");
        assert!(passed_through > 0, "some intervals pass through the obstacle and end clear of it");
        let tests = TestSet::generate(&env, &spec).unwrap();
        tests.check(&env).unwrap();
        for (i, s) in tests.states.iter().enumerate() {
            assert!(reachable.contains(s), "test state {i} was reached through the obstacle");
        }
    }

    fn env_activations(env: &Environment, a: usize) -> crate::arm::Activations {
        env.task().actions[a].activations(env.model().compartments()).unwrap()
    }

    #[test]
    fn a_raised_cancel_flag_stops_test_state_generation() {
        let env = env_with_obstacle();
        let spec = env.task().test_states;
        let err = TestSet::generate_unless_cancelled(&env, &spec, &AtomicBool::new(true)).unwrap_err();
        assert!(err.is::<Cancelled>(), "{err:#}");
        let lowered = TestSet::generate_unless_cancelled(&env, &spec, &AtomicBool::new(false)).unwrap();
        assert_eq!(lowered, TestSet::generate(&env, &spec).unwrap());
    }

    #[test]
    fn loading_checks_the_test_states_against_the_task() {
        let env = env_with_obstacle();
        let tests = TestSet::generate(&env, &env.task().test_states).unwrap();
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("t.json");
        let write = |t: &TestSet| std::fs::write(&path, t.to_json().unwrap()).unwrap();
        write(&tests);
        assert_eq!(TestSet::load(&path, &env).unwrap(), tests);
        let mut wrong = tests.clone();
        let s = &wrong.states[1];
        wrong.states[1] = ArmState::new(s.nodes()[2..].to_vec(), s.base_angle(), s.base_omega());
        write(&wrong);
        assert!(format!("{:#}", TestSet::load(&path, &env).unwrap_err()).contains("test state 1"));
        let mut wrong = tests.clone();
        wrong.spec.seed += 1;
        write(&wrong);
        let err = format!("{:#}", TestSet::load(&path, &env).unwrap_err());
        let (made, specified) = (wrong.spec, env.task().test_states);
        assert!(
            err.contains(&format!("made with protocol ({made}), task"))
                && err.contains(&format!("specifies ({specified})")),
            "{err}"
        );
        assert!(err.contains(&format!("seed = {}", specified.seed + 1)), "{err}");
        let refusal = |t: &TestSet| format!("{:#}", t.check(&env).unwrap_err());
        let mut wrong = tests.clone();
        wrong.states.clear();
        assert!(refusal(&wrong).contains("there are no test states"));
        let mut wrong = tests.clone();
        wrong.states.pop();
        assert!(refusal(&wrong).contains("19 test states, but the protocol makes 20"));
        let mut wrong = tests.clone();
        wrong.states[0].nodes_mut()[5][0] = f64::NAN;
        assert!(refusal(&wrong).contains("test state 0 does not fit"));
        // A whole state moved off the fixed base would be evaluated as a valid one elsewhere.
        let mut wrong = tests.clone();
        wrong.states[0].nodes_mut().iter_mut().for_each(|node| node[0] += 100.0);
        assert!(format!("{:#}", wrong.check(&env).unwrap_err()).contains("off the model's base"));
        // Compartments blown up or shrunk about the base (areas about ×2.25 and ×0.81) are states
        // no run reaches: refused by name, not scored as a simulation failure.
        for factor in [1.5, 0.9] {
            let mut wrong = tests.clone();
            let base = wrong.states[0].nodes()[0];
            wrong.states[0].nodes_mut().iter_mut().skip(2).for_each(|node| {
                node[0] = base[0] + factor * (node[0] - base[0]);
                node[1] = base[1] + factor * (node[1] - base[1]);
            });
            let err = refusal(&wrong);
            assert!(err.contains("test state 0 does not fit") && err.contains("of its rest area"), "{err}");
        }
        // Misspelled keys are refused, as in task files.
        let json = tests.to_json().unwrap().replacen("\"base_omega\"", "\"base_omga\"", 1);
        std::fs::write(&path, json).unwrap();
        assert!(format!("{:#}", TestSet::load(&path, &env).unwrap_err()).contains("base_omga"));
        std::fs::write(&path, "not json").unwrap();
        assert!(TestSet::load(&path, &env).is_err());
    }

    /// The test states are `count` of the states the run reaches more than
    /// `warmup_decisions` decisions after its last (re)start and clear of the goal, drawn
    /// by a seeded partial Fisher–Yates shuffle that continues the run's own generator: the
    /// run and the draw replayed here give the same states in the same order.
    #[test]
    fn the_test_states_are_a_seeded_draw_of_the_states_after_each_warm_up() {
        let env = env_with_obstacle();
        let spec = env.task().test_states;
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(spec.seed);
        let mut ws = env.workspace();
        let initial = env.model().initial_state();
        let (mut state, mut since_restart, mut restarts) = (initial.clone(), 0, 0);
        let mut candidates = Vec::new();
        for _ in 0..spec.run_decisions {
            let a = (rng.next_u32() as usize) % env.action_count();
            match env.explore_step(&state, a, &mut ws).unwrap() {
                Explored::Moved(next) => {
                    state = next;
                    since_restart += 1;
                }
                Explored::HitObstacle => {
                    state = initial.clone();
                    since_restart = 0;
                    restarts += 1;
                }
            }
            if since_restart > spec.warmup_decisions && !env.in_contact(&state) {
                candidates.push(state.clone());
            }
        }
        assert!(restarts > 0, "the run should restart, so that warm-ups recur");
        for i in 0..spec.count {
            let j = i + (rng.next_u64() % (candidates.len() - i) as u64) as usize;
            candidates.swap(i, j);
        }
        candidates.truncate(spec.count);
        assert_eq!(TestSet::generate(&env, &spec).unwrap().states, candidates);
    }

    /// The states action 0 reaches from the initial state of `env`, one per decision.
    fn action_zero_path(env: &Environment, decisions: usize) -> Vec<ArmState> {
        let mut ws = env.workspace();
        let mut state = env.model().initial_state();
        (0..decisions)
            .map(|_| {
                state = env.step(&state, 0, &mut ws).unwrap().state;
                state.clone()
            })
            .collect()
    }

    /// A test state already on the goal would count as an instant success.
    #[test]
    fn a_test_state_on_the_goal_is_refused() {
        let mut task = TaskSpec::builtin("fixed-zero-g").unwrap();
        task.test_states.count = 1;
        let path = action_zero_path(&Environment::new(task.clone()).unwrap(), 3);
        let tip = *path[2].nodes().last().unwrap();
        task.goal.circle = crate::task::CircleSpec { x: tip[0], y: tip[1], radius: 0.2 };
        let env = Environment::new(task).unwrap();
        assert!(env.in_contact(&path[2]));
        let tests =
            TestSet { task: env.task().name.clone(), spec: env.task().test_states, states: vec![path[2].clone()] };
        let err = format!("{:#}", tests.check(&env).unwrap_err());
        assert!(err.contains("test state 0 already touches the goal or the obstacle"), "{err}");
    }

    /// An episode that ends on the obstacle lasts until the contact, inside its last
    /// interval: the earlier intervals in full plus the part of the last one before contact.
    #[test]
    fn an_obstacle_episode_lasts_until_the_contact() {
        let mut task = env_with_obstacle().task().clone();
        task.obstacle = None;
        let path = action_zero_path(&Environment::new(task.clone()).unwrap(), 4);
        let tip = *path[3].nodes().last().unwrap();
        task.obstacle = Some(crate::task::CircleSpec { x: tip[0], y: tip[1], radius: 0.3 });
        let env = Environment::new(task).unwrap();
        let start = env.model().initial_state();
        // Q̂ ≡ 0 ties everywhere: the untrained state-action controller always takes action 0.
        let e = run_episode(&env, &Controller::untrained(&env, true), &start).unwrap();
        assert!(e.obstacle && !e.success, "{e:?}");
        let episode = env.task().episode;
        let interval = episode.decision_interval * episode.paper_seconds_per_unit();
        let before = (e.actions.len() - 1) as f64 * interval;
        assert!(e.time > before && e.time <= before + interval, "{} s after {} decisions", e.time, e.actions.len());
    }

    /// The random baseline counts an episode ending on the goal as a goal and one ending on
    /// the obstacle as an obstacle hit: the same seeded draws replayed here end the same way.
    #[test]
    fn the_random_baseline_counts_goals_and_obstacle_hits_apart() {
        let env = env_with_obstacle();
        let tests = TestSet::generate(&env, &env.task().test_states).unwrap();
        let seed = 11;
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(seed);
        let mut ws = env.workspace();
        let mut expected = RandomPolicyOutcome { goals: 0, obstacles: 0 };
        for start in &tests.states {
            let mut state = start.clone();
            for _ in 0..env.task().episode.max_decisions() {
                let t = env.step(&state, rng.next_u32() as usize % env.action_count(), &mut ws).unwrap();
                match t.outcome {
                    Outcome::Running => state = t.state,
                    Outcome::Goal { .. } => {
                        expected.goals += 1;
                        break;
                    }
                    Outcome::Obstacle { .. } => {
                        expected.obstacles += 1;
                        break;
                    }
                    Outcome::Failure(_) => break,
                }
            }
        }
        assert!(expected.obstacles > 0, "the baseline should meet the obstacle");
        assert_eq!(random_policy(&env, &tests, seed).unwrap(), expected);
    }

    /// The successor cache is keyed by the actions taken: after one policy's evaluation,
    /// another policy that takes other actions meets its own successors, so the cached
    /// evaluation equals a fresh one.
    #[test]
    fn a_cached_evaluation_of_another_policy_equals_a_fresh_one() {
        // With an energy penalty the untrained lookahead takes the cheapest action at every
        // decision; the untrained state-action controller always takes action 0.
        let mut task = env_with_obstacle().task().clone();
        task.rewards.energy_penalty = 0.05;
        let env = Environment::new(task).unwrap();
        let tests = TestSet::generate(&env, &env.task().test_states).unwrap();
        let (first, second) = (Controller::untrained(&env, false), Controller::untrained(&env, true));
        let cached = Evaluator::new(&env, &tests);
        let before = cached.evaluate(&first).unwrap();
        assert!(
            before.episodes.iter().any(|e| e.actions[..e.actions.len() - 1].iter().any(|&a| a != 0)),
            "the first policy should leave action 0 before its last decision"
        );
        let after = cached.evaluate(&second).unwrap();
        assert_eq!(after, evaluate(&env, &second, &tests).unwrap());
    }
}
