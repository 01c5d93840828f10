//! `hitchbench can ...`: live monitor of a CAN interface, and a small sender for tests.
use anyhow::{Context, Result};
use hitchbench_can::bus::{SocketCanBus, SocketCanOptions};
use hitchbench_can::codec::{MessageDef, SignalValue};
use hitchbench_can::{Bus, BusEvent, Database, Frame, J1939Id, MappedCodec};
use std::collections::BTreeMap;
use std::io::Write;
use std::path::PathBuf;
use std::time::{Duration, SystemTime};

#[derive(Debug, clap::Subcommand)]
pub enum CanCommand {
    /// Live decoded view of a CAN interface (one line per frame, or --table).
    Monitor {
        /// CAN interface, e.g. vcan0 or can0.
        #[arg(long)]
        iface: String,
        /// DBC file (default: the shipped ISOBUS DBC, embedded).
        #[arg(long)]
        dbc: Option<PathBuf>,
        /// Signal map; its bench names and SI units are shown next to the DBC signals.
        #[arg(long)]
        map: Option<PathBuf>,
        /// A refreshing table of the latest value of each signal instead of one line per frame.
        #[arg(long)]
        table: bool,
        /// Stop after this many frames (for scripts and tests).
        #[arg(long, hide = true)]
        count: Option<u64>,
    },
    /// Send frames given as candump text (`0CFE48F0#C40940E20100FA15`).
    #[command(hide = true)]
    Send {
        /// CAN interface.
        #[arg(long)]
        iface: String,
        /// Allow transmission on a non-virtual interface.
        #[arg(long)]
        allow_tx: bool,
        /// Frames.
        frames: Vec<String>,
    },
}

pub fn run(c: CanCommand) -> Result<()> {
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .context("starting the tokio runtime")?;
    rt.block_on(async move {
        match c {
            CanCommand::Monitor {
                iface,
                dbc,
                map,
                table,
                count,
            } => monitor(&iface, dbc, map, table, count).await,
            CanCommand::Send {
                iface,
                allow_tx,
                frames,
            } => send(&iface, allow_tx, &frames).await,
        }
    })
}

async fn send(iface: &str, allow_tx: bool, frames: &[String]) -> Result<()> {
    let parsed: Vec<Frame> = frames
        .iter()
        .map(|t| Frame::from_candump(t))
        .collect::<Result<_, _>>()?;
    let bus = SocketCanBus::open(
        iface,
        &SocketCanOptions {
            allow_tx,
            ..Default::default()
        },
    )?;
    for f in &parsed {
        bus.send(f).await?;
    }
    Ok(())
}

fn fmt_time(t: SystemTime) -> String {
    let d = t
        .duration_since(SystemTime::UNIX_EPOCH)
        .unwrap_or(Duration::ZERO);
    format!("({}.{:06})", d.as_secs(), d.subsec_micros())
}

fn fmt_value(v: SignalValue, unit: &str) -> String {
    match v {
        SignalValue::Value(x) if unit.is_empty() => format!("{x}"),
        SignalValue::Value(x) => format!("{x} {unit}"),
        other => other.to_string(),
    }
}

/// One decoded line: `(sec.usec) 0CFE48F0 PGN 65096 SA F0 WheelBasedSpeedDistance Sig=v unit ...`.
pub fn line(db: &Database, map: Option<&MappedCodec>, frame: &Frame, ts: SystemTime) -> String {
    let mut s = format!("{} {}", fmt_time(ts), frame.to_candump());
    if let Some(id) = frame.j1939_id() {
        s.push_str(&format!(" PGN {} SA {:02X}", id.pgn, id.source_address));
        if let Some(da) = id.destination {
            s.push_str(&format!(" DA {da:02X}"));
        }
    }
    match db.message_for(frame) {
        Some(m) => {
            s.push(' ');
            s.push_str(&m.name);
            for (sig, v) in m.decode(frame) {
                s.push_str(&format!(" {}={}", sig.name, fmt_value(v, &sig.unit)));
            }
            if let Some((_, vals)) = map.and_then(|c| c.decode_incoming(frame)) {
                s.push_str(" |");
                for (n, v) in vals {
                    s.push_str(&format!(
                        " {n}={}",
                        v.map_or_else(|| "n/a".to_string(), |x| format!("{x}"))
                    ));
                }
            }
        }
        None => s.push_str(" (unknown)"),
    }
    s
}

async fn monitor(
    iface: &str,
    dbc: Option<PathBuf>,
    map: Option<PathBuf>,
    table: bool,
    count: Option<u64>,
) -> Result<()> {
    let db = match &dbc {
        Some(p) => Database::from_file(p)?,
        None => Database::isobus(),
    };
    let codec = match &map {
        Some(p) => Some(MappedCodec::from_files(p, dbc.as_deref())?),
        None => None,
    };
    let bus = SocketCanBus::open(iface, &SocketCanOptions::default())?;
    eprintln!(
        "monitoring {iface} ({} messages in the DBC); Ctrl-C to stop",
        db.messages().len()
    );
    let mut latest: BTreeMap<String, (String, SystemTime)> = BTreeMap::new();
    let mut seen = 0u64;
    let mut last_draw = std::time::Instant::now();
    let stdout = std::io::stdout();
    // One SIGINT listener for the whole run, so a Ctrl-C between two frames is not missed.
    let sigint = tokio::signal::ctrl_c();
    tokio::pin!(sigint);
    loop {
        let ev = tokio::select! {
            _ = &mut sigint => break,
            ev = bus.recv() => ev?,
        };
        let mut out = stdout.lock();
        match ev {
            BusEvent::Frame { frame, timestamp } => {
                seen += 1;
                if table {
                    record_latest(&db, &frame, timestamp, &mut latest);
                    if last_draw.elapsed() >= Duration::from_millis(250) {
                        draw(&mut out, &latest)?;
                        last_draw = std::time::Instant::now();
                    }
                } else {
                    writeln!(out, "{}", line(&db, codec.as_ref(), &frame, timestamp))?;
                }
            }
            BusEvent::Error(e) => writeln!(
                out,
                "{} ERROR class 0x{:08X}: {}",
                fmt_time(SystemTime::now()),
                e.class,
                e.description
            )?,
            BusEvent::InterfaceDown { reason } => writeln!(
                out,
                "{} INTERFACE DOWN: {reason}",
                fmt_time(SystemTime::now())
            )?,
            BusEvent::InterfaceUp => writeln!(out, "{} INTERFACE UP", fmt_time(SystemTime::now()))?,
        }
        out.flush()?;
        if count.is_some_and(|n| seen >= n) {
            break;
        }
    }
    if table {
        draw(&mut stdout.lock(), &latest)?;
    }
    let st = bus.stats();
    eprintln!(
        "{seen} frames, {} error frames, {} socket drops",
        st.errors_rx, st.socket_drops
    );
    Ok(())
}

fn record_latest(
    db: &Database,
    frame: &Frame,
    ts: SystemTime,
    latest: &mut BTreeMap<String, (String, SystemTime)>,
) {
    let Some(m): Option<&MessageDef> = db.message_for(frame) else {
        return;
    };
    let sa = J1939Id::from_raw(frame.id()).source_address;
    for (sig, v) in m.decode(frame) {
        latest.insert(
            format!("{}.{} (SA {sa:02X})", m.name, sig.name),
            (fmt_value(v, &sig.unit), ts),
        );
    }
}

fn draw(out: &mut impl Write, latest: &BTreeMap<String, (String, SystemTime)>) -> Result<()> {
    write!(out, "\x1b[2J\x1b[H")?;
    writeln!(out, "{:<60} {:>22}  last seen", "signal", "value")?;
    for (k, (v, t)) in latest {
        writeln!(out, "{k:<60} {v:>22}  {}", fmt_time(*t))?;
    }
    Ok(())
}
