//! Frozen models: a trained dictionary and its weights in a documented, versioned,
//! checksummed binary format that the controller reads in place.

pub mod format;
mod freeze;
mod model;

pub use format::{Layout, MAGIC, ModelHeader, VERSION};
pub use freeze::FreezeOptions;
pub use model::{FrozenModel, min_relative_pivot, relative_pivot, validate};
