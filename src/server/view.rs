//! `view.png`: one of the last frame's maps as a grey picture, scaled up for people.

use super::error::ApiError;
use crate::report::grey_image;
use crate::stream::LastFrame;

/// Longest side of the picture, roughly, in pixels.
const VIEW_SIDE: usize = 320;
/// Most pixels per input.
const MAX_SCALE: u32 = 32;

/// `?scale=`: 1 to [`MAX_SCALE`] pixels per input (`None`: about [`VIEW_SIDE`] pixels a side).
pub fn scale(asked: Option<u32>) -> Result<Option<u32>, ApiError> {
    match asked {
        Some(s) if !(1..=MAX_SCALE).contains(&s) => Err(ApiError::BadQuery(format!("scale must be 1 to {MAX_SCALE}"))),
        s => Ok(s),
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Layer {
    Input,
    Expectation,
    Difference,
    Filtered,
}

impl Layer {
    pub fn parse(name: Option<&str>) -> Result<Layer, ApiError> {
        match name.unwrap_or("input") {
            "input" => Ok(Layer::Input),
            "expectation" => Ok(Layer::Expectation),
            "difference" => Ok(Layer::Difference),
            "filtered" => Ok(Layer::Filtered),
            other => {
                Err(ApiError::BadQuery(format!("unknown layer {other:?} (choose from input, expectation, difference, filtered)")))
            }
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Layer::Input => "input",
            Layer::Expectation => "expectation",
            Layer::Difference => "difference",
            Layer::Filtered => "filtered",
        }
    }
}

/// The PNG bytes of `layer`, with the model's input range mapped to black..white (a difference
/// of the whole range is white); `None` when the last frame has no such map.
pub fn render(last: &LastFrame, layer: Layer, scale: Option<u32>) -> Option<Vec<u8>> {
    let model = &last.model.model;
    let result = &last.result;
    let values: &[f32] = match layer {
        Layer::Input => &last.frame,
        Layer::Expectation => result.expectation.as_deref()?,
        Layer::Difference => result.difference.as_deref()?,
        // Roles that use the input as it is show it unchanged.
        Layer::Filtered => result.filtered.as_deref().unwrap_or(&last.frame),
    };
    let span = (model.range().high - model.range().low).max(f32::EPSILON);
    let low = if layer == Layer::Difference { 0.0 } else { model.range().low };
    let unit: Vec<f32> = values.iter().map(|v| (v - low) / span).collect();
    let (rows, cols) = (model.shape().rows(), model.shape().cols());
    let scale = scale.unwrap_or_else(|| (VIEW_SIDE / rows.max(cols)).clamp(1, MAX_SCALE as usize) as u32);
    let mut png = Vec::new();
    grey_image(&unit, rows, cols, scale).write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png).ok()?;
    Some(png)
}
