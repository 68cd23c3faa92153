//! A model: its input and its role. The role enums name every role once; a new role adds a
//! variant to [`Role`], [`RoleState`] and [`RoleOutput`], and the compiler points at each match
//! that needs an arm.

use super::learned::LearnedState;
use super::task::{Report, TaskNet, TaskOutput};
use super::{
    Deemphasize, Emphasize, EmphasizeState, Input, InputRange, ModelError, Observe, Pair, PairOutput, PairState, SaliencyState,
    Shape, StateError, Target, Track,
};

/// A trained expectation model. Immutable once built ([`Model::new`] checks every part against
/// the input and each other): share it behind an `Arc`.
#[derive(Clone, Debug, PartialEq)]
pub struct Model {
    name: String,
    input: Input,
    role: Role,
}

/// What the difference between expected and actual input is used for, with everything that
/// role needs.
#[derive(Clone, Debug, PartialEq)]
pub enum Role {
    /// Unexpected inputs are pulled toward the background before the task network sees them.
    Deemphasize(Deemphasize),
    /// The expectation and difference are reported; the input is used as it is.
    Observe(Observe),
    /// The difference is evidence of a fault.
    Emphasize(Emphasize),
    /// One target tracked through a salient region around where it was (an a-priori
    /// expectation).
    Saliency(Target),
    /// Two targets tracked at once.
    Pair(Box<Pair>),
}

/// What a stream carries from one frame to the next: its role's own state.
#[derive(Clone, Debug, PartialEq)]
pub enum RoleState {
    Deemphasize(LearnedState),
    Observe(LearnedState),
    Emphasize(EmphasizeState),
    Saliency(SaliencyState),
    Pair(PairState),
}

/// What a step reports besides the common fields of [`StepResult`]: the role's own output.
#[derive(Clone, Debug, PartialEq)]
pub enum RoleOutput {
    Deemphasize,
    Observe,
    Emphasize,
    /// Where the track is after this frame (what the next frame's region is centred on; the
    /// output's position is the network's fit through this frame's region).
    Saliency {
        track: Option<Track>,
    },
    Pair(PairOutput),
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
    /// the frame's statistic on fault-free data (0 without a calibration or an expectation), or
    /// a tracked score's (`Tracking`: log-scaled below a 0.1% tail, so never 1).
    pub fault_score: f32,
    /// What an unlabelled judge calibrates (the difference statistic), before calibration:
    /// it ranks frames beyond any calibration.
    pub statistic: Option<f32>,
    pub role: RoleOutput,
}

impl StepResult {
    pub(super) fn new(report: Report, role: RoleOutput) -> Self {
        let Report { output, expectation, difference, filtered, fault_score, statistic } = report;
        StepResult { output, expectation, difference, filtered, fault_score, statistic, role }
    }

    /// The mean of `difference` (`None` without one): what a de-emphasising model's calibration
    /// scores, and what a page plots.
    pub fn mean_difference(&self) -> Option<f32> {
        self.difference.as_deref().filter(|d| !d.is_empty()).map(super::kernels::mean)
    }
}

/// A step's result and the stream's state for the next frame.
#[derive(Clone, Debug, PartialEq)]
pub struct Step {
    pub result: StepResult,
    pub state: RoleState,
}

impl Model {
    /// A model of `role` over `input`, refused unless every part agrees with the input's width.
    pub fn new(name: impl Into<String>, input: Input, role: Role) -> Result<Self, ModelError> {
        let n = input.len();
        match &role {
            Role::Deemphasize(r) => r.check_inputs(n)?,
            Role::Observe(r) => r.check_inputs(n)?,
            Role::Emphasize(r) => r.check_inputs(n)?,
            Role::Saliency(r) => r.check_inputs(n)?,
            Role::Pair(r) => r.check_inputs(n)?,
        }
        Ok(Model { name: name.into(), input, role })
    }

    pub fn name(&self) -> &str {
        &self.name
    }

    pub fn input(&self) -> &Input {
        &self.input
    }

    pub fn shape(&self) -> Shape {
        self.input.shape()
    }

    pub fn range(&self) -> InputRange {
        self.input.range()
    }

    pub fn background(&self) -> &[f32] {
        self.input.background()
    }

    pub fn role(&self) -> &Role {
        &self.role
    }

    /// The parts, to build another model from (renamed, or with another role).
    pub fn into_parts(self) -> (String, Input, Role) {
        (self.name, self.input, self.role)
    }

    /// The task network whose answer the step reports as its output (the first target's, for a
    /// pair); `None` for an emphasise model, whose output is its detector's.
    pub fn task(&self) -> Option<&TaskNet> {
        match &self.role {
            Role::Deemphasize(r) => Some(r.learned().task()),
            Role::Observe(r) => Some(r.learned().task()),
            Role::Emphasize(_) => None,
            Role::Saliency(r) => Some(r.task()),
            Role::Pair(r) => Some(r.first().task()),
        }
    }
}

impl Role {
    pub fn name(&self) -> &'static str {
        match self {
            Role::Deemphasize(_) => "deemphasize",
            Role::Observe(_) => "observe",
            Role::Emphasize(_) => "emphasize",
            Role::Saliency(_) => "saliency",
            Role::Pair(_) => "saliency_pair",
        }
    }
}

impl RoleState {
    /// The state of a stream of `model` before its first frame.
    pub fn new(model: &Model) -> Self {
        match model.role {
            Role::Deemphasize(_) => RoleState::Deemphasize(LearnedState::default()),
            Role::Observe(_) => RoleState::Observe(LearnedState::default()),
            Role::Emphasize(_) => RoleState::Emphasize(EmphasizeState::default()),
            Role::Saliency(_) => RoleState::Saliency(SaliencyState::default()),
            Role::Pair(_) => RoleState::Pair(PairState::default()),
        }
    }

    pub fn name(&self) -> &'static str {
        match self {
            RoleState::Deemphasize(_) => "deemphasize",
            RoleState::Observe(_) => "observe",
            RoleState::Emphasize(_) => "emphasize",
            RoleState::Saliency(_) => "saliency",
            RoleState::Pair(_) => "saliency_pair",
        }
    }

    /// Whether a stream of `model` may step from this state (one restored from a snapshot, say):
    /// the state is its role's, every width is what the role keeps, every value finite.
    pub fn check(&self, model: &Model) -> Result<(), StateError> {
        match (&model.role, self) {
            (Role::Deemphasize(r), RoleState::Deemphasize(s)) => r.check_state(s),
            (Role::Observe(r), RoleState::Observe(s)) => r.check_state(s),
            (Role::Emphasize(r), RoleState::Emphasize(s)) => r.check_state(s),
            (Role::Saliency(r), RoleState::Saliency(s)) => r.check_state(s),
            (Role::Pair(r), RoleState::Pair(s)) => r.check_state(s),
            (role, state) => Err(StateError::Role { state: state.name(), role: role.name() }),
        }
    }
}
