//! End-to-end tests of `hitchbench battery`, `merge` and `tune` through the built binary, on
//! the short test battery (tests/data/battery-short.toml: three fields of 60-140 m) and, for
//! the robustness of the standard fields, on bench-configs/battery.toml.
//!
//! Recordings are checked with Python's `mcap` (crates/record/tests/py/check_recording.py).

mod replay_common;

use replay_common::{hitchbench, python, run, run_ok};
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::Command;

fn short() -> String {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data/battery-short.toml")
        .display()
        .to_string()
}

fn json(s: &str) -> Value {
    serde_json::from_str(s).unwrap_or_else(|e| panic!("not JSON ({e}): {s}"))
}

fn read_json(p: &Path) -> Value {
    json(&std::fs::read_to_string(p).unwrap_or_else(|e| panic!("{}: {e}", p.display())))
}

/// Results without what may differ between two runs of the same jobs (wall time, recording
/// path, the slice a file came from).
fn comparable(v: &Value) -> Value {
    let mut v = v.clone();
    if let Some(rs) = v["results"].as_array_mut() {
        for r in rs {
            if let Some(o) = r.as_object_mut() {
                o.remove("wall_time_s");
                o.remove("recording");
            }
        }
    }
    if let Some(o) = v.as_object_mut() {
        o.remove("shard");
    }
    v
}

#[test]
fn shards_merged_equal_the_unsharded_run_over_a_grid() {
    let dir = tempfile::tempdir().unwrap();
    let d = |n: &str| dir.path().join(n).display().to_string();
    let grid = "draft_gain_per_ref=0.25..0.75:2";
    let b = short();
    let all = json(&run_ok(&[
        "battery",
        "--battery",
        &b,
        "--grid",
        grid,
        "--no-record",
        "--json",
    ]));
    // 3 fields x 2 grid points.
    assert_eq!(all["jobs_total"], 6);
    assert_eq!(all["results"].as_array().unwrap().len(), 6);
    assert_eq!(all["totals"].as_array().unwrap().len(), 2);
    let mut files = Vec::new();
    for i in 0..4 {
        let f = d(&format!("shard-{i}.json"));
        let shard = format!("{i}/4");
        run_ok(&[
            "battery",
            "--battery",
            &b,
            "--grid",
            grid,
            "--no-record",
            "--shard",
            &shard,
            "--results",
            &f,
        ]);
        let part = read_json(Path::new(&f));
        let jobs: Vec<u64> = part["results"]
            .as_array()
            .unwrap()
            .iter()
            .map(|r| r["job"].as_u64().unwrap())
            .collect();
        assert!(jobs.iter().all(|j| j % 4 == i), "shard {i}: jobs {jobs:?}");
        assert!(part["totals"].as_array().unwrap().is_empty());
        files.push(f);
    }
    let merged_path = d("merged.json");
    let mut args = vec!["merge", "--out", merged_path.as_str()];
    args.extend(files.iter().map(String::as_str));
    run_ok(&args);
    let merged = read_json(Path::new(&merged_path));
    assert_eq!(comparable(&merged), comparable(&all));
    // The grid's two points differ (the parameter acts).
    let t = all["totals"].as_array().unwrap();
    assert_ne!(t[0]["cost"], t[1]["cost"]);

    // A slice left out is an error naming the missing jobs.
    let out = run(&["merge", files[0].as_str(), files[1].as_str()]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("jobs missing") && err.contains("2, 3"),
        "{err}"
    );
}

/// Python's `mcap` reads `recording` in full (crates/record/tests/py/check_recording.py): its
/// report, with no payload failing its schema.
fn python_check(recording: &Path) -> serde_json::Value {
    let out = Command::new(python())
        .arg(
            Path::new(env!("CARGO_MANIFEST_DIR")).join("crates/record/tests/py/check_recording.py"),
        )
        .arg("full")
        .arg(recording)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let c = json(&String::from_utf8_lossy(&out.stdout));
    assert_eq!(c["invalid_count"], 0, "{}", c["invalid"]);
    c
}

#[test]
fn battery_writes_one_readable_mcap_per_run_and_a_table() {
    let dir = tempfile::tempdir().unwrap();
    let out_dir = dir.path().join("rec");
    let results = dir.path().join("r.json");
    let table = run_ok(&[
        "battery",
        "--battery",
        &short(),
        "--out-dir",
        out_dir.to_str().unwrap(),
        "--results",
        results.to_str().unwrap(),
    ]);
    for f in [
        "uniform-loam",
        "patchy-clay",
        "dry-to-wet",
        "TOTAL (3 fields)",
    ] {
        assert!(table.contains(f), "{table}");
    }
    let r = read_json(&results);
    let mut files: Vec<PathBuf> = std::fs::read_dir(&out_dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    files.sort();
    assert_eq!(files.len(), 3, "{files:?}");
    for (f, res) in files.iter().zip(r["results"].as_array().unwrap()) {
        assert_eq!(res["recording"], f.display().to_string());
        let c = python_check(f);
        assert_eq!(
            c["statistics"]["channel_message_counts"],
            c["messages_per_topic"]
        );
        let topics = c["messages_per_topic"].as_object().unwrap();
        assert!(topics["/plant/state"].as_u64().unwrap() > 1000);
        // Raw frames both ways, the ECU's state; no decoded channels by default.
        for t in ["/can/rx", "/can/tx", "/ecu/state"] {
            assert!(topics[t].as_u64().unwrap() > 1000, "{t}: {topics:?}");
        }
        assert!(
            !topics.keys().any(|t| t.starts_with("/can/decoded/")),
            "{topics:?}"
        );
    }
    // The CSV table has a header and one row per field plus the total.
    let csv = run_ok(&["battery", "--battery", &short(), "--no-record", "--csv"]);
    let lines: Vec<&str> = csv.lines().collect();
    assert_eq!(lines.len(), 5, "{csv}");
    assert!(
        lines[0].starts_with("point,field,cost,depth_rms_cm"),
        "{csv}"
    );
}

/// `[battery] record_decoded = true` adds the decoded channels: one decoded record per
/// received (ECU) frame, as Python's `mcap` counts them.
#[test]
fn record_decoded_adds_a_decoded_record_per_frame() {
    let dir = tempfile::tempdir().unwrap();
    let short_text = std::fs::read_to_string(short()).unwrap();
    let data = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data");
    let text = short_text
        .replace("[battery]\n", "[battery]\nrecord_decoded = true\n")
        .replace("\"../../", &format!("\"{}/../../", data.display()));
    assert!(text.contains("record_decoded = true"));
    let battery = dir.path().join("decoded.toml");
    std::fs::write(&battery, text).unwrap();
    let out_dir = dir.path().join("rec");
    let results = dir.path().join("r.json");
    run_ok(&[
        "battery",
        "--battery",
        battery.to_str().unwrap(),
        "--out-dir",
        out_dir.to_str().unwrap(),
        "--results",
        results.to_str().unwrap(),
    ]);
    let r = read_json(&results);
    let first = r["results"][0]["recording"].as_str().unwrap().to_string();
    let c = python_check(Path::new(&first));
    let topics = c["messages_per_topic"].as_object().unwrap();
    let rx = topics["/can/rx"].as_u64().unwrap();
    assert!(rx > 1000);
    // The ECU answers each tick with the hitch command and the tick's acknowledgement: every
    // rx frame is decoded, one of each per step.
    let n = |t: &str| topics.get(t).and_then(|v| v.as_u64()).unwrap_or(0);
    let steps = n("/plant/state");
    assert_eq!(
        (
            n("/can/decoded/HitchPtoCommands"),
            n("/can/decoded/HbLockstepAck")
        ),
        (steps, steps),
        "{topics:?}"
    );
    assert_eq!(2 * steps, rx, "{topics:?}");
}

/// SIGINT mid-battery: the running jobs stop at their next step, their recordings (written
/// inline: one job per core) are finalised and read in full by Python's `mcap`, the jobs not
/// started are skipped, and the results written are those of the stopped runs.
#[test]
fn sigint_mid_battery_finalises_every_recording_and_keeps_the_results() {
    let dir = tempfile::tempdir().unwrap();
    let out_dir = dir.path().join("rec");
    let results = dir.path().join("r.json");
    let battery = Path::new(env!("CARGO_MANIFEST_DIR")).join("bench-configs/battery.toml");
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let child = hitchbench()
        .args(["battery", "--battery"])
        .arg(&battery)
        .arg("--out-dir")
        .arg(&out_dir)
        .arg("--results")
        .arg(&results)
        .args(["--jobs", &cores.to_string()])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // Wait for the first recording to grow past its header, then interrupt.
    let t0 = std::time::Instant::now();
    loop {
        let grown = std::fs::read_dir(&out_dir).ok().is_some_and(|d| {
            d.flatten()
                .any(|e| e.metadata().is_ok_and(|m| m.len() > 100_000))
        });
        if grown {
            break;
        }
        assert!(
            t0.elapsed() < std::time::Duration::from_secs(30),
            "no recording grew"
        );
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    // SAFETY: plain kill(2) on our own child's pid.
    let rc = unsafe { libc::kill(child.id() as libc::pid_t, libc::SIGINT) };
    assert_eq!(rc, 0);
    let out = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{}: {stderr}", out.status);
    let r = read_json(&results);
    let done = r["results"].as_array().unwrap();
    assert!(
        !done.is_empty() && done.len() < 6,
        "{} results: {stderr}",
        done.len()
    );
    assert!(stderr.contains("stopped by signal"), "{stderr}");
    let mut files: Vec<PathBuf> = std::fs::read_dir(&out_dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    files.sort();
    assert_eq!(files.len(), done.len(), "{files:?}");
    for res in done {
        let c = python_check(Path::new(res["recording"].as_str().unwrap()));
        assert_eq!(
            c["statistics"]["channel_message_counts"],
            c["messages_per_topic"]
        );
        assert!(c["messages_per_topic"]["/plant/state"].as_u64().unwrap() > 0);
        // A stopped run says so: its end reason is not the distance.
        let end = res["end_reason"].as_str().unwrap();
        assert!(!end.starts_with("distance"), "{}: {end}", res["field"]);
    }
}

#[test]
fn tuning_lowers_the_cost_and_a_seed_repeats_it() {
    let dir = tempfile::tempdir().unwrap();
    let tune = |seed: &str, out: &Path| {
        json(&run_ok(&[
            "tune",
            "--battery",
            &short(),
            "--params",
            "draft_gain_per_ref=0.05..2,slip_gain_per_slip=0.5..5",
            "--budget",
            "12",
            "--seed",
            seed,
            "--holdout",
            "dry-to-wet",
            "--out-dir",
            out.to_str().unwrap(),
            "--json",
        ]))
    };
    let a = tune("3", &dir.path().join("a"));
    let b = tune("3", &dir.path().join("b"));
    assert_eq!(
        a["history"], b["history"],
        "the same seed must give the same search"
    );
    assert_eq!(a["history"].as_array().unwrap().len(), 12);
    assert_eq!(
        a["fields"],
        serde_json::json!(["uniform-loam", "patchy-clay"])
    );
    assert_eq!(a["holdout"]["field"], "dry-to-wet");
    let best = a["best"]["objective"].as_f64().unwrap();
    let preset = a["preset"]["objective"].as_f64().unwrap();
    assert!(
        best < preset,
        "tuned {best} not below the preset's {preset}"
    );
    // best_objective never rises along the history.
    let h: Vec<f64> = a["history"]
        .as_array()
        .unwrap()
        .iter()
        .map(|e| e["best_objective"].as_f64().unwrap())
        .collect();
    assert!(h.windows(2).all(|w| w[1] <= w[0]), "{h:?}");
    // The preset is the first evaluation: the battery's own parameters.
    assert_eq!(
        a["preset"]["params"]["draft_gain_per_ref"],
        hitchbench_ecu::EcuParams::default().draft_gain_per_ref
    );
    // The written preset, run through the battery's training fields, scores the tuned cost.
    let tuned = dir.path().join("a/tuned.toml");
    let battery = short();
    let cost = |ecu: Option<&Path>| {
        let mut args = vec![
            "battery",
            "--battery",
            battery.as_str(),
            "--no-record",
            "--json",
        ];
        let p;
        if let Some(e) = ecu {
            p = e.display().to_string();
            args.extend(["--ecu-config", p.as_str()]);
        }
        let r = json(&run_ok(&args));
        r["results"]
            .as_array()
            .unwrap()
            .iter()
            .filter(|r| r["field"] != "dry-to-wet")
            .map(|r| {
                r["cost"].as_f64().unwrap()
                    + 10.0 * r["violations"].as_array().unwrap().len() as f64
            })
            .sum::<f64>()
    };
    let with_tuned = cost(Some(&tuned));
    let with_default = cost(None);
    assert!(
        (with_tuned - best).abs() < 1e-9 * best.abs().max(1.0),
        "tuned.toml gives {with_tuned}, the search said {best}"
    );
    assert!(with_tuned < with_default, "{with_tuned} vs {with_default}");
    // History files: CSV with one row per evaluation.
    let csv = std::fs::read_to_string(dir.path().join("a/history.csv")).unwrap();
    assert_eq!(csv.lines().count(), 13);
    assert!(csv.starts_with("evaluation,draft_gain_per_ref,slip_gain_per_slip,cost"));
}

#[test]
fn bad_parameters_get_errors_listing_the_valid_names() {
    let b = short();
    let tune = |params: &str, extra: &[&str]| {
        let mut a = vec!["tune", "--battery", b.as_str(), "--params", params];
        a.extend_from_slice(extra);
        a.iter().map(|s| s.to_string()).collect::<Vec<_>>()
    };
    let battery = |extra: &[&str]| {
        let mut a = vec!["battery", "--battery", b.as_str(), "--no-record"];
        a.extend_from_slice(extra);
        a.iter().map(|s| s.to_string()).collect::<Vec<_>>()
    };
    let cases: Vec<(Vec<String>, Vec<&str>)> = vec![
        (
            tune("draft_gain=0..1", &[]),
            vec![
                "`draft_gain` is not a tunable ECU parameter",
                "draft_gain_per_ref (0 ..= 10",
                "slip_gain_per_slip",
            ],
        ),
        (
            tune("draft_gain_per_ref=1..0.5", &[]),
            vec!["lower bound must be below the upper"],
        ),
        (
            tune("draft_gain_per_ref=0..20", &[]),
            vec!["outside the range of draft_gain_per_ref: 0 ..= 10"],
        ),
        (
            tune("draft_gain_per_ref=0..x", &[]),
            vec!["`x` is not a number"],
        ),
        (
            tune("draft_gain_per_ref=0..1", &["--holdout", "moon"]),
            vec!["no field `moon`", "uniform-loam, patchy-clay"],
        ),
        (
            tune(
                "draft_gain_per_ref=0..1,slip_gain_per_slip=0..2",
                &["--budget", "2"],
            ),
            vec!["at least 3 evaluations"],
        ),
        (battery(&["--grid", "nope=0..1:3"]), vec!["valid names"]),
        (battery(&["--shard", "4/4"]), vec!["expected I/N"]),
    ];
    for (args, expected) in cases {
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        let out = run(&args);
        assert!(!out.status.success(), "{args:?} succeeded");
        let e = String::from_utf8_lossy(&out.stderr);
        for x in expected {
            assert!(e.contains(x), "{args:?}: `{x}` not in: {e}");
        }
    }
}

#[test]
fn battery_file_errors_name_file_line_and_key() {
    let text = std::fs::read_to_string(short()).unwrap();
    let base = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data");
    let case = |name: &str, from: &str, to: &str| {
        assert!(text.contains(from), "{from}");
        // Written next to the original so its relative paths hold.
        let p = base.join(format!(".{name}-{}.toml", std::process::id()));
        std::fs::write(&p, text.replacen(from, to, 1)).unwrap();
        let out = run(&["battery", "--battery", p.to_str().unwrap(), "--no-record"]);
        let _ = std::fs::remove_file(&p);
        assert!(!out.status.success());
        (p, String::from_utf8_lossy(&out.stderr).into_owned())
    };
    let (p, e) = case("unknown", "settle_s = 3.0", "settle = 3.0");
    assert!(
        e.contains(&format!("{}:", p.display())) && e.contains("unknown field `settle`"),
        "{e}"
    );
    let (_, e) = case("range", "distance_m = 60.0", "distance_m = -5.0");
    assert!(
        e.contains(":15:14:") && e.contains("`distance_m` = -5"),
        "{e}"
    );
    let (_, e) = case(
        "operator",
        "position_setpoint = 0.244, slip_limit = 0.15 }\n\n[[field]]\nname = \"patchy-clay\"",
        "position_setpoint = 1.5, slip_limit = 0.15 }\n\n[[field]]\nname = \"patchy-clay\"",
    );
    assert!(e.contains("position_setpoint") && e.contains("1.5"), "{e}");
    let (_, e) = case(
        "field",
        "battery/uniform-loam.toml",
        "battery/no-such-field.toml",
    );
    assert!(e.contains("no-such-field.toml"), "{e}");
}

/// The standard battery's heavy fields once broke the plant's Newton coupling (a spurious
/// root with the plough 2 m deep and the tractor stopped): every field must reach its
/// distance with a plausible depth (but heavy-patch, whose engine stalls by design).
#[test]
fn the_standard_battery_fields_run_to_their_distance() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let b = root.join("bench-configs/battery.toml");
    let r = json(&run_ok(&[
        "battery",
        "--battery",
        b.to_str().unwrap(),
        "--no-record",
        "--json",
    ]));
    let results = r["results"].as_array().unwrap();
    assert_eq!(results.len(), 7);
    for res in results {
        if res["field"] == "heavy-patch" {
            // Made to stall the default preset (tests/battery_engine.rs checks where).
            assert!(
                res["end_reason"]
                    .as_str()
                    .unwrap()
                    .starts_with("engine stalled"),
                "heavy-patch: {}",
                res["end_reason"]
            );
            continue;
        }
        assert!(
            res["end_reason"]
                .as_str()
                .unwrap()
                .starts_with("distance 1000 m"),
            "{}: {}",
            res["field"],
            res["end_reason"]
        );
        let dev = res["scores"]["depth_max_deviation_m"].as_f64().unwrap();
        assert!(dev < 0.26, "{}: depth deviation {dev} m", res["field"]);
    }
}

/// The cluster examples run as their schedulers would run them: the Slurm array's script per
/// task (SLURM_ARRAY_TASK_ID/COUNT) and the Kubernetes Job's entry point per pod
/// (JOB_COMPLETION_INDEX, SHARD_COUNT); the merged slices equal the unsharded run.
#[test]
fn the_slurm_and_kubernetes_examples_slice_and_merge_to_the_whole_run() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let grid = "slip_gain_per_slip=1..3:2";
    let all = json(&run_ok(&[
        "battery",
        "--battery",
        &short(),
        "--grid",
        grid,
        "--no-record",
        "--json",
    ]));
    let manifest =
        std::fs::read_to_string(root.join("deploy/kubernetes/battery-grid-job.yaml")).unwrap();
    let completions = manifest
        .lines()
        .find_map(|l| l.trim().strip_prefix("completions:"))
        .and_then(|v| v.split('#').next())
        .map(|v| v.trim().to_string())
        .unwrap();
    assert!(
        manifest.contains(&format!(
            "- name: SHARD_COUNT\n              value: \"{completions}\""
        )),
        "SHARD_COUNT must equal completions ({completions})"
    );
    for (name, script, vars) in [
        (
            "slurm",
            root.join("deploy/slurm/battery-grid.sbatch"),
            ["SLURM_ARRAY_TASK_ID", "SLURM_ARRAY_TASK_COUNT"],
        ),
        (
            "kubernetes",
            root.join("deploy/run-shard.sh"),
            ["JOB_COMPLETION_INDEX", "SHARD_COUNT"],
        ),
    ] {
        let dir = tempfile::tempdir().unwrap();
        let n = 3;
        for i in 0..n {
            let out = Command::new("bash")
                .arg(&script)
                .current_dir(root)
                .env(vars[0], i.to_string())
                .env(vars[1], n.to_string())
                .env("SLURM_SUBMIT_DIR", root)
                .env("HITCHBENCH", env!("CARGO_BIN_EXE_hitchbench"))
                .env("BATTERY", short())
                .env("GRID", grid)
                .env("RESULTS_DIR", dir.path())
                .output()
                .unwrap();
            assert!(
                out.status.success(),
                "{name} slice {i}: {}",
                String::from_utf8_lossy(&out.stderr)
            );
        }
        let mut args = vec!["merge".to_string(), "--json".to_string()];
        for i in 0..n {
            args.push(
                dir.path()
                    .join(format!("shard-{i}.json"))
                    .display()
                    .to_string(),
            );
        }
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        let merged = json(&run_ok(&args));
        assert_eq!(comparable(&merged), comparable(&all), "{name}");
    }
}

/// A tractor that cannot move (mud of cone index 60 kPa: the driven wheels spin at the traction
/// limit from the start) ends its run as `stalled` after 30 s of simulated time without
/// progress, with a `fault` event in the recording, instead of running forever.
#[test]
fn a_tractor_that_cannot_move_ends_the_run_as_stalled() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    std::fs::write(
        d.join("mud.toml"),
        "length_m = 200.0\n[base]\ncone_index_kpa = 60.0\n",
    )
    .unwrap();
    std::fs::write(
        d.join("run.toml"),
        format!(
            "[plant]\nfile = \"{}\"\n[field]\nfile = \"mud.toml\"\n[can]\nmap = \"{}\"\n",
            root.join("bench-configs/default.toml").display(),
            root.join("bench-configs/can/isobus-map.toml").display()
        ),
    )
    .unwrap();
    let out = d.join("stall.mcap");
    let r = json(&run_ok(&[
        "run",
        "--config",
        d.join("run.toml").to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--json",
    ]));
    let end = r["end_reason"].as_str().unwrap();
    assert!(
        end.starts_with("stalled:") && end.contains("traction-limited"),
        "{end}"
    );
    assert!(r["distance_m"].as_f64().unwrap() < 0.05);
    let t = r["sim_time_s"].as_f64().unwrap();
    assert!((30.0..30.1).contains(&t), "{t}");
    let inspect = run_ok(&["inspect", out.to_str().unwrap()]);
    assert!(inspect.contains("stalled"), "{inspect}");
}

/// The transport battery scores only the ride: its cost is the two ride weights times the
/// ride scores, and ride control (the run's ECU, gain 0.1) against its gain 0 (the grid)
/// lowers it.
#[test]
fn the_transport_battery_scores_the_ride_and_ride_control_lowers_it() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let b = root.join("bench-configs/battery-transport.toml");
    let r = json(&run_ok(&[
        "battery",
        "--battery",
        b.to_str().unwrap(),
        "--grid",
        "ride_control_gain_per_s=0..0.1:2",
        "--no-record",
        "--json",
    ]));
    let results = r["results"].as_array().unwrap();
    assert_eq!(results.len(), 2);
    let mut costs = Vec::new();
    for res in results {
        let s = &res["scores"];
        let pitch = s["pitch_rate_rms_rad_s"].as_f64().unwrap();
        let cab = s["cab_acceleration_rms_mps2"].as_f64().unwrap();
        let cost = res["cost"].as_f64().unwrap();
        // Weights of the file: 10 per rad/s, 1 per m/s^2; nothing else scores.
        assert!((cost - (10.0 * pitch + cab)).abs() < 1e-9, "{res}");
        assert!(pitch > 0.01 && cab > 0.1, "no ride scored: {res}");
        assert_eq!(
            s["scored_s"].as_f64(),
            Some(0.0),
            "ploughing scores started"
        );
        costs.push((
            res["params"]["ride_control_gain_per_s"].as_f64().unwrap(),
            cost,
        ));
    }
    costs.sort_by(|a, b| a.0.total_cmp(&b.0));
    assert!(
        costs[1].1 < costs[0].1,
        "ride control does not lower the cost: {costs:?}"
    );
}
