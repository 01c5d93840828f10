//! A recording process killed with SIGKILL: what survives, and `recover`.
//!
//! The test binary re-executes itself as the child (selected by an environment variable), so
//! the child is a real process that gets a real SIGKILL.

mod common;

use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use common::*;
use hitchbench_record::{
    CanDirection, EventKind, ReadMode, RecordError, Recorder, RecorderOptions, RecordingReader,
    RunEvent, recover,
};

const CHILD_ENV: &str = "HITCHBENCH_RECORD_KILL_CHILD";
/// Set (to anything) for a child recording inline.
const INLINE_ENV: &str = "HITCHBENCH_RECORD_KILL_INLINE";

fn unix_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .unwrap()
        .as_nanos() as u64
}

/// The child: records a frame every millisecond and a plant state every 10 ms, with the wall
/// clock as log time, until it is killed (or 60 s pass).
fn child(path: &str) {
    let opts = RecorderOptions {
        inline: std::env::var_os(INLINE_ENV).is_some(),
        ..RecorderOptions::default()
    };
    let rec = Recorder::create(std::path::Path::new(path), &opts, &run_info()).unwrap();
    let iface = rec.add_can_interface("vcan0").unwrap();
    let plant = rec
        .add_json_channel("/plant/state", "test.PlantState", plant_schema())
        .unwrap();
    rec.try_record_event(unix_ns(), RunEvent::new(EventKind::Start, "kill test"));
    println!("READY");
    for i in 0..60_000u32 {
        let t = unix_ns();
        rec.try_record_can(CanDirection::Rx, iface, t, sample_frame(i));
        if i % 10 == 0 {
            let s = PlantState {
                distance_m: f64::from(i) * 1e-3,
                depth_m: 0.2,
                draft_n: 2e4,
                slip: 0.1,
            };
            rec.try_record_serialize(plant, t, &s).unwrap();
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    rec.finish().unwrap();
}

#[test]
fn sigkill_mid_run_loses_at_most_one_second_and_recover_rebuilds_the_file() {
    kill_and_check(
        "sigkill_mid_run_loses_at_most_one_second_and_recover_rebuilds_the_file",
        false,
    );
}

/// The same for a recorder that writes on the recording thread (a battery's runs).
#[test]
fn sigkill_of_an_inline_recorder_loses_at_most_one_second_and_recover_rebuilds_the_file() {
    kill_and_check(
        "sigkill_of_an_inline_recorder_loses_at_most_one_second_and_recover_rebuilds_the_file",
        true,
    );
}

/// Runs the child (this test binary re-executed as `test_name`), kills it and checks what
/// survives.
fn kill_and_check(test_name: &str, inline: bool) {
    if let Ok(path) = std::env::var(CHILD_ENV) {
        child(&path);
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("killed.mcap");
    let mut cmd = Command::new(std::env::current_exe().unwrap());
    cmd.args([test_name, "--exact", "--nocapture", "--test-threads=1"])
        .env(CHILD_ENV, &path);
    if inline {
        cmd.env(INLINE_ENV, "1");
    }
    let mut proc = cmd
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .unwrap();
    let mut lines = BufReader::new(proc.stdout.take().unwrap()).lines();
    loop {
        let line = lines.next().expect("child exited before READY").unwrap();
        if line.contains("READY") {
            break;
        }
    }
    std::thread::sleep(Duration::from_millis(2600));
    let kill_ns = unix_ns();
    proc.kill().unwrap(); // SIGKILL on Unix
    let status = proc.wait().unwrap();
    assert!(!status.success());

    // A killed recorder leaves `<path>.partial` (renamed to `<path>` only when finalised).
    assert!(!path.exists(), "{} exists after SIGKILL", path.display());
    let path = hitchbench_files::partial_path(&path);

    // The strict reader refuses the file, naming it.
    let err = RecordingReader::open(&path).unwrap_err();
    assert!(matches!(err, RecordError::Damaged { .. }), "{err}");
    assert!(err.to_string().contains("killed.mcap"), "{err}");

    // The tolerant reader gets everything up to the last chunk end, which is less than 1 s old.
    let r = RecordingReader::open_with(&path, ReadMode::Tolerant).unwrap();
    let damage = r.damage().expect("a killed file is damaged");
    assert!(damage.offset <= r.file_len());
    let frames = r.can_frames(&[CanDirection::Rx]).unwrap();
    assert!(frames.len() > 500, "only {} frames survived", frames.len());
    let last_ns = frames.last().unwrap().log_time_ns;
    let lost_s = (kill_ns - last_ns) as f64 * 1e-9;
    eprintln!(
        "killed file: {} frames, lost {lost_s:.3} s, damage {damage}",
        frames.len()
    );
    assert!(lost_s <= 1.0, "the kill lost {lost_s:.3} s of frames");
    // Nothing before that is missing: the frame counters run 0, 1, 2, ... without a gap.
    for (k, f) in frames.iter().enumerate() {
        assert_eq!(f.frame, sample_frame(k as u32), "frame {k}");
    }
    assert_eq!(r.message_count("/run/events"), 1);
    assert!(
        r.config_toml().is_some(),
        "the configuration survives a kill"
    );

    // Python's NonSeekingReader reads the same messages and stops at the damage.
    let py = py_check("nonseeking", &path);
    assert_eq!(py["messages_per_topic"]["/can/rx"], frames.len() as u64);
    assert_eq!(
        py["messages_per_topic"]["/plant/state"],
        r.message_count("/plant/state")
    );
    assert_eq!(py["invalid_count"], 0, "{}", py["invalid"]);

    // recover: a finalised file that the strict reader and Python read in full.
    let out = dir.path().join("recovered.mcap");
    let st = recover(&path, &out).unwrap();
    assert_eq!(st.messages, r.total_messages());
    assert_eq!(st.damage.as_ref(), Some(damage));
    let fixed = RecordingReader::open(&out).unwrap();
    assert_eq!(fixed.total_messages(), r.total_messages());
    assert_eq!(fixed.messages_in_file_order(), r.messages_in_file_order());
    assert_eq!(fixed.config_toml(), r.config_toml());
    // The input's metadata, plus the record saying what recover skipped (the unfinished end).
    let copied: Vec<_> = fixed
        .metadata()
        .iter()
        .filter(|(n, _)| n != hitchbench_record::METADATA_RECOVER)
        .cloned()
        .collect();
    assert_eq!(copied, r.metadata());
    let rec_md = fixed
        .metadata_named(hitchbench_record::METADATA_RECOVER)
        .expect("recover reports what it skipped");
    if damage.offset < r.file_len() {
        assert_eq!(
            rec_md["skipped.0.bytes"],
            format!("{}..{}", damage.offset, r.file_len())
        );
    } else {
        // Killed between two records: the file just ends, nothing to skip.
        assert_eq!(rec_md["skipped_ranges"], "0");
        assert!(!rec_md.contains_key("skipped.0.bytes"));
    }
    let pyf = py_check("full", &out);
    assert_eq!(
        pyf["messages_per_topic"],
        pyf["statistics"]["channel_message_counts"]
    );
    assert_eq!(pyf["messages_per_topic"]["/can/rx"], frames.len() as u64);
    assert_eq!(pyf["invalid_count"], 0);
    if let Some(cli) = pymcap_cli() {
        let ok = Command::new(&cli).arg("doctor").arg(&out).output().unwrap();
        assert!(
            ok.status.success(),
            "doctor refused the recovered file: {}",
            String::from_utf8_lossy(&ok.stdout)
        );
        let bad = Command::new(&cli)
            .arg("doctor")
            .arg(&path)
            .output()
            .unwrap();
        assert!(
            !bad.status.success(),
            "doctor should refuse the killed file"
        );
    }
}
