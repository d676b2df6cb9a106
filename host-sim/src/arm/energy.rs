//! Mechanical energy of a state (for conservation tests and diagnostics).
//!
//! The muscle energy *expended* per interval, reported by [`ArmModel::step`], is a different
//! quantity; see [`EnergyModel`](super::EnergyModel).

use super::model::{ArmModel, Gravity, Pressure};
use super::state::ArmState;

/// Decomposition of the mechanical energy of a state.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct MechanicalEnergy {
    /// ½Σ m|v|² (the rotating base rod's ½Jω² is its two nodes' share).
    pub kinetic: f64,
    /// Σ ½·(k_act·a + k_pas)·L0·(λ − λmin)₊² over muscles, at the given activations.
    pub elastic: f64,
    /// Pressure potential: (4/3)√Pc·|ΔA|^{3/2} (Java law) or (κ/2)(A − A0)² (linear penalty).
    pub pressure: f64,
    /// Gravitational potential of the net vertical force (Java: g·m·(y − surface)₊).
    pub gravity: f64,
}

impl MechanicalEnergy {
    /// Sum of all terms.
    pub fn total(&self) -> f64 {
        self.kinetic + self.elastic + self.pressure + self.gravity
    }
}

impl ArmModel {
    /// Mechanical energy of `state` with muscle activations `act` (3N + 2 values) setting the
    /// spring constants. With zero activation and no torque it can only decrease in time
    /// (damping and drag dissipate), up to integration error.
    ///
    /// A state of another arm (a different node count) has no meaning here: its energy is
    /// reported as NaN.
    pub fn mechanical_energy(&self, state: &ArmState, act: &[f64]) -> MechanicalEnergy {
        let nodes = state.nodes();
        if nodes.len() != self.node_count() {
            let nan = f64::NAN;
            return MechanicalEnergy { kinetic: nan, elastic: nan, pressure: nan, gravity: nan };
        }
        let mut e = MechanicalEnergy::default();
        for (k, n) in nodes.iter().enumerate() {
            e.kinetic += 0.5 * self.mass[k] * (n[2] * n[2] + n[3] * n[3]);
        }
        for m in &self.muscles {
            let (p1, p2) = (nodes[m.n1], nodes[m.n2]);
            let len = ((p2[0] - p1[0]).powi(2) + (p2[1] - p1[1]).powi(2)).sqrt();
            let ext = (len / m.l0 - self.lambda_min).max(0.0);
            let a = act.get(m.act).copied().unwrap_or(0.0);
            e.elastic += 0.5 * (m.k_act * a + m.k_pas) * m.l0 * ext * ext;
        }
        for c in &self.comps {
            let p = |j: usize| {
                let n = nodes[c.corners[j]];
                [n[0], n[1]]
            };
            let area = super::geometry::signed_area(p(0), p(1), p(2), p(3));
            e.pressure += match self.pressure {
                Pressure::Sqrt => {
                    let da = (area.abs() - c.rest_area.abs()).abs();
                    4.0 / 3.0 * c.pressure_coef.sqrt() * da.powf(1.5)
                }
                Pressure::Linear => c.pressure_coef * (area - c.rest_area).powi(2),
                // An exact constraint stores no energy.
                Pressure::Constraint => 0.0,
            };
        }
        for (k, n) in nodes.iter().enumerate() {
            e.gravity += match self.gravity {
                Gravity::Surface { g, level } => g * self.mass[k] * (n[1] - level).max(0.0),
                Gravity::Net => self.weight[k] * n[1],
            };
        }
        e
    }
}
