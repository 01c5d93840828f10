//! vcan cases of replay (issue 6): `hitchbench replay` onto a real kernel CAN stack, captured by
//! `candump -L`; the exported candump log played by `canplayer`.

use std::path::Path;
use std::process::Stdio;
use std::time::Duration;

use anyhow::{Context, Result, ensure};
use hitchbench_record::records::TOPIC_RUN_EVENTS;
use hitchbench_record::{CanDirection, RecordingReader};

use crate::harness::{Background, Case, Env};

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
            name: "replay::sigint_stops_replay_with_partial_stats_and_recording",
            run: sigint_stops_replay_with_partial_stats_and_recording,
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
    if let Some(detail) = stdout
        .lines()
        .find(|l| l.trim_start().starts_with("wake-up:"))
    {
        println!("replay 1x timing detail: {}", detail.trim());
    }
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

/// Ctrl-C during a replay: exit 0 after the current frame, the statistics of the frames sent so
/// far, exactly that prefix on the bus, and a finalised `--record` file holding it.
fn sigint_stops_replay_with_partial_stats_and_recording(env: &Env) -> Result<()> {
    let rec = env.work_dir.join("rec.mcap");
    let out_rec = env.work_dir.join("interrupted.mcap");
    // 3000 frames every 10 ms: 30 s at 1x, interrupted after the first few dozen.
    let frames = common::sample_frames(3000, 10);
    common::write_recording(&rec, &frames, 50);
    let want: Vec<String> = frames.iter().map(common::candump_frame).collect();

    let mut dump = env.candump(&[], "candump.log")?;
    let child = env
        .command(&env.hitchbench)
        .args([
            "replay",
            s(&rec)?,
            "--iface",
            &env.iface,
            "--record",
            s(&out_rec)?,
        ])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .context("spawn hitchbench replay")?;
    let mut replay = Background::new("hitchbench replay", child);
    dump.wait_for_lines(50, Duration::from_secs(60))?;
    replay.signal(libc::SIGINT)?;
    let out = replay.wait_with_output(Duration::from_secs(30))?;
    ensure!(
        out.status.success(),
        "replay after SIGINT exited with {}: {}{}",
        out.status,
        out.stdout,
        out.stderr
    );
    let line = out
        .stdout
        .lines()
        .find(|l| l.starts_with("replay interrupted by SIGINT: sent "))
        .context(format!("no interruption line in: {}", out.stdout))?;
    let counts = line
        .trim_start_matches("replay interrupted by SIGINT: sent ")
        .split_whitespace()
        .collect::<Vec<_>>();
    let (sent, total): (usize, usize) = match counts.as_slice() {
        [n, "of", m, ..] => (n.parse()?, m.parse()?),
        _ => anyhow::bail!("cannot read the counts in {line:?}"),
    };
    ensure!(
        total == want.len() && (50..want.len()).contains(&sent),
        "{line:?}: expected at least the 50 frames candump saw and fewer than all {}",
        want.len()
    );
    ensure!(
        out.stdout
            .lines()
            .any(|l| l.starts_with("timing error vs schedule")
                && l.ends_with(&format!("({sent} frames)"))),
        "the timing statistics should cover the {sent} sent frames: {}",
        out.stdout
    );

    // The bus saw exactly the first `sent` frames, in order (and nothing after the stop).
    dump.wait_for_lines(sent, Duration::from_secs(30))?;
    std::thread::sleep(Duration::from_millis(300));
    let lines = dump.stop()?;
    let got = candump_frames(&lines);
    ensure!(
        got == want[..sent],
        "candump captured {} frames, the replay says it sent {sent}; first difference: {:?}",
        got.len(),
        got.iter().zip(&want).position(|(g, w)| g != w)
    );

    // The --record file is complete (strict read) and holds the same prefix and the stop event.
    let r = RecordingReader::open(&out_rec).context("the interrupted --record file")?;
    let recorded: Vec<String> = r
        .can_frames(&[CanDirection::Tx])?
        .iter()
        .map(|f| {
            common::candump_frame(&common::Written {
                direction: CanDirection::Tx,
                log_time_ns: f.log_time_ns,
                id: f.frame.id,
                extended: f.frame.extended,
                data: f.frame.data().to_vec(),
            })
        })
        .collect();
    ensure!(
        recorded == want[..sent],
        "--record holds {} frames, {sent} were sent",
        recorded.len()
    );
    let stop_event = format!("replay interrupted after {sent} of {total} frames");
    let events: Vec<String> = r
        .messages(&[TOPIC_RUN_EVENTS])
        .iter()
        .map(|m| String::from_utf8_lossy(&m.data).into_owned())
        .collect();
    ensure!(
        events.iter().any(|e| e.contains(&stop_event)),
        "no {stop_event:?} event in /run/events: {events:?}"
    );
    println!("{line}");
    Ok(())
}
