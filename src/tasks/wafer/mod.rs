//! Placeholder until the wafer task lands.

use crate::Error;

#[derive(Debug, clap::Args)]
pub struct EvalArgs {}

#[derive(Debug, clap::Args)]
pub struct TrainArgs {}

#[derive(Debug, clap::Args)]
pub struct TraceTrainArgs {}

pub fn eval(_args: &EvalArgs) -> Result<(), Error> {
    Err(Error::NotBuilt("eval wafer"))
}

pub fn train(_args: &TrainArgs) -> Result<(), Error> {
    Err(Error::NotBuilt("train wafer"))
}

pub fn train_trace(_args: &TraceTrainArgs) -> Result<(), Error> {
    Err(Error::NotBuilt("train trace"))
}
