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

use crate::accept::{InvalidKind, Rejection};
use crate::codec::{Addressing, Database, DbcLoadError, EncodeError, MessageDef, SignalValue};
use crate::frame::Frame;
use crate::signal::{BENCH_SIGNAL_COUNT, BenchSignal, SignalValues};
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

/// Default J1939 source address of the plant (the bench playing the tractor ECU): 0xF0.
pub const DEFAULT_PLANT_ADDRESS: u8 = 0xF0;
/// Default J1939 source address of the hitch ECU under test: 0x80.
pub const DEFAULT_ECU_ADDRESS: u8 = 0x80;

/// The bench signal names (the one list is [`BenchSignal`]; a map may use any subset; a name
/// outside this set is refused at load, with its `file:line:column` and this list).
pub use crate::signal::BENCH_SIGNALS;

/// How the ECU commands the hitch (map key `hitch_command`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum HitchCommandInterface {
    /// A position for the tractor's own hitch servo (`hitch_position_command`; ISOBUS
    /// PGN 65090 in the default map): what an implement or the bench's emulated ECU asks for.
    #[default]
    Position,
    /// A valve command (`hitch_valve_command`, signed flow fraction; Proprietary B 0xFF14 in
    /// the default map) for an ECU that drives the lift valve itself.
    Valve,
}

impl HitchCommandInterface {
    /// The bench signal of this interface.
    pub fn signal(self) -> BenchSignal {
        match self {
            HitchCommandInterface::Position => BenchSignal::HitchPositionCommand,
            HitchCommandInterface::Valve => BenchSignal::HitchValveCommand,
        }
    }
    /// The map's name of this interface (`hitch_command = "..."`).
    pub fn name(self) -> &'static str {
        match self {
            HitchCommandInterface::Position => "position",
            HitchCommandInterface::Valve => "valve",
        }
    }
}

/// Largest `period_s` of a `[[message]]` [s] (0 = on demand; otherwise at least
/// [`MIN_PERIOD_S`]).
pub const MAX_PERIOD_S: f64 = 60.0;
/// Smallest non-zero `period_s` of a `[[message]]` [s].
pub const MIN_PERIOD_S: f64 = 0.001;

/// The TOML document.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SignalMap {
    /// DBC file, relative to the map file; omitted = the embedded ISOBUS DBC.
    #[serde(default)]
    pub dbc: Option<PathBuf>,
    /// J1939 source address of the plant (the tractor side); its messages are sent from it
    /// unless a `[[message]]` names another (the engine's EEC1 from 0x00), and the ECU accepts
    /// them only from the address they are sent from. Claimed at start on a CAN interface.
    #[serde(default = "default_plant_address")]
    pub plant_address: u8,
    /// J1939 source address of the hitch ECU: its messages are sent from it and the plant
    /// accepts them only from it. Claimed at start by `hitchbench ecu` / the emulated ECU.
    #[serde(default = "default_ecu_address")]
    pub ecu_address: u8,
    /// Which command the ECU sends: `"position"` (default) or `"valve"`. An ECU-to-plant
    /// message carrying the other interface's command signal is left out of the codec (not
    /// sent, not accepted), so one map can list both.
    #[serde(default)]
    pub hitch_command: HitchCommandInterface,
    /// Per-message settings.
    #[serde(default, rename = "message")]
    pub messages: Vec<MessageEntry>,
    /// Bench signal entries.
    #[serde(default, rename = "signal")]
    pub signals: Vec<SignalEntry>,
    /// 1-based line and column of each `[[message]]`'s `message` and `period_s` values and of
    /// each `[[signal]]`'s `name`, `message` and `signal` values in the text it was parsed from
    /// (empty when built in code).
    #[serde(skip)]
    lines: Lines,
}

/// 1-based line and column in a map's text.
type Place = (usize, usize);

/// Source places of the entries (for errors).
#[derive(Debug, Clone, Default)]
struct Lines {
    messages: Vec<Place>,
    period_s: Vec<Option<Place>>,
    signals: Vec<SignalPlaces>,
}

/// Where a `[[signal]]`'s values are.
#[derive(Debug, Clone, Copy)]
struct SignalPlaces {
    name: Place,
    message: Option<Place>,
    signal: Option<Place>,
}

fn default_plant_address() -> u8 {
    DEFAULT_PLANT_ADDRESS
}
fn default_ecu_address() -> u8 {
    DEFAULT_ECU_ADDRESS
}

/// Shadow of the document with spans, to give errors a line number.
#[derive(Deserialize)]
struct SpannedDoc {
    #[serde(default, rename = "message")]
    messages: Vec<SpannedEntry>,
    #[serde(default, rename = "signal")]
    signals: Vec<SpannedSignal>,
}
#[derive(Deserialize)]
struct SpannedEntry {
    message: toml::Spanned<toml::Value>,
    #[serde(default)]
    period_s: Option<toml::Spanned<toml::Value>>,
}
#[derive(Deserialize)]
struct SpannedSignal {
    name: toml::Spanned<toml::Value>,
    #[serde(default)]
    message: Option<toml::Spanned<toml::Value>>,
    #[serde(default)]
    signal: Option<toml::Spanned<toml::Value>>,
}

/// 1-based line and column (in characters) of byte `offset` of `text`.
fn place_of(text: &str, offset: usize) -> Place {
    let head = text.get(..offset).unwrap_or("");
    let line_start = head.rfind('\n').map_or(0, |i| i + 1);
    let line = head.bytes().filter(|b| *b == b'\n').count() + 1;
    let column = head.get(line_start..).map_or(0, |l| l.chars().count()) + 1;
    (line, column)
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
        let mut map: SignalMap = toml::from_str(text).map_err(|e| MapError::Parse {
            path: label.to_string(),
            detail: e.to_string(),
        })?;
        // The document parsed, so its shadow does too; without it errors just lack the line.
        if let Ok(doc) = toml::from_str::<SpannedDoc>(text) {
            let at = |v: &toml::Spanned<toml::Value>| place_of(text, v.span().start);
            map.lines = Lines {
                messages: doc.messages.iter().map(|m| at(&m.message)).collect(),
                period_s: doc
                    .messages
                    .iter()
                    .map(|m| m.period_s.as_ref().map(at))
                    .collect(),
                signals: doc
                    .signals
                    .iter()
                    .map(|s| SignalPlaces {
                        name: at(&s.name),
                        message: s.message.as_ref().map(at),
                        signal: s.signal.as_ref().map(at),
                    })
                    .collect(),
            };
        }
        Ok(map)
    }
    /// The shipped ISOBUS map.
    pub fn isobus() -> SignalMap {
        match SignalMap::from_toml(crate::ISOBUS_MAP, "isobus-map.toml (embedded)") {
            Ok(m) => m,
            Err(e) => unreachable!("embedded isobus-map.toml is invalid: {e}"),
        }
    }
}

/// Values a caller provides for encoding, by bench name (SI units): the convenience form for
/// tools and tests; the nodes encode from typed slots ([`MappedCodec::encode_with`]).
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
    /// The bench signal (resolved from the map's name at load).
    pub signal: BenchSignal,
    /// Index of the DBC signal in its message.
    pub signal_index: usize,
    /// `si = dbc * scale + si_offset`.
    pub scale: f64,
    /// `si = dbc * scale + si_offset`.
    pub si_offset: f64,
    /// SI unit.
    pub unit: String,
}

impl MappedSignal {
    /// Bench name.
    pub fn name(&self) -> &'static str {
        self.signal.name()
    }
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
    /// The J1939 source address the message is sent from and accepted from (J1939PG
    /// messages; `None` for messages matched by their exact identifier).
    pub source_address: Option<u8>,
    /// Bench signals carried.
    pub signals: Vec<MappedSignal>,
}

/// DBC database + signal map: the sans-IO codec between bench values and frames.
#[derive(Debug, Clone)]
pub struct MappedCodec {
    db: Database,
    plant_address: u8,
    ecu_address: u8,
    hitch_command: HitchCommandInterface,
    messages: Vec<MappedMessage>,
    /// db message index -> mapped message index.
    by_db: Vec<Option<usize>>,
    /// Bench signal slot -> mapped message index carrying it.
    by_signal: [Option<usize>; BENCH_SIGNAL_COUNT],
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

    /// The embedded ISOBUS map on another DBC (a real ECU's, with the ISOBUS message and
    /// signal names).
    pub fn isobus_with_dbc(dbc: &Path) -> Result<MappedCodec, MapError> {
        MappedCodec::new(
            Database::from_file(dbc)?,
            &SignalMap::isobus(),
            "isobus-map.toml (embedded)",
        )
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

    /// Validates `map` against `db`: every message and signal exists in the DBC, bench names
    /// are known ([`BENCH_SIGNALS`]) and mapped once, periods are 0 or in
    /// [`MIN_PERIOD_S`]`..=`[`MAX_PERIOD_S`], priorities 0..=7, the plant's and the ECU's
    /// addresses are distinct unicast addresses (0..=0xFD), the ECU's messages are sent from
    /// `ecu_address` and no plant message from it. Each bench name is resolved to its
    /// [`BenchSignal`] here, once. Errors name `label` and, for maps parsed from text, the
    /// line and column of the offending value (`label:line:column: ...`); a name that is not
    /// a bench signal, a DBC message or a DBC signal lists the valid names.
    pub fn new(db: Database, map: &SignalMap, label: &str) -> Result<MappedCodec, MapError> {
        let at = |place: Option<Place>| match place {
            Some((line, column)) => format!("{label}:{line}:{column}"),
            None => label.to_string(),
        };
        let invalid_at = |line: Option<Place>, what: String| MapError::Invalid {
            path: at(line),
            what,
        };
        let invalid = |what: String| invalid_at(None, what);
        for (key, a) in [
            ("plant_address", map.plant_address),
            ("ecu_address", map.ecu_address),
        ] {
            if a > 0xFD {
                return Err(invalid(format!(
                    "{key} = {a:#04X} is not a unicast J1939 address: expected 0x00 ..= 0xFD (0xFE is the null and 0xFF the global address)"
                )));
            }
        }
        if map.plant_address == map.ecu_address {
            return Err(invalid(format!(
                "plant_address and ecu_address are both {:#04X}: the plant and the ECU need different source addresses",
                map.plant_address
            )));
        }
        let mut messages: Vec<MappedMessage> = Vec::new();
        let mut by_db = vec![None; db.messages().len()];
        for (n, e) in map.messages.iter().enumerate() {
            let line = map.lines.messages.get(n).copied();
            let idx = db.message_index(&e.message).ok_or_else(|| {
                invalid_at(
                    line,
                    format!(
                        "[[message]] #{} names DBC message {:?}, which the DBC does not have; its messages: {}",
                        n + 1,
                        e.message,
                        db.messages()
                            .iter()
                            .map(|m| m.name.as_str())
                            .collect::<Vec<_>>()
                            .join(", ")
                    ),
                )
            })?;
            if by_db.get(idx).copied().flatten().is_some() {
                return Err(invalid_at(
                    line,
                    format!("message {:?} is listed twice", e.message),
                ));
            }
            let period_ok = e.period_s == 0.0
                || (e.period_s.is_finite() && (MIN_PERIOD_S..=MAX_PERIOD_S).contains(&e.period_s));
            if !period_ok {
                return Err(invalid_at(
                    map.lines.period_s.get(n).copied().flatten().or(line),
                    format!(
                        "message {:?}: period_s = {:e} is out of range: expected 0 (on demand) or {MIN_PERIOD_S} ..= {MAX_PERIOD_S} s",
                        e.message, e.period_s
                    ),
                ));
            }
            if e.priority.is_some_and(|p| p > 7) {
                return Err(invalid_at(
                    line,
                    format!("message {:?}: priority must be 0..=7", e.message),
                ));
            }
            let def = db
                .message(idx)
                .ok_or_else(|| invalid("internal index".into()))?;
            let direction_address = match e.direction {
                Direction::PlantToEcu => map.plant_address,
                Direction::EcuToPlant => map.ecu_address,
            };
            let source_address = def
                .j1939
                .then(|| e.source_address.unwrap_or(direction_address));
            if let Some(sa) = source_address {
                if sa > 0xFD {
                    return Err(invalid_at(
                        line,
                        format!(
                            "message {:?}: source_address = {sa:#04X} is not a unicast J1939 address (0x00 ..= 0xFD)",
                            e.message
                        ),
                    ));
                }
                match e.direction {
                    Direction::EcuToPlant if sa != map.ecu_address => {
                        return Err(invalid_at(
                            line,
                            format!(
                                "message {:?} is sent by the ECU but has source_address = {sa:#04X}, not the map's ecu_address = {:#04X}",
                                e.message, map.ecu_address
                            ),
                        ));
                    }
                    Direction::PlantToEcu if sa == map.ecu_address => {
                        return Err(invalid_at(
                            line,
                            format!(
                                "message {:?} is sent by the plant but has source_address = {sa:#04X}, the ECU's address (ecu_address)",
                                e.message
                            ),
                        ));
                    }
                    _ => {}
                }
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
                    source_address,
                    destination: e.destination,
                },
                source_address,
                signals: Vec::new(),
            });
        }
        let mut seen = [false; BENCH_SIGNAL_COUNT];
        for (n, s) in map.signals.iter().enumerate() {
            let places = map.lines.signals.get(n).copied();
            let name_at = places.map(|p| p.name);
            let invalid = |what: String| invalid_at(name_at, what);
            let signal: BenchSignal = s
                .name
                .parse()
                .map_err(|e| invalid(format!("[[signal]] name = {e}")))?;
            if let Some(seen) = seen.get_mut(signal.index()) {
                if *seen {
                    return Err(invalid(format!(
                        "bench signal {:?} is mapped twice",
                        s.name
                    )));
                }
                *seen = true;
            }
            let mi = db
                .message_index(&s.message)
                .and_then(|i| by_db.get(i).copied().flatten())
                .ok_or_else(|| {
                    invalid_at(
                        places.and_then(|p| p.message).or(name_at),
                        format!(
                            "[[signal]] #{} {:?}: message {:?} has no [[message]] entry or is not in the DBC; the [[message]] entries: {}",
                            n + 1,
                            s.name,
                            s.message,
                            messages
                                .iter()
                                .map(|m| m.name.as_str())
                                .collect::<Vec<_>>()
                                .join(", ")
                        ),
                    )
                })?;
            let mm = messages
                .get_mut(mi)
                .ok_or_else(|| invalid("internal index".into()))?;
            let def = db
                .message(mm.message_index)
                .ok_or_else(|| invalid("internal index".into()))?;
            let si = def.signal_index(&s.signal).ok_or_else(|| {
                invalid_at(
                    places.and_then(|p| p.signal).or(name_at),
                    format!(
                        "[[signal]] {:?}: DBC message {} has no signal {:?}; its signals: {}",
                        s.name,
                        s.message,
                        s.signal,
                        def.signals
                            .iter()
                            .map(|d| d.name.as_str())
                            .collect::<Vec<_>>()
                            .join(", ")
                    ),
                )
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
                signal,
                signal_index: si,
                scale: s.scale,
                si_offset: s.si_offset,
                unit,
            });
        }
        // The other command interface's message is not exchanged.
        let inactive = match map.hitch_command {
            HitchCommandInterface::Position => HitchCommandInterface::Valve,
            HitchCommandInterface::Valve => HitchCommandInterface::Position,
        }
        .signal();
        messages.retain(|m| {
            !(m.direction == Direction::EcuToPlant
                && m.signals.iter().any(|s| s.signal == inactive))
        });
        let mut by_db = vec![None; by_db.len()];
        let mut by_signal = [None; BENCH_SIGNAL_COUNT];
        for (i, m) in messages.iter().enumerate() {
            if let Some(slot) = by_db.get_mut(m.message_index) {
                *slot = Some(i);
            }
            for s in &m.signals {
                if let Some(slot) = by_signal.get_mut(s.signal.index()) {
                    *slot = Some(i);
                }
            }
        }
        Ok(MappedCodec {
            db,
            plant_address: map.plant_address,
            ecu_address: map.ecu_address,
            hitch_command: map.hitch_command,
            messages,
            by_db,
            by_signal,
        })
    }

    /// Which command the ECU sends (map `hitch_command`).
    pub fn hitch_command(&self) -> HitchCommandInterface {
        self.hitch_command
    }

    /// The plant's J1939 source address (map `plant_address`).
    pub fn plant_address(&self) -> u8 {
        self.plant_address
    }
    /// Every J1939 source address the plant sends from: `plant_address` first, then the other
    /// `source_address` values of plant-to-ECU messages (e.g. 0x00 for the engine's EEC1), in
    /// ascending order. The plant claims each of them on a CAN interface.
    pub fn plant_addresses(&self) -> Vec<u8> {
        let mut others: Vec<u8> = self
            .messages
            .iter()
            .filter(|m| m.direction == Direction::PlantToEcu)
            .filter_map(|m| m.source_address)
            .filter(|&sa| sa != self.plant_address)
            .collect();
        others.sort_unstable();
        others.dedup();
        std::iter::once(self.plant_address).chain(others).collect()
    }
    /// The ECU's J1939 source address (map `ecu_address`).
    pub fn ecu_address(&self) -> u8 {
        self.ecu_address
    }
    /// The source address of the node sending in `direction`.
    pub fn address_of(&self, sender: Direction) -> u8 {
        match sender {
            Direction::PlantToEcu => self.plant_address,
            Direction::EcuToPlant => self.ecu_address,
        }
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
    /// Which message carries a bench signal, by name (`None` also for a name that is not a
    /// bench signal).
    pub fn message_of_signal(&self, bench_name: &str) -> Option<&MappedMessage> {
        self.message_of(BenchSignal::from_name(bench_name)?)
    }
    /// The index in [`MappedCodec::messages`] of the message carrying `signal`, resolved at
    /// load (`None` = not mapped).
    pub fn message_index_of(&self, signal: BenchSignal) -> Option<usize> {
        self.by_signal.get(signal.index()).copied().flatten()
    }
    /// The message carrying `signal`.
    pub fn message_of(&self, signal: BenchSignal) -> Option<&MappedMessage> {
        self.messages.get(self.message_index_of(signal)?)
    }

    /// Encodes one mapped message from bench values. Unmapped signals and missing values are
    /// sent as "not available" (J1939 rule) or fail with an [`EncodeError`].
    pub fn encode_message(
        &self,
        mapped: &MappedMessage,
        values: &(impl SignalSource + ?Sized),
    ) -> Result<Frame, MapError> {
        self.encode_with(mapped, |s| values.get(s.name()))
    }

    /// Encodes one mapped message from typed values ([`MappedCodec::encode_message`] without
    /// names): `value(signal)` for each bench signal the message carries, `None` = sent as
    /// "not available".
    pub fn encode_with(
        &self,
        mapped: &MappedMessage,
        value: impl Fn(BenchSignal) -> Option<f64>,
    ) -> Result<Frame, MapError> {
        let def = self.def(mapped)?;
        let mut raw = [None; 64];
        for s in &mapped.signals {
            if let (Some(v), Some(slot)) = (value(s.signal), raw.get_mut(s.signal_index)) {
                *slot = Some((v - s.si_offset) / s.scale);
            }
        }
        let n = def.signals.len().min(64);
        Ok(def.encode(raw.get(..n).unwrap_or(&[]), Some(mapped.addressing))?)
    }

    /// Encodes one mapped message from a table of values.
    pub fn encode_values(
        &self,
        mapped: &MappedMessage,
        values: &SignalValues,
    ) -> Result<Frame, MapError> {
        self.encode_with(mapped, |s| values.get(s))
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
        self.decode_incoming_signals_with(frame, |s, v| sink(s.name(), v))
    }

    /// Allocation-free typed decode: calls `sink(signal, SI value)` per mapped signal, in the
    /// message's map order.
    #[inline]
    pub fn decode_incoming_signals_with<'a>(
        &'a self,
        frame: &Frame,
        mut sink: impl FnMut(BenchSignal, Option<f64>),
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
            sink(s.signal, v);
        }
        Some(mapped)
    }

    /// Acceptance of a received frame by the node that receives the messages sent in
    /// `sent_by` (the ECU: [`Direction::PlantToEcu`]; the plant: [`Direction::EcuToPlant`]).
    /// Accepted: a mapped message of that direction, from the source address the map sends it
    /// from (J1939PG messages; messages matched by exact identifier carry no address), with at
    /// least the DBC message's data length. Otherwise the [`Rejection`] says why, in this order:
    /// unknown identifier, foreign source address, the receiver's own message, short frame.
    pub fn accept(
        &self,
        frame: &Frame,
        sent_by: Direction,
    ) -> Result<&MappedMessage, Rejection<'_>> {
        let reject = |kind, message| Rejection { kind, message };
        let Some(di) = self.db.lookup(frame) else {
            return Err(reject(InvalidKind::UnknownId, None));
        };
        let Some(mapped) = self
            .by_db
            .get(di)
            .copied()
            .flatten()
            .and_then(|mi| self.messages.get(mi))
        else {
            return Err(reject(InvalidKind::UnknownId, None));
        };
        if let (Some(sa), Some(id)) = (mapped.source_address, frame.j1939_id())
            && id.source_address != sa
        {
            return Err(reject(InvalidKind::ForeignSource, Some(mapped)));
        }
        if mapped.direction != sent_by {
            return Err(reject(InvalidKind::OwnMessage, Some(mapped)));
        }
        let needed = self.db.message(di).map_or(0, |d| usize::from(d.len));
        if frame.len() < needed {
            return Err(reject(InvalidKind::ShortFrame, Some(mapped)));
        }
        Ok(mapped)
    }

    /// Decodes the bench signals of an accepted frame of `mapped` with the kind of each value:
    /// `sink(bench name, value)`, [`SignalValue::Value`] in SI units (`dbc * scale +
    /// si_offset`), or the J1939 missing kind. No allocation.
    #[inline]
    pub fn decode_values_with<'a>(
        &'a self,
        mapped: &'a MappedMessage,
        frame: &Frame,
        mut sink: impl FnMut(&'a str, SignalValue),
    ) {
        self.decode_signal_values_with(mapped, frame, |s, v| sink(s.name(), v));
    }

    /// [`MappedCodec::decode_values_with`], typed: `sink(signal, value)`.
    #[inline]
    pub fn decode_signal_values_with(
        &self,
        mapped: &MappedMessage,
        frame: &Frame,
        mut sink: impl FnMut(BenchSignal, SignalValue),
    ) {
        let Some(def) = self.db.message(mapped.message_index) else {
            return;
        };
        for s in &mapped.signals {
            let v = match def.signals.get(s.signal_index) {
                Some(d) => match d.decode(frame.data8(), frame.len()) {
                    SignalValue::Value(v) => SignalValue::Value(v * s.scale + s.si_offset),
                    other => other,
                },
                None => SignalValue::Absent,
            };
            sink(s.signal, v);
        }
    }

    fn def(&self, m: &MappedMessage) -> Result<&MessageDef, MapError> {
        self.db
            .message(m.message_index)
            .ok_or_else(|| MapError::UnknownMessage(m.name.clone()))
    }
}
