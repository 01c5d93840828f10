//! The virtual field test battery: a list of fields, each with its distance, speed, target
//! depth and operator settings, run in lockstep against one ECU preset and scored
//! ([`crate::scores`]).
//!
//! * [`Battery::from_file`] reads `bench-configs/battery.toml` (format in that file; unknown keys
//!   refused, errors name file, line and key).
//! * A battery run is a list of [`Job`]s: every field for every point of an optional parameter
//!   [`Grid`] (job index = `point * fields + field`). [`Shard`] `I/N` selects the jobs whose
//!   index is `I` modulo `N`: a deterministic slice, so `N` machines (a Kubernetes Indexed Job,
//!   a Slurm array) together run every job exactly once.
//! * [`run_jobs`] runs jobs on `jobs` threads, each an ordinary lockstep run on the in-memory
//!   bus ([`crate::run::run`]), recorded to one MCAP per job or unrecorded.
//! * [`BatteryResults`] is what a (sliced) battery run writes as JSON; [`merge`] combines the
//!   slices into the result of the whole run (totals recomputed from the per-job results, so a
//!   merged run equals the unsharded one).

use crate::config::{ConfigError, Overrides, RunConfig, locate};
use crate::run::{ClockMode, RunOptions, ServiceError, run};
use crate::scores::{ScoreSettings, ScoreWeights, Scores, Violation};
use hitchbench_ecu::config::{ConfigError as EcuConfigError, OperatorToml};
use hitchbench_ecu::{EcuConfig, EcuParams};
use hitchbench_plant::driveline::{Drive, Transmission};
use hitchbench_plant::field::Parameter;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use toml::Spanned;

/// A battery that could not be loaded or run.
#[derive(Debug, thiserror::Error)]
pub enum BatteryError {
    /// A file could not be read or a folder not created.
    #[error("cannot {action} {path}: {source}")]
    Io {
        /// The file or folder.
        path: PathBuf,
        /// `"read"`, `"create the recordings folder"`.
        action: &'static str,
        /// OS error.
        source: std::io::Error,
    },
    /// Syntax, schema or value error in the battery file.
    #[error("{at}: {message}")]
    Invalid {
        /// `file:line:column`.
        at: String,
        /// What was expected.
        message: String,
    },
    /// A field's run configuration is invalid.
    #[error("field `{field}`: {source}")]
    Config {
        /// The field.
        field: String,
        /// Why.
        source: Box<ConfigError>,
    },
    /// The ECU preset or a field's operator settings are invalid.
    #[error("{context}: {source}")]
    Ecu {
        /// Which preset or field.
        context: String,
        /// Why.
        source: Box<EcuConfigError>,
    },
    /// A parameter name or value is invalid.
    #[error("{0}")]
    Params(String),
    /// A run failed.
    #[error("field `{field}` (job {job}): {source}")]
    Run {
        /// The field.
        field: String,
        /// The job index.
        job: usize,
        /// Why.
        source: Box<ServiceError>,
    },
    /// Results that do not belong together or leave jobs out.
    #[error("merging results: {0}")]
    Merge(String),
}

/// One field of the battery.
#[derive(Debug, Clone)]
pub struct BatteryField {
    /// Name (unique in the battery).
    pub name: String,
    /// What the field tests.
    pub tests: String,
    /// The field file.
    pub field_path: PathBuf,
    /// The run configuration with this field's field, distance, speed and target depth (the
    /// ECU is set per job).
    pub cfg: RunConfig,
    operator: Option<OperatorToml>,
}

/// The battery as loaded.
#[derive(Debug, Clone)]
pub struct Battery {
    /// Name.
    pub name: String,
    /// The battery file.
    pub path: PathBuf,
    /// The ECU preset under test (its operator settings are the base of each field's).
    pub ecu: EcuConfig,
    /// Where the preset came from.
    pub ecu_label: String,
    /// The judge's settings common to all fields (target depth and width are per field).
    pub scores: ScoreSettings,
    /// Cost weights.
    pub weights: ScoreWeights,
    /// Added per hard violation to the objective `hitchbench tune` minimises.
    pub violation_penalty: f64,
    /// Whether the recordings hold `/can/decoded/*` (`[battery] record_decoded`, default
    /// false: with the emulated ECU on the in-memory bus every decoded signal is also in
    /// `/plant/state` or `/ecu/state`, and the decoded channels cost ~20 % of a battery's CPU).
    pub record_decoded: bool,
    /// The fields, in file order.
    pub fields: Vec<BatteryField>,
    text: Arc<String>,
    field_hashes: Vec<(String, String)>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawBattery {
    battery: RawHeader,
    #[serde(default)]
    scores: Option<RawScores>,
    #[serde(default)]
    tune: Option<RawTune>,
    #[serde(default)]
    field: Vec<RawField>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawHeader {
    name: Option<String>,
    run: Option<Spanned<String>>,
    ecu: Option<Spanned<String>>,
    record_decoded: Option<bool>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawScores {
    settle_s: Option<Spanned<f64>>,
    slip_limit: Option<Spanned<f64>>,
    depth_band: Option<Spanned<f64>>,
    depth_outside_band_max_s: Option<Spanned<f64>>,
    traction_limited_max_s: Option<Spanned<f64>>,
    #[serde(default)]
    weights: Option<Spanned<ScoreWeights>>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawTune {
    violation_penalty: Option<Spanned<f64>>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawField {
    name: Spanned<String>,
    file: Spanned<String>,
    tests: String,
    distance_m: Option<Spanned<f64>>,
    wheel_speed_mps: Option<Spanned<f64>>,
    target_depth_m: Option<Spanned<f64>>,
    /// `"engine"` or `"prescribed_wheel_speed"` (default: the base run's plant).
    drive: Option<Spanned<String>>,
    /// Engine drive: `"powershift"` or `"cvt"` (default: the base run's plant).
    transmission: Option<Spanned<String>>,
    /// Engine drive: the gear (1-based) and the hand throttle (no-load speed) [rpm].
    gear: Option<Spanned<f64>>,
    engine_speed_setpoint_rpm: Option<Spanned<f64>>,
    operator: Option<OperatorToml>,
}

impl Battery {
    /// Reads and checks a battery file; relative paths resolve against its folder.
    pub fn from_file(path: &Path) -> Result<Battery, BatteryError> {
        let text = hitchbench_files::read_to_string(path).map_err(|source| BatteryError::Io {
            path: path.to_path_buf(),
            action: "read",
            source,
        })?;
        Self::from_toml_str(&text, path)
    }

    /// Parses battery text as if read from `path`.
    pub fn from_toml_str(text: &str, path: &Path) -> Result<Battery, BatteryError> {
        let origin = path.display().to_string();
        let at = |span: Option<std::ops::Range<usize>>| locate(text, &origin, span);
        let invalid = |span, message: String| BatteryError::Invalid {
            at: at(span),
            message,
        };
        let raw: RawBattery = toml::from_str(text).map_err(|e| BatteryError::Invalid {
            at: at(e.span()),
            message: e.message().trim_end().to_string(),
        })?;
        let dir = path.parent().map(Path::to_path_buf).unwrap_or_default();
        let base = match &raw.battery.run {
            Some(run) => {
                let p = dir.join(run.get_ref());
                RunConfig::from_file(&p).map_err(|e| {
                    invalid(
                        Some(run.span()),
                        format!("battery.run = {}: {e}", p.display()),
                    )
                })?
            }
            None => RunConfig::embedded_default().map_err(|e| BatteryError::Config {
                field: "(base run)".into(),
                source: Box::new(e),
            })?,
        };
        let (ecu, ecu_label) = match &raw.battery.ecu {
            Some(e) => {
                let p = dir.join(e.get_ref());
                let cfg = EcuConfig::from_file(&p).map_err(|source| BatteryError::Ecu {
                    context: format!("{} (battery.ecu)", at(Some(e.span()))),
                    source: Box::new(source),
                })?;
                (cfg, p.display().to_string())
            }
            None => (base.ecu_config, "the base run's ECU".to_string()),
        };

        let d = ScoreSettings::default();
        let mut scores = d;
        let mut weights = ScoreWeights::default();
        let range = |v: &Spanned<f64>, key: &str, lo: f64, hi: f64| {
            let x = *v.get_ref();
            if x.is_finite() && x >= lo && x <= hi {
                Ok(x)
            } else {
                Err(invalid(
                    Some(v.span()),
                    format!(
                        "`{key}` = {} is out of range: expected {lo} ..= {hi}",
                        hitchbench_files::ShortF64(x)
                    ),
                ))
            }
        };
        if let Some(s) = &raw.scores {
            let set = |v: &Option<Spanned<f64>>, key, lo, hi, dst: &mut f64| {
                if let Some(v) = v {
                    *dst = range(v, key, lo, hi)?;
                }
                Ok::<(), BatteryError>(())
            };
            set(
                &s.settle_s,
                "scores.settle_s",
                0.0,
                600.0,
                &mut scores.settle_s,
            )?;
            set(
                &s.slip_limit,
                "scores.slip_limit",
                0.0,
                1.0,
                &mut scores.slip_limit,
            )?;
            set(
                &s.depth_band,
                "scores.depth_band",
                0.001,
                1.0,
                &mut scores.depth_band,
            )?;
            set(
                &s.depth_outside_band_max_s,
                "scores.depth_outside_band_max_s",
                0.0,
                1e6,
                &mut scores.depth_outside_band_max_s,
            )?;
            set(
                &s.traction_limited_max_s,
                "scores.traction_limited_max_s",
                0.0,
                1e6,
                &mut scores.traction_limited_max_s,
            )?;
            if let Some(w) = &s.weights {
                weights = *w.get_ref();
                weights
                    .validate()
                    .map_err(|m| invalid(Some(w.span()), format!("scores.{m}")))?;
            }
        }
        let violation_penalty = match raw.tune.as_ref().and_then(|t| t.violation_penalty.as_ref()) {
            Some(v) => range(v, "tune.violation_penalty", 0.0, 1e9)?,
            None => 10.0,
        };

        if raw.field.is_empty() {
            return Err(invalid(
                None,
                "no [[field]]: a battery needs at least one field".into(),
            ));
        }
        let mut fields: Vec<BatteryField> = Vec::new();
        let mut field_hashes = Vec::new();
        for f in &raw.field {
            let name = f.name.get_ref().clone();
            if name.is_empty()
                || !name
                    .chars()
                    .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_')
            {
                return Err(invalid(
                    Some(f.name.span()),
                    format!("field name `{name}`: expected letters, digits, `-` or `_`"),
                ));
            }
            if fields.iter().any(|g| g.name == name) {
                return Err(invalid(
                    Some(f.name.span()),
                    format!("field name `{name}` is used twice"),
                ));
            }
            let field_path = dir.join(f.file.get_ref());
            let mut cfg = base.clone();
            cfg.apply(&Overrides {
                field: Some(field_path.clone()),
                distance_m: None,
                duration_s: None,
                no_ecu: false,
            })
            .map_err(|e| {
                invalid(
                    Some(f.file.span()),
                    format!("field `{name}` file {}: {e}", field_path.display()),
                )
            })?;
            if let Some(v) = &f.distance_m {
                cfg.run.distance_m = Some(range(v, "distance_m", 0.1, 100_000.0)?);
            }
            if let Some(d) = &f.drive {
                cfg.plant.driveline.drive = match d.get_ref().as_str() {
                    "engine" => Drive::Engine,
                    "prescribed_wheel_speed" => Drive::PrescribedWheelSpeed,
                    other => {
                        return Err(invalid(
                            Some(d.span()),
                            format!(
                                "field `{name}`: `drive` = \"{other}\": expected \"engine\" or \"prescribed_wheel_speed\""
                            ),
                        ));
                    }
                };
            }
            let engine = cfg.plant.driveline.drive == Drive::Engine;
            if let Some(t) = &f.transmission {
                if !engine {
                    return Err(invalid(
                        Some(t.span()),
                        format!(
                            "field `{name}`: `transmission` is an engine input: it needs drive = \"engine\" \
                             (this field's wheel speed is prescribed)"
                        ),
                    ));
                }
                cfg.plant.driveline.transmission = match t.get_ref().as_str() {
                    "powershift" => Transmission::Powershift,
                    "cvt" => Transmission::Cvt,
                    other => {
                        return Err(invalid(
                            Some(t.span()),
                            format!(
                                "field `{name}`: `transmission` = \"{other}\": expected \"powershift\" or \"cvt\""
                            ),
                        ));
                    }
                };
            }
            let cvt = cfg.plant.driveline.cvt_in_use();
            if let Some(v) = &f.wheel_speed_mps {
                if engine && !cvt {
                    return Err(invalid(
                        Some(v.span()),
                        format!(
                            "field `{name}`: `wheel_speed_mps` is no input with drive = \"engine\" \
                             (the engine's governed speed and the gear set it): remove it, or set \
                             `gear` / `engine_speed_setpoint_rpm`"
                        ),
                    ));
                }
                cfg.run.wheel_speed_mps = range(v, "wheel_speed_mps", 0.0, 15.0)?;
                if cvt {
                    // The CVT's set speed (the plant re-validates it below or at build).
                    cfg.plant.driveline.cvt.target_wheel_speed_mps = cfg.run.wheel_speed_mps;
                }
            }
            for (key, v) in [
                ("gear", &f.gear),
                ("engine_speed_setpoint_rpm", &f.engine_speed_setpoint_rpm),
            ] {
                if let (Some(v), false) = (v, engine) {
                    return Err(invalid(
                        Some(v.span()),
                        format!(
                            "field `{name}`: `{key}` is an engine input: it needs drive = \"engine\" \
                             (this field's wheel speed is prescribed)"
                        ),
                    ));
                }
            }
            if let Some(v) = &f.gear {
                let g = range(v, "gear", 1.0, 64.0)?;
                if g.fract() != 0.0 {
                    return Err(invalid(
                        Some(v.span()),
                        format!("field `{name}`: `gear` = {g}: expected a whole number (1-based)"),
                    ));
                }
                if cvt {
                    return Err(invalid(
                        Some(v.span()),
                        format!(
                            "field `{name}`: `gear` is a powershift input: this field's transmission \
                             is the CVT (set transmission = \"powershift\", or the CVT's set speed \
                             with `wheel_speed_mps`)"
                        ),
                    ));
                }
                cfg.plant.driveline.gear = g as usize;
            }
            if let Some(v) = &f.engine_speed_setpoint_rpm {
                cfg.plant.driveline.engine_speed_setpoint_rpm =
                    range(v, "engine_speed_setpoint_rpm", 100.0, 10_000.0)?;
            }
            if f.drive.is_some()
                || f.transmission.is_some()
                || f.gear.is_some()
                || f.engine_speed_setpoint_rpm.is_some()
                || (cvt && f.wheel_speed_mps.is_some())
            {
                // The plant was validated as read; check the driveline with this field's inputs
                // (a gear beyond the gear table, a throttle below the stall speed).
                let span = [
                    f.gear.as_ref().map(|v| v.span()),
                    f.engine_speed_setpoint_rpm.as_ref().map(|v| v.span()),
                    f.wheel_speed_mps.as_ref().map(|v| v.span()),
                    f.transmission.as_ref().map(|v| v.span()),
                    f.drive.as_ref().map(|v| v.span()),
                ]
                .into_iter()
                .flatten()
                .next();
                cfg.plant
                    .validate()
                    .map_err(|e| invalid(span, format!("field `{name}`: {e}")))?;
            }
            if let Some(v) = &f.target_depth_m {
                cfg.run.target_depth_m = range(v, "target_depth_m", 0.01, 0.6)?;
            }
            // Every job ends: a simulated-time limit of 3 x the distance at the wheel speed (at
            // least 0.1 m/s; with the engine its no-load speed in the gear) plus 60 s, on top of
            // the stall detection (issue 12, class 7).
            let distance_m = cfg.run.distance_m.unwrap_or_else(|| cfg.field.length_m());
            cfg.run.time_limit_s =
                Some(3.0 * distance_m / nominal_wheel_speed_mps(&cfg).max(0.1) + 60.0);
            cfg.name = format!(
                "{}-{name}",
                raw.battery.name.as_deref().unwrap_or("battery")
            );
            let field = BatteryField {
                name: name.clone(),
                tests: f.tests.clone(),
                field_path,
                cfg,
                operator: f.operator.clone(),
            };
            // Operator settings checked now against the preset (they are applied per job).
            field
                .ecu_config(&ecu, text, &origin)
                .map_err(|source| BatteryError::Ecu {
                    context: format!("{} (field `{name}` operator)", at(Some(f.name.span()))),
                    source: Box::new(source),
                })?;
            field_hashes.push((name, hex(&Sha256::digest(&field.cfg.field_source.bytes))));
            fields.push(field);
        }
        Ok(Battery {
            name: raw.battery.name.unwrap_or_else(|| "battery".into()),
            path: path.to_path_buf(),
            ecu,
            ecu_label,
            scores,
            weights,
            violation_penalty,
            record_decoded: raw.battery.record_decoded.unwrap_or(false),
            fields,
            text: Arc::new(text.to_string()),
            field_hashes,
        })
    }

    /// Replaces the ECU preset under test (`--ecu-config`); each field's operator settings
    /// are applied on top of the new preset's.
    pub fn set_ecu_preset(&mut self, ecu: EcuConfig, label: String) -> Result<(), BatteryError> {
        for f in &self.fields {
            f.ecu_config(&ecu, &self.text, &self.path.display().to_string())
                .map_err(|source| BatteryError::Ecu {
                    context: format!("{label} with field `{}`", f.name),
                    source: Box::new(source),
                })?;
        }
        self.ecu = ecu;
        self.ecu_label = label;
        Ok(())
    }

    /// The index of the field `name`, or an error listing the names.
    pub fn field_index(&self, name: &str) -> Result<usize, BatteryError> {
        self.fields
            .iter()
            .position(|f| f.name == name)
            .ok_or_else(|| {
                BatteryError::Params(format!(
                    "no field `{name}` in battery {} (fields: {})",
                    self.path.display(),
                    self.field_names().join(", ")
                ))
            })
    }

    /// Field names in order.
    pub fn field_names(&self) -> Vec<String> {
        self.fields.iter().map(|f| f.name.clone()).collect()
    }

    /// The run configuration of field `i` with ECU parameters `params`.
    pub fn run_config(&self, i: usize, params: &EcuParams) -> Result<RunConfig, BatteryError> {
        let f = self
            .fields
            .get(i)
            .ok_or_else(|| BatteryError::Params(format!("no field number {i}")))?;
        let preset = EcuConfig {
            params: *params,
            operator: self.ecu.operator,
        };
        params
            .validate()
            .map_err(|e| BatteryError::Params(format!("field `{}`: {e}", f.name)))?;
        let ecu = f
            .ecu_config(&preset, &self.text, &self.path.display().to_string())
            .map_err(|source| BatteryError::Ecu {
                context: format!("field `{}`", f.name),
                source: Box::new(source),
            })?;
        let mut cfg = f.cfg.clone();
        cfg.ecu = Some(ecu);
        cfg.ecu_config = ecu;
        Ok(cfg)
    }

    /// Every file read to load the battery (the battery file, the field files, the base run's
    /// files): the inputs an output must not replace.
    pub fn input_files(&self) -> Vec<PathBuf> {
        let mut v = vec![self.path.clone()];
        for f in &self.fields {
            v.push(f.field_path.clone());
            v.extend(f.cfg.input_files.iter().cloned());
        }
        v.sort();
        v.dedup();
        v
    }

    /// The recording of `job` in `dir`: `<dir>/<job index, 4 digits>-<field>.mcap`.
    pub fn recording_path(&self, dir: &Path, job: &Job) -> PathBuf {
        let field = self
            .fields
            .get(job.field)
            .map_or("field", |f| f.name.as_str());
        dir.join(format!("{:04}-{field}.mcap", job.index))
    }

    /// A relative estimate of what field `i`'s run costs, for the order jobs are handed out in:
    /// its plant steps (distance over wheel speed and step; the field's length without a
    /// distance), times [`SURFACE_WORK_FACTOR`] when the surface height varies along the
    /// field.
    pub fn work_estimate(&self, i: usize) -> f64 {
        let Some(f) = self.fields.get(i) else {
            return 0.0;
        };
        let run = &f.cfg.run;
        let distance_m = run.distance_m.unwrap_or_else(|| f.cfg.field.length_m());
        let steps = distance_m / (nominal_wheel_speed_mps(&f.cfg).max(0.1) * run.step_s);
        if f.cfg.field.may_vary(Parameter::SurfaceHeightM) {
            steps * SURFACE_WORK_FACTOR
        } else {
            steps
        }
    }

    /// The judge's settings for field `i` (its target depth, the plough's working width).
    pub fn score_settings(&self, i: usize) -> ScoreSettings {
        let mut s = self.scores;
        if let Some(f) = self.fields.get(i) {
            s.target_depth_m = f.cfg.run.target_depth_m;
            s.working_width_m =
                f.cfg.plant.plough.body_count as f64 * f.cfg.plant.plough.furrow_width_m;
            let run = crate::run::default_score_settings(&f.cfg);
            s.engine_reference_speed_rad_s = run.engine_reference_speed_rad_s;
            s.planned_distance_m = run.planned_distance_m;
        }
        s
    }

    /// SHA-256 over what decides the results: the battery text, every field file, every
    /// field's resolved run configuration and the ECU preset. Slices of one battery run carry
    /// the same hash; [`merge`] refuses to mix others.
    pub fn hash(&self) -> String {
        let mut h = Sha256::new();
        h.update(self.text.as_bytes());
        for (name, fh) in &self.field_hashes {
            h.update(name.as_bytes());
            h.update(fh.as_bytes());
        }
        for f in &self.fields {
            h.update(f.cfg.resolved_toml().as_bytes());
        }
        h.update(self.ecu.to_toml_string().as_bytes());
        hex(&h.finalize())
    }
}

impl BatteryField {
    fn ecu_config(
        &self,
        preset: &EcuConfig,
        text: &str,
        origin: &str,
    ) -> Result<EcuConfig, EcuConfigError> {
        let mut e = *preset;
        // Without a table this still checks the slip limit against these parameters.
        let none = OperatorToml::default();
        e.apply_operator(self.operator.as_ref().unwrap_or(&none), text, origin, None)?;
        Ok(e)
    }
}

/// The wheel speed a run is expected at [m/s]: the prescribed one, with `drive = "engine"`
/// and a CVT its set speed, with a powershift the no-load engine speed over the gear's ratio
/// times the rear tyres' rolling radius (an upper bound: the governor droops under load).
pub fn nominal_wheel_speed_mps(cfg: &RunConfig) -> f64 {
    let d = &cfg.plant.driveline;
    if d.drive != Drive::Engine {
        return cfg.run.wheel_speed_mps;
    }
    if d.cvt_in_use() {
        return d.cvt.target_wheel_speed_mps;
    }
    let r = cfg.plant.tractor.rear_axle.effective_rolling_radius_m();
    d.engine_speed_setpoint_rpm * hitchbench_plant::driveline::RAD_S_PER_RPM / d.ratio() * r
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// One axis of a parameter grid: `NAME=LO..HI:N` (N evenly spaced values, ends included).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GridAxis {
    /// ECU parameter name.
    pub name: String,
    /// The values.
    pub values: Vec<f64>,
}

/// A parameter grid: the cartesian product of its axes (the last axis varies fastest). An
/// empty grid has one point: the preset itself.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Grid {
    /// The axes.
    pub axes: Vec<GridAxis>,
}

impl Grid {
    /// Parses `NAME=LO..HI:N,NAME=LO..HI:N` (names checked against [`EcuParams::tunable`]).
    pub fn parse(spec: &str) -> Result<Grid, BatteryError> {
        let mut axes = Vec::new();
        for part in spec.split(',').map(str::trim).filter(|p| !p.is_empty()) {
            let (range, n) = part.rsplit_once(':').ok_or_else(|| {
                BatteryError::Params(format!(
                    "grid axis `{part}`: expected NAME=LO..HI:N (N values from LO to HI)"
                ))
            })?;
            let b = crate::tune::ParamBound::parse(range)?;
            let n: usize = n.trim().parse().ok().filter(|n| *n >= 1).ok_or_else(|| {
                BatteryError::Params(format!(
                    "grid axis `{part}`: N = `{n}` is not a whole number >= 1"
                ))
            })?;
            if n > 1000 {
                return Err(BatteryError::Params(format!(
                    "grid axis `{part}`: at most 1000 values per axis"
                )));
            }
            let values = (0..n)
                .map(|k| {
                    if n == 1 {
                        b.lo
                    } else {
                        b.lo + (b.hi - b.lo) * k as f64 / (n - 1) as f64
                    }
                })
                .collect();
            if axes.iter().any(|a: &GridAxis| a.name == b.name) {
                return Err(BatteryError::Params(format!(
                    "grid: parameter `{}` given twice",
                    b.name
                )));
            }
            axes.push(GridAxis {
                name: b.name.to_string(),
                values,
            });
        }
        Ok(Grid { axes })
    }

    /// Number of points.
    pub fn len(&self) -> usize {
        self.axes.iter().map(|a| a.values.len()).product()
    }

    /// Whether the grid has no axes (one point).
    pub fn is_empty(&self) -> bool {
        self.axes.is_empty()
    }

    /// The parameter values of point `p`.
    pub fn point(&self, mut p: usize) -> BTreeMap<String, f64> {
        let mut m = BTreeMap::new();
        for a in self.axes.iter().rev() {
            let n = a.values.len().max(1);
            m.insert(a.name.clone(), a.values.get(p % n).copied().unwrap_or(0.0));
            p /= n;
        }
        m
    }
}

/// `I/N`: the jobs whose index is `I` modulo `N`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Shard {
    /// This slice, 0-based.
    pub index: usize,
    /// Number of slices.
    pub count: usize,
}

impl Default for Shard {
    fn default() -> Self {
        Shard { index: 0, count: 1 }
    }
}

impl Shard {
    /// Parses `I/N` (0 <= I < N).
    pub fn parse(s: &str) -> Result<Shard, BatteryError> {
        let bad = || {
            BatteryError::Params(format!(
                "--shard `{s}`: expected I/N with 0 <= I < N (e.g. 0/4; in a Kubernetes \
                 Indexed Job `$(JOB_COMPLETION_INDEX)/N`, in a Slurm array \
                 `$SLURM_ARRAY_TASK_ID/$SLURM_ARRAY_TASK_COUNT`)"
            ))
        };
        let (i, n) = s.split_once('/').ok_or_else(bad)?;
        let index: usize = i.trim().parse().map_err(|_| bad())?;
        let count: usize = n.trim().parse().map_err(|_| bad())?;
        if count == 0 || index >= count {
            return Err(bad());
        }
        Ok(Shard { index, count })
    }

    /// Whether job `j` belongs to this slice.
    pub fn selects(&self, j: usize) -> bool {
        j % self.count == self.index
    }
}

/// How much more a plant step costs on a field whose surface height varies than on a flat one:
/// every step then solves a new pose (Newton iterations) where a flat field's pose settles.
/// Measured with `cargo run --release -p hitchbench-plant --example km_bench [-- --undulating]`:
/// ~1 us per step flat, ~9.5 us undulating; the run loop, ECU and recording add about the same
/// per step to both, so a whole run costs 2-5 times as much.
pub const SURFACE_WORK_FACTOR: f64 = 3.0;

/// One run of the battery: field `field` at grid point `point`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Job {
    /// Index in the whole run (`point * fields + field`).
    pub index: usize,
    /// Field index.
    pub field: usize,
    /// Grid point.
    pub point: usize,
}

/// Every job of `fields` fields at `points` grid points, in index order.
pub fn all_jobs(fields: usize, points: usize) -> Vec<Job> {
    (0..points.max(1))
        .flat_map(|p| {
            (0..fields).map(move |f| Job {
                index: p * fields + f,
                field: f,
                point: p,
            })
        })
        .collect()
}

/// The result of one job.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct JobResult {
    /// Job index.
    pub job: usize,
    /// Grid point.
    pub point: usize,
    /// Field name.
    pub field: String,
    /// The ECU parameters this job set on top of the preset (grid or tuning point).
    pub params: BTreeMap<String, f64>,
    /// Scores.
    pub scores: Scores,
    /// Weighted cost.
    pub cost: f64,
    /// Hard violations.
    pub violations: Vec<Violation>,
    /// Why the run ended.
    pub end_reason: String,
    /// Distance travelled [m].
    pub distance_m: f64,
    /// Simulated time [s].
    pub sim_time_s: f64,
    /// Wall time of the run [s] (not part of the comparison of results).
    pub wall_time_s: f64,
    /// The recording ("" when unrecorded).
    pub recording: String,
}

/// How to run jobs.
#[derive(Clone)]
pub struct JobOptions {
    /// Threads.
    pub jobs: usize,
    /// One MCAP per job in this folder (`<job>-<field>.mcap`); `None` = unrecorded.
    pub out_dir: Option<PathBuf>,
    /// Replace existing recordings in `out_dir` (`--force`); `false` refuses them.
    pub overwrite: bool,
    /// hitchbench version (recording metadata).
    pub version: String,
    /// Git revision (recording metadata).
    pub git_revision: String,
    /// Set to stop: running jobs finish their step and end (their results are kept, marked by
    /// their end reason); jobs not started are skipped.
    pub stop: Arc<AtomicBool>,
    /// Called after each job with (jobs done, jobs to do).
    pub progress: Option<Arc<dyn Fn(usize, usize) + Send + Sync>>,
}

impl Default for JobOptions {
    fn default() -> Self {
        JobOptions {
            jobs: 1,
            out_dir: None,
            overwrite: false,
            version: String::new(),
            git_revision: String::new(),
            stop: Arc::new(AtomicBool::new(false)),
            progress: None,
        }
    }
}

/// Runs `jobs` of `battery`, point `p`'s ECU parameters being `points(p)` on top of the
/// preset. Results come back in job order; the first failure is returned as the error.
pub fn run_jobs(
    battery: &Battery,
    jobs: &[Job],
    points: &(dyn Fn(usize) -> BTreeMap<String, f64> + Sync),
    opts: &JobOptions,
) -> Result<Vec<JobResult>, BatteryError> {
    if let Some(d) = &opts.out_dir {
        std::fs::create_dir_all(d).map_err(|source| BatteryError::Io {
            path: d.clone(),
            action: "create the recordings folder",
            source,
        })?;
    }
    // Longest first (stable, so equal estimates keep job order): a long run started last
    // would leave the other threads idle at the end. Results stay in job order.
    let per_field: Vec<f64> = (0..battery.fields.len())
        .map(|i| battery.work_estimate(i))
        .collect();
    let estimate = |j: &Job| per_field.get(j.field).copied().unwrap_or(0.0);
    let mut order: Vec<usize> = (0..jobs.len()).collect();
    order.sort_by(|&a, &b| {
        let w = |k: usize| jobs.get(k).map_or(0.0, estimate);
        w(b).total_cmp(&w(a))
    });
    let next = AtomicUsize::new(0);
    let done = AtomicUsize::new(0);
    let results: Mutex<Vec<Option<Result<JobResult, BatteryError>>>> =
        Mutex::new((0..jobs.len()).map(|_| None).collect());
    let threads = opts.jobs.clamp(1, jobs.len().max(1));
    // Jobs on every core: each records on its own thread (no writer thread competing for them).
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let inline = threads >= cores;
    std::thread::scope(|s| {
        for _ in 0..threads {
            s.spawn(|| {
                while let Some(&k) = order.get(next.fetch_add(1, Ordering::Relaxed)) {
                    let Some(job) = jobs.get(k) else { break };
                    if opts.stop.load(Ordering::Relaxed) {
                        break;
                    }
                    let r = run_job(battery, job, &points(job.point), opts, inline);
                    let failed = r.is_err();
                    if let Ok(mut v) = results.lock()
                        && let Some(slot) = v.get_mut(k)
                    {
                        *slot = Some(r);
                    }
                    let n = done.fetch_add(1, Ordering::Relaxed) + 1;
                    if let Some(p) = &opts.progress {
                        p(n, jobs.len());
                    }
                    if failed {
                        // Stop handing out jobs: the run has failed.
                        next.store(jobs.len(), Ordering::Relaxed);
                    }
                }
            });
        }
    });
    let results = results
        .into_inner()
        .map_err(|_| BatteryError::Params("a battery worker panicked".into()))?;
    let mut out = Vec::with_capacity(jobs.len());
    for r in results.into_iter().flatten() {
        out.push(r?);
    }
    Ok(out)
}

fn run_job(
    battery: &Battery,
    job: &Job,
    params: &BTreeMap<String, f64>,
    opts: &JobOptions,
    inline: bool,
) -> Result<JobResult, BatteryError> {
    let field = battery
        .fields
        .get(job.field)
        .ok_or_else(|| BatteryError::Params(format!("no field number {}", job.field)))?;
    let mut p = battery.ecu.params;
    for (name, v) in params {
        p.set_by_name(name, *v)
            .map_err(|e| BatteryError::Params(format!("{name} = {v}: {e}")))?;
    }
    let cfg = battery.run_config(job.field, &p)?;
    let settings = battery.score_settings(job.field);
    let out = opts
        .out_dir
        .as_ref()
        .map(|d| battery.recording_path(d, job));
    let ropts = RunOptions {
        clock: ClockMode::Lockstep,
        iface: None,
        allow_tx: false,
        out,
        overwrite: opts.overwrite,
        record_inline: inline,
        record_decoded: battery.record_decoded,
        scores: Some(settings),
        rt: Default::default(),
        version: opts.version.clone(),
        git_revision: opts.git_revision.clone(),
        stop: opts.stop.clone(),
        progress: None,
        hooks: Default::default(),
        ecu_process: None,
        live: None,
    };
    let report = run(&cfg, &ropts).map_err(|e| BatteryError::Run {
        field: field.name.clone(),
        job: job.index,
        source: Box::new(e),
    })?;
    let scores = report.scores;
    Ok(JobResult {
        job: job.index,
        point: job.point,
        field: field.name.clone(),
        params: params.clone(),
        cost: battery.weights.cost(&scores),
        violations: settings.violations(&scores),
        scores,
        end_reason: report.summary.end_reason,
        distance_m: report.summary.distance_m,
        sim_time_s: report.summary.sim_time_s,
        wall_time_s: report.summary.wall_time_s,
        recording: report.summary.recording,
    })
}

/// Totals of one grid point over its fields.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PointTotals {
    /// Grid point.
    pub point: usize,
    /// Its parameters.
    pub params: BTreeMap<String, f64>,
    /// Fields run.
    pub fields: usize,
    /// Sum of the fields' costs.
    pub cost: f64,
    /// Number of hard violations over the fields.
    pub violations: usize,
    /// Scores aggregated over the fields ([`aggregate`]).
    pub scores: Scores,
}

/// Scores of several runs as one: times, counts, distances and valve travel add up; maxima
/// take the largest; means, RMS and standard deviations are weighted by scored time (RMS as
/// the root of the weighted mean square; the standard deviation pools the runs' variances
/// and the spread of their means); energy per hectare is total energy over total area.
pub fn aggregate(runs: &[Scores], widths_m: &[f64]) -> Scores {
    let t: f64 = runs.iter().map(|s| s.scored_s).sum();
    let w = |f: &dyn Fn(&Scores) -> f64| {
        if t > 0.0 {
            runs.iter().map(|s| f(s) * s.scored_s).sum::<f64>() / t
        } else {
            0.0
        }
    };
    let draft_mean = w(&|s| s.draft_mean_n);
    let ride_s: f64 = runs.iter().map(|s| s.ride_scored_s).sum();
    let ride_rms = |f: &dyn Fn(&Scores) -> f64| {
        if ride_s > 0.0 {
            (runs
                .iter()
                .map(|s| f(s).powi(2) * s.ride_scored_s)
                .sum::<f64>()
                / ride_s)
                .sqrt()
        } else {
            0.0
        }
    };
    let energy: f64 = runs
        .iter()
        .zip(widths_m)
        .map(|(s, wd)| s.energy_per_ha_j * s.scored_distance_m * wd)
        .sum();
    let area: f64 = runs
        .iter()
        .zip(widths_m)
        .map(|(s, wd)| s.scored_distance_m * wd)
        .sum();
    Scores {
        scored_s: t,
        scored_distance_m: runs.iter().map(|s| s.scored_distance_m).sum(),
        depth_rms_error_m: w(&|s| s.depth_rms_error_m.powi(2)).sqrt(),
        depth_max_deviation_m: runs
            .iter()
            .map(|s| s.depth_max_deviation_m)
            .fold(0.0, f64::max),
        depth_outside_band_s: runs.iter().map(|s| s.depth_outside_band_s).sum(),
        depth_outside_band_longest_s: runs
            .iter()
            .map(|s| s.depth_outside_band_longest_s)
            .fold(0.0, f64::max),
        slip_mean: w(&|s| s.slip_mean),
        slip_max: runs.iter().map(|s| s.slip_max).fold(0.0, f64::max),
        slip_time_above_limit_s: runs.iter().map(|s| s.slip_time_above_limit_s).sum(),
        draft_mean_n: draft_mean,
        draft_std_n: w(&|s| s.draft_std_n.powi(2) + (s.draft_mean_n - draft_mean).powi(2))
            .max(0.0)
            .sqrt(),
        energy_per_ha_j: if area > 0.0 { energy / area } else { 0.0 },
        valve_activity: runs.iter().map(|s| s.valve_activity).sum(),
        traction_limited_s: runs.iter().map(|s| s.traction_limited_s).sum(),
        ecu_faults: runs.iter().map(|s| s.ecu_faults).sum(),
        ride_scored_s: ride_s,
        pitch_rate_rms_rad_s: ride_rms(&|s| s.pitch_rate_rms_rad_s),
        cab_acceleration_rms_mps2: ride_rms(&|s| s.cab_acceleration_rms_mps2),
        engine_droop_mean: {
            // Time-weighted over the runs that have an engine.
            let with: Vec<(f64, f64)> = runs
                .iter()
                .filter_map(|s| s.engine_droop_mean.map(|d| (d, s.scored_s)))
                .collect();
            let t: f64 = with.iter().map(|w| w.1).sum();
            match with.first() {
                None => None,
                Some(&(d, _)) if t <= 0.0 => Some(d),
                Some(_) => Some(with.iter().map(|(d, t)| d * t).sum::<f64>() / t),
            }
        },
        engine_droop_max: runs
            .iter()
            .filter_map(|s| s.engine_droop_max)
            .reduce(f64::max),
        engine_stalls: runs.iter().map(|s| s.engine_stalls).sum(),
        engine_stall_at_m: None,
        stall_distance_lost_m: runs.iter().map(|s| s.stall_distance_lost_m).sum(),
    }
}

/// What a (sliced) battery run writes, and what [`merge`] reads back.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BatteryResults {
    /// Battery name.
    pub battery: String,
    /// [`Battery::hash`].
    pub battery_hash: String,
    /// The fields, in order.
    pub fields: Vec<String>,
    /// Working width per field [m] (for the energy aggregate).
    pub working_widths_m: Vec<f64>,
    /// The parameter grid.
    pub grid: Grid,
    /// The slice this file holds (`0/1` after a merge).
    pub shard: Shard,
    /// Jobs in the whole run.
    pub jobs_total: usize,
    /// The results, in job order.
    pub results: Vec<JobResult>,
    /// Totals per grid point (complete runs only: empty for a slice).
    pub totals: Vec<PointTotals>,
}

impl BatteryResults {
    /// Results of `battery` for `grid`, slice `shard`, from `results`.
    pub fn new(battery: &Battery, grid: &Grid, shard: Shard, results: Vec<JobResult>) -> Self {
        let mut r = BatteryResults {
            battery: battery.name.clone(),
            battery_hash: battery.hash(),
            fields: battery.field_names(),
            working_widths_m: (0..battery.fields.len())
                .map(|i| battery.score_settings(i).working_width_m)
                .collect(),
            grid: grid.clone(),
            shard,
            jobs_total: battery.fields.len() * grid.len().max(1),
            results,
            totals: Vec::new(),
        };
        if r.results.len() == r.jobs_total {
            r.totals = r.compute_totals();
        }
        r
    }

    /// Totals per grid point.
    pub fn compute_totals(&self) -> Vec<PointTotals> {
        let mut by_point: BTreeMap<usize, Vec<&JobResult>> = BTreeMap::new();
        for r in &self.results {
            by_point.entry(r.point).or_default().push(r);
        }
        by_point
            .into_iter()
            .map(|(point, rs)| {
                let scores: Vec<Scores> = rs.iter().map(|r| r.scores).collect();
                let widths: Vec<f64> = rs
                    .iter()
                    .map(|r| {
                        self.fields
                            .iter()
                            .position(|f| *f == r.field)
                            .and_then(|i| self.working_widths_m.get(i).copied())
                            .unwrap_or(0.0)
                    })
                    .collect();
                PointTotals {
                    point,
                    params: rs.first().map(|r| r.params.clone()).unwrap_or_default(),
                    fields: rs.len(),
                    cost: rs.iter().map(|r| r.cost).sum(),
                    violations: rs.iter().map(|r| r.violations.len()).sum(),
                    scores: aggregate(&scores, &widths),
                }
            })
            .collect()
    }
}

/// Combines slices of one battery run: same battery (hash), grid and job count; every job
/// exactly once (a job present in two slices must carry the same result).
pub fn merge(parts: Vec<(String, BatteryResults)>) -> Result<BatteryResults, BatteryError> {
    let mut it = parts.into_iter();
    let (first_name, first) = it
        .next()
        .ok_or_else(|| BatteryError::Merge("no result files given".into()))?;
    let mut merged = first.clone();
    let mut by_job: BTreeMap<usize, (String, JobResult)> = BTreeMap::new();
    for r in first.results {
        by_job.insert(r.job, (first_name.clone(), r));
    }
    for (name, p) in it {
        if p.battery_hash != merged.battery_hash {
            return Err(BatteryError::Merge(format!(
                "{name} is from another battery or preset (hash {}…) than {first_name} ({}…)",
                p.battery_hash.get(..12).unwrap_or(""),
                merged.battery_hash.get(..12).unwrap_or("")
            )));
        }
        if p.grid != merged.grid || p.jobs_total != merged.jobs_total {
            return Err(BatteryError::Merge(format!(
                "{name} has another parameter grid or job count ({} jobs) than {first_name} ({} jobs)",
                p.jobs_total, merged.jobs_total
            )));
        }
        for r in p.results {
            if let Some((other, prev)) = by_job.get(&r.job) {
                let same = JobResult {
                    wall_time_s: prev.wall_time_s,
                    recording: prev.recording.clone(),
                    ..r.clone()
                };
                if same != *prev {
                    return Err(BatteryError::Merge(format!(
                        "job {} ({}) is in {other} and {name} with different results",
                        r.job, r.field
                    )));
                }
                continue;
            }
            by_job.insert(r.job, (name.clone(), r));
        }
    }
    let missing: Vec<usize> = (0..merged.jobs_total)
        .filter(|j| !by_job.contains_key(j))
        .collect();
    if !missing.is_empty() {
        let shown: Vec<String> = missing.iter().take(20).map(|j| j.to_string()).collect();
        return Err(BatteryError::Merge(format!(
            "{} of {} jobs missing (jobs {}{}): is a slice's file left out?",
            missing.len(),
            merged.jobs_total,
            shown.join(", "),
            if missing.len() > 20 { ", ..." } else { "" }
        )));
    }
    merged.results = by_job.into_values().map(|(_, r)| r).collect();
    merged.shard = Shard::default();
    merged.totals = merged.compute_totals();
    Ok(merged)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_work_estimate_counts_steps_and_weights_a_varying_surface() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../bench-configs/battery.toml");
        let b = Battery::from_file(&path).unwrap();
        let by_name = |name: &str| {
            let i = b.fields.iter().position(|f| f.name == name).unwrap();
            (i, b.work_estimate(i))
        };
        // 1000 m at 2.5 m/s in 10 ms steps: 40 000 steps.
        let (_, loam) = by_name("uniform-loam");
        assert!((loam - 40_000.0).abs() < 1e-6, "{loam}");
        // 1000 m at 2.2 m/s on the sine surface.
        let (und_i, und) = by_name("undulating");
        let steps = 1000.0 / (2.2 * 0.01);
        assert!((und - steps * SURFACE_WORK_FACTOR).abs() < 1e-6, "{und}");
        let longest = (0..b.fields.len())
            .max_by(|&x, &y| b.work_estimate(x).total_cmp(&b.work_estimate(y)))
            .unwrap();
        assert_eq!(longest, und_i);
        assert_eq!(b.work_estimate(b.fields.len()), 0.0);
    }

    /// A battery of one engine field, as if read from bench-configs/ (its paths resolve
    /// there), with `extra` lines in the field.
    fn engine_battery(extra: &str) -> (String, Result<Battery, BatteryError>) {
        let path =
            Path::new(env!("CARGO_MANIFEST_DIR")).join("../../bench-configs/test-engine.toml");
        let text = format!(
            "[battery]\nrun = \"runs/default.toml\"\n\n[[field]]\nname = \"heavy\"\n\
             file = \"battery/heavy-patch.toml\"\ntests = \"t\"\ndistance_m = 50.0\n{extra}\n"
        );
        let b = Battery::from_toml_str(&text, &path);
        (text, b)
    }

    /// The error of `extra`, which must name the file and the line of `key`'s first line.
    fn engine_error(extra: &str, key: &str) -> String {
        let (text, b) = engine_battery(extra);
        let e = b
            .err()
            .unwrap_or_else(|| panic!("{extra}: accepted"))
            .to_string();
        let line = text
            .lines()
            .position(|l| l.starts_with(key))
            .unwrap_or_else(|| panic!("no line {key}"))
            + 1;
        assert!(
            e.contains(&format!("test-engine.toml:{line}:")),
            "{extra}: error does not name line {line}: {e}"
        );
        e
    }

    #[test]
    fn with_a_cvt_an_engine_field_takes_the_wheel_speed_as_the_set_speed() {
        let dir = tempfile::tempdir().unwrap();
        let b = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../bench-configs");
        let run = dir.path().join("cvt-run.toml");
        std::fs::write(
            &run,
            format!(
                "[run]\nstep_s = 0.01\n[plant]\nfile = {:?}\n[plant.driveline]\ndrive = \"engine\"\n\
                 transmission = \"cvt\"\n[ecu]\nemulated = true\nfile = {:?}\n",
                b.join("default.toml"),
                b.join("ecu/default.toml")
            ),
        )
        .unwrap();
        let text = format!(
            "[battery]\nrun = {:?}\n\n[[field]]\nname = \"cvt\"\nfile = {:?}\ntests = \"t\"\n\
             distance_m = 50.0\nwheel_speed_mps = 2.2\n",
            run,
            b.join("battery/uniform-loam.toml")
        );
        let battery = Battery::from_toml_str(&text, &dir.path().join("b.toml")).unwrap();
        let cfg = &battery.fields[0].cfg;
        assert_eq!(cfg.plant.driveline.cvt.target_wheel_speed_mps, 2.2);
        assert_eq!(nominal_wheel_speed_mps(cfg), 2.2);
    }

    #[test]
    fn a_field_may_choose_the_cvt_and_then_gives_its_set_speed() {
        let (_, b) =
            engine_battery("drive = \"engine\"\ntransmission = \"cvt\"\nwheel_speed_mps = 2.0");
        let b = b.unwrap();
        let d = &b.fields[0].cfg.plant.driveline;
        assert_eq!(d.transmission, Transmission::Cvt);
        assert_eq!(d.cvt.target_wheel_speed_mps, 2.0);
        assert_eq!(nominal_wheel_speed_mps(&b.fields[0].cfg), 2.0);
        let e = engine_error(
            "drive = \"prescribed_wheel_speed\"\ntransmission = \"cvt\"",
            "transmission",
        );
        assert!(e.contains("`transmission` is an engine input"), "{e}");
        // The shipped plant's default: the engine with a CVT.
        let (_, b) = engine_battery("wheel_speed_mps = 2.4");
        let d = &b.unwrap().fields[0].cfg.plant.driveline;
        assert!(d.cvt_in_use());
        assert_eq!(d.cvt.target_wheel_speed_mps, 2.4);
        let e = engine_error(
            "drive = \"engine\"\ntransmission = \"manual\"",
            "transmission",
        );
        assert!(e.contains("expected \"powershift\" or \"cvt\""), "{e}");
        // A set speed of 0 is the CVT's active standstill.
        let (_, b) =
            engine_battery("drive = \"engine\"\ntransmission = \"cvt\"\nwheel_speed_mps = 0.0");
        assert_eq!(
            b.unwrap().fields[0]
                .cfg
                .plant
                .driveline
                .cvt
                .target_wheel_speed_mps,
            0.0
        );
    }

    #[test]
    fn engine_fields_set_the_driveline_and_refuse_a_wheel_speed() {
        let (_, b) = engine_battery(
            "drive = \"engine\"\ntransmission = \"powershift\"\ngear = 6\nengine_speed_setpoint_rpm = 2000.0",
        );
        let b = b.unwrap();
        let d = &b.fields[0].cfg.plant.driveline;
        assert_eq!(d.drive, Drive::Engine);
        assert_eq!(d.gear, 6);
        assert_eq!(d.engine_speed_setpoint_rpm, 2000.0);
        // The judge's reference is the no-load speed; the planned distance the field's.
        let s = b.score_settings(0);
        let rpm = std::f64::consts::PI / 30.0;
        assert!((s.engine_reference_speed_rad_s.unwrap() - 2000.0 * rpm).abs() < 1e-9);
        assert_eq!(s.planned_distance_m, Some(50.0));
        // The time limit uses the no-load wheel speed in gear 6 (ratio 101.8, rolling radius
        // of the shipped rear tyres): 3 x 50 m / v + 60 s.
        let v = nominal_wheel_speed_mps(&b.fields[0].cfg);
        let r = v / (2000.0 * rpm / 101.8);
        assert!((0.85..0.96).contains(&r), "rolling radius {r}");
        let limit = b.fields[0].cfg.run.time_limit_s.unwrap();
        assert!((limit - (150.0 / v + 60.0)).abs() < 1e-9, "{limit}");
        // A prescribed field has no engine reference.
        let (_, p) = engine_battery("drive = \"prescribed_wheel_speed\"\nwheel_speed_mps = 2.0");
        assert_eq!(
            p.unwrap().score_settings(0).engine_reference_speed_rad_s,
            None
        );

        let e = engine_error(
            "drive = \"engine\"\ntransmission = \"powershift\"\nwheel_speed_mps = 2.5",
            "wheel_speed_mps",
        );
        assert!(
            e.contains("`wheel_speed_mps` is no input with drive = \"engine\""),
            "{e}"
        );
        let e = engine_error("drive = \"prescribed_wheel_speed\"\ngear = 6", "gear");
        assert!(e.contains("`gear` is an engine input"), "{e}");
        // The shipped default's CVT has no gears.
        let e = engine_error("gear = 6", "gear");
        assert!(e.contains("`gear` is a powershift input"), "{e}");
        let e = engine_error(
            "drive = \"prescribed_wheel_speed\"\nengine_speed_setpoint_rpm = 2000.0",
            "engine_speed_setpoint_rpm",
        );
        assert!(e.contains("needs drive = \"engine\""), "{e}");
        let e = engine_error("drive = \"diesel\"", "drive");
        assert!(
            e.contains("\"diesel\"") && e.contains("expected \"engine\""),
            "{e}"
        );
        let e = engine_error(
            "drive = \"engine\"\ntransmission = \"powershift\"\ngear = 2.5",
            "gear",
        );
        assert!(e.contains("whole number"), "{e}");
        let e = engine_error(
            "drive = \"engine\"\ntransmission = \"powershift\"\ngear = 0",
            "gear",
        );
        assert!(e.contains("`gear` = 0 is out of range"), "{e}");
        // Past the gear table: the plant's check names the key.
        let e = engine_error(
            "drive = \"engine\"\ntransmission = \"powershift\"\ngear = 13",
            "gear",
        );
        assert!(
            e.contains("driveline.gear") && e.contains("1 ..= 12"),
            "{e}"
        );
        // Below low idle (800 rpm).
        let e = engine_error(
            "drive = \"engine\"\nengine_speed_setpoint_rpm = 600.0",
            "engine_speed_setpoint_rpm",
        );
        assert!(e.contains("driveline.engine_speed_setpoint_rpm"), "{e}");
        let e = engine_error("drive = \"engine\"\ngearbox = 3", "gearbox");
        assert!(e.contains("unknown field `gearbox`"), "{e}");
    }

    #[test]
    fn shards_partition_the_jobs() {
        let jobs = all_jobs(6, 3);
        assert_eq!(jobs.len(), 18);
        for n in 1..=7 {
            let mut seen = vec![0; jobs.len()];
            for i in 0..n {
                let s = Shard { index: i, count: n };
                for j in jobs.iter().filter(|j| s.selects(j.index)) {
                    seen[j.index] += 1;
                }
            }
            assert!(seen.iter().all(|&c| c == 1), "N = {n}: {seen:?}");
        }
    }

    #[test]
    fn shard_syntax_errors_say_what_is_expected() {
        assert_eq!(Shard::parse("2/4").unwrap(), Shard { index: 2, count: 4 });
        for bad in ["4/4", "1", "a/2", "0/0", "-1/3"] {
            let e = Shard::parse(bad).unwrap_err().to_string();
            assert!(e.contains("expected I/N"), "{bad}: {e}");
        }
    }

    #[test]
    fn grid_points_are_the_cartesian_product() {
        let g = Grid::parse("draft_gain_per_ref=0.2..0.6:3,slip_gain_per_slip=1..2:2").unwrap();
        assert_eq!(g.len(), 6);
        let p = g.point(5);
        assert!((p["draft_gain_per_ref"] - 0.6).abs() < 1e-12);
        assert!((p["slip_gain_per_slip"] - 2.0).abs() < 1e-12);
        let p = g.point(2);
        assert!((p["draft_gain_per_ref"] - 0.4).abs() < 1e-12);
        assert!((p["slip_gain_per_slip"] - 1.0).abs() < 1e-12);
        let e = Grid::parse("nope=0..1:2").unwrap_err().to_string();
        assert!(e.contains("draft_gain_per_ref"), "{e}");
    }

    #[test]
    fn aggregate_weights_by_time_and_adds_times() {
        let a = Scores {
            scored_s: 100.0,
            scored_distance_m: 200.0,
            depth_rms_error_m: 0.01,
            slip_mean: 0.1,
            draft_mean_n: 20_000.0,
            draft_std_n: 0.0,
            energy_per_ha_j: 100e6,
            traction_limited_s: 1.0,
            ..Default::default()
        };
        let b = Scores {
            scored_s: 300.0,
            scored_distance_m: 600.0,
            depth_rms_error_m: 0.03,
            slip_mean: 0.2,
            draft_mean_n: 40_000.0,
            draft_std_n: 0.0,
            energy_per_ha_j: 200e6,
            traction_limited_s: 2.0,
            ..Default::default()
        };
        let s = aggregate(&[a, b], &[2.0, 2.0]);
        assert!((s.scored_s - 400.0).abs() < 1e-9);
        // sqrt((100 * 1e-4 + 300 * 9e-4) / 400)
        assert!((s.depth_rms_error_m - (0.28f64 / 400.0).sqrt()).abs() < 1e-12);
        assert!((s.slip_mean - 0.175).abs() < 1e-12);
        assert!((s.draft_mean_n - 35_000.0).abs() < 1e-6);
        // Two constant drafts 20 and 40 kN for 1/4 and 3/4 of the time: std sqrt(3)/4 * 20 kN.
        assert!((s.draft_std_n - 20_000.0 * 3f64.sqrt() / 4.0).abs() < 1e-6);
        assert!((s.energy_per_ha_j - 175e6).abs() < 1.0);
        assert!((s.traction_limited_s - 3.0).abs() < 1e-12);
    }
}
