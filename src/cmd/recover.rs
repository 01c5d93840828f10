//! `hitchbench recover IN OUT`: rebuilds a valid, finalised MCAP from a killed or damaged one.
use std::path::PathBuf;

use anyhow::{Context, Result};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// The damaged recording (e.g. from a killed run).
    pub input: PathBuf,
    /// Where to write the rebuilt recording (must be another file than IN; a temporary file
    /// beside it is renamed into place when complete). IN may be the `<out>.partial` a killed
    /// run left.
    pub output: PathBuf,
    /// Replace an existing OUT.
    #[arg(long)]
    pub force: bool,
}

pub fn run(args: Args) -> Result<()> {
    // Same device and inode (symlinks, hard links, other spellings), not the path string.
    hitchbench_files::check_output(&args.output, &[&args.input], args.force)?;
    let tmp = hitchbench_files::AtomicFile::create(&args.output, args.force)?;
    let st = hitchbench_record::recover(&args.input, tmp.temp_path()).with_context(|| {
        format!(
            "recovering {} into {}",
            args.input.display(),
            args.output.display()
        )
    })?;
    tmp.commit()?;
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
