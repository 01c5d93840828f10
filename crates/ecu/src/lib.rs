//! hitchbench-ecu: see ARCHITECTURE.md.
