//! The host side of the firmware test inputs (issue 5): `decisions.bin` and
//! `transitions.bin`, their writers and readers, and the host's f64 reference results that
//! go into them. The byte layouts are specified in `firmware/data/FORMAT.md`; the firmware
//! reads them with its own zero-copy parser (`firmware/src/data.rs`).
//!
//! Everything stored is f32, the firmware's precision, and every host computation runs in
//! f64 on exactly those f32 values widened, so the two sides differ only by the firmware's
//! own f32 arithmetic and never by input rounding:
//!
//! * [`host_expectations`] takes the f32 test cases and an f64 state-value model and an f64
//!   GPSARSA model (any [`ValueFunction`] / [`QFunction`], e.g. the trained learners), and
//!   returns the greedy f64 decisions (action, best score, runner-up score).
//! * [`reference_replay`] replays the f32 stream in a fresh f64 learner with the same
//!   capacity as the firmware's and records its posterior at the probe states.
//!
//! Writers are atomic (temporary file in the same directory, then rename), so an
//! interrupted run never leaves a truncated file behind for `include_bytes!`.

use std::path::Path;

use anyhow::{Context, Result, bail, ensure};
use gptd_core::{
    EpsilonGreedy, FreezeOptions, GpSarsa, InputScaling, Kernel, Learner, LearnerConfig, Next, NoiseModel, Polynomial,
    QFunction, Real, ScalarKind, Storage, Successor, SuccessorModel, ValueFunction, choose_by_lookahead, choose_by_q,
};
use rand_core::SeedableRng;
use rand_xoshiro::Xoshiro256PlusPlus;

use crate::learner_storage::HeapStorage;

/// Magic bytes of `decisions.bin`.
pub const DECISIONS_MAGIC: [u8; 8] = *b"OCTODECI";
/// Magic bytes of `transitions.bin`.
pub const TRANSITIONS_MAGIC: [u8; 8] = *b"OCTOSTRM";
/// The format version of both files.
pub const FORMAT_VERSION: u16 = 1;

const CRC: crc::Crc<u32> = crc::Crc::<u32>::new(&crc::CRC_32_ISO_HDLC);

/// Reward and successor of one action from a test state.
#[derive(Clone, Debug, PartialEq)]
pub struct Outcome<const D: usize> {
    /// The transition's reward.
    pub reward: f32,
    /// The successor state, or `None` when it is terminal (value 0).
    pub next: Option<[f32; D]>,
}

/// One test state with the outcome of every action (what an onboard predictor supplies).
#[derive(Clone, Debug, PartialEq)]
pub struct TestCase<const D: usize> {
    /// The state.
    pub state: [f32; D],
    /// One outcome per action, in action order.
    pub outcomes: Vec<Outcome<D>>,
}

/// A greedy decision and the two scores that tell how close it was.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HostDecision {
    /// The greedy action (ties go to the lowest index, as in gptd-core).
    pub action: u32,
    /// Its score, computed in f64 and stored as f32.
    pub best: f32,
    /// The best score among the other actions.
    pub runner_up: f32,
}

impl HostDecision {
    /// best − runner-up.
    pub fn margin(&self) -> f64 {
        f64::from(self.best) - f64::from(self.runner_up)
    }
}

/// The host's decisions for one test state.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Expectation {
    /// Greedy one-step lookahead on the f64 state-value model.
    pub opi: HostDecision,
    /// Greedy choice on the f64 GPSARSA model.
    pub sarsa: HostDecision,
}

/// The successor table of one test case, widened exactly to f64.
struct WidenedSuccessors<'a, const D: usize> {
    case: &'a TestCase<D>,
    buffer: [f64; D],
}

#[derive(Debug)]
struct NoSuchAction(usize);

impl std::fmt::Display for NoSuchAction {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "action {} is not in the successor table", self.0)
    }
}

impl<const D: usize> SuccessorModel<f64, D> for WidenedSuccessors<'_, D> {
    type Error = NoSuchAction;

    fn action_count(&self) -> usize {
        self.case.outcomes.len()
    }

    fn successor(&mut self, action: usize) -> Result<Successor<'_, f64, D>, NoSuchAction> {
        let o = self.case.outcomes.get(action).ok_or(NoSuchAction(action))?;
        let next = match &o.next {
            Some(x) => {
                self.buffer = x.map(f64::from);
                Some(&self.buffer)
            }
            None => None,
        };
        Ok(Successor { reward: f64::from(o.reward), next })
    }
}

fn greedy_rng() -> Xoshiro256PlusPlus {
    // EpsilonGreedy::GREEDY never explores; the generator only feeds the one draw that
    // gptd-core makes per decision, exactly as on the firmware.
    Xoshiro256PlusPlus::seed_from_u64(0)
}

fn to_decision(c: gptd_core::Choice<f64>) -> Result<HostDecision> {
    let runner_up = c.runner_up.context("a decision needs at least two actions")?;
    Ok(HostDecision { action: u32::try_from(c.action)?, best: c.best_score as f32, runner_up: runner_up as f32 })
}

/// Greedy f64 lookahead r + γ·V̂(x′) over the case's successor table, with the discount
/// widened from the f32 the file stores.
pub fn host_decision_by_lookahead<V, const D: usize>(
    values: &mut V,
    case: &TestCase<D>,
    discount: f32,
) -> Result<HostDecision>
where
    V: ValueFunction<f64, D> + ?Sized,
    V::Error: std::fmt::Display,
{
    let mut successors = WidenedSuccessors { case, buffer: [0.0; D] };
    let choice =
        choose_by_lookahead(values, &mut successors, f64::from(discount), EpsilonGreedy::GREEDY, &mut greedy_rng())
            .map_err(|e| anyhow::anyhow!("lookahead failed: {e}"))?;
    to_decision(choice)
}

/// Greedy f64 choice by Q̂(x, a) at the (widened) state.
pub fn host_decision_by_q<Q, const D: usize>(q: &mut Q, state: &[f32; D]) -> Result<HostDecision>
where
    Q: QFunction<f64, D> + ?Sized,
    Q::Error: std::fmt::Display,
{
    let x = state.map(f64::from);
    let choice = choose_by_q(q, &x, EpsilonGreedy::GREEDY, &mut greedy_rng())
        .map_err(|e| anyhow::anyhow!("Q-value choice failed: {e}"))?;
    to_decision(choice)
}

/// The host's decisions for every test case: lookahead on `values`, Q-values on `q`.
///
/// Use the f64 models the firmware's f32 models were frozen from (the trained learners or
/// `FrozenModel<f64>` copies of them).
pub fn host_expectations<V, Q, const D: usize>(
    values: &mut V,
    q: &mut Q,
    discount: f32,
    cases: &[TestCase<D>],
) -> Result<Vec<Expectation>>
where
    V: ValueFunction<f64, D> + ?Sized,
    V::Error: std::fmt::Display,
    Q: QFunction<f64, D> + ?Sized,
    Q::Error: std::fmt::Display,
{
    cases
        .iter()
        .enumerate()
        .map(|(i, case)| {
            ensure!(
                q.action_count() == case.outcomes.len(),
                "test case {i}: {} outcomes but the GPSARSA model has {} actions",
                case.outcomes.len(),
                q.action_count()
            );
            let opi = host_decision_by_lookahead(values, case, discount).with_context(|| format!("test case {i}"))?;
            let sarsa = host_decision_by_q(q, &case.state).with_context(|| format!("test case {i}"))?;
            Ok(Expectation { opi, sarsa })
        })
        .collect()
}

fn put_u32(out: &mut Vec<u8>, v: u32) {
    out.extend_from_slice(&v.to_le_bytes());
}

fn put_f32(out: &mut Vec<u8>, v: f32) {
    out.extend_from_slice(&v.to_le_bytes());
}

fn put_state(out: &mut Vec<u8>, x: &[f32]) {
    for v in x {
        put_f32(out, *v);
    }
}

fn seal(mut out: Vec<u8>) -> Vec<u8> {
    let crc = CRC.checksum(&out);
    put_u32(&mut out, crc);
    out
}

fn finite(x: &[f32]) -> bool {
    x.iter().all(|v| v.is_finite())
}

/// Encodes `decisions.bin` (see `firmware/data/FORMAT.md`).
pub fn encode_decisions<const D: usize>(
    discount: f32,
    cases: &[TestCase<D>],
    expectations: &[Expectation],
) -> Result<Vec<u8>> {
    ensure!(!cases.is_empty(), "no test cases");
    ensure!(cases.len() == expectations.len(), "{} test cases but {} expectations", cases.len(), expectations.len());
    ensure!((0.0..=1.0).contains(&discount), "discount {discount} outside [0, 1]");
    let actions = cases[0].outcomes.len();
    ensure!((2..=64).contains(&actions), "{actions} actions (2 to 64 supported)");
    let mut out = Vec::with_capacity(28 + cases.len() * (4 * D + actions * (8 + 4 * D) + 24) + 4);
    out.extend_from_slice(&DECISIONS_MAGIC);
    out.extend_from_slice(&FORMAT_VERSION.to_le_bytes());
    out.extend_from_slice(&0u16.to_le_bytes());
    put_u32(&mut out, u32::try_from(D)?);
    put_u32(&mut out, u32::try_from(cases.len())?);
    put_u32(&mut out, u32::try_from(actions)?);
    put_f32(&mut out, discount);
    for (i, (case, e)) in cases.iter().zip(expectations).enumerate() {
        ensure!(case.outcomes.len() == actions, "test case {i}: {} outcomes, expected {actions}", case.outcomes.len());
        ensure!(finite(&case.state), "test case {i}: non-finite state");
        put_state(&mut out, &case.state);
        for (a, o) in case.outcomes.iter().enumerate() {
            ensure!(o.reward.is_finite(), "test case {i} action {a}: non-finite reward");
            put_f32(&mut out, o.reward);
            match &o.next {
                Some(x) => {
                    ensure!(finite(x), "test case {i} action {a}: non-finite successor");
                    put_u32(&mut out, 0);
                    put_state(&mut out, x);
                }
                None => {
                    put_u32(&mut out, 1);
                    put_state(&mut out, &[0.0; D]);
                }
            }
        }
        for h in [e.opi, e.sarsa] {
            ensure!((h.action as usize) < actions, "test case {i}: expected action {} out of range", h.action);
            put_u32(&mut out, h.action);
            put_f32(&mut out, h.best);
            put_f32(&mut out, h.runner_up);
        }
    }
    Ok(seal(out))
}

/// Writes `decisions.bin` atomically.
pub fn write_decisions<const D: usize>(
    path: &Path,
    discount: f32,
    cases: &[TestCase<D>],
    expectations: &[Expectation],
) -> Result<()> {
    write_file(path, &encode_decisions(discount, cases, expectations)?)
}

/// A decoded `decisions.bin`.
#[derive(Clone, Debug, PartialEq)]
pub struct DecisionsFile<const D: usize> {
    /// Discount γ of the lookahead.
    pub discount: f32,
    /// The test cases.
    pub cases: Vec<TestCase<D>>,
    /// The host's decisions, one per case.
    pub expectations: Vec<Expectation>,
}

/// A little-endian cursor that fails instead of panicking on a short file.
struct Reader<'a> {
    bytes: &'a [u8],
    at: usize,
}

impl<'a> Reader<'a> {
    fn take(&mut self, n: usize) -> Result<&'a [u8]> {
        let end = self.at.checked_add(n).context("length overflow")?;
        let s = self.bytes.get(self.at..end).with_context(|| format!("file truncated at byte {}", self.at))?;
        self.at = end;
        Ok(s)
    }
    fn u8(&mut self) -> Result<u8> {
        Ok(self.take(1)?[0])
    }
    fn u16(&mut self) -> Result<u16> {
        let b = self.take(2)?;
        Ok(u16::from_le_bytes([b[0], b[1]]))
    }
    fn u32(&mut self) -> Result<u32> {
        let b = self.take(4)?;
        Ok(u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
    }
    fn f32(&mut self) -> Result<f32> {
        Ok(f32::from_bits(self.u32()?))
    }
    fn state<const D: usize>(&mut self) -> Result<[f32; D]> {
        let mut x = [0.0f32; D];
        for v in x.iter_mut() {
            *v = self.f32()?;
        }
        Ok(x)
    }
}

/// Checks the trailing CRC-32 and returns the body before it.
fn unseal(bytes: &[u8]) -> Result<&[u8]> {
    ensure!(bytes.len() >= 4, "file shorter than its checksum");
    let (body, tail) = bytes.split_at(bytes.len() - 4);
    let stored = u32::from_le_bytes([tail[0], tail[1], tail[2], tail[3]]);
    let computed = CRC.checksum(body);
    ensure!(stored == computed, "CRC-32 mismatch: stored {stored:#010x}, computed {computed:#010x}");
    Ok(body)
}

/// Decodes and validates `decisions.bin` (magic, version, shape, exact length, CRC).
pub fn decode_decisions<const D: usize>(bytes: &[u8]) -> Result<DecisionsFile<D>> {
    let body = unseal(bytes)?;
    let mut r = Reader { bytes: body, at: 0 };
    ensure!(r.take(8)? == DECISIONS_MAGIC, "not a decisions file (bad magic)");
    let version = r.u16()?;
    ensure!(version == FORMAT_VERSION, "unsupported decisions version {version}");
    ensure!(r.u16()? == 0, "reserved field not zero");
    let d = r.u32()? as usize;
    ensure!(d == D, "decisions file has d = {d}, expected {D}");
    let states = r.u32()? as usize;
    let actions = r.u32()? as usize;
    let discount = r.f32()?;
    ensure!(states >= 1 && (2..=64).contains(&actions), "bad shape: {states} states, {actions} actions");
    let mut cases = Vec::with_capacity(states);
    let mut expectations = Vec::with_capacity(states);
    for _ in 0..states {
        let state = r.state::<D>()?;
        let mut outcomes = Vec::with_capacity(actions);
        for _ in 0..actions {
            let reward = r.f32()?;
            let terminal = r.u32()?;
            let next = r.state::<D>()?;
            outcomes.push(Outcome {
                reward,
                next: match terminal {
                    0 => Some(next),
                    1 => None,
                    t => bail!("terminal flag {t} is neither 0 nor 1"),
                },
            });
        }
        let mut decision = || -> Result<HostDecision> {
            let h = HostDecision { action: r.u32()?, best: r.f32()?, runner_up: r.f32()? };
            ensure!((h.action as usize) < actions, "expected action {} out of range", h.action);
            Ok(h)
        };
        let opi = decision()?;
        let sarsa = decision()?;
        cases.push(TestCase { state, outcomes });
        expectations.push(Expectation { opi, sarsa });
    }
    ensure!(r.at == body.len(), "{} trailing bytes", body.len() - r.at);
    Ok(DecisionsFile { discount, cases, expectations })
}

/// Reads and validates `decisions.bin`.
pub fn read_decisions<const D: usize>(path: &Path) -> Result<DecisionsFile<D>> {
    let bytes = crate::input::read_bytes(path)?;
    decode_decisions(&bytes).with_context(|| format!("decoding {}", path.display()))
}

/// One record of a transition stream, as a learner consumes it.
#[derive(Clone, Debug, PartialEq)]
pub enum Record<const D: usize> {
    /// `start_episode(state)`.
    Start([f32; D]),
    /// `observe(reward, Next::State(next))`.
    Step {
        /// The reward.
        reward: f32,
        /// The non-terminal successor.
        next: [f32; D],
    },
    /// `observe(reward, Next::Terminal)`.
    Terminal {
        /// The reward.
        reward: f32,
    },
    /// `end_episode()`: a time-out.
    TimeOut,
}

/// The learner the stream is meant for: everything the firmware's learner is built with.
#[derive(Clone, Debug, PartialEq)]
pub struct StreamConfig<const D: usize> {
    /// Deterministic GPTD or MC-GPTD.
    pub noise: NoiseModel,
    /// The polynomial kernel a·(xᵀy + c)^p.
    pub kernel: Polynomial<f32>,
    /// Discount γ.
    pub discount: f32,
    /// Noise variance σ².
    pub noise_variance: f32,
    /// ALD threshold ν.
    pub ald_threshold: f32,
    /// Input scaling.
    pub scaling: InputScaling<f32, D>,
    /// Dictionary capacity M, the same for the host's reference learner and the firmware's.
    pub capacity: u32,
}

/// A probe of the host's final posterior.
#[derive(Clone, Debug, PartialEq)]
pub struct Probe<const D: usize> {
    /// The probe state.
    pub state: [f32; D],
    /// f64 posterior mean, stored as f32.
    pub mean: f32,
    /// f64 posterior variance, stored as f32.
    pub variance: f32,
}

/// What the host's f64 learner ended with.
#[derive(Clone, Debug, PartialEq)]
pub struct StreamReference<const D: usize> {
    /// Posterior at each probe state.
    pub probes: Vec<Probe<D>>,
    /// Final dictionary size.
    pub dictionary_len: u32,
}

/// The f64 learner of a stream, with its f32 parameters widened exactly.
pub type ReferenceLearner<const D: usize> = Learner<f64, Polynomial<f64>, HeapStorage<f64, D>, D>;

/// Builds the f64 reference learner for `config` (capacity M, parameters widened).
pub fn reference_learner<const D: usize>(config: &StreamConfig<D>) -> Result<ReferenceLearner<D>> {
    let kernel = Polynomial {
        offset: f64::from(config.kernel.offset),
        degree: config.kernel.degree,
        amplitude: f64::from(config.kernel.amplitude),
    };
    let learner_config = LearnerConfig {
        discount: f64::from(config.discount),
        noise_variance: f64::from(config.noise_variance),
        ald_threshold: f64::from(config.ald_threshold),
        noise: config.noise,
    };
    learner_config.validate().map_err(|e| anyhow::anyhow!("learner configuration: {e}"))?;
    let scaling = InputScaling::new(config.scaling.offset.map(f64::from), config.scaling.scale.map(f64::from))
        .map_err(|e| anyhow::anyhow!("input scaling: {e}"))?;
    ensure!(config.capacity >= 1, "capacity must be at least 1");
    let mut learner = Learner::new(kernel, learner_config, HeapStorage::new(config.capacity as usize));
    learner.set_scaling(scaling).map_err(|e| anyhow::anyhow!("input scaling: {e}"))?;
    Ok(learner)
}

/// Feeds one record to a learner.
pub fn apply_record<T: Real, K: Kernel<T>, S: Storage<T, D>, const D: usize>(
    learner: &mut Learner<T, K, S, D>,
    record: &Record<D>,
) -> Result<()> {
    let cast = |x: &[f32; D]| x.map(|v| T::from_f64(f64::from(v)));
    let r = match record {
        Record::Start(x) => learner.start_episode(&cast(x)).map(|_| ()),
        Record::Step { reward, next } => {
            learner.observe(T::from_f64(f64::from(*reward)), Next::State(&cast(next))).map(|_| ())
        }
        Record::Terminal { reward } => learner.observe(T::from_f64(f64::from(*reward)), Next::Terminal).map(|_| ()),
        Record::TimeOut => {
            learner.end_episode();
            Ok(())
        }
    };
    r.map_err(|e| anyhow::anyhow!("{e}"))
}

/// Replays the stream in a fresh f64 learner of the stream's capacity and records its
/// posterior at `probe_states` and its final dictionary size: the firmware's target.
pub fn reference_replay<const D: usize>(
    config: &StreamConfig<D>,
    records: &[Record<D>],
    probe_states: &[[f32; D]],
) -> Result<StreamReference<D>> {
    let mut learner = reference_learner(config)?;
    for (i, rec) in records.iter().enumerate() {
        apply_record(&mut learner, rec).with_context(|| format!("record {i}"))?;
    }
    let probes = probe_states
        .iter()
        .map(|x| {
            let p = learner.posterior(&x.map(f64::from)).map_err(|e| anyhow::anyhow!("probe posterior: {e}"))?;
            Ok(Probe { state: *x, mean: p.mean as f32, variance: p.variance as f32 })
        })
        .collect::<Result<Vec<_>>>()?;
    Ok(StreamReference { probes, dictionary_len: u32::try_from(learner.len())? })
}

/// Encodes `transitions.bin` (see `firmware/data/FORMAT.md`).
pub fn encode_transitions<const D: usize>(
    config: &StreamConfig<D>,
    records: &[Record<D>],
    reference: &StreamReference<D>,
) -> Result<Vec<u8>> {
    ensure!(!records.is_empty(), "empty stream");
    ensure!(!reference.probes.is_empty(), "no probes");
    ensure!(config.kernel.degree >= 1, "polynomial degree must be at least 1");
    let mut out = Vec::with_capacity(52 + 8 * D + (records.len() + reference.probes.len()) * (8 + 4 * D) + 8);
    out.extend_from_slice(&TRANSITIONS_MAGIC);
    out.extend_from_slice(&FORMAT_VERSION.to_le_bytes());
    out.push(match config.noise {
        NoiseModel::Deterministic => 0,
        NoiseModel::MonteCarlo => 1,
    });
    out.push(1); // polynomial kernel
    put_u32(&mut out, config.kernel.degree);
    put_u32(&mut out, u32::try_from(D)?);
    put_u32(&mut out, config.capacity);
    put_u32(&mut out, u32::try_from(records.len())?);
    put_u32(&mut out, u32::try_from(reference.probes.len())?);
    for v in
        [config.kernel.offset, config.kernel.amplitude, config.discount, config.noise_variance, config.ald_threshold]
    {
        ensure!(v.is_finite(), "non-finite learner parameter");
        put_f32(&mut out, v);
    }
    put_state(&mut out, &config.scaling.offset);
    put_state(&mut out, &config.scaling.scale);
    for (i, rec) in records.iter().enumerate() {
        let (kind, reward, state) = match rec {
            Record::Start(x) => (0u8, 0.0f32, x),
            Record::Step { reward, next } => (1, *reward, next),
            Record::Terminal { reward } => (2, *reward, &[0.0; D]),
            Record::TimeOut => (3, 0.0, &[0.0; D]),
        };
        ensure!(reward.is_finite() && finite(state), "record {i}: non-finite value");
        out.extend_from_slice(&[kind, 0, 0, 0]);
        put_f32(&mut out, reward);
        put_state(&mut out, state);
    }
    for p in &reference.probes {
        put_state(&mut out, &p.state);
        put_f32(&mut out, p.mean);
        put_f32(&mut out, p.variance);
    }
    put_u32(&mut out, reference.dictionary_len);
    Ok(seal(out))
}

/// Writes `transitions.bin` atomically.
pub fn write_transitions<const D: usize>(
    path: &Path,
    config: &StreamConfig<D>,
    records: &[Record<D>],
    reference: &StreamReference<D>,
) -> Result<()> {
    write_file(path, &encode_transitions(config, records, reference)?)
}

/// A decoded `transitions.bin`.
#[derive(Clone, Debug, PartialEq)]
pub struct TransitionsFile<const D: usize> {
    /// The learner configuration.
    pub config: StreamConfig<D>,
    /// The stream.
    pub records: Vec<Record<D>>,
    /// The host's f64 results.
    pub reference: StreamReference<D>,
}

/// Decodes and validates `transitions.bin`.
pub fn decode_transitions<const D: usize>(bytes: &[u8]) -> Result<TransitionsFile<D>> {
    let body = unseal(bytes)?;
    let mut r = Reader { bytes: body, at: 0 };
    ensure!(r.take(8)? == TRANSITIONS_MAGIC, "not a transitions file (bad magic)");
    let version = r.u16()?;
    ensure!(version == FORMAT_VERSION, "unsupported transitions version {version}");
    let noise = match r.u8()? {
        0 => NoiseModel::Deterministic,
        1 => NoiseModel::MonteCarlo,
        n => bail!("unknown noise model {n}"),
    };
    let kernel_code = r.u8()?;
    ensure!(kernel_code == 1, "unknown kernel code {kernel_code}");
    let degree = r.u32()?;
    let d = r.u32()? as usize;
    ensure!(d == D, "transitions file has d = {d}, expected {D}");
    let capacity = r.u32()?;
    let record_count = r.u32()? as usize;
    let probe_count = r.u32()? as usize;
    let (offset, amplitude, discount, noise_variance, ald_threshold) =
        (r.f32()?, r.f32()?, r.f32()?, r.f32()?, r.f32()?);
    let scaling = InputScaling { offset: r.state::<D>()?, scale: r.state::<D>()? };
    let mut records = Vec::with_capacity(record_count);
    for i in 0..record_count {
        let kind = r.u8()?;
        r.take(3)?;
        let reward = r.f32()?;
        let state = r.state::<D>()?;
        records.push(match kind {
            0 => Record::Start(state),
            1 => Record::Step { reward, next: state },
            2 => Record::Terminal { reward },
            3 => Record::TimeOut,
            k => bail!("record {i}: unknown kind {k}"),
        });
    }
    let mut probes = Vec::with_capacity(probe_count);
    for _ in 0..probe_count {
        probes.push(Probe { state: r.state::<D>()?, mean: r.f32()?, variance: r.f32()? });
    }
    let dictionary_len = r.u32()?;
    ensure!(r.at == body.len(), "{} trailing bytes", body.len() - r.at);
    Ok(TransitionsFile {
        config: StreamConfig {
            noise,
            kernel: Polynomial { offset, degree, amplitude },
            discount,
            noise_variance,
            ald_threshold,
            scaling,
            capacity,
        },
        records,
        reference: StreamReference { probes, dictionary_len },
    })
}

/// Reads and validates `transitions.bin`.
pub fn read_transitions<const D: usize>(path: &Path) -> Result<TransitionsFile<D>> {
    let bytes = crate::input::read_bytes(path)?;
    decode_transitions(&bytes).with_context(|| format!("decoding {}", path.display()))
}

/// Freezes a state-value learner to the f32 model format the firmware embeds.
pub fn freeze_state_value<T: Real, K: Kernel<T>, S: Storage<T, D>, const D: usize>(
    learner: &Learner<T, K, S, D>,
    include_variance: bool,
) -> Result<Vec<u8>> {
    freeze_state_value_as(learner, ScalarKind::F32, include_variance)
}

/// Freezes a state-value learner with the given stored scalar type (f64 copies serve host
/// diagnostics; the firmware embeds f32).
pub fn freeze_state_value_as<T: Real, K: Kernel<T>, S: Storage<T, D>, const D: usize>(
    learner: &Learner<T, K, S, D>,
    scalar: ScalarKind,
    include_variance: bool,
) -> Result<Vec<u8>> {
    let options = FreezeOptions { scalar, include_variance, task_fingerprint: None };
    let mut bytes = vec![0u8; learner.frozen_len(options).map_err(|e| anyhow::anyhow!("freezing: {e}"))?];
    let mut scratch = vec![0.0f64; learner.len()];
    let n = learner.freeze_into(options, &mut bytes, &mut scratch).map_err(|e| anyhow::anyhow!("freezing: {e}"))?;
    bytes.truncate(n);
    Ok(bytes)
}

/// Freezes a GPSARSA learner to the f32 model format the firmware embeds.
pub fn freeze_state_action<T: Real, K: Kernel<T>, S: Storage<T, D>, const D: usize>(
    learner: &GpSarsa<T, K, S, D>,
    include_variance: bool,
) -> Result<Vec<u8>> {
    let options = FreezeOptions { scalar: ScalarKind::F32, include_variance, task_fingerprint: None };
    let mut bytes = vec![0u8; learner.frozen_len(options).map_err(|e| anyhow::anyhow!("freezing: {e}"))?];
    let mut scratch = vec![0.0f64; learner.learner().len()];
    let n = learner.freeze_into(options, &mut bytes, &mut scratch).map_err(|e| anyhow::anyhow!("freezing: {e}"))?;
    bytes.truncate(n);
    Ok(bytes)
}

pub use crate::run::write_file;

#[cfg(test)]
mod tests {
    use super::*;
    use gptd_core::{ActionKernel, FrozenModel};
    use std::fs;

    const D: usize = 3;

    fn case(s: f32) -> TestCase<D> {
        TestCase {
            state: [s, 0.5, -0.25],
            outcomes: vec![
                Outcome { reward: -1.0, next: Some([s + 0.1, 0.5, -0.25]) },
                Outcome { reward: -1.0, next: Some([s - 0.1, 0.4, -0.2]) },
                Outcome { reward: 0.0, next: None },
            ],
        }
    }

    fn trained() -> (ReferenceLearner<D>, GpSarsa<f64, Polynomial<f64>, HeapStorage<f64, D>, D>) {
        let config =
            LearnerConfig { discount: 0.9, noise_variance: 0.1, ald_threshold: 1e-4, noise: NoiseModel::Deterministic };
        let mut v = Learner::new(Polynomial::paper(), config, HeapStorage::new(16));
        let mut q = GpSarsa::new(Polynomial::paper(), ActionKernel { cross: 0.2 }, 3, config, HeapStorage::new(16));
        for e in 0..6 {
            let x0 = [0.1 * e as f64, 0.5, -0.25];
            v.start_episode(&x0).unwrap();
            q.start_episode(&x0, e % 3).unwrap();
            for t in 1..4 {
                let x = [0.1 * e as f64 + 0.05 * t as f64, 0.5 - 0.02 * t as f64, -0.25];
                v.observe(-1.0, Next::State(&x)).unwrap();
                q.observe(-1.0, gptd_core::NextPair::Pair(&x, (e + t) % 3)).unwrap();
            }
            v.observe(0.0, Next::Terminal).unwrap();
            q.observe(0.0, gptd_core::NextPair::Terminal).unwrap();
        }
        (v, q)
    }

    #[test]
    fn decisions_round_trip_and_match_direct_scores() {
        let (mut v, mut q) = trained();
        let cases: Vec<_> = (0..5).map(|i| case(0.1 * i as f32)).collect();
        let exp = host_expectations(&mut v, &mut q, 0.9, &cases).unwrap();
        // The recorded action, best and runner-up are those of the scores recomputed by hand.
        let check = |mut scores: Vec<f64>, decision: &HostDecision| {
            let best = scores.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
            assert_eq!(decision.best, best as f32);
            assert_eq!(scores[decision.action as usize] as f32, decision.best);
            scores.remove(decision.action as usize);
            assert_eq!(decision.runner_up, scores.iter().cloned().fold(f64::NEG_INFINITY, f64::max) as f32);
            assert!(decision.margin() >= 0.0);
        };
        for (c, e) in cases.iter().zip(&exp) {
            let lookahead = c
                .outcomes
                .iter()
                .map(|o| {
                    f64::from(o.reward)
                        + o.next.map_or(0.0, |x| f64::from(0.9f32) * v.value(&x.map(f64::from)).unwrap())
                })
                .collect();
            check(lookahead, &e.opi);
            let x = c.state.map(f64::from);
            check((0..3).map(|a| QFunction::q_value(&mut q, &x, a).unwrap()).collect(), &e.sarsa);
        }
        // The two rules differ somewhere, so neither expectation is a copy of the other.
        assert!(exp.iter().any(|e| e.opi != e.sarsa));
        let bytes = encode_decisions(0.9, &cases, &exp).unwrap();
        assert_eq!(bytes.len(), 28 + cases.len() * (4 * D + 3 * (8 + 4 * D) + 24) + 4);
        let back = decode_decisions::<D>(&bytes).unwrap();
        assert_eq!(back, DecisionsFile { discount: 0.9, cases, expectations: exp });
    }

    #[test]
    fn corrupted_or_mismatched_files_are_rejected() {
        let (mut v, mut q) = trained();
        let cases = vec![case(0.2)];
        let exp = host_expectations(&mut v, &mut q, 0.9, &cases).unwrap();
        let mut bytes = encode_decisions(0.9, &cases, &exp).unwrap();
        assert!(decode_decisions::<4>(&bytes).unwrap_err().to_string().contains("d = 3"));
        let intact = bytes.clone();
        bytes[40] ^= 1;
        assert!(decode_decisions::<D>(&bytes).unwrap_err().to_string().contains("CRC"));
        assert!(encode_decisions(0.9, &cases, &[]).is_err());
        // Resealed edits reach the content checks: a terminal flag, an expected action, and
        // a body longer than its header says.
        let refusal = |at: usize, value: u32| {
            let mut edited = intact[..intact.len() - 4].to_vec();
            match at {
                usize::MAX => edited.extend_from_slice(&value.to_le_bytes()),
                at => edited[at..at + 4].copy_from_slice(&value.to_le_bytes()),
            }
            format!("{:#}", decode_decisions::<D>(&seal(edited)).unwrap_err())
        };
        let first_outcome = 28 + 4 * D;
        let expectations = first_outcome + 3 * (8 + 4 * D);
        assert!(refusal(first_outcome + 4, 2).contains("terminal flag 2 is neither 0 nor 1"));
        assert!(refusal(expectations, 3).contains("expected action 3 out of range"));
        assert!(refusal(expectations + 12, 3).contains("expected action 3 out of range"));
        assert!(refusal(usize::MAX, 0).contains("4 trailing bytes"));
    }

    #[test]
    fn transitions_round_trip_and_reference_matches_learner() {
        let config = StreamConfig::<D> {
            noise: NoiseModel::MonteCarlo,
            kernel: Polynomial { offset: 1.0, degree: 3, amplitude: 1.0 },
            discount: 0.95,
            noise_variance: 0.1,
            ald_threshold: 1e-3,
            scaling: InputScaling { offset: [0.5, 0.0, -1.0], scale: [2.0, 1.0, 0.5] },
            capacity: 4,
        };
        let mut records = Vec::new();
        for e in 0..4 {
            records.push(Record::Start([0.5 + 0.1 * e as f32, 0.2, -1.0]));
            for t in 1..4 {
                records.push(Record::Step { reward: -1.0, next: [0.5 + 0.1 * (e + t) as f32, 0.2 * t as f32, -1.0] });
            }
            records.push(if e % 2 == 0 { Record::Terminal { reward: 0.0 } } else { Record::TimeOut });
        }
        let probes = [[0.6f32, 0.3, -1.0], [0.8, 0.1, -0.9]];
        let reference = reference_replay(&config, &records, &probes).unwrap();
        assert_eq!(reference.dictionary_len, 4, "the stream overflows the small capacity");
        let mut learner = reference_learner(&config).unwrap();
        for r in &records {
            apply_record(&mut learner, r).unwrap();
        }
        let p = learner.posterior(&probes[0].map(f64::from)).unwrap();
        assert_eq!(reference.probes[0].mean, p.mean as f32);
        let bytes = encode_transitions(&config, &records, &reference).unwrap();
        assert_eq!(bytes.len(), 52 + 8 * D + (records.len() + probes.len()) * (8 + 4 * D) + 8);
        let back = decode_transitions::<D>(&bytes).unwrap();
        assert_eq!(back, TransitionsFile { config, records, reference });
        let mut longer = bytes[..bytes.len() - 4].to_vec();
        longer.extend_from_slice(&[0; 4]);
        assert!(format!("{:#}", decode_transitions::<D>(&seal(longer)).unwrap_err()).contains("4 trailing bytes"));
    }

    #[test]
    fn frozen_models_parse_and_writes_are_atomic() {
        let (v, q) = trained();
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("sub").join("m.gptd");
        write_file(&path, &freeze_state_value(&v, true).unwrap()).unwrap();
        let bytes = fs::read(&path).unwrap();
        let model = FrozenModel::<f32, D>::parse(&bytes).unwrap();
        assert_eq!(model.len(), v.len());
        let sa = freeze_state_action(&q, false).unwrap();
        assert!(FrozenModel::<f32, D>::parse(&sa).unwrap().header().state_action);
        let leftovers: Vec<_> = fs::read_dir(path.parent().unwrap()).unwrap().collect();
        assert_eq!(leftovers.len(), 1, "no temporary file is left behind");
    }
}
