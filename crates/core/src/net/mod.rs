//! Dense feed-forward networks and their training.
//!
//! Pure math over `ndarray`: no I/O, no async, no serde. Weights are `f32`; every random choice
//! (initialisation, shuffling, validation split) comes from a caller-given seed, so the same
//! seed gives bit-identical weights.

mod activation;
mod layer;
mod loss;
mod network;
mod optim;
mod train;

pub use activation::Activation;
pub(crate) use layer::sum;
pub use layer::{Dense, Window};
pub use loss::{softmax_in_place, Loss};
pub use network::Network;
pub use optim::Optimizer;
pub use train::{fit, Progress, Samples, TrainConfig, TrainEvent, TrainReport};

/// Errors of network construction and training.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum NetError {
    #[error("layer {layer} expects {expected} inputs but the previous layer gives {got}")]
    LayerMismatch { layer: usize, expected: usize, got: usize },
    #[error("a network needs at least one layer")]
    Empty,
    #[error("layer weights are {rows}x{cols} but the bias has {bias} values")]
    BiasMismatch { rows: usize, cols: usize, bias: usize },
    #[error("{what} has {got} columns, the network needs {expected}")]
    DataWidth { what: &'static str, expected: usize, got: usize },
    #[error("inputs have {inputs} rows but targets have {targets}")]
    RowCount { inputs: usize, targets: usize },
    #[error("no training samples")]
    NoSamples,
    #[error("softmax cross-entropy needs a linear output layer (it applies the softmax itself)")]
    SoftmaxNeedsLinearOutput,
    #[error("invalid training configuration: {0}")]
    Config(&'static str),
    #[error("training diverged (loss is not finite at epoch {epoch})")]
    Diverged { epoch: usize },
}

/// A deterministic random number generator for a seed.
pub fn rng_from_seed(seed: u64) -> rand_chacha::ChaCha8Rng {
    use rand::SeedableRng;
    rand_chacha::ChaCha8Rng::seed_from_u64(seed)
}
