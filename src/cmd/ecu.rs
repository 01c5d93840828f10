//! `hitchbench ecu` (skeleton; filled by the ECU work).
use anyhow::{Result, bail};

#[derive(Debug, clap::Args)]
pub struct Args {}

pub fn run(_args: Args) -> Result<()> {
    bail!("ecu is not built yet")
}
