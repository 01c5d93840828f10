//! hitchbench-ecu: an emulated electro-hydraulic hitch controller.
//!
//! The core, [`HitchController`], is sans-IO: it takes the measured hitch position, draft,
//! wheel-based and ground-based speed (each with its age, so staleness can be judged) and the
//! operator settings, and returns the rear hitch position command, its state and an exit/reason
//! code (SPN 5819 numbering). It implements the behaviour of "Hitch control behaviour" in
//! `plant-model.md` and Langer (2017): position control with deadband, draft control against a
//! fixed or a learned reference (the running average of the draft in work) with the position
//! set-point capping the depth, a position/draft mix, slip control with hysteresis, rate
//! limits, float and transport.
//!
//! Every parameter is a plain `f64` field of [`EcuParams`] with a unit suffix, listed with its
//! range in [`EcuParams::tunable`] and settable by name for tuning; [`EcuConfig`] reads and
//! validates `bench-configs/ecu/*.toml`.
//!
//! [`adapter`] puts the controller on a bus of `hitchbench-can`: the sans-IO [`EcuNode`]
//! (frames and times in, frames out) and the thin async driver [`adapter::run`].
//!
//! Architecture invariant: the controller knows nothing about CAN, sockets, clocks or threads;
//! time enters only as the `dt_s` of [`HitchController::step`]. Only [`adapter::run`] touches a
//! bus or a clock.

pub mod adapter;
pub mod config;
pub mod controller;
pub mod filter;
pub mod io;
pub mod params;

pub use adapter::{AdapterError, ClockMode, EcuNode, NodeStats, RunSummary};
pub use config::{ConfigError, EcuConfig};
pub use controller::HitchController;
pub use io::{
    ControlMode, ControllerInputs, ControllerOutputs, ControllerState, Diagnostics, DraftSetpoint,
    ExitReason, HitchRequest, InputSet, Measurement, OperatorSettings,
};
pub use params::{EcuParams, ParamError, ParamSpec};
