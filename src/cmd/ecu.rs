//! `hitchbench ecu`: the emulated hitch ECU as its own process on a CAN interface.
//!
//! Wiring only: config and signal map from files, a SocketCAN bus, the adapter's driver on a
//! tokio runtime; SIGINT and SIGTERM stop it cleanly (exit 0). At start the ECU claims the
//! map's `ecu_address` (J1939-81); a lost claim or a second node at the address is an error
//! (exit 1). Frames it does not use are counted per kind and logged at WARN the first time.

use std::path::PathBuf;

use anyhow::{Context, Result, anyhow};
use hitchbench_can::Bus as _;
use hitchbench_can::MappedCodec;
use hitchbench_can::bus::{SocketCanBus, SocketCanOptions};
use hitchbench_ecu::adapter;
use hitchbench_ecu::{ClockMode, EcuConfig, EcuNode, EcuParams};

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Clock {
    /// Real time until the first lockstep tick arrives, lockstep from then on.
    Auto,
    /// Timer driven only (ticks are ignored).
    Realtime,
    /// One step per lockstep tick frame only.
    Lockstep,
}

#[derive(Debug, clap::Args)]
pub struct Args {
    /// CAN interface (e.g. vcan0).
    #[arg(long)]
    iface: String,
    /// ECU configuration (default: the embedded bench-configs/ecu/default.toml).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Signal map (default: the embedded ISOBUS map, bench-configs/can/isobus-map.toml).
    #[arg(long)]
    map: Option<PathBuf>,
    /// DBC file replacing the one the map names (the embedded ISOBUS map without `--map`).
    #[arg(long)]
    dbc: Option<PathBuf>,
    /// Override a tunable parameter, NAME=VALUE (repeatable; names as in the config file).
    #[arg(long = "set", value_name = "NAME=VALUE")]
    set: Vec<String>,
    /// Clock mode.
    #[arg(long, value_enum, default_value_t = Clock::Auto)]
    clock: Clock,
    /// Allow transmitting on a non-virtual (real) CAN interface.
    #[arg(long)]
    allow_tx: bool,
    /// Operator settings from standard input, one line each, as
    /// `operator = { mode = "draft", request = "work" }` (the `[operator]` keys of the
    /// config; a bad line is reported with its number and ignored). Prints `ready 0xAA` on
    /// standard output once the address is claimed; stops cleanly when standard input ends.
    /// How `hitchbench test --ecu-process` runs the emulated ECU as its own process.
    #[arg(long)]
    operator_stdin: bool,
}

pub fn run(args: Args) -> Result<()> {
    let mut config = match &args.config {
        Some(path) => EcuConfig::from_file(path)?,
        None => EcuConfig::embedded_default()?,
    };
    for item in &args.set {
        apply_override(&mut config.params, item)?;
    }
    let codec = match (&args.map, &args.dbc) {
        (Some(map), dbc) => MappedCodec::from_files(map, dbc.as_deref())
            .with_context(|| format!("loading signal map {}", map.display()))?,
        (None, Some(dbc)) => MappedCodec::isobus_with_dbc(dbc)
            .with_context(|| format!("loading DBC {}", dbc.display()))?,
        (None, None) => MappedCodec::isobus(),
    };
    let mode = match args.clock {
        Clock::Auto => ClockMode::Auto,
        Clock::Realtime => ClockMode::RealTime,
        Clock::Lockstep => ClockMode::Lockstep,
    };
    let mut node = EcuNode::new(config, codec, mode)?;
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .context("starting the tokio runtime")?;
    runtime.block_on(async {
        let options = SocketCanOptions {
            allow_tx: args.allow_tx,
            ..SocketCanOptions::default()
        };
        let bus = SocketCanBus::open(&args.iface, &options)?;
        let shutdown = shutdown_signal()?;
        let summary = if args.operator_stdin {
            let mut input = StdinOperator::new(config);
            adapter::run_claimed_with_input(&bus, &mut node, &mut input, shutdown).await?
        } else {
            adapter::run_claimed(&bus, &mut node, shutdown).await?
        };
        tracing::info!(
            steps = summary.node.steps,
            commands = summary.node.commands_sent,
            frames = summary.node.frames_decoded,
            ticks = summary.node.ticks,
            bus_errors = summary.bus_errors,
            invalid_frames = %summary.node.invalid.to_text(),
            "stopped cleanly"
        );
        let st = bus.stats();
        tracing::info!(
            frames_rx = st.frames_rx,
            frames_tx = st.frames_tx,
            error_frames = st.errors_rx,
            bus_off = st.error_classes.bus_off,
            socket_drops = st.socket_drops,
            tx_retries = st.tx_retries,
            tx_failed = st.tx_failed,
            "socket counters"
        );
        Ok(())
    })
}

/// `--operator-stdin`: operator lines from standard input, checked against the configuration
/// as its `[operator]` table is.
struct StdinOperator {
    lines: tokio::io::Lines<tokio::io::BufReader<tokio::io::Stdin>>,
    config: EcuConfig,
    line_no: u64,
}

impl StdinOperator {
    fn new(config: EcuConfig) -> Self {
        use tokio::io::AsyncBufReadExt as _;
        Self {
            lines: tokio::io::BufReader::new(tokio::io::stdin()).lines(),
            config,
            line_no: 0,
        }
    }
}

impl adapter::OperatorInput for StdinOperator {
    /// Cancel safe: `next_line` is, and nothing else awaits.
    async fn next(&mut self) -> Option<hitchbench_ecu::OperatorSettings> {
        loop {
            let line = match self.lines.next_line().await {
                Ok(Some(line)) => line,
                Ok(None) => return None,
                Err(e) => {
                    tracing::error!(error = %e, "reading operator settings from stdin");
                    return None;
                }
            };
            self.line_no += 1;
            if line.trim().is_empty() {
                continue;
            }
            let origin = format!("stdin:{}", self.line_no);
            match self.config.apply_operator_line(&line, &origin) {
                Ok(()) => return Some(self.config.operator),
                Err(e) => tracing::error!("{e} (line ignored)"),
            }
        }
    }

    fn ready(&mut self, address: u8) {
        use std::io::Write as _;
        let mut out = std::io::stdout().lock();
        // The parent reads this line; if it has gone, the run ends when stdin closes.
        let _ = writeln!(out, "ready {address:#04X}").and_then(|()| out.flush());
    }
}

/// `NAME=VALUE` onto the parameters, with the parameter table's checks.
fn apply_override(params: &mut EcuParams, item: &str) -> Result<()> {
    let (name, value) = item
        .split_once('=')
        .ok_or_else(|| anyhow!("--set {item:?}: expected NAME=VALUE"))?;
    let value: f64 = value
        .trim()
        .parse()
        .with_context(|| format!("--set {item:?}: {value:?} is not a number"))?;
    params
        .set_by_name(name.trim(), value)
        .with_context(|| format!("--set {item:?}"))?;
    Ok(())
}

/// Completes on SIGINT or SIGTERM.
fn shutdown_signal() -> Result<impl std::future::Future<Output = ()>> {
    use tokio::signal::unix::{SignalKind, signal};
    let mut term = signal(SignalKind::terminate()).context("installing the SIGTERM handler")?;
    let mut int = signal(SignalKind::interrupt()).context("installing the SIGINT handler")?;
    Ok(async move {
        tokio::select! {
            _ = term.recv() => tracing::info!("SIGTERM: stopping"),
            _ = int.recv() => tracing::info!("SIGINT: stopping"),
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn overrides_are_checked_by_the_parameter_table() {
        let mut p = EcuParams::default();
        apply_override(&mut p, "slip_gain_per_slip=3.5").unwrap();
        assert_eq!(p.slip_gain_per_slip, 3.5);
        let e = format!("{:#}", apply_override(&mut p, "slip_gain=1").unwrap_err());
        assert!(e.contains("unknown ECU parameter `slip_gain`"), "{e}");
        let e = format!(
            "{:#}",
            apply_override(&mut p, "lift_rate_per_s=9").unwrap_err()
        );
        assert!(e.contains("expected 0.01 ..= 5"), "{e}");
        assert!(apply_override(&mut p, "lift_rate_per_s").is_err());
        assert!(apply_override(&mut p, "lift_rate_per_s=fast").is_err());
    }
}
