//! The 2-D octopus-arm simulator.
//!
//! N compartments, 2N + 2 point masses in pair-major order (u0, l0, u1, l1, …; u = dorsal),
//! 3N muscles (dorsal and ventral longitudinal, transverse u_i–l_i), a constant-area force per
//! compartment, fluid drag, gravity/buoyancy, and a fixed or rotating base. Two presets share
//! this structure ([`Preset`]): `rl-competition` reproduces the RL-Competition Java simulator
//! law for law and operation for operation (RK4, dt = 0.2, 25 substeps per 5-unit step);
//! `paper-si` is the SI arm after Yekutieli et al. 2005 with the paper's linear muscle law,
//! integrated by linearly implicit Euler on a banded system with the constant-area constraint
//! enforced exactly, with step doubling, Richardson extrapolation and error control inside
//! each 2.5 ms substep ([`Integrator::AdaptiveEuler`]; the fixed-step
//! [`Integrator::ImplicitEuler`] is its building block and reference).
//!
//! ```
//! use host_sim::arm::{Activations, ArmConfig, ArmModel, BaseMode, Preset};
//! let model = ArmModel::new(ArmConfig::preset(Preset::RlCompetition, BaseMode::Rotating))?;
//! let act = Activations::named("all-dorsal", model.compartments())?;
//! let report = model.step(&model.initial_state(), &act, &[])?;
//! assert_eq!(report.substeps, 25);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```
//!
//! Module map: [`config`] (parameters, presets), `model` (validated model, state checks),
//! `forces` (force laws), `jacobian` + `band` (implicit integrator's matrices), `integrator`
//! (RK4, ROS2), `constrained` (implicit Euler with the exact area constraint, fixed-step and adaptive), `step` (decision interval, checks, contacts), [`contact`], `energy`,
//! [`activation`], [`state`], [`error`].

#![deny(missing_docs)]

pub mod activation;
mod band;
pub mod config;
mod constrained;
pub mod contact;
mod energy;
pub mod error;
mod forces;
mod geometry;
mod integrator;
mod jacobian;
mod model;
mod projection;
pub mod state;
mod step;

pub use activation::{ACTION_NAMES, Activations};
pub use config::{
    ArmConfig, BaseMode, BaseParams, DragModel, EnergyModel, Geometry, GravityModel, Integrator, MuscleParams,
    MuscleStrength, PaperSiGeometry, Preset, PressureLaw,
};
pub use contact::{Circle, CircleContact, ContactEvent, ContactPart};
pub use energy::MechanicalEnergy;
pub use error::{ActivationError, ConfigError, SimError, StateError};
pub use forces::ForceSummary;
pub use geometry::{area_gradient, signed_area};
pub use integrator::Workspace;
pub(crate) use model::dist;
pub use model::{ArmModel, MAX_BASE_OFFSET_ARM_LENGTHS, MAX_GRAVITY};
pub use state::ArmState;
pub use step::{StepOptions, StepReport, StopCondition, StopEvent};
