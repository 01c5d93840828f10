//! `hitchbench run`: one virtual field test (plant + bus + emulated ECU + recording).
use anyhow::{Context, Result};
use hitchbench_service::clock::RtOptions;
use hitchbench_service::live::{LiveOptions, LiveServer};
use hitchbench_service::run::{ClockMode, ProgressFn, RunOptions, RunReport};
use hitchbench_service::{Overrides, RunConfig};
use std::io::IsTerminal;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Run configuration (e.g. bench-configs/runs/default.toml); default: the embedded one
    /// (default plant, uniform 1 km loam field, emulated ECU, ISOBUS map).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Field profile (.toml or .csv) replacing the configuration's.
    #[arg(long)]
    pub field: Option<PathBuf>,
    /// Field profile taken from a recording: the field conditions its /plant/state holds
    /// along the distance (replaces the configuration's field; see `cmd::resim`).
    #[arg(long, value_name = "REC.mcap", conflicts_with = "field")]
    pub field_from: Option<PathBuf>,
    /// Stop after this distance [m].
    #[arg(long)]
    pub distance_m: Option<f64>,
    /// Stop after this simulated time [s].
    #[arg(long)]
    pub duration_s: Option<f64>,
    /// SocketCAN interface: the plant and the emulated ECU talk over it (each its own socket).
    #[arg(long)]
    pub iface: Option<String>,
    /// Allow transmission on a non-virtual CAN interface.
    #[arg(long)]
    pub allow_tx: bool,
    /// Real-time clock instead of virtual lockstep.
    #[arg(long)]
    pub realtime: bool,
    /// SCHED_FIFO priority of the real-time loop thread (warns where refused).
    #[arg(long, value_name = "PRIO")]
    pub rt_fifo: Option<i32>,
    /// mlockall (warns where refused).
    #[arg(long)]
    pub mlockall: bool,
    /// Recording path (default recordings/<config>-<UTC time>.mcap, with `-1`, `-2`, ... if
    /// taken). Written as `<out>.partial` (locked) and renamed when finalised.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Replace an existing recording at --out.
    #[arg(long)]
    pub force: bool,
    /// Print the summary as one JSON object on stdout.
    #[arg(long)]
    pub json: bool,
    /// No emulated ECU (an external one answers on --iface).
    #[arg(long)]
    pub no_ecu: bool,
    /// Live view in Foxglove: serve the recording's channels over a Foxglove WebSocket server
    /// (`foxglove.websocket.v1`) on ADDR (default 127.0.0.1:8765; port 0 picks a free one).
    #[arg(long, value_name = "ADDR", num_args = 0..=1, default_missing_value = hitchbench_service::live::DEFAULT_LIVE_ADDR)]
    pub live: Option<std::net::SocketAddr>,
    /// Write an HTML report of the recording at the end (default: the recording with
    /// `.html`) and print its path.
    #[arg(long, value_name = "FILE")]
    pub report: Option<Option<PathBuf>>,
}

/// Loads the configuration with the overrides.
pub fn load_config(
    config: Option<&PathBuf>,
    field: Option<PathBuf>,
    distance_m: Option<f64>,
    duration_s: Option<f64>,
    no_ecu: bool,
) -> Result<RunConfig> {
    let mut cfg = match config {
        Some(p) => RunConfig::from_file(p)?,
        None => RunConfig::embedded_default()?,
    };
    cfg.apply(&Overrides {
        field,
        distance_m,
        duration_s,
        no_ecu,
    })?;
    Ok(cfg)
}

/// SIGINT/SIGTERM set the returned flag (the run finishes its step and finalises).
pub fn stop_flag() -> Result<Arc<AtomicBool>> {
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, stop.clone()).context("installing the signal handler")?;
    }
    Ok(stop)
}

/// The recording path: `out`, or recordings/<name>-<UTC>.mcap (`-1`, `-2`, ... appended when
/// that name or its `.partial` exists, so default names never collide).
pub fn out_path(out: Option<PathBuf>, name: &str) -> PathBuf {
    out.unwrap_or_else(|| {
        hitchbench_files::unique_path(&hitchbench_record::default_recording_path(
            std::path::Path::new("recordings"),
            name,
            std::time::SystemTime::now(),
        ))
    })
}

/// Refuses a recording path that is one of `cfg`'s input files (or `extra`), or exists without
/// `force`: before anything is written.
pub fn check_recording_out(
    out: &std::path::Path,
    cfg: &RunConfig,
    extra: &[&std::path::Path],
    force: bool,
) -> Result<()> {
    let mut inputs: Vec<&std::path::Path> = cfg.input_files.iter().map(PathBuf::as_path).collect();
    inputs.extend_from_slice(extra);
    hitchbench_files::check_recording_output(out, &inputs, force)?;
    Ok(())
}

/// A progress bar on stderr when it is a terminal.
pub fn progress(total_m: Option<f64>) -> Option<(ProgressFn, indicatif::ProgressBar)> {
    if !std::io::stderr().is_terminal() {
        return None;
    }
    let bar = match total_m {
        Some(t) => indicatif::ProgressBar::new(t.max(1.0).round() as u64),
        None => indicatif::ProgressBar::new_spinner(),
    };
    if let Ok(style) = indicatif::ProgressStyle::with_template(
        "{spinner} [{elapsed_precise}] {bar:40} {pos}/{len} m {msg}",
    ) {
        bar.set_style(style);
    }
    let b = bar.clone();
    let f: ProgressFn = Arc::new(move |d, t| {
        b.set_position(d.max(0.0).round() as u64);
        b.set_message(format!("t = {t:.1} s"));
    });
    Some((f, bar))
}

pub fn run(args: Args) -> Result<()> {
    let mut cfg = load_config(
        args.config.as_ref(),
        args.field,
        args.distance_m,
        args.duration_s,
        args.no_ecu,
    )?;
    if let Some(rec) = &args.field_from {
        let (field, csv) = super::resim::field_from_recording(rec, false)?;
        cfg.field = field;
        cfg.field_source = hitchbench_service::config::Source {
            label: format!("field-from:{}", rec.display()),
            bytes: csv.into_bytes(),
        };
    }
    let out = out_path(args.out, &cfg.name);
    let field_from: Vec<&std::path::Path> = args.field_from.iter().map(PathBuf::as_path).collect();
    check_recording_out(&out, &cfg, &field_from, args.force)?;
    let report = args
        .report
        .map(|r| r.unwrap_or_else(|| super::report::default_report_path(&out)));
    if let Some(r) = &report {
        hitchbench_files::check_output(r, &[], args.force)?;
    }
    let live = Live {
        clock: if args.realtime {
            ClockMode::Realtime
        } else {
            ClockMode::Lockstep
        },
        iface: args.iface,
        allow_tx: args.allow_tx,
        rt: RtOptions {
            fifo_priority: args.rt_fifo,
            mlockall: args.mlockall,
        },
        force: args.force,
        live: args.live,
    };
    run_and_report(&cfg, live, out.clone(), args.json, "run failed")?;
    match report {
        Some(r) => super::report::after_run(&out, Some(r), args.force, args.json),
        None => Ok(()),
    }
}

/// How a recorded run meets the outside world: its clock, CAN interface and thread options.
pub struct Live {
    pub clock: ClockMode,
    pub iface: Option<String>,
    pub allow_tx: bool,
    pub rt: RtOptions,
    /// Replace an existing recording (`--force`).
    pub force: bool,
    /// Live view address (`--live`).
    pub live: Option<std::net::SocketAddr>,
}

/// Runs `cfg` recorded to `out` with a progress bar, stopped by SIGINT/SIGTERM, and prints the
/// report (`hitchbench run` and `hitchbench plant`); `failed` is the error's context.
pub fn run_and_report(
    cfg: &RunConfig,
    live: Live,
    out: PathBuf,
    json: bool,
    failed: &'static str,
) -> Result<()> {
    let live_server = live.live.map(start_live).transpose()?;
    let bar = progress(cfg.run.distance_m.or(Some(cfg.field.length_m())));
    let opts = RunOptions {
        clock: live.clock,
        iface: live.iface,
        allow_tx: live.allow_tx,
        out: Some(out),
        overwrite: live.force,
        record_inline: false,
        record_decoded: true,
        scores: None,
        rt: live.rt,
        version: env!("CARGO_PKG_VERSION").to_string(),
        git_revision: env!("HITCHBENCH_GIT_REV").to_string(),
        stop: stop_flag()?,
        progress: bar.as_ref().map(|(f, _)| f.clone()),
        hooks: Default::default(),
        ecu_process: None,
        live: live_server,
    };
    let report = hitchbench_service::run(cfg, &opts).context(failed)?;
    if let Some((_, b)) = bar {
        b.finish_and_clear();
    }
    print_report(&report, json)
}

/// Starts the live view's server on `addr` and says where on stderr.
fn start_live(addr: std::net::SocketAddr) -> Result<Arc<LiveServer>> {
    let server = LiveServer::start(&LiveOptions {
        addr,
        ..LiveOptions::default()
    })
    .with_context(|| format!("--live {addr}"))?;
    eprintln!(
        "live: Foxglove WebSocket server on ws://{} (open it in Foxglove with bench-configs/foxglove/hitchbench.json)",
        server.addr()
    );
    Ok(Arc::new(server))
}

/// Prints the summary (text on stdout, or one JSON object).
pub fn print_report(r: &RunReport, json: bool) -> Result<()> {
    if json {
        println!("{}", serde_json::to_string(r)?);
        return Ok(());
    }
    let s = &r.summary;
    println!(
        "run {} ({} clock on {}): {}",
        s.name, s.clock_mode, s.interface, s.end_reason
    );
    println!(
        "  distance {:.1} m, simulated {:.1} s, wall {:.3} s, real-time factor {:.1}",
        s.distance_m, s.sim_time_s, s.wall_time_s, s.real_time_factor
    );
    println!(
        "  depth mean {:.3} m, RMS error {:.3} m against {:.3} m (in work {:.1} s)",
        s.depth_mean_m, s.depth_rms_error_m, s.target_depth_m, s.in_work_time_s
    );
    println!(
        "  load-pin draft mean {:.1} kN, max {:.1} kN; implement draught mean {:.1} kN; \
         slip mean {:.1} %, max {:.1} %; traction-limited {:.2} s",
        s.draft_mean_n / 1e3,
        s.draft_max_n / 1e3,
        s.implement_draught_mean_n / 1e3,
        s.slip_mean * 100.0,
        s.slip_max * 100.0,
        s.traction_limited_s
    );
    println!(
        "  energy: drawbar work {:.2} MJ, slip loss {:.2} MJ",
        s.drawbar_work_j / 1e6,
        s.slip_loss_j / 1e6
    );
    if s.pitch_rate_rms_rad_s > 0.0 || s.cab_acceleration_rms_mps2 > 0.0 {
        println!(
            "  ride: pitch-rate RMS {:.4} rad/s, cab vertical acceleration RMS {:.3} m/s^2",
            s.pitch_rate_rms_rad_s, s.cab_acceleration_rms_mps2
        );
    }
    if s.engine_speed_mean_rad_s > 0.0 || s.engine_stalled {
        let rpm = |w: f64| w / hitchbench_plant::driveline::RAD_S_PER_RPM;
        println!(
            "  engine: mean {:.0} rpm, lowest {:.0} rpm, work {:.2} MJ{}",
            rpm(s.engine_speed_mean_rad_s),
            rpm(s.engine_speed_min_rad_s),
            s.engine_work_j / 1e6,
            if s.engine_stalled { ", STALLED" } else { "" }
        );
    }
    println!(
        "  ECU timeouts {}, overruns {}, dropped records {}",
        s.ecu_timeouts, s.overruns, s.dropped_records
    );
    let b = &s.bus;
    if s.interface != "mem" || s.clock_mode == "realtime" {
        println!(
            "  bus: {} frames rx, {} tx, {} not sent; socket drops {}, error frames {} (bus-off {}), ENOBUFS retries {}; interface down {} time(s), {:.3} s",
            b.stats.frames_rx,
            b.stats.frames_tx,
            b.frames_not_sent,
            b.stats.socket_drops,
            b.stats.errors_rx,
            b.stats.error_classes.bus_off,
            b.stats.tx_retries,
            b.interface_down_count,
            b.interface_down_s
        );
    }
    println!(
        "  invalid frames: plant {}{}",
        s.invalid_frames.to_text(),
        s.ecu_invalid_frames
            .map_or(String::new(), |c| format!("; emulated ECU {}", c.to_text()))
    );
    if let Some(t) = &r.timing {
        println!(
            "  loop: {} cycles, lateness p50 {:.1} us, p99 {:.1} us, max {:.1} us",
            t.cycles,
            t.lateness_p50_s * 1e6,
            t.lateness_p99_s * 1e6,
            t.lateness_max_s * 1e6
        );
    }
    if let Some(l) = &r.ecu_to_plant_latency {
        println!(
            "  ECU frame -> plant answer: p50 {:.1} us, p99 {:.1} us, max {:.1} us ({} samples)",
            l.p50_s * 1e6,
            l.p99_s * 1e6,
            l.max_s * 1e6,
            l.count
        );
    }
    for w in &r.rt_warnings {
        println!("  warning: {w}");
    }
    if let Some(l) = &r.live {
        println!(
            "  live view: {} channels, {} messages forwarded, {} dropped (queue full)",
            l.channels, l.forwarded, l.dropped
        );
    }
    println!(
        "  recording {} ({} messages)",
        s.recording, s.recorded_messages
    );
    Ok(())
}
