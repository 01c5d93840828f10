//! The bus adapter: runs a [`HitchController`] on any [`Bus`] through the signal map.
//!
//! Two layers, quinn-proto style:
//! * [`EcuNode`], sans-IO: fed with "frame received at t", "timer at t" and (inside the frame
//!   stream) lockstep ticks; returns the frame to send, if any. It decodes the plant's frames
//!   through [`MappedCodec`] into [`ControllerInputs`] with ages, steps the controller and encodes
//!   the hitch command. Every timing decision lives here, so it is tested without a bus or clock.
//! * [`run`], the thin async driver: receives from the bus, sleeps until the node's next timer,
//!   sends what the node returns, stops on the shutdown future.
//!
//! Bench signals used (names of the signal map, `bench-configs/can/isobus-map.toml`):
//! `hitch_position`, `draft_n`, `wheel_speed_mps`, `ground_speed_mps` (plant to ECU; Rear Hitch
//! Status 65093, WBSD 65096 and GBSD 65097 in the ISOBUS map), `hitch_position_command` (ECU to
//! plant; PGN 65090) and the lockstep tick `lockstep_tick` / `lockstep_time_s`.
//!
//! Clock modes:
//! * **Real time**: the controller steps every `control_period_s` on the timer; each signal's
//!   age is the time since its last frame; the command is sent every `command_period_s`.
//! * **Lockstep** (virtual time): no timers. On each tick frame the node stamps the frames
//!   received since the previous tick with the tick's simulated time, steps the controller
//!   once with `dt` = the difference of the ticks' `lockstep_time_s` (or `control_period_s`
//!   when the tick carries no time), and answers with one hitch command frame: that frame is
//!   the ECU's acknowledgement of the step, which keeps the exchange bit-reproducible.
//! * **Auto** (default of `hitchbench ecu`): real time until the first tick arrives, lockstep
//!   from then on. Only the bench's tick counts: an accepted `HbLockstepTick` frame, i.e. from
//!   the source address the map sends it from (the plant's, 0xF0). Proprietary B PGNs such as
//!   the tick's 0xFF11 are each manufacturer's own, so another node's 0xFF11 is not a tick.
//!
//! Acceptance ([`MappedCodec::accept`]): the node uses a frame only when it is a mapped
//! plant-to-ECU message from the source address the map sends it from and has the DBC
//! message's full length. Everything else is counted per [`InvalidKind`] (unknown id, foreign
//! source, own message, short frame; and inputs that are "error" or "not available"), and the
//! first frame of each kind is reported as an [`EcuEvent::InvalidFrame`].

use std::future::Future;
use std::time::Duration;

use hitchbench_can::address_claim::{ClaimError, ECU_NAME, claim_at_start};
use hitchbench_can::map::MappedMessage;
use hitchbench_can::{
    BenchSignal, Bus, BusError, BusEvent, ClaimEvent, Direction, Frame, IdFilter, InvalidCounts,
    InvalidKind, MappedCodec, Pgn, SignalValue,
};

use crate::config::EcuConfig;
use crate::controller::HitchController;
use crate::io::{ControllerInputs, ControllerOutputs, Measurement, OperatorSettings};
use crate::params::EcuParams;

/// The lockstep sequence number wraps at 2^32.
const TICK_SEQUENCE_MODULUS: f64 = 4_294_967_296.0;

/// How the node keeps time.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ClockMode {
    /// Timer driven (`control_period_s`, `command_period_s`).
    RealTime,
    /// One step per lockstep tick frame, no timers.
    Lockstep,
    /// Real time until the first tick, lockstep from then on.
    Auto,
}

/// Error of the adapter.
#[derive(Debug, thiserror::Error)]
pub enum AdapterError {
    /// The signal map lacks a signal the ECU cannot work without.
    #[error(
        "signal map has no `{signal}` signal; the emulated ECU needs it ({why}). Map it in the signal map (see bench-configs/can/isobus-map.toml)"
    )]
    MissingSignal {
        /// Bench signal.
        signal: BenchSignal,
        /// What it is for.
        why: &'static str,
    },
    /// A signal is mapped in a message of the wrong direction.
    #[error(
        "signal map: `{signal}` is carried by message {message}, which is sent {actual:?}; the emulated ECU needs it {needed:?}"
    )]
    WrongDirection {
        /// Bench signal.
        signal: BenchSignal,
        /// DBC message name.
        message: String,
        /// Direction in the map.
        actual: Direction,
        /// Direction needed.
        needed: Direction,
    },
    /// The hitch command could not be encoded.
    #[error("encoding the hitch command: {0}")]
    Encode(#[from] hitchbench_can::map::MapError),
    /// The bus failed.
    #[error(transparent)]
    Bus(#[from] BusError),
    /// The ECU's address is taken (see [`hitchbench_can::address_claim`]).
    #[error(
        "address claim of the emulated ECU on {iface}: {event}; stopping (check the bus for a second ECU at the map's ecu_address)"
    )]
    AddressConflict {
        /// Interface.
        iface: String,
        /// What happened.
        event: ClaimEvent,
    },
    /// The bus does not allow transmission.
    #[error(
        "the emulated ECU must transmit its hitch command, but {iface} is listen-only: {reason}"
    )]
    ListenOnly {
        /// Interface.
        iface: String,
        /// The policy's reason.
        reason: String,
    },
}

/// Last frame of one input signal.
#[derive(Debug, Clone, Copy, Default)]
struct Slot {
    value: Option<f64>,
    /// Time of the last frame (real or virtual), `None` = never.
    stamp_s: Option<f64>,
    /// Lockstep: received since the last tick, to be stamped with the next tick's time.
    pending: bool,
}

impl Slot {
    fn measurement(&self, now_s: f64) -> Measurement {
        match self.stamp_s {
            Some(t) => Measurement {
                value: self.value,
                age_s: (now_s - t).max(0.0),
            },
            None => Measurement::missing(),
        }
    }
}

/// The controller's inputs, in the order of the node's slots.
const INPUTS: [BenchSignal; 6] = [
    BenchSignal::HitchPosition,
    BenchSignal::Draft,
    BenchSignal::WheelSpeed,
    BenchSignal::GroundSpeed,
    BenchSignal::EngineSpeed,
    BenchSignal::WheelDistance,
];

/// The slot of a controller input ([`INPUTS`]), `None` for the other signals.
const fn input_slot(signal: BenchSignal) -> Option<usize> {
    match signal {
        BenchSignal::HitchPosition => Some(0),
        BenchSignal::Draft => Some(1),
        BenchSignal::WheelSpeed => Some(2),
        BenchSignal::GroundSpeed => Some(3),
        BenchSignal::EngineSpeed => Some(4),
        BenchSignal::WheelDistance => Some(5),
        _ => None,
    }
}

/// Counters of a node, for logs and tests.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct NodeStats {
    /// Frames of mapped plant-to-ECU messages decoded.
    pub frames_decoded: u64,
    /// Frames ignored (unmapped or ECU-to-plant messages).
    pub frames_ignored: u64,
    /// Controller steps.
    pub steps: u64,
    /// Command frames produced.
    pub commands_sent: u64,
    /// Lockstep ticks received.
    pub ticks: u64,
    /// Lockstep ticks whose sequence number skipped one or more values.
    pub ticks_skipped: u64,
    /// Lockstep ticks whose time went backwards (a new run); stepped with dt = 0.
    pub ticks_time_reversed: u64,
    /// Frames not used (and inputs not available or in error), per kind.
    pub invalid: InvalidCounts,
}

/// Something the driver should log (and a run record in `/run/events`).
#[derive(Debug, Clone, PartialEq)]
pub enum EcuEvent {
    /// Auto clock: the first tick from the plant switched the node to lockstep.
    SwitchedToLockstep {
        /// Tick sequence number.
        sequence: Option<f64>,
        /// Tick time [s].
        time_s: Option<f64>,
    },
    /// The first frame (or value) of a kind the node does not use.
    InvalidFrame {
        /// Kind.
        kind: InvalidKind,
        /// The frame and why (`18FF1133#...: HbLockstepTick from 0x33, sent from 0xF0`).
        detail: String,
    },
}

/// The sans-IO ECU node: controller + signal map + timing. See the module documentation.
#[derive(Debug, Clone)]
pub struct EcuNode {
    codec: MappedCodec,
    command_message: usize,
    /// Valve output (map `hitch_command = "valve"`): the node sends
    /// [`crate::controller::valve_command`] of the position command (or of ride control's
    /// demanded velocity) every control step.
    valve: bool,
    /// The message carrying [`BenchSignal::LockstepAck`], when the map has one.
    ack_message: Option<usize>,
    /// The acknowledgement of the last tick, to send after its command frame.
    pending_ack: Option<Frame>,
    controller: HitchController,
    params: EcuParams,
    operator: OperatorSettings,
    mode: ClockMode,
    lockstep: bool,
    slots: [Slot; INPUTS.len()],
    last_step_s: Option<f64>,
    next_step_s: f64,
    next_send_s: f64,
    last_tick_seq: Option<f64>,
    last_tick_time_s: Option<f64>,
    last_outputs: Option<ControllerOutputs>,
    stats: NodeStats,
    events: Vec<EcuEvent>,
}

impl EcuNode {
    /// A node with this configuration and codec. Fails when the map has no
    /// `hitch_position_command` (ECU to plant) or no `hitch_position` (plant to ECU); the other
    /// inputs may be unmapped (they then stay missing, and the modes that need them hold).
    pub fn new(
        config: EcuConfig,
        codec: MappedCodec,
        mode: ClockMode,
    ) -> Result<Self, AdapterError> {
        let valve = codec.hitch_command() == hitchbench_can::map::HitchCommandInterface::Valve;
        let command_message = find(
            &codec,
            if valve {
                BenchSignal::HitchValveCommand
            } else {
                BenchSignal::HitchPositionCommand
            },
            Direction::EcuToPlant,
            "it is the ECU's output",
        )?;
        find(
            &codec,
            BenchSignal::HitchPosition,
            Direction::PlantToEcu,
            "every control mode needs the measured hitch position",
        )?;
        let ack_message = match codec.message_of(BenchSignal::LockstepAck) {
            None => None,
            Some(_) => Some(find(
                &codec,
                BenchSignal::LockstepAck,
                Direction::EcuToPlant,
                "it acknowledges the plant's lockstep tick",
            )?),
        };
        for signal in [
            BenchSignal::Draft,
            BenchSignal::WheelSpeed,
            BenchSignal::GroundSpeed,
        ] {
            if let Some(m) = codec.message_of(signal)
                && m.direction != Direction::PlantToEcu
            {
                return Err(AdapterError::WrongDirection {
                    signal,
                    message: m.name.clone(),
                    actual: m.direction,
                    needed: Direction::PlantToEcu,
                });
            }
        }
        Ok(Self {
            codec,
            command_message,
            valve,
            ack_message,
            pending_ack: None,
            controller: HitchController::new(config.params),
            params: config.params,
            operator: config.operator,
            mode,
            lockstep: mode == ClockMode::Lockstep,
            slots: [Slot::default(); INPUTS.len()],
            last_step_s: None,
            next_step_s: 0.0,
            next_send_s: 0.0,
            last_tick_seq: None,
            last_tick_time_s: None,
            last_outputs: None,
            stats: NodeStats::default(),
            events: Vec::new(),
        })
    }

    /// Replace the operator settings (from an HMI or a test).
    pub fn set_operator(&mut self, operator: OperatorSettings) {
        self.operator = operator;
    }

    /// The operator settings in use.
    pub fn operator(&self) -> &OperatorSettings {
        &self.operator
    }

    /// The controller (for its learned reference and parameters).
    pub fn controller(&self) -> &HitchController {
        &self.controller
    }

    /// Outputs of the last controller step.
    pub fn last_outputs(&self) -> Option<&ControllerOutputs> {
        self.last_outputs.as_ref()
    }

    /// Counters.
    pub fn stats(&self) -> NodeStats {
        self.stats
    }

    /// The events raised since the last call (clock switch, first invalid frame of a kind).
    pub fn take_events(&mut self) -> Vec<EcuEvent> {
        std::mem::take(&mut self.events)
    }

    /// The map's source address of the ECU (what it sends from and claims).
    pub fn address(&self) -> u8 {
        self.codec.ecu_address()
    }

    /// Whether the node runs in lockstep now (always in `Lockstep`, after the first tick in
    /// `Auto`).
    pub fn is_lockstep(&self) -> bool {
        self.lockstep
    }

    /// The simulated time of the last lockstep tick answered [s] (the tick's time, or counted
    /// on by the control period when the tick carries none); `None` in real time and before
    /// the first tick.
    pub fn lockstep_time_s(&self) -> Option<f64> {
        self.last_tick_time_s.filter(|_| self.lockstep)
    }

    /// Receive filters for the plant-to-ECU messages the node decodes (one per message: its
    /// PGN from any source for J1939 messages, else the exact identifier).
    pub fn receive_filters(&self) -> Vec<IdFilter> {
        let db = self.codec.database();
        self.codec
            .outgoing(Direction::PlantToEcu)
            .filter(|m| {
                m.signals.iter().any(|s| {
                    INPUTS.contains(&s.signal)
                        || matches!(
                            s.signal,
                            BenchSignal::LockstepTick | BenchSignal::LockstepTime
                        )
                })
            })
            .filter_map(|m| {
                let def = db.message(m.message_index)?;
                Some(match def.pgn() {
                    Some(pgn) => IdFilter::pgn(pgn),
                    None => IdFilter::exact(def.id),
                })
            })
            .collect()
    }

    /// The time at which [`EcuNode::on_timer`] must be called next (`None` in lockstep).
    pub fn next_timer_s(&self) -> Option<f64> {
        (!self.lockstep).then(|| self.next_step_s.min(self.next_send_s))
    }

    /// A frame was received at `t_s` (seconds on the driver's monotonic clock). Returns the
    /// command frame to send when the frame was a lockstep tick.
    pub fn on_frame(&mut self, frame: &Frame, t_s: f64) -> Result<Option<Frame>, AdapterError> {
        let mapped = match self.codec.accept(frame, Direction::PlantToEcu) {
            Ok(m) => m,
            Err(r) => {
                self.stats.frames_ignored += 1;
                let detail = hitchbench_can::accept::describe(frame, r.message, r.kind);
                self.invalid(r.kind, detail);
                return Ok(None);
            }
        };
        let mut values: [Option<Option<f64>>; INPUTS.len()] = [None; INPUTS.len()];
        let (mut tick_seq, mut tick_time, mut is_tick) = (None, None, false);
        let (mut errors, mut not_available) = (false, false);
        self.codec
            .decode_signal_values_with(mapped, frame, |signal, v| {
                let input = input_slot(signal);
                let tick_signal = matches!(
                    signal,
                    BenchSignal::LockstepTick | BenchSignal::LockstepTime
                );
                if input.is_some() || tick_signal {
                    match v {
                        SignalValue::Value(_) | SignalValue::Absent => {}
                        // The engine speed is an optional input: a tractor (or a bench with a
                        // prescribed wheel speed) that sends it as "not available" is normal.
                        SignalValue::NotAvailable if signal == BenchSignal::EngineSpeed => {}
                        SignalValue::NotAvailable => not_available = true,
                        SignalValue::Error | SignalValue::Reserved => errors = true,
                    }
                }
                let v = v.value();
                if let Some(i) = input
                    && let Some(slot) = values.get_mut(i)
                {
                    *slot = Some(v);
                } else if signal == BenchSignal::LockstepTick {
                    is_tick = true;
                    tick_seq = v;
                } else if signal == BenchSignal::LockstepTime {
                    is_tick = true;
                    tick_time = v;
                }
            });
        if errors || not_available {
            let name = mapped.name.clone();
            if errors {
                let detail = format!("{}: {name} carries an input in error", frame.to_candump());
                self.invalid(InvalidKind::ErrorValue, detail);
            }
            if not_available {
                let detail = format!("{}: {name} input not available", frame.to_candump());
                self.invalid(InvalidKind::NotAvailable, detail);
            }
        }
        self.stats.frames_decoded += 1;
        for (slot, v) in self.slots.iter_mut().zip(values) {
            if let Some(v) = v {
                slot.value = v;
                if self.lockstep {
                    slot.pending = true;
                } else {
                    slot.stamp_s = Some(t_s);
                }
            }
        }
        if is_tick && self.mode != ClockMode::RealTime {
            return self.on_tick(tick_seq, tick_time).map(Some);
        }
        Ok(None)
    }

    fn invalid(&mut self, kind: InvalidKind, detail: String) {
        if self.stats.invalid.add(kind) {
            self.events.push(EcuEvent::InvalidFrame { kind, detail });
        }
    }

    /// The timer fired at `t_s`: step the controller and send the command when due. Does
    /// nothing in lockstep.
    pub fn on_timer(&mut self, t_s: f64) -> Result<Option<Frame>, AdapterError> {
        if self.lockstep {
            return Ok(None);
        }
        if t_s >= self.next_step_s {
            let dt = self.last_step_s.map_or(0.0, |last| t_s - last);
            self.step(t_s, dt);
            self.last_step_s = Some(t_s);
            self.next_step_s = next_deadline(self.next_step_s, self.params.control_period_s, t_s);
        }
        if t_s >= self.next_send_s {
            // A valve demand is part of the ECU's position loop: sent every control step.
            let period = if self.valve {
                self.params.control_period_s
            } else {
                self.params.command_period_s
            };
            self.next_send_s = next_deadline(self.next_send_s, period, t_s);
            return self.command_frame().map(Some);
        }
        Ok(None)
    }

    fn on_tick(&mut self, seq: Option<f64>, time_s: Option<f64>) -> Result<Frame, AdapterError> {
        if !self.lockstep {
            // Auto: switch to virtual time; what was received so far counts as fresh.
            self.lockstep = true;
            self.events.push(EcuEvent::SwitchedToLockstep {
                sequence: seq,
                time_s,
            });
            for slot in &mut self.slots {
                slot.pending = slot.stamp_s.is_some();
            }
        }
        self.stats.ticks += 1;
        // The sequence number is 32 bit and wraps (bench-configs/can/README.md).
        let successor = |s: f64| (s + 1.0) % TICK_SEQUENCE_MODULUS;
        if let (Some(prev), Some(seq)) = (self.last_tick_seq, seq)
            && seq != successor(prev)
        {
            self.stats.ticks_skipped += 1;
        }
        self.last_tick_seq = seq.or(self.last_tick_seq.map(successor));
        let prev = self.last_tick_time_s;
        let now = match (time_s, prev) {
            (Some(t), _) => t,
            (None, Some(p)) => p + self.params.control_period_s,
            (None, None) => 0.0,
        };
        let dt = match prev {
            Some(p) if now >= p => now - p,
            Some(_) => {
                self.stats.ticks_time_reversed += 1;
                0.0
            }
            None => 0.0,
        };
        self.last_tick_time_s = Some(now);
        for slot in &mut self.slots {
            if slot.pending {
                slot.stamp_s = Some(now);
                slot.pending = false;
            } else if let Some(t) = slot.stamp_s
                && t > now
            {
                // Time went backwards: keep ages finite and non-negative.
                slot.stamp_s = Some(now);
            }
        }
        self.step(now, dt);
        let command = self.command_frame()?;
        self.pending_ack = match (self.ack_message, self.last_tick_seq) {
            (Some(i), Some(seq)) => match self.codec.messages().get(i) {
                Some(m) => Some(
                    self.codec
                        .encode_with(m, |s| (s == BenchSignal::LockstepAck).then_some(seq))?,
                ),
                None => None,
            },
            _ => None,
        };
        Ok(command)
    }

    /// The acknowledgement of the tick just answered ([`BenchSignal::LockstepAck`]), to send
    /// after the
    /// command frame that [`EcuNode::on_frame`] returned; `None` when the map has no
    /// acknowledgement or no tick was answered since the last call.
    pub fn take_ack(&mut self) -> Option<Frame> {
        self.pending_ack.take()
    }

    fn step(&mut self, now_s: f64, dt_s: f64) {
        let m = |i: usize| {
            self.slots
                .get(i)
                .map_or(Measurement::missing(), |s| s.measurement(now_s))
        };
        let inputs = ControllerInputs {
            hitch_position: m(0),
            draft_n: m(1),
            wheel_speed_mps: m(2),
            ground_speed_mps: m(3),
            engine_speed_rpm: m(4),
            wheel_distance_m: m(5),
            operator: self.operator,
        };
        self.last_outputs = Some(self.controller.step(&inputs, dt_s));
        self.stats.steps += 1;
    }

    fn command_frame(&mut self) -> Result<Frame, AdapterError> {
        let command = self.last_outputs.and_then(|o| o.hitch_position_command);
        let mapped: Option<&MappedMessage> = self.codec.messages().get(self.command_message);
        let Some(mapped) = mapped else {
            return Err(AdapterError::MissingSignal {
                signal: if self.valve {
                    BenchSignal::HitchValveCommand
                } else {
                    BenchSignal::HitchPositionCommand
                },
                why: "it is the ECU's output",
            });
        };
        let frame = if self.valve {
            let measured = self.slots[0].stamp_s.and(self.slots[0].value);
            let ride = self.last_outputs.and_then(|o| o.ride_velocity_per_s);
            let u = crate::controller::valve_command(&self.params, command, measured, ride);
            self.codec.encode_with(mapped, |s| {
                (s == BenchSignal::HitchValveCommand).then_some(u)
            })?
        } else {
            self.codec.encode_with(mapped, |s| {
                (s == BenchSignal::HitchPositionCommand)
                    .then_some(command)
                    .flatten()
            })?
        };
        self.stats.commands_sent += 1;
        Ok(frame)
    }
}

/// Next periodic deadline after `t_s`, without bursts after a stall.
fn next_deadline(previous_s: f64, period_s: f64, t_s: f64) -> f64 {
    let next = previous_s + period_s;
    if next <= t_s { t_s + period_s } else { next }
}

fn find(
    codec: &MappedCodec,
    signal: BenchSignal,
    needed: Direction,
    why: &'static str,
) -> Result<usize, AdapterError> {
    let index = codec
        .message_index_of(signal)
        .ok_or(AdapterError::MissingSignal { signal, why })?;
    let m = codec
        .messages()
        .get(index)
        .ok_or(AdapterError::MissingSignal { signal, why })?;
    if m.direction != needed {
        return Err(AdapterError::WrongDirection {
            signal,
            message: m.name.clone(),
            actual: m.direction,
            needed,
        });
    }
    Ok(index)
}

/// What a [`run`] did.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct RunSummary {
    /// The node's counters at the end.
    pub node: NodeStats,
    /// Error frames seen on the bus.
    pub bus_errors: u64,
    /// Address-claim events (claimed, conflicts won).
    pub claim_events: Vec<ClaimEvent>,
}

/// Run `node` on `bus` until `shutdown` completes or the bus closes. Sets the bus's receive
/// filters to the node's messages, refuses a listen-only bus, logs state and exit-code changes
/// with `tracing`. No address claim: see [`run_claimed`].
pub async fn run<B: Bus>(
    bus: &B,
    node: &mut EcuNode,
    shutdown: impl Future<Output = ()>,
) -> Result<RunSummary, AdapterError> {
    run_with(bus, node, false, &mut NoOperatorInput, shutdown).await
}

/// [`run`], first claiming the map's `ecu_address` (J1939-81, [`claim_at_start`]) and
/// watching it for the rest of the run: a lost claim or another node sending from the address
/// ends the run with [`AdapterError::AddressConflict`] (after sending Cannot Claim). What a
/// real or virtual CAN interface needs (`hitchbench ecu`).
pub async fn run_claimed<B: Bus>(
    bus: &B,
    node: &mut EcuNode,
    shutdown: impl Future<Output = ()>,
) -> Result<RunSummary, AdapterError> {
    run_with(bus, node, true, &mut NoOperatorInput, shutdown).await
}

/// Receive filters for [`EcuNode::receive_filters`] plus what address management needs:
/// Address Claimed, Request, and every frame from the ECU's own address (another node).
pub fn claim_filters(node: &EcuNode) -> Vec<IdFilter> {
    let mut f = node.receive_filters();
    f.push(IdFilter::pgn(Pgn::ADDRESS_CLAIMED));
    f.push(IdFilter::pgn(Pgn::REQUEST));
    f.push(IdFilter::source(node.address()));
    f
}

/// Logs the node's events: the clock switch at INFO, the first invalid frame of each kind at
/// WARN. Returns them for callers that also record them.
pub fn log_events(bus: &str, node: &mut EcuNode) -> Vec<EcuEvent> {
    let events = node.take_events();
    for e in &events {
        match e {
            EcuEvent::SwitchedToLockstep { sequence, time_s } => tracing::info!(
                bus,
                ?sequence,
                ?time_s,
                "auto clock: the plant's lockstep tick arrived, switching to lockstep"
            ),
            EcuEvent::InvalidFrame { kind, detail } => tracing::warn!(
                bus,
                kind = kind.as_str(),
                %detail,
                "ignoring frames of this kind (first one; counted from now on)"
            ),
        }
    }
    events
}

/// The operator's side of a stand-alone ECU (its HMI): settings changes while it runs, and
/// the notice that it runs. `hitchbench ecu --operator-stdin` reads them from its standard
/// input; a bench that runs the ECU as its own process writes them there.
pub trait OperatorInput {
    /// The next settings; `None` when the input has ended (the ECU then stops cleanly).
    /// Must be cancel safe: the run loop polls it in a `select!` with the bus.
    fn next(&mut self) -> impl Future<Output = Option<OperatorSettings>>;

    /// Called once, when the ECU has claimed its address and starts taking frames.
    fn ready(&mut self, address: u8) {
        let _ = address;
    }
}

/// No operator input: the settings of the configuration for the whole run.
#[derive(Debug, Clone, Copy, Default)]
pub struct NoOperatorInput;

impl OperatorInput for NoOperatorInput {
    async fn next(&mut self) -> Option<OperatorSettings> {
        std::future::pending().await
    }
}

/// [`run_claimed`] with an operator input: settings from `input` apply from the next
/// controller step on (the input is polled before the bus, so a change sent before a lockstep
/// tick applies to that tick's step); the run ends cleanly when the input ends.
pub async fn run_claimed_with_input<B: Bus, I: OperatorInput>(
    bus: &B,
    node: &mut EcuNode,
    input: &mut I,
    shutdown: impl Future<Output = ()>,
) -> Result<RunSummary, AdapterError> {
    run_with(bus, node, true, input, shutdown).await
}

async fn run_with<B: Bus, I: OperatorInput>(
    bus: &B,
    node: &mut EcuNode,
    claim: bool,
    input: &mut I,
    shutdown: impl Future<Output = ()>,
) -> Result<RunSummary, AdapterError> {
    if !bus.tx_policy().is_allowed() {
        let reason = match bus.tx_policy() {
            hitchbench_can::TxPolicy::ListenOnly { reason } => reason.clone(),
            hitchbench_can::TxPolicy::Allowed { reason } => reason.clone(),
        };
        return Err(AdapterError::ListenOnly {
            iface: bus.name().to_owned(),
            reason,
        });
    }
    let mut summary = RunSummary::default();
    let mut claimer = None;
    let mut deferred = Vec::new();
    if claim {
        bus.set_filters(&claim_filters(node))?;
        let started = claim_at_start(bus, ECU_NAME, node.address())
            .await
            .map_err(|e| match e {
                ClaimError::Bus(b) => AdapterError::Bus(b),
                ClaimError::Conflict { iface, event, .. } => {
                    AdapterError::AddressConflict { iface, event }
                }
            })?;
        for e in &started.events {
            tracing::info!(bus = bus.name(), "{e}");
        }
        summary.claim_events = started.events;
        claimer = Some(started.claimer);
        deferred = started.deferred;
    } else {
        bus.set_filters(&node.receive_filters())?;
    }
    let start = tokio::time::Instant::now();
    let since = |t: tokio::time::Instant| t.saturating_duration_since(start).as_secs_f64();
    let mut last_reported = None;
    let mut down_since: Option<tokio::time::Instant> = None;
    let mut deferred = deferred.into_iter();
    tokio::pin!(shutdown);
    tracing::info!(
        bus = bus.name(),
        address = format!("{:#04X}", node.address()),
        "emulated hitch ECU running"
    );
    input.ready(node.address());
    loop {
        let timer_s = node.next_timer_s();
        let deadline = timer_s.map(|t| start + Duration::from_secs_f64(t.max(0.0)));
        let event = match deferred.next() {
            Some(ev) => Some(Ok(ev)),
            None => tokio::select! {
                biased;
                () = &mut shutdown => break,
                op = input.next() => {
                    match op {
                        Some(o) => {
                            tracing::info!(operator = ?o, "operator settings changed");
                            node.set_operator(o);
                        }
                        None => {
                            tracing::info!("operator input ended: stopping");
                            break;
                        }
                    }
                    continue;
                }
                event = bus.recv() => Some(event),
                () = sleep_until(deadline) => None,
            },
        };
        let out = match event {
            Some(Ok(BusEvent::Frame { frame, .. })) => {
                if let Some(c) = claimer.as_mut() {
                    let o = c.handle_frame(&frame, start.elapsed());
                    for f in &o.frames {
                        bus.send(f).await?;
                    }
                    for e in o.events {
                        if e.is_fatal() {
                            tracing::error!(bus = bus.name(), "{e}");
                            return Err(AdapterError::AddressConflict {
                                iface: bus.name().to_owned(),
                                event: e,
                            });
                        }
                        tracing::warn!(bus = bus.name(), "{e}");
                        summary.claim_events.push(e);
                    }
                }
                let management = frame
                    .j1939_id()
                    .is_some_and(|id| id.pgn == Pgn::ADDRESS_CLAIMED || id.pgn == Pgn::REQUEST);
                if management && claimer.is_some() {
                    None
                } else {
                    node.on_frame(&frame, since(tokio::time::Instant::now()))?
                }
            }
            Some(Ok(BusEvent::Error(e))) => {
                summary.bus_errors += 1;
                tracing::warn!(bus = bus.name(), error = %e.description, "CAN error frame");
                None
            }
            Some(Ok(BusEvent::InterfaceDown { reason })) => {
                tracing::warn!(bus = bus.name(), %reason, "interface_down: inputs will go stale");
                down_since.get_or_insert_with(tokio::time::Instant::now);
                None
            }
            Some(Ok(BusEvent::InterfaceUp)) => {
                let down_s = down_since.take().map_or(0.0, |t| t.elapsed().as_secs_f64());
                tracing::warn!(
                    bus = bus.name(),
                    down_s,
                    "interface_up: interface up again after {down_s:.3} s"
                );
                None
            }
            Some(Err(BusError::Closed { .. })) => break,
            Some(Err(e)) => return Err(e.into()),
            None => {
                // The sleep ended, so the deadline has passed; converting it to a Duration
                // and back may round below it, which would leave the timer due forever.
                let now_s = since(tokio::time::Instant::now()).max(timer_s.unwrap_or(0.0));
                node.on_timer(now_s)?
            }
        };
        log_events(bus.name(), node);
        let ack = node.take_ack();
        for frame in out.into_iter().chain(ack) {
            match bus.send(&frame).await {
                Ok(()) => {}
                // Refused or closed: nothing more can be sent.
                Err(e @ (BusError::TxRefused { .. } | BusError::Closed { .. })) => {
                    return Err(e.into());
                }
                // The interface may go down and come back, a queue may stay full: the frame
                // is lost (counted by the bus as `tx_failed`), the ECU keeps running.
                Err(e) => tracing::debug!(bus = bus.name(), error = %e, "command frame not sent"),
            }
        }
        if let Some(o) = node.last_outputs() {
            let now = (o.state, o.exit_reason);
            if last_reported != Some(now) {
                tracing::info!(
                    state = o.state.as_str(),
                    exit_code = o.exit_reason.code(),
                    command = ?o.hitch_position_command,
                    "ECU state"
                );
                last_reported = Some(now);
            }
        }
    }
    summary.node = node.stats();
    tracing::info!(
        invalid_frames = %summary.node.invalid.to_text(),
        ?summary,
        "emulated hitch ECU stopped"
    );
    Ok(summary)
}

async fn sleep_until(deadline: Option<tokio::time::Instant>) {
    match deadline {
        Some(d) => tokio::time::sleep_until(d).await,
        None => std::future::pending().await,
    }
}
