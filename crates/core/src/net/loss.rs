use ndarray::{Array2, ArrayView2, Axis};

/// Training objectives. Both are averaged over the samples of a batch.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Loss {
    /// Mean over samples and outputs of `(y − t)²`.
    MeanSquared,
    /// Cross-entropy of the softmax of the (linear) outputs against target probabilities.
    SoftmaxCrossEntropy,
}

impl Loss {
    pub fn value(self, outputs: ArrayView2<f32>, targets: ArrayView2<f32>) -> f32 {
        let n = outputs.nrows().max(1) as f64;
        match self {
            Loss::MeanSquared => {
                let total: f64 = outputs.iter().zip(targets.iter()).map(|(y, t)| f64::from(y - t).powi(2)).sum();
                (total / (n * outputs.ncols().max(1) as f64)) as f32
            }
            Loss::SoftmaxCrossEntropy => {
                let mut total = 0.0f64;
                for (row, target) in outputs.outer_iter().zip(targets.outer_iter()) {
                    let max = row.iter().copied().fold(f32::NEG_INFINITY, f32::max);
                    let log_sum = row.iter().map(|z| f64::from(z - max).exp()).sum::<f64>().ln() + f64::from(max);
                    total += row.iter().zip(target.iter()).map(|(z, t)| f64::from(*t) * (log_sum - f64::from(*z))).sum::<f64>();
                }
                (total / n) as f32
            }
        }
    }

    /// `∂loss/∂output` for each output (before the output layer's activation derivative).
    /// For softmax cross-entropy this is already the gradient with respect to the logits.
    pub fn output_gradient(self, outputs: ArrayView2<f32>, targets: ArrayView2<f32>) -> Array2<f32> {
        let n = outputs.nrows().max(1) as f32;
        match self {
            Loss::MeanSquared => {
                let scale = 2.0 / (n * outputs.ncols().max(1) as f32);
                (&outputs - &targets) * scale
            }
            Loss::SoftmaxCrossEntropy => {
                let mut probs = softmax_rows(outputs);
                probs -= &targets;
                probs / n
            }
        }
    }
}

/// Row-wise softmax, numerically stable.
pub fn softmax_rows(logits: ArrayView2<f32>) -> Array2<f32> {
    let mut out = logits.to_owned();
    for mut row in out.axis_iter_mut(Axis(0)) {
        if let Some(values) = row.as_slice_mut() {
            softmax_in_place(values);
        }
    }
    out
}

/// Softmax of one vector, in place.
pub fn softmax_in_place(values: &mut [f32]) {
    let max = values.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let mut sum = 0.0;
    for v in values.iter_mut() {
        *v = (*v - max).exp();
        sum += *v;
    }
    if sum > 0.0 {
        for v in values.iter_mut() {
            *v /= sum;
        }
    }
}
