//! SAE J1939-21 / ISO 11783-3 29-bit identifiers.
//!
//! `id = priority << 26 | EDP << 25 | DP << 24 | PF << 16 | PS << 8 | SA`.
//! PF >= 240 is PDU2 (broadcast): PS is the group extension and part of the PGN. PF < 240 is
//! PDU1: PS is the destination address and the PGN carries PS = 0.

/// Largest 29-bit identifier.
pub const EFF_MASK: u32 = 0x1FFF_FFFF;
/// Global (broadcast) destination address.
pub const ADDRESS_GLOBAL: u8 = 0xFF;
/// Null address (used by "cannot claim address").
pub const ADDRESS_NULL: u8 = 0xFE;

/// A parameter group number (18 bits: EDP, DP, PF, PS/GE). For PDU1 groups PS is 0.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct Pgn(u32);

impl Pgn {
    /// ISO 11783-5 Address Claimed (0xEE00).
    pub const ADDRESS_CLAIMED: Pgn = Pgn(60928);
    /// J1939-21 Request (0xEA00).
    pub const REQUEST: Pgn = Pgn(59904);

    /// A PGN from its number; bits above 17 are dropped and, for a PDU1 group (PF < 240), the
    /// PS byte is cleared, so the value is always a valid PGN.
    pub const fn new(pgn: u32) -> Pgn {
        let p = pgn & 0x3_FFFF;
        if ((p >> 8) & 0xFF) < 240 {
            Pgn(p & 0x3_FF00)
        } else {
            Pgn(p)
        }
    }
    /// The 18-bit number.
    pub const fn value(self) -> u32 {
        self.0
    }
    /// PDU format byte.
    pub const fn pf(self) -> u8 {
        ((self.0 >> 8) & 0xFF) as u8
    }
    /// PDU specific byte (group extension for PDU2, 0 for PDU1).
    pub const fn ps(self) -> u8 {
        (self.0 & 0xFF) as u8
    }
    /// True for PDU1 (destination-specific) groups, PF < 240.
    pub const fn is_pdu1(self) -> bool {
        self.pf() < 240
    }
    /// True for the Proprietary B range 0xFF00..=0xFFFF.
    pub const fn is_proprietary_b(self) -> bool {
        self.0 >= 0xFF00 && self.0 <= 0xFFFF
    }
}

impl std::fmt::Display for Pgn {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}", self.0)
    }
}

/// A decoded J1939 identifier.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct J1939Id {
    /// Priority 0 (highest) ..= 7.
    pub priority: u8,
    /// Parameter group number (EDP and DP included).
    pub pgn: Pgn,
    /// Source address.
    pub source_address: u8,
    /// Destination address for PDU1 groups; `None` for PDU2 (broadcast).
    pub destination: Option<u8>,
}

impl J1939Id {
    /// A broadcast (or, for PDU1, global-destination) identifier.
    pub const fn new(priority: u8, pgn: Pgn, source_address: u8) -> J1939Id {
        J1939Id {
            priority,
            pgn,
            source_address,
            destination: if pgn.is_pdu1() {
                Some(ADDRESS_GLOBAL)
            } else {
                None
            },
        }
    }
    /// A PDU1 identifier to `destination`. For a PDU2 PGN the destination is ignored.
    pub const fn to_destination(
        priority: u8,
        pgn: Pgn,
        source_address: u8,
        destination: u8,
    ) -> J1939Id {
        let mut id = J1939Id::new(priority, pgn, source_address);
        if pgn.is_pdu1() {
            id.destination = Some(destination);
        }
        id
    }
    /// Decodes a raw 29-bit identifier (bits above 28 are ignored).
    pub const fn from_raw(raw: u32) -> J1939Id {
        let raw = raw & EFF_MASK;
        let priority = ((raw >> 26) & 0x7) as u8;
        let pf = ((raw >> 16) & 0xFF) as u8;
        let ps = ((raw >> 8) & 0xFF) as u8;
        let source_address = (raw & 0xFF) as u8;
        let pgn = Pgn::new((raw >> 8) & 0x3_FFFF);
        J1939Id {
            priority,
            pgn,
            source_address,
            destination: if pf < 240 { Some(ps) } else { None },
        }
    }
    /// The raw 29-bit identifier. Priority is masked to 3 bits.
    pub const fn to_raw(self) -> u32 {
        let ps = match (self.pgn.is_pdu1(), self.destination) {
            (true, Some(da)) => da as u32,
            (true, None) => ADDRESS_GLOBAL as u32,
            (false, _) => self.pgn.ps() as u32,
        };
        ((self.priority as u32 & 0x7) << 26)
            | ((self.pgn.value() & 0x3_FF00) << 8)
            | (ps << 8)
            | self.source_address as u32
    }
}

/// A kernel-style acceptance filter: a frame passes when `frame_id & mask == id & mask`.
/// `id` and `mask` cover the 29-bit identifier (no flag bits); filters only match extended
/// frames.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct IdFilter {
    /// Identifier bits to match.
    pub id: u32,
    /// Which bits must match.
    pub mask: u32,
}

impl IdFilter {
    /// Matches `pgn` from any source and any priority. PDU2: id `PGN << 8`, mask `0x03FFFF00`.
    /// PDU1: matches EDP/DP/PF from any destination (use [`IdFilter::pgn_to`] for one).
    pub const fn pgn(pgn: Pgn) -> IdFilter {
        if pgn.is_pdu1() {
            IdFilter {
                id: pgn.value() << 8,
                mask: 0x03FF_0000,
            }
        } else {
            IdFilter {
                id: pgn.value() << 8,
                mask: 0x03FF_FF00,
            }
        }
    }
    /// PDU1 `pgn` addressed to `destination`, from any source and priority. For a PDU2 PGN
    /// this is [`IdFilter::pgn`].
    pub const fn pgn_to(pgn: Pgn, destination: u8) -> IdFilter {
        if pgn.is_pdu1() {
            IdFilter {
                id: (pgn.value() << 8) | ((destination as u32) << 8),
                mask: 0x03FF_FF00,
            }
        } else {
            IdFilter::pgn(pgn)
        }
    }
    /// Any frame from source address `sa` (any PGN, priority and destination).
    pub const fn source(sa: u8) -> IdFilter {
        IdFilter {
            id: sa as u32,
            mask: 0xFF,
        }
    }
    /// Exactly this identifier.
    pub const fn exact(id: u32) -> IdFilter {
        IdFilter {
            id: id & EFF_MASK,
            mask: EFF_MASK,
        }
    }
    /// Whether a 29-bit identifier passes.
    pub const fn matches(&self, raw_id: u32) -> bool {
        (raw_id & self.mask) == (self.id & self.mask)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn isobus_md_example_id() {
        // isobus.md: PGN 65096 at priority 3 from source 0xF0 -> 0x0CFE48F0.
        let id = J1939Id::new(3, Pgn::new(65096), 0xF0);
        assert_eq!(id.to_raw(), 0x0CFE_48F0);
        let back = J1939Id::from_raw(0x0CFE_48F0);
        assert_eq!(back, id);
        assert_eq!(back.destination, None);
    }

    #[test]
    fn pdu1_destination_is_not_part_of_pgn() {
        // Request (0xEA00) from 0x80 to 0x26 at priority 6: 0x18EA2680.
        let id = J1939Id::from_raw(0x18EA_2680);
        assert_eq!(id.pgn, Pgn::REQUEST);
        assert_eq!(id.destination, Some(0x26));
        assert_eq!(id.source_address, 0x80);
        assert_eq!(id.priority, 6);
        assert_eq!(id.to_raw(), 0x18EA_2680);
        assert_eq!(Pgn::new(0xEA26), Pgn::REQUEST);
    }

    #[test]
    fn filters() {
        let f = IdFilter::pgn(Pgn::new(65096));
        assert_eq!((f.id, f.mask), (65096 << 8, 0x03FF_FF00));
        assert!(f.matches(0x0CFE_48F0));
        assert!(f.matches(0x18FE_4801)); // other priority and source
        assert!(!f.matches(0x0CFE_49F0)); // GBSD
        let r = IdFilter::pgn(Pgn::REQUEST);
        assert!(r.matches(0x18EA_FF80) && r.matches(0x18EA_2680));
        let r26 = IdFilter::pgn_to(Pgn::REQUEST, 0x26);
        assert!(r26.matches(0x18EA_2680) && !r26.matches(0x18EA_FF80));
    }

    #[test]
    fn raw_roundtrip_all_fields() {
        for raw in [0u32, 0x1FFF_FFFF, 0x0CFE_45F0, 0x18EE_FF1C, 0x03EF_0102] {
            assert_eq!(J1939Id::from_raw(raw).to_raw(), raw);
        }
    }
}
