use ndarray::{Array1, Array2, ArrayView1, ArrayView2, Axis};
use rand::Rng;

use super::{Activation, NetError};

/// A fully connected layer: `y = f(W x + b)`, with `W` stored outputs × inputs so that one
/// sample's forward pass is a row-major matrix-vector product.
#[derive(Clone, Debug, PartialEq)]
pub struct Dense {
    weights: Array2<f32>,
    bias: Array1<f32>,
    activation: Activation,
    frozen: bool,
}

impl Dense {
    /// Glorot-uniform initial weights (scaled ×4 for logistic units), zero bias.
    pub fn random(inputs: usize, outputs: usize, activation: Activation, rng: &mut impl Rng) -> Self {
        let mut limit = (6.0 / (inputs + outputs) as f32).sqrt();
        if activation == Activation::Logistic {
            limit *= 4.0;
        }
        let weights = Array2::from_shape_fn((outputs, inputs), |_| rng.random_range(-limit..=limit));
        Dense { weights, bias: Array1::zeros(outputs), activation, frozen: false }
    }

    pub fn from_parts(weights: Array2<f32>, bias: Array1<f32>, activation: Activation) -> Result<Self, NetError> {
        if weights.nrows() != bias.len() {
            return Err(NetError::BiasMismatch { rows: weights.nrows(), cols: weights.ncols(), bias: bias.len() });
        }
        Ok(Dense { weights, bias, activation, frozen: false })
    }

    pub fn inputs(&self) -> usize {
        self.weights.ncols()
    }

    pub fn outputs(&self) -> usize {
        self.weights.nrows()
    }

    pub fn weights(&self) -> &Array2<f32> {
        &self.weights
    }

    pub fn bias(&self) -> &Array1<f32> {
        &self.bias
    }

    pub fn activation(&self) -> Activation {
        self.activation
    }

    /// A frozen layer keeps its weights during training; gradients still flow through it.
    pub fn is_frozen(&self) -> bool {
        self.frozen
    }

    pub fn set_frozen(&mut self, frozen: bool) {
        self.frozen = frozen;
    }

    pub(crate) fn params_mut(&mut self) -> (&mut Array2<f32>, &mut Array1<f32>) {
        (&mut self.weights, &mut self.bias)
    }

    /// One sample.
    pub fn forward(&self, x: ArrayView1<f32>) -> Array1<f32> {
        let mut y = self.weights.dot(&x);
        y += &self.bias;
        if let Some(values) = y.as_slice_mut() {
            self.activation.apply_slice(values);
        }
        y
    }

    /// A batch, one sample per row.
    pub fn forward_batch(&self, x: ArrayView2<f32>) -> Array2<f32> {
        let mut y = x.dot(&self.weights.t());
        y += &self.bias.view().insert_axis(Axis(0));
        let activation = self.activation;
        if activation != Activation::Linear {
            y.mapv_inplace(|z| activation.apply(z));
        }
        y
    }
}
