//! Battery results (`battery --results F` or a folder holding `results.json`) and tuning
//! histories (`tune`'s `history.json` or its output folder), read for the report.

use crate::ReportError;
use hitchbench_service::battery::BatteryResults;
use serde::Deserialize;
use std::path::{Path, PathBuf};

/// A battery result file.
#[derive(Debug, Clone)]
pub struct BatteryData {
    /// Label (the file's stem, or the folder's name).
    pub label: String,
    /// The file read.
    pub path: PathBuf,
    /// Its content.
    pub results: BatteryResults,
}

/// One evaluation of a tuning history.
#[derive(Debug, Clone, Deserialize)]
pub struct TuneEval {
    /// 1-based number.
    pub evaluation: usize,
    /// Objective (`null` in the file when not finite).
    #[serde(default)]
    pub objective: Option<f64>,
    /// Best objective so far.
    #[serde(default)]
    pub best_objective: Option<f64>,
    /// Cost.
    #[serde(default)]
    pub cost: Option<f64>,
    /// Hard violations.
    #[serde(default)]
    pub violations: usize,
}

/// A tuning history.
#[derive(Debug, Clone)]
pub struct TuneData {
    /// The file read.
    pub path: PathBuf,
    /// Its evaluations.
    pub history: Vec<TuneEval>,
}

fn label_of(path: &Path) -> String {
    path.file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| path.display().to_string())
}

fn read_json<T: for<'de> Deserialize<'de>>(path: &Path, what: &str) -> Result<T, ReportError> {
    let text = hitchbench_files::read_to_string(path).map_err(|e| ReportError::Io {
        path: path.to_path_buf(),
        what: "reading",
        source: std::io::Error::other(e.to_string()),
    })?;
    serde_json::from_str(&text).map_err(|e| ReportError::BadInput {
        path: path.to_path_buf(),
        expected: what.to_string(),
        detail: e.to_string(),
    })
}

/// Reads a battery results file, or `results.json` in a folder.
pub fn read_battery(path: &Path) -> Result<BatteryData, ReportError> {
    let (file, label) = if path.is_dir() {
        (path.join("results.json"), label_of(path))
    } else {
        (path.to_path_buf(), label_of(path))
    };
    if path.is_dir() && !file.exists() {
        return Err(ReportError::BadInput {
            path: path.to_path_buf(),
            expected: "a battery output folder holding results.json (`hitchbench battery --report` writes it, or `--results DIR/results.json`)".into(),
            detail: "no results.json in it".into(),
        });
    }
    let results = read_json(
        &file,
        "a battery results file (`hitchbench battery --results F` or `--json`)",
    )?;
    Ok(BatteryData {
        label,
        path: file,
        results,
    })
}

/// Reads a tuning history (`history.json`), or `history.json` in a `tune` output folder.
pub fn read_tune(path: &Path) -> Result<TuneData, ReportError> {
    let file = if path.is_dir() {
        path.join("history.json")
    } else {
        path.to_path_buf()
    };
    let history = read_json(
        &file,
        "a tuning history (history.json of `hitchbench tune`: a list of evaluations)",
    )?;
    Ok(TuneData {
        path: file,
        history,
    })
}
