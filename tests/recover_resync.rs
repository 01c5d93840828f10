//! `hitchbench recover` resynchronises after damage: one flipped byte inside the compressed
//! data of a middle chunk loses that chunk and nothing else. The chunks and their messages are
//! found and counted by Python's `mcap` package on the intact file; the recovered file is read
//! back with it too.

mod replay_common;

use std::collections::BTreeSet;
use std::path::Path;
use std::process::Command;

use replay_common::*;

fn py(what: &str, file: &Path) -> serde_json::Value {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/py/chunk_messages.py");
    let out = Command::new(python())
        .arg(&script)
        .arg(what)
        .arg(file)
        .output()
        .expect("run python");
    assert!(
        out.status.success(),
        "python mcap failed on {}: {}",
        file.display(),
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("JSON from chunk_messages.py")
}

type Key = (u64, u64, u64);

fn keys(v: &serde_json::Value) -> Vec<Key> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|m| {
            (
                m[0].as_u64().unwrap(),
                m[1].as_u64().unwrap(),
                m[2].as_u64().unwrap(),
            )
        })
        .collect()
}

#[test]
fn recover_skips_a_damaged_middle_chunk_and_keeps_every_later_chunk() {
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("rec.mcap");
    write_recording(&rec, &sample_frames(400, 5), 40);
    let chunks = py("chunks", &rec);
    let chunks = chunks.as_array().unwrap();
    assert!(chunks.len() >= 10, "{} chunks", chunks.len());
    let k = 3;
    let (start, len) = (
        chunks[k]["offset"].as_u64().unwrap(),
        chunks[k]["length"].as_u64().unwrap(),
    );
    let lost: BTreeSet<Key> = keys(&chunks[k]["messages"]).into_iter().collect();
    let kept_expected: BTreeSet<Key> = chunks
        .iter()
        .enumerate()
        .filter(|(i, _)| *i != k)
        .flat_map(|(_, c)| keys(&c["messages"]))
        .collect();
    assert!(!lost.is_empty());

    // One byte inside chunk k's compressed records (its last 20 bytes are zstd data).
    let mut bytes = std::fs::read(&rec).unwrap();
    bytes[(start + len - 20) as usize] ^= 0x55;
    let damaged = dir.path().join("damaged.mcap");
    std::fs::write(&damaged, &bytes).unwrap();
    let fixed = dir.path().join("fixed.mcap");
    let out = run(&[
        "recover",
        damaged.to_str().unwrap(),
        fixed.to_str().unwrap(),
    ]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "recover failed: {stderr}");
    // The report names the skipped chunk: its byte range and the messages it held.
    // From the damaged chunk to the next chunk (the damaged chunk's message indexes go too).
    let next = chunks[k + 1]["offset"].as_u64().unwrap();
    assert!(next >= start + len);
    let range = format!("skipped bytes {start}..{next}");
    assert!(stderr.contains(&range), "no '{range}' in: {stderr}");
    assert!(
        stderr.contains(&format!("{} messages lost", lost.len())),
        "{stderr}"
    );

    let got = py("messages", &fixed);
    let recovered: BTreeSet<Key> = keys(&got["messages"]).into_iter().collect();
    assert_eq!(
        recovered.len(),
        keys(&got["messages"]).len(),
        "no message twice"
    );
    let missing: Vec<&Key> = kept_expected.difference(&recovered).collect();
    assert!(
        missing.is_empty(),
        "{} messages of intact chunks lost, e.g. {:?}",
        missing.len(),
        missing.first()
    );
    assert!(
        recovered.is_disjoint(&lost),
        "damaged chunk's messages came back"
    );
    assert_eq!(recovered, kept_expected);
    // ... and the recovered file says so in its metadata.
    let md = &got["metadata"]["hitchbench.recover"];
    assert_eq!(md["skipped.0.bytes"], format!("{start}..{next}"), "{md}");
    assert_eq!(
        md["skipped.0.messages_lost"],
        lost.len().to_string(),
        "{md}"
    );
    assert_eq!(md["skipped_ranges"], "1", "{md}");
}

#[test]
fn recover_resynchronises_after_garbage_over_a_chunk_header() {
    // Overwrite chunk k's header (opcode and length) with garbage: the top-level walk cannot
    // step over it, so recover scans for the next record that reads.
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("rec.mcap");
    write_recording(&rec, &sample_frames(400, 5), 40);
    let chunks = py("chunks", &rec);
    let chunks = chunks.as_array().unwrap();
    let k = 5;
    let start = chunks[k]["offset"].as_u64().unwrap() as usize;
    let kept_expected: BTreeSet<Key> = chunks
        .iter()
        .enumerate()
        .filter(|(i, _)| *i != k)
        .flat_map(|(_, c)| keys(&c["messages"]))
        .collect();
    let mut bytes = std::fs::read(&rec).unwrap();
    for b in &mut bytes[start..start + 9] {
        *b = 0x42;
    }
    let damaged = dir.path().join("damaged.mcap");
    std::fs::write(&damaged, &bytes).unwrap();
    let fixed = dir.path().join("fixed.mcap");
    let out = run(&[
        "recover",
        damaged.to_str().unwrap(),
        fixed.to_str().unwrap(),
    ]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "recover failed: {stderr}");
    assert!(
        stderr.contains(&format!("skipped bytes {start}..")),
        "{stderr}"
    );
    let got = py("messages", &fixed);
    let recovered: BTreeSet<Key> = keys(&got["messages"]).into_iter().collect();
    assert_eq!(recovered, kept_expected);
}
