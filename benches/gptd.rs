//! GPTD core costs on the arm's state size (d = 88) for dictionaries of m ∈ {64, 200, 600}:
//! one learning step (the steady-state no-growth branch, with the dictionary full), and one
//! posterior query (mean by cached weights, mean by projection, mean and variance), in f32
//! and f64, plus the frozen f32 model that a microcontroller evaluates.
//!
//! Run: `cargo bench --bench gptd`.

use std::hint::black_box;

use criterion::{BenchmarkId, Criterion, criterion_group, criterion_main};
use gptd_core::{FreezeOptions, FrozenModel, Learner, LearnerConfig, Next, NoiseModel, Polynomial, Real, ScalarKind};
use host_sim::learner_storage::HeapStorage;
use rand_core::{Rng, SeedableRng};
use rand_xoshiro::Xoshiro256PlusPlus;

const D: usize = 88;
const SIZES: [usize; 3] = [64, 200, 600];

type Bench<T> = Learner<T, Polynomial<T>, HeapStorage<T, D>, D>;

fn random_state<T: Real>(rng: &mut Xoshiro256PlusPlus) -> [T; D] {
    // Coordinates of size ~1/√d, so k(x, x) = (‖x‖² + 1)³ ≈ 8 as with the scaled arm state.
    std::array::from_fn(|_| T::from_f64(((rng.next_u64() >> 11) as f64 / (1u64 << 53) as f64 - 0.5) * 0.37))
}

/// A learner whose dictionary is full at exactly `m` points, mid-episode.
fn full_learner<T: Real>(m: usize, rng: &mut Xoshiro256PlusPlus) -> Bench<T> {
    let config = LearnerConfig {
        discount: T::ONE,
        noise_variance: T::from_f64(0.5),
        ald_threshold: T::from_f64(1e-3),
        noise: NoiseModel::MonteCarlo,
    };
    let mut l = Learner::new(Polynomial::paper(), config, HeapStorage::new(m));
    l.start_episode(&random_state(rng)).unwrap();
    while l.len() < m {
        l.observe(T::from_f64(-1.0), Next::State(&random_state(rng))).unwrap();
    }
    l
}

fn learning_step<T: Real>(c: &mut Criterion, name: &str) {
    let mut group = c.benchmark_group(format!("learning_step_{name}"));
    for m in SIZES {
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(m as u64);
        let mut l = full_learner::<T>(m, &mut rng);
        let states: Vec<[T; D]> = (0..64).map(|_| random_state(&mut rng)).collect();
        let mut i = 0;
        group.bench_function(BenchmarkId::from_parameter(m), |b| {
            b.iter(|| {
                i = (i + 1) % states.len();
                black_box(l.observe(T::from_f64(-1.0), Next::State(black_box(&states[i]))).unwrap())
            })
        });
        assert_eq!(l.len(), m);
    }
    group.finish();
}

fn posterior<T: Real>(c: &mut Criterion, name: &str) {
    let mut group = c.benchmark_group(format!("posterior_{name}"));
    for m in SIZES {
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(100 + m as u64);
        let mut l = full_learner::<T>(m, &mut rng);
        let x = random_state::<T>(&mut rng);
        l.refresh_weights().unwrap();
        group.bench_function(BenchmarkId::new("mean_by_weights", m), |b| {
            b.iter(|| black_box(l.value_by_weights(black_box(&x)).unwrap()))
        });
        group.bench_function(BenchmarkId::new("mean_by_projection", m), |b| {
            b.iter(|| black_box(l.value(black_box(&x)).unwrap()))
        });
        group.bench_function(BenchmarkId::new("mean_and_variance", m), |b| {
            b.iter(|| black_box(l.posterior(black_box(&x)).unwrap()))
        });
    }
    group.finish();
}

fn frozen_f32(c: &mut Criterion) {
    let mut group = c.benchmark_group("frozen_f32");
    for m in SIZES {
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(200 + m as u64);
        let l = full_learner::<f64>(m, &mut rng);
        let options = FreezeOptions { scalar: ScalarKind::F32, include_variance: true, task_fingerprint: None };
        let mut bytes = vec![0u8; l.frozen_len(options).unwrap()];
        l.freeze_into(options, &mut bytes, &mut vec![0.0; m]).unwrap();
        let model = FrozenModel::<f32, D>::parse(&bytes).unwrap();
        let x = random_state::<f32>(&mut rng);
        let mut scratch = vec![0.0f32; m];
        group
            .bench_function(BenchmarkId::new("mean", m), |b| b.iter(|| black_box(model.value(black_box(&x)).unwrap())));
        group.bench_function(BenchmarkId::new("variance", m), |b| {
            b.iter(|| black_box(model.variance(black_box(&x), &mut scratch).unwrap()))
        });
    }
    group.finish();
}

fn all(c: &mut Criterion) {
    learning_step::<f64>(c, "f64");
    learning_step::<f32>(c, "f32");
    posterior::<f64>(c, "f64");
    posterior::<f32>(c, "f32");
    frozen_f32(c);
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(30).warm_up_time(std::time::Duration::from_millis(500)).measurement_time(std::time::Duration::from_secs(2));
    targets = all
}
criterion_main!(benches);
