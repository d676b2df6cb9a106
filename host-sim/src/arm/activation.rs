//! Muscle and base-torque activations held constant over one decision interval.

use serde::{Deserialize, Serialize};

use super::error::ActivationError;

/// Activation vector in the layout `[a_ccw, a_cw, then per compartment 1..=N: dorsal,
/// transverse, ventral]` (3N + 2 values, each in [0, 1]).
///
/// Construction validates every entry; values outside [0, 1] and NaN are errors, never clipped
/// (Java's setters clip silently). Deserialisation goes through the same check.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "Vec<f64>", into = "Vec<f64>")]
pub struct Activations {
    values: Vec<f64>,
}

/// Names accepted by [`Activations::named`].
pub const ACTION_NAMES: &[&str] = &[
    "zero",
    "all-dorsal",
    "all-ventral",
    "all-transverse",
    "all-longitudinal",
    "ccw",
    "cw",
    "proximal-dorsal",
    "proximal-ventral",
    "proximal-transverse",
    "distal-dorsal",
    "distal-ventral",
    "distal-transverse",
];

impl Activations {
    /// Validates a vector of 3N + 2 activations (N ≥ 1 is inferred from the length).
    pub fn new(values: Vec<f64>) -> Result<Self, ActivationError> {
        if values.len() < 5 || !(values.len() - 2).is_multiple_of(3) {
            let n = values.len().saturating_sub(2).div_ceil(3).max(1);
            return Err(ActivationError::WrongLength { expected: 3 * n + 2, got: values.len() });
        }
        for (index, &value) in values.iter().enumerate() {
            if !(0.0..=1.0).contains(&value) {
                return Err(ActivationError::OutOfRange { index, value });
            }
        }
        Ok(Activations { values })
    }

    /// Validates a vector for an arm of exactly `n` compartments.
    pub fn for_compartments(n: usize, values: Vec<f64>) -> Result<Self, ActivationError> {
        if values.len() != 3 * n + 2 {
            return Err(ActivationError::WrongLength { expected: 3 * n + 2, got: values.len() });
        }
        Self::new(values)
    }

    /// All muscles relaxed, no torque, for an arm of `n` compartments (at least one).
    pub fn zero(n: usize) -> Self {
        Activations { values: vec![0.0; 3 * n.max(1) + 2] }
    }

    /// A named activation pattern for an arm of `n` compartments (see [`ACTION_NAMES`]).
    /// "Proximal" means compartments 1..=N/2 (integer division), "distal" the rest, as in the
    /// Java discrete actions.
    pub fn named(name: &str, n: usize) -> Result<Self, ActivationError> {
        let mut a = Self::zero(n);
        let half = n / 2;
        let mut set = |range: std::ops::RangeInclusive<usize>, muscle: usize| {
            for i in range {
                a.values[2 + 3 * (i - 1) + muscle] = 1.0;
            }
        };
        const D: usize = 0;
        const T: usize = 1;
        const V: usize = 2;
        match name {
            "zero" => {}
            "all-dorsal" => set(1..=n, D),
            "all-ventral" => set(1..=n, V),
            "all-transverse" => set(1..=n, T),
            "all-longitudinal" => {
                set(1..=n, D);
                set(1..=n, V);
            }
            "proximal-dorsal" => set(1..=half, D),
            "proximal-ventral" => set(1..=half, V),
            "proximal-transverse" => set(1..=half, T),
            "distal-dorsal" => set(half + 1..=n, D),
            "distal-ventral" => set(half + 1..=n, V),
            "distal-transverse" => set(half + 1..=n, T),
            "ccw" => a.values[0] = 1.0,
            "cw" => a.values[1] = 1.0,
            other => {
                return Err(ActivationError::UnknownName { name: other.to_string(), known: ACTION_NAMES.join(", ") });
            }
        }
        Ok(a)
    }

    /// Number of compartments N.
    pub fn compartments(&self) -> usize {
        (self.values.len() - 2) / 3
    }

    /// The raw 3N + 2 values.
    pub fn as_slice(&self) -> &[f64] {
        &self.values
    }

    /// Anticlockwise base torque activation.
    pub fn ccw(&self) -> f64 {
        self.values[0]
    }

    /// Clockwise base torque activation.
    pub fn cw(&self) -> f64 {
        self.values[1]
    }

    /// Dorsal longitudinal activation of compartment `i` (1..=N).
    pub fn dorsal(&self, i: usize) -> Option<f64> {
        let k = i.checked_sub(1)?;
        self.values.get(2 + 3 * k).copied()
    }

    /// Transverse activation of compartment `i` (1..=N), the muscle u_i–l_i.
    pub fn transverse(&self, i: usize) -> Option<f64> {
        let k = i.checked_sub(1)?;
        self.values.get(2 + 3 * k + 1).copied()
    }

    /// Ventral longitudinal activation of compartment `i` (1..=N).
    pub fn ventral(&self, i: usize) -> Option<f64> {
        let k = i.checked_sub(1)?;
        self.values.get(2 + 3 * k + 2).copied()
    }

    /// The dorsal/ventral mirror image: dorsal ↔ ventral and ccw ↔ cw swapped.
    pub fn mirrored(&self) -> Self {
        let mut v = self.values.clone();
        v.swap(0, 1);
        for i in 0..self.compartments() {
            v.swap(2 + 3 * i, 2 + 3 * i + 2);
        }
        Activations { values: v }
    }

    /// Sum of all entries over their count: the Java per-step action penalty.
    pub fn mean(&self) -> f64 {
        self.values.iter().sum::<f64>() / self.values.len() as f64
    }
}

impl TryFrom<Vec<f64>> for Activations {
    type Error = ActivationError;
    fn try_from(values: Vec<f64>) -> Result<Self, Self::Error> {
        Activations::new(values)
    }
}

impl From<Activations> for Vec<f64> {
    fn from(a: Activations) -> Vec<f64> {
        a.values
    }
}
