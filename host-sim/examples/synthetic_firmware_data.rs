//! Writes the firmware's data files from a SYNTHETIC 88-dimensional workload, until
//! `octo firmware-data` produces them from a trained arm run (see firmware/data/FORMAT.md).
//!
//! The workload stands in for the arm's state: points near a curved 6-dimensional manifold
//! embedded in 88 dimensions (plus 1e-3 noise), scaled so the paper's kernel
//! k(x, x) = (‖x‖² + 1)³ lies between about 5 and 30, with per-coordinate raw offsets and
//! scales so the firmware exercises the input scaling. Six actions move the first three
//! latent coordinates by ±0.25; reaching the goal ball (radius 0.3) is terminal; every step
//! costs −1.
//!
//! ```text
//! cargo run --release -p host-sim --example synthetic_firmware_data -- --out firmware/data
//! cargo run --release -p host-sim --example synthetic_firmware_data -- --budget firmware/target/budget/data
//! ```
//!
//! `--out` writes the shipped set: model-opi.gptd, model-sarsa.gptd, decisions.bin,
//! transitions.bin, bench-opi.gptd and bench-opi-var.gptd (m = 200). `--budget` writes
//! `m<m>/bench-opi.gptd` and `m<m>/bench-opi-var.gptd` for m ∈ {64, 128, 200, 350, 600}, the
//! models of the memory-budget sweep (firmware/scripts/measure.sh). Deterministic: the same
//! seed gives byte-identical files.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, ensure};
use clap::Parser;
use gptd_core::{
    ActionKernel, EpsilonGreedy, GpSarsa, InputScaling, Learner, LearnerConfig, Next, NextPair, NoiseModel, Polynomial,
    Successor, SuccessorModel, choose_by_lookahead, choose_by_q,
};
use host_sim::firmware_data::{
    self, Expectation, Outcome, Record, StreamConfig, TestCase, freeze_state_action, freeze_state_value,
    host_expectations, reference_replay, write_decisions, write_file, write_transitions,
};
use host_sim::learner_storage::HeapStorage;
use rand_core::{Rng, SeedableRng};
use rand_xoshiro::Xoshiro256PlusPlus;

const D: usize = 88;
const LATENT: usize = 6;
const ACTIONS: usize = 6;
const GOAL_RADIUS: f64 = 0.3;
const STEP: f64 = 0.25;
const MAX_STEPS: usize = 30;
const DISCOUNT: f32 = 0.95;

/// Dictionary capacity of the shipped state-value model (deliberately not 200, the size of
/// the separate cost benchmark, so that both code paths are exercised).
const OPI_CAPACITY: usize = 150;
const SARSA_CAPACITY: usize = 200;
/// Capacity of the on-chip learner and of its f64 reference (issue 5: 32 to 64).
const STREAM_CAPACITY: u32 = 64;
const BENCH_M: usize = 200;
const BUDGET_M: [usize; 5] = [64, 128, 200, 350, 600];

#[derive(Parser)]
struct Args {
    /// Write the shipped data set into this directory (e.g. firmware/data).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Write the memory-budget sweep models into m<m>/ subdirectories of this directory.
    #[arg(long)]
    budget: Option<PathBuf>,
    /// Seed of the whole workload.
    #[arg(long, default_value_t = 2005)]
    seed: u64,
}

type ValueLearner = Learner<f64, Polynomial<f64>, HeapStorage<f64, D>, D>;
type QLearner = GpSarsa<f64, Polynomial<f64>, HeapStorage<f64, D>, D>;

fn gaussian(rng: &mut Xoshiro256PlusPlus) -> f64 {
    // Box–Muller from two uniforms in (0, 1].
    let u1 = ((rng.next_u64() >> 11) as f64 + 1.0) / (1u64 << 53) as f64;
    let u2 = (rng.next_u64() >> 11) as f64 / (1u64 << 53) as f64;
    (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
}

fn uniform(rng: &mut Xoshiro256PlusPlus) -> f64 {
    (rng.next_u64() >> 11) as f64 / (1u64 << 53) as f64
}

/// The synthetic "arm": a fixed embedding of the latent configuration into raw coordinates.
struct World {
    centre: [f64; D],
    linear: [[f64; LATENT]; D],
    quadratic: [[f64; LATENT]; D],
    offset: [f32; D],
    scale: [f32; D],
    noise: f64,
}

impl World {
    fn new(rng: &mut Xoshiro256PlusPlus, noise: f64) -> Self {
        let mut centre = [0.0; D];
        for c in centre.iter_mut() {
            *c = gaussian(rng);
        }
        let norm = centre.iter().map(|c| c * c).sum::<f64>().sqrt();
        for c in centre.iter_mut() {
            *c /= norm; // ‖centre‖ = 1: k(x, x) ≈ 8 at the goal
        }
        let mut linear = [[0.0; LATENT]; D];
        let mut quadratic = [[0.0; LATENT]; D];
        for (l, q) in linear.iter_mut().zip(quadratic.iter_mut()) {
            for v in l.iter_mut() {
                *v = 0.35 * gaussian(rng) / (D as f64).sqrt();
            }
            for v in q.iter_mut() {
                *v = 0.08 * gaussian(rng) / (D as f64).sqrt();
            }
        }
        // Raw units differ per coordinate (positions, velocities, …): exact binary scales
        // 1/4…4 and offsets in steps of 1/8, so the scaling itself adds no rounding.
        let mut offset = [0.0f32; D];
        let mut scale = [0.0f32; D];
        for i in 0..D {
            scale[i] = [0.25f32, 0.5, 1.0, 2.0, 4.0][(rng.next_u32() % 5) as usize];
            offset[i] = ((rng.next_u32() % 33) as f32 - 16.0) / 8.0;
        }
        World { centre, linear, quadratic, offset, scale, noise }
    }

    /// Raw f32 coordinates of latent configuration `z` (with fresh observation noise).
    fn observe(&self, z: &[f64; LATENT], rng: &mut Xoshiro256PlusPlus) -> [f32; D] {
        let mut x = [0.0f32; D];
        for (i, xi) in x.iter_mut().enumerate() {
            let mut s = self.centre[i] + self.noise * gaussian(rng);
            for (j, zj) in z.iter().enumerate() {
                s += self.linear[i][j] * zj + self.quadratic[i][j] * zj * zj;
            }
            *xi = (f64::from(self.offset[i]) + s / f64::from(self.scale[i])) as f32;
        }
        x
    }

    fn scaling_f64(&self) -> InputScaling<f64, D> {
        InputScaling { offset: self.offset.map(f64::from), scale: self.scale.map(f64::from) }
    }
}

fn at_goal(z: &[f64; LATENT]) -> bool {
    z[..3].iter().map(|v| v * v).sum::<f64>().sqrt() < GOAL_RADIUS
}

/// Latent dynamics: action a moves latent axis a/2 by ±STEP; the other coordinates relax.
fn step(z: &[f64; LATENT], action: usize) -> [f64; LATENT] {
    let mut n = *z;
    let sign = if action.is_multiple_of(2) { 1.0 } else { -1.0 };
    n[action / 2] += sign * STEP;
    for v in n[3..].iter_mut() {
        *v *= 0.9;
    }
    // A weak rotation couples the controlled axes, so straight-line policies are not optimal.
    let (a, b) = (n[0], n[1]);
    n[0] = a + 0.05 * b;
    n[1] = b - 0.05 * a;
    n
}

fn start_state(rng: &mut Xoshiro256PlusPlus, r_min: f64, r_max: f64) -> [f64; LATENT] {
    let mut z = [0.0; LATENT];
    let mut dir = [0.0; 3];
    for v in dir.iter_mut() {
        *v = gaussian(rng);
    }
    let n = dir.iter().map(|v| v * v).sum::<f64>().sqrt();
    let r = r_min + (r_max - r_min) * uniform(rng);
    for k in 0..3 {
        z[k] = r * dir[k] / n;
    }
    for v in z[3..].iter_mut() {
        *v = 0.5 * gaussian(rng);
    }
    z
}

/// Successors of one raw state for the learner's lookahead (the true one-step model).
struct Lookahead<'w> {
    world: &'w World,
    z: [f64; LATENT],
    rng: Xoshiro256PlusPlus,
    buffer: [f64; D],
}

impl SuccessorModel<f64, D> for Lookahead<'_> {
    type Error = std::convert::Infallible;
    fn action_count(&self) -> usize {
        ACTIONS
    }
    fn successor(&mut self, action: usize) -> Result<Successor<'_, f64, D>, Self::Error> {
        let n = step(&self.z, action);
        if at_goal(&n) {
            return Ok(Successor { reward: -1.0, next: None });
        }
        self.buffer = self.world.observe(&n, &mut self.rng).map(f64::from);
        Ok(Successor { reward: -1.0, next: Some(&self.buffer) })
    }
}

fn config(noise: NoiseModel, nu: f64) -> LearnerConfig<f64> {
    LearnerConfig { discount: f64::from(DISCOUNT), noise_variance: 0.1, ald_threshold: nu, noise }
}

/// Optimistic policy iteration with ε-greedy lookahead (Engel et al. 2005, deterministic GPTD).
fn train_opi(world: &World, rng: &mut Xoshiro256PlusPlus, episodes: usize, capacity: usize) -> Result<ValueLearner> {
    let mut l = Learner::new(Polynomial::paper(), config(NoiseModel::Deterministic, 0.01), HeapStorage::new(capacity));
    l.set_scaling(world.scaling_f64()).map_err(|e| anyhow::anyhow!("{e}"))?;
    let explore = EpsilonGreedy::new(0.1).context("epsilon")?;
    for _ in 0..episodes {
        let mut z = start_state(rng, 0.5, 2.0);
        l.start_episode(&world.observe(&z, rng).map(f64::from)).map_err(|e| anyhow::anyhow!("{e}"))?;
        for _ in 0..MAX_STEPS {
            let mut model =
                Lookahead { world, z, rng: Xoshiro256PlusPlus::seed_from_u64(rng.next_u64()), buffer: [0.0; D] };
            let choice = choose_by_lookahead(&mut l, &mut model, f64::from(DISCOUNT), explore, rng)
                .map_err(|e| anyhow::anyhow!("{e}"))?;
            z = step(&z, choice.action);
            if at_goal(&z) {
                l.observe(-1.0, Next::Terminal).map_err(|e| anyhow::anyhow!("{e}"))?;
                break;
            }
            l.observe(-1.0, Next::State(&world.observe(&z, rng).map(f64::from))).map_err(|e| anyhow::anyhow!("{e}"))?;
        }
        l.end_episode();
    }
    Ok(l)
}

/// GPSARSA with MC-GPTD noise and ε-greedy action choice on Q̂.
fn train_sarsa(world: &World, rng: &mut Xoshiro256PlusPlus, episodes: usize) -> Result<QLearner> {
    let mut q = GpSarsa::new(
        Polynomial::paper(),
        ActionKernel { cross: 0.3 },
        ACTIONS as u16,
        config(NoiseModel::MonteCarlo, 0.01),
        HeapStorage::new(SARSA_CAPACITY),
    );
    q.set_scaling(world.scaling_f64()).map_err(|e| anyhow::anyhow!("{e}"))?;
    let explore = EpsilonGreedy::new(0.1).context("epsilon")?;
    for _ in 0..episodes {
        let mut z = start_state(rng, 0.5, 2.0);
        let mut x = world.observe(&z, rng).map(f64::from);
        let mut a = choose_by_q(&mut q, &x, explore, rng).map_err(|e| anyhow::anyhow!("{e}"))?.action;
        q.start_episode(&x, a).map_err(|e| anyhow::anyhow!("{e}"))?;
        for _ in 0..MAX_STEPS {
            z = step(&z, a);
            if at_goal(&z) {
                q.observe(-1.0, NextPair::Terminal).map_err(|e| anyhow::anyhow!("{e}"))?;
                break;
            }
            x = world.observe(&z, rng).map(f64::from);
            a = choose_by_q(&mut q, &x, explore, rng).map_err(|e| anyhow::anyhow!("{e}"))?.action;
            q.observe(-1.0, NextPair::Pair(&x, a)).map_err(|e| anyhow::anyhow!("{e}"))?;
        }
        q.end_episode();
    }
    Ok(q)
}

/// A state-value learner filled to exactly `m` dictionary points by random-policy
/// episodes (the cost benchmark and the budget sweep need that exact size).
fn train_exact(world: &World, rng: &mut Xoshiro256PlusPlus, m: usize) -> Result<ValueLearner> {
    let mut l = Learner::new(Polynomial::paper(), config(NoiseModel::Deterministic, 1e-3), HeapStorage::new(m));
    l.set_scaling(world.scaling_f64()).map_err(|e| anyhow::anyhow!("{e}"))?;
    let mut episodes = 0;
    while l.len() < m {
        ensure!(episodes < 50 * m, "dictionary stuck at {} of {m} points", l.len());
        episodes += 1;
        let mut z = start_state(rng, 0.4, 2.2);
        l.start_episode(&world.observe(&z, rng).map(f64::from)).map_err(|e| anyhow::anyhow!("{e}"))?;
        for _ in 0..MAX_STEPS {
            z = step(&z, (rng.next_u32() % ACTIONS as u32) as usize);
            if at_goal(&z) {
                l.observe(-1.0, Next::Terminal).map_err(|e| anyhow::anyhow!("{e}"))?;
                break;
            }
            l.observe(-1.0, Next::State(&world.observe(&z, rng).map(f64::from))).map_err(|e| anyhow::anyhow!("{e}"))?;
        }
        l.end_episode();
    }
    Ok(l)
}

/// 100 test states (a tenth of them near the goal, so some successors are terminal) with
/// the outcome of every action.
fn test_cases(world: &World, rng: &mut Xoshiro256PlusPlus) -> Vec<TestCase<D>> {
    (0..100)
        .map(|i| {
            let z = if i % 10 == 0 { start_state(rng, 0.32, 0.5) } else { start_state(rng, 0.5, 2.0) };
            let outcomes = (0..ACTIONS)
                .map(|a| {
                    let n = step(&z, a);
                    Outcome { reward: -1.0, next: if at_goal(&n) { None } else { Some(world.observe(&n, rng)) } }
                })
                .collect();
            TestCase { state: world.observe(&z, rng), outcomes }
        })
        .collect()
}

/// A recorded stream for the on-chip learner: random-policy episodes, some ending at the
/// goal (terminal), some by time-out; long enough to fill the M = 64 dictionary and go on
/// at full capacity.
fn stream(world: &World, rng: &mut Xoshiro256PlusPlus) -> (Vec<Record<D>>, Vec<[f32; D]>) {
    let mut records = Vec::new();
    let mut visited = Vec::new();
    for e in 0..48 {
        let mut z = start_state(rng, 0.35, if e % 3 == 0 { 0.8 } else { 1.8 });
        let x = world.observe(&z, rng);
        visited.push(x);
        records.push(Record::Start(x));
        let mut ended = false;
        for _ in 0..10 {
            // Mostly goal-directed (so episodes do reach the goal), sometimes random.
            let a = if rng.next_u32().is_multiple_of(4) {
                (rng.next_u32() % ACTIONS as u32) as usize
            } else {
                let (k, v) = z[..3]
                    .iter()
                    .enumerate()
                    .fold((0, 0.0f64), |b, (k, v)| if v.abs() > b.1.abs() { (k, *v) } else { b });
                2 * k + usize::from(v > 0.0)
            };
            z = step(&z, a);
            if at_goal(&z) {
                records.push(Record::Terminal { reward: -1.0 });
                ended = true;
                break;
            }
            let x = world.observe(&z, rng);
            visited.push(x);
            records.push(Record::Step { reward: -1.0, next: x });
        }
        if !ended {
            records.push(Record::TimeOut);
        }
    }
    // Probes: every 20th visited state plus a few fresh ones the learner never saw.
    let mut probes: Vec<[f32; D]> = visited.iter().step_by(20).copied().collect();
    for _ in 0..8 {
        probes.push(world.observe(&start_state(rng, 0.4, 1.8), rng));
    }
    (records, probes)
}

fn kernel_diag_range(world: &World, rng: &mut Xoshiro256PlusPlus) -> (f64, f64) {
    let scaling = world.scaling_f64();
    let (mut lo, mut hi) = (f64::INFINITY, 0.0f64);
    for _ in 0..200 {
        let x = world.observe(&start_state(rng, 0.0, 2.0), rng).map(f64::from);
        let mut s = [0.0; D];
        scaling.apply(&x, &mut s);
        let k = (s.iter().map(|v| v * v).sum::<f64>() + 1.0).powi(3);
        lo = lo.min(k);
        hi = hi.max(k);
    }
    (lo, hi)
}

/// The cancellation in V̂(x) = Σ αᵢ k(x̃ᵢ, x): max over successors of Σ|αᵢ kᵢ| / |V̂|. The f32
/// error of a score is about this factor times the f32 error of one kernel value, which is
/// what the firmware's tie tolerance has to cover.
fn cancellation(bytes: &[u8], cases: &[TestCase<D>]) -> Result<f64> {
    let model = gptd_core::FrozenModel::<f64, D>::parse(bytes).map_err(|e| anyhow::anyhow!("{e}"))?;
    let scaling = model.scaling();
    let mut worst = 0.0f64;
    for x in cases.iter().flat_map(|c| &c.outcomes).filter_map(|o| o.next.as_ref()) {
        let mut s = [0.0; D];
        scaling.apply(&x.map(f64::from), &mut s);
        let (mut sum, mut abs) = (0.0, 0.0);
        for i in 0..model.len() {
            let dot: f64 = (0..D).map(|j| model.dictionary_value(i, j).unwrap_or(0.0) * s[j]).sum();
            let t = model.weight(i).unwrap_or(0.0) * (dot + 1.0).powi(3);
            sum += t;
            abs += t.abs();
        }
        worst = worst.max(abs / sum.abs());
    }
    Ok(worst)
}

fn write_model(dir: &Path, name: &str, bytes: &[u8]) -> Result<()> {
    write_file(&dir.join(name), bytes)?;
    println!("wrote {} ({} bytes)", dir.join(name).display(), bytes.len());
    Ok(())
}

fn shipped(out: &Path, seed: u64) -> Result<()> {
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(seed);
    let world = World::new(&mut rng, 1e-3);
    let (lo, hi) = kernel_diag_range(&world, &mut rng);
    println!("k(x, x) over 200 random states: {lo:.1} … {hi:.1}");
    ensure!(lo > 3.0 && hi < 40.0, "workload scaling drifted out of the paper's range");

    let mut opi = train_opi(&world, &mut rng, 150, OPI_CAPACITY)?;
    println!("state-value learner: m = {}, {:?}", opi.len(), opi.stats());
    let mut sarsa = train_sarsa(&world, &mut rng, 200)?;
    println!("GPSARSA learner: m = {}, {:?}", sarsa.learner().len(), sarsa.learner().stats());
    write_model(out, "model-opi.gptd", &freeze_state_value(&opi, false)?)?;
    write_model(out, "model-sarsa.gptd", &freeze_state_action(&sarsa, false)?)?;

    let cases = test_cases(&world, &mut rng);
    let expectations: Vec<Expectation> = host_expectations(&mut opi, &mut sarsa, DISCOUNT, &cases)?;
    let min_margin = |f: fn(&Expectation) -> f64| expectations.iter().map(f).fold(f64::INFINITY, f64::min);
    println!(
        "decisions: smallest host margin opi {:.3e}, sarsa {:.3e}; terminal successors {}",
        min_margin(|e| e.opi.margin()),
        min_margin(|e| e.sarsa.margin()),
        cases.iter().flat_map(|c| &c.outcomes).filter(|o| o.next.is_none()).count()
    );
    let f64_model = firmware_data::freeze_state_value_as(&opi, gptd_core::ScalarKind::F64, false)?;
    println!("state-value model: max Σ|αᵢkᵢ|/|V̂| over test successors = {:.1}", cancellation(&f64_model, &cases)?);
    write_decisions(&out.join("decisions.bin"), DISCOUNT, &cases, &expectations)?;
    println!("wrote {}", out.join("decisions.bin").display());

    let (records, probes) = stream(&world, &mut rng);
    let scaling = InputScaling { offset: world.offset, scale: world.scale };
    let config = StreamConfig {
        noise: NoiseModel::MonteCarlo,
        kernel: Polynomial { offset: 1.0, degree: 3, amplitude: 1.0 },
        discount: DISCOUNT,
        noise_variance: 0.1,
        ald_threshold: 0.005,
        scaling,
        capacity: STREAM_CAPACITY,
    };
    let reference = reference_replay(&config, &records, &probes)?;
    let mut check = firmware_data::reference_learner(&config)?;
    for r in &records {
        firmware_data::apply_record(&mut check, r)?;
    }
    println!(
        "stream: {} records, {} probes, host dictionary {} of {}, {:?}",
        records.len(),
        probes.len(),
        reference.dictionary_len,
        STREAM_CAPACITY,
        check.stats()
    );
    write_transitions(&out.join("transitions.bin"), &config, &records, &reference)?;
    println!("wrote {}", out.join("transitions.bin").display());

    let bench = train_exact(&world, &mut rng, BENCH_M)?;
    write_model(out, "bench-opi.gptd", &freeze_state_value(&bench, false)?)?;
    write_model(out, "bench-opi-var.gptd", &freeze_state_value(&bench, true)?)?;
    Ok(())
}

fn budget(dir: &Path, seed: u64) -> Result<()> {
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(seed ^ 0xB0D6E7);
    // More observation noise than the shipped workload, so that 600 well-separated
    // dictionary points exist (the cost of a model does not depend on its values).
    let world = World::new(&mut rng, 0.02);
    for m in BUDGET_M {
        let l = train_exact(&world, &mut rng, m)?;
        let sub = dir.join(format!("m{m}"));
        write_model(&sub, "bench-opi.gptd", &freeze_state_value(&l, false)?)?;
        write_model(&sub, "bench-opi-var.gptd", &freeze_state_value(&l, true)?)?;
    }
    Ok(())
}

fn main() -> Result<()> {
    let args = Args::parse();
    ensure!(args.out.is_some() || args.budget.is_some(), "give --out DIR and/or --budget DIR");
    if let Some(out) = &args.out {
        shipped(out, args.seed)?;
    }
    if let Some(dir) = &args.budget {
        budget(dir, args.seed)?;
    }
    Ok(())
}
