use super::step::{argmax, calibrated, mean};
use super::{Detector, Expectation, Model, Step, StepResult, StreamState, TaskOutput};
use crate::net::softmax_in_place;

/// Without a detector, a frame whose calibrated fault score reaches this (beyond the 99th
/// percentile of normal frames) is judged faulty and does not feed the next expectation as it is.
pub const FEED_BELOW: f32 = 0.99;

/// A frame judged faulty feeds the expectation only within this many residual spreads of what
/// was expected, per input.
pub const FEED_CLIP: f32 = 3.0;

/// With a drift direction, what is left of a faulty frame's change once the part along the
/// drift is taken out feeds the expectation only within this many residual spreads.
pub const DRIFT_FEED_CLIP: f32 = 1.0;

/// What judges a frame: the supervised detector, or the calibrated statistic of the difference;
/// and the model's drift direction, which shapes what a faulty frame feeds.
#[derive(Clone, Copy, Debug)]
pub(super) struct Judge<'a> {
    pub detector: Option<&'a Detector>,
    pub residual_spread: Option<&'a [f32]>,
    pub drift: Option<&'a [f32]>,
}

/// The statistic that an unsupervised model calibrates: the mean squared difference in units of
/// the per-input residual spread, or the plain mean |difference| when the model has no spread.
pub fn difference_statistic(difference: &[f32], residual_spread: Option<&[f32]>) -> f32 {
    match residual_spread {
        Some(spread) => mean(&difference.iter().zip(spread).map(|(d, s)| (d / s).powi(2)).collect::<Vec<f32>>()),
        None => mean(difference),
    }
}

/// Emphasise: the detector (or the calibrated difference statistic) judges the frame against its
/// expectation, or against the background on a stream's first frame.
///
/// Feed policy: a frame judged normal feeds the next expectation. A frame judged faulty feeds it
/// winsorised: each input is first clipped to within [`FEED_CLIP`] residual spreads of what was
/// expected, so a fault does not become the new normal, yet a lasting change (a maintenance, a
/// new operating point) is followed at a bounded rate instead of locking the stream into
/// alarms. A model with a drift direction feeds the change along it whole and only the rest
/// winsorised, at [`DRIFT_FEED_CLIP`] (see [`along_drift`]). Without a residual spread the
/// stream keeps the expectation it had. A stream's first frame always feeds the expectation,
/// since there is nothing better to hold.
pub(super) fn step(
    model: &Model,
    state: &StreamState,
    frame: &[f32],
    expected: Option<Vec<f32>>,
    difference: Option<Vec<f32>>,
    judge: Judge,
) -> Step {
    let reference = expected.as_deref().unwrap_or(&model.background);
    let against_reference: Vec<f32>;
    let judged_difference = match &difference {
        Some(d) => d.as_slice(),
        None => {
            against_reference = reference.iter().zip(frame).map(|(e, x)| (x - e).abs()).collect();
            &against_reference
        }
    };
    // How far the frame moved from its reference along the drift: read by a detector of the
    // across-drift layout, and what a faulty frame feeds along the drift.
    let along = judge.drift.map_or(0.0, |d| along_drift(frame, reference, d));
    let across = judge.drift.filter(|_| judge.detector.is_some_and(|d| reads_across_drift(d, frame.len())));
    let (output, fault_score) = match judge.detector {
        Some(d) => {
            let input = detector_input(reference, frame, judged_difference, across.map(|a| (a, along)));
            let mut probabilities = d.net.forward_vec(&input);
            softmax_in_place(&mut probabilities);
            let class = argmax(&probabilities);
            let fault_score = 1.0 - probabilities.first().copied().unwrap_or(1.0);
            (TaskOutput::Fault { fault_type: class.checked_sub(1), probabilities }, fault_score)
        }
        None => (TaskOutput::None, calibrated(model, Some(difference_statistic(judged_difference, judge.residual_spread)))),
    };
    let judged_normal = match &output {
        TaskOutput::Fault { fault_type, .. } => fault_type.is_none(),
        _ => fault_score < FEED_BELOW,
    };
    let basis = match &model.expectation {
        Expectation::Predictor { .. } => match (expected.as_deref(), judge.residual_spread) {
            (Some(e), Some(spread)) if !judged_normal => Some(
                match judge.drift {
                    // `e` is the reference here, so `along` is measured from it.
                    Some(drift) => moved_and_clipped(frame, e, drift, spread, along),
                    None => winsorised(frame, e, spread, FEED_CLIP),
                }
                .into_boxed_slice(),
            ),
            (Some(_), None) if !judged_normal => state.basis.clone(),
            _ => Some(frame.into()),
        },
        _ => None,
    };
    Step {
        result: StepResult { output, expectation: expected, difference, filtered: None, fault_score, track: None, partner: None },
        state: StreamState { basis, ..StreamState::default() },
    }
}

/// Each input clipped to within `clip` spreads of its expectation.
fn winsorised(frame: &[f32], expected: &[f32], spread: &[f32], clip: f32) -> Vec<f32> {
    frame.iter().zip(expected).zip(spread).map(|((&x, &e), &s)| x.clamp(e - clip * s, e + clip * s)).collect()
}

/// The change from `reference` to `frame` along the unit drift direction `d`: `(x − e)·d`,
/// summed in sequence.
pub fn along_drift(frame: &[f32], reference: &[f32], d: &[f32]) -> f32 {
    frame.iter().zip(reference).zip(d).map(|((x, e), d)| (x - e) * d).sum()
}

/// Inputs of a detector of frames of `frame_len` values: the plain layout of
/// [`detector_input`] has 3n, the across-drift layout one more (the change along the drift).
pub fn detector_width(frame_len: usize, across_drift: bool) -> usize {
    3 * frame_len + usize::from(across_drift)
}

/// Whether `detector` reads the across-drift layout of [`detector_input`].
pub fn reads_across_drift(detector: &Detector, frame_len: usize) -> bool {
    detector.net.input_len() == detector_width(frame_len, true)
}

/// The detector's input for `frame` against `reference` (its expectation, or the background on
/// a stream's first frame). Plain layout: `[reference, frame, difference]`, with `difference` =
/// `|frame − reference|`. With `across = (d, a)`, the drift direction and the change along it
/// ([`along_drift`]): `[reference + a·d, frame, |frame − reference − a·d|, a]`, the reference moved
/// along the drift to the frame, and how far. A maintenance moves the trace mostly along `d`, and
/// a stale expectation right after one made a fault on that wafer look like a pressure step
/// (the change along `d` was 80–95% of the difference); across `d` the fault's shape stands out,
/// and `a` still tells the detector how far the chamber moved.
pub fn detector_input(reference: &[f32], frame: &[f32], difference: &[f32], across: Option<(&[f32], f32)>) -> Vec<f32> {
    let n = frame.len();
    match across {
        Some((d, along)) => {
            let mut input = vec![0.0; detector_width(n, true)];
            let (moved, rest) = input.split_at_mut(n);
            let (actual, rest) = rest.split_at_mut(n);
            let (left, last) = rest.split_at_mut(n);
            actual.copy_from_slice(frame);
            moved_and_left(reference, frame, d, along, moved, left);
            last[0] = along;
            input
        }
        None => {
            let mut input = Vec::with_capacity(detector_width(n, false));
            for part in [reference, frame, difference] {
                input.extend_from_slice(part);
            }
            input
        }
    }
}

/// `moved = e + along·d` and `left = |x − moved|`, per input (compiled for the CPU levels of
/// the layer kernels; one value at a time, so every version gives the same result).
#[multiversion::multiversion(targets("x86_64+avx512f", "x86_64+avx2", "x86_64+sse4.1"))]
fn moved_and_left(reference: &[f32], frame: &[f32], d: &[f32], along: f32, moved: &mut [f32], left: &mut [f32]) {
    for ((((m, l), &e), &x), &d) in moved.iter_mut().zip(left.iter_mut()).zip(reference).zip(frame).zip(d) {
        *m = e + along * d;
        *l = (x - *m).abs();
    }
}

/// What a faulty frame feeds when the model knows its drift direction `d` (unit length): the
/// expectation `e` moved by the whole of the change along `d` (`along`, [`along_drift`] from
/// `e`), plus the rest of the change clipped to [`DRIFT_FEED_CLIP`] spreads, per input. A
/// maintenance resets the chamber mostly along `d`, so the stream follows it at once; a fault's
/// shape (an endpoint shift, a pressure step, a sag, an arc) lies mostly off `d`, so little of it
/// leaks into the next expectation. Compiled for the CPU levels of the layer kernels; min/max
/// instead of `clamp`, whose check kept the loop from vectorising.
#[multiversion::multiversion(targets("x86_64+avx512f", "x86_64+avx2", "x86_64+sse4.1"))]
fn moved_and_clipped(frame: &[f32], expected: &[f32], d: &[f32], spread: &[f32], along: f32) -> Vec<f32> {
    frame
        .iter()
        .zip(expected)
        .zip(d)
        .zip(spread)
        .map(|(((&x, &e), &d), &s)| {
            let moved = e + along * d;
            let limit = DRIFT_FEED_CLIP * s;
            moved + (x - moved).max(-limit).min(limit)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_change_along_the_drift_is_fed_whole_and_one_across_it_is_clipped() {
        let expected = [1.0f32, 1.0, 1.0, 1.0];
        let spread = [0.1f32; 4];
        let d = [0.5f32, 0.5, 0.5, 0.5];
        // Along the drift (a whole-trace step of 0.8): fed as it is.
        let along = [1.4f32, 1.4, 1.4, 1.4];
        let fed_of = |x: &[f32]| moved_and_clipped(x, &expected, &d, &spread, along_drift(x, &expected, &d));
        for (fed, x) in fed_of(&along).iter().zip(&along) {
            assert!((fed - x).abs() < 1e-6, "{fed} vs {x}");
        }
        // Across it (a local step of ±0.5): only DRIFT_FEED_CLIP spreads of it are fed.
        let across = [1.5f32, 0.5, 1.0, 1.0];
        let fed = fed_of(&across);
        let clip = DRIFT_FEED_CLIP * 0.1;
        for (f, want) in fed.iter().zip([1.0 + clip, 1.0 - clip, 1.0, 1.0]) {
            assert!((f - want).abs() < 1e-6, "{fed:?}");
        }
        // Both at once: the part along is whole, the rest clipped.
        let both: Vec<f32> = along.iter().zip(&across).map(|(a, c)| a + c - 1.0).collect();
        for (f, (a, c)) in fed_of(&both).iter().zip(along.iter().zip(&fed)) {
            assert!((f - (a + c - 1.0)).abs() < 1e-6);
        }
        // Without a drift direction the same frame is winsorised at FEED_CLIP.
        assert_eq!(
            winsorised(&across, &expected, &spread, FEED_CLIP),
            vec![1.0 + FEED_CLIP * 0.1, 1.0 - FEED_CLIP * 0.1, 1.0, 1.0]
        );
    }
}
