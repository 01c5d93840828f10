//! Bounded reading of input files (configurations, fields, maps, DBC, ECU presets, battery
//! files).
//!
//! The file is opened with `O_NONBLOCK` (a FIFO does not block the open), checked with `fstat`
//! on the opened descriptor (not the path: no race with a rename) to be a regular file of at
//! most [`max_input_bytes`], and read with that limit (a file that grows while read is refused
//! too). The errors are `std::io::Error`s of kind `InvalidInput` whose text does not repeat the
//! path: every loader already wraps them in its own error naming the file.

use std::fs::{File, OpenOptions};
use std::io::{self, Read};
use std::os::unix::fs::{FileTypeExt, OpenOptionsExt};
use std::path::Path;
use std::sync::atomic::{AtomicU64, Ordering};

/// The default size limit of an input file: 64 MiB (the largest shipped field is a few kB; a
/// 100 km field at 1 m resolution is ~5 MB).
pub const DEFAULT_MAX_INPUT_BYTES: u64 = 64 << 20;

static MAX_INPUT_BYTES: AtomicU64 = AtomicU64::new(DEFAULT_MAX_INPUT_BYTES);

/// The size limit of input files for this process.
pub fn max_input_bytes() -> u64 {
    MAX_INPUT_BYTES.load(Ordering::Relaxed)
}

/// Sets the size limit of input files for this process (the CLI's `--max-input-mib`).
pub fn set_max_input_bytes(bytes: u64) {
    MAX_INPUT_BYTES.store(bytes, Ordering::Relaxed);
}

/// A size in the unit that reads best: `64 MiB`, `1.5 kB`-style figures are not needed here.
pub fn format_bytes(b: u64) -> String {
    if b >= 1 << 20 && b.is_multiple_of(1 << 20) {
        format!("{} MiB", b >> 20)
    } else if b >= 1 << 20 {
        format!("{:.1} MiB", b as f64 / f64::from(1 << 20))
    } else {
        format!("{b} bytes")
    }
}

fn kind_name(ft: std::fs::FileType) -> &'static str {
    if ft.is_dir() {
        "a directory"
    } else if ft.is_fifo() {
        "a FIFO (named pipe)"
    } else if ft.is_char_device() {
        "a character device"
    } else if ft.is_block_device() {
        "a block device"
    } else if ft.is_socket() {
        "a socket"
    } else {
        "not a regular file"
    }
}

fn invalid(msg: String) -> io::Error {
    io::Error::new(io::ErrorKind::InvalidInput, msg)
}

/// Why a path could not be opened as an input file.
#[derive(Debug, thiserror::Error)]
pub enum OpenError {
    /// The path names something that is not a regular file (`kind`: "a directory", "a FIFO
    /// (named pipe)", "a character device", ...).
    #[error("is {kind}, not a regular file: give the path of a file")]
    NotRegular {
        /// What it is instead.
        kind: &'static str,
    },
    /// The open or the `fstat` failed.
    #[error(transparent)]
    Io(#[from] io::Error),
}

/// Opens `path` for reading if it is a regular file, of any size (recordings: their readers
/// stream); returns it and its size. Opened with `O_NONBLOCK` so a FIFO does not block, then
/// checked on the descriptor.
pub fn open_regular_file(path: &Path) -> Result<(File, u64), OpenError> {
    let file = OpenOptions::new()
        .read(true)
        .custom_flags(libc::O_NONBLOCK)
        .open(path)?;
    let meta = file.metadata()?;
    let ft = meta.file_type();
    if !ft.is_file() {
        return Err(OpenError::NotRegular {
            kind: kind_name(ft),
        });
    }
    Ok((file, meta.len()))
}

/// Opens `path` for reading if it is a regular file within the limit; returns it and its size.
pub fn open_regular(path: &Path, limit: u64) -> io::Result<(File, u64)> {
    let (file, len) = match open_regular_file(path) {
        Ok(f) => f,
        Err(OpenError::Io(e)) => return Err(e),
        Err(e @ OpenError::NotRegular { .. }) => return Err(invalid(e.to_string())),
    };
    if len > limit {
        return Err(invalid(format!(
            "is {len} bytes, over the input size limit of {} (raise it with --max-input-mib)",
            format_bytes(limit)
        )));
    }
    Ok((file, len))
}

/// Reads a regular file of at most [`max_input_bytes`].
pub fn read(path: &Path) -> io::Result<Vec<u8>> {
    read_limited(path, max_input_bytes())
}

/// [`read`] with an explicit limit.
pub fn read_limited(path: &Path, limit: u64) -> io::Result<Vec<u8>> {
    let (file, len) = open_regular(path, limit)?;
    let mut buf = Vec::with_capacity(usize::try_from(len).unwrap_or(0));
    file.take(limit.saturating_add(1)).read_to_end(&mut buf)?;
    if buf.len() as u64 > limit {
        return Err(invalid(format!(
            "grew over the input size limit of {} while being read",
            format_bytes(limit)
        )));
    }
    Ok(buf)
}

/// Reads a regular UTF-8 text file of at most [`max_input_bytes`].
pub fn read_to_string(path: &Path) -> io::Result<String> {
    let bytes = read(path)?;
    String::from_utf8(bytes).map_err(|e| {
        io::Error::new(
            io::ErrorKind::InvalidData,
            format!(
                "is not UTF-8 text (invalid byte at offset {})",
                e.utf8_error().valid_up_to()
            ),
        )
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dev_zero_a_directory_and_a_fifo_are_refused_without_blocking() {
        let e = read(Path::new("/dev/zero")).unwrap_err();
        assert!(e.to_string().contains("character device"), "{e}");
        let dir = tempfile::tempdir().unwrap();
        let e = read(dir.path()).unwrap_err();
        assert!(e.to_string().contains("directory"), "{e}");
        let fifo = dir.path().join("fifo");
        let c = std::ffi::CString::new(fifo.as_os_str().as_encoded_bytes()).unwrap();
        // SAFETY: a valid NUL-terminated path.
        assert_eq!(unsafe { libc::mkfifo(c.as_ptr(), 0o600) }, 0);
        let e = read(&fifo).unwrap_err();
        assert!(e.to_string().contains("FIFO"), "{e}");
    }

    #[test]
    fn a_file_over_the_limit_is_refused_and_one_at_the_limit_read() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("f");
        std::fs::write(&p, vec![b'a'; 1000]).unwrap();
        assert_eq!(read_limited(&p, 1000).unwrap().len(), 1000);
        let e = read_limited(&p, 999).unwrap_err();
        assert!(e.to_string().contains("1000 bytes, over"), "{e}");
    }
}
