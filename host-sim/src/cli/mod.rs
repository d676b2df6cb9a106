//! The `octo` command line.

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

/// Parses the process arguments and runs the chosen subcommand.
pub fn run() -> anyhow::Result<()> {
    let cli = Cli::parse();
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
    /// --stream-episodes` (the stream is linked into the firmware's flash).
    #[test]
    fn bounded_counts_are_refused_outside_their_range() {
        for (command, flag, good, bad) in [
            ("reproduce", "--seeds", ["1", "1000"], ["0", "1001", "18446744073709551615"]),
            ("firmware-data", "--stream-episodes", ["1", "100"], ["0", "101", "1000000"]),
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
