//! End to end (issue 12, classes 4 and 6): the built binary refuses a signal map with a
//! misspelt bench signal at load, naming the file and line and listing the valid names, and a
//! default in-process run counts no invalid frames (`--json`).

use std::path::Path;
use std::process::Command;

fn hitchbench() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_hitchbench"));
    c.current_dir(std::env::temp_dir());
    c
}

/// The shipped map with `name = "draft_n"` misspelt as `draft_newtons`; returns the map path
/// and the 1-based line of the misspelt name (found in the text, not assumed).
fn misspelt_map(dir: &Path) -> (std::path::PathBuf, usize) {
    let shipped = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/bench-configs/can/isobus-map.toml"
    ))
    .expect("shipped map");
    let line = shipped
        .lines()
        .position(|l| l.trim_start().starts_with("name = \"draft_n\""))
        .expect("draft_n in the shipped map")
        + 1;
    let text = shipped.replace("name = \"draft_n\"", "name = \"draft_newtons\"");
    let path = dir.join("misspelt-map.toml");
    std::fs::write(&path, text).expect("write map");
    (path, line)
}

fn check_error(stderr: &str, map: &Path, line: usize) {
    let at = format!("{}:{line}", map.display());
    assert!(stderr.contains(&at), "no {at} in: {stderr}");
    assert!(stderr.contains("\"draft_newtons\""), "{stderr}");
    assert!(stderr.contains("valid names"), "{stderr}");
    for name in hitchbench_can::map::BENCH_SIGNALS {
        assert!(
            stderr.contains(name),
            "valid name {name} not listed: {stderr}"
        );
    }
}

#[test]
fn a_misspelt_map_signal_is_refused_with_file_and_line_by_run_and_ecu() {
    let dir = tempfile::tempdir().expect("tempdir");
    let (map, line) = misspelt_map(dir.path());
    let run_file = dir.path().join("run.toml");
    std::fs::write(&run_file, "[can]\nmap = \"misspelt-map.toml\"\n").expect("write run");
    let out = hitchbench()
        .args(["run", "--distance-m", "1", "--config"])
        .arg(&run_file)
        .arg("--out")
        .arg(dir.path().join("x.mcap"))
        .output()
        .expect("runs");
    assert_eq!(out.status.code(), Some(1));
    check_error(&String::from_utf8_lossy(&out.stderr), &map, line);
    assert!(!dir.path().join("x.mcap").exists(), "nothing recorded");

    // `hitchbench ecu` loads the map before it opens the interface.
    let out = hitchbench()
        .args(["ecu", "--iface", "hbnosuch0", "--map"])
        .arg(&map)
        .output()
        .expect("runs");
    assert_eq!(out.status.code(), Some(1));
    check_error(&String::from_utf8_lossy(&out.stderr), &map, line);
}

#[test]
fn a_default_run_counts_no_invalid_frames_and_reports_them_in_json() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = hitchbench()
        .args(["run", "--distance-m", "5", "--json", "--out"])
        .arg(dir.path().join("r.mcap"))
        .output()
        .expect("runs");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("json");
    for k in hitchbench_can::InvalidKind::ALL {
        assert_eq!(v["invalid_frames"][k.as_str()], 0, "plant {k}: {v}");
        assert_eq!(v["ecu_invalid_frames"][k.as_str()], 0, "ECU {k}: {v}");
    }
    assert_eq!(v["ecu_timeouts"], 0);
}
