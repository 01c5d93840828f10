//! Recording file names and content hashes (pure functions: the caller supplies the time).

use std::path::{Path, PathBuf};
use std::time::SystemTime;

use sha2::{Digest, Sha256};

/// `utc` as ISO 8601 basic format in UTC, whole seconds: `20261212T153000Z`.
///
/// Times before the Unix epoch are clamped to it.
pub fn format_utc_compact(utc: SystemTime) -> String {
    // RFC 3339 `2026-12-12T15:30:00Z` without the separators.
    let utc = utc.max(SystemTime::UNIX_EPOCH);
    humantime::format_rfc3339_seconds(utc)
        .to_string()
        .chars()
        .filter(|c| *c != '-' && *c != ':')
        .collect()
}

/// The default recording path `<dir>/<config_name>-<UTC time>.mcap`, e.g.
/// `recordings/default-20261212T153000Z.mcap`.
///
/// Characters of `config_name` that are awkward in file names (path separators, spaces,
/// control characters) become `_`; an empty name becomes `run`.
pub fn default_recording_path(dir: &Path, config_name: &str, utc: SystemTime) -> PathBuf {
    let mut name: String = config_name
        .chars()
        .map(|c| {
            if c.is_alphanumeric() || matches!(c, '-' | '_' | '.') {
                c
            } else {
                '_'
            }
        })
        .collect();
    if name.is_empty() || name.chars().all(|c| c == '.') {
        name = "run".to_string();
    }
    dir.join(format!("{name}-{}.mcap", format_utc_compact(utc)))
}

/// Lowercase hex SHA-256 (FIPS 180-4) of `bytes`.
pub fn sha256_hex(bytes: &[u8]) -> String {
    let digest = Sha256::digest(bytes);
    let mut s = String::with_capacity(64);
    for b in digest {
        s.push_str(&format!("{b:02x}"));
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    #[test]
    fn compact_utc_of_a_known_instant() {
        // 2026-12-12T15:30:00Z = 1_796_916_600 s after the epoch (20_799 days * 86_400 s
        // + 15.5 h * 3_600 s: 2026-12-12 is day 20_799 counted from 1970-01-01).
        let t = SystemTime::UNIX_EPOCH + Duration::from_secs(20_799 * 86_400 + 55_800);
        assert_eq!(format_utc_compact(t), "20261212T153000Z");
        assert_eq!(
            format_utc_compact(SystemTime::UNIX_EPOCH),
            "19700101T000000Z"
        );
    }

    #[test]
    fn default_path_names_config_and_time() {
        let t = SystemTime::UNIX_EPOCH + Duration::from_secs(20_799 * 86_400 + 55_800);
        assert_eq!(
            default_recording_path(Path::new("recordings"), "dry-to-wet", t),
            PathBuf::from("recordings/dry-to-wet-20261212T153000Z.mcap")
        );
        assert_eq!(
            default_recording_path(Path::new("r"), "a/b c", t),
            PathBuf::from("r/a_b_c-20261212T153000Z.mcap")
        );
        assert_eq!(
            default_recording_path(Path::new("r"), "", t),
            PathBuf::from("r/run-20261212T153000Z.mcap")
        );
    }

    #[test]
    fn sha256_matches_fips_180_examples() {
        // FIPS 180-4 / NIST example vectors.
        assert_eq!(
            sha256_hex(b"abc"),
            "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
        );
        assert_eq!(
            sha256_hex(b""),
            "e3b0c44298fc1c149afbf4c8996fb92427ae41e4649b934ca495991b7852b855"
        );
    }
}
