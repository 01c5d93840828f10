//! [`McapOut`]: the MCAP file writer under [`crate::RecordingWriter`] and [`crate::recover()`].
//!
//! Written from the MCAP specification (<https://mcap.dev/spec>) because the `mcap` crate's
//! writer was measured to be the recording's largest cost: it feeds every field of every
//! message record to a zstd *stream* as its own write, so a 24-byte CAN frame costs seven
//! `compress_stream` calls, and the streaming path with its window copies cost about three
//! times the compression proper (docs/performance.md). Here a chunk's records are appended to
//! a plain buffer and the whole chunk is compressed in one call when it is full or flushed;
//! reading stays with the `mcap` crate (and every reader of the format: Python `mcap`,
//! Foxglove).
//!
//! File layout, as the crate's writer made it so that every reader finds what it did:
//!
//! ```text
//! magic  Header
//! data:  Metadata | Attachment | Schema | Channel      written when given (never in a chunk)
//!        Chunk(zstd: Message...) MessageIndex...       one chunk per full buffer or flush
//!        DataEnd(CRC-32 of the bytes from the magic on)
//! summary: Schema... Channel... Statistics ChunkIndex... AttachmentIndex... MetadataIndex...
//!        SummaryOffset per group
//! Footer(summary start, summary offsets start, CRC-32 of the summary)  magic
//! ```
//!
//! A chunk is in the file only once it is finished, so what was flushed survives a kill and a
//! reader that resynchronises (`RecordingReader::open_resync`, `recover`) finds every flushed
//! chunk with the schemas and channels before it. Schemas and channels are written outside the
//! chunks for the same reason. A writer dropped without [`McapOut::finish`] finishes the file.

use std::collections::BTreeMap;
use std::io::{self, Seek, Write};

use mcap::McapError;
use mcap::records::MessageHeader;

/// The file magic (start and end).
const MAGIC: &[u8] = b"\x89MCAP0\r\n";

/// Record opcodes (MCAP specification, "Records").
mod op {
    pub const HEADER: u8 = 0x01;
    pub const FOOTER: u8 = 0x02;
    pub const SCHEMA: u8 = 0x03;
    pub const CHANNEL: u8 = 0x04;
    pub const MESSAGE: u8 = 0x05;
    pub const CHUNK: u8 = 0x06;
    pub const MESSAGE_INDEX: u8 = 0x07;
    pub const CHUNK_INDEX: u8 = 0x08;
    pub const ATTACHMENT: u8 = 0x09;
    pub const ATTACHMENT_INDEX: u8 = 0x0A;
    pub const STATISTICS: u8 = 0x0B;
    pub const METADATA: u8 = 0x0C;
    pub const METADATA_INDEX: u8 = 0x0D;
    pub const SUMMARY_OFFSET: u8 = 0x0E;
    pub const DATA_END: u8 = 0x0F;
}

/// Bytes of a message record before its payload: opcode, length, channel id, sequence, log
/// time, publish time.
const MESSAGE_HEADER_LEN: usize = 1 + 8 + 2 + 4 + 8 + 8;

/// What the writer is told at creation.
#[derive(Debug, Clone)]
pub(crate) struct McapOutOptions {
    /// A chunk is finished when its uncompressed records reach this size.
    pub chunk_size_bytes: usize,
    /// zstd level of the chunks (negative: zstd's fast levels).
    pub zstd_level: i32,
    /// The header's `library`.
    pub library: String,
}

impl McapOutOptions {
    /// The chunking and compression of `options`, with `library` in the header.
    pub(crate) fn of(options: &crate::WriterOptions, library: String) -> Self {
        McapOutOptions {
            chunk_size_bytes: usize::try_from(options.chunk_size_bytes.max(1))
                .unwrap_or(usize::MAX),
            zstd_level: options.zstd_level,
            library,
        }
    }
}

/// Little-endian record bodies (the specification's primitive types).
struct Body(Vec<u8>);

impl Body {
    fn new() -> Self {
        Body(Vec::with_capacity(64))
    }
    fn u8(&mut self, v: u8) -> &mut Self {
        self.0.push(v);
        self
    }
    fn u16(&mut self, v: u16) -> &mut Self {
        self.0.extend_from_slice(&v.to_le_bytes());
        self
    }
    fn u32(&mut self, v: u32) -> &mut Self {
        self.0.extend_from_slice(&v.to_le_bytes());
        self
    }
    fn u64(&mut self, v: u64) -> &mut Self {
        self.0.extend_from_slice(&v.to_le_bytes());
        self
    }
    /// A `uint32` length prefix over what `f` appends (strings, maps, arrays, schema data).
    fn prefixed32(&mut self, f: impl FnOnce(&mut Self)) -> &mut Self {
        let at = self.0.len();
        self.0.extend_from_slice(&[0; 4]);
        f(self);
        let len = (self.0.len() - at - 4) as u32;
        self.0[at..at + 4].copy_from_slice(&len.to_le_bytes());
        self
    }
    fn str(&mut self, s: &str) -> &mut Self {
        self.bytes32(s.as_bytes())
    }
    fn bytes32(&mut self, b: &[u8]) -> &mut Self {
        self.u32(b.len() as u32);
        self.0.extend_from_slice(b);
        self
    }
    fn string_map(&mut self, m: &BTreeMap<String, String>) -> &mut Self {
        self.prefixed32(|b| {
            for (k, v) in m {
                b.str(k).str(v);
            }
        })
    }
}

/// The output stream: counts the bytes written and keeps a CRC-32 of them (the data section's,
/// then the summary's).
struct Out<W> {
    /// Taken by [`McapOut::into_inner`].
    w: Option<W>,
    pos: u64,
    crc: crc32fast::Hasher,
}

impl<W: Write> Out<W> {
    fn write(&mut self, bytes: &[u8]) -> io::Result<()> {
        let Some(w) = self.w.as_mut() else {
            return Err(io::Error::other("the output was handed back"));
        };
        w.write_all(bytes)?;
        self.crc.update(bytes);
        self.pos += bytes.len() as u64;
        Ok(())
    }
    /// Writes a record: opcode, `uint64` body length, body. Returns its length in the file.
    fn record(&mut self, opcode: u8, body: &[u8]) -> io::Result<u64> {
        self.write(&[opcode])?;
        self.write(&(body.len() as u64).to_le_bytes())?;
        self.write(body)?;
        Ok(1 + 8 + body.len() as u64)
    }
    fn flush(&mut self) -> io::Result<()> {
        match self.w.as_mut() {
            Some(w) => w.flush(),
            None => Ok(()),
        }
    }
}

#[derive(Debug, Clone, PartialEq, Eq)]
struct SchemaDef {
    name: String,
    encoding: String,
    data: Vec<u8>,
}

impl SchemaDef {
    fn new(name: &str, encoding: &str, data: &[u8]) -> Self {
        SchemaDef {
            name: name.to_string(),
            encoding: encoding.to_string(),
            data: data.to_vec(),
        }
    }
}

#[derive(Debug, Clone, PartialEq, Eq)]
struct ChannelDef {
    schema_id: u16,
    topic: String,
    message_encoding: String,
    metadata: BTreeMap<String, String>,
}

/// Summary index entries, kept as their record bodies.
#[derive(Default)]
struct Indexes {
    chunks: Vec<Vec<u8>>,
    attachments: Vec<Vec<u8>>,
    metadata: Vec<Vec<u8>>,
}

/// The chunk being filled.
struct OpenChunk {
    records: Vec<u8>,
    start_ns: u64,
    end_ns: u64,
    /// Per channel id: (log time, offset in `records`) of its messages, flattened.
    index: Vec<Vec<u64>>,
}

/// The MCAP writer. See the module documentation for the layout.
pub(crate) struct McapOut<W: Write + Seek> {
    out: Out<W>,
    options: McapOutOptions,
    zstd: zstd::bulk::Compressor<'static>,
    compressed: Vec<u8>,
    chunk: OpenChunk,
    schemas: BTreeMap<u16, SchemaDef>,
    channels: BTreeMap<u16, ChannelDef>,
    /// Messages per channel id.
    channel_counts: Vec<u64>,
    message_bounds: Option<(u64, u64)>,
    indexes: Indexes,
    /// Set by the first failed write: the file is broken from there on.
    failed: bool,
    finished: bool,
}

fn io_err(e: io::Error) -> McapError {
    McapError::Io(e)
}

impl<W: Write + Seek> McapOut<W> {
    /// Starts a file on `w`: magic and header.
    pub(crate) fn new(w: W, options: McapOutOptions) -> Result<Self, McapError> {
        let zstd = zstd::bulk::Compressor::new(options.zstd_level).map_err(io_err)?;
        let mut me = McapOut {
            out: Out {
                w: Some(w),
                pos: 0,
                crc: crc32fast::Hasher::new(),
            },
            zstd,
            compressed: Vec::new(),
            chunk: OpenChunk {
                records: Vec::with_capacity(options.chunk_size_bytes.saturating_add(4096)),
                start_ns: u64::MAX,
                end_ns: 0,
                index: Vec::new(),
            },
            options,
            schemas: BTreeMap::new(),
            channels: BTreeMap::new(),
            channel_counts: Vec::new(),
            message_bounds: None,
            indexes: Indexes::default(),
            failed: false,
            finished: false,
        };
        let mut header = Body::new();
        header.str("").str(&me.options.library);
        me.guard(|me| {
            me.out.write(MAGIC)?;
            me.out.record(op::HEADER, &header.0).map(drop)
        })?;
        Ok(me)
    }

    /// Runs a write; any error marks the file broken, and a broken file refuses every write.
    fn guard<T>(&mut self, f: impl FnOnce(&mut Self) -> io::Result<T>) -> Result<T, McapError> {
        if self.failed || self.finished {
            return Err(McapError::AttemptedWriteAfterFailure);
        }
        let res = f(self);
        if res.is_err() {
            self.failed = true;
        }
        res.map_err(io_err)
    }

    /// Adds a schema and returns its id (from 1); a schema equal to one already added gets
    /// that one's id.
    pub(crate) fn add_schema(
        &mut self,
        name: &str,
        encoding: &str,
        data: &[u8],
    ) -> Result<u16, McapError> {
        let def = SchemaDef::new(name, encoding, data);
        if let Some((id, _)) = self.schemas.iter().find(|(_, s)| **s == def) {
            return Ok(*id);
        }
        let id = self
            .schemas
            .keys()
            .next_back()
            .map_or(1, |last| last.saturating_add(1));
        if id == u16::MAX {
            return Err(McapError::TooManySchemas);
        }
        self.put_schema(id, def)?;
        Ok(id)
    }

    /// Adds a schema under `id` (not 0, which means "no schema").
    pub(crate) fn add_schema_with_id(
        &mut self,
        id: u16,
        name: &str,
        encoding: &str,
        data: &[u8],
    ) -> Result<(), McapError> {
        let def = SchemaDef::new(name, encoding, data);
        match self.schemas.get(&id) {
            _ if id == 0 => Err(McapError::UnknownSchema(name.to_string(), id)),
            Some(known) if *known == def => Ok(()),
            Some(_) => Err(McapError::ConflictingSchemas(name.to_string())),
            None => self.put_schema(id, def),
        }
    }

    fn put_schema(&mut self, id: u16, def: SchemaDef) -> Result<(), McapError> {
        let body = schema_body(id, &def);
        self.guard(|me| me.out.record(op::SCHEMA, &body))?;
        self.schemas.insert(id, def);
        Ok(())
    }

    /// Adds a channel under `id` on a schema added before (or 0: none).
    pub(crate) fn add_channel_with_id(
        &mut self,
        id: u16,
        schema_id: u16,
        topic: &str,
        message_encoding: &str,
        metadata: &BTreeMap<String, String>,
    ) -> Result<(), McapError> {
        if schema_id != 0 && !self.schemas.contains_key(&schema_id) {
            return Err(McapError::UnknownSchema(topic.to_string(), schema_id));
        }
        let def = ChannelDef {
            schema_id,
            topic: topic.to_string(),
            message_encoding: message_encoding.to_string(),
            metadata: metadata.clone(),
        };
        match self.channels.get(&id) {
            Some(known) if *known == def => return Ok(()),
            Some(_) => return Err(McapError::ConflictingChannels(topic.to_string())),
            None => {}
        }
        let body = channel_body(id, &def);
        self.guard(|me| me.out.record(op::CHANNEL, &body))?;
        self.channels.insert(id, def);
        Ok(())
    }

    /// Appends a message to the open chunk; the chunk is compressed and written once it holds
    /// [`McapOutOptions::chunk_size_bytes`].
    pub(crate) fn write_message(
        &mut self,
        header: &MessageHeader,
        data: &[u8],
    ) -> Result<(), McapError> {
        if self.failed || self.finished {
            return Err(McapError::AttemptedWriteAfterFailure);
        }
        let channel = header.channel_id;
        if !self.channels.contains_key(&channel) {
            return Err(McapError::UnknownChannel(header.sequence, channel));
        }
        let c = &mut self.chunk;
        let offset = c.records.len() as u64;
        let body_len = (MESSAGE_HEADER_LEN - 9 + data.len()) as u64;
        c.records.reserve(MESSAGE_HEADER_LEN + data.len());
        c.records.push(op::MESSAGE);
        c.records.extend_from_slice(&body_len.to_le_bytes());
        c.records.extend_from_slice(&channel.to_le_bytes());
        c.records.extend_from_slice(&header.sequence.to_le_bytes());
        c.records.extend_from_slice(&header.log_time.to_le_bytes());
        c.records
            .extend_from_slice(&header.publish_time.to_le_bytes());
        c.records.extend_from_slice(data);
        c.start_ns = c.start_ns.min(header.log_time);
        c.end_ns = c.end_ns.max(header.log_time);
        let slot = usize::from(channel);
        if c.index.len() <= slot {
            c.index.resize_with(slot + 1, Vec::new);
        }
        if let Some(entries) = c.index.get_mut(slot) {
            entries.extend_from_slice(&[header.log_time, offset]);
        }
        if self.channel_counts.len() <= slot {
            self.channel_counts.resize(slot + 1, 0);
        }
        if let Some(n) = self.channel_counts.get_mut(slot) {
            *n += 1;
        }
        self.message_bounds = Some(match self.message_bounds {
            None => (header.log_time, header.log_time),
            Some((a, b)) => (a.min(header.log_time), b.max(header.log_time)),
        });
        if self.chunk.records.len() >= self.options.chunk_size_bytes {
            self.finish_chunk()?;
        }
        Ok(())
    }

    /// Compresses the open chunk (if it holds anything) and writes it with its message
    /// indexes.
    fn finish_chunk(&mut self) -> Result<(), McapError> {
        if self.chunk.records.is_empty() {
            return Ok(());
        }
        self.guard(|me| {
            let c = &mut me.chunk;
            let uncompressed_crc = crc32fast::hash(&c.records);
            me.compressed.clear();
            me.compressed
                .reserve(zstd::zstd_safe::compress_bound(c.records.len()));
            me.zstd.compress_to_buffer(&c.records, &mut me.compressed)?;
            let chunk_start = me.out.pos;
            let mut head = Body::new();
            head.u64(c.start_ns)
                .u64(c.end_ns)
                .u64(c.records.len() as u64)
                .u32(uncompressed_crc)
                .str("zstd")
                .u64(me.compressed.len() as u64);
            let body_len = head.0.len() as u64 + me.compressed.len() as u64;
            me.out.write(&[op::CHUNK])?;
            me.out.write(&body_len.to_le_bytes())?;
            me.out.write(&head.0)?;
            me.out.write(&me.compressed)?;
            let chunk_length = me.out.pos - chunk_start;
            let index_start = me.out.pos;
            let mut offsets = BTreeMap::new();
            for (channel, entries) in c.index.iter_mut().enumerate() {
                if entries.is_empty() {
                    continue;
                }
                let mut body = Body::new();
                body.u16(channel as u16).prefixed32(|b| {
                    for v in entries.iter() {
                        b.u64(*v);
                    }
                });
                offsets.insert(channel as u16, me.out.pos);
                me.out.record(op::MESSAGE_INDEX, &body.0)?;
                entries.clear();
            }
            let mut index = Body::new();
            index
                .u64(c.start_ns)
                .u64(c.end_ns)
                .u64(chunk_start)
                .u64(chunk_length)
                .prefixed32(|b| {
                    for (channel, at) in &offsets {
                        b.u16(*channel).u64(*at);
                    }
                })
                .u64(me.out.pos - index_start)
                .str("zstd")
                .u64(me.compressed.len() as u64)
                .u64(c.records.len() as u64);
            me.indexes.chunks.push(index.0);
            c.records.clear();
            c.start_ns = u64::MAX;
            c.end_ns = 0;
            Ok(())
        })
    }

    /// Writes a metadata record (outside any chunk).
    pub(crate) fn write_metadata(
        &mut self,
        name: &str,
        metadata: &BTreeMap<String, String>,
    ) -> Result<(), McapError> {
        let mut body = Body::new();
        body.str(name).string_map(metadata);
        let offset = self.out.pos;
        let length = self.guard(|me| me.out.record(op::METADATA, &body.0))?;
        let mut index = Body::new();
        index.u64(offset).u64(length).str(name);
        self.indexes.metadata.push(index.0);
        Ok(())
    }

    /// Writes an attachment record (outside any chunk).
    pub(crate) fn attach(&mut self, a: &mcap::Attachment<'_>) -> Result<(), McapError> {
        let mut body = Body::new();
        body.u64(a.log_time)
            .u64(a.create_time)
            .str(&a.name)
            .str(&a.media_type)
            .u64(a.data.len() as u64);
        body.0.extend_from_slice(&a.data);
        let crc = crc32fast::hash(&body.0);
        body.u32(crc);
        let offset = self.out.pos;
        let length = self.guard(|me| me.out.record(op::ATTACHMENT, &body.0))?;
        let mut index = Body::new();
        index
            .u64(offset)
            .u64(length)
            .u64(a.log_time)
            .u64(a.create_time)
            .u64(a.data.len() as u64)
            .str(&a.name)
            .str(&a.media_type);
        self.indexes.attachments.push(index.0);
        Ok(())
    }

    /// Finishes the open chunk and flushes the output, so everything written so far is in it.
    pub(crate) fn flush(&mut self) -> Result<(), McapError> {
        self.finish_chunk()?;
        self.guard(|me| me.out.flush())
    }

    /// Finishes the open chunk and writes the data end, the summary and the footer.
    pub(crate) fn finish(&mut self) -> Result<(), McapError> {
        self.finish_chunk()?;
        let data_crc = self.out.crc.clone().finalize();
        self.guard(|me| {
            me.out.record(op::DATA_END, &data_crc.to_le_bytes())?;
            let summary_start = me.out.pos;
            me.out.crc = crc32fast::Hasher::new();
            let mut groups: Vec<(u8, u64, u64)> = Vec::new();
            let mut group = |me: &mut Self, opcode: u8, bodies: &[Vec<u8>]| -> io::Result<()> {
                if bodies.is_empty() {
                    return Ok(());
                }
                let start = me.out.pos;
                for b in bodies {
                    me.out.record(opcode, b)?;
                }
                groups.push((opcode, start, me.out.pos - start));
                Ok(())
            };
            let schemas: Vec<Vec<u8>> = me
                .schemas
                .iter()
                .map(|(id, s)| schema_body(*id, s))
                .collect();
            group(me, op::SCHEMA, &schemas)?;
            let channels: Vec<Vec<u8>> = me
                .channels
                .iter()
                .map(|(id, c)| channel_body(*id, c))
                .collect();
            group(me, op::CHANNEL, &channels)?;
            let (start_ns, end_ns) = me.message_bounds.unwrap_or((0, 0));
            let mut stats = Body::new();
            stats
                .u64(me.channel_counts.iter().sum())
                .u16(me.schemas.len() as u16)
                .u32(me.channels.len() as u32)
                .u32(me.indexes.attachments.len() as u32)
                .u32(me.indexes.metadata.len() as u32)
                .u32(me.indexes.chunks.len() as u32)
                .u64(start_ns)
                .u64(end_ns)
                .prefixed32(|b| {
                    for (channel, n) in me.channel_counts.iter().enumerate() {
                        if *n > 0 {
                            b.u16(channel as u16).u64(*n);
                        }
                    }
                });
            group(me, op::STATISTICS, &[stats.0])?;
            let indexes = std::mem::take(&mut me.indexes);
            group(me, op::CHUNK_INDEX, &indexes.chunks)?;
            group(me, op::ATTACHMENT_INDEX, &indexes.attachments)?;
            group(me, op::METADATA_INDEX, &indexes.metadata)?;
            let offsets_start = me.out.pos;
            for (opcode, start, length) in groups {
                let mut b = Body::new();
                b.u8(opcode).u64(start).u64(length);
                me.out.record(op::SUMMARY_OFFSET, &b.0)?;
            }
            // The footer's CRC covers the summary up to and including its own second field.
            let mut footer = Body::new();
            footer.u64(summary_start).u64(offsets_start);
            me.out.write(&[op::FOOTER])?;
            me.out.write(&20u64.to_le_bytes())?;
            me.out.write(&footer.0)?;
            let summary_crc = me.out.crc.clone().finalize();
            me.out.write(&summary_crc.to_le_bytes())?;
            me.out.write(MAGIC)?;
            me.out.flush()
        })?;
        self.finished = true;
        Ok(())
    }

    /// The output stream, finished or not (see [`McapOut::finish`]); after a failed write it
    /// is handed back as it is.
    pub(crate) fn into_inner(mut self) -> Result<W, McapError> {
        self.finished = true;
        self.out
            .w
            .take()
            .ok_or(McapError::AttemptedWriteAfterFailure)
    }
}

impl<W: Write + Seek> Drop for McapOut<W> {
    fn drop(&mut self) {
        if !self.finished && !self.failed {
            let _ = self.finish();
        }
    }
}

fn schema_body(id: u16, s: &SchemaDef) -> Vec<u8> {
    let mut b = Body::new();
    b.u16(id).str(&s.name).str(&s.encoding).bytes32(&s.data);
    b.0
}

fn channel_body(id: u16, c: &ChannelDef) -> Vec<u8> {
    let mut b = Body::new();
    b.u16(id)
        .u16(c.schema_id)
        .str(&c.topic)
        .str(&c.message_encoding)
        .string_map(&c.metadata);
    b.0
}

#[cfg(test)]
mod tests {
    use super::*;
    use mcap::read::{MessageStream, Options, Summary};
    use std::io::Cursor;

    /// A message as written: channel, sequence, log time, payload.
    type Written = (u16, u32, u64, Vec<u8>);

    fn options(chunk_size_bytes: usize) -> McapOutOptions {
        McapOutOptions {
            chunk_size_bytes,
            zstd_level: -1,
            library: "test".into(),
        }
    }

    fn u64_at(b: &[u8], at: usize) -> u64 {
        u64::from_le_bytes(b[at..at + 8].try_into().unwrap())
    }

    /// Three channels on two schemas (one shared), messages across several chunks, metadata
    /// and an attachment; returns the file and the messages as written.
    fn sample(chunk_size_bytes: usize) -> (Vec<u8>, Vec<Written>) {
        let mut w = McapOut::new(Cursor::new(Vec::new()), options(chunk_size_bytes)).unwrap();
        w.write_metadata("m", &BTreeMap::from([("k".into(), "v".into())]))
            .unwrap();
        let a = w.add_schema("A", "jsonschema", b"{}").unwrap();
        let b = w.add_schema("B", "protobuf", b"\x01\x02").unwrap();
        assert_eq!(w.add_schema("A", "jsonschema", b"{}").unwrap(), a);
        w.add_channel_with_id(0, a, "/a", "json", &BTreeMap::new())
            .unwrap();
        w.add_channel_with_id(1, a, "/a2", "json", &BTreeMap::new())
            .unwrap();
        w.add_channel_with_id(7, b, "/b", "protobuf", &BTreeMap::new())
            .unwrap();
        let mut written = Vec::new();
        for i in 0..500u32 {
            let channel = [0u16, 1, 7][i as usize % 3];
            let data: Vec<u8> = (0..(i % 37)).map(|k| (k * 7 + i) as u8).collect();
            let header = MessageHeader {
                channel_id: channel,
                sequence: i,
                log_time: 1_000 + u64::from(i) * 10,
                publish_time: 2_000 + u64::from(i),
            };
            w.write_message(&header, &data).unwrap();
            written.push((channel, i, header.log_time, data));
            if i == 250 {
                w.flush().unwrap();
                w.attach(&mcap::Attachment {
                    log_time: 5,
                    create_time: 6,
                    name: "config.toml".into(),
                    media_type: "application/toml".into(),
                    data: std::borrow::Cow::Borrowed(b"x = 1"),
                })
                .unwrap();
            }
        }
        w.finish().unwrap();
        (w.into_inner().unwrap().into_inner(), written)
    }

    #[test]
    fn the_mcap_crate_reads_back_every_message_index_and_summary_record() {
        let (file, written) = sample(2_000);
        // Every message in file order, chunk CRCs checked by the reader.
        let read: Vec<Written> =
            MessageStream::new_with_options(&file, Options::ValidateChunkCrcs.into())
                .unwrap()
                .map(|m| {
                    let m = m.unwrap();
                    (m.channel.id, m.sequence, m.log_time, m.data.to_vec())
                })
                .collect();
        assert_eq!(read, written);
        let summary = Summary::read(&file).unwrap().unwrap();
        let stats = summary.stats.as_ref().unwrap();
        assert_eq!(stats.message_count, 500);
        assert_eq!(stats.schema_count, 2);
        assert_eq!(stats.channel_count, 3);
        assert_eq!(stats.metadata_count, 1);
        assert_eq!(stats.attachment_count, 1);
        assert_eq!(
            (stats.message_start_time, stats.message_end_time),
            (1_000, 1_000 + 4_990)
        );
        assert_eq!(
            stats.channel_message_counts,
            BTreeMap::from([(0, 167), (1, 167), (7, 166)])
        );
        assert_eq!(stats.chunk_count as usize, summary.chunk_indexes.len());
        assert!(summary.chunk_indexes.len() > 4, "small chunks: several");
        // Each chunk through its index, and each message through the message indexes.
        let mut via_index = Vec::new();
        for ci in &summary.chunk_indexes {
            let offsets = summary.read_message_indexes(&file, ci).unwrap();
            for (channel, entries) in &offsets {
                for e in entries {
                    let m = summary.seek_message(&file, ci, e).unwrap();
                    assert_eq!((m.channel.id, m.log_time), (channel.id, e.log_time));
                    via_index.push((m.channel.id, m.sequence, m.log_time, m.data.to_vec()));
                }
            }
            let in_chunk = summary.stream_chunk(&file, ci).unwrap().count();
            let indexed: usize = offsets.values().map(Vec::len).sum();
            assert_eq!(in_chunk, indexed);
        }
        via_index.sort_by_key(|m| m.1);
        assert_eq!(via_index, written);
        let meta = mcap::read::metadata(&file, &summary.metadata_indexes[0]).unwrap();
        assert_eq!(
            (meta.name.as_str(), meta.metadata["k"].as_str()),
            ("m", "v")
        );
        let att = mcap::read::attachment(&file, &summary.attachment_indexes[0]).unwrap();
        assert_eq!(
            (att.name.as_str(), &att.data[..], att.log_time),
            ("config.toml", &b"x = 1"[..], 5)
        );
    }

    #[test]
    fn the_data_and_summary_crcs_cover_the_ranges_the_specification_names() {
        let (file, _) = sample(1 << 20);
        let n = file.len();
        assert_eq!(&file[..8], MAGIC);
        assert_eq!(&file[n - 8..], MAGIC);
        // Footer: opcode, length 20, summary start, summary offset start, summary CRC.
        let footer = n - 8 - 29;
        assert_eq!(file[footer], op::FOOTER);
        let summary_start = u64_at(&file, footer + 9) as usize;
        let crc_at = footer + 9 + 16;
        let summary_crc = u32::from_le_bytes(file[crc_at..crc_at + 4].try_into().unwrap());
        assert_eq!(summary_crc, crc32fast::hash(&file[summary_start..crc_at]));
        // Data end: the record just before the summary; its CRC covers the file before it.
        let data_end = summary_start - 13;
        assert_eq!(file[data_end], op::DATA_END);
        let data_crc = u32::from_le_bytes(file[data_end + 9..data_end + 13].try_into().unwrap());
        assert_eq!(data_crc, crc32fast::hash(&file[..data_end]));
    }

    #[test]
    fn what_was_flushed_is_in_the_file_before_the_writer_finishes() {
        let mut w = McapOut::new(Cursor::new(Vec::new()), options(1 << 20)).unwrap();
        let a = w.add_schema("A", "jsonschema", b"{}").unwrap();
        w.add_channel_with_id(3, a, "/a", "json", &BTreeMap::new())
            .unwrap();
        for i in 0..10 {
            let h = MessageHeader {
                channel_id: 3,
                sequence: i,
                log_time: u64::from(i),
                publish_time: u64::from(i),
            };
            w.write_message(&h, b"{}").unwrap();
        }
        w.flush().unwrap();
        // A copy of the file as a kill would leave it: no data end, summary or end magic.
        let partial = w.out.w.as_ref().unwrap().get_ref().clone();
        let n = MessageStream::new_with_options(&partial, Options::IgnoreEndMagic.into())
            .unwrap()
            .take_while(Result::is_ok)
            .count();
        assert_eq!(n, 10);
    }

    #[test]
    fn bad_uses_are_refused_and_a_failed_writer_refuses_what_follows() {
        let mut w = McapOut::new(Cursor::new(Vec::new()), options(1 << 20)).unwrap();
        let h = MessageHeader {
            channel_id: 9,
            sequence: 0,
            log_time: 0,
            publish_time: 0,
        };
        assert!(matches!(
            w.write_message(&h, b""),
            Err(McapError::UnknownChannel(0, 9))
        ));
        assert!(matches!(
            w.add_channel_with_id(1, 4, "/x", "json", &BTreeMap::new()),
            Err(McapError::UnknownSchema(_, 4))
        ));
        assert!(w.add_schema_with_id(0, "A", "x", b"").is_err());
        w.add_schema_with_id(2, "A", "x", b"").unwrap();
        assert!(matches!(
            w.add_schema_with_id(2, "B", "x", b""),
            Err(McapError::ConflictingSchemas(_))
        ));

        /// Takes this many bytes, then fails every write.
        struct Full(usize);
        impl Write for Full {
            fn write(&mut self, b: &[u8]) -> io::Result<usize> {
                if b.len() > self.0 {
                    return Err(io::Error::other("disk full"));
                }
                self.0 -= b.len();
                Ok(b.len())
            }
            fn flush(&mut self) -> io::Result<()> {
                Ok(())
            }
        }
        impl Seek for Full {
            fn seek(&mut self, _: io::SeekFrom) -> io::Result<u64> {
                Ok(0)
            }
        }
        // Room for the magic, header, schema and channel (104 bytes), not for a chunk.
        let mut w = McapOut::new(Full(110), options(1 << 20)).unwrap();
        let a = w.add_schema("A", "jsonschema", b"{}").unwrap();
        w.add_channel_with_id(0, a, "/a", "json", &BTreeMap::new())
            .unwrap();
        let h = MessageHeader { channel_id: 0, ..h };
        w.write_message(&h, &[0; 4096]).unwrap();
        assert!(matches!(w.flush(), Err(McapError::Io(_))));
        assert!(matches!(
            w.write_message(&h, b""),
            Err(McapError::AttemptedWriteAfterFailure)
        ));
        assert!(w.finish().is_err());
    }
}
