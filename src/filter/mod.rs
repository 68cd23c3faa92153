//! The expectation model: a task network, an expectation of the next input, and the role the
//! difference between the two plays. One step is a pure function of (model, stream state,
//! frame). No I/O, no async, no serde.

mod calibration;
mod emphasize;
mod learn;
mod pair;
pub mod readout;
mod saliency;
mod step;

pub use calibration::Calibration;
pub use emphasize::{
    along_drift, detector_input, detector_width, difference_statistic, reads_across_drift, DRIFT_FEED_CLIP, FEED_BELOW, FEED_CLIP,
};
pub use learn::{fit_expectation_head, hidden_activations, mean_background};
pub use pair::{exclusion_search, Candidate, Exchange, Pair, PairRule, PairState, PartnerResult, Sighting};
pub use saliency::{Avoid, Region, Saliency, Track};
/// A small de-emphasising model for unit tests outside this module.
#[cfg(test)]
pub(crate) use step::tests::model as small_deemphasis_model;
pub use step::{basis_fits, expectation, step, FrameError, Step, StepResult, StreamState, TaskOutput};

use crate::net::{NetError, Network};

/// The shape of one input frame: rows × columns (a trace is 1 × length).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct Shape {
    rows: usize,
    cols: usize,
}

impl Shape {
    pub fn new(rows: usize, cols: usize) -> Result<Self, ModelError> {
        if rows == 0 || cols == 0 || rows.checked_mul(cols).is_none_or(|n| n > 1 << 24) {
            return Err(ModelError::BadShape { rows, cols });
        }
        Ok(Shape { rows, cols })
    }

    pub fn rows(self) -> usize {
        self.rows
    }

    pub fn cols(self) -> usize {
        self.cols
    }

    pub fn len(self) -> usize {
        self.rows * self.cols
    }

    pub fn is_empty(self) -> bool {
        false
    }
}

/// What the model is for; fixes how its outputs are read and reported.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum ModelKind {
    Cross,
    Lane,
    Wafer,
    Hand,
    Trace,
}

impl ModelKind {
    pub const ALL: [ModelKind; 5] = [ModelKind::Cross, ModelKind::Lane, ModelKind::Wafer, ModelKind::Hand, ModelKind::Trace];

    pub fn name(self) -> &'static str {
        match self {
            ModelKind::Cross => "cross",
            ModelKind::Lane => "lane",
            ModelKind::Wafer => "wafer",
            ModelKind::Hand => "hand",
            ModelKind::Trace => "trace",
        }
    }

    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|k| k.name() == name)
    }
}

/// How the task network's output units are read.
#[derive(Clone, Debug, PartialEq)]
pub enum Readout {
    /// Softmax over named classes (cross).
    Classes { labels: Vec<String> },
    /// One Gaussian bump per axis over consecutive output units, read back by a least-squares
    /// fit; positions are reported in pixels of an axis `pixels` wide.
    Gaussian { axes: Vec<Axis> },
}

#[derive(Clone, Debug, PartialEq)]
pub struct Axis {
    pub name: String,
    pub units: usize,
    pub pixels: usize,
}

impl Readout {
    pub fn output_len(&self) -> usize {
        match self {
            Readout::Classes { labels } => labels.len(),
            Readout::Gaussian { axes } => axes.iter().map(|a| a.units).sum(),
        }
    }
}

/// The task network and how to read it: `input → hidden → output`.
#[derive(Clone, Debug, PartialEq)]
pub struct TaskNet {
    pub net: Network,
    /// Number of layers from the input up to the hidden units the expectation head reads.
    pub hidden_layers: usize,
    pub readout: Readout,
}

/// Where the expectation of the next frame comes from.
#[derive(Clone, Debug, PartialEq)]
pub enum Expectation {
    /// A head on the frozen hidden units of the task network (modified IRRE): it can only
    /// predict what the task needs.
    TaskHidden { head: Network },
    /// A network of its own maps this frame to the next (wafer T−1 → T).
    Predictor { net: Network },
    /// Written by hand: a salient region around the last position (role `Saliency`).
    APriori,
}

/// The detector of an `Emphasize` model: `[expected, actual, |difference|] → classes`, class 0
/// meaning normal and the others named fault types. With a drift direction, a detector of
/// 3n + 1 inputs reads the difference across the drift instead (`emphasize::detector_input`).
#[derive(Clone, Debug, PartialEq)]
pub struct Detector {
    pub net: Network,
    pub fault_types: Vec<String>,
}

/// What the difference between expected and actual input is used for.
#[derive(Clone, Debug, PartialEq)]
pub enum Role {
    /// Unexpected inputs are pulled toward the background before the task network sees them:
    /// `filtered = x + min(1, gain·d)·(background − x)`, with `d` measured as `surprise` says.
    Deemphasize { gain: f32, surprise: Surprise },
    /// The difference is evidence of a fault. With a detector, the fault score is its
    /// probability of fault; without one, the calibrated mean difference, measured in units of
    /// `residual_spread` (per input, the spread of the prediction residual on normal data) when
    /// the model has one, so that inputs on large scales do not drown the others. `drift`, when
    /// present, is the unit direction in which normal frames vary most over a run (a chamber's
    /// wear and its maintenance resets): a frame judged faulty feeds the expectation whole along
    /// it (see `emphasize`).
    Emphasize { detector: Option<Detector>, residual_spread: Option<Vec<f32>>, drift: Option<Vec<f32>> },
    /// Inputs outside a circle around the last position are moved to the background.
    Saliency(Saliency),
    /// Two targets tracked at once, the model's own network and region finding the first and
    /// the pair's partner model the second (see `pair`).
    SaliencyPair(Box<Pair>),
    /// The expectation and difference are reported; the input is used as it is.
    Observe,
}

impl Role {
    pub fn name(&self) -> &'static str {
        match self {
            Role::Deemphasize { .. } => "deemphasize",
            Role::Emphasize { .. } => "emphasize",
            Role::Saliency(_) => "saliency",
            Role::SaliencyPair(_) => "saliency_pair",
            Role::Observe => "observe",
        }
    }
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

/// Where image inputs are scaled to: pixel 0 maps to `low`, full white to `high`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct InputRange {
    pub low: f32,
    pub high: f32,
}

impl InputRange {
    pub const SIGNED: InputRange = InputRange { low: -1.0, high: 1.0 };
    pub const UNIT: InputRange = InputRange { low: 0.0, high: 1.0 };
}

/// A trained expectation model. Immutable once built: share it behind an `Arc`.
#[derive(Clone, Debug, PartialEq)]
pub struct Model {
    pub name: String,
    pub kind: ModelKind,
    pub shape: Shape,
    pub range: InputRange,
    pub task: Option<TaskNet>,
    pub expectation: Expectation,
    pub role: Role,
    /// Per-input value that filtered-out inputs move to.
    pub background: Vec<f32>,
    /// Maps a frame's mean difference to a fault score; `None` gives a score of 0.
    pub calibration: Option<Calibration>,
}

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum ModelError {
    #[error("shape {rows}x{cols} is empty or too large")]
    BadShape { rows: usize, cols: usize },
    #[error("{what} has {got} values, the model's input shape needs {expected}")]
    Width { what: &'static str, expected: usize, got: usize },
    #[error("{0}")]
    Inconsistent(&'static str),
    #[error(transparent)]
    Net(#[from] NetError),
}

impl Model {
    /// Checks that every part agrees with the input shape and with each other.
    pub fn validate(&self) -> Result<(), ModelError> {
        let n = self.shape.len();
        let width = |what, got| if got == n { Ok(()) } else { Err(ModelError::Width { what, expected: n, got }) };
        width("background", self.background.len())?;
        if let Some(task) = &self.task {
            width("task network input", task.net.input_len())?;
            if task.hidden_layers == 0 || task.hidden_layers >= task.net.layers().len() {
                return Err(ModelError::Inconsistent("task network's hidden layer index is out of range"));
            }
            if task.readout.output_len() != task.net.output_len() {
                return Err(ModelError::Inconsistent("task network's outputs do not match its readout"));
            }
        }
        match &self.expectation {
            Expectation::TaskHidden { head } => {
                let task =
                    self.task.as_ref().ok_or(ModelError::Inconsistent("a task-hidden expectation needs a task network"))?;
                let hidden = task.net.layers()[task.hidden_layers - 1].outputs();
                if head.input_len() != hidden {
                    return Err(ModelError::Inconsistent("expectation head does not read the task network's hidden width"));
                }
                width("expectation head output", head.output_len())?;
            }
            Expectation::Predictor { net } => {
                width("predictor input", net.input_len())?;
                width("predictor output", net.output_len())?;
            }
            Expectation::APriori => {
                if !matches!(self.role, Role::Saliency(_) | Role::SaliencyPair(_)) {
                    return Err(ModelError::Inconsistent("an a-priori expectation needs a saliency role"));
                }
            }
        }
        match &self.role {
            Role::Deemphasize { gain, .. } if !(gain.is_finite() && *gain >= 0.0) => {
                return Err(ModelError::Inconsistent("de-emphasis gain must be finite and non-negative"))
            }
            Role::Deemphasize { surprise: Surprise::LastTwo { darker }, .. } => {
                if !(darker.is_finite() && *darker >= 0.0) {
                    return Err(ModelError::Inconsistent("the weight of darker surprises must be finite and non-negative"));
                }
                if !matches!(self.expectation, Expectation::TaskHidden { .. }) {
                    return Err(ModelError::Inconsistent("the two-frame surprise needs a task-hidden expectation"));
                }
            }
            Role::Emphasize { detector, residual_spread, drift } => {
                if let Some(spread) = residual_spread {
                    width("residual spread", spread.len())?;
                    if !spread.iter().all(|s| s.is_finite() && *s > 0.0) {
                        return Err(ModelError::Inconsistent("residual spread must be finite and positive"));
                    }
                }
                if let Some(d) = drift {
                    width("drift direction", d.len())?;
                    if residual_spread.is_none() {
                        return Err(ModelError::Inconsistent("a drift direction needs a residual spread"));
                    }
                    let norm = d.iter().map(|v| f64::from(*v).powi(2)).sum::<f64>().sqrt();
                    if !(d.iter().all(|v| v.is_finite()) && (norm - 1.0).abs() < 1e-3) {
                        return Err(ModelError::Inconsistent("drift direction must be a finite unit vector"));
                    }
                }
                if let Some(d) = detector {
                    if d.net.input_len() != detector_width(n, false) && !(drift.is_some() && reads_across_drift(d, n)) {
                        return Err(ModelError::Width { what: "detector input / 3", expected: n, got: d.net.input_len() / 3 });
                    }
                    if d.net.output_len() != d.fault_types.len() + 1 {
                        return Err(ModelError::Inconsistent("detector outputs must be normal plus one per fault type"));
                    }
                }
            }
            Role::Saliency(_) | Role::SaliencyPair(_) => {
                match &self.role {
                    Role::SaliencyPair(pair) => pair.validate(self)?,
                    Role::Saliency(s) => s.validate()?,
                    _ => {}
                }
                if !matches!(self.task.as_ref().map(|t| &t.readout), Some(Readout::Gaussian { axes }) if axes.len() == 2) {
                    return Err(ModelError::Inconsistent("the saliency roles need a task network with x and y axes"));
                }
            }
            _ => {}
        }
        if self.task.is_none() && !matches!(self.role, Role::Emphasize { .. }) {
            return Err(ModelError::Inconsistent("only an emphasize model may have no task network"));
        }
        Ok(())
    }
}
