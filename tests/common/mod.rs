//! What the end-to-end tests share: their small task and how they run `octo`.
#![allow(dead_code)]

use std::process::{Command, Output};

/// A reaching task on the RL-Competition arm: the goal lies on the ventral side, so the
/// untrained policy (V̂ ≡ 0 picks the first action, a dorsal bend, whenever no single step
/// reaches the goal) mostly misses it.
pub const TASK: &str = r#"
name = "test-reach"
description = "Test task: fixed base, rl-competition arm, a goal below the arm"

[arm]
preset = "rl-competition"
base = "fixed"
gravity = 0.01

[goal]
x = 6.0
y = -3.0
radius = 0.8
contact = "any"

[rewards]
step = -1.0
goal = 10.0
obstacle = -2.0
failure = -2.0
energy_penalty = 0.0

[episode]
duration = 250.0
decision_interval = 25.0

[[actions]]
name = "dorsal-all"
dorsal = 1.0

[[actions]]
name = "dorsal-proximal"
dorsal = [1.0, 1.0, 1.0, 1.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0]
transverse = [0.0, 0.0, 0.0, 0.0, 0.0, 0.5, 0.5, 0.5, 0.5, 0.5]

[[actions]]
name = "transverse-all"
transverse = 1.0

[[actions]]
name = "ventral-all"
ventral = 1.0

[[actions]]
name = "ventral-proximal"
ventral = [1.0, 1.0, 1.0, 1.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0]
transverse = [0.0, 0.0, 0.0, 0.0, 0.0, 0.5, 0.5, 0.5, 0.5, 0.5]

[[actions]]
name = "longitudinal-all"
dorsal = 0.5
ventral = 0.5

[features]
position_scale = 0.05
velocity_scale = 2.8

[test_states]
count = 20
run_decisions = 300
warmup_decisions = 10
seed = 2005

[training]
episodes = 12
eval_every = 4
epsilon0 = 0.3
n_half = 10.0
kernel_amplitude = 1.0
noise_variance = 0.1
ald_threshold = 0.01
capacity = 500
"#;

/// Runs the `octo` binary (with backtraces asked for, so that a test can see none is shown).
pub fn octo(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_octo")).args(args).env("RUST_BACKTRACE", "1").output().unwrap()
}

/// Asserts that `out` is a plain one-line-style error (exit 1, `error: `, no backtrace)
/// containing `needle`.
pub fn assert_fails(out: &Output, needle: &str) {
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "stderr: {stderr}");
    assert!(stderr.starts_with("error: "), "{stderr}");
    assert!(stderr.contains(needle), "expected `{needle}` in: {stderr}");
    assert!(!stderr.to_lowercase().contains("backtrace"), "no backtrace, even with RUST_BACKTRACE: {stderr}");
}
