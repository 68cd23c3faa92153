//! The de-emphasise role: unexpected inputs are pulled toward the background before the task
//! network sees them.

use super::learned::{Learned, LearnedState};
use super::task::Report;
use super::{Expectation, Input, ModelError, StateError};

/// `filtered = x + min(1, gain·d)·(background − x)`, with `d` measured as `surprise` says.
#[derive(Clone, Debug, PartialEq)]
pub struct Deemphasize {
    learned: Learned,
    gain: f32,
    surprise: Surprise,
}

/// How a de-emphasising model measures an input's surprise `d`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Surprise {
    /// `d = |x − e|`, `e` drawn from the last frame's hidden units.
    Last,
    /// `d = min(s(x − e₁), s(x − e₂))`, `e₁` and `e₂` drawn from the last and the second-last
    /// frame's hidden units, `s(r) = r` above the expectation and `darker·|r|` below it: an input
    /// is surprising only if neither frame expected it. A tracker that jumps onto a distractor for
    /// one frame still has the real target expected by `e₂`, so the target is not dimmed on the
    /// next frame; something new is in neither and stays filtered. The stream state holds both
    /// hidden vectors.
    LastTwo { darker: f32 },
}

impl Deemphasize {
    pub fn new(learned: Learned, gain: f32, surprise: Surprise) -> Result<Self, ModelError> {
        if !(gain.is_finite() && gain >= 0.0) {
            return Err(ModelError::Inconsistent("de-emphasis gain must be finite and non-negative"));
        }
        if let Surprise::LastTwo { darker } = surprise {
            if !(darker.is_finite() && darker >= 0.0) {
                return Err(ModelError::Inconsistent("the weight of darker surprises must be finite and non-negative"));
            }
            if !matches!(learned.expectation(), Expectation::TaskHidden { .. }) {
                return Err(ModelError::Inconsistent("the two-frame surprise needs a task-hidden expectation"));
            }
        }
        Ok(Deemphasize { learned, gain, surprise })
    }

    pub fn learned(&self) -> &Learned {
        &self.learned
    }

    pub fn gain(&self) -> f32 {
        self.gain
    }

    pub fn surprise(&self) -> Surprise {
        self.surprise
    }

    /// How many frames' hidden units a state's basis holds.
    fn views(&self) -> usize {
        match self.surprise {
            Surprise::Last => 1,
            Surprise::LastTwo { .. } => 2,
        }
    }

    pub(super) fn check_inputs(&self, n: usize) -> Result<(), ModelError> {
        self.learned.check_inputs(n)
    }

    pub(super) fn check_state(&self, state: &LearnedState) -> Result<(), StateError> {
        self.learned.check_state(state, self.views())
    }

    /// The expectation the stream holds for its next frame (the last frame's, with two views).
    pub(super) fn expected(&self, state: &LearnedState) -> Option<Vec<f32>> {
        self.learned.expected(state, self.views())
    }

    pub(super) fn step(&self, input: &Input, state: &LearnedState, frame: &[f32]) -> (Report, LearnedState) {
        let (expected, difference) = match self.surprise {
            Surprise::Last => self.learned.expected_and_difference(state, frame),
            // The expectation reported is the last frame's; `d` the smaller of the two weighted
            // differences.
            Surprise::LastTwo { darker } => match self.learned.two_expected(state) {
                Some((last, older)) => {
                    let d = narrowed(weighted_difference(frame, &last, darker), frame, &older, darker);
                    (Some(last), Some(d))
                }
                None => (None, None),
            },
        };
        let filtered = difference.as_ref().map(|d| deemphasized(frame, d, input.background(), self.gain));
        self.learned.step(state, frame, expected, difference, filtered, self.views())
    }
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::filter::{step, Axis, Calibration, InputRange, Model, Readout, Role, RoleState, Shape, TaskNet};
    use crate::net::{Activation, Network};

    /// A 2×3 → 3 tanh → 6 de-emphasising model with random weights.
    fn model(surprise: Surprise) -> Model {
        let task = TaskNet {
            net: Network::random(6, &[(3, Activation::Tanh), (6, Activation::Linear)], 1),
            hidden_layers: 1,
            readout: Readout::Gaussian { axes: vec![Axis { name: "x".into(), units: 6, pixels: 3 }] },
        };
        let head = Network::random(3, &[(6, Activation::Linear)], 2);
        let learned = Learned::new(task, Expectation::TaskHidden { head }, Calibration::from_normal([0.1, 0.2, 0.3])).unwrap();
        let input = Input::new(Shape::new(2, 3).unwrap(), InputRange::SIGNED, vec![0.0; 6]).unwrap();
        Model::new("small", input, Role::Deemphasize(Deemphasize::new(learned, 1.0, surprise).unwrap())).unwrap()
    }

    fn head(model: &Model) -> &Network {
        match model.role() {
            Role::Deemphasize(d) => match d.learned().expectation() {
                Expectation::TaskHidden { head } => head,
                Expectation::Predictor { .. } => unreachable!(),
            },
            _ => unreachable!(),
        }
    }

    fn state(basis: &[f32]) -> RoleState {
        RoleState::Deemphasize(LearnedState { basis: Some(basis.into()) })
    }

    fn basis(state: &RoleState) -> Option<&[f32]> {
        match state {
            RoleState::Deemphasize(s) => s.basis.as_deref(),
            _ => None,
        }
    }

    const FRAME: [f32; 6] = [0.9, -0.4, 0.1, 0.6, -0.9, 0.3];

    #[test]
    fn two_frame_surprise_is_the_smaller_of_the_two_expectations_misses() {
        let model = model(Surprise::LastTwo { darker: 2.0 });
        let (last, older) = ([0.5, -0.2, 0.9], [-0.7, 0.4, -0.1]);
        let step = step(&model, &state(&[last, older].concat()), &FRAME).unwrap();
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
        let first = step(&model, &RoleState::new(&model), &FRAME).unwrap();
        let rolled_from = basis(&first.state).unwrap().to_vec();
        assert_eq!(rolled_from.len(), 6);
        assert_eq!(rolled_from[..3], rolled_from[3..], "a first frame is both views");
        let second = step(&model, &first.state, &FRAME.map(|x| -x)).unwrap();
        let rolled = basis(&second.state).unwrap();
        let Role::Deemphasize(d) = model.role() else { unreachable!() };
        let (_, hidden) = d.learned().task().run(second.result.filtered.as_deref().unwrap());
        assert_eq!(rolled[..3], hidden[..]);
        assert_eq!(rolled[3..], rolled_from[..3]);
    }

    #[test]
    fn each_rule_takes_only_its_own_basis_width() {
        let (one, two) = (model(Surprise::Last), model(Surprise::LastTwo { darker: 1.0 }));
        let check = |m: &Model, width: usize| state(&vec![0.0; width]).check(m).is_ok();
        assert!(check(&one, 3) && !check(&one, 6));
        assert!(check(&two, 6) && !check(&two, 3));
        let narrow = state(&[0.1; 3]);
        assert!(crate::filter::expectation(&two, &narrow).is_none());
        let step = step(&two, &narrow, &FRAME).unwrap();
        assert!(step.result.filtered.is_none());
        assert_eq!(basis(&step.state).map(<[f32]>::len), Some(6));
    }

    #[test]
    fn the_two_frame_rule_needs_hidden_units_to_remember() {
        let Role::Deemphasize(d) = model(Surprise::LastTwo { darker: 1.0 }).role().clone() else { unreachable!() };
        let predictor = Expectation::Predictor { net: Network::random(6, &[(6, Activation::Linear)], 3) };
        let learned = Learned::new(d.learned().task().clone(), predictor, None).unwrap();
        assert!(Deemphasize::new(learned.clone(), 1.0, Surprise::Last).is_ok());
        assert!(Deemphasize::new(learned, 1.0, Surprise::LastTwo { darker: 1.0 }).is_err());
        assert!(Deemphasize::new(d.learned().clone(), 1.0, Surprise::LastTwo { darker: f32::NAN }).is_err());
    }

    #[test]
    fn the_one_frame_rule_is_unchanged() {
        let model = model(Surprise::Last);
        let last = [0.5, -0.2, 0.9];
        let step = step(&model, &state(&last), &FRAME).unwrap();
        let e = head(&model).forward_vec(&last);
        let d = step.result.difference.unwrap();
        for i in 0..6 {
            assert!((d[i] - (FRAME[i] - e[i]).abs()).abs() < 1e-6);
        }
        assert_eq!(basis(&step.state).map(<[f32]>::len), Some(3));
    }
}
