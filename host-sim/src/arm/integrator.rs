//! Time integrators: explicit RK4 (Java's) and the linearly implicit ROS2 W-method.
//!
//! Both advance a generalised state by one substep of length h and return the muscle energy
//! spent in it, integrated with the integrator's own quadrature: RK4 weights (1, 2, 2, 1)/6
//! for RK4; for ROS2 the trapezoid ½h(P(y_n) + P(y_n + h·k1)), which is exactly what ROS2 gives
//! for an appended component E' = P(y) whose Jacobian row is approximated by zero.

// Index loops mirror the matrix and node index arithmetic of the equations.
#![allow(clippy::needless_range_loop)]

use super::band::Band;
use super::config::{BaseMode, Integrator};
use super::model::ArmModel;

/// γ of ROS2 (Verwer, Spee, Blom & Hundsdorfer 1999): 1 + 1/√2, which makes it L-stable.
const ROS2_GAMMA: f64 = 1.0 + std::f64::consts::FRAC_1_SQRT_2;
/// Half-bandwidth of the iteration matrix: a node pair couples with its neighbours only.
pub(crate) const BANDWIDTH: usize = 7;

/// Scratch memory for stepping one model, reused across substeps and calls so the hot loop
/// never allocates. Create one per thread with [`ArmModel::workspace`].
#[derive(Debug, Clone)]
pub struct Workspace {
    pub(crate) nodes: Vec<[f64; 4]>,
    pub(crate) forces: Vec<[f64; 2]>,
    /// Predicted node displacements of a ROS2 first stage.
    disp: Vec<[f64; 2]>,
    /// Pinned base nodes (fixed base).
    pub(crate) pinned: [[f64; 4]; 2],
    // RK4: y = [θ, ω]? then per free node [x, y, vx, vy].
    pub(crate) y: Vec<f64>,
    k: [Vec<f64>; 4],
    tmp: Vec<f64>,
    // ROS2: generalised positions q and velocities u.
    pub(crate) q: Vec<f64>,
    pub(crate) u: Vec<f64>,
    kq1: Vec<f64>,
    pub(crate) kv1: Vec<f64>,
    kv2: Vec<f64>,
    rq2: Vec<f64>,
    q2: Vec<f64>,
    u2: Vec<f64>,
    pub(crate) kx: Vec<f64>,
    /// Adaptive Euler: the start of an attempted step, the full-step result, and the
    /// proposed next step length (0 at the start of a decision interval).
    pub(crate) save_q: Vec<f64>,
    pub(crate) save_u: Vec<f64>,
    pub(crate) full_q: Vec<f64>,
    pub(crate) full_u: Vec<f64>,
    pub(crate) save_pressure: Vec<f64>,
    pub(crate) adaptive_h: f64,
    pub(crate) k_band: Band,
    pub(crate) c_band: Band,
    pub(crate) s_band: Band,
    pub(crate) proj: super::projection::ProjectionScratch,
    pub(crate) constraint: super::constrained::ConstraintScratch,
    /// (compartments, rotating base): a workspace only fits models of this shape.
    shape: (usize, bool),
}

/// Outcome of one substep.
pub(crate) enum Substep {
    /// Done; `steps` integrator steps were taken (more than 1 if ROS2 subdivided).
    Ok {
        energy: f64,
        steps: usize,
    },
    Singular {
        unknown: usize,
        pivot: f64,
    },
    /// ROS2's first stage predicted a displacement beyond the linearisation limit; nothing
    /// was changed.
    TooLarge,
    /// The exact area constraint failed (see [`super::error::SimError::Constraint`]).
    Constraint {
        reason: &'static str,
        residual: f64,
    },
}

/// Largest change of a muscle's edge vector predicted by ROS2's first stage, as a fraction of
/// its rest length, before the step is split in halves. The linearly implicit stage is one Newton step: across a soft
/// (bending) mode, a long step's linear prediction can overshoot far beyond where the true
/// solution goes, so steps are halved until the prediction stays local.
pub(crate) const ROS2_DISPLACEMENT_LIMIT: f64 = 0.2;
/// At most 2^10 pieces per substep.
const ROS2_MAX_HALVINGS: u32 = 10;

impl ArmModel {
    /// Allocates scratch memory sized for this model.
    pub fn workspace(&self) -> Workspace {
        let nn = self.node_count();
        let ny = 4 * (nn - 2) + if self.base.mode == BaseMode::Rotating { 2 } else { 0 };
        let (nd, _) = self.dofs();
        let zero = |n: usize| vec![0.0; n];
        Workspace {
            nodes: vec![[0.0; 4]; nn],
            forces: vec![[0.0; 2]; nn],
            disp: vec![[0.0; 2]; nn],
            pinned: [[0.0; 4]; 2],
            y: zero(ny),
            k: [zero(ny), zero(ny), zero(ny), zero(ny)],
            tmp: zero(ny),
            q: zero(nd),
            u: zero(nd),
            kq1: zero(nd),
            kv1: zero(nd),
            kv2: zero(nd),
            rq2: zero(nd),
            q2: zero(nd),
            u2: zero(nd),
            kx: zero(nd),
            save_q: zero(nd),
            save_u: zero(nd),
            full_q: zero(nd),
            full_u: zero(nd),
            save_pressure: zero(self.n),
            adaptive_h: 0.0,
            k_band: Band::new(nd, BANDWIDTH),
            c_band: Band::new(nd, BANDWIDTH),
            s_band: Band::new(nd, BANDWIDTH),
            proj: super::projection::ProjectionScratch::new(self.n, nd),
            constraint: super::constrained::ConstraintScratch::new(self.n, nd),
            shape: (self.n, self.base.mode == BaseMode::Rotating),
        }
    }

    /// True if `ws` was made by [`ArmModel::workspace`] for a model of this shape.
    pub(crate) fn fits(&self, ws: &Workspace) -> bool {
        ws.shape == (self.n, self.base.mode == BaseMode::Rotating)
    }

    /// Loads the integrator's generalised state from node states (base angle/omega given).
    pub(crate) fn load(&self, ws: &mut Workspace, nodes: &[[f64; 4]], theta: f64, omega: f64) {
        ws.constraint.pressure.iter_mut().for_each(|p| *p = 0.0);
        ws.adaptive_h = 0.0;
        ws.pinned = [nodes[0], nodes[1]];
        ws.pinned[0][2..].copy_from_slice(&[0.0, 0.0]);
        ws.pinned[1][2..].copy_from_slice(&[0.0, 0.0]);
        let rot = self.base.mode == BaseMode::Rotating;
        match self.config.integrator {
            Integrator::Rk4 => {
                let o = if rot {
                    ws.y[0] = theta;
                    ws.y[1] = omega;
                    2
                } else {
                    0
                };
                for (k, n) in nodes.iter().enumerate().skip(2) {
                    ws.y[o + 4 * (k - 2)..o + 4 * (k - 2) + 4].copy_from_slice(n);
                }
            }
            Integrator::Ros2 | Integrator::ImplicitEuler | Integrator::AdaptiveEuler => {
                let o = if rot {
                    ws.q[0] = theta;
                    ws.u[0] = omega;
                    1
                } else {
                    0
                };
                for (k, n) in nodes.iter().enumerate().skip(2) {
                    let i = o + 2 * (k - 2);
                    ws.q[i] = n[0];
                    ws.q[i + 1] = n[1];
                    ws.u[i] = n[2];
                    ws.u[i + 1] = n[3];
                }
            }
        }
    }

    /// Base angle and angular velocity of the integrator state (θ of the input for a fixed
    /// base is kept by the caller).
    pub(crate) fn base_of(&self, ws: &Workspace) -> (f64, f64) {
        match (self.base.mode, self.config.integrator) {
            (BaseMode::Fixed, _) => (0.0, 0.0),
            (BaseMode::Rotating, Integrator::Rk4) => (ws.y[0], ws.y[1]),
            (BaseMode::Rotating, Integrator::Ros2 | Integrator::ImplicitEuler | Integrator::AdaptiveEuler) => {
                (ws.q[0], ws.u[0])
            }
        }
    }

    /// Writes the two base nodes: from the base's angle and rate if it rotates (returning
    /// true), else the pinned ones.
    #[inline]
    fn place_base_nodes(&self, angle: f64, rate: f64, pinned: &[[f64; 4]; 2], nodes: &mut [[f64; 4]]) -> bool {
        let rotating = self.base.mode == BaseMode::Rotating;
        let base = if rotating { self.base_nodes(angle, rate) } else { *pinned };
        nodes[..2].copy_from_slice(&base);
        rotating
    }

    /// Writes node states for the RK4 vector `y` into `nodes`.
    #[inline]
    fn nodes_from_y(&self, y: &[f64], pinned: &[[f64; 4]; 2], nodes: &mut [[f64; 4]]) -> usize {
        // A rotating base's angle and rate lead the vector.
        let o = if self.place_base_nodes(y[0], y[1], pinned, nodes) { 2 } else { 0 };
        for (k, n) in nodes.iter_mut().enumerate().skip(2) {
            let s = &y[o + 4 * (k - 2)..o + 4 * (k - 2) + 4];
            *n = [s[0], s[1], s[2], s[3]];
        }
        o
    }

    /// Writes node states for ROS2's (q, u) into `nodes`.
    #[inline]
    pub(crate) fn nodes_from_qu(&self, q: &[f64], u: &[f64], pinned: &[[f64; 4]; 2], nodes: &mut [[f64; 4]]) {
        // A rotating base's angle leads q and its rate leads u.
        let o = if self.place_base_nodes(q[0], u[0], pinned, nodes) { 1 } else { 0 };
        for (k, n) in nodes.iter_mut().enumerate().skip(2) {
            let i = o + 2 * (k - 2);
            *n = [q[i], q[i + 1], u[i], u[i + 1]];
        }
    }

    /// Refreshes `ws.nodes` from the integrator state.
    pub(crate) fn sync_nodes(&self, ws: &mut Workspace) {
        match self.config.integrator {
            Integrator::Rk4 => {
                let Workspace { y, pinned, nodes, .. } = ws;
                self.nodes_from_y(y, pinned, nodes);
            }
            Integrator::Ros2 | Integrator::ImplicitEuler | Integrator::AdaptiveEuler => {
                let Workspace { q, u, pinned, nodes, .. } = ws;
                self.nodes_from_qu(q, u, pinned, nodes);
            }
        }
    }

    /// RK4 derivative f(y) into `dy`; returns the muscle power.
    #[inline]
    fn rk4_deriv(
        &self,
        y: &[f64],
        act: &[f64],
        pinned: &[[f64; 4]; 2],
        nodes: &mut [[f64; 4]],
        forces: &mut [[f64; 2]],
        dy: &mut [f64],
    ) -> f64 {
        let o = self.nodes_from_y(y, pinned, nodes);
        let omega = if o == 2 { y[1] } else { 0.0 };
        let s = self.eval_forces(nodes, act, omega, forces);
        if o == 2 {
            dy[0] = y[1];
            dy[1] = s.base_torque / self.base.inertia;
        }
        for k in 2..nodes.len() {
            let i = o + 4 * (k - 2);
            let inv = self.inv_mass[k];
            dy[i] = y[i + 2];
            dy[i + 1] = y[i + 3];
            dy[i + 2] = forces[k][0] * inv;
            dy[i + 3] = forces[k][1] * inv;
        }
        s.muscle_power
    }

    /// One classical RK4 step of length h, in Java's `RungeKutta4Solver` operation order.
    fn rk4_substep(&self, ws: &mut Workspace, act: &[f64], h: f64) -> f64 {
        let Workspace { nodes, forces, pinned, y, k, tmp, .. } = ws;
        let [k1, k2, k3, k4] = k;
        let half = h / 2.0;
        let p1 = self.rk4_deriv(y, act, pinned, nodes, forces, k1);
        for i in 0..y.len() {
            tmp[i] = y[i] + half * k1[i];
        }
        let p2 = self.rk4_deriv(tmp, act, pinned, nodes, forces, k2);
        for i in 0..y.len() {
            tmp[i] = y[i] + half * k2[i];
        }
        let p3 = self.rk4_deriv(tmp, act, pinned, nodes, forces, k3);
        for i in 0..y.len() {
            tmp[i] = y[i] + h * k3[i];
        }
        let p4 = self.rk4_deriv(tmp, act, pinned, nodes, forces, k4);
        let sixth = h / 6.0;
        for i in 0..y.len() {
            let sum = ((k1[i] + 2.0 * k2[i]) + 2.0 * k3[i]) + 1.0 * k4[i];
            y[i] += sixth * sum;
        }
        sixth * (((p1 + 2.0 * p2) + 2.0 * p3) + p4)
    }

    /// Generalised forces Q (free nodes: node force; θ: base torque) into `out`.
    #[inline]
    pub(crate) fn generalised(&self, forces: &[[f64; 2]], torque: f64, out: &mut [f64]) {
        let o = if self.base.mode == BaseMode::Rotating {
            out[0] = torque;
            1
        } else {
            0
        };
        for k in 2..forces.len() {
            let i = o + 2 * (k - 2);
            out[i] = forces[k][0];
            out[i + 1] = forces[k][1];
        }
    }

    /// Generalised mass of unknown i.
    #[inline]
    pub(crate) fn gen_mass(&self, i: usize) -> f64 {
        if self.base.mode == BaseMode::Rotating {
            if i == 0 { self.base.inertia } else { self.mass[2 + (i - 1) / 2] }
        } else {
            self.mass[2 + i / 2]
        }
    }

    /// One ROS2 step of length h on the velocity-reduced system
    /// (M − γhC − γ²h²K)·k_v = M·r_v + γh·K·r_q, k_q = r_q + γh·k_v.
    /// Forms the implicit iteration matrix S = M − a·C − b·K in `ws.s_band` from the
    /// Jacobians in `ws.c_band` and `ws.k_band` and LU-factors it in place.
    pub(super) fn factor_iteration_matrix(&self, ws: &mut Workspace, a: f64, b: f64) -> Result<(), Substep> {
        let w = 2 * BANDWIDTH + 1;
        let (s, kb, cb) = (&mut ws.s_band.a, &ws.k_band.a, &ws.c_band.a);
        for i in 0..s.len() {
            s[i] = -a * cb[i] - b * kb[i];
        }
        for i in 0..ws.q.len() {
            s[i * w + BANDWIDTH] += self.gen_mass(i);
        }
        ws.s_band.factor_lu().map_err(|(unknown, pivot)| Substep::Singular { unknown, pivot })
    }

    fn ros2_substep(&self, ws: &mut Workspace, act: &[f64], h: f64, force: bool) -> Substep {
        let g = ROS2_GAMMA;
        let nd = ws.q.len();
        // Stage 1 at y_n.
        self.nodes_from_qu(&ws.q, &ws.u, &ws.pinned, &mut ws.nodes);
        let omega = if self.base.mode == BaseMode::Rotating { ws.u[0] } else { 0.0 };
        let s0 = self.eval_forces(&ws.nodes, act, omega, &mut ws.forces);
        self.begin_projection(ws);
        self.assemble_jacobians(&ws.nodes, &ws.forces, act, &mut ws.k_band, &mut ws.c_band);
        let (gh, g2h2) = (g * h, g * g * h * h);
        if let Err(singular) = self.factor_iteration_matrix(ws, gh, g2h2) {
            return singular;
        }
        // rhs1 = Q0 + γh·K·u.
        self.generalised(&ws.forces, s0.base_torque, &mut ws.kv1);
        ws.k_band.mul_vec(&ws.u, &mut ws.kx);
        for i in 0..nd {
            ws.kv1[i] += gh * ws.kx[i];
        }
        ws.s_band.solve_in_place(&mut ws.kv1);
        for i in 0..nd {
            ws.kq1[i] = ws.u[i] + gh * ws.kv1[i];
            ws.q2[i] = ws.q[i] + h * ws.kq1[i];
            ws.u2[i] = ws.u[i] + h * ws.kv1[i];
        }
        if !force && self.ros2_moves_too_far(ws, h) {
            return Substep::TooLarge;
        }
        // Stage 2 at y_n + h·k1.
        self.nodes_from_qu(&ws.q2, &ws.u2, &ws.pinned, &mut ws.nodes);
        let omega2 = if self.base.mode == BaseMode::Rotating { ws.u2[0] } else { 0.0 };
        let s1 = self.eval_forces(&ws.nodes, act, omega2, &mut ws.forces);
        for i in 0..nd {
            ws.rq2[i] = ws.u2[i] - 2.0 * ws.kq1[i];
        }
        self.generalised(&ws.forces, s1.base_torque, &mut ws.kv2);
        ws.k_band.mul_vec(&ws.rq2, &mut ws.kx);
        for i in 0..nd {
            ws.kv2[i] += -2.0 * self.gen_mass(i) * ws.kv1[i] + gh * ws.kx[i];
        }
        ws.s_band.solve_in_place(&mut ws.kv2);
        for i in 0..nd {
            let kq2 = ws.rq2[i] + gh * ws.kv2[i];
            ws.q[i] += h * (1.5 * ws.kq1[i] + 0.5 * kq2);
            ws.u[i] += h * (1.5 * ws.kv1[i] + 0.5 * ws.kv2[i]);
        }
        if !self.project_areas(ws) {
            return Substep::Singular { unknown: nd, pivot: f64::NAN };
        }
        Substep::Ok { energy: 0.5 * h * (s0.muscle_power + s1.muscle_power), steps: 1 }
    }

    /// Whether the first stage's predicted motion h·k_q changes some muscle's edge vector by
    /// more than [`ROS2_DISPLACEMENT_LIMIT`] × its rest length (stretch or rotation).
    fn ros2_moves_too_far(&self, ws: &mut Workspace, h: f64) -> bool {
        let off = if self.base.mode == BaseMode::Rotating {
            let dth = h * ws.kq1[0];
            for k in 0..2 {
                let n = ws.nodes[k];
                let c = self.base.center;
                ws.disp[k] = [-(n[1] - c[1]) * dth, (n[0] - c[0]) * dth];
            }
            1
        } else {
            ws.disp[0] = [0.0, 0.0];
            ws.disp[1] = [0.0, 0.0];
            0
        };
        for k in 2..ws.disp.len() {
            let i = off + 2 * (k - 2);
            ws.disp[k] = [h * ws.kq1[i], h * ws.kq1[i + 1]];
        }
        self.muscles.iter().any(|m| {
            let (a, b) = (ws.disp[m.n1], ws.disp[m.n2]);
            let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
            dx * dx + dy * dy > (ROS2_DISPLACEMENT_LIMIT * m.l0).powi(2)
        })
    }

    /// ROS2 over h, halving recursively while the first stage moves too far.
    fn ros2_adaptive(&self, ws: &mut Workspace, act: &[f64], h: f64, depth: u32) -> Substep {
        match self.ros2_substep(ws, act, h, depth >= ROS2_MAX_HALVINGS) {
            Substep::TooLarge => {
                let mut energy = 0.0;
                let mut steps = 0;
                for _ in 0..2 {
                    match self.ros2_adaptive(ws, act, 0.5 * h, depth + 1) {
                        Substep::Ok { energy: e, steps: s } => {
                            energy += e;
                            steps += s;
                        }
                        other => return other,
                    }
                }
                Substep::Ok { energy, steps }
            }
            other => other,
        }
    }

    /// Advances the workspace's integrator state by one substep of length h.
    pub(crate) fn substep(&self, ws: &mut Workspace, act: &[f64], h: f64) -> Substep {
        match self.config.integrator {
            Integrator::Rk4 => Substep::Ok { energy: self.rk4_substep(ws, act, h), steps: 1 },
            Integrator::Ros2 => self.ros2_adaptive(ws, act, h, 0),
            Integrator::ImplicitEuler => self.implicit_euler_substep(ws, act, h),
            Integrator::AdaptiveEuler => self.adaptive_substep(ws, act, h),
        }
    }

    /// Whether every value of the integrator state is finite; returns the first bad node.
    pub(crate) fn first_non_finite(&self, ws: &Workspace) -> Option<usize> {
        let rot = self.base.mode == BaseMode::Rotating;
        match self.config.integrator {
            Integrator::Rk4 => {
                let o = if rot { 2 } else { 0 };
                if rot && !(ws.y[0].is_finite() && ws.y[1].is_finite()) {
                    return Some(self.node_count());
                }
                ws.y[o..].chunks_exact(4).position(|c| c.iter().any(|v| !v.is_finite())).map(|p| p + 2)
            }
            Integrator::Ros2 | Integrator::ImplicitEuler | Integrator::AdaptiveEuler => {
                let o = usize::from(rot);
                if rot && !(ws.q[0].is_finite() && ws.u[0].is_finite()) {
                    return Some(self.node_count());
                }
                (0..(ws.q.len() - o) / 2)
                    .position(|j| {
                        let i = o + 2 * j;
                        !(ws.q[i].is_finite()
                            && ws.q[i + 1].is_finite()
                            && ws.u[i].is_finite()
                            && ws.u[i + 1].is_finite())
                    })
                    .map(|p| p + 2)
            }
        }
    }
}
