//! The command line: `expectd <command>`. Parsing lives here; the work lives in the modules
//! each command names, and so do their errors: [`Error`] only wraps them.

use clap::{Parser, Subcommand};

use crate::loadgen::{self, LoadError};
use crate::server::{self, ServerError};
use crate::tasks::{cross, filter_frames, hand, lane, score, wafer};
use crate::transfer::{self, StateCommand, TransferError};

/// What a command can fail with: the error of the module that ran it.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    #[error(transparent)]
    Task(#[from] crate::tasks::TaskError),
    #[error(transparent)]
    Server(#[from] ServerError),
    #[error(transparent)]
    Load(#[from] LoadError),
    #[error(transparent)]
    Transfer(#[from] TransferError),
}

impl Error {
    /// The command's output was closed before it was all written (`expectd score ... | head`):
    /// the reader wanted no more, which is not a failure.
    pub fn is_broken_pipe(&self) -> bool {
        let mut cause: Option<&(dyn std::error::Error + 'static)> = Some(self);
        while let Some(e) = cause {
            if e.downcast_ref::<std::io::Error>().is_some_and(|io| io.kind() == std::io::ErrorKind::BrokenPipe) {
                return true;
            }
            cause = e.source();
        }
        false
    }
}

#[derive(Debug, Parser)]
#[command(name = "expectd", version, about = "Filters live data streams with learned expectations")]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Reproduce one of the paper's results beside its baselines.
    #[command(subcommand)]
    Eval(EvalCommand),
    /// Train a model and write it to a file.
    #[command(subcommand)]
    Train(TrainCommand),
    /// Run a folder of image frames through an image model, writing what it saw and expected.
    Filter(filter_frames::FilterArgs),
    /// Run the rows of a trace file through a model, in order, as one stream.
    Score(score::ScoreArgs),
    /// Serve models over HTTP and WebSocket.
    Serve(server::ServeArgs),
    /// Drive a running server with synthetic frames and report throughput and latency.
    Loadgen(loadgen::LoadgenArgs),
    /// Move streams between Redis (`serve --state redis://`) and a snapshot file.
    #[command(subcommand)]
    State(StateCommand),
    /// Serve, with generated lane, hands and wafer streams flowing: open the page at `/`.
    Demo(crate::demo::DemoArgs),
}

#[derive(Debug, Subcommand)]
pub enum EvalCommand {
    /// The 10x10 cross: which pixels the task network attends to (paper Fig. 2).
    Cross(cross::EvalArgs),
    /// Lane-marker tracking with and without de-emphasised surprises (paper §3.1).
    Lane(lane::EvalArgs),
    /// Fault detection in drifting wafer traces (paper §3.2).
    Wafer(wafer::EvalArgs),
    /// Hand tracking with an a-priori expectation (paper §3.3, Table 1).
    Hand(hand::EvalArgs),
}

#[derive(Debug, Subcommand)]
pub enum TrainCommand {
    Cross(cross::TrainArgs),
    Lane(lane::TrainArgs),
    Wafer(wafer::TrainArgs),
    /// Any fixed-length numeric vector stream, labelled or not.
    Trace(wafer::TraceTrainArgs),
    Hand(hand::TrainArgs),
}

pub fn run(cli: Cli) -> Result<(), Error> {
    match cli.command {
        Command::Eval(EvalCommand::Cross(args)) => cross::eval(&args)?,
        Command::Eval(EvalCommand::Lane(args)) => lane::eval(&args)?,
        Command::Eval(EvalCommand::Wafer(args)) => wafer::eval(&args)?,
        Command::Eval(EvalCommand::Hand(args)) => hand::eval(&args)?,
        Command::Train(TrainCommand::Cross(args)) => cross::train(&args)?,
        Command::Train(TrainCommand::Lane(args)) => lane::train(&args)?,
        Command::Train(TrainCommand::Wafer(args)) => wafer::train(&args)?,
        Command::Train(TrainCommand::Trace(args)) => wafer::train_trace(&args)?,
        Command::Train(TrainCommand::Hand(args)) => hand::train(&args)?,
        Command::Filter(args) => filter_frames::run(&args)?,
        Command::Score(args) => score::run(&args)?,
        Command::Serve(args) => server::serve(&args)?,
        Command::Loadgen(args) => loadgen::run(&args)?,
        Command::State(command) => transfer::run(&command)?,
        Command::Demo(args) => crate::demo::run(&args)?,
    }
    Ok(())
}
