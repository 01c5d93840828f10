//! The controller against analytic expectations computed from its parameters.
//!
//! A "perfect actuator" feeds the last command back as the measured position, so what is tested
//! is the controller's own law: rate limits, deadband, draft and slip gains, filters.

use std::f64::consts::TAU;

use hitchbench_ecu::{
    ControlMode, ControllerInputs, ControllerOutputs, ControllerState, DraftSetpoint, EcuParams,
    ExitReason, HitchController, HitchRequest, Measurement, OperatorSettings,
};

const DT: f64 = 0.01;

fn op(mode: ControlMode, sp: f64) -> OperatorSettings {
    OperatorSettings {
        mode,
        position_setpoint: sp,
        draft_setpoint: DraftSetpoint::Fixed { draft_n: 30_000.0 },
        mix: 0.5,
        slip_limit: None,
        request: HitchRequest::Work,
    }
}

/// Controller plus a perfect actuator and fresh sensor values.
struct Rig {
    ctl: HitchController,
    position: f64,
    draft_n: f64,
    wheel_mps: f64,
    ground_mps: f64,
    op: OperatorSettings,
    t_s: f64,
}

impl Rig {
    fn new(params: EcuParams, op: OperatorSettings, position: f64) -> Self {
        Self {
            ctl: HitchController::new(params),
            position,
            draft_n: 30_000.0,
            wheel_mps: 2.0,
            ground_mps: 2.0,
            op,
            t_s: 0.0,
        }
    }

    fn inputs(&self) -> ControllerInputs {
        ControllerInputs {
            hitch_position: Measurement::fresh(self.position),
            draft_n: Measurement::fresh(self.draft_n),
            wheel_speed_mps: Measurement::fresh(self.wheel_mps),
            ground_speed_mps: Measurement::fresh(self.ground_mps),
            engine_speed_rpm: Measurement::missing(),
            wheel_distance_m: Measurement::missing(),
            operator: self.op,
        }
    }

    fn step_with(&mut self, inputs: &ControllerInputs) -> ControllerOutputs {
        let out = self.ctl.step(inputs, DT);
        if let Some(c) = out.hitch_position_command {
            self.position = c;
        }
        self.t_s += DT;
        out
    }

    fn step(&mut self) -> ControllerOutputs {
        let i = self.inputs();
        self.step_with(&i)
    }

    /// Run `seconds`, returning every output.
    fn run(&mut self, seconds: f64) -> Vec<ControllerOutputs> {
        let n = (seconds / DT).round() as usize;
        (0..n).map(|_| self.step()).collect()
    }

    fn slip(&mut self, slip: f64) {
        self.ground_mps = self.wheel_mps * (1.0 - slip);
    }
}

fn cmd(o: &ControllerOutputs) -> f64 {
    o.hitch_position_command.expect("command")
}

/// Largest rise and fall of the command per second over a run.
fn slopes(start: f64, outs: &[ControllerOutputs]) -> (f64, f64) {
    let mut prev = start;
    let (mut up, mut down) = (0.0_f64, 0.0_f64);
    for o in outs {
        let c = cmd(o);
        up = up.max((c - prev) / DT);
        down = down.max((prev - c) / DT);
        prev = c;
    }
    (up, down)
}

/// Time after which the command stays within `band` of `target`.
fn settle_time_s(outs: &[ControllerOutputs], target: f64, band: f64) -> f64 {
    let last_out = outs
        .iter()
        .rposition(|o| (cmd(o) - target).abs() > band)
        .map_or(0, |i| i + 1);
    (last_out + 1) as f64 * DT
}

#[test]
fn position_step_settles_within_deadband_no_faster_than_the_rate_limits() {
    let params = EcuParams {
        lift_rate_per_s: 0.4,
        lower_rate_per_s: 0.25,
        position_deadband: 0.01,
        ..EcuParams::default()
    };
    let mut rig = Rig::new(params, op(ControlMode::Position, 0.3), 0.3);
    let first = rig.step();
    assert_eq!(
        cmd(&first),
        0.3,
        "bumpless start from the measured position"
    );
    assert_eq!(first.state, ControllerState::InWork);

    for (target, rate) in [(0.7, 0.4), (0.2, 0.25)] {
        let start = rig.position;
        rig.op.position_setpoint = target;
        let outs = rig.run(4.0);
        let (up, down) = slopes(start, &outs);
        assert!(up <= params.lift_rate_per_s * (1.0 + 1e-9), "rise {up}/s");
        assert!(
            down <= params.lower_rate_per_s * (1.0 + 1e-9),
            "fall {down}/s"
        );
        let step = (target - start).abs();
        // Settled = inside the deadband from then on. It cannot happen before the rate limit
        // has covered step - deadband, and with a step larger than the deadband the command
        // ends on the set-point, after step / rate (plus one sample of rounding).
        let t = settle_time_s(&outs, target, params.position_deadband);
        assert!(
            t >= (step - params.position_deadband) / rate - 1e-9,
            "{t} s"
        );
        let t_exact = settle_time_s(&outs, target, 1e-12);
        assert!(t_exact <= step / rate + DT + 1e-9, "{t_exact} s");
        assert!(t_exact >= step / rate - 1e-9, "{t_exact} s");
        assert_eq!(cmd(outs.last().unwrap()), target);
        assert!(outs.iter().all(|o| o.state == ControllerState::InWork));
    }

    // A step smaller than the deadband does not move the command; it stays within the band.
    rig.op.position_setpoint = 0.2 + 0.6 * params.position_deadband;
    let outs = rig.run(2.0);
    assert!(outs.iter().all(|o| cmd(o) == 0.2));
    assert!((0.2 - rig.op.position_setpoint).abs() <= params.position_deadband);
}

#[test]
fn lowering_into_work_obeys_the_lowering_speed_limit() {
    let params = EcuParams::default();
    let mut o = op(ControlMode::Position, 0.2);
    o.request = HitchRequest::Transport;
    let mut rig = Rig::new(params, o, 1.0);
    let outs = rig.run(1.0);
    assert!(outs.iter().all(|o| o.state == ControllerState::Transport));
    assert_eq!(rig.position, 1.0);

    rig.op.request = HitchRequest::Work;
    let outs = rig.run(5.0);
    let rate = params
        .lowering_into_work_rate_per_s
        .min(params.lower_rate_per_s);
    let (_, down) = slopes(1.0, &outs);
    assert!(down <= rate * (1.0 + 1e-9), "fall {down}/s > {rate}/s");
    let t = settle_time_s(&outs, 0.2, 1e-12);
    let expected = 0.8 / rate;
    assert!(
        t >= expected - 1e-9 && t <= expected + DT + 1e-9,
        "{t} s vs {expected} s"
    );
    // Lowering until the target is reached, then in work.
    let reached = (t / DT).round() as usize - 1;
    assert!(
        outs[..reached]
            .iter()
            .all(|o| o.state == ControllerState::Lowering)
    );
    assert!(
        outs[reached..]
            .iter()
            .all(|o| o.state == ControllerState::InWork)
    );
}

#[test]
fn transport_raises_at_the_lift_rate_and_float_drops_fully() {
    let params = EcuParams {
        transport_position: 0.9,
        ..EcuParams::default()
    };
    let mut rig = Rig::new(params, op(ControlMode::Position, 0.3), 0.3);
    rig.run(1.0);
    rig.op.request = HitchRequest::Transport;
    let outs = rig.run(3.0);
    let (up, _) = slopes(0.3, &outs);
    assert!(up <= params.lift_rate_per_s * (1.0 + 1e-9));
    let t = settle_time_s(&outs, 0.9, 1e-12);
    assert!((t - 0.6 / params.lift_rate_per_s).abs() <= DT + 1e-9, "{t}");
    assert!(outs.iter().all(|o| o.state == ControllerState::Transport));

    rig.op.request = HitchRequest::Work;
    rig.op.mode = ControlMode::Float;
    let outs = rig.run(5.0);
    let (_, down) = slopes(0.9, &outs);
    assert!(down <= params.lowering_into_work_rate_per_s * (1.0 + 1e-9));
    assert_eq!(rig.position, 0.0, "float: commanded fully down");
    assert!(outs.iter().all(|o| o.state == ControllerState::Float));
}

fn draft_params() -> EcuParams {
    EcuParams {
        position_deadband: 0.0,
        draft_gain_per_ref: 0.5,
        draft_integral_gain_per_ref_s: 0.0,
        ..EcuParams::default()
    }
}

#[test]
fn draft_above_the_set_point_lifts_by_the_proportional_amount() {
    for gain in [0.5, 1.0] {
        let params = EcuParams {
            draft_gain_per_ref: gain,
            ..draft_params()
        };
        let mut rig = Rig::new(params, op(ControlMode::Draft, 0.3), 0.3);
        // Below the set-point the set-point caps the depth: the command stays at it.
        rig.draft_n = 25_000.0;
        let outs = rig.run(5.0);
        assert!(outs.iter().all(|o| cmd(o) == 0.3));
        // 36 kN against 30 kN: relative error 0.2, steady lift gain * 0.2.
        rig.draft_n = 36_000.0;
        let outs = rig.run(10.0);
        let expected = 0.3 + gain * 6_000.0 / 30_000.0;
        assert!(
            (rig.position - expected).abs() < 1e-9,
            "{} vs {expected}",
            rig.position
        );
        assert!(outs.iter().all(|o| cmd(o) <= expected + 1e-12));
        let d = outs.last().unwrap().diagnostics;
        assert!((d.draft_filtered_n.unwrap() - 36_000.0).abs() < 1e-6);
        assert_eq!(d.draft_reference_n, Some(30_000.0));
    }
}

#[test]
fn draft_response_follows_the_filter_time_constant() {
    // Gain small enough that no rate limit is touched: the command is sp + K (F_f - F_r)/F_r
    // with F_f the first-order filter's exact step response.
    let params = EcuParams {
        draft_gain_per_ref: 0.2,
        draft_filter_cutoff_hz: 0.5,
        ..draft_params()
    };
    let mut rig = Rig::new(params, op(ControlMode::Draft, 0.3), 0.3);
    rig.run(1.0);
    rig.draft_n = 39_000.0;
    let tau = 1.0 / (TAU * 0.5);
    for k in 1..=300 {
        rig.step();
        let t = k as f64 * DT;
        let f = 30_000.0 + 9_000.0 * (1.0 - (-t / tau).exp());
        let expected = 0.3 + 0.2 * (f - 30_000.0) / 30_000.0;
        assert!((rig.position - expected).abs() < 1e-9, "t {t}");
    }
}

#[test]
fn draft_integral_grows_at_ki_times_error_and_is_capped() {
    let params = EcuParams {
        draft_integral_gain_per_ref_s: 0.05,
        ..draft_params()
    };
    let mut rig = Rig::new(params, op(ControlMode::Draft, 0.3), 0.3);
    rig.draft_n = 33_000.0; // relative error 0.1
    let outs = rig.run(10.0);
    let i = |k: usize| outs[k].diagnostics.draft_integral;
    let slope = (i(800) - i(300)) / (5.0);
    assert!((slope - 0.05 * 0.1).abs() < 1e-9, "{slope}");
    // Command = sp + Kp e + I.
    let expected = 0.3 + 0.5 * 0.1 + i(999);
    assert!((rig.position - expected).abs() < 1e-9);
    // Long enough and the integral stops at 1 - sp (anti-windup), the command at 1.
    let outs = rig.run(200.0);
    let last = outs.last().unwrap();
    assert!((last.diagnostics.draft_integral - 0.7).abs() < 1e-12);
    assert_eq!(cmd(last), 1.0);
}

#[test]
fn mixed_mode_interpolates_between_position_and_draft() {
    for (mode, mix, share) in [
        (ControlMode::Position, 0.9, 0.0),
        (ControlMode::Mixed, 0.0, 0.0),
        (ControlMode::Mixed, 0.25, 0.25),
        (ControlMode::Mixed, 0.5, 0.5),
        (ControlMode::Mixed, 1.0, 1.0),
        (ControlMode::Draft, 0.1, 1.0),
    ] {
        let mut o = op(mode, 0.3);
        o.mix = mix;
        let mut rig = Rig::new(draft_params(), o, 0.3);
        rig.draft_n = 36_000.0;
        rig.run(10.0);
        // Position target 0.3, draft target 0.3 + 0.5 * 0.2 = 0.4.
        let expected = (1.0 - share) * 0.3 + share * 0.4;
        assert!(
            (rig.position - expected).abs() < 1e-9,
            "{mode:?} mix {mix}: {} vs {expected}",
            rig.position
        );
    }
}

fn learned_params() -> EcuParams {
    EcuParams {
        draft_reference_time_constant_s: 5.0,
        draft_reference_warmup_s: 3.0,
        draft_filter_cutoff_hz: 2.0,
        ..draft_params()
    }
}

#[test]
fn learned_reference_converges_to_the_mean_draft() {
    let params = learned_params();
    let mut o = op(ControlMode::Draft, 0.3);
    o.draft_setpoint = DraftSetpoint::Learned;
    let mut rig = Rig::new(params, o, 0.3);
    let (mean, amp, f_hz) = (30_000.0, 5_000.0, 0.5);
    let mut worst = 0.0_f64;
    for k in 0..8_000 {
        let t = k as f64 * DT;
        rig.draft_n = mean + amp * (TAU * f_hz * t).sin();
        let out = rig.step();
        if t >= 70.0 {
            worst = worst.max((out.diagnostics.learned_reference_n.unwrap() - mean).abs());
        }
    }
    // Residual ripple of the sine through the draft filter and the moving average:
    // A |H_lp(f)| |H_ema(f)|, |H(f)| = 1 / sqrt(1 + (2 pi f tau)^2).
    let h = |tau: f64| 1.0 / (1.0 + (TAU * f_hz * tau).powi(2)).sqrt();
    let bound = amp * h(1.0 / (TAU * 2.0)) * h(5.0);
    assert!(worst > 0.5 * bound, "ripple {worst} N, bound {bound} N");
    assert!(worst <= 1.05 * bound, "ripple {worst} N, bound {bound} N");
}

#[test]
fn learned_reference_is_an_ema_after_warm_up_and_frozen_outside_work() {
    // A fast draft filter so the moving average sees (nearly) the raw step; the cascade of the
    // two first-order lags is compared with its analytic step response.
    let params = EcuParams {
        draft_filter_cutoff_hz: 20.0,
        ..learned_params()
    };
    let mut o = op(ControlMode::Draft, 0.3);
    o.draft_setpoint = DraftSetpoint::Learned;
    let mut rig = Rig::new(params, o, 0.3);
    // During warm-up the reference follows the draft: no draft action.
    rig.draft_n = 20_000.0;
    let outs = rig.run(1.0);
    rig.draft_n = 30_000.0;
    let outs2 = rig.run(4.0);
    assert!(outs.iter().chain(&outs2).all(|o| cmd(o) == 0.3));
    assert!((rig.ctl.learned_reference_n().unwrap() - 30_000.0).abs() < 1e-6);

    rig.draft_n = 40_000.0;
    let (t1, t2) = (1.0 / (TAU * 20.0), 5.0);
    for k in 1..=2_000 {
        let out = rig.step();
        let t = k as f64 * DT;
        let y = 1.0 - (t2 * (-t / t2).exp() - t1 * (-t / t1).exp()) / (t2 - t1);
        let expected = 30_000.0 + 10_000.0 * y;
        let r = out.diagnostics.learned_reference_n.unwrap();
        assert!(
            (r - expected).abs() < 0.005 * 10_000.0,
            "t {t}: {r} vs {expected}"
        );
    }

    // Raised to transport: the reference freezes whatever the draft does.
    let before = rig.ctl.learned_reference_n().unwrap();
    rig.op.request = HitchRequest::Transport;
    rig.draft_n = 5_000.0;
    let outs = rig.run(10.0);
    assert!(
        outs.iter()
            .all(|o| o.diagnostics.learned_reference_n == Some(before))
    );
    // Back into work: no new warm-up, the draft control acts against the kept reference.
    rig.op.request = HitchRequest::Work;
    rig.draft_n = before * 1.2;
    let outs = rig.run(20.0);
    assert!(outs.iter().any(|o| o.state == ControllerState::Lowering));
    let r = rig.ctl.learned_reference_n().unwrap();
    let e = (rig.draft_n - r) / r;
    assert!(e > 0.0);
    assert!((rig.position - (0.3 + 0.5 * e)).abs() < 1e-9);
}

fn slip_params() -> EcuParams {
    EcuParams {
        position_deadband: 0.0,
        slip_gain_per_slip: 2.0,
        slip_hysteresis: 0.03,
        slip_filter_cutoff_hz: 20.0,
        slip_lift_max: 0.4,
        slip_min_wheel_speed_mps: 0.5,
        ..EcuParams::default()
    }
}

fn slip_op() -> OperatorSettings {
    let mut o = op(ControlMode::Position, 0.3);
    o.slip_limit = Some(0.15);
    o
}

#[test]
fn slip_above_the_limit_lifts_in_proportion_to_the_excess() {
    let p = slip_params();
    let mut rig = Rig::new(p, slip_op(), 0.3);
    rig.slip(0.10);
    let outs = rig.run(3.0);
    assert!(outs.iter().all(|o| o.state == ControllerState::InWork));
    assert_eq!(rig.position, 0.3);
    let s = outs.last().unwrap().diagnostics.slip.unwrap();
    assert!((s - 0.10).abs() < 1e-12, "slip from speeds: {s}");

    let release = 0.15 - 0.03;
    let mut lifts = Vec::new();
    for slip in [0.20, 0.25, 0.30] {
        rig.slip(slip);
        let out = *rig.run(3.0).last().unwrap();
        assert_eq!(out.state, ControllerState::SlipLift);
        let expected = 2.0 * (slip - release);
        assert!((out.diagnostics.slip_lift - expected).abs() < 1e-9);
        assert!((rig.position - (0.3 + expected)).abs() < 1e-9);
        lifts.push(out.diagnostics.slip_lift);
    }
    // Proportional: equal slip increments give equal lift increments of gain * increment.
    assert!((lifts[1] - lifts[0] - 2.0 * 0.05).abs() < 1e-9);
    assert!((lifts[2] - lifts[1] - 2.0 * 0.05).abs() < 1e-9);
    // Capped at slip_lift_max.
    rig.slip(0.6);
    rig.run(3.0);
    assert!((rig.position - (0.3 + 0.4)).abs() < 1e-9);
}

#[test]
fn slip_hysteresis_holds_while_slip_moves_inside_the_band() {
    let p = slip_params();
    let mut rig = Rig::new(p, slip_op(), 0.3);
    // Band [0.12, 0.15]: oscillate inside it at 0.2 Hz.
    let wobble = |rig: &mut Rig| -> Vec<ControllerOutputs> {
        (0..2_000)
            .map(|k| {
                let t = k as f64 * DT;
                rig.slip(0.135 + 0.01 * (TAU * 0.2 * t).sin());
                rig.step()
            })
            .collect()
    };
    // Never above the limit: slip control never engages.
    let outs = wobble(&mut rig);
    assert!(outs.iter().all(|o| o.state == ControllerState::InWork));
    assert_eq!(rig.position, 0.3);
    // Once engaged it stays engaged inside the band, lift continuous and small.
    rig.slip(0.2);
    rig.run(2.0);
    let outs = wobble(&mut rig);
    assert!(outs.iter().all(|o| o.state == ControllerState::SlipLift));
    for o in &outs {
        let s = o.diagnostics.slip_filtered.unwrap();
        assert!((o.diagnostics.slip_lift - 2.0 * (s - 0.12)).abs() < 1e-9);
    }
    let (up, down) = slopes(cmd(&outs[0]), &outs[1..]);
    assert!(up <= p.lift_rate_per_s + 1e-9 && down <= p.lower_rate_per_s + 1e-9);
    // Below the release threshold it releases, and the command returns to the set-point.
    rig.slip(0.10);
    let outs = rig.run(3.0);
    assert!(
        outs[10..]
            .iter()
            .all(|o| o.state == ControllerState::InWork)
    );
    assert_eq!(rig.position, 0.3);
}

#[test]
fn slip_control_is_off_below_the_minimum_wheel_speed() {
    let mut rig = Rig::new(slip_params(), slip_op(), 0.3);
    rig.wheel_mps = 0.4;
    rig.ground_mps = 0.0; // would be 100 % slip
    let outs = rig.run(3.0);
    assert!(outs.iter().all(|o| o.state == ControllerState::InWork
        && o.diagnostics.slip.is_none()
        && o.diagnostics.slip_lift == 0.0));
    assert_eq!(rig.position, 0.3);
    // Just above the threshold the same speeds do lift.
    rig.wheel_mps = 0.6;
    rig.run(3.0);
    assert!((rig.position - (0.3 + 0.4)).abs() < 1e-9);
}

#[test]
fn stale_draft_holds_the_command_sets_the_code_and_resumes() {
    let p = draft_params();
    let timeout = p.stale_after_periods * p.input_period_s;
    let mut rig = Rig::new(p, op(ControlMode::Draft, 0.3), 0.3);
    rig.draft_n = 36_000.0;
    rig.run(5.0);
    let held = rig.position;
    assert!((held - 0.4).abs() < 1e-9);
    // Draft frames stop; the operator moves the set-point meanwhile.
    rig.op.position_setpoint = 0.6;
    let mut last_ok_age = 0.0;
    let mut outs = Vec::new();
    for k in 1..=100 {
        let age = k as f64 * DT;
        let mut i = rig.inputs();
        i.draft_n = Measurement::aged(36_000.0, age);
        let o = rig.step_with(&i);
        if o.state != ControllerState::HoldStale {
            last_ok_age = age;
        }
        outs.push((age, o));
    }
    // Up to the timeout the controller keeps working (moving towards the new set-point) ...
    assert!((last_ok_age - timeout).abs() < 1e-9, "{last_ok_age}");
    for (age, o) in &outs {
        if *age > timeout + 1e-9 {
            // ... after it, it holds and says why.
            assert_eq!(o.state, ControllerState::HoldStale);
            assert_eq!(o.exit_reason, ExitReason::InputTimeout);
            assert_eq!(o.exit_reason.code(), 5);
            assert!(o.missing_inputs.draft && !o.missing_inputs.hitch_position);
        } else {
            assert_eq!(o.exit_reason, ExitReason::Clear);
        }
    }
    let at_timeout = outs
        .iter()
        .find(|(a, _)| *a > timeout + 1e-9)
        .map(|(_, o)| cmd(o))
        .unwrap();
    assert!(
        outs.iter()
            .filter(|(a, _)| *a > timeout + 1e-9)
            .all(|(_, o)| cmd(o) == at_timeout)
    );
    // Frames return: control resumes from the held command at the rate limit.
    let outs = rig.run(5.0);
    assert_eq!(outs[0].state, ControllerState::InWork);
    assert_eq!(outs[0].exit_reason, ExitReason::Clear);
    let (up, _) = slopes(at_timeout, &outs);
    assert!(up <= p.lift_rate_per_s + 1e-9);
    assert!((rig.position - 0.7).abs() < 1e-9, "0.6 + 0.5 * 0.2");
}

#[test]
fn inputs_the_mode_does_not_need_do_not_hold() {
    let mut rig = Rig::new(draft_params(), op(ControlMode::Position, 0.3), 0.3);
    rig.run(1.0);
    rig.op.position_setpoint = 0.5;
    let mut i = rig.inputs();
    i.draft_n = Measurement::missing();
    i.wheel_speed_mps = Measurement::missing();
    i.ground_speed_mps = Measurement::missing();
    for _ in 0..100 {
        let o = rig.step_with(&i);
        assert_eq!(o.state, ControllerState::InWork);
        assert_eq!(o.exit_reason, ExitReason::Clear);
    }
    assert!(rig.position > 0.3);
    // Transport needs nothing at all, not even the position.
    rig.op.request = HitchRequest::Transport;
    let mut i = rig.inputs();
    i.hitch_position = Measurement::missing();
    for _ in 0..300 {
        assert_eq!(rig.step_with(&i).state, ControllerState::Transport);
    }
    assert_eq!(rig.position, 1.0);
}

#[test]
fn not_available_and_never_received_inputs() {
    // Never any hitch position: nothing to hold, no command at all.
    let mut ctl = HitchController::new(EcuParams::default());
    let i = ControllerInputs {
        operator: op(ControlMode::Position, 0.3),
        ..ControllerInputs::default()
    };
    let o = ctl.step(&i, DT);
    assert_eq!(o.hitch_position_command, None);
    assert_eq!(o.state, ControllerState::HoldStale);
    assert_eq!(o.exit_reason, ExitReason::InputTimeout);
    assert!(o.missing_inputs.hitch_position);

    // Frames arrive but say "not available": code 40, then the first valid value starts it.
    let mut i2 = i;
    i2.hitch_position = Measurement::not_available(0.0);
    let o = ctl.step(&i2, DT);
    assert_eq!(o.exit_reason, ExitReason::InputNotAvailable);
    assert_eq!(o.exit_reason.code(), 40);
    i2.hitch_position = Measurement::fresh(0.45);
    let o = ctl.step(&i2, DT);
    assert_eq!(o.exit_reason, ExitReason::Clear);
    assert_eq!(o.hitch_position_command, Some(0.45));
    let o = ctl.step(&i2, DT);
    let p = EcuParams::default();
    let rate = p.lower_rate_per_s.min(p.lowering_into_work_rate_per_s);
    assert!((o.hitch_position_command.unwrap() - (0.45 - rate * DT)).abs() < 1e-12);

    // Slip control on and the radar stops: hold, and say which input.
    let mut rig = Rig::new(slip_params(), slip_op(), 0.3);
    rig.run(1.0);
    let mut i = rig.inputs();
    i.ground_speed_mps = Measurement::aged(1.0, 1.0);
    let o = rig.step_with(&i);
    assert_eq!(o.state, ControllerState::HoldStale);
    assert!(o.missing_inputs.ground_speed && !o.missing_inputs.wheel_speed);
    assert_eq!(cmd(&o), 0.3);
}

mod properties {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        /// Whatever the draft, speeds and frame ages do, the command never goes deeper than the
        /// position set-point once in work, and never moves faster than the rate limits.
        #[test]
        fn set_point_caps_depth_and_rates_hold(
            sp in 0.05_f64..0.9,
            mix in 0.0_f64..1.0,
            learned in any::<bool>(),
            samples in prop::collection::vec(
                (0.0_f64..80_000.0, 0.0_f64..4.0, 0.0_f64..1.0, 0.0_f64..0.6), 50..400),
        ) {
            let p = EcuParams { draft_integral_gain_per_ref_s: 0.3, ..EcuParams::default() };
            let mut o = op(ControlMode::Mixed, sp);
            o.mix = mix;
            o.slip_limit = Some(0.15);
            if learned { o.draft_setpoint = DraftSetpoint::Learned; }
            let mut ctl = HitchController::new(p);
            let mut position = sp;
            let mut prev: Option<f64> = None;
            for (draft, vw, slip, age) in samples {
                let i = ControllerInputs {
                    hitch_position: Measurement::fresh(position),
                    draft_n: Measurement::aged(draft, age),
                    wheel_speed_mps: Measurement::fresh(vw),
                    ground_speed_mps: Measurement::fresh(vw * (1.0 - slip)),
                    engine_speed_rpm: Measurement::missing(),
                    wheel_distance_m: Measurement::missing(),
                    operator: o,
                };
                let out = ctl.step(&i, DT);
                let c = out.hitch_position_command.unwrap();
                prop_assert!(c >= sp - 1e-12, "command {} below set-point {}", c, sp);
                prop_assert!(c <= 1.0);
                if let Some(prev) = prev {
                    prop_assert!(c - prev <= p.lift_rate_per_s * DT + 1e-12);
                    prop_assert!(prev - c <= p.lower_rate_per_s * DT + 1e-12);
                }
                prev = Some(c);
                position = c;
            }
        }
    }
}

#[test]
fn outputs_serialise_for_the_recording() {
    let mut rig = Rig::new(slip_params(), slip_op(), 0.3);
    rig.slip(0.2);
    let out = *rig.run(2.0).last().unwrap();
    let v = serde_json::to_value(out).unwrap();
    assert_eq!(v["state"], "slip_lift");
    assert_eq!(v["exit_reason"], "clear");
    assert_eq!(v["missing_inputs"]["draft"], false);
    let lift = v["diagnostics"]["slip_lift"].as_f64().unwrap();
    assert!((lift - 2.0 * (0.2 - 0.12)).abs() < 1e-9);
    assert_eq!(
        v["hitch_position_command"].as_f64(),
        out.hitch_position_command
    );
    assert_eq!(ControllerState::SlipLift.as_str(), "slip_lift");
}

/// The step that first receives a hitch position starts the command there and does not slew
/// over its `dt` (which covers time before any position was known): a late first step (0.5 s,
/// as when an adapter's timer fires late) must not jump the command by rate * 0.5 s.
#[test]
fn first_position_starts_the_command_without_slewing_over_the_late_dt() {
    let p = EcuParams::default();
    let mut ctl = HitchController::new(p);
    let i = ControllerInputs {
        hitch_position: Measurement::fresh(1.0),
        operator: op(ControlMode::Position, 0.3),
        ..ControllerInputs::default()
    };
    let o = ctl.step(&i, 0.5);
    assert_eq!(o.hitch_position_command, Some(1.0));
    let o = ctl.step(&i, 0.1);
    let rate = p.lower_rate_per_s.min(p.lowering_into_work_rate_per_s);
    assert!((o.hitch_position_command.unwrap() - (1.0 - rate * 0.1)).abs() < 1e-12);
}

#[test]
fn valve_output_is_the_clamped_proportional_position_error_and_closes_without_inputs() {
    use hitchbench_ecu::controller::valve_command;
    let p = EcuParams::default();
    let k = p.valve_gain_per_fraction;
    // Proportional inside the clamp: a 5 % error at gain 10 asks for half the valve.
    let e = 0.5 / k;
    assert!((valve_command(&p, Some(0.5), Some(0.5 - e), None) - 0.5).abs() < 1e-12);
    assert!((valve_command(&p, Some(0.5), Some(0.5 + e), None) + 0.5).abs() < 1e-12);
    // Clamped to +-1.
    assert_eq!(valve_command(&p, Some(1.0), Some(0.0), None), 1.0);
    assert_eq!(valve_command(&p, Some(0.0), Some(1.0), None), -1.0);
    // Closed inside the dead band, and with no command or no measured position.
    let db = p.valve_deadband_fraction;
    assert_eq!(
        valve_command(&p, Some(0.5), Some(0.5 - 0.9 * db), None),
        0.0
    );
    assert_eq!(valve_command(&p, None, Some(0.2), None), 0.0);
    assert_eq!(valve_command(&p, Some(0.2), None, None), 0.0);
    assert_eq!(valve_command(&p, Some(f64::NAN), Some(0.2), None), 0.0);
}

/// Ride control with the valve output: the demanded hitch velocity is K times the pin force's
/// deviation from its slow mean (the first-order high-pass s tau_m / (1 + s tau_m), computed
/// here) plus the centring (centre - x) / leak, only back towards the centre outside the range;
/// the valve demand is the flow fraction of that velocity, opened past the overlap.
#[test]
fn ride_control_with_the_valve_output_demands_a_velocity_and_opens_past_the_overlap() {
    use hitchbench_ecu::controller::valve_command;
    let p = EcuParams {
        ride_control_gain_per_s: 0.2,
        ride_control_leak_s: 0.5,
        ..EcuParams::default()
    };
    let centre = p.transport_position.min(1.0 - p.ride_control_range);
    let (f_hz, amp_n) = (1.0, 10_000.0);
    let transport = |x: f64, draft: Option<f64>| ControllerInputs {
        hitch_position: Measurement::fresh(x),
        draft_n: draft.map_or(Measurement::missing(), Measurement::fresh),
        operator: OperatorSettings {
            request: HitchRequest::Transport,
            ..op(ControlMode::Position, 0.3)
        },
        ..ControllerInputs::default()
    };
    // The hitch held 0.02 below the centre, the force oscillating about -20 kN.
    let x = centre - 0.02;
    let mut ctl = HitchController::new(p);
    let mut t = 0.0;
    let mut samples = Vec::new();
    for k in 0..3000 {
        let f = -20_000.0 + amp_n * (TAU * f_hz * t).sin();
        let o = ctl.step(&transport(x, Some(f)), DT);
        t += DT;
        if k >= 2000 {
            samples.push((t, o.ride_velocity_per_s.expect("ride velocity")));
        }
    }
    let n = samples.len() as f64;
    let mean = samples.iter().map(|s| s.1).sum::<f64>() / n;
    let w = TAU * f_hz;
    // The force sampled at the start of each step (t - DT).
    let proj = |g: fn(f64) -> f64| {
        samples
            .iter()
            .map(|(t, v)| (v - mean) * g(w * (t - DT)))
            .sum::<f64>()
            * 2.0
            / n
    };
    let (a, b) = (proj(f64::sin), proj(f64::cos));
    let tau_m = 1.0 / (TAU * p.ride_control_mean_cutoff_hz);
    let hp = (w * tau_m) / (1.0 + (w * tau_m).powi(2)).sqrt();
    let want = p.ride_control_gain_per_s * amp_n / p.ride_control_force_scale_n * hp;
    let want_phase = (1.0 / (w * tau_m)).atan();
    println!(
        "velocity {:.5} at {:.2} deg, want {want:.5} at {:.2} deg; mean {mean:.5}",
        a.hypot(b),
        b.atan2(a).to_degrees(),
        want_phase.to_degrees()
    );
    assert!((a.hypot(b) / want - 1.0).abs() < 0.02, "{a} {b} vs {want}");
    assert!((b.atan2(a) - want_phase).abs() < 3f64.to_radians());
    assert!((mean - 0.02 / p.ride_control_leak_s).abs() < 2e-3, "{mean}");

    // Outside the range only back towards the centre; no draft: no velocity (the valve output
    // falls back to its position loop).
    let mut ctl = HitchController::new(p);
    let above = centre + p.ride_control_range + 0.01;
    for k in 0..200 {
        let f = -20_000.0 + amp_n * (TAU * f_hz * k as f64 * DT).sin();
        let v = ctl
            .step(&transport(above, Some(f)), DT)
            .ride_velocity_per_s
            .unwrap();
        assert!(v <= 0.0, "{v}");
    }
    let mut ctl = HitchController::new(p);
    assert_eq!(
        ctl.step(&transport(centre, None), DT).ride_velocity_per_s,
        None
    );
    let work = ControllerInputs {
        operator: op(ControlMode::Position, 0.3),
        ..transport(centre, Some(-20_000.0))
    };
    assert_eq!(ctl.step(&work, DT).ride_velocity_per_s, None);

    // The valve demand: flow fraction v / full-opening rate, then past the overlap c.
    let c = p.valve_deadband_compensation;
    let up = 0.5 * p.valve_raise_rate_per_s;
    let down = -0.25 * p.valve_lower_rate_per_s;
    let u = |v| valve_command(&p, Some(centre), Some(centre), Some(v));
    assert!((u(up) - (c + 0.5 * (1.0 - c))).abs() < 1e-12);
    assert!((u(down) + (c + 0.25 * (1.0 - c))).abs() < 1e-12);
    assert_eq!(u(10.0), 1.0);
    assert_eq!(u(-10.0), -1.0);
    assert_eq!(u(0.0), 0.0);
    // No measured position: closed, as without ride control.
    assert_eq!(valve_command(&p, Some(centre), None, Some(up)), 0.0);
}

/// Ride control: a sinusoidal pin force in transport moves the command by the law's transfer
/// function, computed here: R(s) / e(s) = K * (s tau_m / (1 + s tau_m)) / (s + 1 / tau_l)
/// (the slow mean removed by a first-order low-pass, then the leaky integrator).
#[test]
fn ride_control_follows_its_transfer_function_and_is_off_at_zero_gain() {
    let params = EcuParams {
        ride_control_gain_per_s: 0.1,
        ..EcuParams::default()
    };
    let (f_hz, amp_n) = (1.0, 10_000.0);
    let run = |params: EcuParams| {
        let mut rig = Rig::new(params, op(ControlMode::Position, 0.3), 1.0);
        rig.op.request = HitchRequest::Transport;
        rig.draft_n = -20_000.0;
        rig.run(20.0);
        let mut samples = Vec::new();
        for _ in 0..1000 {
            rig.draft_n = -20_000.0 + amp_n * (TAU * f_hz * rig.t_s).sin();
            let t = rig.t_s;
            let o = rig.step();
            assert_eq!(o.state, ControllerState::Transport);
            samples.push((t, cmd(&o)));
        }
        samples
    };
    let samples = run(params);
    // Least-squares fit of c0 + a sin + b cos over 10 whole periods.
    let fit = |s: &[(f64, f64)]| {
        let n = s.len() as f64;
        let mean = s.iter().map(|x| x.1).sum::<f64>() / n;
        let w = TAU * f_hz;
        let a = s
            .iter()
            .map(|(t, c)| (c - mean) * (w * t).sin())
            .sum::<f64>()
            * 2.0
            / n;
        let b = s
            .iter()
            .map(|(t, c)| (c - mean) * (w * t).cos())
            .sum::<f64>()
            * 2.0
            / n;
        (mean, a.hypot(b), b.atan2(a))
    };
    let (centre, mag, phase) = fit(&samples);
    let (tau_m, tau_l) = (
        1.0 / (TAU * params.ride_control_mean_cutoff_hz),
        params.ride_control_leak_s,
    );
    let w = TAU * f_hz;
    // H(jw) = K (j w tau_m / (1 + j w tau_m)) / (j w + 1/tau_l), per unit e.
    let (hp_re, hp_im) = {
        let d = 1.0 + (w * tau_m).powi(2);
        ((w * tau_m).powi(2) / d, w * tau_m / d)
    };
    let (li_re, li_im) = {
        let d = (1.0 / tau_l).powi(2) + w * w;
        ((1.0 / tau_l) / d, -w / d)
    };
    let h_re = params.ride_control_gain_per_s * (hp_re * li_re - hp_im * li_im);
    let h_im = params.ride_control_gain_per_s * (hp_re * li_im + hp_im * li_re);
    let e_amp = amp_n / params.ride_control_force_scale_n;
    let want_mag = e_amp * h_re.hypot(h_im);
    let want_phase = h_im.atan2(h_re);
    println!(
        "ride offset {mag:.5} at {:.1} deg (transfer function {want_mag:.5} at {:.1} deg), centre {centre:.4}",
        phase.to_degrees(),
        want_phase.to_degrees()
    );
    assert!((mag / want_mag - 1.0).abs() < 0.03, "{mag} vs {want_mag}");
    assert!(
        (phase - want_phase).abs() < 5f64.to_radians(),
        "{phase} vs {want_phase}"
    );
    // Centred below the top so it can move both ways.
    assert!(
        (centre - (1.0 - params.ride_control_range)).abs() < 1e-3,
        "{centre}"
    );
    // Gain 0: the transport position, still.
    let off = run(EcuParams::default());
    assert!(
        off.iter()
            .all(|(_, c)| *c == EcuParams::default().transport_position)
    );
}

#[test]
fn engine_droop_beyond_the_allowance_lifts_in_proportion_and_a_missing_engine_speed_holds_nothing()
{
    let params = EcuParams {
        engine_droop_gain_per_droop: 2.0,
        engine_droop_allowance: 0.10,
        engine_lift_max: 0.3,
        // The command settles on the target exactly (no deadband to stop short in).
        position_deadband: 0.0,
        ..EcuParams::default()
    };
    let sp = 0.2;
    let mut o = op(ControlMode::Position, sp);
    o.request = HitchRequest::Transport;
    let mut rig = Rig::new(params, o, 1.0);
    let with_engine = |rig: &Rig, rpm: Option<f64>| {
        let mut i = rig.inputs();
        i.engine_speed_rpm = rpm.map_or(Measurement::missing(), Measurement::fresh);
        i
    };
    // Out of work at no load: the reference learns the high-idle speed.
    for _ in 0..300 {
        let i = with_engine(&rig, Some(2310.0));
        rig.step_with(&i);
    }
    rig.op.request = HitchRequest::Work;
    let mut last = None;
    for _ in 0..1500 {
        let i = with_engine(&rig, Some(2310.0));
        last = Some(rig.step_with(&i));
    }
    let o = last.unwrap();
    assert_eq!(o.state, ControllerState::InWork);
    assert_eq!(cmd(&o), sp);
    assert_eq!(o.diagnostics.engine_speed_reference_rpm, Some(2310.0));
    // Within the allowance (4.8 % droop): no lift.
    for _ in 0..500 {
        let i = with_engine(&rig, Some(2200.0));
        last = Some(rig.step_with(&i));
    }
    let o = last.unwrap();
    assert_eq!(o.diagnostics.engine_lift, 0.0);
    assert_eq!(cmd(&o), sp);
    // Lugged to 1900 rpm: lift = gain (droop - allowance) once the 1 Hz filter has settled;
    // the reference stays frozen in work.
    for _ in 0..800 {
        let i = with_engine(&rig, Some(1900.0));
        last = Some(rig.step_with(&i));
    }
    let o = last.unwrap();
    let droop = (2310.0 - 1900.0) / 2310.0;
    let lift = 2.0 * (droop - 0.10);
    assert_eq!(o.diagnostics.engine_speed_reference_rpm, Some(2310.0));
    assert!((o.diagnostics.engine_droop.unwrap() - droop).abs() < 1e-9);
    assert!((o.diagnostics.engine_lift - lift).abs() < 1e-9, "{o:?}");
    assert!(
        (cmd(&o) - (sp + lift)).abs() < 1e-9,
        "{} vs {}",
        cmd(&o),
        sp + lift
    );
    // Far below: capped at engine_lift_max.
    for _ in 0..800 {
        let i = with_engine(&rig, Some(1200.0));
        last = Some(rig.step_with(&i));
    }
    assert!((last.unwrap().diagnostics.engine_lift - 0.3).abs() < 1e-12);
    // EEC1 not available: no engine term, no hold, back to the set point.
    for _ in 0..800 {
        let i = with_engine(&rig, None);
        last = Some(rig.step_with(&i));
    }
    let o = last.unwrap();
    assert_eq!(o.state, ControllerState::InWork);
    assert_eq!(o.diagnostics.engine_lift, 0.0);
    assert_eq!(cmd(&o), sp);
}

#[test]
fn a_wheel_speed_that_disagrees_with_the_distance_counter_counts_as_missing() {
    // In work with slip control: the wheel speed frames say 2.5 m/s. With the distance
    // counter moving at 2.5 m/s (a constant speed, the paper's mode) all is well; moving at
    // 1.5 m/s (a frozen speed signal while slowing) the speed is implausible within the check
    // window and the controller holds (input not available), not lifting on the false slip.
    let p = EcuParams::default();
    for (rate, implausible) in [(2.5, false), (1.5, true)] {
        let mut ctl = HitchController::new(p);
        let mut d = 0.0;
        let mut last = None;
        for k in 0..200 {
            let t = k as f64 * DT;
            d += rate * DT;
            // Frames every 0.1 s: the values are fresh on those steps, aged between.
            let age = t % 0.1;
            let i = ControllerInputs {
                hitch_position: Measurement::aged(0.3, age),
                draft_n: Measurement::aged(30e3, age),
                wheel_speed_mps: Measurement::aged(2.5, age),
                ground_speed_mps: Measurement::aged(0.95 * rate, age),
                engine_speed_rpm: Measurement::missing(),
                wheel_distance_m: Measurement::aged((d * 1000.0).round() / 1000.0, age),
                operator: OperatorSettings {
                    slip_limit: Some(0.15),
                    ..op(ControlMode::Position, 0.3)
                },
            };
            last = Some(ctl.step(&i, DT));
        }
        let o = last.unwrap();
        assert_eq!(
            o.missing_inputs.wheel_speed, implausible,
            "rate {rate}: {o:?}"
        );
        if implausible {
            assert_eq!(o.state, ControllerState::HoldStale);
        }
    }
    // The window 0 switches the check off.
    let off = EcuParams {
        wheel_speed_check_window_s: 0.0,
        ..p
    };
    let mut ctl = HitchController::new(off);
    let mut o = None;
    for k in 0..200 {
        let i = ControllerInputs {
            hitch_position: Measurement::fresh(0.3),
            wheel_speed_mps: Measurement::fresh(2.5),
            ground_speed_mps: Measurement::fresh(2.4),
            wheel_distance_m: Measurement::fresh(k as f64 * 0.015),
            operator: op(ControlMode::Position, 0.3),
            ..ControllerInputs::default()
        };
        o = Some(ctl.step(&i, DT));
    }
    assert!(!o.unwrap().missing_inputs.wheel_speed);
}
