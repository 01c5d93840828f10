//! The harness's own cases: they prove that the interface is a real vcan, that can-utils and
//! python-can work on it, and that the hitchbench binary runs where the cases run. They double as
//! examples for writing vcan cases.

use std::process::Stdio;
use std::time::Duration;

use anyhow::{Context, Result, ensure};

use crate::harness::{Background, Case, Env, spawn_error, wait_for_receivers};

pub fn cases() -> Vec<Case> {
    vec![
        Case {
            name: "smoke::iface_is_an_up_vcan",
            run: iface_is_an_up_vcan,
        },
        Case {
            name: "smoke::add_vcan_creates_another_vcan",
            run: add_vcan_creates_another_vcan,
        },
        Case {
            name: "smoke::cansend_frames_are_captured_by_candump",
            run: cansend_frames_are_captured_by_candump,
        },
        Case {
            name: "smoke::python_can_j1939_frame_is_captured_by_candump",
            run: python_can_j1939_frame_is_captured_by_candump,
        },
        Case {
            name: "smoke::python_can_receives_cansend_frame",
            run: python_can_receives_cansend_frame,
        },
        Case {
            name: "smoke::hitchbench_binary_runs",
            run: hitchbench_binary_runs,
        },
    ]
}

/// `ip -json -details link show IF`: its link kind (`vcan`), link type and flags.
fn link_details(env: &Env, iface: &str) -> Result<(String, String, Vec<String>)> {
    let out = env.run_ok(
        env.command("ip")
            .args(["-json", "-details", "link", "show", iface]),
    )?;
    let json: serde_json::Value =
        serde_json::from_slice(&out.stdout).context("parse `ip -json -details link show`")?;
    let link = json.get(0).context("ip printed no link")?;
    let kind = link
        .pointer("/linkinfo/info_kind")
        .and_then(|k| k.as_str())
        .unwrap_or_default()
        .to_owned();
    let link_type = link
        .get("link_type")
        .and_then(|t| t.as_str())
        .unwrap_or_default()
        .to_owned();
    let flags = link
        .get("flags")
        .and_then(|f| f.as_array())
        .map(|a| {
            a.iter()
                .filter_map(|f| f.as_str().map(str::to_owned))
                .collect()
        })
        .unwrap_or_default();
    Ok((kind, link_type, flags))
}

fn iface_is_an_up_vcan(env: &Env) -> Result<()> {
    let (kind, link_type, flags) = link_details(env, &env.iface)?;
    ensure!(
        kind == "vcan",
        "{} has link kind {kind:?}, expected \"vcan\"",
        env.iface
    );
    ensure!(
        link_type == "can",
        "{} has link type {link_type:?}, expected \"can\"",
        env.iface
    );
    ensure!(
        flags.iter().any(|f| f == "UP"),
        "{} is not up: flags {flags:?}",
        env.iface
    );
    Ok(())
}

fn add_vcan_creates_another_vcan(env: &Env) -> Result<()> {
    let extra = env.fresh_iface_name("b");
    env.add_vcan(&extra)?;
    let (kind, _, flags) = link_details(env, &extra)?;
    ensure!(
        kind == "vcan",
        "{extra} has link kind {kind:?}, expected \"vcan\""
    );
    ensure!(
        flags.iter().any(|f| f == "UP"),
        "{extra} is not up: flags {flags:?}"
    );
    ensure!(
        env.add_vcan(&extra).is_err(),
        "creating {extra} twice must fail"
    );
    Ok(())
}

fn cansend_frames_are_captured_by_candump(env: &Env) -> Result<()> {
    // Standard and extended identifiers, empty, full and remote frames, in cansend's syntax,
    // which is also what `candump -L` prints.
    let frames = [
        "123#DEADBEEF",
        "0CFE48F0#C40940E20100FA15",
        "7FF#R",
        "001#",
        "1FFFFFFF#0011223344556677",
        "000#FF",
    ];
    let mut dump = env.candump(&[], "candump.log")?;
    for f in frames {
        env.run_ok(env.command("cansend").args([&env.iface, f]))?;
    }
    dump.wait_for_lines(frames.len(), Duration::from_secs(30))?;
    let dump_path = dump.path().to_path_buf();
    let lines = dump.stop()?;
    let got: Vec<&str> = lines.iter().map(|l| l.frame.as_str()).collect();
    ensure!(
        got == frames,
        "candump captured {got:?} (in {}), cansend sent {frames:?}",
        dump_path.display()
    );
    ensure!(
        lines.iter().all(|l| l.iface == env.iface),
        "frames captured on another interface: {lines:?}"
    );
    ensure!(
        lines
            .windows(2)
            .all(|w| w[0].timestamp_s <= w[1].timestamp_s),
        "timestamps go backwards: {lines:?}"
    );
    Ok(())
}

fn python_can_j1939_frame_is_captured_by_candump(env: &Env) -> Result<()> {
    // Wheel-based speed and distance (PGN 65096 = 0xFE48), priority 3, from source address 0xF0:
    // python-can builds the 29-bit identifier from its J1939 parts itself.
    let script = r#"
import sys, can
iface = sys.argv[1]
priority, pgn, sa = 3, 65096, 0xF0
can_id = (priority << 26) | (pgn << 8) | sa
with can.Bus(interface="socketcan", channel=iface) as bus:
    bus.send(can.Message(arbitration_id=can_id, is_extended_id=True,
                         data=bytes.fromhex("C40940E20100FA15")))
print(f"{can_id:08X}")
"#;
    let mut dump = env.candump(&[], "candump.log")?;
    let out = env.run_ok(env.command(&env.python).args(["-c", script, &env.iface]))?;
    let printed = String::from_utf8_lossy(&out.stdout).trim().to_owned();
    ensure!(
        printed == "0CFE48F0",
        "python-can built identifier {printed}, expected 0CFE48F0"
    );
    dump.wait_for_lines(1, Duration::from_secs(30))?;
    let lines = dump.stop()?;
    let got: Vec<&str> = lines.iter().map(|l| l.frame.as_str()).collect();
    ensure!(
        got == ["0CFE48F0#C40940E20100FA15"],
        "candump captured {got:?}, python-can sent 0CFE48F0#C40940E20100FA15"
    );
    Ok(())
}

fn python_can_receives_cansend_frame(env: &Env) -> Result<()> {
    let script = r#"
import sys, can
iface = sys.argv[1]
with can.Bus(interface="socketcan", channel=iface) as bus:
    print("ready", flush=True)
    msg = bus.recv(timeout=60)
    if msg is None:
        sys.exit("no frame within 60 s")
    print(f"{msg.arbitration_id:08X} {int(msg.is_extended_id)} {msg.dlc} {msg.data.hex().upper()}")
"#;
    let child = env
        .command(&env.python)
        .args(["-c", script, &env.iface])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .map_err(|e| spawn_error("python", e))?;
    let mut py = Background::new("python-can receiver", child);
    wait_for_receivers(&env.iface, 1, Duration::from_secs(90), &mut py)?;
    env.run_ok(env.command("cansend").args([&env.iface, "18EAFFFE#00EE00"]))?;
    let out = py.wait_with_output(Duration::from_secs(90))?;
    ensure!(
        out.status.success(),
        "python-can receiver failed: {}",
        out.stderr
    );
    let last = out.stdout.lines().last().unwrap_or_default();
    ensure!(
        last == "18EAFFFE 1 3 00EE00",
        "python-can received {last:?}, cansend sent 18EAFFFE#00EE00"
    );
    Ok(())
}

fn hitchbench_binary_runs(env: &Env) -> Result<()> {
    let out = env.run_ok(env.command(&env.hitchbench).arg("--version"))?;
    let version = String::from_utf8_lossy(&out.stdout).trim().to_owned();
    let expected = format!("hitchbench {}", env!("CARGO_PKG_VERSION"));
    ensure!(
        version == expected,
        "hitchbench --version printed {version:?}, expected {expected:?}"
    );
    Ok(())
}
