//! End-to-end checks of the main job on a small budget: determinism, curve numbering,
//! frozen-model fidelity, learning beyond chance, actor-critic swaps, interruption handling,
//! thread-count and cache independence, and the command line's error cases.
//!
//! Most tests build their own small task (below) so that they do not move with the built-in
//! task files; one checks the built-in task 1 itself. The `rl-competition` arm makes an
//! episode cost a few milliseconds.

mod common;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::atomic::{AtomicBool, Ordering};

use gptd_core::frozen::format::ModelHeader;
use gptd_core::{FrozenModel, PredictError, QFunction, ValueFunction};
use host_sim::arm::{ArmConfig, ArmModel, BaseMode, Preset};
use host_sim::controller::{Controller, ModelRef};
use host_sim::env::{Environment, Outcome};
use host_sim::eval::{Evaluator, TestSet, evaluate, random_policy, run_episode};
use host_sim::pipeline::{F32_VARIANCE_TOLERANCE, TrainJob, execute, queried_states};
use host_sim::run::{INCOMPLETE_FILE, RUN_FILES, SUMMARY_FILE, interrupted_runs, require_complete};
use host_sim::task::{TaskSpec, TimeOut};
use host_sim::train::{CurvePoint, Method, Noise, Progress, TrainOutcome, TrainSettings, train, train_with};

use common::{TASK, assert_fails, octo};

/// The test task with `test_states` evaluation states.
fn small_task(test_states: usize) -> TaskSpec {
    let mut task = TaskSpec::from_toml(TASK).unwrap();
    task.test_states.count = test_states;
    task
}

/// The test task with `line` added to its `[training]` table.
fn task_with_training(line: &str) -> anyhow::Result<TaskSpec> {
    TaskSpec::from_toml(&TASK.replace("capacity = 500", &format!("capacity = 500\n{line}")))
}

fn job(root: &Path, name: &str, episodes: usize, method: Method) -> TrainJob {
    let task = small_task(12);
    let mut settings = TrainSettings::from_task(&task, method, 7);
    settings.episodes = episodes;
    settings.eval_every = 1;
    TrainJob { task, settings, runs_root: root.to_path_buf(), name: name.into(), reproducible: true, force: false }
}

fn setup(test_states: usize) -> (Environment, TestSet) {
    let task = small_task(test_states);
    let env = Environment::new(task.clone()).unwrap();
    let tests = TestSet::generate(&env, &task.test_states).unwrap();
    (env, tests)
}

/// The built-in task 1 with a test set of `test_states` states (the first of its 100).
fn builtin_task_one(test_states: usize) -> (TaskSpec, Environment, TestSet) {
    let mut task = TaskSpec::builtin("fixed-zero-g").unwrap();
    task.test_states.count = test_states;
    let env = Environment::new(task.clone()).unwrap();
    let tests = TestSet::generate(&env, &task.test_states).unwrap();
    (task, env, tests)
}

fn never() -> AtomicBool {
    AtomicBool::new(false)
}

/// The same model file without its task fingerprint (flag bit 3 and the 8 bytes after the
/// 64-byte header removed, checksum recomputed), as a freezer that records none writes it.
fn without_task_fingerprint(model: &[u8]) -> Vec<u8> {
    assert_ne!(model[11] & 8, 0, "the model records a task fingerprint");
    let mut out = [&model[..64], &model[72..]].concat();
    out[11] &= !8;
    reseal(&mut out);
    out
}

/// Recomputes a model file's trailing CRC-32 after an edit.
fn reseal(model: &mut [u8]) {
    let body = model.len() - 4;
    let crc = crc::Crc::<u32>::new(&crc::CRC_32_ISO_HDLC).checksum(&model[..body]);
    model[body..].copy_from_slice(&crc.to_le_bytes());
}

fn read_summary(dir: impl AsRef<Path>) -> serde_json::Value {
    serde_json::from_slice(&std::fs::read(dir.as_ref().join("summary.json")).unwrap()).unwrap()
}

fn summary_without_wall_time(dir: &Path) -> serde_json::Value {
    let mut v = read_summary(dir);
    v.as_object_mut().unwrap().remove("wall_s").expect("summary has wall_s");
    v
}

#[test]
fn the_same_seed_gives_byte_identical_runs() {
    let root = tempfile::tempdir().unwrap();
    let (a, sa) = execute(&job(root.path(), "a", 4, Method::Opi), &mut (), &never()).unwrap();
    let (b, sb) = execute(&job(root.path(), "b", 4, Method::Opi), &mut (), &never()).unwrap();
    // What `train` lists is what a run holds.
    let mut listed: Vec<String> =
        std::fs::read_dir(&a).unwrap().map(|e| e.unwrap().file_name().into_string().unwrap()).collect();
    listed.sort();
    let mut expected = RUN_FILES.map(String::from).to_vec();
    expected.sort();
    assert_eq!(listed, expected);
    for file in RUN_FILES.into_iter().filter(|&f| f != SUMMARY_FILE) {
        let (x, y) = (std::fs::read(a.join(file)).unwrap(), std::fs::read(b.join(file)).unwrap());
        assert!(x == y, "{file} differs between two runs with the same seed");
    }
    assert_eq!(summary_without_wall_time(&a), summary_without_wall_time(&b));
    assert_eq!(sa.final_success_rate, sb.final_success_rate);
    let curve = std::fs::read_to_string(a.join("curve.csv")).unwrap();
    assert_eq!(curve.lines().count(), 1 + 1 + 4, "header, the episode-0 point, one point per episode");
    require_complete(&a).unwrap();
    // A different seed explores differently.
    let mut other = job(root.path(), "c", 4, Method::Opi);
    other.settings.seed = 8;
    let (c, _) = execute(&other, &mut (), &never()).unwrap();
    assert_ne!(std::fs::read(a.join("episodes.csv")).unwrap(), std::fs::read(c.join("episodes.csv")).unwrap());
}

#[test]
fn curve_points_follow_eval_every_and_the_last_episode() {
    let root = tempfile::tempdir().unwrap();
    let mut j = job(root.path(), "k2", 5, Method::Opi);
    j.settings.eval_every = 2;
    let (dir, summary) = execute(&j, &mut (), &never()).unwrap();
    let column = |file: &str| -> Vec<usize> {
        let text = std::fs::read_to_string(dir.join(file)).unwrap();
        text.lines().skip(1).map(|l| l.split(',').next().unwrap().parse().unwrap()).collect()
    };
    assert_eq!(column("curve.csv"), vec![0, 2, 4, 5]);
    assert_eq!(column("episodes.csv"), vec![1, 2, 3, 4, 5], "episodes.csv is 1-based like the curve");
    assert_eq!(summary.episodes, 5);
    // The episode-0 point is the untrained policy: V̂ ≡ 0, a lookahead on immediate rewards.
    let env = Environment::new(j.task.clone()).unwrap();
    let tests = TestSet::generate(&env, &j.task.test_states).unwrap();
    let untrained = evaluate(&env, &Controller::untrained(&env, false), &tests).unwrap();
    let first = std::fs::read_to_string(dir.join("curve.csv")).unwrap().lines().nth(1).unwrap().to_string();
    assert_eq!(first.split(',').nth(1).unwrap().parse::<f64>().unwrap(), untrained.success_rate);
    assert_eq!(first.split(',').nth(3).unwrap(), "0", "the untrained estimator has no dictionary");
}

/// Decisions whose learner margin is below this many reward units are near-ties, which the
/// f32 model may break the other way (its weights and inputs are rounded to f32).
const TIE_TOLERANCE: f64 = 1e-3;

/// The f32 model written to disk, read back by gptd-core, must decide as the live f64
/// learner does on every test state except near-ties.
#[test]
fn the_frozen_model_decides_like_the_learner() {
    let (env, tests) = setup(20);
    for method in [Method::Opi, Method::ActorCritic, Method::Sarsa] {
        let mut settings = TrainSettings::from_task(env.task(), method, 3);
        settings.episodes = 5;
        settings.eval_every = 5;
        settings.swap_min_episodes = 2;
        settings.swap_max_episodes = 2;
        let out = train(&env, &tests, &settings, true, &mut (), &never()).unwrap();
        let controller = Controller::new(ModelRef::parse(&out.model_f32).unwrap(), &env).unwrap();
        let mut ws = env.workspace();
        assert_eq!(out.learner_decisions.len(), tests.states.len());
        for (i, (s, &(learner_action, margin))) in tests.states.iter().zip(&out.learner_decisions).enumerate() {
            let d = controller.decide(&env, s, &mut ws).unwrap();
            assert!(
                d.choice.action == learner_action || margin < TIE_TOLERANCE,
                "{method:?}, test state {i}: the frozen model chose {}, the learner {learner_action} with margin {margin}",
                d.choice.action
            );
        }
    }
}

/// `--freeze-variance` ships both models with their variance factors, measures the f32
/// variances against the f64 ones where the controller queries along its greedy test
/// episodes, and changes nothing else: the models'
/// means, the curve and the episodes are those of the same run without it, and a run
/// without it writes neither the setting nor the check (so older summaries still compare).
#[test]
fn a_run_frozen_with_variance_ships_the_factors_and_measures_them() {
    let root = tempfile::tempdir().unwrap();
    for method in [Method::Opi, Method::ActorCritic, Method::Sarsa] {
        let name = method.name();
        let plain = job(root.path(), &format!("{name}-mean"), 4, method);
        let mut with_variance = job(root.path(), &format!("{name}-var"), 4, method);
        with_variance.settings.freeze_variance = true;
        let (a, sa) = execute(&plain, &mut (), &never()).unwrap();
        let (b, sb) = execute(&with_variance, &mut (), &never()).unwrap();
        for file in ["curve.csv", "episodes.csv", "test-states.json", "policy.svg"] {
            assert!(std::fs::read(a.join(file)).unwrap() == std::fs::read(b.join(file)).unwrap(), "{name}: {file}");
        }
        let summary = read_summary(&a);
        assert!(summary["settings"].get("freeze_variance").is_none(), "{summary}");
        assert!(summary["shipped_model"].get("variance").is_none(), "{summary}");
        assert_eq!(read_summary(&b)["settings"]["freeze_variance"], true);
        assert_eq!(sa.shipped_model.variance, None);
        let check = sb.shipped_model.variance.clone().expect("the variance check");
        assert!(check.shipped_in_f32 && check.withheld_because.is_none(), "{name}: {check:?}");
        let per_state = if method == Method::Sarsa { plain.task.actions.len() } else { 1 };
        assert_eq!((check.f32_refusals, check.f64_refusals), (0, 0), "{name}");
        let r = check.relative_pivot.expect("the f64 model holds the factors");
        assert!(r >= gptd_core::frozen::min_relative_pivot(gptd_core::ScalarKind::F32));
        let (env, tests) = setup(12);
        let (shipped, reference) =
            (std::fs::read(b.join("model.gptd")).unwrap(), std::fs::read(b.join("model-f64.gptd")).unwrap());
        let (shipped, reference) = (ModelRef::parse(&shipped).unwrap(), ModelRef::parse(&reference).unwrap());
        // The probes: where the controller queries along the f64 model's greedy episodes
        // from the test states; for GPSARSA each decision's state, for the lookahead methods
        // the running successors of every decision (at most one per action).
        let episodes = evaluate(&env, &Controller::new(reference, &env).unwrap(), &tests).unwrap().episodes;
        let probes = queried_states(&env, &tests, &episodes, method == Method::Sarsa).unwrap();
        let decisions: usize = episodes.iter().map(|e| e.actions.len()).sum();
        if method == Method::Sarsa {
            assert_eq!(probes.len(), decisions);
        } else {
            assert!(probes.len() > decisions && probes.len() <= decisions * plain.task.actions.len(), "{name}");
        }
        assert_eq!((check.queries, check.compared), (probes.len() * per_state, probes.len() * per_state), "{name}");
        // The largest error, recomputed with the prior from the run's own kernel and the
        // task's input scaling rather than from the model.
        let kernel = with_variance.settings.kernel();
        let mut largest = 0.0_f64;
        for state in &probes {
            let x = env.features(state);
            let mut scaled = x;
            assert!(env.scaling().apply(&x, &mut scaled));
            let prior = gptd_core::Kernel::eval(&kernel, &scaled, &scaled);
            for a in 0..per_state {
                let action = (method == Method::Sarsa).then_some(a);
                let error = (shipped.variance(&x, action).unwrap() - reference.variance(&x, action).unwrap()).abs();
                largest = largest.max(error / prior);
            }
        }
        assert_eq!(check.max_error_over_prior, Some(largest), "{name}");
        assert!(largest > 0.0 && largest <= F32_VARIANCE_TOLERANCE, "{name}: {check:?}");
        for file in ["model.gptd", "model-f64.gptd"] {
            let (mean_only, full) = (std::fs::read(a.join(file)).unwrap(), std::fs::read(b.join(file)).unwrap());
            assert!(!ModelHeader::parse(&mean_only).unwrap().has_variance, "{name}: {file}");
            assert!(ModelHeader::parse(&full).unwrap().has_variance, "{name}: {file}");
            let (mut m, mut f) = (ModelRef::parse(&mean_only).unwrap(), ModelRef::parse(&full).unwrap());
            for state in &tests.states {
                let x = env.features(state);
                let action = (method == Method::Sarsa).then_some(1);
                if let Some(a) = action {
                    assert_eq!(m.q_value(&x, a).unwrap(), f.q_value(&x, a).unwrap(), "{name}: {file}");
                } else {
                    assert_eq!(m.value(&x).unwrap(), f.value(&x).unwrap(), "{name}: {file}");
                }
                assert!(f.variance(&x, action).unwrap() >= 0.0, "{name}: {file}");
                assert_eq!(m.variance(&x, action), Err(PredictError::NoVariance), "{name}: {file}");
            }
        }
        assert_eq!(sb.shipped_model.bytes, std::fs::read(b.join("model.gptd")).unwrap().len());
        assert!(sb.shipped_model.bytes > sa.shipped_model.bytes);
        let shown = octo(&["inspect", &b.join("model-f64.gptd").display().to_string()]);
        let shown = String::from_utf8_lossy(&shown.stdout);
        assert!(shown.contains(&format!("relative pivot    {r:.2e}")), "{shown}");
        let shown = octo(&["inspect", &b.join("model.gptd").display().to_string()]);
        assert!(String::from_utf8_lossy(&shown.stdout).contains("relative pivot    "));
    }
    // The flag reaches the settings, and the closing lines report the check.
    let scratch = CliScratch::new();
    let out = scratch.train_briefly(&["--name", "v", "--freeze-variance"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let printed = String::from_utf8_lossy(&out.stdout);
    assert!(printed.contains("variance factors: in model.gptd and model-f64.gptd; relative pivot"), "{printed}");
    let summary = read_summary(format!("{}/v", scratch.runs));
    let queries = &summary["shipped_model"]["variance"]["queries"];
    assert!(printed.contains(&format!("over {queries} of {queries} queries")), "{printed}");
    assert_eq!(read_summary(format!("{}/v", scratch.runs))["settings"]["freeze_variance"], true);
}

/// The states `queried_states` replays are the evaluated episodes' own: stepping each
/// episode's recorded actions again from its test state gives the same decision states (the
/// GPSARSA probes), the same total reward, and the same ending (goal, obstacle, simulation
/// failure or time-out), on task 1 and the obstacle task, between which goal, obstacle and
/// time-out endings all occur.
#[test]
fn the_replayed_episodes_are_the_evaluated_ones() {
    let mut endings = [0usize; 4];
    for name in ["fixed-zero-g", "rotating-obstacle"] {
        let mut task = TaskSpec::builtin(name).unwrap();
        task.test_states.count = 30;
        let env = Environment::new(task.clone()).unwrap();
        let tests = TestSet::generate(&env, &task.test_states).unwrap();
        let mut settings = TrainSettings::from_task(&task, Method::Opi, 2);
        (settings.episodes, settings.eval_every) = (6, 6);
        let out = train(&env, &tests, &settings, true, &mut (), &never()).unwrap();
        let episodes = &out.final_evaluation.episodes;
        let decisions = queried_states(&env, &tests, episodes, true).unwrap();
        let mut ws = env.workspace();
        let mut at = 0;
        for (start, e) in tests.states.iter().zip(episodes) {
            let (mut state, mut reward, mut last) = (start.clone(), 0.0, None);
            for &a in &e.actions {
                assert_eq!(decisions[at], state, "{name}: decision {at}");
                at += 1;
                let t = env.step(&state, a, &mut ws).unwrap();
                reward += t.reward;
                state = t.state.clone();
                last = Some(t.outcome);
            }
            assert_eq!(reward, e.total_reward, "{name}");
            let ending = match last {
                Some(Outcome::Goal { .. }) => 0,
                Some(Outcome::Obstacle { .. }) => 1,
                Some(Outcome::Failure(_)) => 2,
                _ => 3,
            };
            assert_eq!([e.success, e.obstacle, e.failure], [ending == 0, ending == 1, ending == 2], "{name}");
            if ending == 3 {
                assert_eq!(e.actions.len(), task.episode.max_decisions(), "{name}: a time-out runs every decision");
            }
            endings[ending] += 1;
        }
        assert_eq!(at, decisions.len(), "{name}");
    }
    assert!(endings[0] > 0 && endings[1] > 0 && endings[3] > 0, "goal, obstacle and time-out endings: {endings:?}");
}

/// A dictionary f32 cannot hold variances for still makes a complete run: `model.gptd`
/// ships mean only, `model-f64.gptd` carries the factors, and the summary and a warning say
/// why. Two ways, both on the built-in task 1 with every state admitted (ν = 0): f32
/// variances beyond the tolerance though the pivot passes, and a pivot below f32's bound.
#[test]
fn a_dictionary_f32_cannot_hold_variances_for_ships_mean_only_with_a_warning() {
    let root = tempfile::tempdir().unwrap();
    let run = |name: &str, method: Method, seed: u64, episodes: usize| {
        let mut task = TaskSpec::builtin("fixed-zero-g").unwrap();
        task.test_states.count = 5;
        let mut settings = TrainSettings::from_task(&task, method, seed);
        (settings.episodes, settings.eval_every, settings.ald_threshold) = (episodes, 100, 0.0);
        settings.freeze_variance = true;
        let job = TrainJob {
            task,
            settings,
            runs_root: root.path().into(),
            name: name.into(),
            reproducible: true,
            force: false,
        };
        execute(&job, &mut (), &never()).unwrap()
    };
    let (beyond, summary) = run("beyond-tolerance", Method::Opi, 1, 6);
    let check = summary.shipped_model.variance.unwrap();
    assert!(check.relative_pivot.unwrap() >= gptd_core::frozen::min_relative_pivot(gptd_core::ScalarKind::F32));
    assert!(check.max_error_over_prior.unwrap() > F32_VARIANCE_TOLERANCE, "{check:?}");
    assert!(!check.shipped_in_f32, "{check:?}");
    assert!(check.withheld_because.unwrap().contains("more than the 1e-4 tolerated"));
    let (below, summary) = run("below-bound", Method::ActorCritic, 3, 12);
    let check = summary.shipped_model.variance.unwrap();
    assert!(check.relative_pivot.unwrap() < gptd_core::frozen::min_relative_pivot(gptd_core::ScalarKind::F32));
    assert_eq!((check.queries, check.max_error_over_prior), (0, None));
    assert!(check.withheld_because.unwrap().contains("is below f32's bound of 1e-4"));
    for dir in [&beyond, &below] {
        require_complete(dir).unwrap();
        let shipped = std::fs::read(dir.join("model.gptd")).unwrap();
        assert!(!ModelHeader::parse(&shipped).unwrap().has_variance, "{}", dir.display());
        assert!(ModelHeader::parse(&std::fs::read(dir.join("model-f64.gptd")).unwrap()).unwrap().has_variance);
        assert_eq!(read_summary(dir)["shipped_model"]["bytes"], shipped.len());
    }
    let runs = root.path().join("cli");
    let out = octo(&[
        "train",
        "--freeze-variance",
        "--episodes",
        "6",
        "--test-states",
        "5",
        "--eval-every",
        "100",
        "--ald-threshold",
        "0",
        "--quiet",
        "--runs-dir",
        runs.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let warned = String::from_utf8_lossy(&out.stderr);
    assert!(warned.contains("warning: model.gptd ships without variance factors (mean only)"), "{warned}");
    assert!(warned.contains("--ald-threshold"), "{warned}");
    assert!(String::from_utf8_lossy(&out.stdout).contains("variance factors: in model-f64.gptd only"));
    assert!(warned.contains("model-f64.gptd carries them"), "{warned}");
}

fn random_policy_success(env: &Environment, tests: &TestSet, seed: u64) -> f64 {
    random_policy(env, tests, seed).unwrap().goals as f64 / tests.states.len() as f64
}

/// A short training run must beat a uniformly random policy and the untrained one by a wide
/// margin. OPI's curve on this arm is not monotone (a policy can get worse between two
/// evaluations), so the test asks for the median over three seeds of the best evaluation
/// after training started, with a greedy run (ε₀ = 0) to keep exploration noise out.
#[test]
fn short_training_learns_beyond_chance() {
    let (env, tests) = setup(20);
    let random = (0..3).map(|s| random_policy_success(&env, &tests, s)).sum::<f64>() / 3.0;
    let mut best = Vec::new();
    let mut untrained = 0.0;
    for seed in 1..=3 {
        let mut settings = TrainSettings::from_task(env.task(), Method::Opi, seed);
        settings.episodes = 12;
        settings.eval_every = 4;
        settings.epsilon0 = 0.0;
        let out = train(&env, &tests, &settings, true, &mut (), &never()).unwrap();
        untrained = out.curve[0].success_rate;
        best.push(out.curve[1..].iter().map(|p| p.success_rate).fold(0.0, f64::max));
    }
    best.sort_by(f64::total_cmp);
    let median = best[1];
    eprintln!("random policy {random:.2}, untrained {untrained:.2}, best after training (per seed) {best:?}");
    assert!(median >= 0.6, "12 episodes should reach most goals, got a median best of {median}");
    assert!(median >= random + 0.3, "trained {median} vs random {random}");
    assert!(median >= untrained + 0.3, "trained {median} vs untrained {untrained}");
}

/// The exploration schedule of the paper: episode k explores with ε = ε₀·N½/(N½ + N), N the
/// goals reached in the training episodes before it, so that ε stays while episodes miss and
/// falls with each goal.
#[test]
fn epsilon_falls_with_the_goals_reached_not_the_episodes_run() {
    let (task, env, tests) = builtin_task_one(5);
    let mut settings = TrainSettings::from_task(&task, Method::Opi, 1);
    settings.episodes = 20;
    settings.eval_every = 20;
    settings.epsilon0 = 0.4;
    settings.n_half = 2.0;
    let out = train(&env, &tests, &settings, true, &mut (), &never()).unwrap();
    let mut goals = 0.0;
    for e in &out.episodes {
        assert_eq!(e.epsilon, 0.4 * 2.0 / (2.0 + goals), "episode {}", e.episode);
        goals += f64::from(u8::from(e.success));
    }
    let successes = out.episodes.iter().filter(|e| e.success).count();
    assert!(0 < successes && successes < out.episodes.len(), "both kinds of episode occur: {successes}");
    assert_eq!(out.curve.last().unwrap().epsilon, 0.4 * 2.0 / (2.0 + goals), "the curve's ε is the next one");
}

/// Exploration reaches every learner: ε₀ = 1 (held, N½ = 0) takes other actions than ε₀ = 0
/// from the same seed, from the first decision on, for the lookahead (OPI) and the model-free
/// (GPSARSA) learner; and the
/// actor-critic's actor explores with the bonus: the runs with and without it agree until
/// the first swap (the untrained first actor takes no bonus) and part after it.
#[test]
fn exploration_and_the_bonus_reach_every_learner() {
    let (task, env, tests) = builtin_task_one(3);
    let actions = |settings: &TrainSettings| -> Vec<Vec<usize>> {
        let out = train(&env, &tests, settings, true, &mut (), &never()).unwrap();
        out.episodes.into_iter().map(|e| e.actions).collect()
    };
    for method in [Method::Opi, Method::Sarsa] {
        let mut settings = TrainSettings::from_task(&task, method, 1);
        (settings.episodes, settings.eval_every, settings.n_half, settings.variance_bonus) = (3, 3, 0.0, 0.0);
        settings.epsilon0 = 0.0;
        let greedy = actions(&settings);
        settings.epsilon0 = 1.0;
        let explored = actions(&settings);
        assert_ne!(explored, greedy, "{method:?}: ε₀ = 1 explores");
        // ε = 1 never takes the greedy action, the very first one included.
        assert_ne!(explored[0][0], greedy[0][0], "{method:?}: the first decision explores");
    }
    let mut settings = TrainSettings::from_task(&task, Method::ActorCritic, 1);
    (settings.episodes, settings.eval_every, settings.swap_min_episodes, settings.swap_max_episodes) = (4, 4, 2, 2);
    settings.variance_bonus = 0.0;
    let plain = actions(&settings);
    settings.variance_bonus = 1.0;
    let bonus = actions(&settings);
    assert_eq!(plain[..2], bonus[..2], "before the first swap the actor is the untrained one");
    assert_ne!(plain[2..], bonus[2..], "after it, the actor explores with the bonus");
}

/// Actor-critic with several swaps, the last one right after the last episode: every
/// evaluation (also right after a swap, when the critic is empty) evaluates a real policy,
/// and the run freezes and finishes.
#[test]
fn actor_critic_runs_end_to_end_with_swaps() {
    let root = tempfile::tempdir().unwrap();
    let mut j = job(root.path(), "ac", 6, Method::ActorCritic);
    j.settings.swap_min_episodes = 2;
    j.settings.swap_max_episodes = 2;
    let (dir, summary) = execute(&j, &mut (), &never()).unwrap();
    assert_eq!(summary.swaps, 3, "swaps after episodes 2, 4 and 6");
    assert_eq!(summary.episodes, 6);
    let curve = std::fs::read_to_string(dir.join("curve.csv")).unwrap();
    let points: Vec<Vec<String>> = curve.lines().skip(1).map(|l| l.split(',').map(String::from).collect()).collect();
    assert_eq!(points.len(), 7);
    for p in &points[1..] {
        assert_ne!(p[3], "0", "episode {}: every point after training started evaluates a learned estimator", p[0]);
    }
    // For `swap_min_episodes` episodes after a swap the actor (the critic that just finished
    // its phase) stands for what was learned, not the new critic of one episode.
    for (after_swap, next) in [(2, 3), (4, 5)] {
        assert_eq!(points[after_swap][1..4], points[next][1..4], "episodes {after_swap} and {next}");
    }
    let model = std::fs::read(dir.join("model.gptd")).unwrap();
    let header = ModelRef::parse(&model).unwrap();
    assert_eq!(header.header().dictionary_len.to_string(), points[6][3], "the frozen model is the one evaluated last");
    require_complete(&dir).unwrap();

    // After a swap the episodes keep starting from dictionary states (the new actor's until
    // the new critic has its own), not from the initial configuration.
    let (env, tests) = setup(6);
    let mut s = j.settings.clone();
    let out = train(&env, &tests, &s, true, &mut (), &never()).unwrap();
    let from_initial: Vec<usize> = out.episodes.iter().filter(|e| e.from_initial).map(|e| e.episode).collect();
    assert_eq!(from_initial, vec![1]);

    // A critic may not become the actor before `swap_min_episodes` episodes, even when its
    // variance criterion holds at once (a posterior variance below its prior, as any learned one is).
    s.swap_variance_ratio = 1.0;
    s.swap_min_episodes = 3;
    s.swap_max_episodes = 25;
    s.episodes = 7;
    assert_eq!(train(&env, &tests, &s, true, &mut (), &never()).unwrap().swaps, 2, "swaps after episodes 3 and 6");

    // A swap right after an episode hands the critic to the actor: the point there evaluates
    // the same policy as the critic would have, so a run that stops just before the swap
    // ends on the same point.
    let mut s = j.settings.clone();
    s.episodes = 2;
    let with_swap = train(&env, &tests, &s, true, &mut (), &never()).unwrap();
    s.swap_min_episodes = 3;
    s.swap_max_episodes = 3;
    let without = train(&env, &tests, &s, true, &mut (), &never()).unwrap();
    assert_eq!(with_swap.swaps, 1);
    assert_eq!(without.swaps, 0);
    assert_eq!(with_swap.curve, without.curve);
    assert_eq!(with_swap.model_f32, without.model_f32);
}

/// Before the first swap there is no actor: the acting policy is greedy on V̂ ≡ 0 (immediate
/// rewards), not on the critic being learned. Greedy on V̂ ≡ 0 takes the first action at
/// every decision except one that reaches the goal, which ends the episode.
#[test]
fn actor_critic_starts_from_the_untrained_policy() {
    let (env, tests) = setup(4);
    let mut s = TrainSettings::from_task(env.task(), Method::ActorCritic, 1);
    s.episodes = 6;
    s.epsilon0 = 0.0;
    s.swap_min_episodes = 6;
    s.swap_max_episodes = 6;
    let out: TrainOutcome = train(&env, &tests, &s, true, &mut (), &never()).unwrap();
    for e in &out.episodes {
        let (last, rest) = e.actions.split_last().unwrap();
        assert!(rest.iter().all(|&a| a == 0), "episode {}: actions {:?}", e.episode, e.actions);
        assert!(*last == 0 || e.success, "episode {}: actions {:?}", e.episode, e.actions);
    }
    let expected = run_episode(&env, &Controller::untrained(&env, false), &env.model().initial_state()).unwrap();
    assert_eq!(out.episodes[0].actions, expected.actions);
    assert_eq!(out.episodes[0].total_reward, expected.total_reward);
}

struct StopAfter(usize, &'static AtomicBool);

impl Progress for StopAfter {
    fn episode(&mut self, done: usize, _: usize, _: Option<&CurvePoint>) {
        if done >= self.0 {
            self.1.store(true, Ordering::SeqCst);
        }
    }
}

fn assert_left_incomplete(root: &Path, name: &str) {
    assert!(!root.join(name).exists(), "no run directory may appear under the final name");
    let partial = interrupted_runs(root);
    assert_eq!(partial.len(), 1, "{partial:?}");
    assert!(partial[0].join(INCOMPLETE_FILE).exists());
    assert!(!partial[0].join("summary.json").exists());
    assert!(require_complete(&partial[0]).is_err());
}

/// SIGTERM, as `kill` or a job scheduler sends it, stops `octo train` as Ctrl-C does: the
/// run stays under its hidden name, marked incomplete, and the process exits with the
/// interrupted status instead of dying with the signal.
#[cfg(unix)]
#[test]
fn a_terminated_train_leaves_its_run_incomplete() {
    use std::time::{Duration, Instant};
    let scratch = CliScratch::new();
    let mut child = Command::new(env!("CARGO_BIN_EXE_octo"))
        .args(["train", "--task-file", &scratch.task_file, "--runs-dir", &scratch.runs, "--quiet"])
        .args(["--name", "cut", "--episodes", "1000000", "--eval-every", "1000000"])
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // Signal only once training is under way: the hidden directory holds the test states.
    let runs = Path::new(&scratch.runs);
    let started = || {
        std::fs::read_dir(runs)
            .map(|mut d| d.any(|e| e.is_ok_and(|e| e.path().join("test-states.json").is_file())))
            .unwrap_or(false)
    };
    let give_up = Instant::now() + Duration::from_secs(120);
    while !started() {
        assert!(child.try_wait().unwrap().is_none(), "the run ended before it was signalled");
        assert!(Instant::now() < give_up, "the run never started writing");
        std::thread::sleep(Duration::from_millis(20));
    }
    assert!(Command::new("kill").args(["-TERM", &child.id().to_string()]).status().unwrap().success());
    let out = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    // 128 + SIGINT, the shell's status for a Ctrl-C'd command (2 would be a usage error).
    assert_eq!(out.status.code(), Some(130), "{stderr}");
    assert_eq!(host_sim::cli::train::INTERRUPTED_EXIT_CODE, 130);
    assert!(stderr.contains("training interrupted after"), "{stderr}");
    assert_left_incomplete(runs, "cut");
    // The next train in the same runs directory points the leftover out.
    let next = scratch.train(&["--name", "next", "--episodes", "1"]);
    let stderr = String::from_utf8_lossy(&next.stderr);
    assert!(next.status.success(), "{stderr}");
    let leftover = interrupted_runs(runs).pop().unwrap();
    assert!(
        stderr.contains(&format!("{} looks like the leftover of an interrupted run", leftover.display())),
        "{stderr}"
    );
}

#[test]
fn an_interrupted_run_never_looks_complete() {
    static CANCEL: AtomicBool = AtomicBool::new(false);
    let root = tempfile::tempdir().unwrap();
    let j = job(root.path(), "cut", 6, Method::Opi);
    let err = execute(&j, &mut StopAfter(2, &CANCEL), &CANCEL).unwrap_err();
    assert!(format!("{err:#}").contains("interrupted after 2 episodes"), "{err:#}");
    assert_left_incomplete(root.path(), "cut");
}

/// Ctrl-C during the last episode (the progress callback runs after it) used to be noticed
/// only before the next episode, which never came: the run was completed.
#[test]
fn a_cancel_during_the_last_episode_leaves_no_run() {
    static CANCEL: AtomicBool = AtomicBool::new(false);
    let root = tempfile::tempdir().unwrap();
    let j = job(root.path(), "last", 3, Method::Opi);
    let err = execute(&j, &mut StopAfter(3, &CANCEL), &CANCEL).unwrap_err();
    assert!(format!("{err:#}").contains("interrupted after 3 episodes"), "{err:#}");
    assert_left_incomplete(root.path(), "last");
}

/// Ctrl-C before the test states are made: the run stops there and writes nothing.
#[test]
fn a_cancel_before_the_test_states_writes_nothing() {
    let root = tempfile::tempdir().unwrap();
    let j = job(root.path(), "early", 2, Method::Opi);
    let err = execute(&j, &mut (), &AtomicBool::new(true)).unwrap_err();
    assert!(err.is::<host_sim::train::Interrupted>(), "{err:#}");
    assert!(format!("{err:#}").contains("interrupted after 0 episodes"), "{err:#}");
    assert_eq!(std::fs::read_dir(root.path()).unwrap().count(), 0, "nothing is written");
}

#[test]
fn an_evaluation_stops_when_cancelled() {
    let (env, tests) = setup(6);
    let cancel = AtomicBool::new(true);
    let evaluator = Evaluator::new(&env, &tests).with_cancel(&cancel);
    let err = evaluator.evaluate(&Controller::untrained(&env, false)).unwrap_err();
    assert!(err.is::<host_sim::eval::Cancelled>(), "{err:#}");
    assert_eq!(evaluator.simulated_intervals(), 0, "no test state may start after the flag is raised");
}

/// Evaluations give bit-identical results for any thread count and with or without the
/// successor cache; re-evaluating an unchanged policy simulates nothing.
#[test]
fn evaluation_is_independent_of_the_thread_count_and_the_cache() {
    let (env, tests) = setup(16);
    let mut settings = TrainSettings::from_task(env.task(), Method::Opi, 5);
    settings.episodes = 3;
    let out = train(&env, &tests, &settings, true, &mut (), &never()).unwrap();
    let controller = Controller::new(ModelRef::parse(&out.model_f64).unwrap(), &env).unwrap();
    let pool = |threads| rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
    let fresh = pool(1).install(|| evaluate(&env, &controller, &tests).unwrap());
    assert_eq!(fresh, pool(3).install(|| evaluate(&env, &controller, &tests).unwrap()));
    let cached = Evaluator::new(&env, &tests);
    assert_eq!(pool(2).install(|| cached.evaluate(&controller).unwrap()), fresh);
    let cost = cached.simulated_intervals();
    assert!(cost > 0);
    assert_eq!(pool(1).install(|| cached.evaluate(&controller).unwrap()), fresh);
    assert_eq!(cached.simulated_intervals(), cost, "an unchanged greedy policy must cost no simulation");
    // The shared first decisions are those of the controller.
    let mut ws = env.workspace();
    for (s, c) in tests.states.iter().zip(cached.first_choices(&[&controller]).unwrap()) {
        assert_eq!(c[0], controller.decide(&env, s, &mut ws).unwrap().choice);
    }
}

fn same_outcome(a: &TrainOutcome, b: &TrainOutcome) {
    assert_eq!(a.curve, b.curve);
    assert_eq!(a.episodes, b.episodes);
    assert_eq!(a.model_f64, b.model_f64);
    assert_eq!(a.learner_decisions, b.learner_decisions);
    assert_eq!(a.final_evaluation, b.final_evaluation);
}

/// Training with a parallel lookahead gives the same run on one thread and on two, and the
/// successor cache does not change any evaluation of the run.
#[test]
fn training_is_independent_of_the_thread_count_and_the_cache() {
    let (env, tests) = setup(10);
    let mut settings = TrainSettings::from_task(env.task(), Method::Opi, 2);
    settings.episodes = 4;
    settings.eval_every = 1;
    settings.parallel_lookahead = true;
    let run = |threads: usize, cache: bool| {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
        pool.install(|| {
            let evaluator = Evaluator::new(&env, &tests);
            let evaluator = if cache { evaluator } else { evaluator.without_cache() };
            train_with(&evaluator, &settings, true, &mut ()).unwrap()
        })
    };
    let one = run(1, true);
    same_outcome(&one, &run(2, true));
    same_outcome(&one, &run(2, false));
}

/// Settings are checked before any work: no test states are made and no directory appears.
/// The job is given an already-raised cancel flag, which the test-state generation obeys
/// at once: the error is the settings' only if they were checked first.
#[test]
fn bad_settings_fail_before_any_work() {
    let root = tempfile::tempdir().unwrap();
    let mut j = job(root.path(), "zero", 3, Method::Opi);
    let cancelled = AtomicBool::new(true);
    let interrupted = format!("{:#}", execute(&j, &mut (), &cancelled).unwrap_err());
    assert!(interrupted.contains("interrupted"), "good settings reach the test states: {interrupted}");
    j.settings.episodes = 0;
    let refused = format!("{:#}", execute(&j, &mut (), &cancelled).unwrap_err());
    assert!(refused.contains("episodes") && !refused.contains("interrupted"), "{refused}");
    assert!(std::fs::read_dir(root.path()).map_or(true, |mut d| d.next().is_none()), "nothing may be written");
    let mut j = job(root.path(), "ac", 3, Method::ActorCritic);
    j.settings.swap_min_episodes = 30;
    let refused = format!("{:#}", execute(&j, &mut (), &cancelled).unwrap_err());
    assert!(refused.contains("swap_min_episodes") && !refused.contains("interrupted"), "{refused}");
    assert!(std::fs::read_dir(root.path()).map_or(true, |mut d| d.next().is_none()), "nothing may be written");
}

/// An edited task (or other settings) under an existing run's name is refused unless forced;
/// a rerun of the same job replaces the run.
#[test]
fn a_run_is_replaced_only_by_the_same_job_or_with_force() {
    let root = tempfile::tempdir().unwrap();
    let j = job(root.path(), "r", 1, Method::Opi);
    execute(&j, &mut (), &never()).unwrap();
    execute(&j, &mut (), &never()).unwrap();
    let mut edited = j.clone();
    edited.task.goal.circle.radius = 1.0;
    let err = execute(&edited, &mut (), &never()).unwrap_err();
    let msg = format!("{err:#}");
    assert!(msg.contains("--force") && msg.contains("task.goal"), "{msg}");
    assert!(interrupted_runs(root.path()).is_empty(), "the refusal comes before any work");
    edited.force = true;
    let (dir, summary) = execute(&edited, &mut (), &never()).unwrap();
    assert_eq!(summary.task_spec.goal.circle.radius, 1.0);
    require_complete(&dir).unwrap();
    // A file under the run's name is no run, and --force does not replace it either.
    let mut on_a_file = job(root.path(), "f", 1, Method::Opi);
    on_a_file.force = true;
    std::fs::write(root.path().join("f"), "notes").unwrap();
    let msg = format!("{:#}", execute(&on_a_file, &mut (), &never()).unwrap_err());
    assert!(msg.contains("exists and is not a directory"), "{msg}");
    assert_eq!(std::fs::read_to_string(root.path().join("f")).unwrap(), "notes");
    // Nor a link that names nothing, which `exists` calls absent.
    std::os::unix::fs::symlink(root.path().join("nowhere"), root.path().join("g")).unwrap();
    let mut on_a_dangling_link = job(root.path(), "g", 1, Method::Opi);
    on_a_dangling_link.force = true;
    let msg = format!("{:#}", execute(&on_a_dangling_link, &mut (), &never()).unwrap_err());
    assert!(msg.contains("exists and is not a directory"), "{msg}");
    assert!(std::fs::symlink_metadata(root.path().join("g")).unwrap().file_type().is_symlink());
    // An entry that cannot be looked at (here under a file, where `exists` said "absent") is
    // an error, and so is a link that cannot be followed (a loop).
    let mut under_a_file = job(&root.path().join("f"), "r", 1, Method::Opi);
    under_a_file.force = true;
    let msg = format!("{:#}", under_a_file.check_replace().unwrap_err());
    assert!(msg.contains("looking at"), "{msg}");
    std::os::unix::fs::symlink("loop", root.path().join("loop")).unwrap();
    let mut on_a_loop = job(root.path(), "loop", 1, Method::Opi);
    on_a_loop.force = true;
    let msg = format!("{:#}", on_a_loop.check_replace().unwrap_err());
    assert!(msg.contains("following"), "{msg}");
    assert!(interrupted_runs(root.path()).is_empty(), "the refusal comes before any work");
}

/// A temporary directory holding the test task as `a.toml`, for runs of `octo train` under
/// its `runs/`.
struct CliScratch {
    dir: tempfile::TempDir,
    runs: String,
    task_file: String,
}

impl CliScratch {
    fn new() -> CliScratch {
        let dir = tempfile::tempdir().unwrap();
        let path = |f: &str| dir.path().join(f).to_str().unwrap().to_string();
        let (runs, task_file) = (path("runs"), path("a.toml"));
        std::fs::write(&task_file, TASK).unwrap();
        CliScratch { dir, runs, task_file }
    }

    fn path(&self, file: &str) -> String {
        self.dir.path().join(file).to_str().unwrap().to_string()
    }

    /// `octo train` on `a.toml`, quiet and reproducible, with `extra` arguments.
    fn train(&self, extra: &[&str]) -> Output {
        let mut args =
            vec!["train", "--task-file", &self.task_file, "--runs-dir", &self.runs, "--quiet", "--reproducible"];
        args.extend(extra);
        octo(&args)
    }

    /// [`CliScratch::train`] for two episodes on three test states.
    fn train_briefly(&self, extra: &[&str]) -> Output {
        self.train(&[&["--episodes", "2", "--test-states", "3"], extra].concat())
    }
}

/// `octo simulate` reports each circle's first contact in the interval that made it, at a
/// time inside that interval, not from its start (the circles are met in intervals 4 and 5
/// of an all-dorsal bend).
#[test]
fn simulate_times_a_first_contact_on_the_whole_run() {
    let out = octo(&[
        "simulate",
        "--preset",
        "rl-competition",
        "--steps",
        "6",
        "--action",
        "all-dorsal",
        "--json",
        "--circle",
        "8.0,0.62,0.08",
        "--circle",
        "7.6,0.8,0.1",
    ]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let printed: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let contacts = printed["contacts"].as_array().unwrap();
    assert_eq!(contacts.len(), 2, "{printed}");
    let arm = ArmConfig::preset(Preset::RlCompetition, BaseMode::Rotating);
    let interval = ArmModel::new(arm).unwrap().decision_interval();
    for contact in contacts {
        let (step, time) = (contact["step"].as_f64().unwrap(), contact["time"].as_f64().unwrap());
        assert!(step >= 2.0 && (step - 1.0) * interval < time && time <= step * interval, "{contact}");
    }
}

#[test]
fn the_command_line_reports_errors_plainly() {
    let scratch = CliScratch::new();
    let p = |f: &str| scratch.path(f);
    let runs = scratch.runs.clone();
    let train = |extra: &[&str]| scratch.train(extra);

    assert_fails(&train(&["--episodes", "0"]), "episodes");
    assert_fails(&train(&["--test-states", "0"]), "test-states");
    assert_fails(&train(&["--start-candidates", "0"]), "start_candidates (`--start-candidates`) must be 1 to 10000");
    // Bounded above too: each candidate costs a posterior variance, and a run is only
    // interrupted between episodes.
    assert_fails(&train(&["--start-candidates", "1000000000"]), "must be 1 to 10000, not 1000000000");
    // Each setting is named, with its flag.
    assert_fails(&train(&["--kernel-amplitude", "inf"]), "kernel amplitude (`kernel_amplitude`, `--kernel-amplitude`)");
    assert_fails(&train(&["--noise-variance", "1e-300"]), "within f32's normal range");
    assert_fails(&train(&["--epsilon0", "1.5"]), "ε₀ (`epsilon0`, `--epsilon0`) must be in [0, 1], not 1.5");
    // Another method's flag is refused rather than ignored; in range it is the method's own.
    assert_fails(&train(&["--action-cross", "0.5"]), "--action-cross is GPSARSA's");
    assert_fails(&train(&["--method", "sarsa", "--action-cross", "1"]), "must be in [0, 1), not 1");
    assert_fails(&train(&["--swap-max-episodes", "9"]), "the --swap-* flags are the actor-critic's");
    assert_fails(
        &train(&["--method", "actor-critic", "--swap-min-episodes", "30"]),
        "1 ≤ swap_min_episodes (30, `--swap-min-episodes`) ≤ swap_max_episodes (25",
    );
    assert_fails(
        &train(&["--method", "actor-critic", "--swap-variance-ratio", "nan"]),
        "is a fraction of the prior variance, in [0, 1], not NaN",
    );
    let sarsa = train(&["--method", "sarsa", "--action-cross", "0.25", "--episodes", "1", "--test-states", "2"]);
    assert!(sarsa.status.success(), "{}", String::from_utf8_lossy(&sarsa.stderr));
    let settings = &read_summary(Path::new(&runs).join("test-reach-sarsa-seed1"))["settings"];
    assert_eq!(settings["action_cross"], 0.25);
    let empty = p("no-tasks-here");
    std::fs::create_dir_all(&empty).unwrap();
    assert_fails(&octo(&["reproduce", "--task-dir", &empty, "--out", &p("report")]), "holds none of");
    assert_fails(&octo(&["reproduce", "--task-dir", &p("nowhere"), "--out", &p("report")]), "no such directory");
    assert_fails(
        &octo(&["reproduce", "--tasks", "fixed-zero-g,fixed-zero-g", "--out", &p("report")]),
        "names `fixed-zero-g` twice",
    );
    // A file whose task is not the paper's experiment of that name (here a fixed-base task
    // given as the rotating-base task 3) would be reported against the wrong result.
    std::fs::write(format!("{empty}/rotating-gravity.toml"), TASK).unwrap();
    assert_fails(
        &octo(&["reproduce", "--task-dir", &empty, "--out", &p("report")]),
        "given for the paper's `rotating-gravity` is not that experiment",
    );
    assert_fails(&octo(&["reproduce", "--tasks", "fixed-zero", "--out", &p("report")]), "unknown task `fixed-zero`");
    // A task file given as a task name is pointed to the right flag.
    assert_fails(
        &octo(&["train", "--task", "tasks/fixed-gravity.toml", "--runs-dir", &runs, "--quiet"]),
        "a task file goes with --task-file",
    );
    assert!(!Path::new(&runs).exists() || interrupted_runs(Path::new(&runs)).is_empty());

    std::fs::write(p("garbage.gptd"), b"definitely not a model").unwrap();
    assert_fails(&octo(&["inspect", &p("garbage.gptd")]), "garbage.gptd is not a valid model");
    assert_fails(&octo(&["eval", &p("garbage.gptd"), "--task", "fixed-zero-g"]), "garbage.gptd: invalid model header");
    // A device would be read until memory runs out, a FIFO waited on forever.
    assert_fails(&octo(&["inspect", "/dev/zero"]), "/dev/zero is not a regular file");
    let a_directory = std::env::temp_dir();
    assert_fails(&octo(&["train", "--task-file", a_directory.to_str().unwrap(), "--quiet"]), "is not a regular file");
    std::fs::write(p("a-file"), b"").unwrap();
    assert_fails(
        &octo(&["train", "--task-file", &scratch.task_file, "--runs-dir", &p("a-file"), "--quiet"]),
        "exists and is not a directory",
    );

    // A tiny run, then its model evaluated on its own task (by default), and refused on
    // another task, in and out of its run directory.
    let out = train(&["--episodes", "1", "--test-states", "3", "--name", "a", "--timeout", "terminal"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let summary = read_summary(format!("{runs}/a"));
    assert_eq!(summary["settings"]["timeout"], "terminal", "--timeout reaches the run's settings");
    let out = train(&[
        "--episodes",
        "1",
        "--test-states",
        "3",
        "--name",
        "c",
        "--start-candidates",
        "1",
        "--noise",
        "monte-carlo",
    ]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let summary = read_summary(format!("{runs}/c"));
    assert_eq!(summary["settings"]["start_candidates"], 1, "--start-candidates reaches the run's settings");
    assert_eq!(summary["settings"]["noise"], "monte-carlo", "--noise reaches the run's settings");
    let model = format!("{runs}/a/model.gptd");
    let out = octo(&["eval", &model]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let printed = String::from_utf8_lossy(&out.stdout).to_string();
    assert!(printed.starts_with("test-reach: success"));
    // "success X% (k of n)": k successes of the n test states, as the run's own final check of
    // the shipped model found.
    let counts = printed.split_once('(').and_then(|(_, rest)| rest.split_once(')')).map(|(inside, _)| inside);
    let (k, n) = counts.and_then(|c| c.split_once(" of ")).expect("(k of n)");
    let (k, n): (f64, f64) = (k.parse().unwrap(), n.parse().unwrap());
    assert_eq!(n, 3.0);
    let shipped = &read_summary(format!("{runs}/a"))["shipped_model"]["success_rate"];
    assert_eq!(Some(k / n), shipped.as_f64(), "{printed}");
    assert!(printed.contains(&format!("success {:.1}%", 100.0 * k / n)), "{printed}");
    // A run directory marked incomplete is not evaluated as a finished one.
    std::fs::write(format!("{runs}/a/INCOMPLETE"), "stopped\n").unwrap();
    assert_fails(&octo(&["eval", &model]), "is an incomplete run");
    std::fs::remove_file(format!("{runs}/a/INCOMPLETE")).unwrap();
    // The run's own test states are checked, not trusted: one state with a node missing.
    let states_file = format!("{runs}/a/test-states.json");
    let states_text = std::fs::read_to_string(&states_file).unwrap();
    let mut states: serde_json::Value = serde_json::from_str(&states_text).unwrap();
    states["states"][1]["nodes"].as_array_mut().unwrap().pop();
    std::fs::write(&states_file, states.to_string()).unwrap();
    assert_fails(&octo(&["eval", &model]), "test state 1 does not fit");
    std::fs::write(&states_file, states_text).unwrap();
    std::fs::write(p("b.toml"), TASK.replace("position_scale = 0.05", "position_scale = 0.07")).unwrap();
    assert_fails(&octo(&["eval", &model, "--task-file", &p("b.toml")]), "differs from the given task");
    assert_fails(&octo(&["eval", &model, "--task", "fixed-zero-g"]), "differs from the given task");
    std::fs::copy(&model, p("loose.gptd")).unwrap();
    assert_fails(&octo(&["eval", &p("loose.gptd"), "--task-file", &p("b.toml")]), "input scaling");
    assert_fails(&octo(&["eval", &p("loose.gptd")]), "not in a run directory");
    // The model records its task's fingerprint: a task of the same arm and input scaling
    // but another goal is refused out of the run directory too.
    std::fs::write(p("goal.toml"), TASK.replace("x = 6.0", "x = 6.5")).unwrap();
    assert_fails(&octo(&["eval", &p("loose.gptd"), "--task-file", &p("goal.toml")]), "trained on another problem");
    let out = octo(&["eval", &p("loose.gptd"), "--task-file", &p("a.toml")]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(!String::from_utf8_lossy(&out.stderr).contains("note:"), "{}", String::from_utf8_lossy(&out.stderr));
    let shown = String::from_utf8_lossy(&octo(&["inspect", &p("loose.gptd")]).stdout).to_string();
    let a_task = TaskSpec::load(Path::new(&p("a.toml"))).unwrap();
    let recorded = format!("task fingerprint  {:016x}", a_task.fingerprint().unwrap());
    assert!(shown.contains(&recorded), "inspect prints the task's fingerprint ({recorded}): {shown}");
    assert!(shown.contains("variance factors  no (mean only); a mean query needs no scratch"), "{shown}");
    // What a firmware needs beside the model: the scratch of a variance query, m values.
    let with_variance = concat!(env!("CARGO_MANIFEST_DIR"), "/firmware/data/bench-opi-var.gptd");
    let shown = String::from_utf8_lossy(&octo(&["inspect", with_variance]).stdout).to_string();
    assert!(shown.contains("dictionary size   200"), "{shown}");
    assert!(shown.contains("a variance query needs a scratch of 200 values (800 bytes)"), "{shown}");
    // Another name, description, test-state protocol or training default is the same problem.
    let renamed = TASK
        .replace("name = \"test-reach\"", "name = \"renamed\"")
        .replace("description = \"Test task", "description = \"Renamed task")
        .replace("capacity = 500", "capacity = 400");
    assert_ne!(renamed, TASK);
    std::fs::write(p("renamed.toml"), renamed).unwrap();
    let out = octo(&["eval", &p("loose.gptd"), "--task-file", &p("renamed.toml")]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    // A model that records no fingerprint (frozen by other code) is evaluated on the task
    // given, with a note that its task is the user's word.
    std::fs::write(p("unmarked.gptd"), without_task_fingerprint(&std::fs::read(&model).unwrap())).unwrap();
    assert!(String::from_utf8_lossy(&octo(&["inspect", &p("unmarked.gptd")]).stdout).contains("none recorded"));
    let out = octo(&["eval", &p("unmarked.gptd"), "--task-file", &p("goal.toml")]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("records no task fingerprint"),
        "a loose model's evaluation says that its task is the user's word: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    // With no fingerprint the input scaling is the model's only tie to its task: a base centre
    // (the scaling's offset) moved by 0.5 is refused, though the scales agree.
    let mut moved = std::fs::read(p("unmarked.gptd")).unwrap();
    let offset_0 = ModelHeader::parse(&moved).unwrap().layout().unwrap().scaling;
    moved[offset_0..offset_0 + 4].copy_from_slice(&0.5f32.to_le_bytes());
    reseal(&mut moved);
    std::fs::write(p("moved-base.gptd"), moved).unwrap();
    assert_fails(&octo(&["eval", &p("moved-base.gptd"), "--task-file", &p("a.toml")]), "input scaling");
    // The run's own task file, whose test-state count the run overrode: the task's own test
    // states are used instead of the run's.
    let out = octo(&["eval", &model, "--task-file", &p("a.toml")]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(String::from_utf8_lossy(&out.stdout).contains("of 20)"), "{}", String::from_utf8_lossy(&out.stdout));
    // Test states of another protocol, given explicitly, are refused.
    let out = octo(&[
        "eval",
        &p("loose.gptd"),
        "--task-file",
        &p("a.toml"),
        "--test-states",
        &format!("{runs}/a/test-states.json"),
    ]);
    assert_fails(&out, "protocol");
    // A run directory whose task.toml no longer poses the model's problem: the model's own
    // record refuses it.
    std::fs::write(format!("{runs}/c/task.toml"), TASK.replace("x = 6.0", "x = 6.5")).unwrap();
    assert_fails(&octo(&["eval", &format!("{runs}/c/model.gptd")]), "trained on another problem");
    // A run directory that lost its task.toml: the task given stands in, checked by the
    // model's fingerprint; without one, the error says what to give.
    std::fs::remove_file(format!("{runs}/c/task.toml")).unwrap();
    assert_fails(&octo(&["eval", &format!("{runs}/c/model.gptd")]), "task.toml is missing: give the task");
    let out = octo(&["eval", &format!("{runs}/c/model.gptd"), "--task-file", &scratch.task_file]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(String::from_utf8_lossy(&out.stderr).contains("task.toml is missing; evaluating on the task given"));
    let out = octo(&["eval", &format!("{runs}/c/model.gptd"), "--task-file", &p("goal.toml")]);
    assert_fails(&out, "trained on another problem");
    // A damaged test-state file in the run directory is an error, not silently replaced.
    std::fs::write(format!("{runs}/a/test-states.json"), b"{\"task\": \"test-reach\", \"spec\"").unwrap();
    assert_fails(&octo(&["eval", &model]), "parsing test states");
}

/// The built-in task 1 itself, on a small budget (20 test states, 30 episodes): learning must
/// lift the success rate far above what a random policy and the untrained controller reach
/// (both 6–7 % on the full test set; on these 20 states 7 % and 15 %, against a median best
/// of 45 % after training, measured).
#[test]
fn short_training_on_task_one_learns_beyond_chance() {
    let (task, env, tests) = builtin_task_one(20);
    let random = (0..3).map(|s| random_policy_success(&env, &tests, s)).sum::<f64>() / 3.0;
    let mut best = Vec::new();
    let mut untrained = 0.0;
    for seed in 1..=3 {
        let mut settings = TrainSettings::from_task(&task, Method::Opi, seed);
        settings.episodes = 30;
        settings.eval_every = 5;
        let out = train(&env, &tests, &settings, true, &mut (), &never()).unwrap();
        untrained = out.curve[0].success_rate;
        best.push(out.curve[1..].iter().map(|p| p.success_rate).fold(0.0, f64::max));
    }
    best.sort_by(f64::total_cmp);
    eprintln!("task 1: random policy {random:.2}, untrained {untrained:.2}, best after training (per seed) {best:?}");
    assert!(best[1] >= random + 0.3, "median best {} vs random {random}", best[1]);
    assert!(best[1] >= untrained + 0.2, "median best {} vs untrained {untrained}", best[1]);
}

/// The `paper-si` task files under `tasks/paper-si/`, `tasks/paper-si-rotating/` and
/// `tasks/paper-si-obstacle/` (not built in) load, validate against their arm (no goal or
/// obstacle touches the initial arm), and run one decision of every action.
#[test]
fn the_paper_si_task_files_load_and_run() {
    let mut files = Vec::new();
    for sub in ["tasks/paper-si", "tasks/paper-si-rotating", "tasks/paper-si-obstacle"] {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join(sub);
        let before = files.len();
        files.extend(std::fs::read_dir(&dir).unwrap().map(|e| e.unwrap().path()));
        files.retain(|p| p.extension().is_some_and(|e| e == "toml"));
        assert!(files.len() > before, "no task files in {}", dir.display());
    }
    for path in files {
        let task = TaskSpec::load(&path).unwrap();
        assert_eq!(task.arm.preset, host_sim::arm::Preset::PaperSi, "{}", path.display());
        let env = Environment::new(task).unwrap();
        let start = env.model().initial_state();
        let mut ws = env.workspace();
        for action in 0..env.action_count() {
            env.step(&start, action, &mut ws).unwrap_or_else(|e| panic!("{}: action {action}: {e:#}", path.display()));
        }
    }
}

/// One greedy episode that cannot reach the goal, learned with each time-out treatment. As
/// terminal, the last transition is absorbing: the state reached at the time-out is never
/// offered to the learner, and the values along the miss are anchored at the rewards that
/// followed them (the start state near the sum of ten −1 rewards, shrunk toward the prior's
/// 0). Bootstrapped, the state reached at the time-out joins the dictionary with a value of
/// its own and only differences along the episode are learned, which leaves the start state
/// higher. The task setting reaches the run's settings, and the default is not
/// written out, so the settings of runs made before the option existed still compare equal.
#[test]
fn a_time_out_learned_as_terminal_anchors_the_values_of_a_miss() {
    let mut task = small_task(1);
    // Out of reach (the arm stretches to 1.3 rest lengths, this is 2.8), yet not so far out
    // that the task is refused as a mistake.
    task.goal.circle.x = 25.0;
    let env = Environment::new(task.clone()).unwrap();
    let tests = TestSet::generate(&env, &task.test_states).unwrap();
    let x0 = env.features(&env.model().initial_state());
    let decisions = task.episode.max_decisions();
    let learn_one_miss = |method: Method, timeout: TimeOut| {
        let mut settings = TrainSettings::from_task(&task, method, 1);
        settings.episodes = 1;
        settings.eval_every = 1;
        settings.epsilon0 = 0.0;
        settings.timeout = timeout;
        let out = train(&env, &tests, &settings, true, &mut (), &never()).unwrap();
        let log = &out.episodes[0];
        assert!(log.steps == decisions && !log.success, "{method:?}, {timeout:?}: the episode must run out of time");
        let mut model = ModelRef::parse(&out.model_f64).unwrap();
        let start_value =
            if method == Method::Sarsa { model.q_value(&x0, 0).unwrap() } else { model.value(&x0).unwrap() };
        (start_value, log.dictionary_size)
    };
    // GPSARSA likewise (ε₀ = 0: greedy on its own Q̂ as it learns).
    let (sarsa_terminal, sarsa_bootstrap) =
        (learn_one_miss(Method::Sarsa, TimeOut::Terminal).0, learn_one_miss(Method::Sarsa, TimeOut::Bootstrap).0);
    eprintln!(
        "GPSARSA Q̂(start, first action) after one miss: terminal {sarsa_terminal:.3}, bootstrap {sarsa_bootstrap:.3}"
    );
    assert!(
        sarsa_bootstrap > sarsa_terminal + 0.5,
        "GPSARSA: bootstrap {sarsa_bootstrap} vs terminal {sarsa_terminal}"
    );
    let (terminal, terminal_dictionary) = learn_one_miss(Method::Opi, TimeOut::Terminal);
    let (bootstrap, bootstrap_dictionary) = learn_one_miss(Method::Opi, TimeOut::Bootstrap);
    eprintln!(
        "V̂(start) after one miss: terminal {terminal:.3} ({terminal_dictionary} points), \
         bootstrap {bootstrap:.3} ({bootstrap_dictionary} points)"
    );
    assert_eq!(terminal_dictionary, decisions, "the states before each of the {decisions} decisions");
    assert_eq!(bootstrap_dictionary, decisions + 1, "and the state reached at the time-out");
    assert!(terminal < -0.5 * decisions as f64, "terminal time-out: V̂(start) = {terminal}");
    assert!(bootstrap > terminal + 0.5, "bootstrap {bootstrap} vs terminal {terminal}");

    assert_eq!(task_with_training("timeout = \"terminal\"").unwrap().training.timeout, TimeOut::Terminal);
    assert!(format!("{:#}", task_with_training("timeout = \"never\"").unwrap_err()).contains("never"));
    let settings = TrainSettings::from_task(&task_with_training("timeout = \"terminal\"").unwrap(), Method::Opi, 1);
    assert_eq!(settings.timeout, TimeOut::Terminal);
    assert_eq!(serde_json::to_value(&settings).unwrap()["timeout"], "terminal");
    let default = serde_json::to_value(TrainSettings::from_task(&task, Method::Opi, 1)).unwrap();
    assert!(default.get("timeout").is_none(), "the default is not written: {default}");
}

/// A task file's `noise` sets the GPTD noise model of every method; without it each method
/// keeps its own, and only a set one is written into the run's settings.
#[test]
fn a_task_file_sets_the_noise_model() {
    let monte_carlo = task_with_training("noise = \"monte-carlo\"").unwrap();
    for method in [Method::Opi, Method::ActorCritic, Method::Sarsa] {
        assert_eq!(TrainSettings::from_task(&monte_carlo, method, 1).noise, Noise::MonteCarlo, "{method:?}");
    }
    let deterministic = task_with_training("noise = \"deterministic\"").unwrap();
    assert_eq!(TrainSettings::from_task(&deterministic, Method::Sarsa, 1).noise, Noise::Deterministic);
    let task = TaskSpec::from_toml(TASK).unwrap();
    assert_eq!(TrainSettings::from_task(&task, Method::Opi, 1).noise, Noise::Deterministic);
    assert_eq!(TrainSettings::from_task(&task, Method::Sarsa, 1).noise, Noise::MonteCarlo);
    let round_trip = TaskSpec::from_toml(&toml::to_string(&monte_carlo).unwrap()).unwrap();
    assert_eq!(round_trip.training.noise, Some(Noise::MonteCarlo));
    assert!(!toml::to_string(&task).unwrap().contains("noise ="), "an absent noise model is not written");
    let err = format!("{:#}", task_with_training("noise = \"white\"").unwrap_err());
    assert!(err.contains("white"), "{err}");
}

/// `octo reproduce --task-dir` on a tiny copy of the test task (one seed, one episode, three
/// test states): the report names the regenerating command, each task's time-out
/// treatment, exploration bonus and noise model, and links the curves it wrote.
#[test]
fn reproduce_reports_a_task_directory() {
    let dir = tempfile::tempdir().unwrap();
    let tasks = dir.path().join("tasks");
    std::fs::create_dir_all(&tasks).unwrap();
    let tiny = TASK.replace("count = 20", "count = 3").replace("episodes = 12", "episodes = 1").replace(
        "capacity = 500",
        "capacity = 500\ntimeout = \"terminal\"\nvariance_bonus = 0.5\nnoise = \"monte-carlo\"",
    );
    std::fs::write(tasks.join("fixed-zero-g.toml"), tiny).unwrap();
    let out_dir = dir.path().join("report");
    let (tasks_arg, out_arg) = (tasks.to_str().unwrap(), out_dir.to_str().unwrap());
    let out = octo(&["reproduce", "--seeds", "1", "--task-dir", tasks_arg, "--out", out_arg, "--quiet"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let report = std::fs::read_to_string(out_dir.join("report.md")).unwrap();
    assert!(report.contains(&format!("--task-dir {tasks_arg} --out {out_arg}`")), "{report}");
    assert!(
        report.contains(
            "1 training episodes, evaluation every 4; time-outs learned as terminal; \
         exploration bonus β = 0.5 (r + V̂ + β·σ in training); Monte-Carlo GPTD noise for every method."
        ),
        "{report}"
    );
    // The learner's settings are the task file's, not a default's.
    assert!(
        report.contains(
            "Learner: polynomial kernel, amplitude 1; noise variance σ² = 0.1; ALD threshold ν = 0.01; \
             capacity 500; ε₀ = 0.3, N½ = 10."
        ),
        "{report}"
    );
    assert!(report.contains("![fixed-zero-g learning curves](curve-fixed-zero-g.svg)"), "{report}");
    assert!(out_dir.join("curve-fixed-zero-g.svg").is_file());
    require_complete(&out_dir.join("runs/fixed-zero-g-opi-seed1")).unwrap();

    // GPSARSA drops a task's bonus, so its report must not claim one.
    let sarsa_dir = dir.path().join("report-sarsa");
    let sarsa_arg = sarsa_dir.to_str().unwrap();
    let out = octo(&[
        "reproduce",
        "--seeds",
        "1",
        "--method",
        "sarsa",
        "--task-dir",
        tasks_arg,
        "--out",
        sarsa_arg,
        "--quiet",
    ]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let report = std::fs::read_to_string(sarsa_dir.join("report.md")).unwrap();
    assert!(!report.contains("exploration bonus"), "{report}");
    assert!(report.contains("time-outs learned as terminal; Monte-Carlo GPTD noise for every method."), "{report}");
    assert!(
        report
            .contains("Learner: polynomial state kernel (amplitude 1) times an action kernel of cross-correlation 0;"),
        "{report}"
    );
}

/// A temporary directory holding `tasks/fixed-zero-g.toml`, the test task with 3 test states
/// and 1 training episode: the directory, its task directory and the task's text.
fn tiny_task_dir() -> (tempfile::TempDir, PathBuf, String) {
    let dir = tempfile::tempdir().unwrap();
    let tasks = dir.path().join("tasks");
    std::fs::create_dir_all(&tasks).unwrap();
    let tiny = TASK.replace("count = 20", "count = 3").replace("episodes = 12", "episodes = 1");
    std::fs::write(tasks.join("fixed-zero-g.toml"), &tiny).unwrap();
    (dir, tasks, tiny)
}

/// `octo reproduce --reuse` takes finished runs of the same task and settings as they are
/// (a seed trained on its own by `octo train`, a seed of an earlier reproduce), names them in
/// the report, and still refuses a run made with other settings.
#[test]
fn reproduce_reuses_finished_runs_of_the_same_job() {
    let (dir, tasks, _) = tiny_task_dir();
    let task_file = tasks.join("fixed-zero-g.toml");
    let out_dir = dir.path().join("report");
    let runs = out_dir.join("runs");
    let (tasks_arg, out_arg, runs_arg) = (tasks.to_str().unwrap(), out_dir.to_str().unwrap(), runs.to_str().unwrap());
    let reproduce = |extra: &[&str]| {
        let mut args = vec!["reproduce", "--seeds", "2", "--task-dir", tasks_arg, "--out", out_arg, "--quiet"];
        args.extend_from_slice(extra);
        octo(&args)
    };
    let train = |seed: &str, extra: &[&str]| {
        let name = format!("fixed-zero-g-opi-seed{seed}");
        let mut args = vec!["train", "--task-file", task_file.to_str().unwrap(), "--seed", seed];
        args.extend_from_slice(&["--runs-dir", runs_arg, "--name", &name, "--quiet"]);
        args.extend_from_slice(extra);
        let out = octo(&args);
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    };
    train("2", &[]);
    let seed2 = runs.join("fixed-zero-g-opi-seed2");
    let trained = std::fs::read(seed2.join("summary.json")).unwrap();

    let out = reproduce(&["--reuse"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let report = std::fs::read_to_string(out_dir.join("report.md")).unwrap();
    assert!(report.contains("This command trained 1 run ("), "{report}");
    assert!(report.contains("s on this machine) and took 1 finished run as it was"), "{report}");
    assert!(report.contains("settings): fixed-zero-g-opi-seed2. Their wall"), "{report}");
    assert_eq!(std::fs::read(seed2.join("summary.json")).unwrap(), trained, "the reused run is left as it was");
    require_complete(&runs.join("fixed-zero-g-opi-seed1")).unwrap();

    let out = reproduce(&["--reuse"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let report = std::fs::read_to_string(out_dir.join("report.md")).unwrap();
    assert!(report.contains("This command trained no runs ("), "{report}");
    assert!(report.contains("and took the 2 finished runs as they were"), "{report}");
    assert!(report.contains(": fixed-zero-g-opi-seed1, fixed-zero-g-opi-seed2. Their wall"), "{report}");

    let out = reproduce(&[]);
    assert!(
        out.status.success(),
        "without --reuse every run is trained again: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let report = std::fs::read_to_string(out_dir.join("report.md")).unwrap();
    assert!(!report.contains("finished run"), "{report}");
    assert!(report.contains("Total wall time: "), "{report}");

    // A reused run is taken as it is, so it must be whole and its curve must parse, which is
    // checked before any work (the old report, of runs left as they were, stays).
    let seed1 = runs.join("fixed-zero-g-opi-seed1");
    let (curve, picture) =
        (std::fs::read(seed1.join("curve.csv")).unwrap(), std::fs::read(seed1.join("policy.svg")).unwrap());
    std::fs::write(seed1.join("curve.csv"), [&curve[..], b"garbage\n"].concat()).unwrap();
    assert_fails(&reproduce(&["--reuse"]), "run fixed-zero-g-opi-seed1: ");
    assert_fails(&reproduce(&["--reuse"]), "curve.csv line");
    assert!(out_dir.join("report.md").exists());
    std::fs::write(seed1.join("curve.csv"), &curve).unwrap();
    std::fs::write(seed1.join("INCOMPLETE"), "interrupted").unwrap();
    assert_fails(&reproduce(&["--reuse"]), "is an incomplete run");
    std::fs::remove_file(seed1.join("INCOMPLETE")).unwrap();
    std::fs::remove_file(seed1.join("policy.svg")).unwrap();
    assert_fails(&reproduce(&["--reuse"]), "policy.svg is missing or empty");
    std::fs::write(seed1.join("policy.svg"), picture).unwrap();
    assert!(reproduce(&["--reuse"]).status.success());

    train("2", &["--episodes", "2", "--force"]);
    assert_fails(&reproduce(&["--reuse"]), "settings.episodes differ");
}

/// A reproduce that fails half-way, after replacing the first task's run and curve, leaves
/// no report: the old one would pass for the report of the new curves. A task whose test
/// states cannot be made is refused before any task trains, so it replaces nothing.
#[test]
fn a_reproduce_that_fails_half_way_leaves_no_report() {
    let (dir, tasks, tiny) = tiny_task_dir();
    let out_dir = dir.path().join("report");
    let (tasks_arg, out_arg) = (tasks.to_str().unwrap(), out_dir.to_str().unwrap());
    let reproduce = |extra: &[&str]| {
        octo(&[&["reproduce", "--seeds", "1", "--task-dir", tasks_arg, "--out", out_arg, "--quiet"], extra].concat())
    };
    assert!(reproduce(&[]).status.success());
    assert!(out_dir.join("report.md").is_file());
    let first_run = out_dir.join("runs/fixed-zero-g-opi-seed1");
    let episodes_of_first_run = || read_summary(&first_run)["episodes"].as_u64().unwrap();
    std::fs::write(tasks.join("fixed-zero-g.toml"), tiny.replace("episodes = 1", "episodes = 2")).unwrap();
    // Task 2 (with a net weight: gravity above the water surface) whose random run cannot
    // give this many test states: found before task 1 trains again.
    let weighed = tiny.replace("gravity = 0.01", "gravity = 0.001\nsurface_level = -1000.0");
    assert_ne!(weighed, tiny);
    std::fs::write(tasks.join("fixed-gravity.toml"), weighed.replace("count = 3", "count = 100000")).unwrap();
    let refused = reproduce(&["--force"]);
    assert_fails(&refused, "task fixed-gravity: making the test states: the random run gave only");
    assert!(out_dir.join("report.md").is_file(), "nothing was replaced, so the old report stays");
    assert_eq!(episodes_of_first_run(), 1, "the first task's run was not replaced");
    // A failure half way: task 2 trains, but its curve cannot be written.
    std::fs::write(tasks.join("fixed-gravity.toml"), &weighed).unwrap();
    std::fs::create_dir(out_dir.join("curve-fixed-gravity.svg")).unwrap();
    assert_fails(&reproduce(&["--force"]), "curve-fixed-gravity.svg");
    assert!(!out_dir.join("report.md").exists(), "the old report is gone");
    assert_eq!(episodes_of_first_run(), 2, "the first task's run was replaced");
}

/// `--kernel-length-scale` trains with a Gaussian kernel: the frozen models carry it, `octo
/// eval` accepts them from the run directory and refuses them where the polynomial is
/// expected, and a length scale that is not positive is refused before any work.
#[test]
fn a_gaussian_kernel_run_freezes_and_evaluates_with_its_kernel() {
    let scratch = CliScratch::new();
    let p = |f: &str| scratch.path(f);
    let (runs, task_file) = (scratch.runs.clone(), scratch.task_file.clone());
    let train = |extra: &[&str]| scratch.train_briefly(extra);
    for bad in ["0", "-1", "NaN", "inf"] {
        assert_fails(&train(&[&format!("--kernel-length-scale={bad}"), "--name", "bad"]), "length scale");
    }
    std::fs::write(p("bad.toml"), TASK.replace("capacity = 500", "capacity = 500\nkernel_length_scale = -1.0"))
        .unwrap();
    assert_fails(&octo(&["train", "--task-file", &p("bad.toml"), "--runs-dir", &runs, "--quiet"]), "length scale");
    assert!(!Path::new(&runs).exists() || interrupted_runs(Path::new(&runs)).is_empty());

    let out = train(&["--kernel-length-scale", "0.5", "--name", "g"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let summary = read_summary(format!("{runs}/g"));
    assert_eq!(summary["settings"]["kernel_length_scale"], 0.5);
    assert!(summary["final_dictionary_size"].as_u64().unwrap() > 0, "the run learned something: {summary}");
    let model = format!("{runs}/g/model.gptd");
    let header = octo(&["inspect", &model]);
    assert!(header.status.success(), "{}", String::from_utf8_lossy(&header.stderr));
    let printed = String::from_utf8_lossy(&header.stdout);
    assert!(printed.contains("exp(−‖x−y‖²/(2·0.5²))"), "{printed}");
    let out = octo(&["eval", &model]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    std::fs::copy(&model, p("loose.gptd")).unwrap();
    assert_fails(&octo(&["eval", &p("loose.gptd"), "--task-file", &task_file]), "kernel");

    let polynomial = train(&["--name", "p"]);
    assert!(polynomial.status.success(), "{}", String::from_utf8_lossy(&polynomial.stderr));
    let summary = read_summary(format!("{runs}/p"));
    assert!(summary["settings"].get("kernel_length_scale").is_none(), "the default is not written: {summary}");

    // The firmware's learning stream is for the polynomial: a Gaussian run is refused before
    // anything is written.
    let sarsa = train(&["--name", "s", "--method", "sarsa"]);
    assert!(sarsa.status.success(), "{}", String::from_utf8_lossy(&sarsa.stderr));
    let (g, s, out) = (format!("{runs}/g"), format!("{runs}/s"), p("firmware-data"));
    let p_run = format!("{runs}/p");
    let refused_with = |opi_run: &str, extra: &[&str], needle: &str| {
        let args = [&["firmware-data", "--opi-run", opi_run, "--sarsa-run", &s, "--out", &out][..], extra].concat();
        assert_fails(&octo(&args), needle);
        assert!(!Path::new(&out).exists(), "nothing written");
    };
    refused_with(&g, &[], "on-chip learning stream");
    // The GPSARSA run given as the OPI run: named by its flag.
    refused_with(&s, &[], "--opi-run: ");
    refused_with(&s, &[], "is a state-action model; expected a state-value model");
    // A run that is not there is named as missing, with the flag and how to make it.
    refused_with(&p("no-such-run"), &[], "--opi-run: there is no run directory");
    let missing_sarsa = ["firmware-data", "--opi-run", &p_run, "--sarsa-run", &p("no-such-run"), "--out", &out];
    assert_fails(&octo(&missing_sarsa), "--sarsa-run: there is no run directory");
    assert_fails(&octo(&missing_sarsa), "train it with `octo train --method sarsa --runs-dir ");
    assert_fails(&octo(&missing_sarsa), " --name no-such-run`");
    assert!(!Path::new(&out).exists(), "nothing written");
    // The stream length is checked by the parser (usage error, exit 2) before anything is read.
    let zero =
        octo(&["firmware-data", "--opi-run", &p_run, "--sarsa-run", &s, "--out", &out, "--stream-episodes", "0"]);
    assert_eq!(zero.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&zero.stderr).contains("0 is not in 1..=100"));
    assert!(!Path::new(&out).exists(), "nothing written");
    // An --out that is a file is named as such before anything is read.
    std::fs::write(&out, b"a file").unwrap();
    assert_fails(
        &octo(&["firmware-data", "--opi-run", &p_run, "--sarsa-run", &s, "--out", &out]),
        "is not a directory",
    );
    assert_eq!(std::fs::read(&out).unwrap(), b"a file");
    std::fs::remove_file(&out).unwrap();
    let refused = |needle: &str| refused_with(&p_run, &[], needle);
    // The shipped f32 models are copied as they are, so each is validated whole first: a
    // truncated or corrupted one is refused before anything is written.
    let shipped = format!("{p_run}/model.gptd");
    let intact = std::fs::read(&shipped).unwrap();
    let mut flipped = intact.clone();
    flipped[intact.len() / 2] ^= 0x01;
    for damaged in [&intact[..intact.len() - 1], &flipped[..]] {
        std::fs::write(&shipped, damaged).unwrap();
        refused("model.gptd is not a valid model");
    }
    std::fs::write(&shipped, &intact).unwrap();
    let move_goal = |run: &str| {
        let path = format!("{run}/task.toml");
        let mut task = TaskSpec::load(Path::new(&path)).unwrap();
        task.goal.circle.x += 0.5;
        std::fs::write(&path, toml::to_string(&task).unwrap()).unwrap();
    };
    // One run's task file edited: the two disagree, and the message says where.
    move_goal(&s);
    refused("different task definitions (task.goal differ)");
    // Both edited alike: they agree with each other but not with what the models record.
    move_goal(&p_run);
    refused("trained on another task than its run's task.toml");
}

/// `octo firmware-data` on two finished runs: the shipped models are the runs' own bytes,
/// each successor is terminal exactly when its reward is a terminal one (the scratch task has
/// no energy penalty, so a running step pays exactly the step reward), the host's lookahead decisions are the f64
/// model's greedy choices on that table, and the learning stream decodes.
#[test]
fn firmware_data_writes_what_its_runs_hold() {
    use host_sim::firmware_data::{read_decisions, read_transitions};
    const D: usize = 88;
    let scratch = CliScratch::new();
    let train = |extra: &[&str]| scratch.train_briefly(extra);
    for (name, method) in [("p", "opi"), ("s", "sarsa")] {
        let out = train(&["--name", name, "--method", method]);
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    }
    let (opi_run, sarsa_run) = (&format!("{}/p", scratch.runs), &format!("{}/s", scratch.runs));
    let out = &scratch.path("firmware-data");
    let made = octo(&["firmware-data", "--opi-run", opi_run, "--sarsa-run", sarsa_run, "--out", out]);
    assert!(made.status.success(), "{}", String::from_utf8_lossy(&made.stderr));
    let bytes = |path: String| std::fs::read(path).unwrap();
    assert!(bytes(format!("{out}/model-opi.gptd")) == bytes(format!("{opi_run}/model.gptd")));
    assert!(bytes(format!("{out}/model-sarsa.gptd")) == bytes(format!("{sarsa_run}/model.gptd")));
    let decisions = read_decisions::<D>(&Path::new(out).join("decisions.bin")).unwrap();
    assert_eq!(decisions.cases.len(), 3, "one case per test state of the run");
    let f64_bytes = bytes(format!("{opi_run}/model-f64.gptd"));
    let value_model = FrozenModel::<f64, D>::parse(&f64_bytes).unwrap();
    assert_eq!(decisions.discount, value_model.header().discount as f32);
    let gamma = f64::from(decisions.discount);
    let rewards = TaskSpec::load(&Path::new(opi_run).join("task.toml")).unwrap().rewards;
    assert_eq!(rewards.energy_penalty, 0.0, "a running step pays exactly rewards.step");
    let mut terminal = 0;
    for (case, expected) in decisions.cases.iter().zip(&decisions.expectations) {
        let mut scores = Vec::new();
        for outcome in &case.outcomes {
            let reward = f64::from(outcome.reward);
            assert_eq!(outcome.next.is_none(), reward != rewards.step as f32 as f64, "reward {reward}");
            terminal += usize::from(outcome.next.is_none());
            let future = outcome.next.map_or(0.0, |x| gamma * value_model.value(&x.map(f64::from)).unwrap());
            scores.push(reward + future);
        }
        let best = scores.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let greedy = scores.iter().position(|&s| s == best).unwrap();
        assert_eq!(expected.opi.action as usize, greedy, "scores {scores:?}");
        assert!((f64::from(expected.opi.best) - best).abs() <= 1e-6 * (1.0 + best.abs()), "scores {scores:?}");
    }
    assert!(terminal < 3 * decisions.cases[0].outcomes.len(), "not every successor ends the episode");
    let stream = read_transitions::<D>(&Path::new(out).join("transitions.bin")).unwrap();
    assert!(stream.records.len() > 2, "{} records", stream.records.len());
}

/// The exploration bonus r + V̂(x′) + β·σ(x′) changes what training explores, not how it is
/// evaluated: with ε₀ = 0, one episode with a large β takes other actions than without one
/// (at the first decision V̂ ≡ 0 everywhere, so without a bonus the choice is the first
/// action on an exact tie, with one the successors' uncertainties decide; the score itself is
/// checked in `train::tests::the_exploration_score_adds_the_bonus_to_running_successors_only`), and the run's last
/// curve point is what its frozen, mean-only model scores on the test states. Bad values are
/// refused; GPSARSA drops a task's bonus and refuses an explicit one; 0 is not written into a
/// run's settings, so older runs still compare equal.
#[test]
fn an_exploration_bonus_steers_training_toward_uncertain_successors() {
    let (env, tests) = setup(3);
    let episode = |bonus: f64| {
        let mut settings = TrainSettings::from_task(env.task(), Method::Opi, 1);
        settings.episodes = 1;
        settings.epsilon0 = 0.0;
        settings.variance_bonus = bonus;
        train(&env, &tests, &settings, true, &mut (), &never()).unwrap()
    };
    let (plain, optimistic) = (episode(0.0), episode(100.0));
    assert_ne!(plain.episodes[0].actions, optimistic.episodes[0].actions, "the bonus must change the actions taken");
    let frozen = Controller::new(ModelRef::parse(&optimistic.model_f64).unwrap(), &env).unwrap();
    let last = optimistic.curve.last().unwrap();
    let fresh = evaluate(&env, &frozen, &tests).unwrap();
    assert_eq!(
        (last.success_rate, last.mean_time_to_goal_s),
        (fresh.success_rate, fresh.mean_time_to_goal_s),
        "the curve scores the frozen model's greedy policy, without the bonus"
    );

    let mut settings = TrainSettings::from_task(env.task(), Method::Opi, 1);
    assert!(serde_json::to_value(&settings).unwrap().get("variance_bonus").is_none(), "0 is not written");
    settings.variance_bonus = 0.5;
    assert_eq!(serde_json::to_value(&settings).unwrap()["variance_bonus"], 0.5);
    for bad in [-1.0, f64::NAN, f64::INFINITY] {
        settings.variance_bonus = bad;
        assert!(format!("{:#}", settings.validate().unwrap_err()).contains("variance bonus"), "β = {bad}");
    }
    let task = task_with_training("variance_bonus = 0.25").unwrap();
    assert_eq!(TrainSettings::from_task(&task, Method::Opi, 1).variance_bonus, 0.25);
    let mut sarsa = TrainSettings::from_task(&task, Method::Sarsa, 1);
    assert_eq!(sarsa.variance_bonus, 0.0, "GPSARSA drops the task's bonus");
    sarsa.validate().unwrap();
    sarsa.variance_bonus = 0.5;
    assert!(format!("{:#}", sarsa.validate().unwrap_err()).contains("not to sarsa"));
}

/// A task's fingerprint is pinned: it is what every frozen model records, so a change to the
/// task format, to serde_json's output or to the CRC would refuse every model made before
/// it. The shipped firmware models record the built-in `fixed-zero-g`'s. Equal problems
/// have equal fingerprints (−0 is 0; the name, description, test-state protocol and
/// training defaults are not part of the problem), and a moved goal changes it.
#[test]
fn task_fingerprints_are_pinned_and_cover_the_problem_only() {
    let pinned = [
        ("fixed-zero-g", 0x1192_7b80_6795_800f_u64),
        ("fixed-gravity", 0x8570_8178_0d54_fd79),
        ("rotating-gravity", 0x9e1a_f43b_1325_1692),
        ("rotating-obstacle", 0x8fcd_f46a_a6c2_aa4f),
    ];
    for (name, fingerprint) in pinned {
        let found = TaskSpec::builtin(name).unwrap().fingerprint().unwrap();
        assert_eq!(found, fingerprint, "task `{name}`: {found:016x}");
    }
    let firmware_data = Path::new(env!("CARGO_MANIFEST_DIR")).join("firmware/data");
    for file in ["model-opi.gptd", "model-sarsa.gptd"] {
        let bytes = std::fs::read(firmware_data.join(file)).unwrap();
        let header = gptd_core::ModelHeader::parse(&bytes).unwrap();
        assert_eq!(header.task_fingerprint, Some(pinned[0].1), "{file}");
    }
    let base = small_task(3);
    let fingerprint = |edit: &dyn Fn(&mut TaskSpec)| {
        let mut task = base.clone();
        edit(&mut task);
        task.fingerprint().unwrap()
    };
    let same = fingerprint(&|_| {});
    assert_eq!(fingerprint(&|t| t.rewards.energy_penalty = -0.0), same, "-0 is 0");
    assert_eq!(
        fingerprint(&|t| {
            t.name = "renamed".into();
            t.description = "another description".into();
            t.test_states.count += 7;
            t.test_states.seed += 1;
            t.training.episodes += 3;
            t.training.noise_variance *= 2.0;
        }),
        same,
        "name, description, test states and training defaults are not the problem"
    );
    assert_ne!(fingerprint(&|t| t.goal.circle.x += 0.5), same);
    assert_ne!(fingerprint(&|t| t.features.velocity_scale *= 2.0), same);
    assert_ne!(fingerprint(&|t| t.episode.duration *= 2.0), same);
}

/// The paired actor-critic's swap rule: with the episode bounds out of the way (at least 1,
/// at most 100), the critic's mean posterior variance relative to the prior decides. A lower
/// threshold needs a better-learned critic, so fewer of the eight one-episode phases swap
/// (measured 0, 3 and 8 swaps at 0.05, 0.2 and 0.4).
#[test]
fn the_critics_relative_variance_decides_the_swap() {
    let (task, env, tests) = builtin_task_one(3);
    let swaps = |ratio: f64| {
        let mut settings = TrainSettings::from_task(&task, Method::ActorCritic, 1);
        (settings.episodes, settings.eval_every, settings.swap_min_episodes, settings.swap_max_episodes) =
            (8, 8, 1, 100);
        settings.swap_variance_ratio = ratio;
        train(&env, &tests, &settings, true, &mut (), &never()).unwrap().swaps
    };
    let counts = [swaps(0.05), swaps(0.2), swaps(0.4)];
    assert!(counts[0] < counts[1] && counts[1] < counts[2], "{counts:?}");
    assert_eq!((counts[0], counts[2]), (0, 8), "{counts:?}");
}
