//! The run's view of its bus (sans-IO): interface outages, socket counters and error frames
//! turned into `/run/events` records, `/can/stats` records and the summary's `bus` block.
//!
//! Time is seconds on one monotonic scale chosen by the caller (wall time since the run's
//! start: an outage is a wall-clock thing even in virtual time). The caller stamps the
//! returned records with its own log time, so in lockstep they line up with the frames of the
//! step they happened in.
//!
//! Rate limits: a counter change is reported at most once per [`COUNTER_REPORT_INTERVAL_S`]
//! (the next change after the interval is reported with everything that accumulated); an
//! error frame class (`CAN_ERR_*` bits) at most once per interval too. Interface down/up are
//! never rate-limited (each is one event).

use hitchbench_can::BusStats;
use hitchbench_can::bus::{BusErrorEvent, ErrorClassCounts};
use hitchbench_record::{EventKind, RunEvent};
use serde::Serialize;

/// Shortest time between two `bus_counters` events [s].
pub const COUNTER_REPORT_INTERVAL_S: f64 = 1.0;

/// The summary's `bus` block.
#[derive(Debug, Clone, Copy, Default, Serialize, PartialEq)]
pub struct BusSummary {
    /// The plant socket's counters at the end of the run (zero without a bus).
    #[serde(flatten)]
    pub stats: BusStats,
    /// Frames the run tried to send that did not reach the bus (recorded on `/can/tx_failed`).
    pub frames_not_sent: u64,
    /// Times the interface went down.
    pub interface_down_count: u64,
    /// Total time the interface was down [s] (up to the end of the run if it did not come
    /// back).
    pub interface_down_s: f64,
}

/// One `/can/stats` record: the counters of one socket at one time.
#[derive(Debug, Clone, Serialize)]
pub struct BusStatsRecord<'a> {
    /// Interface name.
    pub interface: &'a str,
    /// Counters.
    #[serde(flatten)]
    pub stats: BusStats,
    /// Whether the interface is down now.
    pub interface_down: bool,
    /// Outages so far.
    pub interface_down_count: u64,
    /// Time down so far [s].
    pub interface_down_s: f64,
    /// Whether this is the end-of-run record.
    pub last: bool,
}

/// JSON schema of `/can/stats`.
pub fn bus_stats_schema() -> serde_json::Value {
    let n = || serde_json::json!({"type": "integer", "minimum": 0});
    let classes: serde_json::Map<String, serde_json::Value> = [
        "tx_timeout",
        "lost_arbitration",
        "controller",
        "protocol",
        "transceiver",
        "no_ack",
        "bus_off",
        "bus_error",
        "restarted",
    ]
    .iter()
    .map(|k| ((*k).to_string(), n()))
    .collect();
    let class_names: Vec<&String> = classes.keys().collect();
    serde_json::json!({
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": "hitchbench.BusStats",
        "description": "Counters of the plant's CAN socket: traffic, error frames by class, SO_RXQ_OVFL drops, ENOBUFS retries, failed sends, outages",
        "type": "object",
        "properties": {
            "interface": {"type": "string"},
            "frames_rx": n(),
            "frames_tx": n(),
            "errors_rx": n(),
            "error_classes": {"type": "object", "properties": classes,
                              "required": class_names, "additionalProperties": false},
            "socket_drops": n(),
            "tx_retries": n(),
            "tx_failed": n(),
            "interface_down": {"type": "boolean"},
            "interface_down_count": n(),
            "interface_down_s": {"type": "number", "minimum": 0},
            "last": {"type": "boolean"}
        },
        "required": ["interface", "frames_rx", "frames_tx", "errors_rx", "error_classes",
                     "socket_drops", "tx_retries", "tx_failed", "interface_down",
                     "interface_down_count", "interface_down_s", "last"],
        "additionalProperties": false
    })
}

/// Tracks one bus for one run.
#[derive(Debug, Clone)]
pub struct BusMonitor {
    iface: String,
    reported: BusStats,
    last_report_s: Option<f64>,
    class_reported_s: [Option<f64>; 9],
    down_since_s: Option<f64>,
    down_count: u64,
    down_total_s: f64,
    not_sent: u64,
}

impl BusMonitor {
    /// A monitor of `iface` with all counters at zero.
    pub fn new(iface: &str) -> Self {
        BusMonitor {
            iface: iface.to_string(),
            reported: BusStats::default(),
            last_report_s: None,
            class_reported_s: [None; 9],
            down_since_s: None,
            down_count: 0,
            down_total_s: 0.0,
            not_sent: 0,
        }
    }

    /// Whether the interface is down (between an `interface_down` and its `interface_up`).
    pub fn is_down(&self) -> bool {
        self.down_since_s.is_some()
    }

    /// The interface went down at `t_s`: the `interface_down` event. A second down without an
    /// up in between (the kernel reports ENETDOWN once, a removal ENODEV after it) is `None`.
    pub fn on_interface_down(&mut self, t_s: f64, reason: &str) -> Option<RunEvent> {
        if self.down_since_s.is_some() {
            return None;
        }
        self.down_since_s = Some(t_s);
        self.down_count += 1;
        tracing::warn!(iface = %self.iface, %reason, "CAN interface down");
        Some(RunEvent::new(
            EventKind::InterfaceDown,
            format!(
                "{} down at t = {t_s:.3} s (run wall time): {reason}; frames are not sent until it is up",
                self.iface
            ),
        ))
    }

    /// The interface is up again at `t_s`: the `interface_up` event with the outage's length.
    pub fn on_interface_up(&mut self, t_s: f64) -> Option<RunEvent> {
        let since = self.down_since_s.take()?;
        let down_s = (t_s - since).max(0.0);
        self.down_total_s += down_s;
        tracing::info!(iface = %self.iface, down_s, "CAN interface up again");
        Some(RunEvent::new(
            EventKind::InterfaceUp,
            format!(
                "{} up again at t = {t_s:.3} s (run wall time) after {down_s:.3} s down",
                self.iface
            ),
        ))
    }

    /// A frame the run tried to send did not reach the bus.
    pub fn on_not_sent(&mut self) {
        self.not_sent += 1;
    }

    /// An error frame at `t_s`: a `fault` event unless every class bit it carries was
    /// reported within the last interval (the counters carry the full count).
    pub fn on_error_frame(&mut self, t_s: f64, e: &BusErrorEvent) -> Option<RunEvent> {
        let mut fresh = false;
        for (bit, last) in ErrorClassCounts::BITS
            .iter()
            .zip(&mut self.class_reported_s)
        {
            if e.class & bit != 0 && last.is_none_or(|l| t_s - l >= COUNTER_REPORT_INTERVAL_S) {
                *last = Some(t_s);
                fresh = true;
            }
        }
        (fresh || e.class == 0).then(|| {
            RunEvent::new(
                EventKind::Fault,
                format!(
                    "CAN error frame on {} (class 0x{:03X}): {}",
                    self.iface, e.class, e.description
                ),
            )
        })
    }

    /// Counters now: when a fault counter (error frames, socket drops, ENOBUFS retries, failed
    /// sends) changed since the last report and the last report is at least an interval old,
    /// the `bus_counters` event and the `/can/stats` record to write.
    pub fn poll(&mut self, t_s: f64, stats: BusStats) -> Option<(RunEvent, BusStatsRecord<'_>)> {
        if !stats.faults_differ(&self.reported) {
            return None;
        }
        if self
            .last_report_s
            .is_some_and(|l| t_s - l < COUNTER_REPORT_INTERVAL_S)
        {
            return None;
        }
        let before = self.reported;
        self.reported = stats;
        self.last_report_s = Some(t_s);
        let mut parts = Vec::new();
        let mut delta = |name: &str, now: u64, was: u64| {
            if now != was {
                parts.push(format!("{name} {now} (+{})", now.saturating_sub(was)));
            }
        };
        delta("socket drops", stats.socket_drops, before.socket_drops);
        delta("error frames", stats.errors_rx, before.errors_rx);
        delta(
            "bus-off",
            stats.error_classes.bus_off,
            before.error_classes.bus_off,
        );
        delta("ENOBUFS retries", stats.tx_retries, before.tx_retries);
        delta("failed sends", stats.tx_failed, before.tx_failed);
        let event = RunEvent::new(
            EventKind::BusCounters,
            format!(
                "{} counters at t = {t_s:.3} s: {}",
                self.iface,
                parts.join(", ")
            ),
        );
        tracing::warn!(iface = %self.iface, detail = %event.detail, "CAN socket counters changed");
        Some((event, self.record(t_s, stats, false)))
    }

    /// The `/can/stats` record of `stats` at `t_s`.
    pub fn record(&self, t_s: f64, stats: BusStats, last: bool) -> BusStatsRecord<'_> {
        BusStatsRecord {
            interface: &self.iface,
            stats,
            interface_down: self.is_down(),
            interface_down_count: self.down_count,
            interface_down_s: self.down_s_at(t_s),
            last,
        }
    }

    fn down_s_at(&self, t_s: f64) -> f64 {
        self.down_total_s + self.down_since_s.map_or(0.0, |s| (t_s - s).max(0.0))
    }

    /// The summary block at the end of the run (`t_s`), with the final counters.
    pub fn summary(&self, t_s: f64, stats: BusStats) -> BusSummary {
        BusSummary {
            stats,
            frames_not_sent: self.not_sent,
            interface_down_count: self.down_count,
            interface_down_s: self.down_s_at(t_s),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn outages_are_paired_and_timed() {
        let mut m = BusMonitor::new("vcan0");
        let d = m.on_interface_down(2.0, "ENETDOWN").unwrap();
        assert_eq!(d.kind, EventKind::InterfaceDown);
        assert!(m.on_interface_down(2.1, "ENODEV").is_none());
        assert!(m.is_down());
        let u = m.on_interface_up(3.25).unwrap();
        assert_eq!(u.kind, EventKind::InterfaceUp);
        assert!(u.detail.contains("after 1.250 s"), "{}", u.detail);
        assert!(m.on_interface_up(4.0).is_none());
        m.on_interface_down(10.0, "x");
        let s = m.summary(10.5, BusStats::default());
        assert_eq!(s.interface_down_count, 2);
        assert!((s.interface_down_s - 1.75).abs() < 1e-12);
    }

    #[test]
    fn counter_changes_are_reported_at_most_once_per_interval() {
        let mut m = BusMonitor::new("vcan0");
        // Traffic alone is no fault.
        let mut st = BusStats {
            frames_rx: 100,
            ..BusStats::default()
        };
        assert!(m.poll(0.0, st).is_none());
        st.socket_drops = 5;
        let (e, r) = m.poll(0.1, st).unwrap();
        assert_eq!(e.kind, EventKind::BusCounters);
        assert!(e.detail.contains("socket drops 5 (+5)"), "{}", e.detail);
        assert_eq!(r.stats.socket_drops, 5);
        st.socket_drops = 9;
        assert!(m.poll(0.5, st).is_none(), "within the interval");
        st.tx_failed = 2;
        let (e, r) = m.poll(1.2, st).unwrap();
        assert!(
            e.detail.contains("socket drops 9 (+4)") && e.detail.contains("failed sends 2 (+2)"),
            "{}",
            e.detail
        );
        let json = serde_json::to_value(&r).unwrap();
        assert_eq!(json["socket_drops"], 9);
        assert_eq!(json["error_classes"]["bus_off"], 0);
        assert!(m.poll(5.0, st).is_none(), "no change, no report");
    }

    #[test]
    fn error_frames_are_rate_limited_per_class() {
        let mut m = BusMonitor::new("can0");
        let e = |class| BusErrorEvent {
            class,
            data: [0; 8],
            description: "x".into(),
        };
        assert!(m.on_error_frame(0.0, &e(0x40)).is_some());
        assert!(m.on_error_frame(0.5, &e(0x40)).is_none());
        assert!(m.on_error_frame(0.6, &e(0x20)).is_some(), "another class");
        assert!(m.on_error_frame(1.0, &e(0x40)).is_some());
    }
}
