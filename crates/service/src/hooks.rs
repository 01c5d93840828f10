//! What a scenario ([`crate::scenario`]) does to a run while it runs: the operator's timeline,
//! node faults (the emulated ECU killed and restarted) and signal and frame faults
//! ([`crate::faults`]). Pure data; the in-process pump of [`crate::run`] carries it out at the
//! start of each step (the faults on every frame between plant and ECU) and records every
//! action as a `/run/events` record (`operator`, `fault_injected`).

use crate::faults::FaultSpec;
use hitchbench_ecu::OperatorSettings;

/// When an action fires: at a simulated time or a travelled distance (the first step that
/// reaches it); the fault windows' edges are the same.
pub use crate::faults::Trigger;

/// The `fault_injected` event texts of an ECU kill and restart (`<entry> started: ...`,
/// `<entry> ended: ...`): one fault window from the kill to the restart, whatever the two
/// entries are called.
pub const ECU_KILLED: &str = "the emulated ECU is killed";
pub const ECU_RESTARTED: &str = "the emulated ECU starts again";

/// What happens.
#[derive(Debug, Clone, PartialEq)]
pub enum Action {
    /// The operator's settings from now on (the emulated ECU's; `description` says what
    /// changed).
    Operator {
        settings: OperatorSettings,
        description: String,
    },
    /// The operator's speed from now on [m/s] ([`crate::node::PlantNode::set_wheel_speed_mps`]:
    /// the CVT's set speed, or the prescribed wheel speed).
    WheelSpeed(f64),
    /// The emulated ECU stops (killed: no frames, its state lost).
    EcuKill,
    /// The emulated ECU starts again from its configuration, with the operator's current
    /// settings (a reboot).
    EcuStart,
}

/// One timeline entry.
#[derive(Debug, Clone, PartialEq)]
pub struct TimedAction {
    /// Its name (what checks refer to with `after`).
    pub name: String,
    pub at: Trigger,
    pub action: Action,
}

/// Everything a scenario does during a run.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RunHooks {
    /// In file order; each fires once, at the first step that reaches its trigger.
    pub timeline: Vec<TimedAction>,
    /// Signal and frame faults on the frames between plant and ECU.
    pub faults: Vec<FaultSpec>,
}

impl RunHooks {
    /// Whether there is nothing to do.
    pub fn is_empty(&self) -> bool {
        self.timeline.is_empty() && self.faults.is_empty()
    }
}
