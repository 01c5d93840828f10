//! [`recover()`]: a valid, finalised MCAP rebuilt from a killed or damaged one.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::Path;

use mcap::Attachment;
use mcap::records::MessageHeader;

use crate::RecordError;
use crate::mcap_out::{McapOut, McapOutOptions};
use crate::reader::{Damage, RecordingReader, SkippedRange};

/// Name of the metadata record in which [`recover()`] reports what it skipped.
pub const METADATA_RECOVER: &str = "hitchbench.recover";

/// What [`recover()`] kept.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RecoverStats {
    /// Messages copied.
    pub messages: u64,
    /// Messages copied per topic.
    pub messages_per_topic: BTreeMap<String, u64>,
    /// Schemas copied.
    pub schemas: usize,
    /// Channels copied.
    pub channels: usize,
    /// Attachments copied.
    pub attachments: usize,
    /// Metadata records copied.
    pub metadata: usize,
    /// Where the input was first damaged (None: it was complete; it is rewritten anyway).
    pub damage: Option<Damage>,
    /// Every range skipped to resynchronise after damage, in file order.
    pub skipped: Vec<SkippedRange>,
    /// Messages lost in the skipped ranges, by their message indexes (None: unknown for at
    /// least one range).
    pub messages_lost: Option<u64>,
    /// Messages the input's statistics record counts (when its summary is readable).
    pub messages_in_statistics: Option<u64>,
    /// Messages dropped because their channel is defined nowhere readable.
    pub orphan_messages: u64,
    /// Size of the input.
    pub bytes_in: u64,
    /// Size of the output.
    pub bytes_out: u64,
    /// Log-time range of the messages kept, ns.
    pub time_range_ns: Option<(u64, u64)>,
}

/// Reads `in_path` tolerantly, resynchronising after damage ([`RecordingReader::open_resync`]:
/// a damaged chunk or record is skipped and every intact later chunk kept), and writes
/// everything readable (schemas, channels, messages with their ids, sequences and times,
/// attachments, metadata) to `out_path` as a finalised, zstd-chunked MCAP with summary and
/// statistics. When something was skipped, a metadata record [`METADATA_RECOVER`] in the output
/// says what: the source file, and per range its bytes, chunks, messages lost and the damage.
pub fn recover(in_path: &Path, out_path: &Path) -> Result<RecoverStats, RecordError> {
    let input = RecordingReader::open_resync(in_path)?;
    let out_err = |source: mcap::McapError| RecordError::Write {
        path: out_path.to_path_buf(),
        source,
    };
    let file = File::create(out_path).map_err(|source| RecordError::Io {
        path: out_path.to_path_buf(),
        action: "creating the recovered file",
        source,
    })?;
    let mut w = McapOut::new(
        BufWriter::with_capacity(1 << 20, file),
        McapOutOptions::of(
            &crate::WriterOptions::default(),
            format!("hitchbench-record {} (recover)", env!("CARGO_PKG_VERSION")),
        ),
    )
    .map_err(out_err)?;
    for (name, metadata) in input.metadata() {
        w.write_metadata(name, metadata).map_err(out_err)?;
    }
    let skipped = input.skipped().to_vec();
    let known_lost: Option<u64> = skipped.iter().map(|s| s.messages_lost).sum();
    if let Some(d) = input.damage() {
        let mut m = BTreeMap::new();
        m.insert("source".to_string(), in_path.display().to_string());
        m.insert("first_damage".to_string(), d.to_string());
        m.insert("skipped_ranges".to_string(), skipped.len().to_string());
        m.insert(
            "messages_lost".to_string(),
            known_lost.map_or("unknown".to_string(), |n| n.to_string()),
        );
        for (i, s) in skipped.iter().enumerate() {
            m.insert(
                format!("skipped.{i}.bytes"),
                format!("{}..{}", s.start, s.end),
            );
            m.insert(format!("skipped.{i}.chunks"), s.chunks.to_string());
            m.insert(
                format!("skipped.{i}.messages_lost"),
                s.messages_lost
                    .map_or("unknown".to_string(), |n| n.to_string()),
            );
            m.insert(format!("skipped.{i}.damage"), s.damage.to_string());
        }
        w.write_metadata(METADATA_RECOVER, &m).map_err(out_err)?;
    }
    for a in input.attachments() {
        w.attach(&Attachment {
            log_time: a.log_time_ns,
            create_time: a.create_time_ns,
            name: a.name.clone(),
            media_type: a.media_type.clone(),
            data: std::borrow::Cow::Borrowed(&a.data),
        })
        .map_err(out_err)?;
    }
    let mut schemas = 0;
    for (id, s) in &input.schemas {
        if *id != 0 {
            w.add_schema_with_id(*id, &s.name, &s.encoding, &s.data)
                .map_err(out_err)?;
            schemas += 1;
        }
    }
    let mut channels = 0;
    for c in input.channels() {
        let schema_id = if input.schemas.contains_key(&c.schema_id) {
            c.schema_id
        } else {
            0
        };
        w.add_channel_with_id(c.id, schema_id, &c.topic, &c.message_encoding, &c.metadata)
            .map_err(out_err)?;
        channels += 1;
    }
    let mut per_topic: BTreeMap<String, u64> = BTreeMap::new();
    let mut write_err = None;
    input.for_each_message(&[], |m| {
        if write_err.is_some() {
            return;
        }
        let res = w.write_message(
            &MessageHeader {
                channel_id: m.channel_id,
                sequence: m.sequence,
                log_time: m.log_time_ns,
                publish_time: m.publish_time_ns,
            },
            &m.data,
        );
        match res {
            Ok(()) => *per_topic.entry(m.topic.to_string()).or_default() += 1,
            Err(e) => write_err = Some(e),
        }
    });
    if let Some(e) = write_err {
        return Err(out_err(e));
    }
    w.finish().map_err(out_err)?;
    w.into_inner()
        .map_err(out_err)?
        .into_inner()
        .map_err(|e| RecordError::Io {
            path: out_path.to_path_buf(),
            action: "writing the recovered file",
            source: e.into_error(),
        })?;
    let bytes_out = std::fs::metadata(out_path)
        .map_err(|source| RecordError::Io {
            path: out_path.to_path_buf(),
            action: "reading the size of the recovered file",
            source,
        })?
        .len();
    Ok(RecoverStats {
        messages: per_topic.values().sum(),
        messages_per_topic: per_topic,
        schemas,
        channels,
        attachments: input.attachments().len(),
        metadata: input.metadata().len(),
        damage: input.damage().cloned(),
        skipped,
        messages_lost: known_lost,
        messages_in_statistics: input.summary_message_count(),
        orphan_messages: input.orphan_messages().values().sum(),
        bytes_in: input.file_len(),
        bytes_out,
        time_range_ns: input.time_range_ns(),
    })
}
