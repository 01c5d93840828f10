//! [`RecordingReader`]: reads a recording into memory, strictly (a complete, finalised MCAP whose
//! statistics agree with its messages) or tolerantly (everything readable up to the first damage,
//! plus where that damage is).
//!
//! Both modes drive `mcap::sans_io::LinearReader` over the file's bytes; the tolerant mode sets
//! `skip_end_magic`, which is what makes a killed recording readable up to its last finished
//! chunk. Damage is located with a walk over the top-level records (opcode, length), which needs
//! no decompression: the byte offset reported is that of the first record that cannot be read.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use base64::Engine as _;
use base64::engine::general_purpose::STANDARD as BASE64;
use mcap::records::{Record, op};
use mcap::sans_io::linear_reader::{LinearReadEvent, LinearReader, LinearReaderOptions};

use crate::RecordError;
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
    /// Message encoding (`json`).
    pub message_encoding: String,
    /// Schema id (0: none).
    pub schema_id: u16,
    /// Schema name.
    pub schema_name: String,
    /// Schema encoding (`jsonschema`).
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
    /// Payload (JSON for this crate's recordings).
    pub data: Vec<u8>,
}

#[derive(Debug, Clone)]
pub(crate) struct SchemaInfo {
    pub name: String,
    pub encoding: String,
    pub data: Vec<u8>,
}

/// A recording read into memory. See the module documentation.
#[derive(Debug, Clone)]
pub struct RecordingReader {
    path: PathBuf,
    pub(crate) schemas: BTreeMap<u16, SchemaInfo>,
    channels: BTreeMap<u16, ChannelInfo>,
    /// The file itself: messages are decoded from it on demand, so memory stays at the
    /// compressed size plus what a caller asks for.
    bytes: Vec<u8>,
    total_messages: u64,
    time_range_ns: Option<(u64, u64)>,
    metadata: Vec<(String, BTreeMap<String, String>)>,
    attachments: Vec<AttachmentInfo>,
    damage: Option<Damage>,
    file_len: u64,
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

    /// Reads `path` in `mode`.
    pub fn open_with(path: &Path, mode: ReadMode) -> Result<Self, RecordError> {
        let bytes = std::fs::read(path).map_err(|source| RecordError::Io {
            path: path.to_path_buf(),
            action: "reading the recording",
            source,
        })?;
        Self::from_bytes(path, &bytes, mode)
    }

    /// Reads a recording held in memory; `path` only names it in errors.
    pub fn from_bytes(path: &Path, bytes: &[u8], mode: ReadMode) -> Result<Self, RecordError> {
        let mut me = RecordingReader {
            path: path.to_path_buf(),
            schemas: BTreeMap::new(),
            channels: BTreeMap::new(),
            bytes: Vec::new(),
            total_messages: 0,
            time_range_ns: None,
            metadata: Vec::new(),
            attachments: Vec::new(),
            damage: None,
            file_len: bytes.len() as u64,
        };
        let damaged = |d: Damage| RecordError::Damaged {
            path: path.to_path_buf(),
            offset: d.offset,
            expected: d.expected,
            detail: d.detail,
        };
        if bytes.len() < mcap::MAGIC.len() || bytes.get(..mcap::MAGIC.len()) != Some(mcap::MAGIC) {
            return Err(damaged(Damage {
                offset: 0,
                expected: "the MCAP magic bytes \\x89MCAP0\\r\\n".into(),
                detail: if bytes.is_empty() {
                    "the file is empty".into()
                } else {
                    "this is not an MCAP file".into()
                },
            }));
        }
        // The linear pass reads the contents; the top-level walk finds structural damage the
        // pass may step over (an unknown opcode is skipped by MCAP readers, by design).
        let damage = match linear_pass(bytes, mode, &mut |r| me.take_record(r)) {
            Ok(end) => scan_top_level(bytes)
                .1
                .or_else(|| (!end.saw_footer).then(|| missing_footer(bytes))),
            Err(d) => Some(d),
        };
        if let Some(d) = damage {
            if mode == ReadMode::Strict {
                return Err(damaged(d));
            }
            me.damage = Some(d);
        }
        if mode == ReadMode::Strict {
            me.check_statistics(bytes).map_err(damaged)?;
        }
        me.bytes = bytes.to_vec();
        Ok(me)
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

    fn check_statistics(&self, bytes: &[u8]) -> Result<(), Damage> {
        let summary = match mcap::Summary::read(bytes) {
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

    /// Calls `f` for every readable message of `topics` (all if empty) in file order, without
    /// holding more than one in memory. Stops where the damage is (already reported by
    /// [`Self::damage`]).
    pub fn for_each_message(&self, topics: &[&str], mut f: impl FnMut(RecordedMessage)) {
        let wanted: BTreeMap<u16, Arc<str>> = self
            .channels
            .values()
            .filter(|c| topics.is_empty() || topics.contains(&c.topic.as_str()))
            .map(|c| (c.id, Arc::from(c.topic.as_str())))
            .collect();
        if wanted.is_empty() {
            return;
        }
        // The same bytes read the same way: this pass ends where the first one did.
        let _ = linear_pass(&self.bytes, ReadMode::Tolerant, &mut |r| {
            if let Record::Message { header, data } = r
                && let Some(topic) = wanted.get(&header.channel_id)
            {
                f(RecordedMessage {
                    channel_id: header.channel_id,
                    topic: Arc::clone(topic),
                    sequence: header.sequence,
                    log_time_ns: header.log_time,
                    publish_time_ns: header.publish_time,
                    data: data.into_owned(),
                });
            }
            Ok(())
        });
    }

    /// All readable messages in file order.
    pub fn messages_in_file_order(&self) -> Vec<RecordedMessage> {
        let mut out = Vec::new();
        self.for_each_message(&[], |m| out.push(m));
        out
    }

    /// Messages of `topics` (all if empty) in log-time order; ties keep file order.
    pub fn messages(&self, topics: &[&str]) -> Vec<RecordedMessage> {
        let mut out = Vec::new();
        self.for_each_message(topics, |m| out.push(m));
        out.sort_by_key(|m| m.log_time_ns);
        out
    }

    /// The frames of `/can/rx` and/or `/can/tx` decoded back, in log-time order.
    pub fn can_frames(
        &self,
        directions: &[CanDirection],
    ) -> Result<Vec<RecordedCanFrame>, RecordError> {
        let mut topics = Vec::new();
        if directions.contains(&CanDirection::Rx) {
            topics.push(TOPIC_CAN_RX);
        }
        if directions.contains(&CanDirection::Tx) {
            topics.push(TOPIC_CAN_TX);
        }
        self.messages(&topics)
            .iter()
            .map(|m| self.decode_can(m))
            .collect()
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
        let j: CanFrameJson = serde_json::from_slice(&m.data)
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

/// One pass of `mcap::sans_io::LinearReader` over `bytes`, handing every record to `on_record`.
fn linear_pass(
    bytes: &[u8],
    mode: ReadMode,
    on_record: &mut dyn FnMut(Record<'_>) -> Result<(), String>,
) -> Result<PassEnd, Damage> {
    let options = LinearReaderOptions::default()
        .with_skip_end_magic(mode == ReadMode::Tolerant)
        // Check a chunk's CRC before yielding any of its records, so a corrupt chunk gives
        // nothing rather than garbage; bound what one record may make us buffer.
        .with_prevalidate_chunk_crcs(true)
        .with_record_length_limit(RECORD_LENGTH_LIMIT)
        .with_validate_data_section_crc(true)
        .with_validate_summary_section_crc(true);
    let mut reader = LinearReader::new_with_options(options);
    let mut pos = 0usize;
    let mut saw_footer = false;
    while let Some(event) = reader.next_event() {
        let event = match event {
            Ok(e) => e,
            Err(e) => return Err(locate(bytes, pos, &e)),
        };
        match event {
            LinearReadEvent::ReadRequest(n) => {
                let rest = bytes.get(pos..).unwrap_or_default();
                let take = n.min(rest.len());
                let buf = reader.insert(take);
                let take = take.min(buf.len());
                if let (Some(dst), Some(src)) = (buf.get_mut(..take), rest.get(..take)) {
                    dst.copy_from_slice(src);
                }
                reader.notify_read(take);
                pos += take;
            }
            LinearReadEvent::Record { opcode, data } => {
                let record = match mcap::parse_record(opcode, data) {
                    Ok(r) => r,
                    Err(e) => return Err(locate(bytes, pos, &e)),
                };
                if matches!(record, Record::Footer(_)) {
                    saw_footer = true;
                }
                on_record(record).map_err(|detail| locate_detail(bytes, pos, detail))?;
            }
        }
    }
    Ok(PassEnd { saw_footer })
}

struct PassEnd {
    saw_footer: bool,
}

/// A top-level record: offset of its opcode byte, opcode, declared body length.
#[derive(Debug, Clone, Copy)]
struct TopRecord {
    offset: u64,
    opcode: u8,
    len: u64,
}

/// Walks the top-level records after the start magic without decompressing anything. Returns
/// the complete records and, if the walk stopped early, the damage found.
fn scan_top_level(bytes: &[u8]) -> (Vec<TopRecord>, Option<Damage>) {
    let mut out = Vec::new();
    let mut pos = mcap::MAGIC.len() as u64;
    let total = bytes.len() as u64;
    loop {
        if pos == total {
            return (out, None);
        }
        let Some(head) = usize::try_from(pos)
            .ok()
            .and_then(|p| bytes.get(p..p.checked_add(9)?))
        else {
            // The end magic (8 bytes) is not a record; fewer than 9 bytes left.
            let rest = bytes.get(pos as usize..).unwrap_or_default();
            if rest == mcap::MAGIC {
                return (out, None);
            }
            return (
                out,
                Some(Damage {
                    offset: pos,
                    expected: "a record header (opcode and 8-byte length) or the end magic".into(),
                    detail: format!("only {} bytes left: the file is truncated", total - pos),
                }),
            );
        };
        let opcode = head.first().copied().unwrap_or(0);
        let mut len_bytes = [0u8; 8];
        len_bytes.copy_from_slice(head.get(1..9).unwrap_or(&[0; 8]));
        let len = u64::from_le_bytes(len_bytes);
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
                out.push(TopRecord {
                    offset: pos,
                    opcode,
                    len,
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

/// Locates a linear-reader error: the top-level record being read when `fed` bytes had been
/// handed to the reader, or the structural damage the top-level walk finds first.
fn locate(bytes: &[u8], fed: usize, err: &mcap::McapError) -> Damage {
    let (records, scan_damage) = scan_top_level(bytes);
    let fed = fed as u64;
    // The record containing the last byte fed (or the first one beyond the fed bytes).
    let current = records
        .iter()
        .rev()
        .find(|r| r.offset < fed.max(1))
        .filter(|r| fed <= r.offset + 9 + r.len);
    match (current, scan_damage) {
        (Some(r), _) => Damage {
            offset: r.offset,
            expected: format!(
                "a valid {} record ({} bytes, opcode {:#04x})",
                opcode_name(r.opcode),
                r.len,
                r.opcode
            ),
            detail: err.to_string(),
        },
        (None, Some(d)) => Damage {
            detail: format!("{}; reader: {err}", d.detail),
            ..d
        },
        (None, None) => Damage {
            offset: fed,
            expected: "a readable record".into(),
            detail: err.to_string(),
        },
    }
}

fn locate_detail(bytes: &[u8], fed: usize, detail: String) -> Damage {
    let (records, _) = scan_top_level(bytes);
    let fed = fed as u64;
    let offset = records
        .iter()
        .rev()
        .find(|r| r.offset < fed.max(1))
        .map_or(fed, |r| r.offset);
    Damage {
        offset,
        expected: "records that refer only to schemas and channels defined before them".into(),
        detail,
    }
}

fn missing_footer(bytes: &[u8]) -> Damage {
    let (_, scan) = scan_top_level(bytes);
    scan.unwrap_or_else(|| Damage {
        offset: bytes.len() as u64,
        expected: "a footer record and the end magic".into(),
        detail: "the file ends without them: the writer did not finish".into(),
    })
}
