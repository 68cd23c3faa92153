//! Placeholder until `expectd filter` lands.

use crate::Error;

#[derive(Debug, clap::Args)]
pub struct FilterArgs {}

pub fn run(_args: &FilterArgs) -> Result<(), Error> {
    Err(Error::NotBuilt("filter"))
}
