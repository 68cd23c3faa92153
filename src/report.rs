//! Printing evaluation results: one JSON object on stdout, or a plain table for people.

use std::path::Path;

/// Prints `value` as one line of JSON.
pub fn print_json(value: &serde_json::Value) {
    println!("{value}");
}

/// A grey image of `values` (in [0, 1], row-major `rows × cols`) scaled up `scale` times.
pub fn grey_image(values: &[f32], rows: usize, cols: usize, scale: u32) -> image::GrayImage {
    let scale = scale.max(1);
    image::GrayImage::from_fn(cols as u32 * scale, rows as u32 * scale, |x, y| {
        let v = values.get((y / scale) as usize * cols + (x / scale) as usize).copied().unwrap_or(0.0);
        image::Luma([(v.clamp(0.0, 1.0) * 255.0).round() as u8])
    })
}

/// A file (or stdout) that could not be written.
#[derive(Debug, thiserror::Error)]
#[error("cannot write {path}: {source}")]
pub struct OutputError {
    pub path: String,
    pub source: std::io::Error,
}

impl OutputError {
    pub fn new(path: &Path, source: std::io::Error) -> Self {
        OutputError { path: path.display().to_string(), source }
    }
}

/// Writes [`grey_image`] as a PNG file.
pub fn write_grey_png(path: &Path, values: &[f32], rows: usize, cols: usize, scale: u32) -> Result<(), OutputError> {
    let img = grey_image(values, rows, cols, scale);
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|e| OutputError::new(dir, e))?;
    }
    img.save(path).map_err(|e| OutputError::new(path, std::io::Error::other(e)))
}
