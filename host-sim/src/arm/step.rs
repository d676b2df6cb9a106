//! One decision interval: integrate with activations held constant, checking every substep
//! for failure, area error and contact.

use std::f64::consts::PI;

use serde::{Deserialize, Serialize};

use super::activation::Activations;
use super::config::BaseMode;
use super::contact::{Circle, CircleContact, ContactEvent, ContactPart, arm_touches, tip_touches};
use super::error::SimError;
use super::forces::ForceSummary;
use super::geometry::signed_area;
use super::integrator::{Substep, Workspace};
use super::model::ArmModel;
use super::state::ArmState;

/// Stop integrating as soon as a given circle is touched.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct StopCondition {
    /// Index into the `circles` slice passed to the step.
    pub circle: usize,
    /// Which contact counts.
    pub part: ContactPart,
}

/// Options of [`ArmModel::step_with`].
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct StepOptions {
    /// Stop at the first substep (including substep 0, the initial state) at which any of
    /// these contacts occurs.
    pub stop_at: Vec<StopCondition>,
}

impl StepOptions {
    /// Options that stop at the first contact of `part` with circle `circle`.
    pub fn stop_at(circle: usize, part: ContactPart) -> Self {
        StepOptions { stop_at: vec![StopCondition { circle, part }] }
    }
}

/// An early stop caused by a [`StopCondition`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct StopEvent {
    /// The condition that fired (the first in `stop_at` order if several fire together).
    pub condition: StopCondition,
    /// Substep index at which integration stopped (0 = the initial state).
    pub substep: usize,
    /// Time since the start of the interval.
    pub time: f64,
}

/// Result of one decision interval.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StepReport {
    /// State at the end of the interval (or at the early stop).
    pub state: ArmState,
    /// Muscle energy expended over the simulated time (see [`EnergyModel`](super::EnergyModel)).
    pub energy: f64,
    /// max over compartments and substeps 1..=`substeps` of |A/A0 − 1|.
    pub max_area_error: f64,
    /// Substeps integrated (the full count unless stopped early).
    pub substeps: usize,
    /// Integrator steps actually taken: equal to `substeps` for RK4 and the fixed-step
    /// implicit Euler, more where ROS2 split a substep into halves to keep its linearisation
    /// local (after abrupt activation changes); for the adaptive implicit Euler, the implicit
    /// Euler solves of all its attempts, accepted or not (three per attempt).
    pub integrator_steps: usize,
    /// Simulated time (`substeps` × dt).
    pub duration: f64,
    /// Per circle, first contacts of any part and of a tip node, checked at every substep.
    pub contacts: Vec<CircleContact>,
    /// Set if integration stopped early at a contact.
    pub stopped: Option<StopEvent>,
}

impl ArmModel {
    /// Advances `state` by one decision interval with activations `act` held constant,
    /// reporting contacts with `circles`. Pure and deterministic: equal inputs give
    /// bit-identical outputs. Allocates one [`Workspace`]; use [`ArmModel::step_with`] to reuse one.
    pub fn step(&self, state: &ArmState, act: &Activations, circles: &[Circle]) -> Result<StepReport, SimError> {
        let mut ws = self.workspace();
        self.step_with(state, act, circles, &StepOptions::default(), &mut ws)
    }

    /// [`ArmModel::step`] with options (early stop at contact) and caller-provided scratch.
    pub fn step_with(
        &self,
        state: &ArmState,
        act: &Activations,
        circles: &[Circle],
        opts: &StepOptions,
        ws: &mut Workspace,
    ) -> Result<StepReport, SimError> {
        self.check_state(state)?;
        self.check_activations(act)?;
        if !self.fits(ws) {
            return Err(SimError::WrongWorkspace);
        }
        if let Some(index) =
            circles.iter().position(|c| !(c.x.is_finite() && c.y.is_finite() && c.r.is_finite() && c.r >= 0.0))
        {
            return Err(SimError::BadCircle { index });
        }
        for c in &opts.stop_at {
            if c.circle >= circles.len() {
                return Err(SimError::NoSuchCircle { index: c.circle, count: circles.len() });
            }
        }
        let a = act.as_slice();
        let rotating = self.base.mode == BaseMode::Rotating;
        let mut theta = state.base_angle();
        if rotating && self.base.wrap {
            // Java wraps θ when it reads the state at the start of each env step.
            while theta > PI {
                theta -= 2.0 * PI;
            }
            while theta < -PI {
                theta += 2.0 * PI;
            }
        }
        let omega = if rotating { state.base_omega() } else { 0.0 };
        self.load(ws, state.nodes(), theta, omega);
        ws.nodes.copy_from_slice(state.nodes());

        let dt = self.config.dt;
        let mut contacts = vec![CircleContact::default(); circles.len()];
        let mut stopped = self.check_contacts(&ws.nodes, circles, opts, 0, 0.0, &mut contacts);
        let mut energy = 0.0;
        let mut max_area_error: f64 = 0.0;
        let mut done = 0;
        let mut internal = 0;
        if stopped.is_none() {
            for s in 1..=self.substeps {
                let time = s as f64 * dt;
                match self.substep(ws, a, dt) {
                    Substep::Ok { energy: e, steps } => {
                        energy += e;
                        internal += steps;
                    }
                    Substep::Singular { unknown, pivot } => {
                        return Err(SimError::SingularMatrix { substep: s, unknown, pivot });
                    }
                    Substep::Constraint { reason, residual } => {
                        return Err(SimError::Constraint { substep: s, time, reason, residual });
                    }
                    // `substep` resolves TooLarge by splitting; it never reaches here.
                    Substep::TooLarge => {}
                }
                if let Some(node) = self.first_non_finite(ws) {
                    return Err(SimError::NonFinite { node, substep: s, time });
                }
                self.sync_nodes(ws);
                let err = self.check_areas(&ws.nodes, s, time)?;
                max_area_error = max_area_error.max(err);
                done = s;
                stopped = self.check_contacts(&ws.nodes, circles, opts, s, time, &mut contacts);
                if stopped.is_some() {
                    break;
                }
            }
        }
        let (theta_out, omega_out) = if rotating { self.base_of(ws) } else { (state.base_angle(), 0.0) };
        if !energy.is_finite() {
            return Err(SimError::NonFinite { node: self.node_count(), substep: done, time: done as f64 * dt });
        }
        Ok(StepReport {
            state: ArmState::new(ws.nodes.clone(), theta_out, omega_out),
            energy,
            max_area_error,
            substeps: done,
            integrator_steps: internal,
            duration: done as f64 * dt,
            contacts,
            stopped,
        })
    }

    /// Largest |A/A0 − 1| over compartments; errors on inversion or tolerance breach.
    fn check_areas(&self, nodes: &[[f64; 4]], substep: usize, time: f64) -> Result<f64, SimError> {
        let mut worst: f64 = 0.0;
        for (i, c) in self.comps.iter().enumerate() {
            let p = |j: usize| {
                let n = nodes[c.corners[j]];
                [n[0], n[1]]
            };
            let area = signed_area(p(0), p(1), p(2), p(3));
            if !super::model::is_positive(area) {
                return Err(SimError::InvertedCompartment { compartment: i + 1, substep, time, area });
            }
            if super::geometry::is_twisted(p(0), p(1), p(2), p(3)) {
                return Err(SimError::TwistedCompartment { compartment: i + 1, substep, time });
            }
            let err = (area / c.rest_area - 1.0).abs();
            if err > self.config.area_tolerance {
                return Err(SimError::AreaTolerance {
                    compartment: i + 1,
                    substep,
                    time,
                    error: err,
                    tolerance: self.config.area_tolerance,
                });
            }
            worst = worst.max(err);
        }
        Ok(worst)
    }

    fn check_contacts(
        &self,
        nodes: &[[f64; 4]],
        circles: &[Circle],
        opts: &StepOptions,
        substep: usize,
        time: f64,
        contacts: &mut [CircleContact],
    ) -> Option<StopEvent> {
        let event = ContactEvent { substep, time };
        for (c, rec) in circles.iter().zip(contacts.iter_mut()) {
            if rec.any.is_none() && arm_touches(nodes, c) {
                rec.any = Some(event);
            }
            if rec.tip.is_none() && tip_touches(nodes, c) {
                rec.tip = Some(event);
            }
        }
        opts.stop_at.iter().find_map(|cond| {
            let hit = contacts[cond.circle].get(cond.part);
            (hit.map(|e| e.substep) == Some(substep)).then_some(StopEvent { condition: *cond, substep, time })
        })
    }

    /// Evaluates the net force on every node of `state` (written to `out`, 2N + 2 entries)
    /// for activations `act`: muscles, pressure, drag, gravity and buoyancy. Returns the
    /// muscle power and base torque. No allocation.
    pub fn forces(&self, state: &ArmState, act: &Activations, out: &mut [[f64; 2]]) -> Result<ForceSummary, SimError> {
        self.check_state(state)?;
        self.check_activations(act)?;
        if out.len() != self.node_count() {
            return Err(SimError::State(super::error::StateError::WrongLength {
                what: "force slots",
                expected: self.node_count(),
                got: out.len(),
            }));
        }
        let omega = if self.base.mode == BaseMode::Rotating { state.base_omega() } else { 0.0 };
        Ok(self.eval_forces(state.nodes(), act.as_slice(), omega, out))
    }

    /// Force evaluation on raw node states (pair-major `[x, y, vx, vy]`) with only the sizes
    /// checked — the cheapest entry point, for benchmarks and property tests that produce
    /// states which [`ArmModel::check_state`] would reject (e.g. random perturbations).
    pub fn forces_raw(
        &self,
        nodes: &[[f64; 4]],
        act: &Activations,
        omega: f64,
        out: &mut [[f64; 2]],
    ) -> Result<ForceSummary, SimError> {
        self.check_activations(act)?;
        for (what, got) in [("nodes", nodes.len()), ("force slots", out.len())] {
            if got != self.node_count() {
                return Err(SimError::State(super::error::StateError::WrongLength {
                    what,
                    expected: self.node_count(),
                    got,
                }));
            }
        }
        Ok(self.eval_forces(nodes, act.as_slice(), omega, out))
    }

    /// Performs exactly one integrator substep of length dt from `state` (no area or contact
    /// checks; for tests and benchmarks). Returns the new state and the energy spent.
    pub fn substep_once(
        &self,
        state: &ArmState,
        act: &Activations,
        ws: &mut Workspace,
    ) -> Result<(ArmState, f64), SimError> {
        self.check_state(state)?;
        self.check_activations(act)?;
        if !self.fits(ws) {
            return Err(SimError::WrongWorkspace);
        }
        let omega = if self.base.mode == BaseMode::Rotating { state.base_omega() } else { 0.0 };
        self.load(ws, state.nodes(), state.base_angle(), omega);
        let e = match self.substep(ws, act.as_slice(), self.config.dt) {
            Substep::Ok { energy, .. } => energy,
            Substep::TooLarge => 0.0,
            Substep::Constraint { reason, residual } => {
                return Err(SimError::Constraint { substep: 1, time: self.config.dt, reason, residual });
            }
            Substep::Singular { unknown, pivot } => {
                return Err(SimError::SingularMatrix { substep: 1, unknown, pivot });
            }
        };
        if let Some(node) = self.first_non_finite(ws) {
            return Err(SimError::NonFinite { node, substep: 1, time: self.config.dt });
        }
        self.sync_nodes(ws);
        let (t, w) = if self.base.mode == BaseMode::Rotating { self.base_of(ws) } else { (state.base_angle(), 0.0) };
        Ok((ArmState::new(ws.nodes.clone(), t, w), e))
    }
}
