//! Online learning on the chip: an f32 GPTD learner with a fixed dictionary capacity in
//! statics, replaying a transition stream recorded on the host.
//!
//! Nothing of the learner is on the stack or in flash. Its two parts are statics in `.bss`
//! (RAM, zeroed at reset, no flash image):
//!
//! * the buffers ([`OnChipStorage`], an `ArrayStorage`, about 40 KiB at M = 64, d = 88), in a
//!   `static_cell::ConstStaticCell` const-initialised by `ArrayStorage::new()`): all-zero
//!   bits plus a `false` "taken" flag, so the static is in `.bss`, and nothing is built or
//!   copied at run time. The learner never reads a buffer entry it has not written, so the
//!   zeros only make the value valid;
//! * the learner itself (kernel, hyper-parameters, input scaling, counters: about 1.1 KiB) in
//!   a `static_cell::StaticCell` (uninitialised until [`with_learner`] first runs). It borrows
//!   the buffers for `'static` ([`OnChipLearner`] is `Learner<…, &'static mut ArrayStorage<…>,
//!   …>`; gptd-core implements `Storage` for `&mut S`) and is built on first use with the
//!   kernel and hyper-parameters `build.rs` read from `transitions.bin`.
//!
//! A learner that owns its storage can be const-initialised by `Learner::new` instead, but
//! that initialiser is not all zeros (identity scaling, config), so the whole object, buffers
//! included, lands in `.data` and its image costs as much flash as RAM (41.5 KiB at M = 64).
//! `cortex_m::singleton!` would not do for the buffers either: it evaluates its initialiser at
//! run time, and rustc/LLVM build the 40 KiB value in a stack temporary before moving it in.
//!
//! The `&'static mut` learner sits behind a `cortex_m::interrupt::Mutex<RefCell<…>>` (all
//! zeros while empty, so also `.bss`): a safe `static` that an interrupt handler could share;
//! each call holds the critical section for one learning step.

use core::cell::RefCell;
use core::sync::atomic::{AtomicUsize, Ordering};

use cortex_m::interrupt::{self, Mutex};
use gptd_core::{
    ArrayStorage, ConfigError, InputScaling, LearnError, Learner, LearnerConfig, Next, Polynomial, Posterior,
};
use static_cell::{ConstStaticCell, StaticCell};

use crate::D;
use crate::cost::Clock;
use crate::data::{Probe, RecordKind, Transitions};
use crate::embedded::{LEARN_CONFIG, LEARN_KERNEL, LEARN_M, LEARN_P};

/// The on-chip learner's buffers: dictionary, tags, packed triangles, work vectors.
pub type OnChipStorage = ArrayStorage<f32, D, LEARN_M, LEARN_P>;

/// The on-chip learner type: f32, the paper's polynomial kernel, borrowed array storage.
pub type OnChipLearner = Learner<f32, Polynomial<f32>, &'static mut OnChipStorage, D>;

/// The learner's buffers: zero-initialised, so in `.bss`; taken once, by the learner.
static STORAGE: ConstStaticCell<OnChipStorage> = ConstStaticCell::new(OnChipStorage::new());

/// The learner, built in place on first use (and then never moved).
static CELL: StaticCell<OnChipLearner> = StaticCell::new();

/// The learner once built, for [`with_learner`].
static LEARNER: Mutex<RefCell<Option<&'static mut OnChipLearner>>> = Mutex::new(RefCell::new(None));

/// Addresses of the learner and of its storage once built (0 before).
static LEARNER_AT: AtomicUsize = AtomicUsize::new(0);
static STORAGE_AT: AtomicUsize = AtomicUsize::new(0);

/// Bytes of RAM the storage occupies (the static the learner borrows).
pub const STORAGE_BYTES: usize = core::mem::size_of::<OnChipStorage>();

/// Bytes of RAM the learner occupies in all: its own static plus the storage it borrows.
pub const LEARNER_BYTES: usize = core::mem::size_of::<OnChipLearner>() + STORAGE_BYTES;

/// Where the learner and its storage are: (learner, storage) addresses, `None` until the
/// first [`with_learner`] built the learner.
pub fn addresses() -> Option<(usize, usize)> {
    match (LEARNER_AT.load(Ordering::Relaxed), STORAGE_AT.load(Ordering::Relaxed)) {
        (0, _) | (_, 0) => None,
        at => Some(at),
    }
}

/// Why a replay step failed.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum ReplayError {
    /// The learner is already borrowed (a re-entrant call).
    Busy,
    /// The learner's storage or cell was already taken, so the learner could not be built
    /// (cannot happen: only the first [`with_learner`] takes them).
    StorageTaken,
    /// The file's learner parameters differ from the compiled-in constants (stale build).
    ConfigMismatch,
    /// The file's capacity differs from the compiled-in `LEARN_M`.
    Capacity {
        /// Capacity in the file.
        file: usize,
        /// Compiled-in capacity.
        firmware: usize,
    },
    /// The scaling in the file is invalid, or the dictionary was not empty.
    Scaling(ConfigError),
    /// A learning step failed at record `index`.
    Step {
        /// Record index.
        index: usize,
        /// The learner's error.
        error: LearnError,
    },
}

impl core::fmt::Display for ReplayError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            ReplayError::Busy => f.write_str("learner already borrowed"),
            ReplayError::StorageTaken => f.write_str("learner storage already taken"),
            ReplayError::ConfigMismatch => {
                f.write_str("transitions.bin parameters differ from the compiled-in learner")
            }
            ReplayError::Capacity { file, firmware } => {
                write!(f, "transitions.bin capacity {file}, firmware learner capacity {firmware}")
            }
            ReplayError::Scaling(e) => write!(f, "input scaling: {e}"),
            ReplayError::Step { index, error } => write!(f, "record {index}: {error}"),
        }
    }
}

/// Runs `f` on the learner inside a critical section, building the learner on first use.
pub fn with_learner<R>(f: impl FnOnce(&mut OnChipLearner) -> R) -> Result<R, ReplayError> {
    interrupt::free(|cs| {
        let mut slot = LEARNER.borrow(cs).try_borrow_mut().map_err(|_| ReplayError::Busy)?;
        let l: &mut OnChipLearner = match &mut *slot {
            Some(l) => l,
            empty => empty.insert(install()?),
        };
        Ok(f(l))
    })
}

/// Takes the storage and builds the learner around it (once).
///
/// Cold and not inlined, so that the learner under construction (about 1.1 KiB) does not
/// widen the frame of every caller of [`with_learner`].
#[cold]
#[inline(never)]
fn install() -> Result<&'static mut OnChipLearner, ReplayError> {
    let storage = STORAGE.try_take().ok_or(ReplayError::StorageTaken)?;
    STORAGE_AT.store(core::ptr::from_mut(storage) as usize, Ordering::Relaxed);
    let learner =
        CELL.try_init_with(|| Learner::new(LEARN_KERNEL, LEARN_CONFIG, storage)).ok_or(ReplayError::StorageTaken)?;
    LEARNER_AT.store(core::ptr::from_mut(learner) as usize, Ordering::Relaxed);
    Ok(learner)
}

/// Checks the file against the compiled-in learner and installs its input scaling.
///
/// Not inlined: its 2·88-value scaling copies then live in a frame of their own, popped
/// before the replay, instead of widening the caller's frame for the whole run.
#[inline(never)]
pub fn configure(file: &Transitions<'_>) -> Result<(), ReplayError> {
    if file.capacity != LEARN_M {
        return Err(ReplayError::Capacity { file: file.capacity, firmware: LEARN_M });
    }
    let expect: LearnerConfig<f32> = LEARN_CONFIG;
    let [offset, amplitude, discount, noise_variance, ald_threshold] = file.params;
    let same = |a: f32, b: f32| a.to_bits() == b.to_bits();
    let noise_code = match expect.noise {
        gptd_core::NoiseModel::Deterministic => 0,
        gptd_core::NoiseModel::MonteCarlo => 1,
    };
    let matches = same(offset, LEARN_KERNEL.offset)
        && same(amplitude, LEARN_KERNEL.amplitude)
        && file.degree == LEARN_KERNEL.degree
        && same(discount, expect.discount)
        && same(noise_variance, expect.noise_variance)
        && same(ald_threshold, expect.ald_threshold)
        && file.noise == noise_code;
    if !matches {
        return Err(ReplayError::ConfigMismatch);
    }
    let (offset, scale) = file.scaling();
    let scaling = InputScaling::new(offset, scale).map_err(ReplayError::Scaling)?;
    with_learner(|l| l.set_scaling(scaling))?.map_err(ReplayError::Scaling)
}

/// Instruction counts of the learning steps of a replay.
#[derive(Clone, Copy, Debug, Default)]
pub struct StepCosts {
    /// Steps (episode starts and transitions) executed.
    pub steps: u64,
    /// Their total instructions.
    pub total: u64,
    /// The most expensive step.
    pub max: u64,
    /// Transitions taken with a full dictionary (m = M): the steady-state cost.
    pub full_steps: u64,
    /// Their total instructions.
    pub full_total: u64,
}

impl StepCosts {
    fn add(&mut self, n: u64, full: bool) {
        self.steps += 1;
        self.total += n;
        self.max = self.max.max(n);
        if full {
            self.full_steps += 1;
            self.full_total += n;
        }
    }

    /// Mean instructions per step.
    pub fn mean(&self) -> u64 {
        self.total.checked_div(self.steps).unwrap_or(0)
    }

    /// Mean instructions per transition at full capacity.
    pub fn full_mean(&self) -> u64 {
        self.full_total.checked_div(self.full_steps).unwrap_or(0)
    }
}

/// Replays every record of `file` into the learner (after [`configure`]), timing each step.
#[inline(never)]
pub fn replay(file: &Transitions<'_>, clock: &Clock) -> Result<StepCosts, ReplayError> {
    let mut costs = StepCosts::default();
    let mut x = [0.0f32; D];
    for i in 0..file.records {
        let (kind, reward) = file.record(i, &mut x);
        let state = core::hint::black_box(&x);
        let full = with_learner(|l| l.len() == l.capacity())?;
        let (result, n) = clock.measure(|| {
            with_learner(|l| match kind {
                RecordKind::Start => l.start_episode(state).map(|_| ()),
                RecordKind::Step => l.observe(reward, Next::State(state)).map(|_| ()),
                RecordKind::Terminal => l.observe(reward, Next::Terminal).map(|_| ()),
                RecordKind::TimeOut => {
                    l.end_episode();
                    Ok(())
                }
            })
        });
        result?.map_err(|error| ReplayError::Step { index: i, error })?;
        if kind != RecordKind::TimeOut {
            costs.add(n, full && kind != RecordKind::Start);
        }
    }
    Ok(costs)
}

/// f32-versus-f64 errors at the probes.
#[derive(Clone, Copy, Debug, Default)]
pub struct ProbeErrors {
    /// max |μ₃₂ − μ₆₄| / max |μ₆₄| over the probes (errors on the scale of the values).
    pub mean: f64,
    /// max |P₃₂ − P₆₄| / max P₆₄ over the probes.
    pub variance: f64,
    /// max over probes of |μ₃₂ − μ₆₄| / |μ₆₄| (pointwise; large where a mean is near zero).
    pub mean_pointwise: f64,
}

/// Posterior at every probe, compared with the host's f64 learner; `each` sees every probe.
#[inline(never)]
pub fn compare_probes(
    file: &Transitions<'_>,
    mut each: impl FnMut(usize, &Posterior<f32>, &Probe),
) -> Result<ProbeErrors, ReplayError> {
    let mut x = [0.0f32; D];
    let (mut mean_err, mut mean_scale, mut var_err, mut var_scale, mut pointwise) =
        (0.0f64, 0.0f64, 0.0f64, 0.0f64, 0.0f64);
    for i in 0..file.probes {
        let expected = file.probe(i, &mut x);
        let p =
            with_learner(|l| l.posterior(&x))?.map_err(|error| ReplayError::Step { index: file.records + i, error })?;
        each(i, &p, &expected);
        let dm = (f64::from(p.mean) - f64::from(expected.mean)).abs();
        mean_err = mean_err.max(dm);
        mean_scale = mean_scale.max(f64::from(expected.mean).abs());
        var_err = var_err.max((f64::from(p.variance) - f64::from(expected.variance)).abs());
        var_scale = var_scale.max(f64::from(expected.variance));
        if expected.mean != 0.0 {
            pointwise = pointwise.max(dm / f64::from(expected.mean).abs());
        }
    }
    let rel = |e: f64, s: f64| if s > 0.0 { e / s } else { e };
    Ok(ProbeErrors { mean: rel(mean_err, mean_scale), variance: rel(var_err, var_scale), mean_pointwise: pointwise })
}

/// Tolerance on [`ProbeErrors::mean`]: the f32 learner's means must track the f64 learner's
/// to 0.1 % of the value scale (the accuracy gptd-core's own f32 tests establish for the
/// value-space form on 88-dimensional inputs).
pub const MEAN_TOLERANCE: f64 = 1e-3;
/// Tolerance on [`ProbeErrors::variance`]: 1 % of the largest probe variance. Variances are
/// differences of nearly equal terms (prior minus explained part), so they keep fewer
/// digits than means.
pub const VARIANCE_TOLERANCE: f64 = 1e-2;
