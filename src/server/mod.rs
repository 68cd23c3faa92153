//! Placeholder until `expectd serve` lands.

use crate::Error;

#[derive(Debug, clap::Args)]
pub struct ServeArgs {}

pub fn serve(_args: &ServeArgs) -> Result<(), Error> {
    Err(Error::NotBuilt("serve"))
}
