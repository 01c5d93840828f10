//! The typed records this crate defines (CAN frames, run events, loop timing, decoded signals)
//! and their JSON schemas (`jsonschema`, draft 2020-12), as the Foxglove conventions ask:
//! message encoding `json`, schema encoding `jsonschema`, binary fields as base64 strings with
//! `"contentEncoding": "base64"`.
//!
//! Schemas are built with `serde_json::json!` and serialised with `serde_json::to_vec`, so their
//! bytes are the same in every run (object keys come out in one fixed order).

use serde::{Deserialize, Serialize};
use serde_json::{Value, json};

/// Topic of frames the bench received.
pub const TOPIC_CAN_RX: &str = "/can/rx";
/// Topic of frames the bench transmitted.
pub const TOPIC_CAN_TX: &str = "/can/tx";
/// Topic of run events (start, stop, ecu_timeout, fault, overrun, records_dropped, ...).
pub const TOPIC_RUN_EVENTS: &str = "/run/events";
/// Topic of control-loop timing statistics.
pub const TOPIC_RUN_TIMING: &str = "/run/timing";
/// Topic prefix of decoded signals: `/can/decoded/<message_name>`.
pub const TOPIC_DECODED_PREFIX: &str = "/can/decoded/";
/// Suggested topic of the plant state (the caller registers its schema).
pub const TOPIC_PLANT_STATE: &str = "/plant/state";
/// Suggested topic of the emulated ECU's state (the caller registers its schema).
pub const TOPIC_ECU_STATE: &str = "/ecu/state";

/// Schema names of the built-in channels.
pub const SCHEMA_CAN_FRAME: &str = "hitchbench.CanFrame";
/// Schema name of `/run/events`.
pub const SCHEMA_RUN_EVENT: &str = "hitchbench.RunEvent";
/// Schema name of `/run/timing`.
pub const SCHEMA_LOOP_TIMING: &str = "hitchbench.LoopTiming";

/// Direction of a recorded CAN frame; selects `/can/rx` or `/can/tx`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum CanDirection {
    /// Received by the bench.
    Rx,
    /// Transmitted by the bench.
    Tx,
}

impl CanDirection {
    /// The topic frames of this direction are recorded on.
    pub fn topic(self) -> &'static str {
        match self {
            CanDirection::Rx => TOPIC_CAN_RX,
            CanDirection::Tx => TOPIC_CAN_TX,
        }
    }
}

/// Maximum payload of a CAN FD frame.
pub const CAN_MAX_DATA_LEN: usize = 64;

/// One raw CAN frame as recorded (classic or FD), without heap allocation so it can cross the
/// recorder queue cheaply.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CanFrameRecord {
    /// Identifier: 11 bits for standard, 29 bits for extended frames.
    pub id: u32,
    /// 29-bit (extended) identifier.
    pub extended: bool,
    /// Remote transmission request.
    pub rtr: bool,
    /// Error frame (SocketCAN `CAN_ERR_FLAG`).
    pub error: bool,
    len: u8,
    data: [u8; CAN_MAX_DATA_LEN],
    /// Kernel receive timestamp (SO_TIMESTAMP*), nanoseconds since the Unix epoch, when there is
    /// one.
    pub kernel_timestamp_ns: Option<u64>,
}

impl CanFrameRecord {
    /// A data frame. Returns `None` if `data` is longer than 64 bytes.
    pub fn new(id: u32, extended: bool, data: &[u8]) -> Option<Self> {
        if data.len() > CAN_MAX_DATA_LEN {
            return None;
        }
        let mut buf = [0u8; CAN_MAX_DATA_LEN];
        buf.get_mut(..data.len())?.copy_from_slice(data);
        Some(CanFrameRecord {
            id,
            extended,
            rtr: false,
            error: false,
            len: data.len() as u8,
            data: buf,
            kernel_timestamp_ns: None,
        })
    }

    /// The same frame with a kernel timestamp.
    pub fn with_kernel_timestamp_ns(mut self, t_ns: u64) -> Self {
        self.kernel_timestamp_ns = Some(t_ns);
        self
    }

    /// The payload bytes.
    pub fn data(&self) -> &[u8] {
        self.data.get(..usize::from(self.len)).unwrap_or(&[])
    }

    /// Data length code (ISO 11898-1): the byte count for 0..=8, the CAN FD codes 9..=15 for
    /// 12, 16, 20, 24, 32, 48 and 64 bytes (a length in between rounds up to the next code).
    pub fn dlc(&self) -> u8 {
        match self.len {
            0..=8 => self.len,
            9..=12 => 9,
            13..=16 => 10,
            17..=20 => 11,
            21..=24 => 12,
            25..=32 => 13,
            33..=48 => 14,
            _ => 15,
        }
    }
}

/// A CAN frame read back from a recording.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RecordedCanFrame {
    /// `/can/rx` or `/can/tx`.
    pub direction: CanDirection,
    /// MCAP log time, nanoseconds.
    pub log_time_ns: u64,
    /// Interface name as recorded (`vcan0`, `mem`, ...).
    pub interface: String,
    /// Recorded DLC field (kept as recorded; for classic frames equal to the data length).
    pub dlc: u8,
    /// The frame.
    pub frame: CanFrameRecord,
}

/// The JSON form of a CAN frame record, for decoding (the encoder is hand-written in
/// [`crate::json`] for speed; both agree on these field names).
#[derive(Debug, Deserialize)]
pub(crate) struct CanFrameJson {
    pub id: u32,
    pub extended: bool,
    pub rtr: bool,
    pub error: bool,
    pub dlc: u8,
    pub data: String,
    pub interface: String,
    pub kernel_timestamp_ns: Option<u64>,
}

/// JSON schema of `/can/rx` and `/can/tx` messages.
pub fn can_frame_schema() -> Value {
    json!({
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": SCHEMA_CAN_FRAME,
        "description": "One raw CAN frame as seen on the bus interface",
        "type": "object",
        "properties": {
            "id": {"type": "integer", "minimum": 0, "maximum": 536_870_911u32,
                   "description": "CAN identifier (11 or 29 bits)"},
            "extended": {"type": "boolean", "description": "29-bit identifier"},
            "rtr": {"type": "boolean", "description": "remote transmission request"},
            "error": {"type": "boolean", "description": "error frame"},
            "dlc": {"type": "integer", "minimum": 0, "maximum": 15,
                    "description": "data length code"},
            "data": {"type": "string", "contentEncoding": "base64",
                     "description": "payload bytes"},
            "interface": {"type": "string", "description": "bus interface name"},
            "kernel_timestamp_ns": {"type": ["integer", "null"], "minimum": 0,
                                    "description": "kernel receive time, ns since the Unix epoch"}
        },
        "required": ["id", "extended", "rtr", "error", "dlc", "data", "interface",
                     "kernel_timestamp_ns"],
        "additionalProperties": false
    })
}

/// What happened, for `/run/events`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EventKind {
    /// The run started.
    Start,
    /// The run stopped (end condition, signal).
    Stop,
    /// A phase of the run began (the recorder also ends the current chunk).
    Phase,
    /// No ECU frame for the configured number of periods.
    EcuTimeout,
    /// ECU frames came back after a timeout.
    EcuResumed,
    /// A fault (bus error, plant flag, invalid input).
    Fault,
    /// A control-loop cycle overran its deadline.
    Overrun,
    /// The recorder queue was full and records were dropped (written by the recorder itself).
    RecordsDropped,
    /// Anything else worth a line in the log.
    Info,
    /// The CAN interface went down (detail: when and why).
    InterfaceDown,
    /// The CAN interface is up again (detail: when and the outage's length).
    InterfaceUp,
    /// The CAN socket's fault counters changed (socket drops, error frames, ENOBUFS retries,
    /// failed sends; rate-limited; the numbers are on `/can/stats`).
    BusCounters,
    /// The first received frame of a kind a node does not use (unknown id, foreign source,
    /// short frame, error / not-available value); later ones are counted in the summary.
    InvalidFrame,
    /// J1939 address claim: another node claimed or uses one of the bench's addresses.
    AddressConflict,
    /// The plant's engine stalled (`drive = "engine"`; detail: time, distance, what ends).
    Stall,
    /// A scenario's operator action (detail: `<name>: <what changed>`).
    Operator,
    /// A scenario's injected fault began or ended (detail: `<name> started|ended: <what>`).
    FaultInjected,
}

impl EventKind {
    /// All kinds, in schema order.
    pub const ALL: [EventKind; 17] = [
        EventKind::Start,
        EventKind::Stop,
        EventKind::Phase,
        EventKind::EcuTimeout,
        EventKind::EcuResumed,
        EventKind::Fault,
        EventKind::Overrun,
        EventKind::RecordsDropped,
        EventKind::Info,
        EventKind::InterfaceDown,
        EventKind::InterfaceUp,
        EventKind::BusCounters,
        EventKind::InvalidFrame,
        EventKind::AddressConflict,
        EventKind::Stall,
        EventKind::Operator,
        EventKind::FaultInjected,
    ];

    /// The snake_case name used in the JSON payload.
    pub fn as_str(self) -> &'static str {
        match self {
            EventKind::Start => "start",
            EventKind::Stop => "stop",
            EventKind::Phase => "phase",
            EventKind::EcuTimeout => "ecu_timeout",
            EventKind::EcuResumed => "ecu_resumed",
            EventKind::Fault => "fault",
            EventKind::Overrun => "overrun",
            EventKind::RecordsDropped => "records_dropped",
            EventKind::Info => "info",
            EventKind::InterfaceDown => "interface_down",
            EventKind::InterfaceUp => "interface_up",
            EventKind::BusCounters => "bus_counters",
            EventKind::InvalidFrame => "invalid_frame",
            EventKind::AddressConflict => "address_conflict",
            EventKind::Stall => "stall",
            EventKind::Operator => "operator",
            EventKind::FaultInjected => "fault_injected",
        }
    }
}

/// One `/run/events` record.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct RunEvent {
    /// What happened.
    pub kind: EventKind,
    /// Human-readable detail (`"distance 1000 m reached"`, `"no ECU frame for 5 periods"`).
    pub detail: String,
}

impl RunEvent {
    /// An event of `kind` with `detail`.
    pub fn new(kind: EventKind, detail: impl Into<String>) -> Self {
        RunEvent {
            kind,
            detail: detail.into(),
        }
    }
}

/// JSON schema of `/run/events`.
pub fn run_event_schema() -> Value {
    let kinds: Vec<&str> = EventKind::ALL.iter().map(|k| k.as_str()).collect();
    json!({
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": SCHEMA_RUN_EVENT,
        "type": "object",
        "properties": {
            "kind": {"type": "string", "enum": kinds},
            "detail": {"type": "string"}
        },
        "required": ["kind", "detail"],
        "additionalProperties": false
    })
}

/// Control-loop statistics over a window, for `/run/timing`. Times in seconds.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LoopTiming {
    /// Cycles completed since the start of the run.
    pub cycle_count: u64,
    /// Cycles that overran their deadline since the start of the run.
    pub overrun_count: u64,
    /// Nominal loop period.
    pub period_s: f64,
    /// Length of the window the lateness figures cover.
    pub window_s: f64,
    /// Median wake-up lateness over the window.
    pub lateness_p50_s: f64,
    /// 99th-percentile wake-up lateness over the window.
    pub lateness_p99_s: f64,
    /// Largest wake-up lateness over the window.
    pub lateness_max_s: f64,
}

/// JSON schema of `/run/timing`.
pub fn loop_timing_schema() -> Value {
    json!({
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": SCHEMA_LOOP_TIMING,
        "type": "object",
        "properties": {
            "cycle_count": {"type": "integer", "minimum": 0},
            "overrun_count": {"type": "integer", "minimum": 0},
            "period_s": {"type": "number"},
            "window_s": {"type": "number"},
            "lateness_p50_s": {"type": "number"},
            "lateness_p99_s": {"type": "number"},
            "lateness_max_s": {"type": "number"}
        },
        "required": ["cycle_count", "overrun_count", "period_s", "window_s",
                     "lateness_p50_s", "lateness_p99_s", "lateness_max_s"],
        "additionalProperties": false
    })
}

/// One decoded signal of a CAN message, for a `/can/decoded/<message>` channel.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SignalSpec {
    /// Signal name: a JSON key; must be unique within its message.
    pub name: String,
    /// SI unit of the decoded value (`"m"`, `"N"`, `"m/s"`), empty if dimensionless.
    pub unit: String,
}

impl SignalSpec {
    /// A signal `name` in `unit`.
    pub fn new(name: impl Into<String>, unit: impl Into<String>) -> Self {
        SignalSpec {
            name: name.into(),
            unit: unit.into(),
        }
    }
}

/// Schema name of a decoded-signal channel.
pub fn decoded_schema_name(message_name: &str) -> String {
    format!("hitchbench.decoded.{message_name}")
}

/// JSON schema of a `/can/decoded/<message_name>` channel: one number per signal (null when
/// the value is not finite, which JSON cannot carry).
pub fn decoded_schema(message_name: &str, signals: &[SignalSpec]) -> Value {
    let mut props = serde_json::Map::new();
    for s in signals {
        let mut p = serde_json::Map::new();
        p.insert("type".into(), json!(["number", "null"]));
        if !s.unit.is_empty() {
            p.insert("description".into(), json!(format!("unit: {}", s.unit)));
        }
        props.insert(s.name.clone(), Value::Object(p));
    }
    let required: Vec<&str> = signals.iter().map(|s| s.name.as_str()).collect();
    json!({
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": decoded_schema_name(message_name),
        "description": format!("decoded signals of CAN message {message_name}, SI units"),
        "type": "object",
        "properties": Value::Object(props),
        "required": required,
        "additionalProperties": false
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dlc_follows_iso_11898_fd_table() {
        let cases = [
            (0, 0),
            (8, 8),
            (12, 9),
            (16, 10),
            (20, 11),
            (24, 12),
            (32, 13),
            (48, 14),
            (64, 15),
        ];
        for (len, dlc) in cases {
            let f = CanFrameRecord::new(1, false, &vec![0u8; len]).unwrap();
            assert_eq!(f.dlc(), dlc, "len {len}");
        }
        assert!(CanFrameRecord::new(1, false, &[0u8; 65]).is_none());
    }

    #[test]
    fn event_kind_names_match_serde() {
        for k in EventKind::ALL {
            assert_eq!(serde_json::to_value(k).unwrap(), json!(k.as_str()));
        }
    }
}
