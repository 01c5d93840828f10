//! [`Recorder`]: a [`RecordingWriter`] on its own thread behind a bounded queue, or (with
//! [`RecorderOptions::inline`]) written on the recording threads themselves.
//!
//! The caller's side never blocks in `try_record*`: a full queue drops the record and counts it.
//! The writer thread ends the current chunk at least every `flush_interval` of wall time (and on
//! [`RecordHandle::flush`]), writing a `records_dropped` event whenever the drop count grew.
//!
//! Inline, every record is written by the thread that hands it over (under a mutex shared by the
//! handles), chunks ending on the same wall-time interval. That costs the recording thread the
//! writing but saves the queue, the hand-over of every payload to another core and its
//! allocation there: the choice for runs that already keep every core busy (a battery's
//! parallel jobs). Nothing is dropped inline. The clock is read every
//! [`INLINE_CLOCK_EVERY`] records, so a chunk ends when records keep coming; the last records
//! before a silence wait in the open chunk for the next record or [`Recorder::finish`].

use std::collections::BTreeSet;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU32, AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError, SyncSender, TrySendError, sync_channel};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use serde::Serialize;

use crate::RecordError;
use crate::proto::{Encoding, ProtoMessage};
use crate::records::{
    CanDirection, CanFrameRecord, LoopTiming, RunEvent, SignalSpec, TOPIC_CAN_RX, TOPIC_CAN_TX,
    TOPIC_DECODED_PREFIX, TOPIC_RUN_EVENTS, TOPIC_RUN_TIMING,
};
use crate::writer::{
    CanInterfaceId, ChannelId, DecodedChannel, FIRST_USER_CHANNEL, RecordTap, RecordingStats,
    RecordingWriter, RunInfo, WriterOptions,
};
use hitchbench_files::LockedPartial;

/// Recorder tuning.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RecorderOptions {
    /// Records the queue holds before `try_record*` starts dropping.
    pub queue_capacity: usize,
    /// Longest wall time between chunk ends (what a kill can lose at most). The default, 0.5 s,
    /// keeps the "at most 1 s lost" with margin for a busy machine.
    pub flush_interval: Duration,
    /// MCAP writer tuning.
    pub writer: WriterOptions,
    /// Write on the recording threads instead of a writer thread (module docs).
    pub inline: bool,
    /// Replace an existing recording (and a `.partial` left by a killed run) at the path;
    /// `false` refuses them (`--force` in the CLI).
    pub overwrite: bool,
}

impl Default for RecorderOptions {
    fn default() -> Self {
        RecorderOptions {
            queue_capacity: 65_536,
            flush_interval: Duration::from_millis(500),
            writer: WriterOptions::default(),
            inline: false,
            overwrite: false,
        }
    }
}

/// One record for the queue.
#[derive(Debug, Clone)]
pub enum Record {
    /// A raw frame for `/can/rx` or `/can/tx`.
    Can {
        /// Rx or Tx.
        direction: CanDirection,
        /// A registered interface.
        interface: CanInterfaceId,
        /// Log time, ns.
        log_time_ns: u64,
        /// The frame.
        frame: CanFrameRecord,
    },
    /// An already-encoded payload for a registered channel (JSON, or protobuf on a channel
    /// registered with [`RecordHandle::add_proto_channel`]).
    Json {
        /// The channel.
        channel: ChannelId,
        /// Log time, ns.
        log_time_ns: u64,
        /// The payload, matching the channel's schema.
        payload: Vec<u8>,
    },
    /// Decoded signal values (SI units) in registration order.
    Decoded {
        /// The channel.
        channel: DecodedChannel,
        /// Log time, ns.
        log_time_ns: u64,
        /// One value per registered signal.
        values: Vec<f64>,
    },
    /// A `/run/events` record.
    Event {
        /// Log time, ns.
        log_time_ns: u64,
        /// The event.
        event: RunEvent,
    },
    /// A `/run/timing` record.
    Timing {
        /// Log time, ns.
        log_time_ns: u64,
        /// The statistics.
        timing: LoopTiming,
    },
}

enum Command {
    Record(Record),
    AddJson {
        id: ChannelId,
        topic: String,
        schema_name: String,
        schema: serde_json::Value,
    },
    AddProto {
        id: ChannelId,
        topic: String,
        package: String,
        message: ProtoMessage,
    },
    AddDecoded {
        id: DecodedChannel,
        message_name: String,
        signals: Vec<SignalSpec>,
    },
    AddInterface {
        id: CanInterfaceId,
        name: String,
    },
    Metadata {
        name: String,
        metadata: std::collections::BTreeMap<String, String>,
    },
    Attach {
        name: String,
        media_type: String,
        data: Vec<u8>,
        log_time_ns: u64,
    },
    Flush,
    Finish,
}

struct Shared {
    path: PathBuf,
    dropped: AtomicU64,
    next_channel: AtomicU32,
    next_interface: AtomicU32,
    topics: Mutex<BTreeSet<String>>,
    encoding: Encoding,
}

/// Where a handle's commands go.
#[derive(Clone)]
enum Sink {
    /// The writer thread's queue.
    Queue(SyncSender<Command>),
    /// The writer itself, written on the caller's thread.
    Inline(Arc<Mutex<Writing>>),
}

/// The writer and its bookkeeping: the writer thread's state, and an inline recorder's.
struct Writing {
    /// `None` once finished.
    writer: Option<RecordingWriter<BufWriter<File>>>,
    /// The first write error: later records are dropped, [`Recorder::finish`] returns it.
    failed: Option<RecordError>,
    interval: Duration,
    next_flush: Instant,
    /// Commands since the clock was last read (inline).
    since_clock: usize,
}

impl Writing {
    fn new(writer: RecordingWriter<BufWriter<File>>, interval: Duration) -> Self {
        Writing {
            writer: Some(writer),
            failed: None,
            interval,
            next_flush: Instant::now() + interval,
            since_clock: 0,
        }
    }

    /// Writes `cmd` (a record after a write error is dropped and counted). Err only once
    /// finished.
    fn apply(&mut self, cmd: Command, shared: &Shared) -> Result<(), ()> {
        let Some(writer) = self.writer.as_mut() else {
            return Err(());
        };
        if self.failed.is_some() {
            if matches!(cmd, Command::Record(_)) {
                shared.dropped.fetch_add(1, Ordering::Relaxed);
            }
            return Ok(());
        }
        if let Err(e) = apply(writer, cmd) {
            match e {
                // A bad registration or record is the caller's error: log it, keep going.
                RecordError::Channel { .. } => tracing::error!("recorder: {e}"),
                _ => {
                    tracing::error!("{e}");
                    self.failed = Some(e);
                }
            }
        }
        Ok(())
    }

    /// [`Self::apply`] on the recording thread, reading the clock every
    /// [`INLINE_CLOCK_EVERY`] commands for the periodic chunk end.
    fn apply_inline(&mut self, cmd: Command, shared: &Shared) -> Result<(), ()> {
        self.apply(cmd, shared)?;
        self.since_clock += 1;
        if self.since_clock >= INLINE_CLOCK_EVERY {
            self.since_clock = 0;
            self.flush_if_due(Instant::now(), shared);
        }
        Ok(())
    }

    /// A payload built by `build` straight into the writer's buffer, on the recording thread
    /// (inline). Err only once finished.
    fn write_with_inline(
        &mut self,
        shared: &Shared,
        channel: ChannelId,
        log_time_ns: u64,
        build: impl FnOnce(&mut Vec<u8>),
    ) -> Result<(), ()> {
        let Some(writer) = self.writer.as_mut() else {
            return Err(());
        };
        if self.failed.is_some() {
            shared.dropped.fetch_add(1, Ordering::Relaxed);
            return Ok(());
        }
        if let Err(e) = writer.write_with(channel, log_time_ns, build) {
            match e {
                RecordError::Channel { .. } => tracing::error!("recorder: {e}"),
                _ => {
                    tracing::error!("{e}");
                    self.failed = Some(e);
                }
            }
        }
        self.since_clock += 1;
        if self.since_clock >= INLINE_CLOCK_EVERY {
            self.since_clock = 0;
            self.flush_if_due(Instant::now(), shared);
        }
        Ok(())
    }

    /// Ends the chunk (noting the drop count) if the flush interval has passed at `now`.
    fn flush_if_due(&mut self, now: Instant, shared: &Shared) {
        if now < self.next_flush {
            return;
        }
        self.next_flush = now + self.interval;
        if let (Some(writer), None) = (self.writer.as_mut(), &self.failed) {
            let dropped = shared.dropped.load(Ordering::Relaxed);
            if let Err(e) = writer.note_dropped(dropped).and_then(|()| writer.flush()) {
                tracing::error!("{e}");
                self.failed = Some(e);
            }
        }
    }

    /// Finalises the file, or returns the first write error.
    fn finish(&mut self, shared: &Shared) -> Result<RecordingStats, RecordError> {
        let writer = self.writer.take();
        if let Some(e) = self.failed.take() {
            return Err(e);
        }
        let Some(writer) = writer else {
            return Err(RecordError::WriterStopped {
                path: shared.path.clone(),
                detail: "the recording was already finished".into(),
            });
        };
        let (_, stats) = writer.finish(shared.dropped.load(Ordering::Relaxed))?;
        Ok(stats)
    }
}

/// A cloneable, `Send` handle to a running [`Recorder`]; every thread that records holds one.
#[derive(Clone)]
pub struct RecordHandle {
    sink: Sink,
    shared: Arc<Shared>,
}

impl std::fmt::Debug for RecordHandle {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RecordHandle")
            .field("path", &self.shared.path)
            .field("dropped", &self.dropped())
            .finish_non_exhaustive()
    }
}

impl RecordHandle {
    fn stopped(&self) -> RecordError {
        RecordError::WriterStopped {
            path: self.shared.path.clone(),
            detail: "the recording was finished or its writer failed (see the log)".into(),
        }
    }

    fn send_blocking(&self, cmd: Command) -> Result<(), RecordError> {
        let sent = match &self.sink {
            Sink::Queue(tx) => tx.send(cmd).is_ok(),
            Sink::Inline(m) => self.inline(m, cmd),
        };
        if sent { Ok(()) } else { Err(self.stopped()) }
    }

    /// Hands `cmd` to an inline writer; false once finished.
    fn inline(&self, m: &Mutex<Writing>, cmd: Command) -> bool {
        m.lock()
            .unwrap_or_else(|poisoned| poisoned.into_inner())
            .apply_inline(cmd, &self.shared)
            .is_ok()
    }

    fn reserve_topic(&self, topic: &str) -> Result<(), RecordError> {
        let mut topics = self
            .shared
            .topics
            .lock()
            .unwrap_or_else(|poisoned| poisoned.into_inner());
        if !topics.insert(topic.to_string()) {
            return Err(RecordError::Channel {
                topic: topic.to_string(),
                detail: "topic registered twice".into(),
            });
        }
        Ok(())
    }

    fn alloc_channel(&self, topic: &str) -> Result<u16, RecordError> {
        let id = self.shared.next_channel.fetch_add(1, Ordering::Relaxed);
        u16::try_from(id)
            .ok()
            .filter(|id| *id < u16::MAX)
            .ok_or_else(|| RecordError::Channel {
                topic: topic.to_string(),
                detail: "too many channels".into(),
            })
    }

    /// Registers a channel for caller-serialised JSON with the caller's JSON schema (e.g.
    /// `/plant/state`). Waits for queue space (registration is not on the hot path).
    pub fn add_json_channel(
        &self,
        topic: &str,
        schema_name: &str,
        schema: serde_json::Value,
    ) -> Result<ChannelId, RecordError> {
        if !topic.starts_with('/') || !schema.is_object() {
            return Err(RecordError::Channel {
                topic: topic.to_string(),
                detail: "topic must start with '/' and the schema must be a JSON object".into(),
            });
        }
        self.reserve_topic(topic)?;
        let id = ChannelId(self.alloc_channel(topic)?);
        self.send_blocking(Command::AddJson {
            id,
            topic: topic.to_string(),
            schema_name: schema_name.to_string(),
            schema,
        })?;
        Ok(id)
    }

    /// Registers a channel for caller-encoded protobuf payloads (schema
    /// `<package>.<message.name>`, fields numbered from 1 in order; e.g. `/plant/state` in a
    /// protobuf recording). Waits for queue space.
    pub fn add_proto_channel(
        &self,
        topic: &str,
        package: &str,
        message: ProtoMessage,
    ) -> Result<ChannelId, RecordError> {
        if !topic.starts_with('/') || !message.is_valid() {
            return Err(RecordError::Channel {
                topic: topic.to_string(),
                detail: "topic must start with '/' and the message's names must be protobuf \
                         identifiers"
                    .into(),
            });
        }
        self.reserve_topic(topic)?;
        let id = ChannelId(self.alloc_channel(topic)?);
        self.send_blocking(Command::AddProto {
            id,
            topic: topic.to_string(),
            package: package.to_string(),
            message,
        })?;
        Ok(id)
    }

    /// The recording's message encoding for the high-rate channels
    /// ([`WriterOptions::encoding`]): what the caller's state channels should use too.
    pub fn encoding(&self) -> Encoding {
        self.shared.encoding
    }

    /// Records a payload built by `build` (JSON or protobuf, as `channel` was registered).
    /// Inline, `build` writes straight into the writer's buffer: no payload allocation, no
    /// copy. Queued, it fills a new buffer of `capacity` bytes that goes through the queue
    /// (`blocking`: wait for space, else drop when full). Returns false (and counts a drop) if
    /// the record was not kept.
    pub fn record_with(
        &self,
        channel: ChannelId,
        log_time_ns: u64,
        blocking: bool,
        capacity: usize,
        build: impl FnOnce(&mut Vec<u8>),
    ) -> bool {
        if let Sink::Inline(m) = &self.sink {
            let kept = m
                .lock()
                .unwrap_or_else(|poisoned| poisoned.into_inner())
                .write_with_inline(&self.shared, channel, log_time_ns, build)
                .is_ok();
            if !kept {
                self.shared.dropped.fetch_add(1, Ordering::Relaxed);
            }
            return kept;
        }
        let mut payload = Vec::with_capacity(capacity);
        build(&mut payload);
        let r = Record::Json {
            channel,
            log_time_ns,
            payload,
        };
        if blocking {
            self.record_blocking(r)
        } else {
            self.try_record(r)
        }
    }

    /// Registers `/can/decoded/<message_name>` with one number per signal (SI units).
    pub fn add_decoded_channel(
        &self,
        message_name: &str,
        signals: &[SignalSpec],
    ) -> Result<DecodedChannel, RecordError> {
        let topic = format!("{TOPIC_DECODED_PREFIX}{message_name}");
        let mut seen = BTreeSet::new();
        if message_name.is_empty()
            || signals
                .iter()
                .any(|s| s.name.is_empty() || !seen.insert(s.name.as_str()))
        {
            return Err(RecordError::Channel {
                topic,
                detail: "empty message name, or a signal name empty or duplicated".into(),
            });
        }
        self.reserve_topic(&topic)?;
        let id = DecodedChannel(self.alloc_channel(&topic)?);
        self.send_blocking(Command::AddDecoded {
            id,
            message_name: message_name.to_string(),
            signals: signals.to_vec(),
        })?;
        Ok(id)
    }

    /// Registers a CAN interface name for the frames' `interface` field.
    pub fn add_can_interface(&self, name: &str) -> Result<CanInterfaceId, RecordError> {
        let id = self.shared.next_interface.fetch_add(1, Ordering::Relaxed);
        let id = CanInterfaceId(u16::try_from(id).map_err(|_| RecordError::Channel {
            topic: name.to_string(),
            detail: "too many CAN interfaces".into(),
        })?);
        self.send_blocking(Command::AddInterface {
            id,
            name: name.to_string(),
        })?;
        Ok(id)
    }

    /// Adds a metadata record (waits for queue space).
    pub fn write_metadata(
        &self,
        name: &str,
        metadata: std::collections::BTreeMap<String, String>,
    ) -> Result<(), RecordError> {
        self.send_blocking(Command::Metadata {
            name: name.to_string(),
            metadata,
        })
    }

    /// Adds an attachment (waits for queue space).
    pub fn attach(
        &self,
        name: &str,
        media_type: &str,
        data: Vec<u8>,
        log_time_ns: u64,
    ) -> Result<(), RecordError> {
        self.send_blocking(Command::Attach {
            name: name.to_string(),
            media_type: media_type.to_string(),
            data,
            log_time_ns,
        })
    }

    /// Queues `record` without blocking. Returns false (and counts a drop) if the queue is
    /// full or the writer has stopped.
    pub fn try_record(&self, record: Record) -> bool {
        let kept = match &self.sink {
            Sink::Queue(tx) => match tx.try_send(Command::Record(record)) {
                Ok(()) => true,
                Err(TrySendError::Full(_)) | Err(TrySendError::Disconnected(_)) => false,
            },
            Sink::Inline(m) => self.inline(m, Command::Record(record)),
        };
        if !kept {
            self.shared.dropped.fetch_add(1, Ordering::Relaxed);
        }
        kept
    }

    /// Queues `record`, waiting for space: for virtual-time (lockstep) runs, where waiting
    /// costs no real-time deadline and every record must be kept. Returns false (and counts a
    /// drop) only if the writer has stopped.
    pub fn record_blocking(&self, record: Record) -> bool {
        let kept = match &self.sink {
            Sink::Queue(tx) => tx.send(Command::Record(record)).is_ok(),
            Sink::Inline(m) => self.inline(m, Command::Record(record)),
        };
        if !kept {
            self.shared.dropped.fetch_add(1, Ordering::Relaxed);
        }
        kept
    }

    /// [`Self::try_record`] of a CAN frame.
    pub fn try_record_can(
        &self,
        direction: CanDirection,
        interface: CanInterfaceId,
        log_time_ns: u64,
        frame: CanFrameRecord,
    ) -> bool {
        self.try_record(Record::Can {
            direction,
            interface,
            log_time_ns,
            frame,
        })
    }

    /// [`Self::try_record`] of an event.
    pub fn try_record_event(&self, log_time_ns: u64, event: RunEvent) -> bool {
        self.try_record(Record::Event { log_time_ns, event })
    }

    /// [`Self::try_record`] of loop timing statistics.
    pub fn try_record_timing(&self, log_time_ns: u64, timing: LoopTiming) -> bool {
        self.try_record(Record::Timing {
            log_time_ns,
            timing,
        })
    }

    /// [`Self::try_record`] of decoded signal values.
    pub fn try_record_decoded(
        &self,
        channel: DecodedChannel,
        log_time_ns: u64,
        values: &[f64],
    ) -> bool {
        self.try_record(Record::Decoded {
            channel,
            log_time_ns,
            values: values.to_vec(),
        })
    }

    /// Serialises `value` with serde_json on the caller's thread (so the bytes are fixed at
    /// the call) and queues it without blocking. Err only if `value` cannot be serialised.
    pub fn try_record_serialize<T: Serialize + ?Sized>(
        &self,
        channel: ChannelId,
        log_time_ns: u64,
        value: &T,
    ) -> Result<bool, RecordError> {
        let payload = serde_json::to_vec(value).map_err(|e| RecordError::Channel {
            topic: format!("#{}", channel.0),
            detail: format!("payload does not serialise to JSON: {e}"),
        })?;
        Ok(self.try_record(Record::Json {
            channel,
            log_time_ns,
            payload,
        }))
    }

    /// Asks the writer to end the current chunk now (phase boundaries). Waits for queue space,
    /// not for the flush itself.
    pub fn flush(&self) -> Result<(), RecordError> {
        self.send_blocking(Command::Flush)
    }

    /// Records dropped so far.
    pub fn dropped(&self) -> u64 {
        self.shared.dropped.load(Ordering::Relaxed)
    }

    /// The recording's path.
    pub fn path(&self) -> &Path {
        &self.shared.path
    }
}

/// The run recorder: owns the writer thread. Dereferences to a [`RecordHandle`]; clone
/// [`Recorder::handle`] for other threads. Dropping it without [`Recorder::finish`] still
/// finalises the file (best effort, errors logged).
pub struct Recorder {
    handle: RecordHandle,
    thread: Option<JoinHandle<Result<RecordingStats, RecordError>>>,
    /// Not yet finished.
    open: bool,
    /// `<path>.partial`, locked while written, renamed to the path once finalised.
    partial: Option<LockedPartial>,
}

impl std::fmt::Debug for Recorder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Recorder")
            .field("handle", &self.handle)
            .finish_non_exhaustive()
    }
}

impl std::ops::Deref for Recorder {
    type Target = RecordHandle;
    fn deref(&self) -> &RecordHandle {
        &self.handle
    }
}

impl Recorder {
    /// Creates `path` (and its parent folders), writes the header, metadata, configuration
    /// attachment and built-in channels, and starts the writer thread (unless inline).
    ///
    /// The file is written as `<path>.partial` (exclusively locked: a second recorder of the
    /// same path fails with [`hitchbench_files::OutputError::Locked`]) and renamed to `path`
    /// when finalised; after a SIGKILL the `.partial` is what [`crate::recover()`] repairs. An
    /// existing `path` or a non-empty `.partial` is refused unless `options.overwrite`.
    pub fn create(
        path: &Path,
        options: &RecorderOptions,
        info: &RunInfo,
    ) -> Result<Recorder, RecordError> {
        Self::create_tapped(path, options, info, None)
    }

    /// [`Recorder::create`] with a [`RecordTap`] on the writer: it sees every channel and
    /// every message as written (on the writer thread, or inline on the recording threads).
    /// Records the queue drops never reach it.
    pub fn create_tapped(
        path: &Path,
        options: &RecorderOptions,
        info: &RunInfo,
        tap: Option<Box<dyn RecordTap>>,
    ) -> Result<Recorder, RecordError> {
        let partial = LockedPartial::create(path, options.overwrite)?;
        let file = partial.file()?;
        let writer = RecordingWriter::new_tapped(
            // Small: the writer hands over whole compressed chunks, which bypass the buffer.
            BufWriter::with_capacity(64 * 1024, file),
            path,
            &options.writer,
            info,
            tap,
        )?;
        let shared = Arc::new(Shared {
            path: path.to_path_buf(),
            dropped: AtomicU64::new(0),
            next_channel: AtomicU32::new(u32::from(FIRST_USER_CHANNEL)),
            next_interface: AtomicU32::new(0),
            topics: Mutex::new(
                [
                    TOPIC_CAN_RX,
                    TOPIC_CAN_TX,
                    TOPIC_RUN_EVENTS,
                    TOPIC_RUN_TIMING,
                ]
                .into_iter()
                .map(String::from)
                .collect(),
            ),
            encoding: options.writer.encoding,
        });
        let interval = options.flush_interval.max(Duration::from_millis(1));
        if options.inline {
            let inline = Writing::new(writer, interval);
            return Ok(Recorder {
                handle: RecordHandle {
                    sink: Sink::Inline(Arc::new(Mutex::new(inline))),
                    shared,
                },
                thread: None,
                open: true,
                partial: Some(partial),
            });
        }
        let (tx, rx) = sync_channel(options.queue_capacity.max(1));
        let thread_shared = Arc::clone(&shared);
        let thread = std::thread::Builder::new()
            .name("hitchbench-recorder".into())
            .spawn(move || writer_thread(rx, writer, &thread_shared, interval))
            .map_err(|source| RecordError::Io {
                path: path.to_path_buf(),
                action: "starting the recorder thread",
                source,
            })?;
        Ok(Recorder {
            handle: RecordHandle {
                sink: Sink::Queue(tx),
                shared,
            },
            thread: Some(thread),
            open: true,
            partial: Some(partial),
        })
    }

    /// A handle for another thread.
    pub fn handle(&self) -> RecordHandle {
        self.handle.clone()
    }

    /// Writes what is queued, finalises the file (summary, statistics, footer) and returns
    /// what it holds. Records sent through handles after this are counted as dropped.
    pub fn finish(mut self) -> Result<RecordingStats, RecordError> {
        self.finish_inner()
    }

    fn finish_inner(&mut self) -> Result<RecordingStats, RecordError> {
        let stats = self.finish_file()?;
        // Finalised: `<path>.partial` becomes `<path>` (a failed finish leaves the `.partial`
        // for `recover`).
        if let Some(p) = self.partial.take() {
            p.commit()?;
        }
        Ok(stats)
    }

    fn finish_file(&mut self) -> Result<RecordingStats, RecordError> {
        if !std::mem::take(&mut self.open) {
            return Err(self.handle.stopped());
        }
        let tx = match &self.handle.sink {
            Sink::Queue(tx) => tx,
            Sink::Inline(m) => {
                return m
                    .lock()
                    .unwrap_or_else(|poisoned| poisoned.into_inner())
                    .finish(&self.handle.shared);
            }
        };
        let Some(thread) = self.thread.take() else {
            return Err(self.handle.stopped());
        };
        // If the thread already ended (after an error) the send fails; join tells why.
        let _ = tx.send(Command::Finish);
        match thread.join() {
            Ok(res) => res,
            Err(_) => Err(RecordError::WriterStopped {
                path: self.handle.shared.path.clone(),
                detail: "the writer thread panicked".into(),
            }),
        }
    }
}

impl Drop for Recorder {
    fn drop(&mut self) {
        if self.open {
            match self.finish_inner() {
                Ok(stats) => tracing::debug!(
                    path = %self.handle.shared.path.display(),
                    messages = stats.messages_total,
                    "recorder dropped without finish(); recording finalised"
                ),
                Err(e) => tracing::error!("recorder dropped without finish(): {e}"),
            }
        }
    }
}

/// Commands handled between two clock reads.
const BATCH: usize = 1024;

/// How long the writer thread waits after it has emptied the queue before it looks again.
/// A writer parked on the queue costs the sender a wake-up (a futex call and a context switch)
/// per record, because the writer is faster than the run and empties the queue at once; a
/// recorded 1 km run spent 0.15-0.25 s in the kernel that way against 0.01-0.03 s with this
/// pause (docs/performance.md). Records wait at most this long in the queue.
const IDLE_PAUSE: Duration = Duration::from_millis(1);

/// Commands an inline recorder handles between two clock reads (a clock read per record would
/// cost ~3 % of a lockstep run; at 1 000 records/s this is 64 ms).
const INLINE_CLOCK_EVERY: usize = 64;

fn writer_thread(
    rx: Receiver<Command>,
    writer: RecordingWriter<BufWriter<File>>,
    shared: &Shared,
    interval: Duration,
) -> Result<RecordingStats, RecordError> {
    let mut w = Writing::new(writer, interval);
    'outer: loop {
        let now = Instant::now();
        w.flush_if_due(now, shared);
        let first = match rx.recv_timeout(w.next_flush.saturating_duration_since(now)) {
            Ok(cmd) => cmd,
            Err(RecvTimeoutError::Timeout) => continue,
            Err(RecvTimeoutError::Disconnected) => break,
        };
        let mut cmd = Some(first);
        let mut handled = 0;
        while let Some(c) = cmd.take() {
            if matches!(c, Command::Finish) {
                break 'outer;
            }
            // The writer is only taken by `finish` below.
            let _ = w.apply(c, shared);
            handled += 1;
            if handled < BATCH {
                cmd = rx.try_recv().ok();
                if cmd.is_none() {
                    std::thread::sleep(IDLE_PAUSE);
                }
            }
        }
    }
    w.finish(shared)
}

fn apply(w: &mut RecordingWriter<BufWriter<File>>, cmd: Command) -> Result<(), RecordError> {
    match cmd {
        Command::Record(Record::Can {
            direction,
            interface,
            log_time_ns,
            frame,
        }) => w.write_can(direction, interface, log_time_ns, &frame),
        Command::Record(Record::Json {
            channel,
            log_time_ns,
            payload,
        }) => w.write_json(channel, log_time_ns, &payload),
        Command::Record(Record::Decoded {
            channel,
            log_time_ns,
            values,
        }) => w.write_decoded(channel, log_time_ns, &values),
        Command::Record(Record::Event { log_time_ns, event }) => w.write_event(log_time_ns, &event),
        Command::Record(Record::Timing {
            log_time_ns,
            timing,
        }) => w.write_timing(log_time_ns, &timing),
        Command::AddJson {
            id,
            topic,
            schema_name,
            schema,
        } => w.add_json_channel_with_id(id, &topic, &schema_name, &schema),
        Command::AddProto {
            id,
            topic,
            package,
            message,
        } => w.add_proto_channel_with_id_checked(id, &topic, &package, &message),
        Command::AddDecoded {
            id,
            message_name,
            signals,
        } => w.add_decoded_channel_with_id(id, &message_name, &signals),
        Command::AddInterface { id, name } => {
            w.add_can_interface_with_id(id, &name);
            Ok(())
        }
        Command::Metadata { name, metadata } => w.write_metadata(&name, metadata),
        Command::Attach {
            name,
            media_type,
            data,
            log_time_ns,
        } => w.attach(&name, &media_type, &data, log_time_ns),
        Command::Flush => w.flush(),
        Command::Finish => Ok(()),
    }
}
