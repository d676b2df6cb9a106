//! Line output over semihosting without a heap.
//!
//! Each line is formatted into a fixed-capacity `heapless::String` and written with one
//! semihosting call, so lines never interleave and a long run does not pay one host
//! round-trip per `fmt` fragment.

use core::fmt::{self, Write};

/// Longest line the firmware prints (measurement lines reach about 350 bytes).
pub const LINE_CAPACITY: usize = 512;

/// Formats `args` plus a newline and writes it to the host's stdout.
///
/// A line longer than [`LINE_CAPACITY`] is cut and marked `…[truncated]` rather than lost.
pub fn line(args: fmt::Arguments<'_>) {
    let mut s: heapless::String<LINE_CAPACITY> = heapless::String::new();
    let complete = s.write_fmt(args).is_ok() && s.push('\n').is_ok();
    if !complete {
        const MARK: &str = "…[truncated]\n";
        while s.len() + MARK.len() > LINE_CAPACITY {
            s.pop();
        }
        let _ = s.push_str(MARK);
    }
    cortex_m_semihosting::hprint!("{}", s.as_str());
}

/// `println!` for the firmware: `outln!("decision opi {} {}", i, a)`.
#[macro_export]
macro_rules! outln {
    ($($arg:tt)*) => {
        $crate::out::line(format_args!($($arg)*))
    };
}
