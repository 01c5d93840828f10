//! hitchbench-service: configuration, the run loop and its clocks, orchestration of plant, bus,
//! emulated ECU and recorder. See `ARCHITECTURE-service.md`.
//!
//! * [`config`]: the run configuration (TOML, composed of plant, field, ECU, map and run
//!   sections; embedded defaults).
//! * [`node`]: the sans-IO [`node::PlantNode`] (sensor frames on the grid, lockstep tick, ECU
//!   timeout).
//! * [`run`]: one run on the in-process pump, a SocketCAN interface, or the real-time loop.
//! * [`clock`]: absolute-deadline schedule, lateness statistics, real-time thread set-up.
//! * [`faults`]: signal and frame faults on a window (sans-IO), and their `[[fault]]` tables.
//! * [`recording`], [`summary`]: what a run records and reports.
//! * [`live`]: the live view, a Foxglove WebSocket server fed by the recorder (`--live`).

pub mod battery;
pub mod bus_monitor;
pub mod claim;
pub mod clock;
pub mod config;
pub mod faults;
pub mod hooks;
pub mod live;
pub mod node;
pub mod recording;
pub mod replay;
pub mod resim;
pub mod run;
pub mod scenario;
pub mod scores;
pub mod summary;
pub mod tune;

pub use config::{ConfigError, Overrides, RunConfig, RunSettings};
pub use node::{NodeEvent, NodeSettings, PlantNode};
pub use run::{ClockMode, RunOptions, RunReport, ServiceError, run};
pub use summary::RunSummary;
