//! vcan cases of replay (issue 6): `hitchbench replay` onto a real kernel CAN stack, captured by
//! `candump -L`; the exported candump log played by `canplayer`.

use std::path::Path;
use std::time::Duration;

use anyhow::{Context, Result, ensure};
use hitchbench_record::{CanDirection, RecordingReader};

use crate::harness::{Case, Env};

#[path = "../replay_common/mod.rs"]
mod common;

pub fn cases() -> Vec<Case> {
    vec![
        Case {
            name: "replay::candump_captures_replay_equal_to_recording",
            run: candump_captures_replay_equal_to_recording,
        },
        Case {
            name: "replay::canplayer_replays_exported_log",
            run: canplayer_replays_exported_log,
        },
        Case {
            name: "replay::partial_replay_sends_frames_up_to_the_damage",
            run: partial_replay_sends_frames_up_to_the_damage,
        },
    ]
}

fn s(p: &Path) -> Result<&str> {
    p.to_str().context("non-UTF-8 path")
}

fn candump_frames(lines: &[crate::harness::LogLine]) -> Vec<String> {
    lines.iter().map(|l| l.frame.clone()).collect()
}

fn candump_captures_replay_equal_to_recording(env: &Env) -> Result<()> {
    let rec = env.work_dir.join("rec.mcap");
    let out_rec = env.work_dir.join("replayed.mcap");
    // 300 frames every 10 ms: 3 s at 1x.
    let frames = common::sample_frames(300, 10);
    common::write_recording(&rec, &frames, 50);
    let want: Vec<String> = frames.iter().map(common::candump_frame).collect();

    let mut dump = env.candump(&[], "candump.log")?;
    let out = env.run_ok(env.command(&env.hitchbench).args([
        "replay",
        s(&rec)?,
        "--iface",
        &env.iface,
        "--record",
        s(&out_rec)?,
    ]))?;
    let stdout = String::from_utf8_lossy(&out.stdout);
    dump.wait_for_lines(want.len(), Duration::from_secs(30))?;
    let lines = dump.stop()?;
    ensure!(
        candump_frames(&lines) == want,
        "candump captured {} frames that differ from the recording's {}: first {:?} vs {:?}",
        lines.len(),
        want.len(),
        lines.first(),
        want.first()
    );
    // The figures the issue asks for: printed, not asserted (timing in a VM varies).
    let timing = stdout
        .lines()
        .find(|l| l.starts_with("timing error vs schedule"))
        .context(format!("replay printed no timing line: {stdout}"))?;
    println!(
        "replay 1x on {} ({} frames): {timing}",
        env.iface,
        want.len()
    );
    // Inter-frame intervals as candump's kernel timestamps saw them, against the recording's.
    let mut dev: Vec<f64> = lines
        .windows(2)
        .zip(frames.windows(2))
        .map(|(l, f)| {
            let got = l[1].timestamp_s - l[0].timestamp_s;
            let want = (f[1].log_time_ns - f[0].log_time_ns) as f64 * 1e-9;
            (got - want).abs()
        })
        .collect();
    dev.sort_by(f64::total_cmp);
    let pct = |p: f64| dev[((p * dev.len() as f64).ceil() as usize).clamp(1, dev.len()) - 1];
    println!(
        "candump inter-frame interval error: p50 {:.1} us, p99 {:.1} us, max {:.1} us",
        pct(0.5) * 1e6,
        pct(0.99) * 1e6,
        pct(1.0) * 1e6
    );
    // --record: the sent frames, in order, on /can/tx of a new recording.
    let r = RecordingReader::open(&out_rec)?;
    let sent: Vec<String> = r
        .can_frames(&[CanDirection::Tx])?
        .iter()
        .map(|f| {
            let w = common::Written {
                direction: CanDirection::Tx,
                log_time_ns: f.log_time_ns,
                id: f.frame.id,
                extended: f.frame.extended,
                data: f.frame.data().to_vec(),
            };
            common::candump_frame(&w)
        })
        .collect();
    ensure!(
        sent == want,
        "--record holds {} frames that differ from the sent ones",
        sent.len()
    );
    Ok(())
}

fn canplayer_replays_exported_log(env: &Env) -> Result<()> {
    let rec = env.work_dir.join("rec.mcap");
    let log = env.work_dir.join("export.log");
    let frames = common::sample_frames(100, 5);
    common::write_recording(&rec, &frames, 0);
    env.run_ok(env.command(&env.hitchbench).args([
        "export",
        s(&rec)?,
        "--format",
        "candump",
        "--iface",
        &env.iface,
        "--out",
        s(&log)?,
    ]))?;
    let want: Vec<String> = frames.iter().map(common::candump_frame).collect();
    let mut dump = env.candump(&[], "candump.log")?;
    env.run_ok(env.command("canplayer").args(["-I", s(&log)?]))?;
    dump.wait_for_lines(want.len(), Duration::from_secs(30))?;
    let lines = dump.stop()?;
    ensure!(
        candump_frames(&lines) == want,
        "canplayer replayed {} frames that differ from the exported {}: {:?}",
        lines.len(),
        want.len(),
        lines.iter().zip(&want).find(|(l, w)| &l.frame != *w)
    );
    Ok(())
}

fn partial_replay_sends_frames_up_to_the_damage(env: &Env) -> Result<()> {
    let rec = env.work_dir.join("rec.mcap");
    let frames = common::sample_frames(200, 2);
    common::write_recording(&rec, &frames, 20);
    let bytes = std::fs::read(&rec)?;
    let trunc = env.work_dir.join("truncated.mcap");
    std::fs::write(&trunc, bytes.get(..bytes.len() / 2).context("cut")?)?;
    let refused = env
        .command(&env.hitchbench)
        .args(["replay", s(&trunc)?, "--iface", &env.iface])
        .output()?;
    let err = String::from_utf8_lossy(&refused.stderr);
    ensure!(
        !refused.status.success() && err.contains("--partial") && err.contains("at byte"),
        "a truncated recording must be refused with the damage and the --partial hint: {err}"
    );
    let readable = RecordingReader::open_tolerant(&trunc)?
        .can_frames(&[CanDirection::Rx, CanDirection::Tx])?;
    ensure!(
        !readable.is_empty() && readable.len() < frames.len(),
        "the cut should leave a proper prefix, got {} of {}",
        readable.len(),
        frames.len()
    );
    let want: Vec<String> = frames[..readable.len()]
        .iter()
        .map(common::candump_frame)
        .collect();
    let mut dump = env.candump(&[], "candump.log")?;
    env.run_ok(env.command(&env.hitchbench).args([
        "replay",
        s(&trunc)?,
        "--iface",
        &env.iface,
        "--partial",
    ]))?;
    dump.wait_for_lines(want.len(), Duration::from_secs(30))?;
    std::thread::sleep(Duration::from_millis(200));
    let lines = dump.stop()?;
    ensure!(
        candump_frames(&lines) == want,
        "--partial replay sent {} frames, the readable part holds {}",
        lines.len(),
        want.len()
    );
    Ok(())
}
