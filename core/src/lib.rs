#![no_std]
#![forbid(unsafe_code)]
#![deny(missing_docs)]
#![doc = include_str!("../README.md")]

#[cfg(test)]
extern crate std;

pub mod error;
pub mod frozen;
pub mod kernel;
pub mod learner;
mod linalg;
pub mod policy;
pub mod sarsa;
pub mod scalar;
pub mod storage;

pub use error::{ConfigError, FreezeError, LearnError, ModelError, PolicyError, PredictError, Section, ShapeField};
pub use frozen::{FreezeOptions, FrozenModel, ModelHeader};
pub use kernel::{ActionKernel, AnyKernel, Gaussian, InputScaling, Kernel, Polynomial};
pub use learner::{Admission, Learner, LearnerConfig, LearnerStats, Next, NoiseModel, Posterior};
pub use linalg::{checked_packed_len, packed_len};
pub use policy::{
    Choice, EpsilonGreedy, QFunction, Successor, SuccessorModel, ValueFunction, choose, choose_by_lookahead,
    choose_by_q, epsilon_schedule,
};
pub use sarsa::{GpSarsa, NextPair};
pub use scalar::{Real, ScalarKind};
pub use storage::{ArrayStorage, Buffers, BuffersMut, Storage};
