//! The projected batch model of ../shared/spec/gptd.md §7.2 with every observation row
//! computed independently of the learner: from the dictionary (in insertion order, as the
//! admissions report it) the test solves a = K̃_m⁻¹k̃_m(x) itself with nalgebra, for the
//! dictionary prefix m that the online algorithm had at the time, and checks each row the
//! learner reports against it before using the independent rows in the batch posterior.

use gptd_core::learner::GROWTH_FLOOR;
use gptd_core::{ActionKernel, Admission, GpSarsa, Kernel, Learner, Next, NextPair, NoiseModel, Posterior};
use nalgebra::{DMatrix, DVector};

use super::{VecStorage, batch_posterior, relative_error};

/// An input of the value process: a state and an action tag (0 for state-value learners).
pub type Point = (Vec<f64>, u16);

/// One episode over inputs: the non-terminal inputs visited, the rewards, terminal or not.
#[derive(Clone, Debug)]
pub struct Run {
    pub inputs: Vec<Point>,
    pub rewards: Vec<f64>,
    pub terminal: bool,
}

impl Run {
    pub fn from_states<const D: usize>(e: &super::Episode<D>, action: impl Fn(usize) -> u16) -> Run {
        Run {
            inputs: e.states.iter().enumerate().map(|(t, s)| (s.to_vec(), action(t))).collect(),
            rewards: e.rewards.clone(),
            terminal: e.terminal,
        }
    }
}

/// The learner under test, seen through the few calls the reference needs.
pub trait Subject {
    fn start(&mut self, z: &Point) -> Admission;
    fn step(&mut self, reward: f64, next: Option<&Point>) -> Admission;
    fn end(&mut self);
    fn row(&mut self) -> Vec<f64>;
    fn size(&self) -> usize;
    fn mean(&self, i: usize) -> f64;
    fn covariance(&self, i: usize, j: usize) -> f64;
    fn point(&self, i: usize) -> Point;
    fn predict(&mut self, z: &Point) -> Posterior<f64>;
}

fn state<const D: usize>(z: &Point) -> [f64; D] {
    z.0.as_slice().try_into().expect("input dimension")
}

impl<K: Kernel<f64>, const D: usize> Subject for Learner<f64, K, VecStorage<f64, D>, D> {
    fn start(&mut self, z: &Point) -> Admission {
        self.start_episode(&state::<D>(z)).unwrap()
    }
    fn step(&mut self, reward: f64, next: Option<&Point>) -> Admission {
        match next {
            Some(z) => self.observe(reward, Next::State(&state::<D>(z))).unwrap(),
            None => self.observe(reward, Next::Terminal).unwrap(),
        }
    }
    fn end(&mut self) {
        self.end_episode();
    }
    fn row(&mut self) -> Vec<f64> {
        self.last_observation_row().expect("a row after every update").to_vec()
    }
    fn size(&self) -> usize {
        self.len()
    }
    fn mean(&self, i: usize) -> f64 {
        self.dictionary_mean(i).unwrap()
    }
    fn covariance(&self, i: usize, j: usize) -> f64 {
        self.dictionary_covariance(i, j).unwrap()
    }
    fn point(&self, i: usize) -> Point {
        (self.dictionary_point(i).unwrap().to_vec(), self.dictionary_action(i).unwrap())
    }
    fn predict(&mut self, z: &Point) -> Posterior<f64> {
        self.posterior(&state::<D>(z)).unwrap()
    }
}

/// GPSARSA exposes its last row only through the underlying learner's read accessors; the
/// row itself is recomputed by the reference, and checked through [`Subject::row`] below.
pub struct Sarsa<K: Kernel<f64>, const D: usize>(pub GpSarsa<f64, K, VecStorage<f64, D>, D>, pub Vec<f64>);

impl<K: Kernel<f64>, const D: usize> Subject for Sarsa<K, D> {
    fn start(&mut self, z: &Point) -> Admission {
        self.0.start_episode(&state::<D>(z), usize::from(z.1)).unwrap()
    }
    fn step(&mut self, reward: f64, next: Option<&Point>) -> Admission {
        let a = match next {
            Some(z) => self.0.observe(reward, NextPair::Pair(&state::<D>(z), usize::from(z.1))).unwrap(),
            None => self.0.observe(reward, NextPair::Terminal).unwrap(),
        };
        self.1 = self.0.last_observation_row().expect("a row after every update").to_vec();
        a
    }
    fn end(&mut self) {
        self.0.end_episode();
    }
    fn row(&mut self) -> Vec<f64> {
        self.1.clone()
    }
    fn size(&self) -> usize {
        self.0.learner().len()
    }
    fn mean(&self, i: usize) -> f64 {
        self.0.learner().dictionary_mean(i).unwrap()
    }
    fn covariance(&self, i: usize, j: usize) -> f64 {
        self.0.learner().dictionary_covariance(i, j).unwrap()
    }
    fn point(&self, i: usize) -> Point {
        let l = self.0.learner();
        (l.dictionary_point(i).unwrap().to_vec(), l.dictionary_action(i).unwrap())
    }
    fn predict(&mut self, z: &Point) -> Posterior<f64> {
        self.0.posterior(&state::<D>(z), usize::from(z.1)).unwrap()
    }
}

/// The kernel on inputs: state kernel × action kernel.
pub fn product_kernel<K: Kernel<f64>>(k: K, actions: Option<ActionKernel<f64>>) -> impl Fn(&Point, &Point) -> f64 {
    move |a, b| k.eval(&a.0, &b.0) * actions.map_or(1.0, |ak| ak.eval(a.1, b.1))
}

/// Projection of `x` on the first `m` dictionary points: (a = K̃_m⁻¹k̃_m(x), δ = k(x,x) − k̃ᵀa),
/// zero-padded to `len`.
pub fn project(dict: &[Point], m: usize, k: &dyn Fn(&Point, &Point) -> f64, x: &Point, len: usize) -> (Vec<f64>, f64) {
    let mut a = vec![0.0; len];
    if m == 0 {
        return (a, k(x, x));
    }
    let gram = DMatrix::from_fn(m, m, |i, j| k(&dict[i], &dict[j]));
    let kx = DVector::from_iterator(m, dict[..m].iter().map(|p| k(p, x)));
    let sol = gram.cholesky().expect("dictionary Gram matrix is positive definite").solve(&kx);
    a[..m].copy_from_slice(sol.as_slice());
    (a, k(x, x) - kx.dot(&sol))
}

fn unit(i: usize, len: usize) -> Vec<f64> {
    let mut e = vec![0.0; len];
    e[i] = 1.0;
    e
}

fn padded(v: &[f64], len: usize) -> Vec<f64> {
    let mut p = v.to_vec();
    p.resize(len, 0.0);
    p
}

/// Learner settings the reference needs to predict admissions.
#[derive(Clone, Copy, Debug)]
pub struct Settings {
    pub gamma: f64,
    pub sigma2: f64,
    pub nu: f64,
    pub capacity: usize,
    pub noise: NoiseModel,
}

/// Checks an admission against the ALD test computed here. Returns whether the input joins.
fn check_admission(admission: Admission, delta: f64, self_k: f64, m_before: usize, s: &Settings, what: &str) -> bool {
    let threshold = s.nu.max(GROWTH_FLOOR * f64::EPSILON * self_k);
    // Too close to the threshold to tell which side rounding puts it on: accept either.
    let ambiguous = m_before > 0 && (delta - threshold).abs() <= 1e-9 * self_k;
    let joins = if m_before == 0 { delta > 0.0 } else { delta > threshold && m_before < s.capacity };
    match admission {
        Admission::Added { index } => {
            assert_eq!(index, m_before, "{what}: a new point is appended at index m");
            assert!(joins || ambiguous, "{what}: added with δ = {delta:e}, threshold {threshold:e}, m = {m_before}");
            true
        }
        Admission::CapacityFull => {
            assert!(m_before == s.capacity && (delta > threshold || ambiguous), "{what}: refused with m = {m_before}");
            false
        }
        Admission::Projected => {
            // Projected only below the threshold: a passing input with a full dictionary is
            // a refusal, which the learner must report (and count) as such.
            let passes = if m_before == 0 { delta > 0.0 } else { delta > threshold };
            assert!(
                !passes || ambiguous,
                "{what}: projected with δ = {delta:e}, threshold {threshold:e}, m = {m_before}"
            );
            false
        }
        Admission::Terminal => panic!("{what}: a non-terminal input reported Terminal"),
    }
}

/// Runs `runs` through the subject and checks it against the projected batch model with
/// independently computed rows. Returns (final dictionary size, rows that grew, refusals).
pub fn check_projected(
    subject: &mut dyn Subject,
    runs: &[Run],
    k: &dyn Fn(&Point, &Point) -> f64,
    s: Settings,
    probes: &[Point],
    tol: f64,
) -> (usize, usize, usize) {
    let mut dict: Vec<Point> = Vec::new();
    let mut rows: Vec<Vec<f64>> = Vec::new();
    let mut rewards: Vec<f64> = Vec::new();
    let (mut grew, mut refused) = (0, 0);
    for (e, run) in runs.iter().enumerate() {
        let x0 = &run.inputs[0];
        let m_before = dict.len();
        let admission = subject.start(x0);
        let (a0, delta) = project(&dict, m_before, k, x0, m_before);
        // a_prev of a state that joined the dictionary is its unit vector.
        let mut a_prev = if check_admission(admission, delta, k(x0, x0), m_before, &s, &format!("episode {e} start")) {
            dict.push(x0.clone());
            unit(m_before, dict.len())
        } else {
            refused += usize::from(admission == Admission::CapacityFull);
            a0
        };
        assert_eq!(subject.size(), dict.len());
        for t in 0..run.rewards.len() {
            let next = run.inputs.get(t + 1);
            let m_before = dict.len();
            let admission = subject.step(run.rewards[t], next);
            let what = format!("episode {e} step {t}");
            let expected = match next {
                None => {
                    assert_eq!(admission, Admission::Terminal, "{what}");
                    padded(&a_prev, m_before)
                }
                Some(x) => {
                    let (a, delta) = project(&dict, m_before, k, x, m_before);
                    let a_t = if check_admission(admission, delta, k(x, x), m_before, &s, &what) {
                        dict.push(x.clone());
                        grew += 1;
                        unit(m_before, dict.len())
                    } else {
                        refused += usize::from(admission == Admission::CapacityFull);
                        a
                    };
                    let m = dict.len();
                    let row: Vec<f64> = padded(&a_prev, m).iter().zip(&a_t).map(|(p, c)| p - s.gamma * c).collect();
                    a_prev = a_t;
                    row
                }
            };
            assert_eq!(subject.size(), dict.len(), "{what}");
            let reported = subject.row();
            assert_eq!(reported.len(), expected.len(), "{what}: row length is the dictionary size");
            let err = reported.iter().zip(&expected).fold(0.0f64, |m, (a, b)| m.max((a - b).abs()));
            assert!(
                err <= 1e-9,
                "{what}: reported row {reported:?} differs from the independent {expected:?} by {err:e}"
            );
            rows.push(expected);
            rewards.push(run.rewards[t]);
        }
        subject.end();
    }

    // The learner's dictionary is the one the admissions described.
    let m = dict.len();
    for (i, p) in dict.iter().enumerate() {
        assert_eq!(&subject.point(i), p, "dictionary point {i}");
    }
    let h_tilde = DMatrix::from_fn(rows.len(), m, |r, c| rows[r].get(c).copied().unwrap_or(0.0));
    let k_tilde = DMatrix::from_fn(m, m, |i, j| k(&dict[i], &dict[j]));
    let sigma = noise_covariance_of(runs, s);
    let (alpha, c) = batch_posterior(&h_tilde, &k_tilde, &sigma, &DVector::from_vec(rewards));

    // Value space: μ̃ = K̃α̃ and S̃ = K̃ − K̃C̃K̃.
    let mu = &k_tilde * &alpha;
    let cov = &k_tilde - &k_tilde * &c * &k_tilde;
    let online_mu: Vec<f64> = (0..m).map(|i| subject.mean(i)).collect();
    let e_mu = relative_error(&online_mu, mu.as_slice());
    assert!(e_mu <= tol, "μ̃ error {e_mu:e} ({s:?})");
    let online_s: Vec<f64> = (0..m * m).map(|ij| subject.covariance(ij / m, ij % m)).collect();
    let batch_s: Vec<f64> = (0..m * m).map(|ij| cov[(ij / m, ij % m)]).collect();
    let e_s = relative_error(&online_s, &batch_s);
    assert!(e_s <= tol, "S̃ error {e_s:e} ({s:?})");

    let (mut om, mut bm, mut ov, mut bv) = (vec![], vec![], vec![], vec![]);
    for z in probes {
        let p = subject.predict(z);
        let kz = DVector::from_iterator(m, dict.iter().map(|d| k(d, z)));
        om.push(p.mean);
        bm.push(kz.dot(&alpha));
        ov.push(p.variance);
        bv.push(k(z, z) - (kz.transpose() * &c * &kz)[(0, 0)]);
    }
    assert!(relative_error(&om, &bm) <= tol, "projected mean error {:e} ({s:?})", relative_error(&om, &bm));
    assert!(relative_error(&ov, &bv) <= tol, "projected variance error {:e} ({s:?})", relative_error(&ov, &bv));
    (m, grew, refused)
}

/// Σ from the full H of the runs (block-diagonal, terminal rows e_iᵀ).
fn noise_covariance_of(runs: &[Run], s: Settings) -> DMatrix<f64> {
    let rows: usize = runs.iter().map(|r| r.rewards.len()).sum();
    let cols: usize = runs.iter().map(|r| r.inputs.len()).sum();
    let mut h = DMatrix::zeros(rows, cols);
    let (mut r0, mut c0) = (0, 0);
    for run in runs {
        for t in 0..run.rewards.len() {
            h[(r0 + t, c0 + t)] = 1.0;
            if t + 1 < run.inputs.len() {
                h[(r0 + t, c0 + t + 1)] = -s.gamma;
            }
        }
        r0 += run.rewards.len();
        c0 += run.inputs.len();
    }
    super::noise_covariance(&h, s.sigma2, s.noise)
}
