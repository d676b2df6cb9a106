//! On-chip input generators for the memory-budget binaries.
//!
//! The budget binaries measure what a configuration costs in flash, RAM, stack and
//! instructions, so they must not carry the test-input files (hundreds of KiB that a
//! deployed controller would not have). They make their inputs here instead,
//! deterministically: successor states near the model's own dictionary points (so values
//! and magnitudes are in distribution), and an i.i.d. state stream for the learner. The
//! polynomial kernel's cost does not depend on the values, so the counts carry over.

use gptd_core::{FrozenModel, Successor, SuccessorModel};
use rand_core::Rng;

use crate::D;
use crate::controller::{NoSuchAction, XorShift32};

/// A uniform f32 in [−1, 1) from the generator.
fn uniform(rng: &mut XorShift32) -> f32 {
    (rng.next_u32() >> 8) as f32 / (1u32 << 23) as f32 - 1.0
}

/// Writes into `out` the raw state of dictionary point `index` of `model`, each scaled
/// coordinate perturbed by up to ±`spread` (relative), mapped back through the scaling.
pub fn near_dictionary_point(
    model: &FrozenModel<'_, f32, D>,
    index: usize,
    spread: f32,
    rng: &mut XorShift32,
    out: &mut [f32; D],
) {
    let scaling = model.scaling();
    for (j, o) in out.iter_mut().enumerate() {
        let s = model.dictionary_value(index % model.len(), j).unwrap_or(0.0);
        let s = s * (1.0 + spread * uniform(rng));
        *o = s / scaling.scale[j] + scaling.offset[j];
    }
}

/// Successors of one decision: per action, a state near a different dictionary point,
/// reward −1 (the arm's per-step cost), never terminal (the expensive case).
pub struct NearbySuccessors<'m, 'a> {
    model: &'m FrozenModel<'a, f32, D>,
    actions: usize,
    first: usize,
    rng: XorShift32,
    buffer: [f32; D],
}

impl<'m, 'a> NearbySuccessors<'m, 'a> {
    /// Successors for decision number `decision` with `actions` actions.
    pub fn new(model: &'m FrozenModel<'a, f32, D>, decision: usize, actions: usize) -> Self {
        NearbySuccessors {
            model,
            actions,
            first: decision * 7,
            rng: XorShift32::new(0x9E37_79B9 ^ decision as u32),
            buffer: [0.0; D],
        }
    }
}

impl SuccessorModel<f32, D> for NearbySuccessors<'_, '_> {
    type Error = NoSuchAction;

    fn action_count(&self) -> usize {
        self.actions
    }

    fn successor(&mut self, action: usize) -> Result<Successor<'_, f32, D>, NoSuchAction> {
        if action >= self.actions {
            return Err(NoSuchAction(action));
        }
        near_dictionary_point(self.model, self.first + action, 0.05, &mut self.rng, &mut self.buffer);
        Ok(Successor { reward: -1.0, next: Some(&self.buffer) })
    }
}

/// An i.i.d. state stream around a fixed centre with ‖x‖² ≈ 1.1, so the paper's kernel
/// (xᵀy + 1)³ has k(x, x) ≈ 9 (the well-posed range) and every state is new to the ALD
/// test, which fills the dictionary in M steps.
pub struct StateStream {
    rng: XorShift32,
    centre: [f32; D],
}

impl StateStream {
    /// A stream from `seed`.
    pub fn new(seed: u32) -> Self {
        let mut rng = XorShift32::new(seed);
        let mut centre = [0.0f32; D];
        // Uniform in ±√(3/D) per coordinate: E‖c‖² = 1.
        let a = libm_sqrt(3.0 / D as f32);
        for c in centre.iter_mut() {
            *c = a * uniform(&mut rng);
        }
        StateStream { rng, centre }
    }

    /// The next state: the centre plus a fresh perturbation of norm ≈ 0.3.
    pub fn next(&mut self, out: &mut [f32; D]) {
        let a = 0.3 * libm_sqrt(3.0 / D as f32);
        for (o, c) in out.iter_mut().zip(&self.centre) {
            *o = c + a * uniform(&mut self.rng);
        }
    }
}

fn libm_sqrt(x: f32) -> f32 {
    gptd_core::Real::sqrt(x)
}
