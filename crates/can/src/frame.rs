//! The classic CAN data frame used across hitchbench (no CAN FD, no remote frames).

use crate::id::{EFF_MASK, J1939Id};

/// A classic CAN 2.0 data frame: 11- or 29-bit identifier and 0..=8 data bytes.
///
/// Invariants (kept by the constructors): `len <= 8`, `id <= 0x7FF` for standard frames,
/// `id <= 0x1FFF_FFFF` for extended frames, and data bytes beyond `len` are zero.
#[derive(Clone, Copy, PartialEq, Eq, Hash)]
pub struct Frame {
    id: u32,
    extended: bool,
    len: u8,
    data: [u8; 8],
}

impl Frame {
    /// An extended (29-bit) frame. Returns `None` if `data` is longer than 8 bytes; bits of `id`
    /// above 28 are dropped.
    pub fn extended(id: u32, data: &[u8]) -> Option<Frame> {
        Frame::build(id & EFF_MASK, true, data)
    }
    /// A standard (11-bit) frame; `None` if `id > 0x7FF` or `data.len() > 8`.
    pub fn standard(id: u16, data: &[u8]) -> Option<Frame> {
        if id > 0x7FF {
            return None;
        }
        Frame::build(u32::from(id), false, data)
    }
    /// An extended 8-byte frame from a J1939 identifier.
    pub fn j1939(id: J1939Id, data: [u8; 8]) -> Frame {
        Frame {
            id: id.to_raw(),
            extended: true,
            len: 8,
            data,
        }
    }
    /// An extended 8-byte frame from a raw identifier (bits above 28 dropped).
    pub const fn from_parts(id: u32, data: [u8; 8]) -> Frame {
        Frame {
            id: id & EFF_MASK,
            extended: true,
            len: 8,
            data,
        }
    }
    fn build(id: u32, extended: bool, data: &[u8]) -> Option<Frame> {
        if data.len() > 8 {
            return None;
        }
        let mut d = [0u8; 8];
        d[..data.len()].copy_from_slice(data);
        Some(Frame {
            id,
            extended,
            len: data.len() as u8,
            data: d,
        })
    }
    /// The identifier without flag bits.
    pub const fn id(&self) -> u32 {
        self.id
    }
    /// True for a 29-bit identifier.
    pub const fn is_extended(&self) -> bool {
        self.extended
    }
    /// The J1939 view of the identifier (`None` for standard frames).
    pub const fn j1939_id(&self) -> Option<J1939Id> {
        if self.extended {
            Some(J1939Id::from_raw(self.id))
        } else {
            None
        }
    }
    /// Data length (DLC) 0..=8.
    pub const fn len(&self) -> usize {
        self.len as usize
    }
    /// True for a frame without data bytes.
    pub const fn is_empty(&self) -> bool {
        self.len == 0
    }
    /// The data bytes (`len` of them).
    pub fn data(&self) -> &[u8] {
        &self.data[..self.len as usize]
    }
    /// All 8 data bytes, zero beyond `len`.
    pub const fn data8(&self) -> &[u8; 8] {
        &self.data
    }
    /// candump log text, `0CFE48F0#C40940E20100FA15` (extended ids as 8 hex digits, standard as
    /// 3), as printed by `candump -L` and accepted by `cansend`.
    pub fn to_candump(&self) -> String {
        use std::fmt::Write;
        let mut s = if self.extended {
            format!("{:08X}#", self.id)
        } else {
            format!("{:03X}#", self.id)
        };
        for b in self.data() {
            let _ = write!(s, "{b:02X}");
        }
        s
    }
    /// Parses candump / cansend text `ID#HEX` (3 hex digits: standard, 8: extended). Data may
    /// contain `.` separators. Remote, error and FD syntax are rejected.
    pub fn from_candump(text: &str) -> Result<Frame, FrameParseError> {
        let err = |what: &'static str| FrameParseError {
            text: text.to_string(),
            what,
        };
        let (id_s, data_s) = text
            .trim()
            .split_once('#')
            .ok_or(err("missing '#' between id and data"))?;
        let id = u32::from_str_radix(id_s, 16).map_err(|_| err("id is not hexadecimal"))?;
        let hex: String = data_s.chars().filter(|c| *c != '.').collect();
        if !hex.len().is_multiple_of(2) || hex.len() > 16 {
            return Err(err("data must be 0..=8 bytes as pairs of hex digits"));
        }
        let mut data = Vec::with_capacity(8);
        for i in (0..hex.len()).step_by(2) {
            let b = hex.get(i..i + 2).ok_or(err("bad data"))?;
            data.push(u8::from_str_radix(b, 16).map_err(|_| err("data is not hexadecimal"))?);
        }
        match id_s.len() {
            3 => Frame::standard(id as u16, &data).ok_or(err("standard id above 0x7FF")),
            8 if id <= EFF_MASK => Frame::extended(id, &data).ok_or(err("bad data")),
            8 => Err(err(
                "extended id above 0x1FFFFFFF (error/remote flags are not accepted)",
            )),
            _ => Err(err("id must be 3 (standard) or 8 (extended) hex digits")),
        }
    }
}

impl std::fmt::Debug for Frame {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Frame({})", self.to_candump())
    }
}

/// A candump text that is not a frame.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("bad CAN frame text {text:?}: {what} (expected e.g. 0CFE48F0#C40940E20100FA15)")]
pub struct FrameParseError {
    /// The text given.
    pub text: String,
    /// What is wrong.
    pub what: &'static str,
}

#[cfg(test)]
mod tests {
    use super::*;
    #[test]
    fn candump_text_roundtrip() {
        let f = Frame::from_candump("0CFE48F0#C40940E20100FA15").unwrap();
        assert_eq!(f.id(), 0x0CFE_48F0);
        assert_eq!(f.data(), &[0xC4, 0x09, 0x40, 0xE2, 0x01, 0x00, 0xFA, 0x15]);
        assert_eq!(f.to_candump(), "0CFE48F0#C40940E20100FA15");
        let s = Frame::from_candump("123#DE.AD").unwrap();
        assert!(!s.is_extended() && s.len() == 2);
        assert!(Frame::from_candump("12#00").is_err());
        assert!(Frame::from_candump("20000080#00").is_err());
        assert!(Frame::from_candump("123#001122334455667788").is_err());
    }
}
