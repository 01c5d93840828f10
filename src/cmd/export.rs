//! `hitchbench export REC.mcap --format candump|csv [--channel C] [--out F] [--partial]`:
//! - `candump`: the raw frames of `/can/rx` and `/can/tx` (or one of them with `--channel`) in
//!   log-time order as `candump -L` text, `(sec.usec) IFACE ID#DATA` (3 hex digits for standard,
//!   8 for extended identifiers), which `canplayer -I` and python-can's `CanutilsLogReader` read.
//! - `csv`: one JSON channel flattened to columns (`/plant/state` by default, else the first
//!   `/can/decoded/*`): `log_time_s`, then one column per scalar field, nested objects as
//!   `a.b`, arrays as `a[i]`, null as an empty cell.
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::io::Write;
use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use hitchbench_record::records::{
    TOPIC_CAN_RX, TOPIC_CAN_TX, TOPIC_DECODED_PREFIX, TOPIC_PLANT_STATE,
};
use hitchbench_record::{CanDirection, RecordedCanFrame, RecordingReader};

use super::inspect::open_recording;

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Format {
    /// `candump -L` log text.
    Candump,
    /// CSV of one JSON channel (decoded signals, plant state).
    Csv,
}

#[derive(Debug, clap::Args)]
pub struct Args {
    /// The recording.
    pub recording: PathBuf,
    /// Output format.
    #[arg(long, value_enum)]
    pub format: Format,
    /// Channel (topic): for candump `/can/rx` or `/can/tx` (default both); for csv any JSON
    /// channel (default `/plant/state`, else the first `/can/decoded/*`).
    #[arg(long)]
    pub channel: Option<String>,
    /// Interface name to write in the candump log instead of the recorded one.
    #[arg(long)]
    pub iface: Option<String>,
    /// Output file (default: standard output); written to a temporary file beside it and
    /// renamed when complete.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Replace an existing --out file.
    #[arg(long)]
    pub force: bool,
    /// Use the readable part of a truncated or damaged recording.
    #[arg(long)]
    pub partial: bool,
}

/// One frame as a `candump -L` line (without newline). Log time in ns since the Unix epoch (or
/// of the run's virtual clock) becomes `(sec.usec)`, truncated to microseconds as candump does.
/// Remote frames print `ID#R` (plus the DLC digit when non-zero), error frames carry the
/// `CAN_ERR_FLAG` (0x20000000) in an 8-digit id, CAN FD frames use `ID##<flags><data>`.
pub fn candump_line(f: &RecordedCanFrame, iface: &str) -> String {
    let secs = f.log_time_ns / 1_000_000_000;
    let usec = (f.log_time_ns % 1_000_000_000) / 1_000;
    let mut s = format!("({secs}.{usec:06}) {iface} ");
    let fr = &f.frame;
    if fr.error {
        let _ = write!(s, "{:08X}#", fr.id | 0x2000_0000);
    } else if fr.extended {
        let _ = write!(s, "{:08X}#", fr.id);
    } else {
        let _ = write!(s, "{:03X}#", fr.id);
    }
    if fr.rtr {
        s.push('R');
        if (1..=8).contains(&f.dlc) {
            let _ = write!(s, "{}", f.dlc);
        }
        return s;
    }
    if fr.data().len() > 8 {
        s.push_str("#0");
    }
    for b in fr.data() {
        let _ = write!(s, "{b:02X}");
    }
    s
}

fn write_out(args: &Args, text: &str) -> Result<()> {
    match &args.out {
        Some(p) => {
            hitchbench_files::AtomicFile::write_all(
                p,
                &[&args.recording],
                args.force,
                text.as_bytes(),
            )?;
            Ok(())
        }
        None => {
            let mut o = std::io::stdout().lock();
            o.write_all(text.as_bytes())
                .context("writing to standard output")?;
            o.flush().context("writing to standard output")
        }
    }
}

fn export_candump(r: &RecordingReader, args: &Args) -> Result<usize> {
    let dirs: Vec<CanDirection> = match args.channel.as_deref() {
        None => vec![CanDirection::Rx, CanDirection::Tx],
        Some(TOPIC_CAN_RX) => vec![CanDirection::Rx],
        Some(TOPIC_CAN_TX) => vec![CanDirection::Tx],
        Some(other) => bail!(
            "--format candump exports raw CAN frames: --channel must be {TOPIC_CAN_RX} or {TOPIC_CAN_TX}, not {other}"
        ),
    };
    let frames = r
        .can_frames(&dirs)
        .with_context(|| format!("reading CAN frames of {}", r.path().display()))?;
    let mut text = String::with_capacity(frames.len() * 48);
    for f in &frames {
        let iface = args.iface.as_deref().unwrap_or(&f.interface);
        let iface = if iface.is_empty() { "can0" } else { iface };
        text.push_str(&candump_line(f, iface));
        text.push('\n');
    }
    write_out(args, &text)?;
    Ok(frames.len())
}

/// Flattens a JSON value into `columns` (`a.b`, `a[i]`); scalars as CSV cell text.
fn flatten(prefix: &str, v: &serde_json::Value, out: &mut Vec<(String, String)>) {
    use serde_json::Value;
    match v {
        Value::Object(m) => {
            for (k, x) in m {
                let key = if prefix.is_empty() {
                    k.clone()
                } else {
                    format!("{prefix}.{k}")
                };
                flatten(&key, x, out);
            }
        }
        Value::Array(a) => {
            for (i, x) in a.iter().enumerate() {
                flatten(&format!("{prefix}[{i}]"), x, out);
            }
        }
        Value::Null => out.push((prefix.to_string(), String::new())),
        Value::Bool(b) => out.push((prefix.to_string(), b.to_string())),
        Value::Number(n) => out.push((prefix.to_string(), n.to_string())),
        Value::String(s) => out.push((prefix.to_string(), s.clone())),
    }
}

fn export_csv(r: &RecordingReader, args: &Args) -> Result<usize> {
    let topic = match &args.channel {
        Some(c) => c.clone(),
        None => {
            if r.channel(TOPIC_PLANT_STATE)
                .is_some_and(|c| c.message_count > 0)
            {
                TOPIC_PLANT_STATE.to_string()
            } else if let Some(c) = r
                .channels()
                .find(|c| c.topic.starts_with(TOPIC_DECODED_PREFIX) && c.message_count > 0)
            {
                c.topic.clone()
            } else {
                bail!(
                    "{}: no {TOPIC_PLANT_STATE} or {TOPIC_DECODED_PREFIX}* messages to export; name a channel with --channel (see `hitchbench inspect`)",
                    r.path().display()
                )
            }
        }
    };
    let Some(ch) = r.channel(&topic) else {
        let have: Vec<&str> = r.channels().map(|c| c.topic.as_str()).collect();
        bail!(
            "{}: no channel {topic}; the recording has {}",
            r.path().display(),
            have.join(", ")
        );
    };
    if ch.message_encoding != "json" {
        bail!(
            "{}: channel {topic} has message encoding {:?}, csv export needs json",
            r.path().display(),
            ch.message_encoding
        );
    }
    // Columns: union over all messages, in first-seen order.
    let mut columns: Vec<String> = Vec::new();
    let mut index: BTreeMap<String, usize> = BTreeMap::new();
    let mut rows: Vec<(u64, Vec<(String, String)>)> = Vec::new();
    for m in r.messages(&[&topic]) {
        let v: serde_json::Value = serde_json::from_slice(&m.data).with_context(|| {
            format!(
                "{}: message {} on {topic} at log time {} ns is not JSON",
                r.path().display(),
                m.sequence,
                m.log_time_ns
            )
        })?;
        let mut cells = Vec::new();
        flatten("", &v, &mut cells);
        for (k, _) in &cells {
            if !index.contains_key(k) {
                index.insert(k.clone(), columns.len());
                columns.push(k.clone());
            }
        }
        rows.push((m.log_time_ns, cells));
    }
    let mut w = csv::Writer::from_writer(Vec::new());
    let mut header = vec!["log_time_s".to_string()];
    header.extend(columns.iter().cloned());
    w.write_record(&header)?;
    for (t, cells) in &rows {
        let mut rec = vec![String::new(); columns.len() + 1];
        if let Some(first) = rec.first_mut() {
            *first = format!("{}.{:09}", t / 1_000_000_000, t % 1_000_000_000);
        }
        for (k, v) in cells {
            if let Some(slot) = index.get(k).and_then(|&i| rec.get_mut(i + 1)) {
                *slot = v.clone();
            }
        }
        w.write_record(&rec)?;
    }
    let bytes = w.into_inner().context("finishing the CSV")?;
    write_out(args, &String::from_utf8_lossy(&bytes))?;
    Ok(rows.len())
}

pub fn run(args: Args) -> Result<()> {
    // Refused before reading: an output that is the recording (or exists without --force).
    if let Some(p) = &args.out {
        hitchbench_files::check_output(p, &[&args.recording], args.force)?;
    }
    let r = open_recording(&args.recording, args.partial)?;
    let n = match args.format {
        Format::Candump => export_candump(&r, &args)?,
        Format::Csv => export_csv(&r, &args)?,
    };
    if let Some(p) = &args.out {
        eprintln!("wrote {n} records to {}", p.display());
    }
    Ok(())
}
