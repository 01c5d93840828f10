//! `hitchbench test` end to end (issue 16): the shipped scenarios pass in process, and their
//! JUnit file and recordings are read by independent tools (Python's `junitparser` and
//! `mcap`), which also recompute a check from the raw samples; a scenario with a deliberately
//! wrong limit fails with its evidence and exit code 1; a misspelt signal is refused with
//! file:line:column and the valid names.

mod replay_common;

use anyhow::{Result, ensure};
use replay_common::{hitchbench, python};
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::Command;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// junitparser's view of a JUnit file: per suite the test count, failures and errors, and the
/// failure messages.
const JUNIT: &str = r#"
import json, sys
from junitparser import JUnitXml, Failure, Error
xml = JUnitXml.fromfile(sys.argv[1])
out = {}
for suite in xml:
    cases = list(suite)
    fails = []
    for case in cases:
        for r in case.result:
            if isinstance(r, (Failure, Error)):
                fails.append({"case": case.name, "message": r.message, "type": r.type})
    out[suite.name] = {"tests": suite.tests, "failures": suite.failures, "errors": suite.errors,
                       "cases": len(cases), "failed": fails}
print(json.dumps(out))
"#;

/// From a recording: the `operator` / `fault_injected` events with their times, and the first
/// sample after the `raise` event at which hitch_position >= 0.95.
const RECORDING: &str = concat!(
    "import sys\nsys.path.insert(0, \"",
    env!("CARGO_MANIFEST_DIR"),
    "/tests/py\")\nfrom payload import payload\n",
    r#"
import json, sys
from mcap.reader import make_reader
events, plant = [], []
t0 = None
with open(sys.argv[1], "rb") as f:
    for schema, channel, message in make_reader(f).iter_messages(
            topics=["/run/events", "/plant/state"], log_time_order=True):
        d = payload(schema, channel, message)
        if channel.topic == "/run/events":
            if t0 is None:
                t0 = message.log_time
            events.append({"t": (message.log_time - t0) * 1e-9, "kind": d["kind"], "detail": d["detail"]})
        else:
            plant.append((d["t_s"], d["hitch_position"], d["distance_m"]))
raise_t = next((e["t"] for e in events if e["kind"] == "operator" and e["detail"].startswith("raise:")), None)
reach = None
if raise_t is not None:
    reach = next((t for t, h, _ in plant if t > raise_t and h >= 0.95), None)
# The plant's distance at each event: its first sample at or after the event's time.
for e in events:
    after = [x for t, _, x in plant if t >= e["t"] - 1e-9]
    e["distance_m"] = after[0] if after else None
print(json.dumps({"events": events, "raise_t": raise_t, "reach_t": reach}))
"#
);

fn py(script: &str, arg: &Path) -> Result<Value> {
    let out = Command::new(python())
        .args(["-c", script])
        .arg(arg)
        .output()?;
    ensure!(
        out.status.success(),
        "python (bash tests/setup.sh installs junitparser and mcap): {}",
        String::from_utf8_lossy(&out.stderr)
    );
    Ok(serde_json::from_slice(&out.stdout)?)
}

#[test]
fn the_shipped_scenarios_pass_and_independent_readers_agree() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let junit = dir.path().join("junit.xml");
    let out = hitchbench()
        .args(["test", "--json", "--out-dir"])
        .arg(dir.path().join("rec"))
        .arg("--junit")
        .arg(&junit)
        .arg(root().join("bench-configs/scenarios"))
        .output()?;
    let stdout = String::from_utf8_lossy(&out.stdout);
    ensure!(
        out.status.success(),
        "{}\n{stdout}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: Value = serde_json::from_str(&stdout)?;
    let scenarios = v["scenarios"].as_array().unwrap();
    let shipped = std::fs::read_dir(root().join("bench-configs/scenarios"))?
        .filter(|e| {
            e.as_ref()
                .is_ok_and(|e| e.path().extension().is_some_and(|x| x == "toml"))
        })
        .count();
    ensure!(
        scenarios.len() == shipped,
        "{} of {shipped}",
        scenarios.len()
    );

    let j = py(JUNIT, &junit)?;
    for s in scenarios {
        let name = s["name"].as_str().unwrap();
        let checks = s["checks"].as_array().unwrap().len() as u64;
        ensure!(s["passed"] == true, "{name}: {s}");
        let suite = &j[name];
        ensure!(
            suite["tests"] == checks && suite["cases"] == checks,
            "{name}: {suite}"
        );
        ensure!(
            suite["failures"] == 0 && suite["errors"] == 0,
            "{name}: {suite}"
        );
    }

    // The headland cycle's recording: its timeline in /run/events, and the raise check
    // recomputed from the raw samples agrees with the verdict's evidence.
    let rec = py(RECORDING, &dir.path().join("rec/headland-cycle.mcap"))?;
    let kinds: Vec<String> = rec["events"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|e| e["kind"] == "operator")
        .map(|e| e["detail"].as_str().unwrap().to_string())
        .collect();
    let entries =
        std::fs::read_to_string(root().join("bench-configs/scenarios/headland-cycle.toml"))?
            .matches("[[timeline]]")
            .count();
    ensure!(
        kinds.len() == entries
            && kinds.iter().any(|k| k == "raise: request = \"transport\"")
            && kinds.iter().any(|k| k == "slow: wheel_speed_mps = 1.5"),
        "{kinds:?}"
    );
    let (raise_t, reach_t) = (
        rec["raise_t"].as_f64().unwrap(),
        rec["reach_t"].as_f64().unwrap(),
    );
    ensure!(reach_t - raise_t <= 3.0, "{raise_t} -> {reach_t}");
    let headland = scenarios
        .iter()
        .find(|s| s["name"] == "headland-cycle")
        .unwrap();
    let evidence = headland["checks"]
        .as_array()
        .unwrap()
        .iter()
        .find(|c| c["kind"] == "reach" && c["name"].as_str().unwrap().starts_with("raised"))
        .unwrap()["evidence"]
        .as_str()
        .unwrap()
        .to_string();
    ensure!(
        evidence.starts_with(&format!("t {reach_t:.2} s:")),
        "{evidence} vs {reach_t}"
    );
    // The reboot's fault window is in its recording.
    let reboot = py(RECORDING, &dir.path().join("rec/ecu-reboot.mcap"))?;
    let faults: Vec<&str> = reboot["events"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|e| e["kind"] == "fault_injected")
        .map(|e| e["detail"].as_str().unwrap())
        .collect();
    ensure!(
        faults.len() == 2
            && faults[0].starts_with("reboot started")
            && faults[1].starts_with("restarted ended"),
        "{faults:?}"
    );
    // The radar's fault window opens at 60 m and closes at 90 m of the plant's own distance.
    let radar = py(RECORDING, &dir.path().join("rec/radar-loss.mcap"))?;
    let edges: Vec<(String, f64)> = radar["events"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|e| e["kind"] == "fault_injected")
        .map(|e| {
            (
                e["detail"].as_str().unwrap().to_string(),
                e["distance_m"].as_f64().unwrap(),
            )
        })
        .collect();
    ensure!(edges.len() == 2, "{edges:?}");
    ensure!(
        edges[0].0.starts_with("radar lost started") && (60.0..60.1).contains(&edges[0].1),
        "{edges:?}"
    );
    ensure!(
        edges[1].0.starts_with("radar lost ended") && (90.0..90.1).contains(&edges[1].1),
        "{edges:?}"
    );
    Ok(())
}

#[test]
fn a_wrong_limit_fails_with_its_evidence_and_exit_code_1() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let text = std::fs::read_to_string(root().join("bench-configs/scenarios/headland-cycle.toml"))?;
    // The lift takes about 2 s to raise: 0.5 s cannot pass.
    let key = "value = 0.95\nwithin_s = 3.0\n";
    ensure!(
        text.contains(key),
        "the shipped headland cycle has no {key:?}"
    );
    let wrong = text.replace(key, "value = 0.95\nwithin_s = 0.5\n").replace(
        "run = \"../runs/default.toml\"",
        &format!("run = {:?}", root().join("bench-configs/runs/default.toml")),
    );
    let file = dir.path().join("wrong.toml");
    std::fs::write(&file, wrong)?;
    let junit = dir.path().join("junit.xml");
    let out = hitchbench()
        .args(["test", "--out-dir"])
        .arg(dir.path().join("rec"))
        .arg("--junit")
        .arg(&junit)
        .arg(&file)
        .output()?;
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    ensure!(
        out.status.code() == Some(1),
        "{:?}: {stdout}{stderr}",
        out.status
    );
    ensure!(stderr.contains("1 of 1 scenarios failed"), "{stderr}");
    let line = stdout
        .lines()
        .find(|l| l.contains("FAIL raised within 3 s"))
        .unwrap_or_default();
    ensure!(
        line.contains("hitch_position never >= 0.95") && line.contains("closest"),
        "{stdout}"
    );
    let j = py(JUNIT, &junit)?;
    let suite = &j["wrong"];
    let checks = text.matches("[[check]]").count();
    ensure!(
        suite["tests"] == checks && suite["failures"] == 1 && suite["errors"] == 0,
        "{suite}"
    );
    let failed = &suite["failed"][0];
    ensure!(
        failed["case"] == "raised within 3 s of the raise request"
            && failed["type"] == "reach"
            && failed["message"]
                .as_str()
                .is_some_and(|m| m.contains("never >= 0.95")),
        "{failed}"
    );
    Ok(())
}

#[test]
fn a_misspelt_signal_is_refused_with_file_line_column_and_the_names() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let text = std::fs::read_to_string(root().join("bench-configs/scenarios/headland-cycle.toml"))?
        .replace(
            "run = \"../runs/default.toml\"",
            &format!("run = {:?}", root().join("bench-configs/runs/default.toml")),
        );
    let key = "signal = \"hitch_position\"";
    let (before, _) = text.split_once(key).unwrap();
    let line = before.matches('\n').count() + 1;
    let file = dir.path().join("typo.toml");
    std::fs::write(&file, text.replacen(key, "signal = \"hitch_positon\"", 1))?;
    let out = hitchbench().args(["test"]).arg(&file).output()?;
    let stderr = String::from_utf8_lossy(&out.stderr);
    ensure!(!out.status.success(), "accepted");
    ensure!(
        stderr.contains(&format!("typo.toml:{line}:10:"))
            && stderr.contains("`hitch_positon` is unknown"),
        "{stderr}"
    );
    ensure!(
        [
            "hitch_position",
            "draft_n",
            "mean_depth_m",
            "flags.raised",
            "ecu.slip_engaged"
        ]
        .iter()
        .all(|n| stderr.contains(n)),
        "the valid names are listed: {stderr}"
    );
    ensure!(!stderr.contains("panicked"), "{stderr}");
    Ok(())
}

/// `test --realtime` takes the scenario's time in wall time (a real ECU on an interface cannot
/// answer the bench's lockstep tick): a 3 s timeline takes at least 3 s, the recording (read by
/// Python's mcap) says real time, and its raise comes about 1 s after the start in wall time.
#[test]
fn a_scenario_runs_on_the_real_time_clock_with_realtime() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let file = dir.path().join("rt.toml");
    std::fs::write(
        &file,
        "[scenario]\nduration_s = 3.0\n\n\
         [[timeline]]\nname = \"work\"\nat_s = 0.0\noperator = { request = \"work\" }\n\n\
         [[timeline]]\nname = \"raise\"\nat_s = 1.0\noperator = { request = \"transport\" }\n\n\
         [[check]]\nkind = \"reach\"\nsignal = \"hitch_command\"\nop = \">=\"\nvalue = 0.95\n\
         within_s = 1.5\nafter = \"raise\"\n",
    )?;
    let out = hitchbench()
        .args(["test", "--realtime", "--json", "--out-dir"])
        .arg(dir.path().join("rec"))
        .arg(&file)
        .output()?;
    let stdout = String::from_utf8_lossy(&out.stdout);
    ensure!(
        out.status.success(),
        "{stdout}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: Value = serde_json::from_str(&stdout)?;
    let r = &v["scenarios"][0];
    ensure!(r["passed"] == true, "{r}");
    ensure!(
        r["wall_s"].as_f64().is_some_and(|w| w >= 2.95),
        "3 s in {} s wall",
        r["wall_s"]
    );
    let rec = py(RECORDING, &dir.path().join("rec/rt.mcap"))?;
    let events = rec["events"].as_array().cloned().unwrap_or_default();
    ensure!(
        events.iter().any(|e| e["kind"] == "start"
            && e["detail"]
                .as_str()
                .is_some_and(|d| d.contains("realtime clock"))),
        "{events:?}"
    );
    // Event times are log times (wall clock in real time) since the first event.
    let raise = rec["raise_t"].as_f64().unwrap_or(f64::NAN);
    ensure!((0.9..1.5).contains(&raise), "raise at {raise} s wall");
    Ok(())
}
