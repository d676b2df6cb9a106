//! The frozen-model file format, version 1.
//!
//! All integers and reals are little-endian. The file is a 64-byte header, an optional
//! 8-byte task fingerprint (flag bit 3), then sections whose sizes follow from the header,
//! then a CRC-32 of everything before it.
//!
//! A file is exactly as long as its header declares ([`Layout::total`]): shorter is
//! [`ModelError::Truncated`], longer is [`ModelError::TrailingBytes`]. A model stored in a flash
//! partition larger than itself must therefore be sliced before parsing:
//!
//! ```
//! # fn demo(partition: &[u8]) -> Result<(), gptd_core::ModelError> {
//! use gptd_core::{FrozenModel, ModelError, ModelHeader};
//! let total = ModelHeader::parse(partition)?.layout()?.total;
//! let bytes = partition.get(..total).ok_or(ModelError::Truncated { needed: total, found: partition.len() })?;
//! let model = FrozenModel::<f32, 88>::parse(bytes)?;
//! # let _ = model; Ok(()) }
//! ```
//!
//! Bounds: the dictionary size m and the action count are at most 65535 (the learner's
//! capacity limit); d ≥ 1 is bounded only by the file size fitting the address space.
//!
//! | offset | size | field |
//! |---|---|---|
//! | 0 | 8 | magic `b"GPTDMODL"` |
//! | 8 | 2 | format version, `u16` = 1 |
//! | 10 | 1 | scalar type: 4 = `f32`, 8 = `f64` (the size of one value, written *b* below) |
//! | 11 | 1 | flags: bit 0 variance factors present, bit 1 state-action (GPSARSA) model, bit 2 trained with MC-GPTD noise (informational), bit 3 task fingerprint present; other bits 0 |
//! | 12 | 4 | input dimension d, `u32` ≥ 1 |
//! | 16 | 4 | dictionary size m, `u32`, 1 ≤ m ≤ 65535 |
//! | 20 | 4 | action count, `u32`: 1..=65535 for a state-action model, 0 otherwise |
//! | 24 | 1 | kernel: 1 = polynomial a·(xᵀy + c)^p, 2 = Gaussian a·exp(−‖x−y‖²/2ℓ²) |
//! | 25 | 3 | reserved, 0 |
//! | 28 | 4 | polynomial degree p, `u32` (0 for the Gaussian kernel) |
//! | 32 | 8 | `f64`: polynomial offset c, or Gaussian length scale ℓ |
//! | 40 | 8 | `f64`: kernel amplitude a |
//! | 48 | 8 | `f64`: action-kernel cross-correlation ρ (state-action models; 0 otherwise) |
//! | 56 | 8 | `f64`: discount γ the model was trained with (informational; must lie in [0, 1]) |
//! | 64 | 8 | task fingerprint, `u64` (flag bit 3 only; absent otherwise, and the sections below start 8 bytes earlier) |
//! | 64 or 72 | 2·d·b | input scaling: d offsets, then d scales (scaled = (x − offset)·scale) |
//! | … | m·d·b | dictionary, row by row, in scaled coordinates |
//! | … | 4·m | action tag of each dictionary point, `u32` (state-action models only) |
//! | … | m·b | weights α = K̃⁻¹μ̃ (computed in `f64` at freeze time) |
//! | … | m(m+1)/2·b | Cholesky factor L of K̃, packed lower triangle by rows (variance flag only) |
//! | … | m(m+1)/2·b | posterior covariance S̃ of the dictionary values, packed likewise (variance flag only) |
//! | … | 4 | CRC-32 (ISO-HDLC, as in zlib) of all preceding bytes, `u32` |
//!
//! The task fingerprint is an opaque identifier of the task the model was trained on (for
//! `octo`, a CRC-64 of the task's control problem: arm, goal, obstacle, rewards, timing,
//! actions and input scaling). This crate stores and returns it and never interprets it; a
//! host or firmware compares it with the fingerprint of the task it means to run.
//!
//! Predictions: V̂(x) = Σ_i α_i k(x̃_i, s(x)) (times k_a(a, tag_i) for Q-values), and
//! P(x) = max(δ, 0) + aᵀS̃a with l = L⁻¹k̃, δ = k(x,x) − lᵀl, a = L⁻ᵀl.

use crate::error::{ModelError, ShapeField};
use crate::kernel::{AnyKernel, Gaussian, Kernel, Polynomial};
use crate::learner::NoiseModel;
use crate::linalg::checked_packed_len;
use crate::scalar::{Real, ScalarKind};

/// The eight magic bytes that open every model file.
pub const MAGIC: [u8; 8] = *b"GPTDMODL";
/// The format version this crate writes and reads.
pub const VERSION: u16 = 1;
/// Size of the fixed header in bytes.
pub const HEADER_LEN: usize = 64;
/// Size of the optional task fingerprint that follows the fixed header (flag bit 3).
pub const TASK_FINGERPRINT_LEN: usize = 8;
/// Size of the trailing checksum in bytes.
pub const CHECKSUM_LEN: usize = 4;

const FLAG_VARIANCE: u8 = 1;
const FLAG_STATE_ACTION: u8 = 2;
const FLAG_MONTE_CARLO: u8 = 4;
const FLAG_TASK_FINGERPRINT: u8 = 8;
const KNOWN_FLAGS: u8 = FLAG_VARIANCE | FLAG_STATE_ACTION | FLAG_MONTE_CARLO | FLAG_TASK_FINGERPRINT;
const KERNEL_POLYNOMIAL: u8 = 1;
const KERNEL_GAUSSIAN: u8 = 2;

/// The CRC used by the format (CRC-32/ISO-HDLC).
pub(crate) const CRC: crc::Crc<u32> = crc::Crc::<u32>::new(&crc::CRC_32_ISO_HDLC);

/// The decoded header of a model file.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ModelHeader {
    /// Format version.
    pub version: u16,
    /// Scalar type of every stored real except the header's own `f64` fields.
    pub scalar: ScalarKind,
    /// True if the Cholesky factor and the posterior covariance are stored.
    pub has_variance: bool,
    /// True for a GPSARSA (state-action) model.
    pub state_action: bool,
    /// The noise model the learner used (informational).
    pub noise: NoiseModel,
    /// Input dimension d.
    pub dimension: u32,
    /// Dictionary size m.
    pub dictionary_len: u32,
    /// Number of actions (state-action models), else 0.
    pub action_count: u32,
    /// The state kernel, with parameters in `f64`.
    pub kernel: AnyKernel<f64>,
    /// Action-kernel cross-correlation ρ (state-action models).
    pub action_cross: f64,
    /// Discount factor used in training.
    pub discount: f64,
    /// The task fingerprint, if the model records one.
    pub task_fingerprint: Option<u64>,
}

/// Byte offsets of the sections of a model file.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Layout {
    /// Start of the scaling section.
    pub scaling: usize,
    /// Start of the dictionary.
    pub dictionary: usize,
    /// Start of the action tags (equal to `weights` when absent).
    pub actions: usize,
    /// Start of the weights.
    pub weights: usize,
    /// Start of the Cholesky factor (equal to `checksum` when absent).
    pub cholesky: usize,
    /// Start of the covariance (equal to `checksum` when absent).
    pub covariance: usize,
    /// Start of the checksum.
    pub checksum: usize,
    /// Total file length.
    pub total: usize,
}

/// `?` for `Option` in a `const fn`, where the operator itself is not allowed.
macro_rules! some_or_none {
    ($e:expr) => {
        match $e {
            Some(v) => v,
            None => return None,
        }
    };
}

/// Checked `a + b` and `a · b` that return `None` from the enclosing `const fn` on overflow.
macro_rules! add {
    ($a:expr, $b:expr) => {
        some_or_none!(usize::checked_add($a, $b))
    };
}
macro_rules! mul {
    ($a:expr, $b:expr) => {
        some_or_none!(usize::checked_mul($a, $b))
    };
}

impl Layout {
    /// Section offsets of a model with these contents, or `None` if they overflow `usize`
    /// (all arithmetic is checked, so this holds for any sizes, also with a 32-bit
    /// `usize`). The one place the format's section sizes are written down: parsing,
    /// freezing and sizing a buffer in advance ([`crate::FreezeOptions::model_len`]) all
    /// come here.
    pub(crate) const fn of(
        scalar: ScalarKind,
        dimension: usize,
        dictionary_len: usize,
        state_action: bool,
        has_variance: bool,
        has_task_fingerprint: bool,
    ) -> Option<Layout> {
        let (b, d, m) = (scalar.size(), dimension, dictionary_len);
        let scaling = HEADER_LEN + if has_task_fingerprint { TASK_FINGERPRINT_LEN } else { 0 };
        let dictionary = add!(scaling, mul!(mul!(2, d), b));
        let actions = add!(dictionary, mul!(mul!(m, d), b));
        let weights = if state_action { add!(actions, mul!(4, m)) } else { actions };
        let cholesky = add!(weights, mul!(m, b));
        let packed_bytes = if has_variance { mul!(some_or_none!(checked_packed_len(m)), b) } else { 0 };
        let covariance = add!(cholesky, packed_bytes);
        let checksum = add!(covariance, packed_bytes);
        let total = add!(checksum, CHECKSUM_LEN);
        Some(Layout { scaling, dictionary, actions, weights, cholesky, covariance, checksum, total })
    }
}

impl ModelHeader {
    /// Section offsets; `TooLarge` if they overflow `usize` (all arithmetic is checked, so
    /// this holds for any header values, also with a 32-bit `usize`).
    pub fn layout(&self) -> Result<Layout, ModelError> {
        let d = usize::try_from(self.dimension).map_err(|_| ModelError::TooLarge)?;
        let m = usize::try_from(self.dictionary_len).map_err(|_| ModelError::TooLarge)?;
        Layout::of(self.scalar, d, m, self.state_action, self.has_variance, self.task_fingerprint.is_some())
            .ok_or(ModelError::TooLarge)
    }

    /// Length of the header with its optional task fingerprint: where the scaling starts.
    pub fn encoded_len(&self) -> usize {
        HEADER_LEN + if self.task_fingerprint.is_some() { TASK_FINGERPRINT_LEN } else { 0 }
    }

    /// Decodes and range-checks the header at the start of `bytes`, with the task
    /// fingerprint after it if the flags announce one (no other section is read).
    pub fn parse(bytes: &[u8]) -> Result<Self, ModelError> {
        let h = bytes.get(..HEADER_LEN).ok_or(ModelError::Truncated { needed: HEADER_LEN, found: bytes.len() })?;
        if h[..8] != MAGIC {
            return Err(ModelError::BadMagic);
        }
        let u16_at = |o: usize| u16::from_le_bytes([h[o], h[o + 1]]);
        let u32_at = |o: usize| u32::from_le_bytes([h[o], h[o + 1], h[o + 2], h[o + 3]]);
        let f64_at = |o: usize| f64::read_le(&h[o..]).unwrap_or(f64::NAN);
        let version = u16_at(8);
        if version != VERSION {
            return Err(ModelError::UnsupportedVersion(version));
        }
        let scalar = ScalarKind::from_code(h[10]).ok_or(ModelError::UnknownScalar(h[10]))?;
        let flags = h[11];
        if flags & !KNOWN_FLAGS != 0 {
            return Err(ModelError::UnknownFlags(flags));
        }
        if h[25..28] != [0, 0, 0] {
            return Err(ModelError::ReservedBytes);
        }
        let dimension = u32_at(12);
        let dictionary_len = u32_at(16);
        let action_count = u32_at(20);
        let state_action = flags & FLAG_STATE_ACTION != 0;
        if dimension == 0 {
            return Err(ModelError::InvalidShape(ShapeField::Dimension(dimension)));
        }
        if !(1..=u32::from(u16::MAX)).contains(&dictionary_len) {
            return Err(ModelError::InvalidShape(ShapeField::DictionaryLen(dictionary_len)));
        }
        let actions_ok =
            if state_action { (1..=u32::from(u16::MAX)).contains(&action_count) } else { action_count == 0 };
        if !actions_ok {
            return Err(ModelError::InvalidShape(ShapeField::ActionCount { found: action_count, state_action }));
        }
        let degree = u32_at(28);
        let param = f64_at(32);
        let amplitude = f64_at(40);
        let kernel = match h[24] {
            KERNEL_POLYNOMIAL => AnyKernel::Polynomial(Polynomial { offset: param, degree, amplitude }),
            KERNEL_GAUSSIAN if degree == 0 => AnyKernel::Gaussian(Gaussian { length_scale: param, amplitude }),
            KERNEL_GAUSSIAN => return Err(ModelError::InvalidKernel),
            other => return Err(ModelError::UnknownKernel(other)),
        };
        kernel.validate().map_err(|_| ModelError::InvalidKernel)?;
        let action_cross = f64_at(48);
        let cross_ok = if state_action {
            action_cross.is_finite() && (0.0..1.0).contains(&action_cross)
        } else {
            action_cross == 0.0
        };
        if !cross_ok {
            return Err(ModelError::InvalidKernel);
        }
        let discount = f64_at(56);
        if !(discount.is_finite() && (0.0..=1.0).contains(&discount)) {
            return Err(ModelError::InvalidDiscount);
        }
        let task_fingerprint = if flags & FLAG_TASK_FINGERPRINT != 0 {
            let needed = HEADER_LEN + TASK_FINGERPRINT_LEN;
            let raw = bytes.get(HEADER_LEN..needed).ok_or(ModelError::Truncated { needed, found: bytes.len() })?;
            let mut word = [0; TASK_FINGERPRINT_LEN];
            word.copy_from_slice(raw);
            Some(u64::from_le_bytes(word))
        } else {
            None
        };
        Ok(ModelHeader {
            version,
            scalar,
            has_variance: flags & FLAG_VARIANCE != 0,
            state_action,
            noise: if flags & FLAG_MONTE_CARLO != 0 { NoiseModel::MonteCarlo } else { NoiseModel::Deterministic },
            dimension,
            dictionary_len,
            action_count,
            kernel,
            action_cross,
            discount,
            task_fingerprint,
        })
    }

    /// Encodes the header and its task fingerprint into `out[..self.encoded_len()]`; false if `out`
    /// is too short.
    pub(crate) fn write(&self, out: &mut [u8]) -> bool {
        let Some(h) = out.get_mut(..self.encoded_len()) else {
            return false;
        };
        h.fill(0);
        h[..8].copy_from_slice(&MAGIC);
        h[8..10].copy_from_slice(&self.version.to_le_bytes());
        h[10] = self.scalar.code();
        let mut flags = 0;
        if self.has_variance {
            flags |= FLAG_VARIANCE;
        }
        if self.state_action {
            flags |= FLAG_STATE_ACTION;
        }
        if self.noise == NoiseModel::MonteCarlo {
            flags |= FLAG_MONTE_CARLO;
        }
        if let Some(fingerprint) = self.task_fingerprint {
            flags |= FLAG_TASK_FINGERPRINT;
            h[HEADER_LEN..].copy_from_slice(&fingerprint.to_le_bytes());
        }
        h[11] = flags;
        h[12..16].copy_from_slice(&self.dimension.to_le_bytes());
        h[16..20].copy_from_slice(&self.dictionary_len.to_le_bytes());
        h[20..24].copy_from_slice(&self.action_count.to_le_bytes());
        let (code, degree, param, amplitude) = match self.kernel {
            AnyKernel::Polynomial(k) => (KERNEL_POLYNOMIAL, k.degree, k.offset, k.amplitude),
            AnyKernel::Gaussian(k) => (KERNEL_GAUSSIAN, 0, k.length_scale, k.amplitude),
        };
        h[24] = code;
        h[28..32].copy_from_slice(&degree.to_le_bytes());
        h[32..40].copy_from_slice(&param.to_le_bytes());
        h[40..48].copy_from_slice(&amplitude.to_le_bytes());
        h[48..56].copy_from_slice(&self.action_cross.to_le_bytes());
        h[56..64].copy_from_slice(&self.discount.to_le_bytes());
        true
    }

    /// Number of packed entries of each variance factor, m(m+1)/2, or `None` if it overflows
    /// `usize` (impossible for a parsed header, whose m ≤ 65535).
    pub fn packed_len(&self) -> Option<usize> {
        usize::try_from(self.dictionary_len).ok().and_then(checked_packed_len)
    }
}
