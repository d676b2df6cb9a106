//! Reading a frozen model straight from bytes (for example `include_bytes!` in flash).

use crate::error::{ModelError, PredictError, Section};
use crate::frozen::format::{CHECKSUM_LEN, CRC, Layout, ModelHeader};
use crate::kernel::{ActionKernel, AnyKernel, InputScaling, Kernel, pair_statistic_le};
use crate::linalg::{LeRows, PackedRows, backward_solve_transposed, forward_solve, quadratic_form};
use crate::scalar::{Real, ScalarKind};

/// A validated model borrowing its bytes: the dictionary, weights and factors are read in
/// place on every query, never copied. Only the header and the 2·D scaling values are
/// decoded into the struct.
#[derive(Clone, Copy, Debug)]
pub struct FrozenModel<'a, T: Real, const D: usize> {
    header: ModelHeader,
    kernel: AnyKernel<T>,
    action_kernel: ActionKernel<T>,
    scaling: InputScaling<T, D>,
    dictionary: &'a [u8],
    actions: &'a [u8],
    weights: &'a [u8],
    cholesky: &'a [u8],
    covariance: &'a [u8],
}

fn values<T: Real>(bytes: &[u8]) -> impl Iterator<Item = T> + '_ {
    bytes.chunks_exact(T::BYTES).map(|raw| T::read_le(raw).unwrap_or(T::ZERO))
}

fn all_finite<T: Real>(bytes: &[u8], section: Section) -> Result<(), ModelError> {
    if values::<T>(bytes).all(|v| v.is_finite()) { Ok(()) } else { Err(ModelError::NonFinite(section)) }
}

fn finite<T: Real>(v: T) -> Result<T, PredictError> {
    if v.is_finite() { Ok(v) } else { Err(PredictError::NonFiniteResult) }
}

/// The smallest Cholesky pivot a model with variance factors may have, relative to its
/// largest, for the scalar type its values are stored in.
///
/// A small pivot ratio r makes a variance query's triangular solves and quadratic form
/// amplify rounding, steeply in 1/r. In `f32` the bound is measured (`cargo test --release -p
/// gptd-core --test f32_accuracy -- --nocapture` at commit ce3ead2, before the bound
/// existed: 88-D dictionaries of about 300 points made ill-conditioned by near-duplicate
/// states, each model's f32 variances against its own f64 ones): within 8.1·10⁻⁶ of k(x,x) for
/// r ≥ 1.0·10⁻⁴, up to 1.5·10⁻⁴ at r ≈ 4·10⁻⁵, and up to 1.5·10⁻² at r ≈ 10⁻⁵, where some
/// variances came back as 0 inside the [`crate::learner::VARIANCE_SLACK`] screen; 10⁻⁴ is
/// that knee. (Until this bound, f32 files down to 10⁻¹² loaded; they are refused now, under
/// the same format version.) The bound is necessary, not sufficient: on the host
/// simulator's arm states with every state admitted (ν = 0), f32 variances were off by up to
/// 4.8·10⁻⁴ of k(x,x) at r = 3.5·10⁻³ and 1.1·10⁻² at r = 2·10⁻⁴, so a freezer that ships
/// f32 variances should compare them with the f64 model's, as `octo train
/// --freeze-variance` does.
///
/// In `f64` the bound is 10⁻⁹, also measured (`cargo test --release -p gptd-core --test
/// f64_accuracy -- --nocapture` at commit 3574e5a, when the bound was still the format's
/// earlier 10⁻¹²: the same dictionaries, each model's f64 variances against a double-double
/// evaluation of the same stored values). f64 learning itself stays far above it: its growth
/// floor stops admitting near-duplicates below r ≈ 4·10⁻⁸, and learned models answer within
/// 2.4·10⁻¹⁵ of k(x,x). Smaller r was reached with files whose factor was computed in
/// double-double: within 2.1·10⁻¹⁵ of k(x,x) at r ≈ 4·10⁻⁸, 1.9·10⁻¹³ at r ≈ 4·10⁻⁹, 2.2·10⁻⁹
/// at r ≈ 4·10⁻¹⁰, 2.9·10⁻⁵ at r ≈ 4·10⁻¹¹ (relative errors up to 5 %), and 0.14 at r ≈
/// 4·10⁻¹², where up to 29 % of the queries were refused as [`PredictError::PrecisionLoss`]
/// and some variances came back as 0 though the exact value is above 10⁻⁶·k(x,x); at r ≈
/// 10⁻¹² they were off by about k(x,x). The error grows about as r⁻⁴ in the knee, between
/// r ≈ 4·10⁻⁹ and 4·10⁻¹⁰; at the bound of 10⁻⁹ it is at most 2.0·10⁻¹¹ of k(x,x) (files
/// at r ≈ 1.0–1.7·10⁻⁹, which the test keeps in its sweep and holds within 10⁻¹⁰). (f64
/// files with 10⁻¹² ≤ r < 10⁻⁹, which loaded before, are refused now under the same format
/// version. The learners here stay far from them, but the growth floor bounds r only
/// relative to √(k_min/k_max) over the dictionary, so a dictionary whose prior variances
/// span many decades can come nearer.)
pub const fn min_relative_pivot(scalar: ScalarKind) -> f64 {
    match scalar {
        ScalarKind::F32 => 1e-4,
        ScalarKind::F64 => 1e-9,
    }
}

/// Validates a model file completely without committing to a scalar type or dimension:
/// header, exact length, CRC-32, and every stored value (finite; scales non-zero; action tags
/// below the action count; Cholesky pivots positive and at least [`min_relative_pivot`] times
/// the largest; covariance diagonal non-negative).
/// [`FrozenModel::parse`] runs the same checks; this is for tools that only inspect files.
pub fn validate(bytes: &[u8]) -> Result<(ModelHeader, Layout), ModelError> {
    let header = ModelHeader::parse(bytes)?;
    let layout = header.layout()?;
    if bytes.len() < layout.total {
        return Err(ModelError::Truncated { needed: layout.total, found: bytes.len() });
    }
    if bytes.len() > layout.total {
        return Err(ModelError::TrailingBytes { expected: layout.total, found: bytes.len() });
    }
    let raw = &bytes[layout.checksum..layout.checksum + CHECKSUM_LEN];
    let stored = u32::from_le_bytes([raw[0], raw[1], raw[2], raw[3]]);
    let computed = CRC.checksum(&bytes[..layout.checksum]);
    if stored != computed {
        return Err(ModelError::BadChecksum { stored, computed });
    }
    match header.scalar {
        ScalarKind::F32 => check_values::<f32>(bytes, &header, &layout)?,
        ScalarKind::F64 => check_values::<f64>(bytes, &header, &layout)?,
    }
    Ok((header, layout))
}

/// The smallest and the largest diagonal entry of the packed Cholesky factor of an
/// m-point dictionary.
fn pivot_range<T: Real>(l: &LeRows<'_>, m: usize) -> (T, T) {
    let (mut smallest, mut largest) = (T::MAX, T::ZERO);
    for i in 0..m {
        let p = PackedRows::<T>::diagonal(l, i);
        smallest = if p < smallest { p } else { smallest };
        largest = largest.max_of(p);
    }
    (smallest, largest)
}

/// The relative pivot r of a model file with variance factors (its smallest Cholesky pivot
/// over its largest, in f64 whatever the stored type), after validating it completely as
/// [`validate`] does; `None` for a mean-only model. [`min_relative_pivot`] is the least r
/// a file of its scalar type may have, so r says how far a model is from being refused.
/// The parser compares in the stored type (the bound rounded to it, times the largest
/// pivot, rounded), which spares an f32 target f64 division: every file with r at least
/// the bound loads, and a file that loads has r within 10⁻⁷ of it (relatively) or above.
pub fn relative_pivot(bytes: &[u8]) -> Result<Option<f64>, ModelError> {
    let (header, layout) = validate(bytes)?;
    if !header.has_variance {
        return Ok(None);
    }
    fn ratio<T: Real>(cholesky: &[u8], m: usize) -> f64 {
        let (smallest, largest) = pivot_range::<T>(&LeRows::new(cholesky), m);
        smallest.to_f64() / largest.to_f64()
    }
    let (cholesky, m) = (&bytes[layout.cholesky..layout.covariance], header.dictionary_len as usize);
    Ok(Some(match header.scalar {
        ScalarKind::F32 => ratio::<f32>(cholesky, m),
        ScalarKind::F64 => ratio::<f64>(cholesky, m),
    }))
}

fn check_values<T: Real>(bytes: &[u8], header: &ModelHeader, layout: &Layout) -> Result<(), ModelError> {
    // The header's f64 kernel parameters must stay valid in the file's scalar type (an
    // amplitude of 1e-50 is 0 in f32).
    header.kernel.narrowed::<T>().validate().map_err(|_| ModelError::InvalidKernel)?;
    if header.state_action {
        let cross = ActionKernel { cross: T::from_f64(header.action_cross) };
        cross.validate().map_err(|_| ModelError::InvalidKernel)?;
    }
    let scaling = &bytes[layout.scaling..layout.dictionary];
    all_finite::<T>(scaling, Section::Scaling)?;
    let d = header.dimension as usize;
    if values::<T>(&scaling[d * T::BYTES..]).any(|s| s == T::ZERO) {
        return Err(ModelError::OutOfRange(Section::Scaling));
    }
    all_finite::<T>(&bytes[layout.dictionary..layout.actions], Section::Dictionary)?;
    let tags_ok = bytes[layout.actions..layout.weights]
        .chunks_exact(4)
        .all(|raw| u32::from_le_bytes([raw[0], raw[1], raw[2], raw[3]]) < header.action_count);
    if !tags_ok {
        return Err(ModelError::OutOfRange(Section::Actions));
    }
    all_finite::<T>(&bytes[layout.weights..layout.cholesky], Section::Weights)?;
    if header.has_variance {
        let cholesky = &bytes[layout.cholesky..layout.covariance];
        let covariance = &bytes[layout.covariance..layout.checksum];
        all_finite::<T>(cholesky, Section::Cholesky)?;
        all_finite::<T>(covariance, Section::Covariance)?;
        let m = header.dictionary_len as usize;
        let (l, s) = (LeRows::new(cholesky), LeRows::new(covariance));
        // Pivots must be positive, and not negligible next to the largest, or the variances
        // would be noise (or overflow). The bound depends on the stored type, as rounding
        // does (see `min_relative_pivot`).
        let (smallest, largest) = pivot_range::<T>(&l, m);
        if !(smallest > T::ZERO && smallest >= T::from_f64(min_relative_pivot(T::KIND)) * largest) {
            return Err(ModelError::OutOfRange(Section::Cholesky));
        }
        if (0..m).any(|i| PackedRows::<T>::diagonal(&s, i) < T::ZERO) {
            return Err(ModelError::OutOfRange(Section::Covariance));
        }
    }
    Ok(())
}

impl<'a, T: Real, const D: usize> FrozenModel<'a, T, D> {
    /// Validates `bytes` completely and wraps them.
    ///
    /// Checks, in order: header (magic, version, scalar code, flags, shape, kernel, and the
    /// task fingerprint's 8 bytes if flag bit 3 announces them), that the
    /// scalar type is `T` and the dimension is `D`, the exact length, the CRC-32, then every
    /// stored value: all finite, scales non-zero, action tags below the action count, Cholesky
    /// pivots positive and at least [`min_relative_pivot`] times the largest, covariance
    /// diagonal non-negative. Any failure is a [`ModelError`].
    ///
    /// `bytes` must be exactly the model (see the [format docs](crate::frozen::format) for
    /// slicing one out of a larger flash partition).
    pub fn parse(bytes: &'a [u8]) -> Result<Self, ModelError> {
        let header = ModelHeader::parse(bytes)?;
        if header.scalar != T::KIND {
            return Err(ModelError::ScalarMismatch { expected: T::KIND.code(), found: header.scalar.code() });
        }
        if header.dimension as usize != D {
            // A D beyond u32 cannot match any file; report it saturated.
            return Err(ModelError::DimensionMismatch {
                expected: u32::try_from(D).unwrap_or(u32::MAX),
                found: header.dimension,
            });
        }
        let layout = validate(bytes)?.1;
        let scaling_bytes = &bytes[layout.scaling..layout.dictionary];
        let mut scaling = InputScaling::<T, D>::identity();
        for (i, v) in values::<T>(&scaling_bytes[..D * T::BYTES]).enumerate() {
            scaling.offset[i] = v;
        }
        for (i, v) in values::<T>(&scaling_bytes[D * T::BYTES..]).enumerate() {
            scaling.scale[i] = v;
        }
        let dictionary = &bytes[layout.dictionary..layout.actions];
        let actions = &bytes[layout.actions..layout.weights];
        let weights = &bytes[layout.weights..layout.cholesky];
        let cholesky = &bytes[layout.cholesky..layout.covariance];
        let covariance = &bytes[layout.covariance..layout.checksum];
        let kernel = header.kernel.narrowed::<T>();
        let action_kernel = ActionKernel { cross: T::from_f64(header.action_cross) };
        Ok(FrozenModel { header, kernel, action_kernel, scaling, dictionary, actions, weights, cholesky, covariance })
    }

    /// The decoded header.
    pub fn header(&self) -> &ModelHeader {
        &self.header
    }

    /// The state kernel, in `T`.
    pub fn kernel(&self) -> &AnyKernel<T> {
        &self.kernel
    }

    /// The input scaling.
    pub fn scaling(&self) -> &InputScaling<T, D> {
        &self.scaling
    }

    /// Dictionary size m.
    pub fn len(&self) -> usize {
        self.header.dictionary_len as usize
    }

    /// Always false: a valid model has at least one dictionary point.
    pub fn is_empty(&self) -> bool {
        false
    }

    fn row_bytes(&self) -> impl Iterator<Item = &'a [u8]> {
        self.dictionary.chunks_exact(D * T::BYTES)
    }

    fn tag(&self, i: usize) -> u32 {
        self.actions.get(4 * i..4 * i + 4).map(|raw| u32::from_le_bytes([raw[0], raw[1], raw[2], raw[3]])).unwrap_or(0)
    }

    fn scaled(&self, x: &[T; D]) -> Result<[T; D], PredictError> {
        let mut s = [T::ZERO; D];
        if self.scaling.apply(x, &mut s) { Ok(s) } else { Err(PredictError::NonFiniteInput) }
    }

    /// k(s, s) of a scaled input (the action kernel is 1 at equal actions).
    fn prior_of(&self, s: &[T; D]) -> T {
        self.kernel.of_statistic(crate::kernel::pair_statistic(self.kernel.statistic(), s, s))
    }

    /// k(x̃_i, s) for every dictionary point, with the action factor for `action`.
    fn kernel_terms<'s>(&'s self, s: &'s [T; D], action: Option<u32>) -> impl Iterator<Item = T> + 's {
        let stat = self.kernel.statistic();
        self.row_bytes().enumerate().map(move |(i, row)| {
            let k = self.kernel.of_statistic(pair_statistic_le(stat, s, row));
            match action {
                Some(a) => {
                    let tag = self.tag(i);
                    if tag == a { k } else { k * self.action_kernel.cross }
                }
                None => k,
            }
        })
    }

    fn mean_of(&self, s: &[T; D], action: Option<u32>) -> T {
        let mut acc = [T::ZERO; 4];
        for (i, (k, w)) in self.kernel_terms(s, action).zip(values::<T>(self.weights)).enumerate() {
            acc[i % 4] += w * k;
        }
        (acc[0] + acc[1]) + (acc[2] + acc[3])
    }

    /// Posterior mean V̂(x) of a state-value model: m kernel evaluations, no scratch memory.
    /// Never returns NaN or infinity: such a result is [`PredictError::NonFiniteResult`].
    pub fn value(&self, x: &[T; D]) -> Result<T, PredictError> {
        if self.header.state_action {
            return Err(PredictError::WrongKind);
        }
        let s = self.scaled(x)?;
        finite(self.mean_of(&s, None))
    }

    /// Posterior mean Q̂(x, action) of a state-action model.
    pub fn q_value(&self, x: &[T; D], action: usize) -> Result<T, PredictError> {
        if !self.header.state_action {
            return Err(PredictError::WrongKind);
        }
        if action >= self.header.action_count as usize {
            return Err(PredictError::InvalidAction);
        }
        let s = self.scaled(x)?;
        finite(self.mean_of(&s, Some(action as u32)))
    }

    fn variance_of(&self, s: &[T; D], action: Option<u32>, scratch: &mut [T]) -> Result<T, PredictError> {
        if !self.header.has_variance {
            return Err(PredictError::NoVariance);
        }
        let m = self.len();
        let buf = scratch.get_mut(..m).ok_or(PredictError::ScratchTooSmall { needed: m })?;
        for (b, k) in buf.iter_mut().zip(self.kernel_terms(s, action)) {
            *b = k;
        }
        let self_k = self.prior_of(s);
        let l = LeRows::new(self.cholesky);
        forward_solve::<T, _>(&l, m, buf);
        let delta = self_k - crate::linalg::dot(buf, buf);
        backward_solve_transposed::<T, _>(&l, m, buf);
        let spread = quadratic_form::<T, _>(&LeRows::new(self.covariance), m, buf);
        match crate::learner::posterior_variance(delta, spread, self_k) {
            Ok(Some(variance)) => Ok(variance),
            Ok(None) => Err(PredictError::PrecisionLoss),
            Err(()) => Err(PredictError::NonFiniteResult),
        }
    }

    /// The prior variance k(x, x) at `x` (of V(x), or of Q(x, a) for any action a): what the
    /// posterior variance falls from as the model learns, so that the ratio of the two says
    /// how much of the prior's uncertainty is left. Needs no variance factors.
    pub fn prior_variance(&self, x: &[T; D]) -> Result<T, PredictError> {
        finite(self.prior_of(&self.scaled(x)?))
    }

    /// Posterior variance P(x) of a state-value model; needs a scratch slice of at least m
    /// values and about 1.5·m² multiply-adds.
    pub fn variance(&self, x: &[T; D], scratch: &mut [T]) -> Result<T, PredictError> {
        if self.header.state_action {
            return Err(PredictError::WrongKind);
        }
        let s = self.scaled(x)?;
        self.variance_of(&s, None, scratch)
    }

    /// Posterior variance of Q(x, action) of a state-action model (scratch ≥ m values).
    pub fn q_variance(&self, x: &[T; D], action: usize, scratch: &mut [T]) -> Result<T, PredictError> {
        if !self.header.state_action {
            return Err(PredictError::WrongKind);
        }
        if action >= self.header.action_count as usize {
            return Err(PredictError::InvalidAction);
        }
        let s = self.scaled(x)?;
        self.variance_of(&s, Some(action as u32), scratch)
    }

    /// Weight α_i of dictionary point `i` (`None` for i ≥ m).
    pub fn weight(&self, i: usize) -> Option<T> {
        // Checked: a wrapped offset would silently read another entry.
        let at = i.checked_mul(T::BYTES)?;
        self.weights.get(at..).and_then(T::read_le)
    }

    /// Dictionary point `i` (scaled coordinate `j`; `None` for i ≥ m or j ≥ D).
    pub fn dictionary_value(&self, i: usize, j: usize) -> Option<T> {
        if j >= D {
            return None;
        }
        let at = i.checked_mul(D)?.checked_add(j)?.checked_mul(T::BYTES)?;
        self.dictionary.get(at..).and_then(T::read_le)
    }
}
