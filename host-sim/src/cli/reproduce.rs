//! `octo reproduce`: all four tasks over several seeds, and a Markdown report against the
//! paper's results.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::rc::Rc;

use anyhow::{Context, Result, bail, ensure};
use clap::Args;

use super::train::{Bar, cancel_flag};
use crate::arm::{BaseMode, ContactPart, Preset};
use crate::env::Environment;
use crate::eval::TestSet;
use crate::pipeline::{
    F32_VARIANCE_TOLERANCE, Summary, TrainJob, VarianceCheck, curve_csv, execute_on, make_test_states, reaches,
};
use crate::plot::{Series, curve_svg};
use crate::run::{interrupted_runs, write_file};
use crate::task::{BUILTIN_TASKS, TaskSpec, TimeOut};
use crate::train::{Method, Noise, TrainSettings};

/// What the paper reports per task: success target, episodes to reach it, dictionary size.
struct PaperResult {
    target: f64,
    episodes: usize,
    dictionary: Option<usize>,
    note: &'static str,
}

const PAPER: [PaperResult; 4] = [
    PaperResult { target: 1.0, episodes: 10, dictionary: Some(200), note: "100 % after 10 episodes" },
    PaperResult { target: 1.0, episodes: 20, dictionary: Some(350), note: "100 % after 20 episodes" },
    PaperResult { target: 0.99, episodes: 270, dictionary: Some(600), note: "99 % after 270 episodes" },
    PaperResult { target: 0.40, episodes: 1000, dictionary: None, note: "peak ≈ 40 % after ≈ 1000 episodes" },
];

/// Where `octo reproduce` writes unless told otherwise.
const DEFAULT_OUT: &str = "docs/reproduce";

/// A run's (episode, success rate, mean time to goal) points, as `curve.csv` holds them.
type Curve = Vec<(f64, f64, f64)>;

/// What a planned run of `reproduce` does.
enum Work {
    /// Take this finished run's summary and curve (`--reuse`).
    Reuse(Box<(Summary, Curve)>),
    /// Train it on its task's test states, shared by the task's runs.
    Train(Rc<TestSet>),
}

/// The most seeds a reproduce takes (every job is listed before the first runs, and a
/// thousand seeds of the four tasks would already train for weeks).
const MAX_SEEDS: u64 = 1000;

/// Reproduce the paper's four experiments.
#[derive(Debug, Args)]
// A negative value is a value (`--gravity -1`), not an unknown flag.
#[command(allow_negative_numbers = true)]
pub struct ReproduceArgs {
    /// Seeds per task (1, 2, …, S), at most 1000.
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..=MAX_SEEDS))]
    pub seeds: u64,
    /// Output directory for the report, curves and run directories.
    #[arg(long, default_value = DEFAULT_OUT)]
    pub out: PathBuf,
    /// Only these tasks (default: all four, or with `--task-dir` those of the four it holds).
    #[arg(long, value_delimiter = ',')]
    pub tasks: Vec<String>,
    /// Read each task from `<DIR>/<task>.toml` instead of the built-in definition (for
    /// example `tasks/paper-si`, the experiments on the SI arm); the paper's results are
    /// matched by the task name.
    #[arg(long, value_name = "DIR")]
    pub task_dir: Option<PathBuf>,
    /// Learning algorithm.
    #[arg(long, value_enum, default_value_t = Method::Opi)]
    pub method: Method,
    /// No progress bars.
    #[arg(long)]
    pub quiet: bool,
    /// Replace existing runs under the output directory even if they were made with another
    /// task definition or other settings (for example after editing a task file).
    #[arg(long)]
    pub force: bool,
    /// Take a finished run already under the output directory, made with the same task
    /// definition and settings, instead of training it again: to finish an interrupted
    /// reproduce, or to gather seeds trained side by side with `octo train --runs-dir
    /// <OUT>/runs --name <task>-<method>-seed<S>`. (The task and settings are compared, not
    /// the program that made the run.) Not with `--force`, which replaces runs, not takes them.
    #[arg(long, conflicts_with = "force")]
    pub reuse: bool,
    /// Freeze every run's models with their posterior-variance factors, as `octo train
    /// --freeze-variance` does (each run checks its own f32 variances); the report says on
    /// how many seeds of each task `model.gptd` carries them. With `--reuse`, only runs
    /// trained with the flag are taken.
    #[arg(long)]
    pub freeze_variance: bool,
}

/// The report's line on the variance factors of runs frozen with them: on how many seeds
/// `model.gptd` carries them, the largest f32 difference measured, the range of the
/// relative pivot r, and why the others ship mean only.
fn variance_line(summaries: &[Summary]) -> String {
    let checks: Vec<&VarianceCheck> = summaries.iter().filter_map(|s| s.shipped_model.variance.as_ref()).collect();
    let shipped = checks.iter().filter(|c| c.shipped_in_f32).count();
    let mut line = format!(
        "Variance factors (`--freeze-variance`): `model.gptd` carries them on {shipped} of {} seed{}",
        summaries.len(),
        if summaries.len() == 1 { "" } else { "s" }
    );
    if let Some(worst) = checks.iter().filter_map(|c| c.max_error_over_prior).reduce(f64::max) {
        let queries: usize = checks.iter().map(|c| c.compared).sum();
        line += &format!(
            "; f32 variances within {worst:.1e} of k(x, x) of the f64 ones over {queries} compared queries \
             (the largest over seeds; tolerance {:e})",
            F32_VARIANCE_TOLERANCE
        );
    }
    let pivots: Vec<f64> = checks.iter().filter_map(|c| c.relative_pivot).collect();
    if let (Some(lo), Some(hi)) = (pivots.iter().copied().reduce(f64::min), pivots.iter().copied().reduce(f64::max)) {
        line += &format!("; relative pivot r {lo:.2e}–{hi:.2e}");
    }
    let reasons: Vec<String> = summaries
        .iter()
        .filter_map(|s| {
            let why = s
                .shipped_model
                .variance
                .as_ref()
                .map_or(Some("no variance check recorded"), |c| c.withheld_because.as_deref())?;
            Some(format!("seed {}: {why}", s.settings.seed))
        })
        .collect();
    if reasons.is_empty() {
        line.push('.');
    } else {
        line += &format!(". Mean only: {}.", reasons.join("; "));
    }
    line
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 { v[n / 2] } else { 0.5 * (v[n / 2 - 1] + v[n / 2]) }
}

fn stat(values: &[f64], fmt: impl Fn(f64) -> String) -> String {
    if values.is_empty() {
        return "–".into();
    }
    let mut v = values.to_vec();
    let m = median(&mut v);
    if v.len() == 1 { fmt(m) } else { format!("{} ({}–{})", fmt(m), fmt(v[0]), fmt(v[v.len() - 1])) }
}

/// Median and range over seeds of "episodes to target", where a seed that never reached the
/// target within its `budget` of episodes is right-censored: it counts as "more than
/// `budget`", never as a small number. A median that involves a censored seed is reported
/// as a lower bound (`>N`).
fn censored_stat(values: &[Option<usize>], budget: usize) -> String {
    if values.is_empty() {
        return "–".into();
    }
    let mut v = values.to_vec();
    v.sort_by_key(|e| e.unwrap_or(usize::MAX));
    let n = v.len();
    let show = |e: Option<usize>| e.map_or_else(|| format!(">{budget}"), |e| e.to_string());
    let median = if n % 2 == 1 {
        show(v[n / 2])
    } else {
        match (v[n / 2 - 1], v[n / 2]) {
            (Some(a), Some(b)) => format!("{:.0}", 0.5 * (a + b) as f64),
            // The mean of a and something beyond the budget exceeds (a + budget)/2.
            (Some(a), None) => format!(">{:.0}", 0.5 * (a + budget) as f64),
            (None, _) => format!(">{budget}"),
        }
    };
    if n == 1 { median } else { format!("{median} ({}–{})", show(v[0]), show(v[n - 1])) }
}

/// What the report's table takes from one seed's run.
struct SeedResult {
    /// The first evaluated episode at or above the paper's target (`None`: never).
    to_target: Option<usize>,
    final_success: f64,
    best_success: f64,
    dictionary: usize,
    time_to_goal_s: f64,
    wall_s: f64,
}

/// The report table's row of a task: median and range over the seeds of each column, beside
/// the paper's figures; `episode_budget` is what a seed that never reached the target ran.
fn table_row(name: &str, paper: &PaperResult, episode_budget: usize, seeds: &[SeedResult]) -> String {
    let pct = |v: f64| format!("{:.0} %", 100.0 * v);
    let column = |f: fn(&SeedResult) -> f64| seeds.iter().map(f).collect::<Vec<f64>>();
    let to_target: Vec<Option<usize>> = seeds.iter().map(|s| s.to_target).collect();
    let reached = format!("{}/{} seeds reached it", to_target.iter().flatten().count(), seeds.len());
    let peak = paper.target < 0.99;
    let target = if peak { format!("peak ≥ {}", pct(paper.target)) } else { pct(paper.target) };
    let episodes_cell = format!(
        "{} ({reached}; paper {}{})",
        censored_stat(&to_target, episode_budget),
        if peak { "≈ " } else { "" },
        paper.episodes
    );
    format!(
        "| {name} | {} | {target} | {episodes_cell} | {} | {} | {} ({}) | {} | {} |",
        paper.note,
        stat(&column(|s| s.final_success), pct),
        stat(&column(|s| s.best_success), pct),
        stat(&column(|s| s.dictionary as f64), |v| format!("{v:.0}")),
        paper.dictionary.map_or("–".into(), |d| format!("≈ {d}")),
        stat(&column(|s| s.time_to_goal_s), |v| format!("{v:.2}")),
        stat(&column(|s| s.wall_s), |v| format!("{v:.0}")),
    )
}

/// The episode of the first curve point (episode, success rate, time to goal) whose success
/// rate reaches `target`: the rule by which the pipeline writes a summary's `episodes_to_99`
/// and `episodes_to_100`, applied to every target, the obstacle task's 40 % included.
fn first_at_or_above(curve: &[(f64, f64, f64)], target: f64) -> Option<usize> {
    curve.iter().find(|&&(_, success, _)| reaches(success, target)).map(|&(episode, _, _)| episode as usize)
}

/// The report sets each task beside the paper's experiment of the same name, so a task file
/// must have that experiment's defining features: a fixed base with contact anywhere for
/// tasks 1 and 2, a rotating base with tip contact for 3 and 4, an obstacle in 4 only, and a
/// net weight on the arm at rest in 2 and 3 only ([`weighs_at_rest`]).
fn check_experiment(name: &str, task: &TaskSpec) -> Result<()> {
    let wants_weight = name.ends_with("gravity");
    let weighs = weighs_at_rest(task)?;
    ensure!(
        weighs == wants_weight,
        "task `{}` given for the paper's `{name}` is not that experiment: the paper's {} gravity, and at rest this \
         arm {} (`gravity`, and on rl-competition `surface_level`: buoyancy cancels gravity below the surface)",
        task.name,
        if wants_weight { "has" } else { "has no" },
        if weighs { "has a net weight" } else { "weighs nothing" }
    );
    let rotating = name.starts_with("rotating");
    let (base, contact, obstacle) = if rotating {
        (BaseMode::Rotating, ContactPart::Tip, name == "rotating-obstacle")
    } else {
        (BaseMode::Fixed, ContactPart::Any, false)
    };
    ensure!(
        task.arm.base == base && task.goal.contact == contact && task.obstacle.is_some() == obstacle,
        "task `{}` given for the paper's `{name}` is not that experiment: it has a {} base, {} contact and {} \
         obstacle, the paper's has a {base} base, {contact} contact and {} obstacle",
        task.name,
        task.arm.base,
        task.goal.contact,
        if task.obstacle.is_some() { "an" } else { "no" },
        if obstacle { "an" } else { "no" }
    );
    Ok(())
}

/// Whether gravity moves the task's arm at rest: on `paper-si` a net weight g·(1 − ρ_fluid/ρ_arm)
/// ≠ 0; on `rl-competition` g > 0 with a node of the initial arm at or above the water
/// surface (below it buoyancy cancels gravity, so the built-in "zero-g" task's g = 0.01
/// weighs nothing until the arm rises through the surface): [`ArmModel::net_weight`] of the
/// initial arm.
///
/// [`ArmModel::net_weight`]: crate::arm::ArmModel::net_weight
fn weighs_at_rest(task: &TaskSpec) -> Result<bool> {
    let model = task.arm_model()?;
    Ok(model.net_weight(model.initial_state().nodes()) != 0.0)
}

/// Runs `octo reproduce`.
pub fn run(args: &ReproduceArgs) -> Result<()> {
    ensure!((1..=MAX_SEEDS).contains(&args.seeds), "--seeds must be 1 to {MAX_SEEDS}, not {}", args.seeds);
    ensure!(
        !(args.force && args.reuse),
        "--force and --reuse contradict each other (--force replaces the runs under the output directory, \
         --reuse takes them as they are): pass one of them"
    );
    crate::run::check_output_dir("--out", &args.out)
        .context("the report, its curves and its runs go in a directory: pass another --out")?;
    if let Some(dir) = &args.task_dir {
        ensure!(dir.is_dir(), "--task-dir {}: no such directory", dir.display());
    }
    for (i, name) in args.tasks.iter().enumerate() {
        ensure!(!args.tasks[..i].contains(name), "--tasks names `{name}` twice");
    }
    let tasks: Vec<String> = match (&args.task_dir, args.tasks.is_empty()) {
        (_, false) => args.tasks.clone(),
        (None, true) => BUILTIN_TASKS.iter().map(|s| s.to_string()).collect(),
        (Some(dir), true) => {
            let held: Vec<String> = BUILTIN_TASKS
                .iter()
                .filter(|t| dir.join(format!("{t}.toml")).is_file())
                .map(|t| t.to_string())
                .collect();
            ensure!(
                !held.is_empty(),
                "{} holds none of {}",
                dir.display(),
                BUILTIN_TASKS.map(|t| format!("{t}.toml")).join(", ")
            );
            held
        }
    };
    let load = |name: &str| -> Result<TaskSpec> {
        match &args.task_dir {
            Some(dir) => TaskSpec::load(&dir.join(format!("{name}.toml"))),
            None => TaskSpec::builtin(name),
        }
    };
    // The command that regenerates this report, where it is.
    let command = format!(
        "cargo run --release -- reproduce --seeds {} --method {}{}{}{}",
        args.seeds,
        args.method.name(),
        args.task_dir.as_ref().map_or(String::new(), |d| format!(" --task-dir {}", d.display())),
        if args.tasks.is_empty() { String::new() } else { format!(" --tasks {}", args.tasks.join(",")) },
        if args.out == Path::new(DEFAULT_OUT) { String::new() } else { format!(" --out {}", args.out.display()) },
    );
    let runs_root = args.out.join("runs");
    let started = std::time::Instant::now();
    // Every job is built and validated before the first one runs, so that a refused run
    // (a bad task, a run it may not replace) does not surface after hours of work.
    let mut plan = Vec::new();
    for name in &tasks {
        let index = BUILTIN_TASKS
            .iter()
            .position(|t| t == name)
            .with_context(|| format!("unknown task `{name}` (the paper's tasks: {})", BUILTIN_TASKS.join(", ")))?;
        let task = load(name)?;
        check_experiment(name, &task)?;
        let jobs: Vec<TrainJob> = (1..=args.seeds)
            .map(|seed| TrainJob {
                task: task.clone(),
                settings: TrainSettings {
                    freeze_variance: args.freeze_variance,
                    ..TrainSettings::from_task(&task, args.method, seed)
                },
                runs_root: runs_root.clone(),
                name: format!("{}-{}-seed{}", name, args.method.name(), seed),
                reproducible: false,
                force: args.force,
            })
            .collect();
        // With --reuse, the finished runs are read now too (summary and curve), so that an
        // unreadable one is also refused before any training.
        let mut planned = Vec::new();
        for job in jobs {
            job.validate().with_context(|| format!("run {}", job.name))?;
            let finished =
                if args.reuse { job.finished_run().with_context(|| format!("run {}", job.name))? } else { None };
            let finished = match finished {
                Some((dir, summary)) => {
                    let curve = run_curve(&dir, &task, &summary).with_context(|| format!("run {}", job.name))?;
                    Some((summary, curve))
                }
                None => None,
            };
            planned.push((job, finished));
        }
        // A task's test states are the same for every seed. Made here, once per task that
        // trains, a protocol its arm cannot satisfy is found before any task trains, not
        // after the tasks before it have.
        let mut tests: Option<Rc<TestSet>> = None;
        let mut work = Vec::with_capacity(planned.len());
        for (job, finished) in planned {
            let next = match finished {
                Some(run) => Work::Reuse(Box::new(run)),
                None => Work::Train(match &tests {
                    Some(made) => Rc::clone(made),
                    None => {
                        let env = Environment::new(task.clone())?;
                        let made = make_test_states(&env, cancel_flag()).with_context(|| format!("task {name}"))?;
                        Rc::clone(tests.insert(Rc::new(made)))
                    }
                }),
            };
            work.push((job, next));
        }
        plan.push((name, task, &PAPER[index], work));
    }
    let mut report = String::new();
    let _ = writeln!(report, "# Reproducing Engel, Szabo & Volkinshtein (NIPS 2005)\n");
    let counts: Vec<(&str, usize)> =
        plan.iter().map(|(name, task, _, _)| (name.as_str(), task.test_states.count)).collect();
    let _ = writeln!(
        report,
        "Command: `{command}`; {} seed(s) per task, \
         medians with ranges over seeds. Success rates are greedy-policy rates on {}; \"episodes to target\" \
         is the first evaluated training episode at which the \
         paper's target rate was reached (episode 0: the untrained policy), a seed that never reached it \
         counting as more than its episode budget (`>N`), so that a median over seeds is never taken over \
         the successful seeds only.\n",
        args.seeds,
        test_states_phrase(&counts)
    );
    let _ = writeln!(
        report,
        "| task | paper | target | episodes to target | final success | best success | final dictionary (paper) | time to goal (s) | wall time (s) |"
    );
    let _ = writeln!(report, "|---|---|---|---|---|---|---|---|---|");
    let mut sections = String::new();
    let runs_in_plan: usize = plan.iter().map(|(_, _, _, jobs)| jobs.len()).sum();
    let finished_runs = || {
        plan.iter().flat_map(|(_, _, _, jobs)| jobs).filter_map(|(job, work)| match work {
            Work::Reuse(run) => Some((job, &**run)),
            Work::Train(_) => None,
        })
    };
    let reused: Vec<String> = finished_runs().map(|(job, _)| job.name.clone()).collect();
    let reused_wall_s: f64 = finished_runs().map(|(_, (summary, _))| summary.wall_s).sum();
    // As `octo train` does: partial directories of interrupted runs are not this command's to
    // delete, but they take space and are easily taken for runs.
    for stale in interrupted_runs(&runs_root) {
        eprintln!(
            "note: {} looks like the leftover of an interrupted run (incomplete, and no process is writing it); \
             delete it if you do not need it",
            stale.display()
        );
    }
    // The report is written last. An older one left beside the curves and runs this command
    // replaces would pass for their report if the command stopped half-way, so it goes first.
    let report_path = args.out.join("report.md");
    match std::fs::remove_file(&report_path) {
        Err(e) if e.kind() != std::io::ErrorKind::NotFound => {
            return Err(e).with_context(|| format!("removing the old {}", report_path.display()));
        }
        _ => {}
    }
    for (name, task, paper, jobs) in plan {
        let mut summaries = Vec::new();
        let mut curves = Vec::new();
        for (job, work) in jobs {
            let seed = job.settings.seed;
            let (summary, points) = match work {
                Work::Reuse(run) => *run,
                Work::Train(tests) => {
                    let mut bar = Bar::new(job.settings.episodes, &format!("{name} s{seed}"), args.quiet);
                    let result = execute_on(&job, &tests, &mut bar, cancel_flag());
                    bar.finish();
                    let (dir, summary) = result.with_context(|| format!("run {}", job.name))?;
                    let curve = run_curve(&dir, &task, &summary).with_context(|| format!("run {}", job.name))?;
                    (summary, curve)
                }
            };
            curves.push((format!("seed {seed}"), points));
            summaries.push(summary);
        }
        let seeds: Vec<SeedResult> = summaries
            .iter()
            .zip(&curves)
            .map(|(s, (_, curve))| SeedResult {
                to_target: first_at_or_above(curve, paper.target),
                final_success: s.final_success_rate,
                best_success: s.best_success_rate,
                dictionary: s.final_dictionary_size,
                time_to_goal_s: s.final_mean_time_to_goal_s,
                wall_s: s.wall_s,
            })
            .collect();
        let _ = writeln!(report, "{}", table_row(name, paper, task.training.episodes, &seeds));
        let series: Vec<Series<'_>> = curves.iter().map(|(l, p)| Series { label: l, points: p }).collect();
        let svg = curve_svg(
            &format!("{name} ({})", args.method.name()),
            &series,
            task.episode.duration * task.episode.paper_seconds_per_unit(),
        )?;
        let file = format!("curve-{name}.svg");
        write_file(&args.out.join(&file), svg.as_bytes())?;
        let _ = writeln!(sections, "\n## {name}\n\n{}\n\n![{name} learning curves]({file})\n", task.description);
        // The runs' own settings, where from_task already dropped the bonus for GPSARSA.
        let first = &summaries[0];
        let _ = writeln!(
            sections,
            "Goal ({:.3}, {:.3}) radius {:.3} {}, contact: {}; {} actions; {} training episodes, evaluation every {}{}{}{}.\n",
            task.goal.circle.x,
            task.goal.circle.y,
            task.goal.circle.radius,
            if task.arm.preset == Preset::PaperSi { "m" } else { "arm units" },
            task.goal.contact,
            task.actions.len(),
            task.training.episodes,
            task.training.eval_every,
            match task.training.timeout {
                TimeOut::Bootstrap => "",
                TimeOut::Terminal => "; time-outs learned as terminal",
            },
            if first.settings.variance_bonus > 0.0 {
                format!("; exploration bonus β = {} (r + V̂ + β·σ in training)", first.settings.variance_bonus)
            } else {
                String::new()
            },
            match task.training.noise {
                None => "",
                Some(Noise::Deterministic) => "; deterministic GPTD noise for every method",
                Some(Noise::MonteCarlo) => "; Monte-Carlo GPTD noise for every method",
            }
        );
        let learned = &first.settings;
        let state_kernel = match learned.kernel_length_scale {
            None => "polynomial".to_string(),
            Some(l) => format!("Gaussian (ℓ = {l})"),
        };
        // GPSARSA's kernel is a product: the state part times the action kernel.
        let kernel = if learned.method == Method::Sarsa {
            format!(
                "{state_kernel} state kernel (amplitude {}) times an action kernel of cross-correlation {}",
                learned.kernel_amplitude, learned.action_cross
            )
        } else {
            format!("{state_kernel} kernel, amplitude {}", learned.kernel_amplitude)
        };
        let _ = writeln!(
            sections,
            "Learner: {kernel}; noise variance σ² = {}; ALD threshold ν = {}; capacity {}; ε₀ = {}, N½ = {}.\n",
            learned.noise_variance, learned.ald_threshold, learned.capacity, learned.epsilon0, learned.n_half,
        );
        if learned.freeze_variance {
            let _ = writeln!(sections, "{}\n", variance_line(&summaries));
        }
        let _ = writeln!(
            sections,
            "Arm picture of seed 1's learned policy: [policy.svg](runs/{}-{}-seed1/policy.svg).",
            name,
            args.method.name()
        );
        let _ = writeln!(
            sections,
            "Seed 1: final dictionary {}, learner guards fired {}.",
            first.final_dictionary_size, first.learner.guard_activations
        );
    }
    let _ = writeln!(report, "{sections}");
    let elapsed_s = started.elapsed().as_secs_f64();
    if reused.is_empty() {
        let _ = writeln!(report, "Total wall time: {elapsed_s:.0} s on this machine.");
    } else {
        let trained = match runs_in_plan - reused.len() {
            0 => "trained no runs".to_string(),
            1 => "trained 1 run".to_string(),
            n => format!("trained {n} runs"),
        };
        let taken = match reused.len() {
            1 => "1 finished run as it was".to_string(),
            n => format!("the {n} finished runs as they were"),
        };
        let _ = writeln!(
            report,
            "This command {trained} ({elapsed_s:.0} s on this machine) and took {taken} (`--reuse`: \
             finished, same task definition and settings): {}. Their wall times (the table's) are \
             those of their own runs, {reused_wall_s:.0} s in sum.",
            reused.join(", ")
        );
    }
    write_file(&report_path, report.as_bytes())?;
    println!("report written to {}", report_path.display());
    Ok(())
}

/// "each task's N fixed test start states", or each task's number where they differ.
fn test_states_phrase(counts: &[(&str, usize)]) -> String {
    let states =
        |n: usize| if n == 1 { "1 fixed test start state".to_string() } else { format!("{n} fixed test start states") };
    match counts.first() {
        Some(&(_, n)) if counts.iter().all(|&(_, m)| m == n) => format!("each task's {}", states(n)),
        _ => {
            let each: Vec<String> = counts.iter().map(|(name, n)| format!("{name}: {n}")).collect();
            format!(
                "each task's fixed test start states, which differ in number between the tasks ({})",
                each.join(", ")
            )
        }
    }
}

/// The hint of a reused run's curve that cannot be taken.
const RETRAIN: &str = "the run cannot be reused as it is; retrain this seed alone (`octo train --force` with the run's \
                       --runs-dir and --name), or every seed (reproduce without --reuse)";

/// The points of the finished run `dir`'s `curve.csv` ([`read_curve`]), which must also agree
/// with the run's own `summary`: its last row is the summary's final evaluation after the
/// summary's episodes, and its best rate the summary's best. Both files are written from the
/// same numbers, with shortest round-trip decimals (`curve.csv` by `{}`, `summary.json` by
/// serde_json with `float_roundtrip`), so they are compared exactly.
fn run_curve(dir: &Path, task: &TaskSpec, summary: &Summary) -> Result<Curve> {
    let path = dir.join("curve.csv");
    let curve = read_curve(&path, task)?;
    let &(episode, rate, time) = curve.last().context("empty curve")?;
    let best = curve.iter().map(|&(_, r, _)| r).fold(0.0, f64::max);
    let summary_file = dir.join(crate::run::SUMMARY_FILE);
    ensure!(
        episode == summary.episodes as f64
            && rate == summary.final_success_rate
            && time == summary.final_mean_time_to_goal_s,
        "{} disagrees with {}: its last evaluation is episode {episode}, success rate {rate}, time to goal {time}, \
         the summary's final one episode {}, success rate {}, time to goal {}; {RETRAIN}",
        path.display(),
        summary_file.display(),
        summary.episodes,
        summary.final_success_rate,
        summary.final_mean_time_to_goal_s,
    );
    ensure!(
        best == summary.best_success_rate,
        "{} disagrees with {}: its best success rate is {best}, the summary's {}; {RETRAIN}",
        path.display(),
        summary_file.display(),
        summary.best_success_rate,
    );
    Ok(curve)
}

/// The (episode, success rate, mean time to goal) points of a run's `curve.csv` of `task`,
/// refused unless it is a curve the pipeline could have written (a reused run's curve is read
/// back, and the report's episodes to target follow it): the header [`curve_csv`] writes,
/// then rows of as many fields, all finite numbers, episodes whole and strictly increasing
/// from 0, success rates whole numbers of the task's test states in [0, 1], and mean times to
/// goal in [0, the episode's duration] (a failed test episode counts as the whole episode).
fn read_curve(path: &Path, task: &TaskSpec) -> Result<Curve> {
    let csv = crate::input::read_text(path)?;
    let expected = curve_csv(&[]);
    let expected = expected.trim_end();
    let mut lines = csv.lines();
    let header = lines.next().unwrap_or("");
    ensure!(
        header == expected,
        "{} line 1: expected the header {expected:?}, found {header:?}; {RETRAIN}",
        path.display()
    );
    let columns = expected.split(',').count();
    let n = task.test_states.count;
    let full = task.episode.duration * task.episode.paper_seconds_per_unit();
    let mut points: Curve = Vec::new();
    for (index, line) in lines.enumerate() {
        let at = || format!("{} line {}", path.display(), index + 2);
        let fields: Vec<&str> = line.split(',').map(str::trim).collect();
        ensure!(
            fields.len() == columns,
            "{}: expected {columns} fields like the header ({expected}), found {} in {line:?}; {RETRAIN}",
            at(),
            fields.len()
        );
        let mut numbers = Vec::with_capacity(columns);
        for (name, field) in expected.split(',').zip(&fields) {
            let value = field.parse::<f64>().ok().filter(|v| v.is_finite());
            let Some(value) = value else {
                bail!("{}: {name} {field:?} is not a finite number, in {line:?}; {RETRAIN}", at());
            };
            numbers.push(value);
        }
        let (rate, time) = (numbers[1], numbers[2]);
        let Ok(episode) = fields[0].parse::<usize>() else {
            bail!("{}: episode {:?} is not a whole number of episodes (0, 1, 2, …); {RETRAIN}", at(), fields[0]);
        };
        let episode = episode as f64;
        match points.last() {
            None => ensure!(
                episode == 0.0,
                "{}: the first evaluation is of episode {episode}, not 0 (the untrained policy); {RETRAIN}",
                at()
            ),
            Some(&(previous, _, _)) => ensure!(
                episode > previous,
                "{}: episode {episode} follows episode {previous}: the episodes must increase; {RETRAIN}",
                at()
            ),
        }
        ensure!((0.0..=1.0).contains(&rate), "{}: success rate {rate} is outside [0, 1]; {RETRAIN}", at());
        // A rate is k of the task's n test states; the margin is far below one state's share.
        let k = rate * n as f64;
        ensure!(
            (k - k.round()).abs() <= 1e-9,
            "{}: success rate {rate} is no whole number of the task's {n} test states; {RETRAIN}",
            at()
        );
        // The mean of times each at most the duration; the margin allows for the sum's rounding.
        ensure!(
            (0.0..=full * (1.0 + 1e-9)).contains(&time),
            "{}: mean time to goal {time} s is outside [0, {full}] (0 to the episode's duration, which a \
             failed test episode counts); {RETRAIN}",
            at()
        );
        points.push((episode, rate, time));
    }
    ensure!(!points.is_empty(), "{}: curve.csv holds no evaluation; {RETRAIN}", path.display());
    Ok(points)
}

#[cfg(test)]
mod tests {
    use super::run;
    use super::{
        Curve, PaperResult, ReproduceArgs, SeedResult, censored_stat, first_at_or_above, read_curve, stat, table_row,
        test_states_phrase,
    };
    use super::{F32_VARIANCE_TOLERANCE, Summary, VarianceCheck, variance_line};
    use crate::task::TaskSpec;

    /// The built-in task 1 with 5 test states (its episode lasts 4 s on the paper's clock).
    fn five_state_task() -> TaskSpec {
        let mut task = TaskSpec::builtin("fixed-zero-g").unwrap();
        task.test_states.count = 5;
        assert_eq!(task.episode.duration * task.episode.paper_seconds_per_unit(), 4.0);
        task
    }

    const HEADER: &str = "episode,success_rate,mean_time_to_goal_s,dictionary_size,epsilon,wall_s\n";

    /// `curve.csv` holding `rows` under the header, read back for the 5-state task.
    fn read_rows(rows: &str) -> anyhow::Result<Curve> {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("curve.csv");
        std::fs::write(&path, format!("{HEADER}{rows}")).unwrap();
        read_curve(&path, &five_state_task())
    }

    #[test]
    fn a_curve_line_that_does_not_parse_is_an_error_not_a_missing_point() {
        let good = "0,0,4,0,0.2,1.0\n5,0.4,3.28,9,0.1,2.0\n";
        assert_eq!(read_rows(good).unwrap(), vec![(0.0, 0.0, 4.0), (5.0, 0.4, 3.28)]);
        // The last line may lack its newline.
        assert_eq!(read_rows(good.trim_end()).unwrap().len(), 2);
        for bad in ["garbage", "2,nan,inf,3,0,0", "3,0.5", ""] {
            let err = read_rows(&format!("0,0,4,0,0.2,1.0\n{bad}\n")).unwrap_err().to_string();
            assert!(err.contains("curve.csv line 3: "), "{bad:?}: {err}");
            assert!(err.contains("retrain this seed alone"), "{bad:?}: {err}");
        }
        assert!(read_rows("").unwrap_err().to_string().contains("holds no evaluation"));
    }

    /// Each refusal of a curve the pipeline could not have written, by the line and what is
    /// wrong with it; each bad row follows a good first row, so the error is on line 3.
    #[test]
    fn a_curve_the_pipeline_could_not_have_written_is_refused_by_line() {
        let first = "0,0,4,0,0.2,1.0\n";
        let cases = [
            // The reviewer's truncated last line: 3 of 6 columns, no newline.
            ("30,0.4,3.28", "expected 6 fields like the header"),
            ("30,0.4,3.28,9,0.1,2.0,7", "found 7"),
            ("30,0.4,3.28,9,inf,2.0", "epsilon \"inf\" is not a finite number"),
            ("30,0.4,3.28,9,0.1,NaN", "wall_s \"NaN\" is not a finite number"),
            ("30.5,0.4,3.28,9,0.1,2.0", "episode \"30.5\" is not a whole number"),
            ("-5,0.4,3.28,9,0.1,2.0", "episode \"-5\" is not a whole number"),
            ("0,0.4,3.28,9,0.1,2.0", "episode 0 follows episode 0: the episodes must increase"),
            ("30,7.0,-5,9,0.1,2.0", "success rate 7 is outside [0, 1]"),
            ("30,-0.2,3,9,0.1,2.0", "success rate -0.2 is outside [0, 1]"),
            ("30,0.5,3,9,0.1,2.0", "success rate 0.5 is no whole number of the task's 5 test states"),
            ("30,0.4,-5,9,0.1,2.0", "mean time to goal -5 s is outside [0, 4]"),
            ("30,0.4,4.5,9,0.1,2.0", "mean time to goal 4.5 s is outside [0, 4]"),
        ];
        for (bad, needle) in cases {
            let err = read_rows(&format!("{first}{bad}")).unwrap_err().to_string();
            assert!(err.contains("curve.csv line 3: ") && err.contains(needle), "{bad:?}: {err}");
        }
        // An out-of-order row in the middle of the curve.
        let err = read_rows(&format!("{first}999,0.4,1,9,0.1,2.0\n30,0.4,3.28,9,0.1,2.0\n")).unwrap_err().to_string();
        assert!(err.contains("line 4: episode 30 follows episode 999"), "{err}");
        let err = read_rows("5,0.4,3.28,9,0.1,2.0\n").unwrap_err().to_string();
        assert!(err.contains("line 2: the first evaluation is of episode 5, not 0"), "{err}");
        // The bounds themselves are rates and times the pipeline writes.
        assert_eq!(read_rows(&format!("{first}30,1,0,9,0.1,2.0\n")).unwrap()[1], (30.0, 1.0, 0.0));
        // Another header is another file.
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("curve.csv");
        std::fs::write(&path, "episode,time,rate\n0,4,0\n").unwrap();
        let err = read_curve(&path, &five_state_task()).unwrap_err().to_string();
        assert!(err.contains("curve.csv line 1: expected the header"), "{err}");
    }

    /// Past clap too (the arguments built in code), `--force` with `--reuse` is refused
    /// first, before the task directory is looked at.
    #[test]
    fn force_and_reuse_together_are_refused() {
        let dir = tempfile::tempdir().unwrap();
        let args = ReproduceArgs {
            seeds: 1,
            out: dir.path().join("report"),
            tasks: vec![],
            task_dir: Some(dir.path().join("nowhere")),
            method: crate::train::Method::Opi,
            quiet: true,
            force: true,
            reuse: true,
            freeze_variance: false,
        };
        let err = run(&args).unwrap_err().to_string();
        assert!(err.contains("--force and --reuse contradict each other"), "{err}");
        assert!(!dir.path().join("report").exists());
    }

    #[test]
    fn the_report_says_how_many_test_states_each_task_has() {
        assert_eq!(test_states_phrase(&[("a", 100), ("b", 100)]), "each task's 100 fixed test start states");
        assert_eq!(test_states_phrase(&[("a", 1)]), "each task's 1 fixed test start state");
        assert_eq!(
            test_states_phrase(&[("a", 5), ("b", 20)]),
            "each task's fixed test start states, which differ in number between the tasks (a: 5, b: 20)"
        );
    }

    #[test]
    fn seeds_that_never_reach_the_target_count_as_beyond_the_budget() {
        assert_eq!(censored_stat(&[Some(7)], 50), "7");
        assert_eq!(censored_stat(&[None], 50), ">50");
        // Only the reaching seeds' median would claim 5; the median seed never got there.
        assert_eq!(censored_stat(&[Some(5), None, None], 50), ">50 (5–>50)");
        assert_eq!(censored_stat(&[None, Some(9), Some(5)], 50), "9 (5–>50)");
        assert_eq!(censored_stat(&[Some(4), Some(8)], 50), "6 (4–8)");
        assert_eq!(censored_stat(&[Some(10), None], 50), ">30 (10–>50)");
        assert_eq!(censored_stat(&[], 50), "–");
    }

    #[test]
    fn a_statistic_is_the_median_and_the_range_of_the_values_in_any_order() {
        let show = |v: f64| v.to_string();
        assert_eq!(stat(&[3.0, 1.0, 10.0, 2.0], show), "2.5 (1–10)");
        assert_eq!(stat(&[7.0, 1.0, 4.0], show), "4 (1–7)");
        assert_eq!(stat(&[5.0], show), "5");
        assert_eq!(stat(&[], show), "–");
    }

    #[test]
    fn a_table_row_puts_each_figure_in_its_column() {
        let seed = |to_target, final_success, best_success, dictionary| SeedResult {
            to_target,
            final_success,
            best_success,
            dictionary,
            time_to_goal_s: dictionary as f64 / 100.0,
            wall_s: dictionary as f64 / 4.0,
        };
        let seeds = [seed(Some(8), 0.9, 1.0, 120), seed(None, 0.5, 0.75, 100), seed(Some(12), 0.95, 1.0, 140)];
        let paper = PaperResult { target: 1.0, episodes: 10, dictionary: Some(200), note: "the paper's note" };
        let row = table_row("fixed-zero-g", &paper, 60, &seeds);
        let cells: Vec<&str> = row.trim_matches('|').split(" | ").map(str::trim).collect();
        assert_eq!(
            cells,
            [
                "fixed-zero-g",
                "the paper's note",
                "100 %",
                "12 (8–>60) (2/3 seeds reached it; paper 10)",
                "90 % (50 %–95 %)",
                "100 % (75 %–100 %)",
                "120 (100–140) (≈ 200)",
                "1.20 (1.00–1.40)",
                "30 (25–35)",
            ],
            "{row}"
        );
        // The obstacle task's target is a peak, and its paper figure approximate.
        let paper = PaperResult { target: 0.4, episodes: 1000, dictionary: None, note: "peak" };
        let row = table_row("rotating-obstacle", &paper, 40, &seeds[1..2]);
        assert!(row.contains("| peak ≥ 40 % | >40 (0/1 seeds reached it; paper ≈ 1000) |"), "{row}");
        assert!(row.contains("| 100 (–) |"), "no paper dictionary size: {row}");
    }

    #[test]
    fn the_peak_target_is_the_first_evaluation_at_or_above_it() {
        let curve = [(0.0, 0.02, 4.0), (20.0, 0.39, 3.5), (40.0, 0.4, 3.1), (60.0, 0.93, 2.0)];
        assert_eq!(first_at_or_above(&curve, 0.4), Some(40));
        // A rate of 40/100 read back from a CSV still counts, whatever its last bit.
        assert_eq!(first_at_or_above(&[(5.0, 40.0 / 100.0 - 1e-15, 4.0)], 0.4), Some(5));
        assert_eq!(first_at_or_above(&curve, 0.95), None);
        assert_eq!(first_at_or_above(&[], 0.4), None);
    }

    /// The report's variance line over seeds that ship the f32 factors, one that withholds
    /// them and one with no check recorded (a run from before the option): the count, the
    /// largest error over the seeds that measured one, the range of r, and each reason by seed.
    #[test]
    fn the_variance_line_counts_the_shipped_seeds_and_names_the_others() {
        let committed = include_str!("../../../docs/reproduce/runs/fixed-zero-g-opi-seed1/summary.json");
        let seed = |n: u64, check: Option<VarianceCheck>| {
            let mut s: Summary = serde_json::from_str(committed).unwrap();
            s.settings.seed = n;
            s.shipped_model.variance = check;
            s
        };
        let check = |r: f64, error: f64, withheld: Option<&str>| VarianceCheck {
            shipped_in_f32: withheld.is_none(),
            withheld_because: withheld.map(str::to_string),
            relative_pivot: Some(r),
            queries: 10,
            compared: 10,
            max_error_over_prior: Some(error),
            tolerance: F32_VARIANCE_TOLERANCE,
            f32_refusals: 0,
            f64_refusals: 0,
        };
        let all_shipped =
            variance_line(&[seed(1, Some(check(2e-2, 3e-6, None))), seed(2, Some(check(5e-3, 1e-6, None)))]);
        assert_eq!(
            all_shipped,
            "Variance factors (`--freeze-variance`): `model.gptd` carries them on 2 of 2 seeds; f32 variances within \
             3.0e-6 of k(x, x) of the f64 ones over 20 compared queries (the largest over seeds; tolerance 1e-4); \
             relative pivot r 5.00e-3–2.00e-2."
        );
        let mixed = variance_line(&[
            seed(1, Some(check(2e-2, 3e-6, None))),
            seed(2, Some(check(2e-4, 2e-3, Some("beyond the tolerance")))),
            seed(3, None),
        ]);
        assert!(mixed.contains("carries them on 1 of 3 seeds; f32 variances within 2.0e-3"), "{mixed}");
        assert!(mixed.contains("over 20 compared queries"), "{mixed}");
        assert!(mixed.contains("relative pivot r 2.00e-4–2.00e-2"), "{mixed}");
        assert!(
            mixed.ends_with(". Mean only: seed 2: beyond the tolerance; seed 3: no variance check recorded."),
            "{mixed}"
        );
        let one = variance_line(&[seed(7, None)]);
        assert_eq!(
            one,
            "Variance factors (`--freeze-variance`): `model.gptd` carries them on 0 of 1 seed. Mean only: seed 7: no \
             variance check recorded."
        );
    }

    /// Every shipped task file is the paper's experiment of its name, gravity included, and
    /// a task with the wrong weight is refused by name: the rl-competition zero-g task
    /// (g = 0.01, all below the surface) given as task 2, and task 2 given as task 1.
    #[test]
    fn each_shipped_task_is_its_experiment_and_a_wrong_weight_is_refused() {
        let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/../tasks");
        for (sub, names) in [
            ("", &["fixed-zero-g", "fixed-gravity", "rotating-gravity", "rotating-obstacle"][..]),
            ("/paper-si", &["fixed-zero-g", "fixed-gravity"][..]),
            ("/paper-si-rotating", &["rotating-gravity"][..]),
            ("/paper-si-obstacle", &["rotating-obstacle"][..]),
        ] {
            for name in names {
                let task = TaskSpec::load(std::path::Path::new(&format!("{dir}{sub}/{name}.toml"))).unwrap();
                super::check_experiment(name, &task).unwrap();
            }
        }
        let zero_g = TaskSpec::builtin("fixed-zero-g").unwrap();
        let err = super::check_experiment("fixed-gravity", &zero_g).unwrap_err().to_string();
        assert!(err.contains("the paper's has gravity, and at rest this arm weighs nothing"), "{err}");
        let gravity = TaskSpec::builtin("fixed-gravity").unwrap();
        let err = super::check_experiment("fixed-zero-g", &gravity).unwrap_err().to_string();
        assert!(err.contains("the paper's has no gravity, and at rest this arm has a net weight"), "{err}");
    }
}
