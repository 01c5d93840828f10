//! The crate's one error type.

use std::path::PathBuf;

/// Errors of recording, reading and recovering. Each names the file it concerns.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    /// Opening, reading or writing a file failed.
    #[error("{path}: {action}")]
    Io {
        /// The file.
        path: PathBuf,
        /// What was being done (`"creating the recording"`, `"reading"`).
        action: &'static str,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
    /// The MCAP library refused a write.
    #[error("{path}: writing MCAP")]
    Write {
        /// The file.
        path: PathBuf,
        /// The library's error.
        #[source]
        source: mcap::McapError,
    },
    /// The file is not a complete, valid MCAP (strict reading), or nothing could be read from it.
    #[error("{path}: damaged MCAP at byte {offset}: expected {expected}; {detail}")]
    Damaged {
        /// The file.
        path: PathBuf,
        /// Byte offset of the first damaged record (or where the file ends early).
        offset: u64,
        /// What the reader expected there.
        expected: String,
        /// What it found instead.
        detail: String,
    },
    /// A message's payload does not decode as the record its channel declares.
    #[error("{path}: message {sequence} on {topic} at log time {log_time_ns} ns: {detail}")]
    BadPayload {
        /// The file.
        path: PathBuf,
        /// The channel's topic.
        topic: String,
        /// The message's sequence number.
        sequence: u32,
        /// Its log time.
        log_time_ns: u64,
        /// What is wrong.
        detail: String,
    },
    /// A channel registration is invalid (duplicate topic, bad schema, too many channels).
    #[error("channel {topic}: {detail}")]
    Channel {
        /// The topic.
        topic: String,
        /// What is wrong.
        detail: String,
    },
    /// An output refused or not written (same file as an input, exists, locked).
    #[error(transparent)]
    Output(#[from] hitchbench_files::OutputError),
    /// The recorder's writer thread is gone (it failed earlier or was finished).
    #[error("{path}: the recorder's writer thread has stopped: {detail}")]
    WriterStopped {
        /// The file.
        path: PathBuf,
        /// Why, as far as known.
        detail: String,
    },
    /// A recording path that is not a regular file (a directory, a FIFO, a device).
    #[error("{path} is {kind}, not a regular file: a recording must be an MCAP file")]
    NotAFile {
        /// The path.
        path: PathBuf,
        /// What it is.
        kind: &'static str,
    },
}
