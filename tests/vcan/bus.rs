//! Bus robustness cases (issue 12, "bus"): interface down/up while `hitchbench plant` runs in
//! real time and in bus lockstep (events in the recording, read with Python `mcap`; nothing on
//! `/can/tx` while the interface was down; failed sends on `/can/tx_failed`), the SO_RXQ_OVFL
//! drop counter against an exact count from `cangen`, and the transmit policy on real kernel
//! interfaces (vcan allowed; vxcan and a cangw-bridged vcan refused without `--allow-tx`).

use std::path::Path;
use std::process::Stdio;
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use anyhow::{Context, Result, bail, ensure};
use hitchbench_can::bus::{InterfaceKind, SocketCanBus, SocketCanOptions};
use hitchbench_can::{Bus, BusEvent};

use crate::harness::{Background, Case, Env, spawn_error, wait_for_receivers};

pub fn cases() -> Vec<Case> {
    vec![
        Case {
            name: "bus::interface_down_up_in_real_time_is_recorded_and_nothing_is_sent_while_down",
            run: interface_down_up_in_real_time,
        },
        Case {
            name: "bus::interface_down_up_in_bus_lockstep_is_recorded_and_the_run_goes_on",
            run: interface_down_up_in_bus_lockstep,
        },
        Case {
            name: "bus::socket_drops_are_counted_exactly_when_the_receive_queue_overflows",
            run: socket_drops_counted_exactly,
        },
        Case {
            name: "bus::tx_policy_allows_vcan_and_refuses_vxcan_and_a_cangw_bridged_vcan",
            run: tx_policy_on_kernel_interfaces,
        },
    ]
}

/// Reads a recording with Python `mcap` (an independent reader), validates the payloads of the
/// bus-related channels against the schemas stored in the file (Python `jsonschema`), and
/// prints one JSON object: events (log time, kind, detail), `/can/tx` log times,
/// `/can/tx_failed` (log time, error), `/can/stats` records, `/plant/state` log times.
const READ_RECORDING_PY: &str = r#"
import json, sys
import jsonschema
from mcap.reader import make_reader
out = {"events": [], "tx": [], "tx_failed": [], "stats": [], "states": [], "invalid": [], "topics": []}
check = {"/run/events", "/can/tx_failed", "/can/stats"}
schemas = {}
with open(sys.argv[1], "rb") as f:
    r = make_reader(f)
    summary = r.get_summary()
    out["topics"] = sorted(c.topic for c in summary.channels.values())
    for schema, channel, message in r.iter_messages():
        t = channel.topic
        if t in check:
            d = json.loads(message.data)
            v = schemas.get(schema.id)
            if v is None:
                s = json.loads(schema.data)
                v = jsonschema.validators.validator_for(s)(s)
                schemas[schema.id] = v
            for e in v.iter_errors(d):
                out["invalid"].append([t, str(e)[:300]])
        if t == "/run/events":
            out["events"].append([message.log_time, d["kind"], d["detail"]])
        elif t == "/can/tx":
            out["tx"].append(message.log_time)
        elif t == "/can/tx_failed":
            out["tx_failed"].append([message.log_time, d["error"]])
        elif t == "/can/stats":
            out["stats"].append(d)
        elif t == "/plant/state":
            out["states"].append(message.log_time)
print(json.dumps(out))
"#;

struct Recording {
    events: Vec<(u64, String, String)>,
    tx: Vec<u64>,
    tx_failed: Vec<(u64, String)>,
    stats: Vec<serde_json::Value>,
    states: Vec<u64>,
}

fn read_recording(env: &Env, rec: &Path) -> Result<Recording> {
    let out = env.run_ok(
        env.command(&env.python)
            .args(["-c", READ_RECORDING_PY])
            .arg(rec),
    )?;
    let v: serde_json::Value = serde_json::from_slice(&out.stdout)
        .with_context(|| format!("reader output: {}", String::from_utf8_lossy(&out.stdout)))?;
    ensure!(
        v["invalid"].as_array().is_some_and(|a| a.is_empty()),
        "payloads not valid against their schemas: {}",
        v["invalid"]
    );
    let topics = v["topics"].to_string();
    ensure!(
        topics.contains("/can/tx_failed") && topics.contains("/can/stats"),
        "bus channels missing: {topics}"
    );
    let u = |x: &serde_json::Value| x.as_u64().unwrap_or(0);
    let s = |x: &serde_json::Value| x.as_str().unwrap_or("").to_string();
    let arr = |k: &str| v[k].as_array().cloned().unwrap_or_default();
    Ok(Recording {
        events: arr("events")
            .iter()
            .map(|e| (u(&e[0]), s(&e[1]), s(&e[2])))
            .collect(),
        tx: arr("tx").iter().map(u).collect(),
        tx_failed: arr("tx_failed")
            .iter()
            .map(|e| (u(&e[0]), s(&e[1])))
            .collect(),
        stats: arr("stats"),
        states: arr("states").iter().map(u).collect(),
    })
}

fn now_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}

fn ip_link(env: &Env, iface: &str, state: &str) -> Result<()> {
    env.run_ok(env.command("ip").args(["link", "set", iface, state]))?;
    Ok(())
}

fn spawn_ecu(env: &Env, clock: &str, log: &str) -> Result<Background> {
    let before = crate::harness::can_receivers(&env.iface);
    let child = env
        .command(&env.hitchbench)
        .args(["ecu", "--iface", &env.iface, "--clock", clock])
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(env.work_dir.join(log))?)
        .spawn()
        .context("spawn hitchbench ecu")?;
    let mut bg = Background::new("hitchbench ecu", child);
    wait_for_receivers(&env.iface, before + 1, Duration::from_secs(30), &mut bg)?;
    Ok(bg)
}

fn spawn_plant(env: &Env, extra: &[&str], out: &Path) -> Result<Background> {
    let before = crate::harness::can_receivers(&env.iface);
    let child = env
        .command(&env.hitchbench)
        .args(["plant", "--iface", &env.iface, "--json", "--out"])
        .arg(out)
        .args(extra)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .context("spawn hitchbench plant")?;
    let mut bg = Background::new("hitchbench plant", child);
    wait_for_receivers(&env.iface, before + 1, Duration::from_secs(30), &mut bg)?;
    Ok(bg)
}

fn summary_of(out: &crate::harness::TextOutput) -> Result<serde_json::Value> {
    ensure!(
        out.status.success(),
        "hitchbench plant failed ({}): {}",
        out.status,
        out.stderr
    );
    serde_json::from_str(out.stdout.trim())
        .with_context(|| format!("plant summary: {}", out.stdout))
}

/// The seconds in an `interface_up` detail's "after X s down".
fn outage_s(detail: &str) -> Option<f64> {
    let rest = detail.split("after ").nth(1)?;
    rest.split(' ').next()?.parse().ok()
}

/// Common checks of one outage: one down and one up event in order, the up event's duration,
/// failed sends and counters consistent with the summary, sending resumed.
fn check_outage(r: &Recording, s: &serde_json::Value) -> Result<(u64, u64, f64)> {
    let kinds: Vec<&str> = r.events.iter().map(|e| e.1.as_str()).collect();
    let downs: Vec<&(u64, String, String)> = r
        .events
        .iter()
        .filter(|e| e.1 == "interface_down")
        .collect();
    let ups: Vec<&(u64, String, String)> =
        r.events.iter().filter(|e| e.1 == "interface_up").collect();
    ensure!(
        downs.len() == 1 && ups.len() == 1,
        "expected one interface_down and one interface_up: {kinds:?}"
    );
    let (down_t, up_t) = (downs[0].0, ups[0].0);
    ensure!(down_t <= up_t, "up before down: {kinds:?}");
    let up_after = outage_s(&ups[0].2).with_context(|| format!("no duration in {:?}", ups[0].2))?;
    ensure!(
        kinds.last() == Some(&"stop"),
        "run did not end normally: {kinds:?}"
    );
    // Every failed send was recorded (less what a real-time recorder had to drop, which the
    // summary counts), and the summary and the socket count the same frames.
    ensure!(
        !r.tx_failed.is_empty(),
        "no /can/tx_failed record for the outage"
    );
    let not_sent = s["bus"]["frames_not_sent"].as_u64().unwrap_or(0);
    let dropped = s["dropped_records"].as_u64().unwrap_or(0);
    let recorded = r.tx_failed.len() as u64;
    ensure!(
        recorded <= not_sent && not_sent <= recorded + dropped,
        "summary frames_not_sent {not_sent}, {recorded} /can/tx_failed records, {dropped} records dropped"
    );
    ensure!(
        s["bus"]["tx_failed"].as_u64() == Some(not_sent),
        "socket tx_failed {} != frames_not_sent {not_sent}",
        s["bus"]["tx_failed"]
    );
    ensure!(
        r.tx_failed.iter().all(|(_, e)| e.contains("down")),
        "failed sends not for the outage: {:?}",
        r.tx_failed.first()
    );
    ensure!(
        s["bus"]["interface_down_count"] == 1,
        "summary: {}",
        s["bus"]
    );
    // The final /can/stats record agrees with the summary.
    let last = r
        .stats
        .iter()
        .rfind(|x| x["last"] == true)
        .context("no final /can/stats record")?;
    for k in [
        "tx_failed",
        "socket_drops",
        "frames_tx",
        "frames_rx",
        "errors_rx",
    ] {
        ensure!(
            last[k] == s["bus"][k],
            "/can/stats {k} {} != summary {}",
            last[k],
            s["bus"][k]
        );
    }
    ensure!(last["interface_down_count"] == 1 && last["interface_down"] == false);
    // A bus_counters event reported the failed sends.
    ensure!(
        r.events
            .iter()
            .any(|e| e.1 == "bus_counters" && e.2.contains("failed sends")),
        "no bus_counters event for the failed sends: {kinds:?}"
    );
    // Sending resumed after the outage, and the plant kept stepping.
    ensure!(
        r.tx.iter().any(|t| *t > up_t),
        "no /can/tx frame after interface_up"
    );
    ensure!(
        r.states.iter().any(|t| *t > up_t),
        "no /plant/state after interface_up"
    );
    Ok((down_t, up_t, up_after))
}

fn interface_down_up_in_real_time(env: &Env) -> Result<()> {
    let mut ecu = spawn_ecu(env, "realtime", "ecu.log")?;
    let rec = env.work_dir.join("plant.mcap");
    let mut plant = spawn_plant(env, &["--duration-s", "9"], &rec)?;
    std::thread::sleep(Duration::from_secs(3));
    plant.check_running()?;
    let before_down = now_ns();
    ip_link(env, &env.iface, "down")?;
    let down_done = now_ns();
    std::thread::sleep(Duration::from_millis(2000));
    plant.check_running()?;
    ecu.check_running()?;
    let before_up = now_ns();
    ip_link(env, &env.iface, "up")?;
    let up_done = now_ns();
    let s = summary_of(&plant.wait_with_output(Duration::from_secs(60))?)?;
    ecu.check_running()?;
    ecu.interrupt_and_wait(Duration::from_secs(10))?;
    let r = read_recording(env, &rec)?;
    let (down_t, up_t, up_after) = check_outage(&r, &s)?;
    // Real time: the events carry wall-clock log times inside the test's own window. The
    // up is polled every 100 ms; the emulated (TCG) test VM under host load stalls processes
    // for seconds (overrun events), so the detection may lag by that much there.
    let lag_ns: u64 = if std::env::var("HITCHBENCH_VCAN_INSIDE").as_deref() == Ok("1") {
        3_000_000_000
    } else {
        500_000_000
    };
    ensure!(
        down_t >= before_down && down_t <= down_done + lag_ns,
        "interface_down logged at {down_t}, the link went down in [{before_down}, {down_done}]"
    );
    ensure!(
        up_t >= before_up && up_t <= up_done + lag_ns,
        "interface_up logged at {up_t}, the link came up in [{before_up}, {up_done}]"
    );
    // The link was down at least from `down_done` to `before_up`, at most from `before_down`
    // to `up_done`; the recorded outage lies within that, plus the detection lag.
    let window_s = (before_up - down_done) as f64 * 1e-9;
    let max_s = (up_done - before_down + lag_ns) as f64 * 1e-9;
    ensure!(
        up_after >= window_s - 0.2 && up_after <= max_s,
        "outage of {up_after} s recorded, the test held the link down {window_s:.3}..{max_s:.3} s"
    );
    // Nothing on /can/tx stamped while the link was down (by the test's clock).
    let inside: Vec<&u64> =
        r.tx.iter()
            .filter(|t| **t > down_done && **t < before_up)
            .collect();
    ensure!(
        inside.is_empty(),
        "{} /can/tx frames stamped while {} was down (first at +{:.3} s)",
        inside.len(),
        env.iface,
        inside
            .first()
            .map_or(0.0, |t| (**t - down_done) as f64 * 1e-9)
    );
    // And every failed send is inside the outage, give or take the detection lag.
    ensure!(
        r.tx_failed
            .iter()
            .all(|(t, _)| *t >= before_down && *t <= up_done + lag_ns),
        "a failed send outside the outage"
    );
    // The ECU process saw the outage too, and said so.
    let log = std::fs::read_to_string(env.work_dir.join("ecu.log"))?;
    ensure!(
        log.contains("interface_down") && log.contains("interface_up"),
        "ECU log without the outage:\n{log}"
    );
    println!(
        "real time: down {window_s:.3} s by the test, {up_after:.3} s recorded; {} frames failed, {} sent",
        r.tx_failed.len(),
        r.tx.len()
    );
    Ok(())
}

fn interface_down_up_in_bus_lockstep(env: &Env) -> Result<()> {
    let mut ecu = spawn_ecu(env, "lockstep", "ecu.log")?;
    let rec = env.work_dir.join("plant.mcap");
    // Long enough in simulated time to outlast the outage; stopped by SIGINT after it.
    let mut plant = spawn_plant(env, &["--lockstep", "--duration-s", "3600"], &rec)?;
    std::thread::sleep(Duration::from_secs(3));
    plant.check_running()?;
    ip_link(env, &env.iface, "down")?;
    // Each step waits the answer timeout (50 ms) while down: 4 s are ~80 steps, 0.8 s
    // simulated, past the ECU timeout (5 x 0.1 s).
    std::thread::sleep(Duration::from_millis(4000));
    plant.check_running()?;
    ecu.check_running()?;
    ip_link(env, &env.iface, "up")?;
    std::thread::sleep(Duration::from_secs(3));
    plant.signal(libc::SIGINT)?;
    let s = summary_of(&plant.wait_with_output(Duration::from_secs(60))?)?;
    ecu.check_running()?;
    ecu.interrupt_and_wait(Duration::from_secs(10))?;
    let r = read_recording(env, &rec)?;
    let (down_t, up_t, up_after) = check_outage(&r, &s)?;
    ensure!(
        (3.0..=6.0).contains(&up_after),
        "outage of {up_after} s recorded for 4 s down"
    );
    // Lockstep log times are simulated: no frame on /can/tx strictly between the down and up
    // events, and every failed send between them.
    let inside = r.tx.iter().filter(|t| **t > down_t && **t < up_t).count();
    ensure!(
        inside == 0,
        "{inside} /can/tx frames between interface_down and interface_up"
    );
    ensure!(
        r.tx_failed.iter().all(|(t, _)| *t >= down_t && *t <= up_t),
        "a failed send outside [interface_down, interface_up]"
    );
    // The ECU lost its inputs during the outage: the plant timed out and resumed.
    let kinds: Vec<&str> = r.events.iter().map(|e| e.1.as_str()).collect();
    ensure!(
        kinds.contains(&"ecu_timeout") && kinds.contains(&"ecu_resumed"),
        "events {kinds:?}"
    );
    println!(
        "lockstep: {up_after:.3} s outage recorded; {} frames failed, {} sent, {} steps",
        r.tx_failed.len(),
        r.tx.len(),
        s["steps"]
    );
    Ok(())
}

fn rt() -> Result<tokio::runtime::Runtime> {
    Ok(tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?)
}

/// A receiver with the smallest receive buffer the kernel grants that does not read while
/// `cangen` sends N frames: the queue holds a handful, the rest are dropped and counted by the
/// kernel (SO_RXQ_OVFL). The count reaches hitchbench with the next frame queued after the
/// drops (the kernel stamps each queued frame with the drop count at that moment), so one
/// more frame is sent after the flood. Independent number: drops = N - frames queued.
fn socket_drops_counted_exactly(env: &Env) -> Result<()> {
    const N: u64 = 3000;
    let rt = rt()?;
    rt.block_on(async {
        let bus = SocketCanBus::open(
            &env.iface,
            &SocketCanOptions {
                rcvbuf_bytes: 1,
                ..Default::default()
            },
        )?;
        let cangen = env
            .command("cangen")
            .args([
                &env.iface,
                "-g",
                "0",
                "-n",
                &N.to_string(),
                "-e",
                "-L",
                "8",
                "-I",
                "i",
                "-D",
                "i",
            ])
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .map_err(|e| spawn_error("cangen", e))?;
        let mut generator = Background::new("cangen", cangen);
        let status = generator.wait_timeout(Duration::from_secs(60))?;
        ensure!(status.success(), "cangen failed: {status}");
        // Let the last deliveries land, then empty the queue: what it held was queued before
        // the drops and carries no count.
        tokio::time::sleep(Duration::from_millis(300)).await;
        let mut queued = 0u64;
        loop {
            match tokio::time::timeout(Duration::from_millis(500), bus.recv()).await {
                Ok(Ok(BusEvent::Frame { .. })) => queued += 1,
                Ok(Ok(other)) => bail!("unexpected {other:?}"),
                Ok(Err(e)) => return Err(e.into()),
                Err(_) => break,
            }
        }
        // The marker frame after the flood carries the drop count.
        env.run_ok(env.command("cansend").args([&env.iface, "1FFFFFFF#AA"]))?;
        match tokio::time::timeout(Duration::from_secs(10), bus.recv()).await {
            Ok(Ok(BusEvent::Frame { frame, .. })) if frame.id() == 0x1FFF_FFFF => {}
            other => bail!("expected the marker frame, got {other:?}"),
        }
        let st = bus.stats();
        println!(
            "drops: cangen sent {N}, queued {queued}, SO_RXQ_OVFL {} (rcvbuf {:?} B)",
            st.socket_drops,
            bus.rcvbuf_bytes()
        );
        ensure!(
            queued < N,
            "nothing was dropped: the receive buffer held all {N}"
        );
        ensure!(
            st.socket_drops == N - queued,
            "SO_RXQ_OVFL {} != {N} sent - {queued} queued",
            st.socket_drops
        );
        ensure!(st.frames_rx == queued + 1);
        Ok(())
    })
}

fn tx_policy_on_kernel_interfaces(env: &Env) -> Result<()> {
    let rt = rt()?;
    // 1. The case's vcan: virtual, transmission allowed.
    rt.block_on(async {
        let bus = SocketCanBus::open(&env.iface, &SocketCanOptions::default())?;
        ensure!(
            bus.kind() == InterfaceKind::Virtual && bus.tx_policy().is_allowed(),
            "{}: {:?}",
            env.iface,
            bus.tx_policy()
        );
        Ok::<(), anyhow::Error>(())
    })?;
    // 2. A vxcan pair: link kind "vxcan", refused without --allow-tx (the plant must send, so
    //    it refuses to start), allowed with it.
    let vx = env.fresh_iface_name("x");
    let peer = env.fresh_iface_name("y");
    let made = env
        .command("ip")
        .args(["link", "add", &vx, "type", "vxcan", "peer", "name", &peer])
        .output()?;
    if made.status.success() {
        let cleanup = DeleteOnDrop(vx.clone());
        ip_link(env, &vx, "up")?;
        ip_link(env, &peer, "up")?;
        let refused = env
            .command(&env.hitchbench)
            .args(["plant", "--iface", &vx, "--duration-s", "0.5", "--out"])
            .arg(env.work_dir.join("vx-refused.mcap"))
            .output()?;
        let err = String::from_utf8_lossy(&refused.stderr);
        ensure!(
            !refused.status.success() && err.contains("\"vxcan\"") && err.contains("--allow-tx"),
            "plant on a vxcan without --allow-tx: {} {err}",
            refused.status
        );
        let allowed = env
            .command(&env.hitchbench)
            .args([
                "plant",
                "--iface",
                &vx,
                "--duration-s",
                "0.5",
                "--allow-tx",
                "--out",
            ])
            .arg(env.work_dir.join("vx-allowed.mcap"))
            .output()?;
        ensure!(
            allowed.status.success(),
            "plant on a vxcan with --allow-tx: {} {}",
            allowed.status,
            String::from_utf8_lossy(&allowed.stderr)
        );
        drop(cleanup);
    } else {
        // The VM's kernel ships vxcan as an optional module (tests/vm/fetch-kernel.sh).
        println!(
            "vxcan not available here ({}): vxcan part not run",
            String::from_utf8_lossy(&made.stderr).trim()
        );
    }
    // 3. A vcan bridged by a cangw rule to another vcan: refused while the rule exists.
    let a = env.fresh_iface_name("a");
    let b = env.fresh_iface_name("b");
    env.add_vcan(&a)?;
    env.add_vcan(&b)?;
    let gw = env
        .command("cangw")
        .args(["-A", "-s", &a, "-d", &b, "-e"])
        .output()?;
    ensure!(
        gw.status.success(),
        "cangw -A failed (can-gw module?): {}",
        String::from_utf8_lossy(&gw.stderr)
    );
    let verdict = rt.block_on(async {
        let bus = SocketCanBus::open(&a, &SocketCanOptions::default())?;
        let dst = SocketCanBus::open(&b, &SocketCanOptions::default())?;
        Ok::<_, anyhow::Error>((bus.kind(), bus.tx_policy().clone(), dst.kind()))
    });
    let _ = env
        .command("cangw")
        .args(["-D", "-s", &a, "-d", &b, "-e"])
        .output();
    let (kind, policy, dst_kind) = verdict?;
    ensure!(
        kind == InterfaceKind::Physical && dst_kind == InterfaceKind::Physical,
        "bridged vcans {a} -> {b} classified {kind:?} / {dst_kind:?}"
    );
    let reason = format!("{policy:?}");
    ensure!(
        !policy.is_allowed() && reason.contains("cangw"),
        "policy for a bridged vcan: {reason}"
    );
    // The rule gone, the vcan is virtual again.
    let after = rt.block_on(async {
        Ok::<_, anyhow::Error>(SocketCanBus::open(&a, &SocketCanOptions::default())?.kind())
    })?;
    ensure!(
        after == InterfaceKind::Virtual,
        "{a} after the rule was deleted: {after:?}"
    );
    Ok(())
}

struct DeleteOnDrop(String);
impl Drop for DeleteOnDrop {
    fn drop(&mut self) {
        let _ = std::process::Command::new("ip")
            .args(["link", "del", &self.0])
            .status();
    }
}
