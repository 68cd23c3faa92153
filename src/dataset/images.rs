use image::imageops::FilterType;
use image::DynamicImage;

use super::DatasetError;
use crate::filter::{InputRange, Shape};

/// Decodes PNG or JPEG bytes.
pub fn decode_image(bytes: &[u8], what: &str) -> Result<DynamicImage, DatasetError> {
    image::load_from_memory(bytes).map_err(|e| DatasetError::Image { what: what.to_string(), message: e.to_string() })
}

/// Grey, resized to `shape` (rows × cols, area-averaging), and scaled so that black is
/// `range.low` and white `range.high`.
pub fn image_to_input(img: &DynamicImage, shape: Shape, range: InputRange) -> Vec<f32> {
    let grey = img.to_luma8();
    let resized = image::imageops::resize(&grey, shape.cols() as u32, shape.rows() as u32, FilterType::Triangle);
    let span = range.high - range.low;
    resized.pixels().map(|p| range.low + span * f32::from(p.0[0]) / 255.0).collect()
}
