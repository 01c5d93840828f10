//! `hitchbench`: the command-line front end. It only wires the crates together.

use anyhow::Result;
use clap::{Parser, Subcommand};

mod cmd;

/// mimalloc instead of glibc malloc: the control loop allocates record payloads that the
/// recorder thread frees, and glibc's arena lock made the two threads wait on each other
/// (perf: ~8 000 futex waits in `__lll_lock_wait_private` per 1 km lockstep run).
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

#[derive(Debug, Parser)]
#[command(
    name = "hitchbench",
    version,
    about = "Model-in-the-loop test bench for tractor hitch controllers"
)]
struct Cli {
    /// Log filter (tracing env-filter syntax), also read from RUST_LOG.
    #[arg(long, global = true, default_value = "info")]
    log: String,
    /// Size limit of configuration, field, map, DBC, ECU and battery files [MiB].
    #[arg(long, global = true, value_name = "MIB", default_value_t = 64,
          value_parser = clap::value_parser!(u64).range(1..=65_536))]
    max_input_mib: u64,
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// A virtual field test: plant + bus + emulated ECU, recorded to MCAP (the main command).
    Run(cmd::run::Args),
    /// The plant service alone on a CAN interface, for a real or external ECU.
    Plant(cmd::plant::Args),
    /// Steady state of the plant at one operating point.
    OperatingPoint(cmd::operating_point::Args),
    /// CAN tools (monitor).
    #[command(subcommand)]
    Can(cmd::can::CanCommand),
    /// The emulated hitch ECU as its own process on a CAN interface.
    Ecu(cmd::ecu::Args),
    /// Rebuild a valid, finalised MCAP recording from a killed or damaged one.
    Recover(cmd::recover::Args),
    /// What a recording holds: channels, counts, duration, configuration, events, drops.
    Inspect(cmd::inspect::Args),
    /// Export a recording as candump -L text or CSV of decoded signals.
    Export(cmd::export::Args),
    /// Retransmit the CAN frames of a recording with its timing.
    Replay(cmd::replay::Args),
    /// Re-run the plant against a recording's inputs and report the deviation per signal.
    Resim(cmd::resim::Args),
    /// Run the virtual field test battery (or a slice of it) and score every run.
    Battery(cmd::battery::Args),
    /// Tune the emulated ECU's parameters against the battery.
    Tune(cmd::tune::Args),
    /// Combine the result files of battery slices (`battery --shard I/N --results F`).
    Merge(cmd::battery::MergeArgs),
    /// One self-contained HTML report of recordings (overlaid), battery results or a tuning
    /// history.
    Report(cmd::report::Args),
    /// Run test scenarios (operator timeline, faults, checks): a verdict per check, JUnit XML,
    /// exit 1 on any failure.
    Test(cmd::test::Args),
}

/// The error and its causes joined by ": ", leaving out a cause whose text the message before
/// it already contains (errors that print their source and also return it from `source()`
/// used to read "X: X").
pub fn error_chain(e: &anyhow::Error) -> String {
    let mut out = String::new();
    for cause in e.chain() {
        let text = cause.to_string();
        if text.is_empty() || out.contains(&text) {
            continue;
        }
        if !out.is_empty() {
            out.push_str(": ");
        }
        out.push_str(&text);
    }
    out
}

fn main() -> std::process::ExitCode {
    // SIGPIPE back to its default (Rust ignores it, so a closed pipe made `println!` panic):
    // `hitchbench inspect REC | head -1` ends quietly when `head` exits, as other Unix tools do.
    // SAFETY: no other thread exists yet; SIG_DFL is a valid disposition for SIGPIPE.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
    let cli = Cli::parse();
    hitchbench_files::input::set_max_input_bytes(cli.max_input_mib << 20);
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(&cli.log));
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .init();
    match run(cli) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {}", error_chain(&e));
            std::process::ExitCode::FAILURE
        }
    }
}

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Run(args) => cmd::run::run(args),
        Command::Plant(args) => cmd::plant::run(args),
        Command::OperatingPoint(args) => cmd::operating_point::run(args),
        Command::Can(c) => cmd::can::run(c),
        Command::Ecu(args) => cmd::ecu::run(args),
        Command::Recover(args) => cmd::recover::run(args),
        Command::Inspect(args) => cmd::inspect::run(args),
        Command::Export(args) => cmd::export::run(args),
        Command::Replay(args) => cmd::replay::run(args),
        Command::Resim(args) => cmd::resim::run(args),
        Command::Battery(args) => cmd::battery::run(args),
        Command::Tune(args) => cmd::tune::run(args),
        Command::Merge(args) => cmd::battery::run_merge(args),
        Command::Test(args) => cmd::test::run(args),
        Command::Report(args) => cmd::report::run(args),
    }
}
