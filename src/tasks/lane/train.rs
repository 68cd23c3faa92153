//! The training recipe, with the paper's filtering feedback: train the tracker, fit the
//! expectation head, run the training and validation sequences through `filter::step` with that
//! model, and retrain on what the model let through, until the validation error (with filtering,
//! as at run time) stops improving.

use ndarray::Array2;

use super::data::LaneSequence;
use super::model::{assemble, mean_abs_error, run, task_net};
use super::road::COLS;
use crate::filter::readout::gaussian_target;
use crate::filter::{fit_expectation_head, Calibration, Model, Surprise, TaskNet};
use crate::net::{fit, Loss, Network, Optimizer, Samples, TrainConfig};
use crate::tasks::TaskError;

/// Hidden tanh units. They are trained on task error only, so they carry what the tracker needs,
/// and the expectation head, linear in them, can draw only that: fewer units leave less room for
/// cars, reflections and extra markings in the expectation. Chosen on development seeds 90–99
/// and checked on 80–89 (same-size baseline each time): improvement 0.34 with 8 units, 0.43 and
/// 0.37 with 12, 0.40 with 16, 0.37 and 0.37 with 32. With 8 the expectation is a smear a few
/// columns wide and filtering eats the marking's own edges. 32 units track better in absolute
/// terms (attention 1.06 against 1.21 px on seeds 90–99, and the baseline likewise), but gain
/// no more from the expectation, and a step costs ~2·960·H multiply-adds: 12 units meet issue
/// 7's 3 µs step, 32 do not.
pub const HIDDEN: usize = 12;

/// De-emphasis gain `k` in `min(1, k·d)`. The marking is ≈ 0.8 above the road, so a surprise
/// of its size (a car, an extra marking where none was expected) loses ≈ 80%, while the
/// road's texture and noise (d ≲ 0.2) keep ≥ 80% of their value. Larger gains (1.5, 2.5) also
/// remove the leading edge of a marking that moved more than expected, and lose on half the
/// development seeds; smaller ones (0.6, 0.7) remove too little of the distractors. Rechecked at
/// 12 hidden units on seeds 90–99: 0.8 gave 0.34 against 1.0's 0.43 (and 1.25 at 16 units 0.36
/// against 1.0's 0.40).
pub const GAIN: f32 = 1.0;

/// How the filter measures surprise: against the expectations of the last two frames (a pixel
/// is dimmed only if neither expected it), darker-than-expected counting double. With the last
/// frame alone, a tracker that jumps onto a road edge's bright lip for one frame makes the next
/// expectation draw the marking there; the real marking is then the surprise and is dimmed, and
/// the tracker stays on the lip. The second-last frame's expectation still has the marking in
/// its place, so it is not dimmed and the tracker can come back, while an extra marking or a
/// car, filtered from its first frame on, is in neither expectation. Counting darker surprises
/// double pulls the dark far side of a road edge fully to grey. Chosen on development seeds
/// (improvement; last frame / last two / last two with darker ×2): 90–99 0.409 / 0.463 / 0.477,
/// 80–89 0.337 / 0.385 / 0.426, 70–79 0.391 / 0.445 / 0.480; then confirmed on 60–69 0.356 /
/// 0.405 / 0.431 and 50–59 0.409 / 0.463 / 0.450. The second expectation costs one more head
/// pass per step.
pub const SURPRISE: Surprise = Surprise::LastTwo { darker: 2.0 };

#[derive(Clone, Debug, PartialEq)]
pub struct Recipe {
    pub hidden: usize,
    /// 0 gives the baseline: the same recipe, but the filter passes every frame unchanged.
    pub gain: f32,
    pub surprise: Surprise,
    /// Round 1 trains on the raw frames; each later one on the frames the previous round's
    /// model filtered.
    pub max_rounds: usize,
    /// Stop after this many rounds without a better validation error (the best round is kept).
    pub round_patience: usize,
    pub epochs: usize,
    pub patience: usize,
}

impl Recipe {
    pub fn attention() -> Self {
        Recipe { hidden: HIDDEN, gain: GAIN, surprise: SURPRISE, max_rounds: 8, round_patience: 3, epochs: 60, patience: 8 }
    }
}

pub struct Trained {
    pub model: Model,
    /// Validation mean absolute error (pixels) after each round, filtering as at run time.
    pub validation_mae: Vec<f32>,
}

fn config(loss: Loss, epochs: usize, patience: usize, seed: u64) -> TrainConfig {
    TrainConfig {
        optimizer: Optimizer::adam(0.005),
        batch_size: 32,
        max_epochs: epochs,
        patience,
        progress: None,
        ..TrainConfig::new(loss, seed)
    }
}

/// Rows of `inputs` (one list of frames per sequence) whose frame has a label, and their
/// Gaussian targets.
fn labelled_rows(sequences: &[LaneSequence], inputs: &[Vec<Vec<f32>>]) -> (Array2<f32>, Array2<f32>) {
    let mut x = Vec::new();
    let mut t = Vec::new();
    for (seq, frames) in sequences.iter().zip(inputs) {
        for (frame, label) in frames.iter().zip(&seq.labels) {
            if let Some(c) = label {
                x.extend_from_slice(frame);
                t.extend(gaussian_target(COLS, *c));
            }
        }
    }
    (to_array(x, inputs), to_array(t, &[vec![vec![0.0; COLS]]]))
}

/// (what the tracker saw at t, the raw frame at t + 1) for every consecutive pair.
fn next_frame_pairs(sequences: &[LaneSequence], inputs: &[Vec<Vec<f32>>]) -> (Array2<f32>, Array2<f32>) {
    let mut x = Vec::new();
    let mut t = Vec::new();
    for (seq, frames) in sequences.iter().zip(inputs) {
        for (seen, next) in frames.iter().zip(seq.frames.iter().skip(1)) {
            x.extend_from_slice(seen);
            t.extend_from_slice(next);
        }
    }
    (to_array(x, inputs), to_array(t, inputs))
}

/// Rows of the width of the first frame in `like`.
fn to_array(values: Vec<f32>, like: &[Vec<Vec<f32>>]) -> Array2<f32> {
    let width = like.iter().flatten().next().map_or(1, Vec::len).max(1);
    Array2::from_shape_vec((values.len() / width, width), values).unwrap_or_else(|_| Array2::zeros((0, width)))
}

/// Trains a lane model on `train`, choosing when to stop on `valid`.
pub fn train(train: &[LaneSequence], valid: &[LaneSequence], recipe: &Recipe, seed: u64) -> Result<Trained, TaskError> {
    if train.iter().map(LaneSequence::labelled).sum::<usize>() == 0
        || valid.iter().map(LaneSequence::labelled).sum::<usize>() == 0
    {
        return Err(TaskError::Degenerate(
            "lane training needs labelled frames in both the training and the validation sequences",
        ));
    }
    let mut task = task_net(recipe.hidden, seed);
    let mut train_inputs: Vec<Vec<Vec<f32>>> = train.iter().map(|s| s.frames.clone()).collect();
    let mut valid_inputs: Vec<Vec<Vec<f32>>> = valid.iter().map(|s| s.frames.clone()).collect();
    let mut validation_mae = Vec::new();
    let mut best: Option<(f32, TaskNet, Network, Vec<f32>)> = None;
    let mut since_best = 0;
    for round in 0..recipe.max_rounds as u64 {
        let (x, y) = labelled_rows(train, &train_inputs);
        let (vx, vy) = labelled_rows(valid, &valid_inputs);
        let round_seed = seed.wrapping_add(1 + 2 * round);
        fit(
            &mut task.net,
            Samples::new(x.view(), y.view()),
            Some(Samples::new(vx.view(), vy.view())),
            &config(Loss::MeanSquared, recipe.epochs, recipe.patience, round_seed),
        )?;
        let (hx, hy) = next_frame_pairs(train, &train_inputs);
        let (head, _) = fit_expectation_head(
            &task,
            hx.view(),
            hy.view(),
            &config(Loss::MeanSquared, recipe.epochs, recipe.patience, round_seed + 1),
        )?;
        let model = assemble(task.clone(), head.clone(), recipe.gain, recipe.surprise, None)?;
        let (mae, valid_runs) = mean_abs_error(&model, valid)?;
        validation_mae.push(mae);
        train_inputs = train.iter().map(|s| run(&model, s).map(|r| r.filtered)).collect::<Result<_, _>>()?;
        let differences = valid_runs.iter().flat_map(|r| r.mean_difference.iter().flatten().copied()).collect();
        valid_inputs = valid_runs.into_iter().map(|r| r.filtered).collect();
        if best.as_ref().is_some_and(|(b, ..)| mae >= *b) {
            since_best += 1;
            if since_best >= recipe.round_patience {
                break;
            }
        } else {
            since_best = 0;
            best = Some((mae, task.clone(), head, differences));
        }
    }
    let (_, task, head, differences) = best.ok_or(TaskError::Degenerate("lane training needs at least one round"))?;
    let model = assemble(task, head, recipe.gain, recipe.surprise, Calibration::from_normal(differences))?;
    Ok(Trained { model, validation_mae })
}
