//! Zero-copy readers for the two host-produced test-input files (`decisions.bin`,
//! `transitions.bin`; see `data/FORMAT.md`). Both are validated once (magic, version,
//! shape, exact length, CRC-32) and then read in place from flash: nothing is copied except
//! the one state a caller decodes into its own `[f32; D]`.

use core::fmt;

use crate::D;

/// CRC-32/ISO-HDLC, the same checksum as the model files (zlib's CRC-32).
const CRC: crc::Crc<u32> = crc::Crc::<u32>::new(&crc::CRC_32_ISO_HDLC);

/// Why a data file was rejected.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DataError {
    /// The file is shorter than its header says.
    Truncated {
        /// Bytes the header implies.
        needed: usize,
        /// Bytes present.
        found: usize,
    },
    /// Wrong magic or version.
    BadHeader,
    /// The input dimension differs from the firmware's `D`.
    Dimension(u32),
    /// A count or code is out of range (zero states, unknown record kind, …).
    Shape,
    /// The trailing CRC-32 does not match.
    BadChecksum {
        /// Stored value.
        stored: u32,
        /// Computed value.
        computed: u32,
    },
}

impl fmt::Display for DataError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            DataError::Truncated { needed, found } => {
                write!(f, "file is {found} bytes, header implies {needed}")
            }
            DataError::BadHeader => f.write_str("bad magic or unsupported version"),
            DataError::Dimension(d) => write!(f, "input dimension {d}, firmware built for {D}"),
            DataError::Shape => f.write_str("count or code out of range"),
            DataError::BadChecksum { stored, computed } => {
                write!(f, "CRC-32 mismatch: stored {stored:#010x}, computed {computed:#010x}")
            }
        }
    }
}

fn u32_at(b: &[u8], o: usize) -> u32 {
    let mut w = [0u8; 4];
    w.copy_from_slice(&b[o..o + 4]);
    u32::from_le_bytes(w)
}

fn f32_at(b: &[u8], o: usize) -> f32 {
    f32::from_bits(u32_at(b, o))
}

/// Decodes `D` little-endian f32 values starting at `o` into `out`.
fn state_at(b: &[u8], o: usize, out: &mut [f32; D]) {
    for (v, raw) in out.iter_mut().zip(b[o..o + 4 * D].chunks_exact(4)) {
        *v = f32::from_le_bytes([raw[0], raw[1], raw[2], raw[3]]);
    }
}

/// Bytes of the CRC-32 that ends every file.
const CHECKSUM_LEN: usize = 4;

/// Checks the exact length and the trailing CRC of a file of `needed` bytes, checksum
/// included.
fn check_tail(bytes: &[u8], needed: usize) -> Result<(), DataError> {
    if bytes.len() != needed {
        return Err(DataError::Truncated { needed, found: bytes.len() });
    }
    let body = needed - CHECKSUM_LEN;
    let stored = u32_at(bytes, body);
    let computed = CRC.checksum(&bytes[..body]);
    if stored != computed {
        return Err(DataError::BadChecksum { stored, computed });
    }
    Ok(())
}

/// What the host decided for one state with one controller (f64 scores rounded to f32).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HostDecision {
    /// The host's greedy action.
    pub action: usize,
    /// Its score.
    pub best: f32,
    /// The best score among the other actions.
    pub runner_up: f32,
}

impl HostDecision {
    /// best − runner-up, in f64 so that the subtraction itself adds no rounding.
    pub fn margin(&self) -> f64 {
        f64::from(self.best) - f64::from(self.runner_up)
    }
}

/// `decisions.bin`: test states, their successors under every action, the host's decisions.
#[derive(Clone, Copy, Debug)]
pub struct Decisions<'a> {
    bytes: &'a [u8],
    /// Number of test states.
    pub states: usize,
    /// Number of actions per state.
    pub actions: usize,
    /// Discount γ of the lookahead.
    pub discount: f32,
}

impl<'a> Decisions<'a> {
    /// Bytes before the first record.
    pub const HEADER_LEN: usize = 28;
    /// Where the header's discount γ (`f32`) is.
    pub const DISCOUNT_AT: usize = 24;
    /// Bytes of the CRC-32 that ends the file.
    pub const CHECKSUM_LEN: usize = CHECKSUM_LEN;

    /// Bytes of one test state's record with `actions` actions.
    pub const fn record_len(actions: usize) -> usize {
        4 * D + actions * (8 + 4 * D) + 24
    }

    /// Bytes of a whole file of `states` records with `actions` actions, checksum included.
    pub const fn file_len(states: usize, actions: usize) -> usize {
        Self::HEADER_LEN + states * Self::record_len(actions) + Self::CHECKSUM_LEN
    }

    /// Where, within a record, `action`'s outcome (reward, terminal flag, successor) starts;
    /// `action` = `actions` gives the host's decisions, which follow the last outcome.
    pub const fn outcome_at(action: usize) -> usize {
        4 * D + action * (8 + 4 * D)
    }

    /// Validates the whole file.
    pub fn parse(bytes: &'a [u8]) -> Result<Self, DataError> {
        if bytes.len() < Self::HEADER_LEN + Self::CHECKSUM_LEN {
            return Err(DataError::Truncated { needed: Self::HEADER_LEN + Self::CHECKSUM_LEN, found: bytes.len() });
        }
        if &bytes[..8] != b"OCTODECI" || u16::from_le_bytes([bytes[8], bytes[9]]) != 1 || bytes[10..12] != [0, 0] {
            return Err(DataError::BadHeader);
        }
        let d = u32_at(bytes, 12);
        if d as usize != D {
            return Err(DataError::Dimension(d));
        }
        let states = u32_at(bytes, 16) as usize;
        let actions = u32_at(bytes, 20) as usize;
        let discount = f32_at(bytes, Self::DISCOUNT_AT);
        if states == 0 || !(2..=64).contains(&actions) || !(0.0..=1.0).contains(&discount) {
            return Err(DataError::Shape);
        }
        let record = Self::record_len(actions);
        let needed = states
            .checked_mul(record)
            .and_then(|n| n.checked_add(Self::HEADER_LEN + Self::CHECKSUM_LEN))
            .ok_or(DataError::Shape)?;
        check_tail(bytes, needed)?;
        let file = Decisions { bytes, states, actions, discount };
        for i in 0..states {
            let case = file.case(i);
            let bad_terminal = (0..actions).any(|a| u32_at(case.bytes, Self::outcome_at(a) + 4) > 1);
            let e = case.expectations();
            if bad_terminal || e.0.action >= actions || e.1.action >= actions {
                return Err(DataError::Shape);
            }
        }
        Ok(file)
    }

    /// Test case `i` (0 ≤ i < states).
    pub fn case(&self, i: usize) -> Case<'a> {
        let len = Self::record_len(self.actions);
        let start = Self::HEADER_LEN + i * len;
        Case { bytes: &self.bytes[start..start + len], actions: self.actions }
    }
}

/// One test state of `decisions.bin`.
#[derive(Clone, Copy, Debug)]
pub struct Case<'a> {
    bytes: &'a [u8],
    actions: usize,
}

impl Case<'_> {
    /// Decodes the state into `out`.
    pub fn state(&self, out: &mut [f32; D]) {
        state_at(self.bytes, 0, out);
    }

    /// Number of actions.
    pub fn actions(&self) -> usize {
        self.actions
    }

    /// The reward of `action` and, unless the successor is terminal, the successor decoded
    /// into `out` (returns `true` when there is one).
    pub fn outcome(&self, action: usize, out: &mut [f32; D]) -> (f32, bool) {
        let o = Decisions::outcome_at(action);
        let reward = f32_at(self.bytes, o);
        let terminal = u32_at(self.bytes, o + 4) == 1;
        if !terminal {
            state_at(self.bytes, o + 8, out);
        }
        (reward, !terminal)
    }

    /// The host's (state-value lookahead, GPSARSA) decisions.
    pub fn expectations(&self) -> (HostDecision, HostDecision) {
        let o = Decisions::outcome_at(self.actions);
        let read = |at: usize| HostDecision {
            action: u32_at(self.bytes, at) as usize,
            best: f32_at(self.bytes, at + 4),
            runner_up: f32_at(self.bytes, at + 8),
        };
        (read(o), read(o + 12))
    }
}

/// One record of a transition stream.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RecordKind {
    /// Start an episode at the record's state.
    Start,
    /// A transition with the record's reward to the record's (non-terminal) state.
    Step,
    /// A transition with the record's reward into an absorbing terminal state.
    Terminal,
    /// End the episode as a time-out (reward and state unused).
    TimeOut,
}

/// A probe of the host's final f64 posterior.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Probe {
    /// Posterior mean of the host's f64 learner, rounded to f32.
    pub mean: f32,
    /// Posterior variance of the host's f64 learner, rounded to f32.
    pub variance: f32,
}

/// `transitions.bin`: the learner's configuration, the recorded stream and the host's result.
#[derive(Clone, Copy, Debug)]
pub struct Transitions<'a> {
    bytes: &'a [u8],
    /// 0 = deterministic GPTD, 1 = MC-GPTD.
    pub noise: u8,
    /// Polynomial degree.
    pub degree: u32,
    /// Capacity M of the host's reference learner.
    pub capacity: usize,
    /// Number of records.
    pub records: usize,
    /// Number of probes.
    pub probes: usize,
    /// Kernel offset c, amplitude a, discount γ, noise variance σ², ALD threshold ν.
    pub params: [f32; 5],
    /// Dictionary size of the host's learner after the stream.
    pub dictionary_len: usize,
}

const STREAM_HEADER: usize = 52;
const STREAM_ITEM: usize = 8 + 4 * D;

impl<'a> Transitions<'a> {
    /// Validates the whole file.
    pub fn parse(bytes: &'a [u8]) -> Result<Self, DataError> {
        let scaling_end = STREAM_HEADER + 8 * D;
        if bytes.len() < scaling_end + 8 {
            return Err(DataError::Truncated { needed: scaling_end + 8, found: bytes.len() });
        }
        if &bytes[..8] != b"OCTOSTRM" || u16::from_le_bytes([bytes[8], bytes[9]]) != 1 {
            return Err(DataError::BadHeader);
        }
        let d = u32_at(bytes, 16);
        if d as usize != D {
            return Err(DataError::Dimension(d));
        }
        let (noise, kernel, degree) = (bytes[10], bytes[11], u32_at(bytes, 12));
        let capacity = u32_at(bytes, 20) as usize;
        let records = u32_at(bytes, 24) as usize;
        let probes = u32_at(bytes, 28) as usize;
        if noise > 1 || kernel != 1 || degree == 0 || capacity == 0 || records == 0 || probes == 0 {
            return Err(DataError::Shape);
        }
        let mut params = [0.0f32; 5];
        for (k, p) in params.iter_mut().enumerate() {
            *p = f32_at(bytes, 32 + 4 * k);
        }
        let needed = records
            .checked_add(probes)
            .and_then(|n| n.checked_mul(STREAM_ITEM))
            .and_then(|n| n.checked_add(scaling_end + 8))
            .ok_or(DataError::Shape)?;
        check_tail(bytes, needed)?;
        let dictionary_len = u32_at(bytes, needed - 8) as usize;
        let file = Transitions { bytes, noise, degree, capacity, records, probes, params, dictionary_len };
        for i in 0..records {
            if bytes[file.record_offset(i)] > 3 {
                return Err(DataError::Shape);
            }
        }
        Ok(file)
    }

    /// The input scaling (offsets, scales) of the host's learner.
    pub fn scaling(&self) -> ([f32; D], [f32; D]) {
        let mut offset = [0.0; D];
        let mut scale = [0.0; D];
        state_at(self.bytes, STREAM_HEADER, &mut offset);
        state_at(self.bytes, STREAM_HEADER + 4 * D, &mut scale);
        (offset, scale)
    }

    fn record_offset(&self, i: usize) -> usize {
        STREAM_HEADER + 8 * D + i * STREAM_ITEM
    }

    /// Record `i`: its kind and reward, with its state decoded into `out`.
    pub fn record(&self, i: usize, out: &mut [f32; D]) -> (RecordKind, f32) {
        let o = self.record_offset(i);
        let kind = match self.bytes[o] {
            0 => RecordKind::Start,
            1 => RecordKind::Step,
            2 => RecordKind::Terminal,
            _ => RecordKind::TimeOut,
        };
        if matches!(kind, RecordKind::Start | RecordKind::Step) {
            state_at(self.bytes, o + 8, out);
        }
        (kind, f32_at(self.bytes, o + 4))
    }

    /// Probe `i`: the state decoded into `out`, and the host's expected posterior there.
    pub fn probe(&self, i: usize, out: &mut [f32; D]) -> Probe {
        let o = self.record_offset(self.records + i);
        state_at(self.bytes, o, out);
        Probe { mean: f32_at(self.bytes, o + 4 * D), variance: f32_at(self.bytes, o + 4 * D + 4) }
    }
}
