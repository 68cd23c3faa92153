use std::sync::Arc;

use ndarray::{Array2, ArrayView2, Axis};
use rand::seq::SliceRandom;

use super::optim::OptimizerState;
use super::{rng_from_seed, Activation, Loss, NetError, Network, Optimizer};

/// Input rows and the target rows that go with them.
#[derive(Clone, Copy, Debug)]
pub struct Samples<'a> {
    pub inputs: ArrayView2<'a, f32>,
    pub targets: ArrayView2<'a, f32>,
}

impl<'a> Samples<'a> {
    pub fn new(inputs: ArrayView2<'a, f32>, targets: ArrayView2<'a, f32>) -> Self {
        Samples { inputs, targets }
    }

    pub fn len(&self) -> usize {
        self.inputs.nrows()
    }

    pub fn is_empty(&self) -> bool {
        self.inputs.nrows() == 0
    }

    fn check(&self, net: &Network) -> Result<(), NetError> {
        if self.inputs.nrows() != self.targets.nrows() {
            return Err(NetError::RowCount { inputs: self.inputs.nrows(), targets: self.targets.nrows() });
        }
        if self.inputs.ncols() != net.input_len() {
            return Err(NetError::DataWidth { what: "inputs", expected: net.input_len(), got: self.inputs.ncols() });
        }
        if self.targets.ncols() != net.output_len() {
            return Err(NetError::DataWidth { what: "targets", expected: net.output_len(), got: self.targets.ncols() });
        }
        Ok(())
    }
}

/// How far a training run is: what [`fit`] tells its progress callback.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum TrainEvent {
    /// Epoch `epoch` of at most `max_epochs` is done.
    Epoch { epoch: usize, max_epochs: usize, train_loss: f32, validation_loss: f32 },
    /// Training stopped (the last epoch ran, or early stopping).
    Finished,
}

/// A callback told of each epoch, so that a caller can show progress (the core draws nothing).
#[derive(Clone)]
pub struct Progress(Arc<dyn Fn(TrainEvent) + Send + Sync>);

impl Progress {
    pub fn new(report: impl Fn(TrainEvent) + Send + Sync + 'static) -> Self {
        Progress(Arc::new(report))
    }

    fn report(&self, event: TrainEvent) {
        (self.0)(event)
    }
}

impl std::fmt::Debug for Progress {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Progress(..)")
    }
}

#[derive(Clone, Debug)]
pub struct TrainConfig {
    pub loss: Loss,
    pub optimizer: Optimizer,
    pub batch_size: usize,
    pub max_epochs: usize,
    /// Stop after this many epochs without a better validation loss; the best weights are kept.
    pub patience: usize,
    /// Share of the samples held out for validation when no validation set is given.
    pub validation_fraction: f32,
    pub weight_decay: f32,
    pub seed: u64,
    /// Told of each epoch; `None`: nobody is watching.
    pub progress: Option<Progress>,
}

impl TrainConfig {
    pub fn new(loss: Loss, seed: u64) -> Self {
        TrainConfig {
            loss,
            optimizer: Optimizer::adam(0.01),
            batch_size: 32,
            max_epochs: 200,
            patience: 20,
            validation_fraction: 0.2,
            weight_decay: 0.0,
            seed,
            progress: None,
        }
    }

    fn check(&self) -> Result<(), NetError> {
        self.optimizer.check().map_err(NetError::Config)?;
        if self.batch_size == 0 || self.max_epochs == 0 {
            return Err(NetError::Config("batch size and epochs must be positive"));
        }
        if !(0.0..1.0).contains(&self.validation_fraction) {
            return Err(NetError::Config("validation fraction must be in [0, 1)"));
        }
        if self.weight_decay.is_nan() || self.weight_decay < 0.0 {
            return Err(NetError::Config("weight decay must be non-negative"));
        }
        Ok(())
    }
}

#[derive(Clone, Debug, PartialEq)]
pub struct TrainReport {
    pub epochs_run: usize,
    /// Epoch (1-based) whose weights were kept.
    pub best_epoch: usize,
    pub best_validation_loss: f32,
    pub train_losses: Vec<f32>,
    pub validation_losses: Vec<f32>,
}

/// Mini-batch training with early stopping on a validation set. When `validation` is `None`,
/// `config.validation_fraction` of `train` is held out at random (seeded); with a fraction of 0
/// the training loss itself decides when to stop. Frozen layers are left unchanged.
pub fn fit(
    net: &mut Network,
    train: Samples,
    validation: Option<Samples>,
    config: &TrainConfig,
) -> Result<TrainReport, NetError> {
    config.check()?;
    train.check(net)?;
    if config.loss == Loss::SoftmaxCrossEntropy && net.layers().last().map(|l| l.activation()) != Some(Activation::Linear) {
        return Err(NetError::SoftmaxNeedsLinearOutput);
    }
    let mut rng = rng_from_seed(config.seed);
    let mut order: Vec<usize> = (0..train.len()).collect();

    let (train_rows, held_out) = match validation {
        Some(v) => {
            v.check(net)?;
            (order, None)
        }
        None => {
            order.shuffle(&mut rng);
            let n_valid = (train.len() as f32 * config.validation_fraction).round() as usize;
            let n_valid = if train.len() > 1 { n_valid.min(train.len() - 1) } else { 0 };
            let (valid_rows, train_rows) = order.split_at(n_valid);
            let held_out =
                (n_valid > 0).then(|| (train.inputs.select(Axis(0), valid_rows), train.targets.select(Axis(0), valid_rows)));
            (train_rows.to_vec(), held_out)
        }
    };
    let validation: Option<Samples> = match (validation, &held_out) {
        (Some(v), _) => Some(Samples::new(v.inputs.reborrow(), v.targets.reborrow())),
        (None, Some((x, t))) => Some(Samples::new(x.view(), t.view())),
        (None, None) => None,
    };
    if train_rows.is_empty() {
        return Err(NetError::NoSamples);
    }

    let mut optimizer = OptimizerState::new(config.optimizer, net);
    let mut best = (f32::INFINITY, net.clone(), 0usize);
    let mut report = TrainReport {
        epochs_run: 0,
        best_epoch: 0,
        best_validation_loss: f32::INFINITY,
        train_losses: Vec::new(),
        validation_losses: Vec::new(),
    };
    let mut rows = train_rows;
    let mut batch_x = Array2::zeros((0, 0));
    let mut batch_t = Array2::zeros((0, 0));
    for epoch in 1..=config.max_epochs {
        rows.shuffle(&mut rng);
        let mut epoch_loss = 0.0f64;
        for chunk in rows.chunks(config.batch_size) {
            batch_x = gather(train.inputs, chunk, batch_x);
            batch_t = gather(train.targets, chunk, batch_t);
            let (loss, grads) = net.gradients(batch_x.view(), batch_t.view(), config.loss);
            if !loss.is_finite() {
                return Err(NetError::Diverged { epoch });
            }
            epoch_loss += f64::from(loss) * chunk.len() as f64;
            optimizer.update(net, &grads, config.weight_decay);
        }
        let train_loss = (epoch_loss / rows.len() as f64) as f32;
        let score = match validation {
            Some(v) => config.loss.value(net.forward_batch(v.inputs).view(), v.targets),
            None => train_loss,
        };
        report.train_losses.push(train_loss);
        report.validation_losses.push(score);
        report.epochs_run = epoch;
        if score < best.0 {
            best = (score, net.clone(), epoch);
        }
        if let Some(p) = &config.progress {
            p.report(TrainEvent::Epoch { epoch, max_epochs: config.max_epochs, train_loss, validation_loss: score });
        }
        if epoch - best.2 >= config.patience {
            break;
        }
    }
    if let Some(p) = &config.progress {
        p.report(TrainEvent::Finished);
    }
    let (best_loss, best_net, best_epoch) = best;
    if best_epoch > 0 {
        *net = best_net;
    }
    report.best_epoch = best_epoch;
    report.best_validation_loss = best_loss;
    Ok(report)
}

/// Copies the chosen rows into `buffer`, reusing its allocation when the shape allows.
fn gather(source: ArrayView2<f32>, rows: &[usize], buffer: Array2<f32>) -> Array2<f32> {
    let mut out = if buffer.dim() == (rows.len(), source.ncols()) { buffer } else { Array2::zeros((rows.len(), source.ncols())) };
    for (mut dst, &r) in out.outer_iter_mut().zip(rows) {
        dst.assign(&source.row(r));
    }
    out
}
