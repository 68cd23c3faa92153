//! What the expectation is compared with: classifiers that see the trace alone (a perceptron and
//! a hidden-layer net: no machine state), the same detector against the last fault-free trace
//! (see `train::identity`), 1-NN Euclidean on labelled files, and PCA's T² and SPE.

use nalgebra::DMatrix;
use ndarray::{Array1, ArrayView1, ArrayView2};

use super::operating_point;
use super::train::{fit_classifier, Budget, Jittered, Standardizer};
use crate::net::{softmax_in_place, Network};
use crate::tasks::TaskError;

/// A classifier on the trace alone: `hidden` `None` is the paper's simple perceptron.
pub struct TraceClassifier {
    net: Network,
}

impl TraceClassifier {
    pub fn fit(
        rows: ArrayView2<f32>,
        labels: &[Option<usize>],
        fault_types: usize,
        hidden: Option<usize>,
        budget: &Budget,
    ) -> Result<Self, TaskError> {
        let (rows, labels) = Jittered::new(rows, budget.jittered_copies, budget.seed).with_copies(rows, labels);
        let classes: Vec<usize> = labels.iter().map(|l| l.map_or(0, |k| k + 1)).collect();
        let scale = Standardizer::fit(rows.view());
        Ok(TraceClassifier { net: fit_classifier(rows.view(), &scale, &classes, fault_types + 1, hidden, budget, 3)? })
    }

    /// Flags a share `rate` of the normal validation rows (see `operating_point`).
    pub fn set_operating_point(&mut self, rows: ArrayView2<f32>, labels: &[Option<usize>], rate: f32) -> Result<(), TaskError> {
        self.net = operating_point::set_for_rows(&self.net, rows, labels, rate)?;
        Ok(())
    }

    /// Per row, the fault type it is judged to have (`None` = normal).
    pub fn judge(&self, rows: ArrayView2<f32>) -> Vec<Option<usize>> {
        self.net
            .forward_batch(rows)
            .outer_iter()
            .map(|logits| {
                let mut p = logits.to_vec();
                softmax_in_place(&mut p);
                let class = p.iter().enumerate().max_by(|a, b| a.1.total_cmp(b.1)).map_or(0, |(i, _)| i);
                class.checked_sub(1)
            })
            .collect()
    }
}

/// 1-NN, Euclidean: each row takes the label of the nearest training row.
pub fn nearest_neighbour(train: ArrayView2<f32>, labels: &[Option<usize>], test: ArrayView2<f32>) -> Vec<Option<usize>> {
    test.outer_iter()
        .map(|x| {
            let nearest = train
                .outer_iter()
                .map(|t| t.iter().zip(x.iter()).map(|(a, b)| (a - b).powi(2)).sum::<f32>())
                .enumerate()
                .min_by(|a, b| a.1.total_cmp(&b.1))
                .map_or(0, |(i, _)| i);
            labels.get(nearest).copied().flatten()
        })
        .collect()
}

/// PCA of standardised normal data, keeping the leading components that explain
/// [`PCA_VARIANCE`] of the variance.
pub struct Pca {
    scale: Standardizer,
    /// Components × inputs.
    components: DMatrix<f64>,
    /// Variance along each kept component.
    variances: Vec<f64>,
}

pub const PCA_VARIANCE: f64 = 0.9;

impl Pca {
    pub fn fit(rows: ArrayView2<f32>) -> Result<Self, TaskError> {
        let scale = Standardizer::fit(rows);
        let z = scale.apply(rows);
        let (n, m) = z.dim();
        if n < 2 {
            return Err(TaskError::TooFew { what: "rows for PCA".into(), need: 2, got: n });
        }
        let matrix = DMatrix::from_fn(n, m, |i, j| f64::from(z[[i, j]]));
        let svd = matrix.svd(false, true);
        let v_t = svd.v_t.ok_or(TaskError::Degenerate("SVD did not converge"))?;
        let variances: Vec<f64> = svd.singular_values.iter().map(|s| s * s / (n - 1) as f64).collect();
        let mut order: Vec<usize> = (0..variances.len()).collect();
        order.sort_by(|&a, &b| variances[b].total_cmp(&variances[a]));
        let total: f64 = variances.iter().sum();
        let mut kept = Vec::new();
        let mut explained = 0.0;
        for &i in &order {
            if explained >= PCA_VARIANCE * total || variances[i] <= 1e-12 {
                break;
            }
            explained += variances[i];
            kept.push(i);
        }
        let components = DMatrix::from_fn(kept.len(), m, |r, c| v_t[(kept[r], c)]);
        Ok(Pca { scale, variances: kept.iter().map(|&i| variances[i]).collect(), components })
    }

    pub fn component_count(&self) -> usize {
        self.variances.len()
    }

    /// Hotelling's T² (in the kept components) and the squared prediction error (off them).
    pub fn statistics(&self, x: ArrayView1<f32>) -> (f32, f32) {
        let z: Array1<f32> = (&x - &self.scale.mean) / &self.scale.spread;
        let zv = nalgebra::DVector::from_iterator(z.len(), z.iter().map(|&v| f64::from(v)));
        let scores = &self.components * &zv;
        let t2: f64 = scores.iter().zip(&self.variances).map(|(s, v)| s * s / v).sum();
        let reconstruction = self.components.transpose() * &scores;
        let spe = (&zv - reconstruction).norm_squared();
        (t2 as f32, spe as f32)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pca_keeps_the_plane_and_flags_what_leaves_it() {
        // Points on the plane z = x + y, with a little noise off it.
        let rows = ndarray::Array2::from_shape_fn((200, 3), |(i, j)| {
            let (x, y) = ((i as f32 * 0.37).sin(), (i as f32 * 0.11).cos());
            [x, y, x + y + 0.01 * (i as f32 * 7.3).sin()][j]
        });
        let pca = Pca::fit(rows.view()).expect("pca");
        assert_eq!(pca.component_count(), 2);
        let (_, on_plane) = pca.statistics(ndarray::array![0.5f32, 0.2, 0.7].view());
        let (_, off_plane) = pca.statistics(ndarray::array![0.5f32, 0.2, -0.7].view());
        assert!(off_plane > 100.0 * on_plane, "SPE on {on_plane}, off {off_plane}");
    }

    #[test]
    fn nearest_neighbour_takes_the_closest_label() {
        let train = ndarray::array![[0.0f32, 0.0], [10.0, 10.0]];
        let got = nearest_neighbour(train.view(), &[None, Some(0)], ndarray::array![[9.0f32, 8.0], [1.0, -1.0]].view());
        assert_eq!(got, vec![Some(0), None]);
    }
}
