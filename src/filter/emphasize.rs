use ndarray::ArrayView1;

use super::step::{argmax, calibrated, mean};
use super::{Detector, Expectation, Model, Step, StepResult, StreamState, TaskOutput};
use crate::net::softmax_in_place;

/// Emphasise: the detector (or the calibrated mean difference) judges the frame; only frames
/// judged normal feed the next expectation, so a fault does not become the new normal.
pub(super) fn step(
    model: &Model,
    state: &StreamState,
    frame: &[f32],
    expected: Option<&[f32]>,
    difference: Option<Vec<f32>>,
    detector: Option<&Detector>,
) -> Step {
    let (output, fault_score) = match detector {
        Some(d) => {
            let reference = expected.unwrap_or(&model.background);
            let input: Vec<f32> =
                reference.iter().chain(frame).copied().chain(reference.iter().zip(frame).map(|(e, x)| (x - e).abs())).collect();
            let mut probabilities = d.net.forward(ArrayView1::from(&input[..])).to_vec();
            softmax_in_place(&mut probabilities);
            let class = argmax(&probabilities);
            let fault_score = 1.0 - probabilities.first().copied().unwrap_or(1.0);
            (TaskOutput::Fault { fault_type: class.checked_sub(1), probabilities }, fault_score)
        }
        None => (TaskOutput::None, calibrated(model, difference.as_deref().map(mean))),
    };
    let judged_normal = match &output {
        TaskOutput::Fault { fault_type, .. } => fault_type.is_none(),
        _ => fault_score < 0.99,
    };
    let next = match (&model.expectation, judged_normal) {
        (Expectation::Predictor { net }, true) => Some(net.forward(ArrayView1::from(frame)).to_vec().into_boxed_slice()),
        (_, false) => state.expected.clone(),
        _ => None,
    };
    Step {
        result: StepResult { output, expectation: expected.map(<[f32]>::to_vec), difference, filtered: None, fault_score },
        state: StreamState { expected: next, track: None },
    }
}
