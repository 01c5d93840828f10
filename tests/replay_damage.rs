//! Truncated and corrupted recordings: `inspect`, `export` and `replay` fail with an error that
//! says what is wrong and where (file, byte offset, expected), and `--partial` uses exactly the
//! frames before the damage.

mod replay_common;

use std::path::Path;

use replay_common::*;

/// Writes 200 frames in chunks of 20 and returns (path, frames, file bytes).
fn recording(dir: &Path) -> (std::path::PathBuf, Vec<Written>, Vec<u8>) {
    let rec = dir.join("rec.mcap");
    let frames = sample_frames(200, 5);
    write_recording(&rec, &frames, 20);
    let bytes = std::fs::read(&rec).unwrap();
    (rec, frames, bytes)
}

fn exported_frames(args: &[&str]) -> Vec<String> {
    run_ok(args)
        .lines()
        .map(|l| l.split_whitespace().nth(2).unwrap().to_owned())
        .collect()
}

fn assert_damage_error(out: &std::process::Output, file: &Path) -> u64 {
    assert!(!out.status.success(), "a damaged file must not be accepted");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains(&file.display().to_string()),
        "names the file: {err}"
    );
    assert!(err.contains("truncated or corrupt"), "{err}");
    assert!(err.contains("--partial"), "suggests --partial: {err}");
    assert!(err.contains("expected"), "says what was expected: {err}");
    let at = err.split("at byte ").nth(1).expect("names the byte offset");
    at.split(|c: char| !c.is_ascii_digit())
        .next()
        .unwrap()
        .parse()
        .unwrap()
}

#[test]
fn truncated_recording_is_refused_then_partially_used() {
    let dir = tempfile::tempdir().unwrap();
    let (_, frames, bytes) = recording(dir.path());
    let cut = bytes.len() * 55 / 100;
    let trunc = dir.path().join("truncated.mcap");
    std::fs::write(&trunc, &bytes[..cut]).unwrap();
    let t = trunc.to_str().unwrap();

    for args in [
        vec!["inspect", t],
        vec!["export", t, "--format", "candump"],
        vec!["replay", t, "--dry-run"],
    ] {
        let offset = assert_damage_error(&run(&args), &trunc);
        assert!(offset <= cut as u64, "offset {offset} beyond the end {cut}");
    }

    let got = exported_frames(&["export", t, "--format", "candump", "--partial"]);
    // The readable part is a proper, non-empty prefix of the recorded frames, whole chunks of 20.
    assert!(
        !got.is_empty() && got.len() < frames.len(),
        "{} frames",
        got.len()
    );
    assert_eq!(got.len() % 20, 0, "whole chunks only: {}", got.len());
    let want: Vec<String> = frames[..got.len()].iter().map(candump_frame).collect();
    assert_eq!(got, want);

    // --partial replay schedules exactly those frames.
    let plan: Vec<String> = run_ok(&["replay", t, "--dry-run", "--partial"])
        .lines()
        .map(|l| l.split_whitespace().nth(3).unwrap().to_owned())
        .collect();
    assert_eq!(plan, want);

    let v: serde_json::Value =
        serde_json::from_str(&run_ok(&["inspect", t, "--partial", "--json"])).unwrap();
    assert_eq!(v["complete"], false);
    let off = v["damage"]["offset"].as_u64().unwrap();
    assert!(off > 0 && off <= cut as u64, "{v}");
}

#[test]
fn corrupted_chunk_is_refused_then_used_up_to_the_damage() {
    let dir = tempfile::tempdir().unwrap();
    let (_, frames, mut bytes) = recording(dir.path());
    // Flip bytes in the middle of the file: inside a compressed chunk, whose CRC then fails.
    let mid = bytes.len() / 2;
    for b in &mut bytes[mid..mid + 8] {
        *b ^= 0x5A;
    }
    let bad = dir.path().join("corrupt.mcap");
    std::fs::write(&bad, &bytes).unwrap();
    let p = bad.to_str().unwrap();
    let offset = assert_damage_error(&run(&["export", p, "--format", "candump"]), &bad);
    assert!(offset <= mid as u64, "damage at {offset}, flipped at {mid}");

    let got = exported_frames(&["export", p, "--format", "candump", "--partial"]);
    assert!(
        !got.is_empty() && got.len() < frames.len(),
        "{} frames",
        got.len()
    );
    let want: Vec<String> = frames[..got.len()].iter().map(candump_frame).collect();
    assert_eq!(
        got, want,
        "--partial must give the frames before the damage, unchanged"
    );
}

#[test]
fn not_an_mcap_file_says_so() {
    let dir = tempfile::tempdir().unwrap();
    let f = dir.path().join("notes.mcap");
    std::fs::write(&f, b"hello, this is text\n").unwrap();
    let out = run(&["inspect", f.to_str().unwrap()]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("not an MCAP file") && err.contains("at byte 0"),
        "{err}"
    );
    let missing = run(&["inspect", dir.path().join("nope.mcap").to_str().unwrap()]);
    assert!(!missing.status.success());
    assert!(String::from_utf8_lossy(&missing.stderr).contains("nope.mcap"));
}

#[test]
fn recording_paths_that_are_not_regular_files_are_refused_by_name() {
    let dir = tempfile::tempdir().unwrap();
    let fifo = dir.path().join("pipe.mcap");
    let c = std::ffi::CString::new(fifo.to_str().unwrap()).unwrap();
    // SAFETY: mkfifo with a live NUL-terminated path.
    assert_eq!(unsafe { libc::mkfifo(c.as_ptr(), 0o600) }, 0);
    let sub = dir.path().join("a-directory.mcap");
    std::fs::create_dir(&sub).unwrap();
    let cases = [
        (Path::new("/dev/zero").to_path_buf(), "a character device"),
        (fifo, "a FIFO"),
        (sub, "a directory"),
    ];
    for (path, kind) in cases {
        let p = path.to_str().unwrap();
        for args in [
            vec!["inspect", p],
            vec!["export", p, "--format", "csv", "--partial"],
            vec!["resim", p],
            vec!["replay", p, "--dry-run"],
            vec!["run", "--field-from", p, "--distance-m", "1"],
        ] {
            // A reader that opened a FIFO would block here forever: give it 30 s.
            let mut child = hitchbench()
                .args(&args)
                .stdout(std::process::Stdio::null())
                .stderr(std::process::Stdio::piped())
                .spawn()
                .unwrap();
            let t = std::time::Instant::now();
            let status = loop {
                if let Some(s) = child.try_wait().unwrap() {
                    break s;
                }
                if t.elapsed() > std::time::Duration::from_secs(30) {
                    child.kill().ok();
                    panic!("hitchbench {args:?} did not return within 30 s");
                }
                std::thread::sleep(std::time::Duration::from_millis(20));
            };
            let mut err = String::new();
            std::io::Read::read_to_string(&mut child.stderr.take().unwrap(), &mut err).unwrap();
            assert!(!status.success(), "{args:?} accepted {p}");
            assert!(err.contains(p), "{args:?}: names the path: {err}");
            assert!(err.contains(kind), "{args:?}: says it is {kind}: {err}");
            assert!(err.contains("not a regular file"), "{args:?}: {err}");
            assert!(!err.contains("panicked"), "{err}");
        }
    }
}
