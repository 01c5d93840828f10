//! Frame acceptance: which received frames a node may use, and counts of the others.
//!
//! A node (the plant, the emulated ECU) uses a received frame only when it is a mapped message
//! that the *other* side sends, from the source address the map gives that message
//! ([`crate::MappedCodec::accept`]), and at least as long as the DBC message. Values inside an
//! accepted frame may still be J1939 "error" or "not available"; the node decides which
//! signals it uses and counts those with [`InvalidKind::ErrorValue`] /
//! [`InvalidKind::NotAvailable`]. Everything not used is counted per [`InvalidKind`] in an
//! [`InvalidCounts`], whose [`InvalidCounts::add`] says when a kind occurs for the first time
//! (the nodes record that as a `/run/events` event).

use serde::Serialize;

/// Why a received frame, or a value in it, is not used.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum InvalidKind {
    /// No mapped message has this identifier (or, for J1939PG messages, this PGN).
    UnknownId,
    /// A mapped message from a source address other than the one the map sends it from.
    ForeignSource,
    /// A message the receiving node sends itself, from its own address: another node is
    /// using that address (or the bus loops frames back).
    OwnMessage,
    /// Fewer data bytes than the DBC message has.
    ShortFrame,
    /// A used signal carries the J1939 error indicator (or a reserved value).
    ErrorValue,
    /// A used signal is "not available".
    NotAvailable,
}

impl InvalidKind {
    /// Every kind, in report order.
    pub const ALL: [InvalidKind; 6] = [
        InvalidKind::UnknownId,
        InvalidKind::ForeignSource,
        InvalidKind::OwnMessage,
        InvalidKind::ShortFrame,
        InvalidKind::ErrorValue,
        InvalidKind::NotAvailable,
    ];

    /// The snake_case name used in summaries and events.
    pub fn as_str(self) -> &'static str {
        match self {
            InvalidKind::UnknownId => "unknown_id",
            InvalidKind::ForeignSource => "foreign_source",
            InvalidKind::OwnMessage => "own_message",
            InvalidKind::ShortFrame => "short_frame",
            InvalidKind::ErrorValue => "error_value",
            InvalidKind::NotAvailable => "not_available",
        }
    }

    /// What the kind means, for logs and events.
    pub fn describe(self) -> &'static str {
        match self {
            InvalidKind::UnknownId => "frame of an unmapped identifier",
            InvalidKind::ForeignSource => "mapped message from a foreign source address",
            InvalidKind::OwnMessage => {
                "our own message from our own address: another node uses the address"
            }
            InvalidKind::ShortFrame => "frame shorter than its DBC message",
            InvalidKind::ErrorValue => "signal with the J1939 error indicator",
            InvalidKind::NotAvailable => "signal \"not available\"",
        }
    }
}

impl std::fmt::Display for InvalidKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// Frames (or values) not used, per kind. Serialises as an object with one count per kind.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct InvalidCounts {
    /// [`InvalidKind::UnknownId`].
    pub unknown_id: u64,
    /// [`InvalidKind::ForeignSource`].
    pub foreign_source: u64,
    /// [`InvalidKind::OwnMessage`].
    pub own_message: u64,
    /// [`InvalidKind::ShortFrame`].
    pub short_frame: u64,
    /// [`InvalidKind::ErrorValue`].
    pub error_value: u64,
    /// [`InvalidKind::NotAvailable`].
    pub not_available: u64,
}

impl InvalidCounts {
    fn slot(&mut self, kind: InvalidKind) -> &mut u64 {
        match kind {
            InvalidKind::UnknownId => &mut self.unknown_id,
            InvalidKind::ForeignSource => &mut self.foreign_source,
            InvalidKind::OwnMessage => &mut self.own_message,
            InvalidKind::ShortFrame => &mut self.short_frame,
            InvalidKind::ErrorValue => &mut self.error_value,
            InvalidKind::NotAvailable => &mut self.not_available,
        }
    }

    /// Counts one of `kind`; true when it is the first of its kind.
    pub fn add(&mut self, kind: InvalidKind) -> bool {
        let n = self.slot(kind);
        *n = n.saturating_add(1);
        *n == 1
    }

    /// The count of `kind`.
    pub fn get(&self, kind: InvalidKind) -> u64 {
        match kind {
            InvalidKind::UnknownId => self.unknown_id,
            InvalidKind::ForeignSource => self.foreign_source,
            InvalidKind::OwnMessage => self.own_message,
            InvalidKind::ShortFrame => self.short_frame,
            InvalidKind::ErrorValue => self.error_value,
            InvalidKind::NotAvailable => self.not_available,
        }
    }

    /// All counts added up.
    pub fn total(&self) -> u64 {
        InvalidKind::ALL
            .iter()
            .fold(0u64, |a, k| a.saturating_add(self.get(*k)))
    }

    /// `kind count, ...` of the non-zero kinds, or `none`.
    pub fn to_text(&self) -> String {
        let parts: Vec<String> = InvalidKind::ALL
            .iter()
            .filter(|k| self.get(**k) > 0)
            .map(|k| format!("{} {}", k.as_str(), self.get(*k)))
            .collect();
        if parts.is_empty() {
            "none".to_string()
        } else {
            parts.join(", ")
        }
    }
}

/// A received frame that is not used as a whole.
#[derive(Debug, Clone, Copy)]
pub struct Rejection<'a> {
    /// Why.
    pub kind: InvalidKind,
    /// The mapped message the frame belongs to, if any.
    pub message: Option<&'a crate::map::MappedMessage>,
}

/// `ID#DATA: Message from 0xSA, sent from 0xSA` for a rejected frame.
pub fn describe(
    frame: &crate::Frame,
    message: Option<&crate::map::MappedMessage>,
    kind: InvalidKind,
) -> String {
    let sa = frame.j1939_id().map_or(String::new(), |id| {
        format!(" from {:#04X}", id.source_address)
    });
    match (message, kind) {
        (Some(m), InvalidKind::ForeignSource) => format!(
            "{}: {}{sa}, which the map sends from {}",
            frame.to_candump(),
            m.name,
            m.source_address
                .map_or("its exact identifier".to_string(), |a| format!("{a:#04X}"))
        ),
        (Some(m), InvalidKind::ShortFrame) => {
            format!(
                "{}: {} with {} data bytes",
                frame.to_candump(),
                m.name,
                frame.len()
            )
        }
        (Some(m), _) => format!(
            "{}: {}{sa} ({})",
            frame.to_candump(),
            m.name,
            kind.describe()
        ),
        (None, _) => format!("{}{sa}: {}", frame.to_candump(), kind.describe()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counts_report_the_first_of_each_kind() {
        let mut c = InvalidCounts::default();
        assert!(c.add(InvalidKind::ForeignSource));
        assert!(!c.add(InvalidKind::ForeignSource));
        assert!(c.add(InvalidKind::ShortFrame));
        assert_eq!(c.get(InvalidKind::ForeignSource), 2);
        assert_eq!(c.total(), 3);
        assert_eq!(c.to_text(), "foreign_source 2, short_frame 1");
        let json = serde_json::to_value(c).unwrap();
        for k in InvalidKind::ALL {
            assert_eq!(json[k.as_str()], c.get(k), "{k}");
        }
    }
}
