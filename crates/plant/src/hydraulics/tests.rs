//! The lift against its own relations computed here: swept volume over flow, the orifice's
//! square root, the dead time, the relief pressure and the oil's compression.

use super::*;

const H: f64 = 0.001;

fn cylinders() -> LiftCylinders {
    // 2 x 105 mm at 0.40 m over 26 deg: the default hitch.
    LiftCylinders::new(2, 0.105, 0.40, 26f64.to_radians(), 200.0e5)
}

fn params() -> HydraulicLiftParams {
    HydraulicLiftParams::default()
}

/// Lifting torque that needs the cylinder pressure `p_pa`.
fn torque_for(c: &LiftCylinders, p_pa: f64) -> f64 {
    p_pa * c.area_m2 * c.lever_m
}

/// Time [s] from `from` to `to` (stroke fractions) under a constant demand and load.
fn travel_time(
    lift: &mut HydraulicLift,
    demand: LiftDemand,
    torque: f64,
    from: f64,
    to: f64,
) -> f64 {
    let mut t = 0.0;
    let mut t_from = None;
    for _ in 0..200_000 {
        let x = lift.step(demand, H, torque);
        t += H;
        let passed = |a: f64| if to > from { x >= a } else { x <= a };
        if t_from.is_none() && passed(from) {
            t_from = Some(t);
        }
        if passed(to) {
            return t - t_from.expect("passed from first");
        }
    }
    panic!("never reached {to}");
}

#[test]
fn swept_volume_and_stroke_follow_the_cylinder_geometry() {
    let c = cylinders();
    let area = 2.0 * std::f64::consts::PI * 0.105 * 0.105 / 4.0;
    assert!((c.area_m2 - area).abs() < 1e-15);
    assert!((c.stroke_m - 0.40 * 26f64.to_radians()).abs() < 1e-15);
    // p = T / (n A r); no pull for a negative torque.
    assert!((c.load_pressure_pa(10_000.0) - 10_000.0 / (area * 0.40)).abs() < 1e-6);
    assert_eq!(c.load_pressure_pa(-5_000.0), 0.0);
    assert_eq!(c.load_pressure_pa(f64::NAN), 0.0);
}

#[test]
fn raising_at_full_opening_takes_the_swept_volume_over_the_pump_flow() {
    let c = cylinders();
    let p = params();
    for load_bar in [20.0, 80.0, 150.0] {
        let torque = torque_for(&c, load_bar * 1e5);
        let mut lift = HydraulicLift::new(p, c, 0.0);
        lift.set_measured(0.0, torque);
        let t = travel_time(&mut lift, LiftDemand::Valve(1.0), torque, 0.1, 0.9);
        let expected = 0.8 * c.stroke_volume_m3() / p.raise_flow_m3_s;
        assert!(
            (t - expected).abs() <= 2.0 * H,
            "{load_bar} bar: 10-90 % in {t} s, swept volume / flow {expected} s"
        );
    }
}

#[test]
fn lowering_follows_the_orifice_square_root_and_is_faster_under_more_load() {
    let c = cylinders();
    let p = params();
    let mut last = f64::INFINITY;
    for load_bar in [10.0, 40.0, 160.0] {
        let torque = torque_for(&c, load_bar * 1e5);
        let mut lift = HydraulicLift::new(p, c, 1.0);
        lift.set_measured(1.0, torque);
        let t = travel_time(&mut lift, LiftDemand::Valve(-1.0), torque, 0.9, 0.1);
        let q = p.lower_flow_at_reference_m3_s
            * (load_bar * 1e5 / p.lower_reference_pressure_pa).sqrt();
        let expected = 0.8 * c.stroke_volume_m3() / q;
        assert!(
            (t / expected - 1.0).abs() < 2e-3,
            "{load_bar} bar: 90-10 % in {t} s, orifice gives {expected} s"
        );
        assert!(t < last, "lowering did not get faster with load");
        last = t;
    }
    // Four times the load, half the time (sqrt).
    let t_at = |bar: f64| {
        let torque = torque_for(&c, bar * 1e5);
        let mut lift = HydraulicLift::new(p, c, 1.0);
        lift.set_measured(1.0, torque);
        travel_time(&mut lift, LiftDemand::Valve(-1.0), torque, 0.9, 0.1)
    };
    let ratio = t_at(20.0) / t_at(80.0);
    assert!((ratio - 2.0).abs() < 0.01, "{ratio}");
    // No load: the lift does not lower.
    let mut lift = HydraulicLift::new(p, c, 0.6);
    for _ in 0..2000 {
        lift.step(LiftDemand::Valve(-1.0), H, 0.0);
    }
    assert!((lift.state().position_fraction - 0.6).abs() < 1e-12);
}

#[test]
fn a_step_command_waits_the_dead_time_before_the_spool_moves() {
    let c = cylinders();
    let p = params();
    let torque = torque_for(&c, 50e5);
    let mut lift = HydraulicLift::new(p, c, 0.3);
    lift.set_measured(0.3, torque);
    let x0 = lift.state().position_fraction;
    let mut t = 0.0;
    let mut first_move = None;
    for _ in 0..200 {
        let x = lift.step(LiftDemand::Position(0.8), H, torque);
        t += H;
        if first_move.is_none() && x != x0 {
            first_move = Some(t);
        }
    }
    let first_move = first_move.expect("moved");
    assert!(
        first_move > p.valve_dead_time_s && first_move <= p.valve_dead_time_s + 2.0 * H,
        "first motion at {first_move} s, dead time {} s",
        p.valve_dead_time_s
    );
}

#[test]
fn the_servo_settles_inside_its_dead_band_and_holds() {
    let c = cylinders();
    let p = params();
    let torque = torque_for(&c, 60e5);
    let mut lift = HydraulicLift::new(p, c, 0.2);
    lift.set_measured(0.2, torque);
    for _ in 0..5000 {
        lift.step(LiftDemand::Position(0.63), H, torque);
    }
    let x = lift.state().position_fraction;
    assert!((x - 0.63).abs() <= p.servo_deadband_fraction + 1e-3, "{x}");
    let spool = lift.state().spool;
    assert!(spool.abs() < 1e-6, "spool {spool}");
    assert_eq!(lift.step(LiftDemand::Position(0.63), H, torque), x);
}

#[test]
fn the_relief_pressure_limits_the_load_and_a_load_above_it_drops_the_hitch() {
    let c = cylinders();
    let p = params();
    // At relief: the pump cannot raise it.
    let at_relief = torque_for(&c, c.relief_pressure_pa);
    let mut lift = HydraulicLift::new(p, c, 0.5);
    lift.set_measured(0.5, at_relief);
    let x0 = lift.state().position_fraction;
    for _ in 0..1000 {
        lift.step(LiftDemand::Valve(1.0), H, at_relief);
        assert!(lift.state().cylinder_pressure_pa <= c.relief_pressure_pa);
    }
    assert!(lift.state().relief_open);
    assert!(lift.state().position_fraction <= x0 + 1e-12);
    // Above it: the relief valve passes oil, the hitch drops even with the valve closed.
    let above = torque_for(&c, 1.2 * c.relief_pressure_pa);
    for _ in 0..100 {
        lift.step(LiftDemand::Valve(0.0), H, above);
        assert!(lift.state().cylinder_pressure_pa <= c.relief_pressure_pa);
    }
    assert!(lift.state().position_fraction < x0 - 0.01);
}

#[test]
fn the_oil_column_droops_under_load_by_its_compression() {
    let c = cylinders();
    let p = params();
    let mut lift = HydraulicLift::new(p, c, 0.5);
    // Valve closed, load from 0 to 150 bar: the oil volume stays, the chamber shrinks by
    // V0 p / beta.
    let v0 = p.dead_volume_m3 + 0.5 * c.stroke_volume_m3();
    let x = lift.step(LiftDemand::Valve(0.0), H, torque_for(&c, 150e5));
    let droop = v0 * 150e5 / p.oil_bulk_modulus_pa / c.stroke_volume_m3();
    assert!(
        (0.5 - x - droop).abs() < 1e-12,
        "droop {} against {droop}",
        0.5 - x
    );
    // Unloaded, it springs back.
    let back = lift.step(LiftDemand::Valve(0.0), H, 0.0);
    assert!((back - 0.5).abs() < 1e-12);
}

#[test]
fn any_step_length_bit_identical_repeats_and_no_nan() {
    let c = cylinders();
    let p = params();
    let torque = torque_for(&c, 90e5);
    let run = |dt: f64, n: usize| {
        let mut lift = HydraulicLift::new(p, c, 0.1);
        let mut out = Vec::new();
        for k in 0..n {
            let cmd = if k * 10 < n * 3 { 0.9 } else { 0.2 };
            out.push(lift.step(LiftDemand::Position(cmd), dt, torque));
        }
        out
    };
    let a = run(0.01, 400);
    assert_eq!(a, run(0.01, 400));
    // One 10 ms step or ten 1 ms steps: the same substeps, the same end within round-off.
    let coarse = run(0.01, 100);
    let fine = run(0.001, 1000);
    assert!(
        (coarse[99] - fine[999]).abs() < 1e-9,
        "{} {}",
        coarse[99],
        fine[999]
    );
    let mut lift = HydraulicLift::new(p, c, 0.4);
    for dt in [0.0, -1.0, f64::NAN, f64::INFINITY, 1e-9, 5.0, 1e4] {
        for d in [
            LiftDemand::Position(f64::NAN),
            LiftDemand::Valve(f64::INFINITY),
            LiftDemand::Position(0.7),
        ] {
            let x = lift.step(d, dt, torque);
            assert!((0.0..=1.0).contains(&x), "{x} at dt {dt}");
            let s = lift.state();
            assert!(
                s.cylinder_pressure_pa.is_finite()
                    && s.spool.is_finite()
                    && s.flow_m3_s.is_finite()
            );
        }
    }
}

mod on_the_oil {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        /// Whatever the demands, steps, inertias and solved piston extensions (non-finite
        /// ones and ones beyond the stroke included), a step on the oil gives a pressure that
        /// is finite and not negative and solves the step's oil balance (or the oil
        /// cavitates), a force on the pistons that is finite for a finite extension, a
        /// position within the stroke, and a repeat of the same sequence is bit-identical.
        #[test]
        fn any_sequence_stays_within_the_stroke_and_repeats(
            start in 0.0f64..=1.0,
            seq in proptest::collection::vec(
                (
                    prop_oneof![
                        (-1.5f64..1.5).prop_map(LiftDemand::Valve),
                        (-0.5f64..1.5).prop_map(LiftDemand::Position),
                        Just(LiftDemand::Valve(f64::NAN)),
                    ],
                    prop_oneof![0.0f64..0.05, Just(0.0), Just(1.0), Just(f64::INFINITY)],
                    prop_oneof![0.0f64..2.0e4, Just(0.0), Just(f64::NAN), Just(-1.0)],
                    prop_oneof![-0.05f64..0.25, Just(f64::NAN), Just(f64::INFINITY)],
                ),
                1..40,
            ),
        ) {
            let c = cylinders();
            let beta = params().oil_bulk_modulus_pa;
            let run = || {
                let mut lift = HydraulicLift::new(params(), c, start);
                let mut out = Vec::new();
                for &(demand, dt, inertia, piston) in &seq {
                    let Some(step) = lift.begin_on_oil(demand, dt, inertia) else {
                        prop_assert!(!(dt > 0.0 && dt.is_finite() && inertia > 0.0));
                        continue;
                    };
                    let o = step.pressure(piston);
                    let p = o.pressure_pa;
                    prop_assert!(p.is_finite() && p >= 0.0, "pressure {p}");
                    if piston.is_finite() {
                        let chamber = step.params.dead_volume_m3 + step.cylinders.area_m2 * piston;
                        let v = step.oil_volume_after(o.flow_m3_s);
                        let balance = beta * (1.0 - chamber / v);
                        if p > 0.0 {
                            prop_assert!(
                                (p - balance).abs() <= 1e-6 * beta,
                                "p {p} against {balance}"
                            );
                        } else {
                            prop_assert!(balance <= 1e-6 * beta, "cavitating at {balance}");
                        }
                        let (f, df, _) = step.piston_force(piston, 0.0);
                        prop_assert!(f.is_finite() && df.is_finite());
                    }
                    let x = lift.end_on_oil(&step, piston);
                    prop_assert!((0.0..=1.0).contains(&x), "position {x}");
                    out.push((x.to_bits(), lift.state().cylinder_pressure_pa.to_bits()));
                }
                Ok(out)
            };
            prop_assert_eq!(run()?, run()?);
        }
    }
}
