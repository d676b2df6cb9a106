//! Small error enums, one per kind of operation, each with `Display`.

use core::fmt;

/// An invalid learner, kernel or scaling parameter.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ConfigError {
    /// The discount γ is not in [0, 1].
    Discount,
    /// The noise variance σ² is not finite and positive (or, with Monte-Carlo noise, σ⁴
    /// overflows).
    NoiseVariance,
    /// The ALD threshold ν is not finite and non-negative.
    AldThreshold,
    /// The kernel parameters are out of range.
    Kernel,
    /// An input-scaling offset is not finite, or a scale is zero or not finite.
    Scaling,
    /// The action-kernel cross-correlation is not in [0, 1).
    ActionKernel,
    /// A state-action learner needs at least one action.
    ActionCount,
}

impl fmt::Display for ConfigError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            ConfigError::Discount => "discount factor must lie in [0, 1]",
            ConfigError::NoiseVariance => {
                "noise variance must be finite and positive (with Monte-Carlo noise, its square finite too)"
            }
            ConfigError::AldThreshold => "ALD threshold must be finite and non-negative",
            ConfigError::Kernel => "kernel parameters are out of range",
            ConfigError::Scaling => "input scaling needs finite offsets and finite non-zero scales",
            ConfigError::ActionKernel => "action-kernel cross-correlation must lie in [0, 1)",
            ConfigError::ActionCount => "a state-action learner needs at least one action",
        })
    }
}

impl core::error::Error for ConfigError {}

/// A learning step or a posterior query that could not be carried out.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LearnError {
    /// The learner's configuration is invalid.
    Config(ConfigError),
    /// An input (state, reward) is NaN or infinite, before or after scaling.
    NonFiniteInput,
    /// `observe` was called with no episode running.
    NoActiveEpisode,
    /// An action index does not fit the model, or a state-value call was made on a
    /// state-action learner (or the reverse).
    InvalidAction,
    /// The storage handed out buffers of inconsistent lengths, or buffers shorter than the
    /// dictionary (a [`crate::Storage`] whose views change between calls).
    Storage,
    /// The step would have produced a non-finite quantity (a numerically broken
    /// configuration, for example unscaled inputs with a tiny noise variance, or a reward so
    /// large that the updated mean would overflow).
    ///
    /// Every quantity is checked before the first write, so after this error (as after any
    /// other error from a learning step) the dictionary, its factor, the posterior (μ̃, S̃,
    /// the MC-GPTD gain), the carried-over coefficients, the running episode and the counters
    /// are exactly as before the call, and the episode can go on. Only
    /// `last_observation_row` is cleared.
    NumericalFailure,
    /// Rounding has outgrown the answer: a variance outside [0, k(x,x)] by more than
    /// [`crate::learner::VARIANCE_SLACK`]·k(x,x), in a query or for a point joining the
    /// dictionary, or a dictionary variance S̃_ii that an update would drive that far below
    /// zero. Exact arithmetic rules all of them out. It happens when the dictionary is
    /// ill-conditioned for the floating-point type: in `f32` with an ALD threshold ν small
    /// against k(x,x), in `f64` with ν = 0 and a wide Gaussian kernel, for example. Use a
    /// larger ν (or `f64`, if the learner is `f32`).
    ///
    /// From a query, it refuses that answer only: a large coefficient vector can amplify the
    /// rounding of one quadratic form while S̃ is still sound. From a learning step, which
    /// leaves the model as it was like [`LearnError::NumericalFailure`], it shows S̃ as a whole
    /// to have lost its definiteness, so no answer of the model is to be trusted: the learner
    /// then refuses every learning step, query and freeze with this error until
    /// [`crate::Learner::reset`] ([`crate::Learner::precision_lost`] tells).
    PrecisionLoss,
}

impl fmt::Display for LearnError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            LearnError::Config(e) => write!(f, "invalid learner configuration: {e}"),
            LearnError::NonFiniteInput => f.write_str("input contains NaN or infinite values"),
            LearnError::NoActiveEpisode => f.write_str("no episode is running: call start_episode first"),
            LearnError::InvalidAction => f.write_str("action index out of range or wrong learner kind"),
            LearnError::Storage => f.write_str("storage buffers have inconsistent lengths"),
            LearnError::NumericalFailure => {
                f.write_str("update produced a non-finite value; check input scaling and noise variance")
            }
            LearnError::PrecisionLoss => f.write_str(
                "posterior variance left [0, prior] by more than rounding allows: precision lost \
                 (a larger ALD threshold, or f64 for an f32 learner)",
            ),
        }
    }
}

impl core::error::Error for LearnError {}

impl From<ConfigError> for LearnError {
    fn from(e: ConfigError) -> Self {
        LearnError::Config(e)
    }
}

/// The header field of a [`ModelError::InvalidShape`], with the value found.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ShapeField {
    /// The input dimension (must be at least 1).
    Dimension(u32),
    /// The dictionary size (must be 1 to 65535).
    DictionaryLen(u32),
    /// The action count (1 to 65535 for a state-action model, 0 for a state-value model).
    ActionCount {
        /// The count found.
        found: u32,
        /// Whether the flags say state-action.
        state_action: bool,
    },
}

/// Which section after the header a [`ModelError`] refers to (the header's own faults have
/// variants of their own).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Section {
    /// The input scaling (offsets and scales).
    Scaling,
    /// The dictionary points.
    Dictionary,
    /// The action tags of a state-action model.
    Actions,
    /// The weights α.
    Weights,
    /// The packed Cholesky factor of the dictionary Gram matrix.
    Cholesky,
    /// The packed posterior covariance of the dictionary values.
    Covariance,
}

impl fmt::Display for Section {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Section::Scaling => "input scaling",
            Section::Dictionary => "dictionary",
            Section::Actions => "action tags",
            Section::Weights => "weights",
            Section::Cholesky => "Cholesky factor",
            Section::Covariance => "posterior covariance",
        })
    }
}

/// A model file that cannot be used.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ModelError {
    /// Fewer bytes than the header or the declared contents need.
    Truncated {
        /// Bytes the file must have.
        needed: usize,
        /// Bytes it has.
        found: usize,
    },
    /// More bytes than the declared contents.
    TrailingBytes {
        /// Bytes the file should have.
        expected: usize,
        /// Bytes it has.
        found: usize,
    },
    /// The first eight bytes are not the format's magic.
    BadMagic,
    /// A format version this build cannot read.
    UnsupportedVersion(u16),
    /// An unknown scalar-type code.
    UnknownScalar(u8),
    /// The file's scalar type differs from the one requested.
    ScalarMismatch {
        /// The requested type's size in bytes.
        expected: u8,
        /// The file's.
        found: u8,
    },
    /// The file's input dimension differs from the one requested.
    DimensionMismatch {
        /// The requested dimension.
        expected: u32,
        /// The file's.
        found: u32,
    },
    /// Reserved flag bits are set (the value is the whole flag byte).
    UnknownFlags(u8),
    /// The reserved header bytes 25..28 are not zero.
    ReservedBytes,
    /// An unknown kernel code.
    UnknownKernel(u8),
    /// Kernel parameters out of range.
    InvalidKernel,
    /// The header's discount factor is not in [0, 1].
    InvalidDiscount,
    /// A header field that gives the model an impossible shape.
    InvalidShape(ShapeField),
    /// Declared sizes overflow the address space.
    TooLarge,
    /// The stored CRC-32 does not match the contents.
    BadChecksum {
        /// The stored checksum.
        stored: u32,
        /// The checksum of the contents.
        computed: u32,
    },
    /// A NaN or infinite value.
    NonFinite(Section),
    /// A value outside its valid range (zero scale, action tag ≥ action count, Cholesky
    /// pivot not positive or below [`crate::frozen::min_relative_pivot`] of the largest,
    /// negative variance).
    OutOfRange(Section),
    /// The request does not fit the model kind (for example a Q-value from a state-value model).
    WrongKind,
}

impl fmt::Display for ModelError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ModelError::Truncated { needed, found } => {
                write!(f, "model file truncated: needs {needed} bytes, has {found}")
            }
            ModelError::TrailingBytes { expected, found } => {
                write!(f, "model file has trailing bytes: expected {expected}, has {found}")
            }
            ModelError::BadMagic => f.write_str("not a GPTD model file (bad magic)"),
            ModelError::UnsupportedVersion(v) => write!(f, "unsupported model format version {v}"),
            ModelError::UnknownScalar(c) => write!(f, "unknown scalar type code {c}"),
            ModelError::ScalarMismatch { expected, found } => {
                write!(f, "model stores {}-byte scalars, {}-byte scalars were requested", found, expected)
            }
            ModelError::DimensionMismatch { expected, found } => {
                write!(f, "model input dimension is {found}, expected {expected}")
            }
            ModelError::UnknownFlags(b) => write!(f, "reserved flag bits set: {b:#04x}"),
            ModelError::ReservedBytes => f.write_str("reserved header bytes are not zero"),
            ModelError::UnknownKernel(c) => write!(f, "unknown kernel code {c}"),
            ModelError::InvalidKernel => f.write_str("kernel parameters are out of range"),
            ModelError::InvalidDiscount => f.write_str("the discount factor in the header is not in [0, 1]"),
            ModelError::InvalidShape(ShapeField::Dimension(d)) => {
                write!(f, "invalid model shape: input dimension {d} (must be at least 1)")
            }
            ModelError::InvalidShape(ShapeField::DictionaryLen(m)) => {
                write!(f, "invalid model shape: dictionary size {m} (must be 1 to 65535)")
            }
            ModelError::InvalidShape(ShapeField::ActionCount { found, state_action: true }) => {
                write!(f, "invalid model shape: action count {found} (a state-action model needs 1 to 65535)")
            }
            ModelError::InvalidShape(ShapeField::ActionCount { found, state_action: false }) => {
                write!(f, "invalid model shape: action count {found} (a state-value model records 0)")
            }
            ModelError::TooLarge => f.write_str("declared model size overflows"),
            ModelError::BadChecksum { stored, computed } => {
                write!(f, "checksum mismatch: stored {stored:#010x}, computed {computed:#010x}")
            }
            ModelError::NonFinite(s) => write!(f, "NaN or infinite value in the {s}"),
            ModelError::OutOfRange(Section::Cholesky) => f.write_str(
                "value out of range in the Cholesky factor (a pivot that is not positive, or too small beside the \
                 largest for the stored type: 1e-4 of it in f32, 1e-9 in f64)",
            ),
            ModelError::OutOfRange(s) => write!(f, "value out of range in the {s}"),
            ModelError::WrongKind => f.write_str("operation does not fit this kind of model"),
        }
    }
}

impl core::error::Error for ModelError {}

/// A prediction from a frozen model that could not be made.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PredictError {
    /// The input contains NaN or infinite values.
    NonFiniteInput,
    /// The caller's scratch buffer is shorter than the dictionary.
    ScratchTooSmall {
        /// The length needed.
        needed: usize,
    },
    /// The model carries no variance factors.
    NoVariance,
    /// A state-value query on a state-action model or the reverse.
    WrongKind,
    /// An action index ≥ the model's action count.
    InvalidAction,
    /// The result is NaN or infinite: the model's values overflow for this input (for
    /// example a huge input under a polynomial kernel).
    NonFiniteResult,
    /// The variance came out outside [0, k(x,x)] by more than
    /// [`crate::learner::VARIANCE_SLACK`]·k(x,x): the stored factors are too ill-conditioned
    /// for this floating-point precision (freeze to `f64`, or learn with a larger ν).
    PrecisionLoss,
}

impl fmt::Display for PredictError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            PredictError::NonFiniteInput => f.write_str("input contains NaN or infinite values"),
            PredictError::ScratchTooSmall { needed } => {
                write!(f, "scratch buffer too small: {needed} values needed")
            }
            PredictError::NoVariance => f.write_str("model was frozen without variance factors"),
            PredictError::WrongKind => f.write_str("query does not fit this kind of model"),
            PredictError::InvalidAction => f.write_str("action index out of range"),
            PredictError::NonFiniteResult => f.write_str("prediction is NaN or infinite"),
            PredictError::PrecisionLoss => {
                f.write_str("variance left [0, prior] by more than rounding allows: precision lost")
            }
        }
    }
}

impl core::error::Error for PredictError {}

/// Freezing a learner into a byte buffer failed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FreezeError {
    /// The output buffer is too small.
    BufferTooSmall {
        /// Bytes needed.
        needed: usize,
    },
    /// The f64 scratch buffer is shorter than the dictionary.
    ScratchTooSmall {
        /// Values needed.
        needed: usize,
    },
    /// The learner has an empty dictionary: there is nothing to freeze.
    EmptyDictionary,
    /// A weight or factor is not finite (or does not fit the output scalar type).
    NonFinite,
    /// The declared model size overflows `usize`.
    TooLarge,
    /// The learner's storage handed out buffers shorter than its dictionary.
    Storage,
    /// A learning step has reported [`LearnError::PrecisionLoss`], so the model is not
    /// frozen. This is the learner's latch, not a test of the model: a model whose loss no
    /// step has yet shown freezes, and its variance queries then apply the same screen
    /// ([`PredictError::PrecisionLoss`]); its means are not screened.
    PrecisionLoss,
    /// [`Learner::freeze_into`](crate::Learner::freeze_into) was asked to write a state-value
    /// model of a state-action learner (the one inside a [`crate::GpSarsa`]), which only
    /// [`GpSarsa::freeze_into`](crate::GpSarsa::freeze_into) can freeze, with its actions.
    StateActionLearner,
    /// The written file would not pass [`crate::FrozenModel::parse`] (for example a Cholesky
    /// pivot that underflows in the output scalar type); the reason is the parser's.
    Invalid(ModelError),
}

impl fmt::Display for FreezeError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            FreezeError::BufferTooSmall { needed } => {
                write!(f, "output buffer too small: {needed} bytes needed")
            }
            FreezeError::ScratchTooSmall { needed } => {
                write!(f, "scratch buffer too small: {needed} values needed")
            }
            FreezeError::EmptyDictionary => f.write_str("cannot freeze a learner with an empty dictionary"),
            FreezeError::NonFinite => f.write_str("model contains values that are not finite in the output type"),
            FreezeError::TooLarge => f.write_str("model size overflows the address space"),
            FreezeError::Storage => f.write_str("learner storage is inconsistent with its dictionary"),
            FreezeError::PrecisionLoss => f.write_str("learner has lost precision: its model is not frozen"),
            FreezeError::StateActionLearner => {
                f.write_str("a state-action learner freezes only as a state-action model (GpSarsa::freeze_into)")
            }
            FreezeError::Invalid(e) => write!(f, "frozen model would not load: {e}"),
        }
    }
}

impl core::error::Error for FreezeError {}

/// Choosing an action failed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PolicyError<V, S> {
    /// The action set is empty.
    NoActions,
    /// Evaluating a value or Q-value failed.
    Value(V),
    /// The successor model failed.
    Successor(S),
    /// A score (r + γV̂) is NaN or infinite.
    NonFiniteScore,
}

impl<V: fmt::Display, S: fmt::Display> fmt::Display for PolicyError<V, S> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            PolicyError::NoActions => f.write_str("the action set is empty"),
            PolicyError::Value(e) => write!(f, "value evaluation failed: {e}"),
            PolicyError::Successor(e) => write!(f, "successor model failed: {e}"),
            PolicyError::NonFiniteScore => f.write_str("an action score is NaN or infinite"),
        }
    }
}

impl<V: fmt::Debug + fmt::Display, S: fmt::Debug + fmt::Display> core::error::Error for PolicyError<V, S> {}
