//! Action selection: greedy ties, ε-greedy statistics, exploration over the *other* actions,
//! lookahead with terminal successors, determinism under a seed, and error cases.

mod common;

use std::convert::Infallible;

use common::{VecStorage, random_episodes, uniform_points};
use gptd_core::{
    ActionKernel, Choice, EpsilonGreedy, FreezeOptions, FrozenModel, Gaussian, GpSarsa, Learner, LearnerConfig, Next,
    NextPair, NoiseModel, PolicyError, QFunction, ScalarKind, Successor, SuccessorModel, ValueFunction, choose,
    choose_by_lookahead, choose_by_q, epsilon_schedule,
};
use rand_core::{Rng, SeedableRng, TryRng};
use rand_xoshiro::Xoshiro256PlusPlus;

fn pick(scores: &[f64], epsilon: f64, rng: &mut Xoshiro256PlusPlus) -> Choice<f64> {
    choose(scores.len(), |a| Ok::<f64, ()>(scores[a]), EpsilonGreedy::new(epsilon).unwrap(), rng).unwrap()
}

#[test]
fn greedy_takes_the_best_and_breaks_ties_low() {
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(1);
    let c = pick(&[1.0, 3.0, 2.0, 3.0], 0.0, &mut rng);
    assert_eq!((c.action, c.greedy, c.explored), (1, 1, false));
    assert_eq!((c.best_score, c.runner_up, c.score), (3.0, Some(3.0), 3.0));
    let c = pick(&[-5.0, -1.0, -2.0], 0.0, &mut rng);
    assert_eq!((c.action, c.runner_up), (1, Some(-2.0)));
    let c = pick(&[4.0], 1.0, &mut rng);
    assert_eq!((c.action, c.explored, c.runner_up), (0, false, None));
}

#[test]
fn exploration_draws_uniformly_among_the_other_actions() {
    let scores = [0.0, 5.0, 1.0, 2.0, -1.0];
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(2);
    let mut counts = [0usize; 5];
    let n = 40_000;
    for _ in 0..n {
        let c = pick(&scores, 1.0, &mut rng);
        assert!(c.explored && c.action != 1, "ε = 1 must never take the greedy action");
        assert_eq!(c.score, scores[c.action]);
        counts[c.action] += 1;
    }
    for (a, &count) in counts.iter().enumerate().filter(|(a, _)| *a != 1) {
        let expected = n as f64 / 4.0;
        // 6 standard deviations of a binomial(n, 1/4).
        assert!((count as f64 - expected).abs() < 6.0 * (n as f64 * 0.25 * 0.75).sqrt(), "action {a}: {count}");
    }
}

#[test]
fn exploration_rate_matches_epsilon() {
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(3);
    let n = 50_000;
    let explored = (0..n).filter(|_| pick(&[1.0, 2.0, 0.5], 0.3, &mut rng).explored).count();
    let sd = (n as f64 * 0.3 * 0.7).sqrt();
    assert!((explored as f64 - 0.3 * n as f64).abs() < 6.0 * sd, "explored {explored} of {n}");
    assert!(EpsilonGreedy::new(1.5).is_none() && EpsilonGreedy::new(f64::NAN).is_none());
    assert!((EpsilonGreedy::new(0.25).unwrap().epsilon() - 0.25).abs() < 1e-9);
}

#[test]
fn the_same_seed_gives_the_same_choices() {
    let run = |seed| {
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(seed);
        (0..500).map(|i| pick(&[1.0, (i % 7) as f64 * 0.3, 0.9, 1.1], 0.4, &mut rng).action).collect::<Vec<_>>()
    };
    assert_eq!(run(9), run(9));
    assert_ne!(run(9), run(10));
}

#[test]
fn the_paper_schedule_halves_epsilon_after_n_half_successes() {
    assert_eq!(epsilon_schedule(0.4, 10.0, 0), 0.4);
    assert!((epsilon_schedule(0.4, 10.0, 10) - 0.2).abs() < 1e-15);
    assert!((epsilon_schedule(0.4, 10.0, 30) - 0.1).abs() < 1e-15);
    // No schedule: ε₀ whatever the successes.
    // An infinite N½ never halves ε (ε₀·∞/∞ would be NaN).
    for (n_half, successes) in [(0.0, 0), (0.0, 5), (-1.0, 5), (f64::INFINITY, 5)] {
        assert_eq!(epsilon_schedule(0.4, n_half, successes), 0.4, "N½ = {n_half}, {successes} goals");
    }
}

/// ε = 0 never explores, even on the lowest draw, and ε = 1 always does, even on the highest.
#[test]
fn the_exploration_threshold_is_exact_at_its_ends() {
    let scores = |a: usize| Ok::<f64, ()>(a as f64);
    let never = choose(3, scores, EpsilonGreedy::GREEDY, &mut Draws32::fixed(0)).unwrap();
    assert!(!never.explored && never.action == 2);
    let always = choose(3, scores, EpsilonGreedy::new(1.0).unwrap(), &mut Draws32::fixed(u32::MAX)).unwrap();
    assert!(always.explored && always.action == 1, "{always:?}");
    assert_eq!(EpsilonGreedy::new(1.0).unwrap().epsilon(), 1.0);
}

/// A value table on one-dimensional "states" and successors with rewards.
struct Table;
impl ValueFunction<f64, 1> for Table {
    type Error = &'static str;
    fn value(&mut self, x: &[f64; 1]) -> Result<f64, &'static str> {
        if x[0].is_nan() { Err("bad state") } else { Ok(10.0 * x[0]) }
    }
}

struct Model {
    successors: Vec<(f64, Option<[f64; 1]>)>,
    calls: usize,
}
impl SuccessorModel<f64, 1> for Model {
    type Error = &'static str;
    fn action_count(&self) -> usize {
        self.successors.len()
    }
    fn successor(&mut self, action: usize) -> Result<Successor<'_, f64, 1>, &'static str> {
        self.calls += 1;
        let (reward, next) = self.successors.get(action).ok_or("no such action")?;
        Ok(Successor { reward: *reward, next: next.as_ref() })
    }
}

#[test]
fn lookahead_scores_reward_plus_discounted_value_and_zero_at_terminals() {
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(4);
    // Scores: -1 + 0.9·3 = 1.7, 10 + 0 (terminal) = 10, -1 + 0.9·20 = 17.
    let mut model = Model { successors: vec![(-1.0, Some([0.3])), (10.0, None), (-1.0, Some([2.0]))], calls: 0 };
    let c = choose_by_lookahead(&mut Table, &mut model, 0.9, EpsilonGreedy::GREEDY, &mut rng).unwrap();
    assert_eq!(c.action, 2);
    assert!((c.best_score - 17.0).abs() < 1e-12 && (c.runner_up.unwrap() - 10.0).abs() < 1e-12);
    assert_eq!(model.calls, 3, "every successor is simulated exactly once");
    model.successors[2].1 = None;
    let c = choose_by_lookahead(&mut Table, &mut model, 0.9, EpsilonGreedy::GREEDY, &mut rng).unwrap();
    assert_eq!(c.action, 1, "a terminal successor has value 0");
}

#[test]
fn failures_are_typed_errors() {
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(5);
    let mut empty = Model { successors: vec![], calls: 0 };
    assert_eq!(
        choose_by_lookahead(&mut Table, &mut empty, 1.0, EpsilonGreedy::GREEDY, &mut rng),
        Err(PolicyError::NoActions)
    );
    let mut nan_state = Model { successors: vec![(0.0, Some([f64::NAN]))], calls: 0 };
    assert_eq!(
        choose_by_lookahead(&mut Table, &mut nan_state, 1.0, EpsilonGreedy::GREEDY, &mut rng),
        Err(PolicyError::Value("bad state"))
    );
    for reward in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
        let mut bad_reward = Model { successors: vec![(0.0, None), (reward, None)], calls: 0 };
        assert_eq!(
            choose_by_lookahead(&mut Table, &mut bad_reward, 1.0, EpsilonGreedy::GREEDY, &mut rng),
            Err(PolicyError::NonFiniteScore),
            "reward {reward}"
        );
    }
}

/// A generator that counts the 32-bit draws taken from it (and fails the test on any other
/// kind of draw, which the policy must not use).
struct Draws32<F: FnMut() -> u32> {
    next: F,
    taken: usize,
}

impl Draws32<Box<dyn FnMut() -> u32>> {
    /// The same draw every time, for the boundary draws a random stream meets once in 2³².
    fn fixed(draw: u32) -> Self {
        Draws32 { next: Box::new(move || draw), taken: 0 }
    }
}

impl<F: FnMut() -> u32> TryRng for Draws32<F> {
    type Error = Infallible;
    fn try_next_u32(&mut self) -> Result<u32, Infallible> {
        self.taken += 1;
        Ok((self.next)())
    }
    fn try_next_u64(&mut self) -> Result<u64, Infallible> {
        panic!("the policy draws 32-bit values only");
    }
    fn try_fill_bytes(&mut self, _: &mut [u8]) -> Result<(), Infallible> {
        panic!("the policy draws 32-bit values only");
    }
}

/// The documented consumption: no draw with a single action, one draw to decide whether to
/// explore whenever there are two or more actions (even if greedy), and one more to pick the
/// exploratory action. Identical consumption keeps seeded runs reproducible across changes.
#[test]
fn each_choice_consumes_a_documented_number_of_draws() {
    let mut source = Xoshiro256PlusPlus::seed_from_u64(6);
    let mut rng = Draws32 { next: move || source.next_u32(), taken: 0 };
    for (n, epsilon) in [(1usize, 0.0), (1, 1.0), (2, 0.0), (5, 0.0), (2, 1.0), (5, 1.0), (4, 0.5)] {
        for _ in 0..200 {
            let before = rng.taken;
            let c = choose(n, |a| Ok::<f64, ()>(a as f64), EpsilonGreedy::new(epsilon).unwrap(), &mut rng).unwrap();
            let draws = rng.taken - before;
            let expected = if n == 1 {
                0
            } else if c.explored {
                2
            } else {
                1
            };
            assert_eq!(draws, expected, "n = {n}, ε = {epsilon}, explored = {}", c.explored);
            assert_eq!(c.explored, epsilon == 1.0 && n > 1 || (epsilon == 0.5 && draws == 2));
        }
    }
    // An empty action set draws nothing either.
    let before = rng.taken;
    assert_eq!(
        choose(0, |_| Ok::<f64, ()>(0.0), EpsilonGreedy::new(1.0).unwrap(), &mut rng),
        Err(PolicyError::NoActions)
    );
    assert_eq!(rng.taken, before);
}

/// A Q table over 1-dimensional states.
struct QTable(Vec<f64>);
impl QFunction<f64, 1> for QTable {
    type Error = &'static str;
    fn action_count(&self) -> usize {
        self.0.len()
    }
    fn q_value(&mut self, x: &[f64; 1], action: usize) -> Result<f64, &'static str> {
        self.0.get(action).map(|q| q * x[0]).ok_or("no such action")
    }
}

#[test]
fn choose_by_q_scores_every_action_by_its_q_value() {
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(7);
    let mut q = QTable(vec![1.0, 3.0, -2.0, 2.0]);
    let c = choose_by_q(&mut q, &[1.0], EpsilonGreedy::GREEDY, &mut rng).unwrap();
    assert_eq!((c.action, c.greedy, c.best_score, c.runner_up), (1, 1, 3.0, Some(2.0)));
    // Negative states reverse the order.
    let c = choose_by_q(&mut q, &[-1.0], EpsilonGreedy::GREEDY, &mut rng).unwrap();
    assert_eq!((c.action, c.best_score), (2, 2.0));
    for _ in 0..50 {
        let c = choose_by_q(&mut q, &[1.0], EpsilonGreedy::new(1.0).unwrap(), &mut rng).unwrap();
        assert!(c.explored && c.action != 1 && c.score == q.0[c.action]);
    }
    assert_eq!(choose_by_q(&mut QTable(vec![]), &[1.0], EpsilonGreedy::GREEDY, &mut rng), Err(PolicyError::NoActions));
}

const DS: usize = 3;

fn trained_sarsa() -> GpSarsa<f64, Gaussian<f64>, VecStorage<f64, DS>, DS> {
    let config =
        LearnerConfig { discount: 0.9, noise_variance: 0.1, ald_threshold: 1e-3, noise: NoiseModel::MonteCarlo };
    let mut q = GpSarsa::new(
        Gaussian { length_scale: 0.7, amplitude: 2.0 },
        ActionKernel { cross: 0.2 },
        3,
        config,
        VecStorage::new(64),
    );
    for (i, e) in random_episodes::<DS>(21, 10, 5, 0.3).iter().enumerate() {
        q.start_episode(&e.states[0], i % 3).unwrap();
        for t in 0..e.transitions() {
            match e.states.get(t + 1) {
                Some(x) => {
                    q.observe(e.rewards[t] * (1.0 + (t % 3) as f64), NextPair::Pair(x, (t + 2 * i) % 3)).unwrap()
                }
                None => q.observe(e.rewards[t], NextPair::Terminal).unwrap(),
            };
        }
    }
    q
}

/// The trait impls of the crate's own estimators: a GPSARSA learner and a frozen
/// state-action model are `QFunction`s with their action count and their own Q-values, a
/// state-value learner and a frozen state-value model are `ValueFunction`s, and the
/// policy functions pick the argmax of exactly those values.
#[test]
fn learners_and_frozen_models_drive_the_policies() {
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(8);
    let mut q = trained_sarsa();
    let options = FreezeOptions { scalar: ScalarKind::F64, include_variance: false, task_fingerprint: None };
    let mut bytes = vec![0u8; q.frozen_len(options).unwrap()];
    q.freeze_into(options, &mut bytes, &mut [0.0; 64]).unwrap();
    let mut frozen = FrozenModel::<f64, DS>::parse(&bytes).unwrap();
    assert_eq!(QFunction::action_count(&q), 3);
    assert_eq!(QFunction::action_count(&frozen), 3);
    let mut distinct = 0;
    for x in uniform_points::<DS>(9, 20, 1.0) {
        let direct: Vec<f64> = (0..3).map(|a| q.q_value(&x, a).unwrap()).collect();
        for (a, &d) in direct.iter().enumerate() {
            assert_eq!(QFunction::q_value(&mut q, &x, a), Ok(d));
            let f = QFunction::q_value(&mut frozen, &x, a).unwrap();
            assert!((f - d).abs() <= 1e-9 * (1.0 + d.abs()), "frozen {f} vs learner {d}");
        }
        let best = (0..3).fold(0, |b, a| if direct[a] > direct[b] { a } else { b });
        distinct += usize::from(best != 0);
        let c = choose_by_q(&mut q, &x, EpsilonGreedy::GREEDY, &mut rng).unwrap();
        assert_eq!((c.action, c.best_score), (best, direct[best]));
        let c = choose_by_q(&mut frozen, &x, EpsilonGreedy::GREEDY, &mut rng).unwrap();
        assert_eq!(c.action, best);
    }
    assert!(distinct > 0, "the probes must not all prefer action 0");
    assert!(QFunction::q_value(&mut frozen, &[0.0; DS], 3).is_err());
    assert!(ValueFunction::value(&mut frozen, &[0.0; DS]).is_err(), "a state-action model has no state values");

    // State values: a learner and its frozen model behind `choose_by_lookahead`.
    let config =
        LearnerConfig { discount: 1.0, noise_variance: 0.1, ald_threshold: 1e-3, noise: NoiseModel::Deterministic };
    let mut l: Learner<f64, _, VecStorage<f64, 1>, 1> =
        Learner::new(Gaussian { length_scale: 0.5, amplitude: 1.0 }, config, VecStorage::new(16));
    for start in [0.0, 0.5, 1.0] {
        l.start_episode(&[start]).unwrap();
        l.observe(-1.0, Next::State(&[start + 0.3])).unwrap();
        l.observe(10.0 * start, Next::Terminal).unwrap();
    }
    let mut bytes = vec![0u8; l.frozen_len(options).unwrap()];
    l.freeze_into(options, &mut bytes, &mut [0.0; 16]).unwrap();
    let mut frozen_v = FrozenModel::<f64, 1>::parse(&bytes).unwrap();
    let successors = vec![(-1.0, Some([0.1])), (-1.0, Some([1.3])), (0.5, None), (-1.0, Some([0.6]))];
    let expected: Vec<f64> =
        successors.iter().map(|(r, x)| r + x.map_or(0.0, |x| 0.9 * l.value(&x).unwrap())).collect();
    let best = (0..4).fold(0, |b, a| if expected[a] > expected[b] { a } else { b });
    for x in [[0.1], [1.3]] {
        assert_eq!(ValueFunction::value(&mut l, &x), l.value(&x));
        let f = ValueFunction::value(&mut frozen_v, &x).unwrap();
        assert!((f - l.value(&x).unwrap()).abs() <= 1e-9);
    }
    let mut model = Model { successors: successors.clone(), calls: 0 };
    let c = choose_by_lookahead(&mut l, &mut model, 0.9, EpsilonGreedy::GREEDY, &mut rng).unwrap();
    assert_eq!((c.action, c.best_score), (best, expected[best]));
    let mut model = Model { successors, calls: 0 };
    let c = choose_by_lookahead(&mut frozen_v, &mut model, 0.9, EpsilonGreedy::GREEDY, &mut rng).unwrap();
    assert_eq!(c.action, best);
    assert!((c.best_score - expected[best]).abs() <= 1e-9);
}
