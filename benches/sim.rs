//! Simulator benchmarks: one force (derivative) evaluation, one integrator substep, one
//! decision interval, for both presets; plus the two headline figures, printed as plain
//! lines before criterion's tables:
//! - `rl-competition` environment steps per second at dt 0.2 (25 RK4 substeps per 5-unit
//!   step) on one core (floor 20,000);
//! - `paper-si` real-time factor of a 4 s episode (floor 1,000×).
//!
//! Run with `cargo bench --bench sim` (add `-- --quick` for a fast pass).

use std::hint::black_box;
use std::time::{Duration, Instant};

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use host_sim::arm::{Activations, ArmConfig, ArmModel, ArmState, BaseMode, Preset, StepOptions};

/// A mid-motion state: a few decisions of mixed activations from rest.
fn warm_state(m: &ArmModel) -> ArmState {
    let mut s = m.initial_state();
    for name in ["all-transverse", "proximal-dorsal"] {
        let act = Activations::named(name, m.compartments()).expect("known action");
        s = m.step(&s, &act, &[]).expect("warm-up step").state;
    }
    s
}

const EPISODE: [&str; 10] = [
    "all-transverse",
    "proximal-dorsal",
    "distal-ventral",
    "all-transverse",
    "proximal-ventral",
    "distal-dorsal",
    "ccw",
    "all-transverse",
    "cw",
    "zero",
];

/// Runs `f` repeatedly for about `budget` and returns seconds per call.
fn time_per_call(budget: Duration, mut f: impl FnMut()) -> f64 {
    f();
    let start = Instant::now();
    let mut calls = 0u32;
    while start.elapsed() < budget || calls < 3 {
        f();
        calls += 1;
    }
    start.elapsed().as_secs_f64() / f64::from(calls)
}

fn headline_figures() {
    let rl =
        ArmModel::new(ArmConfig::preset(Preset::RlCompetition, BaseMode::Rotating)).expect("rl-competition preset");
    let s = warm_state(&rl);
    let act = Activations::named("all-dorsal", 10).expect("known action");
    let mut ws = rl.workspace();
    let opts = StepOptions::default();
    let t = time_per_call(Duration::from_secs(2), || {
        black_box(rl.step_with(black_box(&s), &act, &[], &opts, &mut ws).expect("step"));
    });
    println!(
        "sim figure: rl-competition dt 0.2 ({} substeps/step): {:.0} env steps/s on one core (floor 20000)",
        rl.substeps_per_decision(),
        1.0 / t
    );
    for base in [BaseMode::Fixed, BaseMode::Rotating] {
        let si = ArmModel::new(ArmConfig::preset(Preset::PaperSi, base).with_gravity(9.8)).expect("paper-si preset");
        let mut ws = si.workspace();
        let acts: Vec<Activations> =
            EPISODE.iter().map(|n| Activations::named(n, si.compartments()).expect("known action")).collect();
        let t = time_per_call(Duration::from_secs(3), || {
            let mut s = si.initial_state();
            for a in &acts {
                s = si.step_with(&s, a, &[], &opts, &mut ws).expect("step").state;
            }
            black_box(s);
        });
        println!(
            "sim figure: paper-si {base:?} dt {:.3e} s: 4 s episode in {:.2} ms = {:.1}x real time (floor 1000x)",
            si.dt(),
            t * 1e3,
            4.0 / t
        );
    }
}

fn bench_preset(c: &mut Criterion, preset: Preset) {
    let m = ArmModel::new(ArmConfig::preset(preset, BaseMode::Rotating).with_gravity(if preset == Preset::PaperSi {
        9.8
    } else {
        0.01
    }))
    .expect("preset");
    let s = warm_state(&m);
    let act = Activations::named("all-dorsal", m.compartments()).expect("known action");
    let mut out = vec![[0.0; 2]; m.node_count()];
    let mut ws = m.workspace();
    let opts = StepOptions::default();
    let mut g = c.benchmark_group(preset.name());
    g.throughput(Throughput::Elements(1));
    g.bench_function("forces", |b| {
        b.iter(|| m.forces_raw(black_box(s.nodes()), &act, s.base_omega(), &mut out).expect("forces"))
    });
    g.bench_function("substep", |b| b.iter(|| m.substep_once(black_box(&s), &act, &mut ws).expect("substep")));
    if preset == Preset::PaperSi {
        g.sample_size(10);
    }
    g.bench_function("decision_interval", |b| {
        b.iter(|| m.step_with(black_box(&s), &act, &[], &opts, &mut ws).expect("step"))
    });
    g.finish();
}

fn benches(c: &mut Criterion) {
    headline_figures();
    bench_preset(c, Preset::RlCompetition);
    bench_preset(c, Preset::PaperSi);
}

criterion_group!(sim, benches);
criterion_main!(sim);
