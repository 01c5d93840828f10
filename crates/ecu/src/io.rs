//! Controller inputs and outputs: plain values, no I/O (the name says what flows, not how).

use serde::{Deserialize, Serialize};

/// One received signal: the last value and how long ago its frame arrived.
///
/// `value` is `None` when no frame was ever received or when the last frame carried the
/// ISOBUS "error" / "not available" range. `age_s` is the time since the last frame for this
/// signal (0 = received this step; `f64::INFINITY` = never). The controller judges staleness
/// from `age_s` against `stale_after_periods * input_period_s`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Measurement {
    /// Last received value in the signal's unit, if it was valid.
    pub value: Option<f64>,
    /// Seconds since the last frame carrying this signal.
    pub age_s: f64,
}

impl Measurement {
    /// A value received this step.
    pub fn fresh(value: f64) -> Self {
        Self {
            value: Some(value),
            age_s: 0.0,
        }
    }

    /// A value received `age_s` seconds ago.
    pub fn aged(value: f64, age_s: f64) -> Self {
        Self {
            value: Some(value),
            age_s,
        }
    }

    /// Never received.
    pub fn missing() -> Self {
        Self {
            value: None,
            age_s: f64::INFINITY,
        }
    }

    /// A frame arrived `age_s` ago but said "error" or "not available".
    pub fn not_available(age_s: f64) -> Self {
        Self { value: None, age_s }
    }
}

impl Default for Measurement {
    fn default() -> Self {
        Self::missing()
    }
}

/// Control mode selected by the operator.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum ControlMode {
    /// Hold the position set-point (mix 0).
    Position,
    /// Draft (load-depth) control; the position set-point caps the depth (mix 1).
    Draft,
    /// `(1 - mix) * position target + mix * draft target`, `mix` from [`OperatorSettings`].
    Mixed,
    /// Float: the hitch is commanded fully down (position 0), emulating a valve in float so the
    /// implement follows the ground on its own wheels; no position, draft or slip control.
    Float,
}

/// Reference of draft control.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum DraftSetpoint {
    /// A fixed draft set-point [N].
    Fixed {
        /// Set-point [N].
        draft_n: f64,
    },
    /// The reference the controller learns itself: the running average of the filtered draft
    /// while in work (Langer 2017, "a modern force control system calculates the average
    /// resistance force itself and uses that as a reference").
    Learned,
}

/// The operator's lift/lower request (the quick-raise rocker switch).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum HitchRequest {
    /// Lower into work and control in the selected mode.
    Work,
    /// Raise to `transport_position` whatever the mode.
    Transport,
}

/// Operator settings (HMI). Non-finite or out-of-range values handed to the controller are
/// clamped into range; a NaN set-point or mix falls back to the safe side (set-point 1 =
/// raised, mix 0, slip limit off, draft set-point learned).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OperatorSettings {
    /// Selected control mode.
    pub mode: ControlMode,
    /// Position set-point [fraction of stroke, 0 = fully lowered]; also the maximum depth in
    /// draft and mixed mode (the command never goes below it).
    pub position_setpoint: f64,
    /// Draft reference: fixed [N] or learned.
    pub draft_setpoint: DraftSetpoint,
    /// Share of draft control in mixed mode [0 = position only, 1 = draft only].
    pub mix: f64,
    /// Slip limit [fraction]; `None` switches slip control off.
    pub slip_limit: Option<f64>,
    /// Lift/lower request.
    pub request: HitchRequest,
}

impl Default for OperatorSettings {
    /// The `[operator]` defaults of `bench-configs/ecu/default.toml`.
    fn default() -> Self {
        Self {
            mode: ControlMode::Draft,
            position_setpoint: 0.313,
            draft_setpoint: DraftSetpoint::Learned,
            mix: 0.5,
            slip_limit: Some(0.15),
            request: HitchRequest::Work,
        }
    }
}

/// Everything the controller reads in one step.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ControllerInputs {
    /// Measured rear hitch position [fraction of stroke] (SPN 1873).
    pub hitch_position: Measurement,
    /// Measured rear draft [N], positive opposing travel (SPN 1879).
    pub draft_n: Measurement,
    /// Wheel-based speed [m/s] (SPN 1862).
    pub wheel_speed_mps: Measurement,
    /// Ground-based (radar) speed [m/s] (SPN 1859).
    pub ground_speed_mps: Measurement,
    /// Engine speed [rpm] (EEC1, SPN 190). Optional: without it the engine-droop term is 0
    /// and nothing is held (a bench with a prescribed wheel speed sends "not available").
    pub engine_speed_rpm: Measurement,
    /// Wheel-based distance [m] (WBSD, SPN 1864): optional; with it the wheel speed is
    /// checked against the distance counter's rate (`wheel_speed_check_*` parameters).
    pub wheel_distance_m: Measurement,
    /// Operator settings.
    pub operator: OperatorSettings,
}

/// Controller state, reported every step (serialised as the [`ControllerState::as_str`] name).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ControllerState {
    /// Raised (or raising) to the transport position.
    Transport,
    /// Dropping into work at the lowering-speed limit.
    Lowering,
    /// In work: position, draft or mixed control.
    InWork,
    /// In work with slip control engaged (lifting).
    SlipLift,
    /// Float mode: commanded fully down.
    Float,
    /// A required input is stale or missing (or no hitch position was ever received): the
    /// command is held.
    HoldStale,
}

impl ControllerState {
    /// Stable lower-case name for recordings and logs.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Transport => "transport",
            Self::Lowering => "lowering",
            Self::InWork => "in_work",
            Self::SlipLift => "slip_lift",
            Self::Float => "float",
            Self::HoldStale => "hold_stale",
        }
    }
}

/// Exit/reason code, numbered as SPN 5819 (6 bit) where a standard value fits (serialised as
/// its snake_case name; the number is [`ExitReason::code`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ExitReason {
    /// 0: no reason / all clear (ISO 11783-7).
    Clear,
    /// 5: a required input timed out: no frame within `stale_after_periods` periods, or never
    /// received (ISO 11783-7 "remote command timeout", the closest standard value).
    InputTimeout,
    /// 40 (project-specific): a required input's last frame carried "error" or "not
    /// available". ISO 11783-7 assigns no value of its own for this; check the value against
    /// the standard's table before showing it on a real terminal.
    InputNotAvailable,
}

impl ExitReason {
    /// The 6-bit code value.
    pub fn code(self) -> u8 {
        match self {
            Self::Clear => 0,
            Self::InputTimeout => 5,
            Self::InputNotAvailable => 40,
        }
    }
}

/// Which inputs are meant (a set of the four signals).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Hash, Serialize)]
pub struct InputSet {
    /// Hitch position.
    pub hitch_position: bool,
    /// Draft.
    pub draft: bool,
    /// Wheel-based speed.
    pub wheel_speed: bool,
    /// Ground-based speed.
    pub ground_speed: bool,
}

impl InputSet {
    /// No input.
    pub const NONE: Self = Self {
        hitch_position: false,
        draft: false,
        wheel_speed: false,
        ground_speed: false,
    };

    /// Whether the set is empty.
    pub fn is_empty(self) -> bool {
        self == Self::NONE
    }
}

/// Internal values worth recording (`/ecu/state`).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct Diagnostics {
    /// Target the command slews to (after the deadband) [fraction of stroke].
    pub target_position: Option<f64>,
    /// Low-pass filtered draft [N].
    pub draft_filtered_n: Option<f64>,
    /// Reference draft control uses this step (fixed set-point or learned) [N].
    pub draft_reference_n: Option<f64>,
    /// Learned reference (running average of the filtered draft in work) [N].
    pub learned_reference_n: Option<f64>,
    /// Relative draft error (draft - reference) / max(reference, floor).
    pub draft_error_rel: Option<f64>,
    /// Draft integral term [fraction of stroke].
    pub draft_integral: f64,
    /// Slip computed this step from wheel and ground speed (None below the minimum speed or
    /// without valid speeds).
    pub slip: Option<f64>,
    /// Low-pass filtered slip.
    pub slip_filtered: Option<f64>,
    /// Lift slip control adds [fraction of stroke].
    pub slip_lift: f64,
    /// Whether slip control is engaged (hysteresis state).
    pub slip_engaged: bool,
    /// Engine speed reference (the filtered speed out of work, frozen in work) [rpm].
    pub engine_speed_reference_rpm: Option<f64>,
    /// Relative engine droop (reference - filtered speed) / reference.
    pub engine_droop: Option<f64>,
    /// Lift the engine-droop term adds [fraction of stroke].
    pub engine_lift: f64,
}

/// Everything the controller returns from one step. Serialises (serde) to one flat-ish JSON
/// object for `/ecu/state`; add `exit_code` from [`ExitReason::code`] if the number is wanted.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ControllerOutputs {
    /// Rear hitch position command [fraction of stroke, 0..1] (SPN 1875); `None` until the
    /// first valid hitch position has been received (nothing to hold yet).
    pub hitch_position_command: Option<f64>,
    /// Controller state.
    pub state: ControllerState,
    /// Exit/reason code (SPN 5819 numbering).
    pub exit_reason: ExitReason,
    /// Required inputs that are stale or not available this step.
    pub missing_inputs: InputSet,
    /// Internal values for recording.
    pub diagnostics: Diagnostics,
    /// Ride control's demanded hitch velocity [fraction of stroke/s], including its centring
    /// term: `Some` in transport with ride control on and both draft and hitch position
    /// usable. The valve output turns it into a valve demand
    /// ([`crate::controller::valve_command`]); a position output uses the command instead.
    pub ride_velocity_per_s: Option<f64>,
}
