//! How do a trained controller's failing greedy episodes end? Runs the frozen model of a run
//! directory from each of the run's test states and sorts the episodes that miss the goal by
//! their last four decisions: a *fixed point* (one action repeated while the arm barely
//! moves), a *2-cycle* (two actions alternating; the program prints how near the arm comes
//! back, every second decision, to where it was, so that a cycle of actions can be told from
//! a cycle of states), or anything else; and compares what the model predicts at their start
//! states with what those episodes returned.
//!
//! ```text
//! cargo run --release --example failure_modes -- RUN-DIR [RUN-DIR …] [--model FILE] [--trace N]
//! ```
//!
//! `--model` picks the model file inside each run directory (default `model-f64.gptd`, the
//! estimator the learning curve evaluated); `--trace N` prints the first N failing episodes
//! decision by decision: each action's score r + V̂(x′) (`G` for a successor in the goal,
//! `X` for one that ends the episode otherwise), the chosen action in brackets.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use gptd_core::ValueFunction;
use host_sim::controller::{Controller, ModelRef};
use host_sim::env::{Environment, Features, Outcome};
use host_sim::eval::TestSet;
use host_sim::lookahead::Lookahead;
use host_sim::task::TaskSpec;

/// The arm "barely moves" when its kernel input changes by less than this (Euclidean, scaled
/// units) over each of the last four decisions; the program prints how far the other misses
/// moved over their last one, for comparison.
const STILL: f64 = 0.1;

/// Decisions at the end of an episode that decide how it ended.
const TAIL: usize = 4;

#[derive(Default)]
struct Tally {
    episodes: usize,
    failures: usize,
    fixed_points: usize,
    two_cycles: usize,
    /// How far the other misses' kernel inputs moved over their last decision.
    other_last_moves: Vec<f64>,
    /// For each 2-cycle, the largest distance between kernel inputs two decisions apart over
    /// its last four decisions (0 for a cycle the state repeats exactly).
    cycle_returns: Vec<f64>,
    predicted_at_failed_starts: f64,
    returned_by_failures: f64,
    predicted_at_successful_starts: f64,
    returned_by_successes: f64,
}

fn main() -> Result<()> {
    let mut args = std::env::args().skip(1);
    let (mut dirs, mut model_file, mut trace) = (Vec::<PathBuf>::new(), "model-f64.gptd".to_string(), 0usize);
    while let Some(arg) = args.next() {
        match arg.as_str() {
            "--model" => model_file = args.next().context("--model needs a file name")?,
            "--trace" => trace = args.next().context("--trace needs a count")?.parse().context("--trace count")?,
            _ => dirs.push(arg.into()),
        }
    }
    if dirs.is_empty() {
        bail!("usage: failure_modes RUN-DIR [RUN-DIR …] [--model FILE] [--trace N]");
    }
    for dir in &dirs {
        let mut t = tally(dir, &model_file, trace).with_context(|| format!("run {}", dir.display()))?;
        t.other_last_moves.sort_by(f64::total_cmp);
        t.cycle_returns.sort_by(f64::total_cmp);
        // An empty group has no median or mean: say so rather than print NaN.
        let shown = |x: Option<f64>| x.map_or_else(|| "n/a".to_string(), |x| format!("{x:.2}"));
        let median = |v: &[f64]| shown(v.get(v.len() / 2).copied());
        let other_move = median(&t.other_last_moves);
        let cycle_return = median(&t.cycle_returns);
        let successes = t.episodes - t.failures;
        let mean = |sum: f64, n: usize| shown((n > 0).then(|| sum / n as f64));
        println!(
            "{}: {successes}/{} reach the goal; of the {} failures {} end at a fixed point, {} in a 2-cycle (returning within {cycle_return} of the input two decisions before, on the median), {} otherwise (their last decision moved the input by {other_move} on the median); \
             V̂ at the start against the return: failures {} against {}, successes {} against {}",
            dir.display(),
            t.episodes,
            t.failures,
            t.fixed_points,
            t.two_cycles,
            t.failures - t.fixed_points - t.two_cycles,
            mean(t.predicted_at_failed_starts, t.failures),
            mean(t.returned_by_failures, t.failures),
            mean(t.predicted_at_successful_starts, successes),
            mean(t.returned_by_successes, successes),
        );
    }
    Ok(())
}

fn distance(a: &Features, b: &Features) -> f64 {
    a.iter().zip(b).map(|(p, q)| (p - q) * (p - q)).sum::<f64>().sqrt()
}

fn tally(dir: &Path, model_file: &str, mut trace: usize) -> Result<Tally> {
    let task = TaskSpec::load(&dir.join("task.toml"))?;
    let env = Environment::new(task)?;
    let tests = TestSet::load(&dir.join("test-states.json"), &env)?;
    let bytes = host_sim::input::read_bytes(&dir.join(model_file))?;
    let mut model = ModelRef::parse(&bytes)?;
    if model.header().state_action {
        bail!("{model_file} is a state-action (GPSARSA) model; this looks at lookahead controllers");
    }
    let controller = Controller::new(model, &env)?;
    let mut ws = env.workspace();
    let mut t = Tally::default();
    for start in &tests.states {
        let predicted = model.value(&env.features(start))?;
        let mut state = start.clone();
        let (mut actions, mut moves, mut lines) = (Vec::new(), Vec::new(), Vec::new());
        let mut inputs = vec![env.features(start)];
        let (mut returned, mut reached) = (0.0, false);
        for _ in 0..env.task().episode.max_decisions() {
            let look = Lookahead::simulate(&env, &state, false, &mut ws)?;
            let choice = controller.choose_by_lookahead(&look)?;
            if trace > 0 {
                let mut line = String::new();
                for a in 0..look.action_count() {
                    let step = look.transition(a);
                    let mark = if a == choice.action { ("[", "]") } else { (" ", " ") };
                    let score = match step.outcome {
                        Outcome::Running => format!("{:5.2}", step.reward + model.value(&env.features(&step.state))?),
                        Outcome::Goal { .. } => "    G".into(),
                        _ => "    X".into(),
                    };
                    line += &format!("{}{a}:{score}{}", mark.0, mark.1);
                }
                lines.push(line);
            }
            let step = look.into_transition(choice.action);
            returned += step.reward;
            actions.push(choice.action);
            if let Outcome::Goal { .. } = step.outcome {
                reached = true;
                break;
            }
            // Every decision of a miss, its last too (a time-out, the obstacle or a failed
            // simulation), adds the input it reached: the tail below reads actions and inputs
            // aligned.
            let input = env.features(&step.state);
            moves.push(distance(inputs.last().context("the start's input")?, &input));
            inputs.push(input);
            if step.outcome != Outcome::Running {
                break;
            }
            state = step.state;
        }
        t.episodes += 1;
        if reached {
            t.predicted_at_successful_starts += predicted;
            t.returned_by_successes += returned;
            continue;
        }
        t.failures += 1;
        t.predicted_at_failed_starts += predicted;
        t.returned_by_failures += returned;
        if actions.len() >= TAIL && moves.len() >= TAIL {
            let tail = &actions[actions.len() - TAIL..];
            if tail.iter().all(|&a| a == tail[0]) && moves[moves.len() - TAIL..].iter().all(|&m| m < STILL) {
                t.fixed_points += 1;
            } else if tail[0] != tail[1] && tail[0] == tail[2] && tail[1] == tail[3] {
                t.two_cycles += 1;
                let last = &inputs[inputs.len() - TAIL - 1..];
                t.cycle_returns.push(last.windows(3).map(|w| distance(&w[0], &w[2])).fold(0.0, f64::max));
            } else if let Some(&last) = moves.last() {
                t.other_last_moves.push(last);
            }
        }
        if trace > 0 {
            trace -= 1;
            println!("{}: a failing episode (return {returned}, V̂ at the start {predicted:.2})", dir.display());
            for line in lines {
                println!("  {line}");
            }
        }
    }
    Ok(t)
}
