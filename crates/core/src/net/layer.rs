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
        Array1::from(match x.as_slice() {
            Some(xs) => self.forward_vec(xs),
            None => self.forward_vec(&x.to_vec()),
        })
    }

    /// One sample, as a new vector: the serving hot path (no zero-fill, no copies).
    pub fn forward_vec(&self, x: &[f32]) -> Vec<f32> {
        let mut out = self.bias.to_vec();
        self.accumulate(x, &mut out);
        self.activation.apply_slice(&mut out);
        out
    }

    /// [`Dense::forward_vec`] of two inputs, the same values. A widening layer (stored column by
    /// column, e.g. an expectation head) reads each column once for both.
    pub fn forward_two(&self, a: &[f32], b: &[f32]) -> (Vec<f32>, Vec<f32>) {
        match self.weights.as_slice_memory_order() {
            Some(w) if !self.weights.is_standard_layout() && a.len() == b.len() => {
                debug_assert_eq!(a.len(), self.inputs());
                let (mut oa, mut ob) = (self.bias.to_vec(), self.bias.to_vec());
                add_scaled_columns_two(w, self.outputs().max(1), [a, b], [&mut oa, &mut ob]);
                self.activation.apply_slice(&mut oa);
                self.activation.apply_slice(&mut ob);
                (oa, ob)
            }
            _ => (self.forward_vec(a), self.forward_vec(b)),
        }
    }

    /// `b + W x` (no activation): a layer's pre-activation for `x`, e.g. for a fixed background
    /// that [`Dense::forward_window`] then starts from.
    pub fn pre_activation(&self, x: &[f32]) -> Vec<f32> {
        let mut out = self.bias.to_vec();
        self.accumulate(x, &mut out);
        out
    }

    /// `f(start + W x)` for an input `x` that is zero outside `window`; `values` holds `x` inside
    /// it, row by row. Only the window's weights are read, so a small window of a large input
    /// costs a fraction of [`Dense::forward_vec`] (the same value up to float rounding: the sum
    /// runs in another order). With `start` = `pre_activation(background)` and `values` =
    /// `x − background` this is the layer on an input that is the background outside the window.
    /// `None` when the window or `values` do not fit the layer.
    pub fn forward_window(&self, mut start: Vec<f32>, window: &Window, values: &[f32]) -> Option<Vec<f32>> {
        let (rows, cols) = (window.rows.clone(), window.cols.clone());
        let fits = cols.end <= window.width
            && rows.end.checked_mul(window.width).is_some_and(|n| n <= self.inputs())
            && values.len() == window.len()
            && start.len() == self.outputs();
        if !fits {
            return None;
        }
        if !cols.is_empty() {
            match self.weights.as_slice_memory_order() {
                Some(w) if self.weights.is_standard_layout() => add_window_dots(w, self.inputs(), window, values, &mut start),
                Some(w) => {
                    let n = self.outputs().max(1);
                    for (row, xs) in rows.zip(values.chunks_exact(cols.len())) {
                        let first = row * window.width + cols.start;
                        add_scaled_columns(&w[first * n..(first + cols.len()) * n], n, xs, &mut start);
                    }
                }
                None => {
                    for (o, weights) in start.iter_mut().zip(self.weights.outer_iter()) {
                        for (row, xs) in rows.clone().zip(values.chunks_exact(cols.len())) {
                            let first = row * window.width + cols.start;
                            *o += xs.iter().zip(weights.iter().skip(first)).map(|(x, w)| w * x).sum::<f32>();
                        }
                    }
                }
            }
        }
        self.activation.apply_slice(&mut start);
        Some(start)
    }

    /// `out += W x`. `x` must have `inputs()` values and `out` `outputs()`.
    fn accumulate(&self, x: &[f32], out: &mut [f32]) {
        debug_assert_eq!(x.len(), self.inputs());
        debug_assert_eq!(out.len(), self.outputs());
        match self.weights.as_slice_memory_order() {
            Some(w) if self.weights.is_standard_layout() => add_row_dots(w, x, out),
            Some(w) => add_scaled_columns(w, self.outputs().max(1), x, out),
            // Weights in neither standard order (never built by this module).
            None => {
                for (o, row) in out.iter_mut().zip(self.weights.outer_iter()) {
                    *o += row.iter().zip(x).map(|(w, x)| w * x).sum::<f32>();
                }
            }
        }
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

/// A rectangle of inputs laid out row by row, `width` to a row (e.g. an image's pixels).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Window {
    pub width: usize,
    pub rows: std::ops::Range<usize>,
    pub cols: std::ops::Range<usize>,
}

impl Window {
    pub fn len(&self) -> usize {
        self.rows.len() * self.cols.len()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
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

const LANES: usize = 16;

/// `out[r] += row_r · x` for rows stored one after another. Four rows per pass share each load
/// of `x`. Every row is summed exactly as [`dot`] sums it (sixteen accumulators, the tail, the lanes),
/// so results do not depend on the blocking.
#[multiversion::multiversion(targets("x86_64+avx512f", "x86_64+avx2", "x86_64+sse4.1"))]
fn add_row_dots(rows: &[f32], x: &[f32], out: &mut [f32]) {
    let n = x.len().max(1);
    let last = rest_lanes(x.len());
    let mut blocks = rows.chunks_exact(4 * n).zip(out.chunks_exact_mut(4));
    for (block, o) in &mut blocks {
        let (r0, rest) = block.split_at(n);
        let (r1, rest) = rest.split_at(n);
        let (r2, r3) = rest.split_at(n);
        let mut acc = [[0.0f32; LANES]; 4];
        let rows4 = r0.chunks_exact(LANES).zip(r1.chunks_exact(LANES)).zip(r2.chunks_exact(LANES)).zip(r3.chunks_exact(LANES));
        for (xc, (((a, b), c), d)) in x.chunks_exact(LANES).zip(rows4) {
            for i in 0..LANES {
                acc[0][i] += a[i] * xc[i];
                acc[1][i] += b[i] * xc[i];
                acc[2][i] += c[i] * xc[i];
                acc[3][i] += d[i] * xc[i];
            }
        }
        // Written out row by row, not looped over, so the accumulators stay in registers.
        let [a0, a1, a2, a3] = &mut acc;
        add_rest(a0, r0, x, &last);
        add_rest(a1, r1, x, &last);
        add_rest(a2, r2, x, &last);
        add_rest(a3, r3, x, &last);
        o[0] += lane_sum(a0);
        o[1] += lane_sum(a1);
        o[2] += lane_sum(a2);
        o[3] += lane_sum(a3);
    }
    let done_rows = out.len() / 4 * 4;
    for (o, row) in out[done_rows..].iter_mut().zip(rows[done_rows * n..].chunks_exact(n)) {
        *o += dot(row, x);
    }
}

/// `out[o] += Σ row_o[window] · values` for weight rows of `n` values stored one after another.
/// The window is a set of runs of consecutive inputs (one per window row, or a single run when
/// the window is as wide as its grid). Each run is widened to whole chunks of sixteen, the added
/// inputs given 0 (their weights must be finite, as they are for the whole-input forward to be),
/// so there is no masked tail per run; four rows per pass share each load of the
/// values, as in [`add_row_dots`], and each row's sixteen accumulators are summed once at the end.
#[multiversion::multiversion(targets("x86_64+avx512f", "x86_64+avx2", "x86_64+sse4.1"))]
fn add_window_dots(weights: &[f32], n: usize, window: &Window, values: &[f32], out: &mut [f32]) {
    let (run, first, runs) = if window.cols.len() == window.width {
        (values.len(), window.rows.start * window.width, 1)
    } else {
        (window.cols.len(), window.rows.start * window.width + window.cols.start, window.rows.len())
    };
    if run == 0 || n == 0 {
        return;
    }
    let padded = run.next_multiple_of(LANES);
    if padded > n {
        // A layer narrower than one widened run: product by product.
        for (o, row) in out.iter_mut().zip(weights.chunks_exact(n)) {
            for (k, xs) in values.chunks_exact(run).enumerate() {
                let start = first + k * window.width;
                *o += row[start..start + run].iter().zip(xs).map(|(w, x)| w * x).sum::<f32>();
            }
        }
        return;
    }
    // Each widened run starts early enough to end inside the row.
    let mut xs = vec![0.0f32; runs * padded];
    let mut starts = Vec::with_capacity(runs);
    for (k, (chunk, vs)) in xs.chunks_exact_mut(padded).zip(values.chunks_exact(run)).enumerate() {
        let start = first + k * window.width;
        let widened = start.min(n - padded);
        chunk[start - widened..start - widened + run].copy_from_slice(vs);
        starts.push(widened);
    }
    let mut blocks = weights.chunks_exact(4 * n).zip(out.chunks_exact_mut(4));
    for (block, o) in &mut blocks {
        let (r0, rest) = block.split_at(n);
        let (r1, rest) = rest.split_at(n);
        let (r2, r3) = rest.split_at(n);
        // Four separate accumulators (not one array): held in registers across the runs.
        let (mut a0, mut a1, mut a2, mut a3) = ([0.0f32; LANES], [0.0f32; LANES], [0.0f32; LANES], [0.0f32; LANES]);
        for (&start, xs) in starts.iter().zip(xs.chunks_exact(padded)) {
            for (j, xc) in xs.chunks_exact(LANES).enumerate() {
                let at = start + j * LANES;
                let (a, b, c, d) = (&r0[at..at + LANES], &r1[at..at + LANES], &r2[at..at + LANES], &r3[at..at + LANES]);
                for i in 0..LANES {
                    a0[i] += a[i] * xc[i];
                    a1[i] += b[i] * xc[i];
                    a2[i] += c[i] * xc[i];
                    a3[i] += d[i] * xc[i];
                }
            }
        }
        o[0] += lane_sum(&a0);
        o[1] += lane_sum(&a1);
        o[2] += lane_sum(&a2);
        o[3] += lane_sum(&a3);
    }
    let done_rows = out.len() / 4 * 4;
    for (o, row) in out[done_rows..].iter_mut().zip(weights[done_rows * n..].chunks_exact(n)) {
        let mut acc = [0.0f32; LANES];
        for (&start, xs) in starts.iter().zip(xs.chunks_exact(padded)) {
            for (a, b) in row[start..start + padded].chunks_exact(LANES).zip(xs.chunks_exact(LANES)) {
                for i in 0..LANES {
                    acc[i] += a[i] * b[i];
                }
            }
        }
        *o += lane_sum(&acc);
    }
}

/// A dot product with sixteen independent accumulators, summed in a fixed order: a single
/// running sum is a dependency chain the compiler may not reorder, so it would not vectorise.
/// Compiled for AVX-512, AVX2 and SSE4.1 and chosen at run time; every version does the same operations in the
/// same order, so results are bit-identical across CPUs.
#[multiversion::multiversion(targets("x86_64+avx512f", "x86_64+avx2", "x86_64+sse4.1"))]
pub(crate) fn dot(a: &[f32], b: &[f32]) -> f32 {
    let mut acc = [0.0f32; LANES];
    for (x, y) in a.chunks_exact(LANES).zip(b.chunks_exact(LANES)) {
        for i in 0..LANES {
            acc[i] += x[i] * y[i];
        }
    }
    add_rest(&mut acc, a, b, &rest_lanes(a.len()));
    lane_sum(&acc)
}

/// Which lanes of a row's last sixteen values hold the products that the whole chunks left
/// out: the last `len % 16` lanes (none when the chunks cover the row).
#[inline(always)]
fn rest_lanes(len: usize) -> [bool; LANES] {
    let rest = len % LANES;
    std::array::from_fn(|i| rest > 0 && i >= LANES - rest)
}

/// Adds the products the whole chunks left out into the accumulators: one vector pass over the
/// row's last sixteen values with the lanes counted already masked off, instead of a scalar
/// tail (a chain of dependent additions).
#[inline(always)]
fn add_rest(acc: &mut [f32; LANES], a: &[f32], b: &[f32], rest: &[bool; LANES]) {
    let n = a.len().min(b.len());
    if n % LANES == 0 {
        return;
    }
    if n < LANES {
        // No whole chunk to overlap: the products go one per lane.
        for ((acc, a), b) in acc.iter_mut().zip(a).zip(b) {
            *acc += a * b;
        }
        return;
    }
    let (a, b) = (&a[n - LANES..n], &b[n - LANES..n]);
    for i in 0..LANES {
        let product = a[i] * b[i];
        acc[i] += if rest[i] { product } else { 0.0 };
    }
}

/// The sixteen accumulators summed pairwise (8 + 8, 4 + 4, 2 + 2, 1 + 1): four dependent
/// additions instead of fifteen, in the same order on every CPU.
#[inline(always)]
fn lane_sum(acc: &[f32; LANES]) -> f32 {
    let mut half = [0.0f32; LANES / 2];
    for i in 0..LANES / 2 {
        half[i] = acc[i] + acc[i + LANES / 2];
    }
    let mut quarter = [0.0f32; LANES / 4];
    for i in 0..LANES / 4 {
        quarter[i] = half[i] + half[i + LANES / 4];
    }
    (quarter[0] + quarter[2]) + (quarter[1] + quarter[3])
}

/// A sum with sixteen independent accumulators, summed in a fixed order (as [`dot`] does): one
/// running sum over a 960-value difference map was a fifth of a lane step, waiting on each
/// addition in turn.
#[multiversion::multiversion(targets("x86_64+avx512f", "x86_64+avx2", "x86_64+sse4.1"))]
pub(crate) fn sum(values: &[f32]) -> f32 {
    let mut acc = [0.0f32; LANES];
    let chunks = values.chunks_exact(LANES);
    let rest = chunks.remainder();
    for chunk in chunks {
        for i in 0..LANES {
            acc[i] += chunk[i];
        }
    }
    for (acc, v) in acc.iter_mut().zip(rest) {
        *acc += v;
    }
    lane_sum(&acc)
}

/// [`add_scaled_columns`] for two inputs and outputs in one pass over the columns, each output
/// summed in the same order as there, so the values are the same.
#[multiversion::multiversion(targets("x86_64+avx512f", "x86_64+avx2", "x86_64+sse4.1"))]
fn add_scaled_columns_two(columns: &[f32], rows: usize, x: [&[f32]; 2], out: [&mut [f32]; 2]) {
    let [xa, xb] = x;
    let [oa, ob] = out;
    let mut blocks = columns.chunks_exact(4 * rows).zip(xa.chunks_exact(4).zip(xb.chunks_exact(4)));
    for (block, (ka, kb)) in &mut blocks {
        let (c0, rest) = block.split_at(rows);
        let (c1, rest) = rest.split_at(rows);
        let (c2, c3) = rest.split_at(rows);
        for (((((p, q), a), b), c), d) in oa.iter_mut().zip(ob.iter_mut()).zip(c0).zip(c1).zip(c2).zip(c3) {
            *p += ka[0] * a + ka[1] * b + ka[2] * c + ka[3] * d;
            *q += kb[0] * a + kb[1] * b + kb[2] * c + kb[3] * d;
        }
    }
    let done = xa.len() / 4 * 4;
    for ((column, &ka), &kb) in columns[done * rows..].chunks_exact(rows).zip(&xa[done..]).zip(&xb[done..]) {
        for ((p, q), &c) in oa.iter_mut().zip(ob.iter_mut()).zip(column) {
            *p += ka * c;
            *q += kb * c;
        }
    }
}

/// `out += Σ_k x[k] · column_k`, the columns stored one after another (`rows` values each).
/// Four columns per pass, so `out` is loaded and stored a quarter as often.
#[multiversion::multiversion(targets("x86_64+avx512f", "x86_64+avx2", "x86_64+sse4.1"))]
fn add_scaled_columns(columns: &[f32], rows: usize, x: &[f32], out: &mut [f32]) {
    let mut blocks = columns.chunks_exact(4 * rows).zip(x.chunks_exact(4));
    for (block, xs) in &mut blocks {
        let (c0, rest) = block.split_at(rows);
        let (c1, rest) = rest.split_at(rows);
        let (c2, c3) = rest.split_at(rows);
        for ((((o, a), b), c), d) in out.iter_mut().zip(c0).zip(c1).zip(c2).zip(c3) {
            *o += xs[0] * a + xs[1] * b + xs[2] * c + xs[3] * d;
        }
    }
    let done = x.len() / 4 * 4;
    for (column, &xk) in columns[done * rows..].chunks_exact(rows).zip(&x[done..]) {
        for (o, &c) in out.iter_mut().zip(column) {
            *o += xk * c;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn two_samples_at_once_give_exactly_two_single_forwards_in_both_memory_orders() {
        let mut rng = crate::net::rng_from_seed(5);
        // 13 inputs: three blocks of four columns and a tail of one.
        for (inputs, outputs) in [(13, 40), (40, 13)] {
            let layer = Dense::random(inputs, outputs, Activation::Tanh, &mut rng);
            let a: Vec<f32> = (0..inputs).map(|i| (i as f32 * 0.37).sin()).collect();
            let b: Vec<f32> = (0..inputs).map(|i| (i as f32 * 0.11).cos()).collect();
            let (fa, fb) = layer.forward_two(&a, &b);
            assert_eq!(fa, layer.forward_vec(&a));
            assert_eq!(fb, layer.forward_vec(&b));
            assert_ne!(fa, fb);
        }
    }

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

    #[test]
    fn a_window_over_a_background_gives_the_full_forward_in_both_memory_orders() {
        let mut rng = crate::net::rng_from_seed(9);
        // (grid rows, width, outputs): narrowing (row-major) and widening (column-major) layers;
        // windows narrower than, as wide as and wider than the 16 lanes; a layer narrower than a
        // widened run (2 × 10).
        for (grid_rows, width, outputs) in [(48, 48, 24), (6, 7, 60), (20, 40, 5), (2, 10, 3)] {
            let inputs = grid_rows * width;
            let layer = Dense::random(inputs, outputs, Activation::Tanh, &mut rng);
            let background: Vec<f32> = (0..inputs).map(|i| (i as f32 * 0.13).cos() * 0.3).collect();
            let frame: Vec<f32> = (0..inputs).map(|i| (i as f32 * 0.71).sin()).collect();
            let start = layer.pre_activation(&background);
            for window in [
                Window { width, rows: 0..grid_rows, cols: 0..width },
                Window { width, rows: 1..grid_rows.min(20), cols: 2..width.min(21) },
                Window { width, rows: grid_rows - 1..grid_rows, cols: width - 3..width },
                Window { width, rows: 2..2, cols: 0..width },
            ] {
                let inside = |i: usize| window.rows.contains(&(i / width)) && window.cols.contains(&(i % width));
                let full: Vec<f32> = (0..inputs).map(|i| if inside(i) { frame[i] } else { background[i] }).collect();
                let values: Vec<f32> = (0..inputs).filter(|&i| inside(i)).map(|i| frame[i] - background[i]).collect();
                let fast = layer.forward_window(start.clone(), &window, &values).expect("fits");
                for (a, b) in fast.iter().zip(layer.forward_vec(&full)) {
                    assert!((a - b).abs() < 1e-5, "{inputs}->{outputs} {window:?}: {a} vs {b}");
                }
            }
            let too_wide = Window { width, rows: 0..1, cols: 0..width + 1 };
            assert!(layer.forward_window(start.clone(), &too_wide, &vec![0.0; width + 1]).is_none());
            let past_the_end = Window { width, rows: grid_rows..grid_rows + 1, cols: 0..1 };
            assert!(layer.forward_window(start.clone(), &past_the_end, &[0.0]).is_none());
            assert!(layer.forward_window(start, &Window { width, rows: 0..1, cols: 0..2 }, &[0.0]).is_none());
        }
    }

    #[test]
    fn blocked_rows_sum_exactly_as_dot_does_and_close_to_the_exact_value() {
        // Lengths below, at and between multiples of the 16 lanes; 6 rows: a block of 4 and 2 left.
        for n in [1, 7, 15, 16, 17, 31, 33, 140, 420] {
            let x: Vec<f32> = (0..n).map(|i| (i as f32 * 0.61).cos()).collect();
            let rows: Vec<f32> = (0..6 * n).map(|i| (i as f32 * 0.23).sin()).collect();
            let mut out = vec![0.5f32; 6];
            add_row_dots(&rows, &x, &mut out);
            for (r, o) in rows.chunks_exact(n).zip(&out) {
                assert_eq!(*o, 0.5 + dot(r, &x), "n = {n}");
                let exact: f64 = r.iter().zip(&x).map(|(a, b)| f64::from(*a) * f64::from(*b)).sum();
                assert!((f64::from(dot(r, &x)) - exact).abs() < 1e-4, "n = {n}");
            }
            let exact_sum: f64 = x.iter().map(|v| f64::from(*v)).sum();
            assert!((f64::from(sum(&x)) - exact_sum).abs() < 1e-4, "n = {n}");
        }
    }
}
