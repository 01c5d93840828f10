//! `hitchbench report REC.mcap... [--label NAME]... [--battery RESULTS.json|DIR]...
//! [--tune history.json|DIR] [--out report.html]`: one self-contained HTML file
//! (`crates/report`). This module parses the arguments, reads, writes and prints the path.
use anyhow::{Context, Result, bail};
use hitchbench_report::{BatteryData, Report, TuneData, read_battery, read_run, read_tune};
use std::path::{Path, PathBuf};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Recordings, overlaid on the same plots (any the bench writes; a truncated one gives the
    /// readable part with a warning).
    pub recordings: Vec<PathBuf>,
    /// Legend label of each recording, in order (default: the file's stem).
    #[arg(long = "label", value_name = "NAME")]
    pub labels: Vec<String>,
    /// Battery results (`battery --results F`, `--json` output, or a folder holding
    /// results.json); twice: the difference per score too.
    #[arg(long, value_name = "RESULTS.json|DIR")]
    pub battery: Vec<PathBuf>,
    /// A tuning history (`tune`'s history.json or its output folder) as a convergence plot.
    #[arg(long, value_name = "history.json|DIR")]
    pub tune: Option<PathBuf>,
    /// The HTML file (default: the first input with `.html`, in a folder `report.html`).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Replace an existing --out file.
    #[arg(long)]
    pub force: bool,
    /// Page title.
    #[arg(long)]
    pub title: Option<String>,
}

/// Who made the report.
fn generator() -> String {
    format!(
        "hitchbench {} ({})",
        env!("CARGO_PKG_VERSION"),
        env!("HITCHBENCH_GIT_REV")
    )
}

/// The default report path for `input`: a folder's `report.html`, a file's path with `.html`.
pub fn default_report_path(input: &Path) -> PathBuf {
    if input.is_dir() {
        input.join("report.html")
    } else {
        input.with_extension("html")
    }
}

/// Writes `report` to `out` (temporary file + rename; never over an input, not over an
/// existing file without `force`).
pub fn write_report(report: &Report, out: &Path, inputs: &[&Path], force: bool) -> Result<()> {
    let html = hitchbench_report::render(report);
    hitchbench_files::AtomicFile::write_all(out, inputs, force, html.as_bytes())
        .with_context(|| format!("writing the report {}", out.display()))?;
    Ok(())
}

pub fn run(args: Args) -> Result<()> {
    if args.recordings.is_empty() && args.battery.is_empty() && args.tune.is_none() {
        bail!("nothing to report: give recordings, --battery RESULTS.json or --tune history.json");
    }
    if args.labels.len() > args.recordings.len() {
        bail!(
            "{} --label for {} recordings",
            args.labels.len(),
            args.recordings.len()
        );
    }
    let first = args
        .recordings
        .first()
        .or(args.battery.first())
        .or(args.tune.as_ref())
        .cloned()
        .unwrap_or_default();
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| default_report_path(&first));
    let mut inputs: Vec<&Path> = args.recordings.iter().map(PathBuf::as_path).collect();
    inputs.extend(args.battery.iter().map(PathBuf::as_path));
    inputs.extend(args.tune.iter().map(PathBuf::as_path));
    hitchbench_files::check_output(&out, &inputs, args.force)?;
    let mut report = Report {
        title: args
            .title
            .clone()
            .unwrap_or_else(|| "hitchbench report".into()),
        generator: generator(),
        ..Default::default()
    };
    for (i, rec) in args.recordings.iter().enumerate() {
        let label = args.labels.get(i).map(String::as_str);
        let run = read_run(rec, label).with_context(|| format!("reporting {}", rec.display()))?;
        for w in &run.acc.warnings {
            tracing::warn!("{}: {w}", rec.display());
        }
        report.runs.push(run);
    }
    for b in &args.battery {
        report
            .batteries
            .push(read_battery(b).with_context(|| format!("reporting {}", b.display()))?);
    }
    if let Some(t) = &args.tune {
        report.tune = Some(read_tune(t).with_context(|| format!("reporting {}", t.display()))?);
    }
    write_report(&report, &out, &inputs, args.force)?;
    println!("{}", out.display());
    Ok(())
}

/// `--report [FILE]` of `run`: the report of the recording just made (default: the recording
/// with `.html`); prints its path (on stderr under `--json`, which keeps stdout one object).
pub fn after_run(rec: &Path, report: Option<PathBuf>, force: bool, json: bool) -> Result<()> {
    let out = report.unwrap_or_else(|| default_report_path(rec));
    hitchbench_files::check_output(&out, &[rec], force)?;
    let r = Report {
        title: format!("hitchbench run {}", rec.display()),
        generator: generator(),
        runs: vec![read_run(rec, None).with_context(|| format!("reporting {}", rec.display()))?],
        ..Default::default()
    };
    write_report(&r, &out, &[rec], force)?;
    print_path(&out, json);
    Ok(())
}

/// `--report [FILE]` of `battery`: the report of the results just computed.
pub fn after_battery(
    results: &hitchbench_service::battery::BatteryResults,
    source: &Path,
    out: &Path,
    force: bool,
    json: bool,
) -> Result<()> {
    hitchbench_files::check_output(out, &[], force)?;
    let r = Report {
        title: format!("hitchbench battery {}", results.battery),
        generator: generator(),
        batteries: vec![BatteryData::new(
            results.battery.clone(),
            source.to_path_buf(),
            results.clone(),
        )],
        ..Default::default()
    };
    write_report(&r, out, &[], force)?;
    print_path(out, json);
    Ok(())
}

/// `--report [FILE]` of `tune`: the convergence plot of the history just written (the caller
/// prints the path last).
pub fn tune_report(history: &Path, out: &Path, force: bool) -> Result<()> {
    hitchbench_files::check_output(out, &[history], force)?;
    let t: TuneData = read_tune(history)?;
    let r = Report {
        title: format!("hitchbench tune {}", history.display()),
        generator: generator(),
        tune: Some(t),
        ..Default::default()
    };
    write_report(&r, out, &[history], force)?;
    Ok(())
}

/// Prints the report's path (on stderr under `--json`, which keeps stdout one object).
pub fn print_path(out: &Path, json: bool) {
    if json {
        eprintln!("report {}", out.display());
    } else {
        println!("report {}", out.display());
    }
}
