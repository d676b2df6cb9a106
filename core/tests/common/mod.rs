//! Shared test helpers: heap storage, the batch GP reference (in f64, nalgebra) and
//! synthetic episode generators.
#![allow(dead_code)]

pub mod projected;
pub mod tampered;
pub mod workload88;

use gptd_core::{Buffers, BuffersMut, NoiseModel, Real, Storage, packed_len, storage::VECTOR_COUNT};
use nalgebra::{DMatrix, DVector};
use rand_core::{Rng, SeedableRng};
use rand_xoshiro::Xoshiro256PlusPlus;

/// Learner storage on the heap, so that large learners never sit on a test thread's stack.
pub struct VecStorage<T, const D: usize> {
    capacity: usize,
    dictionary: Vec<[T; D]>,
    tags: Vec<u16>,
    cholesky: Vec<T>,
    covariance: Vec<T>,
    vectors: Vec<Vec<T>>,
}

impl<T: Real, const D: usize> VecStorage<T, D> {
    pub fn new(capacity: usize) -> Self {
        Self::filled(capacity, T::ZERO)
    }

    /// Storage whose every entry holds `fill` (a reused, never-cleared buffer).
    pub fn filled(capacity: usize, fill: T) -> Self {
        VecStorage {
            capacity,
            dictionary: vec![[fill; D]; capacity],
            tags: vec![u16::MAX; capacity],
            cholesky: vec![fill; packed_len(capacity)],
            covariance: vec![fill; packed_len(capacity)],
            vectors: (0..VECTOR_COUNT).map(|_| vec![fill; capacity]).collect(),
        }
    }
}

impl<T: Real, const D: usize> Storage<T, D> for VecStorage<T, D> {
    fn buffers(&self) -> Option<Buffers<'_, T, D>> {
        let v: Vec<&[T]> = self.vectors.iter().map(|v| v.as_slice()).collect();
        let vectors: [&[T]; VECTOR_COUNT] = v.try_into().ok()?;
        Buffers::new(self.capacity, &self.dictionary, &self.tags, &self.cholesky, &self.covariance, vectors)
    }

    fn buffers_mut(&mut self) -> Option<BuffersMut<'_, T, D>> {
        let v: Vec<&mut [T]> = self.vectors.iter_mut().map(|v| v.as_mut_slice()).collect();
        let vectors: [&mut [T]; VECTOR_COUNT] = v.try_into().ok()?;
        BuffersMut::new(
            self.capacity,
            &mut self.dictionary,
            &mut self.tags,
            &mut self.cholesky,
            &mut self.covariance,
            vectors,
        )
    }
}

/// One recorded episode: the non-terminal states visited (the last one too, for a
/// time-out), the rewards, and whether it ended in an absorbing terminal state.
#[derive(Clone, Debug)]
pub struct Episode<const D: usize> {
    pub states: Vec<[f64; D]>,
    pub rewards: Vec<f64>,
    pub terminal: bool,
}

impl<const D: usize> Episode<D> {
    pub fn transitions(&self) -> usize {
        self.rewards.len()
    }
}

/// Random-walk episodes in D dimensions: steps of size `step`, lengths 1..=max_len,
/// every other episode terminal, rewards −1 per step and +10 at a terminal.
pub fn random_episodes<const D: usize>(seed: u64, count: usize, max_len: usize, step: f64) -> Vec<Episode<D>> {
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(seed);
    let mut uniform = move || (rng.next_u64() >> 11) as f64 / (1u64 << 53) as f64;
    (0..count)
        .map(|e| {
            let len = 1 + (uniform() * max_len as f64) as usize % max_len;
            let terminal = e % 2 == 0;
            let mut x = [0.0; D];
            for v in x.iter_mut() {
                *v = 2.0 * uniform() - 1.0;
            }
            let mut states = vec![x];
            let mut rewards = Vec::new();
            for t in 0..len {
                let last = t + 1 == len;
                if last && terminal {
                    rewards.push(10.0 - 0.1 * uniform());
                } else {
                    rewards.push(-1.0 - 0.2 * uniform());
                    for v in x.iter_mut() {
                        *v += step * (2.0 * uniform() - 1.0);
                    }
                    states.push(x);
                }
            }
            Episode { states, rewards, terminal }
        })
        .collect()
}

/// Builds the block-diagonal H (rows: transitions, columns: visited non-terminal states).
pub fn transition_matrix<const D: usize>(episodes: &[Episode<D>], gamma: f64) -> DMatrix<f64> {
    let rows: usize = episodes.iter().map(|e| e.transitions()).sum();
    let cols: usize = episodes.iter().map(|e| e.states.len()).sum();
    let mut h = DMatrix::zeros(rows, cols);
    let (mut r, mut c) = (0, 0);
    for e in episodes {
        for t in 0..e.transitions() {
            h[(r + t, c + t)] = 1.0;
            if t + 1 < e.states.len() {
                h[(r + t, c + t + 1)] = -gamma;
            }
        }
        r += e.transitions();
        c += e.states.len();
    }
    h
}

pub fn noise_covariance(h: &DMatrix<f64>, sigma2: f64, noise: NoiseModel) -> DMatrix<f64> {
    match noise {
        NoiseModel::Deterministic => DMatrix::identity(h.nrows(), h.nrows()) * sigma2,
        NoiseModel::MonteCarlo => h * h.transpose() * sigma2,
    }
}

pub fn gram(points: &[Vec<f64>], k: &dyn Fn(&[f64], &[f64]) -> f64) -> DMatrix<f64> {
    DMatrix::from_fn(points.len(), points.len(), |i, j| k(&points[i], &points[j]))
}

/// The batch GPTD posterior of a (possibly projected) linear observation model
/// r = A·v + noise, v ~ 𝒩(0, K): α = Aᵀ(AKAᵀ + Σ)⁻¹r and C = Aᵀ(AKAᵀ + Σ)⁻¹A.
pub fn batch_posterior(
    a: &DMatrix<f64>,
    k: &DMatrix<f64>,
    sigma: &DMatrix<f64>,
    rewards: &DVector<f64>,
) -> (DVector<f64>, DMatrix<f64>) {
    let g = a * k * a.transpose() + sigma;
    let chol = g.cholesky().expect("batch innovation covariance must be positive definite");
    let q_r = chol.solve(rewards);
    let q_a = chol.solve(a);
    (a.transpose() * q_r, a.transpose() * q_a)
}

pub fn rewards<const D: usize>(episodes: &[Episode<D>]) -> DVector<f64> {
    DVector::from_iterator(
        episodes.iter().map(|e| e.transitions()).sum(),
        episodes.iter().flat_map(|e| e.rewards.iter().copied()),
    )
}

pub fn all_states<const D: usize>(episodes: &[Episode<D>]) -> Vec<Vec<f64>> {
    episodes.iter().flat_map(|e| e.states.iter().map(|s| s.to_vec())).collect()
}

/// max |a − b| / max(1, max |b|) over paired values.
pub fn relative_error(a: &[f64], b: &[f64]) -> f64 {
    assert_eq!(a.len(), b.len());
    let scale = b.iter().fold(1.0f64, |m, v| m.max(v.abs()));
    a.iter().zip(b).fold(0.0f64, |m, (x, y)| m.max((x - y).abs())) / scale
}

pub fn uniform_points<const D: usize>(seed: u64, count: usize, half_width: f64) -> Vec<[f64; D]> {
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(seed);
    (0..count)
        .map(|_| {
            let mut x = [0.0; D];
            for v in x.iter_mut() {
                *v = half_width * (2.0 * ((rng.next_u64() >> 11) as f64 / (1u64 << 53) as f64) - 1.0);
            }
            x
        })
        .collect()
}
