//! Action selection: greedy ties, ε-greedy statistics, exploration over the *other* actions,
//! lookahead with terminal successors, determinism under a seed, and error cases.

use gptd_core::{
    Choice, EpsilonGreedy, PolicyError, Successor, SuccessorModel, ValueFunction, choose, choose_by_lookahead,
    epsilon_schedule,
};
use rand_core::SeedableRng;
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
    let mut nan_reward = Model { successors: vec![(f64::NAN, None)], calls: 0 };
    assert_eq!(
        choose_by_lookahead(&mut Table, &mut nan_reward, 1.0, EpsilonGreedy::GREEDY, &mut rng),
        Err(PolicyError::NonFiniteScore)
    );
}
