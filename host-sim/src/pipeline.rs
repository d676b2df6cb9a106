//! The main job: train on a task, evaluate as training goes, freeze the controller, and
//! write a complete run directory (curve, pictures, summary, models, test states).

use std::fmt::Write as _;
use std::path::PathBuf;
use std::sync::atomic::AtomicBool;

use anyhow::{Context, Result};
use serde::{Deserialize, Serialize};

use crate::controller::{Controller, ModelRef};
use crate::env::Environment;
use crate::eval::{TestSet, evaluate, run_episode};
use crate::plot::{Series, curve_svg};
use crate::render::{RenderOptions, trajectory_svg};
use crate::run::RunWriter;
use crate::task::TaskSpec;
use crate::train::{CurvePoint, EpisodeLog, Progress, TrainSettings, train};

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

fn first_reaching(curve: &[CurvePoint], rate: f64) -> Option<usize> {
    curve.iter().find(|p| p.success_rate >= rate - 1e-12).map(|p| p.episode)
}

/// The learning curve as CSV.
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

fn episodes_csv(log: &[EpisodeLog]) -> String {
    let mut s = String::from("episode,epsilon,success,steps,total_reward,dictionary_size\n");
    for e in log {
        let _ = writeln!(
            s,
            "{},{},{},{},{},{}",
            e.episode, e.epsilon, e.success, e.steps, e.total_reward, e.dictionary_size
        );
    }
    s
}

/// Compares the first greedy decision of two controllers on every test state.
fn first_decisions(
    env: &Environment,
    a: &Controller<'_>,
    b: &Controller<'_>,
    tests: &TestSet,
) -> Result<(usize, usize)> {
    let mut ws = env.workspace();
    let (mut agree, mut tied) = (0, 0);
    for s in &tests.states {
        let da = a.decide(env, s, &mut ws)?;
        let db = b.decide(env, s, &mut ws)?;
        if da.choice.action == db.choice.action {
            agree += 1;
        } else {
            let scale = db.choice.best_score.abs().max(1.0);
            let margin = db.choice.best_score - db.choice.runner_up.unwrap_or(f64::NEG_INFINITY);
            if margin <= 1e-6 * scale {
                tied += 1;
            }
        }
    }
    Ok((agree, tied))
}

/// A picture of the greedy policy reaching for the goal from the first test state it
/// succeeds from (or the first test state if none), goal and obstacle drawn.
fn policy_picture(env: &Environment, controller: &Controller<'_>, tests: &TestSet, title: &str) -> Result<String> {
    let mut start = &tests.states[0];
    for s in &tests.states {
        if run_episode(env, controller, s)?.success {
            start = s;
            break;
        }
    }
    let mut ws = env.workspace();
    let mut states = vec![start.clone()];
    let mut state = start.clone();
    for _ in 0..env.task().episode.max_decisions() {
        let d = controller.decide(env, &state, &mut ws)?;
        states.push(d.transition.state.clone());
        if d.transition.outcome.is_terminal() {
            break;
        }
        state = d.transition.state;
    }
    let opts = RenderOptions { title: Some(title.to_string()), ..RenderOptions::default() };
    Ok(trajectory_svg(env.model(), &states, env.circles(), &opts))
}

/// Runs the job and writes `runs_root/name/`. On error or interruption the partial directory
/// is left hidden with an `INCOMPLETE` note, and the error is returned.
pub fn execute(job: &TrainJob, progress: &mut dyn Progress, cancel: &AtomicBool) -> Result<(PathBuf, Summary)> {
    let started = std::time::Instant::now();
    let env = Environment::new(job.task.clone())?;
    let tests = TestSet::generate(&env, &job.task.test_states).context("making the test states")?;
    let writer = RunWriter::create(&job.runs_root, &job.name)?;
    let result = (|| -> Result<Summary> {
        writer.write("task.toml", toml::to_string(&job.task)?.as_bytes())?;
        writer.write("test-states.json", tests.to_json()?.as_bytes())?;
        let outcome = train(&env, &tests, &job.settings, job.reproducible, progress, cancel)?;
        writer.write("curve.csv", curve_csv(&outcome.curve).as_bytes())?;
        writer.write("episodes.csv", episodes_csv(&outcome.episodes).as_bytes())?;
        let points: Vec<(f64, f64, f64)> =
            outcome.curve.iter().map(|p| (p.episode as f64, p.success_rate, p.mean_time_to_goal_s)).collect();
        let title = format!("{} ({}, seed {})", job.task.name, job.settings.method.name(), job.settings.seed);
        let paper_duration = job.task.episode.duration * job.task.episode.paper_seconds_per_unit();
        let svg = curve_svg(&title, &[Series { label: "", points: &points }], paper_duration)?;
        writer.write("curve.svg", svg.as_bytes())?;
        writer.write("model.gptd", &outcome.model_f32)?;
        writer.write("model-f64.gptd", &outcome.model_f64)?;

        let shipped = Controller::new(ModelRef::parse(&outcome.model_f32)?, &env)?;
        let reference = Controller::new(ModelRef::parse(&outcome.model_f64)?, &env)?;
        let shipped_eval = evaluate(&env, &shipped, &tests)?;
        let (agree, tied) = first_decisions(&env, &shipped, &reference, &tests)?;
        writer.write("policy.svg", policy_picture(&env, &shipped, &tests, &title)?.as_bytes())?;

        let curve = &outcome.curve;
        let last = curve.last().context("empty learning curve")?;
        let stats = outcome.stats;
        Ok(Summary {
            task: job.task.name.clone(),
            method: job.settings.method.name().to_string(),
            seed: job.settings.seed,
            episodes: outcome.episodes.len(),
            episodes_to_90: first_reaching(curve, 0.9),
            episodes_to_99: first_reaching(curve, 0.99),
            episodes_to_100: first_reaching(curve, 1.0),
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
                bytes: outcome.model_f32.len(),
            },
            settings: job.settings.clone(),
            task_spec: job.task.clone(),
        })
    })();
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
