//! One-step lookahead: simulate every action from the current state, as the paper's
//! optimistic policy iteration does ("since the dynamics are deterministic, we used the
//! simulation to determine the identity of successor states").
//!
//! A successor whose simulation failed is never chosen while another action simulates: a
//! failure is a breakdown of the simulator, not a task outcome, and scoring it with the
//! task's `failure` reward (an absorbing −2, cheaper than several −1 steps) would teach the
//! controller to break the simulator. Such actions are left out of the choice (as if scored
//! −∞), exploration included; only when every action fails is the choice made among all of
//! them, and the episode then ends with the failure.

use std::convert::Infallible;

use anyhow::Result;
use gptd_core::{Choice, EpsilonGreedy, PolicyError, Successor, SuccessorModel, ValueFunction, choose_by_lookahead};
use rand_core::Rng;
use rayon::prelude::*;

use crate::arm::{ArmState, Workspace};
use crate::env::{Environment, Features, Outcome, STATE_DIM, Transition};

/// The simulated successors of one state under every action.
#[derive(Debug, Clone)]
pub struct Lookahead {
    transitions: Vec<Transition>,
    /// The actions that can be chosen: those whose simulation did not fail, or all of them
    /// if every one failed.
    viable: Vec<usize>,
}

impl Lookahead {
    /// Simulates all actions from `state`. With `parallel`, actions run on the rayon pool; the
    /// result is identical either way, because every successor is a pure function of
    /// (state, action).
    pub fn simulate(env: &Environment, state: &ArmState, parallel: bool, ws: &mut Workspace) -> Result<Lookahead> {
        let transitions: Vec<Transition> = if parallel {
            (0..env.action_count())
                .into_par_iter()
                .map_init(|| env.workspace(), |ws, a| env.step(state, a, ws))
                .collect::<Result<_>>()?
        } else {
            (0..env.action_count()).map(|a| env.step(state, a, ws)).collect::<Result<_>>()?
        };
        Ok(Lookahead::from_transitions(transitions))
    }

    /// A lookahead from already simulated transitions, indexed by action.
    pub fn from_transitions(transitions: Vec<Transition>) -> Lookahead {
        let mut viable: Vec<usize> =
            (0..transitions.len()).filter(|&a| !matches!(transitions[a].outcome, Outcome::Failure(_))).collect();
        if viable.is_empty() {
            viable = (0..transitions.len()).collect();
        }
        Lookahead { transitions, viable }
    }

    /// Number of actions simulated.
    pub fn action_count(&self) -> usize {
        self.transitions.len()
    }

    /// The transition of `action`.
    pub fn transition(&self, action: usize) -> &Transition {
        &self.transitions[action]
    }

    /// The successor states whose value a choice queries: those of the viable actions whose
    /// transition does not end the episode.
    pub fn queried_successors(&self) -> impl Iterator<Item = &ArmState> + '_ {
        self.viable.iter().map(|&a| &self.transitions[a]).filter(|t| !t.outcome.is_terminal()).map(|t| &t.state)
    }

    /// Takes the transition of `action` out of the lookahead.
    pub fn into_transition(mut self, action: usize) -> Transition {
        self.transitions.swap_remove(action)
    }

    /// ε-greedy choice on r + γ·V̂(x′) among the viable actions (see the module docs); the
    /// returned `action` and `greedy` are indices into the full action set.
    pub fn choose<V, R>(
        &self,
        values: &mut V,
        discount: f64,
        exploration: EpsilonGreedy,
        rng: &mut R,
    ) -> Result<Choice<f64>, PolicyError<V::Error, Infallible>>
    where
        V: ValueFunction<f64, STATE_DIM> + ?Sized,
        R: Rng + ?Sized,
    {
        let mut view = Viable { look: self, features: [0.0; STATE_DIM] };
        let choice = choose_by_lookahead(values, &mut view, discount, exploration, rng)?;
        Ok(Choice { action: self.viable[choice.action], greedy: self.viable[choice.greedy], ..choice })
    }
}

/// The viable actions of a lookahead as a successor model; kernel inputs are built on
/// demand (they are the successor's node coordinates, so storing them would double the
/// memory of a cached lookahead for nothing).
struct Viable<'a> {
    look: &'a Lookahead,
    features: Features,
}

impl SuccessorModel<f64, STATE_DIM> for Viable<'_> {
    type Error = Infallible;

    fn action_count(&self) -> usize {
        self.look.viable.len()
    }

    fn successor(&mut self, index: usize) -> Result<Successor<'_, f64, STATE_DIM>, Self::Error> {
        let t = &self.look.transitions[self.look.viable[index]];
        if t.outcome.is_terminal() {
            return Ok(Successor { reward: t.reward, next: None });
        }
        for (chunk, node) in self.features.chunks_exact_mut(4).zip(t.state.nodes()) {
            chunk.copy_from_slice(node);
        }
        Ok(Successor { reward: t.reward, next: Some(&self.features) })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::arm::SimError;
    use rand_core::SeedableRng;
    use rand_xoshiro::Xoshiro256PlusPlus;

    /// V̂ ≡ the given value everywhere.
    struct Constant(f64);
    impl ValueFunction<f64, STATE_DIM> for Constant {
        type Error = Infallible;
        fn value(&mut self, _: &Features) -> Result<f64, Infallible> {
            Ok(self.0)
        }
    }

    fn transition(reward: f64, outcome: Outcome) -> Transition {
        Transition { state: ArmState::new(vec![[0.0; 4]; 22], 0.0, 0.0), reward, energy: 0.0, outcome }
    }

    fn failure() -> Outcome {
        Outcome::Failure(SimError::BadCircle { index: 0 })
    }

    /// A failed successor scored −2 would beat three −1 steps of a running successor whose
    /// value is −3; it must not be chosen, greedily or by exploration.
    #[test]
    fn a_failing_action_is_never_chosen_while_another_simulates() {
        let look = Lookahead::from_transitions(vec![
            transition(-1.0, Outcome::Running),
            transition(-2.0, failure()),
            transition(-1.0, Outcome::Running),
        ]);
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(1);
        let greedy = look.choose(&mut Constant(-3.0), 1.0, EpsilonGreedy::GREEDY, &mut rng).unwrap();
        assert_eq!(greedy.action, 0);
        assert_eq!(greedy.runner_up, Some(-4.0), "the failed action must not be the runner-up either");
        let always_explore = EpsilonGreedy::new(1.0).unwrap();
        for _ in 0..50 {
            let c = look.choose(&mut Constant(-3.0), 1.0, always_explore, &mut rng).unwrap();
            assert_eq!(c.action, 2, "exploration may only pick the other viable action");
        }
        // Actions are reported by their own index, the greedy one too, past a failed action.
        let look = Lookahead::from_transitions(vec![
            transition(-1.0, failure()),
            transition(-1.0, Outcome::Running),
            transition(-2.0, Outcome::Running),
        ]);
        let greedy = look.choose(&mut Constant(-3.0), 1.0, EpsilonGreedy::GREEDY, &mut rng).unwrap();
        assert_eq!((greedy.action, greedy.greedy), (1, 1));
        let explored = look.choose(&mut Constant(-3.0), 1.0, always_explore, &mut rng).unwrap();
        assert_eq!((explored.action, explored.greedy, explored.explored), (2, 1, true));
    }

    #[test]
    fn when_every_action_fails_the_choice_is_among_all() {
        let look = Lookahead::from_transitions(vec![transition(-2.0, failure()), transition(-2.0, failure())]);
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(1);
        let c = look.choose(&mut Constant(0.0), 1.0, EpsilonGreedy::GREEDY, &mut rng).unwrap();
        assert_eq!(c.action, 0);
        assert!(matches!(look.transition(c.action).outcome, Outcome::Failure(_)));
    }

    /// Training simulates the successors on the rayon pool and evaluation one after the
    /// other: both must give every action's successor, the one a single step gives.
    #[test]
    fn parallel_and_sequential_lookaheads_simulate_every_action_alike() {
        let env = Environment::new(crate::task::TaskSpec::builtin("fixed-zero-g").unwrap()).unwrap();
        let mut ws = env.workspace();
        let start = env.model().initial_state();
        let sequential = Lookahead::simulate(&env, &start, false, &mut ws).unwrap();
        let parallel = Lookahead::simulate(&env, &start, true, &mut ws).unwrap();
        assert_eq!((sequential.action_count(), parallel.action_count()), (env.action_count(), env.action_count()));
        for a in 0..env.action_count() {
            let step = env.step(&start, a, &mut ws).unwrap();
            for t in [sequential.transition(a), parallel.transition(a)] {
                assert!(
                    t.state == step.state
                        && t.reward == step.reward
                        && t.energy == step.energy
                        && t.outcome == step.outcome,
                    "action {a}"
                );
            }
        }
    }

    /// Every terminal successor, the obstacle's as well as the goal's, scores its reward
    /// alone: valuing the state beyond it by V̂ would make a touch of the obstacle look like
    /// a step on.
    #[test]
    fn terminal_successors_score_their_reward_alone() {
        let look = Lookahead::from_transitions(vec![
            transition(-2.0, Outcome::Obstacle { time: 0.1 }),
            transition(-1.0, Outcome::Running),
            transition(10.0, Outcome::Goal { time: 0.2 }),
        ]);
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(1);
        let greedy = look.choose(&mut Constant(100.0), 1.0, EpsilonGreedy::GREEDY, &mut rng).unwrap();
        assert_eq!((greedy.action, greedy.best_score, greedy.runner_up), (1, 99.0, Some(10.0)));
        let explore = EpsilonGreedy::new(1.0).unwrap();
        let scores: Vec<(usize, f64)> = (0..50)
            .map(|_| look.choose(&mut Constant(100.0), 1.0, explore, &mut rng).unwrap())
            .map(|c| (c.action, c.score))
            .collect();
        assert!(scores.contains(&(0, -2.0)) && scores.contains(&(2, 10.0)), "{scores:?}");
        assert!(scores.iter().all(|&(a, s)| s == [-2.0, 99.0, 10.0][a]), "{scores:?}");
    }
}
