//! End-to-end checks of the main job on a small budget: determinism, frozen-model fidelity,
//! learning beyond chance, interruption handling and thread-count independence.

use std::sync::atomic::{AtomicBool, Ordering};

use host_sim::controller::{Controller, ModelRef};
use host_sim::env::{Environment, Outcome};
use host_sim::eval::{TestSet, evaluate};
use host_sim::pipeline::{TrainJob, execute};
use host_sim::run::{INCOMPLETE_FILE, interrupted_runs, require_complete};
use host_sim::task::TaskSpec;
use host_sim::train::{CurvePoint, Method, Progress, TrainSettings, train};
use rand_core::{Rng, SeedableRng};
use rand_xoshiro::Xoshiro256PlusPlus;

/// Task 1 with a small evaluation budget.
fn small_task(test_states: usize) -> TaskSpec {
    let mut task = TaskSpec::builtin("fixed-zero-g").unwrap();
    task.test_states.count = test_states;
    task
}

fn job(root: &std::path::Path, name: &str, episodes: usize, method: Method) -> TrainJob {
    let task = small_task(12);
    let mut settings = TrainSettings::from_task(&task, method, 7);
    settings.episodes = episodes;
    settings.eval_every = 1;
    TrainJob { task, settings, runs_root: root.to_path_buf(), name: name.into(), reproducible: true }
}

#[test]
fn the_same_seed_gives_byte_identical_runs() {
    let root = tempfile::tempdir().unwrap();
    let never = AtomicBool::new(false);
    let (a, sa) = execute(&job(root.path(), "a", 4, Method::Opi), &mut (), &never).unwrap();
    let (b, sb) = execute(&job(root.path(), "b", 4, Method::Opi), &mut (), &never).unwrap();
    for file in ["curve.csv", "episodes.csv", "model.gptd", "model-f64.gptd", "test-states.json", "policy.svg"] {
        let (x, y) = (std::fs::read(a.join(file)).unwrap(), std::fs::read(b.join(file)).unwrap());
        assert!(x == y, "{file} differs between two runs with the same seed");
    }
    assert_eq!(sa.final_success_rate, sb.final_success_rate);
    let curve = std::fs::read_to_string(a.join("curve.csv")).unwrap();
    assert_eq!(curve.lines().count(), 1 + 4, "one curve point per episode");
    require_complete(&a).unwrap();
    // A different seed explores differently.
    let mut other = job(root.path(), "c", 4, Method::Opi);
    other.settings.seed = 8;
    let (c, _) = execute(&other, &mut (), &never).unwrap();
    assert_ne!(std::fs::read(a.join("episodes.csv")).unwrap(), std::fs::read(c.join("episodes.csv")).unwrap());
}

/// The f32 model written to disk, read back by gptd-core, must decide as the live f64
/// learner does on every test state (near-ties excepted).
#[test]
fn the_frozen_model_decides_like_the_learner() {
    for method in [Method::Opi, Method::Sarsa] {
        let task = small_task(20);
        let env = Environment::new(task.clone()).unwrap();
        let tests = TestSet::generate(&env, &task.test_states).unwrap();
        let mut settings = TrainSettings::from_task(&task, method, 3);
        settings.episodes = 5;
        settings.eval_every = 5;
        let out = train(&env, &tests, &settings, true, &mut (), &AtomicBool::new(false)).unwrap();
        let bytes = out.model_f32.clone();
        let controller = Controller::new(ModelRef::parse(&bytes).unwrap(), &env).unwrap();
        let mut ws = env.workspace();
        let mut compared = 0;
        for (s, &(learner_action, margin)) in tests.states.iter().zip(&out.learner_decisions) {
            let d = controller.decide(&env, s, &mut ws).unwrap();
            if d.choice.action != learner_action {
                assert!(
                    margin < 1e-3,
                    "{method:?}: frozen model chose {} , learner {learner_action} with margin {margin}",
                    d.choice.action
                );
            } else {
                compared += 1;
            }
        }
        assert!(compared >= tests.states.len() - 1, "{method:?}: only {compared} decisions agree");
    }
}

fn random_policy_success(env: &Environment, tests: &TestSet, seed: u64) -> f64 {
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(seed);
    let mut ws = env.workspace();
    let mut wins = 0;
    for s in &tests.states {
        let mut state = s.clone();
        for _ in 0..env.task().episode.max_decisions() {
            let a = rng.next_u32() as usize % env.action_count();
            let t = env.step(&state, a, &mut ws).unwrap();
            match t.outcome {
                Outcome::Running => state = t.state,
                Outcome::Goal { .. } => {
                    wins += 1;
                    break;
                }
                _ => break,
            }
        }
    }
    wins as f64 / tests.states.len() as f64
}

/// A short training run must beat a uniformly random policy by a wide margin.
#[test]
fn short_training_learns_task_one() {
    let task = small_task(30);
    let env = Environment::new(task.clone()).unwrap();
    let tests = TestSet::generate(&env, &task.test_states).unwrap();
    let random = (0..3).map(|s| random_policy_success(&env, &tests, s)).sum::<f64>() / 3.0;
    let mut settings = TrainSettings::from_task(&task, Method::Opi, 1);
    settings.episodes = 12;
    settings.eval_every = 4;
    let out = train(&env, &tests, &settings, true, &mut (), &AtomicBool::new(false)).unwrap();
    let learned = out.final_evaluation.success_rate;
    eprintln!("random policy {random:.2}, trained {learned:.2}");
    assert!(learned >= 0.9, "12 episodes should nearly solve task 1, got {learned}");
    assert!(learned >= random + 0.3, "trained {learned} vs random {random}");
}

struct StopAfter(usize, &'static AtomicBool);

impl Progress for StopAfter {
    fn episode(&mut self, done: usize, _: usize, _: Option<&CurvePoint>) {
        if done >= self.0 {
            self.1.store(true, Ordering::SeqCst);
        }
    }
}

#[test]
fn an_interrupted_run_never_looks_complete() {
    static CANCEL: AtomicBool = AtomicBool::new(false);
    let root = tempfile::tempdir().unwrap();
    let j = job(root.path(), "cut", 6, Method::Opi);
    let err = execute(&j, &mut StopAfter(2, &CANCEL), &CANCEL).unwrap_err();
    assert!(format!("{err:#}").contains("interrupted after 2 episodes"), "{err:#}");
    assert!(!root.path().join("cut").exists(), "no run directory may appear under the final name");
    let partial = interrupted_runs(root.path());
    assert_eq!(partial.len(), 1);
    assert!(partial[0].join(INCOMPLETE_FILE).exists());
    assert!(!partial[0].join("summary.json").exists());
    assert!(require_complete(&partial[0]).is_err());
}

#[test]
fn evaluation_is_independent_of_the_thread_count() {
    let task = small_task(16);
    let env = Environment::new(task.clone()).unwrap();
    let tests = TestSet::generate(&env, &task.test_states).unwrap();
    let mut settings = TrainSettings::from_task(&task, Method::Opi, 5);
    settings.episodes = 2;
    let out = train(&env, &tests, &settings, true, &mut (), &AtomicBool::new(false)).unwrap();
    let controller = Controller::new(ModelRef::parse(&out.model_f64).unwrap(), &env).unwrap();
    let run = |threads| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap()
            .install(|| evaluate(&env, &controller, &tests).unwrap())
    };
    assert_eq!(run(1), run(3));
}
