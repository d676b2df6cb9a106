//! The numerical guards and the precision-loss latch: each refuses (or counts) what the docs
//! say, reached through inputs at the edge of `f32`'s range or, where only a broken model
//! trips a guard, through storage that overwrites one buffer entry
//! ([`common::tampered::TamperedStorage`]).

mod common;

use common::tampered::{Edit, Tamper, TamperedStorage};
use common::{VecStorage, uniform_points};
use gptd_core::{Admission, Gaussian, LearnError, Learner, LearnerConfig, Next, NoiseModel, Real};

const D: usize = 2;
type Tampered<T> = Learner<T, Gaussian<T>, TamperedStorage<T, D>, D>;

fn gaussian<T: Real>(amplitude: f64) -> Gaussian<T> {
    Gaussian { length_scale: T::ONE, amplitude: T::from_f64(amplitude) }
}

fn config<T: Real>(noise_variance: f64, ald_threshold: f64, noise: NoiseModel) -> LearnerConfig<T> {
    LearnerConfig {
        discount: T::ONE,
        noise_variance: T::from_f64(noise_variance),
        ald_threshold: T::from_f64(ald_threshold),
        noise,
    }
}

/// A tampered learner (ℓ = 1, γ = 1, ν = 0, deterministic noise).
fn tampered<T: Real>(amplitude: f64, noise_variance: f64, capacity: usize) -> (Tampered<T>, Tamper<T>) {
    let (storage, tamper) = TamperedStorage::new(capacity);
    (Learner::new(gaussian(amplitude), config(noise_variance, 0.0, NoiseModel::Deterministic), storage), tamper)
}

/// The point at distance `d` from the origin along the first axis.
fn at<T: Real>(d: f64) -> [T; D] {
    [T::from_f64(d), T::ZERO]
}

fn means<T: Real, S: gptd_core::Storage<T, D>>(l: &Learner<T, Gaussian<T>, S, D>) -> Vec<T> {
    (0..l.len()).map(|i| l.dictionary_mean(i).unwrap()).collect()
}

#[test]
fn a_joining_point_whose_variance_exceeds_its_prior_latches_the_learner() {
    let (mut l, tamper) = tampered::<f64>(1.0, 1.0, 4);
    l.start_episode(&at(0.0)).unwrap();
    // S̃_00 = 10 > k(x,x) = 1: a broken posterior. At k(x0, x1) = 1/2 (‖x1‖² = 2 ln 2) the
    // joining point's variance would be δ + aᵀS̃a = 3/4 + 10/4, far above its prior 1.
    tamper.queue([Edit::Covariance(0, 10.0)]);
    let x1 = at((2.0 * 2f64.ln()).sqrt());
    assert_eq!(l.observe(-1.0, Next::State(&x1)), Err(LearnError::PrecisionLoss));
    assert!(l.precision_lost());
    assert_eq!(l.len(), 1, "the point did not join");
    // Even with S̃ repaired, the latch holds until reset: the broken S̃ was seen once.
    tamper.queue([Edit::Covariance(0, 1.0)]);
    assert_eq!(l.observe(-1.0, Next::Terminal), Err(LearnError::PrecisionLoss), "a step after the loss");
    assert_eq!(l.stats().transitions, 0);
    l.reset();
    l.start_episode(&at(0.0)).unwrap();
    assert_eq!(l.observe(-1.0, Next::Terminal), Ok(Admission::Terminal));
}

/// Two dictionary points far apart (k ≈ 0.011), then S̃ overwritten with unit variances and
/// covariance `c`: for c > 1 it is indefinite, and a terminal step at point 0 (σ² = 10⁻⁶,
/// s ≈ 1) drives S̃_11 to about 1 − c².
fn indefinite_pair(c: f64) -> Tampered<f64> {
    let (mut l, tamper) = tampered::<f64>(1.0, 1e-6, 4);
    l.start_episode(&at(0.0)).unwrap();
    l.observe(0.0, Next::State(&at(3.0))).unwrap();
    l.end_episode();
    assert_eq!(l.len(), 2);
    tamper.queue([Edit::Covariance(0, 1.0), Edit::Covariance(1, c), Edit::Covariance(2, 1.0)]);
    assert_eq!(l.start_episode(&at(0.0)), Ok(Admission::Projected));
    l
}

#[test]
fn a_diagonal_clamped_at_zero_counts_as_a_guard() {
    // S̃_11 → 1 − (1 + 10⁻⁴)² ≈ −2·10⁻⁴: inside the slack, so clamped at zero.
    let mut l = indefinite_pair(1.0 + 1e-4);
    let before = l.stats().guard_activations;
    assert_eq!(l.observe(0.0, Next::Terminal), Ok(Admission::Terminal));
    assert_eq!(l.dictionary_variance(1), Some(0.0));
    assert_eq!(l.stats().guard_activations, before + 1);
}

#[test]
fn the_definiteness_screen_measures_against_the_largest_prior_variance() {
    // −2·10⁻⁴ is within VARIANCE_SLACK = 10⁻³ of the largest variance before the step (1),
    // though far below that of the variances after it (S̃_00 → about 10⁻⁶).
    let mut l = indefinite_pair(1.0 + 1e-4);
    assert_eq!(l.observe(0.0, Next::Terminal), Ok(Admission::Terminal));
    assert!(!l.precision_lost());
    // −2·10⁻³ is beyond it: S̃ has lost its definiteness.
    let mut l = indefinite_pair(1.0 + 1e-3);
    assert_eq!(l.observe(0.0, Next::Terminal), Err(LearnError::PrecisionLoss));
    assert!(l.precision_lost());
}

#[test]
fn a_running_bound_past_the_f32_range_is_recomputed_before_refusing() {
    // k(x,x) = 10³⁸, σ² = 10³⁷, ν = 0.3·k(x,x): each growth adds about 10³⁸ to the running
    // bound on |S̃_ij|, which passes f32::MAX within a few episodes while S̃ itself stays
    // within its prior. The healthy steps that follow must not be refused.
    let mut l = Learner::new(
        gaussian::<f32>(1e38),
        config(1e37, 0.3e38, NoiseModel::Deterministic),
        VecStorage::<f32, D>::new(64),
    );
    let mut points = uniform_points::<D>(7, 300, 4.0).into_iter().map(|p| p.map(|v| v as f32));
    for _ in 0..50 {
        l.start_episode(&points.next().unwrap()).unwrap();
        for _ in 0..5 {
            l.observe(-1.0, Next::State(&points.next().unwrap())).unwrap();
        }
        l.end_episode();
    }
    assert_eq!(l.stats().transitions, 250);
    assert!(l.len() > 4, "enough growth to pass f32::MAX");
    let m = l.len();
    assert!((0..m * m).all(|ij| l.dictionary_covariance(ij / m, ij % m).unwrap().abs() <= 1.001e38));
}

#[test]
fn a_new_dictionary_variance_counts_in_the_proof_of_finiteness() {
    // S̃_00 = k(x,x) = 0.6·f32::MAX from growth alone; the update's bound on the new S̃_00,
    // |S̃_00| + q²/s ≈ 1.2·f32::MAX, cannot prove it finite, so the step is refused unwritten.
    let mut l = Learner::new(
        gaussian::<f32>(0.6 * f32::MAX as f64),
        config(1.0, 0.0, NoiseModel::Deterministic),
        VecStorage::<f32, D>::new(4),
    );
    assert_eq!(l.start_episode(&at(0.0)), Ok(Admission::Added { index: 0 }));
    let variance = l.dictionary_variance(0);
    assert_eq!(l.observe(-1.0, Next::Terminal), Err(LearnError::NumericalFailure));
    assert_eq!((l.dictionary_variance(0), l.dictionary_mean(0)), (variance, Some(0.0)));
}

#[test]
fn a_mean_shifted_past_the_f32_range_is_refused() {
    for noise in [NoiseModel::Deterministic, NoiseModel::MonteCarlo] {
        let (storage, tamper) = TamperedStorage::new(4);
        let mut l = Learner::new(gaussian::<f32>(1.0), config(1.0, 0.0, noise), storage);
        l.start_episode(&at(0.0)).unwrap();
        l.observe(0.0, Next::State(&at(1.0))).unwrap();
        l.end_episode();
        // μ̃_0 at 0.9·f32::MAX, then a reward that pulls every mean up.
        tamper.queue([Edit::Mean(0, 0.9 * f32::MAX), Edit::Mean(1, 0.0)]);
        l.start_episode(&at(1.0)).unwrap();
        let before = means(&l);
        assert_eq!(l.observe(0.6 * f32::MAX, Next::Terminal), Err(LearnError::NumericalFailure), "{noise:?}");
        assert_eq!(means(&l), before, "{noise:?}");
    }
}

#[test]
fn weights_that_overflow_are_an_error() {
    // α̃ = K̃⁻¹μ̃ with μ̃ = ±10³⁸ on two close points: K̃⁻¹ amplifies the difference past f32::MAX.
    let (mut l, tamper) = tampered::<f32>(1.0, 1.0, 4);
    l.start_episode(&at(0.0)).unwrap();
    l.observe(0.0, Next::State(&at(0.3))).unwrap();
    l.end_episode();
    tamper.queue([Edit::Mean(0, 1e38), Edit::Mean(1, -1e38)]);
    assert_eq!(l.refresh_weights(), Err(LearnError::NumericalFailure));
    assert_eq!(l.weights().err(), Some(LearnError::NumericalFailure));
    assert_eq!(l.value_by_weights(&at(0.1)), Err(LearnError::NumericalFailure));
}

#[test]
fn a_posterior_mean_that_overflows_is_an_error() {
    // Between the points 0 and 1 both coefficients are positive and sum to more than 1, so
    // aᵀμ̃ with μ̃ = (f32::MAX, f32::MAX) overflows.
    let (mut l, tamper) = tampered::<f32>(1.0, 1.0, 4);
    l.start_episode(&at(0.0)).unwrap();
    l.observe(0.0, Next::State(&at(1.0))).unwrap();
    l.end_episode();
    tamper.queue([Edit::Mean(0, f32::MAX), Edit::Mean(1, f32::MAX)]);
    assert_eq!(l.value(&at(0.5)), Err(LearnError::NumericalFailure));
    assert_eq!(l.posterior(&at(0.5)), Err(LearnError::NumericalFailure));
}

#[test]
fn a_residual_that_overflows_is_an_error() {
    // k(x,x) = 10³⁰ and L_00 overwritten from 10¹⁵ to 10¹⁰: l = L⁻¹k̃ ≈ 10²⁰, so lᵀl and δ
    // overflow while a = L⁻ᵀl ≈ 10¹⁰ stays finite.
    let (mut l, tamper) = tampered::<f32>(1e30, 1.0, 4);
    l.start_episode(&at(0.0)).unwrap();
    l.end_episode();
    tamper.queue([Edit::Cholesky(0, 1e10)]);
    assert_eq!(l.start_episode(&at(0.1)), Err(LearnError::NumericalFailure));
    assert_eq!(l.len(), 1);
}

#[test]
fn a_growth_refused_by_the_rounding_floor_counts_at_starts_and_steps() {
    // With the dictionary {0} and k = 1, δ(x) = 1 − exp(−‖x‖²): ‖x‖² = 30ε puts δ below the
    // floor 64ε (f32 rounding of δ is about ε), 100ε above it.
    let eps = f32::EPSILON as f64;
    for (d2, joins) in [(30.0 * eps, false), (100.0 * eps, true)] {
        let x = at::<f32>(d2.sqrt());
        let expected = if joins { Admission::Added { index: 1 } } else { Admission::Projected };
        let guards = u64::from(!joins);
        let learner =
            || Learner::new(gaussian::<f32>(1.0), config(1.0, 0.0, NoiseModel::Deterministic), VecStorage::new(4));
        let mut start = learner();
        start.start_episode(&at(0.0)).unwrap();
        start.end_episode();
        assert_eq!(start.start_episode(&x), Ok(expected), "start, ‖x‖² = {d2:e}");
        assert_eq!(start.stats().guard_activations, guards, "start, ‖x‖² = {d2:e}");
        let mut step = learner();
        step.start_episode(&at(0.0)).unwrap();
        assert_eq!(step.observe(-1.0, Next::State(&x)), Ok(expected), "step, ‖x‖² = {d2:e}");
        assert_eq!(step.stats().guard_activations, guards, "step, ‖x‖² = {d2:e}");
    }
}
