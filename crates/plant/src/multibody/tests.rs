//! The hitch's balance on the oil (row 14 with an [`OilColumn`]): its analytic Jacobian row
//! against central differences of the residual.

use super::*;
use crate::dynamics::History;
use crate::hydraulics::{HydraulicLift, LiftCylinders, LiftDemand};

fn default_config() -> PlantConfig {
    PlantConfig::from_toml_str(
        include_str!("../../../../bench-configs/default.toml"),
        "default.toml",
    )
    .expect("default config")
}

/// A pose in work away from any equilibrium, with moving history, share forces with their
/// linear response, heels on the floor and the lift's oil taking a lowering flow.
fn in_work(cfg: &PlantConfig) -> (Multibody, Coords, Loads) {
    let mb = Multibody::new(cfg);
    let h = &cfg.hitch;
    let cylinders = LiftCylinders::new(
        h.lift_cylinder_count,
        h.lift_cylinder_bore_m,
        h.lift_cylinder_lever_m,
        (h.lift_arm_angle_lowered_deg - h.lift_arm_angle_raised_deg).to_radians(),
        h.relief_pressure_pa,
    );
    let mut lift = HydraulicLift::new(cfg.actuator.hydraulic, cylinders, 0.45);
    lift.set_measured(0.45, 6.0e4);
    for _ in 0..10 {
        lift.step(LiftDemand::Valve(-0.4), 0.01, 6.0e4);
    }
    // The pose where the lift's oil has put the hitch, less a little: the oil compressed.
    let x = lift.state().position_fraction - 1e-4;
    let theta = cfg.hitch.lift_arm_angle_rad(x);
    let q0 = mb.assemble(3.0, theta).expect("assembles");
    let mut q = q0;
    for (i, v) in q.iter_mut().enumerate() {
        // Off the assembly by micrometres (the residual is not zero; its slope is the test).
        *v += 1e-6 * ((i * 7 % 5) as f64 - 2.0);
    }
    let mut loads = Loads::unloaded(3.0, theta);
    let kin = mb.kinematics(&q);
    for i in 0..mb.body_count() {
        loads.plough_h_n[i] = 6.0e3 + 500.0 * i as f64;
        loads.plough_v_n[i] = 1.5e3;
        loads.plough_response[i] = PloughResponse {
            dh_dd_n_per_m: 4.0e4,
            dv_dd_n_per_m: 1.0e4,
            tip_ref_m: [kin.tips[i].x, kin.tips[i].y + 0.002],
            tip_surface_slope: 0.01,
            dh_dv_n_s_per_m: 800.0,
            dv_dv_n_s_per_m: 100.0,
        };
        loads.surfaces.tip_surface_m[i] = kin.tips[i].y + 0.2;
        loads.surfaces.heel_surface_m[i] = kin.heels[i].y + 0.2 + 0.003;
        loads.surfaces.friction_tan[i] = 0.5;
    }
    loads.speed_per_pull_mps_per_n = 1e-6;
    let mut history = History::at_rest(mb.tracked(&q0, &loads));
    let mut moved = q0;
    moved[1] -= 0.002;
    moved[2] += 0.001;
    moved[3 * LIFT_ARM + 2] += 0.003;
    let t = history.terms(0.01);
    history.advance(&t, 0.01, mb.tracked(&moved, &loads));
    loads.dynamics = Some(history.terms(0.01));
    let inertia = mb.lift_inertia_kg_m2(&q).expect("inertia");
    let step = lift
        .begin_on_oil(LiftDemand::Valve(-0.4), 0.01, inertia)
        .expect("a step on the oil");
    let (theta_retracted_rad, piston_per_rad_m) = h.piston_geometry();
    loads.oil = Some(OilColumn {
        step,
        theta_retracted_rad,
        piston_per_rad_m,
    });
    (mb, q, loads)
}

#[test]
fn the_hitch_row_on_the_oil_has_its_analytic_slope() {
    // With the linkage's mode held the row's gradient is exact (against central
    // differences); the Jacobian leaves out the mode's own change, (du/dq)^T g, which is a
    // small part of the row's slope (so chord steps contract fast).
    let cfg = default_config();
    let (mb, q, loads) = in_work(&cfg);
    let oil = loads.oil.expect("oil");
    assert!(oil.step.pressure(oil.piston_m(&q)).pressure_pa > 1e5);
    let mode = mb.lift_mode(&q).expect("mode");
    let (_, grad) = mb.hitch_balance_with_mode_nm(&q, &loads, &oil, &mode);
    let jac = mb.jacobian(&q, &loads);
    let unscale = mb.w_ref_n * mb.l_ref_m;
    let scale = grad.iter().fold(0.0_f64, |m, g| m.max(g.abs()));
    assert!(scale > 0.0);
    let mut dropped = 0.0_f64;
    for c in 0..NQ {
        let d = 1e-7;
        let (mut hi, mut lo) = (q, q);
        hi[c] += d;
        lo[c] -= d;
        let held = |x: &Coords| mb.hitch_balance_with_mode_nm(x, &loads, &oil, &mode).0;
        let fd = (held(&hi) - held(&lo)) / (2.0 * d);
        assert!(
            (fd - grad[c]).abs() <= 1e-6 * scale,
            "column {c}: analytic {} against differences {fd}",
            grad[c]
        );
        assert!((jac[(14, c)] * unscale - grad[c]).abs() <= 1e-9 * scale);
        let full = (mb.residual(&hi, &loads)[14] - mb.residual(&lo, &loads)[14]) / (2.0 * d);
        dropped = dropped.max((full * unscale - grad[c]).abs() / scale);
    }
    eprintln!("the mode's own change: {dropped:.2e} of the row's largest slope");
    assert!(dropped < 0.01, "{dropped}");
}
