//! `octo eval` and `octo inspect`.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail, ensure};
use clap::Args;
use gptd_core::{AnyKernel, NoiseModel};

use super::train::cancel_flag;
use crate::controller::{Controller, ModelRef};
use crate::env::Environment;
use crate::eval::{Evaluator, TestSet};
use crate::run::require_complete;
use crate::task::TaskSpec;
use crate::train::{DISCOUNT, kernel};

/// Evaluate a frozen model on a task's test states.
#[derive(Debug, Args)]
// A negative value is a value (`--gravity -1`), not an unknown flag.
#[command(allow_negative_numbers = true)]
pub struct EvalArgs {
    /// The model file (for example runs/NAME/model.gptd).
    pub model: PathBuf,
    /// Built-in task (default: the task.toml of the run directory holding the model). A task
    /// given must pose the problem the model was trained on, as its run's task.toml and the
    /// task fingerprint in the model record it: only its name, description, test-state
    /// protocol and training defaults may differ.
    #[arg(long, conflicts_with = "task_file")]
    pub task: Option<String>,
    /// Task file instead of a built-in task.
    #[arg(long)]
    pub task_file: Option<PathBuf>,
    /// Test states file (default: the run directory's test-states.json if it fits the task's
    /// test-state protocol, else freshly generated from that protocol).
    #[arg(long)]
    pub test_states: Option<PathBuf>,
    /// Print one line per test state.
    #[arg(long)]
    pub verbose: bool,
}

/// The run directory a model file lives in, if any: a directory with a summary, test
/// states or task file beside the model.
fn run_dir_of(model: &Path) -> Option<PathBuf> {
    let dir = model.parent().map(|d| if d.as_os_str().is_empty() { Path::new(".") } else { d })?;
    ["summary.json", "test-states.json", "task.toml"].iter().any(|f| dir.join(f).exists()).then(|| dir.to_path_buf())
}

/// The kernel a run was trained with, from its summary.
fn run_kernel(dir: &Path) -> Result<AnyKernel<f64>> {
    let path = dir.join("summary.json");
    let text = crate::input::read_text(&path)?;
    let summary: serde_json::Value =
        serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))?;
    let settings = &summary["settings"];
    let amplitude = settings["kernel_amplitude"]
        .as_f64()
        .with_context(|| format!("{}: settings.kernel_amplitude is missing or not a number", path.display()))?;
    let length_scale = match &settings["kernel_length_scale"] {
        serde_json::Value::Null => None,
        v => Some(v.as_f64().with_context(|| format!("{}: kernel_length_scale is not a number", path.display()))?),
    };
    Ok(kernel(amplitude, length_scale))
}

/// Runs `octo eval`.
pub fn run_eval(args: &EvalArgs) -> Result<()> {
    let bytes = crate::input::read_bytes(&args.model)?;
    // ModelRef::parse already says what is invalid (the header or the file); the path is
    // what its message lacks.
    let model = ModelRef::parse(&bytes).with_context(|| args.model.display().to_string())?;
    let run_dir = run_dir_of(&args.model);
    if let Some(dir) = &run_dir {
        require_complete(dir)?;
    }
    let run_task_file = run_dir.as_ref().map(|d| d.join("task.toml"));
    // A run directory that lost its task.toml: a task given stands in for it, and the model's
    // task fingerprint (checked below) still refuses one it was not trained on.
    let lost_task_file = run_task_file.clone().filter(|path| !path.exists());
    if let Some(path) = &lost_task_file {
        ensure!(
            args.task.is_some() || args.task_file.is_some(),
            "{} is missing: give the task the model was trained on with --task or --task-file",
            path.display()
        );
    }
    let run_task = run_task_file.filter(|_| lost_task_file.is_none()).map(|path| TaskSpec::load(&path)).transpose()?;
    let task = match (&args.task_file, &args.task, &run_task) {
        (Some(p), _, _) => TaskSpec::load(p)?,
        (None, Some(name), _) => TaskSpec::builtin(name)?,
        (None, None, Some(t)) => t.clone(),
        (None, None, None) => bail!(
            "{} is not in a run directory: give the task it was trained on with --task or --task-file",
            args.model.display()
        ),
    };
    if let (Some(dir), Some(trained_on)) = (&run_dir, &run_task) {
        ensure!(
            trained_on.problem() == task.problem(),
            "{} was trained on the task in {} (`{}`), which differs from the given task `{}`; \
             omit --task/--task-file to evaluate it on its own task",
            args.model.display(),
            dir.join("task.toml").display(),
            trained_on.name,
            task.name
        );
    }
    let env = Environment::new(task)?;
    let training = &env.task().training;
    let trained_with = match &run_dir {
        Some(dir) => run_kernel(dir)?,
        None => kernel(training.kernel_amplitude, training.kernel_length_scale),
    };
    model
        .check_matches(&env, &trained_with, DISCOUNT)
        .with_context(|| format!("{} does not fit task `{}`", args.model.display(), env.task().name))?;
    if let Some(path) = lost_task_file {
        eprintln!("note: {} is missing; evaluating on the task given, which fits the model", path.display());
    }
    // A model file records its input scaling, kernel and discount, and since the task
    // fingerprint its task; without one (older files, or a model frozen by other code), a
    // loose file's task is unknown: tasks of one preset share everything else it records.
    let task_unknown = run_dir.is_none() && model.header().task_fingerprint.is_none();
    let controller = Controller::new(model, &env)?;
    let run_states = run_dir.map(|d| d.join("test-states.json")).filter(|p| p.exists());
    let tests = match (&args.test_states, run_states) {
        (Some(p), _) => TestSet::load(p, &env)?,
        (None, Some(p)) => {
            let text = crate::input::read_text(&p)?;
            let set: TestSet =
                serde_json::from_str(&text).with_context(|| format!("parsing test states {}", p.display()))?;
            if set.spec == env.task().test_states {
                // The run's own states: any defect in them is an error, never papered over.
                set.check(&env).with_context(|| format!("test states {}", p.display()))?;
                set
            } else {
                // Made with another protocol (for example `train --test-states 20`).
                eprintln!("note: {} follows another test-state protocol; making the task's own", p.display());
                TestSet::generate(&env, &env.task().test_states)?
            }
        }
        (None, None) => TestSet::generate(&env, &env.task().test_states)?,
    };
    // A valid file can still hold values that overflow on these states: say whose they are.
    let e = Evaluator::new(&env, &tests)
        .without_cache()
        .with_cancel(cancel_flag())
        .evaluate(&controller)
        .with_context(|| format!("evaluating {}", args.model.display()))?;
    if task_unknown {
        eprintln!(
            "note: {} is not in a run directory and records no task fingerprint, so the task it was trained on \
             is not known; it fits task `{}` (input scaling, kernel, discount) and is evaluated on it",
            args.model.display(),
            env.task().name
        );
    }
    if args.verbose {
        for (i, ep) in e.episodes.iter().enumerate() {
            println!("state {i:3}: success {:5} time {:.2} s actions {:?}", ep.success, ep.time, ep.actions);
        }
    }
    println!(
        "{}: success {:.1}% ({} of {}), mean time to goal {:.2} s (successful only: {}), obstacle hits {}, simulation failures {}",
        env.task().name,
        100.0 * e.success_rate,
        e.episodes.iter().filter(|x| x.success).count(),
        e.episodes.len(),
        e.mean_time_to_goal_s,
        e.mean_time_successful_s.map_or("-".into(), |t| format!("{t:.2} s")),
        e.obstacle_hits,
        e.failures
    );
    Ok(())
}

/// Validate a model file and print its header.
#[derive(Debug, Args)]
pub struct InspectArgs {
    /// The model file.
    pub model: PathBuf,
}

/// Runs `octo inspect`.
pub fn run_inspect(args: &InspectArgs) -> Result<()> {
    let bytes = crate::input::read_bytes(&args.model)?;
    let (header, layout) = gptd_core::frozen::validate(&bytes)
        .with_context(|| format!("{} is not a valid model", args.model.display()))?;
    println!("{}: valid GPTD model, format version {}", args.model.display(), header.version);
    println!("  scalar type       {}", header.scalar);
    println!(
        "  kind              {}",
        if header.state_action {
            format!("state-action (GPSARSA), {} actions", header.action_count)
        } else {
            "state-value (decides by one-step lookahead over the task's actions)".into()
        }
    );
    println!("  input dimension   {}", header.dimension);
    println!("  dictionary size   {}", header.dictionary_len);
    match header.kernel {
        AnyKernel::Polynomial(k) => println!("  kernel            {}·(xᵀy + {})^{}", k.amplitude, k.offset, k.degree),
        AnyKernel::Gaussian(k) => println!("  kernel            {}·exp(−‖x−y‖²/(2·{}²))", k.amplitude, k.length_scale),
    }
    if header.state_action {
        println!("  action kernel     cross-correlation {}", header.action_cross);
    }
    let noise = match header.noise {
        NoiseModel::Deterministic => "deterministic",
        NoiseModel::MonteCarlo => "monte-carlo",
    };
    println!("  noise model       {noise}");
    println!("  discount          {}", header.discount);
    println!("  input scaling     stored: an offset and a scale for each of the {} inputs", header.dimension);
    if header.has_variance {
        println!(
            "  variance factors  yes: a variance query needs a scratch of {} values ({} bytes)",
            header.dictionary_len,
            header.dictionary_len as usize * header.scalar.size()
        );
        // validate passed, so the file has the factors and the ratio is there.
        if let Ok(Some(r)) = gptd_core::frozen::relative_pivot(&bytes) {
            println!(
                "  relative pivot    {r:.2e}: smallest Cholesky pivot over largest (at least {:e} in {})",
                gptd_core::frozen::min_relative_pivot(header.scalar),
                header.scalar
            );
        }
    } else {
        println!("  variance factors  no (mean only); a mean query needs no scratch");
    }
    match header.task_fingerprint {
        Some(f) => println!("  task fingerprint  {f:016x}"),
        None => println!("  task fingerprint  none recorded"),
    }
    println!("  size              {} bytes (checksum at {})", layout.total, layout.checksum);
    Ok(())
}
