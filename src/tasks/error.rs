//! What a task (training, evaluation, scoring, filtering a folder) can fail with: the typed error
//! of each module below it that it meets, and its own: an argument out of range, or data it
//! cannot use. The command line's error (`cli::Error`) wraps this one.

use crate::dataset::DatasetError;
use crate::filter::{FrameError, ModelError};
use crate::modelfile::ModelFileError;
use crate::net::NetError;
use crate::report::OutputError;
use crate::tasks::wafer::nab_score::NabError;

#[derive(Debug, thiserror::Error)]
pub enum TaskError {
    #[error(transparent)]
    Net(#[from] NetError),
    #[error(transparent)]
    Model(#[from] ModelError),
    #[error(transparent)]
    ModelFile(#[from] ModelFileError),
    #[error(transparent)]
    Frame(#[from] FrameError),
    #[error(transparent)]
    Dataset(#[from] DatasetError),
    #[error(transparent)]
    Output(#[from] OutputError),
    #[error(transparent)]
    Nab(#[from] NabError),
    /// A command-line argument outside what the task accepts.
    #[error("{flag} must be {rule}")]
    Argument { flag: &'static str, rule: String },
    #[error("{got} {what}; at least {need} are needed")]
    TooFew { what: String, need: usize, got: usize },
    #[error("{what} have {got} values, {expected} expected")]
    Width { what: String, expected: usize, got: usize },
    #[error("{what} do not all have the same length")]
    Ragged { what: &'static str },
    #[error("no row has a label other than the normal one ({normal})")]
    NoFaultLabel { normal: String },
    #[error("model {model} reads {len}-long traces, not images: use `expectd score` for it")]
    NotImages { model: String, len: usize },
    #[error("{path} not found: {what} (the real data sets live in ../shared/data)")]
    Missing { path: String, what: &'static str },
    #[error("{path}: {reason}")]
    BadLabels { path: String, reason: String },
    /// The data gave nothing to fit or calibrate on.
    #[error("{0}")]
    Degenerate(&'static str),
}

impl TaskError {
    pub fn argument(flag: &'static str, rule: impl Into<String>) -> Self {
        TaskError::Argument { flag, rule: rule.into() }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tasks::wafer::split_tail;
    use crate::tasks::SeedRange;

    #[test]
    fn an_argument_out_of_range_names_its_flag_and_its_rule() {
        let err = SeedRange { seeds: 0, first_seed: 1 }.list().expect_err("no seeds");
        assert!(matches!(err, TaskError::Argument { flag: "--seeds", .. }), "{err:?}");
        assert_eq!(err.to_string(), "--seeds must be at least 1, with the range within u64");
        assert!(SeedRange { seeds: 2, first_seed: u64::MAX }.list().is_err(), "past u64");
        let err = split_tail(100, 0.7).expect_err("too large a share");
        assert_eq!(err.to_string(), "--validation must be 0 or in [0.05, 0.5]");
        assert_eq!(split_tail(100, 0.2).ok(), Some(80));
    }
}
