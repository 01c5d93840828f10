//! Vehicle motion (issue 15 item 3, `[vehicle] motion = "dynamic"`): ground speed and slip
//! are states of the tractor's mass and the tyres' relaxation length (crates/plant/src/vehicle.rs).
//!
//! The numbers to compare against are computed here: the mass from the configured masses,
//! the traction curve from the Brixius equations at the recorded axle loads and mobility
//! numbers, the engine from its configured table and droop; the reference trajectories are
//! fourth-order Runge-Kutta solutions at 0.1 ms of the equations of motion written out here:
//!
//!   m dv/dt = N_f(s_f) + N_r(s_r) - P - F_db,
//!   sigma ds_f/dt = (1 + lead) w r (1 - s_f) - v,   sigma ds_r/dt = w r (1 - s_r) - v,
//!   J dw/dt = eta i T_e(i w) - r (G_r(s_r) + (1 + lead) G_f(s_f))   (engine; else w given).

use hitchbench_plant::config::{DynamicsModel, PlantConfig};
use hitchbench_plant::driveline::{Drive, RAD_S_PER_RPM};
use hitchbench_plant::field::FieldProfile;
use hitchbench_plant::plant::{HitchInput, Plant, PlantInputs, PlantOutputs};
use hitchbench_plant::tire::{BrixiusConstants, gtr, ntr};
use hitchbench_plant::vehicle::Motion;
use std::path::Path;

mod common;
use common::table_torque;

/// The base of the test fields: firm loam (Soil::loam, bench-configs/fields/uniform-loam.toml).
const FIRM_LOAM: &str = "[base]
bulk_unit_weight_n_m3 = 17000.0
cohesion_pa = 20000.0
friction_angle_deg = 30.0
soil_metal_friction_deg = 22.0
adhesion_pa = 3000.0
cone_index_kpa = 1200.0
surface_height_m = 0.0
";

const DEFAULT_TOML: &str = include_str!("../../../bench-configs/default.toml");

fn config(drive: Drive, motion: Motion) -> PlantConfig {
    let mut cfg =
        PlantConfig::from_toml_str(DEFAULT_TOML, "default.toml").expect("default config is valid");
    cfg.dynamics.model = DynamicsModel::Static;
    cfg.driveline.drive = drive;
    // In a gear (the engine's curves; `transmission_run` chooses the CVT).
    cfg.driveline.transmission = hitchbench_plant::driveline::Transmission::Powershift;
    cfg.vehicle.motion = Some(motion);
    cfg
}

fn inputs(position: f64, wheel_rad_s: f64) -> PlantInputs {
    PlantInputs {
        hitch: HitchInput::Measured(position),
        wheel_angular_speed_rad_s: wheel_rad_s,
    }
}

/// The driven tyres' net (NTR) and gross (GTR) traction of axle `j` at slip `s` [N], Brixius
/// at the recorded load and mobility number.
fn axle_traction(c: &BrixiusConstants, o: &PlantOutputs, j: usize, s: f64) -> (f64, f64) {
    if o.driven_axles[j] && o.axle_loads_n[j] > 0.0 {
        (
            o.axle_loads_n[j] * ntr(c, o.mobility_numbers[j], s),
            o.axle_loads_n[j] * gtr(c, o.mobility_numbers[j], s),
        )
    } else {
        (0.0, 0.0)
    }
}

/// The front slip of a steady state: the relaxation's rest, 1 - v / ((1 + lead) w r).
fn steady_front_slip(cfg: &PlantConfig, o: &PlantOutputs) -> f64 {
    1.0 - o.ground_speed_mps / ((1.0 + cfg.vehicle.front_lead_ratio) * o.wheel_speed_mps)
}

/// Net traction of both axles at a steady state [N].
fn steady_net(cfg: &PlantConfig, o: &PlantOutputs) -> f64 {
    let c = cfg.traction;
    axle_traction(&c, o, 0, steady_front_slip(cfg, o)).0 + axle_traction(&c, o, 1, o.slip).0
}

/// The governed engine torque at `n_rpm`: the droop line from the full-load governed speed
/// n_nl / (1 + droop) to zero at the no-load set point, capped by the full-load curve.
fn governed_torque(cfg: &PlantConfig, n_rpm: f64) -> f64 {
    let d = &cfg.driveline;
    let n_nl = d.engine_speed_setpoint_rpm;
    let n_fl = n_nl / (1.0 + d.governor_droop);
    let gov = table_torque(cfg, n_fl) * (n_nl - n_rpm) / (n_nl - n_fl);
    gov.min(table_torque(cfg, n_rpm)).max(0.0)
}

/// RK4 of the equations of motion (module docs) over `t_s` at 0.1 ms; the state every 10 ms.
/// State [v, s_f, s_r, w]; `engine` false holds w.
fn reference(
    cfg: &PlantConfig,
    o: &PlantOutputs,
    r: f64,
    resist_n: f64,
    x0: [f64; 4],
    engine: bool,
    t_s: f64,
) -> Vec<[f64; 4]> {
    let c = cfg.traction;
    let m = cfg.total_mass_kg();
    let sigma = cfg.vehicle.relaxation_length_m;
    let lead = 1.0 + cfg.vehicle.front_lead_ratio;
    let d = &cfg.driveline;
    let i = d.ratio();
    let j = d.engine_inertia_kg_m2 * i * i + d.wheel_inertia_kg_m2;
    let f = |x: [f64; 4]| -> [f64; 4] {
        let (nf, gf) = axle_traction(&c, o, 0, x[1]);
        let (nr, gr) = axle_traction(&c, o, 1, x[2]);
        let dw = if engine {
            (d.efficiency * i * governed_torque(cfg, x[3] * i / RAD_S_PER_RPM)
                - r * (gr + lead * gf))
                / j
        } else {
            0.0
        };
        [
            (nf + nr - resist_n) / m,
            (lead * x[3] * r * (1.0 - x[1]) - x[0]) / sigma,
            (x[3] * r * (1.0 - x[2]) - x[0]) / sigma,
            dw,
        ]
    };
    let h = 1e-4;
    let mut x = x0;
    let mut out = vec![x];
    let steps = (t_s / h).round() as usize;
    for k in 1..=steps {
        let k1 = f(x);
        let a = |y: [f64; 4], k: [f64; 4], s: f64| std::array::from_fn(|q| y[q] + s * k[q]);
        let k2 = f(a(x, k1, h / 2.0));
        let k3 = f(a(x, k2, h / 2.0));
        let k4 = f(a(x, k3, h));
        x = std::array::from_fn(|q| x[q] + h / 6.0 * (k1[q] + 2.0 * k2[q] + 2.0 * k3[q] + k4[q]));
        if k % 100 == 0 {
            out.push(x);
        }
    }
    out
}

/// A drawbar-pull step on the raised plough, ridden out at 10 ms steps: the plant's ground
/// speed against the reference; returns (largest deviation over the speed change, the
/// acceleration of the first step, the predicted one, the final slip's net traction, the
/// pull).
fn pull_step(drive: Drive) -> (f64, f64, f64, f64, f64) {
    let cfg = config(drive, Motion::Dynamic);
    let field = FieldProfile::uniform(cfg.soil, 0.0, 1.0e6);
    let mut plant = Plant::new(cfg.clone(), field).expect("plant builds");
    let r = plant.rolling_radius_m();
    let w = 2.5 / r;
    let inp = inputs(1.0, w);
    plant.set_drawbar_load_n(20e3).expect("valid load");
    let mut o = *plant.last_outputs();
    for _ in 0..3000 {
        o = plant.step(&inp, 0.01);
    }
    assert!(o.flags.raised && !o.flags.engine_stalled);
    let m = cfg.total_mass_kg();
    let step_n = 5e3;
    plant.set_drawbar_load_n(20e3 + step_n).expect("valid load");
    let engine = drive == Drive::Engine;
    let w0 = o.wheel_speed_mps / r;
    let x0 = [o.ground_speed_mps, steady_front_slip(&cfg, &o), o.slip, w0];
    // The steady state's resistance: what the tyres give at its slips (raised plough: the
    // drawbar load and the non-driven rolling resistance; 0 with all axles driven).
    let resist0 = steady_net(&cfg, &o);
    let resist = resist0 + step_n;
    let want = reference(&cfg, &o, r, resist, x0, engine, 8.0);
    let (v_end, _, _) = (want[want.len() - 1][0], 0, 0);
    let dv = (v_end - x0[0]).abs();
    let mut worst: f64 = 0.0;
    let mut first_acc = 0.0;
    let mut speeds = vec![x0[0]];
    for (k, ref_x) in want.iter().enumerate().skip(1) {
        let p = plant.step(&inp, 0.01);
        if k == 1 {
            first_acc = (p.ground_speed_mps - x0[0]) / 0.01;
        }
        worst = worst.max((p.ground_speed_mps - ref_x[0]).abs() / dv);
        speeds.push(p.ground_speed_mps);
        o = p;
    }
    if !engine {
        // The linearised mass on tyres: m dv' = N_f' ds_f' + N_r' ds_r', sigma ds_j' = -u_j
        // ds_j' - dv'. With equal peripheral speeds (u_f = (1 + lead) u_r, lead ~2 %) the
        // two slips move as one, s' with N' = N_f' + N_r' and u = u_r:
        // lambda^2 + (u / sigma) lambda + N' / (m sigma) = 0, a = u / (2 sigma). The speed per
        // force is -(sigma s + u) / (m sigma s^2 + m u s + N'): the zero at -2a makes the
        // acceleration's impulse response e^(-a t) (cos w_d t + a / w_d sin w_d t), so the
        // speed's first minimum (underdamped here) is at (pi - atan(w_d / a)) / w_d.
        let c = cfg.traction;
        let sf = steady_front_slip(&cfg, &o);
        let slope = |j: usize, s: f64| {
            (axle_traction(&c, &o, j, s + 1e-6).0 - axle_traction(&c, &o, j, s - 1e-6).0) / 2e-6
        };
        let n_slope = slope(0, sf) + slope(1, o.slip);
        let sigma = cfg.vehicle.relaxation_length_m;
        let u = w * r;
        let wn2 = n_slope / (m * sigma);
        let zeta_wn = u / (2.0 * sigma);
        assert!(wn2 > zeta_wn * zeta_wn, "underdamped at these numbers");
        let wd = (wn2 - zeta_wn * zeta_wn).sqrt();
        let t_peak = (std::f64::consts::PI - (wd / zeta_wn).atan()) / wd;
        let k_min = (1..speeds.len() - 1)
            .find(|&k| speeds[k] < speeds[k - 1] && speeds[k] <= speeds[k + 1])
            .expect("a first minimum");
        eprintln!(
            "f_n {:.2} Hz, zeta {:.3}, envelope time constant {:.3} s; first minimum at {:.2} s, predicted {t_peak:.3} s",
            wn2.sqrt() / std::f64::consts::TAU,
            zeta_wn / wn2.sqrt(),
            1.0 / zeta_wn,
            k_min as f64 * 0.01
        );
        assert!((k_min as f64 * 0.01 - t_peak).abs() <= 0.02 + 0.03 * t_peak);
    }
    let final_n = steady_net(&cfg, &o);
    (worst, first_acc, -step_n / m, final_n, resist)
}

/// The pull step's checks (see [`pull_step`]).
fn check_pull_step(drive: Drive) {
    let (worst, acc, acc_want, final_n, resist) = pull_step(drive);
    eprintln!(
        "{drive:?}: worst {worst:.4} of the speed change, a {acc:.4} vs {acc_want:.4} m/s^2, N {final_n:.0} vs {resist:.0} N"
    );
    // The first step: the slip has hardly moved yet, the whole step decelerates the mass.
    assert!(
        (acc - acc_want).abs() < 0.01 * acc_want.abs(),
        "a {acc} vs {acc_want}"
    );
    assert!(
        worst < 0.02,
        "speed off the reference by {worst} of its change"
    );
    assert!(
        (final_n - resist).abs() < 0.002 * resist,
        "N {final_n} vs {resist}"
    );
}

#[test]
fn a_pull_step_decelerates_with_the_mass_and_settles_as_mass_and_relaxation_predict() {
    check_pull_step(Drive::PrescribedWheelSpeed);
}

#[test]
fn with_the_engine_a_pull_step_also_droops_the_wheel_speed_as_predicted() {
    check_pull_step(Drive::Engine);
}

/// The mud ramp of the issue: firm loam, then the cone index falls to 150 kPa over 40 m with
/// the plough at 25 cm; returns (slip, ground speed) every 10 ms.
fn mud_ramp(motion: Motion) -> Vec<(f64, f64)> {
    let cfg = config(Drive::PrescribedWheelSpeed, motion);
    let text = format!("length_m = 400.0\n{FIRM_LOAM}")
        + r#"
[[variation]]
parameter = "cone_index_kpa"
kind = "ramp"
from_m = 20.0
to_m = 60.0
to_value = 150.0
"#;
    let field = FieldProfile::from_toml_str(&text, "mud-ramp", Path::new(".")).expect("field");
    let op = Plant::operating_point(
        cfg.clone(),
        hitchbench_plant::plant::OperatingHitch::MeanDepth(0.25),
        2.2,
        None,
    )
    .expect("operating point");
    let mut plant = Plant::new(cfg, field).expect("plant builds");
    let w = 2.4 / plant.rolling_radius_m();
    let inp = inputs(op.hitch_position_fraction, w);
    (0..6000)
        .map(|_| {
            let o = plant.step(&inp, 0.01);
            (o.slip, o.ground_speed_mps)
        })
        .collect()
}

/// Sign changes of the slip's rate, changes below `dead_band` ignored.
fn sign_changes(slip: &[f64], dead_band: f64) -> usize {
    let mut last = 0.0_f64;
    let mut n = 0;
    for w in slip.windows(2) {
        let d = w[1] - w[0];
        if d.abs() <= dead_band {
            continue;
        }
        if last != 0.0 && d.signum() != last.signum() {
            n += 1;
        }
        last = d;
    }
    n
}

#[test]
fn on_a_mud_ramp_slip_rises_to_the_traction_limit_over_seconds_without_chatter() {
    let quasi = mud_ramp(Motion::QuasiStatic);
    let dynamic = mud_ramp(Motion::Dynamic);
    let biggest_jump = |run: &[(f64, f64)]| {
        run.windows(2)
            .map(|w| (w[1].0 - w[0].0).abs())
            .fold(0.0, f64::max)
    };
    // The paper's quasi-static model jumps to full slip (and zero speed) in one step where
    // the demand passes the curve's peak ...
    let jump_qs = biggest_jump(&quasi);
    let jump_dyn = biggest_jump(&dynamic);
    let slip: Vec<f64> = dynamic.iter().map(|p| p.0).collect();
    let speed: Vec<f64> = dynamic.iter().map(|p| p.1).collect();
    eprintln!(
        "largest slip change in a 10 ms step: quasi-static {jump_qs:.3}, dynamic {jump_dyn:.4}"
    );
    assert!(jump_qs > 0.3, "quasi-static jump {jump_qs}");
    // ... the dynamic one rises to the limit once, over more than a second.
    assert!(jump_dyn < 0.1, "dynamic jump {jump_dyn}");
    let full = slip
        .iter()
        .position(|s| *s > 0.99)
        .expect("reaches the traction limit");
    eprintln!(
        "slip 0.10 -> 0.99 from step {} to {full}; sign changes of d(slip)/dt after: {}",
        slip[..full].iter().rposition(|s| *s < 0.10).unwrap_or(0),
        sign_changes(&slip[full.saturating_sub(1000)..], 1e-6)
    );
    // From 10 % (the slip of the firm loam is below) to the limit: the rise.
    let start = slip[..full]
        .iter()
        .rposition(|s| *s < 0.10)
        .expect("starts below 10 %");
    assert!(
        (full - start) as f64 * 0.01 >= 1.0,
        "slip rose from 0.10 to 0.99 in {} s",
        (full - start) as f64 * 0.01
    );
    assert_eq!(sign_changes(&slip[start..], 1e-6), 0, "slip chatters");
    assert!(
        speed[full..].iter().all(|v| *v < 0.05),
        "the tractor is stuck"
    );
}

#[test]
fn uphill_the_tyres_carry_the_grade_force_m_g_sin_alpha() {
    // Raised plough, all axles driven (the default): no pull but the grade's, so at a steady
    // speed the tyres' net traction is m g sin(alpha) on a 5 % slope and 0 on the flat.
    let cfg = config(Drive::PrescribedWheelSpeed, Motion::Dynamic);
    assert!(cfg.tractor.front_axle.driven && cfg.tractor.rear_axle.driven);
    let text = format!("length_m = 1000.0\n{FIRM_LOAM}")
        + r#"
[[variation]]
parameter = "surface_height_m"
kind = "ramp"
from_m = 30.0
to_m = 130.0
to_value = 5.0
"#;
    let field = FieldProfile::from_toml_str(&text, "slope", Path::new(".")).expect("field");
    let mut plant = Plant::new(cfg.clone(), field).expect("plant builds");
    let inp = inputs(1.0, 2.0 / plant.rolling_radius_m());
    let mut flat = None;
    let mut o = *plant.last_outputs();
    while o.distance_m < 110.0 {
        o = plant.step(&inp, 0.01);
        if flat.is_none() && o.distance_m > 20.0 {
            flat = Some(o);
        }
    }
    let flat = flat.expect("flat state");
    let alpha = (5.0_f64 / 100.0).atan();
    let want = cfg.total_mass_kg() * hitchbench_plant::G_MPS2 * alpha.sin();
    let got = steady_net(&cfg, &o);
    eprintln!(
        "grade force {got:.0} N vs m g sin(alpha) {want:.0} N; flat {:.1} N; speed {:.4} vs {:.4} m/s",
        steady_net(&cfg, &flat),
        o.ground_speed_mps,
        flat.ground_speed_mps
    );
    assert!(steady_net(&cfg, &flat).abs() < 1.0);
    assert!((got - want).abs() < 0.005 * want, "{got} vs {want}");
    assert!(o.ground_speed_mps < flat.ground_speed_mps);
}

/// The dynamic plant with `motion` over the undulating field, the hitch commanded to 0.25 at a
/// 2.5 m/s wheel speed (9 km/h): held far too deep, near the traction limit in the troughs.
fn held_too_deep_over_the_undulating_field(motion: Motion) -> (Plant, PlantInputs) {
    let mut cfg = config(Drive::PrescribedWheelSpeed, motion);
    cfg.dynamics.model = DynamicsModel::RigidBody;
    // Held: the oil as a static compliance, the linkage holding the plough down where its soil
    // contacts push it up. On the oil the single-acting cylinders let it float up at the
    // crests (tests/hydraulics.rs), and the case (a plough far too deep, near the traction
    // limit) is not reached.
    cfg.actuator.hydraulic.implement_on_oil = false;
    let path =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../../bench-configs/fields/undulating.toml");
    let field = FieldProfile::from_toml_path(&path).expect("undulating field");
    let plant = Plant::new(cfg, field).expect("plant builds");
    let inp = PlantInputs {
        hitch: HitchInput::Command(0.25),
        wheel_angular_speed_rad_s: 2.5 / plant.rolling_radius_m(),
    };
    (plant, inp)
}

/// The known limit of pitch and bounce with the quasi-static motion (the ground speed from
/// the slip every step): the same held-too-deep run as the test below, near the traction limit
/// in the troughs, fails a step now and then (crates/plant/src/dynamics.rs). Counted here so
/// that the figure in the docs stays true: 1 of ~9 000 steps in 200 m (2026-12-23), where
/// session 10 counted 27.
#[test]
fn over_the_undulating_field_the_quasi_static_motion_fails_at_most_a_few_steps() {
    let (mut plant, inp) = held_too_deep_over_the_undulating_field(Motion::QuasiStatic);
    let (mut failed, mut steps) = (0, 0);
    while plant.last_outputs().distance_m < 200.0 && steps < 100_000 {
        let o = plant.step(&inp, 0.01);
        steps += 1;
        failed += usize::from(o.flags.solver_not_converged);
    }
    eprintln!("quasi-static motion: {failed} failed steps of {steps}");
    assert!(plant.last_outputs().distance_m >= 200.0);
    assert!(failed <= 3, "{failed} failed steps in 200 m");
}

#[test]
fn over_the_undulating_field_the_dynamic_motion_solves_every_step() {
    // Issue 14's open case: the hitch commanded to 0.25 over the 10 m x 0.10 m undulation at
    // 9 km/h with pitch and bounce, near the traction limit in the troughs (slip 0.3-0.4).
    // With the ground speed a state the coupled solve no longer iterates on the speed.
    let (mut plant, inp) = held_too_deep_over_the_undulating_field(Motion::Dynamic);
    let (mut failed, mut steps, mut slip_max) = (0, 0, 0.0_f64);
    while plant.last_outputs().distance_m < 200.0 && steps < 100_000 {
        let o = plant.step(&inp, 0.01);
        steps += 1;
        failed += usize::from(o.flags.solver_not_converged);
        if o.distance_m > 5.0 {
            slip_max = slip_max.max(o.slip);
        }
    }
    eprintln!("{failed} failed steps of {steps}, slip max {slip_max:.3}");
    assert!(plant.last_outputs().distance_m >= 200.0);
    assert!(
        slip_max > 0.25,
        "the case is near the traction limit: slip max {slip_max}"
    );
    assert_eq!(failed, 0);
}

/// A CVT tractor with the plough raised pulling `drawbar_n` for 60 s: the last outputs.
fn cvt_run(drawbar_n: f64) -> (PlantConfig, PlantOutputs, f64, f64) {
    transmission_run(drawbar_n, hitchbench_plant::driveline::Transmission::Cvt)
}

/// [`cvt_run`] with either gearbox; also the largest slip of the first 10 s (the launch).
fn transmission_run(
    drawbar_n: f64,
    transmission: hitchbench_plant::driveline::Transmission,
) -> (PlantConfig, PlantOutputs, f64, f64) {
    let mut cfg = config(Drive::Engine, Motion::Dynamic);
    cfg.driveline.transmission = transmission;
    cfg.driveline.cvt.target_wheel_speed_mps = 3.0;
    let field = FieldProfile::uniform(cfg.soil, 0.0, 1.0e6);
    let mut plant = Plant::new(cfg.clone(), field).expect("plant builds");
    plant.set_drawbar_load_n(drawbar_n).expect("valid load");
    let inp = inputs(1.0, 0.0);
    let mut o = *plant.last_outputs();
    let mut launch_slip: f64 = 0.0;
    for k in 0..6000 {
        o = plant.step(&inp, 0.01);
        if k < 1000 {
            launch_slip = launch_slip.max(o.slip);
        }
    }
    assert!(o.flags.raised && !o.flags.engine_stalled);
    (cfg, o, plant.rolling_radius_m(), launch_slip)
}

#[test]
fn a_cvt_holds_the_set_wheel_speed_until_its_engine_load_control_drops_the_ratio() {
    let rpm = |o: &PlantOutputs| o.engine_speed_rad_s / RAD_S_PER_RPM;
    // Light load: the set wheel speed, the engine on its droop line above the limit.
    let (cfg, light, _, launch_slip) = cvt_run(10e3);
    let d = &cfg.driveline;
    let n_lim = d.engine_speed_setpoint_rpm * (1.0 - d.cvt.engine_load_control);
    eprintln!(
        "light: wheel {:.4} m/s, engine {:.1} rpm (limit {n_lim:.1})",
        light.wheel_speed_mps,
        rpm(&light)
    );
    assert!(
        (light.wheel_speed_mps - 3.0).abs() < 0.003,
        "{}",
        light.wheel_speed_mps
    );
    assert!(rpm(&light) > n_lim);
    // From standstill at its slowest ratio the CVT launches with less than half the slip of
    // a clutch engaged in gear.
    let (_, _, _, gear_slip) =
        transmission_run(10e3, hitchbench_plant::driveline::Transmission::Powershift);
    eprintln!(
        "light: launch slip max {launch_slip:.3} (in gear {gear_slip:.3}), steady {:.3}",
        light.slip
    );
    assert!(
        launch_slip < 0.5 * gear_slip,
        "launch slip {launch_slip} vs {gear_slip}"
    );
    // Heavy load: the engine held at the limit on its full-load curve, the wheels slower.
    let (cfg, heavy, r, _) = cvt_run(45e3);
    let n = rpm(&heavy);
    let t_want = governed_torque(&cfg, n);
    // At rest in the ratio, the wheel torque is the engine's through it: eta i T_e.
    let i = heavy.engine_speed_rad_s / (heavy.wheel_speed_mps / r);
    let wheel_want = cfg.driveline.efficiency * i * heavy.engine_torque_nm;
    eprintln!(
        "heavy: wheel {:.4} m/s, engine {n:.1} rpm (limit {n_lim:.1}), torque {:.1} vs table {t_want:.1} N m, ratio {i:.2}, wheel torque {:.0} vs eta i T_e {wheel_want:.0} N m",
        heavy.wheel_speed_mps, heavy.engine_torque_nm, heavy.wheel_torque_nm
    );
    assert!((heavy.wheel_torque_nm - wheel_want).abs() < 0.005 * wheel_want);
    assert!(
        (n - n_lim).abs() < 0.01 * n_lim,
        "engine {n} rpm vs {n_lim}"
    );
    assert!((heavy.engine_torque_nm - t_want).abs() < 0.01 * t_want);
    assert!(heavy.wheel_speed_mps < 0.97 * 3.0);
}

#[test]
fn with_pitch_and_bounce_the_links_accelerate_the_implement_with_the_tractor() {
    // The plough raised (no soil force), pitch and bounce on: while the tractor slows after a
    // drawbar step the links pull the plough along, F_x = m_plough a (d'Alembert: the
    // inertial force -m a at the plough's CG); before the step they hold it in x with 0.
    let mut cfg = config(Drive::PrescribedWheelSpeed, Motion::Dynamic);
    cfg.dynamics.model = DynamicsModel::RigidBody;
    let field = FieldProfile::uniform(cfg.soil, 0.0, 1.0e6);
    let mut plant = Plant::new(cfg.clone(), field).expect("plant builds");
    let inp = inputs(1.0, 2.5 / plant.rolling_radius_m());
    plant.set_drawbar_load_n(10e3).expect("valid load");
    let fx = |o: &PlantOutputs| o.lower_link_on_plough_n[0] + o.top_link_on_plough_n[0];
    let mut o = *plant.last_outputs();
    for _ in 0..3000 {
        o = plant.step(&inp, 0.01);
    }
    let still = fx(&o);
    plant.set_drawbar_load_n(40e3).expect("valid load");
    let mut v = vec![o.ground_speed_mps];
    let mut f = vec![fx(&o)];
    for _ in 0..100 {
        o = plant.step(&inp, 0.01);
        v.push(o.ground_speed_mps);
        f.push(fx(&o));
    }
    // The load of step k uses the acceleration of step k - 1.
    let m = cfg.plough.mass_kg;
    let (mut want, mut got) = (0.0, 0.0);
    for k in 2..=30 {
        want += m * (v[k - 1] - v[k - 2]) / 0.01;
        got += f[k];
    }
    let (want, got) = (want / 29.0, got / 29.0);
    eprintln!(
        "links on the plough in x: at rest {still:.1} N; mean over 0.3 s of slowing {got:.0} N against m a {want:.0} N"
    );
    assert!(still.abs() < 0.001 * m * 9.81, "{still}");
    assert!(
        want < -0.1 * m,
        "the step slows the tractor by more than 0.1 m/s^2: {want}"
    );
    assert!((got - want).abs() < 0.1 * want.abs(), "{got} vs {want}");
}

#[test]
fn a_cvt_set_to_zero_speed_holds_the_tractor_at_rest_with_the_engine_unloaded() {
    let mut cfg = config(Drive::Engine, Motion::Dynamic);
    cfg.driveline.transmission = hitchbench_plant::driveline::Transmission::Cvt;
    cfg.driveline.cvt.target_wheel_speed_mps = 0.0;
    cfg.validate().expect("a set speed of 0 is valid");
    let field = FieldProfile::uniform(cfg.soil, 0.0, 1.0e6);
    let mut plant = Plant::new(cfg.clone(), field).expect("plant builds");
    // In work (the plough's draught on the tractor) and raised, 5 s each.
    let mut o = *plant.last_outputs();
    for position in [0.3, 1.0] {
        for _ in 0..500 {
            o = plant.step(&inputs(position, 0.0), 0.01);
            assert!(!o.flags.engine_stalled);
            assert_eq!(o.wheel_speed_mps, 0.0);
            assert_eq!(o.distance_m, 0.0);
            assert_eq!(o.ground_speed_mps, 0.0);
        }
    }
    // The engine unloaded on its governor: the no-load (set) speed, no torque.
    let n_nl = cfg.driveline.engine_speed_setpoint_rpm;
    assert!(
        (o.engine_speed_rad_s / RAD_S_PER_RPM - n_nl).abs() < 1e-9,
        "{}",
        o.engine_speed_rad_s / RAD_S_PER_RPM
    );
    assert!(o.engine_torque_nm.abs() < 1e-9, "{}", o.engine_torque_nm);
}

#[test]
fn the_cvt_set_speed_changes_during_a_run_and_bad_values_are_refused() {
    let mut cfg = config(Drive::Engine, Motion::Dynamic);
    cfg.driveline.transmission = hitchbench_plant::driveline::Transmission::Cvt;
    let field = FieldProfile::uniform(cfg.soil, 0.0, 1.0e6);
    let mut plant = Plant::new(cfg.clone(), field).expect("plant builds");
    let inp = inputs(1.0, 0.0);
    let mut o = *plant.last_outputs();
    for _ in 0..3000 {
        o = plant.step(&inp, 0.01);
    }
    let set = cfg.driveline.cvt.target_wheel_speed_mps;
    assert!(
        (o.wheel_speed_mps - set).abs() < 0.01 * set,
        "{}",
        o.wheel_speed_mps
    );
    // The operator slows down: the wheels follow to the new set speed.
    assert!(plant.set_cvt_target_wheel_speed_mps(1.5).expect("in range"));
    for _ in 0..3000 {
        o = plant.step(&inp, 0.01);
    }
    assert!(
        (o.wheel_speed_mps - 1.5).abs() < 0.015,
        "{}",
        o.wheel_speed_mps
    );
    for bad in [-0.1, 15.1, f64::NAN] {
        assert!(plant.set_cvt_target_wheel_speed_mps(bad).is_err(), "{bad}");
    }
    // With a powershift the gear sets the speed: nothing changes.
    let mut ps = config(Drive::Engine, Motion::Dynamic);
    ps.driveline.transmission = hitchbench_plant::driveline::Transmission::Powershift;
    let mut p2 = Plant::new(ps.clone(), FieldProfile::uniform(ps.soil, 0.0, 1.0e6)).unwrap();
    assert!(!p2.set_cvt_target_wheel_speed_mps(1.5).expect("in range"));
}
