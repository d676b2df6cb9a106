//! Host-side check of the firmware (issue 5): builds the `decide` firmware for the
//! Cortex-M4F, runs it under `qemu-system-arm` (mps2-an386, semihosting) with a timeout,
//! parses the decisions it prints and compares them
//!
//! 1. with the host's f64 decisions stored in `firmware/data/decisions.bin` (greedy
//!    lookahead on the f64 state-value learner, greedy on the f64 GPSARSA learner): at least
//!    99 % of the non-tie test states must agree, where a disagreement whose host margin
//!    (best − runner-up) is at most 1e-3 of the score scale counts as a tie (the same rule
//!    as the on-target test, `gptd_firmware::controller::TIE_RELATIVE`, which explains it);
//! 2. with gptd-core's f32 `FrozenModel` evaluated on the host on the same model files: the
//!    same IEEE single-precision operations in the same order, so the firmware's actions
//!    and scores must match bit for bit (this pins down the on-target arithmetic and the
//!    print/parse path, independently of the f64 comparison).
//!
//! Missing tools are a failure with the install command, never a skip.

use std::collections::HashMap;
use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use gptd_core::{EpsilonGreedy, FrozenModel, Successor, SuccessorModel, choose_by_lookahead, choose_by_q};
use host_sim::firmware_data::{DecisionsFile, HostDecision, TestCase, read_decisions};
use rand_core::SeedableRng;
use rand_xoshiro::Xoshiro256PlusPlus;

const D: usize = 88;
const TARGET: &str = "thumbv7em-none-eabihf";
const TIE_RELATIVE: f64 = 1e-3;
const REQUIRED_AGREEMENT: f64 = 0.99;
const QEMU_TIMEOUT: Duration = Duration::from_secs(120);

fn firmware_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("firmware")
}

fn on_path(tool: &str) -> bool {
    std::env::var_os("PATH").map(|p| std::env::split_paths(&p).any(|d| d.join(tool).is_file())).unwrap_or(false)
}

/// Fails with the install command for every missing prerequisite.
fn require_tools() {
    let mut missing = Vec::new();
    if !on_path("qemu-system-arm") {
        missing.push("qemu-system-arm not found: apt-get install qemu-system-arm".to_string());
    }
    if !on_path("flip-link") {
        missing.push("flip-link (the firmware's linker) not found: cargo install flip-link".to_string());
    }
    let libdir = Command::new("rustc")
        .args(["--print", "target-libdir", "--target", TARGET])
        .output()
        .ok()
        .filter(|o| o.status.success())
        .map(|o| PathBuf::from(String::from_utf8_lossy(&o.stdout).trim()));
    let has_core = libdir
        .and_then(|d| std::fs::read_dir(d).ok())
        .map(|entries| entries.flatten().any(|e| e.file_name().to_string_lossy().starts_with("libcore-")))
        .unwrap_or(false);
    if !has_core {
        missing.push(format!("Rust target {TARGET} not installed: rustup target add {TARGET}"));
    }
    assert!(missing.is_empty(), "firmware test prerequisites missing:\n  {}", missing.join("\n  "));
}

/// Builds `firmware/` (its own workspace, target and runner) and returns the ELF.
fn build_firmware(bin: &str) -> PathBuf {
    let dir = firmware_dir();
    let target_dir = dir.join("target");
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    // The current directory matters: cargo reads firmware/.cargo/config.toml (target,
    // linker) from there, not from --manifest-path. Variables that would redirect or
    // rewrite the build are removed so it is the same build as `cd firmware && cargo build`.
    let out = Command::new(cargo)
        .current_dir(&dir)
        .args(["build", "--release", "--bin", bin, "--manifest-path"])
        .arg(dir.join("Cargo.toml"))
        .arg("--target-dir")
        .arg(&target_dir)
        .env_remove("CARGO_TARGET_DIR")
        .env_remove("CARGO_BUILD_TARGET")
        .env_remove("RUSTFLAGS")
        .env_remove("CARGO_ENCODED_RUSTFLAGS")
        .env_remove("FIRMWARE_DATA_DIR")
        .env_remove("FIRMWARE_LINK_MAP")
        .env_remove("FIRMWARE_LEARN_M")
        .output()
        .expect("running cargo for the firmware");
    assert!(out.status.success(), "building the firmware failed:\n{}", String::from_utf8_lossy(&out.stderr));
    target_dir.join(TARGET).join("release").join(bin)
}

/// Runs an ELF under QEMU exactly as firmware/.cargo/config.toml's runner does (same
/// machine, semihosting, -icount shift), killing it after QEMU_TIMEOUT; the program must
/// succeed.
fn run_qemu(elf: &Path) -> String {
    let (status, output, err) = run_qemu_to_exit(elf);
    assert!(status.success(), "firmware exited with {status}\nstdout:\n{output}\nstderr:\n{err}");
    output
}

/// As [`run_qemu`], whatever the program's exit status: (status, stdout, stderr).
fn run_qemu_to_exit(elf: &Path) -> (std::process::ExitStatus, String, String) {
    let mut child = Command::new("qemu-system-arm")
        .args(["-cpu", "cortex-m4", "-machine", "mps2-an386", "-nographic"])
        .args(["-semihosting-config", "enable=on,target=native", "-icount", "shift=6", "-kernel"])
        .arg(elf)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("starting qemu-system-arm");
    let mut stdout = child.stdout.take().expect("piped stdout");
    let reader = std::thread::spawn(move || {
        let mut s = String::new();
        let _ = stdout.read_to_string(&mut s);
        s
    });
    let start = Instant::now();
    let status = loop {
        if let Some(status) = child.try_wait().expect("waiting for qemu") {
            break status;
        }
        if start.elapsed() > QEMU_TIMEOUT {
            let _ = child.kill();
            let _ = child.wait();
            panic!("the firmware did not finish within {QEMU_TIMEOUT:?} under QEMU");
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    let output = reader.join().expect("stdout reader");
    let mut err = String::new();
    if let Some(mut e) = child.stderr.take() {
        let _ = e.read_to_string(&mut err);
    }
    (status, output, err)
}

/// The on-target test runner (`gptd_firmware::harness::run`, which every `firmware/tests`
/// program uses) fails a program with a failing test: exit status 1 through semihosting,
/// and the failure counted in the summary. Run with the QEMU command line of
/// firmware/.cargo/config.toml's runner, as copied in [`run_qemu`].
#[test]
fn the_on_target_runner_fails_a_program_whose_test_fails() {
    require_tools();
    let (status, output, err) = run_qemu_to_exit(&build_firmware("runner_check"));
    assert_eq!(status.code(), Some(1), "stdout:\n{output}\nstderr:\n{err}");
    assert!(output.contains("test passes ... ok") && output.contains("test fails_on_purpose ... FAILED"), "{output}");
    assert!(output.contains("the deliberate failure"), "{output}");
    assert!(output.contains("test result: FAILED. 1 passed; 1 failed;"), "{output}");
}

/// A decision line: `decision KIND INDEX ACTION best=… runner_up=… instructions=…`.
#[derive(Clone, Copy, Debug)]
struct Printed {
    action: usize,
    best: f32,
    runner_up: f32,
}

fn parse_decisions(output: &str) -> HashMap<(String, usize), Printed> {
    let mut map = HashMap::new();
    for line in output.lines().filter(|l| l.starts_with("decision ")) {
        let f: Vec<&str> = line.split_whitespace().collect();
        assert!(f.len() >= 6, "malformed decision line: {line}");
        let value = |key: &str| -> f32 {
            f.iter()
                .find_map(|t| t.strip_prefix(key))
                .unwrap_or_else(|| panic!("no {key} in: {line}"))
                .parse()
                .unwrap_or_else(|e| panic!("bad {key} in {line}: {e}"))
        };
        let p = Printed {
            action: f[3].parse().unwrap_or_else(|e| panic!("bad action in {line}: {e}")),
            best: value("best="),
            runner_up: value("runner_up="),
        };
        let index: usize = f[2].parse().unwrap_or_else(|e| panic!("bad index in {line}: {e}"));
        assert!(map.insert((f[1].to_string(), index), p).is_none(), "duplicate decision line: {line}");
    }
    map
}

struct Tally {
    agree: usize,
    ties: usize,
    disagree: Vec<String>,
}

fn tally(kind: &str, printed: &HashMap<(String, usize), Printed>, host: &[HostDecision]) -> Tally {
    let mut t = Tally { agree: 0, ties: 0, disagree: Vec::new() };
    for (i, h) in host.iter().enumerate() {
        let p = printed.get(&(kind.to_string(), i)).unwrap_or_else(|| panic!("no {kind} decision for state {i}"));
        let scale = f64::from(h.best).abs().max(f64::from(h.runner_up).abs());
        if p.action == h.action as usize {
            t.agree += 1;
        } else if h.margin() <= TIE_RELATIVE * scale {
            t.ties += 1;
        } else {
            t.disagree.push(format!(
                "state {i}: firmware {} (best {}), host {} (best {}, runner-up {})",
                p.action, p.best, h.action, h.best, h.runner_up
            ));
        }
    }
    t
}

/// The successor table of a test case, in f32 (the firmware's view of it).
struct Table<'a> {
    case: &'a TestCase<D>,
    buffer: [f32; D],
}

impl SuccessorModel<f32, D> for Table<'_> {
    type Error = std::convert::Infallible;
    fn action_count(&self) -> usize {
        self.case.outcomes.len()
    }
    fn successor(&mut self, a: usize) -> Result<Successor<'_, f32, D>, Self::Error> {
        let o = &self.case.outcomes[a];
        Ok(Successor {
            reward: o.reward,
            next: o.next.map(|x| {
                self.buffer = x;
                &self.buffer
            }),
        })
    }
}

#[test]
fn firmware_decisions_agree_with_host_f64_and_match_host_f32_bit_for_bit() {
    require_tools();
    let data = firmware_dir().join("data");
    let file: DecisionsFile<D> = read_decisions(&data.join("decisions.bin")).expect("reading decisions.bin");
    let elf = build_firmware("decide");
    let output = run_qemu(&elf);
    let printed = parse_decisions(&output);
    assert_eq!(printed.len(), 2 * file.cases.len(), "one opi and one sarsa line per test state:\n{output}");

    for (kind, host) in [
        ("opi", file.expectations.iter().map(|e| e.opi).collect::<Vec<_>>()),
        ("sarsa", file.expectations.iter().map(|e| e.sarsa).collect::<Vec<_>>()),
    ] {
        let t = tally(kind, &printed, &host);
        let decided = host.len() - t.ties;
        let agreement = if decided == 0 { 1.0 } else { t.agree as f64 / decided as f64 };
        eprintln!(
            "{kind}: {} states, {} agree, {} ties (margin ≤ {TIE_RELATIVE:e} of the score), {} disagree: agreement {:.4}",
            host.len(),
            t.agree,
            t.ties,
            t.disagree.len(),
            agreement
        );
        assert!(
            agreement >= REQUIRED_AGREEMENT,
            "{kind}: firmware agrees with the host's f64 decisions on {agreement:.4} of the non-tie states:\n  {}",
            t.disagree.join("\n  ")
        );
    }

    // The same f32 models on the host through gptd-core: identical IEEE f32 arithmetic.
    let opi_bytes = std::fs::read(data.join("model-opi.gptd")).expect("model-opi.gptd");
    let sarsa_bytes = std::fs::read(data.join("model-sarsa.gptd")).expect("model-sarsa.gptd");
    let mut opi = FrozenModel::<f32, D>::parse(&opi_bytes).expect("parsing model-opi.gptd");
    let mut sarsa = FrozenModel::<f32, D>::parse(&sarsa_bytes).expect("parsing model-sarsa.gptd");
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(0);
    for (i, case) in file.cases.iter().enumerate() {
        let mut table = Table { case, buffer: [0.0; D] };
        let c = choose_by_lookahead(&mut opi, &mut table, file.discount, EpsilonGreedy::GREEDY, &mut rng)
            .expect("host f32 lookahead");
        let q = choose_by_q(&mut sarsa, &case.state, EpsilonGreedy::GREEDY, &mut rng).expect("host f32 Q choice");
        for (kind, host) in [("opi", c), ("sarsa", q)] {
            let p = printed[&(kind.to_string(), i)];
            let runner_up = host.runner_up.unwrap_or(f32::NEG_INFINITY);
            assert!(
                p.action == host.action
                    && p.best.to_bits() == host.best_score.to_bits()
                    && p.runner_up.to_bits() == runner_up.to_bits(),
                "{kind} state {i}: firmware {p:?}, host f32 gptd-core action {} best {} runner-up {}",
                host.action,
                host.best_score,
                runner_up
            );
        }
    }
}
