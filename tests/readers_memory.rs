//! Readers stream: on a 20 km recording made by `hitchbench run` (about 220 MB), CSV and
//! candump export, resim, replay --dry-run, inspect, `report` and `run --field-from` each stay under
//! 100 MB peak RSS. The peak is the child's own `ru_maxrss` from `wait4(2)`; what each command
//! printed is counted against the message counts of the file's statistics, read by Python's
//! `mcap` package. One test, so the recording is made once per test binary.

mod replay_common;

use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Instant;

use replay_common::*;

/// The memory target of issue 12, bytes.
const RSS_LIMIT_BYTES: u64 = 100 * 1024 * 1024;

struct Measured {
    ok: bool,
    max_rss_bytes: u64,
    stdout_lines: u64,
    first_line: String,
    stderr: String,
}

/// Runs hitchbench with `args`, counting its stdout lines as they stream (nothing is kept but
/// the first), and returns its peak RSS from wait4's rusage.
fn measured(args: &[&str]) -> Measured {
    let t = Instant::now();
    let err = tempfile::NamedTempFile::new().unwrap();
    let mut child = hitchbench()
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::from(err.reopen().unwrap()))
        .spawn()
        .expect("spawn hitchbench");
    let mut lines = 0u64;
    let mut first_line = String::new();
    let mut out = BufReader::with_capacity(1 << 20, child.stdout.take().unwrap());
    let mut line = Vec::new();
    loop {
        line.clear();
        let n = out.read_until(b'\n', &mut line).unwrap();
        if n == 0 {
            break;
        }
        if lines == 0 {
            first_line = String::from_utf8_lossy(&line).trim_end().to_string();
        }
        lines += 1;
    }
    let pid = child.id() as libc::pid_t;
    let mut status = 0;
    // SAFETY: rusage is plain data, filled in by wait4.
    let mut ru: libc::rusage = unsafe { std::mem::zeroed() };
    // SAFETY: waits for our own child with live out-pointers; `child` is not waited for again.
    let r = unsafe { libc::wait4(pid, &mut status, 0, &mut ru) };
    assert_eq!(r, pid, "wait4: {}", std::io::Error::last_os_error());
    std::mem::forget(child);
    let m = Measured {
        ok: libc::WIFEXITED(status) && libc::WEXITSTATUS(status) == 0,
        // Linux reports ru_maxrss in KiB.
        max_rss_bytes: ru.ru_maxrss as u64 * 1024,
        stdout_lines: lines,
        first_line,
        stderr: std::fs::read_to_string(err.path()).unwrap_or_default(),
    };
    eprintln!(
        "hitchbench {}: peak RSS {:.1} MB, {:.1} s wall, {} stdout lines",
        args.join(" "),
        m.max_rss_bytes as f64 / 1048576.0,
        t.elapsed().as_secs_f64(),
        m.stdout_lines
    );
    assert!(m.ok, "hitchbench {args:?} failed: {}", m.stderr);
    m
}

/// Messages per topic by the file's statistics record (Python `mcap`, summary only).
fn statistics(file: &Path) -> serde_json::Value {
    let script = r#"
import json, sys
from mcap.reader import make_reader
with open(sys.argv[1], "rb") as f:
    s = make_reader(f).get_summary()
    topics = {c.id: c.topic for c in s.channels.values()}
    print(json.dumps({topics[i]: n for i, n in s.statistics.channel_message_counts.items()}))
"#;
    let out = Command::new(python())
        .args(["-c", script])
        .arg(file)
        .output()
        .expect("run python");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

fn assert_under_limit(what: &str, m: &Measured) {
    assert!(
        m.max_rss_bytes < RSS_LIMIT_BYTES,
        "{what}: peak RSS {} bytes, over the {RSS_LIMIT_BYTES}-byte target",
        m.max_rss_bytes
    );
}

#[test]
fn a_20_km_recording_is_read_within_100_mb_by_every_reader() {
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("20km.mcap");
    let r = rec.to_str().unwrap();
    let t = Instant::now();
    // The uniform loam of bench-configs/fields/uniform-loam.toml, 20.5 km long.
    let field = dir.path().join("long-loam.toml");
    let loam = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("bench-configs/fields/uniform-loam.toml"),
    )
    .unwrap();
    std::fs::write(
        &field,
        loam.replace("length_m = 200.0", "length_m = 20500.0"),
    )
    .unwrap();
    run_ok(&[
        "run",
        "--field",
        field.to_str().unwrap(),
        "--distance-m",
        "20000",
        "--out",
        r,
    ]);
    let size = std::fs::metadata(&rec).unwrap().len();
    eprintln!(
        "20 km recording: {size} bytes in {:.1} s",
        t.elapsed().as_secs_f64()
    );
    assert!(size > 100_000_000, "a 20 km recording of {size} bytes");
    let stats = statistics(&rec);
    let count = |topic: &str| stats[topic].as_u64().unwrap_or(0);
    let plant_states = count("/plant/state");
    let frames = count("/can/rx") + count("/can/tx");
    assert!(plant_states > 100_000 && frames > 100_000, "{stats}");

    let csv = measured(&["export", r, "--format", "csv"]);
    assert_under_limit("export --format csv", &csv);
    assert_eq!(
        csv.stdout_lines,
        plant_states + 1,
        "a header and a row per state"
    );
    assert!(
        csv.first_line.starts_with("log_time_s,") && csv.first_line.contains("draft_n"),
        "{}",
        csv.first_line
    );

    let candump = measured(&["export", r, "--format", "candump"]);
    assert_under_limit("export --format candump", &candump);
    assert_eq!(candump.stdout_lines, frames);

    let resim = measured(&["resim", r, "--json"]);
    assert_under_limit("resim", &resim);
    let v: serde_json::Value = serde_json::from_str(&resim.first_line).unwrap();
    assert_eq!(v["steps"].as_u64(), Some(plant_states), "{v}");
    assert_eq!(v["bit_identical"], true, "{v}");

    let replay = measured(&["replay", r, "--dry-run", "--iface", "vcan0"]);
    assert_under_limit("replay --dry-run", &replay);
    assert_eq!(replay.stdout_lines, frames);

    let inspect = measured(&["inspect", r]);
    assert_under_limit("inspect", &inspect);

    let html = dir.path().join("20km.html");
    let report = measured(&["report", r, "--out", html.to_str().unwrap()]);
    assert_under_limit("report", &report);
    assert!(report.ok, "report: {}", report.stderr);
    let html_size = std::fs::metadata(&html).unwrap().len();
    eprintln!("report of the 20 km recording: {html_size} bytes");
    assert!(
        html_size < 5 * 1024 * 1024,
        "a {html_size}-byte report: decimated to pixel columns, it does not grow with the distance"
    );

    let again = dir.path().join("again.mcap");
    let field_from = measured(&[
        "run",
        "--field-from",
        r,
        "--distance-m",
        "50",
        "--out",
        again.to_str().unwrap(),
    ]);
    assert_under_limit("run --field-from", &field_from);
}
