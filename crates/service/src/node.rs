//! [`PlantNode`]: the sans-IO plant service (quinn-proto style, like the ECU's `EcuNode`).
//!
//! The node owns the [`Plant`] and the signal map and knows nothing about buses, clocks or
//! threads. Time enters as the step index `k` of a fixed grid (`t_k = k * step_s`) and as the
//! arrival time handed to [`PlantNode::on_frame`]. Per step the driver calls
//! [`PlantNode::step`], which
//! 1. checks the ECU timeout (no ECU frame for `ecu_timeout_periods` ECU command periods:
//!    flag `ecu_timeout`, hold the last input; frames that come back clear it: `ecu_resumed`),
//! 2. steps the plant with the held hitch command,
//! 3. returns the sensor frames due on the grid (each message of direction `plant_to_ecu` with
//!    a period `p` is due when `k` enters a new slot of `round(p / step_s)` steps), then, in
//!    lockstep, the `HbLockstepTick` frame (sequence `k`, simulated time `t_k`).
//!
//! The driver sends those frames, then feeds every received frame to
//! [`PlantNode::on_frame`]. In lockstep the ECU answers each tick with exactly one hitch
//! command frame (`hitch_position_command`). When the map has the acknowledgement
//! (`lockstep_ack`, `HbLockstepAck` in the shipped map) the ECU sends it after the command
//! with the tick's sequence number, and the answer to tick `k` is complete only with the
//! acknowledgement of `k` ([`PlantNode::take_ack`]): a command frame that was already on its
//! way (an auto-clock ECU's last real-time command, a late answer to an earlier tick) is used
//! as a command but never taken for the answer. Without it (a map for a real ECU) the first
//! command frame after the tick is the answer.
//!
//! Acceptance ([`MappedCodec::accept`]): the node uses a frame only when it is the ECU's
//! command message from the map's `ecu_address` with the DBC message's full length; everything
//! else is counted per [`InvalidKind`] ([`NodeCounters::invalid`]) and the first frame of each
//! kind in a run raises [`NodeEvent::InvalidFrame`]. Only a command frame with a valid command
//! value counts as the ECU being alive: a "not available" or "error" command is the ECU's
//! answer to a lockstep tick (the driver stops waiting) but neither changes the input nor
//! clears or postpones an ECU timeout. Before its first valid hitch position the emulated ECU
//! sends "not available"; the plant sends its position with the first step's frames, so in
//! lockstep the first answer already carries a command and in real time the next command
//! period does (well inside the 3-period timeout).

use hitchbench_can::map::{HitchCommandInterface, MapError, MappedMessage};
use hitchbench_can::signal::BENCH_SIGNAL_COUNT;
use hitchbench_can::{
    BenchSignal, Direction, Frame, InvalidCounts, InvalidKind, MappedCodec, SignalValue,
    SignalValues,
};
use hitchbench_plant::plant::{HitchInput, Plant, PlantInputs, PlantOutputs};

/// Node settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NodeSettings {
    /// Plant step period [s].
    pub step_s: f64,
    /// Driven-wheel circumferential speed [m/s].
    pub wheel_speed_mps: f64,
    /// Hitch command held until the first ECU frame [fraction].
    pub initial_hitch_command: f64,
    /// ECU timeout [ECU command periods].
    pub ecu_timeout_periods: f64,
    /// Send the lockstep tick after each step's sensor frames.
    pub lockstep: bool,
}

/// A node that cannot be built.
#[derive(Debug, thiserror::Error)]
pub enum NodeError {
    /// The map has no ECU-to-plant message carrying the command of its `hitch_command`
    /// interface (`hitch_position_command` or `hitch_valve_command`).
    #[error(
        "signal map has no `{signal}` signal in an ecu_to_plant message: the plant needs the ECU's hitch command (map hitch_command = \"{interface}\")"
    )]
    NoCommand {
        signal: BenchSignal,
        interface: &'static str,
    },
    /// Lockstep needs the tick message.
    #[error(
        "signal map has no plant_to_ecu message carrying `{}`: virtual lockstep needs the tick (HbLockstepTick in bench-configs/can/isobus-map.toml)",
        BenchSignal::LockstepTick
    )]
    NoTick,
    /// Encoding failed (a bug in the value limits, reported rather than panicking).
    #[error(transparent)]
    Map(#[from] MapError),
    /// An operator input out of its range.
    #[error(transparent)]
    Plant(#[from] hitchbench_plant::plant::PlantError),
}

/// Something the node wants recorded in `/run/events`.
#[derive(Debug, Clone, PartialEq)]
pub enum NodeEvent {
    /// No ECU frame for longer than the timeout: the input is held.
    EcuTimeout {
        /// Simulated time [s].
        t_s: f64,
        /// Time since the last ECU frame (or the start) [s].
        silent_s: f64,
    },
    /// ECU frames are back.
    EcuResumed {
        /// Time of the frame [s].
        t_s: f64,
        /// How long the timeout lasted [s].
        after_s: f64,
    },
    /// The plant's engine stalled in this step (`drive = "engine"`).
    EngineStalled {
        /// Simulated time [s].
        t_s: f64,
        /// Distance travelled [m].
        distance_m: f64,
        /// The engine's torque limit was exceeded: what the tyres asked of it [N m].
        wheel_torque_nm: f64,
    },
    /// The first received frame (or command value) of a kind the plant does not use.
    InvalidFrame {
        /// Arrival time [s].
        t_s: f64,
        /// Kind.
        kind: InvalidKind,
        /// The frame and why.
        detail: String,
    },
}

/// What one step produced.
#[derive(Debug, Clone)]
pub struct StepOutput {
    /// Step index.
    pub index: u64,
    /// Simulated time of the step [s].
    pub t_s: f64,
    /// Plant outputs.
    pub outputs: PlantOutputs,
    /// Hitch command used for the step: a position [fraction of stroke], or with the map's
    /// `hitch_command = "valve"` the valve command [signed flow fraction] (0 while the ECU is
    /// timed out: the valve closes).
    pub hitch_command: f64,
    /// `hitch_command` is a valve command (the map's `hitch_command = "valve"`).
    pub valve_command: bool,
    /// Whether the ECU is timed out during this step.
    pub ecu_timeout: bool,
    /// Frames to send, in order (sensor frames, then the tick).
    pub frames: Vec<Frame>,
    /// Events raised by this step.
    pub events: Vec<NodeEvent>,
}

/// Per-message transmit state on the step grid.
#[derive(Debug, Clone)]
struct TxSlot {
    mapped: usize,
    period_steps: u64,
    last_slot: Option<u64>,
}

/// Value limits `(lo, hi)` of each mapped signal in SI units (to saturate like a sensor),
/// by [`BenchSignal::index`].
type Limits = [Option<(f64, f64)>; BENCH_SIGNAL_COUNT];

/// Counters.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct NodeCounters {
    /// Steps run.
    pub steps: u64,
    /// Frames produced.
    pub frames_tx: u64,
    /// ECU command frames consumed.
    pub ecu_frames: u64,
    /// Received frames that were not ECU commands.
    pub frames_ignored: u64,
    /// Timeouts entered.
    pub ecu_timeouts: u64,
    /// Frames not used (and command values not available or in error), per kind.
    pub invalid: InvalidCounts,
}

/// The sans-IO plant node (module docs).
#[derive(Debug, Clone)]
pub struct PlantNode {
    plant: Plant,
    codec: MappedCodec,
    settings: NodeSettings,
    tx: Vec<TxSlot>,
    tick: Option<usize>,
    /// The map has an ECU-to-plant message with [`BenchSignal::LockstepAck`].
    acknowledged: bool,
    last_ack: Option<f64>,
    limits: Limits,
    ecu_timeout_s: f64,
    /// The ECU's command interface (map `hitch_command`) and its signal.
    interface: HitchCommandInterface,
    command: f64,
    last_ecu_t_s: f64,
    timed_out_since_s: Option<f64>,
    last_index: Option<u64>,
    wheel_distance_m: f64,
    pending_events: Vec<NodeEvent>,
    counters: NodeCounters,
}

impl PlantNode {
    /// A node around `plant` with `codec`. The ECU timeout is `ecu_timeout_periods` times the
    /// period of the command message in the map (the step period when the map gives 0).
    pub fn new(
        plant: Plant,
        codec: MappedCodec,
        settings: NodeSettings,
    ) -> Result<Self, NodeError> {
        let interface = codec.hitch_command();
        let cmd = codec
            .message_of(interface.signal())
            .filter(|m| m.direction == Direction::EcuToPlant)
            .ok_or(NodeError::NoCommand {
                signal: interface.signal(),
                interface: interface.name(),
            })?;
        let cmd_period_s = if cmd.period_s > 0.0 {
            cmd.period_s
        } else {
            settings.step_s
        };
        let step_s = settings.step_s;
        let mut tx = Vec::new();
        let mut tick = None;
        for (i, m) in codec.messages().iter().enumerate() {
            if m.direction != Direction::PlantToEcu {
                continue;
            }
            if m.signals
                .iter()
                .any(|s| s.signal == BenchSignal::LockstepTick)
            {
                tick = Some(i);
                continue;
            }
            if m.period_s > 0.0 {
                let period_steps = ((m.period_s / step_s).round() as u64).max(1);
                tx.push(TxSlot {
                    mapped: i,
                    period_steps,
                    last_slot: None,
                });
            }
        }
        if settings.lockstep && tick.is_none() {
            return Err(NodeError::NoTick);
        }
        let limits = signal_limits(&codec);
        let acknowledged = codec
            .message_of(BenchSignal::LockstepAck)
            .is_some_and(|m| m.direction == Direction::EcuToPlant);
        Ok(PlantNode {
            plant,
            codec,
            settings,
            tx,
            tick,
            acknowledged,
            last_ack: None,
            limits,
            ecu_timeout_s: settings.ecu_timeout_periods * cmd_period_s,
            interface,
            // A valve command starts closed; a position command at the initial position.
            command: match interface {
                HitchCommandInterface::Position => settings.initial_hitch_command,
                HitchCommandInterface::Valve => 0.0,
            },
            last_ecu_t_s: 0.0,
            timed_out_since_s: None,
            last_index: None,
            wheel_distance_m: 0.0,
            pending_events: Vec::new(),
            counters: NodeCounters::default(),
        })
    }

    /// Whether the ECU acknowledges ticks (the map has [`BenchSignal::LockstepAck`] from the
    /// ECU).
    pub fn acknowledged(&self) -> bool {
        self.acknowledged
    }

    /// The sequence number of the last acknowledgement received since the previous call.
    pub fn take_ack(&mut self) -> Option<f64> {
        self.last_ack.take()
    }

    /// The sequence number of step `index`'s tick (32 bit, wrapping).
    pub fn tick_sequence(index: u64) -> f64 {
        (index % (1u64 << 32)) as f64
    }

    /// The settings.
    pub fn settings(&self) -> &NodeSettings {
        &self.settings
    }
    /// The plant.
    pub fn plant(&self) -> &Plant {
        &self.plant
    }

    /// The operator's speed from now on [m/s]: the prescribed wheel speed, or with the
    /// engine and a CVT its set speed (with a powershift the gear sets the speed: no effect).
    pub fn set_wheel_speed_mps(&mut self, v_mps: f64) -> Result<(), NodeError> {
        self.plant.set_cvt_target_wheel_speed_mps(v_mps)?;
        self.settings.wheel_speed_mps = v_mps;
        Ok(())
    }
    /// The codec.
    pub fn codec(&self) -> &MappedCodec {
        &self.codec
    }
    /// Counters.
    pub fn counters(&self) -> NodeCounters {
        self.counters
    }
    /// ECU timeout [s].
    pub fn ecu_timeout_s(&self) -> f64 {
        self.ecu_timeout_s
    }
    /// Whether the ECU is timed out now.
    pub fn is_ecu_timed_out(&self) -> bool {
        self.timed_out_since_s.is_some()
    }
    /// The hitch command held now.
    pub fn hitch_command(&self) -> f64 {
        self.command
    }
    /// Time of grid step `index` [s].
    pub fn time_of(&self, index: u64) -> f64 {
        index as f64 * self.settings.step_s
    }

    /// A received frame at `t_s` (the current step's time in lockstep). A command frame
    /// accepted from the ECU (module docs) with a valid command updates the held input and
    /// clears a timeout; one whose command is "not available" or "error" is counted and changes
    /// neither; every other frame is counted per kind and ignored. Returns whether it was an
    /// accepted command frame of the ECU (in lockstep: the answer to the tick), valid or not.
    pub fn on_frame(&mut self, frame: &Frame, t_s: f64) -> bool {
        let mapped = match self.codec.accept(frame, Direction::EcuToPlant) {
            Ok(m) => m,
            Err(r) => {
                self.counters.frames_ignored += 1;
                let detail = hitchbench_can::accept::describe(frame, r.message, r.kind);
                self.invalid(t_s, r.kind, detail);
                return false;
            }
        };
        let mut command = None;
        let mut ack = None;
        let command_signal = self.interface.signal();
        self.codec
            .decode_signal_values_with(mapped, frame, |signal, v| {
                if signal == command_signal {
                    command = Some(v);
                } else if signal == BenchSignal::LockstepAck {
                    ack = Some(v);
                }
            });
        if let Some(SignalValue::Value(seq)) = ack {
            self.last_ack = Some(seq);
        }
        let Some(command) = command else {
            if ack.is_some() {
                return false;
            }
            self.counters.frames_ignored += 1;
            return false;
        };
        self.counters.ecu_frames += 1;
        let c = match command {
            SignalValue::Value(c) if c.is_finite() => c,
            SignalValue::NotAvailable | SignalValue::Absent => {
                let detail = format!(
                    "{}: {} with the command not available (not counted as the ECU alive)",
                    frame.to_candump(),
                    mapped.name
                );
                self.invalid(t_s, InvalidKind::NotAvailable, detail);
                return true;
            }
            _ => {
                let detail = format!(
                    "{}: {} with the command in error (not counted as the ECU alive)",
                    frame.to_candump(),
                    mapped.name
                );
                self.invalid(t_s, InvalidKind::ErrorValue, detail);
                return true;
            }
        };
        self.command = match self.interface {
            HitchCommandInterface::Position => c.clamp(0.0, 1.0),
            HitchCommandInterface::Valve => c.clamp(-1.0, 1.0),
        };
        self.last_ecu_t_s = t_s;
        if let Some(since) = self.timed_out_since_s.take() {
            self.pending_events.push(NodeEvent::EcuResumed {
                t_s,
                after_s: (t_s - since).max(0.0),
            });
        }
        true
    }

    fn invalid(&mut self, t_s: f64, kind: InvalidKind, detail: String) {
        if self.counters.invalid.add(kind) {
            self.pending_events
                .push(NodeEvent::InvalidFrame { t_s, kind, detail });
        }
    }

    /// Runs grid step `index` (module docs). Indices must increase; a gap (skipped real-time
    /// deadlines) makes one longer step.
    pub fn step(&mut self, index: u64) -> Result<StepOutput, NodeError> {
        let t_s = self.time_of(index);
        let dt_s = match self.last_index {
            Some(last) if index > last => (index - last) as f64 * self.settings.step_s,
            Some(_) => 0.0,
            None => 0.0,
        };
        self.last_index = Some(index);
        let mut events = std::mem::take(&mut self.pending_events);
        let silent_s = t_s - self.last_ecu_t_s;
        if self.timed_out_since_s.is_none() && silent_s > self.ecu_timeout_s + 1e-9 {
            self.timed_out_since_s = Some(t_s);
            self.counters.ecu_timeouts += 1;
            events.push(NodeEvent::EcuTimeout { t_s, silent_s });
        }
        let r = self.plant.rolling_radius_m();
        let hitch = match self.interface {
            HitchCommandInterface::Position => HitchInput::Command(self.command),
            // A silent ECU's valve closes (its solenoids are no longer driven); a position
            // command is held by the tractor's servo.
            HitchCommandInterface::Valve if self.timed_out_since_s.is_some() => {
                HitchInput::Valve(0.0)
            }
            HitchCommandInterface::Valve => HitchInput::Valve(self.command),
        };
        let applied = match hitch {
            HitchInput::Command(c) | HitchInput::Valve(c) | HitchInput::Measured(c) => c,
        };
        let inputs = PlantInputs {
            hitch,
            wheel_angular_speed_rad_s: self.settings.wheel_speed_mps / r,
        };
        let stalled_before = self.plant.last_outputs().flags.engine_stalled;
        let outputs = self.plant.step(&inputs, dt_s);
        if outputs.flags.engine_stalled && !stalled_before {
            events.push(NodeEvent::EngineStalled {
                t_s,
                distance_m: outputs.distance_m,
                wheel_torque_nm: outputs.wheel_torque_nm,
            });
        }
        self.wheel_distance_m += outputs.wheel_speed_mps * dt_s;
        let values = self.sensor_values(&outputs);
        let mut frames = Vec::with_capacity(self.tx.len() + 1);
        for slot in &mut self.tx {
            let s = index / slot.period_steps;
            if slot.last_slot == Some(s) {
                continue;
            }
            slot.last_slot = Some(s);
            if let Some(m) = self.codec.messages().get(slot.mapped) {
                frames.push(encode_clamped(&self.codec, m, &self.limits, &values)?);
            }
        }
        if self.settings.lockstep
            && let Some(m) = self.tick.and_then(|i| self.codec.messages().get(i))
        {
            let seq = Self::tick_sequence(index);
            let time = t_s.rem_euclid(4_294_967.295);
            frames.push(self.codec.encode_with(m, |s| match s {
                BenchSignal::LockstepTick => Some(seq),
                BenchSignal::LockstepTime => Some(time),
                _ => None,
            })?);
        }
        self.counters.steps += 1;
        self.counters.frames_tx += frames.len() as u64;
        Ok(StepOutput {
            index,
            t_s,
            outputs,
            hitch_command: applied,
            valve_command: self.interface == HitchCommandInterface::Valve,
            ecu_timeout: self.timed_out_since_s.is_some(),
            frames,
            events,
        })
    }

    /// Bench values of the plant-to-ECU signals from the plant outputs; a signal the plant
    /// has no value for is sent as "not available". Every bench signal is decided here (an
    /// exhaustive match: a new signal needs a decision).
    fn sensor_values(&self, o: &PlantOutputs) -> SignalValues {
        let b = |x: bool| Some(if x { 1.0 } else { 0.0 });
        let at_stop = o.hitch_position_fraction <= 1e-6 || o.hitch_position_fraction >= 1.0 - 1e-6;
        let mut values = SignalValues::new();
        for signal in BenchSignal::ALL {
            let v = match signal {
                BenchSignal::HitchPosition => Some(o.hitch_position_fraction),
                BenchSignal::HitchInWork => b(!o.flags.raised),
                BenchSignal::HitchLowerLinkForce => None,
                BenchSignal::Draft => Some(o.draft_n),
                BenchSignal::WheelSpeed => Some(o.wheel_speed_mps),
                BenchSignal::WheelDistance => Some(self.wheel_distance_m),
                BenchSignal::WheelDirection => Some(1.0),
                BenchSignal::GroundSpeed => Some(o.ground_speed_mps),
                BenchSignal::GroundDistance => Some(o.distance_m),
                BenchSignal::GroundDirection => Some(1.0),
                BenchSignal::SelectedSpeed => Some(o.ground_speed_mps),
                BenchSignal::SelectedSpeedSource => Some(1.0),
                // Not available with a prescribed wheel speed (no engine in the plant).
                BenchSignal::EngineSpeed => (self.plant.config().driveline.drive
                    == hitchbench_plant::driveline::Drive::Engine)
                    .then(|| o.engine_speed_rad_s / hitchbench_plant::driveline::RAD_S_PER_RPM),
                BenchSignal::DraftLeft => Some(o.draft_left_n),
                BenchSignal::DraftRight => Some(o.draft_right_n),
                BenchSignal::WheelSlip => Some(o.slip),
                BenchSignal::TractionCoefficient => Some(o.mu_star),
                BenchSignal::ImplementInSoil => b(!o.flags.raised),
                BenchSignal::HitchAtEndStop => b(at_stop),
                BenchSignal::WheelSpin => b(o.flags.traction_limited),
                BenchSignal::PlantFault => b(o.flags.solver_not_converged),
                // The tick's signals are sent with the tick; the rest are the ECU's.
                BenchSignal::LockstepTick
                | BenchSignal::LockstepTime
                | BenchSignal::LockstepAck
                | BenchSignal::HitchPositionCommand
                | BenchSignal::HitchValveCommand => None,
            };
            values.set(signal, v);
        }
        values
    }
}

/// Encodes `m` with every value saturated into its signal's encodable range.
fn encode_clamped(
    codec: &MappedCodec,
    m: &MappedMessage,
    limits: &Limits,
    values: &SignalValues,
) -> Result<Frame, MapError> {
    codec.encode_with(m, |signal| {
        let v = values.get(signal)?;
        if !v.is_finite() {
            return None;
        }
        Some(match limits.get(signal.index()).copied().flatten() {
            Some((lo, hi)) => v.clamp(lo, hi),
            None => v,
        })
    })
}

/// SI limits of every mapped signal: the DBC range (or the raw range), converted with the
/// map's `si = dbc * scale + si_offset`, shrunk by one raw step so rounding stays inside.
fn signal_limits(codec: &MappedCodec) -> Limits {
    let mut out = [None; BENCH_SIGNAL_COUNT];
    for m in codec.messages() {
        let Some(def) = codec.database().message(m.message_index) else {
            continue;
        };
        for s in &m.signals {
            let Some(d) = def.signals.get(s.signal_index) else {
                continue;
            };
            let (rlo, rhi) = d.raw_limits();
            let (mut lo, mut hi) = (rlo * d.factor + d.offset, rhi * d.factor + d.offset);
            if lo > hi {
                std::mem::swap(&mut lo, &mut hi);
            }
            if let Some((a, b)) = d.range {
                lo = lo.max(a);
                hi = hi.min(b);
            }
            let step = d.factor.abs();
            let (lo, hi) = (lo + step, hi - step);
            let (mut a, mut b) = (lo * s.scale + s.si_offset, hi * s.scale + s.si_offset);
            if a > b {
                std::mem::swap(&mut a, &mut b);
            }
            // Each signal is mapped once (refused at load otherwise).
            if let Some(slot) = out.get_mut(s.signal.index()) {
                *slot = Some((a, b));
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use hitchbench_plant::config::PlantConfig;

    // The bench names the tests build and read frames with (the one list: BenchSignal).
    const SIGNAL_COMMAND: &str = BenchSignal::HitchPositionCommand.name();
    const SIGNAL_VALVE_COMMAND: &str = BenchSignal::HitchValveCommand.name();
    const SIGNAL_TICK: &str = BenchSignal::LockstepTick.name();
    const SIGNAL_TICK_TIME: &str = BenchSignal::LockstepTime.name();
    use hitchbench_plant::field::FieldProfile;

    fn node(lockstep: bool) -> PlantNode {
        let cfg = PlantConfig::from_toml_str(crate::config::DEFAULT_PLANT_TOML, "default.toml")
            .expect("default plant");
        let field = FieldProfile::uniform(cfg.soil, 0.0, 100.0);
        let plant = Plant::new(cfg, field).expect("plant");
        PlantNode::new(
            plant,
            MappedCodec::isobus(),
            NodeSettings {
                step_s: 0.01,
                wheel_speed_mps: 2.0,
                initial_hitch_command: 1.0,
                ecu_timeout_periods: 3.0,
                lockstep,
            },
        )
        .expect("node")
    }

    fn command_frame(c: &MappedCodec, v: Option<f64>) -> Frame {
        let m = c.message("HitchPtoCommands").expect("mapped");
        match v {
            Some(v) => c.encode_message(m, &[(SIGNAL_COMMAND, v)]).expect("encode"),
            None => c.encode_message(m, &[] as &[(&str, f64)]).expect("encode"),
        }
    }

    #[test]
    fn sensor_frames_follow_the_map_periods_and_the_tick_closes_each_step() {
        let mut n = node(true);
        let mut counts = std::collections::BTreeMap::<String, usize>::new();
        for k in 0..100 {
            let out = n.step(k).expect("step");
            let last = out.frames.last().expect("tick");
            let (m, _) = n.codec().decode_incoming(last).expect("decodes");
            assert_eq!(m.name, "HbLockstepTick");
            for f in &out.frames {
                let (m, _) = n.codec().decode_incoming(f).expect("decodes");
                *counts.entry(m.name.clone()).or_default() += 1;
            }
        }
        // 1 s at 100 Hz: 0.1 s messages 10 times, EEC1 (0.02 s) 50 times, the tick 100 times.
        assert_eq!(counts["RearHitchStatus"], 10);
        assert_eq!(counts["EEC1"], 50);
        assert_eq!(counts["HbLockstepTick"], 100);
        assert_eq!(counts.get("HitchPtoCommands"), None);
    }

    #[test]
    fn tick_carries_sequence_and_time() {
        let mut n = node(true);
        let out = n.step(250).expect("step");
        let (_, vals) = n
            .codec()
            .decode_incoming(out.frames.last().expect("tick"))
            .expect("decode");
        let get = |k: &str| vals.iter().find(|(n, _)| *n == k).and_then(|(_, v)| *v);
        assert_eq!(get(SIGNAL_TICK), Some(250.0));
        assert!((get(SIGNAL_TICK_TIME).expect("time") - 2.5).abs() < 1e-9);
    }

    #[test]
    fn ecu_timeout_after_the_configured_periods_holds_the_input_and_resumes() {
        let mut n = node(true);
        let codec = n.codec().clone();
        // 3 periods of 0.1 s = 0.3 s.
        assert!((n.ecu_timeout_s() - 0.3).abs() < 1e-12);
        // The ECU answers steps 0..=9 with 0.3.
        for k in 0..10 {
            let out = n.step(k).expect("step");
            assert!(!out.ecu_timeout);
            assert!(n.on_frame(&command_frame(&codec, Some(0.3)), out.t_s));
        }
        assert!((n.hitch_command() - 0.3).abs() < 0.005);
        // Silence from t = 0.09 s: at 0.39 s the silence is 0.30 s (not over), at 0.40 s over.
        let mut timeout_at = None;
        for k in 10..60 {
            let out = n.step(k).expect("step");
            if let Some(NodeEvent::EcuTimeout { t_s, silent_s }) = out.events.first() {
                timeout_at = Some((*t_s, *silent_s));
            }
            // The held input stays the last command.
            assert!((out.hitch_command - 0.3).abs() < 0.005);
        }
        let (t, silent) = timeout_at.expect("timed out");
        assert!((t - 0.40).abs() < 1e-9, "timeout at {t}");
        assert!((silent - 0.31).abs() < 1e-9);
        assert!(n.is_ecu_timed_out());
        assert_eq!(n.counters().ecu_timeouts, 1);
        // A frame comes back at 0.6 s: resumed, reported with the next step, new input used.
        assert!(n.on_frame(&command_frame(&codec, Some(0.5)), 0.6));
        assert!(!n.is_ecu_timed_out());
        let out = n.step(60).expect("step");
        assert!(matches!(
            out.events.as_slice(),
            [NodeEvent::EcuResumed { t_s, after_s }] if (*t_s - 0.6).abs() < 1e-9 && (*after_s - 0.2).abs() < 1e-9
        ));
        assert!((out.hitch_command - 0.5).abs() < 0.005);
    }

    /// Issue 14: with the map's `hitch_command = "valve"` the node takes HbHitchValveCommand
    /// (not HitchPtoCommands), starts with the valve closed, applies the ECU's valve command,
    /// and closes the valve while the ECU is timed out (the timeout from the valve message's
    /// 10 ms period); the lift then holds the hitch.
    #[test]
    fn a_valve_command_is_applied_and_the_valve_closes_on_an_ecu_timeout() {
        let text = include_str!("../../../bench-configs/can/isobus-map.toml").replace(
            "\nhitch_command = \"position\"",
            "\nhitch_command = \"valve\"",
        );
        let map = hitchbench_can::SignalMap::from_toml(&text, "valve.toml").expect("map");
        let codec = MappedCodec::new(hitchbench_can::Database::isobus(), &map, "valve.toml")
            .expect("codec");
        // The static plant: with pitch and bounce the lowered implement bounces, its changing
        // load moves the valve-held hitch on the oil column by ~1e-5 of the stroke.
        let mut cfg = PlantConfig::from_toml_str(crate::config::DEFAULT_PLANT_TOML, "default.toml")
            .expect("default plant");
        cfg.dynamics.model = hitchbench_plant::config::DynamicsModel::Static;
        let field = FieldProfile::uniform(cfg.soil, 0.0, 100.0);
        let mut n = PlantNode::new(
            Plant::new(cfg, field).expect("plant"),
            codec.clone(),
            NodeSettings {
                step_s: 0.01,
                wheel_speed_mps: 0.0,
                initial_hitch_command: 1.0,
                ecu_timeout_periods: 3.0,
                lockstep: true,
            },
        )
        .expect("node");
        assert!((n.ecu_timeout_s() - 0.03).abs() < 1e-12);
        let valve = |u: f64| {
            let m = codec.message("HbHitchValveCommand").expect("mapped");
            codec
                .encode_message(m, &[(SIGNAL_VALVE_COMMAND, u)])
                .expect("encode")
        };
        // A position command is not this map's command: counted, not applied.
        let position = hitchbench_can::MappedCodec::isobus();
        let pm = position.message("HitchPtoCommands").expect("mapped");
        let pos_frame = position
            .encode_message(pm, &[(SIGNAL_COMMAND, 0.2)])
            .expect("encode");
        let first = n.step(0).expect("step");
        assert!(first.valve_command);
        assert_eq!(first.hitch_command, 0.0, "the valve starts closed");
        assert!(!n.on_frame(&pos_frame, first.t_s));
        // The ECU lowers at half the valve for 0.2 s: the hitch comes down.
        let mut x = first.outputs.hitch_position_fraction;
        for k in 1..=20 {
            assert!(n.on_frame(&valve(-0.5), n.time_of(k - 1)));
            let out = n.step(k).expect("step");
            assert!(!out.ecu_timeout);
            assert_eq!(out.hitch_command, -0.5);
            x = out.outputs.hitch_position_fraction;
        }
        assert!(x < 0.95, "the hitch did not lower: {x}");
        // Silence: after 3 periods of 10 ms the valve closes (0 applied) and the hitch stops
        // once the spool has closed (dead time and spool lag: well within 0.3 s; the spool's
        // exponential tail moves it by less than 1e-6 of the stroke after that).
        let mut held = Vec::new();
        for k in 21..80 {
            let out = n.step(k).expect("step");
            if out.ecu_timeout {
                assert_eq!(out.hitch_command, 0.0);
            }
            held.push(out.outputs.hitch_position_fraction);
        }
        assert!(n.is_ecu_timed_out());
        let tail = &held[held.len() - 20..];
        assert!(
            tail.iter().all(|p| (p - tail[0]).abs() < 1e-6),
            "the hitch kept moving with the valve closed: {tail:?}"
        );
    }

    /// Issue 12: a "not available" command is the ECU's answer but not a sign of life: it
    /// neither changes the input nor keeps the timeout away; it is counted, with one event.
    #[test]
    fn a_not_available_command_does_not_keep_the_ecu_alive() {
        let mut n = node(true);
        let codec = n.codec().clone();
        let mut timeout_at = None;
        let mut invalid_events = 0;
        for k in 0..100 {
            let out = n.step(k).expect("step");
            for e in &out.events {
                match e {
                    NodeEvent::EcuTimeout { t_s, .. } => timeout_at = Some(*t_s),
                    NodeEvent::InvalidFrame { kind, .. } => {
                        assert_eq!(*kind, InvalidKind::NotAvailable);
                        invalid_events += 1;
                    }
                    other => panic!("step {k}: {other:?}"),
                }
            }
            assert!(n.on_frame(&command_frame(&codec, None), out.t_s));
        }
        assert_eq!(n.hitch_command(), 1.0);
        // No valid command since the start: over 3 periods of 0.1 s at the 0.31 s step.
        let t = timeout_at.expect("timed out");
        assert!((t - 0.31).abs() < 1e-9, "timeout at {t}");
        assert_eq!(n.counters().invalid.not_available, 100);
        assert_eq!(invalid_events, 1);
        assert!(n.is_ecu_timed_out());
    }

    /// A command frame with DLC 1 (the command byte missing) and one with "not available"
    /// do not clear an ECU timeout; a valid one does.
    #[test]
    fn short_and_not_available_commands_do_not_clear_a_timeout() {
        let mut n = node(false);
        let codec = n.codec().clone();
        for k in 0..40 {
            n.step(k).expect("step");
        }
        assert!(n.is_ecu_timed_out());
        let full = command_frame(&codec, Some(0.5));
        // Same identifier, one data byte (the front hitch command only).
        let dlc1 = Frame::extended(full.id(), &full.data()[..1]).expect("frame");
        assert!(!n.on_frame(&dlc1, 0.40));
        assert!(n.on_frame(&command_frame(&codec, None), 0.41));
        let out = n.step(42).expect("step");
        assert!(n.is_ecu_timed_out() && out.ecu_timeout);
        assert!(
            out.events
                .iter()
                .all(|e| !matches!(e, NodeEvent::EcuResumed { .. }))
        );
        assert_eq!(n.hitch_command(), 1.0);
        assert_eq!(n.counters().invalid.short_frame, 1);
        assert_eq!(n.counters().invalid.not_available, 1);
        assert!(n.on_frame(&full, 0.43));
        assert!(!n.is_ecu_timed_out());
        assert!((n.hitch_command() - 0.5).abs() < 0.005);
    }

    /// A command from another source address (spoofed, or a second ECU) never drives the
    /// hitch nor keeps the ECU alive; it is counted as foreign with one event.
    #[test]
    fn a_command_from_another_source_address_is_ignored_and_counted() {
        let mut n = node(false);
        let codec = n.codec().clone();
        let genuine = command_frame(&codec, Some(0.3));
        let sa = genuine.j1939_id().expect("j1939").source_address;
        assert_eq!(sa, codec.ecu_address());
        let spoofed = Frame::extended((genuine.id() & !0xFF) | 0x81, genuine.data()).expect("f");
        let mut events = Vec::new();
        for k in 0..50 {
            let out = n.step(k).expect("step");
            events.extend(out.events);
            assert!(!n.on_frame(&spoofed, out.t_s));
        }
        assert_eq!(
            n.hitch_command(),
            1.0,
            "the spoofed 0.3 never drove the hitch"
        );
        assert!(n.is_ecu_timed_out());
        assert_eq!(n.counters().invalid.foreign_source, 50);
        let foreign: Vec<_> = events
            .iter()
            .filter(|e| {
                matches!(
                    e,
                    NodeEvent::InvalidFrame {
                        kind: InvalidKind::ForeignSource,
                        ..
                    }
                )
            })
            .collect();
        assert_eq!(foreign.len(), 1, "{events:?}");
        assert!(n.on_frame(&genuine, 0.5));
        assert!((n.hitch_command() - 0.3).abs() < 0.005);
    }

    #[test]
    fn no_ecu_at_all_times_out_once() {
        let mut n = node(false);
        let mut events = 0;
        for k in 0..200 {
            let out = n.step(k).expect("step");
            events += out.events.len();
            assert!(out.frames.iter().all(|f| {
                n.codec()
                    .decode_incoming(f)
                    .is_some_and(|(m, _)| m.name != "HbLockstepTick")
            }));
        }
        assert_eq!(events, 1);
        assert_eq!(n.counters().ecu_timeouts, 1);
    }

    #[test]
    fn frames_of_other_messages_are_ignored() {
        let mut n = node(true);
        let out = n.step(0).expect("step");
        let sensor = out.frames.first().expect("a sensor frame").to_owned();
        assert!(!n.on_frame(&sensor, 0.0));
        assert_eq!(n.counters().frames_ignored, 1);
        // Our own message from our own address: another node at the plant's address.
        assert_eq!(n.counters().invalid.own_message, 1);
        assert!(!n.on_frame(&Frame::extended(0x18EA_FF00, &[0; 3]).expect("f"), 0.0));
        assert_eq!(n.counters().invalid.unknown_id, 1);
    }
}
