//! The emphasise role: the difference between expected and actual is evidence of a fault.

use super::calibration::{Tracked, Tracking};
use super::kernels::mean;
use super::task::{argmax, width, Report, TaskOutput};
use super::{Calibration, ModelError, StateError};
use crate::net::{softmax_in_place, Network};

/// Without a detector, a frame whose calibrated fault score reaches this (beyond the 99th
/// percentile of normal frames) is judged faulty and does not feed the next expectation as it is.
pub const FEED_BELOW: f32 = 0.99;

/// A frame judged faulty feeds the expectation only within this many residual spreads of what
/// was expected, per input.
pub const FEED_CLIP: f32 = 3.0;

/// With a drift direction, what is left of a faulty frame's change once the part along the
/// drift is taken out feeds the expectation only within this many residual spreads.
pub const DRIFT_FEED_CLIP: f32 = 1.0;

/// The expectation is a predictor's, from the last frame fed to it (wafer T−1 → T). The fault
/// score is the detector's probability of fault or, without one, the calibrated or tracked
/// ([`Tracking`]) difference statistic, measured in units of `residual_spread` (per input, the
/// spread of the prediction residual on normal data) when the model has one, so that inputs on
/// large scales do not drown the others.
/// `drift`, when present, is the unit direction in which normal frames vary most over a run (a
/// chamber's wear and its maintenance resets): a frame judged faulty feeds the expectation whole
/// along it (see [`Emphasize::step`]). `sliding`: each frame is the window of a one-value stream
/// that moved on by one value ([`Emphasize::with_sliding_frames`]).
#[derive(Clone, Debug, PartialEq)]
pub struct Emphasize {
    predictor: Network,
    judge: Judge,
    residual_spread: Option<Vec<f32>>,
    drift: Option<Vec<f32>>,
    sliding: bool,
}

/// What judges a frame.
#[derive(Clone, Debug, PartialEq)]
pub enum Judge {
    /// A supervised detector; its probability of fault is the fault score.
    Detector(Detector),
    /// The difference statistic ([`difference_statistic`]) through a calibration on normal
    /// frames (`None`: a score of 0, as while a model's calibration is being measured).
    Calibrated(Option<Calibration>),
    /// The difference statistic against a distribution each stream keeps following.
    Tracked(Tracking),
}

/// A classifier of `[expected, actual, |difference|]` (or its across-drift layout), class 0
/// meaning normal and the others named fault types.
#[derive(Clone, Debug, PartialEq)]
pub struct Detector {
    pub net: Network,
    pub fault_types: Vec<String>,
    pub layout: DetectorLayout,
}

/// Which input a detector reads (see [`detector_input`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DetectorLayout {
    /// `[reference, frame, |frame − reference|]`: 3n inputs.
    Plain,
    /// The difference across the model's drift direction, and the change along it: 3n + 1.
    AcrossDrift,
}

/// What an emphasise stream carries to its next frame: the frame fed to the predictor (`None`
/// on a stream's first frame, or after a gap) and, under a tracked judge, the stream's part of
/// it (`None` until its first frame with an expectation).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct EmphasizeState {
    pub fed: Option<Box<[f32]>>,
    pub tracked: Option<Tracked>,
}

impl Emphasize {
    pub fn new(
        predictor: Network,
        judge: Judge,
        residual_spread: Option<Vec<f32>>,
        drift: Option<Vec<f32>>,
    ) -> Result<Self, ModelError> {
        if let Some(spread) = &residual_spread {
            if !spread.iter().all(|s| s.is_finite() && *s > 0.0) {
                return Err(ModelError::Inconsistent("residual spread must be finite and positive"));
            }
        }
        if let Some(d) = &drift {
            if residual_spread.is_none() {
                return Err(ModelError::Inconsistent("a drift direction needs a residual spread"));
            }
            let norm = d.iter().map(|v| f64::from(*v).powi(2)).sum::<f64>().sqrt();
            if !(d.iter().all(|v| v.is_finite()) && (norm - 1.0).abs() < 1e-3) {
                return Err(ModelError::Inconsistent("drift direction must be a finite unit vector"));
            }
        }
        if let Judge::Detector(d) = &judge {
            if d.layout == DetectorLayout::AcrossDrift && drift.is_none() {
                return Err(ModelError::Inconsistent("an across-drift detector needs a drift direction"));
            }
            if d.net.output_len() != d.fault_types.len() + 1 {
                return Err(ModelError::Inconsistent("detector outputs must be normal plus one per fault type"));
            }
        }
        Ok(Emphasize { predictor, judge, residual_spread, drift, sliding: false })
    }

    /// The same role judged by `judge` instead (checked as [`Emphasize::new`] checks it).
    pub fn with_judge(self, judge: Judge) -> Result<Self, ModelError> {
        let sliding = self.sliding;
        Ok(Emphasize { sliding, ..Emphasize::new(self.predictor, judge, self.residual_spread, self.drift)? })
    }

    /// The same role for frames that are the last n values of a one-value stream, moved on by one
    /// value each frame: all but the newest value of a frame were known at the frame before, so
    /// they are their own expectation (only the newest is predicted), and every frame feeds the
    /// next expectation whole (holding back a faulty value would make the known values of the
    /// next frames differ from it, an alarm n frames long for one odd value).
    pub fn with_sliding_frames(self) -> Result<Self, ModelError> {
        if self.drift.is_some() || self.predictor.input_len() < 2 {
            return Err(ModelError::Inconsistent("sliding frames need two values or more and no drift direction"));
        }
        Ok(Emphasize { sliding: true, ..self })
    }

    pub fn slides(&self) -> bool {
        self.sliding
    }

    pub fn predictor(&self) -> &Network {
        &self.predictor
    }

    pub fn judge(&self) -> &Judge {
        &self.judge
    }

    pub fn detector(&self) -> Option<&Detector> {
        match &self.judge {
            Judge::Detector(d) => Some(d),
            Judge::Calibrated(_) | Judge::Tracked(_) => None,
        }
    }

    pub fn residual_spread(&self) -> Option<&[f32]> {
        self.residual_spread.as_deref()
    }

    pub fn drift(&self) -> Option<&[f32]> {
        self.drift.as_deref()
    }

    pub(super) fn check_inputs(&self, n: usize) -> Result<(), ModelError> {
        width("predictor input", n, self.predictor.input_len())?;
        width("predictor output", n, self.predictor.output_len())?;
        if let Some(spread) = &self.residual_spread {
            width("residual spread", n, spread.len())?;
        }
        if let Some(d) = &self.drift {
            width("drift direction", n, d.len())?;
        }
        if let Judge::Detector(d) = &self.judge {
            width("detector input", detector_width(n, d.layout == DetectorLayout::AcrossDrift), d.net.input_len())?;
        }
        Ok(())
    }

    pub(super) fn check_state(&self, state: &EmphasizeState) -> Result<(), StateError> {
        if let Some(t) = &state.tracked {
            if !matches!(self.judge, Judge::Tracked(_)) {
                return Err(StateError::Unexpected("a tracked score under a judge that tracks nothing"));
            }
            if !t.is_valid() {
                return Err(StateError::NotFinite("the tracked score"));
            }
        }
        let Some(fed) = state.fed.as_deref() else { return Ok(()) };
        if fed.len() != self.predictor.input_len() {
            return Err(StateError::Basis { expected: self.predictor.input_len(), got: fed.len() });
        }
        if !fed.iter().all(|v| v.is_finite()) {
            return Err(StateError::NotFinite("the frame fed to the predictor"));
        }
        Ok(())
    }

    /// The prediction from the frame the stream last fed (`None` without one, or when it is not
    /// the predictor's width).
    pub(super) fn expected(&self, state: &EmphasizeState) -> Option<Vec<f32>> {
        let fed = state.fed.as_deref().filter(|f| f.len() == self.predictor.input_len())?;
        let mut expected = self.predictor.forward_vec(fed);
        if self.sliding {
            let n = expected.len();
            expected[..n - 1].copy_from_slice(&fed[1..]);
        }
        Some(expected)
    }

    /// The detector (or the calibrated difference statistic) judges the frame against its
    /// expectation, or against the background on a stream's first frame.
    ///
    /// Feed policy: a frame judged normal feeds the next expectation. A frame judged faulty feeds
    /// it winsorised: each input is first clipped to within [`FEED_CLIP`] residual spreads of
    /// what was expected, so a fault does not become the new normal, yet a lasting change (a
    /// maintenance, a new operating point) is followed at a bounded rate instead of locking the
    /// stream into alarms. A model with a drift direction feeds the change along it whole and
    /// only the rest winsorised, at [`DRIFT_FEED_CLIP`] (see [`along_drift`]). Without a residual
    /// spread the stream keeps the expectation it had. A stream's first frame always feeds the
    /// expectation, since there is nothing better to hold; so does every frame of sliding frames
    /// (see [`Emphasize::with_sliding_frames`]).
    pub(super) fn step(&self, background: &[f32], state: &EmphasizeState, frame: &[f32]) -> (Report, EmphasizeState) {
        let expected = self.expected(state);
        let difference = expected.as_deref().map(|e| super::kernels::abs_difference(frame, e));
        let reference = expected.as_deref().unwrap_or(background);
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
        let along = self.drift.as_deref().map_or(0.0, |d| along_drift(frame, reference, d));
        let mut tracked = None;
        let (output, fault_score, statistic) = match &self.judge {
            Judge::Detector(d) => {
                let across = self.drift.as_deref().filter(|_| d.layout == DetectorLayout::AcrossDrift);
                let input = detector_input(reference, frame, judged_difference, across.map(|a| (a, along)));
                let mut probabilities = d.net.forward_vec(&input);
                softmax_in_place(&mut probabilities);
                let class = argmax(&probabilities);
                let fault_score = 1.0 - probabilities.first().copied().unwrap_or(1.0);
                (TaskOutput::Fault { fault_type: class.checked_sub(1), probabilities }, fault_score, None)
            }
            Judge::Calibrated(calibration) => {
                let statistic = self.statistic(judged_difference);
                (TaskOutput::None, calibration.as_ref().map_or(0.0, |c| c.score(statistic)), Some(statistic))
            }
            Judge::Tracked(tracking) => {
                let statistic = self.statistic(judged_difference);
                let (score, next) = tracking.judge(state.tracked.as_ref(), statistic, FEED_BELOW);
                // A first frame is judged against the background: scored by the model's own fit,
                // it moves nothing the stream tracks.
                tracked = if expected.is_some() { Some(next) } else { state.tracked };
                (TaskOutput::None, score, Some(statistic))
            }
        };
        let judged_normal = match &output {
            TaskOutput::Fault { fault_type, .. } => fault_type.is_none(),
            _ => fault_score < FEED_BELOW,
        };
        let fed = match (expected.as_deref(), self.residual_spread.as_deref()) {
            _ if self.sliding => Some(frame.into()),
            (Some(e), Some(spread)) if !judged_normal => Some(
                match self.drift.as_deref() {
                    // `e` is the reference here, so `along` is measured from it.
                    Some(drift) => moved_and_clipped(frame, e, drift, spread, along),
                    None => winsorised(frame, e, spread, FEED_CLIP),
                }
                .into_boxed_slice(),
            ),
            (Some(_), None) if !judged_normal => state.fed.clone(),
            _ => Some(frame.into()),
        };
        let report = Report { output, expectation: expected, difference, filtered: None, fault_score, statistic };
        (report, EmphasizeState { fed, tracked })
    }

    /// The statistic an unlabelled judge reads ([`difference_statistic`] in this model's units).
    fn statistic(&self, difference: &[f32]) -> f32 {
        difference_statistic(difference, self.residual_spread.as_deref())
    }
}

/// The statistic that an unsupervised model calibrates: the mean squared difference in units of
/// the per-input residual spread, or the plain mean |difference| when the model has no spread.
pub fn difference_statistic(difference: &[f32], residual_spread: Option<&[f32]>) -> f32 {
    match residual_spread {
        Some(spread) => mean(&difference.iter().zip(spread).map(|(d, s)| (d / s).powi(2)).collect::<Vec<f32>>()),
        None => mean(difference),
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
    fn sliding_frames_predict_only_the_newest_value_and_always_feed_whole() {
        use crate::net::Activation;
        let predictor = Network::random(4, &[(4, Activation::Linear)], 1);
        let tracking = Tracking::new(0.0, 1.0, 1.0, 0.0).expect("tracking");
        let role = Emphasize::new(predictor.clone(), Judge::Tracked(tracking), Some(vec![0.1; 4]), None)
            .and_then(Emphasize::with_sliding_frames)
            .expect("sliding");
        let background = [0.0f32; 4];
        let (_, state) = role.step(&background, &EmphasizeState::default(), &[1.0, 2.0, 3.0, 4.0]);
        // A wild newest value: alarmed, yet the frame feeds the next expectation as it is.
        let odd = [2.0f32, 3.0, 4.0, 500.0];
        let (report, state) = role.step(&background, &state, &odd);
        let expected = report.expectation.expect("an expectation");
        assert_eq!(&expected[..3], &[2.0, 3.0, 4.0], "the known values are their own expectation");
        assert_eq!(expected[3], predictor.forward_vec(&[1.0, 2.0, 3.0, 4.0])[3], "the newest is predicted");
        assert!(report.fault_score > 0.99 && report.statistic.is_some_and(|s| s > 0.0));
        assert_eq!(state.fed.as_deref(), Some(&odd[..]));
        assert!(state.tracked.is_some());
        let judged_anew = role.clone().with_judge(Judge::Tracked(tracking)).expect("judge");
        assert!(judged_anew.slides(), "a new judge keeps the frames sliding");
        let drift = Emphasize::new(predictor, Judge::Calibrated(None), Some(vec![0.1; 4]), Some(vec![0.5; 4])).expect("drift");
        assert!(drift.with_sliding_frames().is_err());
    }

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
