//! Placeholder until `expectd score` lands.

use crate::Error;

#[derive(Debug, clap::Args)]
pub struct ScoreArgs {}

pub fn run(_args: &ScoreArgs) -> Result<(), Error> {
    Err(Error::NotBuilt("score"))
}
