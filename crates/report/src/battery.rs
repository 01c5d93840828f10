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
    /// The jobs' recordings that could be read (at most [`MAX_BATTERY_RECORDINGS`]), plotted
    /// in their field's section.
    pub recordings: Vec<FieldRun>,
    /// Recordings not plotted, and why (not found, unreadable, over the limit).
    pub recording_notes: Vec<String>,
}

/// One battery job's recording, read for its field's plots.
#[derive(Debug, Clone)]
pub struct FieldRun {
    /// The field.
    pub field: String,
    /// The grid point.
    pub point: usize,
    /// The recording read (labelled `point N`).
    pub run: crate::RunData,
}

/// Battery recordings plotted at most (each holds its envelopes in memory, a few MB).
pub const MAX_BATTERY_RECORDINGS: usize = 16;

impl BatteryData {
    /// `results` read from `path`, with the jobs' recordings read for the plots: each job's
    /// `recording` as written (relative to the working directory), else the file of that name
    /// next to `path`. A recording that is missing or unreadable is noted, not an error.
    pub fn new(label: String, path: PathBuf, results: BatteryResults) -> Self {
        let mut recordings = Vec::new();
        let mut recording_notes = Vec::new();
        let dir = path.parent().map(Path::to_path_buf).unwrap_or_default();
        for j in results.results.iter().filter(|j| !j.recording.is_empty()) {
            if recordings.len() == MAX_BATTERY_RECORDINGS {
                recording_notes.push(format!(
                    "{} (field {}, point {}): not plotted, only the first {MAX_BATTERY_RECORDINGS} recordings are",
                    j.recording, j.field, j.point
                ));
                continue;
            }
            let given = PathBuf::from(&j.recording);
            let next_to = given.file_name().map(|n| dir.join(n));
            let Some(file) = std::iter::once(given.clone())
                .chain(next_to)
                .find(|p| p.is_file())
            else {
                recording_notes.push(format!(
                    "{} (field {}, point {}): not found (nor next to {})",
                    j.recording,
                    j.field,
                    j.point,
                    path.display()
                ));
                continue;
            };
            match crate::read_run(&file, Some(&format!("point {}", j.point))) {
                Ok(run) => recordings.push(FieldRun {
                    field: j.field.clone(),
                    point: j.point,
                    run,
                }),
                Err(e) => recording_notes.push(format!(
                    "{} (field {}, point {}): {e}",
                    file.display(),
                    j.field,
                    j.point
                )),
            }
        }
        BatteryData {
            label,
            path,
            results,
            recordings,
            recording_notes,
        }
    }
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
    Ok(BatteryData::new(label, file, results))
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
