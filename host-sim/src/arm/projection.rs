//! Area post-projection after each implicit step.
//!
//! A linearly implicit step keeps each (bilinear) compartment area on its *linearised* path:
//! the new areas are A_n + ∇A_n·Δq up to an O(Δq²) error from the area's curvature. With a
//! stiff area penalty that second-order error is turned into large spurious pressure forces in
//! the next step, which made long steps blow up. So after every ROS2 step the positions are
//! projected (mass-weighted, Δq = M⁻¹Gᵀλ with (G M⁻¹ Gᵀ)λ = A_target − A(q)) onto the
//! linearised areas A_target = A_n + ∇A_n·Δq. This removes exactly the curvature error and
//! nothing else: the penalty keeps the small compression that carries the pressure (projecting
//! onto A0 instead would destroy it every step and create an error ∝ 1/dt). G M⁻¹ Gᵀ is
//! tridiagonal (neighbouring compartments share one node pair): each solve is O(N).

// Index loops mirror the matrix and node index arithmetic of the equations.
#![allow(clippy::needless_range_loop)]

use super::config::BaseMode;
use super::geometry::{area_gradient, signed_area};
use super::integrator::Workspace;
use super::model::ArmModel;

/// Newton iterations of the position projection (the area is bilinear: two suffice for
/// round-off-level residuals at the step sizes used).
const POSITION_ITERATIONS: usize = 2;

/// Scratch for the projection.
#[derive(Debug, Clone)]
pub(crate) struct ProjectionScratch {
    pub(crate) grad: Vec<[[f64; 2]; 4]>,
    pub(crate) theta_grad: Vec<f64>,
    rhs: Vec<f64>,
    diag: Vec<f64>,
    off: Vec<f64>,
    /// Areas, gradients and θ-gradients at the start of the step, and q_n.
    area0: Vec<f64>,
    grad0: Vec<[[f64; 2]; 4]>,
    theta_grad0: Vec<f64>,
    q0: Vec<f64>,
}

impl ProjectionScratch {
    pub fn new(n: usize, dofs: usize) -> Self {
        ProjectionScratch {
            area0: vec![0.0; n],
            grad0: vec![[[0.0; 2]; 4]; n],
            theta_grad0: vec![0.0; n],
            q0: vec![0.0; dofs],
            grad: vec![[[0.0; 2]; 4]; n],
            theta_grad: vec![0.0; n],
            rhs: vec![0.0; n],
            diag: vec![0.0; n],
            off: vec![0.0; n],
        }
    }
}

impl ArmModel {
    /// Gradients of all areas at `ws.nodes`; returns nothing, fills `ws.proj`.
    pub(crate) fn area_gradients(&self, ws: &mut Workspace) {
        let rot = self.base.mode == BaseMode::Rotating;
        let c0 = self.base.center;
        for (i, c) in self.comps.iter().enumerate() {
            let p: [[f64; 2]; 4] = std::array::from_fn(|j| {
                let n = ws.nodes[c.corners[j]];
                [n[0], n[1]]
            });
            let g = area_gradient(p);
            ws.proj.grad[i] = g;
            let mut gt = 0.0;
            if rot && i == 0 {
                // Corners d = u0 (j = 0) and v = l0 (j = 3) sit on the base rod.
                for (j, k) in [(0usize, 0usize), (3, 1)] {
                    let n = ws.nodes[k];
                    gt += g[j][0] * (-(n[1] - c0[1])) + g[j][1] * (n[0] - c0[0]);
                }
            }
            ws.proj.theta_grad[i] = gt;
        }
    }

    /// Builds G M⁻¹ Gᵀ (tridiagonal) from the current gradients.
    fn area_metric(&self, ws: &mut Workspace) {
        let n = self.n;
        let free = |k: usize| k >= 2;
        for i in 0..n {
            let c = &self.comps[i];
            let g = &ws.proj.grad[i];
            let mut d = ws.proj.theta_grad[i].powi(2) / self.base.inertia;
            for j in 0..4 {
                let k = c.corners[j];
                if free(k) {
                    d += (g[j][0] * g[j][0] + g[j][1] * g[j][1]) * self.inv_mass[k];
                }
            }
            ws.proj.diag[i] = d;
            if i + 1 < n {
                // Shared pair i+1: corners dt (1), tv (2) of i are d (0), v (3) of i + 1.
                let h = &ws.proj.grad[i + 1];
                let (ku, kl) = (c.corners[1], c.corners[2]);
                ws.proj.off[i] = (g[1][0] * h[0][0] + g[1][1] * h[0][1]) * self.inv_mass[ku]
                    + (g[2][0] * h[3][0] + g[2][1] * h[3][1]) * self.inv_mass[kl];
            }
        }
        if self.base.mode == BaseMode::Fixed {
            // No θ coordinate: the base nodes of compartment 1 are immovable.
        }
    }

    /// Solves the tridiagonal system in place (Thomas algorithm); rhs becomes λ.
    fn solve_metric(ws: &mut Workspace) -> bool {
        let p = &mut ws.proj;
        let n = p.rhs.len();
        // Forward sweep, overwriting diag with the modified pivots and off with c'.
        let mut prev_c = 0.0;
        for i in 0..n {
            let sub = if i > 0 { p.off[i - 1] } else { 0.0 };
            let denom = p.diag[i] - sub * prev_c;
            if !(denom.is_finite() && denom > 0.0) {
                return false;
            }
            let ci = if i + 1 < n { p.off[i] / denom } else { 0.0 };
            let r = (p.rhs[i] - sub * if i > 0 { p.rhs[i - 1] } else { 0.0 }) / denom;
            p.rhs[i] = r;
            p.diag[i] = ci;
            prev_c = ci;
        }
        for i in (0..n.saturating_sub(1)).rev() {
            p.rhs[i] -= p.diag[i] * p.rhs[i + 1];
        }
        true
    }

    /// Applies x += M⁻¹Gᵀλ (λ in `ws.proj.rhs`) to the generalised vector `target`
    /// (positions `ws.q` or velocities `ws.u`) with factor `sign`.
    fn apply_correction(&self, ws: &mut Workspace, velocities: bool, sign: f64) {
        let off = usize::from(self.base.mode == BaseMode::Rotating);
        let Workspace { q, u, proj, .. } = ws;
        let target = if velocities { u } else { q };
        let mut dtheta = 0.0;
        for (i, c) in self.comps.iter().enumerate() {
            let lam = sign * proj.rhs[i];
            dtheta += proj.theta_grad[i] * lam;
            for j in 0..4 {
                let k = c.corners[j];
                if k >= 2 {
                    let d = off + 2 * (k - 2);
                    target[d] += proj.grad[i][j][0] * lam * self.inv_mass[k];
                    target[d + 1] += proj.grad[i][j][1] * lam * self.inv_mass[k];
                }
            }
        }
        if off == 1 {
            target[0] += dtheta / self.base.inertia;
        }
    }

    /// Records areas and their gradients at the step's start state (`ws.nodes` must hold it).
    pub(crate) fn begin_projection(&self, ws: &mut Workspace) {
        self.area_gradients(ws);
        for (i, c) in self.comps.iter().enumerate() {
            let p = |j: usize| {
                let n = ws.nodes[c.corners[j]];
                [n[0], n[1]]
            };
            ws.proj.area0[i] = signed_area(p(0), p(1), p(2), p(3));
        }
        let Workspace { q, proj, .. } = ws;
        proj.grad0.copy_from_slice(&proj.grad);
        proj.theta_grad0.copy_from_slice(&proj.theta_grad);
        proj.q0.copy_from_slice(q);
    }

    /// Projects `ws.q` onto the linearised areas A_n + ∇A_n·(q − q_n). Returns false if the
    /// metric is singular (degenerate geometry).
    pub(crate) fn project_areas(&self, ws: &mut Workspace) -> bool {
        let off = usize::from(self.base.mode == BaseMode::Rotating);
        // Targets from the start-of-step linearisation, stored over `area0`.
        for (i, c) in self.comps.iter().enumerate() {
            let mut t = ws.proj.area0[i];
            if off == 1 {
                t += ws.proj.theta_grad0[i] * (ws.q[0] - ws.proj.q0[0]);
            }
            for j in 0..4 {
                let k = c.corners[j];
                if k >= 2 {
                    let d = off + 2 * (k - 2);
                    t += ws.proj.grad0[i][j][0] * (ws.q[d] - ws.proj.q0[d])
                        + ws.proj.grad0[i][j][1] * (ws.q[d + 1] - ws.proj.q0[d + 1]);
                }
            }
            ws.proj.area0[i] = t;
        }
        for _ in 0..POSITION_ITERATIONS {
            self.sync_nodes(ws);
            self.area_gradients(ws);
            for (i, c) in self.comps.iter().enumerate() {
                let p = |j: usize| {
                    let n = ws.nodes[c.corners[j]];
                    [n[0], n[1]]
                };
                ws.proj.rhs[i] = ws.proj.area0[i] - signed_area(p(0), p(1), p(2), p(3));
            }
            self.area_metric(ws);
            if !Self::solve_metric(ws) {
                return false;
            }
            self.apply_correction(ws, false, 1.0);
        }
        self.sync_nodes(ws);
        true
    }
}
