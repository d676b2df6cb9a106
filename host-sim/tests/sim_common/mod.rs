//! Helpers shared by the simulator tests.
#![allow(dead_code)]

use host_sim::arm::{Activations, ArmModel, ArmState};

/// SplitMix64: a tiny deterministic generator, so tests do not depend on any RNG crate's API.
pub struct SplitMix(pub u64);

impl SplitMix {
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// Uniform in [0, 1).
    pub fn unit(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }
    /// Uniform in [−1, 1).
    pub fn sym(&mut self) -> f64 {
        2.0 * self.unit() - 1.0
    }
}

/// Random activations in [0, 1] for every entry.
pub fn random_activations(rng: &mut SplitMix, n: usize) -> Activations {
    Activations::for_compartments(n, (0..3 * n + 2).map(|_| rng.unit()).collect()).unwrap()
}

/// The initial state with every free node displaced by up to `dx` (relative to the base
/// radius) and given a velocity of up to `dv`; base nodes untouched.
pub fn perturbed_state(model: &ArmModel, rng: &mut SplitMix, dx: f64, dv: f64) -> ArmState {
    let s = model.initial_state();
    let r = model.base_radius();
    let mut nodes = s.nodes().to_vec();
    for n in nodes.iter_mut().skip(2) {
        n[0] += dx * r * rng.sym();
        n[1] += dx * r * rng.sym();
        n[2] += dv * rng.sym();
        n[3] += dv * rng.sym();
    }
    ArmState::new(nodes, s.base_angle(), s.base_omega())
}

/// Largest distance between corresponding node positions.
pub fn max_position_gap(a: &ArmState, b: &ArmState) -> f64 {
    a.nodes()
        .iter()
        .zip(b.nodes())
        .map(|(p, q)| ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2)).sqrt())
        .fold(0.0, f64::max)
}
