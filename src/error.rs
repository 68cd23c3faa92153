//! The error type of the command-line front end: each library module's typed error, wrapped.

use crate::dataset::DatasetError;
use crate::filter::{FrameError, ModelError};
use crate::loadgen::LoadError;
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
    #[error(transparent)]
    Server(#[from] crate::server::ServerError),
    #[error(transparent)]
    Load(#[from] LoadError),
    #[error("cannot write {path}: {source}")]
    Output { path: String, source: std::io::Error },
    #[error("{0}")]
    Usage(String),
    #[error("{0} is not built yet")]
    NotBuilt(&'static str),
}

impl Error {
    pub fn output(path: &std::path::Path, source: std::io::Error) -> Self {
        Error::Output { path: path.display().to_string(), source }
    }
}
