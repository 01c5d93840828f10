//! The plant side of every run loop and the emulated ECU's timeline actions, sans-IO.
//!
//! A step of any loop is the same sequence, and [`PlantDriver`] holds it once:
//!
//! 1. [`PlantDriver::begin`]: the operator timeline's entries reached (the speed applied to the
//!    plant node here, the ECU's entries handed to an [`EcuControl`]), the fault windows opened
//!    and closed, and the frames a fault held back that are due now (to the plant: delivered
//!    here; to the ECU: returned, for the loop to deliver or send);
//! 2. [`PlantDriver::step`]: the plant node's step;
//! 3. [`PlantDriver::outgoing`]: each frame the plant sends, as the faults leave it;
//! 4. [`PlantDriver::incoming`]: each frame from the ECU's side, through the faults, to the node;
//! 5. [`PlantDriver::end`]: the faults' events, the node's counters, the step accounted and
//!    recorded ([`super::Ctx::after_step`]).
//!
//! The loops ([`super::pump_in_process`], [`super::lockstep_on_bus`], [`super::realtime`]) only
//! move frames: directly to the in-process ECU, or onto a bus and back. What they record differs
//! by where the bench's socket is: in process `/can/tx` is what the plant sent and `/can/rx` what
//! reached it after the faults; on a bus `/can/tx` is what went on the bus (after the faults) and
//! `/can/rx` what the socket received (before them).
//!
//! The ECU's side of the timeline is one rule ([`ecu_action`]), carried out by a node in this
//! loop ([`LocalEcu`]) or sent to the ECU's task on a bus ([`RemoteEcu`]).

use super::{Ctx, ServiceError};
use crate::faults::{BusTraffic, FaultDirection, FaultError, FaultInjector, FaultKind, LinkChange};
use crate::hooks::{Action, ECU_KILLED, ECU_RESTARTED, RunHooks, TimedAction};
use crate::node::{PlantNode, StepOutput};
use crate::recording::RunChannels;
use hitchbench_can::{Frame, MappedCodec};
use hitchbench_ecu::OperatorSettings;
use hitchbench_ecu::adapter::{ClockMode as EcuClock, EcuNode};
use hitchbench_ecu::config::EcuConfig;
use hitchbench_record::{CanDirection, EventKind, RunEvent};

/// What the emulated ECU is told to do by a timeline entry.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum EcuCommand {
    /// The operator's settings from now on.
    Operator(OperatorSettings),
    /// Stop: no frames, its state lost.
    Kill,
    /// Start again from the configuration with the operator's current settings.
    Start,
}

/// Carries out the ECU's timeline entries; returns the event to record.
pub(crate) trait EcuControl {
    /// Entry `name`: `action` is [`Action::Operator`], [`Action::EcuKill`] or
    /// [`Action::EcuStart`].
    fn apply(&mut self, name: &str, action: &Action) -> Result<RunEvent, ServiceError>;
}

/// What an ECU entry does, given whether the ECU runs now and whether the run has one to start:
/// the command to carry out (none when there is nothing to do) and the event. One rule for the
/// ECU in process and on a bus.
pub(crate) fn ecu_action(
    name: &str,
    action: &Action,
    running: bool,
    configured: bool,
) -> (Option<EcuCommand>, RunEvent) {
    match action {
        Action::Operator {
            settings,
            description,
        } => (
            Some(EcuCommand::Operator(*settings)),
            RunEvent::new(EventKind::Operator, format!("{name}: {description}")),
        ),
        Action::EcuKill => (
            running.then_some(EcuCommand::Kill),
            RunEvent::new(
                EventKind::FaultInjected,
                format!("{name} started: {ECU_KILLED}"),
            ),
        ),
        Action::EcuStart => {
            let (cmd, detail) = match (configured, running) {
                (true, false) => (
                    Some(EcuCommand::Start),
                    format!("{name} ended: {ECU_RESTARTED}"),
                ),
                (true, true) => (None, format!("{name}: the emulated ECU runs already")),
                (false, _) => (None, format!("{name}: no emulated ECU in this run")),
            };
            (cmd, RunEvent::new(EventKind::FaultInjected, detail))
        }
        Action::WheelSpeed(_) => (
            None,
            RunEvent::new(EventKind::Operator, format!("{name}: not an ECU entry")),
        ),
    }
}

/// The emulated ECU as a node of this loop (the in-process pump): killed is `None`; a start
/// builds it anew from `config` with the operator's settings so far.
pub(crate) struct LocalEcu {
    pub node: Option<EcuNode>,
    config: Option<EcuConfig>,
    codec: MappedCodec,
    clock: EcuClock,
    operator: Option<OperatorSettings>,
}

impl LocalEcu {
    pub fn new(
        node: Option<EcuNode>,
        config: Option<EcuConfig>,
        codec: MappedCodec,
        clock: EcuClock,
    ) -> Self {
        let operator = node.as_ref().map(|e| *e.operator());
        Self {
            node,
            config,
            codec,
            clock,
            operator,
        }
    }
}

impl EcuControl for LocalEcu {
    fn apply(&mut self, name: &str, action: &Action) -> Result<RunEvent, ServiceError> {
        let (cmd, event) = ecu_action(name, action, self.node.is_some(), self.config.is_some());
        match cmd {
            Some(EcuCommand::Operator(o)) => {
                self.operator = Some(o);
                if let Some(e) = self.node.as_mut() {
                    e.set_operator(o);
                }
            }
            Some(EcuCommand::Kill) => self.node = None,
            Some(EcuCommand::Start) => {
                if let Some(c) = self.config {
                    let mut e = EcuNode::new(c, self.codec.clone(), self.clock)?;
                    if let Some(o) = self.operator {
                        e.set_operator(o);
                    }
                    self.node = Some(e);
                }
            }
            None => {}
        }
        Ok(event)
    }
}

/// The emulated ECU in its own task on a bus: the commands go to the task
/// ([`super::ecu_supervisor`]) through a channel, ahead of the step's frames; whether it runs
/// is known here, because only these commands stop and start it.
pub(crate) struct RemoteEcu {
    tx: tokio::sync::mpsc::UnboundedSender<EcuCommand>,
    running: bool,
    configured: bool,
    /// A command went out since [`RemoteEcu::take_sent`] last looked.
    sent: bool,
    /// Kills sent, and (an ECU process) the count of kills its supervisor has carried out.
    kills_sent: u64,
    kills_done: Option<tokio::sync::watch::Receiver<u64>>,
}

impl RemoteEcu {
    pub fn new(tx: tokio::sync::mpsc::UnboundedSender<EcuCommand>, configured: bool) -> Self {
        Self {
            tx,
            running: configured,
            configured,
            sent: false,
            kills_sent: 0,
            kills_done: None,
        }
    }

    /// With an ECU process: `done` counts the kills its supervisor has carried out (the child
    /// reaped), so that [`RemoteEcu::settle`] can wait for them.
    pub fn with_kills_done(mut self, done: tokio::sync::watch::Receiver<u64>) -> Self {
        self.kills_done = Some(done);
        self
    }

    /// Waits until every kill sent has been carried out (an ECU process: the child is gone, so
    /// it cannot answer the next tick), at most `limit`. An ECU task of this process needs no
    /// wait: it takes the kill before the tick's frame (its commands come first). Returns
    /// false when the limit ran out.
    pub async fn settle(&mut self, limit: std::time::Duration) -> bool {
        let sent = self.kills_sent;
        let Some(done) = self.kills_done.as_mut() else {
            return true;
        };
        tokio::time::timeout(limit, done.wait_for(|n| *n >= sent))
            .await
            .is_ok_and(|r| r.is_ok())
    }

    /// Whether a command was sent since the last call: the loop then lets the ECU's task
    /// act on it before the step's frames go out (a kill before the tick, an operator line
    /// on an ECU process's input before the tick).
    pub fn take_sent(&mut self) -> bool {
        std::mem::take(&mut self.sent)
    }

    /// Whether an answer can come: not from the emulated ECU while a scenario has killed it
    /// (the loop need not wait for it); always from an ECU this run does not emulate.
    pub fn may_answer(&self) -> bool {
        self.running || !self.configured
    }
}

impl EcuControl for RemoteEcu {
    fn apply(&mut self, name: &str, action: &Action) -> Result<RunEvent, ServiceError> {
        let (cmd, event) = ecu_action(name, action, self.running, self.configured);
        if let Some(c) = cmd {
            match c {
                EcuCommand::Kill => {
                    self.running = false;
                    self.kills_sent += 1;
                }
                EcuCommand::Start => self.running = true,
                EcuCommand::Operator(_) => {}
            }
            // A task that has ended (its bus closed) takes no more commands: nothing to do.
            let _ = self.tx.send(c);
            self.sent = true;
        }
        Ok(event)
    }
}

/// The plant side of a run loop (module docs).
pub(crate) struct PlantDriver {
    timeline: Vec<TimedAction>,
    fired: Vec<bool>,
    faults: Option<FaultInjector>,
    k: u64,
    distance_m: f64,
    /// In process: `/can/rx` records the frames that reach the node (after the faults).
    in_process: bool,
}

impl PlantDriver {
    /// The driver of `node` with a scenario's `hooks` (faults resolved against `codec`).
    /// `in_process`: the pump's recording rule (module docs); `real_bus`: a CAN interface, so
    /// `bus_down` sets the link and error frames can be sent.
    pub fn new(
        node: &PlantNode,
        hooks: &RunHooks,
        codec: &MappedCodec,
        in_process: bool,
        real_bus: bool,
    ) -> Result<Self, ServiceError> {
        if !real_bus
            && let Some(f) = hooks
                .faults
                .iter()
                .find(|f| matches!(f.kind, FaultKind::ErrorFrames { .. }))
        {
            return Err(FaultError::Invalid {
                name: f.name.clone(),
                what: "error frames come from a CAN controller: they need a CAN interface (run on --iface)".into(),
            }
            .into());
        }
        let faults = if hooks.faults.is_empty() {
            None
        } else {
            let mut inj = FaultInjector::new(hooks.faults.clone(), codec)?;
            inj.on_bus(real_bus);
            Some(inj)
        };
        Ok(Self {
            timeline: hooks.timeline.clone(),
            fired: vec![false; hooks.timeline.len()],
            faults,
            k: 0,
            distance_m: node.plant().last_outputs().distance_m,
            in_process,
        })
    }

    /// The index of the step [`PlantDriver::step`] takes next.
    pub fn index(&self) -> u64 {
        self.k
    }

    /// Sets the index of the next step (the real-time loop skips the cycles it overran).
    pub fn set_index(&mut self, k: u64) {
        self.k = k;
    }

    /// The start of the next step (module docs, 1). Returns the held frames due now for the
    /// ECU, in order (those for the plant are delivered to `node` here), and the bus faults'
    /// work for the loop.
    pub fn begin(
        &mut self,
        node: &mut PlantNode,
        rec: &Rec<'_>,
        ecu: &mut dyn EcuControl,
    ) -> Result<Begin, ServiceError> {
        let t_s = node.time_of(self.k);
        let log = rec.log_ns(t_s);
        for (a, done) in self.timeline.iter().zip(self.fired.iter_mut()) {
            if *done || !a.at.reached(t_s, self.distance_m) {
                continue;
            }
            *done = true;
            let event = match &a.action {
                Action::WheelSpeed(v) => {
                    node.set_wheel_speed_mps(*v)?;
                    RunEvent::new(
                        EventKind::Operator,
                        format!("{}: wheel_speed_mps = {v}", a.name),
                    )
                }
                other => ecu.apply(&a.name, other)?,
            };
            rec.ch.event(log, event);
        }
        let mut begin = Begin::default();
        if let Some(inj) = self.faults.as_mut() {
            inj.advance(t_s, self.distance_m);
            let held = inj.due(t_s);
            begin.links = inj.take_link_changes();
            begin.traffic = inj.bus_traffic(t_s);
            record_fault_events(rec, inj);
            for (dir, f) in held {
                match dir {
                    FaultDirection::PlantToEcu => begin.to_ecu.push(f),
                    FaultDirection::EcuToPlant => {
                        rec.ch.frame(CanDirection::Rx, log, &f, None);
                        node.on_frame(&f, t_s);
                    }
                }
            }
        }
        Ok(begin)
    }

    /// The plant node's step (module docs, 2).
    pub fn step(&mut self, node: &mut PlantNode) -> Result<StepOutput, ServiceError> {
        let out = node.step(self.k)?;
        self.distance_m = out.outputs.distance_m;
        Ok(out)
    }

    /// A frame the plant sends at `t_s`, as the faults leave it (module docs, 3).
    pub fn outgoing(&mut self, frame: Frame, t_s: f64) -> Vec<Frame> {
        match self.faults.as_mut() {
            Some(inj) => inj.process(FaultDirection::PlantToEcu, frame, t_s, self.distance_m),
            None => vec![frame],
        }
    }

    /// A frame from the ECU's side at `t_s`: through the faults to the node (module docs, 4);
    /// in process also recorded as `/can/rx` at `log`. Whether a hitch command arrived.
    pub fn incoming(
        &mut self,
        node: &mut PlantNode,
        rec: &Rec<'_>,
        frame: Frame,
        t_s: f64,
        log: u64,
    ) -> bool {
        let frames = match self.faults.as_mut() {
            Some(inj) => inj.process(FaultDirection::EcuToPlant, frame, t_s, self.distance_m),
            None => vec![frame],
        };
        let mut command = false;
        for f in frames {
            if self.in_process {
                rec.ch.frame(CanDirection::Rx, log, &f, None);
            }
            command |= node.on_frame(&f, t_s);
        }
        command
    }

    /// The end of the step (module docs, 5): the run's end reason if it ends.
    pub fn end(&mut self, node: &PlantNode, ctx: &mut Ctx<'_>, out: &StepOutput) -> Option<String> {
        self.finish(&ctx.rec());
        ctx.ecu_timeouts = node.counters().ecu_timeouts;
        ctx.invalid = node.counters().invalid;
        ctx.after_step(out)
    }

    /// The driver's part of the step's end: the faults' events recorded, the index advanced
    /// (the real-time loop, whose summary is kept on another thread).
    pub fn finish(&mut self, rec: &Rec<'_>) {
        if let Some(inj) = self.faults.as_mut() {
            record_fault_events(rec, inj);
        }
        self.k += 1;
    }
}

/// Where the driver records: the run's channels and how simulated time maps to log time.
pub(crate) struct Rec<'a> {
    pub ch: &'a RunChannels,
    /// Log times of simulated time (virtual lockstep from `wall_start_ns`); else now.
    pub lockstep: bool,
    pub wall_start_ns: u64,
}

/// Log time of simulated time `t_s` in a lockstep run whose time 0 is logged at
/// `wall_start_ns`.
pub fn lockstep_log_ns(wall_start_ns: u64, t_s: f64) -> u64 {
    wall_start_ns + (t_s.max(0.0) * 1e9).round() as u64
}

impl Rec<'_> {
    /// Log time of simulated time `t_s` (lockstep) or now (real time).
    pub fn log_ns(&self, t_s: f64) -> u64 {
        if self.lockstep {
            lockstep_log_ns(self.wall_start_ns, t_s)
        } else {
            super::unix_ns(std::time::SystemTime::now())
        }
    }
}

/// What a step's start hands the loop ([`PlantDriver::begin`]).
#[derive(Debug, Default)]
pub(crate) struct Begin {
    /// Held plant frames due now, for the ECU (in order).
    pub to_ecu: Vec<Frame>,
    /// A babbling node's frames and error frames to put on the bus now.
    pub traffic: Vec<BusTraffic>,
    /// `bus_down` edges (on a CAN interface): set the link down or up.
    pub links: Vec<LinkChange>,
}

/// The fault windows' starts and ends as `fault_injected` events (`<name> started: ...`).
fn record_fault_events(rec: &Rec<'_>, inj: &mut FaultInjector) {
    for e in inj.take_events() {
        rec.ch.event(
            rec.log_ns(e.time_s),
            RunEvent::new(
                EventKind::FaultInjected,
                format!(
                    "{} {}: {} (at {:.3} s, {:.3} m)",
                    e.name,
                    e.edge.as_str(),
                    e.description,
                    e.time_s,
                    e.distance_m
                ),
            ),
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    fn runtime() -> tokio::runtime::Runtime {
        tokio::runtime::Builder::new_current_thread()
            .enable_time()
            .build()
            .expect("runtime")
    }

    /// A kill of an ECU process is settled only once its supervisor has carried it out; an
    /// ECU task of this process (no count) needs no wait; a supervisor that never reports
    /// lets the wait run out.
    #[test]
    fn a_kill_settles_when_the_supervisor_has_carried_it_out() {
        runtime().block_on(async {
            let (tx, mut rx) = tokio::sync::mpsc::unbounded_channel();
            let mut task = RemoteEcu::new(tx, true);
            task.apply("kill", &Action::EcuKill).expect("apply");
            assert_eq!(rx.recv().await, Some(EcuCommand::Kill));
            assert!(task.settle(Duration::from_millis(1)).await);

            let (tx, mut rx) = tokio::sync::mpsc::unbounded_channel();
            let (done_tx, done_rx) = tokio::sync::watch::channel(0_u64);
            let mut process = RemoteEcu::new(tx, true).with_kills_done(done_rx);
            assert!(
                process.settle(Duration::from_millis(1)).await,
                "no kill yet"
            );
            process.apply("kill", &Action::EcuKill).expect("apply");
            assert!(
                !process.settle(Duration::from_millis(20)).await,
                "settled before the supervisor reaped the child"
            );
            let supervisor = tokio::spawn(async move {
                assert_eq!(rx.recv().await, Some(EcuCommand::Kill));
                tokio::time::sleep(Duration::from_millis(30)).await;
                done_tx.send_modify(|n| *n += 1);
                done_tx
            });
            assert!(process.settle(Duration::from_secs(5)).await);
            let _done_tx = supervisor.await.expect("supervisor");
        });
    }
}
