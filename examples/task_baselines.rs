//! How hard is a task? Prints, over the task's own test states, the success of a uniformly
//! random policy (seeds 1–5), of the untrained controller (V̂ ≡ 0: it takes an action that
//! reaches the goal at once if there is one, and the first action otherwise), and how many test states a beam search over action sequences can
//! bring to the goal within one episode, and how fast. The numbers quoted in `tasks/*.toml`
//! come from this program:
//!
//! ```text
//! cargo run --release --example task_baselines -- [TASK-OR-FILE …] [--beam W]
//! ```
//!
//! The beam keeps the W successors (default 20) whose goal-touching part (tip or any node)
//! lies closest to the goal, dropping those that touch the obstacle or fail to simulate. It
//! is a lower bound on what a controller could reach, not an optimum.

use anyhow::{Context, Result};
use host_sim::arm::contact::ContactPart;
use host_sim::arm::state::ArmState;
use host_sim::env::{Environment, Outcome};
use host_sim::eval::{TestSet, random_policy};
use host_sim::task::{BUILTIN_TASKS, TaskSpec};
use rayon::prelude::*;

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let mut beam_width = 20;
    let mut tasks = Vec::new();
    let mut i = 0;
    while i < args.len() {
        if args[i] == "--beam" {
            beam_width = args.get(i + 1).context("--beam needs a width")?.parse().context("--beam width")?;
            i += 2;
        } else {
            tasks.push(args[i].clone());
            i += 1;
        }
    }
    if tasks.is_empty() {
        tasks = BUILTIN_TASKS.iter().map(|name| name.to_string()).collect();
    }
    for name in &tasks {
        let task = if name.ends_with(".toml") { TaskSpec::load(name.as_ref())? } else { TaskSpec::builtin(name)? };
        let env = Environment::new(task.clone())?;
        let tests = TestSet::generate(&env, &task.test_states)?;
        let (mut goals, mut obstacles) = (0usize, 0usize);
        for seed in 1..=5 {
            let r = random_policy(&env, &tests, seed)?;
            goals += r.goals;
            obstacles += r.obstacles;
        }
        let runs = (5 * tests.states.len()) as f64;
        let untrained = tests.states.iter().map(|s| untrained_reaches(&env, s)).collect::<Result<Vec<bool>>>()?;
        let untrained = untrained.iter().filter(|&&r| r).count() as f64 / tests.states.len() as f64;
        let depths: Vec<Option<usize>> =
            tests.states.par_iter().map(|s| beam_search(&env, s, beam_width)).collect::<Result<_>>()?;
        let reached: Vec<usize> = depths.iter().flatten().copied().collect();
        let mean = reached.iter().sum::<usize>() as f64 / reached.len().max(1) as f64;
        println!(
            "{}: random policy reaches the goal {:.0} % of the time, touches the obstacle {:.0} %; \
             the untrained controller {:.0} %; beam search ({beam_width}) reaches it from {}/{} test states, in {mean:.1} decisions on average",
            task.name,
            100.0 * goals as f64 / runs,
            100.0 * obstacles as f64 / runs,
            100.0 * untrained,
            reached.len(),
            tests.states.len()
        );
    }
    Ok(())
}

/// Whether the untrained controller (V̂ ≡ 0) reaches the goal from `start`.
fn untrained_reaches(env: &Environment, start: &ArmState) -> Result<bool> {
    let mut ws = env.workspace();
    let mut state = start.clone();
    for _ in 0..env.task().episode.max_decisions() {
        let mut first = None;
        for action in 0..env.action_count() {
            let t = env.step(&state, action, &mut ws)?;
            if matches!(t.outcome, Outcome::Goal { .. }) {
                return Ok(true);
            }
            if action == 0 {
                first = Some(t);
            }
        }
        match first {
            Some(t) if t.outcome == Outcome::Running => state = t.state,
            _ => return Ok(false),
        }
    }
    Ok(false)
}

/// Distance from the part of the arm that must touch the goal to the goal's centre.
fn goal_distance(env: &Environment, state: &ArmState) -> f64 {
    let goal = &env.task().goal;
    let nodes = state.nodes();
    let candidates = match goal.contact {
        ContactPart::Tip => &nodes[nodes.len() - 2..],
        ContactPart::Any => nodes,
    };
    candidates.iter().map(|n| (n[0] - goal.circle.x).hypot(n[1] - goal.circle.y)).fold(f64::INFINITY, f64::min)
}

/// The number of decisions after which some beam member reaches the goal, if any does.
fn beam_search(env: &Environment, start: &ArmState, width: usize) -> Result<Option<usize>> {
    let mut ws = env.workspace();
    let mut beam = vec![start.clone()];
    for depth in 1..=env.task().episode.max_decisions() {
        let mut next = Vec::new();
        for state in &beam {
            for action in 0..env.action_count() {
                let t = env.step(state, action, &mut ws)?;
                match t.outcome {
                    Outcome::Goal { .. } => return Ok(Some(depth)),
                    Outcome::Running => next.push((goal_distance(env, &t.state), t.state)),
                    Outcome::Obstacle { .. } | Outcome::Failure(_) => {}
                }
            }
        }
        next.sort_by(|a, b| a.0.total_cmp(&b.0));
        beam = next.into_iter().take(width).map(|(_, s)| s).collect();
        if beam.is_empty() {
            break;
        }
    }
    Ok(None)
}
