//! Firmware for the GPTD octopus-arm controller on a Cortex-M4F (run under QEMU's
//! `mps2-an386`): the frozen state-value and GPSARSA controllers deciding on host-supplied
//! test states, the f32 online learner replaying a host-recorded stream, and the
//! measurements behind `memory-budget.md` (instructions by SysTick under `-icount`, stack by
//! painting). Plain `no_std`, no heap: every buffer is a static or a bounded stack array.
#![no_std]
#![deny(unsafe_code)] // except the two audited spots in `stack` and `cost`
#![deny(missing_docs)]

pub mod bench;
pub mod controller;
pub mod cost;
pub mod data;
pub mod embedded;
pub mod harness;
pub mod learn;
pub mod out;
pub mod stack;
pub mod synthetic;

/// The arm's state dimension, which every embedded file must match (checked by `build.rs`).
pub const D: usize = 88;

/// Prints the build facts every binary starts with: data sources and link map.
pub fn banner(name: &str) {
    outln!("firmware {} link_map={} {}", name, embedded::LINK_MAP, embedded::DATA_SOURCES);
}
