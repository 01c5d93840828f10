//! Test scenarios (`bench-configs/scenarios/*.toml`, `hitchbench test`): a run, an operator
//! timeline, node faults, and checks over the recorded signals, each giving a verdict with its
//! evidence (issue 16).
//!
//! ```toml
//! [scenario]
//! name = "headland-cycle"             # default: the file stem
//! description = "lower, work, raise at the headland, lower again"
//! run = "../runs/default.toml"        # plant, field, ECU, signal map, [run] (default: embedded)
//! field = "../fields/uniform-loam.toml"   # optional: replaces the run's field
//! distance_m = 200.0                  # or duration_s (one of them, or the field's end)
//!
//! [[timeline]]                        # operator actions, each once when reached
//! name = "raise"                      # what checks refer to (`after`)
//! at_m = 80.0                         # or at_s
//! operator = { request = "raise" }    # keys of an ECU file's [operator] table
//! [[timeline]]
//! name = "slow down"
//! at_m = 100.0
//! wheel_speed_mps = 1.5               # the operator's speed: the CVT's set speed (or the
//!                                     #   prescribed wheel speed)
//! [[timeline]]
//! name = "reboot"
//! at_s = 60.0
//! ecu = "kill"                        # node fault: "kill" stops the emulated ECU, "start"
//!                                     # starts it again from its configuration (in process, or
//!                                     # on --iface: its socket closed, a new one claims again)
//!
//! [[fault]]                           # signal, frame, bus and plant faults on a window:
//!                                     #   crate::faults (bus_down, babbling_node, error_frames,
//!                                     #   hard_spot besides the signal and frame kinds)
//! name = "radar lost"
//! kind = "not_available"
//! signal = "ground_speed_mps"
//! from_m = 60.0
//! to_m = 90.0
//!
//! [[check]]
//! name = "raised within 3 s"
//! kind = "reach"                      # some sample of `signal` meets `op value` within
//! signal = "hitch_position"           #   `within_s` after the timeline entry `after`
//! op = ">="
//! value = 0.95
//! within_s = 3.0
//! after = "raise"                     # a timeline entry, a fault (its start) or
//!                                     #   `<fault>.end` (its end)
//! [[check]]
//! kind = "any"                        # some sample of the window meets `op value`
//! signal = "draft_n"
//! op = ">="
//! value = 70000.0
//! from_m = 110.0
//! to_m = 120.0
//! [[check]]
//! kind = "band"                       # at least `fraction` of the window's samples within
//! signal = "mean_depth_m"             #   target +- tolerance (relative, or tolerance_abs)
//! target = 0.25
//! tolerance = 0.10
//! fraction = 0.9
//! from_m = 30.0                       # window: from_s/to_s, from_m/to_m, or after: from the
//!                                     #   entry + delay_s (default 0) to the entry + for_s
//! to_m = 75.0
//! [[check]]
//! kind = "bound"                      # every sample of the window within [min, max]
//! signal = "slip"
//! max = 0.3
//! [[check]]
//! kind = "no_event"                   # no /run/events record of this kind in the window
//! event = "ecu_timeout"
//! outside_faults = true               # ... outside the injected faults' windows
//! [[check]]
//! kind = "event"                      # at least one /run/events record of this kind
//! event = "ecu_timeout"               #   in the window
//! after = "reboot"
//! for_s = 2.0
//! [[check]]
//! kind = "score"                      # a battery score of the run ([`crate::scores`])
//! score = "depth_rms_error_m"
//! max = 0.02
//! ```
//!
//! Signals are the fields of `/plant/state` (e.g. `hitch_position`, `draft_n`, `mean_depth_m`,
//! `slip`, `flags.raised`: booleans as 0/1) and of `/ecu/state` as `ecu.<field>` (e.g.
//! `ecu.hitch_position_command`, `ecu.slip_engaged`). A misspelt signal, score, event kind or
//! timeline name is refused at load with `file:line:column` and the valid names. The checks
//! are evaluated on the run's MCAP recording, read back with this crate's reader, so they see
//! what the recording holds.

use crate::config::{ConfigError, Overrides, RunConfig};
use crate::hooks::{Action, RunHooks, TimedAction, Trigger};
use crate::recording::{EcuState, PlantState};
use crate::run::{RunOptions, RunReport, ServiceError, run};
use crate::scores::Scores;
use hitchbench_ecu::config::{ConfigError as EcuConfigError, OperatorToml, locate};
use hitchbench_ecu::{ControllerInputs, HitchController};
use hitchbench_plant::plant::Plant;
use hitchbench_record::{EventKind, RecordError, RecordingReader};
use serde::{Deserialize, Serialize};
use serde_json::Value;
use std::collections::BTreeSet;
use std::ops::Range;
use std::path::{Path, PathBuf};
use toml::Spanned;

/// Why a scenario cannot be loaded or evaluated.
#[derive(Debug, thiserror::Error)]
pub enum ScenarioError {
    /// The file could not be read.
    #[error("cannot read {path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    /// Syntax, schema or value error in the scenario file.
    #[error("{at}: {message}")]
    Invalid {
        /// `file:line:column`.
        at: String,
        /// What was expected.
        message: String,
    },
    /// The run configuration is invalid.
    #[error("{at}: {source}")]
    Config {
        at: String,
        source: Box<ConfigError>,
    },
    /// A timeline entry's operator settings are invalid.
    #[error("{at}: {source}")]
    Ecu {
        at: String,
        source: Box<EcuConfigError>,
    },
    /// The run failed.
    #[error("scenario `{name}`: {source}")]
    Run {
        name: String,
        source: Box<ServiceError>,
    },
    /// The recording could not be read back.
    #[error("scenario `{name}`: reading its recording {path}: {source}")]
    Record {
        name: String,
        path: PathBuf,
        source: Box<RecordError>,
    },
    /// A recorded message is not what the recorder writes.
    #[error("scenario `{name}`: recording {path}: {message}")]
    Recording {
        name: String,
        path: PathBuf,
        message: String,
    },
}

/// A comparison of a check.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum Cmp {
    Ge,
    Gt,
    Le,
    Lt,
}

impl Cmp {
    fn holds(self, x: f64, v: f64) -> bool {
        match self {
            Cmp::Ge => x >= v,
            Cmp::Gt => x > v,
            Cmp::Le => x <= v,
            Cmp::Lt => x < v,
        }
    }

    fn as_str(self) -> &'static str {
        match self {
            Cmp::Ge => ">=",
            Cmp::Gt => ">",
            Cmp::Le => "<=",
            Cmp::Lt => "<",
        }
    }
}

/// A window edge: a time, a distance, or a timeline entry (plus an offset in seconds).
#[derive(Debug, Clone, PartialEq)]
pub enum Edge {
    TimeS(f64),
    DistanceM(f64),
    After { entry: String, offset_s: f64 },
}

/// A window of a check; `None` edges are the run's start and end.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Window {
    pub from: Option<Edge>,
    pub to: Option<Edge>,
}

/// What a check asks.
#[derive(Debug, Clone, PartialEq)]
pub enum CheckKind {
    /// Some sample of `signal` in `(t_after, t_after + within_s]` meets `op value`.
    Reach {
        signal: String,
        op: Cmp,
        value: f64,
        within_s: f64,
        after: String,
    },
    /// Some sample of `signal` in the window meets `op value`.
    Any {
        signal: String,
        op: Cmp,
        value: f64,
        window: Window,
    },
    /// At least `fraction` of the window's samples within `target +- tolerance_abs`.
    Band {
        signal: String,
        target: f64,
        tolerance_abs: f64,
        fraction: f64,
        window: Window,
    },
    /// Every sample of the window within `[min, max]`.
    Bound {
        signal: String,
        min: Option<f64>,
        max: Option<f64>,
        window: Window,
    },
    /// No `/run/events` record of `event` in the window (outside the fault windows if asked).
    NoEvent {
        event: String,
        outside_faults: bool,
        window: Window,
    },
    /// At least one `/run/events` record of `event` in the window.
    Event { event: String, window: Window },
    /// A score of the run within `[min, max]`.
    Score {
        score: String,
        min: Option<f64>,
        max: Option<f64>,
    },
}

/// One check.
#[derive(Debug, Clone, PartialEq)]
pub struct Check {
    pub name: String,
    pub kind: CheckKind,
}

/// A loaded scenario.
#[derive(Debug, Clone)]
pub struct Scenario {
    pub name: String,
    pub description: String,
    pub path: PathBuf,
    pub cfg: RunConfig,
    pub hooks: RunHooks,
    pub checks: Vec<Check>,
}

/// One check's verdict.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CheckResult {
    pub name: String,
    pub kind: &'static str,
    pub passed: bool,
    /// What was seen: time, value and limit.
    pub evidence: String,
}

/// A scenario's verdict.
#[derive(Debug, Clone, Serialize)]
pub struct ScenarioResult {
    pub name: String,
    pub path: String,
    pub recording: String,
    pub passed: bool,
    /// Why it could not be run or evaluated (then `passed` is false and `checks` is empty).
    pub error: Option<String>,
    pub checks: Vec<CheckResult>,
    pub end_reason: String,
    pub sim_time_s: f64,
    pub distance_m: f64,
    pub wall_s: f64,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct Raw {
    scenario: Head,
    #[serde(default)]
    timeline: Vec<RawTimeline>,
    #[serde(default)]
    check: Vec<RawCheck>,
    /// Read by [`crate::faults::parse_faults`].
    #[serde(default)]
    #[allow(dead_code)]
    fault: Vec<toml::Value>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct Head {
    name: Option<Spanned<String>>,
    description: Option<String>,
    run: Option<Spanned<String>>,
    field: Option<Spanned<String>>,
    distance_m: Option<Spanned<f64>>,
    duration_s: Option<Spanned<f64>>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawTimeline {
    name: Option<Spanned<String>>,
    at_s: Option<Spanned<f64>>,
    at_m: Option<Spanned<f64>>,
    operator: Option<Spanned<OperatorToml>>,
    wheel_speed_mps: Option<Spanned<f64>>,
    ecu: Option<Spanned<String>>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawCheck {
    name: Option<Spanned<String>>,
    kind: Spanned<String>,
    signal: Option<Spanned<String>>,
    op: Option<Spanned<String>>,
    value: Option<Spanned<f64>>,
    within_s: Option<Spanned<f64>>,
    after: Option<Spanned<String>>,
    delay_s: Option<Spanned<f64>>,
    for_s: Option<Spanned<f64>>,
    target: Option<Spanned<f64>>,
    tolerance: Option<Spanned<f64>>,
    tolerance_abs: Option<Spanned<f64>>,
    fraction: Option<Spanned<f64>>,
    min: Option<Spanned<f64>>,
    max: Option<Spanned<f64>>,
    event: Option<Spanned<String>>,
    outside_faults: Option<bool>,
    score: Option<Spanned<String>>,
    from_s: Option<Spanned<f64>>,
    to_s: Option<Spanned<f64>>,
    from_m: Option<Spanned<f64>>,
    to_m: Option<Spanned<f64>>,
}

/// The signal names of `/plant/state` (flags as `flags.<name>`) and `/ecu/state`
/// (`ecu.<name>`), from records of the run's own plant and controller.
pub fn signal_names(cfg: &RunConfig) -> Result<Vec<String>, ServiceError> {
    let plant = Plant::new(cfg.plant.clone(), cfg.field.clone())?;
    let o = plant.last_outputs();
    let mut names = Vec::new();
    let ps =
        serde_json::to_value(PlantState::new(0, 0.0, 0.0, false, false, o)).unwrap_or(Value::Null);
    collect_names(&ps, "", &mut names);
    let mut c = HitchController::new(cfg.ecu_config.params);
    let out = c.step(
        &ControllerInputs::default(),
        cfg.ecu_config.params.control_period_s,
    );
    let es = serde_json::to_value(EcuState::new(0.0, &out)).unwrap_or(Value::Null);
    collect_names(&es, "ecu.", &mut names);
    names.sort();
    Ok(names)
}

fn collect_names(v: &Value, prefix: &str, names: &mut Vec<String>) {
    let Value::Object(m) = v else { return };
    for (k, x) in m {
        match x {
            Value::Number(_) | Value::Bool(_) | Value::Null => names.push(format!("{prefix}{k}")),
            Value::Object(_) if prefix.is_empty() && k == "flags" => {
                collect_names(x, "flags.", names)
            }
            _ => {}
        }
    }
}

/// The score names of [`Scores`] (numeric fields).
pub fn score_names() -> Vec<String> {
    let v = serde_json::to_value(Scores::default()).unwrap_or(Value::Null);
    let mut names = Vec::new();
    if let Value::Object(m) = v {
        for (k, x) in m {
            if matches!(x, Value::Number(_) | Value::Null) {
                names.push(k);
            }
        }
    }
    names.sort();
    names
}

impl Scenario {
    /// Reads and validates a scenario file (module docs).
    pub fn from_file(path: &Path) -> Result<Scenario, ScenarioError> {
        let text = hitchbench_files::read_to_string(path).map_err(|source| ScenarioError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Scenario::from_toml_str(&text, path)
    }

    /// Parses `text` as the scenario at `path` (relative paths from its folder).
    pub fn from_toml_str(text: &str, path: &Path) -> Result<Scenario, ScenarioError> {
        let origin = path.display().to_string();
        let at = |span: Option<Range<usize>>| locate(text, &origin, span);
        let invalid = |span: Option<Range<usize>>, message: String| ScenarioError::Invalid {
            at: at(span),
            message,
        };
        let raw: Raw = toml::from_str(text).map_err(|e| invalid(e.span(), e.message().into()))?;
        let dir = path.parent().map(Path::to_path_buf).unwrap_or_default();
        let head = &raw.scenario;
        let name = match &head.name {
            Some(n) => {
                let s = n.get_ref();
                if s.is_empty()
                    || !s
                        .chars()
                        .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_')
                {
                    return Err(invalid(
                        Some(n.span()),
                        format!("name `{s}`: expected letters, digits, `-` or `_`"),
                    ));
                }
                s.clone()
            }
            None => path
                .file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_else(|| "scenario".into()),
        };
        let mut cfg = match &head.run {
            Some(r) => {
                RunConfig::from_file(&dir.join(r.get_ref())).map_err(|e| ScenarioError::Config {
                    at: at(Some(r.span())),
                    source: Box::new(e),
                })?
            }
            None => RunConfig::embedded_default().map_err(|e| ScenarioError::Config {
                at: at(None),
                source: Box::new(e),
            })?,
        };
        let positive = |v: &Spanned<f64>, key: &str, max: f64| {
            let x = *v.get_ref();
            if x.is_finite() && x > 0.0 && x <= max {
                Ok(x)
            } else {
                Err(invalid(
                    Some(v.span()),
                    format!("`{key}` = {x}: expected more than 0, at most {max}"),
                ))
            }
        };
        let distance_m = head
            .distance_m
            .as_ref()
            .map(|v| positive(v, "distance_m", 100_000.0))
            .transpose()?;
        let duration_s = head
            .duration_s
            .as_ref()
            .map(|v| positive(v, "duration_s", 86_400.0))
            .transpose()?;
        cfg.apply(&Overrides {
            field: head.field.as_ref().map(|f| dir.join(f.get_ref())),
            distance_m,
            duration_s,
            no_ecu: false,
        })
        .map_err(|e| ScenarioError::Config {
            at: at(head.field.as_ref().map(|f| f.span())),
            source: Box::new(e),
        })?;
        cfg.name = name.clone();

        // The timeline: operator settings accumulate in file order.
        let mut ecu = cfg.ecu_config;
        let mut timeline = Vec::new();
        for (i, e) in raw.timeline.iter().enumerate() {
            let label = e
                .name
                .as_ref()
                .map_or_else(|| format!("timeline {}", i + 1), |n| n.get_ref().clone());
            let entry_span = e
                .name
                .as_ref()
                .map(|n| n.span())
                .or(e.at_s.as_ref().map(|v| v.span()))
                .or(e.at_m.as_ref().map(|v| v.span()));
            if timeline.iter().any(|t: &TimedAction| t.name == label) {
                return Err(invalid(
                    entry_span,
                    format!("timeline name `{label}` is used twice"),
                ));
            }
            let trigger = match (&e.at_s, &e.at_m) {
                (Some(t), None) => Trigger::TimeS(non_negative(t, "at_s", &invalid)?),
                (None, Some(d)) => Trigger::DistanceM(non_negative(d, "at_m", &invalid)?),
                _ => {
                    return Err(invalid(
                        entry_span,
                        format!("timeline `{label}`: expected one of `at_s` or `at_m`"),
                    ));
                }
            };
            let action = match (&e.operator, &e.ecu) {
                (None, None) if e.wheel_speed_mps.is_some() => {
                    let v = e.wheel_speed_mps.as_ref().map_or(0.0, |v| *v.get_ref());
                    if !(v.is_finite() && (0.0..=15.0).contains(&v)) {
                        return Err(invalid(
                            e.wheel_speed_mps.as_ref().map(|v| v.span()),
                            format!(
                                "timeline `{label}`: `wheel_speed_mps` = {v}: expected 0 to 15 m/s"
                            ),
                        ));
                    }
                    Action::WheelSpeed(v)
                }
                _ if e.wheel_speed_mps.is_some() => {
                    return Err(invalid(
                        entry_span,
                        format!(
                            "timeline `{label}`: one action per entry: `operator`, `wheel_speed_mps` or `ecu`"
                        ),
                    ));
                }
                (Some(op), None) => {
                    ecu.apply_operator(op.get_ref(), text, &origin, None)
                        .map_err(|source| ScenarioError::Ecu {
                            at: format!("{} (timeline `{label}`)", at(Some(op.span()))),
                            source: Box::new(source),
                        })?;
                    Action::Operator {
                        settings: ecu.operator,
                        description: describe_operator(text.get(op.span()).unwrap_or("")),
                    }
                }
                (None, Some(n)) => match n.get_ref().as_str() {
                    "kill" => Action::EcuKill,
                    "start" => Action::EcuStart,
                    other => {
                        return Err(invalid(
                            Some(n.span()),
                            format!(
                                "timeline `{label}`: `ecu` = \"{other}\": expected \"kill\" or \"start\""
                            ),
                        ));
                    }
                },
                _ => {
                    return Err(invalid(
                        entry_span,
                        format!(
                            "timeline `{label}`: expected one of `operator` (a table of operator settings), `wheel_speed_mps` (the CVT's set speed, or the prescribed wheel speed) or `ecu` (\"kill\" or \"start\")"
                        ),
                    ));
                }
            };
            timeline.push(TimedAction {
                name: label,
                at: trigger,
                action,
            });
        }

        // Faults on the frames between plant and ECU.
        let faults =
            crate::faults::parse_faults(text, &origin, &cfg.codec).map_err(|e| match e {
                crate::faults::FaultError::Parse { at, what } => {
                    ScenarioError::Invalid { at, message: what }
                }
                other => ScenarioError::Invalid {
                    at: origin.clone(),
                    message: other.to_string(),
                },
            })?;
        // Plant-side faults: a hard spot is a patch of the field the run drives over.
        for f in &faults {
            if let (
                crate::faults::FaultKind::HardSpot { factor },
                Trigger::DistanceM(from_m),
                Some(Trigger::DistanceM(to_m)),
            ) = (&f.kind, f.start, f.end)
            {
                cfg.add_hard_spot(crate::config::HardSpot {
                    from_m,
                    to_m,
                    factor: *factor,
                });
            }
        }
        // Checks.
        let signals = signal_names(&cfg).map_err(|e| ScenarioError::Run {
            name: name.clone(),
            source: Box::new(e),
        })?;
        let scores = score_names();
        let events: Vec<&str> = EventKind::ALL.iter().map(|k| k.as_str()).collect();
        // `after` names a timeline entry, a fault (its start) or `<fault>.end` (its end).
        let fault_ends: Vec<String> = faults.iter().map(|f| format!("{}.end", f.name)).collect();
        let entries: Vec<&str> = timeline
            .iter()
            .map(|t| t.name.as_str())
            .chain(faults.iter().map(|f| f.name.as_str()))
            .chain(fault_ends.iter().map(String::as_str))
            .collect();
        let mut checks = Vec::new();
        for (i, c) in raw.check.iter().enumerate() {
            let label = c
                .name
                .as_ref()
                .map_or_else(|| format!("check {}", i + 1), |n| n.get_ref().clone());
            let need = |v: &Option<Spanned<f64>>, key: &str| {
                v.as_ref().map(|x| *x.get_ref()).ok_or_else(|| {
                    invalid(
                        Some(c.kind.span()),
                        format!("check `{label}`: kind `{}` needs `{key}`", c.kind.get_ref()),
                    )
                })
            };
            let one_of = |v: &Option<Spanned<String>>, key: &str, valid: &[&str]| {
                let Some(s) = v else {
                    return Err(invalid(
                        Some(c.kind.span()),
                        format!("check `{label}`: kind `{}` needs `{key}`", c.kind.get_ref()),
                    ));
                };
                if valid.contains(&s.get_ref().as_str()) {
                    Ok(s.get_ref().clone())
                } else {
                    Err(invalid(
                        Some(s.span()),
                        format!(
                            "check `{label}`: {key} `{}` is unknown; expected one of: {}",
                            s.get_ref(),
                            valid.join(", ")
                        ),
                    ))
                }
            };
            let signal_refs: Vec<&str> = signals.iter().map(String::as_str).collect();
            let score_refs: Vec<&str> = scores.iter().map(String::as_str).collect();
            let window = || -> Result<Window, ScenarioError> {
                let from = match (&c.from_s, &c.from_m, &c.after) {
                    (Some(t), None, None) => {
                        Some(Edge::TimeS(non_negative(t, "from_s", &invalid)?))
                    }
                    (None, Some(d), None) => {
                        Some(Edge::DistanceM(non_negative(d, "from_m", &invalid)?))
                    }
                    (None, None, Some(_)) => Some(Edge::After {
                        entry: one_of(&c.after, "after", &entries)?,
                        offset_s: c
                            .delay_s
                            .as_ref()
                            .map(|d| non_negative(d, "delay_s", &invalid))
                            .transpose()?
                            .unwrap_or(0.0),
                    }),
                    (None, None, None) => None,
                    _ => {
                        return Err(invalid(
                            Some(c.kind.span()),
                            format!("check `{label}`: at most one of `from_s`, `from_m`, `after`"),
                        ));
                    }
                };
                let to = match (&c.to_s, &c.to_m, &c.for_s) {
                    (Some(t), None, None) => Some(Edge::TimeS(non_negative(t, "to_s", &invalid)?)),
                    (None, Some(d), None) => {
                        Some(Edge::DistanceM(non_negative(d, "to_m", &invalid)?))
                    }
                    (None, None, Some(f)) => {
                        let Some(Edge::After { entry, .. }) = &from else {
                            return Err(invalid(
                                Some(f.span()),
                                format!("check `{label}`: `for_s` needs `after`"),
                            ));
                        };
                        Some(Edge::After {
                            entry: entry.clone(),
                            offset_s: non_negative(f, "for_s", &invalid)?,
                        })
                    }
                    (None, None, None) => None,
                    _ => {
                        return Err(invalid(
                            Some(c.kind.span()),
                            format!("check `{label}`: at most one of `to_s`, `to_m`, `for_s`"),
                        ));
                    }
                };
                if let (Some(d), None | Some(Edge::TimeS(_)) | Some(Edge::DistanceM(_))) =
                    (&c.delay_s, &from)
                {
                    return Err(invalid(
                        Some(d.span()),
                        format!("check `{label}`: `delay_s` needs `after`"),
                    ));
                }
                Ok(Window { from, to })
            };
            let cmp = || match c.op.as_ref().map(|o| o.get_ref().as_str()) {
                Some(">=") => Ok(Cmp::Ge),
                Some(">") => Ok(Cmp::Gt),
                Some("<=") => Ok(Cmp::Le),
                Some("<") => Ok(Cmp::Lt),
                other => Err(invalid(
                    c.op.as_ref().map(|o| o.span()).or(Some(c.kind.span())),
                    format!(
                        "check `{label}`: `op` = {other:?}: expected \">=\", \">\", \"<=\" or \"<\""
                    ),
                )),
            };
            let limits = || {
                if c.min.is_none() && c.max.is_none() {
                    return Err(invalid(
                        Some(c.kind.span()),
                        format!(
                            "check `{label}`: kind `{}` needs `min`, `max` or both",
                            c.kind.get_ref()
                        ),
                    ));
                }
                Ok((
                    c.min.as_ref().map(|v| *v.get_ref()),
                    c.max.as_ref().map(|v| *v.get_ref()),
                ))
            };
            let kind = match c.kind.get_ref().as_str() {
                "any" => CheckKind::Any {
                    signal: one_of(&c.signal, "signal", &signal_refs)?,
                    op: cmp()?,
                    value: need(&c.value, "value")?,
                    window: window()?,
                },
                "reach" => CheckKind::Reach {
                    signal: one_of(&c.signal, "signal", &signal_refs)?,
                    op: cmp()?,
                    value: need(&c.value, "value")?,
                    within_s: need(&c.within_s, "within_s")?,
                    after: one_of(&c.after, "after", &entries)?,
                },
                "band" => {
                    let target = need(&c.target, "target")?;
                    let tolerance_abs = match (&c.tolerance, &c.tolerance_abs) {
                        (Some(r), None) => r.get_ref().abs() * target.abs(),
                        (None, Some(a)) => a.get_ref().abs(),
                        _ => {
                            return Err(invalid(
                                Some(c.kind.span()),
                                format!(
                                    "check `{label}`: kind `band` needs one of `tolerance` (relative) or `tolerance_abs`"
                                ),
                            ));
                        }
                    };
                    let fraction = need(&c.fraction, "fraction")?;
                    if !(0.0..=1.0).contains(&fraction) {
                        return Err(invalid(
                            c.fraction.as_ref().map(|f| f.span()),
                            format!("check `{label}`: `fraction` = {fraction}: expected 0 to 1"),
                        ));
                    }
                    CheckKind::Band {
                        signal: one_of(&c.signal, "signal", &signal_refs)?,
                        target,
                        tolerance_abs,
                        fraction,
                        window: window()?,
                    }
                }
                "bound" => {
                    let (min, max) = limits()?;
                    CheckKind::Bound {
                        signal: one_of(&c.signal, "signal", &signal_refs)?,
                        min,
                        max,
                        window: window()?,
                    }
                }
                "event" => CheckKind::Event {
                    event: one_of(&c.event, "event", &events)?,
                    window: window()?,
                },
                "no_event" => CheckKind::NoEvent {
                    event: one_of(&c.event, "event", &events)?,
                    outside_faults: c.outside_faults.unwrap_or(false),
                    window: window()?,
                },
                "score" => {
                    let (min, max) = limits()?;
                    CheckKind::Score {
                        score: one_of(&c.score, "score", &score_refs)?,
                        min,
                        max,
                    }
                }
                other => {
                    return Err(invalid(
                        Some(c.kind.span()),
                        format!(
                            "check `{label}`: kind `{other}` is unknown; expected one of: reach, any, band, bound, event, no_event, score"
                        ),
                    ));
                }
            };
            checks.push(Check { name: label, kind });
        }
        if checks.is_empty() {
            return Err(invalid(
                None,
                "no [[check]]: a scenario needs at least one check (its verdict)".into(),
            ));
        }
        Ok(Scenario {
            name,
            description: head.description.clone().unwrap_or_default(),
            path: path.to_path_buf(),
            cfg,
            hooks: RunHooks { timeline, faults },
            checks,
        })
    }

    /// Runs the scenario on `base`'s clock (virtual lockstep, or real time) in process or on
    /// `base.iface`, recorded to `out`, and evaluates its checks on the recording.
    pub fn run(&self, out: &Path, base: &RunOptions) -> ScenarioResult {
        let start = std::time::Instant::now();
        let mut result = ScenarioResult {
            name: self.name.clone(),
            path: self.path.display().to_string(),
            recording: out.display().to_string(),
            passed: false,
            error: None,
            checks: Vec::new(),
            end_reason: String::new(),
            sim_time_s: 0.0,
            distance_m: 0.0,
            wall_s: 0.0,
        };
        let opts = RunOptions {
            out: Some(out.to_path_buf()),
            hooks: self.hooks.clone(),
            ..base.clone()
        };
        let outcome = run(&self.cfg, &opts)
            .map_err(|e| ScenarioError::Run {
                name: self.name.clone(),
                source: Box::new(e),
            })
            .and_then(|report| {
                let checks = self.evaluate(out, &report)?;
                Ok((report, checks))
            });
        match outcome {
            Ok((report, checks)) => {
                result.passed = checks.iter().all(|c| c.passed);
                result.checks = checks;
                result.end_reason = report.summary.end_reason.clone();
                result.sim_time_s = report.summary.sim_time_s;
                result.distance_m = report.summary.distance_m;
            }
            Err(e) => result.error = Some(e.to_string()),
        }
        result.wall_s = start.elapsed().as_secs_f64();
        result
    }

    /// The checks' verdicts on the recording at `path` and the run's report (scores).
    pub fn evaluate(
        &self,
        path: &Path,
        report: &RunReport,
    ) -> Result<Vec<CheckResult>, ScenarioError> {
        let rec = Recorded::read(path, &self.name, &self.signals_used())?;
        let mut out = Vec::new();
        for c in &self.checks {
            out.push(rec.check(c, report));
        }
        Ok(out)
    }

    fn signals_used(&self) -> BTreeSet<String> {
        self.checks
            .iter()
            .filter_map(|c| match &c.kind {
                CheckKind::Reach { signal, .. }
                | CheckKind::Any { signal, .. }
                | CheckKind::Band { signal, .. }
                | CheckKind::Bound { signal, .. } => Some(signal.clone()),
                _ => None,
            })
            .collect()
    }
}

fn non_negative<F>(v: &Spanned<f64>, key: &str, invalid: &F) -> Result<f64, ScenarioError>
where
    F: Fn(Option<Range<usize>>, String) -> ScenarioError,
{
    let x = *v.get_ref();
    if x.is_finite() && x >= 0.0 {
        Ok(x)
    } else {
        Err(invalid(
            Some(v.span()),
            format!("`{key}` = {x}: expected a finite value of at least 0"),
        ))
    }
}

/// `{ request = "raise" }` -> `request = "raise"`.
fn describe_operator(table: &str) -> String {
    table
        .trim()
        .trim_start_matches('{')
        .trim_end_matches('}')
        .split_whitespace()
        .collect::<Vec<_>>()
        .join(" ")
}

/// The recorded series a scenario's checks read.
struct Recorded {
    /// Plant samples: (t, distance).
    plant_t: Vec<(f64, f64)>,
    /// Per signal: (t, value) (a null value is skipped).
    series: std::collections::BTreeMap<String, Vec<(f64, f64)>>,
    /// `/run/events`: (t, kind, detail).
    events: Vec<(f64, String, String)>,
    end_s: f64,
}

impl Recorded {
    fn read(path: &Path, name: &str, signals: &BTreeSet<String>) -> Result<Self, ScenarioError> {
        let reader = RecordingReader::open(path).map_err(|source| ScenarioError::Record {
            name: name.into(),
            path: path.into(),
            source: Box::new(source),
        })?;
        let bad = |message: String| ScenarioError::Recording {
            name: name.into(),
            path: path.into(),
            message,
        };
        let mut rec = Recorded {
            plant_t: Vec::new(),
            series: signals.iter().map(|s| (s.clone(), Vec::new())).collect(),
            events: Vec::new(),
            end_s: 0.0,
        };
        // The log time of the plant's time 0: from its first record (log time less t_s). In
        // lockstep that is the run's first log time; in real time the start event and the
        // address claims come before it (and an ECU's records have their own clock), so events
        // and `/ecu/state` are put on the plant's time axis through their log times.
        let mut origin_ns: Option<u64> = None;
        let mut events_ns: Vec<(u64, String, String)> = Vec::new();
        let mut failure: Option<ScenarioError> = None;
        reader.for_each_message_by_time(&["/plant/state", "/ecu/state", "/run/events"], |m| {
            if failure.is_some() {
                return;
            }
            let v: Value = match reader
                .json_payload(&m)
                .map_err(|e| e.to_string())
                .and_then(|p| serde_json::from_slice(&p).map_err(|e| e.to_string()))
            {
                Ok(v) => v,
                Err(e) => {
                    failure = Some(bad(format!("{} message {}: {e}", m.topic, m.sequence)));
                    return;
                }
            };
            match &*m.topic {
                "/run/events" => events_ns.push((
                    m.log_time_ns,
                    v["kind"].as_str().unwrap_or("").to_string(),
                    v["detail"].as_str().unwrap_or("").to_string(),
                )),
                topic => {
                    let Some(own_t) = v["t_s"].as_f64() else {
                        failure = Some(bad(format!("{topic} message {} has no t_s", m.sequence)));
                        return;
                    };
                    let plant = topic == "/plant/state";
                    if plant && origin_ns.is_none() {
                        origin_ns = Some(
                            m.log_time_ns
                                .saturating_sub((own_t.max(0.0) * 1e9).round() as u64),
                        );
                    }
                    let t = match origin_ns {
                        Some(o) if !plant => m.log_time_ns.saturating_sub(o) as f64 * 1e-9,
                        _ => own_t,
                    };
                    if plant {
                        rec.plant_t
                            .push((t, v["distance_m"].as_f64().unwrap_or(0.0)));
                        rec.end_s = rec.end_s.max(t);
                    }
                    for (s, xs) in rec.series.iter_mut() {
                        let value = match (plant, s.strip_prefix("ecu.")) {
                            (false, Some(k)) => &v[k],
                            (true, None) => match s.strip_prefix("flags.") {
                                Some(f) => &v["flags"][f],
                                None => &v[s.as_str()],
                            },
                            _ => continue,
                        };
                        let x = match value {
                            Value::Bool(b) => Some(f64::from(u8::from(*b))),
                            Value::Number(n) => n.as_f64(),
                            _ => None,
                        };
                        if let Some(x) = x {
                            xs.push((t, x));
                        }
                    }
                }
            }
        });
        if let Some(e) = failure {
            return Err(e);
        }
        let origin = origin_ns.or(events_ns.first().map(|e| e.0)).unwrap_or(0);
        rec.events = events_ns
            .into_iter()
            .map(|(ns, k, d)| (ns.saturating_sub(origin) as f64 * 1e-9, k, d))
            .collect();
        Ok(rec)
    }

    /// The time of the first plant sample at or beyond `d` [s] (the run's end if none).
    fn time_at_distance(&self, d: f64) -> f64 {
        self.plant_t
            .iter()
            .find(|(_, x)| *x >= d)
            .map_or(self.end_s, |(t, _)| *t)
    }

    /// When the timeline entry `name` fired (its `operator` or `fault_injected` event).
    fn entry_time(&self, name: &str) -> Option<f64> {
        if let Some(fault) = name.strip_suffix(".end") {
            let end = self.events.iter().find_map(|(t, kind, detail)| {
                (kind == "fault_injected" && detail.starts_with(&format!("{fault} ended:")))
                    .then_some(*t)
            });
            if end.is_some() {
                return end;
            }
        }
        self.events.iter().find_map(|(t, kind, detail)| {
            ((kind == "operator" || kind == "fault_injected")
                && (detail.starts_with(&format!("{name}:"))
                    || detail.starts_with(&format!("{name} started:"))
                    || detail.starts_with(&format!("{name} ended:"))))
            .then_some(*t)
        })
    }

    /// The window's times; Err names the timeline entry that never fired.
    fn times(&self, w: &Window) -> Result<(f64, f64), String> {
        let edge = |e: &Option<Edge>, default: f64| -> Result<f64, String> {
            Ok(match e {
                None => default,
                Some(Edge::TimeS(t)) => *t,
                Some(Edge::DistanceM(d)) => self.time_at_distance(*d),
                Some(Edge::After { entry, offset_s }) => {
                    self.entry_time(entry)
                        .ok_or_else(|| format!("timeline `{entry}` never happened"))?
                        + offset_s
                }
            })
        };
        Ok((edge(&w.from, 0.0)?, edge(&w.to, f64::INFINITY)?))
    }

    /// Fault windows from the `fault_injected` events: (start, end) pairs by name.
    fn fault_windows(&self) -> Vec<(f64, f64)> {
        let mut open: Vec<(String, f64)> = Vec::new();
        let mut windows = Vec::new();
        for (t, kind, detail) in &self.events {
            if kind != "fault_injected" {
                continue;
            }
            // An ECU kill and its restart are one window, whatever their entries' names.
            let key = |name: &str| {
                if detail.ends_with(crate::hooks::ECU_KILLED)
                    || detail.ends_with(crate::hooks::ECU_RESTARTED)
                {
                    "emulated ECU".to_string()
                } else {
                    name.to_string()
                }
            };
            if let Some((name, _)) = detail.split_once(" started:") {
                open.push((key(name), *t));
            } else if let Some((name, _)) = detail.split_once(" ended:")
                && let Some(i) = open.iter().position(|(n, _)| *n == key(name))
            {
                let (_, t0) = open.remove(i);
                windows.push((t0, *t));
            }
        }
        windows.extend(open.into_iter().map(|(_, t0)| (t0, f64::INFINITY)));
        windows
    }

    fn check(&self, c: &Check, report: &RunReport) -> CheckResult {
        let (passed, evidence, kind) = match &c.kind {
            CheckKind::Reach {
                signal,
                op,
                value,
                within_s,
                after,
            } => {
                let (p, e) = match self.entry_time(after) {
                    None => (false, format!("timeline `{after}` never happened")),
                    Some(t0) => {
                        let limit = t0 + within_s;
                        let xs = &self.series[signal];
                        match xs
                            .iter()
                            .find(|(t, x)| *t > t0 && *t <= limit && op.holds(*x, *value))
                        {
                            Some((t, x)) => (
                                true,
                                format!(
                                    "t {t:.2} s: {signal} {x:.4} {} {value} ({:.2} s after `{after}` at {t0:.2} s, limit {within_s} s)",
                                    op.as_str(),
                                    t - t0
                                ),
                            ),
                            None => {
                                let seen = xs
                                    .iter()
                                    .filter(|(t, _)| *t > t0 && *t <= limit)
                                    .map(|(_, x)| *x);
                                let best = match op {
                                    Cmp::Ge | Cmp::Gt => seen.fold(f64::NEG_INFINITY, f64::max),
                                    Cmp::Le | Cmp::Lt => seen.fold(f64::INFINITY, f64::min),
                                };
                                (
                                    false,
                                    format!(
                                        "{signal} never {} {value} from `{after}` at {t0:.2} s to {limit:.2} s: closest {best:.4}",
                                        op.as_str()
                                    ),
                                )
                            }
                        }
                    }
                };
                (p, e, "reach")
            }
            CheckKind::Any {
                signal,
                op,
                value,
                window,
            } => {
                let (p, e) = match self.times(window) {
                    Err(e) => (false, e),
                    Ok((t0, t1)) => {
                        let xs: Vec<(f64, f64)> = self.series[signal]
                            .iter()
                            .filter(|(t, _)| *t >= t0 && *t <= t1)
                            .copied()
                            .collect();
                        match xs.iter().find(|(_, x)| op.holds(*x, *value)) {
                            Some((t, x)) => (
                                true,
                                format!("t {t:.2} s: {signal} {x:.4} {} {value}", op.as_str()),
                            ),
                            None => {
                                let it = xs.iter().map(|(_, x)| *x);
                                let best = match op {
                                    Cmp::Ge | Cmp::Gt => it.fold(f64::NEG_INFINITY, f64::max),
                                    Cmp::Le | Cmp::Lt => it.fold(f64::INFINITY, f64::min),
                                };
                                (
                                    false,
                                    format!(
                                        "{signal} never {} {value} over {t0:.2}..{:.2} s ({} samples): closest {best:.4}",
                                        op.as_str(),
                                        t1.min(self.end_s),
                                        xs.len()
                                    ),
                                )
                            }
                        }
                    }
                };
                (p, e, "any")
            }
            CheckKind::Band {
                signal,
                target,
                tolerance_abs,
                fraction,
                window,
            } => {
                let (p, e) = match self.times(window) {
                    Err(e) => (false, e),
                    Ok((t0, t1)) => {
                        let xs: Vec<f64> = self.series[signal]
                            .iter()
                            .filter(|(t, _)| *t >= t0 && *t <= t1)
                            .map(|(_, x)| *x)
                            .collect();
                        if xs.is_empty() {
                            (false, format!("no {signal} sample in {t0:.2}..{t1:.2} s"))
                        } else {
                            let inside = xs
                                .iter()
                                .filter(|x| (**x - target).abs() <= *tolerance_abs)
                                .count();
                            let share = inside as f64 / xs.len() as f64;
                            (
                                share >= *fraction,
                                format!(
                                    "{:.1} % of {} samples of {signal} in {target} +- {tolerance_abs:.4} over {t0:.2}..{:.2} s (needed {:.1} %)",
                                    100.0 * share,
                                    xs.len(),
                                    t1.min(self.end_s),
                                    100.0 * fraction
                                ),
                            )
                        }
                    }
                };
                (p, e, "band")
            }
            CheckKind::Bound {
                signal,
                min,
                max,
                window,
            } => {
                let (p, e) = match self.times(window) {
                    Err(e) => (false, e),
                    Ok((t0, t1)) => {
                        let lo = min.unwrap_or(f64::NEG_INFINITY);
                        let hi = max.unwrap_or(f64::INFINITY);
                        let mut n = 0usize;
                        let mut first_out = None;
                        for (t, x) in self.series[signal]
                            .iter()
                            .filter(|(t, _)| *t >= t0 && *t <= t1)
                        {
                            n += 1;
                            if first_out.is_none() && !(lo..=hi).contains(x) {
                                first_out = Some((*t, *x));
                            }
                        }
                        match (n, first_out) {
                            (0, _) => (false, format!("no {signal} sample in {t0:.2}..{t1:.2} s")),
                            (_, Some((t, x))) => (
                                false,
                                format!("t {t:.2} s: {signal} {x:.4} outside [{lo}, {hi}]"),
                            ),
                            (n, None) => (
                                true,
                                format!(
                                    "all {n} samples of {signal} in [{lo}, {hi}] over {t0:.2}..{:.2} s",
                                    t1.min(self.end_s)
                                ),
                            ),
                        }
                    }
                };
                (p, e, "bound")
            }
            CheckKind::NoEvent {
                event,
                outside_faults,
                window,
            } => {
                let (p, e) = match self.times(window) {
                    Err(e) => (false, e),
                    Ok((t0, t1)) => {
                        let faults = if *outside_faults {
                            self.fault_windows()
                        } else {
                            Vec::new()
                        };
                        let hit = self.events.iter().find(|(t, k, _)| {
                            k == event
                                && *t >= t0
                                && *t <= t1
                                && !faults.iter().any(|(a, b)| *t >= *a && *t <= *b)
                        });
                        match hit {
                            Some((t, _, d)) => (false, format!("t {t:.2} s: {event}: {d}")),
                            None => (
                                true,
                                format!(
                                    "no {event} over {t0:.2}..{:.2} s{}",
                                    t1.min(self.end_s),
                                    if *outside_faults {
                                        format!(" outside {} fault window(s)", faults.len())
                                    } else {
                                        String::new()
                                    }
                                ),
                            ),
                        }
                    }
                };
                (p, e, "no_event")
            }
            CheckKind::Event { event, window } => {
                let (p, e) = match self.times(window) {
                    Err(e) => (false, e),
                    Ok((t0, t1)) => match self
                        .events
                        .iter()
                        .find(|(t, k, _)| k == event && *t >= t0 && *t <= t1)
                    {
                        Some((t, _, d)) => (true, format!("t {t:.2} s: {event}: {d}")),
                        None => (
                            false,
                            format!("no {event} over {t0:.2}..{:.2} s", t1.min(self.end_s)),
                        ),
                    },
                };
                (p, e, "event")
            }
            CheckKind::Score { score, min, max } => {
                let v = serde_json::to_value(report.scores).unwrap_or(Value::Null);
                let (p, e) = match v[score.as_str()].as_f64() {
                    None => (
                        false,
                        format!("score {score} is not available for this run"),
                    ),
                    Some(x) => {
                        let lo = min.unwrap_or(f64::NEG_INFINITY);
                        let hi = max.unwrap_or(f64::INFINITY);
                        (
                            (lo..=hi).contains(&x),
                            format!("score {score} = {x:.6}, limits [{lo}, {hi}]"),
                        )
                    }
                };
                (p, e, "score")
            }
        };
        CheckResult {
            name: c.name.clone(),
            kind,
            passed,
            evidence,
        }
    }
}

/// JUnit XML of a suite's verdicts: one test suite per scenario, one test case per check (a
/// scenario that could not run is one failed test case), for CI.
pub fn junit_xml(suite_name: &str, results: &[ScenarioResult]) -> String {
    use quick_junit::{NonSuccessKind, Report, TestCase, TestCaseStatus, TestSuite};
    let mut report = Report::new(suite_name);
    for r in results {
        let mut ts = TestSuite::new(r.name.as_str());
        if let Some(e) = &r.error {
            let mut status = TestCaseStatus::non_success(NonSuccessKind::Error);
            status.set_message(e.as_str());
            let mut tc = TestCase::new("run", status);
            tc.set_classname(r.name.as_str());
            ts.add_test_case(tc);
        }
        for c in &r.checks {
            let status = if c.passed {
                TestCaseStatus::success()
            } else {
                let mut s = TestCaseStatus::non_success(NonSuccessKind::Failure);
                s.set_message(c.evidence.as_str());
                s.set_type(c.kind);
                s
            };
            let mut tc = TestCase::new(c.name.as_str(), status);
            tc.set_classname(r.name.as_str());
            if c.passed {
                tc.set_system_out(c.evidence.as_str());
            }
            ts.add_test_case(tc);
        }
        ts.set_time(std::time::Duration::from_secs_f64(r.wall_s.max(0.0)));
        report.add_test_suite(ts);
    }
    report
        .to_string()
        .unwrap_or_else(|e| format!("<!-- JUnit serialisation failed: {e} -->"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_ecu_kill_and_its_restart_are_one_window_and_faults_pair_by_name() {
        let ev = |t: f64, d: String| (t, "fault_injected".to_string(), d);
        let rec = Recorded {
            plant_t: Vec::new(),
            series: Default::default(),
            events: vec![
                ev(1.0, format!("reboot started: {}", crate::hooks::ECU_KILLED)),
                ev(2.0, "radar started: not_available ground_speed_mps".into()),
                ev(
                    3.0,
                    format!("restarted ended: {}", crate::hooks::ECU_RESTARTED),
                ),
                ev(4.0, "radar ended: not_available ground_speed_mps".into()),
                ev(5.0, "drift started: drift draft_n".into()),
            ],
            end_s: 10.0,
        };
        let mut w = rec.fault_windows();
        w.sort_by(|a, b| a.0.total_cmp(&b.0));
        assert_eq!(w, vec![(1.0, 3.0), (2.0, 4.0), (5.0, f64::INFINITY)]);
        assert_eq!(rec.entry_time("radar"), Some(2.0));
        assert_eq!(rec.entry_time("radar.end"), Some(4.0));
        assert_eq!(rec.entry_time("restarted"), Some(3.0));
        assert_eq!(rec.entry_time("drift.end"), None);
        assert_eq!(
            rec.times(&Window {
                from: Some(Edge::After {
                    entry: "radar".into(),
                    offset_s: 0.5
                }),
                to: Some(Edge::After {
                    entry: "radar".into(),
                    offset_s: 1.5
                }),
            }),
            Ok((2.5, 3.5))
        );
    }
}
