//! `octo firmware-data`: turn two trained runs into the firmware's embedded data.
//!
//! Writes `model-opi.gptd` (the state-value controller) and `model-sarsa.gptd` (the GPSARSA
//! controller), both f32 as trained; `decisions.bin`, every test state with its simulated
//! successors under every action (what an onboard predictor would supply) and the host's
//! f64 decisions; and `transitions.bin`, a recorded stream of arm transitions for the
//! on-chip f32 learner with the f64 reference result. See firmware/data/FORMAT.md.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail, ensure};
use clap::Args;
use gptd_core::{EpsilonGreedy, FrozenModel, InputScaling, NoiseModel, Polynomial, ScalarKind};
use rand_core::SeedableRng;
use rand_xoshiro::Xoshiro256PlusPlus;

use crate::env::{Environment, Features, Outcome, STATE_DIM};
use crate::eval::TestSet;
use crate::firmware_data::{
    Outcome as FirmwareOutcome, Record, StreamConfig, TestCase, encode_decisions, encode_transitions,
    host_expectations, reference_replay,
};
use crate::lookahead::Lookahead;
use crate::run::{require_complete, write_files};
use crate::task::TaskSpec;
use crate::train::kernel;

/// The most episodes `--stream-episodes` takes.
const MAX_STREAM_EPISODES: u64 = 100;

/// Write the firmware's data files from a trained state-value run and a trained GPSARSA run.
#[derive(Debug, Args)]
// A negative value is a value (`--gravity -1`), not an unknown flag.
#[command(allow_negative_numbers = true)]
pub struct FirmwareDataArgs {
    /// Run directory of an `octo train --method opi` (or actor-critic) run.
    #[arg(long, default_value = "runs/fixed-zero-g-opi-seed1")]
    pub opi_run: PathBuf,
    /// Run directory of an `octo train --method sarsa` run on the same task.
    #[arg(long, default_value = "runs/fixed-zero-g-sarsa-seed1")]
    pub sarsa_run: PathBuf,
    /// Output directory.
    #[arg(long, default_value = "firmware/data")]
    pub out: PathBuf,
    /// Episodes of the recorded transition stream, at most 100 (the firmware links the stream
    /// into its 1 MiB of flash: 40 episodes take 166 KB, beside about 390 KB of code and the
    /// other data in the `measure` binary).
    #[arg(long, default_value_t = 40, value_parser = clap::value_parser!(u64).range(1..=MAX_STREAM_EPISODES))]
    pub stream_episodes: u64,
    /// Dictionary capacity of the on-chip learner (32 to 64).
    #[arg(long, default_value_t = 64, value_parser = clap::value_parser!(u32).range(32..=64))]
    pub stream_capacity: u32,
    /// Seed of the recorded stream's exploration.
    #[arg(long, default_value_t = 5)]
    pub seed: u64,
}

fn features_f32(x: &Features) -> [f32; STATE_DIM] {
    x.map(|v| v as f32)
}

fn read_model(dir: &Path, file: &str, scalar: ScalarKind, state_action: bool, env: &Environment) -> Result<Vec<u8>> {
    let path = dir.join(file);
    let bytes = crate::input::read_bytes(&path)?;
    // Validated whole (length, checksum, every value), not only its header: the f32 files
    // are shipped to the firmware as they are, never parsed here otherwise.
    let (header, _) =
        gptd_core::frozen::validate(&bytes).with_context(|| format!("{} is not a valid model", path.display()))?;
    ensure!(
        header.dimension as usize == STATE_DIM,
        "{} takes {}-dimensional inputs; the firmware's are {STATE_DIM}-dimensional",
        path.display(),
        header.dimension
    );
    ensure!(header.scalar == scalar, "{} stores {} values; expected {scalar}", path.display(), header.scalar);
    ensure!(
        header.state_action == state_action,
        "{} is a {} model; expected a {} model",
        path.display(),
        if header.state_action { "state-action" } else { "state-value" },
        if state_action { "state-action (GPSARSA)" } else { "state-value" }
    );
    env.check_task_fingerprint(header.task_fingerprint)
        .with_context(|| format!("{} was trained on another task than its run's task.toml", path.display()))?;
    Ok(bytes)
}

/// Every test state with its successors under every action.
fn test_cases(env: &Environment, tests: &TestSet) -> Result<Vec<TestCase<STATE_DIM>>> {
    let mut ws = env.workspace();
    tests
        .states
        .iter()
        .map(|s| {
            let outcomes = (0..env.action_count())
                .map(|a| {
                    let t = env.step(s, a, &mut ws)?;
                    let next = (!t.outcome.is_terminal()).then(|| features_f32(&env.features(&t.state)));
                    Ok(FirmwareOutcome { reward: t.reward as f32, next })
                })
                .collect::<Result<Vec<_>>>()?;
            Ok(TestCase { state: features_f32(&env.features(s)), outcomes })
        })
        .collect()
}

/// Episodes of the trained state-value controller, ε-greedy so that the stream mixes goal
/// reaches and time-outs, from the test states in turn. The stream is a fidelity fixture for
/// the on-chip learner, not a replay of training: a time-out is always recorded bootstrapped
/// (its last `Step`, then `TimeOut`), whatever the task's `timeout` setting, so that it
/// exercises both ways an episode ends.
fn record_stream(
    env: &Environment,
    tests: &TestSet,
    model: &mut FrozenModel<'_, f64, STATE_DIM>,
    episodes: usize,
    seed: u64,
) -> Result<(Vec<Record<STATE_DIM>>, Vec<[f32; STATE_DIM]>)> {
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(seed);
    let explore = EpsilonGreedy::new(0.3).context("ε")?;
    let discount = model.header().discount;
    let mut ws = env.workspace();
    let mut records = Vec::new();
    let mut visited = Vec::new();
    for e in 0..episodes {
        let mut state = tests.states[e % tests.states.len()].clone();
        let x0 = features_f32(&env.features(&state));
        records.push(Record::Start(x0));
        visited.push(x0);
        let mut ended = false;
        for _ in 0..env.task().episode.max_decisions() {
            let look = Lookahead::simulate(env, &state, false, &mut ws)?;
            let choice = look
                .choose(model, discount, explore, &mut rng)
                .map_err(|e| anyhow::anyhow!("action selection: {e}"))?;
            let t = look.into_transition(choice.action);
            match t.outcome {
                Outcome::Running => {
                    let x = features_f32(&env.features(&t.state));
                    records.push(Record::Step { reward: t.reward as f32, next: x });
                    visited.push(x);
                    state = t.state;
                }
                // A failure is no task outcome: as in training, end the episode unlearned.
                Outcome::Failure(_) => break,
                _ => {
                    records.push(Record::Terminal { reward: t.reward as f32 });
                    ended = true;
                    break;
                }
            }
        }
        if !ended {
            records.push(Record::TimeOut);
        }
    }
    // Probes: every 15th visited state and the last eight test states.
    let mut probes: Vec<[f32; STATE_DIM]> = visited.iter().step_by(15).copied().collect();
    probes.extend(tests.states.iter().rev().take(8).map(|s| features_f32(&env.features(s))));
    Ok((records, probes))
}

/// Runs `octo firmware-data`.
pub fn run(args: &FirmwareDataArgs) -> Result<()> {
    ensure!((32..=64).contains(&args.stream_capacity), "--stream-capacity must be 32 to 64");
    crate::run::check_output_dir("--out", &args.out).context("--out names the directory the four data files go to")?;
    for (dir, flag, method) in [(&args.opi_run, "--opi-run", ""), (&args.sarsa_run, "--sarsa-run", " --method sarsa")] {
        if let Err(e) = require_complete(dir) {
            // The command that writes exactly this directory, for one that is not there.
            let train = match (dir.parent(), dir.file_name().and_then(|n| n.to_str())) {
                (Some(parent), Some(name)) if !dir.exists() => {
                    let parent = if parent.as_os_str().is_empty() { Path::new(".") } else { parent };
                    format!("; train it with `octo train{method} --runs-dir {} --name {name}`", parent.display())
                }
                _ => String::new(),
            };
            bail!("{flag}: {e:#}{train}");
        }
    }
    let task = TaskSpec::load(&args.opi_run.join("task.toml"))?;
    let sarsa_task = TaskSpec::load(&args.sarsa_run.join("task.toml"))?;
    if task != sarsa_task {
        let differing =
            crate::pipeline::differing_keys("task", &serde_json::to_value(&task)?, &serde_json::to_value(&sarsa_task)?);
        bail!("the two runs were trained on different task definitions ({} differ)", differing.join(", "));
    }
    let env = Environment::new(task.clone())?;
    let tests = TestSet::load(&args.opi_run.join("test-states.json"), &env)?;

    let opi_f32 = read_model(&args.opi_run, "model.gptd", ScalarKind::F32, false, &env).context("--opi-run")?;
    let opi_f64 = read_model(&args.opi_run, "model-f64.gptd", ScalarKind::F64, false, &env).context("--opi-run")?;
    let sarsa_f32 = read_model(&args.sarsa_run, "model.gptd", ScalarKind::F32, true, &env).context("--sarsa-run")?;
    let sarsa_f64 =
        read_model(&args.sarsa_run, "model-f64.gptd", ScalarKind::F64, true, &env).context("--sarsa-run")?;
    let mut opi = FrozenModel::<f64, STATE_DIM>::parse(&opi_f64).context("OPI f64 model")?;
    let mut sarsa = FrozenModel::<f64, STATE_DIM>::parse(&sarsa_f64).context("GPSARSA f64 model")?;
    // The on-chip learning stream below is built from the task's training settings with the
    // polynomial kernel the firmware learns with; a run trained otherwise (another kernel or
    // amplitude, set on the command line) would get a stream that does not match its model.
    let stream_kernel = kernel(task.training.kernel_amplitude, None);
    ensure!(
        opi.header().kernel == stream_kernel,
        "the OPI run was trained with the kernel {:?}, but the on-chip learning stream is made for the \
         firmware's {:?} (the task's polynomial and amplitude)",
        opi.header().kernel,
        stream_kernel
    );

    let cases = test_cases(&env, &tests)?;
    let discount = opi.header().discount as f32;
    let expectations = host_expectations(&mut opi, &mut sarsa, discount, &cases)?;
    let decisions = encode_decisions(discount, &cases, &expectations)?;

    // In range by the parser: 1 to MAX_STREAM_EPISODES.
    let (records, probes) = record_stream(&env, &tests, &mut opi, args.stream_episodes as usize, args.seed)?;
    let training = &task.training;
    let scaling = env.scaling();
    let config = StreamConfig {
        noise: NoiseModel::Deterministic,
        kernel: Polynomial { offset: 1.0, degree: 3, amplitude: training.kernel_amplitude as f32 },
        // The firmware's compiled-in learner (firmware/src/learn.rs) learns undiscounted, as
        // every task does, and refuses a stream recorded with another γ.
        discount: 1.0,
        noise_variance: training.noise_variance as f32,
        ald_threshold: training.ald_threshold as f32,
        scaling: InputScaling { offset: scaling.offset.map(|v| v as f32), scale: scaling.scale.map(|v| v as f32) },
        capacity: args.stream_capacity,
    };
    let reference = reference_replay(&config, &records, &probes)?;
    let transitions = encode_transitions(&config, &records, &reference)?;
    // The four files are one set (the decisions are the models' on these test states): all
    // are computed and staged before any replaces what `--out` held.
    write_files(&[
        (args.out.join("model-opi.gptd"), opi_f32),
        (args.out.join("model-sarsa.gptd"), sarsa_f32),
        (args.out.join("decisions.bin"), decisions),
        (args.out.join("transitions.bin"), transitions),
    ])?;
    println!(
        "wrote {}: models m = {} (OPI) and {} (GPSARSA, {} actions); {} test states × {} actions; \
         stream of {} records (host dictionary {} of {})",
        args.out.display(),
        opi.len(),
        sarsa.len(),
        sarsa.header().action_count,
        cases.len(),
        env.action_count(),
        records.len(),
        reference.dictionary_len,
        args.stream_capacity
    );
    // The firmware's tests are written for task 1's shape; say so now, not when they fail.
    if cases.len() < 100 || env.action_count() != 6 {
        eprintln!(
            "note: the firmware's tests expect at least 100 test states and 6 actions (task 1's shape); these runs \
             have {} and {}, so tests/decisions.rs or tests/budget.rs will refuse this data",
            cases.len(),
            env.action_count()
        );
    }
    let out = std::fs::canonicalize(&args.out).unwrap_or_else(|_| args.out.clone());
    println!("next: cd firmware && FIRMWARE_DATA_DIR={} cargo test --release", out.display());
    Ok(())
}
