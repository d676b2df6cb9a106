//! One-step lookahead: simulate every action from the current state, as the paper's
//! optimistic policy iteration does ("since the dynamics are deterministic, we used the
//! simulation to determine the identity of successor states").

use anyhow::Result;
use gptd_core::{Successor, SuccessorModel};
use rayon::prelude::*;

use crate::arm::{ArmState, Workspace};
use crate::env::{Environment, Features, STATE_DIM, Transition};

/// The simulated successors of one state under every action.
pub struct Lookahead {
    transitions: Vec<Transition>,
    features: Vec<Features>,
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
        let features = transitions.iter().map(|t| env.features(&t.state)).collect();
        Ok(Lookahead { transitions, features })
    }

    /// The transition of `action`.
    pub fn transition(&self, action: usize) -> &Transition {
        &self.transitions[action]
    }

    /// Takes the transition of `action` out of the lookahead.
    pub fn into_transition(mut self, action: usize) -> Transition {
        self.transitions.swap_remove(action)
    }

    /// The kernel input of the successor under `action`.
    pub fn features(&self, action: usize) -> &Features {
        &self.features[action]
    }
}

impl SuccessorModel<f64, STATE_DIM> for Lookahead {
    type Error = std::convert::Infallible;

    fn action_count(&self) -> usize {
        self.transitions.len()
    }

    fn successor(&mut self, action: usize) -> Result<Successor<'_, f64, STATE_DIM>, Self::Error> {
        let t = &self.transitions[action];
        let next = if t.outcome.is_terminal() { None } else { Some(&self.features[action]) };
        Ok(Successor { reward: t.reward, next })
    }
}
