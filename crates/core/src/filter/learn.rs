use ndarray::{Array2, ArrayView2, Axis};

use super::TaskNet;
use crate::net::{fit, Activation, NetError, Network, Samples, TrainConfig, TrainReport};

/// The task network's hidden units for each input row.
pub fn hidden_activations(task: &TaskNet, inputs: ArrayView2<f32>) -> Result<Array2<f32>, NetError> {
    Ok(task.net.prefix(task.hidden_layers)?.forward_batch(inputs))
}

/// Trains a linear head `hidden → target` with the task network's input→hidden layers frozen
/// (the modified IRRE): the head can only use what the task network already encodes. `targets`
/// is the next frame for an expectation, or the same frame for a reconstruction.
pub fn fit_expectation_head(
    task: &TaskNet,
    inputs: ArrayView2<f32>,
    targets: ArrayView2<f32>,
    config: &TrainConfig,
) -> Result<(Network, TrainReport), NetError> {
    let encoder = task.net.prefix(task.hidden_layers)?;
    let head = Network::random(encoder.output_len(), &[(targets.ncols(), Activation::Linear)], config.seed);
    let mut stacked = encoder.then(&head)?;
    stacked.freeze_first(task.hidden_layers, true);
    let report = fit(&mut stacked, Samples::new(inputs, targets), None, config)?;
    let head = Network::from_layers(stacked.into_layers().split_off(task.hidden_layers))?;
    Ok((head, report))
}

/// Per-input mean over the rows: the default background.
pub fn mean_background(inputs: ArrayView2<f32>) -> Vec<f32> {
    inputs.mean_axis(Axis(0)).map(|m| m.to_vec()).unwrap_or_else(|| vec![0.0; inputs.ncols()])
}
