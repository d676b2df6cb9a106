//! The online recursions against the batch GP posterior, computed independently in f64
//! with nalgebra (Engel's batch formulas, see ../shared/spec/gptd.md §7).

mod common;

use common::projected::{self, Point, Run, Settings, product_kernel};
use common::*;
use gptd_core::{Admission, Gaussian, Kernel, Learner, LearnerConfig, Next, NoiseModel, Polynomial, Posterior, Real};
use nalgebra::{DMatrix, DVector};

const D: usize = 3;

type TestLearner<K, const N: usize> = Learner<f64, K, VecStorage<f64, N>, N>;

fn learner<K: Kernel<f64>, const N: usize>(
    kernel: K,
    gamma: f64,
    sigma2: f64,
    nu: f64,
    noise: NoiseModel,
    capacity: usize,
) -> TestLearner<K, N> {
    let config = LearnerConfig { discount: gamma, noise_variance: sigma2, ald_threshold: nu, noise };
    Learner::new(kernel, config, VecStorage::new(capacity))
}

/// Feeds the episodes and records each update's observation row, zero-padded later.
fn run<K: Kernel<f64>, const N: usize>(l: &mut TestLearner<K, N>, episodes: &[Episode<N>]) -> Vec<Vec<f64>> {
    let mut rows = Vec::new();
    for e in episodes {
        l.start_episode(&e.states[0]).unwrap();
        for t in 0..e.transitions() {
            let next = if t + 1 < e.states.len() { Next::State(&e.states[t + 1]) } else { Next::Terminal };
            let admission = l.observe(e.rewards[t], next).unwrap();
            if matches!(next, Next::Terminal) {
                assert_eq!(admission, Admission::Terminal);
                assert!(!l.in_episode(), "a terminal step must end the episode");
            }
            rows.push(l.last_observation_row().unwrap().to_vec());
        }
        l.end_episode();
    }
    rows
}

fn gaussian() -> Gaussian<f64> {
    Gaussian { length_scale: 0.8, amplitude: 2.0 }
}

fn kfn<K: Kernel<f64>>(k: K) -> impl Fn(&[f64], &[f64]) -> f64 {
    move |a, b| k.eval(a, b)
}

fn batch_predict(
    points: &[Vec<f64>],
    alpha: &DVector<f64>,
    c: &DMatrix<f64>,
    k: &dyn Fn(&[f64], &[f64]) -> f64,
    x: &[f64],
) -> Posterior<f64> {
    let kx = DVector::from_iterator(points.len(), points.iter().map(|p| k(p, x)));
    Posterior { mean: kx.dot(alpha), variance: k(x, x) - (kx.transpose() * c * &kx)[(0, 0)] }
}

/// ν = 0: every visited state joins the dictionary and the learner must equal the full
/// batch posterior (α = HᵀQr, C = HᵀQH) at visited and at fresh states.
fn check_full_batch<K: Kernel<f64>, const N: usize>(kernel: K, gamma: f64, noise: NoiseModel, seed: u64) {
    let sigma2 = 0.05;
    let episodes = random_episodes::<N>(seed, 8, 6, 0.35);
    let mut l = learner::<K, N>(kernel, gamma, sigma2, 0.0, noise, 256);
    run(&mut l, &episodes);
    let points = all_states(&episodes);
    assert_eq!(l.len(), points.len(), "with ν = 0 every distinct visited state joins the dictionary");
    let h = transition_matrix(&episodes, gamma);
    let k = kfn(kernel);
    let gram_k = gram(&points, &k);
    let (alpha, c) = batch_posterior(&h, &gram_k, &noise_covariance(&h, sigma2, noise), &rewards(&episodes));

    let mut probes: Vec<[f64; N]> = episodes.iter().flat_map(|e| e.states.clone()).collect();
    probes.extend(uniform_points::<N>(seed + 99, 20, 1.2));
    let (mut online_m, mut batch_m, mut online_v, mut batch_v) = (vec![], vec![], vec![], vec![]);
    for x in &probes {
        let p = l.posterior(x).unwrap();
        let q = batch_predict(&points, &alpha, &c, &k, x);
        online_m.push(p.mean);
        batch_m.push(q.mean);
        online_v.push(p.variance);
        batch_v.push(q.variance.max(0.0));
    }
    let em = relative_error(&online_m, &batch_m);
    let ev = relative_error(&online_v, &batch_v);
    assert!(em <= 1e-9, "mean error {em:e} (γ = {gamma}, {noise:?})");
    assert!(ev <= 1e-9, "variance error {ev:e} (γ = {gamma}, {noise:?})");

    // The weights α̃ = K̃⁻¹μ̃ of the online learner are the batch α (measured errors are
    // 1e-15 to 1e-12 of max|α|).
    let w = l.weights().unwrap().to_vec();
    let scale = alpha.iter().fold(0.0f64, |m, a| m.max(a.abs()));
    let ea = w.iter().zip(alpha.iter()).fold(0.0f64, |m, (a, b)| m.max((a - b).abs())) / scale;
    eprintln!("weights error {ea:e} of max|α| (γ = {gamma}, {noise:?})");
    assert!(ea <= 1e-9, "weights error {ea:e} of max|α| = {scale:e} (γ = {gamma}, {noise:?})");
}

#[test]
fn full_batch_deterministic_gaussian() {
    for gamma in [1.0, 0.9] {
        check_full_batch::<_, D>(gaussian(), gamma, NoiseModel::Deterministic, 1);
    }
}

#[test]
fn full_batch_monte_carlo_gaussian() {
    for gamma in [1.0, 0.9] {
        check_full_batch::<_, D>(gaussian(), gamma, NoiseModel::MonteCarlo, 2);
    }
}

#[test]
fn full_batch_polynomial_both_noise_models() {
    // (xᵀy + 1)³ in 8 dimensions spans 165 monomials: enough for ~40 distinct states.
    let kernel = Polynomial { offset: 1.0, degree: 3, amplitude: 0.5 };
    for gamma in [1.0, 0.9] {
        for noise in [NoiseModel::Deterministic, NoiseModel::MonteCarlo] {
            check_full_batch::<_, 8>(kernel, gamma, noise, 3);
        }
    }
}

/// ν > 0 and a capacity cap: the learner must equal the batch posterior of the projected
/// model, with rows H̃ computed by the test itself (a_{t−1} − γa_t from its own solves,
/// zero-padded) and checked against the rows the learner reports; Σ from the full H.
fn check_projected(gamma: f64, noise: NoiseModel, nu: f64, capacity: usize, seed: u64) -> (usize, u64) {
    let sigma2 = 0.1;
    let kernel = gaussian();
    let episodes = random_episodes::<D>(seed, 14, 7, 0.3);
    let mut l = learner::<_, D>(kernel, gamma, sigma2, nu, noise, capacity);
    let runs: Vec<Run> = episodes.iter().map(|e| Run::from_states(e, |_| 0)).collect();
    let probes: Vec<Point> = uniform_points::<D>(seed + 7, 25, 1.2).iter().map(|x| (x.to_vec(), 0)).collect();
    let settings = Settings { gamma, sigma2, nu, capacity, noise };
    let (m, _, refused) =
        projected::check_projected(&mut l, &runs, &product_kernel(kernel, None), settings, &probes, 1e-8);
    assert!(m <= capacity);
    assert_eq!(l.stats().capacity_refusals, refused as u64, "refusals are counted");
    (m, l.stats().capacity_refusals)
}

#[test]
fn projected_batch_with_threshold() {
    for gamma in [1.0, 0.9] {
        for noise in [NoiseModel::Deterministic, NoiseModel::MonteCarlo] {
            let (m, refusals) = check_projected(gamma, noise, 0.05, 256, 11);
            assert!(m > 5 && m < 70, "ν = 0.05 should keep a proper subset, kept {m}");
            assert_eq!(refusals, 0);
        }
    }
}

#[test]
fn projected_batch_with_full_dictionary() {
    for gamma in [1.0, 0.9] {
        for noise in [NoiseModel::Deterministic, NoiseModel::MonteCarlo] {
            let (m, refusals) = check_projected(gamma, noise, 1e-4, 9, 12);
            assert_eq!(m, 9, "the dictionary must fill up");
            assert!(refusals > 10, "the full dictionary must refuse growth (refused {refusals})");
        }
    }
}

/// The smallest capacities and the extreme discounts, where off-by-one errors in the
/// zero-padding, the growth border and the γ terms show: capacity 1–3, γ ∈ {0, 0.5, 1}, both
/// noise models, both kernels, terminal and time-out episodes mixed.
#[test]
fn projected_batch_at_tiny_capacities_and_extreme_discounts() {
    let poly = Polynomial { offset: 1.0, degree: 2, amplitude: 0.7 };
    for capacity in 1..=3 {
        for gamma in [0.0, 0.5, 1.0] {
            for noise in [NoiseModel::Deterministic, NoiseModel::MonteCarlo] {
                let settings = Settings { gamma, sigma2: 0.2, nu: 1e-3, capacity, noise };
                let episodes = random_episodes::<D>(50 + capacity as u64, 9, 6, 0.5);
                let runs: Vec<Run> = episodes.iter().map(|e| Run::from_states(e, |_| 0)).collect();
                let probes: Vec<Point> = uniform_points::<D>(77, 12, 1.2).iter().map(|x| (x.to_vec(), 0)).collect();
                let mut g = learner::<_, D>(gaussian(), gamma, 0.2, 1e-3, noise, capacity);
                let (m, _, refused) = projected::check_projected(
                    &mut g,
                    &runs,
                    &product_kernel(gaussian(), None),
                    settings,
                    &probes,
                    1e-8,
                );
                assert_eq!(m, capacity, "Gaussian, M = {capacity}: the dictionary fills up");
                assert!(refused > 0, "Gaussian, M = {capacity}: growth was refused");
                let mut p = learner::<_, D>(poly, gamma, 0.2, 1e-3, noise, capacity);
                let (m, _, _) =
                    projected::check_projected(&mut p, &runs, &product_kernel(poly, None), settings, &probes, 1e-8);
                assert_eq!(m, capacity, "polynomial, M = {capacity}: the dictionary fills up");
            }
        }
    }
}

/// MC-GPTD on episodes that all end in a terminal state is GP regression on the discounted
/// Monte-Carlo returns: α = (K + σ²I)⁻¹y, C = (K + σ²I)⁻¹.
#[test]
fn monte_carlo_terminal_episodes_are_regression_on_returns() {
    let gamma = 0.9;
    let sigma2 = 0.2;
    let kernel = gaussian();
    let mut episodes = random_episodes::<D>(21, 10, 6, 0.4);
    episodes.retain(|e| e.terminal);
    assert!(episodes.len() >= 4);
    let mut l = learner::<_, D>(kernel, gamma, sigma2, 0.0, NoiseModel::MonteCarlo, 128);
    run(&mut l, &episodes);
    let points = all_states(&episodes);
    let mut returns = Vec::new();
    for e in &episodes {
        for t in 0..e.transitions() {
            returns.push((t..e.transitions()).map(|j| gamma.powi((j - t) as i32) * e.rewards[j]).sum::<f64>());
        }
    }
    let k = kfn(kernel);
    let reg = gram(&points, &k) + DMatrix::identity(points.len(), points.len()) * sigma2;
    let inv = reg.clone().try_inverse().unwrap();
    let alpha = &inv * DVector::from_vec(returns);
    for x in uniform_points::<D>(5, 15, 1.0) {
        let p = l.posterior(&x).unwrap();
        let q = batch_predict(&points, &alpha, &inv, &k, &x);
        assert!((p.mean - q.mean).abs() <= 1e-9 * (1.0 + q.mean.abs()), "{} vs {}", p.mean, q.mean);
        assert!((p.variance - q.variance).abs() <= 1e-9 * (1.0 + q.variance.abs()));
    }
}

/// Hand-checkable closed forms (../shared/spec/gptd.md §7.1), in the learner's own scalar
/// type: the single transition x0 → x1 (weights and variance at x0, x1 and a fresh state) and
/// the single terminal step. The reference is computed in f64 from f64 kernel values.
fn check_closed_forms<T: Real>(tol: f64) {
    let kernel = gaussian();
    let kernel_t = Gaussian { length_scale: T::from_f64(0.8), amplitude: T::from_f64(2.0) };
    let (x0, x1, fresh) = ([0.1, -0.2, 0.3], [0.4, 0.0, -0.1], [-0.3, 0.5, 0.2]);
    let cast = |x: &[f64; D]| x.map(T::from_f64);
    let (k00, k01, k11) = (kernel.eval(&x0, &x0), kernel.eval(&x0, &x1), kernel.eval(&x1, &x1));
    let r = -1.5;
    let sigma2 = 0.3;
    let config = |gamma: f64, noise| LearnerConfig {
        discount: T::from_f64(gamma),
        noise_variance: T::from_f64(sigma2),
        ald_threshold: T::ZERO,
        noise,
    };
    let close = |a: T, b: f64, what: &str| {
        let err = (a.to_f64() - b).abs();
        assert!(err <= tol * (1.0 + b.abs()), "{what}: {a} vs {b} ({:?})", T::KIND);
    };
    for gamma in [1.0, 0.9, 0.5, 0.0] {
        for (noise, sigma_n2) in
            [(NoiseModel::Deterministic, sigma2), (NoiseModel::MonteCarlo, sigma2 * (1.0 + gamma * gamma))]
        {
            let mut l: Learner<T, _, VecStorage<T, D>, D> =
                Learner::new(kernel_t, config(gamma, noise), VecStorage::new(8));
            l.start_episode(&cast(&x0)).unwrap();
            l.observe(T::from_f64(r), Next::State(&cast(&x1))).unwrap();
            assert_eq!(l.len(), 2);
            // h = (1, −γ): α = h·r/(hᵀKh + σ_N²), C = hhᵀ/(hᵀKh + σ_N²).
            let denom = k00 - 2.0 * gamma * k01 + gamma * gamma * k11 + sigma_n2;
            let w = l.weights().unwrap().to_vec();
            close(w[0], r / denom, &format!("α_0, γ = {gamma}, {noise:?}"));
            close(w[1], -gamma * r / denom, &format!("α_1, γ = {gamma}, {noise:?}"));
            for x in [x0, x1, fresh] {
                let hk = kernel.eval(&x0, &x) - gamma * kernel.eval(&x1, &x);
                let p = l.posterior(&cast(&x)).unwrap();
                close(p.mean, hk * r / denom, &format!("mean at {x:?}, γ = {gamma}, {noise:?}"));
                close(
                    p.variance,
                    kernel.eval(&x, &x) - hk * hk / denom,
                    &format!("variance at {x:?}, γ = {gamma}, {noise:?}"),
                );
            }
        }
    }
    for noise in [NoiseModel::Deterministic, NoiseModel::MonteCarlo] {
        let mut l: Learner<T, _, VecStorage<T, D>, D> = Learner::new(kernel_t, config(1.0, noise), VecStorage::new(8));
        l.start_episode(&cast(&x0)).unwrap();
        l.observe(T::from_f64(10.0), Next::Terminal).unwrap();
        assert_eq!(l.len(), 1, "the terminal state is not a GP node");
        close(l.weights().unwrap()[0], 10.0 / (k00 + sigma2), "terminal α");
        for x in [x0, fresh] {
            let k0 = kernel.eval(&x0, &x);
            let p = l.posterior(&cast(&x)).unwrap();
            close(p.mean, k0 * 10.0 / (k00 + sigma2), "terminal mean");
            close(p.variance, kernel.eval(&x, &x) - k0 * k0 / (k00 + sigma2), "terminal variance");
        }
    }
}

#[test]
fn single_transition_and_single_terminal_step_closed_forms() {
    check_closed_forms::<f64>(1e-13);
}

#[test]
fn closed_forms_hold_in_f32() {
    check_closed_forms::<f32>(2e-6);
}

/// Concatenating two episodes (linking the last state of one to the first of the next)
/// is the classic bug; the correct learner must give a different posterior from it.
#[test]
fn episodes_are_never_linked() {
    let kernel = gaussian();
    let episodes = random_episodes::<D>(31, 2, 4, 0.3);
    assert!(!episodes[1].terminal);
    let mut correct = learner::<_, D>(kernel, 1.0, 0.1, 0.0, NoiseModel::Deterministic, 64);
    run(&mut correct, &episodes[1..2]);
    run(&mut correct, &episodes[0..1]);
    // The buggy variant: one long episode, the time-out state of the first linked to the next.
    let mut linked = learner::<_, D>(kernel, 1.0, 0.1, 0.0, NoiseModel::Deterministic, 64);
    let (a, b) = (&episodes[1], &episodes[0]);
    linked.start_episode(&a.states[0]).unwrap();
    for t in 0..a.transitions() {
        linked.observe(a.rewards[t], Next::State(&a.states[t + 1])).unwrap();
    }
    linked.observe(0.0, Next::State(&b.states[0])).unwrap();
    for t in 0..b.transitions() {
        let next = if t + 1 < b.states.len() { Next::State(&b.states[t + 1]) } else { Next::Terminal };
        linked.observe(b.rewards[t], next).unwrap();
    }
    let x = a.states[a.states.len() - 1];
    let (p, q) = (correct.posterior(&x).unwrap(), linked.posterior(&x).unwrap());
    assert!((p.mean - q.mean).abs() > 1e-3, "linking episodes must change the estimate ({} vs {})", p.mean, q.mean);

    // And the correct learner matches the batch model with block-diagonal H.
    let ordered = vec![episodes[1].clone(), episodes[0].clone()];
    let points = all_states(&ordered);
    let h = transition_matrix(&ordered, 1.0);
    let k = kfn(kernel);
    let (alpha, c) = batch_posterior(
        &h,
        &gram(&points, &k),
        &noise_covariance(&h, 0.1, NoiseModel::Deterministic),
        &rewards(&ordered),
    );
    let r = batch_predict(&points, &alpha, &c, &k, &x);
    assert!((p.mean - r.mean).abs() < 1e-10);
}

/// Starting an episode never reads the previous episode's carried-over coefficients: the
/// same data in a fresh learner and after an unrelated, interrupted episode agree with the
/// batch model that omits the interrupted episode's (zero) transitions.
#[test]
fn a_running_episode_is_ended_by_the_next_start() {
    let kernel = gaussian();
    let episodes = random_episodes::<D>(41, 3, 4, 0.3);
    let mut l = learner::<_, D>(kernel, 1.0, 0.1, 0.0, NoiseModel::MonteCarlo, 64);
    l.start_episode(&episodes[0].states[0]).unwrap();
    // Interrupted without end_episode: the next start must behave as a time-out.
    run(&mut l, &episodes[1..]);
    let mut with_lone_start = vec![Episode { states: vec![episodes[0].states[0]], rewards: vec![], terminal: false }];
    with_lone_start.extend_from_slice(&episodes[1..]);
    let points = all_states(&with_lone_start);
    let h = transition_matrix(&with_lone_start, 1.0);
    let k = kfn(kernel);
    let (alpha, c) = batch_posterior(
        &h,
        &gram(&points, &k),
        &noise_covariance(&h, 0.1, NoiseModel::MonteCarlo),
        &rewards(&with_lone_start),
    );
    for x in uniform_points::<D>(3, 10, 1.0) {
        let (p, q) = (l.posterior(&x).unwrap(), batch_predict(&points, &alpha, &c, &k, &x));
        assert!((p.mean - q.mean).abs() < 1e-10 && (p.variance - q.variance).abs() < 1e-10);
    }
}
