//! Invariants that must hold after every step of any run: the dictionary never exceeds its
//! capacity, the maintained factor reconstructs the Gram matrix (LLᵀ ≈ K̃) after every growth,
//! and no variance is negative.

mod common;

use common::{VecStorage, random_episodes};
use gptd_core::{Admission, Gaussian, Kernel, Learner, LearnerConfig, Next, NoiseModel, Polynomial, Real};
use proptest::prelude::*;

const D: usize = 4;

fn reconstruction_error<T: Real, K: Kernel<T>>(l: &Learner<T, K, VecStorage<T, D>, D>) -> f64 {
    let m = l.len();
    let mut worst = 0.0f64;
    for i in 0..m {
        for j in 0..=i {
            let llt: f64 = (0..=j)
                .map(|c| l.cholesky_entry(i, c).unwrap().to_f64() * l.cholesky_entry(j, c).unwrap().to_f64())
                .sum();
            let k = l.kernel().eval(l.dictionary_point(i).unwrap(), l.dictionary_point(j).unwrap()).to_f64();
            worst = worst.max((llt - k).abs() / (1.0 + k.abs()));
        }
    }
    worst
}

#[allow(clippy::too_many_arguments)]
fn check_run<T: Real, K: Kernel<T>>(
    kernel: K,
    seed: u64,
    capacity: usize,
    nu: f64,
    sigma2: f64,
    gamma: f64,
    noise: NoiseModel,
    tol: f64,
) -> Result<(), TestCaseError> {
    let config = LearnerConfig {
        discount: T::from_f64(gamma),
        noise_variance: T::from_f64(sigma2),
        ald_threshold: T::from_f64(nu),
        noise,
    };
    let mut l: Learner<T, K, VecStorage<T, D>, D> = Learner::new(kernel, config, VecStorage::new(capacity));
    let episodes = random_episodes::<D>(seed, 6, 8, 0.4);
    let probes = common::uniform_points::<D>(seed ^ 0xabcd, 6, 1.5);
    let cast = |x: &[f64; D]| x.map(T::from_f64);
    for e in &episodes {
        let first = l.start_episode(&cast(&e.states[0])).unwrap();
        let mut admissions = vec![first];
        for t in 0..e.transitions() {
            let a = match e.states.get(t + 1) {
                Some(x) => l.observe(T::from_f64(e.rewards[t]), Next::State(&cast(x))).unwrap(),
                None => l.observe(T::from_f64(e.rewards[t]), Next::Terminal).unwrap(),
            };
            admissions.push(a);
        }
        for a in admissions {
            prop_assert!(l.len() <= capacity, "dictionary {} exceeds capacity {}", l.len(), capacity);
            if let Admission::Added { index } = a {
                prop_assert!(index < l.len());
            }
        }
        let err = reconstruction_error(&l);
        prop_assert!(err <= tol, "LLᵀ deviates from K̃ by {:e}", err);
        for i in 0..l.len() {
            prop_assert!(l.dictionary_variance(i).unwrap() >= T::ZERO);
        }
        for x in &probes {
            let p = l.posterior(&cast(x)).unwrap();
            prop_assert!(p.variance >= T::ZERO, "negative variance {:?}", p.variance);
            let prior = l.kernel().eval(&cast(x), &cast(x)).to_f64();
            prop_assert!(p.variance.to_f64() <= prior * (1.0 + 1e-4) + 1e-6, "posterior variance above the prior");
            prop_assert!(p.mean.is_finite());
        }
    }
    prop_assert!(l.stats().additions as usize == l.len());
    Ok(())
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 256, failure_persistence: None, ..ProptestConfig::default() })]

    #[test]
    fn invariants_hold_in_f64(
        seed in any::<u64>(),
        capacity in 1usize..14,
        nu in 0.0f64..0.3,
        sigma2 in 0.01f64..2.0,
        gamma in prop_oneof![Just(1.0f64), Just(0.9), Just(0.5)],
        mc in any::<bool>(),
        gaussian_kernel in any::<bool>(),
    ) {
        let noise = if mc { NoiseModel::MonteCarlo } else { NoiseModel::Deterministic };
        if gaussian_kernel {
            check_run::<f64, _>(Gaussian { length_scale: 0.7, amplitude: 1.5 }, seed, capacity, nu, sigma2, gamma, noise, 1e-10)?;
        } else {
            check_run::<f64, _>(Polynomial { offset: 1.0, degree: 3, amplitude: 0.2 }, seed, capacity, nu, sigma2, gamma, noise, 1e-10)?;
        }
    }

    #[test]
    fn invariants_hold_in_f32(
        seed in any::<u64>(),
        capacity in 1usize..14,
        nu in 0.01f64..0.3,
        sigma2 in 0.05f64..2.0,
        mc in any::<bool>(),
    ) {
        let noise = if mc { NoiseModel::MonteCarlo } else { NoiseModel::Deterministic };
        check_run::<f32, _>(Gaussian { length_scale: 0.7f32, amplitude: 1.5 }, seed, capacity, nu, sigma2, 1.0, noise, 1e-4)?;
    }
}
