//! hitchbench-record: records a bench run to MCAP and reads recordings back.
//!
//! - [`RecordingWriter`]: the synchronous encoder. It turns typed records and already-serialised
//!   JSON payloads into a zstd-chunked MCAP on any `Write + Seek` (a file, or a `Cursor` in tests).
//! - [`Recorder`]: a [`RecordingWriter`] on its own thread behind a bounded queue. `try_record_*`
//!   never blocks the caller: when the queue is full the record is dropped and counted; drops are
//!   reported in `/run/events`, the final metadata and the returned [`RecordingStats`]. The writer
//!   ends the current chunk at least every [`RecorderOptions::flush_interval`] of wall time and on
//!   [`RecordHandle::flush`], so a killed process loses at most the last interval.
//! - [`RecordingReader`]: strict or tolerant reading (channels, counts, duration, metadata,
//!   attachments, messages in log-time order, CAN frames), with damage reports that name the file,
//!   the byte offset and what was expected.
//! - [`recover()`]: rebuilds a valid, finalised MCAP from a killed or damaged one.
//! - [`default_recording_path`]: `recordings/<config>-<UTC time>.mcap`.
//!
//! ```
//! use hitchbench_record::*;
//! # fn main() -> Result<(), RecordError> {
//! let path = std::env::temp_dir().join(format!("hitchbench-doc-{}.mcap", std::process::id()));
//! let mut info = RunInfo { config_name: "default".into(), clock_mode: "lockstep".into(),
//!                          config_toml: Some("[run]\n".into()), ..RunInfo::default() };
//! info.add_field_file("fields/dry.toml", b"...");
//! let rec = Recorder::create(&path, &RecorderOptions::default(), &info)?;
//! let iface = rec.add_can_interface("mem")?;
//! let plant = rec.add_json_channel("/plant/state", "hitchbench.PlantState",
//!     serde_json::json!({"type": "object", "properties": {"draft_n": {"type": "number"}}}))?;
//! rec.try_record_event(0, RunEvent::new(EventKind::Start, "run started"));
//! let frame = CanFrameRecord::new(0x0CFE_48F0, true, &[0xC4, 0x09]).unwrap();
//! rec.try_record_can(CanDirection::Rx, iface, 1_000_000, frame);
//! rec.try_record_serialize(plant, 1_000_000, &serde_json::json!({"draft_n": 21500.0}))?;
//! rec.flush()?; // phase boundary: end the chunk now
//! let stats = rec.finish()?;
//! assert_eq!(stats.messages_total, 3);
//!
//! let r = RecordingReader::open(&path)?;
//! let frames = r.can_frames(&[CanDirection::Rx])?;
//! assert_eq!(frames[0].frame, frame);
//! assert_eq!(r.config_toml(), Some("[run]\n"));
//! # std::fs::remove_file(&path).ok();
//! # Ok(())
//! # }
//! ```
//!
//! The crate knows nothing about the plant, the ECU or the CAN stack: the service maps its data
//! into [`CanFrameRecord`], [`RunEvent`], [`LoopTiming`], decoded signal values, and its own
//! serde-serialised state on channels it registers with its own JSON schema.

pub mod candump;
mod error;
pub mod fields;
pub mod json;
mod mcap_out;
mod path;
pub mod pick;
pub mod proto;
mod reader;
mod recorder;
pub mod records;
mod recover;
pub mod replay;
mod writer;

pub use error::RecordError;
pub use path::{default_recording_path, format_utc_compact, sha256_hex};
pub use proto::Encoding;
pub use reader::{
    AttachmentInfo, ChannelInfo, Damage, ReadMode, RecordedMessage, RecordingReader, SkippedRange,
};
pub use recorder::{Record, RecordHandle, Recorder, RecorderOptions};
pub use records::{
    CanDirection, CanFrameRecord, EventKind, LoopTiming, RecordedCanFrame, RunEvent, SignalSpec,
};
pub use recover::{METADATA_RECOVER, RecoverStats, recover};
pub use writer::{
    CONFIG_ATTACHMENT_NAME, CanInterfaceId, ChannelId, DECODED_PROTO_PACKAGE, DecodedChannel,
    METADATA_FIELD_FILES, METADATA_RECORDING, METADATA_RUN, METADATA_USER, PROTO_PACKAGE,
    RecordTap, RecordingStats, RecordingWriter, RunInfo, TapChannel, WriterOptions,
};
