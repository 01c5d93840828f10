//! `hitchbench tune --params NAME=LO..HI,... [--budget N] [--seed S] [--holdout FIELD]`:
//! tunes the ECU parameters against the battery (crates/service/src/tune.rs) and writes the
//! tuned preset, the convergence history and the holdout's scores.
use anyhow::{Context, Result};
use hitchbench_service::battery::JobOptions;
use hitchbench_service::tune::{Evaluation, ParamBound, TuneOptions, tune};
use std::io::Write;
use std::path::{Path, PathBuf};

use super::battery::{BatterySel, job_bar};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Parameters and bounds: NAME=LO..HI,... (names: `EcuParams::tunable`, listed on error).
    #[arg(long, required = true)]
    pub params: String,
    /// Battery evaluations allowed (the initial simplex included).
    #[arg(long, default_value_t = 100)]
    pub budget: usize,
    /// Seed of the initial simplex (the same seed gives the same result).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// A field left out of the tuning and scored at the end.
    #[arg(long, value_name = "FIELD")]
    pub holdout: Option<String>,
    #[command(flatten)]
    pub sel: BatterySel,
    /// Output folder: tuned.toml, history.json, history.csv, outcome.json
    /// (default recordings/tune-<battery>-<UTC>).
    #[arg(long)]
    pub out_dir: Option<PathBuf>,
    /// Print the outcome as JSON on stdout.
    #[arg(long)]
    pub json: bool,
    /// Replace existing files in --out-dir.
    #[arg(long)]
    pub force: bool,
    /// Write an HTML report (the convergence plot) at the end (default: report.html in
    /// --out-dir) and print its path.
    #[arg(long, value_name = "FILE")]
    pub report: Option<Option<PathBuf>>,
}

const OUTPUT_FILES: [&str; 4] = ["tuned.toml", "history.json", "history.csv", "outcome.json"];

pub fn run(args: Args) -> Result<()> {
    let battery = args.sel.load()?;
    let params = ParamBound::parse_list(&args.params)?;
    if let Some(h) = &args.holdout {
        battery.field_index(h)?;
    }
    let out_dir = args.out_dir.clone().unwrap_or_else(|| {
        hitchbench_files::unique_path(
            &hitchbench_record::default_recording_path(
                Path::new("recordings"),
                &format!("tune-{}", battery.name),
                std::time::SystemTime::now(),
            )
            .with_extension(""),
        )
    });
    // Checked before the first evaluation (and again when written): no output is an input,
    // none exists without --force.
    let mut input_files = battery.input_files();
    input_files.extend(args.sel.ecu_config.iter().cloned());
    let inputs: Vec<&Path> = input_files.iter().map(PathBuf::as_path).collect();
    let outputs: Vec<PathBuf> = OUTPUT_FILES.iter().map(|f| out_dir.join(f)).collect();
    let output_refs: Vec<&Path> = outputs.iter().map(PathBuf::as_path).collect();
    hitchbench_files::check_outputs(&output_refs, &inputs, args.force)?;
    let report = args
        .report
        .clone()
        .map(|r| r.unwrap_or_else(|| out_dir.join("report.html")));
    if let Some(r) = &report {
        hitchbench_files::check_output(r, &inputs, args.force)?;
    }
    let write = |path: &Path, bytes: &[u8]| -> Result<()> {
        hitchbench_files::AtomicFile::write_all(path, &inputs, args.force, bytes)?;
        Ok(())
    };
    let opts = TuneOptions {
        params,
        budget: args.budget,
        seed: args.seed,
        holdout: args.holdout.clone(),
        jobs: JobOptions {
            jobs: args.sel.threads(),
            out_dir: None,
            overwrite: false,
            version: env!("CARGO_PKG_VERSION").to_string(),
            git_revision: env!("HITCHBENCH_GIT_REV").to_string(),
            stop: super::run::stop_flag()?,
            progress: None,
        },
    };
    let bar = job_bar(args.budget, "evaluations");
    let b = bar.clone();
    let progress = move |e: &Evaluation| {
        if let Some(b) = &b {
            b.set_position(e.evaluation as u64);
            b.set_message(format!("best {:.4}", e.best_objective));
        } else {
            tracing::debug!(
                evaluation = e.evaluation,
                objective = e.objective,
                best = e.best_objective,
                "tune"
            );
        }
    };
    let wall = std::time::Instant::now();
    let outcome = tune(&battery, &opts, &progress)?;
    let wall_s = wall.elapsed().as_secs_f64();
    if let Some(b) = bar {
        b.finish_and_clear();
    }

    // Created once the tuning has run: a refused command leaves no folder behind.
    std::fs::create_dir_all(&out_dir).with_context(|| format!("creating {}", out_dir.display()))?;
    let preset_path = out_dir.join("tuned.toml");
    let header = format!(
        "# Tuned by `hitchbench tune` (hitchbench {}, {}) on battery {} ({}),\n\
         # fields {}, seed {}, {} evaluations ({}), objective {:.6} (preset {:.6}).\n\
         # Tuned: {}\n",
        env!("CARGO_PKG_VERSION"),
        env!("HITCHBENCH_GIT_REV"),
        battery.name,
        battery.path.display(),
        outcome.fields.join(", "),
        outcome.seed,
        outcome.history.len(),
        outcome.ended,
        outcome.best.objective,
        outcome.preset.objective,
        outcome
            .best
            .params
            .iter()
            .map(|(k, v)| format!("{k} = {v}"))
            .collect::<Vec<_>>()
            .join(", ")
    );
    write(
        &preset_path,
        (header + &outcome.tuned.to_toml_string()).as_bytes(),
    )?;
    let hist_json = out_dir.join("history.json");
    write(
        &hist_json,
        (serde_json::to_string_pretty(&outcome.history)? + "\n").as_bytes(),
    )?;
    let hist_csv = out_dir.join("history.csv");
    write(&hist_csv, &history_csv(&outcome.history, &outcome.params)?)?;
    let outcome_json = out_dir.join("outcome.json");
    write(
        &outcome_json,
        (serde_json::to_string_pretty(&outcome)? + "\n").as_bytes(),
    )?;

    if let Some(r) = &report {
        super::report::tune_report(&hist_json, r, args.force)?;
    }
    if args.json {
        println!("{}", serde_json::to_string(&outcome)?);
        if let Some(r) = &report {
            super::report::print_path(r, true);
        }
        return Ok(());
    }
    let mut out = std::io::stdout().lock();
    writeln!(
        out,
        "tuned {} on {} ({} evaluations, ended: {}) in {wall_s:.1} s wall",
        outcome
            .params
            .iter()
            .map(|p| p.name)
            .collect::<Vec<_>>()
            .join(", "),
        outcome.fields.join(", "),
        outcome.history.len(),
        outcome.ended
    )?;
    writeln!(
        out,
        "  preset: objective {:.4} (cost {:.4}, {} violations)",
        outcome.preset.objective, outcome.preset.cost, outcome.preset.violations
    )?;
    writeln!(
        out,
        "  best:   objective {:.4} (cost {:.4}, {} violations) at evaluation {}",
        outcome.best.objective, outcome.best.cost, outcome.best.violations, outcome.best.evaluation
    )?;
    for (k, v) in &outcome.best.params {
        let was = outcome.preset.params.get(k).copied().unwrap_or(f64::NAN);
        writeln!(out, "    {k} = {v} (preset {was})")?;
    }
    if let Some(h) = &outcome.holdout {
        writeln!(
            out,
            "  holdout {}: cost {:.4} ({} violations) with the preset, {:.4} ({} violations) tuned",
            h.field,
            h.preset.cost,
            h.preset.violations.len(),
            h.tuned.cost,
            h.tuned.violations.len()
        )?;
    }
    writeln!(
        out,
        "  wrote {}, {}, {}, {}",
        preset_path.display(),
        hist_json.display(),
        hist_csv.display(),
        outcome_json.display()
    )?;
    drop(out);
    if let Some(r) = &report {
        super::report::print_path(r, false);
    }
    Ok(())
}

fn history_csv(history: &[Evaluation], params: &[ParamBound]) -> Result<Vec<u8>> {
    let mut w = csv::Writer::from_writer(Vec::new());
    let mut header = vec!["evaluation".to_string()];
    header.extend(params.iter().map(|p| p.name.to_string()));
    header.extend(["cost", "violations", "objective", "best_objective"].map(String::from));
    w.write_record(&header)?;
    for e in history {
        let mut row = vec![e.evaluation.to_string()];
        row.extend(params.iter().map(|p| {
            e.params
                .get(p.name)
                .map_or(String::new(), |v| v.to_string())
        }));
        row.extend([
            e.cost.to_string(),
            e.violations.to_string(),
            e.objective.to_string(),
            e.best_objective.to_string(),
        ]);
        w.write_record(&row)?;
    }
    w.into_inner().context("writing the history CSV")
}
