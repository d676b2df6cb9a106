//! [`ArmModel`]: a validated configuration with all per-muscle and per-compartment constants
//! precomputed, plus state validation.

use std::f64::consts::PI;

use super::activation::Activations;
use super::config::{ArmConfig, BaseMode, DragModel, GravityModel, Integrator, MuscleStrength, PressureLaw, paper_si};
use super::error::{ActivationError, ConfigError, StateError};
use super::geometry::signed_area;
use super::state::ArmState;

/// One muscle in Java's parametrisation: tension
/// T = (k_act·a + k_pas)·(ℓ/L0 − λmin)₊ + k_damp·(v1 − v2)·ê (k_damp < 0, so the damping term
/// is +|k_damp|·dℓ/dt and resists length changes). T > 0 pulls n1 and n2 together.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Muscle {
    pub n1: usize,
    pub n2: usize,
    /// Index into the activation vector.
    pub act: usize,
    pub k_act: f64,
    pub k_pas: f64,
    pub k_damp: f64,
    pub l0: f64,
    pub inv_l0: f64,
}

/// One compartment: corners d = u_{i-1}, dt = u_i, tv = l_i, v = l_{i-1} (clockwise at rest).
#[derive(Debug, Clone, Copy)]
pub(crate) struct Compartment {
    pub corners: [usize; 4],
    pub rest_area: f64,
    /// Java: Pc. Linear penalty: κ/2 with κ = B·depth/A0, so p = (κ/2)(A − A0).
    pub pressure_coef: f64,
    /// Mean out-of-plane depth (SI drag).
    pub depth: f64,
}

/// Precomputed base geometry.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Base {
    pub mode: BaseMode,
    pub center: [f64; 2],
    pub radius: f64,
    pub inertia: f64,
    pub torque_coef: f64,
    pub damping: f64,
    pub wrap: bool,
}

/// Pressure law after precomputation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum Pressure {
    Sqrt,
    Linear,
    /// Exact constraint: no force term; enforced by the integrator.
    Constraint,
}

/// Drag law after precomputation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum Drag {
    None,
    Axial {
        ft: f64,
        fp: f64,
    },
    /// ½ρC coefficients.
    Segment {
        ca: f64,
        cp: f64,
    },
}

/// Gravity law after precomputation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum Gravity {
    /// Java: −g·m always, +g·m below the surface.
    Surface { g: f64, level: f64 },
    /// Net weight per node stored in `ArmModel::weight`.
    Net,
}

/// A validated arm model. Immutable; stepping is a pure function of its inputs, so one model
/// can be shared by reference between threads.
#[derive(Debug, Clone)]
pub struct ArmModel {
    pub(crate) config: ArmConfig,
    pub(crate) n: usize,
    pub(crate) mass: Vec<f64>,
    pub(crate) inv_mass: Vec<f64>,
    pub(crate) weight: Vec<f64>,
    pub(crate) muscles: Vec<Muscle>,
    /// Tissue shear dashpots (diagonals d–tv and dt–v of each compartment): `Muscle`s with
    /// zero spring constants; empty for the Java preset.
    pub(crate) dampers: Vec<Muscle>,
    pub(crate) comps: Vec<Compartment>,
    pub(crate) base: Base,
    pub(crate) pressure: Pressure,
    pub(crate) drag: Drag,
    pub(crate) gravity: Gravity,
    pub(crate) lambda_min: f64,
    pub(crate) substeps: usize,
    pub(crate) initial: ArmState,
    pub(crate) stability_rate: f64,
}

fn positive(name: &'static str, value: f64) -> Result<(), ConfigError> {
    if value.is_finite() && value > 0.0 {
        Ok(())
    } else {
        Err(ConfigError::BadParameter { name, value, reason: "must be positive and finite" })
    }
}

fn non_negative(name: &'static str, value: f64) -> Result<(), ConfigError> {
    if value.is_finite() && value >= 0.0 {
        Ok(())
    } else {
        Err(ConfigError::BadParameter { name, value, reason: "must be non-negative and finite" })
    }
}

/// The largest gravity constant accepted by either gravity model, about 100 times Earth's in
/// SI units: no arm under water meets more. The bound is for the surface model, which
/// subtracts the weight and adds the buoyancy back term by term, as the Java simulator does;
/// far beyond it their rounding errors swamp the muscle and pressure forces (at 1e14 the arm
/// no longer moves), with nothing to say the physics went wrong.
pub const MAX_GRAVITY: f64 = 1000.0;

fn gravity_constant(g: f64) -> Result<(), ConfigError> {
    non_negative("gravity.g", g)?;
    if g > MAX_GRAVITY {
        return Err(ConfigError::BadParameter { name: "gravity.g", value: g, reason: "must be at most 1000" });
    }
    Ok(())
}

pub(crate) fn dist(a: [f64; 2], b: [f64; 2]) -> f64 {
    let (x, y) = (a[0] - b[0], a[1] - b[1]);
    (x * x + y * y).sqrt()
}

/// Most substeps per decision interval: 10⁷ (paper-si at 4e-8 s); a smaller dt is a
/// configuration error rather than a step that never returns.
const MAX_SUBSTEPS: usize = 10_000_000;

/// RK4's stability boundary on the negative real axis (≈ 2.785) and the imaginary axis
/// (2√2 ≈ 2.83); the smaller is used with a conservative |λ| bound.
const RK4_STABILITY_RADIUS: f64 = 2.78;

/// How far from the origin (in x or y, in arm lengths) [`ArmModel::new`] accepts the base.
pub const MAX_BASE_OFFSET_ARM_LENGTHS: f64 = 100.0;

impl ArmModel {
    /// Validates `config` and precomputes the model. Among the checks: the base centre must
    /// lie within [`MAX_BASE_OFFSET_ARM_LENGTHS`] times the arm's reach of the origin.
    pub fn new(config: ArmConfig) -> Result<ArmModel, ConfigError> {
        let g = &config.geometry;
        if g.positions.len() < 4 {
            if g.positions.len() <= 2 {
                return Err(ConfigError::NoCompartments);
            }
            return Err(ConfigError::WrongLength { what: "geometry.positions", expected: 4, got: g.positions.len() });
        }
        if !g.positions.len().is_multiple_of(2) {
            return Err(ConfigError::WrongLength {
                what: "geometry.positions",
                expected: g.positions.len() + 1,
                got: g.positions.len(),
            });
        }
        let n = g.compartments();
        let nn = 2 * n + 2;
        if g.masses.len() != nn {
            return Err(ConfigError::WrongLength { what: "geometry.masses", expected: nn, got: g.masses.len() });
        }
        if g.depths.len() != n + 1 {
            return Err(ConfigError::WrongLength { what: "geometry.depths", expected: n + 1, got: g.depths.len() });
        }
        for (node, &mass) in g.masses.iter().enumerate() {
            if !(mass.is_finite() && mass > 0.0) {
                return Err(ConfigError::BadMass { node, mass });
            }
        }
        for p in &g.positions {
            if !(p[0].is_finite() && p[1].is_finite()) {
                return Err(ConfigError::BadParameter {
                    name: "geometry.positions",
                    value: if p[0].is_finite() { p[1] } else { p[0] },
                    reason: "must be finite",
                });
            }
        }
        for &d in &g.depths {
            positive("geometry.depths", d)?;
        }
        positive("dt", config.dt)?;
        positive("step_tolerance", config.step_tolerance)?;
        positive("decision_interval", config.decision_interval)?;
        positive("area_tolerance", config.area_tolerance)?;
        let ratio = config.decision_interval / config.dt;
        let substeps = ratio.round();
        if substeps < 1.0 || ((ratio - substeps) / substeps).abs() > 1e-9 {
            return Err(ConfigError::NonIntegerSubsteps { interval: config.decision_interval, dt: config.dt, ratio });
        }
        if substeps > MAX_SUBSTEPS as f64 {
            return Err(ConfigError::BadParameter {
                name: "dt",
                value: config.dt,
                reason: "gives more than 10⁷ substeps per decision interval",
            });
        }
        let substeps = substeps as usize;
        let lambda_min = config.muscles.lambda_min;
        if !(lambda_min.is_finite() && (0.0..1.0).contains(&lambda_min)) {
            return Err(ConfigError::BadParameter {
                name: "muscles.lambda_min",
                value: lambda_min,
                reason: "must be in [0, 1)",
            });
        }

        let pos = |k: usize| g.positions[k];
        // Compartments and rest areas.
        let mut comps = Vec::with_capacity(n);
        for i in 1..=n {
            let corners = [2 * (i - 1), 2 * i, 2 * i + 1, 2 * (i - 1) + 1];
            let area = signed_area(pos(corners[0]), pos(corners[1]), pos(corners[2]), pos(corners[3]));
            if !is_positive(area) {
                return Err(ConfigError::DegenerateGeometry { compartment: i, area });
            }
            let depth = 0.5 * (g.depths[i - 1] + g.depths[i]);
            let pressure_coef = match config.pressure {
                PressureLaw::JavaSqrt { coefficient } => {
                    positive("pressure.coefficient", coefficient)?;
                    coefficient
                }
                PressureLaw::LinearPenalty { bulk_modulus } => {
                    positive("pressure.bulk_modulus", bulk_modulus)?;
                    0.5 * bulk_modulus * depth / area
                }
                PressureLaw::Constraint => 0.0,
            };
            comps.push(Compartment { corners, rest_area: area, pressure_coef, depth });
        }

        // Muscles, per compartment in Java's order: dorsal, transverse, ventral.
        let mut muscles = Vec::with_capacity(3 * n);
        for i in 1..=n {
            let (d, dt, tv, v) = (2 * (i - 1), 2 * i, 2 * i + 1, 2 * (i - 1) + 1);
            let act = 2 + 3 * (i - 1);
            let width = dist(pos(dt), pos(tv));
            let seg = 0.5 * (dist(pos(d), pos(dt)) + dist(pos(v), pos(tv)));
            let mut push = |n1: usize, n2: usize, act: usize, transverse: bool| -> Result<(), ConfigError> {
                let l0 = dist(pos(n1), pos(n2));
                positive("rest muscle length", l0)?;
                let (k_act, k_pas, k_damp) = match config.muscles.strength {
                    MuscleStrength::JavaGeometric { active, passive, damping } => {
                        non_negative("muscles.active", active)?;
                        non_negative("muscles.passive", passive)?;
                        if !(damping.is_finite() && damping <= 0.0) {
                            return Err(ConfigError::BadParameter {
                                name: "muscles.damping",
                                value: damping,
                                reason: "Java stores −c: must be ≤ 0",
                            });
                        }
                        if transverse {
                            // TransversalMuscleInfluence: constants × the muscle's own L0.
                            (active * l0, passive * l0, damping * l0)
                        } else {
                            // LongitudinalMuscleInfluence: 0.5·k·w·w/L0, evaluated left to right.
                            (
                                0.5 * active * width * width / l0,
                                0.5 * passive * width * width / l0,
                                0.5 * damping * width * width / l0,
                            )
                        }
                    }
                    MuscleStrength::CrossSection { active_stress, passive_stress, damping } => {
                        non_negative("muscles.active_stress", active_stress)?;
                        non_negative("muscles.passive_stress", passive_stress)?;
                        non_negative("muscles.damping", damping)?;
                        let cross = if transverse {
                            seg * g.depths[i]
                        } else {
                            let w = 0.5 * (g.depths[i - 1] + g.depths[i]);
                            0.5 * w * w
                        };
                        // F = z·T·(ℓ − λmin·L0) = (A_cs·T)·(ℓ/L0 − λmin); damping z·α0·dℓ/dt.
                        (active_stress * cross, passive_stress * cross, -damping * cross / l0)
                    }
                };
                muscles.push(Muscle { n1, n2, act, k_act, k_pas, k_damp, l0, inv_l0: 1.0 / l0 });
                Ok(())
            };
            push(d, dt, act, false)?;
            push(dt, tv, act + 1, true)?;
            push(tv, v, act + 2, false)?;
        }

        let shear = config.muscles.shear_damping_ratio;
        non_negative("muscles.shear_damping_ratio", shear)?;
        let mut dampers = Vec::new();
        if shear > 0.0 {
            for i in 1..=n {
                let (d, dt, tv, v) = (2 * (i - 1), 2 * i, 2 * i + 1, 2 * (i - 1) + 1);
                // The longitudinal muscles are the 1st and 3rd of the compartment's three.
                let beta = -0.5 * (muscles[3 * (i - 1)].k_damp + muscles[3 * (i - 1) + 2].k_damp) * shear;
                for (n1, n2) in [(d, tv), (dt, v)] {
                    let l0 = dist(pos(n1), pos(n2));
                    positive("rest diagonal length", l0)?;
                    dampers.push(Muscle {
                        n1,
                        n2,
                        act: 0,
                        k_act: 0.0,
                        k_pas: 0.0,
                        // The longitudinal damping constant is per unit ℓ̇; the diagonal
                        // dashpot gets the same force per unit length change.
                        k_damp: -beta,
                        l0,
                        inv_l0: 1.0 / l0,
                    });
                }
            }
        }

        let pressure = match config.pressure {
            PressureLaw::JavaSqrt { .. } => Pressure::Sqrt,
            PressureLaw::LinearPenalty { .. } => Pressure::Linear,
            PressureLaw::Constraint => Pressure::Constraint,
        };
        let drag = match config.drag {
            DragModel::None => Drag::None,
            DragModel::JavaAxial { tangential, perpendicular } => {
                non_negative("drag.tangential", tangential)?;
                non_negative("drag.perpendicular", perpendicular)?;
                Drag::Axial { ft: tangential, fp: perpendicular }
            }
            DragModel::Segment { fluid_density, tangential, perpendicular } => {
                non_negative("drag.fluid_density", fluid_density)?;
                non_negative("drag.tangential", tangential)?;
                non_negative("drag.perpendicular", perpendicular)?;
                Drag::Segment { ca: 0.5 * fluid_density * tangential, cp: 0.5 * fluid_density * perpendicular }
            }
        };
        let mut weight = vec![0.0; nn];
        let gravity = match config.gravity {
            GravityModel::JavaSurface { g, surface_level } => {
                gravity_constant(g)?;
                if !surface_level.is_finite() {
                    return Err(ConfigError::BadParameter {
                        name: "gravity.surface_level",
                        value: surface_level,
                        reason: "must be finite",
                    });
                }
                Gravity::Surface { g, level: surface_level }
            }
            GravityModel::NetWeight { g, arm_density, fluid_density } => {
                gravity_constant(g)?;
                positive("gravity.arm_density", arm_density)?;
                non_negative("gravity.fluid_density", fluid_density)?;
                for (w, &m) in weight.iter_mut().zip(&config.geometry.masses) {
                    *w = m * g * (1.0 - fluid_density / arm_density);
                }
                Gravity::Net
            }
        };

        let b = config.base;
        if !b.torque_coefficient.is_finite() {
            return Err(ConfigError::BadParameter {
                name: "base.torque_coefficient",
                value: b.torque_coefficient,
                reason: "must be finite",
            });
        }
        non_negative("base.angular_damping", b.angular_damping)?;
        let (u0, l0) = (pos(0), pos(1));
        let center = [0.5 * (u0[0] + l0[0]), 0.5 * (u0[1] + l0[1])];
        let rad = [u0[0] - center[0], u0[1] - center[1]];
        let radius = (rad[0] * rad[0] + rad[1] * rad[1]).sqrt();
        positive("base radius", radius)?;
        // Node positions are absolute, so far from the origin the coordinate differences an
        // area is made of keep fewer digits, and the area's rounding outgrows the constraint's
        // 1e-12 relative tolerance: every step fails (measured: the paper-si arm moved 100 m
        // along y fails its first substep, 50 m does not). Refuse such a placement by name
        // instead of failing mid-episode.
        let arm_length = g.positions.iter().map(|&p| dist(p, center)).fold(0.0, f64::max);
        let offset = center[0].abs().max(center[1].abs());
        if offset > MAX_BASE_OFFSET_ARM_LENGTHS * arm_length {
            return Err(ConfigError::BadParameter {
                name: "geometry.positions",
                value: offset,
                reason: "the base must lie within 100 arm lengths of the origin (node coordinates are absolute: \
                         far out, their rounding outgrows the area constraint's tolerance)",
            });
        }
        let inertia = radius * radius * (g.masses[0] + g.masses[1]);
        let base = Base {
            mode: b.mode,
            center,
            radius,
            inertia,
            torque_coef: b.torque_coefficient,
            damping: b.angular_damping,
            wrap: b.wrap_angle,
        };
        let initial_angle = rad[1].atan2(rad[0]);

        if matches!(config.integrator, Integrator::ImplicitEuler | Integrator::AdaptiveEuler)
            != (pressure == Pressure::Constraint)
        {
            return Err(ConfigError::Unsupported(
                "the exact area constraint and the implicit Euler integrator go together: \
                 the constraint needs the integrator's projection, and the integrator has no \
                 other way to keep areas",
            ));
        }
        if config.integrator == Integrator::Ros2 && pressure == Pressure::Sqrt {
            return Err(ConfigError::Unsupported(
                "ROS2 needs a differentiable pressure law; the Java square-root law is \
                 infinitely stiff at ΔA = 0 (use RK4 or the linear penalty)",
            ));
        }

        let mass = g.masses.clone();
        let inv_mass = mass.iter().map(|m| 1.0 / m).collect();
        let initial = ArmState::new(g.positions.iter().map(|p| [p[0], p[1], 0.0, 0.0]).collect(), initial_angle, 0.0);
        let mut model = ArmModel {
            config,
            n,
            mass,
            inv_mass,
            weight,
            muscles,
            dampers,
            comps,
            base,
            pressure,
            drag,
            gravity,
            lambda_min,
            substeps,
            initial,
            stability_rate: 0.0,
        };
        let fastest;
        (model.stability_rate, fastest) = model.fastest_rate_estimate();
        // The adaptive integrator is paper-si's (no preset or task pairs it with another arm),
        // so the limit and its message are that arm's. Its steps adapt whatever dt is, so a
        // long dt thins only the checks; a fixed-step integrator's accuracy shows it.
        if model.config.integrator == Integrator::AdaptiveEuler {
            let limit = paper_si::DECISION_INTERVAL / paper_si::SUBSTEPS as f64;
            // Within rounding of the default, as dt = interval / k computes it.
            if model.config.dt > limit * (1.0 + 1e-9) {
                return Err(ConfigError::CheckIntervalTooLong { dt: model.config.dt, limit });
            }
        }
        if model.config.integrator == Integrator::Rk4 {
            let limit = RK4_STABILITY_RADIUS / model.stability_rate;
            if model.config.dt > limit {
                return Err(ConfigError::UnstableTimeStep {
                    dt: model.config.dt,
                    limit,
                    rate: model.stability_rate,
                    fastest,
                    integrator: "RK4",
                });
            }
        }
        Ok(model)
    }

    /// Conservative estimate of the largest eigenvalue magnitude of the linearised rest
    /// dynamics: per node (and for the base rod), Σ of incident damping norms / m plus
    /// √(Σ incident stiffness norms / m). The Java square-root pressure law has no finite
    /// stiffness at ΔA = 0 and is left out; the linear penalty is included. Also says what
    /// sets the rate: the base rod's motion or a node's.
    fn fastest_rate_estimate(&self) -> (f64, &'static str) {
        let nn = 2 * self.n + 2;
        let mut damp = vec![0.0; nn];
        let mut stiff = vec![0.0; nn];
        for m in &self.muscles {
            // Rest-state 1-D spring/damper across two nodes: eigenvalue 2k of [[k, −k], [−k, k]].
            let kmax = (m.k_act + m.k_pas) / m.l0;
            let c = -m.k_damp;
            for k in [m.n1, m.n2] {
                damp[k] += 2.0 * c;
                stiff[k] += 2.0 * kmax;
            }
        }
        if self.pressure == Pressure::Linear {
            let pos = |k: usize| self.config.geometry.positions[k];
            for c in &self.comps {
                let kappa = 2.0 * c.pressure_coef;
                for j in 0..4 {
                    let prev = pos(c.corners[(j + 3) % 4]);
                    let next = pos(c.corners[(j + 1) % 4]);
                    let g2 = 0.25 * ((next[0] - prev[0]).powi(2) + (next[1] - prev[1]).powi(2));
                    // κ·g·gᵀ summed over the compartment: bounded by κ·Σ|g|².
                    let total: f64 = (0..4)
                        .map(|jj| {
                            let p = pos(c.corners[(jj + 3) % 4]);
                            let q = pos(c.corners[(jj + 1) % 4]);
                            0.25 * ((q[0] - p[0]).powi(2) + (q[1] - p[1]).powi(2))
                        })
                        .sum();
                    stiff[c.corners[j]] += kappa * (g2 * total).sqrt();
                }
            }
        }
        let mut rate: f64 = 0.0;
        let first = if self.base.mode == BaseMode::Fixed { 2 } else { 0 };
        for k in first..nn {
            let r = damp[k] / self.mass[k] + (stiff[k] / self.mass[k]).sqrt();
            rate = rate.max(r);
        }
        let mut fastest = "the stiffness and damping of a node's muscles and pressure";
        if self.base.mode == BaseMode::Rotating {
            let msum = self.mass[0] + self.mass[1];
            let r = (damp[0] + damp[1] + self.base.damping / (self.base.radius * self.base.radius)) / msum
                + ((stiff[0] + stiff[1]) / msum).sqrt();
            if r > rate {
                rate = r;
                fastest = "the rotating base rod's angular damping and the muscles at the base";
            }
        }
        (rate, fastest)
    }

    /// The configuration this model was built from.
    pub fn config(&self) -> &ArmConfig {
        &self.config
    }

    /// Number of compartments N.
    pub fn compartments(&self) -> usize {
        self.n
    }

    /// Number of nodes 2N + 2.
    pub fn node_count(&self) -> usize {
        2 * self.n + 2
    }

    /// Length of an activation vector, 3N + 2.
    pub fn activation_len(&self) -> usize {
        3 * self.n + 2
    }

    /// Integrator substeps per decision interval (an exact integer).
    pub fn substeps_per_decision(&self) -> usize {
        self.substeps
    }

    /// Integrator time step.
    pub fn dt(&self) -> f64 {
        self.config.dt
    }

    /// Decision interval.
    pub fn decision_interval(&self) -> f64 {
        self.config.decision_interval
    }

    /// Estimated fastest eigenvalue magnitude of the rest dynamics (per unit time).
    pub fn stiffness_estimate(&self) -> f64 {
        self.stability_rate
    }

    /// Rest area A0 of compartment `i` (1..=N).
    pub fn rest_area(&self, i: usize) -> Option<f64> {
        self.comps.get(i.checked_sub(1)?).map(|c| c.rest_area)
    }

    /// Node masses, pair-major.
    pub fn masses(&self) -> &[f64] {
        &self.mass
    }

    /// Centre of the base rod (the base rotation axis).
    pub fn base_center(&self) -> [f64; 2] {
        self.base.center
    }

    /// Half-length of the base rod.
    pub fn base_radius(&self) -> f64 {
        self.base.radius
    }

    /// Rest length of the arm along its axis (distance from the base centre to the tip
    /// pair's midpoint at rest).
    pub fn rest_length(&self) -> f64 {
        let p = &self.config.geometry.positions;
        let k = p.len();
        let tip = [0.5 * (p[k - 2][0] + p[k - 1][0]), 0.5 * (p[k - 2][1] + p[k - 1][1])];
        dist(tip, self.base.center)
    }

    /// The preset's initial state: the rest geometry at zero velocity, θ = angle of u0 − l0.
    pub fn initial_state(&self) -> ArmState {
        self.initial.clone()
    }

    /// Checks that activations fit this arm.
    pub fn check_activations(&self, act: &Activations) -> Result<(), ActivationError> {
        if act.as_slice().len() != self.activation_len() {
            return Err(ActivationError::WrongLength { expected: self.activation_len(), got: act.as_slice().len() });
        }
        Ok(())
    }

    /// Checks that `state` can be integrated by this model: node count, finiteness, no
    /// inverted or twisted compartment, every compartment's area within the configured
    /// tolerance of its rest area (as every substep checks), and base nodes at centre ±
    /// r(cos θ, sin θ) for the state's base angle θ, with velocities ω × r (within
    /// 1e-9·(1 + r)); a fixed base also needs zero base-node velocities and ω = 0.
    pub fn check_state(&self, state: &ArmState) -> Result<(), StateError> {
        let nodes = state.nodes();
        if nodes.len() != self.node_count() {
            return Err(StateError::WrongLength { what: "nodes", expected: self.node_count(), got: nodes.len() });
        }
        const NAMES: [&str; 4] = ["x", "y", "vx", "vy"];
        for (k, node) in nodes.iter().enumerate() {
            for (c, &value) in node.iter().enumerate() {
                if !value.is_finite() {
                    return Err(StateError::NonFinite { what: format!("node {k} {}", NAMES[c]), value });
                }
            }
        }
        for (what, value) in [("base angle", state.base_angle()), ("base omega", state.base_omega())] {
            if !value.is_finite() {
                return Err(StateError::NonFinite { what: what.to_string(), value });
            }
        }
        for (i, c) in self.comps.iter().enumerate() {
            let p = |j: usize| {
                let n = nodes[c.corners[j]];
                [n[0], n[1]]
            };
            let area = signed_area(p(0), p(1), p(2), p(3));
            if !is_positive(area) {
                return Err(StateError::InvertedCompartment { compartment: i + 1, area, rest_area: c.rest_area });
            }
            if super::geometry::is_twisted(p(0), p(1), p(2), p(3)) {
                return Err(StateError::TwistedCompartment { compartment: i + 1 });
            }
            let error = (area / c.rest_area - 1.0).abs();
            if error > self.config.area_tolerance {
                return Err(StateError::AreaOutOfTolerance {
                    compartment: i + 1,
                    area,
                    rest_area: c.rest_area,
                    error,
                    tolerance: self.config.area_tolerance,
                });
            }
        }
        if self.base.mode == BaseMode::Fixed {
            for (k, node) in nodes.iter().take(2).enumerate() {
                if node[2] != 0.0 || node[3] != 0.0 {
                    return Err(StateError::MovingFixedBase { node: k });
                }
            }
            if state.base_omega() != 0.0 {
                return Err(StateError::SpinningFixedBase { omega: state.base_omega() });
            }
        }
        // Fixed or rotating, the base nodes sit on the base circle at the base angle: a fixed
        // base pins them where the state has them, so a state moved off the model's base would
        // be integrated as a valid one somewhere else.
        let expected = self.base_nodes(state.base_angle(), state.base_omega());
        let tol = 1e-9 * (1.0 + self.base.radius);
        let vtol = 1e-9 * (1.0 + self.base.radius * state.base_omega().abs());
        for k in 0..2 {
            let pm = (0..2).map(|c| (nodes[k][c] - expected[k][c]).abs()).fold(0.0, f64::max);
            let vm = (2..4).map(|c| (nodes[k][c] - expected[k][c]).abs()).fold(0.0, f64::max);
            if pm > tol || vm > vtol {
                return Err(StateError::InconsistentBase { node: k, mismatch: pm.max(vm) });
            }
        }
        Ok(())
    }

    /// Validates `state` and returns it with the base nodes made exactly consistent with the
    /// base angle (rotating base), ready to be stepped. Use it to set an arbitrary state.
    pub fn set_state(&self, state: &ArmState) -> Result<ArmState, StateError> {
        self.check_state(state)?;
        let mut s = state.clone();
        if self.base.mode == BaseMode::Rotating {
            let b = self.base_nodes(s.base_angle(), s.base_omega());
            s.nodes_mut()[0] = b[0];
            s.nodes_mut()[1] = b[1];
        }
        Ok(s)
    }

    /// Builds a state from a 4(2N + 2)-vector for this arm; with a rotating base the base
    /// angle is taken from the base pair, unwrapped to the branch nearest the initial angle.
    pub fn state_from_vector(&self, v: &[f64]) -> Result<ArmState, StateError> {
        if v.len() != 4 * self.node_count() {
            return Err(StateError::WrongLength {
                what: "vector entries",
                expected: 4 * self.node_count(),
                got: v.len(),
            });
        }
        let s = ArmState::from_vector(v)?;
        let s = match self.base.mode {
            BaseMode::Fixed => ArmState::new(s.nodes().to_vec(), s.base_angle(), 0.0),
            BaseMode::Rotating => {
                let mut a = s.base_angle();
                let a0 = self.initial.base_angle();
                while a - a0 > PI {
                    a -= 2.0 * PI;
                }
                while a - a0 < -PI {
                    a += 2.0 * PI;
                }
                ArmState::new(s.nodes().to_vec(), a, s.base_omega())
            }
        };
        self.check_state(&s)?;
        Ok(s)
    }

    /// Base node states [x, y, vx, vy] for (θ, ω), computed exactly as Java's
    /// `ArmBase.assumeTimeAndState`: r = polar(radius, θ), u0 = c + r, l0 = c − r,
    /// v_u0 = rot90(r)·ω, v_l0 = rot270(r)·ω.
    pub(crate) fn base_nodes(&self, theta: f64, omega: f64) -> [[f64; 4]; 2] {
        let c = self.base.center;
        let (sin, cos) = theta.sin_cos();
        let (rx, ry) = (self.base.radius * cos, self.base.radius * sin);
        [[c[0] + rx, c[1] + ry, -ry * omega, rx * omega], [c[0] - rx, c[1] - ry, ry * omega, -rx * omega]]
    }
}

/// `x > 0`, false for NaN: a signed area that is zero, negative or NaN means inversion.
#[inline]
pub(crate) fn is_positive(x: f64) -> bool {
    x > 0.0
}
