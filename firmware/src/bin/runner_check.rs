//! A test program with one passing and one deliberately failing test, for the host test
//! that checks the on-target runner itself (`tests/firmware_agreement.rs`): QEMU must exit
//! with a failure and the summary must count the failure, or a failing on-target test
//! would pass `cargo test` unnoticed.
#![no_std]
#![no_main]

use cortex_m_rt::entry;
use gptd_firmware::ensure;
use gptd_firmware::harness::{self, Context, Outcome, Test};
use panic_semihosting as _;

fn passes(_: &mut Context) -> Outcome {
    ensure!(core::hint::black_box(1) == 1, "one is one");
    Ok(())
}

fn fails_on_purpose(_: &mut Context) -> Outcome {
    ensure!(core::hint::black_box(1) == 2, "the deliberate failure");
    Ok(())
}

#[entry]
fn main() -> ! {
    harness::run(&[Test { name: "passes", run: passes }, Test { name: "fails_on_purpose", run: fails_on_purpose }])
}
