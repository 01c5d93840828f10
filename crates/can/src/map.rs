//! Signal map: bench signal names (SI units) <-> DBC message + signal, with direction, period,
//! priority and source address. Configured in TOML (default `bench-configs/can/isobus-map.toml`,
//! embedded as [`crate::ISOBUS_MAP`]); a real ECU's own DBC and map replace it without code
//! changes.
//!
//! Unit conversion: `si = dbc * scale + si_offset` and back `dbc = (si - si_offset) / scale`
//! (e.g. hitch position: DBC `%`, bench fraction 0..1, `scale = 0.01`).
//!
//! [`MappedCodec`] is sans-IO: it turns bench values into frames and frames into bench values;
//! the caller owns the bus and the clock.

use crate::codec::{Addressing, Database, DbcLoadError, EncodeError, MessageDef};
use crate::frame::Frame;
use serde::Deserialize;
use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

/// Who transmits a message.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Deserialize, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Direction {
    /// The plant (the bench playing the tractor's sensors) sends, the ECU receives.
    PlantToEcu,
    /// The ECU under test sends, the plant receives.
    EcuToPlant,
}

/// The TOML document.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SignalMap {
    /// DBC file, relative to the map file; omitted = the embedded ISOBUS DBC.
    #[serde(default)]
    pub dbc: Option<PathBuf>,
    /// Per-message settings.
    #[serde(default, rename = "message")]
    pub messages: Vec<MessageEntry>,
    /// Bench signal entries.
    #[serde(default, rename = "signal")]
    pub signals: Vec<SignalEntry>,
}

/// `[[message]]`: one DBC message the bench exchanges.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MessageEntry {
    /// DBC message name.
    pub message: String,
    /// Who sends it.
    pub direction: Direction,
    /// Transmit period in seconds; 0 = sent on demand (e.g. the lockstep tick, once per step).
    #[serde(default)]
    pub period_s: f64,
    /// J1939 priority (J1939PG messages), default: the DBC identifier's.
    #[serde(default)]
    pub priority: Option<u8>,
    /// J1939 source address (J1939PG messages), default: the DBC identifier's.
    #[serde(default)]
    pub source_address: Option<u8>,
    /// Destination address for PDU1 messages.
    #[serde(default)]
    pub destination: Option<u8>,
}

/// `[[signal]]`: one bench signal.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SignalEntry {
    /// Bench name, SI unit suffix (`draft_n`, `wheel_speed_mps`).
    pub name: String,
    /// DBC message name (must have a `[[message]]` entry).
    pub message: String,
    /// DBC signal name.
    pub signal: String,
    /// `si = dbc * scale + si_offset`.
    #[serde(default = "one")]
    pub scale: f64,
    /// `si = dbc * scale + si_offset`.
    #[serde(default)]
    pub si_offset: f64,
    /// SI unit of the bench value (documentation and display), default the DBC unit.
    #[serde(default)]
    pub unit: Option<String>,
}

fn one() -> f64 {
    1.0
}

/// A map that cannot be loaded or used.
#[derive(Debug, thiserror::Error)]
pub enum MapError {
    /// File not readable.
    #[error("cannot read signal map {path}: {source}")]
    Io {
        /// File.
        path: String,
        /// OS error.
        source: std::io::Error,
    },
    /// TOML syntax or schema error (message carries line and column).
    #[error("signal map {path}: {detail}")]
    Parse {
        /// File.
        path: String,
        /// Parser message.
        detail: String,
    },
    /// The DBC named by the map failed.
    #[error(transparent)]
    Dbc(#[from] DbcLoadError),
    /// An entry names something the DBC does not have, or is inconsistent.
    #[error("signal map {path}: {what}")]
    Invalid {
        /// File.
        path: String,
        /// What is wrong.
        what: String,
    },
    /// Unknown bench message name given to the API.
    #[error("no mapped message named {0:?}")]
    UnknownMessage(String),
    /// Encoding failed.
    #[error(transparent)]
    Encode(#[from] EncodeError),
}

impl SignalMap {
    /// Parses TOML text; `label` names it in errors.
    pub fn from_toml(text: &str, label: &str) -> Result<SignalMap, MapError> {
        toml::from_str(text).map_err(|e| MapError::Parse {
            path: label.to_string(),
            detail: e.to_string(),
        })
    }
    /// The shipped ISOBUS map.
    pub fn isobus() -> SignalMap {
        match SignalMap::from_toml(crate::ISOBUS_MAP, "isobus-map.toml (embedded)") {
            Ok(m) => m,
            Err(e) => unreachable!("embedded isobus-map.toml is invalid: {e}"),
        }
    }
}

/// Values a caller provides for encoding, by bench name (SI units).
pub trait SignalSource {
    /// The value of a bench signal, `None` = missing (sent as "not available").
    fn get(&self, name: &str) -> Option<f64>;
}
impl SignalSource for HashMap<String, f64> {
    fn get(&self, name: &str) -> Option<f64> {
        HashMap::get(self, name).copied()
    }
}
impl SignalSource for BTreeMap<String, f64> {
    fn get(&self, name: &str) -> Option<f64> {
        BTreeMap::get(self, name).copied()
    }
}
impl SignalSource for HashMap<&str, f64> {
    fn get(&self, name: &str) -> Option<f64> {
        HashMap::get(self, name).copied()
    }
}
impl SignalSource for [(&str, f64)] {
    fn get(&self, name: &str) -> Option<f64> {
        self.iter().find(|(n, _)| *n == name).map(|(_, v)| *v)
    }
}
impl<const N: usize> SignalSource for [(&str, f64); N] {
    fn get(&self, name: &str) -> Option<f64> {
        SignalSource::get(self.as_slice(), name)
    }
}
impl<F: Fn(&str) -> Option<f64>> SignalSource for F {
    fn get(&self, name: &str) -> Option<f64> {
        self(name)
    }
}

/// Decoded bench signals: `(bench name, SI value or None)`.
pub type DecodedSignals<'a> = Vec<(&'a str, Option<f64>)>;

/// A mapped bench signal.
#[derive(Debug, Clone)]
pub struct MappedSignal {
    /// Bench name.
    pub name: String,
    /// Index of the DBC signal in its message.
    pub signal_index: usize,
    /// `si = dbc * scale + si_offset`.
    pub scale: f64,
    /// `si = dbc * scale + si_offset`.
    pub si_offset: f64,
    /// SI unit.
    pub unit: String,
}

/// A mapped message.
#[derive(Debug, Clone)]
pub struct MappedMessage {
    /// DBC message name.
    pub name: String,
    /// Index in the [`Database`].
    pub message_index: usize,
    /// Who sends it.
    pub direction: Direction,
    /// Period in seconds, 0 = on demand.
    pub period_s: f64,
    /// Identifier overrides.
    pub addressing: Addressing,
    /// Bench signals carried.
    pub signals: Vec<MappedSignal>,
}

/// DBC database + signal map: the sans-IO codec between bench values and frames.
#[derive(Debug, Clone)]
pub struct MappedCodec {
    db: Database,
    messages: Vec<MappedMessage>,
    /// db message index -> mapped message index.
    by_db: Vec<Option<usize>>,
}

impl MappedCodec {
    /// The shipped ISOBUS DBC + map.
    pub fn isobus() -> MappedCodec {
        match MappedCodec::new(
            Database::isobus(),
            &SignalMap::isobus(),
            "isobus-map.toml (embedded)",
        ) {
            Ok(c) => c,
            Err(e) => unreachable!("embedded ISOBUS map does not match the DBC: {e}"),
        }
    }

    /// Loads a map file and its DBC (relative to the map file; the embedded ISOBUS DBC when
    /// the map names none). `dbc_override` replaces the map's DBC.
    pub fn from_files(
        map_path: &Path,
        dbc_override: Option<&Path>,
    ) -> Result<MappedCodec, MapError> {
        let label = map_path.display().to_string();
        let text = hitchbench_files::read_to_string(map_path).map_err(|source| MapError::Io {
            path: label.clone(),
            source,
        })?;
        let map = SignalMap::from_toml(&text, &label)?;
        let db = match (dbc_override, &map.dbc) {
            (Some(p), _) => Database::from_file(p)?,
            (None, Some(rel)) => {
                let base = map_path.parent().unwrap_or(Path::new("."));
                Database::from_file(&base.join(rel))?
            }
            (None, None) => Database::isobus(),
        };
        MappedCodec::new(db, &map, &label)
    }

    /// Validates `map` against `db`.
    pub fn new(db: Database, map: &SignalMap, label: &str) -> Result<MappedCodec, MapError> {
        let invalid = |what: String| MapError::Invalid {
            path: label.to_string(),
            what,
        };
        let mut messages: Vec<MappedMessage> = Vec::new();
        let mut by_db = vec![None; db.messages().len()];
        for (n, e) in map.messages.iter().enumerate() {
            let idx = db.message_index(&e.message).ok_or_else(|| {
                invalid(format!(
                    "[[message]] #{} names DBC message {:?}, which the DBC does not have",
                    n + 1,
                    e.message
                ))
            })?;
            if by_db.get(idx).copied().flatten().is_some() {
                return Err(invalid(format!("message {:?} is listed twice", e.message)));
            }
            if !(e.period_s.is_finite() && e.period_s >= 0.0) {
                return Err(invalid(format!(
                    "message {:?}: period_s must be >= 0",
                    e.message
                )));
            }
            if e.priority.is_some_and(|p| p > 7) {
                return Err(invalid(format!(
                    "message {:?}: priority must be 0..=7",
                    e.message
                )));
            }
            if let Some(slot) = by_db.get_mut(idx) {
                *slot = Some(messages.len());
            }
            messages.push(MappedMessage {
                name: e.message.clone(),
                message_index: idx,
                direction: e.direction,
                period_s: e.period_s,
                addressing: Addressing {
                    priority: e.priority,
                    source_address: e.source_address,
                    destination: e.destination,
                },
                signals: Vec::new(),
            });
        }
        let mut seen = std::collections::HashSet::new();
        for (n, s) in map.signals.iter().enumerate() {
            if !seen.insert(s.name.as_str()) {
                return Err(invalid(format!(
                    "bench signal {:?} is mapped twice",
                    s.name
                )));
            }
            let mi = db
                .message_index(&s.message)
                .and_then(|i| by_db.get(i).copied().flatten())
                .ok_or_else(|| {
                    invalid(format!(
                        "[[signal]] #{} {:?}: message {:?} has no [[message]] entry or is not in the DBC",
                        n + 1,
                        s.name,
                        s.message
                    ))
                })?;
            let mm = messages
                .get_mut(mi)
                .ok_or_else(|| invalid("internal index".into()))?;
            let def = db
                .message(mm.message_index)
                .ok_or_else(|| invalid("internal index".into()))?;
            let si = def.signal_index(&s.signal).ok_or_else(|| {
                invalid(format!(
                    "[[signal]] {:?}: DBC message {} has no signal {:?}",
                    s.name, s.message, s.signal
                ))
            })?;
            if !(s.scale.is_finite() && s.scale != 0.0 && s.si_offset.is_finite()) {
                return Err(invalid(format!(
                    "[[signal]] {:?}: scale must be finite and non-zero",
                    s.name
                )));
            }
            let unit = s.unit.clone().unwrap_or_else(|| {
                def.signals
                    .get(si)
                    .map(|d| d.unit.clone())
                    .unwrap_or_default()
            });
            mm.signals.push(MappedSignal {
                name: s.name.clone(),
                signal_index: si,
                scale: s.scale,
                si_offset: s.si_offset,
                unit,
            });
        }
        Ok(MappedCodec {
            db,
            messages,
            by_db,
        })
    }

    /// The compiled DBC.
    pub fn database(&self) -> &Database {
        &self.db
    }
    /// All mapped messages.
    pub fn messages(&self) -> &[MappedMessage] {
        &self.messages
    }
    /// Mapped messages sent in `direction`.
    pub fn outgoing(&self, direction: Direction) -> impl Iterator<Item = &MappedMessage> {
        self.messages
            .iter()
            .filter(move |m| m.direction == direction)
    }
    /// A mapped message by DBC name.
    pub fn message(&self, name: &str) -> Option<&MappedMessage> {
        self.messages.iter().find(|m| m.name == name)
    }
    /// Which message carries a bench signal.
    pub fn message_of_signal(&self, bench_name: &str) -> Option<&MappedMessage> {
        self.messages
            .iter()
            .find(|m| m.signals.iter().any(|s| s.name == bench_name))
    }

    /// Encodes one mapped message from bench values. Unmapped signals and missing values are
    /// sent as "not available" (J1939 rule) or fail with an [`EncodeError`].
    pub fn encode_message(
        &self,
        mapped: &MappedMessage,
        values: &(impl SignalSource + ?Sized),
    ) -> Result<Frame, MapError> {
        let def = self.def(mapped)?;
        let mut raw = [None; 64];
        for s in &mapped.signals {
            if let (Some(v), Some(slot)) = (values.get(&s.name), raw.get_mut(s.signal_index)) {
                *slot = Some((v - s.si_offset) / s.scale);
            }
        }
        let n = def.signals.len().min(64);
        Ok(def.encode(raw.get(..n).unwrap_or(&[]), Some(mapped.addressing))?)
    }

    /// Encodes every message sent in `direction` (one frame each, map order).
    pub fn encode_outgoing(
        &self,
        direction: Direction,
        values: &(impl SignalSource + ?Sized),
    ) -> Result<Vec<Frame>, MapError> {
        self.outgoing(direction)
            .map(|m| self.encode_message(m, values))
            .collect()
    }

    /// Decodes a frame of a mapped message into `(message, [(bench name, SI value or None)])`.
    /// Frames of unmapped messages give `None`.
    pub fn decode_incoming(&self, frame: &Frame) -> Option<(&MappedMessage, DecodedSignals<'_>)> {
        let mut out = Vec::new();
        let m = self.decode_incoming_with(frame, |name, v| out.push((name, v)))?;
        Some((m, out))
    }

    /// Allocation-free decode: calls `sink(bench name, SI value)` per mapped signal.
    #[inline]
    pub fn decode_incoming_with<'a>(
        &'a self,
        frame: &Frame,
        mut sink: impl FnMut(&'a str, Option<f64>),
    ) -> Option<&'a MappedMessage> {
        let di = self.db.lookup(frame)?;
        let mi = self.by_db.get(di).copied().flatten()?;
        let mapped = self.messages.get(mi)?;
        let def = self.db.message(di)?;
        for s in &mapped.signals {
            let v = def
                .signals
                .get(s.signal_index)
                .and_then(|d| d.decode(frame.data8(), frame.len()).value())
                .map(|v| v * s.scale + s.si_offset);
            sink(s.name.as_str(), v);
        }
        Some(mapped)
    }

    fn def(&self, m: &MappedMessage) -> Result<&MessageDef, MapError> {
        self.db
            .message(m.message_index)
            .ok_or_else(|| MapError::UnknownMessage(m.name.clone()))
    }
}
