//! The host-produced files the firmware carries in flash, and the constants `build.rs` read
//! from their headers. Unused blobs cost nothing: each is its own section and the linker
//! drops the ones a binary does not reference.

include!(concat!(env!("OUT_DIR"), "/generated.rs"));

/// The frozen state-value model (optimistic policy iteration), f32.
pub static MODEL_OPI: &[u8] = include_bytes!(concat!(env!("OUT_DIR"), "/model-opi.gptd"));
/// The frozen GPSARSA model, f32.
pub static MODEL_SARSA: &[u8] = include_bytes!(concat!(env!("OUT_DIR"), "/model-sarsa.gptd"));
/// Test states, successors and the host's f64 decisions.
pub static DECISIONS: &[u8] = include_bytes!(concat!(env!("OUT_DIR"), "/decisions.bin"));
/// The recorded transition stream and the host's f64 learner results.
pub static TRANSITIONS: &[u8] = include_bytes!(concat!(env!("OUT_DIR"), "/transitions.bin"));
/// A synthetic state-value model with m = 200 (mean only): the decision-cost target.
pub static BENCH_OPI: &[u8] = include_bytes!(concat!(env!("OUT_DIR"), "/bench-opi.gptd"));
/// The same model with variance factors (the mean-plus-variance budget).
pub static BENCH_OPI_VAR: &[u8] = include_bytes!(concat!(env!("OUT_DIR"), "/bench-opi-var.gptd"));
