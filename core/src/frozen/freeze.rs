//! Freezing a trained learner into the model format.

use crate::error::FreezeError;
use crate::frozen::format::{CRC, Layout, ModelHeader, VERSION};
use crate::frozen::model::validate;
use crate::kernel::{AnyKernel, Gaussian, Kernel, Polynomial};
use crate::learner::Learner;
use crate::linalg::{Widened, backward_solve_transposed, forward_solve, packed_len};
use crate::sarsa::GpSarsa;
use crate::scalar::{Real, ScalarKind};
use crate::storage::Storage;

/// What to write.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct FreezeOptions {
    /// The scalar type of the stored values (independent of the learner's own type).
    pub scalar: ScalarKind,
    /// Also store L and S̃ (m(m+1) values) so that the model can give posterior variances.
    pub include_variance: bool,
    /// An identifier of the task the learner was trained on, stored after the header (see
    /// the format's task fingerprint); `None` writes none.
    pub task_fingerprint: Option<u64>,
}

impl FreezeOptions {
    /// Length in bytes of the state-value model [`Learner::freeze_into`] writes with these
    /// options for input dimension `d` and `m` dictionary points, or `None` if it overflows
    /// `usize`. The length grows with `m`, so at a learner's capacity it bounds every model
    /// the learner can write; being `const`, it sizes a buffer at compile time. (It is also
    /// `Some` for sizes no learner freezes, m > 65535 or d > `u32::MAX`, which
    /// `freeze_into` refuses as [`FreezeError::TooLarge`].)
    ///
    /// ```
    /// use gptd_core::{FreezeOptions, ScalarKind};
    /// const OPTIONS: FreezeOptions =
    ///     FreezeOptions { scalar: ScalarKind::F32, include_variance: false, task_fingerprint: None };
    /// // Every model a capacity-128 learner over 88 inputs can freeze fits in MODEL_LEN bytes.
    /// const MODEL_LEN: usize = OPTIONS.model_len(88, 128).unwrap();
    /// let buffer = [0u8; MODEL_LEN];
    /// assert_eq!(buffer.len(), 64 + 2 * 88 * 4 + 128 * 88 * 4 + 128 * 4 + 4);
    /// ```
    pub const fn model_len(self, d: usize, m: usize) -> Option<usize> {
        self.len_of(d, m, false)
    }

    /// As [`FreezeOptions::model_len`], for the state-action model [`GpSarsa::freeze_into`]
    /// writes (`d` the state dimension).
    pub const fn state_action_model_len(self, d: usize, m: usize) -> Option<usize> {
        self.len_of(d, m, true)
    }

    const fn len_of(self, d: usize, m: usize, state_action: bool) -> Option<usize> {
        match Layout::of(self.scalar, d, m, state_action, self.include_variance, self.task_fingerprint.is_some()) {
            Some(layout) => Some(layout.total),
            None => None,
        }
    }
}

fn widen_kernel<T: Real>(kernel: AnyKernel<T>) -> AnyKernel<f64> {
    match kernel {
        AnyKernel::Polynomial(k) => AnyKernel::Polynomial(Polynomial {
            offset: k.offset.to_f64(),
            degree: k.degree,
            amplitude: k.amplitude.to_f64(),
        }),
        AnyKernel::Gaussian(k) => {
            AnyKernel::Gaussian(Gaussian { length_scale: k.length_scale.to_f64(), amplitude: k.amplitude.to_f64() })
        }
    }
}

/// Writes reals of one scalar kind at a moving offset, rejecting values that are not
/// finite in the output type (an `f64` above `f32::MAX` becomes infinite in `f32`).
struct Writer<'o> {
    out: &'o mut [u8],
    at: usize,
    kind: ScalarKind,
}

impl Writer<'_> {
    fn real(&mut self, v: f64) -> Result<(), FreezeError> {
        let ok = match self.kind {
            ScalarKind::F32 => {
                let n = v as f32;
                n.is_finite() && n.write_le(&mut self.out[self.at..])
            }
            ScalarKind::F64 => v.is_finite() && v.write_le(&mut self.out[self.at..]),
        };
        self.at += self.kind.size();
        if ok { Ok(()) } else { Err(FreezeError::NonFinite) }
    }

    fn word(&mut self, v: u32) {
        self.out[self.at..self.at + 4].copy_from_slice(&v.to_le_bytes());
        self.at += 4;
    }
}

impl<T: Real, K: Kernel<T>, S: Storage<T, D>, const D: usize> Learner<T, K, S, D> {
    fn frozen_header(&self, options: FreezeOptions, state_action: Option<u16>) -> Result<ModelHeader, FreezeError> {
        // A GPSARSA learner's weights and factor are those of the product kernel over its
        // tagged pairs: written untagged, they would load as a state-value model and answer
        // with nonsense (with ρ = 0, the sum of the actions' Q).
        if state_action.is_none() && self.action_kernel().is_some() {
            return Err(FreezeError::StateActionLearner);
        }
        Ok(ModelHeader {
            version: VERSION,
            scalar: options.scalar,
            has_variance: options.include_variance,
            state_action: state_action.is_some(),
            noise: self.config().noise,
            dimension: u32::try_from(D).map_err(|_| FreezeError::TooLarge)?,
            // m ≤ the capacity, which storage checks to be ≤ 65535.
            dictionary_len: u32::try_from(self.len()).map_err(|_| FreezeError::TooLarge)?,
            action_count: state_action.map_or(0, u32::from),
            kernel: widen_kernel(self.kernel().to_any()),
            action_cross: self.action_kernel().map_or(0.0, |a| a.cross.to_f64()),
            discount: self.config().discount.to_f64(),
            task_fingerprint: options.task_fingerprint,
        })
    }

    fn frozen_len_tagged(&self, options: FreezeOptions, state_action: Option<u16>) -> Result<usize, FreezeError> {
        let header = self.frozen_header(options, state_action)?;
        header.layout().map(|l| l.total).map_err(|_| FreezeError::TooLarge)
    }

    /// Size in bytes of the frozen model [`Learner::freeze_into`] would write, or
    /// [`FreezeError::TooLarge`] if it overflows `usize`.
    pub fn frozen_len(&self, options: FreezeOptions) -> Result<usize, FreezeError> {
        self.frozen_len_tagged(options, None)
    }

    /// Writes the frozen state-value model into `out` and returns its length.
    ///
    /// The weights α̃ = K̃⁻¹μ̃ are computed in `f64` (two triangular solves on the widened
    /// factor), using `scratch` (at least [`Learner::len`] values), because α̃ inherits the
    /// conditioning of K̃ and `f32` solves would lose most of their digits. The written bytes
    /// are then validated exactly as [`crate::FrozenModel::parse`] will, so a model that
    /// freezes without error also loads.
    pub fn freeze_into(
        &self,
        options: FreezeOptions,
        out: &mut [u8],
        scratch: &mut [f64],
    ) -> Result<usize, FreezeError> {
        self.freeze_tagged(options, None, out, scratch)
    }

    fn freeze_tagged(
        &self,
        options: FreezeOptions,
        state_action: Option<u16>,
        out: &mut [u8],
        scratch: &mut [f64],
    ) -> Result<usize, FreezeError> {
        let m = self.len();
        if self.precision_lost() {
            return Err(FreezeError::PrecisionLoss);
        }
        if m == 0 {
            return Err(FreezeError::EmptyDictionary);
        }
        let header = self.frozen_header(options, state_action)?;
        let layout = header.layout().map_err(|_| FreezeError::TooLarge)?;
        if out.len() < layout.total {
            return Err(FreezeError::BufferTooSmall { needed: layout.total });
        }
        let alpha = scratch.get_mut(..m).ok_or(FreezeError::ScratchTooSmall { needed: m })?;
        let b = self.buffers_for_freeze().ok_or(FreezeError::Storage)?;
        let packed = packed_len(m);
        for (a, mu) in alpha.iter_mut().zip(&b.mean[..m]) {
            *a = mu.to_f64();
        }
        let factor = Widened::new(&b.cholesky[..packed]);
        forward_solve(&factor, m, alpha);
        backward_solve_transposed(&factor, m, alpha);

        let out = &mut out[..layout.total];
        header.write(out);
        let mut w = Writer { out, at: layout.scaling, kind: options.scalar };
        let scaling = self.scaling();
        for v in scaling.offset.iter().chain(&scaling.scale) {
            w.real(v.to_f64())?;
        }
        for point in &b.dictionary[..m] {
            for v in point {
                w.real(v.to_f64())?;
            }
        }
        if state_action.is_some() {
            for tag in &b.tags[..m] {
                w.word(u32::from(*tag));
            }
        }
        for a in alpha.iter() {
            w.real(*a)?;
        }
        if options.include_variance {
            for v in b.cholesky[..packed].iter().chain(&b.covariance[..packed]) {
                w.real(v.to_f64())?;
            }
        }
        debug_assert_eq!(w.at, layout.checksum);
        let crc = CRC.checksum(&w.out[..layout.checksum]);
        w.out[layout.checksum..].copy_from_slice(&crc.to_le_bytes());
        // Narrowing can break what the parser checks (a tiny pivot that underflows in f32).
        validate(w.out).map_err(FreezeError::Invalid)?;
        Ok(layout.total)
    }
}

impl<T: Real, K: Kernel<T>, S: Storage<T, D>, const D: usize> GpSarsa<T, K, S, D> {
    /// Size in bytes of the frozen model [`GpSarsa::freeze_into`] would write (see
    /// [`Learner::frozen_len`]).
    pub fn frozen_len(&self, options: FreezeOptions) -> Result<usize, FreezeError> {
        self.learner().frozen_len_tagged(options, Some(self.action_tag_count()))
    }

    /// Writes the frozen state-action model into `out` and returns its length (see
    /// [`Learner::freeze_into`]).
    pub fn freeze_into(
        &self,
        options: FreezeOptions,
        out: &mut [u8],
        scratch: &mut [f64],
    ) -> Result<usize, FreezeError> {
        self.learner().freeze_tagged(options, Some(self.action_tag_count()), out, scratch)
    }
}
