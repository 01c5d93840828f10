//! Truncated and corrupted files: what the readers say, and what `recover` keeps.
//!
//! The expected offsets come from the mcap crate's own summary (chunk indexes) of the intact
//! file, not from our reader.

mod common;

use std::io::Cursor;
use std::path::Path;

use common::*;
use hitchbench_record::{
    CanDirection, ReadMode, RecordError, RecordingReader, RecordingWriter, WriterOptions, recover,
};

const PER_CHUNK: u32 = 100;
const CHUNKS: u32 = 8;

/// A file of `CHUNKS` chunks of exactly `PER_CHUNK` frames each, and its chunk offsets.
fn chunked_file() -> (Vec<u8>, Vec<(u64, u64)>) {
    let opts = WriterOptions {
        chunk_size_bytes: 1 << 30,
        ..WriterOptions::default()
    };
    let mut w = RecordingWriter::new(
        Cursor::new(Vec::new()),
        Path::new("x.mcap"),
        &opts,
        &run_info(),
    )
    .unwrap();
    let iface = w.add_can_interface("vcan0");
    for i in 0..PER_CHUNK * CHUNKS {
        w.write_can(
            CanDirection::Rx,
            iface,
            u64::from(i) * 1000,
            &sample_frame(i),
        )
        .unwrap();
        if i % PER_CHUNK == PER_CHUNK - 1 {
            w.flush().unwrap();
        }
    }
    let bytes = w.finish(0).unwrap().0.into_inner();
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    let mut chunks: Vec<(u64, u64)> = summary
        .chunk_indexes
        .iter()
        .map(|c| (c.chunk_start_offset, c.chunk_length))
        .collect();
    chunks.sort();
    // The channel records go into the first chunk with the first messages.
    assert_eq!(chunks.len(), CHUNKS as usize);
    (bytes, chunks)
}

fn damaged_offset(e: &RecordError) -> u64 {
    match e {
        RecordError::Damaged { offset, .. } => *offset,
        other => panic!("expected Damaged, got {other}"),
    }
}

#[test]
fn truncation_inside_a_chunk_is_located_at_that_chunk() {
    let (bytes, chunks) = chunked_file();
    let dir = tempfile::tempdir().unwrap();
    for k in [0usize, 3, 7] {
        let (start, len) = chunks[k];
        let cut = (start + len / 2) as usize;
        let path = dir.path().join(format!("cut{k}.mcap"));
        std::fs::write(&path, &bytes[..cut]).unwrap();
        let err = RecordingReader::open(&path).unwrap_err();
        let text = err.to_string();
        assert!(text.contains(&format!("cut{k}.mcap")), "{text}");
        assert!(text.contains("truncated"), "{text}");
        assert_eq!(damaged_offset(&err), start, "{text}");
        let r = RecordingReader::open_tolerant(&path).unwrap();
        assert_eq!(
            r.message_count("/can/rx"),
            u64::from(PER_CHUNK) * k as u64,
            "cut in chunk {k}"
        );
        assert_eq!(r.damage().unwrap().offset, start);
        assert!(r.config_toml().is_some());
    }
}

#[test]
fn truncation_after_the_data_loses_only_the_summary() {
    let (bytes, chunks) = chunked_file();
    let (start, len) = *chunks.last().unwrap();
    // Cut right after the last chunk and its message index: the data is all there.
    let summary_start = mcap::read::footer(&bytes).unwrap().summary_start as usize;
    assert!(summary_start as u64 > start + len);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("nosummary.mcap");
    std::fs::write(&path, &bytes[..summary_start - 1]).unwrap();
    let err = RecordingReader::open(&path).unwrap_err();
    assert!(err.to_string().contains("nosummary.mcap"), "{err}");
    let r = RecordingReader::open_tolerant(&path).unwrap();
    assert_eq!(r.message_count("/can/rx"), u64::from(PER_CHUNK * CHUNKS));
    let out = path.with_file_name("fixed.mcap");
    let st = recover(&path, &out).unwrap();
    assert_eq!(st.messages, u64::from(PER_CHUNK * CHUNKS));
    assert_eq!(
        RecordingReader::open(&out)
            .unwrap()
            .message_count("/can/rx"),
        u64::from(PER_CHUNK * CHUNKS)
    );
}

#[test]
fn a_corrupted_chunk_is_named_and_the_chunks_before_it_survive() {
    let (mut bytes, chunks) = chunked_file();
    let k = 4usize;
    let (start, len) = chunks[k];
    let at = (start + len - 20) as usize; // inside the compressed records of chunk k
    bytes[at] ^= 0xFF;
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("flipped.mcap");
    std::fs::write(&path, &bytes).unwrap();
    let err = RecordingReader::open(&path).unwrap_err();
    let text = err.to_string();
    assert_eq!(damaged_offset(&err), start, "{text}");
    assert!(text.contains("chunk"), "{text}");
    let r = RecordingReader::open_tolerant(&path).unwrap();
    assert_eq!(r.message_count("/can/rx"), u64::from(PER_CHUNK) * k as u64);
    let frames = r.can_frames(&[CanDirection::Rx]).unwrap();
    for (i, f) in frames.iter().enumerate() {
        assert_eq!(f.frame, sample_frame(i as u32));
    }
    // recover skips the damaged chunk and keeps every other one (it resynchronises).
    let out = dir.path().join("flipped-recovered.mcap");
    let st = recover(&path, &out).unwrap();
    let kept = u64::from(PER_CHUNK) * u64::from(CHUNKS - 1);
    assert_eq!(st.messages, kept);
    assert_eq!(st.damage.as_ref().unwrap().offset, start);
    assert_eq!(st.skipped.len(), 1, "{:?}", st.skipped);
    // From the damaged chunk to the next one (its message indexes go with it).
    assert_eq!(
        (st.skipped[0].start, st.skipped[0].end),
        (start, chunks[k + 1].0)
    );
    assert_eq!(st.skipped[0].chunks, 1);
    assert_eq!(st.skipped[0].messages_lost, Some(u64::from(PER_CHUNK)));
    assert_eq!(st.messages_lost, Some(u64::from(PER_CHUNK)));
    let fixed = RecordingReader::open(&out).unwrap();
    let frames = fixed.can_frames(&[CanDirection::Rx]).unwrap();
    let want: Vec<u32> = (0..PER_CHUNK * CHUNKS)
        .filter(|i| i / PER_CHUNK != k as u32)
        .collect();
    assert_eq!(frames.len(), want.len());
    for (f, i) in frames.iter().zip(want) {
        assert_eq!(f.frame, sample_frame(i));
    }
    let py = py_check("full", &out);
    assert_eq!(py["messages_per_topic"]["/can/rx"], kept);
    assert_eq!(
        py["messages_per_topic"],
        py["statistics"]["channel_message_counts"]
    );
}

#[test]
fn garbage_in_place_of_a_record_header_is_located() {
    let (mut bytes, chunks) = chunked_file();
    let (start, _) = chunks[2];
    bytes[start as usize] = 0x42; // not an opcode
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("opcode.mcap");
    std::fs::write(&path, &bytes).unwrap();
    let e = RecordingReader::open(&path).unwrap_err();
    assert_eq!(damaged_offset(&e), start, "{e}");
    assert!(e.to_string().contains("opcode"), "{e}");
    // MCAP readers skip records of unknown opcode, so the other chunks stay readable; the
    // damage is still reported.
    let r = RecordingReader::open_tolerant(&path).unwrap();
    assert_eq!(
        r.message_count("/can/rx"),
        u64::from(PER_CHUNK) * (CHUNKS - 1) as u64
    );
    let d = r.damage().unwrap();
    assert_eq!(d.offset, start, "{d}");
}

#[test]
fn not_an_mcap_and_missing_files_say_so() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("notes.txt");
    std::fs::write(&p, b"hello, this is not a recording").unwrap();
    for mode in [ReadMode::Strict, ReadMode::Tolerant] {
        let e = RecordingReader::open_with(&p, mode).unwrap_err();
        assert_eq!(damaged_offset(&e), 0);
        assert!(e.to_string().contains("not an MCAP file"), "{e}");
        assert!(e.to_string().contains("notes.txt"), "{e}");
    }
    let empty = dir.path().join("empty.mcap");
    std::fs::write(&empty, b"").unwrap();
    let e = RecordingReader::open_tolerant(&empty).unwrap_err();
    assert!(e.to_string().contains("empty"), "{e}");
    let missing = dir.path().join("missing.mcap");
    let e = RecordingReader::open(&missing).unwrap_err();
    assert!(matches!(e, RecordError::Io { .. }));
    assert!(e.to_string().contains("missing.mcap"), "{e}");
    let e = recover(&missing, &dir.path().join("out.mcap")).unwrap_err();
    assert!(e.to_string().contains("missing.mcap"), "{e}");
}
