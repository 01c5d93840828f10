//! ECU configuration files (`bench-configs/ecu/*.toml`): parse, validate, write.
//!
//! A file holds the flat tunable parameters of [`EcuParams`] (every key optional, missing keys
//! take the defaults) and an optional `[operator]` table with the initial
//! [`OperatorSettings`] for the stand-alone ECU. Unknown keys, wrong types and values outside
//! their range are refused with the file, line and column of the offending key and the valid
//! range.

use std::fmt;
use std::ops::Range;
use std::path::{Path, PathBuf};

use serde::Deserialize;
use serde::de::{self, Visitor};
use toml::Spanned;

use crate::io::{ControlMode, DraftSetpoint, HitchRequest, OperatorSettings};
use crate::params::{EcuParams, RawEcuFile, fmt_f64};

/// The embedded `bench-configs/ecu/default.toml`.
pub const DEFAULT_TOML: &str = include_str!("../../../bench-configs/ecu/default.toml");

/// Name used for the embedded default in error messages.
pub const DEFAULT_ORIGIN: &str = "bench-configs/ecu/default.toml";

/// Valid range of an operator setting: (key, unit, min, max).
struct OperatorRange {
    key: &'static str,
    unit: &'static str,
    min: f64,
    max: f64,
}

const POSITION_SETPOINT: OperatorRange = OperatorRange {
    key: "operator.position_setpoint",
    unit: "fraction of stroke",
    min: 0.0,
    max: 1.0,
};
const MIX: OperatorRange = OperatorRange {
    key: "operator.mix",
    unit: "fraction (0 position .. 1 draft)",
    min: 0.0,
    max: 1.0,
};
const SLIP_LIMIT: OperatorRange = OperatorRange {
    key: "operator.slip_limit",
    unit: "slip fraction",
    min: 0.02,
    max: 0.8,
};
const DRAFT_SETPOINT: OperatorRange = OperatorRange {
    key: "operator.draft_setpoint",
    unit: "N",
    min: 1000.0,
    max: 300_000.0,
};

/// Error loading an ECU config file.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file could not be read.
    #[error("{}: cannot read ECU config: {source}", path.display())]
    Io {
        /// File path.
        path: PathBuf,
        /// OS error.
        source: std::io::Error,
    },
    /// Not valid TOML, an unknown key, or a value of the wrong type.
    #[error("{at}: {message}")]
    Parse {
        /// `file:line:column` (or the file alone when the parser gives no position).
        at: String,
        /// What the parser expected.
        message: String,
    },
    /// A value outside its valid range.
    #[error("{at}: `{key}` = {} is out of range: expected {min} ..= {max} {unit}", hitchbench_files::ShortF64(*value))]
    OutOfRange {
        /// `file:line:column` of the value.
        at: String,
        /// Key (operator keys as `operator.KEY`).
        key: &'static str,
        /// The rejected value.
        value: f64,
        /// Smallest valid value.
        min: f64,
        /// Largest valid value.
        max: f64,
        /// Unit.
        unit: &'static str,
    },
    /// Values that are valid alone but not together.
    #[error("{at}: `{key}`: {message}")]
    Inconsistent {
        /// `file:line:column` of the value.
        at: String,
        /// Key.
        key: &'static str,
        /// The rule broken.
        message: String,
    },
}

/// A validated ECU configuration: tunable parameters plus initial operator settings.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct EcuConfig {
    /// Tunable controller parameters.
    pub params: EcuParams,
    /// Initial operator settings (the stand-alone ECU has no HMI).
    pub operator: OperatorSettings,
}

impl EcuConfig {
    /// The embedded `bench-configs/ecu/default.toml`.
    pub fn embedded_default() -> Result<Self, ConfigError> {
        Self::from_toml_str(DEFAULT_TOML, DEFAULT_ORIGIN)
    }

    /// Read and validate a file.
    pub fn from_file(path: &Path) -> Result<Self, ConfigError> {
        let text = hitchbench_files::read_to_string(path).map_err(|source| ConfigError::Io {
            path: path.to_owned(),
            source,
        })?;
        Self::from_toml_str(&text, &path.display().to_string())
    }

    /// Parse and validate TOML text; `origin` names it in errors (usually the file path).
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Self, ConfigError> {
        let at = |span: Option<Range<usize>>| locate(text, origin, span);
        let raw: RawEcuFile = toml::from_str(text).map_err(|e| ConfigError::Parse {
            at: at(e.span()),
            message: e.message().trim_end().to_owned(),
        })?;

        let mut params = EcuParams::default();
        let mut hysteresis_span = None;
        for (spec, value, span) in raw.present() {
            if !spec.contains(value) {
                return Err(ConfigError::OutOfRange {
                    at: at(Some(span)),
                    key: spec.name,
                    value,
                    min: spec.min,
                    max: spec.max,
                    unit: spec.unit,
                });
            }
            if spec.name == "slip_hysteresis" {
                hysteresis_span = Some(span.clone());
            }
            // The name comes from the table itself, so this cannot fail.
            params
                .set_by_name(spec.name, value)
                .map_err(|e| ConfigError::Inconsistent {
                    at: at(Some(span)),
                    key: spec.name,
                    message: e.to_string(),
                })?;
        }

        let mut cfg = Self {
            params,
            operator: OperatorSettings::default(),
        };
        if let Some(op) = &raw.operator {
            cfg.apply_operator(op, text, origin, hysteresis_span)?;
        } else {
            cfg.check_slip_limit(None, hysteresis_span, &at)?;
        }
        Ok(cfg)
    }

    /// Applies an `[operator]` table read from `text` (spans relative to it; `origin` names it
    /// in errors) on top of the current operator settings, and checks the slip limit against
    /// `slip_hysteresis` (`hysteresis_span`: where that was set in `text`, if it was).
    pub fn apply_operator(
        &mut self,
        op: &OperatorToml,
        text: &str,
        origin: &str,
        hysteresis_span: Option<Range<usize>>,
    ) -> Result<(), ConfigError> {
        let at = |span: Option<Range<usize>>| locate(text, origin, span);
        let operator = &mut self.operator;
        let mut slip_limit_span = None;
        if let Some(m) = &op.mode {
            operator.mode = *m.get_ref();
        }
        if let Some(r) = &op.request {
            operator.request = *r.get_ref();
        }
        if let Some(v) = &op.position_setpoint {
            operator.position_setpoint = checked(&POSITION_SETPOINT, v, &at)?;
        }
        if let Some(v) = &op.mix {
            operator.mix = checked(&MIX, v, &at)?;
        }
        if let Some(v) = &op.draft_setpoint {
            operator.draft_setpoint = match v.get_ref().0 {
                DraftSetpoint::Fixed { draft_n } => DraftSetpoint::Fixed {
                    draft_n: checked(&DRAFT_SETPOINT, &Spanned::new(v.span(), draft_n), &at)?,
                },
                DraftSetpoint::Learned => DraftSetpoint::Learned,
            };
        }
        if let Some(v) = &op.slip_limit {
            operator.slip_limit = match v.get_ref().0 {
                Some(limit) => Some(checked(&SLIP_LIMIT, &Spanned::new(v.span(), limit), &at)?),
                None => None,
            };
            slip_limit_span = Some(v.span());
        }
        self.check_slip_limit(slip_limit_span, hysteresis_span, &at)
    }

    /// The slip limit must exceed `slip_hysteresis` (or slip control could never release).
    fn check_slip_limit(
        &self,
        slip_limit_span: Option<Range<usize>>,
        hysteresis_span: Option<Range<usize>>,
        at: &dyn Fn(Option<Range<usize>>) -> String,
    ) -> Result<(), ConfigError> {
        if let Some(limit) = self.operator.slip_limit
            && limit <= self.params.slip_hysteresis
        {
            let (key, span) = match (slip_limit_span, hysteresis_span) {
                (Some(s), _) => (SLIP_LIMIT.key, Some(s)),
                (None, s) => ("slip_hysteresis", s),
            };
            return Err(ConfigError::Inconsistent {
                at: at(span),
                key,
                message: format!(
                    "operator.slip_limit ({}) must exceed slip_hysteresis ({}) so that slip \
                     control can release (it releases below slip_limit - slip_hysteresis)",
                    fmt_f64(limit),
                    fmt_f64(self.params.slip_hysteresis)
                ),
            });
        }
        Ok(())
    }

    /// The operator settings as one line, `operator = { mode = "draft", ... }`: what
    /// `hitchbench ecu --operator-stdin` reads ([`EcuConfig::apply_operator_line`]), and the
    /// same keys as the `[operator]` table.
    pub fn operator_line(&self) -> String {
        format!("operator = {{ {} }}", self.operator_pairs().join(", "))
    }

    /// Applies one line of [`EcuConfig::operator_line`]'s form (any subset of its keys) on
    /// top of the current operator settings, checked as the file's `[operator]` table is;
    /// `origin` names the line in errors (e.g. `stdin:3`).
    pub fn apply_operator_line(&mut self, line: &str, origin: &str) -> Result<(), ConfigError> {
        #[derive(Deserialize)]
        #[serde(deny_unknown_fields)]
        struct Line {
            operator: OperatorToml,
        }
        let at = |span: Option<Range<usize>>| locate(line, origin, span);
        let raw: Line = toml::from_str(line).map_err(|e| ConfigError::Parse {
            at: at(e.span()),
            message: e.message().trim_end().to_owned(),
        })?;
        let mut next = *self;
        next.apply_operator(&raw.operator, line, origin, None)?;
        *self = next;
        Ok(())
    }

    /// `key = value` of each operator setting, in the `[operator]` table's order.
    fn operator_pairs(&self) -> [String; 6] {
        let op = &self.operator;
        let mode = match op.mode {
            ControlMode::Position => "position",
            ControlMode::Draft => "draft",
            ControlMode::Mixed => "mixed",
            ControlMode::Float => "float",
        };
        let request = match op.request {
            HitchRequest::Work => "work",
            HitchRequest::Transport => "transport",
        };
        let draft = match op.draft_setpoint {
            DraftSetpoint::Fixed { draft_n } => fmt_f64(draft_n),
            DraftSetpoint::Learned => "\"learned\"".to_owned(),
        };
        let slip = op.slip_limit.map_or_else(|| "\"off\"".to_owned(), fmt_f64);
        [
            format!("mode = \"{mode}\""),
            format!("position_setpoint = {}", fmt_f64(op.position_setpoint)),
            format!("draft_setpoint = {draft}"),
            format!("mix = {}", fmt_f64(op.mix)),
            format!("slip_limit = {slip}"),
            format!("request = \"{request}\""),
        ]
    }

    /// The configuration as TOML in the format of `bench-configs/ecu/default.toml` (for tuned
    /// presets); [`EcuConfig::from_toml_str`] reads it back to the same values.
    pub fn to_toml_string(&self) -> String {
        format!(
            "{}\n[operator]\n{}\n",
            self.params.to_toml_string(),
            self.operator_pairs().join("\n")
        )
    }
}

fn checked(
    range: &OperatorRange,
    v: &Spanned<f64>,
    at: &dyn Fn(Option<Range<usize>>) -> String,
) -> Result<f64, ConfigError> {
    let value = *v.get_ref();
    if value.is_finite() && value >= range.min && value <= range.max {
        Ok(value)
    } else {
        Err(ConfigError::OutOfRange {
            at: at(Some(v.span())),
            key: range.key,
            value,
            min: range.min,
            max: range.max,
            unit: range.unit,
        })
    }
}

/// `origin:line:column` (1-based, the column in characters) of the start of `span` in `text`;
/// `origin` alone without a span. The service's configuration files use it too.
pub fn locate(text: &str, origin: &str, span: Option<Range<usize>>) -> String {
    let Some(span) = span else {
        return origin.to_owned();
    };
    let start = span.start.min(text.len());
    let before = text.get(..start).unwrap_or(text);
    let line = before.matches('\n').count() + 1;
    let line_start = before.rfind('\n').map_or(0, |i| i + 1);
    let column = before.get(line_start..).map_or(0, |s| s.chars().count()) + 1;
    format!("{origin}:{line}:{column}")
}

/// The `[operator]` table as read (spans into the text it was read from); other files that
/// carry operator settings (the battery's fields) embed it and hand it to
/// [`EcuConfig::apply_operator`].
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OperatorToml {
    #[serde(default)]
    mode: Option<Spanned<ControlMode>>,
    #[serde(default)]
    position_setpoint: Option<Spanned<f64>>,
    #[serde(default)]
    draft_setpoint: Option<Spanned<RawDraftSetpoint>>,
    #[serde(default)]
    mix: Option<Spanned<f64>>,
    #[serde(default)]
    slip_limit: Option<Spanned<RawSlipLimit>>,
    #[serde(default)]
    request: Option<Spanned<HitchRequest>>,
}

/// `draft_setpoint = 30000` or `draft_setpoint = "learned"`.
#[derive(Debug, Clone)]
struct RawDraftSetpoint(DraftSetpoint);

impl<'de> Deserialize<'de> for RawDraftSetpoint {
    fn deserialize<D: de::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl Visitor<'_> for V {
            type Value = RawDraftSetpoint;
            fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
                f.write_str("a draft set-point in N or \"learned\"")
            }
            fn visit_f64<E: de::Error>(self, v: f64) -> Result<Self::Value, E> {
                Ok(RawDraftSetpoint(DraftSetpoint::Fixed { draft_n: v }))
            }
            fn visit_i64<E: de::Error>(self, v: i64) -> Result<Self::Value, E> {
                self.visit_f64(v as f64)
            }
            fn visit_u64<E: de::Error>(self, v: u64) -> Result<Self::Value, E> {
                self.visit_f64(v as f64)
            }
            fn visit_str<E: de::Error>(self, v: &str) -> Result<Self::Value, E> {
                if v == "learned" {
                    Ok(RawDraftSetpoint(DraftSetpoint::Learned))
                } else {
                    Err(E::invalid_value(de::Unexpected::Str(v), &self))
                }
            }
        }
        d.deserialize_any(V)
    }
}

/// `slip_limit = 0.15` or `slip_limit = "off"`.
#[derive(Debug, Clone)]
struct RawSlipLimit(Option<f64>);

impl<'de> Deserialize<'de> for RawSlipLimit {
    fn deserialize<D: de::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl Visitor<'_> for V {
            type Value = RawSlipLimit;
            fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
                f.write_str("a slip limit as a fraction (0.15 = 15 %) or \"off\"")
            }
            fn visit_f64<E: de::Error>(self, v: f64) -> Result<Self::Value, E> {
                Ok(RawSlipLimit(Some(v)))
            }
            fn visit_i64<E: de::Error>(self, v: i64) -> Result<Self::Value, E> {
                self.visit_f64(v as f64)
            }
            fn visit_u64<E: de::Error>(self, v: u64) -> Result<Self::Value, E> {
                self.visit_f64(v as f64)
            }
            fn visit_str<E: de::Error>(self, v: &str) -> Result<Self::Value, E> {
                if v == "off" {
                    Ok(RawSlipLimit(None))
                } else {
                    Err(E::invalid_value(de::Unexpected::Str(v), &self))
                }
            }
        }
        d.deserialize_any(V)
    }
}
