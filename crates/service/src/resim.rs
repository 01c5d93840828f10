//! Recorded runs re-used as inputs (the engines of `hitchbench resim` and `hitchbench run
//! --field-from`; the CLI opens the files, parses arguments and prints): the field conditions a recording holds along the distance
//! (`hitchbench run --field-from REC.mcap`).
//!
//! `/plant/state` carries, every step, the rear axle's travelled distance `distance_m` and the
//! field under it (`field.*`: the seven parameters of a field profile). Those samples, thinned
//! to strictly increasing distance, become a field CSV table (the format of
//! `bench-configs/fields/*.csv`: `distance_m` plus one column per parameter), which the plant
//! crate interpolates linearly between rows. A recording of a field whose parameters are
//! piecewise linear in distance (ramps) is therefore reproduced exactly between the kinks and
//! within `slope * step distance` at them.
//!
//! [`resim`] (`hitchbench resim REC.mcap [--config OVERRIDES.toml] [--field F] [--out
//! NEW.mcap]`) re-runs the plant against the recorded plant inputs: every `/plant/state` record holds the
//! step index and the hitch command the plant used; the plant is rebuilt from the recording's
//! `config.toml` (`[plant]`, `[run] wheel_speed_mps`, `step_s`) and its field (the field file
//! named in `[field] source`, checked against the SHA-256 in `hitchbench.field_files`, or the
//! embedded default), stepped with the same inputs and time steps, and every numeric field of
//! the new `/plant/state` is compared with the recorded one (RMS and max deviation). With
//! nothing changed the payloads are byte-identical. OVERRIDES: `[plant]` keys merged into the
//! recorded plant configuration, `[run] wheel_speed_mps`, and `[field]` (`file = ...` relative
//! to the overrides file, or the keys of a field file embedded).
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use hitchbench_files::{AtomicFile, OutputError};
use hitchbench_plant::config::{ConfigError, PlantConfig};
use hitchbench_plant::field::{FieldError, FieldProfile};
use hitchbench_plant::plant::{HitchInput, Plant, PlantError, PlantInputs};
use hitchbench_record::records::TOPIC_PLANT_STATE;
use hitchbench_record::{
    Encoding, METADATA_FIELD_FILES, PROTO_PACKAGE, RecordError, RecordingReader, RecordingWriter,
    RunInfo, WriterOptions,
};
use serde::Deserialize;

use crate::recording::{PlantState, plant_state_proto};

/// A resim or a field from a recording that cannot be made.
#[derive(Debug, thiserror::Error)]
pub enum ResimError {
    /// The recording has no configuration attachment.
    #[error("{}: no config.toml attachment to rebuild the plant from", recording.display())]
    NoConfig {
        /// The recording.
        recording: PathBuf,
    },
    /// The configuration attachment is not TOML.
    #[error("{}: attachment config.toml is not valid TOML", recording.display())]
    BadConfig {
        /// The recording.
        recording: PathBuf,
        /// The parser's error.
        #[source]
        source: Box<toml::de::Error>,
    },
    /// The attachment's `[field] hard_spots` is not a list of `{ from_m, to_m, factor }`.
    #[error("{}: attachment config.toml: [field] hard_spots: expected a list of {{ from_m, to_m, factor }}", recording.display())]
    BadHardSpots {
        /// The recording.
        recording: PathBuf,
        /// The parser's error.
        #[source]
        source: Box<toml::de::Error>,
    },
    /// The overrides file cannot be read.
    #[error("reading {}", path.display())]
    ReadOverrides {
        /// The overrides file.
        path: PathBuf,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
    /// The overrides file is not TOML.
    #[error("parsing {}", path.display())]
    ParseOverrides {
        /// The overrides file.
        path: PathBuf,
        /// The parser's error.
        #[source]
        source: Box<toml::de::Error>,
    },
    /// A section the overrides cannot have.
    #[error("{}: unknown section [{key}]; expected [plant], [run] or [field]", path.display())]
    UnknownSection {
        /// The overrides file.
        path: PathBuf,
        /// The section.
        key: String,
    },
    /// A `[run]` key other than `wheel_speed_mps`.
    #[error(
        "{}: [run] {key} cannot be changed in a resim (only wheel_speed_mps)",
        path.display()
    )]
    RunKey {
        /// The overrides file.
        path: PathBuf,
        /// The key.
        key: String,
    },
    /// The overrides' `[field]` does not load.
    #[error("{}: [field]", path.display())]
    OverrideField {
        /// The overrides file.
        path: PathBuf,
        /// Why.
        #[source]
        source: Box<FieldError>,
    },
    /// A table could not be written back as TOML.
    #[error(transparent)]
    Toml(#[from] toml::ser::Error),
    /// The recorded configuration has no `[plant]`.
    #[error("the recording's config.toml has no [plant] table")]
    NoPlant,
    /// The recorded (and overridden) plant configuration is invalid.
    #[error("rebuilding the plant configuration")]
    PlantConfig(#[source] Box<ConfigError>),
    /// A `[run]` value the resim needs is missing.
    #[error("config.toml has no [run] {0}")]
    MissingRun(&'static str),
    /// The recorded configuration names no field.
    #[error("the recording's config.toml has no [field] source")]
    NoFieldSource,
    /// The recorded field file cannot be read.
    #[error("reading the recorded run's field file {label} (pass --field to use another)")]
    ReadField {
        /// The file as recorded.
        label: String,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
    /// The recorded field file is not the one recorded.
    #[error(
        "field file {label} changed since the recording (SHA-256 {have}, recorded {want}); pass --field to use it anyway"
    )]
    FieldChanged {
        /// The file as recorded.
        label: String,
        /// Its hash now.
        have: String,
        /// The recorded hash.
        want: String,
    },
    /// A field file does not load.
    #[error("loading field {label}")]
    LoadField {
        /// The file.
        label: String,
        /// Why.
        #[source]
        source: Box<FieldError>,
    },
    /// The plant cannot be built.
    #[error("building the plant")]
    BuildPlant(#[source] Box<PlantError>),
    /// The output file.
    #[error(transparent)]
    Output(#[from] OutputError),
    /// Reading or writing a recording.
    #[error(transparent)]
    Record(#[from] RecordError),
    /// A recorded `/plant/state` lacks the plant's inputs.
    #[error(
        "{}: message {sequence} on {TOPIC_PLANT_STATE} has no step, t_s, hitch_command, flags.ecu_timeout",
        recording.display()
    )]
    BadState {
        /// The recording.
        recording: PathBuf,
        /// The message's sequence number.
        sequence: u32,
        /// The parser's error.
        #[source]
        source: serde_json::Error,
    },
    /// A JSON payload.
    #[error(transparent)]
    Json(#[from] serde_json::Error),
    /// Nothing to re-simulate.
    #[error("{}: no {TOPIC_PLANT_STATE} records to re-simulate", recording.display())]
    NoStates {
        /// The recording.
        recording: PathBuf,
    },
    /// `--field-from`: the recording has no `/plant/state`.
    #[error(
        "{}: no {TOPIC_PLANT_STATE} channel, so no field conditions are recorded (is it a `hitchbench run` recording?)",
        recording.display()
    )]
    NoPlantState {
        /// The recording.
        recording: PathBuf,
    },
    /// `--field-from`: a `/plant/state` without the field.
    #[error(
        "{}: message {sequence} on {TOPIC_PLANT_STATE} at log time {log_time_ns} ns has no distance_m and field.{{{}}}",
        recording.display(),
        FIELD_COLUMNS.join(",")
    )]
    BadFieldState {
        /// The recording.
        recording: PathBuf,
        /// The message's sequence number.
        sequence: u32,
        /// Its log time [ns].
        log_time_ns: u64,
        /// The parser's error.
        #[source]
        source: serde_json::Error,
    },
    /// `--field-from`: the tractor did not move.
    #[error(
        "{}: {seen} /plant/state records give {distinct} distinct distances; a field needs at least 2 (did the tractor move?)",
        recording.display()
    )]
    TooFewDistances {
        /// The recording.
        recording: PathBuf,
        /// Records seen.
        seen: usize,
        /// Distinct distances.
        distinct: usize,
    },
    /// `--field-from`: the recorded table is not a field.
    #[error("building the field profile from {}", recording.display())]
    FieldFromRecording {
        /// The recording.
        recording: PathBuf,
        /// Why.
        #[source]
        source: Box<FieldError>,
    },
}

/// Merges `over` into `base` (tables recursively, other values replaced).
fn merge(base: &mut toml::Table, over: &toml::Table) {
    for (k, v) in over {
        match (base.get_mut(k), v) {
            (Some(toml::Value::Table(b)), toml::Value::Table(o)) => merge(b, o),
            _ => {
                base.insert(k.clone(), v.clone());
            }
        }
    }
}

fn recorded_field(
    r: &RecordingReader,
    cfg: &toml::Table,
    plant: &PlantConfig,
) -> Result<FieldProfile, ResimError> {
    let label = cfg
        .get("field")
        .and_then(|f| f.get("source"))
        .and_then(|s| s.as_str())
        .ok_or(ResimError::NoFieldSource)?;
    if label.starts_with("embedded:") {
        let length_m = cfg
            .get("field")
            .and_then(|f| f.get("length_m"))
            .and_then(|v| v.as_float())
            .unwrap_or(crate::config::DEFAULT_FIELD_LENGTH_M);
        return Ok(FieldProfile::uniform(plant.soil, 0.0, length_m));
    }
    let path = Path::new(label);
    let bytes = hitchbench_files::read(path).map_err(|source| ResimError::ReadField {
        label: label.to_string(),
        source,
    })?;
    let want = r
        .metadata_named(METADATA_FIELD_FILES)
        .and_then(|m| m.get(label))
        .cloned();
    let have = hitchbench_record::sha256_hex(&bytes);
    if let Some(want) = want
        && want != have
    {
        return Err(ResimError::FieldChanged {
            label: label.to_string(),
            have,
            want,
        });
    }
    FieldProfile::from_path(path).map_err(|source| ResimError::LoadField {
        label: label.to_string(),
        source: Box::new(source),
    })
}

/// `[field] hard_spots` of the recorded configuration (none in recordings made without).
fn recorded_hard_spots(
    cfg: &toml::Table,
    recording: &Path,
) -> Result<Vec<crate::config::HardSpot>, ResimError> {
    match cfg.get("field").and_then(|f| f.get("hard_spots")) {
        None => Ok(Vec::new()),
        Some(v) => v
            .clone()
            .try_into()
            .map_err(|source| ResimError::BadHardSpots {
                recording: recording.to_path_buf(),
                source: Box::new(source),
            }),
    }
}

/// Numeric leaves of a JSON value as `path -> value`.
fn numbers(prefix: &str, v: &serde_json::Value, out: &mut BTreeMap<String, f64>) {
    match v {
        serde_json::Value::Object(m) => {
            for (k, x) in m {
                let key = if prefix.is_empty() {
                    k.clone()
                } else {
                    format!("{prefix}.{k}")
                };
                numbers(&key, x, out);
            }
        }
        serde_json::Value::Array(a) => {
            for (i, x) in a.iter().enumerate() {
                numbers(&format!("{prefix}[{i}]"), x, out);
            }
        }
        serde_json::Value::Number(n) => {
            if let Some(f) = n.as_f64() {
                out.insert(prefix.to_string(), f);
            }
        }
        serde_json::Value::Bool(b) => {
            out.insert(prefix.to_string(), if *b { 1.0 } else { 0.0 });
        }
        _ => {}
    }
}

#[derive(Debug, Deserialize)]
struct RecordedInput {
    step: u64,
    t_s: f64,
    hitch_command: f64,
    flags: RecordedFlags,
}

#[derive(Debug, Deserialize)]
struct RecordedFlags {
    ecu_timeout: bool,
    /// `hitch_command` is a valve command (absent in recordings before the valve interface).
    #[serde(default)]
    valve_command: bool,
}

/// The deviation of one numeric field of `/plant/state` between the recording and the resim.
#[derive(Debug, Default, Clone, Copy, PartialEq)]
pub struct Deviation {
    /// Steps compared.
    pub n: u64,
    /// Sum of the squared deviations.
    pub sum_sq: f64,
    /// Largest absolute deviation.
    pub max: f64,
}

impl Deviation {
    /// Root mean square of the deviations (0 with none).
    pub fn rms(&self) -> f64 {
        if self.n == 0 {
            0.0
        } else {
            (self.sum_sq / self.n as f64).sqrt()
        }
    }
}

/// What a resim found.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ResimReport {
    /// Steps re-simulated.
    pub steps: u64,
    /// Steps whose new `/plant/state` payload is byte-identical to the recorded one.
    pub identical: u64,
    /// The first step that is not.
    pub first_difference: Option<u64>,
    /// Per numeric field (`a.b`, `a[i]`), the deviation.
    pub deviations: BTreeMap<String, Deviation>,
}

/// What a resim changes and where it writes.
#[derive(Debug, Clone, Default)]
pub struct ResimOptions<'a> {
    /// Overrides file: `[plant]` keys merged into the recorded plant configuration, `[run]
    /// wheel_speed_mps`, `[field]` (`file = ...` relative to it, or a field file's keys).
    pub overrides: Option<&'a Path>,
    /// Field profile (.toml or .csv) instead of the recorded one.
    pub field: Option<&'a Path>,
    /// Write the new `/plant/state` to this MCAP (a temporary file beside it, renamed when
    /// complete).
    pub out: Option<&'a Path>,
    /// Replace an existing `out`.
    pub force: bool,
    /// Files `out` must not be.
    pub inputs: &'a [&'a Path],
    /// The binary's version, for `out`'s run metadata.
    pub version: &'a str,
}

/// Re-runs the plant of the recording `r` (read from `recording`) against its recorded inputs
/// (module docs) and compares the new `/plant/state` with the recorded one.
pub fn resim(
    r: &RecordingReader,
    recording: &Path,
    opts: &ResimOptions<'_>,
) -> Result<ResimReport, ResimError> {
    let cfg_text = r.config_toml().ok_or_else(|| ResimError::NoConfig {
        recording: recording.to_path_buf(),
    })?;
    let mut cfg: toml::Table =
        toml::from_str(cfg_text).map_err(|source| ResimError::BadConfig {
            recording: recording.to_path_buf(),
            source: Box::new(source),
        })?;
    let mut field_override: Option<FieldProfile> = None;
    if let Some(p) = opts.overrides {
        let text =
            hitchbench_files::read_to_string(p).map_err(|source| ResimError::ReadOverrides {
                path: p.to_path_buf(),
                source,
            })?;
        let over: toml::Table =
            toml::from_str(&text).map_err(|source| ResimError::ParseOverrides {
                path: p.to_path_buf(),
                source: Box::new(source),
            })?;
        for k in over.keys() {
            if !["plant", "run", "field"].contains(&k.as_str()) {
                return Err(ResimError::UnknownSection {
                    path: p.to_path_buf(),
                    key: k.clone(),
                });
            }
        }
        if let Some(toml::Value::Table(pl)) = over.get("plant")
            && let Some(toml::Value::Table(base)) = cfg.get_mut("plant")
        {
            merge(base, pl);
        }
        if let Some(toml::Value::Table(run)) = over.get("run") {
            for k in run.keys() {
                if k != "wheel_speed_mps" {
                    return Err(ResimError::RunKey {
                        path: p.to_path_buf(),
                        key: k.clone(),
                    });
                }
            }
            if let Some(toml::Value::Table(base)) = cfg.get_mut("run") {
                merge(base, run);
            }
        }
        if let Some(toml::Value::Table(f)) = over.get("field") {
            let dir = p.parent().map(Path::to_path_buf).unwrap_or_default();
            let profile = match f.get("file").and_then(|v| v.as_str()) {
                Some(file) => FieldProfile::from_path(&dir.join(file)),
                None => FieldProfile::from_toml_str(
                    &toml::to_string(f)?,
                    &p.display().to_string(),
                    &dir,
                ),
            }
            .map_err(|source| ResimError::OverrideField {
                path: p.to_path_buf(),
                source: Box::new(source),
            })?;
            field_override = Some(profile);
        }
    }
    let plant_table = cfg
        .get("plant")
        .and_then(|v| v.as_table())
        .ok_or(ResimError::NoPlant)?;
    let plant_cfg = PlantConfig::from_toml_str(&toml::to_string(plant_table)?, "recorded [plant]")
        .map_err(|e| ResimError::PlantConfig(Box::new(e)))?;
    let run_f = |k: &str| {
        cfg.get("run")
            .and_then(|r| r.get(k))
            .and_then(|v| v.as_float())
    };
    let step_s = run_f("step_s").ok_or(ResimError::MissingRun("step_s"))?;
    let wheel_speed_mps =
        run_f("wheel_speed_mps").ok_or(ResimError::MissingRun("wheel_speed_mps"))?;
    let field = match (opts.field, field_override) {
        (Some(p), _) => FieldProfile::from_path(p).map_err(|source| ResimError::LoadField {
            label: p.display().to_string(),
            source: Box::new(source),
        })?,
        (None, Some(f)) => f,
        (None, None) => recorded_field(r, &cfg, &plant_cfg)?,
    };
    // A scenario's hard spots were laid on the run's field: on whichever field resim drives.
    let field = recorded_hard_spots(&cfg, recording)?
        .iter()
        .fold(field, |f, spot| spot.apply(f));
    let mut plant =
        Plant::new(plant_cfg, field).map_err(|e| ResimError::BuildPlant(Box::new(e)))?;

    // The recording's own encoding: the identity check compares the bytes it holds, and the
    // new recording is written in it too.
    let proto = r.message_encoding(TOPIC_PLANT_STATE) == Some(hitchbench_record::proto::PROTOBUF);
    let mut writer = match opts.out {
        Some(p) => {
            let info = RunInfo {
                version: opts.version.into(),
                git_revision: "unknown".into(),
                interface: "resim".into(),
                clock_mode: "lockstep".into(),
                config_name: "resim".into(),
                config_toml: Some(toml::to_string(&cfg)?),
                ..RunInfo::default()
            };
            hitchbench_files::check_output(p, opts.inputs, opts.force)?;
            let file = AtomicFile::create(p, opts.force)?;
            let wopts = WriterOptions {
                encoding: if proto {
                    Encoding::Protobuf
                } else {
                    Encoding::Json
                },
                ..WriterOptions::default()
            };
            let mut w = RecordingWriter::new(file, p, &wopts, &info)?;
            let ch = if proto {
                w.add_proto_channel(TOPIC_PLANT_STATE, PROTO_PACKAGE, &plant_state_proto())?
            } else {
                let schema = r
                    .channel(TOPIC_PLANT_STATE)
                    .and_then(|c| serde_json::from_slice(&c.schema).ok())
                    .unwrap_or_else(|| serde_json::json!({"type": "object"}));
                w.add_json_channel(TOPIC_PLANT_STATE, "hitchbench.PlantState", &schema)?
            };
            Some((w, ch))
        }
        None => None,
    };

    let mut last: Option<u64> = None;
    let mut report = ResimReport::default();
    r.try_for_each_message_by_time(&[TOPIC_PLANT_STATE], |m| {
        let recorded = r.json_payload(&m)?;
        let input: RecordedInput =
            serde_json::from_slice(&recorded).map_err(|source| ResimError::BadState {
                recording: recording.to_path_buf(),
                sequence: m.sequence,
                source,
            })?;
        let dt_s = match last {
            Some(l) if input.step > l => (input.step - l) as f64 * step_s,
            _ => 0.0,
        };
        last = Some(input.step);
        let inputs = PlantInputs {
            hitch: if input.flags.valve_command {
                HitchInput::Valve(input.hitch_command)
            } else {
                HitchInput::Command(input.hitch_command)
            },
            wheel_angular_speed_rad_s: wheel_speed_mps / plant.rolling_radius_m(),
        };
        let o = plant.step(&inputs, dt_s);
        let state = PlantState::new(
            input.step,
            input.t_s,
            input.hitch_command,
            input.flags.ecu_timeout,
            input.flags.valve_command,
            &o,
        );
        let bytes = serde_json::to_vec(&state)?;
        let encoded = if proto {
            let mut b = Vec::with_capacity(m.data.len());
            state.write_proto(&mut b);
            b
        } else {
            bytes.clone()
        };
        report.steps += 1;
        if encoded == m.data {
            report.identical += 1;
        } else if report.first_difference.is_none() {
            report.first_difference = Some(input.step);
        }
        if let Some((w, ch)) = &mut writer {
            w.write_json(*ch, m.log_time_ns, &encoded)?;
        }
        let (mut a, mut b) = (BTreeMap::new(), BTreeMap::new());
        numbers("", &serde_json::from_slice(&recorded)?, &mut a);
        numbers("", &serde_json::from_slice(&bytes)?, &mut b);
        for (k, x) in &a {
            if let Some(y) = b.get(k) {
                let d = report.deviations.entry(k.clone()).or_default();
                let e = (y - x).abs();
                d.n += 1;
                d.sum_sq += e * e;
                d.max = d.max.max(e);
            }
        }
        Ok::<(), ResimError>(())
    })?;
    if let Some((w, _)) = writer {
        let (file, _) = w.finish(0)?;
        file.commit()?;
    }
    if report.steps == 0 {
        return Err(ResimError::NoStates {
            recording: recording.to_path_buf(),
        });
    }
    Ok(report)
}

/// Field parameters in the order of the CSV columns (the plant crate's parameter names).
pub const FIELD_COLUMNS: [&str; 7] = [
    "cone_index_kpa",
    "bulk_unit_weight_n_m3",
    "cohesion_pa",
    "friction_angle_deg",
    "soil_metal_friction_deg",
    "adhesion_pa",
    "surface_height_m",
];

#[derive(Debug, Deserialize)]
struct RecordedField {
    cone_index_kpa: f64,
    bulk_unit_weight_n_m3: f64,
    cohesion_pa: f64,
    friction_angle_deg: f64,
    soil_metal_friction_deg: f64,
    adhesion_pa: f64,
    surface_height_m: f64,
}

#[derive(Debug, Deserialize)]
struct RecordedState {
    distance_m: f64,
    field: RecordedField,
}

/// One recorded field sample: distance [m] and the parameters in [`FIELD_COLUMNS`] order.
pub type FieldRow = (f64, [f64; 7]);

/// The rows of a field table, thinned as they arrive: only rows of strictly increasing, finite
/// distance with finite values count, and a row whose values equal those of the rows on both
/// sides of it is dropped (linear interpolation between its neighbours gives exactly its
/// values), so a run of constant field conditions costs two rows however long it is. Memory
/// is the field's changes, not the recording's length.
#[derive(Debug, Default)]
pub struct FieldRows {
    /// The rows kept.
    pub kept: Vec<FieldRow>,
    /// Rows offered.
    pub seen: usize,
    /// Rows of strictly increasing distance.
    pub distinct: usize,
}

impl FieldRows {
    /// Offers one recorded row.
    pub fn push(&mut self, (d, v): FieldRow) {
        self.seen += 1;
        let last_d = self.kept.last().map_or(f64::NEG_INFINITY, |r| r.0);
        if !(d.is_finite() && d > last_d && v.iter().all(|x| x.is_finite())) {
            return;
        }
        self.distinct += 1;
        let n = self.kept.len();
        if n >= 2
            && let (Some(a), Some(b)) = (self.kept.get(n - 2), self.kept.get(n - 1))
            && a.1 == v
            && b.1 == v
        {
            if let Some(last) = self.kept.last_mut() {
                *last = (d, v);
            }
            return;
        }
        self.kept.push((d, v));
    }
}

/// The field CSV table of `rows` (in recorded order): a row is kept only when its distance is
/// finite and larger than the last kept one (standing still or rolling back adds nothing).
/// Returns the text and the number of rows kept.
pub fn field_csv(rows: &[FieldRow], origin: &str) -> (String, usize) {
    let mut out = format!("# field conditions recorded in {origin} (/plant/state)\ndistance_m");
    for c in FIELD_COLUMNS {
        out.push(',');
        out.push_str(c);
    }
    out.push('\n');
    let mut last = f64::NEG_INFINITY;
    let mut kept = 0;
    for (d, v) in rows {
        if !(d.is_finite() && *d > last && v.iter().all(|x| x.is_finite())) {
            continue;
        }
        last = *d;
        kept += 1;
        // `{}` prints the shortest text that parses back to the same f64.
        let _ = write!(out, "{d}");
        for x in v {
            let _ = write!(out, ",{x}");
        }
        out.push('\n');
    }
    (out, kept)
}

/// The field profile the recording `r` (read from `path`) holds: see the module
/// documentation. Returns the profile and the CSV text it was built from (for the new
/// recording's field hash).
pub fn field_from_recording(
    r: &RecordingReader,
    path: &Path,
) -> Result<(FieldProfile, String), ResimError> {
    if r.channel(TOPIC_PLANT_STATE).is_none() {
        return Err(ResimError::NoPlantState {
            recording: path.to_path_buf(),
        });
    }
    let mut rows = FieldRows::default();
    r.try_for_each_message_by_time(&[TOPIC_PLANT_STATE], |m| {
        let s: RecordedState = serde_json::from_slice(&r.json_payload(&m)?).map_err(|source| {
            ResimError::BadFieldState {
                recording: path.to_path_buf(),
                sequence: m.sequence,
                log_time_ns: m.log_time_ns,
                source,
            }
        })?;
        let f = s.field;
        rows.push((
            s.distance_m,
            [
                f.cone_index_kpa,
                f.bulk_unit_weight_n_m3,
                f.cohesion_pa,
                f.friction_angle_deg,
                f.soil_metal_friction_deg,
                f.adhesion_pa,
                f.surface_height_m,
            ],
        ));
        Ok::<(), ResimError>(())
    })?;
    let origin = format!("{} (--field-from)", path.display());
    let (csv, kept) = field_csv(&rows.kept, &path.display().to_string());
    if rows.distinct < 2 {
        return Err(ResimError::TooFewDistances {
            recording: path.to_path_buf(),
            seen: rows.seen,
            distinct: rows.distinct,
        });
    }
    tracing::debug!(
        "{}: {} /plant/state records, {} distinct distances, {kept} field table rows",
        path.display(),
        rows.seen,
        rows.distinct
    );
    let profile = FieldProfile::from_csv_str(&csv, &origin).map_err(|source| {
        ResimError::FieldFromRecording {
            recording: path.to_path_buf(),
            source: Box::new(source),
        }
    })?;
    Ok((profile, csv))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn csv_keeps_strictly_increasing_distances() {
        let v = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 0.5];
        let rows = [
            (0.0, v),
            (0.0, v),
            (0.1, v),
            (0.05, v),
            (f64::NAN, v),
            (0.2, v),
        ];
        let (text, kept) = field_csv(&rows, "x");
        assert_eq!(kept, 3);
        let lines: Vec<&str> = text.lines().skip(2).collect();
        assert_eq!(
            lines,
            [
                "0,1,2,3,4,5,6,0.5",
                "0.1,1,2,3,4,5,6,0.5",
                "0.2,1,2,3,4,5,6,0.5"
            ]
        );
    }

    #[test]
    fn constant_runs_keep_their_ends_and_interpolate_to_the_same_values() {
        let a = [1200.0, 17000.0, 20000.0, 30.0, 22.0, 3000.0, 0.0];
        let b = [400.0, 18000.0, 12000.0, 26.0, 22.0, 6000.0, 0.0];
        let mut rows = FieldRows::default();
        let recorded: Vec<FieldRow> = (0..1000)
            .map(|i| {
                let d = i as f64 * 0.05;
                (d, if i < 400 { a } else { b })
            })
            .collect();
        for r in &recorded {
            rows.push(*r);
        }
        assert_eq!((rows.seen, rows.distinct), (1000, 1000));
        // Two ends of each constant run: rows 0 and 399 with a, 400 and 999 with b.
        let d: Vec<f64> = rows.kept.iter().map(|r| r.0).collect();
        let want: Vec<f64> = [0, 399, 400, 999].iter().map(|&i| recorded[i].0).collect();
        assert_eq!(d, want);
        let (text, _) = field_csv(&rows.kept, "x");
        let p = FieldProfile::from_csv_str(&text, "test").unwrap();
        for (d, v) in &recorded {
            let ci = p.sample(*d).soil.cone_index_kpa;
            assert_eq!(ci, v[0], "at {d} m");
        }
    }

    #[test]
    fn csv_parses_as_a_field_profile_that_interpolates() {
        // Cone index 1200 at 0 m, 400 at 10 m: at 2.5 m linear interpolation gives 1000 kPa.
        let rows = [
            (0.0, [1200.0, 17000.0, 20000.0, 30.0, 22.0, 3000.0, 0.0]),
            (10.0, [400.0, 18000.0, 12000.0, 26.0, 22.0, 6000.0, 0.0]),
        ];
        let (text, _) = field_csv(&rows, "x");
        let p = FieldProfile::from_csv_str(&text, "test").unwrap();
        let ci = p.sample(2.5).soil.cone_index_kpa;
        assert!((ci - 1000.0).abs() < 1e-9, "{ci}");
    }
}
