//! hitchbench-report: one self-contained HTML file (inline CSS and SVG; no script, font or
//! network reference) from recordings, battery results and tuning histories.
//!
//! The parts: [`envelope`] (sans-IO streaming min/max decimation to pixel columns), [`svg`]
//! (hand-written plots), [`run`] (a recording's signals, events, summary and digest; its
//! accumulator [`run::RunAcc`] is sans-IO, [`run::read_run`] streams a file through
//! `hitchbench_record::RecordingReader`), [`battery`] (battery results and tuning histories)
//! and [`html`] (the page, a pure function of what was read). The CLI (`hitchbench report`,
//! `src/cmd/report.rs`) parses arguments, reads, renders and writes the file.

pub mod battery;
pub mod envelope;
pub mod html;
pub mod run;
pub mod svg;

pub use battery::{BatteryData, TuneData, read_battery, read_tune};
pub use html::{Report, render};
pub use run::{RunData, read_run};

use std::path::PathBuf;

/// Why a report could not be made.
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    /// The recording could not be opened or read.
    #[error(transparent)]
    Record(#[from] hitchbench_record::RecordError),
    /// A file could not be read.
    #[error("{what} {}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// What was being done.
        what: &'static str,
        /// The cause.
        source: std::io::Error,
    },
    /// An input is not what was expected.
    #[error("{}: expected {expected}; {detail}", path.display())]
    BadInput {
        /// The file.
        path: PathBuf,
        /// What it should have been.
        expected: String,
        /// What was wrong.
        detail: String,
    },
}
