use ndarray::{Array1, Array2, ArrayView1, ArrayView2, Axis};

use super::{rng_from_seed, Activation, Dense, Loss, NetError};

/// A stack of dense layers.
#[derive(Clone, Debug, PartialEq)]
pub struct Network {
    layers: Vec<Dense>,
}

/// Gradients of one layer's parameters.
#[derive(Clone, Debug)]
pub struct LayerGradient {
    pub weights: Array2<f32>,
    pub bias: Array1<f32>,
}

impl Network {
    /// Random weights from `seed`: `layers` lists each layer's (units, activation) after the
    /// input of width `inputs`.
    pub fn random(inputs: usize, layers: &[(usize, Activation)], seed: u64) -> Self {
        let mut rng = rng_from_seed(seed);
        let mut width = inputs;
        let layers = layers
            .iter()
            .map(|&(units, activation)| {
                let layer = Dense::random(width, units, activation, &mut rng);
                width = units;
                layer
            })
            .collect();
        Network { layers }
    }

    /// Checks that each layer's inputs match the previous layer's outputs.
    pub fn from_layers(layers: Vec<Dense>) -> Result<Self, NetError> {
        if layers.is_empty() {
            return Err(NetError::Empty);
        }
        for (i, pair) in layers.windows(2).enumerate() {
            if pair[1].inputs() != pair[0].outputs() {
                return Err(NetError::LayerMismatch { layer: i + 1, expected: pair[1].inputs(), got: pair[0].outputs() });
            }
        }
        Ok(Network { layers })
    }

    pub fn layers(&self) -> &[Dense] {
        &self.layers
    }

    pub fn into_layers(self) -> Vec<Dense> {
        self.layers
    }

    pub fn input_len(&self) -> usize {
        self.layers.first().map_or(0, Dense::inputs)
    }

    pub fn output_len(&self) -> usize {
        self.layers.last().map_or(0, Dense::outputs)
    }

    pub fn parameter_count(&self) -> usize {
        self.layers.iter().map(|l| l.weights().len() + l.bias().len()).sum()
    }

    /// Freezes (or thaws) the first `count` layers: training leaves them unchanged.
    pub fn freeze_first(&mut self, count: usize, frozen: bool) {
        for layer in self.layers.iter_mut().take(count) {
            layer.set_frozen(frozen);
        }
    }

    pub(crate) fn layers_mut(&mut self) -> &mut [Dense] {
        &mut self.layers
    }

    /// The first `count` layers as a network of their own (e.g. input → hidden).
    pub fn prefix(&self, count: usize) -> Result<Network, NetError> {
        Network::from_layers(self.layers.iter().take(count).cloned().collect())
    }

    /// `self` followed by `next`.
    pub fn then(&self, next: &Network) -> Result<Network, NetError> {
        Network::from_layers(self.layers.iter().chain(next.layers.iter()).cloned().collect())
    }

    pub fn forward(&self, x: ArrayView1<f32>) -> Array1<f32> {
        let mut layers = self.layers.iter();
        let Some(first) = layers.next() else { return x.to_owned() };
        layers.fold(first.forward(x), |a, layer| layer.forward(a.view()))
    }

    /// One sample as a plain vector: the serving hot path.
    pub fn forward_vec(&self, x: &[f32]) -> Vec<f32> {
        let mut layers = self.layers.iter();
        let Some(first) = layers.next() else { return x.to_vec() };
        layers.fold(first.forward_vec(x), |a, layer| layer.forward_vec(&a))
    }

    /// Two samples at once: the same values as two [`Network::forward_vec`] calls, with each
    /// weight loaded once for both where a layer allows (see [`Dense::forward_two`]).
    pub fn forward_two(&self, a: &[f32], b: &[f32]) -> (Vec<f32>, Vec<f32>) {
        let mut layers = self.layers.iter();
        let Some(first) = layers.next() else { return (a.to_vec(), b.to_vec()) };
        layers.fold(first.forward_two(a, b), |(a, b), layer| layer.forward_two(&a, &b))
    }

    pub fn forward_batch(&self, x: ArrayView2<f32>) -> Array2<f32> {
        let mut a = x.to_owned();
        for layer in &self.layers {
            a = layer.forward_batch(a.view());
        }
        a
    }

    /// Loss and parameter gradients for one batch, by back-propagation. Frozen layers get no
    /// gradient (`None`), and back-propagation stops below the lowest layer that trains.
    pub fn gradients(&self, x: ArrayView2<f32>, targets: ArrayView2<f32>, loss: Loss) -> (f32, Vec<Option<LayerGradient>>) {
        let mut activations = Vec::with_capacity(self.layers.len() + 1);
        activations.push(x.to_owned());
        for layer in &self.layers {
            let next = layer.forward_batch(activations[activations.len() - 1].view());
            activations.push(next);
        }
        let Some(output) = activations.last() else { return (0.0, Vec::new()) };
        let value = loss.value(output.view(), targets);

        let lowest_trainable = self.layers.iter().position(|l| !l.is_frozen()).unwrap_or(self.layers.len());
        let mut grads: Vec<Option<LayerGradient>> = vec![None; self.layers.len()];
        let mut delta = loss.output_gradient(output.view(), targets);
        let last = self.layers.len() - 1;
        for (i, layer) in self.layers.iter().enumerate().rev() {
            if i < lowest_trainable {
                break;
            }
            // ∂loss/∂z: softmax cross-entropy's gradient is already with respect to the logits.
            let skip_derivative = i == last && loss == Loss::SoftmaxCrossEntropy;
            if !skip_derivative && layer.activation() != Activation::Linear {
                let act = layer.activation();
                delta.zip_mut_with(&activations[i + 1], |d, &y| *d *= act.derivative_from_output(y));
            }
            if !layer.is_frozen() {
                grads[i] = Some(LayerGradient { weights: delta.t().dot(&activations[i]), bias: delta.sum_axis(Axis(0)) });
            }
            if i > lowest_trainable {
                delta = delta.dot(layer.weights());
            }
        }
        (value, grads)
    }
}
