//! A learner with M = 600 and d = 88 (the paper's largest dictionary on the arm's state)
//! lives in a `static`: about 3.3 MB in f64, more than a test thread's whole 2 MiB stack, so
//! this test would overflow if any call copied the learner or an M×M buffer onto the stack.

use std::sync::Mutex;

use gptd_core::{ArrayStorage, Learner, LearnerConfig, Next, NoiseModel, Polynomial, packed_len};

const D: usize = 88;
const M: usize = 600;
type Big = Learner<f64, Polynomial<f64>, ArrayStorage<f64, D, M, { packed_len(M) }>, D>;

static LEARNER: Mutex<Big> = Mutex::new(Learner::new(
    Polynomial { offset: 1.0, degree: 3, amplitude: 1.0 },
    LearnerConfig { discount: 1.0, noise_variance: 0.1, ald_threshold: 0.0, noise: NoiseModel::MonteCarlo },
    ArrayStorage::new(),
));

#[test]
fn a_600_point_88_dimensional_learner_lives_in_a_static() {
    assert!(std::mem::size_of::<Big>() > 3_000_000);
    let mut l = LEARNER.lock().unwrap();
    assert_eq!(l.capacity(), M);
    // Orthogonal-ish states keep growing the dictionary: fill it past capacity.
    let mut x = [0.0f64; D];
    let mut steps = 0;
    for e in 0..70 {
        x.fill(0.0);
        x[e % D] = 0.3;
        l.start_episode(&x).unwrap();
        for t in 0..9 {
            x[(e * 7 + t * 13 + 1) % D] += 0.1;
            l.observe(-1.0, Next::State(&x)).unwrap();
            steps += 1;
        }
        l.end_episode();
    }
    assert_eq!(l.len(), M, "the dictionary fills up to its capacity and stops there");
    assert!(l.stats().capacity_refusals > 0);
    assert_eq!(l.stats().transitions, steps);
    let p = l.posterior(&x).unwrap();
    assert!(p.variance >= 0.0 && p.mean.is_finite());
}
