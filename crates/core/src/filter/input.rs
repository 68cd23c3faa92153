//! What a model reads: the frame's shape, the scale images are mapped to, and the background
//! that filtered-out inputs move to.

use super::ModelError;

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

/// A model's input: its shape and range, and per input the value filtered-out inputs move to.
/// Invariant: the background has one finite value per input and the range is finite and
/// increasing.
#[derive(Clone, Debug, PartialEq)]
pub struct Input {
    shape: Shape,
    range: InputRange,
    background: Vec<f32>,
}

impl Input {
    pub fn new(shape: Shape, range: InputRange, background: Vec<f32>) -> Result<Self, ModelError> {
        if background.len() != shape.len() {
            return Err(ModelError::Width { what: "background", expected: shape.len(), got: background.len() });
        }
        if !background.iter().all(|v| v.is_finite()) {
            return Err(ModelError::Inconsistent("the background must be finite"));
        }
        if !(range.low.is_finite() && range.high.is_finite() && range.low < range.high) {
            return Err(ModelError::Inconsistent("input range must be finite and increasing"));
        }
        Ok(Input { shape, range, background })
    }

    pub fn shape(&self) -> Shape {
        self.shape
    }

    pub fn range(&self) -> InputRange {
        self.range
    }

    pub fn background(&self) -> &[f32] {
        &self.background
    }

    /// The number of values in a frame.
    pub fn len(&self) -> usize {
        self.shape.len()
    }

    pub fn is_empty(&self) -> bool {
        false
    }
}
