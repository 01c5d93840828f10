//! hitchbench-service: configuration, the run loop and its clocks, orchestration of plant, bus,
//! emulated ECU and recorder. See ARCHITECTURE.md.

pub mod clock;
