//! End to end: the built `hitchbench operating-point` binary, its JSON and its errors.

use std::process::Command;

fn hitchbench() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_hitchbench"));
    // Run from a directory without bench-configs/: the default config is embedded.
    c.current_dir(std::env::temp_dir());
    c
}

fn json_of(args: &[&str]) -> serde_json::Value {
    let out = hitchbench().args(args).output().expect("runs");
    assert!(
        out.status.success(),
        "status {:?}, stderr {}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("stdout is one JSON object")
}

fn num(v: &serde_json::Value, key: &str) -> f64 {
    v[key]
        .as_f64()
        .unwrap_or_else(|| panic!("{key} is a number: {v}"))
}

#[test]
fn operating_point_json_at_25_cm_7_kmh() {
    let v = json_of(&[
        "operating-point",
        "--depth-m",
        "0.25",
        "--speed-kmh",
        "7",
        "--json",
    ]);
    for key in [
        "draft_n",
        "slip",
        "mu_star",
        "ground_speed_mps",
        "wheel_speed_mps",
        "depths_m",
        "axle_loads_n",
        "mobility_number",
        "traction_limited",
    ] {
        assert!(v.get(key).is_some(), "missing {key}");
    }
    let depths = v["depths_m"].as_array().expect("array");
    assert_eq!(depths.len(), 5);
    let mean: f64 = depths.iter().filter_map(|d| d.as_f64()).sum::<f64>() / 5.0;
    assert!((mean - 0.25).abs() < 1e-6, "mean depth {mean}");
    // The ground speed is the target; the wheel runs faster by the slip.
    let vg = num(&v, "ground_speed_mps");
    let vw = num(&v, "wheel_speed_mps");
    let slip = num(&v, "slip");
    assert!((vg - 7.0 / 3.6).abs() < 1e-9);
    assert!((vg - (1.0 - slip) * vw).abs() < 1e-9, "slip formulation");
    assert!(slip > 0.0 && slip < 0.2);
    assert_eq!(v["axle_loads_n"].as_array().map(Vec::len), Some(2));
    // Both axles driven in the default config (front-wheel assist).
    assert_eq!(v["mobility_number"].as_array().map(Vec::len), Some(2));
    assert_eq!(v["traction_limited"], serde_json::Value::Bool(false));
    // mu* = implement draught / driven normal load (equilibrium block), checked from the
    // JSON fields.
    let loads: f64 = v["axle_loads_n"]
        .as_array()
        .expect("array")
        .iter()
        .filter_map(|x| x.as_f64())
        .sum();
    let mu = num(&v, "implement_draught_n") / loads;
    assert!((mu - num(&v, "mu_star")).abs() < 1e-9);
    // The implement draught is the share forces plus landside, heel and gauge-wheel friction,
    // all reported.
    let sum = |k: &str| -> f64 {
        v[k].as_array()
            .expect("array")
            .iter()
            .filter_map(|x| x.as_f64())
            .sum()
    };
    let parts = num(&v, "plough_horizontal_n")
        + sum("landside_friction_n")
        + sum("heel_friction_n")
        + num(&v, "gauge_rolling_resistance_n");
    let d = num(&v, "implement_draught_n");
    assert!((parts - d).abs() < 1e-6 * d, "parts {parts} vs draught {d}");
    // D497 medium, 5 x 0.40 m at 25 cm, 7 km/h: 31.6 kN (plant-model.md) within +-40 %.
    assert!((d / 31_600.0 - 1.0).abs() < 0.4, "implement draught {d}");
    // The load pins read tension, more than the implement draught (top link in compression).
    let pins = num(&v, "draft_n");
    assert!(
        pins > d && pins < 2.0 * d,
        "load-pin draft {pins} vs draught {d}"
    );
    assert!(num(&v, "top_link_force_n") < 0.0);
}

#[test]
fn operating_point_mud_full_depth_is_traction_limited() {
    let v = json_of(&[
        "operating-point",
        "--hitch-position",
        "0",
        "--speed-kmh",
        "7",
        "--cone-index-kpa",
        "300",
        "--json",
    ]);
    assert_eq!(v["traction_limited"], serde_json::Value::Bool(true));
}

#[test]
fn operating_point_table_and_errors() {
    let out = hitchbench()
        .args([
            "operating-point",
            "--hitch-position",
            "1",
            "--speed-kmh",
            "5",
        ])
        .output()
        .expect("runs");
    assert!(out.status.success());
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        text.contains("load-pin draft [kN]")
            && text.contains("implement draught [kN]")
            && text.contains("raised")
            && text.contains("true")
    );

    let out = hitchbench()
        .args(["operating-point", "--depth-m", "2.0", "--speed-kmh", "7"])
        .output()
        .expect("runs");
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("out of reach"));

    let dir = tempfile::tempdir().expect("tempdir");
    let bad = dir.path().join("bad.toml");
    std::fs::write(&bad, "[tractor]\nmass_kg = 1\n").expect("write");
    let out = hitchbench()
        .args(["operating-point", "--config"])
        .arg(&bad)
        .args(["--depth-m", "0.25", "--speed-kmh", "7"])
        .output()
        .expect("runs");
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("bad.toml"), "{err}");
}

#[test]
fn a_soil_state_gives_the_soil_relations_values_and_the_engine_torque_asked() {
    let v = json_of(&[
        "operating-point",
        "--depth-m",
        "0.25",
        "--speed-kmh",
        "8.5",
        "--texture",
        "clay",
        "--moisture",
        "0.20",
        "--dry-density-t-m3",
        "1.50",
        "--json",
    ]);
    // The clay relations by hand (crates/plant/src/soil.rs docs): c = 50 kPa x
    // (1.50 / 1.45)^5.8 at the reference water content, c_a = 0.18 c, phi = 28 + 24 x 0.05,
    // gamma = 1.50 x 1.20 x g, CI = 17 552 x 1.50^5 / (50 + 5^2).
    let soil = &v["soil"];
    let c = 50_000.0 * (1.50f64 / 1.45).powf(5.8);
    assert!((num(soil, "cohesion_pa") - c).abs() < 1e-6 * c, "{soil}");
    assert!(
        (num(soil, "adhesion_pa") - 0.18 * c).abs() < 1e-6 * c,
        "{soil}"
    );
    assert!(
        (num(soil, "friction_angle_deg") - 29.2).abs() < 1e-9,
        "{soil}"
    );
    assert!((num(soil, "bulk_unit_weight_n_m3") - 1500.0 * 1.2 * 9.80665).abs() < 1e-6);
    let ci = 17_552.0 * 1.5f64.powi(5) / 75.0;
    assert!(
        (num(soil, "cone_index_kpa") - ci).abs() < 1e-6 * ci,
        "{soil}"
    );
    // The engine torque the wheels ask in the shipped gear 8 (ratio 81.9, efficiency 0.88).
    assert_eq!(v["gear"], 8);
    let asked = num(&v, "wheel_torque_nm") / (0.88 * 81.9);
    assert!((num(&v, "engine_torque_needed_nm") - asked).abs() < 1e-6);
    assert_eq!(num(&v, "engine_peak_torque_nm"), 921.0);
    // This patch asks more than the engine has; the loam outside it less.
    assert!(asked > 921.0, "{asked}");
    let loam = json_of(&[
        "operating-point",
        "--depth-m",
        "0.25",
        "--speed-kmh",
        "8.5",
        "--texture",
        "loam",
        "--moisture",
        "0.20",
        "--dry-density-t-m3",
        "1.45",
        "--gear",
        "10",
        "--json",
    ]);
    assert_eq!(loam["gear"], 10);
    let t = num(&loam, "engine_torque_needed_nm");
    assert!(
        (t - num(&loam, "wheel_torque_nm") / (0.88 * 66.0)).abs() < 1e-6,
        "{t}"
    );
    assert!(t < 921.0, "{t}");
    // The reference loam state is the default soil (to the unit weight's 0.4 %).
    let default = json_of(&[
        "operating-point",
        "--depth-m",
        "0.25",
        "--speed-kmh",
        "8.5",
        "--json",
    ]);
    let (a, b) = (
        num(&loam, "implement_draught_n"),
        num(&default, "implement_draught_n"),
    );
    assert!((a - b).abs() < 0.005 * b, "{a} vs {b}");
    for (args, expect) in [
        (
            &[
                "--texture",
                "sand",
                "--moisture",
                "0.2",
                "--dry-density-t-m3",
                "1.4",
            ][..],
            "loam, clay",
        ),
        (
            &[
                "--texture",
                "clay",
                "--moisture",
                "0.9",
                "--dry-density-t-m3",
                "1.4",
            ][..],
            "--moisture 0.9",
        ),
        (
            &["--texture", "clay", "--moisture", "0.2"][..],
            "--dry-density-t-m3",
        ),
        (&["--gear", "13"][..], "--gear 13"),
    ] {
        let out = hitchbench()
            .args(["operating-point", "--depth-m", "0.25", "--speed-kmh", "8"])
            .args(args)
            .output()
            .expect("runs");
        let e = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success() && e.contains(expect), "{args:?}: {e}");
        assert!(!e.contains("panicked"), "{e}");
    }
}
