use ndarray::{Array1, Array2, ArrayView1, ArrayView2, Axis, ShapeBuilder};
use rand::Rng;

use super::{Activation, NetError};

/// A fully connected layer: `y = f(W x + b)`, `W` being outputs × inputs.
///
/// The memory order of `W` is chosen for one sample's forward pass: row-major when the layer
/// narrows (each output is a contiguous dot product), column-major when it widens (the output
/// is a sum of contiguous columns scaled by each input), so both vectorise.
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
        Dense { weights: in_forward_order(weights), bias: Array1::zeros(outputs), activation, frozen: false }
    }

    pub fn from_parts(weights: Array2<f32>, bias: Array1<f32>, activation: Activation) -> Result<Self, NetError> {
        if weights.nrows() != bias.len() {
            return Err(NetError::BiasMismatch { rows: weights.nrows(), cols: weights.ncols(), bias: bias.len() });
        }
        Ok(Dense { weights: in_forward_order(weights), bias, activation, frozen: false })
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
        let mut y = vec![0.0; self.outputs()];
        match x.as_slice() {
            Some(xs) => self.forward_into(xs, &mut y),
            None => self.forward_into(&x.to_vec(), &mut y),
        }
        Array1::from(y)
    }

    /// One sample into a caller's buffer, without allocating: the serving hot path.
    /// `x` must have `inputs()` values and `out` `outputs()`.
    pub fn forward_into(&self, x: &[f32], out: &mut [f32]) {
        debug_assert_eq!(x.len(), self.inputs());
        debug_assert_eq!(out.len(), self.outputs());
        out.copy_from_slice(self.bias.as_slice().unwrap_or(&[]));
        let rows = self.outputs();
        let Some(w) = self.weights.as_slice_memory_order() else {
            // Only reached for weights in neither standard order (not built by this module).
            for (o, row) in out.iter_mut().zip(self.weights.outer_iter()) {
                *o += row.iter().zip(x).map(|(w, x)| w * x).sum::<f32>();
            }
            self.activation.apply_slice(out);
            return;
        };
        if self.weights.is_standard_layout() {
            for (o, row) in out.iter_mut().zip(w.chunks_exact(x.len().max(1))) {
                *o += dot(row, x);
            }
        } else {
            for (&xk, column) in x.iter().zip(w.chunks_exact(rows.max(1))) {
                for (o, &c) in out.iter_mut().zip(column) {
                    *o += xk * c;
                }
            }
        }
        self.activation.apply_slice(out);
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

/// Row-major for narrowing layers, column-major for widening ones (see [`Dense`]).
fn in_forward_order(weights: Array2<f32>) -> Array2<f32> {
    let widening = weights.nrows() > weights.ncols();
    let in_order = if widening { weights.t().is_standard_layout() } else { weights.is_standard_layout() };
    if in_order {
        return weights;
    }
    let mut out = Array2::zeros(weights.raw_dim().set_f(widening));
    out.assign(&weights);
    out
}

/// A dot product with sixteen independent accumulators, summed in a fixed order: a single
/// running sum is a dependency chain the compiler may not reorder, so it would not vectorise.
#[inline]
pub(crate) fn dot(a: &[f32], b: &[f32]) -> f32 {
    const LANES: usize = 16;
    let mut acc = [0.0f32; LANES];
    let (ca, cb) = (a.chunks_exact(LANES), b.chunks_exact(LANES));
    let (ra, rb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        for i in 0..LANES {
            acc[i] += x[i] * y[i];
        }
    }
    let tail: f32 = ra.iter().zip(rb).map(|(x, y)| x * y).sum();
    acc.iter().sum::<f32>() + tail
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn single_sample_forward_matches_the_batch_path_in_both_memory_orders() {
        let mut rng = crate::net::rng_from_seed(4);
        for (inputs, outputs) in [(37, 5), (5, 37), (16, 16), (1, 3), (960, 8), (8, 960)] {
            let layer = Dense::random(inputs, outputs, Activation::Tanh, &mut rng);
            assert_eq!(layer.weights().t().is_standard_layout(), outputs > inputs);
            let x: Vec<f32> = (0..inputs).map(|i| (i as f32 * 0.37).sin()).collect();
            let single = layer.forward(ArrayView1::from(&x[..]));
            let batch = layer.forward_batch(ArrayView1::from(&x[..]).insert_axis(Axis(0)));
            for (a, b) in single.iter().zip(batch.row(0)) {
                assert!((a - b).abs() < 1e-5, "{inputs}->{outputs}: {a} vs {b}");
            }
        }
    }
}
