//! A minimal on-target test runner that speaks libtest's output format.
//!
//! `cargo test` builds each `tests/*.rs` (with `harness = false`) for the thumb target and
//! runs it through the QEMU runner. The firmware prints `test NAME ... ok|FAILED` for each
//! test and the summary `test result: ok. N passed; 0 failed; …`, which is what tools that
//! count libtest lines look for, and leaves through semihosting with exit code 0 (all
//! passed) or 1, which QEMU hands to cargo.

use core::fmt::{self, Write};

use cortex_m_semihosting::debug;

use crate::cost::Clock;
use crate::outln;

/// What every test gets: the SysTick clock (there is only one SysTick).
pub struct Context {
    /// Instruction counter.
    pub clock: Clock,
}

/// A failed check: its message.
pub struct Failure(pub heapless::String<FAILURE_CAPACITY>);

/// Longest failure message kept (longer ones are cut): small enough that `Result<_, Failure>`
/// stays below 128 bytes, since failures travel up the stack by value.
pub const FAILURE_CAPACITY: usize = 120;

impl Failure {
    /// A failure from format arguments (cut at the line capacity).
    pub fn new(args: fmt::Arguments<'_>) -> Self {
        let mut s = heapless::String::new();
        let _ = s.write_fmt(args);
        Failure(s)
    }
}

impl<E: fmt::Display> From<E> for Failure {
    fn from(e: E) -> Self {
        Failure::new(format_args!("{e}"))
    }
}

/// The result of one test.
pub type Outcome = Result<(), Failure>;

/// One named test.
pub struct Test {
    /// Printed as `test NAME ... ok`.
    pub name: &'static str,
    /// The test body.
    pub run: fn(&mut Context) -> Outcome,
}

/// Fails the current test with a formatted message unless `cond` holds.
#[macro_export]
macro_rules! ensure {
    ($cond:expr, $($arg:tt)*) => {
        if !$cond {
            return Err($crate::harness::Failure::new(format_args!($($arg)*)));
        }
    };
}

/// The stack budget every on-target test program is held to.
pub const STACK_LIMIT: usize = 8 * 1024;

/// The test every test program ends with: its stack high-water mark (painted at reset, so it
/// covers all the tests before it) stays within [`STACK_LIMIT`].
pub const STACK_TEST: Test = Test { name: "stack_high_water_within_8_kib", run: stack_high_water_within_limit };

fn stack_high_water_within_limit(_: &mut Context) -> Outcome {
    let used = crate::stack::high_water();
    outln!("  stack high-water mark {} bytes of {} (region {})", used, STACK_LIMIT, crate::stack::size());
    crate::ensure!(used <= STACK_LIMIT, "stack high-water mark {} bytes", used);
    Ok(())
}

/// The body of a firmware binary: prints the banner, starts the instruction clock, runs
/// `body` and exits QEMU with its verdict (an error is printed first).
#[inline(always)] // keeps each binary's code and stack exactly as with a hand-written main
pub fn run_binary(name: &str, body: fn(&Clock) -> Result<(), Failure>) -> ! {
    crate::banner(name);
    let Some(peripherals) = cortex_m::Peripherals::take() else {
        outln!("error: core peripherals already taken");
        exit(false)
    };
    match body(&Clock::start(peripherals.SYST)) {
        Ok(()) => exit(true),
        Err(f) => {
            outln!("error: {}", f.0.as_str());
            exit(false)
        }
    }
}

/// Runs every test in order, prints libtest-style lines and exits QEMU with the verdict.
pub fn run(tests: &[Test]) -> ! {
    let Some(peripherals) = cortex_m::Peripherals::take() else {
        outln!("error: core peripherals already taken");
        exit(false);
    };
    let mut cx = Context { clock: Clock::start(peripherals.SYST) };
    outln!("");
    outln!("running {} tests", tests.len());
    // Names only: a message is printed as soon as its test fails, so the runner's frame
    // stays small (these bytes count against the 8 KiB stack budget).
    let mut failed: heapless::Vec<&'static str, 32> = heapless::Vec::new();
    let mut passed = 0usize;
    let mut failed_count = 0usize;
    for t in tests {
        match (t.run)(&mut cx) {
            Ok(()) => {
                passed += 1;
                outln!("test {} ... ok", t.name);
            }
            Err(f) => {
                failed_count += 1;
                outln!("test {} ... FAILED", t.name);
                outln!("---- {} ----", t.name);
                outln!("{}", f.0.as_str());
                // Keep the first 32 names for the summary; the count stays exact.
                let _ = failed.push(t.name);
            }
        }
    }
    if !failed.is_empty() {
        outln!("");
        outln!("failures:");
        for name in &failed {
            outln!("    {}", name);
        }
    }
    outln!("");
    outln!(
        "test result: {}. {} passed; {} failed; 0 ignored; 0 measured; 0 filtered out",
        if failed_count == 0 { "ok" } else { "FAILED" },
        passed,
        failed_count
    );
    outln!("");
    exit(failed_count == 0)
}

/// Leaves QEMU with exit code 0 (`success`) or 1.
pub fn exit(success: bool) -> ! {
    debug::exit(if success { debug::EXIT_SUCCESS } else { debug::EXIT_FAILURE });
    // Only reached on real hardware without a debugger attached: park the core.
    loop {
        cortex_m::asm::wfi();
    }
}
