//! Hand tracking on users' frames: `frames/` plus `labels.csv` (`frame,x,y` as fractions of
//! width and height, optionally `other_x,other_y` for the other hand).

use std::collections::BTreeMap;
use std::path::Path;

use super::eval::{score, Counts, Scored};
use super::scene::{Hand, SIDE};
use super::track::Method;
use super::train::{build_model, train_task, Examples};
use crate::dataset::{fraction_to_pixel, load_frames, FrameSet};
use crate::filter::{InputRange, Model, Shape};
use crate::tasks::TaskError;

/// One labelled run of frames: inputs, target and (optional) other hand in pixels.
pub struct Labelled {
    pub frames: Vec<Vec<f32>>,
    pub target: Vec<(f32, f32)>,
    pub other: Vec<Option<(f32, f32)>>,
}

/// Loads `dir` as 48×48 inputs in [0, 1]. With `raw`, frames are camera images and are turned
/// into differences of consecutive frames (the first frame of each sequence is dropped).
/// Frames without a full `x,y` label end a labelled run; runs of one frame are skipped.
pub fn load(dir: &Path, raw: bool) -> Result<Vec<Labelled>, TaskError> {
    let shape = Shape::new(SIDE, SIDE)?;
    let set: FrameSet = load_frames(dir, shape, InputRange::UNIT, &["x", "y", "other_x?", "other_y?"])?;
    let mut runs = Vec::new();
    for seq in set.sequences {
        let inputs: Vec<Vec<f32>> = if raw {
            seq.inputs.windows(2).map(|w| w[1].iter().zip(&w[0]).map(|(a, b)| (a - b).abs()).collect()).collect()
        } else {
            seq.inputs.clone()
        };
        let labels = if raw { seq.labels.get(1..).unwrap_or(&[]) } else { &seq.labels[..] };
        let mut run = Labelled { frames: Vec::new(), target: Vec::new(), other: Vec::new() };
        for (input, label) in inputs.into_iter().zip(labels) {
            let parsed = label.as_ref().filter(|l| l.len() == 4 && l[0].is_finite() && l[1].is_finite());
            match parsed {
                Some(l) => {
                    run.frames.push(input);
                    run.target.push((fraction_to_pixel(l[0], SIDE), fraction_to_pixel(l[1], SIDE)));
                    run.other.push(
                        (l[2].is_finite() && l[3].is_finite())
                            .then(|| (fraction_to_pixel(l[2], SIDE), fraction_to_pixel(l[3], SIDE))),
                    );
                }
                None => push_run(&mut runs, &mut run),
            }
        }
        push_run(&mut runs, &mut run);
    }
    Ok(runs)
}

fn push_run(runs: &mut Vec<Labelled>, run: &mut Labelled) {
    let done = std::mem::replace(run, Labelled { frames: Vec::new(), target: Vec::new(), other: Vec::new() });
    if done.frames.len() > 1 {
        runs.push(done);
    }
}

/// Trains on `train`'s labelled frames (calibrating the fit error on its last fifth), scores
/// each method on `test`'s runs for the user's target `hand`. One network, so the expectation
/// methods track that hand alone (both hands at once needs both hands' labels to train on).
pub fn run(train: &Path, test: &Path, hand: Hand, raw: bool, seed: u64, max_epochs: usize) -> Result<UserReport, TaskError> {
    let train_runs = load(train, raw)?;
    let test_runs = load(test, raw)?;
    let (mut rows, mut positions) = (Vec::new(), Vec::new());
    for run in &train_runs {
        rows.extend(run.frames.iter().cloned());
        positions.extend_from_slice(&run.target);
    }
    if rows.len() < 10 {
        let what = format!("labelled frames in {}", train.display());
        return Err(TaskError::TooFew { what, need: 10, got: rows.len() });
    }
    if test_runs.is_empty() {
        let what = format!("runs of two or more labelled frames in {}", test.display());
        return Err(TaskError::TooFew { what, need: 1, got: 0 });
    }
    let clean: Vec<Vec<f32>> = rows[rows.len() * 4 / 5..].to_vec();
    let task = train_task(&Examples::from_rows(rows, positions)?, max_epochs, seed)?;
    let model = build_model(&format!("hand-{}", hand.name()), task, clean)?;
    let mut counts = BTreeMap::new();
    for method in Method::ALL {
        let mut total = Counts::default();
        for run in &test_runs {
            let data = Scored { frames: &run.frames, target: run.target.clone(), other: run.other.clone() };
            let (c, _) = score(&model, method, &data, hand)?;
            total.merge(&c);
        }
        counts.insert((method.name(), hand.name()), total);
    }
    Ok(UserReport { model, counts, test_runs: test_runs.len() })
}

pub struct UserReport {
    pub model: Model,
    pub counts: BTreeMap<(&'static str, &'static str), Counts>,
    pub test_runs: usize,
}
