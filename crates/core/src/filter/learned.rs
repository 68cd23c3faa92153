//! A learned expectation of the next frame, made from what the stream kept of this one: what
//! the de-emphasise and observe roles share.

use super::kernels::{abs_difference, mean};
use super::task::{width, Report, TaskNet};
use super::{Calibration, ModelError, StateError};
use crate::net::Network;

/// Where a learned expectation of the next frame comes from.
#[derive(Clone, Debug, PartialEq)]
pub enum Expectation {
    /// A head on the frozen hidden units of the task network (modified IRRE): it can only
    /// predict what the task needs.
    TaskHidden { head: Network },
    /// A network of its own maps this frame to the next.
    Predictor { net: Network },
}

/// The task network, its learned expectation, and the calibration of the frame's mean
/// difference from that expectation (the fault score).
#[derive(Clone, Debug, PartialEq)]
pub struct Learned {
    task: TaskNet,
    expectation: Expectation,
    calibration: Option<Calibration>,
}

/// What a stream of a learned role carries to its next frame: what the expectation is made from,
/// the task network's hidden units (a task-hidden head) or the frame fed to the predictor. `None`
/// on a stream's first frame (or after a gap). The expectation itself is made when the next
/// frame arrives: for a lane stream this holds hidden units instead of a 960-pixel picture, and
/// costs the same head pass. With two views (the two-frame surprise) it holds the last frame's
/// hidden units, then the second-last's.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct LearnedState {
    pub basis: Option<Box<[f32]>>,
}

impl Learned {
    pub fn new(task: TaskNet, expectation: Expectation, calibration: Option<Calibration>) -> Result<Self, ModelError> {
        task.check()?;
        if let Expectation::TaskHidden { head } = &expectation {
            if head.input_len() != task.hidden_width() {
                return Err(ModelError::Inconsistent("expectation head does not read the task network's hidden width"));
            }
        }
        Ok(Learned { task, expectation, calibration })
    }

    pub fn task(&self) -> &TaskNet {
        &self.task
    }

    pub fn expectation(&self) -> &Expectation {
        &self.expectation
    }

    pub fn calibration(&self) -> Option<&Calibration> {
        self.calibration.as_ref()
    }

    /// Every width agrees with frames of `n` values.
    pub(super) fn check_inputs(&self, n: usize) -> Result<(), ModelError> {
        self.task.check_inputs(n)?;
        match &self.expectation {
            Expectation::TaskHidden { head } => width("expectation head output", n, head.output_len()),
            Expectation::Predictor { net } => {
                width("predictor input", n, net.input_len())?;
                width("predictor output", n, net.output_len())
            }
        }
    }

    /// The network that turns a state's basis into an expectation of a whole frame.
    fn net(&self) -> &Network {
        match &self.expectation {
            Expectation::TaskHidden { head } => head,
            Expectation::Predictor { net } => net,
        }
    }

    /// Whether `basis` holds `views` frames' worth of what the expectation is made from.
    fn fits(&self, basis: &[f32], views: usize) -> bool {
        self.net().input_len() * views == basis.len()
    }

    /// A restored state fits: a basis of the right width, all finite.
    pub(super) fn check_state(&self, state: &LearnedState, views: usize) -> Result<(), StateError> {
        let Some(basis) = state.basis.as_deref() else { return Ok(()) };
        if !self.fits(basis, views) {
            return Err(StateError::Basis { expected: self.net().input_len() * views, got: basis.len() });
        }
        if !basis.iter().all(|v| v.is_finite()) {
            return Err(StateError::NotFinite("the expectation's basis"));
        }
        Ok(())
    }

    /// The expectation a stream in `state` holds for its next frame. `None` without a basis,
    /// or when the basis is not the width this role keeps.
    pub(super) fn expected(&self, state: &LearnedState, views: usize) -> Option<Vec<f32>> {
        let basis = state.basis.as_deref().filter(|b| self.fits(b, views))?;
        let net = self.net();
        Some(net.forward_vec(&basis[..net.input_len()]))
    }

    /// The expectations made from the last and the second-last frame's hidden units, for a basis
    /// that holds both; one pass over the head's weights.
    pub(super) fn two_expected(&self, state: &LearnedState) -> Option<(Vec<f32>, Vec<f32>)> {
        let basis = state.basis.as_deref().filter(|b| self.fits(b, 2))?;
        let net = self.net();
        let (last, older) = basis.split_at(net.input_len());
        Some(net.forward_two(last, older))
    }

    /// The one-frame expectation and `|x − e|` from it.
    pub(super) fn expected_and_difference(&self, state: &LearnedState, frame: &[f32]) -> (Option<Vec<f32>>, Option<Vec<f32>>) {
        let expected = self.expected(state, 1);
        let difference = expected.as_deref().map(|e| abs_difference(frame, e));
        (expected, difference)
    }

    /// The task network on what it sees (`filtered`, else the frame), and the basis of the next
    /// frame's expectation.
    pub(super) fn step(
        &self,
        state: &LearnedState,
        frame: &[f32],
        expected: Option<Vec<f32>>,
        difference: Option<Vec<f32>>,
        filtered: Option<Vec<f32>>,
        views: usize,
    ) -> (Report, LearnedState) {
        let (units, hidden) = self.task.run(filtered.as_deref().unwrap_or(frame));
        let basis = match &self.expectation {
            Expectation::TaskHidden { .. } => self.hidden_basis(state, hidden, views),
            Expectation::Predictor { .. } => frame.into(),
        };
        let fault_score = match (&self.calibration, difference.as_deref()) {
            (Some(c), Some(d)) => c.score(mean(d)),
            _ => 0.0,
        };
        let report =
            Report { output: self.task.read(units), expectation: expected, difference, filtered, fault_score, statistic: None };
        (report, LearnedState { basis: Some(basis) })
    }

    /// The next state's basis from this frame's hidden units; with two views they are followed by
    /// the last frame's (by this frame's again where the stream has none yet).
    fn hidden_basis(&self, state: &LearnedState, hidden: Vec<f32>, views: usize) -> Box<[f32]> {
        if views == 1 {
            return hidden.into_boxed_slice();
        }
        let width = hidden.len();
        let last = state.basis.as_deref().filter(|b| self.fits(b, views)).map_or(&hidden[..], |b| &b[..width]);
        let mut basis = Vec::with_capacity(2 * width);
        basis.extend_from_slice(&hidden);
        basis.extend_from_slice(last);
        basis.into_boxed_slice()
    }
}
