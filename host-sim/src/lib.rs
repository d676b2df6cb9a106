//! Host side of the octopus-arm GPTD project: the 2-D arm simulator, the paper's tasks,
//! the trainer, the evaluation protocol and freezing trained models for `gptd-core`.

pub mod arm;
pub mod cli;
pub mod controller;
pub mod env;
pub mod eval;
pub mod firmware_data;
pub mod input;
pub mod learner_storage;
pub mod lookahead;
pub mod pipeline;
pub mod plot;
pub mod render;
pub mod run;
pub mod task;
pub mod train;
