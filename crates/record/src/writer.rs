//! [`RecordingWriter`]: the synchronous MCAP encoder of a run (no threads, no clock): typed
//! records and JSON payloads in, a zstd-chunked MCAP out on any `Write + Seek` (through
//! [`crate::mcap_out::McapOut`], whose chunks are compressed whole).
//!
//! Layout of a recording: header; metadata `hitchbench.run` (version, git revision, interface,
//! clock mode, config name), `hitchbench.field_files` (name -> SHA-256 of the file's bytes),
//! `hitchbench.user` (the caller's key/values); the resolved configuration as attachment
//! `config.toml`; schemas and channels (`/can/rx`, `/can/tx`, `/run/events`, `/run/timing`
//! always, others as registered); zstd chunks of messages; at the end metadata
//! `hitchbench.recording` (message and drop counts) and the summary (statistics, indexes).

use std::collections::BTreeMap;
use std::io::{Seek, Write};
use std::path::{Path, PathBuf};

use mcap::Attachment;
use mcap::records::MessageHeader;
use serde::Serialize;

use crate::RecordError;
use crate::json::{json_string, signal_keys_json, write_can_frame, write_decoded};
use crate::mcap_out::{McapOut, McapOutOptions};
use crate::path::sha256_hex;
use crate::proto::{Encoding, PROTOBUF, ProtoMessage, ProtoWriter, can_frame_proto, decoded_proto};
use crate::records::{
    CanDirection, CanFrameRecord, EventKind, LoopTiming, RunEvent, SCHEMA_CAN_FRAME,
    SCHEMA_LOOP_TIMING, SCHEMA_RUN_EVENT, SignalSpec, TOPIC_CAN_RX, TOPIC_CAN_TX,
    TOPIC_DECODED_PREFIX, TOPIC_RUN_EVENTS, TOPIC_RUN_TIMING, can_frame_schema, decoded_schema,
    decoded_schema_name, loop_timing_schema, run_event_schema,
};

/// Channel ids of the built-in channels; registered channels start at [`FIRST_USER_CHANNEL`].
pub(crate) const CH_CAN_RX: u16 = 0;
pub(crate) const CH_CAN_TX: u16 = 1;
pub(crate) const CH_EVENTS: u16 = 2;
pub(crate) const CH_TIMING: u16 = 3;
pub(crate) const FIRST_USER_CHANNEL: u16 = 16;

/// Name of the configuration attachment.
pub const CONFIG_ATTACHMENT_NAME: &str = "config.toml";
/// Metadata record names.
pub const METADATA_RUN: &str = "hitchbench.run";
/// Field files and their SHA-256.
pub const METADATA_FIELD_FILES: &str = "hitchbench.field_files";
/// The caller's free key/values.
pub const METADATA_USER: &str = "hitchbench.user";
/// Written at the end: message and drop counts.
pub const METADATA_RECORDING: &str = "hitchbench.recording";

/// A registered channel carrying caller-serialised JSON (plant state, ECU state, ...).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct ChannelId(pub(crate) u16);

/// A registered `/can/decoded/<message>` channel.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct DecodedChannel(pub(crate) u16);

/// A registered CAN interface name (recorded in every frame's `interface` field).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct CanInterfaceId(pub(crate) u16);

/// A channel as the recording registers it: what a [`RecordTap`] needs to advertise the same
/// channel elsewhere (e.g. a live view).
#[derive(Debug, Clone, Copy)]
pub struct TapChannel<'a> {
    /// The recording's channel id (the `channel` of [`RecordTap::message`]).
    pub id: u16,
    /// Topic.
    pub topic: &'a str,
    /// Schema name.
    pub schema_name: &'a str,
    /// Schema encoding (`jsonschema` or `protobuf`).
    pub schema_encoding: &'a str,
    /// Schema data (a JSON schema, or a `FileDescriptorSet`).
    pub schema: &'a [u8],
    /// Message encoding (`json` or `protobuf`).
    pub message_encoding: &'a str,
}

/// Sees every channel registration and every message a [`RecordingWriter`] writes, in order,
/// with the recorded bytes and log time. Called on the writing thread (the recorder's writer
/// thread, or the recording thread when inline): an implementation must not block.
pub trait RecordTap: Send {
    /// A channel was registered (before any of its messages).
    fn channel(&mut self, channel: &TapChannel<'_>);
    /// A message was written to `channel` at `log_time_ns` with `payload`.
    fn message(&mut self, channel: u16, log_time_ns: u64, payload: &[u8]);
}

/// MCAP writer tuning.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct WriterOptions {
    /// Target uncompressed chunk size; a chunk also ends on every flush.
    pub chunk_size_bytes: u64,
    /// zstd level of the chunks; negative levels are zstd's fast ones (docs/performance.md
    /// gives the measurement behind the default).
    pub zstd_level: i32,
    /// Message encoding of `/can/rx`, `/can/tx` and `/can/decoded/*` (and what
    /// [`crate::RecordHandle::encoding`] tells the caller to use for its state channels).
    pub encoding: Encoding,
}

impl Default for WriterOptions {
    fn default() -> Self {
        WriterOptions {
            chunk_size_bytes: 1024 * 1024,
            zstd_level: -1,
            encoding: Encoding::default(),
        }
    }
}

/// What makes a recording self-describing: enough to re-simulate the run later.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct RunInfo {
    /// hitchbench version (`CARGO_PKG_VERSION` of the binary).
    pub version: String,
    /// Git revision of the build, `unknown` if not known.
    pub git_revision: String,
    /// Bus interface (`mem`, `vcan0`, `can0`).
    pub interface: String,
    /// Clock mode (`lockstep`, `realtime`).
    pub clock_mode: String,
    /// Configuration name (file stem or `default`).
    pub config_name: String,
    /// The full resolved configuration as TOML text, stored as attachment `config.toml`.
    pub config_toml: Option<String>,
    /// Field files: name -> lowercase hex SHA-256 of the file's bytes.
    pub field_files: BTreeMap<String, String>,
    /// Free key/values from the caller.
    pub extra: BTreeMap<String, String>,
}

impl RunInfo {
    /// Records a field file under `name` with the SHA-256 of `bytes`.
    pub fn add_field_file(&mut self, name: impl Into<String>, bytes: &[u8]) {
        self.field_files.insert(name.into(), sha256_hex(bytes));
    }

    fn run_metadata(&self) -> BTreeMap<String, String> {
        BTreeMap::from([
            ("version".to_string(), self.version.clone()),
            ("git_revision".to_string(), self.git_revision.clone()),
            ("interface".to_string(), self.interface.clone()),
            ("clock_mode".to_string(), self.clock_mode.clone()),
            ("config_name".to_string(), self.config_name.clone()),
        ])
    }
}

/// What a finished recording holds.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct RecordingStats {
    /// Messages written per topic (registered topics with none are listed with 0).
    pub messages_per_topic: BTreeMap<String, u64>,
    /// All messages written.
    pub messages_total: u64,
    /// Records dropped because the queue was full (or the writer had stopped).
    pub dropped_records: u64,
    /// Size of the file.
    pub bytes: u64,
}

#[derive(Debug)]
enum ChannelKind {
    Builtin,
    /// A caller-encoded payload (JSON or protobuf, as registered).
    Json,
    Decoded {
        keys_json: Vec<String>,
    },
    /// `/can/decoded/*` in protobuf: one double per signal, fields 1..=n.
    DecodedProto,
}

#[derive(Debug)]
struct ChannelState {
    topic: String,
    kind: ChannelKind,
    sequence: u32,
    count: u64,
}

/// The synchronous encoder of a recording. See the module documentation for the layout.
pub struct RecordingWriter<W: Write + Seek> {
    mcap: McapOut<W>,
    path: PathBuf,
    channels: Vec<Option<ChannelState>>,
    interfaces_json: Vec<String>,
    /// Interface names as given (the protobuf frames' `interface`).
    interfaces: Vec<String>,
    encoding: Encoding,
    next_channel: u16,
    scratch: Vec<u8>,
    max_log_time_ns: u64,
    dropped_reported: u64,
    /// Sees what is written ([`RecordingWriter::new_tapped`]).
    tap: Option<Box<dyn RecordTap>>,
}

impl<W: Write + Seek> std::fmt::Debug for RecordingWriter<W> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RecordingWriter")
            .field("path", &self.path)
            .field("channels", &self.channels.iter().flatten().count())
            .field("tapped", &self.tap.is_some())
            .finish_non_exhaustive()
    }
}

impl<W: Write + Seek> RecordingWriter<W> {
    /// Starts a recording on `w`: header, metadata, configuration attachment and the built-in
    /// channels. `path` only names the destination in errors.
    pub fn new(
        w: W,
        path: &Path,
        options: &WriterOptions,
        info: &RunInfo,
    ) -> Result<Self, RecordError> {
        Self::new_tapped(w, path, options, info, None)
    }

    /// [`RecordingWriter::new`] with a `tap` that sees every channel (the built-in ones
    /// included) and every message as written.
    pub fn new_tapped(
        w: W,
        path: &Path,
        options: &WriterOptions,
        info: &RunInfo,
        tap: Option<Box<dyn RecordTap>>,
    ) -> Result<Self, RecordError> {
        let path = path.to_path_buf();
        let mcap = McapOut::new(
            w,
            McapOutOptions::of(
                options,
                format!("hitchbench-record {}", env!("CARGO_PKG_VERSION")),
            ),
        )
        .map_err(|source| RecordError::Write {
            path: path.clone(),
            source,
        })?;
        let mut me = RecordingWriter {
            mcap,
            path,
            channels: Vec::new(),
            interfaces_json: Vec::new(),
            interfaces: Vec::new(),
            encoding: options.encoding,
            next_channel: FIRST_USER_CHANNEL,
            scratch: Vec::with_capacity(256),
            max_log_time_ns: 0,
            dropped_reported: 0,
            tap,
        };
        me.write_metadata(METADATA_RUN, info.run_metadata())?;
        me.write_metadata(METADATA_FIELD_FILES, info.field_files.clone())?;
        me.write_metadata(METADATA_USER, info.extra.clone())?;
        if let Some(cfg) = &info.config_toml {
            me.attach(
                CONFIG_ATTACHMENT_NAME,
                "application/toml",
                cfg.as_bytes(),
                0,
            )?;
        }
        for (id, topic) in [(CH_CAN_RX, TOPIC_CAN_RX), (CH_CAN_TX, TOPIC_CAN_TX)] {
            match options.encoding {
                Encoding::Json => me.add_channel(
                    id,
                    topic,
                    SCHEMA_CAN_FRAME,
                    &schema_bytes(&can_frame_schema()),
                    ChannelKind::Builtin,
                )?,
                Encoding::Protobuf => me.add_proto_channel_with_id(
                    id,
                    topic,
                    PROTO_PACKAGE,
                    &can_frame_proto(),
                    ChannelKind::Builtin,
                )?,
            }
        }
        me.add_channel(
            CH_EVENTS,
            TOPIC_RUN_EVENTS,
            SCHEMA_RUN_EVENT,
            &schema_bytes(&run_event_schema()),
            ChannelKind::Builtin,
        )?;
        me.add_channel(
            CH_TIMING,
            TOPIC_RUN_TIMING,
            SCHEMA_LOOP_TIMING,
            &schema_bytes(&loop_timing_schema()),
            ChannelKind::Builtin,
        )?;
        // The header, metadata and built-in channels reach the file now, so a reader of the
        // file in progress finds a valid start from the first moment.
        me.flush()?;
        Ok(me)
    }

    fn mcap_err(&self, source: mcap::McapError) -> RecordError {
        RecordError::Write {
            path: self.path.clone(),
            source,
        }
    }

    fn add_channel(
        &mut self,
        id: u16,
        topic: &str,
        schema_name: &str,
        schema: &[u8],
        kind: ChannelKind,
    ) -> Result<(), RecordError> {
        self.add_channel_encoded(id, topic, schema_name, schema, kind, "jsonschema", "json")
    }

    /// A protobuf channel: schema `<package>.<message>` with its `FileDescriptorSet`.
    fn add_proto_channel_with_id(
        &mut self,
        id: u16,
        topic: &str,
        package: &str,
        message: &ProtoMessage,
        kind: ChannelKind,
    ) -> Result<(), RecordError> {
        if !message.is_valid() {
            return Err(RecordError::Channel {
                topic: topic.to_string(),
                detail: format!(
                    "protobuf message {:?}: names must be identifiers, field names unique",
                    message.name
                ),
            });
        }
        let name = format!("{package}.{}", message.name);
        let schema = message.file_descriptor_set(package);
        self.add_channel_encoded(id, topic, &name, &schema, kind, PROTOBUF, PROTOBUF)
    }

    #[allow(clippy::too_many_arguments)]
    fn add_channel_encoded(
        &mut self,
        id: u16,
        topic: &str,
        schema_name: &str,
        schema: &[u8],
        kind: ChannelKind,
        schema_encoding: &str,
        message_encoding: &str,
    ) -> Result<(), RecordError> {
        if self.channels.iter().flatten().any(|c| c.topic == topic) {
            return Err(RecordError::Channel {
                topic: topic.to_string(),
                detail: "topic registered twice".into(),
            });
        }
        let schema_id = self
            .mcap
            .add_schema(schema_name, schema_encoding, schema)
            .map_err(|e| self.mcap_err(e))?;
        self.mcap
            .add_channel_with_id(id, schema_id, topic, message_encoding, &BTreeMap::new())
            .map_err(|e| self.mcap_err(e))?;
        let idx = usize::from(id);
        if self.channels.len() <= idx {
            self.channels.resize_with(idx + 1, || None);
        }
        if let Some(slot) = self.channels.get_mut(idx) {
            *slot = Some(ChannelState {
                topic: topic.to_string(),
                kind,
                sequence: 0,
                count: 0,
            });
        }
        self.next_channel = self.next_channel.max(id.saturating_add(1));
        if let Some(tap) = self.tap.as_mut() {
            tap.channel(&TapChannel {
                id,
                topic,
                schema_name,
                schema_encoding,
                schema,
                message_encoding,
            });
        }
        Ok(())
    }

    fn alloc_channel(&mut self, topic: &str) -> Result<u16, RecordError> {
        let id = self.next_channel;
        if id == u16::MAX {
            return Err(RecordError::Channel {
                topic: topic.to_string(),
                detail: "too many channels".into(),
            });
        }
        Ok(id)
    }

    /// Registers a channel for caller-serialised JSON payloads with the caller's JSON schema.
    pub fn add_json_channel(
        &mut self,
        topic: &str,
        schema_name: &str,
        schema: &serde_json::Value,
    ) -> Result<ChannelId, RecordError> {
        let id = self.alloc_channel(topic)?;
        self.add_json_channel_with_id(ChannelId(id), topic, schema_name, schema)?;
        Ok(ChannelId(id))
    }

    pub(crate) fn add_json_channel_with_id(
        &mut self,
        id: ChannelId,
        topic: &str,
        schema_name: &str,
        schema: &serde_json::Value,
    ) -> Result<(), RecordError> {
        validate_schema(topic, schema)?;
        self.add_channel(
            id.0,
            topic,
            schema_name,
            &schema_bytes(schema),
            ChannelKind::Json,
        )
    }

    /// Registers a channel for caller-encoded protobuf payloads: schema
    /// `<package>.<message.name>`, fields numbered from 1 in `message`'s order.
    pub fn add_proto_channel(
        &mut self,
        topic: &str,
        package: &str,
        message: &ProtoMessage,
    ) -> Result<ChannelId, RecordError> {
        let id = self.alloc_channel(topic)?;
        self.add_proto_channel_with_id_checked(ChannelId(id), topic, package, message)?;
        Ok(ChannelId(id))
    }

    pub(crate) fn add_proto_channel_with_id_checked(
        &mut self,
        id: ChannelId,
        topic: &str,
        package: &str,
        message: &ProtoMessage,
    ) -> Result<(), RecordError> {
        if !topic.starts_with('/') {
            return Err(RecordError::Channel {
                topic: topic.to_string(),
                detail: "topic must start with '/'".into(),
            });
        }
        self.add_proto_channel_with_id(id.0, topic, package, message, ChannelKind::Json)
    }

    /// Message encoding of the CAN and decoded channels.
    pub fn encoding(&self) -> Encoding {
        self.encoding
    }

    /// Registers `/can/decoded/<message_name>` with one number field per signal, in order.
    pub fn add_decoded_channel(
        &mut self,
        message_name: &str,
        signals: &[SignalSpec],
    ) -> Result<DecodedChannel, RecordError> {
        let topic = format!("{TOPIC_DECODED_PREFIX}{message_name}");
        let id = self.alloc_channel(&topic)?;
        self.add_decoded_channel_with_id(DecodedChannel(id), message_name, signals)?;
        Ok(DecodedChannel(id))
    }

    pub(crate) fn add_decoded_channel_with_id(
        &mut self,
        id: DecodedChannel,
        message_name: &str,
        signals: &[SignalSpec],
    ) -> Result<(), RecordError> {
        let topic = format!("{TOPIC_DECODED_PREFIX}{message_name}");
        validate_signals(&topic, signals)?;
        if self.encoding == Encoding::Protobuf
            && let Some(message) = decoded_proto(message_name, signals)
        {
            return self.add_proto_channel_with_id(
                id.0,
                &topic,
                DECODED_PROTO_PACKAGE,
                &message,
                ChannelKind::DecodedProto,
            );
        }
        // JSON (also in a protobuf recording when a name is no protobuf identifier).
        let schema = decoded_schema(message_name, signals);
        self.add_channel(
            id.0,
            &topic,
            &decoded_schema_name(message_name),
            &schema_bytes(&schema),
            ChannelKind::Decoded {
                keys_json: signal_keys_json(signals),
            },
        )
    }

    /// Registers a CAN interface name; returns its id for [`Self::write_can`].
    pub fn add_can_interface(&mut self, name: &str) -> CanInterfaceId {
        let id = self.interfaces_json.len() as u16;
        self.interfaces_json.push(json_string(name));
        self.interfaces.push(name.to_string());
        CanInterfaceId(id)
    }

    pub(crate) fn add_can_interface_with_id(&mut self, id: CanInterfaceId, name: &str) {
        let idx = usize::from(id.0);
        if self.interfaces_json.len() <= idx {
            self.interfaces_json.resize(idx + 1, json_string(""));
            self.interfaces.resize(idx + 1, String::new());
        }
        if let Some(slot) = self.interfaces_json.get_mut(idx) {
            *slot = json_string(name);
        }
        if let Some(slot) = self.interfaces.get_mut(idx) {
            *slot = name.to_string();
        }
    }

    fn write_scratch(&mut self, channel: u16, log_time_ns: u64) -> Result<(), RecordError> {
        let Some(Some(state)) = self.channels.get_mut(usize::from(channel)) else {
            return Err(RecordError::Channel {
                topic: format!("#{channel}"),
                detail: "not registered".into(),
            });
        };
        let header = MessageHeader {
            channel_id: channel,
            sequence: state.sequence,
            log_time: log_time_ns,
            publish_time: log_time_ns,
        };
        state.sequence = state.sequence.wrapping_add(1);
        state.count += 1;
        self.max_log_time_ns = self.max_log_time_ns.max(log_time_ns);
        let res = self.mcap.write_message(&header, &self.scratch);
        if res.is_ok()
            && let Some(tap) = self.tap.as_mut()
        {
            tap.message(channel, log_time_ns, &self.scratch);
        }
        res.map_err(|e| self.mcap_err(e))
    }

    /// Writes one raw CAN frame to `/can/rx` or `/can/tx`.
    pub fn write_can(
        &mut self,
        direction: CanDirection,
        interface: CanInterfaceId,
        log_time_ns: u64,
        frame: &CanFrameRecord,
    ) -> Result<(), RecordError> {
        self.scratch.clear();
        match self.encoding {
            Encoding::Json => {
                let iface = self
                    .interfaces_json
                    .get(usize::from(interface.0))
                    .map(String::as_str)
                    .unwrap_or("\"\"");
                write_can_frame(&mut self.scratch, frame, iface);
            }
            Encoding::Protobuf => {
                let iface = self
                    .interfaces
                    .get(usize::from(interface.0))
                    .map(String::as_str)
                    .unwrap_or("");
                write_can_frame_proto(&mut self.scratch, frame, iface);
            }
        }
        let ch = match direction {
            CanDirection::Rx => CH_CAN_RX,
            CanDirection::Tx => CH_CAN_TX,
        };
        self.write_scratch(ch, log_time_ns)
    }

    /// Writes a payload built by `build` straight into the writer's buffer (no intermediate
    /// buffer): the record's JSON or protobuf bytes, as the channel was registered.
    pub fn write_with(
        &mut self,
        channel: ChannelId,
        log_time_ns: u64,
        build: impl FnOnce(&mut Vec<u8>),
    ) -> Result<(), RecordError> {
        self.scratch.clear();
        build(&mut self.scratch);
        self.write_scratch(channel.0, log_time_ns)
    }

    /// Writes an already-serialised payload (JSON, or protobuf on a protobuf channel) to a
    /// registered channel.
    pub fn write_json(
        &mut self,
        channel: ChannelId,
        log_time_ns: u64,
        payload: &[u8],
    ) -> Result<(), RecordError> {
        self.scratch.clear();
        self.scratch.extend_from_slice(payload);
        self.write_scratch(channel.0, log_time_ns)
    }

    /// Serialises `value` with serde_json (fields in declaration order) and writes it.
    pub fn write_serialize<T: Serialize + ?Sized>(
        &mut self,
        channel: ChannelId,
        log_time_ns: u64,
        value: &T,
    ) -> Result<(), RecordError> {
        self.scratch.clear();
        serde_json::to_writer(&mut self.scratch, value).map_err(|e| RecordError::Channel {
            topic: self.topic(channel.0).to_string(),
            detail: format!("payload does not serialise to JSON: {e}"),
        })?;
        self.write_scratch(channel.0, log_time_ns)
    }

    /// Writes the decoded signal values of one message, in the order the signals were
    /// registered (SI units).
    pub fn write_decoded(
        &mut self,
        channel: DecodedChannel,
        log_time_ns: u64,
        values: &[f64],
    ) -> Result<(), RecordError> {
        self.scratch.clear();
        match self.channels.get(usize::from(channel.0)) {
            Some(Some(ChannelState {
                kind: ChannelKind::Decoded { keys_json },
                ..
            })) => write_decoded(&mut self.scratch, keys_json, values),
            Some(Some(ChannelState {
                kind: ChannelKind::DecodedProto,
                ..
            })) => {
                let mut w = ProtoWriter::new(&mut self.scratch);
                for (i, v) in values.iter().enumerate() {
                    w.double(i as u32 + 1, *v);
                }
            }
            _ => {
                return Err(RecordError::Channel {
                    topic: format!("#{}", channel.0),
                    detail: "not a decoded-signal channel".into(),
                });
            }
        }
        self.write_scratch(channel.0, log_time_ns)
    }

    /// Writes a `/run/events` record.
    pub fn write_event(&mut self, log_time_ns: u64, event: &RunEvent) -> Result<(), RecordError> {
        self.scratch.clear();
        // A struct of an enum and a String: serialising to a Vec cannot fail.
        let _ = serde_json::to_writer(&mut self.scratch, event);
        self.write_scratch(CH_EVENTS, log_time_ns)
    }

    /// Writes a `/run/timing` record.
    pub fn write_timing(
        &mut self,
        log_time_ns: u64,
        timing: &LoopTiming,
    ) -> Result<(), RecordError> {
        self.scratch.clear();
        // Non-finite floats serialise as null, which the schema refuses; clamp them to a
        // visible sentinel instead of failing the record.
        let clean = LoopTiming {
            period_s: finite_or(timing.period_s, -1.0),
            window_s: finite_or(timing.window_s, -1.0),
            lateness_p50_s: finite_or(timing.lateness_p50_s, -1.0),
            lateness_p99_s: finite_or(timing.lateness_p99_s, -1.0),
            lateness_max_s: finite_or(timing.lateness_max_s, -1.0),
            ..*timing
        };
        let _ = serde_json::to_writer(&mut self.scratch, &clean);
        self.write_scratch(CH_TIMING, log_time_ns)
    }

    /// Writes a metadata record.
    pub fn write_metadata(
        &mut self,
        name: &str,
        metadata: BTreeMap<String, String>,
    ) -> Result<(), RecordError> {
        let res = self.mcap.write_metadata(name, &metadata);
        res.map_err(|e| self.mcap_err(e))
    }

    /// Writes an attachment.
    pub fn attach(
        &mut self,
        name: &str,
        media_type: &str,
        data: &[u8],
        log_time_ns: u64,
    ) -> Result<(), RecordError> {
        let res = self.mcap.attach(&Attachment {
            log_time: log_time_ns,
            create_time: log_time_ns,
            name: name.to_string(),
            media_type: media_type.to_string(),
            data: std::borrow::Cow::Borrowed(data),
        });
        res.map_err(|e| self.mcap_err(e))
    }

    /// Ends the current chunk and flushes the underlying writer, so everything written so far
    /// survives a kill.
    pub fn flush(&mut self) -> Result<(), RecordError> {
        let res = self.mcap.flush();
        res.map_err(|e| self.mcap_err(e))
    }

    /// If `total_dropped` grew since the last call, writes a `records_dropped` event (at the
    /// latest log time seen) saying how many.
    pub fn note_dropped(&mut self, total_dropped: u64) -> Result<(), RecordError> {
        if total_dropped <= self.dropped_reported {
            return Ok(());
        }
        let new = total_dropped - self.dropped_reported;
        self.dropped_reported = total_dropped;
        let event = RunEvent::new(
            EventKind::RecordsDropped,
            format!(
                "recorder queue full: {new} records dropped since the last report, {total_dropped} in total"
            ),
        );
        self.write_event(self.max_log_time_ns, &event)
    }

    fn topic(&self, id: u16) -> &str {
        match self.channels.get(usize::from(id)) {
            Some(Some(c)) => &c.topic,
            _ => "?",
        }
    }

    /// Messages written so far per topic.
    pub fn messages_per_topic(&self) -> BTreeMap<String, u64> {
        self.channels
            .iter()
            .flatten()
            .map(|c| (c.topic.clone(), c.count))
            .collect()
    }

    /// Finalises the recording (drop report, `hitchbench.recording` metadata, summary, footer)
    /// and hands back the underlying writer.
    pub fn finish(mut self, total_dropped: u64) -> Result<(W, RecordingStats), RecordError> {
        self.note_dropped(total_dropped)?;
        let per_topic = self.messages_per_topic();
        let total: u64 = per_topic.values().sum();
        self.write_metadata(
            METADATA_RECORDING,
            BTreeMap::from([
                ("messages_total".to_string(), total.to_string()),
                ("dropped_records".to_string(), total_dropped.to_string()),
            ]),
        )?;
        let res = self.mcap.finish();
        res.map_err(|e| self.mcap_err(e))?;
        let path = self.path.clone();
        let mut inner = self
            .mcap
            .into_inner()
            .map_err(|source| RecordError::Write {
                path: path.clone(),
                source,
            })?;
        inner.flush().map_err(|source| RecordError::Io {
            path: path.clone(),
            action: "flushing the recording",
            source,
        })?;
        let bytes = inner.stream_position().unwrap_or(0);
        Ok((
            inner,
            RecordingStats {
                messages_per_topic: per_topic,
                messages_total: total,
                dropped_records: total_dropped,
                bytes,
            },
        ))
    }
}

/// Package of the built-in protobuf schemas (`hitchbench.CanFrame`); callers' state channels
/// use it too (`hitchbench.PlantState`).
pub const PROTO_PACKAGE: &str = "hitchbench";
/// Package of the `/can/decoded/<message>` protobuf schemas (`hitchbench.decoded.<message>`,
/// as the JSON schemas are named).
pub const DECODED_PROTO_PACKAGE: &str = "hitchbench.decoded";

/// One CAN frame in protobuf ([`can_frame_proto`]'s field numbers).
fn write_can_frame_proto(out: &mut Vec<u8>, frame: &CanFrameRecord, interface: &str) {
    let mut w = ProtoWriter::new(out);
    w.uint(1, u64::from(frame.id));
    w.bool(2, frame.extended);
    w.bool(3, frame.rtr);
    w.bool(4, frame.error);
    w.uint(5, u64::from(frame.dlc()));
    w.bytes(6, frame.data());
    w.bytes(7, interface.as_bytes());
    w.opt_uint(8, frame.kernel_timestamp_ns);
}

fn finite_or(v: f64, sentinel: f64) -> f64 {
    if v.is_finite() { v } else { sentinel }
}

fn schema_bytes(schema: &serde_json::Value) -> Vec<u8> {
    serde_json::to_vec(schema).unwrap_or_default()
}

fn validate_schema(topic: &str, schema: &serde_json::Value) -> Result<(), RecordError> {
    if !topic.starts_with('/') {
        return Err(RecordError::Channel {
            topic: topic.to_string(),
            detail: "topic must start with '/'".into(),
        });
    }
    if !schema.is_object() {
        return Err(RecordError::Channel {
            topic: topic.to_string(),
            detail: format!("schema must be a JSON object, got {schema}"),
        });
    }
    Ok(())
}

fn validate_signals(topic: &str, signals: &[SignalSpec]) -> Result<(), RecordError> {
    let mut seen = std::collections::BTreeSet::new();
    for s in signals {
        if s.name.is_empty() || !seen.insert(s.name.as_str()) {
            return Err(RecordError::Channel {
                topic: topic.to_string(),
                detail: format!("signal name {:?} empty or duplicated", s.name),
            });
        }
    }
    Ok(())
}
