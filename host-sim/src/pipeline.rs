//! The main job: train on a task, evaluate as training goes, freeze the controller, and
//! write a complete run directory (curve, pictures, summary, models, test states).

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};

use anyhow::{Context, Result, bail, ensure};
use gptd_core::Choice;
use serde::{Deserialize, Serialize};

use crate::arm::{ArmState, Workspace};
use crate::controller::{Controller, ModelRef};
use crate::env::Environment;
use crate::eval::{EpisodeResult, Evaluator, TestSet};
use crate::lookahead::Lookahead;
use crate::plot::{Series, curve_svg};
use crate::render::{RenderOptions, trajectory_svg};
use crate::run::{RunWriter, SUMMARY_FILE, check_name, require_complete};
use crate::task::TaskSpec;
use crate::train::{CurvePoint, EpisodeLog, Interrupted, Progress, TrainSettings, interrupted, train_with};

/// What to run.
#[derive(Debug, Clone)]
pub struct TrainJob {
    /// The task.
    pub task: TaskSpec,
    /// Training settings.
    pub settings: TrainSettings,
    /// Parent directory of run directories.
    pub runs_root: PathBuf,
    /// Run directory name.
    pub name: String,
    /// Record wall-clock times as 0 so that `curve.csv` is byte-identical across runs.
    pub reproducible: bool,
    /// Replace an existing run of the same name even if it was made with another task
    /// definition or other settings.
    pub force: bool,
}

/// The files of a finished run that `reproduce --reuse` reads or links.
const REUSED_FILES: [&str; 3] = [SUMMARY_FILE, "curve.csv", "policy.svg"];

impl TrainJob {
    /// Checks everything that can be checked before any work: the task (and that its
    /// environment builds), the settings, the run name, and that an existing run under the
    /// same name may be replaced ([`TrainJob::check_replace`]).
    pub fn validate(&self) -> Result<()> {
        let env = Environment::new(self.task.clone()).with_context(|| format!("task `{}`", self.task.name))?;
        self.settings.validate().context("training settings")?;
        self.settings
            .check_scale(&env)
            .with_context(|| format!("task `{}`: input scaling and kernel settings", self.task.name))?;
        check_name(&self.name)?;
        crate::run::check_output_dir("the runs directory", &self.runs_root)?;
        self.check_replace()
    }

    /// Refuses to replace an existing `runs_root/name/` unless it is a finished run of the
    /// same task definition and settings (a rerun) or `force` is set. An edited task file
    /// keeps its built-in name, so without this check it would silently overwrite the
    /// built-in task's run.
    pub fn check_replace(&self) -> Result<()> {
        let dir = self.runs_root.join(&self.name);
        // A dangling link is there too, and an entry that cannot be looked at is not taken
        // for an absent one.
        let present = match std::fs::symlink_metadata(&dir) {
            Ok(_) => true,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => false,
            Err(e) => return Err(e).with_context(|| format!("looking at {}", dir.display())),
        };
        // Followed through links: a dangling one names no directory, and a link that cannot
        // be followed is an error, not taken for a file.
        let is_dir = match std::fs::metadata(&dir) {
            Ok(meta) => meta.is_dir(),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => false,
            Err(e) => return Err(e).with_context(|| format!("following {}", dir.display())),
        };
        // Not even with --force: a run is moved aside and deleted as a directory, and a file
        // (or a dangling link) moved aside would be left behind, hidden, or lost.
        ensure!(
            !present || is_dir,
            "{} exists and is not a directory (or a link to one), so it is no run to replace; move it away or \
             write the run elsewhere (`train --name`, `reproduce --out`)",
            dir.display()
        );
        if self.force || !present {
            return Ok(());
        }
        let hint = "pass --force to replace it, or write the run elsewhere (`train --name`, `reproduce --out`)";
        let Some(old) = read_summary_json(&dir) else {
            bail!("{} exists but is not a finished run (no readable {SUMMARY_FILE}); {hint}", dir.display());
        };
        let differing = self.differences_from(&old)?;
        if !differing.is_empty() {
            bail!(
                "{} holds a run made with a different task definition or settings ({} differ); {hint}",
                dir.display(),
                differing.join(", ")
            );
        }
        Ok(())
    }

    /// The finished run already at `runs_root/name/` if it was made with this job's task
    /// definition and settings (its wall times aside, it is what running the job would
    /// write): its directory and summary. `None` if there is none or it differs.
    pub fn finished_run(&self) -> Result<Option<(PathBuf, Summary)>> {
        let dir = self.runs_root.join(&self.name);
        let Some(old) = read_summary_json(&dir) else {
            return Ok(None);
        };
        if !self.differences_from(&old)?.is_empty() {
            return Ok(None);
        }
        let summary = serde_json::from_value(old)
            .with_context(|| format!("{} of {}: not a summary this version writes", SUMMARY_FILE, dir.display()))?;
        // Taken as it is: it must not be an abandoned run, and it must hold what a report reads
        // (curve.csv) and links (policy.svg). Its models are not read, so they are not required:
        // the committed reports keep their runs without them (see .gitignore).
        require_complete(&dir)?;
        for file in REUSED_FILES {
            let path = dir.join(file);
            let size = std::fs::metadata(&path).map(|m| if m.is_file() { m.len() } else { 0 }).unwrap_or(0);
            ensure!(
                size > 0,
                "{}: {file} is missing or empty, so the run cannot be reused; retrain it (--force)",
                dir.display()
            );
        }
        Ok(Some((dir, summary)))
    }

    /// The task and settings keys in which a run's `summary.json` differs from this job.
    fn differences_from(&self, summary: &serde_json::Value) -> Result<Vec<String>> {
        let mut differing = differing_keys("task", &summary["task_spec"], &serde_json::to_value(&self.task)?);
        differing.extend(differing_keys("settings", &summary["settings"], &serde_json::to_value(&self.settings)?));
        Ok(differing)
    }
}

/// A finished run's `summary.json` as JSON, or `None` if it has no readable one.
fn read_summary_json(dir: &Path) -> Option<serde_json::Value> {
    let text = std::fs::read_to_string(dir.join(SUMMARY_FILE)).ok()?;
    serde_json::from_str(&text).ok()
}

/// The top-level keys in which two JSON objects differ, as `prefix.key` (or `prefix` if
/// either is not an object).
pub(crate) fn differing_keys(prefix: &str, old: &serde_json::Value, new: &serde_json::Value) -> Vec<String> {
    match (old.as_object(), new.as_object()) {
        (Some(o), Some(n)) => {
            let mut keys: Vec<&String> = o.keys().chain(n.keys()).collect();
            keys.sort();
            keys.dedup();
            keys.into_iter().filter(|k| o.get(*k) != n.get(*k)).map(|k| format!("{prefix}.{k}")).collect()
        }
        _ if old == new => vec![],
        _ => vec![prefix.to_string()],
    }
}

/// Evaluation of the shipped f32 model against the f64 estimator it was frozen from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ShippedModelCheck {
    /// Greedy success rate of the f32 model on the test states.
    pub success_rate: f64,
    /// Its mean time to goal.
    pub mean_time_to_goal_s: f64,
    /// Test states whose first greedy decision is the same for the f32 and f64 models.
    pub first_decisions_agreeing: usize,
    /// Disagreements whose f64 decision margin was below 1e-6 of the score scale (ties).
    pub first_decisions_tied: usize,
    /// Number of test states.
    pub test_states: usize,
    /// Size of `model.gptd` in bytes.
    pub bytes: usize,
    /// With `--freeze-variance`: whether `model.gptd` carries the variance factors, and the
    /// check that decided it (absent for mean-only runs, and so in runs from before the
    /// option).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub variance: Option<VarianceCheck>,
}

/// The largest difference, as a fraction of the prior variance k(x, x), that the f32 model's
/// posterior variances may show against the f64 model's for `model.gptd` to carry its
/// variance factors: the accuracy `gptd-core`'s f32 sweep asserts above its pivot bound
/// (`core/tests/f32_accuracy.rs`). The bound alone does not ensure it on the arm's states.
pub const F32_VARIANCE_TOLERANCE: f64 = 1e-4;

/// `--freeze-variance`: the f32 model's posterior variances against the f64 model's at every
/// state the controller queries along the final greedy test episodes ([`queried_states`];
/// for a state-action model, at every action there), measured on the run itself, and
/// whether the f32 model shipped with its factors.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct VarianceCheck {
    /// `model.gptd` carries the variance factors (`model-f64.gptd` does whenever
    /// `relative_pivot` is known).
    pub shipped_in_f32: bool,
    /// Why `model.gptd` ships mean only, if it does.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub withheld_because: Option<String>,
    /// The f64 model's relative pivot (smallest Cholesky pivot over largest); `None` if
    /// even the f64 model could not hold the factors and ships mean only too.
    pub relative_pivot: Option<f64>,
    /// Variance queries made (the queried states, times the actions of a state-action
    /// model).
    pub queries: usize,
    /// Queries both models answered, and so compared.
    pub compared: usize,
    /// The largest |v_f32 − v_f64| / k(x, x) over the compared queries (`None` if none).
    pub max_error_over_prior: Option<f64>,
    /// [`F32_VARIANCE_TOLERANCE`].
    pub tolerance: f64,
    /// Queries the f32 model refused with its precision-loss screen (not compared).
    pub f32_refusals: usize,
    /// Queries the f64 model refused with its precision-loss screen (not compared).
    pub f64_refusals: usize,
}

/// Compares the variances of the f32 model with variance factors (or why freezing refused
/// it) with the f64 model's at the states the controller queries along `episodes` (the
/// final evaluation's, of the f64 model, whose decisions the shipped one matches up to
/// ties), and decides whether it ships. A query either model cannot answer is a reason to
/// withhold the factors, never to fail the run.
fn variance_check(
    env: &Environment,
    tests: &TestSet,
    episodes: &[EpisodeResult],
    candidate: Result<&[u8], &str>,
    reference: &[u8],
) -> Result<VarianceCheck> {
    use gptd_core::PredictError;
    let relative_pivot = gptd_core::frozen::relative_pivot(reference)?;
    let reference = ModelRef::parse(reference)?;
    let mut check = VarianceCheck {
        shipped_in_f32: false,
        withheld_because: None,
        relative_pivot,
        queries: 0,
        compared: 0,
        max_error_over_prior: None,
        tolerance: F32_VARIANCE_TOLERANCE,
        f32_refusals: 0,
        f64_refusals: 0,
    };
    let bound = gptd_core::frozen::min_relative_pivot(gptd_core::ScalarKind::F32);
    let shipped = match (candidate, relative_pivot) {
        (Ok(bytes), Some(_)) => ModelRef::parse(bytes)?,
        (Err(_), Some(r)) if r < bound => {
            check.withheld_because =
                Some(format!("the dictionary's relative pivot {r:.2e} is below f32's bound of {bound:e}"));
            return Ok(check);
        }
        (Err(refusal), _) => {
            check.withheld_because = Some(format!("freezing refused its variance factors: {refusal}"));
            return Ok(check);
        }
        (Ok(_), None) => bail!("the f64 model has no variance factors to check the f32 ones against"),
    };
    let header = reference.header();
    let actions: Vec<Option<usize>> =
        if header.state_action { (0..header.action_count as usize).map(Some).collect() } else { vec![None] };
    let probes = queried_states(env, tests, episodes, header.state_action)?;
    let mut failure = None;
    'states: for (i, state) in probes.iter().enumerate() {
        let x = env.features(state);
        let prior = reference.prior_variance(&x);
        for &action in &actions {
            check.queries += 1;
            let (exact, single) = (reference.variance(&x, action), shipped.variance(&x, action));
            let refused = |r: &Result<f64, PredictError>| r == &Err(PredictError::PrecisionLoss);
            check.f64_refusals += usize::from(refused(&exact));
            check.f32_refusals += usize::from(refused(&single));
            match (exact, single, &prior) {
                (Ok(exact), Ok(single), Ok(prior)) => {
                    check.compared += 1;
                    let error = (single - exact).abs() / *prior;
                    check.max_error_over_prior = Some(check.max_error_over_prior.map_or(error, |m| m.max(error)));
                }
                (Err(PredictError::PrecisionLoss), _, _) | (_, Err(PredictError::PrecisionLoss), _) => {}
                (Err(e), _, _) | (_, Err(e), _) | (_, _, &Err(e)) => {
                    failure = Some(format!("a variance query at probed state {i} failed: {e}"));
                    break 'states;
                }
            }
        }
    }
    check.withheld_because = failure.or_else(|| withheld_because(&check));
    check.shipped_in_f32 = check.withheld_because.is_none();
    Ok(check)
}

/// Why the measured variances keep the factors out of `model.gptd`, if they do: any
/// precision-loss refusal (in f32, or in f64, the sign of an ill-conditioned dictionary), no
/// comparison at all, or an error beyond the tolerance.
fn withheld_because(check: &VarianceCheck) -> Option<String> {
    let refusals = |n: usize, model: &str| {
        format!("the {model} model refused {n} of the {} variance queries for precision loss", check.queries)
    };
    match check.max_error_over_prior {
        _ if check.f64_refusals > 0 => Some(refusals(check.f64_refusals, "f64")),
        _ if check.f32_refusals > 0 => Some(refusals(check.f32_refusals, "f32")),
        None => Some("no variance query could be compared".into()),
        Some(error) if error > check.tolerance => Some(format!(
            "its f32 variances differ from the f64 ones by up to {error:.1e} of the prior variance k(x, x), more \
             than the {:e} tolerated",
            check.tolerance
        )),
        Some(_) => None,
    }
}

/// `summary.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    /// Task name.
    pub task: String,
    /// Method name.
    pub method: String,
    /// Seed.
    pub seed: u64,
    /// Training episodes run.
    pub episodes: usize,
    /// First evaluated episode with a success rate of at least 90 % (`null` if never).
    pub episodes_to_90: Option<usize>,
    /// … at least 99 %.
    pub episodes_to_99: Option<usize>,
    /// … 100 %.
    pub episodes_to_100: Option<usize>,
    /// Best success rate on the curve.
    pub best_success_rate: f64,
    /// Final success rate.
    pub final_success_rate: f64,
    /// Final mean time to goal (failures count as the full episode).
    pub final_mean_time_to_goal_s: f64,
    /// Final dictionary size.
    pub final_dictionary_size: usize,
    /// Successful training episodes.
    pub training_successes: usize,
    /// Simulation failures met in training (each ended its episode).
    pub simulation_failures: usize,
    /// Failures in the final evaluation.
    pub evaluation_failures: usize,
    /// Actor-critic role swaps.
    pub swaps: usize,
    /// Wall-clock seconds of the whole job (0 in reproducible mode).
    pub wall_s: f64,
    /// Learner counters.
    pub learner: LearnerCounters,
    /// The shipped f32 controller.
    pub shipped_model: ShippedModelCheck,
    /// All training settings.
    pub settings: TrainSettings,
    /// The task definition used.
    pub task_spec: TaskSpec,
}

/// Learner counters, as in `gptd_core::LearnerStats`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LearnerCounters {
    /// Transitions learned from.
    pub transitions: u64,
    /// Dictionary additions.
    pub additions: u64,
    /// Growth refused because the dictionary was full.
    pub capacity_refusals: u64,
    /// Numerical guards that fired.
    pub guard_activations: u64,
}

/// Whether a measured success rate counts as reaching `rate`: with a margin far below one
/// test state's share, so that a rate of k/n written and read back is never lost to rounding.
pub fn reaches(success_rate: f64, rate: f64) -> bool {
    success_rate >= rate - 1e-12
}

fn first_reaching(curve: &[CurvePoint], rate: f64) -> Option<usize> {
    curve.iter().find(|p| reaches(p.success_rate, rate)).map(|p| p.episode)
}

/// The summary's episodes to 90, 99 and 100 % success.
fn episodes_to_targets(curve: &[CurvePoint]) -> [Option<usize>; 3] {
    [0.9, 0.99, 1.0].map(|rate| first_reaching(curve, rate))
}

/// The learning curve as CSV: one row per evaluation, from `episode` 0 (the untrained
/// estimator) on; `epsilon` is the ε of the next training episode, `wall_s` the seconds since
/// training started (0 with `reproducible`).
pub fn curve_csv(curve: &[CurvePoint]) -> String {
    let mut s = String::from("episode,success_rate,mean_time_to_goal_s,dictionary_size,epsilon,wall_s\n");
    for p in curve {
        let _ = writeln!(
            s,
            "{},{},{},{},{},{:.3}",
            p.episode, p.success_rate, p.mean_time_to_goal_s, p.dictionary_size, p.epsilon, p.wall_s
        );
    }
    s
}

/// The training log as CSV; `episode` is 1-based, like the curve's.
fn episodes_csv(log: &[EpisodeLog]) -> String {
    let mut s = String::from("episode,epsilon,success,steps,total_reward,dictionary_size,simulation_failure,start\n");
    for e in log {
        let _ = writeln!(
            s,
            "{},{},{},{},{},{},{},{}",
            e.episode,
            e.epsilon,
            e.success,
            e.steps,
            e.total_reward,
            e.dictionary_size,
            e.failure,
            if e.from_initial { "initial" } else { "dictionary" }
        );
    }
    s
}

/// Counts the test states on which two controllers' first greedy decisions agree, and the
/// disagreements that are ties of `b` (margin below 1e-6 of the score scale), from one
/// shared lookahead per test state.
fn first_decisions(evaluator: &Evaluator<'_>, a: &Controller<'_>, b: &Controller<'_>) -> Result<(usize, usize)> {
    Ok(tally_agreement(&evaluator.first_choices(&[a, b])?))
}

/// The agreements, and the disagreements that are ties of the second choice, among pairs of
/// choices (`a`'s first, `b`'s second, per test state).
fn tally_agreement(choices: &[Vec<Choice<f64>>]) -> (usize, usize) {
    let (mut agree, mut tied) = (0, 0);
    for pair in choices {
        let (ca, cb) = (&pair[0], &pair[1]);
        if ca.action == cb.action {
            agree += 1;
        } else if is_tie(cb) {
            tied += 1;
        }
    }
    (agree, tied)
}

/// True if the greedy action's margin over the runner-up is at most 1e-6 of the score scale
/// (the best score's magnitude, at least 1): a decision that rounding in the frozen model's
/// arithmetic may turn either way.
fn is_tie(choice: &Choice<f64>) -> bool {
    let scale = choice.best_score.abs().max(1.0);
    choice.best_score - choice.runner_up.unwrap_or(f64::NEG_INFINITY) <= 1e-6 * scale
}

/// A picture of the greedy policy reaching for the goal from the first test state it
/// succeeds from (or the first test state if none), goal and obstacle drawn: the evaluation
/// episode's actions replayed, without deciding again.
fn policy_picture(env: &Environment, tests: &TestSet, episodes: &[EpisodeResult], title: &str) -> Result<String> {
    let index = episodes.iter().position(|e| e.success).unwrap_or(0);
    let start = tests.states.get(index).context("no test states")?;
    let actions = episodes.get(index).map_or(&[][..], |e| &e.actions[..]);
    let states = replay(env, start, actions, &mut env.workspace())?;
    let opts = RenderOptions { title: Some(title.to_string()), ..RenderOptions::default() };
    Ok(trajectory_svg(env.model(), &states, env.circles(), &opts))
}

/// The states an episode passes through when its actions are taken again from `start`: the
/// start, then the state after each action, up to the one that ended it.
fn replay(env: &Environment, start: &ArmState, actions: &[usize], ws: &mut Workspace) -> Result<Vec<ArmState>> {
    let mut states: Vec<ArmState> = vec![start.clone()];
    let mut state = start.clone();
    for &a in actions {
        let t = env.step(&state, a, ws)?;
        states.push(t.state.clone());
        if t.outcome.is_terminal() {
            break;
        }
        state = t.state;
    }
    Ok(states)
}

/// The states at which a controller queries its model along the greedy test episodes, in
/// test-state order: the state of every decision for a state-action model (Q̂ at each
/// action), and for a state-value model the successor of every viable action that does not
/// end the episode, at every decision (V̂ there; one-step lookahead).
pub fn queried_states(
    env: &Environment,
    tests: &TestSet,
    episodes: &[EpisodeResult],
    state_action: bool,
) -> Result<Vec<ArmState>> {
    use rayon::prelude::*;
    ensure!(episodes.len() == tests.states.len(), "one episode per test state");
    let per_episode: Vec<Vec<ArmState>> = tests
        .states
        .par_iter()
        .zip(episodes)
        .map_init(
            || env.workspace(),
            |ws, (start, e)| {
                // The state before each action is a decision's.
                let mut decisions = replay(env, start, &e.actions, ws)?;
                decisions.truncate(e.actions.len());
                if state_action {
                    return Ok(decisions);
                }
                let mut successors = Vec::new();
                for state in &decisions {
                    successors.extend(Lookahead::simulate(env, state, false, ws)?.queried_successors().cloned());
                }
                Ok(successors)
            },
        )
        .collect::<Result<_>>()?;
    Ok(per_episode.into_iter().flatten().collect())
}

fn check_cancel(cancel: &AtomicBool, episodes: usize) -> Result<()> {
    if cancel.load(Ordering::SeqCst) { Err(Interrupted { episodes }.into()) } else { Ok(()) }
}

/// Runs the job and writes `runs_root/name/`. Everything is validated before any work
/// ([`TrainJob::validate`]). On error or interruption (raising `cancel` at any point, also
/// during the last episode or the work after training) the partial directory is left hidden
/// with an `INCOMPLETE` note, and the error is returned.
pub fn execute(job: &TrainJob, progress: &mut dyn Progress, cancel: &AtomicBool) -> Result<(PathBuf, Summary)> {
    let started = std::time::Instant::now();
    job.validate()?;
    let env = Environment::new(job.task.clone())?;
    let tests = make_test_states(&env, cancel)?;
    run_job(job, &env, &tests, started, progress, cancel)
}

/// [`execute`] on test states made beforehand by [`make_test_states`] (`reproduce` makes
/// each task's once, before its first run trains). They are checked against the job's task
/// ([`TestSet::check`]).
pub fn execute_on(
    job: &TrainJob,
    tests: &TestSet,
    progress: &mut dyn Progress,
    cancel: &AtomicBool,
) -> Result<(PathBuf, Summary)> {
    let started = std::time::Instant::now();
    job.validate()?;
    let env = Environment::new(job.task.clone())?;
    tests.check(&env).context("the test states made for this run")?;
    run_job(job, &env, tests, started, progress, cancel)
}

/// The test states of `env`'s task, as [`execute`] makes them; a raised `cancel` makes it
/// an [`Interrupted`] run.
pub fn make_test_states(env: &Environment, cancel: &AtomicBool) -> Result<TestSet> {
    TestSet::generate_unless_cancelled(env, &env.task().test_states, cancel)
        .context("making the test states")
        .map_err(|e| interrupted(e, 0))
}

fn run_job(
    job: &TrainJob,
    env: &Environment,
    tests: &TestSet,
    started: std::time::Instant,
    progress: &mut dyn Progress,
    cancel: &AtomicBool,
) -> Result<(PathBuf, Summary)> {
    check_cancel(cancel, 0)?;
    let episodes = job.settings.episodes;
    let writer = RunWriter::create(&job.runs_root, &job.name)?;
    let result = (|| -> Result<Summary> {
        writer.write("task.toml", toml::to_string(&job.task)?.as_bytes())?;
        writer.write("test-states.json", tests.to_json()?.as_bytes())?;
        // One evaluator for the whole job: the post-training evaluations reuse the successor
        // cache of the training run's evaluations.
        let evaluator = Evaluator::new(env, tests).with_cancel(cancel);
        let outcome = train_with(&evaluator, &job.settings, job.reproducible, progress)?;
        check_cancel(cancel, episodes)?;
        writer.write("curve.csv", curve_csv(&outcome.curve).as_bytes())?;
        writer.write("episodes.csv", episodes_csv(&outcome.episodes).as_bytes())?;
        let points: Vec<(f64, f64, f64)> =
            outcome.curve.iter().map(|p| (p.episode as f64, p.success_rate, p.mean_time_to_goal_s)).collect();
        let title = format!("{} ({}, seed {})", job.task.name, job.settings.method.name(), job.settings.seed);
        let paper_duration = job.task.episode.duration * job.task.episode.paper_seconds_per_unit();
        let svg = curve_svg(&title, &[Series { label: "", points: &points }], paper_duration)?;
        writer.write("curve.svg", svg.as_bytes())?;
        let variance = match &outcome.model_f32_with_variance {
            None => None,
            Some(candidate) => Some(
                variance_check(
                    env,
                    tests,
                    &outcome.final_evaluation.episodes,
                    candidate.as_deref().map_err(|e| e.as_str()),
                    &outcome.model_f64,
                )
                .context("checking the f32 model's variances")?,
            ),
        };
        let shipped_bytes = match (&outcome.model_f32_with_variance, &variance) {
            (Some(Ok(with_variance)), Some(check)) if check.shipped_in_f32 => with_variance,
            (None, None) | (Some(_), Some(_)) => &outcome.model_f32,
            (None, Some(_)) | (Some(_), None) => bail!("a variance check without a model to check, or the reverse"),
        };
        writer.write("model.gptd", shipped_bytes)?;
        writer.write("model-f64.gptd", &outcome.model_f64)?;

        let shipped = Controller::new(ModelRef::parse(shipped_bytes)?, env)?;
        let reference = Controller::new(ModelRef::parse(&outcome.model_f64)?, env)?;
        let shipped_eval = evaluator.evaluate(&shipped).map_err(|e| interrupted(e, episodes))?;
        let (agree, tied) = first_decisions(&evaluator, &shipped, &reference).map_err(|e| interrupted(e, episodes))?;
        writer.write("policy.svg", policy_picture(env, tests, &shipped_eval.episodes, &title)?.as_bytes())?;

        let curve = &outcome.curve;
        let last = curve.last().context("empty learning curve")?;
        let [to_90, to_99, to_100] = episodes_to_targets(curve);
        let stats = outcome.stats;
        Ok(Summary {
            task: job.task.name.clone(),
            method: job.settings.method.name().to_string(),
            seed: job.settings.seed,
            episodes: outcome.episodes.len(),
            episodes_to_90: to_90,
            episodes_to_99: to_99,
            episodes_to_100: to_100,
            best_success_rate: curve.iter().map(|p| p.success_rate).fold(0.0, f64::max),
            final_success_rate: last.success_rate,
            final_mean_time_to_goal_s: last.mean_time_to_goal_s,
            final_dictionary_size: last.dictionary_size,
            training_successes: outcome.episodes.iter().filter(|e| e.success).count(),
            simulation_failures: outcome.simulation_failures,
            evaluation_failures: outcome.final_evaluation.failures,
            swaps: outcome.swaps,
            wall_s: if job.reproducible { 0.0 } else { started.elapsed().as_secs_f64() },
            learner: LearnerCounters {
                transitions: stats.transitions,
                additions: stats.additions,
                capacity_refusals: stats.capacity_refusals,
                guard_activations: stats.guard_activations,
            },
            shipped_model: ShippedModelCheck {
                success_rate: shipped_eval.success_rate,
                mean_time_to_goal_s: shipped_eval.mean_time_to_goal_s,
                first_decisions_agreeing: agree,
                first_decisions_tied: tied,
                test_states: tests.states.len(),
                bytes: shipped_bytes.len(),
                variance,
            },
            settings: job.settings.clone(),
            task_spec: job.task.clone(),
        })
    })();
    // A Ctrl-C during the work above, or a run of the same name finished meanwhile by
    // another process, must not end in a complete-looking directory.
    let result = result.and_then(|summary| {
        check_cancel(cancel, episodes)?;
        job.check_replace()?;
        Ok(summary)
    });
    match result {
        Ok(summary) => {
            let json = serde_json::to_string_pretty(&summary)?;
            let dir = writer.finish(json.as_bytes())?;
            Ok((dir, summary))
        }
        Err(e) => {
            let partial = writer.abandon(&format!("{e:#}\n"));
            Err(e.context(format!("run left incomplete in {}", partial.display())))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Episodes to a rate (the summary's 90, 99 and 100 %) are the first evaluated episode
    /// at or above it, not a later one nor one below it.
    #[test]
    fn episodes_to_a_rate_are_the_first_evaluation_reaching_it() {
        let point = |episode, success_rate| CurvePoint {
            episode,
            success_rate,
            mean_time_to_goal_s: 0.0,
            dictionary_size: 0,
            epsilon: 0.0,
            wall_s: 0.0,
        };
        let curve = [point(0, 0.5), point(5, 0.95), point(10, 1.0), point(15, 0.9), point(20, 1.0)];
        assert_eq!(episodes_to_targets(&curve), [Some(5), Some(10), Some(10)]);
        let curve = [point(0, 0.5), point(5, 0.85), point(10, 0.95), point(15, 0.99), point(20, 1.0)];
        assert_eq!(episodes_to_targets(&curve), [Some(10), Some(15), Some(20)]);
        assert_eq!(first_reaching(&curve[..2], 1.0), None);
        // 99 of 100 written and read back still reaches 99 %.
        assert_eq!(first_reaching(&[point(3, 99.0 / 100.0)], 0.99), Some(3));
    }

    /// The tie margin is relative to the scores' size, so large returns are compared as
    /// closely as small ones, and a single action is never a tie.
    #[test]
    fn a_tie_is_a_margin_within_a_millionth_of_the_score_scale() {
        let choice = |best: f64, runner_up: Option<f64>| Choice {
            action: 0,
            greedy: 0,
            explored: false,
            best_score: best,
            runner_up,
            score: best,
        };
        assert!(is_tie(&choice(-1000.0, Some(-1000.0005))));
        assert!(!is_tie(&choice(-1000.0, Some(-1000.002))));
        assert!(is_tie(&choice(0.5, Some(0.5 - 5e-7))));
        assert!(!is_tie(&choice(0.5, Some(0.5 - 2e-6))));
        assert!(!is_tie(&choice(10.0, None)));
    }

    /// A disagreement counts as a tie only when the reference (the second controller, the
    /// f64 learner's model) was near a tie: the shipped model's own margin does not excuse it.
    #[test]
    fn a_disagreement_is_excused_by_the_references_tie_alone() {
        let choice = |action: usize, margin: f64| Choice {
            action,
            greedy: action,
            explored: false,
            best_score: 5.0,
            runner_up: Some(5.0 - margin),
            score: 5.0,
        };
        let (near, clear) = (1e-9, 0.5);
        let choices = vec![
            vec![choice(0, clear), choice(0, clear)],
            vec![choice(0, near), choice(1, clear)],
            vec![choice(0, clear), choice(1, near)],
            vec![choice(2, near), choice(2, near)],
            vec![choice(1, clear), choice(0, clear)],
        ];
        assert_eq!(tally_agreement(&choices), (2, 1));
        assert_eq!(tally_agreement(&choices[1..2]), (0, 0));
        assert_eq!(tally_agreement(&choices[2..3]), (0, 1));
    }

    /// The f32 variance factors ship only when every query was compared and none is off by
    /// more than the tolerance; a single f32 refusal keeps them out whatever the error.
    #[test]
    fn f32_variances_ship_only_when_all_compared_within_the_tolerance() {
        let check = |compared: usize, error: Option<f64>, f32_refusals: usize, f64_refusals: usize| VarianceCheck {
            shipped_in_f32: false,
            withheld_because: None,
            relative_pivot: Some(1e-2),
            queries: 10,
            compared,
            max_error_over_prior: error,
            tolerance: F32_VARIANCE_TOLERANCE,
            f32_refusals,
            f64_refusals,
        };
        assert_eq!(withheld_because(&check(10, Some(F32_VARIANCE_TOLERANCE), 0, 0)), None);
        let beyond = withheld_because(&check(10, Some(2e-4), 0, 0)).unwrap();
        assert!(beyond.contains("up to 2.0e-4") && beyond.contains("more than the 1e-4 tolerated"), "{beyond}");
        let refused = withheld_because(&check(9, Some(1e-6), 1, 0)).unwrap();
        assert!(refused.contains("the f32 model refused 1 of the 10 variance queries"), "{refused}");
        // An f64 refusal marks an ill-conditioned dictionary, whatever f32 did there.
        let refused = withheld_because(&check(9, Some(1e-6), 0, 1)).unwrap();
        assert!(refused.contains("the f64 model refused 1 of the 10 variance queries"), "{refused}");
        // Queries neither refused nor compared (a failed one ends the check with its own reason).
        let none = withheld_because(&check(0, None, 0, 0)).unwrap();
        assert!(none.contains("no variance query"), "{none}");
    }

    /// The training log's columns, one row per episode; `start` says where the episode
    /// started (the initial configuration or a dictionary state).
    #[test]
    fn the_training_log_names_where_each_episode_started() {
        let log = |episode, success, from_initial| EpisodeLog {
            episode,
            epsilon: 0.25,
            success,
            steps: 3,
            total_reward: -1.5,
            dictionary_size: 2,
            failure: false,
            from_initial,
            actions: vec![0, 1, 2],
        };
        let csv = episodes_csv(&[log(1, false, true), log(2, true, false)]);
        assert_eq!(
            csv.lines().collect::<Vec<_>>(),
            [
                "episode,epsilon,success,steps,total_reward,dictionary_size,simulation_failure,start",
                "1,0.25,false,3,-1.5,2,false,initial",
                "2,0.25,true,3,-1.5,2,false,dictionary",
            ]
        );
    }

    /// A rerun is recognised by comparing summaries key by key: exactly the keys whose
    /// values differ (or that only one side has) are named, and two equal non-objects
    /// differ nowhere.
    #[test]
    fn differing_keys_name_exactly_the_keys_that_differ() {
        use serde_json::json;
        let (old, new) = (json!({"a": 1, "b": 2, "c": 3}), json!({"a": 1, "b": 5, "d": 4}));
        assert_eq!(differing_keys("task", &old, &new), ["task.b", "task.c", "task.d"]);
        assert!(differing_keys("task", &old, &old).is_empty());
        assert_eq!(differing_keys("settings", &json!(1), &json!(2)), ["settings"]);
        assert!(differing_keys("settings", &json!(1), &json!(1)).is_empty());
    }

    /// The summary's tallies are those of the files the run wrote: the best rate is the
    /// curve's highest and the training successes are the log's, and the policy picture
    /// replays the first test state the shipped model succeeds from.
    #[test]
    fn the_summary_tallies_the_curve_and_the_training_log() {
        let mut task = TaskSpec::builtin("fixed-zero-g").unwrap();
        task.test_states.count = 6;
        let mut settings = TrainSettings::from_task(&task, crate::train::Method::Opi, 3);
        settings.episodes = 6;
        settings.eval_every = 2;
        let root = tempfile::tempdir().unwrap();
        let job = TrainJob {
            task,
            settings,
            runs_root: root.path().to_path_buf(),
            name: "tally".into(),
            reproducible: true,
            force: false,
        };
        let (dir, summary) = execute(&job, &mut (), &AtomicBool::new(false)).unwrap();
        let rows = |file: &str| -> Vec<Vec<String>> {
            let text = std::fs::read_to_string(dir.join(file)).unwrap();
            text.lines().skip(1).map(|l| l.split(',').map(String::from).collect()).collect()
        };
        let rates: Vec<f64> = rows("curve.csv").iter().map(|r| r[1].parse().unwrap()).collect();
        let best = rates.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        assert!(best > 0.0 && rates.iter().any(|&r| r < best), "a curve that rises: {rates:?}");
        assert_eq!(summary.best_success_rate, best);
        let log = rows("episodes.csv");
        let successes = log.iter().filter(|r| r[2] == "true").count();
        assert!(successes != log.len() - successes, "successes and misses must differ in number here");
        assert_eq!(summary.training_successes, successes);
    }

    /// The policy picture shows the first test state the policy succeeds from, with that
    /// episode's actions replayed; with no success, the first test state's episode.
    #[test]
    fn the_policy_picture_replays_the_first_successful_episode() {
        let env = Environment::new(TaskSpec::builtin("fixed-zero-g").unwrap()).unwrap();
        let mut ws = env.workspace();
        let mut next = |s: &ArmState, a| env.step(s, a, &mut ws).unwrap().state;
        let first = env.model().initial_state();
        let second = next(&first, 1);
        let tests = TestSet {
            task: env.task().name.clone(),
            spec: env.task().test_states,
            states: vec![first.clone(), second.clone()],
        };
        let episode = |success, action| EpisodeResult {
            success,
            obstacle: false,
            failure: false,
            time: 0.4,
            actions: vec![action],
            total_reward: 0.0,
        };
        let opts = RenderOptions { title: Some("t".into()), ..RenderOptions::default() };
        let picture = |states: &[ArmState]| trajectory_svg(env.model(), states, env.circles(), &opts);
        let drawn = policy_picture(&env, &tests, &[episode(false, 2), episode(true, 0)], "t").unwrap();
        assert_eq!(drawn, picture(&[second.clone(), next(&second, 0)]));
        let drawn = policy_picture(&env, &tests, &[episode(false, 2), episode(false, 0)], "t").unwrap();
        assert_eq!(drawn, picture(&[first.clone(), next(&first, 2)]));
    }
}
