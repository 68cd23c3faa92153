//! What can be wrong with a model, a frame, or a stream's state.

use crate::net::NetError;

/// A model that does not hold together; the constructors refuse to build one.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum ModelError {
    #[error("shape {rows}x{cols} is empty or too large")]
    BadShape { rows: usize, cols: usize },
    #[error("{what} has {got} values, the model's input shape needs {expected}")]
    Width { what: &'static str, expected: usize, got: usize },
    #[error("{0}")]
    Inconsistent(&'static str),
    #[error(transparent)]
    Net(#[from] NetError),
}

/// A frame the step refuses; the stream's state is not touched.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum FrameError {
    #[error("{model} expects {expected} values, got {got}")]
    Length { model: String, expected: usize, got: usize },
    #[error("value {index} is not a finite number")]
    NotFinite { index: usize },
}

/// A stream state that does not fit its model (a restored snapshot's, say): stepping from it
/// would read the wrong widths or steer a region by a non-finite track.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum StateError {
    #[error("a {state} state does not belong to a {role} model")]
    Role { state: &'static str, role: &'static str },
    #[error("the expectation's basis has {got} values, the model makes it from {expected}")]
    Basis { expected: usize, got: usize },
    #[error("{0} is not finite")]
    NotFinite(&'static str),
    #[error("a track's radius must be positive")]
    Radius,
    #[error("{0}")]
    Unexpected(&'static str),
}
