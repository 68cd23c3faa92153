//! Placeholder until `expectd loadgen` lands.

use crate::Error;

#[derive(Debug, clap::Args)]
pub struct LoadgenArgs {}

pub fn run(_args: &LoadgenArgs) -> Result<(), Error> {
    Err(Error::NotBuilt("loadgen"))
}
