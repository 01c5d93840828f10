//! [`RecordingReader`]: reads a recording into memory, strictly (a complete, finalised MCAP whose
//! statistics agree with its messages) or tolerantly (everything readable up to the first damage,
//! plus where that damage is).
//!
//! Both modes drive `mcap::sans_io::LinearReader` over the file's bytes; the tolerant mode sets
//! `skip_end_magic`, which is what makes a killed recording readable up to its last finished
//! chunk. Damage is located with a walk over the top-level records (opcode, length), which needs
//! no decompression: the byte offset reported is that of the first record that cannot be read.

use std::cmp::Reverse;
use std::collections::{BTreeMap, BinaryHeap};
use std::fs::File;
use std::os::unix::fs::FileExt;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use base64::Engine as _;
use base64::engine::general_purpose::STANDARD as BASE64;
use mcap::records::{Record, op};
use mcap::sans_io::linear_reader::{LinearReadEvent, LinearReader, LinearReaderOptions};
use mcap::sans_io::summary_reader::{SummaryReadEvent, SummaryReader, SummaryReaderOptions};

use crate::RecordError;
use crate::proto::{PROTOBUF, ProtoDecoder};
use crate::records::{
    CAN_MAX_DATA_LEN, CanDirection, CanFrameJson, CanFrameRecord, RecordedCanFrame, TOPIC_CAN_RX,
    TOPIC_CAN_TX,
};
use crate::writer::CONFIG_ATTACHMENT_NAME;

/// How to read.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ReadMode {
    /// The file must be complete and valid (footer, end magic, CRCs, statistics matching).
    Strict,
    /// Read everything up to the first damage and report the damage.
    Tolerant,
}

/// Where a file is damaged and how.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Damage {
    /// Byte offset of the first record that cannot be read (or where the file ends early).
    pub offset: u64,
    /// What the reader expected there.
    pub expected: String,
    /// What it found.
    pub detail: String,
}

impl std::fmt::Display for Damage {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "at byte {}: expected {}; {}",
            self.offset, self.expected, self.detail
        )
    }
}

/// A channel of the recording, with its schema.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ChannelInfo {
    /// MCAP channel id.
    pub id: u16,
    /// Topic.
    pub topic: String,
    /// Message encoding (`json`, `protobuf`).
    pub message_encoding: String,
    /// Schema id (0: none).
    pub schema_id: u16,
    /// Schema name.
    pub schema_name: String,
    /// Schema encoding (`jsonschema`, `protobuf`).
    pub schema_encoding: String,
    /// Schema bytes.
    pub schema: Vec<u8>,
    /// Channel metadata.
    pub metadata: BTreeMap<String, String>,
    /// Messages read on this channel.
    pub message_count: u64,
}

/// An attachment (the configuration is `config.toml`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct AttachmentInfo {
    /// Name.
    pub name: String,
    /// Media type.
    pub media_type: String,
    /// Log time, ns.
    pub log_time_ns: u64,
    /// Creation time, ns.
    pub create_time_ns: u64,
    /// Content.
    pub data: Vec<u8>,
}

/// One message.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RecordedMessage {
    /// Channel id.
    pub channel_id: u16,
    /// The channel's topic.
    pub topic: Arc<str>,
    /// Sequence number within the channel.
    pub sequence: u32,
    /// Log time, ns.
    pub log_time_ns: u64,
    /// Publish time, ns.
    pub publish_time_ns: u64,
    /// Payload as recorded (JSON or protobuf: the channel's message encoding; see
    /// [`RecordingReader::json_payload`]).
    pub data: Vec<u8>,
}

#[derive(Debug, Clone)]
pub(crate) struct SchemaInfo {
    pub name: String,
    pub encoding: String,
    pub data: Vec<u8>,
}

/// A part of the file that tolerant reading with resynchronisation ([`RecordingReader::open_resync`])
/// skipped: from the damaged record to the next record that could be read.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SkippedRange {
    /// First byte skipped (the damaged record).
    pub start: u64,
    /// First byte read again (the next valid record), or the file's length.
    pub end: u64,
    /// What was wrong at `start`.
    pub damage: Damage,
    /// Chunk records in the skipped bytes (as far as their headers could be walked).
    pub chunks: u64,
    /// Messages lost with them, counted from the message index records that follow each
    /// skipped chunk (`None` when those are not all readable).
    pub messages_lost: Option<u64>,
}

impl std::fmt::Display for SkippedRange {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "skipped bytes {}..{} ({} bytes, {} chunk(s), ",
            self.start,
            self.end,
            self.end - self.start,
            self.chunks
        )?;
        match self.messages_lost {
            Some(n) => write!(f, "{n} messages lost")?,
            None => write!(f, "messages lost unknown")?,
        }
        write!(f, "): damaged {}", self.damage)
    }
}

/// Where the bytes come from: an open file (read with `pread`, so a reader shared by `&self`
/// needs no seek position) or a buffer.
#[derive(Debug, Clone)]
enum Source {
    File(Arc<File>),
    Mem(Arc<[u8]>),
}

impl Source {
    /// Reads up to `buf.len()` bytes at `offset`; fewer only at the end of the data.
    fn read_at(&self, buf: &mut [u8], offset: u64) -> std::io::Result<usize> {
        match self {
            Source::File(f) => {
                let mut done = 0usize;
                while done < buf.len() {
                    let Some(rest) = buf.get_mut(done..) else {
                        break;
                    };
                    match f.read_at(rest, offset + done as u64) {
                        Ok(0) => break,
                        Ok(n) => done += n,
                        Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                        Err(e) => return Err(e),
                    }
                }
                Ok(done)
            }
            Source::Mem(b) => {
                let start = usize::try_from(offset).unwrap_or(usize::MAX).min(b.len());
                let rest = b.get(start..).unwrap_or_default();
                let n = buf.len().min(rest.len());
                if let (Some(dst), Some(src)) = (buf.get_mut(..n), rest.get(..n)) {
                    dst.copy_from_slice(src);
                }
                Ok(n)
            }
        }
    }

    /// `len` bytes at `offset`, or `None` if they are not all there (or cannot be read).
    fn bytes_at(&self, offset: u64, len: usize) -> Option<Vec<u8>> {
        let mut buf = vec![0u8; len];
        match self.read_at(&mut buf, offset) {
            Ok(n) if n == len => Some(buf),
            _ => None,
        }
    }
}

/// A recording opened for reading. See the module documentation.
///
/// Opening makes one streaming pass over the file (channels, counts, time range, metadata,
/// attachments, damage); messages are read again from the file on demand, chunk by chunk, so
/// memory stays at about one chunk whatever the file's size.
#[derive(Debug, Clone)]
pub struct RecordingReader {
    path: PathBuf,
    source: Source,
    pub(crate) schemas: BTreeMap<u16, SchemaInfo>,
    channels: BTreeMap<u16, ChannelInfo>,
    total_messages: u64,
    time_range_ns: Option<(u64, u64)>,
    metadata: Vec<(String, BTreeMap<String, String>)>,
    attachments: Vec<AttachmentInfo>,
    damage: Option<Damage>,
    file_len: u64,
    /// Byte offsets where a pass over the file starts: 0, then (resynchronising) the resume
    /// point after each skipped range.
    segments: Vec<u64>,
    /// Read records that carry log times (chunks, unchunked messages), by offset: end offset
    /// and earliest log time. Drives the log-time merge of [`Self::for_each_message_by_time`].
    timed: Vec<(u64, u64)>,
    /// `suffix_min[i]`: the earliest log time of `timed[i..]`.
    suffix_min: Vec<u64>,
    skipped: Vec<SkippedRange>,
    resync: bool,
    /// Messages seen on channels that were never defined (resynchronising: their channel
    /// record was in a skipped part), by channel id.
    orphans: BTreeMap<u16, u64>,
    summary_message_count: Option<u64>,
    /// Protobuf channels' decoders by channel id (or why the schema does not decode).
    decoders: BTreeMap<u16, Result<ProtoDecoder, String>>,
}

impl RecordingReader {
    /// Reads `path` strictly: any damage is an error naming the file, the offset and what was
    /// expected.
    pub fn open(path: &Path) -> Result<Self, RecordError> {
        Self::open_with(path, ReadMode::Strict)
    }

    /// Reads `path` tolerantly: everything readable, with [`Self::damage`] saying where the
    /// rest is lost. Fails only if nothing at all is readable (not an MCAP file).
    pub fn open_tolerant(path: &Path) -> Result<Self, RecordError> {
        Self::open_with(path, ReadMode::Tolerant)
    }

    /// Reads `path` tolerantly and resynchronises after damage: the damaged record (or the
    /// bytes up to the next record that reads) is skipped and reading goes on, so every intact
    /// later chunk is kept. [`Self::damage`] is the first damage, [`Self::skipped`] lists every
    /// skipped range. Channels and schemas of the summary (if the footer is intact) stand in
    /// for definitions lost in a skipped part. This is what [`crate::recover()`] reads with.
    pub fn open_resync(path: &Path) -> Result<Self, RecordError> {
        let source = open_file(path)?;
        Self::read(path, source, ReadMode::Tolerant, true)
    }

    /// Reads `path` in `mode`. The path must name a regular file (a FIFO, a device such as
    /// `/dev/zero` or a directory is refused before anything is read).
    pub fn open_with(path: &Path, mode: ReadMode) -> Result<Self, RecordError> {
        let source = open_file(path)?;
        Self::read(path, source, mode, false)
    }

    /// Reads a recording held in memory; `path` only names it in errors.
    pub fn from_bytes(path: &Path, bytes: &[u8], mode: ReadMode) -> Result<Self, RecordError> {
        Self::read(path, Source::Mem(Arc::from(bytes)), mode, false)
    }

    fn read(
        path: &Path,
        source: Source,
        mode: ReadMode,
        resync: bool,
    ) -> Result<Self, RecordError> {
        let file_len = match &source {
            Source::File(f) => f
                .metadata()
                .map_err(|e| RecordError::Io {
                    path: path.to_path_buf(),
                    action: "reading the size of the recording",
                    source: e,
                })?
                .len(),
            Source::Mem(b) => b.len() as u64,
        };
        let mut me = RecordingReader {
            path: path.to_path_buf(),
            source,
            schemas: BTreeMap::new(),
            channels: BTreeMap::new(),
            total_messages: 0,
            time_range_ns: None,
            metadata: Vec::new(),
            attachments: Vec::new(),
            damage: None,
            file_len,
            segments: Vec::new(),
            timed: Vec::new(),
            suffix_min: Vec::new(),
            skipped: Vec::new(),
            resync,
            orphans: BTreeMap::new(),
            summary_message_count: None,
            decoders: BTreeMap::new(),
        };
        let damaged = |d: Damage| RecordError::Damaged {
            path: path.to_path_buf(),
            offset: d.offset,
            expected: d.expected,
            detail: d.detail,
        };
        let magic = me.source.bytes_at(0, mcap::MAGIC.len());
        if magic.as_deref() != Some(mcap::MAGIC) {
            return Err(damaged(Damage {
                offset: 0,
                expected: "the MCAP magic bytes \\x89MCAP0\\r\\n".into(),
                detail: if file_len == 0 {
                    "the file is empty".into()
                } else {
                    "this is not an MCAP file".into()
                },
            }));
        }
        if resync && let Ok(Some(summary)) = read_summary(&me.source, file_len) {
            me.seed_from_summary(&summary);
        }
        let mut timed: BTreeMap<u64, (u64, u64)> = BTreeMap::new();
        let mut start = 0u64;
        loop {
            let (tops, scan_damage) = scan_top_level(&me.source, start, file_len);
            for t in &tops {
                if let Some(s) = t.start_time {
                    timed.insert(t.offset, (t.end(), s));
                }
            }
            me.segments.push(start);
            let src = me.source.clone();
            let pass = linear_pass(
                &src,
                start,
                file_len,
                mode,
                &tops,
                scan_damage.as_ref(),
                &mut |ev| match ev {
                    PassEvent::Record(r) => me.take_record(r),
                    PassEvent::Fed(_) => Ok(()),
                },
            );
            let failed = match pass {
                // The linear pass reads on over records the top-level walk stops at (an
                // unknown opcode is skipped by MCAP readers, by design): report the walk's
                // damage, but there is nothing left to resynchronise to.
                Ok(end) => {
                    let d = scan_damage.or_else(|| {
                        (!end.saw_footer).then(|| Damage {
                            offset: file_len,
                            expected: "a footer record and the end magic".into(),
                            detail: "the file ends without them: the writer did not finish".into(),
                        })
                    });
                    if let Some(d) = d {
                        me.damage.get_or_insert(d);
                    }
                    None
                }
                Err(d) => Some(d),
            };
            let Some(d) = failed else {
                break;
            };
            if me.damage.is_none() {
                me.damage = Some(d.clone());
            }
            if !resync {
                break;
            }
            let resume = find_resume(&me.source, d.offset, file_len);
            let end = resume.unwrap_or(file_len);
            let (chunks, messages_lost) = lost_in(&me.source, &tops, d.offset, end);
            for t in &tops {
                if t.offset >= d.offset && t.offset < end {
                    timed.remove(&t.offset);
                }
            }
            tracing::warn!(
                "{}: damaged at byte {}: {}; skipping to byte {end}",
                path.display(),
                d.offset,
                d.detail
            );
            me.skipped.push(SkippedRange {
                start: d.offset,
                end,
                damage: d,
                chunks,
                messages_lost,
            });
            match resume {
                Some(r) => start = r,
                None => break,
            }
        }
        // Records the walk listed beyond where the passes stopped were never read.
        let read_end = me
            .skipped
            .last()
            .filter(|s| s.end >= file_len)
            .map(|s| s.start);
        me.timed = timed
            .into_iter()
            .filter(|(off, _)| read_end.is_none_or(|e| *off < e))
            .map(|(_, v)| v)
            .collect();
        let mut min = u64::MAX;
        me.suffix_min = vec![0; me.timed.len()];
        for (slot, (_, s)) in me.suffix_min.iter_mut().zip(&me.timed).rev() {
            min = min.min(*s);
            *slot = min;
        }
        me.decoders = me
            .channels
            .values()
            .filter(|c| c.message_encoding == PROTOBUF)
            .map(|c| {
                let d = if c.schema_encoding == PROTOBUF {
                    ProtoDecoder::from_schema(&c.schema_name, &c.schema)
                } else {
                    Err(format!(
                        "protobuf messages with a {:?} schema",
                        c.schema_encoding
                    ))
                };
                (c.id, d)
            })
            .collect();
        if mode == ReadMode::Strict {
            if let Some(d) = me.damage.clone() {
                return Err(damaged(d));
            }
            me.check_statistics().map_err(damaged)?;
        }
        Ok(me)
    }

    /// Channels and schemas from the summary, for messages whose definitions were in a
    /// skipped part (resynchronising only).
    fn seed_from_summary(&mut self, summary: &mcap::Summary) {
        self.summary_message_count = summary.stats.as_ref().map(|s| s.message_count);
        for (id, s) in &summary.schemas {
            self.schemas.insert(
                *id,
                SchemaInfo {
                    name: s.name.clone(),
                    encoding: s.encoding.clone(),
                    data: s.data.to_vec(),
                },
            );
        }
        for (id, c) in &summary.channels {
            let (schema_name, schema_encoding, schema) = c
                .schema
                .as_ref()
                .map(|s| (s.name.clone(), s.encoding.clone(), s.data.to_vec()))
                .unwrap_or_default();
            self.channels.insert(
                *id,
                ChannelInfo {
                    id: *id,
                    topic: c.topic.clone(),
                    message_encoding: c.message_encoding.clone(),
                    schema_id: c.schema.as_ref().map_or(0, |s| s.id),
                    schema_name,
                    schema_encoding,
                    schema,
                    metadata: c.metadata.clone(),
                    message_count: 0,
                },
            );
        }
    }

    fn take_record(&mut self, record: Record<'_>) -> Result<(), String> {
        match record {
            Record::Schema { header, data } => {
                self.schemas.insert(
                    header.id,
                    SchemaInfo {
                        name: header.name,
                        encoding: header.encoding,
                        data: data.into_owned(),
                    },
                );
            }
            Record::Channel(c) => {
                if self.channels.contains_key(&c.id) {
                    return Ok(());
                }
                let (schema_name, schema_encoding, schema) = match self.schemas.get(&c.schema_id) {
                    Some(s) => (s.name.clone(), s.encoding.clone(), s.data.clone()),
                    None if c.schema_id == 0 => Default::default(),
                    None => {
                        return Err(format!(
                            "channel {} ({}) refers to schema {} which is not defined before it",
                            c.id, c.topic, c.schema_id
                        ));
                    }
                };
                self.channels.insert(
                    c.id,
                    ChannelInfo {
                        id: c.id,
                        topic: c.topic,
                        message_encoding: c.message_encoding,
                        schema_id: c.schema_id,
                        schema_name,
                        schema_encoding,
                        schema,
                        metadata: c.metadata,
                        message_count: 0,
                    },
                );
            }
            Record::Message { header, .. } => {
                let Some(ch) = self.channels.get_mut(&header.channel_id) else {
                    if self.resync {
                        *self.orphans.entry(header.channel_id).or_default() += 1;
                        return Ok(());
                    }
                    return Err(format!(
                        "message {} refers to channel {} which is not defined before it",
                        header.sequence, header.channel_id
                    ));
                };
                ch.message_count += 1;
                self.total_messages += 1;
                let t = header.log_time;
                self.time_range_ns = Some(match self.time_range_ns {
                    None => (t, t),
                    Some((a, b)) => (a.min(t), b.max(t)),
                });
            }
            Record::Attachment { header, data, .. } => {
                self.attachments.push(AttachmentInfo {
                    name: header.name,
                    media_type: header.media_type,
                    log_time_ns: header.log_time,
                    create_time_ns: header.create_time,
                    data: data.into_owned(),
                });
            }
            Record::Metadata(m) => self.metadata.push((m.name, m.metadata)),
            _ => {}
        }
        Ok(())
    }

    fn check_statistics(&self) -> Result<(), Damage> {
        let summary = match read_summary(&self.source, self.file_len) {
            Ok(Some(s)) => s,
            Ok(None) => {
                return Err(Damage {
                    offset: self.file_len,
                    expected: "a summary section".into(),
                    detail: "the footer points to no summary".into(),
                });
            }
            Err(e) => {
                return Err(Damage {
                    offset: self.file_len,
                    expected: "a readable summary section".into(),
                    detail: e.to_string(),
                });
            }
        };
        let Some(stats) = summary.stats else {
            return Err(Damage {
                offset: self.file_len,
                expected: "a statistics record in the summary".into(),
                detail: "none found".into(),
            });
        };
        let counted = self.total_messages;
        if stats.message_count != counted {
            return Err(Damage {
                offset: self.file_len,
                expected: format!("{} messages as the statistics say", stats.message_count),
                detail: format!("{counted} messages in the data section"),
            });
        }
        for (id, n) in &stats.channel_message_counts {
            let have = self.channels.get(id).map_or(0, |c| c.message_count);
            if have != *n {
                return Err(Damage {
                    offset: self.file_len,
                    expected: format!("{n} messages on channel {id} as the statistics say"),
                    detail: format!("{have} in the data section"),
                });
            }
        }
        Ok(())
    }

    /// The file read.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Size of the file in bytes.
    pub fn file_len(&self) -> u64 {
        self.file_len
    }

    /// Where the file is damaged (tolerant reading only; `None` for a complete file).
    pub fn damage(&self) -> Option<&Damage> {
        self.damage.as_ref()
    }

    /// The ranges skipped after damage ([`Self::open_resync`]; empty otherwise).
    pub fn skipped(&self) -> &[SkippedRange] {
        &self.skipped
    }

    /// Messages read on channels that are defined nowhere readable (resynchronising: their
    /// channel record was in a skipped part and the summary is not readable), by channel id.
    /// They are counted, not returned.
    pub fn orphan_messages(&self) -> &BTreeMap<u16, u64> {
        &self.orphans
    }

    /// The message count of the summary's statistics, when resynchronising a file whose
    /// summary is readable.
    pub fn summary_message_count(&self) -> Option<u64> {
        self.summary_message_count
    }

    /// Channels by id.
    pub fn channels(&self) -> impl Iterator<Item = &ChannelInfo> {
        self.channels.values()
    }

    /// The channel of `topic`.
    pub fn channel(&self, topic: &str) -> Option<&ChannelInfo> {
        self.channels.values().find(|c| c.topic == topic)
    }

    /// Messages read on `topic` (0 if there is no such channel).
    pub fn message_count(&self, topic: &str) -> u64 {
        self.channels
            .values()
            .filter(|c| c.topic == topic)
            .map(|c| c.message_count)
            .sum()
    }

    /// All messages read.
    pub fn total_messages(&self) -> u64 {
        self.total_messages
    }

    /// Earliest and latest log time, ns (None without messages).
    pub fn time_range_ns(&self) -> Option<(u64, u64)> {
        self.time_range_ns
    }

    /// Latest minus earliest log time, seconds (0 without messages).
    pub fn duration_s(&self) -> f64 {
        self.time_range_ns()
            .map_or(0.0, |(a, b)| (b - a) as f64 * 1e-9)
    }

    /// Metadata records in file order.
    pub fn metadata(&self) -> &[(String, BTreeMap<String, String>)] {
        &self.metadata
    }

    /// The first metadata record named `name`.
    pub fn metadata_named(&self, name: &str) -> Option<&BTreeMap<String, String>> {
        self.metadata
            .iter()
            .find(|(n, _)| n == name)
            .map(|(_, m)| m)
    }

    /// Attachments in file order.
    pub fn attachments(&self) -> &[AttachmentInfo] {
        &self.attachments
    }

    /// The resolved configuration the run used (attachment `config.toml`), if recorded.
    pub fn config_toml(&self) -> Option<&str> {
        self.attachments
            .iter()
            .find(|a| a.name == CONFIG_ATTACHMENT_NAME)
            .and_then(|a| std::str::from_utf8(&a.data).ok())
    }

    fn wanted(&self, topics: &[&str]) -> BTreeMap<u16, Arc<str>> {
        self.channels
            .values()
            .filter(|c| topics.is_empty() || topics.contains(&c.topic.as_str()))
            .map(|c| (c.id, Arc::from(c.topic.as_str())))
            .collect()
    }

    /// One streaming pass per segment over the file, handing every event to `on_event` until
    /// it returns `false`. Each pass stops where the opening pass stopped (the same bytes read
    /// the same way).
    fn passes(&self, on_event: &mut dyn FnMut(PassEvent<'_>) -> bool) {
        for &start in &self.segments {
            let (tops, scan) = if self.segments.len() == 1 {
                // Only needed to locate damage, which the opening pass already did.
                (Vec::new(), None)
            } else {
                scan_top_level(&self.source, start, self.file_len)
            };
            let mut stopped = false;
            let _ = linear_pass(
                &self.source,
                start,
                self.file_len,
                ReadMode::Tolerant,
                &tops,
                scan.as_ref(),
                &mut |ev| {
                    if on_event(ev) {
                        Ok(())
                    } else {
                        stopped = true;
                        Err(String::new())
                    }
                },
            );
            if stopped {
                return;
            }
        }
    }

    /// Calls `f` for every readable message of `topics` (all if empty) in file order, without
    /// holding more than one chunk in memory. Stops where the damage is (already reported by
    /// [`Self::damage`]); resynchronising, goes on after each skipped range.
    pub fn for_each_message(&self, topics: &[&str], mut f: impl FnMut(RecordedMessage)) {
        let _ = self.try_for_each_message(topics, |m| {
            f(m);
            Ok::<(), std::convert::Infallible>(())
        });
    }

    /// As [`Self::for_each_message`], stopping at the first error `f` returns.
    pub fn try_for_each_message<E>(
        &self,
        topics: &[&str],
        mut f: impl FnMut(RecordedMessage) -> Result<(), E>,
    ) -> Result<(), E> {
        let wanted = self.wanted(topics);
        if wanted.is_empty() {
            return Ok(());
        }
        let mut result = Ok(());
        self.passes(&mut |ev| {
            if let PassEvent::Record(Record::Message { header, data }) = ev
                && let Some(topic) = wanted.get(&header.channel_id)
            {
                result = f(RecordedMessage {
                    channel_id: header.channel_id,
                    topic: Arc::clone(topic),
                    sequence: header.sequence,
                    log_time_ns: header.log_time,
                    publish_time_ns: header.publish_time,
                    data: data.into_owned(),
                });
                return result.is_ok();
            }
            true
        });
        result
    }

    /// Calls `f` for every readable message of `topics` (all if empty) in log-time order; ties
    /// keep file order. Streams: a message is held back only until no chunk still unread can
    /// hold an earlier one (each chunk header gives its earliest log time), so memory is about
    /// one chunk for a recording written in time order (chunks overlapping in time hold more).
    pub fn for_each_message_by_time(&self, topics: &[&str], mut f: impl FnMut(RecordedMessage)) {
        let _ = self.try_for_each_message_by_time(topics, |m| {
            f(m);
            Ok::<(), std::convert::Infallible>(())
        });
    }

    /// As [`Self::for_each_message_by_time`], stopping at the first error `f` returns.
    pub fn try_for_each_message_by_time<E>(
        &self,
        topics: &[&str],
        mut f: impl FnMut(RecordedMessage) -> Result<(), E>,
    ) -> Result<(), E> {
        let wanted = self.wanted(topics);
        if wanted.is_empty() {
            return Ok(());
        }
        let mut heap: BinaryHeap<Reverse<Pending>> = BinaryHeap::new();
        let mut n = 0u64;
        // `timed[next..]` are the records not yet fed completely.
        let mut next = 0usize;
        let mut result = Ok(());
        self.passes(&mut |ev| {
            match ev {
                PassEvent::Record(Record::Message { header, data }) => {
                    if let Some(topic) = wanted.get(&header.channel_id) {
                        heap.push(Reverse(Pending {
                            log_time_ns: header.log_time,
                            n,
                            msg: RecordedMessage {
                                channel_id: header.channel_id,
                                topic: Arc::clone(topic),
                                sequence: header.sequence,
                                log_time_ns: header.log_time,
                                publish_time_ns: header.publish_time,
                                data: data.into_owned(),
                            },
                        }));
                        n += 1;
                    }
                }
                PassEvent::Record(_) => {}
                PassEvent::Fed(pos) => {
                    // Every record ending at or before `pos` has been handed over.
                    while self.timed.get(next).is_some_and(|&(end, _)| end <= pos) {
                        next += 1;
                    }
                    let watermark = self.suffix_min.get(next).copied().unwrap_or(u64::MAX);
                    while heap
                        .peek()
                        .is_some_and(|Reverse(p)| p.log_time_ns <= watermark)
                    {
                        if let Some(Reverse(p)) = heap.pop() {
                            result = f(p.msg);
                            if result.is_err() {
                                return false;
                            }
                        }
                    }
                }
            }
            true
        });
        result?;
        while let Some(Reverse(p)) = heap.pop() {
            f(p.msg)?;
        }
        Ok(())
    }

    /// All readable messages in file order.
    pub fn messages_in_file_order(&self) -> Vec<RecordedMessage> {
        let mut out = Vec::new();
        self.for_each_message(&[], |m| out.push(m));
        out
    }

    /// Messages of `topics` (all if empty) in log-time order; ties keep file order. This
    /// collects them all: prefer [`Self::for_each_message_by_time`] for large recordings.
    pub fn messages(&self, topics: &[&str]) -> Vec<RecordedMessage> {
        let mut out = Vec::new();
        self.for_each_message_by_time(topics, |m| out.push(m));
        out
    }

    /// Calls `f` for every frame of `/can/rx` and/or `/can/tx`, decoded back, in log-time
    /// order (streaming, as [`Self::for_each_message_by_time`]). Stops at the first frame
    /// that does not decode and returns that error; `f` returning an error stops too.
    pub fn for_each_can_frame<E: From<RecordError>>(
        &self,
        directions: &[CanDirection],
        mut f: impl FnMut(RecordedCanFrame) -> Result<(), E>,
    ) -> Result<(), E> {
        let mut topics = Vec::new();
        if directions.contains(&CanDirection::Rx) {
            topics.push(TOPIC_CAN_RX);
        }
        if directions.contains(&CanDirection::Tx) {
            topics.push(TOPIC_CAN_TX);
        }
        if topics.is_empty() {
            return Ok(());
        }
        self.try_for_each_message_by_time(&topics, |m| {
            let frame = self.decode_can(&m).map_err(E::from)?;
            f(frame)
        })
    }

    /// The frames of `/can/rx` and/or `/can/tx` decoded back, in log-time order.
    pub fn can_frames(
        &self,
        directions: &[CanDirection],
    ) -> Result<Vec<RecordedCanFrame>, RecordError> {
        let mut out = Vec::new();
        self.for_each_can_frame(directions, |f| {
            out.push(f);
            Ok::<(), RecordError>(())
        })?;
        Ok(out)
    }

    /// The message's payload as JSON: the recorded bytes of a `json` channel; a `protobuf`
    /// message decoded with its channel's schema and written as the `json` encoding writes the
    /// same record (same keys, order and number formatting), so every reader handles both.
    pub fn json_payload<'m>(
        &self,
        m: &'m RecordedMessage,
    ) -> Result<std::borrow::Cow<'m, [u8]>, RecordError> {
        match self.decoders.get(&m.channel_id) {
            None => Ok(std::borrow::Cow::Borrowed(&m.data)),
            Some(d) => {
                let mut out = Vec::with_capacity(m.data.len() * 2 + 16);
                d.as_ref()
                    .map_err(String::clone)
                    .and_then(|d| d.to_json(&m.data, &mut out))
                    .map_err(|detail| RecordError::BadPayload {
                        path: self.path.clone(),
                        topic: m.topic.to_string(),
                        sequence: m.sequence,
                        log_time_ns: m.log_time_ns,
                        detail,
                    })?;
                Ok(std::borrow::Cow::Owned(out))
            }
        }
    }

    /// The protobuf decoder of a channel: `None` for a channel whose messages are not
    /// protobuf (their payload is JSON as recorded); `Some(Err)` when its schema does not
    /// decode (every message of it then fails [`Self::json_payload`]).
    pub fn proto_decoder(&self, channel_id: u16) -> Option<Result<&ProtoDecoder, &str>> {
        self.decoders
            .get(&channel_id)
            .map(|d| d.as_ref().map_err(String::as_str))
    }

    /// The message encoding of `topic`'s channel (`json`, `protobuf`), if it exists.
    pub fn message_encoding(&self, topic: &str) -> Option<&str> {
        self.channel(topic).map(|c| c.message_encoding.as_str())
    }

    /// Decodes one `/can/rx` or `/can/tx` message.
    pub fn decode_can(&self, m: &RecordedMessage) -> Result<RecordedCanFrame, RecordError> {
        let bad = |detail: String| RecordError::BadPayload {
            path: self.path.clone(),
            topic: m.topic.to_string(),
            sequence: m.sequence,
            log_time_ns: m.log_time_ns,
            detail,
        };
        let direction = match &*m.topic {
            TOPIC_CAN_RX => CanDirection::Rx,
            TOPIC_CAN_TX => CanDirection::Tx,
            other => return Err(bad(format!("{other} is not a CAN frame topic"))),
        };
        let j: CanFrameJson = serde_json::from_slice(&self.json_payload(m)?)
            .map_err(|e| bad(format!("not a CAN frame record: {e}")))?;
        let data = BASE64
            .decode(j.data.as_bytes())
            .map_err(|e| bad(format!("field data is not base64: {e}")))?;
        if data.len() > CAN_MAX_DATA_LEN {
            return Err(bad(format!(
                "field data holds {} bytes, more than {CAN_MAX_DATA_LEN}",
                data.len()
            )));
        }
        let limit = if j.extended { 0x1FFF_FFFF } else { 0x7FF };
        if j.id > limit {
            return Err(bad(format!(
                "id {:#x} does not fit a {} identifier",
                j.id,
                if j.extended { "29-bit" } else { "11-bit" }
            )));
        }
        let mut frame = CanFrameRecord::new(j.id, j.extended, &data)
            .ok_or_else(|| bad("frame data too long".into()))?;
        frame.rtr = j.rtr;
        frame.error = j.error;
        frame.kernel_timestamp_ns = j.kernel_timestamp_ns;
        Ok(RecordedCanFrame {
            direction,
            log_time_ns: m.log_time_ns,
            interface: j.interface,
            dlc: j.dlc,
            frame,
        })
    }
}

/// Largest record (or decompressed chunk) the reader accepts: far above the recorder's 1 MiB
/// chunks, far below what a corrupt length field could make it allocate.
const RECORD_LENGTH_LIMIT: usize = 1 << 30;

/// Opens `path` for reading after checking that it is a regular file: a FIFO would block the
/// open (and then stream without end), a device such as `/dev/zero` never ends, a directory
/// cannot be read ([`hitchbench_files::open_regular_file`]: opened without blocking, checked on
/// the opened descriptor).
fn open_file(path: &Path) -> Result<Source, RecordError> {
    match hitchbench_files::open_regular_file(path) {
        Ok((file, _)) => Ok(Source::File(Arc::new(file))),
        Err(hitchbench_files::OpenError::NotRegular { kind }) => Err(RecordError::NotAFile {
            path: path.to_path_buf(),
            kind,
        }),
        Err(hitchbench_files::OpenError::Io(source)) => Err(RecordError::Io {
            path: path.to_path_buf(),
            action: "opening the recording",
            source,
        }),
    }
}

/// The summary section (via `mcap::sans_io::SummaryReader`, seeking in the file).
fn read_summary(src: &Source, file_len: u64) -> Result<Option<mcap::Summary>, String> {
    let options = SummaryReaderOptions::default()
        .with_file_size(file_len)
        .with_record_length_limit(RECORD_LENGTH_LIMIT);
    let mut reader = SummaryReader::new_with_options(options);
    let mut pos = 0u64;
    while let Some(event) = reader.next_event() {
        match event.map_err(|e| e.to_string())? {
            SummaryReadEvent::ReadRequest(n) => {
                let buf = reader.insert(n);
                let got = src.read_at(buf, pos).map_err(|e| e.to_string())?;
                reader.notify_read(got);
                pos += got as u64;
            }
            SummaryReadEvent::SeekRequest(to) => {
                pos = match to {
                    std::io::SeekFrom::Start(p) => p,
                    std::io::SeekFrom::End(d) => file_len.saturating_add_signed(d),
                    std::io::SeekFrom::Current(d) => pos.saturating_add_signed(d),
                };
                reader.notify_seeked(pos);
            }
        }
    }
    Ok(reader.finish())
}

/// What a streaming pass hands its caller.
enum PassEvent<'a> {
    /// A record.
    Record(Record<'a>),
    /// The pass is about to read more: every record ending at or before this offset has been
    /// handed over.
    Fed(u64),
}

/// How a pass ended early.
enum PassStop {
    /// The file is damaged here.
    Damaged(Damage),
    /// The caller's callback refused a record (a message text, located later).
    Callback(String),
}

/// One pass of `mcap::sans_io::LinearReader` over the file from `start` (0, or a record
/// boundary found by resynchronisation) to `end`, handing every record to `on_event`. Reads
/// what the reader asks for, so memory is the record (chunk) being read. `tops` and
/// `scan_damage` are the top-level walk of the same bytes, used to locate damage.
fn linear_pass(
    src: &Source,
    start: u64,
    end: u64,
    mode: ReadMode,
    tops: &[TopRecord],
    scan_damage: Option<&Damage>,
    on_event: &mut dyn FnMut(PassEvent<'_>) -> Result<(), String>,
) -> Result<PassEnd, Damage> {
    match linear_pass_inner(src, start, end, mode, on_event) {
        Ok(e) => Ok(e),
        Err((fed, PassStop::Damaged(d))) => Err(d_or_locate(tops, scan_damage, fed, d)),
        Err((fed, PassStop::Callback(detail))) => Err(Damage {
            offset: record_at(tops, fed).map_or(fed, |r| r.offset),
            expected: "records that refer only to schemas and channels defined before them".into(),
            detail,
        }),
    }
}

/// A reader error (its text in `d.detail`) located at the top-level record being read.
fn d_or_locate(tops: &[TopRecord], scan_damage: Option<&Damage>, fed: u64, d: Damage) -> Damage {
    match (record_at(tops, fed), scan_damage) {
        (Some(r), _) => Damage {
            offset: r.offset,
            expected: format!(
                "a valid {} record ({} bytes, opcode {:#04x})",
                opcode_name(r.opcode),
                r.len,
                r.opcode
            ),
            detail: d.detail,
        },
        (None, Some(s)) => Damage {
            detail: format!("{}; reader: {}", s.detail, d.detail),
            ..s.clone()
        },
        (None, None) => d,
    }
}

/// The top-level record containing the last byte fed (or the first one beyond the fed bytes).
fn record_at(tops: &[TopRecord], fed: u64) -> Option<&TopRecord> {
    let i = tops.partition_point(|r| r.offset < fed.max(1));
    i.checked_sub(1)
        .and_then(|i| tops.get(i))
        .filter(|r| fed <= r.end())
}

fn linear_pass_inner(
    src: &Source,
    start: u64,
    end: u64,
    mode: ReadMode,
    on_event: &mut dyn FnMut(PassEvent<'_>) -> Result<(), String>,
) -> Result<PassEnd, (u64, PassStop)> {
    let options = LinearReaderOptions::default()
        .with_skip_start_magic(start > 0)
        .with_skip_end_magic(mode == ReadMode::Tolerant)
        // Check a chunk's CRC before yielding any of its records, so a corrupt chunk gives
        // nothing rather than garbage; bound what one record may make us buffer.
        .with_prevalidate_chunk_crcs(true)
        .with_record_length_limit(RECORD_LENGTH_LIMIT)
        // A pass that starts after skipped bytes cannot check the data section's CRC.
        .with_validate_data_section_crc(start == 0)
        .with_validate_summary_section_crc(true);
    let mut reader = LinearReader::new_with_options(options);
    let mut pos = start;
    let mut saw_footer = false;
    let damaged = |pos: u64, e: &mcap::McapError| {
        (
            pos,
            PassStop::Damaged(Damage {
                offset: pos,
                expected: "a readable record".into(),
                detail: e.to_string(),
            }),
        )
    };
    while let Some(event) = reader.next_event() {
        let event = match event {
            Ok(e) => e,
            Err(e) => return Err(damaged(pos, &e)),
        };
        match event {
            LinearReadEvent::ReadRequest(n) => {
                on_event(PassEvent::Fed(pos)).map_err(|d| (pos, PassStop::Callback(d)))?;
                let left = usize::try_from(end.saturating_sub(pos)).unwrap_or(usize::MAX);
                let take = n.min(left);
                let buf = reader.insert(take);
                let got = match src.read_at(buf, pos) {
                    Ok(got) => got,
                    Err(e) => {
                        return Err((
                            pos,
                            PassStop::Damaged(Damage {
                                offset: pos,
                                expected: "readable bytes".into(),
                                detail: format!("reading the file failed: {e}"),
                            }),
                        ));
                    }
                };
                reader.notify_read(got);
                pos += got as u64;
            }
            LinearReadEvent::Record { opcode, data } => {
                let record = match mcap::parse_record(opcode, data) {
                    Ok(r) => r,
                    Err(e) => return Err(damaged(pos, &e)),
                };
                if matches!(record, Record::Footer(_)) {
                    saw_footer = true;
                }
                on_event(PassEvent::Record(record)).map_err(|d| (pos, PassStop::Callback(d)))?;
            }
        }
    }
    Ok(PassEnd { saw_footer })
}

struct PassEnd {
    saw_footer: bool,
}

/// A top-level record: offset of its opcode byte, opcode, declared body length, and the
/// earliest log time it holds (chunks: `message_start_time` of the chunk header; messages:
/// their log time).
#[derive(Debug, Clone, Copy)]
struct TopRecord {
    offset: u64,
    opcode: u8,
    len: u64,
    start_time: Option<u64>,
}

impl TopRecord {
    fn end(&self) -> u64 {
        self.offset.saturating_add(9).saturating_add(self.len)
    }
}

fn u64_at(b: &[u8], at: usize) -> Option<u64> {
    let s = b.get(at..at.checked_add(8)?)?;
    let mut a = [0u8; 8];
    a.copy_from_slice(s);
    Some(u64::from_le_bytes(a))
}

fn u32_at(b: &[u8], at: usize) -> Option<u32> {
    let s = b.get(at..at.checked_add(4)?)?;
    let mut a = [0u8; 4];
    a.copy_from_slice(s);
    Some(u32::from_le_bytes(a))
}

/// Walks the top-level records from `start` (after the start magic when 0) without
/// decompressing anything: 9 header bytes per record (16 more for a chunk's time range), read
/// from the file. Returns the complete records and, if the walk stopped early, the damage
/// found.
fn scan_top_level(src: &Source, start: u64, total: u64) -> (Vec<TopRecord>, Option<Damage>) {
    let mut out = Vec::new();
    let mut pos = start.max(mcap::MAGIC.len() as u64);
    loop {
        if pos == total {
            return (out, None);
        }
        let Some(head) = src.bytes_at(pos, 9) else {
            // The end magic (8 bytes) is not a record; fewer than 9 bytes left.
            let rest_len = total.saturating_sub(pos);
            if rest_len == mcap::MAGIC.len() as u64
                && src.bytes_at(pos, mcap::MAGIC.len()).as_deref() == Some(mcap::MAGIC)
            {
                return (out, None);
            }
            return (
                out,
                Some(Damage {
                    offset: pos,
                    expected: "a record header (opcode and 8-byte length) or the end magic".into(),
                    detail: format!("only {rest_len} bytes left: the file is truncated"),
                }),
            );
        };
        let opcode = head.first().copied().unwrap_or(0);
        let len = u64_at(&head, 1).unwrap_or(0);
        if opcode == 0 || (opcode > op::DATA_END && opcode < 0x80) {
            return (
                out,
                Some(Damage {
                    offset: pos,
                    expected: "a record opcode (0x01..=0x0F or a private one >= 0x80)".into(),
                    detail: format!("found {opcode:#04x}: the data is corrupt"),
                }),
            );
        }
        let end = pos.checked_add(9).and_then(|p| p.checked_add(len));
        match end {
            Some(end) if end <= total => {
                let start_time = match opcode {
                    op::CHUNK if len >= 8 => src.bytes_at(pos + 9, 8).and_then(|b| u64_at(&b, 0)),
                    // channel id (2), sequence (4), log time (8)
                    op::MESSAGE if len >= 14 => {
                        src.bytes_at(pos + 9 + 6, 8).and_then(|b| u64_at(&b, 0))
                    }
                    _ => None,
                };
                out.push(TopRecord {
                    offset: pos,
                    opcode,
                    len,
                    start_time,
                });
                pos = end;
            }
            _ => {
                let detail = if len == u64::MAX {
                    format!(
                        "its length is still the writer's placeholder: the {} was never finished \
                         (the writer stopped mid-write)",
                        opcode_name(opcode)
                    )
                } else {
                    format!(
                        "it declares {len} bytes but only {} remain: the file is truncated",
                        total.saturating_sub(pos + 9)
                    )
                };
                return (
                    out,
                    Some(Damage {
                        offset: pos,
                        expected: format!("a complete {} record", opcode_name(opcode)),
                        detail,
                    }),
                );
            }
        }
    }
}

/// Size of the resynchronisation scan's window.
const SCAN_WINDOW: usize = 1 << 20;

/// The offset of the first record after `damaged_at` that looks intact, to resume reading
/// at: a chunk whose header is consistent with its length (the pass that reads it checks its
/// CRC; if that fails, the scan goes on from there), a metadata record that parses, or the
/// data-end record. `None`: nothing before the end of the file.
fn find_resume(src: &Source, damaged_at: u64, total: u64) -> Option<u64> {
    let mut window_start = damaged_at.checked_add(1)?;
    let mut buf = vec![0u8; SCAN_WINDOW];
    while window_start < total {
        let got = src.read_at(&mut buf, window_start).ok()?;
        if got == 0 {
            return None;
        }
        let window = buf.get(..got)?;
        for (i, &b) in window.iter().enumerate() {
            if !matches!(b, op::CHUNK | op::METADATA | op::DATA_END) {
                continue;
            }
            let at = window_start + i as u64;
            if plausible_record(src, at, b, total) {
                return Some(at);
            }
        }
        // Records straddling the window's end are found by the next window (they are checked
        // by reading from the file, not the window).
        window_start += got as u64;
    }
    None
}

/// True if a record of `opcode` at `at` is consistent: its length fits the file and its
/// header agrees with it.
fn plausible_record(src: &Source, at: u64, opcode: u8, total: u64) -> bool {
    let Some(len) = src.bytes_at(at + 1, 8).and_then(|b| u64_at(&b, 0)) else {
        return false;
    };
    let Some(end) = at.checked_add(9).and_then(|p| p.checked_add(len)) else {
        return false;
    };
    if end > total {
        return false;
    }
    match opcode {
        op::DATA_END => len == 4,
        op::CHUNK => {
            // start (8), end (8), uncompressed size (8), CRC (4), compression (4 + n),
            // compressed size (8), then the records.
            let Some(h) = src.bytes_at(at + 9, 32 + 16) else {
                return false;
            };
            let (Some(t0), Some(t1), Some(usize_), Some(clen)) =
                (u64_at(&h, 0), u64_at(&h, 8), u64_at(&h, 16), u32_at(&h, 28))
            else {
                return false;
            };
            let clen = clen as usize;
            let Some(name) = h.get(32..32 + clen) else {
                return false;
            };
            if !matches!(name, b"" | b"zstd" | b"lz4") {
                return false;
            }
            let Some(csize) = u64_at(&h, 32 + clen) else {
                return false;
            };
            t0 <= t1
                && usize_ <= RECORD_LENGTH_LIMIT as u64
                && Some(len) == (40 + clen as u64).checked_add(csize)
        }
        op::METADATA => {
            let Ok(n) = usize::try_from(len) else {
                return false;
            };
            if n > RECORD_LENGTH_LIMIT {
                return false;
            }
            src.bytes_at(at + 9, n)
                .is_some_and(|body| mcap::parse_record(op::METADATA, &body).is_ok())
        }
        _ => false,
    }
}

/// Chunks in `[from, to)` by the walk `tops`, and the messages they held by the message index
/// records that follow each (None if a chunk has none readable, or the walk does not reach
/// `to`).
fn lost_in(src: &Source, tops: &[TopRecord], from: u64, to: u64) -> (u64, Option<u64>) {
    let inside: Vec<&TopRecord> = tops
        .iter()
        .filter(|t| t.offset >= from && t.offset < to)
        .collect();
    let chunks = inside.iter().filter(|t| t.opcode == op::CHUNK).count() as u64;
    let covered = inside.last().is_some_and(|t| t.end() >= to);
    let mut lost = Some(0u64);
    let mut indexed_chunk = true;
    for t in &inside {
        match t.opcode {
            op::CHUNK => {
                if !indexed_chunk {
                    lost = None;
                }
                indexed_chunk = false;
            }
            op::MESSAGE_INDEX => {
                let body = usize::try_from(t.len)
                    .ok()
                    .filter(|&n| n <= RECORD_LENGTH_LIMIT)
                    .and_then(|n| src.bytes_at(t.offset + 9, n));
                match body
                    .as_deref()
                    .map(|b| mcap::parse_record(op::MESSAGE_INDEX, b))
                {
                    Some(Ok(Record::MessageIndex(mi))) => {
                        lost = lost.map(|l| l + mi.records.len() as u64);
                        indexed_chunk = true;
                    }
                    _ => lost = None,
                }
            }
            op::MESSAGE => lost = lost.map(|l| l + 1),
            _ => {}
        }
    }
    if !indexed_chunk || !covered {
        lost = None;
    }
    (chunks, lost)
}

fn opcode_name(opcode: u8) -> &'static str {
    match opcode {
        op::HEADER => "header",
        op::FOOTER => "footer",
        op::SCHEMA => "schema",
        op::CHANNEL => "channel",
        op::MESSAGE => "message",
        op::CHUNK => "chunk",
        op::MESSAGE_INDEX => "message index",
        op::CHUNK_INDEX => "chunk index",
        op::ATTACHMENT => "attachment",
        op::ATTACHMENT_INDEX => "attachment index",
        op::STATISTICS => "statistics",
        op::METADATA => "metadata",
        op::METADATA_INDEX => "metadata index",
        op::SUMMARY_OFFSET => "summary offset",
        op::DATA_END => "data end",
        _ => "private",
    }
}

/// A message held back by the log-time merge.
struct Pending {
    log_time_ns: u64,
    /// Arrival order: ties keep file order.
    n: u64,
    msg: RecordedMessage,
}

impl PartialEq for Pending {
    fn eq(&self, other: &Self) -> bool {
        (self.log_time_ns, self.n) == (other.log_time_ns, other.n)
    }
}
impl Eq for Pending {}
impl PartialOrd for Pending {
    fn partial_cmp(&self, other: &Self) -> Option<std::cmp::Ordering> {
        Some(self.cmp(other))
    }
}
impl Ord for Pending {
    fn cmp(&self, other: &Self) -> std::cmp::Ordering {
        (self.log_time_ns, self.n).cmp(&(other.log_time_ns, other.n))
    }
}
