//! The step: checks the frame and hands it to the model's role.

use super::kernels::all_finite;
use super::{FrameError, Model, Role, RoleOutput, RoleState, Step, StepResult};

/// One frame through the model: a pure function of the model, the stream's state and the frame.
/// A state of another role (which only a caller's mistake makes) counts as a new stream's.
pub fn step(model: &Model, state: &RoleState, frame: &[f32]) -> Result<Step, FrameError> {
    let n = model.shape().len();
    if frame.len() != n {
        return Err(FrameError::Length { model: model.name().to_string(), expected: n, got: frame.len() });
    }
    if !all_finite(frame) {
        let index = frame.iter().position(|v| !v.is_finite()).unwrap_or(0);
        return Err(FrameError::NotFinite { index });
    }
    let input = model.input();
    Ok(match (model.role(), state) {
        (Role::Deemphasize(r), state) => {
            let own = match state {
                RoleState::Deemphasize(s) => s,
                _ => &Default::default(),
            };
            let (report, next) = r.step(input, own, frame);
            Step { result: StepResult::new(report, RoleOutput::Deemphasize), state: RoleState::Deemphasize(next) }
        }
        (Role::Observe(r), state) => {
            let own = match state {
                RoleState::Observe(s) => s,
                _ => &Default::default(),
            };
            let (report, next) = r.step(own, frame);
            Step { result: StepResult::new(report, RoleOutput::Observe), state: RoleState::Observe(next) }
        }
        (Role::Emphasize(r), state) => {
            let own = match state {
                RoleState::Emphasize(s) => s,
                _ => &Default::default(),
            };
            let (report, next) = r.step(input.background(), own, frame);
            Step { result: StepResult::new(report, RoleOutput::Emphasize), state: RoleState::Emphasize(next) }
        }
        (Role::Saliency(r), state) => {
            let track = match state {
                RoleState::Saliency(s) => s.track,
                _ => None,
            };
            let (report, track) = r.step(input, track.as_ref(), frame);
            Step {
                result: StepResult::new(report, RoleOutput::Saliency { track }),
                state: RoleState::Saliency(super::SaliencyState { track }),
            }
        }
        (Role::Pair(r), state) => {
            let own = match state {
                RoleState::Pair(s) => *s,
                _ => Default::default(),
            };
            let (report, output, next) = r.step(input, &own, frame);
            Step { result: StepResult::new(report, RoleOutput::Pair(output)), state: RoleState::Pair(next) }
        }
    })
}

/// The expectation a stream in `state` holds for its next frame (`None` for the saliency roles,
/// whose expectation is the region around the track, and before a learned role's first frame).
pub fn expectation(model: &Model, state: &RoleState) -> Option<Vec<f32>> {
    match (model.role(), state) {
        (Role::Deemphasize(r), RoleState::Deemphasize(s)) => r.expected(s),
        (Role::Observe(r), RoleState::Observe(s)) => r.expected(s),
        (Role::Emphasize(r), RoleState::Emphasize(s)) => r.expected(s),
        (Role::Deemphasize(_) | Role::Observe(_) | Role::Emphasize(_) | Role::Saliency(_) | Role::Pair(_), _) => None,
    }
}
