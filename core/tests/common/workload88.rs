//! The scaled 88-dimensional synthetic workload (the arm's state size) of the f32 and f64
//! accuracy tests: states near a 5-dimensional latent manifold plus 1e-3 noise, a stand-in
//! for the arm's highly correlated coordinates, with the paper's kernel (xᵀy + 1)³; and the
//! same workload made ill-conditioned on purpose by near-duplicate states.

use gptd_core::{
    FreezeError, FreezeOptions, LearnError, Learner, LearnerConfig, Next, NoiseModel, Polynomial, Real, ScalarKind,
};
use rand_core::{Rng, SeedableRng};
use rand_xoshiro::Xoshiro256PlusPlus;

use super::VecStorage;

pub const D: usize = 88;
const LATENT: usize = 5;

pub struct Workload {
    pub episodes: Vec<(Vec<[f64; D]>, Vec<f64>, bool)>,
    pub probes: Vec<[f64; D]>,
}

pub fn gaussian(rng: &mut Xoshiro256PlusPlus) -> f64 {
    // Box–Muller from two uniforms in (0, 1].
    let u1 = ((rng.next_u64() >> 11) as f64 + 1.0) / (1u64 << 53) as f64;
    let u2 = (rng.next_u64() >> 11) as f64 / (1u64 << 53) as f64;
    (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
}

pub fn workload(seed: u64, episodes: usize) -> Workload {
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(seed);
    let mut basis = [[0.0; LATENT]; D];
    for row in basis.iter_mut() {
        for v in row.iter_mut() {
            *v = gaussian(&mut rng) / (D as f64).sqrt();
        }
    }
    let embed = |z: &[f64; LATENT], rng: &mut Xoshiro256PlusPlus| {
        let mut x = [0.0; D];
        for (xi, row) in x.iter_mut().zip(&basis) {
            *xi = row.iter().zip(z).map(|(a, b)| a * b).sum::<f64>() * 1.3 / (LATENT as f64).sqrt()
                + 1e-3 * gaussian(rng);
        }
        x
    };
    let mut out = Vec::new();
    let mut probes = Vec::new();
    for e in 0..episodes {
        let mut z = [0.0; LATENT];
        for v in z.iter_mut() {
            *v = gaussian(&mut rng) * 0.7;
        }
        let terminal = e % 2 == 0;
        let len = 3 + (rng.next_u32() % 8) as usize;
        let mut states = vec![embed(&z, &mut rng)];
        let mut rewards = vec![];
        for t in 0..len {
            if terminal && t + 1 == len {
                rewards.push(10.0);
            } else {
                for v in z.iter_mut() {
                    *v += 0.25 * gaussian(&mut rng);
                }
                rewards.push(-1.0 - 0.05 * z[0].abs());
                states.push(embed(&z, &mut rng));
            }
        }
        if e % 3 == 0 {
            probes.push(states[states.len() / 2]);
        }
        out.push((states, rewards, terminal));
    }
    Workload { episodes: out, probes }
}

/// k(x, x) under the paper's kernel, which every learner here uses.
pub fn prior_variance(x: &[f64; D]) -> f64 {
    gptd_core::Kernel::eval(&Polynomial::<f64>::paper(), x, x)
}

/// The learner of `w`'s episodes in `T`, with a 600-point dictionary; panics if learning fails.
pub fn train<T: Real>(
    w: &Workload,
    noise: NoiseModel,
    sigma2: f64,
    nu: f64,
) -> Learner<T, Polynomial<T>, VecStorage<T, D>, D> {
    try_train(w, noise, sigma2, nu).unwrap()
}

/// As [`train`], but a learning error (for example [`LearnError::PrecisionLoss`] on a
/// dictionary too ill-conditioned for `T`) is returned.
pub fn try_train<T: Real>(
    w: &Workload,
    noise: NoiseModel,
    sigma2: f64,
    nu: f64,
) -> Result<Learner<T, Polynomial<T>, VecStorage<T, D>, D>, LearnError> {
    let config =
        LearnerConfig { discount: T::ONE, noise_variance: T::from_f64(sigma2), ald_threshold: T::from_f64(nu), noise };
    let mut l = Learner::new(Polynomial::paper(), config, VecStorage::new(600));
    let cast = |x: &[f64; D]| x.map(T::from_f64);
    for (states, rewards, _) in &w.episodes {
        l.start_episode(&cast(&states[0]))?;
        for (t, r) in rewards.iter().enumerate() {
            let next = states.get(t + 1).map(cast);
            match &next {
                Some(x) => l.observe(T::from_f64(*r), Next::State(x))?,
                None => l.observe(T::from_f64(*r), Next::Terminal)?,
            };
        }
        l.end_episode();
    }
    Ok(l)
}

/// The workload with 20 near-duplicate states: each of the first 20 episodes' start states
/// moved by `h` (a random direction, length about `h`) and learned as a one-step episode to
/// it. With ν = 0 each joins the dictionary, and the smallest Cholesky pivot falls with `h`.
pub fn with_near_duplicates(seed: u64, h: f64) -> (Workload, Vec<[f64; D]>) {
    let mut w = workload(seed, 40);
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(seed + 100);
    let mut nudge = |x: &[f64; D], by: f64| x.map(|v| v + by * gaussian(&mut rng) / (D as f64).sqrt());
    let bases: Vec<[f64; D]> = w.episodes.iter().map(|e| e.0[0]).take(20).collect();
    for x in &bases {
        let y = nudge(x, h);
        w.episodes.push((vec![y, *x], vec![-1.0, 10.0], true));
    }
    // Probes: the workload's own, every state learned, and points around each pair.
    let mut probes = w.probes.clone();
    probes.extend(w.episodes.iter().flat_map(|e| e.0.iter().copied()));
    for x in &bases {
        for by in [0.3 * h, h, 3.0 * h] {
            probes.push(nudge(x, by));
        }
    }
    (w, probes)
}

/// The learner's model with variance factors, stored as `scalar`.
pub fn freeze<T: Real>(
    l: &Learner<T, Polynomial<T>, VecStorage<T, D>, D>,
    scalar: ScalarKind,
) -> Result<Vec<u8>, FreezeError> {
    let options = FreezeOptions { scalar, include_variance: true, task_fingerprint: None };
    let mut bytes = vec![0u8; l.frozen_len(options).unwrap()];
    let mut scratch = vec![0.0f64; l.len()];
    l.freeze_into(options, &mut bytes, &mut scratch)?;
    Ok(bytes)
}
