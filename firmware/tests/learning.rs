//! On-target tests of online learning: the static f32 learner (capacity 32 ≤ M ≤ 64; it and
//! the storage it borrows both in `.bss`) replays the host-recorded stream and ends within
//! tolerance of the host's f64 learner, within the instruction budget per step, with no heap
//! and the stack within 8 KiB.
#![no_std]
#![no_main]

use cortex_m_rt::entry;
use gptd_core::packed_len;
use gptd_firmware::data::Transitions;
use gptd_firmware::embedded::{LEARN_M, TRANSITIONS};
use gptd_firmware::harness::{self, Context, Outcome, Test};
use gptd_firmware::learn::{self, LEARNER_BYTES, ReplayError, STORAGE_BYTES, with_learner};
use gptd_firmware::{D, ensure, outln, stack};
use panic_semihosting as _;

/// A learning step gets the same budget as one m = 200 decision.
const INSTRUCTIONS_PER_STEP: u64 = 1_000_000;

fn stream_matches_the_firmware_learner(_: &mut Context) -> Outcome {
    let file = Transitions::parse(TRANSITIONS)?;
    ensure!(
        (32..=64).contains(&LEARN_M),
        "the on-chip learner is specified for 32 ≤ M ≤ 64, this one has M = {}",
        LEARN_M
    );
    ensure!(file.capacity == LEARN_M, "file capacity {} vs learner {}", file.capacity, LEARN_M);
    ensure!(file.dictionary_len <= LEARN_M, "host dictionary {} exceeds M", file.dictionary_len);
    Ok(())
}

/// A stream recorded with other learner settings than the firmware was built with (a stale
/// build) is refused.
fn a_stream_with_other_settings_is_refused(_: &mut Context) -> Outcome {
    let file = Transitions::parse(TRANSITIONS)?;
    const NAMES: [&str; 5] = ["kernel offset", "amplitude", "discount", "noise variance", "ALD threshold"];
    for (k, name) in NAMES.iter().enumerate() {
        let mut other = file;
        other.params[k] = f32::from_bits(other.params[k].to_bits() ^ 1);
        ensure!(learn::configure(&other) == Err(ReplayError::ConfigMismatch), "{} one bit off is accepted", name);
    }
    let (mut degree, mut noise, mut capacity) = (file, file, file);
    degree.degree += 1;
    noise.noise ^= 1;
    capacity.capacity += 1;
    ensure!(learn::configure(&degree) == Err(ReplayError::ConfigMismatch), "another degree is accepted");
    ensure!(learn::configure(&noise) == Err(ReplayError::ConfigMismatch), "another noise model is accepted");
    let expected = ReplayError::Capacity { file: LEARN_M + 1, firmware: LEARN_M };
    ensure!(learn::configure(&capacity) == Err(expected), "another capacity is accepted");
    Ok(())
}

fn learner_is_a_static_of_the_documented_size(_: &mut Context) -> Outcome {
    // ArrayStorage: dictionary M·D + tags M (u16) + two packed triangles + 8 vectors of M.
    let storage = 4 * (LEARN_M * D + 2 * packed_len(LEARN_M) + 8 * LEARN_M) + 2 * LEARN_M;
    ensure!(STORAGE_BYTES == storage, "storage is {} bytes, formula {}", STORAGE_BYTES, storage);
    ensure!(
        LEARNER_BYTES >= storage && LEARNER_BYTES < storage + 2048,
        "learner is {} bytes, storage {}",
        LEARNER_BYTES,
        storage
    );
    with_learner(|_| ())?; // builds the learner around its storage on first use
    let Some((learner_at, storage_at)) = learn::addresses() else {
        return Err(harness::Failure::from("learner not built"));
    };
    let (lo, hi) = stack::bounds();
    let (bss_lo, bss_hi) = bss_bounds();
    for (what, at, bytes) in
        [("learner", learner_at, LEARNER_BYTES - STORAGE_BYTES), ("storage", storage_at, STORAGE_BYTES)]
    {
        ensure!(at >= 0x2000_0000 && !(lo..hi).contains(&at), "{} at {:#x} is not a RAM static", what, at);
        // In `.bss`, not `.data`: zeroed at reset, so it has no image in flash.
        ensure!(
            at >= bss_lo && at + bytes <= bss_hi,
            "{} at {:#x}..{:#x} is outside .bss {:#x}..{:#x}",
            what,
            at,
            at + bytes,
            bss_lo,
            bss_hi
        );
    }
    outln!(
        "  learner: {} bytes at {:#x}, storage {} bytes at {:#x} (formula {} bytes), .bss {:#x}..{:#x}",
        LEARNER_BYTES - STORAGE_BYTES,
        learner_at,
        STORAGE_BYTES,
        storage_at,
        storage,
        bss_lo,
        bss_hi
    );
    Ok(())
}

unsafe extern "C" {
    // cortex-m-rt's `link.x`: the `.bss` region, zeroed by the reset handler.
    static __sbss: u32;
    static __ebss: u32;
}

/// (start, end) of `.bss`.
fn bss_bounds() -> (usize, usize) {
    // Taking the address of an extern static is safe; its contents are never read.
    (&raw const __sbss as usize, &raw const __ebss as usize)
}

fn replay_ends_within_tolerance_of_host_f64(cx: &mut Context) -> Outcome {
    let file = Transitions::parse(TRANSITIONS)?;
    learn::configure(&file)?;
    let costs = learn::replay(&file, &cx.clock)?;
    // The error figures, recomputed here from what each probe saw.
    let (mut mean_error, mut mean_scale, mut variance_error, mut variance_scale) = (0.0f64, 0.0f64, 0.0f64, 0.0f64);
    let errors = learn::compare_probes(&file, |_, firmware, host| {
        mean_error = mean_error.max((f64::from(firmware.mean) - f64::from(host.mean)).abs());
        mean_scale = mean_scale.max(f64::from(host.mean).abs());
        variance_error = variance_error.max((f64::from(firmware.variance) - f64::from(host.variance)).abs());
        variance_scale = variance_scale.max(f64::from(host.variance));
    })?;
    ensure!(
        mean_scale > 0.0 && variance_scale > 0.0 && mean_error > 0.0,
        "degenerate probes: mean scale {:e}, variance scale {:e}, f32 mean error {:e}",
        mean_scale,
        variance_scale,
        mean_error
    );
    ensure!(
        errors.mean == mean_error / mean_scale && errors.variance == variance_error / variance_scale,
        "reported errors {:e} / {:e}, recomputed {:e} / {:e}",
        errors.mean,
        errors.variance,
        mean_error / mean_scale,
        variance_error / variance_scale
    );
    let (len, stats) = with_learner(|l| (l.len(), l.stats()))?;
    outln!(
        "  M={} records={} dictionary={} (host {}) max_rel_mean_error={:e} (tol {:e}) max_rel_variance_error={:e} (tol {:e}) capacity_refusals={} guards={}",
        LEARN_M,
        file.records,
        len,
        file.dictionary_len,
        errors.mean,
        learn::MEAN_TOLERANCE,
        errors.variance,
        learn::VARIANCE_TOLERANCE,
        stats.capacity_refusals,
        stats.guard_activations
    );
    outln!(
        "  instructions per learning step: mean {} max {} at full capacity {} ({} steps)",
        costs.mean(),
        costs.max,
        costs.full_mean(),
        costs.full_steps
    );
    ensure!(len == file.dictionary_len, "dictionary size {} but host {}", len, file.dictionary_len);
    ensure!(errors.mean <= learn::MEAN_TOLERANCE, "mean error {:e}", errors.mean);
    ensure!(errors.variance <= learn::VARIANCE_TOLERANCE, "variance error {:e}", errors.variance);
    ensure!(stats.guard_activations == 0, "{} numerical guards fired in f32", stats.guard_activations);
    ensure!(costs.max <= INSTRUCTIONS_PER_STEP, "{} instructions in one learning step", costs.max);
    Ok(())
}

#[entry]
fn main() -> ! {
    harness::run(&[
        Test { name: "stream_matches_the_firmware_learner", run: stream_matches_the_firmware_learner },
        Test { name: "learner_is_a_static_of_the_documented_size", run: learner_is_a_static_of_the_documented_size },
        Test { name: "a_stream_with_other_settings_is_refused", run: a_stream_with_other_settings_is_refused },
        Test { name: "replay_ends_within_tolerance_of_host_f64", run: replay_ends_within_tolerance_of_host_f64 },
        harness::STACK_TEST,
    ])
}
