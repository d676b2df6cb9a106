//! GPSARSA against the batch GP posterior over state-action pairs with the product kernel.

mod common;

use common::projected::{self, Point, Run, Sarsa, Settings, product_kernel};
use common::*;
use gptd_core::{ActionKernel, Gaussian, GpSarsa, Kernel, LearnError, LearnerConfig, NextPair, NoiseModel};
use nalgebra::DVector;

const D: usize = 3;

#[test]
fn gpsarsa_equals_batch_posterior_over_pairs() {
    let kx = Gaussian { length_scale: 0.9, amplitude: 1.5 };
    let ka = ActionKernel { cross: 0.3 };
    let actions = 3usize;
    let episodes = random_episodes::<D>(17, 8, 5, 0.3);
    // Deterministic action sequence per episode.
    let action_of = |e: usize, t: usize| (3 * e + t) % actions;
    for noise in [NoiseModel::MonteCarlo, NoiseModel::Deterministic] {
        for gamma in [1.0, 0.9] {
            let config = LearnerConfig { discount: gamma, noise_variance: 0.1, ald_threshold: 0.0, noise };
            let mut q: GpSarsa<f64, _, VecStorage<f64, D>, D> =
                GpSarsa::new(kx, ka, actions as u16, config, VecStorage::new(128));
            let mut pairs: Vec<(Vec<f64>, usize)> = vec![];
            for (ei, e) in episodes.iter().enumerate() {
                q.start_episode(&e.states[0], action_of(ei, 0)).unwrap();
                pairs.push((e.states[0].to_vec(), action_of(ei, 0)));
                for t in 0..e.transitions() {
                    match e.states.get(t + 1) {
                        Some(x) => {
                            q.observe(e.rewards[t], NextPair::Pair(x, action_of(ei, t + 1))).unwrap();
                            pairs.push((x.to_vec(), action_of(ei, t + 1)));
                        }
                        None => {
                            q.observe(e.rewards[t], NextPair::Terminal).unwrap();
                        }
                    }
                }
                q.end_episode();
            }
            assert_eq!(q.learner().len(), pairs.len());
            let k =
                |a: &(Vec<f64>, usize), b: &(Vec<f64>, usize)| kx.eval(&a.0, &b.0) * ka.eval(a.1 as u16, b.1 as u16);
            let n = pairs.len();
            let gram_k = nalgebra::DMatrix::from_fn(n, n, |i, j| k(&pairs[i], &pairs[j]));
            let h = transition_matrix(&episodes, gamma);
            let (alpha, c) = batch_posterior(&h, &gram_k, &noise_covariance(&h, 0.1, noise), &rewards(&episodes));
            for x in uniform_points::<D>(23, 8, 1.0) {
                for a in 0..actions {
                    let z = (x.to_vec(), a);
                    let kz = DVector::from_iterator(n, pairs.iter().map(|p| k(p, &z)));
                    let mean = kz.dot(&alpha);
                    let var = k(&z, &z) - (kz.transpose() * &c * &kz)[(0, 0)];
                    let p = q.posterior(&x, a).unwrap();
                    assert!(
                        (p.mean - mean).abs() <= 1e-9 * (1.0 + mean.abs()),
                        "{noise:?} γ={gamma}: {} vs {mean}",
                        p.mean
                    );
                    assert!((p.variance - var).abs() <= 1e-9 * (1.0 + var.abs()));
                    let fast = q.q_value_by_weights(&x, a).unwrap();
                    assert!((fast - mean).abs() <= 1e-8 * (1.0 + mean.abs()));
                }
            }
            assert!(q.q_value(&[0.0; D], actions).is_err(), "an out-of-range action is an error");
        }
    }
}

/// ν > 0 and a capacity cap over state-action pairs: the learner equals the projected batch
/// model with the product kernel, with every row (a_{t−1} − γa_t over pairs) recomputed
/// independently and checked against the learner's.
#[test]
fn gpsarsa_equals_projected_batch_model_under_threshold_and_cap() {
    let kx = Gaussian { length_scale: 0.9, amplitude: 1.5 };
    let ka = ActionKernel { cross: 0.3 };
    let episodes = random_episodes::<D>(27, 14, 6, 0.3);
    let runs: Vec<Run> =
        episodes.iter().enumerate().map(|(e, ep)| Run::from_states(ep, |t| ((2 * e + t) % 3) as u16)).collect();
    let probes: Vec<Point> =
        uniform_points::<D>(31, 10, 1.0).iter().enumerate().map(|(i, x)| (x.to_vec(), (i % 3) as u16)).collect();
    let k = product_kernel(kx, Some(ka));
    for noise in [NoiseModel::MonteCarlo, NoiseModel::Deterministic] {
        for gamma in [1.0, 0.9] {
            for (nu, capacity) in [(0.05, 128), (1e-4, 12)] {
                let config = LearnerConfig { discount: gamma, noise_variance: 0.1, ald_threshold: nu, noise };
                let q = GpSarsa::new(kx, ka, 3, config, VecStorage::<f64, D>::new(capacity));
                let mut subject = Sarsa(q, vec![]);
                let settings = Settings { gamma, sigma2: 0.1, nu, capacity, noise };
                let (m, grew, refused) = projected::check_projected(&mut subject, &runs, &k, settings, &probes, 1e-8);
                let pairs: usize = runs.iter().map(|r| r.inputs.len()).sum();
                assert!(m < pairs && grew > 0, "a proper subset of the pairs ({m} of {pairs})");
                if capacity == 12 {
                    assert_eq!(m, 12, "the dictionary fills up");
                    assert!(refused > 5, "the full dictionary refuses growth ({refused})");
                }
                assert_eq!(subject.0.learner().stats().capacity_refusals, refused as u64);
            }
        }
    }
}

/// A time-out ends the episode: a reward after it belongs to no transition, is refused, and
/// leaves the model as it was.
#[test]
fn gpsarsa_learns_nothing_after_its_episode_ends() {
    let config =
        LearnerConfig { discount: 1.0, noise_variance: 0.1, ald_threshold: 0.0, noise: NoiseModel::MonteCarlo };
    let mut q: GpSarsa<f64, _, VecStorage<f64, D>, D> = GpSarsa::new(
        Gaussian { length_scale: 0.9, amplitude: 1.5 },
        ActionKernel { cross: 0.3 },
        2,
        config,
        VecStorage::new(8),
    );
    q.start_episode(&[0.0; D], 0).unwrap();
    q.observe(-1.0, NextPair::Pair(&[0.5; D], 1)).unwrap();
    q.end_episode();
    let before = q.posterior(&[0.5; D], 1).unwrap();
    assert_eq!(q.observe(-1.0, NextPair::Pair(&[1.0; D], 0)), Err(LearnError::NoActiveEpisode));
    assert_eq!(q.observe(10.0, NextPair::Terminal), Err(LearnError::NoActiveEpisode));
    let after = q.posterior(&[0.5; D], 1).unwrap();
    assert_eq!((q.learner().len(), after.mean, after.variance), (2, before.mean, before.variance));
}

/// The learner inside a GPSARSA freezes only as the state-action model it is: asked through
/// `Learner::freeze_into` for a state-value model it refuses, where it used to write a file
/// that loaded and answered the sum of the actions' Q as a state value.
#[test]
fn a_gpsarsa_learner_does_not_freeze_as_a_state_value_model() {
    use gptd_core::{FreezeError, FreezeOptions, FrozenModel, ScalarKind};
    let config =
        LearnerConfig { discount: 0.9, noise_variance: 0.1, ald_threshold: 1e-3, noise: NoiseModel::Deterministic };
    let mut q: GpSarsa<f64, _, VecStorage<f64, D>, D> = GpSarsa::new(
        Gaussian { length_scale: 0.5, amplitude: 1.0 },
        ActionKernel { cross: 0.0 },
        3,
        config,
        VecStorage::new(16),
    );
    q.start_episode(&[0.0; D], 0).unwrap();
    q.observe(1.0, NextPair::Pair(&[0.5, 0.0, 0.0], 1)).unwrap();
    q.observe(5.0, NextPair::Terminal).unwrap();
    let mut out = vec![0u8; 1 << 14];
    for include_variance in [false, true] {
        let options = FreezeOptions { scalar: ScalarKind::F64, include_variance, task_fingerprint: None };
        assert_eq!(q.learner().frozen_len(options), Err(FreezeError::StateActionLearner));
        assert_eq!(q.learner().freeze_into(options, &mut out, &mut [0.0; 16]), Err(FreezeError::StateActionLearner));
        // As the model it is, it freezes and answers per action.
        let n = q.freeze_into(options, &mut out, &mut [0.0; 16]).unwrap();
        let model = FrozenModel::<f64, D>::parse(&out[..n]).unwrap();
        let x = [0.5, 0.0, 0.0];
        for a in 0..3 {
            let frozen = model.q_value(&x, a).unwrap();
            assert!((frozen - q.posterior(&x, a).unwrap().mean).abs() < 1e-9, "action {a}");
        }
    }
    assert!(FreezeError::StateActionLearner.to_string().contains("GpSarsa::freeze_into"));
}
