//! The replay transmitter (`hitchbench replay`): retransmits recorded frames with the
//! recording's timing on a CAN interface.
//!
//! The schedule (absolute deadlines from the recorded log times) comes from the sans-IO
//! [`hitchbench_record::replay`] ([`Window`], [`Plan`]); this module is its I/O edge:
//! [`select`] makes the planning pass over the file, [`for_each_scheduled`] walks the schedule
//! without sending (the dry run), and [`replay`] runs it: a reading thread streams the
//! selected frames of each loop from the file in log-time order into a bounded queue
//! ([`READ_AHEAD`] frames), and a dedicated thread (SCHED_FIFO where permitted, a warning where
//! not; timer slack 1 ns) sleeps with `clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME)` until
//! [`TxSettings::spin_ns`] before `start + deadline`, spins on CLOCK_MONOTONIC for the rest,
//! then writes the frame with one non-blocking `write(2)` on a transmit-only socket
//! ([`SocketCanTx`]: SO_SNDBUF [`TxSettings::sndbuf_bytes`], receives nothing; a full queue is
//! retried and counted, never dropped). The timing error of a frame is the clock read right
//! after the accepted write returned minus its deadline; the deadlines stay absolute, so a late
//! frame does not delay the ones after it. [`Sent`] gathers that error and where it came from
//! (wake-up vs write, sleep overshoot, stalls seen while spinning, retries) frame by frame in
//! HDR histograms ([`TimingSummary`]: bounded memory however long the replay). Setting the
//! `stop` flag (the CLI's SIGINT/SIGTERM handler) ends the replay before the next frame; the
//! `record` file is finalised. The CAN layer's transmit rule holds: virtual interfaces only,
//! others with `allow_tx`. The CLI (`src/cmd/replay.rs`) parses arguments, installs the signal
//! handlers and prints.

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use hitchbench_can::bus::{SocketCanTx, TxAttempt};
use hitchbench_can::{BusError, Frame};
use hitchbench_record::replay::{Plan, ReplayError, ReplayOptions, TimingSummary, Window};
use hitchbench_record::{
    CanDirection, CanFrameRecord, EventKind, RecordError, RecordedCanFrame, Recorder,
    RecorderOptions, RecordingReader, RunEvent, RunInfo,
};

/// A replay that cannot run.
#[derive(Debug, thiserror::Error)]
pub enum ReplayRunError {
    /// Reading the recording's frames failed.
    #[error("reading the CAN frames of {}", path.display())]
    ReadFrames {
        /// The recording.
        path: PathBuf,
        /// Why.
        #[source]
        source: RecordError,
    },
    /// The options are invalid.
    #[error("replay options")]
    Options(#[source] ReplayError),
    /// The schedule cannot be made (too large).
    #[error("replaying {}", path.display())]
    Plan {
        /// The recording.
        path: PathBuf,
        /// Why.
        #[source]
        source: ReplayError,
    },
    /// No frame matches the window and filters.
    #[error(
        "{}: no frame matches the selection ({recorded} CAN frames recorded); check --from/--to, --only, --pgn, --source",
        path.display()
    )]
    NothingSelected {
        /// The recording.
        path: PathBuf,
        /// CAN frames in the recording.
        recorded: u64,
    },
    /// The interface refused (opening, transmit policy, a write).
    #[error(transparent)]
    Bus(#[from] BusError),
    /// The recording of what was sent cannot be created.
    #[error("creating the replay recording {}", path.display())]
    CreateRecording {
        /// The `record` path.
        path: PathBuf,
        /// Why.
        #[source]
        source: RecordError,
    },
    /// Recording what was sent failed.
    #[error(transparent)]
    Record(#[from] RecordError),
    /// A thread could not be started.
    #[error("starting {what}")]
    Spawn {
        /// Which thread.
        what: &'static str,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
    /// A thread panicked.
    #[error("{0} panicked")]
    Panicked(&'static str),
}

/// The frames a replay sends: the planning pass's result.
#[derive(Debug, Clone)]
pub struct Selection {
    /// The window and filters.
    pub window: Window,
    /// The schedule.
    pub plan: Plan,
    /// CAN frames in the recording.
    pub recorded: u64,
    /// Selected frames (per loop) that are remote, error or CAN FD frames: not sent.
    pub unsendable: u64,
}

impl Selection {
    /// The frames to send over all loops.
    pub fn scheduled(&self) -> u64 {
        self.plan
            .frames_total()
            .saturating_sub(self.unsendable.saturating_mul(u64::from(self.plan.loops)))
    }
}

/// The planning pass: which frames of `r` the window and filters of `options` select (counts
/// and times only). Refuses invalid options, a schedule that is too large and an empty
/// selection.
pub fn select(r: &RecordingReader, options: &ReplayOptions) -> Result<Selection, ReplayRunError> {
    let start_ns = r.time_range_ns().map_or(0, |(a, _)| a);
    let mut window = Window::new(start_ns, options).map_err(ReplayRunError::Options)?;
    let mut recorded = 0u64;
    let mut unsendable = 0u64;
    r.for_each_can_frame(&[CanDirection::Rx, CanDirection::Tx], |f| {
        recorded += 1;
        if window.offer(&f).is_some() && to_frame(&f.frame).is_none() {
            unsendable += 1;
        }
        Ok::<(), RecordError>(())
    })
    .map_err(|source| ReplayRunError::ReadFrames {
        path: r.path().to_path_buf(),
        source,
    })?;
    let plan = window.plan();
    plan.check_size().map_err(|source| ReplayRunError::Plan {
        path: r.path().to_path_buf(),
        source,
    })?;
    if unsendable > 0 {
        tracing::warn!(
            "{unsendable} selected frames (per loop) are remote, error or CAN FD frames and are not sent"
        );
    }
    if plan.selected_per_loop == 0 {
        return Err(ReplayRunError::NothingSelected {
            path: r.path().to_path_buf(),
            recorded,
        });
    }
    Ok(Selection {
        window,
        plan,
        recorded,
        unsendable,
    })
}

/// The schedule without sending (the dry run): `f(deadline_ns, frame)` for every selected
/// frame of every loop, in order; deadlines in ns after the replay's start.
pub fn for_each_scheduled<E: From<RecordError>>(
    r: &RecordingReader,
    selection: &Selection,
    mut f: impl FnMut(u64, &RecordedCanFrame) -> Result<(), E>,
) -> Result<(), E> {
    let plan = &selection.plan;
    for k in 0..plan.loops {
        r.for_each_can_frame(&[CanDirection::Rx, CanDirection::Tx], |frame| {
            let Some(dt) = selection.window.offset_ns(&frame) else {
                return Ok(());
            };
            f(plan.deadline_ns(dt, k), &frame)
        })?;
    }
    Ok(())
}

/// The classic frame to send for a recorded one; `None` for remote, error and CAN FD frames,
/// which the bench's CAN layer does not transmit.
pub fn to_frame(f: &CanFrameRecord) -> Option<Frame> {
    if f.rtr || f.error {
        return None;
    }
    if f.extended {
        Frame::extended(f.id, f.data())
    } else {
        Frame::standard(u16::try_from(f.id).ok()?, f.data())
    }
}

fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: clock_gettime writes into a live timespec.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    (ts.tv_sec as u64).saturating_mul(1_000_000_000) + ts.tv_nsec as u64
}

/// Sleeps until CLOCK_MONOTONIC reads `t_ns` (absolute: no drift from the sleep's own cost).
/// Returns early (the caller re-checks) when a signal interrupts the sleep.
fn sleep_until_ns(t_ns: u64) {
    let ts = libc::timespec {
        tv_sec: (t_ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (t_ns % 1_000_000_000) as libc::c_long,
    };
    // SAFETY: clock_nanosleep reads a live timespec; the remainder pointer may be null with
    // TIMER_ABSTIME.
    unsafe {
        libc::clock_nanosleep(
            libc::CLOCK_MONOTONIC,
            libc::TIMER_ABSTIME,
            &ts,
            std::ptr::null_mut(),
        )
    };
}

/// The longest single sleep: a stop request (SIGINT/SIGTERM, handled on another thread) is
/// seen at least this often even across a long gap in the recording.
const MAX_SLEEP_NS: u64 = 50_000_000;

/// What one wait for a deadline saw.
#[derive(Debug, Clone, Copy, Default)]
struct Waited {
    /// The deadline came (`false`: a stop request came first).
    reached: bool,
    /// How late the last sleep (to the spin point) returned, ns (0 if it did not sleep there).
    sleep_late_ns: u64,
    /// The largest gap between two clock reads while spinning, ns: the thread (or the whole
    /// virtual CPU) was not running for that long.
    max_spin_gap_ns: u64,
}

/// Waits until CLOCK_MONOTONIC reads `deadline_ns`: sleeps (absolute) to `spin_ns` before it,
/// then spins on the clock, because a timer wake-up is late by the kernel's and the
/// hypervisor's wake-up latency while a running thread sees the deadline pass at once.
/// Stops early when `stop` is set.
fn wait_until(deadline_ns: u64, spin_ns: u64, stop: &AtomicBool) -> Waited {
    let mut w = Waited::default();
    let sleep_to = deadline_ns.saturating_sub(spin_ns);
    loop {
        if stop.load(Ordering::Relaxed) {
            return w;
        }
        let now = monotonic_ns();
        if now >= deadline_ns {
            w.reached = true;
            return w;
        }
        if now < sleep_to {
            let target = sleep_to.min(now + MAX_SLEEP_NS);
            sleep_until_ns(target);
            if target == sleep_to {
                w.sleep_late_ns = monotonic_ns().saturating_sub(sleep_to);
            }
            continue;
        }
        let mut prev = now;
        loop {
            std::hint::spin_loop();
            let t = monotonic_ns();
            w.max_spin_gap_ns = w.max_spin_gap_ns.max(t.saturating_sub(prev));
            prev = t;
            if t >= deadline_ns {
                break;
            }
        }
        w.reached = true;
        return w;
    }
}

fn wall_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}

/// SCHED_FIFO for the sending thread (as root / with CAP_SYS_NICE), which keeps other load on
/// the machine from delaying a wake-up or a send; a warning where it is refused. Timer slack
/// 1 ns either way (the default 50 us is added to every sleep of a SCHED_OTHER thread).
fn try_realtime_priority() -> bool {
    let param = libc::sched_param { sched_priority: 50 };
    // SAFETY: sched_setscheduler on the calling thread (pid 0) with a live sched_param.
    let r = unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) };
    let err = std::io::Error::last_os_error();
    // SAFETY: prctl with integer arguments only.
    unsafe { libc::prctl(libc::PR_SET_TIMERSLACK, 1 as libc::c_ulong, 0, 0, 0) };
    if r == 0 {
        tracing::debug!("replay thread runs SCHED_FIFO 50");
        true
    } else {
        tracing::warn!(
            "replay thread stays SCHED_OTHER ({err}): other load can delay frames; run as root \
             or give the binary CAP_SYS_NICE (`sudo setcap cap_sys_nice+ep hitchbench`) for \
             SCHED_FIFO"
        );
        false
    }
}

/// The sent frames' clock readings (CLOCK_MONOTONIC, ns), summarised as they come so that a
/// replay of any length holds the same five histograms (about 270 kB each).
#[derive(Debug, Default)]
pub struct Sent {
    /// Frames sent.
    pub count: u64,
    /// Deadline -> the accepted `write(2)` returned.
    pub total: TimingSummary,
    /// Deadline -> the wait for it ended.
    pub wake: TimingSummary,
    /// Wake-up -> the accepted write returned.
    pub write: TimingSummary,
    /// How late the last sleep before the spin returned.
    pub sleep_late: TimingSummary,
    /// The longest gap between clock reads while spinning.
    pub spin_gap: TimingSummary,
    /// Writes refused for a full queue, in all.
    pub retries: u64,
}

impl Sent {
    fn push(&mut self, deadline: u64, woke: u64, written: u64, retries: u32, waited: &Waited) {
        self.count += 1;
        self.total.push(deadline, written);
        self.wake.push(deadline, woke);
        self.write.push(woke, written);
        self.sleep_late.push(0, waited.sleep_late_ns);
        self.spin_gap.push(0, waited.max_spin_gap_ns);
        self.retries += u64::from(retries);
    }
}

/// How the replay thread sends.
#[derive(Debug, Clone)]
pub struct TxSettings {
    /// Allow transmitting on a non-virtual interface.
    pub allow_tx: bool,
    /// Replace an existing `record` file.
    pub force: bool,
    /// Spin on the clock for this long before each deadline instead of sleeping [ns].
    pub spin_ns: u64,
    /// SO_SNDBUF of the transmit socket [bytes].
    pub sndbuf_bytes: usize,
    /// The binary's version, for the `record` file's run metadata.
    pub version: String,
}

/// What a replay did.
#[derive(Debug)]
pub struct Outcome {
    /// The sent frames' timing.
    pub sent: Sent,
    /// Frames scheduled over all loops.
    pub scheduled: u64,
    /// Stopped by the `stop` flag before the end.
    pub interrupted: bool,
    /// From the replay's start to its end [s].
    pub elapsed_s: f64,
    /// The sending thread ran SCHED_FIFO.
    pub realtime: bool,
    /// The socket's SO_SNDBUF as the kernel set it.
    pub sndbuf_bytes: Option<usize>,
    /// The `record` file and its dropped records.
    pub recorded: Option<(PathBuf, u64)>,
}

/// Runs the replay of `selection` from `r` on `iface` (module docs), recording what was sent
/// to `record` if given, until the end or until `stop` is set.
pub fn replay(
    r: RecordingReader,
    selection: Selection,
    iface: String,
    settings: TxSettings,
    record: Option<PathBuf>,
    stop: Arc<AtomicBool>,
) -> Result<Outcome, ReplayRunError> {
    let scheduled = selection.scheduled();
    let Selection { window, plan, .. } = selection;
    let (items_tx, items) = std::sync::mpsc::sync_channel::<Item>(READ_AHEAD);
    let reader = std::thread::Builder::new()
        .name("hitchbench-replay-read".into())
        .spawn(move || produce(&r, &window, &plan, &items_tx))
        .map_err(|source| ReplayRunError::Spawn {
            what: "the replay's reading thread",
            source,
        })?;
    let handle = std::thread::Builder::new()
        .name("hitchbench-replay".into())
        .spawn(move || transmit(&iface, &settings, record, &items, scheduled, &stop))
        .map_err(|source| ReplayRunError::Spawn {
            what: "the replay thread",
            source,
        })?;
    let out = handle
        .join()
        .map_err(|_| ReplayRunError::Panicked("the replay thread"))?;
    // The replay thread has dropped its receiver, so the reading thread ends too.
    let read = reader
        .join()
        .map_err(|_| ReplayRunError::Panicked("the replay's reading thread"))?;
    let out = out?;
    read?;
    Ok(out)
}

/// Writes `frame`, retrying while a queue is full (never dropping it): a full socket buffer
/// waits for POLLOUT, a full device queue (ENOBUFS, not pollable) backs off 20 us .. 1 ms.
/// `Ok(None)` when `stop` was set while the queue stayed full (a real bus without
/// acknowledgement can stay full forever; Ctrl-C must still end the replay).
fn send_frame(
    tx: &SocketCanTx,
    frame: &Frame,
    stop: &AtomicBool,
) -> Result<Option<(u64, u32)>, BusError> {
    let mut retries = 0u32;
    let mut backoff_ns = 20_000u64;
    loop {
        match tx.try_send(frame)? {
            TxAttempt::Sent => return Ok(Some((monotonic_ns(), retries))),
            TxAttempt::SocketFull => {
                tx.wait_writable(std::time::Duration::from_millis(10))?;
            }
            TxAttempt::DeviceQueueFull => {
                sleep_until_ns(monotonic_ns() + backoff_ns);
                backoff_ns = (backoff_ns * 2).min(1_000_000);
            }
        }
        retries = retries.saturating_add(1);
        if stop.load(Ordering::Relaxed) {
            return Ok(None);
        }
    }
}

/// One frame for the replay thread, produced by the reading thread in deadline order.
struct Item {
    deadline_ns: u64,
    frame: Frame,
    recorded: CanFrameRecord,
}

/// Frames read ahead of the replay thread: at 5 kframe/s about 1.6 s, far more than reading
/// and decompressing a chunk takes.
pub const READ_AHEAD: usize = 8192;

/// The reading side of a replay: streams the selected frames of every loop from the file in
/// log-time order into `tx` (bounded: memory is a chunk plus [`READ_AHEAD`] frames, whatever
/// the recording's size or the loop count). Ends early when the replay thread hangs up.
fn produce(
    r: &RecordingReader,
    window: &Window,
    plan: &Plan,
    tx: &std::sync::mpsc::SyncSender<Item>,
) -> Result<(), ReplayRunError> {
    enum Stop {
        HungUp,
        Error(hitchbench_record::RecordError),
    }
    impl From<hitchbench_record::RecordError> for Stop {
        fn from(e: hitchbench_record::RecordError) -> Self {
            Stop::Error(e)
        }
    }
    for k in 0..plan.loops {
        let res = r.for_each_can_frame(&[CanDirection::Rx, CanDirection::Tx], |f| {
            let Some(dt) = window.offset_ns(&f) else {
                return Ok(());
            };
            let Some(frame) = to_frame(&f.frame) else {
                return Ok(());
            };
            tx.send(Item {
                deadline_ns: plan.deadline_ns(dt, k),
                frame,
                recorded: f.frame,
            })
            .map_err(|_| Stop::HungUp)
        });
        match res {
            Ok(()) => {}
            Err(Stop::HungUp) => return Ok(()),
            Err(Stop::Error(source)) => {
                return Err(ReplayRunError::ReadFrames {
                    path: r.path().to_path_buf(),
                    source,
                });
            }
        }
    }
    Ok(())
}

fn transmit(
    iface: &str,
    settings: &TxSettings,
    record: Option<PathBuf>,
    items: &std::sync::mpsc::Receiver<Item>,
    scheduled: u64,
    stop: &AtomicBool,
) -> Result<Outcome, ReplayRunError> {
    let tx = SocketCanTx::open(iface, settings.allow_tx, settings.sndbuf_bytes)?;
    tx.tx_policy().check(iface)?;
    let recorder = match &record {
        Some(path) => {
            let info = RunInfo {
                version: settings.version.clone(),
                git_revision: "unknown".into(),
                interface: iface.into(),
                clock_mode: "realtime".into(),
                config_name: "replay".into(),
                ..RunInfo::default()
            };
            let ropts = RecorderOptions {
                overwrite: settings.force,
                ..RecorderOptions::default()
            };
            let rec = Recorder::create(path, &ropts, &info).map_err(|source| {
                ReplayRunError::CreateRecording {
                    path: path.clone(),
                    source,
                }
            })?;
            let id = rec.add_can_interface(iface)?;
            Some((rec, id))
        }
        None => None,
    };
    if let Some((rec, _)) = &recorder {
        rec.try_record_event(wall_ns(), RunEvent::new(EventKind::Start, "replay started"));
    }
    let realtime = try_realtime_priority();
    let mut sent = Sent::default();
    let mut interrupted = false;
    // The first frame is read before the clock starts; then a short lead so the first
    // deadline is not already past when the loop starts.
    let mut next = items.recv().ok();
    let t0 = monotonic_ns() + 20_000_000;
    while let Some(item) = next.take() {
        let deadline = t0 + item.deadline_ns;
        let waited = wait_until(deadline, settings.spin_ns, stop);
        if !waited.reached {
            interrupted = true;
            break;
        }
        let woke = monotonic_ns();
        let Some((written, retries)) = send_frame(&tx, &item.frame, stop)? else {
            interrupted = true;
            break;
        };
        sent.push(deadline, woke, written, retries, &waited);
        if let Some((rec, id)) = &recorder {
            rec.try_record_can(CanDirection::Tx, *id, wall_ns(), item.recorded);
        }
        next = items.recv().ok();
    }
    let elapsed_s = (monotonic_ns().saturating_sub(t0)) as f64 * 1e-9;
    let recorded_out = match recorder {
        Some((rec, _)) => {
            let what = if interrupted {
                format!(
                    "replay interrupted after {} of {scheduled} frames",
                    sent.count
                )
            } else {
                format!("replay sent {} frames", sent.count)
            };
            rec.try_record_event(wall_ns(), RunEvent::new(EventKind::Stop, what));
            let st = rec.finish()?;
            record.map(|p| (p, st.dropped_records))
        }
        None => None,
    };
    Ok(Outcome {
        sent,
        scheduled,
        interrupted,
        elapsed_s,
        realtime,
        sndbuf_bytes: tx.sndbuf_bytes(),
        recorded: recorded_out,
    })
}
