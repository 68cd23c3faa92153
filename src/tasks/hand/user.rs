//! Hand tracking on users' frames: `frames/` plus `labels.csv` (`frame,x,y` as fractions of
//! width and height, optionally `other_x,other_y` for the other hand).

use std::collections::BTreeMap;
use std::path::Path;

use super::eval::{judge, score, Counts, Row, Scored};
use super::scene::{Hand, SIDE};
use super::track::{pair_model, track_both, Method};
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

/// One hand's labelled frames in `runs`, with its positions: the target's (`own`), or the
/// other hand's where known.
fn labelled_frames(runs: &[Labelled], own: bool) -> impl Iterator<Item = (&Vec<f32>, (f32, f32))> {
    runs.iter().flat_map(move |run| {
        run.frames.iter().enumerate().filter_map(move |(t, frame)| {
            let at = if own { Some(run.target[t]) } else { run.other[t] };
            at.map(|p| (frame, p))
        })
    })
}

/// [`labelled_frames`] as training rows and positions.
fn examples_of(runs: &[Labelled], own: bool) -> (Vec<Vec<f32>>, Vec<(f32, f32)>) {
    labelled_frames(runs, own).map(|(frame, p)| (frame.clone(), p)).unzip()
}

/// Trains one hand's served model on `runs` (the target hand's labels with `own`, else the
/// other hand's): the generated recipe's network and masked copies, the fit error calibrated
/// on the last fifth of those frames.
fn train_one(runs: &[Labelled], own: bool, hand: Hand, seed: u64, max_epochs: usize, dir: &Path) -> Result<Model, TaskError> {
    let (rows, positions) = examples_of(runs, own);
    if rows.len() < MIN_FRAMES {
        let column = if own { "x,y" } else { "other_x,other_y" };
        let what = format!("frames labelled with the {} hand's {column} in {}", hand.name(), dir.display());
        return Err(TaskError::TooFew { what, need: MIN_FRAMES, got: rows.len() });
    }
    let clean: Vec<Vec<f32>> = rows[rows.len() * 4 / 5..].to_vec();
    let task = train_task(&Examples::from_rows(rows, positions)?, max_epochs, seed)?;
    build_model(&format!("hand-{}", hand.name()), task, clean)
}

/// The other hand.
fn opposite(hand: Hand) -> Hand {
    match hand {
        Hand::Left => Hand::Right,
        Hand::Right => Hand::Left,
    }
}

/// Both hands' models, `[left, right]`: `x,y` label `hand`, `other_x,other_y` the other one.
fn train_both(runs: &[Labelled], hand: Hand, seed: u64, max_epochs: usize, dir: &Path) -> Result<[Model; 2], TaskError> {
    let own = train_one(runs, true, hand, seed, max_epochs, dir)?;
    let other = train_one(runs, false, opposite(hand), seed, max_epochs, dir)?;
    Ok(match hand {
        Hand::Left => [own, other],
        Hand::Right => [other, own],
    })
}

/// `expectd train hand --data DIR`: the model that follows `hand` (`None`: both at once, the
/// served pair named `hands`, right hand first) trained on a user's labelled frames.
pub fn train_model(
    dir: &Path,
    hand: Option<Hand>,
    target: Hand,
    raw: bool,
    seed: u64,
    max_epochs: usize,
) -> Result<Model, TaskError> {
    let runs = load(dir, raw)?;
    match hand {
        Some(h) => {
            let model = train_one(&runs, h == target, h, seed, max_epochs, dir)?;
            let (_, input, role) = model.into_parts();
            Ok(Model::new("hand", input, role)?)
        }
        None => {
            let [left, right] = train_both(&runs, target, seed, max_epochs, dir)?;
            Ok(pair_model("hands", &right, &left)?)
        }
    }
}

/// Trains on `train`'s labelled frames and scores each method on `test`'s runs for the user's
/// target `hand`. When both folders label the other hand too (`other_x,other_y`), the other
/// hand is scored the same way, and both hands at once through the served pair, on the test
/// runs whose every frame has both labels.
pub fn run(train: &Path, test: &Path, hand: Hand, raw: bool, seed: u64, max_epochs: usize) -> Result<UserReport, TaskError> {
    let train_runs = load(train, raw)?;
    let test_runs = load(test, raw)?;
    if test_runs.is_empty() {
        let what = format!("runs of two or more labelled frames in {}", test.display());
        return Err(TaskError::TooFew { what, need: 1, got: 0 });
    }
    let own = |r: &Labelled| -> Vec<Option<(f32, f32)>> { r.target.iter().map(|&p| Some(p)).collect() };
    let targets: Vec<Scored> =
        test_runs.iter().map(|r| Scored { frames: &r.frames, target: r.target.clone(), other: r.other.clone() }).collect();
    // The runs with both hands known on every frame, seen from the other hand.
    let both: Vec<(usize, Scored)> = test_runs
        .iter()
        .enumerate()
        .filter(|(_, r)| r.other.iter().all(Option::is_some))
        .map(|(i, r)| (i, Scored { frames: &r.frames, target: r.other.iter().flatten().copied().collect(), other: own(r) }))
        .collect();
    let mut counts = BTreeMap::new();
    let mut score_all = |model: &Model, hand: Hand, runs: &mut dyn Iterator<Item = &Scored>| -> Result<(), TaskError> {
        let runs: Vec<&Scored> = runs.collect();
        for method in Method::ALL {
            let mut total = Counts::default();
            for data in &runs {
                total.merge(&score(model, method, data, hand)?.0);
            }
            counts.insert((method.name(), hand.name()), total);
        }
        Ok(())
    };
    // Counted, not copied: the other hand's frames are only gathered if its network is trained.
    if both.is_empty() || labelled_frames(&train_runs, false).count() < MIN_FRAMES {
        let model = train_one(&train_runs, true, hand, seed, max_epochs, train)?;
        score_all(&model, hand, &mut targets.iter())?;
        return Ok(UserReport { counts, test_runs: test_runs.len(), pair_runs: 0 });
    }
    let [left, right] = train_both(&train_runs, hand, seed, max_epochs, train)?;
    let of = |h: Hand| if h == Hand::Right { &right } else { &left };
    let other = opposite(hand);
    score_all(of(hand), hand, &mut targets.iter())?;
    score_all(of(other), other, &mut both.iter().map(|(_, s)| s))?;
    let pair = pair_model("hands", &right, &left)?;
    let joint = Row { method: Method::Expectation, joint: true }.name();
    for (i, seen_from_other) in &both {
        let seen_from_target = &targets[*i];
        let [on_left, on_right] = match hand {
            Hand::Left => [seen_from_target, seen_from_other],
            Hand::Right => [seen_from_other, seen_from_target],
        };
        let estimates = track_both(&pair, seen_from_target.frames, [on_left.target[0], on_right.target[0]])?;
        for (h, data, e) in [(Hand::Left, on_left, &estimates[0]), (Hand::Right, on_right, &estimates[1])] {
            counts.entry((joint, h.name())).or_default().merge(&judge(of(h), e, data, h).0);
        }
    }
    Ok(UserReport { counts, test_runs: test_runs.len(), pair_runs: both.len() })
}

/// Fewer labelled frames than this cannot train a hand's network.
const MIN_FRAMES: usize = 10;

pub struct UserReport {
    pub counts: BTreeMap<(&'static str, &'static str), Counts>,
    pub test_runs: usize,
    /// Test runs with both hands labelled on every frame: what the served pair was scored on
    /// (0: the other hand is not labelled, in the training or the test folder).
    pub pair_runs: usize,
}
