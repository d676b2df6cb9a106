//! The `octo` command line.

use anyhow::Context as _;
use clap::{Parser, Subcommand};

pub mod eval;
pub mod firmware;
pub mod reproduce;
pub mod simulate;
pub mod train;

/// Train, evaluate and freeze GPTD controllers for a simulated octopus arm.
#[derive(Debug, Parser)]
#[command(name = "octo", version, about)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Train on a task, evaluate on its test states, freeze the controller; writes runs/NAME/.
    Train(train::TrainArgs),
    /// Evaluate a frozen model on a task's test states.
    Eval(eval::EvalArgs),
    /// Validate a model file and print its header.
    Inspect(eval::InspectArgs),
    /// Run all four tasks over several seeds and write a Markdown report against the paper.
    Reproduce(reproduce::ReproduceArgs),
    /// Write the firmware's embedded data (models, test decisions, learning stream) from two runs.
    FirmwareData(firmware::FirmwareDataArgs),
    /// Advance the arm simulator from a preset's initial state and print the final state.
    Simulate(simulate::SimulateArgs),
}

/// The most worker threads `RAYON_NUM_THREADS` may ask for: far more than the work has
/// parallel parts to give (rayon's default is one per core), and far fewer than the tens of
/// thousands whose stacks exhaust memory before the first decision.
pub const MAX_THREADS: usize = 1024;

/// The thread count `RAYON_NUM_THREADS` asks for (`None`: unset, empty or 0, rayon's own
/// default of one per core), or why it is refused. Rayon itself would ignore a value it
/// cannot parse, and spawn any count it can.
pub fn requested_threads(value: Option<&str>) -> anyhow::Result<Option<usize>> {
    let Some(text) = value.map(str::trim).filter(|t| !t.is_empty()) else {
        return Ok(None);
    };
    let count: usize = text.parse().map_err(|_| {
        anyhow::anyhow!("RAYON_NUM_THREADS={text:?} is not a thread count (unset it, or give 1 to {MAX_THREADS})")
    })?;
    anyhow::ensure!(
        count <= MAX_THREADS,
        "RAYON_NUM_THREADS={count} asks for more than {MAX_THREADS} threads (unset it for one per core)"
    );
    Ok((count > 0).then_some(count))
}

/// Sizes rayon's pool from a checked `RAYON_NUM_THREADS` before any work starts. Results do
/// not depend on the count; only the speed does.
fn configure_threads() -> anyhow::Result<()> {
    let value = std::env::var_os("RAYON_NUM_THREADS");
    let text =
        match &value {
            Some(v) => Some(v.to_str().with_context(|| {
                format!("RAYON_NUM_THREADS is not valid UTF-8 (unset it, or give 1 to {MAX_THREADS})")
            })?),
            None => None,
        };
    let Some(count) = requested_threads(text)? else {
        return Ok(());
    };
    rayon::ThreadPoolBuilder::new()
        .num_threads(count)
        .build_global()
        .map_err(|e| anyhow::anyhow!("starting {count} worker threads (RAYON_NUM_THREADS): {e}"))
}

/// Parses the process arguments and runs the chosen subcommand.
pub fn run() -> anyhow::Result<()> {
    let cli = Cli::parse();
    configure_threads()?;
    match &cli.command {
        Command::Train(args) => train::run(args),
        Command::Eval(args) => eval::run_eval(args),
        Command::Inspect(args) => eval::run_inspect(args),
        Command::Reproduce(args) => reproduce::run(args),
        Command::FirmwareData(args) => firmware::run(args),
        Command::Simulate(args) => simulate::run(args),
    }
}

#[cfg(test)]
mod tests {
    use clap::{CommandFactory, Parser, error::ErrorKind};

    use super::Cli;

    /// `RAYON_NUM_THREADS` is checked before rayon sees it: unset, empty and 0 keep rayon's
    /// default, a count up to MAX_THREADS is taken, anything else is refused by name.
    #[test]
    fn the_thread_count_is_checked() {
        use super::{MAX_THREADS, requested_threads};
        assert_eq!(requested_threads(None).unwrap(), None);
        assert_eq!(requested_threads(Some("")).unwrap(), None);
        assert_eq!(requested_threads(Some("0")).unwrap(), None);
        assert_eq!(requested_threads(Some(" 3 ")).unwrap(), Some(3));
        assert_eq!(requested_threads(Some(&MAX_THREADS.to_string())).unwrap(), Some(MAX_THREADS));
        let refusal = |v: &str| format!("{:#}", requested_threads(Some(v)).unwrap_err());
        assert!(refusal(&(MAX_THREADS + 1).to_string()).contains("more than 1024 threads"));
        assert!(refusal("100000").contains("RAYON_NUM_THREADS=100000"));
        for bad in ["abc", "-3", "2.5"] {
            assert!(refusal(bad).contains("is not a thread count"), "{bad}");
        }
    }

    #[test]
    fn command_line_definition_is_consistent() {
        Cli::command().debug_assert();
    }

    /// A negative number after a flag is its value, so that the range check can name it.
    #[test]
    fn negative_numbers_are_values() {
        for args in [
            &["octo", "train", "--epsilon0", "-0.1"][..],
            &["octo", "simulate", "--preset", "rl-competition", "--steps", "1", "--action", "zero", "--gravity", "-1"],
        ] {
            assert!(Cli::try_parse_from(args).is_ok(), "{args:?}");
        }
        let Ok(Cli { command: super::Command::Train(train) }) =
            Cli::try_parse_from(["octo", "train", "--n-half", "-1"])
        else {
            panic!("train --n-half -1 does not parse");
        };
        assert_eq!(train.n_half, Some(-1.0));
    }

    /// Counts whose size the parser bounds: `reproduce --seeds` (every job is listed before the
    /// first runs, so an unbounded count would exhaust memory) and `firmware-data
    /// --stream-episodes` (the stream is linked into the firmware's flash) and
    /// `--stream-capacity` (the on-chip learner's static storage).
    #[test]
    fn bounded_counts_are_refused_outside_their_range() {
        for (command, flag, good, bad) in [
            ("reproduce", "--seeds", ["1", "1000"], ["0", "1001", "18446744073709551615"]),
            ("firmware-data", "--stream-episodes", ["1", "100"], ["0", "101", "1000000"]),
            ("firmware-data", "--stream-capacity", ["32", "64"], ["31", "65", "0"]),
        ] {
            let parse = |n: &str| Cli::try_parse_from(["octo", command, flag, n]);
            for n in bad {
                assert_eq!(parse(n).unwrap_err().kind(), ErrorKind::ValueValidation, "{flag} {n}");
            }
            for n in good {
                assert!(parse(n).is_ok(), "{flag} {n}");
            }
        }
    }
}
