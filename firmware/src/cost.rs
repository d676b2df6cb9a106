//! Instruction counting with SysTick under QEMU's `-icount`.
//!
//! QEMU does not emulate the DWT cycle counter (it reads 0). With `-icount shift=N` every
//! instruction advances virtual time by 2^N ns, and the mps2 SysTick runs from a 25 MHz
//! clock, so one instruction is 25·2^N/1000 ticks: **instructions = ticks·40/2^N**. These are
//! instruction counts, not Cortex-M4 cycles (a `VDIV` counts 1 but takes 14 cycles; loads
//! take 2). The 24-bit down-counter wraps every 2^24 ticks (≈10.5 M instructions at
//! N = 6); the SysTick exception counts the wraps, so windows of any length are exact.
//! [`Clock::calibrate`] checks the conversion against 1000 `NOP`s, which catches a runner
//! whose `-icount shift` differs from [`ICOUNT_SHIFT`].

use core::sync::atomic::{AtomicU32, Ordering};

use cortex_m::peripheral::SYST;
use cortex_m::peripheral::syst::SystClkSource;
use cortex_m_rt::exception;

/// The `-icount shift` the runner in `.cargo/config.toml` passes to QEMU.
pub const ICOUNT_SHIFT: u32 = 6;
const RELOAD: u32 = 0x00FF_FFFF;

static WRAPS: AtomicU32 = AtomicU32::new(0);

#[exception]
fn SysTick() {
    WRAPS.fetch_add(1, Ordering::Relaxed);
}

/// A free-running tick counter built on SysTick.
pub struct Clock {
    _syst: SYST,
    overhead: u64,
}

/// The result of the NOP calibration.
#[derive(Clone, Copy, Debug)]
pub struct Calibration {
    /// Instructions counted for an empty window (subtracted from every measurement).
    pub empty_window: u64,
    /// Instructions counted for 1000 `NOP`s, window overhead removed (should be 1000).
    pub nops_1000: u64,
}

impl Clock {
    /// Starts SysTick from the core clock with the wrap interrupt enabled.
    pub fn start(mut syst: SYST) -> Self {
        syst.set_clock_source(SystClkSource::Core);
        syst.set_reload(RELOAD);
        syst.clear_current();
        syst.enable_interrupt();
        syst.enable_counter();
        let mut clock = Clock { _syst: syst, overhead: 0 };
        clock.overhead = clock.raw_window(|| ()).1;
        clock
    }

    /// Ticks since [`Clock::start`]; consistent across a wrap (re-read if one intervened).
    #[inline(always)]
    pub fn now(&self) -> u64 {
        loop {
            let before = WRAPS.load(Ordering::Acquire);
            let current = SYST::get_current();
            let after = WRAPS.load(Ordering::Acquire);
            if before == after {
                return (u64::from(before) << 24) + u64::from(RELOAD - current);
            }
        }
    }

    /// Instructions for `ticks` SysTick ticks, rounded to nearest.
    pub fn instructions(ticks: u64) -> u64 {
        (ticks * 40 + (1 << (ICOUNT_SHIFT - 1))) >> ICOUNT_SHIFT
    }

    #[inline(never)]
    fn raw_window<R>(&self, f: impl FnOnce() -> R) -> (R, u64) {
        let t0 = self.now();
        let r = core::hint::black_box(f());
        let mut t1 = self.now();
        if t1 < t0 {
            // A wrap happened with interrupts masked (the window sat inside a critical
            // section) and was not counted yet: add the one period it can have been.
            t1 += 1 << 24;
        }
        (r, Self::instructions(t1 - t0))
    }

    /// Runs `f` and returns its result and the instructions it executed (the empty-window
    /// overhead measured at start-up removed). Inputs captured by `f` should go through
    /// `core::hint::black_box` so the work is not hoisted out of the window.
    pub fn measure<R>(&self, f: impl FnOnce() -> R) -> (R, u64) {
        let (r, n) = self.raw_window(f);
        (r, n.saturating_sub(self.overhead))
    }

    /// Counts 1000 `NOP`s and an empty window.
    pub fn calibrate(&self) -> Calibration {
        let (_, nops) = self.measure(thousand_nops);
        Calibration { empty_window: self.overhead, nops_1000: nops }
    }
}

/// Exactly 1000 `NOP` instructions (plus the call and return around them).
#[inline(never)]
#[allow(unsafe_code)]
fn thousand_nops() {
    // SAFETY: NOPs touch no memory, registers or flags.
    unsafe { core::arch::asm!(".rept 1000", "nop", ".endr", options(nomem, nostack, preserves_flags)) }
}
