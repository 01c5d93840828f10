//! Tunable controller parameters ([`EcuParams`]) and their table ([`ParamSpec`]).
//!
//! One macro invocation below is the single source of truth for every parameter: its name
//! (snake_case with a unit suffix), unit, default, valid range and documentation. From it come
//! the plain [`EcuParams`] struct, [`EcuParams::tunable`] (the list the tuner of issue 7 offers as
//! `--params NAME=LO..HI`), [`EcuParams::set_by_name`] / [`EcuParams::get_by_name`], range
//! validation, the TOML writer and the raw (spanned) form the config loader reads.
//!
//! Position values are fractions of the hitch stroke: 0 = fully lowered (deepest), 1 = fully
//! raised, as SPN 1873 / 1875 (0..100 %) [isobus.md]. Slip is a fraction (0.15 = 15 %).

use std::fmt::Write as _;

use serde::Deserialize;
use toml::Spanned;

/// Description of one tunable parameter: name, unit, valid closed range `[min, max]`, default
/// and a one-line doc. Obtain the table with [`EcuParams::tunable`].
#[derive(Debug, Clone, Copy)]
pub struct ParamSpec {
    /// Key in `bench-configs/ecu/*.toml` and name for [`EcuParams::set_by_name`].
    pub name: &'static str,
    /// Unit of the value (SI or a fraction).
    pub unit: &'static str,
    /// Smallest valid value (inclusive).
    pub min: f64,
    /// Largest valid value (inclusive).
    pub max: f64,
    /// Value of [`EcuParams::default`] (and of `bench-configs/ecu/default.toml`).
    pub default: f64,
    /// What the parameter does.
    pub doc: &'static str,
    get: fn(&EcuParams) -> f64,
    set: fn(&mut EcuParams, f64),
}

impl ParamSpec {
    /// Whether `value` is finite and inside `[min, max]`.
    pub fn contains(&self, value: f64) -> bool {
        value.is_finite() && value >= self.min && value <= self.max
    }

    /// The current value of this parameter in `params`.
    pub fn get(&self, params: &EcuParams) -> f64 {
        (self.get)(params)
    }
}

/// Error of [`EcuParams::set_by_name`] and [`EcuParams::validate`].
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ParamError {
    /// No parameter of that name.
    #[error("unknown ECU parameter `{name}`; valid names: {valid}")]
    UnknownName {
        /// The name asked for.
        name: String,
        /// Every valid name, comma separated.
        valid: String,
    },
    /// The value is non-finite or outside the valid range.
    #[error("ECU parameter `{name}` = {} is out of range: expected {min} ..= {max} {unit}", hitchbench_files::ShortF64(*value))]
    OutOfRange {
        /// Parameter name.
        name: &'static str,
        /// The rejected value.
        value: f64,
        /// Smallest valid value.
        min: f64,
        /// Largest valid value.
        max: f64,
        /// Unit of the parameter.
        unit: &'static str,
    },
}

macro_rules! ecu_params {
    ($( $name:ident : $unit:literal, default $default:literal, range $min:literal ..= $max:literal, $doc:literal; )*) => {
        /// Every tunable parameter of the emulated hitch ECU, plain values in the units their
        /// names say. Defaults are the values of `bench-configs/ecu/default.toml`; the valid
        /// ranges are in [`EcuParams::tunable`].
        #[derive(Debug, Clone, Copy, PartialEq)]
        pub struct EcuParams {
            $(
                #[doc = $doc]
                #[doc = ""]
                #[doc = concat!("Unit: ", $unit, "; valid range ", stringify!($min), " ..= ", stringify!($max), "; default ", stringify!($default), ".")]
                pub $name: f64,
            )*
        }

        impl Default for EcuParams {
            fn default() -> Self {
                Self { $( $name: $default, )* }
            }
        }

        static PARAM_SPECS: &[ParamSpec] = &[
            $(
                ParamSpec {
                    name: stringify!($name),
                    unit: $unit,
                    min: $min,
                    max: $max,
                    default: $default,
                    doc: $doc,
                    get: |p: &EcuParams| p.$name,
                    set: |p: &mut EcuParams, v: f64| p.$name = v,
                },
            )*
        ];

        /// The parameter part of an ECU config file as read, with source spans, before
        /// validation. Unknown keys are refused.
        #[derive(Debug, Deserialize)]
        #[serde(deny_unknown_fields)]
        pub(crate) struct RawEcuFile {
            $(
                #[serde(default)]
                pub(crate) $name: Option<Spanned<f64>>,
            )*
            #[serde(default)]
            pub(crate) operator: Option<crate::config::OperatorToml>,
        }

        impl RawEcuFile {
            /// Each parameter present in the file: (spec, value, byte span).
            pub(crate) fn present(&self) -> Vec<(&'static ParamSpec, f64, std::ops::Range<usize>)> {
                let mut out = Vec::new();
                let mut specs = PARAM_SPECS.iter();
                $(
                    let spec = specs.next();
                    if let (Some(spec), Some(v)) = (spec, self.$name.as_ref()) {
                        out.push((spec, *v.get_ref(), v.span()));
                    }
                )*
                out
            }
        }
    };
}

ecu_params! {
    // --- Timing and staleness -------------------------------------------------------------
    input_period_s: "s", default 0.1, range 0.005 ..= 1.0,
        "Nominal period of the sensor frames the ECU receives (Rear Hitch Status 65093, WBSD 65096, GBSD 65097: 100 ms).";
    stale_after_periods: "periods", default 3.0, range 1.0 ..= 50.0,
        "An input is stale when no frame arrived for longer than stale_after_periods * input_period_s; the controller then holds its command.";
    control_period_s: "s", default 0.01, range 0.001 ..= 0.2,
        "Controller step period when the adapter runs on a real-time timer (ignored in virtual lockstep time, where it steps once per tick).";
    command_period_s: "s", default 0.1, range 0.01 ..= 1.0,
        "Transmit period of the hitch command (PGN 65090, 100 ms in ISO 11783-7).";
    // --- Position control ----------------------------------------------------------------
    position_deadband: "fraction of stroke", default 0.01, range 0.0 ..= 0.1,
        "The held target moves only when the computed target differs from it by more than this (1-2 % typical).";
    transport_position: "fraction of stroke", default 1.0, range 0.5 ..= 1.0,
        "Position commanded in transport (0 = fully lowered, 1 = fully raised).";
    // --- Valve output (map hitch_command = "valve": the ECU drives the lift valve) --------
    valve_gain_per_fraction: "valve demand per fraction of stroke", default 10.0, range 0.1 ..= 200.0,
        "With the valve output, valve command = clamp(gain * (position command - measured position), -1, 1): the ECU's own position loop (full opening at 10 % error by default).";
    valve_deadband_fraction: "fraction of stroke", default 0.01, range 0.0 ..= 0.1,
        "With the valve output, the valve stays closed while |position command - measured position| is at most this.";
    valve_raise_rate_per_s: "fraction of stroke/s", default 0.3, range 0.01 ..= 5.0,
        "With the valve output, the hitch speed at full raise opening that ride control assumes when it turns a demanded hitch velocity into a valve demand [E] (0.27-0.33 measured on the default plant with its plough raised to 0.5-0.9: 63 l/min into 2 x 105 mm cylinders).";
    valve_lower_rate_per_s: "fraction of stroke/s", default 0.5, range 0.01 ..= 5.0,
        "With the valve output, the hitch speed at full lower opening that ride control assumes [E] (0.47-0.54 measured on the default plant with its plough raised to 0.5-0.9; it grows with the load).";
    valve_deadband_compensation: "valve demand", default 0.05, range 0.0 ..= 0.5,
        "With the valve output, ride control's valve demand for a flow fraction s is sign(s) (c + |s| (1 - c)): it opens past the valve's overlap at once, so a small demanded flow is a small flow (c = the plant's valve_deadband, 5 % [E]).";
    // --- Rate limits ---------------------------------------------------------------------
    lift_rate_per_s: "fraction of stroke/s", default 0.5, range 0.01 ..= 5.0,
        "Largest rise of the command per second (full stroke in 1/lift_rate_per_s s).";
    lower_rate_per_s: "fraction of stroke/s", default 0.5, range 0.01 ..= 5.0,
        "Largest fall of the command per second while in work (draft and slip corrections, set-point changes).";
    lowering_into_work_rate_per_s: "fraction of stroke/s", default 0.3, range 0.01 ..= 5.0,
        "Largest fall of the command per second while dropping into work from transport or into float (manuals: a full drop >= 2 s); the smaller of this and lower_rate_per_s applies.";
    // --- Draft control -------------------------------------------------------------------
    draft_filter_cutoff_hz: "Hz", default 2.9, range 0.05 ..= 20.0,
        "Cut-off of the first-order low-pass filter on the measured draft (US5143159: ~3.2 Hz, 0.5 Hz during fast lever moves; 2.9 Hz tuned with draft_gain_per_ref on the battery's dynamic plant, issue 14; kept on the implement-on-oil plant, where a re-tune gains 1.5 %, all on the undulating field, and a tune holding that field out stays near 2.9 Hz).";
    draft_gain_per_ref: "fraction of stroke per unit relative draft error", default 0.18, range 0.0 ..= 10.0,
        "Proportional draft gain: lift = gain * (draft - reference) / max(reference, draft_reference_floor_n) (0.18: tuned on the battery's dynamic plant; 0.5 drives the pitch mode into a limit cycle on patchy clay and hard pan).";
    draft_integral_gain_per_ref_s: "fraction of stroke per (unit relative draft error * s)", default 0.0, range 0.0 ..= 10.0,
        "Integral draft gain (0 disables); the integral is kept in 0 ..= 1 - position set-point (anti-windup).";
    draft_reference_floor_n: "N", default 2000.0, range 100.0 ..= 100000.0,
        "Smallest reference used to normalise the draft error (avoids dividing by a near-zero reference).";
    draft_reference_time_constant_s: "s", default 10.0, range 0.5 ..= 600.0,
        "Time constant of the exponential moving average that learns the draft reference while in work.";
    draft_reference_warmup_s: "s", default 3.0, range 0.0 ..= 60.0,
        "In-work time after the first entry into work during which the learned reference follows the filtered draft directly (no draft action while learning).";
    // --- Slip control --------------------------------------------------------------------
    slip_gain_per_slip: "fraction of stroke per unit slip", default 5.0, range 0.0 ..= 20.0,
        "Slip lift = gain * (slip - (slip_limit - slip_hysteresis)) while slip control is engaged (default 5: 0.15 stroke up at the limit; why in bench-configs/ecu/default.toml).";
    slip_hysteresis: "slip fraction", default 0.03, range 0.0 ..= 0.2,
        "Slip control engages above slip_limit and releases below slip_limit - slip_hysteresis.";
    slip_min_wheel_speed_mps: "m/s", default 0.5, range 0.0 ..= 5.0,
        "Below this wheel-based speed slip is not computed and slip control is off.";
    slip_filter_cutoff_hz: "Hz", default 1.0, range 0.05 ..= 20.0,
        "Cut-off of the first-order low-pass filter on the computed slip.";
    wheel_speed_check_window_s: "s", default 0.5, range 0.0 ..= 10.0,
        "Plausibility of the wheel-based speed: over this window its mean is compared with the rate of the wheel-based distance counter (same message); 0 switches the check off [E].";
    wheel_speed_check_tolerance_mps: "m/s", default 0.2, range 0.01 ..= 5.0,
        "The wheel-based speed is implausible (treated as missing: the controller holds) while its window mean and the distance counter's rate differ by more than this (a frozen speed signal) [E].";
    slip_lift_max: "fraction of stroke", default 0.4, range 0.0 ..= 1.0,
        "Largest lift slip control adds to the work target.";
    // --- Engine droop (EEC1 engine speed; Deere EP0151325, EP0280376) ---------------------
    engine_droop_gain_per_droop: "fraction of stroke per unit relative droop", default 0.0, range 0.0 ..= 20.0,
        "Engine lift = gain * (droop - engine_droop_allowance) in work, droop = (reference - n_f) / reference with the engine speed's reference learned out of work (0: off, the default; an estimate to tune).";
    engine_droop_allowance: "relative droop", default 0.10, range 0.0 ..= 0.5,
        "Droop the engine may show before the hitch lifts (default 0.10: the governor's own droop from no load to full load [E]).";
    engine_speed_filter_cutoff_hz: "Hz", default 1.0, range 0.05 ..= 20.0,
        "Cut-off of the first-order low-pass filter on the engine speed.";
    engine_lift_max: "fraction of stroke", default 0.3, range 0.0 ..= 1.0,
        "Largest lift the engine-droop term adds to the work target.";
    // --- Ride control (transport) ----------------------------------------------------------
    ride_control_gain_per_s: "fraction of stroke/s per unit relative draft deviation", default 0.0, range 0.0 ..= 5.0,
        "Ride control in transport (0 = off): the hitch moves at gain * (draft - slow mean) / ride_control_force_scale_n fraction of stroke per second, raising as the pin force rises above its mean (the Case US6196327 idea: the hitch works against the implement's oscillation). With the valve output the ECU commands that velocity (plus centring) as a valve flow: tuned 0.1 with ride_control_leak_s = 0.13 on the rough track (bench-configs/runs/transport-rough-track.toml).";
    ride_control_force_scale_n: "N", default 10000.0, range 100.0 ..= 1000000.0,
        "Force that normalises the ride-control draft deviation.";
    ride_control_mean_cutoff_hz: "Hz", default 0.16, range 0.01 ..= 2.0,
        "Cut-off of the first-order low-pass that gives the draft's slow mean (the static load the ride control ignores).";
    ride_control_leak_s: "s", default 1.0, range 0.05 ..= 100.0,
        "Time constant with which the ride-control offset returns to zero (a leaky integrator, so the hitch stays centred); with the valve output, the time constant of the centring velocity (centre - measured position) / leak.";
    ride_control_range: "fraction of stroke", default 0.1, range 0.0 ..= 0.5,
        "Largest ride-control offset either way; with ride control on the transport position is at most 1 - range, so the hitch can move both ways. With the valve output, outside centre +- range ride control only moves the hitch back.";
}

impl EcuParams {
    /// The table of every parameter with unit, valid range, default and doc, in file order.
    pub fn tunable() -> &'static [ParamSpec] {
        PARAM_SPECS
    }

    /// The spec of the parameter `name`, or [`ParamError::UnknownName`] listing the valid names.
    pub fn spec(name: &str) -> Result<&'static ParamSpec, ParamError> {
        PARAM_SPECS
            .iter()
            .find(|s| s.name == name)
            .ok_or_else(|| ParamError::UnknownName {
                name: name.to_owned(),
                valid: valid_names(),
            })
    }

    /// Set the parameter `name` to `value` after checking the name and the range.
    pub fn set_by_name(&mut self, name: &str, value: f64) -> Result<(), ParamError> {
        let spec = Self::spec(name)?;
        check(spec, value)?;
        (spec.set)(self, value);
        Ok(())
    }

    /// The value of the parameter `name`.
    pub fn get_by_name(&self, name: &str) -> Result<f64, ParamError> {
        Ok(Self::spec(name)?.get(self))
    }

    /// Check every parameter against its range; the first violation is returned.
    pub fn validate(&self) -> Result<(), ParamError> {
        PARAM_SPECS
            .iter()
            .try_for_each(|spec| check(spec, spec.get(self)))
    }

    /// The parameters as TOML lines, each preceded by a comment with its doc, unit and range
    /// (the format of `bench-configs/ecu/default.toml`; for tuned presets).
    pub fn to_toml_string(&self) -> String {
        let mut out = String::new();
        for spec in PARAM_SPECS {
            // Writing to a String cannot fail.
            let _ = writeln!(out, "# {}", spec.doc);
            let _ = writeln!(
                out,
                "# [{}] range {} ..= {}",
                spec.unit,
                fmt_f64(spec.min),
                fmt_f64(spec.max)
            );
            let _ = writeln!(out, "{} = {}", spec.name, fmt_f64(spec.get(self)));
        }
        out
    }
}

/// Every valid parameter name, comma separated (for error messages).
pub(crate) fn valid_names() -> String {
    PARAM_SPECS
        .iter()
        .map(|s| s.name)
        .collect::<Vec<_>>()
        .join(", ")
}

fn check(spec: &'static ParamSpec, value: f64) -> Result<(), ParamError> {
    if spec.contains(value) {
        Ok(())
    } else {
        Err(ParamError::OutOfRange {
            name: spec.name,
            value,
            min: spec.min,
            max: spec.max,
            unit: spec.unit,
        })
    }
}

/// Format a finite f64 as a TOML float that reads back to the same value.
pub(crate) fn fmt_f64(v: f64) -> String {
    // `{:?}` prints the shortest representation that round-trips and always keeps a `.` or
    // an exponent (`1.0`, `0.001`, `1e-7`), all valid TOML floats.
    format!("{v:?}")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_inside_their_ranges_and_names_carry_units() {
        let p = EcuParams::default();
        p.validate().expect("defaults valid");
        for s in EcuParams::tunable() {
            assert!(s.min < s.max, "{}: empty range", s.name);
            assert!(s.contains(s.default), "{}: default outside range", s.name);
            assert_eq!(s.get(&p), s.default, "{}", s.name);
            assert!(!s.doc.is_empty() && !s.unit.is_empty(), "{}", s.name);
        }
    }

    #[test]
    fn names_are_unique() {
        let mut names: Vec<_> = EcuParams::tunable().iter().map(|s| s.name).collect();
        let n = names.len();
        names.sort_unstable();
        names.dedup();
        assert_eq!(names.len(), n);
    }

    #[test]
    fn set_by_name_sets_exactly_that_field() {
        for s in EcuParams::tunable() {
            let mut p = EcuParams::default();
            let v = 0.5 * (s.min + s.max);
            p.set_by_name(s.name, v).unwrap();
            assert_eq!(p.get_by_name(s.name).unwrap(), v);
            for other in EcuParams::tunable().iter().filter(|o| o.name != s.name) {
                assert_eq!(
                    other.get(&p),
                    other.default,
                    "{} changed {}",
                    s.name,
                    other.name
                );
            }
        }
    }

    #[test]
    fn set_by_name_refuses_unknown_names_listing_the_valid_ones() {
        let mut p = EcuParams::default();
        let e = p.set_by_name("draft_gain", 1.0).unwrap_err();
        let msg = e.to_string();
        assert!(msg.contains("unknown ECU parameter `draft_gain`"), "{msg}");
        for s in EcuParams::tunable() {
            assert!(msg.contains(s.name), "{msg} lacks {}", s.name);
        }
    }

    #[test]
    fn set_by_name_refuses_out_of_range_and_non_finite() {
        let mut p = EcuParams::default();
        let e = p.set_by_name("lift_rate_per_s", 7.0).unwrap_err();
        assert_eq!(
            e.to_string(),
            "ECU parameter `lift_rate_per_s` = 7 is out of range: expected 0.01 ..= 5 fraction of stroke/s"
        );
        assert!(p.set_by_name("lift_rate_per_s", f64::NAN).is_err());
        assert!(p.set_by_name("lift_rate_per_s", 0.01).is_ok());
        assert!(p.set_by_name("lift_rate_per_s", 5.0).is_ok());
        assert!(p.set_by_name("lift_rate_per_s", 0.0099).is_err());
    }
}
