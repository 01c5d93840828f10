//! The async bus abstraction and its backends.
//!
//! * [`Bus`]: `send` / `recv` / `set_filters` / `stats`, all through `&self`, so a node can be
//!   shared (`Arc`) between a sending and a receiving task.
//! * [`memory::MemoryBus`]: in-process broadcast bus, deterministic delivery order, for unit
//!   tests and the zero-setup default.
//! * [`socketcan::SocketCanBus`]: Linux SocketCAN raw socket (kernel receive timestamps, error
//!   frames, interface down/up, SO_RXQ_OVFL drop counter, ENOBUFS retry).
//! * [`TxPolicy`]: the bench never transmits on a non-virtual interface unless allowed.

pub mod memory;
pub mod socketcan;

use crate::frame::Frame;
use crate::id::IdFilter;
use std::future::Future;
use std::time::SystemTime;

pub use memory::{MemoryBus, MemoryNode};
pub use socketcan::{SocketCanBus, SocketCanOptions, SocketCanTx, TxAttempt};

/// Something that happened on a bus.
#[derive(Debug, Clone, PartialEq)]
pub enum BusEvent {
    /// A received data frame.
    Frame {
        /// The frame.
        frame: Frame,
        /// Receive time: the kernel's (`SO_TIMESTAMPNS`) where there is one, else the time the
        /// backend saw it (memory bus: the send time).
        timestamp: SystemTime,
    },
    /// A CAN error frame (controller, protocol, bus-off, ...).
    Error(BusErrorEvent),
    /// The interface went down (or was removed).
    InterfaceDown {
        /// Why (e.g. "ENETDOWN: interface set down").
        reason: String,
    },
    /// The interface is up again.
    InterfaceUp,
}

/// A CAN error frame, decoded.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct BusErrorEvent {
    /// Error class bits (`CAN_ERR_*` of linux/can/error.h, without `CAN_ERR_FLAG`).
    pub class: u32,
    /// The error frame's data bytes (details per class).
    pub data: [u8; 8],
    /// Human-readable description.
    pub description: String,
}

/// Counters of a bus node. `socket_drops` is the kernel's SO_RXQ_OVFL counter: frames dropped
/// because this socket's receive queue was full (not visible in `ip -s link`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct BusStats {
    /// Data frames received.
    pub frames_rx: u64,
    /// Data frames sent.
    pub frames_tx: u64,
    /// Error frames received.
    pub errors_rx: u64,
    /// Frames dropped at the socket receive queue (SO_RXQ_OVFL, cumulative).
    pub socket_drops: u64,
    /// Writes retried after ENOBUFS (queue full; the frame was not dropped).
    pub tx_retries: u64,
}

/// Bus errors; every variant names the interface.
#[derive(Debug, thiserror::Error)]
pub enum BusError {
    /// The running kernel has no CAN support (errno 97, EAFNOSUPPORT).
    #[error(
        "cannot open CAN interface {iface}: this kernel has no SocketCAN support (socket(AF_CAN) failed: EAFNOSUPPORT, errno 97). \
         Fix: on a Linux box with CAN modules run `sudo modprobe vcan; sudo ip link add dev {iface} type vcan; sudo ip link set up {iface}`; \
         on a machine whose kernel lacks CAN run the vcan tests in the test VM (tests/vcan, `cargo nextest run --test vcan`)"
    )]
    NoCanSupport {
        /// Interface name.
        iface: String,
    },
    /// No such interface (ENODEV).
    #[error(
        "cannot open CAN interface {iface}: no such interface (ENODEV). \
         Fix: create it with `sudo modprobe vcan; sudo ip link add dev {iface} type vcan; sudo ip link set up {iface}` \
         (or plug in / configure the CAN adapter), or run the vcan tests in the test VM (tests/vcan)"
    )]
    NoSuchInterface {
        /// Interface name.
        iface: String,
    },
    /// Transmission refused by the [`TxPolicy`].
    #[error("refusing to transmit on {iface}: {reason}")]
    TxRefused {
        /// Interface name.
        iface: String,
        /// Why.
        reason: String,
    },
    /// The interface is down.
    #[error(
        "CAN interface {iface} is down ({detail}); bring it up with `sudo ip link set up {iface}`"
    )]
    InterfaceDown {
        /// Interface name.
        iface: String,
        /// errno text.
        detail: String,
    },
    /// Other OS error.
    #[error("CAN interface {iface}: {op} failed: {source}")]
    Io {
        /// Interface name.
        iface: String,
        /// Operation.
        op: &'static str,
        /// OS error.
        source: std::io::Error,
    },
    /// The bus was closed.
    #[error("bus {iface} closed")]
    Closed {
        /// Interface / node name.
        iface: String,
    },
}

/// The async CAN bus interface used by the ECU, the plant service and the tools.
///
/// Methods take `&self`; backends synchronise internally. `recv` must be called from one task
/// at a time per node (concurrent calls are serialised).
pub trait Bus: Send + Sync {
    /// Interface or node name (for logs and errors).
    fn name(&self) -> &str;
    /// Transmits a frame. Fails with [`BusError::TxRefused`] when the [`TxPolicy`] forbids it
    /// (never silently dropped); retries while the kernel queue is full (ENOBUFS).
    fn send(&self, frame: &Frame) -> impl Future<Output = Result<(), BusError>> + Send;
    /// The next event: a frame passing the filters, an error frame, or an interface change.
    fn recv(&self) -> impl Future<Output = Result<BusEvent, BusError>> + Send;
    /// Replaces the receive filters (frame passes if any filter matches; empty = accept all).
    /// Only extended frames match a non-empty filter list.
    fn set_filters(&self, filters: &[IdFilter]) -> Result<(), BusError>;
    /// Counters.
    fn stats(&self) -> BusStats;
    /// The transmit policy in force.
    fn tx_policy(&self) -> &TxPolicy;
}

/// Kind of a network interface, for the transmit policy.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum InterfaceKind {
    /// vcan / vxcan: no real bus behind it.
    Virtual,
    /// Anything else (real controllers, slcan, unknown).
    Physical,
}

/// Whether the bench may transmit on an interface.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum TxPolicy {
    /// Transmission allowed.
    Allowed {
        /// Why (virtual interface, or explicitly allowed).
        reason: String,
    },
    /// Listen only: [`Bus::send`] returns [`BusError::TxRefused`].
    ListenOnly {
        /// Why.
        reason: String,
    },
}

impl TxPolicy {
    /// The rule: transmit on virtual interfaces; on any other only with `allow_tx`
    /// (`--allow-tx` / `allow_tx = true`). Logs a warning when listen-only.
    pub fn decide(iface: &str, kind: InterfaceKind, allow_tx: bool) -> TxPolicy {
        match (kind, allow_tx) {
            (InterfaceKind::Virtual, _) => TxPolicy::Allowed {
                reason: format!("{iface} is a virtual CAN interface"),
            },
            (InterfaceKind::Physical, true) => {
                tracing::warn!(
                    iface,
                    "transmitting on a non-virtual CAN interface: allowed by --allow-tx / allow_tx = true"
                );
                TxPolicy::Allowed {
                    reason: format!(
                        "{iface} is not virtual; transmission allowed by --allow-tx / allow_tx = true"
                    ),
                }
            }
            (InterfaceKind::Physical, false) => {
                let reason = format!(
                    "{iface} is not a virtual (vcan/vxcan) interface, so the bench only listens; \
                     pass --allow-tx (or set allow_tx = true) to transmit on a real bus"
                );
                tracing::warn!(iface, "{reason}");
                TxPolicy::ListenOnly { reason }
            }
        }
    }
    /// Always allowed (in-memory bus).
    pub fn allowed(reason: &str) -> TxPolicy {
        TxPolicy::Allowed {
            reason: reason.to_string(),
        }
    }
    /// Ok if transmission is allowed, else the refusal.
    pub fn check(&self, iface: &str) -> Result<(), BusError> {
        match self {
            TxPolicy::Allowed { .. } => Ok(()),
            TxPolicy::ListenOnly { reason } => Err(BusError::TxRefused {
                iface: iface.to_string(),
                reason: reason.clone(),
            }),
        }
    }
    /// True when allowed.
    pub fn is_allowed(&self) -> bool {
        matches!(self, TxPolicy::Allowed { .. })
    }
}

/// Either backend, chosen at run time (e.g. by a CLI flag), without `dyn`.
#[derive(Debug)]
pub enum AnyBus {
    /// In-memory node.
    Memory(MemoryNode),
    /// SocketCAN interface.
    SocketCan(SocketCanBus),
}

impl Bus for AnyBus {
    fn name(&self) -> &str {
        match self {
            AnyBus::Memory(b) => b.name(),
            AnyBus::SocketCan(b) => b.name(),
        }
    }
    async fn send(&self, frame: &Frame) -> Result<(), BusError> {
        match self {
            AnyBus::Memory(b) => b.send(frame).await,
            AnyBus::SocketCan(b) => b.send(frame).await,
        }
    }
    async fn recv(&self) -> Result<BusEvent, BusError> {
        match self {
            AnyBus::Memory(b) => b.recv().await,
            AnyBus::SocketCan(b) => b.recv().await,
        }
    }
    fn set_filters(&self, filters: &[IdFilter]) -> Result<(), BusError> {
        match self {
            AnyBus::Memory(b) => b.set_filters(filters),
            AnyBus::SocketCan(b) => b.set_filters(filters),
        }
    }
    fn stats(&self) -> BusStats {
        match self {
            AnyBus::Memory(b) => b.stats(),
            AnyBus::SocketCan(b) => b.stats(),
        }
    }
    fn tx_policy(&self) -> &TxPolicy {
        match self {
            AnyBus::Memory(b) => b.tx_policy(),
            AnyBus::SocketCan(b) => b.tx_policy(),
        }
    }
}

/// True if `frame` passes `filters` (empty = all).
pub fn passes(filters: &[IdFilter], frame: &Frame) -> bool {
    filters.is_empty() || (frame.is_extended() && filters.iter().any(|f| f.matches(frame.id())))
}
