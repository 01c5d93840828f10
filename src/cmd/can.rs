//! `hitchbench can ...` (skeleton; filled by the CAN work).
use anyhow::{Result, bail};

#[derive(Debug, clap::Subcommand)]
pub enum CanCommand {
    /// Live decoded view of a CAN interface.
    Monitor {},
}

pub fn run(_c: CanCommand) -> Result<()> {
    bail!("can monitor is not built yet")
}
