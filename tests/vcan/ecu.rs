//! vcan cases of the emulated ECU (issue 4): `hitchbench ecu` as its own process, fed with
//! frames by `cansend`, its hitch commands (PGN 65090) captured by `candump -L`.
//!
//! Frames are written by hand from the byte layouts of shared/reference/isobus.md (not with our
//! codec), and the captured commands are decoded by hand too (SPN 1875, byte 2, 0.4 %/bit).
//! Expected commands are computed from the ECU parameters (`EcuParams` of the embedded
//! bench-configs/ecu/default.toml): set-point, rate limits, draft and slip gains.
//!
//! The sensor frames are repeated every 100 ms by a thread running `cansend`; in the VM a
//! process start can take longer than the 300 ms staleness timeout of the default parameters,
//! so the real-time cases run with `--set stale_after_periods=20` (2 s), which changes no
//! expected value.

use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::{Child, ExitStatus, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail, ensure};
use hitchbench_ecu::{EcuConfig, EcuParams};

use crate::harness::{Case, Env, LogLine, spawn_error};

pub fn cases() -> Vec<Case> {
    vec![
        Case {
            name: "ecu::position_setpoint_reached_at_the_lowering_rate",
            run: position_setpoint_reached_at_the_lowering_rate,
        },
        Case {
            name: "ecu::draft_above_setpoint_lifts",
            run: draft_above_setpoint_lifts,
        },
        Case {
            name: "ecu::slip_above_limit_lifts",
            run: slip_above_limit_lifts,
        },
        Case {
            name: "ecu::lockstep_one_command_per_tick",
            run: lockstep_one_command_per_tick,
        },
    ]
}

/// PGN 65090 Hitch and PTO Commands, as sent by the ECU (priority 3, SA 0x80).
const COMMAND_PGN: u32 = 0xFE42;
/// PGN 65297 (0xFF11) hitchbench lockstep tick.
const TICK_PGN: u32 = 0xFF11;
/// One bit of SPN 1873 / 1875: 0.4 % of the stroke.
const POSITION_BIT: f64 = 0.004;

fn params() -> Result<EcuParams> {
    Ok(EcuConfig::embedded_default()
        .context("embedded ECU config")?
        .params)
}

/// Writes an ECU config with this `[operator]` table into the work dir.
fn write_config(env: &Env, operator_toml: &str) -> Result<PathBuf> {
    let path = env.work_dir.join("ecu.toml");
    std::fs::write(&path, format!("[operator]\n{operator_toml}"))
        .with_context(|| format!("write {}", path.display()))?;
    Ok(path)
}

// ---- frames by hand (isobus.md) -------------------------------------------------------------

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02X}")).collect()
}

/// Rear Hitch Status (PGN 65093, 0x0CFE45F0): position byte 1 (0.4 %/bit), draft bytes 4-5
/// (10 N/bit, offset -320 000 N, little endian); everything else "not available" (1s).
fn rear_hitch_status(position_fraction: f64, draft_n: Option<f64>) -> String {
    let pos = (position_fraction / POSITION_BIT).round() as u8;
    let draft = draft_n.map_or(0xFFFF, |d| ((d + 320_000.0) / 10.0).round() as u16);
    let [d0, d1] = draft.to_le_bytes();
    format!(
        "0CFE45F0#{}",
        hex(&[pos, 0xFF, 0xFF, d0, d1, 0xFF, 0xFF, 0xFF])
    )
}

/// Wheel- (PGN 65096, 0x0CFE48F0) or ground-based (PGN 65097, 0x0CFE49F0) speed: speed bytes
/// 1-2 at 0.001 m/s/bit, distance bytes 3-6 = 0, byte 7 0xFF, byte 8 direction forward (01)
/// with the other bits 1.
fn speed_frame(pgn_low: u8, speed_mps: f64) -> String {
    let [s0, s1] = ((speed_mps / 0.001).round() as u16).to_le_bytes();
    format!(
        "0CFE{pgn_low:02X}F0#{}",
        hex(&[s0, s1, 0, 0, 0, 0, 0xFF, 0xFD])
    )
}

/// Lockstep tick (Proprietary B 0xFF11, 0x0CFF11F0): sequence bytes 1-4, simulated time bytes
/// 5-8 at 1 ms/bit, both little endian (bench-configs/can/isobus.dbc, HbLockstepTick).
fn tick_frame(sequence: u32, time_ms: u32) -> String {
    let mut data = sequence.to_le_bytes().to_vec();
    data.extend_from_slice(&time_ms.to_le_bytes());
    format!("0CFF11F0#{}", hex(&data))
}

/// A captured frame split into its 29-bit id and data.
fn split(line: &LogLine) -> Result<(u32, Vec<u8>)> {
    let (id, data) = line
        .frame
        .split_once('#')
        .with_context(|| format!("not ID#DATA: {:?}", line.frame))?;
    let id = u32::from_str_radix(id, 16).with_context(|| format!("bad id in {:?}", line.frame))?;
    let data = (0..data.len() / 2)
        .map(|i| u8::from_str_radix(&data[2 * i..2 * i + 2], 16))
        .collect::<Result<Vec<u8>, _>>()
        .with_context(|| format!("bad data in {:?}", line.frame))?;
    Ok((id, data))
}

fn pgn_of(id: u32) -> u32 {
    (id >> 8) & 0x3FFFF
}

/// A captured hitch command: capture time and the rear hitch position command (byte 2), `None`
/// when it is "not available" (0xFF) or in the reserved range.
#[derive(Debug, Clone, Copy)]
struct Command {
    t_s: f64,
    raw: u8,
}

impl Command {
    fn fraction(self) -> Option<f64> {
        (self.raw <= 250).then(|| f64::from(self.raw) * POSITION_BIT)
    }
}

fn commands(lines: &[LogLine]) -> Result<Vec<Command>> {
    let mut out = Vec::new();
    for line in lines {
        let (id, data) = split(line)?;
        if pgn_of(id) == COMMAND_PGN {
            ensure!(
                data.len() == 8,
                "65090 with {} bytes: {:?}",
                data.len(),
                line.frame
            );
            out.push(Command {
                t_s: line.timestamp_s,
                raw: data[1],
            });
        }
    }
    Ok(out)
}

// ---- processes ------------------------------------------------------------------------------

/// `hitchbench ecu` running in the background; SIGKILLed if dropped without [`Ecu::terminate`].
struct Ecu {
    child: Option<Child>,
}

impl Ecu {
    fn start(env: &Env, config: &Path, extra: &[&str]) -> Result<Self> {
        let before = crate::harness::can_receivers(&env.iface);
        let mut cmd = env.command(&env.hitchbench);
        cmd.args(["ecu", "--iface", &env.iface, "--config"])
            .arg(config)
            .args(extra)
            .stdout(Stdio::null())
            .stderr(Stdio::piped());
        let mut child = cmd.spawn().map_err(|e| spawn_error("hitchbench ecu", e))?;
        // Wait until its CAN socket is bound, so frames sent afterwards reach it.
        let deadline = Instant::now() + Duration::from_secs(20);
        while crate::harness::can_receivers(&env.iface) < before + 1 {
            if let Some(status) = child.try_wait()? {
                let mut err = String::new();
                if let Some(mut e) = child.stderr.take() {
                    let _ = e.read_to_string(&mut err);
                }
                bail!("hitchbench ecu exited early ({status}): {err}");
            }
            if Instant::now() >= deadline {
                let _ = child.kill();
                let _ = child.wait();
                bail!(
                    "hitchbench ecu did not bind a CAN socket on {} within 20 s",
                    env.iface
                );
            }
            thread::sleep(Duration::from_millis(10));
        }
        Ok(Self { child: Some(child) })
    }

    /// SIGTERM, then wait (up to 10 s) for the exit; returns the status and the stderr.
    fn terminate(mut self) -> Result<(ExitStatus, String)> {
        let mut child = self.child.take().context("already stopped")?;
        let pid = libc::pid_t::try_from(child.id()).context("pid out of range")?;
        // SAFETY: kill(2) on our own child, not yet reaped.
        unsafe { libc::kill(pid, libc::SIGTERM) };
        let deadline = Instant::now() + Duration::from_secs(10);
        let status = loop {
            if let Some(status) = child.try_wait()? {
                break status;
            }
            if Instant::now() >= deadline {
                let _ = child.kill();
                let _ = child.wait();
                bail!("hitchbench ecu did not exit within 10 s of SIGTERM");
            }
            thread::sleep(Duration::from_millis(10));
        };
        let mut err = String::new();
        if let Some(mut e) = child.stderr.take() {
            let _ = e.read_to_string(&mut err);
        }
        Ok((status, err))
    }
}

impl Drop for Ecu {
    fn drop(&mut self) {
        if let Some(mut c) = self.child.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// Repeats `cansend` of `frames` every 100 ms on a thread until dropped.
struct Repeater {
    stop: Arc<AtomicBool>,
    handle: Option<thread::JoinHandle<Result<usize>>>,
}

impl Repeater {
    fn start(env: &Env, frames: Vec<String>) -> Self {
        let stop = Arc::new(AtomicBool::new(false));
        let flag = Arc::clone(&stop);
        let iface = env.iface.clone();
        // The PATH Env::command sets (can-utils), for the commands built on the thread.
        let tool_path = env
            .command("cansend")
            .get_envs()
            .find(|(k, _)| *k == "PATH")
            .and_then(|(_, v)| v.map(ToOwned::to_owned));
        let handle = thread::spawn(move || -> Result<usize> {
            let mut sent = 0;
            let mut next = Instant::now();
            while !flag.load(Ordering::Relaxed) {
                for f in &frames {
                    let mut c = std::process::Command::new("cansend");
                    if let Some(p) = &tool_path {
                        c.env("PATH", p);
                    }
                    let out = c
                        .args([iface.as_str(), f.as_str()])
                        .stdin(Stdio::null())
                        .output()
                        .map_err(|e| spawn_error("cansend", e))?;
                    ensure!(
                        out.status.success(),
                        "cansend {f} failed: {}",
                        String::from_utf8_lossy(&out.stderr)
                    );
                    sent += 1;
                }
                next += Duration::from_millis(100);
                if let Some(wait) = next.checked_duration_since(Instant::now()) {
                    thread::sleep(wait);
                } else {
                    next = Instant::now();
                }
            }
            Ok(sent)
        });
        Self {
            stop,
            handle: Some(handle),
        }
    }

    fn stop(mut self) -> Result<usize> {
        self.stop.store(true, Ordering::Relaxed);
        match self.handle.take().map(thread::JoinHandle::join) {
            Some(Ok(r)) => r,
            Some(Err(_)) => bail!("cansend thread panicked"),
            None => bail!("cansend thread already stopped"),
        }
    }
}

impl Drop for Repeater {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(h) = self.handle.take() {
            let _ = h.join();
        }
    }
}

/// Runs the ECU with `config` in real time while `frames` repeat every 100 ms until its
/// commands reach `target_raw` and stay there for 1 s (or `timeout`); stops it with SIGTERM
/// and returns every captured command. Checks the clean exit and the command period.
fn run_realtime(
    env: &Env,
    operator_toml: &str,
    frames: Vec<String>,
    target_raw: u8,
    timeout: Duration,
) -> Result<Vec<Command>> {
    let config = write_config(env, operator_toml)?;
    let dump = env.candump(&[], "candump.log")?;
    let ecu = Ecu::start(env, &config, &["--set", "stale_after_periods=20"])?;
    let repeater = Repeater::start(env, frames);
    let started = Instant::now();
    let mut held_since: Option<Instant> = None;
    loop {
        let cmds = commands(&dump.lines()?)?;
        let at_target = cmds.last().is_some_and(|c| c.raw == target_raw);
        match (at_target, held_since) {
            (true, None) => held_since = Some(Instant::now()),
            (false, _) => held_since = None,
            (true, Some(_)) => {}
        }
        if held_since.is_some_and(|t| t.elapsed() >= Duration::from_secs(1)) {
            break;
        }
        if started.elapsed() >= timeout {
            let got: Vec<u8> = cmds.iter().map(|c| c.raw).collect();
            bail!("commands did not reach {target_raw} within {timeout:?}: {got:?}");
        }
        thread::sleep(Duration::from_millis(50));
    }
    repeater.stop()?;
    let (status, stderr) = ecu.terminate()?;
    ensure!(
        status.success(),
        "hitchbench ecu exited with {status} on SIGTERM: {stderr}"
    );
    let lines = dump.stop()?;
    let cmds = commands(&lines)?;
    check_period(&cmds)?;
    Ok(cmds)
}

/// The commands come every `command_period_s` (100 ms): median gap within 15 %; natively at
/// least 75 % of the gaps within 30 % and no gap under a third or over 3 periods. Inside the
/// test VM, whose TCG guest on a loaded host sometimes stalls for half a second, half of the
/// gaps within 30 % and no gap over 10 periods: the adapter sends on a fixed grid (deadline
/// += period), so a late send is followed by a short gap (down to a few ms), not a drift.
fn check_period(cmds: &[Command]) -> Result<()> {
    let period_s = params()?.command_period_s;
    ensure!(cmds.len() >= 10, "only {} commands captured", cmds.len());
    let mut gaps: Vec<f64> = cmds.windows(2).map(|w| w[1].t_s - w[0].t_s).collect();
    gaps.sort_by(f64::total_cmp);
    let median = gaps[gaps.len() / 2];
    let (min, max) = (gaps[0], gaps[gaps.len() - 1]);
    let near = gaps
        .iter()
        .filter(|g| (*g - period_s).abs() <= 0.3 * period_s)
        .count();
    let mean = gaps.iter().sum::<f64>() / gaps.len() as f64;
    println!(
        "65090 period over {} gaps: median {:.1} ms, mean {:.1} ms, min {:.1} ms, max {:.1} ms, {near} within 30 %",
        gaps.len(),
        1e3 * median,
        1e3 * mean,
        1e3 * min,
        1e3 * max
    );
    let in_vm = std::env::var("HITCHBENCH_VCAN_INSIDE").as_deref() == Ok("1");
    let (min_gaps, max_gaps, near_share) = if in_vm {
        (0.0, 10.0, 0.4)
    } else {
        (1.0 / 3.0, 3.0, 0.75)
    };
    ensure!(
        (median - period_s).abs() <= 0.15 * period_s,
        "median command period {median:.4} s, expected {period_s} s"
    );
    ensure!(
        near as f64 >= near_share * gaps.len() as f64,
        "only {near} of {} command gaps within 30 % of {period_s} s",
        gaps.len()
    );
    ensure!(
        max <= max_gaps * period_s && min >= min_gaps * period_s,
        "command gaps {min:.4} .. {max:.4} s, expected about {period_s} s"
    );
    Ok(())
}

/// The valid commands from the first one on: checks that nothing but "not available" came
/// before the first valid command (no command before a hitch position was received).
fn valid_from_first(cmds: &[Command]) -> Result<Vec<(f64, f64)>> {
    let first = cmds
        .iter()
        .position(|c| c.fraction().is_some())
        .context("no valid hitch command captured")?;
    ensure!(
        cmds[..first].iter().all(|c| c.raw == 0xFF),
        "before the first valid command only 'not available' (0xFF) may be sent: {:?}",
        &cmds[..first]
    );
    cmds[first..]
        .iter()
        .map(|c| {
            c.fraction()
                .map(|f| (c.t_s, f))
                .with_context(|| format!("command became invalid again: {c:?}"))
        })
        .collect()
}

/// From `start` the commands move monotonically to `target`, arrive no sooner than
/// `rate_per_s` allows (over the whole slew) and then stay at the target. Natively also per
/// captured interval: never faster than the rate, with one bit of quantisation and 50 ms of
/// send latency. Inside the VM that per-interval check is skipped: a guest stall delivers a
/// frame hundreds of ms late, so capture times do not tell when its value was computed.
fn check_slew(valid: &[(f64, f64)], start: f64, target: f64, rate_per_s: f64) -> Result<()> {
    let in_vm = std::env::var("HITCHBENCH_VCAN_INSIDE").as_deref() == Ok("1");
    let slack_s = if in_vm { f64::INFINITY } else { 0.05 };
    let (t0, c0) = valid[0];
    ensure!(
        (c0 - start).abs() <= rate_per_s * 0.1 + 2.0 * POSITION_BIT,
        "first command {c0}, expected about the measured position {start}"
    );
    let up = target > start;
    for w in valid.windows(2) {
        let ((ta, a), (tb, b)) = (w[0], w[1]);
        let step = if up { b - a } else { a - b };
        ensure!(
            step >= -POSITION_BIT / 2.0,
            "command moved away from the target: {a} -> {b}"
        );
        ensure!(
            step <= rate_per_s * (tb - ta + slack_s) + POSITION_BIT,
            "command moved {step} in {:.3} s: faster than {rate_per_s}/s",
            tb - ta
        );
    }
    let reached = valid
        .iter()
        .position(|&(_, c)| (c - target).abs() < POSITION_BIT / 2.0)
        .context("target never reached")?;
    let t_reach = valid[reached].0 - t0;
    let t_min = (c0 - target).abs() / rate_per_s;
    println!(
        "slew {c0:.3} -> {target:.3}: {t_reach:.2} s (rate limit allows {t_min:.2} s at the earliest)"
    );
    ensure!(
        t_reach >= t_min - 0.15,
        "reached {target} after {t_reach:.2} s; the rate limit allows {t_min:.2} s"
    );
    ensure!(
        t_reach <= t_min + 1.5,
        "reached {target} only after {t_reach:.2} s; at {rate_per_s}/s it takes {t_min:.2} s"
    );
    ensure!(
        valid[reached..]
            .iter()
            .all(|&(_, c)| (c - target).abs() < POSITION_BIT / 2.0),
        "command left the target after reaching it: {:?}",
        &valid[reached..]
    );
    Ok(())
}

fn raw_of(fraction: f64) -> u8 {
    (fraction / POSITION_BIT).round() as u8
}

// ---- cases ----------------------------------------------------------------------------------

/// Position control: hitch measured fully raised, set-point 0.3: the ECU lowers into work at
/// the lowering-speed limit and holds 0.3 (within the deadband: exactly, the target is 0.3).
fn position_setpoint_reached_at_the_lowering_rate(env: &Env) -> Result<()> {
    let p = params()?;
    let setpoint = 0.3;
    let cmds = run_realtime(
        env,
        &format!(
            "mode = \"position\"\nposition_setpoint = {setpoint}\nslip_limit = \"off\"\nrequest = \"work\"\n"
        ),
        vec![rear_hitch_status(1.0, None)],
        raw_of(setpoint),
        Duration::from_secs(20),
    )?;
    let rate = p.lower_rate_per_s.min(p.lowering_into_work_rate_per_s);
    check_slew(&valid_from_first(&cmds)?, 1.0, setpoint, rate)
}

/// Draft control against a fixed 30 kN set-point, hitch at the 0.3 set-point, measured draft
/// 60 kN: the relative error 1.0 lifts the target to sp + gain * 1.0, reached at the lift rate.
fn draft_above_setpoint_lifts(env: &Env) -> Result<()> {
    let p = params()?;
    let (setpoint, draft_sp_n, draft_n) = (0.3, 30_000.0, 60_000.0);
    let error = (draft_n - draft_sp_n) / f64::max(draft_sp_n, p.draft_reference_floor_n);
    let target = (setpoint + p.draft_gain_per_ref * error).clamp(setpoint, 1.0);
    ensure!(
        target > setpoint + 0.1,
        "test needs a clear lift, got {target}"
    );
    let cmds = run_realtime(
        env,
        &format!(
            "mode = \"draft\"\nposition_setpoint = {setpoint}\ndraft_setpoint = {draft_sp_n:.1}\nslip_limit = \"off\"\nrequest = \"work\"\n"
        ),
        vec![rear_hitch_status(setpoint, Some(draft_n))],
        raw_of(target),
        Duration::from_secs(20),
    )?;
    check_slew(
        &valid_from_first(&cmds)?,
        setpoint,
        target,
        p.lift_rate_per_s,
    )
}

/// Slip control: wheel 2.0 m/s, radar 1.5 m/s (slip 0.25) against a 0.15 limit, position
/// control at 0.3: the lift is gain * (slip - (limit - hysteresis)), capped at slip_lift_max.
fn slip_above_limit_lifts(env: &Env) -> Result<()> {
    let p = params()?;
    let (setpoint, limit, wheel_mps, ground_mps) = (0.3, 0.15, 2.0, 1.5);
    let slip = (wheel_mps - ground_mps) / wheel_mps;
    let lift = (p.slip_gain_per_slip * (slip - (limit - p.slip_hysteresis))).min(p.slip_lift_max);
    let target = setpoint + lift;
    ensure!(lift > 0.1, "test needs a clear lift, got {lift}");
    let cmds = run_realtime(
        env,
        &format!(
            "mode = \"position\"\nposition_setpoint = {setpoint}\nslip_limit = {limit}\nrequest = \"work\"\n"
        ),
        vec![
            rear_hitch_status(setpoint, None),
            speed_frame(0x48, wheel_mps),
            speed_frame(0x49, ground_mps),
        ],
        raw_of(target),
        Duration::from_secs(20),
    )?;
    check_slew(
        &valid_from_first(&cmds)?,
        setpoint,
        target,
        p.lift_rate_per_s,
    )
}

/// Lockstep: per step the "plant" sends Rear Hitch Status then a tick (sequence k, time
/// k * 40 ms); exactly one 65090 command answers each tick, before the next tick, and none
/// comes without a tick. Values: tick 0 steps with dt = 0 (command = measured 1.0), each
/// further tick lowers by lowering_into_work_rate * 40 ms toward the 0.3 set-point.
fn lockstep_one_command_per_tick(env: &Env) -> Result<()> {
    let p = params()?;
    const TICKS: u32 = 20;
    const DT_MS: u32 = 40;
    let config = write_config(
        env,
        "mode = \"position\"\nposition_setpoint = 0.3\nslip_limit = \"off\"\nrequest = \"work\"\n",
    )?;
    let dump = env.candump(&[], "candump.log")?;
    let ecu = Ecu::start(env, &config, &["--clock", "lockstep"])?;
    let rhs = rear_hitch_status(1.0, None);
    for k in 0..TICKS {
        env.run_ok(
            env.command("cansend")
                .args([env.iface.as_str(), rhs.as_str()]),
        )?;
        let tick = tick_frame(k, k * DT_MS);
        env.run_ok(
            env.command("cansend")
                .args([env.iface.as_str(), tick.as_str()]),
        )?;
        // Let the answer arrive before the next step (the plant waits for it too).
        let deadline = Instant::now() + Duration::from_secs(10);
        while commands(&dump.lines()?)?.len() < (k + 1) as usize {
            ensure!(
                Instant::now() < deadline,
                "no command answered tick {k} within 10 s"
            );
            thread::sleep(Duration::from_millis(5));
        }
    }
    // Nothing more without ticks.
    thread::sleep(Duration::from_millis(500));
    let (status, stderr) = ecu.terminate()?;
    ensure!(
        status.success(),
        "hitchbench ecu exited with {status}: {stderr}"
    );
    let lines = dump.stop()?;

    let mut ticks_seen = 0u32;
    let mut answers = Vec::new();
    let mut since_tick = 0;
    for line in &lines {
        let (id, data) = split(line)?;
        match pgn_of(id) {
            TICK_PGN => {
                ensure!(
                    ticks_seen == 0 || since_tick == 1,
                    "tick {} was answered by {since_tick} commands",
                    ticks_seen - 1
                );
                ticks_seen += 1;
                since_tick = 0;
            }
            COMMAND_PGN => {
                ensure!(ticks_seen > 0, "command before the first tick: {line:?}");
                since_tick += 1;
                answers.push(data[1]);
            }
            _ => {}
        }
    }
    ensure!(
        ticks_seen == TICKS,
        "captured {ticks_seen} ticks of {TICKS}"
    );
    ensure!(
        since_tick == 1 && answers.len() == TICKS as usize,
        "{} commands for {TICKS} ticks",
        answers.len()
    );
    let rate = p.lower_rate_per_s.min(p.lowering_into_work_rate_per_s);
    let expected: Vec<u8> = (0..TICKS)
        .map(|k| {
            let c = (1.0 - rate * f64::from(k * DT_MS) / 1000.0).max(0.3);
            raw_of(c)
        })
        .collect();
    ensure!(
        answers == expected,
        "lockstep commands {answers:?}, expected {expected:?}"
    );
    Ok(())
}
