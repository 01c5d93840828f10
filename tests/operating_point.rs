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
