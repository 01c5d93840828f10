//! One run: plant node + bus + optional emulated ECU + recorder, on one of two clocks.
//!
//! * **Virtual lockstep** ([`ClockMode::Lockstep`]): the plant steps, sends its sensor frames
//!   and the tick; the ECU steps once per tick and answers with one command frame. In process
//!   ([`RunOptions::iface`] `None`) a single-threaded pump hands frames between the two sans-IO
//!   nodes directly (deterministic, as fast as the machine allows); on a SocketCAN interface the
//!   async driver [`lockstep_on_bus`] sends on the bus and waits a bounded wall time for the
//!   answer (the ECU may be in this process, another process or missing).
//! * **Real time** ([`ClockMode::Realtime`]): a dedicated thread steps the plant on absolute
//!   deadlines (`clock_nanosleep(TIMER_ABSTIME)`, optional SCHED_FIFO / mlockall); bus I/O runs
//!   on tokio (an rx task feeds the loop through a channel, a tx task sends what it queues).
//!   Every cycle's lateness is measured; overruns become `/run/events` records, and
//!   `/run/timing` gets the loop statistics every `timing_report_s` and at the end.
//!
//! SIGINT/SIGTERM set [`RunOptions::stop`]: the current step finishes, the recording is
//! finalised, the run returns normally.

use crate::bus_monitor::{BusMonitor, BusSummary};
use crate::claim::{Claimant, Watch, is_management};
use crate::clock::{
    LatenessStats, RtGrant, RtOptions, Schedule, TimingSummary, apply_rt_options, monotonic_now_ns,
    sleep_until_ns,
};
use crate::config::RunConfig;
use crate::hooks::RunHooks;
use crate::live::{LiveError, LiveServer, LiveStats};
use crate::node::{NodeError, NodeEvent, NodeSettings, PlantNode, StepOutput};
use crate::recording::{EcuState, PlantState, RunChannels};
use crate::scores::{ScoreAcc, ScoreSample, ScoreSettings, Scores};
use crate::summary::{RunSummary, SummaryAcc};
use hdrhistogram::Histogram;
use hitchbench_can::address_claim::{ECU_NAME, PLANT_NAME, Started, plant_secondary_name};
use hitchbench_can::bus::{MemoryBus, SocketCanBus, SocketCanOptions};
use hitchbench_can::{AnyBus, Bus, BusError, BusEvent, ClaimEvent, Frame, InvalidCounts};
use hitchbench_ecu::adapter::{AdapterError, ClockMode as EcuClock, EcuEvent, EcuNode};
use hitchbench_plant::plant::Plant;
use hitchbench_record::{
    CanDirection, EventKind, LoopTiming, RecordError, Recorder, RecorderOptions, RunEvent, RunInfo,
};
use serde::Serialize;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

mod driver;
mod ecu_process;

use driver::{EcuCommand, LocalEcu, PlantDriver, RemoteEcu};
use ecu_process::{EcuProcess, Running};

/// Which clock drives the run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ClockMode {
    /// Virtual time, one step per tick exchanged with the ECU.
    Lockstep,
    /// Wall-clock periodic loop.
    Realtime,
}

impl ClockMode {
    /// `lockstep` / `realtime`.
    pub fn as_str(self) -> &'static str {
        match self {
            ClockMode::Lockstep => "lockstep",
            ClockMode::Realtime => "realtime",
        }
    }
}

/// Progress callback: (distance [m], simulated time [s]).
pub type ProgressFn = Arc<dyn Fn(f64, f64) + Send + Sync>;

/// How to run.
#[derive(Clone)]
pub struct RunOptions {
    /// Clock.
    pub clock: ClockMode,
    /// SocketCAN interface; `None` = in-memory / in-process.
    pub iface: Option<String>,
    /// Allow transmission on a non-virtual interface.
    pub allow_tx: bool,
    /// Recording path; `None` = no recording (battery and tuning evaluations).
    pub out: Option<PathBuf>,
    /// Replace an existing recording at `out` (`--force`); `false` refuses it
    /// ([`RecorderOptions::overwrite`]).
    pub overwrite: bool,
    /// Write the recording on the run's own thread instead of a writer thread
    /// ([`RecorderOptions::inline`]): for runs that already keep every core busy.
    pub record_inline: bool,
    /// Record `/can/decoded/<message>` channels next to the raw frames (battery runs may
    /// leave them out: their signals are also in `/plant/state` and `/ecu/state`).
    pub record_decoded: bool,
    /// What the run's scores compare against; `None` = [`ScoreSettings`] defaults with the
    /// run's target depth and the plough's working width.
    pub scores: Option<ScoreSettings>,
    /// Real-time thread options.
    pub rt: RtOptions,
    /// hitchbench version.
    pub version: String,
    /// Git revision of the build.
    pub git_revision: String,
    /// Set by SIGINT/SIGTERM: finish the step and stop.
    pub stop: Arc<AtomicBool>,
    /// Called about every 0.1 s of wall time.
    pub progress: Option<ProgressFn>,
    /// A scenario's timeline, node faults and signal and frame faults ([`crate::hooks`]).
    pub hooks: RunHooks,
    /// Run the emulated ECU as its own process, this `hitchbench` executable's `ecu`
    /// subcommand, on `iface` ([`ecu_process`]); `None`: a task in this process.
    pub ecu_process: Option<PathBuf>,
    /// Live view ([`crate::live`]): the recording's channels and messages also go to this
    /// Foxglove WebSocket server (dropped there, never in the recording, when it lags).
    pub live: Option<Arc<LiveServer>>,
}

impl std::fmt::Debug for RunOptions {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RunOptions")
            .field("clock", &self.clock)
            .field("iface", &self.iface)
            .field("out", &self.out)
            .finish_non_exhaustive()
    }
}

/// Latency figures [s].
#[derive(Debug, Clone, Copy, Serialize, PartialEq, Default)]
pub struct LatencySummary {
    /// Samples.
    pub count: u64,
    /// Median.
    pub p50_s: f64,
    /// 99th percentile.
    pub p99_s: f64,
    /// Largest.
    pub max_s: f64,
}

/// What a run returns.
#[derive(Debug, Clone, Serialize)]
pub struct RunReport {
    /// The summary.
    #[serde(flatten)]
    pub summary: RunSummary,
    /// Real-time loop statistics (real time only).
    pub timing: Option<TimingSummary>,
    /// ECU frame arrival to the plant's next transmission (bus runs only).
    pub ecu_to_plant_latency: Option<LatencySummary>,
    /// Real-time privileges obtained.
    pub rt_warnings: Vec<String>,
    /// The run's scores ([`crate::scores`]).
    pub scores: Scores,
    /// What the live view passed on and dropped (runs with [`RunOptions::live`]).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub live: Option<LiveStats>,
}

/// A run that could not be carried out.
#[derive(Debug, thiserror::Error)]
pub enum ServiceError {
    /// Building the plant failed.
    #[error("building the plant: {0}")]
    Plant(#[from] hitchbench_plant::plant::PlantError),
    /// The plant node could not be built.
    #[error(transparent)]
    Node(#[from] NodeError),
    /// The emulated ECU failed.
    #[error("emulated ECU: {0}")]
    Ecu(#[from] AdapterError),
    /// The bus failed.
    #[error(transparent)]
    Bus(#[from] BusError),
    /// The recorder failed.
    #[error(transparent)]
    Record(#[from] RecordError),
    /// The live view could not be started.
    #[error(transparent)]
    Live(LiveError),
    /// The runtime or a thread could not be started.
    #[error("{what}: {source}")]
    Io {
        /// What was being done.
        what: &'static str,
        /// OS error.
        source: std::io::Error,
    },
    /// The plant transmits but the interface is listen-only.
    #[error("the plant must transmit its sensor frames, but {iface} is listen-only: {reason}")]
    ListenOnly {
        /// Interface.
        iface: String,
        /// Why.
        reason: String,
    },
    /// A thread panicked.
    #[error("the {0} thread panicked")]
    Panic(&'static str),
    /// A timeline entry for the emulated ECU in a run without one (a real ECU on the bus).
    #[error(
        "timeline entry {name:?} acts on the emulated ECU, but this run has none ([ecu] emulated = false): a real ECU takes its operator settings from its own HMI"
    )]
    HooksNeedEmulatedEcu {
        /// The entry.
        name: String,
    },
    /// The emulated ECU's own process (`--ecu-process`) could not be started or failed.
    #[error("{detail}")]
    EcuProcess {
        /// What happened, naming the process and interface.
        detail: String,
    },
    /// `--ecu-process` needs a CAN interface and an emulated ECU.
    #[error(
        "the emulated ECU runs as its own process only on a CAN interface (--iface) with [ecu] emulated = true"
    )]
    EcuProcessNeedsInterface,
    /// A scenario's faults do not fit the run's signal map.
    #[error("faults: {0}")]
    Faults(#[from] crate::faults::FaultError),
    /// One of the bench's J1939 addresses is taken ([`crate::claim`]).
    #[error(
        "address claim of the {who} on {iface}: {event}; stopping (another node uses the signal map's address: check the bus, or change plant_address / ecu_address in the map)"
    )]
    AddressConflict {
        /// `plant` or `emulated ECU`.
        who: &'static str,
        /// Interface.
        iface: String,
        /// What happened.
        event: ClaimEvent,
    },
}

fn unix_ns(t: SystemTime) -> u64 {
    t.duration_since(UNIX_EPOCH)
        .map(|d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX))
        .unwrap_or(0)
}

/// Why a run ends after a step, if it does.
fn end_reason(cfg: &RunConfig, out: &StepOutput) -> Option<String> {
    if let Some(d) = cfg.run.distance_m
        && out.outputs.distance_m >= d
    {
        return Some(format!("distance {d} m reached"));
    }
    if let Some(t) = cfg.run.duration_s
        && out.t_s + 0.5 * cfg.run.step_s >= t
    {
        return Some(format!("duration {t} s reached"));
    }
    if out.outputs.flags.engine_stalled
        && cfg.plant.driveline.on_stall == hitchbench_plant::driveline::OnStall::End
    {
        return Some(format!(
            "engine stalled at {:.1} m (driveline.on_stall = \"end\")",
            out.outputs.distance_m
        ));
    }
    if out.outputs.flags.end_of_field {
        return Some(format!("end of field ({} m)", cfg.field.length_m()));
    }
    if let Some(t) = cfg.run.time_limit_s
        && out.t_s + 0.5 * cfg.run.step_s >= t
    {
        return Some(format!(
            "time limit {t:.1} s reached at {:.1} m (3 x distance / wheel speed + 60 s)",
            out.outputs.distance_m
        ));
    }
    None
}

fn event_of(e: &NodeEvent) -> RunEvent {
    match e {
        NodeEvent::EcuTimeout { t_s, silent_s } => RunEvent::new(
            EventKind::EcuTimeout,
            format!(
                "no ECU frame for {silent_s:.3} s at t = {t_s:.3} s: holding the last hitch command"
            ),
        ),
        NodeEvent::EcuResumed { t_s, after_s } => RunEvent::new(
            EventKind::EcuResumed,
            format!("ECU frames back at t = {t_s:.3} s after {after_s:.3} s of timeout"),
        ),
        NodeEvent::InvalidFrame { t_s, kind, detail } => {
            invalid_event("plant", *kind, detail, *t_s)
        }
        NodeEvent::EngineStalled {
            t_s,
            distance_m,
            wheel_torque_nm,
        } => RunEvent::new(
            EventKind::Stall,
            format!(
                "engine stalled at t = {t_s:.3} s, {distance_m:.2} m: the tyres took \
                 {wheel_torque_nm:.0} N m at the wheels, more than the engine gives"
            ),
        ),
    }
}

fn invalid_event(who: &str, kind: hitchbench_can::InvalidKind, detail: &str, t_s: f64) -> RunEvent {
    RunEvent::new(
        EventKind::InvalidFrame,
        format!(
            "{who}: first {kind} frame at t = {t_s:.3} s, ignored: {detail} (further ones are counted in the summary)"
        ),
    )
}

/// Records the emulated ECU's events (clock switch, first invalid frame of a kind).
fn record_ecu_events(ch: &RunChannels, log_ns: u64, t_s: f64, events: Vec<EcuEvent>) {
    for e in events {
        match e {
            EcuEvent::SwitchedToLockstep { .. } => ch.event(
                log_ns,
                RunEvent::new(
                    EventKind::Info,
                    "emulated ECU: auto clock switched to lockstep",
                ),
            ),
            EcuEvent::InvalidFrame { kind, detail } => {
                ch.event(log_ns, invalid_event("emulated ECU", kind, &detail, t_s))
            }
        }
    }
}

/// Shared pieces of a run's loop.
struct Ctx<'a> {
    cfg: &'a RunConfig,
    ch: RunChannels,
    wall_start_ns: u64,
    lockstep: bool,
    acc: SummaryAcc,
    scores: ScoreAcc,
    stop: Arc<AtomicBool>,
    progress: Option<ProgressFn>,
    last_progress: Instant,
    latency: Histogram<u64>,
    ecu_timeouts: u64,
    /// The plant node's invalid-frame counts.
    invalid: InvalidCounts,
    /// The emulated ECU's (when it runs in this process).
    ecu_invalid: Option<InvalidCounts>,
    /// Distance and simulated time when the tractor last made [`STALL_DISTANCE_M`] of progress.
    progress_mark: (f64, f64),
    /// The plant bus's counters and outages, set by the bus drivers when they end.
    bus_summary: BusSummary,
}

/// A run ends as `stalled` when the tractor travels less than this ...
const STALL_DISTANCE_M: f64 = 0.05;
/// ... in this much simulated time (wheel spin at the traction limit, a plough stuck in the
/// ground): a battery or tuning run must end, whatever the controller does.
const STALL_TIME_S: f64 = 30.0;

impl Ctx<'_> {
    /// Log time of simulated time `t_s` (lockstep) or now (real time).
    fn log_ns(&self, t_s: f64) -> u64 {
        self.rec().log_ns(t_s)
    }

    /// Where the driver records ([`driver::Rec`]).
    fn rec(&self) -> driver::Rec<'_> {
        driver::Rec {
            ch: &self.ch,
            lockstep: self.lockstep,
            wall_start_ns: self.wall_start_ns,
        }
    }

    /// Records a step (state, events) and accounts it; returns the end reason if the run ends.
    fn after_step(&mut self, out: &StepOutput) -> Option<String> {
        let log = self.log_ns(out.t_s);
        for e in &out.events {
            self.ch.event(log, event_of(e));
        }
        if self.ch.is_recorded() {
            self.ch.plant_state(
                log,
                &PlantState::new(
                    out.index,
                    out.t_s,
                    out.hitch_command,
                    out.ecu_timeout,
                    out.valve_command,
                    &out.outputs,
                ),
            );
        }
        self.acc.step(&out.outputs, out.t_s);
        self.scores.step(&ScoreSample::of_step(out));
        if let Some(p) = &self.progress
            && self.last_progress.elapsed() >= Duration::from_millis(100)
        {
            p(out.outputs.distance_m, out.t_s);
            self.last_progress = Instant::now();
        }
        if self.stop.load(Ordering::Relaxed) {
            return Some("stopped by signal".to_string());
        }
        let d = out.outputs.distance_m;
        // A standing tractor (wheel speed 0) stalls too, unless a duration bounds the run (a
        // stationary test): without this a zero-speed run with no distance never ended.
        let standing_by_design =
            self.cfg.run.wheel_speed_mps <= 0.0 && self.cfg.run.duration_s.is_some();
        if d - self.progress_mark.0 >= STALL_DISTANCE_M || standing_by_design {
            self.progress_mark = (d, out.t_s);
        } else if out.t_s - self.progress_mark.1 > STALL_TIME_S {
            let why = format!(
                "stalled: {:.3} m travelled in the last {STALL_TIME_S} s at {d:.2} m (slip {:.2}{})",
                d - self.progress_mark.0,
                out.outputs.slip,
                if out.outputs.flags.traction_limited {
                    ", traction-limited"
                } else {
                    ""
                }
            );
            self.ch
                .event(log, RunEvent::new(EventKind::Fault, why.clone()));
            return Some(why);
        }
        end_reason(self.cfg, out)
    }

    fn latency_summary(&self) -> Option<LatencySummary> {
        (!self.latency.is_empty()).then(|| LatencySummary {
            count: self.latency.len(),
            p50_s: self.latency.value_at_quantile(0.5) as f64 * 1e-9,
            p99_s: self.latency.value_at_quantile(0.99) as f64 * 1e-9,
            max_s: self.latency.max() as f64 * 1e-9,
        })
    }
}

/// The score settings of a run without explicit ones: the run's target depth, the plough's
/// working width (bodies x furrow width), the other settings at their defaults.
pub fn default_score_settings(cfg: &RunConfig) -> ScoreSettings {
    let d = &cfg.plant.driveline;
    ScoreSettings {
        target_depth_m: cfg.run.target_depth_m,
        working_width_m: cfg.plant.plough.body_count as f64 * cfg.plant.plough.furrow_width_m,
        engine_reference_speed_rad_s: (d.drive == hitchbench_plant::driveline::Drive::Engine)
            .then_some(d.engine_speed_setpoint_rpm * hitchbench_plant::driveline::RAD_S_PER_RPM),
        planned_distance_m: Some(cfg.run.distance_m.unwrap_or_else(|| cfg.field.length_m())),
        ..ScoreSettings::default()
    }
}

/// Builds the plant node for `cfg`.
pub fn build_node(cfg: &RunConfig, lockstep: bool) -> Result<PlantNode, ServiceError> {
    let plant = Plant::new(cfg.plant.clone(), cfg.field.clone())?;
    Ok(PlantNode::new(
        plant,
        cfg.codec.clone(),
        NodeSettings {
            step_s: cfg.run.step_s,
            wheel_speed_mps: cfg.run.wheel_speed_mps,
            initial_hitch_command: cfg.run.initial_hitch_command,
            ecu_timeout_periods: cfg.run.ecu_timeout_periods,
            lockstep,
        },
    )?)
}

/// Name of the metadata record holding the run's summary and scores (written at the end of a
/// recorded run; a killed run has none).
pub const METADATA_SUMMARY: &str = "hitchbench.summary";

/// The `hitchbench.summary` metadata: `summary` (the [`RunSummary`] as JSON, without
/// `recorded_messages`, `dropped_records` and `recording`, which are not known yet),
/// `scores` and `score_settings` (JSON), `timing` (JSON, real time only).
fn summary_metadata(
    summary: &RunSummary,
    scores: &Scores,
    settings: &ScoreSettings,
    timing: Option<&TimingSummary>,
) -> std::collections::BTreeMap<String, String> {
    let json = |v: serde_json::Result<String>| v.unwrap_or_else(|e| format!("null /* {e} */"));
    let mut m = std::collections::BTreeMap::new();
    let mut s = serde_json::to_value(summary).unwrap_or_default();
    if let Some(o) = s.as_object_mut() {
        for k in ["recorded_messages", "dropped_records", "recording"] {
            o.remove(k);
        }
    }
    m.insert("summary".into(), s.to_string());
    m.insert("scores".into(), json(serde_json::to_string(scores)));
    m.insert(
        "score_settings".into(),
        json(serde_json::to_string(settings)),
    );
    if let Some(t) = timing {
        m.insert("timing".into(), json(serde_json::to_string(t)));
    }
    m
}

/// The recording's run metadata: build, interface, clock, the resolved configuration and the
/// field files' hashes (built only for a recorded run).
fn run_info(cfg: &RunConfig, opts: &RunOptions, interface: &str) -> RunInfo {
    let mut info = RunInfo {
        version: opts.version.clone(),
        git_revision: opts.git_revision.clone(),
        interface: interface.to_string(),
        clock_mode: opts.clock.as_str().to_string(),
        config_name: cfg.name.clone(),
        config_toml: Some(cfg.resolved_toml()),
        ..Default::default()
    };
    for (name, bytes) in cfg.field_files() {
        info.add_field_file(name, &bytes);
    }
    info.extra.insert(
        "ecu".into(),
        if cfg.ecu.is_some() {
            "emulated"
        } else {
            "external"
        }
        .into(),
    );
    info.extra
        .insert("step_s".into(), cfg.run.step_s.to_string());
    info
}

/// Runs `cfg` as `opts` says, recording to `opts.out`. `emulate_ecu` = run the emulated ECU
/// in this process (when `cfg.ecu` is set).
pub fn run(cfg: &RunConfig, opts: &RunOptions) -> Result<RunReport, ServiceError> {
    let interface = opts.iface.clone().unwrap_or_else(|| "mem".to_string());
    let lockstep = opts.clock == ClockMode::Lockstep;
    let recorder = match &opts.out {
        Some(path) => {
            let mut ropts = RecorderOptions {
                inline: opts.record_inline,
                overwrite: opts.overwrite,
                ..RecorderOptions::default()
            };
            ropts.writer.encoding = cfg.record_encoding;
            let tap = opts
                .live
                .as_ref()
                .map(|l| l.tap())
                .transpose()
                .map_err(ServiceError::Live)?;
            Some(Recorder::create_tapped(
                path,
                &ropts,
                &run_info(cfg, opts, &interface),
                tap,
            )?)
        }
        None => None,
    };
    let ch = match &recorder {
        Some(recorder) => {
            let attach_ns = unix_ns(SystemTime::now());
            if !cfg.field_source.bytes.is_empty() {
                recorder.attach(
                    "field",
                    "text/plain",
                    cfg.field_source.bytes.clone(),
                    attach_ns,
                )?;
            }
            recorder.attach(
                "signal-map.toml",
                "application/toml",
                cfg.map_source.bytes.clone(),
                attach_ns,
            )?;
            RunChannels::register(
                recorder.handle(),
                &cfg.codec,
                &interface,
                cfg.ecu.is_some(),
                lockstep,
                opts.record_decoded,
            )?
        }
        None => RunChannels::unrecorded(&cfg.codec),
    };
    let mut ch = ch;
    if opts.iface.is_some() || !lockstep {
        // A run on a bus: failed sends and the socket's counters get their channels.
        ch.register_bus()?;
    }
    let score_settings = opts.scores.unwrap_or_else(|| default_score_settings(cfg));
    let wall_start = SystemTime::now();
    let mut ctx = Ctx {
        cfg,
        ch,
        wall_start_ns: unix_ns(wall_start),
        lockstep,
        acc: SummaryAcc::new(cfg.run.target_depth_m),
        scores: ScoreAcc::new(score_settings),
        stop: opts.stop.clone(),
        progress: opts.progress.clone(),
        last_progress: Instant::now(),
        latency: Histogram::new_with_bounds(1, 60_000_000_000, 3).map_err(|e| {
            ServiceError::Io {
                what: "latency histogram",
                source: std::io::Error::other(e.to_string()),
            }
        })?,
        ecu_timeouts: 0,
        invalid: InvalidCounts::default(),
        ecu_invalid: None,
        progress_mark: (0.0, 0.0),
        bus_summary: BusSummary::default(),
    };
    ctx.ch.event(
        ctx.log_ns(0.0),
        RunEvent::new(
            EventKind::Start,
            format!(
                "run {} on {interface}, {} clock, ECU {}",
                cfg.name,
                opts.clock.as_str(),
                if cfg.ecu.is_some() {
                    "emulated"
                } else {
                    "external"
                }
            ),
        ),
    );
    let wall = Instant::now();
    let mut node = build_node(cfg, lockstep)?;
    let ecu = match &cfg.ecu {
        Some(e) => Some(EcuNode::new(
            *e,
            cfg.codec.clone(),
            if lockstep {
                EcuClock::Lockstep
            } else {
                EcuClock::RealTime
            },
        )?),
        None => None,
    };
    if cfg.ecu.is_none()
        && let Some(a) = opts
            .hooks
            .timeline
            .iter()
            .find(|a| !matches!(a.action, crate::hooks::Action::WheelSpeed(_)))
    {
        drop(ctx);
        if let Some(r) = recorder {
            let _ = r.finish();
        }
        return Err(ServiceError::HooksNeedEmulatedEcu {
            name: a.name.clone(),
        });
    }
    let (ecu, process_exe) = match (&opts.ecu_process, &opts.iface, ecu) {
        (None, _, ecu) => (ecu, None),
        (Some(exe), Some(_), Some(_)) => (None, Some(exe.as_path())),
        (Some(_), _, _) => {
            drop(ctx);
            if let Some(r) = recorder {
                let _ = r.finish();
            }
            return Err(ServiceError::EcuProcessNeedsInterface);
        }
    };
    let result = match (opts.clock, &opts.iface) {
        (ClockMode::Lockstep, None) => {
            pump_in_process(&mut node, ecu, &mut ctx, &opts.hooks).map(|r| (r, None, Vec::new()))
        }
        (ClockMode::Lockstep, Some(iface)) => {
            let process =
                process_exe.map(|exe| ecu_process_of(&ctx, exe, iface, opts.allow_tx, "lockstep"));
            lockstep_process(
                &mut node,
                ecu,
                process,
                &mut ctx,
                iface,
                opts.allow_tx,
                &opts.hooks,
            )
            .map(|r| (r, None, Vec::new()))
        }
        (ClockMode::Realtime, iface) => {
            let process = process_exe
                .zip(iface.as_deref())
                .map(|(exe, i)| ecu_process_of(&ctx, exe, i, opts.allow_tx, "realtime"));
            realtime(node, ecu, process, &mut ctx, iface.as_deref(), opts)
        }
    };
    let wall_s = wall.elapsed().as_secs_f64();
    let (end, timing, rt_warnings) = match result {
        Ok(r) => r,
        Err(e) => {
            ctx.ch.event(
                ctx.log_ns(ctx.acc.sim_time_s()),
                RunEvent::new(EventKind::Fault, e.to_string()),
            );
            drop(ctx);
            if let Some(r) = recorder {
                let _ = r.finish();
            }
            return Err(e);
        }
    };
    let stop_log = ctx.log_ns(ctx.acc.sim_time_s());
    if lockstep {
        // Virtual time has no deadlines: one record with the step count, no lateness.
        let steps = ctx.acc.finish(wall_s).steps;
        ctx.ch.timing(
            stop_log,
            LoopTiming {
                cycle_count: steps,
                overrun_count: 0,
                period_s: cfg.run.step_s,
                window_s: wall_s,
                lateness_p50_s: 0.0,
                lateness_p99_s: 0.0,
                lateness_max_s: 0.0,
            },
        );
    }
    ctx.ch
        .event(stop_log, RunEvent::new(EventKind::Stop, end.clone()));
    let mut summary = ctx.acc.finish(wall_s);
    let latency = ctx.latency_summary();
    let ecu_timeouts = ctx.ecu_timeouts;
    let bus_summary = ctx.bus_summary;
    let (invalid, ecu_invalid) = (ctx.invalid, ctx.ecu_invalid);
    let scores = ctx.scores.finish();
    drop(ctx);
    summary.name = cfg.name.clone();
    summary.clock_mode = opts.clock.as_str().to_string();
    summary.interface = interface;
    summary.end_reason = end;
    summary.ecu_timeouts = ecu_timeouts;
    summary.invalid_frames = invalid;
    summary.ecu_invalid_frames = ecu_invalid;
    summary.overruns = timing.map_or(0, |t| t.overruns);
    if let Some(r) = &recorder {
        // What `run --json` prints, for `hitchbench report` (the counts the recorder knows
        // only when finished are in its own `hitchbench.recording` record).
        r.write_metadata(
            METADATA_SUMMARY,
            summary_metadata(&summary, &scores, &score_settings, timing.as_ref()),
        )?;
    }
    let stats = recorder
        .map(Recorder::finish)
        .transpose()?
        .unwrap_or_default();
    // The recording is finished (its tap dropped): what the live view still queues goes out.
    let live = opts.live.as_ref().map(|l| l.drain());
    summary.dropped_records = stats.dropped_records;
    summary.bus = bus_summary;
    summary.recorded_messages = stats.messages_total;
    summary.recording = opts
        .out
        .as_ref()
        .map(|p| p.display().to_string())
        .unwrap_or_default();
    Ok(RunReport {
        summary,
        timing,
        ecu_to_plant_latency: latency,
        rt_warnings,
        scores,
        live,
    })
}

type Outcome = (String, Option<TimingSummary>, Vec<String>);

/// In-process virtual lockstep: a single-threaded deterministic pump between the plant node and
/// the ECU node ([`driver`]). Frames are recorded as the plant sends (`/can/tx`) and receives
/// (`/can/rx`).
fn pump_in_process(
    node: &mut PlantNode,
    ecu: Option<EcuNode>,
    ctx: &mut Ctx<'_>,
    hooks: &RunHooks,
) -> Result<String, ServiceError> {
    let mut driver = PlantDriver::new(node, hooks, &ctx.cfg.codec, true, false)?;
    let mut ecu = LocalEcu::new(ecu, ctx.cfg.ecu, ctx.cfg.codec.clone(), EcuClock::Lockstep);
    loop {
        let t0 = node.time_of(driver.index());
        // Frames a fault held back (delay, reorder) whose time has come, before this step's.
        let begin = driver.begin(node, &ctx.rec(), &mut ecu)?;
        for f in begin.to_ecu {
            to_local_ecu(&mut driver, node, &mut ecu, ctx, f, t0)?;
        }
        // A babbling node's frames reach both nodes (unless the bus is down). Error frames are
        // refused in process (PlantDriver::new).
        for t in begin.traffic {
            if let crate::faults::BusTraffic::Frame(f) = t {
                let log = ctx.log_ns(t0);
                driver.incoming(node, &ctx.rec(), f, t0, log);
                for f in driver.outgoing(f, t0) {
                    to_local_ecu(&mut driver, node, &mut ecu, ctx, f, t0)?;
                }
            }
        }
        let out = driver.step(node)?;
        let log = ctx.log_ns(out.t_s);
        for f in &out.frames {
            // /can/tx: what the plant sent; the ECU gets it through the faults.
            ctx.ch.frame(CanDirection::Tx, log, f, None);
            for f in driver.outgoing(*f, out.t_s) {
                to_local_ecu(&mut driver, node, &mut ecu, ctx, f, out.t_s)?;
            }
        }
        if let Some(e) = ecu.node.as_mut() {
            record_ecu_events(&ctx.ch, log, out.t_s, e.take_events());
            ctx.ecu_invalid = Some(e.stats().invalid);
        }
        if let Some(end) = driver.end(node, ctx, &out) {
            return Ok(end);
        }
    }
}

/// A plant frame at `t_s` to the ECU of the pump; its answer (and acknowledgement) back to the
/// plant through the faults, its state recorded.
fn to_local_ecu(
    driver: &mut PlantDriver,
    node: &mut PlantNode,
    ecu: &mut LocalEcu,
    ctx: &mut Ctx<'_>,
    frame: Frame,
    t_s: f64,
) -> Result<(), ServiceError> {
    let Some(e) = ecu.node.as_mut() else {
        return Ok(());
    };
    let Some(answer) = e.on_frame(&frame, t_s)? else {
        return Ok(());
    };
    let log = ctx.log_ns(t_s);
    let ack = e.take_ack();
    if ctx.ch.is_recorded()
        && let Some(o) = e.last_outputs()
    {
        ctx.ch.ecu_state(log, &EcuState::new(t_s, o));
    }
    driver.incoming(node, &ctx.rec(), answer, t_s, log);
    if let Some(ack) = ack {
        driver.incoming(node, &ctx.rec(), ack, t_s, log);
    }
    Ok(())
}

fn open_bus(iface: &str, allow_tx: bool) -> Result<AnyBus, ServiceError> {
    Ok(AnyBus::SocketCan(SocketCanBus::open(
        iface,
        &SocketCanOptions {
            allow_tx,
            ..Default::default()
        },
    )?))
}

fn runtime() -> Result<tokio::runtime::Runtime, ServiceError> {
    tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .map_err(|source| ServiceError::Io {
            what: "starting the tokio runtime",
            source,
        })
}

fn check_tx(bus: &impl Bus) -> Result<(), ServiceError> {
    match bus.tx_policy() {
        hitchbench_can::TxPolicy::Allowed { .. } => Ok(()),
        hitchbench_can::TxPolicy::ListenOnly { reason } => Err(ServiceError::ListenOnly {
            iface: bus.name().to_string(),
            reason: reason.clone(),
        }),
    }
}

/// Lockstep on a SocketCAN interface: the plant driver plus (optionally) the emulated ECU on
/// its own socket, both on one tokio runtime. Both claim their addresses first. A scenario's
/// ECU entries go to the ECU's task ([`ecu_supervisor`]): a kill closes its socket, a start
/// opens a new one and claims the address again, as a rebooted ECU does.
fn lockstep_process(
    node: &mut PlantNode,
    ecu: Option<EcuNode>,
    process: Option<EcuProcess>,
    ctx: &mut Ctx<'_>,
    iface: &str,
    allow_tx: bool,
    hooks: &RunHooks,
) -> Result<String, ServiceError> {
    let mut driver = PlantDriver::new(node, hooks, &ctx.cfg.codec, false, true)?;
    let rt = runtime()?;
    rt.block_on(async {
        let bus = open_bus(iface, allow_tx)?;
        check_tx(&bus)?;
        let ebus = match &ecu {
            Some(_) => Some(open_bus(iface, allow_tx)?),
            None => None,
        };
        let log0 = ctx.log_ns(0.0);
        let (plant_claim, ecu_claim, child) = claim_all(
            &bus,
            ebus.as_ref().zip(ecu.as_ref()),
            &node.codec().plant_addresses(),
            &ctx.ch,
            log0,
            process.as_ref(),
        )
        .await?;
        let (stop_tx, stop_rx) = tokio::sync::watch::channel(false);
        let (cmd_tx, cmd_rx) = tokio::sync::mpsc::unbounded_channel();
        let mut remote = RemoteEcu::new(cmd_tx, ecu.is_some() || process.is_some());
        // An ECU process is killed by its supervisor, apart from the bus: the loop waits for
        // the kill before the next tick, so a killed ECU answers no tick after its kill.
        let (kills_tx, kills_rx) = tokio::sync::watch::channel(0_u64);
        let kills_done = process.is_some().then_some(kills_tx);
        if kills_done.is_some() {
            remote = remote.with_kills_done(kills_rx);
        }
        let open_iface = iface.to_string();
        let sup = EcuSupervisor {
            open: Box::new(move || open_bus(&open_iface, allow_tx)),
            claim_on_start: true,
            clock: EcuClock::Lockstep,
            config: ctx.cfg.ecu,
            codec: ctx.cfg.codec.clone(),
            ch: ctx.ch.clone(),
            lockstep_log0_ns: Some(ctx.wall_start_ns),
        };
        let ecu_fut = ecu_host(
            sup,
            ecu.zip(ebus),
            ecu_claim,
            process.zip(Some(child)),
            stop_rx,
            cmd_rx,
            kills_done,
        );
        let watch = Watch::new(Claimant::Plant, &plant_claim, iface);
        let plant_fut = async {
            let r = lockstep_on_bus(&bus, node, ctx, Some(watch), &mut driver, &mut remote).await;
            let _ = stop_tx.send(true);
            r
        };
        let (p, e) = tokio::join!(plant_fut, ecu_fut);
        if let Some(stats) = e? {
            ctx.ecu_invalid = Some(stats.invalid);
        }
        p
    })
}

/// Longest wait of the lockstep loop for a killed ECU process to be reaped.
const KILL_SETTLE: Duration = Duration::from_secs(5);

/// The emulated ECU as its own process ([`ecu_process`]) for this run.
fn ecu_process_of(
    ctx: &Ctx<'_>,
    exe: &std::path::Path,
    iface: &str,
    allow_tx: bool,
    clock: &'static str,
) -> EcuProcess {
    EcuProcess {
        exe: exe.to_path_buf(),
        iface: iface.to_string(),
        clock,
        config: ctx.cfg.ecu.unwrap_or(ctx.cfg.ecu_config),
        can: ctx.cfg.can_files.clone(),
        allow_tx,
        ch: ctx.ch.clone(),
    }
}

/// [`claim_both`] and, at the same time, the first ECU process started and ready (its address
/// claimed) when the ECU runs as one.
async fn claim_all<B: Bus>(
    plant: &B,
    ecu: Option<(&B, &EcuNode)>,
    plant_addresses: &[u8],
    ch: &RunChannels,
    log_ns: u64,
    process: Option<&EcuProcess>,
) -> Result<(Vec<Started>, Option<Started>, Option<Running>), ServiceError> {
    let child = async {
        match process {
            Some(p) => p.spawn(p.config.operator).await.map(Some),
            None => Ok(None),
        }
    };
    let (claimed, child) = tokio::join!(claim_both(plant, ecu, plant_addresses, ch, log_ns), child);
    let (p, e) = claimed?;
    Ok((p, e, child?))
}

/// The emulated ECU's side of a run on a bus: its own process when `process` is given
/// (the first child already running), else a task of this process ([`EcuSupervisor`]).
/// Returns the task's counters (none for a process: it logs its own).
async fn ecu_host(
    sup: EcuSupervisor,
    first: Option<(EcuNode, AnyBus)>,
    claim: Option<Started>,
    process: Option<(EcuProcess, Option<Running>)>,
    stop: tokio::sync::watch::Receiver<bool>,
    commands: tokio::sync::mpsc::UnboundedReceiver<EcuCommand>,
    kills_done: Option<tokio::sync::watch::Sender<u64>>,
) -> Result<Option<hitchbench_ecu::NodeStats>, ServiceError> {
    match process {
        Some((p, child)) => {
            let operator = p.config.operator;
            p.run(child, operator, stop, commands, kills_done)
                .await
                .map(|()| None)
        }
        None => sup.run(first, claim, stop, commands).await,
    }
}

/// The emulated ECU's life on a bus: runs [`ecu_task`] and carries out the timeline's commands
/// ([`driver::EcuCommand`]): a kill ends the task and closes its socket (its state is lost), a
/// start builds the node anew from the configuration with the operator's settings so far, on
/// a new socket that claims the address first.
struct EcuSupervisor {
    /// Opens the ECU's socket for a restart: the interface, or a new in-memory node.
    open: Box<dyn Fn() -> Result<AnyBus, ServiceError>>,
    /// A restarted ECU claims its address (on a CAN interface).
    claim_on_start: bool,
    clock: EcuClock,
    config: Option<hitchbench_ecu::EcuConfig>,
    codec: hitchbench_can::MappedCodec,
    ch: RunChannels,
    /// Log time of simulated time 0 in a lockstep run, where the ECU's records take the
    /// simulated time of the tick they answer ([`ecu_task`]); `None` in real time.
    lockstep_log0_ns: Option<u64>,
}

impl EcuSupervisor {
    async fn run(
        self,
        first: Option<(EcuNode, AnyBus)>,
        mut claim: Option<Started>,
        mut stop: tokio::sync::watch::Receiver<bool>,
        mut commands: tokio::sync::mpsc::UnboundedReceiver<EcuCommand>,
    ) -> Result<Option<hitchbench_ecu::NodeStats>, ServiceError> {
        let mut current = first;
        let mut operator = current.as_ref().map(|(e, _)| *e.operator());
        let mut stats = None;
        loop {
            if let Some((mut e, bus)) = current.take() {
                let end = ecu_task(
                    &bus,
                    &mut e,
                    Some((self.ch.clone(), self.lockstep_log0_ns)),
                    stop.clone(),
                    claim.take(),
                    Some(&mut commands),
                )
                .await?;
                operator = Some(*e.operator());
                stats = Some(e.stats());
                if !end.killed {
                    return Ok(stats);
                }
                drop(bus);
                continue;
            }
            // Not running: wait for a start (other commands have nothing to act on).
            let cmd = tokio::select! {
                biased;
                _ = stop.changed() => return Ok(stats),
                c = commands.recv() => c,
            };
            match cmd {
                None => return Ok(stats),
                Some(EcuCommand::Operator(o)) => operator = Some(o),
                Some(EcuCommand::Kill) => {}
                Some(EcuCommand::Start) => {
                    let Some(config) = self.config else { continue };
                    let mut e = EcuNode::new(config, self.codec.clone(), self.clock)?;
                    if let Some(o) = operator {
                        e.set_operator(o);
                    }
                    let bus = (self.open)()?;
                    if self.claim_on_start {
                        bus.set_filters(&hitchbench_ecu::adapter::claim_filters(&e))?;
                        let log = unix_ns(SystemTime::now());
                        let mut s = crate::claim::claim(
                            &bus,
                            Claimant::Ecu,
                            &[(ECU_NAME, e.address())],
                            &self.ch,
                            log,
                        )
                        .await?;
                        claim = Some(s.swap_remove(0));
                    }
                    current = Some((e, bus));
                }
            }
        }
    }
}

/// Claims the plant's addresses on `plant` (`plant_address` with [`PLANT_NAME`], every other
/// address it sends from with [`plant_secondary_name`]) and, concurrently, the ECU's on its own
/// socket (setting the ECU socket's filters for the claim first).
async fn claim_both<B: Bus>(
    plant: &B,
    ecu: Option<(&B, &EcuNode)>,
    plant_addresses: &[u8],
    ch: &RunChannels,
    log_ns: u64,
) -> Result<(Vec<Started>, Option<Started>), ServiceError> {
    let claims: Vec<_> = plant_addresses
        .iter()
        .enumerate()
        .map(|(i, &a)| {
            let name = if i == 0 {
                PLANT_NAME
            } else {
                plant_secondary_name(a)
            };
            (name, a)
        })
        .collect();
    let p = crate::claim::claim(plant, Claimant::Plant, &claims, ch, log_ns);
    let e = async {
        match ecu {
            Some((b, n)) => {
                b.set_filters(&hitchbench_ecu::adapter::claim_filters(n))?;
                let mut s =
                    crate::claim::claim(b, Claimant::Ecu, &[(ECU_NAME, n.address())], ch, log_ns)
                        .await?;
                Ok::<_, ServiceError>(Some(s.swap_remove(0)))
            }
            None => Ok(None),
        }
    };
    let (p, e) = tokio::join!(p, e);
    Ok((p?, e?))
}

/// The plant's lockstep driver on any [`Bus`]: per step, send the sensor frames and the tick,
/// then wait up to `lockstep_answer_timeout_s` of wall time for the ECU's command frame (other
/// frames are recorded and passed to the node). A missing answer lets the step proceed; the
/// node's ECU-timeout logic then counts simulated time as usual. While a scenario has killed
/// the emulated ECU the driver does not wait (no answer can come).
async fn lockstep_on_bus<B: Bus>(
    bus: &B,
    node: &mut PlantNode,
    ctx: &mut Ctx<'_>,
    mut watch: Option<Watch>,
    driver: &mut PlantDriver,
    ecu: &mut RemoteEcu,
) -> Result<String, ServiceError> {
    let wait = Duration::from_secs_f64(ctx.cfg.run.lockstep_answer_timeout_s);
    let mut last_answer: Option<SystemTime> = None;
    // The scenario's third node (babbling, error frames), opened when first needed.
    let mut third: Option<hitchbench_can::bus::SocketCanTx> = None;
    // Outages and counters are wall-clock things: seconds since the driver started.
    let mut mon = BusMonitor::new(bus.name());
    let wall0 = Instant::now();
    let wall_s = || wall0.elapsed().as_secs_f64();
    loop {
        // A scenario's faults: the plant's frames go on the bus as the faults leave them, the
        // ECU's reach the node through them (frames held back are sent or delivered when due).
        let begin = driver.begin(node, &ctx.rec(), ecu)?;
        if ecu.take_sent() {
            // The ECU's task (or process supervisor) takes the command before the tick; a
            // killed ECU process is gone before it (at most KILL_SETTLE: then the run goes on
            // and says so).
            tokio::task::yield_now().await;
            if !ecu.settle(KILL_SETTLE).await {
                tracing::warn!(
                    "the ECU process was not reaped within {} s of its kill",
                    KILL_SETTLE.as_secs()
                );
            }
        }
        bus_faults(
            &mut third,
            &begin,
            &ctx.rec(),
            bus.name(),
            node.time_of(driver.index()),
        )?;
        let mut send = begin.to_ecu;
        let k = driver.index();
        let out = driver.step(node)?;
        let log = ctx.log_ns(out.t_s);
        for f in &out.frames {
            send.extend(driver.outgoing(*f, out.t_s));
        }
        let mut sent_any = false;
        for (i, f) in send.iter().enumerate() {
            match send_frame(bus, f).await? {
                Ok(()) => {
                    sent_any = true;
                    if i == 0
                        && let Some(t) = last_answer.take()
                    {
                        let ns = SystemTime::now()
                            .duration_since(t)
                            .map_or(0, |d| d.as_nanos() as u64);
                        ctx.latency.saturating_record(ns.max(1));
                    }
                    ctx.ch.frame(CanDirection::Tx, log, f, None);
                }
                Err(e) => {
                    mon.on_not_sent();
                    ctx.ch.tx_failed(log, f, &e.to_string());
                }
            }
        }
        // No answer can come from a killed ECU, nor to frames that did not reach the bus (a
        // down link): then only what is queued already is read.
        let deadline = tokio::time::Instant::now()
            + if ecu.may_answer() && (sent_any || send.is_empty()) {
                wait
            } else {
                Duration::ZERO
            };
        loop {
            match tokio::time::timeout_at(deadline, bus.recv()).await {
                Err(_) => break,
                Ok(Ok(BusEvent::Frame { frame, timestamp })) => {
                    ctx.ch
                        .frame(CanDirection::Rx, log, &frame, Some(unix_ns(timestamp)));
                    if let Some(w) = watch.as_mut() {
                        let answers = match w.on_frame(&frame, Some(&ctx.ch), log) {
                            Ok(f) => f,
                            Err(b) => {
                                let (f, e) = *b;
                                for a in &f {
                                    if let Err(e) = send_frame(bus, a).await? {
                                        tracing::warn!(error = %e, "address-claim answer not sent");
                                    }
                                }
                                return Err(e);
                            }
                        };
                        for a in &answers {
                            if let Err(e) = send_frame(bus, a).await? {
                                tracing::warn!(error = %e, "address-claim answer not sent");
                            }
                            ctx.ch.frame(CanDirection::Tx, log, a, None);
                        }
                        if is_management(&frame) {
                            continue;
                        }
                    }
                    let command = driver.incoming(node, &ctx.rec(), frame, out.t_s, log);
                    if command {
                        last_answer = Some(timestamp);
                    }
                    let answered = if node.acknowledged() {
                        node.take_ack() == Some(PlantNode::tick_sequence(k))
                    } else {
                        command
                    };
                    if answered {
                        break;
                    }
                }
                Ok(Ok(BusEvent::Error(e))) => {
                    if let Some(ev) = mon.on_error_frame(wall_s(), &e) {
                        ctx.ch.event(log, ev);
                    }
                }
                Ok(Ok(BusEvent::InterfaceDown { reason })) => {
                    if let Some(ev) = mon.on_interface_down(wall_s(), &reason) {
                        ctx.ch.event(log, ev);
                    }
                }
                Ok(Ok(BusEvent::InterfaceUp)) => {
                    if let Some(ev) = mon.on_interface_up(wall_s()) {
                        ctx.ch.event(log, ev);
                    }
                }
                Ok(Err(e)) => return Err(e.into()),
            }
        }
        if let Some((ev, rec)) = mon.poll(wall_s(), bus.stats()) {
            ctx.ch.event(log, ev);
            ctx.ch.bus_stats(log, &rec);
        }
        if let Some(end) = driver.end(node, ctx, &out) {
            let st = bus.stats();
            ctx.ch.bus_stats(log, &mon.record(wall_s(), st, true));
            ctx.bus_summary = mon.summary(wall_s(), st);
            return Ok(end);
        }
    }
}

/// How long the third node of [`bus_faults`] waits for room in its socket per frame.
const THIRD_NODE_WAIT: Duration = Duration::from_millis(200);

/// A step's bus faults on a CAN interface ([`driver::Begin`]): the link set down or up, the
/// babbling node's frames and the error frames sent from a socket of their own (`third`, a
/// node besides plant and ECU); the link changes are recorded as events (the windows are
/// already).
fn bus_faults(
    third: &mut Option<hitchbench_can::bus::SocketCanTx>,
    begin: &driver::Begin,
    rec: &driver::Rec<'_>,
    iface: &str,
    t_s: f64,
) -> Result<(), ServiceError> {
    let log = rec.log_ns(t_s);
    for l in &begin.links {
        hitchbench_can::bus::set_link_up(iface, l.up)?;
        rec.ch.event(
            log,
            RunEvent::new(
                EventKind::FaultInjected,
                format!(
                    "{}: {iface} set {} (rtnetlink)",
                    l.name,
                    if l.up { "up" } else { "down" }
                ),
            ),
        );
    }
    if begin.traffic.is_empty() {
        return Ok(());
    }
    if third.is_none() {
        *third = Some(hitchbench_can::bus::SocketCanTx::open(
            iface,
            false,
            1 << 20,
        )?);
    }
    let Some(tx) = third.as_ref() else {
        return Ok(());
    };
    let mut lost = 0u64;
    for t in &begin.traffic {
        // The node sends as fast as the interface takes frames: a full queue waits (at most
        // THIRD_NODE_WAIT in all per frame), a down link loses the frame.
        let deadline = Instant::now() + THIRD_NODE_WAIT;
        // A socket that saw the link go down keeps ENETDOWN pending for its next write (the
        // kernel's raw_notify): one retry, then a down link loses the frame.
        let mut stale_down = true;
        loop {
            let r = match t {
                crate::faults::BusTraffic::Frame(f) => tx.try_send(f),
                crate::faults::BusTraffic::ErrorFrame(class) => tx.try_send_error(*class, [0; 8]),
            };
            match r {
                Ok(hitchbench_can::bus::TxAttempt::Sent) => break,
                Ok(_) if Instant::now() < deadline => {
                    tx.wait_writable(Duration::from_millis(5))?;
                }
                Err(BusError::InterfaceDown { .. }) if stale_down => stale_down = false,
                Ok(_) | Err(BusError::InterfaceDown { .. }) => {
                    lost += 1;
                    break;
                }
                Err(e) => return Err(e.into()),
            }
        }
    }
    if lost > 0 {
        rec.ch.event(
            log,
            RunEvent::new(
                EventKind::FaultInjected,
                format!(
                    "third node: {lost} frame(s) not taken by {iface} (queue full or link down)"
                ),
            ),
        );
    }
    Ok(())
}

/// Sends one frame. `Ok(Err(e))`: the frame did not reach the bus (interface down, transmit
/// queue full past the retry limit, a failed write) and the run goes on: the caller records
/// it as failed, never as sent. `Err`: the run cannot go on (transmission refused, bus closed).
async fn send_frame<B: Bus>(bus: &B, f: &Frame) -> Result<Result<(), BusError>, ServiceError> {
    match bus.send(f).await {
        Ok(()) => Ok(Ok(())),
        Err(e @ (BusError::TxRefused { .. } | BusError::Closed { .. })) => Err(e.into()),
        Err(e) => Ok(Err(e)),
    }
}

/// The emulated ECU on a bus (lockstep or real time per its node), recording `/ecu/state`
/// after each controller step and its events (clock switch, first invalid frame of a kind)
/// in `/run/events`. With `claim` (its address claimed on this bus, see [`claim_both`]) the
/// frames received during the claim are handled first and every frame is checked against the
/// claim. Ends when `stop` turns true or the bus closes; returns the node's counters.
///
/// `ch` is where it records, with the log time of simulated time 0 in a lockstep run: there a
/// record takes the simulated time of the tick the node answered (the plant's log clock, so
/// that a scenario's windows see the ECU's state at the plant's times); else it takes now.
pub(crate) async fn ecu_task<B: Bus>(
    bus: &B,
    node: &mut EcuNode,
    ch: Option<(RunChannels, Option<u64>)>,
    mut stop: tokio::sync::watch::Receiver<bool>,
    claim: Option<Started>,
    mut commands: Option<&mut tokio::sync::mpsc::UnboundedReceiver<EcuCommand>>,
) -> Result<EcuTaskEnd, ServiceError> {
    if !bus.tx_policy().is_allowed() {
        return Err(ServiceError::ListenOnly {
            iface: bus.name().to_string(),
            reason: "the emulated ECU must send its hitch command".into(),
        });
    }
    let (mut watch, deferred) = match claim {
        Some(started) => {
            bus.set_filters(&hitchbench_ecu::adapter::claim_filters(node))?;
            (
                Some(Watch::new(
                    Claimant::Ecu,
                    std::slice::from_ref(&started),
                    bus.name(),
                )),
                started.deferred,
            )
        }
        None => {
            bus.set_filters(&node.receive_filters())?;
            (None, Vec::new())
        }
    };
    let mut deferred = deferred.into_iter();
    let start = tokio::time::Instant::now();
    let since = |t: tokio::time::Instant| t.saturating_duration_since(start).as_secs_f64();
    let (ch, log0_ns) = ch.map_or((None, None), |(c, l)| (Some(c), l));
    // (log time, time) of a record now.
    let stamp = |node: &EcuNode| match (log0_ns, node.lockstep_time_s()) {
        (Some(log0), Some(t)) => (driver::lockstep_log_ns(log0, t), t),
        _ => (
            unix_ns(SystemTime::now()),
            since(tokio::time::Instant::now()),
        ),
    };
    let mut steps = node.stats().steps;
    loop {
        if *stop.borrow() {
            break;
        }
        let deadline = node
            .next_timer_s()
            .map(|t| start + Duration::from_secs_f64(t.max(0.0)));
        let ev = match deferred.next() {
            Some(ev) => Some(Ok(ev)),
            None => tokio::select! {
                biased;
                _ = stop.changed() => break,
                // The timeline's commands first: they were sent before the step's frames.
                c = next_command(commands.as_deref_mut()) => {
                    match c {
                        Some(EcuCommand::Operator(o)) => node.set_operator(o),
                        Some(EcuCommand::Kill) => return Ok(EcuTaskEnd { killed: true }),
                        // Running already, or the channel closed (the plant has ended).
                        Some(EcuCommand::Start) => {}
                        None => commands = None,
                    }
                    continue;
                }
                ev = bus.recv() => Some(ev),
                () = sleep_opt(deadline) => None,
            },
        };
        let out = match ev {
            Some(Ok(BusEvent::Frame { frame, .. })) => {
                if let Some(w) = watch.as_mut() {
                    let log = unix_ns(SystemTime::now());
                    match w.on_frame(&frame, ch.as_ref(), log) {
                        Ok(answers) => {
                            for a in &answers {
                                if let Err(e) = send_frame(bus, a).await? {
                                    tracing::warn!(error = %e, "address-claim answer not sent");
                                }
                            }
                        }
                        Err(b) => {
                            let (answers, e) = *b;
                            for a in &answers {
                                if let Err(e) = send_frame(bus, a).await? {
                                    tracing::warn!(error = %e, "address-claim answer not sent");
                                }
                            }
                            return Err(e);
                        }
                    }
                }
                if watch.is_some() && is_management(&frame) {
                    None
                } else {
                    node.on_frame(&frame, since(tokio::time::Instant::now()))?
                }
            }
            Some(Ok(_)) => None,
            Some(Err(BusError::Closed { .. })) => break,
            Some(Err(e)) => return Err(e.into()),
            None => node.on_timer(since(tokio::time::Instant::now()))?,
        };
        let events = hitchbench_ecu::adapter::log_events(bus.name(), node);
        if let Some(ch) = &ch
            && !events.is_empty()
        {
            let (log, t) = stamp(node);
            record_ecu_events(ch, log, t, events);
        }
        let ack = node.take_ack();
        for f in out.into_iter().chain(ack) {
            if let Err(e) = send_frame(bus, &f).await? {
                // The plant side records what reaches it; the ECU's own socket counts the
                // failure.
                tracing::debug!(error = %e, "emulated ECU: command frame not sent");
            }
        }
        let s = node.stats().steps;
        if s != steps {
            steps = s;
            if let (Some(ch), Some(o)) = (&ch, node.last_outputs()) {
                let (log, t) = stamp(node);
                ch.ecu_state(log, &EcuState::new(t, o));
            }
        }
    }
    Ok(EcuTaskEnd { killed: false })
}

/// How [`ecu_task`] ended.
pub(crate) struct EcuTaskEnd {
    /// By a scenario's kill (else: stopped, or its bus closed).
    pub killed: bool,
}

/// The next timeline command, or never without a channel.
async fn next_command(
    commands: Option<&mut tokio::sync::mpsc::UnboundedReceiver<EcuCommand>>,
) -> Option<EcuCommand> {
    match commands {
        Some(rx) => rx.recv().await,
        None => std::future::pending().await,
    }
}

async fn sleep_opt(deadline: Option<tokio::time::Instant>) {
    match deadline {
        Some(d) => tokio::time::sleep_until(d).await,
        None => std::future::pending().await,
    }
}

/// A frame received by the rx task, for the real-time loop.
struct Received {
    frame: Frame,
    arrival: SystemTime,
    arrival_mono_ns: u64,
}

/// Real time: the loop thread plus tokio I/O (rx task, tx task, optional ECU task).
fn realtime(
    mut node: PlantNode,
    ecu: Option<EcuNode>,
    process: Option<EcuProcess>,
    ctx: &mut Ctx<'_>,
    iface: Option<&str>,
    opts: &RunOptions,
) -> Result<Outcome, ServiceError> {
    let rt = runtime()?;
    let mem = MemoryBus::new();
    let (plant_bus, ecu_bus) = {
        let _guard = rt.enter();
        match iface {
            Some(i) => (
                open_bus(i, opts.allow_tx)?,
                if ecu.is_some() {
                    Some(open_bus(i, opts.allow_tx)?)
                } else {
                    None
                },
            ),
            None => (
                AnyBus::Memory(mem.node("plant")),
                Some(AnyBus::Memory(mem.node("ecu"))),
            ),
        }
    };
    check_tx(&plant_bus)?;
    // On a CAN interface both nodes claim their addresses before the loop starts.
    let (mut plant_watch, ecu_claim, child) = match iface {
        Some(i) => {
            let log0 = unix_ns(SystemTime::now());
            let (p, e, child) = rt.block_on(claim_all(
                &plant_bus,
                ecu_bus.as_ref().zip(ecu.as_ref()),
                &node.codec().plant_addresses(),
                &ctx.ch,
                log0,
                process.as_ref(),
            ))?;
            (Some(Watch::new(Claimant::Plant, &p, i)), e, child)
        }
        None => (None, None, None),
    };
    let (rx_tx, rx_rx) = std::sync::mpsc::channel::<Received>();
    let (tx_tx, mut tx_rx) = tokio::sync::mpsc::unbounded_channel::<Frame>();
    let (stop_tx, stop_rx) = tokio::sync::watch::channel(false);
    let done = Arc::new(AtomicBool::new(false));
    let period_ns = (ctx.cfg.run.step_s * 1e9).round() as u64;
    let report_ns = (ctx.cfg.run.timing_report_s * 1e9).round() as u64;
    let rt_opts = opts.rt;
    let ch = ctx.ch.clone();
    let rx_ch = ctx.ch.clone();
    let done_thread = done.clone();
    let stop_flag = opts.stop.clone();

    // The loop thread owns the node; it hands the step outputs back through a channel so the
    // summary and the progress stay on this thread.
    let (step_tx, step_rx) = std::sync::mpsc::channel::<(StepOutput, u64)>();
    let wall_start_ns = ctx.wall_start_ns;
    // The scenario's hooks on the loop thread (timestamps are now: real time), the ECU's
    // entries to its task, the bus faults on the interface.
    let mut driver = PlantDriver::new(&node, &opts.hooks, &ctx.cfg.codec, false, iface.is_some())?;
    let (cmd_tx, cmd_rx) = tokio::sync::mpsc::unbounded_channel();
    let mut remote = RemoteEcu::new(cmd_tx, ecu.is_some() || process.is_some());
    let fault_iface = iface.map(str::to_string);
    let loop_thread = std::thread::Builder::new()
        .name("hitchbench-plant-rt".into())
        .spawn(move || -> Result<(LatenessStats, RtGrant, crate::node::NodeCounters), ServiceError> {
            let rec = driver::Rec { ch: &ch, lockstep: false, wall_start_ns };
            let mut third = None;
            let grant = apply_rt_options(&rt_opts);
            let mut schedule = Schedule::new(monotonic_now_ns() + period_ns, period_ns);
            let start_ns = schedule.next_deadline_ns();
            let mut stats = LatenessStats::new();
            let mut window = LatenessStats::new();
            let mut next_report = start_ns + report_ns;
            let mut window_start = start_ns;
            let timing_of = |s: &LatenessStats, total: &LatenessStats, window_s: f64| {
                let w = s.summary();
                LoopTiming {
                    cycle_count: total.cycles,
                    overrun_count: total.overruns,
                    period_s: period_ns as f64 * 1e-9,
                    window_s,
                    lateness_p50_s: w.lateness_p50_s,
                    lateness_p99_s: w.lateness_p99_s,
                    lateness_max_s: w.lateness_max_s,
                }
            };
            let mut pending: Vec<Received> = Vec::new();
            loop {
                sleep_until_ns(schedule.next_deadline_ns());
                let timing = schedule.on_wake(monotonic_now_ns());
                let t_s = timing.index as f64 * period_ns as f64 * 1e-9;
                driver.set_index(timing.index);
                let begin = driver.begin(&mut node, &rec, &mut remote)?;
                match fault_iface.as_deref() {
                    Some(i) => bus_faults(&mut third, &begin, &rec, i, t_s)?,
                    // On the in-memory bus a babbling node's frames go out with the plant's.
                    None => {
                        for t in &begin.traffic {
                            if let crate::faults::BusTraffic::Frame(f) = t {
                                let _ = tx_tx.send(*f);
                            }
                        }
                    }
                }
                pending.extend(rx_rx.try_iter());
                let mut newest: Option<SystemTime> = None;
                // The rx task recorded these already (`/can/rx`, the socket's view); the driver
                // records nothing on a bus, so no log time is needed per frame.
                let log = 0;
                for r in pending.drain(..) {
                    let at = r.arrival_mono_ns.saturating_sub(start_ns) as f64 * 1e-9;
                    if driver.incoming(&mut node, &rec, r.frame, at.min(t_s), log) {
                        newest = Some(r.arrival);
                    }
                }
                let out = driver.step(&mut node)?;
                let now_ns = unix_ns(SystemTime::now());
                // Recorded by the tx task once the kernel took it (or as failed).
                for f in begin.to_ecu {
                    let _ = tx_tx.send(f);
                }
                for f in &out.frames {
                    for f in driver.outgoing(*f, out.t_s) {
                        let _ = tx_tx.send(f);
                    }
                }
                driver.finish(&rec);
                let latency_ns = newest.and_then(|a| SystemTime::now().duration_since(a).ok()).map(|d| d.as_nanos() as u64);
                let finished = monotonic_now_ns();
                let before = stats.overruns;
                stats.record(&timing, finished, period_ns);
                window.record(&timing, finished, period_ns);
                if stats.overruns > before {
                    ch.event(
                        now_ns,
                        RunEvent::new(
                            EventKind::Overrun,
                            format!(
                                "cycle {} woke {:.3} ms late, worked {:.3} ms, skipped {} deadline(s) (period {:.3} ms)",
                                timing.index,
                                timing.lateness_ns as f64 * 1e-6,
                                finished.saturating_sub(timing.deadline_ns + timing.lateness_ns) as f64 * 1e-6,
                                timing.skipped,
                                period_ns as f64 * 1e-6
                            ),
                        ),
                    );
                }
                if finished >= next_report {
                    ch.timing(now_ns, timing_of(&window, &stats, (finished - window_start) as f64 * 1e-9));
                    window = LatenessStats::new();
                    window_start = finished;
                    next_report = finished + report_ns;
                }
                let stop_now = done_thread.load(Ordering::Relaxed) || stop_flag.load(Ordering::Relaxed);
                if step_tx.send((out, latency_ns.unwrap_or(0))).is_err() || stop_now {
                    break;
                }
            }
            let end_ns = unix_ns(SystemTime::now());
            ch.timing(end_ns, timing_of(&stats, &stats, (monotonic_now_ns() - start_ns) as f64 * 1e-9));
            let _ = wall_start_ns;
            Ok((stats, grant, node.counters()))
        })
        .map_err(|source| ServiceError::Io {
            what: "starting the real-time loop thread",
            source,
        })?;

    // I/O tasks and the consumer of step outputs. The monitor is shared by the tasks, which
    // all run on this thread (current-thread runtime) and never hold it across an await.
    let plant_bus = Arc::new(plant_bus);
    let mon = std::cell::RefCell::new(BusMonitor::new(plant_bus.name()));
    let wall0 = Instant::now();
    let wall_s = move || wall0.elapsed().as_secs_f64();
    let io = async {
        let mon = &mon;
        let rx_bus = plant_bus.clone();
        let mut rx_stop = stop_rx.clone();
        let rx_done = done.clone();
        let rx_task = async move {
            loop {
                let ev = tokio::select! {
                    biased;
                    _ = rx_stop.changed() => break,
                    ev = rx_bus.recv() => ev,
                };
                match ev {
                    Ok(BusEvent::Frame { frame, timestamp }) => {
                        let mono = monotonic_now_ns();
                        let now_ns = unix_ns(SystemTime::now());
                        rx_ch.frame(CanDirection::Rx, now_ns, &frame, Some(unix_ns(timestamp)));
                        if let Some(w) = plant_watch.as_mut() {
                            let (answers, fatal) = match w.on_frame(&frame, Some(&rx_ch), now_ns) {
                                Ok(a) => (a, None),
                                Err(b) => (b.0, Some(b.1)),
                            };
                            for a in &answers {
                                if let Err(e) = send_frame(&*rx_bus, a).await? {
                                    tracing::warn!(error = %e, "address-claim answer not sent");
                                }
                                rx_ch.frame(CanDirection::Tx, now_ns, a, None);
                            }
                            if let Some(e) = fatal {
                                rx_done.store(true, Ordering::Relaxed);
                                return Err(e);
                            }
                            if is_management(&frame) {
                                continue;
                            }
                        }
                        if rx_tx
                            .send(Received {
                                frame,
                                arrival: timestamp,
                                arrival_mono_ns: mono,
                            })
                            .is_err()
                        {
                            break;
                        }
                    }
                    Ok(BusEvent::Error(e)) => {
                        if let Some(ev) = mon.borrow_mut().on_error_frame(wall_s(), &e) {
                            rx_ch.event(unix_ns(SystemTime::now()), ev);
                        }
                    }
                    Ok(BusEvent::InterfaceDown { reason }) => {
                        // The socket reports the outage once; the next recv waits (polling
                        // the interface's flags, no busy loop) until it is up.
                        if let Some(ev) = mon.borrow_mut().on_interface_down(wall_s(), &reason) {
                            rx_ch.event(unix_ns(SystemTime::now()), ev);
                        }
                    }
                    Ok(BusEvent::InterfaceUp) => {
                        if let Some(ev) = mon.borrow_mut().on_interface_up(wall_s()) {
                            rx_ch.event(unix_ns(SystemTime::now()), ev);
                        }
                    }
                    Err(BusError::Closed { .. }) => break,
                    Err(e) => return Err(ServiceError::from(e)),
                }
            }
            Ok(())
        };
        let tx_bus = plant_bus.clone();
        let mut tx_stop = stop_rx.clone();
        let tx_ch = ctx.ch.clone();
        let tx_task = async move {
            loop {
                let f = tokio::select! {
                    biased;
                    _ = tx_stop.changed() => break,
                    f = tx_rx.recv() => match f { Some(f) => f, None => break },
                };
                // `/can/tx` only once the kernel took the frame; else `/can/tx_failed`.
                match send_frame(&*tx_bus, &f).await? {
                    Ok(()) => tx_ch.frame(CanDirection::Tx, unix_ns(SystemTime::now()), &f, None),
                    Err(e) => {
                        mon.borrow_mut().on_not_sent();
                        tx_ch.tx_failed(unix_ns(SystemTime::now()), &f, &e.to_string());
                    }
                }
            }
            Ok::<(), ServiceError>(())
        };
        let ecu_stop = stop_rx.clone();
        let open_iface = iface.map(str::to_string);
        let allow_tx = opts.allow_tx;
        let sup = EcuSupervisor {
            open: Box::new(move || match &open_iface {
                Some(i) => open_bus(i, allow_tx),
                None => Ok(AnyBus::Memory(mem.node("ecu"))),
            }),
            claim_on_start: iface.is_some(),
            clock: EcuClock::RealTime,
            config: ctx.cfg.ecu,
            codec: ctx.cfg.codec.clone(),
            ch: ctx.ch.clone(),
            lockstep_log0_ns: None,
        };
        let ecu_task_fut = ecu_host(
            sup,
            ecu.zip(ecu_bus),
            ecu_claim,
            process.zip(Some(child)),
            ecu_stop,
            cmd_rx,
            // Real time: a kill takes the time it takes, as on a real bench.
            None,
        );
        // Consume step outputs on a blocking-friendly poll (the loop thread sends every step).
        let stats_bus = plant_bus.clone();
        let consume = async {
            let mut end = None;
            loop {
                match step_rx.try_recv() {
                    Ok((out, latency_ns)) => {
                        if latency_ns > 0 {
                            ctx.latency.saturating_record(latency_ns);
                        }
                        if let Some((ev, rec)) = mon.borrow_mut().poll(wall_s(), stats_bus.stats())
                        {
                            let now = unix_ns(SystemTime::now());
                            ctx.ch.event(now, ev);
                            ctx.ch.bus_stats(now, &rec);
                        }
                        if end.is_none()
                            && let Some(e) = ctx.after_step(&out)
                        {
                            end = Some(e);
                            done.store(true, Ordering::Relaxed);
                        }
                    }
                    Err(std::sync::mpsc::TryRecvError::Empty) => {
                        tokio::time::sleep(Duration::from_millis(2)).await;
                    }
                    Err(std::sync::mpsc::TryRecvError::Disconnected) => break,
                }
            }
            let _ = stop_tx.send(true);
            end
        };
        let (end, r1, r2, r3) = tokio::join!(consume, rx_task, tx_task, ecu_task_fut);
        (end, r1.and(r2).and(r3))
    };
    let (end, io_result) = rt.block_on(io);
    let st = plant_bus.stats();
    let m = mon.borrow();
    ctx.ch
        .bus_stats(unix_ns(SystemTime::now()), &m.record(wall_s(), st, true));
    ctx.bus_summary = m.summary(wall_s(), st);
    drop(m);
    let (stats, grant, counters) = loop_thread
        .join()
        .map_err(|_| ServiceError::Panic("real-time loop"))??;
    if let Some(ecu_stats) = io_result? {
        ctx.ecu_invalid = Some(ecu_stats.invalid);
    }
    ctx.ecu_timeouts = counters.ecu_timeouts;
    ctx.invalid = counters.invalid;
    let end = end.unwrap_or_else(|| "stopped by signal".to_string());
    Ok((end, Some(stats.summary()), grant.warnings))
}
