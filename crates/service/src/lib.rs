//! hitchbench-service: see ARCHITECTURE.md.
