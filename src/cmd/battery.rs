//! `hitchbench battery` (run the virtual field test battery, or a slice of it, optionally over
//! a parameter grid) and `hitchbench merge` (combine the slices' result files).
use anyhow::{Context, Result, bail};
use hitchbench_ecu::EcuConfig;
use hitchbench_service::battery::{
    Battery, BatteryResults, Grid, JobOptions, PointTotals, Shard, all_jobs, merge, run_jobs,
};
use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// The battery used when `--battery` is not given.
pub const DEFAULT_BATTERY: &str = "bench-configs/battery.toml";

/// The arguments `battery` and `tune` share: which battery, which preset, how many threads.
#[derive(Debug, clap::Args)]
pub struct BatterySel {
    /// Battery file.
    #[arg(long, default_value = DEFAULT_BATTERY)]
    pub battery: PathBuf,
    /// ECU preset under test (replaces the battery's; each field's operator settings apply on top).
    #[arg(long)]
    pub ecu_config: Option<PathBuf>,
    /// Runs in parallel (default: the machine's cores).
    #[arg(long)]
    pub jobs: Option<usize>,
}

impl BatterySel {
    /// Loads the battery with `--ecu-config` applied; checks `--jobs`.
    pub fn load(&self) -> Result<Battery> {
        if self.jobs == Some(0) {
            bail!("--jobs 0: at least one");
        }
        load_battery(&self.battery, self.ecu_config.as_ref())
    }

    /// Worker threads: `--jobs` or the machine's cores.
    pub fn threads(&self) -> usize {
        self.jobs
            .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
            .max(1)
    }
}

#[derive(Debug, clap::Args)]
pub struct Args {
    #[command(flatten)]
    pub sel: BatterySel,
    /// Print the results as JSON on stdout instead of the table.
    #[arg(long)]
    pub json: bool,
    /// Print the table as CSV on stdout instead.
    #[arg(long, conflicts_with = "json")]
    pub csv: bool,
    /// Write the results JSON to this file as well (what `hitchbench merge` reads).
    #[arg(long)]
    pub results: Option<PathBuf>,
    /// Folder of the recordings, one MCAP per run (default recordings/battery-<name>-<UTC>).
    #[arg(long)]
    pub out_dir: Option<PathBuf>,
    /// Replace existing recordings in --out-dir and an existing --results file.
    #[arg(long)]
    pub force: bool,
    /// Do not record the runs.
    #[arg(long, conflicts_with = "out_dir")]
    pub no_record: bool,
    /// Run only slice I of N (jobs whose index is I modulo N): `--shard $(JOB_COMPLETION_INDEX)/N`
    /// in a Kubernetes Indexed Job, `--shard $SLURM_ARRAY_TASK_ID/$SLURM_ARRAY_TASK_COUNT` in Slurm.
    #[arg(long, value_name = "I/N")]
    pub shard: Option<String>,
    /// A parameter grid: NAME=LO..HI:N,... (N values per parameter; every field at every point).
    #[arg(long, value_name = "SPEC")]
    pub grid: Option<String>,
    /// Write an HTML report of the results at the end (default: report.html in the
    /// recordings' folder, or --results with `.html`) and print its path.
    #[arg(long, value_name = "FILE")]
    pub report: Option<Option<PathBuf>>,
}

#[derive(Debug, clap::Args)]
pub struct MergeArgs {
    /// Result files of the slices (`hitchbench battery --shard I/N --results F`).
    #[arg(required = true)]
    pub files: Vec<PathBuf>,
    /// Print the merged results as JSON.
    #[arg(long)]
    pub json: bool,
    /// Print the table as CSV.
    #[arg(long, conflicts_with = "json")]
    pub csv: bool,
    /// Write the merged results JSON to this file.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Replace an existing --out file.
    #[arg(long)]
    pub force: bool,
}

/// Loads the battery and applies `--ecu-config`.
pub fn load_battery(path: &Path, ecu_config: Option<&PathBuf>) -> Result<Battery> {
    let mut b = Battery::from_file(path).with_context(|| {
        if path == Path::new(DEFAULT_BATTERY) && !path.exists() {
            format!(
                "loading the battery: {DEFAULT_BATTERY} is not here (run from the project folder or give --battery F)"
            )
        } else {
            format!("loading the battery {}", path.display())
        }
    })?;
    if let Some(e) = ecu_config {
        let cfg = EcuConfig::from_file(e)
            .with_context(|| format!("loading the ECU preset {}", e.display()))?;
        b.set_ecu_preset(cfg, e.display().to_string())?;
    }
    Ok(b)
}

/// A job progress bar on stderr when it is a terminal.
pub fn job_bar(total: usize, what: &str) -> Option<indicatif::ProgressBar> {
    if !std::io::stderr().is_terminal() {
        return None;
    }
    let bar = indicatif::ProgressBar::new(total as u64);
    if let Ok(style) = indicatif::ProgressStyle::with_template(&format!(
        "{{spinner}} [{{elapsed_precise}}] {{bar:40}} {{pos}}/{{len}} {what} {{msg}}"
    )) {
        bar.set_style(style);
    }
    Some(bar)
}

pub fn run(args: Args) -> Result<()> {
    let battery = args.sel.load()?;
    let grid = match &args.grid {
        Some(g) => Grid::parse(g)?,
        None => Grid::default(),
    };
    let shard = match &args.shard {
        Some(s) => Shard::parse(s)?,
        None => Shard::default(),
    };
    let jobs: Vec<_> = all_jobs(battery.fields.len(), grid.len())
        .into_iter()
        .filter(|j| shard.selects(j.index))
        .collect();
    let out_dir = if args.no_record {
        None
    } else {
        Some(args.out_dir.clone().unwrap_or_else(|| {
            let p = hitchbench_record::default_recording_path(
                Path::new("recordings"),
                &format!("battery-{}", battery.name),
                std::time::SystemTime::now(),
            );
            hitchbench_files::unique_path(&p.with_extension(""))
        }))
    };
    // Every output checked before the first run: none is an input, none exists without --force.
    let mut inputs = battery.input_files();
    inputs.extend(args.sel.ecu_config.iter().cloned());
    let inputs: Vec<&Path> = inputs.iter().map(PathBuf::as_path).collect();
    if let Some(d) = &out_dir {
        for j in &jobs {
            hitchbench_files::check_recording_output(
                &battery.recording_path(d, j),
                &inputs,
                args.force,
            )?;
        }
    }
    if let Some(p) = &args.results {
        hitchbench_files::check_output(p, &inputs, args.force)?;
    }
    let report = args.report.clone().map(|r| {
        r.unwrap_or_else(|| match (&out_dir, &args.results) {
            (_, Some(p)) => p.with_extension("html"),
            (Some(d), None) => d.join("report.html"),
            (None, None) => PathBuf::from(format!("battery-{}-report.html", battery.name)),
        })
    });
    if let Some(r) = &report {
        hitchbench_files::check_output(r, &inputs, args.force)?;
    }
    let bar = job_bar(jobs.len(), "runs");
    let b = bar.clone();
    let opts = JobOptions {
        jobs: args.sel.threads(),
        out_dir: out_dir.clone(),
        overwrite: args.force,
        version: env!("CARGO_PKG_VERSION").to_string(),
        git_revision: env!("HITCHBENCH_GIT_REV").to_string(),
        stop: super::run::stop_flag()?,
        progress: b.map(|b| {
            Arc::new(move |done: usize, _total: usize| b.set_position(done as u64))
                as Arc<dyn Fn(usize, usize) + Send + Sync>
        }),
    };
    let wall = std::time::Instant::now();
    let results = run_jobs(&battery, &jobs, &|p| grid.point(p), &opts)?;
    let wall_s = wall.elapsed().as_secs_f64();
    if let Some(b) = bar {
        b.finish_and_clear();
    }
    let res = BatteryResults::new(&battery, &grid, shard, results);
    if res.results.len() != jobs.len() {
        tracing::warn!(
            "stopped by signal: {} of {} runs done",
            res.results.len(),
            jobs.len()
        );
    }
    if let Some(p) = &args.results {
        write_json(p, &res, &inputs, args.force)?;
    }
    print_results(&res, args.json, args.csv)?;
    if let Some(r) = &report {
        let source = args.results.clone().unwrap_or_else(|| battery.path.clone());
        super::report::after_battery(&res, &source, r, args.force, args.json || args.csv)?;
    }
    if !args.json && !args.csv {
        println!(
            "{} runs in {wall_s:.2} s wall on {} threads{}",
            res.results.len(),
            opts.jobs,
            out_dir
                .map(|d| format!(", recordings in {}", d.display()))
                .unwrap_or_default()
        );
    }
    Ok(())
}

pub fn run_merge(args: MergeArgs) -> Result<()> {
    let mut parts = Vec::new();
    for f in &args.files {
        let text = hitchbench_files::read_to_string(f)
            .with_context(|| format!("reading {}", f.display()))?;
        let r: BatteryResults = serde_json::from_str(&text).with_context(|| {
            format!(
                "{}: not a battery results file (from `hitchbench battery --results F`)",
                f.display()
            )
        })?;
        parts.push((f.display().to_string(), r));
    }
    let inputs: Vec<&Path> = args.files.iter().map(PathBuf::as_path).collect();
    if let Some(p) = &args.out {
        hitchbench_files::check_output(p, &inputs, args.force)?;
    }
    let merged = merge(parts)?;
    if let Some(p) = &args.out {
        write_json(p, &merged, &inputs, args.force)?;
    }
    print_results(&merged, args.json, args.csv)
}

/// Writes the results JSON (temporary file + rename; not over an input, not over an existing
/// file without `force`).
fn write_json(path: &Path, r: &BatteryResults, inputs: &[&Path], force: bool) -> Result<()> {
    let text = serde_json::to_string_pretty(r)? + "\n";
    hitchbench_files::AtomicFile::write_all(path, inputs, force, text.as_bytes())?;
    Ok(())
}

/// The score columns of the table: (header, value, format as).
type Column = (
    &'static str,
    fn(&hitchbench_service::scores::Scores) -> f64,
    u8,
);

const COLUMNS: &[Column] = &[
    ("depth_rms_cm", |s| s.depth_rms_error_m * 100.0, 2),
    ("depth_maxdev_cm", |s| s.depth_max_deviation_m * 100.0, 2),
    ("out_of_band_s", |s| s.depth_outside_band_s, 1),
    ("slip_mean_%", |s| s.slip_mean * 100.0, 2),
    ("slip_max_%", |s| s.slip_max * 100.0, 2),
    ("slip>limit_s", |s| s.slip_time_above_limit_s, 1),
    ("draft_std_kN", |s| s.draft_std_n / 1e3, 2),
    ("MJ/ha", |s| s.energy_per_ha_j / 1e6, 1),
    ("valve", |s| s.valve_activity, 2),
    ("tl_s", |s| s.traction_limited_s, 2),
    ("ecu_faults", |s| s.ecu_faults as f64, 0),
    (
        "pitch_rms_deg/s",
        |s| s.pitch_rate_rms_rad_s.to_degrees(),
        2,
    ),
    ("cab_rms_m/s2", |s| s.cab_acceleration_rms_mps2, 2),
    // Engine scores: `-` without an engine (prescribed wheel speed).
    (
        "droop_mean_%",
        |s| s.engine_droop_mean.map_or(f64::NAN, |d| d * 100.0),
        2,
    ),
    (
        "droop_max_%",
        |s| s.engine_droop_max.map_or(f64::NAN, |d| d * 100.0),
        2,
    ),
    ("stalls", |s| s.engine_stalls as f64, 0),
    ("lost_m", |s| s.stall_distance_lost_m, 1),
];

/// A number with `digits` decimals; NaN (an absent score) as `-`.
fn fmt(v: f64, digits: u8) -> String {
    if v.is_nan() {
        "-".to_string()
    } else {
        format!("{v:.*}", digits as usize)
    }
}

fn params_label(p: &std::collections::BTreeMap<String, f64>) -> String {
    p.iter()
        .map(|(k, v)| format!("{k}={v}"))
        .collect::<Vec<_>>()
        .join(" ")
}

/// Prints the per-field table and the totals (text, CSV or JSON).
pub fn print_results(r: &BatteryResults, json: bool, csv: bool) -> Result<()> {
    if json {
        println!("{}", serde_json::to_string_pretty(r)?);
        return Ok(());
    }
    let mut rows: Vec<Vec<String>> = Vec::new();
    let mut header = vec!["point".to_string(), "field".to_string(), "cost".to_string()];
    header.extend(COLUMNS.iter().map(|c| c.0.to_string()));
    header.push("violations".into());
    let row = |point: String, field: String, cost: f64, s: &_, viol: String| {
        let mut v = vec![point, field, fmt(cost, 3)];
        v.extend(COLUMNS.iter().map(|c| fmt((c.1)(s), c.2)));
        v.push(viol);
        v
    };
    for j in &r.results {
        let viol = j
            .violations
            .iter()
            .map(|v| match v.at_m {
                Some(at) => format!("{} at {at:.1} m", v.rule),
                None => format!("{} {:.1}s>{:.1}s", v.rule, v.value_s, v.limit_s),
            })
            .collect::<Vec<_>>()
            .join("; ");
        rows.push(row(
            j.point.to_string(),
            j.field.clone(),
            j.cost,
            &j.scores,
            viol,
        ));
    }
    let totals: &[PointTotals] = &r.totals;
    for t in totals {
        rows.push(row(
            t.point.to_string(),
            format!("TOTAL ({} fields)", t.fields),
            t.cost,
            &t.scores,
            t.violations.to_string(),
        ));
    }
    if csv {
        let mut w = csv::Writer::from_writer(std::io::stdout());
        w.write_record(&header)?;
        for row in &rows {
            w.write_record(row)?;
        }
        w.flush()?;
        return Ok(());
    }
    println!(
        "battery {} ({} of {} jobs{}), hash {}",
        r.battery,
        r.results.len(),
        r.jobs_total,
        if r.shard.count > 1 {
            format!(", slice {}/{}", r.shard.index, r.shard.count)
        } else {
            String::new()
        },
        r.battery_hash.get(..12).unwrap_or("")
    );
    if !r.grid.is_empty() {
        for t in totals {
            println!("  point {}: {}", t.point, params_label(&t.params));
        }
    }
    let widths: Vec<usize> = (0..header.len())
        .map(|c| {
            std::iter::once(&header)
                .chain(rows.iter())
                .map(|r| r.get(c).map_or(0, |s| s.chars().count()))
                .max()
                .unwrap_or(0)
        })
        .collect();
    let line = |r: &Vec<String>| {
        r.iter()
            .zip(&widths)
            .enumerate()
            .map(|(i, (s, w))| {
                if i == 1 || i + 1 == r.len() {
                    format!("{s:<w$}")
                } else {
                    format!("{s:>w$}")
                }
            })
            .collect::<Vec<_>>()
            .join("  ")
            .trim_end()
            .to_string()
    };
    println!("{}", line(&header));
    for row in &rows {
        println!("{}", line(row));
    }
    if r.totals.is_empty() && r.results.len() < r.jobs_total {
        println!(
            "(a slice: totals come from `hitchbench merge` of all {} slices)",
            r.shard.count
        );
    }
    Ok(())
}
