//! Issue 12, classes 1, 2, 7 and 10 through the built binary: outputs that would destroy an
//! input are refused (SHA-256 of the input by `sha256sum` before and after), existing outputs
//! need `--force`, a recording in progress is locked, `tune` ends cleanly when interrupted and
//! on a flat objective, a closed pipe ends printing commands without a panic, a zero-speed run
//! ends, and non-regular or oversized input files are refused.
//!
//! Independent tools: `sha256sum` (coreutils) for the hashes, Python `mcap` (via
//! crates/record/tests/py/check_recording.py) for recordings, Python `json`/`tomllib`/`csv` for
//! the tuning outputs.

mod replay_common;

use replay_common::{hitchbench, python};
use serde_json::Value;
use std::io::{BufRead, BufReader};
use std::os::unix::fs::symlink;
use std::os::unix::process::ExitStatusExt;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// SHA-256 of a file by `sha256sum`.
fn sha256(p: &Path) -> String {
    let o = Command::new("sha256sum")
        .arg(p)
        .output()
        .expect("sha256sum (coreutils) runs");
    assert!(o.status.success(), "sha256sum {}", p.display());
    String::from_utf8_lossy(&o.stdout)
        .split_whitespace()
        .next()
        .unwrap_or_default()
        .to_string()
}

fn run_in(dir: &Path, args: &[&str]) -> Output {
    hitchbench()
        .current_dir(dir)
        .args(args)
        .output()
        .expect("hitchbench runs")
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// `check_recording.py MODE FILE` (Python `mcap`) as JSON.
fn py_check(mode: &str, file: &Path) -> Value {
    let o = Command::new(python())
        .arg(root().join("crates/record/tests/py/check_recording.py"))
        .arg(mode)
        .arg(file)
        .output()
        .unwrap();
    assert!(
        o.status.success(),
        "check_recording.py {}: {}",
        file.display(),
        String::from_utf8_lossy(&o.stderr)
    );
    serde_json::from_slice(&o.stdout).unwrap()
}

/// A run file using the repository's plant and map, with extra `[run]` keys.
fn run_file(dir: &Path, name: &str, run_keys: &str) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(
        &p,
        format!(
            "[run]\n{run_keys}\n[plant]\nfile = \"{}\"\n[can]\nmap = \"{}\"\n",
            root().join("bench-configs/default.toml").display(),
            root().join("bench-configs/can/isobus-map.toml").display()
        ),
    )
    .unwrap();
    p
}

/// A short recording (20 m) in `dir`.
fn recording(dir: &Path) -> PathBuf {
    let rec = dir.join("rec.mcap");
    let o = run_in(
        dir,
        &["run", "--distance-m", "20", "--out", rec.to_str().unwrap()],
    );
    assert!(o.status.success(), "{}", stderr(&o));
    rec
}

/// Every way of naming `input` again: a symlink, a hard link, `d/../d/name`, a relative path.
fn aliases(dir: &Path, input: &Path, tag: &str) -> Vec<PathBuf> {
    let sym = dir.join(format!("{tag}-symlink"));
    let _ = std::fs::remove_file(&sym);
    symlink(input, &sym).unwrap();
    let hard = dir.join(format!("{tag}-hardlink"));
    let _ = std::fs::remove_file(&hard);
    std::fs::hard_link(input, &hard).unwrap();
    let name = input.file_name().unwrap().to_str().unwrap();
    let d = dir.file_name().unwrap().to_str().unwrap();
    vec![
        sym,
        hard,
        dir.join(format!("../{d}/./{name}")),
        PathBuf::from(name), // relative to the command's folder (`dir`)
    ]
}

/// Each writing command with its output on an alias of one of its inputs is refused (exit 1,
/// "same file as the input" naming both) and leaves every input's SHA-256 unchanged.
#[test]
fn in_place_outputs_through_symlinks_hard_links_and_other_spellings_are_refused() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().canonicalize().unwrap();
    let rec = recording(&dir);
    let cfg = run_file(&dir, "run.toml", "distance_m = 2.0");
    let field = dir.join("field.toml");
    std::fs::write(&field, "length_m = 50.0\n[base]\ncone_index_kpa = 800.0\n").unwrap();
    // A TOML field whose table is a CSV file: the CSV is an input as well.
    let table = dir.join("table.csv");
    std::fs::write(&table, "distance_m,cone_index_kpa\n0,800\n50,900\n").unwrap();
    let field_csv = dir.join("field-csv.toml");
    std::fs::write(&field_csv, "csv = \"table.csv\"\n").unwrap();
    let inputs = [
        rec.clone(),
        cfg.clone(),
        field.clone(),
        table.clone(),
        field_csv.clone(),
    ];
    let before: Vec<String> = inputs.iter().map(|p| sha256(p)).collect();
    let r = rec.to_str().unwrap().to_string();
    type Case = (&'static str, Box<dyn Fn(&str) -> Vec<String>>, PathBuf);
    let cases: Vec<Case> = vec![
        (
            "export candump",
            Box::new({
                let r = r.clone();
                move |o: &str| {
                    vec![
                        "export".into(),
                        r.clone(),
                        "--format".into(),
                        "candump".into(),
                        "--out".into(),
                        o.into(),
                    ]
                }
            }),
            rec.clone(),
        ),
        (
            "export csv",
            Box::new({
                let r = r.clone();
                move |o: &str| {
                    vec![
                        "export".into(),
                        r.clone(),
                        "--format".into(),
                        "csv".into(),
                        "--out".into(),
                        o.into(),
                        "--force".into(),
                    ]
                }
            }),
            rec.clone(),
        ),
        (
            "resim --out",
            Box::new({
                let r = r.clone();
                move |o: &str| {
                    vec![
                        "resim".into(),
                        r.clone(),
                        "--out".into(),
                        o.into(),
                        "--force".into(),
                    ]
                }
            }),
            rec.clone(),
        ),
        (
            "replay --dry-run --record",
            Box::new({
                let r = r.clone();
                move |o: &str| {
                    vec![
                        "replay".into(),
                        r.clone(),
                        "--dry-run".into(),
                        "--record".into(),
                        o.into(),
                    ]
                }
            }),
            rec.clone(),
        ),
        (
            "recover",
            Box::new({
                let r = r.clone();
                move |o: &str| vec!["recover".into(), r.clone(), o.into(), "--force".into()]
            }),
            rec.clone(),
        ),
        (
            "run --field-from X --out X",
            Box::new({
                let r = r.clone();
                move |o: &str| {
                    vec![
                        "run".into(),
                        "--field-from".into(),
                        r.clone(),
                        "--distance-m".into(),
                        "1".into(),
                        "--out".into(),
                        o.into(),
                        "--force".into(),
                    ]
                }
            }),
            rec.clone(),
        ),
        (
            "run --config F --out F",
            Box::new({
                let c = cfg.to_str().unwrap().to_string();
                move |o: &str| {
                    vec![
                        "run".into(),
                        "--config".into(),
                        c.clone(),
                        "--out".into(),
                        o.into(),
                        "--force".into(),
                    ]
                }
            }),
            cfg.clone(),
        ),
        (
            "run --field F --out F",
            Box::new({
                let f = field.to_str().unwrap().to_string();
                move |o: &str| {
                    vec![
                        "run".into(),
                        "--field".into(),
                        f.clone(),
                        "--distance-m".into(),
                        "1".into(),
                        "--out".into(),
                        o.into(),
                        "--force".into(),
                    ]
                }
            }),
            field.clone(),
        ),
        (
            "run --field F.toml (csv = T) --out T",
            Box::new({
                let f = field_csv.to_str().unwrap().to_string();
                move |o: &str| {
                    vec![
                        "run".into(),
                        "--field".into(),
                        f.clone(),
                        "--distance-m".into(),
                        "1".into(),
                        "--out".into(),
                        o.into(),
                        "--force".into(),
                    ]
                }
            }),
            table.clone(),
        ),
    ];
    for (k, (what, args, input)) in cases.iter().enumerate() {
        for alias in aliases(&dir, input, &format!("c{k}")) {
            let a = args(alias.to_str().unwrap());
            let a: Vec<&str> = a.iter().map(String::as_str).collect();
            let o = run_in(&dir, &a);
            let e = stderr(&o);
            assert_eq!(
                o.status.code(),
                Some(1),
                "{what} with output {}: {e}",
                alias.display()
            );
            assert!(
                e.contains("is the same file as the input") && !e.contains("panicked"),
                "{what} with output {}: {e}",
                alias.display()
            );
            let now: Vec<String> = inputs.iter().map(|p| sha256(p)).collect();
            assert_eq!(
                now,
                before,
                "{what} through {} changed an input",
                alias.display()
            );
        }
    }
    // The recording is still a complete MCAP (Python `mcap`).
    let c = py_check("full", &rec);
    assert_eq!(c["invalid_count"], 0, "{}", c["invalid"]);
}

/// An existing output is refused without --force (and kept as it was), replaced with it; no
/// temporary file is left in the folder.
#[test]
fn an_existing_output_is_refused_without_force_and_replaced_with_it() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let rec = recording(dir);
    let out = dir.join("plant.csv");
    std::fs::write(&out, "keep me\n").unwrap();
    let base = [
        "export",
        rec.to_str().unwrap(),
        "--format",
        "csv",
        "--out",
        out.to_str().unwrap(),
    ];
    let o = run_in(dir, &base);
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("exists; pass --force"),
        "{}",
        stderr(&o)
    );
    assert_eq!(std::fs::read_to_string(&out).unwrap(), "keep me\n");
    let mut forced = base.to_vec();
    forced.push("--force");
    let o = run_in(dir, &forced);
    assert!(o.status.success(), "{}", stderr(&o));
    // Python's csv reads it: a header with log_time_s and one row per /plant/state message.
    let py = Command::new(python())
        .args([
            "-c",
            "import csv,sys; r=list(csv.reader(open(sys.argv[1]))); print(r[0][0], len(r)-1)",
        ])
        .arg(&out)
        .output()
        .unwrap();
    let s = String::from_utf8_lossy(&py.stdout);
    let mut it = s.split_whitespace();
    assert_eq!(it.next(), Some("log_time_s"), "{s}");
    let rows: u64 = it.next().unwrap().parse().unwrap();
    let states = py_check("full", &rec)["messages_per_topic"]["/plant/state"]
        .as_u64()
        .unwrap();
    assert_eq!(rows, states);
    let names: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert!(
        !names
            .iter()
            .any(|n| n.ends_with(".tmp") || n.ends_with(".partial")),
        "{names:?}"
    );
    // A recording's --out too: refused without --force, replaced with it.
    let o = run_in(
        dir,
        &["run", "--distance-m", "1", "--out", rec.to_str().unwrap()],
    );
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("exists; pass --force"),
        "{}",
        stderr(&o)
    );
}

/// Default, timestamped recording names never collide: two runs in the same second get two
/// files.
#[test]
fn default_recording_names_never_collide() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    for _ in 0..2 {
        let o = run_in(dir, &["run", "--distance-m", "1"]);
        assert!(o.status.success(), "{}", stderr(&o));
    }
    let mut names: Vec<String> = std::fs::read_dir(dir.join("recordings"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    assert_eq!(names.len(), 2, "{names:?}");
    for n in &names {
        let c = py_check("full", &dir.join("recordings").join(n));
        assert_eq!(c["invalid_count"], 0);
    }
}

/// Two runs with one --out: while the first writes (`<out>.partial`, locked), the second fails
/// naming the lock and touches nothing; the first's file then reads fully with Python `mcap`.
#[test]
fn a_second_run_with_the_same_out_fails_while_the_first_writes() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let out = dir.join("shared.mcap");
    let partial = dir.join("shared.mcap.partial");
    let mut first = hitchbench()
        .current_dir(dir)
        .args(["run", "--realtime", "--duration-s", "4", "--out"])
        .arg(&out)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let t = Instant::now();
    while std::fs::metadata(&partial).map_or(0, |m| m.len()) < 4096 {
        assert!(
            t.elapsed() < Duration::from_secs(30),
            "first run never started"
        );
        assert!(first.try_wait().unwrap().is_none(), "first run ended early");
        std::thread::sleep(Duration::from_millis(20));
    }
    for force in [false, true] {
        let mut args = vec!["run", "--distance-m", "1", "--out", out.to_str().unwrap()];
        if force {
            args.push("--force");
        }
        let o = run_in(dir, &args);
        assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
        assert!(
            stderr(&o).contains("is locked: another process is writing"),
            "{}",
            stderr(&o)
        );
    }
    let o = first.wait_with_output().unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(!partial.exists());
    let c = py_check("full", &out);
    assert_eq!(c["invalid_count"], 0, "{}", c["invalid"]);
    assert_eq!(
        c["statistics"]["channel_message_counts"],
        c["messages_per_topic"]
    );
    assert!(c["messages_per_topic"]["/plant/state"].as_u64().unwrap() > 100);
}

/// A one-field battery of `distance_m` at `speed_mps` on the repository's uniform loam.
fn small_battery(dir: &Path, distance_m: f64, speed_mps: f64) -> PathBuf {
    let p = dir.join("small-battery.toml");
    std::fs::write(
        &p,
        format!(
            "[battery]\nname = \"small\"\nrun = \"{}\"\n[scores]\nsettle_s = 1.0\n\
             [[field]]\nname = \"loam\"\nfile = \"{}\"\ntests = \"t\"\ndistance_m = {distance_m}\n\
             wheel_speed_mps = {speed_mps}\ntarget_depth_m = 0.25\n\
             operator = {{ mode = \"draft\", position_setpoint = 0.244, slip_limit = 0.15 }}\n",
            root().join("bench-configs/runs/default.toml").display(),
            root()
                .join("bench-configs/battery/uniform-loam.toml")
                .display()
        ),
    )
    .unwrap();
    p
}

/// The tuning outputs read by Python (json, tomllib, csv): (evaluations in history.json, rows
/// of history.csv, outcome.json's `ended`).
fn tune_outputs(out_dir: &Path) -> (usize, usize, String) {
    let py = Command::new(python())
        .args([
            "-c",
            "import csv,json,sys,tomllib,os; d=sys.argv[1]\n\
             h=json.load(open(os.path.join(d,'history.json')))\n\
             o=json.load(open(os.path.join(d,'outcome.json')))\n\
             tomllib.load(open(os.path.join(d,'tuned.toml'),'rb'))\n\
             rows=list(csv.reader(open(os.path.join(d,'history.csv'))))\n\
             print(len(h), len(rows)-1, o['ended'])",
        ])
        .arg(out_dir)
        .output()
        .unwrap();
    assert!(
        py.status.success(),
        "{}",
        String::from_utf8_lossy(&py.stderr)
    );
    let s = String::from_utf8_lossy(&py.stdout).trim().to_string();
    let (h, rest) = s.split_once(' ').unwrap();
    let (c, ended) = rest.split_once(' ').unwrap();
    (h.parse().unwrap(), c.parse().unwrap(), ended.to_string())
}

/// A flat objective (the transport position does not matter while ploughing) used to panic in
/// Nelder-Mead's init (`unwrap` of the cost once the budget was spent): now it ends at the
/// budget, exit 0, with every output readable.
#[test]
fn tune_on_a_flat_objective_ends_at_the_budget_with_its_outputs() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let battery = small_battery(dir, 15.0, 2.5);
    let out_dir = dir.join("tune");
    let o = run_in(
        dir,
        &[
            "tune",
            "--battery",
            battery.to_str().unwrap(),
            "--params",
            "transport_position=0.5..1",
            "--budget",
            "4",
            "--jobs",
            "1",
            "--out-dir",
            out_dir.to_str().unwrap(),
        ],
    );
    let e = stderr(&o);
    assert!(o.status.success(), "{}: {e}", o.status);
    assert!(!e.contains("panicked"), "{e}");
    let (h, rows, ended) = tune_outputs(&out_dir);
    assert_eq!(h, 4, "the budget counts every evaluation");
    assert_eq!(rows, 4);
    assert!(ended.starts_with("budget"), "{ended}");
    // Flat: every evaluation has the preset's objective.
    let hist: Value =
        serde_json::from_str(&std::fs::read_to_string(out_dir.join("history.json")).unwrap())
            .unwrap();
    let first = hist[0]["objective"].as_f64().unwrap();
    for e in hist.as_array().unwrap() {
        assert_eq!(e["objective"].as_f64().unwrap(), first, "{e}");
    }
}

/// SIGINT after the first evaluations: `tune` ends with exit 0 and writes what it evaluated
/// (history, the best preset so far, the outcome saying it was stopped).
#[test]
fn tune_interrupted_writes_what_was_evaluated_and_exits_0() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let battery = small_battery(dir, 40.0, 2.5);
    let out_dir = dir.join("tune");
    let mut child = hitchbench()
        .current_dir(dir)
        .args([
            "--log",
            "hitchbench=debug",
            "tune",
            "--battery",
            battery.to_str().unwrap(),
            "--params",
            "draft_gain_per_ref=0.1..2,slip_gain_per_slip=0.5..6",
            "--budget",
            "500",
            "--jobs",
            "1",
            "--out-dir",
            out_dir.to_str().unwrap(),
        ])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut lines = BufReader::new(child.stderr.take().unwrap()).lines();
    let mut seen = 0;
    let mut log = String::new();
    while seen < 2 {
        let Some(Ok(line)) = lines.next() else {
            panic!("tune ended before two evaluations: {log}");
        };
        // (tracing colours the field names, so match the target and a field name apart)
        if line.contains("cmd::tune") && line.contains("objective") {
            seen += 1;
        }
        log.push_str(&line);
        log.push('\n');
    }
    // SAFETY: plain kill(2) on our own child's pid.
    assert_eq!(
        unsafe { libc::kill(child.id() as libc::pid_t, libc::SIGINT) },
        0
    );
    for l in lines.map_while(Result::ok) {
        log.push_str(&l);
        log.push('\n');
    }
    let status = child.wait().unwrap();
    assert!(status.success(), "{status}: {log}");
    assert!(!log.contains("panicked"), "{log}");
    let (h, rows, ended) = tune_outputs(&out_dir);
    assert!((2..500).contains(&h), "{h} evaluations");
    assert_eq!(rows, h);
    assert_eq!(ended, "stopped by signal");
}

/// A pipe whose reading end is already closed: every write of the child gets EPIPE/SIGPIPE.
fn closed_pipe() -> Stdio {
    let mut fds = [0; 2];
    // SAFETY: pipe(2) fills two descriptors we then own.
    assert_eq!(unsafe { libc::pipe(fds.as_mut_ptr()) }, 0);
    // SAFETY: closing our own read end; the write end becomes the child's stdout.
    unsafe { libc::close(fds[0]) };
    // SAFETY: fds[1] is an open descriptor owned by nobody else.
    Stdio::from(unsafe { <std::fs::File as std::os::fd::FromRawFd>::from_raw_fd(fds[1]) })
}

/// `inspect REC | head -1` and the other printing commands end quietly on a closed pipe: no
/// panic, no backtrace; the status is the shell's usual one (killed by SIGPIPE) or success.
#[test]
fn printing_commands_end_quietly_on_a_closed_pipe() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let rec = recording(dir);
    let r = rec.to_str().unwrap();
    let cmds: Vec<Vec<&str>> = vec![
        vec!["inspect", r],
        vec!["inspect", r, "--json"],
        vec!["export", r, "--format", "candump"],
        vec!["export", r, "--format", "csv"],
        vec!["replay", r, "--dry-run"],
        vec!["resim", r],
        vec!["operating-point", "--depth-m", "0.25", "--speed-kmh", "7"],
        vec!["run", "--distance-m", "1", "--out", "p.mcap", "--force"],
    ];
    for c in cmds {
        let o = hitchbench()
            .current_dir(dir)
            .env("RUST_BACKTRACE", "1")
            .args(&c)
            .stdout(closed_pipe())
            .stderr(Stdio::piped())
            .output()
            .unwrap();
        let e = stderr(&o);
        assert!(
            !e.contains("panicked") && !e.contains("stack backtrace"),
            "{c:?}: {e}"
        );
        assert!(
            o.status.success() || o.status.signal() == Some(libc::SIGPIPE),
            "{c:?}: {} {e}",
            o.status
        );
    }
}

/// `wheel_speed_mps = 0` without distance or duration used to run forever: it ends as stalled
/// after 30 s of simulated time; a battery with such a field finishes.
#[test]
fn a_zero_speed_run_ends_as_stalled_and_a_battery_with_one_finishes() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let cfg = run_file(dir, "still.toml", "wheel_speed_mps = 0.0");
    let out = dir.join("still.mcap");
    let o = Command::new("timeout")
        .args([
            "120",
            env!("CARGO_BIN_EXE_hitchbench"),
            "run",
            "--json",
            "--config",
        ])
        .arg(&cfg)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}: {}", o.status, stderr(&o));
    let r: Value = serde_json::from_slice(&o.stdout).unwrap();
    let end = r["end_reason"].as_str().unwrap();
    assert!(end.starts_with("stalled:"), "{end}");
    let t = r["sim_time_s"].as_f64().unwrap();
    assert!((30.0..30.1).contains(&t), "{t}");
    assert_eq!(r["distance_m"].as_f64().unwrap(), 0.0);

    let battery = small_battery(dir, 100.0, 0.0);
    let o = Command::new("timeout")
        .args([
            "120",
            env!("CARGO_BIN_EXE_hitchbench"),
            "battery",
            "--json",
            "--no-record",
            "--battery",
        ])
        .arg(&battery)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}: {}", o.status, stderr(&o));
    let r: Value = serde_json::from_slice(&o.stdout).unwrap();
    let end = r["results"][0]["end_reason"].as_str().unwrap();
    assert!(end.starts_with("stalled:"), "{end}");
}

/// `/dev/zero`, a directory and a FIFO as a configuration are refused at once, naming the
/// path and what it is; a file over `--max-input-mib` is refused naming its size.
#[test]
fn non_regular_and_oversized_input_files_are_refused() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let fifo = dir.join("fifo.toml");
    let c = std::ffi::CString::new(fifo.to_str().unwrap()).unwrap();
    // SAFETY: a valid NUL-terminated path.
    assert_eq!(unsafe { libc::mkfifo(c.as_ptr(), 0o600) }, 0);
    let d = dir.to_str().unwrap().to_string();
    let f = fifo.to_str().unwrap().to_string();
    let cases: Vec<(Vec<&str>, &str, &str)> = vec![
        (
            vec!["run", "--config", "/dev/zero"],
            "/dev/zero",
            "character device",
        ),
        (vec!["run", "--config", &d], &d, "directory"),
        (vec!["run", "--config", &f], &f, "FIFO"),
        (
            vec!["run", "--field", "/dev/zero"],
            "/dev/zero",
            "character device",
        ),
        (
            vec!["battery", "--battery", "/dev/zero"],
            "/dev/zero",
            "character device",
        ),
        (
            vec![
                "operating-point",
                "--config",
                "/dev/zero",
                "--depth-m",
                "0.2",
                "--speed-kmh",
                "7",
            ],
            "/dev/zero",
            "character device",
        ),
    ];
    for (args, path, kind) in cases {
        let t = Instant::now();
        let o = Command::new("timeout")
            .arg("30")
            .arg(env!("CARGO_BIN_EXE_hitchbench"))
            .args(&args)
            .output()
            .unwrap();
        let e = stderr(&o);
        assert_eq!(o.status.code(), Some(1), "{args:?}: {e}");
        assert!(e.contains(path) && e.contains(kind), "{args:?}: {e}");
        assert!(
            t.elapsed() < Duration::from_secs(20),
            "{args:?} took {:?}",
            t.elapsed()
        );
    }
    let big = dir.join("big.toml");
    let mut text = String::from("[run]\n");
    while text.len() <= 2 << 20 {
        text.push_str("# padding padding padding padding padding padding padding padding\n");
    }
    std::fs::write(&big, &text).unwrap();
    let o = run_in(
        dir,
        &[
            "--max-input-mib",
            "1",
            "run",
            "--config",
            big.to_str().unwrap(),
        ],
    );
    let e = stderr(&o);
    assert_eq!(o.status.code(), Some(1), "{e}");
    assert!(
        e.contains(big.to_str().unwrap())
            && e.contains(&format!(
                "{} bytes, over the input size limit of 1 MiB",
                text.len()
            )),
        "{e}"
    );
}

/// `replay --dry-run --loop 4294967295` used to abort allocating the schedule: now a clear
/// error naming the limit.
#[test]
fn a_huge_loop_count_is_refused_with_a_clear_error() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let rec = recording(dir);
    let o = run_in(
        dir,
        &[
            "replay",
            rec.to_str().unwrap(),
            "--dry-run",
            "--loop",
            "4294967295",
        ],
    );
    let e = stderr(&o);
    assert_eq!(o.status.code(), Some(1), "{e}");
    assert!(
        e.contains("4294967295 loops of") && e.contains("over the limit of 10000000"),
        "{e}"
    );
}
