//! `hitchbench replay REC.mcap --iface IF [--speed X] [--loop N] [--from S --to S]
//! [--only tx|rx] [--pgn P]... [--source SA]... [--record OUT] [--allow-tx] [--partial]
//! [--spin-us US] [--dry-run]`: retransmits recorded frames with the recording's timing.
//!
//! The schedule (absolute deadlines from the recorded log times) comes from the sans-IO
//! [`hitchbench_record::replay::schedule`]; this module is the I/O edge: a dedicated thread
//! (SCHED_FIFO where permitted, a warning where not; timer slack 1 ns) sleeps with
//! `clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME)` until `--spin-us` (default 500 us) before
//! `start + deadline`, spins on CLOCK_MONOTONIC for the rest, then writes the frame with one
//! non-blocking `write(2)` on a transmit-only socket ([`SocketCanTx`]: 1 MiB SO_SNDBUF, receives
//! nothing; a full queue is retried and counted, never dropped). The timing error of a frame
//! is the clock read right after the accepted write returned minus its deadline; the deadlines
//! stay absolute, so a late frame does not delay the ones after it. At the end it prints p50,
//! p99, max and min of that error and where it came from (wake-up vs write, sleep overshoot,
//! stalls seen while spinning, retries), gathered frame by frame in HDR histograms
//! ([`TimingSummary`]: bounded memory however long the replay; percentiles within 0.1 %,
//! count, min and max exact). SIGINT/SIGTERM stop the replay before the next frame:
//! the `--record` file is finalised, the statistics of the frames sent so far and "sent N of M"
//! are printed, exit status 0 (a second signal exits at once with 130). The CAN layer's
//! transmit rule holds: virtual interfaces only, others with `--allow-tx`.
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

use anyhow::{Context, Result, bail};
use hitchbench_can::Frame;
use hitchbench_can::bus::{SocketCanTx, TxAttempt};
use hitchbench_record::candump::candump_line;
use hitchbench_record::replay::{Plan, ReplayOptions, TimingStats, TimingSummary, Window};
use hitchbench_record::{
    CanDirection, CanFrameRecord, EventKind, Recorder, RecorderOptions, RecordingReader, RunEvent,
    RunInfo,
};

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
    /// Record what was sent (on /can/tx, wall-clock log times) to a new MCAP (written as
    /// `<record>.partial` until finalised).
    #[arg(long)]
    pub record: Option<PathBuf>,
    /// Replace an existing --record file.
    #[arg(long)]
    pub force: bool,
    /// Allow transmitting on a non-virtual interface.
    #[arg(long)]
    pub allow_tx: bool,
    /// Use the readable part of a truncated or damaged recording.
    #[arg(long)]
    pub partial: bool,
    /// Spin on the clock for the last N microseconds before each deadline instead of
    /// sleeping (a timer wake-up is late by the kernel's wake-up latency; 0 = sleep only).
    #[arg(long, default_value_t = 500, value_name = "US")]
    pub spin_us: u32,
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
/// Returns early (the caller re-checks) when a signal interrupts the sleep.
fn sleep_until_ns(t_ns: u64) {
    let ts = libc::timespec {
        tv_sec: (t_ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (t_ns % 1_000_000_000) as libc::c_long,
    };
    // SAFETY: clock_nanosleep reads a live timespec; the remainder pointer may be null with
    // TIMER_ABSTIME.
    unsafe {
        libc::clock_nanosleep(
            libc::CLOCK_MONOTONIC,
            libc::TIMER_ABSTIME,
            &ts,
            std::ptr::null_mut(),
        )
    };
}

/// The longest single sleep: a stop request (SIGINT/SIGTERM, handled on another thread) is
/// seen at least this often even across a long gap in the recording.
const MAX_SLEEP_NS: u64 = 50_000_000;

/// What one wait for a deadline saw.
#[derive(Debug, Clone, Copy, Default)]
struct Waited {
    /// The deadline came (`false`: a stop request came first).
    reached: bool,
    /// How late the last sleep (to the spin point) returned, ns (0 if it did not sleep there).
    sleep_late_ns: u64,
    /// The largest gap between two clock reads while spinning, ns: the thread (or the whole
    /// virtual CPU) was not running for that long.
    max_spin_gap_ns: u64,
}

/// Waits until CLOCK_MONOTONIC reads `deadline_ns`: sleeps (absolute) to `spin_ns` before it,
/// then spins on the clock, because a timer wake-up is late by the kernel's and the
/// hypervisor's wake-up latency while a running thread sees the deadline pass at once.
/// Stops early when `stop` is set.
fn wait_until(deadline_ns: u64, spin_ns: u64, stop: &AtomicBool) -> Waited {
    let mut w = Waited::default();
    let sleep_to = deadline_ns.saturating_sub(spin_ns);
    loop {
        if stop.load(Ordering::Relaxed) {
            return w;
        }
        let now = monotonic_ns();
        if now >= deadline_ns {
            w.reached = true;
            return w;
        }
        if now < sleep_to {
            let target = sleep_to.min(now + MAX_SLEEP_NS);
            sleep_until_ns(target);
            if target == sleep_to {
                w.sleep_late_ns = monotonic_ns().saturating_sub(sleep_to);
            }
            continue;
        }
        let mut prev = now;
        loop {
            std::hint::spin_loop();
            let t = monotonic_ns();
            w.max_spin_gap_ns = w.max_spin_gap_ns.max(t.saturating_sub(prev));
            prev = t;
            if t >= deadline_ns {
                break;
            }
        }
        w.reached = true;
        return w;
    }
}

fn wall_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}

/// SCHED_FIFO for the sending thread (as root / with CAP_SYS_NICE), which keeps other load on
/// the machine from delaying a wake-up or a send; a warning where it is refused. Timer slack
/// 1 ns either way (the default 50 us is added to every sleep of a SCHED_OTHER thread).
fn try_realtime_priority() -> bool {
    let param = libc::sched_param { sched_priority: 50 };
    // SAFETY: sched_setscheduler on the calling thread (pid 0) with a live sched_param.
    let r = unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) };
    let err = std::io::Error::last_os_error();
    // SAFETY: prctl with integer arguments only.
    unsafe { libc::prctl(libc::PR_SET_TIMERSLACK, 1 as libc::c_ulong, 0, 0, 0) };
    if r == 0 {
        tracing::debug!("replay thread runs SCHED_FIFO 50");
        true
    } else {
        tracing::warn!(
            "replay thread stays SCHED_OTHER ({err}): other load can delay frames; run as root \
             or give the binary CAP_SYS_NICE (`sudo setcap cap_sys_nice+ep hitchbench`) for \
             SCHED_FIFO"
        );
        false
    }
}

/// The sent frames' clock readings (CLOCK_MONOTONIC, ns), summarised as they come so that a
/// replay of any length holds the same five histograms (about 270 kB each).
#[derive(Debug, Default)]
struct Sent {
    count: u64,
    /// Deadline -> the accepted `write(2)` returned.
    total: TimingSummary,
    /// Deadline -> the wait for it ended.
    wake: TimingSummary,
    /// Wake-up -> the accepted write returned.
    write: TimingSummary,
    /// How late the last sleep before the spin returned.
    sleep_late: TimingSummary,
    /// The longest gap between clock reads while spinning.
    spin_gap: TimingSummary,
    /// Writes refused for a full queue, in all.
    retries: u64,
}

impl Sent {
    fn push(&mut self, deadline: u64, woke: u64, written: u64, retries: u32, waited: &Waited) {
        self.count += 1;
        self.total.push(deadline, written);
        self.wake.push(deadline, woke);
        self.write.push(woke, written);
        self.sleep_late.push(0, waited.sleep_late_ns);
        self.spin_gap.push(0, waited.max_spin_gap_ns);
        self.retries += u64::from(retries);
    }
}

struct Outcome {
    sent: Sent,
    scheduled: u64,
    interrupted: bool,
    elapsed_s: f64,
    realtime: bool,
    sndbuf_bytes: Option<usize>,
    recorded: Option<(PathBuf, u64)>,
}

/// Writes `frame`, retrying while a queue is full (never dropping it): a full socket buffer
/// waits for POLLOUT, a full device queue (ENOBUFS, not pollable) backs off 20 us .. 1 ms.
/// `Ok(None)` when `stop` was set while the queue stayed full (a real bus without
/// acknowledgement can stay full forever; Ctrl-C must still end the replay).
fn send_frame(tx: &SocketCanTx, frame: &Frame, stop: &AtomicBool) -> Result<Option<(u64, u32)>> {
    let mut retries = 0u32;
    let mut backoff_ns = 20_000u64;
    loop {
        match tx.try_send(frame)? {
            TxAttempt::Sent => return Ok(Some((monotonic_ns(), retries))),
            TxAttempt::SocketFull => {
                tx.wait_writable(std::time::Duration::from_millis(10))?;
            }
            TxAttempt::DeviceQueueFull => {
                sleep_until_ns(monotonic_ns() + backoff_ns);
                backoff_ns = (backoff_ns * 2).min(1_000_000);
            }
        }
        retries = retries.saturating_add(1);
        if stop.load(Ordering::Relaxed) {
            return Ok(None);
        }
    }
}

/// How the replay thread sends.
struct TxSettings {
    allow_tx: bool,
    /// Replace an existing `--record` file.
    force: bool,
    spin_ns: u64,
    sndbuf_bytes: usize,
}

/// One frame for the replay thread, produced by the reading thread in deadline order.
struct Item {
    deadline_ns: u64,
    frame: Frame,
    recorded: CanFrameRecord,
}

/// Frames read ahead of the replay thread: at 5 kframe/s about 1.6 s, far more than reading
/// and decompressing a chunk takes.
const READ_AHEAD: usize = 8192;

/// The reading side of a replay: streams the selected frames of every loop from the file in
/// log-time order into `tx` (bounded: memory is a chunk plus [`READ_AHEAD`] frames, whatever
/// the recording's size or the loop count). Ends early when the replay thread hangs up.
fn produce(
    r: &RecordingReader,
    window: &Window,
    plan: &Plan,
    tx: &std::sync::mpsc::SyncSender<Item>,
) -> Result<()> {
    enum Stop {
        HungUp,
        Error(hitchbench_record::RecordError),
    }
    impl From<hitchbench_record::RecordError> for Stop {
        fn from(e: hitchbench_record::RecordError) -> Self {
            Stop::Error(e)
        }
    }
    for k in 0..plan.loops {
        let res = r.for_each_can_frame(&[CanDirection::Rx, CanDirection::Tx], |f| {
            let Some(dt) = window.offset_ns(&f) else {
                return Ok(());
            };
            let Some(frame) = to_frame(&f.frame) else {
                return Ok(());
            };
            tx.send(Item {
                deadline_ns: plan.deadline_ns(dt, k),
                frame,
                recorded: f.frame,
            })
            .map_err(|_| Stop::HungUp)
        });
        match res {
            Ok(()) => {}
            Err(Stop::HungUp) => return Ok(()),
            Err(Stop::Error(e)) => {
                return Err(anyhow::Error::new(e)
                    .context(format!("reading the CAN frames of {}", r.path().display())));
            }
        }
    }
    Ok(())
}

fn transmit(
    iface: &str,
    settings: &TxSettings,
    record: Option<PathBuf>,
    items: &std::sync::mpsc::Receiver<Item>,
    scheduled: u64,
    stop: &AtomicBool,
) -> Result<Outcome> {
    let tx = SocketCanTx::open(iface, settings.allow_tx, settings.sndbuf_bytes)?;
    tx.tx_policy().check(iface)?;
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
            let ropts = RecorderOptions {
                overwrite: settings.force,
                ..RecorderOptions::default()
            };
            let rec = Recorder::create(path, &ropts, &info)
                .with_context(|| format!("creating the replay recording {}", path.display()))?;
            let id = rec.add_can_interface(iface)?;
            Some((rec, id))
        }
        None => None,
    };
    if let Some((rec, _)) = &recorder {
        rec.try_record_event(wall_ns(), RunEvent::new(EventKind::Start, "replay started"));
    }
    let realtime = try_realtime_priority();
    let mut sent = Sent::default();
    let mut interrupted = false;
    // The first frame is read before the clock starts; then a short lead so the first
    // deadline is not already past when the loop starts.
    let mut next = items.recv().ok();
    let t0 = monotonic_ns() + 20_000_000;
    while let Some(item) = next.take() {
        let deadline = t0 + item.deadline_ns;
        let waited = wait_until(deadline, settings.spin_ns, stop);
        if !waited.reached {
            interrupted = true;
            break;
        }
        let woke = monotonic_ns();
        let Some((written, retries)) = send_frame(&tx, &item.frame, stop)? else {
            interrupted = true;
            break;
        };
        sent.push(deadline, woke, written, retries, &waited);
        if let Some((rec, id)) = &recorder {
            rec.try_record_can(CanDirection::Tx, *id, wall_ns(), item.recorded);
        }
        next = items.recv().ok();
    }
    let elapsed_s = (monotonic_ns().saturating_sub(t0)) as f64 * 1e-9;
    let recorded_out = match recorder {
        Some((rec, _)) => {
            let what = if interrupted {
                format!(
                    "replay interrupted after {} of {scheduled} frames",
                    sent.count
                )
            } else {
                format!("replay sent {} frames", sent.count)
            };
            rec.try_record_event(wall_ns(), RunEvent::new(EventKind::Stop, what));
            let st = rec.finish()?;
            record.map(|p| (p, st.dropped_records))
        }
        None => None,
    };
    Ok(Outcome {
        sent,
        scheduled,
        interrupted,
        elapsed_s,
        realtime,
        sndbuf_bytes: tx.sndbuf_bytes(),
        recorded: recorded_out,
    })
}

fn us(st: &TimingStats) -> String {
    format!(
        "p50 {:.1} us, p99 {:.1} us, max {:.1} us, min {:.1} us",
        st.p50_s * 1e6,
        st.p99_s * 1e6,
        st.max_s * 1e6,
        st.min_s * 1e6
    )
}

pub fn run(args: Args) -> Result<()> {
    // Refused before anything is read or sent (also with --dry-run, which records nothing).
    if let Some(p) = &args.record {
        hitchbench_files::check_recording_output(p, &[&args.recording], args.force)?;
    }
    let r = open_recording(&args.recording, args.partial)?;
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
    // Planning pass: which frames the window and filters select (counts and times only).
    let mut window = Window::new(start_ns, &options).context("replay options")?;
    let mut recorded = 0u64;
    let mut unsendable = 0u64;
    r.for_each_can_frame(&[CanDirection::Rx, CanDirection::Tx], |f| {
        recorded += 1;
        if window.offer(&f).is_some() && to_frame(&f.frame).is_none() {
            unsendable += 1;
        }
        Ok::<(), hitchbench_record::RecordError>(())
    })
    .with_context(|| format!("reading the CAN frames of {}", args.recording.display()))?;
    let plan = window.plan();
    plan.check_size()
        .with_context(|| format!("replaying {}", args.recording.display()))?;
    if unsendable > 0 {
        tracing::warn!(
            "{unsendable} selected frames (per loop) are remote, error or CAN FD frames and are not sent"
        );
    }
    if plan.selected_per_loop == 0 {
        bail!(
            "{}: no frame matches the selection ({recorded} CAN frames recorded); check --from/--to, --only, --pgn, --source",
            args.recording.display(),
        );
    }
    if args.dry_run {
        use std::io::Write as _;
        let stdout = std::io::stdout();
        let mut out = std::io::BufWriter::with_capacity(1 << 16, stdout.lock());
        for k in 0..plan.loops {
            r.for_each_can_frame(&[CanDirection::Rx, CanDirection::Tx], |f| {
                let Some(dt) = window.offset_ns(&f) else {
                    return Ok(());
                };
                let d = plan.deadline_ns(dt, k);
                let iface = args.iface.as_deref().unwrap_or(&f.interface);
                writeln!(
                    out,
                    "{}.{:09} {}",
                    d / 1_000_000_000,
                    d % 1_000_000_000,
                    candump_line(&f, iface)
                )
                .context("writing to standard output")
            })
            .with_context(|| format!("replaying {} (dry run)", args.recording.display()))?;
        }
        out.flush().context("writing to standard output")?;
        return Ok(());
    }
    let Some(iface) = args.iface.clone() else {
        bail!("replay needs --iface IF (a CAN interface, e.g. vcan0), or --dry-run");
    };
    let settings = TxSettings {
        allow_tx: args.allow_tx,
        force: args.force,
        spin_ns: u64::from(args.spin_us) * 1000,
        sndbuf_bytes: 1 << 20,
    };
    let record = args.record.clone();
    // SIGINT/SIGTERM: the replay thread stops before its next frame, the recording is
    // finalised and the statistics of what was sent are printed (exit 0). A second signal
    // while that happens ends the process at once (exit 130).
    let stop = Arc::new(AtomicBool::new(false));
    let signal = Arc::new(AtomicUsize::new(0));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register_conditional_shutdown(sig, 130, stop.clone())
            .context("installing the signal handler")?;
        signal_hook::flag::register_usize(sig, signal.clone(), sig as usize)
            .context("installing the signal handler")?;
        signal_hook::flag::register(sig, stop.clone()).context("installing the signal handler")?;
    }
    let thread_stop = stop.clone();
    let scheduled = plan
        .frames_total()
        .saturating_sub(unsendable.saturating_mul(u64::from(plan.loops)));
    let (items_tx, items) = std::sync::mpsc::sync_channel::<Item>(READ_AHEAD);
    let reader = std::thread::Builder::new()
        .name("hitchbench-replay-read".into())
        .spawn(move || produce(&r, &window, &plan, &items_tx))
        .context("starting the replay's reading thread")?;
    let handle = std::thread::Builder::new()
        .name("hitchbench-replay".into())
        .spawn(move || transmit(&iface, &settings, record, &items, scheduled, &thread_stop))
        .context("starting the replay thread")?;
    let out = handle
        .join()
        .map_err(|_| anyhow::anyhow!("the replay thread panicked"))?;
    // The replay thread has dropped its receiver, so the reading thread ends too.
    let read = reader
        .join()
        .map_err(|_| anyhow::anyhow!("the replay's reading thread panicked"))?;
    let out = out?;
    read?;
    let iface = args.iface.as_deref().unwrap_or_default();
    if out.interrupted {
        let name = match signal.load(Ordering::Relaxed) as i32 {
            signal_hook::consts::SIGTERM => "SIGTERM",
            _ => "SIGINT",
        };
        println!(
            "replay interrupted by {name}: sent {} of {} frames on {iface} in {:.3} s (speed {}, {} loop(s))",
            out.sent.count, out.scheduled, out.elapsed_s, args.speed, args.loops
        );
    } else {
        println!(
            "replayed {} of {} frames on {iface} in {:.3} s (speed {}, {} loop(s))",
            out.sent.count, out.scheduled, out.elapsed_s, args.speed, args.loops
        );
    }
    if let Some(st) = out.sent.total.stats() {
        println!(
            "timing error vs schedule: {} ({} frames)",
            us(&st),
            st.count
        );
        // Where the error comes from: the wait (deadline -> wake-up) and the write (wake-up ->
        // the accepted write(2) returned).
        let retries = out.sent.retries;
        if let (Some(w), Some(x)) = (out.sent.wake.stats(), out.sent.write.stats()) {
            let sleep = out.sent.sleep_late.stats();
            let gap = out.sent.spin_gap.stats();
            println!(
                "  wake-up: {}; write: {}; sleep overshoot p99 {:.1} us, max {:.1} us; longest stall while spinning p99 {:.1} us, max {:.1} us; {retries} write retries (queue full); {}, spin {} us, SO_SNDBUF {}",
                us(&w),
                us(&x),
                sleep.map_or(0.0, |s| s.p99_s * 1e6),
                sleep.map_or(0.0, |s| s.max_s * 1e6),
                gap.map_or(0.0, |s| s.p99_s * 1e6),
                gap.map_or(0.0, |s| s.max_s * 1e6),
                if out.realtime {
                    "SCHED_FIFO"
                } else {
                    "SCHED_OTHER"
                },
                args.spin_us,
                out.sndbuf_bytes.map_or("?".into(), |b| b.to_string())
            );
        }
    }
    if let Some((p, dropped)) = &out.recorded {
        println!(
            "recorded the sent frames to {} ({dropped} records dropped)",
            p.display()
        );
    }
    Ok(())
}
