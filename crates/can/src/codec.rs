//! DBC-driven signal codec: `can-dbc` parses the file, this module compiles every signal into a
//! shift-and-mask extractor over one 64-bit word so encode and decode are branch-light and
//! allocation-free.
//!
//! Bit numbering (Vector DBC convention):
//! * Intel (`@1`, little-endian): the start bit is the LSB; with the 8 data bytes read as a
//!   little-endian `u64`, the signal is `(word >> start) & mask`.
//! * Motorola (`@0`, big-endian): the start bit is the MSB in "sawtooth" numbering (byte `b/8`,
//!   bit `b%8`, bit 7 = MSB of the byte). With the bytes read as a big-endian `u64`, DBC bit `b`
//!   is word bit `(7 - b/8)*8 + b%8` and the signal's LSB sits `size - 1` below its MSB.
//!
//! Physical value: `phys = raw * factor + offset` (raw sign-extended for `-` signals).
//!
//! ISOBUS / J1939 rules (SAE J1939-71 §5.1.4 parameter ranges, ISO 11783-7):
//! * Encoding starts from all-ones for messages with `VFrameFormat` = `J1939PG`, so reserved and
//!   unused bits are sent as 1 (other messages start from zeros).
//! * With [`MissingRule::J1939`] a raw value in the error / not-available ranges decodes as
//!   missing: for `n >= 8` bits, raw `>= 0xFB << (n-8)` is missing (`0xFE..` error, `0xFF..` not
//!   available, `0xFB..0xFD..` reserved), i.e. 1 byte `>= 0xFB`, 2 bytes `>= 0xFB00`, 4 bytes
//!   `>= 0xFB00_0000`; for `2 <= n < 8` bits the top value (all ones) is not available and the one
//!   below it is error (2 bits: `0b10` error, `0b11` n/a; 3 bits: 6/7; 6 bits: 62/63); 1-bit
//!   signals are never missing. The rule is the default for J1939PG messages and can be set per
//!   signal with the DBC signal attribute `HbMissingRule` (string or enum `"none"` / `"j1939"`).

use crate::frame::Frame;
use crate::id::{J1939Id, Pgn};
use can_dbc::{AttributeValue, AttributeValueType, Dbc, MessageId, MultiplexIndicator};

/// Per-signal rule for "error" / "not available" raw values.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Deserialize, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum MissingRule {
    /// Every raw value is a number.
    None,
    /// SAE J1939-71 ranges (see the module docs).
    J1939,
}

/// Byte order of a signal.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ByteOrder {
    /// Little-endian (`@1`).
    Intel,
    /// Big-endian (`@0`).
    Motorola,
}

/// A decoded signal.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum SignalValue {
    /// A physical value (DBC units).
    Value(f64),
    /// The J1939 "error" indicator range.
    Error,
    /// The J1939 "not available" range.
    NotAvailable,
    /// A J1939 reserved or parameter-specific range.
    Reserved,
    /// The frame is too short to carry the signal.
    Absent,
}

impl SignalValue {
    /// The number, or `None` for every kind of missing value.
    pub fn value(self) -> Option<f64> {
        match self {
            SignalValue::Value(v) => Some(v),
            _ => None,
        }
    }
}

impl std::fmt::Display for SignalValue {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            SignalValue::Value(v) => write!(f, "{v}"),
            SignalValue::Error => f.write_str("error"),
            SignalValue::NotAvailable => f.write_str("n/a"),
            SignalValue::Reserved => f.write_str("reserved"),
            SignalValue::Absent => f.write_str("absent"),
        }
    }
}

/// One compiled signal.
#[derive(Debug, Clone)]
pub struct SignalDef {
    /// DBC signal name.
    pub name: String,
    /// DBC unit text.
    pub unit: String,
    /// DBC comment (`CM_ SG_`), empty if none.
    pub comment: String,
    /// DBC start bit.
    pub start_bit: u32,
    /// Size in bits, 1..=64.
    pub size: u32,
    /// Byte order.
    pub byte_order: ByteOrder,
    /// Two's complement signal.
    pub signed: bool,
    /// `phys = raw * factor + offset`.
    pub factor: f64,
    /// `phys = raw * factor + offset`.
    pub offset: f64,
    /// DBC `[min|max]`, `None` when both are 0 (DBC for "no limit").
    pub range: Option<(f64, f64)>,
    /// Missing-value rule.
    pub missing: MissingRule,
    inv_factor: f64,
    raw_lo: f64,
    raw_hi: f64,
    shift: u32,
    mask: u64,
    min_len: u8,
    /// raw >= this is missing under the J1939 rule (u64::MAX+ for none).
    missing_from: u64,
}

impl SignalDef {
    /// Raw bits from the 8 data bytes (zero-padded).
    #[inline]
    pub fn extract_raw(&self, data: &[u8; 8]) -> u64 {
        let w = match self.byte_order {
            ByteOrder::Intel => u64::from_le_bytes(*data),
            ByteOrder::Motorola => u64::from_be_bytes(*data),
        };
        (w >> self.shift) & self.mask
    }

    /// Classifies and scales a raw value.
    #[inline]
    pub fn raw_to_value(&self, raw: u64) -> SignalValue {
        if raw >= self.missing_from && self.missing == MissingRule::J1939 {
            return self.classify_missing(raw);
        }
        let r = if self.signed && self.size < 64 {
            let s = 64 - self.size;
            (((raw << s) as i64) >> s) as f64
        } else if self.signed {
            raw as i64 as f64
        } else {
            raw as f64
        };
        SignalValue::Value(r * self.factor + self.offset)
    }

    fn classify_missing(&self, raw: u64) -> SignalValue {
        if self.size >= 8 {
            match raw >> (self.size - 8) {
                0xFE => SignalValue::Error,
                0xFF => SignalValue::NotAvailable,
                _ => SignalValue::Reserved,
            }
        } else if raw == self.mask {
            SignalValue::NotAvailable
        } else {
            SignalValue::Error
        }
    }

    /// Decodes the signal from a frame's data (`len` valid bytes, zero-padded to 8).
    #[inline]
    pub fn decode(&self, data: &[u8; 8], len: usize) -> SignalValue {
        if len < self.min_len as usize {
            return SignalValue::Absent;
        }
        self.raw_to_value(self.extract_raw(data))
    }

    /// Physical value to raw bits, with the DBC min/max and raw-range checks.
    pub fn value_to_raw(&self, value: f64) -> Result<u64, EncodeErrorKind> {
        if !value.is_finite() {
            return Err(EncodeErrorKind::NotFinite);
        }
        if let Some((min, max)) = self.range {
            let eps = self.factor.abs() * 1e-6;
            if value < min - eps || value > max + eps {
                return Err(EncodeErrorKind::OutOfRange { min, max });
            }
        }
        let x = (value - self.offset) * self.inv_factor;
        // Round half away from zero without `f64::round` (a libm call on baseline x86-64).
        let r = x + 0.5f64.copysign(x);
        let (lo, hi) = (self.raw_lo, self.raw_hi);
        // x in (lo - 0.5, hi + 0.5) rounds into [lo, hi]; the casts below truncate toward zero.
        if !(x > lo - 0.5 && x < hi + 0.5) {
            return Err(EncodeErrorKind::RawOverflow {
                min: lo * self.factor + self.offset,
                max: hi * self.factor + self.offset,
            });
        }
        let raw = if self.signed {
            (r as i64) as u64
        } else {
            r as u64
        };
        Ok(raw & self.mask)
    }

    /// The raw pattern sent for a missing value: all ones ("not available") under the J1939
    /// rule, otherwise an error.
    pub fn not_available_raw(&self) -> Option<u64> {
        (self.missing == MissingRule::J1939 && self.size >= 2).then_some(self.mask)
    }

    /// Representable raw range (as f64) for valid values.
    pub fn raw_limits(&self) -> (f64, f64) {
        if self.signed {
            let half = (1u128 << (self.size - 1)) as f64;
            (-half, half - 1.0)
        } else {
            let top = if self.missing_from <= self.mask {
                self.missing_from - 1
            } else {
                self.mask
            };
            (0.0, top as f64)
        }
    }

    /// The bits the signal occupies, as a mask over the 8 data bytes read little-endian
    /// (`u64::from_le_bytes(data) & footprint`).
    pub fn footprint(&self) -> u64 {
        let m = self.mask << self.shift;
        match self.byte_order {
            ByteOrder::Intel => m,
            ByteOrder::Motorola => m.swap_bytes(),
        }
    }

    /// Smallest frame length (bytes) that carries the whole signal.
    pub fn min_len(&self) -> usize {
        self.min_len as usize
    }

    #[inline]
    fn place(&self, words: &mut [u64; 2], raw: u64) {
        let w = match self.byte_order {
            ByteOrder::Intel => &mut words[0],
            ByteOrder::Motorola => &mut words[1],
        };
        *w = (*w & !(self.mask << self.shift)) | ((raw & self.mask) << self.shift);
    }
}

/// One compiled message.
#[derive(Debug, Clone)]
pub struct MessageDef {
    /// DBC message name.
    pub name: String,
    /// Identifier as written in the DBC (29 bits for extended, 11 for standard).
    pub id: u32,
    /// Extended identifier.
    pub extended: bool,
    /// DLC from the DBC (<= 8).
    pub len: u8,
    /// `VFrameFormat` = `J1939PG`: matched by PGN whatever the source, priority and destination.
    pub j1939: bool,
    /// DBC comment (`CM_ BO_`).
    pub comment: String,
    /// Signals in DBC order.
    pub signals: Vec<SignalDef>,
    fill: u64,
    has_motorola: bool,
}

impl MessageDef {
    /// The PGN (J1939PG messages only).
    pub fn pgn(&self) -> Option<Pgn> {
        self.j1939.then(|| J1939Id::from_raw(self.id).pgn)
    }
    /// The DBC identifier as a J1939 identifier (extended messages only).
    pub fn j1939_id(&self) -> Option<J1939Id> {
        self.extended.then(|| J1939Id::from_raw(self.id))
    }
    /// Index of a signal by DBC name.
    pub fn signal_index(&self, name: &str) -> Option<usize> {
        self.signals.iter().position(|s| s.name == name)
    }

    /// Encodes `values` (one per signal, DBC order; `None` = missing) into the message's data
    /// bytes. Missing values are sent as "not available" (J1939 rule) or fail.
    /// Unused and reserved bits keep the fill (ones for J1939PG messages).
    #[inline]
    pub fn encode_data(&self, values: &[Option<f64>]) -> Result<[u8; 8], EncodeError> {
        let mut words = [self.fill, 0];
        for (i, s) in self.signals.iter().enumerate() {
            if s.byte_order == ByteOrder::Intel {
                let raw = self.raw_for(s, values.get(i).copied().flatten())?;
                s.place(&mut words, raw);
            }
        }
        let mut data = words[0].to_le_bytes();
        if self.has_motorola {
            words[1] = u64::from_be_bytes(data);
            for (i, s) in self.signals.iter().enumerate() {
                if s.byte_order == ByteOrder::Motorola {
                    let raw = self.raw_for(s, values.get(i).copied().flatten())?;
                    s.place(&mut words, raw);
                }
            }
            data = words[1].to_be_bytes();
        }
        Ok(data)
    }

    #[inline]
    fn raw_for(&self, s: &SignalDef, v: Option<f64>) -> Result<u64, EncodeError> {
        match v {
            Some(v) => s.value_to_raw(v).map_err(|kind| self.err(s, Some(v), kind)),
            // J1939PG messages send a missing value as all ones (the n/a pattern, or the fill).
            None if self.j1939 => Ok(s.mask),
            None => s
                .not_available_raw()
                .ok_or_else(|| self.err(s, None, EncodeErrorKind::Missing)),
        }
    }

    /// Encodes into a frame with the DBC identifier, optionally replacing the J1939 priority,
    /// source and destination (J1939PG messages only).
    pub fn encode(
        &self,
        values: &[Option<f64>],
        addr: Option<Addressing>,
    ) -> Result<Frame, EncodeError> {
        let data = self.encode_data(values)?;
        Ok(self.frame(data, addr))
    }

    /// A frame of this message from already encoded data.
    #[inline]
    pub fn frame(&self, data: [u8; 8], addr: Option<Addressing>) -> Frame {
        let len = self.len as usize;
        let bytes = data.get(..len).unwrap_or(&data);
        let id = match (addr, self.j1939) {
            (Some(a), true) => a.apply(J1939Id::from_raw(self.id)).to_raw(),
            _ => self.id,
        };
        let f = if self.extended {
            Frame::extended(id, bytes)
        } else {
            Frame::standard(id as u16, bytes)
        };
        f.unwrap_or_else(|| Frame::from_parts(id, data))
    }

    /// Decodes every signal of `frame` into `out` (DBC order; `out` shorter than the signal list
    /// is filled as far as it goes).
    #[inline]
    pub fn decode_into(&self, frame: &Frame, out: &mut [SignalValue]) {
        let data = frame.data8();
        let len = frame.len();
        for (s, o) in self.signals.iter().zip(out.iter_mut()) {
            *o = s.decode(data, len);
        }
    }

    /// Iterator over `(signal, value)` for a frame, no allocation.
    pub fn decode<'a>(
        &'a self,
        frame: &'a Frame,
    ) -> impl Iterator<Item = (&'a SignalDef, SignalValue)> + 'a {
        let data = *frame.data8();
        let len = frame.len();
        self.signals.iter().map(move |s| (s, s.decode(&data, len)))
    }

    fn err(&self, s: &SignalDef, value: Option<f64>, kind: EncodeErrorKind) -> EncodeError {
        EncodeError {
            message: self.name.clone(),
            signal: s.name.clone(),
            value,
            kind,
        }
    }
}

/// J1939 addressing applied to a J1939PG message when sending.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Addressing {
    /// Replaces the priority.
    pub priority: Option<u8>,
    /// Replaces the source address.
    pub source_address: Option<u8>,
    /// Replaces the destination (PDU1 only).
    pub destination: Option<u8>,
}

impl Addressing {
    fn apply(self, mut id: J1939Id) -> J1939Id {
        if let Some(p) = self.priority {
            id.priority = p & 7;
        }
        if let Some(sa) = self.source_address {
            id.source_address = sa;
        }
        if id.pgn.is_pdu1()
            && let Some(da) = self.destination
        {
            id.destination = Some(da);
        }
        id
    }
}

/// Why a value cannot be encoded.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum EncodeErrorKind {
    /// Outside the DBC `[min|max]`.
    OutOfRange {
        /// DBC minimum.
        min: f64,
        /// DBC maximum.
        max: f64,
    },
    /// Does not fit the raw bits (or would fall into the J1939 error / n/a ranges).
    RawOverflow {
        /// Smallest encodable physical value.
        min: f64,
        /// Largest encodable physical value.
        max: f64,
    },
    /// NaN or infinite.
    NotFinite,
    /// No value given and the signal has no "not available" pattern.
    Missing,
}

/// A value that cannot be encoded, naming the message and signal.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("cannot encode {message}.{signal} = {}: {}", fmt_value(*.value), fmt_kind(.kind))]
pub struct EncodeError {
    /// DBC message name.
    pub message: String,
    /// DBC signal name.
    pub signal: String,
    /// The value given (`None` = missing).
    pub value: Option<f64>,
    /// What is wrong.
    pub kind: EncodeErrorKind,
}

fn fmt_value(v: Option<f64>) -> String {
    v.map_or_else(|| "missing".to_string(), |v| v.to_string())
}
fn fmt_kind(k: &EncodeErrorKind) -> String {
    match k {
        EncodeErrorKind::OutOfRange { min, max } => format!("outside the DBC range [{min}, {max}]"),
        EncodeErrorKind::RawOverflow { min, max } => {
            format!("does not fit the signal's raw bits (valid {min} ..= {max})")
        }
        EncodeErrorKind::NotFinite => "not a finite number".to_string(),
        EncodeErrorKind::Missing => {
            "a value is required (the signal has no not-available pattern)".to_string()
        }
    }
}

/// A DBC that cannot be loaded.
#[derive(Debug, thiserror::Error)]
pub enum DbcLoadError {
    /// The file could not be read.
    #[error("cannot read DBC file {path}: {source}")]
    Io {
        /// File path.
        path: String,
        /// OS error.
        source: std::io::Error,
    },
    /// Syntax error (the parser's message carries line and column).
    #[error("DBC syntax error in {path}: {detail}")]
    Parse {
        /// File path or label.
        path: String,
        /// Parser message with the position.
        detail: String,
    },
    /// Two messages the bench could not tell apart.
    #[error("DBC {path}: {what}")]
    Duplicate {
        /// File path or label.
        path: String,
        /// Which messages and what they share.
        what: String,
    },
    /// A signal that cannot be compiled.
    #[error("DBC {path}: message {message} signal {signal}: {what}")]
    Signal {
        /// File path or label.
        path: String,
        /// Message name.
        message: String,
        /// Signal name.
        signal: String,
        /// What is wrong.
        what: String,
    },
}

/// A compiled DBC database.
#[derive(Debug, Clone)]
pub struct Database {
    messages: Vec<MessageDef>,
    /// (raw id with bit 31 for extended, message index), sorted; non-J1939 messages.
    by_id: Vec<(u32, usize)>,
    /// (PGN, message index), sorted; J1939PG messages.
    by_pgn: Vec<(u32, usize)>,
    skipped: Vec<String>,
}

impl Database {
    /// Reads and compiles a DBC file.
    pub fn from_file(path: &std::path::Path) -> Result<Database, DbcLoadError> {
        let label = path.display().to_string();
        let bytes = hitchbench_files::read(path).map_err(|source| DbcLoadError::Io {
            path: label.clone(),
            source,
        })?;
        // DBC files are often cp1252; accept that by mapping invalid UTF-8 bytes 1:1.
        let text = match String::from_utf8(bytes) {
            Ok(s) => s,
            Err(e) => e.into_bytes().iter().map(|&b| b as char).collect(),
        };
        Database::from_str(&text, &label)
    }

    /// Compiles DBC text; `label` names it in errors.
    pub fn from_str(text: &str, label: &str) -> Result<Database, DbcLoadError> {
        let dbc = Dbc::try_from(text).map_err(|e| DbcLoadError::Parse {
            path: label.to_string(),
            detail: e.to_string(),
        })?;
        Database::from_dbc(&dbc, label)
    }

    /// Compiles a parsed DBC. Messages longer than 8 bytes (CAN FD / transport protocol) and
    /// multiplexed messages are skipped with a warning (see [`Database::skipped`]).
    pub fn from_dbc(dbc: &Dbc, label: &str) -> Result<Database, DbcLoadError> {
        let mut messages = Vec::new();
        let mut skipped = Vec::new();
        for m in &dbc.messages {
            if m.size > 8 {
                tracing::warn!(message = %m.name, size = m.size, "DBC message longer than 8 bytes skipped (no CAN FD / TP support)");
                skipped.push(format!("{}: {} bytes", m.name, m.size));
                continue;
            }
            if m.signals
                .iter()
                .any(|s| s.multiplexer_indicator != MultiplexIndicator::Plain)
            {
                tracing::warn!(message = %m.name, "multiplexed DBC message skipped (not supported)");
                skipped.push(format!("{}: multiplexed", m.name));
                continue;
            }
            let (id, extended) = match m.id {
                MessageId::Standard(i) => (u32::from(i), false),
                MessageId::Extended(i) => (i & crate::id::EFF_MASK, true),
            };
            let j1939 = extended && is_j1939pg(dbc, m.id);
            let mut signals = Vec::with_capacity(m.signals.len());
            for s in &m.signals {
                let missing = match dbc.signal_attribute(m.id, &s.name, "HbMissingRule") {
                    Some(v) => parse_missing_rule(dbc, v).ok_or_else(|| DbcLoadError::Signal {
                        path: label.to_string(),
                        message: m.name.clone(),
                        signal: s.name.clone(),
                        what: "HbMissingRule must be \"none\" or \"j1939\"".to_string(),
                    })?,
                    None if j1939 => MissingRule::J1939,
                    None => MissingRule::None,
                };
                let comment = dbc.signal_comment(m.id, &s.name).unwrap_or("").to_string();
                let sig = compile_signal(s, m.size as u32, missing, comment).map_err(|what| {
                    DbcLoadError::Signal {
                        path: label.to_string(),
                        message: m.name.clone(),
                        signal: s.name.clone(),
                        what,
                    }
                })?;
                signals.push(sig);
            }
            check_overlaps(&signals).map_err(|(a, b)| DbcLoadError::Signal {
                path: label.to_string(),
                message: m.name.clone(),
                signal: a,
                what: format!("overlaps signal {b}"),
            })?;
            let has_motorola = signals.iter().any(|s| s.byte_order == ByteOrder::Motorola);
            messages.push(MessageDef {
                name: m.name.clone(),
                id,
                extended,
                len: m.size as u8,
                j1939,
                comment: dbc.message_comment(m.id).unwrap_or("").to_string(),
                signals,
                fill: if j1939 { u64::MAX } else { 0 },
                has_motorola,
            });
        }
        let mut by_id = Vec::new();
        let mut by_pgn = Vec::new();
        for (i, m) in messages.iter().enumerate() {
            if m.j1939 {
                by_pgn.push((J1939Id::from_raw(m.id).pgn.value(), i));
            } else {
                by_id.push((key(m.id, m.extended), i));
            }
        }
        by_id.sort_unstable();
        by_pgn.sort_unstable();
        let name = |i: usize| messages.get(i).map_or("?", |m| m.name.as_str());
        for w in by_id.windows(2) {
            if let [(a, i), (b, j)] = w
                && a == b
            {
                return Err(DbcLoadError::Duplicate {
                    path: label.to_string(),
                    what: format!(
                        "messages {} and {} have the same identifier {:#X}",
                        name(*i),
                        name(*j),
                        a & !0x8000_0000
                    ),
                });
            }
        }
        for w in by_pgn.windows(2) {
            if let [(a, i), (b, j)] = w
                && a == b
            {
                return Err(DbcLoadError::Duplicate {
                    path: label.to_string(),
                    what: format!(
                        "J1939PG messages {} and {} have the same PGN {a} ({a:#X}); frames are matched by PGN, so one of them could never be received",
                        name(*i),
                        name(*j)
                    ),
                });
            }
        }
        for (i, m) in messages.iter().enumerate() {
            if let Some(first) = messages.iter().take(i).find(|o| o.name == m.name) {
                return Err(DbcLoadError::Duplicate {
                    path: label.to_string(),
                    what: format!(
                        "two messages are named {} ({:#X} and {:#X})",
                        m.name, first.id, m.id
                    ),
                });
            }
        }
        Ok(Database {
            messages,
            by_id,
            by_pgn,
            skipped,
        })
    }

    /// The shipped ISOBUS database (`bench-configs/can/isobus.dbc`, embedded).
    pub fn isobus() -> Database {
        match Database::from_str(crate::ISOBUS_DBC, "isobus.dbc (embedded)") {
            Ok(db) => db,
            // The embedded file is tested; an error here is a build defect, not input.
            Err(e) => unreachable!("embedded isobus.dbc does not compile: {e}"),
        }
    }

    /// All messages.
    pub fn messages(&self) -> &[MessageDef] {
        &self.messages
    }
    /// A message by index.
    pub fn message(&self, index: usize) -> Option<&MessageDef> {
        self.messages.get(index)
    }
    /// Index of a message by DBC name.
    pub fn message_index(&self, name: &str) -> Option<usize> {
        self.messages.iter().position(|m| m.name == name)
    }
    /// Messages skipped at load time, with the reason.
    pub fn skipped(&self) -> &[String] {
        &self.skipped
    }

    /// The message a frame belongs to: exact identifier first, then (extended frames) the PGN
    /// of a J1939PG message, whatever the priority, source and destination.
    #[inline]
    pub fn lookup(&self, frame: &Frame) -> Option<usize> {
        let k = key(frame.id(), frame.is_extended());
        if let Ok(i) = self.by_id.binary_search_by_key(&k, |e| e.0) {
            return self.by_id.get(i).map(|e| e.1);
        }
        if frame.is_extended() && !self.by_pgn.is_empty() {
            let pgn = J1939Id::from_raw(frame.id()).pgn.value();
            if let Ok(i) = self.by_pgn.binary_search_by_key(&pgn, |e| e.0) {
                return self.by_pgn.get(i).map(|e| e.1);
            }
        }
        None
    }

    /// Looks a frame up and returns its message.
    #[inline]
    pub fn message_for(&self, frame: &Frame) -> Option<&MessageDef> {
        self.lookup(frame).and_then(|i| self.messages.get(i))
    }
}

fn footprint(s: &SignalDef) -> u64 {
    s.footprint()
}

fn check_overlaps(signals: &[SignalDef]) -> Result<(), (String, String)> {
    for (i, a) in signals.iter().enumerate() {
        for b in signals.iter().skip(i + 1) {
            if footprint(a) & footprint(b) != 0 {
                return Err((b.name.clone(), a.name.clone()));
            }
        }
    }
    Ok(())
}

fn key(id: u32, extended: bool) -> u32 {
    if extended { id | 0x8000_0000 } else { id }
}

fn attr_string(dbc: &Dbc, attr: &str, kind_is_signal: bool, v: &AttributeValue) -> Option<String> {
    match v {
        AttributeValue::String(s) => Some(s.clone()),
        AttributeValue::Uint(_) | AttributeValue::Int(_) => {
            let idx = match v {
                AttributeValue::Uint(u) => usize::try_from(*u).ok()?,
                AttributeValue::Int(i) => usize::try_from(*i).ok()?,
                _ => return None,
            };
            dbc.attribute_definitions.iter().find_map(|d| match d {
                can_dbc::AttributeDefinition::Message(n, AttributeValueType::Enum(vals))
                    if n == attr && !kind_is_signal =>
                {
                    vals.get(idx).cloned()
                }
                can_dbc::AttributeDefinition::Signal(n, AttributeValueType::Enum(vals))
                    if n == attr && kind_is_signal =>
                {
                    vals.get(idx).cloned()
                }
                _ => None,
            })
        }
        AttributeValue::Double(_) => None,
    }
}

fn is_j1939pg(dbc: &Dbc, id: MessageId) -> bool {
    dbc.resolved_message_attribute(id, "VFrameFormat")
        .and_then(|v| attr_string(dbc, "VFrameFormat", false, v))
        .is_some_and(|s| s == "J1939PG")
}

fn parse_missing_rule(dbc: &Dbc, v: &AttributeValue) -> Option<MissingRule> {
    match attr_string(dbc, "HbMissingRule", true, v)?
        .to_ascii_lowercase()
        .as_str()
    {
        "none" => Some(MissingRule::None),
        "j1939" => Some(MissingRule::J1939),
        _ => None,
    }
}

fn num(v: &can_dbc::NumericValue) -> f64 {
    match *v {
        can_dbc::NumericValue::Uint(u) => u as f64,
        can_dbc::NumericValue::Int(i) => i as f64,
        can_dbc::NumericValue::Double(d) => d,
    }
}

/// Compiles one DBC signal into a [`SignalDef`] (exposed for tests and other crates that build
/// signals without a file).
pub fn compile_signal(
    s: &can_dbc::Signal,
    message_len: u32,
    missing: MissingRule,
    comment: String,
) -> Result<SignalDef, String> {
    let size = u32::try_from(s.size).map_err(|_| "size too large".to_string())?;
    let start = u32::try_from(s.start_bit).map_err(|_| "start bit too large".to_string())?;
    if size == 0 || size > 64 {
        return Err(format!("size {size} bits is not in 1..=64"));
    }
    if s.factor == 0.0 || !s.factor.is_finite() || !s.offset.is_finite() {
        return Err(format!(
            "factor {} / offset {} unusable",
            s.factor, s.offset
        ));
    }
    let (byte_order, shift, min_len) = match s.byte_order {
        can_dbc::ByteOrder::LittleEndian => {
            let msb = start + size - 1;
            if msb >= 64 {
                return Err(format!("Intel signal ends at bit {msb}, beyond 8 bytes"));
            }
            (ByteOrder::Intel, start, msb / 8 + 1)
        }
        can_dbc::ByteOrder::BigEndian => {
            if start >= 64 {
                return Err(format!("Motorola start bit {start} beyond 8 bytes"));
            }
            let msb_w = (7 - start / 8) * 8 + start % 8;
            if msb_w + 1 < size {
                return Err(format!(
                    "Motorola signal of {size} bits from bit {start} runs past byte 8"
                ));
            }
            let lsb_w = msb_w + 1 - size;
            (ByteOrder::Motorola, lsb_w, 8 - lsb_w / 8)
        }
    };
    if min_len > message_len {
        return Err(format!(
            "needs {min_len} bytes but the message has {message_len}"
        ));
    }
    let mask = if size == 64 {
        u64::MAX
    } else {
        (1u64 << size) - 1
    };
    let missing_from = match missing {
        MissingRule::J1939 if size >= 8 => 0xFBu64 << (size - 8),
        MissingRule::J1939 if size >= 2 => mask - 1,
        _ => u64::MAX,
    };
    let (min, max) = (num(&s.min), num(&s.max));
    if !(min.is_finite() && max.is_finite()) {
        return Err(format!("range [{min}|{max}] is not finite"));
    }
    if min > max {
        return Err(format!(
            "range [{min}|{max}] is inverted: the minimum is above the maximum"
        ));
    }
    let mut def = SignalDef {
        name: s.name.clone(),
        unit: s.unit.clone(),
        comment,
        start_bit: start,
        size,
        byte_order,
        signed: s.value_type == can_dbc::ValueType::Signed,
        factor: s.factor,
        offset: s.offset,
        range: if min == 0.0 && max == 0.0 {
            None
        } else {
            Some((min, max))
        },
        missing,
        inv_factor: 1.0 / s.factor,
        raw_lo: 0.0,
        raw_hi: 0.0,
        shift,
        mask,
        min_len: min_len as u8,
        missing_from,
    };
    (def.raw_lo, def.raw_hi) = def.raw_limits();
    Ok(def)
}
