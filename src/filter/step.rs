use super::readout::fit_gaussian;
use super::{Expectation, Model, PairState, PartnerResult, Readout, Role, Surprise, Track};
use crate::net::{softmax_in_place, Network};

/// What a stream carries from one frame to the next.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct StreamState {
    /// What the expectation of the next frame is made from: the task network's hidden units
    /// (a task-hidden head) or the frame fed to the predictor. `None` on a stream's first frame
    /// (or after a gap). The expectation itself is made when the next frame arrives: for a lane
    /// stream this holds hidden units instead of a 960-pixel picture, and costs the same head pass.
    /// With `Surprise::LastTwo` it holds the last frame's hidden units, then the second-last's.
    pub basis: Option<Box<[f32]>>,
    /// Last known position, for the saliency roles.
    pub track: Option<Track>,
    /// A pair model's second target (its track and the rules' counters).
    pub pair: Option<Box<PairState>>,
}

/// The expectation a stream in `state` holds for its next frame: the model's head or predictor
/// applied to the state's basis. `None` without a basis, or when the basis does not fit the
/// model (state carried over from another model).
pub fn expectation(model: &Model, state: &StreamState) -> Option<Vec<f32>> {
    let basis = state.basis.as_deref().filter(|b| basis_fits(model, b))?;
    let net = expectation_net(model)?;
    Some(net.forward_vec(&basis[..net.input_len()]))
}

/// The expectations made from the last and the second-last frame's hidden units, for a basis
/// that holds both; one pass over the head's weights.
fn two_expectations(model: &Model, state: &StreamState) -> Option<(Vec<f32>, Vec<f32>)> {
    let basis = state.basis.as_deref().filter(|b| basis_fits(model, b) && basis_views(model) == 2)?;
    let net = expectation_net(model)?;
    let (last, older) = basis.split_at(net.input_len());
    Some(net.forward_two(last, older))
}

/// Whether `basis` is the width `model` makes its expectation from (a restored state may not be).
pub fn basis_fits(model: &Model, basis: &[f32]) -> bool {
    expectation_net(model).is_some_and(|net| net.input_len() * basis_views(model) == basis.len())
}

/// How many frames' hidden units a state's basis holds.
fn basis_views(model: &Model) -> usize {
    match model.role {
        Role::Deemphasize { surprise: Surprise::LastTwo { .. }, .. } => 2,
        _ => 1,
    }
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

impl TaskOutput {
    /// A position's fit error on its worse axis (`None` for other outputs): how the saliency
    /// rules and the hand tracker judge a fit.
    pub fn worst_fit_error(&self) -> Option<f32> {
        match self {
            TaskOutput::Position { fit_errors, .. } => Some(fit_errors.iter().copied().fold(0.0, f32::max)),
            _ => None,
        }
    }
}

#[derive(Clone, Debug, PartialEq)]
pub struct StepResult {
    pub output: TaskOutput,
    /// The expectation used for this frame (for saliency: the salient mask).
    pub expectation: Option<Vec<f32>>,
    /// `|frame − expected|`, per input (for saliency: what the mask removed; for the two-frame
    /// surprise, the surprise as that rule measures it).
    pub difference: Option<Vec<f32>>,
    /// What the task network saw, when the role changes the input.
    pub filtered: Option<Vec<f32>>,
    /// In [0, 1]: the detector's probability of fault, or the calibrated tail probability of
    /// the frame's statistic on fault-free data (0 without a calibration or an expectation).
    pub fault_score: f32,
    /// Saliency roles: where the track is after this frame (what the next frame's region is
    /// centred on; the output's position is the network's fit through this frame's region).
    pub track: Option<Track>,
    /// A pair model's second target.
    pub partner: Option<Box<PartnerResult>>,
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
    let n = model.shape.len();
    if frame.len() != n {
        return Err(FrameError::Length { model: model.name.clone(), expected: n, got: frame.len() });
    }
    if !all_finite(frame) {
        let index = frame.iter().position(|v| !v.is_finite()).unwrap_or(0);
        return Err(FrameError::NotFinite { index });
    }
    let (expected, difference) = expected_and_difference(model, state, frame);

    match &model.role {
        Role::Emphasize { detector, residual_spread, drift } => {
            let judge = super::emphasize::Judge {
                detector: detector.as_ref(),
                residual_spread: residual_spread.as_deref(),
                drift: drift.as_deref(),
            };
            Ok(super::emphasize::step(model, state, frame, expected, difference, judge))
        }
        Role::Deemphasize { gain, .. } => {
            let filtered = difference.as_ref().map(|d| deemphasized(frame, d, &model.background, *gain));
            Ok(learned(model, state, frame, expected, difference, filtered))
        }
        Role::Observe => Ok(learned(model, state, frame, expected, difference, None)),
        Role::Saliency(saliency) => Ok(super::saliency::step(model, state, frame, saliency)),
        Role::SaliencyPair(pair) => Ok(super::pair::step(model, pair, state, frame)),
    }
}

/// The expectation this frame is judged against and the per-input difference from it: `|x − e|`,
/// or with the two-frame surprise the smaller of the weighted differences from the last two
/// frames' expectations (the expectation reported is the last frame's).
fn expected_and_difference(model: &Model, state: &StreamState, frame: &[f32]) -> (Option<Vec<f32>>, Option<Vec<f32>>) {
    if let Role::Deemphasize { surprise: Surprise::LastTwo { darker }, .. } = model.role {
        return match two_expectations(model, state) {
            Some((last, older)) => {
                let d = narrowed(weighted_difference(frame, &last, darker), frame, &older, darker);
                (Some(last), Some(d))
            }
            None => (None, None),
        };
    }
    let expected = expectation(model, state);
    let difference = expected.as_deref().map(|e| abs_difference(frame, e));
    (expected, difference)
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

/// `x − e` where the input is brighter than expected, `darker·(e − x)` where it is darker.
#[multiversion::multiversion(targets("x86_64+avx512f", "x86_64+avx2", "x86_64+sse4.1"))]
fn weighted_difference(frame: &[f32], expected: &[f32], darker: f32) -> Vec<f32> {
    frame.iter().zip(expected).map(|(x, e)| weighted(x - e, darker)).collect()
}

/// The smaller of `d` and the weighted difference from a second expectation, per input: the
/// surprise left when either expectation may explain an input.
#[multiversion::multiversion(targets("x86_64+avx512f", "x86_64+avx2", "x86_64+sse4.1"))]
fn narrowed(mut difference: Vec<f32>, frame: &[f32], expected: &[f32], darker: f32) -> Vec<f32> {
    for ((d, x), e) in difference.iter_mut().zip(frame).zip(expected) {
        let s = weighted(x - e, darker);
        // A select, not `f32::min`: the values are finite, and the compare vectorises.
        *d = if s < *d { s } else { *d };
    }
    difference
}

#[inline(always)]
fn weighted(r: f32, darker: f32) -> f32 {
    if r < 0.0 {
        -darker * r
    } else {
        r
    }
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
    state: &StreamState,
    frame: &[f32],
    expected: Option<Vec<f32>>,
    difference: Option<Vec<f32>>,
    filtered: Option<Vec<f32>>,
) -> Step {
    let (units, hidden) = run_task(model, filtered.as_deref().unwrap_or(frame));
    let basis = match (&model.expectation, hidden) {
        (Expectation::TaskHidden { .. }, Some(h)) => Some(hidden_basis(model, state, h)),
        (Expectation::Predictor { .. }, _) => Some(frame.into()),
        _ => None,
    };
    let fault_score = calibrated(model, difference.as_deref().map(mean));
    Step {
        result: StepResult {
            output: read(model, units),
            expectation: expected,
            difference,
            filtered,
            fault_score,
            track: None,
            partner: None,
        },
        state: StreamState { basis, ..StreamState::default() },
    }
}

/// The next state's basis from this frame's hidden units; with two views they are followed by
/// the last frame's (by this frame's again where the stream has none yet).
fn hidden_basis(model: &Model, state: &StreamState, hidden: Vec<f32>) -> Box<[f32]> {
    if basis_views(model) == 1 {
        return hidden.into_boxed_slice();
    }
    let width = hidden.len();
    let last = state.basis.as_deref().filter(|b| basis_fits(model, b)).map_or(&hidden[..], |b| &b[..width]);
    let mut basis = Vec::with_capacity(2 * width);
    basis.extend_from_slice(&hidden);
    basis.extend_from_slice(last);
    basis.into_boxed_slice()
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::filter::{Axis, Calibration, InputRange, ModelKind, Shape, TaskNet};
    use crate::net::{Activation, Network};

    /// A 2×3 → 3 tanh → 6 de-emphasising model with random weights (shared with the model
    /// file's tests).
    pub(crate) fn model(surprise: Surprise) -> Model {
        Model {
            name: "small".into(),
            kind: ModelKind::Lane,
            shape: Shape::new(2, 3).unwrap(),
            range: InputRange::SIGNED,
            task: Some(TaskNet {
                net: Network::random(6, &[(3, Activation::Tanh), (6, Activation::Linear)], 1),
                hidden_layers: 1,
                readout: Readout::Gaussian { axes: vec![Axis { name: "x".into(), units: 6, pixels: 3 }] },
            }),
            expectation: Expectation::TaskHidden { head: Network::random(3, &[(6, Activation::Linear)], 2) },
            role: Role::Deemphasize { gain: 1.0, surprise },
            background: vec![0.0; 6],
            calibration: Calibration::from_normal([0.1, 0.2, 0.3]),
        }
    }

    fn head(model: &Model) -> &Network {
        match &model.expectation {
            Expectation::TaskHidden { head } => head,
            _ => unreachable!(),
        }
    }

    const FRAME: [f32; 6] = [0.9, -0.4, 0.1, 0.6, -0.9, 0.3];

    #[test]
    fn two_frame_surprise_is_the_smaller_of_the_two_expectations_misses() {
        let model = model(Surprise::LastTwo { darker: 2.0 });
        let (last, older) = ([0.5, -0.2, 0.9], [-0.7, 0.4, -0.1]);
        let state = StreamState { basis: Some([last, older].concat().into_boxed_slice()), ..StreamState::default() };
        let step = step(&model, &state, &FRAME).unwrap();
        let (e1, e2) = (head(&model).forward_vec(&last), head(&model).forward_vec(&older));
        assert_eq!(step.result.expectation.as_deref(), Some(&e1[..]));
        let d = step.result.difference.unwrap();
        let mut narrowed_somewhere = false;
        for i in 0..6 {
            let s = |e: f32| if FRAME[i] < e { 2.0 * (e - FRAME[i]) } else { FRAME[i] - e };
            let (d1, d2) = (s(e1[i]), s(e2[i]));
            assert!((d[i] - d1.min(d2)).abs() < 1e-6, "input {i}: {} against {d1} and {d2}", d[i]);
            narrowed_somewhere |= d2 < d1 - 1e-3;
        }
        assert!(narrowed_somewhere, "the second expectation should matter for this frame");
        let filtered = step.result.filtered.unwrap();
        for i in 0..6 {
            assert!((filtered[i] - FRAME[i] * (1.0 - d[i].min(1.0))).abs() < 1e-6);
        }
    }

    #[test]
    fn the_basis_rolls_the_last_frames_hidden_units_into_the_second_view() {
        let model = model(Surprise::LastTwo { darker: 2.0 });
        let first = step(&model, &StreamState::default(), &FRAME).unwrap();
        let basis = first.state.basis.clone().unwrap();
        assert_eq!(basis.len(), 6);
        assert_eq!(basis[..3], basis[3..], "a first frame is both views");
        let second = step(&model, &first.state, &FRAME.map(|x| -x)).unwrap();
        let rolled = second.state.basis.unwrap();
        let (_, hidden) = run_task(&model, second.result.filtered.as_deref().unwrap());
        assert_eq!(rolled[..3], hidden.unwrap()[..]);
        assert_eq!(rolled[3..], basis[..3]);
    }

    #[test]
    fn each_rule_takes_only_its_own_basis_width() {
        let (one, two) = (model(Surprise::Last), model(Surprise::LastTwo { darker: 1.0 }));
        assert!(basis_fits(&one, &[0.0; 3]) && !basis_fits(&one, &[0.0; 6]));
        assert!(basis_fits(&two, &[0.0; 6]) && !basis_fits(&two, &[0.0; 3]));
        let narrow = StreamState { basis: Some(vec![0.1; 3].into_boxed_slice()), ..StreamState::default() };
        assert!(expectation(&two, &narrow).is_none());
        let step = step(&two, &narrow, &FRAME).unwrap();
        assert!(step.result.filtered.is_none());
        assert_eq!(step.state.basis.map(|b| b.len()), Some(6));
    }

    #[test]
    fn the_two_frame_rule_needs_hidden_units_to_remember() {
        let mut m = model(Surprise::LastTwo { darker: 1.0 });
        assert!(m.validate().is_ok());
        m.expectation = Expectation::Predictor { net: Network::random(6, &[(6, Activation::Linear)], 3) };
        assert!(m.validate().is_err());
        m = model(Surprise::LastTwo { darker: f32::NAN });
        assert!(m.validate().is_err());
    }

    #[test]
    fn the_one_frame_rule_is_unchanged() {
        let model = model(Surprise::Last);
        let last = [0.5, -0.2, 0.9];
        let state = StreamState { basis: Some(last.into()), ..StreamState::default() };
        let step = step(&model, &state, &FRAME).unwrap();
        let e = head(&model).forward_vec(&last);
        let d = step.result.difference.unwrap();
        for i in 0..6 {
            assert!((d[i] - (FRAME[i] - e[i]).abs()).abs() < 1e-6);
        }
        assert_eq!(step.state.basis.map(|b| b.len()), Some(3));
    }
}
