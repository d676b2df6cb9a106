//! Analytic force Jacobians K = ∂F/∂q and C = ∂F/∂q̇ in generalised coordinates, for the
//! linearly implicit integrator.
//!
//! Generalised coordinates are the free nodes' x, y (pairs 1..=N, pair by pair) preceded by
//! the base angle θ when the base rotates. Both matrices are assembled as bands:
//! - muscles: k_l·n̂n̂ᵀ + (T/ℓ)(I − n̂n̂ᵀ) + β·n̂(PΔv)ᵀ/ℓ (spring, geometric stiffness and the
//!   damper's rotation, non-symmetric) and β·n̂n̂ᵀ (damper);
//! - linear area penalty: κ(∇A∇Aᵀ + (A − A0)∇²A), exact;
//! - drag: the exact velocity Jacobian of the quadratic laws (positions frozen);
//! - rotating base: the node blocks mapped through ∂x/∂θ = rot90(x − c), plus the geometric
//!   term −Σ F_k·(x_k − c) and the rotational damping b.
//!
//! Terms left out (drag's dependence on positions, the base nodes' velocity's on θ) are small;
//! ROS2 is a W-method, second order for any matrix, so they affect stability margins only,
//! never the order of accuracy.

// Index loops mirror the matrix and node index arithmetic of the equations.
#![allow(clippy::needless_range_loop)]

use super::band::Band;
use super::config::BaseMode;
use super::forces::segment_drag_coefs;
use super::model::{ArmModel, Drag, Pressure};

/// How a node's coordinates map to generalised coordinates.
#[derive(Clone, Copy)]
enum Map {
    /// Free node; its x is unknown `usize`, its y the next one.
    Free(usize),
    /// Base node on the rotating rod: ∂x/∂θ.
    Theta([f64; 2]),
    /// Pinned base node.
    Pinned,
}

type Block = [[f64; 2]; 2];

#[inline(always)]
fn add_block(g: &mut Band, ma: Map, mb: Map, m: Block) {
    match (ma, mb) {
        (Map::Free(i), Map::Free(j)) => {
            for r in 0..2 {
                for s in 0..2 {
                    g.add(i + r, j + s, m[r][s]);
                }
            }
        }
        (Map::Free(i), Map::Theta(b)) => {
            for r in 0..2 {
                g.add(i + r, 0, m[r][0] * b[0] + m[r][1] * b[1]);
            }
        }
        (Map::Theta(a), Map::Theta(b)) => {
            let mut v = 0.0;
            for r in 0..2 {
                for s in 0..2 {
                    v += a[r] * m[r][s] * b[s];
                }
            }
            g.add(0, 0, v);
        }
        (Map::Theta(a), Map::Free(j)) => {
            for s in 0..2 {
                g.add(0, j + s, a[0] * m[0][s] + a[1] * m[1][s]);
            }
        }
        (Map::Pinned, _) | (_, Map::Pinned) => {}
    }
}

#[inline(always)]
fn scaled(m: Block, s: f64) -> Block {
    [[m[0][0] * s, m[0][1] * s], [m[1][0] * s, m[1][1] * s]]
}

/// Adds the 4-block pattern of a two-node element with ∂F1/∂x2 = m (F2 = −F1, both
/// functions of x2 − x1):
/// (1,1) −m, (1,2) +m, (2,1) +m, (2,2) −m.
#[inline(always)]
fn add_pair(g: &mut Band, a: Map, b: Map, m: Block) {
    let neg = scaled(m, -1.0);
    add_block(g, a, a, neg);
    add_block(g, a, b, m);
    add_block(g, b, a, m);
    add_block(g, b, b, neg);
}

impl ArmModel {
    /// Adds the curvature of the constraint forces, Σ_i p_i·∇²A_i, to K (p_i the pressure of
    /// compartment i, lagged by one step). A is bilinear, so ∇²A_i is constant: ∓½R⁻ blocks
    /// between neighbouring corners, plus the base-angle term for compartment 1. The pressure
    /// is of the order of the muscle tensions, so leaving this term out of the iteration matrix
    /// (while keeping the muscles' geometric stiffness) costs accuracy, not stability.
    pub(crate) fn add_constraint_curvature(&self, nodes: &[[f64; 4]], pressure: &[f64], k_band: &mut Band) {
        let (_, off) = self.dofs();
        for (ci, c) in self.comps.iter().enumerate() {
            let p = pressure[ci];
            if p == 0.0 {
                continue;
            }
            let maps: [Map; 4] = std::array::from_fn(|j| self.map(c.corners[j], nodes, off));
            for j in 0..4 {
                for (k, h) in [((j + 1) % 4, -0.5), ((j + 3) % 4, 0.5)] {
                    add_block(k_band, maps[j], maps[k], [[0.0, p * h], [-p * h, 0.0]]);
                }
            }
            if self.base.mode == BaseMode::Rotating && ci == 0 {
                // ∂²(A∘x(θ))/∂θ² = ∇A·∂²x/∂θ² = −∇A·(x − c) for the two base corners.
                let pts: [[f64; 2]; 4] = std::array::from_fn(|j| [nodes[c.corners[j]][0], nodes[c.corners[j]][1]]);
                let g = super::geometry::area_gradient(pts);
                let cc = self.base.center;
                let mut v = 0.0;
                for (j, node) in [(0usize, 0usize), (3, 1)] {
                    v -= g[j][0] * (nodes[node][0] - cc[0]) + g[j][1] * (nodes[node][1] - cc[1]);
                }
                k_band.add(0, 0, p * v);
            }
        }
    }

    /// Number of generalised coordinates and the offset of the first free node's x.
    pub(crate) fn dofs(&self) -> (usize, usize) {
        let off = usize::from(self.base.mode == BaseMode::Rotating);
        (off + 4 * self.n, off)
    }

    fn map(&self, k: usize, nodes: &[[f64; 4]], off: usize) -> Map {
        if k >= 2 {
            Map::Free(off + 2 * (k - 2))
        } else if self.base.mode == BaseMode::Rotating {
            let c = self.base.center;
            Map::Theta([-(nodes[k][1] - c[1]), nodes[k][0] - c[0]])
        } else {
            Map::Pinned
        }
    }

    /// Assembles K and C at node states `nodes` with node forces `forces` (from the same
    /// state, used by the base's geometric term).
    pub(crate) fn assemble_jacobians(
        &self,
        nodes: &[[f64; 4]],
        forces: &[[f64; 2]],
        act: &[f64],
        k_band: &mut Band,
        c_band: &mut Band,
    ) {
        k_band.clear();
        c_band.clear();
        let (_, off) = self.dofs();
        let lambda_min = self.lambda_min;
        for m in self.muscles.iter().chain(&self.dampers) {
            let (p1, p2) = (nodes[m.n1], nodes[m.n2]);
            let (dx, dy) = (p2[0] - p1[0], p2[1] - p1[1]);
            let len = (dx * dx + dy * dy).sqrt();
            if len <= 0.0 {
                continue;
            }
            let (nx, ny) = (dx / len, dy / len);
            let lam = len / m.l0;
            let a = act[m.act];
            let ks = m.k_act * a + m.k_pas;
            let proj = (p1[2] - p2[2]) * nx + (p1[3] - p2[3]) * ny;
            let (mut tension, mut kl) = (proj * m.k_damp, 0.0);
            if lam > lambda_min {
                tension += ks * (lam - lambda_min);
                kl = ks / m.l0;
            }
            let geo = tension / len;
            let nn = [[nx * nx, nx * ny], [nx * ny, ny * ny]];
            // The damper β(Δv·n̂)n̂ also turns with n̂: ∂/∂x2 adds β·n̂·(PΔv)ᵀ/ℓ with
            // P = I − n̂n̂ᵀ and Δv = v2 − v1 (its β·ℓ̇·P/ℓ part is in `geo`).
            let beta = -m.k_damp;
            let (dvx, dvy) = (p2[2] - p1[2], p2[3] - p1[3]);
            let along = dvx * nx + dvy * ny;
            let (px, py) = ((dvx - along * nx) * beta / len, (dvy - along * ny) * beta / len);
            let kb = [
                [kl * nn[0][0] + geo * (1.0 - nn[0][0]) + nx * px, (kl - geo) * nn[0][1] + nx * py],
                [(kl - geo) * nn[1][0] + ny * px, kl * nn[1][1] + geo * (1.0 - nn[1][1]) + ny * py],
            ];
            let ma = self.map(m.n1, nodes, off);
            let mb = self.map(m.n2, nodes, off);
            add_pair(k_band, ma, mb, kb);
            add_pair(c_band, ma, mb, scaled(nn, -m.k_damp));
        }
        if self.pressure == Pressure::Linear {
            for c in &self.comps {
                let p: [[f64; 2]; 4] = std::array::from_fn(|j| {
                    let n = nodes[c.corners[j]];
                    [n[0], n[1]]
                });
                let area = super::geometry::signed_area(p[0], p[1], p[2], p[3]);
                let g = super::geometry::area_gradient(p);
                let kappa = 2.0 * c.pressure_coef;
                let da = area - c.rest_area;
                let maps: [Map; 4] = std::array::from_fn(|j| self.map(c.corners[j], nodes, off));
                for j in 0..4 {
                    for k in 0..4 {
                        let mut blk = [
                            [-kappa * g[j][0] * g[k][0], -kappa * g[j][0] * g[k][1]],
                            [-kappa * g[j][1] * g[k][0], -kappa * g[j][1] * g[k][1]],
                        ];
                        // −κ(A − A0)·H_jk with H_j,next = −½R⁻, H_j,prev = +½R⁻,
                        // R⁻ = [[0, 1], [−1, 0]].
                        let h = if k == (j + 1) % 4 {
                            -0.5
                        } else if k == (j + 3) % 4 {
                            0.5
                        } else {
                            0.0
                        };
                        if h != 0.0 {
                            let s = -kappa * da * h;
                            blk[0][1] += s;
                            blk[1][0] -= s;
                        }
                        add_block(k_band, maps[j], maps[k], blk);
                    }
                }
            }
        }
        match self.drag {
            Drag::None => {}
            Drag::Axial { ft, fp } => {
                for c in &self.comps {
                    let [d, dt, tv, v] = c.corners;
                    for (target, axial) in [(dt, d), (tv, v)] {
                        let (t, a) = (nodes[target], nodes[axial]);
                        let (ex, ey) = (t[0] - a[0], t[1] - a[1]);
                        let len = (ex * ex + ey * ey).sqrt();
                        if len <= 0.0 {
                            continue;
                        }
                        let (ex, ey) = (ex / len, ey / len);
                        let st = t[2] * ex + t[3] * ey;
                        let sp = -t[2] * ey + t[3] * ex;
                        let (wt, wp) = (-2.0 * ft * st.abs(), -2.0 * fp * sp.abs());
                        let blk = [
                            [wt * ex * ex + wp * ey * ey, (wt - wp) * ex * ey],
                            [(wt - wp) * ex * ey, wt * ey * ey + wp * ex * ex],
                        ];
                        let mt = self.map(target, nodes, off);
                        add_block(c_band, mt, mt, blk);
                    }
                }
            }
            Drag::Segment { ca, cp } => {
                for c in &self.comps {
                    let q: [[f64; 4]; 4] = std::array::from_fn(|j| nodes[c.corners[j]]);
                    let p = |j: usize| [q[j][0], q[j][1]];
                    let area = super::geometry::signed_area(p(0), p(1), p(2), p(3));
                    let (ea, ep, ka, kp, v) = segment_drag_coefs(q, area, c.depth, ca, cp);
                    let sa = v[0] * ea[0] + v[1] * ea[1];
                    let sp = v[0] * ep[0] + v[1] * ep[1];
                    let (wa, wp) = (-ka * sa.abs() / 8.0, -kp * sp.abs() / 8.0);
                    let blk = [
                        [wa * ea[0] * ea[0] + wp * ep[0] * ep[0], wa * ea[0] * ea[1] + wp * ep[0] * ep[1]],
                        [wa * ea[1] * ea[0] + wp * ep[1] * ep[0], wa * ea[1] * ea[1] + wp * ep[1] * ep[1]],
                    ];
                    let maps: [Map; 4] = std::array::from_fn(|j| self.map(c.corners[j], nodes, off));
                    for j in 0..4 {
                        for k in 0..4 {
                            add_block(c_band, maps[j], maps[k], blk);
                        }
                    }
                }
            }
        }
        if self.base.mode == BaseMode::Rotating {
            let c = self.base.center;
            let mut geo = 0.0;
            for k in 0..2 {
                geo -= forces[k][0] * (nodes[k][0] - c[0]) + forces[k][1] * (nodes[k][1] - c[1]);
            }
            k_band.add(0, 0, geo);
            c_band.add(0, 0, -self.base.damping);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::band::Band;
    use super::super::config::{ArmConfig, BaseMode, Integrator, Preset};
    use super::super::model::ArmModel;

    /// Deterministic pseudo-random perturbation in [−1, 1].
    fn wiggle(i: usize) -> f64 {
        let x = (i as f64 * 12.9898 + 78.233).sin() * 43758.5453;
        2.0 * (x - x.floor()) - 1.0
    }

    fn generalised_forces(m: &ArmModel, q: &[f64], u: &[f64], act: &[f64]) -> Vec<f64> {
        let mut ws = m.workspace();
        ws.q.copy_from_slice(q);
        ws.u.copy_from_slice(u);
        ws.pinned = [m.initial.nodes()[0], m.initial.nodes()[1]];
        m.sync_nodes(&mut ws);
        let omega = if m.base.mode == BaseMode::Rotating { u[0] } else { 0.0 };
        let s = m.eval_forces(&ws.nodes, act, omega, &mut ws.forces);
        let (nd, off) = m.dofs();
        let mut out = vec![0.0; nd];
        if off == 1 {
            out[0] = s.base_torque;
        }
        for k in 2..ws.forces.len() {
            out[off + 2 * (k - 2)] = ws.forces[k][0];
            out[off + 2 * (k - 2) + 1] = ws.forces[k][1];
        }
        out
    }

    /// K = ∂F/∂q and C = ∂F/∂u of the generalised forces against central differences, under
    /// both pressure laws, at a perturbed state with every muscle partly active.
    fn check(base: BaseMode) {
        let exact = ArmConfig::preset(Preset::PaperSi, base).with_gravity(9.8);
        assert_eq!(exact.integrator, Integrator::AdaptiveEuler);
        let mut penalty = exact.clone().with_integrator(Integrator::Ros2);
        penalty.pressure = super::super::config::PressureLaw::LinearPenalty { bulk_modulus: 1e9 };
        // The preset has no shear dashpots; their rotation terms need a config that has them.
        let mut sheared = exact.clone();
        sheared.muscles.shear_damping_ratio = 1.0;
        for cfg in [exact, penalty, sheared] {
            check_config(cfg, base, true);
        }
    }

    /// The Java arm's axial drag has a velocity Jacobian of its own; the linear penalty and
    /// ROS2 make the RL arm one the Jacobian serves. Only C is compared: K leaves out the
    /// drag's dependence on positions (see the module docs), which on the RL arm's scale is
    /// 7·10⁻⁵ of K (measured), above the check's tolerance.
    fn check_java_drag(base: BaseMode) {
        let mut cfg = ArmConfig::preset(Preset::RlCompetition, base).with_integrator(Integrator::Ros2);
        cfg.pressure = super::super::config::PressureLaw::LinearPenalty { bulk_modulus: 100.0 };
        check_config(cfg, base, false);
    }

    /// `with_k`: also compare K (false where K leaves out terms on purpose).
    fn check_config(cfg: ArmConfig, base: BaseMode, with_k: bool) {
        let _ = base;
        let m = ArmModel::new(cfg).unwrap();
        let (nd, off) = m.dofs();
        let mut ws = m.workspace();
        let s0 = m.initial_state();
        m.load(&mut ws, s0.nodes(), s0.base_angle(), 0.0);
        let scale = 2e-4;
        for i in 0..nd {
            ws.q[i] += scale * wiggle(i) * if i < off { 1.0 / 0.0075 } else { 1.0 };
            ws.u[i] += 0.05 * wiggle(i + 1000);
        }
        let act: Vec<f64> = (0..m.activation_len()).map(|i| 0.5 + 0.5 * wiggle(i + 77)).collect();
        m.sync_nodes(&mut ws);
        let omega = if off == 1 { ws.u[0] } else { 0.0 };
        let _ = m.eval_forces(&ws.nodes, &act, omega, &mut ws.forces);
        let mut kb = Band::new(nd, 7);
        let mut cb = Band::new(nd, 7);
        m.assemble_jacobians(&ws.nodes, &ws.forces, &act, &mut kb, &mut cb);
        let (q, u) = (ws.q.clone(), ws.u.clone());
        // The largest |central difference − analytic entry| over the band's columns, and the
        // largest difference, perturbing q (`velocity` false) or u by h per unit of coordinate.
        let mismatch = |band: &Band, velocity: bool, step: f64| {
            let (mut worst, mut norm): (f64, f64) = (0.0, 0.0);
            for j in 0..nd {
                let h = step * if j < off { 1.0 / 0.0075 } else { 1.0 };
                let (mut plus, mut minus) = if velocity { (u.clone(), u.clone()) } else { (q.clone(), q.clone()) };
                plus[j] += h;
                minus[j] -= h;
                let (fp, fm) = if velocity {
                    (generalised_forces(&m, &q, &plus, &act), generalised_forces(&m, &q, &minus, &act))
                } else {
                    (generalised_forces(&m, &plus, &u, &act), generalised_forces(&m, &minus, &u, &act))
                };
                for i in 0..nd {
                    let fd = (fp[i] - fm[i]) / (2.0 * h);
                    worst = worst.max((fd - band.get(i, j)).abs());
                    norm = norm.max(fd.abs());
                }
            }
            (worst, norm)
        };
        if with_k {
            let (worst_k, norm_k) = mismatch(&kb, false, 1e-8);
            assert!(worst_k < 1e-5 * norm_k, "K mismatch {worst_k} of {norm_k}");
        }
        let (worst_c, norm_c) = mismatch(&cb, true, 1e-7);
        // Measured: 3·10⁻¹⁰ (exact constraint) and 3·10⁻⁸ (penalty) of the largest entry.
        assert!(worst_c < 1e-6 * norm_c, "C mismatch {worst_c} of {norm_c}");
    }

    #[test]
    fn stiffness_and_damping_match_finite_differences_fixed() {
        check(BaseMode::Fixed);
    }

    #[test]
    fn stiffness_and_damping_match_finite_differences_rotating() {
        check(BaseMode::Rotating);
    }

    #[test]
    fn java_axial_drag_damping_matches_finite_differences() {
        check_java_drag(BaseMode::Fixed);
        check_java_drag(BaseMode::Rotating);
    }
}
