//! Run configuration: one TOML file composed of `[run]`, `[plant]`, `[field]`, `[ecu]` and
//! `[can]` sections, resolved into a [`RunConfig`].
//!
//! Each of `[plant]`, `[field]`, `[ecu]` either names a file (`file = "../default.toml"`,
//! relative to the run file) or embeds the keys of such a file directly; an absent section takes
//! the embedded default (the default plant, a uniform 1 km field of the plant's reference soil,
//! the emulated ECU with `bench-configs/ecu/default.toml`, the ISOBUS map). `[plant]` may also
//! give `file` and keys together: the keys override the file's, table by table (e.g.
//! `[plant.dynamics] model = "rigid_body"` on the default plant). `[can]` names a map
//! (`map = ...`) and optionally a DBC overriding the map's (`dbc = ...`).
//!
//! Unknown keys are refused; every error names the file, the line and column and the key; the
//! `[run]` values are checked against the ranges given in [`RunSettings`].
//!
//! `[record] encoding = "protobuf" | "json"` picks the recording's message encoding for the
//! high-rate channels (default protobuf; `hitchbench_record::Encoding`).

use hitchbench_can::{MappedCodec, map::MapError};
use hitchbench_ecu::EcuConfig;
use hitchbench_plant::config::PlantConfig;
use hitchbench_plant::field::FieldProfile;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use toml::Spanned;

/// The embedded default plant (`bench-configs/default.toml`).
pub const DEFAULT_PLANT_TOML: &str = include_str!("../../../bench-configs/default.toml");
/// The embedded default ECU parameters (`bench-configs/ecu/default.toml`).
pub const DEFAULT_ECU_TOML: &str = include_str!("../../../bench-configs/ecu/default.toml");
/// Length of the embedded default field (a uniform field of the plant's reference soil) [m].
pub const DEFAULT_FIELD_LENGTH_M: f64 = 1000.0;

/// A configuration that cannot be used. Every variant names where the problem is.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// A file could not be read.
    #[error("cannot read {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// OS error.
        source: std::io::Error,
    },
    /// TOML syntax or schema (unknown key, wrong type) error.
    #[error("{at}: {message}")]
    Parse {
        /// `file:line:column`.
        at: String,
        /// What the parser expected.
        message: String,
    },
    /// A `[run]` value outside its range.
    #[error("{at}: `run.{key}` = {} is out of range: expected {min} ..= {max} {unit}", hitchbench_files::ShortF64(*value))]
    OutOfRange {
        /// `file:line:column`.
        at: String,
        /// Key.
        key: &'static str,
        /// Value given.
        value: f64,
        /// Smallest allowed.
        min: f64,
        /// Largest allowed.
        max: f64,
        /// Unit.
        unit: &'static str,
    },
    /// The plant section (or its file) is invalid.
    #[error("{at}: plant configuration: {source}")]
    Plant {
        /// File (and section).
        at: String,
        /// The plant crate's error (names the key and range).
        source: Box<hitchbench_plant::config::ConfigError>,
    },
    /// The field section (or its file) is invalid.
    #[error("{at}: field profile: {source}")]
    Field {
        /// File (and section).
        at: String,
        /// The plant crate's field error (names file, line and parameter).
        source: Box<hitchbench_plant::field::FieldError>,
    },
    /// The ECU section (or its file) is invalid.
    #[error("{at}: ECU configuration: {source}")]
    Ecu {
        /// File (and section).
        at: String,
        /// The ECU crate's error.
        source: Box<hitchbench_ecu::ConfigError>,
    },
    /// The signal map or DBC is invalid.
    #[error("{at}: signal map: {source}")]
    Map {
        /// File (and section).
        at: String,
        /// The CAN crate's error.
        source: Box<MapError>,
    },
}

/// `[run]`: what one run does. Ranges in the field docs are enforced.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct RunSettings {
    /// Plant step period [s], 0.0005 ..= 0.1 (default 0.01 = 100 Hz).
    pub step_s: f64,
    /// Stop after this travelled distance [m], 0.1 ..= 100 000 (default: none; end of field).
    pub distance_m: Option<f64>,
    /// Stop after this simulated time [s], 0.01 ..= 86 400 (default: none).
    pub duration_s: Option<f64>,
    /// Driven-wheel circumferential speed omega r [m/s], 0 ..= 15 (default 2.5 = 9 km/h);
    /// the plant's wheel angular speed is this over the rolling radius.
    pub wheel_speed_mps: f64,
    /// Target working depth the summary's depth error refers to [m], 0 ..= 0.6 (default 0.25).
    pub target_depth_m: f64,
    /// Hitch command before the first ECU frame [fraction of stroke], 0 ..= 1 (default 1 =
    /// raised).
    pub initial_hitch_command: f64,
    /// ECU timeout: no ECU frame for this many ECU command periods [periods], 1 ..= 100
    /// (default 3).
    pub ecu_timeout_periods: f64,
    /// Lockstep across processes: longest wall time to wait for the ECU's answer to a tick
    /// before the step proceeds [s], 0.001 ..= 10 (default 0.05).
    pub lockstep_answer_timeout_s: f64,
    /// Interval of `/run/timing` records in real time [s of wall time], 0.1 ..= 60 (default 1).
    pub timing_report_s: f64,
    /// A bound on simulated time set by the program, not a run file: a battery job ends here
    /// (`Battery::run_config`: 3 x distance / wheel speed + 60 s) whatever the controller does.
    /// Unlike `duration_s` it does not exempt a standing tractor from stall detection.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub time_limit_s: Option<f64>,
}

impl Default for RunSettings {
    fn default() -> Self {
        RunSettings {
            step_s: 0.01,
            distance_m: None,
            duration_s: None,
            wheel_speed_mps: 2.5,
            target_depth_m: 0.25,
            initial_hitch_command: 1.0,
            ecu_timeout_periods: 3.0,
            lockstep_answer_timeout_s: 0.05,
            timing_report_s: 1.0,
            time_limit_s: None,
        }
    }
}

/// The resolved run: every part loaded and validated.
#[derive(Debug, Clone)]
pub struct RunConfig {
    /// Name (run file stem, or `default`), used in the recording's file name.
    pub name: String,
    /// `[run]`.
    pub run: RunSettings,
    /// The plant.
    pub plant: PlantConfig,
    /// The field.
    pub field: FieldProfile,
    /// Where the field came from and its bytes (for the recording's hashes).
    pub field_source: Source,
    /// The emulated ECU's configuration; `None` when `[ecu] emulated = false`.
    pub ecu: Option<EcuConfig>,
    /// The ECU configuration even when not emulated (for the resolved attachment).
    pub ecu_config: EcuConfig,
    /// DBC + map.
    pub codec: MappedCodec,
    /// Where the map came from and its bytes.
    pub map_source: Source,
    /// `[can] map` and `dbc` as paths (`None`: embedded), for a process that must load the
    /// same codec (`hitchbench ecu` run by `--ecu-process`).
    pub can_files: CanFiles,
    /// Where the plant configuration came from.
    pub plant_source: Source,
    /// The run file, if one was given.
    pub run_file: Option<PathBuf>,
    /// Every file read to build this configuration (run file, plant, field, ECU, map, DBC,
    /// `--field`): the inputs an output must not replace (`hitchbench_files::check_output`).
    pub input_files: Vec<PathBuf>,
    /// `[record] encoding`: message encoding of the recording's high-rate channels
    /// (`"protobuf"`, the default, or `"json"`).
    pub record_encoding: hitchbench_record::Encoding,
    /// Hard spots a scenario laid on the field ([`RunConfig::add_hard_spot`]), recorded in
    /// `config.toml` as `[field] hard_spots` so that resim drives over them too.
    pub hard_spots: Vec<HardSpot>,
}

/// A patch of compacted soil on `[from_m, to_m)`: cone index, cohesion and adhesion times
/// `factor` ([`FieldProfile::with_hard_spot`]).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HardSpot {
    pub from_m: f64,
    pub to_m: f64,
    pub factor: f64,
}

impl HardSpot {
    /// `field` with this spot.
    pub fn apply(&self, field: FieldProfile) -> FieldProfile {
        field.with_hard_spot(self.from_m, self.to_m, self.factor)
    }
}

/// The signal map's files: `None` is the embedded ISOBUS map / its DBC.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct CanFiles {
    pub map: Option<PathBuf>,
    pub dbc: Option<PathBuf>,
}

/// Where a part of the configuration came from.
#[derive(Debug, Clone)]
pub struct Source {
    /// File path, or `embedded:<what>`.
    pub label: String,
    /// The bytes read (for hashes and attachments); empty for generated parts.
    pub bytes: Vec<u8>,
}

#[derive(Debug, Deserialize, Default)]
#[serde(deny_unknown_fields)]
struct RawRunFile {
    #[serde(default)]
    run: RawRun,
    #[serde(default)]
    plant: Option<toml::Table>,
    #[serde(default)]
    field: Option<toml::Table>,
    #[serde(default)]
    ecu: Option<toml::Table>,
    #[serde(default)]
    can: Option<RawCan>,
    #[serde(default)]
    record: Option<RawRecord>,
}

#[derive(Debug, Deserialize, Default)]
#[serde(deny_unknown_fields)]
struct RawRecord {
    encoding: Option<Spanned<String>>,
}

#[derive(Debug, Deserialize, Default)]
#[serde(deny_unknown_fields)]
struct RawRun {
    name: Option<String>,
    step_s: Option<Spanned<f64>>,
    distance_m: Option<Spanned<f64>>,
    duration_s: Option<Spanned<f64>>,
    wheel_speed_mps: Option<Spanned<f64>>,
    target_depth_m: Option<Spanned<f64>>,
    initial_hitch_command: Option<Spanned<f64>>,
    ecu_timeout_periods: Option<Spanned<f64>>,
    lockstep_answer_timeout_s: Option<Spanned<f64>>,
    timing_report_s: Option<Spanned<f64>>,
    /// Operator inputs for `[driveline] drive = "engine"`: the hand throttle (no-load speed)
    /// and the gear, overriding the plant file's.
    engine_speed_setpoint_rpm: Option<Spanned<f64>>,
    gear: Option<Spanned<f64>>,
}

#[derive(Debug, Deserialize, Default)]
#[serde(deny_unknown_fields)]
struct RawCan {
    map: Option<PathBuf>,
    dbc: Option<PathBuf>,
}

/// `file:line:column` of byte `span.start` in `text` (the ECU configuration's helper).
pub use hitchbench_ecu::config::locate;

struct Range64 {
    key: &'static str,
    min: f64,
    max: f64,
    unit: &'static str,
}

fn checked(
    v: &Option<Spanned<f64>>,
    r: &Range64,
    text: &str,
    origin: &str,
) -> Result<Option<f64>, ConfigError> {
    let Some(v) = v else { return Ok(None) };
    let x = *v.get_ref();
    if x.is_finite() && x >= r.min && x <= r.max {
        Ok(Some(x))
    } else {
        Err(ConfigError::OutOfRange {
            at: locate(text, origin, Some(v.span())),
            key: r.key,
            value: x,
            min: r.min,
            max: r.max,
            unit: r.unit,
        })
    }
}

/// Overrides from the command line, applied after the file.
#[derive(Debug, Clone, Default)]
pub struct Overrides {
    /// `--field F`.
    pub field: Option<PathBuf>,
    /// `--distance-m D`.
    pub distance_m: Option<f64>,
    /// `--duration-s T`.
    pub duration_s: Option<f64>,
    /// `--no-ecu`.
    pub no_ecu: bool,
}

impl RunConfig {
    /// The embedded default run (no file).
    pub fn embedded_default() -> Result<RunConfig, ConfigError> {
        Self::from_toml_str("", "embedded default", None)
    }

    /// Loads a run file.
    pub fn from_file(path: &Path) -> Result<RunConfig, ConfigError> {
        let text = hitchbench_files::read_to_string(path).map_err(|source| ConfigError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Self::from_toml_str(&text, &path.display().to_string(), Some(path))
    }

    /// Parses a run file's text; relative paths resolve against `path`'s folder (the current
    /// folder when `None`).
    pub fn from_toml_str(
        text: &str,
        origin: &str,
        path: Option<&Path>,
    ) -> Result<RunConfig, ConfigError> {
        let mut input_files: Vec<PathBuf> = path.map(Path::to_path_buf).into_iter().collect();
        let raw: RawRunFile = toml::from_str(text).map_err(|e| ConfigError::Parse {
            at: locate(text, origin, e.span()),
            message: e.message().trim_end().to_string(),
        })?;
        let base = path
            .and_then(Path::parent)
            .map(Path::to_path_buf)
            .unwrap_or_default();
        let d = RunSettings::default();
        let r = &raw.run;
        let c = |v: &Option<Spanned<f64>>, key, min, max, unit| {
            checked(
                v,
                &Range64 {
                    key,
                    min,
                    max,
                    unit,
                },
                text,
                origin,
            )
        };
        let run = RunSettings {
            step_s: c(&r.step_s, "step_s", 0.0005, 0.1, "s")?.unwrap_or(d.step_s),
            distance_m: c(&r.distance_m, "distance_m", 0.1, 100_000.0, "m")?,
            duration_s: c(&r.duration_s, "duration_s", 0.01, 86_400.0, "s")?,
            wheel_speed_mps: c(&r.wheel_speed_mps, "wheel_speed_mps", 0.0, 15.0, "m/s")?
                .unwrap_or(d.wheel_speed_mps),
            target_depth_m: c(&r.target_depth_m, "target_depth_m", 0.0, 0.6, "m")?
                .unwrap_or(d.target_depth_m),
            initial_hitch_command: c(
                &r.initial_hitch_command,
                "initial_hitch_command",
                0.0,
                1.0,
                "",
            )?
            .unwrap_or(d.initial_hitch_command),
            ecu_timeout_periods: c(
                &r.ecu_timeout_periods,
                "ecu_timeout_periods",
                1.0,
                100.0,
                "periods",
            )?
            .unwrap_or(d.ecu_timeout_periods),
            lockstep_answer_timeout_s: c(
                &r.lockstep_answer_timeout_s,
                "lockstep_answer_timeout_s",
                0.001,
                10.0,
                "s",
            )?
            .unwrap_or(d.lockstep_answer_timeout_s),
            timing_report_s: c(&r.timing_report_s, "timing_report_s", 0.1, 60.0, "s")?
                .unwrap_or(d.timing_report_s),
            time_limit_s: None,
        };
        let name = r.name.clone().unwrap_or_else(|| {
            path.and_then(|p| p.file_stem())
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_else(|| "default".to_string())
        });
        let section = |s: &str| format!("{origin} [{s}]");
        let record_encoding = match raw.record.as_ref().and_then(|r| r.encoding.as_ref()) {
            None => hitchbench_record::Encoding::default(),
            Some(e) => hitchbench_record::Encoding::parse(e.get_ref()).ok_or_else(|| {
                ConfigError::Parse {
                    at: locate(text, origin, Some(e.span())),
                    message: format!(
                        "`record.encoding` = {:?}: expected \"protobuf\" or \"json\"",
                        e.get_ref()
                    ),
                }
            })?,
        };

        // [plant]
        let (plant_text, plant_label, plant_dir) = section_text(
            &mut input_files,
            raw.plant.as_ref(),
            &base,
            "plant",
            DEFAULT_PLANT_TOML,
            &section("plant"),
        )?;
        let plant = PlantConfig::from_toml_str(&plant_text, &plant_label).map_err(|source| {
            ConfigError::Plant {
                at: plant_label.clone(),
                source: Box::new(source),
            }
        })?;
        let _ = plant_dir;
        let mut plant = plant;
        if let Some(n) = c(
            &r.engine_speed_setpoint_rpm,
            "engine_speed_setpoint_rpm",
            100.0,
            10_000.0,
            "rpm",
        )? {
            plant.driveline.engine_speed_setpoint_rpm = n;
        }
        if let Some(g) = c(&r.gear, "gear", 1.0, 64.0, "")? {
            if g.fract() != 0.0 {
                return Err(ConfigError::Parse {
                    at: section("run"),
                    message: format!("`gear` must be a whole number (1-based), found {g}"),
                });
            }
            if plant.driveline.cvt_in_use() {
                return Err(ConfigError::Parse {
                    at: section("run"),
                    message: format!(
                        "`gear` = {g} is a powershift input, and the plant's transmission is the \
                         CVT ({plant_label}): set [plant.driveline] transmission = \"powershift\", \
                         or the CVT's set speed with `wheel_speed_mps`"
                    ),
                });
            }
            plant.driveline.gear = g as usize;
        }
        let cvt = plant.driveline.cvt_in_use();
        if cvt && r.wheel_speed_mps.is_some() {
            // With a CVT the run's wheel speed is the operator's set speed.
            plant.driveline.cvt.target_wheel_speed_mps = run.wheel_speed_mps;
        }
        if r.engine_speed_setpoint_rpm.is_some() || r.gear.is_some() || cvt {
            // The plant file was validated as read; check it again with the operator inputs.
            plant.validate().map_err(|source| ConfigError::Plant {
                at: format!(
                    "{} with the operator inputs of {}",
                    plant_label,
                    section("run")
                ),
                source: Box::new(source),
            })?;
        }

        // [field]
        let (field, field_source) = match raw.field.as_ref() {
            None => (
                FieldProfile::uniform(plant.soil, 0.0, DEFAULT_FIELD_LENGTH_M),
                Source {
                    label: "embedded: uniform field of the plant's reference soil".to_string(),
                    bytes: format!(
                        "# embedded default field: uniform, flat, the plant's reference soil\nlength_m = {DEFAULT_FIELD_LENGTH_M}\n[base]\n{}",
                        toml::to_string(&plant.soil).unwrap_or_default()
                    )
                    .into_bytes(),
                },
            ),
            Some(t) => {
                let (text, label, dir) = section_text(&mut input_files, Some(t), &base, "field", "", &section("field"))?;
                let is_csv = label.to_ascii_lowercase().ends_with(".csv");
                if !is_csv {
                    input_files.extend(field_csv_reference(&text, &dir));
                }
                let f = if is_csv {
                    FieldProfile::from_csv_str(&text, &label)
                } else {
                    FieldProfile::from_toml_str(&text, &label, &dir)
                }
                .map_err(|source| ConfigError::Field {
                    at: label.clone(),
                    source: Box::new(source),
                })?;
                (
                    f,
                    Source {
                        label,
                        bytes: text.into_bytes(),
                    },
                )
            }
        };

        // [ecu]
        let mut ecu_table = raw.ecu.clone().unwrap_or_default();
        let emulated = match ecu_table.remove("emulated") {
            None => true,
            Some(toml::Value::Boolean(b)) => b,
            Some(other) => {
                return Err(ConfigError::Parse {
                    at: section("ecu"),
                    message: format!(
                        "`ecu.emulated` must be true or false, found {}",
                        other.type_str()
                    ),
                });
            }
        };
        let (ecu_text, ecu_label, _) = section_text(
            &mut input_files,
            (!ecu_table.is_empty()).then_some(&ecu_table),
            &base,
            "ecu",
            DEFAULT_ECU_TOML,
            &section("ecu"),
        )?;
        let ecu_config =
            EcuConfig::from_toml_str(&ecu_text, &ecu_label).map_err(|source| ConfigError::Ecu {
                at: ecu_label.clone(),
                source: Box::new(source),
            })?;

        // [can]
        let can = raw.can.unwrap_or_default();
        let can_files = CanFiles {
            map: can.map.as_ref().map(|m| base.join(m)),
            dbc: can.dbc.as_ref().map(|d| base.join(d)),
        };
        let (codec, map_source) = match (&can.map, &can.dbc) {
            (None, None) => (
                MappedCodec::isobus(),
                Source {
                    label: "embedded: bench-configs/can/isobus-map.toml".into(),
                    bytes: hitchbench_can::ISOBUS_MAP.as_bytes().to_vec(),
                },
            ),
            (map, dbc) => {
                let dbc = dbc.as_ref().map(|d| base.join(d));
                input_files.extend(dbc.clone());
                match map {
                    Some(m) => {
                        let p = base.join(m);
                        let bytes =
                            hitchbench_files::read(&p).map_err(|source| ConfigError::Io {
                                path: p.clone(),
                                source,
                            })?;
                        input_files.push(p.clone());
                        let codec =
                            MappedCodec::from_files(&p, dbc.as_deref()).map_err(|source| {
                                ConfigError::Map {
                                    at: section("can"),
                                    source: Box::new(source),
                                }
                            })?;
                        (
                            codec,
                            Source {
                                label: p.display().to_string(),
                                bytes,
                            },
                        )
                    }
                    None => {
                        let dbc = dbc.unwrap_or_default();
                        let codec = MappedCodec::isobus_with_dbc(&dbc).map_err(|source| {
                            ConfigError::Map {
                                at: section("can"),
                                source: Box::new(source),
                            }
                        })?;
                        (
                            codec,
                            Source {
                                label: "embedded: bench-configs/can/isobus-map.toml".into(),
                                bytes: hitchbench_can::ISOBUS_MAP.as_bytes().to_vec(),
                            },
                        )
                    }
                }
            }
        };

        Ok(RunConfig {
            name,
            run,
            plant,
            field,
            field_source,
            ecu: emulated.then_some(ecu_config),
            ecu_config,
            codec,
            map_source,
            can_files,
            plant_source: Source {
                label: plant_label,
                bytes: plant_text.into_bytes(),
            },
            run_file: path.map(Path::to_path_buf),
            input_files,
            record_encoding,
            hard_spots: Vec::new(),
        })
    }

    /// Applies command-line overrides (a `--field` file replaces `[field]`).
    pub fn apply(&mut self, o: &Overrides) -> Result<(), ConfigError> {
        if let Some(p) = &o.field {
            let bytes = hitchbench_files::read(p).map_err(|source| ConfigError::Io {
                path: p.clone(),
                source,
            })?;
            self.input_files.push(p.clone());
            if !p.extension().is_some_and(|e| e.eq_ignore_ascii_case("csv")) {
                let text = String::from_utf8_lossy(&bytes);
                let dir = p.parent().map(Path::to_path_buf).unwrap_or_default();
                self.input_files.extend(field_csv_reference(&text, &dir));
            }
            self.field = FieldProfile::from_path(p).map_err(|source| ConfigError::Field {
                at: p.display().to_string(),
                source: Box::new(source),
            })?;
            self.field_source = Source {
                label: p.display().to_string(),
                bytes,
            };
        }
        let check = |key: &'static str, v: f64, min: f64, max: f64, unit| {
            if v.is_finite() && v >= min && v <= max {
                Ok(v)
            } else {
                Err(ConfigError::OutOfRange {
                    at: "command line".into(),
                    key,
                    value: v,
                    min,
                    max,
                    unit,
                })
            }
        };
        if let Some(d) = o.distance_m {
            self.run.distance_m = Some(check("distance_m", d, 0.1, 100_000.0, "m")?);
        }
        if let Some(t) = o.duration_s {
            self.run.duration_s = Some(check("duration_s", t, 0.01, 86_400.0, "s")?);
        }
        if o.no_ecu {
            self.ecu = None;
        }
        Ok(())
    }

    /// Lays a hard spot on the run's field (a scenario's plant-side fault) and records it.
    pub fn add_hard_spot(&mut self, spot: HardSpot) {
        self.field = spot.apply(self.field.clone());
        self.hard_spots.push(spot);
    }

    /// The resolved configuration as one TOML document (the recording's `config.toml`): run
    /// settings, the full plant, the ECU parameters, and the sources of field and map (whose
    /// bytes are attached separately and hashed in the metadata).
    pub fn resolved_toml(&self) -> String {
        let mut doc = toml::Table::new();
        let mut run = toml::Table::new();
        run.insert("name".into(), self.name.clone().into());
        if let Ok(toml::Value::Table(t)) = toml::Value::try_from(self.run) {
            run.extend(t);
        }
        doc.insert("run".into(), run.into());
        if let Ok(v) = toml::Value::try_from(&self.plant) {
            doc.insert("plant".into(), v);
        }
        let mut field = toml::Table::new();
        field.insert("source".into(), self.field_source.label.clone().into());
        field.insert("length_m".into(), self.field.length_m().into());
        if !self.hard_spots.is_empty()
            && let Ok(v) = toml::Value::try_from(&self.hard_spots)
        {
            field.insert("hard_spots".into(), v);
        }
        doc.insert("field".into(), field.into());
        let mut sources = toml::Table::new();
        sources.insert("plant".into(), self.plant_source.label.clone().into());
        sources.insert("map".into(), self.map_source.label.clone().into());
        if let Some(p) = &self.run_file {
            sources.insert("run_file".into(), p.display().to_string().into());
        }
        doc.insert("sources".into(), sources.into());
        let mut record = toml::Table::new();
        record.insert("encoding".into(), self.record_encoding.as_str().into());
        doc.insert("record".into(), record.into());
        let mut out = toml::to_string(&doc).unwrap_or_default();
        out.push_str("\n# [ecu] (emulated = ");
        out.push_str(if self.ecu.is_some() { "true" } else { "false" });
        out.push_str(")\n");
        if let Ok(toml::Value::Table(t)) =
            toml::from_str::<toml::Value>(&self.ecu_config.to_toml_string())
        {
            let mut wrap = toml::Table::new();
            wrap.insert("ecu".into(), t.into());
            out.push_str(&toml::to_string(&wrap).unwrap_or_default());
        }
        out
    }

    /// Field files and their SHA-256 (for the recording's metadata).
    pub fn field_files(&self) -> BTreeMap<String, Vec<u8>> {
        let mut m = BTreeMap::new();
        m.insert(
            self.field_source.label.clone(),
            self.field_source.bytes.clone(),
        );
        m
    }
}

/// The text of a section: its `file` (read, relative to `base`) or its embedded keys
/// (re-serialised), or `default` when the section is absent. Returns text, label, folder.
/// The CSV table a TOML field names with `csv = "..."` (relative to the field's folder), so
/// that an output path is checked against it too. `None` when the text is no TOML table or has
/// no `csv` string: the field loader reports those.
fn field_csv_reference(text: &str, dir: &Path) -> Option<PathBuf> {
    let table: toml::Table = text.parse().ok()?;
    match table.get("csv") {
        Some(toml::Value::String(f)) => Some(dir.join(f)),
        _ => None,
    }
}

fn section_text(
    inputs: &mut Vec<PathBuf>,
    table: Option<&toml::Table>,
    base: &Path,
    name: &str,
    default: &str,
    label: &str,
) -> Result<(String, String, PathBuf), ConfigError> {
    let Some(t) = table else {
        return Ok((
            default.to_string(),
            format!("embedded default {name}"),
            PathBuf::new(),
        ));
    };
    match t.get("file") {
        Some(toml::Value::String(f)) => {
            if t.len() > 1 && name != "plant" {
                return Err(ConfigError::Parse {
                    at: label.to_string(),
                    message: format!(
                        "[{name}] has `file` and other keys; give either `file` or the embedded keys"
                    ),
                });
            }
            let p = base.join(f);
            let text = hitchbench_files::read_to_string(&p).map_err(|source| ConfigError::Io {
                path: p.clone(),
                source,
            })?;
            inputs.push(p.clone());
            let dir = p.parent().map(Path::to_path_buf).unwrap_or_default();
            if t.len() > 1 {
                // Overrides from the run file, merged into the file's tables.
                let mut base_table: toml::Table =
                    toml::from_str(&text).map_err(|e| ConfigError::Parse {
                        at: p.display().to_string(),
                        message: e.to_string(),
                    })?;
                let mut over = t.clone();
                over.remove("file");
                merge_tables(&mut base_table, over);
                let merged = toml::to_string(&base_table).unwrap_or_default();
                return Ok((
                    merged,
                    format!("{} with the overrides of {label}", p.display()),
                    dir,
                ));
            }
            Ok((text, p.display().to_string(), dir))
        }
        Some(other) => Err(ConfigError::Parse {
            at: label.to_string(),
            message: format!(
                "`{name}.file` must be a string path, found {}",
                other.type_str()
            ),
        }),
        None => Ok((
            toml::to_string(t).unwrap_or_default(),
            format!("{label} (embedded)"),
            base.to_path_buf(),
        )),
    }
}

/// Merges `over` into `base`: tables recursively, any other value replaced.
fn merge_tables(base: &mut toml::Table, over: toml::Table) {
    for (k, v) in over {
        match (base.get_mut(&k), v) {
            (Some(toml::Value::Table(b)), toml::Value::Table(o)) => merge_tables(b, o),
            (_, v) => {
                base.insert(k, v);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plant_keys_beside_a_plant_file_override_its_tables() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../bench-configs/runs");
        let run = dir.join("x.toml");
        let text = "[plant]\nfile = \"../default.toml\"\n[plant.dynamics]\nmodel = \"rigid_body\"\nmax_substep_s = 0.005\n";
        let c = RunConfig::from_toml_str(text, "x.toml", Some(&run)).expect("loads");
        let file = PlantConfig::from_toml_str(DEFAULT_PLANT_TOML, "default").expect("default");
        assert_eq!(
            c.plant.dynamics.model,
            hitchbench_plant::config::DynamicsModel::RigidBody
        );
        assert_eq!(c.plant.dynamics.max_substep_s, 0.005);
        // Everything else is the file's, the rest of [dynamics] included.
        assert_eq!(c.plant.tractor, file.tractor);
        assert_eq!(
            c.plant.dynamics.tractor_pitch_inertia_kg_m2,
            file.dynamics.tractor_pitch_inertia_kg_m2
        );
        assert!(c.plant_source.label.contains("with the overrides of"));
        // A misspelt override is refused, naming it.
        let bad = "[plant]\nfile = \"../default.toml\"\n[plant.dynamics]\nmodle = \"static\"\n";
        let e = RunConfig::from_toml_str(bad, "x.toml", Some(&run)).unwrap_err();
        assert!(e.to_string().contains("modle"), "{e}");
    }

    #[test]
    fn empty_text_gives_the_embedded_default() {
        let c = RunConfig::embedded_default().expect("default");
        assert_eq!(c.run, RunSettings::default());
        assert!(c.ecu.is_some());
        assert_eq!(c.field.length_m(), DEFAULT_FIELD_LENGTH_M);
        assert!(c.codec.message("HitchPtoCommands").is_some());
    }

    #[test]
    fn unknown_key_is_refused_with_line_and_key() {
        let text = "[run]\nstep_s = 0.01\nspeed = 3.0\n";
        let e = RunConfig::from_toml_str(text, "r.toml", None)
            .unwrap_err()
            .to_string();
        assert!(e.contains("r.toml:3:1"), "{e}");
        assert!(e.contains("speed"), "{e}");
    }

    #[test]
    fn out_of_range_value_names_file_line_key_and_range() {
        let text = "[run]\n\nstep_s = 0.5\n";
        let e = RunConfig::from_toml_str(text, "r.toml", None)
            .unwrap_err()
            .to_string();
        assert!(e.contains("r.toml:3:10"), "{e}");
        assert!(
            e.contains("run.step_s") && e.contains("0.0005 ..= 0.1"),
            "{e}"
        );
    }

    #[test]
    fn unknown_section_is_refused() {
        let e = RunConfig::from_toml_str("[tractor]\nmass_kg = 1.0\n", "r.toml", None)
            .unwrap_err()
            .to_string();
        assert!(e.contains("r.toml:1:") && e.contains("tractor"), "{e}");
    }

    #[test]
    fn embedded_ecu_keys_are_checked_by_the_ecu_parser() {
        let e = RunConfig::from_toml_str("[ecu]\nlift_rate_per_s = 99.0\n", "r.toml", None)
            .unwrap_err()
            .to_string();
        assert!(e.contains("lift_rate_per_s"), "{e}");
        let c = RunConfig::from_toml_str("[ecu]\nemulated = false\n", "r.toml", None).unwrap();
        assert!(c.ecu.is_none());
    }

    #[test]
    fn files_resolve_relative_to_the_run_file() {
        let root =
            Path::new(env!("CARGO_MANIFEST_DIR")).join("../../bench-configs/runs/default.toml");
        let c = RunConfig::from_file(&root).expect("bench-configs/runs/default.toml loads");
        assert_eq!(c.name, "default");
        assert!(c.field_source.label.ends_with("uniform-loam.toml"));
        assert!(!c.resolved_toml().is_empty());
    }
}
