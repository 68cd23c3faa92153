//! Printing evaluation results: one JSON object on stdout, or a plain table for people.

use std::path::Path;

use crate::Error;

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

/// Writes [`grey_image`] as a PNG file.
pub fn write_grey_png(path: &Path, values: &[f32], rows: usize, cols: usize, scale: u32) -> Result<(), Error> {
    let img = grey_image(values, rows, cols, scale);
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|e| Error::output(dir, e))?;
    }
    img.save(path).map_err(|e| Error::output(path, std::io::Error::other(e)))
}
