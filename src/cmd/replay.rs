//! `hitchbench replay REC.mcap --iface IF [--speed X] [--loop N] [--from S --to S]
//! [--only tx|rx] [--pgn P]... [--source SA]... [--record OUT] [--allow-tx] [--partial]
//! [--spin-us US] [--dry-run]`: retransmits recorded frames with the recording's timing.
//!
//! The schedule (absolute deadlines from the recorded log times) comes from the sans-IO
//! [`hitchbench_record::replay`], the transmitter is [`hitchbench_service::replay`]; this
//! module parses the arguments, installs the signal handlers and prints. The transmitter: a
//! dedicated thread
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
use hitchbench_record::CanDirection;
use hitchbench_record::candump::candump_line;
use hitchbench_record::replay::{ReplayOptions, TimingStats};
use hitchbench_service::replay::{self as transmitter, TxSettings};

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
    let selection = transmitter::select(&r, &options)?;
    if args.dry_run {
        use std::io::Write as _;
        let stdout = std::io::stdout();
        let mut out = std::io::BufWriter::with_capacity(1 << 16, stdout.lock());
        transmitter::for_each_scheduled(&r, &selection, |d, f| {
            let iface = args.iface.as_deref().unwrap_or(&f.interface);
            writeln!(
                out,
                "{}.{:09} {}",
                d / 1_000_000_000,
                d % 1_000_000_000,
                candump_line(f, iface)
            )
            .context("writing to standard output")
        })
        .with_context(|| format!("replaying {} (dry run)", args.recording.display()))?;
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
        version: env!("CARGO_PKG_VERSION").into(),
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
    let out = transmitter::replay(r, selection, iface, settings, record, stop)?;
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
