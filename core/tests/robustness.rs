//! Failure paths and embedded ergonomics: stale caches, reused (never-cleared) buffers,
//! inconsistent storage, exact rollback of a failed step, non-finite inputs, the `f32`
//! growth floor, a kernel that vanishes at the origin, index overflow, borrowed storage,
//! in-place reset, the ends of the configuration ranges and the scaling lock.

mod common;

use std::cell::Cell;
use std::rc::Rc;
use std::sync::Mutex;

use common::{
    VecStorage, batch_posterior, gram, noise_covariance, random_episodes, rewards, transition_matrix, uniform_points,
};
use gptd_core::storage::VECTOR_COUNT;
use gptd_core::{
    ActionKernel, Admission, ArrayStorage, Buffers, BuffersMut, ConfigError, FreezeError, FreezeOptions, FrozenModel,
    Gaussian, GpSarsa, InputScaling, Kernel, LearnError, Learner, LearnerConfig, LearnerStats, Next, NextPair,
    NoiseModel, Polynomial, Real, ScalarKind, Storage, checked_packed_len, packed_len,
};
use nalgebra::DVector;

const D: usize = 2;
type L<S> = Learner<f64, Gaussian<f64>, S, D>;

fn gaussian() -> Gaussian<f64> {
    Gaussian { length_scale: 0.5, amplitude: 1.0 }
}

fn config(noise: NoiseModel) -> LearnerConfig<f64> {
    LearnerConfig { discount: 0.9, noise_variance: 0.1, ald_threshold: 1e-3, noise }
}

/// Everything observable about a learner's model, bit for bit.
#[derive(Debug, PartialEq)]
struct Snapshot {
    len: usize,
    points: Vec<[u64; D]>,
    tags: Vec<u16>,
    cholesky: Vec<u64>,
    mean: Vec<u64>,
    covariance: Vec<u64>,
    stats: LearnerStats,
    in_episode: bool,
    predictions: Vec<u64>,
    weights: Vec<u64>,
}

fn snapshot<K: Kernel<f64>, S: Storage<f64, D>>(l: &mut Learner<f64, K, S, D>) -> Snapshot {
    let m = l.len();
    let bits = |v: f64| v.to_bits();
    let mut predictions = vec![];
    for x in [[0.3, 0.1], [1.0, -0.4], [-0.2, 0.7]] {
        let p = l.posterior(&x).unwrap();
        predictions.extend([bits(p.mean), bits(p.variance)]);
    }
    Snapshot {
        len: m,
        points: (0..m).map(|i| l.dictionary_point(i).unwrap().map(bits)).collect(),
        tags: (0..m).map(|i| l.dictionary_action(i).unwrap()).collect(),
        cholesky: (0..m)
            .flat_map(|i| (0..=i).map(move |j| (i, j)))
            .map(|(i, j)| bits(l.cholesky_entry(i, j).unwrap()))
            .collect(),
        mean: (0..m).map(|i| bits(l.dictionary_mean(i).unwrap())).collect(),
        covariance: (0..m * m).map(|ij| bits(l.dictionary_covariance(ij / m, ij % m).unwrap())).collect(),
        stats: l.stats(),
        in_episode: l.in_episode(),
        predictions,
        weights: l.weights().unwrap().iter().map(|w| w.to_bits()).collect(),
    }
}

/// A fixed sequence of learning calls, so that two learners can be driven identically.
#[derive(Clone, Copy, Debug)]
enum Call {
    Start([f64; D]),
    Step(f64, Option<[f64; D]>),
    End,
}

fn apply<K: Kernel<f64>, S: Storage<f64, D>>(
    l: &mut Learner<f64, K, S, D>,
    call: Call,
) -> Result<Admission, LearnError> {
    match call {
        Call::Start(x) => l.start_episode(&x),
        Call::Step(r, Some(x)) => l.observe(r, Next::State(&x)),
        Call::Step(r, None) => l.observe(r, Next::Terminal),
        Call::End => {
            l.end_episode();
            Ok(Admission::Projected)
        }
    }
}

fn script() -> Vec<Call> {
    use Call::*;
    vec![
        Start([0.0, 0.0]),
        Step(-1.0, Some([0.4, 0.0])),
        Step(-1.0, Some([0.45, 0.02])),
        Step(10.0, None),
        Start([1.0, 0.6]),
        Step(-1.0, Some([1.2, 0.6])),
        Step(-0.5, Some([1.1, 0.3])),
        End,
        Start([0.05, 0.0]),
        Step(-1.0, Some([-0.5, 0.5])),
        Step(10.0, None),
    ]
}

/// Compares the fast weight path with the projection path at a few probes.
fn assert_weights_current<K: Kernel<f64>, S: Storage<f64, D>>(l: &mut Learner<f64, K, S, D>, when: &str) {
    for x in [[1.0, 0.5], [0.2, -0.3], [0.45, 0.0]] {
        let by_weights = l.value_by_weights(&x).unwrap();
        let projected = l.value(&x).unwrap();
        assert!(
            (by_weights - projected).abs() <= 1e-9 * (1.0 + projected.abs()),
            "{when}: value_by_weights {by_weights} but value {projected}"
        );
    }
}

/// The weight cache must be invalidated by every change of the dictionary, including a
/// growth at episode start (which changes no observation), and the learner must not depend
/// on zero-filled storage: here every buffer starts as garbage.
#[test]
fn weights_follow_every_update_and_growth_on_garbage_storage() {
    for fill in [7.0, -3.0e5, f64::NAN] {
        for noise in [NoiseModel::Deterministic, NoiseModel::MonteCarlo] {
            let mut l: L<VecStorage<f64, D>> = Learner::new(gaussian(), config(noise), VecStorage::filled(16, fill));
            let mut clean: L<VecStorage<f64, D>> = Learner::new(gaussian(), config(noise), VecStorage::new(16));
            for (i, call) in script().into_iter().enumerate() {
                let (a, b) = (apply(&mut l, call).unwrap(), apply(&mut clean, call).unwrap());
                assert_eq!(a, b, "fill {fill}, call {i}");
                // Read the weights after every call (caching them), then check them.
                let _ = l.weights().unwrap();
                assert_weights_current(&mut l, &format!("fill {fill}, {noise:?}, after call {i} ({call:?})"));
            }
            assert_eq!(snapshot(&mut l), snapshot(&mut clean), "garbage in the buffers must not matter (fill {fill})");
        }
    }
}

/// Storage whose views can report different capacities from call to call.
struct Fickle {
    inner: VecStorage<f64, D>,
    dictionary: Vec<[f64; D]>,
    tags: Vec<u16>,
    cholesky: Vec<f64>,
    covariance: Vec<f64>,
    vectors: Vec<Vec<f64>>,
    read_capacity: Rc<Cell<usize>>,
    write_capacity: Rc<Cell<usize>>,
}

impl Fickle {
    fn new(capacity: usize) -> (Self, Rc<Cell<usize>>, Rc<Cell<usize>>) {
        let (r, w) = (Rc::new(Cell::new(capacity)), Rc::new(Cell::new(capacity)));
        let s = Fickle {
            inner: VecStorage::new(1),
            dictionary: vec![[0.0; D]; capacity],
            tags: vec![0; capacity],
            cholesky: vec![0.0; packed_len(capacity)],
            covariance: vec![0.0; packed_len(capacity)],
            vectors: (0..VECTOR_COUNT).map(|_| vec![0.0; capacity]).collect(),
            read_capacity: r.clone(),
            write_capacity: w.clone(),
        };
        (s, r, w)
    }
}

impl Storage<f64, D> for Fickle {
    fn buffers(&self) -> Option<Buffers<'_, f64, D>> {
        let c = self.read_capacity.get();
        let v: Vec<&[f64]> = self.vectors.iter().map(|v| &v[..c]).collect();
        let _ = &self.inner;
        Buffers::new(
            c,
            &self.dictionary[..c],
            &self.tags[..c],
            &self.cholesky[..packed_len(c)],
            &self.covariance[..packed_len(c)],
            v.try_into().ok()?,
        )
    }
    fn buffers_mut(&mut self) -> Option<BuffersMut<'_, f64, D>> {
        let c = self.write_capacity.get();
        let v: Vec<&mut [f64]> = self.vectors.iter_mut().map(|v| &mut v[..c]).collect();
        BuffersMut::new(
            c,
            &mut self.dictionary[..c],
            &mut self.tags[..c],
            &mut self.cholesky[..packed_len(c)],
            &mut self.covariance[..packed_len(c)],
            v.try_into().ok()?,
        )
    }
}

#[test]
fn inconsistent_storage_is_an_error_never_a_panic() {
    let far = |i: usize| [i as f64 * 2.0, 0.0];
    // The read-only views claim 8 points, the mutable ones 2: growth follows the views it
    // writes through, so the dictionary stops at 2.
    let (s, _, write) = Fickle::new(8);
    write.set(2);
    let mut l: L<Fickle> = Learner::new(gaussian(), config(NoiseModel::Deterministic), s);
    assert_eq!(l.capacity(), 8);
    l.start_episode(&far(0)).unwrap();
    assert_eq!(l.observe(-1.0, Next::State(&far(1))), Ok(Admission::Added { index: 1 }));
    assert_eq!(l.observe(-1.0, Next::State(&far(2))), Ok(Admission::CapacityFull));
    assert_eq!(l.len(), 2);

    // Views that shrink below the dictionary: every operation fails with a typed error.
    let (s, read, write) = Fickle::new(8);
    let mut l: L<Fickle> = Learner::new(gaussian(), config(NoiseModel::MonteCarlo), s);
    l.start_episode(&far(0)).unwrap();
    l.observe(-1.0, Next::State(&far(1))).unwrap();
    l.observe(-1.0, Next::State(&far(2))).unwrap();
    assert_eq!(l.len(), 3);
    write.set(2);
    assert_eq!(l.observe(-1.0, Next::State(&far(3))), Err(LearnError::Storage));
    assert_eq!(l.observe(-1.0, Next::Terminal), Err(LearnError::Storage));
    assert_eq!(l.start_episode(&far(4)), Err(LearnError::Storage));
    assert_eq!(l.posterior(&far(1)).map(|_| ()), Err(LearnError::Storage));
    assert_eq!(l.value_by_weights(&far(1)), Err(LearnError::Storage));
    assert!(l.last_observation_row().is_none());
    read.set(2);
    assert_eq!(l.dictionary_point(0), None);
    assert_eq!(l.dictionary_mean(2), None);
    assert_eq!(l.cholesky_entry(1, 1), None);
    let options = FreezeOptions { scalar: ScalarKind::F64, include_variance: true, task_fingerprint: None };
    let mut out = vec![0u8; 4096];
    assert_eq!(l.freeze_into(options, &mut out, &mut [0.0; 8]), Err(FreezeError::Storage));
    // Restored views: the learner is intact and carries on.
    read.set(8);
    write.set(8);
    assert_eq!(l.len(), 3);
    l.observe(-1.0, Next::State(&far(3))).unwrap();
    assert_eq!(l.len(), 4);
}

/// A step that fails numerically must leave the learner exactly as it was: compared bit for
/// bit with a twin that never saw the failing call, both then and after continuing.
#[test]
fn a_failed_step_is_rolled_back_exactly() {
    // Prior variance 100 and σ² = 1, with a start state projected with a = 0.1 (ν close to
    // k(x,x) keeps it out of the dictionary): the row h is small, s = σ² + hᵀS̃h ≈ 2, so the
    // step r/s stays finite for r = f64::MAX, but the applied step·q (q = S̃h ≈ 10) overflows.
    let kernel = Gaussian { length_scale: 0.5, amplitude: 100.0 };
    let c01 = (10.0f64.ln() / 2.0).sqrt(); // exp(−2d²) = 0.1
    let prefix = [Call::Start([0.0, 0.0]), Call::End, Call::Start([c01, 0.0])];
    let failing = [
        ("growth step", Call::Step(f64::MAX, Some([0.0, 5.0]))),
        ("terminal step", Call::Step(f64::MAX, None)),
        ("projected step", Call::Step(-f64::MAX, Some([-c01, 0.0]))),
    ];
    let rest = [
        Call::Step(-1.0, Some([0.5, 0.5])),
        Call::Step(-1.0, Some([0.0, 5.0])),
        Call::Step(2.0, None),
        Call::Start([0.2, 0.0]),
        Call::Step(-1.0, Some([5.0, 5.0])),
    ];
    for noise in [NoiseModel::Deterministic, NoiseModel::MonteCarlo] {
        let cfg = LearnerConfig { discount: 0.1, noise_variance: 1.0, ald_threshold: 99.5, noise };
        for (what, call) in failing {
            let mut l: Learner<f64, _, _, D> = Learner::new(kernel, cfg, VecStorage::new(4));
            let mut twin: Learner<f64, _, _, D> = Learner::new(kernel, cfg, VecStorage::new(4));
            for c in prefix {
                apply(&mut l, c).unwrap();
                apply(&mut twin, c).unwrap();
            }
            assert_eq!(l.len(), 1, "the second start state is projected");
            l.observe(-1.0, Next::State(&[c01, 0.01])).unwrap();
            twin.observe(-1.0, Next::State(&[c01, 0.01])).unwrap();
            let before = snapshot(&mut l);
            assert!(l.last_observation_row().is_some());
            assert_eq!(apply(&mut l, call), Err(LearnError::NumericalFailure), "{noise:?}, {what}: must fail");
            assert!(l.last_observation_row().is_none(), "a failed step clears the reported row");
            assert_eq!(snapshot(&mut l), before, "{noise:?}, {what}: the learner changed");
            for c in rest {
                assert_eq!(apply(&mut l, c), apply(&mut twin, c), "{noise:?}, {what}: {c:?}");
                assert_eq!(snapshot(&mut l), snapshot(&mut twin), "{noise:?}, {what}: after {c:?}");
            }
        }
    }
}

/// Huge but finite rewards: either rejected with the learner unchanged, or accepted with a
/// finite posterior; never an `Ok` that leaves an infinity behind.
#[test]
fn huge_rewards_never_leave_a_non_finite_posterior() {
    let mut rejected = 0;
    for noise in [NoiseModel::Deterministic, NoiseModel::MonteCarlo] {
        for sigma2 in [0.01, 1.0, 5.0] {
            for reward in [1e300, f64::MAX / 4.0, f64::MAX, -f64::MAX] {
                let cfg = LearnerConfig { discount: 1.0, noise_variance: sigma2, ald_threshold: 1e-3, noise };
                let mut l: L<VecStorage<f64, D>> = Learner::new(gaussian(), cfg, VecStorage::new(8));
                l.start_episode(&[0.0, 0.0]).unwrap();
                l.observe(-1.0, Next::State(&[0.4, 0.0])).unwrap();
                let before = snapshot(&mut l);
                match l.observe(reward, Next::State(&[0.5, 0.1])) {
                    Ok(_) => {
                        for i in 0..l.len() {
                            assert!(
                                l.dictionary_mean(i).unwrap().is_finite(),
                                "μ̃ not finite after Ok (r = {reward:e})"
                            );
                            for j in 0..l.len() {
                                assert!(l.dictionary_covariance(i, j).unwrap().is_finite());
                            }
                        }
                    }
                    Err(e) => {
                        assert_eq!(e, LearnError::NumericalFailure);
                        assert_eq!(snapshot(&mut l), before);
                        rejected += 1;
                    }
                }
            }
        }
    }
    assert!(rejected > 0);
}

#[test]
fn non_finite_inputs_are_rejected_and_change_nothing() {
    let scaling = InputScaling::new([0.0; D], [1e10, 1.0]).unwrap();
    for noise in [NoiseModel::Deterministic, NoiseModel::MonteCarlo] {
        let mut l: L<VecStorage<f64, D>> = Learner::new(gaussian(), config(noise), VecStorage::new(8));
        let mut twin: L<VecStorage<f64, D>> = Learner::new(gaussian(), config(noise), VecStorage::new(8));
        l.set_scaling(scaling).unwrap();
        twin.set_scaling(scaling).unwrap();
        for call in [Call::Start([0.0, 0.0]), Call::Step(-1.0, Some([4e-11, 0.0]))] {
            apply(&mut l, call).unwrap();
            apply(&mut twin, call).unwrap();
        }
        let before = snapshot(&mut l);
        let bad = [
            Call::Step(f64::NAN, Some([0.0, 0.1])),
            Call::Step(f64::INFINITY, Some([0.0, 0.1])),
            Call::Step(f64::NEG_INFINITY, None),
            Call::Step(-1.0, Some([f64::NAN, 0.0])),
            Call::Step(-1.0, Some([0.0, f64::INFINITY])),
            // Finite, but infinite after scaling.
            Call::Step(-1.0, Some([1e300, 0.0])),
            Call::Start([f64::NAN, 0.0]),
            Call::Start([1e300, 0.0]),
        ];
        for call in bad {
            assert_eq!(apply(&mut l, call), Err(LearnError::NonFiniteInput), "{call:?}");
            assert_eq!(snapshot(&mut l), before, "{call:?} changed the learner");
        }
        assert!(l.in_episode(), "a rejected start leaves the running episode running");
        assert_eq!(l.posterior(&[f64::NAN, 0.0]).map(|_| ()), Err(LearnError::NonFiniteInput));
        assert_eq!(l.value_by_weights(&[1e300, 0.0]), Err(LearnError::NonFiniteInput));
        // The episode goes on exactly as in the twin.
        let next = Call::Step(-1.0, Some([2e-11, 0.3]));
        assert_eq!(apply(&mut l, next), apply(&mut twin, next));
        assert_eq!(snapshot(&mut l), snapshot(&mut twin));
    }
    // An input whose kernel value overflows (f32, unscaled) is a numerical failure.
    let cfg =
        LearnerConfig { discount: 1.0f32, noise_variance: 0.1, ald_threshold: 1e-3, noise: NoiseModel::Deterministic };
    let mut l: Learner<f32, Polynomial<f32>, VecStorage<f32, D>, D> =
        Learner::new(Polynomial::paper(), cfg, VecStorage::new(8));
    l.start_episode(&[0.1, 0.2]).unwrap();
    assert_eq!(l.observe(-1.0, Next::State(&[1e7, 0.0])), Err(LearnError::NumericalFailure));
    assert_eq!(l.len(), 1);
    assert_eq!(l.observe(-1.0, Next::State(&[0.3, 0.0])), Ok(Admission::Added { index: 1 }));
}

/// The reviewer's reproduction: with ν = 0 a revisited state has δ = rounding noise. f64
/// keeps the 3 distinct states; f32 used to add a 4th point whose pivot was noise.
fn revisits<T: Real>() -> (usize, u64, Vec<f64>) {
    let cfg = LearnerConfig {
        discount: T::ONE,
        noise_variance: T::from_f64(0.1),
        ald_threshold: T::ZERO,
        noise: NoiseModel::Deterministic,
    };
    let mut l = Learner::new(Polynomial::<T>::paper(), cfg, VecStorage::<T, 4>::new(32));
    let xs = [[0.3, -0.2, 0.5, 0.1], [0.31, -0.2, 0.5, 0.1], [0.3, -0.21, 0.5, 0.1]].map(|x| x.map(T::from_f64));
    l.start_episode(&xs[0]).unwrap();
    for k in 0..30 {
        l.observe(-T::ONE, Next::State(&xs[k % 3])).unwrap();
    }
    let means = xs.iter().map(|x| l.value(x).unwrap().to_f64()).collect();
    (l.len(), l.stats().guard_activations, means)
}

#[test]
fn rounding_noise_never_grows_the_dictionary() {
    let (m64, _, v64) = revisits::<f64>();
    let (m32, guards32, v32) = revisits::<f32>();
    assert_eq!(m64, 3);
    assert_eq!(m32, 3, "f32 must keep the same dictionary as f64");
    assert!(guards32 > 0, "refusals caused only by the rounding floor are counted as guards");
    for (a, b) in v32.iter().zip(&v64) {
        assert!((a - b).abs() <= 1e-4 * b.abs().max(1.0), "f32 {a} vs f64 {b}");
    }
}

/// (xᵀy)² has k(0, 0) = 0: the origin is a state of known value 0. It never joins the
/// dictionary (δ = 0), an episode may start there with an empty dictionary, and the learner
/// still equals the full batch posterior (in which the origin is a node of zero prior variance).
#[test]
fn a_kernel_that_vanishes_at_the_origin_is_handled() {
    let kernel = Polynomial { offset: 0.0, degree: 2, amplitude: 1.0 };
    assert!(kernel.validate().is_ok());
    let origin = [0.0; D];
    for noise in [NoiseModel::Deterministic, NoiseModel::MonteCarlo] {
        for gamma in [1.0, 0.9] {
            let cfg = LearnerConfig { discount: gamma, noise_variance: 0.1, ald_threshold: 0.0, noise };
            let mut l: Learner<f64, _, VecStorage<f64, D>, D> = Learner::new(kernel, cfg, VecStorage::new(16));
            let episodes = vec![
                common::Episode {
                    states: vec![origin, [0.5, 0.2], origin, [-0.3, 0.4]],
                    rewards: vec![-1.0, -1.0, -1.0, 5.0],
                    terminal: true,
                },
                common::Episode {
                    states: vec![[0.2, -0.6], origin, [0.1, 0.1]],
                    rewards: vec![-1.0, -2.0],
                    terminal: false,
                },
            ];
            for e in &episodes {
                let first = l.start_episode(&e.states[0]).unwrap();
                if e.states[0] == origin {
                    assert_eq!(first, Admission::Projected, "the origin never joins");
                }
                for t in 0..e.transitions() {
                    let a = match e.states.get(t + 1) {
                        Some(x) => l.observe(e.rewards[t], Next::State(x)).unwrap(),
                        None => l.observe(e.rewards[t], Next::Terminal).unwrap(),
                    };
                    if e.states.get(t + 1) == Some(&origin) {
                        assert_eq!(a, Admission::Projected);
                    }
                }
                l.end_episode();
            }
            let p = l.posterior(&origin).unwrap();
            assert_eq!((p.mean, p.variance), (0.0, 0.0), "V(0) = 0 with certainty");
            // (xᵀy)² on ℝ² spans 3 monomials, so ν = 0 keeps at most 3 points.
            assert!(l.len() <= 3);
            let points = common::all_states(&episodes);
            let k = |a: &[f64], b: &[f64]| kernel.eval(a, b);
            let h = transition_matrix(&episodes, gamma);
            let (alpha, c) =
                batch_posterior(&h, &gram(&points, &k), &noise_covariance(&h, 0.1, noise), &rewards(&episodes));
            for x in uniform_points::<D>(4, 10, 1.0) {
                let kx = DVector::from_iterator(points.len(), points.iter().map(|p| k(p, &x)));
                let (mean, var) = (kx.dot(&alpha), k(&x, &x) - (kx.transpose() * &c * &kx)[(0, 0)]);
                let p = l.posterior(&x).unwrap();
                assert!(
                    (p.mean - mean).abs() <= 1e-9 * (1.0 + mean.abs()),
                    "{noise:?} γ = {gamma}: {} vs {mean}",
                    p.mean
                );
                assert!(
                    (p.variance - var).abs() <= 1e-9 * (1.0 + var.abs()),
                    "{noise:?} γ = {gamma}: {} vs {var}",
                    p.variance
                );
            }
        }
    }
}

#[test]
fn sizes_and_indices_never_overflow() {
    // Capacities beyond u16 are rejected before any packed-length arithmetic.
    for capacity in [0, 65536, usize::MAX / 2, usize::MAX] {
        let v: [&[f32]; VECTOR_COUNT] = [&[]; VECTOR_COUNT];
        assert!(Buffers::<f32, 1>::new(capacity, &[], &[], &[], &[], v).is_none(), "capacity {capacity}");
        let mut backing: [[f32; 0]; VECTOR_COUNT] = [[]; VECTOR_COUNT];
        let [a, b, c, d, e, f, g, h] = &mut backing;
        let v: [&mut [f32]; VECTOR_COUNT] = [a, b, c, d, e, f, g, h];
        assert!(BuffersMut::<f32, 1>::new(capacity, &mut [], &mut [], &mut [], &mut [], v).is_none());
    }
    for m in [0usize, 1, 2, 3, 65535, 65536, 1 << 31, (1 << 32) + 1, usize::MAX / 2, usize::MAX - 1, usize::MAX] {
        let exact = m as u128 * (m as u128 + 1) / 2;
        assert_eq!(checked_packed_len(m).map(|p| p as u128), (exact <= usize::MAX as u128).then_some(exact), "m = {m}");
    }
    // The largest capacity's packed length fits a 32-bit usize.
    assert!(packed_len(65535) <= u32::MAX as usize);

    // Frozen-model accessors with absurd indices return None instead of reading a wrapped offset.
    let mut l: L<VecStorage<f64, D>> = Learner::new(gaussian(), config(NoiseModel::Deterministic), VecStorage::new(8));
    l.start_episode(&[0.1, 0.2]).unwrap();
    l.observe(-1.0, Next::State(&[0.8, -0.1])).unwrap();
    l.observe(10.0, Next::Terminal).unwrap();
    let options = FreezeOptions { scalar: ScalarKind::F32, include_variance: false, task_fingerprint: None };
    let mut bytes = vec![0u8; l.frozen_len(options).unwrap()];
    l.freeze_into(options, &mut bytes, &mut [0.0; 8]).unwrap();
    let model = FrozenModel::<f32, D>::parse(&bytes).unwrap();
    assert!(model.weight(1).is_some() && model.weight(2).is_none());
    assert_eq!(model.dictionary_value(0, 0), Some(0.1));
    for i in [1usize << (usize::BITS - 2), 1 << (usize::BITS - 3), usize::MAX / 4 + 1, usize::MAX] {
        assert_eq!(model.weight(i), None, "weight({i})");
        assert_eq!(model.dictionary_value(i, 0), None, "dictionary_value({i}, 0)");
        assert_eq!(model.dictionary_value(i, 1), None, "dictionary_value({i}, 1)");
    }
    assert_eq!(model.dictionary_value(0, usize::MAX), None);
    // Coordinate D of point 0 would be coordinate 0 of point 1.
    assert_eq!(model.dictionary_value(1, 0), Some(0.8));
    assert_eq!(model.dictionary_value(0, D), None);
}

fn fill_and_snapshot<S: Storage<f64, D>>(l: &mut L<S>) -> Snapshot {
    for call in script() {
        apply(l, call).unwrap();
    }
    snapshot(l)
}

/// Storage can live apart from the learner, borrowed through `&mut S` or `&mut dyn Storage`
/// (for example a zero-initialised `.bss` static on a microcontroller), with the same results.
#[test]
fn borrowed_storage_behaves_like_owned_storage() {
    const M: usize = 16;
    static STORAGE: Mutex<ArrayStorage<f64, D, M, { packed_len(M) }>> = Mutex::new(ArrayStorage::new());
    let cfg = config(NoiseModel::MonteCarlo);
    let mut owned: L<ArrayStorage<f64, D, M, { packed_len(M) }>> = Learner::new(gaussian(), cfg, ArrayStorage::new());
    let expected = fill_and_snapshot(&mut owned);

    let mut guard = STORAGE.lock().unwrap();
    let mut borrowed: L<&mut ArrayStorage<f64, D, M, { packed_len(M) }>> = Learner::new(gaussian(), cfg, &mut *guard);
    assert_eq!(borrowed.capacity(), M);
    assert_eq!(fill_and_snapshot(&mut borrowed), expected);

    let mut heap = VecStorage::<f64, D>::filled(M, 1.5);
    let dynamic: &mut dyn Storage<f64, D> = &mut heap;
    let mut behind_dyn: L<&mut dyn Storage<f64, D>> = Learner::new(gaussian(), cfg, dynamic);
    assert_eq!(fill_and_snapshot(&mut behind_dyn), expected);
}

/// `reset` empties the learner in place and keeps kernel, configuration and scaling: the same
/// data then gives exactly what a fresh learner gives.
#[test]
fn reset_empties_the_learner_in_place() {
    let scaling = InputScaling::new([0.1, -0.1], [1.5, 0.8]).unwrap();
    let cfg = config(NoiseModel::MonteCarlo);
    let mut fresh: L<VecStorage<f64, D>> = Learner::new(gaussian(), cfg, VecStorage::new(16));
    fresh.set_scaling(scaling).unwrap();
    let expected = fill_and_snapshot(&mut fresh);

    let mut l: L<VecStorage<f64, D>> = Learner::new(gaussian(), cfg, VecStorage::new(16));
    l.set_scaling(scaling).unwrap();
    // Different data first, so that the buffers hold stale values when reset.
    for e in random_episodes::<D>(3, 6, 5, 0.4) {
        l.start_episode(&e.states[0]).unwrap();
        for t in 0..e.transitions() {
            match e.states.get(t + 1) {
                Some(x) => l.observe(e.rewards[t], Next::State(x)).unwrap(),
                None => l.observe(e.rewards[t], Next::Terminal).unwrap(),
            };
        }
    }
    let _ = l.weights().unwrap();
    assert!(l.len() > 3);
    l.start_episode(&[0.3, 0.3]).unwrap();
    l.reset();
    assert!(l.is_empty() && !l.in_episode());
    assert_eq!(l.stats(), LearnerStats::default());
    assert!(l.last_observation_row().is_none());
    assert_eq!(l.observe(-1.0, Next::Terminal), Err(LearnError::NoActiveEpisode));
    assert_eq!((l.scaling(), l.config()), (&scaling, &cfg));
    assert_eq!(l.weights().unwrap().len(), 0);
    assert_eq!(fill_and_snapshot(&mut l), expected);

    // GPSARSA too.
    let make = || {
        GpSarsa::<f64, _, VecStorage<f64, D>, D>::new(
            gaussian(),
            ActionKernel { cross: 0.2 },
            2,
            cfg,
            VecStorage::new(16),
        )
    };
    let run = |q: &mut GpSarsa<f64, Gaussian<f64>, VecStorage<f64, D>, D>, shift: f64| {
        q.start_episode(&[shift, 0.0], 0).unwrap();
        q.observe(-1.0, NextPair::Pair(&[shift + 0.5, 0.1], 1)).unwrap();
        q.observe(5.0, NextPair::Terminal).unwrap();
        q.posterior(&[0.2, 0.0], 1).unwrap()
    };
    let mut q = make();
    run(&mut q, 0.7);
    q.reset();
    assert_eq!(q.learner().len(), 0);
    assert_eq!(run(&mut q, 0.0), run(&mut make(), 0.0));
}

#[test]
fn gpsarsa_without_actions_is_a_configuration_error() {
    let mut q = GpSarsa::<f64, _, VecStorage<f64, D>, D>::new(
        gaussian(),
        ActionKernel::independent(),
        0,
        config(NoiseModel::MonteCarlo),
        VecStorage::new(4),
    );
    assert_eq!(q.start_episode(&[0.0; D], 0), Err(LearnError::Config(ConfigError::ActionCount)));
    assert_eq!(q.learner().len(), 0);
    assert!(!ConfigError::ActionCount.to_string().is_empty());
}

/// The counters count what the docs say, and an empty learner predicts the prior.
#[test]
fn counters_and_the_empty_learner() {
    let mut l: L<VecStorage<f64, D>> = Learner::new(gaussian(), config(NoiseModel::MonteCarlo), VecStorage::new(3));
    let x = [0.3, -0.2];
    let prior = gaussian().eval(&x, &x);
    let p = l.posterior(&x).unwrap();
    assert_eq!((p.mean, p.variance), (0.0, prior), "no data: the prior");
    assert_eq!((l.value(&x), l.value_by_weights(&x)), (Ok(0.0), Ok(0.0)));
    let mut admissions = vec![];
    for call in script() {
        admissions.push(apply(&mut l, call).unwrap());
    }
    let stats = l.stats();
    let count = |f: fn(&Admission) -> bool| admissions.iter().filter(|a| f(a)).count() as u64;
    assert_eq!(stats.episodes, 3);
    assert_eq!(stats.transitions, 7);
    assert_eq!(stats.additions, count(|a| matches!(a, Admission::Added { .. })));
    assert_eq!(stats.additions as usize, l.len());
    assert_eq!(stats.capacity_refusals, count(|a| *a == Admission::CapacityFull));
    assert!(stats.capacity_refusals >= 2, "capacity 3 refuses growth, also at an episode start");
    assert_eq!(admissions[4], Admission::CapacityFull, "the second episode starts at a refused state");
    assert_eq!(stats.guard_activations, 0);
}

/// The ALD test is δ > ν, at episode starts as at steps: with a one-point dictionary {0} in
/// one dimension, δ(x) = a·(1 − exp(−x²/ℓ²)) in closed form, so states just above and just
/// below the threshold can be placed exactly.
#[test]
fn the_ald_threshold_is_the_same_at_starts_and_steps() {
    let (a, l, nu) = (1.0f64, 0.5f64, 0.01f64);
    let kernel = Gaussian { length_scale: l, amplitude: a };
    // δ(x) = target  ⇔  x = ℓ·√(−ln(1 − target/a)).
    let at = |target: f64| [l * (-(1.0 - target / a).ln()).sqrt()];
    let cfg = LearnerConfig { discount: 1.0, noise_variance: 0.1, ald_threshold: nu, noise: NoiseModel::Deterministic };
    for (target, joins) in [(1.2 * nu, true), (1.9 * nu, true), (0.8 * nu, false), (0.5 * nu, false)] {
        let x = at(target);
        assert!((a * (1.0 - (-x[0] * x[0] / (l * l)).exp()) - target).abs() < 1e-12);
        let expected = if joins { Admission::Added { index: 1 } } else { Admission::Projected };
        // At an episode start.
        let mut s: Learner<f64, _, VecStorage<f64, 1>, 1> = Learner::new(kernel, cfg, VecStorage::new(4));
        s.start_episode(&[0.0]).unwrap();
        s.end_episode();
        assert_eq!(s.start_episode(&x), Ok(expected), "start at δ = {target}");
        // At a step.
        let mut t: Learner<f64, _, VecStorage<f64, 1>, 1> = Learner::new(kernel, cfg, VecStorage::new(4));
        t.start_episode(&[0.0]).unwrap();
        assert_eq!(t.observe(-1.0, Next::State(&x)), Ok(expected), "step to δ = {target}");
        // With a full dictionary a passing state is refused, not projected.
        let mut f: Learner<f64, _, VecStorage<f64, 1>, 1> = Learner::new(kernel, cfg, VecStorage::new(1));
        f.start_episode(&[0.0]).unwrap();
        let full = if joins { Admission::CapacityFull } else { Admission::Projected };
        assert_eq!(f.observe(-1.0, Next::State(&x)), Ok(full), "full, step to δ = {target}");
        f.end_episode();
        assert_eq!(f.start_episode(&x), Ok(full), "full, start at δ = {target}");
    }
}

/// Each hyper-parameter's range is closed or open at the end the docs say, and a learner
/// with a value outside reports that parameter's kind at the first episode, unchanged.
#[test]
fn each_configuration_range_is_checked_at_its_ends() {
    let base =
        LearnerConfig { discount: 1.0, noise_variance: 1.0, ald_threshold: 0.0, noise: NoiseModel::Deterministic };
    let above_one = f64::from_bits(1.0f64.to_bits() + 1);
    for (cfg, expected) in [
        (LearnerConfig { discount: 0.0, ..base }, Ok(())),
        (LearnerConfig { discount: 1.0, ..base }, Ok(())),
        (LearnerConfig { discount: above_one, ..base }, Err(ConfigError::Discount)),
        (LearnerConfig { discount: -f64::MIN_POSITIVE, ..base }, Err(ConfigError::Discount)),
        (LearnerConfig { noise_variance: f64::MIN_POSITIVE, ..base }, Ok(())),
        (LearnerConfig { noise_variance: f64::MAX, ..base }, Ok(())),
        (LearnerConfig { noise_variance: 0.0, ..base }, Err(ConfigError::NoiseVariance)),
        (LearnerConfig { noise_variance: f64::INFINITY, ..base }, Err(ConfigError::NoiseVariance)),
        (LearnerConfig { noise_variance: f64::NAN, ..base }, Err(ConfigError::NoiseVariance)),
        (LearnerConfig { ald_threshold: 0.0, ..base }, Ok(())),
        (LearnerConfig { ald_threshold: f64::MAX, ..base }, Ok(())),
        (LearnerConfig { ald_threshold: -f64::MIN_POSITIVE, ..base }, Err(ConfigError::AldThreshold)),
        (LearnerConfig { ald_threshold: f64::INFINITY, ..base }, Err(ConfigError::AldThreshold)),
        // Monte-Carlo noise takes σ⁴, which must stay finite (f64's largest is 1.8e308).
        (LearnerConfig { noise_variance: 1e154, noise: NoiseModel::MonteCarlo, ..base }, Ok(())),
        (
            LearnerConfig { noise_variance: 1e155, noise: NoiseModel::MonteCarlo, ..base },
            Err(ConfigError::NoiseVariance),
        ),
        (
            LearnerConfig { noise_variance: f64::MAX, noise: NoiseModel::MonteCarlo, ..base },
            Err(ConfigError::NoiseVariance),
        ),
    ] {
        assert_eq!(cfg.validate(), expected, "{cfg:?}");
        let mut l: L<VecStorage<f64, D>> = Learner::new(gaussian(), cfg, VecStorage::new(4));
        let started = l.start_episode(&[0.0; D]);
        match expected {
            Ok(()) => assert_eq!(started, Ok(Admission::Added { index: 0 }), "{cfg:?}"),
            Err(kind) => {
                assert_eq!(started, Err(LearnError::Config(kind)), "{cfg:?}");
                assert_eq!((l.len(), l.stats(), l.in_episode()), (0, LearnerStats::default(), false));
            }
        }
    }
    // A Monte-Carlo σ² near the largest accepted (≈ 1.34e154) also learns: steps, a terminal and a second
    // episode (with σ⁴ overflowing, every step had failed).
    let mc = LearnerConfig { noise_variance: 1e154, noise: NoiseModel::MonteCarlo, ..base };
    let mut l: L<VecStorage<f64, D>> = Learner::new(gaussian(), mc, VecStorage::new(8));
    l.start_episode(&[0.0; D]).unwrap();
    l.observe(-1.0, Next::State(&[0.3; D])).unwrap();
    l.observe(5.0, Next::Terminal).unwrap();
    l.start_episode(&[0.1; D]).unwrap();
    l.observe(-1.0, Next::State(&[0.6; D])).unwrap();
    assert!(l.posterior(&[0.3; D]).unwrap().mean.is_finite());
}

/// The dictionary holds scaled inputs, so the scaling may change only while it is empty.
#[test]
fn the_scaling_is_fixed_once_the_dictionary_has_a_point() {
    let doubled = InputScaling::new([0.0; D], [2.0; D]).unwrap();
    let mut l: L<VecStorage<f64, D>> = Learner::new(gaussian(), config(NoiseModel::Deterministic), VecStorage::new(4));
    assert_eq!(l.set_scaling(doubled), Ok(()));
    l.start_episode(&[0.5, 0.0]).unwrap();
    assert_eq!(l.set_scaling(InputScaling::identity()), Err(ConfigError::Scaling));
    assert_eq!(l.scaling(), &doubled);
    assert_eq!(l.dictionary_point(0), Some(&[1.0, 0.0]));
    l.reset();
    assert_eq!(l.set_scaling(InputScaling::identity()), Ok(()));
}

/// Index `len` is one past the dictionary even where the storage has room for it.
#[test]
fn dictionary_accessors_refuse_the_index_one_past_the_end() {
    let mut l: L<VecStorage<f64, D>> =
        Learner::new(gaussian(), config(NoiseModel::Deterministic), VecStorage::filled(4, 7.0));
    l.start_episode(&[0.1, 0.2]).unwrap();
    assert_eq!(l.len(), 1);
    assert_eq!(l.dictionary_point(0), Some(&[0.1, 0.2]));
    assert_eq!(l.dictionary_point(1), None);
    assert_eq!(l.dictionary_action(1), None);
    assert_eq!(l.dictionary_mean(1), None);
    assert_eq!(l.dictionary_covariance(1, 0), None);
    assert_eq!(l.cholesky_entry(1, 0), None);
}
