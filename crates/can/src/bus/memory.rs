//! In-memory broadcast bus: many nodes in one process, deterministic delivery order.
//!
//! Every `send` takes the hub lock and appends the event to each other node's queue in node
//! creation order, so all nodes observe one global order (the order of `send` calls). A node
//! does not receive its own frames unless created with [`MemoryBus::node_with_own`]. Queues are
//! unbounded (no drops; tests should drain).

use super::{Bus, BusError, BusEvent, BusStats, ErrorClassCounts, TxPolicy, passes};
use crate::frame::Frame;
use crate::id::IdFilter;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::SystemTime;
use tokio::sync::mpsc;

struct Port {
    id: u64,
    own: bool,
    filters: Arc<Mutex<Vec<IdFilter>>>,
    tx: mpsc::UnboundedSender<BusEvent>,
}

#[derive(Default)]
struct Hub {
    ports: Vec<Port>,
    next_id: u64,
}

/// The shared bus; clone it to hand it around, create nodes with [`MemoryBus::node`].
#[derive(Clone, Default)]
pub struct MemoryBus {
    hub: Arc<Mutex<Hub>>,
}

impl std::fmt::Debug for MemoryBus {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("MemoryBus")
    }
}

impl MemoryBus {
    /// A new, empty bus.
    pub fn new() -> MemoryBus {
        MemoryBus::default()
    }
    /// A node that does not receive its own frames.
    pub fn node(&self, name: &str) -> MemoryNode {
        self.make(name, false)
    }
    /// A node that also receives its own frames (like `CAN_RAW_RECV_OWN_MSGS`).
    pub fn node_with_own(&self, name: &str) -> MemoryNode {
        self.make(name, true)
    }
    fn make(&self, name: &str, own: bool) -> MemoryNode {
        let (tx, rx) = mpsc::unbounded_channel();
        let filters = Arc::new(Mutex::new(Vec::new()));
        let id = {
            let mut hub = self.hub.lock().unwrap_or_else(|e| e.into_inner());
            let id = hub.next_id;
            hub.next_id += 1;
            hub.ports.push(Port {
                id,
                own,
                filters: filters.clone(),
                tx,
            });
            id
        };
        MemoryNode {
            bus: self.clone(),
            id,
            name: name.to_string(),
            rx: tokio::sync::Mutex::new(rx),
            filters,
            policy: TxPolicy::allowed("in-memory bus"),
            rx_count: AtomicU64::new(0),
            tx_count: AtomicU64::new(0),
            err_count: AtomicU64::new(0),
            err_classes: Mutex::new(ErrorClassCounts::default()),
        }
    }
    /// Delivers a non-frame event (error frame, interface down/up) to every node, for tests.
    pub fn inject(&self, event: BusEvent) {
        let hub = self.hub.lock().unwrap_or_else(|e| e.into_inner());
        for p in &hub.ports {
            let _ = p.tx.send(event.clone());
        }
    }
    fn broadcast(&self, from: u64, frame: &Frame) {
        let timestamp = SystemTime::now();
        let mut hub = self.hub.lock().unwrap_or_else(|e| e.into_inner());
        hub.ports.retain(|p| !p.tx.is_closed());
        for p in &hub.ports {
            if p.id == from && !p.own {
                continue;
            }
            let ok = passes(&p.filters.lock().unwrap_or_else(|e| e.into_inner()), frame);
            if ok {
                let _ = p.tx.send(BusEvent::Frame {
                    frame: *frame,
                    timestamp,
                });
            }
        }
    }
}

/// One node on a [`MemoryBus`].
pub struct MemoryNode {
    bus: MemoryBus,
    id: u64,
    name: String,
    rx: tokio::sync::Mutex<mpsc::UnboundedReceiver<BusEvent>>,
    filters: Arc<Mutex<Vec<IdFilter>>>,
    policy: TxPolicy,
    rx_count: AtomicU64,
    tx_count: AtomicU64,
    err_count: AtomicU64,
    err_classes: Mutex<ErrorClassCounts>,
}

impl std::fmt::Debug for MemoryNode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "MemoryNode({})", self.name)
    }
}

impl MemoryNode {
    /// The next event if one is queued, without waiting.
    pub fn try_recv(&self) -> Option<BusEvent> {
        let mut rx = self.rx.try_lock().ok()?;
        let ev = rx.try_recv().ok()?;
        self.count(&ev);
        Some(ev)
    }
    fn count(&self, ev: &BusEvent) {
        match ev {
            BusEvent::Frame { .. } => self.rx_count.fetch_add(1, Ordering::Relaxed),
            BusEvent::Error(e) => {
                self.err_classes
                    .lock()
                    .unwrap_or_else(|p| p.into_inner())
                    .add(e.class);
                self.err_count.fetch_add(1, Ordering::Relaxed)
            }
            _ => 0,
        };
    }
}

impl Bus for MemoryNode {
    fn name(&self) -> &str {
        &self.name
    }
    async fn send(&self, frame: &Frame) -> Result<(), BusError> {
        self.policy.check(&self.name)?;
        self.bus.broadcast(self.id, frame);
        self.tx_count.fetch_add(1, Ordering::Relaxed);
        Ok(())
    }
    async fn recv(&self) -> Result<BusEvent, BusError> {
        let ev = self
            .rx
            .lock()
            .await
            .recv()
            .await
            .ok_or_else(|| BusError::Closed {
                iface: self.name.clone(),
            })?;
        self.count(&ev);
        Ok(ev)
    }
    fn set_filters(&self, filters: &[IdFilter]) -> Result<(), BusError> {
        *self.filters.lock().unwrap_or_else(|e| e.into_inner()) = filters.to_vec();
        Ok(())
    }
    fn stats(&self) -> BusStats {
        BusStats {
            frames_rx: self.rx_count.load(Ordering::Relaxed),
            frames_tx: self.tx_count.load(Ordering::Relaxed),
            errors_rx: self.err_count.load(Ordering::Relaxed),
            error_classes: *self.err_classes.lock().unwrap_or_else(|p| p.into_inner()),
            ..BusStats::default()
        }
    }
    fn tx_policy(&self) -> &TxPolicy {
        &self.policy
    }
}
