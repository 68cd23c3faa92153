//! Baseline against attention: the same recipe with and without filtering, scored by the mean
//! absolute error of the marking's position (pixels of the 32-wide image).

use std::path::Path;
use std::time::Instant;

use super::data::{self, LaneSequence};
use super::model::mean_abs_error;
use super::road::{generate, Distractor, Scene};
use super::train::{train, Recipe, Trained};
use crate::tasks::TaskError;

/// How much data one generated seed uses.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Size {
    pub train_sequences: usize,
    pub valid_sequences: usize,
    pub test_sequences: usize,
    pub frames: usize,
}

impl Size {
    /// The paper's scale: 1200 training frames (40 sequences of 30), 300 validation frames,
    /// 600 test frames per test scene.
    pub const FULL: Size = Size { train_sequences: 40, valid_sequences: 10, test_sequences: 20, frames: 30 };
}

/// Mean absolute errors of the two models on one test set.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Comparison {
    pub baseline: f32,
    pub attention: f32,
}

impl Comparison {
    pub fn improvement(&self) -> f32 {
        1.0 - self.attention / self.baseline
    }

    pub fn mean(items: impl IntoIterator<Item = Comparison>) -> Comparison {
        let (mut b, mut a, mut n) = (0.0, 0.0, 0usize);
        for c in items {
            b += c.baseline;
            a += c.attention;
            n += 1;
        }
        let n = n.max(1) as f32;
        Comparison { baseline: b / n, attention: a / n }
    }
}

pub struct Pair {
    pub baseline: Trained,
    pub attention: Trained,
    /// Wall time to train the attention model (seconds).
    pub attention_seconds: f64,
}

/// Trains both models on the same data and seed: `attention`, and the same recipe without
/// filtering as the baseline.
pub fn train_pair(train_set: &[LaneSequence], valid: &[LaneSequence], attention: &Recipe, seed: u64) -> Result<Pair, TaskError> {
    let baseline = train(train_set, valid, &Recipe { gain: 0.0, ..attention.clone() }, seed)?;
    let start = Instant::now();
    let attention = train(train_set, valid, attention, seed)?;
    Ok(Pair { baseline, attention, attention_seconds: start.elapsed().as_secs_f64() })
}

pub fn compare(pair: &Pair, test: &[LaneSequence]) -> Result<Comparison, TaskError> {
    Ok(Comparison {
        baseline: mean_abs_error(&pair.baseline.model, test)?.0,
        attention: mean_abs_error(&pair.attention.model, test)?.0,
    })
}

pub struct SeedReport {
    pub seed: u64,
    /// On the test scene with every distractor.
    pub all: Comparison,
    /// Each distractor alone, then the clean road (`None`).
    pub per_distractor: Vec<(Option<Distractor>, Comparison)>,
    pub baseline_rounds: Vec<f32>,
    pub attention_rounds: Vec<f32>,
    pub attention_seconds: f64,
}

/// Data seeds for training, validation and test differ from each other for every model seed.
fn data_seed(seed: u64, split: u64) -> u64 {
    seed.wrapping_mul(10).wrapping_add(split)
}

/// Training and validation sequences of generated seed `seed` (training scene).
pub fn generated_training(seed: u64, size: Size) -> (Vec<LaneSequence>, Vec<LaneSequence>) {
    let scene = Scene::training();
    (
        generate(&scene, size.train_sequences, size.frames, data_seed(seed, 1)),
        generate(&scene, size.valid_sequences, size.frames, data_seed(seed, 2)),
    )
}

pub fn run_seed(seed: u64, size: Size, recipe: &Recipe) -> Result<SeedReport, TaskError> {
    let (train_set, valid) = generated_training(seed, size);
    let pair = train_pair(&train_set, &valid, recipe, seed)?;
    let test = |scene: &Scene| generate(scene, size.test_sequences, size.frames, data_seed(seed, 3));
    let all = compare(&pair, &test(&Scene::test()))?;
    let mut per_distractor = Vec::new();
    for d in Distractor::ALL.into_iter().map(Some).chain([None]) {
        let scene = d.map_or_else(Scene::clean, Scene::only);
        per_distractor.push((d, compare(&pair, &test(&scene))?));
    }
    Ok(SeedReport {
        seed,
        all,
        per_distractor,
        baseline_rounds: pair.baseline.validation_mae,
        attention_rounds: pair.attention.validation_mae,
        attention_seconds: pair.attention_seconds,
    })
}

/// User data: both models trained on `train_dir` (its last fifth of every sequence validates),
/// scored on `test_dir`. Also returns the number of labelled test frames.
pub fn run_user(train_dir: &Path, test_dir: &Path, seed: u64, recipe: &Recipe) -> Result<(Comparison, usize), TaskError> {
    let (train_set, valid) = data::split_for_validation(data::load(train_dir)?);
    let test = data::load(test_dir)?;
    let pair = train_pair(&train_set, &valid, recipe, seed)?;
    Ok((compare(&pair, &test)?, test.iter().map(LaneSequence::labelled).sum()))
}
