//! `hitchbench operating-point` (skeleton; filled by the plant work).
use anyhow::{Result, bail};

#[derive(Debug, clap::Args)]
pub struct Args {}

pub fn run(_args: Args) -> Result<()> {
    bail!("operating-point is not built yet")
}
