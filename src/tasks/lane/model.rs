//! The lane model: a 30×32 → hidden → 32 tracker whose outputs are a Gaussian bump over the
//! columns, an expectation head on its hidden units, and the de-emphasise role.

use super::data::{shape, LaneSequence};
use super::road::COLS;
use crate::filter::{
    step, Axis, Calibration, Deemphasize, Expectation, FrameError, Input, InputRange, Learned, Model, ModelError, Readout, Role,
    RoleState, Surprise, TaskNet, TaskOutput,
};
use crate::net::{Activation, Network};

/// A model's answers for one sequence, frame by frame, as `filter::step` gives them.
pub struct Run {
    /// What the task network saw (the raw frame where nothing was filtered).
    pub filtered: Vec<Vec<f32>>,
    /// Estimated marking column in row 20, in pixels.
    pub positions: Vec<f32>,
    /// Mean `|x − expected|` per frame; `None` on the first frame.
    pub mean_difference: Vec<Option<f32>>,
}

/// A fresh task network: `hidden` tanh units, one linear output unit per column.
pub fn task_net(hidden: usize, seed: u64) -> TaskNet {
    let inputs = shape().map_or(0, |s| s.len());
    TaskNet {
        net: Network::random(inputs, &[(hidden, Activation::Tanh), (COLS, Activation::Linear)], seed),
        hidden_layers: 1,
        readout: Readout::Gaussian { axes: vec![Axis { name: "x".into(), units: COLS, pixels: COLS }] },
    }
}

/// The servable model. Background 0 on the [−1, 1] scale: road is mid-grey, so a de-emphasised
/// pixel becomes road.
pub fn assemble(
    task: TaskNet,
    head: Network,
    gain: f32,
    surprise: Surprise,
    calibration: Option<Calibration>,
) -> Result<Model, ModelError> {
    let shape = shape()?;
    let input = Input::new(shape, InputRange::SIGNED, vec![0.0; shape.len()])?;
    let learned = Learned::new(task, Expectation::TaskHidden { head }, calibration)?;
    Model::new("lane", input, Role::Deemphasize(Deemphasize::new(learned, gain, surprise)?))
}

/// Runs one sequence through `filter::step` from a fresh stream state, exactly as the server
/// would: training, validation and test all see the same filtering.
pub fn run(model: &Model, sequence: &LaneSequence) -> Result<Run, FrameError> {
    let mut state = RoleState::new(model);
    let mut out = Run { filtered: Vec::new(), positions: Vec::new(), mean_difference: Vec::new() };
    for frame in &sequence.frames {
        let next = step(model, &state, frame)?;
        let result = next.result;
        state = next.state;
        out.positions.push(match &result.output {
            TaskOutput::Position { values, .. } => values.first().copied().unwrap_or(f32::NAN),
            _ => f32::NAN,
        });
        // One value at a time, not StepResult::mean_difference: the recipe calibrates on these
        // means, and the built-in lane model was made with this order of additions.
        out.mean_difference.push(result.difference.as_ref().map(|d| d.iter().sum::<f32>() / d.len().max(1) as f32));
        out.filtered.push(result.filtered.unwrap_or_else(|| frame.clone()));
    }
    Ok(out)
}

/// Mean absolute position error (pixels) over the labelled frames of `sequences`, and the runs.
pub fn mean_abs_error(model: &Model, sequences: &[LaneSequence]) -> Result<(f32, Vec<Run>), FrameError> {
    let (mut sum, mut count) = (0.0f64, 0usize);
    let mut runs = Vec::with_capacity(sequences.len());
    for seq in sequences {
        let r = run(model, seq)?;
        for (p, label) in r.positions.iter().zip(&seq.labels) {
            if let Some(x) = label {
                // A failed fit counts as the worst possible answer, not as a skipped frame.
                sum += f64::from(if p.is_finite() { (p - x).abs() } else { COLS as f32 });
                count += 1;
            }
        }
        runs.push(r);
    }
    Ok(((sum / count.max(1) as f64) as f32, runs))
}
