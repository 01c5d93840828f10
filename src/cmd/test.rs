//! `hitchbench test`: run test scenarios (`bench-configs/scenarios/*.toml`,
//! `hitchbench_service::scenario`), one MCAP each, print a table of verdicts, write JUnit XML
//! for CI, exit 1 on any failure.
use anyhow::{Context, Result, bail};
use hitchbench_service::battery::Shard;
use hitchbench_service::run::{ClockMode, RunOptions};
use hitchbench_service::scenario::{Scenario, ScenarioResult, junit_xml};
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};

/// The suite run when no scenario is given.
pub const DEFAULT_SUITE: &str = "bench-configs/scenarios";

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Scenario files or folders of them (`*.toml`, sorted by name); default the standard suite.
    pub scenarios: Vec<PathBuf>,
    /// SocketCAN interface: plant and emulated ECU in virtual lockstep over it, each on its own
    /// socket, one scenario at a time (bus faults need it).
    #[arg(long)]
    pub iface: Option<String>,
    /// With --iface: the emulated ECU as its own process (`hitchbench ecu --operator-stdin`,
    /// started by the bench), so an ECU reboot is SIGKILL and a new process.
    #[arg(long, requires = "iface")]
    pub ecu_process: bool,
    /// Real-time clock instead of virtual lockstep: a scenario takes its simulated time in wall
    /// time, as a real ECU on --iface (which does not answer the bench's lockstep tick) needs.
    #[arg(long)]
    pub realtime: bool,
    /// Write the verdicts as JUnit XML here (one test suite per scenario, a test case per check).
    #[arg(long)]
    pub junit: Option<PathBuf>,
    /// Scenarios run in parallel (default: the machine's cores).
    #[arg(long)]
    pub jobs: Option<usize>,
    /// Run only slice I of N (scenarios whose index in the sorted list is I modulo N).
    #[arg(long, value_name = "I/N")]
    pub shard: Option<String>,
    /// Folder of the recordings (default recordings/test-<UTC>).
    #[arg(long)]
    pub out_dir: Option<PathBuf>,
    /// Replace existing recordings and an existing --junit file.
    #[arg(long)]
    pub force: bool,
    /// Print the verdicts as JSON on stdout instead of the table.
    #[arg(long)]
    pub json: bool,
}

/// The scenario files named by `args` (folders expanded to their `*.toml`, sorted).
fn scenario_files(paths: &[PathBuf]) -> Result<Vec<PathBuf>> {
    let default = [PathBuf::from(DEFAULT_SUITE)];
    let paths = if paths.is_empty() {
        &default[..]
    } else {
        paths
    };
    let mut files = Vec::new();
    for p in paths {
        if p.is_dir() {
            let mut in_dir: Vec<PathBuf> = std::fs::read_dir(p)
                .with_context(|| format!("reading the scenario folder {}", p.display()))?
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|f| f.extension().is_some_and(|x| x == "toml") && f.is_file())
                .collect();
            in_dir.sort();
            if in_dir.is_empty() {
                bail!("{}: no scenario (*.toml) in this folder", p.display());
            }
            files.extend(in_dir);
        } else if p.exists() {
            files.push(p.clone());
        } else if p == Path::new(DEFAULT_SUITE) {
            bail!("{DEFAULT_SUITE} is not here: run from the project folder or name the scenarios");
        } else {
            bail!("{}: no such scenario file or folder", p.display());
        }
    }
    Ok(files)
}

pub fn run(args: Args) -> Result<()> {
    if args.jobs == Some(0) {
        bail!("--jobs 0: at least one");
    }
    let shard = match &args.shard {
        Some(s) => Shard::parse(s)?,
        None => Shard::default(),
    };
    let files = scenario_files(&args.scenarios)?;
    let mut scenarios = Vec::new();
    for (i, f) in files.iter().enumerate() {
        if !shard.selects(i) {
            continue;
        }
        scenarios.push(
            Scenario::from_file(f)
                .with_context(|| format!("loading the scenario {}", f.display()))?,
        );
    }
    for (i, a) in scenarios.iter().enumerate() {
        if let Some(b) = scenarios[..i].iter().find(|b| b.name == a.name) {
            bail!(
                "scenario name `{}` is used by {} and {}",
                a.name,
                b.path.display(),
                a.path.display()
            );
        }
    }
    let out_dir = args.out_dir.clone().unwrap_or_else(|| {
        let p = hitchbench_record::default_recording_path(
            Path::new("recordings"),
            "test",
            std::time::SystemTime::now(),
        );
        hitchbench_files::unique_path(&p.with_extension(""))
    });
    let inputs: Vec<PathBuf> = scenarios
        .iter()
        .flat_map(|s| {
            let mut v = s.cfg.input_files.clone();
            v.push(s.path.clone());
            v
        })
        .collect();
    let input_refs: Vec<&Path> = inputs.iter().map(PathBuf::as_path).collect();
    let outs: Vec<PathBuf> = scenarios
        .iter()
        .map(|s| out_dir.join(format!("{}.mcap", s.name)))
        .collect();
    for o in &outs {
        hitchbench_files::check_recording_output(o, &input_refs, args.force)?;
    }
    if let Some(j) = &args.junit {
        hitchbench_files::check_output(j, &input_refs, args.force)?;
    }
    std::fs::create_dir_all(&out_dir)
        .with_context(|| format!("creating the recordings folder {}", out_dir.display()))?;

    let base = RunOptions {
        clock: if args.realtime {
            ClockMode::Realtime
        } else {
            ClockMode::Lockstep
        },
        iface: args.iface.clone(),
        allow_tx: false,
        out: None,
        overwrite: args.force,
        record_inline: true,
        record_decoded: false,
        scores: None,
        rt: Default::default(),
        version: env!("CARGO_PKG_VERSION").to_string(),
        git_revision: env!("HITCHBENCH_GIT_REV").to_string(),
        stop: super::run::stop_flag()?,
        progress: None,
        hooks: Default::default(),
        ecu_process: if args.ecu_process {
            Some(std::env::current_exe().context("locating the hitchbench executable")?)
        } else {
            None
        },
        live: None,
    };
    // One bus: one scenario at a time on it.
    let threads = if args.iface.is_some() {
        1
    } else {
        args.jobs
            .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
            .clamp(1, scenarios.len().max(1))
    };
    let next = AtomicUsize::new(0);
    let results: Mutex<Vec<Option<ScenarioResult>>> = Mutex::new(vec![None; scenarios.len()]);
    let wall = std::time::Instant::now();
    std::thread::scope(|s| {
        for _ in 0..threads {
            s.spawn(|| {
                loop {
                    let i = next.fetch_add(1, Ordering::Relaxed);
                    if i >= scenarios.len() || base.stop.load(Ordering::Relaxed) {
                        break;
                    }
                    let r = scenarios[i].run(&outs[i], &base);
                    if let Ok(mut v) = results.lock() {
                        v[i] = Some(r);
                    }
                }
            });
        }
    });
    let wall_s = wall.elapsed().as_secs_f64();
    let results: Vec<ScenarioResult> = results
        .into_inner()
        .map_err(|_| anyhow::anyhow!("a scenario thread panicked"))?
        .into_iter()
        .flatten()
        .collect();
    if let Some(j) = &args.junit {
        let xml = junit_xml("hitchbench", &results);
        hitchbench_files::AtomicFile::write_all(j, &input_refs, args.force, xml.as_bytes())
            .with_context(|| format!("writing the JUnit file {}", j.display()))?;
    }
    let failed = results.iter().filter(|r| !r.passed).count();
    if args.json {
        let v = serde_json::json!({
            "passed": failed == 0 && results.len() == scenarios.len(),
            "wall_s": wall_s,
            "scenarios": results,
        });
        println!("{}", serde_json::to_string_pretty(&v)?);
    } else {
        print_table(&results, wall_s, threads);
    }
    if results.len() < scenarios.len() {
        bail!(
            "stopped by signal: {} of {} scenarios ran",
            results.len(),
            scenarios.len()
        );
    }
    if failed > 0 {
        bail!("{failed} of {} scenarios failed", results.len());
    }
    Ok(())
}

fn print_table(results: &[ScenarioResult], wall_s: f64, threads: usize) {
    let width = results
        .iter()
        .map(|r| r.name.len())
        .max()
        .unwrap_or(8)
        .max(8);
    println!(
        "{:<width$}  {:>7}  {:>7}  {:>8}  verdict",
        "scenario", "checks", "sim_s", "dist_m"
    );
    for r in results {
        let ok = r.checks.iter().filter(|c| c.passed).count();
        println!(
            "{:<width$}  {:>3}/{:<3}  {:>7.1}  {:>8.1}  {}",
            r.name,
            ok,
            r.checks.len(),
            r.sim_time_s,
            r.distance_m,
            if r.passed { "PASS" } else { "FAIL" }
        );
        if let Some(e) = &r.error {
            println!("    error: {e}");
        }
        for c in &r.checks {
            println!(
                "    {} {} [{}]: {}",
                if c.passed { "ok  " } else { "FAIL" },
                c.name,
                c.kind,
                c.evidence
            );
        }
        println!("    recording {}", r.recording);
    }
    let passed = results.iter().filter(|r| r.passed).count();
    println!(
        "{passed} of {} scenarios passed in {wall_s:.2} s wall on {threads} thread(s)",
        results.len()
    );
}
