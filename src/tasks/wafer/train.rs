//! Training the emphasis model of a trace stream: the prediction net (trace T−1 → expected trace
//! T), then either a supervised detector on `[expected, actual, |difference|]` or, without
//! labels, a tracked score of the difference statistic fitted on held-out normal rows.
//!
//! Nets train on standardised values (per input: minus the mean, over the spread) and the
//! standardisation is then folded into their first and last layers, so a model takes raw values
//! as the server receives them.

use ndarray::{concatenate, Array1, Array2, ArrayView1, ArrayView2, Axis};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::filter::{
    along_drift, detector_width, difference_statistic, mean_background, step, Detector, DetectorLayout, Emphasize, Input,
    InputRange, Judge, Model, Role, RoleState, Shape, Tracking,
};
use crate::net::{fit, Activation, Dense, Loss, NetError, Network, Optimizer, Samples, TrainConfig};
use crate::tasks::TaskError;

/// Sizes and budget of the nets; the baselines get the same.
#[derive(Clone, Copy, Debug)]
pub struct Budget {
    pub predictor_hidden: usize,
    pub detector_hidden: usize,
    pub max_epochs: usize,
    pub patience: usize,
    pub learning_rate: f32,
    pub weight_decay: f32,
    pub seed: u64,
    /// Supervised models learn the direction their normal rows drift in most (see
    /// [`drift_direction`]), along which a faulty frame feeds the expectation whole.
    pub follow_drift: bool,
    /// Trace files: the expectation is the medoid of the normal rows when the prediction net does
    /// not beat their mean on held-out consecutive normal rows (see [`fit_predictor`]).
    pub medoid_if_unpredictable: bool,
    /// Trace files: the classifiers also train on this many copies of each row, its trace
    /// moved in time (see [`Jittered`]).
    pub jittered_copies: usize,
    /// Unlabelled models: the weight of the newest frame in the short mean of the statistic,
    /// and the weight per frame with which a stream moves its score's distribution
    /// (`filter::Tracking`).
    pub smoothing: f32,
    pub memory: f32,
    /// Unlabelled models: the rows are the windows of a one-value stream, one per value
    /// (`filter::Emphasize::with_sliding_frames`).
    pub sliding: bool,
}

/// The defaults of [`Budget::smoothing`] and [`Budget::memory`]: the best leave-one-file-out
/// NAB score of those tried on NAB's shared groups, and the best TEP detection too
/// (BENCHMARKS.md). A stream that moves its score's Gaussian (memory > 0) did no better on
/// either: TEP's faults last hundreds of samples, and the ones it let in lowered detection.
pub const SMOOTHING: f32 = 0.1;
pub const MEMORY: f32 = 0.0;

/// Linear hidden units of the prediction net, and tanh hidden units of the detector.
pub const PREDICTOR_HIDDEN: usize = 16;
pub const DETECTOR_HIDDEN: usize = 32;

impl Budget {
    pub fn new(seed: u64) -> Self {
        Budget {
            predictor_hidden: PREDICTOR_HIDDEN,
            detector_hidden: DETECTOR_HIDDEN,
            max_epochs: 150,
            patience: 15,
            learning_rate: 0.003,
            weight_decay: 1e-4,
            seed,
            follow_drift: true,
            medoid_if_unpredictable: false,
            jittered_copies: 0,
            smoothing: SMOOTHING,
            memory: MEMORY,
            sliding: false,
        }
    }

    pub fn config(&self, loss: Loss, seed_offset: u64) -> TrainConfig {
        TrainConfig {
            optimizer: Optimizer::adam(self.learning_rate),
            batch_size: 32,
            max_epochs: self.max_epochs,
            patience: self.patience,
            weight_decay: self.weight_decay,
            progress: crate::progress::terminal(),
            ..TrainConfig::new(loss, self.seed.wrapping_mul(1000).wrapping_add(seed_offset))
        }
    }
}

/// Per-input mean and spread of some rows.
#[derive(Clone, Debug, PartialEq)]
pub struct Standardizer {
    pub mean: Array1<f32>,
    pub spread: Array1<f32>,
}

impl Standardizer {
    /// A constant input gets a spread of 1 so that it stays finite.
    pub fn fit(rows: ArrayView2<f32>) -> Self {
        let mean = rows.mean_axis(Axis(0)).unwrap_or_else(|| Array1::zeros(rows.ncols()));
        let spread = rows.var_axis(Axis(0), 0.0).mapv(|v| if v > 1e-12 { v.sqrt() } else { 1.0 });
        Standardizer { mean, spread }
    }

    pub fn apply(&self, rows: ArrayView2<f32>) -> Array2<f32> {
        (&rows - &self.mean.view().insert_axis(Axis(0))) / self.spread.view().insert_axis(Axis(0))
    }

    /// `net` read standardised inputs; the result reads raw ones.
    pub fn fold_into_input(&self, net: Network) -> Result<Network, NetError> {
        let mut layers = net.into_layers();
        let first = layers.first().ok_or(NetError::Empty)?;
        let weights = first.weights() / &self.spread.view().insert_axis(Axis(0));
        let bias = first.bias() - &weights.dot(&self.mean);
        layers[0] = Dense::from_parts(weights, bias, first.activation())?;
        Network::from_layers(layers)
    }

    /// `net` wrote standardised outputs through a linear last layer; the result writes raw ones.
    pub fn fold_into_output(&self, net: Network) -> Result<Network, NetError> {
        let mut layers = net.into_layers();
        let last = layers.last().ok_or(NetError::Empty)?;
        let weights = last.weights() * &self.spread.view().insert_axis(Axis(1));
        let bias = last.bias() * &self.spread + &self.mean;
        let activation = last.activation();
        let end = layers.len() - 1;
        layers[end] = Dense::from_parts(weights, bias, activation)?;
        Network::from_layers(layers)
    }
}

/// For each row, the index of the last earlier row that is normal (`labels` `None` = all normal).
pub fn last_normal_before(rows: usize, labels: Option<&[Option<usize>]>) -> Vec<Option<usize>> {
    let mut last = None;
    (0..rows)
        .map(|t| {
            let before = last;
            if labels.is_none_or(|l| l.get(t).is_some_and(Option::is_none)) {
                last = Some(t);
            }
            before
        })
        .collect()
}

/// The indices of the normal rows (all of them without labels).
fn normal_rows(rows: usize, labels: Option<&[Option<usize>]>) -> Vec<usize> {
    (0..rows).filter(|&t| labels.is_none_or(|l| l[t].is_none())).collect()
}

/// (last normal row before T, normal row T), in stream order.
fn normal_pairs(rows: usize, labels: Option<&[Option<usize>]>) -> Vec<(usize, usize)> {
    last_normal_before(rows, labels)
        .iter()
        .enumerate()
        .filter(|(t, _)| labels.is_none_or(|l| l[*t].is_none()))
        .filter_map(|(t, p)| p.map(|p| (p, t)))
        .collect()
}

/// Share of the pairs (the last ones) on which the prediction net must beat the mean normal row,
/// and the fewest held-out pairs that decide it: with fewer (a NAB stream's probation holds a few
/// dozen windows) the net is kept.
const PREDICTABLE_HELD_OUT: f32 = 0.2;
const PREDICTABLE_MIN_PAIRS: usize = 30;

/// The prediction net, trained on pairs (last normal trace before T, normal trace T).
///
/// With `budget.medoid_if_unpredictable`, a net trained on the first pairs is first compared with
/// the mean of their targets on the last [`PREDICTABLE_HELD_OUT`] of them; if it does not predict
/// them better, the rows are not a time series (the UCR archive's: consecutive normal traces are
/// no closer than random pairs), a prediction from the previous row is mostly noise that fills
/// the difference the detector reads, and the expectation is the most typical normal row instead
/// (see [`medoid`]).
pub fn fit_predictor(rows: ArrayView2<f32>, labels: Option<&[Option<usize>]>, budget: &Budget) -> Result<Network, TaskError> {
    let pairs = normal_pairs(rows.nrows(), labels);
    if pairs.len() < 2 {
        // Pairs of consecutive normal rows: three rows make two.
        return Err(TaskError::TooFew {
            what: "pairs of normal rows to train the prediction net on".into(),
            need: 2,
            got: pairs.len(),
        });
    }
    if budget.medoid_if_unpredictable && !predictable(rows, &pairs, budget)? {
        return constant(medoid(rows.select(Axis(0), &normal_rows(rows.nrows(), labels)).view()));
    }
    fit_pairs(rows, &pairs, budget)
}

fn fit_pairs(rows: ArrayView2<f32>, pairs: &[(usize, usize)], budget: &Budget) -> Result<Network, TaskError> {
    let scale = Standardizer::fit(rows);
    let inputs = scale.apply(rows.select(Axis(0), &pairs.iter().map(|p| p.0).collect::<Vec<_>>()).view());
    let targets = scale.apply(rows.select(Axis(0), &pairs.iter().map(|p| p.1).collect::<Vec<_>>()).view());
    let n = rows.ncols();
    // The predictor is linear: a full 140 → 140 map, or with hidden units a rank-h bottleneck of
    // linear units, which keeps the leading ways traces vary from wafer to wafer (drift, endpoint)
    // at a fraction of the weights and without tanh calls in the served step. Tanh hidden units
    // did worse on development seeds (95.9% detection with 24 against 98.4% with 16 linear ones).
    let layers: Vec<(usize, Activation)> = match budget.predictor_hidden {
        0 => vec![(n, Activation::Linear)],
        h => vec![(h, Activation::Linear), (n, Activation::Linear)],
    };
    let mut net = Network::random(n, &layers, budget.seed.wrapping_add(11));
    fit(&mut net, Samples::new(inputs.view(), targets.view()), None, &budget.config(Loss::MeanSquared, 1))?;
    Ok(scale.fold_into_output(scale.fold_into_input(net)?)?)
}

/// Whether a prediction net trained on the first pairs predicts the last [`PREDICTABLE_HELD_OUT`]
/// of them better than the mean of the first pairs' targets does (squared error, each input in
/// units of its spread over `rows`).
fn predictable(rows: ArrayView2<f32>, pairs: &[(usize, usize)], budget: &Budget) -> Result<bool, TaskError> {
    let held_out = (pairs.len() as f32 * PREDICTABLE_HELD_OUT).round() as usize;
    if held_out < PREDICTABLE_MIN_PAIRS || pairs.len() < held_out + 2 {
        return Ok(true);
    }
    let (fit_on, test) = pairs.split_at(pairs.len() - held_out);
    let net = fit_pairs(rows, fit_on, budget)?;
    let targets: Vec<usize> = fit_on.iter().map(|p| p.1).collect();
    let Some(mean) = rows.select(Axis(0), &targets).mean_axis(Axis(0)) else { return Ok(true) };
    let spread = Standardizer::fit(rows).spread;
    let error = |expected: ArrayView1<f32>, actual: ArrayView1<f32>| -> f64 {
        expected.iter().zip(actual).zip(&spread).map(|((e, x), s)| f64::from((x - e) / s).powi(2)).sum()
    };
    let (mut by_net, mut by_mean) = (0.0, 0.0);
    for &(p, t) in test {
        by_net += error(net.forward(rows.row(p)).view(), rows.row(t));
        by_mean += error(mean.view(), rows.row(t));
    }
    Ok(by_net < by_mean)
}

/// Normal rows whose medoid is sought: at most this many, evenly spaced (the search is quadratic).
const MEDOID_ROWS: usize = 1000;

/// The row with the smallest summed Euclidean distance to the others. Normal UCR Wafer traces
/// come in more than one shape, so their mean is a trace the process does not make (in units of
/// the per-input spread, normal rows lie further from it than abnormal ones), and `|x − mean|`
/// folds those shapes together. The medoid is a real, typical normal trace: on three development
/// splits of UCR Wafer's first 700 rows the expectation method made half the errors with it
/// (missed and false, 35 against 72 over five seeds).
fn medoid(rows: ArrayView2<f32>) -> Array1<f32> {
    let step = rows.nrows().div_ceil(MEDOID_ROWS).max(1);
    let candidates: Vec<ArrayView1<f32>> = rows.outer_iter().step_by(step).collect();
    let distance = |a: &ArrayView1<f32>, b: &ArrayView1<f32>| -> f64 {
        f64::from(a.iter().zip(b.iter()).map(|(x, y)| (x - y).powi(2)).sum::<f32>()).sqrt()
    };
    let mut totals = vec![0.0f64; candidates.len()];
    for i in 0..candidates.len() {
        for j in i + 1..candidates.len() {
            let d = distance(&candidates[i], &candidates[j]);
            totals[i] += d;
            totals[j] += d;
        }
    }
    let best = (0..candidates.len()).min_by(|&a, &b| totals[a].total_cmp(&totals[b]));
    best.map_or_else(|| Array1::zeros(rows.ncols()), |i| candidates[i].to_owned())
}

/// A net whose output is `value` whatever its input (one zero-weighted linear unit in between).
fn constant(value: Array1<f32>) -> Result<Network, TaskError> {
    let n = value.len();
    Ok(Network::from_layers(vec![
        Dense::from_parts(Array2::zeros((1, n)), Array1::zeros(1), Activation::Linear)?,
        Dense::from_parts(Array2::zeros((n, 1)), value, Activation::Linear)?,
    ])?)
}

/// Per input, the root-mean-square residual of `predictor` on pairs (last normal row before T,
/// normal row T), floored so that it stays positive.
pub fn residual_spread(predictor: &Network, rows: ArrayView2<f32>, labels: Option<&[Option<usize>]>) -> Vec<f32> {
    let predictions = predictor.forward_batch(rows);
    let mut sum = Array1::<f32>::zeros(rows.ncols());
    let mut count = 0usize;
    for (t, p) in last_normal_before(rows.nrows(), labels).iter().enumerate() {
        if let (Some(p), true) = (p, labels.is_none_or(|l| l[t].is_none())) {
            sum += &(&rows.row(t) - &predictions.row(*p)).mapv(|r| r * r);
            count += 1;
        }
    }
    let floor = 1e-6 * Standardizer::fit(rows).spread.iter().copied().fold(0.0, f32::max).max(1e-6);
    sum.iter().map(|s| (s / count.max(1) as f32).sqrt().max(floor)).collect()
}

/// The unit direction in which `rows` vary most (their first principal component, on raw
/// values); `None` when they do not vary. On a drifting chamber it is the wear: the trace dims,
/// the endpoint comes later and the over-etch level rises together over a maintenance cycle, and
/// a maintenance jumps back along it (on development seeds the first component held 80% of the
/// variance of the good training wafers).
pub fn drift_direction(rows: ArrayView2<f32>) -> Option<Vec<f32>> {
    let mean = rows.mean_axis(Axis(0))?;
    let centred = (&rows - &mean.view().insert_axis(Axis(0))).mapv(f64::from);
    let covariance = centred.t().dot(&centred);
    let n = covariance.nrows();
    let eigen = nalgebra::DMatrix::from_fn(n, n, |r, c| covariance[[r, c]]).symmetric_eigen();
    let first = (0..n).max_by(|&a, &b| eigen.eigenvalues[a].total_cmp(&eigen.eigenvalues[b]))?;
    if eigen.eigenvalues[first] <= 0.0 {
        return None;
    }
    let direction = eigen.eigenvectors.column(first);
    let norm = direction.norm();
    // The sign is arbitrary; fixing it keeps the model file the same on every platform's solver.
    let sign = if direction.iter().sum::<f64>() < 0.0 { -1.0 } else { 1.0 };
    (norm > 0.0 && direction.iter().all(|v| v.is_finite())).then(|| direction.iter().map(|v| (sign * v / norm) as f32).collect())
}

/// The identity map: "the expectation is the last fault-free trace" (a baseline).
pub fn identity(n: usize) -> Result<Network, NetError> {
    Network::from_layers(vec![Dense::from_parts(Array2::eye(n), Array1::zeros(n), Activation::Linear)?])
}

/// `[expected, actual, |actual − expected|]` for one row, or with a drift direction its
/// across-drift layout (`filter::detector_input`, the step's own code).
pub fn detector_input(expected: ArrayView1<f32>, actual: ArrayView1<f32>, drift: Option<&[f32]>) -> Array1<f32> {
    let (expected, actual) = (expected.to_vec(), actual.to_vec());
    let difference: Vec<f32> = actual.iter().zip(&expected).map(|(x, e)| (x - e).abs()).collect();
    let across = drift.map(|d| (d, along_drift(&actual, &expected, d)));
    Array1::from(crate::filter::detector_input(&expected, &actual, &difference, across))
}

/// Detector inputs as a stream sees them when only normal traces feed the expectation (the
/// first rows, with no normal row before, are compared with the background), plus every
/// `background_every`-th row once more against the background, as on a stream's first frame.
/// With `drift`, in the across-drift layout.
pub fn detector_inputs(
    predictor: &Network,
    rows: ArrayView2<f32>,
    labels: &[Option<usize>],
    jittered: &Jittered,
    background: ArrayView1<f32>,
    drift: Option<&[f32]>,
) -> (Array2<f32>, Vec<usize>) {
    const BACKGROUND_EVERY: usize = 10;
    let predictions = predictor.forward_batch(rows);
    let previous = last_normal_before(rows.nrows(), Some(labels));
    let mut inputs = Vec::new();
    let mut classes = Vec::new();
    for (t, p) in previous.iter().enumerate() {
        let expected = p.map_or(background, |p| predictions.row(p));
        let mut compare_with = |expected: ArrayView1<f32>| {
            for actual in jittered.versions(rows, t) {
                inputs.push(detector_input(expected, actual, drift));
                classes.push(labels[t].map_or(0, |k| k + 1));
            }
        };
        compare_with(expected);
        if t % BACKGROUND_EVERY == 0 && p.is_some() {
            compare_with(background);
        }
    }
    (stack_rows(&inputs, detector_width(rows.ncols(), drift.is_some())), classes)
}

/// Copies of training rows moved in time by whole samples, drawn from {−1, 0, +1} per copy
/// (the trace's end values repeated where it moved away from them), for the classifiers to
/// train on beside the rows themselves. A detector that has seen a phase start one sample early
/// or late does not hinge on the exact sample: on UCR Wafer's development splits two copies
/// cut both the missed faults and the false alarms (BENCHMARKS.md). Each copy keeps its row's
/// label and expectation; every method draws the same copies from the budget's seed.
pub struct Jittered {
    /// Per row, its copies.
    copies: Vec<Vec<Array1<f32>>>,
}

impl Jittered {
    pub fn new(rows: ArrayView2<f32>, copies: usize, seed: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed.wrapping_add(JITTER_SEED));
        let copies = rows.outer_iter().map(|row| (0..copies).map(|_| moved(row, rng.random_range(-1..=1))).collect()).collect();
        Jittered { copies }
    }

    /// Row `t` of `rows` (the rows these copies were made of), then its copies.
    pub fn versions<'a>(&'a self, rows: ArrayView2<'a, f32>, t: usize) -> impl Iterator<Item = ArrayView1<'a, f32>> {
        std::iter::once(rows.index_axis_move(Axis(0), t)).chain(self.copies.get(t).into_iter().flatten().map(|c| c.view()))
    }

    /// `rows` and their copies, with their labels.
    pub fn with_copies(&self, rows: ArrayView2<f32>, labels: &[Option<usize>]) -> (Array2<f32>, Vec<Option<usize>>) {
        let (all, labels): (Vec<ArrayView1<f32>>, Vec<Option<usize>>) =
            (0..rows.nrows()).flat_map(|t| self.versions(rows, t).map(move |v| (v, labels[t]))).unzip();
        (stack_views(&all, rows.ncols()), labels)
    }
}

/// Offset of the jitter's random stream from the budget seed (the nets use small offsets).
const JITTER_SEED: u64 = 0x717e_0000;

/// `row` moved later by `shift` samples (earlier when negative), its end values repeated.
fn moved(row: ArrayView1<f32>, shift: i64) -> Array1<f32> {
    let n = row.len() as i64;
    (0..n).map(|t| row[(t - shift).clamp(0, n - 1) as usize]).collect()
}

fn stack_rows(rows: &[Array1<f32>], width: usize) -> Array2<f32> {
    stack_views(&rows.iter().map(|r| r.view()).collect::<Vec<_>>(), width)
}

/// `rows` as the rows of one matrix (none: 0 × `width`).
fn stack_views(rows: &[ArrayView1<f32>], width: usize) -> Array2<f32> {
    ndarray::stack(Axis(0), rows).unwrap_or_else(|_| Array2::zeros((0, width)))
}

/// Repeats the rows of each fault class so that the fault classes together weigh as much as the
/// normal class, each an equal share: every method's classifier trains on the same balanced
/// samples. (Each fault class as heavy as the normal one repeated a few dozen faults ~36 times
/// and did worse on development seeds; the operating point, not this prior, sets how readily a
/// fault is flagged.)
pub fn balanced(inputs: ArrayView2<f32>, classes: &[usize], class_count: usize) -> (Array2<f32>, Array2<f32>) {
    let normal = classes.iter().filter(|&&c| c == 0).count().max(1) / class_count.saturating_sub(1).max(1);
    let mut rows = Vec::new();
    for class in 0..class_count {
        let members: Vec<usize> = (0..classes.len()).filter(|&i| classes[i] == class).collect();
        if members.is_empty() {
            continue;
        }
        let wanted = if class == 0 { members.len() } else { normal.max(members.len()) };
        rows.extend((0..wanted).map(|i| members[i % members.len()]));
    }
    let mut targets = Array2::zeros((rows.len(), class_count));
    for (i, &r) in rows.iter().enumerate() {
        targets[[i, classes[r]]] = 1.0;
    }
    (inputs.select(Axis(0), &rows), targets)
}

/// A softmax classifier `inputs → classes` with `hidden` tanh units (none: a perceptron),
/// trained on balanced, standardised samples; the returned net reads raw inputs.
pub fn fit_classifier(
    inputs: ArrayView2<f32>,
    scale: &Standardizer,
    classes: &[usize],
    class_count: usize,
    hidden: Option<usize>,
    budget: &Budget,
    seed_offset: u64,
) -> Result<Network, TaskError> {
    let (x, t) = balanced(scale.apply(inputs).view(), classes, class_count);
    let layers: Vec<(usize, Activation)> =
        hidden.map(|h| (h, Activation::Tanh)).into_iter().chain([(class_count, Activation::Linear)]).collect();
    let mut net = Network::random(inputs.ncols(), &layers, budget.seed.wrapping_add(seed_offset));
    fit(&mut net, Samples::new(x.view(), t.view()), None, &budget.config(Loss::SoftmaxCrossEntropy, seed_offset))?;
    Ok(scale.fold_into_input(net)?)
}

/// A labelled emphasis model around `predictor` (the trained prediction net, or the identity for
/// the last-fault-free baseline).
pub fn supervised_model(
    name: &str,
    predictor: Network,
    rows: ArrayView2<f32>,
    labels: &[Option<usize>],
    fault_types: Vec<String>,
    budget: &Budget,
) -> Result<Model, TaskError> {
    let normal_rows = normal_rows(rows.nrows(), Some(labels));
    let background = mean_background(rows.select(Axis(0), &normal_rows).view());
    let spread = residual_spread(&predictor, rows, Some(labels));
    let drift = budget.follow_drift.then(|| drift_direction(rows.select(Axis(0), &normal_rows).view())).flatten();
    let layout = if drift.is_some() { DetectorLayout::AcrossDrift } else { DetectorLayout::Plain };
    let jittered = Jittered::new(rows, budget.jittered_copies, budget.seed);
    let (mut inputs, mut classes) =
        detector_inputs(&predictor, rows, labels, &jittered, ArrayView1::from(&background[..]), drift.as_deref());
    let class_count = fault_types.len() + 1;
    let fit_detector = |inputs: &Array2<f32>, classes: &[usize], seed_offset| {
        let scale = Standardizer::fit(inputs.view());
        fit_classifier(inputs.view(), &scale, classes, class_count, Some(budget.detector_hidden), budget, seed_offset)
    };
    let model_with = |net| -> Result<Model, TaskError> {
        let detector = Detector { net, fault_types: fault_types.clone(), layout };
        let role = Emphasize::new(predictor.clone(), Judge::Detector(detector), Some(spread.clone()), drift.clone())?;
        trace_model(name, rows, role, background.clone())
    };
    let first = model_with(fit_detector(&inputs, &classes, 2)?)?;
    // A second round on the expectations the stream really holds under the feed policy (after a
    // misjudged wafer they differ from the ideal ones), so the detector learns to recover.
    let (seen, seen_classes) = stream_inputs(&first, rows, labels, &jittered)?;
    inputs = concatenate![Axis(0), inputs, seen];
    classes.extend(seen_classes);
    model_with(fit_detector(&inputs, &classes, 4)?)
}

/// A trace model: the predictor's expectation under an emphasise role.
fn trace_model(name: &str, rows: ArrayView2<f32>, role: Emphasize, background: Vec<f32>) -> Result<Model, TaskError> {
    let input = Input::new(Shape::new(1, rows.ncols())?, value_range(rows), background)?;
    Ok(Model::new(name, input, Role::Emphasize(role))?)
}

/// The detector inputs of `rows` as a stream of `model` sees them, where its expectation differs
/// from the ideal one (the prediction from the last truly normal row).
fn stream_inputs(
    model: &Model,
    rows: ArrayView2<f32>,
    labels: &[Option<usize>],
    jittered: &Jittered,
) -> Result<(Array2<f32>, Vec<usize>), TaskError> {
    let Role::Emphasize(role) = model.role() else {
        return Ok((Array2::zeros((0, detector_width(rows.ncols(), false))), Vec::new()));
    };
    let drift = role.drift();
    let ideal = role.predictor().forward_batch(rows);
    let previous = last_normal_before(rows.nrows(), Some(labels));
    let mut state = RoleState::new(model);
    let mut inputs = Vec::new();
    let mut classes = Vec::new();
    for (t, row) in rows.outer_iter().enumerate() {
        let s = step(model, &state, &row.to_vec())?;
        if let (Some(e), Some(p)) = (&s.result.expectation, previous[t]) {
            let gap = e.iter().zip(ideal.row(p)).map(|(a, b)| (a - b).abs()).fold(0.0, f32::max);
            if gap > 1e-4 {
                for actual in jittered.versions(rows, t) {
                    inputs.push(detector_input(ArrayView1::from(&e[..]), actual, drift));
                    classes.push(labels[t].map_or(0, |k| k + 1));
                }
            }
        }
        state = s.state;
    }
    Ok((stack_rows(&inputs, detector_width(rows.ncols(), drift.is_some())), classes))
}

/// Share of the rows held out (at the end of the stream) to calibrate an unlabelled model.
pub const CALIBRATION_SHARE: f32 = 0.25;

/// An unlabelled emphasis model: every row is taken as normal. The prediction net trains on the
/// first rows; the residual spread comes from them too; the tracked score is fitted on the
/// statistic of the rest, stepping through them as a stream would.
pub fn unsupervised_model(name: &str, rows: ArrayView2<f32>, budget: &Budget) -> Result<Model, TaskError> {
    let held_out = ((rows.nrows() as f32 * CALIBRATION_SHARE).round() as usize).max(2);
    if rows.nrows() < held_out + 3 {
        return Err(TaskError::TooFew { what: "rows for an unlabelled model".into(), need: held_out + 3, got: rows.nrows() });
    }
    let split = rows.nrows() - held_out;
    let train = rows.slice(ndarray::s![..split, ..]);
    let predictor = fit_predictor(train, None, budget)?;
    let residual_spread = residual_spread(&predictor, train, None);
    let role = |judge| {
        let role = Emphasize::new(predictor.clone(), judge, Some(residual_spread.clone()), None)?;
        if budget.sliding {
            role.with_sliding_frames()
        } else {
            Ok(role)
        }
    };
    let uncalibrated = trace_model(name, rows, role(Judge::Calibrated(None))?, mean_background(train))?;
    let statistics = calibration_statistics(&uncalibrated, rows, split)?;
    let tracking = Tracking::fit(&statistics, budget.smoothing, budget.memory)
        .ok_or(TaskError::Degenerate("no finite difference statistic on the held-out rows"))??;
    let (name, input, _) = uncalibrated.into_parts();
    Ok(Model::new(name, input, Role::Emphasize(role(Judge::Tracked(tracking))?))?)
}

/// The window lengths [`choose_window`] tries on a one-value stream.
pub const WINDOWS: [usize; 5] = [4, 8, 16, 32, 64];

/// The window for a one-value stream, chosen from its values: of [`WINDOWS`] (those that leave
/// at least `MIN_WINDOW_ROWS` rows), the one whose prediction net, trained as an unlabelled
/// model's is on the first rows, predicts the newest value of the last [`CALIBRATION_SHARE`] of
/// the records best (squared error; the same records for every length). So the window is the
/// order of the best autoregression the net finds, not a number picked by hand.
pub fn choose_window(values: &[f32], budget: &Budget) -> Result<usize, TaskError> {
    let n = values.len();
    let first_tested = n - ((n as f32 * CALIBRATION_SHARE).round() as usize).max(2).min(n);
    let mut best: Option<(f64, usize)> = None;
    for w in WINDOWS {
        // Rows ending before the tested records train; each tested record t is the newest value
        // of row t − w + 1, predicted from row t − w.
        if first_tested < w + MIN_WINDOW_ROWS {
            continue;
        }
        let rows = crate::dataset::sliding_windows(values, w);
        let train = rows.slice(ndarray::s![..first_tested + 1 - w, ..]);
        let predictor = fit_predictor(train, None, budget)?;
        let error: f64 =
            (first_tested..n).map(|t| f64::from(predictor.forward(rows.row(t - w))[w - 1] - values[t]).powi(2)).sum();
        if best.is_none_or(|(e, _)| error < e) {
            best = Some((error, w));
        }
    }
    best.map(|(_, w)| w).ok_or(TaskError::TooFew {
        what: "values to choose a window from".into(),
        need: WINDOWS[0] + MIN_WINDOW_ROWS + 2,
        got: n,
    })
}

/// Training rows a window length must leave (see [`choose_window`]).
const MIN_WINDOW_ROWS: usize = 40;

/// The difference statistic of rows `from..`, stepping through them as a stream that started
/// at row `from − 1` (the model has no calibration yet, so every row feeds the expectation).
fn calibration_statistics(model: &Model, rows: ArrayView2<f32>, from: usize) -> Result<Vec<f32>, TaskError> {
    let Role::Emphasize(role) = model.role() else { return Ok(Vec::new()) };
    let mut state = step(model, &RoleState::new(model), &rows.row(from - 1).to_vec())?.state;
    let mut statistics = Vec::with_capacity(rows.nrows() - from);
    for row in rows.slice(ndarray::s![from.., ..]).outer_iter() {
        let s = step(model, &state, &row.to_vec())?;
        if let Some(d) = &s.result.difference {
            statistics.push(difference_statistic(d, role.residual_spread()));
        }
        state = s.state;
    }
    Ok(statistics)
}

/// The range of the values, as the model's input range (it is only reported).
fn value_range(rows: ArrayView2<f32>) -> InputRange {
    let low = rows.iter().copied().fold(f32::INFINITY, f32::min);
    let high = rows.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    if low.is_finite() && high.is_finite() && low < high {
        InputRange { low, high }
    } else {
        InputRange::UNIT
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn folding_the_standardisation_keeps_the_outputs() {
        let rows = ndarray::array![[1.0f32, 200.0], [3.0, 400.0], [2.0, 100.0]];
        let scale = Standardizer::fit(rows.view());
        let net = Network::random(2, &[(3, Activation::Tanh), (2, Activation::Linear)], 5);
        let on_standard = net.forward_batch(scale.apply(rows.view()).view());
        let expected = &on_standard * &scale.spread.view().insert_axis(Axis(0)) + scale.mean.view().insert_axis(Axis(0));
        let folded = scale.fold_into_output(scale.fold_into_input(net).expect("fold")).expect("fold");
        let got = folded.forward_batch(rows.view());
        for (a, b) in got.iter().zip(expected.iter()) {
            assert!((a - b).abs() < 1e-3 * b.abs().max(1.0), "{a} vs {b}");
        }
    }

    #[test]
    fn the_drift_direction_is_the_way_the_rows_vary_most() {
        // Rows that drift along (1, 2, 2)/3, with a little noise across it.
        let rows = Array2::from_shape_fn((300, 3), |(i, j)| {
            let t = (i as f32 * 0.05).sin();
            [1.0, 2.0, 2.0][j] * t + 0.01 * ((i * 7 + j * 3) as f32).cos()
        });
        let d = drift_direction(rows.view()).expect("a direction");
        for (got, want) in d.iter().zip([1.0f32 / 3.0, 2.0 / 3.0, 2.0 / 3.0]) {
            assert!((got - want).abs() < 0.01, "{d:?}");
        }
        assert!(drift_direction(Array2::<f32>::ones((5, 3)).view()).is_none());
    }

    #[test]
    fn jittered_copies_are_the_rows_moved_by_at_most_a_sample() {
        let rows = Array2::from_shape_fn((40, 6), |(i, j)| (i * 10 + j * j) as f32);
        let labels: Vec<Option<usize>> = (0..40).map(|i| (i % 5 == 0).then_some(0)).collect();
        let jittered = Jittered::new(rows.view(), 2, 9);
        let mut shifts = std::collections::BTreeSet::new();
        for t in 0..rows.nrows() {
            let versions: Vec<ArrayView1<f32>> = jittered.versions(rows.view(), t).collect();
            assert_eq!(versions.len(), 3);
            assert_eq!(versions[0], rows.row(t));
            for copy in &versions[1..] {
                let shift = [-1i64, 0, 1].into_iter().find(|&s| *copy == moved(rows.row(t), s)).expect("a move by ≤ 1");
                shifts.insert(shift);
            }
        }
        assert_eq!(shifts.len(), 3, "all three moves are drawn");
        assert_eq!(moved(rows.row(1), 1).to_vec(), vec![10.0, 10.0, 11.0, 14.0, 19.0, 26.0]);
        assert_eq!(moved(rows.row(1), -1).to_vec(), vec![11.0, 14.0, 19.0, 26.0, 35.0, 35.0]);
        assert!(moved(ArrayView1::from(&[] as &[f32]), 1).is_empty(), "an empty row stays empty");
        let (all, all_labels) = jittered.with_copies(rows.view(), &labels);
        assert_eq!(all.nrows(), 120);
        assert_eq!(all_labels.iter().filter(|l| l.is_some()).count(), 24);
        let again = Jittered::new(rows.view(), 2, 9).with_copies(rows.view(), &labels).0;
        assert_eq!(all, again, "the same seed draws the same copies");
        let (plain, _) = Jittered::new(rows.view(), 0, 9).with_copies(rows.view(), &labels);
        assert_eq!(plain, rows, "no copies: the rows themselves");
    }

    #[test]
    fn last_normal_skips_faults() {
        let labels = [None, Some(0), Some(1), None, None];
        assert_eq!(last_normal_before(5, Some(&labels)), vec![None, Some(0), Some(0), Some(0), Some(3)]);
    }
}
