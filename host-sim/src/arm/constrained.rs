//! Linearly implicit Euler with the constant-area constraint enforced exactly.
//!
//! The SI arm is stiff in two ways: its muscles are heavily damped springs (damping rate
//! β/m ≈ 1e6 /s at the tip, elastic rate k/β ≈ 17 /s), and its compartments are incompressible.
//! A penalty for the second adds a third, arbitrary stiffness that forces tiny steps. Here the
//! area constraint A_i(q) = A0_i is kept exactly instead, as a muscular hydrostat keeps its
//! volume, and the remaining stiff, damped dynamics are integrated by one linearly implicit
//! Euler step (L-stable, so the fast overdamped modes cannot destabilise long steps):
//!
//! 1. W = M − h·∂F/∂u − h²·∂F/∂q (banded, half-bandwidth 7), W·Δ* = h·F + h²·(∂F/∂q)·u,
//!    u* = u + Δ*: the unconstrained implicit velocity.
//! 2. The constraint impulse acts through the same implicit system: u₁ = u* − W⁻¹Gᵀλ with
//!    (G W⁻¹ Gᵀ)·λ = G·u* + (A(q) − A0)/h, so that the linearised areas at the end of the
//!    step equal A0 (G = ∂A/∂q at the start of the step; N columns, N×N Schur complement).
//! 3. q₁ = q + h·u₁, then Gauss–Newton on the exact (bilinear) areas along the same
//!    directions W⁻¹Gᵀ removes the O(h²) curvature residual: |A/A0 − 1| stays at round-off.
//!
//! Muscle energy of the step: h·Σ max(0, F_active(q)·(−dℓ/dt)(q, u₁)), the positive work of
//! the active tension along the step's actual velocity.
//!
//! The step is first order, and its accuracy is set by the fastest motion: full-activation
//! reversals turn the thin distal segments at ≈ 100 rad/s for a few tens of milliseconds
//! after each activation change, and the arm then settles. A fixed step small enough for the
//! first phase (3,200 a decision) wastes most of its work on the second, so the default
//! `adaptive_substep` doubles steps (h against two h/2) for a local error estimate,
//! extrapolates the pair to second order, and adapts h: better accuracy at 3.6× the speed.

// Index loops mirror the matrix and node index arithmetic of the equations.
#![allow(clippy::needless_range_loop)]

use super::config::{BaseMode, EnergyModel};
use super::geometry::signed_area;
use super::integrator::{Substep, Workspace};
use super::model::ArmModel;

/// Most Gauss–Newton passes of the position projection; bilinear areas converge
/// quadratically, so two or three suffice unless a step is far too long for the motion.
const PROJECTION_MAX_ITERATIONS: usize = 8;
/// The projection stops when every |A/A0 − 1| is below this.
const PROJECTION_TOLERANCE: f64 = 1e-12;
/// The adaptive integrator's first step in a decision interval, as a fraction of the substep:
/// activations change there, and the fastest transients follow.
const ADAPTIVE_FIRST_STEP: f64 = 0.01;
/// Step-size control: aim at 0.9 of the tolerance, grow at most 2× and shrink at most 5× a step.
const ADAPTIVE_SAFETY: f64 = 0.9;
const ADAPTIVE_MAX_GROWTH: f64 = 2.0;
const ADAPTIVE_MIN_SHRINK: f64 = 0.2;
/// Below this fraction of a substep the motion cannot be resolved: the step fails.
const ADAPTIVE_SMALLEST_STEP: f64 = 1e-9;

/// Scratch for the constrained step.
#[derive(Debug, Clone)]
pub(crate) struct ConstraintScratch {
    /// Column i: W⁻¹·∇A_i (generalised), column-major, N columns of length nd.
    directions: Vec<f64>,
    /// N×N dense matrix (Schur complement, then the projection's G·W⁻¹Gᵀ), row-major.
    schur: Vec<f64>,
    multipliers: Vec<f64>,
    column: Vec<f64>,
    pivots: Vec<usize>,
    /// Pressures p_i = −λ_i/h of the previous step, for the curvature term of the next
    /// iteration matrix; zeroed when a decision interval starts, so every step stays a pure
    /// function of its inputs.
    pub(crate) pressure: Vec<f64>,
}

impl ConstraintScratch {
    pub fn new(n: usize, nd: usize) -> Self {
        ConstraintScratch {
            directions: vec![0.0; n * nd],
            schur: vec![0.0; n * n],
            multipliers: vec![0.0; n],
            column: vec![0.0; nd],
            pivots: vec![0; n],
            pressure: vec![0.0; n],
        }
    }
}

/// Solves the dense n×n system `a·x = b` in place (LU with partial pivoting); false if singular.
fn dense_solve(a: &mut [f64], b: &mut [f64], pivots: &mut [usize], n: usize) -> bool {
    for k in 0..n {
        let mut p = k;
        for r in k + 1..n {
            if a[r * n + k].abs() > a[p * n + k].abs() {
                p = r;
            }
        }
        let piv = a[p * n + k];
        if !(piv.is_finite() && piv.abs() > 1e-300) {
            return false;
        }
        pivots[k] = p;
        if p != k {
            for c in 0..n {
                a.swap(k * n + c, p * n + c);
            }
            b.swap(k, p);
        }
        for r in k + 1..n {
            let l = a[r * n + k] / piv;
            if l != 0.0 {
                for c in k + 1..n {
                    a[r * n + c] -= l * a[k * n + c];
                }
                b[r] -= l * b[k];
            }
        }
    }
    for k in (0..n).rev() {
        let mut s = b[k];
        for c in k + 1..n {
            s -= a[k * n + c] * b[c];
        }
        b[k] = s / a[k * n + k];
    }
    true
}

impl ArmModel {
    /// ∇A_i in generalised coordinates (θ first when rotating), from `ws.proj` gradients;
    /// returns the index of its first entry that may be nonzero.
    fn constraint_row(&self, ws: &Workspace, i: usize, out: &mut [f64]) -> usize {
        out.iter_mut().for_each(|v| *v = 0.0);
        let off = usize::from(self.base.mode == BaseMode::Rotating);
        let mut first = out.len();
        if off == 1 {
            out[0] = ws.proj.theta_grad[i];
            first = 0;
        }
        for (j, &k) in self.comps[i].corners.iter().enumerate() {
            if k >= 2 {
                let d = off + 2 * (k - 2);
                out[d] = ws.proj.grad[i][j][0];
                out[d + 1] = ws.proj.grad[i][j][1];
                first = first.min(d);
            }
        }
        first
    }

    /// The dot product of ∇A_i (from `ws.proj`) with a generalised vector.
    fn constraint_dot(&self, ws: &Workspace, i: usize, v: &[f64]) -> f64 {
        let off = usize::from(self.base.mode == BaseMode::Rotating);
        let mut s = if off == 1 { ws.proj.theta_grad[i] * v[0] } else { 0.0 };
        for (j, &k) in self.comps[i].corners.iter().enumerate() {
            if k >= 2 {
                let d = off + 2 * (k - 2);
                s += ws.proj.grad[i][j][0] * v[d] + ws.proj.grad[i][j][1] * v[d + 1];
            }
        }
        s
    }

    fn areas_error(&self, nodes: &[[f64; 4]], out: &mut [f64]) {
        for (i, c) in self.comps.iter().enumerate() {
            let p = |j: usize| {
                let n = nodes[c.corners[j]];
                [n[0], n[1]]
            };
            out[i] = signed_area(p(0), p(1), p(2), p(3)) - c.rest_area;
        }
    }

    /// Positive (or absolute) work rate of the active tensions at positions `nodes` along
    /// the node velocities stored in `nodes`.
    fn active_power(&self, nodes: &[[f64; 4]], act: &[f64]) -> f64 {
        let absolute = self.config.energy_model == EnergyModel::AbsoluteActiveWork;
        let mut power = 0.0;
        for m in &self.muscles {
            let (p1, p2) = (nodes[m.n1], nodes[m.n2]);
            let (dx, dy) = (p2[0] - p1[0], p2[1] - p1[1]);
            let len = (dx * dx + dy * dy).sqrt();
            let stretch = len * m.inv_l0 - self.lambda_min;
            if len <= 0.0 || stretch <= 0.0 {
                continue;
            }
            let proj = ((p1[2] - p2[2]) * dx + (p1[3] - p2[3]) * dy) / len;
            let w = m.k_act * act[m.act] * stretch * proj;
            power += if absolute { w.abs() } else { w.max(0.0) };
        }
        power
    }

    /// One linearly implicit Euler step of length h with the exact area constraint.
    pub(crate) fn implicit_euler_substep(&self, ws: &mut Workspace, act: &[f64], h: f64) -> Substep {
        let base_torque = self.linearize(ws, act);
        self.linearized_euler_step(ws, act, h, base_torque)
    }

    /// Forces and their Jacobians at the workspace state (`forces`, `k_band`, `c_band`);
    /// returns the base torque. Depends only on the state, the activations and the stored
    /// pressures, so steps of different lengths from one state can share it.
    fn linearize(&self, ws: &mut Workspace, act: &[f64]) -> f64 {
        self.nodes_from_qu(&ws.q, &ws.u, &ws.pinned, &mut ws.nodes);
        let omega = if self.base.mode == BaseMode::Rotating { ws.u[0] } else { 0.0 };
        let s0 = self.eval_forces(&ws.nodes, act, omega, &mut ws.forces);
        self.assemble_jacobians(&ws.nodes, &ws.forces, act, &mut ws.k_band, &mut ws.c_band);
        self.add_constraint_curvature(&ws.nodes, &ws.constraint.pressure, &mut ws.k_band);
        s0.base_torque
    }

    /// The implicit Euler step of length h from the workspace state, with the linearisation
    /// `linearize` made at that state.
    fn linearized_euler_step(&self, ws: &mut Workspace, act: &[f64], h: f64, base_torque: f64) -> Substep {
        let nd = ws.q.len();
        let n = self.n;
        self.nodes_from_qu(&ws.q, &ws.u, &ws.pinned, &mut ws.nodes);
        let h2 = h * h;
        if let Err(singular) = self.factor_iteration_matrix(ws, h, h2) {
            return singular;
        }
        // 1. Unconstrained implicit velocity u* = u + W⁻¹(h·F + h²·K·u), kept in kv1.
        self.generalised(&ws.forces, base_torque, &mut ws.kv1);
        ws.k_band.mul_vec(&ws.u, &mut ws.kx);
        for i in 0..nd {
            ws.kv1[i] = h * ws.kv1[i] + h2 * ws.kx[i];
        }
        ws.s_band.solve_in_place(&mut ws.kv1);
        for i in 0..nd {
            ws.kv1[i] += ws.u[i];
        }
        // 2. Constraint directions W⁻¹∇A_i and the Schur complement at the start of the step.
        self.area_gradients(ws);
        let mut column = std::mem::take(&mut ws.constraint.column);
        let mut directions = std::mem::take(&mut ws.constraint.directions);
        for i in 0..n {
            let first = self.constraint_row(ws, i, &mut column);
            ws.s_band.solve_from(&mut column, first);
            directions[i * nd..(i + 1) * nd].copy_from_slice(&column);
        }
        self.areas_error(&ws.nodes, &mut ws.constraint.multipliers);
        for i in 0..n {
            ws.constraint.multipliers[i] = self.constraint_dot(ws, i, &ws.kv1) + ws.constraint.multipliers[i] / h;
            for j in 0..n {
                ws.constraint.schur[i * n + j] = self.constraint_dot(ws, i, &directions[j * nd..(j + 1) * nd]);
            }
        }
        let ok = {
            let c = &mut ws.constraint;
            dense_solve(&mut c.schur, &mut c.multipliers, &mut c.pivots, n)
        };
        if !ok {
            ws.constraint.column = column;
            ws.constraint.directions = directions;
            return Substep::Constraint { reason: "singular Lagrange system", residual: f64::NAN };
        }
        for j in 0..n {
            let lam = ws.constraint.multipliers[j];
            ws.constraint.pressure[j] = -lam / h;
            for i in 0..nd {
                ws.kv1[i] -= directions[j * nd + i] * lam;
            }
        }
        // Energy along the step's velocity, with tensions at the start positions.
        ws.u.copy_from_slice(&ws.kv1);
        self.nodes_from_qu(&ws.q, &ws.u, &ws.pinned, &mut ws.nodes);
        let energy = h * self.active_power(&ws.nodes, act);
        // 3. Positions, then Gauss–Newton onto the exact areas along W⁻¹∇A.
        for i in 0..nd {
            ws.q[i] += h * ws.u[i];
        }
        let projected = self.project_positions(ws, &directions);
        ws.constraint.column = column;
        ws.constraint.directions = directions;
        match projected {
            Ok(()) => Substep::Ok { energy, steps: 1 },
            Err(failure) => failure,
        }
    }
}

impl ArmModel {
    /// [`Integrator::AdaptiveEuler`](super::config::Integrator::AdaptiveEuler) over one
    /// substep of length `span`: attempts of one step of h and two of h/2 from the same
    /// state; the largest coordinate difference of the two results estimates the local error
    /// of the half steps. An attempt within the tolerance is accepted as the Richardson
    /// extrapolation 2·y_{h/2,h/2} − y_h, projected back onto the rest areas (the half-step
    /// result itself when that projection fails); h then grows or shrinks with the square
    /// root of the error ratio (the half-step error is O(h²)). A rejected or failed attempt
    /// is retried from the same state with a shorter h. The proposed h carries over to the
    /// next substep and restarts with every decision interval (`load`), so a
    /// step stays a pure function of its inputs.
    pub(crate) fn adaptive_substep(&self, ws: &mut Workspace, act: &[f64], span: f64) -> Substep {
        let tolerance = self.config.step_tolerance;
        let nd = ws.q.len();
        let angle_weight = if self.base.mode == BaseMode::Rotating { self.rest_length() } else { 1.0 };
        let mut h = if ws.adaptive_h > 0.0 { ws.adaptive_h } else { span * ADAPTIVE_FIRST_STEP };
        let (mut t, mut energy, mut solves) = (0.0, 0.0, 0usize);
        while t < span * (1.0 - 1e-12) {
            let remaining = span - t;
            // Stretch a step that would leave a sliver of the substep behind.
            let this = if h >= 0.9 * remaining { remaining } else { h };
            ws.save_q.copy_from_slice(&ws.q);
            ws.save_u.copy_from_slice(&ws.u);
            ws.save_pressure.copy_from_slice(&ws.constraint.pressure);
            solves += 3;
            let attempt = self.step_doubling(ws, act, this);
            let ratio = match attempt {
                Some(e_half) => {
                    let mut err: f64 = 0.0;
                    for i in 0..nd {
                        let w = if i == 0 { angle_weight } else { 1.0 };
                        err = err.max(w * (ws.q[i] - ws.full_q[i]).abs());
                    }
                    let ratio = err / tolerance;
                    if ratio <= 1.0 {
                        self.extrapolate(ws);
                        energy += e_half;
                        t += this;
                        let grow = if ratio > 0.0 {
                            (ADAPTIVE_SAFETY / ratio.sqrt()).min(ADAPTIVE_MAX_GROWTH)
                        } else {
                            ADAPTIVE_MAX_GROWTH
                        };
                        // A step shortened to fit the substep says nothing against the longer h.
                        h = (this * grow).max(if this < h { h } else { 0.0 }).min(span);
                        continue;
                    }
                    ratio
                }
                None => f64::INFINITY,
            };
            ws.q.copy_from_slice(&ws.save_q);
            ws.u.copy_from_slice(&ws.save_u);
            ws.constraint.pressure.copy_from_slice(&ws.save_pressure);
            h = this * (ADAPTIVE_SAFETY / ratio.sqrt()).max(ADAPTIVE_MIN_SHRINK);
            if h < span * ADAPTIVE_SMALLEST_STEP {
                return Substep::Constraint {
                    reason: "the adaptive step fell below 1e-9 of a substep",
                    residual: ratio,
                };
            }
        }
        ws.adaptive_h = h;
        Substep::Ok { energy, steps: solves }
    }

    /// One implicit Euler step of h (kept in `full_q`, `full_u`) and two of h/2 (left in
    /// `q`, `u`) from the saved state; the half steps' energy, or None if a step failed.
    fn step_doubling(&self, ws: &mut Workspace, act: &[f64], h: f64) -> Option<f64> {
        let base_torque = self.linearize(ws, act);
        if !matches!(self.linearized_euler_step(ws, act, h, base_torque), Substep::Ok { .. }) {
            return None;
        }
        ws.full_q.copy_from_slice(&ws.q);
        ws.full_u.copy_from_slice(&ws.u);
        ws.q.copy_from_slice(&ws.save_q);
        ws.u.copy_from_slice(&ws.save_u);
        ws.constraint.pressure.copy_from_slice(&ws.save_pressure);
        // The first half step starts where the full one did: same forces and Jacobians.
        let first = self.linearized_euler_step(ws, act, 0.5 * h, base_torque);
        let Substep::Ok { energy: e1, .. } = first else { return None };
        let Substep::Ok { energy: e2, .. } = self.implicit_euler_substep(ws, act, 0.5 * h) else { return None };
        Some(e1 + e2)
    }

    /// Replaces the half-step result in `q`, `u` by the extrapolation 2·y_{h/2,h/2} − y_h
    /// projected onto the rest areas, or keeps it if the projection fails.
    fn extrapolate(&self, ws: &mut Workspace) {
        ws.save_q.copy_from_slice(&ws.q);
        ws.save_u.copy_from_slice(&ws.u);
        for i in 0..ws.q.len() {
            ws.q[i] = 2.0 * ws.q[i] - ws.full_q[i];
            ws.u[i] = 2.0 * ws.u[i] - ws.full_u[i];
        }
        let directions = std::mem::take(&mut ws.constraint.directions);
        let projected = self.project_positions(ws, &directions);
        ws.constraint.directions = directions;
        if projected.is_err() {
            ws.q.copy_from_slice(&ws.save_q);
            ws.u.copy_from_slice(&ws.save_u);
        }
    }

    /// Gauss–Newton onto the rest areas along the directions W⁻¹∇A (column j of
    /// `directions` for compartment j), until every relative residual is below
    /// [`PROJECTION_TOLERANCE`].
    fn project_positions(&self, ws: &mut Workspace, directions: &[f64]) -> Result<(), Substep> {
        let (n, nd) = (self.n, ws.q.len());
        let mut residual = f64::INFINITY;
        for _ in 0..PROJECTION_MAX_ITERATIONS {
            self.nodes_from_qu(&ws.q, &ws.u, &ws.pinned, &mut ws.nodes);
            self.areas_error(&ws.nodes, &mut ws.constraint.multipliers);
            residual =
                (0..n).map(|i| (ws.constraint.multipliers[i] / self.comps[i].rest_area).abs()).fold(0.0, f64::max);
            if !residual.is_finite() {
                break;
            }
            if residual < PROJECTION_TOLERANCE {
                return Ok(());
            }
            self.area_gradients(ws);
            for i in 0..n {
                for j in 0..n {
                    ws.constraint.schur[i * n + j] = self.constraint_dot(ws, i, &directions[j * nd..(j + 1) * nd]);
                }
            }
            let c = &mut ws.constraint;
            if !dense_solve(&mut c.schur, &mut c.multipliers, &mut c.pivots, n) {
                return Err(Substep::Constraint { reason: "singular projection system", residual });
            }
            for j in 0..n {
                let mu = ws.constraint.multipliers[j];
                for i in 0..nd {
                    ws.q[i] -= directions[j * nd + i] * mu;
                }
            }
        }
        Err(Substep::Constraint { reason: "position projection did not converge", residual })
    }
}

#[cfg(test)]
mod tests {
    use super::dense_solve;

    #[test]
    fn dense_solve_with_pivoting() {
        // Needs a row swap: the first pivot is zero.
        let mut a = vec![0.0, 2.0, 1.0, 1.0, 1.0, 0.0, 3.0, 0.0, 1.0];
        let x = [1.0, -2.0, 0.5];
        let mut b: Vec<f64> = (0..3).map(|r| (0..3).map(|c| a[r * 3 + c] * x[c]).sum()).collect();
        let mut piv = vec![0; 3];
        assert!(dense_solve(&mut a, &mut b, &mut piv, 3));
        for i in 0..3 {
            assert!((b[i] - x[i]).abs() < 1e-12);
        }
        let mut singular = vec![1.0, 2.0, 2.0, 4.0];
        assert!(!dense_solve(&mut singular, &mut [1.0, 1.0], &mut [0; 2], 2));
    }
}
