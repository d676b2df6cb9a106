//! Build script: picks the link map, stages the embedded data files and turns the facts the
//! firmware needs at compile time (dictionary sizes for static scratch buffers, the on-chip
//! learner's capacity, kernel and hyper-parameters for its `const` initialiser) into
//! constants, read from the files' headers so they can never disagree with the data.
//!
//! Environment:
//! * `FIRMWARE_LINK_MAP` = `m4` (default: `memory/m4.x`, 1 MiB flash / 192 KiB RAM, an
//!   STM32F4-class part) or `m7` (`memory/m7.x`, 2 MiB flash / 1 MiB RAM), used by
//!   `scripts/measure.sh`. The chosen map is copied to `OUT_DIR/memory.x`, which
//!   cortex-m-rt's `link.x` INCLUDEs. There is deliberately no `memory.x` in the package
//!   root: the linker runs there and would find that file first, silently ignoring the
//!   selection.
//! * `FIRMWARE_DATA_DIR`: a directory searched before `data/` for each data file, so the
//!   memory-budget sweep can swap in models of other sizes without touching `data/`. It must
//!   exist, and hold the four files `octo firmware-data` writes together, or none of them and
//!   a benchmark model.
//! * `FIRMWARE_LEARN_M`: overrides the on-chip learner's capacity (default: the capacity
//!   recorded in `transitions.bin`). Only `budget_learn` is meant to be built with it: the
//!   replaying binaries and tests then refuse the file's capacity, as they must.

use std::env;
use std::fmt::Write as _;
use std::fs;
use std::path::PathBuf;

/// Every file the firmware embeds, with what it is for.
const FILES: [&str; 6] = [
    "model-opi.gptd",     // the shipped state-value controller
    "model-sarsa.gptd",   // the shipped GPSARSA controller
    "decisions.bin",      // test states, successors and host f64 decisions
    "transitions.bin",    // the stream the on-chip learner replays, with host f64 results
    "bench-opi.gptd",     // m = 200 state-value model, mean only (the cost target)
    "bench-opi-var.gptd", // the same with variance factors (mean-plus-variance budget)
];

/// The files `octo firmware-data` writes together: the decisions and the stream were made
/// with those two models, so they are taken from one directory or not at all.
const WRITTEN_TOGETHER: [&str; 4] = ["model-opi.gptd", "model-sarsa.gptd", "decisions.bin", "transitions.bin"];

const D: usize = 88;

/// Stops the build with `msg` (cargo prints the script's stderr; a panic would add a
/// backtrace hint that says nothing about the data).
fn fail(msg: &str) -> ! {
    eprintln!(
        "error: {msg}\n(the data files come from `octo firmware-data` after training, or from \
         `cargo run --release -p host-sim --example synthetic_firmware_data` until then; \
         see firmware/data/FORMAT.md)"
    );
    std::process::exit(1)
}

fn u16_at(b: &[u8], o: usize) -> u16 {
    u16::from_le_bytes([b[o], b[o + 1]])
}
fn u32_at(b: &[u8], o: usize) -> u32 {
    u32::from_le_bytes([b[o], b[o + 1], b[o + 2], b[o + 3]])
}

struct Model {
    m: u32,
    d: u32,
    actions: u32,
    variance: bool,
    state_action: bool,
}

fn model_header(name: &str, b: &[u8]) -> Model {
    if b.len() < 64 || &b[..8] != b"GPTDMODL" || u16_at(b, 8) != 1 {
        fail(&format!("{name}: not a version-1 GPTD model file"));
    }
    if b[10] != 4 {
        fail(&format!("{name}: the firmware runs f32 models; this file stores {}-byte reals", b[10]));
    }
    Model {
        d: u32_at(b, 12),
        m: u32_at(b, 16),
        actions: u32_at(b, 20),
        variance: b[11] & 1 != 0,
        state_action: b[11] & 2 != 0,
    }
}

fn f32_lit(b: &[u8], o: usize) -> String {
    // Exact: the bit pattern, so the const initialiser equals the file's value bit for bit.
    format!("f32::from_bits({:#010x})", u32_at(b, o))
}

fn main() {
    let manifest = PathBuf::from(env::var_os("CARGO_MANIFEST_DIR").expect("cargo sets CARGO_MANIFEST_DIR"));
    let out = PathBuf::from(env::var_os("OUT_DIR").expect("cargo sets OUT_DIR"));
    println!("cargo::rerun-if-changed=build.rs");
    println!("cargo::rerun-if-env-changed=FIRMWARE_LINK_MAP");
    println!("cargo::rerun-if-env-changed=FIRMWARE_DATA_DIR");
    println!("cargo::rerun-if-env-changed=FIRMWARE_LEARN_M");

    let map = env::var("FIRMWARE_LINK_MAP").unwrap_or_else(|_| "m4".into());
    let map_file = match map.as_str() {
        "m4" => "memory/m4.x",
        "m7" => "memory/m7.x",
        other => fail(&format!("FIRMWARE_LINK_MAP={other}: expected m4 or m7")),
    };
    let memory = fs::read(manifest.join(map_file)).unwrap_or_else(|e| fail(&format!("{map_file}: {e}")));
    if manifest.join("memory.x").exists() {
        fail("firmware/memory.x must not exist: the linker would read it instead of the selected map");
    }
    fs::write(out.join("memory.x"), memory).unwrap_or_else(|e| fail(&format!("OUT_DIR/memory.x: {e}")));
    println!("cargo::rerun-if-changed={map_file}");
    println!("cargo::rustc-link-search={}", out.display());
    // cortex-m-rt's linker script (it INCLUDEs memory.x from the search path above).
    println!("cargo::rustc-link-arg=-Tlink.x");

    let override_dir = env::var_os("FIRMWARE_DATA_DIR").map(|d| {
        let d = PathBuf::from(d);
        if d.is_absolute() { d } else { manifest.join(d) }
    });
    if let Some(dir) = &override_dir {
        if !dir.is_dir() {
            fail(&format!("FIRMWARE_DATA_DIR={}: no such directory", dir.display()));
        }
        let present: Vec<&str> = WRITTEN_TOGETHER.into_iter().filter(|n| dir.join(n).is_file()).collect();
        let benchmarks = FILES.iter().filter(|n| !WRITTEN_TOGETHER.contains(n)).any(|n| dir.join(n).is_file());
        match present.len() {
            // Only benchmark models (the memory-budget sweep): the rest comes from data/.
            0 if benchmarks => println!(
                "cargo::warning=FIRMWARE_DATA_DIR={} holds benchmark models only: the controllers, decisions and \
                 stream come from firmware/data",
                dir.display()
            ),
            // A mistyped directory would otherwise test the committed controllers instead.
            0 => fail(&format!(
                "FIRMWARE_DATA_DIR={} holds none of the data files {FILES:?}: is it the directory `octo \
                 firmware-data --out` wrote?",
                dir.display()
            )),
            n if n == WRITTEN_TOGETHER.len() => {}
            _ => fail(&format!(
                "FIRMWARE_DATA_DIR={} holds {present:?} but not all of {WRITTEN_TOGETHER:?}, which `octo \
                 firmware-data` writes together: mixed with firmware/data's, the decisions would be another \
                 model's",
                dir.display()
            )),
        }
    }
    let mut sources = String::new();
    let mut bytes = std::collections::HashMap::new();
    for name in FILES {
        let candidates: Vec<PathBuf> =
            override_dir.iter().map(|d| d.join(name)).chain([manifest.join("data").join(name)]).collect();
        for c in &candidates {
            println!("cargo::rerun-if-changed={}", c.display());
        }
        let path = candidates
            .iter()
            .find(|p| p.is_file())
            .unwrap_or_else(|| fail(&format!("data file {name} not found in {candidates:?}")));
        let data = fs::read(path).unwrap_or_else(|e| fail(&format!("{}: {e}", path.display())));
        fs::write(out.join(name), &data).unwrap_or_else(|e| fail(&format!("OUT_DIR/{name}: {e}")));
        let shown = path.strip_prefix(&manifest).unwrap_or(path);
        let _ = write!(sources, "{name}={} ", shown.display());
        bytes.insert(name, data);
    }

    let mut g = String::new();
    let _ = writeln!(g, "// Generated by build.rs from the headers of the embedded data files.");
    let _ = writeln!(g, "/// Which file each embedded blob came from (printed by the binaries).");
    let _ = writeln!(g, "pub const DATA_SOURCES: &str = {:?};", sources.trim_end());
    let _ = writeln!(g, "/// The link map the firmware was built for (`m4` or `m7`).");
    let _ = writeln!(g, "pub const LINK_MAP: &str = {map:?};");

    for (name, konst, want_sa, want_var) in [
        ("model-opi.gptd", "OPI", false, None),
        ("model-sarsa.gptd", "SARSA", true, None),
        ("bench-opi.gptd", "BENCH", false, Some(false)),
        ("bench-opi-var.gptd", "BENCH_VAR", false, Some(true)),
    ] {
        let h = model_header(name, &bytes[name]);
        if h.d as usize != D {
            fail(&format!("{name}: input dimension {} but the firmware is built for d = {D}", h.d));
        }
        if h.state_action != want_sa {
            fail(&format!("{name}: expected a {} model", if want_sa { "state-action" } else { "state-value" }));
        }
        if let Some(v) = want_var.filter(|v| *v != h.variance) {
            let what = if v { "missing" } else { "present (want mean only)" };
            fail(&format!("{name}: variance factors {what}"));
        }
        let _ = writeln!(g, "/// Dictionary size m of `{name}`.");
        let _ = writeln!(g, "pub const {konst}_M: usize = {};", h.m);
        let _ = writeln!(g, "/// Action count of `{name}` (0 for a state-value model).");
        let _ = writeln!(g, "pub const {konst}_ACTIONS: usize = {};", h.actions);
    }

    let dec = &bytes["decisions.bin"];
    if dec.len() < 28 || &dec[..8] != b"OCTODECI" || u16_at(dec, 8) != 1 {
        fail("decisions.bin: not a version-1 OCTODECI file");
    }
    if u32_at(dec, 12) as usize != D {
        fail(&format!("decisions.bin: d = {} but the firmware is built for d = {D}", u32_at(dec, 12)));
    }
    let _ = writeln!(g, "/// Number of test states in `decisions.bin`.");
    let _ = writeln!(g, "pub const DECISION_STATES: usize = {};", u32_at(dec, 16));
    let _ = writeln!(g, "/// Number of actions per test state in `decisions.bin`.");
    let _ = writeln!(g, "pub const DECISION_ACTIONS: usize = {};", u32_at(dec, 20));

    let t = &bytes["transitions.bin"];
    if t.len() < 52 || &t[..8] != b"OCTOSTRM" || u16_at(t, 8) != 1 {
        fail("transitions.bin: not a version-1 OCTOSTRM file");
    }
    let noise = match t[10] {
        0 => "Deterministic",
        1 => "MonteCarlo",
        n => fail(&format!("transitions.bin: unknown noise model {n}")),
    };
    if t[11] != 1 {
        fail(&format!("transitions.bin: kernel code {} (only 1 = polynomial is supported)", t[11]));
    }
    let degree = u32_at(t, 12);
    if u32_at(t, 16) as usize != D {
        fail(&format!("transitions.bin: d = {} but the firmware is built for d = {D}", u32_at(t, 16)));
    }
    let capacity = match env::var("FIRMWARE_LEARN_M") {
        Ok(v) => v.parse::<u32>().unwrap_or_else(|_| fail(&format!("FIRMWARE_LEARN_M={v}: not a number"))),
        Err(_) => u32_at(t, 20),
    };
    if capacity == 0 || capacity > 65535 {
        fail(&format!("transitions.bin: capacity {capacity} out of range"));
    }
    let _ = writeln!(g, "/// Capacity M of the on-chip learner (the M the host's reference learner used).");
    let _ = writeln!(g, "pub const LEARN_M: usize = {capacity};");
    let _ = writeln!(g, "/// Packed triangle length M(M+1)/2 of the on-chip learner.");
    let _ = writeln!(g, "pub const LEARN_P: usize = {};", capacity as usize * (capacity as usize + 1) / 2);
    let _ = writeln!(g, "/// The on-chip learner's kernel, as recorded in `transitions.bin`.");
    let _ = writeln!(
        g,
        "pub const LEARN_KERNEL: gptd_core::Polynomial<f32> = gptd_core::Polynomial {{ offset: {}, degree: {degree}, amplitude: {} }};",
        f32_lit(t, 32),
        f32_lit(t, 36)
    );
    let _ = writeln!(g, "/// The on-chip learner's hyper-parameters, as recorded in `transitions.bin`.");
    let _ = writeln!(
        g,
        "pub const LEARN_CONFIG: gptd_core::LearnerConfig<f32> = gptd_core::LearnerConfig {{ discount: {}, noise_variance: {}, ald_threshold: {}, noise: gptd_core::NoiseModel::{noise} }};",
        f32_lit(t, 40),
        f32_lit(t, 44),
        f32_lit(t, 48)
    );
    fs::write(out.join("generated.rs"), g).unwrap_or_else(|e| fail(&format!("OUT_DIR/generated.rs: {e}")));
}
