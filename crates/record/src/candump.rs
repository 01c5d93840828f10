//! Recorded CAN frames as `candump -L` log text, `(sec.usec) IFACE ID#DATA`, which `canplayer
//! -I` and python-can's `CanutilsLogReader` read (`hitchbench export --format candump`, the
//! replay's dry run).

use std::fmt::Write as _;
use std::io::Write;

use crate::{CanDirection, RecordError, RecordedCanFrame, RecordingReader};

/// Interface name written for a frame recorded without one.
pub const DEFAULT_CANDUMP_IFACE: &str = "can0";

/// One frame as a `candump -L` line (without newline). Log time in ns since the Unix epoch (or
/// of the run's virtual clock) becomes `(sec.usec)`, truncated to microseconds as candump does.
/// Remote frames print `ID#R` (plus the DLC digit when non-zero), error frames carry the
/// `CAN_ERR_FLAG` (0x20000000) in an 8-digit id, CAN FD frames use `ID##<flags><data>`.
pub fn candump_line(f: &RecordedCanFrame, iface: &str) -> String {
    let secs = f.log_time_ns / 1_000_000_000;
    let usec = (f.log_time_ns % 1_000_000_000) / 1_000;
    let mut s = format!("({secs}.{usec:06}) {iface} ");
    let fr = &f.frame;
    if fr.error {
        let _ = write!(s, "{:08X}#", fr.id | 0x2000_0000);
    } else if fr.extended {
        let _ = write!(s, "{:08X}#", fr.id);
    } else {
        let _ = write!(s, "{:03X}#", fr.id);
    }
    if fr.rtr {
        s.push('R');
        if (1..=8).contains(&f.dlc) {
            let _ = write!(s, "{}", f.dlc);
        }
        return s;
    }
    if fr.data().len() > 8 {
        s.push_str("#0");
    }
    for b in fr.data() {
        let _ = write!(s, "{b:02X}");
    }
    s
}

/// Writing a candump log failed.
#[derive(Debug, thiserror::Error)]
pub enum CandumpError {
    /// Reading the recording failed.
    #[error(transparent)]
    Read(#[from] RecordError),
    /// Writing the log failed.
    #[error("writing the candump log")]
    Write(#[source] std::io::Error),
}

/// Writes the frames of `directions` of `reader` in log-time order as `candump -L` lines to
/// `out`, each with `iface` or, without one, the recorded interface
/// ([`DEFAULT_CANDUMP_IFACE`] when none was recorded). Returns the number of lines; stops at
/// the first error.
pub fn write_candump(
    reader: &RecordingReader,
    directions: &[CanDirection],
    iface: Option<&str>,
    out: &mut dyn Write,
) -> Result<usize, CandumpError> {
    let mut n = 0usize;
    reader.for_each_can_frame(directions, |f| {
        let iface = iface.unwrap_or(&f.interface);
        let iface = if iface.is_empty() {
            DEFAULT_CANDUMP_IFACE
        } else {
            iface
        };
        writeln!(out, "{}", candump_line(&f, iface)).map_err(CandumpError::Write)?;
        n += 1;
        Ok::<(), CandumpError>(())
    })?;
    Ok(n)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::CanFrameRecord;

    fn rec(id: u32, extended: bool, data: &[u8], log_time_ns: u64) -> RecordedCanFrame {
        RecordedCanFrame {
            direction: CanDirection::Tx,
            log_time_ns,
            interface: "vcan0".into(),
            dlc: data.len() as u8,
            frame: CanFrameRecord::new(id, extended, data).expect("classic frame"),
        }
    }

    #[test]
    fn lines_have_candump_time_id_width_and_data() {
        let f = rec(0x0CFE_48F0, true, &[0xC4, 0x09], 1_234_567_891_999);
        assert_eq!(candump_line(&f, "can1"), "(1234.567891) can1 0CFE48F0#C409");
        let f = rec(0x123, false, &[], 5_000);
        assert_eq!(candump_line(&f, "vcan0"), "(0.000005) vcan0 123#");
    }
}
