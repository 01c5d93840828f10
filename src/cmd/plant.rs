//! `hitchbench plant`: the plant service alone on a CAN interface, for a real or external ECU.
use super::run::{Live, check_recording_out, load_config, out_path, run_and_report};
use anyhow::Result;
use hitchbench_service::clock::RtOptions;
use hitchbench_service::run::ClockMode;
use std::path::PathBuf;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// SocketCAN interface the ECU is on.
    #[arg(long)]
    pub iface: String,
    /// Run configuration (its [ecu] section is ignored: the ECU is external).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Field profile replacing the configuration's.
    #[arg(long)]
    pub field: Option<PathBuf>,
    /// Virtual lockstep: drive an external `hitchbench ecu` one tick at a time.
    #[arg(long)]
    pub lockstep: bool,
    /// Stop after this distance [m].
    #[arg(long)]
    pub distance_m: Option<f64>,
    /// Stop after this simulated time [s].
    #[arg(long)]
    pub duration_s: Option<f64>,
    /// Allow transmission on a non-virtual CAN interface.
    #[arg(long)]
    pub allow_tx: bool,
    /// SCHED_FIFO priority of the loop thread.
    #[arg(long, value_name = "PRIO")]
    pub rt_fifo: Option<i32>,
    /// mlockall.
    #[arg(long)]
    pub mlockall: bool,
    /// Recording path (written as `<out>.partial` until finalised).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Replace an existing recording at --out.
    #[arg(long)]
    pub force: bool,
    /// Print the summary (with loop timing and ECU-to-plant latency) as JSON.
    #[arg(long, alias = "bench-report")]
    pub json: bool,
    /// Live view in Foxglove: serve the recording's channels over a Foxglove WebSocket server
    /// (`foxglove.websocket.v1`) on ADDR (default 127.0.0.1:8765; port 0 picks a free one).
    #[arg(long, value_name = "ADDR", num_args = 0..=1, default_missing_value = hitchbench_service::live::DEFAULT_LIVE_ADDR)]
    pub live: Option<std::net::SocketAddr>,
}

pub fn run(args: Args) -> Result<()> {
    let cfg = load_config(
        args.config.as_ref(),
        args.field,
        args.distance_m,
        args.duration_s,
        true,
    )?;
    let out = out_path(args.out, &format!("{}-plant", cfg.name));
    check_recording_out(&out, &cfg, &[], args.force)?;
    let live = Live {
        clock: if args.lockstep {
            ClockMode::Lockstep
        } else {
            ClockMode::Realtime
        },
        iface: Some(args.iface),
        allow_tx: args.allow_tx,
        rt: RtOptions {
            fifo_priority: args.rt_fifo,
            mlockall: args.mlockall,
        },
        force: args.force,
        live: args.live,
    };
    run_and_report(&cfg, live, out, args.json, "plant service failed")
}
