//! Stack high-water marks by stack painting.
//!
//! `cortex-m-rt`'s `paint-stack` feature fills the whole stack (`_stack_end` up to
//! `_stack_start`; with flip-link that region sits at the bottom of RAM, below the statics)
//! with `0xCCCC_CCCC` at reset. The deepest word no longer holding the paint marks the
//! high-water mark. [`measure`] re-paints the unused part below the current stack pointer
//! first, so it reports what one call used on top of its caller.
#![allow(unsafe_code)] // raw reads and writes of the unused stack region; see each SAFETY note

use core::sync::atomic::{AtomicUsize, Ordering};

/// The deepest use seen before the latest re-paint (re-painting erases the old marks).
static PEAK: AtomicUsize = AtomicUsize::new(0);

/// The value `paint-stack` writes.
pub const PAINT: u32 = 0xCCCC_CCCC;
/// Bytes left unpainted just below the stack pointer when re-painting (the painting loop's
/// own frame lives there), and so the resolution of [`measure`].
pub const GUARD: usize = 64;

unsafe extern "C" {
    static _stack_start: u32;
    static _stack_end: u32;
}

/// (lowest, highest) address of the stack region; the stack grows down from the highest.
pub fn bounds() -> (usize, usize) {
    // Taking the address of an extern static is safe; its contents are never read.
    (&raw const _stack_end as usize, &raw const _stack_start as usize)
}

/// Size of the stack region in bytes.
pub fn size() -> usize {
    let (lo, hi) = bounds();
    hi - lo
}

/// Lowest address whose word no longer holds the paint (the deepest point the stack reached).
fn deepest_used() -> usize {
    let (lo, hi) = bounds();
    let mut a = lo;
    while a < hi {
        // SAFETY: `a` is a word-aligned address inside the stack region defined by the linker
        // script; reading it is a plain RAM read (volatile, so it is not elided).
        let w = unsafe { core::ptr::read_volatile(a as *const u32) };
        if w != PAINT {
            break;
        }
        a += 4;
    }
    a
}

/// Bytes of stack used since reset at the deepest point (the whole-run high-water mark).
pub fn high_water() -> usize {
    PEAK.load(Ordering::Relaxed).max(bounds().1 - deepest_used())
}

#[inline(never)]
fn repaint_below(sp: usize) {
    let (lo, _) = bounds();
    let mut a = lo;
    while a + GUARD < sp {
        // SAFETY: `a` lies between the bottom of the stack region and 64 bytes below the
        // current stack pointer: memory no live frame uses (the stack grows down, and the
        // frames of this function and its callers are above `sp - GUARD`).
        unsafe { core::ptr::write_volatile(a as *mut u32, PAINT) };
        a += 4;
    }
}

/// Runs `f` and returns its result with the bytes of stack it used below the caller's
/// stack pointer (resolution [`GUARD`] bytes: a result of `GUARD` means "at most that").
pub fn measure<R>(f: impl FnOnce() -> R) -> (R, usize) {
    let sp = cortex_m::register::msp::read() as usize;
    PEAK.fetch_max(high_water(), Ordering::Relaxed);
    repaint_below(sp);
    let r = core::hint::black_box(f());
    let used = sp.saturating_sub(deepest_used());
    (r, used.max(GUARD))
}
