//! The observe role: the expectation and the difference are reported; the input is used as it
//! is.

use super::learned::{Learned, LearnedState};
use super::task::Report;
use super::{ModelError, StateError};

#[derive(Clone, Debug, PartialEq)]
pub struct Observe {
    learned: Learned,
}

impl Observe {
    pub fn new(learned: Learned) -> Self {
        Observe { learned }
    }

    pub fn learned(&self) -> &Learned {
        &self.learned
    }

    pub(super) fn check_inputs(&self, n: usize) -> Result<(), ModelError> {
        self.learned.check_inputs(n)
    }

    pub(super) fn check_state(&self, state: &LearnedState) -> Result<(), StateError> {
        self.learned.check_state(state, 1)
    }

    pub(super) fn expected(&self, state: &LearnedState) -> Option<Vec<f32>> {
        self.learned.expected(state, 1)
    }

    pub(super) fn step(&self, state: &LearnedState, frame: &[f32]) -> (Report, LearnedState) {
        let (expected, difference) = self.learned.expected_and_difference(state, frame);
        self.learned.step(state, frame, expected, difference, None, 1)
    }
}
