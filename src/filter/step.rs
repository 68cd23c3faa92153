use super::readout::fit_gaussian;
use super::{Avoid, Expectation, Model, Readout, Role, Track};
use crate::net::{softmax_in_place, Network};

/// What a stream carries from one frame to the next.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct StreamState {
    /// What the expectation of the next frame is made from: the task network's hidden units
    /// (a task-hidden head) or the frame fed to the predictor. `None` on a stream's first frame
    /// (or after a gap). The expectation itself is made when the next frame arrives: for a lane
    /// stream this holds its 12 hidden units instead of a 960-pixel picture, and costs the same head pass.
    pub basis: Option<Box<[f32]>>,
    /// Last known position, for the saliency role.
    pub track: Option<Track>,
}

/// The expectation a stream in `state` holds for its next frame: the model's head or predictor
/// applied to the state's basis. `None` without a basis, or when the basis does not fit the
/// model (state carried over from another model).
pub fn expectation(model: &Model, state: &StreamState) -> Option<Vec<f32>> {
    let basis = state.basis.as_deref()?;
    expectation_net(model).filter(|net| net.input_len() == basis.len()).map(|net| net.forward_vec(basis))
}

/// Whether `basis` is the width `model` makes its expectation from (a restored state may not be).
pub fn basis_fits(model: &Model, basis: &[f32]) -> bool {
    expectation_net(model).is_some_and(|net| net.input_len() == basis.len())
}

/// The network that turns a state's basis into an expectation of a whole frame.
fn expectation_net(model: &Model) -> Option<&Network> {
    let net = match &model.expectation {
        Expectation::TaskHidden { head } => head,
        Expectation::Predictor { net } => net,
        Expectation::APriori => return None,
    };
    (net.output_len() == model.shape.len()).then_some(net)
}

/// The task network's answer for one frame.
#[derive(Clone, Debug, PartialEq)]
pub enum TaskOutput {
    /// `probabilities` follow the readout's labels.
    Class { index: usize, probabilities: Vec<f32> },
    /// One position (pixels) and fit error per readout axis, and the raw output units.
    Position { values: Vec<f32>, fit_errors: Vec<f32>, units: Vec<f32> },
    /// `fault_type` indexes the detector's fault types; `None` is normal.
    Fault { fault_type: Option<usize>, probabilities: Vec<f32> },
    /// The model has no task network and no detector (an unlabelled trace model).
    None,
}

#[derive(Clone, Debug, PartialEq)]
pub struct StepResult {
    pub output: TaskOutput,
    /// The expectation used for this frame (for saliency: the salient mask).
    pub expectation: Option<Vec<f32>>,
    /// `|frame − expected|`, per input (for saliency: what the mask removed).
    pub difference: Option<Vec<f32>>,
    /// What the task network saw, when the role changes the input.
    pub filtered: Option<Vec<f32>>,
    /// In [0, 1]: the detector's probability of fault, or the calibrated tail probability of
    /// the frame's statistic on fault-free data (0 without a calibration or an expectation).
    pub fault_score: f32,
}

/// A step's result and the stream's state for the next frame.
#[derive(Clone, Debug, PartialEq)]
pub struct Step {
    pub result: StepResult,
    pub state: StreamState,
}

#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum FrameError {
    #[error("{model} expects {expected} values, got {got}")]
    Length { model: String, expected: usize, got: usize },
    #[error("value {index} is not a finite number")]
    NotFinite { index: usize },
}

/// One frame through the model: a pure function of the model, the stream's state and the frame.
pub fn step(model: &Model, state: &StreamState, frame: &[f32]) -> Result<Step, FrameError> {
    step_avoiding(model, state, frame, None)
}

/// [`step`], with a saliency model's region giving up the side of another target's track
/// (`avoid`; ignored by the other roles).
pub fn step_avoiding(model: &Model, state: &StreamState, frame: &[f32], avoid: Option<&Avoid>) -> Result<Step, FrameError> {
    let n = model.shape.len();
    if frame.len() != n {
        return Err(FrameError::Length { model: model.name.clone(), expected: n, got: frame.len() });
    }
    if !all_finite(frame) {
        let index = frame.iter().position(|v| !v.is_finite()).unwrap_or(0);
        return Err(FrameError::NotFinite { index });
    }
    let expected = expectation(model, state);
    let difference = expected.as_deref().map(|e| abs_difference(frame, e));

    match &model.role {
        Role::Emphasize { detector, residual_spread } => {
            let judge = super::emphasize::Judge { detector: detector.as_ref(), residual_spread: residual_spread.as_deref() };
            Ok(super::emphasize::step(model, state, frame, expected, difference, judge))
        }
        Role::Deemphasize { gain } => {
            let filtered = difference.as_ref().map(|d| deemphasized(frame, d, &model.background, *gain));
            Ok(learned(model, frame, expected, difference, filtered))
        }
        Role::Observe => Ok(learned(model, frame, expected, difference, None)),
        Role::Saliency(saliency) => Ok(super::saliency::step(model, state, frame, saliency, avoid)),
    }
}

// The per-input passes of a step, compiled for the same CPU levels as the layer kernels (one
// value at a time, so every version gives the same result); at the default SSE2 level they were
// a tenth of a lane step.

/// Whether every value is finite: a branch-free pass; the index of a bad value is looked for
/// only when there is one.
#[multiversion::multiversion(targets("x86_64+avx512f", "x86_64+avx2", "x86_64+sse4.1"))]
fn all_finite(frame: &[f32]) -> bool {
    frame.iter().fold(true, |ok, v| ok & v.is_finite())
}

/// `|x − e|` per input.
#[multiversion::multiversion(targets("x86_64+avx512f", "x86_64+avx2", "x86_64+sse4.1"))]
fn abs_difference(frame: &[f32], expected: &[f32]) -> Vec<f32> {
    frame.iter().zip(expected).map(|(x, e)| (x - e).abs()).collect()
}

/// De-emphasis: `x + min(1, gain·d)·(background − x)` per input.
#[multiversion::multiversion(targets("x86_64+avx512f", "x86_64+avx2", "x86_64+sse4.1"))]
fn deemphasized(frame: &[f32], difference: &[f32], background: &[f32], gain: f32) -> Vec<f32> {
    frame.iter().zip(difference).zip(background).map(|((&x, &d), &b)| x + (gain * d).min(1.0) * (b - x)).collect()
}

/// Task network output and hidden units for one input.
pub(super) fn run_task(model: &Model, input: &[f32]) -> (Vec<f32>, Option<Vec<f32>>) {
    let Some(task) = &model.task else { return (Vec::new(), None) };
    let mut hidden = None;
    let mut a: Option<Vec<f32>> = None;
    for (i, layer) in task.net.layers().iter().enumerate() {
        let next = layer.forward_vec(a.as_deref().unwrap_or(input));
        if i + 1 == task.hidden_layers {
            hidden = Some(next.clone());
        }
        a = Some(next);
    }
    (a.unwrap_or_else(|| input.to_vec()), hidden)
}

pub(super) fn read(model: &Model, units: Vec<f32>) -> TaskOutput {
    match model.task.as_ref().map(|t| &t.readout) {
        Some(Readout::Classes { .. }) => {
            let mut probabilities = units;
            softmax_in_place(&mut probabilities);
            let index = argmax(&probabilities);
            TaskOutput::Class { index, probabilities }
        }
        Some(Readout::Gaussian { axes }) => {
            let mut values = Vec::with_capacity(axes.len());
            let mut fit_errors = Vec::with_capacity(axes.len());
            let mut offset = 0;
            for axis in axes {
                let fit = fit_gaussian(&units[offset..offset + axis.units]);
                let scale = if axis.units > 1 { (axis.pixels as f32 - 1.0) / (axis.units as f32 - 1.0) } else { 0.0 };
                values.push(fit.center * scale);
                fit_errors.push(fit.error);
                offset += axis.units;
            }
            TaskOutput::Position { values, fit_errors, units }
        }
        None => TaskOutput::None,
    }
}

pub(super) fn argmax(values: &[f32]) -> usize {
    values.iter().enumerate().max_by(|a, b| a.1.total_cmp(b.1)).map_or(0, |(i, _)| i)
}

pub(super) fn mean(values: &[f32]) -> f32 {
    crate::net::sum(values) / values.len().max(1) as f32
}

pub(super) fn calibrated(model: &Model, statistic: Option<f32>) -> f32 {
    match (&model.calibration, statistic) {
        (Some(c), Some(s)) => c.score(s),
        _ => 0.0,
    }
}

/// Learned expectation from the task network's hidden units (de-emphasise and observe roles).
fn learned(
    model: &Model,
    frame: &[f32],
    expected: Option<Vec<f32>>,
    difference: Option<Vec<f32>>,
    filtered: Option<Vec<f32>>,
) -> Step {
    let (units, hidden) = run_task(model, filtered.as_deref().unwrap_or(frame));
    let basis = match (&model.expectation, hidden) {
        (Expectation::TaskHidden { .. }, Some(h)) => Some(h.into_boxed_slice()),
        (Expectation::Predictor { .. }, _) => Some(frame.into()),
        _ => None,
    };
    let fault_score = calibrated(model, difference.as_deref().map(mean));
    Step {
        result: StepResult { output: read(model, units), expectation: expected, difference, filtered, fault_score },
        state: StreamState { basis, track: None },
    }
}
