//! The error of the tasks (training, evaluation, scoring, filtering a folder) and of `report`:
//! each library module's typed error they meet, wrapped, plus usage and output errors. It wraps
//! only modules below the tasks; the command line's own error (`cli::Error`) wraps this one.

use crate::dataset::DatasetError;
use crate::filter::{FrameError, ModelError};
use crate::modelfile::ModelFileError;
use crate::net::NetError;

#[derive(Debug, thiserror::Error)]
pub enum Error {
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
    #[error("cannot write {path}: {source}")]
    Output { path: String, source: std::io::Error },
    #[error("{0}")]
    Usage(String),
}

impl Error {
    pub fn output(path: &std::path::Path, source: std::io::Error) -> Self {
        Error::Output { path: path.display().to_string(), source }
    }
}
