//! File safety at the edges of hitchbench (issue 12, classes 1 and 10).
//!
//! * [`input`]: configuration, field, map, DBC and ECU files are read only if they are regular
//!   files no larger than a limit ([`input::max_input_bytes`], 64 MiB by default, set by the
//!   CLI's `--max-input-mib`), so `/dev/zero`, a FIFO or a directory is refused with a clear
//!   message instead of being read without end.
//! * [`output`]: every file a command writes is checked against the command's inputs (same
//!   device and inode, through symlinks and hard links) and against an existing file (refused
//!   unless `force`) before anything is written; it is written to a temporary file in the
//!   target's folder and renamed into place when complete ([`output::AtomicFile`]). A
//!   recording in progress is `<out>.partial` ([`output::partial_path`]), exclusively locked
//!   (`flock`, through `std::fs::File::try_lock`) while written, and renamed to `<out>` when
//!   finalised ([`output::LockedPartial`]): after a SIGKILL the `.partial` file is what
//!   `hitchbench recover` repairs.

pub mod input;
pub mod output;

pub use input::{OpenError, open_regular_file, read, read_to_string};
pub use output::{
    AtomicFile, LockedPartial, OutputError, check_output, check_outputs, check_recording_output,
    partial_path, same_file, unique_path,
};

/// An `f64` for messages: plain notation between 1e-6 and 1e15, scientific outside (so
/// `1e308` prints as `1e308`, not as 309 digits); exact (shortest round-trip digits) either way.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ShortF64(pub f64);

impl std::fmt::Display for ShortF64 {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let v = self.0;
        let a = v.abs();
        if v == 0.0 || !v.is_finite() || (1e-6..1e15).contains(&a) {
            write!(f, "{v}")
        } else {
            write!(f, "{v:e}")
        }
    }
}

#[cfg(test)]
mod short_f64_tests {
    use super::ShortF64;

    #[test]
    fn large_and_tiny_numbers_print_short() {
        assert_eq!(ShortF64(1e308).to_string(), "1e308");
        assert_eq!(ShortF64(-2.5e-9).to_string(), "-2.5e-9");
        assert_eq!(ShortF64(0.25).to_string(), "0.25");
        assert_eq!(ShortF64(86_400.0).to_string(), "86400");
        assert_eq!(ShortF64(f64::NAN).to_string(), "NaN");
    }
}
