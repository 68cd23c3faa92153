//! Placeholder until the hand task lands.

use crate::Error;

#[derive(Debug, clap::Args)]
pub struct EvalArgs {}

#[derive(Debug, clap::Args)]
pub struct TrainArgs {}

pub fn eval(_args: &EvalArgs) -> Result<(), Error> {
    Err(Error::NotBuilt("eval hand"))
}

pub fn train(_args: &TrainArgs) -> Result<(), Error> {
    Err(Error::NotBuilt("train hand"))
}
