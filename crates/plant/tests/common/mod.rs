//! Helpers shared by the plant's integration tests (each test binary uses some of them).
#![allow(dead_code)]

use hitchbench_plant::G_MPS2;
use hitchbench_plant::config::{DynamicsModel, PlantConfig};
use hitchbench_plant::field::FieldProfile;
use hitchbench_plant::plant::{HitchInput, Plant, PlantInputs, PlantOutputs};
use nalgebra::{Matrix2, Matrix3, Matrix6};

/// Linear interpolation in the configured full-load table (flat outside).
pub fn table_torque(cfg: &PlantConfig, n_rpm: f64) -> f64 {
    let t = &cfg.driveline.full_load_torque_nm;
    if n_rpm <= t[0][0] {
        return t[0][1];
    }
    for w in t.windows(2) {
        if n_rpm <= w[1][0] {
            return w[0][1] + (w[1][1] - w[0][1]) * (n_rpm - w[0][0]) / (w[1][0] - w[0][0]);
        }
    }
    t[t.len() - 1][1]
}

/// The six bodies as the configuration gives them, tractor first: (mass [kg], CG in the body
/// frame [m], pitch inertia about the CG [kg m^2]); the links as uniform rods (CG at mid
/// length, m l^2 / 12).
pub fn configured_bodies(cfg: &PlantConfig) -> [(f64, [f64; 2], f64); 6] {
    let h = &cfg.hitch;
    let d = &cfg.dynamics;
    let rod = |m: f64, l: f64| (m, [l / 2.0, 0.0], m * l * l / 12.0);
    [
        (
            cfg.tractor.mass_kg,
            cfg.tractor.cg_m,
            d.tractor_pitch_inertia_kg_m2,
        ),
        rod(h.lower_link_mass_kg, h.lower_link_length_m),
        rod(h.top_link_mass_kg, h.top_link_length_m),
        rod(h.lift_arm_mass_kg, h.lift_arm_length_m),
        rod(h.lift_rod_mass_kg, h.lift_rod_length_m),
        (
            cfg.plough.mass_kg,
            cfg.plough.cg_m,
            d.plough_pitch_inertia_kg_m2,
        ),
    ]
}

/// Per body (tractor first) the CG in the tractor's frame (origin at the rear axle centre,
/// tractor axes) and the body's angle relative to the tractor, from the reported pose of the
/// static plant with the hitch measured at `fraction` (the plough raised).
pub fn cgs_in_tractor_frame(cfg: &PlantConfig, fraction: f64) -> [[f64; 3]; 6] {
    let mut st = cfg.clone();
    st.dynamics.model = DynamicsModel::Static;
    let mut p = Plant::new(st.clone(), FieldProfile::uniform(st.soil, 0.0, 1.0e6)).expect("plant");
    let o = p.step(
        &PlantInputs {
            hitch: HitchInput::Measured(fraction),
            wheel_angular_speed_rad_s: 0.0,
        },
        0.01,
    );
    assert!(o.flags.raised && !o.flags.solver_not_converged);
    let q = o.pose.coordinates;
    let (st_, ct) = q[2].sin_cos();
    let mut out = [[0.0; 3]; 6];
    for (b, (_, cg, _)) in configured_bodies(cfg).iter().enumerate() {
        let i = 3 * b;
        let (s, c) = q[i + 2].sin_cos();
        let wx = q[i] + c * cg[0] - s * cg[1] - q[0];
        let wy = q[i + 1] + s * cg[0] + c * cg[1] - q[1];
        out[b] = [ct * wx + st_ * wy, -st_ * wx + ct * wy, q[i + 2] - q[2]];
    }
    out
}

/// The linearised 3-DOF system (heave y, pitch phi of the tractor, lift-arm angle theta
/// relative to it) of the raised plough on the oil column, valve closed, at the equilibrium
/// `eq` with the hitch at `x`, derived by hand as the model documents its equations
/// (crate::dynamics: sum F_y and the moments about the ground point under the rear axle for
/// the whole system; crate::multibody, OilColumn: the linkage's balance along its own motion,
/// the tractor held, with the oil's force): M q'' + C q' + K q = 0. The pistons' spring and
/// damper [N/m, N s/m]: `piston` (None: the oil column's, k = (n A)^2 beta (1 - p / beta) / V
/// and c = 2 zeta sqrt(k J / r^2)). Returns (undamped angular frequency [rad/s], damping
/// ratio) per mode, slowest first.
pub fn linear_modes_on_the_hitch(
    cfg: &PlantConfig,
    eq: &PlantOutputs,
    x: f64,
    piston: Option<(f64, f64)>,
) -> Vec<(f64, f64)> {
    let q = &eq.pose.coordinates;
    let (y_t, phi_t) = (q[1], q[2]);
    let (sp, cp) = phi_t.sin_cos();
    let rot = |v: [f64; 3]| [cp * v[0] - sp * v[1], sp * v[0] + cp * v[1]];
    let bodies = configured_bodies(cfg);
    // CGs in the tractor frame and their first and second derivatives per radian of lift arm.
    let eps = 0.01;
    let (lo, mid, hi) = (
        cgs_in_tractor_frame(cfg, x - eps),
        cgs_in_tractor_frame(cfg, x),
        cgs_in_tractor_frame(cfg, x + eps),
    );
    let h = &cfg.hitch;
    let dtheta = (h.lift_arm_angle_rad(x + eps) - h.lift_arm_angle_rad(x - eps)) / 2.0;
    let mut d1 = [[0.0; 3]; 6];
    let mut d2 = [[0.0; 3]; 6];
    for b in 0..6 {
        for k in 0..3 {
            d1[b][k] = (hi[b][k] - lo[b][k]) / (2.0 * dtheta);
            d2[b][k] = (hi[b][k] - 2.0 * mid[b][k] + lo[b][k]) / (dtheta * dtheta);
        }
    }
    let mut m = Matrix3::<f64>::zeros();
    let mut k = Matrix3::<f64>::zeros();
    let mut c = Matrix3::<f64>::zeros();
    let mut j_lift = 0.0;
    for (b, (mass, _, inertia)) in bodies.iter().enumerate() {
        let [sx, sy] = rot(mid[b]);
        let u = rot(d1[b]);
        let u2 = rot(d2[b]);
        // World CG velocity per (y', phi', theta') and the body's angular velocity.
        let jx = [0.0, -sy, u[0]];
        let jy = [1.0, sx, u[1]];
        let ja = [0.0, 1.0, d1[b][2]];
        for col in 0..3 {
            m[(0, col)] += mass * jy[col];
            m[(1, col)] += sx * mass * jy[col] - (y_t + sy) * mass * jx[col] + inertia * ja[col];
            if b > 0 {
                m[(2, col)] +=
                    mass * (u[0] * jx[col] + u[1] * jy[col]) + inertia * d1[b][2] * ja[col];
            }
        }
        let w = mass * G_MPS2;
        k[(1, 1)] -= w * sy;
        if b > 0 {
            k[(1, 2)] += w * u[0];
            k[(2, 1)] += w * u[0];
            k[(2, 2)] += w * u2[1];
            j_lift += mass * (d1[b][0].powi(2) + d1[b][1].powi(2)) + inertia * d1[b][2].powi(2);
        }
    }
    let (kt, ct) = tyre_matrices(cfg, eq);
    for r in 0..2 {
        for col in 0..2 {
            k[(r, col)] += kt[(r, col)];
            c[(r, col)] += ct[(r, col)];
        }
    }
    // The oil column: k = (n A)^2 beta (1 - p / beta) / V on the piston, r^2 on the arm; its
    // damper c = 2 zeta sqrt(k J / r^2) on the piston.
    let hy = &cfg.actuator.hydraulic;
    let area =
        f64::from(h.lift_cylinder_count) * std::f64::consts::PI * h.lift_cylinder_bore_m.powi(2)
            / 4.0;
    let r = h.lift_cylinder_lever_m;
    let stroke = r
        * (h.lift_arm_angle_lowered_deg - h.lift_arm_angle_raised_deg)
            .to_radians()
            .abs();
    let p = eq.lift_cylinder_pressure_pa;
    let beta = hy.oil_bulk_modulus_pa;
    let k_oil = area * area * beta * (1.0 - p / beta) / (hy.dead_volume_m3 + area * x * stroke);
    let c_oil = 2.0 * hy.oil_column_damping_ratio * (k_oil * j_lift / (r * r)).sqrt();
    let (k_piston, c_piston) = piston.unwrap_or((k_oil, c_oil));
    k[(2, 2)] += k_piston * r * r;
    c[(2, 2)] += c_piston * r * r;
    let mi = m.try_inverse().expect("mass matrix invertible");
    let (mk, mc) = (-mi * k, -mi * c);
    let mut a = Matrix6::<f64>::zeros();
    for r in 0..3 {
        a[(r, 3 + r)] = 1.0;
        for col in 0..3 {
            a[(3 + r, col)] = mk[(r, col)];
            a[(3 + r, 3 + col)] = mc[(r, col)];
        }
    }
    let mut modes: Vec<(f64, f64)> = a
        .complex_eigenvalues()
        .iter()
        .filter(|l| l.im > 0.0)
        .map(|l| (l.norm(), -l.re / l.norm()))
        .collect();
    modes.sort_by(|x, y| x.0.total_cmp(&y.0));
    modes
}

/// The tyres' stiffness and damping in the tractor's heave y and pitch phi (origin at the rear
/// axle centre) at the equilibrium `eq`: vertical springs and dampers at the axle centres,
/// with the change of each tyre force's moment arm with pitch (F sy).
pub fn tyre_matrices(cfg: &PlantConfig, eq: &PlantOutputs) -> (Matrix2<f64>, Matrix2<f64>) {
    let t = &cfg.tractor;
    let d = &cfg.dynamics;
    let (sp, cp) = eq.pose.coordinates[2].sin_cos();
    let mut k = Matrix2::zeros();
    let mut c = Matrix2::zeros();
    for (s, kj, cj, fj) in [
        (
            [t.wheelbase_m, t.front_axle_dy_m],
            t.front_axle.vertical_stiffness_n_per_m,
            d.front_tyre_damping_n_s_per_m,
            eq.axle_loads_n[0],
        ),
        (
            [0.0, 0.0],
            t.rear_axle.vertical_stiffness_n_per_m,
            d.rear_tyre_damping_n_s_per_m,
            eq.axle_loads_n[1],
        ),
    ] {
        let sx = cp * s[0] - sp * s[1];
        let sy = sp * s[0] + cp * s[1];
        k[(0, 0)] += kj;
        k[(0, 1)] += kj * sx;
        k[(1, 0)] += kj * sx;
        // The tyre force's moment arm: k sx^2, and the arm's change with pitch: F sy.
        k[(1, 1)] += kj * sx * sx + fj * sy;
        c[(0, 0)] += cj;
        c[(0, 1)] += cj * sx;
        c[(1, 0)] += cj * sx;
        c[(1, 1)] += cj * sx * sx;
    }
    (k, c)
}
