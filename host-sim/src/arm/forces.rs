//! Node force evaluation: muscles, pressure, drag, gravity/buoyancy, and the base torque.
//!
//! Forces are accumulated compartment by compartment in the order Java's `Node.getNetForce`
//! sums its influences: for compartment i the pressure on its four corners, then the dorsal,
//! transverse and ventral muscles, then the axial drag on u_i and l_i; gravity and buoyancy
//! last. Each node therefore sees its terms in Java's order (P_i, D_i, T_i, DF_i, P_{i+1},
//! D_{i+1}, grav, buoy for u_i). The pressure term follows Java's operation order exactly; the
//! muscle and drag terms are the same laws written with one square root and one division per
//! muscle or node instead of Java's three to five (`Vector2D.scaleTo` renormalises every
//! vector it touches), so they agree with Java to rounding (≈1e-16 relative per evaluation),
//! not bit for bit. No allocation.

use super::config::{BaseMode, EnergyModel};
use super::model::{ArmModel, Drag, Gravity, Pressure};

#[inline(always)]
fn add(out: &mut [[f64; 2]], k: usize, f: (f64, f64)) {
    out[k][0] += f.0;
    out[k][1] += f.1;
}

/// Whether a node at height `y` lies below the water surface `level` of the Java surface
/// model, where its buoyancy cancels its weight.
fn submerged(level: f64, y: f64) -> bool {
    level - y > 0.0
}

/// Result of one force evaluation besides the node forces.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct ForceSummary {
    /// Rate of muscle energy expenditure under the configured [`EnergyModel`].
    pub muscle_power: f64,
    /// Total torque on the base rod about its centre (0 with a fixed base).
    pub base_torque: f64,
}

impl ArmModel {
    /// The net downward pull of gravity and buoyancy on the arm at `nodes` (the sum over the
    /// nodes of what the force evaluation adds to their y components, negated): 0 when they
    /// cancel on every node, as below the rl-competition arm's water surface.
    pub fn net_weight(&self, nodes: &[[f64; 4]]) -> f64 {
        match self.gravity {
            Gravity::Surface { g, level } => {
                nodes.iter().zip(&self.mass).filter(|(node, _)| !submerged(level, node[1])).map(|(_, m)| g * m).sum()
            }
            Gravity::Net => self.weight.iter().sum(),
        }
    }

    /// Evaluates the net force on every node for node states `nodes` (pair-major
    /// `[x, y, vx, vy]`) and activations `act` (3N + 2 values, already validated), writing
    /// them to `out` (2N + 2 entries). Returns the muscle power and the base torque. No
    /// allocation; this is the simulator's hot loop.
    pub(crate) fn eval_forces(
        &self,
        nodes: &[[f64; 4]],
        act: &[f64],
        omega: f64,
        out: &mut [[f64; 2]],
    ) -> ForceSummary {
        for f in out.iter_mut() {
            *f = [0.0, 0.0];
        }
        let lambda_min = self.lambda_min;
        let absolute = self.config.energy_model == EnergyModel::AbsoluteActiveWork;
        let mut power = 0.0;
        for (ci, c) in self.comps.iter().enumerate() {
            let [d, dt, tv, v] = c.corners;
            // Pressure (Java Compartment.PressureInfluence.update).
            let (pd, pdt, ptv, pv) = (nodes[d], nodes[dt], nodes[tv], nodes[v]);
            let (px, py) = (ptv[0] - pd[0], ptv[1] - pd[1]);
            let (qx, qy) = (pdt[0] - pv[0], pdt[1] - pv[1]);
            let area = 0.5 * ((-py) * qx + px * qy);
            let pf = match self.pressure {
                Pressure::Sqrt => {
                    let pf = c.pressure_coef * (area.abs() - c.rest_area.abs());
                    signum(area) * signum(pf) * pf.abs().sqrt()
                }
                Pressure::Linear => c.pressure_coef * (area - c.rest_area),
                Pressure::Constraint => 0.0,
            };
            let list = [pd, pdt, ptv, pv];
            let idx = c.corners;
            for i in 0..4 {
                let prev = list[i];
                let cur = list[(i + 1) % 4];
                let next = list[(i + 2) % 4];
                // a = rot270(cur − prev), b = rot270(next − cur); F = a·pf + b·pf.
                let (ax, ay) = (cur[1] - prev[1], -(cur[0] - prev[0]));
                let (bx, by) = (next[1] - cur[1], -(next[0] - cur[0]));
                add(out, idx[(i + 1) % 4], (ax * pf + bx * pf, ay * pf + by * pf));
            }
            // Muscles: dorsal (d→dt), transverse (dt→tv), ventral (tv→v). The unit vectors of
            // the longitudinal ones are also the axes of the Java drag on dt and tv.
            let mut axes = [[0.0; 2]; 3];
            for (mi, m) in self.muscles[3 * ci..3 * ci + 3].iter().enumerate() {
                let (p1, p2) = (nodes[m.n1], nodes[m.n2]);
                let (dx, dy) = (p2[0] - p1[0], p2[1] - p1[1]);
                let len = (dx * dx + dy * dy).sqrt();
                // Zero length: no direction, no force (Java's scaleTo leaves a zero vector).
                let inv = if len > 0.0 { 1.0 / len } else { 0.0 };
                let (nx, ny) = (dx * inv, dy * inv);
                axes[mi] = [nx, ny];
                // (v1 − v2)·ê = −dℓ/dt.
                let proj = (p1[2] - p2[2]) * nx + (p1[3] - p2[3]) * ny;
                let stretch = len * m.inv_l0 - lambda_min;
                let a = act[m.act];
                let (mut force, mut active) = (0.0, 0.0);
                if stretch > 0.0 {
                    active = m.k_act * a * stretch;
                    force = (m.k_act * a + m.k_pas) * stretch;
                }
                force += proj * m.k_damp;
                // Work rate of the active tension: −F_act·dℓ/dt = F_act·proj.
                let w = active * proj;
                power += if absolute { w.abs() } else { w.max(0.0) };
                let (fx, fy) = (force * nx, force * ny);
                add(out, m.n1, (fx, fy));
                add(out, m.n2, (-fx, -fy));
            }
            match self.drag {
                Drag::None => {}
                Drag::Axial { ft, fp } => {
                    // Axis of u_i: along d → dt (the dorsal muscle's ê); of l_i: along v → tv
                    // (minus the ventral muscle's ê, which points tv → v).
                    add(out, dt, axial_drag(pdt, axes[0], ft, fp));
                    let [vx, vy] = axes[2];
                    add(out, tv, axial_drag(ptv, [-vx, -vy], ft, fp));
                }
                Drag::Segment { ca, cp } => {
                    let f = segment_drag(list, area, c.depth, ca, cp);
                    for &k in &idx {
                        add(out, k, f);
                    }
                }
            }
        }
        for m in &self.dampers {
            let (p1, p2) = (nodes[m.n1], nodes[m.n2]);
            let (dx, dy) = (p2[0] - p1[0], p2[1] - p1[1]);
            let len = (dx * dx + dy * dy).sqrt();
            if len > 0.0 {
                let (nx, ny) = (dx / len, dy / len);
                let force = ((p1[2] - p2[2]) * nx + (p1[3] - p2[3]) * ny) * m.k_damp;
                add(out, m.n1, (force * nx, force * ny));
                add(out, m.n2, (-force * nx, -force * ny));
            }
        }
        match self.gravity {
            Gravity::Surface { g, level } => {
                for (k, f) in out.iter_mut().enumerate() {
                    let m = self.mass[k];
                    f[1] += -g * m;
                    if submerged(level, nodes[k][1]) {
                        f[1] += g * m;
                    }
                }
            }
            Gravity::Net => {
                for (f, w) in out.iter_mut().zip(&self.weight) {
                    f[1] -= w;
                }
            }
        }
        let base_torque = match self.base.mode {
            BaseMode::Fixed => 0.0,
            BaseMode::Rotating => {
                let c = self.base.center;
                let mut tau = self.base.torque_coef * (act[0] - act[1]);
                for k in 0..2 {
                    let (rx, ry) = (nodes[k][0] - c[0], nodes[k][1] - c[1]);
                    tau += rx * out[k][1] - out[k][0] * ry;
                }
                tau - self.base.damping * omega
            }
        };
        ForceSummary { muscle_power: power, base_torque }
    }
}

/// Java `Math.signum`.
#[inline(always)]
fn signum(x: f64) -> f64 {
    if x > 0.0 {
        1.0
    } else if x < 0.0 {
        -1.0
    } else {
        x
    }
}

/// Java `AxialFrictionInfluence.getForce` on `target` with unit axis `axis` (along its
/// proximal longitudinal edge): F = −fT·|v_t|·v_t − fP·|v_⊥|·v_⊥ (the same law as Java, with
/// fewer square roots).
#[inline(always)]
fn axial_drag(target: [f64; 4], axis: [f64; 2], ft: f64, fp: f64) -> (f64, f64) {
    let [ax, ay] = axis;
    let (vx, vy) = (target[2], target[3]);
    let ts = vx * ax + vy * ay;
    let (qx, qy) = (vx - ts * ax, vy - ts * ay);
    let ps = (qx * qx + qy * qy).sqrt();
    let (kt, kp) = (-ft * ts.abs() * ts, -fp * ps);
    (kt * ax + kp * qx, kt * ay + kp * qy)
}

/// Axis unit vector, perpendicular unit vector, axial length of a segment (corners d, dt,
/// tv, v): the axis is the normalised mean of the dorsal and ventral edge vectors.
#[inline(always)]
pub(crate) fn segment_axes(c: [[f64; 4]; 4]) -> ([f64; 2], [f64; 2], f64) {
    let ex = 0.5 * ((c[1][0] - c[0][0]) + (c[2][0] - c[3][0]));
    let ey = 0.5 * ((c[1][1] - c[0][1]) + (c[2][1] - c[3][1]));
    let len = (ex * ex + ey * ey).sqrt();
    let (ux, uy) = if len > 0.0 { (ex / len, ey / len) } else { (1.0, 0.0) };
    let dorsal = ((c[1][0] - c[0][0]).powi(2) + (c[1][1] - c[0][1]).powi(2)).sqrt();
    let ventral = ((c[2][0] - c[3][0]).powi(2) + (c[2][1] - c[3][1]).powi(2)).sqrt();
    ([ux, uy], [-uy, ux], 0.5 * (dorsal + ventral))
}

/// Per-corner drag force (a quarter of the segment total) of the Y05 segment model.
#[inline(always)]
fn segment_drag(c: [[f64; 4]; 4], area: f64, depth: f64, ca: f64, cp: f64) -> (f64, f64) {
    let (ea, ep, la) = segment_axes(c);
    let vx = 0.25 * (c[0][2] + c[1][2] + c[2][2] + c[3][2]);
    let vy = 0.25 * (c[0][3] + c[1][3] + c[2][3] + c[3][3]);
    let sa = vx * ea[0] + vy * ea[1];
    let sp = vx * ep[0] + vy * ep[1];
    let s_proj = la * depth;
    let s_surf = 2.0 * area.abs() + 2.0 * depth * la;
    let fa = -ca * s_surf * sa.abs() * sa;
    let fp = -cp * s_proj * sp.abs() * sp;
    (0.25 * (fa * ea[0] + fp * ep[0]), 0.25 * (fa * ea[1] + fp * ep[1]))
}

/// Coefficients of the segment drag, for the Jacobian: (ea, ep, c_a·S_surf, c_p·S_proj, v̄).
#[inline(always)]
pub(crate) fn segment_drag_coefs(
    c: [[f64; 4]; 4],
    area: f64,
    depth: f64,
    ca: f64,
    cp: f64,
) -> ([f64; 2], [f64; 2], f64, f64, [f64; 2]) {
    let (ea, ep, la) = segment_axes(c);
    let vx = 0.25 * (c[0][2] + c[1][2] + c[2][2] + c[3][2]);
    let vy = 0.25 * (c[0][3] + c[1][3] + c[2][3] + c[3][3]);
    (ea, ep, ca * (2.0 * area.abs() + 2.0 * depth * la), cp * la * depth, [vx, vy])
}
