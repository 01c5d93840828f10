//! Engine and driveline (issue 15 items 1-2): with `drive = "engine"` the wheel speed is an
//! outcome. At a steady load the engine speed lies on the governor's droop line, or on the
//! full-load curve when the load exceeds the full-load governed torque, both computed here from
//! the configured table and the tyres' wheel torque (the plant's load, not its engine
//! outputs); a load above the peak torque stalls the engine.

use hitchbench_plant::config::{DynamicsModel, PlantConfig};
use hitchbench_plant::driveline::{Drive, OnStall, RAD_S_PER_RPM, Transmission};
use hitchbench_plant::field::FieldProfile;
use hitchbench_plant::plant::{HitchInput, Plant, PlantInputs, PlantOutputs};

mod common;
use common::table_torque;

const DEFAULT_TOML: &str = include_str!("../../../bench-configs/default.toml");

fn engine_config() -> PlantConfig {
    let mut cfg =
        PlantConfig::from_toml_str(DEFAULT_TOML, "default.toml").expect("default config is valid");
    cfg.dynamics.model = DynamicsModel::Static;
    cfg.driveline.drive = Drive::Engine;
    // These tests hold a gear: the engine's own curves, not the CVT's control.
    cfg.driveline.transmission = Transmission::Powershift;
    cfg
}

/// Runs `seconds` at 10 ms with the hitch held at `position` (measured); the last outputs.
fn run(cfg: &PlantConfig, position: f64, seconds: f64) -> (Plant, PlantOutputs) {
    let field = FieldProfile::uniform(cfg.soil, 0.0, 1.0e6);
    let mut plant = Plant::new(cfg.clone(), field).expect("plant builds");
    let inputs = PlantInputs {
        hitch: HitchInput::Measured(position),
        // Ignored with drive = "engine".
        wheel_angular_speed_rad_s: 123.0,
    };
    let mut out = *plant.last_outputs();
    let steps = (seconds / 0.01).round() as usize;
    for _ in 0..steps {
        out = plant.step(&inputs, 0.01);
        if out.flags.engine_stalled {
            break;
        }
    }
    (plant, out)
}

/// Engine torque the tyres' load asks for: T_w / (eta i) [N m].
fn engine_load_nm(cfg: &PlantConfig, o: &PlantOutputs) -> f64 {
    o.wheel_torque_nm / (cfg.driveline.efficiency * cfg.driveline.ratio())
}

/// The largest torque of the configured table [N m].
fn peak_torque(cfg: &PlantConfig) -> f64 {
    cfg.driveline
        .full_load_torque_nm
        .iter()
        .map(|p| p[1])
        .fold(0.0, f64::max)
}

#[test]
fn at_steady_load_the_engine_speed_lies_on_the_governor_droop_line() {
    let cfg = engine_config();
    let (_, o) = run(&cfg, 0.35, 8.0);
    assert!(!o.flags.raised && !o.flags.engine_stalled, "{:?}", o.flags);
    let d = &cfg.driveline;
    let n_nl = d.engine_speed_setpoint_rpm;
    let n_fl = n_nl / (1.0 + d.governor_droop);
    let t_fl = table_torque(&cfg, n_fl);
    let load = engine_load_nm(&cfg, &o);
    assert!(
        load > 0.2 * t_fl && load < t_fl,
        "load {load:.1} N m should be a part load (T_fl {t_fl:.1})"
    );
    let expected_rpm = n_nl - (n_nl - n_fl) * load / t_fl;
    let rpm = o.engine_speed_rad_s / RAD_S_PER_RPM;
    eprintln!(
        "depth {:.3} m, draught {:.0} N, slip {:.3}, wheel torque {:.0} N m, engine {rpm:.1} rpm \
         (droop line {expected_rpm:.1}), {load:.1} N m, {:.1} kW, {:.2} m/s",
        o.mean_depth_m,
        o.implement_draught_n,
        o.slip,
        o.wheel_torque_nm,
        o.engine_power_w / 1e3,
        o.ground_speed_mps
    );
    assert!(
        (rpm - expected_rpm).abs() < 0.5,
        "engine {rpm:.2} rpm, droop line {expected_rpm:.2} rpm at {load:.1} N m"
    );
    // The wheels turn at the engine speed over the overall ratio; power is torque x speed.
    let wheel = o.wheel_speed_mps / (o.engine_speed_rad_s / d.ratio());
    let r = 0.5 * cfg.tractor.rear_axle.overall_diameter_m;
    assert!(
        wheel > 0.8 * r && wheel < 1.05 * r,
        "rolling radius {wheel}"
    );
    assert!((o.engine_power_w - o.engine_torque_nm * o.engine_speed_rad_s).abs() < 1e-6);
    assert!((o.engine_torque_nm - load).abs() < 0.01 * load);
}

#[test]
fn above_the_full_load_governed_torque_the_engine_lugs_down_the_full_load_curve() {
    let mut cfg = engine_config();
    // A weaker engine (the table scaled): the same plough loads it beyond the governed range
    // but below its peak torque.
    let base = engine_config();
    let (_, part) = run(&base, 0.35, 8.0);
    let load_at_base = engine_load_nm(&base, &part);
    let n_fl = cfg.driveline.full_load_governed_speed_rpm();
    let t_fl = table_torque(&base, n_fl);
    let peak = peak_torque(&cfg);
    // Scale so the load sits between the scaled T_fl and the scaled peak.
    let scale = load_at_base / (0.5 * (t_fl + peak));
    for p in &mut cfg.driveline.full_load_torque_nm {
        p[1] *= scale;
    }
    let (_, o) = run(&cfg, 0.35, 10.0);
    assert!(!o.flags.engine_stalled, "{:?}", o.flags);
    let rpm = o.engine_speed_rad_s / RAD_S_PER_RPM;
    assert!(
        rpm < n_fl - 10.0,
        "{rpm:.1} rpm: not below the governed range ({n_fl:.1})"
    );
    let load = engine_load_nm(&cfg, &o);
    let curve = table_torque(&cfg, rpm);
    eprintln!("lugging: {rpm:.1} rpm, load {load:.1} N m, curve {curve:.1} N m");
    assert!(
        (load - curve).abs() < 0.005 * curve,
        "at {rpm:.1} rpm the load is {load:.1} N m, the full-load curve {curve:.1} N m"
    );
}

#[test]
fn a_load_above_the_peak_torque_stalls_the_engine_and_latches() {
    for on_stall in [OnStall::End, OnStall::Idle] {
        let mut cfg = engine_config();
        cfg.driveline.on_stall = on_stall;
        let base = engine_config();
        let (_, part) = run(&base, 0.35, 8.0);
        let load = engine_load_nm(&base, &part);
        let peak = peak_torque(&cfg);
        // Peak torque 20 % below the plough's load.
        let scale = 0.8 * load / peak;
        for p in &mut cfg.driveline.full_load_torque_nm {
            p[1] *= scale;
        }
        let (mut plant, o) = run(&cfg, 0.35, 20.0);
        assert!(o.flags.engine_stalled, "{on_stall:?}: no stall {o:?}");
        assert_eq!(o.engine_torque_nm, 0.0);
        let idle = match on_stall {
            OnStall::End => 0.0,
            OnStall::Idle => cfg.driveline.idle_speed_rpm * RAD_S_PER_RPM,
        };
        assert_eq!(o.engine_speed_rad_s, idle);
        // Latched: the tractor stops and stays stopped.
        let inputs = PlantInputs {
            hitch: HitchInput::Measured(0.35),
            wheel_angular_speed_rad_s: 0.0,
        };
        let mut later = o;
        for _ in 0..50 {
            later = plant.step(&inputs, 0.01);
        }
        assert!(later.flags.engine_stalled);
        assert_eq!(later.wheel_speed_mps, 0.0);
        assert_eq!(later.ground_speed_mps, 0.0);
    }
}

#[test]
fn engine_runs_repeat_bit_for_bit() {
    let cfg = engine_config();
    let (_, a) = run(&cfg, 0.35, 3.0);
    let (_, b) = run(&cfg, 0.35, 3.0);
    assert_eq!(
        a.engine_speed_rad_s.to_bits(),
        b.engine_speed_rad_s.to_bits()
    );
    assert_eq!(a.distance_m.to_bits(), b.distance_m.to_bits());
}

#[test]
fn driveline_config_errors_name_the_key() {
    // (text in the shipped file, its replacement, what the error must name)
    for (from, to, names) in [
        (
            "\ngear = 8\n",
            "\ngear = 40\n",
            ["driveline.gear", "1 ..= 12"],
        ),
        (
            "[1000.0, 800.0], [1300.0, 921.0]",
            "[1000.0, 800.0], [900.0, 921.0]",
            ["full_load_torque_nm[2]", "increase"],
        ),
        (
            "governor_droop = 0.10",
            "governor_droop = 2.0",
            ["driveline.governor_droop", "0.01 ..= 0.5"],
        ),
        (
            "drive = \"engine\"",
            "drive = \"diesel\"",
            ["x.toml", "diesel"],
        ),
        (
            "ratio_max = 500.0",
            "ratio_max = 10.0",
            ["driveline.cvt.ratio_max", "ratio_min"],
        ),
        (
            "transmission = \"cvt\"",
            "transmission = \"hydrostatic\"",
            ["x.toml", "hydrostatic"],
        ),
        (
            "motoring_torque_nm = 80.0",
            "motoring_torque_nm = -1.0",
            ["driveline.motoring_torque_nm", "N m"],
        ),
    ] {
        assert!(DEFAULT_TOML.contains(from), "default.toml has {from}");
        let e = PlantConfig::from_toml_str(&DEFAULT_TOML.replace(from, to), "x.toml")
            .unwrap_err()
            .to_string();
        assert!(names.iter().all(|n| e.contains(n)), "{to}: {e}");
    }
}
