//! The paper's applications: data generators, loaders, training recipes and evaluations.

pub mod cross;
pub mod filter_frames;
pub mod hand;
pub mod lane;
pub mod score;
pub mod wafer;
