//! Regression snapshot: final states of seeded random-activation trajectories, compared with
//! `tests/fixtures/sim_snapshot.json` within 1e-12 relative.
//!
//! After a deliberate change of the physics or the integrator, regenerate the fixture with
//! `UPDATE_SIM_SNAPSHOT=1 cargo test --release -p host-sim --test sim_snapshot`, review the
//! diff, and commit it with the change that caused it.

mod sim_common;

use std::path::PathBuf;

use host_sim::arm::*;
use serde::{Deserialize, Serialize};
use sim_common::*;

#[derive(Debug, Serialize, Deserialize, PartialEq)]
struct Case {
    name: String,
    steps: usize,
    seed: u64,
    final_vector: Vec<f64>,
    base_angle: f64,
    base_omega: f64,
    energy: f64,
    max_area_error: f64,
}

fn simulate(name: &str, cfg: ArmConfig, steps: usize, seed: u64) -> Case {
    let m = ArmModel::new(cfg).unwrap();
    let mut rng = SplitMix(seed);
    let mut s = m.initial_state();
    let (mut energy, mut area) = (0.0, 0.0f64);
    for _ in 0..steps {
        let act = random_activations(&mut rng, m.compartments());
        let r = m.step(&s, &act, &[]).unwrap();
        energy += r.energy;
        area = area.max(r.max_area_error);
        s = r.state;
    }
    Case {
        name: name.into(),
        steps,
        seed,
        final_vector: s.to_vector(),
        base_angle: s.base_angle(),
        base_omega: s.base_omega(),
        energy,
        max_area_error: area,
    }
}

fn cases() -> Vec<Case> {
    vec![
        simulate(
            "rl-competition rotating, dt 0.2",
            ArmConfig::preset(Preset::RlCompetition, BaseMode::Rotating),
            12,
            20050101,
        ),
        simulate(
            "rl-competition fixed, dt 0.05",
            ArmConfig::preset(Preset::RlCompetition, BaseMode::Fixed).with_dt(0.05),
            4,
            7,
        ),
        simulate(
            "paper-si rotating, g 9.8",
            ArmConfig::preset(Preset::PaperSi, BaseMode::Rotating).with_gravity(9.8),
            2,
            11,
        ),
    ]
}

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() <= 1e-12 * a.abs().max(b.abs()).max(1e-300) || a == b
}

#[test]
fn snapshot_of_seeded_random_trajectories() {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/sim_snapshot.json");
    let now = cases();
    if std::env::var_os("UPDATE_SIM_SNAPSHOT").is_some() {
        let text = serde_json::to_string_pretty(&now).unwrap();
        std::fs::write(&path, text + "\n").unwrap();
        eprintln!("wrote {}", path.display());
        return;
    }
    let text = std::fs::read_to_string(&path)
        .unwrap_or_else(|e| panic!("{}: {e}; regenerate with UPDATE_SIM_SNAPSHOT=1", path.display()));
    let stored: Vec<Case> = serde_json::from_str(&text).unwrap();
    assert_eq!(stored.len(), now.len());
    for (s, n) in stored.iter().zip(&now) {
        assert_eq!((&s.name, s.steps, s.seed), (&n.name, n.steps, n.seed));
        assert_eq!(s.final_vector.len(), n.final_vector.len());
        for (i, (a, b)) in s.final_vector.iter().zip(&n.final_vector).enumerate() {
            assert!(close(*a, *b), "{}: entry {i}: stored {a}, now {b}", s.name);
        }
        for (what, a, b) in [
            ("base angle", s.base_angle, n.base_angle),
            ("base omega", s.base_omega, n.base_omega),
            ("energy", s.energy, n.energy),
            ("area error", s.max_area_error, n.max_area_error),
        ] {
            assert!(close(a, b), "{}: {what}: stored {a}, now {b}", s.name);
        }
    }
}
