//! The arm's kinematic state.

use serde::{Deserialize, Serialize};

use super::error::StateError;

/// Positions and velocities of all 2N + 2 nodes plus the base angle and angular velocity.
///
/// Nodes are in pair-major order u0, l0, u1, l1, … (u = dorsal, l = ventral), each as
/// `[x, y, vx, vy]`. The base angle θ is the direction of u0 − l0 (π/2 for the upright rod of
/// both presets' initial states) and is kept continuous (not wrapped) except where the config
/// asks for Java's wrapping. With a fixed base θ is constant and ω = 0.
///
/// A state is plain data: cheap to clone, `Send`, serialisable. Whether it is valid for a
/// particular arm is checked by [`ArmModel::check_state`](super::ArmModel::check_state).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ArmState {
    nodes: Vec<[f64; 4]>,
    base_angle: f64,
    base_omega: f64,
}

impl ArmState {
    /// Builds a state from its parts (not validated against any model).
    pub fn new(nodes: Vec<[f64; 4]>, base_angle: f64, base_omega: f64) -> Self {
        ArmState { nodes, base_angle, base_omega }
    }

    /// Builds a state from the 4(2N + 2)-vector of [`ArmState::to_vector`]; the base angle and
    /// angular velocity are derived from the base pair (angle of u0 − l0 in (−π, π], and
    /// ω = (u0 − l0) × (v_u0 − v_l0) / |u0 − l0|²).
    pub fn from_vector(v: &[f64]) -> Result<Self, StateError> {
        if v.len() < 16 || !v.len().is_multiple_of(8) {
            return Err(StateError::WrongLength {
                what: "vector entries",
                expected: 8 * (v.len() / 8).max(2),
                got: v.len(),
            });
        }
        let nodes: Vec<[f64; 4]> = v.chunks_exact(4).map(|c| [c[0], c[1], c[2], c[3]]).collect();
        let (u, l) = (nodes[0], nodes[1]);
        let (dx, dy) = (u[0] - l[0], u[1] - l[1]);
        let (dvx, dvy) = (u[2] - l[2], u[3] - l[3]);
        let r2 = dx * dx + dy * dy;
        let angle = dy.atan2(dx);
        let omega = if r2 > 0.0 { (dx * dvy - dy * dvx) / r2 } else { 0.0 };
        Ok(ArmState::new(nodes, angle, omega))
    }

    /// Same as [`ArmState::from_vector`] but with the base angle and angular velocity given.
    pub fn from_vector_with_base(v: &[f64], base_angle: f64, base_omega: f64) -> Result<Self, StateError> {
        let mut s = Self::from_vector(v)?;
        s.base_angle = base_angle;
        s.base_omega = base_omega;
        Ok(s)
    }

    /// The 4(2N + 2) numbers x, y, vx, vy of every node in pair-major order (88 for N = 10).
    pub fn to_vector(&self) -> Vec<f64> {
        self.nodes.iter().flatten().copied().collect()
    }

    /// All nodes, pair-major, each `[x, y, vx, vy]`.
    pub fn nodes(&self) -> &[[f64; 4]] {
        &self.nodes
    }

    /// Mutable access to the nodes (re-check the state with the model before stepping).
    pub fn nodes_mut(&mut self) -> &mut [[f64; 4]] {
        &mut self.nodes
    }

    /// Number of compartments N.
    pub fn compartments(&self) -> usize {
        (self.nodes.len() / 2).saturating_sub(1)
    }

    /// Base angle θ (radians).
    pub fn base_angle(&self) -> f64 {
        self.base_angle
    }

    /// Base angular velocity ω.
    pub fn base_omega(&self) -> f64 {
        self.base_omega
    }

    /// Dorsal node u_i.
    pub fn dorsal(&self, i: usize) -> Option<[f64; 4]> {
        self.nodes.get(2 * i).copied()
    }

    /// Ventral node l_i.
    pub fn ventral(&self, i: usize) -> Option<[f64; 4]> {
        self.nodes.get(2 * i + 1).copied()
    }

    /// The two tip nodes (u_N, l_N); NaN for a state with fewer than two nodes.
    fn tip_pair(&self) -> ([f64; 4], [f64; 4]) {
        match self.nodes.len().checked_sub(2).map(|k| (self.nodes.get(k), self.nodes.get(k + 1))) {
            Some((Some(u), Some(l))) => (*u, *l),
            _ => ([f64::NAN; 4], [f64::NAN; 4]),
        }
    }

    /// Position of the dorsal tip node u_N (NaN for a state without nodes).
    pub fn tip(&self) -> [f64; 2] {
        let (u, _) = self.tip_pair();
        [u[0], u[1]]
    }

    /// Midpoint of the two tip nodes (NaN for a state without nodes).
    pub fn tip_centre(&self) -> [f64; 2] {
        let (u, l) = self.tip_pair();
        [0.5 * (u[0] + l[0]), 0.5 * (u[1] + l[1])]
    }

    /// The mirror image in the x axis with dorsal and ventral swapped; θ → π − θ, ω → −ω.
    pub fn mirrored(&self) -> Self {
        let mut nodes = Vec::with_capacity(self.nodes.len());
        for pair in self.nodes.chunks_exact(2) {
            let m = |n: [f64; 4]| [n[0], -n[1], n[2], -n[3]];
            nodes.push(m(pair[1]));
            nodes.push(m(pair[0]));
        }
        ArmState::new(nodes, std::f64::consts::PI - self.base_angle, -self.base_omega)
    }
}
