//! The expectation model: a model's input and the role the difference between expected and
//! actual input plays, and the one step that applies it. A step is a pure function of (model,
//! role state, frame). No I/O, no async, no serde.
//!
//! Each role is a type of its own with a validating constructor, its own stream state and its
//! own output (`deemphasize`, `observe`, `emphasize`, `saliency`, `pair`); `model` names them
//! in one enum each and `step` only dispatches. The roles share `task` (the task network and its
//! readout), `learned` (a learned expectation, for de-emphasise and observe) and `kernels` (the
//! per-input passes); the pair builds on `saliency`. None of these imports `model` or `step`,
//! so there is no import circle.

mod calibration;
mod deemphasize;
mod emphasize;
mod error;
mod input;
mod kernels;
mod learn;
mod learned;
mod model;
mod observe;
mod pair;
pub mod readout;
mod saliency;
mod step;
mod task;

pub use calibration::{log_gaussian_tail, score_of_tail, Calibration, Tracked, Tracking, LOG_KNEE};
pub use deemphasize::{Deemphasize, Surprise};
pub use emphasize::{
    along_drift, detector_input, detector_width, difference_statistic, Detector, DetectorLayout, Emphasize, EmphasizeState,
    Judge, DRIFT_FEED_CLIP, FEED_BELOW, FEED_CLIP,
};
pub use error::{FrameError, ModelError, StateError};
pub use input::{Input, InputRange, Shape};
pub use learn::{fit_expectation_head, hidden_activations, mean_background};
pub use learned::{Expectation, Learned, LearnedState};
pub use model::{Model, Role, RoleOutput, RoleState, Step, StepResult};
pub use observe::Observe;
pub use pair::{exclusion_search, Candidate, Exchange, Pair, PairOutput, PairRule, PairState, PartnerResult, Sighting};
pub use saliency::{Avoid, Region, Saliency, SaliencyState, Target, Track};
pub use step::{expectation, step};
pub use task::{Axis, Readout, TaskNet, TaskOutput};
