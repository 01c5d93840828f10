//! `hitchbench replay REC.mcap --iface IF [--speed X] [--loop N] [--from S --to S]
//! [--only tx|rx] [--pgn P]... [--source SA]... [--record OUT] [--allow-tx] [--partial]
//! [--dry-run]`: retransmits recorded frames with the recording's timing.
//!
//! The schedule (absolute deadlines from the recorded log times) comes from the sans-IO
//! [`hitchbench_record::replay::schedule`]; this module is the I/O edge: a dedicated thread
//! sleeps with `clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME)` until `start + deadline`, sends
//! on the SocketCAN interface, reads the clock again and keeps the `(deadline, actual)` pair;
//! the timing error (p50, p99, max) is printed at the end. The CAN layer's transmit rule holds:
//! virtual interfaces only, others with `--allow-tx`.
use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use hitchbench_can::bus::{SocketCanBus, SocketCanOptions};
use hitchbench_can::{Bus, Frame};
use hitchbench_record::replay::{ReplayOptions, Schedule, TimingStats, schedule};
use hitchbench_record::{
    CanDirection, CanFrameRecord, EventKind, RecordedCanFrame, Recorder, RecorderOptions, RunEvent,
    RunInfo,
};

use super::export::candump_line;
use super::inspect::open_recording;

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Only {
    /// Only the frames the bench transmitted (`/can/tx`).
    Tx,
    /// Only the frames the bench received (`/can/rx`).
    Rx,
}

#[derive(Debug, clap::Args)]
pub struct Args {
    /// The recording.
    pub recording: PathBuf,
    /// CAN interface to transmit on (virtual; a real bus needs --allow-tx).
    #[arg(long)]
    pub iface: Option<String>,
    /// Time scale (2 = twice as fast as recorded).
    #[arg(long, default_value_t = 1.0)]
    pub speed: f64,
    /// Replay the window N times back to back.
    #[arg(long = "loop", default_value_t = 1)]
    pub loops: u32,
    /// Start of the window, seconds since the recording's start.
    #[arg(long)]
    pub from: Option<f64>,
    /// End of the window, seconds since the recording's start.
    #[arg(long)]
    pub to: Option<f64>,
    /// Only one direction (default both).
    #[arg(long, value_enum)]
    pub only: Option<Only>,
    /// Only these J1939 PGNs (decimal or 0x hex; repeatable).
    #[arg(long = "pgn", value_parser = parse_u32)]
    pub pgns: Vec<u32>,
    /// Only these J1939 source addresses (decimal or 0x hex; repeatable).
    #[arg(long = "source", value_parser = parse_u8)]
    pub sources: Vec<u8>,
    /// Record what was sent (on /can/tx, wall-clock log times) to a new MCAP.
    #[arg(long)]
    pub record: Option<PathBuf>,
    /// Allow transmitting on a non-virtual interface.
    #[arg(long)]
    pub allow_tx: bool,
    /// Use the readable part of a truncated or damaged recording.
    #[arg(long)]
    pub partial: bool,
    /// Print the schedule (deadline and candump text per frame) without sending.
    #[arg(long)]
    pub dry_run: bool,
}

fn parse_num(s: &str) -> Result<u64, String> {
    let t = s.trim();
    let r = match t.strip_prefix("0x").or_else(|| t.strip_prefix("0X")) {
        Some(h) => u64::from_str_radix(h, 16),
        None => t.parse(),
    };
    r.map_err(|_| format!("{s:?} is not a number (decimal or 0x hex)"))
}

fn parse_u32(s: &str) -> Result<u32, String> {
    let v = parse_num(s)?;
    if v > 0x3_FFFF {
        return Err(format!("{s}: a PGN has 18 bits (at most 262143)"));
    }
    Ok(v as u32)
}

fn parse_u8(s: &str) -> Result<u8, String> {
    u8::try_from(parse_num(s)?).map_err(|_| format!("{s}: a source address is 0..=255"))
}

/// The classic frame to send for a recorded one; `None` for remote, error and CAN FD frames,
/// which the bench's CAN layer does not transmit.
fn to_frame(f: &CanFrameRecord) -> Option<Frame> {
    if f.rtr || f.error {
        return None;
    }
    if f.extended {
        Frame::extended(f.id, f.data())
    } else {
        Frame::standard(u16::try_from(f.id).ok()?, f.data())
    }
}

fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: clock_gettime writes into a live timespec.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    (ts.tv_sec as u64).saturating_mul(1_000_000_000) + ts.tv_nsec as u64
}

/// Sleeps until CLOCK_MONOTONIC reads `t_ns` (absolute: no drift from the sleep's own cost).
fn sleep_until_ns(t_ns: u64) {
    let ts = libc::timespec {
        tv_sec: (t_ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (t_ns % 1_000_000_000) as libc::c_long,
    };
    loop {
        // SAFETY: clock_nanosleep reads a live timespec; the remainder pointer may be null
        // with TIMER_ABSTIME.
        let r = unsafe {
            libc::clock_nanosleep(
                libc::CLOCK_MONOTONIC,
                libc::TIMER_ABSTIME,
                &ts,
                std::ptr::null_mut(),
            )
        };
        if r != libc::EINTR {
            return;
        }
    }
}

fn wall_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}

/// Best effort: SCHED_FIFO for the sending thread (works as root / with CAP_SYS_NICE), which
/// keeps other load from delaying a wake-up.
fn try_realtime_priority() {
    let param = libc::sched_param { sched_priority: 50 };
    // SAFETY: sched_setscheduler on the calling thread (pid 0) with a live sched_param.
    let r = unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) };
    // SAFETY: prctl with integer arguments only. 1 ns timer slack: wake-ups as precise as the
    // timer allows even where SCHED_FIFO is refused (default slack is 50 us).
    unsafe { libc::prctl(libc::PR_SET_TIMERSLACK, 1 as libc::c_ulong, 0, 0, 0) };
    if r == 0 {
        tracing::debug!("replay thread runs SCHED_FIFO 50");
    } else {
        tracing::debug!("replay thread stays SCHED_OTHER (no permission for SCHED_FIFO)");
    }
}

struct Outcome {
    sent: usize,
    pairs: Vec<(u64, u64)>,
    elapsed_s: f64,
    recorded: Option<(PathBuf, u64)>,
}

fn transmit(
    iface: &str,
    allow_tx: bool,
    record: Option<PathBuf>,
    recorded: &[RecordedCanFrame],
    plan: &Schedule,
    frames: &[Option<Frame>],
) -> Result<Outcome> {
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .context("starting the replay thread's runtime")?;
    let _guard = rt.enter();
    let opts = SocketCanOptions {
        allow_tx,
        ..SocketCanOptions::default()
    };
    let bus = SocketCanBus::open(iface, &opts)?;
    bus.tx_policy().check(iface)?;
    let recorder = match &record {
        Some(path) => {
            let info = RunInfo {
                version: env!("CARGO_PKG_VERSION").into(),
                git_revision: "unknown".into(),
                interface: iface.into(),
                clock_mode: "realtime".into(),
                config_name: "replay".into(),
                ..RunInfo::default()
            };
            let rec = Recorder::create(path, &RecorderOptions::default(), &info)
                .with_context(|| format!("creating the replay recording {}", path.display()))?;
            let id = rec.add_can_interface(iface)?;
            Some((rec, id))
        }
        None => None,
    };
    if let Some((rec, _)) = &recorder {
        rec.try_record_event(wall_ns(), RunEvent::new(EventKind::Start, "replay started"));
    }
    try_realtime_priority();
    let mut pairs = Vec::with_capacity(plan.frames.len());
    // A short lead so the first deadline is not already past when the loop starts.
    let t0 = monotonic_ns() + 20_000_000;
    for s in &plan.frames {
        let Some(Some(frame)) = frames.get(s.index) else {
            continue;
        };
        let deadline = t0 + s.deadline_ns;
        sleep_until_ns(deadline);
        rt.block_on(bus.send(frame))?;
        let actual = monotonic_ns();
        pairs.push((deadline, actual));
        if let (Some((rec, id)), Some(orig)) = (&recorder, recorded.get(s.index)) {
            rec.try_record_can(CanDirection::Tx, *id, wall_ns(), orig.frame);
        }
    }
    let elapsed_s = (monotonic_ns().saturating_sub(t0)) as f64 * 1e-9;
    let recorded_out = match recorder {
        Some((rec, _)) => {
            rec.try_record_event(
                wall_ns(),
                RunEvent::new(
                    EventKind::Stop,
                    format!("replay sent {} frames", pairs.len()),
                ),
            );
            let st = rec.finish()?;
            record.map(|p| (p, st.dropped_records))
        }
        None => None,
    };
    Ok(Outcome {
        sent: pairs.len(),
        pairs,
        elapsed_s,
        recorded: recorded_out,
    })
}

pub fn run(args: Args) -> Result<()> {
    let r = open_recording(&args.recording, args.partial)?;
    let recorded = r
        .can_frames(&[CanDirection::Rx, CanDirection::Tx])
        .with_context(|| format!("reading the CAN frames of {}", args.recording.display()))?;
    let start_ns = r.time_range_ns().map_or(0, |(a, _)| a);
    let options = ReplayOptions {
        speed: args.speed,
        loops: args.loops,
        from_s: args.from,
        to_s: args.to,
        directions: match args.only {
            None => Vec::new(),
            Some(Only::Tx) => vec![CanDirection::Tx],
            Some(Only::Rx) => vec![CanDirection::Rx],
        },
        pgns: args.pgns.clone(),
        sources: args.sources.clone(),
    };
    let plan = schedule(&recorded, start_ns, &options).context("replay options")?;
    let frames: Vec<Option<Frame>> = recorded.iter().map(|f| to_frame(&f.frame)).collect();
    let skipped = plan
        .frames
        .iter()
        .filter(|s| frames.get(s.index).is_none_or(|f| f.is_none()))
        .count();
    if skipped > 0 {
        tracing::warn!(
            "{skipped} scheduled frames are remote, error or CAN FD frames and are not sent"
        );
    }
    if plan.frames.is_empty() {
        bail!(
            "{}: no frame matches the selection ({} CAN frames recorded); check --from/--to, --only, --pgn, --source",
            args.recording.display(),
            recorded.len()
        );
    }
    if args.dry_run {
        for s in &plan.frames {
            if let Some(f) = recorded.get(s.index) {
                let iface = args.iface.as_deref().unwrap_or(&f.interface);
                println!(
                    "{}.{:09} {}",
                    s.deadline_ns / 1_000_000_000,
                    s.deadline_ns % 1_000_000_000,
                    candump_line(f, iface)
                );
            }
        }
        return Ok(());
    }
    let Some(iface) = args.iface.clone() else {
        bail!("replay needs --iface IF (a CAN interface, e.g. vcan0), or --dry-run");
    };
    let allow_tx = args.allow_tx;
    let record = args.record.clone();
    let handle = std::thread::Builder::new()
        .name("hitchbench-replay".into())
        .spawn(move || transmit(&iface, allow_tx, record, &recorded, &plan, &frames))
        .context("starting the replay thread")?;
    let out = handle
        .join()
        .map_err(|_| anyhow::anyhow!("the replay thread panicked"))??;
    let iface = args.iface.as_deref().unwrap_or_default();
    println!(
        "replayed {} frames on {iface} in {:.3} s (speed {}, {} loop(s))",
        out.sent, out.elapsed_s, args.speed, args.loops
    );
    if let Some(st) = TimingStats::from_pairs(&out.pairs) {
        println!(
            "timing error vs schedule: p50 {:.1} us, p99 {:.1} us, max {:.1} us, min {:.1} us ({} frames)",
            st.p50_s * 1e6,
            st.p99_s * 1e6,
            st.max_s * 1e6,
            st.min_s * 1e6,
            st.count
        );
    }
    if let Some((p, dropped)) = &out.recorded {
        println!(
            "recorded the sent frames to {} ({dropped} records dropped)",
            p.display()
        );
    }
    Ok(())
}
