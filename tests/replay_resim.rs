//! `hitchbench resim`: re-running the plant against a recording's inputs is byte-identical with
//! nothing changed (a regression check for model changes), and a changed soil parameter shows
//! as a non-zero draft deviation.

mod replay_common;

use std::path::Path;

use replay_common::*;

fn resim_json(args: &[&str]) -> serde_json::Value {
    serde_json::from_str(&run_ok(args)).expect("resim --json prints JSON")
}

#[test]
fn resim_of_unchanged_recording_is_bit_identical() {
    let dir = tempfile::tempdir().unwrap();
    let a = dir.path().join("run.mcap");
    run_ok(&["run", "--distance-m", "15", "--out", a.to_str().unwrap()]);
    let same = resim_json(&["resim", a.to_str().unwrap(), "--json"]);
    assert_eq!(same["bit_identical"], true, "{same}");
    assert_eq!(same["signals"]["draft_n"]["max"], 0.0);
}

#[test]
fn resim_unchanged_is_round_off_and_soil_change_moves_draft() {
    let dir = tempfile::tempdir().unwrap();
    let a = dir.path().join("run.mcap");
    run_ok(&["run", "--distance-m", "15", "--out", a.to_str().unwrap()]);
    let same = resim_json(&["resim", a.to_str().unwrap(), "--json"]);
    assert!(same["steps"].as_u64().unwrap() > 100, "{same}");
    // Same inputs, same model: draft (~10 kN) agrees to far below a newton.
    let same_max = same["signals"]["draft_n"]["max"].as_f64().unwrap();
    assert!(same_max < 1e-6, "{same}");
    assert_eq!(same["signals"]["distance_m"]["max"], 0.0);

    // Stronger soil: cohesion 20 kPa (the reference loam) -> 35 kPa over the whole field.
    let over = dir.path().join("over.toml");
    std::fs::write(
        &over,
        "[field]\nlength_m = 1000.0\n\n[field.base]\ncohesion_pa = 35000.0\n",
    )
    .unwrap();
    let out = dir.path().join("resim.mcap");
    let changed = resim_json(&[
        "resim",
        a.to_str().unwrap(),
        "--config",
        over.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--json",
    ]);
    assert_eq!(changed["bit_identical"], false);
    let draft = &changed["signals"]["draft_n"];
    assert!(draft["max"].as_f64().unwrap() > 1.0, "{changed}");
    assert!(draft["rms"].as_f64().unwrap() > 0.0, "{changed}");
    // The new recording holds one /plant/state per step.
    let r = hitchbench_record::RecordingReader::open(&out).unwrap();
    assert_eq!(
        r.message_count("/plant/state"),
        changed["steps"].as_u64().unwrap()
    );
}

#[test]
fn resim_of_a_field_file_run_checks_the_field_hash() {
    let dir = tempfile::tempdir().unwrap();
    let field_src =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("bench-configs/fields/dry-to-wet.toml");
    let field = dir.path().join("field.toml");
    std::fs::copy(&field_src, &field).unwrap();
    let a = dir.path().join("run.mcap");
    run_ok(&[
        "run",
        "--field",
        field.to_str().unwrap(),
        "--distance-m",
        "10",
        "--out",
        a.to_str().unwrap(),
    ]);
    let same = resim_json(&["resim", a.to_str().unwrap(), "--json"]);
    assert!(
        same["signals"]["draft_n"]["max"].as_f64().unwrap() < 1e-6,
        "{same}"
    );
    // Edit the field file: the recorded SHA-256 no longer matches.
    let mut text = std::fs::read_to_string(&field).unwrap();
    text.push_str("\n# edited\n");
    std::fs::write(&field, text).unwrap();
    let out = run(&["resim", a.to_str().unwrap()]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("changed since the recording") && err.contains("field.toml"),
        "{err}"
    );
}

/// A scenario's hard spot is part of the recorded configuration, so resim drives over it too:
/// bit-identical, where a resim of the plain field would differ from the spot on.
#[test]
fn resim_of_a_hard_spot_scenario_is_bit_identical() {
    let dir = tempfile::tempdir().unwrap();
    let scenario = dir.path().join("spot.toml");
    let run_file =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("bench-configs/runs/default.toml");
    std::fs::write(
        &scenario,
        format!(
            "[scenario]\nrun = {:?}\ndistance_m = 40.0\n\n\
             [[fault]]\nname = \"spot\"\nkind = \"hard_spot\"\nfactor = 3.0\nfrom_m = 20.0\nto_m = 26.0\n\n\
             [[check]]\nkind = \"event\"\nevent = \"fault_injected\"\n",
            run_file.display().to_string()
        ),
    )
    .unwrap();
    let out_dir = dir.path().join("rec");
    let out = run(&[
        "test",
        "--out-dir",
        out_dir.to_str().unwrap(),
        scenario.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let rec = out_dir.join("spot.mcap");
    let same = resim_json(&["resim", rec.to_str().unwrap(), "--json"]);
    assert_eq!(same["bit_identical"], true, "{same}");
    // Without the recorded spot resim would drive the plain field: the recorded `config.toml`
    // names it (the factor the scenario set, on its window).
    let r = hitchbench_record::RecordingReader::open(&rec).unwrap();
    let cfg = r.config_toml().expect("config.toml attached");
    let cfg: toml::Table = cfg.parse().unwrap();
    let spots = cfg["field"]["hard_spots"]
        .as_array()
        .expect("[field] hard_spots");
    assert_eq!(spots.len(), 1);
    assert_eq!(spots[0]["factor"].as_float(), Some(3.0));
    assert_eq!(spots[0]["from_m"].as_float(), Some(20.0));
    assert_eq!(spots[0]["to_m"].as_float(), Some(26.0));
}
