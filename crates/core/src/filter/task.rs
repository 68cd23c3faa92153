//! The task network and how its outputs are read: what every role but emphasise runs on a frame.

use super::readout::fit_gaussian;
use super::ModelError;
use crate::net::{softmax_in_place, Network};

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

/// The task network and how to read it: `input → hidden → output`. A role checks it when it
/// takes it ([`TaskNet::check`]).
#[derive(Clone, Debug, PartialEq)]
pub struct TaskNet {
    pub net: Network,
    /// Number of layers from the input up to the hidden units the expectation head reads.
    pub hidden_layers: usize,
    pub readout: Readout,
}

impl TaskNet {
    /// The hidden layer index is in range and the outputs are what the readout reads.
    pub(super) fn check(&self) -> Result<(), ModelError> {
        if self.hidden_layers == 0 || self.hidden_layers >= self.net.layers().len() {
            return Err(ModelError::Inconsistent("task network's hidden layer index is out of range"));
        }
        if self.readout.output_len() != self.net.output_len() {
            return Err(ModelError::Inconsistent("task network's outputs do not match its readout"));
        }
        Ok(())
    }

    /// Its input is a whole frame of `n` values.
    pub(super) fn check_inputs(&self, n: usize) -> Result<(), ModelError> {
        width("task network input", n, self.net.input_len())
    }

    /// The width of the hidden layer an expectation head reads.
    pub fn hidden_width(&self) -> usize {
        self.net.layers()[self.hidden_layers - 1].outputs()
    }

    /// Output units and hidden units for one input.
    pub(super) fn run(&self, input: &[f32]) -> (Vec<f32>, Vec<f32>) {
        let mut hidden = Vec::new();
        let mut a: Option<Vec<f32>> = None;
        for (i, layer) in self.net.layers().iter().enumerate() {
            let next = layer.forward_vec(a.as_deref().unwrap_or(input));
            if i + 1 == self.hidden_layers {
                hidden = next.clone();
            }
            a = Some(next);
        }
        (a.unwrap_or_else(|| input.to_vec()), hidden)
    }

    /// The answer its output units give.
    pub(super) fn read(&self, units: Vec<f32>) -> TaskOutput {
        match &self.readout {
            Readout::Classes { .. } => {
                let mut probabilities = units;
                softmax_in_place(&mut probabilities);
                let index = argmax(&probabilities);
                TaskOutput::Class { index, probabilities }
            }
            Readout::Gaussian { axes } => {
                let mut values = Vec::with_capacity(axes.len());
                let mut fit_errors = Vec::with_capacity(axes.len());
                let mut offset = 0;
                for axis in axes {
                    let fit = fit_gaussian(&units[offset..offset + axis.units]);
                    let scale = if axis.units > 1 { (axis.pixels as f32 - 1.0) / (axis.units as f32 - 1.0) } else { 0.0 };
                    values.push(fit.center * scale);
                    fit_errors.push(fit.error);
                    offset += axis.units;
                }
                TaskOutput::Position { values, fit_errors, units }
            }
        }
    }
}

/// `Ok` when `got` is the `expected` width.
pub(super) fn width(what: &'static str, expected: usize, got: usize) -> Result<(), ModelError> {
    if got == expected {
        Ok(())
    } else {
        Err(ModelError::Width { what, expected, got })
    }
}

pub(super) fn argmax(values: &[f32]) -> usize {
    values.iter().enumerate().max_by(|a, b| a.1.total_cmp(b.1)).map_or(0, |(i, _)| i)
}

/// The task network's answer for one frame (or the detector's, for an emphasise model).
#[derive(Clone, Debug, PartialEq)]
pub enum TaskOutput {
    /// `probabilities` follow the readout's labels.
    Class { index: usize, probabilities: Vec<f32> },
    /// One position (pixels) and fit error per readout axis, and the raw output units.
    Position { values: Vec<f32>, fit_errors: Vec<f32>, units: Vec<f32> },
    /// `fault_type` indexes the detector's fault types; `None` is normal.
    Fault { fault_type: Option<usize>, probabilities: Vec<f32> },
    /// The model has no task network and no detector (an unlabelled trace model).
    None,
}

impl TaskOutput {
    /// A position's fit error on its worse axis (`None` for other outputs): how the saliency
    /// rules and the hand tracker judge a fit.
    pub fn worst_fit_error(&self) -> Option<f32> {
        match self {
            TaskOutput::Position { fit_errors, .. } => Some(fit_errors.iter().copied().fold(0.0, f32::max)),
            _ => None,
        }
    }
}

/// What every role reports for a frame; the step adds the role's own output
/// ([`super::StepResult`]).
pub(super) struct Report {
    pub output: TaskOutput,
    pub expectation: Option<Vec<f32>>,
    pub difference: Option<Vec<f32>>,
    pub filtered: Option<Vec<f32>>,
    pub fault_score: f32,
    pub statistic: Option<f32>,
}
