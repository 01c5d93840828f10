//! `hitchbench resim REC.mcap [--config OVERRIDES.toml] [--field F] [--out NEW.mcap]` and the
//! field of `hitchbench run --field-from REC.mcap`: the CLI side (arguments, opening the
//! recording, printing). The engines are [`hitchbench_service::resim`] (see its docs).
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::Result;
use hitchbench_plant::field::FieldProfile;
use hitchbench_service::resim::{Deviation, ResimOptions, ResimReport};

use super::inspect::open_recording;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// The recording of a `hitchbench run`.
    pub recording: PathBuf,
    /// Overrides: `[plant]`, `[run] wheel_speed_mps`, `[field]` (see `hitchbench resim --help`).
    #[arg(long, value_name = "OVERRIDES.toml")]
    pub config: Option<PathBuf>,
    /// Field profile (.toml or .csv) instead of the recorded one.
    #[arg(long)]
    pub field: Option<PathBuf>,
    /// Write the re-simulated /plant/state to a new MCAP (a temporary file beside it, renamed
    /// when complete).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Replace an existing --out file.
    #[arg(long)]
    pub force: bool,
    /// Use the readable part of a truncated or damaged recording.
    #[arg(long)]
    pub partial: bool,
    /// Print the deviations as JSON.
    #[arg(long)]
    pub json: bool,
}

/// `resim`'s input files: an output must not be one of them.
fn inputs(args: &Args) -> Vec<&Path> {
    [
        Some(&args.recording),
        args.config.as_ref(),
        args.field.as_ref(),
    ]
    .into_iter()
    .flatten()
    .map(PathBuf::as_path)
    .collect()
}

pub fn run(args: Args) -> Result<()> {
    if let Some(p) = &args.out {
        hitchbench_files::check_output(p, &inputs(&args), args.force)?;
    }
    let r = open_recording(&args.recording, args.partial)?;
    let inputs = inputs(&args);
    let report = hitchbench_service::resim::resim(
        &r,
        &args.recording,
        &ResimOptions {
            overrides: args.config.as_deref(),
            field: args.field.as_deref(),
            out: args.out.as_deref(),
            force: args.force,
            inputs: &inputs,
            version: env!("CARGO_PKG_VERSION"),
        },
    )?;
    let ResimReport {
        steps,
        identical,
        first_difference,
        deviations: devs,
    } = report;
    let rms = Deviation::rms;
    if args.json {
        let per: BTreeMap<&String, serde_json::Value> = devs
            .iter()
            .map(|(k, d)| (k, serde_json::json!({"rms": rms(d), "max": d.max})))
            .collect();
        println!(
            "{}",
            serde_json::json!({"steps": steps, "identical_steps": identical,
                               "bit_identical": identical == steps,
                               "first_difference_step": first_difference, "signals": per})
        );
        return Ok(());
    }
    println!(
        "resim of {}: {steps} steps, {identical} byte-identical{}",
        args.recording.display(),
        if identical == steps {
            " (bit-identical)"
        } else {
            ""
        }
    );
    println!("  {:<36} {:>14} {:>14}", "signal", "RMS dev", "max dev");
    for (k, d) in &devs {
        println!("  {k:<36} {:>14.6e} {:>14.6e}", rms(d), d.max);
    }
    Ok(())
}

/// The field profile a recording holds (`run --field-from`): see
/// [`hitchbench_service::resim`]. Returns the profile and the CSV text it was built from (for
/// the new recording's field hash).
pub fn field_from_recording(path: &Path, partial: bool) -> Result<(FieldProfile, String)> {
    let r = open_recording(path, partial)?;
    Ok(hitchbench_service::resim::field_from_recording(&r, path)?)
}
