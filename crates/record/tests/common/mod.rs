//! Shared helpers of the integration tests: the Python peers, a sample recording.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::Command;

use hitchbench_record::{
    CanDirection, CanFrameRecord, EventKind, LoopTiming, Recorder, RecorderOptions, RecordingStats,
    RunEvent, RunInfo, SignalSpec,
};
use serde::Serialize;
use serde_json::json;

/// The workspace root (two levels above this crate).
pub fn workspace_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// The Python interpreter of the test venv: `HITCHBENCH_PYTHON`, else `<workspace>/.venv`.
/// Panics with the fix when it is missing: these tests never skip.
pub fn python() -> PathBuf {
    let p = std::env::var_os("HITCHBENCH_PYTHON")
        .map(PathBuf::from)
        .unwrap_or_else(|| workspace_root().join(".venv/bin/python"));
    assert!(
        p.exists(),
        "Python test venv not found at {}: run `bash tests/setup.sh` in the workspace root \
         (or set HITCHBENCH_PYTHON to a Python with the packages of tests/requirements.txt)",
        p.display()
    );
    p
}

/// Runs `check_recording.py MODE FILE` and parses its JSON output.
pub fn py_check(mode: &str, file: &Path) -> serde_json::Value {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/py/check_recording.py");
    let out = Command::new(python())
        .arg(&script)
        .arg(mode)
        .arg(file)
        .output()
        .expect("running the Python check");
    assert!(
        out.status.success(),
        "check_recording.py {mode} failed (missing packages? run `bash tests/setup.sh` or \
         `.venv/bin/pip install -r tests/requirements.txt`):\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("JSON from check_recording.py")
}

/// `pymcap-cli` next to the venv's python, if installed.
pub fn pymcap_cli() -> Option<PathBuf> {
    let p = python().parent()?.join("pymcap-cli");
    p.exists().then_some(p)
}

/// A plant-state-like payload with its schema.
#[derive(Debug, Clone, Serialize)]
pub struct PlantState {
    pub distance_m: f64,
    pub depth_m: f64,
    pub draft_n: f64,
    pub slip: f64,
}

pub fn plant_schema() -> serde_json::Value {
    json!({
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": "test.PlantState",
        "type": "object",
        "properties": {
            "distance_m": {"type": "number"},
            "depth_m": {"type": "number"},
            "draft_n": {"type": "number"},
            "slip": {"type": "number"}
        },
        "required": ["distance_m", "depth_m", "draft_n", "slip"],
        "additionalProperties": false
    })
}

pub fn run_info() -> RunInfo {
    let mut info = RunInfo {
        version: "0.1.0".into(),
        git_revision: "abc1234".into(),
        interface: "vcan0".into(),
        clock_mode: "lockstep".into(),
        config_name: "test".into(),
        config_toml: Some("[plant]\nmass_kg = 4500.0\n".into()),
        ..RunInfo::default()
    };
    info.add_field_file("fields/dry.toml", b"abc");
    info.extra.insert("operator".into(), "ci".into());
    info
}

/// The frame number `i` of the sample: extended id 0x0CFE48F0, counter in bytes 0..4.
pub fn sample_frame(i: u32) -> CanFrameRecord {
    let c = i.to_le_bytes();
    CanFrameRecord::new(
        0x0CFE_48F0,
        true,
        &[c[0], c[1], c[2], c[3], 0xAA, 0x55, 0, 0xFF],
    )
    .unwrap()
}

pub struct SampleCounts {
    pub rx: u64,
    pub tx: u64,
    pub plant: u64,
    pub decoded: u64,
    pub events: u64,
    pub timing: u64,
}

/// Records a sample run of `steps` 10 ms steps to `path`: per step one rx and one tx frame, a
/// plant state, decoded signals; events at start and stop, timing every 100 steps.
pub fn record_sample(path: &Path, steps: u32) -> (RecordingStats, SampleCounts) {
    record_sample_with(path, steps, &RecorderOptions::default())
}

/// [`record_sample`] with recorder options `opts`.
pub fn record_sample_with(
    path: &Path,
    steps: u32,
    opts: &RecorderOptions,
) -> (RecordingStats, SampleCounts) {
    let rec = Recorder::create(path, opts, &run_info()).unwrap();
    let iface = rec.add_can_interface("vcan0").unwrap();
    let plant = rec
        .add_json_channel("/plant/state", "test.PlantState", plant_schema())
        .unwrap();
    let dec = rec
        .add_decoded_channel(
            "HitchStatus",
            &[
                SignalSpec::new("position_m", "m"),
                SignalSpec::new("draft_n", "N"),
            ],
        )
        .unwrap();
    let mut c = SampleCounts {
        rx: 0,
        tx: 0,
        plant: 0,
        decoded: 0,
        events: 0,
        timing: 0,
    };
    assert!(rec.record_blocking(hitchbench_record::Record::Event {
        log_time_ns: 0,
        event: RunEvent::new(EventKind::Start, "sample"),
    }));
    c.events += 1;
    for i in 0..steps {
        let t = u64::from(i) * 10_000_000;
        let kt = 1_765_553_400_000_000_000 + t;
        assert!(rec.record_blocking(hitchbench_record::Record::Can {
            direction: CanDirection::Rx,
            interface: iface,
            log_time_ns: t,
            frame: sample_frame(i).with_kernel_timestamp_ns(kt),
        }));
        assert!(rec.record_blocking(hitchbench_record::Record::Can {
            direction: CanDirection::Tx,
            interface: iface,
            log_time_ns: t + 1,
            frame: sample_frame(i),
        }));
        let state = PlantState {
            distance_m: f64::from(i) * 0.02,
            depth_m: 0.2,
            draft_n: 20_000.0 + f64::from(i),
            slip: 0.1,
        };
        let payload = serde_json::to_vec(&state).unwrap();
        assert!(rec.record_blocking(hitchbench_record::Record::Json {
            channel: plant,
            log_time_ns: t,
            payload,
        }));
        assert!(rec.record_blocking(hitchbench_record::Record::Decoded {
            channel: dec,
            log_time_ns: t,
            values: vec![0.3, 20_000.0 + f64::from(i)],
        }));
        c.rx += 1;
        c.tx += 1;
        c.plant += 1;
        c.decoded += 1;
        if i % 100 == 99 {
            assert!(rec.record_blocking(hitchbench_record::Record::Timing {
                log_time_ns: t,
                timing: LoopTiming {
                    cycle_count: u64::from(i) + 1,
                    overrun_count: 0,
                    period_s: 0.01,
                    window_s: 1.0,
                    lateness_p50_s: 1e-5,
                    lateness_p99_s: 5e-5,
                    lateness_max_s: 1e-4,
                },
            }));
            c.timing += 1;
        }
    }
    assert!(rec.record_blocking(hitchbench_record::Record::Event {
        log_time_ns: u64::from(steps) * 10_000_000,
        event: RunEvent::new(EventKind::Stop, "distance reached"),
    }));
    c.events += 1;
    let stats = rec.finish().unwrap();
    (stats, c)
}
