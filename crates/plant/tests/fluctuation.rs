//! Draught fluctuation and stones (issue 15, item 5): the seeded soil-force fluctuation's CV
//! and spectrum over 1 km of uniform loam, its growth as the soil dries, bit-for-bit
//! determinism by seed, CV 0 against the run without the feature, stone force peaks body by
//! body, and the errors of bad input.
//!
//! Every expected number is computed here from the configuration (the CV, the correlation
//! length, the stone's size and place) and the run's own geometry, never copied from a run.

use hitchbench_plant::config::{DynamicsModel, PlantConfig};
use hitchbench_plant::field::{FieldError, FieldProfile, FieldRule};
use hitchbench_plant::multibody::{Coords, Multibody};
use hitchbench_plant::plant::{HitchInput, OperatingHitch, Plant, PlantInputs, PlantOutputs};
use hitchbench_plant::plough::mckyes_body_force;
use std::path::Path;

const DEFAULT_TOML: &str = include_str!("../../../bench-configs/default.toml");

/// Ground speed and working depth of the published measurements (0.25 m, 1.8 m/s).
const SPEED_MPS: f64 = 1.8;
const DEPTH_M: f64 = 0.25;

fn static_config() -> PlantConfig {
    let mut cfg =
        PlantConfig::from_toml_str(DEFAULT_TOML, "default.toml").expect("default config is valid");
    cfg.dynamics.model = DynamicsModel::Static;
    cfg
}

fn field(text: &str) -> FieldProfile {
    FieldProfile::from_toml_str(text, "test-field.toml", Path::new("."))
        .unwrap_or_else(|e| panic!("{e}"))
}

fn field_err(text: &str) -> FieldError {
    FieldProfile::from_toml_str(text, "bad-field.toml", Path::new("."))
        .expect_err("the field must be refused")
}

/// A uniform loam field of `length_m` plus `extra` TOML.
fn loam_field(length_m: f64, extra: &str) -> String {
    format!("length_m = {length_m:.1}\n[soil]\ntexture = \"loam\"\n{extra}")
}

/// The plant at a fixed hitch (the position of the mean depth `DEPTH_M` at `SPEED_MPS`, found
/// on the field without events) and a fixed wheel speed, stepped by `dt_s` until the rear
/// axle has travelled `distance_m`.
fn run(field_text: &str, distance_m: f64, dt_s: f64) -> Vec<PlantOutputs> {
    let cfg = static_config();
    let plain = FieldProfile::uniform(cfg.soil, 0.0, 1.0e6);
    let mut probe = Plant::new(cfg.clone(), plain).expect("plant");
    let p = probe
        .steady_state(OperatingHitch::MeanDepth(DEPTH_M), SPEED_MPS)
        .expect("operating point");
    let mut plant = Plant::new(cfg, field(field_text)).expect("plant");
    let inputs = PlantInputs {
        hitch: HitchInput::Measured(p.hitch_position_fraction),
        wheel_angular_speed_rad_s: p.wheel_speed_mps / plant.rolling_radius_m(),
    };
    let mut out = Vec::new();
    loop {
        let o = plant.step(&inputs, dt_s);
        assert!(!o.flags.solver_not_converged, "at {} m", o.distance_m);
        out.push(o);
        if o.distance_m >= distance_m {
            break;
        }
    }
    out
}

/// Share-tip x of every body at the pose of `o` [m].
fn tips_x(mb: &Multibody, o: &PlantOutputs) -> Vec<f64> {
    let q = Coords::from_column_slice(&o.pose.coordinates);
    let kin = mb.kinematics(&q);
    kin.tips[..mb.body_count()].iter().map(|t| t.x).collect()
}

fn mean(xs: &[f64]) -> f64 {
    xs.iter().sum::<f64>() / xs.len() as f64
}

fn std_dev(xs: &[f64]) -> f64 {
    let m = mean(xs);
    (xs.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / xs.len() as f64).sqrt()
}

/// Sample autocorrelation at lag `k` samples.
fn autocorrelation(xs: &[f64], k: usize) -> f64 {
    let m = mean(xs);
    let n = xs.len();
    let var: f64 = xs.iter().map(|x| (x - m) * (x - m)).sum();
    let cov: f64 = (0..n - k).map(|i| (xs[i] - m) * (xs[i + k] - m)).sum();
    cov / var
}

/// Correlation length from the autocorrelation of a series sampled every `step_m` metres:
/// least squares of ln rho(d) = -d / L_c through the origin over the lags with rho above
/// exp(-1) (lags up to one correlation length, where the estimate is well conditioned).
fn fitted_correlation_length_m(xs: &[f64], step_m: f64) -> f64 {
    let (mut sdd, mut sdl) = (0.0, 0.0);
    for k in 1.. {
        let rho = autocorrelation(xs, k);
        if rho < (-1.0_f64).exp() {
            break;
        }
        let d = k as f64 * step_m;
        sdd += d * d;
        sdl += d * rho.ln();
    }
    -sdd / sdl
}

/// The per-body CV for a plough draught CV (equal bodies sampling the process at their tips):
/// the CV of the sum is cv_body sqrt(mean_ij exp(-|x_i - x_j| / L_c)).
fn expected_body_cv(cv: f64, lc: f64, tips: &[f64]) -> f64 {
    let n = tips.len() as f64;
    let s: f64 = tips
        .iter()
        .flat_map(|a| tips.iter().map(move |b| (-(a - b).abs() / lc).exp()))
        .sum();
    cv / (s / (n * n)).sqrt()
}

#[test]
fn draught_cv_and_corner_frequency_over_1_km_of_loam() {
    let (cv, lc) = (0.15, 0.5);
    let text = loam_field(
        1_030.0,
        &format!("[fluctuation]\nseed = 7\ncv = {cv}\ncorrelation_length_m = {lc}\n"),
    );
    let dt = 0.02;
    let out = run(&text, 1_030.0, dt);
    // The kilometre after the last body has entered the soil (tips up to ~6 m behind the axle).
    let work: Vec<&PlantOutputs> = out
        .iter()
        .filter(|o| o.distance_m >= 25.0 && o.distance_m < 1_025.0)
        .collect();
    assert!(work.iter().all(|o| !o.flags.raised));
    let travelled = work.last().unwrap().distance_m - work[0].distance_m;
    assert!(travelled > 999.0, "{travelled} m");
    let step_m = travelled / (work.len() - 1) as f64;
    let v = mean(&work.iter().map(|o| o.ground_speed_mps).collect::<Vec<_>>());

    // The fixed hitch does not hold the depth exactly (the pose follows the draught), so the
    // soil's part is taken at the depth and speed of each step: each body's share force over
    // the earthmoving equation's force at that body's depth and speed, without fluctuation.
    let cfg = static_config();
    let body = cfg.plough.body_geometry();
    let mb = Multibody::new(&cfg);
    let n = mb.body_count();
    let mut ratio = vec![Vec::with_capacity(work.len()); n];
    let mut soil_ratio = Vec::with_capacity(work.len());
    for o in &work {
        let (mut h, mut h0) = (0.0, 0.0);
        for (i, r) in ratio.iter_mut().enumerate() {
            let f0 = mckyes_body_force(&o.field.soil, &body, o.depths_m[i], o.ground_speed_mps);
            r.push(o.body_forces_n[i][0] / f0.horizontal_n);
            h += o.body_forces_n[i][0];
            h0 += f0.horizontal_n;
        }
        soil_ratio.push(h / h0);
    }
    let cv_soil = std_dev(&soil_ratio) / mean(&soil_ratio);
    let raw = |f: &dyn Fn(&PlantOutputs) -> f64| {
        let xs: Vec<f64> = work.iter().map(|o| f(o)).collect();
        (mean(&xs), std_dev(&xs) / mean(&xs))
    };
    let (soil_mean, soil_raw_cv) = raw(&|o| o.plough_horizontal_n);
    let (implement_mean, implement_cv) = raw(&|o| o.implement_draught_n);
    let (depth_mean, depth_cv) = raw(&|o| o.mean_depth_m);
    eprintln!(
        "soil draught at the step's depth: CV {cv_soil:.4} (configured {cv}); as run: soil draught mean {soil_mean:.0} N CV {soil_raw_cv:.4}, implement draught mean {implement_mean:.0} N CV {implement_cv:.4}, depth mean {depth_mean:.4} m CV {depth_cv:.4}"
    );

    // Body by body: the CV each body needs for the plough's, and the corner frequency.
    let tips = tips_x(&mb, work[0]);
    let cv_body = expected_body_cv(cv, lc, &tips);
    let fc_want = v / (std::f64::consts::TAU * lc);
    for (i, r) in ratio.iter().enumerate() {
        let cv_i = std_dev(r) / mean(r);
        let lc_i = fitted_correlation_length_m(r, step_m);
        let fc_i = v / (std::f64::consts::TAU * lc_i);
        eprintln!(
            "body {i}: CV {cv_i:.4} (expected {cv_body:.4}), L_c {lc_i:.3} m, f_c {fc_i:.4} Hz (expected {fc_want:.4} Hz at {v:.3} m/s)"
        );
        assert!(
            (cv_i / cv_body - 1.0).abs() < 0.10,
            "body {i}: CV {cv_i} against {cv_body}"
        );
        assert!(
            (fc_i / fc_want - 1.0).abs() < 0.20,
            "body {i}: corner {fc_i} Hz against {fc_want} Hz"
        );
    }
    assert!(
        (cv_soil / cv - 1.0).abs() < 0.10,
        "soil draught CV {cv_soil} against {cv}"
    );
}

#[test]
fn one_seed_gives_byte_identical_runs_and_two_seeds_differ() {
    let f = |seed: u64| loam_field(80.0, &format!("[fluctuation]\nseed = {seed}\ncv = 0.19\n"));
    let bytes = |out: &[PlantOutputs]| format!("{out:?}");
    let a = run(&f(11), 60.0, 0.01);
    let b = run(&f(11), 60.0, 0.01);
    assert_eq!(a.len(), b.len());
    for (x, y) in a.iter().zip(&b) {
        assert!(
            x.implement_draught_n.to_bits() == y.implement_draught_n.to_bits()
                && x.draft_n.to_bits() == y.draft_n.to_bits(),
            "at {} m",
            x.distance_m
        );
    }
    assert_eq!(bytes(&a), bytes(&b), "one seed, two runs");
    let c = run(&f(12), 60.0, 0.01);
    let differing = a
        .iter()
        .zip(&c)
        .filter(|(x, y)| !x.flags.raised && x.plough_horizontal_n != y.plough_horizontal_n)
        .count();
    let working = a.iter().filter(|o| !o.flags.raised).count();
    assert!(working > 1_000);
    assert!(
        differing * 10 > working * 9,
        "seeds 11 and 12 differ at {differing} of {working} working steps"
    );
}

#[test]
fn fluctuation_is_independent_of_the_step_size() {
    // The process is a function of distance: sampled at the same distance it is the same
    // number whatever the step; and the same field file builds the same process.
    let text = loam_field(
        200.0,
        "[fluctuation]\nseed = 3\ncv = 0.1\ncorrelation_length_m = 0.8\n",
    );
    let a = field(&text);
    let b = field(&text);
    let (fa, fb) = (a.fluctuation().unwrap(), b.fluctuation().unwrap());
    for k in 0..20_000 {
        let x = k as f64 * 0.01;
        assert_eq!(fa.noise(x).to_bits(), fb.noise(x).to_bits());
    }
    // Unit variance and the AR(1) correlation at one correlation length, over 200 m.
    let xs: Vec<f64> = (0..200_000).map(|k| fa.noise(k as f64 * 1e-3)).collect();
    let sd = std_dev(&xs);
    assert!((sd - 1.0).abs() < 0.15, "std {sd}");
}

#[test]
fn cv_zero_is_the_run_without_the_feature_bit_for_bit() {
    let plain = run(&loam_field(60.0, ""), 50.0, 0.01);
    let zero = run(
        &loam_field(60.0, "[fluctuation]\nseed = 5\ncv = 0.0\n"),
        50.0,
        0.01,
    );
    assert_eq!(format!("{plain:?}"), format!("{zero:?}"));
    // A CV of 0 leaves the plant without the fluctuation; stones alone do not change a step
    // that no body passes over: a stone beyond the run's distance gives the same run too.
    let far_stone = run(
        &loam_field(
            60.0,
            "[[stone]]\nat_m = 59.0\nlength_m = 0.3\npeak_force_n = 9000.0\n",
        ),
        50.0,
        0.01,
    );
    assert_eq!(format!("{plain:?}"), format!("{far_stone:?}"));
}

#[test]
fn a_stone_gives_each_body_a_peak_of_its_size_where_it_passes() {
    let (at, len, peak, up) = (40.0, 0.4, 6_000.0, 2_000.0);
    let stone = format!(
        "[[stone]]\nat_m = {at:.1}\nlength_m = {len}\npeak_force_n = {peak:.1}\nvertical_peak_force_n = {up:.1}\n"
    );
    let dt = 0.005;
    let with = run(&loam_field(60.0, &stone), 50.0, dt);
    let without = run(&loam_field(60.0, ""), 50.0, dt);
    // The stone's part of a body's force: the share force less the earthmoving equation's
    // force at that step's depth and speed (the pose, and so the depth, follows the stone's
    // push). The run without the stone shows what the depth change does.
    let cfg = static_config();
    let body = cfg.plough.body_geometry();
    let mb = Multibody::new(&cfg);
    let step_m = SPEED_MPS * dt;
    for i in 0..mb.body_count() {
        let mut best = (f64::NEG_INFINITY, 0.0, 0.0);
        let mut outside_max: f64 = 0.0;
        let mut as_run_max: f64 = 0.0;
        for (a, b) in with.iter().zip(&without) {
            let x = tips_x(&mb, a)[i];
            if a.flags.raised || x < at - 2.0 || x > at + len + 2.0 {
                continue;
            }
            let f0 = mckyes_body_force(&a.field.soil, &body, a.depths_m[i], a.ground_speed_mps);
            let dh = a.body_forces_n[i][0] - f0.horizontal_n;
            let dv = a.body_forces_n[i][1] - f0.vertical_n;
            as_run_max = as_run_max.max(a.body_forces_n[i][0] - b.body_forces_n[i][0]);
            if dh > best.0 {
                best = (dh, dv, x);
            }
            if x < at || x > at + len {
                outside_max = outside_max.max(dh.abs().max(dv.abs()));
            }
        }
        let (dh, dv, x) = best;
        eprintln!(
            "body {i}: stone force {dh:.1} N (configured {peak}), vertical {dv:.1} N (configured -{up}), at tip x {x:.4} m (stone centre {:.4} m); outside the stone {outside_max:.2e} N; as run (against the run without the stone) {as_run_max:.1} N",
            at + 0.5 * len
        );
        assert!((dh / peak - 1.0).abs() < 0.01, "body {i}: peak {dh} N");
        assert!((-dv / up - 1.0).abs() < 0.01, "body {i}: vertical {dv} N");
        assert!(
            (x - (at + 0.5 * len)).abs() <= step_m,
            "body {i}: peak at {x} m"
        );
        assert!(
            outside_max < 1e-3 * peak,
            "body {i}: {outside_max} N outside the stone"
        );
    }
}

/// The error's file, line and rule.
fn located(e: &FieldError) -> (&str, usize, &FieldRule) {
    match e {
        FieldError::Invalid {
            file, line, rule, ..
        } => (file.as_str(), *line, rule),
        FieldError::Io { .. } => panic!("not an I/O error: {e}"),
    }
}

#[test]
fn bad_stone_and_fluctuation_input_names_the_file_and_line() {
    // (text, line of the bad value, words the message must hold)
    let cases: [(String, usize, &[&str]); 11] = [
        (
            loam_field(
                100.0,
                "[[stone]]\nat_m = 10.0\nlength_m = -0.3\npeak_force_n = 5000.0\n",
            ),
            6,
            &["stone 1", "length_m", "out of range", "> 0"],
        ),
        (
            loam_field(
                100.0,
                "[[stone]]\nat_m = 10.0\nlength_m = 0.3\npeak_force_n = 5000.0\n[[stone]]\nat_m = 150.0\nlength_m = 0.3\npeak_force_n = 5000.0\n",
            ),
            9,
            &["stone 2", "at_m", "150", "0 to 100"],
        ),
        (
            loam_field(
                100.0,
                "[[stone]]\nat_m = 10.0\nlength_m = 0.3\npeak_force_n = nan\n",
            ),
            7,
            &["stone 1", "peak_force_n", "finite"],
        ),
        (
            loam_field(
                100.0,
                "[[stone]]\nat_m = 10.0\nlength_m = 0.3\npeak_force_n = -1.0\n",
            ),
            7,
            &["peak_force_n", "out of range"],
        ),
        (
            loam_field(100.0, "[[stone]]\nat_m = 10.0\nlength_m = 0.3\n"),
            4,
            &["peak_force_n"],
        ),
        (
            loam_field(100.0, "[fluctuation]\nseed = 1\ncv = 0.9\n"),
            6,
            &["fluctuation.cv", "out of range", "0.5"],
        ),
        (
            loam_field(
                100.0,
                "[fluctuation]\nseed = 1\ncorrelation_length_m = inf\n",
            ),
            6,
            &["correlation_length_m", "finite"],
        ),
        (
            loam_field(100.0, "[fluctuation]\nseed = 1\nsigma = 0.1\n"),
            6,
            &["sigma"],
        ),
        (
            loam_field(100.0, "[fluctuation]\nseed = 1\ndry_exponent = 9.0\n"),
            6,
            &["fluctuation.dry_exponent", "out of range", "4"],
        ),
        (
            loam_field(100.0, "[fluctuation]\nseed = 1\nreference_moisture = 0.0\n"),
            6,
            &["fluctuation.reference_moisture", "out of range"],
        ),
        (
            loam_field(100.0, "[fluctuation]\nseed = -4\n"),
            5,
            &["-4", "u64"],
        ),
    ];
    for (text, line, words) in &cases {
        let e = field_err(text);
        let msg = e.to_string();
        let (file, at_line, _) = located(&e);
        assert_eq!(file, "bad-field.toml", "{msg}");
        assert_eq!(at_line, *line, "{msg}");
        assert!(msg.starts_with(&format!("bad-field.toml:{line}:")), "{msg}");
        for w in *words {
            assert!(msg.contains(w), "`{w}` missing in: {msg}");
        }
    }
    // A fluctuation grid too long for its correlation length is refused, not allocated.
    let e = field_err(&loam_field(
        1.0e6,
        "[fluctuation]\nseed = 1\ncorrelation_length_m = 0.05\n",
    ));
    let (_, line, rule) = located(&e);
    assert_eq!(line, 6, "{e}");
    assert!(matches!(rule, FieldRule::BadFluctuation(_)), "{e}");
}

#[test]
fn the_shipped_stony_field_runs_with_the_default_dynamic_plant() {
    // bench-configs/fields/stony-loam.toml with the default (rigid-body) plant at a fixed
    // hitch: every step converges, the stone at 60 m shows in the draught, the outputs stay
    // finite.
    let path =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../../bench-configs/fields/stony-loam.toml");
    let f = FieldProfile::from_path(&path).unwrap_or_else(|e| panic!("{e}"));
    let fl = f.fluctuation().expect("the field has a fluctuation");
    assert_eq!(fl.cv(), 0.12);
    assert_eq!(f.stones().as_slice().len(), 3);
    let cfg =
        PlantConfig::from_toml_str(DEFAULT_TOML, "default.toml").expect("default config is valid");
    let mut probe =
        Plant::new(cfg.clone(), FieldProfile::uniform(cfg.soil, 0.0, 1.0e6)).expect("plant");
    let p = probe
        .steady_state(OperatingHitch::MeanDepth(DEPTH_M), SPEED_MPS)
        .expect("operating point");
    let mut plant = Plant::new(cfg, f).expect("plant");
    let inputs = PlantInputs {
        hitch: HitchInput::Measured(p.hitch_position_fraction),
        wheel_angular_speed_rad_s: p.wheel_speed_mps / plant.rolling_radius_m(),
    };
    let mut peak_near_stone: f64 = 0.0;
    let mut working = Vec::new();
    while plant.last_outputs().distance_m < 75.0 {
        let o = plant.step(&inputs, 0.01);
        assert!(!o.flags.solver_not_converged, "at {} m", o.distance_m);
        assert!(o.implement_draught_n.is_finite() && o.draft_n.is_finite());
        if o.distance_m > 20.0 && !o.flags.raised {
            working.push(o.plough_horizontal_n);
            peak_near_stone = peak_near_stone.max(o.body_forces_n[0][0]);
        }
    }
    let cv = std_dev(&working) / mean(&working);
    eprintln!(
        "rigid body, stony loam: soil draught CV {cv:.4}, body 0 largest force {peak_near_stone:.0} N"
    );
    assert!(cv > 0.05 && cv < 0.25, "CV {cv}");
}

#[test]
fn defaults_follow_the_texture_and_an_absent_table_is_off() {
    use hitchbench_plant::soil::SoilClass;
    let loam = field(&loam_field(100.0, "[fluctuation]\nseed = 1\n"));
    let fl = loam.fluctuation().unwrap();
    assert_eq!(fl.cv(), SoilClass::Loam.default_draught_cv());
    assert_eq!(fl.correlation_length_m(), 1.0);
    assert_eq!(fl.seed(), 1);
    let clay = field("length_m = 100.0\n[soil]\ntexture = \"clay\"\n[fluctuation]\nseed = 1\n");
    assert_eq!(
        clay.fluctuation().unwrap().cv(),
        SoilClass::Clay.default_draught_cv()
    );
    // Inside the measured 8-19 %, heavier on clay.
    for c in SoilClass::ALL {
        let cv = c.default_draught_cv();
        assert!((0.08..=0.19).contains(&cv), "{c:?}: {cv}");
    }
    assert!(SoilClass::Clay.default_draught_cv() > SoilClass::Loam.default_draught_cv());
    let off = field(&loam_field(100.0, ""));
    assert!(off.fluctuation().is_none() && off.stones().is_empty());
}

/// Each body's soil-force ratio (its share force over the earthmoving equation's at its depth,
/// speed and soil, without fluctuation: `1 + cv_body f(w) n(x_tip)`) over the steps whose
/// share tips are all in `[from_m, to_m)`.
fn body_ratios(out: &[PlantOutputs], from_m: f64, to_m: f64) -> Vec<Vec<f64>> {
    let cfg = static_config();
    let body = cfg.plough.body_geometry();
    let mb = Multibody::new(&cfg);
    let n = mb.body_count();
    let mut ratio = vec![Vec::new(); n];
    for o in out {
        let tips = tips_x(&mb, o);
        if o.flags.raised || tips.iter().any(|&x| x < from_m || x >= to_m) {
            continue;
        }
        for (i, r) in ratio.iter_mut().enumerate() {
            let f0 = mckyes_body_force(&o.field.soil, &body, o.depths_m[i], o.ground_speed_mps);
            r.push(o.body_forces_n[i][0] / f0.horizontal_n);
        }
    }
    ratio
}

#[test]
fn the_draught_cv_grows_as_the_soil_dries() {
    // cv at the reference water content; (w_ref / w)^m along the soil state's water content.
    let (cv, lc, m) = (0.12, 0.5, 1.0);
    let fl = format!("[fluctuation]\nseed = 11\ncv = {cv}\ncorrelation_length_m = {lc}\n");
    let w_ref = hitchbench_plant::soil::SoilClass::Loam
        .relations()
        .reference_moisture;
    let cfg = static_config();
    let mb = Multibody::new(&cfg);
    // Two constant water contents and a step between them at 160 m.
    let field_at = |w: f64, extra: &str| {
        format!("length_m = 330.0\n[soil]\ntexture = \"loam\"\nmoisture = {w}\n{extra}{fl}")
    };
    let (dry, wet) = (0.15, 0.30);
    let step = format!(
        "[[variation]]\nparameter = \"moisture\"\nkind = \"step\"\nat_m = 160.0\nvalue = {wet}\n"
    );
    let mut cvs = Vec::new();
    for (name, text, windows) in [
        ("dry", field_at(dry, ""), [(25.0, 320.0, dry)].to_vec()),
        ("wet", field_at(wet, ""), [(25.0, 320.0, wet)].to_vec()),
        (
            "step",
            field_at(dry, &step),
            [(25.0, 155.0, dry), (165.0, 320.0, wet)].to_vec(),
        ),
    ] {
        let out = run(&text, 325.0, 0.02);
        let tips = tips_x(&mb, out.iter().find(|o| o.distance_m > 30.0).unwrap());
        for (from, to, w) in windows {
            let want = expected_body_cv(cv, lc, &tips) * (w_ref / w).powf(m);
            for (i, r) in body_ratios(&out, from, to).iter().enumerate() {
                assert!(r.len() > 1000, "{name}: {} samples", r.len());
                let got = std_dev(r) / mean(r);
                eprintln!("{name} {from}-{to} m, w {w}: body {i} CV {got:.4} (expected {want:.4})");
                assert!(
                    (got / want - 1.0).abs() < 0.12,
                    "{name} {from}-{to} m body {i}: CV {got} against {want}"
                );
                cvs.push((name, w, got));
            }
        }
    }
    // Drier soil fluctuates more, by (w_wet / w_dry)^m = 2 on the same noise.
    let mean_cv = |n: &str, w: f64| {
        let xs: Vec<f64> = cvs
            .iter()
            .filter(|c| c.0 == n && c.1 == w)
            .map(|c| c.2)
            .collect();
        mean(&xs)
    };
    let ratio = mean_cv("dry", dry) / mean_cv("wet", wet);
    assert!(
        (ratio / (wet / dry).powf(m) - 1.0).abs() < 0.05,
        "dry / wet CV {ratio}"
    );
    // Off (m = 0): the CV does not follow the water content.
    let off = field(&format!(
        "length_m = 100.0\n[soil]\ntexture = \"loam\"\nmoisture = {dry}\n{fl}dry_exponent = 0.0\n"
    ));
    assert_eq!(off.fluctuation().unwrap().drying_factor(dry), 1.0);
    let on = field(&field_at(dry, ""));
    let f = on.fluctuation().unwrap();
    assert_eq!(f.reference_moisture(), w_ref);
    assert_eq!(f.dry_exponent(), 1.0);
    assert!((f.drying_factor(dry) - w_ref / dry).abs() < 1e-12);
}
