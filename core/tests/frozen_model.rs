//! Freezing and loading: round trips against the learner, typed errors for every kind of
//! malformed file, and a fuzz run of 100,000+ random and mutated byte strings.

mod common;

use common::{VecStorage, random_episodes, uniform_points};
use gptd_core::frozen::format::{HEADER_LEN, ModelHeader, TASK_FINGERPRINT_LEN};
use gptd_core::frozen::{min_relative_pivot, relative_pivot, validate};
use gptd_core::{
    ActionKernel, FreezeError, FreezeOptions, FrozenModel, Gaussian, GpSarsa, Kernel, Learner, LearnerConfig,
    ModelError, Next, NextPair, NoiseModel, Polynomial, PredictError, ScalarKind, Section, ShapeField, Storage,
};
use rand_core::{Rng, SeedableRng};
use rand_xoshiro::Xoshiro256PlusPlus;

const D: usize = 4;
type L64 = Learner<f64, Polynomial<f64>, VecStorage<f64, D>, D>;

fn config(noise: NoiseModel) -> LearnerConfig<f64> {
    LearnerConfig { discount: 0.95, noise_variance: 0.2, ald_threshold: 1e-3, noise }
}

fn trained() -> L64 {
    let mut l: L64 = Learner::new(
        Polynomial { offset: 1.0, degree: 3, amplitude: 0.5 },
        config(NoiseModel::Deterministic),
        VecStorage::new(40),
    );
    l.set_scaling(gptd_core::InputScaling::new([0.1, -0.2, 0.0, 0.3], [1.5, 0.8, 1.0, 2.0]).unwrap()).unwrap();
    for e in random_episodes::<D>(5, 10, 6, 0.3) {
        l.start_episode(&e.states[0]).unwrap();
        for t in 0..e.transitions() {
            match e.states.get(t + 1) {
                Some(x) => l.observe(e.rewards[t], Next::State(x)).unwrap(),
                None => l.observe(e.rewards[t], Next::Terminal).unwrap(),
            };
        }
    }
    l
}

type G64 = Learner<f64, Gaussian<f64>, VecStorage<f64, D>, D>;

fn trained_gaussian(noise: NoiseModel) -> G64 {
    let mut l: G64 = Learner::new(Gaussian { length_scale: 0.6, amplitude: 2.5 }, config(noise), VecStorage::new(40));
    l.set_scaling(gptd_core::InputScaling::new([0.1, -0.2, 0.0, 0.3], [1.5, 0.8, 1.0, 2.0]).unwrap()).unwrap();
    for e in random_episodes::<D>(15, 10, 6, 0.3) {
        l.start_episode(&e.states[0]).unwrap();
        for t in 0..e.transitions() {
            match e.states.get(t + 1) {
                Some(x) => l.observe(e.rewards[t], Next::State(x)).unwrap(),
                None => l.observe(e.rewards[t], Next::Terminal).unwrap(),
            };
        }
    }
    l
}

fn freeze<K: Kernel<f64>, S: Storage<f64, D>>(
    l: &Learner<f64, K, S, D>,
    scalar: ScalarKind,
    include_variance: bool,
) -> Vec<u8> {
    let options = FreezeOptions { scalar, include_variance, task_fingerprint: None };
    let mut out = vec![0u8; l.frozen_len(options).unwrap()];
    let mut scratch = vec![0.0; l.len()];
    let n = l.freeze_into(options, &mut out, &mut scratch).unwrap();
    assert_eq!(n, out.len());
    assert_eq!(options.model_len(D, l.len()), Some(n), "the size known in advance is the size written");
    out
}

fn sarsa_model() -> Vec<u8> {
    let mut q: GpSarsa<f32, Polynomial<f32>, VecStorage<f32, D>, D> = GpSarsa::new(
        Polynomial::paper(),
        ActionKernel { cross: 0.25 },
        3,
        LearnerConfig { discount: 1.0, noise_variance: 0.3, ald_threshold: 1e-2, noise: NoiseModel::MonteCarlo },
        VecStorage::new(30),
    );
    for (i, e) in random_episodes::<D>(9, 6, 5, 0.3).iter().enumerate() {
        let cast = |x: &[f64; D]| x.map(|v| v as f32);
        q.start_episode(&cast(&e.states[0]), i % 3).unwrap();
        for t in 0..e.transitions() {
            match e.states.get(t + 1) {
                Some(x) => q.observe(e.rewards[t] as f32, NextPair::Pair(&cast(x), (t + i) % 3)).unwrap(),
                None => q.observe(e.rewards[t] as f32, NextPair::Terminal).unwrap(),
            };
        }
    }
    let options = FreezeOptions { scalar: ScalarKind::F32, include_variance: true, task_fingerprint: None };
    let mut out = vec![0u8; q.frozen_len(options).unwrap()];
    q.freeze_into(options, &mut out, &mut [0.0; 30]).unwrap();
    assert_eq!(options.state_action_model_len(D, q.learner().len()), Some(out.len()));
    // The frozen Q-values agree with the learner's.
    let model = FrozenModel::<f32, D>::parse(&out).unwrap();
    for x in uniform_points::<D>(1, 5, 1.0) {
        let x = x.map(|v| v as f32);
        for a in 0..3 {
            let (m, l) = (model.q_value(&x, a).unwrap(), q.q_value(&x, a).unwrap());
            assert!((m - l).abs() <= 1e-3 * (1.0 + l.abs()), "frozen Q {m} vs learner {l}");
        }
    }
    out
}

#[test]
fn model_len_bounds_every_model_up_to_capacity_and_refuses_overflow() {
    let l = trained();
    for (scalar, include_variance, task_fingerprint) in
        [(ScalarKind::F32, false, None), (ScalarKind::F64, true, Some(7)), (ScalarKind::F32, true, Some(0))]
    {
        let options = FreezeOptions { scalar, include_variance, task_fingerprint };
        assert_eq!(options.model_len(D, l.len()), Some(l.frozen_len(options).unwrap()));
        let at_capacity = options.model_len(D, l.capacity()).unwrap();
        let mut previous = 0;
        for m in 1..=l.capacity() {
            let len = options.model_len(D, m).unwrap();
            assert!(previous < len && len <= at_capacity);
            assert!(options.model_len(D, m).unwrap() < options.state_action_model_len(D, m).unwrap());
            previous = len;
        }
        assert_eq!(options.model_len(usize::MAX / 2, 1), None);
        assert_eq!(options.model_len(D, usize::MAX), None);
        assert_eq!(options.state_action_model_len(1, usize::MAX / 4), None);
    }
}

#[test]
fn frozen_f64_model_reproduces_the_learner() {
    let mut l = trained();
    let bytes = freeze(&l, ScalarKind::F64, true);
    let model = FrozenModel::<f64, D>::parse(&bytes).unwrap();
    assert_eq!(model.len(), l.len());
    let mut scratch = vec![0.0; model.len()];
    for x in uniform_points::<D>(2, 30, 1.2) {
        let p = l.posterior(&x).unwrap();
        let v = model.value(&x).unwrap();
        assert!((v - p.mean).abs() <= 1e-9 * (1.0 + p.mean.abs()), "{v} vs {}", p.mean);
        let var = model.variance(&x, &mut scratch).unwrap();
        assert!((var - p.variance).abs() <= 1e-9 * (1.0 + p.variance), "{var} vs {}", p.variance);
    }
    let h = ModelHeader::parse(&bytes).unwrap();
    assert_eq!((h.dimension, h.dictionary_len, h.scalar), (D as u32, l.len() as u32, ScalarKind::F64));
    // The lookahead of a frozen controller discounts with the header's γ.
    assert_eq!(h.discount, config(NoiseModel::Deterministic).discount);
}

/// A learner with input scaling x ↦ (x − o)·s learns exactly what an unscaled learner learns
/// from the mapped inputs, and its frozen model answers the same: the scaling is a change of
/// coordinates, applied once at every entry point.
#[test]
fn input_scaling_is_the_map_centre_then_scale() {
    let (offset, scale) = ([0.1, -0.2, 0.0, 0.3], [1.5, 0.8, 1.0, 2.0]);
    let map = |x: &[f64; D]| std::array::from_fn(|i| (x[i] - offset[i]) * scale[i]);
    let mut scaled = trained();
    let mut plain: L64 = Learner::new(
        Polynomial { offset: 1.0, degree: 3, amplitude: 0.5 },
        config(NoiseModel::Deterministic),
        VecStorage::new(40),
    );
    for e in random_episodes::<D>(5, 10, 6, 0.3) {
        plain.start_episode(&map(&e.states[0])).unwrap();
        for t in 0..e.transitions() {
            match e.states.get(t + 1) {
                Some(x) => plain.observe(e.rewards[t], Next::State(&map(x))).unwrap(),
                None => plain.observe(e.rewards[t], Next::Terminal).unwrap(),
            };
        }
    }
    assert_eq!(plain.len(), scaled.len());
    let bytes = freeze(&scaled, ScalarKind::F64, true);
    let model = FrozenModel::<f64, D>::parse(&bytes).unwrap();
    let mut scratch = vec![0.0; model.len()];
    let close = |a: f64, b: f64| (a - b).abs() <= 1e-9 * (1.0 + b.abs());
    for x in uniform_points::<D>(2, 30, 1.2) {
        let (p, q) = (scaled.posterior(&x).unwrap(), plain.posterior(&map(&x)).unwrap());
        assert!(close(p.mean, q.mean) && close(p.variance, q.variance), "{p:?} vs {q:?}");
        assert!(close(model.value(&x).unwrap(), q.mean));
        assert!(close(model.variance(&x, &mut scratch).unwrap(), q.variance));
    }
}

/// The Gaussian kernel's parameters travel through the f64 header (length scale in the
/// polynomial-offset slot, degree 0) and its pair statistic is the squared distance: both
/// must survive the round trip, in f64 (to rounding) and in f32.
#[test]
fn frozen_gaussian_model_round_trips() {
    for noise in [NoiseModel::Deterministic, NoiseModel::MonteCarlo] {
        let mut l = trained_gaussian(noise);
        assert!(l.len() > 5);
        let b64 = freeze(&l, ScalarKind::F64, true);
        let b32 = freeze(&l, ScalarKind::F32, true);
        let h = ModelHeader::parse(&b64).unwrap();
        assert_eq!(h.kernel, gptd_core::AnyKernel::Gaussian(Gaussian { length_scale: 0.6, amplitude: 2.5 }));
        assert_eq!(h.noise, noise);
        let (m64, m32) = (FrozenModel::<f64, D>::parse(&b64).unwrap(), FrozenModel::<f32, D>::parse(&b32).unwrap());
        assert_eq!(m64.kernel(), &gptd_core::AnyKernel::Gaussian(Gaussian { length_scale: 0.6, amplitude: 2.5 }));
        let (mut s64, mut s32) = (vec![0.0f64; m64.len()], vec![0.0f32; m32.len()]);
        let (mut err32, mut verr32, mut max_mean, mut max_var) = (0.0f64, 0.0f64, 0.0f64, 0.0f64);
        for x in uniform_points::<D>(8, 30, 1.0) {
            let p = l.posterior(&x).unwrap();
            let v = m64.value(&x).unwrap();
            assert!((v - p.mean).abs() <= 1e-9 * (1.0 + p.mean.abs()), "{noise:?}: {v} vs {}", p.mean);
            let var = m64.variance(&x, &mut s64).unwrap();
            assert!((var - p.variance).abs() <= 1e-9 * (1.0 + p.variance), "{noise:?}: {var} vs {}", p.variance);
            let x32 = x.map(|v| v as f32);
            err32 = err32.max((f64::from(m32.value(&x32).unwrap()) - p.mean).abs());
            verr32 = verr32.max((f64::from(m32.variance(&x32, &mut s32).unwrap()) - p.variance).abs());
            max_mean = max_mean.max(p.mean.abs());
            max_var = max_var.max(p.variance);
        }
        assert!(err32 <= 1e-4 * max_mean, "{noise:?}: f32 mean error {:e}", err32 / max_mean);
        assert!(verr32 <= 1e-3 * max_var, "{noise:?}: f32 variance error {:e}", verr32 / max_var);
    }
}

/// No query on a valid model returns NaN or infinity: values that overflow are a typed error.
#[test]
fn non_finite_predictions_are_typed_errors() {
    let good = freeze(&trained(), ScalarKind::F32, true);
    let layout = ModelHeader::parse(&good).unwrap().layout().unwrap();
    let x = [0.3f32, -0.1, 0.2, 0.5];
    let mut scratch = [0.0f32; 64];
    let edit = |at: usize, values: &[f32]| {
        let mut b = good.clone();
        for (i, v) in values.iter().enumerate() {
            b[at + 4 * i..at + 4 * i + 4].copy_from_slice(&v.to_le_bytes());
        }
        reseal(&mut b);
        b
    };
    let m = ModelHeader::parse(&good).unwrap().dictionary_len as usize;
    let huge_weights = edit(layout.weights, &vec![3e38; m]);
    let model = FrozenModel::<f32, D>::parse(&huge_weights).unwrap();
    assert_eq!(model.value(&x), Err(PredictError::NonFiniteResult));
    // Every covariance entry at 3e38 (a valid file: finite, non-negative diagonal): the
    // quadratic form overflows for some inputs, which must then be errors, never Ok(inf).
    let huge_covariance = edit(layout.covariance, &vec![3e38; layout.checksum.saturating_sub(layout.covariance) / 4]);
    let model = FrozenModel::<f32, D>::parse(&huge_covariance).unwrap();
    assert!(model.value(&x).unwrap().is_finite());
    let mut overflowed = 0;
    for probe in uniform_points::<D>(12, 40, 1.5) {
        match model.variance(&probe.map(|v| v as f32), &mut scratch) {
            Ok(v) => assert!(v.is_finite() && v >= 0.0),
            Err(e) => {
                assert_eq!(e, PredictError::NonFiniteResult);
                overflowed += 1;
            }
        }
    }
    assert!(overflowed > 0, "some variances overflow");
    // An input whose kernel value overflows f32.
    let model = FrozenModel::<f32, D>::parse(&good).unwrap();
    assert_eq!(model.value(&[1e20, 0.0, 0.0, 0.0]), Err(PredictError::NonFiniteResult));
    assert_eq!(model.variance(&[1e20, 0.0, 0.0, 0.0], &mut scratch), Err(PredictError::NonFiniteResult));
    assert!(!PredictError::NonFiniteResult.to_string().is_empty());

    let sarsa = sarsa_model();
    let sl = ModelHeader::parse(&sarsa).unwrap().layout().unwrap();
    let mut b = sarsa.clone();
    for i in 0..4 {
        b[sl.weights + 4 * i..sl.weights + 4 * i + 4].copy_from_slice(&3e38f32.to_le_bytes());
    }
    reseal(&mut b);
    let q = FrozenModel::<f32, D>::parse(&b).unwrap();
    assert_eq!(q.q_value(&x, 0), Err(PredictError::NonFiniteResult));
    let q = FrozenModel::<f32, D>::parse(&sarsa).unwrap();
    assert_eq!(q.q_variance(&[1e20, 0.0, 0.0, 0.0], 1, &mut scratch), Err(PredictError::NonFiniteResult));

    // A pivot negligible next to the others is rejected at parse time (it would make the
    // solves amplify rounding by 10¹² or more).
    let tiny_pivot = edit(layout.cholesky + 2 * 4, &[1e-30]);
    assert_eq!(FrozenModel::<f32, D>::parse(&tiny_pivot).map(|_| ()), Err(ModelError::OutOfRange(Section::Cholesky)));
}

/// The smallest pivot a file may hold is set by its stored type: a pivot of row 1 just above
/// `min_relative_pivot` times the largest of the others loads, one just below it is refused,
/// in f32 (10⁻⁴) and in f64 (10⁻⁹).
#[test]
fn the_smallest_pivot_a_file_may_hold_depends_on_its_scalar_type() {
    for (scalar, width) in [(ScalarKind::F32, 4), (ScalarKind::F64, 8)] {
        let good = freeze(&trained(), scalar, true);
        let header = ModelHeader::parse(&good).unwrap();
        let layout = header.layout().unwrap();
        let diagonal = |i: usize| layout.cholesky + width * (i * (i + 1) / 2 + i);
        let read = |at: usize| match scalar {
            ScalarKind::F32 => f64::from(f32::from_le_bytes(good[at..at + 4].try_into().unwrap())),
            ScalarKind::F64 => f64::from_le_bytes(good[at..at + 8].try_into().unwrap()),
        };
        let m = header.dictionary_len as usize;
        assert!(m >= 3, "a dictionary of {m}");
        let largest = (0..m).filter(|&i| i != 1).map(|i| read(diagonal(i))).fold(0.0, f64::max);
        let with_pivot = |ratio: f64| {
            let mut b = good.clone();
            let at = diagonal(1);
            match scalar {
                ScalarKind::F32 => b[at..at + 4].copy_from_slice(&((largest * ratio) as f32).to_le_bytes()),
                ScalarKind::F64 => b[at..at + 8].copy_from_slice(&(largest * ratio).to_le_bytes()),
            }
            reseal(&mut b);
            validate(&b).map(|_| b)
        };
        let bound = min_relative_pivot(scalar);
        assert_eq!(with_pivot(bound * 1.01).map(|_| ()), Ok(()), "{scalar:?}");
        assert_eq!(with_pivot(bound * 0.99).map(|_| ()), Err(ModelError::OutOfRange(Section::Cholesky)), "{scalar:?}");
        // relative_pivot reports the ratio the bound is checked against.
        let r = relative_pivot(&with_pivot(bound * 1.01).unwrap()).unwrap().unwrap();
        assert!((r / (bound * 1.01) - 1.0).abs() < 1e-6, "{scalar:?}: r = {r:e}");
        let unedited = relative_pivot(&good).unwrap().unwrap();
        let smallest = (0..m).map(|i| read(diagonal(i))).fold(f64::INFINITY, f64::min);
        assert_eq!(unedited, smallest / largest.max(read(diagonal(1))), "{scalar:?}");
        assert_eq!(relative_pivot(&freeze(&trained(), scalar, false)), Ok(None), "{scalar:?}");
    }
    // The refusal's message spells both bounds out (the firmware formats no floats).
    let message = ModelError::OutOfRange(Section::Cholesky).to_string();
    let f32_bound = format!("{:e} of it in f32", min_relative_pivot(ScalarKind::F32));
    let f64_bound = format!("{:e} in f64", min_relative_pivot(ScalarKind::F64));
    assert!(message.contains(&f32_bound) && message.contains(&f64_bound), "{f32_bound}, {f64_bound}: {message}");
}

/// The parser compares pivots in the stored type, and `relative_pivot` reports r in f64:
/// an f32 file with r at least 10⁻⁴ loads, and one that loads has r no more than 10⁻⁷
/// (relatively) below it, also for the f32 pivots within a rounding of the bound (10⁻⁴ is
/// not an f32 number); those are the files with r in the gap, which load.
#[test]
fn an_f32_file_loads_when_its_reported_pivot_ratio_meets_the_bound() {
    let good = freeze(&trained(), ScalarKind::F32, true);
    let header = ModelHeader::parse(&good).unwrap();
    let layout = header.layout().unwrap();
    let diagonal = |i: usize| layout.cholesky + 4 * (i * (i + 1) / 2 + i);
    let read = |i: usize| f32::from_le_bytes(good[diagonal(i)..diagonal(i) + 4].try_into().unwrap());
    let m = header.dictionary_len as usize;
    let largest_at = (0..m).max_by(|&a, &b| read(a).total_cmp(&read(b))).unwrap();
    let pivot_at = (largest_at + 1) % m;
    let bound = min_relative_pivot(ScalarKind::F32);
    let (mut in_the_gap, mut loaded, mut refused) = (0, 0, 0);
    // Pivots a few f32 steps either side of 10⁻⁴ times slightly different largest pivots.
    for k in 0..200u32 {
        let largest = f32::from_bits(read(largest_at).to_bits() + k);
        let near = (f64::from(largest) * bound) as f32;
        for step in -3i32..=3 {
            let pivot = f32::from_bits(near.to_bits().wrapping_add_signed(step));
            let mut b = good.clone();
            b[diagonal(largest_at)..diagonal(largest_at) + 4].copy_from_slice(&largest.to_le_bytes());
            b[diagonal(pivot_at)..diagonal(pivot_at) + 4].copy_from_slice(&pivot.to_le_bytes());
            reseal(&mut b);
            let r = f64::from(pivot) / f64::from(largest);
            match validate(&b) {
                Ok(_) => {
                    assert!(r >= bound * (1.0 - 1e-7), "r = {r:e} loads");
                    assert_eq!(relative_pivot(&b), Ok(Some(r)));
                    in_the_gap += usize::from(r < bound);
                    loaded += 1;
                }
                Err(e) => {
                    assert!(r < bound, "r = {r:e} refused: {e:?}");
                    assert_eq!(e, ModelError::OutOfRange(Section::Cholesky));
                    refused += 1;
                }
            }
        }
    }
    assert!(in_the_gap > 0 && loaded > 0 && refused > 0, "{in_the_gap} in the gap, {loaded} loaded, {refused} refused");
}

/// Freezing checks its own output with the parser's rules, so a model that freezes loads.
#[test]
fn freezing_validates_what_it_writes() {
    // An amplitude that is valid in f64 but 0 in f32.
    let mut l: L64 = Learner::new(
        Polynomial { offset: 1.0, degree: 2, amplitude: 1e-50 },
        config(NoiseModel::Deterministic),
        VecStorage::new(8),
    );
    l.start_episode(&[0.1, 0.2, 0.3, 0.4]).unwrap();
    l.observe(-1e-50, Next::Terminal).unwrap();
    let f64_model = freeze(&l, ScalarKind::F64, true);
    assert!(FrozenModel::<f64, D>::parse(&f64_model).is_ok());
    let options = FreezeOptions { scalar: ScalarKind::F32, include_variance: false, task_fingerprint: None };
    let mut out = vec![0u8; l.frozen_len(options).unwrap()];
    assert_eq!(l.freeze_into(options, &mut out, &mut [0.0; 8]), Err(FreezeError::Invalid(ModelError::InvalidKernel)));
    assert!(!FreezeError::Invalid(ModelError::InvalidKernel).to_string().is_empty());
}

#[test]
fn frozen_f32_mean_only_model_is_close_and_small() {
    let mut l = trained();
    let bytes = freeze(&l, ScalarKind::F32, false);
    let m = l.len();
    assert_eq!(bytes.len(), HEADER_LEN + (2 * D + m * D + m) * 4 + 4);
    let model = FrozenModel::<f32, D>::parse(&bytes).unwrap();
    let (mut max_err, mut max_value) = (0.0f64, 0.0f64);
    for x in uniform_points::<D>(3, 30, 1.2) {
        let p = l.posterior(&x).unwrap();
        let v = model.value(&x.map(|v| v as f32)).unwrap();
        max_err = max_err.max((f64::from(v) - p.mean).abs());
        max_value = max_value.max(p.mean.abs());
    }
    // f32 rounding of inputs, dictionary and weights costs parts in 1e5 of the value range
    // here, amplified by the cancellation in Σ α_i k_i (this kernel is barely regularised:
    // σ²/k(x,x) ≈ 1e-3). The spec measured 1e-5 to 5e-4 for such frozen f32 means.
    assert!(max_err / max_value <= 2e-4, "frozen f32 relative error {:e}", max_err / max_value);
    assert_eq!(model.variance(&[0.0; D], &mut [0.0; 64]), Err(gptd_core::PredictError::NoVariance));
    // The prior variance needs no factors: k(x̃, x̃) of the scaled input, here
    // 0.5·(x̃ · x̃ + 1)³, x̃ = (x − o)·s with the scaling set in `trained`.
    let x = [0.6, 0.2, -0.5, 0.9];
    let scaled: f64 = [(0.6 - 0.1) * 1.5, (0.2 + 0.2) * 0.8, -0.5 * 1.0, (0.9 - 0.3) * 2.0].iter().map(|v| v * v).sum();
    let prior = 0.5 * (scaled + 1.0f64).powi(3);
    let shipped = f64::from(model.prior_variance(&x.map(|v| v as f32)).unwrap());
    assert!((shipped - prior).abs() <= 1e-6 * prior, "{shipped} against {prior}");
    assert_eq!(model.prior_variance(&[f32::NAN, 0.0, 0.0, 0.0]), Err(gptd_core::PredictError::NonFiniteInput));
    assert_eq!(model.q_value(&[0.0; D], 0), Err(gptd_core::PredictError::WrongKind));
    assert_eq!(model.value(&[f32::NAN, 0.0, 0.0, 0.0]), Err(gptd_core::PredictError::NonFiniteInput));
}

fn freeze_with_fingerprint(l: &L64, fingerprint: u64) -> Vec<u8> {
    let options =
        FreezeOptions { scalar: ScalarKind::F32, include_variance: true, task_fingerprint: Some(fingerprint) };
    let mut out = vec![0u8; l.frozen_len(options).unwrap()];
    let n = l.freeze_into(options, &mut out, &mut vec![0.0; l.len()]).unwrap();
    assert_eq!(n, out.len());
    out
}

#[test]
fn a_task_fingerprint_is_stored_after_the_header_and_changes_nothing_else() {
    let l = trained();
    let plain = freeze(&l, ScalarKind::F32, true);
    let marked = freeze_with_fingerprint(&l, 0xfedc_ba98_7654_3210);
    assert_eq!(marked.len(), plain.len() + TASK_FINGERPRINT_LEN);
    let (h, layout) = gptd_core::frozen::validate(&marked).unwrap();
    assert_eq!(h.task_fingerprint, Some(0xfedc_ba98_7654_3210));
    assert_eq!(ModelHeader::parse(&plain).unwrap().task_fingerprint, None);
    assert_eq!(layout.scaling, HEADER_LEN + TASK_FINGERPRINT_LEN);
    assert_eq!(marked[64..72], 0xfedc_ba98_7654_3210_u64.to_le_bytes(), "little-endian after the header");
    assert_eq!(marked[..11], plain[..11]);
    assert_eq!(marked[11] & !8, plain[11], "flag bit 3 is the only header difference");
    assert_eq!(&marked[12..HEADER_LEN], &plain[12..HEADER_LEN]);
    assert_eq!(&marked[HEADER_LEN + 8..marked.len() - 4], &plain[HEADER_LEN..plain.len() - 4]);
    let (a, b) = (FrozenModel::<f32, D>::parse(&marked).unwrap(), FrozenModel::<f32, D>::parse(&plain).unwrap());
    let mut scratch = [0.0f32; 64];
    for x in uniform_points::<D>(4, 20, 1.2) {
        let x = x.map(|v| v as f32);
        assert_eq!(a.value(&x).unwrap().to_bits(), b.value(&x).unwrap().to_bits());
        assert_eq!(a.variance(&x, &mut scratch).unwrap().to_bits(), b.variance(&x, &mut scratch).unwrap().to_bits());
    }
    // Announced but cut off: the header parser asks for the fingerprint's bytes.
    assert_eq!(
        ModelHeader::parse(&marked[..HEADER_LEN + 3]),
        Err(ModelError::Truncated { needed: HEADER_LEN + TASK_FINGERPRINT_LEN, found: HEADER_LEN + 3 })
    );
    // Setting or clearing the flag alone shifts every section: the file is 8 bytes short or long.
    let mut flipped = plain.clone();
    flipped[11] |= 8;
    reseal(&mut flipped);
    assert!(matches!(FrozenModel::<f32, D>::parse(&flipped), Err(ModelError::Truncated { .. })));
    let mut cleared = marked.clone();
    cleared[11] &= !8;
    reseal(&mut cleared);
    assert!(matches!(FrozenModel::<f32, D>::parse(&cleared), Err(ModelError::TrailingBytes { .. })));
}

#[test]
fn freezing_reports_small_buffers_and_empty_learners() {
    let l = trained();
    let options = FreezeOptions { scalar: ScalarKind::F32, include_variance: true, task_fingerprint: None };
    let needed = l.frozen_len(options).unwrap();
    assert_eq!(Ok(needed), ModelHeader::parse(&freeze(&l, ScalarKind::F32, true)).unwrap().layout().map(|l| l.total));
    assert_eq!(
        l.freeze_into(options, &mut vec![0; needed - 1], &mut [0.0; 64]),
        Err(FreezeError::BufferTooSmall { needed })
    );
    assert_eq!(
        l.freeze_into(options, &mut vec![0; needed], &mut [0.0; 2]),
        Err(FreezeError::ScratchTooSmall { needed: l.len() })
    );
    let empty: L64 = Learner::new(Polynomial::paper(), config(NoiseModel::Deterministic), VecStorage::new(4));
    assert_eq!(empty.freeze_into(options, &mut vec![0; 4096], &mut [0.0; 4]), Err(FreezeError::EmptyDictionary));
}

/// Recomputes the trailing CRC so that a deliberate edit reaches the content checks.
fn reseal(bytes: &mut [u8]) {
    let n = bytes.len();
    let crc = crc::Crc::<u32>::new(&crc::CRC_32_ISO_HDLC).checksum(&bytes[..n - 4]);
    bytes[n - 4..].copy_from_slice(&crc.to_le_bytes());
}

#[test]
fn malformed_files_give_typed_errors() {
    let l = trained();
    let good = freeze(&l, ScalarKind::F32, true);
    let parse = |b: &[u8]| FrozenModel::<f32, D>::parse(b).map(|_| ());
    assert_eq!(parse(&good), Ok(()));
    assert_eq!(parse(&good[..10]), Err(ModelError::Truncated { needed: HEADER_LEN, found: 10 }));
    assert!(matches!(parse(&good[..good.len() - 1]), Err(ModelError::Truncated { .. })));
    let mut longer = good.clone();
    longer.push(0);
    assert!(matches!(parse(&longer), Err(ModelError::TrailingBytes { .. })));
    let mut bad = good.clone();
    bad[0] ^= 1;
    assert_eq!(parse(&bad), Err(ModelError::BadMagic));
    let mut bad = good.clone();
    bad[8] = 2;
    assert_eq!(parse(&bad), Err(ModelError::UnsupportedVersion(2)));
    let mut bad = good.clone();
    bad[10] = 3;
    assert_eq!(parse(&bad), Err(ModelError::UnknownScalar(3)));
    assert_eq!(
        FrozenModel::<f64, D>::parse(&good).map(|_| ()),
        Err(ModelError::ScalarMismatch { expected: 8, found: 4 })
    );
    assert_eq!(
        FrozenModel::<f32, 5>::parse(&good).map(|_| ()),
        Err(ModelError::DimensionMismatch { expected: 5, found: D as u32 })
    );
    let mut bad = good.clone();
    bad[11] |= 0x80;
    assert_eq!(parse(&bad), Err(ModelError::UnknownFlags(bad[11])));
    for at in 25..28 {
        let mut bad = good.clone();
        bad[at] = 1;
        reseal(&mut bad);
        assert_eq!(parse(&bad), Err(ModelError::ReservedBytes), "reserved byte {at}");
    }
    let mut bad = good.clone();
    bad[24] = 9;
    assert_eq!(parse(&bad), Err(ModelError::UnknownKernel(9)));
    let mut bad = good.clone();
    bad[28..32].copy_from_slice(&0u32.to_le_bytes());
    assert_eq!(parse(&bad), Err(ModelError::InvalidKernel));
    for discount in [f64::NAN, 1.5, -0.1] {
        let mut bad = good.clone();
        bad[56..64].copy_from_slice(&discount.to_le_bytes());
        assert_eq!(parse(&bad), Err(ModelError::InvalidDiscount), "discount {discount}");
    }
    assert!(ModelError::InvalidDiscount.to_string().contains("discount"));
    let mut bad = good.clone();
    bad[16..20].copy_from_slice(&0u32.to_le_bytes());
    assert_eq!(parse(&bad), Err(ModelError::InvalidShape(ShapeField::DictionaryLen(0))));
    assert!(ModelError::InvalidShape(ShapeField::DictionaryLen(0)).to_string().contains("dictionary size 0"));
    let mut bad = good.clone();
    bad[12..16].copy_from_slice(&0u32.to_le_bytes());
    assert_eq!(parse(&bad), Err(ModelError::InvalidShape(ShapeField::Dimension(0))));
    let mut bad = good.clone();
    bad[20..24].copy_from_slice(&3u32.to_le_bytes());
    assert!(matches!(parse(&bad), Err(ModelError::InvalidShape(ShapeField::ActionCount { found: 3, .. }))));
    let mut bad = good.clone();
    bad[16..20].copy_from_slice(&60000u32.to_le_bytes());
    assert!(matches!(parse(&bad), Err(ModelError::Truncated { .. })));
    let mut bad = good.clone();
    let last = bad.len() - 6;
    bad[last] ^= 0x10;
    assert!(matches!(parse(&bad), Err(ModelError::BadChecksum { .. })));

    // Content checks, reached by resealing the checksum after the edit.
    let layout = ModelHeader::parse(&good).unwrap().layout().unwrap();
    let put = |at: usize, v: f32| {
        let mut b = good.clone();
        b[at..at + 4].copy_from_slice(&v.to_le_bytes());
        reseal(&mut b);
        b
    };
    assert_eq!(parse(&put(layout.scaling + 4, f32::NAN)), Err(ModelError::NonFinite(Section::Scaling)));
    assert_eq!(parse(&put(layout.scaling + 4 * D, 0.0)), Err(ModelError::OutOfRange(Section::Scaling)));
    assert_eq!(parse(&put(layout.dictionary + 8, f32::INFINITY)), Err(ModelError::NonFinite(Section::Dictionary)));
    assert_eq!(parse(&put(layout.weights, f32::NAN)), Err(ModelError::NonFinite(Section::Weights)));
    assert_eq!(parse(&put(layout.cholesky, f32::NEG_INFINITY)), Err(ModelError::NonFinite(Section::Cholesky)));
    assert_eq!(parse(&put(layout.cholesky, -1.0)), Err(ModelError::OutOfRange(Section::Cholesky)));
    assert_eq!(parse(&put(layout.covariance, f32::NAN)), Err(ModelError::NonFinite(Section::Covariance)));
    assert_eq!(parse(&put(layout.covariance, -1.0)), Err(ModelError::OutOfRange(Section::Covariance)));

    // Every pivot zero: no pivot is small beside the largest, yet the factor is singular.
    let zero_factor = vec![0.0; (layout.covariance - layout.cholesky) / 4];
    let mut bad = good.clone();
    bad[layout.cholesky..layout.covariance]
        .copy_from_slice(&zero_factor.iter().flat_map(|v: &f32| v.to_le_bytes()).collect::<Vec<u8>>());
    reseal(&mut bad);
    assert_eq!(parse(&bad), Err(ModelError::OutOfRange(Section::Cholesky)));

    // Header fields at the edges of their ranges (the header is read before the checksum).
    let header_edit = |at: usize, value: &[u8]| {
        let mut b = good.clone();
        b[at..at + value.len()].copy_from_slice(value);
        b
    };
    assert_eq!(parse(&header_edit(8, &0u16.to_le_bytes())), Err(ModelError::UnsupportedVersion(0)));
    assert_eq!(
        parse(&header_edit(16, &65536u32.to_le_bytes())),
        Err(ModelError::InvalidShape(ShapeField::DictionaryLen(65536)))
    );
    // A state-value model has no action kernel.
    assert_eq!(parse(&header_edit(48, &0.5f64.to_le_bytes())), Err(ModelError::InvalidKernel));
    // A Gaussian kernel has no degree.
    let gaussian = freeze(&trained_gaussian(NoiseModel::Deterministic), ScalarKind::F32, true);
    assert_eq!(FrozenModel::<f32, D>::parse(&gaussian).map(|_| ()), Ok(()));
    let mut bad = gaussian.clone();
    bad[28..32].copy_from_slice(&3u32.to_le_bytes());
    assert_eq!(FrozenModel::<f32, D>::parse(&bad).map(|_| ()), Err(ModelError::InvalidKernel));

    let sarsa = sarsa_model();
    let parse_sarsa = |b: &[u8]| FrozenModel::<f32, D>::parse(b).map(|_| ());
    let sl = ModelHeader::parse(&sarsa).unwrap().layout().unwrap();
    let mut bad = sarsa.clone();
    bad[sl.actions..sl.actions + 4].copy_from_slice(&3u32.to_le_bytes());
    reseal(&mut bad);
    assert_eq!(parse_sarsa(&bad), Err(ModelError::OutOfRange(Section::Actions)));
    let mut bad = sarsa.clone();
    bad[20..24].copy_from_slice(&65536u32.to_le_bytes());
    assert_eq!(
        parse_sarsa(&bad),
        Err(ModelError::InvalidShape(ShapeField::ActionCount { found: 65536, state_action: true }))
    );
    // ρ valid in f64 but 1 once read as the model's f32: the actions would be one.
    let mut bad = sarsa.clone();
    bad[48..56].copy_from_slice(&(1.0f64 - 1e-9).to_le_bytes());
    reseal(&mut bad);
    assert!(ModelHeader::parse(&bad).is_ok());
    assert_eq!(parse_sarsa(&bad), Err(ModelError::InvalidKernel));
}

/// Queries that do not fit the model are typed errors, never a number or a panic.
#[test]
fn mismatched_queries_are_typed_errors() {
    let x = [0.3f32, -0.1, 0.2, 0.5];
    let value_bytes = freeze(&trained(), ScalarKind::F32, true);
    let value_model = FrozenModel::<f32, D>::parse(&value_bytes).unwrap();
    let sarsa_bytes = sarsa_model();
    let sarsa = FrozenModel::<f32, D>::parse(&sarsa_bytes).unwrap();
    let mut scratch = vec![0.0f32; value_model.len().max(sarsa.len())];
    assert_eq!(sarsa.variance(&x, &mut scratch), Err(PredictError::WrongKind));
    assert_eq!(sarsa.value(&x), Err(PredictError::WrongKind));
    assert_eq!(value_model.q_variance(&x, 0, &mut scratch), Err(PredictError::WrongKind));
    assert!(sarsa.q_variance(&x, 2, &mut scratch).is_ok());
    assert_eq!(sarsa.q_variance(&x, 3, &mut scratch), Err(PredictError::InvalidAction));
    assert_eq!(sarsa.q_value(&x, 3), Err(PredictError::InvalidAction));
    let m = value_model.len();
    assert_eq!(value_model.variance(&x, &mut scratch[..m - 1]), Err(PredictError::ScratchTooSmall { needed: m }));
    let m = sarsa.len();
    assert_eq!(sarsa.q_variance(&x, 0, &mut scratch[..m - 1]), Err(PredictError::ScratchTooSmall { needed: m }));
}

/// A learner with a stored value finite in f64 but not in f32 (here its input scaling's
/// offset, 1e39) is refused as such when frozen to f32: the narrowed value is checked, not
/// the wide one.
#[test]
fn values_that_overflow_f32_are_refused_when_frozen_to_it() {
    let mut l: L64 = Learner::new(Polynomial::paper(), config(NoiseModel::Deterministic), VecStorage::new(8));
    l.set_scaling(gptd_core::InputScaling::new([1e39, 0.0, 0.0, 0.0], [1.0; D]).unwrap()).unwrap();
    l.start_episode(&[1e39 + 1e24, 0.2, 0.3, 0.4]).unwrap();
    l.observe(-1.0, Next::Terminal).unwrap();
    assert!(FrozenModel::<f64, D>::parse(&freeze(&l, ScalarKind::F64, false)).is_ok());
    let options = FreezeOptions { scalar: ScalarKind::F32, include_variance: false, task_fingerprint: None };
    let mut out = vec![0u8; l.frozen_len(options).unwrap()];
    assert_eq!(l.freeze_into(options, &mut out, &mut [0.0; 8]), Err(FreezeError::NonFinite));
}

/// 100,000+ random and mutated inputs: the parser must never panic, and every input it
/// accepts must answer queries without panicking.
#[test]
fn parser_fuzz_never_panics() {
    let l = trained();
    let seeds = [
        freeze(&l, ScalarKind::F32, true),
        freeze(&l, ScalarKind::F32, false),
        freeze(&l, ScalarKind::F64, true),
        sarsa_model(),
        freeze(&trained_gaussian(NoiseModel::MonteCarlo), ScalarKind::F32, true),
        freeze_with_fingerprint(&l, 0x0123_4567_89ab_cdef),
    ];
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(0x5eed);
    let mut kinds = std::collections::HashSet::new();
    let mut accepted = 0usize;
    let cases = 120_000;
    for case in 0..cases {
        let base = &seeds[case % seeds.len()];
        let mut bytes = base.clone();
        match rng.next_u32() % 8 {
            0 => {
                let n = (rng.next_u32() % 600) as usize;
                bytes = (0..n).map(|_| rng.next_u32() as u8).collect();
                if n >= 8 && rng.next_u32() % 2 == 0 {
                    bytes[..8].copy_from_slice(b"GPTDMODL");
                }
            }
            1 => bytes.truncate((rng.next_u32() as usize) % (base.len() + 1)),
            2 => {
                for _ in 0..1 + rng.next_u32() % 8 {
                    let i = rng.next_u32() as usize % bytes.len();
                    bytes[i] ^= 1 << (rng.next_u32() % 8);
                }
            }
            3 => {
                let i = rng.next_u32() as usize % HEADER_LEN;
                bytes[i] = rng.next_u32() as u8;
                reseal(&mut bytes);
            }
            4 => {
                for _ in 0..1 + rng.next_u32() % 4 {
                    let i = rng.next_u32() as usize % bytes.len();
                    bytes[i] = rng.next_u32() as u8;
                }
                reseal(&mut bytes);
            }
            5 => {
                let i = HEADER_LEN + (rng.next_u32() as usize % (bytes.len() - HEADER_LEN - 4)) / 4 * 4;
                let special = [f32::NAN, f32::INFINITY, -1.0, 0.0, 1e30, -1e-30][rng.next_u32() as usize % 6];
                bytes[i..i + 4].copy_from_slice(&special.to_le_bytes());
                reseal(&mut bytes);
            }
            6 => {
                let extra = 1 + rng.next_u32() as usize % 64;
                bytes.extend((0..extra).map(|_| rng.next_u32() as u8));
            }
            _ => {
                let at = 12 + 4 * (rng.next_u32() as usize % 3);
                bytes[at..at + 4].copy_from_slice(&rng.next_u32().to_le_bytes());
                reseal(&mut bytes);
            }
        }
        let _ = ModelHeader::parse(&bytes);
        match FrozenModel::<f32, D>::parse(&bytes) {
            Ok(model) => {
                accepted += 1;
                let x = [0.3f32, -0.1, 0.2, 0.5];
                let mut scratch = [0.0f32; 64];
                // Whatever a query returns, it is never Ok(NaN) or Ok(inf).
                let answers = [
                    model.value(&x),
                    model.variance(&x, &mut scratch),
                    model.q_value(&x, 1),
                    model.q_variance(&x, 0, &mut scratch),
                ];
                for answer in answers.into_iter().flatten() {
                    assert!(answer.is_finite(), "a valid model answered {answer}");
                }
            }
            Err(e) => {
                kinds.insert(std::mem::discriminant(&e));
                let _ = e.to_string();
            }
        }
        if let Ok(model) = FrozenModel::<f64, D>::parse(&bytes) {
            accepted += 1;
            let _ = model.value(&[0.0; D]);
        }
    }
    assert!(accepted > 1000, "some mutations are harmless and must still parse ({accepted})");
    assert!(kinds.len() >= 14, "the fuzz run must reach most error kinds, reached {}", kinds.len());
}

/// ρ = 1 would make every action's value one GP: the header refuses it by itself, so a tool
/// that reads headers only ([`ModelHeader::parse`]) never sees such a model as valid; just
/// below 1 is a valid header.
#[test]
fn a_header_with_action_cross_correlation_one_is_refused() {
    let sarsa = sarsa_model();
    let with_cross = |cross: f64| {
        let mut b = sarsa.clone();
        b[48..56].copy_from_slice(&cross.to_le_bytes());
        ModelHeader::parse(&b).map(|h| h.action_cross)
    };
    assert_eq!(with_cross(1.0), Err(ModelError::InvalidKernel));
    assert_eq!(with_cross(0.999), Ok(0.999));
    assert_eq!(with_cross(0.0), Ok(0.0));
}

/// A posterior covariance of zero (every dictionary value known exactly) is positive
/// semi-definite, so the model is valid: the check refuses negative diagonals only. Its
/// variances are the kernel residual alone, never above the original model's.
#[test]
fn a_zero_posterior_covariance_is_a_valid_model() {
    let good = freeze(&trained(), ScalarKind::F64, true);
    let layout = ModelHeader::parse(&good).unwrap().layout().unwrap();
    let mut exact = good.clone();
    exact[layout.covariance..layout.checksum].fill(0);
    reseal(&mut exact);
    let exact = FrozenModel::<f64, D>::parse(&exact).expect("a zero covariance is valid");
    let original = FrozenModel::<f64, D>::parse(&good).unwrap();
    let mut scratch = vec![0.0; original.len()];
    for x in uniform_points::<D>(3, 20, 1.0) {
        let v = exact.variance(&x, &mut scratch).unwrap();
        assert!(v >= 0.0 && v <= original.variance(&x, &mut scratch).unwrap() + 1e-12, "{v}");
    }
}
