//! Scenario cases (issue 16): `hitchbench test --iface` runs a scenario's frame faults in
//! virtual lockstep over a real vcan; candump (can-utils, an independent observer) shows the
//! frames as the faults left them, and the recording holds the fault windows as events.

use std::process::Stdio;
use std::time::Duration;

use anyhow::{Context, Result, ensure};

use crate::harness::{Background, Case, Env, sa_pgn};

pub fn cases() -> Vec<Case> {
    vec![Case {
        name: "scenario::frame_faults_on_vcan_show_in_candump",
        run: frame_faults_on_vcan_show_in_candump,
    }]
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
    let mut run = Background::new(
        "hitchbench test",
        env.command(&env.hitchbench)
            .args(["test", "--json", "--iface", &env.iface, "--out-dir"])
            .arg(&out_dir)
            .arg(&scenario)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .context("spawn hitchbench test")?,
    );
    let out = run.wait_with_output(Duration::from_secs(120))?;
    std::thread::sleep(Duration::from_millis(500));
    let lines = dump.stop()?;
    ensure!(
        out.status.success(),
        "hitchbench test failed ({}): {}\n{}",
        out.status,
        out.stderr,
        out.stdout
    );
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
