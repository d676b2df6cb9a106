//! Typed errors of the arm simulator: configuration, activations, states and stepping.
//!
//! Nothing in the simulator panics on bad input; every failure is one of these enums,
//! each with a `Display` that names the offending compartment, node, index or substep.

use thiserror::Error;

/// An [`ArmConfig`](super::ArmConfig) that cannot be turned into a model.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum ConfigError {
    /// N = 0: the arm needs at least one compartment.
    #[error("the arm needs at least one compartment (N = 0)")]
    NoCompartments,
    /// A per-node or per-pair table has the wrong number of entries.
    #[error("{what} has {got} entries, expected {expected}")]
    WrongLength {
        /// Which table.
        what: &'static str,
        /// Entries required for this N.
        expected: usize,
        /// Entries given.
        got: usize,
    },
    /// A node mass is zero, negative or not finite.
    #[error("node {node} has invalid mass {mass:?} (must be positive and finite)")]
    BadMass {
        /// Pair-major node index.
        node: usize,
        /// The offending mass.
        mass: f64,
    },
    /// A scalar parameter is outside its admissible range.
    #[error("parameter `{name}` = {value:?} is invalid: {reason}")]
    BadParameter {
        /// Parameter name as in [`ArmConfig`](super::ArmConfig).
        name: &'static str,
        /// The offending value.
        value: f64,
        /// What is required.
        reason: &'static str,
    },
    /// The decision interval is not an integer number of time steps (within 1e-9 relative).
    #[error(
        "decision interval {interval:?} is not an integer number of time steps dt = {dt:?} \
         (ratio {ratio:?}); choose dt = interval / k"
    )]
    NonIntegerSubsteps {
        /// Decision interval.
        interval: f64,
        /// Time step.
        dt: f64,
        /// interval / dt.
        ratio: f64,
    },
    /// The adaptive integrator's dt, the interval of the contact, area and failure checks,
    /// is longer than the checks allow: its steps adapt and its trajectory hardly changes,
    /// so only the checks would silently thin out.
    #[error(
        "dt = {dt:?} is longer than {limit:?}, the longest interval between the contact, area and failure \
         checks of the adaptive integrator (at up to ≈ 5 m/s the tip moves ≈ 1.2 cm in it, less than a goal's \
         diameter; a longer one lets the arm pass through a goal or obstacle unseen); lower dt"
    )]
    CheckIntervalTooLong {
        /// Requested time step.
        dt: f64,
        /// The longest allowed ([`paper_si`](super::config::paper_si)'s default).
        limit: f64,
    },
    /// The linear stability estimate says the explicit integrator is unstable at this dt.
    #[error(
        "dt = {dt:?} exceeds the estimated stability limit {limit:.3e} of {integrator} for this arm \
         (fastest mode rate {rate:.3e} per time unit, set by {fastest}); lower dt, or that stiffness \
         or damping"
    )]
    UnstableTimeStep {
        /// Requested time step.
        dt: f64,
        /// Estimated largest stable time step.
        limit: f64,
        /// Estimated fastest eigenvalue magnitude.
        rate: f64,
        /// What sets that rate.
        fastest: &'static str,
        /// Integrator name.
        integrator: &'static str,
    },
    /// A rest compartment has zero or negative signed area (nodes out of order or collapsed).
    #[error("compartment {compartment} of the rest geometry has non-positive signed area {area:?}")]
    DegenerateGeometry {
        /// Compartment index, 1..=N.
        compartment: usize,
        /// Its signed area.
        area: f64,
    },
    /// A combination of options that the simulator does not support.
    #[error("unsupported configuration: {0}")]
    Unsupported(&'static str),
}

/// An activation vector that is not valid for the arm.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum ActivationError {
    /// The vector does not have 3N + 2 entries.
    #[error("activation vector has {got} entries, expected {expected} (= 3N + 2)")]
    WrongLength {
        /// 3N + 2.
        expected: usize,
        /// Entries given.
        got: usize,
    },
    /// An entry is NaN or outside [0, 1]; values are never clipped.
    #[error("activation {index} = {value:?} is outside [0, 1]")]
    OutOfRange {
        /// Index into the vector.
        index: usize,
        /// The offending value (may be NaN).
        value: f64,
    },
    /// [`Activations::named`](super::Activations::named) got a name it does not know.
    #[error("unknown action name `{name}`; known: {known}")]
    UnknownName {
        /// The name asked for.
        name: String,
        /// Comma-separated list of known names.
        known: String,
    },
}

/// An [`ArmState`](super::ArmState) that the model refuses to integrate.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum StateError {
    /// Wrong number of nodes (or vector entries) for this arm.
    #[error("state has {got} {what}, expected {expected}")]
    WrongLength {
        /// "nodes" or "vector entries".
        what: &'static str,
        /// Required count.
        expected: usize,
        /// Given count.
        got: usize,
    },
    /// A coordinate, velocity, the base angle or the base angular velocity is NaN or infinite.
    #[error("state value {what} is not finite ({value:?})")]
    NonFinite {
        /// Which value, e.g. "node 7 vy" or "base angle".
        what: String,
        /// The offending value.
        value: f64,
    },
    /// A compartment's signed area has the opposite sign of its rest area (or is zero).
    #[error("compartment {compartment} is inverted (signed area {area:?}, rest area {rest_area:?})")]
    InvertedCompartment {
        /// Compartment index, 1..=N.
        compartment: usize,
        /// Current signed area.
        area: f64,
        /// Rest area.
        rest_area: f64,
    },
    /// A compartment's area is further from its rest area than the arm's
    /// [`ArmConfig::area_tolerance`](super::ArmConfig::area_tolerance), which every substep
    /// holds: no run of the arm reaches such a state. Stepped, it would fail (the penalty
    /// arm), or its nodes would first be moved back onto the rest areas (paper-si's exact
    /// area constraint), so that the step would start from another state than the one given.
    #[error(
        "compartment {compartment} has area {area:?}, {error:.3e} of its rest area {rest_area:?} away; \
         every state of this arm keeps its compartments within {tolerance:e} of theirs"
    )]
    AreaOutOfTolerance {
        /// Compartment index, 1..=N.
        compartment: usize,
        /// Current signed area.
        area: f64,
        /// Rest area.
        rest_area: f64,
        /// |area / rest area − 1|.
        error: f64,
        /// The largest allowed.
        tolerance: f64,
    },
    /// A compartment's outline crosses itself (a "bow-tie"): opposite edges intersect. Its
    /// signed area can still be positive, so the sign test alone would miss it.
    #[error("compartment {compartment} is twisted (two of its edges cross)")]
    TwistedCompartment {
        /// Compartment index, 1..=N.
        compartment: usize,
    },
    /// A base node is not where the base angle puts it on the model's base circle (or, with a
    /// rotating base, does not move as the angular velocity says).
    #[error("base node {node} is off the model's base at the state's base angle/angular velocity by {mismatch:.3e}")]
    InconsistentBase {
        /// 0 (dorsal) or 1 (ventral).
        node: usize,
        /// Largest coordinate mismatch.
        mismatch: f64,
    },
    /// With a fixed base, a base node has a non-zero velocity.
    #[error("the base is fixed but base node {node} has non-zero velocity")]
    MovingFixedBase {
        /// 0 or 1.
        node: usize,
    },
    /// With a fixed base, the base angular velocity is not zero.
    #[error("the base is fixed but its angular velocity is {omega:?}")]
    SpinningFixedBase {
        /// The base angular velocity found.
        omega: f64,
    },
}

/// A failure during [`ArmModel::step`](super::ArmModel::step). Never silent, never a panic.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum SimError {
    /// The input state is invalid.
    #[error("invalid input state: {0}")]
    State(#[from] StateError),
    /// The activation vector is invalid.
    #[error("invalid activations: {0}")]
    Activation(#[from] ActivationError),
    /// A stop condition names a circle that was not passed in.
    #[error("stop condition refers to circle {index}, but only {count} circles were given")]
    NoSuchCircle {
        /// Requested index.
        index: usize,
        /// Circles given.
        count: usize,
    },
    /// NaN or infinity appeared in the integrated state.
    #[error("non-finite value at node {node} after substep {substep} (t = {time})")]
    NonFinite {
        /// Node index (pair-major), or 2N+2 for the base angle/omega.
        node: usize,
        /// 1-based substep index within the decision interval.
        substep: usize,
        /// Time since the start of the interval.
        time: f64,
    },
    /// A compartment turned inside out (signed area changed sign).
    #[error("compartment {compartment} inverted after substep {substep} (t = {time}): signed area {area}")]
    InvertedCompartment {
        /// Compartment index, 1..=N.
        compartment: usize,
        /// 1-based substep index.
        substep: usize,
        /// Time since the start of the interval.
        time: f64,
        /// Signed area.
        area: f64,
    },
    /// A compartment's outline came to cross itself (two opposite edges intersect).
    #[error("compartment {compartment} twisted after substep {substep} (t = {time})")]
    TwistedCompartment {
        /// Compartment index, 1..=N.
        compartment: usize,
        /// 1-based substep index.
        substep: usize,
        /// Time since the start of the interval.
        time: f64,
    },
    /// A circle has a NaN or infinite coordinate or a negative radius.
    #[error("circle {index} needs a finite centre and a non-negative radius")]
    BadCircle {
        /// Its index in the slice passed to the step.
        index: usize,
    },
    /// The workspace was made for an arm of another shape.
    #[error("the workspace was made for another arm (compartment count or base mode differ)")]
    WrongWorkspace,
    /// |A/A0 − 1| exceeded the configured tolerance.
    #[error(
        "area error {error:.3e} of compartment {compartment} after substep {substep} (t = {time}) \
         exceeds the tolerance {tolerance:.3e}"
    )]
    AreaTolerance {
        /// Compartment index, 1..=N.
        compartment: usize,
        /// 1-based substep index.
        substep: usize,
        /// Time since the start of the interval.
        time: f64,
        /// |A/A0 − 1|.
        error: f64,
        /// Configured tolerance.
        tolerance: f64,
    },
    /// The exact area constraint could not be satisfied: its Lagrange system was singular, or
    /// the position projection did not converge (a step too long for the motion).
    #[error(
        "area constraint failed in substep {substep} (t = {time}): {reason}; largest relative area residual {residual:.3e}"
    )]
    Constraint {
        /// 1-based substep index.
        substep: usize,
        /// Time since the start of the interval.
        time: f64,
        /// Singular Lagrange system or non-converged projection.
        reason: &'static str,
        /// Largest |A/A0 − 1| left.
        residual: f64,
    },
    /// The implicit integrator met a singular (or non-finite) iteration matrix.
    #[error("singular iteration matrix in substep {substep} (pivot {pivot} at unknown {unknown})")]
    SingularMatrix {
        /// 1-based substep index.
        substep: usize,
        /// Row of the failing pivot.
        unknown: usize,
        /// The pivot value.
        pivot: f64,
    },
}
