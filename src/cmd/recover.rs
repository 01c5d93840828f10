//! `hitchbench recover IN OUT`: rebuilds a valid, finalised MCAP from a killed or damaged one.
use std::path::PathBuf;

use anyhow::{Context, Result, bail};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// The damaged recording (e.g. from a killed run).
    pub input: PathBuf,
    /// Where to write the rebuilt recording (must differ from IN).
    pub output: PathBuf,
}

pub fn run(args: Args) -> Result<()> {
    if args.input == args.output {
        bail!(
            "recover: IN and OUT are the same file ({}); write to a new file",
            args.input.display()
        );
    }
    let st = hitchbench_record::recover(&args.input, &args.output).with_context(|| {
        format!(
            "recovering {} into {}",
            args.input.display(),
            args.output.display()
        )
    })?;
    for s in &st.skipped {
        eprintln!("{}: {s}", args.input.display());
    }
    if !st.skipped.is_empty() {
        let lost = st
            .messages_lost
            .map_or("an unknown number of".to_string(), |n| n.to_string());
        eprintln!(
            "{}: {} damaged range(s) skipped, {lost} messages lost; every intact record after them is kept (listed in the output's {} metadata)",
            args.input.display(),
            st.skipped.len(),
            hitchbench_record::METADATA_RECOVER
        );
    }
    if st.orphan_messages > 0 {
        eprintln!(
            "{}: {} messages dropped: their channel was defined only in a skipped range",
            args.input.display(),
            st.orphan_messages
        );
    }
    match &st.damage {
        Some(d) => println!("{}: damaged {d}", args.input.display()),
        None => println!(
            "{}: no damage found; rewritten anyway",
            args.input.display()
        ),
    }
    let span = st.time_range_ns.map_or(0.0, |(a, b)| (b - a) as f64 * 1e-9);
    println!(
        "recovered {} messages over {span:.3} s, {} channels, {} schemas, {} attachments, {} metadata records",
        st.messages, st.channels, st.schemas, st.attachments, st.metadata
    );
    for (topic, n) in &st.messages_per_topic {
        println!("  {topic}: {n}");
    }
    println!(
        "wrote {} ({} bytes, from {} bytes)",
        args.output.display(),
        st.bytes_out,
        st.bytes_in
    );
    Ok(())
}
