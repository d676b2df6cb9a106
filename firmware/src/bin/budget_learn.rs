//! Memory-budget configuration (c): online learning with the static f32 learner of
//! capacity `LEARN_M` (`FIRMWARE_LEARN_M` overrides it for the sweep): `gptd_firmware::learn`'s
//! `Learner<…, &'static mut ArrayStorage<…>, …>`, the learner and the storage it borrows each
//! in a `.bss` static, so the configuration costs RAM but no flash beyond its code.
//!
//! Embeds no data: an on-chip i.i.d. state stream (`synthetic::StateStream`) fills the
//! dictionary to M in about M steps, then `EXTRA` more transitions run at full capacity,
//! the steady-state cost. Prints `measure budget config=learn …`.
#![no_std]
#![no_main]

use cortex_m_rt::entry;
use gptd_core::Next;
use gptd_firmware::cost::Clock;
use gptd_firmware::embedded::LEARN_M;
use gptd_firmware::harness::{Failure, run_binary};
use gptd_firmware::learn::{LEARNER_BYTES, STORAGE_BYTES, with_learner};
use gptd_firmware::synthetic::StateStream;
use gptd_firmware::{D, bench, ensure, outln, stack};
use panic_semihosting as _;

const EPISODE: usize = 10;
const EXTRA: usize = 20;

fn run(clock: &Clock) -> Result<(), Failure> {
    let mut stream = StateStream::new(0x5EED);
    let mut x = [0.0f32; D];
    let (mut growing, mut full) = (bench::Costs::default(), bench::Costs::default());
    let (r, stack_bytes) = stack::measure(|| -> Result<(), Failure> {
        let mut t = 0usize;
        while full.count < EXTRA as u64 {
            ensure!(t < 4 * LEARN_M + 100, "dictionary did not fill: {} steps", t);
            stream.next(&mut x);
            let state = core::hint::black_box(&x);
            let was_full = with_learner(|l| l.len() == l.capacity())?;
            let (res, n) = clock.measure(|| {
                with_learner(|l| {
                    if t.is_multiple_of(EPISODE) {
                        l.start_episode(state).map(|_| ())
                    } else {
                        l.observe(-1.0, Next::State(state)).map(|_| ())
                    }
                })
            });
            res??;
            if !t.is_multiple_of(EPISODE) {
                if was_full { full.add(n) } else { growing.add(n) }
            }
            t += 1;
        }
        Ok(())
    });
    r?;
    let (len, stats) = with_learner(|l| (l.len(), l.stats()))?;
    ensure!(len == LEARN_M, "dictionary {} of {}", len, LEARN_M);
    outln!(
        "measure budget config=learn M={} d={} growing_steps={} growing_instructions_mean={} growing_instructions_max={} full_steps={} instructions_full_mean={} instructions_full_max={} guards={} stack_bytes={} high_water_bytes={} learner_bytes={} storage_bytes={}",
        LEARN_M,
        D,
        growing.count,
        growing.mean(),
        growing.max,
        full.count,
        full.mean(),
        full.max,
        stats.guard_activations,
        stack_bytes,
        stack::high_water(),
        LEARNER_BYTES,
        STORAGE_BYTES
    );
    Ok(())
}

#[entry]
fn main() -> ! {
    run_binary("budget_learn", run)
}
