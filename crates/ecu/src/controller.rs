//! The sans-IO hitch controller: `step(inputs, dt) -> outputs`.
//!
//! One step, in order:
//! 1. **Inputs.** Each signal is *usable* when its frame is at most
//!    `stale_after_periods * input_period_s` old and its value valid; the first usable hitch
//!    position initialises the command (bumpless start).
//! 2. **Filters.** Draft: first-order low-pass at `draft_filter_cutoff_hz`, exact
//!    discretisation. Slip `s = (v_wheel - v_ground) / v_wheel` (Langer 2017, slip
//!    formulation; plant-model.md section 5), computed only above `slip_min_wheel_speed_mps`
//!    of wheel speed and low-pass filtered at `slip_filter_cutoff_hz`. (The threshold is on
//!    wheel speed, not ground speed: a spinning tractor has a ground speed near zero and is
//!    exactly the case slip control is for.)
//! 3. **Phase.** `Transport` on the transport request; `Float` in float mode; otherwise work:
//!    `Lowering` when coming from transport/float/start-up, `InWork` once the command reached
//!    its target.
//! 4. **Required inputs.** Work needs the hitch position; draft if the draft share is > 0;
//!    wheel and ground speed if slip control is on. Transport and float need none. If one is
//!    stale or not available the command is held (state `HoldStale`, exit code 5 or 40) and
//!    integrators and learning freeze; everything resumes when the inputs return.
//! 5. **Slip control** (in work): engages when the filtered slip exceeds the limit, releases
//!    below `limit - slip_hysteresis`; while engaged it lifts
//!    `min(slip_gain_per_slip * (s - (limit - hysteresis)), slip_lift_max)`, i.e. in proportion
//!    to the excess over the release threshold, so the lift fades to zero exactly where slip
//!    control releases (no step on release; no chatter while slip moves inside the band).
//!    **Engine droop** (EEC1 engine speed, when usable; never required): the engine speed is
//!    low-pass filtered at `engine_speed_filter_cutoff_hz`; its reference follows it out of
//!    work and freezes in work; in work the droop `d = (ref - n_f) / ref` beyond
//!    `engine_droop_allowance` lifts `min(engine_droop_gain_per_droop (d - allowance),
//!    engine_lift_max)` (engine speed acting like extra draft, Deere EP0280376; the combined
//!    error of EP0151325). Off by default (gain 0).
//! 6. **Learned reference** (in work, slip control not engaged): during the first
//!    `draft_reference_warmup_s` of work it follows the filtered draft; then an exponential
//!    moving average with time constant `draft_reference_time_constant_s`,
//!    `r += (1 - exp(-dt/T)) (F_f - r)`. Frozen outside work.
//! 7. **Draft target.** `e = (F_f - r) / max(r, draft_reference_floor_n)`;
//!    `p_draft = clamp(p_sp + K_p e + I, p_sp, 1)`, `dI/dt = K_i e`, `I` kept in
//!    `0 ..= 1 - p_sp`. Above the reference the hitch raises; the position set-point `p_sp` caps
//!    the depth (the target never goes below it).
//! 8. **Mix.** Work target `(1 - m) p_sp + m p_draft + slip lift`, `m` = 0 (position), 1
//!    (draft) or the operator's mix; transport `transport_position`; float 0.
//!    **Ride control** (transport, `ride_control_gain_per_s` K > 0, draft usable): with the
//!    draft's slow mean `F_m` (low-pass at `ride_control_mean_cutoff_hz`) and
//!    `e = (F - F_m) / ride_control_force_scale_n`, the offset follows
//!    `dR/dt = K e - R / ride_control_leak_s`, `|R| <= ride_control_range`; the transport
//!    target is `min(transport_position, 1 - range) + R` and skips the deadband. The hitch
//!    moves at a speed proportional to the pin force's deviation: against the implement's
//!    oscillation, a damper between implement and tractor (Case US6196327, "EDC draft force
//!    based ride controller"). Without a usable draft the offset decays to 0.
//!    With the valve output the ECU commands that velocity itself: `v = K e + (c - x) /
//!    ride_control_leak_s` with the centre `c` and the measured position `x` (only back
//!    towards the centre once `|x - c| >= range`), turned into a valve demand by
//!    [`valve_command`]. Through a position loop (the tractor's servo, or the valve output's
//!    own) the offset is small against the loop's dead band and hardly moves the hitch.
//! 9. **Deadband.** The held target moves to the new target only when they differ by more than
//!    `position_deadband`.
//! 10. **Rate limits.** The command slews to the held target at most `lift_rate_per_s` up and
//!     `lower_rate_per_s` down; while lowering into work or into float the smaller of that and
//!     `lowering_into_work_rate_per_s`.

use crate::filter::LowPass;
use crate::io::{
    ControlMode, ControllerInputs, ControllerOutputs, ControllerState, Diagnostics, DraftSetpoint,
    ExitReason, HitchRequest, InputSet, Measurement, OperatorSettings,
};
use crate::params::EcuParams;

/// Rounding allowance when comparing an input's age with its timeout [s].
const STALE_TOLERANCE_S: f64 = 1e-9;

/// What the controller is doing, before the stale-input override.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Phase {
    Transport,
    Lowering,
    InWork,
    Float,
}

/// Usability of one input this step.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Usable {
    Ok(f64),
    Stale,
    NotAvailable,
}

impl Usable {
    fn of(m: Measurement, timeout_s: f64) -> Self {
        // A NaN age counts as stale too. An age equal to the timeout (up to rounding of the
        // times it was computed from) is still within it.
        if m.age_s.is_nan() || m.age_s > timeout_s + STALE_TOLERANCE_S {
            return Self::Stale;
        }
        match m.value {
            Some(v) if v.is_finite() => Self::Ok(v),
            _ => Self::NotAvailable,
        }
    }

    fn value(self) -> Option<f64> {
        match self {
            Self::Ok(v) => Some(v),
            _ => None,
        }
    }
}

/// The emulated hitch controller. See the module documentation for the control law.
#[derive(Debug, Clone)]
pub struct HitchController {
    params: EcuParams,
    phase: Option<Phase>,
    command: Option<f64>,
    held_target: f64,
    draft_filter: LowPass,
    slip_filter: LowPass,
    learned_reference_n: Option<f64>,
    learned_time_s: f64,
    draft_integral: f64,
    slip_engaged: bool,
    ride_mean: LowPass,
    ride_offset: f64,
    engine_filter: LowPass,
    engine_reference_rpm: Option<f64>,
    /// Wheel-speed plausibility: (controller time, wheel-based distance, wheel-based speed)
    /// of each new distance frame over the check window.
    wheel_check: std::collections::VecDeque<(f64, f64, f64)>,
    /// Time since the controller started [s] (the sum of the steps' dt).
    clock_s: f64,
}

impl HitchController {
    /// A controller with these parameters, before any input (no command yet).
    pub fn new(params: EcuParams) -> Self {
        Self {
            params,
            phase: None,
            command: None,
            held_target: 0.0,
            draft_filter: LowPass::default(),
            slip_filter: LowPass::default(),
            learned_reference_n: None,
            learned_time_s: 0.0,
            draft_integral: 0.0,
            slip_engaged: false,
            ride_mean: LowPass::default(),
            ride_offset: 0.0,
            engine_filter: LowPass::default(),
            engine_reference_rpm: None,
            wheel_check: std::collections::VecDeque::new(),
            clock_s: 0.0,
        }
    }

    /// Whether the wheel-based speed disagrees with the wheel-based distance counter: over
    /// `wheel_speed_check_window_s` the mean of the speeds sent with each new distance and the
    /// counter's rate differ by more than `wheel_speed_check_tolerance_mps` (a frozen or
    /// stuck speed signal; a genuinely constant speed moves the counter at that speed). Off
    /// without a wheel distance, with the window 0, or before the window is filled.
    fn wheel_speed_implausible(&mut self, i: &ControllerInputs, timeout_s: f64) -> bool {
        let p = self.params;
        let (Usable::Ok(v), Usable::Ok(d)) = (
            Usable::of(i.wheel_speed_mps, timeout_s),
            Usable::of(i.wheel_distance_m, timeout_s),
        ) else {
            self.wheel_check.clear();
            return false;
        };
        if p.wheel_speed_check_window_s <= 0.0 {
            self.wheel_check.clear();
            return false;
        }
        if self.wheel_check.back().is_none_or(|b| b.1 != d) {
            self.wheel_check.push_back((self.clock_s, d, v));
        }
        let oldest = self.clock_s - p.wheel_speed_check_window_s;
        while self.wheel_check.len() > 2 && self.wheel_check.get(1).is_some_and(|s| s.0 <= oldest) {
            self.wheel_check.pop_front();
        }
        let (Some(&(t0, d0, _)), Some(&(t1, d1, _))) =
            (self.wheel_check.front(), self.wheel_check.back())
        else {
            return false;
        };
        let span = t1 - t0;
        if self.wheel_check.len() < 3 || span < 0.8 * p.wheel_speed_check_window_s {
            return false;
        }
        let rate = (d1 - d0) / span;
        let n = (self.wheel_check.len() - 1) as f64;
        let mean_v = self.wheel_check.iter().skip(1).map(|s| s.2).sum::<f64>() / n;
        (mean_v - rate).abs() > p.wheel_speed_check_tolerance_mps
    }

    /// The parameters in use.
    pub fn params(&self) -> &EcuParams {
        &self.params
    }

    /// The learned draft reference [N], if one has been learned.
    pub fn learned_reference_n(&self) -> Option<f64> {
        self.learned_reference_n
    }

    /// Forget the learned reference; it is learned again (with warm-up) in work.
    pub fn reset_learned_reference(&mut self) {
        self.learned_reference_n = None;
        self.learned_time_s = 0.0;
    }

    /// Advance the controller by `dt_s` seconds with these inputs. A non-finite or negative
    /// `dt_s` counts as 0 (outputs recomputed, no time passes).
    pub fn step(&mut self, inputs: &ControllerInputs, dt_s: f64) -> ControllerOutputs {
        let p = self.params;
        let dt = if dt_s.is_finite() && dt_s > 0.0 {
            dt_s
        } else {
            0.0
        };
        let op = sanitize(&inputs.operator);
        let timeout_s = p.stale_after_periods * p.input_period_s;
        let position = Usable::of(inputs.hitch_position, timeout_s);
        let draft = Usable::of(inputs.draft_n, timeout_s);
        self.clock_s += dt;
        let wheel = if self.wheel_speed_implausible(inputs, timeout_s) {
            Usable::NotAvailable
        } else {
            Usable::of(inputs.wheel_speed_mps, timeout_s)
        };
        let ground = Usable::of(inputs.ground_speed_mps, timeout_s);
        let engine = Usable::of(inputs.engine_speed_rpm, timeout_s);

        // 1. Bumpless start from the first usable position. The command starts there and
        // slews from the next step on: the `dt` of this step covers time before any position
        // was known, and slewing over it would move the command faster than the rate limits
        // from the moment it started (seen when an adapter's step comes late).
        let mut slew_dt = dt;
        if self.command.is_none()
            && let Some(pos) = position.value()
        {
            let pos = pos.clamp(0.0, 1.0);
            self.command = Some(pos);
            self.held_target = pos;
            slew_dt = 0.0;
        }

        // 2. Filters run on whatever is usable, also while holding.
        let draft_f = draft.value().map(|f| {
            self.draft_filter
                .update(f, dt, LowPass::tau_of_cutoff_s(p.draft_filter_cutoff_hz))
        });
        let slip = match (wheel.value(), ground.value()) {
            (Some(vw), Some(vg)) if vw >= p.slip_min_wheel_speed_mps && vw > 0.0 => {
                Some((vw - vg) / vw)
            }
            _ => None,
        };
        let slip_f = match slip {
            Some(s) => Some(self.slip_filter.update(
                s,
                dt,
                LowPass::tau_of_cutoff_s(p.slip_filter_cutoff_hz),
            )),
            None => {
                self.slip_filter.reset();
                None
            }
        };

        let engine_f = match engine.value() {
            Some(n) if n > 0.0 => Some(self.engine_filter.update(
                n,
                dt,
                LowPass::tau_of_cutoff_s(p.engine_speed_filter_cutoff_hz),
            )),
            _ => {
                self.engine_filter.reset();
                None
            }
        };

        // 3. Phase.
        let phase = match (op.request, op.mode) {
            (HitchRequest::Transport, _) => Phase::Transport,
            (HitchRequest::Work, ControlMode::Float) => Phase::Float,
            (HitchRequest::Work, _) => match self.phase {
                Some(Phase::InWork) => Phase::InWork,
                _ => Phase::Lowering,
            },
        };
        if matches!(phase, Phase::Transport | Phase::Float) {
            self.draft_integral = 0.0;
            self.slip_engaged = false;
        }

        // 4. Required inputs.
        let mix = match op.mode {
            ControlMode::Position | ControlMode::Float => 0.0,
            ControlMode::Draft => 1.0,
            ControlMode::Mixed => op.mix,
        };
        let working = matches!(phase, Phase::Lowering | Phase::InWork);
        let needed = InputSet {
            hitch_position: working || self.command.is_none(),
            draft: working && mix > 0.0,
            wheel_speed: working && op.slip_limit.is_some(),
            ground_speed: working && op.slip_limit.is_some(),
        };
        let bad = |need: bool, u: Usable| need && !matches!(u, Usable::Ok(_));
        let missing = InputSet {
            hitch_position: bad(needed.hitch_position, position),
            draft: bad(needed.draft, draft),
            wheel_speed: bad(needed.wheel_speed, wheel),
            ground_speed: bad(needed.ground_speed, ground),
        };
        let mut diagnostics = Diagnostics {
            target_position: self.command.map(|_| self.held_target),
            draft_filtered_n: draft_f.or(self.draft_filter.value()),
            draft_reference_n: None,
            learned_reference_n: self.learned_reference_n,
            draft_error_rel: None,
            draft_integral: self.draft_integral,
            slip,
            slip_filtered: slip_f,
            slip_lift: 0.0,
            slip_engaged: self.slip_engaged,
            engine_speed_reference_rpm: self.engine_reference_rpm,
            engine_droop: None,
            engine_lift: 0.0,
        };
        let Some(mut command) = self.command else {
            return self.hold(missing, position, draft, wheel, ground, diagnostics);
        };
        if !missing.is_empty() {
            return self.hold(missing, position, draft, wheel, ground, diagnostics);
        }

        // 5. Slip control.
        let in_work = phase == Phase::InWork;
        let mut slip_lift = 0.0;
        match (in_work, op.slip_limit, slip_f) {
            (true, Some(limit), Some(s)) => {
                let release = (limit - p.slip_hysteresis).max(0.0);
                if s > limit {
                    self.slip_engaged = true;
                } else if s < release {
                    self.slip_engaged = false;
                }
                if self.slip_engaged {
                    slip_lift = (p.slip_gain_per_slip * (s - release)).clamp(0.0, p.slip_lift_max);
                }
            }
            _ => self.slip_engaged = false,
        }

        // 5b. Engine droop: the reference follows the filtered engine speed out of work (no
        // load at the headland) and freezes in work; a droop beyond the allowance lifts like
        // extra draft (EP0280376), in proportion to the excess.
        let mut engine_lift = 0.0;
        if let Some(n) = engine_f {
            if !in_work || self.engine_reference_rpm.is_none() {
                self.engine_reference_rpm = Some(n);
            }
            if let Some(r) = self.engine_reference_rpm.filter(|r| *r > 0.0) {
                let droop = (r - n) / r;
                diagnostics.engine_droop = Some(droop);
                if in_work {
                    engine_lift = (p.engine_droop_gain_per_droop
                        * (droop - p.engine_droop_allowance))
                        .clamp(0.0, p.engine_lift_max);
                }
            }
        }
        diagnostics.engine_speed_reference_rpm = self.engine_reference_rpm;

        // 6. Learned reference.
        if in_work
            && !self.slip_engaged
            && let Some(f) = draft_f
        {
            let r = match self.learned_reference_n {
                Some(r) if self.learned_time_s >= p.draft_reference_warmup_s => {
                    r + (1.0 - (-dt / p.draft_reference_time_constant_s).exp()) * (f - r)
                }
                _ => f,
            };
            self.learned_reference_n = Some(r);
            self.learned_time_s += dt;
        }

        // 7. Draft target.
        let sp = op.position_setpoint;
        let reference = match op.draft_setpoint {
            DraftSetpoint::Fixed { draft_n } => Some(draft_n),
            DraftSetpoint::Learned => self.learned_reference_n,
        };
        let mut p_draft = sp;
        if mix > 0.0
            && let (Some(f), Some(r)) = (draft_f, reference)
        {
            let e = (f - r) / r.max(p.draft_reference_floor_n);
            if in_work {
                self.draft_integral = (self.draft_integral
                    + p.draft_integral_gain_per_ref_s * e * dt)
                    .clamp(0.0, 1.0 - sp);
            }
            p_draft = (sp + p.draft_gain_per_ref * e + self.draft_integral).clamp(sp, 1.0);
            diagnostics.draft_error_rel = Some(e);
        }
        diagnostics.draft_reference_n = reference;

        // 8. Mix (and ride control in transport).
        let ride = phase == Phase::Transport && p.ride_control_gain_per_s > 0.0;
        let ride_centre = p.transport_position.min(1.0 - p.ride_control_range);
        let mut ride_velocity = None;
        if ride {
            if let Some(f) = draft.value() {
                let mean = self.ride_mean.update(
                    f,
                    dt,
                    LowPass::tau_of_cutoff_s(p.ride_control_mean_cutoff_hz),
                );
                let e = (f - mean) / p.ride_control_force_scale_n;
                let rate = p.ride_control_gain_per_s * e;
                self.ride_offset += (rate - self.ride_offset / p.ride_control_leak_s) * dt;
                ride_velocity = position.value().map(|x| {
                    let v = rate + (ride_centre - x) / p.ride_control_leak_s;
                    if x >= ride_centre + p.ride_control_range {
                        v.min(0.0)
                    } else if x <= ride_centre - p.ride_control_range {
                        v.max(0.0)
                    } else {
                        v
                    }
                });
            } else {
                self.ride_offset -= self.ride_offset * (dt / p.ride_control_leak_s).min(1.0);
            }
            self.ride_offset = self
                .ride_offset
                .clamp(-p.ride_control_range, p.ride_control_range);
        } else {
            self.ride_offset = 0.0;
            self.ride_mean.reset();
        }
        let target = match phase {
            Phase::Transport if ride => (ride_centre + self.ride_offset).clamp(0.0, 1.0),
            Phase::Transport => p.transport_position,
            Phase::Float => 0.0,
            Phase::Lowering | Phase::InWork => {
                ((1.0 - mix) * sp + mix * p_draft + slip_lift + engine_lift).clamp(0.0, 1.0)
            }
        };

        // 9. Deadband (not for ride control: it moves by small amounts all the time).
        if ride || (target - self.held_target).abs() > p.position_deadband {
            self.held_target = target;
        }

        // 10. Rate limits.
        let lower_rate = match phase {
            Phase::Lowering | Phase::Float => {
                p.lower_rate_per_s.min(p.lowering_into_work_rate_per_s)
            }
            Phase::Transport | Phase::InWork => p.lower_rate_per_s,
        };
        command +=
            (self.held_target - command).clamp(-lower_rate * slew_dt, p.lift_rate_per_s * slew_dt);
        if (self.held_target - command).abs() <= 1e-12 {
            command = self.held_target;
        }
        let phase = if phase == Phase::Lowering && command <= self.held_target {
            Phase::InWork
        } else {
            phase
        };
        self.command = Some(command);
        self.phase = Some(phase);

        diagnostics.target_position = Some(self.held_target);
        diagnostics.learned_reference_n = self.learned_reference_n;
        diagnostics.draft_integral = self.draft_integral;
        diagnostics.slip_lift = slip_lift;
        diagnostics.engine_lift = engine_lift;
        diagnostics.slip_engaged = self.slip_engaged;
        let state = match phase {
            Phase::Transport => ControllerState::Transport,
            Phase::Lowering => ControllerState::Lowering,
            Phase::InWork if self.slip_engaged => ControllerState::SlipLift,
            Phase::InWork => ControllerState::InWork,
            Phase::Float => ControllerState::Float,
        };
        ControllerOutputs {
            hitch_position_command: Some(command),
            state,
            exit_reason: ExitReason::Clear,
            missing_inputs: InputSet::NONE,
            diagnostics,
            ride_velocity_per_s: ride_velocity,
        }
    }

    /// Hold the command (possibly none yet) and report why.
    fn hold(
        &self,
        missing: InputSet,
        position: Usable,
        draft: Usable,
        wheel: Usable,
        ground: Usable,
        diagnostics: Diagnostics,
    ) -> ControllerOutputs {
        let timed_out = [
            (missing.hitch_position, position),
            (missing.draft, draft),
            (missing.wheel_speed, wheel),
            (missing.ground_speed, ground),
        ]
        .iter()
        .any(|&(m, u)| m && u == Usable::Stale);
        let exit_reason = if timed_out {
            ExitReason::InputTimeout
        } else {
            ExitReason::InputNotAvailable
        };
        ControllerOutputs {
            hitch_position_command: self.command,
            state: ControllerState::HoldStale,
            exit_reason,
            missing_inputs: missing,
            diagnostics,
            ride_velocity_per_s: None,
        }
    }
}

/// Operator settings clamped into range; NaN falls back to the safe side.
fn sanitize(op: &OperatorSettings) -> OperatorSettings {
    let clamp01 = |x: f64, nan: f64| if x.is_nan() { nan } else { x.clamp(0.0, 1.0) };
    OperatorSettings {
        mode: op.mode,
        position_setpoint: clamp01(op.position_setpoint, 1.0),
        draft_setpoint: match op.draft_setpoint {
            DraftSetpoint::Fixed { draft_n } if draft_n.is_finite() && draft_n > 0.0 => {
                DraftSetpoint::Fixed { draft_n }
            }
            _ => DraftSetpoint::Learned,
        },
        mix: clamp01(op.mix, 0.0),
        slip_limit: op.slip_limit.filter(|s| s.is_finite() && *s > 0.0),
        request: op.request,
    }
}

/// The valve command of the ECU's own position loop (valve output, the map's
/// `hitch_command = "valve"`): u = clamp(valve_gain_per_fraction (command - measured), -1, 1),
/// 0 inside `valve_deadband_fraction`, and 0 (valve closed) while there is no command or no
/// measured position: a valve demand is never held blind.
///
/// With ride control's demanded velocity `v` ([`ControllerOutputs::ride_velocity_per_s`])
/// the position loop is out of the way: the flow fraction is `s = v / valve_raise_rate_per_s`
/// (or `valve_lower_rate_per_s` for v < 0), clamped to 1, and the demand
/// `sign(s) (c + |s| (1 - c))` with `c = valve_deadband_compensation`, so that the valve opens
/// past its overlap. The hitch then moves at a velocity in proportion to the pin force's
/// deviation, a damper between implement and tractor, without the position loop's dead band
/// (issue 14: through a position loop's 1 % dead band the ride offset hardly moves the hitch).
pub fn valve_command(
    params: &EcuParams,
    command: Option<f64>,
    measured: Option<f64>,
    ride_velocity_per_s: Option<f64>,
) -> f64 {
    match (command, measured) {
        (Some(c), Some(x)) if c.is_finite() && x.is_finite() => {
            if let Some(v) = ride_velocity_per_s.filter(|v| v.is_finite()) {
                return ride_valve_demand(params, v);
            }
            let e = c - x;
            if e.abs() <= params.valve_deadband_fraction {
                0.0
            } else {
                (params.valve_gain_per_fraction * e).clamp(-1.0, 1.0)
            }
        }
        _ => 0.0,
    }
}

/// The valve demand for ride control's hitch velocity `v` (see [`valve_command`]).
fn ride_valve_demand(params: &EcuParams, v: f64) -> f64 {
    let full = if v >= 0.0 {
        params.valve_raise_rate_per_s
    } else {
        params.valve_lower_rate_per_s
    };
    let s = (v / full).clamp(-1.0, 1.0);
    if s == 0.0 {
        return 0.0;
    }
    let c = params.valve_deadband_compensation.clamp(0.0, 1.0);
    s.signum() * (c + s.abs() * (1.0 - c))
}
