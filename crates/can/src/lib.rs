//! hitchbench-can: see ARCHITECTURE.md.
