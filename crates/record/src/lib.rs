//! hitchbench-record: see ARCHITECTURE.md.
