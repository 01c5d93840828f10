//! Closed loop with the plant in-process: the emulated ECU and the Langer (2017) plant stepped
//! together at 10 ms on the fields of `bench-configs/fields`, checking the behaviours the paper
//! and plant-model.md ("Hitch control behaviour", "Field results usable as comparisons")
//! describe:
//!
//! - on `dry-to-wet.toml`, slip control keeps the slip at most 2 percentage points above its
//!   limit where position control alone exceeds that (Langer 2017: "if the slip exceeds the
//!   setting, the hitch lifts proportionally"; Kovacev et al. 2008: up to 30 % less slip with
//!   electronic hitch control);
//! - on `patchy-clay.toml`, draft control lowers the standard deviation of the measured draft
//!   compared with position control (the purpose of load-depth control);
//! - on `uniform-loam.toml`, the same slip limit never engages (no false lift on firm soil).
//!
//! Loop: each 10 ms step the controller reads the plant's previous outputs (hitch position,
//! lower-link draft, wheel and ground speed, all fresh), and the plant moves its hitch actuator
//! toward the controller's command. The driven wheels turn at a constant angular speed for
//! 7 km/h of wheel circumferential speed. The run starts at standstill with the hitch raised and
//! the operator requesting work, so the ECU first lowers into work at its lowering-speed limit.
//!
//! Statistics are taken over the in-work part of the run: from 2 s after the controller first
//! reports it reached work (end of the lowering transient) to the end of the field.
//!
//! Run with `cargo test -p hitchbench-ecu --test closed_loop -- --nocapture` to see the figures.

use std::path::{Path, PathBuf};

use hitchbench_ecu::{
    ControlMode, ControllerInputs, ControllerState, DraftSetpoint, EcuConfig, EcuParams,
    HitchController, HitchRequest, Measurement, OperatorSettings,
};
use hitchbench_plant::config::PlantConfig;
use hitchbench_plant::field::FieldProfile;
use hitchbench_plant::plant::{HitchInput, Plant, PlantInputs, PlantOutputs};

/// Common step of controller and plant [s] (the controller's `control_period_s`).
const DT_S: f64 = 0.01;
/// Nominal speed: wheel circumferential speed omega r [km/h] (plant-model.md: 8 km/h in
/// Kovacev et al. 2008; 4.2-6.8 km/h in Al-Shamiry et al.).
const SPEED_KMH: f64 = 7.0;
/// Settling time after the controller first reaches work before statistics start [s].
const SETTLE_S: f64 = 2.0;
/// Safety cap on simulated time [s] (the fields are 150-200 m: ~80-120 s at 7 km/h).
const MAX_TIME_S: f64 = 300.0;

fn repo_path(rel: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../..")
        .join(rel)
}

fn plant_config() -> PlantConfig {
    let path = repo_path("bench-configs/default.toml");
    let text = std::fs::read_to_string(&path).expect("bench-configs/default.toml readable");
    let mut cfg = PlantConfig::from_toml_str(&text, "bench-configs/default.toml")
        .expect("default plant config");
    // The paper's setup: the wheels turn at the harness's constant speed (the engine's own
    // closed loop is tested in tests/engine_drive.rs and tests/battery_engine.rs).
    cfg.driveline.drive = hitchbench_plant::driveline::Drive::PrescribedWheelSpeed;
    cfg
}

fn ecu_params() -> EcuParams {
    EcuConfig::embedded_default()
        .expect("bench-configs/ecu/default.toml is valid")
        .params
}

fn operator(
    mode: ControlMode,
    position_setpoint: f64,
    slip_limit: Option<f64>,
) -> OperatorSettings {
    OperatorSettings {
        mode,
        position_setpoint,
        draft_setpoint: DraftSetpoint::Learned,
        mix: 0.5,
        slip_limit,
        request: HitchRequest::Work,
    }
}

/// One in-work sample of a closed-loop run.
#[derive(Debug, Clone, Copy)]
struct Sample {
    slip: f64,
    draft_n: f64,
    plough_horizontal_n: f64,
    mean_depth_m: f64,
    command: f64,
    slip_engaged: bool,
}

/// The in-work part of one closed-loop run, plus plant health counters over the whole run.
#[derive(Debug)]
struct Run {
    samples: Vec<Sample>,
    steps: usize,
    not_converged_steps: usize,
    traction_limited_steps: usize,
    non_finite_steps: usize,
    reached_end: bool,
}

impl Run {
    fn max_slip(&self) -> f64 {
        self.samples.iter().map(|s| s.slip).fold(f64::MIN, f64::max)
    }

    fn mean_sd(&self, f: impl Fn(&Sample) -> f64) -> (f64, f64) {
        let n = self.samples.len() as f64;
        let mean = self.samples.iter().map(&f).sum::<f64>() / n;
        let var = self
            .samples
            .iter()
            .map(|s| (f(s) - mean).powi(2))
            .sum::<f64>()
            / n;
        (mean, var.sqrt())
    }

    /// Fails with a message addressed to the plant when the plant did not give a usable run.
    fn assert_plant_healthy(&self, what: &str) {
        assert!(
            self.reached_end,
            "{what}: the tractor did not reach the end of the field"
        );
        assert!(
            self.samples.len() > 1000,
            "{what}: only {} in-work samples",
            self.samples.len()
        );
        assert_eq!(self.non_finite_steps, 0, "{what}: plant outputs not finite");
        assert_eq!(
            self.not_converged_steps, 0,
            "{what}: plant solve did not converge in {} of {} steps",
            self.not_converged_steps, self.steps
        );
        assert!(
            self.traction_limited_steps < self.steps / 10,
            "{what}: traction limited in {} of {} steps",
            self.traction_limited_steps,
            self.steps
        );
        let (depth_m, _) = self.mean_sd(|s| s.mean_depth_m);
        assert!(
            depth_m > 0.15,
            "{what}: the plough does not reach working depth (mean {depth_m:.3} m)"
        );
    }
}

fn finite(out: &PlantOutputs) -> bool {
    [
        out.draft_n,
        out.slip,
        out.wheel_speed_mps,
        out.ground_speed_mps,
        out.mean_depth_m,
        out.hitch_position_fraction,
        out.distance_m,
    ]
    .iter()
    .all(|v| v.is_finite())
}

/// Step controller and plant together over the whole field (module docs).
fn run(field_file: &str, params: EcuParams, op: OperatorSettings) -> Run {
    let field = FieldProfile::from_path(&repo_path("bench-configs/fields").join(field_file))
        .unwrap_or_else(|e| panic!("{field_file}: {e}"));
    let length_m = field.length_m();
    let mut plant = Plant::new(plant_config(), field).expect("plant builds");
    let omega_rad_s = SPEED_KMH / 3.6 / plant.rolling_radius_m();
    let mut ctl = HitchController::new(params);
    let mut out = *plant.last_outputs();
    let mut run = Run {
        samples: Vec::new(),
        steps: 0,
        not_converged_steps: 0,
        traction_limited_steps: 0,
        non_finite_steps: 0,
        reached_end: false,
    };
    let mut in_work_since_s: Option<f64> = None;
    let mut t_s = 0.0;
    while t_s < MAX_TIME_S {
        let inputs = ControllerInputs {
            hitch_position: Measurement::fresh(out.hitch_position_fraction),
            draft_n: Measurement::fresh(out.draft_n),
            wheel_speed_mps: Measurement::fresh(out.wheel_speed_mps),
            ground_speed_mps: Measurement::fresh(out.ground_speed_mps),
            engine_speed_rpm: Measurement::missing(),
            wheel_distance_m: Measurement::missing(),
            operator: op,
        };
        let co = ctl.step(&inputs, DT_S);
        let command = co
            .hitch_position_command
            .expect("a hitch position was received, so there is a command");
        out = plant.step(
            &PlantInputs {
                hitch: HitchInput::Command(command),
                wheel_angular_speed_rad_s: omega_rad_s,
            },
            DT_S,
        );
        t_s += DT_S;
        run.steps += 1;
        run.not_converged_steps += usize::from(out.flags.solver_not_converged);
        run.traction_limited_steps += usize::from(out.flags.traction_limited);
        run.non_finite_steps += usize::from(!finite(&out));
        if in_work_since_s.is_none()
            && matches!(
                co.state,
                ControllerState::InWork | ControllerState::SlipLift
            )
        {
            in_work_since_s = Some(t_s);
        }
        if out.flags.end_of_field || out.distance_m >= length_m {
            run.reached_end = true;
            break;
        }
        if in_work_since_s.is_some_and(|t0| t_s >= t0 + SETTLE_S) {
            run.samples.push(Sample {
                slip: out.slip,
                draft_n: out.draft_n,
                plough_horizontal_n: out.plough_horizontal_n,
                mean_depth_m: out.mean_depth_m,
                command,
                slip_engaged: co.diagnostics.slip_engaged,
            });
        }
    }
    run
}

/// Position set-point for the slip comparison: fully lowered, the deepest the hitch goes
/// (about 0.36 m mean depth in the default plant since issue 13, the gauge wheel bearing;
/// 0.34 m before). Slip grows with draught, so this is where the wet end of the field raises
/// slip most; at the 0.24 m standard depth the field raised slip by only about 2 points
/// (measured before issue 13), too little for a 2-point test.
const SLIP_TEST_SETPOINT: f64 = 0.0;

/// Slip limit for a field: the operator's choice "just above the slip on firm soil", i.e. the
/// slip position control settles at on the firm, dry first 25 m of `dry-to-wet.toml` (CI
/// 1200 kPa, before the ramp to 400 kPa starts), rounded up to the next 0.1 point. Slip
/// control then stays off on the dry part and has to act only where the soil turns wet.
fn slip_limit_from_firm_part(position_only: &Run, field_file: &str) -> f64 {
    let firm = position_only
        .samples
        .first()
        .map(|s| s.slip)
        .unwrap_or_else(|| panic!("{field_file}: no in-work sample"));
    (firm * 1000.0).ceil() / 1000.0
}

#[test]
fn slip_control_holds_slip_within_2_points_of_the_limit_on_dry_to_wet() {
    let field = "dry-to-wet.toml";
    let params = ecu_params();
    let position_only = run(
        field,
        params,
        operator(ControlMode::Position, SLIP_TEST_SETPOINT, None),
    );
    position_only.assert_plant_healthy("dry-to-wet, position control");
    let limit = slip_limit_from_firm_part(&position_only, field);
    let with_slip = run(
        field,
        params,
        operator(ControlMode::Position, SLIP_TEST_SETPOINT, Some(limit)),
    );
    with_slip.assert_plant_healthy("dry-to-wet, position + slip control");

    let max_position = position_only.max_slip();
    let max_slip_ctl = with_slip.max_slip();
    let engaged = with_slip.samples.iter().filter(|s| s.slip_engaged).count();
    let (depth_p, _) = position_only.mean_sd(|s| s.mean_depth_m);
    let (depth_s, _) = with_slip.mean_sd(|s| s.mean_depth_m);
    println!(
        "dry-to-wet, {SPEED_KMH} km/h, position set-point {SLIP_TEST_SETPOINT}: slip limit {:.1} %",
        100.0 * limit
    );
    println!(
        "  position only:        max slip {:.2} % (limit + {:.2} pp), mean depth {:.3} m",
        100.0 * max_position,
        100.0 * (max_position - limit),
        depth_p
    );
    println!(
        "  with slip control:    max slip {:.2} % (limit + {:.2} pp), mean depth {:.3} m, engaged {:.0} % of in-work time",
        100.0 * max_slip_ctl,
        100.0 * (max_slip_ctl - limit),
        depth_s,
        100.0 * engaged as f64 / with_slip.samples.len() as f64
    );
    assert!(
        max_position > limit + 0.02,
        "the field must push position-only slip more than 2 points above the limit: {max_position} vs {limit}"
    );
    assert!(
        max_slip_ctl <= limit + 0.02,
        "slip control let slip reach {max_slip_ctl} with the limit at {limit}"
    );
    assert!(engaged > 0, "slip control never engaged");
    // Slip control only lifts: the command never goes below the position set-point.
    assert!(
        with_slip
            .samples
            .iter()
            .all(|s| s.command >= SLIP_TEST_SETPOINT - 1e-12)
    );
}

#[test]
fn slip_limit_from_dry_to_wet_never_engages_on_uniform_loam() {
    let params = ecu_params();
    let position_only = run(
        "dry-to-wet.toml",
        params,
        operator(ControlMode::Position, SLIP_TEST_SETPOINT, None),
    );
    let limit = slip_limit_from_firm_part(&position_only, "dry-to-wet.toml");
    let loam = run(
        "uniform-loam.toml",
        params,
        operator(ControlMode::Position, SLIP_TEST_SETPOINT, Some(limit)),
    );
    loam.assert_plant_healthy("uniform loam, position + slip control");
    let engaged = loam.samples.iter().filter(|s| s.slip_engaged).count();
    println!(
        "uniform loam, slip limit {:.1} %: max slip {:.2} %, slip control engaged in {engaged} samples",
        100.0 * limit,
        100.0 * loam.max_slip()
    );
    assert_eq!(engaged, 0, "slip control engaged on uniform firm loam");
    assert!(loam.max_slip() <= limit);
}

/// Position set-point for the draft comparison: about 0.25 m in loam, the deepest of the
/// standard conditions 16/20/24 cm (plant-model.md) that both runs complete with a converging
/// plant (deeper, position control stalls the tractor in the 60 kPa clay patch; see report).
const DRAFT_TEST_SETPOINT: f64 = 0.24;

#[test]
fn draft_control_lowers_draft_sd_on_patchy_clay() {
    let field = "patchy-clay.toml";
    let params = ecu_params();
    let position = run(
        field,
        params,
        operator(ControlMode::Position, DRAFT_TEST_SETPOINT, None),
    );
    position.assert_plant_healthy("patchy clay, position control");
    let draft = run(
        field,
        params,
        operator(ControlMode::Draft, DRAFT_TEST_SETPOINT, None),
    );
    draft.assert_plant_healthy("patchy clay, draft control");

    let (mean_p, sd_p) = position.mean_sd(|s| s.draft_n);
    let (mean_d, sd_d) = draft.mean_sd(|s| s.draft_n);
    let (_, h_sd_p) = position.mean_sd(|s| s.plough_horizontal_n);
    let (_, h_sd_d) = draft.mean_sd(|s| s.plough_horizontal_n);
    let (depth_p, depth_sd_p) = position.mean_sd(|s| s.mean_depth_m);
    let (depth_d, depth_sd_d) = draft.mean_sd(|s| s.mean_depth_m);
    println!("patchy clay, {SPEED_KMH} km/h, position set-point {DRAFT_TEST_SETPOINT}:");
    println!(
        "  position control: draft mean {:.1} kN SD {:.1} kN (plough H SD {:.1} kN), depth {:.3} m SD {:.3} m, max slip {:.1} %",
        mean_p / 1e3,
        sd_p / 1e3,
        h_sd_p / 1e3,
        depth_p,
        depth_sd_p,
        100.0 * position.max_slip()
    );
    println!(
        "  draft control:    draft mean {:.1} kN SD {:.1} kN (plough H SD {:.1} kN), depth {:.3} m SD {:.3} m, max slip {:.1} %",
        mean_d / 1e3,
        sd_d / 1e3,
        h_sd_d / 1e3,
        depth_d,
        depth_sd_d,
        100.0 * draft.max_slip()
    );
    println!("  draft SD ratio draft/position: {:.2}", sd_d / sd_p);
    assert!(
        sd_d <= 0.8 * sd_p,
        "draft control must lower the draft SD by >= 20 %: {sd_d} N vs {sd_p} N"
    );
    // The position set-point caps the depth: the command never goes below it.
    assert!(
        draft
            .samples
            .iter()
            .all(|s| s.command >= DRAFT_TEST_SETPOINT - 1e-12)
    );
}
