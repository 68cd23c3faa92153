//! The 10×10 cross (paper Fig. 2): which inputs does a task-trained hidden layer carry?
//!
//! Each image is strong uniform noise in [0, 1) with a bright plus-shaped cross (value 1) at
//! one of four fixed places; the task names the place. After training the task network, a
//! reconstruction layer is trained on the frozen hidden units (the modified IRRE).
//!
//! Matching rule, per pixel over held-out images: a pixel is *attended* when the reconstruction
//! explains at least [`ATTENDED_R2`] of its variance (`R² = 1 − MSE(recon, x) / Var(x)`). Noise
//! pixels carry nothing the task needs, so their reconstruction is their mean (R² ≈ 0).
//!
//! The distractor variant adds a bright full-length bar (a random row or column) to every
//! image, unrelated to the label. A bar pixel counts as attended in an image when its
//! reconstruction is within [`DISTRACTOR_TOLERANCE`] of its value (1), i.e. the network has
//! spent capacity on the bar.

use std::path::PathBuf;

use ndarray::{s, Array2, ArrayView2, Axis};
use rand::Rng;
use serde_json::json;

use crate::filter::{
    fit_expectation_head, mean_background, Calibration, Expectation, Input, InputRange, Learned, Model, Observe, Readout, Role,
    Shape, TaskNet,
};
use crate::modelfile::{ModelFile, ModelKind};
use crate::net::{fit, rng_from_seed, Activation, Loss, Network, Optimizer, Samples, TrainConfig};
use crate::report::{print_json, write_grey_png};
use crate::tasks::TaskError;

pub const SIDE: usize = 10;
pub const PIXELS: usize = SIDE * SIDE;
/// Centres (row, col) of the four crosses; arms reach two pixels out.
pub const PLACES: [(usize, usize); 4] = [(2, 2), (2, 7), (7, 2), (7, 7)];
const ARM: usize = 2;
pub const ATTENDED_R2: f32 = 0.2;
pub const DISTRACTOR_TOLERANCE: f32 = 0.25;
const HIDDEN: usize = 8;
/// Length of the distractor bar in pixels.
const BAR: usize = 10;

#[derive(Debug, clap::Args)]
pub struct EvalArgs {
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// One JSON object on stdout instead of a table.
    #[arg(long)]
    pub json: bool,
    /// Write the attended-pixel maps as PNG files here.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Training images (the held-out set is a quarter of this).
    #[arg(long, default_value_t = 2000)]
    pub samples: usize,
}

#[derive(Debug, clap::Args)]
pub struct TrainArgs {
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    #[arg(long, default_value = "models/cross.model")]
    pub out: PathBuf,
}

/// Pixel indices of the cross at `place`.
pub fn cross_pixels(place: usize) -> Vec<usize> {
    let (r, c) = PLACES[place % PLACES.len()];
    let mut px: Vec<usize> = (r - ARM..=r + ARM).map(|row| row * SIDE + c).collect();
    px.extend((c - ARM..=c + ARM).filter(|&col| col != c).map(|col| r * SIDE + col));
    px
}

/// True on the pixels of any of the four crosses.
pub fn cross_mask() -> [bool; PIXELS] {
    let mut mask = [false; PIXELS];
    (0..PLACES.len()).flat_map(cross_pixels).for_each(|p| mask[p] = true);
    mask
}

/// Generated images, their places, and (for the distractor variant) each image's bar pixels.
pub struct CrossData {
    pub images: Array2<f32>,
    pub places: Vec<usize>,
    pub bars: Vec<Vec<usize>>,
}

impl CrossData {
    pub fn generate(n: usize, with_bar: bool, seed: u64) -> Self {
        let mut rng = rng_from_seed(seed);
        let mut images = Array2::zeros((n, PIXELS));
        let mut places = Vec::with_capacity(n);
        let mut bars = Vec::with_capacity(n);
        for mut row in images.outer_iter_mut() {
            row.mapv_inplace(|_| rng.random::<f32>());
            let place = rng.random_range(0..PLACES.len());
            for p in cross_pixels(place) {
                row[p] = 1.0;
            }
            let mut bar = Vec::new();
            if with_bar {
                let horizontal = rng.random_bool(0.5);
                let (r0, c0) = if horizontal {
                    (rng.random_range(0..SIDE), rng.random_range(0..=SIDE - BAR))
                } else {
                    (rng.random_range(0..=SIDE - BAR), rng.random_range(0..SIDE))
                };
                for k in 0..BAR {
                    let p = if horizontal { r0 * SIDE + c0 + k } else { (r0 + k) * SIDE + c0 };
                    row[p] = 1.0;
                    bar.push(p);
                }
            }
            places.push(place);
            bars.push(bar);
        }
        CrossData { images, places, bars }
    }

    pub fn one_hot(&self) -> Array2<f32> {
        let mut t = Array2::zeros((self.places.len(), PLACES.len()));
        for (i, &p) in self.places.iter().enumerate() {
            t[[i, p]] = 1.0;
        }
        t
    }
}

fn config(loss: Loss, seed: u64) -> TrainConfig {
    TrainConfig {
        optimizer: Optimizer::adam(0.01),
        batch_size: 32,
        max_epochs: 150,
        patience: 15,
        progress: crate::progress::terminal(),
        ..TrainConfig::new(loss, seed)
    }
}

/// The modified IRRE: task network on task error, then a reconstruction head on its frozen
/// hidden units.
pub fn train_modified_irre(data: &CrossData, seed: u64) -> Result<(TaskNet, Network), TaskError> {
    let mut net = Network::random(PIXELS, &[(HIDDEN, Activation::Tanh), (PLACES.len(), Activation::Linear)], seed);
    let targets = data.one_hot();
    fit(&mut net, Samples::new(data.images.view(), targets.view()), None, &config(Loss::SoftmaxCrossEntropy, seed))?;
    let task = TaskNet {
        net,
        hidden_layers: 1,
        readout: Readout::Classes { labels: (0..PLACES.len()).map(|p| format!("place{p}")).collect() },
    };
    let (head, _) = fit_expectation_head(&task, data.images.view(), data.images.view(), &config(Loss::MeanSquared, seed + 1))?;
    Ok((task, head))
}

/// IRRE: one hidden layer trained on task and reconstruction error together (outputs are
/// `[one-hot place, reconstruction]`, squared error over all of them).
fn train_irre(data: &CrossData, seed: u64) -> Result<Network, TaskError> {
    let mut net = Network::random(PIXELS, &[(HIDDEN, Activation::Tanh), (PLACES.len() + PIXELS, Activation::Linear)], seed);
    let mut targets = Array2::zeros((data.images.nrows(), PLACES.len() + PIXELS));
    targets.slice_mut(s![.., ..PLACES.len()]).assign(&data.one_hot());
    targets.slice_mut(s![.., PLACES.len()..]).assign(&data.images);
    fit(&mut net, Samples::new(data.images.view(), targets.view()), None, &config(Loss::MeanSquared, seed))?;
    Ok(net)
}

/// A plain autoencoder with the same hidden width.
fn train_autoencoder(data: &CrossData, seed: u64) -> Result<Network, TaskError> {
    let mut net = Network::random(PIXELS, &[(HIDDEN, Activation::Tanh), (PIXELS, Activation::Linear)], seed);
    fit(&mut net, Samples::new(data.images.view(), data.images.view()), None, &config(Loss::MeanSquared, seed))?;
    Ok(net)
}

/// Per-pixel R² of `recon` against `images`.
pub fn explained_variance(images: ArrayView2<f32>, recon: ArrayView2<f32>) -> Vec<f32> {
    let mean = images.mean_axis(Axis(0)).unwrap_or_else(|| ndarray::Array1::zeros(images.ncols()));
    (0..images.ncols())
        .map(|j| {
            let x = images.column(j);
            let r = recon.column(j);
            let var: f32 = x.iter().map(|v| (v - mean[j]).powi(2)).sum();
            let err: f32 = x.iter().zip(r.iter()).map(|(v, r)| (v - r).powi(2)).sum();
            if var > 0.0 {
                1.0 - err / var
            } else {
                0.0
            }
        })
        .collect()
}

/// Intersection over union of the attended set with the union of the four crosses.
pub fn attended_iou(attended: &[bool]) -> f32 {
    let crosses = cross_mask();
    let inter = attended.iter().zip(&crosses).filter(|(a, c)| **a && **c).count();
    let union = attended.iter().zip(&crosses).filter(|(a, c)| **a || **c).count();
    if union == 0 {
        0.0
    } else {
        inter as f32 / union as f32
    }
}

/// Share of bar pixels (off the crosses) whose reconstruction is within tolerance of 1.
fn distractor_attended(data: &CrossData, recon: ArrayView2<f32>) -> f32 {
    let on_cross = cross_mask();
    let (mut hit, mut total) = (0usize, 0usize);
    for (i, bar) in data.bars.iter().enumerate() {
        for &p in bar.iter().filter(|&&p| !on_cross[p]) {
            total += 1;
            if (recon[[i, p]] - data.images[[i, p]]).abs() <= DISTRACTOR_TOLERANCE {
                hit += 1;
            }
        }
    }
    if total == 0 {
        0.0
    } else {
        hit as f32 / total as f32
    }
}

fn accuracy(logits: ArrayView2<f32>, places: &[usize]) -> f32 {
    let correct = logits
        .outer_iter()
        .zip(places)
        .filter(|(row, &p)| row.iter().enumerate().max_by(|a, b| a.1.total_cmp(b.1)).map(|(i, _)| i) == Some(p))
        .count();
    correct as f32 / places.len().max(1) as f32
}

#[derive(Clone, Debug, PartialEq)]
pub struct MethodResult {
    pub accuracy: f32,
    pub attended: Vec<bool>,
    pub attended_iou: f32,
    pub distractor_attended: f32,
}

fn score(test: &CrossData, logits: Option<ArrayView2<f32>>, recon: ArrayView2<f32>) -> MethodResult {
    let attended: Vec<bool> = explained_variance(test.images.view(), recon).iter().map(|&r2| r2 >= ATTENDED_R2).collect();
    MethodResult {
        accuracy: logits.map_or(f32::NAN, |l| accuracy(l, &test.places)),
        attended_iou: attended_iou(&attended),
        distractor_attended: distractor_attended(test, recon),
        attended,
    }
}

#[derive(Clone, Debug)]
pub struct CrossReport {
    pub seed: u64,
    pub plain: MethodResult,
    pub modified_irre: MethodResult,
    pub irre: MethodResult,
    pub autoencoder: MethodResult,
}

/// Both variants end to end.
pub fn run(seed: u64, samples: usize) -> Result<CrossReport, TaskError> {
    let held_out = (samples / 4).max(50);
    let plain = {
        let (train, test) = (CrossData::generate(samples, false, seed), CrossData::generate(held_out, false, seed ^ 0x7e57));
        let (task, head) = train_modified_irre(&train, seed)?;
        let hidden = task.net.prefix(1)?.forward_batch(test.images.view());
        score(&test, Some(task.net.forward_batch(test.images.view()).view()), head.forward_batch(hidden.view()).view())
    };
    let (train, test) =
        (CrossData::generate(samples, true, seed + 100), CrossData::generate(held_out, true, (seed + 100) ^ 0x7e57));
    let modified_irre = {
        let (task, head) = train_modified_irre(&train, seed)?;
        let hidden = task.net.prefix(1)?.forward_batch(test.images.view());
        score(&test, Some(task.net.forward_batch(test.images.view()).view()), head.forward_batch(hidden.view()).view())
    };
    let irre = {
        let out = train_irre(&train, seed)?.forward_batch(test.images.view());
        score(&test, Some(out.slice(s![.., ..PLACES.len()])), out.slice(s![.., PLACES.len()..]))
    };
    let autoencoder = {
        let out = train_autoencoder(&train, seed)?.forward_batch(test.images.view());
        score(&test, None, out.view())
    };
    Ok(CrossReport { seed, plain, modified_irre, irre, autoencoder })
}

pub fn eval(args: &EvalArgs) -> Result<(), TaskError> {
    if args.samples < 20 {
        return Err(TaskError::argument("--samples", "at least 20"));
    }
    let r = run(args.seed, args.samples)?;
    if let Some(dir) = &args.out {
        for (name, m) in [
            ("attended", &r.plain),
            ("distractor-modified-irre", &r.modified_irre),
            ("distractor-irre", &r.irre),
            ("distractor-autoencoder", &r.autoencoder),
        ] {
            let map: Vec<f32> = m.attended.iter().map(|&a| if a { 1.0 } else { 0.0 }).collect();
            write_grey_png(&dir.join(format!("{name}.png")), &map, SIDE, SIDE, 20)?;
        }
        let example = CrossData::generate(1, true, r.seed);
        write_grey_png(&dir.join("example-input.png"), example.images.as_slice().unwrap_or(&[]), SIDE, SIDE, 20)?;
    }
    let method = |m: &MethodResult| json!({"accuracy": finite(m.accuracy), "attended_iou": m.attended_iou, "distractor_attended": m.distractor_attended});
    if args.json {
        print_json(&json!({
            "task": "cross",
            "seed": r.seed,
            "accuracy": r.plain.accuracy,
            "attended_iou": r.plain.attended_iou,
            "matching_rule": format!("pixel attended when reconstruction R^2 over held-out images >= {ATTENDED_R2}"),
            "distractor": {
                "modified_irre": method(&r.modified_irre),
                "irre": method(&r.irre),
                "autoencoder": method(&r.autoencoder),
            }
        }));
    } else {
        println!(
            "cross, seed {}: task accuracy {:.3}, attended IoU with the crosses {:.3}",
            r.seed, r.plain.accuracy, r.plain.attended_iou
        );
        println!("attended pixels (# = attended, + = cross not attended, . = neither):");
        print_map(&r.plain.attended);
        println!("\nwith a bar distractor in every image:");
        println!("{:<16} {:>9} {:>13} {:>20}", "method", "accuracy", "attended IoU", "distractor attended");
        for (name, m) in [("modified IRRE", &r.modified_irre), ("IRRE", &r.irre), ("autoencoder", &r.autoencoder)] {
            let acc = if m.accuracy.is_nan() { "-".to_string() } else { format!("{:.3}", m.accuracy) };
            println!("{name:<16} {acc:>9} {:>13.3} {:>20.3}", m.attended_iou, m.distractor_attended);
        }
    }
    Ok(())
}

fn finite(v: f32) -> serde_json::Value {
    if v.is_finite() {
        json!(v)
    } else {
        serde_json::Value::Null
    }
}

fn print_map(attended: &[bool]) {
    let crosses = cross_mask();
    for row in 0..SIDE {
        let line: String = (0..SIDE)
            .map(|col| match (attended[row * SIDE + col], crosses[row * SIDE + col]) {
                (true, _) => '#',
                (false, true) => '+',
                _ => '.',
            })
            .collect();
        println!("  {line}");
    }
}

/// A servable cross model: reconstruction head as the expectation, observe role, fault score
/// calibrated on the held-out mean difference.
pub fn build_model(seed: u64) -> Result<Model, TaskError> {
    let train = CrossData::generate(2000, false, seed);
    let valid = CrossData::generate(500, false, seed ^ 0x7e57);
    let (task, head) = train_modified_irre(&train, seed)?;
    let hidden = task.net.prefix(1)?.forward_batch(valid.images.view());
    let recon = head.forward_batch(hidden.view());
    let calibration = Calibration::from_normal(
        recon.outer_iter().zip(valid.images.outer_iter()).map(|(r, x)| (&r - &x).mapv(f32::abs).mean().unwrap_or(0.0)),
    );
    let input = Input::new(Shape::new(SIDE, SIDE)?, InputRange::UNIT, mean_background(train.images.view()))?;
    let learned = Learned::new(task, Expectation::TaskHidden { head }, calibration)?;
    Ok(Model::new("cross", input, Role::Observe(Observe::new(learned)))?)
}

pub fn train(args: &TrainArgs) -> Result<(), TaskError> {
    let model = build_model(args.seed)?;
    crate::modelfile::save(&ModelFile { kind: ModelKind::Cross, model }, &args.out)?;
    eprintln!("wrote {}", args.out.display());
    Ok(())
}
