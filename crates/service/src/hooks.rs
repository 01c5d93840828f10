//! What a scenario ([`crate::scenario`]) does to a run while it runs: the operator's timeline
//! and node faults (the emulated ECU killed and restarted). Pure data; the in-process pump of
//! [`crate::run`] carries it out at the start of each step and records every action as a
//! `/run/events` record (`operator`, `fault_injected`).

use hitchbench_ecu::OperatorSettings;

/// When an action fires: at a simulated time or a travelled distance (the first step that
/// reaches it).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Trigger {
    /// Simulated time [s].
    TimeS(f64),
    /// Distance travelled by the rear axle [m].
    DistanceM(f64),
}

impl Trigger {
    /// Whether a step at `t_s` with the tractor at `distance_m` has reached it.
    pub fn reached(self, t_s: f64, distance_m: f64) -> bool {
        match self {
            Trigger::TimeS(t) => t_s >= t,
            Trigger::DistanceM(d) => distance_m >= d,
        }
    }

    /// `at 12 s` / `at 40 m`.
    pub fn describe(self) -> String {
        match self {
            Trigger::TimeS(t) => format!("at {t} s"),
            Trigger::DistanceM(d) => format!("at {d} m"),
        }
    }
}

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
}

impl RunHooks {
    /// Whether there is nothing to do.
    pub fn is_empty(&self) -> bool {
        self.timeline.is_empty()
    }
}
