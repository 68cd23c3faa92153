//! Lane sequences, generated or loaded from a user's folder.

use std::path::Path;

use super::road::{COLS, ROWS};
use crate::dataset::{fraction_to_pixel, load_frames, DatasetError};
use crate::filter::{InputRange, ModelError, Shape};

/// Consecutive frames of one drive. A label is the marking's column in row 20, in pixels of the
/// 32-wide image with column centres at 0, 1, …, 31; `None` for an unlabelled frame.
#[derive(Clone, Debug, PartialEq)]
pub struct LaneSequence {
    pub frames: Vec<Vec<f32>>,
    pub labels: Vec<Option<f32>>,
}

impl LaneSequence {
    pub fn labelled(&self) -> usize {
        self.labels.iter().flatten().count()
    }

    /// Splits off the last `fraction` of the frames as a sequence of its own (kept in order, so
    /// both halves stay sequences).
    fn split_tail(mut self, fraction: f32) -> (LaneSequence, LaneSequence) {
        let keep = self.frames.len() - ((self.frames.len() as f32 * fraction).round() as usize).min(self.frames.len());
        let tail = LaneSequence { frames: self.frames.split_off(keep), labels: self.labels.split_off(keep) };
        (self, tail)
    }
}

pub fn shape() -> Result<Shape, ModelError> {
    Shape::new(ROWS, COLS)
}

/// Loads a user folder (`frames/`, `labels.csv` with column `x`) as one sequence per folder.
/// Labels that are missing or not finite leave the frame unlabelled.
pub fn load(dir: &Path) -> Result<Vec<LaneSequence>, DatasetError> {
    let shape = shape().map_err(|e| DatasetError::Invalid(e.to_string()))?;
    let set = load_frames(dir, shape, InputRange::SIGNED, &["x"])?;
    let sequences: Vec<LaneSequence> = set
        .sequences
        .into_iter()
        .map(|s| LaneSequence {
            frames: s.inputs,
            labels: s
                .labels
                .into_iter()
                .map(|l| l.and_then(|v| v.first().copied()).filter(|x| x.is_finite()).map(|x| fraction_to_pixel(x, COLS)))
                .collect(),
        })
        .collect();
    if sequences.iter().all(|s| s.labelled() == 0) {
        return Err(DatasetError::Invalid(format!("{}: no frame has a label (labels.csv with header frame,x)", dir.display())));
    }
    Ok(sequences)
}

/// Training and validation sequences from one user folder: the last fifth of every sequence is
/// held out for validation.
pub fn split_for_validation(sequences: Vec<LaneSequence>) -> (Vec<LaneSequence>, Vec<LaneSequence>) {
    sequences.into_iter().map(|s| s.split_tail(0.2)).filter(|(a, b)| !a.frames.is_empty() && !b.frames.is_empty()).unzip()
}
