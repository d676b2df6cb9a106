//! An `f32` learner whose dictionary is ill-conditioned loses the positive definiteness of S̃
//! to rounding; the learner must then say so (`PrecisionLoss`) instead of returning values
//! outside [0, k(x,x)]: a query refuses its own answer, and a learning step that finds S̃
//! broken changes nothing and latches the learner. The same stream in `f64`, and a
//! well-conditioned one in `f32`, must not trip the screen.
//!
//! The stream: random walks of step 0.05 in [−1, 1]⁴ under the paper's kernel (xᵀy + 1)³
//! with σ² = 0.1, the core README's settings. With ν = 10⁻³ (about 10⁻⁴ of k(x,x)) the
//! Cholesky pivots span a ratio of about 5·10⁻³; with ν = 0.1 the dictionary stays small
//! and well-conditioned.

mod common;

use common::VecStorage;
use gptd_core::{
    ActionKernel, FreezeError, FreezeOptions, FrozenModel, GpSarsa, LearnError, Learner, LearnerConfig, Next, NextPair,
    NoiseModel, Polynomial, PredictError, Real, ScalarKind,
};

const D: usize = 4;

#[derive(Debug, Default)]
struct Tally {
    steps: usize,
    precision_losses: usize,
    other_errors: usize,
    /// Posterior queries answered (the rest failed).
    answered: usize,
    /// Learning steps taken when a learning step first reported the loss and latched the
    /// learner (None: never).
    latched_after_steps: Option<usize>,
    /// Smallest over largest Cholesky pivot of the final dictionary.
    pivot_ratio: f64,
}

type TestLearner<T> = Learner<T, Polynomial<T>, VecStorage<T, D>, D>;
/// Per probe, the posterior (mean, variance) or `None` for a refused query.
type Answers = Vec<Option<(f64, f64)>>;

fn replay<T: Real>(noise: NoiseModel, nu: f64, episodes: usize) -> (Tally, Answers, TestLearner<T>) {
    let config =
        LearnerConfig { discount: T::ONE, noise_variance: T::from_f64(0.1), ald_threshold: T::from_f64(nu), noise };
    let mut learner: TestLearner<T> = Learner::new(Polynomial::paper(), config, VecStorage::new(60));
    let mut tally = Tally::default();
    let count = |r: Result<_, LearnError>, tally: &mut Tally| match r {
        Ok(_) => {}
        Err(LearnError::PrecisionLoss) => tally.precision_losses += 1,
        Err(_) => tally.other_errors += 1,
    };
    let cast = |x: &[f64; D]| x.map(T::from_f64);
    for e in common::random_episodes::<D>(11, episodes, 30, 0.05) {
        let started = learner.start_episode(&cast(&e.states[0]));
        let ok = started.is_ok();
        count(started.map(|_| ()), &mut tally);
        if !ok {
            continue;
        }
        for t in 0..e.transitions() {
            let reward = T::from_f64(e.rewards[t]);
            let before = snapshot(&learner);
            let next = match e.states.get(t + 1) {
                Some(x) => learner.observe(reward, Next::State(&cast(x))),
                None => learner.observe(reward, Next::Terminal),
            };
            tally.steps += 1;
            if next == Err(LearnError::PrecisionLoss) {
                assert_eq!(snapshot(&learner), before, "a refused step changes nothing");
            }
            count(next.map(|_| ()), &mut tally);
            if learner.precision_lost() && tally.latched_after_steps.is_none() {
                tally.latched_after_steps = Some(tally.steps);
            }
        }
        learner.end_episode();
    }
    let pivots: Vec<f64> = (0..learner.len()).map(|i| learner.cholesky_entry(i, i).unwrap().to_f64()).collect();
    tally.pivot_ratio =
        pivots.iter().copied().fold(f64::INFINITY, f64::min) / pivots.iter().copied().fold(0.0, f64::max);
    let answers = common::uniform_points::<D>(3, 100, 1.0)
        .iter()
        .map(|x| match learner.posterior(&cast(x)) {
            Ok(p) => {
                tally.answered += 1;
                let k = (x.iter().map(|v| v * v).sum::<f64>() + 1.0).powi(3);
                let v = p.variance.to_f64();
                assert!((0.0..=k * (1.0 + gptd_core::learner::VARIANCE_SLACK)).contains(&v), "variance {v}, prior {k}");
                Some((p.mean.to_f64(), v))
            }
            Err(e) => {
                count(Err(e), &mut tally);
                None
            }
        })
        .collect();
    (tally, answers, learner)
}

/// The dictionary, its posterior means and covariance, and the counters.
fn snapshot<T: Real>(l: &TestLearner<T>) -> (usize, Vec<f64>, Vec<f64>, gptd_core::LearnerStats) {
    let m = l.len();
    let means = (0..m).map(|i| l.dictionary_mean(i).unwrap().to_f64()).collect();
    let covariance = (0..m)
        .flat_map(|i| (0..=i).map(move |j| (i, j)))
        .map(|(i, j)| l.dictionary_covariance(i, j).unwrap().to_f64())
        .collect();
    (m, means, covariance, l.stats())
}

/// The largest |V̂_f32 − V̂_f64| / (1 + |V̂_f64|) over the queries both answered.
fn worst_mean_error(a: &[Option<(f64, f64)>], b: &[Option<(f64, f64)>]) -> f64 {
    a.iter()
        .zip(b)
        .filter_map(|(a, b)| Some((a.as_ref()?.0, b.as_ref()?.0)))
        .map(|(ma, mb)| (ma - mb).abs() / (1.0 + mb.abs()))
        .fold(0.0, f64::max)
}

#[test]
fn ill_conditioned_f32_learning_reports_precision_loss() {
    let x = [0.1f32, 0.2, 0.0, 0.0];
    let options = FreezeOptions { scalar: ScalarKind::F32, include_variance: true, task_fingerprint: None };
    for noise in [NoiseModel::Deterministic, NoiseModel::MonteCarlo] {
        for episodes in [5, 40] {
            let (f32_tally, a, mut broken) = replay::<f32>(noise, 1e-3, episodes);
            let (f64_tally, b, healthy) = replay::<f64>(noise, 1e-3, episodes);
            eprintln!("{noise:?}, {episodes} episodes, nu = 1e-3: f32 {f32_tally:?}, f64 {f64_tally:?}");
            // The rounding guards (innovation floor, clamped diagonal, growth floor) count
            // what they catch: none in f64, some in f32 before the breakdown is reported.
            let guards = broken.stats().guard_activations;
            eprintln!("  f32 guard activations {guards}");
            assert_eq!(healthy.stats().guard_activations, 0, "{noise:?}: no guard fires in f64");
            if (noise, episodes) == (NoiseModel::Deterministic, 40) {
                assert!(
                    guards > 0,
                    "the guards catch this stream's f32 rounding (3 activations measured), but none was counted"
                );
            }
            // The screen sees variances only: what it lets through can still be far off.
            eprintln!("  worst relative mean error of the answered f32 queries: {:.2e}", worst_mean_error(&a, &b));
            assert!(f32_tally.precision_losses > 0, "{noise:?}, {episodes} episodes: f32 breakdown not reported");
            assert_eq!(f32_tally.other_errors, 0);
            assert_eq!((f64_tally.precision_losses, f64_tally.other_errors), (0, 0), "{noise:?}: f64 must not trip");
            assert_eq!(f64_tally.answered, 100);
            assert!(!healthy.precision_lost());
            let (mut bytes, mut scratch) = (vec![0u8; 1 << 16], vec![0.0f64; 64]);
            if !broken.precision_lost() {
                // Only queries have seen it: the model still freezes, and the frozen model's
                // variance queries apply the same screen.
                let written = broken.freeze_into(options, &mut bytes, &mut scratch).unwrap();
                let model = FrozenModel::<f32, D>::parse(&bytes[..written]).unwrap();
                let mut buffer = vec![0.0f32; 64];
                let refused = common::uniform_points::<D>(3, 100, 1.0)
                    .iter()
                    .filter(|p| model.variance(&p.map(|v| v as f32), &mut buffer) == Err(PredictError::PrecisionLoss))
                    .count();
                eprintln!("  not latched; frozen, {refused} of 100 variance queries refused");
                assert!(refused > 0);
                continue;
            }
            // A learning step found S̃ broken: the learner refuses everything until reset.
            assert_eq!(broken.posterior(&x), Err(LearnError::PrecisionLoss));
            assert_eq!(broken.value(&x), Err(LearnError::PrecisionLoss));
            assert_eq!(broken.value_by_weights(&x), Err(LearnError::PrecisionLoss));
            assert_eq!(broken.weights().err(), Some(LearnError::PrecisionLoss));
            assert_eq!(broken.start_episode(&x), Err(LearnError::PrecisionLoss));
            assert_eq!(broken.freeze_into(options, &mut bytes, &mut scratch), Err(FreezeError::PrecisionLoss));
            broken.reset();
            assert!(!broken.precision_lost());
            broken.start_episode(&x).unwrap();
            broken.observe(10.0, Next::Terminal).unwrap();
            assert!(broken.posterior(&x).is_ok());
        }
    }
    // Both kinds are exercised: the 5-episode streams only by queries, the 40-episode ones
    // by a learning step.
    assert!(!replay::<f32>(NoiseModel::Deterministic, 1e-3, 5).2.precision_lost());
    assert!(replay::<f32>(NoiseModel::Deterministic, 1e-3, 40).0.latched_after_steps.is_some());
}

#[test]
fn well_conditioned_f32_learning_does_not_trip_the_screen() {
    for noise in [NoiseModel::Deterministic, NoiseModel::MonteCarlo] {
        let (f32_tally, a, _) = replay::<f32>(noise, 0.1, 400);
        let (_, b, _) = replay::<f64>(noise, 0.1, 400);
        eprintln!("{noise:?}, 400 episodes, nu = 0.1: f32 {f32_tally:?}");
        assert_eq!((f32_tally.precision_losses, f32_tally.other_errors, f32_tally.answered), (0, 0, 100));
        let worst = worst_mean_error(&a, &b);
        eprintln!("  worst relative mean error against f64: {worst:.2e}");
        assert!(worst < 0.1, "{noise:?}: f32 mean off by {worst:.2e}");
    }
}

/// GPSARSA learns through the same learner, so it shares the screen and the latch: on the
/// ill-conditioned stream in f32, taking one action throughout (so that its pairs are as
/// ill-conditioned as the states; different actions decorrelate them), a learning step
/// latches it, and every step, query and freeze then refuses until reset.
#[test]
fn gpsarsa_shares_the_latch() {
    let config =
        LearnerConfig { discount: 1.0f32, noise_variance: 0.1, ald_threshold: 1e-3, noise: NoiseModel::MonteCarlo };
    let mut q =
        GpSarsa::new(Polynomial::paper(), ActionKernel { cross: 0.5 }, 3, config, VecStorage::<f32, D>::new(60));
    let cast = |x: &[f64; D]| x.map(|v| v as f32);
    let mut steps = 0;
    'stream: for e in common::random_episodes::<D>(11, 40, 30, 0.05) {
        if q.start_episode(&cast(&e.states[0]), 0).is_err() {
            break;
        }
        for t in 0..e.transitions() {
            let reward = e.rewards[t] as f32;
            let next = match e.states.get(t + 1) {
                Some(x) => q.observe(reward, NextPair::Pair(&cast(x), 0)),
                None => q.observe(reward, NextPair::Terminal),
            };
            steps += 1;
            if q.learner().precision_lost() {
                assert_eq!(next, Err(LearnError::PrecisionLoss));
                break 'stream;
            }
        }
        q.end_episode();
    }
    assert!(q.learner().precision_lost(), "no learning step reported the loss in {steps} steps");
    eprintln!("GPSARSA latched at learning step {steps}");
    let x = [0.1f32, 0.2, 0.0, 0.0];
    assert_eq!(q.posterior(&x, 1), Err(LearnError::PrecisionLoss));
    assert_eq!(q.q_value(&x, 1), Err(LearnError::PrecisionLoss));
    assert_eq!(q.q_value_by_weights(&x, 1), Err(LearnError::PrecisionLoss));
    assert_eq!(q.start_episode(&x, 0), Err(LearnError::PrecisionLoss));
    let options = FreezeOptions { scalar: ScalarKind::F32, include_variance: false, task_fingerprint: None };
    let (mut bytes, mut scratch) = (vec![0u8; 1 << 16], vec![0.0f64; 64]);
    assert_eq!(q.freeze_into(options, &mut bytes, &mut scratch), Err(FreezeError::PrecisionLoss));
    q.reset();
    assert!(!q.learner().precision_lost());
    q.start_episode(&x, 0).unwrap();
}
