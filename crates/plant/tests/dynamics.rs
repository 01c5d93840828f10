//! Pitch and bounce (issue 14 item 2): free decay against the linearised 2-DOF system (hitch
//! held) and the 3-DOF system (the implement on the oil column, the hitch angle a degree of
//! freedom), the dynamic model's fixed point against the static solve, bit-identical repeats.
//!
//! The linear model is derived here by hand from the configuration (masses, CG offsets,
//! inertias, tyre stiffness and damping) at the equilibrium pose, with the assumptions the
//! model documents (crate::dynamics): tyre forces vertical at the axle centres, the
//! horizontal reaction at ground level under the rear axle, horizontal accelerations relative
//! to the tractor. Generalised coordinates: heave y and pitch phi of the tractor frame
//! (origin at the rear axle centre), and on the oil the lift arms' angle theta relative to it
//! (the linkage's geometry per radian of theta by finite differences of reported poses).

mod common;

use hitchbench_plant::G_MPS2;
use hitchbench_plant::config::{DynamicsModel, PlantConfig};
use hitchbench_plant::field::FieldProfile;
use hitchbench_plant::plant::{HitchInput, OperatingHitch, Plant, PlantInputs, PlantOutputs};
use nalgebra::{DMatrix, DVector, Matrix2, Matrix4};

const DEFAULT_TOML: &str = include_str!("../../../bench-configs/default.toml");

fn dynamic_config() -> PlantConfig {
    let mut cfg =
        PlantConfig::from_toml_str(DEFAULT_TOML, "default.toml").expect("default config is valid");
    cfg.dynamics.model = DynamicsModel::RigidBody;
    // The run holds the wheel speed here (the paper's mode): these tests are about the
    // linkage and its dynamics; the engine's are engine.rs and vehicle.rs.
    cfg.driveline.drive = hitchbench_plant::driveline::Drive::PrescribedWheelSpeed;
    cfg
}

fn flat_plant(cfg: &PlantConfig) -> Plant {
    let field = FieldProfile::uniform(cfg.soil, 0.0, 1.0e6);
    Plant::new(cfg.clone(), field).expect("plant builds")
}

/// A mode: undamped angular frequency [rad/s] and damping ratio.
#[derive(Debug, Clone, Copy)]
struct Mode {
    omega_rad_s: f64,
    zeta: f64,
}

impl Mode {
    fn hz(&self) -> f64 {
        self.omega_rad_s / (2.0 * std::f64::consts::PI)
    }
}

/// Modes (sorted by frequency) of the complex-conjugate eigenvalue pairs of `a`.
fn modes_of(a: &Matrix4<f64>) -> Vec<Mode> {
    let mut modes: Vec<Mode> = a
        .complex_eigenvalues()
        .iter()
        .filter(|l| l.im > 0.0)
        .map(|l| Mode {
            omega_rad_s: l.norm(),
            zeta: -l.re / l.norm(),
        })
        .collect();
    modes.sort_by(|x, y| x.omega_rad_s.total_cmp(&y.omega_rad_s));
    modes
}

/// The linearised 2-DOF system at the equilibrium `eq` (hitch held, plough raised).
fn linear_modes(cfg: &PlantConfig, eq: &PlantOutputs) -> Vec<Mode> {
    let q = &eq.pose.coordinates;
    let (x_t, y_t) = (q[0], q[1]);
    // Bodies: mass, CG in the body frame, pitch inertia about the CG.
    let bodies = common::configured_bodies(cfg);
    let world = |b: usize, s: [f64; 2]| {
        let (sn, c) = q[3 * b + 2].sin_cos();
        [
            q[3 * b] + c * s[0] - sn * s[1],
            q[3 * b + 1] + sn * s[0] + c * s[1],
        ]
    };
    let mut m = Matrix2::<f64>::zeros();
    let mut k = Matrix2::<f64>::zeros();
    let mut c = Matrix2::<f64>::zeros();
    for (b, (mass, cg, inertia)) in bodies.iter().enumerate() {
        let p = world(b, *cg);
        let (sx, sy) = (p[0] - x_t, p[1] - y_t);
        m[(0, 0)] += mass;
        m[(0, 1)] += mass * sx;
        m[(1, 0)] += mass * sx;
        // Moment about the ground point under the rear axle: the CG's height there is
        // y_t + sy.
        m[(1, 1)] += inertia + mass * (sx * sx + sy * (y_t + sy));
        // The weight's moment arm shortens as the body pitches: -sum m g sy.
        k[(1, 1)] -= mass * G_MPS2 * sy;
    }
    let (kt, ct) = common::tyre_matrices(cfg, eq);
    k += kt;
    c += ct;
    let mi: Matrix2<f64> = m.try_inverse().expect("mass matrix invertible");
    let (mk, mc): (Matrix2<f64>, Matrix2<f64>) = (-mi * k, -mi * c);
    let mut a = Matrix4::zeros();
    a[(0, 2)] = 1.0;
    a[(1, 3)] = 1.0;
    for r in 0..2 {
        for col in 0..2 {
            a[(2 + r, col)] = mk[(r, col)];
            a[(2 + r, 2 + col)] = mc[(r, col)];
        }
    }
    modes_of(&a)
}

/// Modes measured from sampled free responses (two channels): a common fourth-order
/// recurrence ([`measured_modes_of_order`]).
fn measured_modes(channels: &[Vec<f64>], dt_s: f64) -> Vec<Mode> {
    measured_modes_of_order(channels, dt_s, 4)
}

/// Each measured mode against its linearised one: frequency within 2 %, damping ratio within
/// `zeta_tolerance` (relative).
fn assert_modes_match(linear: &[Mode], measured: &[Mode], zeta_tolerance: f64) {
    for (l, m) in linear.iter().zip(measured) {
        println!(
            "mode {:.3} Hz zeta {:.4} (linear) vs {:.3} Hz zeta {:.4} (simulated)",
            l.hz(),
            l.zeta,
            m.hz(),
            m.zeta
        );
        assert!(
            (m.omega_rad_s / l.omega_rad_s - 1.0).abs() < 0.02,
            "{l:?} vs {m:?}"
        );
        assert!(
            (m.zeta / l.zeta - 1.0).abs() < zeta_tolerance,
            "{l:?} vs {m:?}"
        );
    }
}

fn held(position: f64, omega: f64) -> PlantInputs {
    PlantInputs {
        hitch: HitchInput::Measured(position),
        wheel_angular_speed_rad_s: omega,
    }
}

#[test]
fn free_decay_with_the_plough_raised_matches_the_linearised_eigenvalues() {
    let cfg = dynamic_config();
    let mut plant = flat_plant(&cfg);
    let eq = *plant.last_outputs();
    assert!(eq.flags.raised);
    let linear = linear_modes(&cfg, &eq);
    plant.displace(0.004, 0.002).expect("displaced");
    let dt = 0.001;
    let every = 20;
    let (mut heave, mut pitch) = (Vec::new(), Vec::new());
    for k in 0..4000 {
        let o = plant.step(&held(1.0, 0.0), dt);
        assert!(!o.flags.solver_not_converged, "step {k}");
        if (k + 1) % every == 0 {
            heave.push(o.pose.coordinates[1] - eq.pose.coordinates[1]);
            pitch.push(o.pose.coordinates[2] - eq.pose.coordinates[2]);
        }
    }
    let measured = measured_modes(&[heave, pitch], dt * f64::from(every));
    println!("linearised: {linear:?}\nmeasured:   {measured:?}");
    assert_eq!((linear.len(), measured.len()), (2, 2));
    assert_modes_match(&linear, &measured, 0.02);
    for m in &measured {
        // Published range of unsuspended tractor body modes: 1-7 Hz (dynamics.md s.4 [S]).
        // (The damping ratio's 0.05-0.15 there is an estimate [E], not checked: with the
        // per-tyre damping estimate of the same section, 1-5 kN s/m, the default tractor's
        // pitch mode stays below 0.05; the note of issue 14 has the numbers.)
        assert!((1.0..=7.0).contains(&m.hz()), "{} Hz", m.hz());
        assert!(m.zeta > 0.0, "zeta {}", m.zeta);
    }
}

#[test]
fn the_dynamic_model_at_rest_in_work_is_the_static_solve() {
    let cfg = dynamic_config();
    let mut plant = flat_plant(&cfg);
    let speed_mps = 2.0;
    let omega = speed_mps / 0.93 / plant.rolling_radius_m();
    let target = 0.25;
    let mut o = *plant.last_outputs();
    // Lower slowly into work, then let the motion die out.
    for k in 0..4000 {
        let p = (1.0 - k as f64 / 500.0).max(target);
        o = plant.step(&held(p, omega), 0.01);
        assert!(!o.flags.solver_not_converged, "step {k}");
    }
    assert!(o.mean_depth_m > 0.1, "in work: {} m", o.mean_depth_m);
    assert!(
        o.tractor_pitch_rate_rad_s.abs() < 1e-6,
        "{}",
        o.tractor_pitch_rate_rad_s
    );
    let mut st = cfg.clone();
    st.dynamics.model = DynamicsModel::Static;
    let op = Plant::operating_point(
        st,
        OperatingHitch::Position(target),
        o.ground_speed_mps,
        None,
    )
    .expect("operating point");
    let rel = |a: f64, b: f64| (a - b).abs() / b.abs().max(1.0);
    println!(
        "dynamic at rest: draft {:.1} N depth {:.5} m loads {:.1} {:.1}; static: {:.1} N {:.5} m {:.1} {:.1}",
        o.draft_n,
        o.mean_depth_m,
        o.axle_loads_n[0],
        o.axle_loads_n[1],
        op.draft_n,
        op.mean_depth_m,
        op.axle_loads_n[0],
        op.axle_loads_n[1]
    );
    assert!(rel(o.draft_n, op.draft_n) < 1e-4, "draft");
    assert!(
        rel(o.implement_draught_n, op.implement_draught_n) < 1e-4,
        "draught"
    );
    assert!((o.mean_depth_m - op.mean_depth_m).abs() < 1e-6, "depth");
    for j in 0..2 {
        assert!(
            rel(o.axle_loads_n[j], op.axle_loads_n[j]) < 1e-4,
            "axle {j}"
        );
    }
    assert!(
        (o.pose.coordinates[2] - op.pose.coordinates[2]).abs() < 1e-7,
        "pitch"
    );
}

#[test]
fn the_load_pins_carry_the_bounce_and_repeats_are_bit_identical() {
    // Bouncing after a drop with the plough raised: the pins' draft signal oscillates with
    // the body (its static value is constant), the implement's inertia in the pin forces.
    let cfg = dynamic_config();
    let run = || {
        let mut plant = flat_plant(&cfg);
        plant.displace(0.01, 0.0).expect("displaced");
        (0..600)
            .map(|_| plant.step(&held(1.0, 0.0), 0.005))
            .collect::<Vec<_>>()
    };
    let a = run();
    let b = run();
    assert_eq!(a, b, "two runs differ");
    let drafts: Vec<f64> = a.iter().map(|o| o.lower_link_vertical_n).collect();
    let (lo, hi) = drafts
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), v| {
            (l.min(*v), h.max(*v))
        });
    let mut st = cfg.clone();
    st.dynamics.model = DynamicsModel::Static;
    let statics = flat_plant(&st).last_outputs().lower_link_vertical_n;
    println!("lower-link vertical force {lo:.0} .. {hi:.0} N, static {statics:.0} N");
    // The plough's weight on the pins swings with its vertical acceleration: at the drop's
    // first bounce (10 mm at ~2 Hz: ~1.5 m/s^2) by several per cent of the static value.
    assert!(hi - lo > 0.03 * statics.abs(), "{lo} .. {hi}");
    let cab: f64 = a
        .iter()
        .map(|o| o.cab_vertical_acceleration_mps2.abs())
        .fold(0.0, f64::max);
    assert!(cab > 0.5, "cab acceleration {cab}");
}

#[test]
fn the_rough_track_has_the_iso_8608_class_c_height_rms() {
    // ISO 8608 class C: Gd(n) = 256e-6 m^3 (n / 0.1)^-2; the height variance over the band
    // [n_lo, n_hi] is the integral Gd(n0) n0^2 (1/n_lo - 1/n_hi).
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../bench-configs/fields/rough-track.toml");
    let field = FieldProfile::from_toml_path(&path).expect("rough track");
    let (n_lo, n_hi): (f64, f64) = (0.041_41, 0.845_2);
    let iso_rms = (256e-6 * 0.01 * (1.0 / n_lo - 1.0 / n_hi)).sqrt();
    let dx = 0.01;
    let n = (field.length_m() / dx) as usize;
    let heights: Vec<f64> = (0..n)
        .map(|k| field.sample(k as f64 * dx).surface_height_m)
        .collect();
    let mean = heights.iter().sum::<f64>() / n as f64;
    let rms = (heights.iter().map(|h| (h - mean).powi(2)).sum::<f64>() / n as f64).sqrt();
    println!(
        "rough track height RMS {:.2} mm, ISO 8608 class C band {:.2} mm",
        rms * 1e3,
        iso_rms * 1e3
    );
    assert!((rms / iso_rms - 1.0).abs() < 0.03, "{rms} vs {iso_rms}");
}

/// Ploughing at 22 cm and 5.5 km/h on a flat uniform field, hitch held, tractor pitched by
/// 3 mrad and let go: the free response in work (pose, heel forces, depths per step).
fn in_work_decay(tau_s: f64, steps: usize) -> (PlantConfig, Vec<PlantOutputs>) {
    let mut cfg = dynamic_config();
    cfg.dynamics.soil_contact_damping_time_s = tau_s;
    let mut plant = flat_plant(&cfg);
    let op = plant
        .steady_state(OperatingHitch::MeanDepth(0.22), 5.5 / 3.6)
        .expect("operating point");
    let inputs = held(
        op.hitch_position_fraction,
        op.wheel_speed_mps / plant.rolling_radius_m(),
    );
    for _ in 0..300 {
        plant.step(&inputs, 0.01);
    }
    plant.displace(0.0, 0.003).expect("displaced");
    let out = (0..steps).map(|_| plant.step(&inputs, 0.01)).collect();
    (cfg, out)
}

#[test]
fn in_work_each_heel_is_a_spring_damper_on_the_furrow_floor() {
    // The heel's force from the reported pose alone: on a flat field the floor a share cuts
    // lies at -depth, so the heel's penetration is pen = -depth_i - y_heel,i; its rate the
    // two-step BDF of the reported penetrations at the constant step, and the force
    // k pen + tau k pen' (the configured stiffness and retardation time).
    let tau = 0.02;
    let (cfg, out) = in_work_decay(tau, 300);
    let k = cfg.plough.heel_stiffness_n_per_m;
    let n = out[0].body_count;
    let pen = |o: &PlantOutputs, i: usize| -o.depths_m[i] - o.contacts.heel_points_m[i][1];
    let h = 0.01;
    let (mut checked, mut worst, mut damping_share) = (0, 0.0_f64, 0.0_f64);
    for s in 2..out.len() {
        for i in 0..n {
            let p = pen(&out[s], i);
            let rate = (3.0 * p - 4.0 * pen(&out[s - 1], i) + pen(&out[s - 2], i)) / (2.0 * h);
            let expect = k * p + tau * k * rate;
            if p < 0.002 || expect < 200.0 {
                continue; // damping fade-in and the smooth lift-off band (module docs)
            }
            let got = out[s].contacts.heel_normal_n[i];
            worst = worst.max((got - expect).abs() / expect);
            damping_share = damping_share.max((tau * k * rate).abs() / expect);
            checked += 1;
        }
    }
    println!(
        "{checked} heel forces checked, worst relative error {worst:.2e}, damping up to {:.1} % of the force",
        100.0 * damping_share
    );
    assert!(checked > 100 * n, "{checked}");
    assert!(worst < 1e-6, "{worst}");
    // The check sees the damper, not only the spring.
    assert!(damping_share > 0.01, "{damping_share}");
}

#[test]
fn the_soil_contacts_damp_the_pitch_mode_in_work() {
    // Prony modes of the in-work free response (pitch and heave) without and with the
    // contacts' damping: the lowest (pitch) mode's damping ratio rises with it, the tractor
    // still pitching at a frequency in the published 1-7 Hz body-mode range.
    let modes = |tau: f64| {
        // 10 s of response; the equilibrium from its last 2 s, the fit over the first 6 s.
        let (_, out) = in_work_decay(tau, 1000);
        let last = |c: usize| {
            out[800..]
                .iter()
                .map(|o| o.pose.coordinates[c])
                .sum::<f64>()
                / 200.0
        };
        let (y0, p0) = (last(1), last(2));
        let heave: Vec<f64> = out[..600]
            .iter()
            .map(|o| o.pose.coordinates[1] - y0)
            .collect();
        let pitch: Vec<f64> = out[..600]
            .iter()
            .map(|o| o.pose.coordinates[2] - p0)
            .collect();
        measured_modes(&[pitch, heave], 0.01)
    };
    let undamped = modes(0.0);
    let damped = modes(0.01);
    println!("in work, contacts undamped: {undamped:?}\n          tau 0.01 s:        {damped:?}");
    let (a, b) = (undamped[0], damped[0]);
    assert!((1.0..=7.0).contains(&a.hz()) && (1.0..=7.0).contains(&b.hz()));
    assert!(b.zeta > 2.0 * a.zeta, "{a:?} -> {b:?}");
}

#[test]
fn a_plough_in_work_lowers_the_ride_vibration_at_ploughing_speed() {
    // Crolla (JAER 21:247-261, 1976; dynamics.md s.4): a plough in work damps ride vibration,
    // by up to 50 % on heavy land and 30 % on light land. The rough track (ISO 8608 class C)
    // at 5.5 km/h, hitch held raised and held in work at 22 cm: the cab's vertical
    // acceleration RMS over 40 s of travel.
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../bench-configs/fields/rough-track.toml");
    let cfg = dynamic_config();
    let ride = |work: bool| {
        let field = FieldProfile::from_toml_path(&path).expect("rough track");
        let mut plant = Plant::new(cfg.clone(), field).expect("plant");
        let op = plant
            .steady_state(OperatingHitch::MeanDepth(0.22), 5.5 / 3.6)
            .expect("operating point");
        let position = if work {
            op.hitch_position_fraction
        } else {
            1.0
        };
        let inputs = held(position, op.wheel_speed_mps / plant.rolling_radius_m());
        let (mut sum, mut n, mut depth) = (0.0, 0, 0.0);
        for k in 0..5000 {
            let o = plant.step(&inputs, 0.01);
            assert!(!o.flags.solver_not_converged, "step {k}");
            if k >= 1000 {
                sum += o.cab_vertical_acceleration_mps2.powi(2);
                depth += o.mean_depth_m;
                n += 1;
            }
        }
        ((sum / f64::from(n)).sqrt(), depth / f64::from(n))
    };
    let (raised, _) = ride(false);
    let (work, depth) = ride(true);
    let reduction = 1.0 - work / raised;
    println!(
        "cab acceleration RMS raised {raised:.3} m/s^2, in work at {depth:.3} m {work:.3} m/s^2: -{:.0} % (Crolla: 30-50 %)",
        100.0 * reduction
    );
    assert!(depth > 0.2, "in work: {depth} m");
    // The direction Crolla found, by at least half his light-land figure; not more than all.
    assert!(reduction > 0.15 && reduction < 0.9, "{reduction}");
}

/// Modes from sampled free responses (any number of channels, equal spacing `dt_s`): a
/// common linear recurrence of order `order` fitted by least squares (Prony), its roots r
/// give the continuous eigenvalues ln(r) / dt.
fn measured_modes_of_order(channels: &[Vec<f64>], dt_s: f64, order: usize) -> Vec<Mode> {
    let n = channels[0].len();
    let rows = channels.len() * (n - order);
    let mut a = DMatrix::zeros(rows, order);
    let mut b = DVector::zeros(rows);
    let mut r = 0;
    for x in channels {
        let scale = x.iter().fold(0.0_f64, |m, v| m.max(v.abs()));
        for i in order..n {
            for j in 0..order {
                a[(r, j)] = x[i - 1 - j] / scale;
            }
            b[r] = x[i] / scale;
            r += 1;
        }
    }
    let coef = a.svd(true, true).solve(&b, 1e-14).expect("least squares");
    let mut comp = DMatrix::zeros(order, order);
    for j in 0..order {
        comp[(0, j)] = coef[j];
    }
    for i in 1..order {
        comp[(i, i - 1)] = 1.0;
    }
    let mut modes: Vec<Mode> = comp
        .complex_eigenvalues()
        .iter()
        .filter(|z| z.im > 0.0)
        .map(|z| {
            let s = z.ln() / dt_s;
            Mode {
                omega_rad_s: s.norm(),
                zeta: -s.re / s.norm(),
            }
        })
        .collect();
    modes.sort_by(|x, y| x.omega_rad_s.total_cmp(&y.omega_rad_s));
    modes
}

#[test]
fn free_decay_with_the_implement_on_the_oil_matches_the_linearised_3_dof_eigenvalues() {
    // The implement on the oil column in the dynamic plant: the hitch angle is a degree of
    // freedom balanced by the oil, so the tractor's pitch and bounce load the oil and the
    // oil's spring lets the implement move against the tractor. The free decay after a drop,
    // valve closed, against the eigenvalues of the 3-DOF system derived above.
    let mut cfg = dynamic_config();
    cfg.actuator.hydraulic.implement_on_oil = true;
    let mut plant = flat_plant(&cfg);
    let x = 0.7;
    let input = |hitch| PlantInputs {
        hitch,
        wheel_angular_speed_rad_s: 0.0,
    };
    for _ in 0..300 {
        plant.step(&input(HitchInput::Command(x)), 0.01);
    }
    // Valve closed until the motion has died out.
    let mut eq = *plant.last_outputs();
    for _ in 0..12_000 {
        eq = plant.step(&input(HitchInput::Valve(0.0)), 0.01);
        assert!(!eq.flags.solver_not_converged);
    }
    assert!(eq.flags.raised);
    assert!(
        eq.tractor_pitch_rate_rad_s.abs() < 1e-7,
        "not at rest: {}",
        eq.tractor_pitch_rate_rad_s
    );
    let x_eq = eq.hitch_position_fraction;
    let linear: Vec<Mode> = common::linear_modes_on_the_hitch(&cfg, &eq, x_eq, None)
        .into_iter()
        .map(|(omega_rad_s, zeta)| Mode { omega_rad_s, zeta })
        .collect();
    plant.displace(0.004, 0.002).expect("displaced");
    let dt = 0.001;
    let every = 5;
    let arm = |o: &PlantOutputs| o.pose.coordinates[11] - o.pose.coordinates[2];
    let (mut heave, mut pitch, mut hitch) = (Vec::new(), Vec::new(), Vec::new());
    for k in 0..8000 {
        let o = plant.step(&input(HitchInput::Valve(0.0)), dt);
        assert!(!o.flags.solver_not_converged, "step {k}");
        if (k + 1) % every == 0 {
            heave.push(o.pose.coordinates[1] - eq.pose.coordinates[1]);
            pitch.push(o.pose.coordinates[2] - eq.pose.coordinates[2]);
            hitch.push(arm(&o) - arm(&eq));
        }
    }
    // The three modes are far apart in decay: the fastest (the implement on the oil, ~9 Hz,
    // damping ~0.3) has died out within half a second, the others ring for many seconds. So
    // the fastest is fitted over the first second with all three (order 6), the other two
    // from 1.5 s on without it (order 4).
    let per_s = (1.0 / (dt * every as f64)).round() as usize;
    let window = |from: usize, to: usize| -> Vec<Vec<f64>> {
        [&heave, &pitch, &hitch]
            .iter()
            .map(|c| c[from..to.min(c.len())].to_vec())
            .collect()
    };
    let fast = measured_modes_of_order(&window(0, per_s), dt * every as f64, 6);
    let slow = measured_modes_of_order(&window(3 * per_s / 2, heave.len()), dt * every as f64, 4);
    let mut measured = slow.clone();
    measured.extend(fast.last().copied());
    println!("at {x_eq:.4}: linearised {linear:?}\nmeasured   {measured:?} (fast fit {fast:?})");
    assert_eq!((linear.len(), measured.len()), (3, 3));
    // The slowest mode's damping comes from a fit over six cycles: 3 %.
    assert_modes_match(&linear, &measured, 0.03);
    // The two body modes in the published range of unsuspended tractors (dynamics.md s.4).
    for m in &measured[..2] {
        assert!((1.0..=7.0).contains(&m.hz()), "{} Hz", m.hz());
    }
}
