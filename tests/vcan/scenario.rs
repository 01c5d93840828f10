//! Scenario cases (issue 16): `hitchbench test --iface` runs a scenario's frame faults in
//! virtual lockstep over a real vcan; candump (can-utils, an independent observer) shows the
//! frames as the faults left them, and the recording holds the fault windows as events.

use std::process::Stdio;
use std::time::Duration;

use anyhow::{Context, Result, ensure};

use crate::harness::{Background, Case, Env, sa_pgn};

pub fn cases() -> Vec<Case> {
    vec![
        Case {
            name: "scenario::frame_faults_on_vcan_show_in_candump",
            run: frame_faults_on_vcan_show_in_candump,
        },
        Case {
            name: "scenario::bus_and_bit_faults_on_vcan_show_in_candump",
            run: bus_and_bit_faults_on_vcan_show_in_candump,
        },
        Case {
            name: "scenario::ecu_reboot_and_operator_timeline_on_vcan",
            run: ecu_reboot_and_operator_timeline_on_vcan,
        },
        Case {
            name: "scenario::ecu_process_killed_and_restarted_on_vcan",
            run: ecu_process_killed_and_restarted_on_vcan,
        },
        Case {
            name: "scenario::ecu_process_killed_and_restarted_in_real_time_on_vcan",
            run: ecu_process_killed_and_restarted_in_real_time_on_vcan,
        },
    ]
    .into_iter()
    .chain(standard_suite_cases())
    .collect()
}

fn frame_faults_on_vcan_show_in_candump(env: &Env) -> Result<()> {
    // Rear Hitch Status (PGN 65093) from source address 0x55 instead of 0xF0 for the whole run;
    // every 3rd Wheel-based Speed and Distance frame (PGN 65096) dropped. Embedded run (no file
    // paths: the VM sees only the work folder); 5 s of answer timeout for the TCG VM.
    let scenario = env.work_dir.join("faults.toml");
    std::fs::write(
        &scenario,
        "[scenario]\nduration_s = 2.0\n\n\
         [[fault]]\nname = \"rhs from 0x55\"\nkind = \"wrong_source_address\"\n\
         message = \"RearHitchStatus\"\nsource_address = 0x55\n\n\
         [[fault]]\nname = \"wbsd every 3rd\"\nkind = \"drop_every_nth\"\n\
         message = \"WheelBasedSpeedDistance\"\nn = 3\n\n\
         [[fault]]\nname = \"rhs late\"\nkind = \"delay\"\n\
         message = \"RearHitchStatus\"\ndelay_s = 0.05\n\n\
         [[fault]]\nname = \"gbsd twice\"\nkind = \"duplicate\"\n\
         message = \"GroundBasedSpeedDistance\"\n\n\
         [[fault]]\nname = \"mss short\"\nkind = \"wrong_dlc\"\n\
         message = \"MachineSelectedSpeed\"\ndlc = 4\n\n\
         [[check]]\nkind = \"event\"\nevent = \"fault_injected\"\n",
    )?;
    let dump = env.candump(
        &[
            "00FE4500:00FFFF00",
            "00FE4800:00FFFF00",
            "00FE4900:00FFFF00",
            "00F02200:00FFFF00",
            "00FF11F0:00FFFFFF",
        ],
        "candump.log",
    )?;
    let out_dir = env.work_dir.join("rec");
    let (out, lines) = test_on_vcan(env, &scenario, &out_dir, dump, 120, &[])?;
    let v: serde_json::Value = serde_json::from_str(out.stdout.trim())
        .with_context(|| format!("test output: {}", out.stdout))?;
    // Steps at t = 0, 0.01, ..., sim_time_s.
    let steps = (v["scenarios"][0]["sim_time_s"].as_f64().unwrap_or(0.0) / 0.01).round() as u64 + 1;
    ensure!(steps >= 200, "{v}");
    // The 0.1 s messages go once every 10 steps: slots at t = 0, 0.1, ..., 2.0 s.
    let slots = steps.div_ceil(10);
    let (mut rhs_f0, mut rhs_55, mut wbsd, mut gbsd) = (0u64, 0u64, 0u64, 0u64);
    let mut mss_lens = Vec::new();
    // The step of the last tick before each frame (the tick's first 4 bytes, little endian):
    // a 0.05 s delay moves Rear Hitch Status 5 steps later than the undelayed wheel speed.
    let mut tick: Option<u32> = None;
    let (mut rhs_steps, mut wbsd_steps) = (Vec::new(), Vec::new());
    for l in &lines {
        let data = l.frame.split_once('#').map_or("", |(_, d)| d);
        match sa_pgn(&l.frame) {
            Some((0xF0, 0xFF11)) => {
                tick = (data.len() >= 8)
                    .then(|| u32::from_str_radix(&data[..8], 16).ok())
                    .flatten()
                    .map(u32::swap_bytes);
            }
            Some((0xF0, 65093)) => rhs_f0 += 1,
            Some((0x55, 65093)) => {
                rhs_55 += 1;
                rhs_steps.extend(tick);
            }
            Some((0xF0, 65096)) => {
                wbsd += 1;
                wbsd_steps.extend(tick);
            }
            Some((0xF0, 65097)) => gbsd += 1,
            Some((0xF0, 61474)) => mss_lens.push(data.len() / 2),
            _ => {}
        }
    }
    let residues = |xs: &[u32]| {
        let mut r: Vec<u32> = xs.iter().map(|s| s % 10).collect();
        r.sort_unstable();
        r.dedup();
        r
    };
    let (rr, rw) = (residues(&rhs_steps), residues(&wbsd_steps));
    ensure!(
        rr.len() == 1 && rw.len() == 1 && rr[0] == (rw[0] + 5) % 10,
        "steps of the last tick before each frame mod 10: Rear Hitch Status {rr:?}, wheel speed {rw:?}"
    );
    ensure!(
        gbsd == 2 * slots,
        "ground speed: {gbsd} frames, {slots} slots"
    );
    ensure!(
        mss_lens.len() as u64 == slots && mss_lens.iter().all(|&n| n == 4),
        "MachineSelectedSpeed lengths {mss_lens:?}"
    );
    // The last slot's frame is still held by the delay when the run ends.
    ensure!(
        rhs_f0 == 0 && (slots - 1..=slots).contains(&rhs_55),
        "Rear Hitch Status: {rhs_f0} from 0xF0, {rhs_55} from 0x55, {slots} slots"
    );
    // Frames 3, 6, 9, ... of the window dropped.
    ensure!(
        wbsd == slots - slots / 3,
        "Wheel-based speed: {wbsd} of {slots} slots (expected {})",
        slots - slots / 3
    );
    // The recording holds the two fault windows as events.
    let rec = out_dir.join("faults.mcap");
    let r = hitchbench_record::RecordingReader::open(&rec)?;
    let mut started = Vec::new();
    r.for_each_message(&["/run/events"], |m| {
        if let Ok(e) = serde_json::from_slice::<serde_json::Value>(&m.data)
            && e["kind"] == "fault_injected"
        {
            started.push(e["detail"].as_str().unwrap_or("").to_string());
        }
    });
    ensure!(
        started
            .iter()
            .any(|d| d.starts_with("rhs from 0x55 started"))
            && started
                .iter()
                .any(|d| d.starts_with("wbsd every 3rd started")),
        "{started:?}"
    );
    Ok(())
}

/// `hitchbench test --json --iface` of `scenario` (with `extra` arguments) into `out_dir`,
/// waited for up to `timeout_s`; then candump's lines. Fails with the run's output unless it
/// passed.
fn test_on_vcan(
    env: &Env,
    scenario: &std::path::Path,
    out_dir: &std::path::Path,
    dump: crate::harness::Candump,
    timeout_s: u64,
    extra: &[&str],
) -> Result<(crate::harness::TextOutput, Vec<crate::harness::LogLine>)> {
    let mut run = Background::new(
        "hitchbench test",
        env.command(&env.hitchbench)
            .args(["test", "--json", "--iface", &env.iface])
            .args(extra)
            .arg("--out-dir")
            .arg(out_dir)
            .arg(scenario)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .context("spawn hitchbench test")?,
    );
    let out = run.wait_with_output(Duration::from_secs(timeout_s))?;
    std::thread::sleep(Duration::from_millis(500));
    let (lines, drops) = dump.stop_counting_drops()?;
    ensure!(
        out.status.success(),
        "hitchbench test failed ({}): {}\n{}",
        out.status,
        out.stderr,
        out.stdout
    );
    // An exact count needs every frame: candump's socket must not have overflowed.
    ensure!(
        drops == 0,
        "candump dropped {drops} frames (its socket queue overflowed)"
    );
    Ok((out, lines))
}

/// A captured frame: (step, source address, PGN, data hex).
type StepFrame = (u32, u8, u32, String);

/// candump lines grouped by step: the frames after the lockstep tick of step k (the tick's
/// first 4 bytes, little endian) are those the plant sent for step k + 1. Returns, per line,
/// (step, source address, PGN, data hex), and the tick steps seen.
fn by_step(lines: &[crate::harness::LogLine]) -> (Vec<StepFrame>, Vec<u32>) {
    let mut step = 0u32;
    let mut out = Vec::new();
    let mut ticks = Vec::new();
    for l in lines {
        let data = l.frame.split_once('#').map_or("", |(_, d)| d).to_string();
        match sa_pgn(&l.frame) {
            Some((0xF0, 0xFF11)) => {
                if let Some(k) = (data.len() >= 8)
                    .then(|| u32::from_str_radix(&data[..8], 16).ok())
                    .flatten()
                    .map(u32::swap_bytes)
                {
                    ticks.push(k);
                    step = k + 1;
                }
            }
            Some((sa, pgn)) => out.push((step, sa, pgn, data)),
            None => out.push((step, 0, 0, l.frame.clone())),
        }
    }
    (out, ticks)
}

fn byte_of(data: &str, i: usize) -> Option<u8> {
    data.get(2 * i..2 * i + 2)
        .and_then(|h| u8::from_str_radix(h, 16).ok())
}

fn events_of(rec: &std::path::Path) -> Result<Vec<(String, String)>> {
    Ok(events_at(rec)?
        .into_iter()
        .map(|(_, k, d)| (k, d))
        .collect())
}

/// Bus faults through the real kernel (issue 16 item 3): the link set down and up over
/// rtnetlink, a babbling node, error frames; and the frame and signal faults not covered by
/// the case above (corrupted bits, reorder, a signal offset). candump is the observer.
fn bus_and_bit_faults_on_vcan_show_in_candump(env: &Env) -> Result<()> {
    let scenario = env.work_dir.join("bus.toml");
    std::fs::write(
        &scenario,
        "[scenario]\nduration_s = 3.0\n\n\
         [[fault]]\nname = \"babble\"\nkind = \"babbling_node\"\nid = 0x100\nrate_hz = 1000.0\n\
         from_s = 0.2\nto_s = 0.4\n\n\
         [[fault]]\nname = \"gbsd byte 7\"\nkind = \"corrupt_bits\"\n\
         message = \"GroundBasedSpeedDistance\"\nmask = \"0xFF00000000000000\"\n\
         from_s = 0.5\nto_s = 0.7\n\n\
         [[fault]]\nname = \"rhs late by one\"\nkind = \"reorder\"\nmessage = \"RearHitchStatus\"\n\
         from_s = 0.5\nto_s = 0.7\n\n\
         [[fault]]\nname = \"down\"\nkind = \"bus_down\"\nfrom_s = 1.0\nto_s = 1.5\n\n\
         [[fault]]\nname = \"errors\"\nkind = \"error_frames\"\nclass = \"protocol\"\n\
         rate_hz = 100.0\nfrom_s = 2.0\nto_s = 2.2\n\n\
         [[fault]]\nname = \"speed +1\"\nkind = \"offset\"\nsignal = \"wheel_speed_mps\"\n\
         value = 1.0\nfrom_s = 2.4\nto_s = 2.6\n\n\
         [[fault]]\nname = \"mss drop 2\"\nkind = \"drop\"\nmessage = \"MachineSelectedSpeed\"\n\
         count = 2\nfrom_s = 0.75\nto_s = 0.95\n\n\
         [[fault]]\nname = \"mss stop\"\nkind = \"stop_sending\"\n\
         message = \"MachineSelectedSpeed\"\nfrom_s = 2.65\nto_s = 2.85\n\n\
         [[check]]\nkind = \"event\"\nevent = \"fault_injected\"\n",
    )?;
    // Plant frames of PGNs 65093/65096/65097 and the tick, the babbler's 0x100 and error
    // frames (error mask: every class); through the outage, counting its own drops.
    let dump = env.candump_through_outages(
        &[
            "00FE4500:00FFFF00",
            "00FE4800:00FFFF00",
            "00FE4900:00FFFF00",
            "00F02200:00FFFF00",
            "00FF11F0:00FFFFFF",
            "100:7FF",
            "#FFFFFFFF",
        ],
        "candump.log",
    )?;
    let out_dir = env.work_dir.join("rec");
    let (_, lines) = test_on_vcan(env, &scenario, &out_dir, dump, 180, &[])?;
    let (frames, ticks) = by_step(&lines);
    // Babbling node: one frame per 1 ms of simulated time from 0.2 s, while the window is open
    // (steps 20..=39): floor(0.19 * 1000) + 1.
    let babble = lines.iter().filter(|l| l.frame.starts_with("100#")).count();
    ensure!(
        babble == 191,
        "babbling node: {babble} frames of 0x100, expected 191"
    );
    // Error frames: CAN_ERR_FLAG | CAN_ERR_PROT, one per 10 ms from 2.0 s (steps 200..=219).
    let errors = lines
        .iter()
        .filter(|l| l.frame.starts_with("20000008#"))
        .count();
    ensure!(errors == 20, "error frames: {errors}, expected 20");
    // Link down for steps 100..=149: no tick of those steps reached the bus, the ones around
    // it did.
    ensure!(
        ticks.contains(&99) && ticks.contains(&150),
        "ticks around the outage missing: {:?}",
        &ticks[..ticks.len().min(5)]
    );
    let lost: Vec<u32> = ticks
        .iter()
        .copied()
        .filter(|k| (100..150).contains(k))
        .collect();
    ensure!(
        lost.is_empty(),
        "ticks of steps in the outage on the bus: {lost:?}"
    );
    // Corrupted bits: byte 7 of ground speed flipped in steps 50..=69 (slots 50, 60), as it is
    // in the other slots.
    let gbsd: Vec<(u32, u8)> = frames
        .iter()
        .filter(|f| f.1 == 0xF0 && f.2 == 65097)
        .filter_map(|f| byte_of(&f.3, 7).map(|b| (f.0, b)))
        .collect();
    let normal: Vec<u8> = gbsd
        .iter()
        .filter(|(k, _)| !(50..70).contains(k))
        .map(|x| x.1)
        .collect();
    let flipped: Vec<u8> = gbsd
        .iter()
        .filter(|(k, _)| (50..70).contains(k))
        .map(|x| x.1)
        .collect();
    ensure!(
        !normal.is_empty()
            && normal.iter().all(|b| *b == normal[0])
            && flipped.len() == 2
            && flipped.iter().all(|b| *b == normal[0] ^ 0xFF),
        "ground speed byte 7: {flipped:02X?} in the window, {:02X?}.. outside",
        &normal[..normal.len().min(3)]
    );
    // Reorder: in its window Rear Hitch Status comes one frame later in its step's frames than
    // outside it.
    let pos_in_step = |k: u32| -> Option<usize> {
        frames
            .iter()
            .filter(|f| f.0 == k && f.1 == 0xF0)
            .position(|f| f.2 == 65093)
    };
    let (before, inside) = (pos_in_step(40), pos_in_step(60));
    ensure!(
        before.is_some() && inside == before.map(|p| p + 1),
        "Rear Hitch Status position in its step: {before:?} at 0.4 s, {inside:?} at 0.6 s"
    );
    // Offset: wheel speed +1 m/s in steps 240..=259 (slots 240, 250), raw 0.001 m/s per bit.
    // The tractor is still speeding up there, so the reference is the straight line through
    // the slots just outside (230, 260): within 0.025 m/s of it after taking the 1 m/s off.
    let speed = |k: u32| -> Option<f64> {
        frames
            .iter()
            .find(|f| f.0 == k && f.1 == 0xF0 && f.2 == 65096)
            .and_then(|f| Some(f64::from(byte_of(&f.3, 0)?) + 256.0 * f64::from(byte_of(&f.3, 1)?)))
    };
    let (s230, s240, s250, s260) = (speed(230), speed(240), speed(250), speed(260));
    let ok = matches!((s230, s240, s250, s260), (Some(a), Some(b), Some(c), Some(d))
        if (b - 1000.0 - (a + (d - a) / 3.0)).abs() <= 25.0
            && (c - 1000.0 - (a + 2.0 * (d - a) / 3.0)).abs() <= 25.0);
    ensure!(
        ok,
        "wheel speed raw at 2.3/2.4/2.5/2.6 s: {s230:?} {s240:?} {s250:?} {s260:?}"
    );
    // Drop (the first 2 frames of the window: slots 80, 90) and stop sending (slots 270, 280)
    // of MachineSelectedSpeed (0.1 s), the slots around them sent.
    let mss = |k: u32| {
        frames
            .iter()
            .any(|f| f.0 == k && f.1 == 0xF0 && f.2 == 61474)
    };
    let seen: Vec<(u32, bool)> = [70, 80, 90, 100, 260, 270, 280, 290]
        .into_iter()
        .map(|k| (k, mss(k)))
        .collect();
    ensure!(
        seen.iter()
            .all(|&(k, s)| s == !matches!(k, 80 | 90 | 270 | 280)),
        "MachineSelectedSpeed in the slots (step, sent): {seen:?}"
    );
    // The recording: the link changes and the error frames the plant's socket saw.
    let ev = events_of(&out_dir.join("bus.mcap"))?;
    let has = |kind: &str, pat: &str| ev.iter().any(|(k, d)| k == kind && d.contains(pat));
    ensure!(
        has("fault_injected", "set down (rtnetlink)")
            && has("fault_injected", "set up (rtnetlink)")
            && has("fault", "CAN error frame"),
        "events: {ev:?}"
    );
    Ok(())
}

/// The emulated ECU on its own socket killed and restarted by the scenario's timeline on vcan
/// (issue 16 items 2-3): its frames stop, the plant times out, the restarted ECU claims its
/// address again (J1939-81) before it answers; an operator entry after the restart reaches it.
fn ecu_reboot_and_operator_timeline_on_vcan(env: &Env) -> Result<()> {
    reboot_on_vcan(env, &[]).map(drop)
}

/// The same timeline with the emulated ECU as its own process (`--ecu-process`): the kill is
/// SIGKILL of that process, the start a new process (another pid) that claims 0x80 again, and
/// the raise reaches the new process through its standard input. The bench records each
/// process's start, kill and exit status; the kernel's claim frames in candump show the
/// restart independently.
fn ecu_process_killed_and_restarted_on_vcan(env: &Env) -> Result<()> {
    let ev = reboot_on_vcan(env, &["--ecu-process"])?;
    check_process_events(&ev)
}

/// The bench's record of its ECU processes (`ev`: the recording's events): two with different
/// pids, the first killed by signal 9, the second stopped cleanly at the end, none died alone.
fn check_process_events(ev: &[(String, String)]) -> Result<()> {
    let info: Vec<&str> = ev
        .iter()
        .filter(|(k, _)| k == "info")
        .map(|(_, d)| d.as_str())
        .collect();
    let pid_of = |d: &str, pat: &str| -> Option<u32> {
        d.strip_prefix("ECU process ")?
            .split_once(' ')
            .filter(|(_, rest)| rest.starts_with(pat))?
            .0
            .parse()
            .ok()
    };
    let started: Vec<u32> = info.iter().filter_map(|d| pid_of(d, "started")).collect();
    let killed: Vec<(u32, &str)> = info
        .iter()
        .filter_map(|d| pid_of(d, "killed with SIGKILL").map(|p| (p, *d)))
        .collect();
    let stopped: Vec<(u32, &str)> = info
        .iter()
        .filter_map(|d| pid_of(d, "stopped at the end").map(|p| (p, *d)))
        .collect();
    for d in &info {
        eprintln!("event: {d}");
    }
    ensure!(
        started.len() == 2 && started[0] != started[1],
        "two ECU processes with different pids expected: {info:?}"
    );
    ensure!(
        killed.len() == 1 && killed[0].0 == started[0] && killed[0].1.contains("SIGKILL)"),
        "the first process killed by signal 9: {info:?}"
    );
    ensure!(
        stopped.len() == 1 && stopped[0].0 == started[1] && stopped[0].1.contains("exit status: 0"),
        "the second process stopped cleanly at the end: {info:?}"
    );
    ensure!(
        !info.iter().any(|d| d.contains("exited by itself")),
        "an ECU process died on its own: {info:?}"
    );
    Ok(())
}

/// Work at 0 s, the ECU killed at 1 s and started at 2 s, a raise at 3 s: an `ecu_timeout`
/// after the kill, and the raised hitch commanded within 1.5 s of the raise.
const REBOOT_SCENARIO: &str = "[scenario]\nduration_s = 5.0\n\n\
     [[timeline]]\nname = \"work\"\nat_s = 0.0\noperator = { request = \"work\" }\n\n\
     [[timeline]]\nname = \"kill\"\nat_s = 1.0\necu = \"kill\"\n\n\
     [[timeline]]\nname = \"start\"\nat_s = 2.0\necu = \"start\"\n\n\
     [[timeline]]\nname = \"raise\"\nat_s = 3.0\noperator = { request = \"transport\" }\n\n\
     [[check]]\nkind = \"event\"\nevent = \"ecu_timeout\"\nafter = \"kill\"\nfor_s = 1.0\n\n\
     [[check]]\nkind = \"reach\"\nsignal = \"hitch_command\"\nop = \">=\"\nvalue = 0.95\n\
     within_s = 1.5\nafter = \"raise\"\n";

/// An ECU reboot and an operator raise on vcan (`extra`: more `hitchbench test` arguments);
/// returns the recording's events.
fn reboot_on_vcan(env: &Env, extra: &[&str]) -> Result<Vec<(String, String)>> {
    let scenario = env.work_dir.join("reboot.toml");
    std::fs::write(&scenario, REBOOT_SCENARIO)?;
    // Everything the ECU (0x80) sends, and the plant's tick.
    let dump = env.candump(&["00000080:000000FF", "00FF11F0:00FFFFFF"], "candump.log")?;
    let out_dir = env.work_dir.join("rec");
    let (_, lines) = test_on_vcan(env, &scenario, &out_dir, dump, 240, extra)?;
    let (frames, _) = by_step(&lines);
    let ecu: Vec<(u32, u32)> = frames
        .iter()
        .filter(|f| f.1 == 0x80)
        .map(|f| (f.0, f.2))
        .collect();
    // Address claims (PGN 60928) from 0x80: at the start and after the restart (step >= 200).
    let claims: Vec<u32> = ecu.iter().filter(|f| f.1 == 60928).map(|f| f.0).collect();
    ensure!(
        claims.iter().any(|k| *k < 100) && claims.iter().any(|k| *k >= 200),
        "address claims of 0x80 at steps {claims:?}"
    );
    // No ECU frame while it is dead (after the kill at step 100, before the restart at 200).
    let dead: Vec<&(u32, u32)> = ecu.iter().filter(|f| (102..200).contains(&f.0)).collect();
    ensure!(dead.is_empty(), "ECU frames while it was killed: {dead:?}");
    // Commands (anything but the claim) before the kill and after the restart.
    let cmds = |r: std::ops::Range<u32>| {
        ecu.iter()
            .filter(|f| f.1 != 60928 && r.contains(&f.0))
            .count()
    };
    ensure!(
        cmds(0..100) > 50 && cmds(200..500) > 50,
        "ECU commands: {} before the kill, {} after the restart",
        cmds(0..100),
        cmds(200..500)
    );
    let ev = events_of(&out_dir.join("reboot.mcap"))?;
    let has = |kind: &str, pat: &str| ev.iter().any(|(k, d)| k == kind && d.contains(pat));
    ensure!(
        has("fault_injected", "kill started")
            && has("fault_injected", "start ended")
            && has("operator", "raise: ")
            && has("ecu_timeout", ""),
        "events: {ev:?}"
    );
    Ok(ev)
}

/// The reboot timeline in real time (`--realtime --ecu-process`): the ECU process answers at
/// its own period, not to a tick. candump's wall-clock stamps are set against the bench's
/// events (same clock in the VM): 0x80 claims its address at the start and again after the
/// start, sends nothing from its SIGKILL until the start, and commands before the kill and
/// after the restart; the scenario's checks pass and the processes are recorded as in
/// lockstep.
fn ecu_process_killed_and_restarted_in_real_time_on_vcan(env: &Env) -> Result<()> {
    let scenario = env.work_dir.join("reboot.toml");
    std::fs::write(&scenario, REBOOT_SCENARIO)?;
    let dump = env.candump_counting_drops(&["00000080:000000FF"], "candump.log")?;
    let out_dir = env.work_dir.join("rec");
    let (out, lines) = test_on_vcan(
        env,
        &scenario,
        &out_dir,
        dump,
        240,
        &["--ecu-process", "--realtime"],
    )?;
    let v: serde_json::Value = serde_json::from_str(&out.stdout).context("test --json")?;
    let r = &v["scenarios"][0];
    ensure!(
        r["passed"] == true && r["checks"].as_array().is_some_and(|c| c.len() == 2),
        "scenario: {r}"
    );
    // Real time: 5 s of simulated time took at least as much wall time.
    ensure!(
        r["wall_s"].as_f64().is_some_and(|w| w >= 4.9),
        "5 s scenario in {} s wall",
        r["wall_s"]
    );
    let ev = events_at(&out_dir.join("reboot.mcap"))?;
    let at = |kind: &str, pat: &str| {
        ev.iter()
            .find(|(_, k, d)| k == kind && d.contains(pat))
            .map(|(t, _, _)| *t)
            .with_context(|| format!("no {kind} event with {pat:?}: {ev:?}"))
    };
    at("start", "realtime clock")?;
    let (t_kill, t_start) = (
        at("fault_injected", "kill started")?,
        at("fault_injected", "start ended")?,
    );
    // The supervisor's SIGKILL, shortly after the timeline's kill.
    let t_killed = at("info", "killed with SIGKILL")?;
    let wall = |a: f64, b: f64| (b - a - 1.0).abs() < 0.5;
    ensure!(
        wall(t_kill, t_start),
        "kill at {t_kill:.3} s, start at {t_start:.3} s (unix): not 1 s of wall time apart"
    );
    // (time, PGN) of 0x80's frames.
    let ecu: Vec<(f64, u32)> = lines
        .iter()
        .filter_map(|l| sa_pgn(&l.frame).map(|(_, pgn)| (l.timestamp_s, pgn)))
        .collect();
    let claims: Vec<f64> = ecu.iter().filter(|f| f.1 == 60928).map(|f| f.0).collect();
    let cmds = |a: f64, b: f64| {
        ecu.iter()
            .filter(|f| f.1 != 60928 && f.0 > a && f.0 < b)
            .count()
    };
    ensure!(
        claims.iter().any(|t| *t < t_kill) && claims.iter().any(|t| *t >= t_start),
        "0x80 claims at {claims:?}, kill at {t_kill:.3}, start at {t_start:.3}"
    );
    let dead = cmds(t_killed, t_start);
    ensure!(
        t_killed >= t_kill && t_killed < t_start && dead == 0,
        "{dead} ECU frames between the SIGKILL at {t_killed:.3} s and the start at {t_start:.3} s"
    );
    let first = ecu.first().map_or(t_kill, |f| f.0);
    let last = ecu.last().map_or(t_start, |f| f.0);
    ensure!(
        cmds(first, t_kill) >= 5 && cmds(t_start, last + 1.0) >= 5,
        "ECU commands: {} before the kill, {} after the restart",
        cmds(first, t_kill),
        cmds(t_start, last + 1.0)
    );
    let kinds: Vec<(String, String)> = ev.into_iter().map(|(_, k, d)| (k, d)).collect();
    ensure!(
        kinds.iter().any(|(k, _)| k == "ecu_timeout"),
        "no ecu_timeout: {kinds:?}"
    );
    check_process_events(&kinds)
}

/// The recording's events with their log times (unix seconds).
fn events_at(rec: &std::path::Path) -> Result<Vec<(f64, String, String)>> {
    let r = hitchbench_record::RecordingReader::open(rec)?;
    let mut out = Vec::new();
    r.for_each_message(&["/run/events"], |m| {
        if let Ok(e) = serde_json::from_slice::<serde_json::Value>(&m.data) {
            out.push((
                m.log_time_ns as f64 * 1e-9,
                e["kind"].as_str().unwrap_or("").to_string(),
                e["detail"].as_str().unwrap_or("").to_string(),
            ));
        }
    });
    Ok(out)
}

/// The standard suite (bench-configs/scenarios) on vcan: one case per shipped scenario, so that
/// each stays within nextest's limit in the TCG VM (the whole suite in one run did not).
/// Each case first checks that every shipped scenario has its case here.
macro_rules! standard_suite {
    ($($f:ident => $stem:literal),* $(,)?) => {
        $(fn $f(env: &Env) -> Result<()> {
            shipped_scenario_on_vcan(env, $stem)
        })*
        fn standard_suite_cases() -> Vec<Case> {
            vec![$(Case {
                name: concat!("scenario::standard_suite_", stringify!($f), "_on_vcan"),
                run: $f,
            }),*]
        }
        /// The scenarios of the standard suite that have a vcan case.
        const STANDARD_SUITE: &[&str] = &[$($stem),*];
    };
}

standard_suite! {
    bus_down_up => "bus-down-up",
    draft_sensor_offset_drift => "draft-sensor-offset-drift",
    ecu_reboot => "ecu-reboot",
    hard_spot => "hard-spot",
    headland_cycle => "headland-cycle",
    hitch_status_loss => "hitch-status-loss",
    radar_loss => "radar-loss",
    stone_strike => "stone-strike",
    wheel_speed_freeze => "wheel-speed-freeze",
}

/// A shipped scenario (`stem`.toml of bench-configs/scenarios) run by `hitchbench test --iface`
/// through the real kernel, the emulated ECU on its own socket: every check passes, as in
/// process. The scenario and its run file are copied as they are, except the run file's
/// answer timeout (5 s for the TCG VM, whose round trips stall now and then; the shipped
/// 0.05 s is for a real machine) and the paths (absolute, to the repository's files).
fn shipped_scenario_on_vcan(env: &Env, stem: &str) -> Result<()> {
    let repo = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("bench-configs");
    let suite = env.work_dir.join("scenarios");
    let runs = env.work_dir.join("runs");
    let mut shipped: Vec<String> = std::fs::read_dir(repo.join("scenarios"))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "toml"))
        .filter_map(|p| Some(p.file_stem()?.to_string_lossy().into_owned()))
        .collect();
    shipped.sort();
    ensure!(
        shipped == STANDARD_SUITE,
        "shipped scenarios {shipped:?}, vcan cases for {STANDARD_SUITE:?}"
    );
    std::fs::create_dir_all(&suite)?;
    std::fs::create_dir_all(&runs)?;
    // Paths of the copies: `../X` to the repository's file, except the scenario's run file.
    let absolute = |text: &str| text.replace("\"../", &format!("\"{}/", repo.display()));
    let run_text = std::fs::read_to_string(repo.join("runs/default.toml"))?;
    let mut replaced = 0;
    let run_file: String = run_text
        .lines()
        .map(|l| {
            if l.starts_with("lockstep_answer_timeout_s") {
                replaced += 1;
                "lockstep_answer_timeout_s = 5.0\n".to_string()
            } else {
                format!("{}\n", absolute(l))
            }
        })
        .collect();
    ensure!(
        replaced == 1,
        "runs/default.toml has no lockstep_answer_timeout_s line"
    );
    std::fs::write(runs.join("default.toml"), run_file)?;
    let own_run = format!("\"{}/runs/default.toml\"", repo.display());
    let file = format!("{stem}.toml");
    let text = absolute(&std::fs::read_to_string(
        repo.join("scenarios").join(&file),
    )?);
    ensure!(text.contains(&own_run), "{file}: not on runs/default.toml");
    let scenario = suite.join(&file);
    std::fs::write(
        &scenario,
        text.replace(&own_run, "\"../runs/default.toml\""),
    )?;
    // Only the plant's tick, so that candump's capture stays small; counting its drops (a
    // default receive buffer overflowed in the loaded VM: 717 of 7133 ticks lost) and going on
    // through a link outage.
    let dump = env.candump_through_outages(&["00FF11F0:00FFFFFF"], "candump.log")?;
    let out_dir = env.work_dir.join("rec");
    let (out, lines) = test_on_vcan(env, &scenario, &out_dir, dump, 540, &[])?;
    let v: serde_json::Value = serde_json::from_str(&out.stdout).context("test --json")?;
    let results = v["scenarios"].as_array().context("scenarios")?;
    ensure!(results.len() == 1, "one scenario expected: {}", out.stdout);
    let r = &results[0];
    ensure!(r["name"] == stem, "ran {}, not {stem}", r["name"]);
    let checks = r["checks"].as_array().context("checks")?;
    ensure!(!checks.is_empty(), "{stem}: no checks");
    for c in checks {
        ensure!(c["passed"] == true, "{stem}: failed check {c}");
    }
    let rec = std::path::PathBuf::from(r["recording"].as_str().unwrap_or(""));
    ensure!(rec.is_file(), "no recording {}", rec.display());
    ensure!(r["passed"] == true, "{stem}: not passed: {r}");
    // The run went over the bus: candump (no frame dropped, see test_on_vcan) saw the plant's
    // lockstep tick of every 10 ms step, in order; steps only go missing while a scenario
    // holds the link down (the plant's frames are not sent then).
    let (_, ticks) = by_step(&lines);
    let sim_s = r["sim_time_s"].as_f64().unwrap_or(0.0);
    let steps = (sim_s / 0.01).round() as u32;
    let link_down = events_of(&rec)?
        .iter()
        .any(|(k, d)| k == "fault_injected" && d.contains("set down"));
    let gaps = ticks.windows(2).filter(|w| w[1] != w[0] + 1).count();
    eprintln!(
        "{stem}: {} checks passed, {sim_s:.1} s simulated in {:.1} s wall, {} ticks seen \
         ({gaps} gaps, link down: {link_down})",
        checks.len(),
        r["wall_s"].as_f64().unwrap_or(0.0),
        ticks.len()
    );
    ensure!(
        ticks.windows(2).all(|w| w[1] > w[0]) && ticks.last().is_some_and(|k| k + 1 >= steps),
        "candump's ticks on {} not in order up to step {steps}: {} ticks, last {:?}",
        env.iface,
        ticks.len(),
        ticks.last()
    );
    ensure!(
        link_down || gaps == 0,
        "candump missed {gaps} runs of ticks with the link up",
    );
    Ok(())
}
