//! The electro-hydraulic lift in the whole plant (issue 14 item 1), against relations computed
//! here: the pump's flow over the swept volume, the lowering orifice Q = Q_ref sqrt(p / p_ref)
//! with the cylinder pressure p(x) that the plant's statics need to hold the plough at each
//! position (from the reported lift-arm torque, p = T / (n A r)), the oil's compression, the
//! dead time and the relief pressure.

mod common;

use hitchbench_plant::config::{DynamicsModel, PlantConfig};
use hitchbench_plant::field::FieldProfile;
use hitchbench_plant::plant::{HitchInput, Plant, PlantInputs, PlantOutputs};

const DEFAULT_TOML: &str = include_str!("../../../bench-configs/default.toml");
const DT: f64 = 0.01;

fn default_config() -> PlantConfig {
    let mut cfg = PlantConfig::from_toml_str(DEFAULT_TOML, "default.toml").expect("default config");
    // The run holds the wheel speed here (the paper's mode): these tests are about the
    // lift; the engine's are engine.rs and vehicle.rs.
    cfg.driveline.drive = hitchbench_plant::driveline::Drive::PrescribedWheelSpeed;
    cfg
}

/// The default configuration with the static plant: for the lift's own relations at a load
/// that holds still (with pitch and bounce the bouncing implement changes the lift's load, and
/// the oil column's compliance moves a valve-held hitch by ~1e-5 of the stroke).
fn static_config() -> PlantConfig {
    let mut cfg = default_config();
    cfg.dynamics.model = DynamicsModel::Static;
    cfg
}

fn plant(cfg: &PlantConfig) -> Plant {
    Plant::new(cfg.clone(), FieldProfile::uniform(cfg.soil, 0.0, 1.0e4)).expect("plant")
}

fn step(plant: &mut Plant, hitch: HitchInput) -> PlantOutputs {
    plant.step(
        &PlantInputs {
            hitch,
            wheel_angular_speed_rad_s: 0.0,
        },
        DT,
    )
}

/// n A [m^2], r [m], S [m] of the configured cylinders.
fn cylinder_geometry(cfg: &PlantConfig) -> (f64, f64, f64) {
    let h = &cfg.hitch;
    let area =
        f64::from(h.lift_cylinder_count) * std::f64::consts::PI * h.lift_cylinder_bore_m.powi(2)
            / 4.0;
    let travel = (h.lift_arm_angle_lowered_deg - h.lift_arm_angle_raised_deg).to_radians();
    (
        area,
        h.lift_cylinder_lever_m,
        h.lift_cylinder_lever_m * travel,
    )
}

/// Pressure [Pa] that holds the hitch still at `x`: the statics' lifting torque over n A r.
fn holding_pressure(cfg: &PlantConfig, x: f64) -> f64 {
    let (area, lever, _) = cylinder_geometry(cfg);
    let mut p = plant(cfg);
    let o = step(&mut p, HitchInput::Measured(x));
    assert!(o.flags.raised, "the plough touches the soil at {x}");
    (-o.lift_arm_torque_nm / (area * lever)).max(0.0)
}

/// Time [s] to move the hitch from `x_from` to `x_to` at full valve opening, computed from the
/// relations: the oil volume at zero pressure V0(x) = (V_dead + x A S) / (1 - p(x) / beta)
/// changes by the flow Q(p) / (1 - p / beta) (Q at the cylinder's pressure), so
/// t = sum dV0 (1 - p / beta) / Q(p) over a fine grid.
fn expected_time(cfg: &PlantConfig, x_from: f64, x_to: f64, flow: impl Fn(f64) -> f64) -> f64 {
    let hy = &cfg.actuator.hydraulic;
    let (area, _, stroke) = cylinder_geometry(cfg);
    let n = 140;
    let xs: Vec<f64> = (0..=n)
        .map(|k| x_from + (x_to - x_from) * k as f64 / n as f64)
        .collect();
    let ps: Vec<f64> = xs.iter().map(|x| holding_pressure(cfg, *x)).collect();
    let v0 = |x: f64, p: f64| {
        (hy.dead_volume_m3 + x * area * stroke) / (1.0 - p / hy.oil_bulk_modulus_pa)
    };
    let mut t = 0.0;
    for k in 0..n {
        let pm = 0.5 * (ps[k] + ps[k + 1]);
        let dv = (v0(xs[k + 1], ps[k + 1]) - v0(xs[k], ps[k])).abs();
        t += dv * (1.0 - pm / hy.oil_bulk_modulus_pa) / flow(pm);
    }
    t
}

/// Simulated time [s] from crossing `x_from` to crossing `x_to` under a valve command `u`,
/// starting at rest at `start`.
fn simulated_time(cfg: &PlantConfig, start: f64, u: f64, x_from: f64, x_to: f64) -> f64 {
    let mut p = plant(cfg);
    step(&mut p, HitchInput::Measured(start));
    let (mut t, mut t_from) = (0.0, None);
    let crossed = |x: f64, a: f64| if u > 0.0 { x >= a } else { x <= a };
    for _ in 0..10_000 {
        let o = step(&mut p, HitchInput::Valve(u));
        t += DT;
        let x = o.hitch_position_fraction;
        if t_from.is_none() && crossed(x, x_from) {
            t_from = Some(t);
        }
        if crossed(x, x_to) {
            return t - t_from.expect("crossed x_from first");
        }
    }
    panic!("never reached {x_to}");
}

fn with_plough_mass(mass_kg: f64) -> PlantConfig {
    let mut cfg = default_config();
    cfg.plough.mass_kg = mass_kg;
    cfg
}

/// The range of travel in which the plough stays out of the soil.
const X_LOW: f64 = 0.70;
const X_HIGH: f64 = 0.95;

#[test]
fn raise_and_lower_times_follow_the_pump_and_the_orifice_for_three_implements() {
    full_stroke_times_follow_the_relations(false);
}

#[test]
fn on_the_oil_the_full_stroke_times_still_follow_the_pump_and_the_orifice() {
    // The implement's inertia on the oil delays the start of a move by a fraction of its
    // period, not the flow-limited travel: the damper acts on the column's compression only.
    full_stroke_times_follow_the_relations(true);
}

fn full_stroke_times_follow_the_relations(on_oil: bool) {
    let mut last_lower = f64::INFINITY;
    for (label, mass) in [
        ("light", 800.0),
        ("default", default_config().plough.mass_kg),
        ("heavy", 2500.0),
    ] {
        let mut cfg = with_plough_mass(mass);
        cfg.actuator.hydraulic.implement_on_oil = on_oil;
        let hy = cfg.actuator.hydraulic;
        let relief = cfg.hitch.relief_pressure_pa;
        let p_top = holding_pressure(&cfg, X_HIGH);
        assert!(
            p_top < relief,
            "{label}: {p_top} Pa at {X_HIGH} is above the relief pressure"
        );
        let raise = simulated_time(&cfg, 0.6, 1.0, X_LOW, X_HIGH);
        let raise_expected = expected_time(&cfg, X_LOW, X_HIGH, |_| hy.raise_flow_m3_s);
        let lower = simulated_time(&cfg, 1.0, -1.0, X_HIGH, X_LOW);
        let lower_expected = expected_time(&cfg, X_HIGH, X_LOW, |p| {
            hy.lower_flow_at_reference_m3_s * (p / hy.lower_reference_pressure_pa).sqrt()
        });
        println!(
            "{label} plough {mass} kg{}: raise {X_LOW}-{X_HIGH} in {raise:.3} s (relations {raise_expected:.3} s), \
             lower in {lower:.3} s (orifice {lower_expected:.3} s), holding pressure {:.1}-{:.1} bar",
            if on_oil { " on the oil" } else { "" },
            holding_pressure(&cfg, X_LOW) / 1e5,
            p_top / 1e5
        );
        // One step (10 ms) of resolution at each crossing.
        assert!(
            (raise - raise_expected).abs() <= 2.0 * DT,
            "{label}: raise {raise} against {raise_expected}"
        );
        // On the oil the implement first has to be set moving: the start of a drop lags by up
        // to a quarter of the mode's period (omega^2 = k / M at the top of the travel), never
        // ahead of the orifice.
        let lag = if on_oil {
            let (area, lever, stroke) = cylinder_geometry(&cfg);
            let beta = hy.oil_bulk_modulus_pa;
            let k = area * area * beta * (1.0 - p_top / beta)
                / (hy.dead_volume_m3 + area * X_HIGH * stroke);
            let mass = lift_inertia_by_differences(&cfg, X_HIGH) / (lever * lever);
            0.25 * 2.0 * std::f64::consts::PI / (k / mass).sqrt()
        } else {
            0.0
        };
        assert!(
            lower - lower_expected <= 2.0 * DT + 0.01 * lower_expected + lag
                && lower_expected - lower <= 2.0 * DT + 0.01 * lower_expected,
            "{label}: lower {lower} against {lower_expected} (lag allowed {lag})"
        );
        assert!(
            lower < last_lower,
            "{label}: lowering did not get faster with load"
        );
        last_lower = lower;
    }
}

#[test]
fn a_step_command_shows_the_dead_time_before_the_hitch_moves() {
    // Two runs from the same state: a step command, and the valve held closed. With pitch and
    // bounce (and the implement on the oil) the hitch moves in both from the first step, with
    // the tractor's motion; the two stay bit-identical until the valve opens, one dead time
    // after the command.
    let cfg = default_config();
    let dead = cfg.actuator.hydraulic.valve_dead_time_s;
    let mut commanded = plant(&cfg);
    step(&mut commanded, HitchInput::Measured(0.8));
    let mut held = commanded.clone();
    let mut t = 0.0;
    let mut first = None;
    for _ in 0..50 {
        let a = step(&mut commanded, HitchInput::Command(0.95));
        let b = step(&mut held, HitchInput::Valve(0.0));
        t += DT;
        if first.is_none() && a.hitch_position_fraction != b.hitch_position_fraction {
            assert!(a.hitch_position_fraction > b.hitch_position_fraction);
            first = Some(t);
        }
    }
    let first = first.expect("the hitch never moved");
    println!("dead time {dead} s: first motion at the end of the step ending {first:.2} s");
    assert!(
        first > dead + 1e-9,
        "moved at {first} s, before the dead time {dead} s"
    );
    assert!(first <= dead + 2.0 * DT + 1e-9, "moved only at {first} s");
}

#[test]
fn a_plough_beyond_the_lift_capacity_never_exceeds_the_relief_pressure_and_stops_where_it_is_reached()
 {
    let mut cfg = static_config();
    cfg.plough.mass_kg = 3500.0;
    cfg.plough.cg_m = [-2.5, -0.10];
    cfg.tractor.mass_kg = 12_000.0;
    cfg.tractor.cg_m = [1.6, 0.12];
    let relief = cfg.hitch.relief_pressure_pa;
    let mut p = plant(&cfg);
    step(&mut p, HitchInput::Measured(0.62));
    let mut last = None;
    let mut flagged = false;
    for _ in 0..800 {
        let o = step(&mut p, HitchInput::Command(1.0));
        assert!(
            o.lift_cylinder_pressure_pa <= relief,
            "{} Pa above the relief pressure",
            o.lift_cylinder_pressure_pa
        );
        flagged |= o.flags.lift_capacity_exceeded;
        last = Some(o);
    }
    let last = last.expect("stepped");
    assert!(flagged, "lift_capacity_exceeded never raised");
    assert!(last.hitch_position_fraction < 1.0);
    // Where it stopped, the statics need the relief pressure (within the 1 % the relief
    // valve's flow moves it per step).
    let needed = holding_pressure(&cfg, last.hitch_position_fraction);
    println!(
        "3.5 t plough stops at {:.3} of the stroke, holding pressure there {:.1} bar, relief {:.0} bar",
        last.hitch_position_fraction,
        needed / 1e5,
        relief / 1e5
    );
    assert!(
        (needed / relief - 1.0).abs() < 0.01,
        "{needed} Pa needed at the stop"
    );
}

#[test]
fn the_first_order_actuator_stays_available() {
    let mut cfg = default_config();
    cfg.actuator.model = hitchbench_plant::hitch_actuator::ActuatorModel::FirstOrder;
    let rate = cfg.actuator.lift_rate_per_s;
    let mut p = plant(&cfg);
    step(&mut p, HitchInput::Measured(0.7));
    let o = step(&mut p, HitchInput::Command(1.0));
    assert!((o.hitch_position_fraction - (0.7 + rate * DT)).abs() < 1e-12);
    assert_eq!(o.lift_valve_spool, 0.0);
    // A valve command on the first-order model moves at its rate limits.
    let o = step(&mut p, HitchInput::Valve(-0.5));
    let lower = cfg.actuator.lower_rate_per_s;
    assert!((o.hitch_position_fraction - (0.7 + rate * DT - 0.5 * lower * DT)).abs() < 1e-12);
}

/// Issue 14 item 3: the lift's steady state is the static solve. At an operating point's hitch
/// position with the valve closed, 2 s of steps in work keep the operating point's pose and
/// forces (the oil column holds: no flow, the load pressure unchanged).
#[test]
fn with_the_valve_closed_the_plant_stays_at_its_operating_point() {
    use hitchbench_plant::plant::OperatingHitch;
    let mut on_oil = static_config();
    on_oil.actuator.hydraulic.implement_on_oil = true;
    for (cfg, (depth, speed_kmh)) in [static_config(), on_oil].into_iter().flat_map(|c| {
        [(0.18, 5.5), (0.25, 7.0), (0.30, 10.0)]
            .into_iter()
            .map(move |d| (c.clone(), d))
    }) {
        let op = Plant::operating_point(
            cfg.clone(),
            OperatingHitch::MeanDepth(depth),
            speed_kmh / 3.6,
            None,
        )
        .expect("operating point");
        let mut p = plant(&cfg);
        let omega = op.wheel_speed_mps / p.rolling_radius_m();
        let mut o = p.step(
            &PlantInputs {
                hitch: HitchInput::Measured(op.hitch_position_fraction),
                wheel_angular_speed_rad_s: omega,
            },
            DT,
        );
        for _ in 0..200 {
            o = p.step(
                &PlantInputs {
                    hitch: HitchInput::Valve(0.0),
                    wheel_angular_speed_rad_s: omega,
                },
                DT,
            );
        }
        let rel = |a: f64, b: f64| (a - b).abs() / b.abs().max(1.0);
        assert!(
            (o.hitch_position_fraction - op.hitch_position_fraction).abs() < 1e-9,
            "{depth} m: hitch moved to {}",
            o.hitch_position_fraction
        );
        assert!(
            rel(o.mean_depth_m, op.mean_depth_m) < 1e-6,
            "{depth} m: depth {} against {}",
            o.mean_depth_m,
            op.mean_depth_m
        );
        assert!(
            rel(o.draft_n, op.draft_n) < 1e-5,
            "{depth} m: load-pin draft {} against {}",
            o.draft_n,
            op.draft_n
        );
        assert!(rel(o.implement_draught_n, op.implement_draught_n) < 1e-5);
        assert!(
            rel(o.lift_cylinder_pressure_pa, op.lift_cylinder_pressure_pa) < 1e-5,
            "{depth} m: pressure {} against {}",
            o.lift_cylinder_pressure_pa,
            op.lift_cylinder_pressure_pa
        );
        assert!(o.lift_cylinder_pressure_pa > 0.0);
    }
}

/// Moment of inertia of linkage and implement about the lift shaft [kg m^2], by finite
/// differences of the reported poses at two hitch positions around `x` (static plant): the
/// bodies' CG positions and angles in the tractor's frame per radian of lift arm, weighted by
/// the configured masses and pitch inertias (rods: m l^2 / 12).
fn lift_inertia_by_differences(cfg: &PlantConfig, x: f64) -> f64 {
    let h = &cfg.hitch;
    let eps = 0.002;
    let (lo, hi) = (
        common::cgs_in_tractor_frame(cfg, x - eps),
        common::cgs_in_tractor_frame(cfg, x + eps),
    );
    let dtheta = h.lift_arm_angle_rad(x + eps) - h.lift_arm_angle_rad(x - eps);
    // Bodies 1-5 (the tractor held).
    let mut j = 0.0;
    for (b, (m, _, inertia)) in common::configured_bodies(cfg).iter().enumerate().skip(1) {
        let d: Vec<f64> = (0..3).map(|k| (hi[b][k] - lo[b][k]) / dtheta).collect();
        j += m * (d[0] * d[0] + d[1] * d[1]) + inertia * d[2] * d[2];
    }
    j
}

/// A run of the dynamic plant (the ground speed a state) over `field` for 150 m at
/// `speed_mps`, the hitch brought to `position` by the servo for 3 s and then held by the
/// closed valve: (failed steps, max pressure [Pa], the hitch position of every step).
fn valve_held_over(
    field: &str,
    position: f64,
    speed_mps: f64,
    on_oil: bool,
) -> (usize, f64, Vec<f64>) {
    let mut cfg = default_config();
    cfg.vehicle.motion = Some(hitchbench_plant::vehicle::Motion::Dynamic);
    cfg.actuator.hydraulic.implement_on_oil = on_oil;
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join(format!("../../bench-configs/fields/{field}.toml"));
    let f = FieldProfile::from_toml_path(&path).expect("field");
    let mut p = Plant::new(cfg, f).expect("plant");
    let omega = speed_mps / p.rolling_radius_m();
    let (mut failed, mut max) = (0, 0.0_f64);
    let mut positions = Vec::new();
    while p.last_outputs().distance_m < 150.0 && positions.len() < 100_000 {
        let hitch = if positions.len() < 300 {
            HitchInput::Command(position)
        } else {
            HitchInput::Valve(0.0)
        };
        let o = p.step(
            &PlantInputs {
                hitch,
                wheel_angular_speed_rad_s: omega,
            },
            DT,
        );
        failed += usize::from(o.flags.solver_not_converged);
        assert!(o.draft_n.is_finite() && o.lift_cylinder_pressure_pa.is_finite());
        if positions.len() > 500 {
            max = max.max(o.lift_cylinder_pressure_pa);
        }
        positions.push(o.hitch_position_fraction);
    }
    (failed, max, positions)
}

#[test]
fn the_implement_on_the_oil_column_runs_with_pitch_and_bounce() {
    // Coupled with the tractor's pitch and bounce (the default dynamic plant), the hitch held by
    // the closed valve: in work over the undulating field and in transport over the rough
    // track at 25 km/h every step solves and the pressure stays within the relief valve's
    // characteristic (relief pressure plus its override). The oil holds the hitch up, within
    // 1 % of the stroke below where it was held; nothing holds it down: single-acting
    // cylinders cannot pull, so where the held plough's soil contacts lift it (the undulating
    // field's crests, the plough held far too deep) it floats up with the oil at zero
    // pressure, while the static compliance keeps it where it was. In transport it stays
    // within 1 % both ways.
    let cfg = default_config();
    let relief = cfg.hitch.relief_pressure_pa;
    let limit = relief * (1.0 + cfg.actuator.hydraulic.relief_override_fraction);
    for (field, position, speed) in [("undulating", 0.25, 2.5), ("rough-track", 0.9, 7.0)] {
        let (f_off, max_off, static_x) = valve_held_over(field, position, speed, false);
        let (f_on, max_on, oil_x) = valve_held_over(field, position, speed, true);
        // From 2 s after the valve closed: the hitch on the oil against the static compliance.
        let (mut rise, mut sink) = (0.0_f64, 0.0_f64);
        for (a, b) in oil_x.iter().zip(&static_x).skip(500) {
            rise = rise.max(a - b);
            sink = sink.max(b - a);
        }
        eprintln!(
            "{field}: pressure max {:.0} / {:.0} bar (static / on the oil); on the oil the held \
             hitch was up to {rise:.4} above and {sink:.4} below the static compliance's",
            max_off / 1e5,
            max_on / 1e5,
        );
        assert_eq!((f_off, f_on), (0, 0), "{field}: failed steps");
        assert!(max_on <= limit, "{field}: {max_on} Pa above {limit} Pa");
        assert!(sink < 0.01, "{field}: the held hitch sank {sink} below");
        if field == "rough-track" {
            assert!(rise < 0.01, "{field}: the held hitch rose {rise} above");
            // Deterministic: a repeat is bit-identical.
            let (_, _, again) = valve_held_over(field, position, speed, true);
            assert!(
                again
                    .iter()
                    .zip(&oil_x)
                    .all(|(a, b)| a.to_bits() == b.to_bits())
                    && again.len() == oil_x.len(),
                "a repeat differs"
            );
        }
    }
}

/// The dynamic plant holding the raised plough at 0.9 by its position servo (tractor
/// standing) for 20 s: over the last 10 s the range of hitch positions [stroke fraction] and
/// the share of steps in which the valve was open (0: the servo came to rest inside its dead
/// band).
fn servo_hold(gain: f64, on_oil: bool) -> (f64, f64) {
    let mut cfg = default_config();
    cfg.vehicle.motion = Some(hitchbench_plant::vehicle::Motion::Dynamic);
    cfg.actuator.hydraulic.implement_on_oil = on_oil;
    cfg.actuator.hydraulic.servo_gain_per_fraction = gain;
    let mut p = plant(&cfg);
    let (mut lo, mut hi, mut open) = (f64::INFINITY, f64::NEG_INFINITY, 0);
    for k in 0..2000 {
        let o = step(&mut p, HitchInput::Command(0.9));
        assert!(o.flags.raised && !o.flags.solver_not_converged);
        if k >= 1000 {
            lo = lo.min(o.hitch_position_fraction);
            hi = hi.max(o.hitch_position_fraction);
            open += usize::from(o.lift_valve_spool != 0.0);
        }
    }
    (hi - lo, open as f64 / 1000.0)
}

#[test]
fn the_hitch_servo_is_resonance_limited_with_the_implement_on_the_oil() {
    // The servo (an integrating plant: flow -> position, behind the valve's dead time and
    // spool lag, sampling the position once per 10 ms plant step) closes its loop around the
    // implement-on-oil mode, a resonance of the hitch on the oil coupled with the tractor's
    // pitch and bounce: the loop gain is bounded at the resonance. At the default gain of 30
    // per stroke fraction the raised plough settles (the valve closes inside the servo's dead
    // band; the hitch still moves a little with the tractor's slow pitch, the oil compressing
    // under the changing load), at 60 it limit-cycles with the valve working all the time;
    // without the mode (the static compliance) 60 settles.
    let (settled_range, settled_open) = servo_hold(30.0, true);
    let (cycling_range, cycling_open) = servo_hold(60.0, true);
    let (static_range, static_open) = servo_hold(60.0, false);
    eprintln!(
        "held at 0.9 (range, share of steps with the valve open): gain 30 on the oil \
         {settled_range:.4}, {settled_open:.2}; gain 60 on the oil {cycling_range:.4}, \
         {cycling_open:.2}; gain 60 static compliance {static_range:.5}, {static_open:.2}"
    );
    assert_eq!(settled_open, 0.0, "gain 30 did not settle");
    assert!(
        settled_range < 0.01,
        "gain 30: range {settled_range} (the servo's dead band is 0.01)"
    );
    assert!(
        cycling_open > 0.3 && cycling_range > 0.02,
        "no limit cycle at 60"
    );
    assert!(
        static_open == 0.0 && static_range < 1e-3,
        "static compliance at 60"
    );
}

#[test]
fn beyond_the_lift_capacity_on_the_oil_the_plough_swings_on_the_relief_valve_as_a_damped_pendulum()
{
    // The 3.5 t plough of the test above, now on the oil (the dynamic plant): the servo asks
    // for the top, the pump feeds at full opening, and the hitch rises until the relief valve
    // holds it. There the oil's force barely changes with position, so the plough swings about
    // that point on the slope of its own lifting torque, a pendulum of the linkage's inertia,
    // damped by the relief valve's pressure-flow slope (the flow must follow the piston:
    // n A y' = Q(p), so p moves by n A y' / Q'(p), a damper c = (n A)^2 / |Q'|). Against the
    // relations computed here (the lifting torque's slope from the static plant, the inertia
    // from the poses, Q' from the configured pump, orifice and override), the tractor's motion
    // neglected (the swing is ~2.5 times slower than its pitch mode).
    let mut cfg = default_config();
    cfg.actuator.hydraulic.implement_on_oil = true;
    cfg.plough.mass_kg = 3500.0;
    cfg.plough.cg_m = [-2.5, -0.10];
    cfg.tractor.mass_kg = 12_000.0;
    cfg.tractor.cg_m = [1.6, 0.12];
    let hy = cfg.actuator.hydraulic;
    let relief = cfg.hitch.relief_pressure_pa;
    let band = hy.relief_override_fraction * relief;
    let mut p = plant(&cfg);
    step(&mut p, HitchInput::Measured(0.62));
    let (mut xs, mut ps) = (Vec::new(), Vec::new());
    let mut flagged = false;
    for _ in 0..12_000 {
        let o = step(&mut p, HitchInput::Command(1.0));
        assert!(!o.flags.solver_not_converged);
        assert!(
            o.lift_cylinder_pressure_pa <= relief + band,
            "{} Pa above the relief valve's characteristic",
            o.lift_cylinder_pressure_pa
        );
        flagged |= o.flags.lift_capacity_exceeded;
        xs.push(o.hitch_position_fraction);
        ps.push(o.lift_cylinder_pressure_pa);
    }
    assert!(flagged, "lift_capacity_exceeded never raised");
    // The swing from 40 s on (small enough that the pressure stays in the override band).
    let from = 4000;
    let x_c = xs[from..].iter().sum::<f64>() / (xs.len() - from) as f64;
    let dev: Vec<f64> = xs[from..].iter().map(|x| x - x_c).collect();
    let mut crossings = Vec::new();
    for i in 1..dev.len() {
        if dev[i - 1] < 0.0 && dev[i] >= 0.0 {
            crossings.push((i - 1) as f64 + dev[i - 1] / (dev[i - 1] - dev[i]));
        }
    }
    assert!(crossings.len() >= 4, "{} upward crossings", crossings.len());
    let n = crossings.len() - 1;
    let period_s = (crossings[n] - crossings[0]) / n as f64 * DT;
    let peaks: Vec<f64> = crossings
        .windows(2)
        .map(|w| {
            dev[w[0].ceil() as usize..=w[1].floor() as usize]
                .iter()
                .fold(0.0_f64, |m, v| m.max(*v))
        })
        .collect();
    let decrement = (peaks[0] / peaks[peaks.len() - 1]).ln() / (peaks.len() - 1) as f64;
    let zeta_measured = decrement / (4.0 * std::f64::consts::PI.powi(2) + decrement.powi(2)).sqrt();
    let p_min = ps[from..].iter().fold(f64::INFINITY, |m, v| m.min(*v));
    // The relation: the 3-DOF system of tests/dynamics.rs (the tractor's heave and pitch, the
    // hitch angle; the lifting torque's slope in its gravity terms) with the pistons on the
    // relief valve: no spring (the oil's force is the valve's), the damper (n A)^2 / |Q'|,
    // Q' = -(Q_raise + Q_orifice(p_relief)) / override band (full opening; the orifice's own
    // slope times the small opening left out).
    let eq = *p.last_outputs();
    let (area, _, _) = cylinder_geometry(&cfg);
    let q_orifice =
        hy.lower_flow_at_reference_m3_s * (relief / hy.lower_reference_pressure_pa).sqrt();
    let c = area * area * band / (hy.raise_flow_m3_s + q_orifice);
    let linear = common::linear_modes_on_the_hitch(&cfg, &eq, x_c, Some((0.0, c)));
    let (omega_n, zeta) = linear[0];
    let period_expected = 2.0 * std::f64::consts::PI / (omega_n * (1.0 - zeta * zeta).sqrt());
    eprintln!(
        "swing about {x_c:.3}: period {period_s:.2} s (relation {period_expected:.2} s), damping \
         ratio {zeta_measured:.3} (relation {zeta:.3}), pressure {:.1}-{:.1} bar; the other modes \
         {:.2?} rad/s",
        p_min / 1e5,
        ps[from..].iter().fold(0.0_f64, |m, v| m.max(*v)) / 1e5,
        &linear[1..]
    );
    assert!(
        p_min > relief,
        "the pressure left the override band: {p_min} Pa"
    );
    assert!(
        (period_s / period_expected - 1.0).abs() < 0.03,
        "period {period_s} s against {period_expected} s"
    );
    assert!(
        (zeta_measured / zeta - 1.0).abs() < 0.1,
        "damping ratio {zeta_measured} against {zeta}"
    );
}

mod on_the_oil_any_input {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(24))]
        /// The dynamic plant with the implement on the oil over the undulating field, driven
        /// by any sequence of hitch inputs (commands, valve demands, measured positions,
        /// non-finite ones) and step lengths (zero, short, long): every output finite, the
        /// hitch within its stroke, the pressure not negative, and a repeat bit-identical.
        #[test]
        fn any_inputs_and_steps_give_finite_outputs_and_repeat(
            seq in proptest::collection::vec(
                (
                    prop_oneof![
                        (-0.5f64..1.5).prop_map(HitchInput::Command),
                        (-1.5f64..1.5).prop_map(HitchInput::Valve),
                        (0.0f64..=1.0).prop_map(HitchInput::Measured),
                        Just(HitchInput::Valve(f64::NAN)),
                        Just(HitchInput::Command(f64::INFINITY)),
                    ],
                    prop_oneof![Just(0.01), 0.0f64..0.05, Just(0.0), Just(0.5)],
                    1usize..40,
                ),
                1..6,
            ),
        ) {
            let mut cfg = default_config();
            cfg.actuator.hydraulic.implement_on_oil = true;
            let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
                .join("../../bench-configs/fields/undulating.toml");
            let field = FieldProfile::from_toml_path(&path).expect("field");
            let run = || {
                let mut p = Plant::new(cfg.clone(), field.clone()).expect("plant");
                let omega = 2.0 / p.rolling_radius_m();
                let mut out = Vec::new();
                for &(hitch, dt, n) in &seq {
                    for _ in 0..n {
                        let o = p.step(&PlantInputs { hitch, wheel_angular_speed_rad_s: omega }, dt);
                        prop_assert!(o.draft_n.is_finite() && o.lift_arm_torque_nm.is_finite());
                        prop_assert!((0.0..=1.0).contains(&o.hitch_position_fraction));
                        let pa = o.lift_cylinder_pressure_pa;
                        prop_assert!(pa.is_finite() && pa >= 0.0, "pressure {pa}");
                        prop_assert!(o.pose.coordinates.iter().all(|v| v.is_finite()));
                        out.push((o.hitch_position_fraction.to_bits(), pa.to_bits(), o.draft_n.to_bits()));
                    }
                }
                Ok(out)
            };
            prop_assert_eq!(run()?, run()?);
        }
    }
}
