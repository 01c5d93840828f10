//! hitchbench-can: the CAN / ISOBUS layer of hitchbench.
//!
//! * [`id`]: SAE J1939 29-bit identifiers, PGNs, acceptance filters.
//! * [`frame`]: the classic CAN [`Frame`] used everywhere.
//! * [`codec`]: DBC loading (`can-dbc`) compiled into a fast signal codec with the ISOBUS rules
//!   (reserved bits sent as 1, error / not-available ranges decode as missing).
//! * [`signal`]: the bench signals ([`BenchSignal`], one list of names) and per-signal value
//!   slots ([`SignalValues`]).
//! * [`map`]: the TOML signal map (bench names in SI units <-> DBC signals) and the sans-IO
//!   [`MappedCodec`].
//! * [`bus`]: the async [`Bus`] trait with the SocketCAN and in-memory backends, the transmit
//!   safety policy [`TxPolicy`].
//! * [`accept`]: which received frames a node uses (message, source address, length) and
//!   per-kind counts of the rest.
//! * [`address_claim`]: ISO 11783-5 / J1939-81 NAME and address claim (sans-IO + driver).
//!
//! See `crates/can/ARCHITECTURE-can.md`.

pub mod accept;
pub mod address_claim;
pub mod bus;
pub mod codec;
pub mod frame;
pub mod id;
pub mod map;
pub mod signal;

pub use accept::{InvalidCounts, InvalidKind, Rejection};
pub use address_claim::{AddressClaimer, ClaimEvent, ClaimState, Name};
pub use bus::{AnyBus, Bus, BusError, BusEvent, BusStats, TxPolicy};
pub use codec::{Database, MessageDef, MissingRule, SignalDef, SignalValue};
pub use frame::Frame;
pub use id::{IdFilter, J1939Id, Pgn};
pub use map::{Direction, MappedCodec, SignalMap, SignalSource};
pub use signal::{BenchSignal, SignalValues, UnknownSignal};

/// The shipped ISOBUS DBC (`bench-configs/can/isobus.dbc`).
pub const ISOBUS_DBC: &str = include_str!("../../../bench-configs/can/isobus.dbc");
/// The shipped ISOBUS signal map (`bench-configs/can/isobus-map.toml`).
pub const ISOBUS_MAP: &str = include_str!("../../../bench-configs/can/isobus-map.toml");
