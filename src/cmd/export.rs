//! `hitchbench export REC.mcap --format candump|csv [--channel C] [--out F] [--partial]`:
//! - `candump`: the raw frames of `/can/rx` and `/can/tx` (or one of them with `--channel`) in
//!   log-time order as `candump -L` text, `(sec.usec) IFACE ID#DATA` (3 hex digits for standard,
//!   8 for extended identifiers), which `canplayer -I` and python-can's `CanutilsLogReader` read.
//! - `csv`: one JSON channel flattened to columns (`/plant/state` by default, else the first
//!   `/can/decoded/*`): `log_time_s`, then one column per scalar field, nested objects as
//!   `a.b`, arrays as `a[i]`, null as an empty cell.
use std::collections::{HashMap, HashSet};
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

/// Runs `body` on the output (the `--out` file, else standard output), buffered, and flushes.
/// A file output is written to a temporary file in its folder (refused first when it is the
/// recording or exists without `--force`) and renamed into place when `body` succeeded.
/// Returns what `body` returns (the number of records written).
fn write_out(args: &Args, body: impl FnOnce(&mut dyn Write) -> Result<usize>) -> Result<usize> {
    match &args.out {
        Some(p) => {
            hitchbench_files::check_output(p, &[&args.recording], args.force)?;
            let f = hitchbench_files::AtomicFile::create(p, args.force)?;
            let mut w = std::io::BufWriter::with_capacity(1 << 16, f);
            let n = body(&mut w)?;
            let f = w
                .into_inner()
                .map_err(|e| e.into_error())
                .with_context(|| format!("writing {}", p.display()))?;
            f.commit()?;
            Ok(n)
        }
        None => {
            let stdout = std::io::stdout();
            let mut w = std::io::BufWriter::with_capacity(1 << 16, stdout.lock());
            let n = body(&mut w)?;
            w.flush().context("writing to standard output")?;
            Ok(n)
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
    write_out(args, |w| {
        let mut n = 0usize;
        r.for_each_can_frame(&dirs, |f| {
            let iface = args.iface.as_deref().unwrap_or(&f.interface);
            let iface = if iface.is_empty() { "can0" } else { iface };
            writeln!(w, "{}", candump_line(&f, iface)).context("writing the candump log")?;
            n += 1;
            Ok::<(), anyhow::Error>(())
        })
        .with_context(|| format!("reading CAN frames of {}", r.path().display()))?;
        Ok(n)
    })
}

/// Calls `f` with the flattened name (`a.b`, `a[i]`) and value of every scalar in `v`, in
/// document order; `path` is the prefix and is restored on return.
fn flatten(path: &mut String, v: &serde_json::Value, f: &mut dyn FnMut(&str, &serde_json::Value)) {
    use serde_json::Value;
    let len = path.len();
    match v {
        Value::Object(m) => {
            for (k, x) in m {
                if len > 0 {
                    path.push('.');
                }
                path.push_str(k);
                flatten(path, x, f);
                path.truncate(len);
            }
        }
        Value::Array(a) => {
            for (i, x) in a.iter().enumerate() {
                let _ = write!(path, "[{i}]");
                flatten(path, x, f);
                path.truncate(len);
            }
        }
        scalar => f(path, scalar),
    }
}

/// The payload's JSON structure without its scalar values: the bytes outside strings that
/// are not numbers, `true`, `false`, `null` or whitespace. Two payloads with the same skeleton
/// flatten to the same column names (object keys, array lengths and nesting are all in it;
/// string values too, which only makes it stricter), so the column pass parses one payload
/// per distinct skeleton.
fn skeleton(data: &[u8], out: &mut Vec<u8>) {
    out.clear();
    let mut i = 0;
    while i < data.len() {
        // Skip the bytes that are not kept (digits, signs, letters of literals, whitespace)
        // in a tight loop; stop at a structural byte or a quote.
        let Some(k) = data
            .get(i..)
            .and_then(|rest| rest.iter().position(|&c| KEPT[usize::from(c)]))
        else {
            break;
        };
        i += k;
        if data.get(i) == Some(&b'"') {
            let end = string_end(data, i).unwrap_or(data.len());
            out.extend_from_slice(data.get(i..end).unwrap_or(&[]));
            i = end;
        } else {
            out.extend_from_slice(data.get(i..=i).unwrap_or(&[]));
            i += 1;
        }
    }
}

/// The bytes [`skeleton`] keeps outside strings, and the quote that opens one.
const KEPT: [bool; 256] = {
    let mut t = [false; 256];
    let kept = *b"{}[]:,\"";
    let mut i = 0;
    while i < kept.len() {
        t[kept[i] as usize] = true;
        i += 1;
    }
    t
};

/// The index just past the string that opens with the quote at `start` (`None` when it is
/// not closed): the next `"` not escaped by a `\`, found with `memchr`.
fn string_end(data: &[u8], start: usize) -> Option<usize> {
    let mut i = start + 1;
    loop {
        let k = memchr::memchr2(b'"', b'\\', data.get(i..)?)?;
        i += k;
        if data.get(i) == Some(&b'\\') {
            i += 2;
        } else {
            return Some(i + 1);
        }
    }
}

/// A small scanner over one JSON payload for the CSV fast path: the scalars in text order,
/// with their flattened names (`a.b`, `a[i]`, as [`flatten`] names them) when asked. Strings
/// are given with their quotes. `None` when the text is not the plain JSON this scanner reads
/// (then the caller parses it with `serde_json`): malformed, or an object key with an escape.
struct Scan<'a> {
    b: &'a [u8],
    i: usize,
}

impl<'a> Scan<'a> {
    fn ws(&mut self) {
        while self.b.get(self.i).is_some_and(|c| c.is_ascii_whitespace()) {
            self.i += 1;
        }
    }

    /// Skips a string starting at its opening quote; returns its bytes with the quotes.
    fn string(&mut self) -> Option<&'a [u8]> {
        let start = self.i;
        if self.b.get(self.i) != Some(&b'"') {
            return None;
        }
        let end = string_end(self.b, start)?;
        self.i = end;
        self.b.get(start..end)
    }

    /// One value; calls `out(name, raw)` per scalar. `path` is `None` when names are not
    /// needed (the per-message pass), else the prefix (restored on return).
    fn value(
        &mut self,
        path: &mut Option<String>,
        out: &mut dyn FnMut(Option<&str>, &'a [u8]),
    ) -> Option<()> {
        self.ws();
        match *self.b.get(self.i)? {
            b'{' => {
                self.i += 1;
                self.ws();
                if self.b.get(self.i) == Some(&b'}') {
                    self.i += 1;
                    return Some(());
                }
                loop {
                    self.ws();
                    let key = self.string()?;
                    let key = key.get(1..key.len() - 1)?;
                    if key.contains(&b'\\') {
                        return None;
                    }
                    self.ws();
                    if self.b.get(self.i) != Some(&b':') {
                        return None;
                    }
                    self.i += 1;
                    let len = path.as_ref().map_or(0, String::len);
                    if let Some(p) = path.as_mut() {
                        if len > 0 {
                            p.push('.');
                        }
                        p.push_str(std::str::from_utf8(key).ok()?);
                    }
                    self.value(path, out)?;
                    if let Some(p) = path.as_mut() {
                        p.truncate(len);
                    }
                    self.ws();
                    match *self.b.get(self.i)? {
                        b',' => self.i += 1,
                        b'}' => {
                            self.i += 1;
                            return Some(());
                        }
                        _ => return None,
                    }
                }
            }
            b'[' => {
                self.i += 1;
                self.ws();
                if self.b.get(self.i) == Some(&b']') {
                    self.i += 1;
                    return Some(());
                }
                let mut k = 0usize;
                loop {
                    let len = path.as_ref().map_or(0, String::len);
                    if let Some(p) = path.as_mut() {
                        let _ = write!(p, "[{k}]");
                    }
                    self.value(path, out)?;
                    if let Some(p) = path.as_mut() {
                        p.truncate(len);
                    }
                    k += 1;
                    self.ws();
                    match *self.b.get(self.i)? {
                        b',' => self.i += 1,
                        b']' => {
                            self.i += 1;
                            return Some(());
                        }
                        _ => return None,
                    }
                }
            }
            b'"' => {
                let s = self.string()?;
                out(path.as_deref(), s);
                Some(())
            }
            _ => {
                let start = self.i;
                while self
                    .b
                    .get(self.i)
                    .is_some_and(|c| !matches!(c, b',' | b'}' | b']') && !c.is_ascii_whitespace())
                {
                    self.i += 1;
                }
                let raw = self.b.get(start..self.i)?;
                if !plain_scalar(raw) {
                    return None;
                }
                out(path.as_deref(), raw);
                Some(())
            }
        }
    }

    /// The whole payload (one value, then only whitespace).
    fn all(
        b: &'a [u8],
        path: &mut Option<String>,
        out: &mut dyn FnMut(Option<&str>, &'a [u8]),
    ) -> Option<()> {
        let mut s = Scan { b, i: 0 };
        s.value(path, out)?;
        s.ws();
        (s.i == b.len()).then_some(())
    }
}

/// `true`, `false`, `null` or a JSON number (`-? int frac? exp?`, checked by its grammar), so
/// that the fast path writes only what `serde_json` would have accepted.
fn plain_scalar(raw: &[u8]) -> bool {
    if matches!(raw, b"true" | b"false" | b"null") {
        return true;
    }
    let mut i = usize::from(raw.first() == Some(&b'-'));
    let digits = |i: &mut usize| {
        let s = *i;
        while raw.get(*i).is_some_and(u8::is_ascii_digit) {
            *i += 1;
        }
        *i - s
    };
    let int_start = i;
    let n = digits(&mut i);
    if n == 0 || (n > 1 && raw.get(int_start) == Some(&b'0')) {
        return false;
    }
    if raw.get(i) == Some(&b'.') {
        i += 1;
        if digits(&mut i) == 0 {
            return false;
        }
    }
    if matches!(raw.get(i), Some(b'e' | b'E')) {
        i += 1;
        if matches!(raw.get(i), Some(b'+' | b'-')) {
            i += 1;
        }
        if digits(&mut i) == 0 {
            return false;
        }
    }
    i == raw.len()
}

/// A scalar's raw JSON text as a CSV cell, as the `serde_json` path writes it: numbers and
/// booleans as recorded, `null` empty, strings without their quotes (unescaped when they have
/// an escape).
fn raw_cell(raw: &[u8], cell: &mut Vec<u8>) {
    cell.clear();
    match raw.first() {
        Some(b'"') => {
            let inner = raw.get(1..raw.len().saturating_sub(1)).unwrap_or(&[]);
            if inner.contains(&b'\\') {
                if let Ok(s) = serde_json::from_slice::<String>(raw) {
                    cell.extend_from_slice(s.as_bytes());
                }
            } else {
                cell.extend_from_slice(inner);
            }
        }
        _ if raw == b"null" => {}
        _ => cell.extend_from_slice(raw),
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
    let parse = |m: &hitchbench_record::RecordedMessage| -> Result<serde_json::Value> {
        serde_json::from_slice(&m.data).with_context(|| {
            format!(
                "{}: message {} on {topic} at log time {} ns is not JSON",
                r.path().display(),
                m.sequence,
                m.log_time_ns
            )
        })
    };
    // Pass 1, the columns: union over all messages, in first-seen order (log-time order).
    let mut columns: Vec<String> = Vec::new();
    let mut index: HashMap<String, usize> = HashMap::new();
    let mut seen: HashSet<Vec<u8>> = HashSet::new();
    let mut last_seen: Vec<u8> = Vec::new();
    let mut skel = Vec::new();
    let mut path = String::new();
    r.try_for_each_message_by_time(&[&topic], |m| {
        skeleton(&m.data, &mut skel);
        if skel == last_seen || seen.contains(&skel) {
            return Ok(());
        }
        last_seen.clone_from(&skel);
        let v = parse(&m)?;
        flatten(&mut path, &v, &mut |k, _| {
            if !index.contains_key(k) {
                index.insert(k.to_string(), columns.len());
                columns.push(k.to_string());
            }
        });
        seen.insert(std::mem::take(&mut skel));
        Ok::<(), anyhow::Error>(())
    })?;
    // Pass 2, the rows. Fast path: per distinct skeleton, the column of each scalar in text
    // order (found once by naming the scalars), then each payload is only scanned. A payload
    // the scanner does not read goes through `serde_json`.
    let mut plans: Vec<Option<Vec<usize>>> = Vec::new();
    let mut plan_of: HashMap<Vec<u8>, usize> = HashMap::new();
    let mut last: Option<(Vec<u8>, usize)> = None;
    write_out(args, |w| {
        let mut out = csv::Writer::from_writer(w);
        let mut header = vec!["log_time_s".to_string()];
        header.extend(columns.iter().cloned());
        out.write_record(&header)?;
        let mut row: Vec<Vec<u8>> = vec![Vec::new(); columns.len() + 1];
        let mut n = 0usize;
        r.try_for_each_message_by_time(&[&topic], |m| {
            for cell in row.iter_mut() {
                cell.clear();
            }
            let t = m.log_time_ns;
            if let Some(first) = row.first_mut() {
                let _ = write!(first, "{}.{:09}", t / 1_000_000_000, t % 1_000_000_000);
            }
            skeleton(&m.data, &mut skel);
            // Consecutive payloads mostly share a skeleton: compare with the last one before
            // hashing.
            let pi = match &last {
                Some((k, i)) if *k == skel => *i,
                _ => {
                    let i = match plan_of.get(&skel) {
                        Some(&i) => i,
                        None => {
                            let mut cols = Vec::new();
                            let mut named = Some(String::new());
                            let ok = Scan::all(&m.data, &mut named, &mut |name, _| {
                                cols.push(
                                    name.and_then(|k| index.get(k).copied())
                                        .unwrap_or(usize::MAX),
                                );
                            });
                            let plan = ok
                                .map(|()| cols)
                                .filter(|c| c.iter().all(|&i| i != usize::MAX));
                            plans.push(plan);
                            plan_of.insert(skel.clone(), plans.len() - 1);
                            plans.len() - 1
                        }
                    };
                    last = Some((skel.clone(), i));
                    i
                }
            };
            let fast = match plans.get(pi).and_then(Option::as_ref) {
                Some(cols) => {
                    let mut k = 0usize;
                    let mut none = None;
                    Scan::all(&m.data, &mut none, &mut |_, raw| {
                        if let Some(cell) = cols.get(k).and_then(|&i| row.get_mut(i + 1)) {
                            raw_cell(raw, cell);
                        }
                        k += 1;
                    })
                    .is_some()
                        && k == cols.len()
                }
                None => false,
            };
            if !fast {
                let v = parse(&m)?;
                for cell in row.iter_mut().skip(1) {
                    cell.clear();
                }
                flatten(&mut path, &v, &mut |k, x| {
                    if let Some(slot) = index.get(k).and_then(|&i| row.get_mut(i + 1)) {
                        use serde_json::Value;
                        let _ = match x {
                            Value::Bool(b) => write!(slot, "{b}"),
                            Value::Number(n) => write!(slot, "{n}"),
                            Value::String(s) => {
                                slot.extend_from_slice(s.as_bytes());
                                Ok(())
                            }
                            _ => Ok(()),
                        };
                    }
                });
            }
            out.write_record(&row)?;
            n += 1;
            Ok::<(), anyhow::Error>(())
        })?;
        out.flush().context("writing the CSV")?;
        Ok(n)
    })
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

#[cfg(test)]
mod tests {
    use super::*;

    /// The scanner's (name, cell) pairs against `serde_json`'s parse through [`flatten`]: the
    /// same names, the same strings, the same numbers (compared as parsed numbers).
    #[test]
    fn the_csv_scanner_names_and_reads_scalars_as_serde_json_does() {
        let payloads = [
            r#"{"t_s":0.01,"depth_m":0.2512,"ok":true,"none":null,"n":-3}"#,
            r#"{"b":{"y":[1,2,{"z":"a\"b\\c"}],"x":"plain"},"a":1e-7,"e":{},"f":[]}"#,
            r#" { "s" : "x,y" , "u" : 18446744073709551615 , "v" : [ [ 1.5 ] , [ ] ] } "#,
            r#"{"k":"caf\u00e9","arr":[true,false,null]}"#,
        ];
        for p in payloads {
            let v: serde_json::Value = serde_json::from_str(p).unwrap();
            let mut want = Vec::new();
            flatten(&mut String::new(), &v, &mut |k, x| {
                let cell = match x {
                    serde_json::Value::Bool(b) => b.to_string(),
                    serde_json::Value::Number(n) => n.to_string(),
                    serde_json::Value::String(s) => s.clone(),
                    _ => String::new(),
                };
                want.push((k.to_string(), cell));
            });
            let mut got = Vec::new();
            let mut named = Some(String::new());
            Scan::all(p.as_bytes(), &mut named, &mut |k, raw| {
                let mut cell = Vec::new();
                raw_cell(raw, &mut cell);
                got.push((k.unwrap().to_string(), String::from_utf8(cell).unwrap()));
            })
            .unwrap_or_else(|| panic!("scanner refused {p}"));
            want.sort();
            got.sort();
            assert_eq!(got.len(), want.len(), "{p}");
            for ((gk, gc), (wk, wc)) in got.iter().zip(&want) {
                assert_eq!(gk, wk, "{p}");
                match (gc.parse::<f64>(), wc.parse::<f64>()) {
                    (Ok(a), Ok(b)) => assert_eq!(a, b, "{p}: {gk}"),
                    _ => assert_eq!(gc, wc, "{p}: {gk}"),
                }
            }
        }
        // Not plain JSON: refused, so the caller falls back to serde_json.
        for bad in [
            r#"{"a":1"#,
            r#"{"a\u0041":1}"#,
            r#"{"a":1} x"#,
            r#"{"a":}"#,
            r#"{"a":1.2.3}"#,
            r#"{"a":tru}"#,
            r#"{"a":01}"#,
            r#"{"a":-}"#,
            r#"{"a":1e}"#,
            r#"{"a":"x\"}"#,
        ] {
            assert!(
                Scan::all(bad.as_bytes(), &mut Some(String::new()), &mut |_, _| {}).is_none(),
                "{bad}"
            );
        }
    }
}
