//! Issue 14 item 1 (tests): a draft step in draft control against the lift valve's dead time.
//! The emulated ECU and the plant with its electro-hydraulic lift are stepped together at
//! 10 ms; the tractor ploughs loam and enters a compacted pan (dry density 1.45 -> 1.70 t/m^3
//! over 1 m, the battery's hard-pan field) at 40 m, under draft control with a fixed draft
//! set-point equal to the draft before the pan. Control theory: a dead time adds phase lag
//! (omega T_d) at the loop's crossover without changing the gain, so the phase margin falls
//! and the step response's overshoot and settling time grow with T_d. Measured here on the
//! hitch position's response to the step.

use std::path::{Path, PathBuf};

use hitchbench_ecu::{
    ControlMode, ControllerInputs, DraftSetpoint, EcuConfig, HitchController, HitchRequest,
    Measurement, OperatorSettings,
};
use hitchbench_plant::config::PlantConfig;
use hitchbench_plant::field::FieldProfile;
use hitchbench_plant::plant::{HitchInput, Plant, PlantInputs};

const DT_S: f64 = 0.01;
const SPEED_KMH: f64 = 7.0;
const PAN_AT_M: f64 = 40.0;

fn repo_path(rel: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../..")
        .join(rel)
}

fn field() -> FieldProfile {
    let text = format!(
        "length_m = 200.0\n[soil]\ntexture = \"loam\"\nmoisture = 0.20\ndry_density_t_m3 = 1.45\n\
         [[variation]]\nparameter = \"dry_density_t_m3\"\nkind = \"patches\"\npatches = [[{PAN_AT_M}, 200.0, 1.70]]\nedge_m = 1.0\n"
    );
    FieldProfile::from_toml_str(&text, "pan-step.toml", Path::new(".")).expect("field")
}

fn plant_config() -> PlantConfig {
    let text = std::fs::read_to_string(repo_path("bench-configs/default.toml")).expect("config");
    let mut cfg = PlantConfig::from_toml_str(&text, "default.toml").expect("config");
    // The paper's setup: the wheels turn at the harness's constant speed (the engine's own
    // closed loop is tested in tests/engine_drive.rs and tests/battery_engine.rs).
    cfg.driveline.drive = hitchbench_plant::driveline::Drive::PrescribedWheelSpeed;
    cfg
}

/// The position set-point (the depth cap) and the draft set-point: 90 % of the static
/// load-pin draft at that hitch position on the loam, so draft control is in charge before
/// the pan.
const POSITION_SETPOINT: f64 = 0.15;
fn draft_setpoint_n() -> f64 {
    let field = field();
    let soil = field.sample(0.0).soil;
    let mut cfg = plant_config();
    cfg.soil = soil;
    let op = Plant::operating_point(
        cfg,
        hitchbench_plant::plant::OperatingHitch::Position(POSITION_SETPOINT),
        SPEED_KMH / 3.6 * 0.93,
        None,
    )
    .expect("operating point");
    0.9 * op.draft_n
}

/// Hitch position over time from the pan's entry, for valve dead time `dead_s`.
fn response(dead_s: f64, setpoint_n: f64) -> Vec<f64> {
    let mut cfg = plant_config();
    cfg.actuator.hydraulic.valve_dead_time_s = dead_s;
    let mut plant = Plant::new(cfg, field()).expect("plant");
    let params = EcuConfig::embedded_default().expect("ecu").params;
    let omega = SPEED_KMH / 3.6 / plant.rolling_radius_m();
    let mut ctl = HitchController::new(params);
    let mut out = *plant.last_outputs();
    let mut trace = Vec::new();
    let mut t = 0.0;
    while t < 200.0 && out.distance_m < 120.0 {
        let op = OperatorSettings {
            mode: ControlMode::Draft,
            position_setpoint: POSITION_SETPOINT,
            draft_setpoint: DraftSetpoint::Fixed {
                draft_n: setpoint_n,
            },
            mix: 0.5,
            slip_limit: None,
            request: HitchRequest::Work,
        };
        let co = ctl.step(
            &ControllerInputs {
                hitch_position: Measurement::fresh(out.hitch_position_fraction),
                draft_n: Measurement::fresh(out.draft_n),
                wheel_speed_mps: Measurement::fresh(out.wheel_speed_mps),
                ground_speed_mps: Measurement::fresh(out.ground_speed_mps),
                engine_speed_rpm: Measurement::missing(),
                wheel_distance_m: Measurement::missing(),
                operator: op,
            },
            DT_S,
        );
        out = plant.step(
            &PlantInputs {
                hitch: HitchInput::Command(co.hitch_position_command.expect("command")),
                wheel_angular_speed_rad_s: omega,
            },
            DT_S,
        );
        assert!(!out.flags.solver_not_converged);
        t += DT_S;
        if out.distance_m >= PAN_AT_M - 0.5 {
            trace.push(out.hitch_position_fraction);
        }
    }
    trace
}

/// Overshoot of the hitch's rise past its final value [fraction of the rise] and the time to
/// stay within 5 % of the rise of the final value [s].
fn overshoot_and_settling(trace: &[f64]) -> (f64, f64) {
    let start = trace[0];
    let tail = &trace[trace.len() - 500..];
    let fin = tail.iter().sum::<f64>() / tail.len() as f64;
    let rise = fin - start;
    assert!(
        rise > 0.02,
        "the hitch did not lift on the pan: {start} -> {fin}"
    );
    let peak = trace.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
    let last_out = trace
        .iter()
        .rposition(|x| (x - fin).abs() > 0.05 * rise)
        .map_or(0, |i| i + 1);
    ((peak - fin) / rise, last_out as f64 * DT_S)
}

#[test]
fn a_longer_valve_dead_time_raises_overshoot_and_settling_of_a_draft_step() {
    let sp = draft_setpoint_n();
    let mut last: Option<(f64, f64, f64)> = None;
    for dead_s in [0.0, 0.03, 0.06] {
        let trace = response(dead_s, sp);
        let (overshoot, settling) = overshoot_and_settling(&trace);
        let tail = &trace[trace.len() - 500..];
        let (lo, hi) = tail
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), x| {
                (l.min(*x), h.max(*x))
            });
        let pre: Vec<f64> = trace[..50].to_vec();
        println!(
            "  last 5 s: {lo:.4} .. {hi:.4}; first 0.5 s {:.4} .. {:.4}",
            pre.iter().cloned().fold(f64::INFINITY, f64::min),
            pre.iter().cloned().fold(f64::NEG_INFINITY, f64::max)
        );
        println!(
            "valve dead time {dead_s:.2} s: draft set-point {:.1} kN, hitch {:.3} -> {:.3}, overshoot {:.1} % of the rise, settling (5 %) {settling:.2} s",
            sp / 1e3,
            trace[0],
            trace[trace.len() - 1],
            100.0 * overshoot
        );
        if let Some((d, o, s)) = last {
            assert!(
                overshoot > o,
                "overshoot {overshoot} at {dead_s} s not above {o} at {d} s"
            );
            assert!(
                settling >= s,
                "settling {settling} s at {dead_s} s below {s} s at {d} s"
            );
        }
        last = Some((dead_s, overshoot, settling));
    }
}
