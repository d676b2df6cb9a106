//! `octo eval` and `octo inspect`.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Args;
use gptd_core::AnyKernel;

use crate::controller::{Controller, ModelRef};
use crate::env::Environment;
use crate::eval::{TestSet, evaluate};
use crate::run::require_complete;
use crate::task::TaskSpec;

/// Evaluate a frozen model on a task's test states.
#[derive(Debug, Args)]
pub struct EvalArgs {
    /// The model file (for example runs/<name>/model.gptd).
    pub model: PathBuf,
    /// Built-in task.
    #[arg(long, default_value = "fixed-zero-g", conflicts_with = "task_file")]
    pub task: String,
    /// Task file instead of a built-in task.
    #[arg(long)]
    pub task_file: Option<PathBuf>,
    /// Test states file (default: the run directory's test-states.json if present, else
    /// freshly generated from the task's protocol).
    #[arg(long)]
    pub test_states: Option<PathBuf>,
    /// Print one line per test state.
    #[arg(long)]
    pub verbose: bool,
}

/// Runs `octo eval`.
pub fn run_eval(args: &EvalArgs) -> Result<()> {
    let bytes = std::fs::read(&args.model).with_context(|| format!("reading {}", args.model.display()))?;
    let dir = args.model.parent().map(PathBuf::from).unwrap_or_default();
    let run_states = dir.join("test-states.json");
    if run_states.exists() {
        require_complete(&dir)?;
    }
    let task = match &args.task_file {
        Some(p) => TaskSpec::load(p)?,
        None => TaskSpec::builtin(&args.task)?,
    };
    let env = Environment::new(task)?;
    let model = ModelRef::parse(&bytes).with_context(|| format!("{} is not a usable model", args.model.display()))?;
    let controller = Controller::new(model, &env)?;
    let tests = match &args.test_states {
        Some(p) => TestSet::load(p)?,
        None if run_states.exists() => TestSet::load(&run_states)?,
        None => TestSet::generate(&env, &env.task().test_states)?,
    };
    anyhow::ensure!(
        tests.task == env.task().name,
        "test states belong to task `{}`, not `{}`",
        tests.task,
        env.task().name
    );
    let e = evaluate(&env, &controller, &tests)?;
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
    let bytes = std::fs::read(&args.model).with_context(|| format!("reading {}", args.model.display()))?;
    let (header, layout) = gptd_core::frozen::validate(&bytes)
        .with_context(|| format!("{} is not a valid model", args.model.display()))?;
    println!("{}: valid GPTD model, format version {}", args.model.display(), header.version);
    println!("  scalar type       {}", header.scalar);
    println!(
        "  kind              {}",
        if header.state_action {
            format!("state-action (GPSARSA), {} actions", header.action_count)
        } else {
            "state-value".into()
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
    println!("  noise model       {:?}", header.noise);
    println!("  discount          {}", header.discount);
    println!("  variance factors  {}", if header.has_variance { "yes" } else { "no (mean only)" });
    println!("  size              {} bytes (checksum at {})", layout.total, layout.checksum);
    Ok(())
}
