//! Parameters of the arm model: the two presets and the builders that adjust them.
//!
//! Everything the simulator needs is in [`ArmConfig`]; [`ArmModel::new`](super::ArmModel::new)
//! validates it and precomputes the per-muscle and per-compartment constants.

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

/// Which published model a configuration reproduces.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Preset {
    /// The RL-Competition 2008 Java simulator: its 10-compartment `ArmSpec`, `ConstantSet`
    /// defaults, square-root pressure law, axial drag on distal nodes, RK4 with dt = 0.2 and
    /// 5-time-unit decisions. Dimensionless units.
    RlCompetition,
    /// SI units after Yekutieli et al. 2005 with the paper's linear muscle law: a 0.24 m arm,
    /// water densities and drag coefficients, 0.4 s decisions, a linearly implicit integrator.
    PaperSi,
}

impl Preset {
    /// The command-line name (`rl-competition`, `paper-si`).
    pub fn name(self) -> &'static str {
        match self {
            Preset::RlCompetition => "rl-competition",
            Preset::PaperSi => "paper-si",
        }
    }
}

impl fmt::Display for Preset {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Preset {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "rl-competition" => Ok(Preset::RlCompetition),
            "paper-si" => Ok(Preset::PaperSi),
            other => Err(format!("unknown preset `{other}` (expected `rl-competition` or `paper-si`)")),
        }
    }
}

/// How the base pair (u0, l0) moves.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum BaseMode {
    /// Pair 0 is pinned where the state puts it; its velocities must be zero and the torque
    /// activations have no effect (the paper's experiments 1 and 2).
    Fixed,
    /// Pair 0 is a rigid rod rotating about its fixed midpoint, driven by the torque actions and
    /// the torque of the node forces on u0 and l0 (the Java base; the paper's experiments 3–4).
    Rotating,
}

/// The task-file spelling (`fixed`, `rotating`).
impl std::fmt::Display for BaseMode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            BaseMode::Fixed => "fixed",
            BaseMode::Rotating => "rotating",
        })
    }
}

impl FromStr for BaseMode {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "fixed" => Ok(BaseMode::Fixed),
            "rotating" => Ok(BaseMode::Rotating),
            other => Err(format!("unknown base mode `{other}` (expected `fixed` or `rotating`)")),
        }
    }
}

/// Time integrator.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Integrator {
    /// Classical explicit Runge–Kutta 4, forces evaluated afresh at every stage (as in Java).
    Rk4,
    /// The 2-stage L-stable linearly implicit Rosenbrock (W-)method ROS2 of Verwer et al. 1999,
    /// γ = 1 + 1/√2, on the velocity-reduced banded system.
    Ros2,
    /// Linearly implicit (Rosenbrock–)Euler on the velocity-reduced banded system, with the
    /// constant-area constraint enforced exactly: a velocity-level Lagrange step through the
    /// implicit iteration matrix, then a Gauss–Newton projection of the positions onto the
    /// rest areas. L-stable, first order; needs [`PressureLaw::Constraint`].
    ImplicitEuler,
    /// [`Integrator::ImplicitEuler`] with step doubling inside every substep: one step of h
    /// and two of h/2 estimate the local error, the accepted state is their Richardson
    /// extrapolation (second order) projected back onto the rest areas, and h adapts so
    /// that the estimate stays under [`ArmConfig::step_tolerance`]. Short steps where the
    /// arm moves fast (the first milliseconds after an activation change), long ones where it
    /// does not; needs [`PressureLaw::Constraint`].
    AdaptiveEuler,
}

impl Integrator {
    /// Human-readable name.
    pub fn name(self) -> &'static str {
        match self {
            Integrator::Rk4 => "RK4",
            Integrator::Ros2 => "ROS2",
            Integrator::ImplicitEuler => "implicit Euler",
            Integrator::AdaptiveEuler => "adaptive extrapolated implicit Euler",
        }
    }
}

/// How muscle strength constants follow from the geometry.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum MuscleStrength {
    /// Java `MuscleInfluence`: constant = coefficient × G with G = ½w²/L0 for longitudinal
    /// muscles (w = rest width of the compartment's distal transverse edge) and G = W0 (the
    /// muscle's own rest length) for transverse muscles. Tension = (Kact·a + Kpas)(λ − λmin)
    /// + Kdamp·(v1 − v2)·ê with Kdamp = damping × G and `damping` negative (−c).
    JavaGeometric {
        /// `muscleActive` kA.
        active: f64,
        /// `musclePassive` kP.
        passive: f64,
        /// `muscleDamping` (stored negative, as in Java).
        damping: f64,
    },
    /// The paper's linear law in SI: F = z·[(Tp + Ta·a)(ℓ − ℓrest) + α0·dℓ/dt] with
    /// z = cross-section / rest length; cross-sections w̄²/2 (longitudinal, w̄ = the segment's
    /// mean depth) and ℓ_seg·w_i (transverse muscle i).
    CrossSection {
        /// Active stress per unit strain Ta (N/m²).
        active_stress: f64,
        /// Passive stress per unit strain Tp (N/m²).
        passive_stress: f64,
        /// Damping coefficient α0 (N·s/m²).
        damping: f64,
    },
}

/// Muscle law parameters shared by all 3N muscles.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MuscleParams {
    /// Strength rule and constants.
    pub strength: MuscleStrength,
    /// Rest length over initial length λmin = ℓrest/L0; the spring part is zero below it.
    pub lambda_min: f64,
    /// Viscous resistance of each compartment's tissue to shear, as a dashpot (no spring) on
    /// both diagonals with the damping of the compartment's longitudinal muscle times this
    /// ratio. 0 (Java): the compartment is a four-bar linkage whose shear is resisted only at
    /// second order. See the `paper-si` notes for why the SI arm needs it.
    #[serde(default)]
    pub shear_damping_ratio: f64,
}

/// Force that keeps each compartment's area constant.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum PressureLaw {
    /// Java: p = sgn(A)·sgn(|A| − |A0|)·√(Pc·||A| − |A0||), corner force p·rot⁻(next − prev)
    /// (= −2p ∂A/∂x_k). Infinitely stiff at ΔA = 0, hence explicit RK4 only.
    JavaSqrt {
        /// `pressure` constant Pc.
        coefficient: f64,
    },
    /// Exact constant area (the muscular hydrostat's incompressibility): the pressure is the
    /// Lagrange multiplier of A = A0, computed by [`Integrator::ImplicitEuler`]; no stiffness.
    Constraint,
    /// Linear penalty: 3-D pressure p = B·(A − A0)/A0 acting on the compartment's depth,
    /// corner force −p·depth·∂A/∂x_k; potential ½·B·depth·(A − A0)²/A0.
    LinearPenalty {
        /// Bulk-modulus-like penalty B (N/m² in SI).
        bulk_modulus: f64,
    },
}

/// Fluid drag.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum DragModel {
    /// No drag.
    None,
    /// Java `AxialFrictionInfluence`: on distal nodes u_i, l_i (i ≥ 1) only, axis along the
    /// node's proximal longitudinal edge, F = −fT|v_t|v_t − fP|v_⊥|v_⊥.
    JavaAxial {
        /// `frictionTangential` fT.
        tangential: f64,
        /// `frictionPerpendicular` fP.
        perpendicular: f64,
    },
    /// Per-segment quadratic drag (Y05): axis = mean longitudinal edge direction, centroid
    /// velocity v̄, F = −½ρ·C_tan·S_surf·|v̄_a|v̄_a − ½ρ·C_per·S_proj·|v̄_p|v̄_p, a quarter on each
    /// corner; S_proj = axial length × depth, S_surf = 2·A + 2·depth × axial length.
    Segment {
        /// Fluid density ρ (kg/m³).
        fluid_density: f64,
        /// Tangential coefficient C_tan.
        tangential: f64,
        /// Perpendicular coefficient C_per.
        perpendicular: f64,
    },
}

/// Gravity and buoyancy.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum GravityModel {
    /// Java: (0, −g·m) on every node plus (0, +g·m) on every node strictly below the surface.
    JavaSurface {
        /// Gravity g.
        g: f64,
        /// `surfaceLevel`.
        surface_level: f64,
    },
    /// Net weight of an immersed body: (0, −g·m·(1 − ρ_fluid/ρ_arm)) on every node.
    NetWeight {
        /// Gravity g (m/s²), 0 or 9.8 in the paper.
        g: f64,
        /// Arm density ρ_arm (kg/m³).
        arm_density: f64,
        /// Fluid density ρ_fluid (kg/m³).
        fluid_density: f64,
    },
}

impl GravityModel {
    /// The gravity constant g.
    pub fn g(&self) -> f64 {
        match *self {
            GravityModel::JavaSurface { g, .. } | GravityModel::NetWeight { g, .. } => g,
        }
    }
}

/// Definition of the muscle energy reported per decision interval.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum EnergyModel {
    /// E = Σ_muscles ∫ max(0, −F_act·dℓ/dt) dt: the positive mechanical work done by the
    /// active part F_act = (kmax − k0)·a·(ℓ − ℓrest)₊ of each muscle's tension (default).
    PositiveActiveWork,
    /// E = Σ_muscles ∫ |F_act·dℓ/dt| dt: active work done plus work absorbed.
    AbsoluteActiveWork,
}

/// Base parameters.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct BaseParams {
    /// Fixed or rotating.
    pub mode: BaseMode,
    /// Torque per unit of (a_ccw − a_cw).
    pub torque_coefficient: f64,
    /// Viscous resistance b of the base rotation (torque −b·ω); 0 in Java.
    pub angular_damping: f64,
    /// Wrap the base angle into [−π, π] at the start of every decision interval, as Java's
    /// `ArmBase.getCurrentODEState` does (the reported angle is the raw integrated value).
    pub wrap_angle: bool,
}

/// Rest geometry and masses, node tables in pair-major order (u0, l0, u1, l1, …).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Geometry {
    /// Rest (initial) node positions, 2N + 2 entries.
    pub positions: Vec<[f64; 2]>,
    /// Node masses, 2N + 2 entries.
    pub masses: Vec<f64>,
    /// Out-of-plane depth at each node pair, N + 1 entries (used by the SI laws only).
    pub depths: Vec<f64>,
}

impl Geometry {
    /// Number of compartments N implied by the node table.
    pub fn compartments(&self) -> usize {
        (self.positions.len() / 2).saturating_sub(1)
    }
}

/// Geometry parameters of the `paper-si` arm.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PaperSiGeometry {
    /// Number of compartments N.
    pub compartments: usize,
    /// Rest length (m).
    pub length: f64,
    /// Width (= depth) at the base (m).
    pub base_width: f64,
    /// Width (= depth) at the tip (m).
    pub tip_width: f64,
    /// Arm tissue density (kg/m³).
    pub arm_density: f64,
}

impl Default for PaperSiGeometry {
    fn default() -> Self {
        PaperSiGeometry {
            compartments: 10,
            length: 0.24,
            base_width: 0.015,
            tip_width: paper_si::TIP_WIDTH,
            arm_density: paper_si::ARM_DENSITY,
        }
    }
}

/// Complete, validated-on-use configuration of an arm model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ArmConfig {
    /// Which preset this configuration started from (a label; the fields below rule).
    pub preset: Preset,
    /// Rest geometry and masses.
    pub geometry: Geometry,
    /// Muscle law.
    pub muscles: MuscleParams,
    /// Area-keeping force.
    pub pressure: PressureLaw,
    /// Fluid drag.
    pub drag: DragModel,
    /// Gravity and buoyancy.
    pub gravity: GravityModel,
    /// Base.
    pub base: BaseParams,
    /// Time integrator.
    pub integrator: Integrator,
    /// Integrator time step: the substep at whose end failure, areas and contacts are
    /// checked (for [`Integrator::AdaptiveEuler`] also the longest step it takes).
    pub dt: f64,
    /// [`Integrator::AdaptiveEuler`]: the largest accepted local error estimate, the largest
    /// change of any coordinate (m; the base angle weighted by the arm's rest length) between
    /// one step of h and two of h/2. Ignored by the fixed-step integrators.
    #[serde(default = "default_step_tolerance")]
    pub step_tolerance: f64,
    /// Duration of one decision interval (activations held constant).
    pub decision_interval: f64,
    /// Largest admissible |A/A0 − 1| at any substep before stepping fails, and in any state
    /// given to the model ([`ArmModel::check_state`](super::ArmModel::check_state)).
    pub area_tolerance: f64,
    /// How the reported muscle energy is defined.
    pub energy_model: EnergyModel,
}

fn default_step_tolerance() -> f64 {
    paper_si::STEP_TOLERANCE
}

/// Constants of the `rl-competition` preset (Java `ConstantSet` defaults and `ArmSpec`).
pub mod rl_competition {
    /// `ArmSpec` node-pair x coordinates (literal doubles from the Java source).
    pub const PAIR_X: [f64; 11] = [
        0.0019745749999999923,
        0.899289575,
        1.7966045750000001,
        2.693919575,
        3.5912345749999997,
        4.488549575,
        5.385864575,
        6.283179575,
        7.180494575,
        8.077809575,
        8.975124575,
    ];
    /// `ArmSpec` half-widths (upper y = +h, lower y = −h).
    pub const PAIR_HALF_WIDTH: [f64; 11] = [
        0.4302831250000001,
        0.42410127500000017,
        0.41791942500000023,
        0.4117375750000003,
        0.4055557249999999,
        0.399373875,
        0.39319202500000006,
        0.3870101750000001,
        0.3808283250000002,
        0.37464647500000026,
        0.3684646249999999,
    ];
    /// `ArmSpec` masses (both nodes of a pair).
    pub const PAIR_MASS: [f64; 11] = [
        0.675233311763865,
        0.675233311763865,
        0.6689518869502691,
        0.6627037820540759,
        0.656489948437103,
        0.6503113685034645,
        0.6441690566663911,
        0.6380640603292209,
        0.631997460878506,
        0.625970374686908,
        0.6199839541231545,
    ];
    /// `frictionTangential`.
    pub const FRICTION_TANGENTIAL: f64 = 0.4;
    /// `frictionPerpendicular`.
    pub const FRICTION_PERPENDICULAR: f64 = 1.0;
    /// `pressure`.
    pub const PRESSURE: f64 = 10.0;
    /// `gravity`.
    pub const GRAVITY: f64 = 0.01;
    /// `surfaceLevel`.
    pub const SURFACE_LEVEL: f64 = 5.0;
    /// `muscleActive`.
    pub const MUSCLE_ACTIVE: f64 = 0.1;
    /// `musclePassive`.
    pub const MUSCLE_PASSIVE: f64 = 0.04;
    /// `muscleNormalizedMinLength`.
    pub const MUSCLE_MIN_LENGTH: f64 = 0.1;
    /// `muscleDamping` (negative, as stored in Java).
    pub const MUSCLE_DAMPING: f64 = -1.0;
    /// `torqueCoefficient`.
    pub const TORQUE_COEFFICIENT: f64 = 0.025;
    /// RK4 step of `Octopus.env_step`.
    pub const DT: f64 = 0.2;
    /// Env step duration of `Octopus.env_step`.
    pub const DECISION_INTERVAL: f64 = 5.0;
    /// Default area tolerance: Java at dt = 0.2 keeps area errors at the percent level.
    pub const AREA_TOLERANCE: f64 = 0.05;
}

/// Constants of the `paper-si` preset (Y05 values via the spec; see the module docs).
pub mod paper_si {
    /// Default tip width (m): a 5:1 taper (15 → 3 mm). Y05's 15 → 1 mm was drawn over 20
    /// segments; over the paper's 10 it gives a 24 mm × 1.7 mm tip segment (aspect ≈ 14) and
    /// tip nodes 4× lighter, and measured area errors under full dorsal activation 5× larger
    /// (5e-4 vs 1e-4). `PaperSiGeometry::tip_width` restores 1 mm when wanted.
    pub const TIP_WIDTH: f64 = 0.003;
    /// Arm density ρ_arm (kg/m³).
    pub const ARM_DENSITY: f64 = 1042.0;
    /// Sea-water density ρ_sea (kg/m³).
    pub const SEA_DENSITY: f64 = 1022.0;
    /// Perpendicular drag coefficient C_per.
    pub const C_PERPENDICULAR: f64 = 1.013;
    /// Tangential drag coefficient C_tan.
    pub const C_TANGENTIAL: f64 = 0.0256;
    /// Active stress per unit strain Ta (N/m²): Y05's σmax = 8e4 N/m² reached at ℓ = L0 when
    /// ℓrest = 0.4·L0 (8e4 / 0.6 ≈ 1.33e5).
    pub const ACTIVE_STRESS: f64 = 1.32e5;
    /// Passive stress per unit strain Tp (N/m²).
    pub const PASSIVE_STRESS: f64 = 2.0e3;
    /// Damping α0 (N·s/m²): the slope of Y05's force–velocity curve at full activation,
    /// σmax/(v_max/ℓ_m) = 8e4 / 10 s⁻¹ (the transcribed 9 N·s/m² makes contractions
    /// ~1000× faster than Y05's v_max allows; see the README notes).
    pub const DAMPING: f64 = 8.0e3;
    /// ℓrest / L0.
    pub const LAMBDA_MIN: f64 = 0.4;
    /// Tissue shear dashpots: none (Y05, Java and the paper have no diagonal elements). The
    /// option exists for experiments; it did not improve convergence.
    pub const SHEAR_DAMPING_RATIO: f64 = 0.0;
    /// Area penalty B (N/m²) for the optional
    /// [`PressureLaw::LinearPenalty`](super::PressureLaw::LinearPenalty) with ROS2 (the
    /// default is the exact constraint).
    pub const BULK_MODULUS: f64 = 1.0e9;
    /// Base torque per unit (a_ccw − a_cw) (N·m), with [`ANGULAR_DAMPING`]: a terminal base
    /// speed τ/b = 2 rad/s, about 0.8 rad per 0.4 s decision before the arm's own reaction
    /// torque. The muscles of compartment 1 pull with up to ≈ 8 N about 7.5 mm from the
    /// pivot (≈ 0.06 N·m), so a weaker base (the earlier 2e-3 N·m with b = 1e-3) was spun
    /// by the arm's own bending rather than by the torque actions.
    pub const TORQUE_COEFFICIENT: f64 = 2.0e-2;
    /// Base rotational damping b (N·m·s): the Technion simulator's `slow_base`, value unknown;
    /// chosen with the torque above so that the base answers the torque actions and resists
    /// being back-driven by the muscles.
    pub const ANGULAR_DAMPING: f64 = 1.0e-2;
    /// Decision interval (s).
    pub const DECISION_INTERVAL: f64 = 0.4;
    /// Default substeps per decision: dt = 2.5 ms, the interval of the failure, area and
    /// contact checks (the tip moves at most ≈ 1.2 cm in one) and the longest adaptive step.
    pub const SUBSTEPS: usize = 160;
    /// Default local error tolerance of the adaptive integrator (m): 10 µm per step.
    /// Full-activation reversals reach tip speeds of 4–5 m/s with distal segments turning at
    /// ≈ 100 rad/s, so steps shrink to tens of µs after an activation change and grow to the
    /// full 2.5 ms as the arm settles. Over a demanding 4 s sequence the tip stays within
    /// 0.34 % of the arm length (both bases) of a fixed-step implicit Euler with 25,600
    /// substeps a decision, and a 4× tighter tolerance with half the substep moves it by
    /// 0.27 % / 0.32 % (`tests/sim_convergence.rs`); the fixed-step implicit Euler with 3,200
    /// substeps a decision is 0.45 % from that reference and 3.6× slower.
    pub const STEP_TOLERANCE: f64 = 1e-5;
    /// Default area tolerance.
    pub const AREA_TOLERANCE: f64 = 0.01;
}

impl ArmConfig {
    /// The configuration of `preset` with the given base mode and the preset's default gravity
    /// (0.01 with buoyancy below y = 5 for `rl-competition`; 0 for `paper-si`, whose experiments
    /// use 0 or 9.8 — set it with [`ArmConfig::with_gravity`]).
    pub fn preset(preset: Preset, base: BaseMode) -> ArmConfig {
        match preset {
            Preset::RlCompetition => Self::rl_competition(base),
            Preset::PaperSi => Self::paper_si(PaperSiGeometry::default(), base),
        }
    }

    fn rl_competition(base: BaseMode) -> ArmConfig {
        use rl_competition as c;
        let mut positions = Vec::with_capacity(22);
        let mut masses = Vec::with_capacity(22);
        let mut depths = Vec::with_capacity(11);
        for i in 0..11 {
            positions.push([c::PAIR_X[i], c::PAIR_HALF_WIDTH[i]]);
            positions.push([c::PAIR_X[i], -c::PAIR_HALF_WIDTH[i]]);
            masses.push(c::PAIR_MASS[i]);
            masses.push(c::PAIR_MASS[i]);
            depths.push(2.0 * c::PAIR_HALF_WIDTH[i]);
        }
        ArmConfig {
            preset: Preset::RlCompetition,
            geometry: Geometry { positions, masses, depths },
            muscles: MuscleParams {
                strength: MuscleStrength::JavaGeometric {
                    active: c::MUSCLE_ACTIVE,
                    passive: c::MUSCLE_PASSIVE,
                    damping: c::MUSCLE_DAMPING,
                },
                lambda_min: c::MUSCLE_MIN_LENGTH,
                shear_damping_ratio: 0.0,
            },
            pressure: PressureLaw::JavaSqrt { coefficient: c::PRESSURE },
            drag: DragModel::JavaAxial { tangential: c::FRICTION_TANGENTIAL, perpendicular: c::FRICTION_PERPENDICULAR },
            gravity: GravityModel::JavaSurface { g: c::GRAVITY, surface_level: c::SURFACE_LEVEL },
            base: BaseParams {
                mode: base,
                torque_coefficient: c::TORQUE_COEFFICIENT,
                angular_damping: 0.0,
                wrap_angle: true,
            },
            integrator: Integrator::Rk4,
            dt: c::DT,
            step_tolerance: paper_si::STEP_TOLERANCE,
            decision_interval: c::DECISION_INTERVAL,
            area_tolerance: c::AREA_TOLERANCE,
            energy_model: EnergyModel::PositiveActiveWork,
        }
    }

    /// The `paper-si` configuration for a custom geometry (compartment count, length, taper).
    pub fn paper_si(geom: PaperSiGeometry, base: BaseMode) -> ArmConfig {
        use paper_si as c;
        let n = geom.compartments;
        let seg = if n > 0 { geom.length / n as f64 } else { 0.0 };
        let width = |i: usize| {
            if n == 0 {
                geom.base_width
            } else {
                geom.base_width + (geom.tip_width - geom.base_width) * i as f64 / n as f64
            }
        };
        // Square-frustum volume of each segment; each corner node carries a quarter of the
        // volume of every segment it touches (Y05; the paper's footnote 1).
        let volume = |i: usize| {
            let (a, b) = (width(i - 1), width(i));
            seg / 3.0 * (a * a + a * b + b * b)
        };
        let mut positions = Vec::with_capacity(2 * n + 2);
        let mut masses = Vec::with_capacity(2 * n + 2);
        let mut depths = Vec::with_capacity(n + 1);
        for i in 0..=n {
            let w = width(i);
            positions.push([seg * i as f64, 0.5 * w]);
            positions.push([seg * i as f64, -0.5 * w]);
            let mut v = 0.0;
            if i >= 1 {
                v += volume(i);
            }
            if i < n {
                v += volume(i + 1);
            }
            let m = geom.arm_density * 0.25 * v;
            masses.push(m);
            masses.push(m);
            depths.push(w);
        }
        ArmConfig {
            preset: Preset::PaperSi,
            geometry: Geometry { positions, masses, depths },
            muscles: MuscleParams {
                strength: MuscleStrength::CrossSection {
                    active_stress: c::ACTIVE_STRESS,
                    passive_stress: c::PASSIVE_STRESS,
                    damping: c::DAMPING,
                },
                lambda_min: c::LAMBDA_MIN,
                shear_damping_ratio: c::SHEAR_DAMPING_RATIO,
            },
            pressure: PressureLaw::Constraint,
            drag: DragModel::Segment {
                fluid_density: c::SEA_DENSITY,
                tangential: c::C_TANGENTIAL,
                perpendicular: c::C_PERPENDICULAR,
            },
            gravity: GravityModel::NetWeight { g: 0.0, arm_density: geom.arm_density, fluid_density: c::SEA_DENSITY },
            base: BaseParams {
                mode: base,
                torque_coefficient: c::TORQUE_COEFFICIENT,
                angular_damping: c::ANGULAR_DAMPING,
                wrap_angle: false,
            },
            integrator: Integrator::AdaptiveEuler,
            dt: c::DECISION_INTERVAL / c::SUBSTEPS as f64,
            step_tolerance: c::STEP_TOLERANCE,
            decision_interval: c::DECISION_INTERVAL,
            area_tolerance: c::AREA_TOLERANCE,
            energy_model: EnergyModel::PositiveActiveWork,
        }
    }

    /// Number of compartments N.
    pub fn compartments(&self) -> usize {
        self.geometry.compartments()
    }

    /// Sets the gravity constant g, keeping the gravity model (Java surface or net weight).
    pub fn with_gravity(mut self, g: f64) -> Self {
        match &mut self.gravity {
            GravityModel::JavaSurface { g: gg, .. } | GravityModel::NetWeight { g: gg, .. } => *gg = g,
        }
        self
    }

    /// Sets the water surface height of the Java surface model (rl-competition's
    /// `surfaceLevel`); false, changing nothing, for a gravity model without a surface
    /// (paper-si's net weight).
    pub fn set_surface_level(&mut self, level: f64) -> bool {
        match &mut self.gravity {
            GravityModel::JavaSurface { surface_level, .. } => *surface_level = level,
            GravityModel::NetWeight { .. } => return false,
        }
        true
    }

    /// Sets the base mode.
    pub fn with_base_mode(mut self, mode: BaseMode) -> Self {
        self.base.mode = mode;
        self
    }

    /// Sets the integrator time step (must divide the decision interval).
    pub fn with_dt(mut self, dt: f64) -> Self {
        self.dt = dt;
        self
    }

    /// Sets the time step to `decision_interval / substeps`.
    pub fn with_substeps(mut self, substeps: usize) -> Self {
        self.dt = self.decision_interval / substeps as f64;
        self
    }

    /// Sets the decision interval (keeps dt; it must still divide the interval).
    pub fn with_decision_interval(mut self, interval: f64) -> Self {
        self.decision_interval = interval;
        self
    }

    /// Sets the local error tolerance of [`Integrator::AdaptiveEuler`] (m).
    pub fn with_step_tolerance(mut self, tolerance: f64) -> Self {
        self.step_tolerance = tolerance;
        self
    }

    /// Sets the integrator.
    pub fn with_integrator(mut self, integrator: Integrator) -> Self {
        self.integrator = integrator;
        self
    }

    /// Sets the energy definition.
    pub fn with_energy_model(mut self, model: EnergyModel) -> Self {
        self.energy_model = model;
        self
    }

    /// Sets the area tolerance.
    pub fn with_area_tolerance(mut self, tolerance: f64) -> Self {
        self.area_tolerance = tolerance;
        self
    }

    /// Sets the base torque coefficient and rotational damping.
    pub fn with_base_torque(mut self, torque_coefficient: f64, angular_damping: f64) -> Self {
        self.base.torque_coefficient = torque_coefficient;
        self.base.angular_damping = angular_damping;
        self
    }
}
